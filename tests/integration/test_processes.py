"""End-to-end flights with real processes: `sim_vehicle serve` behind a pseudo-terminal and
a Vicon UDP stream, `onboard` opening that pty with pyserial. Real time, so kept short."""

from __future__ import annotations

import json
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from onboard.links.asctec import protocol as hl
from onboard.links.capture import DOWNLINK, UPLINK, read_capture

from sim_vehicle.flights.processes import _read_endpoints, fly_processes
from sim_vehicle.links.ports import free_udp_port
from sim_vehicle.flights.runner import fly_in_process
from sim_vehicle.experiments.scenario import SCENARIO_DIR, load_scenario

pytestmark = pytest.mark.processes


def _short_path1(tmp_path: Path, duration_s: float) -> Path:
    text = (SCENARIO_DIR / "hinf-quat-path1.toml").read_text()
    text = re.sub(r"^duration_s = .*$", f"duration_s = {duration_s}", text, flags=re.M)
    path = tmp_path / "path1-short.toml"
    path.write_text(text)
    return path


# A flight in real time shares the host with everything else: on the 2-core test VMs a
# process is now and then descheduled for 100+ ms (docs/results.md, "Real processes"), and a
# command held through such a stall shows up as tracking error. A flight whose tracking
# figures miss is flown again, up to ATTEMPTS times in all; every attempt is printed, and the
# link and capture checks hold for each. Broken tracking fails all of them.
ATTEMPTS = 3


def _check_link_and_captures(v, work: Path, duration_s: float) -> None:
    # The link really was the pty, and both ends recorded it.
    assert (work / "vehicle.cap").stat().st_size > 10_000
    assert (work / "onboard.cap").stat().st_size > 10_000
    assert v["link"]["frames_bad"] == 0
    # The captures replay: fed back through the codec, the onboard's record holds every
    # frame it sent, and the vehicle's record the same uplink byte for byte (but for the
    # last frame or two, still on the emulated radio when the vehicle was stopped).
    onboard_up = b"".join(r.data for r in read_capture(work / "onboard.cap") if r.direction == UPLINK)
    vehicle_up = b"".join(r.data for r in read_capture(work / "vehicle.cap") if r.direction == UPLINK)
    assert onboard_up.startswith(vehicle_up) and len(onboard_up) - len(vehicle_up) <= 2 * 26
    up = hl.FrameParser("uplink")
    assert len(up.feed(onboard_up)) == v["link"]["frames_sent"] and up.bad_crc == up.bad_length == 0
    down = hl.FrameParser("downlink")
    imu = [p for p in down.feed(b"".join(r.data for r in read_capture(work / "onboard.cap")
                                         if r.direction == DOWNLINK)) if isinstance(p, hl.Imu)]
    assert len(imu) > 0.9 * 100 * duration_s and down.bad_crc == 0


def _tracking_misses(result, v, ref) -> list[str]:
    misses = []
    if result["caught_s"] is None or result["caught_s"] > 3.0:
        misses.append(f"caught_s {result['caught_s']}")
    if v["link"]["command_timeouts"] != 0:
        misses.append(f"{v['link']['command_timeouts']} HLP command timeouts")
    for k in ("x_m", "y_m", "z_m"):
        if v["rmse_after_capture"][k] > 0.03:
            misses.append(f"{k} after capture {v['rmse_after_capture'][k]:.4f} > 0.03")
        # the thesis' whole-run figure agrees with the in-process one to within 25 %
        a, b = v["rmse"][k], ref["rmse"][k]
        if abs(a - b) > 0.25 * b:
            misses.append(f"{k} whole run {a:.4f} vs in-process {b:.4f}")
    return misses


def test_processes_flight_tracks_path1_like_in_process(tmp_path):
    scenario = load_scenario(str(_short_path1(tmp_path, 12.0)))
    ref = fly_in_process(scenario, "nominal").to_json()["vehicles"]["1"]
    attempts = []
    for attempt in range(ATTEMPTS):
        work = tmp_path / f"work{attempt}"
        result = fly_processes(scenario, "nominal", work_dir=work, capture=True).to_json()
        v = result["vehicles"]["1"]
        assert result["run"] == "processes"
        _check_link_and_captures(v, work, scenario.duration_s)
        # every missed deadline is listed with its times, and set beside the stall probe's record
        late = json.loads((work / "onboard.json").read_text())["late_ticks_s"]
        assert len(late) == v["deadline_misses"] and all(ran - due > 0.02 for due, ran, _ in late)
        assert result["host_stalls"]["probed_s"] >= scenario.duration_s
        assert 0 <= v["deadline_misses_host_stall"] <= v["deadline_misses"]
        misses = _tracking_misses(result, v, ref)
        print(f"attempt {attempt + 1}: " + ", ".join(
            f"{k} {v['rmse'][k]:.4f} (in-process {ref['rmse'][k]:.4f}), after capture "
            f"{v['rmse_after_capture'][k]:.4f}" for k in ("x_m", "y_m", "z_m"))
            + f"; missed deadlines {v['deadline_misses']}; " + ("; ".join(misses) or "ok"))
        attempts.append(misses)
        if not misses:
            return
    raise AssertionError(f"no --processes flight tracked like in-process in {ATTEMPTS} attempts: {attempts}")


def _start(tmp_path: Path, scenario_file: Path):
    port = free_udp_port()
    serve = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "serve", str(scenario_file),
                              "--mocap-port", str(port)], stdout=subprocess.PIPE,
                             stderr=open(tmp_path / "serve.err", "wb"))
    endpoints = _read_endpoints(serve, 60.0)
    onboard = subprocess.Popen([sys.executable, "-m", "onboard.cli", "--vehicle", endpoints["LINK"],
                                "--mocap", f"udp:127.0.0.1:{port}", "--path", "path1", "--gains", "path1"],
                               stderr=subprocess.PIPE)
    return serve, onboard


def _wait_line(proc, pattern: str, timeout_s: float) -> tuple[float, str]:
    fd = proc.stderr.fileno()
    deadline = time.monotonic() + timeout_s
    buf = b""
    while time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 0.05)
        if r:
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buf += chunk
            for line in buf.decode(errors="replace").splitlines():
                if pattern in line:
                    return time.monotonic(), line
    raise AssertionError(f"no line with {pattern!r} within {timeout_s} s; got: {buf.decode(errors='replace')}")


def test_onboard_reports_a_lost_vehicle_link_within_half_a_second(tmp_path):
    serve, onboard = _start(tmp_path, SCENARIO_DIR / "hinf-quat-path1.toml")
    try:
        _wait_line(onboard, "flying path", 60.0)
        time.sleep(1.0)
        t_cut = time.monotonic()
        serve.send_signal(signal.SIGSTOP)         # the vehicle goes silent mid-flight
        t_report, line = _wait_line(onboard, "vehicle link lost", 5.0)
        assert "CRITICAL" in line
        print("link-loss report delay", t_report - t_cut)
        assert t_report - t_cut <= 0.5, t_report - t_cut
    finally:
        serve.send_signal(signal.SIGCONT)
        for p in (onboard, serve):
            p.terminate()
            p.wait(10)
