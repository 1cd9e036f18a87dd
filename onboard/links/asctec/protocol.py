"""The one codec of the HLP ground link (XBee, 57600 baud), used by both ends.

The onboard driver encodes uplink packets and parses the downlink with this module; the
emulated HLP (sim_vehicle/vehicle/firmware/hlp.py) parses the uplink and encodes the downlink with
the same functions, so the wire format is written exactly once (DESIGN.md §2).

Framing (asctec_protocol.md §5, ETH asctec_hl: ``asctec_hl_interface/src/comm.cpp`` and
``asctec_hl_firmware/uart.c``)::

    ground -> HLP:  'a' '*' '>' | u8 N | u8 type | u8 flag | payload[N] | u16 crc(type, flag, payload)
    HLP -> ground:  0xFF 0x09   | u8 N | u8 type |          payload[N] | u16 crc(type, payload)

N is the payload length only (ETH ``serializePacket`` writes ``tx_buffer_[3] = packet_size``);
the "start motors" example ``61 2A 3E 01 09 00 01 64 4B`` is N = 1, type 0x09, flag 0,
payload 01, CRC 0x4B64. The CRC is the AscTec CRC-16 of §2 (init 0x00FF, sent low byte
first). Flag bit 0 asks for an ACK (type 0x11) that echoes the whole flag byte (uart.c).
All multi-byte fields are little-endian.

Packet dataclasses hold SI values in Tandem's frames (world z up; body x forward, y left,
z up — the same "ENU/FLU" convention the ETH HLP firmware uses on this link, sdk.c
``sendImuData``); the integer wire units are converted here and nowhere else. The layouts,
units and the Tandem extension packet CONTROL_THRUST_TORQUE (type 0x30) are documented in
docs/asctec_link.md.

Parsing is streaming (`FrameParser.feed`) and never raises on bad input: garbage is
skipped, and frames with a bad CRC, an impossible length, an unknown type or an
out-of-range value are counted and dropped.
"""

from __future__ import annotations

import binascii
import dataclasses
import math
import struct
from typing import ClassVar

from onboard.links.asctec.imu_kernel import imu_telemetry_counts

# --------------------------------------------------------------------------- CRC (§2)

CRC_INIT = 0x00FF


# The AscTec update (CCNY crc16.cpp, ETH uart.c) is crc' = (crc >> 8) ^ T[(crc ^ b) & 0xFF]
# with T[d] = (t << 8) ^ (t >> 4) ^ (t << 3), t = (d ^ (d << 4)) & 0xFF: the reflected
# CRC-16 with polynomial 0x8408, i.e. the bit-reflected form of CRC-16/CCITT (0x1021),
# which the standard library computes in C with a 256-entry table (binascii.crc_hqx).
# Reflecting the input bytes, the initial value and the result turns one into the other
# exactly: crc16(d, c) = rev16(crc_hqx(rev8(d), rev16(c))). Every frame of both directions
# is checked or signed that way (the encoders and FrameParser apply the identity to reflected
# bytes themselves); this costs ~0.3 µs per frame against ~3 µs for a numba call (whose
# dispatch dominates on 20..70-byte frames). Tests check it against crc16_bitwise.
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_crc_hqx = binascii.crc_hqx


def _rev16(c: int) -> int:
    """The 16 bits of c in reverse order."""
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


_REV_CRC_INIT = _rev16(CRC_INIT)


def crc16(data, crc: int = CRC_INIT) -> int:
    """AscTec CRC-16 (asctec_protocol.md §2): '123456789' -> 0x9DB8, 16 zero bytes -> 0xBA19.

    `crc` continues a running CRC, as the ETH firmware does over type, flag and payload.
    `data`: bytes, bytearray or any buffer of bytes.
    """
    if type(data) is not bytes and type(data) is not bytearray:
        data = bytes(memoryview(data).cast("B"))
    return _rev16(_crc_hqx(data.translate(_REV8), _rev16(crc & 0xFFFF)))


def crc16_bitwise(data, crc: int = CRC_INIT) -> int:
    """The reference per-byte formula of §2, kept to test crc16 against."""
    for b in data:
        t = (b ^ (crc & 0xFF)) & 0xFF
        t = (t ^ (t << 4)) & 0xFF
        crc = (((t << 8) | (crc >> 8)) ^ (t >> 4) ^ (t << 3)) & 0xFFFF
    return crc


# --------------------------------------------------------------------------- wire constants

UPLINK_HEADER = b"a*>"          # 0x61 0x2A 0x3E
DOWNLINK_HEADER = b"\xff\x09"
ACK_REQUEST = 0x01              # flag bit 0 (ETH HLI_COMM_ACK)

TYPE_IMU = 0x01
TYPE_STATUS = 0x02
TYPE_CONTROL_LL = 0x06
TYPE_POSITION_UPDATE = 0x08
TYPE_MOTORS = 0x09
TYPE_BAUDRATE = 0x0A
TYPE_TIMESYNC = 0x0C
TYPE_SUBSCRIPTION = 0x0F
TYPE_ACK = 0x11
TYPE_CONTROL_THRUST_TORQUE = 0x30   # Tandem extension; ETH uses 0x01..0x13

