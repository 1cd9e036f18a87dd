"""``gcs log show`` / ``log plot`` on a tlog written by onboard's TlogWriter."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs import GcsError
from gcs.cli import main
from gcs.tlogview import plot_tlog, summarize_tlog
from onboard.links.mavlink.tlog import TlogWriter

M = mavlink2
T0 = 1_700_000_000.0
LOITER = (4 << 16) | (3 << 24)
MISSION = (4 << 16) | (4 << 24)


def make_tlog(path):
    w = TlogWriter(path)
    mavs = {s: M.MAVLink(None, s, 1) for s in (1, 2)}
    gcs = M.MAVLink(None, 255, 190)
    n = {"packets": 0}

    def put(mav, msg, t):
        w.write(msg.pack(mav), T0 + t)
        mav.seq = (mav.seq + 1) % 256
        n["packets"] += 1

    for k in range(50):                     # 10 s at 5 Hz
        t = k * 0.2
        for s, mav in mavs.items():
            if k % 5 == 0:
                mode = LOITER if (s == 2 or k < 20) else MISSION
                put(mav, M.MAVLink_heartbeat_message(2, 12, 1 | 4 | 8 | 16 | 128, mode, 4, 3), t)
            a = 0.1 * k
            put(mav, M.MAVLink_local_position_ned_message(int(t * 1000), math.cos(a) + s,
                                                          math.sin(a), -1.5, 0, 0, 0), t)
            if s == 1:
                put(mav, M.MAVLink_position_target_local_ned_message(
                    int(t * 1000), M.MAV_FRAME_LOCAL_NED, 0b110111111000, math.cos(a) + s,
                    math.sin(a), -1.5, 0, 0, 0, 0, 0, 0, 0, 0), t)
            put(mav, M.MAVLink_attitude_message(int(t * 1000), 0.1, -0.05, a, 0, 0, 0), t)
        if k % 5 == 0:
            put(gcs, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), t)
    put(mavs[1], M.MAVLink_statustext_message(M.MAV_SEVERITY_WARNING, b"Arming denied: test", 0, 0), 9.9)
    w.close()
    return n["packets"]


def test_summary_counts_span_modes_and_statustexts(tmp_path):
    f = tmp_path / "flight.tlog"
    total = make_tlog(f)
    s = summarize_tlog(f)
    assert s.packets == total
    assert s.duration_s == pytest.approx(9.9, abs=1e-3)
    assert s.counts_by_type["HEARTBEAT"] == 30 and s.counts_by_type["ATTITUDE"] == 100
    assert s.counts_by_type["POSITION_TARGET_LOCAL_NED"] == 50
    assert s.counts_by_system == {1: 50 * 3 + 10 + 1, 2: 50 * 2 + 10, 255: 10}
    assert s.modes_by_system == {1: ["LOITER", "MISSION"], 2: ["LOITER"]}   # GCS not a vehicle
    assert [(st.sysid, st.severity, st.text) for st in s.statustexts] == \
        [(1, "WARNING", "Arming denied: test")]
    only = summarize_tlog(f, ["attitude"])
    assert only.counts_by_type == {"ATTITUDE": 100} and only.counts_by_system == {1: 50, 2: 50}


def test_log_show_cli(tmp_path, capsys):
    f = tmp_path / "flight.tlog"
    make_tlog(f)
    assert main(["log", "show", str(f), "--types", "HEARTBEAT,STATUSTEXT"]) == 0
    out = capsys.readouterr().out
    assert "HEARTBEAT" in out and "ATTITUDE" not in out
    assert "system 1: LOITER -> MISSION" in out and "Arming denied: test" in out
    assert main(["log", "show", str(tmp_path / "none.tlog")]) == 2


def test_plot_writes_pngs_per_vehicle(tmp_path, capsys):
    f = tmp_path / "flight.tlog"
    make_tlog(f)
    files = plot_tlog(f, tmp_path / "plots")
    names = sorted(p.rsplit("/", 1)[-1] for p in files)
    assert names == sorted(f"vehicle{s}_{k}.png" for s in (1, 2) for k in ("path", "altitude", "attitude"))
    for p in files:
        with open(p, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert main(["log", "plot", str(f), "--out", str(tmp_path / "cli")]) == 0
    assert len(capsys.readouterr().out.split()) == 6


def test_plot_of_a_log_without_positions_is_an_error(tmp_path):
    f = tmp_path / "hb.tlog"
    w = TlogWriter(f)
    w.write(M.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(M.MAVLink(None, 1, 1)), T0)
    w.close()
    with pytest.raises(GcsError, match="nothing|no LOCAL_POSITION_NED"):
        plot_tlog(f, tmp_path / "out")
