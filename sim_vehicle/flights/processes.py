"""`sim_vehicle fly --processes`: a flight with real processes, in real time.

Starts `sim_vehicle serve` (the SITL Hummingbird behind a pseudo-terminal, streaming
Vicon over UDP) and `onboard` (the flight software, opening that pseudo-terminal with
pyserial and listening to the Vicon stream), waits for the flight to end, stops both by
their process ids, and rebuilds the same `FlightRecord` the in-process runner makes from
the two processes' logs: the vehicle's truth log and the onboard flight log, joined on the
wall clock.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from onboard.flight import Event
from onboard.flightlog import read_csv_log
from onboard.guidance.paths import make_path
from sim_vehicle.experiments.metrics import FlightRecordBuilder
from sim_vehicle.flights.runner import (FlightError, FlightResult, VehicleResult, reference_position,
                                 reference_quaternion)
from sim_vehicle.experiments.scenario import Scenario
from sim_vehicle.flights.stall_probe import StallProbe
from sim_vehicle.flights.supervisor import StartupError, exit_report, launcher_pty, read_endpoints, stop_process
from sim_vehicle.links.ports import free_udp_port

STARTUP_TIMEOUT_S = 60.0
FLYING_MODES = ("flying", "following", "holding")


def _read_endpoints(proc: subprocess.Popen, timeout_s: float) -> dict[str, str]:
    """The LINK/MOCAP lines `sim_vehicle serve` prints before READY."""
    try:
        return read_endpoints(proc, timeout_s)
    except StartupError as exc:
        raise FlightError(str(exc)) from None


def _stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    stop_process(proc, timeout_s)


def _files(work: Path, suffix: str = "") -> dict[str, Path]:
    """A vehicle's logs in `work`; stale ones removed (a kept work dir must not end the next
    flight early)."""
    f = {"truth": work / f"truth{suffix}.csv", "onboard": work / f"onboard{suffix}.csv",
         "vehicle": work / f"vehicle{suffix}.json", "summary": work / f"onboard{suffix}.json",
         "serve_err": work / f"serve{suffix}.err", "onboard_err": work / f"onboard{suffix}.err"}
    for key in ("truth", "onboard", "vehicle", "summary"):
        f[key].unlink(missing_ok=True)
    return f


def _start_serve(scenario: Scenario, condition: str, port: int, f: dict, *, vehicle_id: int | None = None,
                 seed: int | None = None, capture: Path | None = None) -> subprocess.Popen:
    cmd = _serve_cmd(scenario, condition, port, f, None, vehicle_id=vehicle_id, seed=seed)
    if capture is not None:
        cmd += ["--capture", str(capture)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=open(f["serve_err"], "wb"))


def _start_onboard(scenario: Scenario, spec, link: str, port: int, f: dict, extra=(), *,
                   until_stopped: bool = False) -> subprocess.Popen:
    """`until_stopped`: no --duration-s; the process flies on until it is sent SIGTERM."""
    cmd = _onboard_cmd(scenario, spec, link, port, f, None, until_stopped=until_stopped)
    return subprocess.Popen(cmd + ["--rt-priority", str(ONBOARD_RT_PRIORITY)] + list(extra),
                            stderr=open(f["onboard_err"], "wb"))


# The onboard loops run at SCHED_FIFO 10 where allowed: below the stall probe (50), above every
# normal process. On a vehicle the flight software has its computer to itself; here it shares
# two cores with the simulators. Measured on the 2-core VM (five-vehicle star, 60 s): after
# each stall of the host every process is due at once, and at normal priority the onboard
# loops waited behind the simulators — 15–25 missed deadlines per vehicle beyond what the
# stalls explain, formation distance RMSE 0.019–0.033 m; at SCHED_FIFO 1–13 and 0.011–0.014 m
# while the host is quiet (docs/results.md). PX4's SITL runs its modules at real-time priority
# where it may, too. The onboard asks for it itself, after start-up (onboard/process.py).
ONBOARD_RT_PRIORITY = 10


def _wait_for_flights(procs: dict, files: dict, timeout_s: float, wall0: float, progress=None) -> None:
    """Until every onboard has exited; each vehicle is stopped as soon as its onboard wrote its
    summary — before the HLP's 300 ms command timeout can count the onboard process's shutdown
    as a lost link. FlightError when a vehicle dies first, the time runs out or an onboard fails."""
    deadline = time.monotonic() + timeout_s
    next_progress = time.monotonic() + 1.0
    while any(o.poll() is None for _, o in procs.values()):
        for vid, (serve_p, _) in procs.items():
            if files[vid]["summary"].exists():
                _stop(serve_p)
            elif serve_p.poll() is not None:
                raise FlightError(f"sim_vehicle serve of vehicle {vid} died with {serve_p.returncode} "
                                  f"({files[vid]['serve_err'].read_text()[-2000:]})")
        if time.monotonic() > deadline:
            raise FlightError(f"the onboard processes did not finish within {timeout_s:g} s")
        time.sleep(0.02)
        if progress is not None and time.monotonic() >= next_progress:
            progress(time.perf_counter() - wall0)
            next_progress += 1.0
    for vid, (_, onboard_p) in procs.items():
        if onboard_p.returncode != 0:
            raise FlightError(exit_report(f"onboard of vehicle {vid}", onboard_p.returncode,
                                          files[vid]["onboard_err"]))


def _work_dir(work_dir, prefix: str):
    """(work dir, the TemporaryDirectory to clean up or None)."""
    tmp = None
    if work_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix=prefix)
        work_dir = tmp.name
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    return work, tmp


def fly_processes(scenario: Scenario, condition: str = "nominal", *, seed: int | None = None,
                  work_dir: str | Path | None = None, progress=None, capture: bool = False) -> FlightResult:
    if len(scenario.vehicles) != 1:
        raise FlightError(f"{scenario.name}: fly --processes takes one vehicle (got {len(scenario.vehicles)})")
    spec = scenario.vehicles[0]
    scenario.condition(condition)          # refuse an unknown condition before starting anything
    work, tmp = _work_dir(work_dir, "tandem-fly-")
    f = _files(work)
    port = free_udp_port()
    probe = StallProbe(work / "stall_probe.json").start()
    wall0 = time.perf_counter()
    serve_p = _start_serve(scenario, condition, port, f, seed=seed,
                           capture=work / "vehicle.cap" if capture else None)
    procs = {}
    try:
        endpoints = _read_endpoints(serve_p, STARTUP_TIMEOUT_S)
        procs[spec.id] = (serve_p, _start_onboard(scenario, spec, endpoints["LINK"], port, f,
                                                  ["--capture", str(work / "onboard.cap")] if capture else ()))
        _wait_for_flights(procs, {spec.id: f}, STARTUP_TIMEOUT_S + scenario.duration_s, wall0, progress)
    finally:
        for _, onboard_p in procs.values():
            _stop(onboard_p)
        _stop(serve_p)
        probe_data = probe.stop()
    wall = time.perf_counter() - wall0
    result = FlightResult(scenario, condition, [assemble_vehicle(scenario, spec, f["truth"], f["onboard"],
                                                                  f["vehicle"], f["summary"])],
                          wall, "processes")
    result.attribute_deadline_misses(probe_data)
    if tmp is not None:
        tmp.cleanup()
    return result


def _link_figures(onboard: dict, vehicle: dict) -> dict:
    """The results' `link` entry from the two summaries: the onboard's counters, the frames
    either end found bad, and the HLP's command timeouts."""
    link = dict(onboard["link"])
    link["frames_bad"] = link["frames_bad_downlink"] + sum(
        vehicle.get(k, 0) for k in ("rx_bad_crc", "rx_bad_length", "rx_unknown_type", "rx_bad_value"))
    link["command_timeouts"] = vehicle.get("command_timeouts", 0)
    return link