# Scalings (asctec_protocol.md §3-§5; ETH helper.h and hl_interface.cpp).
G_PER_MG_M_S2 = 9.81e-3                        # ETH ASCTEC_ACC_TO_SI: 1 mg = 9.81e-3 m/s²
RATE_RAD_S_PER_COUNT = math.radians(0.015)     # gyro: 0.015 °/s per count
ANGLE_RAD_PER_COUNT = math.radians(0.01)       # roll/pitch/yaw: 0.01 °
STICK_ANGLE_RAD_PER_COUNT = math.radians(0.025)     # ETH k_stick = 25: 2047 counts = 51.2°
STICK_YAW_RATE_RAD_S_PER_COUNT = math.radians(0.12)  # ETH k_stick_yaw = 120: 2047 = 245.6 °/s
STICK_MAX = 2047
STICK_YAW_CMD_MAX = 1700       # ETH clamps yaw to ±1700 so that a command cannot toggle motors
# Thrust: ETH hl_interface.cpp sendAccCommandLL sends z·4096 for z = 0..1 and clamps to
# 0..4096, so 4096 counts are full scale (the LLP's CTRL_INPUT reads 0..4095 = 0..100 %);
# full scale is 20 N (SDK3, asctec_protocol.md §3).
THRUST_COUNTS_MAX = 4096
THRUST_FULL_SCALE_N = 20.0
THRUST_N_PER_COUNT = THRUST_FULL_SCALE_N / THRUST_COUNTS_MAX
# ETH's k_stick / k_stick_yaw defaults (hl_interface.cpp: pnh_.param("k_stick", k_stick_, 25),
# ("k_stick_yaw", k_stick_yaw_, 120)): count = angle_deg·1000/k_stick, rate_deg_s·1000/k_stick_yaw.
ETH_K_STICK = 25
ETH_K_STICK_YAW = 120

# Direct motor command bytes (asctec_protocol.md §5, SDK3): byte = (8 rpm − 8600) / 301,
# 1..200 ↔ 1112.6..8600 rpm, 0 = off. Telemetry reports a rotor below 1000 rpm as 0 ("off",
# §6: motors count as running above ~1000 rpm).
MOTOR_BYTE_MIN = 1
MOTOR_BYTE_MAX = 200
MOTOR_RUNNING_RPM = 1000.0
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


def motor_byte_from_rpm(rpm: float) -> int:
    """Direct motor command byte for a rotor speed, clamped to 1..200 (never 0: off)."""
    if not rpm == rpm:  # NaN
        return MOTOR_BYTE_MIN
    b = round((8.0 * rpm - 8600.0) / 301.0)
    return MOTOR_BYTE_MIN if b < MOTOR_BYTE_MIN else MOTOR_BYTE_MAX if b > MOTOR_BYTE_MAX else int(b)


def rpm_from_motor_byte(b: int) -> float:
    """Rotor speed commanded by a direct motor byte; 0 means off (0 rpm)."""
    if b <= 0:
        return 0.0
    b = MOTOR_BYTE_MAX if b > MOTOR_BYTE_MAX else b
    return (301.0 * b + 8600.0) / 8.0


def _telemetry_motor_byte(rad_s: float) -> int:
    """A telemetry motor byte: 0 (off) below MOTOR_RUNNING_RPM, else the command byte. The
    IMU encoder's compiled path applies the same rule (imu_kernel._motor_byte)."""
    rpm = rad_s * RPM_PER_RAD_S
    if not rpm >= MOTOR_RUNNING_RPM:         # also NaN
        return 0
    return motor_byte_from_rpm(rpm)


# Rotor speed (rad/s) of each motor byte 0..255, as rpm_from_motor_byte(b) / RPM_PER_RAD_S
# computes it (same operations, so the same floats): a lookup instead of a call per motor, for
# the telemetry decoder and for the emulated LLP's direct motor commands.
MOTOR_BYTE_RAD_S = {b: rpm_from_motor_byte(b) * (1.0 / RPM_PER_RAD_S) for b in range(256)}
# IMU scalings, SI -> counts
_IMU_K_ACC = 1.0 / G_PER_MG_M_S2
_IMU_K_RATE = 1.0 / RATE_RAD_S_PER_COUNT
_IMU_K_ANGLE = 1.0 / ANGLE_RAD_PER_COUNT


class BadValue(ValueError):
    """A frame's CRC was right but a field is out of range; the frame is dropped."""


def _clamp_int(v: float, lo: int, hi: int) -> int:
    i = round(v)
    return lo if i < lo else hi if i > hi else int(i)


_F32 = struct.Struct("<f")


def _f32(v: float) -> float:
    """`v` rounded to float32 (saturating at the float32 range), as a ROS float32 field holds it."""
    if abs(v) > 3.4e38:
        v = math.copysign(3.4e38, v)
    return _F32.unpack(_F32.pack(v))[0]


def _trunc_clamp(v: float, lo: int, hi: int) -> int:
    # C's (short) conversion truncates toward zero; saturate in float first, never wrap.
    if v <= lo:
        return lo
    if v >= hi:
        return hi
    return int(v)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _wrap_pi(a: float) -> float:
    # (-π, π], ETH hl_interface.cpp: "if (yaw > M_PI) yaw -= 2 * M_PI"
    return a - 2.0 * math.pi if a > math.pi else a


# --------------------------------------------------------------------------- packets
# Each class: TYPE, LENGTHS (accepted payload lengths), payload() -> bytes, decode(buf, off, n).


