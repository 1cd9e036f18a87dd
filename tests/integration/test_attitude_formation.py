"""Formation in the attitude command mode: exp-formation-helix with both vehicles sending
CONTROL_LL (the LLP's own attitude controller flies each), in process with the real plant,
firmware, byte links and the MAVLink leader link between the vehicles."""

from __future__ import annotations

from sim_vehicle.experiments.scenario import load_scenario
from sim_vehicle.flights.team import fly_team_in_process


def test_exp_formation_helix_in_attitude_mode_holds_the_formation():
    sc = load_scenario("exp-formation-helix").with_command_mode("attitude")
    d = fly_team_in_process(sc, "nominal").to_json()
    assert {v["command_mode"] for v in d["vehicles"].values()} == {"attitude"}
    fol = next(v for v in d["vehicles"].values() if v["role"] == "follower")
    f = fol["formation"]
    assert f["distance_rmse_after_capture_m"] <= 0.05, f
    assert f["min_separation_m"] >= 0.8, f
    assert f["leader_timeouts"] == 0
