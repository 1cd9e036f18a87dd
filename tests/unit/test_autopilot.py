"""MavlinkAutopilot end to end on the in-process simulator: the mode machine as a MAVLink
client sees it (heartbeat custom_mode / base_mode, EXTENDED_SYS_STATE), commands and their
refusals, paths, repositioning, missions through the mission protocol, offboard."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from onboard.flight import Mode
from onboard.guidance.paths import PATHS
from tests.support.inprocess_autopilot import Sim

NAN = math.nan
ACCEPTED, DENIED, TEMP = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_TEMPORARILY_REJECTED
LOITER, TAKEOFF_MODE, MISSION_MODE, RTL_MODE, LAND_MODE, OFFBOARD_MODE = (
    50593792, 33816576, 67371008, 84148224, 100925440, 393216)
ARMED_FLAG = M.MAV_MODE_FLAG_SAFETY_ARMED
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = (M.MAV_LANDED_STATE_ON_GROUND, M.MAV_LANDED_STATE_IN_AIR,
                                          M.MAV_LANDED_STATE_TAKEOFF, M.MAV_LANDED_STATE_LANDING)
POSITION_ONLY = 0x0DF8
VELOCITY_ONLY = 0x0DC7


def set_param(sim: Sim, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32):
    out = sim.send(M.MAVLink_param_set_message(sim.ap.sysid, 1, name.encode(), value, ptype))
    return [m for m in out if m.get_type() == "PARAM_VALUE"], [m.text for m in out if m.get_type() == "STATUSTEXT"]


def ack_int(sim: Sim, command: int, p1, p2, p3, p4, x: int, y: int, z: float, frame=M.MAV_FRAME_GLOBAL_INT):
    """COMMAND_INT (lat/lon as 1e7 integers: COMMAND_LONG's float32 cannot carry them to
    better than ~0.5 m); (MAV_RESULT, STATUSTEXT or '')."""
    out = sim.send(M.MAVLink_command_int_message(sim.ap.sysid, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z))
    acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1, out
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    return acks[0].result, (texts[0] if texts else "")


def reposition(sim: Sim, target, speed=-1.0):
    lat, lon, alt_mm = sim.ap.origin.to_global(target)
    return ack_int(sim, M.MAV_CMD_DO_REPOSITION, speed, M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, NAN,
                   lat, lon, alt_mm * 1e-3)


def mode_cmd(sim: Sim, main: int, sub: int = 0):
    return sim.ack(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)


def phase(sim: Sim):
    """(custom_mode, armed flag, landed_state) from the next heartbeat and EXTENDED_SYS_STATE."""
    hb = sim.next_msg("HEARTBEAT")
    ess = sim.next_msg("EXTENDED_SYS_STATE")
    return hb.custom_mode, bool(hb.base_mode & ARMED_FLAG), ess.landed_state


def wp(sim: Sim, seq: int, x: float, y: float, h: float, command=M.MAV_CMD_NAV_WAYPOINT, p1=0.0, p2=0.0):
    lat, lon, _ = sim.ap.origin.to_global([x, y, 0.0])
    return M.MAVLink_mission_item_int_message(sim.ap.sysid, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                              command, 0, 1, p1, p2, 0.0, NAN, lat, lon, h, 0)


def jump(sim: Sim, seq: int, to: int, repeat: int):
    return M.MAVLink_mission_item_int_message(sim.ap.sysid, 1, seq, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_JUMP,
                                              0, 1, to, repeat, 0, 0, 0, 0, 0, 0)


def local_ned_sp(sim: Sim, n=0.0, e=0.0, d=0.0, vn=0.0, ve=0.0, vd=0.0, mask=POSITION_ONLY):
    return M.MAVLink_set_position_target_local_ned_message(
        0, sim.ap.sysid, 1, M.MAV_FRAME_LOCAL_NED, mask, n, e, d, vn, ve, vd, 0, 0, 0, 0, 0)


def stream(sim: Sim, msg, seconds: float, rate_hz: float = 20.0, until=None) -> bool:
    for _ in range(int(round(seconds * rate_hz))):
        sim.send(msg)
        if sim.run(1.0 / rate_hz, until=until) and until is not None:
            return True
    return False


def wait_mode(sim: Sim, mode: Mode, timeout_s: float) -> bool:
    return sim.run(timeout_s, until=lambda s: s.core.mode is mode)


def disarmed(s: Sim) -> bool:
    return not s.core.armed and s.core.mode in (Mode.ON_GROUND, Mode.LANDED)


@pytest.fixture
def holding() -> Sim:
    s = Sim()
    s.fly_to_hold()
    return s


# -- 1. the mode machine -------------------------------------------------------------------

def test_phases_show_in_heartbeat_and_extended_sys_state():
    s = Sim()
    s.run(1.0)
    assert phase(s) == (LOITER, False, ON_GROUND)
    assert s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == ACCEPTED
    assert wait_mode(s, Mode.ARMED, 3.0)
    assert phase(s) == (LOITER, True, ON_GROUND)
    assert s.ack(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)[0] == ACCEPTED
    assert s.core.mode is Mode.TAKEOFF
    hb_mode, armed, landed = phase(s)
    assert (hb_mode, armed, landed) == (TAKEOFF_MODE, True, TAKING_OFF)
    hb = s.last("HEARTBEAT")
    assert hb.base_mode & (M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) == 5
    assert hb.system_status == M.MAV_STATE_ACTIVE
    assert wait_mode(s, Mode.HOLDING, 10.0)
    assert phase(s) == (LOITER, True, IN_AIR)
    assert s.ack(M.MAV_CMD_NAV_LAND)[0] == ACCEPTED
    assert phase(s) == (LAND_MODE, True, LANDING)
    assert s.run(15.0, until=disarmed)
    s.run(0.5)
    hb_mode, armed, landed = phase(s)
    assert (armed, landed) == (False, ON_GROUND)
    assert s.last("HEARTBEAT").system_status == M.MAV_STATE_STANDBY
    assert s.position_m[2] < 0.05


def test_takeoff_altitude_default_param_and_amsl():
    s = Sim()
    s.run(1.0)
    pv, _ = set_param(s, "MIS_TAKEOFF_ALT", 1.0)
    assert pv and pv[0].param_value == pytest.approx(1.0)
    s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert s.ack(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)[0] == ACCEPTED
    assert wait_mode(s, Mode.HOLDING, 10.0)
    s.run(1.0)
    assert s.position_m[2] == pytest.approx(1.0, abs=0.05)

    s = Sim()
    s.run(1.0)
    s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    home_z = float(s.ap.telemetry.home_position_m[2])
    res, text = s.ack(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 488.0 + home_z + 50.0)
    assert res == DENIED and "take-off" in text, (res, text)       # 50 m: not in a room
    assert s.core.mode in (Mode.STARTING, Mode.ARMED)
    assert s.ack(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 488.0 + home_z + 2.0)[0] == ACCEPTED
    assert wait_mode(s, Mode.HOLDING, 15.0)
    s.run(1.0)
    assert s.position_m[2] - home_z == pytest.approx(2.0, abs=0.05)


@pytest.mark.parametrize("alt_amsl", [2.0, 0.0, 488.0, 488.0 - 3.0])
def test_takeoff_below_the_minimum_climbs_to_mis_takeoff_alt(alt_amsl):
    """MAVProxy's `takeoff 2` sends param7 = 2 (m AMSL, PX4's reading), far below a home at
    488 m: PX4 takes off to home + MIS_TAKEOFF_ALT and says "Using minimum takeoff altitude"
    (Navigator takeoff.cpp), critical as the asked altitude is > 0.1 m below it."""
    s = Sim()
    s.run(1.0)
    s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    home_z = float(s.ap.telemetry.home_position_m[2])
    minimum = s.ap.params.get("MIS_TAKEOFF_ALT")
    res, text = s.ack(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, alt_amsl)
    assert res == ACCEPTED, (res, text)
    s.run(0.1)
    said = [m for _, m in s.received if m.get_type() == "STATUSTEXT"
            and m.text.startswith("Using minimum takeoff altitude")]
    assert said and said[0].severity == M.MAV_SEVERITY_CRITICAL, s.texts()
    assert f"{minimum:.2f} m" in said[0].text
    assert wait_mode(s, Mode.HOLDING, 15.0)
    s.run(1.0)
    assert s.position_m[2] - home_z == pytest.approx(minimum, abs=0.05)


def test_takeoff_nan_and_just_below_the_minimum():
    s = Sim()
    s.run(1.0)
    s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    home_z = float(s.ap.telemetry.home_position_m[2])
    minimum = s.ap.params.get("MIS_TAKEOFF_ALT")
    # 5 cm below the minimum: the minimum, silently (PX4 complains only beyond 0.1 m)
    assert s.ack(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 488.0 + home_z + minimum - 0.05)[0] == ACCEPTED
    s.run(0.1)
    assert not [t for t in s.texts() if t.startswith("Using minimum")], s.texts()
    assert wait_mode(s, Mode.HOLDING, 15.0)
    s.run(1.0)
    assert s.position_m[2] - home_z == pytest.approx(minimum, abs=0.05)
    # NaN: the minimum, said at info severity
    s = Sim()
    s.run(1.0)
    s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert s.ack(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)[0] == ACCEPTED
    s.run(0.1)
    said = [m for _, m in s.received if m.get_type() == "STATUSTEXT" and m.text.startswith("Using minimum")]
    assert said and said[0].severity == M.MAV_SEVERITY_INFO


def test_refusals_and_idempotent_arming():
    s = Sim()
    s.run(1.0)
    res, text = s.ack(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)
    assert res in (DENIED, TEMP) and "not armed" in text
    assert s.core.mode is Mode.ON_GROUND and not s.core.armed
    # unknown command: UNSUPPORTED and no STATUSTEXT
    n = len(s.texts())
    assert s.ack(31999, 1, 2, 3) == (M.MAV_RESULT_UNSUPPORTED, "")
    assert len(s.texts()) == n
    assert s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == ACCEPTED
    s.run(0.2)
    mode = s.core.mode
    assert s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == ACCEPTED      # arming twice: fine
    assert s.core.mode is mode
    assert s.ack(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)[0] == ACCEPTED
    assert wait_mode(s, Mode.HOLDING, 10.0)
    res, text = s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert res == DENIED and "in the air" in text
    assert s.core.mode is Mode.HOLDING and s.core.armed
    res, text = mode_cmd(s, 3)                                          # POSCTL
    assert res == DENIED and "POSCTL" in text
    res, text = mode_cmd(s, 1)                                          # MANUAL
    assert res == DENIED and text
    assert s.core.mode is Mode.HOLDING
    res, text = s.ack(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7)                # already flying
    assert res in (DENIED, TEMP) and text and s.core.mode is Mode.HOLDING
    # forced disarm in the air
    assert s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)[0] == ACCEPTED
    assert not s.core.armed
    s.run(0.3)
    assert s.core.mode in (Mode.LANDED, Mode.ON_GROUND)
    assert s.run(3.0, until=lambda s: s.position_m[2] < 0.05)
    assert not bool(s.next_msg("HEARTBEAT").base_mode & ARMED_FLAG)


def test_set_mode_message_and_do_set_mode_hold_land(holding):
    s = holding
    out = s.send(M.MAVLink_set_mode_message(s.ap.sysid, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0x0001))
    assert [m for m in out if m.get_type() == "STATUSTEXT"] and s.core.mode is Mode.HOLDING
    out = s.send(M.MAVLink_set_mode_message(s.ap.sysid, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 196608))
    assert [m for m in out if m.get_type() == "STATUSTEXT"] and s.core.mode is Mode.HOLDING
    out = s.send(M.MAVLink_set_mode_message(s.ap.sysid + 1, 1, LAND_MODE))   # not for us
    assert out == [] and s.core.mode is Mode.HOLDING
    s.send(M.MAVLink_set_mode_message(s.ap.sysid, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND_MODE))
    assert s.core.mode is Mode.LANDING
    assert s.next_msg("HEARTBEAT").custom_mode == LAND_MODE
    s.run(1.0)
    assert mode_cmd(s, 4, 3)[0] == ACCEPTED                             # AUTO.LOITER
    assert s.core.mode is Mode.HOLDING
    assert s.next_msg("HEARTBEAT").custom_mode == LOITER
    z = s.position_m[2]
    s.run(2.0)
    assert abs(s.position_m[2] - z) < 0.1                               # holds, no longer descends
    assert mode_cmd(s, 4, 6)[0] == ACCEPTED                             # AUTO.LAND
    assert s.core.mode is Mode.LANDING
    assert s.run(15.0, until=disarmed)


def test_reposition_then_rtl_returns_home_lands_and_disarms(holding):
    s = holding
    home = np.array(s.core.home_m)
    target = home + np.array([1.0, 0.5, 1.2])
    assert reposition(s, target)[0] == ACCEPTED
    s.run(9.0)
    assert np.linalg.norm(s.position_m - target) < 0.1, s.position_m
    assert s.core.mode is Mode.HOLDING
    # too far: refused, nothing changes
    res, text = reposition(s, target + [500.0, 0, 0])
    assert res == DENIED and "100 m" in text and s.core.mode is Mode.HOLDING
    assert mode_cmd(s, 4, 5)[0] == ACCEPTED                             # AUTO.RTL
    assert s.core.mode is Mode.RETURNING
    assert s.next_msg("HEARTBEAT").custom_mode == RTL_MODE
    assert s.run(30.0, until=disarmed)
    assert np.linalg.norm(s.position_m[:2] - home[:2]) < 0.15, s.position_m
    assert s.position_m[2] < 0.05
    assert s.ack(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)[0] in (DENIED, TEMP)   # not flying


def test_auto_disarm_when_armed_without_takeoff():
    s = Sim()
    s.run(1.0)
    set_param(s, "COM_DISARM_PRFLT", 2.0)
    s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert wait_mode(s, Mode.ARMED, 3.0)
    t_armed = s.t
    assert not s.run(2.0 - 0.05, until=lambda s: not s.core.armed)
    assert s.run(0.2, until=lambda s: not s.core.armed)
    assert s.t - t_armed == pytest.approx(2.0, abs=0.03)
    assert any("no take-off" in t for t in s.texts())
    assert not bool(s.next_msg("HEARTBEAT").base_mode & ARMED_FLAG)


def test_fly_exp_hover_from_the_floor_lands_at_the_end():
    s = Sim()
    s.run(1.0)
    s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert wait_mode(s, Mode.ARMED, 3.0)
    assert s.ack(31010, 999)[0] == DENIED                               # no such path
    assert s.ack(31010, 0.5)[0] == DENIED
    assert s.ack(31010, list(PATHS).index("exp-hover"))[0] == ACCEPTED
    assert s.run(3.0, until=lambda s: s.core.mode is Mode.FLYING)
    assert s.next_msg("HEARTBEAT").custom_mode == MISSION_MODE
    top = [0.0]

    def track(s):
        top[0] = max(top[0], s.position_m[2])
        return disarmed(s)
    assert s.run(95.0, until=track)
    assert top[0] > 0.5                                                 # it did fly
    assert s.position_m[2] < 0.05


def test_fly_path1_from_holding(holding):
    s = holding
    assert s.ack(31010, list(PATHS).index("path1"))[0] == ACCEPTED
    assert s.core.mode is Mode.FLYING and s.core.path.name == "path1"
    assert s.next_msg("HEARTBEAT").custom_mode == MISSION_MODE
    s.run(12.0)
    assert s.core.mode is Mode.FLYING
    assert np.linalg.norm(s.position_m - s.core.last_reference.position_m) < 0.2


def test_change_speed(holding):
    s = holding
    assert s.ack(M.MAV_CMD_DO_CHANGE_SPEED, 1, 5.0)[0] == DENIED
    assert s.ack(M.MAV_CMD_DO_CHANGE_SPEED, 1, 1.0)[0] == ACCEPTED
    target = s.position_m + [3.0, 0.0, 0.0]
    assert reposition(s, target)[0] == ACCEPTED
    vmax = [0.0]
    prev = [s.position_m.copy(), s.t]

    def speed(s):
        if s.t - prev[1] >= 0.1:
            vmax[0] = max(vmax[0], np.linalg.norm(s.position_m - prev[0]) / (s.t - prev[1]))
            prev[:] = [s.position_m.copy(), s.t]
        return False
    s.run(8.0, until=speed)
    assert vmax[0] > 0.8                                                # the default cruise is 0.5
    assert np.linalg.norm(s.position_m - target) < 0.1


# -- 2. missions -----------------------------------------------------------------------------

def run_mission(s: Sim, seconds: float, waypoints: dict, radius: float):
    """Run; at each MISSION_ITEM_REACHED note the truth distance to that item's point."""
    reached, currents, n = [], [], [len(s.received)]

    def watch(s):
        for _, m in s.received[n[0]:]:
            if m.get_type() == "MISSION_ITEM_REACHED":
                p = waypoints.get(m.seq)
                reached.append((m.seq, None if p is None else float(np.linalg.norm(s.position_m - p))))
            elif m.get_type() == "MISSION_CURRENT":
                currents.append(m.seq)
        n[0] = len(s.received)
        return False
    s.run(seconds, until=watch)
    return reached, currents


