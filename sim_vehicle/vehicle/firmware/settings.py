"""Settings of the emulated AscTec microcontrollers, with their defaults and sources.

Every default is either taken from a public firmware (asctec_protocol.md names them) or
chosen here and documented in docs/asctec_link.md. Times are seconds in the API; the
firmware runs on a 1 ms tick and rounds them to whole ticks.
"""

from __future__ import annotations

import dataclasses
import math

STICK_DIRECTIONS = ("left", "right")


def _check(cond: bool, name: str, value, rule: str) -> None:
    if not cond:
        raise ValueError(f"{name} {rule} (got {value!r})")


@dataclasses.dataclass(frozen=True)
class SensorSettings:
    """The LLP's attitude "data fusion" output = truth + bias + white noise (1σ values).

    Applied to what the LLP's own controllers see and to what the HLP streams in IMU
    packets. Defaults are small MEMS-grade numbers (sim_vehicle.experiments.scenario.ImuSettings uses
    the same gyro and accelerometer values).
    """
    angle_noise_rad: float = 0.002            # roll, pitch, yaw (≈ 0.1°)
    angle_bias_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_noise_rad_s: float = 0.002
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_noise_m_s2: float = 0.05
    accel_bias_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    height_noise_m: float = 0.02              # pressure height after fusion
    height_bias_m: float = 0.0
    climb_rate_noise_m_s: float = 0.05

    def __post_init__(self):
        for name in ("angle_noise_rad", "gyro_noise_rad_s", "accel_noise_m_s2", "height_noise_m",
                     "climb_rate_noise_m_s"):
            v = getattr(self, name)
            _check(math.isfinite(v) and v >= 0.0, f"SensorSettings.{name}", v, "must be finite and >= 0")
        for name in ("angle_bias_rad", "gyro_bias_rad_s", "accel_bias_m_s2"):
            v = getattr(self, name)
            _check(len(v) == 3 and all(math.isfinite(c) for c in v), f"SensorSettings.{name}", v,
                   "must be 3 finite numbers")

    @classmethod
    def noiseless(cls) -> "SensorSettings":
        return cls(0.0, (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class LlpSettings:
    """Low-level processor.

    Stick rule (asctec_protocol.md §6): thrust at minimum plus full yaw held for
    `stick_hold_s` toggles the motors; the stick must return to neutral before the next
    gesture. Sources disagree on the direction (AscTec: full left starts, full right stops;
    ETH and CCNY use one direction for both). Default: full *left* for both (CCNY's
    ``yaw = -2047`` in the LLP's NED sign is a left stick; "left" starts in AscTec's rule
    too). "left" is a positive yaw stick in Tandem's signs (counter-clockwise).
    """
    stick_hold_s: float = 0.5
    stick_start_yaw: str = "left"
    stick_stop_yaw: str = "left"
    stick_full_yaw_counts: int = 2000         # |yaw| >= this is "full" (ETH clamps commands to 1700)
    stick_neutral_yaw_counts: int = 200       # |yaw| <= this is "neutral"
    stick_thrust_min_counts: int = 50         # thrust <= this is "minimum" (≈ 0.24 N)
    # Attitude controller for CONTROL_LL commands and the emergency descent: PD on roll and
    # pitch (angular-acceleration form, natural frequency and damping), P on yaw rate.
    attitude_natural_frequency_rad_s: float = 8.0
    attitude_damping: float = 0.8
    yaw_rate_gain_1_s: float = 4.0
    # Emergency (command loss; asctec_protocol.md §6): level, descend at 1 m/s on the LLP's
    # own height estimate, motors off after touchdown.
    emergency_descent_m_s: float = 1.0
    emergency_accel_m_s2: float = 2.0         # the climb-rate reference ramps to −1 m/s at this rate
    climb_rate_gain_1_s: float = 5.0
    climb_rate_integral_gain_1_s2: float = 3.0
    touchdown_speed_m_s: float = 0.3          # |climb rate| below this ...
    touchdown_thrust_fraction: float = 0.85   # ... and thrust below this × the hover thrust ...
    touchdown_time_s: float = 0.5             # ... for this long = on the ground
    idle_fall_speed_m_s: float = 0.5          # idle motors and sinking faster: emergency
    serial_switch_on: bool = True             # the R/C "serial interface" switch (§6)
    battery_v: float = 11.1                   # 3S LiPo, reported in STATUS

    def __post_init__(self):
        for name in ("stick_start_yaw", "stick_stop_yaw"):
            v = getattr(self, name)
            _check(v in STICK_DIRECTIONS, f"LlpSettings.{name}", v, f"must be one of {STICK_DIRECTIONS}")
        _check(0.0 < self.stick_hold_s <= 10.0, "LlpSettings.stick_hold_s", self.stick_hold_s, "must be in (0, 10]")
        _check(0 < self.stick_full_yaw_counts <= 2047, "LlpSettings.stick_full_yaw_counts",
               self.stick_full_yaw_counts, "must be 1..2047")
        _check(0 <= self.stick_neutral_yaw_counts < self.stick_full_yaw_counts,
               "LlpSettings.stick_neutral_yaw_counts", self.stick_neutral_yaw_counts,
               "must be >= 0 and below stick_full_yaw_counts")
        for name in ("attitude_natural_frequency_rad_s", "attitude_damping", "yaw_rate_gain_1_s",
                     "emergency_descent_m_s", "emergency_accel_m_s2", "climb_rate_gain_1_s", "touchdown_speed_m_s",
                     "touchdown_thrust_fraction", "touchdown_time_s", "idle_fall_speed_m_s"):
            v = getattr(self, name)
            _check(math.isfinite(v) and v > 0.0, f"LlpSettings.{name}", v, "must be finite and > 0")
        _check(math.isfinite(self.climb_rate_integral_gain_1_s2) and self.climb_rate_integral_gain_1_s2 >= 0,
               "LlpSettings.climb_rate_integral_gain_1_s2", self.climb_rate_integral_gain_1_s2, "must be >= 0")

    @property
    def start_sign(self) -> int:
        return 1 if self.stick_start_yaw == "left" else -1

    @property
    def stop_sign(self) -> int:
        return 1 if self.stick_stop_yaw == "left" else -1


@dataclasses.dataclass(frozen=True)
class HlpSettings:
    """High-level processor (the user firmware speaking the ETH-style link).

    Defaults: IMU 20 ms and STATUS 500 ms (ETH HLI_DEFAULT_PERIOD_IMU, sdk.c's 500-loop
    status), TIMESYNC every 2 s (sdk.c). Command loss: control is dropped when no control
    packet came for more than `command_timeout_s` (ETH: ≤ 300 ms through its 100 ms validity
    windows) and taken back after `resume_after_s` of packets with no gap longer than
    `resume_max_gap_s` (ETH: three good 100 ms windows). The motor start/stop sequence
    holds the stick for at most `motor_sequence_timeout_s` (ETH: 1.5 s).
    """
    imu_period_ms: int = 20
    status_period_ms: int = 500
    timesync_period_ms: int = 2000
    command_timeout_s: float = 0.3
    resume_after_s: float = 0.3
    resume_max_gap_s: float = 0.1
    motor_sequence_timeout_s: float = 1.5
    quantize_motor_commands: bool = True      # direct motor bytes 1..200 (≈ 37.6 rpm steps)
    cpu_load_percent: int = 20
    # Injected faults (test aids for the bench check, `sim_vehicle serve --fault`; all off on
    # a healthy vehicle): IMU packets with roll/pitch (and their rates) swapped; the IMU
    # period of SUBSCRIPTION ignored (the IMU stays at its default period); this fraction of
    # downlink frames sent with a corrupted CRC.
    fault_swap_roll_pitch: bool = False
    fault_ignore_imu_subscription: bool = False
    fault_crc_error_rate: float = 0.0

    def __post_init__(self):
        for name in ("imu_period_ms", "status_period_ms", "timesync_period_ms"):
            v = getattr(self, name)
            _check(isinstance(v, int) and 0 <= v <= 0xFFFF, f"HlpSettings.{name}", v, "must be 0..65535 ms")
        _check(math.isfinite(self.fault_crc_error_rate) and 0.0 <= self.fault_crc_error_rate <= 1.0,
               "HlpSettings.fault_crc_error_rate", self.fault_crc_error_rate, "must be in [0, 1]")
        for name in ("command_timeout_s", "resume_after_s", "resume_max_gap_s", "motor_sequence_timeout_s"):
            v = getattr(self, name)
            _check(math.isfinite(v) and v >= 0.001, f"HlpSettings.{name}", v, "must be >= 0.001 s")


@dataclasses.dataclass(frozen=True)
class FirmwareSettings:
    llp: LlpSettings = dataclasses.field(default_factory=LlpSettings)
    hlp: HlpSettings = dataclasses.field(default_factory=HlpSettings)
    sensors: SensorSettings = dataclasses.field(default_factory=SensorSettings)


def seconds_to_ticks(s: float) -> int:
    """Whole 1 ms ticks (rounded to the nearest)."""
    return int(round(s * 1000.0))
