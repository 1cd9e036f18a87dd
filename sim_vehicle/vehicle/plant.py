"""The truth plant: (3.7)/(B.27) with rotors, disturbances and a floor, integrated in numba.

`Plant.advance(n, rotor_cmd_rad_s)` runs n RK4 steps of dt with the command held, in one
compiled loop: the thesis' disturbances and the ground contact are evaluated inside it, so a
call costs one dispatch whatever n is. The state, its specific force (refreshed by every
call, what the firmware's accelerometer reads) and the parameters live in one preallocated
float64 buffer; no Python object is allocated per call on the fast path.

Disturbances (thesis Sections 3.3, 3.5):

* force pulses d_v, world frame, N (the thesis prints "Nm"; they are forces), active for
  start ≤ t ≤ start + duration ("10 ≤ t ≥ 10.25" read as 10 ≤ t ≤ 10.25). Inside the loop a
  pulse is sampled at each step's midpoint and held over the step, so a pulse whose ends lie
  on the step grid delivers exactly F·T (Δv = F T / m);
* torque d1 (3.27) or d2 (3.28), N·m. The thesis writes d as a scalar expression while
  d = [d_ωx, d_ωy, d_ωz]ᵀ (3.2.1); we apply the same scalar to every body axis selected by
  `torque_axes` (default all three). It is evaluated at every RK4 stage (smooth signal).

Ground: a flat floor at ground_z_m (None: no floor). Reaching it moving down clamps z,
zeroes v and ω, levels the attitude keeping yaw and records (t_s, v_z) in `touchdowns`;
the vehicle then rests (rotors still spin up/down) until the vertical thrust plus the
external vertical force exceeds its weight. Horizontal forces and torques do nothing while
it rests (friction holds it).

Parameter uncertainty is a different airframe: Plant(airframe.scaled(1.3, 1.3), ...).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
from pathlib import Path
from typing import Sequence

import numpy as np
from numba import njit

from onboard.model import dynamics as dyn
from onboard.model.airframe import Airframe

AXES = ("x", "y", "z")
TORQUE_KINDS = {None: 0, "d1": 1, "d2": 2}


@dataclasses.dataclass(frozen=True)
class ForcePulse:
    """A world-frame force of magnitude_n (N, signed) along axis for start ≤ t ≤ start + duration."""
    axis: str
    magnitude_n: float
    start_s: float
    duration_s: float

    def __post_init__(self):
        if self.axis not in AXES:
            raise ValueError(f"ForcePulse.axis must be one of x, y, z (got {self.axis!r})")
        for name in ("magnitude_n", "start_s", "duration_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"ForcePulse.{name} must be finite (got {getattr(self, name)!r})")
        if self.duration_s < 0.0:
            raise ValueError(f"ForcePulse.duration_s must be >= 0 (got {self.duration_s})")


@dataclasses.dataclass(frozen=True)
class Disturbances:
    """What the truth plant adds on top of the rotors (no effect on the design model)."""
    force_pulses: Sequence[ForcePulse] = ()
    torque: str | None = None                       # None, "d1" (3.27) or "d2" (3.28)
    torque_axes: tuple[float, float, float] = (1.0, 1.0, 1.0)   # body x, y, z multipliers

    def __post_init__(self):
        if self.torque not in TORQUE_KINDS:
            raise ValueError(f"Disturbances.torque must be None, 'd1' or 'd2' (got {self.torque!r})")
        if len(self.torque_axes) != 3 or not all(math.isfinite(a) for a in self.torque_axes):
            raise ValueError(f"Disturbances.torque_axes must be 3 finite numbers (got {self.torque_axes!r})")
        for fp in self.force_pulses:
            # Accept any object with the ForcePulse fields (e.g. scenario specs); validate it.
            ForcePulse(fp.axis, float(fp.magnitude_n), float(fp.start_s), float(fp.duration_s))

    def force_world_n(self, t_s: float) -> np.ndarray:
        out = np.zeros(3)
        for fp in self.force_pulses:
            if fp.start_s <= t_s <= fp.start_s + fp.duration_s:
                out[AXES.index(fp.axis)] += fp.magnitude_n
        return out

    def torque_body_nm(self, t_s: float) -> np.ndarray:
        d = dyn.torque_disturbance_nm(TORQUE_KINDS[self.torque], float(t_s))
        return d * np.asarray(self.torque_axes, dtype=float)


def torque_disturbance_nm(kind: str | None, t_s: float) -> float:
    """d1 (3.27) or d2 (3.28) at t_s, N·m (the scalar of the thesis)."""
    if kind not in TORQUE_KINDS:
        raise ValueError(f"torque disturbance must be None, 'd1' or 'd2' (got {kind!r})")
    return float(dyn.torque_disturbance_nm(TORQUE_KINDS[kind], float(t_s)))


def initial_state(airframe: Airframe, position_m=(0.0, 0.0, 0.0), quaternion=(1.0, 0.0, 0.0, 0.0),
                  velocity_m_s=(0.0, 0.0, 0.0), angular_velocity_rad_s=(0.0, 0.0, 0.0),
                  rotors="off") -> np.ndarray:
    """x (17,). rotors: 'off' (Ω = 0), 'hover' (all at the hover speed) or 4 speeds in rad/s."""
    x = np.zeros(dyn.STATE_SIZE)
    x[dyn.IDX_P:dyn.IDX_P + 3] = _vector(position_m, 3, "position_m")
    x[dyn.IDX_V:dyn.IDX_V + 3] = _vector(velocity_m_s, 3, "velocity_m_s")
    q = _vector(quaternion, 4, "quaternion")
    n = np.linalg.norm(q)
    if not 0.5 < n < 2.0:
        raise ValueError(f"quaternion must be (close to) unit length (got {tuple(q)})")
    x[dyn.IDX_Q:dyn.IDX_Q + 4] = q / n
    x[dyn.IDX_W:dyn.IDX_W + 3] = _vector(angular_velocity_rad_s, 3, "angular_velocity_rad_s")
    if isinstance(rotors, str):
        if rotors == "off":
            pass
        elif rotors == "hover":
            x[dyn.IDX_ROTOR:] = airframe.hover_rotor_speed_rad_s
        else:
            raise ValueError(f"rotors must be 'off', 'hover' or 4 speeds in rad/s (got {rotors!r})")
    else:
        w = _vector(rotors, 4, "rotors")
        if np.any(w < 0.0):
            raise ValueError(f"rotor speeds must be >= 0 rad/s (got {tuple(w)})")
        x[dyn.IDX_ROTOR:] = w
    return x


def _vector(v, n: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size != n or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers (got {v!r})")
    return a


# ------------------------------------------------------------------ compiled loop

# Work buffer layout (float64).
_B_X = 0                         # state, 17
_B_STEP = 17                     # steps taken since t0 (exact integer in a float)
_B_GROUND = 18                   # 1.0 while resting on the floor
_B_TD_T = 19                     # last touchdown time, s
_B_TD_V = 20                     # last touchdown vertical speed, m/s (negative: down)
_B_SF = 21                       # specific force at the state, body, m/s², 3 (_advance keeps it)
_B_SCRATCH = 24                  # k1, k2, k3, k4, xt: 5 × 17
_BUF_SIZE = _B_SCRATCH + 5 * dyn.STATE_SIZE
# The parameters below follow at _BUF_SIZE in the same array: _advance, called at every
# firmware event, takes one array fewer (each array argument costs a numba call ~600
# instructions of unboxing).

# Plant parameters appended after the dynamics parameters.
_Q = dyn.PARAMS_SIZE
_Q_DT = _Q + 0
_Q_T0 = _Q + 1
_Q_GROUND_ON = _Q + 2
_Q_GROUND_Z = _Q + 3
_Q_DKIND = _Q + 4
_Q_AXES = _Q + 5                 # 3
_Q_NPULSE = _Q + 8
_Q_PULSES = _Q + 9               # 4 per pulse: axis index, magnitude N, start s, end s


@njit(cache=True)
def _level_keep_yaw(x):
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    yaw = np.arctan2(2.0 * (q0 * q3 + q1 * q2), q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3)
    x[6] = np.cos(0.5 * yaw)
    x[7] = 0.0
    x[8] = 0.0
    x[9] = np.sin(0.5 * yaw)


@njit(cache=True)
def _pulse_force(prm, t, axis):
    f = 0.0
    n = int(prm[_Q_NPULSE])
    for j in range(n):
        b = _Q_PULSES + 4 * j
        if int(prm[b]) == axis and prm[b + 2] <= t <= prm[b + 3]:
            f += prm[b + 1]
    return f


@njit(cache=True)
def _advance(buf, n_steps, cmd):
    """n_steps RK4 steps with cmd held, then the specific force at the new state into
    buf[_B_SF:] (the firmware reads it at most of its events: computed here it costs no call
    of its own). Returns 0 when all were taken; after a touchdown it stops and returns the
    number of steps taken (≥ 1) so that Python can log the event."""
    prm = buf[_BUF_SIZE:]
    r = _integrate(buf, prm, n_steps, cmd)
    _specific_force(buf, prm, buf[_B_SF:_B_SF + 3])
    return r


@njit(cache=True)
def _integrate(buf, prm, n_steps, cmd):
    """_advance's steps; its return value."""
    if cmd.shape[0] != 4:
        raise ValueError("rotor command must have 4 elements")
    for i in range(4):
        if not np.isfinite(cmd[i]):
            raise ValueError("rotor command must be finite")
    x = buf[_B_X:_B_X + 17]
    s = _B_SCRATCH
    k1 = buf[s:s + 17]
    k2 = buf[s + 17:s + 34]
    k3 = buf[s + 34:s + 51]
    k4 = buf[s + 51:s + 68]
    xt = buf[s + 68:s + 85]
    dt = prm[_Q_DT]
    t0 = prm[_Q_T0]
    ground_on = prm[_Q_GROUND_ON] != 0.0
    gz = prm[_Q_GROUND_Z]
    dkind = int(prm[_Q_DKIND])
    ax = prm[_Q_AXES]
    ay = prm[_Q_AXES + 1]
    az = prm[_Q_AXES + 2]
    has_pulses = prm[_Q_NPULSE] > 0.0
    weight = prm[dyn.P_MASS] * prm[dyn.P_G]
    # RK4 applied to the linear motor ODE Ω̇ = K_m (c − Ω) is exactly this factor, so the
    # rotors evolve identically on the ground and in the air.
    h = prm[dyn.P_KMOTOR] * dt
    motor_gain = 1.0 - h + h * h / 2.0 - h * h * h / 6.0 + h * h * h * h / 24.0
    wmax = prm[dyn.P_ROTOR_MAX]

    for i in range(n_steps):
        k = buf[_B_STEP]
        t = t0 + k * dt            # from the step count: no drift over long runs
        fx = 0.0
        fy = 0.0
        fz = 0.0
        if has_pulses:
            tm = t + 0.5 * dt      # midpoint sample-and-hold: exact impulse on the grid
            fx = _pulse_force(prm, tm, 0)
            fy = _pulse_force(prm, tm, 1)
            fz = _pulse_force(prm, tm, 2)
        if buf[_B_GROUND] != 0.0:
            thrust = 0.0
            for r in range(4):
                thrust += x[13 + r] * x[13 + r]
            thrust *= prm[dyn.P_KF]
            r22 = x[6] * x[6] - x[7] * x[7] - x[8] * x[8] + x[9] * x[9]
            if thrust * r22 + fz > weight:
                buf[_B_GROUND] = 0.0          # lift-off: integrate this step in flight
            else:
                for r in range(4):
                    c = cmd[r]
                    if c < 0.0:
                        c = 0.0
                    elif c > wmax:
                        c = wmax
                    x[13 + r] = c + (x[13 + r] - c) * motor_gain
                buf[_B_STEP] = k + 1.0
                continue
        dyn._rk4_into(t, x, cmd, prm, dt, fx, fy, fz, 0.0, 0.0, 0.0, dkind, ax, ay, az,
                      x, k1, k2, k3, k4, xt)
        buf[_B_STEP] = k + 1.0
        if ground_on and (x[2] < gz or (x[2] <= gz and x[5] < 0.0)):
            buf[_B_TD_T] = t + dt
            buf[_B_TD_V] = x[5]
            x[2] = gz
            for j in range(3, 6):
                x[j] = 0.0
            for j in range(10, 13):
                x[j] = 0.0
            _level_keep_yaw(x)
            buf[_B_GROUND] = 1.0
            return i + 1
    return 0


