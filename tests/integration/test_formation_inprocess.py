"""Leader–follower formation flights in process (sim_vehicle/flights/team.py): two simulated
Hummingbirds, each with its own plant, firmware, serial link, Vicon and onboard node, the
leader's state travelling to the follower as real MAVLink ODOMETRY bytes through an impaired
channel on the simulated clock."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import pytest

from sim_vehicle.links.impairment import Impairment
from sim_vehicle.experiments.scenario import SCENARIO_DIR, load_scenario
from sim_vehicle.flights.team import fly_team_in_process

SCENARIO = "hinf-quat-formation1"


@functools.lru_cache(maxsize=None)
def nominal(name: str):
    """The nominal flight of a formation scenario, flown once per session: several tests read
    the same flight (the in-process runner is deterministic), none changes it."""
    return fly_team_in_process(load_scenario(name), "nominal")


def _follower(result):
    v = result.to_json()["vehicles"]
    assert v["1"]["role"] == "leader" and v["2"]["role"] == "follower"
    return v["2"]


def test_the_follower_keeps_its_distance_within_five_centimetres():
    v = _follower(nominal(SCENARIO))
    f = v["formation"]
    print(f)
    assert f["distance_rmse_after_capture_m"] <= 0.05          # the thesis' experiments: < 5 cm
    assert f["capture_time_s"] is not None and f["capture_time_s"] <= 5.0
    assert f["leader_timeouts"] == 0 and f["leader_states_rejected"] == 0
    assert v["link"]["frames_bad"] == 0


FORMATION_SCENARIOS = [f"{law}-formation{n}" for law in ("hinf-quat", "hinf-euler", "ibs-quat", "ibs-euler",
                                                             "ilqr", "lqr") for n in (1, 2)]


@pytest.mark.parametrize("name", FORMATION_SCENARIOS)
def test_every_formation_scenario_flies_in_the_nominal_condition(name):
    result = nominal(name)
    f = _follower(result)["formation"]
    assert f["distance_rmse_after_capture_m"] <= 0.05 and f["capture_time_s"] is not None
    leader = result.to_json()["vehicles"]["1"]["rmse_after_capture"]
    assert max(leader["x_m"], leader["y_m"], leader["z_m"]) < 0.02


def test_with_15_percent_loss_and_100_ms_delay_the_distance_holds_within_ten_centimetres():
    sc = dataclasses.replace(load_scenario(SCENARIO), mavlink_link=Impairment(loss=0.15, delay_ms=100.0))
    f = _follower(fly_team_in_process(sc, "nominal"))["formation"]
    print(f)
    assert f["distance_rmse_after_capture_m"] <= 0.10
    assert f["leader_timeouts"] == 0


def test_leader_link_cut_holds_after_the_timeout_never_before_and_rejoins():
    # 20 s of the scenario: the cut, the hold, the rejoin and 5 s of formation after it
    sc = dataclasses.replace(load_scenario(SCENARIO), duration_s=20.0)
    timeout = sc.formation.timeout_s
    cut = (12.0, 15.0)
    result = fly_team_in_process(sc, "nominal", leader_cut_s=cut)
    events = result.vehicles[1].events
    lost = [e.t_s for e in events if "leader 1 lost" in e.text]
    back = [e.t_s for e in events if "back: rejoining" in e.text and e.t_s > cut[0]]
    assert len(lost) == 1 and len(back) == 1, [e.text for e in events]
    period = 1.0 / sc.control_rate_hz
    last_sample = (round(cut[0] / period) - 1) * period       # the leader's last tick before the cut, as the loop computes it
    assert timeout - 1e-9 <= lost[0] - last_sample <= timeout + period + 1e-9   # never before, at most one period after
    assert cut[1] <= back[0] <= cut[1] + period + 1e-9      # the first sample after the cut
    assert _follower(result)["formation"]["leader_timeouts"] == 1


def test_a_follower_commanded_onto_the_leader_stays_clear(tmp_path):
    text = (SCENARIO_DIR / f"{SCENARIO}.toml").read_text().replace("distance_m = 2.0", "distance_m = 0.0")
    path = Path(tmp_path) / "onto-the-leader.toml"
    path.write_text(text)
    sc = load_scenario(str(path))
    f = _follower(fly_team_in_process(sc, "nominal"))["formation"]
    print(f)
    assert f["separation_guard_steps"] > 0
    # from truth: the guard keeps the set-point r + margin away, so the vehicle itself stays ≥ r
    assert f["min_distance_to_leader_m"] >= sc.formation.min_separation_m
    assert f["min_separation_m"] >= sc.formation.min_separation_m


def test_the_ilqr_follower_of_a_pushed_leader_yields_and_stays_clear():
    """docs/formation.md §3.2: the iLQR follower overshoots its (clear) set-point after the
    leader's pushes; the avoidance on its actual state keeps it ≥ r (was 0.575 m)."""
    sc = load_scenario("ilqr-formation1")
    f = _follower(fly_team_in_process(sc, "leader-disturbed"))["formation"]
    print(f)
    assert f["min_separation_m"] >= sc.formation.min_separation_m
    assert f["distance_rmse_after_capture_m"] <= 0.3


def test_a_formation_scenario_is_refused_in_the_single_vehicle_runner_and_its_file_checked(tmp_path):
    from onboard.config import ConfigError
    from sim_vehicle.flights.runner import FlightError, fly_in_process
    with pytest.raises(FlightError):
        fly_in_process(load_scenario(SCENARIO))
    text = (SCENARIO_DIR / f"{SCENARIO}.toml").read_text().replace("leader = 1", "leader = 7")
    path = Path(tmp_path) / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="formation.leader"):
        load_scenario(str(path))


@pytest.mark.processes
def test_the_formation_over_real_processes(tmp_path):
    """Two `sim_vehicle serve` and two `onboard` processes on the lock-step clock, the leader's
    ODOMETRY through the lock-step team radio over loopback UDP; 15 s of hinf-quat-formation1.
    Every vehicle's figures are the in-process team flight's, and no deadline is missed."""
    import re

    from sim_vehicle.flights.processes import fly_lockstep
    from sim_vehicle.flights.team import fly_team_in_process
    text = (SCENARIO_DIR / f"{SCENARIO}.toml").read_text()
    path = Path(tmp_path) / "formation-short.toml"
    path.write_text(re.sub(r"^duration_s = .*$", "duration_s = 15.0", text, flags=re.M))
    sc = load_scenario(str(path))
    result = fly_lockstep(sc, "nominal", work_dir=Path(tmp_path) / "run")
    v = result.to_json()["vehicles"]
    ref = fly_team_in_process(sc, "nominal").to_json()["vehicles"]
    f = v["2"]["formation"]
    print(f"distance RMSE after capture {f['distance_rmse_after_capture_m']:.4f} m, "
          f"max {f['distance_max_error_after_capture_m']:.3f} m, capture {f['capture_time_s']}")
    assert v["1"]["role"] == "leader" and v["2"]["role"] == "follower" and result.mode == "processes"
    assert v["2"]["link"]["frames_bad"] == 0
    assert f["min_separation_m"] >= sc.formation.min_separation_m
    assert v["1"]["deadline_misses"] == v["2"]["deadline_misses"] == 0
    assert f["distance_rmse_after_capture_m"] <= 0.05 and f["leader_timeouts"] == 0
    for vid in ("1", "2"):
        for key in ("rmse_after_capture", "link", "events", "formation"):
            assert v[vid].get(key) == ref[vid].get(key), (vid, key)
