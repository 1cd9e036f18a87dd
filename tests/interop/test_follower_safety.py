"""Team safety (issue 11), the follower's side, against a real `sim_vehicle run -n 2 --keep-going`
through the `gcs` CLI, one process per command as a user types them (loopback UDP, free ports).

1. The leader lands (`gcs --sysid 1 land --wait`) while the follower follows at ρ = 0: the
   follower's reference never below TDM_FOL_MIN_ALT, it holds, never armed on the floor
   pushing against it (its onboard CSV log); it rejoins when the leader flies again.
2. The leader's mocap cut (`kill -USR1` to its `sim_vehicle serve`: its level descent) and the
   leader's onboard process killed (`kill -9`, the run kept going with `--keep-going`): the
   follower holds within TDM_FOL_TO_S + one control period, at a safe altitude."""

from __future__ import annotations

import os
import signal
import time

import pytest

from onboard.flightlog import read_csv_log
from tests.support.sitl_run import sitl as running_sitl
from tests.support.team_safety import (LEADER_TIMEOUT_S, PERIOD_S, SPEEDUP, assert_safe_follower, first_t, flight,
                                       fly_formation, gcs, ok, rows_since, wait_count, wait_log)

pytestmark = pytest.mark.processes


def assert_holds_in_time(s, leader_mode: str, since_wall_s: float, what: str) -> None:
    """The follower holding within TDM_FOL_TO_S + one control period of the leader's entering
    `leader_mode` (both on the run's one simulated clock)."""
    held = first_t(flight(s, 2), "holding", since_wall_s)
    began = first_t(flight(s, 1), leader_mode, since_wall_s)
    print(f"{what}: the leader {leader_mode} at t {began:.3f} s, the follower holding {held - began:.3f} s later")
    assert held - began <= LEADER_TIMEOUT_S + PERIOD_S + 1e-9


def fly_the_leader_again(s, rejoins: int) -> None:
    """The leader armed and up at 1.5 m again; the follower's `rejoins`-th rejoin follows."""
    ok(gcs(s, "--sysid", "1", "arm"))
    ok(gcs(s, "--sysid", "1", "takeoff", "1.5", "--wait", "--wait-timeout-s", "40"))
    wait_count(s, 2, "leader 1 back: rejoining the formation", rejoins, 5.0)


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
        assert_holds_in_time(s, "landing", t_land, "leader landing")

        # the leader flies again: the follower rejoins on its own
        fly_the_leader_again(s, rejoins=1)

        # 3a. the leader's mocap cut: its level descent (a failsafe); the follower holds
        serve1 = next(pid for pid, cmd in s.children.items() if " serve " in cmd and "--vehicle-id 1 " in cmd)
        t_cut = time.time()
        os.kill(serve1, signal.SIGUSR1)
        wait_log(s, 2, r"leader 1 in a failsafe descent: holding at", 5.0)
        wait_log(s, 1, r"landed after mocap loss: motors stopped", 15.0)
        os.kill(serve1, signal.SIGUSR1)         # the mocap back
        fig = assert_safe_follower(s, t_cut)
        assert_holds_in_time(s, "mocap_lost_descent", t_cut, f"leader mocap lost ({fig})")

        # 3b. the leader flies again, the follower rejoins; then the leader's process is killed
        time.sleep(1.0)
        fly_the_leader_again(s, rejoins=2)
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
