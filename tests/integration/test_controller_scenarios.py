"""Every controller scenario of the thesis' comparison flies stably in the nominal condition.

In-process flights on the real plant, firmware, link emulation, Vicon and estimator at
50 Hz (sim_vehicle.flights.runner). "Stable" here: the whole run is finite, the path is caught, and
after the capture time the vehicle stays near the reference — position within 0.15 m RMSE
per axis on paths, the attitude error vector within 0.05 RMSE per component on attitude
runs. How close each gets, against the thesis' tables, is the reproduction report's business
(`sim_vehicle reproduce`), not this test's.
"""

from __future__ import annotations

import math

import pytest

from sim_vehicle.flights.runner import fly_in_process
from sim_vehicle.experiments.scenario import load_scenario

PATH_SCENARIOS = ["hinf-euler-path1", "hinf-euler-path2", "ibs-quat-path1", "ibs-quat-path2",
                  "ibs-euler-path1", "ibs-euler-path2", "ilqr-path1", "ilqr-path2", "lqr-path1", "lqr-path2"]
ATTITUDE_SCENARIOS = ["hinf-euler-attitude", "pd2-quat-attitude", "ilqr-attitude", "lqr-attitude"]
CASES = ([(s, None) for s in PATH_SCENARIOS + ATTITUDE_SCENARIOS]
         + [("ilqr-path1", 5), ("ilqr-path2", 5), ("ilqr-attitude", 5)])


@pytest.mark.parametrize("name, iterations", CASES, ids=[f"{s}-{i or 'default'}" for s, i in CASES])
def test_flies_stably_in_the_nominal_condition(name, iterations):
    sc = load_scenario(name).with_iterations(iterations)
    result = fly_in_process(sc, "nominal").to_json()
    v = result["vehicles"]["1"]
    assert all(math.isfinite(x) for x in v["rmse"].values()), v["rmse"]
    assert v["link"]["frames_bad"] == 0 and v["link"]["command_timeouts"] == 0
    after = v["rmse_after_capture"]
    if sc.kind == "path":
        assert result["caught_s"] is not None and result["caught_s"] <= sc.capture_s + 2.0, result["caught_s"]
        assert max(after["x_m"], after["y_m"], after["z_m"]) < 0.15, after
    else:
        assert max(after["q1"], after["q2"], after["q3"]) < 0.05, after
    if "euler" in sc.controller:
        assert "yaw_rad" in v["rmse"]
    if iterations is not None:
        assert result["iterations"] == iterations
