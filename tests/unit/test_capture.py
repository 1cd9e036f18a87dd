"""Capture format, writer/reader and the recording transport wrapper."""

from __future__ import annotations

import struct

import pytest

from onboard.links import capture as C
from onboard.links.transport import Transport


class _Loopback(Transport):
    """An in-memory transport: what is written is echoed back reversed."""

    def __init__(self):
        self.spec = "loop:"
        self._out = b""
        self.closed = False

    def write(self, data):
        self._out += data[::-1]

    def read(self):
        data, self._out = self._out, b""
        return data

    def fileno(self):
        return -1

    def close(self):
        self.closed = True


def test_write_read_round_trip(tmp_path):
    path = tmp_path / "a.cap"
    t = [100.0]
    with C.CaptureWriter(path, metadata={"transport": "serial:/dev/pts/3:57600"},
                         clock=lambda: t[0], time_base=C.TIME_BASE_SIM) as w:
        w.write(C.UPLINK, b"\x61\x2a\x3e")
        t[0] = 100.5
        w.write(C.DOWNLINK, b"\xff\x09" * 100)
        w.write(C.UPLINK, b"x", t_us=42)
        w.write(C.UPLINK, b"")                  # nothing to record
    hdr = C.read_capture_header(path)
    assert hdr.time_base == C.TIME_BASE_SIM and hdr.start_us == 100_000_000
    assert hdr.metadata == {"transport": "serial:/dev/pts/3:57600"}
    recs = list(C.read_capture(path))
    assert recs == [C.CaptureRecord(100_000_000, 0, b"\x61\x2a\x3e"),
                    C.CaptureRecord(100_500_000, 1, b"\xff\x09" * 100),
                    C.CaptureRecord(42, 0, b"x")]


def test_layout_is_as_documented(tmp_path):
    path = tmp_path / "b.cap"
    with C.CaptureWriter(path, clock=lambda: 1.0) as w:
        w.write(C.DOWNLINK, b"ab")
    raw = path.read_bytes()
    magic, version, base, _, start, mlen = struct.unpack_from("<8sHBBQH", raw)
    assert (magic, version, base, start) == (b"TNDMCAP\0", 1, 0, 1_000_000)
    off = 22 + mlen
    assert struct.unpack_from("<QBI", raw, off) == (1_000_000, 1, 2) and raw[off + 13:] == b"ab"


def test_truncated_tail_is_tolerated_unless_strict(tmp_path):
    path = tmp_path / "c.cap"
    with C.CaptureWriter(path) as w:
        w.write(C.UPLINK, b"hello")
        w.write(C.DOWNLINK, b"world!")
    raw = path.read_bytes()
    path.write_bytes(raw[:-3])
    assert [r.data for r in C.read_capture(path)] == [b"hello"]
    with pytest.raises(C.CaptureError, match="truncated"):
        list(C.read_capture(path, strict=True))


def test_bad_files_are_refused(tmp_path):
    p = tmp_path / "d.cap"
    p.write_bytes(b"not a capture at all, really")
    with pytest.raises(C.CaptureError, match="not a Tandem capture"):
        list(C.read_capture(p))
    with C.CaptureWriter(p) as w:
        w.write(C.UPLINK, b"x")
    raw = bytearray(p.read_bytes())
    raw[-6] = 7                                 # direction byte of the record
    p.write_bytes(bytes(raw))
    with pytest.raises(C.CaptureError, match="direction"):
        list(C.read_capture(p))
    with pytest.raises(ValueError):
        C.CaptureWriter(tmp_path / "e.cap").write(2, b"x")


def test_records_reach_the_file_before_close(tmp_path):
    path = tmp_path / "f.cap"
    w = C.CaptureWriter(path)
    w.write(C.UPLINK, b"abc")
    assert [r.data for r in C.read_capture(path)] == [b"abc"]     # flushed at once
    w.close()


def test_sync_happens_within_the_interval_off_the_writer_thread(tmp_path, monkeypatch):
    import threading
    import time as _time
    from onboard import filesync
    synced = []
    real_fsync = filesync.os.fsync
    monkeypatch.setattr(filesync.os, "fsync", lambda fd: (synced.append(threading.current_thread().name),
                                                          real_fsync(fd)))
    w = C.CaptureWriter(tmp_path / "g.cap", sync_interval_s=0.05)
    _time.sleep(0.2)
    assert synced == []                          # nothing written since the header: no fsync
    w.write(C.UPLINK, b"a")
    deadline = _time.monotonic() + 1.0
    while not synced and _time.monotonic() < deadline:
        _time.sleep(0.01)
    assert synced == ["fsync"]                   # within the interval, by the fsync thread
    w.close()
    assert list(C.read_capture(tmp_path / "g.cap"))[0].data == b"a"


def test_capture_transport_records_both_directions(tmp_path):
    path = tmp_path / "h.cap"
    inner = _Loopback()
    tr = C.CaptureTransport(inner, C.CaptureWriter(path))
    tr.write(b"123")
    assert tr.read() == b"321"
    assert tr.read() == b""
    tr.close()
    assert inner.closed
    assert [(r.direction, r.data) for r in C.read_capture(path)] == [(0, b"123"), (1, b"321")]