def assemble_vehicle(scenario: Scenario, spec, truth_log: Path, flight_log: Path,
                     vehicle_summary: Path, onboard_summary: Path, follower: bool = False) -> VehicleResult:
    """One vehicle's FlightRecord from its truth log (sim_vehicle serve) and flight log
    (onboard), joined on the wall clock both processes stamp. A `follower`'s reference is the
    one it flew (its flight log's), not the scenario's path."""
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
        ref_p = (np.array([flight["ref_x_m"][i], flight["ref_y_m"][i], flight["ref_z_m"][i]]) if follower
                 else reference_position(scenario, ref))
        builder.append(tp, x, ref_p, reference_quaternion(scenario, ref), flight["thrust_n"][i],
                       [flight["tau_x_nm"][i], flight["tau_y_nm"][i], flight["tau_z_nm"][i]])
    if len(builder) == 0:
        raise FlightError("no overlapping samples between the vehicle and onboard logs")
    link = _link_figures(onboard, vehicle)
    # The plant's clock started at the first uplink byte; the path's a little later.
    path_t0_plant = float(onboard.get("path_t0_s") or 0.0) - float(onboard.get("first_uplink_s") or 0.0)
    events = [Event(**e) for e in onboard.get("events", [])]
    return VehicleResult(spec.id, builder.build(), link, events, path_t0_plant, path_t0_wall_s=t0_wall,
                         deadline_misses=int(onboard.get("deadline_misses", 0)),
                         control_step_ms=onboard.get("control_step_ms"), late_ticks_s=onboard.get("late_ticks_s"),
                         onboard_scheduling=onboard.get("scheduling"))