@dataclasses.dataclass(slots=True)
class ControlLL:
    """0x06 CONTROL_LL (ETH HLI_CMD_LL): attitude command through the LLP's own controller.

    Wire: i16 pitch, i16 roll, i16 yaw, i16 thrust. Angles 0.025°/count (±2047 ≈ ±51.2°),
    yaw *rate* 0.12 °/s per count (±2047 ≈ ±245.6 °/s), thrust 0..4096 = 0..20 N. Signs:
    right-hand rule about Tandem body axes (positive pitch = nose down, positive yaw rate =
    counter-clockwise seen from above); roll/pitch as in quaternion.from_euler.
    Encoding clamps to the ranges (the yaw rate to ±1700 counts, ETH's guard against
    toggling the motors by a stick command); decoding rejects counts outside ±2047 / 0..4096.
    """
    TYPE: ClassVar[int] = TYPE_CONTROL_LL
    LENGTHS: ClassVar[tuple[int, ...]] = (8,)
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    thrust_n: float = 0.0

    _S: ClassVar[struct.Struct] = struct.Struct("<hhhh")

    def counts(self) -> tuple[int, int, int, int]:
        """(pitch, roll, yaw, thrust) wire counts, computed as ETH's asctec_hl_interface
        computes them (hl_interface.cpp ``sendAccCommandLL``): the value as the float32 of the
        ROS message, then ``(short)(v·180/π·1000/k)`` — truncation toward zero, in double
        precision — and the clamp. Unlike ETH, which casts to short before clamping (an
        angle beyond ±819° wraps) and drops a thrust above full scale, this saturates."""
        if not _finite(self.roll_rad, self.pitch_rad, self.yaw_rate_rad_s, self.thrust_n):
            raise ValueError(f"CONTROL_LL values must be finite: {self}")
        k = 180.0 / math.pi * 1000.0
        return (_trunc_clamp(_f32(self.pitch_rad) * k / ETH_K_STICK, -STICK_MAX, STICK_MAX),
                _trunc_clamp(_f32(self.roll_rad) * k / ETH_K_STICK, -STICK_MAX, STICK_MAX),
                _trunc_clamp(_f32(self.yaw_rate_rad_s) * k / ETH_K_STICK_YAW,
                             -STICK_YAW_CMD_MAX, STICK_YAW_CMD_MAX),
                _trunc_clamp(_f32(self.thrust_n / THRUST_FULL_SCALE_N) * 4096.0, 0, THRUST_COUNTS_MAX))

    def payload(self) -> bytes:
        return self._S.pack(*self.counts())

    @classmethod
    def decode(cls, buf, off: int, n: int) -> "ControlLL":
        pitch, roll, yaw, thrust = cls._S.unpack_from(buf, off)
        if not (-STICK_MAX <= pitch <= STICK_MAX and -STICK_MAX <= roll <= STICK_MAX
                and -STICK_MAX <= yaw <= STICK_MAX and 0 <= thrust <= THRUST_COUNTS_MAX):
            raise BadValue(f"CONTROL_LL counts out of range: {pitch}, {roll}, {yaw}, {thrust}")
        return cls.from_counts(pitch, roll, yaw, thrust)

    @classmethod
    def from_counts(cls, pitch: int, roll: int, yaw: int, thrust: int) -> "ControlLL":
        return cls(roll_rad=roll * STICK_ANGLE_RAD_PER_COUNT,
                   pitch_rad=pitch * STICK_ANGLE_RAD_PER_COUNT,
                   yaw_rate_rad_s=yaw * STICK_YAW_RATE_RAD_S_PER_COUNT,
                   thrust_n=thrust * THRUST_N_PER_COUNT)


@dataclasses.dataclass(slots=True)
class PositionUpdate:
    """0x08 POSITION_UPDATE (ETH EXT_POSITION, extPositionCtrl.h), 31 bytes.

    Wire: i32 x, y, z mm; i32 heading 0.001° (0..360000, counter-clockwise from x);
    i16 vx, vy, vz mm/s; u16 bitfield; u8 qual x, y, z, vx, vy, vz (0..100); u8 count.
    World frame x, y, z up (ETH: "ENU, x front, y left, z up"). Tandem's HLP accepts and
    counts it but does not use it (the thesis' estimator runs on the ground computer).
    """
    TYPE: ClassVar[int] = TYPE_POSITION_UPDATE
    LENGTHS: ClassVar[tuple[int, ...]] = (31,)
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_rad: float = 0.0
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bitfield: int = 0
    quality: tuple[int, int, int, int, int, int] = (100, 100, 100, 100, 100, 100)
    count: int = 0

    _S: ClassVar[struct.Struct] = struct.Struct("<iiiihhhH7B")

    def payload(self) -> bytes:
        p, v = self.position_m, self.velocity_m_s
        if not _finite(*p, *v, self.heading_rad):
            raise ValueError(f"POSITION_UPDATE values must be finite: {self}")
        heading = round(math.degrees(self.heading_rad) * 1000.0) % 360000
        i32 = (-2 ** 31, 2 ** 31 - 1)
        return self._S.pack(*(_clamp_int(c * 1000.0, *i32) for c in p), heading,
                            *(_clamp_int(c * 1000.0, -32768, 32767) for c in v),
                            self.bitfield & 0xFFFF, *(int(q) & 0xFF for q in self.quality),
                            self.count & 0xFF)

    @classmethod
    def decode(cls, buf, off: int, n: int) -> "PositionUpdate":
        x, y, z, h, vx, vy, vz, bits, q1, q2, q3, q4, q5, q6, count = cls._S.unpack_from(buf, off)
        if not 0 <= h < 360000:
            raise BadValue(f"POSITION_UPDATE heading out of range: {h}")
        return cls((x * 1e-3, y * 1e-3, z * 1e-3), _wrap_pi(math.radians(h * 1e-3)),
                   (vx * 1e-3, vy * 1e-3, vz * 1e-3), bits, (q1, q2, q3, q4, q5, q6), count)


@dataclasses.dataclass(slots=True)
class Motors:
    """0x09 MOTORS (ETH HLI_MOTORS): u8 1 = start, 0 = stop; any other value is rejected."""
    TYPE: ClassVar[int] = TYPE_MOTORS
    LENGTHS: ClassVar[tuple[int, ...]] = (1,)
    start: bool = False

    def payload(self) -> bytes:
        return b"\x01" if self.start else b"\x00"

    @classmethod
    def decode(cls, buf, off: int, n: int) -> "Motors":
        v = buf[off]
        if v > 1:
            raise BadValue(f"MOTORS value must be 0 or 1 (got {v})")
        return cls(start=v == 1)


