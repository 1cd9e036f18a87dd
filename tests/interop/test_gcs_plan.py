"""A QGroundControl .plan through the `gcs` CLI against a SITL vehicle (real processes):
the hand-made plan of configs/missions/qgc-square.plan (take-off, three waypoints, a loiter,
a land; QGC's format) uploads, flies to its last item, downloads as .plan and re-uploads to
the same items."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.sitl_run import sitl as running_sitl

pytestmark = pytest.mark.processes

PLAN = Path(__file__).resolve().parents[2] / "configs" / "missions" / "qgc-square.plan"


def gcs(s, *args, timeout=150) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", "--connect", s.gcs_url, *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_a_qgc_plan_uploads_flies_downloads_and_reuploads(tmp_path):
    with running_sitl(1) as s:
        up = gcs(s, "mission", "upload", str(PLAN))
        assert up.returncode == 0 and "mission of 6 items uploaded" in up.stdout, up.stdout + up.stderr
        assert gcs(s, "arm").returncode == 0
        flown = gcs(s, "mission", "start", "--wait", "--wait-timeout-s", "120")
        assert flown.returncode == 0, flown.stdout + flown.stderr
        st = gcs(s, "status").stdout.strip().splitlines()
        row = dict(zip(st[0].split(), st[1].split()))
        # landed (the last item) at the last waypoint, 0 m north and 1 m east of home, disarmed
        assert row["landed"] == "ON_GROUND" and row["armed"] == "no", st
        assert float(row["north_m"]) == pytest.approx(0.0, abs=0.15)
        assert float(row["east_m"]) == pytest.approx(1.0, abs=0.15)

        first = tmp_path / "down.plan"
        d1 = gcs(s, "mission", "download", str(first))
        assert d1.returncode == 0 and "6 items written" in d1.stdout, d1.stdout + d1.stderr
        doc = json.loads(first.read_text())
        assert doc["fileType"] == "Plan" and len(doc["mission"]["items"]) == 6
        original = json.loads(PLAN.read_text())["mission"]["items"]
        for a, b in zip(original, doc["mission"]["items"]):
            assert (a["command"], a["frame"]) == (b["command"], b["frame"])
            assert a["params"][4:] == pytest.approx(b["params"][4:], abs=1e-7)

        assert gcs(s, "mission", "upload", str(first)).returncode == 0
        second = tmp_path / "again.plan"
        assert gcs(s, "mission", "download", "--format", "plan", str(second)).returncode == 0
        assert json.loads(second.read_text())["mission"]["items"] == doc["mission"]["items"]
