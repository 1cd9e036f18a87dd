"""Team safety (issue 11; docs/formation.md §5), in process, no sockets: a follower never
follows its leader into the ground or into a landing, no reference from outside below the
minimum altitude, never armed on the floor pushing against it, the ground-station failsafe off
by default and the same for a follower when on.

The follower is the autopilot + flight core on the in-process simulator (tests/support); its
leader is a second MAVLink system (id 2) whose ODOMETRY, HEARTBEAT and EXTENDED_SYS_STATE the
test packs with pymavlink, as the leader's process would."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from onboard.flight import Mode
from onboard.guidance.leader_state import LeaderActivity, LeaderTracker
from onboard.links.mavlink import px4_modes
from onboard.links.mavlink.autopilot import vehicle_activity
from onboard.links.mavlink.leader_link import leader_state_message
from onboard.links.mavlink.px4_modes import PX4Mode
from tests.support.inprocess_autopilot import Sim
from tests.unit.test_autopilot_formation import FOLLOW, LEADER, formation, set_param

ACCEPTED, TEMP = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED
PERIOD = 0.02
MIN_ALT_M = 0.5                  # TDM_FOL_MIN_ALT's default
MEASURED: dict[str, float] = {}  # printed with -s (docs/results.md)
ON_GROUND, IN_AIR, LANDING_S = M.MAV_LANDED_STATE_ON_GROUND, M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_LANDING
ACTIVE, CRITICAL, EMERGENCY = M.MAV_STATE_ACTIVE, M.MAV_STATE_CRITICAL, M.MAV_STATE_EMERGENCY

# (what the leader says: PX4 mode, armed, system status, landed state) → what the follower reads
LEADER_STATES = {
    "landing": (PX4Mode.AUTO_LAND, True, ACTIVE, LANDING_S, LeaderActivity.LANDING),
    "returning": (PX4Mode.AUTO_RTL, True, ACTIVE, IN_AIR, LeaderActivity.LANDING),
    "landed": (PX4Mode.AUTO_LOITER, True, ACTIVE, ON_GROUND, LeaderActivity.LANDED),
    "disarmed": (PX4Mode.AUTO_LOITER, False, M.MAV_STATE_STANDBY, ON_GROUND, LeaderActivity.DISARMED),
    "mocap lost": (PX4Mode.AUTO_LAND, True, CRITICAL, LANDING_S, LeaderActivity.FAILSAFE),
    "link lost": (PX4Mode.AUTO_LAND, True, EMERGENCY, M.MAV_LANDED_STATE_UNDEFINED, LeaderActivity.FAILSAFE),
}
FLYING = (PX4Mode.AUTO_LOITER, True, ACTIVE, IN_AIR)


class Leader:
    """Another vehicle: its ODOMETRY every control period, its HEARTBEAT once a second and its
    EXTENDED_SYS_STATE twice, both also at once when its status changes (as the autopilot does)."""

    def __init__(self, sim: Sim, position_m, status=FLYING, send_status: bool = True):
        self.sim = sim
        self.position_m = np.asarray(position_m, float)
        self.velocity_m_s = np.zeros(3)
        self.mav = M.MAVLink(None, srcSystem=LEADER, srcComponent=1)
        self.parser = M.MAVLink(None)
        self.silent = False
        self.send_status = send_status
        self.status = status
        self._t_hb = self._t_ess = -math.inf

    def say(self, status) -> None:
        self.status = status
        self._t_hb = self._t_ess = -math.inf          # at once

    def _deliver(self, msg) -> None:
        for m in self.parser.parse_buffer(msg.pack(self.mav)) or []:
            self.sim.ap.handle(m, 1, self.sim.t, self.sim.t)

    def fly(self, seconds: float, until=None, descend_m_s: float = 0.0, floor_m: float = 0.0) -> bool:
        for _ in range(int(round(seconds / PERIOD))):
            if descend_m_s:
                self.position_m[2] = max(floor_m, self.position_m[2] - descend_m_s * PERIOD)
                self.velocity_m_s = np.array([0.0, 0.0, -descend_m_s if self.position_m[2] > floor_m else 0.0])
            if not self.silent:
                t = self.sim.t
                if self.send_status and t - self._t_hb >= 1.0:
                    mode, armed, sys_status, _ = self.status
                    self._deliver(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                                              px4_modes.base_mode(mode, armed), px4_modes.encode(mode),
                                                              sys_status, 3))
                    self._t_hb = t
                if self.send_status and t - self._t_ess >= 0.5:
                    self._deliver(M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, self.status[3]))
                    self._t_ess = t
                self._deliver(leader_state_message(t, self.position_m, self.velocity_m_s, [1, 0, 0, 0], [0, 0, 0]))
            self.sim.run(PERIOD)
            if until is not None and until(self.sim):
                return True
        return until is None


def following(rho=0.0, send_status=True, **params) -> tuple[Sim, Leader]:
    """A follower in AUTO.FOLLOW_TARGET 2 m behind a leader hovering at 1.5 m (ρ = 0: level)."""
    sim = Sim()
    for name, value in params.items():
        set_param(sim, name, value)
    sim.fly_to_hold()
    formation(sim, d=2.0, rho=rho, sigma=0.0)
    leader = Leader(sim, [2.0, 0.0, 1.5], send_status=send_status)
    leader.fly(0.2)
    assert sim.ack(M.MAV_CMD_DO_SET_MODE, *FOLLOW)[0] == ACCEPTED
    leader.fly(4.0)
    assert sim.core.mode is Mode.FOLLOWING
    return sim, leader


def recorder(log: list):
    """An `until` that records (t, mode, reference z above the floor, thrust, truth z) each step."""
    def rec(s):
        c = s.core
        ref = c.last_reference
        log.append((s.t, c.mode, None if ref is None else ref.position_m[2] - c._floor_m(),
                    None if c.last_command is None else c.last_command.thrust_n, s.position_m[2]))
        return False
    return rec


# -- what the leader says ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(LEADER_STATES))
def test_the_leaders_heartbeat_and_landed_state_say_what_it_does(name):
    mode, armed, sys_status, landed, expected = LEADER_STATES[name]
    assert vehicle_activity(armed, px4_modes.encode(mode), sys_status, landed) is expected


def test_flying_taking_off_and_a_ground_station_hold_are_not_stopping():
    assert vehicle_activity(True, px4_modes.encode(PX4Mode.AUTO_LOITER), ACTIVE, IN_AIR) is LeaderActivity.FLYING
    assert vehicle_activity(True, px4_modes.encode(PX4Mode.AUTO_TAKEOFF), ACTIVE, None) is LeaderActivity.TAKING_OFF
    # Tandem's ground-station-loss hold is CRITICAL in AUTO.LOITER: still flying, still followed
    assert vehicle_activity(True, px4_modes.encode(PX4Mode.AUTO_LOITER), CRITICAL, IN_AIR) is LeaderActivity.FLYING
    assert vehicle_activity(True, 12345, ACTIVE, None) is LeaderActivity.FLYING           # an unknown custom mode


def test_the_tracker_keeps_the_status_until_the_next_and_refuses_garbage():
    tr = LeaderTracker()
    assert tr.activity is None
    assert tr.receive_activity(LeaderActivity.LANDED, 1.0) and tr.activity is LeaderActivity.LANDED
    assert not tr.receive_activity("landed", 2.0) and not tr.receive_activity(LeaderActivity.FLYING, math.nan)
    assert tr.activity is LeaderActivity.LANDED and tr.activity_t_rx_s == 1.0


# -- the follower's reaction ------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(LEADER_STATES))
def test_the_follower_holds_at_a_safe_altitude_for_every_stopping_leader_state(name):
    sim, leader = following()
    z0 = sim.position_m[2]
    *status, expected = LEADER_STATES[name]
    leader.say(tuple(status))
    t_said = sim.t
    log: list = []
    assert leader.fly(1.0, until=lambda s: recorder(log)(s) or s.core.mode is Mode.HOLDING)
    assert sim.t - t_said <= PERIOD + 0.002 + 1e-6                   # within one control period
    MEASURED[f"leader {name} → follower HOLDING (s)"] = sim.t - t_said
    text = f"leader {LEADER} {expected.value}: holding at"
    assert any(text in x for x in sim.texts()), sim.texts()[-3:]
    # the leader comes down (its state still arriving) and the follower stays where it was
    leader.fly(6.0, until=recorder(log), descend_m_s=0.3)
    assert sim.core.mode is Mode.HOLDING and sim.core.armed
    assert abs(sim.position_m[2] - z0) < 0.1, sim.position_m
    assert min(r[2] for r in log if r[2] is not None) > z0 - 0.05
    MEASURED[f"leader {name}: follower's lowest reference (m above home)"] = min(r[2] for r in log if r[2] is not None)
    hb = sim.next_msg("HEARTBEAT")
    assert hb.custom_mode == px4_modes.encode(PX4Mode.AUTO_LOITER)


def test_the_follower_rejoins_once_its_leader_flies_again_not_before():
    sim, leader = following()
    leader.say(LEADER_STATES["landed"][:4])
    assert leader.fly(1.0, until=lambda s: s.core.mode is Mode.HOLDING)
    leader.say((PX4Mode.AUTO_TAKEOFF, True, ACTIVE, M.MAV_LANDED_STATE_TAKEOFF))
    leader.fly(2.0)
    assert sim.core.mode is Mode.HOLDING                             # taking off: not yet
    leader.say(FLYING)
    assert leader.fly(1.0, until=lambda s: s.core.mode is Mode.FOLLOWING)
    assert any("back: rejoining" in x for x in sim.texts())


def test_a_pilots_hold_ends_the_wait_for_the_leader():
    sim, leader = following()
    leader.say(LEADER_STATES["landed"][:4])
    assert leader.fly(1.0, until=lambda s: s.core.mode is Mode.HOLDING)
    assert sim.ack(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)[0] == ACCEPTED
    leader.say(FLYING)
    leader.fly(1.0)
    assert sim.core.mode is Mode.HOLDING


def test_follow_target_is_refused_while_the_leader_is_landed():
    sim = Sim()
    sim.fly_to_hold()
    formation(sim)
    leader = Leader(sim, [2.0, 0.0, 0.0], status=LEADER_STATES["landed"][:4])
    leader.fly(0.5)
    result, text = sim.ack(M.MAV_CMD_DO_SET_MODE, *FOLLOW)
    assert result == TEMP and "vehicle 2 is landed" in text and sim.core.mode is Mode.HOLDING


def test_land_action_lands_the_follower():
    sim, leader = following(TDM_FOL_LDG_ACT=1)
    leader.say(LEADER_STATES["landing"][:4])
    assert leader.fly(1.0, until=lambda s: s.core.mode is Mode.LANDING)
    assert any("leader 2 landing: landing" in x for x in sim.texts())
    assert leader.fly(12.0, until=lambda s: not s.core.armed, descend_m_s=0.3)
    assert sim.position_m[2] < 0.1


def test_follow_the_landing_action_comes_down_with_the_leader_and_stops_the_motors():
    sim, leader = following(TDM_FOL_LDG_ACT=2)
    leader.say(LEADER_STATES["landing"][:4])
    log: list = []
    down = leader.fly(12.0, until=lambda s: recorder(log)(s) or not s.core.armed, descend_m_s=0.3)
    assert down, sim.core.mode
    assert any("leader 2 landing: following it down" in x for x in sim.texts())
    assert sim.position_m[2] < 0.1
    # it came down behind the leader (FOLLOWING all the way, its reference the leader's height)
    assert all(m is Mode.FOLLOWING for _, m, *_ in log[:-1])
    assert sim.next_msg("EXTENDED_SYS_STATE").landed_state == ON_GROUND


def test_follow_the_landing_still_holds_for_a_failsafe_descent():
    sim, leader = following(TDM_FOL_LDG_ACT=2)
    leader.say(LEADER_STATES["mocap lost"][:4])
    assert leader.fly(1.0, until=lambda s: s.core.mode is Mode.HOLDING)
    assert any("in a failsafe descent: holding" in x for x in sim.texts())


def test_a_silent_leader_holds_within_the_timeout_at_a_safe_altitude():
    sim, leader = following()
    # the leader was coming down fast when it fell silent: the hold is not below the floor
    leader.fly(3.0, descend_m_s=0.3)
    t_last = sim.t - PERIOD
    leader.silent = True
    assert leader.fly(3.0, until=lambda s: s.core.mode is Mode.HOLDING)
    timeout = sim.ap.params.get("TDM_FOL_TO_S")
    assert sim.t - t_last <= timeout + PERIOD + 0.002 + 1e-6
    assert sim.core._hold_m[2] - sim.core._floor_m() >= sim.ap.params.get("TDM_FOL_MIN_ALT") - 1e-9
    leader.fly(4.0)
    assert sim.position_m[2] > 0.45


# -- the floor ------------------------------------------------------------------------------------

def test_no_follower_reference_below_the_minimum_altitude_whatever_the_leader_does():
    """A leader that says it is flying (or says nothing, a relayed team) and goes down to 10 cm:
    the follower at ρ = 0 stops at TDM_FOL_MIN_ALT."""
    for send_status in (True, False):
        sim, leader = following(send_status=send_status)
        log: list = []
        leader.fly(8.0, until=recorder(log), descend_m_s=0.3, floor_m=0.1)
        floor = sim.ap.params.get("TDM_FOL_MIN_ALT")
        assert floor == pytest.approx(0.5)
        assert min(r[2] for r in log) >= floor - 1e-9
        assert sim.core.mode is Mode.FOLLOWING
        assert abs(sim.position_m[2] - floor) < 0.1
        assert sim.core.planned_reference.position_m[2] - sim.core._floor_m() >= floor - 1e-9


def test_a_falling_leader_takes_the_follower_no_lower_than_the_minimum_altitude():
    """The leader drops at 1.5 m/s (its process starved, its HLP's timeout) while it still says
    it is flying: the floor, raised by the distance to stop the follower's sink, keeps the
    follower itself — not only its set-point — above TDM_FOL_MIN_ALT."""
    sim, leader = following()
    log: list = []
    leader.fly(4.0, until=recorder(log), descend_m_s=1.5)
    floor = sim.core._floor_m()
    MEASURED["falling leader (1.5 m/s): follower's lowest altitude (m)"] = min(r[4] for r in log) - floor
    assert min(r[4] for r in log) - floor > MIN_ALT_M - 0.05, min(r[4] for r in log)
    assert abs(sim.position_m[2] - floor - MIN_ALT_M) < 0.05


def test_never_armed_on_the_floor_pushing_against_it():
    """Without the floor (TDM_FOL_MIN_ALT 0) and without the leader's status (a relay that
    forwards only ODOMETRY), the follower at ρ = 0 follows its leader onto the floor — the
    issue's fault — and then stops its motors after COM_DISARM_LAND instead of sitting there."""
    sim, leader = following(send_status=False, TDM_FOL_MIN_ALT=0.0)
    log: list = []
    assert leader.fly(20.0, until=lambda s: recorder(log)(s) or not s.core.armed, descend_m_s=0.3)
    hover_n = sim.core.airframe.mass_kg * sim.core.airframe.gravity_m_s2
    on_floor = [r for r in log if r[4] < sim.core.settings.landed_height_m and r[1] is Mode.FOLLOWING]
    assert on_floor, "the follower never reached the floor"
    t_floor = on_floor[0][0]
    assert log[-1][0] - t_floor <= sim.ap.params.get("COM_DISARM_LAND") + 1.0
    MEASURED["no floor, no status: on the floor → motors stopped (s)"] = log[-1][0] - t_floor
    assert any("on the floor 2 s in following: motors stopped" in x for x in sim.texts())
    assert max(r[3] for r in on_floor) > 0.5 * hover_n       # it was pushing: the backstop was needed
    assert sim.run(2.0, until=lambda s: not s.core.telemetry.motors_running)     # the HLP says: stopped


