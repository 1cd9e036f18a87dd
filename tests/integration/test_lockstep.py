"""`fly --processes` on the lock-step clock: real `sim_vehicle serve` and `onboard` processes
over a pseudo-terminal and UDP, every one of them on one simulated clock
(sim_vehicle/flights/lockstep.py). The same flight as in process, bit for bit; a stopped
process only pauses time; a dead one ends the flight naming it."""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sim_vehicle.experiments.scenario import SCENARIO_DIR, load_scenario
from sim_vehicle.flights.processes import assemble_vehicle_lockstep, fly_lockstep
from sim_vehicle.flights.runner import FlightError
from sim_vehicle.flights.team import fly_scenario_in_process
from sim_vehicle.flights.supervisor import children_of

pytestmark = pytest.mark.processes


def _short(tmp_path: Path, name: str, duration_s: float) -> Path:
    text = (SCENARIO_DIR / f"{name}.toml").read_text()
    text = re.sub(r"^duration_s = .*$", f"duration_s = {duration_s}", text, flags=re.M)
    path = tmp_path / f"{name}-short.toml"
    path.write_text(text)
    return path


@functools.lru_cache(maxsize=None)
def _in_process(name: str, duration_s: float):
    """The in-process flight of `name` cut to `duration_s`, flown once per module: the reference
    of every lock-step flight of that scenario and length (the in-process runner is
    deterministic; nothing changes the result)."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        return fly_scenario_in_process(load_scenario(str(_short(Path(tmp), name, duration_s))))


def _figures(result: dict) -> dict:
    return {vid: {k: v for k, v in fig.items() if k not in ("control_step_ms", "onboard_scheduling")}
            for vid, fig in result["vehicles"].items()}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def path1_twice(tmp_path_factory):
    """6 s of path1 in process and twice on the lock-step clock at max speed: (scenario,
    in-process result, [(lock-step result, its work dir)] * 2); several tests read these flights."""
    tmp = tmp_path_factory.mktemp("path1-twice")
    sc = load_scenario(str(_short(tmp, "hinf-quat-path1", 6.0)))
    ref = _in_process("hinf-quat-path1", 6.0)
    runs = []
    for i in range(2):
        work = tmp / f"run{i}"
        runs.append((fly_lockstep(sc, work_dir=work), work))
    return sc, ref, runs


def test_lockstep_flight_is_the_in_process_flight_and_repeats_bit_for_bit(path1_twice):
    _, ref, runs = path1_twice
    (a, wa), (b, wb) = runs
    ja, jb, jr = a.to_json(), b.to_json(), ref.to_json()
    assert ja["clock"] == "lockstep" and ja["speedup_requested"] == "max" and ja["pauses"] >= 0
    assert _sha(wa / "truth.csv") == _sha(wb / "truth.csv")
    assert _figures(ja) == _figures(jb)
    # every per-vehicle figure of the in-process flight, the frame counts and events included
    assert _figures(ja) == _figures(jr)
    assert ja["vehicles"]["1"]["deadline_misses"] == 0
    rec, rec_ref = a.vehicles[0].record, ref.vehicles[0].record
    assert np.array_equal(rec.t_s, rec_ref.t_s) and np.array_equal(rec.truth, rec_ref.truth)


def _stop_twice(work: Path, victim: str, stops_s, gap_s: float, stops: list) -> None:
    """Once the onboard flies (its log has 1 s of ticks), SIGSTOP the process whose command
    line holds `victim` for each of `stops_s`, `gap_s` apart; each stop done goes to `stops`."""
    log = work / "onboard.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not log.exists() or log.read_text().count("\n") < 50):
        time.sleep(0.01)
    pid = next((p for p, cmd in children_of(os.getpid()).items() if victim in cmd), None)
    for s in stops_s:
        if pid is None:
            return
        os.kill(pid, signal.SIGSTOP)
        time.sleep(s)
        os.kill(pid, signal.SIGCONT)
        stops.append(s)
        time.sleep(gap_s)


def test_a_stopped_onboard_only_pauses_time(tmp_path):
    # paced (at 2x: the stops take 1.2 s of the 5 s of flight left once the onboard flies)
    sc = load_scenario(str(_short(tmp_path, "hinf-quat-path1", 6.0)))
    ref = _in_process("hinf-quat-path1", 6.0).to_json()
    work = tmp_path / "work"
    stops = []

    th = threading.Thread(target=_stop_twice, args=(work, "onboard.cli", (0.6, 0.4), 0.3, stops))
    th.start()
    r = fly_lockstep(sc, work_dir=work, speedup=2.0)
    th.join()
    j = r.to_json()
    print(f"stops {stops}: pauses {j['pauses']}, paused {j['paused_s']:.2f} s")
    assert len(stops) == 2 and j["pauses"] >= 2 and j["paused_s"] >= 0.9
    assert _figures(j) == _figures(ref)
    assert j["vehicles"]["1"]["link"]["command_timeouts"] == 0


@pytest.mark.parametrize("victim", ["onboard.cli", "serve"])
def test_a_stopped_process_only_pauses_a_flight_at_max_speed(tmp_path, victim):
    # at --speedup max a single vehicle's serve grants its onboard over their pair channel
    # (lockstep.ClockMaster._run_pair): a stop of either still only pauses time
    sc = load_scenario(str(_short(tmp_path, "hinf-quat-path1", 40.0)))
    ref = _in_process("hinf-quat-path1", 40.0).to_json()
    work = tmp_path / "work"
    stops = []

    th = threading.Thread(target=_stop_twice, args=(work, victim, (0.5, 0.4), 0.05, stops))
    th.start()
    r = fly_lockstep(sc, work_dir=work)
    th.join()
    j = r.to_json()
    print(f"{victim} stops {stops}: pauses {j['pauses']}, paused {j['paused_s']:.2f} s, "
          f"realtime factor {j['realtime_factor']:.1f}")
    assert len(stops) == 2 and j["pauses"] >= 2 and j["paused_s"] >= 0.8
    assert _figures(j) == _figures(ref)
    assert j["vehicles"]["1"]["link"]["command_timeouts"] == 0


@pytest.mark.parametrize("speedup", ["1", "max"])
def test_a_killed_process_ends_the_flight_naming_it_and_nothing_is_left(tmp_path, speedup):
    # (at max over the pair channel: the serve's death must still be named by the master)
    scenario = _short(tmp_path, "hinf-quat-path1", 30.0 if speedup == "1" else 600.0)
    work = tmp_path / "work"
    fly = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "fly", str(scenario), "--processes",
                            "--speedup", speedup, "--work-dir", str(work), "--quiet"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        log = work / "onboard.csv"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (not log.exists() or log.read_text().count("\n") < 50):
            assert fly.poll() is None, fly.stderr.read().decode()
            time.sleep(0.05)
        children = children_of(fly.pid)
        victim = next(p for p, cmd in children.items() if "serve" in cmd)
        t0 = time.monotonic()
        os.kill(victim, signal.SIGKILL)
        rc = fly.wait(30)
        print(f"fly exited {rc} {time.monotonic() - t0:.2f} s after serve was killed")
        err = fly.stderr.read().decode()
        assert rc != 0
        assert f"sim_vehicle serve of vehicle 1 (pid {victim}) died" in err, err
        assert "Traceback" not in err
        for pid in children:
            assert not Path(f"/proc/{pid}").exists() or open(f"/proc/{pid}/stat").read().split()[2] == "Z"
    finally:
        if fly.poll() is None:
            fly.kill()
            fly.wait()


@pytest.mark.parametrize("args, reason", [
    (["--speedup", "0"], "--speedup"), (["--speedup", "-2"], "--speedup"), (["--speedup", "nan"], "--speedup"),
    (["--speedup", "fast"], "--speedup"), (["--clock", "sundial"], "--clock"),
])
def test_fly_refuses_a_bad_speedup_or_clock_before_starting(args, reason):
    p = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", "fly", "hinf-quat-path1", "--processes", *args],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert reason in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("cmd", [
    ["-m", "sim_vehicle.cli", "serve", "hinf-quat-path1", "--clock", "lockstep"],
    ["-m", "sim_vehicle.cli", "serve", "hinf-quat-path1", "--clock", "metronome:x"],
    ["-m", "onboard.cli", "--vehicle", "serial:/dev/null:57600", "--path", "path1", "--gains", "path1",
     "--clock", "lockstep:"],
])
def test_serve_and_onboard_refuse_a_bad_clock(cmd):
    p = subprocess.run([sys.executable, *cmd], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "--clock" in p.stderr and "Traceback" not in p.stderr


def test_assembly_joins_on_simulated_time(path1_twice):
    # the truth log of a lock-step serve has one row per control tick, stamped with the tick
    sc, _, runs = path1_twice
    work = runs[0][1]
    truth = (work / "truth.csv").read_text().splitlines()
    assert truth[0].startswith("wall_s,t_s,x0") and truth[1].startswith("nan,0.0,")
    v = assemble_vehicle_lockstep(sc, sc.vehicles[0], work / "truth.csv", work / "onboard.csv",
                                  work / "vehicle.json", work / "onboard.json")
    assert len(v.record.t_s) > 100 and np.all(np.diff(v.record.t_s) > 0)


def _ports_of_onboards() -> list[tuple[int, int | None]]:
    """(mocap port, team-link local port or None) of every onboard this test started."""
    out = []
    for cmd in children_of(os.getpid()).values():
        if "onboard.cli" not in cmd:
            continue
        mocap = re.search(r"--mocap udp:127\.0\.0\.1:(\d+)", cmd)
        team = re.search(r"--team udp:[\d.]+:\d+/(\d+)", cmd)
        if mocap:
            out.append((int(mocap.group(1)), int(team.group(1)) if team else None))
    return out


def _intrude(sc, done: threading.Event, sent: dict, n_onboards: int, period_s: float, team_datagram=None):
    """Until `done`: once `n_onboards` onboards run, send every `period_s` a Vicon frame of the
    right length with every vehicle at a wrong pose to each onboard's mocap port, and
    `team_datagram` to its team port; `sent` counts them."""
    import socket

    from onboard.links import vicon
    frame = vicon.encode_frame(vicon.ViconFrame(7, tuple(
        vicon.object_from_pose(f"hummingbird{v.id}", (5.0, 5.0, 3.0), (1.0, 0.0, 0.0, 0.0)) for v in sc.vehicles)))
    deadline = time.monotonic() + 60
    ports = []
    while time.monotonic() < deadline and len(ports) < n_onboards and not done.is_set():
        ports = _ports_of_onboards()
        time.sleep(0.01)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        while not done.is_set():
            for mocap_port, team_port in ports:
                s.sendto(frame, ("127.0.0.1", mocap_port))
                sent["mocap"] += 1
                if team_datagram is not None and team_port is not None:
                    s.sendto(team_datagram, ("127.0.0.1", team_port))
                    sent["team"] += 1
            time.sleep(period_s)


def test_datagrams_from_outside_the_run_change_nothing(tmp_path):
    """A process outside the run writes into the onboards' lock-step UDP ports: Vicon frames of
    the right length with a wrong pose, and unsigned ODOMETRY from the leader's system id.
    The fences read only the run's own senders (simclock.FencedSocket: what came before the
    sender was known is dropped and counted, and then the kernel turns the rest away): every
    figure is the in-process team flight's."""
    sc = load_scenario(str(_short(tmp_path, "hinf-quat-formation1", 6.0)))
    ref = _in_process("hinf-quat-formation1", 6.0).to_json()
    work = tmp_path / "work"
    done = threading.Event()
    sent = {"mocap": 0, "team": 0}

    def intruder():
        from pymavlink.dialects.v20 import common as mavlink
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        odometry = mav.odometry_encode(0, 1, 0, 9.0, 9.0, -3.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                       [float("nan")] * 21, [float("nan")] * 21).pack(mav)
        _intrude(sc, done, sent, 2, 0.01, odometry)

    th = threading.Thread(target=intruder)
    th.start()
    try:
        r = fly_lockstep(sc, work_dir=work, speedup=4.0)      # paced: the intruder has the whole flight
    finally:
        done.set()
        th.join()
    j = r.to_json()
    foreign = [json.loads(p.read_text())["lockstep"]["foreign_datagrams"] for p in sorted(work.glob("onboard*.json"))]
    print(f"sent {sent}; dropped per onboard {foreign}")
    assert sent["mocap"] > 50 and sent["team"] > 50
    assert len(foreign) == 2 and all(set(f) == {"mocap", "team"} for f in foreign)
    got, want = _figures(j), _figures(ref)
    for vid in want:
        diff = {k: (got[vid].get(k), v) for k, v in want[vid].items() if got[vid].get(k) != v}
        assert not diff, (vid, diff)


