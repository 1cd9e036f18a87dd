"""Command micro-service (onboard.links.mavlink.commands), driven through real pymavlink
MAVLink 2 packing and parsing: a "GCS" MAVLink instance (255/190) on one side, the
vehicle's (SYSID/1) on the other; every message crosses as bytes."""

from __future__ import annotations

import math
import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink.commands import CommandResult, CommandService, command_params
from onboard.links.mavlink.params import pack

SYSID = 3
GCS_SYS, GCS_COMP = 255, 190
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
DENIED = mavlink2.MAV_RESULT_DENIED
FAILED = mavlink2.MAV_RESULT_FAILED
UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
TEMP = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
NAN = float("nan")
INF = float("inf")


class Link:
    def __init__(self, service: CommandService, src=(GCS_SYS, GCS_COMP)):
        self.service = service
        self.gcs = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        self.gcs_rx = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        self.veh = mavlink2.MAVLink(None, srcSystem=service.sysid, srcComponent=service.compid)
        self.veh_rx = mavlink2.MAVLink(None, srcSystem=service.sysid, srcComponent=service.compid)

    def to_vehicle(self, msg):
        parsed = self.veh_rx.parse_buffer(pack(msg, self.gcs))
        assert parsed is not None and len(parsed) == 1
        return parsed[0]

    def to_gcs(self, msgs) -> list:
        if not msgs:
            return []
        data = pack(msgs, self.veh)
        assert data[0] == 0xFD
        parsed = self.gcs_rx.parse_buffer(data) or []
        assert len(parsed) == len(msgs)
        for m in parsed:
            assert (m.get_srcSystem(), m.get_srcComponent()) == (SYSID, 1)
        return parsed

    def send(self, msg, t=0.0) -> list:
        return self.to_gcs(self.service.handle(self.to_vehicle(msg), t))


def long_(cmd, *params, confirmation=0, ts=SYSID, tc=1):
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink2.MAVLink_command_long_message(ts, tc, cmd, confirmation, *p)


def int_(cmd, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0,
         frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, ts=SYSID, tc=1):
    return mavlink2.MAVLink_command_int_message(ts, tc, frame, cmd, 0, 0, p1, p2, p3, p4, x, y, z)


def acks(out):
    return [m for m in out if m.get_type() == "COMMAND_ACK"]


def texts(out):
    return [m.text for m in out if m.get_type() == "STATUSTEXT"]


class Recorder:
    def __init__(self, result=CommandResult(ACCEPTED)):
        self.calls = []
        self.result = result

    def __call__(self, params, ctx):
        self.calls.append((params, ctx))
        return self.result


def test_ack_addressed_to_sender_and_unknown_unsupported():
    link = Link(CommandService(SYSID), src=(42, 77))
    out = link.send(long_(mavlink2.MAV_CMD_NAV_TAKEOFF))
    assert len(out) == 1
    ack = out[0]
    assert ack.get_type() == "COMMAND_ACK"
    assert ack.command == mavlink2.MAV_CMD_NAV_TAKEOFF
    assert ack.result == UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (42, 77)


