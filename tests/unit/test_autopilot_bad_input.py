"""Bad input never crashes MavlinkAutopilot and never changes its state: NaN / ±Inf in
every command parameter and set-point field, an oversized mission, bad PARAM_SETs, and a
burst of random messages of every MAVLink message type."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from onboard.flight import Mode
from tests.support.inprocess_autopilot import Sim
from tests.unit.test_autopilot import (ACCEPTED, DENIED, local_ned_sp, mode_cmd, set_param,
                                       stream, wp)

INF = math.inf
MODE_CHANGING = {M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_SET_MODE,
                 M.MAV_CMD_MISSION_START, M.MAV_CMD_USER_1, M.MAV_CMD_DO_REPOSITION}


def snapshot(s: Sim):
    return dict(mode=s.core.mode, armed=s.core.armed, home=np.array(s.core.home_m).tolist(),
                ap_home=np.array(s.ap.telemetry.home_position_m).tolist(),
                mission=[it.to_message(1, 1).get_msgbuf() for it in s.ap.missions.items],
                params=s.ap.params.values(), settings=s.core.settings)


@pytest.fixture(scope="module")
def holding_with_mission() -> Sim:
    s = Sim()
    s.fly_to_hold()
    home = np.array(s.core.home_m)
    assert s.upload_mission([wp(s, 0, home[0] + 0.3, home[1], 1.5), wp(s, 1, home[0], home[1], 1.5)]) == 0
    return s


def base_params(command: int) -> list[float]:
    """Parameters under which each command is harmless while HOLDING."""
    if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
        return [1.0, 0, 0, 0, 0, 0, 0]             # arm again: accepted, no change
    if command == M.MAV_CMD_NAV_TAKEOFF:
        return [math.nan] * 7                       # already flying: refused
    if command == M.MAV_CMD_DO_SET_MODE:
        return [1.0, 4.0, 3.0, 0, 0, 0, 0]          # AUTO.LOITER while holding
    if command == M.MAV_CMD_DO_CHANGE_SPEED:
        return [1.0, -1.0, 0, 0, 0, 0, 0]           # -1: no change
    if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
        return [0.0, 0.0, 0, 0, 0, 0, 0]            # HEARTBEAT at its default rate
    return [0.0] * 7


def test_nan_and_inf_in_every_command_parameter(holding_with_mission):
    s = holding_with_mission
    commands = sorted(s.ap.commands._handlers)
    assert M.MAV_CMD_USER_1 in commands and M.MAV_CMD_COMPONENT_ARM_DISARM in commands
    for command in commands:
        for i in range(7):
            for bad in (math.nan, INF, -INF):
                p = base_params(command)
                p[i] = bad
                before = snapshot(s)
                res, text = s.ack(command, *p)
                where = (command, i + 1, bad, res, text)
                assert res != M.MAV_RESULT_FAILED, where          # a handler raised
                if math.isinf(bad):
                    assert res == DENIED and text, where
                    assert snapshot(s) == before, where
                    continue
                after = snapshot(s)
                if res == ACCEPTED and command in MODE_CHANGING:
                    # the command legitimately did its job with a default: put things back
                    for k in ("mode", "settings"):       # fly_path sets land_at_end
                        after.pop(k), before.pop(k)
                    assert after == before, where
                    assert mode_cmd(s, 4, 3)[0] == ACCEPTED
                    s.run(0.1)
                else:
                    assert after == before, where
                s.run(0.02)
    assert s.core.mode is Mode.HOLDING and s.core.armed
    s.run(4.0)
    assert np.linalg.norm(s.position_m[:2] - np.array(s.core.home_m)[:2]) < 0.5
    assert abs(s.position_m[2] - 1.5) < 0.3


def test_nan_defaults_are_defaults(holding_with_mission):
    s = holding_with_mission
    # DO_SET_MODE with a NaN sub mode is the main mode's default sub mode
    assert s.ack(M.MAV_CMD_DO_SET_MODE, 1, 4, math.nan)[0] != M.MAV_RESULT_FAILED
    # DO_CHANGE_SPEED with a NaN speed changes nothing
    speed = s.core._speed_m_s
    assert s.ack(M.MAV_CMD_DO_CHANGE_SPEED, 1, math.nan)[0] == ACCEPTED
    assert s.core._speed_m_s == speed
    assert mode_cmd(s, 4, 3)[0] == ACCEPTED
    s.run(0.2)


SETPOINT_FIELDS = {
    "SET_POSITION_TARGET_LOCAL_NED": ["x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"],
    "SET_POSITION_TARGET_GLOBAL_INT": ["alt", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"],
    "SET_ATTITUDE_TARGET": ["body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust", "q"],
}


def bad_setpoints(s: Sim, here):
    lat, lon, alt_mm = s.ap.origin.to_global(here)
    n, e, d = here[0], -here[1], -here[2]
    used_by = {0: SETPOINT_FIELDS["SET_POSITION_TARGET_LOCAL_NED"], 0x0DF8: ["x", "y", "z", "alt"],
               0x0DC7: ["vx", "vy", "vz"]}
    for field in SETPOINT_FIELDS["SET_POSITION_TARGET_LOCAL_NED"]:
        for bad in (math.nan, INF, -INF):
            for mask in (0, 0x0DF8, 0x0DC7):
                m = local_ned_sp(s, n=n, e=e, d=d, mask=mask)
                setattr(m, field, bad)
                yield m, bad, field in used_by[mask]
    for field in SETPOINT_FIELDS["SET_POSITION_TARGET_GLOBAL_INT"]:
        for bad in (math.nan, INF, -INF):
            for mask in (0, 0x0DF8):
                m = M.MAVLink_set_position_target_global_int_message(
                    0, s.ap.sysid, 1, M.MAV_FRAME_GLOBAL_INT, mask, lat, lon, alt_mm * 1e-3,
                    0, 0, 0, 0, 0, 0, 0, 0)
                setattr(m, field, bad)
                yield m, bad, mask == 0 or field == "alt"
    for field in SETPOINT_FIELDS["SET_ATTITUDE_TARGET"]:
        for bad in (math.nan, INF, -INF):
            m = M.MAVLink_set_attitude_target_message(0, s.ap.sysid, 1, 0, [1.0, 0, 0, 0], 0, 0, 0, 0.5)
            if field == "q":
                for k in range(4):
                    q = [1.0, 0.0, 0.0, 0.0]
                    q[k] = bad
                    m = M.MAVLink_set_attitude_target_message(0, s.ap.sysid, 1, 0, q, 0, 0, 0, 0.5)
                    yield m, bad, True
                continue
            setattr(m, field, bad)
            yield m, bad, True


def test_nan_and_inf_in_every_setpoint_field():
    s = Sim()
    s.fly_to_hold()
    here = s.position_m.copy()
    good = local_ned_sp(s, n=here[0], e=-here[1], d=-here[2])
    stream(s, good, 0.5)
    assert mode_cmd(s, 6)[0] == ACCEPTED
    stream(s, good, 0.5)
    n_bad = 0
    for m, bad, used in bad_setpoints(s, here):
        prev = s.core._offboard
        s.send(m)
        if math.isinf(bad) and used:
            assert s.core._offboard is prev, m                 # refused
        else:
            sp = s.core._offboard
            for f in ("position_m", "velocity_m_s", "acceleration_m_s2"):
                v = getattr(sp, f, None)
                assert v is None or not np.isinf(np.asarray(v, float)).any(), m
        s.run(0.02)                                            # fly it for a control step
        cmd, ref = s.core.last_command, s.core.last_reference
        assert np.isfinite(cmd.thrust_n) and np.isfinite(cmd.torque_body_nm).all(), m
        assert ref.position_m is None or np.isfinite(ref.position_m).all(), m
        s.send(good)
        s.run(0.02)
        n_bad += 1
        assert s.core.mode is Mode.OFFBOARD, m
    assert n_bad > 150
    assert any("set-point refused" in t for t in s.texts())
    stream(s, good, 2.0)
    assert s.core.mode is Mode.OFFBOARD
    assert np.linalg.norm(s.position_m - here) < 0.1, s.position_m - here


def test_mission_count_too_big_keeps_the_old_mission(holding_with_mission):
    s = holding_with_mission
    before = snapshot(s)
    out = s.send(M.MAVLink_mission_count_message(s.ap.sysid, 1, 65535, 0))
    acks = [m for m in out if m.get_type() == "MISSION_ACK"]
    assert acks and acks[0].type == M.MAV_MISSION_NO_SPACE
    assert snapshot(s) == before
    # an upload broken off halfway also leaves it intact
    home = np.array(s.core.home_m)
    out = s.send(M.MAVLink_mission_count_message(s.ap.sysid, 1, 3, 0))
    s.send(wp(s, 0, home[0], home[1], 1.0))
    bad = wp(s, 1, home[0], home[1], 1.0, command=12345)
    out = s.send(bad)
    acks = [m for m in out if m.get_type() == "MISSION_ACK"]
    assert acks and acks[0].type != M.MAV_MISSION_ACCEPTED
    assert snapshot(s) == before


def test_bad_param_sets_answer_the_old_value():
    s = Sim()
    s.run(0.5)
    params = s.ap.params.values()
    settings = s.core.settings
    pv, texts = set_param(s, "NO_SUCH_PARAM", 1.0)
    assert pv == [] and texts
    assert s.ap.params.values() == params
    for name, value, ptype in (("MIS_TAKEOFF_ALT", 2.0, M.MAV_PARAM_TYPE_INT32),      # wrong type
                               ("MIS_TAKEOFF_ALT", 50.0, M.MAV_PARAM_TYPE_REAL32),    # out of range
                               ("MIS_TAKEOFF_ALT", math.nan, M.MAV_PARAM_TYPE_REAL32),
                               ("MIS_TAKEOFF_ALT", INF, M.MAV_PARAM_TYPE_REAL32),
                               ("COM_OF_LOSS_T", -INF, M.MAV_PARAM_TYPE_REAL32),
                               ("TDM_DL_LAND_T", 1.0, M.MAV_PARAM_TYPE_REAL32),       # <= COM_DL_LOSS_T
                               ("MAV_SYS_ID", 245.0, M.MAV_PARAM_TYPE_INT32)):
        pv, texts = set_param(s, name, value, ptype)
        assert len(pv) == 1 and texts, (name, value)
        old = params[name]
        if s.ap.params.spec(name).type == "INT32" or isinstance(old, int):
            from onboard.links.mavlink.params import decode_int32
            got = decode_int32(pv[0].param_value)
        else:
            got = pv[0].param_value
        assert got == pytest.approx(old), (name, value, pv[0])
        assert s.ap.params.values() == params and s.core.settings == settings


def random_value(rng: random.Random, ftype: str):
    if ftype in ("float", "double"):
        r = rng.random()
        if r < 0.1:
            return rng.choice([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38])
        return rng.uniform(-1e4, 1e4) if r < 0.6 else rng.uniform(-2.0, 2.0)
    if ftype == "char":
        raise AssertionError
    signed = ftype.startswith("int")
    bits = int(ftype.strip("uint_t") or 8)
    return rng.randrange(-(1 << (bits - 1)), 1 << (bits - 1)) if signed else rng.randrange(0, 1 << bits)


def random_message(rng: random.Random, cls, sysid: int):
    args = []
    wire_len = dict(zip(cls.ordered_fieldnames, cls.array_lengths))    # array_lengths: wire order
    lengths = [wire_len[name] for name in cls.fieldnames]
    for name, ftype, n in zip(cls.fieldnames, cls.fieldtypes, lengths):
        if ftype == "char":
            length = n or 1
            args.append(bytes(rng.randrange(0, 256) for _ in range(rng.randrange(0, length + 1))))
        elif n:
            args.append([random_value(rng, ftype) for _ in range(n)])
        else:
            args.append(random_value(rng, ftype))
    msg = cls(*args)
    if hasattr(msg, "target_system") and rng.random() < 0.5:
        msg.target_system = sysid          # half of them addressed to the vehicle
    if hasattr(msg, "target_component") and rng.random() < 0.5:
        msg.target_component = rng.choice([0, 1])
    if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and rng.random() < 0.3:
        # registered commands that cannot legitimately move a holding vehicle, with random params
        msg.command = rng.choice([M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_REQUEST_MESSAGE,
                                  M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_DO_CHANGE_SPEED])
        if msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM and msg.param2 == 21196:
            msg.param2 = 0.0
        return msg
    # what would legitimately change the state: pilot commands and mode changes
    if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and msg.command in (
            M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_MISSION_START,
            M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_USER_1, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_HOME,
            M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_SET_MESSAGE_INTERVAL):
        msg.command = 31999
    if msg.get_type() == "SET_MODE":
        msg.target_system = sysid + 1
    if msg.get_type() == "HEARTBEAT":
        msg.type = M.MAV_TYPE_GCS
    return msg


def test_random_message_burst_while_holding():
    s = Sim()
    s.fly_to_hold()
    rng = random.Random(20261212)
    classes = [cls for _, cls in sorted(M.mavlink_map.items())]
    here = s.position_m.copy()
    params = s.ap.params.values()
    settings = s.core.settings
    n_in = s.ap.messages_in
    t0 = s.t
    sent = 0
    for k in range(5000):
        cls = rng.choice(classes)
        try:
            msg = random_message(rng, cls, s.ap.sysid)
            s.gcs.seq = rng.randrange(256)
        except Exception as exc:                       # a message pymavlink itself cannot build
            pytest.fail(f"{cls.__name__}: {exc!r}")
        s.send(msg)
        sent += 1
        if k % 50 == 49:
            s.run(0.02)
    assert s.ap.messages_in - n_in >= 0.9 * sent        # they did reach the autopilot
    acks = [m for t, m in s.received if m.get_type() == "COMMAND_ACK" and t >= t0]
    assert len(acks) >= 5                               # commands got as far as the handlers
    s.run(2.0)
    assert s.core.mode is Mode.HOLDING and s.core.armed
    assert np.linalg.norm(s.position_m - here) < 0.05, s.position_m - here
    assert s.ap.params.values() == params and s.core.settings == settings