def test_mission_protocol_waypoints_in_order(holding):
    s = holding
    home = np.array(s.core.home_m)
    pts = [(1.0, 0.0, 1.5), (1.0, 1.0, 1.5), (0.0, 1.0, 1.0)]
    items = [wp(s, i, home[0] + x, home[1] + y, h) for i, (x, y, h) in enumerate(pts)]
    assert s.upload_mission(items) == M.MAV_MISSION_ACCEPTED
    assert s.core.mode is Mode.HOLDING                                 # an upload does not start it
    assert s.ack(M.MAV_CMD_MISSION_START, 0, 0)[0] == ACCEPTED
    assert s.core.mode is Mode.MISSION
    targets = {i: home + np.array([x, y, h]) for i, (x, y, h) in enumerate(pts)}
    reached, currents = run_mission(s, 25.0, targets, 0.15)
    assert [seq for seq, _ in reached] == [0, 1, 2]
    assert all(d < 0.15 for _, d in reached), reached
    assert currents == sorted(currents) and {0, 1, 2} <= set(currents), currents
    assert s.core.mode is Mode.HOLDING
    assert np.linalg.norm(s.position_m - targets[2]) < 0.1


def test_mission_from_the_floor_climbs_first():
    s = Sim()
    s.run(1.0)
    home = np.array(s.core.estimator.estimate(s.t).position_m)
    items = [wp(s, 0, home[0] + 1.0, home[1], 1.0)]
    assert s.upload_mission(items) == M.MAV_MISSION_ACCEPTED
    assert mode_cmd(s, 4, 4)[0] in (DENIED, TEMP)                       # disarmed
    s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert wait_mode(s, Mode.ARMED, 3.0)
    assert mode_cmd(s, 4, 4)[0] == ACCEPTED                             # AUTO.MISSION
    assert s.core.mode is Mode.MISSION
    drift = [0.0]

    def climbing(s):
        if s.position_m[2] < 1.3:
            drift[0] = max(drift[0], float(np.linalg.norm(s.position_m[:2] - home[:2])))
        return False
    reached, _ = run_mission(s, 1.0, {}, 0.15)
    s.run(4.0, until=climbing)
    assert drift[0] < 0.1                                              # straight up first
    assert s.position_m[2] > 1.3
    reached, _ = run_mission(s, 12.0, {0: home + [1.0, 0, 1.0]}, 0.15)
    assert [q for q, _ in reached] == [0] and reached[0][1] < 0.15
    assert s.core.mode is Mode.HOLDING