def fly_team_processes(scenario: Scenario, condition: str = "nominal", *, seed: int | None = None,
                       work_dir: str | Path | None = None, progress=None) -> FlightResult:
    """A [formation] team with real processes, in real time: per vehicle one `sim_vehicle serve`
    and one `onboard`, the onboard processes talking MAVLink ODOMETRY over loopback UDP through
    a TeamHub (the team's radio, impaired as the scenario's [mavlink_link] says). Followers
    fly FOLLOWING from the start (their TDM_FOL_* parameters); the leader its path."""
    from sim_vehicle.flights.team import add_formation_figures
    from sim_vehicle.links.team_hub import TeamHub

    form = scenario.formation
    if form is None:
        raise FlightError(f"{scenario.name}: no [formation] table: fly it with fly_processes")
    scenario.condition(condition)
    work, tmp = _work_dir(work_dir, "tandem-team-")
    hub = TeamHub(impairment=scenario.mavlink_link, seed=scenario.seed if seed is None else seed).start()
    files = {spec.id: _files(work, str(spec.id)) for spec in scenario.vehicles}
    serves: dict[int, tuple] = {}
    procs: dict[int, tuple] = {}
    probe = StallProbe(work / "stall_probe.json").start()
    wall0 = time.perf_counter()
    try:
        for spec in scenario.vehicles:
            port = free_udp_port()
            serves[spec.id] = (_start_serve(scenario, condition, port, files[spec.id], vehicle_id=spec.id, seed=seed),
                               port)
        for spec in scenario.vehicles:
            serve_p, port = serves[spec.id]
            endpoints = _read_endpoints(serve_p, STARTUP_TIMEOUT_S)
            extra = (_team_args(form, spec, f"udp:{hub.address[0]}:{hub.address[1]}/{free_udp_port()}")
                     # the SITL host stalls now and then (docs/results.md): the hardware timeouts get room
                     + ["--param", "TDM_LINK_TO_S=0.5", "--param", "TDM_MOCAP_TO_S=0.5"])
            # The leader flies until its followers are done: one that stopped at the end of its
            # path (which started a little before theirs) would leave them a second without
            # its state, and a leader timeout in every follower's figures.
            procs[spec.id] = (serve_p, _start_onboard(scenario, spec, endpoints["LINK"], port, files[spec.id], extra,
                                                      until_stopped=spec.id == form.leader))
        followers = {vid: p for vid, p in procs.items() if vid != form.leader}
        _wait_for_flights(followers, files, STARTUP_TIMEOUT_S + scenario.duration_s, wall0, progress)
        leader_serve, leader_onboard = procs[form.leader]
        _stop(leader_onboard)              # SIGTERM: it writes its summary and exits 0
        _stop(leader_serve)
        _wait_for_flights({form.leader: procs[form.leader]}, files, 0.0, wall0)   # checks its exit status
    finally:
        for _, onboard_p in procs.values():
            _stop(onboard_p)
        for serve_p, _ in serves.values():
            _stop(serve_p)
        hub.stop()
        probe_data = probe.stop()
    wall = time.perf_counter() - wall0
    results = {}
    for spec in scenario.vehicles:
        f = files[spec.id]
        results[spec.id] = assemble_vehicle(scenario, spec, f["truth"], f["onboard"], f["vehicle"], f["summary"],
                                            follower=spec.id in form.followers)
    summaries = {vid: json.loads(files[vid]["summary"].read_text()) for vid in form.followers}
    add_formation_figures(scenario, results, {vid: summaries[vid].get("leader_timeouts", 0) for vid in summaries})
    result = FlightResult(scenario, condition, [results[v.id] for v in scenario.vehicles], wall, "processes")
    result.attribute_deadline_misses(probe_data)
    if tmp is not None:
        tmp.cleanup()
    return result


