"""The model kernels of onboard.model.dynamics: equations, signs and the RK4 integrator."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from onboard.model import dynamics as dyn
from onboard.model import quaternion as quat
from onboard.model.airframe import load_airframe

ZERO3 = np.zeros(3)


@pytest.fixture(scope="module")
def af():
    return load_airframe()


def hover_state(af, z=1.0):
    x = np.zeros(dyn.STATE_SIZE)
    x[2] = z
    x[dyn.IDX_Q] = 1.0
    x[dyn.IDX_ROTOR:] = af.hover_rotor_speed_rad_s
    return x


def torque_free_airframe(af):
    """No thrust, no drag, asymmetric inertia: a free gyrostat."""
    return dataclasses.replace(af, thrust_coeff_n_per_rad_s2=0.0, moment_coeff_nm_per_rad_s2=0.0,
                               inertia_kg_m2=np.array([4.4e-3, 6.1e-3, 8.8e-3]))


def test_state_layout():
    assert dyn.STATE_SIZE == 17
    assert (dyn.IDX_P, dyn.IDX_V, dyn.IDX_Q, dyn.IDX_W, dyn.IDX_ROTOR) == (0, 3, 6, 10, 13)


def test_pack_params_holds_the_airframe(af):
    p = dyn.pack_params(af)
    assert p.dtype == np.float64 and p.shape == (dyn.PARAMS_SIZE,)
    assert p[dyn.P_MASS] == af.mass_kg and p[dyn.P_G] == af.gravity_m_s2
    np.testing.assert_array_equal(p[dyn.P_J:dyn.P_J + 3], af.inertia_kg_m2)
    assert p[dyn.P_JR] == af.rotor_inertia_kg_m2
    assert p[dyn.P_KF] == af.thrust_coeff_n_per_rad_s2
    assert p[dyn.P_KM] == af.moment_coeff_nm_per_rad_s2
    assert p[dyn.P_KMOTOR] == af.motor_bandwidth_1_s == 20.0
    assert p[dyn.P_ROTOR_MIN] == af.rotor_speed_min_rad_s
    assert p[dyn.P_ROTOR_MAX] == af.rotor_speed_max_rad_s
    np.testing.assert_array_equal(p[dyn.P_ROTOR_X:dyn.P_ROTOR_X + 4], af.rotor_position_m[:, 0])
    np.testing.assert_array_equal(p[dyn.P_ROTOR_Y:dyn.P_ROTOR_Y + 4], af.rotor_position_m[:, 1])
    np.testing.assert_array_equal(p[dyn.P_SPIN:dyn.P_SPIN + 4], [1, -1, 1, -1])
    assert p[dyn.P_REACTION] == 0.0
    assert dyn.pack_params(af, rotor_reaction_torque=True)[dyn.P_REACTION] == 1.0


def test_hover_rotor_speed_uses_corrected_kf(af):
    # K_f = 6.11e-8 N/rpm² (erratum of 3.50): hover ≈ 4,480 rpm for 0.5 kg.
    rpm = af.hover_rotor_speed_rad_s * 60.0 / (2.0 * np.pi)
    assert rpm == pytest.approx(4480.0, abs=1.0)


def test_forces_and_torques_follow_the_allocation_matrix(af):
    rng = np.random.default_rng(1)
    p = dyn.pack_params(af)
    a = af.allocation_matrix()
    for _ in range(10):
        w = rng.uniform(200.0, 800.0, 4)
        x = np.zeros(dyn.STATE_SIZE)
        x[dyn.IDX_Q] = 1.0
        x[dyn.IDX_ROTOR:] = w
        xdot = dyn.derivative(0.0, x, w, p, ZERO3, ZERO3)
        wrench = a @ (w * w)
        # At level attitude and ω = 0: v̇z = f/m − g, J ω̇ = τ.
        assert xdot[5] == pytest.approx(wrench[0] / af.mass_kg - af.gravity_m_s2, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(xdot[10:13] * af.inertia_kg_m2, wrench[1:], rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(xdot[13:], 0.0)   # command = current speed


def test_hover_is_an_equilibrium(af):
    xdot = dyn.f(0.0, hover_state(af), np.full(4, af.hover_rotor_speed_rad_s), af)
    np.testing.assert_allclose(xdot, 0.0, atol=1e-12)


def test_translational_equation_tilted(af):
    # v̇ = −g e + (f/m) R_q e (3.7) at 30° roll: thrust tilts towards −y (right side down).
    x = hover_state(af)
    x[dyn.IDX_Q:dyn.IDX_Q + 4] = quat.from_euler(np.radians(30.0), 0.0, 0.0)
    w = x[dyn.IDX_ROTOR:].copy()
    xdot = dyn.f(0.0, x, w, af)
    g = af.gravity_m_s2
    np.testing.assert_allclose(xdot[3:6], [0.0, -g * 0.5, g * np.cos(np.radians(30.0)) - g], atol=1e-12)


def test_external_wrench_enters_as_force_over_m_and_torque_over_j(af):
    p = dyn.pack_params(af)
    x = hover_state(af)
    w = x[dyn.IDX_ROTOR:].copy()
    base = dyn.derivative(0.0, x, w, p, ZERO3, ZERO3)
    d = dyn.derivative(0.0, x, w, p, np.array([1.0, -2.0, 3.0]), np.array([0.01, 0.02, -0.03]))
    np.testing.assert_allclose(d[3:6] - base[3:6], np.array([1.0, -2.0, 3.0]) / af.mass_kg, atol=1e-12)
    np.testing.assert_allclose(d[10:13] - base[10:13], np.array([0.01, 0.02, -0.03]) / af.inertia_kg_m2,
                               atol=1e-12)


def test_quaternion_kinematics_matches_quaternion_module(af):
    rng = np.random.default_rng(2)
    x = hover_state(af)
    q = quat.normalize(rng.normal(size=4))
    om = rng.normal(size=3)
    x[dyn.IDX_Q:dyn.IDX_Q + 4] = q
    x[dyn.IDX_W:dyn.IDX_W + 3] = om
    xdot = dyn.f(0.0, x, x[dyn.IDX_ROTOR:], af)
    np.testing.assert_allclose(xdot[6:10], quat.kinematics(q, om), atol=1e-15)


def test_gyroscopic_term_sign_against_the_thesis(af):
    """−ω × h_r with h_r = J_r Σ σ_i Ω_i e: ω̇x = +(J_r/J_x) ω_y Ω_thesis.

    The thesis' (B.27) prints −(J_r/J_x) ω_y Ω with Ω = Ω2 + Ω4 − Ω1 − Ω3; with the spins
    that reproduce its yaw row (1, 3 counter-clockwise) the physical sign is the opposite.
    """
    tf = torque_free_airframe(af)
    tf = dataclasses.replace(tf, inertia_kg_m2=af.inertia_kg_m2)   # Jx = Jy: no ω×Jω term here
    p = dyn.pack_params(tf)
    x = np.zeros(dyn.STATE_SIZE)
    x[dyn.IDX_Q] = 1.0
    x[dyn.IDX_W + 1] = 0.7            # ω_y
    w = np.array([400.0, 500.0, 400.0, 500.0])
    x[dyn.IDX_ROTOR:] = w
    xdot = dyn.derivative(0.0, x, w, p, ZERO3, ZERO3)
    omega_thesis = w[1] + w[3] - w[0] - w[2]
    jr, jx = af.rotor_inertia_kg_m2, af.inertia_kg_m2[0]
    assert xdot[10] == pytest.approx(+jr / jx * 0.7 * omega_thesis, rel=1e-12)
    assert xdot[11] == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("rotors", ["off", "spinning"])
def test_torque_free_rotation_conserves_momentum_and_energy(af, rotors):
    tf = torque_free_airframe(af)
    p = dyn.pack_params(tf)
    x = np.zeros(dyn.STATE_SIZE)
    x[dyn.IDX_Q:dyn.IDX_Q + 4] = quat.from_euler(0.3, -0.2, 1.0)
    x[dyn.IDX_W:dyn.IDX_W + 3] = [1.5, -0.4, 2.0]     # near the intermediate axis: tumbling
    if rotors == "spinning":
        x[dyn.IDX_ROTOR:] = [900.0, 300.0, 700.0, 100.0]   # net h_r ≠ 0, held constant
    u = x[dyn.IDX_ROTOR:].copy()
    j = tf.inertia_kg_m2

    def momentum_world(x):
        hz = tf.rotor_inertia_kg_m2 * np.dot(tf.rotor_spin, x[13:])
        h_body = j * x[10:13] + np.array([0.0, 0.0, hz])
        return quat.rotation_matrix(x[6:10]) @ h_body

    def energy(x):
        return 0.5 * np.dot(j * x[10:13], x[10:13])

    h0, e0 = momentum_world(x), energy(x)
    for _ in range(5000):                                # 5 s at 1 kHz
        x = dyn.rk4_step(0.0, x, u, p, 1e-3, ZERO3, ZERO3)
    np.testing.assert_allclose(momentum_world(x), h0, rtol=0, atol=1e-9 * np.linalg.norm(h0))
    assert energy(x) == pytest.approx(e0, rel=1e-9)
    assert np.linalg.norm(x[6:10]) == pytest.approx(1.0, abs=1e-14)


def test_wrong_gyroscopic_sign_would_break_momentum_conservation(af):
    """Guards the test above: flipping the spins in h_r only (thesis sign) must fail it."""
    tf = torque_free_airframe(af)
    p = dyn.pack_params(tf)
    p_flipped = p.copy()
    p_flipped[dyn.P_SPIN:dyn.P_SPIN + 4] *= -1.0          # h_r → −h_r
    x = np.zeros(dyn.STATE_SIZE)
    x[dyn.IDX_Q] = 1.0
    x[dyn.IDX_W:dyn.IDX_W + 3] = [1.5, -0.4, 2.0]
    x[dyn.IDX_ROTOR:] = [900.0, 300.0, 700.0, 100.0]
    u = x[dyn.IDX_ROTOR:].copy()
    hz = tf.rotor_inertia_kg_m2 * np.dot(tf.rotor_spin, u)

    def h_world(x):
        return quat.rotation_matrix(x[6:10]) @ (tf.inertia_kg_m2 * x[10:13] + [0.0, 0.0, hz])

    h0 = h_world(x)
    xa, xb = x.copy(), x.copy()
    for _ in range(2000):
        xa = dyn.rk4_step(0.0, xa, u, p, 1e-3, ZERO3, ZERO3)
        xb = dyn.rk4_step(0.0, xb, u, p_flipped, 1e-3, ZERO3, ZERO3)
    assert np.linalg.norm(h_world(xa) - h0) < 1e-9
    assert np.linalg.norm(h_world(xb) - h0) > 1e-3


def test_quaternion_norm_is_kept(af):
    p = dyn.pack_params(af)
    x = hover_state(af)
    x[dyn.IDX_W:dyn.IDX_W + 3] = [20.0, -15.0, 10.0]
    u = x[dyn.IDX_ROTOR:].copy()
    for _ in range(20000):
        x = dyn.rk4_step(0.0, x, u, p, 1e-3, ZERO3, ZERO3)
        assert abs(np.linalg.norm(x[6:10]) - 1.0) < 1e-14


def test_rotor_first_order_response(af):
    p = dyn.pack_params(af)
    x = hover_state(af)
    x[dyn.IDX_ROTOR:] = 300.0
    u = np.array([600.0, 500.0, 400.0, 300.0])
    dt = 1e-3
    n = int(round(1.0 / af.motor_bandwidth_1_s / dt))      # 1/K_m = 50 ms
    for _ in range(n):
        x = dyn.rk4_step(0.0, x, u, p, dt, ZERO3, ZERO3)
    expected = 300.0 + (u - 300.0) * (1.0 - np.exp(-1.0))    # 63.2 % of the step
    np.testing.assert_allclose(x[dyn.IDX_ROTOR:], expected, rtol=1e-9)


def test_rotor_limits(af):
    p = dyn.pack_params(af)
    x = hover_state(af)
    u = np.array([10 * af.rotor_speed_max_rad_s, -500.0, af.rotor_speed_max_rad_s, 0.0])
    for _ in range(2000):                                     # 40 time constants
        x = dyn.rk4_step(0.0, x, u, p, 1e-3, ZERO3, ZERO3)
    w = x[dyn.IDX_ROTOR:]
    assert w[0] == pytest.approx(af.rotor_speed_max_rad_s, rel=1e-12)
    assert w[1] == pytest.approx(0.0, abs=1e-9) and w[1] >= 0.0
    assert w[2] == pytest.approx(af.rotor_speed_max_rad_s, rel=1e-12)
    assert w[3] == pytest.approx(0.0, abs=1e-9) and w[3] >= 0.0


def test_free_fall_is_exact(af):
    p = dyn.pack_params(af)
    x = np.zeros(dyn.STATE_SIZE)
    x[dyn.IDX_Q] = 1.0
    u = np.zeros(4)
    for _ in range(1000):
        x = dyn.rk4_step(0.0, x, u, p, 1e-3, ZERO3, ZERO3)
    assert x[2] == pytest.approx(-0.5 * af.gravity_m_s2, abs=1e-9)
    assert x[5] == pytest.approx(-af.gravity_m_s2, abs=1e-9)


def _manoeuvre(af):
    """Piecewise-constant rotor commands (changing every 50 ms) exciting all axes."""
    h = af.hover_rotor_speed_rad_s
    rng = np.random.default_rng(7)
    return [h * (1.0 + rng.uniform(-0.15, 0.15, 4)) for _ in range(8)], 0.05


def _integrate_rk4(af, x0, cmds, seg_s, dt):
    p = dyn.pack_params(af)
    x = x0.copy()
    n = int(round(seg_s / dt))
    t = 0.0
    for u in cmds:
        for _ in range(n):
            x = dyn.rk4_step(t, x, u, p, dt, ZERO3, ZERO3)
            t += dt
    return x


def test_rk4_matches_solve_ivp(af):
    x0 = hover_state(af)
    x0[dyn.IDX_W:dyn.IDX_W + 3] = [0.3, -0.2, 0.5]
    cmds, seg = _manoeuvre(af)
    x_ref = x0.copy()
    for i, u in enumerate(cmds):
        # Restart at each command change: the input is discontinuous there.
        sol = solve_ivp(lambda t, x: dyn.f(t, x, u, af), (i * seg, (i + 1) * seg), x_ref,
                        method="DOP853", rtol=1e-10, atol=1e-12)
        x_ref = sol.y[:, -1]
    x_ref[6:10] /= np.linalg.norm(x_ref[6:10])
    x = _integrate_rk4(af, x0, cmds, seg, 1e-3)
    # The manoeuvre really moved the vehicle (else the comparison proves little).
    assert np.linalg.norm(x_ref[10:13] - x0[10:13]) > 0.5
    assert np.linalg.norm(x_ref[0:6] - x0[0:6]) > 0.1
    np.testing.assert_allclose(x[:13], x_ref[:13], rtol=0, atol=1e-8)
    np.testing.assert_allclose(x[13:], x_ref[13:], rtol=1e-9)


def test_rk4_is_fourth_order(af):
    x0 = hover_state(af)
    x0[dyn.IDX_W:dyn.IDX_W + 3] = [0.3, -0.2, 0.5]
    cmds, seg = _manoeuvre(af)
    ref = _integrate_rk4(af, x0, cmds, seg, 1.25e-4)
    e1 = np.linalg.norm((_integrate_rk4(af, x0, cmds, seg, 2e-3) - ref)[:13])
    e2 = np.linalg.norm((_integrate_rk4(af, x0, cmds, seg, 1e-3) - ref)[:13])
    assert 12.0 < e1 / e2 < 20.0                              # 2⁴ = 16


def test_specific_force(af):
    p = dyn.pack_params(af)
    x = hover_state(af)
    np.testing.assert_allclose(dyn.specific_force_body(x, p), [0.0, 0.0, af.gravity_m_s2], rtol=1e-12)
    # Tilted: the accelerometer still reads thrust/m along body z.
    x[6:10] = quat.from_euler(0.4, -0.3, 1.2)
    np.testing.assert_allclose(dyn.specific_force_body(x, af), [0.0, 0.0, af.gravity_m_s2], atol=1e-12)
    # An external world-frame force appears rotated into the body.
    fw = np.array([1.0, 0.5, -0.2])
    expected = quat.rotation_matrix(x[6:10]).T @ fw / af.mass_kg + [0.0, 0.0, af.gravity_m_s2]
    np.testing.assert_allclose(dyn.specific_force_body(x, p, fw), expected, atol=1e-12)
    # Free fall, rotors off: zero.
    x[13:] = 0.0
    np.testing.assert_allclose(dyn.specific_force_body(x, p), 0.0, atol=1e-15)


def test_specific_force_equals_acceleration_minus_gravity(af):
    rng = np.random.default_rng(3)
    p = dyn.pack_params(af)
    x = hover_state(af)
    x[6:10] = quat.normalize(rng.normal(size=4))
    x[13:] = rng.uniform(300, 700, 4)
    fw = rng.normal(size=3)
    xdot = dyn.derivative(0.0, x, x[13:], p, fw, ZERO3)
    acc_body = quat.rotation_matrix(x[6:10]).T @ (xdot[3:6] + [0.0, 0.0, af.gravity_m_s2])
    np.testing.assert_allclose(dyn.specific_force_body(x, p, fw), acc_body, atol=1e-12)


def test_rigid_body_model_agrees_with_full_model(af):
    rng = np.random.default_rng(4)
    no_jr = dataclasses.replace(af, rotor_inertia_kg_m2=0.0)
    p = dyn.pack_params(no_jr)
    a = af.allocation_matrix()
    for _ in range(5):
        x = hover_state(af)
        x[6:10] = quat.normalize(rng.normal(size=4))
        x[10:13] = rng.normal(size=3)
        w = rng.uniform(300, 700, 4)
        x[13:] = w
        full = dyn.derivative(0.0, x, w, p, ZERO3, ZERO3)
        rb = dyn.rigid_body_f(0.0, x[:13], a @ (w * w), no_jr)
        assert rb.shape == (dyn.RIGID_STATE_SIZE,)
        np.testing.assert_allclose(rb, full[:13], rtol=1e-12, atol=1e-12)


def test_linearize_at_hover(af):
    x = hover_state(af)[:13]
    u = np.array([af.mass_kg * af.gravity_m_s2, 0.0, 0.0, 0.0])
    a, b = dyn.linearize(dyn.rigid_body_f, 0.0, x, u, af)
    g = af.gravity_m_s2
    assert a[3, 8] == pytest.approx(2.0 * g, rel=1e-6)       # ẍ from q2 (pitch)
    assert a[4, 7] == pytest.approx(-2.0 * g, rel=1e-6)      # ÿ from q1 (roll)
    assert a[7, 10] == pytest.approx(0.5, rel=1e-6)          # q̇1 from ωx
    assert b[5, 0] == pytest.approx(1.0 / af.mass_kg, rel=1e-6)
    np.testing.assert_allclose(np.diag(b[10:13, 1:4]), 1.0 / af.inertia_kg_m2, rtol=1e-6)
    a17, b17 = dyn.linearize(dyn.f, 0.0, hover_state(af), np.full(4, af.hover_rotor_speed_rad_s), af)
    assert a17.shape == (17, 17) and b17.shape == (17, 4)
    np.testing.assert_allclose(np.diag(b17[13:]), af.motor_bandwidth_1_s, rtol=1e-6)


def test_rotor_reaction_torque_option(af):
    x = hover_state(af)
    u = x[13:].copy()
    u[[1, 3]] += 50.0                      # clockwise rotors speed up: positive yaw
    off = dyn.f(0.0, x, u, dyn.pack_params(af))
    on = dyn.f(0.0, x, u, dyn.pack_params(af, rotor_reaction_torque=True))
    wdot = off[13:]
    expected = -af.rotor_inertia_kg_m2 * np.dot(af.rotor_spin, wdot) / af.inertia_kg_m2[2]
    assert off[12] == pytest.approx(0.0, abs=1e-12)          # drag unchanged until Ω moves
    assert on[12] == pytest.approx(expected, rel=1e-12)
    assert on[12] > 0.0                                      # same sign as the drag yaw torque
    np.testing.assert_array_equal(on[:12], off[:12])


def test_f_accepts_airframe_and_packed_params(af):
    x = hover_state(af)
    x[10:13] = [0.1, 0.2, 0.3]
    u = np.full(4, 500.0)
    np.testing.assert_array_equal(dyn.f(0.0, x, u, af), dyn.f(0.0, x, u, dyn.pack_params(af)))
    assert dyn.packed_params(af) is dyn.packed_params(af)
    assert not dyn.packed_params(af).flags.writeable
    heavy = af.scaled(1.3, 1.3)
    assert dyn.packed_params(heavy)[dyn.P_MASS] == pytest.approx(0.65)


def test_torque_disturbance_kernel_values():
    # (3.27), (3.28) evaluated by hand.
    assert dyn.torque_disturbance_nm(1, 0.0) == pytest.approx(0.01)
    assert dyn.torque_disturbance_nm(2, 0.0) == pytest.approx(0.2)
    assert dyn.torque_disturbance_nm(0, 3.0) == 0.0