def test_mission_do_jump_repeats_and_land_item_lands(holding):
    s = holding
    home = np.array(s.core.home_m)
    a, b = home + [0.5, 0.0, 1.5], home + [0.0, 0.0, 1.5]
    items = [wp(s, 0, a[0], a[1], 1.5), wp(s, 1, b[0], b[1], 1.5), jump(s, 2, 0, 1),
             wp(s, 3, home[0], home[1] + 0.5, 1.2), wp(s, 4, 0, 0, 0, command=M.MAV_CMD_NAV_LAND)]
    assert s.upload_mission(items) == M.MAV_MISSION_ACCEPTED
    assert s.ack(M.MAV_CMD_MISSION_START, 0, 0)[0] == ACCEPTED
    reached, _ = run_mission(s, 45.0, {0: a, 1: b}, 0.15)
    assert [q for q, _ in reached] == [0, 1, 0, 1, 3, 4]
    assert all(d is None or d < 0.15 for _, d in reached)
    assert disarmed(s) and s.position_m[2] < 0.05
    assert np.linalg.norm(s.position_m[:2] - (home[:2] + [0, 0.5])) < 0.15


# -- 3. offboard -------------------------------------------------------------------------------

def test_offboard_position_stream_ned_conversion(holding):
    s = holding
    res, text = mode_cmd(s, 6)
    assert res in (DENIED, TEMP) and "set-point" in text                # no stream yet
    assert s.core.mode is Mode.HOLDING
    home = np.array(s.core.home_m)
    sp = local_ned_sp(s, n=home[0] + 1.0, e=-home[1] + 1.0, d=-1.5)    # north 1, east 1, up 1.5
    stream(s, sp, 0.5)
    assert mode_cmd(s, 6)[0] == ACCEPTED
    assert s.core.mode is Mode.OFFBOARD
    stream(s, sp, 8.0)
    assert s.core.mode is Mode.OFFBOARD
    assert s.last("HEARTBEAT").custom_mode == OFFBOARD_MODE
    want = np.array([home[0] + 1.0, home[1] - 1.0, 1.5])               # world: x north, y west, z up
    assert np.linalg.norm(s.position_m - want) < 0.1, s.position_m
    # velocity set-points: 0.3 m/s north for 3 s
    x0 = s.position_m.copy()
    stream(s, local_ned_sp(s, vn=0.3, mask=VELOCITY_ONLY), 3.0)
    moved = s.position_m - x0
    assert moved[0] == pytest.approx(0.9, abs=0.25) and abs(moved[1]) < 0.1 and abs(moved[2]) < 0.1
    assert s.core.mode is Mode.OFFBOARD