@dataclasses.dataclass(slots=True)
class Baudrate:
    """0x0A BAUDRATE (ETH HLI_BAUDRATE): u32 state, u32 baudrate. ETH's ground node sends it
    with an ACK request to check the connection; Tandem's HLP only acknowledges it."""
    TYPE: ClassVar[int] = TYPE_BAUDRATE
    LENGTHS: ClassVar[tuple[int, ...]] = (8,)
    state: int = 0
    baudrate: int = 57600

    _S: ClassVar[struct.Struct] = struct.Struct("<II")

    def payload(self) -> bytes:
        return self._S.pack(self.state & 0xFFFFFFFF, self.baudrate & 0xFFFFFFFF)

    @classmethod
    def decode(cls, buf, off: int, n: int) -> "Baudrate":
        return cls(*cls._S.unpack_from(buf, off))


@dataclasses.dataclass(slots=True)
class TimeSync:
    """0x0C TIMESYNC (ETH HLI_TIMESYNC), both directions: i64 tc1, i64 ts1 in µs.

    The HLP sends (tc1 = its clock, ts1 = 0) every 2 s; the ground answers with tc1 echoed
    and ts1 = its own clock; the HLP filters its offset towards ts1 − (tc1 + t_rx)/2 (sdk.c).
    """
    TYPE: ClassVar[int] = TYPE_TIMESYNC
    LENGTHS: ClassVar[tuple[int, ...]] = (16,)
    tc1_us: int = 0
    ts1_us: int = 0

    _S: ClassVar[struct.Struct] = struct.Struct("<qq")

    def payload(self) -> bytes:
        return self._S.pack(int(self.tc1_us), int(self.ts1_us))

    @classmethod
    def decode(cls, buf, off: int, n: int) -> "TimeSync":
        return cls(*cls._S.unpack_from(buf, off))


@dataclasses.dataclass(slots=True)
class Subscription:
    """0x0F SUBSCRIPTION: u16 periods in ms, 0 = off.

    ETH HLI_SUBSCRIPTION has six (imu, rc, debug, gps, ekf, mag; 12 bytes); Tandem appends
    a seventh for STATUS (14 bytes). A 12-byte ETH packet is accepted and leaves the STATUS
    period unchanged (``status_period_ms = None``).
    """
    TYPE: ClassVar[int] = TYPE_SUBSCRIPTION
    LENGTHS: ClassVar[tuple[int, ...]] = (12, 14)
    imu_period_ms: int = 20
    rc_period_ms: int = 100
    debug_period_ms: int = 200
    gps_period_ms: int = 200
    ekf_period_ms: int = 0
    mag_period_ms: int = 0
    status_period_ms: int | None = 500

    _S6: ClassVar[struct.Struct] = struct.Struct("<6H")
    _S7: ClassVar[struct.Struct] = struct.Struct("<7H")

    def payload(self) -> bytes:
        six = (self.imu_period_ms, self.rc_period_ms, self.debug_period_ms, self.gps_period_ms,
               self.ekf_period_ms, self.mag_period_ms)
        if any(not 0 <= int(p) <= 0xFFFF for p in six):
            raise ValueError(f"SUBSCRIPTION periods must be 0..65535 ms: {self}")
        if self.status_period_ms is None:
            return self._S6.pack(*six)
        if not 0 <= int(self.status_period_ms) <= 0xFFFF:
            raise ValueError(f"SUBSCRIPTION periods must be 0..65535 ms: {self}")
        return self._S7.pack(*six, self.status_period_ms)

    @classmethod
    def decode(cls, buf, off: int, n: int) -> "Subscription":
        if n == 12:
            return cls(*cls._S6.unpack_from(buf, off), status_period_ms=None)
        return cls(*cls._S7.unpack_from(buf, off))


@dataclasses.dataclass(slots=True)
class ControlThrustTorque:
    """0x30 CONTROL_THRUST_TORQUE — Tandem's extension (the thesis' control input).

    Wire (18 bytes): u16 sequence, f32 thrust N, f32 torque x, y, z N·m in the body frame
    (x forward, y left, z up). The HLP mixes it into rotor speeds with onboard.model.mixer.mix
    and drives the motors directly (SDK3 direct motor bytes). Non-finite values or a
    negative thrust are refused: `payload()` raises ValueError, decoding drops the frame.
    """
    TYPE: ClassVar[int] = TYPE_CONTROL_THRUST_TORQUE
    LENGTHS: ClassVar[tuple[int, ...]] = (18,)
    sequence: int = 0
    thrust_n: float = 0.0
    torque_body_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)

    _S: ClassVar[struct.Struct] = struct.Struct("<Hffff")

    def payload(self) -> bytes:
        tx, ty, tz = self.torque_body_nm
        return _control_thrust_torque_payload(self.sequence, self.thrust_n, tx, ty, tz, self)

    @classmethod
    def decode(cls, buf, off: int, n: int) -> "ControlThrustTorque":
        seq, f, tx, ty, tz = cls._S.unpack_from(buf, off)
        isfinite = math.isfinite
        if not (isfinite(f) and isfinite(tx) and isfinite(ty) and isfinite(tz) and f >= 0.0):
            raise BadValue(f"CONTROL_THRUST_TORQUE values out of range: {f}, {tx}, {ty}, {tz}")
        return cls(seq, f, (tx, ty, tz))


