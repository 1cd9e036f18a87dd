"""FlightCore (onboard/flight.py): the mode sequence, the failsafes and the landing.

The estimator is the real one, fed with synthetic IMU samples and mocap frames; the path
and the controller are small fakes that record what they were asked, so the tests can say
exactly which reference and state the core used.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.control.types import Command, Reference
from onboard.estimation.estimator import EstimatorSettings, StateEstimator
from onboard.flight import FlightCore, FlightSettings, Mode
from onboard.model import quaternion as Q
from onboard.model.airframe import load_airframe

AF = load_airframe()
G = AF.gravity_m_s2
HOVER_N = AF.mass_kg * G
PERIOD = 0.02            # 50 Hz control


class FakePath:
    name = "fake"

    def __init__(self, duration_s=2.0, end_z=1.0, start_z=1.0):
        self.duration_s = duration_s
        self.start_z, self.end_z = start_z, end_z
        self.asked: list[float] = []

    def reference(self, t_s):
        self.asked.append(t_s)
        u = min(max(t_s / self.duration_s, 0.0), 1.0)
        z = self.start_z + (self.end_z - self.start_z) * u
        return Reference(t_s=t_s, position_m=np.array([0.0, 0.0, z]))


class FakeController:
    """Hover thrust plus a torque that marks the command as this controller's."""

    def __init__(self, torque=(0.01, -0.02, 0.003)):
        self.torque = np.array(torque)
        self.calls: list[tuple] = []

    def compute(self, state, ref):
        self.calls.append((state, ref))
        return Command(thrust_n=HOVER_N, torque_body_nm=self.torque.copy())

    def reset(self):
        self.calls.clear()


class Feeder:
    """Feeds the estimator and the core: IMU at 100 Hz, mocap at 50 Hz, telemetry with
    every IMU sample; each can be cut at a chosen time."""

    def __init__(self, core, position=(0.0, 0.0, 1.0), q=(1.0, 0.0, 0.0, 0.0)):
        self.core = core
        self.position = np.array(position, float)
        self.q = np.array(q, float)
        self.mocap_until = math.inf
        self.link_until = math.inf
        self.t_next_imu = 0.0
        self.t_next_mocap = 0.0
        self.last_mocap = None
        self.last_telemetry = None

    def advance(self, t):
        est = self.core.estimator
        while self.t_next_imu <= t + 1e-12:
            ti = self.t_next_imu
            if ti <= self.link_until:
                f_b = Q.rotation_matrix(self.q).T @ np.array([0.0, 0.0, G])
                est.on_imu(ti, [0.0, 0.0, 0.0], f_b)
                self.core.on_telemetry(ti)
                self.last_telemetry = ti
            self.t_next_imu = round(ti + 0.01, 9)
        while self.t_next_mocap <= t + 1e-12:
            tm = self.t_next_mocap
            if tm <= self.mocap_until:
                est.on_mocap(tm, self.position, self.q)
                self.last_mocap = tm
            self.t_next_mocap = round(tm + 0.02, 9)


def make_core(path=None, controller=None, **settings):
    est = StateEstimator(EstimatorSettings(gravity_m_s2=G))
    return FlightCore(AF, controller or FakeController(), path or FakePath(), est, FlightSettings(**settings))


def run(core, feeder, t0, t1, *, phase=0.0, stop=None):
    """Step the core at 50 Hz from t0 to t1 (control instants at phase + k·period);
    returns [(t, actions)]."""
    out = []
    k = 0
    while True:
        t = round(t0 + phase + k * PERIOD, 9)
        if t > t1 + 1e-9:
            return out
        feeder.advance(t)
        actions = core.step(t)
        out.append((t, actions))
        if stop is not None and stop(core):
            return out
        k += 1


def flying_core(**kw):
    """A core that has gone through the start-up and is flying (motors already running,
    as for an airborne start)."""
    core = make_core(**kw)
    feeder = Feeder(core)
    core.telemetry.motors_running = True
    run(core, feeder, 0.0, 0.04)
    assert core.mode is Mode.FLYING
    return core, feeder


