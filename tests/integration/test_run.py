"""`sim_vehicle run -n N`: the multi-vehicle SITL launcher, with real processes.

Every test stops what it starts by pid: the launcher and every child it reported (found
through /proc by parent pid) are SIGKILLed at the end if still alive.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from sim_vehicle.flights.supervisor import children_of
from tests.support.sitl_run import port_args

pytestmark = pytest.mark.processes

READY_TIMEOUT_S = 30.0


def _state(pid: int) -> str | None:
    """The /proc state letter of pid, None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return None


def _alive(pid: int) -> bool:
    return _state(pid) not in (None, "Z", "X")      # a zombie has exited


def _wait_gone(pids, timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        left = [p for p in pids if _alive(p)]
        if not left:
            return []
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


class Launch:
    def __init__(self, tmp_path, n: int, extra: tuple[str, ...] = ()):
        self.work = tmp_path / "run"
        self.err_path = tmp_path / "launcher.err"
        self.n = n
        t0 = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "run", "-n", str(n),
                                      "--work-dir", str(self.work), *port_args(n), *extra],
                                     stdout=subprocess.PIPE, stderr=open(self.err_path, "wb"))
        self.lines: list[str] = []
        self.children: dict[int, str] = {}
        import select
        buf = b""
        fd = self.proc.stdout.fileno()
        while time.monotonic() - t0 < READY_TIMEOUT_S and "READY" not in self.lines:
            if not select.select([fd], [], [], 0.1)[0]:
                if self.proc.poll() is not None:
                    break
                continue
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buf += chunk
            *done, buf = buf.split(b"\n")
            self.lines += [line.decode() for line in done]
        self.ready_s = time.monotonic() - t0
        self.children = children_of(self.proc.pid)

    def stderr(self) -> str:
        return self.err_path.read_text()

    def by_name(self, word: str) -> list[int]:
        return [pid for pid, cmd in self.children.items() if word in cmd]

    def cleanup(self) -> None:
        for pid in [self.proc.pid, *self.children]:
            if _alive(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            pass
        self.proc.stdout.close()


@pytest.fixture
def launch(tmp_path):
    started = []

    def _launch(n: int, *extra: str) -> Launch:
        run = Launch(tmp_path, n, extra)
        started.append(run)
        return run
    yield _launch
    for run in started:
        run.cleanup()


def _assert_ready(run: Launch) -> list[list[str]]:
    assert "READY" in run.lines, (run.lines, run.stderr())
    print(f"READY after {run.ready_s:.2f} s")
    assert run.ready_s <= READY_TIMEOUT_S
    vehicles = [line.split() for line in run.lines if line.startswith("VEHICLE ")]
    assert run.lines[-1] == "READY" and len(vehicles) == run.n == len(run.lines) - 1
    assert len(run.by_name("sim_vehicle.cli serve")) == run.n, run.children
    assert len(run.by_name("onboard.cli")) == run.n, run.children
    return vehicles


def test_two_vehicles_report_their_endpoints_and_sigterm_stops_every_child(launch):
    run = launch(2)
    vehicles = _assert_ready(run)
    fields = [dict(zip(v[2::2], v[3::2])) for v in vehicles]
    assert [v[1] for v in vehicles] == ["1", "2"]
    for f in fields:
        assert set(f) == {"mavlink", "gcs", "link", "mocap", "log"}
        assert f["link"].startswith("serial:/dev/") and f["log"] == str(run.work.resolve())
    for key in ("mavlink", "mocap", "link"):
        assert fields[0][key] != fields[1][key], key
    assert fields[0]["gcs"] == fields[1]["gcs"]
    mav = [int(f["mavlink"].rsplit(":", 1)[1]) for f in fields]
    mocap = [int(f["mocap"].rsplit(":", 1)[1]) for f in fields]
    assert mav[1] == mav[0] + 1 and mocap[1] == mocap[0] + 1
    # Each vehicle's pty is the one its onboard process was given; vehicle 2 sits 2 m east.
    for i, f in enumerate(fields):
        onboard = [c for c in run.children.values() if "onboard.cli" in c and f" --id {i + 1} " in c]
        assert len(onboard) == 1 and f"--vehicle {f['link']} " in onboard[0]
        assert f"--mocap {f['mocap']} " in onboard[0]
        serve = [c for c in run.children.values() if "serve" in c and f"--vehicle-id {i + 1} " in c]
        assert len(serve) == 1 and f"--position-m=0,{-2 * i:g},0 " in serve[0]
    time.sleep(1.0)
    t0 = time.monotonic()
    run.proc.send_signal(signal.SIGTERM)
    assert run.proc.wait(15) == 0, run.stderr()
    print(f"launcher exited {time.monotonic() - t0:.2f} s after SIGTERM")
    assert _wait_gone(run.children, 1.0) == [], {p: _state(p) for p in run.children}
    for name in ("serve1", "serve2", "onboard1", "onboard2"):
        assert (run.work / f"{name}.log").exists(), name
    assert "LINK serial:" in (run.work / "serve1.log").read_text()


def test_a_killed_onboard_is_reported_and_the_others_are_stopped(launch):
    run = launch(2, "--clock", "wall")
    _assert_ready(run)
    victim = next(pid for pid, cmd in run.children.items() if "onboard.cli" in cmd and " --id 2 " in cmd)
    t0 = time.monotonic()
    os.kill(victim, signal.SIGKILL)
    rc = run.proc.wait(15)
    print(f"launcher exited with {rc} {time.monotonic() - t0:.2f} s after the onboard was killed")
    assert rc != 0
    err = run.stderr()
    assert f"onboard2 (pid {victim}) died: exit code -9 (killed by SIGKILL)" in err, err
    assert _wait_gone(run.children, 1.0) == [], {p: _state(p) for p in run.children}


def test_lockstep_a_killed_onboard_is_removed_and_the_other_vehicle_flies_on(launch):
    run = launch(2)                                   # the lock-step clock is the default
    _assert_ready(run)
    victim = next(pid for pid, cmd in run.children.items() if "onboard.cli" in cmd and " --id 2 " in cmd)
    os.kill(victim, signal.SIGKILL)
    deadline = time.monotonic() + 15
    while "removed from the clock" not in run.stderr() and time.monotonic() < deadline:
        time.sleep(0.1)
    err = run.stderr()
    assert f"onboard of vehicle 2 (pid {victim}) died: vehicle 2 removed from the clock" in err, err
    # vehicle 2's serve was told to stop; vehicle 1 keeps flying: its flight log grows
    serve2 = next(pid for pid, cmd in run.children.items() if "serve" in cmd and "--vehicle-id 2 " in cmd)
    assert _wait_gone([serve2], 10.0) == []
    log1 = run.work / "onboard1.csv"
    rows = log1.read_text().count("\n")
    time.sleep(2.0)
    assert log1.read_text().count("\n") > rows + 20
    assert run.proc.poll() is None
    run.proc.send_signal(signal.SIGTERM)
    assert run.proc.wait(15) == 0, run.stderr()
    assert _wait_gone(run.children, 2.0) == [], {p: _state(p) for p in run.children}


def test_children_stop_by_themselves_when_the_launcher_is_killed(launch):
    run = launch(2)
    _assert_ready(run)
    t0 = time.monotonic()
    run.proc.kill()                                 # no chance to clean up: pdeathsig must
    run.proc.wait(5)
    left = _wait_gone(run.children, 5.0)
    print(f"children gone {time.monotonic() - t0:.2f} s after SIGKILL of the launcher")
    assert left == [], {p: (_state(p), run.children[p]) for p in left}