@pytest.mark.parametrize("name", ["hinf-quat-formation1"])
def test_a_team_round_without_a_barrier_is_the_same_flight(tmp_path, monkeypatch, name):
    # the master grants each onboard as soon as its own serve has answered (no barrier between
    # the halves of a round), and each serve its next period as soon as its own onboard has
    # answered (run ahead, no barrier between rounds): the same datagrams, the same truth, byte
    # for byte, as the rounds that hear every serve, then every onboard
    from sim_vehicle.flights.lockstep import ClockMaster
    sc = load_scenario(str(_short(tmp_path, name, 6.0)))
    shas, figures, ran_ahead = [], [], []
    for i, (pipeline, run_ahead) in enumerate(((True, True), (False, False), (True, False))):
        monkeypatch.setattr(ClockMaster, "pipeline", pipeline)
        monkeypatch.setattr(ClockMaster, "run_ahead", run_ahead)
        work = tmp_path / f"team{i}"
        j = fly_lockstep(sc, work_dir=work).to_json()
        shas.append({v.id: _sha(work / f"truth{v.id}.csv") for v in sc.vehicles})
        figures.append(_figures(j))
        ran_ahead.append(j["serve_grants_ahead"])
        assert all(v["deadline_misses"] == 0 for v in j["vehicles"].values())
    # run ahead for most of the flight (not before every vehicle's path has started, nor at its end)
    rounds = 6.0 * sc.control_rate_hz * len(sc.vehicles)
    assert ran_ahead[0] > 0.8 * rounds and ran_ahead[1] == ran_ahead[2] == 0, ran_ahead
    assert shas[0] == shas[1] == shas[2]
    assert figures[0] == figures[1] == figures[2]


