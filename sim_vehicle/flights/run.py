"""`sim_vehicle run -n N`: the multi-vehicle SITL.

For each vehicle i = 0..N-1 one `sim_vehicle serve` (its own pseudo-terminal, its Vicon
stream to 127.0.0.1:51001+i, Vicon object `hummingbird<i+1>`) and one `onboard` autopilot
with MAVLink links to 127.0.0.1:14540+i (from local port 14580+i: APIs, scripts) and to
127.0.0.1:14550 (from local port 18570+i: the ground station). Vehicle i starts on the
ground at x = 0, y = −2.0·i m (2 m east of the previous one), unless the scenario lists N
vehicles, whose positions are then used. Stdout, once everything is up::

    VEHICLE 1 mavlink udp:127.0.0.1:14540 gcs udp:127.0.0.1:14550 link serial:/dev/pts/7:57600 mocap udp:127.0.0.1:51001 log /tmp/tandem-run-x
    VEHICLE 2 mavlink udp:127.0.0.1:14541 gcs udp:127.0.0.1:14550 link serial:/dev/pts/8:57600 mocap udp:127.0.0.1:51002 log /tmp/tandem-run-x
    READY

Then it stays up until SIGINT (Ctrl-C), SIGTERM or SIGHUP, stops every child by pid and
exits 0; if a child dies on its own, it names it and its exit code on stderr, stops the
others and exits 1. Children run under `sim_vehicle.flights.supervisor` (own process group,
SIGTERM on the launcher's death), with their stdout and stderr in DIR/<name>.log.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path

from sim_vehicle.experiments.scenario import Scenario
from sim_vehicle.flights.supervisor import (StartupError, Supervisor, describe_returncode, launcher_pty,
                                            read_endpoints)
from sim_vehicle.links.ports import free_udp_port

SPACING_M = 2.0                      # vehicle i at y = -SPACING_M * i (east of vehicle 0)
SERVE_STARTUP_TIMEOUT_S = 60.0
ONBOARD_STARTUP_TIMEOUT_S = 60.0
ONBOARD_SETTLE_S = 2.0               # without /proc: how long an onboard must live to count as up
HOST = "127.0.0.1"


@dataclasses.dataclass(frozen=True)
class PortPlan:
    mocap: int = 51001               # vehicle i's Vicon stream: HOST:mocap+i
    mavlink: int = 14540             # vehicle i's API link: remote HOST:mavlink+i ...
    mavlink_local: int = 14580       # ... from onboard's local port mavlink_local+i
    gcs: int = 14550                 # every vehicle's ground-station link: remote HOST:gcs ...
    gcs_local: int = 18570           # ... from onboard's local port gcs_local+i


@dataclasses.dataclass(frozen=True)
class VehiclePlan:
    index: int
    sysid: int
    position_m: tuple[float, float, float]
    mocap_port: int
    mavlink_port: int
    mavlink_local_port: int
    gcs_port: int
    gcs_local_port: int

    @property
    def name(self) -> str:
        return str(self.sysid)


class _Shutdown(Exception):
    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def plan_vehicles(scenario: Scenario, n: int, ports: PortPlan = PortPlan()) -> list[VehiclePlan]:
    if not 1 <= n <= 254:
        raise ValueError(f"-n must be 1..254 (got {n})")
    own = len(scenario.vehicles) == n
    plans = []
    for i in range(n):
        position = (tuple(scenario.vehicles[i].position_m) if own else (0.0, -SPACING_M * i, 0.0))
        plans.append(VehiclePlan(i, i + 1, position, ports.mocap + i, ports.mavlink + i,
                                 ports.mavlink_local + i, ports.gcs, ports.gcs_local + i))
    return plans


def _fmt_position(p) -> str:
    return ",".join(f"{float(v) + 0.0:g}" for v in p)     # + 0.0: no "-0"


def serve_command(scenario: Scenario, condition: str, v: VehiclePlan, speedup: float, work: Path) -> list[str]:
    return [sys.executable, "-m", "sim_vehicle.cli", "serve", str(scenario.file), "--condition", condition,
            "--mocap-host", HOST, "--mocap-port", str(v.mocap_port), "--vehicle-id", str(v.sysid),
            f"--position-m={_fmt_position(v.position_m)}", "--speedup", f"{speedup:g}",
            "--summary", str(work / f"vehicle{v.sysid}.json")]


def onboard_command(scenario: Scenario, v: VehiclePlan, link: str, speedup: float, work: Path,
                    params: tuple[str, ...] = (), team: str | None = None, signing_key: str | None = None,
                    unsigned_api: bool = False, record_dir=None) -> list[str]:
    spec = next((s for s in scenario.vehicles if s.id == v.sysid), scenario.vehicles[0])
    cmd = [sys.executable, "-m", "onboard.cli", "--vehicle", link, "--mocap", f"udp:{HOST}:{v.mocap_port}",
           "--id", str(v.sysid), "--gains", spec.gains, "--path", scenario.path,
           "--mavlink-unsigned" if unsigned_api else "--mavlink", f"udp:{HOST}:{v.mavlink_port}/{v.mavlink_local_port}",
           "--mavlink", f"udp:{HOST}:{v.gcs_port}/{v.gcs_local_port}",
           "--time-scale", f"{speedup:g}",
           "--log", str(work / f"onboard{v.sysid}.csv"), "--summary", str(work / f"onboard{v.sysid}.json"),
           "--controller", spec.controller, "--airframe", str(spec.airframe_path),
           "--rate-hz", f"{scenario.control_rate_hz:g}", "--imu-period-ms", str(scenario.imu.period_ms)]
    for name, value in scenario.options_for(spec).items():
        cmd += [f"--{name}", str(value)]
    if scenario.command_mode_for(spec) != "thrust-torque":
        cmd += ["--command-mode", scenario.command_mode_for(spec)]
    if team is not None:
        cmd += ["--team", team]
    if signing_key is not None:
        # every link of every onboard, the team link too: the hub only forwards datagrams, the
        # signatures are end to end between the onboards (state: next to the key, per vehicle)
        cmd += ["--signing-key", str(signing_key)]
    for p in params:
        cmd += ["--param", p]
    if record_dir is not None:                  # `run --record DIR`: docs/recording.md
        cmd += ["--record", str(Path(record_dir) / f"vehicle{v.sysid}.mcap")]
    return cmd


def vehicle_line(v: VehiclePlan, link: str, work: Path) -> str:
    return (f"VEHICLE {v.sysid} mavlink udp:{HOST}:{v.mavlink_port} gcs udp:{HOST}:{v.gcs_port} "
            f"link {link} mocap udp:{HOST}:{v.mocap_port} log {work}")


def _busy_ports(ports: list[int]) -> list[int]:
    busy = []
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((HOST, port))
            except OSError:
                busy.append(port)
    return busy


def _has_open(pid: int, path: str) -> bool | None:
    """Whether process `pid` holds `path` open (None where /proc cannot tell)."""
    fd_dir = f"/proc/{pid}/fd"
    try:
        names = os.listdir(fd_dir)
    except FileNotFoundError:
        return False if os.path.isdir("/proc/self/fd") else None
    except OSError:
        return None
    for name in names:
        try:
            if os.readlink(f"{fd_dir}/{name}") == path:
                return True
        except OSError:
            continue
    return False


def _died_while_starting(dead) -> StartupError:
    return StartupError("; ".join(f"{c.name} (pid {c.pid}) exited with {describe_returncode(c.returncode)} "
                                  "while starting" for c in dead))


def _wait_onboards_up(sup: Supervisor, onboards, ptys: dict[str, str]) -> None:
    """Until every onboard has opened its vehicle's pty (it has warmed up and is talking)."""
    t_start = time.monotonic()
    pending = dict(ptys)
    while pending:
        sup.pump(0.05)
        dead = sup.exited()
        if dead:
            raise _died_while_starting(dead)
        for child in onboards:
            if child.name not in pending:
                continue
            state = _has_open(child.pid, pending[child.name])
            if state or (state is None and time.monotonic() - t_start >= ONBOARD_SETTLE_S):
                del pending[child.name]
        if time.monotonic() - t_start > ONBOARD_STARTUP_TIMEOUT_S:
            raise StartupError(f"{', '.join(sorted(pending))} did not open the vehicle link within "
                               f"{ONBOARD_STARTUP_TIMEOUT_S:g} s")


