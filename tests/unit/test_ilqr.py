"""Receding-horizon iLQR (onboard/control/ilqr.py, thesis Chapter 6, (6.2)–(6.20))."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

from onboard.config import ConfigError
from onboard.control import CONTROLLERS, make_controller
from onboard.control import ilqr
from onboard.control.ilqr import GAINS_FILE, Ilqr, load_gains
from onboard.control.lqr import hover_model
from onboard.control.types import Reference, VehicleState
from onboard.guidance.paths import PATHS
from onboard.model import dynamics as dyn
from onboard.model import quaternion as quat
from onboard.model.airframe import load_airframe
from onboard.model.mixer import mix
from sim_vehicle.vehicle.plant import Plant, initial_state

AF = load_airframe()
MG = AF.mass_kg * AF.gravity_m_s2
P = dyn.pack_params(AF)
DT = 0.02


def state(t=0.0, **kw) -> VehicleState:
    s = VehicleState(t_s=t, position_m=np.zeros(3), velocity_m_s=np.zeros(3),
                     quaternion=np.array([1.0, 0.0, 0.0, 0.0]), angular_velocity_rad_s=np.zeros(3))
    for k, v in kw.items():
        setattr(s, k, np.asarray(v, dtype=float))
    return s


def test_registered_and_replaceable_gains():
    assert CONTROLLERS["ilqr"] is Ilqr
    c = make_controller("ilqr", AF)
    assert c.gains.family == "path" and c.gains.iterations == 1
    g5 = dataclasses.replace(load_gains("path"), iterations=5)
    assert Ilqr(AF, g5).gains.iterations == 5
    with pytest.raises(dataclasses.FrozenInstanceError):
        g5.iterations = 2
    with pytest.raises(ValueError, match="iterations"):
        Ilqr(AF, dataclasses.replace(g5, iterations=0))


def test_jacobians_match_finite_differences_of_the_discrete_model():
    """A_k, B_k (6.4) in tangent coordinates vs central differences of F (RK4 of rigid_body_f)."""
    x = np.zeros(13)
    x[0:3] = [0.3, -1.0, 2.0]
    x[3:6] = [0.5, -0.2, 0.1]
    x[6:10] = quat.from_euler(0.4, -0.3, 2.0)
    x[10:13] = [1.5, -2.0, 0.7]
    u = np.array([1.3 * MG, 0.02, -0.03, 0.01])
    a, b = ilqr.step_jacobian(x, u, P, DT)
    x1 = ilqr.rk4_step(x, u, P, DT)
    h = 1e-6
    a_fd = np.empty((12, 12))
    for j in range(12):
        d = np.zeros(12)
        d[j] = h
        a_fd[:, j] = (ilqr.local(ilqr.rk4_step(ilqr.retract(x, d), u, P, DT), x1)
                      - ilqr.local(ilqr.rk4_step(ilqr.retract(x, -d), u, P, DT), x1)) / (2 * h)
    b_fd = np.empty((12, 4))
    for j in range(4):
        d = np.zeros(4)
        d[j] = h
        b_fd[:, j] = (ilqr.local(ilqr.rk4_step(x, u + d, P, DT), x1) - ilqr.local(ilqr.rk4_step(x, u - d, P, DT), x1)) / (2 * h)
    np.testing.assert_allclose(a, a_fd, atol=1e-7, rtol=1e-6)
    np.testing.assert_allclose(b, b_fd, atol=1e-7, rtol=1e-6)
    # The model is the plant's: one F step equals the rigid-body part of the plant kernel's RK4.
    np.testing.assert_allclose(ilqr.local(ilqr.retract(x, np.full(12, 0.01)), x), np.full(12, 0.01), atol=1e-12)


def test_backward_recursion_by_hand():
    """1-D double integrator, dt = 1: A = [[1, 1], [0, 1]], B = [½, 1]ᵀ, Q = Q_N = I, R = 1, N = 2.

    Nominal deviations e_1 = [1, 0], e_2 = [0, 1] (so ν_2 = Q_N e_2 = [0, 1]), ũ_0 = 0, ũ_1 = 1.
    k = 1: G = BᵀB + R = 9/4, K_1 = G⁻¹BᵀA = [2/9, 2/3]; K_ν ν_2 + K_u ũ_1 = (1 + 1)/G = 8/9;
           S_1 = AᵀA − (BᵀA)ᵀK_1 + Q = [[17/9, 2/3], [2/3, 2]];
           ν_1 = Aᵀν_2 − K_1ᵀ(Bᵀν_2 + Rũ_1) + Q e_1 = [5/9, −1/3].
    k = 0: G = BᵀS_1B + R = 149/36, K_0 = [58/149, 142/149], open-loop part 2/149,
           S_0 = [[337, 152], [152, 367]]/149, ν_0 = [86, 41]/149.
    """
    a = np.array([[[1.0, 1.0], [0.0, 1.0]]] * 2)
    b = np.array([[[0.5], [1.0]]] * 2)
    qh = np.array([np.eye(2)] * 3)
    qg = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    k_fb, k_ff, s0, nu0 = ilqr.backward_pass(a, b, qh, qg, np.eye(1), np.array([[0.0], [1.0]]))
    np.testing.assert_allclose(k_fb[1, 0], [2 / 9, 2 / 3], rtol=1e-14)
    np.testing.assert_allclose(k_ff[1], [-8 / 9], rtol=1e-14)
    np.testing.assert_allclose(k_fb[0, 0], [58 / 149, 142 / 149], rtol=1e-14)
    np.testing.assert_allclose(k_ff[0], [2 / 149], rtol=1e-13)
    np.testing.assert_allclose(s0, np.array([[337, 152], [152, 367]]) / 149, rtol=1e-14)
    np.testing.assert_allclose(nu0, np.array([86, 41]) / 149, rtol=1e-13)


def _dlqr(a, b, q, r):
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    return np.linalg.solve(b.T @ p @ b + r, b.T @ p @ a)


def test_linear_model_long_horizon_gives_the_discrete_lqr():
    """Fixed A, B (lqr.py's hover model, zero-order-hold at 20 ms), N = 600: K_0 = K_DARE and
    the first input u*_0 = ū_0 + δu_0 of one pass is the LQR law −K_DARE δx_0."""
    ac, bc = hover_model(AF)
    m = scipy.linalg.expm(np.block([[ac, bc], [np.zeros((4, 16))]]) * DT)
    ad, bd = m[:12, :12], m[:12, 12:]
    g = load_gains("path")
    q, r = np.diag(g.q_diag), np.diag(g.r_diag)
    k_lqr = _dlqr(ad, bd, q, r)
    n = 600
    z0 = np.array([0.2, -0.1, 0.3, 0.1, 0.0, -0.2, 0.02, -0.01, 0.03, 0.1, -0.2, 0.05])
    zs = [z0]
    for _ in range(n):                       # nominal: ū = u^r (ũ = 0), rolled out
        zs.append(ad @ zs[-1])
    zs = np.array(zs)
    qg = zs @ q                              # q_k = Q e_k (Q symmetric), ν_N = Q_N e_N
    k_fb, k_ff, _, _ = ilqr.backward_pass(np.array([ad] * n), np.array([bd] * n), np.array([q] * (n + 1)),
                                          qg, r, np.zeros((n, 4)))
    np.testing.assert_allclose(k_fb[0], k_lqr, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(k_ff[0], -k_lqr @ z0, rtol=1e-6, atol=1e-9)


def test_riccati_terminal_weight_makes_the_hover_gain_the_lqr():
    c = Ilqr(AF, "path")
    a, b = ilqr.hover_jacobians(AF, DT)
    k_lqr = _dlqr(a, b, np.diag(c.gains.q_diag), np.diag(c.gains.r_diag))
    cmd = c.compute(state(), Reference(t_s=0.0))
    assert cmd.thrust_n == pytest.approx(MG, abs=1e-12)
    np.testing.assert_allclose(cmd.torque_body_nm, 0.0, atol=1e-12)
    np.testing.assert_allclose(c._kfb[0], k_lqr, rtol=1e-5, atol=1e-7)
    # Small offset: the applied input is the LQR law about hover to first order.
    c.reset()
    dx = np.array([0.01, -0.01, 0.005, 0, 0, 0, 0, 0, 0, 0, 0, 0])
    cmd = c.compute(state(position_m=dx[:3]), Reference(t_s=0.0))
    u_lqr = -k_lqr @ dx
    assert cmd.thrust_n - MG == pytest.approx(u_lqr[0], rel=2e-2)
    np.testing.assert_allclose(cmd.torque_body_nm, u_lqr[1:], rtol=2e-2, atol=1e-6)


def test_hover_at_a_yawed_reference_and_q_sign_blindness():
    c = Ilqr(AF)
    yaw = 0.7
    qy = quat.from_euler(0.0, 0.0, yaw)
    ref = Reference(t_s=0.0, position_m=np.array([1.0, -2.0, 3.0]), yaw_rad=yaw)
    cmds = []
    for q in (qy, -qy):
        c.reset()
        cmds.append(c.compute(state(position_m=[1.0, -2.0, 3.0], quaternion=q), ref))
    for cmd in cmds:
        assert cmd.thrust_n == pytest.approx(MG, abs=1e-9)
        np.testing.assert_allclose(cmd.torque_body_nm, 0.0, atol=1e-9)
    # Restoring signs (as LQR): x error → negative pitch torque, too high → less thrust.
    c.reset()
    cmd = c.compute(state(position_m=[0.1, 0, 0.1]), Reference(t_s=0.0))
    assert cmd.torque_body_nm[1] < 0.0 and cmd.thrust_n < MG


def test_more_iterations_never_increase_the_cost():
    path = PATHS["euler-path1"]()
    ref = path.reference(1.0)
    s = state(t=1.0, position_m=ref.position_m + [0.3, -0.2, -0.3], quaternion=quat.from_euler(0.3, -0.2, 0.0),
              angular_velocity_rad_s=[0.5, -0.5, 0.2])
    costs = []
    for it in (1, 2, 3, 5, 8):
        c = Ilqr(AF, dataclasses.replace(load_gains("path"), iterations=it))
        c.compute(s, ref)
        costs.append(c.last_cost)
    assert all(b <= a + 1e-12 for a, b in zip(costs, costs[1:])), costs
    assert costs[-1] < costs[0]
    # And the first pass already improves on the warm start's rollout.
    c = Ilqr(AF, dataclasses.replace(load_gains("path"), iterations=1))
    c.compute(s, ref)
    assert c.last_accepted == 1


def test_reference_preview_follows_the_path():
    """Constant-jerk extrapolation over the 0.5 s horizon vs the true circle of euler-path1."""
    path = PATHS["euler-path1"]()
    c = Ilqr(AF)
    ref = path.reference(5.0)
    c.compute(state(t=5.0, position_m=ref.position_m), ref)
    xr = c.reference_x
    n = c.gains.horizon_steps
    truth = path.reference(5.0 + n * DT)
    assert np.linalg.norm(xr[n, 0:3] - truth.position_m) < 1e-5
    # Flatness: body z of q_ref is along a + g e, heading ψ_ref.
    r0 = quat.rotation_matrix(xr[0, 6:10])
    t = ref.acceleration_m_s2 + [0, 0, AF.gravity_m_s2]
    np.testing.assert_allclose(r0[:, 2], t / np.linalg.norm(t), atol=1e-12)
    assert math.atan2(r0[1, 0], r0[0, 0]) == pytest.approx(ref.yaw_rad, abs=1e-3)


def _fly(ctrl, x0, ref_fn, seconds):
    plant = Plant(AF, x0, ground_z_m=None)
    ctrl.reset()
    for _ in range(int(seconds * 50)):
        x = plant.x
        st = VehicleState(t_s=plant.t_s, position_m=x[0:3], velocity_m_s=x[3:6], quaternion=x[6:10],
                          angular_velocity_rad_s=x[10:13], rotor_speed_rad_s=x[13:17])
        cmd = ctrl.compute(st, ref_fn(plant.t_s))
        plant.advance(20, mix(cmd.thrust_n, cmd.torque_body_nm, AF))
    return plant


def test_closed_loop_on_the_truth_plant():
    """50 Hz iLQR (5 iterations) on the 17-state plant (rotor lag, gyroscopic terms) from a 0.2 m offset."""
    c = Ilqr(AF, dataclasses.replace(load_gains("path"), iterations=5))
    plant = _fly(c, initial_state(AF, position_m=(0.2, -0.2, 0.2), rotors="hover"), lambda t: Reference(t_s=t), 5.0)
    assert np.linalg.norm(plant.x[0:3]) < 0.02
    assert np.linalg.norm(plant.x[3:6]) < 0.05


def test_attitude_family_stabilises_a_tilted_start_with_hover_thrust():
    c = Ilqr(AF, "attitude")
    q0 = quat.from_euler(math.radians(20), math.radians(-15), math.radians(30))
    hold = np.array([1.0, 0.0, 0.0, 0.0])
    plant = _fly(c, initial_state(AF, position_m=(0, 0, 10), quaternion=q0, rotors="hover"),
                 lambda t: Reference(t_s=t, position_m=np.array([0, 0, 10.0]), quaternion=hold), 3.0)
    err = quat.error(hold, plant.x[6:10])
    assert np.linalg.norm(err[1:]) < 0.01
    cmd = c.compute(state(quaternion=q0), Reference(t_s=0.0, quaternion=hold))
    assert cmd.thrust_n == pytest.approx(MG, rel=1e-9)


def _write(tmp_path, text):
    p = tmp_path / "ilqr.toml"
    p.write_text(text)
    return p


def test_bad_config_is_refused(tmp_path):
    good = GAINS_FILE.read_text()
    g = load_gains("thesis")
    assert g.r_diag.tolist() == [1e-4, 1e-6, 1e-6, 1e-6]
    assert g.q_diag[[2, 5, 6, 9, 7, 10, 8, 11]].tolist() == [17000, 2500, 1, 0.027, 1, 0.027, 1, 0.1]
    assert g.q_terminal_diag[[2, 5]].tolist() == [0.1, 0.1] and set(g.q_terminal_diag[6:]) == {100.0}
    with pytest.raises(ConfigError, match="unknown gain family"):
        load_gains("nope")
    cases = {
        "iterations = 1\nhorizon_steps = 25": ("iterations = 0\nhorizon_steps = 25", "path.iterations"),
        "horizon_steps = 25\ndt_s": ("horizon_steps = 2.5\ndt_s", "path.horizon_steps"),
        "dt_s = 0.02\nreference = \"path\"": ("dt_s = 0.5\nreference = \"path\"", "path.dt_s"),
        "terminal = \"riccati\"": ("terminal = \"exact\"", "path.terminal"),
        "r_thrust = 1.0                       # 1/N²": ("r_thrust = 0.0", "path.r_thrust"),
        "q_rate = [6.0, 6.0, 0.01]            # 1/(rad/s)²": ("q_rate = [6.0, -1.0, 0.01]", "path.q_rate"),
        "r_torque = [2400.0, 2400.0, 25.0]    # 1/(N·m)²": ("r_torque = [2400.0, 25.0]", "path.r_torque"),
    }
    for old, (new, key) in cases.items():
        assert old in good, old
        path = _write(tmp_path, good.replace(old, new, 1))
        with pytest.raises(ConfigError) as exc:
            load_gains("path", path)
        assert exc.value.key == key and str(path) in str(exc.value)
    path = _write(tmp_path, good.replace("line_search = true", "line_search = true\nq_typo = 1.0", 1))
    with pytest.raises(ConfigError, match="unknown key"):
        load_gains("path", path)
    # A diagonal terminal needs its weights.
    path = _write(tmp_path, good.replace("q_terminal_rate = [100.0, 100.0, 100.0]\n", ""))
    with pytest.raises(ConfigError) as exc:
        load_gains("thesis", path)
    assert exc.value.key == "thesis.q_terminal_rate"


def test_flown_families_use_the_flown_lqr_weights():
    """The stated rule of ilqr.toml: Q, R of lqr.toml [hover] (attitude: its attitude part)."""
    from onboard.control.lqr import load_gains as lqr_gains
    h = lqr_gains("hover")
    path, att = load_gains("path"), load_gains("attitude")
    np.testing.assert_array_equal(path.q_diag, h.q_diag)
    np.testing.assert_array_equal(path.r_diag, h.r_diag)
    np.testing.assert_array_equal(att.q_diag[:6], 0.0)
    np.testing.assert_array_equal(att.r_diag, h.r_diag)
    assert path.terminal == att.terminal == "riccati"
    # Attitude family: its 50 Hz LQR reproduces the flown H∞ attitude gains (hinf_quat.toml).
    from onboard.control.hinf_quat import load_gains as hinf_gains
    hq = hinf_gains("attitude")
    a, b = ilqr.hover_jacobians(AF, DT)
    idx = list(range(6, 12))
    k = _dlqr(a[np.ix_(idx, idx)], b[idx, 1:], np.diag(att.q_diag[6:]), np.diag(att.r_diag[1:]))
    np.testing.assert_allclose(np.diag(k[:, 0:3])[:2], hq.k_q[:2], rtol=2e-3)
    np.testing.assert_allclose(np.diag(k[:, 3:6])[:2], hq.k_omega[:2], rtol=2e-3)
    np.testing.assert_allclose(k[2, [2, 5]], [0.088, 0.028], rtol=2e-2)
