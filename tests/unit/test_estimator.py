"""Mocap + IMU state estimator (onboard/estimation/estimator.py).

The inputs are synthesised from known motions (constant velocity, constant acceleration,
constant body rates), so every expected value comes from kinematics: p = p0 + v t + ½ a t²,
specific force f_b = R_qᵀ (a + g e_z), attitude q(t) = q0 ⊗ exp(½ ω t). The Kalman gain is
checked against the steady state of the Riccati recursion written out with full matrices.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.estimation.estimator import EstimatorSettings, StateEstimator
from onboard.model import quaternion as Q

G = 9.81
E_Z = np.array([0.0, 0.0, 1.0])
IMU_DT = 0.01        # 100 Hz
MOCAP_DT = 0.02      # 50 Hz


def specific_force(q, accel_world):
    """What an ideal accelerometer reads: f_b = R_qᵀ (a + g e_z)."""
    return Q.rotation_matrix(np.asarray(q, float)).T @ (np.asarray(accel_world, float) + G * E_Z)


def axis_angle_matrix(axis, angle):
    """Rodrigues' formula, independent of the quaternion module."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def rot_x(a):
    return axis_angle_matrix([1, 0, 0], a)


def fly(est, p_of_t, a_of_t, q, t_end, *, t0=0.0, noise_p=0.0, noise_a=0.0, seed=0,
        omega=(0.0, 0.0, 0.0), on_control=None, accel_seen=None):
    """Feed IMU at 100 Hz and mocap at 50 Hz; call on_control(t) at 50 Hz control instants
    placed 5 ms after each mocap frame (between the IMU samples)."""
    rng = np.random.default_rng(seed)
    n = int(round((t_end - t0) / IMU_DT))
    for k in range(n + 1):
        t = t0 + k * IMU_DT
        a = a_of_t(t) if accel_seen is None else accel_seen(t)
        f = specific_force(q, a) + noise_a * rng.standard_normal(3)
        est.on_imu(t, omega, f)
        if k % 2 == 0:
            est.on_mocap(t, p_of_t(t) + noise_p * rng.standard_normal(3), q)
            if on_control is not None:
                on_control(t + 0.005)


# ------------------------------------------------------------------ initialisation

