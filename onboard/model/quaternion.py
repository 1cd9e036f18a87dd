"""Unit-quaternion algebra shared by the plant, the estimator and the controllers.

Conventions (DESIGN.md §3, thesis Appendix B):

* scalar first, ``q = [q0, q1, q2, q3]``, Hamilton product (B.5);
* ``rotation_matrix(q)`` is R_q of (B.12): it maps body-frame vectors to the world frame;
* world frame z up, body frame x forward, y left, z up;
* Euler angles are roll φ about x, pitch θ about y, yaw ψ about z, composed
  R = Rz(ψ) Ry(θ) Rx(φ) as in (A.5); (B.13) and (B.14) convert.

Every function is compiled with numba so that the same code serves the 1 kHz plant
kernel and the Python controllers (numba functions are callable from Python). The Vicon
codec's rotations live here too: the codec modules, which the fuzzers instrument, import no
numba.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def skew(v):
    """S(v) of (B.6): skew(v) @ w == cross(v, w)."""
    return np.array([[0.0, -v[2], v[1]],
                     [v[2], 0.0, -v[0]],
                     [-v[1], v[0], 0.0]])


@njit(cache=True)
def multiply(a, b):
    """Hamilton product a ⊗ b (B.5)."""
    return np.array([
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ])


@njit(cache=True)
def conjugate(q):
    """Q̄ of (B.3); the inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


@njit(cache=True)
def normalize(q):
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q / n


@njit(cache=True)
def rotation_matrix(q):
    """R_q of (B.12), body to world."""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    return np.array([
        [q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2.0 * (q1 * q2 - q0 * q3), 2.0 * (q1 * q3 + q0 * q2)],
        [2.0 * (q1 * q2 + q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2.0 * (q2 * q3 - q0 * q1)],
        [2.0 * (q1 * q3 - q0 * q2), 2.0 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3],
    ])


@njit(cache=True)
def kinematics(q, omega_body):
    """q̇ = ½ q ⊗ [0, ω] (B.10, B.23), ω in the body frame."""
    return 0.5 * np.array([
        -q[1] * omega_body[0] - q[2] * omega_body[1] - q[3] * omega_body[2],
        q[0] * omega_body[0] - q[3] * omega_body[1] + q[2] * omega_body[2],
        q[3] * omega_body[0] + q[0] * omega_body[1] - q[1] * omega_body[2],
        -q[2] * omega_body[0] + q[1] * omega_body[1] + q[0] * omega_body[2],
    ])


@njit(cache=True)
def from_euler(roll_rad, pitch_rad, yaw_rad):
    """(B.13): quaternion of R = Rz(ψ) Ry(θ) Rx(φ)."""
    cr, sr = np.cos(roll_rad / 2), np.sin(roll_rad / 2)
    cp, sp = np.cos(pitch_rad / 2), np.sin(pitch_rad / 2)
    cy, sy = np.cos(yaw_rad / 2), np.sin(yaw_rad / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


@njit(cache=True)
def multiply_scalars(a0, a1, a2, a3, b0, b1, b2, b3):
    """multiply on scalars (the same operations in the same order), as a tuple."""
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(cache=True)
def from_xyz_rotation_scalars(rot_x, rot_y, rot_z):
    """Scalar-first quaternion (a tuple, q0 ≥ 0) of R = Rx(rot_x) Ry(rot_y) Rz(rot_z): the Vicon
    Tracker's rotation (onboard/links/vicon.py). The axis quaternions [cos, sin e_axis] are
    multiplied as full quaternions (zeros included, so that even the signs of zero
    components are those of the general product)."""
    q0, q1, q2, q3 = multiply_scalars(math.cos(rot_x / 2.0), math.sin(rot_x / 2.0), 0.0, 0.0,
                                       math.cos(rot_y / 2.0), 0.0, math.sin(rot_y / 2.0), 0.0)
    q0, q1, q2, q3 = multiply_scalars(q0, q1, q2, q3, math.cos(rot_z / 2.0), 0.0, 0.0, math.sin(rot_z / 2.0))
    if q0 < 0.0:
        return (-q0, -q1, -q2, -q3)
    return (q0, q1, q2, q3)


@njit(cache=True)
def xyz_rotation_from_quaternion(q):
    """(rot_x, rot_y, rot_z) with R_q/|q| = Rx(rot_x) Ry(rot_y) Rz(rot_z), the inverse of
    from_xyz_rotation_scalars (onboard/links/vicon.py's vicon_rotation_from_quaternion):
    rot_y = asin(R02) with R02 clamped to [-1, 1] as max(-1, min(1, R02)) clamps it (NaN to 1),
    rot_x = atan2(−R12, R22), rot_z = atan2(−R01, R00) of rotation_matrix(normalize(q))."""
    r = rotation_matrix(normalize(q))
    s = r[0, 2] if r[0, 2] < 1.0 else 1.0
    s = s if s > -1.0 else -1.0
    return math.atan2(-r[1, 2], r[2, 2]), math.asin(s), math.atan2(-r[0, 1], r[0, 0])


@njit(cache=True)
def to_euler(q):
    """(B.14), with the pitch row written correctly: returns (roll, pitch, yaw) in rad."""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    roll = np.arctan2(2.0 * (q0 * q1 + q2 * q3), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3)
    s = 2.0 * (q0 * q2 - q1 * q3)
    s = min(1.0, max(-1.0, s))
    pitch = np.arcsin(s)
    yaw = np.arctan2(2.0 * (q0 * q3 + q1 * q2), q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3)
    return np.array([roll, pitch, yaw])


@njit(cache=True)
def from_rotation_matrix(r):
    """Inverse of (B.12) (Shepperd's method), scalar part made non-negative."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = np.array([(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s])
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = np.array([(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = np.array([(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s])
    if q[0] < 0.0:
        q = -q
    return normalize(q)


@njit(cache=True)
def error(q_desired, q):
    """Attitude error q̃ = q⁻¹ ⊗ q_d, taken the short way round.

    The thesis writes the error as the difference q_d − q (3.8). For a desired attitude
    near identity the vector part of q⁻¹ ⊗ q_d equals that difference to first order, but
    the product is the one that stays correct for any q_d and is blind to the q ≡ −q
    ambiguity: runs that start from Q(0) = [−1, 0, 0, 0] (Section 3.3.2) are at zero error,
    not at the far side of the sphere. The result is expressed in the body frame, as the
    torque law (3.15) needs, with a non-negative scalar part.
    """
    e = multiply(conjugate(q), q_desired)
    if e[0] < 0.0:
        e = -e
    return e


@njit(cache=True)
def rotate(q, v):
    """R_q v: a body-frame vector in the world frame."""
    return rotation_matrix(q) @ v