def test_set_home_in_the_air_keeps_the_floor(holding):
    """DO_SET_HOME "use current position" in the air moves home over here, but the floor
    stays where it is: a landing must not take 1.5 m of air for the floor."""
    s = holding
    floor = float(s.core.home_m[2])
    assert s.ack(M.MAV_CMD_DO_SET_HOME, 1)[0] == ACCEPTED
    assert s.core.home_m[2] == pytest.approx(floor)
    assert np.linalg.norm(s.core.home_m[:2] - s.position_m[:2]) < 0.05
    lat, lon, alt_mm = s.ap.origin.to_global(s.position_m + [0.3, 0, 0])
    assert ack_int(s, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, alt_mm * 1e-3)[0] == ACCEPTED
    assert s.core.home_m[2] == pytest.approx(floor)
    assert s.ack(M.MAV_CMD_NAV_LAND)[0] == ACCEPTED
    s.run(2.0)
    assert s.core.mode is Mode.LANDING and s.core.armed and s.position_m[2] > 0.5
    assert s.run(15.0, until=disarmed)
    assert s.position_m[2] < 0.05


def test_bad_latitudes_are_denied_not_failed(holding):
    s = holding
    for lat in (1000.0, -91.0, 1e30):
        for command in (M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_DO_SET_HOME):
            res, text = s.ack(command, -1 if command == M.MAV_CMD_DO_REPOSITION else 0, 0, 0, NAN,
                              lat, 8.5, 490.0)
            assert res == DENIED and text, (command, lat, res, text)
    res, text = ack_int(s, M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, 2_000_000_000, 85_000_000, 490.0)
    assert res == DENIED and text
    assert s.core.mode is Mode.HOLDING


