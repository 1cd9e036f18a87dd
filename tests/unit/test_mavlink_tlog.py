"""TlogWriter (onboard.links.mavlink.tlog): read back by pymavlink, signed packets unsigned."""

from __future__ import annotations

import struct

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink.tlog import TlogError, TlogWriter, unsigned_packet

M = mavlink2
KEY = bytes(range(32))


def packets(n, mav):
    out = []
    for i in range(n):
        msg = M.MAVLink_heartbeat_message(2, 12, 1, i, 3, 3) if i % 2 else \
            M.MAVLink_attitude_message(i, 0.1 * i, 0.0, 0.0, 0.0, 0.0, 0.0)
        out.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def read_back(path):
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while True:
        m = conn.recv_match()
        if m is None:
            break
        out.append(m)
    conn.close()
    return out


def test_pymavlink_reads_everything_with_timestamps(tmp_path):
    path = tmp_path / "flight.tlog"
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    pkts = packets(20, mav)
    v1 = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav, force_mavlink1=True)
    times = [1_700_000_000.0 + 0.05 * i for i in range(21)]
    with TlogWriter(path) as w:
        for p, t in zip(pkts + [v1], times):
            w.write(p, t)
    raw = path.read_bytes()
    assert struct.unpack(">Q", raw[:8])[0] == 1_700_000_000_000_000
    assert raw[8:8 + len(pkts[0])] == pkts[0]
    msgs = read_back(path)
    assert [m.get_type() for m in msgs] == ["ATTITUDE", "HEARTBEAT"] * 10 + ["HEARTBEAT"]
    for m, t in zip(msgs, times):
        assert m._timestamp == pytest.approx(t, abs=2e-6)
    assert msgs[3].custom_mode == 3 and msgs[2].time_boot_ms == 2


def test_signed_packets_logged_unsigned(tmp_path):
    signer = M.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key, signer.signing.sign_outgoing = KEY, True
    signer.signing.link_id, signer.signing.timestamp = 3, 123456789
    signed = M.MAVLink_heartbeat_message(2, 12, 129, 65536, 4, 3).pack(signer)
    assert signed[2] & 1 and len(signed) == 12 + signed[1] + 13
    plain = unsigned_packet(signed)
    assert len(plain) == len(signed) - 13 and plain[2] & 1 == 0
    assert plain[3:-2] == signed[3:-15]                          # rest of header, payload
    assert plain[-2:] != signed[-15:-13]                         # the CRC had to change
    # A strict parser (no robust parsing) accepts it: the CRC is valid.
    (m,) = M.MAVLink(None).parse_buffer(bytearray(plain))
    assert m.get_type() == "HEARTBEAT" and m.custom_mode == 65536
    # Unsigned and MAVLink 1 packets pass unchanged.
    other = M.MAVLink(None, srcSystem=1, srcComponent=1)
    unsigned = M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(other)
    assert unsigned_packet(unsigned) == unsigned
    path = tmp_path / "signed.tlog"
    with TlogWriter(path) as w:
        w.write(signed, 1.0e9)
        w.write(unsigned, 1.0e9 + 1)
    assert KEY not in path.read_bytes() and signed[-6:] not in path.read_bytes()
    msgs = read_back(path)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HEARTBEAT"]
    assert msgs[0].get_signed() is False or msgs[0].get_signed() == 0


def test_flush_fsync_and_errors(tmp_path):
    path = tmp_path / "x.tlog"
    w = TlogWriter(path, fsync_period_s=0.05)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    w.write(packets(1, mav)[0])                                  # default time: now
    assert path.stat().st_size > 8                               # flushed at once
    with pytest.raises(TlogError):
        w.write(b"")
    with pytest.raises(TlogError):
        w.write(b"\xfd", float("nan"))
    import time
    deadline = time.monotonic() + 2.0
    while w._fsync.syncs == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert w._fsync.syncs >= 1
    w.close()
    with pytest.raises(TlogError):
        w.write(b"\xfd\x00")
    assert w.packets == 1