@dataclasses.dataclass(slots=True)
class Imu:
    """0x01 IMU (ETH HLI_IMU plus six motor bytes): 38-byte payload, 44-byte frame.

    Wire: i64 timestamp µs (HLP clock, synchronised by TIMESYNC); i16 acc x, y, z in mg
    (specific force, body frame: +1000 on z at rest); i16 rates p, q, r 0.015 °/s; i16 roll,
    pitch 0.01°; u16 yaw 0..35999 0.01° (counter-clockwise from world x); i32 height mm;
    i16 climb rate mm/s; u8 motor[6] in the direct-command scale (0 = below 1000 rpm,
    1..200 ↔ 1112.6..8600 rpm; the Hummingbird uses the first four, Tandem's motor order).
    Euler angles are those of quaternion.to_euler (R = Rz Ry Rx, ETH helper.h 2012 firmware).
    """
    TYPE: ClassVar[int] = TYPE_IMU
    LENGTHS: ClassVar[tuple[int, ...]] = (38,)
    timestamp_us: int = 0
    specific_force_body_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_velocity_body_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    height_m: float = 0.0
    climb_rate_m_s: float = 0.0
    rotor_speed_rad_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    _S: ClassVar[struct.Struct] = struct.Struct("<q3h3h2hHih6B")

    def payload(self) -> bytes:
        return self.frame()[4:-2]

    def frame(self) -> bytes:
        """The whole downlink frame (encode_downlink(imu)), encoded by encode_imu."""
        (a0, a1, a2), (w0, w1, w2) = self.specific_force_body_m_s2, self.angular_velocity_body_rad_s
        m0, m1, m2, m3 = self.rotor_speed_rad_s
        return encode_imu(self.timestamp_us, a0, a1, a2, w0, w1, w2, self.roll_rad, self.pitch_rad,
                          self.yaw_rad, self.height_m, self.climb_rate_m_s, m0, m1, m2, m3)

    @classmethod
    def decode(cls, buf, off: int, n: int) -> "Imu":
        (ts, ax, ay, az, p, q, r, roll, pitch, yaw, h, dh,
         m1, m2, m3, m4, _m5, _m6) = cls._S.unpack_from(buf, off)
        if yaw >= 36000:
            raise BadValue(f"IMU yaw out of range: {yaw}")
        # scale * count, not count * scale: the same float (the product is exact either way
        # round), but Python tries int * float as the int's operation first
        ka, kw, kang = G_PER_MG_M_S2, RATE_RAD_S_PER_COUNT, ANGLE_RAD_PER_COUNT
        y = kang * yaw
        if y > math.pi:
            y -= 2.0 * math.pi
        f = MOTOR_BYTE_RAD_S
        return cls(ts, (ka * ax, ka * ay, ka * az), (kw * p, kw * q, kw * r), kang * roll,
                   kang * pitch, y, 1e-3 * h, 1e-3 * dh, (f[m1], f[m2], f[m3], f[m4]))


class MotorState:
    """STATUS.motors values (ETH HLI_STATUS)."""
    OFF = -1
    STOPPING = 0
    STARTING = 1
    RUNNING = 2


class FlightMode:
    """STATUS.flight_mode bits: the LLP flightMode (asctec_protocol.md §3)."""
    ATTITUDE = 0x01
    HEIGHT = 0x02
    GPS = 0x04
    SERIAL_ENABLED = 0x20      # R/C serial switch on
    SERIAL_ACTIVE = 0x40       # the HLP is in control
    EMERGENCY = 0x80           # command loss: level descent at 1 m/s


class ControlSource:
    """STATUS.control_source (Tandem extension)."""
    NONE = 0
    CONTROL_LL = 1
    THRUST_TORQUE = 2


@dataclasses.dataclass(slots=True)
class Status:
    """0x02 STATUS: ETH HLI_STATUS (46 bytes) followed by Tandem's 22-byte extension.

    ETH part: i64 timestamp µs; i16 battery mV; u16 state_estimation; u16 position_control;
    u16 flight_mode (LLP bits, see FlightMode); u16 flight_time s; u16 cpu_load %; i32 debug1;
    i32 debug2; i8 motors (−1 off, 0 stopping, 1 starting, 2 running); u32 rx_packets;
    u32 rx_packets_good; i8 have_SSDK_parameters; i64 timesync_offset µs.
    Tandem extension: u32 rx_bad_crc, rx_bad_length, rx_unknown_type, rx_bad_value;
    u16 command_timeouts; u8 control_source (ControlSource); u8 llp_mode
    (sim_vehicle LlpMode); u16 last_control_sequence.
    A 46-byte ETH STATUS decodes with the extension fields left at 0. ETH readers cast the
    buffer to HLI_STATUS, so the appended fields do not disturb them.
    """
    TYPE: ClassVar[int] = TYPE_STATUS
    LENGTHS: ClassVar[tuple[int, ...]] = (46, 68)
    timestamp_us: int = 0
    battery_v: float = 0.0
    state_estimation: int = 0x01      # ETH HLI_MODE_STATE_ESTIMATION_OFF
    position_control: int = 0x10      # ETH HLI_MODE_POSCTRL_OFF
    flight_mode: int = 0
    flight_time_s: int = 0
    cpu_load_percent: int = 0
    debug1: int = 0
    debug2: int = 0
    motors: int = MotorState.OFF
    rx_packets: int = 0
    rx_packets_good: int = 0
    have_ssdk_parameters: int = 0
    timesync_offset_us: int = 0
    rx_bad_crc: int = 0
    rx_bad_length: int = 0
    rx_unknown_type: int = 0
    rx_bad_value: int = 0
    command_timeouts: int = 0
    control_source: int = ControlSource.NONE
    llp_mode: int = 0
    last_control_sequence: int = 0

    _S_ETH: ClassVar[struct.Struct] = struct.Struct("<qhHHHHHiibIIbq")
    _S_EXT: ClassVar[struct.Struct] = struct.Struct("<IIIIHBBH")

    def payload(self) -> bytes:
        u32, u16 = 0xFFFFFFFF, 0xFFFF
        return self._S_ETH.pack(
            int(self.timestamp_us), _clamp_int(self.battery_v * 1000.0, -32768, 32767),
            self.state_estimation & u16, self.position_control & u16, self.flight_mode & u16,
            _clamp_int(self.flight_time_s, 0, u16), _clamp_int(self.cpu_load_percent, 0, u16),
            _clamp_int(self.debug1, -2 ** 31, 2 ** 31 - 1), _clamp_int(self.debug2, -2 ** 31, 2 ** 31 - 1),
            _clamp_int(self.motors, -128, 127), self.rx_packets & u32, self.rx_packets_good & u32,
            _clamp_int(self.have_ssdk_parameters, -128, 127), int(self.timesync_offset_us),
        ) + self._S_EXT.pack(
            self.rx_bad_crc & u32, self.rx_bad_length & u32, self.rx_unknown_type & u32,
            self.rx_bad_value & u32, _clamp_int(self.command_timeouts, 0, u16),
            self.control_source & 0xFF, self.llp_mode & 0xFF, self.last_control_sequence & u16)

    @classmethod
    def decode(cls, buf, off: int, n: int) -> "Status":
        (ts, mv, se, pc, fm, ft, cpu, d1, d2, motors, rx, rxg, ssdk,
         tso) = cls._S_ETH.unpack_from(buf, off)
        if not -1 <= motors <= 2:
            raise BadValue(f"STATUS motors out of range: {motors}")
        ext = cls._S_EXT.unpack_from(buf, off + 46) if n == 68 else (0, 0, 0, 0, 0, 0, 0, 0)
        return cls(ts, mv * 1e-3, se, pc, fm, ft, cpu, d1, d2, motors, rx, rxg, ssdk, tso, *ext)


