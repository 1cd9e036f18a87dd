"""H∞ quaternion laws (3.15), (3.25), (3.26) and Tandem's x/y coupling (docs/control.md).

Expected values are computed by hand from the thesis equations and written out here;
they are not produced by calling the code under test.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from onboard.config import ConfigError
from onboard.control.hinf_quat import HinfQuatAttitude, HinfQuatPath, load_gains
from onboard.control.types import Reference, VehicleState
from onboard.model import quaternion as Q
from onboard.model.airframe import load_airframe

AF = load_airframe()
MG = 0.5 * 9.81          # hover thrust, N
F_MAX = 4 * 6.11e-8 * 8600.0 ** 2   # N: k_f (rpm) × 8600 rpm² per rotor
F_MIN = 4 * 6.11e-8 * 1100.0 ** 2


def state(p=(0, 0, 1), v=(0, 0, 0), q=(1, 0, 0, 0), w=(0, 0, 0), rotors=None, t=0.0):
    return VehicleState(t_s=t, position_m=np.array(p, float), velocity_m_s=np.array(v, float),
                        quaternion=np.array(q, float), angular_velocity_rad_s=np.array(w, float),
                        rotor_speed_rad_s=None if rotors is None else np.array(rotors, float))


def ref(p=(0, 0, 1), v=(0, 0, 0), a=(0, 0, 0), j=(0, 0, 0), yaw=0.0, yaw_rate=0.0, q=(1, 0, 0, 0), w=(0, 0, 0), t=0.0):
    return Reference(t_s=t, position_m=np.array(p, float), velocity_m_s=np.array(v, float),
                     acceleration_m_s2=np.array(a, float), jerk_m_s3=np.array(j, float), yaw_rad=yaw,
                     yaw_rate_rad_s=yaw_rate, quaternion=np.array(q, float), angular_velocity_rad_s=np.array(w, float))


@pytest.fixture
def att():
    return HinfQuatAttitude(AF)          # family "attitude": K_q = (0.5, 0.5, 0.095), K_ω = (0.07, 0.07, 0.025)


@pytest.fixture
def path():
    return HinfQuatPath(AF)              # family "path1": k_p = (4, 4, 30), k_v = (4, 4, 11)


# -------------------------------------------------------------------------- zero error

def test_zero_error_gives_hover_thrust_and_zero_torque(att, path):
    for ctrl in (att, path):
        cmd = ctrl.compute(state(), ref())
        assert cmd.thrust_n == pytest.approx(MG, abs=1e-12)
        np.testing.assert_allclose(cmd.torque_body_nm, 0.0, atol=1e-15)


def test_q_minus_identity_is_zero_attitude_error(att, path):
    # Section 3.3.2 starts from Q(0) = [−1, 0, 0, 0]: the same attitude as q_d = identity.
    cmd = att.compute(state(q=(-1, 0, 0, 0)), ref(q=(1, 0, 0, 0)))
    np.testing.assert_allclose(cmd.torque_body_nm, 0.0, atol=1e-15)
    cmd = path.compute(state(q=(-1, 0, 0, 0)), ref())
    np.testing.assert_allclose(cmd.torque_body_nm, 0.0, atol=1e-15)
    assert cmd.thrust_n == pytest.approx(MG)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_torque_restores_attitude(att, path, axis):
    # A positive rotation about an axis (roll, pitch or yaw of +10°) must be met by a
    # negative torque about that axis, for both laws; no other axis is disturbed.
    ang = [0.0, 0.0, 0.0]
    ang[axis] = math.radians(10)
    q = Q.from_euler(*ang)
    for ctrl in (att, path):
        tau = ctrl.compute(state(q=q), ref()).torque_body_nm
        assert tau[axis] < 0.0
        others = [i for i in range(3) if i != axis]
        np.testing.assert_allclose(tau[others], 0.0, atol=1e-12)
    # The same with the error on the other side and with the double cover (−q).
    tau = att.compute(state(q=-Q.from_euler(*[-x for x in ang])), ref()).torque_body_nm
    assert tau[axis] > 0.0


# -------------------------------------------------------------------------- (3.15) by hand

def test_attitude_law_by_hand_roll_error_rates_and_gyro(att):
    # q: roll 0.2 rad → q = [cos 0.1, sin 0.1, 0, 0]; q_d = identity, ω_d = 0.
    # q̃ = q⁻¹ ⊗ q_d = [cos 0.1, −sin 0.1, 0, 0] → vector (−0.0998334, 0, 0).
    # ω = (0.1, −0.2, 0.05) → ω̃ = (−0.1, 0.2, −0.05).
    # Rotors Ω = (500, 450, 500, 450) rad/s, spins (+1, −1, +1, −1): Σ spin Ω = 100 rad/s,
    # h_r = 4.4e-5 × 100 = 4.4e-3 N·m·s; G = h_r (ω_y, −ω_x, 0) = (−8.8e-4, −4.4e-4, 0).
    # τ = K_q q̃ + K_ω ω̃ + G:
    #   τx = 0.5 × −0.0998334 + 0.07 × −0.1 − 8.8e-4 = −0.0577967
    #   τy = 0 + 0.07 × 0.2 − 4.4e-4                 = 0.01356
    #   τz = 0 + 0.025 × −0.05                        = −0.00125
    q = [math.cos(0.1), math.sin(0.1), 0, 0]
    cmd = att.compute(state(q=q, w=(0.1, -0.2, 0.05), rotors=(500, 450, 500, 450)), ref())
    np.testing.assert_allclose(cmd.torque_body_nm, [-0.0577967, 0.01356, -0.00125], atol=2e-7)
    assert cmd.thrust_n == pytest.approx(4.905)          # f = m g (Section 3.2.1)


def test_attitude_law_by_hand_desired_rate_mapped_to_body(att):
    # q = identity, q_d = pitch 0.3 rad = [cos 0.15, 0, sin 0.15, 0] → q̃ = q_d,
    # vector (0, 0.14943813, 0) → K_q q̃ = (0, 0.07471907, 0).
    # ω_d = (0.1, 0, 0) in the desired body frame; in the current body frame
    # R(q̃) ω_d = Ry(0.3)(0.1, 0, 0) = (0.1 cos 0.3, 0, −0.1 sin 0.3) = (0.0955336, 0, −0.0295520).
    # No rotor telemetry → hover speeds, spins cancel, G = 0.
    # τ = (0.07 × 0.0955336, 0.07471907, 0.025 × −0.0295520) = (0.00668736, 0.07471907, −0.00073880)
    qd = [math.cos(0.15), 0, math.sin(0.15), 0]
    cmd = att.compute(state(), ref(q=qd, w=(0.1, 0, 0)))
    np.testing.assert_allclose(cmd.torque_body_nm, [0.00668736, 0.07471907, -0.00073880], atol=2e-8)
    np.testing.assert_allclose(cmd.desired_angular_velocity_rad_s, [0.0955336, 0, -0.0295520], atol=1e-7)


def test_gyroscopic_term_cancels_the_plant_gyroscopic_torque(att):
    # Plant: J ω̇ = −ω × Jω − ω × h_r + τ, h_r = J_r Σ spin_i Ω_i e_z. With q̃ = 0 and
    # ω_d = ω (ω̃ = 0) the law must output exactly G = ω × h_r, so that the rotor
    # gyroscopic torque disappears from the closed loop.
    w = np.array([0.3, -0.2, 0.1])
    rotors = np.array([500.0, 450.0, 500.0, 450.0])
    cmd = att.compute(state(w=w, rotors=rotors), ref(w=w))
    # By hand: h_r = 4.4e-3; G = 4.4e-3 × (−0.2, −0.3, 0) = (−8.8e-4, −1.32e-3, 0).
    np.testing.assert_allclose(cmd.torque_body_nm, [-8.8e-4, -1.32e-3, 0.0], atol=1e-12)
    h_r = np.array([0.0, 0.0, 4.4e-5 * (500 - 450 + 500 - 450)])
    plant_gyro = -np.cross(w, h_r)
    np.testing.assert_allclose(cmd.torque_body_nm + plant_gyro, 0.0, atol=1e-15)
    # Without rotor telemetry the law assumes hover: balanced spins, G = 0.
    np.testing.assert_allclose(att.compute(state(w=w), ref(w=w)).torque_body_nm, 0.0, atol=1e-15)


# -------------------------------------------------------------------------- (3.25), (3.26) by hand

def test_path_law_by_hand_position_error(path):
    # p = (0.1, −0.2, 0.95), v = 0, q = identity, ω = 0; p_d = (0, 0, 1), no feed-forward.
    # Desired acceleration a = K_p p̃ + K_v ṽ = (4 × −0.1, 4 × 0.2, 30 × 0.05) = (−0.4, 0.8, 1.5);
    # thrust vector t = a + g e = (−0.4, 0.8, 11.31).
    # (3.25): f = (k_pz z̃ + k_vz ṽz + g) m / R33 = (1.5 + 9.81) × 0.5 / 1 = 5.655 N.
    # Desired attitude: b3 = t/|t| with yaw 0, i.e. Z-Y-X roll φ = −asin(t_y/|t|), pitch
    # θ = atan2(t_x, t_z): φ = −0.0705723, θ = −0.0353522, and q_d = from Euler by (B.13):
    # (0.99922139, −0.03527330, −0.01766418, −0.00062356). ω_d = 0 (no jerk, no yaw rate).
    # (3.26) with q = identity: τ = K_q q_d,vec = (0.5 × −0.0352733, 0.5 × −0.0176642, 0.095 × −0.00062356)
    #                                          = (−0.01763665, −0.00883209, −5.92381e-05).
    cmd = path.compute(state(p=(0.1, -0.2, 0.95)), ref())
    assert cmd.thrust_n == pytest.approx(5.655, abs=1e-12)
    np.testing.assert_allclose(cmd.desired_quaternion, [0.99922139, -0.03527330, -0.01766418, -0.00062356], atol=1e-8)
    np.testing.assert_allclose(cmd.torque_body_nm, [-0.01763665, -0.00883209, -5.92381e-05], atol=1e-8)
    # Moving towards +x needs a positive pitch, towards +y a negative roll: here the
    # vehicle is at +x, −y of the target, so it must pitch down and roll right (both < 0).
    roll_d, pitch_d, _ = Q.to_euler(cmd.desired_quaternion)
    assert roll_d < 0 and pitch_d < 0


def test_thrust_3_25_divides_by_r33_and_adds_the_z_feedforward():
    # q: roll 0.3 rad → R33 = q0² − q1² − q2² + q3² = cos 0.3 = 0.9553365.
    # p = p_d, ṽz = 0 − (−0.2) = 0.2, z̈_d = 0.5.
    # flown path1 (k_vz = 11):   f = (11 × 0.2 + 9.81 + 0.5) × 0.5 / 0.9553365 = 6.547431 N
    # thesis (k_vz = 50):        f = (50 × 0.2 + 9.81 + 0.5) × 0.5 / 0.9553365 = 10.629763 N
    # thesis without z̈_d:       f = (50 × 0.2 + 9.81) × 0.5 / 0.9553365       = 10.368075 N
    q = [math.cos(0.15), math.sin(0.15), 0, 0]
    s, r = state(v=(0, 0, -0.2), q=q), ref(a=(0, 0, 0.5))
    assert HinfQuatPath(AF, "path1").compute(s, r).thrust_n == pytest.approx(6.547431, abs=1e-6)
    thesis = load_gains("path1-thesis")
    assert HinfQuatPath(AF, thesis).compute(s, r).thrust_n == pytest.approx(10.629763, abs=1e-6)
    no_ff = dataclasses.replace(thesis, z_acceleration_feedforward=False)
    assert HinfQuatPath(AF, no_ff).compute(s, r).thrust_n == pytest.approx(10.368075, abs=1e-6)


def test_thrust_and_tilt_limits(path):
    cmd = path.compute(state(p=(0, 0, 0)), ref(p=(0, 0, 10)))
    assert cmd.thrust_n == pytest.approx(F_MAX, rel=1e-9)
    cmd = path.compute(state(p=(0, 0, 10)), ref(p=(0, 0, 0)))
    assert cmd.thrust_n == pytest.approx(F_MIN, rel=1e-9)
    cmd = path.compute(state(p=(0, 0, 1)), ref(p=(20, 0, 1)))
    tilt = math.acos(Q.rotation_matrix(cmd.desired_quaternion)[2, 2])
    assert tilt == pytest.approx(math.radians(35.0), abs=1e-9)


def test_desired_yaw_is_the_reference_yaw(path):
    for yaw in (-2.5, -0.4, 0.0, 0.7, 3.0):
        cmd = path.compute(state(p=(0.3, -0.2, 0.9)), ref(yaw=yaw))
        assert Q.to_euler(cmd.desired_quaternion)[2] == pytest.approx(yaw, abs=1e-12)


def test_desired_rate_matches_the_rate_of_the_desired_attitude(path):
    # Along a path with jerk and yaw rate, with the vehicle exactly on the path, ω_d from
    # flatness must equal the body rate of q_d(t): ω = 2 vec(q_d⁻¹ ⊗ dq_d/dt).
    def r_at(t):
        w = 1.3
        return ref(p=(0.5 * math.sin(w * t), 0.4 * math.cos(w * t), 1 + 0.2 * t),
                   v=(0.5 * w * math.cos(w * t), -0.4 * w * math.sin(w * t), 0.2),
                   a=(-0.5 * w * w * math.sin(w * t), -0.4 * w * w * math.cos(w * t), 0.0),
                   j=(-0.5 * w ** 3 * math.cos(w * t), 0.4 * w ** 3 * math.sin(w * t), 0.0),
                   yaw=0.3 * t, yaw_rate=0.3, t=t)

    def qd(t):
        r = r_at(t)
        return path.compute(state(p=r.position_m, v=r.velocity_m_s), r).desired_quaternion

    for t in (0.3, 1.1, 2.0):
        h = 1e-5
        dq = (qd(t + h) - qd(t - h)) / (2 * h)
        w_fd = 2.0 * Q.multiply(Q.conjugate(qd(t)), dq)[1:]
        r = r_at(t)
        cmd = path.compute(state(p=r.position_m, v=r.velocity_m_s, q=qd(t)), r)   # q = q_d: no mapping
        np.testing.assert_allclose(cmd.desired_angular_velocity_rad_s, w_fd, atol=1e-6)
        assert np.abs(w_fd[:2]).max() > 0.05      # the test exercises non-trivial rates


def test_z_integral_term_by_hand():
    # k_iz = 20, z̃ = 0.1 m, calls 0.02 s apart: i_z grows 20 × 0.1 × 0.02 = 0.04 m/s² per
    # step after the first call, and the thrust by m × 0.04 = 0.02 N (q = identity).
    ctrl = HinfQuatPath(AF, "path1")
    f = [ctrl.compute(state(p=(0, 0, 0.9), t=0.02 * k), ref(t=0.02 * k)).thrust_n for k in range(4)]
    base = 0.5 * (9.81 + 30 * 0.1)     # 6.405 N
    np.testing.assert_allclose(f, [base, base + 0.02, base + 0.04, base + 0.06], atol=1e-12)
    ctrl.reset()
    assert ctrl.integral_m_s2 == 0.0
    assert ctrl.compute(state(p=(0, 0, 0.9)), ref()).thrust_n == pytest.approx(base)
    # Outside the 0.3 m zone nothing is integrated (no wind-up during take-off).
    ctrl.reset()
    for k in range(5):
        ctrl.compute(state(p=(0, 0, 0.5), t=0.02 * k), ref(t=0.02 * k))
    assert ctrl.integral_m_s2 == 0.0


def test_z_integral_step_time_is_the_clamped_time_since_the_last_call():
    # The kernel takes the step time between two calls as min(max(t − t_prev, 0), 0.1), no
    # step on the first call, and integrates only after an unsaturated command: each step's
    # i_z is exactly the Python formula's, over random times (repeated, backwards, gaps).
    ctrl = HinfQuatPath(AF, "path1")
    g = ctrl.gains
    f_lo = 4.0 * AF.thrust_coeff_n_per_rad_s2 * AF.rotor_speed_min_rad_s ** 2     # the thrust clamps
    f_hi = 4.0 * AF.thrust_coeff_n_per_rad_s2 * AF.rotor_speed_max_rad_s ** 2
    rng = np.random.default_rng(3)
    for _ in range(20):
        ctrl.reset()
        i_z, t_prev, saturated, t = 0.0, None, False, rng.uniform(-1.0, 1.0)
        for _ in range(100):
            t += float(rng.choice([0.0, 0.02, -0.01, 0.3, rng.uniform(-0.2, 0.3)]))
            z = 1.0 + float(rng.normal()) * 0.2
            cmd = ctrl.compute(state(p=(0, 0, z), t=t), ref(t=t))
            if not saturated and abs(1.0 - z) < g.integral_zone_m:
                dt = 0.0 if t_prev is None else min(max(t - t_prev, 0.0), 0.1)
                i_z = min(max(i_z + g.k_iz * (1.0 - z) * dt, -g.integral_limit_m_s2), g.integral_limit_m_s2)
            t_prev = t
            saturated = cmd.thrust_n <= f_lo or cmd.thrust_n >= f_hi
            assert ctrl.integral_m_s2 == i_z
        assert i_z != 0.0


def test_path_controller_needs_position_gains():
    with pytest.raises(ValueError, match="no position gains"):
        HinfQuatPath(AF, "attitude")


# -------------------------------------------------------------------------- gains file

GOOD = Path(__file__).resolve().parents[2] / "configs" / "gains" / "hinf_quat.toml"


def _edit(tmp_path, old, new):
    text = GOOD.read_text()
    assert old in text
    p = tmp_path / "gains.toml"
    p.write_text(text.replace(old, new, 1))
    return p


def test_every_family_loads():
    for fam in ("attitude", "path1", "path2", "experiments", "path1-thesis", "path2-thesis"):
        g = load_gains(fam)
        np.testing.assert_allclose(g.k_q, [0.5, 0.5, 0.095])
        np.testing.assert_allclose(g.k_omega, [0.07, 0.07, 0.025])
    assert load_gains("path1-thesis").k_p[2] == 112 and load_gains("path2-thesis").k_p[2] == 105
    assert load_gains("path1-thesis").k_v[2] == 50 and load_gains("path1").k_iz > 0


@pytest.mark.parametrize("old,new,key,reason", [
    ("k_pz = 30.0", "k_pz = -30.0", "path1.k_pz", "must be >"),
    ("k_vxy = 4.0 ", "k_vxy = \"fast\" ", "path1.k_vxy", "must be a number"),
    ("k_q = [0.5, 0.5, 0.095]\nk_omega = [0.07, 0.07, 0.025]\nk_pxy", "k_q = [0.5, 0.5]\nk_omega = [0.07, 0.07, 0.025]\nk_pxy", "path1.k_q", "list of 3"),
    ("k_iz = 20.0 ", "k_iz = 400.0 ", "path1.k_iz", "stable z loop"),
    ("[path1]\n", "[path1]\nk_pzz = 1.0\n", "path1.k_pzz", "unknown key"),
    ("[path1.design]\ngamma = 1.05", "[path1.design]\ngamma = 0.9", "path1.design.gamma", "must be >"),
    ("rate_feedforward = \"jerk\"           # ω_d", "rate_feedforward = \"snap\"           # ω_d", "path1.rate_feedforward", "must be one of"),
])
def test_bad_gain_files_are_refused_with_file_key_and_reason(tmp_path, old, new, key, reason):
    p = _edit(tmp_path, old, new)
    with pytest.raises(ConfigError) as exc:
        load_gains("path1", p)
    assert exc.value.key == key and reason in exc.value.reason and exc.value.file == str(p)


def test_unknown_family_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="unknown gain family"):
        load_gains("path3")
    with pytest.raises(ConfigError, match="file not found"):
        load_gains("path1", tmp_path / "nope.toml")


# -------------------------------------------------------------------------- closed loop
# A small truth model of our own (only onboard.model.quaternion): rigid body with rotor
# gyroscopics, first-order rotors K_m = 20 1/s, RK4 at 1 ms; the controller at 50 Hz with
# 10 ms sensor and 10 ms command latency. The lead's end-to-end targets, checked early.

@njit(cache=True)
def _deriv(x, u, m, J, jr, A, spin, km, dist):
    q, w, om = x[6:10], x[10:13], x[13:17]
    ft = A @ (om * om)
    dx = np.empty(17)
    dx[0:3] = x[3:6]
    acc = (ft[0] / m) * Q.rotation_matrix(q)[:, 2] + dist / m
    acc[2] -= 9.81
    dx[3:6] = acc
    dx[6:10] = Q.kinematics(q, w)
    hr = np.array([0.0, 0.0, jr * np.sum(spin * om)])
    dx[10:13] = (-np.cross(w, J * w) - np.cross(w, hr) + ft[1:4]) / J
    dx[13:17] = km * (u - om)
    return dx


@njit(cache=True)
def _advance(x, u, n, dt, m, J, jr, A, spin, km, dist):
    for _ in range(n):
        k1 = _deriv(x, u, m, J, jr, A, spin, km, dist)
        k2 = _deriv(x + 0.5 * dt * k1, u, m, J, jr, A, spin, km, dist)
        k3 = _deriv(x + 0.5 * dt * k2, u, m, J, jr, A, spin, km, dist)
        k4 = _deriv(x + dt * k3, u, m, J, jr, A, spin, km, dist)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[6:10] /= np.sqrt(np.sum(x[6:10] ** 2))
        if x[2] < 0.0:                      # the floor
            x[2] = 0.0
            x[5] = max(x[5], 0.0)
    return x


def fly(ctrl, ref_fn, x0, T, plant=AF, pulses=(), latency_ms=(10, 10)):
    """Returns times, position errors and true states at the 50 Hz control instants."""
    A_ctrl = AF.allocation_matrix()
    A = plant.allocation_matrix()
    spin = plant.rotor_spin.astype(float)
    lo, hi = AF.rotor_speed_min_rad_s ** 2, AF.rotor_speed_max_rad_s ** 2
    sense, act = latency_ms
    x = x0.copy()
    hist = [x.copy()]
    queue = []
    u = x0[13:17].copy()
    ts, errs, xs_true = [], [], []
    for k in range(int(round(T * 1000))):
        t = k * 1e-3
        if k % 20 == 0:
            xs = hist[max(0, k - sense)]
            r = ref_fn(t)
            cmd = ctrl.compute(VehicleState(t, xs[0:3], xs[3:6], xs[6:10], xs[10:13], xs[13:17]), r)
            om2 = np.clip(np.linalg.solve(A_ctrl, np.r_[cmd.thrust_n, cmd.torque_body_nm]), lo, hi)
            queue.append((k + act, np.sqrt(om2)))
            ts.append(t)
            errs.append(r.position_m - x[0:3])
            xs_true.append(x.copy())
        while queue and queue[0][0] <= k:
            u = queue.pop(0)[1]
        d = np.zeros(3)
        for t0, t1, f in pulses:
            if t0 <= t <= t1:
                d = d + np.asarray(f, float)
        x = _advance(x, u, 1, 1e-3, plant.mass_kg, plant.inertia_kg_m2.astype(float), plant.rotor_inertia_kg_m2,
                     A, spin, plant.motor_bandwidth_1_s, d)
        hist.append(x)
    return np.array(ts), np.array(errs), np.array(xs_true)


def _path1(t):
    w = math.pi / 2
    return ref(p=(0.5 * math.sin(w * t), 0.5 * math.cos(w * t), 1 + 0.1 * t),
               v=(0.5 * w * math.cos(w * t), -0.5 * w * math.sin(w * t), 0.1),
               a=(-0.5 * w * w * math.sin(w * t), -0.5 * w * w * math.cos(w * t), 0),
               j=(-0.5 * w ** 3 * math.cos(w * t), 0.5 * w ** 3 * math.sin(w * t), 0), t=t)


def _x0(p, q, rotor):
    x = np.zeros(17)
    x[0:3], x[6:10], x[13:17] = p, q, rotor
    return x


X0_PATH1 = _x0([0, 0.5, 0], [-1, 0, 0, 0], AF.rotor_speed_idle_rad_s)   # Section 3.3.2


@pytest.mark.parametrize("scale", [1.0, 0.7, 1.3])
def test_closed_loop_path1_at_50hz_with_latency(scale):
    t, e, _ = fly(HinfQuatPath(AF, "path1"), _path1, X0_PATH1, 12.0, plant=AF.scaled(scale, scale))
    caught = t[np.argmax(np.linalg.norm(e, axis=1) < 0.05)]
    rmse = np.sqrt(np.mean(e[t >= 3.0] ** 2, axis=0))
    assert caught < 3.0
    assert np.all(rmse <= (0.03 if scale == 1.0 else 0.05)), rmse
    assert np.abs(e[t >= 3.0]).max() < 0.06


def test_closed_loop_recovers_from_2n_pushes():
    hold = lambda t: ref(p=(0, 0, 1), t=t)
    x0 = _x0([0, 0, 1], [1, 0, 0, 0], AF.hover_rotor_speed_rad_s)
    for force in ([2, 0, 0], [0, 2, 0], [0, 0, -2]):
        t, e, _ = fly(HinfQuatPath(AF, "path1"), hold, x0, 3.0, pulses=[(0.5, 0.75, force)])
        n = np.linalg.norm(e, axis=1)
        assert n.max() > 0.05                       # the push did move it
        assert n[t >= 0.5 + 1.5].max() < 0.05, force  # back within 5 cm 1.5 s after the push


def test_thesis_z_gains_are_not_flyable_at_50hz_with_latency():
    # Why the flown path set differs from the quoted one (docs/control.md §5): with the
    # quoted k_pz = 112, k_vz = 50 the same loop limit-cycles in z.
    hold = lambda t: ref(p=(0, 0, 1), t=t)
    x0 = _x0([0, 0, 0.95], [1, 0, 0, 0], AF.hover_rotor_speed_rad_s)
    t, e, _ = fly(HinfQuatPath(AF, "path1-thesis"), hold, x0, 6.0)
    late = e[t >= 4.0, 2]
    assert np.ptp(late) > 0.02                      # sustained oscillation
    t, e, _ = fly(HinfQuatPath(AF, "path1"), hold, x0, 6.0)
    assert np.ptp(e[t >= 4.0, 2]) < 1e-3            # the flown set settles
    # ...and without latency the quoted set is fine: it is the loop, not the law.
    t, e, _ = fly(HinfQuatPath(AF, "path1-thesis"), hold, x0, 6.0, latency_ms=(0, 0))
    assert np.ptp(e[t >= 4.0, 2]) < 1e-3


def test_closed_loop_attitude_law_converges_from_a_large_tilt():
    # Thesis Section 3.3.1: zero steady-state error in less than two seconds, also with
    # ±30 % mass and inertia (f = m g of the nominal mass: the vehicle drifts vertically,
    # which the attitude law ignores).
    x0 = _x0([0, 0, 5], Q.from_euler(0.35, -0.26, 0.17), AF.hover_rotor_speed_rad_s)
    hold = lambda t: ref(t=t)
    for scale in (1.0, 0.7, 1.3):
        t, _, xs = fly(HinfQuatAttitude(AF), hold, x0, 5.0, plant=AF.scaled(scale, scale))
        angle = np.degrees(2 * np.arccos(np.minimum(np.abs(xs[:, 6]), 1.0)))   # q_d = identity
        assert angle[0] > 20
        assert angle[t >= 2.0].max() < 2.0, scale        # the yaw loop (ω_n ≈ 2.3 rad/s) is the slow one
        assert angle[t >= 4.0].max() < 0.3, scale
        # −30 % inertia with 20 ms latency rings (linear PM ≈ 7°, docs/control.md §5) but decays.
        assert np.abs(xs[t >= 4.0, 10:13]).max() < 0.02, scale


def test_compute_is_fast_enough():
    # Not a benchmark (benchmarks/ has those), a guard against a 10× regression:
    # the loop budget is < 100 µs per call.
    import time
    ctrl = HinfQuatPath(AF)
    s, r = state(p=(0.1, 0.2, 0.9)), _path1(1.0)
    ctrl.compute(s, r)
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        ctrl.compute(s, r)
    assert (time.perf_counter() - t0) / n < 100e-6