@njit(cache=True)
def _specific_force(buf, prm, out):
    """The specific force now (t = t0 + steps·dt, as Plant.t_s) into out (3,)."""
    x = buf[_B_X:_B_X + 17]
    if buf[_B_GROUND] != 0.0:
        # Resting: the floor carries what the rotors do not; the sensor reads R_qᵀ g e.
        q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
        g = prm[dyn.P_G]
        out[0] = 2.0 * (q1 * q3 - q0 * q2) * g
        out[1] = 2.0 * (q2 * q3 + q0 * q1) * g
        out[2] = (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) * g
        return
    t = prm[_Q_T0] + buf[_B_STEP] * prm[_Q_DT]
    out[:] = dyn._specific_force_body(x, prm, _pulse_force(prm, t, 0), _pulse_force(prm, t, 1),
                                      _pulse_force(prm, t, 2))


def _tie_cache_to_sources(dispatchers, *modules) -> None:
    """Make the on-disk numba cache of `dispatchers` depend on `modules`' sources too.

    cache=True keys a compiled kernel on the source of its own file only, but _advance has
    the dynamics kernels compiled into it: after an edit of dynamics.py alone it would keep
    running the old physics. Folding the other files' hashes into the cache stamp makes such
    an edit recompile. Uses numba internals; without them the cache stays per-file.
    """
    try:
        extra = b"".join(hashlib.sha256(Path(m.__file__).read_bytes()).digest() for m in modules)
        for d in dispatchers:
            cache_file = d._cache._cache_file
            own = cache_file._source_stamp
            own = own if isinstance(own, bytes) else repr(own).encode()
            cache_file._source_stamp = hashlib.sha256(own + extra).digest()
    except (AttributeError, OSError, TypeError):
        pass