@dataclasses.dataclass(slots=True)
class Ack:
    """0x11 ACK (ETH HLI_ACK): u8, the flag byte of the acknowledged packet."""
    TYPE: ClassVar[int] = TYPE_ACK
    LENGTHS: ClassVar[tuple[int, ...]] = (1,)
    flag: int = ACK_REQUEST

    def payload(self) -> bytes:
        return bytes((self.flag & 0xFF,))

    @classmethod
    def decode(cls, buf, off: int, n: int) -> "Ack":
        return cls(buf[off])


UPLINK_PACKETS = {c.TYPE: c for c in (ControlLL, PositionUpdate, Motors, Baudrate, TimeSync,
                                      Subscription, ControlThrustTorque)}
DOWNLINK_PACKETS = {c.TYPE: c for c in (Imu, Status, TimeSync, Ack)}
UplinkPacket = ControlLL | PositionUpdate | Motors | Baudrate | TimeSync | Subscription | ControlThrustTorque
DownlinkPacket = Imu | Status | TimeSync | Ack


# --------------------------------------------------------------------------- encoding

_U8 = struct.Struct("<B")


# Per (type, flag, length): the frame's bytes before the payload and the running CRC over
# the bytes of the body before the payload (type, and flag on the uplink), bit-reflected.
# The same few keys repeat on every frame, so each encode is one crc_hqx over the reflected
# payload and one join: crc16 continued from c is rev16(crc_hqx(rev8(payload), rev16(c)))
# (see crc16), and the little-endian bytes of rev16(r) are rev8 of r's big-endian bytes.
_UPLINK_PREFIX: dict[tuple[int, int, int], tuple[bytes, int]] = {}
_DOWNLINK_PREFIX: dict[tuple[int, int], tuple[bytes, int]] = {}


def _signed(prefix: bytes, rev_crc: int, payload: bytes) -> bytes:
    """prefix + payload + the frame's CRC, continued over the payload from `rev_crc`, the
    bit-reflected running CRC of the body bytes in `prefix`."""
    return b"".join((prefix, payload,
                     _crc_hqx(payload.translate(_REV8), rev_crc).to_bytes(2, "big").translate(_REV8)))


def _uplink_prefix(ptype: int, flag: int, length: int) -> tuple[bytes, int]:
    key = (ptype, flag, length)
    pre = _UPLINK_PREFIX.get(key)
    if pre is None:
        meta = bytes((ptype, flag))
        pre = _UPLINK_PREFIX[key] = (UPLINK_HEADER + _U8.pack(length) + meta, _rev16(crc16(meta)))
    return pre


def _downlink_prefix(ptype: int, length: int) -> tuple[bytes, int]:
    key = (ptype, length)
    pre = _DOWNLINK_PREFIX.get(key)
    if pre is None:
        meta = _U8.pack(ptype)
        pre = _DOWNLINK_PREFIX[key] = (DOWNLINK_HEADER + _U8.pack(length) + meta, _rev16(crc16(meta)))
    return pre


def encode_uplink(packet: UplinkPacket, ack: bool = False, flag: int = 0) -> bytes:
    """One ground→HLP frame. `ack` sets flag bit 0 (ETH sends a random id with bit 0 set)."""
    cls = type(packet)
    if UPLINK_PACKETS.get(cls.TYPE) is not cls:
        raise TypeError(f"{cls.__name__} is not an uplink packet")
    payload = packet.payload()
    pre = _uplink_prefix(cls.TYPE, (flag | (ACK_REQUEST if ack else 0)) & 0xFF, len(payload))
    return _signed(pre[0], pre[1], payload)


_CTT_S = ControlThrustTorque._S
_CTT_PREFIX, _CTT_REV_CRC_START = _uplink_prefix(TYPE_CONTROL_THRUST_TORQUE, 0, _CTT_S.size)


def _control_thrust_torque_payload(sequence: int, thrust_n: float, tx_nm: float, ty_nm: float,
                                   tz_nm: float, packet: "ControlThrustTorque | None" = None) -> bytes:
    """CONTROL_THRUST_TORQUE's payload; ValueError (naming `packet`, or the packet of these
    values) for a non-finite value, a negative thrust or a value too large for float32."""
    isfinite = math.isfinite
    if (isfinite(thrust_n) and isfinite(tx_nm) and isfinite(ty_nm) and isfinite(tz_nm)
            and thrust_n >= 0.0):
        try:
            return _CTT_S.pack(sequence & 0xFFFF, thrust_n, tx_nm, ty_nm, tz_nm)
        except OverflowError:
            why = "value too large for float32"
    else:
        why = "needs finite values and thrust >= 0"
    if packet is None:
        packet = ControlThrustTorque(sequence, thrust_n, (tx_nm, ty_nm, tz_nm))
    raise ValueError(f"CONTROL_THRUST_TORQUE {why}: {packet}")


