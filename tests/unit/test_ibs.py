"""IBS path controllers (onboard/control/ibs.py, thesis (5.26)–(5.31), docs/control-ibs-pd2.md §2)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from onboard.config import ConfigError
from onboard.control import CONTROLLERS, make_controller
from onboard.control.hinf_quat import HinfQuatAttitude
from onboard.control.ibs import FAMILIES, GAINS_FILE, IbsEuler, IbsQuat, load_gains
from onboard.control.types import Reference, VehicleState
from onboard.model import quaternion as quat
from onboard.model.airframe import load_airframe
from onboard.model.mixer import mix
from sim_vehicle.vehicle.plant import Plant, initial_state

AF = load_airframe()
M, G = AF.mass_kg, AF.gravity_m_s2
F_MAX = 4 * AF.thrust_coeff_n_per_rad_s2 * AF.rotor_speed_max_rad_s ** 2


def st(t=0.0, p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState(t_s=t, position_m=np.array(p, float), velocity_m_s=np.array(v, float),
                        quaternion=np.array(q, float), angular_velocity_rad_s=np.array(w, float))


def test_registered_and_default_families():
    assert CONTROLLERS["ibs-quat"] is IbsQuat and CONTROLLERS["ibs-euler"] is IbsEuler
    assert make_controller("ibs-quat", AF).gains.family == "quat-path"
    assert make_controller("ibs-euler", AF).gains.family == "euler-path"
    assert type(IbsQuat(AF).inner) is HinfQuatAttitude
    from onboard.control.hinf_euler import HinfEulerAttitude
    assert type(IbsEuler(AF).inner) is HinfEulerAttitude


def test_thesis_sets_are_verbatim():
    g = load_gains("quat-path1-thesis")
    assert g.b.tolist() == [0.7, 0.3, 3.0] and g.c.tolist() == [0.03, 0.017, 4.0] and g.k.tolist() == [0.01, 0.04, 0.03]
    g = load_gains("quat-path2-thesis")
    assert g.b.tolist() == [1.0, 1.0, 180.0] and g.c.tolist() == [0.6, 0.6, 1.0] and g.k.tolist() == [0.001] * 3
    g = load_gains("euler-thesis")
    assert g.b.tolist() == [3.0, 4.0, 1.0] and g.c.tolist() == [18.0, 3.4, 1.0] and g.k.tolist() == [0.03, 1.0, 0.6]


def test_flown_family_equals_the_flown_hinf_pid():
    """Rule of ibs.toml: K_P = 1 + k + bc, K_D = b + c, K_I = ck equal the flown H∞ loop (+ x/y K_I)."""
    for fam in ("quat-path", "euler-path"):
        kp, kd, ki = load_gains(fam).pid
        np.testing.assert_allclose(kp, [4, 4, 30], rtol=1e-4)
        np.testing.assert_allclose(kd, [4, 4, 11], rtol=1e-4)
        np.testing.assert_allclose(ki, [0.4, 0.4, 20], rtol=1e-4)


def test_outer_law_against_hand_arithmetic():
    """(5.26)–(5.28) at t = 0 (p̄ = 0), level attitude, worked out with the path-1 thesis gains."""
    c = IbsQuat(AF, "quat-path1-thesis")
    # p̃ = p_d − p = (0.1, −0.05, 0.2); ṗ_d − ṗ = (0.1, 0.0, −0.1) − (0.0, 0.1, 0.0)
    ref = Reference(t_s=0.0, position_m=np.array([0.1, 0.0, 1.2]), velocity_m_s=np.array([0.1, 0.0, -0.1]),
                    acceleration_m_s2=np.array([0.2, -0.1, 0.3]))
    s = st(p=(0.0, 0.05, 1.0), v=(0.0, 0.1, 0.0))
    cmd = c.compute(s, ref)
    # ṽ = b p̃ + ṗ_d + k p̄ − ṗ:
    vx = 0.7 * 0.1 + 0.1 - 0.0             # 0.17
    vy = 0.3 * -0.05 + 0.0 - 0.1           # −0.115
    vz = 3.0 * 0.2 - 0.1 - 0.0             # 0.5
    # a = p̈_d + (1 − b² + k) p̃ + (b + c) ṽ − b k p̄:
    ax = 0.2 + (1 - 0.49 + 0.01) * 0.1 + (0.7 + 0.03) * vx      # 0.2 + 0.052 + 0.1241
    ay = -0.1 + (1 - 0.09 + 0.04) * -0.05 + (0.3 + 0.017) * vy  # −0.1 − 0.0475 − 0.036455
    az = 0.3 + (1 - 9.0 + 0.03) * 0.2 + (3.0 + 4.0) * vz        # 0.3 − 1.594 + 3.5
    # (5.26) with R33 = 1 (level): f = m (a_z + g)
    assert cmd.thrust_n == pytest.approx(M * (az + G), rel=1e-12)
    # (5.27)/(5.28): u_x = m a_x / f, u_y = m a_y / f are R13, R23 of q_d over R33 of q_d
    # (here R33 = 1 of the current attitude, so the printed ratio is exact).
    r = quat.rotation_matrix(cmd.desired_quaternion)
    f = cmd.thrust_n
    assert r[0, 2] / r[2, 2] == pytest.approx(M * ax / f, rel=1e-9)
    assert r[1, 2] / r[2, 2] == pytest.approx(M * ay / f, rel=1e-9)
    assert quat.to_euler(cmd.desired_quaternion)[2] == pytest.approx(0.0, abs=1e-12)   # ψ_d = 0
    # The torque is the H∞ attitude law about (q_d, ω_d).
    inner = HinfQuatAttitude(AF, "attitude").compute(s, Reference(t_s=0.0, quaternion=cmd.desired_quaternion))
    np.testing.assert_array_equal(cmd.torque_body_nm, inner.torque_body_nm)


def test_thrust_uses_the_current_attitude_r33():
    c = IbsQuat(AF)
    q = quat.from_euler(0.3, 0.2, 0.0)
    r33 = quat.rotation_matrix(q)[2, 2]                 # = cθ cφ (5.29)
    assert r33 == pytest.approx(math.cos(0.3) * math.cos(0.2))
    f = c.compute(st(q=q), Reference(t_s=0.0)).thrust_n
    assert f == pytest.approx(M * G / r33, rel=1e-12)


def test_restoring_signs():
    c = IbsQuat(AF)
    ref = Reference(t_s=0.0)
    tau = c.compute(st(p=(0.1, 0, 0)), ref).torque_body_nm        # ahead in x: pitch back
    assert tau[1] < 0.0 and abs(tau[0]) < 1e-12
    c.reset()
    tau = c.compute(st(p=(0, 0.1, 0)), ref).torque_body_nm        # left in y: roll right (positive)
    assert tau[0] > 0.0 and abs(tau[1]) < 1e-12
    c.reset()
    assert c.compute(st(p=(0, 0, 0.1)), ref).thrust_n < M * G
    c.reset()
    assert c.compute(st(p=(0, 0, -0.1)), ref).thrust_n > M * G
    c.reset()
    yawed = c.compute(st(), Reference(t_s=0.0, yaw_rad=math.pi / 6))
    assert quat.to_euler(yawed.desired_quaternion)[2] == pytest.approx(math.pi / 6)
    assert yawed.torque_body_nm[2] > 0.0


def test_integral_state_and_reset():
    c = IbsQuat(AF)
    ref = Reference(t_s=0.0)
    e = np.array([0.1, -0.05, 0.2])                # p̃ = −p
    for k in range(3):
        c.compute(st(t=0.02 * k, p=-e), ref)
    # Two steps of 0.02 s (the first call has no previous time): p̄ = 2·0.02·p̃
    np.testing.assert_allclose(c.integral_m_s, 0.04 * e, rtol=1e-12)
    # and p̄ enters the law: a changes by c k p̄ (= (b + c) k p̄ − b k p̄).
    g = c.gains
    f_with = c.compute(st(t=0.06, p=-e), ref).thrust_n
    c2 = IbsQuat(AF)
    f_without = c2.compute(st(t=0.06, p=-e), ref).thrust_n
    assert f_with - f_without == pytest.approx(M * g.c[2] * g.k[2] * 0.06 * e[2], rel=1e-9)
    c.reset()
    np.testing.assert_array_equal(c.integral_m_s, np.zeros(3))
    assert c.compute(st(t=0.0, p=-e), ref).thrust_n == f_without


def test_integral_clamp_and_zone():
    c = IbsQuat(AF)
    g = c.gains
    ref = Reference(t_s=0.0)
    e = np.array([0.2, -0.2, 0.2])                       # inside the 0.3 m zone
    for k in range(4000):
        c.compute(st(t=0.02 * k, p=-e), ref)
    np.testing.assert_allclose(np.abs(c.integral_m_s), g.integral_limit_m_s2 / (g.c * g.k), rtol=1e-12)
    assert np.all(np.sign(c.integral_m_s) == np.sign(e))
    c.reset()
    for k in range(50):                                  # outside the zone: no integration
        c.compute(st(t=0.02 * k, p=(-0.5, 0.5, -0.5)), ref)
    np.testing.assert_array_equal(c.integral_m_s, np.zeros(3))


def test_integral_freezes_under_saturation():
    wide = dataclasses.replace(load_gains("quat-path"), integral_zone_m=np.array([100.0, 100.0, 100.0]))
    c = IbsQuat(AF, wide)
    # 20 m low: the thrust saturates at f_max, z freezes; x/y keep integrating.
    ref = Reference(t_s=0.0, position_m=np.array([0.05, 0.0, 20.0]))
    for k in range(10):
        cmd = c.compute(st(t=0.02 * k), ref)
    assert cmd.thrust_n == pytest.approx(F_MAX)
    bar = c.integral_m_s
    assert bar[2] == 0.0             # saturated from the first step: never integrated
    assert bar[0] == pytest.approx(9 * 0.02 * 0.05)
    # 20 m off in x: the tilt limit is active, x (and y) freeze; z integrates.
    c.reset()
    ref = Reference(t_s=0.0, position_m=np.array([20.0, 0.0, 0.05]))
    for k in range(10):
        cmd = c.compute(st(t=0.02 * k), ref)
    tilt = math.acos(quat.rotation_matrix(cmd.desired_quaternion)[2, 2])
    assert tilt == pytest.approx(math.radians(35.0), rel=1e-9)
    bar = c.integral_m_s
    assert bar[0] == 0.0 and bar[1] == 0.0 and bar[2] == pytest.approx(9 * 0.02 * 0.05)


def _fly(ctrl, x0, ref, seconds):
    plant = Plant(AF, x0, ground_z_m=None)
    ctrl.reset()
    for _ in range(int(seconds * 50)):
        x = plant.x
        s = VehicleState(t_s=plant.t_s, position_m=x[0:3], velocity_m_s=x[3:6], quaternion=x[6:10],
                         angular_velocity_rad_s=x[10:13], rotor_speed_rad_s=x[13:17])
        cmd = ctrl.compute(s, ref)
        plant.advance(20, mix(cmd.thrust_n, cmd.torque_body_nm, AF))
    return plant.x


@pytest.mark.parametrize("cls", [IbsQuat, IbsEuler])
def test_closed_loop_on_the_truth_plant(cls):
    """50 Hz IBS on the 17-state plant from a 0.2 m offset, +30 % mass: the integrals remove the offset."""
    af = dataclasses.replace(AF, mass_kg=AF.mass_kg * 1.3)     # truth only; the law keeps the nominal mass
    x0 = initial_state(AF, position_m=(0.2, -0.2, 0.2), rotors="hover")
    ctrl = cls(AF)
    plant = Plant(af, x0, ground_z_m=None)
    for _ in range(8 * 50):
        x = plant.x
        s = VehicleState(t_s=plant.t_s, position_m=x[0:3], velocity_m_s=x[3:6], quaternion=x[6:10],
                         angular_velocity_rad_s=x[10:13], rotor_speed_rad_s=x[13:17])
        cmd = ctrl.compute(s, Reference(t_s=plant.t_s))
        plant.advance(20, mix(cmd.thrust_n, cmd.torque_body_nm, AF))
    assert np.linalg.norm(plant.x[0:3]) < 0.02
    assert np.linalg.norm(plant.x[3:6]) < 0.05


def test_bad_gain_files_are_refused(tmp_path):
    good = GAINS_FILE.read_text()
    with pytest.raises(ConfigError, match="unknown gain family"):
        load_gains("nope")
    assert set(FAMILIES) == {"quat-path", "euler-path", "quat-path1-thesis", "quat-path2-thesis", "euler-thesis"}
    cases = {
        "b = [0.7, 0.3, 3.0]": ("b = [0.7, 0.0, 3.0]", "quat-path1-thesis.b"),
        "c = [0.03, 0.017, 4.0]": ("c = [0.03, 0.017]", "quat-path1-thesis.c"),
        "k = [0.01, 0.04, 0.03]": ("k = [0.01, -0.04, 0.03]", "quat-path1-thesis.k"),
    }
    for old, (new, key) in cases.items():
        assert old in good
        p = tmp_path / "ibs.toml"
        p.write_text(good.replace(old, new, 1))
        with pytest.raises(ConfigError) as exc:
            load_gains("quat-path1-thesis", p)
        assert exc.value.key == key and str(p) in str(exc.value)
    p = tmp_path / "ibs.toml"
    p.write_text(good.replace('rate_feedforward = "jerk"', 'rate_feedforward = "snap"', 1))
    with pytest.raises(ConfigError, match="rate_feedforward"):
        load_gains("quat-path", p)
    p.write_text(good.replace("max_tilt_deg = 35.0", "max_tilt_deg = 35.0\nmax_tilt = 1.0", 1))
    with pytest.raises(ConfigError, match="unknown key"):
        load_gains("quat-path", p)
