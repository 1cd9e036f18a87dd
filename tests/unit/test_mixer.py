"""Mixer signs, round trip and saturation priority (onboard.model.mixer)."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.model import quaternion as quat
from onboard.model.airframe import load_airframe
from onboard.model.mixer import (SAT_ROLL_PITCH, SAT_THRUST, SAT_YAW, Mixer, mix, mix_with_status,
                                 mixer_for, mixer_forward)
from sim_vehicle.vehicle.plant import Plant, initial_state

BACK, RIGHT, FRONT, LEFT = 0, 1, 2, 3      # rotors 1..4 of hummingbird.toml


@pytest.fixture(scope="module")
def af():
    return load_airframe()


def weight(af):
    return af.mass_kg * af.gravity_m_s2


def test_layout_is_the_thesis_plus(af):
    np.testing.assert_allclose(af.rotor_position_m, [[-0.17, 0], [0, -0.17], [0.17, 0], [0, 0.17]])
    np.testing.assert_array_equal(af.rotor_spin, [1, -1, 1, -1])


def test_hover(af):
    w = mix(weight(af), np.zeros(3), af)
    np.testing.assert_allclose(w, af.hover_rotor_speed_rad_s, rtol=1e-12)


def test_positive_roll_raises_the_left_side(af):
    w = mix(weight(af), [0.02, 0.0, 0.0], af)
    h = af.hover_rotor_speed_rad_s
    assert w[LEFT] > h > w[RIGHT]
    assert w[FRONT] == pytest.approx(h, rel=1e-12) and w[BACK] == pytest.approx(h, rel=1e-12)


def test_positive_pitch_speeds_the_back_rotor(af):
    # τy > 0 about +y (y left): nose down, so the back rotor must push harder.
    w = mix(weight(af), [0.0, 0.02, 0.0], af)
    h = af.hover_rotor_speed_rad_s
    assert w[BACK] > h > w[FRONT]
    assert w[LEFT] == pytest.approx(h, rel=1e-12) and w[RIGHT] == pytest.approx(h, rel=1e-12)


def test_positive_yaw_speeds_the_clockwise_rotors(af):
    w = mix(weight(af), [0.0, 0.0, 0.01], af)
    h = af.hover_rotor_speed_rad_s
    assert w[RIGHT] > h and w[LEFT] > h and w[FRONT] < h and w[BACK] < h
    assert all(af.rotor_spin[i] == -1 for i in (RIGHT, LEFT))


@pytest.mark.parametrize("axis, torque", [(0, 0.01), (1, 0.01), (2, 0.01), (0, -0.01), (2, -0.01)])
def test_torque_sign_in_the_plant(af, axis, torque):
    """Mixed torque → plant: the angular velocity about that axis follows its sign."""
    tau = np.zeros(3)
    tau[axis] = torque
    cmd = mix(weight(af), tau, af)
    plant = Plant(af, initial_state(af, position_m=(0, 0, 10), rotors="hover"), ground_z_m=None)
    plant.advance(300, cmd)
    om = plant.x[10:13]
    assert np.sign(om[axis]) == np.sign(torque)
    assert abs(om[axis]) > 10 * max(abs(om[j]) for j in range(3) if j != axis)


def test_positive_yaw_turns_the_nose_left(af):
    cmd = mix(weight(af), [0.0, 0.0, 0.02], af)
    plant = Plant(af, initial_state(af, position_m=(0, 0, 10), rotors="hover"), ground_z_m=None)
    plant.advance(500, cmd)
    yaw = quat.to_euler(plant.x[6:10])[2]
    assert yaw > 0.01                                   # counter-clockwise from above
    nose_world = quat.rotate(plant.x[6:10], np.array([1.0, 0.0, 0.0]))
    assert nose_world[1] > 0.0                          # the nose points to +y (left)


def test_positive_roll_tilts_the_left_side_up(af):
    cmd = mix(weight(af), [0.02, 0.0, 0.0], af)
    plant = Plant(af, initial_state(af, position_m=(0, 0, 10), rotors="hover"), ground_z_m=None)
    plant.advance(300, cmd)
    left_arm = quat.rotate(plant.x[6:10], np.array([0.0, 1.0, 0.0]))
    assert left_arm[2] > 0.01


def test_round_trip_is_exact_when_not_saturated(af):
    rng = np.random.default_rng(5)
    for _ in range(200):
        thrust = rng.uniform(2.0, 10.0)
        tau = rng.uniform(-1, 1, 3) * np.array([0.1, 0.1, 0.02])
        w, status = mix_with_status(thrust, tau, af)
        assert status == 0
        f, t = mixer_forward(w, af)
        assert f == pytest.approx(thrust, rel=1e-12)
        np.testing.assert_allclose(t, tau, rtol=1e-9, atol=1e-14)


def test_forward_matches_the_allocation_matrix(af):
    w = np.array([400.0, 450.0, 500.0, 550.0])
    f, t = mixer_forward(w, af)
    wrench = af.allocation_matrix() @ (w * w)
    assert f == wrench[0]
    np.testing.assert_array_equal(t, wrench[1:])


def _within_limits(af, w):
    lo, hi = af.rotor_speed_min_rad_s, af.rotor_speed_max_rad_s
    return np.all(w >= lo * (1 - 1e-12)) and np.all(w <= hi * (1 + 1e-12))


def test_yaw_is_given_up_first(af):
    tau = np.array([0.05, -0.03, 2.0])                  # yaw far beyond authority
    w, status = mix_with_status(weight(af), tau, af)
    assert status == SAT_YAW
    assert _within_limits(af, w)
    f, t = mixer_forward(w, af)
    assert f == pytest.approx(weight(af), rel=1e-9)     # thrust kept
    np.testing.assert_allclose(t[:2], tau[:2], rtol=1e-9)   # roll, pitch kept
    assert 0.0 < t[2] < tau[2]                          # yaw reduced, same sign
    # ... as much yaw as fits: some rotor is at a limit.
    lo, hi = af.rotor_speed_min_rad_s, af.rotor_speed_max_rad_s
    assert np.isclose(w, lo, rtol=1e-9).any() or np.isclose(w, hi, rtol=1e-9).any()


def test_thrust_is_shifted_to_keep_roll_pitch(af):
    tau = np.array([0.3, 0.0, 0.01])
    w, status = mix_with_status(25.0, tau, af)          # more than max thrust (≈18 N)
    assert status & SAT_THRUST and not status & SAT_ROLL_PITCH
    assert _within_limits(af, w)
    f, t = mixer_forward(w, af)
    assert f < af.max_thrust_n
    np.testing.assert_allclose(t[:2], tau[:2], rtol=1e-9)
    assert w[LEFT] == pytest.approx(af.rotor_speed_max_rad_s, rel=1e-12)


def test_low_thrust_is_raised_to_keep_roll_pitch(af):
    tau = np.array([0.0, -0.05, 0.0])
    w, status = mix_with_status(0.0, tau, af)
    assert status == SAT_THRUST
    f, t = mixer_forward(w, af)
    assert f > 0.0
    np.testing.assert_allclose(t, tau, rtol=1e-9, atol=1e-12)
    assert w[BACK] == pytest.approx(af.rotor_speed_min_rad_s, rel=1e-12)


def test_roll_pitch_scaled_only_when_wider_than_the_rotor_range(af):
    tau = np.array([5.0, 1.0, 0.0])                      # > l k_f (Ω_max² − Ω_min²)
    w, status = mix_with_status(weight(af), tau, af)
    assert status & SAT_ROLL_PITCH
    assert _within_limits(af, w)
    f, t = mixer_forward(w, af)
    assert t[0] > 0.0 and t[1] > 0.0
    assert t[0] / t[1] == pytest.approx(5.0, rel=1e-6)  # direction of the torque kept
    assert w[LEFT] == pytest.approx(af.rotor_speed_max_rad_s, rel=1e-9)
    assert w[RIGHT] == pytest.approx(af.rotor_speed_min_rad_s, rel=1e-9)


def test_limits_always_hold(af):
    rng = np.random.default_rng(6)
    for _ in range(500):
        thrust = rng.uniform(-10, 40)
        tau = rng.normal(size=3) * rng.choice([0.01, 0.3, 5.0])
        w = mix(thrust, tau, af)
        assert _within_limits(af, w), (thrust, tau, w)


def test_non_finite_is_refused(af):
    with pytest.raises(ValueError):
        mix(float("nan"), np.zeros(3), af)
    with pytest.raises(ValueError):
        mix(5.0, [0.0, np.inf, 0.0], af)


def test_inverse_is_cached_per_airframe(af):
    assert mixer_for(af) is mixer_for(af)
    heavy = af.scaled(1.3, 1.3)
    assert mixer_for(heavy) is not mixer_for(af)
    m = mixer_for(af)
    np.testing.assert_allclose(m.allocation_inv @ af.allocation_matrix(), np.eye(4), atol=1e-12)
    out = np.empty(4)
    assert m.mix(weight(af), np.zeros(3), out=out) is out


def test_mixer_refuses_a_singular_layout(af):
    import dataclasses
    bad = dataclasses.replace(af, rotor_spin=np.array([1, 1, -1, -1]))   # yaw row ∝ pitch row
    with pytest.raises(ValueError):
        Mixer(bad)
