"""Formation over MAVLink, the vehicle side (autopilot + flight core) on the in-process simulator:
the leader's ODOMETRY in, AUTO.FOLLOW_TARGET, the timeout both ways, refusals, the separation
guard, and the vehicle's own ODOMETRY out. The leader here is a second MAVLink system (id 2)
whose ODOMETRY the test packs with pymavlink, as another vehicle's process would."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from onboard.flight import Mode
from onboard.links.mavlink.leader_link import leader_state_message
from onboard.links.mavlink.params import decode_int32, encode_int32
from tests.support.inprocess_autopilot import Sim

LEADER = 2
ACCEPTED, DENIED, TEMP = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_TEMPORARILY_REJECTED
FOLLOW = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 8)
FOLLOW_TARGET_MODE = (8 << 24) | (4 << 16)


class Leader:
    """A hovering (or moving) leader that sends its ODOMETRY every control period."""

    def __init__(self, sim: Sim, position_m):
        self.sim = sim
        self.position_m = np.asarray(position_m, float)
        self.mav = M.MAVLink(None, srcSystem=LEADER, srcComponent=1)
        self.parser = M.MAVLink(None)
        self.silent = False
        self.velocity_m_s = np.zeros(3)

    def fly(self, seconds: float, until=None) -> bool:
        for _ in range(int(round(seconds / 0.02))):
            if not self.silent:
                msg = leader_state_message(self.sim.t, self.position_m, self.velocity_m_s, [1, 0, 0, 0], [0, 0, 0])
                for m in self.parser.parse_buffer(msg.pack(self.mav)) or []:
                    self.sim.ap.handle(m, 0, self.sim.t, self.sim.t)
            self.sim.run(0.02)
            if until is not None and until(self.sim):
                return True
        return until is None


def set_param(sim: Sim, name: str, value):
    spec = sim.ap.params.spec(name)
    if spec.type == "INT32":
        out = sim.send(M.MAVLink_param_set_message(sim.ap.sysid, 1, name.encode(), encode_int32(value),
                                                   M.MAV_PARAM_TYPE_INT32))
        got = decode_int32([m for m in out if m.get_type() == "PARAM_VALUE"][0].param_value)
    else:
        out = sim.send(M.MAVLink_param_set_message(sim.ap.sysid, 1, name.encode(), float(value),
                                                   M.MAV_PARAM_TYPE_REAL32))
        got = [m for m in out if m.get_type() == "PARAM_VALUE"][0].param_value
    assert math.isclose(got, value, rel_tol=1e-6), (name, got)


def formation(sim: Sim, d=2.0, rho=0.0, sigma=0.0):
    set_param(sim, "TDM_FOL_LEAD", LEADER)
    set_param(sim, "TDM_FOL_D", d)
    set_param(sim, "TDM_FOL_RHO", rho)
    set_param(sim, "TDM_FOL_SIG", sigma)


def test_follow_target_flies_to_the_offset_and_shows_as_px4_follow_target():
    sim = Sim()
    sim.fly_to_hold()
    formation(sim, d=2.0, sigma=0.0)                  # behind the leader (its heading: yaw 0 = x)
    leader = Leader(sim, [2.0, 1.0, 1.5])
    leader.fly(0.2)
    assert sim.ack(M.MAV_CMD_DO_SET_MODE, *FOLLOW)[0] == ACCEPTED
    assert sim.core.mode is Mode.FOLLOWING
    leader.fly(8.0)
    assert np.linalg.norm(sim.position_m - [0.0, 1.0, 1.5]) < 0.1, sim.position_m
    hb = sim.next_msg("HEARTBEAT")
    assert hb.custom_mode == FOLLOW_TARGET_MODE
    # the vehicle's own ODOMETRY went out too (10 Hz on this link), in NED
    odo = [m for _, m in sim.received if m.get_type() == "ODOMETRY"]
    assert len(odo) > 50
    assert (odo[-1].x, odo[-1].y, odo[-1].z) == pytest.approx(
        (sim.position_m[0], -sim.position_m[1], -sim.position_m[2]), abs=0.05)


def test_leader_timeout_holds_never_before_and_rejoins():
    sim = Sim()
    sim.fly_to_hold()
    formation(sim)
    leader = Leader(sim, [2.0, 0.0, 1.5])
    leader.fly(0.2)
    assert sim.ack(M.MAV_CMD_DO_SET_MODE, *FOLLOW)[0] == ACCEPTED
    leader.fly(3.0)
    timeout = sim.ap.params.get("TDM_FOL_TO_S")
    t_last = sim.t - 0.02                               # the last sample's time stamp
    leader.silent = True
    assert leader.fly(3.0, until=lambda s: s.core.mode is Mode.HOLDING)
    held = sim.t
    assert timeout - 1e-6 <= held - t_last <= timeout + 0.02 + 0.002 + 1e-6    # + one control period (+ a sim step)
    assert any("leader 2 lost" in t for t in sim.texts())
    leader.silent = False
    t_back = sim.t
    assert leader.fly(1.0, until=lambda s: s.core.mode is Mode.FOLLOWING)
    assert sim.t - t_back <= 0.02 + 0.02 + 1e-6
    assert any("back: rejoining" in t for t in sim.texts())


def test_follow_refusals_say_why_and_change_nothing():
    sim = Sim()
    sim.run(1.0)
    formation(sim)
    result, text = sim.ack(M.MAV_CMD_DO_SET_MODE, *FOLLOW)
    assert result == DENIED and "take off first" in text
    sim.fly_to_hold()
    result, text = sim.ack(M.MAV_CMD_DO_SET_MODE, *FOLLOW)
    assert result == TEMP and "no state from vehicle 2" in text and sim.core.mode is Mode.HOLDING
    set_param(sim, "TDM_FOL_LEAD", 0)
    result, text = sim.ack(M.MAV_CMD_DO_SET_MODE, *FOLLOW)
    assert result == DENIED and "no leader" in text
    out = sim.send(M.MAVLink_param_set_message(sim.ap.sysid, 1, b"TDM_FOL_LEAD", encode_int32(1),
                                               M.MAV_PARAM_TYPE_INT32))
    assert [m.text for m in out if m.get_type() == "STATUSTEXT"][0].endswith("cannot follow itself")


def test_the_separation_guard_keeps_the_hold_point_clear_of_another_vehicle():
    sim = Sim()
    sim.fly_to_hold()
    hold = sim.position_m.copy()
    other = Leader(sim, hold + [0.3, 0.0, 0.0])         # another vehicle parked 0.3 m from our hold point
    other.fly(3.0)
    ref = sim.core.last_reference.position_m
    assert np.linalg.norm(ref - other.position_m) >= sim.ap.params.get("TDM_SEP_MIN") - 1e-6
    assert np.linalg.norm(sim.position_m - other.position_m) > 0.7


def test_timeout_and_separation_parameters_reach_a_team_already_heard():
    sim = Sim()
    sim.fly_to_hold()
    Leader(sim, [2.0, 0.0, 1.5]).fly(0.2)
    team = sim.core.team
    set_param(sim, "TDM_FOL_TO_S", 0.4)
    set_param(sim, "TDM_SEP_MIN", 1.2)
    assert team.tracker(LEADER).timeout_s == pytest.approx(0.4) and team.tracker(7).timeout_s == pytest.approx(0.4)
    assert team.guard.min_separation_m == pytest.approx(1.2)


def test_the_head_parameter_makes_a_predecessor_leader_follower_and_refuses_the_own_id():
    sim = Sim()
    formation(sim, d=1.5, sigma=180.0)
    assert sim.ap.follower_guidance().head_id == LEADER          # TDM_FOL_HEAD 0: the vehicle followed
    set_param(sim, "TDM_FOL_HEAD", 7)
    g = sim.ap.follower_guidance()
    assert g.leader_id == LEADER and g.head_id == 7
    out = sim.send(M.MAVLink_param_set_message(sim.ap.sysid, 1, b"TDM_FOL_HEAD", encode_int32(sim.ap.sysid),
                                               M.MAV_PARAM_TYPE_INT32))
    assert [m.text for m in out if m.get_type() == "STATUSTEXT"][0].endswith("cannot follow itself")


def test_another_vehicles_position_target_is_its_planned_acceleration_for_the_feed_forward():
    from onboard.links.mavlink.leader_link import planned_acceleration_message
    sim = Sim()
    sim.fly_to_hold()
    leader = Leader(sim, [2.0, 0.0, 1.5])
    leader.fly(0.2)
    msg = planned_acceleration_message(100, [2.0, 0.0, 1.5], [0, 0, 0], [0.5, -0.25, 1.0], 0.0, 0.0)
    for m in leader.parser.parse_buffer(msg.pack(leader.mav)) or []:
        sim.ap.handle(m, 0, sim.t, sim.t)
    tr = sim.core.team.tracker(LEADER)
    assert tr.using_planned_acceleration(sim.t)
    np.testing.assert_allclose(tr.estimate(sim.t).acceleration_m_s2, [0.5, -0.25, 1.0], atol=1e-5)   # float32 on the wire
    # and the vehicle streams its own reference on a team link
    from onboard.links.mavlink.autopilot import ID_POSITION_TARGET
    sim.ap.add_link(5, team=True)
    assert sim.ap.links[5].scheduler.interval_s(ID_POSITION_TARGET) == pytest.approx(0.02)


def test_the_broadcast_plan_excludes_the_avoidance_of_a_yielding_follower():
    """docs/formation.md §3.2: POSITION_TARGET_LOCAL_NED (the others' feed-forward) is guidance's
    plan BEFORE the guard and the avoidance; the reference flown carries the braking term."""
    from onboard.links.mavlink import frames
    sim = Sim()
    sim.fly_to_hold()
    formation(sim, d=2.0, sigma=0.0)
    leader = Leader(sim, [2.0, 0.0, 1.5])
    leader.fly(0.2)
    assert sim.ack(M.MAV_CMD_DO_SET_MODE, *FOLLOW)[0] == ACCEPTED
    leader.fly(6.0)
    # the leader is suddenly 1 m away and closing at 2 m/s: R = 0.95 + min(2²/5, 1) = 1.75 m, weight 1,
    # braking min(2²/(2·0.2), 5) = 5 m/s² away from it (−x); the follower's set-point stays 2 m behind it
    leader.position_m = sim.position_m + [1.0, 0.0, 0.0]
    leader.velocity_m_s = np.array([-2.0, 0.0, 0.0])
    leader.fly(0.04)
    core = sim.core
    assert core.mode is Mode.FOLLOWING and core.team.avoidance_steps > 0
    flown, planned = core.last_reference, core.planned_reference
    assert flown.acceleration_m_s2[0] - planned.acceleration_m_s2[0] < -3.0     # the braking term, away
    msg = sim.ap._position_target(sim.t)
    np.testing.assert_allclose([msg.afx, msg.afy, msg.afz], frames.acceleration_ned_m_s2(planned.acceleration_m_s2),
                               atol=1e-5)
    # and the in-process team runner broadcasts from the same place
    from sim_vehicle.flights.team import _flown_reference

    class _S:
        pass
    s = _S()
    s.core = core
    assert _flown_reference(s, core.last_state.t_s) is planned
