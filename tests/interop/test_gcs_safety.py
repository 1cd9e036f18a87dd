"""Team safety (issue 11), the ground station's side, against a real `sim_vehicle run -n 2`
through the `gcs` CLI, one process per command as a user types them (loopback UDP, free ports).

The issue's sequence — arm, take off to 1.5 m, formation start (d 2 m, σ 90°), formation
status — then a gap with no ground station at all, then `gcs status`: both still hover at
1.5 m (the ground-station failsafe is off by default). With it on (NAV_DLL_ACT 1) and the
ground station silent: both hold at COM_DL_LOSS_T and land at TDM_DL_LAND_T, the follower
included, read from each onboard's log — after a `gcs session` kept the ground station
alive past both timers (nothing happened then). The follower's side (its leader landing,
losing its mocap, killed): test_follower_safety.py.

The gap is 5 s with COM_DL_LOSS_T 2 s and TDM_DL_LAND_T 3 s (both stages would have fired,
the later 2 s before its end); TANDEM_ISSUE11_FULL=1 runs the issue's 60 s with the default 5 s
and 15 s."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from tests.support.sitl_run import sitl as running_sitl
from tests.support.team_safety import (FULL, GAP_S, HOLD_S, LAND_S, SPEEDUP, flight, fly_formation, gcs, ok,
                                       onboard_log, rows_since, status_rows, wait_log)

pytestmark = pytest.mark.processes


def test_the_issue_sequence_failsafe_off_by_default_then_on_for_both(tmp_path):
    timers = () if FULL else ("--param", f"COM_DL_LOSS_T={HOLD_S:g}", "--param", f"TDM_DL_LAND_T={LAND_S:g}")
    with running_sitl(2, *timers, *SPEEDUP, tmp=tmp_path) as s:
        fly_formation(s)
        time.sleep(GAP_S)                      # "a minute of looking at plots": no ground station at all
        rows = status_rows(ok(gcs(s, "--sysid", "1,2", "status")))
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
        ok(via_session("--sysid", "1,2", "params", "set", "NAV_DLL_ACT", "1"))      # no --connect: the session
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
