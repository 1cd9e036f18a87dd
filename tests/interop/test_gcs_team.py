"""Two vehicles at once through the `gcs` CLI, as a pilot would type it: both go up to
1.5 m and come down again, and `gcs status` shows both (real processes, loopback UDP)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.support.sitl_run import SLOW_ARMING, SPEEDUP_4X, sitl as running_sitl

pytestmark = pytest.mark.processes


def gcs(s, *args, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "--connect", s.gcs_url, *args],
                          capture_output=True, text=True, timeout=timeout)


def rows(status_out: str) -> dict[int, dict[str, str]]:
    lines = [line.split() for line in status_out.strip().splitlines()]
    head = lines[0]
    return {int(r[0]): dict(zip(head, r)) for r in lines[1:] if r and r[0].isdigit()}


@pytest.fixture(scope="module")
def team():
    """One pair for the module: the refusal (first) needs no vehicle of its own, only a disarmed one."""
    with running_sitl(2, *SPEEDUP_4X, *SLOW_ARMING) as s:
        yield s


def test_a_refused_command_exits_non_zero_with_the_vehicles_reason(team):
    s = team
    p = gcs(s, "--sysid", str(s.sysid), "takeoff", "1.5")      # not armed
    assert p.returncode == 1
    assert "vehicle 1: refused (DENIED)" in p.stdout + p.stderr
    assert "not armed" in p.stdout + p.stderr


def test_two_vehicles_take_off_and_land_together_and_status_shows_both(team):
    s = team
    st = gcs(s, "status")
    assert st.returncode == 0, st.stderr
    before = rows(st.stdout)
    assert sorted(before) == [1, 2]
    assert all(r["landed"] == "ON_GROUND" and r["armed"] == "no" for r in before.values())
    # spaced start positions: vehicle 2 stands 2 m east of vehicle 1
    assert float(before[2]["east_m"]) - float(before[1]["east_m"]) == pytest.approx(2.0, abs=0.05)

    assert gcs(s, "--sysid", "all", "arm").returncode == 0
    # the rest names both: discovery ends when each is heard (`all` waits out its settle window)
    up = gcs(s, "--sysid", "1,2", "takeoff", "1.5", "--wait")
    assert up.returncode == 0, up.stdout + up.stderr
    air = rows(gcs(s, "--sysid", "1,2", "status").stdout)
    assert sorted(air) == [1, 2]
    for r in air.values():
        assert r["landed"] == "IN_AIR" and r["armed"] == "yes"
        assert float(r["rel_alt_m"]) == pytest.approx(1.5, abs=0.2)

    down = gcs(s, "--sysid", "1,2", "land", "--wait")
    assert down.returncode == 0, down.stdout + down.stderr
    after = rows(gcs(s, "--sysid", "1,2", "status").stdout)
    assert sorted(after) == [1, 2]
    assert all(r["landed"] == "ON_GROUND" and r["armed"] == "no" for r in after.values())


@pytest.mark.slow
def test_a_toml_mission_flown_through_gcs(tmp_path):
    mission = tmp_path / "box.toml"
    mission.write_text('[[item]]\ncommand = "takeoff"\nup_m = 1.0\n'
                       '[[item]]\ncommand = "waypoint"\nnorth_m = 1.0\neast_m = 0.0\nup_m = 1.0\n'
                       '[[item]]\ncommand = "waypoint"\nnorth_m = 1.0\neast_m = 1.0\nup_m = 1.0\n'
                       '[[item]]\ncommand = "land"\n')
    with running_sitl(1) as s:
        up = gcs(s, "mission", "upload", str(mission))
        assert up.returncode == 0 and "mission of 4 items uploaded" in up.stdout, up.stdout + up.stderr
        down = gcs(s, "mission", "download")
        assert down.returncode == 0 and down.stdout.startswith("QGC WPL 110"), down.stdout
        assert len(down.stdout.strip().splitlines()) == 1 + 1 + 4        # header, home, 4 items
        assert gcs(s, "arm").returncode == 0
        flown = gcs(s, "mission", "start", "--wait", "--wait-timeout-s", "90")
        assert flown.returncode == 0, flown.stdout + flown.stderr
        # it landed at the last waypoint, 1 m north and 1 m east of home, and disarmed
        r = rows(gcs(s, "status").stdout)[1]
        assert r["landed"] == "ON_GROUND" and r["armed"] == "no"
        assert float(r["north_m"]) == pytest.approx(1.0, abs=0.15)
        assert float(r["east_m"]) == pytest.approx(1.0, abs=0.15)
