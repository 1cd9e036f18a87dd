"""`fly --processes` on the lock-step clock: real `sim_vehicle serve` and `onboard` processes
over a pseudo-terminal and UDP, every one of them on one simulated clock
(sim_vehicle/flights/lockstep.py). The same flight as in process, bit for bit; a stopped
process only pauses time; a dead one ends the flight naming it."""

from __future__ import annotations

import hashlib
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
from sim_vehicle.flights.runner import FlightError, fly_in_process
from tests.support.sitl_run import children_of

pytestmark = pytest.mark.processes


def _short(tmp_path: Path, name: str, duration_s: float) -> Path:
    text = (SCENARIO_DIR / f"{name}.toml").read_text()
    text = re.sub(r"^duration_s = .*$", f"duration_s = {duration_s}", text, flags=re.M)
    path = tmp_path / f"{name}-short.toml"
    path.write_text(text)
    return path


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
    ref = fly_in_process(sc)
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


def test_a_stopped_onboard_only_pauses_time(tmp_path):
    sc = load_scenario(str(_short(tmp_path, "hinf-quat-path1", 5.0)))
    ref = fly_in_process(sc).to_json()
    work = tmp_path / "work"
    stops = []

    def stopper():
        # once the onboard flies (its log has 1 s of ticks), stop it twice
        log = work / "onboard.csv"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (not log.exists() or log.read_text().count("\n") < 50):
            time.sleep(0.05)
        pid = next((p for p, cmd in children_of(os.getpid()).items() if "onboard.cli" in cmd), None)
        for s in (0.6, 0.4):
            if pid is None:
                return
            os.kill(pid, signal.SIGSTOP)
            time.sleep(s)
            os.kill(pid, signal.SIGCONT)
            stops.append(s)
            time.sleep(0.3)

    th = threading.Thread(target=stopper)
    th.start()
    r = fly_lockstep(sc, work_dir=work, speedup=1.0)
    th.join()
    j = r.to_json()
    print(f"stops {stops}: pauses {j['pauses']}, paused {j['paused_s']:.2f} s")
    assert len(stops) == 2 and j["pauses"] >= 2 and j["paused_s"] >= 0.9
    assert _figures(j) == _figures(ref)
    assert j["vehicles"]["1"]["link"]["command_timeouts"] == 0


def test_a_killed_process_ends_the_flight_naming_it_and_nothing_is_left(tmp_path):
    scenario = _short(tmp_path, "hinf-quat-path1", 30.0)
    work = tmp_path / "work"
    fly = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "fly", str(scenario), "--processes",
                            "--speedup", "1", "--work-dir", str(work), "--quiet"],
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
