"""PING and TIMESYNC responders (mavlink_autopilot.md, "Links and discovery": "Answer PING
(same seq and time, target = requester). TIMESYNC responder.").

Pure: a received pymavlink message, our ids and our clock in; the replies out as a list
(empty when there is nothing to answer). Time is injected as ``t_s`` [s] — the caller's one
clock (boot time or Unix time; TIMESYNC only uses differences, common.xml).

PING (common.xml PING, mavlink.io/en/services/ping.html)
    ``target_system`` 0 means "request ping from all receiving systems"; > 0 marks a
    response, sent to the system that asked. So only a PING with target_system 0 is a
    request and is answered, with the same ``seq`` and ``time_usec`` and target = the
    requester's system and component ids. Responses (target_system > 0) are never answered,
    which is also what stops two responders from ping-ponging forever. target_component is
    not examined (PX4 also requires it to be 0; a request with target_system 0 and a non-zero
    component is contradictory in the spec and answered here — decision).

TIMESYNC (common.xml TIMESYNC, mavlink.io/en/services/timesync.html)
    ``tc1 == 0`` is a request: the reply carries ``tc1`` = our time [ns] (at least 1, so that
    a reply at boot is not taken for a request) and ``ts1`` = the requester's ``ts1``
    unchanged. The autopilot passes its control clock since boot, the clock of every
    ``time_boot_ms`` (simulated time in SITL), so a client's offset estimate matches them. tc1 ≠ 0 is a response to someone's request: ignored (the
    vehicle does not start time syncs). Newer common.xml adds ``target_system`` /
    ``target_component``: the reply sets them to the requester; a request addressed to
    another system (target_system neither 0 nor ours) is ignored. The pymavlink dialect in
    use may predate those fields (2.4.50's common has only tc1/ts1); then they are neither
    read nor sent.

FILE_TRANSFER_PROTOCOL (mavlink.io/en/services/ftp.html)
    Tandem has no file system to offer, but a client that asks must hear so at once rather
    than time out: MAVProxy first tries to fetch the parameters as the FTP file
    ``@PARAM/param.pck`` and falls back to PARAM_REQUEST_LIST only when that fails, so a
    silent vehicle delays its parameter download by its FTP retries (> 10 s). Every request
    addressed to us (target_system ours, target_component ours or 0) gets the reply a
    server without files gives: TerminateSession and ResetSessions an ACK; opening, listing,
    CRC, removing, truncating or renaming a NAK FileNotFound; reads and writes a NAK
    InvalidSession (no session was ever opened); creating a NAK FileProtected; anything else
    a NAK UnknownCommand. The reply carries ``seq`` + 1, the request's session and
    ``req_opcode``, and targets the requester (system and component).

Our own messages (source = our sysid and compid, e.g. echoed by a broadcast link) are never
answered.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["answer_ping", "answer_timesync", "answer_ftp", "TIMESYNC_HAS_TARGETS"]

M = mavlink2

#: Whether this pymavlink dialect's TIMESYNC carries target_system / target_component.
TIMESYNC_HAS_TARGETS = "target_system" in M.MAVLink_timesync_message.fieldnames


def _from_self(msg, sysid: int, compid: int) -> bool:
    return msg.get_srcSystem() == sysid and msg.get_srcComponent() == compid


def answer_ping(msg, sysid: int, compid: int, t_s: float) -> list:
    """Reply to a PING request (target_system 0): same seq and time_usec, target = sender.

    ``t_s`` is unused (the reply echoes the requester's time, as the spec asks) and kept so
    that both responders have one signature.
    """
    if msg.get_type() != "PING" or _from_self(msg, sysid, compid):
        return []
    if msg.target_system != 0:
        return []                           # a response to somebody's request
    return [M.MAVLink_ping_message(int(msg.time_usec), int(msg.seq), msg.get_srcSystem(),
                                   msg.get_srcComponent())]


def answer_timesync(msg, sysid: int, compid: int, t_s: float) -> list:
    """Reply to a TIMESYNC request (tc1 == 0): tc1 = our ``t_s`` in ns, ts1 echoed."""
    if msg.get_type() != "TIMESYNC" or _from_self(msg, sysid, compid):
        return []
    if int(msg.tc1) != 0:
        return []                           # a response, not a request
    target = getattr(msg, "target_system", 0)
    if target not in (0, sysid):
        return []
    t_s = float(t_s)
    if not math.isfinite(t_s):
        raise ValueError(f"t_s must be finite, got {t_s}")
    # never 0: tc1 == 0 marks a request, and a reply at boot would be taken for one
    now_ns = max(1, int(round(t_s * 1e9)))
    if TIMESYNC_HAS_TARGETS:
        return [M.MAVLink_timesync_message(now_ns, int(msg.ts1), msg.get_srcSystem(),
                                           msg.get_srcComponent())]
    return [M.MAVLink_timesync_message(now_ns, int(msg.ts1))]


# MAVLink FTP opcodes and NAK error codes (mavlink.io/en/services/ftp.html)
FTP_ACK, FTP_NAK = 128, 129
FTP_ERR_INVALID_SESSION, FTP_ERR_UNKNOWN_COMMAND = 4, 7
FTP_ERR_FILE_PROTECTED, FTP_ERR_FILE_NOT_FOUND = 9, 10
_FTP_ANSWER = {
    1: None, 2: None,                                          # TerminateSession, ResetSessions: ACK
    3: FTP_ERR_FILE_NOT_FOUND, 4: FTP_ERR_FILE_NOT_FOUND,      # ListDirectory, OpenFileRO
    8: FTP_ERR_FILE_NOT_FOUND, 10: FTP_ERR_FILE_NOT_FOUND,     # RemoveFile, RemoveDirectory
    12: FTP_ERR_FILE_NOT_FOUND, 13: FTP_ERR_FILE_NOT_FOUND,    # TruncateFile, Rename
    14: FTP_ERR_FILE_NOT_FOUND,                                # CalcFileCRC32
    5: FTP_ERR_INVALID_SESSION, 7: FTP_ERR_INVALID_SESSION,    # ReadFile, WriteFile
    15: FTP_ERR_INVALID_SESSION,                               # BurstReadFile
    6: FTP_ERR_FILE_PROTECTED, 9: FTP_ERR_FILE_PROTECTED,      # CreateFile, CreateDirectory
    11: FTP_ERR_FILE_PROTECTED,                                # OpenFileWO
}
_FTP_PAYLOAD_LEN = 251


def answer_ftp(msg, sysid: int, compid: int, t_s: float = 0.0) -> list:
    """Reply to a FILE_TRANSFER_PROTOCOL request as a server without files (module docstring)."""
    if msg.get_type() != "FILE_TRANSFER_PROTOCOL" or _from_self(msg, sysid, compid):
        return []
    if msg.target_system != sysid or msg.target_component not in (0, compid):
        return []
    req = bytes(bytearray(msg.payload))
    if len(req) < 12:
        return []
    seq = req[0] | req[1] << 8
    session, opcode = req[2], req[3]
    if opcode in (FTP_ACK, FTP_NAK):
        return []                           # a reply, not a request
    error = _FTP_ANSWER.get(opcode, FTP_ERR_UNKNOWN_COMMAND)
    body = b"" if error is None else bytes([error])
    reply_seq = (seq + 1) & 0xFFFF
    header = bytes([reply_seq & 0xFF, reply_seq >> 8, session, FTP_ACK if error is None else FTP_NAK,
                    len(body), opcode, 0, 0, 0, 0, 0, 0])
    payload = list((header + body).ljust(_FTP_PAYLOAD_LEN, b"\0"))
    return [M.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(), payload)]