def test_reposition_speed_is_limited(holding):
    s = holding
    target = s.position_m + [4.0, 0.0, 0.0]
    assert reposition(s, target, speed=50.0)[0] == ACCEPTED
    vmax = [0.0]
    prev = [s.position_m.copy(), s.t]

    def speed(s):
        if s.t - prev[1] >= 0.1:
            vmax[0] = max(vmax[0], np.linalg.norm(s.position_m - prev[0]) / (s.t - prev[1]))
            prev[:] = [s.position_m.copy(), s.t]
        return False
    s.run(10.0, until=speed)
    assert vmax[0] < 2.1
    assert np.linalg.norm(s.position_m - target) < 0.1


def test_mission_mode_while_flying_a_path_starts_the_mission(holding):
    """A path shows as AUTO.MISSION too; asking for AUTO.MISSION (MAVSDK's start_mission)
    must start the uploaded mission, not be an accepted no-op."""
    s = holding
    home = np.array(s.core.home_m)
    assert s.upload_mission([wp(s, 0, home[0] + 0.5, home[1], 1.2)]) == M.MAV_MISSION_ACCEPTED
    assert s.ack(31010, list(PATHS).index("path1"))[0] == ACCEPTED
    s.run(1.0)
    assert s.core.mode is Mode.FLYING
    assert mode_cmd(s, 4, 4)[0] == ACCEPTED
    assert s.core.mode is Mode.MISSION
    reached, _ = run_mission(s, 15.0, {0: home + [0.5, 0, 1.2]}, 0.15)
    assert [q for q, _ in reached] == [0] and reached[0][1] < 0.15