def _say(text: str) -> None:
    print(f"sim_vehicle run: {text}", file=sys.stderr, flush=True)


def run_vehicles(scenario: Scenario, n: int, *, condition: str = "nominal", speedup: float | None = 1.0,
                 work_dir: str | Path | None = None, ports: PortPlan = PortPlan(), out=None,
                 params: tuple[str, ...] = (), impairment=None, signing_key: str | None = None,
                 unsigned_api: bool = False, record_dir=None, keep_going: bool = False, clock: str = "lockstep",
                 max_stall_s: float = 30.0) -> int:
    """Start N vehicles, print their endpoints and READY, supervise until a signal; the
    exit status (0 after a signal, 1 when a child died, 2 when nothing could start).
    `keep_going`: a child that dies is reported and the others fly on (what a team does when
    one vehicle's process crashes), until a signal or until none is left.
    With N > 1 the vehicles share a team radio (a TeamHub on a free loopback port, each
    onboard's `--team` link; `impairment` applies to it) so that they hear each other's
    ODOMETRY: formations and the separation guard.

    `clock` "lockstep" (default): every serve and onboard on one simulated clock
    (sim_vehicle/flights/lockstep.py) paced at `speedup` × wall time (None: as fast as they
    go), the team radio on it too; a vehicle whose process dies is removed from the clock
    with a message while the others fly on. "wall": each process on the host's clock (K×)."""
    if clock not in ("lockstep", "wall"):
        raise ValueError(f"clock must be lockstep or wall (got {clock!r})")
    if clock == "wall" and speedup is None:
        raise ValueError("--speedup max needs the lock-step clock")
    out = out or (lambda s: print(s, flush=True))
    scenario.condition(condition)
    plans = plan_vehicles(scenario, n, ports)
    needed = [p for v in plans for p in (v.mocap_port, v.mavlink_local_port, v.gcs_local_port)]
    busy = _busy_ports(needed)
    if busy:
        _say(f"UDP port(s) {', '.join(map(str, busy))} on {HOST} already in use "
             f"(another sim_vehicle run?); choose other base ports (--mocap-base-port, ...)")
        return 2
    work = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix="tandem-run-"))
    work.mkdir(parents=True, exist_ok=True)
    work = work.resolve()

    def _on_signal(signum, frame):
        raise _Shutdown(signum)

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    sup = Supervisor(work)
    status = 0
    hub = None
    master = None
    lockstep = clock == "lockstep"
    clock_arg: list[str] = []
    time_scale = 1.0 if speedup is None else speedup
    if lockstep:
        from sim_vehicle.flights.lockstep import ClockMaster, socket_path
        master = ClockMaster(socket_path(work), speedup=speedup, max_stall_s=max_stall_s,
                             on_death="remove", log=_say)
        clock_arg = ["--clock", f"lockstep:{master.address}"]
    if n > 1 and lockstep:
        from sim_vehicle.links.team_hub import LockstepHub
        hub = LockstepHub(HOST, impairment=impairment, seed=scenario.seed, members=[v.sysid for v in plans])
    elif n > 1:
        from sim_vehicle.links.team_hub import TeamHub
        hub = TeamHub(HOST, 0, impairment=impairment).start()

    def team_url(v: VehiclePlan) -> str | None:
        if hub is None:
            return None
        if lockstep:
            return hub.member_url(v.sysid)
        return f"udp:{HOST}:{hub.address[1]}/{free_udp_port(HOST)}"
    try:
        try:
            serves = []
            links: dict[int, str] = {}
            for v in plans:
                argv = serve_command(scenario, condition, v, time_scale, work) + clock_arg
                if not lockstep:
                    serves.append(sup.start(f"serve{v.sysid}", argv, pipe_stdout=True))
                    continue
                # the launcher opens the pty: each onboard starts alongside its serve (nothing
                # moves before the master's first grant), their start-ups overlap
                with launcher_pty(scenario.link.baud) as (links[v.sysid], pty_args, fds):
                    serves.append(sup.start(f"serve{v.sysid}", argv + pty_args, pipe_stdout=True, pass_fds=fds))

            def start_onboards():
                return [sup.start(f"onboard{v.sysid}",
                                  onboard_command(scenario, v, links[v.sysid], time_scale, work, params,
                                                  team=team_url(v), signing_key=signing_key, unsigned_api=unsigned_api,
                                                  record_dir=record_dir) + clock_arg,
                                  tier=1)
                        for v in plans]
            if lockstep:
                onboards = start_onboards()
            for v, child in zip(plans, serves):
                endpoints = read_endpoints(child.proc, SERVE_STARTUP_TIMEOUT_S, tee=child.log,
                                           what=f"{child.name} (pid {child.pid})")
                if "LINK" not in endpoints:
                    raise StartupError(f"{child.name} (pid {child.pid}) reported no LINK")
                if links.setdefault(v.sysid, endpoints["LINK"]) != endpoints["LINK"]:
                    raise StartupError(f"{child.name} (pid {child.pid}) serves {endpoints['LINK']}, "
                                       f"not the launcher's {links[v.sysid]}")
            if not lockstep:
                onboards = start_onboards()
            ptys = {f"onboard{v.sysid}": links[v.sysid].split(":")[1] for v in plans
                    if links[v.sysid].startswith("serial:")}
            _wait_onboards_up(sup, onboards, ptys)
            if master is not None:
                from sim_vehicle.flights.lockstep import LockstepError

                def _alive() -> None:
                    sup.pump(0.0)
                    dead = sup.exited()
                    if dead:
                        raise _died_while_starting(dead)
                try:
                    master.accept({(r, v.sysid) for v in plans for r in ("vehicle", "onboard")},
                                  ONBOARD_STARTUP_TIMEOUT_S, alive=_alive)
                except LockstepError as exc:
                    raise StartupError(str(exc)) from None
        except StartupError as exc:
            _say(f"could not start: {exc} (logs in {work})")
            status = 1
            return status
        for v in plans:
            out(vehicle_line(v, links[v.sysid], work))
        out("READY")
        pace = "as fast as they go" if speedup is None else f"{speedup:g}x"
        _say(f"{n} vehicle(s) up at {pace} ({clock} clock), logs in {work}; Ctrl-C to stop"
             + ("" if hub is None else f"; team radio udp:{HOST}:{hub.address[1]}"))
        reported: set[int] = set()
        if master is not None:
            pumped = {"t": time.monotonic()}

            def _pump() -> None:
                now = time.monotonic()
                if now - pumped["t"] > 0.2:
                    pumped["t"] = now
                    sup.pump(0.0)
            from sim_vehicle.links.team_hub import HubError
            try:
                master.run(team=hub, on_round=_pump)
            except (LockstepError, HubError) as exc:
                _say(f"the lock-step clock stopped: {exc}")
                return 1
            _say("no vehicle left on the clock")
            return 1
        while True:
            sup.pump(0.2)
            dead = [c for c in sup.exited() if c.pid not in reported]
            if dead:
                for child in dead:
                    _say(f"{child.name} (pid {child.pid}) died: {describe_returncode(child.returncode)} "
                         f"(log {child.log_path})" + ("; the others fly on (--keep-going)" if keep_going else ""))
                    reported.add(child.pid)
                status = 1
                if not keep_going or not sup.running():
                    return status
    except _Shutdown as sig:
        _say(f"{sig}: stopping")
        return status
    finally:
        # No second signal may cut the stop short; it takes at most the grace period.
        for s in old:
            signal.signal(s, signal.SIG_IGN)
        if master is not None:
            if master.wall0 is not None:
                _say(master.pace_summary())
            master.close()
        if hub is not None:
            hub.close() if lockstep else hub.stop()
        try:
            running = sup.running()
            sup.stop_all()
            if running:
                _say(f"stopped {', '.join(f'{c.name} (pid {c.pid})' for c in running)}")
        finally:
            for s, handler in old.items():
                signal.signal(s, handler)