def test_not_initialised_until_both_imu_and_mocap_arrived():
    est = StateEstimator()
    assert not est.initialised and est.estimate(0.0) is None
    assert est.mocap_age_s(5.0) == math.inf and est.imu_age_s(5.0) == math.inf
    est.on_imu(0.10, [0, 0, 0], [0, 0, G])
    assert not est.initialised and est.estimate(0.11) is None
    assert est.imu_age_s(0.35) == pytest.approx(0.25)
    assert est.mocap_age_s(0.35) == math.inf

    est2 = StateEstimator()
    est2.on_mocap(0.2, [1, 2, 3], [1, 0, 0, 0])
    assert not est2.initialised and est2.estimate(0.21) is None

    est.on_mocap(0.12, [1.0, -2.0, 0.5], [1, 0, 0, 0])
    assert est.initialised
    s = est.estimate(0.12)
    np.testing.assert_allclose(s.position_m, [1.0, -2.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(s.velocity_m_s, 0.0, atol=1e-12)
    assert s.t_s == 0.12


def test_ages_count_from_the_last_sample_of_each_input():
    est = StateEstimator()
    est.on_imu(1.00, [0, 0, 0], [0, 0, G])
    est.on_mocap(1.02, [0, 0, 1], [1, 0, 0, 0])
    est.on_imu(1.05, [0, 0, 0], [0, 0, G])
    assert est.mocap_age_s(1.30) == pytest.approx(0.28)
    assert est.imu_age_s(1.30) == pytest.approx(0.25)
    assert est.mocap_frames == 1 and est.imu_samples == 2
    est.reset()
    assert not est.initialised and est.mocap_age_s(2.0) == math.inf


def test_rotor_speeds_and_gyro_are_passed_through():
    est = StateEstimator()
    est.on_mocap(0.0, [0, 0, 1], [1, 0, 0, 0])
    est.on_imu(0.0, [0.1, -0.2, 0.3], [0, 0, G], rotor_speed_rad_s=[400, 401, 402, 403])
    s = est.estimate(0.0)
    np.testing.assert_allclose(s.angular_velocity_rad_s, [0.1, -0.2, 0.3])
    np.testing.assert_allclose(s.rotor_speed_rad_s, [400, 401, 402, 403])


# ------------------------------------------------------------------ translation

def test_converges_to_a_constant_velocity_track_from_noisy_mocap():
    """Vicon σ = 0.5 mm (the SITL's default) at 50 Hz, accelerometer σ = 0.05 m/s² at
    100 Hz. Differencing two frames would give a velocity error of σ√2/0.02 s = 35 mm/s;
    the filter must do far better than that, without bias."""
    sigma = 0.0005
    p0, v = np.array([0.3, -1.0, 1.2]), np.array([0.5, -0.3, 0.2])
    q = Q.from_euler(0.05, -0.04, 0.7)
    est = StateEstimator()
    verr, perr = [], []

    def control(t):
        s = est.estimate(t)
        if t > 2.0:
            verr.append(s.velocity_m_s - v)
            perr.append(s.position_m - (p0 + v * t))

    fly(est, lambda t: p0 + v * t, lambda t: np.zeros(3), q, 8.0, noise_p=sigma, noise_a=0.05,
        seed=11, on_control=control)
    verr, perr = np.array(verr), np.array(perr)
    finite_difference_rms = sigma * math.sqrt(2.0) / MOCAP_DT
    v_rms = np.sqrt(np.mean(verr ** 2, axis=0))
    assert np.all(v_rms < 0.5 * finite_difference_rms), v_rms
    assert np.all(np.abs(verr.mean(axis=0)) < 0.005)
    # position is smoothed, not just the last frame: error below the Vicon σ
    assert np.all(np.sqrt(np.mean(perr ** 2, axis=0)) < sigma)


def test_noise_free_constant_velocity_is_tracked_exactly():
    p0, v = np.array([0.0, 0.5, 1.0]), np.array([1.0, 0.0, -0.4])
    est = StateEstimator()
    fly(est, lambda t: p0 + v * t, lambda t: np.zeros(3), np.array([1.0, 0, 0, 0]), 4.0)
    s = est.estimate(4.005)
    np.testing.assert_allclose(s.velocity_m_s, v, atol=1e-4)
    np.testing.assert_allclose(s.position_m, p0 + v * 4.005, atol=1e-5)


@pytest.mark.parametrize("euler", [(0.0, 0.0, 0.0), (0.3, -0.2, 2.0)])
def test_accelerating_vehicle_is_tracked_without_lag_using_the_accelerometer(euler):
    """Constant world acceleration, read by the accelerometer in a tilted, yawed body.
    With a = R_q f_b − g e_z in the prediction the filter has no lag; a filter that saw
    no acceleration (the accelerometer reading only gravity) lags by a few cm/s."""
    q = Q.from_euler(*euler)
    a = np.array([1.0, -0.6, 0.5])
    p = lambda t: np.array([0.0, 0.0, 1.0]) + 0.5 * a * t * t

    def final_error(accel_seen):
        est = StateEstimator()
        errs = []

        def control(t):
            s = est.estimate(t)
            if t > 3.0:
                errs.append(s.velocity_m_s - a * t)

        fly(est, p, lambda t: a, q, 4.0, on_control=control, accel_seen=accel_seen)
        s = est.estimate(4.008)           # after the last control instant (4.005 s)
        return np.array(errs), s.position_m - p(4.008)

    verr, perr = final_error(None)
    assert np.max(np.abs(verr)) < 1e-3
    assert np.max(np.abs(perr)) < 1e-4
    lag, _ = final_error(lambda t: np.zeros(3))
    # the test can tell: without the accelerometer the error is biased against the motion
    assert np.all(np.abs(lag.mean(axis=0)) > 0.01 * np.abs(a))
    assert np.all(np.sign(lag.mean(axis=0)) == -np.sign(a))


def test_tilted_hover_is_not_mistaken_for_acceleration():
    """Rolled 30°, pitched −20°, hovering: f_b is gravity seen in the body frame. Only the
    rotation by the attitude (and subtracting g) makes that zero acceleration."""
    q = Q.from_euler(math.radians(30), math.radians(-20), 1.0)
    est = StateEstimator()
    p0 = np.array([1.0, 2.0, 1.5])
    fly(est, lambda t: p0, lambda t: np.zeros(3), q, 1.0)
    # predict 15 ms past the last mocap frame: nothing may move
    s = est.estimate(1.015)
    np.testing.assert_allclose(s.velocity_m_s, 0.0, atol=1e-9)
    np.testing.assert_allclose(s.position_m, p0, atol=1e-9)


def test_first_imu_sample_before_the_first_mocap_frame_is_rotated_by_the_mocap_attitude():
    """At start-up the IMU sample usually arrives before the first Vicon frame. Its
    acceleration must be taken with the attitude Vicon then gives, not with the identity."""
    q = Q.from_euler(math.radians(25), math.radians(10), 0.0)
    est = StateEstimator()
    p0 = np.array([0.0, 0.0, 2.0])
    est.on_imu(0.000, [0, 0, 0], specific_force(q, np.zeros(3)))
    est.on_mocap(0.002, p0, q)
    s = est.estimate(0.009)            # before the next IMU sample
    np.testing.assert_allclose(s.velocity_m_s, 0.0, atol=1e-9)
    np.testing.assert_allclose(s.position_m, p0, atol=1e-9)


def test_between_frames_the_prediction_uses_the_last_acceleration():
    """After a mocap frame at t0 with the state (p, v) the estimate at t0 + τ is the
    kinematic prediction p + v τ + ½ a τ², v + a τ (no new measurement in between)."""
    est = StateEstimator()
    a = np.array([0.0, 2.0, -1.0])
    v = np.array([0.4, 0.0, 0.0])
    p = lambda t: v * t + 0.5 * a * t * t
    fly(est, p, lambda t: a, np.array([1.0, 0, 0, 0]), 3.0)
    s0 = est.estimate(3.0)
    tau = 0.008
    s1 = est.estimate(3.0 + tau)
    np.testing.assert_allclose(s1.position_m, s0.position_m + s0.velocity_m_s * tau + 0.5 * a * tau ** 2, atol=1e-12)
    np.testing.assert_allclose(s1.velocity_m_s, s0.velocity_m_s + a * tau, atol=1e-12)


def test_prediction_on_stale_inputs_is_capped():
    """With no input for a second, the state is predicted at most max_prediction_s."""
    est = StateEstimator(EstimatorSettings(max_prediction_s=0.1))
    v = np.array([1.0, 0.0, 0.0])
    fly(est, lambda t: v * t, lambda t: np.zeros(3), np.array([1.0, 0, 0, 0]), 2.0)
    s0 = est.estimate(2.0)
    s1 = est.estimate(3.0)
    np.testing.assert_allclose(s1.position_m - s0.position_m, s0.velocity_m_s * 0.1, atol=1e-9)


def _steady_state_gain(dt, accel_noise, meas_noise):
    F = np.array([[1.0, dt], [0.0, 1.0]])
    qa = accel_noise ** 2
    Qd = qa * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])
    H = np.array([[1.0, 0.0]])
    P = np.eye(2)
    for _ in range(5000):
        Pm = F @ P @ F.T + Qd
        K = Pm @ H.T / (H @ Pm @ H.T + meas_noise ** 2)
        P = (np.eye(2) - K @ H) @ Pm
    return K[:, 0]