def test_mission_replaced_or_cleared_in_flight(holding):
    s = holding
    home = np.array(s.core.home_m)
    old = [wp(s, 0, home[0] + 1.0, home[1], 1.5), wp(s, 1, home[0] + 1.0, home[1] + 1.0, 1.5)]
    assert s.upload_mission(old) == M.MAV_MISSION_ACCEPTED
    assert s.ack(M.MAV_CMD_MISSION_START, 0, 0)[0] == ACCEPTED
    s.run(1.0)
    new_target = home + [-0.5, 0.0, 1.0]
    assert s.upload_mission([wp(s, 0, new_target[0], new_target[1], 1.0)]) == M.MAV_MISSION_ACCEPTED
    assert s.core.mode is Mode.MISSION and len(s.core.mission) == 1     # flies the new one
    reached, _ = run_mission(s, 12.0, {0: new_target}, 0.15)
    assert [q for q, _ in reached] == [0] and reached[0][1] < 0.15
    assert s.core.mode is Mode.HOLDING
    # cleared while flying: hold, and a MISSION_SET_CURRENT then is harmless
    assert s.upload_mission(old) == M.MAV_MISSION_ACCEPTED
    assert s.ack(M.MAV_CMD_MISSION_START, 0, 0)[0] == ACCEPTED
    s.run(1.0)
    s.send(M.MAVLink_mission_clear_all_message(s.ap.sysid, 1, 0))
    assert s.core.mode is Mode.HOLDING
    s.send(M.MAVLink_mission_set_current_message(s.ap.sysid, 1, 0))
    assert s.core.mode is Mode.HOLDING
    assert mode_cmd(s, 4, 4)[0] in (DENIED, TEMP)
