"""Team safety (issue 11) against a real `sim_vehicle run -n 2` through the `gcs` CLI, one
process per command as a user types them (loopback UDP, free ports).

1. The issue's sequence — arm, take off to 1.5 m, formation start (d 2 m, σ 90°), formation
   status — then a gap with no ground station at all, then `gcs status`: both still hover at
   1.5 m (the ground-station failsafe is off by default). With it on (NAV_DLL_ACT 1) and the
   ground station silent: both hold at COM_DL_LOSS_T and land at TDM_DL_LAND_T, the follower
   included, read from each onboard's log — after a `gcs session` kept the ground station
   alive past both timers (nothing happened then).
2. The leader lands (`gcs --sysid 1 land --wait`) while the follower follows at ρ = 0: the
   follower's reference never below TDM_FOL_MIN_ALT, it holds, never armed on the floor
   pushing against it (its onboard CSV log); it rejoins when the leader flies again.
3. The leader's mocap cut (`kill -USR1` to its `sim_vehicle serve`: its level descent) and the
   leader's onboard process killed (`kill -9`, the run kept going with `--keep-going`): the
   follower holds within TDM_FOL_TO_S + one control period, at a safe altitude.

The gap of (1) is 6 s with COM_DL_LOSS_T 2 s and TDM_DL_LAND_T 4 s (both stages would have
fired three times over); TANDEM_ISSUE11_FULL=1 runs the issue's 60 s with the default 5 s and
15 s."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from onboard.flightlog import read_csv_log
from tests.support.sitl_run import SLOW_ARMING, SPEEDUP_4X, sitl as running_sitl

pytestmark = pytest.mark.processes

FULL = os.environ.get("TANDEM_ISSUE11_FULL") == "1"
HOLD_S, LAND_S, GAP_S = (5.0, 15.0, 60.0) if FULL else (2.0, 4.0, 6.0)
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
    ok(gcs(s, "--sysid", "all", "arm"))
    ok(gcs(s, "--sysid", "all", "takeoff", "1.5", "--wait", "--wait-timeout-s", "40"))
    out = ok(gcs(s, "--timeout-s", "5", "formation", "start", "--leader", "1", "--followers", "2",
                 "--d", "2", "--sigma", "90deg"))
    assert "vehicle 2: following 1 at d 2 m, rho 0 deg, sigma 90 deg: accepted" in out, out
    t_end = time.monotonic() + 20.0
    while True:
        out = ok(gcs(s, "--timeout-s", "5", "formation", "status"))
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


def test_the_issue_sequence_failsafe_off_by_default_then_on_for_both(tmp_path):
    timers = () if FULL else ("--param", f"COM_DL_LOSS_T={HOLD_S:g}", "--param", f"TDM_DL_LAND_T={LAND_S:g}")
    with running_sitl(2, *timers, *SPEEDUP, tmp=tmp_path) as s:
        fly_formation(s)
        time.sleep(GAP_S)                      # "a minute of looking at plots": no ground station at all
        rows = status_rows(ok(gcs(s, "status")))
        print(f"after {GAP_S:g} s without a ground station:\n" + "\n".join(str(r) for r in rows.values()))
        for sysid, mode in ((1, "LOITER"), (2, "FOLLOWME")):
            r = rows[sysid]
            assert r["mode"] == mode and r["armed"] == "yes" and r["landed"] == "IN_AIR", r
            assert abs(float(r["rel_alt_m"]) - 1.5) < 0.15, r
        for sysid in (1, 2):
            assert "ground station lost" not in onboard_log(s, sysid)

        # a `gcs session` keeps the ground station alive; through it, the failsafe on (the previous
        # behaviour, one parameter away), and nothing happens past both timers ...
        env = dict(os.environ, TANDEM_GCS_SESSION=str(tmp_path / "gcs-session.json"))

        def via_session(*args):
            return subprocess.run([sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True,
                                  timeout=60, env=env)
        ok(via_session("--connect", s.gcs_url, "session", "start"))
        ok(via_session("--sysid", "all", "params", "set", "NAV_DLL_ACT", "1"))      # no --connect: the session
        t_on = time.time()
        time.sleep(LAND_S + 1.0)
        for sysid in (1, 2):
            assert "ground station lost" not in onboard_log(s, sysid), onboard_log(s, sysid)[-1500:]
        assert "stopped" in ok(via_session("session", "stop"))
        # ... and then silence
        for sysid in (1, 2):
            hold = wait_log(s, sysid, r"ground station lost \((\d+\.\d) s\): holding", HOLD_S + 10.0)
            land = wait_log(s, sysid, r"ground station lost \((\d+\.\d) s\): landing", LAND_S + 10.0)
            print(f"vehicle {sysid}: hold after {hold.group(1)} s, land after {land.group(1)} s")
            assert HOLD_S <= float(hold.group(1)) <= HOLD_S + 0.3
            assert LAND_S <= float(land.group(1)) <= LAND_S + 0.3
        for sysid in (1, 2):
            wait_log(s, sysid, r"landed: motors stopped", 15.0)
        # the follower was following until its own failsafe held it, then landed
        log = flight(s, 2)
        i = rows_since(log, t_on)
        k = next(j for j in i if log["mode"][j] != "following")
        assert log["mode"][k] == "holding" and log["mode"][i[0]] == "following", (log["mode"][i[0]], log["mode"][k])
        assert log["mode"][i[-1]] in ("landed", "on_ground")


def test_leader_landing_mocap_loss_and_kill_leave_the_follower_holding_safely(tmp_path):
    with running_sitl(2, "--keep-going", *SPEEDUP, tmp=tmp_path) as s:
        fly_formation(s)
        # 2. the leader lands while the follower follows it at rho = 0
        t_land = time.time()
        ok(gcs(s, "--sysid", "1", "land", "--wait", "--wait-timeout-s", "30"))
        time.sleep(3.0)                        # the leader down, its motors off: the follower stays up
        fig = assert_safe_follower(s, t_land)
        m = wait_log(s, 2, r"leader 1 (landing|landed|disarmed): holding at (\d+\.\d+) m", 1.0)
        print(f"leader landed: follower '{m.group(0)}', {fig}")
        held = first_t(flight(s, 2), "holding", t_land)
        began = first_t(flight(s, 1), "landing", t_land)
        print(f"leader landing at t {began:.3f} s, follower holding {held - began:.3f} s later")
        assert held - began <= LEADER_TIMEOUT_S + PERIOD_S + 1e-9

        # the leader flies again: the follower rejoins on its own
        ok(gcs(s, "--sysid", "1", "arm"))
        ok(gcs(s, "--sysid", "1", "takeoff", "1.5", "--wait", "--wait-timeout-s", "40"))
        wait_count(s, 2, "leader 1 back: rejoining the formation", 1, 5.0)

        # 3a. the leader's mocap cut: its level descent (a failsafe); the follower holds
        serve1 = next(pid for pid, cmd in s.children.items() if " serve " in cmd and "--vehicle-id 1 " in cmd)
        t_cut = time.time()
        os.kill(serve1, signal.SIGUSR1)
        wait_log(s, 2, r"leader 1 in a failsafe descent: holding at", 5.0)
        wait_log(s, 1, r"landed after mocap loss: motors stopped", 15.0)
        os.kill(serve1, signal.SIGUSR1)         # the mocap back
        fig = assert_safe_follower(s, t_cut)
        held = first_t(flight(s, 2), "holding", t_cut)
        began = first_t(flight(s, 1), "mocap_lost_descent", t_cut)
        print(f"leader mocap lost: follower holding {held - began:.3f} s after the leader's descent began, {fig}")
        assert held - began <= LEADER_TIMEOUT_S + PERIOD_S + 1e-9

        # 3b. the leader flies again, the follower rejoins; then the leader's process is killed
        time.sleep(1.0)
        ok(gcs(s, "--sysid", "1", "arm"))
        ok(gcs(s, "--sysid", "1", "takeoff", "1.5", "--wait", "--wait-timeout-s", "40"))
        wait_count(s, 2, "leader 1 back: rejoining the formation", 2, 5.0)
        onboard1 = next(pid for pid, cmd in s.children.items() if "onboard.cli" in cmd and "--id 1 " in cmd)
        t_kill = time.time()
        os.kill(onboard1, signal.SIGKILL)
        wait_log(s, 2, r"leader 1 lost \((\d+\.\d+) s without its state\): holding", 5.0)
        time.sleep(1.0)
        fig = assert_safe_follower(s, t_kill)
        log1, log2 = read_csv_log(s.work / "onboard1.csv"), flight(s, 2)
        # on the one simulated clock of the lock-step run (both are printed: the wall figure
        # depends on the host and on the pause while the dead leader is taken off the clock)
        k = next(k for k in rows_since(log2, t_kill) if log2["mode"][k] == "holding")
        after_t = float(log2["t_s"][k] - log1["t_s"][-1])
        after_wall = float(log2["wall_s"][k] - log1["wall_s"][-1])
        print(f"leader killed: follower holding {after_t:.3f} s (simulated), {after_wall:.3f} s (wall) after "
              f"the leader's last control step, {fig}")
        assert after_t <= LEADER_TIMEOUT_S + PERIOD_S + 1e-9
        err = s.stderr()          # the launcher names the dead process (wall: onboard1; lock-step: onboard of vehicle 1)
        assert ("onboard1" in err or "onboard of vehicle 1" in err) and "the others fly on" in err
