"""Five-vehicle teams on the helix (star and chain), flown in process
(sim_vehicle/flights/team.py): every vehicle its own plant, firmware, link, Vicon and onboard
node. (Split from test_formation_experiments.py, the leader-and-one-follower experiments, so
that pytest-xdist's --dist loadfile can run the two sets of flights on two workers.)

Each team is flown once per module (the cache of `flown`): the team flights take ~25 s."""

from __future__ import annotations

import pytest

from tests.integration.test_formation_experiments import (TEAMS, assert_followers_stop_with_their_leader, flown,
                                                          min_pairwise_distance_m)


@pytest.mark.parametrize("name", TEAMS)
def test_five_vehicle_teams_keep_their_separation(name):
    result = flown(name)
    sc = result.scenario
    assert len(result.vehicles) == 5
    d = min_pairwise_distance_m(result)
    js = result.to_json()["vehicles"]
    team_wide = min(v["formation"]["min_separation_m"] for v in js.values() if v["role"] == "follower")
    print(name, "min pairwise distance", d, "team-wide min separation after take-off", team_wide)
    # the figure of add_formation_figures covers every pair (each follower against every other
    # vehicle, the leader included) from take-off on, so it is never below the whole-flight minimum
    assert team_wide >= d - 1e-9
    assert d >= sc.formation.min_separation_m and team_wide >= sc.formation.min_separation_m


def test_every_follower_of_the_five_vehicle_teams_keeps_its_distance():
    for name in TEAMS:
        rmse = _team_rmse(name)
        assert len(rmse) == 4
        assert max(rmse.values()) <= 0.05


def test_the_chain_does_not_amplify_the_error_along_it():
    """Predecessor–leader following (docs/formation.md §4.1): the error must not grow link by
    link — with each follower fed its predecessor's measured motion it did (0.014, 0.019, 0.037,
    0.151 m along the chain)."""
    rmse = _team_rmse("exp-formation-helix-chain")
    assert max(rmse.values()) <= 0.05
    assert rmse["5"] <= 2.0 * rmse["2"] and rmse["4"] <= 2.0 * rmse["2"]
    js = flown("exp-formation-helix-chain").to_json()["vehicles"]
    assert all(v["formation"]["leader_timeouts"] == 0 for v in js.values() if v["role"] == "follower")


def _team_rmse(name):
    js = flown(name).to_json()["vehicles"]
    rmse = {vid: v["formation"]["distance_rmse_after_capture_m"] for vid, v in js.items() if v["role"] == "follower"}
    print(name, rmse)
    return rmse


@pytest.mark.parametrize("name", TEAMS)
def test_in_process_followers_hear_their_leader_land_and_stop_with_it(name):
    assert_followers_stop_with_their_leader(name)
