"""Vehicle side of the MAVLink mission micro-service (mavlink_autopilot.md, "Missions").

Pure: no sockets, no clock. ``MissionService.handle(msg, t_s)`` takes one received pymavlink
message and returns the messages to send; ``tick(t_s)`` drives the retry timer. Every message
in and out is a pymavlink ``MAVLink_message``; the caller packs the outgoing ones with the
vehicle's own ``MAVLink`` object (srcSystem = sysid, srcComponent = compid), which is where
the sender address comes from. Targets of every answer are the sender of the request.

Protocol (mavlink-devguide ``en/services/mission.md``; PX4 ``mavlink_mission.cpp``)
----------------------------------------------------------------------------------
Upload, GCS → vehicle::

    MISSION_COUNT(n) → MISSION_REQUEST_INT(0) ← MISSION_ITEM_INT(0) … (n-1) → MISSION_ACK

* ``count == 0`` clears the mission, ACK ACCEPTED (spec: "Uploading an empty mission … has
  the same effect as clearing the mission"; PX4 does the same).
* ``count > max_items`` → ACK MAV_MISSION_NO_SPACE, nothing changes (spec and PX4).
* Items are requested strictly in order. An item with the wrong seq is dropped (spec: "the
  out-of-sequence item is dropped … the expected item should be re-requested"). Decision: a
  repeat of the item *just accepted* (seq == expected − 1, the GCS answering our own retry
  late) is dropped silently, because our request for the next item is already on the way and
  answering each duplicate with a re-request would double the traffic for the rest of the
  upload; any other wrong seq is dropped and the expected item re-requested at once.
  PX4 drops both silently and waits for its 250 ms retry.
* Retry: the request is re-sent when no expected item has arrived ``ITEM_TIMEOUT_S`` = 0.25 s
  after the last request; after ``MAX_RETRIES`` = 5 re-requests without progress the upload
  is given up (at 6 × 0.25 = 1.5 s, which is also the spec's 1500 ms default operation
  timeout). Spec, "Timeouts and Retries": timeout (mission items) 250 ms, retries (max) 5,
  "If no response is received after a number of retries then the client must cancel the
  operation and return to an idle state". Immediate re-requests for out-of-order items count
  as retries too, so a GCS that keeps sending wrong items cannot hold the transfer forever.
  PX4 differs: it re-requests every 250 ms without a count and gives up 5 s after the last
  *received* message (MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT = 5 s).
* Give-up answer: MISSION_ACK MAV_MISSION_OPERATION_CANCELLED plus a STATUSTEXT. The spec
  names no code for a timeout ("timeouts are not considered errors"), its cancel mechanism
  is a MISSION_ACK OPERATION_CANCELLED, and PX4 sends no ACK at all, only the STATUSTEXT
  "Operation timeout". Sending the ACK costs nothing if the GCS is gone and tells it the
  truth if only the uplink was lost. The old mission is untouched.
* Every item is validated as it arrives (``MissionItem.validate``); the first bad one ends
  the upload with its MISSION_ACK code (MAV_MISSION_UNSUPPORTED, _UNSUPPORTED_FRAME,
  _INVALID_PARAMx, _INVALID) and the old mission stays (spec: an error "must cancel the
  operation and restore the mission to its previous state"; PX4 sends the parse error and
  goes idle the same way).
* Completion atomically replaces the mission and answers ACK ACCEPTED. The current item
  becomes the uploaded item flagged ``current`` (else 0), as PX4 does.
* Idempotent end: a repeat of the item that ended the last upload (the GCS lost our ACK and
  re-sent it) gets the same ACK again, from the same partner, until the next transfer starts
  (PX4: ``_transfer_seq == wp.seq + 1`` in idle → ACK ACCEPTED again). Any other item while
  no upload runs → ACK MAV_MISSION_ERROR (PX4: "IGN MISSION_ITEM: No transfer").
* MISSION_COUNT during an upload from the same partner restarts the upload with the new
  count (decision). PX4 treats it as "our first request was lost" only while still at seq 0
  and otherwise answers MAV_MISSION_ERROR ("REJ. CMD: Busy") and carries on, so a GCS that
  restarts after its own timeout is refused until PX4's 5 s timeout; restarting is what that
  GCS wants. From a *different* partner it is refused with MAV_MISSION_ERROR and the running
  upload continues (PX4 does the same).
* Legacy MISSION_ITEM (float x/y) is accepted in place of MISSION_ITEM_INT (spec: "Protocol
  implementations must also support MISSION_ITEM and MISSION_REQUEST in the same way"); x/y
  are encoded like MISSION_ITEM_INT (global ×1e7, local ×1e4, MAV_FRAME_MISSION as is).
  Requests are always MISSION_REQUEST_INT (Tandem advertises MISSION_INT).

Download, vehicle → GCS: MISSION_REQUEST_LIST → MISSION_COUNT; MISSION_REQUEST_INT or legacy
MISSION_REQUEST(seq) → MISSION_ITEM_INT (spec: a MISSION_REQUEST "should instead" be answered
with MISSION_ITEM_INT); the GCS's MISSION_ACK ends it. The GCS drives retries, so the vehicle
keeps no timer here: any in-range request is answered from the committed mission (also
during an upload, which does not touch it); an out-of-range seq → ACK
MAV_MISSION_INVALID_SEQUENCE. PX4 is stricter (only seq == next or next − 1, else ERROR).

Other: MISSION_CLEAR_ALL (type MISSION or ALL) clears, ACK ACCEPTED, and abandons a running
upload (decision; PX4 ignores a clear while busy). Any mission_type other than MISSION
(fence, rally) → ACK MAV_MISSION_UNSUPPORTED, echoing the type, nothing changes.
MISSION_SET_CURRENT / ``set_current`` → MISSION_CURRENT, or a STATUSTEXT if out of range
(spec: "On failure, the Drone must broadcast a STATUSTEXT"). Messages whose target_system is
not ours, or whose target_component is not ours, 0 (MAV_COMP_ID_ALL) or 190
(MAV_COMP_ID_MISSIONPLANNER, PX4 accepts it too) are ignored. Seq 0 is the first real item
(PX4 convention; ArduPilot puts home there).

Supported items: NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH, NAV_LOITER_TIME,
NAV_DELAY, DO_CHANGE_SPEED, DO_JUMP. Frames: MAV_FRAME_GLOBAL(_INT), _GLOBAL_RELATIVE_ALT(_INT)
(x/y = lat/lon deg × 1e7), MAV_FRAME_LOCAL_NED (x/y = m × 1e4, the spec's local encoding;
the indoor Vicon case) and MAV_FRAME_MISSION (no position: RTL, DELAY, DO_*).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

__all__ = [
    "MissionItem", "MissionService", "SUPPORTED_COMMANDS", "SUPPORTED_FRAMES",
    "ITEM_TIMEOUT_S", "MAX_RETRIES", "DEFAULT_MAX_ITEMS",
]

ITEM_TIMEOUT_S = 0.25        # spec: "Timeout (mission items): 250 ms"
MAX_RETRIES = 5              # spec: "Retries (max): 5"
DEFAULT_MAX_ITEMS = 2000     # dense thesis paths fit; uint16 count 65535 does not
_EPS_S = 1e-9                # float slack so that "250 ms later" counts as 250 ms

M = mavlink2
TYPE_MISSION = M.MAV_MISSION_TYPE_MISSION
TYPE_ALL = M.MAV_MISSION_TYPE_ALL
COMP_ALL = 0
COMP_MISSIONPLANNER = 190

_GLOBAL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                            M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_LOCAL_FRAMES = frozenset({M.MAV_FRAME_LOCAL_NED})
SUPPORTED_FRAMES = _GLOBAL_FRAMES | _LOCAL_FRAMES | {M.MAV_FRAME_MISSION}

# command -> needs a position frame (global or local; MAV_FRAME_MISSION refused)
SUPPORTED_COMMANDS = {
    M.MAV_CMD_NAV_WAYPOINT: True,
    M.MAV_CMD_NAV_TAKEOFF: True,
    M.MAV_CMD_NAV_LAND: True,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: False,
    M.MAV_CMD_NAV_LOITER_TIME: True,
    M.MAV_CMD_NAV_DELAY: False,
    M.MAV_CMD_DO_CHANGE_SPEED: False,
    M.MAV_CMD_DO_JUMP: False,
}

# Params (1..4, 7 = z) that must be finite per command. Every other param may be NaN, which
# MAVLink uses for "default / unchanged" (yaw, radii, abort altitude …). Inf is never valid.
_FINITE_REQUIRED = {
    # hold time may be NaN ("default", i.e. 0: MAV_CMD's NaN convention; some GCSs send it)
    M.MAV_CMD_NAV_WAYPOINT: (7,),            # altitude
    M.MAV_CMD_NAV_TAKEOFF: (7,),             # altitude
    M.MAV_CMD_NAV_LAND: (),                  # z ignored (lands where it is)
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: (),
    M.MAV_CMD_NAV_LOITER_TIME: (1, 7),       # time, altitude
    M.MAV_CMD_NAV_DELAY: (1,),               # delay
    M.MAV_CMD_DO_CHANGE_SPEED: (1, 2),       # speed type, speed
    M.MAV_CMD_DO_JUMP: (1, 2),               # target seq, repeat count
}
_PARAM_CODE = {1: M.MAV_MISSION_INVALID_PARAM1, 2: M.MAV_MISSION_INVALID_PARAM2,
               3: M.MAV_MISSION_INVALID_PARAM3, 4: M.MAV_MISSION_INVALID_PARAM4,
               7: M.MAV_MISSION_INVALID_PARAM7}


def _is_int(v: float) -> bool:
    return math.isfinite(v) and float(v).is_integer()


@dataclass(frozen=True)
class MissionItem:
    """One mission item exactly as MISSION_ITEM_INT carries it (seq 0 = first real item).

    ``x``/``y`` are int32: lat/lon in degrees × 1e7 for global frames, metres × 1e4 for
    MAV_FRAME_LOCAL_NED, raw integers for MAV_FRAME_MISSION. ``z`` is metres (float).
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = TYPE_MISSION

    # --- conversion ----------------------------------------------------------------------

    @classmethod
    def from_message(cls, msg) -> "MissionItem":
        """MISSION_ITEM_INT, or legacy MISSION_ITEM (float x/y, encoded here) → item.

        Raises ValueError(code) with a MAV_MISSION_RESULT for x/y that cannot be encoded.
        """
        kind = msg.get_type()
        if kind == "MISSION_ITEM_INT":
            x, y = int(msg.x), int(msg.y)
        elif kind == "MISSION_ITEM":
            x = _encode_float_xy(msg.frame, msg.x, M.MAV_MISSION_INVALID_PARAM5_X)
            y = _encode_float_xy(msg.frame, msg.y, M.MAV_MISSION_INVALID_PARAM6_Y)
        else:
            raise TypeError(f"not a mission item: {kind}")
        return cls(seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command),
                   current=int(msg.current), autocontinue=int(msg.autocontinue),
                   param1=float(msg.param1), param2=float(msg.param2),
                   param3=float(msg.param3), param4=float(msg.param4),
                   x=x, y=y, z=float(msg.z),
                   mission_type=int(getattr(msg, "mission_type", TYPE_MISSION) or 0))

    def to_message(self, target_system: int, target_component: int, current: int | None = None):
        """→ pymavlink MAVLink_mission_item_int_message (``current`` overrides the flag)."""
        return M.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command,
            self.current if current is None else current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4,
            self.x, self.y, self.z, self.mission_type)

    # --- validation ----------------------------------------------------------------------

    def validate(self, count: int) -> int:
        """MAV_MISSION_RESULT for this item in a mission of ``count`` items (0 = ACCEPTED)."""
        if self.command not in SUPPORTED_COMMANDS:
            return M.MAV_MISSION_UNSUPPORTED
        if self.frame not in SUPPORTED_FRAMES:
            return M.MAV_MISSION_UNSUPPORTED_FRAME
        positional = SUPPORTED_COMMANDS[self.command]
        if positional and self.frame == M.MAV_FRAME_MISSION:
            return M.MAV_MISSION_UNSUPPORTED_FRAME
        values = {1: self.param1, 2: self.param2, 3: self.param3, 4: self.param4, 7: self.z}
        for i, v in values.items():
            if math.isinf(v):
                return _PARAM_CODE[i]
        for i in _FINITE_REQUIRED[self.command]:
            if not math.isfinite(values[i]):
                return _PARAM_CODE[i]
        if positional and self.frame in _GLOBAL_FRAMES:
            if abs(self.x) > 900_000_000:
                return M.MAV_MISSION_INVALID_PARAM5_X
            if abs(self.y) > 1_800_000_000:
                return M.MAV_MISSION_INVALID_PARAM6_Y
        cmd = self.command
        if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME) and self.param1 < 0:
            return M.MAV_MISSION_INVALID_PARAM1           # hold / loiter time ≥ 0 s
        if cmd == M.MAV_CMD_NAV_DELAY and self.param1 < 0:
            return M.MAV_MISSION_INVALID_PARAM1           # −1 = time of day: not supported
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if not _is_int(self.param1) or not 0 <= self.param1 <= 3:
                return M.MAV_MISSION_INVALID_PARAM1       # SPEED_TYPE
            if self.param2 < 0 and self.param2 != -1:
                return M.MAV_MISSION_INVALID_PARAM2       # −1 = no change
        if cmd == M.MAV_CMD_DO_JUMP:
            target = self.param1
            if not _is_int(target) or not 0 <= target < count or int(target) == self.seq:
                return M.MAV_MISSION_INVALID_PARAM1       # jump target out of range / self
            if not _is_int(self.param2) or self.param2 < -1:
                return M.MAV_MISSION_INVALID_PARAM2       # repeat count, −1 = forever
        if self.autocontinue not in (0, 1) or self.current not in (0, 1):
            return M.MAV_MISSION_INVALID
        return M.MAV_MISSION_ACCEPTED


