"""PING, TIMESYNC and FTP responders (onboard.links.mavlink.responders), over pymavlink bytes."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

import struct

from onboard.links.mavlink.responders import TIMESYNC_HAS_TARGETS, answer_ftp, answer_ping, answer_timesync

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


def test_timesync_reply_at_boot_is_not_a_request():
    """tc1 == 0 marks a request: a reply at control time 0 carries 1 ns, so the client (or a
    second responder) does not take it for one and answer it."""
    req = over_wire(M.MAVLink_timesync_message(0, 42))
    (reply,) = answer_timesync(req, 1, 1, 0.0)
    assert over_wire(reply, 1, 1).tc1 == 1
    assert answer_timesync(over_wire(reply, 1, 1), 2, 1, 5.0) == []


def test_autopilot_timesync_on_the_clock_of_time_boot_ms():
    """The autopilot answers TIMESYNC on the clock of its time_boot_ms (boot-relative)."""
    from tests.support.inprocess_autopilot import Sim
    s = Sim()
    s.ap.telemetry.boot_t_s = 0.5
    s.run(2.0)
    t_sent = s.t
    (reply,) = [m for m in s.send(M.MAVLink_timesync_message(0, 7)) if m.get_type() == "TIMESYNC"]
    att = s.next_msg("ATTITUDE")
    assert reply.tc1 == round((t_sent - 0.5) * 1e9)
    assert abs(reply.tc1 * 1e-6 - att.time_boot_ms) < 60       # ms: within one ATTITUDE period


def test_timesync_response_ignored():
    resp = over_wire(M.MAVLink_timesync_message(5, 987_654_321))
    assert answer_timesync(resp, 1, 1, 12.5) == []
    own = over_wire(M.MAVLink_timesync_message(0, 1), sysid=1, compid=1)
    assert answer_timesync(own, 1, 1, 1.0) == []


def _ftp_request(seq, session, opcode, data=b"", target=(1, 1)):
    payload = struct.pack("<HBBBBBBI", seq, session, opcode, len(data), 0, 0, 0, 0) + data
    return over_wire(M.MAVLink_file_transfer_protocol_message(0, target[0], target[1],
                                                              list(payload.ljust(251, b"\0"))))


def _ftp_reply(reply):
    reply = over_wire(reply, 1, 1)
    raw = bytes(bytearray(reply.payload))
    seq, session, opcode, size, req_opcode = struct.unpack("<HBBBB", raw[:6])
    return reply, seq, session, opcode, size, req_opcode, raw[12:12 + size]


def test_ftp_open_is_refused_at_once_file_not_found():
    # MAVProxy's first step of a parameter download: OpenFileRO @PARAM/param.pck
    req = _ftp_request(7, 33, 4, b"@PARAM/param.pck?withdefaults=1")
    (reply,) = answer_ftp(req, 1, 1)
    msg, seq, session, opcode, size, req_opcode, data = _ftp_reply(reply)
    assert (msg.target_system, msg.target_component) == (255, 190)
    assert (seq, session, opcode, req_opcode, data) == (8, 33, 129, 4, bytes([10]))


def test_ftp_terminate_and_reset_are_acked_others_nacked():
    for opcode, want in ((1, (128, b"")), (2, (128, b"")), (5, (129, bytes([4]))),
                         (6, (129, bytes([9]))), (3, (129, bytes([10]))), (99, (129, bytes([7])))):
        (reply,) = answer_ftp(_ftp_request(65535, 2, opcode), 1, 1)
        _, seq, _, got, _, req_opcode, data = _ftp_reply(reply)
        assert (got, data) == want and req_opcode == opcode and seq == 0, opcode


def test_ftp_not_for_us_or_a_reply_is_not_answered():
    assert answer_ftp(_ftp_request(1, 0, 4, target=(2, 1)), 1, 1) == []
    assert answer_ftp(_ftp_request(1, 0, 4, target=(1, 100)), 1, 1) == []
    assert answer_ftp(_ftp_request(1, 0, 129), 1, 1) == []
    assert len(answer_ftp(_ftp_request(1, 0, 4, target=(1, 0)), 1, 1)) == 1
