"""LQR about hover (onboard/control/lqr.py, thesis Section 6.4, (6.21)–(6.23))."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from onboard.config import ConfigError
from onboard.control import CONTROLLERS, make_controller
from onboard.control.lqr import FAMILIES, GAINS_FILE, LqrHover, hover_model, hover_point, load_gains
from onboard.control.types import Reference, VehicleState
from onboard.model import dynamics as dyn
from onboard.model import quaternion as quat
from onboard.model.airframe import load_airframe
from onboard.model.mixer import mix
from sim_vehicle.vehicle.plant import Plant, initial_state

AF = load_airframe()
MG = AF.mass_kg * AF.gravity_m_s2
KEEP = [i for i in range(13) if i != 6]


def hover_state(**kw) -> VehicleState:
    s = VehicleState(t_s=0.0, position_m=np.zeros(3), velocity_m_s=np.zeros(3),
                     quaternion=np.array([1.0, 0.0, 0.0, 0.0]), angular_velocity_rad_s=np.zeros(3))
    for k, v in kw.items():
        setattr(s, k, np.asarray(v, dtype=float))
    return s


@pytest.fixture(scope="module")
def ctrl():
    return LqrHover(AF)


def test_registered():
    assert CONTROLLERS["lqr"] is LqrHover
    assert make_controller("lqr", AF).gains.family == "hover"


@pytest.mark.parametrize("family", FAMILIES)
def test_gain_is_the_care_solution_and_closed_loop_is_hurwitz(family):
    c = LqrHover(AF, family)
    g = load_gains(family)
    p = scipy.linalg.solve_continuous_are(c.a, c.b, np.diag(g.q_diag), np.diag(g.r_diag))
    k = np.linalg.inv(np.diag(g.r_diag)) @ c.b.T @ p            # (6.23)
    np.testing.assert_allclose(c.k, k, rtol=1e-9, atol=1e-12)
    assert c.k.shape == (4, 12)
    assert np.all(np.linalg.eigvals(c.a - c.b @ c.k).real < 0.0)


def test_model_is_the_jacobian_of_the_plant_function():
    a, b = hover_model(AF)
    x0, u0 = hover_point(AF)
    # Independent one-sided differences of the same function the plant integrates.
    h = 1e-5
    f0 = dyn.rigid_body_f(0.0, x0, u0, AF)
    a_fd = np.column_stack([(dyn.rigid_body_f(0.0, x0 + h * e, u0, AF) - f0) / h for e in np.eye(13)])
    b_fd = np.column_stack([(dyn.rigid_body_f(0.0, x0, u0 + h * e, AF) - f0) / h for e in np.eye(4)])
    np.testing.assert_allclose(a, a_fd[np.ix_(KEEP, KEEP)], atol=1e-4)
    np.testing.assert_allclose(b, b_fd[KEEP], atol=1e-4)
    np.testing.assert_allclose(f0, 0.0, atol=1e-12)          # hover is an equilibrium
    # The structure of (6.21) with the sign of (6.1)/(B.12): v̇x = 2 g q2, v̇y = −2 g q1.
    g, m = AF.gravity_m_s2, AF.mass_kg
    assert a[3, 7] == pytest.approx(2 * g) and a[4, 6] == pytest.approx(-2 * g)
    np.testing.assert_allclose(a[6:9, 9:12], 0.5 * np.eye(3), atol=1e-9)
    np.testing.assert_allclose(a[0:3, 3:6], np.eye(3), atol=1e-9)
    assert b[5, 0] == pytest.approx(1 / m)
    np.testing.assert_allclose(np.diag(b[9:12, 1:4]), 1 / AF.inertia_kg_m2, rtol=1e-6)


def test_exact_hover_command_at_the_reference(ctrl):
    cmd = ctrl.compute(hover_state(), Reference(t_s=0.0))
    assert cmd.thrust_n == MG
    assert np.all(cmd.torque_body_nm == 0.0)
    # Same at a displaced, yawed hover reference with the state on it (q ≡ −q too).
    yaw = 0.7
    qy = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    ref = Reference(t_s=0.0, position_m=np.array([1.0, -2.0, 3.0]), yaw_rad=yaw)
    for q in (qy, -qy):
        cmd = ctrl.compute(hover_state(position_m=[1.0, -2.0, 3.0], quaternion=q), ref)
        assert cmd.thrust_n == pytest.approx(MG, abs=1e-12)
        np.testing.assert_allclose(cmd.torque_body_nm, 0.0, atol=1e-12)


def test_restoring_signs(ctrl):
    ref = Reference(t_s=0.0)
    # x error +0.1 m: negative pitch torque (about body y, left) tilts body z toward −x.
    tau = ctrl.compute(hover_state(position_m=[0.1, 0, 0]), ref).torque_body_nm
    assert tau[1] < 0.0 and abs(tau[0]) < 1e-12
    tilt = quat.rotation_matrix(quat.from_euler(0.0, math.copysign(0.01, tau[1]), 0.0)) @ [0, 0, 1]
    assert tilt[0] < 0.0
    # y error +0.1 m (west): positive roll torque tilts body z toward −y.
    tau = ctrl.compute(hover_state(position_m=[0, 0.1, 0]), ref).torque_body_nm
    assert tau[0] > 0.0 and abs(tau[1]) < 1e-12
    tilt = quat.rotation_matrix(quat.from_euler(math.copysign(0.01, tau[0]), 0.0, 0.0)) @ [0, 0, 1]
    assert tilt[1] < 0.0
    # Too high: less thrust; too low: more.
    assert ctrl.compute(hover_state(position_m=[0, 0, 0.1]), ref).thrust_n < MG
    assert ctrl.compute(hover_state(position_m=[0, 0, -0.1]), ref).thrust_n > MG
    # Rolled right (positive roll): negative roll torque. Yawed left of ψ_ref: negative yaw torque.
    assert ctrl.compute(hover_state(quaternion=quat.from_euler(0.1, 0, 0)), ref).torque_body_nm[0] < 0.0
    assert ctrl.compute(hover_state(quaternion=quat.from_euler(0, 0, 0.1)), ref).torque_body_nm[2] < 0.0
    # With the reference yawed by 90°, a world +y error is a body-x error: pitch torque < 0.
    qy = quat.from_euler(0, 0, math.pi / 2)
    tau = ctrl.compute(hover_state(position_m=[0, 0.1, 0], quaternion=qy),
                       Reference(t_s=0.0, yaw_rad=math.pi / 2)).torque_body_nm
    assert tau[1] < 0.0 and abs(tau[0]) < 1e-9


def test_thrust_is_clipped(ctrl):
    f_max = 4 * AF.thrust_coeff_n_per_rad_s2 * AF.rotor_speed_max_rad_s ** 2
    f_min = 4 * AF.thrust_coeff_n_per_rad_s2 * AF.rotor_speed_min_rad_s ** 2
    assert ctrl.compute(hover_state(position_m=[0, 0, -100.0]), Reference(t_s=0.0)).thrust_n == f_max
    assert ctrl.compute(hover_state(position_m=[0, 0, 100.0]), Reference(t_s=0.0)).thrust_n == f_min


def test_acceleration_feedforward():
    ref = Reference(t_s=0.0, acceleration_m_s2=np.array([0.0, 0.0, 1.0]))
    on = LqrHover(AF, "hover").compute(hover_state(), ref)
    off = LqrHover(AF, "thesis").compute(hover_state(), ref)
    assert on.thrust_n == pytest.approx(MG + AF.mass_kg * 1.0)
    assert off.thrust_n == MG
    # A forward acceleration reference asks for a nose-down (positive pitch) torque.
    tau = LqrHover(AF, "hover").compute(hover_state(), Reference(t_s=0.0, acceleration_m_s2=np.array([1.0, 0, 0])))
    assert tau.torque_body_nm[1] > 0.0


def _write(tmp_path, text):
    p = tmp_path / "lqr.toml"
    p.write_text(text)
    return p


def test_bad_weights_are_refused(tmp_path):
    good = GAINS_FILE.read_text()
    assert load_gains("thesis").r_diag.tolist() == [1.0, 10.0, 10.0, 10.0]
    with pytest.raises(ConfigError, match="unknown gain family"):
        load_gains("nope")
    cases = {
        "r_thrust = 1.0                       # 1/N²": ("r_thrust = 0.0", "hover.r_thrust"),
        "q_position = [4.0, 4.0, 100.0]": ("q_position = [4.0, 0.0, 100.0]", "hover.q_position"),
        "q_rate = [6.0, 6.0, 0.01]": ("q_rate = [6.0, -1.0, 0.01]", "hover.q_rate"),
        "r_torque = [2400.0, 2400.0, 25.0]": ("r_torque = [2400.0, 2400.0]", "hover.r_torque"),
        "acceleration_feedforward = true": ("acceleration_feedforward = 1", "hover.acceleration_feedforward"),
    }
    for old, (new, key) in cases.items():
        assert old in good
        path = _write(tmp_path, good.replace(old, new, 1))
        with pytest.raises(ConfigError) as exc:
            load_gains("hover", path)
        assert exc.value.key == key and str(path) in str(exc.value)
    path = _write(tmp_path, good.replace("r_thrust = 1.0 ", "r_thrust = 1.0\nq_typo = 1.0\n#", 1))
    with pytest.raises(ConfigError, match="unknown key"):
        load_gains("hover", path)


def test_closed_loop_on_the_truth_plant(ctrl):
    """50 Hz LQR on the 17-state plant (rotor lag, gyroscopic terms) from a 0.2 m offset."""
    x0 = initial_state(AF, position_m=(0.2, -0.2, 0.2), rotors="hover")
    plant = Plant(AF, x0, ground_z_m=None)
    ref = Reference(t_s=0.0)
    ctrl.reset()
    for _ in range(5 * 50):
        x = plant.x
        st = VehicleState(t_s=plant.t_s, position_m=x[0:3], velocity_m_s=x[3:6], quaternion=x[6:10],
                          angular_velocity_rad_s=x[10:13], rotor_speed_rad_s=x[13:17])
        cmd = ctrl.compute(st, ref)
        plant.advance(20, mix(cmd.thrust_n, cmd.torque_body_nm, AF))
    assert plant.t_s == pytest.approx(5.0)
    assert np.linalg.norm(plant.x[0:3]) < 0.02
    assert np.linalg.norm(plant.x[3:6]) < 0.05
