"""H∞ Euler-angle laws (thesis (3.38), (3.48), (3.49)): values by hand, signs, bounds, flight."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.config import ConfigError
from onboard.control import CONTROLLERS, make_controller
from onboard.control import hinf_synthesis as syn
from onboard.control.hinf_euler import (
    FAMILIES,
    GAINS_FILE,
    HinfEulerAttitude,
    HinfEulerGains,
    HinfEulerPath,
    load_gains,
)
from onboard.control.hinf_quat import HinfQuatPath
from onboard.control.types import Reference, VehicleState
from onboard.guidance.paths import make_path
from onboard.model import euler
from onboard.model import quaternion as quat
from onboard.model.airframe import load_airframe
from onboard.model.mixer import mix
from sim_vehicle.vehicle.plant import Plant, initial_state

AF = load_airframe()
MG = AF.mass_kg * AF.gravity_m_s2
J = AF.inertia_kg_m2
GAMMA_RATIO = 1.05 ** 2 / (1.05 ** 2 - 1.0)   # 10.7561


def state(q=(1.0, 0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0), p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), rotors=None, t=0.0):
    return VehicleState(t_s=t, position_m=np.array(p, float), velocity_m_s=np.array(v, float),
                        quaternion=np.array(q, float), angular_velocity_rad_s=np.array(w, float),
                        rotor_speed_rad_s=None if rotors is None else np.array(rotors, float))


def gains(k_zeta=(0.25, 0.25, 0.0475), k_eta=(0.07, 0.07, 0.025), eta="body-rate", **kw) -> HinfEulerGains:
    return HinfEulerGains(family="test", k_zeta=np.array(k_zeta, float), k_eta=np.array(k_eta, float), eta=eta, **kw)


# --------------------------------------------------------------------------------------
# Registry, gain files
# --------------------------------------------------------------------------------------

def test_registered_and_families_load():
    assert CONTROLLERS["hinf-euler-attitude"] is HinfEulerAttitude
    assert CONTROLLERS["hinf-euler"] is HinfEulerPath
    for fam in FAMILIES:
        g = load_gains(fam)
        assert g.design.gamma == 1.05
        np.testing.assert_allclose(g.design.w2, [10.0, 235.0, 235.0])
        np.testing.assert_allclose(g.design.w4, [0.01, 5.7, 5.7])
    th = load_gains("path-thesis")
    np.testing.assert_allclose(th.k_zeta, [10.0, 50.0, 50.0])
    np.testing.assert_allclose(th.k_eta, [0.1, 8.09, 8.4])
    assert (th.k_p[2], th.k_v[2], th.design.w1z, th.design.w3z) == (90.0, 50.0, 760.0, 50.0)
    # Flown attitude set: the quaternion attitude loop in Euler form, K_ζ = K_q/2, K_η = K_ω.
    from onboard.control.hinf_quat import load_gains as quat_gains
    qa = quat_gains("attitude")
    np.testing.assert_allclose(load_gains("attitude").k_zeta, qa.k_q / 2)
    np.testing.assert_allclose(load_gains("attitude").k_eta, qa.k_omega)


def test_bad_gain_file_raises_config_error(tmp_path):
    text = GAINS_FILE.read_text()
    bad = tmp_path / "g.toml"
    bad.write_text(text.replace('k_zeta = [0.25, 0.25, 0.0475]', 'k_zeta = [0.25, -1.0, 0.0475]', 1))
    with pytest.raises(ConfigError) as exc:
        load_gains("attitude", bad)
    assert "k_zeta" in exc.value.key and str(bad) in str(exc.value)
    bad.write_text(text.replace('eta = "body-rate"', 'eta = "zeta-dot"', 1))
    with pytest.raises(ConfigError, match="eta"):
        load_gains("attitude", bad)
    bad.write_text(text.replace("k_iz = 20.0 ", "k_iz = 400.0 ", 1))   # ≥ k_pz k_vz = 330
    with pytest.raises(ConfigError, match="k_iz"):
        load_gains("path1", bad)
    with pytest.raises(ConfigError, match="unknown gain family"):
        load_gains("path3")
    with pytest.raises(ValueError, match="no position gains"):
        HinfEulerPath(AF, "attitude")


# --------------------------------------------------------------------------------------
# Euler helpers
# --------------------------------------------------------------------------------------

def test_euler_helpers():
    zeta = euler.from_quaternion(quat.from_euler(0.3, -0.2, 2.5))
    np.testing.assert_allclose(zeta, [0.3, -0.2, 2.5], atol=1e-12)
    np.testing.assert_allclose(euler.from_quaternion(-quat.from_euler(0.3, -0.2, 2.5)), zeta, atol=1e-12)
    # Short way round: ψ_d = 179°, ψ = −179° is a +2° error, not −358°.
    e = euler.angle_error(np.radians([0.0, 0.0, 179.0]), np.radians([0.0, 0.0, -179.0]))
    np.testing.assert_allclose(np.degrees(e), [0.0, 0.0, -2.0], atol=1e-9)
    assert euler.wrap_angle(math.pi) == pytest.approx(math.pi)
    assert euler.wrap_angle(-math.pi) == pytest.approx(math.pi)
    # W(ζ) ω is the time derivative of ζ: compare with a finite difference of the kinematics.
    q = quat.from_euler(0.4, 0.3, -1.0)
    w = np.array([0.3, -0.5, 0.8])
    dt = 1e-6
    q2 = quat.normalize(q + dt * quat.kinematics(q, w))
    fd = (euler.from_quaternion(q2) - euler.from_quaternion(q)) / dt
    np.testing.assert_allclose(euler.rate_matrix(euler.from_quaternion(q)) @ w, fd, rtol=1e-4)
    np.testing.assert_allclose(euler.rate_matrix(np.zeros(3)), np.eye(3))


# --------------------------------------------------------------------------------------
# Attitude law (3.38) by hand
# --------------------------------------------------------------------------------------

def test_attitude_law_values_by_hand():
    """τ = K_ζ ζ̃ + K_η η̃ (+ G = 0 at hover rotors), f = m g (3.30)."""
    c = HinfEulerAttitude(AF, gains())
    # Rolled +0.2 rad, rates (0.1, -0.2, 0.3), desired level with zero rates:
    # ζ̃ = (−0.2, 0, 0), η̃ = −ω = (−0.1, 0.2, −0.3)
    # τx = 0.25·(−0.2) + 0.07·(−0.1) = −0.057;  τy = 0.07·0.2 = 0.014;  τz = 0.025·(−0.3) = −0.0075
    cmd = c.compute(state(q=quat.from_euler(0.2, 0.0, 0.0), w=(0.1, -0.2, 0.3)), Reference(0.0))
    np.testing.assert_allclose(cmd.torque_body_nm, [-0.057, 0.014, -0.0075], atol=1e-12)
    assert cmd.thrust_n == pytest.approx(MG)
    # Desired yaw 30° from level: ζ̃ = (0, 0, π/6): τz = 0.0475·0.5236 = 0.024871
    cmd = c.compute(state(), Reference(0.0, quaternion=quat.from_euler(0.0, 0.0, math.pi / 6)))
    np.testing.assert_allclose(cmd.torque_body_nm, [0.0, 0.0, 0.0475 * math.pi / 6], atol=1e-12)
    # Quoted thesis gains, pitched −0.1 rad, ω_y = 0.05: τy = 50·0.1 + 8.09·(−0.05) = 4.5955
    t = HinfEulerAttitude(AF, "attitude-thesis").compute(state(q=quat.from_euler(0.0, -0.1, 0.0), w=(0, 0.05, 0)),
                                                          Reference(0.0))
    np.testing.assert_allclose(t.torque_body_nm, [0.0, 4.5955, 0.0], atol=1e-9)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_restoring_signs(axis):
    """A positive angle error of the vehicle gives a negative (restoring) torque on that axis."""
    c = HinfEulerAttitude(AF, "attitude")
    ang = np.zeros(3)
    ang[axis] = 0.3
    tau = c.compute(state(q=quat.from_euler(*ang)), Reference(0.0)).torque_body_nm
    assert tau[axis] < 0.0
    assert np.all(np.abs(np.delete(tau, axis)) < 1e-12)
    w = np.zeros(3)
    w[axis] = 0.5   # positive rate → damping torque negative
    assert c.compute(state(w=w), Reference(0.0)).torque_body_nm[axis] < 0.0


def test_yaw_error_short_way_round_and_q_sign():
    c = HinfEulerAttitude(AF, "attitude")
    ref = Reference(0.0, quaternion=quat.from_euler(0.0, 0.0, math.radians(179.0)))
    tau = c.compute(state(q=quat.from_euler(0.0, 0.0, math.radians(-179.0))), ref).torque_body_nm
    assert tau[2] == pytest.approx(0.0475 * math.radians(-2.0), abs=1e-9)
    tau_neg = c.compute(state(q=-quat.from_euler(0.0, 0.0, math.radians(-179.0))), ref).torque_body_nm
    np.testing.assert_allclose(tau_neg, tau, atol=1e-12)


def test_desired_body_rates_like_the_quaternion_law():
    """ω_d is a desired-body rate: at q = q_d, η̃ = ω_d − ω and the Command logs ω_d."""
    c = HinfEulerAttitude(AF, "attitude")
    q_d = quat.from_euler(0.1, 0.2, 0.3)
    w_d = np.array([0.4, -0.2, 0.1])
    cmd = c.compute(state(q=q_d, w=(0.1, 0.1, 0.1)), Reference(0.0, quaternion=q_d, angular_velocity_rad_s=w_d))
    np.testing.assert_allclose(cmd.torque_body_nm, [0.07 * 0.3, 0.07 * -0.3, 0.025 * 0.0], atol=1e-12)
    np.testing.assert_allclose(cmd.desired_angular_velocity_rad_s, w_d, atol=1e-12)


def test_euler_rate_variant_by_hand():
    """eta = "euler-rate": η̃ = W(ζ_d) ω_d − W(ζ) ω. Rolled 0.5 rad with ω = (0, 0, 0.2):
    θ̇ = −sin 0.5 · 0.2 = −0.095885, ψ̇ = cos 0.5 · 0.2 = 0.175517, φ̇ = 0 (θ = 0)."""
    c = HinfEulerAttitude(AF, gains(eta="euler-rate"))
    tau = c.compute(state(q=quat.from_euler(0.5, 0.0, 0.0), w=(0.0, 0.0, 0.2)), Reference(0.0)).torque_body_nm
    expect = [0.25 * -0.5, 0.07 * math.sin(0.5) * 0.2, -0.025 * math.cos(0.5) * 0.2]
    np.testing.assert_allclose(tau, expect, atol=1e-12)


def test_gyroscopic_term_cancels_the_plant_gyroscopic_torque():
    """G = ω × h_r, h_r = J_r Σ spin_i Ω_i e_z (docs/control.md §2): τ_G − ω × h_r = 0."""
    c = HinfEulerAttitude(AF, gains(k_zeta=(1e-9,) * 3, k_eta=(1e-9,) * 3))
    rotors = AF.hover_rotor_speed_rad_s * np.array([1.1, 0.9, 1.05, 0.95])
    w = np.array([0.3, -0.4, 0.2])
    tau = c.compute(state(w=w, rotors=rotors), Reference(0.0)).torque_body_nm
    h_r = AF.rotor_inertia_kg_m2 * float(np.dot(AF.rotor_spin, rotors))
    np.testing.assert_allclose(tau, np.cross(w, [0.0, 0.0, h_r]), atol=1e-9)


# --------------------------------------------------------------------------------------
# Path law (3.48), (3.49)
# --------------------------------------------------------------------------------------

def test_path_thrust_and_torque_by_hand():
    """Level, 0.1 m below z_d, sinking at 0.05 m/s, path1 gains (k_pz 30, k_vz 11), no integral yet:
    f = (30·0.1 + 11·0.05 + 9.81)·0.5/(cφ cθ = 1) = 6.68 N; q_d level, τ = 0."""
    c = HinfEulerPath(AF, "path1")
    cmd = c.compute(state(p=(0, 0, 0.9), v=(0, 0, -0.05)), Reference(0.0, position_m=np.array([0, 0, 1.0])))
    assert cmd.thrust_n == pytest.approx((30 * 0.1 + 11 * 0.05 + 9.81) * 0.5, rel=1e-9)
    np.testing.assert_allclose(cmd.torque_body_nm, 0.0, atol=1e-12)
    # Rolled 0.2 rad at the reference: f = g m / (cos 0.2) = 4.905/0.980067 = 5.00476 N;
    # q_d level so τx = 0.25·(−0.2) = −0.05.
    cmd = c.compute(state(q=quat.from_euler(0.2, 0.0, 0.0), p=(0, 0, 1.0)),
                    Reference(0.0, position_m=np.array([0, 0, 1.0])))
    assert cmd.thrust_n == pytest.approx(4.905 / math.cos(0.2), rel=1e-9)
    np.testing.assert_allclose(cmd.torque_body_nm, [-0.05, 0.0, 0.0], atol=1e-12)


def test_path_x_error_tilts_forward_and_yaw_follows_the_path():
    """x̃ = +0.1 m: a_x = k_pxy·0.1 = 0.4 m/s² → desired pitch atan(0.4/9.81) = 0.04075 rad,
    τy = 0.25·0.04075 = 0.010187 (positive pitch tilts the thrust towards +x). ψ_d = π/6 as
    in euler-path1 gives τz = 0.0475·π/6."""
    c = HinfEulerPath(AF, "path1")
    ref = Reference(0.0, position_m=np.array([0.1, 0.0, 1.0]), yaw_rad=math.pi / 6)
    cmd = c.compute(state(p=(0, 0, 1.0)), ref)
    zeta_d = euler.from_quaternion(cmd.desired_quaternion)
    assert zeta_d[2] == pytest.approx(math.pi / 6, abs=1e-12)
    # The logged q_d is the guidance's (yaw π/6, so the x error splits into pitch and roll
    # of the yawed frame: tan θ_d = a cos ψ_d); the torque uses the set-point for the
    # current heading ψ = 0 (heading_setpoint): pure pitch atan(a), no roll.
    a = 0.4 / 9.81
    assert math.tan(zeta_d[1]) == pytest.approx(a * math.cos(math.pi / 6), rel=1e-9)
    assert cmd.torque_body_nm[2] == pytest.approx(0.0475 * math.pi / 6, rel=1e-9)
    assert cmd.torque_body_nm[1] == pytest.approx(0.25 * math.atan(a), rel=1e-9)
    assert cmd.torque_body_nm[0] == pytest.approx(0.0, abs=1e-12)
    c0 = HinfEulerPath(AF, "path1")
    cmd0 = c0.compute(state(p=(0, 0, 1.0)), Reference(0.0, position_m=np.array([0.1, 0.0, 1.0])))
    assert cmd0.torque_body_nm[1] == pytest.approx(0.25 * math.atan(0.4 / 9.81), rel=1e-9)


def test_path_shares_the_quaternion_guidance():
    """Same thrust and q_d as HinfQuatPath with the same translational gains (it reuses it)."""
    e = HinfEulerPath(AF, "path1")
    q = HinfQuatPath(AF, e.gains.guidance_gains())
    path = make_path("euler-path1")
    for t in (0.0, 3.0, 7.5):
        ref = path.reference(t)
        st = state(q=quat.from_euler(0.05, -0.03, 0.4), w=(0.1, 0.0, -0.1), p=(1.9, 0.2, 1.1), v=(0.1, 0.1, 0.0), t=t)
        a, b = e.compute(st, ref), q.compute(st, ref)
        assert a.thrust_n == pytest.approx(b.thrust_n)
        np.testing.assert_allclose(a.desired_quaternion, b.desired_quaternion)
        np.testing.assert_allclose(a.desired_angular_velocity_rad_s, b.desired_angular_velocity_rad_s, atol=1e-12)


# --------------------------------------------------------------------------------------
# Synthesis (3.36), (3.37), Theorem 3.4 against hand values
# --------------------------------------------------------------------------------------

def test_euler_attitude_bounds_by_hand():
    w2, w4 = [10.0, 235.0, 235.0], [0.01, 5.7, 5.7]
    s = syn.synthesize_euler_attitude(1.05, w2, w4, J)
    # K_ζ = sqrt(10.7561·W2) = sqrt(107.56), sqrt(2527.7)
    np.testing.assert_allclose(s.k_q, [10.371, 50.276, 50.276], atol=1e-3)
    # K_η = sqrt(10.7561·(W4 + 2 J K_ζ)): roll sqrt(10.7561·(0.01 + 2·0.0044·10.371)) = 1.0436,
    # pitch sqrt(10.7561·(5.7 + 2·0.0044·50.276)) = 8.1280, yaw (J_z = 0.0088) 8.4158
    np.testing.assert_allclose(s.k_omega, [1.0436, 8.1280, 8.4158], atol=1e-3)
    # printed (norms): one bound sqrt(10.7561·(5.7 + 2·0.0088·50)) = 8.4127 with the quoted K_ζ
    assert syn.euler_rate_bound(1.05, w4, J, [10, 50, 50], "printed")[0] == pytest.approx(8.4127, abs=1e-3)


def test_quoted_euler_gains_against_their_conditions():
    conds = syn.check_euler_attitude(1.05, [10, 235, 235], [0.01, 5.7, 5.7], J, [10, 50, 50], [0.1, 8.09, 8.4])

    def find(eq, reading, start):
        return next(c for c in conds if c.equation == eq and c.reading == reading and c.text.startswith(start))

    kz = find("(3.36)", "element-wise", "K_ζ²")
    np.testing.assert_allclose(kz.margin, [100 / 107.56 - 1, 2500 / 2527.7 - 1, 2500 / 2527.7 - 1], atol=1e-3)
    ke = find("(3.37)", "element-wise", "K_η²")
    # roll: 0.1² = 0.01 against 10.7561·(0.01 + 0.088) = 1.0541 — 99 % short; yaw 70.56 vs 70.775
    np.testing.assert_allclose(ke.rhs, [1.0541, 66.042, 70.775], atol=2e-3)
    assert not ke.holds
    v = find("(3.36)", "element-wise", "C_ζ K_η")
    # roll: C_ζ = 10·0.1·0.0930 = 0.0930, C_ζ K_η = 0.0093 < J K_ζ² = 0.44; pitch/yaw hold
    assert v.lhs[0] == pytest.approx(10 * 0.1 * (1 - 1 / 1.1025) * 0.1)
    assert v.rhs[0] == pytest.approx(0.44)
    assert list(v.margin >= 0) == [False, True, True]


def test_theorem_3_4_path_bounds_by_hand():
    s = syn.synthesize_euler_path(1.05, [math.nan, math.nan, 760.0], [10, 235, 235], [math.nan, math.nan, 50.0],
                                  [0.01, 5.7, 5.7], J)
    assert s.k_p[2] == pytest.approx(math.sqrt(GAMMA_RATIO * 760.0), rel=1e-12)     # 90.41
    assert s.k_p[2] == pytest.approx(90.41, abs=0.01)
    assert s.k_v[2] == pytest.approx(math.sqrt(GAMMA_RATIO * (50.0 + 2 * 90.41)), abs=0.01)   # 49.83
    assert math.isnan(s.k_p[0])
    # The quoted k_pz = 90, k_vz = 50: (3.44) 0.9 % short, (3.46) holds (2500 ≥ 10.7561·230 = 2473.9)
    conds = syn.check_euler_path(1.05, [math.nan, math.nan, 760.0], [10, 235, 235], [math.nan, math.nan, 50.0],
                                 [0.01, 5.7, 5.7], J, [math.nan, math.nan, 90.0], [math.nan, math.nan, 50.0],
                                 [10, 50, 50], [0.1, 8.09, 8.4])
    kp = next(c for c in conds if c.equation == "(3.44)" and c.text.startswith("K_p²"))
    kv = next(c for c in conds if c.equation == "(3.46)" and c.reading == "element-wise")
    assert not kp.holds and kp.margin[2] == pytest.approx(8100 / 8175.0 - 1, abs=1e-3)
    assert kv.holds and kv.rhs[2] == pytest.approx(GAMMA_RATIO * 230.0)


def test_report_prints_every_hinf_family():
    from onboard.control import hinf_quat
    for fam in FAMILIES:
        text = syn.euler_family_report(fam)
        assert "K_zeta" in text and "(3.37)" in text or "(3.47)" in text
    assert "Nyquist" in syn.euler_family_report("attitude-thesis")
    assert len(hinf_quat.FAMILIES) >= 6


# --------------------------------------------------------------------------------------
# Closed loop on the truth plant (rotor lag, gyroscopic terms), 50 Hz
# --------------------------------------------------------------------------------------

def _fly(ctrl, x0, ref_at, seconds):
    plant = Plant(AF, x0, ground_z_m=None)
    ctrl.reset()
    zmin = math.inf
    for _ in range(int(seconds * 50)):
        x = plant.x
        st = VehicleState(t_s=plant.t_s, position_m=x[0:3], velocity_m_s=x[3:6], quaternion=x[6:10],
                          angular_velocity_rad_s=x[10:13], rotor_speed_rad_s=x[13:17])
        cmd = ctrl.compute(st, ref_at(plant.t_s))
        plant.advance(20, mix(cmd.thrust_n, cmd.torque_body_nm, AF))
        zmin = min(zmin, plant.x[2])
    return plant, zmin


@pytest.mark.parametrize("eta", ["body-rate", "euler-rate"])
def test_attitude_closed_loop_on_the_plant(eta):
    """From roll 20°, pitch −15°, yaw 30° (the scenario's start) to level within 5 s."""
    g = load_gains("attitude")
    g = HinfEulerGains(family="attitude", k_zeta=g.k_zeta, k_eta=g.k_eta, eta=eta, design=g.design)
    x0 = initial_state(AF, position_m=(0, 0, 10), quaternion=quat.from_euler(*np.radians([20.0, -15.0, 30.0])),
                       rotors="hover")
    plant, _ = _fly(HinfEulerAttitude(AF, g), x0, lambda t: Reference(t), 5.0)
    assert np.max(np.abs(euler.from_quaternion(plant.x[6:10]))) < math.radians(1.0)
    assert np.linalg.norm(plant.x[10:13]) < 0.02


def test_thesis_attitude_gains_do_not_fly_at_50_hz():
    x0 = initial_state(AF, position_m=(0, 0, 10), quaternion=quat.from_euler(*np.radians([20.0, -15.0, 30.0])),
                       rotors="hover")
    plant, _ = _fly(HinfEulerAttitude(AF, "attitude-thesis"), x0, lambda t: Reference(t), 2.0)
    assert np.max(np.abs(euler.from_quaternion(plant.x[6:10]))) > math.radians(20.0)


def test_path_closed_loop_on_the_plant():
    """euler-path1 from [2, 0, 0] (z_d(0) = 1 m above): caught within 3 s, never below the start."""
    path = make_path("euler-path1")
    x0 = initial_state(AF, position_m=(2.0, 0.0, 0.0), rotors="hover")
    plant, zmin = _fly(HinfEulerPath(AF, "path1"), x0, path.reference, 5.0)
    ref = path.reference(plant.t_s)
    assert np.linalg.norm(plant.x[0:3] - ref.position_m) < 0.03
    assert zmin > -0.01
    assert abs(euler.from_quaternion(plant.x[6:10])[2] - math.pi / 6) < math.radians(1.0)


def test_path_tilt_set_point_is_for_the_current_heading():
    """ψ = 0, guidance q_d = yaw 30° tilted towards world +x: the thrust must tilt to +x.

    Literal (3.49) on the guidance's angles would pitch about the desired heading's y axis
    (τ_x = 0 in the level, unyawed body); the heading set-point pitches about world y.
    """
    from onboard.control.hinf_euler import heading_setpoint
    b3 = np.array([math.sin(0.1), 0.0, math.cos(0.1)])          # 0.1 rad towards +x
    # R_d = [b1 b2 b3] with yaw 30° (as the guidance builds it), then its quaternion.
    yc = np.array([-math.sin(math.pi / 6), math.cos(math.pi / 6), 0.0])
    b1 = np.cross(yc, b3); b1 /= np.linalg.norm(b1); b2 = np.cross(b3, b1)
    q_g = quat.from_rotation_matrix(np.column_stack([b1, b2, b3]))
    q_sp = heading_setpoint(np.array([1.0, 0.0, 0.0, 0.0]), q_g)
    zeta = euler.from_quaternion(q_sp)
    assert zeta[0] == pytest.approx(0.0, abs=1e-12)             # no roll in the current heading
    assert zeta[1] == pytest.approx(0.1, abs=1e-12)             # pitch 0.1 rad: thrust to +x
    assert zeta[2] == pytest.approx(math.pi / 6, abs=1e-12)     # yaw set-point unchanged
    # Reached at the current heading (ψ = 0), these angles put the thrust along b3_d.
    assert quat.rotation_matrix(quat.from_euler(zeta[0], zeta[1], 0.0))[:, 2] == pytest.approx(b3, abs=1e-12)
    # At ψ = ψ_d the set-point is the guidance's q_d itself.
    q_now = quat.from_euler(0.0, 0.0, math.pi / 6)
    assert np.allclose(quat.rotation_matrix(heading_setpoint(q_now, q_g)), quat.rotation_matrix(q_g), atol=1e-12)
