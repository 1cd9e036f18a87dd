"""PD² attitude law (onboard/control/pd2.py, thesis eq. (5.32), docs/control-ibs-pd2.md §1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.config import ConfigError
from onboard.control import CONTROLLERS, make_controller
from onboard.control.hinf_quat import load_gains as load_hinf
from onboard.control.pd2 import GAINS_FILE, Pd2Attitude, load_gains
from onboard.control.types import Reference, VehicleState
from onboard.model import quaternion as quat
from onboard.model.airframe import load_airframe
from onboard.model.mixer import mix
from sim_vehicle.vehicle.plant import Plant, initial_state

AF = load_airframe()
JX, JY, JZ = AF.inertia_kg_m2


def state(q=(1.0, 0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0), rotors=None) -> VehicleState:
    return VehicleState(t_s=0.0, position_m=np.zeros(3), velocity_m_s=np.zeros(3),
                        quaternion=np.array(q, dtype=float), angular_velocity_rad_s=np.array(w, dtype=float),
                        rotor_speed_rad_s=None if rotors is None else np.array(rotors, dtype=float))


@pytest.fixture(scope="module")
def ctrl():
    return Pd2Attitude(AF)


def test_registered_and_thrust_is_hover(ctrl):
    assert CONTROLLERS["pd2"] is Pd2Attitude
    assert make_controller("pd2", AF).gains.family == "attitude"
    cmd = ctrl.compute(state(q=quat.from_euler(0.3, -0.2, 0.5)), Reference(t_s=0.0))
    assert cmd.thrust_n == pytest.approx(AF.mass_kg * AF.gravity_m_s2)


def test_law_against_hand_arithmetic(ctrl):
    """(5.32) read as τ = ω×Jω + G + (μ3 + μ2μ1) q̃ + μ1 J q̃̇ + μ2 ω̃, worked out by hand."""
    g = ctrl.gains
    m1, m2, m3 = g.mu1, g.mu2, g.mu3
    a = 0.1                                             # vehicle rolled by 2a = 0.2 rad
    c, s = math.cos(a), math.sin(a)
    q = [c, s, 0.0, 0.0]
    w = [0.5, -0.2, 0.3]
    # q̃ = q⁻¹ ⊗ identity = [c, −s, 0, 0]; ω_d = 0 so ω̃ = −ω = [−0.5, 0.2, −0.3].
    e = [-s, 0.0, 0.0]
    wt = [-0.5, 0.2, -0.3]
    # q̃ × ω̃ = (0·(−0.3) − 0·0.2, 0·(−0.5) − (−s)(−0.3), (−s)(0.2) − 0·(−0.5)) = (0, −0.3 s, −0.2 s)
    # q̃̇ = ½ (q̃0 ω̃ − q̃ × ω̃)
    ed = [0.5 * (c * -0.5 - 0.0), 0.5 * (c * 0.2 + 0.3 * s), 0.5 * (c * -0.3 + 0.2 * s)]
    # Jω = (0.5 Jx, −0.2 Jy, 0.3 Jz); ω × Jω = (−0.2·0.3 Jz + 0.3·0.2 Jy, 0.3·0.5 Jx − 0.5·0.3 Jz,
    #                                            −0.5·0.2 Jy + 0.2·0.5 Jx)
    wjw = [0.06 * (JY - JZ), 0.15 * (JX - JZ), 0.1 * (JX - JY)]
    J = [JX, JY, JZ]
    expect = [wjw[i] + (m3 + m2[i] * m1[i]) * e[i] + m1[i] * J[i] * ed[i] + m2[i] * wt[i] for i in range(3)]
    tau = ctrl.compute(state(q=q, w=w), Reference(t_s=0.0)).torque_body_nm
    np.testing.assert_allclose(tau, expect, rtol=1e-12, atol=1e-15)
    # q ≡ −q: the same attitude, the same torque.
    np.testing.assert_allclose(ctrl.compute(state(q=[-x for x in q], w=w), Reference(t_s=0.0)).torque_body_nm,
                               expect, rtol=1e-12, atol=1e-15)


def test_error_rate_is_the_derivative_of_the_error(ctrl):
    """The q̃̇ used by the law is d/dt vec(q⁻¹ ⊗ q_d), checked by a finite difference."""
    q_d = quat.from_euler(0.1, 0.2, -0.3)
    w_d = np.array([0.3, -0.1, 0.2])
    q = quat.from_euler(-0.2, 0.1, 0.4)
    w = np.array([0.4, 0.5, -0.6])
    h = 1e-6
    q2 = quat.normalize(q + h * quat.kinematics(q, w))
    qd2 = quat.normalize(q_d + h * quat.kinematics(q_d, w_d))
    fd = (quat.error(qd2, q2)[1:] - quat.error(q_d, q)[1:]) / h
    e = quat.error(q_d, q)
    wt = quat.rotation_matrix(e) @ w_d - w
    ed = 0.5 * (e[0] * wt - np.cross(e[1:], wt))
    np.testing.assert_allclose(ed, fd, atol=1e-5)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_restoring_signs(ctrl, axis):
    ang = [0.0, 0.0, 0.0]
    ang[axis] = 0.2
    tau = ctrl.compute(state(q=quat.from_euler(*ang)), Reference(t_s=0.0)).torque_body_nm
    assert tau[axis] < 0.0                      # tilted/yawed positively: pushed back
    w = [0.0, 0.0, 0.0]
    w[axis] = 1.0
    tau = ctrl.compute(state(w=w), Reference(t_s=0.0)).torque_body_nm
    assert tau[axis] < 0.0                      # spinning: damped


def test_linearisation_equals_the_hinf_attitude_loop(ctrl):
    """Gain rule of pd2.toml: stiffness μ3 + μ1μ2 = K_q and damping μ2 + μ1 J/2 = K_ω per axis."""
    g, h = ctrl.gains, load_hinf("attitude")
    J = AF.inertia_kg_m2
    np.testing.assert_allclose(g.mu3 + g.mu1 * g.mu2, h.k_q, rtol=2e-4)
    np.testing.assert_allclose(g.mu2 + g.mu1 * J / 2, h.k_omega, rtol=2e-4)
    eps = 1e-5
    for i in range(3):
        # Small error about axis i (q̃_i = −ε): slope −τ_i/ε ≈ K_q.
        v = np.zeros(3)
        v[i] = eps
        tau = ctrl.compute(state(q=quat.normalize(np.r_[1.0, v])), Reference(t_s=0.0)).torque_body_nm
        assert -tau[i] / eps == pytest.approx(h.k_q[i], rel=1e-3)
        tau = ctrl.compute(state(w=v), Reference(t_s=0.0)).torque_body_nm
        assert -tau[i] / eps == pytest.approx(h.k_omega[i], rel=1e-3)


def test_gyroscopic_and_coriolis_terms_cancel_the_plant(ctrl):
    w = np.array([0.7, -0.4, 0.2])
    rotors = np.array([500.0, 450.0, 480.0, 430.0])
    tau = ctrl.compute(state(w=w, rotors=rotors), Reference(t_s=0.0)).torque_body_nm
    tau0 = ctrl.compute(state(w=w), Reference(t_s=0.0)).torque_body_nm
    h_r = AF.rotor_inertia_kg_m2 * float(AF.rotor_spin @ rotors)
    np.testing.assert_allclose(tau - tau0, np.cross(w, [0, 0, h_r]), atol=1e-15)
    # At zero error, the remaining torque with ω = ω_d... : pure ω×Jω when the rate error vanishes.
    q_d = np.array([1.0, 0, 0, 0])
    tau = ctrl.compute(state(w=w), Reference(t_s=0.0, quaternion=q_d, angular_velocity_rad_s=w)).torque_body_nm
    np.testing.assert_allclose(tau, np.cross(w, AF.inertia_kg_m2 * w), atol=1e-15)


def test_closed_loop_on_the_truth_plant(ctrl):
    """50 Hz PD² on the 17-state plant from roll 20°, pitch −15°, yaw 30°: settles."""
    q0 = quat.from_euler(math.radians(20), math.radians(-15), math.radians(30))
    plant = Plant(AF, initial_state(AF, position_m=(0.0, 0.0, 10.0), quaternion=q0, rotors="hover"), ground_z_m=None)
    ref = Reference(t_s=0.0)
    for _ in range(4 * 50):
        x = plant.x
        st = VehicleState(t_s=plant.t_s, position_m=x[0:3], velocity_m_s=x[3:6], quaternion=x[6:10],
                          angular_velocity_rad_s=x[10:13], rotor_speed_rad_s=x[13:17])
        cmd = ctrl.compute(st, ref)
        plant.advance(20, mix(cmd.thrust_n, cmd.torque_body_nm, AF))
    e = quat.error(np.array([1.0, 0, 0, 0]), plant.x[6:10])
    assert np.linalg.norm(e[1:]) < 0.01
    assert np.linalg.norm(plant.x[10:13]) < 0.05


def test_bad_gain_files_are_refused(tmp_path):
    good = GAINS_FILE.read_text()
    with pytest.raises(ConfigError, match="unknown gain family"):
        load_gains("nope")
    cases = {
        "mu3 = 0.07 ": ("mu3 = 0.0 ", "attitude.mu3"),
        "mu1 = [8.3167, 8.3167, 1.2953]": ("mu1 = [8.3167, -1.0, 1.2953]", "attitude.mu1"),
        "mu2 = [0.051703, 0.051703, 0.019301]": ("mu2 = [0.051703, 0.051703]", "attitude.mu2"),
    }
    for old, (new, key) in cases.items():
        assert old in good
        p = tmp_path / "pd2.toml"
        p.write_text(good.replace(old, new, 1))
        with pytest.raises(ConfigError) as exc:
            load_gains("attitude", p)
        assert exc.value.key == key and str(p) in str(exc.value)
    p = tmp_path / "pd2.toml"
    p.write_text(good.replace("mu3 = 0.07 ", "mu4 = 1.0\nmu3 = 0.07 ", 1))
    with pytest.raises(ConfigError, match="unknown key"):
        load_gains("attitude", p)
