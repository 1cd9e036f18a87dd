"""AscTec LLP serial protocol (A): the fixed protocol of the LLP's own serial port.

asctec_protocol.md §1, §3; sources: CCNY asctec_autopilot ``serial_interface.cpp``,
``telemetry.h``, ``crc16.cpp``; UPENN ``AscTecPacket.cc``. Tandem's SITL does not speak
this protocol on its link (the thesis' set-up talks to the HLP, protocol C), but a ground
tool that talks to a bare LLP (CCNY, UPENN) uses it, so the codec lives here beside the
HLP codec and shares its CRC.

Commands (ground -> LLP) carry no length and no CRC:
  ``>*>p`` + u16 request mask (one telemetry frame comes back per bit set);
  ``>*>di`` + CTRL_INPUT (six i16: pitch, roll, yaw, thrust, ctrl, chksum), with
  chksum = pitch + roll + yaw + thrust + ctrl + 0xAAAA (16-bit wrap).
The LLP acknowledges a command with 5 bytes ``>a`` + one byte + ``a<`` (which byte is
not confirmed by the public sources; CCNY only logs it).

Telemetry (LLP -> ground): ``>*>`` · u16 payload length N · u8 packet descriptor ·
payload[N] · u16 CRC of the payload only (init 0x00FF) · ``<#<``: 11 bytes overhead.

CTRL_INPUT stays in raw counts here (the LLP's native units and signs): the scaling to SI
is the HLP codec's business (protocol.ControlLL), not this protocol's.
"""

from __future__ import annotations

import dataclasses
import struct

from onboard.links.asctec.protocol import crc16

COMMAND_PREFIX = b">*>"
TELEMETRY_START = b">*>"
TELEMETRY_END = b"<#<"
CTRL_INPUT_COMMAND = b">*>di"
POLL_COMMAND = b">*>p"
ACK_START = b">a"
ACK_END = b"a<"
CHECKSUM_OFFSET = 0xAAAA

# ctrl bits (asctec_protocol.md §3): a cleared bit leaves that axis on the R/C sticks.
CTRL_PITCH = 0x01
CTRL_ROLL = 0x02
CTRL_YAW = 0x04
CTRL_THRUST = 0x08
CTRL_HEIGHT = 0x10
CTRL_GPS = 0x20
CTRL_ALL_AXES = CTRL_PITCH | CTRL_ROLL | CTRL_YAW | CTRL_THRUST

# poll mask bits (§3)
POLL_LL_STATUS = 0x0001
POLL_IMU_RAWDATA = 0x0002
POLL_IMU_CALCDATA = 0x0004
POLL_RC_DATA = 0x0008
POLL_CTRL_OUT = 0x0010
POLL_GPS_DATA = 0x0080
POLL_CURRENT_WAY = 0x0100
POLL_GPS_DATA_ADVANCED = 0x0200
POLL_CAM_DATA = 0x0800

# packet descriptors (CCNY telemetry.h)
PD_IMU_RAWDATA = 0x01
PD_LL_STATUS = 0x02
PD_IMU_CALCDATA = 0x03
PD_CTRL_OUT = 0x11
PD_RC_DATA = 0x15
PD_GPS_DATA = 0x23
PD_GPS_DATA_ADVANCED = 0x29

_CTRL = struct.Struct("<hhhhhH")
_U16 = struct.Struct("<H")
_TELEMETRY_HEAD = struct.Struct("<HB")
MAX_TELEMETRY_PAYLOAD = 1024     # CCNY reads into a 1024-byte buffer


class LlpSerialError(ValueError):
    """A malformed LLP serial frame or command (bad checksum, bad length)."""


