"""What the team-safety tests (tests/interop/test_gcs_safety.py, test_follower_safety.py) share:
the `gcs` CLI one process per command, the onboards' logs, a two-vehicle formation flown as
a user types it, and the follower's safety checks on its CSV log."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import numpy as np

from onboard.flightlog import read_csv_log
from tests.support.sitl_run import SLOW_ARMING, SPEEDUP_4X

FULL = os.environ.get("TANDEM_ISSUE11_FULL") == "1"
# Short, as the test sets them (their defaults are not what it tests): the land stage 1 s after
# the hold stage, and the gap 2 s past the land stage.
HOLD_S, LAND_S, GAP_S = (5.0, 15.0, 60.0) if FULL else (2.0, 3.0, 5.0)
MIN_ALT_M = 0.5                  # TDM_FOL_MIN_ALT's default
LEADER_TIMEOUT_S, PERIOD_S = 1.0, 0.02
HOVER_N = 0.5 * 9.81
# The lock-step vehicles at 4x wall time (tests/support/sitl_run.py, SPEEDUP_4X): the take-offs,
# landings and formation captures take a quarter of the wall time; the ground-station failsafe
# timers stay wall seconds (docs/mavlink.md, "Time"). TANDEM_SITL_SPEEDUP=K flies at K instead.
SPEEDUP = ("--speedup", os.environ["TANDEM_SITL_SPEEDUP"]) if os.environ.get("TANDEM_SITL_SPEEDUP") else SPEEDUP_4X
SPEEDUP += SLOW_ARMING           # arm and take-off are two `gcs` processes apart


def gcs(s, *args, timeout=90) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, "-m", "gcs.cli", "--connect", s.gcs_url, *args],
                       capture_output=True, text=True, timeout=timeout)
    return p


def ok(p: subprocess.CompletedProcess) -> str:
    assert p.returncode == 0, p.stdout + p.stderr
    return p.stdout


def status_rows(out: str) -> dict[int, dict[str, str]]:
    lines = [line.split() for line in out.strip().splitlines()]
    return {int(r[0]): dict(zip(lines[0], r)) for r in lines[1:] if r and r[0].isdigit()}


def onboard_log(s, sysid: int) -> str:
    return (s.work / f"onboard{sysid}.log").read_text(errors="replace")


def flight(s, sysid: int) -> dict[str, np.ndarray]:
    return read_csv_log(s.work / f"onboard{sysid}.csv")


def wait_log(s, sysid: int, pattern: str, timeout_s: float) -> re.Match:
    t_end = time.monotonic() + timeout_s
    while True:
        m = re.search(pattern, onboard_log(s, sysid))
        if m or time.monotonic() > t_end:
            assert m, f"no {pattern!r} in onboard{sysid}.log within {timeout_s} s\n{onboard_log(s, sysid)[-2500:]}"
            return m
        time.sleep(0.2)


def wait_count(s, sysid: int, text: str, n: int, timeout_s: float) -> None:
    t_end = time.monotonic() + timeout_s
    while onboard_log(s, sysid).count(text) < n:
        assert time.monotonic() < t_end, f"{text!r} not {n} times in onboard{sysid}.log\n{onboard_log(s, sysid)[-2500:]}"
        time.sleep(0.2)


def fly_formation(s) -> None:
    # both named: each command's discovery ends when they are heard (`all` waits out a settle window)
    ok(gcs(s, "--sysid", "1,2", "arm"))
    ok(gcs(s, "--sysid", "1,2", "takeoff", "1.5", "--wait", "--wait-timeout-s", "40"))
    out = ok(gcs(s, "--timeout-s", "5", "formation", "start", "--leader", "1", "--followers", "2",
                 "--d", "2", "--sigma", "90deg"))
    assert "vehicle 2: following 1 at d 2 m, rho 0 deg, sigma 90 deg: accepted" in out, out
    t_end = time.monotonic() + 20.0
    while True:
        out = ok(gcs(s, "--timeout-s", "5", "formation", "status", "--followers", "2"))
        lines = [line.split() for line in out.strip().splitlines()]
        row = dict(zip(lines[0], next(r for r in lines[1:] if r and r[0] == "2")))
        if row["mode"] == "FOLLOWME" and abs(float(row["meas_d_m"]) - 2.0) < 0.1:
            return
        assert time.monotonic() < t_end, out
        time.sleep(0.5)


def rows_since(log: dict, wall_s: float) -> np.ndarray:
    return np.nonzero(log["wall_s"] >= wall_s)[0]


def assert_safe_follower(s, since_wall_s: float, *, holding_at_end: bool = True) -> dict:
    """The follower's CSV since `since_wall_s`: reference never below the floor + TDM_FOL_MIN_ALT,
    never on the floor with more than a quarter of hover thrust, holding at ~1.5 m at the end."""
    log = flight(s, 2)
    i = rows_since(log, since_wall_s)
    assert i.size > 50, "no follower log rows"
    floor = float(log["z_m"][np.isfinite(log["z_m"])][0])   # where its take-off began
    ref_z = log["ref_z_m"][i] - floor
    assert np.nanmin(ref_z) >= MIN_ALT_M - 1e-6, np.nanmin(ref_z)
    on_floor = (log["z_m"][i] - floor) < 0.08
    assert not np.any(on_floor & (log["thrust_n"][i] > 0.25 * HOVER_N)), "armed on the floor under thrust"
    alt = log["z_m"][i] - floor
    if holding_at_end:
        # held where it was (1.5 m) — at the least at a safe altitude: a leader that fell (its
        # process starved on a loaded host, its HLP's 300 ms timeout) takes the follower's
        # reference down to the floor + TDM_FOL_MIN_ALT, and no lower
        assert log["mode"][i[-1]] == "holding", log["mode"][i[-1]]
        assert alt[-1] > MIN_ALT_M - 0.05, alt[-1]
    return {"min_ref_alt_m": round(float(np.nanmin(ref_z)), 3), "min_alt_m": round(float(np.nanmin(alt)), 3),
            "end_alt_m": round(float(alt[-1]), 3)}


def first_t(log: dict, mode: str, since_wall_s: float) -> float:
    """The control-clock time (t_s) of the first row in `mode` logged after `since_wall_s`. On
    the lock-step clock every vehicle's t_s is the one simulated timeline, so the follower's
    reaction is measured exactly, whatever the host's load or the speed-up."""
    i = [k for k in rows_since(log, since_wall_s) if log["mode"][k] == mode]
    assert i, f"never {mode}"
    return float(log["t_s"][i[0]])