@pytest.mark.parametrize("sigma", [0.002, 0.0005])
def test_kalman_gain_is_the_steady_state_of_the_riccati_recursion(sigma):
    """A 1 cm step in the measured position after convergence moves the estimate by
    k0 · 1 cm and the velocity by k1 · 1 cm, with k the steady-state Kalman gain of the
    white-acceleration model at the 50 Hz frame period (full-matrix Riccati recursion)."""
    settings = EstimatorSettings(accel_noise_m_s2=0.5, mocap_position_noise_m=sigma)
    est = StateEstimator(settings)
    zero = lambda t: np.zeros(3)
    calls = []
    fly(est, zero, zero, np.array([1.0, 0, 0, 0]), 6.0,
        on_control=lambda t: calls.append(est.estimate(t)))       # splitting the prediction is exact
    t = 6.02
    est.on_imu(t - 0.01, [0, 0, 0], [0, 0, G])
    est.on_imu(t, [0, 0, 0], [0, 0, G])
    delta = np.array([0.01, -0.02, 0.005])
    est.on_mocap(t, delta, [1, 0, 0, 0])
    s = est.estimate(t)
    k0, k1 = _steady_state_gain(MOCAP_DT, 0.5, sigma)
    np.testing.assert_allclose(s.position_m, k0 * delta, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(s.velocity_m_s, k1 * delta, rtol=1e-6, atol=1e-12)
    assert 0.0 < k0 < 1.0 and k1 > 0.0


# ------------------------------------------------------------------ attitude

@pytest.mark.parametrize("q0_euler, omega", [
    ((0.0, 0.0, 0.0), (0.0, 0.0, 2.0)),
    ((0.3, -0.2, 1.0), (1.5, -0.7, 0.4)),
    ((-0.5, 0.4, -2.5), (-3.0, 2.0, 5.0)),
])
def test_attitude_is_propagated_by_the_gyro_between_mocap_frames(q0_euler, omega):
    """Body rates ω held for τ: R(t0 + τ) = R(t0) · Rot(ω/|ω|, |ω| τ) (body-frame rates
    multiply on the right), compared at several instants before the next frame."""
    q0 = Q.from_euler(*q0_euler)
    R0 = Q.rotation_matrix(q0)
    w = np.array(omega)
    est = StateEstimator()
    est.on_mocap(1.0, [0, 0, 1], q0)
    est.on_imu(1.0, w, [0, 0, G])
    for tau in (0.004, 0.01, 0.017):
        s = est.estimate(1.0 + tau)
        expected = R0 @ axis_angle_matrix(w, np.linalg.norm(w) * tau)
        np.testing.assert_allclose(Q.rotation_matrix(s.quaternion), expected, atol=1e-10)
        assert np.linalg.norm(s.quaternion) == pytest.approx(1.0, abs=1e-12)
    # an IMU sample in between keeps integrating from where the estimate was
    est.on_imu(1.02, w, [0, 0, G])
    s = est.estimate(1.03)
    np.testing.assert_allclose(Q.rotation_matrix(s.quaternion), R0 @ axis_angle_matrix(w, np.linalg.norm(w) * 0.03),
                               atol=1e-10)


def test_a_new_mocap_frame_replaces_the_propagated_attitude():
    est = StateEstimator()
    est.on_mocap(0.0, [0, 0, 1], [1, 0, 0, 0])
    est.on_imu(0.0, [0.0, 0.0, 1.0], [0, 0, G])        # yawing at 1 rad/s
    q_meas = Q.from_euler(0.1, 0.0, 0.0)
    est.on_mocap(0.02, [0, 0, 1], q_meas)
    s = est.estimate(0.02)
    np.testing.assert_allclose(Q.rotation_matrix(s.quaternion), rot_x(0.1), atol=1e-12)


def test_attitude_without_rotation_is_the_mocap_attitude():
    q = Q.from_euler(0.2, 0.1, -0.3)
    est = StateEstimator()
    est.on_mocap(0.0, [0, 0, 1], q)
    est.on_imu(0.0, [0, 0, 0], [0, 0, G])
    np.testing.assert_allclose(est.estimate(0.015).quaternion, q, atol=1e-15)


def test_q_and_minus_q_keep_the_hemisphere_continuous():
    est = StateEstimator()
    q = Q.from_euler(0.2, -0.1, 0.5)
    est.on_mocap(0.0, [0, 0, 1], q)
    est.on_imu(0.0, [0, 0, 0], [0, 0, G])
    est.on_mocap(0.02, [0, 0, 1], -q)           # the same attitude, other sign
    out = est.estimate(0.02).quaternion
    np.testing.assert_allclose(out, q, atol=1e-12)


def test_hemisphere_stays_continuous_through_a_half_turn():
    """Rolling from 150° to 210° at 2 rad/s. A Vicon reader reports q0 ≥ 0, so its
    quaternion jumps sign at 180°; the estimate must not, and must stay the right rotation."""
    rate = 2.0
    est = StateEstimator()
    prev = None
    t = 0.0
    angle0 = math.radians(150)
    while angle0 + rate * t < math.radians(210):
        angle = angle0 + rate * t
        q_meas = Q.from_rotation_matrix(rot_x(angle))        # canonical: q0 >= 0
        est.on_imu(t, [rate, 0, 0], [0, 0, G])
        if round(t / IMU_DT) % 2 == 0:
            est.on_mocap(t, [0, 0, 1], q_meas)
        s = est.estimate(t + 0.005)
        np.testing.assert_allclose(Q.rotation_matrix(s.quaternion), rot_x(angle + rate * 0.005), atol=1e-9)
        if prev is not None:
            assert np.dot(prev, s.quaternion) > 0.99
        prev = s.quaternion
        t = round(t + IMU_DT, 10)
    assert prev[0] < 0.0        # it went past 180° on the continuous branch