def kinds(actions):
    return [a.kind for a in actions]


# ------------------------------------------------------------------ start-up

def test_waiting_sends_subscription_and_repeats_it_until_telemetry_arrives():
    core = make_core()
    assert core.mode is Mode.WAITING
    sent = [t for t in np.arange(0.0, 1.6, PERIOD)
            if kinds(core.step(round(float(t), 9))) == ["subscribe"]]
    assert sent == pytest.approx([0.0, 0.5, 1.0, 1.5])
    assert core.mode is Mode.WAITING          # no telemetry, no mocap: nothing else happens


def test_waiting_needs_both_telemetry_and_mocap():
    core = make_core()
    core.on_telemetry(0.0)
    core.estimator.on_imu(0.0, [0, 0, 0], [0, 0, G])
    core.step(0.0)
    assert core.mode is Mode.WAITING          # no mocap yet
    core.estimator.on_mocap(0.01, [0, 0, 0], [1, 0, 0, 0])
    core.on_telemetry(0.01)
    core.step(0.02)
    assert core.mode is Mode.STARTING


def test_start_sequence_subscribe_then_motors_then_flying():
    path, ctrl = FakePath(), FakeController()
    core = make_core(path, ctrl)
    feeder = Feeder(core, position=(0.0, 0.0, 0.0))
    log = run(core, feeder, 0.0, 0.45)
    # t = 0: the subscription goes out; telemetry and mocap are there: STARTING, and the
    # motor start goes out in the same step (its retry timer is its own)
    assert kinds(log[0][1]) == ["subscribe", "motors"]
    assert core.mode is Mode.STARTING
    # with STATUS saying "not running" the core asks for the motors, never for control
    motor_starts = [(t, a) for t, acts in log for a in acts if a.kind == "motors"]
    assert motor_starts and all(a.start is True for _, a in motor_starts)
    assert not [a for _, acts in log for a in acts if a.kind == "control"]
    first_start = motor_starts[0][0]
    assert len(motor_starts) == 1 and first_start == 0.0
    assert core.mode is Mode.STARTING and core.path_t0_s is None
    # retried every resend_s while the motors do not run
    more = run(core, feeder, log[-1][0] + PERIOD, first_start + 1.05)
    retries = [t for t, acts in more if "motors" in kinds(acts)]
    assert retries == pytest.approx([first_start + 0.5, first_start + 1.0])
    # STATUS says running: the path starts now and the first control goes out at once
    core.telemetry.motors_running = True
    t = round(more[-1][0] + PERIOD, 9)
    feeder.advance(t)
    actions = core.step(t)
    assert core.mode is Mode.FLYING
    assert core.path_t0_s == t and core.path_time_s(t + 1.0) == pytest.approx(1.0)
    assert kinds(actions) == ["control"]
    assert path.asked[-1] == 0.0
    state, ref = ctrl.calls[-1]
    np.testing.assert_allclose(state.position_m, [0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(actions[0].command.torque_body_nm, ctrl.torque)
    assert [e.severity for e in core.events] == ["info", "info"]


def test_airborne_start_flies_without_asking_for_the_motors():
    core = make_core()
    feeder = Feeder(core)
    core.telemetry.motors_running = True
    log = run(core, feeder, 0.0, 0.1)
    assert core.mode is Mode.FLYING
    assert "motors" not in [k for _, acts in log for k in kinds(acts)]
    assert all(kinds(acts) == ["control"] for _, acts in log[1:])


def test_flying_uses_path_time_and_the_estimate():
    path, ctrl = FakePath(duration_s=10.0), FakeController()
    core = make_core(path, ctrl)
    feeder = Feeder(core, position=(0.3, -0.2, 1.1))
    core.telemetry.motors_running = True
    log = run(core, feeder, 0.0, 1.0)
    t0 = core.path_t0_s
    for t, acts in log:
        if t > t0:
            assert kinds(acts) == ["control"]
    assert path.asked[-1] == pytest.approx(log[-1][0] - t0)
    state, ref = ctrl.calls[-1]
    np.testing.assert_allclose(state.position_m, [0.3, -0.2, 1.1], atol=1e-6)
    assert core.last_command is not None and core.last_reference is ref


def test_path_end_holds_the_final_point():
    path = FakePath(duration_s=0.5, start_z=1.0, end_z=2.0)
    core = make_core(path)
    feeder = Feeder(core)
    core.telemetry.motors_running = True
    log = run(core, feeder, 0.0, 1.5)
    assert core.mode is Mode.HOLDING
    assert path.asked[-1] == 0.5                     # reference clamped to the end
    assert all(kinds(a) == ["control"] for _, a in log[1:])
    assert any("path complete" in e.text for e in core.events)


# ------------------------------------------------------------------ mocap loss

@pytest.mark.parametrize("phase", [0.0, 0.003, 0.011, 0.019])
def test_mocap_loss_is_declared_after_the_timeout_and_within_one_control_period(phase):
    core, feeder = flying_core()
    s = core.settings
    feeder.mocap_until = 1.0                      # last frame at t = 1.00 s
    log = run(core, feeder, 0.5, 2.0, phase=phase)
    assert feeder.last_mocap == pytest.approx(1.0)
    assert core.mode is Mode.MOCAP_LOST_DESCENT
    crit = [e for e in core.events if e.severity == "critical"]
    assert len(crit) == 1 and "mocap lost" in crit[0].text
    t_lost = crit[0].t_s
    age = t_lost - feeder.last_mocap
    assert age > s.mocap_timeout_s
    assert age <= s.mocap_timeout_s + 1.0 / s.control_rate_hz + 1e-9
    # every step up to then was a normal control step
    for t, acts in log:
        if t < t_lost:
            assert kinds(acts) == ["control"]
    # from then on: the descent (control commands, never the path's controller)
    assert all(kinds(acts) == ["control"] for t, acts in log if t >= t_lost)


def test_mocap_loss_not_declared_while_frames_arrive_just_inside_the_timeout():
    """A frame every 0.24 s (Vicon dropping 11 of 12 frames): at a control step the last
    frame is at most 0.22 s old, inside the 0.25 s timeout, so mocap is never lost."""
    core, feeder = flying_core(path=FakePath(duration_s=60.0))
    feeder.mocap_until = 0.06
    t = 0.06
    for k in range(200):
        t = round(0.06 + k * PERIOD, 9)
        feeder.advance(t)
        if k % 12 == 0:
            core.estimator.on_mocap(t, feeder.position, feeder.q)
        core.step(t)
    assert core.mode is Mode.FLYING


def test_mocap_lost_descent_commands_below_hover_when_not_descending():
    core, feeder = flying_core()
    s = core.settings
    feeder.mocap_until = 0.2
    run(core, feeder, 0.06, 0.6)
    assert core.mode is Mode.MOCAP_LOST_DESCENT
    m, k, vd = AF.mass_kg, s.descent_gain_1_s, s.descent_speed_m_s
    tel = core.telemetry
    tel.height_m = 1.0
    cases = {0.0: m * (G - k * vd), 0.5: m * (G - k * (vd + 0.5)),
             -vd: m * G, -1.0: m * (G + k * (1.0 - vd))}
    for climb, expected in cases.items():
        tel.climb_rate_m_s = climb
        acts = core.step(0.7)
        assert kinds(acts) == ["control"]
        assert acts[0].command.thrust_n == pytest.approx(expected, rel=1e-9)
    # below hover when climbing or holding height, above it when sinking too fast
    assert cases[0.0] < HOVER_N and cases[0.5] < cases[0.0] and cases[-1.0] > HOVER_N
    np.testing.assert_allclose(acts[0].command.torque_body_nm, 0.0)   # no descent controller: zero torque


def test_mocap_lost_descent_thrust_compensates_tilt_and_is_clipped():
    core, feeder = flying_core()
    feeder.mocap_until = 0.2
    roll = math.radians(40)
    feeder.q = Q.from_euler(roll, 0.0, 0.0)
    core.estimator.on_mocap(0.2, feeder.position, feeder.q)
    run(core, feeder, 0.22, 0.6)
    core.telemetry.height_m, core.telemetry.climb_rate_m_s = 1.0, 0.0
    acts = core.step(0.61)
    m, s = AF.mass_kg, core.settings
    assert acts[0].command.thrust_n == pytest.approx(m * (G - s.descent_gain_1_s * s.descent_speed_m_s)
                                                     / math.cos(roll), rel=1e-6)
    core.telemetry.climb_rate_m_s = 100.0        # absurd climb: thrust clipped at 0
    assert core.step(0.62)[0].command.thrust_n == 0.0
    core.telemetry.climb_rate_m_s = -100.0       # absurd sink: clipped at the maximum
    assert core.step(0.63)[0].command.thrust_n == pytest.approx(AF.max_thrust_n)


def test_mocap_lost_descent_uses_the_climb_rate_of_the_estimate_without_telemetry():
    core, feeder = flying_core()
    feeder.mocap_until = 0.2
    run(core, feeder, 0.06, 0.6)
    assert core.telemetry.climb_rate_m_s is None
    acts = core.step(0.61)
    vz = core.last_state.velocity_m_s[2]
    s = core.settings
    assert acts[0].command.thrust_n == pytest.approx(
        AF.mass_kg * (G + s.descent_gain_1_s * (-s.descent_speed_m_s - vz)), rel=1e-6)


def test_mocap_lost_descent_holds_level_at_the_current_heading():
    descent = FakeController(torque=(0.1, 0.2, 0.3))     # stands in for the H∞ attitude law
    est = StateEstimator(EstimatorSettings(gravity_m_s2=G))
    core = FlightCore(AF, FakeController(), FakePath(), est, FlightSettings(), descent_controller=descent)
    yaw = 1.2
    feeder = Feeder(core, q=Q.from_euler(0.15, -0.1, yaw))
    core.telemetry.motors_running = True
    feeder.mocap_until = 0.3
    run(core, feeder, 0.0, 0.7)
    assert core.mode is Mode.MOCAP_LOST_DESCENT
    state, ref = descent.calls[-1]
    np.testing.assert_allclose(Q.rotation_matrix(ref.quaternion),
                               np.array([[math.cos(yaw), -math.sin(yaw), 0.0],
                                         [math.sin(yaw), math.cos(yaw), 0.0],
                                         [0.0, 0.0, 1.0]]), atol=1e-9)
    np.testing.assert_allclose(core.last_command.torque_body_nm, [0.1, 0.2, 0.3])


def test_mocap_lost_descent_lands_and_stops_the_motors():
    core, feeder = flying_core()
    feeder.mocap_until = 0.2
    run(core, feeder, 0.06, 0.6)
    tel = core.telemetry
    tel.height_m, tel.climb_rate_m_s = 0.5, -0.5
    assert kinds(core.step(0.62)) == ["control"]
    tel.height_m, tel.climb_rate_m_s = 0.05, -0.4        # low but still sinking fast
    assert kinds(core.step(0.64)) == ["control"]
    tel.height_m, tel.climb_rate_m_s = 0.05, -0.02
    acts = core.step(0.66)
    assert kinds(acts) == ["motors"] and acts[0].start is False
    assert core.mode is Mode.LANDED
    assert "control" not in kinds(core.step(0.68))


# ------------------------------------------------------------------ vehicle link loss

@pytest.mark.parametrize("phase", [0.0, 0.007, 0.013])
def test_link_loss_is_reported_within_the_timeout_plus_one_period_and_stops_commanding(phase):
    core, feeder = flying_core()
    s = core.settings
    feeder.link_until = 1.0
    log = run(core, feeder, 0.5, 2.5, phase=phase)
    t_lost = next(e.t_s for e in core.events if e.severity == "critical")
    age = t_lost - feeder.last_telemetry
    assert s.link_timeout_s < age <= s.link_timeout_s + 1.0 / s.control_rate_hz + 1e-9
    assert age < 0.5                                  # the issue: report a lost link within 0.5 s
    assert core.mode is Mode.LINK_LOST
    crit = [e for e in core.events if e.severity == "critical"]
    assert len(crit) == 1 and "link lost" in crit[0].text
    for t, acts in log:
        if t < t_lost:
            assert kinds(acts) == ["control"]
        else:
            assert acts == []                         # nothing sent once the link is lost


def test_link_loss_is_latched_when_telemetry_returns():
    core, feeder = flying_core()
    feeder.link_until = 0.5
    run(core, feeder, 0.06, 1.2)
    assert core.mode is Mode.LINK_LOST
    feeder.link_until = math.inf
    log = run(core, feeder, 1.22, 2.0)
    assert core.mode is Mode.LINK_LOST and all(a == [] for _, a in log)


def test_link_loss_during_starting_and_during_descent():
    core = make_core()
    feeder = Feeder(core)
    run(core, feeder, 0.0, 0.1)
    assert core.mode is Mode.STARTING
    feeder.link_until = 0.1
    run(core, feeder, 0.12, 0.6)
    assert core.mode is Mode.LINK_LOST

    core, feeder = flying_core()
    feeder.mocap_until = 0.2
    run(core, feeder, 0.06, 0.6)
    assert core.mode is Mode.MOCAP_LOST_DESCENT
    feeder.link_until = 0.6
    log = run(core, feeder, 0.62, 1.2)
    assert core.mode is Mode.LINK_LOST and log[-1][1] == []


def test_no_link_loss_while_waiting():
    core = make_core()
    log = [core.step(round(k * PERIOD, 9)) for k in range(100)]
    assert core.mode is Mode.WAITING and not core.events
    assert sum(kinds(a) == ["subscribe"] for a in log) == 4


# ------------------------------------------------------------------ landing at the end of a ground path

def test_ground_path_lands_at_its_end_and_stops_the_motors():
    path = FakePath(duration_s=1.0, start_z=0.0, end_z=0.0)
    core = make_core(path, land_at_end=True)
    feeder = Feeder(core, position=(0.0, 0.0, 0.0))        # on the floor, at rest
    core.telemetry.motors_running = True
    log = run(core, feeder, 0.0, 2.0)
    t0 = core.path_t0_s
    # on the floor before the end (the take-off): not "landed"
    for t, acts in log:
        if t0 < t < t0 + 1.0 - 1e-9:
            assert kinds(acts) == ["control"]
    stops = [(t, a) for t, acts in log for a in acts if a.kind == "motors"]
    assert stops and all(a.start is False for _, a in stops)
    assert stops[0][0] == pytest.approx(t0 + 1.0, abs=PERIOD + 1e-9)
    assert core.mode is Mode.LANDED
    assert any("landed" in e.text for e in core.events)
    # no more control once the motors are told to stop (a repeated stop would be fine)
    after = [k for t, acts in log if t > stops[0][0] for k in kinds(acts)]
    assert "control" not in after and set(after) <= {"motors"}


def test_ground_path_keeps_flying_until_it_is_down_and_slow():
    path = FakePath(duration_s=0.5, start_z=1.0, end_z=0.0)
    core = make_core(path, land_at_end=True)
    feeder = Feeder(core, position=(0.0, 0.0, 0.3))        # still 30 cm up at the end
    core.telemetry.motors_running = True
    run(core, feeder, 0.0, 1.5)
    assert core.mode is Mode.HOLDING
    assert kinds(core.step(1.52)) == ["control"]
    feeder.position = np.array([0.0, 0.0, 0.02])
    log = run(core, feeder, 1.54, 3.5, stop=lambda c: c.mode is Mode.LANDED)
    assert core.mode is Mode.LANDED and kinds(log[-1][1]) == ["motors"]


def test_airborne_path_never_lands_at_its_end():
    path = FakePath(duration_s=0.5, start_z=0.0, end_z=0.0)
    core = make_core(path, land_at_end=False)
    feeder = Feeder(core, position=(0.0, 0.0, 0.0))
    core.telemetry.motors_running = True
    log = run(core, feeder, 0.0, 1.5)
    assert core.mode is Mode.HOLDING
    assert "motors" not in [k for _, a in log for k in kinds(a)]