# -- lock-step ---------------------------------------------------------------------------------
CLOCK_STOP_TIMEOUT_S = 10.0


def _serve_cmd(scenario: Scenario, condition: str, port: int, f: dict, address: str | None, *,
               vehicle_id: int | None = None, seed: int | None = None) -> list[str]:
    """`sim_vehicle serve` of one vehicle; `address`: the lock-step master's (None: wall clock)."""
    cmd = [sys.executable, "-m", "sim_vehicle.cli", "serve", str(scenario.file), "--condition", condition,
           "--mocap-port", str(port), "--truth-log", str(f["truth"]), "--summary", str(f["vehicle"])]
    if address is not None:
        cmd += ["--clock", f"lockstep:{address}"]
    if vehicle_id is not None:
        cmd += ["--vehicle-id", str(vehicle_id)]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    return cmd


def _onboard_cmd(scenario: Scenario, spec, link: str, port: int, f: dict, address: str | None, extra=(), *,
                 until_stopped: bool = False) -> list[str]:
    """`onboard` flying `spec`'s law on `link`; `address`: the lock-step master's (None: wall clock)."""
    cmd = [sys.executable, "-m", "onboard.cli", "--vehicle", link, "--mocap", f"udp:127.0.0.1:{port}",
           "--id", str(spec.id), "--airframe", str(spec.airframe_path), "--path", scenario.path,
           "--controller", spec.controller, "--gains", spec.gains,
           "--rate-hz", str(scenario.control_rate_hz), "--imu-period-ms", str(scenario.imu.period_ms),
           "--log", str(f["onboard"]), "--summary", str(f["summary"])]
    if address is not None:
        cmd += ["--clock", f"lockstep:{address}"]
    if not until_stopped:
        cmd += ["--duration-s", str(scenario.duration_s)]
    for name, value in scenario.options_for(spec).items():
        cmd += [f"--{name}", str(value)]
    if scenario.command_mode_for(spec) != "thrust-torque":
        cmd += ["--command-mode", scenario.command_mode_for(spec)]
    return cmd + list(extra)


