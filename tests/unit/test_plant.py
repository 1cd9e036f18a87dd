"""The truth plant of sim_vehicle.vehicle.plant: equilibrium, free fall, disturbances, ground."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from onboard.model import dynamics as dyn
from onboard.model import quaternion as quat
from onboard.model.airframe import load_airframe
from sim_vehicle.vehicle.plant import Disturbances, ForcePulse, Plant, initial_state, torque_disturbance_nm


@pytest.fixture(scope="module")
def af():
    return load_airframe()


def hover_cmd(af, factor=1.0):
    return np.full(4, af.hover_rotor_speed_rad_s * factor)


def run(plant, seconds, cmd, chunk=10):
    n = int(round(seconds / plant.dt_s))
    while n > 0:
        k = min(chunk, n)
        plant.advance(k, cmd)
        n -= k


# ------------------------------------------------------------------ basics


def test_initial_state(af):
    x = initial_state(af, position_m=(1, 2, 3), quaternion=(-1, 0, 0, 0), velocity_m_s=(0.1, 0, 0),
                      angular_velocity_rad_s=(0, 0, 0.2), rotors="hover")
    assert x.shape == (17,)
    np.testing.assert_array_equal(x[0:3], [1, 2, 3])
    np.testing.assert_array_equal(x[6:10], [-1, 0, 0, 0])
    np.testing.assert_array_equal(x[13:], af.hover_rotor_speed_rad_s)
    np.testing.assert_array_equal(initial_state(af)[13:], 0.0)
    with pytest.raises(ValueError):
        initial_state(af, rotors="spinning")
    with pytest.raises(ValueError):
        initial_state(af, quaternion=(0, 0, 0, 0))
    with pytest.raises(ValueError):
        initial_state(af, position_m=(0, 0))


def test_hover_equilibrium_10_s(af):
    x0 = initial_state(af, position_m=(0.5, -0.3, 2.0), rotors="hover")
    plant = Plant(af, x0, ground_z_m=None)
    run(plant, 10.0, hover_cmd(af))
    x = plant.x
    assert plant.t_s == pytest.approx(10.0, abs=1e-12)
    np.testing.assert_allclose(x[0:3], x0[0:3], atol=1e-9)
    np.testing.assert_allclose(x[3:6], 0.0, atol=1e-9)
    np.testing.assert_allclose(x[6:10], [1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(x[10:13], 0.0, atol=1e-12)
    np.testing.assert_allclose(plant.specific_force_body_m_s2(), [0, 0, af.gravity_m_s2], rtol=1e-12)


def test_free_fall(af):
    plant = Plant(af, initial_state(af, position_m=(0, 0, 0)), ground_z_m=None)
    g = af.gravity_m_s2
    for t_end in (0.25, 1.0, 3.0):
        run(plant, t_end - plant.t_s, np.zeros(4))
        assert plant.t_s == pytest.approx(t_end, abs=1e-12)
        assert plant.x[2] == pytest.approx(-0.5 * g * t_end ** 2, rel=1e-12)
        assert plant.x[5] == pytest.approx(-g * t_end, rel=1e-12)
    np.testing.assert_allclose(plant.specific_force_body_m_s2(), 0.0, atol=1e-15)
    assert plant.touchdowns == [] and not plant.on_ground


def test_quaternion_norm_kept_while_tumbling(af):
    x0 = initial_state(af, position_m=(0, 0, 100), angular_velocity_rad_s=(8.0, -5.0, 3.0), rotors="hover")
    plant = Plant(af, x0, ground_z_m=None)
    cmd = hover_cmd(af) * np.array([1.05, 0.95, 1.0, 1.02])
    for _ in range(2000):
        plant.advance(5, cmd)
        assert abs(np.linalg.norm(plant.x_view[6:10]) - 1.0) < 1e-14


def test_state_access(af):
    plant = Plant(af, initial_state(af, position_m=(0, 0, 1)), ground_z_m=None)
    x = plant.x
    x[2] = 99.0
    assert plant.x[2] == 1.0                      # x is a copy
    v = plant.x_view
    assert not v.flags.writeable
    plant.advance(10, np.zeros(4))
    assert v[2] < 1.0                              # x_view is live
    assert plant.step_count == 10


def test_chunk_size_does_not_change_the_result(af):
    """One big call, many small ones: bit-identical, touchdowns included."""
    dist = Disturbances(force_pulses=[ForcePulse("x", 2.0, 0.05, 0.1), ForcePulse("z", -2.0, 0.3, 0.05)],
                        torque="d1")
    x0 = initial_state(af, position_m=(0, 0, 0.2), rotors="hover")
    cmd = hover_cmd(af, 0.97)
    a = Plant(af, x0, disturbances=dist)
    b = Plant(af, x0, disturbances=dist)
    a.advance(1500, cmd)
    for _ in range(1500 // 7):
        b.advance(7, cmd)
    b.advance(1500 % 7, cmd)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.t_s == b.t_s
    assert len(a.touchdowns) == 1 and a.touchdowns == b.touchdowns


def test_specific_force_view_is_the_reading_after_every_call(af):
    """specific_force_view holds specific_force_body_m_s2()'s floats after every advance and
    advance_steps (pulses, lift-off, touchdown and resting included), reset and hold_by_hand."""
    dist = Disturbances(force_pulses=[ForcePulse("x", 2.0, 0.05, 0.1), ForcePulse("z", -2.0, 0.3, 0.05)],
                        torque="d1")
    rng = np.random.default_rng(7)
    plant = Plant(af, initial_state(af, position_m=(0, 0, 0.2), rotors="hover"), disturbances=dist)
    view = plant.specific_force_view
    assert not view.flags.writeable
    np.testing.assert_array_equal(view, plant.specific_force_body_m_s2())
    cmd = hover_cmd(af, 0.97)
    for i in range(600):
        n = int(rng.integers(1, 9))
        if i % 2:
            plant.advance(n, cmd)
        else:
            r = plant.advance_steps(n, cmd)
            if r:
                plant.finish_touchdown(r, n, cmd)
        assert view.tobytes() == plant.specific_force_body_m_s2().tobytes(), i
        if i == 300:
            cmd = hover_cmd(af, 1.2)                    # lift off again
    assert len(plant.touchdowns) >= 1
    plant.reset(initial_state(af, position_m=(0, 0, 0.0)))
    assert plant.on_ground and plant.hold_by_hand(quat.from_euler(0.2, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert view.tobytes() == plant.specific_force_body_m_s2().tobytes()


def test_advance_steps_is_advance(af):
    """advance_steps + finish_touchdown take the steps advance takes (touchdowns included)."""
    x0 = initial_state(af, position_m=(0, 0, 0.2), rotors="hover")
    cmd = hover_cmd(af, 0.97)
    a, b = Plant(af, x0), Plant(af, x0)
    for n in (3, 200, 1, 900, 417):
        a.advance(n, cmd)
        r = b.advance_steps(n, cmd)
        if r:
            b.finish_touchdown(r, n, cmd)
    assert a.x.tobytes() == b.x.tobytes() and a.t_s == b.t_s
    assert len(a.touchdowns) == 1 and a.touchdowns == b.touchdowns


def test_bad_input_is_refused(af):
    plant = Plant(af, initial_state(af), ground_z_m=None)
    with pytest.raises(ValueError):
        plant.advance(1, np.zeros(3))
    with pytest.raises(ValueError):
        plant.advance(1, np.array([0.0, np.nan, 0.0, 0.0]))
    assert plant.step_count == 0
    with pytest.raises(ValueError):
        Plant(af, np.zeros(16))
    with pytest.raises(ValueError):
        Plant(af, initial_state(af), dt_s=0.0)
    with pytest.raises(ValueError):
        ForcePulse("w", 1.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        ForcePulse("x", 1.0, 0.0, -1.0)
    with pytest.raises(ValueError):
        Disturbances(torque="d3")


def test_command_as_list_is_accepted(af):
    plant = Plant(af, initial_state(af, position_m=(0, 0, 1), rotors="hover"), ground_z_m=None)
    plant.advance(10, [af.hover_rotor_speed_rad_s] * 4)
    assert plant.x[2] == pytest.approx(1.0, abs=1e-12)


# ------------------------------------------------------------------ rotors


def test_rotor_response_and_limits_in_the_plant(af):
    plant = Plant(af, initial_state(af, position_m=(0, 0, 100)), ground_z_m=None)
    cmd = np.array([400.0, 5000.0, -100.0, 0.0])
    plant.advance(50, cmd)                             # 1/K_m = 50 ms
    w = plant.x[13:]
    assert w[0] == pytest.approx(400.0 * (1 - math.exp(-1.0)), rel=1e-9)
    assert w[1] == pytest.approx(af.rotor_speed_max_rad_s * (1 - math.exp(-1.0)), rel=1e-9)
    assert w[2] == 0.0 and w[3] == 0.0


# ------------------------------------------------------------------ disturbances


@pytest.mark.parametrize("t, d1, d2", [
    (1.0, -0.03146312821982144, -0.24926710000886648),
    (2.5, -0.028577036572890166, -0.33541019662496885),
    (7.3, -0.030274956622660554, -0.28389941762156884),
])
def test_d1_d2_values(t, d1, d2):
    assert torque_disturbance_nm("d1", t) == pytest.approx(d1, rel=1e-12)
    assert torque_disturbance_nm("d2", t) == pytest.approx(d2, rel=1e-12)
    assert torque_disturbance_nm(None, t) == 0.0
    # At t = 0 the sines vanish: d1 = 0.01, d2 = 0.1 + 0.1.
    assert torque_disturbance_nm("d1", 0.0) == pytest.approx(0.01)
    assert torque_disturbance_nm("d2", 0.0) == pytest.approx(0.2)
    dist = Disturbances(torque="d2", torque_axes=(1, 0, 1))
    np.testing.assert_allclose(dist.torque_body_nm(t), [d2, 0.0, d2], rtol=1e-12)


def _integral_d1(t):
    a, b = 0.024 * math.pi, 1.32 * math.pi
    return 0.01 * t + 0.01 * (1 - math.cos(a * t)) / a + 0.05 * (1 - math.cos(b * t)) / b


def _integral_d2(t):
    a, b = 0.24 * math.pi, 1.32 * math.pi
    return 0.1 * t + 0.1 * math.sin(a * t) / a + 0.5 * (1 - math.cos(b * t)) / b


@pytest.mark.parametrize("kind, axes, integral", [
    ("d1", (1, 0, 0), _integral_d1),
    ("d2", (0, 0, 1), _integral_d2),
    ("d1", (0, 1, 0), _integral_d1),
])
def test_torque_disturbance_in_the_plant(af, kind, axes, integral):
    # Rotors off and rotation about one principal axis: J ω̇ = d(t) exactly.
    plant = Plant(af, initial_state(af), disturbances=Disturbances(torque=kind, torque_axes=axes),
                  ground_z_m=None)
    run(plant, 1.7, np.zeros(4), chunk=20)
    expected = np.array(axes, dtype=float) * integral(1.7) / af.inertia_kg_m2
    np.testing.assert_allclose(plant.x[10:13], expected, rtol=1e-9, atol=1e-12)


def test_default_torque_axes_are_all_three(af):
    dist = Disturbances(torque="d1")
    assert tuple(dist.torque_axes) == (1.0, 1.0, 1.0)
    np.testing.assert_allclose(dist.torque_body_nm(1.0), [-0.03146312821982144] * 3, rtol=1e-12)


@pytest.mark.parametrize("axis, magnitude", [("x", 2.0), ("y", 4.0), ("z", -2.0)])
def test_force_pulse_timing_and_impulse(af, axis, magnitude):
    # Hovering: only the pulse accelerates the vehicle; Δv = F T / m.
    i = "xyz".index(axis)
    pulse = ForcePulse(axis, magnitude, start_s=0.1, duration_s=0.25)
    plant = Plant(af, initial_state(af, position_m=(0, 0, 5), rotors="hover"),
                  disturbances=Disturbances(force_pulses=[pulse]), ground_z_m=None)
    cmd = hover_cmd(af)
    m = af.mass_kg
    run(plant, 0.1, cmd)
    assert plant.x[3 + i] == pytest.approx(0.0, abs=1e-12)            # not before start
    run(plant, 0.1, cmd)
    assert plant.x[3 + i] == pytest.approx(magnitude * 0.1 / m, rel=1e-9)   # during
    run(plant, 0.15, cmd)
    assert plant.t_s == pytest.approx(0.35)
    assert plant.x[3 + i] == pytest.approx(magnitude * 0.25 / m, rel=1e-9)  # F T / m
    run(plant, 0.5, cmd)
    assert plant.x[3 + i] == pytest.approx(magnitude * 0.25 / m, rel=1e-9)  # and no more
    others = [j for j in range(3) if j != i]
    np.testing.assert_allclose(plant.x[3 + np.array(others)], 0.0, atol=1e-9)


def test_force_pulse_off_the_step_grid(af):
    pulse = ForcePulse("x", 2.0, start_s=0.1003, duration_s=0.2501)
    plant = Plant(af, initial_state(af, position_m=(0, 0, 5), rotors="hover"),
                  disturbances=Disturbances(force_pulses=[pulse]), ground_z_m=None)
    run(plant, 1.0, hover_cmd(af))
    dv = 2.0 * 0.2501 / af.mass_kg
    assert abs(plant.x[3] - dv) <= 2.0 * plant.dt_s / af.mass_kg


def test_pulses_from_scenario_specs_are_accepted(af):
    spec = types.SimpleNamespace(axis="y", magnitude_n=2.0, start_s=0.0, duration_s=0.1)
    plant = Plant(af, initial_state(af, position_m=(0, 0, 5), rotors="hover"),
                  disturbances=Disturbances(force_pulses=[spec]), ground_z_m=None)
    run(plant, 0.2, hover_cmd(af))
    assert plant.x[4] == pytest.approx(2.0 * 0.1 / af.mass_kg, rel=1e-9)
    # The wrench helper for logs agrees with the definition (inclusive ends).
    force, torque = plant.disturbance_wrench(0.1)
    np.testing.assert_array_equal(force, [0.0, 2.0, 0.0])
    np.testing.assert_array_equal(plant.disturbance_wrench(0.1001)[0], 0.0)


def test_pulse_shows_in_the_accelerometer(af):
    plant = Plant(af, initial_state(af, position_m=(0, 0, 5), rotors="hover"),
                  disturbances=Disturbances(force_pulses=[ForcePulse("x", 2.0, 0.0, 1.0)]), ground_z_m=None)
    plant.advance(10, hover_cmd(af))
    sf = plant.specific_force_body_m_s2()
    assert sf[0] == pytest.approx(2.0 / af.mass_kg, rel=1e-6)
    assert sf[2] == pytest.approx(af.gravity_m_s2, rel=1e-6)
    out = np.empty(3)                                   # the firmware's reused buffer: the same reading
    assert plant.specific_force_body_m_s2(out) is out
    np.testing.assert_array_equal(out, sf)


# ------------------------------------------------------------------ ground


def test_resting_on_the_ground(af):
    plant = Plant(af, initial_state(af))
    assert plant.on_ground
    run(plant, 2.0, np.zeros(4))
    assert plant.on_ground and plant.touchdowns == []
    np.testing.assert_array_equal(plant.x[0:6], 0.0)
    np.testing.assert_allclose(plant.specific_force_body_m_s2(), [0, 0, af.gravity_m_s2], atol=1e-12)


def test_stays_down_below_weight_but_rotors_respond(af):
    plant = Plant(af, initial_state(af))
    cmd = hover_cmd(af, 0.99)
    run(plant, 0.05, cmd)                               # 1/K_m
    np.testing.assert_allclose(plant.x[13:], cmd * (1 - math.exp(-1.0)), rtol=1e-9)
    run(plant, 3.0, cmd)
    assert plant.on_ground and plant.x[2] == 0.0
    np.testing.assert_allclose(plant.x[13:], cmd, rtol=1e-9)


def test_take_off_when_thrust_exceeds_weight(af):
    plant = Plant(af, initial_state(af))
    cmd = hover_cmd(af, 1.1)
    lift_off_s = None
    while plant.t_s < 0.5:
        plant.advance(1, cmd)
        if lift_off_s is None and not plant.on_ground:
            lift_off_s = plant.t_s
    # Ω(t) = 1.1 Ω_h (1 − e^{−K_m t}) crosses Ω_h at ln(11)/K_m.
    expected = math.log(11.0) / af.motor_bandwidth_1_s
    assert expected <= lift_off_s <= expected + 2 * plant.dt_s
    assert plant.x[2] > 0.01 and plant.x[5] > 0.0
    assert plant.touchdowns == []


def test_touchdown_is_recorded_with_its_speed(af):
    h = 1.0
    q0 = quat.from_euler(0.2, -0.1, 0.7)
    plant = Plant(af, initial_state(af, position_m=(0.3, 0.4, h), quaternion=q0))
    assert not plant.on_ground
    run(plant, 1.0, np.zeros(4))
    assert plant.on_ground and len(plant.touchdowns) == 1
    t_td, v_td = plant.touchdowns[0]
    g = af.gravity_m_s2
    assert math.sqrt(2 * h / g) <= t_td <= math.sqrt(2 * h / g) + plant.dt_s
    assert v_td == pytest.approx(-math.sqrt(2 * g * h), abs=g * plant.dt_s)
    x = plant.x
    np.testing.assert_array_equal(x[0:3], [0.3, 0.4, 0.0])
    np.testing.assert_array_equal(x[3:6], 0.0)
    np.testing.assert_array_equal(x[10:13], 0.0)
    # Levelled, yaw kept.
    roll, pitch, yaw = quat.to_euler(x[6:10])
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12
    assert yaw == pytest.approx(0.7, abs=1e-12)


def test_land_then_take_off_again(af):
    plant = Plant(af, initial_state(af, position_m=(0, 0, 0.5), rotors="hover"))
    run(plant, 1.0, hover_cmd(af, 0.9))                  # sinks and lands
    assert plant.on_ground and len(plant.touchdowns) == 1
    assert plant.touchdowns[0][1] < 0.0
    run(plant, 1.0, hover_cmd(af, 1.1))
    assert not plant.on_ground and plant.x[2] > 0.05


def test_floor_at_other_height(af):
    plant = Plant(af, initial_state(af, position_m=(0, 0, 2.0)), ground_z_m=1.5)
    run(plant, 1.0, np.zeros(4))
    assert plant.on_ground and plant.x[2] == 1.5
    # Started below a floor: put on it.
    low = Plant(af, initial_state(af, position_m=(0, 0, -1.0)), ground_z_m=0.0)
    assert low.on_ground and low.x[2] == 0.0


def test_no_floor_means_no_contact(af):
    plant = Plant(af, initial_state(af), ground_z_m=None)
    assert not plant.on_ground
    run(plant, 0.5, np.zeros(4))
    assert plant.x[2] < -1.0 and plant.touchdowns == []


def test_upward_pulse_lifts_a_resting_vehicle(af):
    pulse = ForcePulse("z", 2.0 * af.mass_kg * af.gravity_m_s2, 0.1, 0.1)
    plant = Plant(af, initial_state(af), disturbances=Disturbances(force_pulses=[pulse]))
    run(plant, 0.1, np.zeros(4))
    assert plant.on_ground
    run(plant, 0.05, np.zeros(4))
    assert not plant.on_ground and plant.x[5] > 0.0


# ------------------------------------------------------------------ uncertainty


def test_heavier_vehicle_sinks_at_the_nominal_hover_command(af):
    heavy = af.scaled(1.3, 1.3)
    x0 = initial_state(af, position_m=(0, 0, 10), rotors="hover")
    nominal = Plant(af, x0, ground_z_m=None)
    truth = Plant(heavy, x0, ground_z_m=None)
    run(nominal, 1.0, hover_cmd(af))
    run(truth, 1.0, hover_cmd(af))
    assert nominal.x[2] == pytest.approx(10.0, abs=1e-9)
    sink = 0.5 * af.gravity_m_s2 * (1.0 - 1.0 / 1.3) * 1.0 ** 2
    assert truth.x[2] == pytest.approx(10.0 - sink, rel=1e-9)


def test_heavier_inertia_turns_slower(af):
    x0 = initial_state(af, position_m=(0, 0, 10), rotors="hover")
    cmd = hover_cmd(af) * np.array([1.0, 0.99, 1.0, 1.01])    # roll torque
    a = Plant(af, x0, ground_z_m=None)
    b = Plant(af.scaled(1.0, 1.3), x0, ground_z_m=None)
    a.advance(20, cmd)
    b.advance(20, cmd)
    assert a.x[10] > 0.0
    assert b.x[10] == pytest.approx(a.x[10] / 1.3, rel=1e-4)


def test_rotor_reaction_option_reaches_the_plant(af):
    x0 = initial_state(af, position_m=(0, 0, 10), rotors="hover")
    cmd = hover_cmd(af) * np.array([1.0, 1.05, 1.0, 1.05])   # yaw +
    off = Plant(af, x0, ground_z_m=None)
    on = Plant(af, x0, ground_z_m=None, rotor_reaction_torque=True)
    off.advance(5, cmd)
    on.advance(5, cmd)
    assert on.x[12] > off.x[12] > 0.0


def test_plant_kernel_cache_depends_on_the_dynamics_source():
    """numba keys cache=True on the kernel's own file; the plant folds dynamics.py in, so an
    edit of the physics alone cannot leave a stale compiled plant loop on disk."""
    import hashlib
    from pathlib import Path

    from sim_vehicle.vehicle import plant as plant_module
    cache_file = getattr(getattr(plant_module._advance, "_cache", None), "_cache_file", None)
    if cache_file is None or not hasattr(cache_file, "_source_stamp"):
        pytest.skip("this numba has no cache internals to tie")
    own = hashlib.sha256(Path(plant_module.__file__).read_bytes()).digest()
    dyn_hash = hashlib.sha256(Path(dyn.__file__).read_bytes()).digest()
    assert cache_file._source_stamp == hashlib.sha256(own + dyn_hash).digest()
