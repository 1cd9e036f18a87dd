"""In-process flights, real code end to end: plant, firmware, byte-level link, Vicon
emulator, OnboardNode, estimator, FlightCore, H∞ controllers, metrics.

Each path1 flight (40 s of flight) takes about a second of wall time; the whole file
runs in well under a minute.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from onboard.model import quaternion as quat
from sim_vehicle.experiments import metrics
from sim_vehicle.flights.runner import fly_in_process
from sim_vehicle.experiments.scenario import SCENARIO_DIR, load_scenario

VOLATILE = {"wall_s", "realtime_factor"}      # wall-clock figures differ between runs


@pytest.fixture(scope="module")
def path1():
    return load_scenario("hinf-quat-path1")


@pytest.fixture(scope="module")
def path1_nominal(path1):
    return fly_in_process(path1, "nominal")


def _numbers(j):
    return {k: v for k, v in j.items() if k not in VOLATILE}


def _no_critical_events(result):
    return not [e for v in result.vehicles for e in v.events if e.severity == "critical"]


# ------------------------------------------------------------------ path 1

def test_path1_nominal_is_caught_and_tracked(path1_nominal):
    j = path1_nominal.to_json()
    v = j["vehicles"]["1"]
    rm = v["rmse_after_capture"]
    assert rm["x_m"] <= 0.03 and rm["y_m"] <= 0.03 and rm["z_m"] <= 0.03, rm
    assert j["caught_s"] is not None and j["caught_s"] <= 3.0
    assert j["scenario"] == "hinf-quat-path1" and j["condition"] == "nominal" and j["controller"] == "hinf-quat"
    assert v["link"]["frames_bad"] == 0 and v["link"]["command_timeouts"] == 0
    assert _no_critical_events(path1_nominal)
    rec = path1_nominal.vehicles[0].record
    # the whole 40 s path was flown and recorded at the control rate
    assert rec.t_s[0] == pytest.approx(0.0) and rec.t_s[-1] >= 40.0 - 0.021
    assert np.allclose(np.diff(rec.t_s), 0.02, atol=1e-9)
    # the estimate the controller flew on stayed close to the truth
    est_err = np.linalg.norm(rec.estimate_position_m - rec.truth[:, 0:3], axis=1)
    assert np.max(est_err[rec.t_s >= 3.0]) < 0.01
    # every sample's reference attitude is path 1's heading-only attitude (ψ_d = 0), to the bit
    # (the runner converts a constant heading once)
    heading_q = quat.from_euler(0.0, 0.0, 0.0)
    assert rec.ref_quaternion.tobytes() == np.tile(heading_q, (len(rec.t_s), 1)).tobytes()


@pytest.mark.parametrize("condition", ["plus30", "minus30"])
def test_path1_with_30_percent_model_error(path1, condition):
    j = fly_in_process(path1, condition).to_json()
    rm = j["vehicles"]["1"]["rmse_after_capture"]
    assert rm["x_m"] <= 0.05 and rm["y_m"] <= 0.05 and rm["z_m"] <= 0.05, (condition, rm)
    assert j["caught_s"] is not None


def test_path1_disturbed_recovers_from_every_pulse(path1):
    result = fly_in_process(path1, "disturbed")
    v = result.to_json()["vehicles"]["1"]
    rec = v["disturbance_recovery"]
    pulses = path1.condition("disturbed").force_pulses
    assert [r["axis"] for r in rec] == [p.axis for p in pulses] == ["z", "x", "y"]
    t0 = result.vehicles[0].path_t0_s
    for r, p in zip(rec, pulses):
        assert r["start_s"] == pytest.approx(p.start_s - t0)          # plant time → path time
        assert r["peak_error_m"] >= 0.05                              # the pulse did push it off
        assert r["recovery_s"] is not None and r["recovery_s"] <= 1.5, rec


def test_same_seed_same_numbers_other_seed_other_numbers(path1, path1_nominal):
    again = fly_in_process(path1, "nominal")
    a, b = path1_nominal.to_json(), again.to_json()
    assert _numbers(a) == _numbers(b)
    np.testing.assert_array_equal(path1_nominal.vehicles[0].record.truth, again.vehicles[0].record.truth)
    other = fly_in_process(path1, "nominal", seed=2).to_json()
    assert other["vehicles"]["1"]["rmse"] != a["vehicles"]["1"]["rmse"]


# ------------------------------------------------------------------ attitude

@pytest.fixture(scope="module")
def attitude():
    return load_scenario("hinf-quat-attitude")


@pytest.fixture(scope="module")
def attitude_nominal(attitude):
    return fly_in_process(attitude, "nominal")


def _attitude_checks(result):
    rec = result.vehicles[0].record
    err = metrics.attitude_error_norm(rec)
    caught = metrics.caught_time_s(rec, "attitude")
    assert caught is not None and caught <= 2.0
    # With the quoted yaw gains (K_q3 = 0.095, K_ω3 = 0.025, J_z = 8.8e-3) the linearised
    # yaw loop has ω_n = √(K_q3 / 2J_z) = 2.3 rad/s and ζ = K_ω3 / (2 J_z ω_n) = 0.61, i.e.
    # ~9 % overshoot of the initial q̃3 = 0.27: |q̃| passes below 0.01 near 1.1 s, swings
    # back to ~0.025 and settles for good a little after 2 s.
    assert np.max(err[rec.t_s >= caught]) < 0.04
    assert np.all(err[rec.t_s >= 2.5] < 0.01)
    # the short way: the error never grows beyond where it started
    assert np.max(err) <= err[0] + 0.01
    return rec, err


def test_attitude_is_stabilised_within_two_seconds(attitude_nominal):
    result = attitude_nominal
    rec, err = _attitude_checks(result)
    assert err[0] > 0.3                      # it did start tilted (20°, −15°, 30°)
    assert result.to_json()["caught_s"] == metrics.caught_time_s(rec, "attitude")


def test_attitude_from_the_other_hemisphere_takes_the_short_way(attitude, attitude_nominal, tmp_path):
    """The same tilted attitude written as −q (q0 < 0): the controller must not turn the
    vehicle all the way round. The run is the mirror of the +q one."""
    text = (SCENARIO_DIR / "hinf-quat-attitude.toml").read_text()
    q = np.array(attitude.vehicles[0].quaternion)
    new_text, n = re.subn(r"^quaternion = \[.*\]$",
                          "quaternion = [" + ", ".join(repr(float(-c)) for c in q) + "]", text, flags=re.M)
    assert n == 1
    path = tmp_path / "attitude-minus-q.toml"
    path.write_text(new_text)
    sc = load_scenario(str(path))
    assert sc.vehicles[0].quaternion[0] < -0.9
    neg = fly_in_process(sc, "nominal")
    rec, err = _attitude_checks(neg)
    assert rec.truth[0, 6] < 0.0            # the plant really started in the q0 < 0 hemisphere
    pos = attitude_nominal.vehicles[0].record
    np.testing.assert_allclose(err, metrics.attitude_error_norm(pos), atol=1e-6)
    np.testing.assert_allclose(rec.truth[:, 0:6], pos.truth[:, 0:6], atol=1e-6)
    np.testing.assert_allclose(rec.truth[:, 10:13], pos.truth[:, 10:13], atol=1e-6)


# ------------------------------------------------------------------ experiment: ground start and landing

def test_experiment_takes_off_flies_and_lands_with_motors_stopped():
    sc = load_scenario("exp-circle")
    assert sc.vehicles[0].start == "ground"
    result = fly_in_process(sc, "nominal")
    v = result.vehicles[0]
    texts = [e.text for e in v.events]
    assert any(t.startswith("motors running") for t in texts)          # onboard started the motors
    assert any(t.startswith("landed") and "motors stopped" in t for t in texts), texts
    assert _no_critical_events(result)
    rec = v.record
    z = rec.truth[:, 2]
    assert z[0] < 0.02 and z.max() > 1.4                              # took off to the 1.5 m hover
    assert z[-1] < 0.08                                               # and came back down
    j = result.to_json()["vehicles"]["1"]
    assert j["rmse_after_capture"]["x_m"] <= 0.05 and j["rmse_after_capture"]["y_m"] <= 0.05
    # the flight ended at the landing, not at the end of the allotted time
    assert rec.t_s[-1] < sc.duration_s - 1.0


def test_mocap_outage_descends_level_and_lands_with_the_reason_said(tmp_path):
    """The Vicon stream stops at 10 s of a hover: the onboard failsafe says so within the
    timeout, descends level on the barometric climb rate and stops the motors on the floor."""
    import re as _re
    from sim_vehicle.experiments.scenario import SCENARIO_DIR, load_scenario as _load
    text = (SCENARIO_DIR / "exp-hover.toml").read_text()
    text = _re.sub(r"^capture_s = .*$", "capture_s = 3.0\nduration_s = 30.0", text, flags=_re.M)
    text += "\n[sensors.mocap]\noutage_start_s = 10.0\n"
    path = tmp_path / "hover-outage.toml"
    path.write_text(text)
    scenario = _load(str(path))
    assert scenario.mocap.outage_start_s == 10.0
    result = fly_in_process(scenario, "nominal")
    v = result.vehicles[0]
    texts = [e.text for e in v.events]
    lost = [e for e in v.events if "mocap lost" in e.text]
    assert lost and lost[0].severity == "critical", texts
    # The last frame is the one captured at 9.98 s, arriving 5 ms later: declared after the
    # 0.25 s timeout counted from it, and by the next control tick.
    last_arrival = 9.98 + scenario.mocap.latency_s
    assert last_arrival + 0.25 < lost[0].t_s <= last_arrival + 0.25 + 0.02 + 1e-6, lost[0].t_s
    assert any("landed after mocap loss" in t for t in texts), texts
    # It came down: the record stops at the outage (no position any more), the truth plant
    # tells the rest through the firmware counters.
    rec = v.record
    assert rec.t_s[-1] < 10.0