class _Children:
    """The processes of a lock-step flight, by role and vehicle id: started, watched, stopped."""

    def __init__(self):
        self.procs: dict[tuple[str, int], tuple[subprocess.Popen, Path]] = {}

    def start(self, role: str, vid: int, cmd: list[str], err: Path, stdout=None, pass_fds=()) -> subprocess.Popen:
        p = subprocess.Popen(cmd, stdout=stdout, stderr=open(err, "wb"), pass_fds=pass_fds)
        self.procs[(role, vid)] = (p, err)
        return p

    def name(self, role: str, vid: int) -> str:
        p, _ = self.procs[(role, vid)]
        what = "sim_vehicle serve" if role == "vehicle" else "onboard"
        return f"{what} of vehicle {vid} (pid {p.pid})"

    def cpu_s(self) -> float:
        """CPU seconds the children and this process have spent so far (/proc; 0 where unknown)."""
        total = time.process_time()
        tick = os.sysconf("SC_CLK_TCK")
        for p, _ in self.procs.values():
            try:
                with open(f"/proc/{p.pid}/stat", "rb") as fh:
                    fields = fh.read().rsplit(b")", 1)[1].split()
                total += (int(fields[11]) + int(fields[12])) / tick
            except (OSError, IndexError, ValueError):
                pass
        return total

    def check_alive(self) -> None:
        for (role, vid), (p, err) in self.procs.items():
            if p.poll() is not None:
                raise FlightError(exit_report(self.name(role, vid), p.returncode, err))

    def wait_all(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for p, _ in self.procs.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass

    def stop_all(self) -> None:
        for p, _ in self.procs.values():
            if p.poll() is None:
                p.kill()          # SIGKILL also ends a stopped (SIGSTOP) process
        for p, _ in self.procs.values():
            p.wait()


def fly_lockstep(scenario: Scenario, condition: str = "nominal", *, seed: int | None = None,
                 work_dir: str | Path | None = None, progress=None, speedup: float | None = None,
                 max_stall_s: float = 30.0, log=None, record: str | Path | None = None) -> FlightResult:
    """`fly --processes` on the lock-step clock (sim_vehicle/flights/lockstep.py): one `serve`
    and one `onboard` per vehicle, every one of them on one simulated clock; as fast as the
    processes allow (`speedup` None) or paced at K × wall time. The same flight as in
    process, step for step. A [formation] scenario flies its team over the lock-step team
    radio (sim_vehicle/links/team_hub.py LockstepHub). `record`: each onboard records its flight
    (`onboard --record`, docs/recording.md) — to that file (one vehicle) or to DIR/vehicle<ID>.mcap."""
    from sim_vehicle.flights.lockstep import ClockMaster, LockstepError, socket_path

    scenario.condition(condition)
    if log is None:
        def log(s):
            print(s, file=sys.stderr, flush=True)
    work, tmp = _work_dir(work_dir, "tandem-lockstep-")
    address = socket_path(work)
    form = scenario.formation
    specs = list(scenario.vehicles)
    if form is None and len(specs) != 1:
        raise FlightError(f"{scenario.name}: fly --processes takes one vehicle (got {len(specs)})")
    files = {spec.id: _files(work, "" if form is None else str(spec.id)) for spec in specs}
    master = ClockMaster(address, speedup=speedup, max_stall_s=max_stall_s, log=log)
    children = _Children()
    hub = None
    wall0 = time.perf_counter()
    try:
        ports = {spec.id: free_udp_port() for spec in specs}
        links = {}
        for spec in specs:
            with launcher_pty(scenario.link.baud) as (links[spec.id], pty_args, fds):
                children.start("vehicle", spec.id,
                               _serve_cmd(scenario, condition, ports[spec.id], files[spec.id], address,
                                          vehicle_id=None if form is None else spec.id, seed=seed) + pty_args,
                               files[spec.id]["serve_err"], stdout=subprocess.PIPE, pass_fds=fds)
        if form is not None:
            from sim_vehicle.links.team_hub import LockstepHub
            hub = LockstepHub(impairment=scenario.mavlink_link, seed=scenario.seed if seed is None else seed,
                              members=[spec.id for spec in specs])
        # Each onboard starts alongside its serve, on the link the launcher opened: nothing
        # moves before the master's first grant, and the two start-ups (imports, compiled
        # kernels) overlap instead of adding up.
        for spec in specs:
            extra = []
            if form is not None:
                extra = _team_args(form, spec, hub.member_url(spec.id))
            if record is not None:
                target = Path(record) if form is None else Path(record) / f"vehicle{spec.id}.mcap"
                target.parent.mkdir(parents=True, exist_ok=True)
                extra = list(extra) + ["--record", str(target.resolve())]
            children.start("onboard", spec.id,
                           _onboard_cmd(scenario, spec, links[spec.id], ports[spec.id], files[spec.id], address,
                                        extra),
                           files[spec.id]["onboard_err"])
        for spec in specs:
            endpoints = _read_endpoints(children.procs[("vehicle", spec.id)][0], STARTUP_TIMEOUT_S)
            if endpoints.get("LINK") != links[spec.id]:
                raise FlightError(f"{children.name('vehicle', spec.id)} serves {endpoints.get('LINK')}, "
                                  f"not the launcher's {links[spec.id]}")
        from sim_vehicle.links.team_hub import HubError
        expected = {(r, spec.id) for spec in specs for r in ("vehicle", "onboard")}
        try:
            master.accept(expected, STARTUP_TIMEOUT_S, alive=children.check_alive)
        except LockstepError as exc:
            raise FlightError(f"lock-step flight could not start: {exc}") from None
        if hub is not None:
            hub.bind_members(master)
        t_start = time.perf_counter()
        cpu0 = children.cpu_s()
        try:
            master.run(progress=progress, team=hub)
        except (LockstepError, HubError) as exc:
            raise FlightError(f"lock-step flight aborted: {exc}") from None
        run_wall = time.perf_counter() - t_start
        run_cpu = children.cpu_s() - cpu0
        master.close()
        children.wait_all(CLOCK_STOP_TIMEOUT_S)
        for (role, vid), (p, err) in children.procs.items():
            if p.returncode != 0:
                raise FlightError(exit_report(children.name(role, vid), p.returncode, err))
    finally:
        master.close()
        children.stop_all()
        if hub is not None:
            hub.close()
    stats = master.stats()
    results = {}
    for spec in specs:
        f = files[spec.id]
        results[spec.id] = assemble_vehicle_lockstep(scenario, spec, f["truth"], f["onboard"], f["vehicle"],
                                                     f["summary"], follower=form is not None and spec.id in form.followers)
    if form is not None:
        from sim_vehicle.flights.team import add_formation_figures
        summaries = {vid: json.loads(files[vid]["summary"].read_text()) for vid in form.followers}
        extra = {vid: {k: int(s[k]) for k in ("leader_states_rejected", "separation_guard_steps") if k in s}
                 for vid, s in summaries.items()}
        add_formation_figures(scenario, results, {vid: summaries[vid].get("leader_timeouts", 0) for vid in summaries},
                              extra)
    result = FlightResult(scenario, condition, [results[s.id] for s in specs], run_wall, "processes")
    result.clock = {"clock": "lockstep", "speedup_requested": "max" if speedup is None else speedup,
                    "paused_s": stats["paused_s"], "pauses": stats["pauses"], "sim_s": stats["sim_s"],
                    "startup_s": t_start - wall0, "cpu_s": run_cpu,
                    "serve_grants_ahead": stats["serve_grants_ahead"]}
    if tmp is not None:
        tmp.cleanup()
    return result


def _team_args(form, spec, team_url: str) -> list[str]:
    """`onboard` options of a team vehicle: its team link and team.team_params."""
    from sim_vehicle.flights.team import team_params
    return ["--team", team_url] + [a for p in team_params(form, spec) for a in ("--param", p)]


def assemble_vehicle_lockstep(scenario: Scenario, spec, truth_log: Path, flight_log: Path,
                              vehicle_summary: Path, onboard_summary: Path, follower: bool = False) -> VehicleResult:
    """One vehicle's FlightRecord from a lock-step flight's logs, joined on simulated time —
    the serve writes one truth row per control tick, stamped with the tick's exact t — and
    sampled as the in-process runner samples it (runner.VehicleSim.record_tick): every tick
    from the path's start in a recorded mode (the master ended the flight where the in-process
    loop ends)."""
    truth = read_csv_log(truth_log)
    flight = read_csv_log(flight_log)
    onboard = json.loads(onboard_summary.read_text())
    vehicle = json.loads(vehicle_summary.read_text())
    path_t0 = onboard.get("path_t0_s")
    if path_t0 is None:
        raise FlightError(f"the onboard process never started the path (events: {onboard.get('events')})")
    path_t0 = float(path_t0)
    truth_at = {float(t): i for i, t in enumerate(truth["t_s"])}
    x_cols = np.column_stack([truth[f"x{i}"] for i in range(17)])
    path = make_path(scenario.path)
    builder = FlightRecordBuilder()
    for i, (t, mode) in enumerate(zip(flight["t_s"], flight["mode"])):
        t = float(t)
        if t < path_t0:
            continue
        # (the clock master ended the flight where the in-process loop ends: every tick counts)
        if mode in FLYING_MODES:
            j = truth_at.get(t)
            if j is None:
                continue
            tp = t - path_t0
            ref = path.reference(min(tp, path.duration_s))
            ref_p = (np.array([flight["ref_x_m"][i], flight["ref_y_m"][i], flight["ref_z_m"][i]])
                     if scenario.kind != "attitude" else reference_position(scenario, ref))
            if scenario.kind != "attitude" and "ref_yaw_rad" in flight:
                # the yaw the vehicle flew (a follower's is its own, not the path's)
                ref = dataclasses.replace(ref, yaw_rad=float(flight["ref_yaw_rad"][i]))
            builder.append(tp, x_cols[j], ref_p, reference_quaternion(scenario, ref), flight["thrust_n"][i],
                           [flight["tau_x_nm"][i], flight["tau_y_nm"][i], flight["tau_z_nm"][i]],
                           [flight["x_m"][i], flight["y_m"][i], flight["z_m"][i]])
    if len(builder) == 0:
        raise FlightError("no overlapping samples between the vehicle and onboard logs")
    link = _link_figures(onboard, vehicle)
    events = [Event(**e) for e in onboard.get("events", [])]
    return VehicleResult(spec.id, builder.build(), link, events, path_t0, deadline_misses=0,
                         control_step_ms=onboard.get("control_step_ms"), late_ticks_s=None,
                         onboard_scheduling=onboard.get("scheduling"))
