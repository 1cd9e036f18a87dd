"""The formation experiments of thesis Section 4.8 (a leader and one follower, both starting
on the floor), flown in process (sim_vehicle/flights/team.py): every vehicle its own plant,
firmware, link, Vicon and onboard node. The five-vehicle teams on the helix (star and chain)
are in test_formation_teams.py, so that pytest-xdist's --dist loadfile can run the two sets
of flights on two workers.

Each scenario is flown once per module (the cache of `flown`)."""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import pytest

from sim_vehicle.experiments.scenario import load_scenario
from sim_vehicle.flights.team import fly_team_in_process

EXPERIMENTS = ["exp-formation-square", "exp-formation-helix", "exp-formation-eight"]
TEAMS = ["exp-formation-helix-team", "exp-formation-helix-chain"]


@functools.lru_cache(maxsize=None)
def flown(name: str, condition: str = "nominal"):
    return fly_team_in_process(load_scenario(name), condition)


def min_pairwise_distance_m(result, dt_s: float = 0.01) -> float:
    """Smallest distance between any two vehicles over the whole flight, from their truth,
    on a common absolute-time grid (each record interpolated; a pair only where both recorded)."""
    tracks = []
    for v in result.vehicles:
        t = v.record.t_s + v.path_t0_s
        tracks.append((t, v.record.truth[:, 0:3]))
    best = np.inf
    for (ta, pa), (tb, pb) in itertools.combinations(tracks, 2):
        lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
        grid = np.linspace(lo, hi, max(int(round((hi - lo) / dt_s)) + 1, 2))
        a = np.column_stack([np.interp(grid, ta, pa[:, i]) for i in range(3)])
        b = np.column_stack([np.interp(grid, tb, pb[:, i]) for i in range(3)])
        best = min(best, float(np.linalg.norm(a - b, axis=1).min()))
    return best


def test_the_team_wide_min_separation_starts_at_take_off_and_covers_every_other_vehicle():
    from sim_vehicle.flights.team import min_separation_m

    class R:
        def __init__(self, t, truth):
            self.t_s, self.truth = t, truth
    t = np.linspace(0.0, 10.0, 1001)
    own = np.zeros((1001, 13)); own[:, 2] = np.where(t < 2.0, 0.0, 1.0)     # on the floor until 2 s
    near = np.zeros((1001, 13)); near[:, 0] = 0.3                           # 0.3 m away on the floor ...
    near[:, 2] = np.where(t < 2.0, 0.0, 1.0); near[t >= 2.0, 0] = 1.5       # ... 1.5 m once airborne
    far = np.zeros((1001, 13)); far[:, 0] = 11.0 - t; far[:, 2] = 1.0       # closes to 1.0 m at t = 10
    # the nearest of every other vehicle, the floor time (0.3 m) not counted
    assert min_separation_m(R(t, own), 0.0, [(R(t, near), 0.0), (R(t, far), 0.0)]) == pytest.approx(1.0, abs=1e-6)
    assert min_separation_m(R(t, own), 0.0, [(R(t, near), 0.0)]) == pytest.approx(1.5, abs=1e-9)
    # own clock 5 s earlier: airborne over absolute 0..5 s only, where far is at x = 11 − t ≥ 6 m
    assert min_separation_m(R(t, own), -5.0, [(R(t, far), 0.0)]) == pytest.approx(6.0, abs=1e-6)
    flat = np.zeros((1001, 13))
    assert math.isnan(min_separation_m(R(t, flat), 0.0, [(R(t, far), 0.0)]))


