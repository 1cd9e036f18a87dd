"""Byte captures of the AscTec link, for debugging and for replay tests.

Format (little-endian; documented in docs/asctec_link.md):

    header:  8 bytes magic b"TNDMCAP\\0" · u16 version (1) · u8 time base (0 = µs since the
             Unix epoch, 1 = µs of a simulation/monotonic clock) · u8 reserved (0) ·
             u64 start time µs (same base) · u16 metadata length M · M bytes UTF-8 JSON
    record:  u64 timestamp µs (same base) · u8 direction (0 = ground→vehicle,
             1 = vehicle→ground) · u32 length L · L bytes, exactly as they crossed the
             transport (one record per write() or per non-empty read())

A capture cut short by a crash stays readable: `read_capture` yields the complete
records and ignores a truncated last one (or raises with ``strict=True``).
"""

from __future__ import annotations

import dataclasses
import json
import struct
import time
from pathlib import Path
from typing import Callable, Iterator

from onboard.filesync import SyncedWriter
from onboard.links.transport import Transport

MAGIC = b"TNDMCAP\0"
VERSION = 1
TIME_BASE_UNIX = 0
TIME_BASE_SIM = 1
UPLINK = 0       # ground → vehicle
DOWNLINK = 1     # vehicle → ground

_HEADER = struct.Struct("<8sHBBQH")
_RECORD = struct.Struct("<QBI")
SYNC_INTERVAL_S = 1.0


class CaptureError(ValueError):
    """The file is not a Tandem capture, or is damaged; names the file and the reason."""


@dataclasses.dataclass(frozen=True, slots=True)
class CaptureRecord:
    t_us: int
    direction: int
    data: bytes


@dataclasses.dataclass(frozen=True, slots=True)
class CaptureHeader:
    version: int
    time_base: int
    start_us: int
    metadata: dict


class CaptureWriter(SyncedWriter):
    """Appends records to a capture file.

    `clock` returns seconds (default time.time with time base UNIX; pass a simulation clock
    and ``time_base=TIME_BASE_SIM`` for lock-step runs). Every record is flushed to the OS
    at once (a crash of the process loses nothing); a thread fsyncs the file within
    `sync_interval_s` of any write (onboard/filesync.py: fsync must not stall a real-time
    loop), and `close()` fsyncs it.
    """

    def __init__(self, path: str | Path, *, metadata: dict | None = None,
                 clock: Callable[[], float] = time.time, time_base: int = TIME_BASE_UNIX,
                 sync_interval_s: float = SYNC_INTERVAL_S):
        if time_base not in (TIME_BASE_UNIX, TIME_BASE_SIM):
            raise ValueError(f"time_base must be {TIME_BASE_UNIX} or {TIME_BASE_SIM}")
        self.path = Path(path)
        self._clock = clock
        self._sync_interval_s = sync_interval_s
        meta = json.dumps(metadata or {}, sort_keys=True).encode()
        if len(meta) > 0xFFFF:
            raise ValueError("capture metadata too long")
        # fsync in a thread: it can block longer than a control period (onboard/filesync.py).
        self._open_synced(open(self.path, "wb"), sync_interval_s)
        self._fh.write(_HEADER.pack(MAGIC, VERSION, time_base, 0, self._now_us(), len(meta)) + meta)
        self._fh.flush()
        self.records = 0
        self.bytes = 0

    def _now_us(self) -> int:
        return int(round(self._clock() * 1e6))

    def write(self, direction: int, data: bytes, t_us: int | None = None) -> None:
        if direction not in (UPLINK, DOWNLINK):
            raise ValueError(f"direction must be {UPLINK} or {DOWNLINK} (got {direction})")
        if not data:
            return
        self._fh.write(_RECORD.pack(self._now_us() if t_us is None else int(t_us), direction,
                                    len(data)) + bytes(data))
        self._written()
        self.records += 1
        self.bytes += len(data)

    def maybe_sync(self) -> None:
        """Kept for callers of the old API: the fsync thread does this every second."""


def read_capture_header(path: str | Path) -> CaptureHeader:
    with open(path, "rb") as fh:
        return _read_header(fh, Path(path))


def _read_header(fh, path: Path) -> CaptureHeader:
    raw = fh.read(_HEADER.size)
    if len(raw) < _HEADER.size:
        raise CaptureError(f"{path}: too short for a capture header")
    magic, version, base, _reserved, start, meta_len = _HEADER.unpack(raw)
    if magic != MAGIC:
        raise CaptureError(f"{path}: not a Tandem capture (magic {magic!r})")
    if version != VERSION:
        raise CaptureError(f"{path}: capture version {version} not supported (this reads {VERSION})")
    meta_raw = fh.read(meta_len)
    if len(meta_raw) < meta_len:
        raise CaptureError(f"{path}: metadata truncated")
    if base not in (TIME_BASE_UNIX, TIME_BASE_SIM):
        raise CaptureError(f"{path}: unknown time base {base}")
    try:
        meta = json.loads(meta_raw.decode()) if meta_len else {}
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(f"{path}: metadata is not JSON: {exc}") from None
    except RecursionError:
        # 64 KB of "[[[[..." (found by fuzz/fuzz_capture.py)
        raise CaptureError(f"{path}: metadata is not JSON: nested too deeply") from None
    if not isinstance(meta, dict):
        # the writer writes an object; a number or a list is a damaged header (fuzz_capture.py)
        raise CaptureError(f"{path}: metadata is not a JSON object (got {type(meta).__name__})")
    return CaptureHeader(version, base, start, meta)


def read_capture(path: str | Path, *, strict: bool = False) -> Iterator[CaptureRecord]:
    """Iterate the records of a capture. A truncated last record is ignored unless
    `strict`; a bad direction byte raises CaptureError (the file is damaged)."""
    path = Path(path)
    with open(path, "rb") as fh:
        _read_header(fh, path)
        index = 0
        while True:
            head = fh.read(_RECORD.size)
            if not head:
                return
            if len(head) < _RECORD.size:
                if strict:
                    raise CaptureError(f"{path}: record {index} header truncated")
                return
            t_us, direction, length = _RECORD.unpack(head)
            if direction not in (UPLINK, DOWNLINK):
                raise CaptureError(f"{path}: record {index} has direction {direction}")
            data = fh.read(length)
            if len(data) < length:
                if strict:
                    raise CaptureError(f"{path}: record {index} truncated ({len(data)} of {length} bytes)")
                return
            yield CaptureRecord(t_us, direction, data)
            index += 1


class CaptureTransport(Transport):
    """Wraps a transport and records both directions into a CaptureWriter."""

    def __init__(self, inner: Transport, writer: CaptureWriter):
        self.inner = inner
        self.writer = writer
        self.spec = inner.spec

    def write(self, data: bytes) -> None:
        self.writer.write(UPLINK, data)
        self.inner.write(data)

    def read(self) -> bytes:
        data = self.inner.read()
        if data:
            self.writer.write(DOWNLINK, data)
        else:
            self.writer.maybe_sync()
        return data

    def fileno(self) -> int:
        return self.inner.fileno()

    def close(self) -> None:
        try:
            self.inner.close()
        finally:
            self.writer.close()
