"""`sim_vehicle fly --processes`: a flight with real processes, in real time.

Starts `sim_vehicle serve` (the SITL Hummingbird behind a pseudo-terminal, streaming
Vicon over UDP) and `onboard` (the flight software, opening that pseudo-terminal with
pyserial and listening to the Vicon stream), waits for the flight to end, stops both by
their process ids, and rebuilds the same `FlightRecord` the in-process runner makes from
the two processes' logs: the vehicle's truth log and the onboard flight log, joined on the
wall clock.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from onboard.flight import Event
from onboard.flightlog import read_csv_log
from onboard.guidance.paths import make_path
from sim_vehicle.metrics import FlightRecordBuilder
from sim_vehicle.runner import (FlightError, FlightResult, VehicleResult, reference_position,
                                 reference_quaternion)
from sim_vehicle.scenario import Scenario
from sim_vehicle.supervisor import StartupError, read_endpoints, stop_process

STARTUP_TIMEOUT_S = 60.0
FLYING_MODES = ("flying", "holding")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _read_endpoints(proc: subprocess.Popen, timeout_s: float) -> dict[str, str]:
    """The LINK/MOCAP lines `sim_vehicle serve` prints before READY."""
    try:
        return read_endpoints(proc, timeout_s)
    except StartupError as exc:
        raise FlightError(str(exc)) from None


def _stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    stop_process(proc, timeout_s)


def fly_processes(scenario: Scenario, condition: str = "nominal", *, seed: int | None = None,
                  work_dir: str | Path | None = None, progress=None, capture: bool = False) -> FlightResult:
    if len(scenario.vehicles) != 1:
        raise FlightError(f"{scenario.name}: fly --processes takes one vehicle (got {len(scenario.vehicles)})")
    spec = scenario.vehicles[0]
    scenario.condition(condition)          # refuse an unknown condition before starting anything
    tmp = None
    if work_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="tandem-fly-")
        work_dir = tmp.name
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    truth_log, flight_log = work / "truth.csv", work / "onboard.csv"
    vehicle_summary, onboard_summary = work / "vehicle.json", work / "onboard.json"
    for stale in (truth_log, flight_log, vehicle_summary, onboard_summary):
        stale.unlink(missing_ok=True)          # a kept work dir must not end the next flight early
    port = free_udp_port()
    python = sys.executable
    serve_cmd = [python, "-m", "sim_vehicle.cli", "serve", str(scenario.file), "--condition", condition,
                 "--mocap-port", str(port), "--truth-log", str(truth_log), "--summary", str(vehicle_summary)]
    if seed is not None:
        serve_cmd += ["--seed", str(seed)]
    if capture:
        serve_cmd += ["--capture", str(work / "vehicle.cap")]
    wall0 = time.perf_counter()
    serve_p = subprocess.Popen(serve_cmd, stdout=subprocess.PIPE, stderr=open(work / "serve.err", "wb"))
    onboard_p = None
    try:
        endpoints = _read_endpoints(serve_p, STARTUP_TIMEOUT_S)
        onboard_cmd = [python, "-m", "onboard.cli", "--vehicle", endpoints["LINK"],
                       "--mocap", f"udp:127.0.0.1:{port}", "--id", str(spec.id),
                       "--airframe", str(spec.airframe_path), "--path", scenario.path,
                       "--controller", spec.controller, "--gains", spec.gains,
                       "--rate-hz", str(scenario.control_rate_hz), "--imu-period-ms", str(scenario.imu.period_ms),
                       "--duration-s", str(scenario.duration_s), "--log", str(flight_log),
                       "--summary", str(onboard_summary)]
        if capture:
            onboard_cmd += ["--capture", str(work / "onboard.cap")]
        for name, value in scenario.options_for(spec).items():
            onboard_cmd += [f"--{name}", str(value)]
        onboard_p = subprocess.Popen(onboard_cmd, stderr=open(work / "onboard.err", "wb"))
        deadline = time.monotonic() + STARTUP_TIMEOUT_S + scenario.duration_s
        next_progress = time.monotonic() + 1.0
        while onboard_p.poll() is None:
            if onboard_summary.exists():
                # The flight is over: stop the vehicle now, before the HLP's 300 ms command
                # timeout can count the onboard process's shutdown as a lost link.
                _stop(serve_p)
            if time.monotonic() > deadline:
                raise FlightError(f"onboard did not finish within {deadline:g} s")
            if serve_p.poll() is not None and not onboard_summary.exists():
                raise FlightError(f"sim_vehicle serve died with {serve_p.returncode} "
                                  f"({(work / 'serve.err').read_text()[-2000:]})")
            time.sleep(0.02)
            if progress is not None and time.monotonic() >= next_progress:
                progress(time.perf_counter() - wall0)
                next_progress += 1.0
        if onboard_p.returncode != 0:
            raise FlightError(f"onboard exited with {onboard_p.returncode}: "
                              f"{(work / 'onboard.err').read_text()[-2000:]}")
    finally:
        if onboard_p is not None:
            _stop(onboard_p)
        _stop(serve_p)
    wall = time.perf_counter() - wall0
    result = _assemble(scenario, condition, truth_log, flight_log, vehicle_summary, onboard_summary, wall)
    if tmp is not None:
        tmp.cleanup()
    return result


def _assemble(scenario: Scenario, condition: str, truth_log: Path, flight_log: Path,
              vehicle_summary: Path, onboard_summary: Path, wall: float) -> FlightResult:
    truth = read_csv_log(truth_log)
    flight = read_csv_log(flight_log)
    onboard = json.loads(onboard_summary.read_text())
    vehicle = json.loads(vehicle_summary.read_text())
    path_t = flight["path_t_s"]
    started = np.nonzero(np.isfinite(path_t))[0]
    if not started.size:
        raise FlightError(f"the onboard process never started the path (events: {onboard.get('events')})")
    # The path's t = 0 on the wall clock (both processes stamp time.time()).
    t0_wall = float(np.median(flight["wall_s"][started] - path_t[started]))
    path = make_path(scenario.path)
    modes = flight["mode"]
    builder = FlightRecordBuilder()
    cmd_wall = flight["wall_s"]
    x_cols = np.column_stack([truth[f"x{i}"] for i in range(17)])
    t0_plant_wall = vehicle.get("t0_wall_s")
    truth_wall = truth["wall_s"] if t0_plant_wall is None else t0_plant_wall + truth["t_s"]
    for wall_s, x in zip(truth_wall, x_cols):
        tp = wall_s - t0_wall
        if tp < 0.0 or tp > scenario.duration_s:
            continue
        i = int(np.searchsorted(cmd_wall, wall_s, side="right")) - 1
        if i < 0 or modes[i] not in FLYING_MODES:
            continue
        ref = path.reference(min(tp, path.duration_s))
        builder.append(tp, x, reference_position(scenario, ref), reference_quaternion(scenario, ref), flight["thrust_n"][i],
                       [flight["tau_x_nm"][i], flight["tau_y_nm"][i], flight["tau_z_nm"][i]])
    if len(builder) == 0:
        raise FlightError("no overlapping samples between the vehicle and onboard logs")
    link = dict(onboard["link"])
    link["frames_bad"] = link["frames_bad_downlink"] + sum(
        vehicle.get(k, 0) for k in ("rx_bad_crc", "rx_bad_length", "rx_unknown_type", "rx_bad_value"))
    link["command_timeouts"] = vehicle.get("command_timeouts", 0)
    # The plant's clock started at the first uplink byte; the path's a little later.
    path_t0_plant = float(onboard.get("path_t0_s") or 0.0) - float(onboard.get("first_uplink_s") or 0.0)
    events = [Event(**e) for e in onboard.get("events", [])]
    result = VehicleResult(scenario.vehicles[0].id, builder.build(), link, events, path_t0_plant,
                           deadline_misses=int(onboard.get("deadline_misses", 0)),
                           control_step_ms=onboard.get("control_step_ms"))
    return FlightResult(scenario, condition, [result], wall, "processes")