def _encode_float_xy(frame: int, v: float, code: int) -> int:
    if not math.isfinite(v):
        raise ValueError(code)
    if frame in _GLOBAL_FRAMES:
        scaled = v * 1e7
    elif frame in _LOCAL_FRAMES:
        scaled = v * 1e4
    else:
        scaled = v
    r = int(round(scaled))
    if not -2**31 <= r < 2**31:
        raise ValueError(code)
    return r


@dataclass
class _Upload:
    partner: tuple[int, int]
    count: int
    items: list = dataclasses.field(default_factory=list)
    t_request_s: float = 0.0
    retries: int = 0

    @property
    def expected(self) -> int:
        return len(self.items)


class MissionService:
    """Mission micro-service state machine (see the module docstring for every rule)."""

    def __init__(self, sysid: int, compid: int = 1, max_items: int = DEFAULT_MAX_ITEMS):
        if not 1 <= sysid <= 255 or not 0 <= compid <= 255:
            raise ValueError(f"bad sysid/compid {sysid}/{compid}")
        if not 0 <= max_items <= 65534:
            raise ValueError(f"max_items {max_items} outside 0..65534")
        self.sysid, self.compid, self.max_items = sysid, compid, max_items
        self._items: tuple[MissionItem, ...] = ()
        self._current = 0
        self._upload: _Upload | None = None
        self._download_partner: tuple[int, int] | None = None
        # (partner, seq of the item that ended the last upload, ACK type sent)
        self._last_end: tuple[tuple[int, int], int, int] | None = None
        self.version = 0          # bumped whenever the mission changes (clear or upload)

    # --- state ---------------------------------------------------------------------------

    @property
    def items(self) -> tuple[MissionItem, ...]:
        return self._items

    @property
    def current(self) -> int:
        return self._current

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    @property
    def downloading(self) -> bool:
        return self._download_partner is not None

    # --- helpers for the autopilot -------------------------------------------------------

    def mission_current(self):
        """MISSION_CURRENT for streaming. total = count, or UINT16_MAX if empty (as PX4)."""
        n = len(self._items)
        return M.MAVLink_mission_current_message(self._current, n if n else 65535, 0, 0)

    def set_current(self, seq: int) -> list:
        """Make ``seq`` the current item → [MISSION_CURRENT], or [STATUSTEXT] if no such item."""
        if not 0 <= seq < len(self._items):
            return [self._statustext(f"Mission: set current {seq} not in list")]
        self._current = int(seq)
        return [self.mission_current()]

    @staticmethod
    def item_reached(seq: int):
        return M.MAVLink_mission_item_reached_message(int(seq))

    # --- input ---------------------------------------------------------------------------

    def handle(self, msg, t_s: float) -> list:
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is None or not self._for_us(msg):
            return []
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = int(getattr(msg, "mission_type", TYPE_MISSION) or 0)
        if kind != "MISSION_SET_CURRENT" and mission_type != TYPE_MISSION:
            if kind == "MISSION_CLEAR_ALL" and mission_type == TYPE_ALL:
                pass
            elif kind == "MISSION_ACK":
                return []
            else:
                return [self._ack(sender, M.MAV_MISSION_UNSUPPORTED, mission_type)]
        return handler(self, msg, sender, float(t_s))

    def tick(self, t_s: float) -> list:
        up = self._upload
        if up is None or t_s - up.t_request_s < ITEM_TIMEOUT_S - _EPS_S:
            return []
        if up.retries >= MAX_RETRIES:
            self._upload = None
            return [self._ack(up.partner, M.MAV_MISSION_OPERATION_CANCELLED),
                    self._statustext(f"Mission upload timed out at item {up.expected}")]
        return [self._rerequest(up, t_s)]

    # --- handlers ------------------------------------------------------------------------

    def _on_count(self, msg, sender, t_s):
        up = self._upload
        if up is not None and up.partner != sender:
            return [self._ack(sender, M.MAV_MISSION_ERROR)]   # busy with another GCS
        self._upload = None
        self._last_end = None
        count = int(msg.count)
        if count > self.max_items:
            return [self._ack(sender, M.MAV_MISSION_NO_SPACE)]
        if count == 0:
            self._replace(())
            return [self._ack(sender, M.MAV_MISSION_ACCEPTED)]
        self._upload = _Upload(partner=sender, count=count, t_request_s=t_s)
        return [self._request(sender, 0)]

    def _on_item(self, msg, sender, t_s):
        up = self._upload
        seq = int(msg.seq)
        if up is None or up.partner != sender:
            if up is None and self._last_end is not None:
                partner, end_seq, ack_type = self._last_end
                if partner == sender and seq == end_seq:
                    return [self._ack(sender, ack_type)]       # our ACK was lost
            return [self._ack(sender, M.MAV_MISSION_ERROR)]    # no upload from this sender
        if seq != up.expected:
            if seq == up.expected - 1:
                return []                                      # late answer to a retry
            return [self._rerequest(up, t_s)]
        try:
            item = MissionItem.from_message(msg)
        except ValueError as e:
            return self._end_upload(up, seq, int(e.args[0]))
        result = item.validate(up.count)
        if result != M.MAV_MISSION_ACCEPTED:
            return self._end_upload(up, seq, result)
        up.items.append(item)
        if up.expected < up.count:
            up.retries = 0
            up.t_request_s = t_s
            return [self._request(up.partner, up.expected)]
        flagged = [it.seq for it in up.items if it.current]
        self._replace(tuple(up.items), current=flagged[0] if flagged else 0)
        return self._end_upload(up, seq, M.MAV_MISSION_ACCEPTED)

    def _on_request_list(self, msg, sender, t_s):
        self._download_partner = sender
        return [M.MAVLink_mission_count_message(sender[0], sender[1], len(self._items),
                                                TYPE_MISSION)]

    def _on_request(self, msg, sender, t_s):
        seq = int(msg.seq)
        if not 0 <= seq < len(self._items):
            return [self._ack(sender, M.MAV_MISSION_INVALID_SEQUENCE)]
        item = self._items[seq]
        return [item.to_message(sender[0], sender[1], current=int(seq == self._current))]

    def _on_ack(self, msg, sender, t_s):
        if self._download_partner == sender:
            self._download_partner = None                      # download finished
        return []

    def _on_clear_all(self, msg, sender, t_s):
        self._upload = None
        self._last_end = None
        self._replace(())
        return [self._ack(sender, M.MAV_MISSION_ACCEPTED, int(msg.mission_type))]

    def _on_set_current(self, msg, sender, t_s):
        return self.set_current(int(msg.seq))

    # --- internals -----------------------------------------------------------------------

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", None)
        if ts is None:
            return False
        tc = int(msg.target_component)
        return int(ts) == self.sysid and tc in (self.compid, COMP_ALL, COMP_MISSIONPLANNER)

    def _replace(self, items, current: int = 0):
        self._items = tuple(items)
        self._current = current if items else 0
        self.version += 1

    def _end_upload(self, up: _Upload, seq: int, ack_type: int) -> list:
        self._upload = None
        self._last_end = (up.partner, seq, ack_type)
        return [self._ack(up.partner, ack_type)]

    def _request(self, partner, seq):
        return M.MAVLink_mission_request_int_message(partner[0], partner[1], seq, TYPE_MISSION)

    def _rerequest(self, up: _Upload, t_s: float):
        up.retries += 1
        up.t_request_s = t_s
        return self._request(up.partner, up.expected)

    def _ack(self, partner, ack_type, mission_type=TYPE_MISSION):
        return M.MAVLink_mission_ack_message(partner[0], partner[1], ack_type, mission_type)

    @staticmethod
    def _statustext(text: str):
        return M.MAVLink_statustext_message(M.MAV_SEVERITY_WARNING, text.encode()[:50], 0, 0)


_HANDLERS = {
    "MISSION_COUNT": MissionService._on_count,
    "MISSION_ITEM_INT": MissionService._on_item,
    "MISSION_ITEM": MissionService._on_item,
    "MISSION_REQUEST_LIST": MissionService._on_request_list,
    "MISSION_REQUEST_INT": MissionService._on_request,
    "MISSION_REQUEST": MissionService._on_request,
    "MISSION_ACK": MissionService._on_ack,
    "MISSION_CLEAR_ALL": MissionService._on_clear_all,
    "MISSION_SET_CURRENT": MissionService._on_set_current,
}
