"""Properties of Tandem's MAVLink messages and frame conversions (hypothesis):

* every Tandem MAVLink message (onboard/links/mavlink/leader_link.py: the leader state as
  ODOMETRY, the planned acceleration as POSITION_TARGET_LOCAL_NED) survives encode → pymavlink
  bytes → decode to float32 precision;
* the Tandem ↔ NED/FRD conversions (frames.py) are involutions that keep norms, dot products and
  rotations (R_mav = F R_q F), and yaw/Euler conversions agree with the quaternion ones;
* quaternion identities (onboard/model/quaternion.py): unit norm kept by multiply, q ⊗ q* = 1,
  R(a ⊗ b) = R(a) R(b), R orthonormal with det 1, from_rotation_matrix inverts rotation_matrix
  up to sign, to_euler inverts from_euler inside the angle ranges, error(q, q) = identity.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, settings, strategies as st
from pymavlink.dialects.v20 import common as M

from onboard.links.mavlink import frames
from onboard.links.mavlink.leader_link import (leader_state_from_message, leader_state_message,
                                               planned_acceleration_from_message,
                                               planned_acceleration_message)
from onboard.model import quaternion as quat

SETTINGS = settings(max_examples=200, deadline=None)
F = np.diag([1.0, -1.0, -1.0])          # the π rotation about x between FLU/z-up and FRD/NED

coord = st.floats(-1e4, 1e4, allow_nan=False)
vec3 = st.tuples(coord, coord, coord).map(np.array)
rate = st.floats(-50.0, 50.0, allow_nan=False)
rates3 = st.tuples(rate, rate, rate).map(np.array)


@st.composite
def unit_quaternions(draw):
    q = np.array(draw(st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 4)))
    n = float(np.linalg.norm(q))
    assume(n > 1e-3)
    return q / n


def _wire(msg):
    """Pack with pymavlink as a vehicle would, parse back as the receiver does."""
    tx = M.MAVLink(None, srcSystem=2, srcComponent=1)
    rx = M.MAVLink(None)
    got = rx.parse_buffer(msg.pack(tx))
    assert got and len(got) == 1 and got[0].get_type() == msg.get_type()
    return got[0]


def _f32_close(a, b, scale=1.0):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.all(np.abs(a - b) <= 1e-6 * np.maximum(np.abs(b), scale))


@SETTINGS
@given(st.floats(0.0, 1e6), vec3, vec3, unit_quaternions(), rates3)
def test_leader_state_round_trips_through_odometry(t, p, v, q, w):
    state = leader_state_from_message(_wire(leader_state_message(t, p, v, q, w)), 2)
    assert state.source_id == 2 and abs(state.t_source_s - t) <= 1e-6
    assert _f32_close(state.position_m, p) and _f32_close(state.velocity_m_s, v)
    assert _f32_close(state.angular_velocity_rad_s, w)
    # the same rotation (q and −q are one attitude); unit norm after the receiver's normalising
    assert abs(abs(float(np.dot(state.quaternion, q))) - 1.0) < 1e-6
    assert abs(float(np.linalg.norm(state.quaternion)) - 1.0) < 1e-12
    assert state.acceleration_m_s2 is None


@SETTINGS
@given(st.integers(0, 2 ** 32 - 1), vec3, vec3, vec3, st.floats(-math.pi, math.pi - 1e-6), rate)
def test_planned_acceleration_round_trips(t_ms, p, v, a, yaw, yaw_rate):
    msg = _wire(planned_acceleration_message(t_ms, p, v, a, yaw, yaw_rate))
    assert msg.time_boot_ms == t_ms and msg.coordinate_frame == M.MAV_FRAME_LOCAL_NED
    assert _f32_close(planned_acceleration_from_message(msg), a)
    assert _f32_close(frames.position_from_ned_m([msg.x, msg.y, msg.z]), p)
    assert _f32_close(frames.velocity_from_ned_m_s([msg.vx, msg.vy, msg.vz]), v)
    d = (frames.yaw_from_ned_rad(msg.yaw) - yaw + math.pi) % (2 * math.pi) - math.pi
    assert abs(d) < 1e-6
    assert abs(frames.yaw_rate_from_ned_rad_s(msg.yaw_rate) - yaw_rate) <= 1e-6 * max(1.0, abs(yaw_rate))


@SETTINGS
@given(st.sampled_from((64, 128, 256, 512, 64 | 128 | 256)), vec3)
def test_masked_or_force_acceleration_is_not_fed_forward(mask, a):
    msg = planned_acceleration_message(0, np.zeros(3), np.zeros(3), a, 0.0, 0.0)
    msg.type_mask = mask
    assert planned_acceleration_from_message(_wire(msg)) is None


@SETTINGS
@given(vec3, vec3)
def test_vector_conversions_are_involutions_that_keep_geometry(a, b):
    for there, back in ((frames.position_ned_m, frames.position_from_ned_m),
                        (frames.velocity_ned_m_s, frames.velocity_from_ned_m_s),
                        (frames.acceleration_ned_m_s2, frames.acceleration_from_ned_m_s2),
                        (frames.body_frd, frames.body_from_frd),
                        (frames.angular_velocity_frd_rad_s, frames.angular_velocity_from_frd_rad_s)):
        assert np.array_equal(back(there(a)), a)
        assert math.isclose(float(np.dot(there(a), there(b))), float(np.dot(a, b)),
                            rel_tol=1e-12, abs_tol=1e-6)
    # position/velocity: the same F as the body vectors (one π rotation about x)
    assert np.array_equal(frames.position_ned_m(a), F @ a)


@SETTINGS
@given(unit_quaternions(), vec3)
def test_quaternion_conversion_is_the_rotation_conjugated_by_f(q, v):
    qm = frames.quaternion_ned_frd(q)
    assert np.array_equal(frames.quaternion_from_ned_frd(qm), q / np.linalg.norm(q)) or \
        np.allclose(frames.quaternion_from_ned_frd(qm), q, atol=1e-15)
    r_mav = quat.rotation_matrix(qm)
    assert np.allclose(r_mav, F @ quat.rotation_matrix(q) @ F, atol=1e-12)
    # a body vector rotated to the world in Tandem's frames is the same physical vector in MAVLink's
    assert np.allclose(F @ quat.rotate(q, v), r_mav @ (F @ v), atol=1e-9 * max(1.0, float(np.linalg.norm(v))))


@SETTINGS
@given(st.floats(-math.pi + 1e-3, math.pi - 1e-3), st.floats(-1.5, 1.5), st.floats(-math.pi + 1e-3, math.pi - 1e-3))
def test_mavlink_euler_angles_invert(roll, pitch, yaw):
    q = frames.quaternion_from_euler_ned_frd_rad(roll, pitch, yaw)
    assert abs(float(np.linalg.norm(q)) - 1.0) < 1e-12
    r, p, y = frames.euler_ned_frd_rad(q)
    assert abs(r - roll) < 1e-9 and abs(p - pitch) < 1e-9 and abs(y - yaw) < 1e-9
    # yaw: NED clockwise from north is minus Tandem's counter-clockwise from x, wrapped
    d = (frames.yaw_from_ned_rad(frames.yaw_ned_rad(yaw)) - yaw + math.pi) % (2 * math.pi) - math.pi
    assert abs(d) < 1e-12


@SETTINGS
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=4, max_size=4))
def test_wire_quaternions_are_refused_rather_than_guessed(q):
    a = np.array(q)
    with np.errstate(over="ignore", invalid="ignore"):
        n = math.sqrt(float(a @ a)) if np.all(np.isfinite(a)) else math.nan
    if math.isfinite(n) and n >= 1e-6:
        got = frames.quaternion_from_ned_frd(q)
        assert abs(float(np.linalg.norm(got)) - 1.0) < 1e-9
    else:
        try:
            with np.errstate(over="ignore"):
                frames.quaternion_from_ned_frd(q)
        except frames.FrameError:
            return
        raise AssertionError(f"accepted {q}")


@SETTINGS
@given(unit_quaternions(), unit_quaternions(), vec3)
def test_quaternion_identities(a, b, v):
    ab = quat.multiply(a, b)
    assert abs(float(np.linalg.norm(ab)) - 1.0) < 1e-12
    assert np.allclose(quat.multiply(a, quat.conjugate(a)), [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert np.allclose(quat.rotation_matrix(ab), quat.rotation_matrix(a) @ quat.rotation_matrix(b), atol=1e-12)
    r = quat.rotation_matrix(a)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and abs(np.linalg.det(r) - 1.0) < 1e-12
    back = quat.from_rotation_matrix(r)
    assert np.allclose(back, a, atol=1e-9) or np.allclose(back, -a, atol=1e-9)
    assert np.allclose(quat.error(a, a), [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    e = quat.error(b, a)                       # q_a ⊗ e = q_b (up to sign), scalar part ≥ 0
    assert e[0] >= 0.0
    qb = quat.multiply(a, e)
    assert np.allclose(qb, b, atol=1e-12) or np.allclose(qb, -b, atol=1e-12)
    assert np.isclose(np.linalg.norm(quat.rotate(a, v)), np.linalg.norm(v), rtol=1e-12, atol=1e-9)


@SETTINGS
@given(st.floats(-math.pi + 1e-3, math.pi - 1e-3), st.floats(-1.5, 1.5), st.floats(-math.pi + 1e-3, math.pi - 1e-3))
def test_euler_round_trip(roll, pitch, yaw):
    q = quat.from_euler(roll, pitch, yaw)
    r, p, y = quat.to_euler(q)
    assert abs(r - roll) < 1e-9 and abs(p - pitch) < 1e-9 and abs(y - yaw) < 1e-9
    # (B.13) is R = Rz(ψ) Ry(θ) Rx(φ)
    cz, sz, cy, sy, cx, sx = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    assert np.allclose(quat.rotation_matrix(q), rz @ ry @ rx, atol=1e-12)