_tie_cache_to_sources((_advance, _integrate, _specific_force, _level_keep_yaw, _pulse_force), dyn)


class Plant:
    """One vehicle's truth dynamics. Not thread-safe; one owner advances it."""

    def __init__(self, airframe: Airframe, x0, *, dt_s: float = 0.001,
                 disturbances: Disturbances | None = None, ground_z_m: float | None = 0.0,
                 t0_s: float = 0.0, rotor_reaction_torque: bool = False):
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be > 0 (got {dt_s})")
        if airframe.motor_bandwidth_1_s * dt_s > 1.0:
            raise ValueError(f"dt_s = {dt_s} s is too long for the motor model (K_m dt must be <= 1)")
        if ground_z_m is not None and not math.isfinite(ground_z_m):
            raise ValueError(f"ground_z_m must be finite or None (got {ground_z_m})")
        self.airframe = airframe
        self.dt_s = float(dt_s)
        self.disturbances = disturbances if disturbances is not None else Disturbances()
        self.ground_z_m = None if ground_z_m is None else float(ground_z_m)
        self.touchdowns: list[tuple[float, float]] = []

        d = self.disturbances
        pulses = list(d.force_pulses)
        prm = np.zeros(_Q_PULSES + 4 * len(pulses))
        prm[:dyn.PARAMS_SIZE] = dyn.pack_params(airframe, rotor_reaction_torque=rotor_reaction_torque)
        prm[_Q_DT] = self.dt_s
        prm[_Q_T0] = float(t0_s)
        prm[_Q_GROUND_ON] = 0.0 if ground_z_m is None else 1.0
        prm[_Q_GROUND_Z] = 0.0 if ground_z_m is None else float(ground_z_m)
        prm[_Q_DKIND] = TORQUE_KINDS[d.torque]
        prm[_Q_AXES:_Q_AXES + 3] = np.asarray(d.torque_axes, dtype=float)
        prm[_Q_NPULSE] = len(pulses)
        for j, fp in enumerate(pulses):
            b = _Q_PULSES + 4 * j
            prm[b:b + 4] = (AXES.index(fp.axis), fp.magnitude_n, fp.start_s, fp.start_s + fp.duration_s)
        self._buf = np.concatenate((np.zeros(_BUF_SIZE), prm))
        self._prm = self._buf[_BUF_SIZE:]
        view = self._buf[_B_X:_B_X + dyn.STATE_SIZE].view()
        view.setflags(write=False)
        self._x_view = view
        view = self._buf[_B_SF:_B_SF + 3].view()
        view.setflags(write=False)
        self._sf_view = view
        # advance_steps(n_steps, rotor_cmd): the compiled call of advance() itself, no Python
        # frame (the firmware's event loop calls it ~12,000 times a flight): the cmd must be a
        # float64 (4,) array; returns 0, or r > 0 after a touchdown (then finish_touchdown).
        self.advance_steps = functools.partial(_advance, self._buf)
        self.reset(x0, t0_s)

    # ---------------------------------------------------------------- state access

    def reset(self, x0, t0_s: float = 0.0) -> None:
        """Restart from x0 at t0_s (touchdown log cleared). Resting on the floor if x0 is
        at or below it and not climbing (then z is clamped and the attitude levelled)."""
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.size != dyn.STATE_SIZE or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be {dyn.STATE_SIZE} finite numbers")
        q = x0[dyn.IDX_Q:dyn.IDX_Q + 4]
        n = float(np.linalg.norm(q))
        if not 0.5 < n < 2.0:
            raise ValueError(f"x0 quaternion must be (close to) unit length (got {tuple(q)})")
        if np.any(x0[dyn.IDX_ROTOR:] < 0.0):
            raise ValueError("x0 rotor speeds must be >= 0 rad/s")
        self._buf[:_BUF_SIZE] = 0.0
        x = self._buf[_B_X:_B_X + dyn.STATE_SIZE]
        x[:] = x0
        x[dyn.IDX_Q:dyn.IDX_Q + 4] /= n
        self._prm[_Q_T0] = float(t0_s)
        self.touchdowns = []
        gz = self.ground_z_m
        if gz is not None and x[2] <= gz and x[5] <= 0.0:
            x[2] = gz
            x[dyn.IDX_V:dyn.IDX_V + 3] = 0.0
            x[dyn.IDX_W:dyn.IDX_W + 3] = 0.0
            _level_keep_yaw(x)
            self._buf[_B_GROUND] = 1.0
        self._refresh_specific_force()

    @property
    def t_s(self) -> float:
        return float(self._prm[_Q_T0] + self._buf[_B_STEP] * self.dt_s)

    @property
    def step_count(self) -> int:
        return int(self._buf[_B_STEP])

    @property
    def x(self) -> np.ndarray:
        """A copy of the state (17,)."""
        return self._buf[_B_X:_B_X + dyn.STATE_SIZE].copy()

    @property
    def x_view(self) -> np.ndarray:
        """A read-only *live* view of the state: no copy, changes on every advance()."""
        return self._x_view

    @property
    def specific_force_view(self) -> np.ndarray:
        """A read-only *live* view of specific_force_body_m_s2() (3,): the same floats, kept
        up to date by every advance() (and reset, hold_by_hand) instead of computed per read."""
        return self._sf_view

    @property
    def on_ground(self) -> bool:
        return self._buf[_B_GROUND] != 0.0

    def hold_by_hand(self, quaternion, angular_velocity_rad_s) -> bool:
        """Test aid (`sim_vehicle serve --hand-tilt`): while the vehicle rests on the floor,
        a hand tilts it — the attitude and body rates are set, the position stays. The
        resting model keeps them (its IMU reads the tilted gravity). False, and nothing
        changed, when the vehicle is not resting."""
        if not self.on_ground:
            return False
        q = np.asarray(quaternion, dtype=float)
        x = self._buf[_B_X:_B_X + dyn.STATE_SIZE]
        x[dyn.IDX_Q:dyn.IDX_Q + 4] = q / float(np.linalg.norm(q))
        x[dyn.IDX_W:dyn.IDX_W + 3] = np.asarray(angular_velocity_rad_s, dtype=float)
        self._refresh_specific_force()
        return True

    # ---------------------------------------------------------------- simulation

    def advance(self, n_steps: int, rotor_cmd_rad_s) -> None:
        """Integrate n_steps RK4 steps of dt_s with the rotor command (4,) rad/s held.

        Pass a float64 ndarray (reuse it) for the cheapest call; a caller at every event
        calls advance_steps instead (the same steps without this method's frame).
        """
        if type(rotor_cmd_rad_s) is not np.ndarray:
            rotor_cmd_rad_s = np.asarray(rotor_cmd_rad_s, dtype=np.float64)
        r = _advance(self._buf, n_steps, rotor_cmd_rad_s)
        if r:
            self.finish_touchdown(r, n_steps, rotor_cmd_rad_s)

    def finish_touchdown(self, r: int, n_steps: int, rotor_cmd_rad_s: np.ndarray) -> None:
        """After advance_steps(n_steps, cmd) returned r > 0 (a touchdown at its r-th step):
        log the touchdown and integrate the rest of the n_steps (logging any further one)."""
        while r:
            self.touchdowns.append((float(self._buf[_B_TD_T]), float(self._buf[_B_TD_V])))
            n_steps -= r
            if n_steps <= 0:
                break
            r = _advance(self._buf, n_steps, rotor_cmd_rad_s)

    def _refresh_specific_force(self) -> None:
        """specific_force_view after a change of the state outside advance (reset, hold_by_hand):
        _advance refreshes it itself."""
        _specific_force(self._buf, self._prm, self._buf[_B_SF:_B_SF + 3])

    def specific_force_body_m_s2(self, out: np.ndarray | None = None) -> np.ndarray:
        """What an ideal accelerometer reads now, body frame (hover and resting ≈ [0, 0, g]).

        Pass `out` (float64 (3,), reused) to avoid an allocation. A reader at every step
        takes specific_force_view instead (no call at all).
        """
        if out is None:
            out = np.empty(3)
        _specific_force(self._buf, self._prm, out)
        return out

    def disturbance_wrench(self, t_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(force_world_n, torque_body_nm) of the disturbances at t_s (default: now), for logs."""
        t = self.t_s if t_s is None else float(t_s)
        return self.disturbances.force_world_n(t), self.disturbances.torque_body_nm(t)