def test_registered_handler_accepted_with_params_and_ctx():
    svc = CommandService(SYSID)
    rec = Recorder()
    svc.register(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, rec)
    out = Link(svc).send(long_(400, 1.0, 21196.0))
    assert [(m.result, m.target_system, m.target_component) for m in out] == [(ACCEPTED, GCS_SYS, GCS_COMP)]
    params, ctx = rec.calls[0]
    assert params == (1.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert (ctx.kind, ctx.command, ctx.src_system, ctx.src_component) == ("COMMAND_LONG", 400, 255, 190)
    assert ctx.frame is None


def test_target_component_zero_accepted():
    svc = CommandService(SYSID)
    svc.register(400, Recorder())
    assert acks(Link(svc).send(long_(400, tc=0)))[0].result == ACCEPTED


@pytest.mark.parametrize("result", [DENIED, FAILED, TEMP])
def test_refusal_adds_statustext_with_reason(result):
    svc = CommandService(SYSID)
    svc.register(400, Recorder(CommandResult(result, "Arming denied: no position", param2=7)))
    out = Link(svc).send(long_(400, 1.0))
    assert out[0].get_type() == "COMMAND_ACK" and out[0].result == result
    assert out[0].result_param2 == 7
    st = [m for m in out if m.get_type() == "STATUSTEXT"]
    assert len(st) == 1 and st[0].severity == mavlink2.MAV_SEVERITY_WARNING
    assert st[0].text == "Arming denied: no position"


def test_accepted_and_unsupported_have_no_statustext():
    svc = CommandService(SYSID)
    svc.register(400, Recorder(CommandResult(ACCEPTED, "fine")))
    link = Link(svc)
    assert texts(link.send(long_(400))) == []
    assert texts(link.send(long_(21))) == []


def test_in_progress_progress_field():
    svc = CommandService(SYSID)
    svc.register(22, Recorder(CommandResult(mavlink2.MAV_RESULT_IN_PROGRESS, progress=40)))
    svc.register(21, Recorder(CommandResult(mavlink2.MAV_RESULT_IN_PROGRESS)))
    link = Link(svc)
    assert link.send(long_(22))[0].progress == 40
    assert link.send(long_(21))[0].progress == 255


def test_retry_returns_same_result_handler_runs_once():
    svc = CommandService(SYSID)
    rec = Recorder(CommandResult(DENIED, "nope"))
    svc.register(400, rec)
    link = Link(svc)
    first = link.send(long_(400, 1.0), t=10.0)
    # MAVSDK: resend after 0.5 s with confirmation incremented, 3 times
    for i, t in enumerate((10.5, 11.0, 11.5), start=1):
        again = link.send(long_(400, 1.0, confirmation=i), t=t)
        assert [(m.get_type(), getattr(m, "result", None)) for m in again] == \
               [(m.get_type(), getattr(m, "result", None)) for m in first]
        assert texts(again) == ["nope"]
    assert len(rec.calls) == 1


def test_retry_from_other_sender_or_with_other_params_runs():
    svc = CommandService(SYSID)
    rec = Recorder()
    svc.register(400, rec)
    Link(svc).send(long_(400, 1.0), t=0.0)
    Link(svc, src=(254, 190)).send(long_(400, 1.0, confirmation=1), t=0.2)
    Link(svc).send(long_(400, 0.0, confirmation=1), t=0.3)
    assert len(rec.calls) == 3


def test_confirmation_zero_is_always_new():
    svc = CommandService(SYSID)
    rec = Recorder()
    svc.register(400, rec)
    link = Link(svc)
    link.send(long_(400, 1.0), t=0.0)
    link.send(long_(400, 1.0), t=0.1)
    assert len(rec.calls) == 2


def test_after_retry_window_and_different_command_run_again():
    svc = CommandService(SYSID)
    arm, takeoff = Recorder(), Recorder()
    svc.register(400, arm)
    svc.register(22, takeoff)
    link = Link(svc)
    link.send(long_(400, 1.0), t=0.0)
    link.send(long_(400, 1.0, confirmation=1), t=0.5)
    assert len(arm.calls) == 1
    link.send(long_(22, confirmation=1), t=0.6)          # different command: runs
    assert len(takeoff.calls) == 1
    link.send(long_(400, 1.0, confirmation=2), t=1.6)    # 1.1 s after last attempt: new
    assert len(arm.calls) == 2


def test_command_int_path_and_conversion():
    svc = CommandService(SYSID)
    rec = Recorder()
    svc.register(mavlink2.MAV_CMD_DO_REPOSITION, rec)
    link = Link(svc)
    out = link.send(int_(192, -1.0, 1.0, 0.0, NAN, x=473977418, y=85455938, z=12.5))
    assert acks(out)[0].result == ACCEPTED and acks(out)[0].command == 192
    params, ctx = rec.calls[0]
    assert ctx.kind == "COMMAND_INT" and ctx.frame == mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert params[:3] == (-1.0, 1.0, 0.0) and math.isnan(params[3])
    assert params[4] == pytest.approx(47.3977418, abs=1e-9)
    assert params[5] == pytest.approx(8.5455938, abs=1e-9)
    assert params[6] == 12.5
    # INT32_MAX = unused -> NaN; local frame is metres * 1e4
    link.send(int_(192, x=2 ** 31 - 1, y=-12345, frame=mavlink2.MAV_FRAME_LOCAL_NED))
    params = rec.calls[1][0]
    assert math.isnan(params[4]) and params[5] == pytest.approx(-1.2345)
    # COMMAND_INT has no confirmation: a repeat always runs
    link.send(int_(192, x=1, y=1), t=0.1)
    link.send(int_(192, x=1, y=1), t=0.2)
    assert len(rec.calls) == 4


def test_handler_exception_failed_no_crash():
    svc = CommandService(SYSID)

    def boom(params, ctx):
        raise ZeroDivisionError("division by zero")

    svc.register(400, boom)
    svc.register(21, lambda p, c: "not a result")
    link = Link(svc)
    out = link.send(long_(400))
    assert acks(out)[0].result == FAILED
    assert texts(out) and "ZeroDivisionError" in texts(out)[0]
    assert acks(link.send(long_(21)))[0].result == FAILED


def test_inf_refused_unless_opted_in():
    svc = CommandService(SYSID)
    rec, inf_ok = Recorder(), Recorder()
    svc.register(22, rec)
    svc.register(178, inf_ok, allow_inf=True)
    link = Link(svc)
    out = link.send(long_(22, 0, 0, 0, 0, 0, 0, -INF))
    assert acks(out)[0].result == DENIED and "param7" in texts(out)[0]
    assert rec.calls == []
    out = link.send(int_(22, z=INF))
    assert acks(out)[0].result == DENIED and rec.calls == []
    assert acks(link.send(long_(178, 1.0, INF)))[0].result == ACCEPTED
    assert inf_ok.calls[0][0][1] == INF


def test_nan_passed_through():
    svc = CommandService(SYSID)
    rec = Recorder()
    svc.register(22, rec)
    out = Link(svc).send(long_(22, NAN, 0, 0, NAN, NAN, NAN, NAN))
    assert acks(out)[0].result == ACCEPTED
    p = rec.calls[0][0]
    assert math.isnan(p[0]) and math.isnan(p[6]) and p[1] == 0.0


@pytest.mark.parametrize("ts,tc", [(SYSID + 1, 1), (0, 1), (SYSID, 2), (SYSID, 190)])
def test_wrong_target_ignored(ts, tc):
    svc = CommandService(SYSID)
    rec = Recorder()
    svc.register(400, rec)
    assert Link(svc).send(long_(400, ts=ts, tc=tc)) == []
    assert Link(svc).send(int_(400, ts=ts, tc=tc)) == []
    assert rec.calls == []


def test_other_messages_ignored():
    svc = CommandService(SYSID)
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    assert Link(svc).send(hb) == []


def test_builtins_without_callbacks_unsupported():
    link = Link(CommandService(SYSID))
    assert link.send(long_(512, 33))[0].result == UNSUPPORTED
    assert link.send(long_(511, 33, 100000))[0].result == UNSUPPORTED


def test_builtins_delegate_to_callbacks():
    requested, intervals = [], []

    def on_req(msg_id, params):
        requested.append((msg_id, params))
        return CommandResult(ACCEPTED)

    def on_int(msg_id, interval_us):
        intervals.append((msg_id, interval_us))
        return CommandResult(ACCEPTED if msg_id != 999 else DENIED, "no such stream")

    svc = CommandService(SYSID, on_request_message=on_req, on_set_interval=on_int)
    link = Link(svc)
    assert link.send(long_(512, 33, 0, 0, 0, 0, 0, 1))[0].result == ACCEPTED
    assert requested[0][0] == 33 and requested[0][1][6] == 1.0
    assert isinstance(requested[0][0], int)
    assert link.send(long_(511, 33, 200000))[0].result == ACCEPTED
    assert link.send(long_(511, 30, -1))[0].result == ACCEPTED
    assert intervals == [(33, 200000), (30, -1)]
    out = link.send(long_(511, 999, 0))
    assert out[0].result == DENIED and texts(out) == ["no such stream"]
    for bad in (long_(512, NAN), long_(512, 1.5), long_(511, 33, -2), long_(511, 33, NAN)):
        assert link.send(bad)[0].result == DENIED
    assert len(requested) == 1 and len(intervals) == 3


def test_register_validation():
    svc = CommandService(SYSID)
    svc.register(400, Recorder())
    with pytest.raises(ValueError):
        svc.register(400, Recorder())
    svc.register(400, Recorder(), replace=True)
    with pytest.raises(ValueError):
        svc.register(70000, Recorder())
    with pytest.raises(ValueError):
        CommandService(0)


def _f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def test_fuzz_1000_random_commands_one_ack_each():
    rng = random.Random(20240611)
    calls = []

    def ok(params, ctx):
        calls.append(params)
        return CommandResult(rng.choice([ACCEPTED, DENIED, FAILED, TEMP]), "r")

    def boom(params, ctx):
        raise RuntimeError("x")

    svc = CommandService(SYSID, on_request_message=lambda i, p: CommandResult(ACCEPTED),
                         on_set_interval=lambda i, u: CommandResult(ACCEPTED))
    for cmd in (20, 21, 22, 176, 400):
        svc.register(cmd, ok)
    svc.register(178, boom)
    link = Link(svc)
    specials = [NAN, INF, -INF, 0.0, -0.0, 3.4e38, -3.4e38, 1e-45, 21196.0]
    t = 0.0
    for _ in range(1000):
        t += rng.uniform(0.0, 0.8)
        cmd = rng.choice([rng.randrange(65536), 20, 21, 22, 176, 178, 400, 511, 512])
        params = [rng.choice(specials) if rng.random() < 0.3 else _f32(rng.uniform(-1e6, 1e6))
                  for _ in range(7)]
        out = link.send(long_(cmd, *params, confirmation=rng.choice([0, 0, 1, 2, 255])), t=t)
        a = acks(out)
        assert len(a) == 1 and a[0].command == cmd
        assert (a[0].target_system, a[0].target_component) == (GCS_SYS, GCS_COMP)
        assert out[0] is a[0]
    assert calls        # some handlers did run
    assert all(not math.isinf(p) for params in calls for p in params)


def test_command_params_long():
    m = long_(1, 1, 2, 3, 4, 5, 6, 7)
    assert command_params(m) == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
