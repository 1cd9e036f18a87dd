"""Leader–follower through the `gcs` CLI against a real `sim_vehicle run -n 2` (loopback UDP,
free ports): both take off, vehicle 2 is told to follow vehicle 1 at d 2 m, σ 180° (ahead of
it), the leader's state reaching it through `gcs formation relay` (the thesis' set-up, 4.8:
the leader's state via the ground computer), then `formation stop` and both land.

The relay listens on the vehicles' API links (one udpin port each), the other commands on
the shared ground-station port, so the two processes never share a socket."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from tests.support.sitl_run import sitl as running_sitl

pytestmark = pytest.mark.processes


def gcs(s, *args, timeout=60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "--connect", s.gcs_url, *args],
                          capture_output=True, text=True, timeout=timeout)


def formation_rows(out: str) -> dict[int, dict[str, str]]:
    lines = [line.split() for line in out.strip().splitlines()]
    head = lines[0]
    return {int(r[0]): dict(zip(head, r)) for r in lines[1:] if r and r[0].isdigit()}


@pytest.mark.slow
def test_follow_the_leader_through_the_relay_and_stop():
    with running_sitl(2) as s:
        relay = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "--connect", s.api_url(0), "--connect", s.api_url(1),
             "formation", "relay", "--leader", "1", "--rate-hz", "50"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert gcs(s, "--sysid", "all", "arm").returncode == 0
            up = gcs(s, "--sysid", "all", "takeoff", "1.5", "--wait", "--wait-timeout-s", "30")
            assert up.returncode == 0, up.stdout + up.stderr

            st = gcs(s, "--timeout-s", "2", "formation", "start", "--leader", "1", "--followers", "2",
                     "--d", "2", "--sigma", "180deg")
            assert st.returncode == 0, st.stdout + st.stderr
            assert "vehicle 2: following 1 at d 2 m, rho 0 deg, sigma 180 deg: accepted" in st.stdout

            seen = []
            t_end = time.monotonic() + 15.0
            while time.monotonic() < t_end:
                p = gcs(s, "--timeout-s", "2", "formation", "status")
                assert p.returncode == 0, p.stdout + p.stderr
                row = formation_rows(p.stdout)[2]
                assert row["leader"] == "1" and row["mode"] == "FOLLOWME"      # FOLLOW_TARGET
                assert (row["d_m"], row["rho_deg"], row["sig_deg"]) == ("2.00", "0.0", "180.0")
                seen.append(float(row["meas_d_m"]))
                if len(seen) >= 2 and abs(seen[-1] - 2.0) <= 0.15:
                    break
            print(f"measured distances {seen}")
            assert seen and abs(seen[-1] - 2.0) <= 0.15, f"measured distances {seen}\n{p.stdout}"
            assert abs(float(row["err_sig"])) < 10.0, p.stdout

            stop = gcs(s, "--timeout-s", "2", "formation", "stop")
            assert stop.returncode == 0, stop.stdout + stop.stderr
            assert "vehicle 2: formation stopped (AUTO.LOITER, TDM_FOL_LEAD 0)" in stop.stdout
            status = gcs(s, "status")
            modes = {int(r.split()[0]): r.split()[1] for r in status.stdout.splitlines()[1:]}
            assert modes[2] == "LOITER", status.stdout
        finally:
            relay.send_signal(signal.SIGINT)
            try:
                out, err = relay.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                relay.kill()
                out, err = relay.communicate()
        assert relay.returncode == 0, err[-2000:]
        forwarded = int(out.split("relayed ")[1].split()[0])
        assert forwarded > 100, out

        down = gcs(s, "--sysid", "all", "land", "--wait", "--wait-timeout-s", "30")
        assert down.returncode == 0, down.stdout + down.stderr