@dataclasses.dataclass(slots=True)
class CtrlInput:
    """CTRL_INPUT, raw counts: pitch, roll, yaw −2047..2047 (yaw is a yaw-rate stick),
    thrust 0..4095 (= 0..100 %), ctrl bit mask (CTRL_*)."""
    pitch: int = 0
    roll: int = 0
    yaw: int = 0
    thrust: int = 0
    ctrl: int = CTRL_ALL_AXES

    @property
    def checksum(self) -> int:
        return (self.pitch + self.roll + self.yaw + self.thrust + self.ctrl + CHECKSUM_OFFSET) & 0xFFFF

    def validate(self) -> None:
        for name in ("pitch", "roll", "yaw"):
            v = getattr(self, name)
            if not -2047 <= v <= 2047:
                raise LlpSerialError(f"CTRL_INPUT.{name} must be -2047..2047 (got {v})")
        if not 0 <= self.thrust <= 4095:
            raise LlpSerialError(f"CTRL_INPUT.thrust must be 0..4095 (got {self.thrust})")
        if not 0 <= self.ctrl <= 0xFF:
            raise LlpSerialError(f"CTRL_INPUT.ctrl must be a byte mask (got {self.ctrl})")


def encode_ctrl_input(cmd: CtrlInput) -> bytes:
    """``>*>di`` + the 12-byte struct; raises LlpSerialError for out-of-range counts."""
    cmd.validate()
    return CTRL_INPUT_COMMAND + _CTRL.pack(cmd.pitch, cmd.roll, cmd.yaw, cmd.thrust, cmd.ctrl,
                                           cmd.checksum)


def decode_ctrl_input(payload: bytes) -> CtrlInput:
    """The 12 bytes after ``>*>di``; raises LlpSerialError on a wrong size or checksum."""
    if len(payload) != _CTRL.size:
        raise LlpSerialError(f"CTRL_INPUT is {_CTRL.size} bytes (got {len(payload)})")
    pitch, roll, yaw, thrust, ctrl, chk = _CTRL.unpack(payload)
    cmd = CtrlInput(pitch, roll, yaw, thrust, ctrl)
    if cmd.checksum != chk:
        raise LlpSerialError(f"CTRL_INPUT checksum 0x{chk:04X} != 0x{cmd.checksum:04X}")
    return cmd


def encode_poll(mask: int) -> bytes:
    if not 0 <= mask <= 0xFFFF:
        raise LlpSerialError(f"poll mask must be 16 bits (got {mask})")
    return POLL_COMMAND + _U16.pack(mask)


def encode_ack(code: int) -> bytes:
    return ACK_START + bytes((code & 0xFF,)) + ACK_END


def encode_telemetry(descriptor: int, payload: bytes) -> bytes:
    """``>*>`` N descriptor payload CRC(payload) ``<#<``."""
    if len(payload) > MAX_TELEMETRY_PAYLOAD:
        raise LlpSerialError(f"telemetry payload too long ({len(payload)} > {MAX_TELEMETRY_PAYLOAD})")
    return (TELEMETRY_START + _TELEMETRY_HEAD.pack(len(payload), descriptor & 0xFF) + payload
            + _U16.pack(crc16(payload)) + TELEMETRY_END)


@dataclasses.dataclass(slots=True)
class LlStatus:
    """LL_STATUS (16 bytes, CCNY telemetry.h): battery mV ×2, status, cpu_load (controller
    cycles per second, ≈1000), compass_enabled, chksum_error, flying, motors_on, flightMode,
    up_time (s motors have been turning)."""
    battery_voltage_1_mv: int = 0
    battery_voltage_2_mv: int = 0
    status: int = 0
    cpu_load: int = 1000
    compass_enabled: int = 0
    chksum_error: int = 0
    flying: int = 0
    motors_on: int = 0
    flight_mode: int = 0
    up_time_s: int = 0

    _S = struct.Struct("<hhhhbbbbhh")

    def payload(self) -> bytes:
        return self._S.pack(self.battery_voltage_1_mv, self.battery_voltage_2_mv, self.status,
                            self.cpu_load, self.compass_enabled, self.chksum_error, self.flying,
                            self.motors_on, self.flight_mode, self.up_time_s)

    @classmethod
    def decode(cls, payload: bytes) -> "LlStatus":
        if len(payload) != cls._S.size:
            raise LlpSerialError(f"LL_STATUS is {cls._S.size} bytes (got {len(payload)})")
        return cls(*cls._S.unpack(payload))


