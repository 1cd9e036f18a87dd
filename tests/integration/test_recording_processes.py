"""`onboard --record` in the real process: `sim_vehicle serve` behind a pseudo-terminal (the
same pyserial path as an XBee on /dev/ttyUSB0), a Vicon UDP stream, a pymavlink ground
station over UDP; the recording replays identical, and a `kill -9` loses at most a second."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from onboard.recording.reader import read_recording
from onboard.recording.replay import replay_file
from sim_vehicle.experiments.scenario import SCENARIO_DIR
from sim_vehicle.flights.processes import _read_endpoints
from sim_vehicle.links.ports import free_udp_port

from tests.integration.test_processes import _wait_line

pytestmark = pytest.mark.processes


def _start(tmp_path: Path, record: Path, extra=()):
    port = free_udp_port()
    serve = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "serve", str(SCENARIO_DIR / "hinf-quat-path1.toml"),
                              "--mocap-port", str(port)], stdout=subprocess.PIPE,
                             stderr=open(tmp_path / "serve.err", "wb"))
    endpoints = _read_endpoints(serve, 60.0)
    onboard = subprocess.Popen([sys.executable, "-m", "onboard.cli", "--vehicle", endpoints["LINK"],
                                "--mocap", f"udp:127.0.0.1:{port}", "--path", "path1", "--gains", "path1",
                                "--record", str(record), *extra], stderr=subprocess.PIPE)
    return serve, onboard


def _stop(*procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


def test_onboard_record_of_a_flight_replays_identical(tmp_path):
    rec = tmp_path / "flight.mcap"
    serve, onboard = _start(tmp_path, rec)
    try:
        _wait_line(onboard, "flying path", 60.0)
        time.sleep(3.0)
        onboard.send_signal(signal.SIGTERM)
        assert onboard.wait(10) == 0
    finally:
        _stop(onboard, serve)
    recording = read_recording(rec)
    assert not recording.truncated
    assert recording.metadata["driver"] == "onboard"
    assert recording.metadata["vehicle_link"].startswith("serial:")     # the pty, through pyserial
    report = replay_file(rec)
    assert report["identical"], report["first_divergence"]
    assert report["ticks_compared"] > 150
    ch = report["channels"]
    assert ch["/asctec/uplink"]["recorded"] == ch["/asctec/uplink"]["replayed"] > 100
    assert ch["/asctec/downlink"]["recorded"] > 200 and ch["/vicon/datagram"]["recorded"] > 100
    # and re-flown in SITL from its first Vicon pose, rotors turning as its first IMU frame said
    from sim_vehicle.flights.refly import refly
    again = refly(rec)
    assert again["compared"] == "estimate" and again["same_modes"], again
    assert again["rmse_3d_m"] < 0.05, again["rmse_m"]


@pytest.mark.slow
def test_onboard_record_of_a_mavlink_session_replays_identical(tmp_path):
    """A pymavlink ground station arms the vehicle and takes off over UDP."""
    gcs_port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190)
    rec = tmp_path / "session.mcap"
    serve, onboard = _start(tmp_path, rec, ["--mavlink", f"udp:127.0.0.1:{gcs_port}",
                                            "--param", "TDM_LINK_TO_S=0.5", "--param", "TDM_MOCAP_TO_S=0.5"])
    try:
        assert gcs.wait_heartbeat(timeout=60) is not None
        deadline = time.monotonic() + 20.0
        armed = took_off = False
        while time.monotonic() < deadline and not took_off:
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            if not armed:
                gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            else:
                gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, *[float("nan")] * 7)
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                m = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
                if m is not None and m.result == mavutil.mavlink.MAV_RESULT_ACCEPTED:
                    if m.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                        armed = True
                    elif m.command == mavutil.mavlink.MAV_CMD_NAV_TAKEOFF:
                        took_off = True
        assert took_off
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            time.sleep(0.5)
        onboard.send_signal(signal.SIGTERM)
        assert onboard.wait(10) == 0
    finally:
        _stop(onboard, serve)
        gcs.close()
    report = replay_file(rec)
    assert report["identical"], report["first_divergence"]
    ch = report["channels"]
    assert ch["/mavlink/0/rx"]["recorded"] >= 4                       # heartbeats and the two commands
    assert ch["/mavlink/0/tx"]["recorded"] == ch["/mavlink/0/tx"]["replayed"] > 100
    modes = [m.data["mode"] for m in read_recording(rec).messages if m.topic == "/tandem/mode"]
    assert "takeoff" in modes, modes


def test_kill_9_of_a_recording_onboard_loses_at_most_a_second(tmp_path):
    rec = tmp_path / "killed.mcap"
    serve, onboard = _start(tmp_path, rec)
    try:
        _wait_line(onboard, "flying path", 60.0)
        time.sleep(3.3)
        t_kill = time.time()
        os.kill(onboard.pid, signal.SIGKILL)
        onboard.wait(10)
    finally:
        _stop(onboard, serve)
    recording = read_recording(rec)
    assert recording.truncated
    ticks = [m.data for m in recording.messages if m.topic == "/clock/tick"]
    lost_s = t_kill - ticks[-1]["wall_s"]          # the onboard's wall clock (time.time()) at its last tick kept
    print(f"kill -9: last recorded tick {lost_s:.3f} s before the kill; {len(ticks)} ticks kept")
    assert 0.0 <= lost_s <= 1.0, lost_s
    report = replay_file(rec)
    assert report["identical"] and report["truncated"], report["first_divergence"]
    # cut again at half its length: what it holds still replays identical
    half = tmp_path / "half.mcap"
    half.write_bytes(rec.read_bytes()[: rec.stat().st_size // 2])
    report = replay_file(half)
    assert report["identical"] and report["truncated"] and report["ticks_compared"] > 20


def test_sim_vehicle_run_record_dir_records_each_autopilot(tmp_path):
    """`sim_vehicle run -n 2 --record DIR`: one recording per onboard autopilot (their team
    link included), each replaying identical."""
    from tests.support.sitl_run import SPEEDUP_4X, start_sitl, stop_sitl
    rec_dir = tmp_path / "rec"
    sitl = start_sitl(tmp_path / "sitl", 2, "--record", str(rec_dir), *SPEEDUP_4X)
    try:
        # until both onboards have logged 3 s of control ticks (150 rows): what the replays
        # below need, however fast the loaded host lets the 4x vehicles go
        logs = [sitl.work / f"onboard{vid}.csv" for vid in (1, 2)]
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not all(p.exists() and p.read_text().count("\n") > 150 for p in logs):
            time.sleep(0.1)
    finally:
        stop_sitl(sitl)
    for vid in (1, 2):
        path = rec_dir / f"vehicle{vid}.mcap"
        report = replay_file(path)
        assert report["identical"], (path, report["first_divergence"])
        ch = report["channels"]
        assert ch["/mavlink/0/tx"]["recorded"] == ch["/mavlink/0/tx"]["replayed"] > 20
        assert ch["/mavlink/2/rx"]["recorded"] > 20           # the other vehicle heard on the team link
        assert report["ticks_compared"] > 100