def encode_control_thrust_torque(sequence: int, thrust_n: float, tx_nm: float, ty_nm: float,
                                 tz_nm: float) -> bytes:
    """encode_uplink(ControlThrustTorque(sequence, thrust_n, (tx_nm, ty_nm, tz_nm))) without
    the packet: the frame the onboard node sends every control step (same bytes, same
    ValueError)."""
    return _signed(_CTT_PREFIX, _CTT_REV_CRC_START,
                   _control_thrust_torque_payload(sequence, thrust_n, tx_nm, ty_nm, tz_nm))


def encode_downlink(packet: DownlinkPacket) -> bytes:
    """One HLP→ground frame."""
    cls = type(packet)
    if cls is Imu:
        return packet.frame()
    if DOWNLINK_PACKETS.get(cls.TYPE) is not cls:
        raise TypeError(f"{cls.__name__} is not a downlink packet")
    payload = packet.payload()
    pre = _downlink_prefix(cls.TYPE, len(payload))
    return _signed(pre[0], pre[1], payload)


_IMU_S = Imu._S
_IMU_PREFIX, _IMU_REV_CRC_START = _downlink_prefix(TYPE_IMU, _IMU_S.size)
# the payload from the timestamp and the 15 counts (Imu._S ends in its 6 motor bytes, the last two unused: 0)
_IMU_COUNTS_S = struct.Struct(_IMU_S.format[:-2] + "4B2x")


def encode_imu(timestamp_us: int, ax_m_s2: float, ay_m_s2: float, az_m_s2: float,
               p_rad_s: float, q_rad_s: float, r_rad_s: float, roll_rad: float, pitch_rad: float,
               yaw_rad: float, height_m: float, climb_rate_m_s: float, m0_rad_s: float,
               m1_rad_s: float, m2_rad_s: float, m3_rad_s: float) -> bytes:
    """The IMU downlink frame of these values (Imu's fields in its order: specific force and
    angular velocity in the body frame, angles, height, climb rate, the four rotor speeds).

    The one IMU encoder: encode_downlink(Imu(...)) and Imu.payload call it, and the HLP calls
    it straight from its fusion values every 10 ms of simulated time, building no Imu. Same
    ValueError as ever for a non-finite value. Counts in their fields' ranges come from one
    compiled call (imu_kernel.imu_telemetry_counts, the same products and rounding) and the
    payload from one pack; out-of-range counts are clamped here, and what round() refuses
    (NaN, infinity) raises here, as it always did."""
    k_acc, k_w, k_ang = _IMU_K_ACC, _IMU_K_RATE, _IMU_K_ANGLE
    try:
        ts = int(timestamp_us)
        try:
            ok, c = imu_telemetry_counts(ax_m_s2, ay_m_s2, az_m_s2, p_rad_s, q_rad_s, r_rad_s,
                                         roll_rad, pitch_rad, yaw_rad, height_m, climb_rate_m_s,
                                         m0_rad_s, m1_rad_s, m2_rad_s, m3_rad_s, k_acc, k_w, k_ang,
                                         RPM_PER_RAD_S)
        except Exception:           # a value numba cannot take (an int past int64, no number):
            ok = False              # what the path below does with it is the answer
        if ok:
            payload = _IMU_COUNTS_S.pack(ts, *c)
        else:
            mb = _telemetry_motor_byte
            i16, i32 = (-32768, 32767), (-2 ** 31, 2 ** 31 - 1)
            payload = _IMU_S.pack(
                ts, _clamp_int(ax_m_s2 * k_acc, *i16),
                _clamp_int(ay_m_s2 * k_acc, *i16), _clamp_int(az_m_s2 * k_acc, *i16),
                _clamp_int(p_rad_s * k_w, *i16), _clamp_int(q_rad_s * k_w, *i16),
                _clamp_int(r_rad_s * k_w, *i16), _clamp_int(roll_rad * k_ang, *i16),
                _clamp_int(pitch_rad * k_ang, *i16), round(yaw_rad * k_ang) % 36000,
                _clamp_int(height_m * 1000.0, *i32), _clamp_int(climb_rate_m_s * 1000.0, *i16),
                mb(m0_rad_s), mb(m1_rad_s), mb(m2_rad_s), mb(m3_rad_s), 0, 0)
    except (ValueError, OverflowError):
        # round() refuses NaN and infinity: the values are checked only then (a finite value
        # whose count overflows, or a rotor speed, raises what round raised, as it always did)
        isfinite = math.isfinite
        if (isfinite(ax_m_s2) and isfinite(ay_m_s2) and isfinite(az_m_s2) and isfinite(p_rad_s)
                and isfinite(q_rad_s) and isfinite(r_rad_s) and isfinite(roll_rad)
                and isfinite(pitch_rad) and isfinite(yaw_rad) and isfinite(height_m)
                and isfinite(climb_rate_m_s)):
            raise
        imu = Imu(timestamp_us, (ax_m_s2, ay_m_s2, az_m_s2), (p_rad_s, q_rad_s, r_rad_s), roll_rad,
                  pitch_rad, yaw_rad, height_m, climb_rate_m_s,
                  (m0_rad_s, m1_rad_s, m2_rad_s, m3_rad_s))
        raise ValueError(f"IMU values must be finite: {imu}") from None
    # signed as encode_downlink signs every frame, from the type byte's constant reflected CRC
    return _signed(_IMU_PREFIX, _IMU_REV_CRC_START, payload)


def frame_length(packet, direction: str = "downlink") -> int:
    """Bytes on the wire for one frame of this packet (link budgets): payload + 8 on the
    uplink ('a*>', N, type, flag, CRC), payload + 6 on the downlink (FF 09, N, type, CRC)."""
    return len(packet.payload()) + (8 if direction == "uplink" else 6)


