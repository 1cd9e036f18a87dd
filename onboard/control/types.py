"""The data every controller consumes and produces (DESIGN.md §2: pure controllers).

Controllers see a `VehicleState` (the estimate, never the truth) and a `Reference` (from
guidance) and return a `Command`: total thrust and body torques, the thesis' control
input that the HLP mixes into rotor speeds. A control step builds one of each: their
`__slots__` make them cheaper to build and to read than instances with a `__dict__`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)
_IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])
_IDENTITY_Q.setflags(write=False)


@dataclasses.dataclass(slots=True)
class VehicleState:
    t_s: float
    position_m: np.ndarray                 # (3,) world
    velocity_m_s: np.ndarray               # (3,) world
    quaternion: np.ndarray                 # (4,) body→world, scalar first
    angular_velocity_rad_s: np.ndarray     # (3,) body
    rotor_speed_rad_s: np.ndarray | None = None   # (4,) when telemetry carries it


@dataclasses.dataclass(slots=True)
class Reference:
    """A desired state along a path, with the derivatives that feed-forward needs.

    For attitude-only scenarios `quaternion` is the desired attitude and the position part
    is ignored by the attitude laws. `hold_thrust` asks the attitude law for f = m g (3.2.1).
    """
    t_s: float
    position_m: np.ndarray = dataclasses.field(default_factory=lambda: _ZERO3.copy())
    velocity_m_s: np.ndarray = dataclasses.field(default_factory=lambda: _ZERO3.copy())
    acceleration_m_s2: np.ndarray = dataclasses.field(default_factory=lambda: _ZERO3.copy())
    jerk_m_s3: np.ndarray = dataclasses.field(default_factory=lambda: _ZERO3.copy())
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    quaternion: np.ndarray = dataclasses.field(default_factory=lambda: _IDENTITY_Q.copy())
    angular_velocity_rad_s: np.ndarray = dataclasses.field(default_factory=lambda: _ZERO3.copy())


@dataclasses.dataclass(slots=True)
class Command:
    thrust_n: float
    torque_body_nm: np.ndarray             # (3,)
    # What the law aimed for, for logs and plots (desired attitude, rate, ...).
    desired_quaternion: np.ndarray | None = None
    desired_angular_velocity_rad_s: np.ndarray | None = None
