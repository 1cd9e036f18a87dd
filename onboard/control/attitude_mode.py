"""Attitude command mode: a law's desired attitude and thrust as an LLP attitude command.

In the `attitude` command mode (CONTROL_LL, the stock ETH asctec_hl firmware's packet) the
ground computer no longer sends torques: the LLP's own 1 kHz attitude controller tracks a
roll, a pitch, a yaw *rate* and a collective thrust. Every law already computes what its
translational part wants — the thrust f and the desired attitude q_d (the thrust direction
b3_d = R(q_d) e3 of the path laws, (3.25)/(3.26) with the x/y coupling of docs/control.md
§3) — so this class only re-expresses (q_d, f) in the LLP's terms:

* roll and pitch: the Z-Y-X roll and pitch that point the body z axis along b3_d at the
  vehicle's *present* heading (the LLP levels about its own yaw, so a yaw error must not
  rotate the tilt direction);
* yaw rate: the law's feed-forward yaw rate plus a proportional loop on the heading error
  (the LLP only takes a yaw rate);
* thrust: f, saturated to the packet's 0..20 N.

Everything saturates at the packet's limits (±51.2° tilt, the yaw rate at ETH's ±204 °/s
command clamp, 0..20 N); the codec (protocol.ControlLL) does the same, so nothing ever
wraps. Pure: no I/O, no clock (the PX4 pattern); the onboard node calls it for every
control action when the mode is `attitude`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from onboard.links.asctec import protocol as hl
from onboard.model import quaternion as quat

COMMAND_MODES = ("thrust-torque", "attitude")

MAX_TILT_RAD = hl.STICK_MAX * math.radians(hl.ETH_K_STICK / 1000.0)            # 51.175°
MAX_YAW_RATE_RAD_S = hl.STICK_YAW_CMD_MAX * math.radians(hl.ETH_K_STICK_YAW / 1000.0)  # 204°/s


class CommandModeError(ValueError):
    """An unknown command mode name."""


def check_command_mode(name: str) -> str:
    if name not in COMMAND_MODES:
        raise CommandModeError(f"unknown command mode {name!r} (choose from {', '.join(COMMAND_MODES)})")
    return name


@dataclasses.dataclass(frozen=True)
class AttitudeSetpoint:
    roll_rad: float
    pitch_rad: float
    yaw_rate_rad_s: float
    thrust_n: float

    def packet(self) -> hl.ControlLL:
        return hl.ControlLL(roll_rad=self.roll_rad, pitch_rad=self.pitch_rad,
                            yaw_rate_rad_s=self.yaw_rate_rad_s, thrust_n=self.thrust_n)


class AttitudeCommander:
    """(q_d, f, ω_d) of a law's Command → (roll, pitch, yaw rate, thrust) for the LLP.

    `yaw_gain_1_s`: the heading loop, ψ̇_cmd = ψ̇_ff + k_ψ wrap(ψ_d − ψ). 2 1/s sits below
    the emulated LLP's yaw-rate loop (4 1/s, sim_vehicle/vehicle/firmware/settings.py) so the two do
    not fight, and turns a 10° heading error into 20 °/s.
    """

    def __init__(self, yaw_gain_1_s: float = 2.0, lead_s: float = 0.2, max_tilt_rad: float = MAX_TILT_RAD,
                 max_yaw_rate_rad_s: float = MAX_YAW_RATE_RAD_S,
                 max_thrust_n: float = hl.THRUST_FULL_SCALE_N):
        if not (math.isfinite(yaw_gain_1_s) and yaw_gain_1_s >= 0.0):
            raise ValueError(f"yaw_gain_1_s must be finite and >= 0 (got {yaw_gain_1_s!r})")
        if not (math.isfinite(lead_s) and lead_s >= 0.0):
            raise ValueError(f"lead_s must be finite and >= 0 (got {lead_s!r})")
        self.yaw_gain_1_s = float(yaw_gain_1_s)
        self.lead_s = float(lead_s)
        self.max_tilt_rad = float(max_tilt_rad)
        self.max_yaw_rate_rad_s = float(max_yaw_rate_rad_s)
        self.max_thrust_n = float(max_thrust_n)

    def setpoint(self, q_now, q_d, thrust_n: float, yaw_rate_ff_rad_s: float = 0.0,
                 tilt_rate_ff_rad_s=(0.0, 0.0)) -> AttitudeSetpoint:
        """The LLP command that points b3 along R(q_d) e3 at the heading of `q_now`;
        `tilt_rate_ff_rad_s`: the law's planned roll and pitch rates, added as a lead of
        `lead_s` (below)."""
        q_now = np.asarray(q_now, dtype=float)
        q_d = np.asarray(q_d, dtype=float)
        yaw = float(quat.to_euler(q_now)[2])
        yaw_d = float(quat.to_euler(q_d)[2])
        b3 = quat.rotation_matrix(q_d)[:, 2]
        # b3 in the frame of the present heading: Rz(−ψ) b3
        c, s = math.cos(yaw), math.sin(yaw)
        bx = c * b3[0] + s * b3[1]
        by = -s * b3[0] + c * b3[1]
        bz = b3[2]
        # R = Rz(ψ) Ry(θ) Rx(φ): third column at ψ = 0 is [cφ sθ, −sφ, cφ cθ]
        roll = -math.asin(max(-1.0, min(1.0, by)))
        pitch = math.atan2(bx, bz)
        # Lead: the LLP's PD loop θ̈ = ω_n²(θ_c − θ) − 2ζω_n θ̇ tracks a moving θ_d without lag
        # when θ_c = θ_d + (2ζ/ω_n) θ̇_d (+ θ̈_d/ω_n², left out: the laws give no ω̇_d). With the
        # emulated LLP's ω_n = 8 rad/s, ζ = 0.8 that is 0.2 s; 0 turns it off.
        roll += self.lead_s * float(tilt_rate_ff_rad_s[0])
        pitch += self.lead_s * float(tilt_rate_ff_rad_s[1])
        roll, pitch = self._limit_tilt(roll, pitch)
        err = math.atan2(math.sin(yaw_d - yaw), math.cos(yaw_d - yaw))
        rate = float(yaw_rate_ff_rad_s) + self.yaw_gain_1_s * err
        rate = max(-self.max_yaw_rate_rad_s, min(self.max_yaw_rate_rad_s, rate))
        f = float(thrust_n) if math.isfinite(thrust_n) else 0.0
        f = max(0.0, min(self.max_thrust_n, f))
        return AttitudeSetpoint(roll, pitch, rate, f)

    def _limit_tilt(self, roll: float, pitch: float) -> tuple[float, float]:
        # Scale both angles together so the tilt direction survives the saturation.
        m = max(abs(roll), abs(pitch))
        if m > self.max_tilt_rad:
            k = self.max_tilt_rad / m
            return roll * k, pitch * k
        return roll, pitch

    def from_command(self, cmd, state, fallback_q_d=None) -> AttitudeSetpoint:
        """For a law's Command at the estimate `state`: q_d is the command's desired attitude
        (`fallback_q_d`, then level at the present heading, when the law gives none — the
        mocap-loss descent)."""
        q_d = cmd.desired_quaternion
        if q_d is None:
            q_d = fallback_q_d
        if q_d is None:
            yaw = float(quat.to_euler(state.quaternion)[2])
            q_d = quat.from_euler(0.0, 0.0, yaw)
        w = cmd.desired_angular_velocity_rad_s
        ff = 0.0
        tilt_ff = (0.0, 0.0)
        if w is not None:
            tilt_ff = (float(w[0]), float(w[1]))
            # ω_d is a body rate, and the LLP's yaw loop compares its command with the body
            # z rate r: the law's planned r is the feed-forward
            ff = float(w[2])
        return self.setpoint(state.quaternion, q_d, float(cmd.thrust_n), ff, tilt_ff)
