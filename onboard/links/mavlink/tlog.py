"""MAVLink telemetry log (.tlog) writer (mavlink_autopilot.md, "Logs and signing").

Format — the one QGroundControl, MAVProxy and pymavlink write and read
(``mavutil.mavlink_connection("x.tlog")`` → ``mavlogfile``): for every packet, the Unix time
in microseconds as an 8-byte big-endian unsigned integer, then the raw packet bytes
(MAVLink 1 or 2), nothing else. Both directions go in the same file. Every write is
flushed to the OS at once and made durable by ``onboard.filesync.PeriodicFsync`` at least
every second; ``close()`` fsyncs.

Signed packets are logged unsigned (never log anything derived from a key): a MAVLink 2
packet whose incompat_flags has MAVLINK_IFLAG_SIGNED (0x01) loses its 13-byte signature and
the flag is cleared. The CRC does *not* cover the signature (it is appended after the
checksum), but it *does* cover the header, incompat_flags included (MAVLink 2 serialization
spec: the checksum covers the packet "excluding magic byte and signature"; pymavlink
``x25crc(msgbuf[1:-(2 + signature_len)])`` + crc_extra). So clearing the flag invalidates the
checksum, and it is recomputed here with the message's CRC_EXTRA from pymavlink's ``common``
dialect. A signed packet of a message id that dialect does not know (no CRC_EXTRA) is logged
as it came, signature included — the only way to keep it readable (decision).

Note for readers: pymavlink takes ``tusec & 3`` of each timestamp as a link number (MAVProxy
encodes its link there); this writer stores plain microseconds.
"""

from __future__ import annotations

import struct
import time

from pymavlink.dialects.v20 import common as mavlink2

from onboard.filesync import SyncedWriter

__all__ = ["TlogWriter", "TlogError", "unsigned_packet"]

M = mavlink2
_SIGNATURE_LEN = M.MAVLINK_SIGNATURE_BLOCK_LEN          # 13
_HEADER_LEN_V2 = M.HEADER_LEN_V2                        # 10
_TIMESTAMP = struct.Struct(">Q")


class TlogError(ValueError):
    """A packet that cannot be logged (empty, not bytes, writer closed); ``reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def unsigned_packet(packet: bytes) -> bytes:
    """The packet without its MAVLink 2 signature, flag cleared and CRC recomputed.

    Anything that is not a complete signed MAVLink 2 frame of a known message id is
    returned unchanged.
    """
    b = bytes(packet)
    if len(b) < _HEADER_LEN_V2 + 2 + _SIGNATURE_LEN or b[0] != M.PROTOCOL_MARKER_V2:
        return b
    if not b[2] & M.MAVLINK_IFLAG_SIGNED:
        return b
    mlen = b[1]
    if len(b) != _HEADER_LEN_V2 + mlen + 2 + _SIGNATURE_LEN:
        return b
    msg_id = b[7] | (b[8] << 8) | (b[9] << 16)
    msgtype = M.mavlink_map.get(msg_id)
    if msgtype is None:
        return b
    frame = bytearray(b[:_HEADER_LEN_V2 + mlen])
    frame[2] &= ~M.MAVLINK_IFLAG_SIGNED & 0xFF
    crc = M.x25crc(frame[1:])
    crc.accumulate(struct.pack("B", msgtype.crc_extra))
    return bytes(frame) + struct.pack("<H", crc.crc)


class TlogWriter(SyncedWriter):
    """Append-only .tlog at ``path`` (created or truncated). ``write(packet, t_unix_s)``."""

    def __init__(self, path, *, fsync_period_s: float = 1.0):
        self.path = path
        self.packets = 0
        self._open_synced(open(path, "wb"), fsync_period_s)

    def write(self, packet_bytes: bytes, t_unix_s: float | None = None) -> None:
        """Log one packet at Unix time ``t_unix_s`` [s] (now when None); signed → unsigned."""
        if self._fh.closed:
            raise TlogError(f"{self.path}: tlog is closed")
        if not isinstance(packet_bytes, (bytes, bytearray, memoryview)) or len(packet_bytes) == 0:
            raise TlogError("tlog packet must be non-empty bytes")
        t = time.time() if t_unix_s is None else float(t_unix_s)
        if not t >= 0.0 or t == float("inf"):
            raise TlogError(f"tlog time must be a finite Unix time, got {t_unix_s}")
        self._fh.write(_TIMESTAMP.pack(int(round(t * 1e6))) + unsigned_packet(packet_bytes))
        self.packets += 1
        self._written()
