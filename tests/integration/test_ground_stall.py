"""A ground-computer stall in the attitude command mode: SIGSTOP the onboard process in a
wall-clock hover at 1.5 m (real `sim_vehicle serve` and `onboard` processes, pseudo-terminal).

300 ms: the LLP holds the last attitude command — within 10° tilt and 0.3 m, and back. 1 s:
the HLP's 300 ms timeout hands the vehicle to the LLP's level descent, no tumble, and the
onboard takes it back when it runs again. The side-by-side figures with the thrust-torque
mode come from benchmarks/ground_stall.py (docs/results.md, "Ground-station stall").
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from ground_stall import fly_stall  # noqa: E402

pytestmark = pytest.mark.processes


def test_attitude_mode_rides_out_a_300_ms_stall(tmp_path):
    r = fly_stall("attitude", 0.3, tmp_path / "s300", after_s=5.0)
    assert abs(r["hover_point_m"][2] - 1.5) < 0.1, r          # it was hovering at 1.5 m
    assert r["max_tilt_deg"] < 10.0 and r["max_distance_m"] < 0.3, r
    assert r["recovery_s"] is not None and r["motor_stops"] == 0, r


@pytest.mark.slow
def test_attitude_mode_hands_a_1_s_stall_to_the_llp_descent_without_a_tumble(tmp_path):
    r = fly_stall("attitude", 1.0, tmp_path / "s1000", after_s=6.0)
    assert r["llp_emergencies"] >= 1 and r["hlp_command_timeouts"] >= 1, r   # the HLP let go, the LLP flew
    assert r["max_tilt_during_stall_deg"] < 10.0, r     # the LLP's level descent while the onboard is stopped
    assert r["max_tilt_deg"] < 30.0, r                  # and no tumble when the onboard takes the vehicle back
    assert 0.3 < r["min_height_m"] < 1.4, r                                  # it descended, did not fall
    assert r["recovery_s"] is not None and r["motor_stops"] == 0, r
