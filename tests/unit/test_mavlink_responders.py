"""PING and TIMESYNC responders (onboard.links.mavlink.responders), over pymavlink bytes."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink.responders import TIMESYNC_HAS_TARGETS, answer_ping, answer_timesync

M = mavlink2


def over_wire(msg, sysid=255, compid=190):
    tx = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    (got,) = M.MAVLink(None).parse_buffer(bytearray(msg.pack(tx)))
    return got


def test_ping_request_answered_to_requester():
    req = over_wire(M.MAVLink_ping_message(1_234_567_890, 42, 0, 0))
    (reply,) = answer_ping(req, 1, 1, 100.0)
    reply = over_wire(reply, 1, 1)
    assert (reply.seq, reply.time_usec) == (42, 1_234_567_890)
    assert (reply.target_system, reply.target_component) == (255, 190)


def test_ping_response_not_answered():
    resp = over_wire(M.MAVLink_ping_message(5, 7, 1, 1))          # target > 0: a response
    assert answer_ping(resp, 1, 1, 0.0) == []
    own = over_wire(M.MAVLink_ping_message(5, 7, 0, 0), sysid=1, compid=1)
    assert answer_ping(own, 1, 1, 0.0) == []
    hb = over_wire(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert answer_ping(hb, 1, 1, 0.0) == [] and answer_timesync(hb, 1, 1, 0.0) == []


def test_timesync_request():
    req = over_wire(M.MAVLink_timesync_message(0, 987_654_321))
    (reply,) = answer_timesync(req, 1, 1, 12.5)
    reply = over_wire(reply, 1, 1)
    assert reply.tc1 == 12_500_000_000 and reply.ts1 == 987_654_321
    if TIMESYNC_HAS_TARGETS:
        assert (reply.target_system, reply.target_component) == (255, 190)


def test_timesync_response_ignored():
    resp = over_wire(M.MAVLink_timesync_message(5, 987_654_321))
    assert answer_timesync(resp, 1, 1, 12.5) == []
    own = over_wire(M.MAVLink_timesync_message(0, 1), sysid=1, compid=1)
    assert answer_timesync(own, 1, 1, 1.0) == []