def test_datagrams_from_outside_a_pair_run_change_nothing(tmp_path):
    """The same for one vehicle at max speed, where the serve grants its onboard over the pair
    channel: the serve names its Vicon socket in its first grant, and forged frames sent to the
    onboard's mocap port are dropped (benchmarks/lockstep_flood.py floods it as fast as a
    socket sends)."""
    # (the 40 s of the stop tests: their in-process reference serves this flight too)
    sc = load_scenario(str(_short(tmp_path, "hinf-quat-path1", 40.0)))
    ref = _in_process("hinf-quat-path1", 40.0).to_json()
    work = tmp_path / "work"
    done = threading.Event()
    sent = {"mocap": 0}

    def intruder():
        _intrude(sc, done, sent, 1, 0.002)

    th = threading.Thread(target=intruder)
    th.start()
    try:
        r = fly_lockstep(sc, work_dir=work)
    finally:
        done.set()
        th.join()
    foreign = json.loads((work / "onboard.json").read_text())["lockstep"]["foreign_datagrams"]
    print(f"sent {sent}; dropped {foreign}")
    assert sent["mocap"] > 50
    assert _figures(r.to_json()) == _figures(ref)


@pytest.mark.slow
def test_a_team_whose_leader_lands_is_the_in_process_team_flight(tmp_path):
    """Issue 12, items 2 and 7, where the leader lands: the followers of `exp-formation-helix`
    hear it (HEARTBEAT / EXTENDED_SYS_STATE on the team link) and stop with it, over lock-step
    processes exactly as in process — every figure and every event equal."""
    from sim_vehicle.flights.team import fly_team_in_process
    sc = load_scenario("exp-formation-helix")
    ref = fly_team_in_process(sc).to_json()
    j = fly_lockstep(sc, work_dir=tmp_path / "work").to_json()
    assert any("leader 1 disarmed" in e for e in ref["vehicles"]["2"]["events"])
    got, want = _figures(j), _figures(ref)
    for vid in want:
        diff = {k: (got[vid].get(k), v) for k, v in want[vid].items() if got[vid].get(k) != v}
        assert not diff, (vid, diff)
