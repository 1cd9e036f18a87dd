"""pymavlink (`mavutil.mavlink_connection`) against the SITL vehicle's API port.

Identity, PX4 mode names as pymavlink itself decodes them, the full parameter download,
a mission upload + download that round-trips every field, COMMAND_ACK results with the
STATUSTEXT that explains a refusal, and a short flight whose heartbeats walk through
pymavlink's PX4 mode names.
"""

from __future__ import annotations

import math
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from onboard.links.mavlink.params import tandem_parameters

pytestmark = pytest.mark.processes

GCS_SYSID, GCS_COMPID = 255, 190


def _px4_name(main: int, sub: int) -> str:
    """pymavlink's own name for a PX4 (main, sub) mode."""
    return mavutil.interpret_px4_mode(0, (main << 16) | (sub << 24))


def _recv(conn, types, timeout_s: float = 3.0, cond=None):
    """The next message of `types` (a str or list) satisfying `cond`, or None at the timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        msg = conn.recv_match(type=types, blocking=True, timeout=min(left, 0.5))
        if msg is None:
            continue
        if msg.get_srcSystem() != conn.target_system:
            continue
        if cond is None or cond(msg):
            return msg


def _must(conn, types, timeout_s: float = 3.0, cond=None, what: str = ""):
    msg = _recv(conn, types, timeout_s, cond)
    assert msg is not None, f"no {types} {what} within {timeout_s:g} s"
    return msg


def _drain(conn) -> None:
    while conn.recv_match(blocking=False) is not None:
        pass


def _command(conn, command: int, *params, confirmation: int = 0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system, conn.target_component, command, confirmation, *p)


def _ack(conn, command: int, timeout_s: float = 3.0):
    return _must(conn, "COMMAND_ACK", timeout_s, lambda m: m.command == command, f"for command {command}")


@pytest.fixture(scope="module")
def conn(sitl):
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.api_port}", source_system=GCS_SYSID,
                                   source_component=GCS_COMPID, dialect="common")
    try:
        hb = c.wait_heartbeat(timeout=10)
        assert hb is not None, sitl.logs()
        c.target_system, c.target_component = hb.get_srcSystem(), hb.get_srcComponent()
        yield c
    finally:
        c.close()


def test_heartbeat_identity_and_px4_mode_names(conn, sitl):
    hb = _must(conn, "HEARTBEAT", 3.0)
    assert conn.mavlink20(), "the vehicle speaks MAVLink 2"
    assert (hb.autopilot, hb.type) == (M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_QUADROTOR)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (sitl.sysid, 1) == (1, 1)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_STANDBY
    # disarmed on the floor: PX4's Hold, AUTO.LOITER; pymavlink names it from its own table
    assert mavutil.mode_string_v10(hb) == mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode) == "LOITER"
    _, main, sub = mavutil.px4_map["LOITER"]
    assert hb.custom_mode == (main << 16) | (sub << 24)
    assert conn.mode_mapping() is mavutil.px4_map
    assert conn.flightmode == "LOITER"
    # every PX4 mode the vehicle can report has a pymavlink name with the same (main, sub)
    from onboard.links.mavlink.px4_modes import PX4Mode
    for mode in PX4Mode:
        name = _px4_name(mode.main, mode.sub)
        if mode in (PX4Mode.AUTO_READY,):                 # pymavlink has no name for AUTO.READY
            continue
        assert name != "UNKNOWN", mode
        if name in mavutil.px4_map:
            assert mavutil.px4_map[name][1:] == (mode.main, mode.sub), (mode, name)


def test_full_parameter_download(conn, sitl):
    table = tandem_parameters()
    _drain(conn)
    conn.mav.param_request_list_send(conn.target_system, conn.target_component)
    got: dict[int, object] = {}
    count = None
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline and (count is None or len(got) < count):
        msg = _recv(conn, "PARAM_VALUE", 2.0)
        if msg is None:
            break
        count = msg.param_count if count is None else count
        assert msg.param_count == count
        got[msg.param_index] = msg
    assert count == len(table), (count, len(table))
    assert sorted(got) == list(range(count)), sorted(set(range(count)) - set(got))
    names = [got[i].param_id for i in range(count)]
    assert names == list(table.names) and len(set(names)) == count
    by_name = {m.param_id: m for m in got.values()}
    assert by_name["MAV_SYS_ID"].param_type == M.MAV_PARAM_TYPE_INT32
    # PX4 identity: INT32 travels byte-wise in the float field
    assert struct.unpack("<i", struct.pack("<f", by_name["MAV_SYS_ID"].param_value))[0] == sitl.sysid
    assert by_name["MIS_TAKEOFF_ALT"].param_type == M.MAV_PARAM_TYPE_REAL32
    assert by_name["MIS_TAKEOFF_ALT"].param_value == pytest.approx(table.get("MIS_TAKEOFF_ALT"))

    # read by name and by index
    conn.mav.param_request_read_send(conn.target_system, conn.target_component, b"RTL_RETURN_ALT", -1)
    m = _must(conn, "PARAM_VALUE", 3.0, lambda m: m.param_id == "RTL_RETURN_ALT")
    conn.mav.param_request_read_send(conn.target_system, conn.target_component, b"", m.param_index)
    m2 = _must(conn, "PARAM_VALUE", 3.0, lambda x: x.param_index == m.param_index)
    assert (m2.param_id, m2.param_value, m2.param_count) == ("RTL_RETURN_ALT", m.param_value, count)

    # a set is echoed; a refused set echoes the old value and says why
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"RTL_RETURN_ALT", 2.25,
                            M.MAV_PARAM_TYPE_REAL32)
    m = _must(conn, "PARAM_VALUE", 3.0, lambda m: m.param_id == "RTL_RETURN_ALT")
    assert m.param_value == 2.25
    _drain(conn)
    conn.mav.param_set_send(conn.target_system, conn.target_component, b"RTL_RETURN_ALT", 99.0,
                            M.MAV_PARAM_TYPE_REAL32)
    m = _must(conn, "PARAM_VALUE", 3.0, lambda m: m.param_id == "RTL_RETURN_ALT")
    assert m.param_value == 2.25
    assert _must(conn, "STATUSTEXT", 3.0, lambda s: "RTL_RETURN_ALT" in s.text, "naming the parameter")


def _mission_items(conn, home_lat_e7: int, home_lon_e7: int):
    mk = lambda seq, frame, cmd, p1, p2, p3, p4, x, y, z: M.MAVLink_mission_item_int_message(  # noqa: E731
        conn.target_system, conn.target_component, seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z,
        M.MAV_MISSION_TYPE_MISSION)
    rel, glob = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_INT
    return [
        mk(0, rel, M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, home_lat_e7, home_lon_e7, 1.25),
        mk(1, rel, M.MAV_CMD_NAV_WAYPOINT, 0.5, 0.2, 0.0, 90.0, home_lat_e7 + 90, home_lon_e7 - 133, 1.5),
        mk(2, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.6, -1.0, 0.0, 0, 0, 0.0),
        mk(3, rel, M.MAV_CMD_NAV_LOITER_TIME, 2.0, 0.0, 0.0, 0.0, home_lat_e7 + 90, home_lon_e7, 1.75),
        mk(4, glob, M.MAV_CMD_NAV_WAYPOINT, 0.0, 0.15, 0.0, -45.5, home_lat_e7, home_lon_e7 + 133, 489.5),
        mk(5, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_JUMP, 1.0, 2.0, 0.0, 0.0, 0, 0, 0.0),
        mk(6, rel, M.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, math.nan, home_lat_e7, home_lon_e7, 0.0),
    ]


_ITEM_FIELDS = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4",
                "x", "y", "z", "mission_type")


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _same(sent, got) -> bool:
    """Equal on the wire: float fields travel as float32, so compare exactly after rounding."""
    if isinstance(sent, float):
        if math.isnan(sent):
            return isinstance(got, float) and math.isnan(got)
        return _f32(sent) == got
    return sent == got


def test_mission_upload_and_download_round_trip_every_field(conn):
    home = _must(conn, "HOME_POSITION", 5.0)
    items = _mission_items(conn, home.latitude, home.longitude)
    _drain(conn)
    # upload: COUNT → REQUEST_INT(seq) ↔ ITEM_INT → ACK
    conn.mav.mission_count_send(conn.target_system, conn.target_component, len(items), M.MAV_MISSION_TYPE_MISSION)
    asked = []
    while True:
        req = _must(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 3.0, what="during upload")
        if req.get_type() == "MISSION_ACK":
            break
        assert req.get_type() == "MISSION_REQUEST_INT", "the vehicle asks for MISSION_ITEM_INT"
        asked.append(req.seq)
        conn.mav.send(items[req.seq])
    assert req.type == M.MAV_MISSION_ACCEPTED, req
    assert asked == list(range(len(items)))

    # download: REQUEST_LIST → COUNT, REQUEST_INT(seq) → ITEM_INT, ACK
    _drain(conn)
    conn.mav.mission_request_list_send(conn.target_system, conn.target_component, M.MAV_MISSION_TYPE_MISSION)
    count = _must(conn, "MISSION_COUNT", 3.0)
    assert count.count == len(items) and count.mission_type == M.MAV_MISSION_TYPE_MISSION
    back = []
    for seq in range(count.count):
        conn.mav.mission_request_int_send(conn.target_system, conn.target_component, seq,
                                          M.MAV_MISSION_TYPE_MISSION)
        item = _must(conn, "MISSION_ITEM_INT", 3.0, lambda m, s=seq: m.seq == s, f"seq {seq}")
        assert (item.target_system, item.target_component) == (GCS_SYSID, GCS_COMPID)
        back.append(item)
    conn.mav.mission_ack_send(conn.target_system, conn.target_component, M.MAV_MISSION_ACCEPTED,
                              M.MAV_MISSION_TYPE_MISSION)
    for sent, got in zip(items, back):
        diff = {f: (getattr(sent, f), getattr(got, f)) for f in _ITEM_FIELDS
                if not _same(getattr(sent, f), getattr(got, f))}
        assert not diff, (sent.seq, diff)
    # the current item is flagged, and only it (PX4: seq 0 after an upload without a flag)
    assert [it.current for it in back] == [1] + [0] * (len(items) - 1)
    cur = _must(conn, "MISSION_CURRENT", 3.0)
    assert cur.seq == 0

    # an unsupported item is refused and the old mission stays
    conn.mav.mission_count_send(conn.target_system, conn.target_component, 1, M.MAV_MISSION_TYPE_MISSION)
    _must(conn, "MISSION_REQUEST_INT", 3.0, lambda m: m.seq == 0)
    conn.mav.send(M.MAVLink_mission_item_int_message(
        conn.target_system, conn.target_component, 0, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_SET_SERVO, 0, 1,
        1, 1500, 0, 0, 0, 0, 0, M.MAV_MISSION_TYPE_MISSION))
    ack = _must(conn, "MISSION_ACK", 3.0)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED, ack
    conn.mav.mission_request_list_send(conn.target_system, conn.target_component, M.MAV_MISSION_TYPE_MISSION)
    assert _must(conn, "MISSION_COUNT", 3.0).count == len(items)
    conn.mav.mission_ack_send(conn.target_system, conn.target_component, M.MAV_MISSION_ACCEPTED,
                              M.MAV_MISSION_TYPE_MISSION)

    # clear it again, so that nothing later flies it by accident
    conn.mav.mission_clear_all_send(conn.target_system, conn.target_component, M.MAV_MISSION_TYPE_MISSION)
    assert _must(conn, "MISSION_ACK", 3.0).type == M.MAV_MISSION_ACCEPTED


def test_command_acks_unsupported_and_denied_with_a_reason(conn):
    _drain(conn)
    _command(conn, 31999)
    ack = _ack(conn, 31999)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (GCS_SYSID, GCS_COMPID)
    assert ack.get_srcComponent() == 1

    # NAV_TAKEOFF while disarmed: DENIED, and a STATUSTEXT says why
    _drain(conn)
    _command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    ack = _ack(conn, M.MAV_CMD_NAV_TAKEOFF)
    assert ack.result == M.MAV_RESULT_DENIED
    text = _must(conn, "STATUSTEXT", 3.0, what="after the refused take-off")
    assert "armed" in text.text.lower() and text.severity <= M.MAV_SEVERITY_WARNING, text.text
    # the retry of a refused command (confirmation > 0) gets the same answer
    _command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, confirmation=1)
    assert _ack(conn, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_DENIED

    # the same over COMMAND_INT
    conn.mav.command_int_send(conn.target_system, conn.target_component, M.MAV_FRAME_GLOBAL, 31999, 0, 0,
                              0, 0, 0, 0, 0, 0, 0)
    assert _ack(conn, 31999).result == M.MAV_RESULT_UNSUPPORTED

    # PING is answered
    conn.mav.ping_send(123456, 77, 0, 0)
    pong = _must(conn, "PING", 3.0, lambda p: p.seq == 77)
    assert (pong.time_usec, pong.target_system) == (123456, GCS_SYSID)


def _mode(hb) -> str:
    return mavutil.mode_string_v10(hb)


def test_a_short_flight_walks_through_px4_mode_names(conn):
    hb = _must(conn, "HEARTBEAT", 3.0)
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, "on the floor, disarmed at the start"
    home = _must(conn, "HOME_POSITION", 5.0)
    seen = [_mode(hb)]

    def watch(until: str, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
            hb = _recv(conn, "HEARTBEAT", 1.5)
            if hb is None:
                continue
            assert _mode(hb) == mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)
            if _mode(hb) != seen[-1]:
                seen.append(_mode(hb))
            if _mode(hb) == until:
                return hb
        raise AssertionError(f"no {until} within {timeout_s:g} s (modes seen {seen})")

    _command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert _ack(conn, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
    # PX4: param7 is AMSL; 2.0 m above home (above MIS_TAKEOFF_ALT, the minimum)
    alt_amsl = home.altitude * 1e-3 + 2.0
    _command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt_amsl)
    assert _ack(conn, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED
    hb = watch("TAKEOFF", 5.0)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE
    watch("LOITER", 20.0)
    pos = _must(conn, "GLOBAL_POSITION_INT", 3.0)
    assert abs(pos.relative_alt * 1e-3 - 2.0) < 0.2, pos
    assert abs(pos.alt * 1e-3 - alt_amsl) < 0.2, pos

    # pymavlink's own set_mode (DO_SET_MODE from px4_map) to LAND
    _drain(conn)
    conn.set_mode("LAND")
    assert _ack(conn, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    watch("LAND", 3.0)
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
        hb = _recv(conn, "HEARTBEAT", 1.5)
        if hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
            break
    else:
        raise AssertionError("not disarmed within 30 s of LAND")
    watch("LOITER", 5.0)
    assert seen == ["LOITER", "TAKEOFF", "LOITER", "LAND", "LOITER"], seen
    ext = _must(conn, "EXTENDED_SYS_STATE", 3.0)
    assert ext.landed_state == M.MAV_LANDED_STATE_ON_GROUND