def test_the_pairwise_distance_helper_interpolates_on_absolute_time():
    class R:                                   # two records with different clocks
        def __init__(self, t, truth):
            self.t_s, self.truth = t, truth

    class V:
        def __init__(self, t0, t, truth):
            self.path_t0_s, self.record = t0, R(t, truth)

    class Res:
        pass
    t = np.linspace(0.0, 10.0, 101)
    a = np.zeros((101, 13)); a[:, 0] = t           # x = t
    b = np.zeros((101, 13)); b[:, 0] = 5.0; b[:, 1] = 1.0   # still at (5, 1)
    res = Res()
    res.vehicles = [V(0.0, t, a), V(2.0, t, b)]  # b's clock runs 2 s later: overlap 2..10
    assert min_pairwise_distance_m(res) == pytest.approx(1.0, abs=1e-6)
    res.vehicles = [V(6.0, t, a), V(0.0, t, b)]  # overlap 6..10 s: a's x runs 0..4, closest at the end
    assert min_pairwise_distance_m(res) == pytest.approx(np.hypot(1.0, 1.0), abs=1e-6)


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_each_experiment_keeps_the_distance_within_five_centimetres_and_captures_within_5_s(name):
    result = flown(name)
    js = result.to_json()["vehicles"]
    assert js["1"]["role"] == "leader" and js["2"]["role"] == "follower"
    f = js["2"]["formation"]
    print(name, f)
    assert f["distance_rmse_after_capture_m"] <= 0.05          # the thesis' experiments: < 5 cm
    assert f["capture_time_s"] is not None and f["capture_time_s"] <= 5.0
    assert f["separation_guard_steps"] == 0
    # (after the leader lands it keeps broadcasting its current estimate, so its followers
    # count no timeout at the end of the flight)
    assert f["leader_timeouts"] == 0
    leader = js["1"]["rmse_after_capture"]
    assert max(leader["x_m"], leader["y_m"], leader["z_m"]) < 0.02
    # both started on the floor and the leader lands back on it
    for v in result.vehicles:
        assert v.record.truth[0, 2] < 0.05
    assert result.vehicles[0].record.truth[-1, 2] < 0.05


def test_the_square_follower_waits_on_the_floor_while_its_set_point_is_below_it():
    """ρ = π/12 puts p_Fd 0.518 m under the leader: with the leader on the floor or hovering at
    0.5 m the follower stays on the floor, and it lifts off once the leader climbs."""
    result = flown("exp-formation-square")
    L, F = result.vehicles
    tl, tf = L.record.t_s + L.path_t0_s, F.record.t_s + F.path_t0_s
    zl = np.interp(tf, tl, L.record.truth[:, 2])
    zf = F.record.truth[:, 2]
    low = zl < 0.45
    assert low.any() and zf[low].max() < 0.02
    high = (zl > 1.45) & (F.record.t_s > 15.0)
    assert high.any() and np.abs(zf[high] - (zl[high] - 2.0 * np.sin(np.pi / 12))).max() < 0.05


def assert_followers_stop_with_their_leader(name):
    """Team safety in process: every vehicle has the autopilot's team streams, so a follower
    hears its leader's HEARTBEAT and EXTENDED_SYS_STATE. When the leader lands and disarms at
    the end of its path, the followers (a scenario run: TDM_FOL_LDG_ACT 2, they followed the
    landing down) stop their motors on the floor, not sit there at hover thrust following a
    landed vehicle — which they did while the in-process team exchanged only ODOMETRY.
    (The five-vehicle teams: tests/integration/test_formation_teams.py.)"""
    result = flown(name)
    js = result.to_json()["vehicles"]
    leader = str(result.scenario.formation.leader)
    assert any("landed: motors stopped" in e for e in js[leader]["events"])
    for vid, v in js.items():
        if v["role"] != "follower":
            continue
        follows = result.scenario.formation.followers[int(vid)].follows
        heard = [e for e in v["events"] if f"leader {follows} disarmed" in e or f"leader {follows} landing" in e
                 or f"leader {follows} landed" in e]
        assert heard, (vid, v["events"])
        assert any("motors stopped" in e for e in v["events"]), (vid, v["events"])
    for veh in result.vehicles:
        assert veh.record.truth[-1, 2] < 0.05          # every vehicle back on the floor


def test_in_process_followers_hear_their_leader_land_and_stop_with_it():
    assert_followers_stop_with_their_leader("exp-formation-helix")
