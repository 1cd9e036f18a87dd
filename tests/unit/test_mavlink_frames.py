"""Tandem (z-up world, FLU body) ↔ MAVLink (NED, FRD) conversions
(onboard.links.mavlink.frames): round trips, known cases, and rotation consistency."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.quaternion import Quaternion as MavQuaternion

from onboard.links.mavlink import frames as fr
from onboard.links.mavlink.frames import FrameError
from onboard.model import quaternion as quat

RNG = np.random.default_rng(20240611)


def random_unit_quaternions(n=200):
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def random_vectors(n=200):
    return RNG.uniform(-10.0, 10.0, size=(n, 3))


VECTOR_PAIRS = [
    (fr.position_ned_m, fr.position_from_ned_m),
    (fr.velocity_ned_m_s, fr.velocity_from_ned_m_s),
    (fr.acceleration_ned_m_s2, fr.acceleration_from_ned_m_s2),
    (fr.body_frd, fr.body_from_frd),
    (fr.angular_velocity_frd_rad_s, fr.angular_velocity_from_frd_rad_s),
]


# --- round trips --------------------------------------------------------------------------

@pytest.mark.parametrize("to_mav,from_mav", VECTOR_PAIRS)
def test_vector_round_trips(to_mav, from_mav):
    for v in random_vectors():
        np.testing.assert_array_equal(from_mav(to_mav(v)), v)
        np.testing.assert_array_equal(to_mav(from_mav(v)), v)


def test_quaternion_round_trip():
    for q in random_unit_quaternions():
        np.testing.assert_allclose(fr.quaternion_from_ned_frd(fr.quaternion_ned_frd(q)), q,
                                   atol=1e-15)
        np.testing.assert_allclose(fr.quaternion_ned_frd(fr.quaternion_from_ned_frd(q)), q,
                                   atol=1e-15)


def test_euler_round_trip_away_from_gimbal_lock():
    for _ in range(200):
        roll, yaw = RNG.uniform(-math.pi + 1e-3, math.pi - 1e-3, size=2)
        pitch = RNG.uniform(-1.5, 1.5)
        q = fr.quaternion_from_euler_ned_frd_rad(roll, pitch, yaw)
        np.testing.assert_allclose(fr.euler_ned_frd_rad(q), (roll, pitch, yaw), atol=1e-9)


def test_yaw_round_trips_and_wrap():
    for yaw in RNG.uniform(-3 * math.pi, 3 * math.pi, size=200):
        back = fr.yaw_from_ned_rad(fr.yaw_ned_rad(yaw))
        assert -math.pi <= back < math.pi
        assert math.isclose(math.remainder(back - yaw, 2 * math.pi), 0.0, abs_tol=1e-12)
        assert fr.yaw_rate_from_ned_rad_s(fr.yaw_rate_ned_rad_s(yaw)) == yaw


# --- known cases --------------------------------------------------------------------------

def test_axes():
    # world +x is north, world +y is west, world +z is up
    np.testing.assert_array_equal(fr.position_ned_m([1.0, 0.0, 0.0]), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(fr.position_ned_m([0.0, 1.0, 0.0]), [0.0, -1.0, 0.0])
    np.testing.assert_array_equal(fr.position_ned_m([0.0, 0.0, 2.5]), [0.0, 0.0, -2.5])
    # body left is FRD −y, body up is FRD −z
    np.testing.assert_array_equal(fr.body_frd([0.0, 1.0, 0.0]), [0.0, -1.0, 0.0])
    np.testing.assert_array_equal(fr.body_frd([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0])


def test_climbing_is_negative_ned_vz():
    assert fr.velocity_ned_m_s([0.0, 0.0, 1.0])[2] == -1.0
    assert fr.velocity_from_ned_m_s([0.0, 0.0, -0.5])[2] == 0.5


def test_level_nose_along_world_x_is_zero_ned_attitude():
    q = np.array([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(fr.quaternion_ned_frd(q), [1.0, 0.0, 0.0, 0.0])
    assert fr.euler_ned_frd_rad(q) == (0.0, 0.0, 0.0)
    # and the thesis' Q(0) = [−1, 0, 0, 0] is the same attitude
    np.testing.assert_allclose(fr.euler_ned_frd_rad(np.array([-1.0, 0.0, 0.0, 0.0])),
                               (0.0, 0.0, 0.0), atol=1e-15)


def test_positive_tandem_yaw_is_negative_ned_yaw():
    # 30° counter-clockwise seen from above turns the nose from north towards west
    psi = math.radians(30.0)
    q = quat.from_euler(0.0, 0.0, psi)
    roll, pitch, yaw = fr.euler_ned_frd_rad(q)
    assert math.isclose(yaw, -psi, abs_tol=1e-12)
    assert math.isclose(roll, 0.0, abs_tol=1e-12) and math.isclose(pitch, 0.0, abs_tol=1e-12)
    assert math.isclose(fr.yaw_ned_rad(psi), -psi)
    # nose along world −y (east) is NED yaw +90°
    q_east = quat.from_euler(0.0, 0.0, -math.pi / 2)
    assert math.isclose(fr.euler_ned_frd_rad(q_east)[2], math.pi / 2, abs_tol=1e-12)
    nose_ned = fr.position_ned_m(quat.rotate(q_east, np.array([1.0, 0.0, 0.0])))
    np.testing.assert_allclose(nose_ned, [0.0, 1.0, 0.0], atol=1e-15)
    # a positive Tandem yaw rate (counter-clockwise) is a negative NED / FRD yaw rate
    assert fr.yaw_rate_ned_rad_s(0.2) == -0.2
    assert fr.angular_velocity_frd_rad_s([0.0, 0.0, 0.2])[2] == -0.2


def test_right_wing_down_is_positive_mavlink_roll():
    phi = math.radians(20.0)
    q = quat.from_euler(phi, 0.0, 0.0)
    right_wing_world = quat.rotate(q, np.array([0.0, -1.0, 0.0]))     # FLU right = −y
    assert right_wing_world[2] < 0.0                                    # it went down
    roll, pitch, yaw = fr.euler_ned_frd_rad(q)
    assert math.isclose(roll, phi, abs_tol=1e-12) and roll > 0.0
    # rolling right is a positive FRD roll rate
    assert fr.angular_velocity_frd_rad_s([0.3, 0.0, 0.0])[0] == 0.3


def test_nose_up_is_positive_mavlink_pitch():
    # Tandem pitch is about body +y (left): positive pitch puts the nose down
    q = quat.from_euler(0.0, math.radians(-10.0), 0.0)
    nose_world = quat.rotate(q, np.array([1.0, 0.0, 0.0]))
    assert nose_world[2] > 0.0                                          # nose up
    assert math.isclose(fr.euler_ned_frd_rad(q)[1], math.radians(10.0), abs_tol=1e-12)


def test_euler_is_conjugated_sign_pattern():
    # F Rz(ψ) Ry(θ) Rx(φ) F = Rz(−ψ) Ry(−θ) Rx(φ)
    for _ in range(100):
        phi, psi = RNG.uniform(-3.0, 3.0, size=2)
        theta = RNG.uniform(-1.5, 1.5)
        roll, pitch, yaw = fr.euler_ned_frd_rad(quat.from_euler(phi, theta, psi))
        np.testing.assert_allclose((roll, pitch, yaw), (phi, -theta, -psi), atol=1e-9)


# --- consistency ----------------------------------------------------------------------------

def test_rotate_then_convert_equals_convert_then_rotate():
    for q, v in zip(random_unit_quaternions(), random_vectors()):
        tandem_then_convert = fr.position_ned_m(quat.rotate(q, v))
        convert_then_mavlink = quat.rotate(fr.quaternion_ned_frd(q), fr.body_frd(v))
        np.testing.assert_allclose(convert_then_mavlink, tandem_then_convert, atol=1e-12)


def test_rotation_matrix_is_conjugation_by_pi_about_x():
    flip = np.diag([1.0, -1.0, -1.0])
    assert np.isclose(np.linalg.det(flip), 1.0)            # a proper rotation, not a mirror
    for q in random_unit_quaternions(50):
        np.testing.assert_allclose(quat.rotation_matrix(fr.quaternion_ned_frd(q)),
                                   flip @ quat.rotation_matrix(q) @ flip, atol=1e-12)


def test_angular_velocity_consistent_with_quaternion_kinematics():
    # q̇ = ½ q ⊗ ω: converting q and ω separately must give the converted q̇
    for q, w in zip(random_unit_quaternions(50), random_vectors(50)):
        qdot_tandem = quat.kinematics(q, w)
        qdot_mav = quat.kinematics(fr.quaternion_ned_frd(q), fr.angular_velocity_frd_rad_s(w))
        np.testing.assert_allclose(qdot_mav, fr.quaternion_ned_frd(qdot_tandem), atol=1e-12)


def test_euler_matches_pymavlink_quaternion_convention():
    # pymavlink's own quaternion class (w, x, y, z; Z-Y-X Euler) is what MAVLink tools use
    for q in random_unit_quaternions(100):
        q_mav = fr.quaternion_ned_frd(q)
        euler = MavQuaternion(list(q_mav)).euler
        ours = fr.euler_ned_frd_rad(q)
        np.testing.assert_allclose(np.cos(ours), np.cos(euler), atol=1e-9)
        np.testing.assert_allclose(np.sin(ours), np.sin(euler), atol=1e-9)


# --- bad input ------------------------------------------------------------------------------

@pytest.mark.parametrize("to_mav,from_mav", VECTOR_PAIRS)
@pytest.mark.parametrize("bad", [[1.0, 2.0], [1.0, 2.0, 3.0, 4.0], [0.0, float("nan"), 0.0],
                                 [float("inf"), 0.0, 0.0]])
def test_vectors_reject_bad_input(to_mav, from_mav, bad):
    with pytest.raises(FrameError):
        to_mav(bad)
    with pytest.raises(FrameError):
        from_mav(bad)


@pytest.mark.parametrize("bad", [[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [float("nan"), 0, 0, 1]])
def test_quaternion_from_wire_rejects_bad_input(bad):
    with pytest.raises(FrameError):
        fr.quaternion_from_ned_frd(bad)


def test_quaternion_from_wire_is_normalised():
    q = fr.quaternion_from_ned_frd([2.0, 0.0, 0.0, 2.0])
    assert math.isclose(float(np.linalg.norm(q)), 1.0)
    np.testing.assert_allclose(q, [math.sqrt(0.5), 0.0, 0.0, -math.sqrt(0.5)])


def test_yaw_rejects_nan():
    for f in (fr.yaw_ned_rad, fr.yaw_from_ned_rad, fr.yaw_rate_ned_rad_s,
              fr.yaw_rate_from_ned_rad_s):
        with pytest.raises(FrameError):
            f(float("nan"))