# --------------------------------------------------------------------------- parsing


class FrameParser:
    """Streaming parser for one direction: ``FrameParser("uplink")`` runs in the HLP,
    ``FrameParser("downlink")`` in the onboard driver.

    `feed(data)` returns the packets completed by `data` and never raises. Counters:
    frames_good (CRC right and decoded), bad_crc, bad_length (length impossible for the
    type, or 0), unknown_type (CRC right, type not in this direction's set), bad_value (CRC
    right, a field out of range), bytes_skipped (bytes discarded while looking for a
    header). After a bad CRC or length the search restarts one byte after the header, so a
    real frame hidden behind a false header is still found.
    """

    def __init__(self, direction: str):
        if direction == "uplink":
            self._header, self._meta, reg = UPLINK_HEADER, 2, UPLINK_PACKETS
        elif direction == "downlink":
            self._header, self._meta, reg = DOWNLINK_HEADER, 1, DOWNLINK_PACKETS
        else:
            raise ValueError(f"direction must be 'uplink' or 'downlink' (got {direction!r})")
        self.direction = direction
        self._body = len(self._header) + 1      # a frame's type byte, after the length byte
        self._registry = {t: (c.LENGTHS, c.decode) for t, c in reg.items()}
        self._buf = bytearray()
        self.frames_good = 0
        self.bad_crc = 0
        self.bad_length = 0
        self.unknown_type = 0
        self.bad_value = 0
        self.bytes_skipped = 0
        self.last_error = ""

    @property
    def frames_crc_ok(self) -> int:
        """Frames whose CRC was right (ETH's rx_packets_good counts these)."""
        return self.frames_good + self.unknown_type + self.bad_value

    @property
    def frames_seen(self) -> int:
        """Complete frames checked against their CRC (ETH's rx_packets)."""
        return self.frames_crc_ok + self.bad_crc

    def stats(self) -> dict[str, int]:
        return {"frames_good": self.frames_good, "bad_crc": self.bad_crc,
                "bad_length": self.bad_length, "unknown_type": self.unknown_type,
                "bad_value": self.bad_value, "bytes_skipped": self.bytes_skipped}

    def feed(self, data: bytes) -> list:
        """Packets completed by `data` (flags dropped)."""
        return [p for p, _ in self.feed_frames(data)]

    def feed_frames(self, data: bytes) -> list[tuple[object, int | None]]:
        """(packet, flag) for each completed frame; flag is None on the downlink."""
        held = self._buf
        meta = self._meta
        # Nearly every chunk is one whole frame of a known type and length with a right CRC:
        # decoded here with what the loop below would do and count for it. The CRC test is
        # the loop's on the reflected copy in one crc_hqx call: continued over the two CRC
        # bytes, the CRC of the body is 0 exactly when they are its CRC (no final xor).
        if not held and type(data) is bytes and data.startswith(self._header):
            body = self._body
            n = len(data)
            if n > body and n == body + meta + data[body - 1] + 2:
                entry = self._registry.get(data[body])
                length = data[body - 1]
                if (entry is not None and length in entry[0]
                        and not _crc_hqx(data[body:].translate(_REV8), _REV_CRC_INIT)):
                    try:
                        pkt = entry[1](data, body + meta, length)
                    except BadValue as exc:
                        self.bad_value += 1
                        self.last_error = str(exc)
                        return []
                    self.frames_good += 1
                    return [(pkt, data[body + 1] if meta == 2 else None)]
        # Otherwise, when nothing is pending, `data` is parsed in place and only an
        # incomplete tail kept (the remainder is copied into the buffer below).
        if held:
            held += data
            buf = held
        else:
            buf = data if type(data) is bytes or type(data) is bytearray else bytes(data)
        # The CRC check on the bit-reflected bytes (see crc16): crc16(body) == c exactly when
        # crc_hqx(rev8(body), rev16(CRC_INIT)) == rev16(c), and rev16 of the little-endian c
        # is (rev8(low byte) << 8) | rev8(high byte) — bytes of the same reflected copy, made
        # once per call instead of a translate and a reflection per frame.
        rbuf = buf.translate(_REV8)
        crc_hqx = _crc_hqx
        out = []
        n = len(buf)
        hdr = self._header
        hl = len(hdr)
        reg = self._registry
        pos = 0
        while pos < n:                          # (at n: nothing to find, nothing to keep)
            start = buf.find(hdr, pos)
            if start < 0:
                # keep a possible partial header at the end
                keep_from = n - (hl - 1)
                if keep_from > pos:
                    self.bytes_skipped += keep_from - pos
                    pos = keep_from
                break
            self.bytes_skipped += start - pos
            pos = start
            if n - pos < hl + 1 + meta:
                break
            length = buf[pos + hl]
            ptype = buf[pos + hl + 1]
            entry = reg.get(ptype)
            if length == 0 or (entry is not None and length not in entry[0]):
                self.bad_length += 1
                self.bytes_skipped += 1
                pos += 1
                continue
            body = pos + hl + 1                 # type byte
            end = body + meta + length          # first CRC byte
            if n < end + 2:
                break
            if crc_hqx(rbuf[body:end], _REV_CRC_INIT) != (rbuf[end] << 8) | rbuf[end + 1]:
                self.bad_crc += 1
                self.bytes_skipped += 1
                pos += 1
                continue
            if entry is None:
                self.unknown_type += 1
            else:
                try:
                    pkt = entry[1](buf, body + meta, length)
                except BadValue as exc:
                    self.bad_value += 1
                    self.last_error = str(exc)
                else:
                    self.frames_good += 1
                    out.append((pkt, buf[body + 1] if meta == 2 else None))
            pos = end + 2
        if buf is held:
            if pos:
                del held[:pos]
        elif pos < n:
            held += buf[pos:]
        return out

    def reset(self) -> None:
        """Drop any partial frame (counters are kept)."""
        self._buf.clear()