def _seek(buf: bytearray, pos: int, marker: bytes) -> tuple[int, int, bool]:
    """Next `marker` (3 bytes) at or after pos: (new pos, bytes skipped, found). When there
    is none, keep the last two bytes, which may be the start of a marker split across reads."""
    start = buf.find(marker, pos)
    if start < 0:
        keep_from = max(pos, len(buf) - 2)
        return keep_from, keep_from - pos, False
    return start, start - pos, True


class TelemetryParser:
    """Streaming parser of LLP -> ground telemetry frames; `feed` never raises.

    Returns (descriptor, payload) pairs. Counters: frames_good, bad_crc, bad_end (the
    ``<#<`` trailer missing), bad_length (N > MAX_TELEMETRY_PAYLOAD), bytes_skipped.
    """

    def __init__(self):
        self._buf = bytearray()
        self.frames_good = 0
        self.bad_crc = 0
        self.bad_end = 0
        self.bad_length = 0
        self.bytes_skipped = 0

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        buf = self._buf
        buf += data
        out = []
        pos = 0
        n = len(buf)
        while True:
            pos, skipped, found = _seek(buf, pos, TELEMETRY_START)
            self.bytes_skipped += skipped
            if not found:
                break
            if n - pos < 6:
                break
            length, desc = _TELEMETRY_HEAD.unpack_from(buf, pos + 3)
            if length > MAX_TELEMETRY_PAYLOAD:
                self.bad_length += 1
                self.bytes_skipped += 1
                pos += 1
                continue
            end = pos + 6 + length
            if n < end + 5:
                break
            if buf[end + 2:end + 5] != TELEMETRY_END:
                self.bad_end += 1
                self.bytes_skipped += 1
                pos += 1
                continue
            payload = bytes(buf[pos + 6:end])
            if crc16(payload) != _U16.unpack_from(buf, end)[0]:
                self.bad_crc += 1
                self.bytes_skipped += 1
                pos += 1
                continue
            self.frames_good += 1
            out.append((desc, payload))
            pos = end + 5
        if pos:
            del buf[:pos]
        return out


class CommandParser:
    """Streaming parser of ground -> LLP commands (what an emulated LLP port would read).

    Returns ("ctrl_input", CtrlInput) and ("poll", mask) events; other ``>*>`` commands are
    counted in `unknown_command` and skipped. Counters: bad_checksum, bytes_skipped.
    """

    def __init__(self):
        self._buf = bytearray()
        self.commands_good = 0
        self.bad_checksum = 0
        self.unknown_command = 0
        self.bytes_skipped = 0

    def feed(self, data: bytes) -> list[tuple[str, object]]:
        buf = self._buf
        buf += data
        out = []
        pos = 0
        n = len(buf)
        while True:
            pos, skipped, found = _seek(buf, pos, COMMAND_PREFIX)
            self.bytes_skipped += skipped
            if not found:
                break
            if n - pos < 4:
                break
            c = buf[pos + 3]
            if c == ord("p"):
                if n - pos < 6:
                    break
                out.append(("poll", _U16.unpack_from(buf, pos + 4)[0]))
                self.commands_good += 1
                pos += 6
            elif c == ord("d"):
                if n - pos < 5:
                    break
                if buf[pos + 4] != ord("i"):
                    self.unknown_command += 1
                    pos += 1
                    continue
                if n - pos < 5 + _CTRL.size:
                    break
                try:
                    cmd = decode_ctrl_input(bytes(buf[pos + 5:pos + 5 + _CTRL.size]))
                except LlpSerialError:
                    self.bad_checksum += 1
                    pos += 1
                    continue
                out.append(("ctrl_input", cmd))
                self.commands_good += 1
                pos += 5 + _CTRL.size
            else:
                self.unknown_command += 1
                pos += 1
        if pos:
            del buf[:pos]
        return out
