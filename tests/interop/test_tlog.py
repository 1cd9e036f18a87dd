"""A flight recorded by `gcs log record` on the ground-station link while pymavlink flies
the vehicle on the API link: the tlog is standard — pymavlink's own `mavlogdump.py` reads
it — and `gcs log show` / `gcs log plot` work on it."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from tests.support.sitl_run import sitl as running_sitl

pytestmark = pytest.mark.processes


def _wait(m, pred, timeout_s: float, what: str):
    import time
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = m.recv_match(blocking=True, timeout=0.5)
        if msg is not None and pred(msg):
            return msg
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.slow
def test_gcs_records_a_standard_tlog_of_a_flight(tmp_path):
    tlog = tmp_path / "flight.tlog"
    with running_sitl(1) as s:
        rec = subprocess.Popen([sys.executable, "-m", "gcs.cli", "--connect", s.gcs_url, "log", "record",
                                str(tlog), "--duration-s", "30"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
        try:
            m = mavutil.mavlink_connection(s.api_url(), source_system=254)
            assert m.wait_heartbeat(timeout=10) is not None
            # armable (SYS_STATUS PREARM_CHECK healthy) before arming, as MAVSDK's is_armable
            _wait(m, lambda x: x.get_type() == "SYS_STATUS" and x.onboard_control_sensors_health & 0x10000000,
                  20, "armable")
            for command, params in ((400, (1, 0, 0, 0, 0, 0, 0)), (22, (math.nan,) * 7)):
                m.mav.command_long_send(1, 1, command, 0, *params)
                ack = _wait(m, lambda x: x.get_type() == "COMMAND_ACK" and x.command == command, 5, f"ack {command}")
                assert ack.result == 0, ack
            _wait(m, lambda x: x.get_type() == "EXTENDED_SYS_STATE" and x.landed_state == 2, 20, "in air")
            _wait(m, lambda x: x.get_type() == "GLOBAL_POSITION_INT" and abs(x.relative_alt - 1500) < 100, 20,
                  "1.5 m")
            m.mav.command_long_send(1, 1, 21, 0, *([0] * 3), *([math.nan] * 4))
            _wait(m, lambda x: x.get_type() == "HEARTBEAT" and not x.base_mode & 128 and
                  x.get_srcSystem() == 1, 30, "disarmed")
            m.close()
        finally:
            out, _ = rec.communicate(timeout=60)
    assert rec.returncode == 0, out

    # pymavlink reads it back, with the vehicle's heartbeats, the take-off and the landing
    log = mavutil.mavlink_connection(str(tlog))
    kinds, texts, t_prev, landed = {}, [], 0.0, set()
    while (msg := log.recv_match()) is not None:
        kinds[msg.get_type()] = kinds.get(msg.get_type(), 0) + 1
        assert msg._timestamp >= t_prev - 1e-3           # time-ordered, Unix seconds
        t_prev = msg._timestamp
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        if msg.get_type() == "EXTENDED_SYS_STATE":
            landed.add(msg.landed_state)
    assert kinds["HEARTBEAT"] >= 10 and kinds["LOCAL_POSITION_NED"] > 50
    assert {1, 2, 3, 4} <= landed                       # on ground, in air, take-off, landing
    assert any("taking off" in t for t in texts) and any("landed" in t for t in texts)

    dump = subprocess.run([sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"), "--types",
                           "HEARTBEAT", str(tlog)], capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0 and dump.stdout.count("HEARTBEAT") >= 10, dump.stderr

    show = subprocess.run([sys.executable, "-m", "gcs.cli", "log", "show", str(tlog)], capture_output=True,
                          text=True, timeout=60)
    assert show.returncode == 0 and "HEARTBEAT" in show.stdout and "TAKEOFF" in show.stdout, show.stdout
    plots = subprocess.run([sys.executable, "-m", "gcs.cli", "log", "plot", str(tlog), "--out", str(tmp_path / "png")],
                           capture_output=True, text=True, timeout=120)
    assert plots.returncode == 0, plots.stderr
    pngs = sorted((tmp_path / "png").glob("*.png"))
    assert pngs and all(p.stat().st_size > 10_000 for p in pngs)
