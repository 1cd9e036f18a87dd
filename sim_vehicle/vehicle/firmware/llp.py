"""The emulated AscTec LLP (low-level processor), 1 kHz.

What it does (asctec_protocol.md §3, §4, §6; DESIGN.md §4):

* attitude "data fusion": truth plus modelled bias and noise (`fusion`), seeded;
* motor control: direct motor bytes 1..200 ↔ rpm (``byte = (8 rpm − 8600)/301``, SDK3),
  0 = off; direct commands act only while the motors are on;
* motor start/stop by the stick rule (thrust minimum + full yaw for 0.5 s, then neutral);
* its own attitude controller for attitude commands (CONTROL_LL scaling, protocol.py);
* emergency when the HLP stops commanding a flying vehicle: level attitude, descend at
  1 m/s with a climb-rate controller on its own height estimate, motors off after
  touchdown.

The HLP hands it an `LlCommand` (the SPI exchange of §4, reduced to what matters). No I/O,
no clock: `update(tick, ...)` is the 1 ms mainloop and is called only when something may
change (`needs_tick` says when it must run every tick).
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numba import njit

from onboard.links.asctec import protocol as proto
from onboard.model.airframe import RPM_TO_RAD_S, Airframe
from onboard.model.mixer import mixer_for
from sim_vehicle.vehicle.firmware.settings import LlpSettings, SensorSettings, seconds_to_ticks


class LlpMode(enum.IntEnum):
    OFF = 0          # motors off
    IDLE = 1         # motors on at idle speed, nobody commanding
    DIRECT = 2       # direct motor commands from the HLP
    ATTITUDE = 3     # attitude commands through the LLP controller
    EMERGENCY = 4    # command loss: level descent, then motors off


class CommandKind(enum.IntEnum):
    ATTITUDE = 0
    DIRECT = 1


class LlCommand:
    """What the HLP writes to the LLP every 1 ms (SDK3 LL_CONTROL_INPUT, reduced).

    enabled: the HLP wants control this cycle ("HL control enabled").
    ATTITUDE: roll/pitch (rad), yaw rate (rad/s), thrust (N) and the raw yaw/thrust stick
    counts (for the stick rule). DIRECT: four motor bytes, or exact speeds when the HLP
    does not quantise.
    """
    __slots__ = ("enabled", "kind", "roll_rad", "pitch_rad", "yaw_rate_rad_s", "thrust_n",
                 "yaw_counts", "thrust_counts", "motor_bytes", "rotor_speed_rad_s")

    def __init__(self):
        self.enabled = False
        self.kind = CommandKind.ATTITUDE
        self.roll_rad = 0.0
        self.pitch_rad = 0.0
        self.yaw_rate_rad_s = 0.0
        self.thrust_n = 0.0
        self.yaw_counts = 0
        self.thrust_counts = 0
        self.motor_bytes = (0, 0, 0, 0)
        self.rotor_speed_rad_s: np.ndarray | None = None

    def disable(self) -> None:
        self.enabled = False

    def set_attitude(self, pitch: int, roll: int, yaw: int, thrust: int) -> None:
        """From CONTROL_LL / CTRL_INPUT counts."""
        self.enabled = True
        self.kind = CommandKind.ATTITUDE
        self.roll_rad = roll * proto.STICK_ANGLE_RAD_PER_COUNT
        self.pitch_rad = pitch * proto.STICK_ANGLE_RAD_PER_COUNT
        self.yaw_rate_rad_s = yaw * proto.STICK_YAW_RATE_RAD_S_PER_COUNT
        self.thrust_n = thrust * proto.THRUST_N_PER_COUNT
        self.yaw_counts = yaw
        self.thrust_counts = thrust

    def set_direct(self, motor_bytes, rotor_speed_rad_s=None) -> None:
        self.enabled = True
        self.kind = CommandKind.DIRECT
        self.motor_bytes = tuple(motor_bytes)
        self.rotor_speed_rad_s = rotor_speed_rad_s


class FusionSample:
    """One data-fusion output: Euler angles (rad), body rates (rad/s), specific force
    (m/s², body), height above the boot height (m), climb rate (m/s)."""
    __slots__ = ("roll", "pitch", "yaw", "rates", "accel", "height_m", "climb_rate_m_s")

    def __init__(self, roll, pitch, yaw, rates, accel, height_m, climb_rate_m_s):
        self.roll, self.pitch, self.yaw = roll, pitch, yaw
        self.rates, self.accel = rates, accel
        self.height_m, self.climb_rate_m_s = height_m, climb_rate_m_s


# Sensor constants of _fusion_kernel, in this order (Llp._fusion_constants builds them).
_C_ANGLE_BIAS, _C_GYRO_BIAS, _C_ACCEL_BIAS = 0, 3, 6
_C_ANGLE_NOISE, _C_GYRO_NOISE, _C_ACCEL_NOISE = 9, 10, 11
_C_BOOT_HEIGHT, _C_HEIGHT_BIAS, _C_HEIGHT_NOISE, _C_CLIMB_NOISE = 12, 13, 14, 15
_C_SIZE = 16


# Fusion samples per block of standard normal variates drawn from the LLP's Generator.
_NOISE_ROWS = 64

# Attitude-controller constants of _attitude_torque, in this order (Llp.__init__ builds them).
_K_P, _K_D, _K_JX, _K_JY, _K_JZ = 0, 1, 2, 3, 4

# The LLP's work array, what its kernels read and write: the sensor constants, the last
# fusion sample, the attitude constants, the torque and the noise block (a row of 11
# variates per sample). One array: each array argument of a numba call costs ~600
# instructions of unboxing, and the attitude mode calls a kernel every tick.
_W_C = 0
_W_OUT = _W_C + _C_SIZE                  # 11: roll, pitch, yaw, p, q, r, ax, ay, az, height, climb
_W_K = _W_OUT + 11                       # 5
_W_TAU = _W_K + 5                        # 3
_W_NOISE = _W_TAU + 3                    # _NOISE_ROWS × 11
_W_SIZE = _W_NOISE + 11 * _NOISE_ROWS


@njit(cache=True)
def _fusion_kernel(x, sf, w, row):
    """One fusion sample into w[_W_OUT:]: roll, pitch, yaw, p, q, r, ax, ay, az, height, climb.

    Runs for every IMU packet and every tick of the LLP's own controllers, so the scalar
    arithmetic is compiled; the Euler angles are quaternion.to_euler's. Noise row `row`: the
    sample's 11 standard normal variates (drawn by the caller from the LLP's Generator)."""
    n = w[_W_NOISE + 11 * row:_W_NOISE + 11 * row + 11]
    c = w[_W_C:_W_C + _C_SIZE]
    out = w[_W_OUT:_W_OUT + 11]
    # quaternion.to_euler (B.14), written out: calling it allocates per sample and costs
    # ~25 % of an in-process flight's speed (measured with benchmarks/inprocess_speed.py).
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    e0 = np.arctan2(2.0 * (q0 * q1 + q2 * q3), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3)
    s = 2.0 * (q0 * q2 - q1 * q3)
    s = min(1.0, max(-1.0, s))
    e1 = np.arcsin(s)
    e2 = np.arctan2(2.0 * (q0 * q3 + q1 * q2), q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3)
    ka, kg, kc = c[_C_ANGLE_NOISE], c[_C_GYRO_NOISE], c[_C_ACCEL_NOISE]
    out[0] = e0 + c[_C_ANGLE_BIAS] + ka * n[0]
    out[1] = e1 + c[_C_ANGLE_BIAS + 1] + ka * n[1]
    yaw = e2 + c[_C_ANGLE_BIAS + 2] + ka * n[2]
    out[2] = math.atan2(math.sin(yaw), math.cos(yaw))
    for i in range(3):
        out[3 + i] = x[10 + i] + c[_C_GYRO_BIAS + i] + kg * n[3 + i]
        out[6 + i] = sf[i] + c[_C_ACCEL_BIAS + i] + kc * n[6 + i]
    out[9] = x[2] - c[_C_BOOT_HEIGHT] + c[_C_HEIGHT_BIAS] + c[_C_HEIGHT_NOISE] * n[9]
    out[10] = x[5] + c[_C_CLIMB_NOISE] * n[10]


@njit(cache=True)
def _imu_kernel(x, sf, w, row):
    """A fusion sample into w (_fusion_kernel), returned with the rotor speeds of x: the
    15 values of an IMU packet in one call (no list per sample)."""
    if x.shape[0] < 17:
        raise ValueError("the state must have 17 elements")
    _fusion_kernel(x, sf, w, row)
    out = w[_W_OUT:_W_OUT + 11]
    return (out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8], out[9], out[10],
            x[13], x[14], x[15], x[16])


@njit(cache=True)
def _attitude_torque(w, roll_d, pitch_d, yaw_rate_d, yaw_rate_gain):
    """The attitude controller's torque into w[_W_TAU:] (3,) from the fusion sample in w (as
    _fusion_kernel writes it): PD on roll and pitch, P on yaw rate."""
    f = w[_W_OUT:_W_OUT + 11]
    k = w[_W_K:_W_K + 5]
    tau = w[_W_TAU:_W_TAU + 3]
    kp, kd = k[_K_P], k[_K_D]
    tau[0] = k[_K_JX] * (kp * (roll_d - f[0]) - kd * f[3])
    tau[1] = k[_K_JY] * (kp * (pitch_d - f[1]) - kd * f[4])
    tau[2] = k[_K_JZ] * yaw_rate_gain * (yaw_rate_d - f[5])


@njit(cache=True)
def _fusion_torque(x, sf, w, row, roll_d, pitch_d, yaw_rate_d, yaw_rate_gain):
    """A fusion sample into w and the attitude controller's torque on it: the LLP's every
    tick in attitude mode, one call."""
    _fusion_kernel(x, sf, w, row)
    _attitude_torque(w, roll_d, pitch_d, yaw_rate_d, yaw_rate_gain)


_FLOAT64 = np.dtype(np.float64)


_ATTITUDE, _EMERGENCY, _DIRECT = LlpMode.ATTITUDE, LlpMode.EMERGENCY, LlpMode.DIRECT
_KIND_ATTITUDE, _KIND_DIRECT = CommandKind.ATTITUDE, CommandKind.DIRECT


class Llp:
    def __init__(self, airframe: Airframe, settings: LlpSettings | None = None,
                 sensors: SensorSettings | None = None, *, rng: np.random.Generator | None = None,
                 motors_on: bool = False, boot_height_m: float = 0.0):
        self.airframe = airframe
        self.settings = s = settings or LlpSettings()
        self.sensors = sensors or SensorSettings()
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._mixer = mixer_for(airframe)
        self._boot_height_m = boot_height_m
        self.motors_on = motors_on
        self.mode = LlpMode.IDLE if motors_on else LlpMode.OFF
        self.rotor_command_rad_s = np.zeros(4)
        self._idle = np.full(4, airframe.rotor_speed_idle_rad_s)
        if motors_on:
            self.rotor_command_rad_s[:] = self._idle
        self._hold_ticks = seconds_to_ticks(s.stick_hold_s)
        self._touchdown_ticks = seconds_to_ticks(s.touchdown_time_s)
        self._stick_since: int | None = None
        self._stick_latched = False      # waiting for the yaw stick to return to neutral
        self._touchdown_since: int | None = None
        self._climb_integral = 0.0
        self._climb_ref = 0.0
        self._hover_thrust_n = airframe.mass_kg * airframe.gravity_m_s2
        self._start_emergency = False
        self._last_flying_command = motors_on
        self._motors_on_ticks = 0
        self._last_tick: int | None = None
        self.motor_starts = 0
        self.motor_stops = 0
        self.emergencies = 0
        self.touchdowns = 0
        wn, zeta = s.attitude_natural_frequency_rad_s, s.attitude_damping
        j = airframe.inertia_kg_m2
        # the kernels' work array (_W_*) and the Python side's views of it
        self._work = np.zeros(_W_SIZE)
        k = self._work[_W_K:_W_K + 5]
        k[_K_P], k[_K_D] = wn * wn, 2.0 * zeta * wn
        k[_K_JX], k[_K_JY], k[_K_JZ] = float(j[0]), float(j[1]), float(j[2])
        self._torque = self._work[_W_TAU:_W_TAU + 3]
        # Direct motor bytes -> rotor speeds, converted once per command tuple (the HLP hands
        # the same tuple every tick until the next control packet). In DIRECT mode the rotor
        # command holds these speeds unless it is None (exact speeds, or bytes not in a tuple).
        self._direct_bytes: tuple | None = None
        self._direct_speeds = np.zeros(4)
        # Fusion: the constants follow self.sensors (rebuilt if it is replaced; the boot
        # height is fixed).
        # The noise is drawn _NOISE_ROWS samples at a time, a row per sample: the Generator
        # fills an array in order, so the samples see the same variates as with 11 draws
        # each, for one Generator call per block (the fusion is the Generator's only user).
        self._noise = self._work[_W_NOISE:].reshape(_NOISE_ROWS, 11)
        self._noise_row = _NOISE_ROWS        # next unused row (none drawn yet)
        self._fusion_c = self._work[_W_C:_W_C + _C_SIZE]
        self._fusion_c_for = None

    # ------------------------------------------------------------------ sensing

    def fusion(self, x: np.ndarray, specific_force_body_m_s2) -> FusionSample:
        """Truth + bias + noise. One sample; takes 11 normal variates of the LLP's stream."""
        roll, pitch, yaw, p, q, r, ax, ay, az, h, climb = self.imu_values(x, specific_force_body_m_s2)[:11]
        return FusionSample(roll, pitch, yaw, (p, q, r), (ax, ay, az), h, climb)

    def imu_values(self, x: np.ndarray, specific_force_body_m_s2) -> tuple[float, ...]:
        """One fusion sample as a flat tuple — roll, pitch, yaw, p, q, r, ax, ay, az,
        height, climb — and the four rotor speeds of x (rad/s): what an IMU packet carries
        (the LLP hands the HLP its attitude data and motor speeds)."""
        x, sf, row = self._sample_inputs(x, specific_force_body_m_s2)
        return _imu_kernel(x, sf, self._work, row)

    def _sample_inputs(self, x, sf) -> tuple[np.ndarray, np.ndarray, int]:
        """The fusion kernels' inputs of the next sample, in one call (a sample's hot path):
        x and sf as float64 arrays and the sample's noise row (a new block drawn when all are
        used), with the constants up to date."""
        if self._fusion_c_for is not self.sensors:
            self._fusion_constants()
        row = self._noise_row
        if row == _NOISE_ROWS:
            self._rng.standard_normal(out=self._noise)
            row = 0
        self._noise_row = row + 1
        # `is`: a native float64 array's dtype is this one object (== with a type costs more)
        if type(x) is not np.ndarray or x.dtype is not _FLOAT64:
            x = np.asarray(x, dtype=np.float64)
        if type(sf) is not np.ndarray or sf.dtype is not _FLOAT64:
            sf = np.asarray(sf, dtype=np.float64)
        return x, sf, row

    def _fusion_constants(self) -> None:
        sn = self.sensors
        c = self._fusion_c
        c[_C_ANGLE_BIAS:_C_ANGLE_BIAS + 3] = sn.angle_bias_rad
        c[_C_GYRO_BIAS:_C_GYRO_BIAS + 3] = sn.gyro_bias_rad_s
        c[_C_ACCEL_BIAS:_C_ACCEL_BIAS + 3] = sn.accel_bias_m_s2
        c[_C_ANGLE_NOISE], c[_C_GYRO_NOISE], c[_C_ACCEL_NOISE] = \
            sn.angle_noise_rad, sn.gyro_noise_rad_s, sn.accel_noise_m_s2
        c[_C_BOOT_HEIGHT], c[_C_HEIGHT_BIAS] = self._boot_height_m, sn.height_bias_m
        c[_C_HEIGHT_NOISE], c[_C_CLIMB_NOISE] = sn.height_noise_m, sn.climb_rate_noise_m_s
        self._fusion_c_for = sn

    # ------------------------------------------------------------------ status

    @property
    def needs_tick(self) -> bool:
        """True while a controller or a stick timer runs and must see every 1 ms tick."""
        m = self.mode
        return m == _ATTITUDE or m == _EMERGENCY or self._stick_since is not None

    @property
    def flight_time_s(self) -> int:
        return self._motors_on_ticks // 1000

    @property
    def flight_mode(self) -> int:
        fm = proto.FlightMode.ATTITUDE
        if self.settings.serial_switch_on:
            fm |= proto.FlightMode.SERIAL_ENABLED
        if self.mode in (LlpMode.DIRECT, LlpMode.ATTITUDE):
            fm |= proto.FlightMode.SERIAL_ACTIVE
        if self.mode == LlpMode.EMERGENCY:
            fm |= proto.FlightMode.EMERGENCY
        return fm

    # ------------------------------------------------------------------ mainloop

    def update(self, tick: int, cmd: LlCommand, x: np.ndarray, specific_force) -> None:
        """The 1 ms mainloop at `tick` with the HLP's current command and the truth state.

        `specific_force`: the body specific force of x (3,), read when a controller needs a
        fusion sample.
        """
        self.count_tick(tick)
        if self.mode == _DIRECT and cmd.motor_bytes is self._direct_bytes and cmd.enabled \
                and cmd.kind == _KIND_DIRECT and cmd.rotor_speed_rad_s is None:
            # direct mode holding the bytes its last mainloop applied (the HLP hands the same
            # tuple every tick until the next control packet): no stick rule, the same rotor
            # command; only the clock above moves
            return
        s = self.settings

        # stick rule (attitude commands only: ETH/CCNY send the gesture as CTRL_INPUT)
        if cmd.enabled and cmd.kind == _KIND_ATTITUDE:
            self._stick_rule(tick, cmd.yaw_counts, cmd.thrust_counts)
        else:
            self._stick_since = None
            self._stick_latched = False

        if not self.motors_on:
            self.mode = LlpMode.OFF
            self.rotor_command_rad_s[:] = 0.0
            return

        if cmd.enabled and cmd.kind == _KIND_DIRECT:
            if self.mode != _DIRECT:
                self._enter(LlpMode.DIRECT)
            if cmd.rotor_speed_rad_s is not None:
                self.rotor_command_rad_s[:] = cmd.rotor_speed_rad_s
                self._direct_bytes = None            # the rotor command holds no bytes' speeds
            else:
                b = cmd.motor_bytes
                if b is not self._direct_bytes:      # same tuple: same bytes
                    speeds = self._direct_speeds
                    for i in range(4):
                        # the codec's table: RPM_TO_RAD_S is 1 / RPM_PER_RAD_S to the bit
                        w = proto.MOTOR_BYTE_RAD_S.get(b[i])
                        speeds[i] = proto.rpm_from_motor_byte(b[i]) * RPM_TO_RAD_S if w is None else w
                    self._direct_bytes = b if type(b) is tuple else None
                self.rotor_command_rad_s[:] = self._direct_speeds
            self._last_flying_command = True
            return
        flying_cmd = cmd.enabled and cmd.thrust_counts > s.stick_thrust_min_counts   # (not DIRECT here)
        if cmd.enabled and flying_cmd:
            self._enter(_ATTITUDE)
            self._attitude_control(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rate_rad_s, cmd.thrust_n,
                                   x, specific_force)
            self._last_flying_command = True
            return
        if cmd.enabled:
            # an attitude command at minimum thrust (stick gesture, neutral): idle
            self._enter(LlpMode.IDLE)
            self._last_flying_command = False
            self.rotor_command_rad_s[:] = self._idle
            return

        # nobody commands
        if self.mode != LlpMode.EMERGENCY:
            if self._last_flying_command:
                self._enter(LlpMode.EMERGENCY)
            else:
                fs = None
                if self.mode == LlpMode.IDLE:
                    fs = self.fusion(x, specific_force)
                if fs is not None and fs.climb_rate_m_s < -s.idle_fall_speed_m_s:
                    self._enter(LlpMode.EMERGENCY)
                else:
                    self._enter(LlpMode.IDLE)
                    self.rotor_command_rad_s[:] = self._idle
                    return
        self._emergency(tick, x, specific_force)

    def count_tick(self, tick: int) -> None:
        """The part of the mainloop that every tick runs: the motors-on clock. On its own it
        is the whole mainloop of a tick at which nothing else can change (AutopilotBoard.step)."""
        if self._last_tick is not None and self.motors_on:
            self._motors_on_ticks += tick - self._last_tick
        self._last_tick = tick

    def _enter(self, mode: LlpMode) -> None:
        if mode == self.mode:
            return
        if mode == LlpMode.EMERGENCY:
            self.emergencies += 1
            self._touchdown_since = None
            self._start_emergency = True
        self.mode = mode

    def _set_motors(self, on: bool) -> None:
        if on == self.motors_on:
            return
        self.motors_on = on
        if on:
            self.motor_starts += 1
            self.mode = LlpMode.IDLE
            self.rotor_command_rad_s[:] = self._idle
        else:
            self.motor_stops += 1
            self.mode = LlpMode.OFF
            self.rotor_command_rad_s[:] = 0.0
        self._last_flying_command = False

    def _stick_rule(self, tick: int, yaw: int, thrust: int) -> None:
        s = self.settings
        if self._stick_latched:
            if abs(yaw) <= s.stick_neutral_yaw_counts:
                self._stick_latched = False
            self._stick_since = None
            return
        # the gesture's direction (two properties) only asked at minimum thrust and full yaw
        if thrust <= s.stick_thrust_min_counts and abs(yaw) >= s.stick_full_yaw_counts \
                and (1 if yaw > 0 else -1) == (s.stop_sign if self.motors_on else s.start_sign):
            if self._stick_since is None:
                self._stick_since = tick
            if tick - self._stick_since >= self._hold_ticks:
                self._set_motors(not self.motors_on)
                self._stick_since = None
                self._stick_latched = True
        else:
            self._stick_since = None

    # ------------------------------------------------------------------ controllers

    def _attitude_control(self, roll_d: float, pitch_d: float, yaw_rate_d: float, thrust_n: float,
                          x: np.ndarray | None = None, specific_force=None) -> None:
        """The attitude controller on a new fusion sample of x (when given) or on the last
        one, mixed into the rotor command."""
        yaw_gain = self.settings.yaw_rate_gain_1_s
        if x is None:
            _attitude_torque(self._work, roll_d, pitch_d, yaw_rate_d, yaw_gain)
        else:
            x, sf, row = self._sample_inputs(x, specific_force)
            _fusion_torque(x, sf, self._work, row, roll_d, pitch_d, yaw_rate_d, yaw_gain)
        self._mixer.mix(thrust_n, self._torque, self.rotor_command_rad_s)

    def _emergency(self, tick: int, x: np.ndarray, specific_force) -> None:
        s = self.settings
        fs = self.fusion(x, specific_force)
        af = self.airframe
        ki = s.climb_rate_integral_gain_1_s2
        if self._start_emergency:
            # Bumpless start: the climb-rate reference starts at the current climb rate and
            # the integral at the thrust the rotors were just making (the LLP's own best
            # estimate of hover thrust, right also when the true mass is off the nominal).
            self._start_emergency = False
            self._climb_ref = fs.climb_rate_m_s
            w = self.rotor_command_rad_s
            tilt0 = max(math.cos(fs.roll) * math.cos(fs.pitch), 0.5)
            hover = af.thrust_coeff_n_per_rad_s2 * float(w @ w) * tilt0
            weight = af.mass_kg * af.gravity_m_s2
            if hover < 0.5 * weight:          # e.g. falling from idle: the nominal weight
                hover = weight
            self._hover_thrust_n = hover
            self._climb_integral = ((hover / af.mass_kg - af.gravity_m_s2) / ki) if ki > 0 else 0.0
        step = s.emergency_accel_m_s2 * 0.001
        target = -s.emergency_descent_m_s
        self._climb_ref += max(-step, min(step, target - self._climb_ref))
        err = self._climb_ref - fs.climb_rate_m_s
        self._climb_integral += err * 0.001
        # keep the integral's authority to ±0.5 g (anti wind-up)
        lim = 0.5 * af.gravity_m_s2 / max(s.climb_rate_integral_gain_1_s2, 1e-9)
        self._climb_integral = max(-lim, min(lim, self._climb_integral))
        acc = af.gravity_m_s2 + s.climb_rate_gain_1_s * err + s.climb_rate_integral_gain_1_s2 * self._climb_integral
        tilt = max(math.cos(fs.roll) * math.cos(fs.pitch), 0.5)
        thrust = max(af.mass_kg * acc / tilt, 0.0)
        self._attitude_control(0.0, 0.0, 0.0, thrust)        # on fs
        # touchdown: not moving vertically while asking for clearly less than the thrust
        # that held the vehicle (on the ground the climb-rate error pulls the thrust down)
        if abs(fs.climb_rate_m_s) < s.touchdown_speed_m_s and \
                thrust < s.touchdown_thrust_fraction * self._hover_thrust_n:
            if self._touchdown_since is None:
                self._touchdown_since = tick
            elif tick - self._touchdown_since >= self._touchdown_ticks:
                self.touchdowns += 1
                self._set_motors(False)
        else:
            self._touchdown_since = None