def test_offboard_and_mission_references_keep_the_floor_too():
    from tests.unit.test_autopilot import local_ned_sp, mode_cmd, stream
    sim = Sim()
    sim.fly_to_hold()
    p = sim.position_m.copy()
    low = local_ned_sp(sim, n=p[0], e=-p[1], d=-0.1)              # 10 cm above the floor
    stream(sim, low, 0.5)
    assert mode_cmd(sim, 6)[0] == ACCEPTED and sim.core.mode is Mode.OFFBOARD
    stream(sim, low, 6.0)
    floor = sim.core._floor_m()
    assert sim.core.last_reference.position_m[2] - floor == pytest.approx(0.5, abs=0.01)
    assert abs(sim.position_m[2] - floor - 0.5) < 0.1
    # a landing is the way down, and it still gets there
    assert sim.ack(M.MAV_CMD_NAV_LAND)[0] == ACCEPTED
    assert sim.run(15.0, until=lambda s: not s.core.armed)


def test_a_mission_leg_below_the_minimum_altitude_ends_at_it_and_a_land_item_still_lands():
    from tests.unit.test_autopilot import wp
    sim = Sim()
    sim.fly_to_hold()
    p = sim.position_m
    items = [wp(sim, 0, p[0] + 0.5, p[1], 0.2, p1=2.0),                 # 20 cm above home
             wp(sim, 1, p[0] + 0.5, p[1], 0.0, command=M.MAV_CMD_NAV_LAND)]
    assert sim.upload_mission(items) == M.MAV_MISSION_ACCEPTED
    assert sim.ack(M.MAV_CMD_MISSION_START, 0)[0] == ACCEPTED
    log: list = []
    assert sim.run(12.0, until=lambda s: recorder(log)(s) or s.core.mode is Mode.LANDING)
    assert any("mission item 0 below TDM_FOL_MIN_ALT: at 0.5 m" in x for x in sim.texts())
    assert min(r[2] for r in log if r[1] is Mode.MISSION) >= 0.5 - 1e-9
    assert abs(sim.position_m[2] - sim.core._floor_m() - 0.5) < 0.1
    assert sim.run(10.0, until=lambda s: not s.core.armed)


