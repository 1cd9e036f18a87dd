"""The controller contract (onboard/control/base.py), checked for every registered controller.

New controllers are picked up from onboard.control.CONTROLLERS automatically.
"""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

from onboard.control import CONTROLLERS, make_controller
from onboard.control.base import Controller
from onboard.control.types import Command, Reference, VehicleState
from onboard.model.airframe import load_airframe

AIRFRAME = load_airframe()
NAMES = sorted(CONTROLLERS)


def _unit(rng, n=4):
    q = rng.normal(size=n)
    return q / np.linalg.norm(q)


def random_state(rng, with_rotors: bool) -> VehicleState:
    rotors = rng.uniform(AIRFRAME.rotor_speed_min_rad_s, AIRFRAME.rotor_speed_max_rad_s, 4) if with_rotors else None
    return VehicleState(t_s=float(rng.uniform(0, 100)), position_m=rng.uniform(-5, 5, 3),
                        velocity_m_s=rng.uniform(-2, 2, 3), quaternion=_unit(rng),   # q0 < 0 included
                        angular_velocity_rad_s=rng.uniform(-3, 3, 3), rotor_speed_rad_s=rotors)


def random_reference(rng) -> Reference:
    return Reference(t_s=float(rng.uniform(0, 100)), position_m=rng.uniform(-5, 5, 3),
                     velocity_m_s=rng.uniform(-1, 1, 3), acceleration_m_s2=rng.uniform(-2, 2, 3),
                     jerk_m_s3=rng.uniform(-3, 3, 3), yaw_rad=float(rng.uniform(-math.pi, math.pi)),
                     yaw_rate_rad_s=float(rng.uniform(-1, 1)), quaternion=_unit(rng),
                     angular_velocity_rad_s=rng.uniform(-1, 1, 3))


def test_registry_lists_the_hinf_controllers():
    assert {"hinf-quat", "hinf-quat-attitude"} <= set(CONTROLLERS)
    with pytest.raises(KeyError, match="unknown controller"):
        CONTROLLERS["no-such-law"]


@pytest.mark.parametrize("name", NAMES)
def test_class_and_signatures(name):
    cls = CONTROLLERS[name]
    assert issubclass(cls, Controller)
    assert cls.name == name
    init = list(inspect.signature(cls.__init__).parameters)
    assert init[:3] == ["self", "airframe", "gains"]
    compute = list(inspect.signature(cls.compute).parameters)
    assert compute == ["self", "state", "ref"]
    assert list(inspect.signature(cls.reset).parameters) == ["self"]
    assert cls.default_gains() is not None


@pytest.mark.parametrize("name", NAMES)
def test_command_schema_and_finite_outputs(name):
    rng = np.random.default_rng(1234)
    ctrl = make_controller(name, AIRFRAME)
    assert ctrl.name == name
    for k in range(300):
        state, ref = random_state(rng, with_rotors=bool(k % 2)), random_reference(rng)
        before = [np.copy(x) for x in (state.position_m, state.quaternion, ref.position_m, ref.quaternion)]
        cmd = ctrl.compute(state, ref)
        assert isinstance(cmd, Command)
        assert isinstance(cmd.thrust_n, float) and math.isfinite(cmd.thrust_n)
        assert 0.0 <= cmd.thrust_n <= AIRFRAME.max_thrust_n * (1 + 1e-9)
        tau = np.asarray(cmd.torque_body_nm)
        assert tau.shape == (3,) and tau.dtype == np.float64 and np.all(np.isfinite(tau))
        if cmd.desired_quaternion is not None:
            qd = np.asarray(cmd.desired_quaternion)
            assert qd.shape == (4,) and abs(np.linalg.norm(qd) - 1.0) < 1e-9
        if cmd.desired_angular_velocity_rad_s is not None:
            wd = np.asarray(cmd.desired_angular_velocity_rad_s)
            assert wd.shape == (3,) and np.all(np.isfinite(wd))
        after = (state.position_m, state.quaternion, ref.position_m, ref.quaternion)
        assert all(np.array_equal(b, a) for b, a in zip(before, after)), "compute() must not mutate its inputs"


@pytest.mark.parametrize("name", NAMES)
def test_reset_makes_runs_repeatable_and_instances_independent(name):
    rng = np.random.default_rng(7)
    t0 = 0.0
    seq = []
    for k in range(50):
        s, r = random_state(rng, with_rotors=False), random_reference(rng)
        s.t_s = r.t_s = t0 + 0.02 * k        # a time-ordered run, so stateful laws integrate
        s.position_m = r.position_m + rng.uniform(-0.1, 0.1, 3)
        seq.append((s, r))
    a = make_controller(name, AIRFRAME)
    b = make_controller(name, AIRFRAME)
    first = [a.compute(s, r) for s, r in seq]
    assert a.reset() is None
    again = [a.compute(s, r) for s, r in seq]
    for c1, c2 in zip(first, again):
        assert c1.thrust_n == c2.thrust_n and np.array_equal(c1.torque_body_nm, c2.torque_body_nm)
    # Interleaving another instance must not change anything (no shared/global state).
    a.reset()
    for (s, r), c1 in zip(seq, first):
        b.compute(random_state(rng, False), random_reference(rng))
        c = a.compute(s, r)
        assert c.thrust_n == c1.thrust_n and np.array_equal(c.torque_body_nm, c1.torque_body_nm)
