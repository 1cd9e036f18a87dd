"""Choosing the controller at run time: MAVLink parameter TDM_CTRL (docs/mavlink.md).

On the floor any flight law may take over; in the air a switch is refused unless
TDM_CTRL_AIRSW allows it and it is bumpless, and then the two laws' commands are blended.
Flown on the in-process simulator with the real plant, firmware and estimator.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from onboard.control.lqr import LqrHover
from onboard.flight import BUMPLESS_THRUST_N, CONTROLLER_BLEND_S, FlightCommandError, Mode
from onboard.links.mavlink.params import FLIGHT_CONTROLLERS
from tests.support.inprocess_autopilot import Sim

INT32 = M.MAV_PARAM_TYPE_INT32
LQR = FLIGHT_CONTROLLERS.index("lqr")


def set_int(sim: Sim, name: str, value: int):
    from onboard.links.mavlink.params import encode_int32
    out = sim.send(M.MAVLink_param_set_message(sim.ap.sysid, 1, name.encode(), encode_int32(value), INT32))
    values = [m for m in out if m.get_type() == "PARAM_VALUE"]
    assert len(values) == 1, out
    from onboard.links.mavlink.params import decode_int32
    return decode_int32(values[0].param_value), [m.text for m in out if m.get_type() == "STATUSTEXT"]


def test_the_default_is_the_boot_controller_and_a_switch_on_the_floor_is_taken():
    sim = Sim()
    sim.run(1.0)
    assert sim.ap.params.get("TDM_CTRL") == FLIGHT_CONTROLLERS.index("hinf-quat")
    value, texts = set_int(sim, "TDM_CTRL", LQR)
    assert (value, texts) == (LQR, [])
    assert sim.core.controller.name == "lqr"
    # and it flies: take-off and hold with the LQR about hover
    sim.fly_to_hold()
    sim.run(3.0)
    assert abs(sim.position_m[2] - 1.5) < 0.1
    assert any("controller 'lqr'" in e.text for e in sim.core.events)


def test_in_the_air_the_switch_is_refused_unless_allowed_then_bumpless_and_blended():
    sim = Sim()
    sim.fly_to_hold()
    sim.run(2.0)
    value, texts = set_int(sim, "TDM_CTRL", LQR)
    assert value == FLIGHT_CONTROLLERS.index("hinf-quat")          # the old value: refused
    assert texts and "in the air" in texts[0] and "TDM_CTRL_AIRSW" in texts[0]
    assert sim.core.controller.name == "hinf-quat"

    assert set_int(sim, "TDM_CTRL_AIRSW", 1) == (1, [])
    hold = sim.core.last_reference.position_m.copy()

    def thrust_steps(seconds):
        f = []
        t_end = sim.t + seconds
        while sim.t < t_end:
            sim.run(0.02)
            f.append(sim.core.last_command.thrust_n)
            assert np.linalg.norm(sim.position_m - hold) < 0.1
        return np.abs(np.diff(f))
    before = thrust_steps(1.0)                       # the step-to-step jitter of a hold
    value, texts = set_int(sim, "TDM_CTRL", LQR)
    assert (value, texts) == (LQR, [])
    assert sim.core.controller.name == "lqr" and sim.core.mode is Mode.HOLDING
    after = thrust_steps(4.0)
    # no step at the hand-over beyond the hold's own jitter (the LQR's is larger than the H∞'s)
    assert after[:40].max() < 2.0 * before.max() + 0.1
    assert sim.core._blend_from is None                  # the blend ended after CONTROLLER_BLEND_S
    assert any("bumpless" in e.text for e in sim.core.events)


class _Offset(LqrHover):
    """The LQR with a thrust offset: a law that does not agree with the active one."""

    def compute(self, state, ref):
        cmd = super().compute(state, ref)
        cmd.thrust_n += 2.0 * BUMPLESS_THRUST_N
        return cmd


def test_a_switch_that_is_not_bumpless_is_refused_and_changes_nothing():
    sim = Sim()
    sim.fly_to_hold()
    core = sim.core
    before = core.controller
    offset = _Offset(core.airframe)
    why = core.controller_switch_refusal(offset, allow_in_air=True)
    assert why is not None and why.startswith("not bumpless: df ")
    assert 0.7 < float(why.split("df ")[1].split(" N")[0]) < 1.3    # the 1 N offset, give or take the laws' own difference
    with pytest.raises(FlightCommandError, match="controller switch refused: not bumpless"):
        core.switch_controller(offset, allow_in_air=True)
    assert core.controller is before and core._blend_from is None
    # the same law without the offset is bumpless
    assert core.controller_switch_refusal(LqrHover(core.airframe), allow_in_air=True) is None


def test_blend_weights_run_from_the_old_to_the_new_law():
    sim = Sim()
    sim.fly_to_hold()
    core = sim.core
    sim.ap.params.set("TDM_CTRL_AIRSW", 1)
    core.switch_controller(LqrHover(core.airframe), allow_in_air=True)
    old, t0 = core._blend_from
    sim.run(CONTROLLER_BLEND_S / 2)
    state, ref, cmd = core.last_state, core.last_reference, core.last_command
    w = (state.t_s - t0) / CONTROLLER_BLEND_S
    assert 0.3 < w < 0.7
    # recompute both laws on the same inputs: the command is their blend (the laws are
    # memoryless about hover except hinf-quat's z integral, reset by neither call here)
    new_f = core.controller.compute(state, ref).thrust_n
    old_f = old.compute(state, ref).thrust_n
    assert cmd.thrust_n == pytest.approx(w * new_f + (1 - w) * old_f, abs=1e-6)