def test_gcs_failsafe_holds_then_lands_a_follower_too():
    from tests.unit.test_autopilot_failsafes import EPS, enable_gcs_failsafe, first, silence_gcs
    sim = Sim()
    enable_gcs_failsafe(sim)
    sim.fly_to_hold()
    formation(sim)
    leader = Leader(sim, [2.0, 0.0, 1.5])
    leader.fly(0.2)
    assert sim.ack(M.MAV_CMD_DO_SET_MODE, *FOLLOW)[0] == ACCEPTED
    leader.fly(1.0)
    t_last = silence_gcs(sim)
    modes = []

    def rec(s):
        modes.append((s.t, s.core.mode))
        return False
    leader.fly(15.6, until=rec)
    t_hold, t_land = first(modes, Mode.HOLDING), first(modes, Mode.LANDING)
    assert t_hold is not None and t_land is not None, modes[-1]
    assert all(m is Mode.FOLLOWING for t, m in modes if t - t_last < 5.0 - EPS)
    assert 5.0 - EPS <= t_hold - t_last <= 5.0 + PERIOD + EPS
    assert 15.0 - EPS <= t_land - t_last <= 15.0 + PERIOD + EPS
    assert any("ground station lost" in x and "holding" in x for x in sim.texts())
    MEASURED["follower, GCS loss (NAV_DLL_ACT 1) → HOLDING (s)"] = t_hold - t_last
    MEASURED["follower, GCS loss (NAV_DLL_ACT 1) → LANDING (s)"] = t_land - t_last


# -- what the vehicle tells the others ----------------------------------------------------------------

def test_a_team_link_carries_the_status_and_a_change_goes_out_at_once():
    from onboard.links.mavlink.streams import ID
    sim = Sim()
    sim.ap.add_link(1, team=True)
    sim.fly_to_hold()
    assert sim.ap.links[1].scheduler.interval_s(ID["EXTENDED_SYS_STATE"]) == pytest.approx(0.5)
    out = []
    real = sim.ap.tick

    def spy(t, wall):
        pairs = real(t, wall)
        out.append((t, [m.get_type() for link, m in pairs if link == 1]))
        return pairs
    sim.ap.tick = spy
    sim.run(0.1)
    assert sim.ack(M.MAV_CMD_NAV_LAND)[0] == ACCEPTED
    t_cmd = sim.t
    sim.run(0.1)
    first_after = next(types for t, types in out if t > t_cmd)
    assert "HEARTBEAT" in first_after and "EXTENDED_SYS_STATE" in first_after


def test_report_measured():
    print("\nteam safety, measured:", {k: round(v, 4) for k, v in MEASURED.items()})
