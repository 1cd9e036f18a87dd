"""Flight metrics (sim_vehicle/experiments/metrics.py) on synthetic records with known answers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim_vehicle.experiments import metrics as M
from sim_vehicle.experiments.metrics import FlightRecord, FlightRecordBuilder

DT = 0.02


@dataclasses.dataclass
class Pulse:
    axis: str
    magnitude_n: float
    start_s: float
    duration_s: float


def record(t, pos_err=None, q_truth=None, q_ref=None, ref_pos=None):
    """A record whose reference is `ref_pos` (default a moving point) and whose truth is
    the reference minus `pos_err` (so that the error p_d − p is exactly `pos_err`)."""
    n = len(t)
    ref_pos = np.column_stack([np.sin(t), np.cos(t), 1.0 + 0.1 * t]) if ref_pos is None else ref_pos
    pos_err = np.zeros((n, 3)) if pos_err is None else pos_err
    truth = np.zeros((n, 17))
    truth[:, 0:3] = ref_pos - pos_err
    q_ref = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) if q_ref is None else q_ref
    truth[:, 6:10] = q_ref if q_truth is None else q_truth
    return FlightRecord(t_s=np.asarray(t, float), truth=truth, ref_position_m=ref_pos,
                        ref_quaternion=q_ref, thrust_n=np.full(n, 4.9), torque_body_nm=np.zeros((n, 3)))


def grid(t_end, dt=DT):
    n = int(round(t_end / dt))
    return np.arange(n + 1) * dt


def yaw_quat(angle):
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


# ------------------------------------------------------------------ RMSE and maxima

def test_rmse_max_and_after_capture_on_known_errors():
    t = np.arange(10) * 1.0                          # 0..9 s, capture at 4 s: 6 samples after
    e = np.zeros((10, 3))
    e[:, 0] = 0.1                                    # constant 0.1 m
    e[:, 1] = np.where(np.arange(10) % 2 == 0, 0.2, -0.2)     # ±0.2 m
    e[:, 2] = np.where(t < 4.0, 1.0, 0.0)            # 1 m before capture, 0 after
    e[9, 2] = -0.3                                   # one late spike
    s = M.summary(record(t, e), capture_s=4.0)
    assert s["rmse"]["x_m"] == pytest.approx(0.1)
    assert s["rmse"]["y_m"] == pytest.approx(0.2)
    assert s["rmse"]["z_m"] == pytest.approx(math.sqrt((4 * 1.0 + 0.09) / 10))
    assert s["rmse_after_capture"]["x_m"] == pytest.approx(0.1)
    assert s["rmse_after_capture"]["z_m"] == pytest.approx(math.sqrt(0.09 / 6))
    assert s["max_abs_error_after_capture"]["y_m"] == pytest.approx(0.2)
    assert s["max_abs_error_after_capture"]["z_m"] == pytest.approx(0.3)
    for k in ("q0", "q1", "q2", "q3"):
        assert s["rmse"][k] == 0.0 and s["max_abs_error_after_capture"][k] == 0.0
    assert set(s) == {"rmse", "rmse_after_capture", "max_abs_error_after_capture"}
    assert all(set(v) == set(M.ERROR_KEYS) for v in s.values())


def test_error_sign_is_reference_minus_truth():
    t = grid(1.0)
    e = np.tile([0.1, -0.2, 0.3], (len(t), 1))
    err = M.errors(record(t, e))
    np.testing.assert_allclose(err["x_m"], 0.1)
    np.testing.assert_allclose(err["y_m"], -0.2)
    np.testing.assert_allclose(err["z_m"], 0.3)


def test_capture_boundary_sample_counts_as_after_capture():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    e = np.zeros((4, 3))
    e[:, 0] = [5.0, 5.0, 0.4, 0.0]
    s = M.summary(record(t, e), capture_s=2.0)
    assert s["rmse_after_capture"]["x_m"] == pytest.approx(math.sqrt(0.16 / 2))
    assert s["max_abs_error_after_capture"]["x_m"] == pytest.approx(0.4)


def test_nothing_after_capture_gives_nan():
    t = grid(1.0)
    s = M.summary(record(t), capture_s=5.0)
    assert math.isnan(s["rmse_after_capture"]["x_m"]) and math.isnan(s["max_abs_error_after_capture"]["q0"])


# ------------------------------------------------------------------ quaternion hemisphere

def test_q_and_minus_q_give_zero_error():
    t = grid(2.0)
    q_ref = np.array([yaw_quat(0.3 * ti) for ti in t])
    s = M.summary(record(t, q_truth=-q_ref, q_ref=q_ref), capture_s=0.0)
    for k in ("q0", "q1", "q2", "q3"):
        assert s["rmse"][k] == pytest.approx(0.0, abs=1e-15)
    # the path runs' start: Q(0) = [−1, 0, 0, 0] against the identity
    s = M.summary(record(t, q_truth=np.tile([-1.0, 0, 0, 0], (len(t), 1))), capture_s=0.0)
    assert s["rmse"]["q0"] == 0.0
    np.testing.assert_allclose(M.attitude_error_norm(record(t, q_truth=-q_ref, q_ref=q_ref)), 0.0, atol=1e-15)


def test_quaternion_component_errors_of_a_small_rotation():
    """Truth yawed by 0.2 rad from an identity reference, stored with either sign:
    q̃ = q_d − q = [1 − cos 0.1, 0, 0, −sin 0.1]."""
    t = grid(1.0)
    n = len(t)
    q = np.tile(yaw_quat(0.2), (n, 1))
    q[::2] *= -1.0
    err = M.errors(record(t, q_truth=q))
    np.testing.assert_allclose(err["q0"], 1.0 - math.cos(0.1), atol=1e-15)
    np.testing.assert_allclose(err["q1"], 0.0, atol=1e-15)
    np.testing.assert_allclose(err["q3"], -math.sin(0.1), atol=1e-15)
    np.testing.assert_allclose(M.attitude_error_norm(record(t, q_truth=q)), math.sin(0.1), atol=1e-15)


# ------------------------------------------------------------------ caught time

def test_caught_time_is_the_first_sample_below_5_cm():
    t = grid(15.0, dt=0.5)                           # 0, 0.5, ..., 15
    e = np.zeros((len(t), 3))
    # |p̃| = 0.5 − 0.04 t along a 3-4-5 direction: 0.06 at 11 s, 0.04 at 11.5 s
    mag = 0.5 - 0.04 * t
    e[:, 0], e[:, 1] = 0.6 * mag, 0.8 * mag
    assert M.caught_time_s(record(t, e), "path") == 11.5
    e2 = e.copy()
    e2[:, 2] = 0.049                                 # a constant z offset alone is below 5 cm
    assert M.caught_time_s(record(t, np.column_stack([np.zeros(len(t)), np.zeros(len(t)), e2[:, 2]])), "path") == 0.0
    assert M.caught_time_s(record(t, np.full((len(t), 3), 0.1)), "path") is None


def test_caught_time_of_an_attitude_run_uses_the_quaternion_error():
    """Yaw error θ(t) = 0.5 − 0.1 t rad: |vec(q̃)| = sin(θ/2) < 0.01 once θ < 2 asin(0.01)
    ≈ 0.0200003, i.e. from t = 4.8 s on the 0.1 s grid (θ(4.7) = 0.03: sin(0.015) > 0.01)."""
    t = grid(6.0, dt=0.1)
    theta = 0.5 - 0.1 * t
    q = np.array([yaw_quat(a) for a in theta])
    big_pos = np.full((len(t), 3), 3.0)              # position error is irrelevant here
    rec = record(t, big_pos, q_truth=-q)
    expected = t[np.nonzero(np.sin(np.abs(theta) / 2) < 0.01)[0][0]]
    assert expected == pytest.approx(4.8)
    assert M.caught_time_s(rec, "attitude") == pytest.approx(4.8)
    assert M.caught_time_s(rec, "path") is None


# ------------------------------------------------------------------ disturbance recovery

def _pulse_record(profile):
    """|p̃|(t) given as a function, along x."""
    t = grid(20.0)
    e = np.zeros((len(t), 3))
    e[:, 0] = [profile(ti) for ti in t]
    return record(t, e)


def test_recovery_is_the_time_until_the_error_stays_below_5_cm():
    # error ramps to 0.3 m at 10.5 s, decays linearly to 0 at 11.5 s: below 0.05 after
    # 11.5 − 0.05/0.3 = 11.333… s → first grid sample 11.34 s → recovery 1.34 s
    def prof(t):
        if t < 10.0:
            return 0.01
        if t < 10.5:
            return 0.01 + (t - 10.0) / 0.5 * 0.29
        return max(0.3 * (11.5 - t), 0.0)
    out = M.disturbance_recovery(_pulse_record(prof), [Pulse("x", 2.0, 10.0, 0.25)])
    assert len(out) == 1
    r = out[0]
    assert r["recovery_s"] == pytest.approx(1.34, abs=1e-9)
    assert r["peak_error_m"] == pytest.approx(0.3, abs=1e-9)
    assert (r["axis"], r["magnitude_n"], r["start_s"]) == ("x", 2.0, 10.0)


def test_recovery_needs_the_error_to_stay_below_for_half_a_second():
    # below at 11.0 s, back above 11.19–11.29 s, below for good from 11.30 s
    def prof(t):
        if 9.99 <= t < 10.99:
            return 0.2
        if 11.19 <= t < 11.29:
            return 0.08
        return 0.0
    r = M.disturbance_recovery(_pulse_record(prof), [Pulse("y", 2.0, 10.0, 0.25)])[0]
    assert r["recovery_s"] == pytest.approx(1.3, abs=1e-9)
    r = M.disturbance_recovery(_pulse_record(prof), [Pulse("y", 2.0, 10.0, 0.25)], hold_s=0.1)[0]
    assert r["recovery_s"] == pytest.approx(1.0, abs=1e-9)


def test_recovery_does_not_count_the_pulse_itself_and_waits_for_the_growth():
    # a small push: the error is still under 5 cm when the pulse ends (10.2 s), peaks at
    # 0.08 m at 10.6 s and is below again from 11.0 s
    def prof(t):
        if t < 10.0:
            return 0.0
        if t < 10.6:
            return 0.08 * (t - 10.0) / 0.6
        return max(0.08 - 0.08 * (t - 10.6) / 0.5, 0.0)
    r = M.disturbance_recovery(_pulse_record(prof), [Pulse("z", -1.0, 10.0, 0.2)])[0]
    # below 0.05 again after 10.6 + 0.5·(0.03/0.08) = 10.7875 s → 10.80 s on the grid
    assert r["recovery_s"] == pytest.approx(0.80, abs=1e-9)
    assert r["peak_error_m"] == pytest.approx(0.08, abs=1e-9)


def test_recovery_is_none_when_the_error_never_comes_back_and_pulses_are_independent():
    def prof(t):
        return 0.0 if t < 4.99 else (0.5 if t >= 14.99 else (0.2 if t < 5.99 else 0.0))
    out = M.disturbance_recovery(_pulse_record(prof), [Pulse("x", 1.0, 5.0, 0.2), Pulse("y", 1.0, 15.0, 0.2)])
    assert out[0]["recovery_s"] == pytest.approx(1.0, abs=1e-9)
    assert out[1]["recovery_s"] is None and out[1]["peak_error_m"] == pytest.approx(0.5)


def test_pulse_after_the_record_has_no_samples():
    r = M.disturbance_recovery(_pulse_record(lambda t: 0.0), [Pulse("x", 1.0, 50.0, 0.2)])[0]
    assert r["recovery_s"] is None and math.isnan(r["peak_error_m"])


# ------------------------------------------------------------------ records

def test_builder_freezes_samples_and_records_round_trip(tmp_path):
    b = FlightRecordBuilder()
    with pytest.raises(ValueError):
        b.build()
    x = np.arange(17, dtype=float)
    b.append(0.0, x, [1, 2, 3], [1, 0, 0, 0], 4.9, [0.1, 0.2, 0.3])
    x[0] = 99.0                                  # the builder copied the sample
    b.append(0.02, x, [1, 2, 3.1], [1, 0, 0, 0], 5.0, [0, 0, 0], estimate_position_m=[1, 2, 3])
    assert len(b) == 2
    rec = b.build()
    assert rec.truth.shape == (2, 17) and rec.truth[0, 0] == 0.0 and rec.truth[1, 0] == 99.0
    assert np.isnan(rec.estimate_position_m[0]).all() and list(rec.estimate_position_m[1]) == [1, 2, 3]
    np.testing.assert_array_equal(rec.thrust_n, [4.9, 5.0])
    path = tmp_path / "rec.npz"
    rec.save(path)
    back = FlightRecord.load(path)
    for f in dataclasses.fields(FlightRecord):
        np.testing.assert_array_equal(getattr(back, f.name), getattr(rec, f.name))


def test_builder_record_is_the_per_sample_float_copies_to_the_bit():
    # append copies arrays as they are and build() makes them float: the record holds what
    # np.array(value, dtype=float) of each value at append gave, whatever the inputs' types
    rng = np.random.default_rng(11)
    kinds = (lambda v: v, lambda v: v.astype(np.float32), lambda v: np.round(v * 10).astype(int),
             lambda v: v.tolist(), lambda v: tuple(v.tolist()))
    b, expected = FlightRecordBuilder(), []
    for i in range(200):
        values = [rng.standard_normal(k) * 10.0 ** rng.integers(-5, 5) for k in (17, 3, 4, 3, 3, 4)]
        given = [kinds[rng.integers(len(kinds))](v) for v in values]
        if i % 5 == 0:
            given[4] = None
        if i % 7 == 0:
            given[5] = None
        thrust = float(rng.standard_normal())
        b.append(i * 0.02, given[0], given[1], given[2], thrust, given[3], given[4], given[5])
        expected.append([np.full(len(v), np.nan) if g is None else np.array(g, dtype=float)
                         for v, g in zip(values, given)] + [thrust])
        for g in given:                              # the builder holds copies
            if isinstance(g, np.ndarray):
                g[...] = 0
    rec = b.build()
    names = ("truth", "ref_position_m", "ref_quaternion", "torque_body_nm", "estimate_position_m",
             "commanded_quaternion")
    for j, name in enumerate(names):
        want = np.array([e[j] for e in expected])
        assert getattr(rec, name).dtype == np.float64
        assert getattr(rec, name).tobytes() == want.tobytes(), name
    assert rec.thrust_n.tobytes() == np.array([e[6] for e in expected]).tobytes()


def test_caught_threshold_is_strict():
    """docs: caught is the first time |p̃| < 0.05 m; exactly 5 cm is not yet caught."""
    t = np.array([0.0, 1.0, 2.0])
    e = np.array([[0.05, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.0, 0.0499]])
    assert M.caught_time_s(record(t, e, ref_pos=np.zeros((3, 3))), "path") == 2.0


def test_recovery_is_counted_from_the_end_of_the_pulse_at_the_earliest():
    """A push that never moves the vehicle 5 cm: it has recovered when the push ends."""
    r = M.disturbance_recovery(_pulse_record(lambda t: 0.01), [Pulse("x", 0.5, 10.0, 0.25)])[0]
    assert r["recovery_s"] == pytest.approx(0.26, abs=1e-9)     # first 50 Hz sample after 10.25 s
    assert r["peak_error_m"] == pytest.approx(0.01)


def test_yaw_error_is_wrapped_and_reported_only_when_asked():
    from onboard.model.quaternion import from_euler
    t = grid(2.0)
    n = len(t)
    # desired ψ = 179°, flown ψ = −179°: 2° apart the short way, not 358°; tilts do not count
    q_ref = np.tile(from_euler(0.0, 0.0, math.radians(179.0)), (n, 1))
    q_truth = np.tile(from_euler(math.radians(5.0), math.radians(-3.0), math.radians(-179.0)), (n, 1))
    rec = record(t, q_truth=q_truth, q_ref=q_ref)
    e = M.yaw_error_rad(rec)
    np.testing.assert_allclose(e, math.radians(-2.0), atol=2e-3)
    assert "yaw_rad" not in M.summary(rec, 1.0)["rmse"]
    s = M.summary(rec, 1.0, yaw=True)
    assert s["rmse"]["yaw_rad"] == pytest.approx(math.radians(2.0), abs=2e-3)
    assert s["max_abs_error_after_capture"]["yaw_rad"] == pytest.approx(math.radians(2.0), abs=2e-3)
    assert M.is_euler_form("hinf-euler") and M.is_euler_form("ibs-euler") and not M.is_euler_form("ibs-quat")
