"""The ``gcs`` command line: argument errors (exit 2, nothing sent), exit codes, output."""

from __future__ import annotations

import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs.cli import main
from gcs.tlogview import summarize_tlog
from onboard.guidance.paths import PATHS
from sim_vehicle.links.ports import free_udp_port
from test_gcs_protocols import ParamPeer, PARAMS, ScriptedVehicle, ack

M = mavlink2


@pytest.fixture
def listener():
    """A UDP socket standing in for a vehicle the GCS would talk to with udpout."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.6)
    yield s
    s.close()


def received_anything(sock) -> bool:
    try:
        sock.recv(65535)
        return True
    except socket.timeout:
        return False


@pytest.fixture
def vehicle():
    made = []

    def make(**kw):
        port = free_udp_port()
        peer = ScriptedVehicle(port, **kw)
        made.append(peer)
        return peer, ["--connect", f"udpin:127.0.0.1:{port}", "--timeout-s", "2"]
    yield make
    for p in made:
        p.close()


def test_unknown_path_exits_2_and_sends_nothing(listener, capsys):
    url = f"udpout:127.0.0.1:{listener.getsockname()[1]}"
    assert main(["--connect", url, "--timeout-s", "0.3", "fly", "no-such-path"]) == 2
    err = capsys.readouterr().err
    assert "unknown path 'no-such-path'" in err and "exp-circle" in err
    assert not received_anything(listener)
    # control: the same link with a valid command does send (our GCS heartbeat)
    assert main(["--connect", url, "--timeout-s", "0.3", "status"]) == 1
    assert received_anything(listener)
    assert "no vehicle heard" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["--sysid", "0", "arm"], ["--sysid", "x", "arm"], ["--sysid", "1,all", "arm"], ["--sysid", "1,,2", "arm"],
    ["--sysid", "1,256", "arm"], ["--timeout-s", "-1", "arm"],
    ["takeoff", "-2"], ["takeoff", "nan"], ["frobnicate"], [], ["mission"], ["params", "set", "X"],
    ["log", "plot", "f.tlog"], ["--source-system", "256", "status"],
])
def test_argument_errors_exit_2(argv, listener):
    url = f"udpout:127.0.0.1:{listener.getsockname()[1]}"
    assert main(["--connect", url] + argv) == 2
    assert not received_anything(listener)


@pytest.mark.parametrize("text, wanted", [("all", None), ("ALL", None), ("3", [3]), ("2,1,2", [1, 2]), (" 1 , 5", [1, 5])])
def test_sysid_selects_one_a_list_or_all(text, wanted):
    from gcs.cli import build_parser
    assert build_parser().parse_args(["--sysid", text, "status"]).sysid == wanted


def test_bad_mission_file_exits_2_naming_the_line(tmp_path, listener, capsys):
    f = tmp_path / "m.waypoints"
    f.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n1\t0\t3\t16\t0\t0\t0\n")
    url = f"udpout:127.0.0.1:{listener.getsockname()[1]}"
    assert main(["--connect", url, "mission", "upload", str(f)]) == 2
    assert f"{f}:3: expected 12" in capsys.readouterr().err
    assert not received_anything(listener)


def test_refusal_exit_1_prints_vehicle_reason(vehicle, capsys):
    peer, conn = vehicle(sysid=4)

    def deny(p, m):
        ack(p, m, M.MAV_RESULT_DENIED)
        p.statustext("Arming denied: battery low")
    peer.on("COMMAND_LONG", deny)
    assert main(conn + ["arm"]) == 1
    assert "vehicle 4: refused (DENIED): Arming denied: battery low" in capsys.readouterr().err


def test_fly_sends_path_index_and_exit_0(vehicle, capsys):
    peer, conn = vehicle()
    peer.on("COMMAND_LONG", lambda p, m: ack(p, m, M.MAV_RESULT_ACCEPTED))
    assert main(conn + ["--sysid", "1", "fly", "exp-circle"]) == 0
    cmd = peer.of("COMMAND_LONG")[-1]
    assert (cmd.command, cmd.param1) == (31010, float(list(PATHS).index("exp-circle")))
    assert "vehicle 1: fly exp-circle accepted" in capsys.readouterr().out


def test_timeout_exit_1(vehicle, capsys):
    peer, conn = vehicle()
    assert main(conn + ["land"]) == 1
    assert "vehicle 1: timed out: no COMMAND_ACK for NAV_LAND after 4 attempts" in capsys.readouterr().err
    assert len(peer.of("COMMAND_LONG")) == 4


def test_status_row(vehicle, capsys):
    peer, conn = vehicle(sysid=3)

    def tick(p, now):
        p.send(M.MAVLink_local_position_ned_message(0, 1.0, -2.0, -1.5, 0, 0, 0))
        p.send(M.MAVLink_attitude_message(0, 0.0, 0.0, 1.5707963, 0, 0, 0))
        p.send(M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_IN_AIR))
    peer.tickers.append(tick)
    assert main(conn + ["status"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:4] == ["sys", "mode", "armed", "landed"]
    row = lines[1].split()
    assert row[:8] == ["3", "LOITER", "no", "IN_AIR", "1.00", "-2.00", "-1.50", "1.50"]
    assert row[10] == "90.0" and row[13] == "100"         # yaw deg, link %


def test_params_list_out_file(vehicle, tmp_path, capsys):
    peer, conn = vehicle()
    ParamPeer(peer, PARAMS, drop={2})
    out = tmp_path / "v.params"
    assert main(conn + ["params", "list", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"vehicle 1: {len(PARAMS)} parameters" in text and "MIS_TAKEOFF_ALT" in text
    rows = [l.split("\t") for l in out.read_text().splitlines() if not l.startswith("#")]
    assert len(rows) == len(PARAMS) and rows[0] == ["1", "1", "MAV_SYS_ID", "1", "6"]


def test_log_record_writes_both_directions(vehicle, tmp_path, capsys):
    peer, conn = vehicle(sysid=2)
    f = tmp_path / "rec.tlog"
    assert main(conn + ["log", "record", str(f), "--duration-s", "1.2"]) == 0
    s = summarize_tlog(f)
    assert s.counts_by_system.get(2, 0) >= 4            # the vehicle's 5 Hz heartbeats
    assert s.counts_by_system.get(255, 0) >= 1          # our own GCS heartbeats


def test_a_signal_inside_stop_on_signals_sets_stop_and_raises_nothing():
    # `gcs log record` and `formation relay` end on Ctrl-C: inside this the signal is a flag,
    # never a KeyboardInterrupt in the middle of a held lock (which hung `log record`'s clean-up)
    import os
    import signal
    import threading

    from gcs.output import ProgressLine, stop_on_signals

    before = signal.getsignal(signal.SIGINT)
    line = ProgressLine()
    stop = threading.Event()
    with stop_on_signals(stop):
        with line.lock:                      # where a KeyboardInterrupt would have left it held
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.wait(1.0)
        os.kill(os.getpid(), signal.SIGTERM)
    assert stop.is_set()
    assert signal.getsignal(signal.SIGINT) is before
