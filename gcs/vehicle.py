"""``VehicleLink``: one vehicle's telemetry and the client side of its micro-services.

No printing, no clock other than ``time.monotonic``; progress is reported through optional
callbacks. Every method that talks to the vehicle blocks the calling thread until the
vehicle answered or the protocol's timeouts ran out, and raises ``GcsError`` (with the
vehicle's STATUSTEXT as the reason when it sent one) on a refusal or a timeout.

Protocol timings (mavlink_autopilot.md; MAVSDK's values):

* Commands: COMMAND_LONG, resent after 0.5 s up to 3 times with ``confirmation`` 1, 2, 3;
  COMMAND_ACK IN_PROGRESS extends the wait (no resend) until a final ACK. A refusal's reason
  is the STATUSTEXT(s) the vehicle sent from the first attempt until 0.3 s after the ACK.
* Parameters: PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for every index of
  ``param_count`` not received after the stream went quiet for 0.5 s (5 rounds at most);
  reads and sets are resent after 1 s, 3 times.
* Missions: 1.5 s operation timeout, 5 retries; the vehicle drives item retries (250 ms) on
  upload, the GCS on download.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import queue
import struct
import threading
import time
from typing import Callable, Sequence

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs.errors import GcsError
from onboard.links.mavlink.missions import MissionItem
from onboard.links.mavlink.params import decode_int32, encode_int32, float32

__all__ = [
    "VehicleLink", "VehicleStatus", "Param", "HomePosition", "Subscription",
    "result_name", "mission_result_name", "command_name", "encode_param", "decode_param",
    "PX4_AUTO", "PX4_SUB_LOITER", "COMMAND_RESEND_S", "COMMAND_RETRIES", "REASON_WINDOW_S",
    "MISSION_TIMEOUT_S", "MISSION_RETRIES",
]

M = mavlink2
COMMAND_RESEND_S = 0.5
COMMAND_RETRIES = 3
COMMAND_IN_PROGRESS_TIMEOUT_S = 10.0
REASON_WINDOW_S = 0.3
PARAM_QUIET_S = 0.5
PARAM_ROUNDS = 5
PARAM_RESEND_S = 1.0
PARAM_RETRIES = 3
MISSION_TIMEOUT_S = 1.5
MISSION_RETRIES = 5
MISSION_ITEM_TIMEOUT_S = 0.25
LINK_WINDOW_S = 5.0
PX4_AUTO = 4
PX4_SUB_LOITER = 3
FORCE_DISARM_MAGIC = 21196

# MAV_TYPE of PARAM_VALUE → (struct format of the value's bytes, is integer)
_PARAM_FORMATS = {
    M.MAV_PARAM_TYPE_UINT8: ("<B", True), M.MAV_PARAM_TYPE_INT8: ("<b", True),
    M.MAV_PARAM_TYPE_UINT16: ("<H", True), M.MAV_PARAM_TYPE_INT16: ("<h", True),
    M.MAV_PARAM_TYPE_UINT32: ("<I", True), M.MAV_PARAM_TYPE_INT32: ("<i", True),
    M.MAV_PARAM_TYPE_REAL32: ("<f", False),
}


def _enum_name(enum: str, value: int, prefix: str) -> str:
    entry = M.enums.get(enum, {}).get(int(value))
    if entry is None:
        return f"{enum}({int(value)})"
    return entry.name[len(prefix):] if entry.name.startswith(prefix) else entry.name


def result_name(result: int) -> str:
    """MAV_RESULT name without prefix: 4 → "FAILED"."""
    return _enum_name("MAV_RESULT", result, "MAV_RESULT_")


def mission_result_name(result: int) -> str:
    """MAV_MISSION_RESULT name without prefix: 3 → "UNSUPPORTED"."""
    return _enum_name("MAV_MISSION_RESULT", result, "MAV_MISSION_")


def command_name(command: int) -> str:
    """MAV_CMD name without prefix: 22 → "NAV_TAKEOFF"."""
    return _enum_name("MAV_CMD", command, "MAV_CMD_")


def param_type_name(mav_type: int) -> str:
    return _enum_name("MAV_PARAM_TYPE", mav_type, "MAV_PARAM_TYPE_")


def decode_param(wire: float, mav_type: int) -> int | float:
    """Value carried by PARAM_VALUE.param_value of ``mav_type``, byte-wise encoding (PX4,
    MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): integers are the float's bytes."""
    if mav_type == M.MAV_PARAM_TYPE_INT32:
        return decode_int32(wire)
    if mav_type == M.MAV_PARAM_TYPE_REAL32:
        return float32(wire)
    fmt = _PARAM_FORMATS.get(mav_type)
    if fmt is None:
        raise GcsError(f"unsupported parameter type {param_type_name(mav_type)}")
    raw = struct.pack("<f", wire)
    return struct.unpack(fmt[0], raw[:struct.calcsize(fmt[0])])[0]


def encode_param(value: int | float, mav_type: int) -> float:
    """PARAM_SET.param_value for ``value`` of ``mav_type`` (inverse of ``decode_param``)."""
    if mav_type == M.MAV_PARAM_TYPE_INT32:
        try:
            return encode_int32(value)
        except ValueError as e:
            raise GcsError(getattr(e, "reason", str(e)), code="USAGE") from None
    if mav_type == M.MAV_PARAM_TYPE_REAL32:
        value = float(value)
        if not math.isfinite(value):
            raise GcsError(f"{value} is not a finite number", code="USAGE")
        try:
            return float32(value)
        except ValueError as e:
            raise GcsError(getattr(e, "reason", str(e)), code="USAGE") from None
    fmt = _PARAM_FORMATS.get(mav_type)
    if fmt is None:
        raise GcsError(f"unsupported parameter type {param_type_name(mav_type)}", code="USAGE")
    try:
        raw = struct.pack(fmt[0], int(value))
    except struct.error:
        raise GcsError(f"{value} does not fit {param_type_name(mav_type)}", code="USAGE") from None
    return struct.unpack("<f", raw.ljust(4, b"\0"))[0]


@dataclasses.dataclass(frozen=True)
class Param:
    """One parameter as the vehicle reported it (value decoded, type as MAV_PARAM_TYPE)."""

    name: str
    value: int | float
    mav_type: int
    index: int
    count: int

    @property
    def type_name(self) -> str:
        """"INT32", "REAL32", ..."""
        return param_type_name(self.mav_type)

    @property
    def is_integer(self) -> bool:
        return _PARAM_FORMATS.get(self.mav_type, ("", False))[1]


@dataclasses.dataclass(frozen=True)
class HomePosition:
    """HOME_POSITION: geodetic home and its position in the vehicle's local NED frame."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    north_m: float
    east_m: float
    down_m: float


@dataclasses.dataclass(frozen=True)
class VehicleStatus:
    """One row of ``gcs status``; None where the vehicle did not send the message."""

    sysid: int
    mode: str
    armed: bool
    landed_state: str | None
    north_m: float | None
    east_m: float | None
    down_m: float | None
    rel_alt_m: float | None
    roll_deg: float | None
    pitch_deg: float | None
    yaw_deg: float | None
    battery_v: float | None
    battery_pct: float | None
    link_quality: float | None
    heartbeat_age_s: float | None
    # signing (docs/signing.md): "yes" (signature verified with our key), "no" (unsigned),
    # "wrongkey" (signed, not with our key), "nokey" (signed, we have no key to check it)
    signed: str | None = None
    signing_rejected: int | None = None        # the vehicle's SIGN_REJ count, None: not sent


class Subscription:
    """Messages of some types from one vehicle, queued from the moment of subscription."""

    def __init__(self, owner: "VehicleLink", types: frozenset[str]):
        self._owner = owner
        self.types = types
        self._q: queue.Queue = queue.Queue()

    def _put(self, t: float, msg) -> None:
        self._q.put((t, msg))

    def get(self, deadline: float) -> tuple[float, object] | None:
        """(t_monotonic_received, msg), or None when ``deadline`` (monotonic) passes first."""
        timeout = deadline - time.monotonic()
        try:
            if timeout <= 0:
                return self._q.get_nowait()
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        self._owner._unsubscribe(self)

    def __enter__(self) -> "Subscription":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _named(msg) -> str:
    name = msg.name
    if isinstance(name, (bytes, bytearray)):
        name = name.decode("ascii", "replace")
    return name.rstrip("\x00")


def _statustext_text(msg) -> str:
    text = msg.text
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return text.rstrip("\0").strip()


class VehicleLink:
    """One vehicle (system id ``sysid``, autopilot component 1) seen through a ``Team``.

    Created by the Team at the vehicle's first heartbeat; ``send(route, msg)`` is the Team's
    way back to the link and address the vehicle was last heard on.
    """

    def __init__(self, sysid: int, *, send: Callable, source_system: int = 255,
                 source_component: int = 190, compid: int = 1):
        self.sysid = sysid
        self.compid = compid
        self.source_system = source_system
        self.source_component = source_component
        self._send_fn = send
        self._route = None
        self._lock = threading.Lock()
        self._messages: dict[str, object] = {}
        self._t_heartbeat: float | None = None
        self._subs: list[Subscription] = []
        self._seq: dict[tuple, int] = {}
        self._link_events: collections.deque = collections.deque()   # (t, lost)
        self.statustexts: collections.deque = collections.deque(maxlen=100)  # (t_unix, sev, text)
        self.modes_seen: list[str] = []
        self.signing_rejected: int | None = None   # NAMED_VALUE_INT SIGN_REJ of the vehicle
        self.have_key = False                      # set by the Team: whether we can verify

    # -- receiving ---------------------------------------------------------------------------
    def _on_message(self, msg, route, t: float) -> None:
        kind = msg.get_type()
        comp = msg.get_srcComponent()
        key = (route[0], comp)
        with self._lock:
            last = self._seq.get(key)
            seq = msg.get_seq()
            lost = 0 if last is None else (seq - last - 1) % 256
            self._seq[key] = seq
            self._link_events.append((t, lost))
            while self._link_events and self._link_events[0][0] < t - LINK_WINDOW_S:
                self._link_events.popleft()
            if comp == self.compid:
                self._messages[kind] = msg
                if kind == "HEARTBEAT":
                    self._t_heartbeat = t
                    self._route = route
                    mode = self.mode
                    if not self.modes_seen or self.modes_seen[-1] != mode:
                        self.modes_seen.append(mode)
            if self._route is None:
                self._route = route
            if kind == "STATUSTEXT":
                self.statustexts.append((time.time(), int(msg.severity), _statustext_text(msg)))
            elif kind == "NAMED_VALUE_INT" and comp == self.compid and _named(msg) == "SIGN_REJ":
                self.signing_rejected = int(msg.value)
            subs = [s for s in self._subs if kind in s.types]
        for s in subs:
            s._put(t, msg)

    def subscribe(self, *types: str) -> Subscription:
        """Queue every message of ``types`` from this vehicle from now on (close when done)."""
        sub = Subscription(self, frozenset(types))
        with self._lock:
            self._subs.append(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    @property
    def route(self):
        """(link index, address) this vehicle was last heard on (None before any message)."""
        return self._route

    def message_age_s(self, kind: str) -> float | None:
        """Seconds since the latest ``kind`` from component 1 arrived (wall clock), or None."""
        m = self.message(kind)
        t = getattr(m, "_timestamp", None) if m is not None else None
        return None if t is None else max(0.0, time.time() - t)

    def send(self, msg) -> None:
        """Send a pymavlink message object to this vehicle."""
        if self._route is None:
            raise GcsError("vehicle has no route yet", sysid=self.sysid)
        self._send_fn(self._route, msg)

    # -- telemetry ---------------------------------------------------------------------------
    def message(self, kind: str):
        """Latest message of type ``kind`` from component 1, or None."""
        with self._lock:
            return self._messages.get(kind)

    def wait_message(self, kind: str, timeout_s: float):
        """Latest ``kind``, waiting up to ``timeout_s`` for the first one; None if none came."""
        with self.subscribe(kind) as sub:
            m = self.message(kind)
            if m is not None:
                return m
            deadline = time.monotonic() + timeout_s
            while True:
                got = sub.get(deadline)
                if got is None:
                    return None
                if got[1].get_srcComponent() == self.compid:
                    return got[1]

    @property
    def heartbeat(self):
        return self.message("HEARTBEAT")

    @property
    def heartbeat_age_s(self) -> float | None:
        t = self._t_heartbeat
        return None if t is None else time.monotonic() - t

    @property
    def mode(self) -> str:
        """pymavlink ``mode_string_v10`` of the latest heartbeat ("LOITER", "MISSION", ...)."""
        hb = self._messages.get("HEARTBEAT")
        return mavutil.mode_string_v10(hb) if hb is not None else "UNKNOWN"

    @property
    def px4_main_sub(self) -> tuple[int, int] | None:
        """(main, sub) of a PX4 custom_mode (``(main << 16) | (sub << 24)``), or None."""
        hb = self._messages.get("HEARTBEAT")
        if hb is None or not hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF

    @property
    def in_hold(self) -> bool:
        """Mode AUTO.LOITER (PX4 "Hold")."""
        return self.px4_main_sub == (PX4_AUTO, PX4_SUB_LOITER)

    @property
    def armed(self) -> bool:
        hb = self._messages.get("HEARTBEAT")
        return bool(hb is not None and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def landed_state(self) -> int | None:
        m = self._messages.get("EXTENDED_SYS_STATE")
        return None if m is None else int(m.landed_state)

    @property
    def relative_alt_m(self) -> float | None:
        """GLOBAL_POSITION_INT.relative_alt; else height above home from LOCAL_POSITION_NED."""
        g = self._messages.get("GLOBAL_POSITION_INT")
        if g is not None:
            return g.relative_alt / 1000.0
        lp = self._messages.get("LOCAL_POSITION_NED")
        if lp is None:
            return None
        home = self._messages.get("HOME_POSITION")
        return -(lp.z - (home.z if home is not None else 0.0))

    def link_quality(self) -> float | None:
        """Fraction of packets received over the last LINK_WINDOW_S s, from the gaps in the
        sequence numbers of every component of this system on every link; None before any."""
        with self._lock:
            events = list(self._link_events)
        if not events:
            return None
        received = len(events)
        lost = sum(e[1] for e in events)
        return received / (received + lost)

    def status(self) -> VehicleStatus:
        with self._lock:
            m = dict(self._messages)
        lp, att = m.get("LOCAL_POSITION_NED"), m.get("ATTITUDE")
        ext, sys_status, batt = m.get("EXTENDED_SYS_STATE"), m.get("SYS_STATUS"), m.get("BATTERY_STATUS")
        battery_v = battery_pct = None
        if sys_status is not None and sys_status.voltage_battery not in (0, 65535):
            battery_v = sys_status.voltage_battery / 1000.0
        if sys_status is not None and sys_status.battery_remaining >= 0:
            battery_pct = float(sys_status.battery_remaining)
        if batt is not None:
            if battery_v is None and batt.voltages[0] != 65535:
                battery_v = batt.voltages[0] / 1000.0
            if battery_pct is None and batt.battery_remaining >= 0:
                battery_pct = float(batt.battery_remaining)
        landed = None
        if ext is not None:
            landed = _enum_name("MAV_LANDED_STATE", ext.landed_state, "MAV_LANDED_STATE_")
        return VehicleStatus(
            sysid=self.sysid, mode=self.mode, armed=self.armed, landed_state=landed,
            north_m=None if lp is None else float(lp.x),
            east_m=None if lp is None else float(lp.y),
            down_m=None if lp is None else float(lp.z),
            rel_alt_m=self.relative_alt_m,
            roll_deg=None if att is None else math.degrees(att.roll),
            pitch_deg=None if att is None else math.degrees(att.pitch),
            yaw_deg=None if att is None else math.degrees(att.yaw),
            battery_v=battery_v, battery_pct=battery_pct,
            link_quality=self.link_quality(), heartbeat_age_s=self.heartbeat_age_s,
            signed=self.signed_state(m.get("HEARTBEAT")), signing_rejected=self.signing_rejected)

    def signed_state(self, hb=None) -> str | None:
        """How the vehicle's last HEARTBEAT was signed (VehicleStatus.signed), None before one."""
        hb = hb if hb is not None else self.message("HEARTBEAT")
        if hb is None:
            return None
        if hb.get_signed():
            return "yes"
        if not hb.get_header().incompat_flags & 1:       # MAVLINK_IFLAG_SIGNED
            return "no"
        return "wrongkey" if self.have_key else "nokey"

    # -- helpers -----------------------------------------------------------------------------
    def _error(self, reason: str, code: str | None) -> GcsError:
        return GcsError(reason, sysid=self.sysid, code=code)

    @staticmethod
    def _for_us(msg, source_system: int) -> bool:
        ts = getattr(msg, "target_system", 0)
        return ts in (0, source_system)

    def _collect_reason(self, sub: Subscription, texts: list[str], t_answer: float) -> str:
        """STATUSTEXTs already in ``texts`` plus those arriving up to REASON_WINDOW_S after
        ``t_answer`` (a quiet 50 ms after a first one ends the wait early)."""
        deadline = t_answer + REASON_WINDOW_S
        while True:
            got = sub.get(deadline)
            if got is None:
                break
            if got[1].get_type() == "STATUSTEXT":
                texts.append(_statustext_text(got[1]))
                deadline = min(deadline, time.monotonic() + 0.05)
        return "; ".join(t for t in dict.fromkeys(texts) if t)

    def _replies(self, sub: Subscription, request, retries: int, resend_s: float, texts: list[str]):
        """Send ``request`` up to 1 + ``retries`` times, each followed by up to ``resend_s`` of
        waiting: yields (t, msg) of every message ``sub`` gets meanwhile but STATUSTEXTs, whose
        texts go into ``texts`` (the reason a refusal gives). The caller returns on its answer."""
        for _ in range(retries + 1):
            self.send(request)
            deadline = time.monotonic() + resend_s
            while (got := sub.get(deadline)) is not None:
                t, msg = got
                if msg.get_type() == "STATUSTEXT":
                    texts.append(_statustext_text(msg))
                    continue
                yield t, msg

    # -- commands ----------------------------------------------------------------------------
    def command_long(self, command: int, params: Sequence[float] = (), *,
                     retries: int = COMMAND_RETRIES, resend_s: float = COMMAND_RESEND_S):
        """Send COMMAND_LONG ``command`` (params padded with 0 to 7) and wait for its ACK.

        Returns the accepting COMMAND_ACK. Raises GcsError(code = MAV_RESULT name, reason =
        the vehicle's STATUSTEXT or the result name) on a refusal, code "TIMEOUT" when no
        final ACK came after 1 + ``retries`` attempts.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise GcsError(f"COMMAND_LONG takes 7 params, got {len(params)}", code="USAGE")
        texts: list[str] = []
        name = command_name(command)
        with self.subscribe("COMMAND_ACK", "STATUSTEXT") as sub:
            for confirmation in range(retries + 1):
                self.send(M.MAVLink_command_long_message(self.sysid, self.compid, command,
                                                         confirmation, *p))
                deadline = time.monotonic() + resend_s
                while True:
                    got = sub.get(deadline)
                    if got is None:
                        break
                    t, msg = got
                    if msg.get_type() == "STATUSTEXT":
                        texts.append(_statustext_text(msg))
                        continue
                    if msg.command != command or not self._for_us(msg, self.source_system):
                        continue
                    if msg.result == M.MAV_RESULT_IN_PROGRESS:
                        deadline = time.monotonic() + COMMAND_IN_PROGRESS_TIMEOUT_S
                        continue
                    if msg.result == M.MAV_RESULT_ACCEPTED:
                        return msg
                    code = result_name(msg.result)
                    reason = self._collect_reason(sub, texts, t)
                    raise self._error(reason or f"{name} {code}", code)
        raise self._error(f"no COMMAND_ACK for {name} after {retries + 1} attempts "
                          f"({(retries + 1) * resend_s:g} s)", "TIMEOUT")

    def arm(self):
        return self.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, (1,))

    def disarm(self, force: bool = False):
        return self.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM,
                                 (0, FORCE_DISARM_MAGIC if force else 0))

    def takeoff(self, alt_m: float | None = None):
        """NAV_TAKEOFF to ``alt_m`` above home; None → NaN = the vehicle's MIS_TAKEOFF_ALT.
        PX4 reads param7 as the altitude AMSL, so a relative altitude is added to home's."""
        nan = math.nan
        alt = nan if alt_m is None else self.home_position().alt_amsl_m + float(alt_m)
        return self.command_long(M.MAV_CMD_NAV_TAKEOFF, (nan, 0, 0, nan, nan, nan, alt))

    def land(self):
        nan = math.nan
        return self.command_long(M.MAV_CMD_NAV_LAND, (0, 0, 0, nan, nan, nan, nan))

    def rtl(self):
        return self.command_long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def set_px4_mode(self, main: int, sub: int = 0):
        """DO_SET_MODE with base mode 1 (custom) and PX4 main/sub modes."""
        return self.command_long(M.MAV_CMD_DO_SET_MODE,
                                 (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub))

    def hold(self):
        """AUTO.LOITER (DO_SET_MODE 1, 4, 3)."""
        return self.set_px4_mode(PX4_AUTO, PX4_SUB_LOITER)

    def fly_path(self, index: int):
        """MAV_CMD_USER_1 (31010) "fly the named path", param1 = index into the vehicle's
        path table (onboard.guidance.paths.PATHS order for Tandem)."""
        return self.command_long(M.MAV_CMD_USER_1, (float(index),))

    def mission_start(self, first_item: int = 0):
        """MAV_CMD_MISSION_START (300) from ``first_item`` (PX4 switches to AUTO.MISSION)."""
        return self.command_long(M.MAV_CMD_MISSION_START, (float(first_item), 0.0))

    def request_message(self, msg_id: int):
        """MAV_CMD_REQUEST_MESSAGE (512) for ``msg_id``."""
        return self.command_long(M.MAV_CMD_REQUEST_MESSAGE, (float(msg_id),))

    # -- waiting for the vehicle -------------------------------------------------------------
    def wait_until(self, done: Callable[["VehicleLink"], bool], *, timeout_s: float,
                   describe: Callable[["VehicleLink"], str] | None = None,
                   progress: Callable[[str], None] | None = None,
                   what: str = "condition", lost_after_s: float = 5.0) -> None:
        """Poll ``done(self)`` at 10 Hz until it is true; GcsError TIMEOUT after ``timeout_s``
        or when the heartbeat stops for ``lost_after_s``. ``progress(describe(self))`` is
        called at every poll."""
        t_end = time.monotonic() + timeout_s
        while True:
            if progress is not None and describe is not None:
                progress(describe(self))
            if done(self):
                return
            age = self.heartbeat_age_s
            if age is not None and age > lost_after_s:
                raise self._error(f"heartbeat lost for {age:.1f} s while waiting for {what}",
                                  "TIMEOUT")
            if time.monotonic() >= t_end:
                raise self._error(f"{what} not reached within {timeout_s:g} s "
                                  f"({describe(self) if describe else self.mode})", "TIMEOUT")
            time.sleep(0.1)

    def _describe_alt(self, target: float | None = None) -> str:
        alt = self.relative_alt_m
        a = "-" if alt is None else f"{alt:.2f}"
        t = "" if target is None else f"/{target:.2f}"
        return f"alt {a}{t} m {self.mode}"

    def wait_takeoff(self, alt_m: float, *, timeout_s: float = 120.0, tolerance_m: float = 0.2,
                     progress: Callable[[str], None] | None = None) -> None:
        """Until relative altitude is within ``tolerance_m`` of ``alt_m`` and mode AUTO.LOITER."""
        def done(v):
            alt = v.relative_alt_m
            return alt is not None and abs(alt - alt_m) <= tolerance_m and v.in_hold
        self.wait_until(done, timeout_s=timeout_s, what=f"take-off to {alt_m:g} m",
                        describe=lambda v: v._describe_alt(alt_m), progress=progress)

    def wait_landed(self, *, timeout_s: float = 300.0,
                    progress: Callable[[str], None] | None = None) -> None:
        """Until EXTENDED_SYS_STATE says ON_GROUND and the heartbeat says disarmed."""
        def done(v):
            return v.landed_state == M.MAV_LANDED_STATE_ON_GROUND and not v.armed
        def describe(v):
            ls = v.status().landed_state or "-"
            return f"{v._describe_alt()} {ls} {'armed' if v.armed else 'disarmed'}"
        self.wait_until(done, timeout_s=timeout_s, what="landed and disarmed",
                        describe=describe, progress=progress)

    def wait_path_done(self, *, timeout_s: float = 600.0, leave_timeout_s: float = 3.0,
                       progress: Callable[[str], None] | None = None) -> None:
        """Until the vehicle left AUTO.LOITER (within ``leave_timeout_s`` of the call) and is
        back in it (the end of a path)."""
        def leaving(v):
            return not v.in_hold
        self.wait_until(leaving, timeout_s=leave_timeout_s, what="leaving AUTO.LOITER",
                        describe=lambda v: f"{v.mode}", progress=progress)
        self.wait_until(lambda v: v.in_hold, timeout_s=timeout_s, what="back in AUTO.LOITER",
                        describe=lambda v: v._describe_alt(), progress=progress)

    # -- home --------------------------------------------------------------------------------
    def home_position(self, timeout_s: float = 3.0) -> HomePosition:
        """HOME_POSITION (requested with MAV_CMD_REQUEST_MESSAGE 242 if not received yet)."""
        msg = self.message("HOME_POSITION")
        if msg is None:
            with self.subscribe("HOME_POSITION") as sub:
                try:
                    self.request_message(M.MAVLINK_MSG_ID_HOME_POSITION)
                except GcsError as e:
                    if e.code != "TIMEOUT":
                        raise self._error(f"HOME_POSITION request refused: {e.reason}", e.code)
                got = sub.get(time.monotonic() + timeout_s)
                msg = got[1] if got is not None else self.message("HOME_POSITION")
            if msg is None:
                raise self._error(f"no HOME_POSITION within {timeout_s:g} s (home not set?)",
                                  "TIMEOUT")
        return HomePosition(lat_deg=msg.latitude / 1e7, lon_deg=msg.longitude / 1e7,
                            alt_amsl_m=msg.altitude / 1000.0, north_m=float(msg.x),
                            east_m=float(msg.y), down_m=float(msg.z))

    # -- parameters --------------------------------------------------------------------------
    @staticmethod
    def _param_name(msg) -> str:
        name = msg.param_id
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        return name.rstrip("\0")

    def _param_from(self, msg) -> Param:
        return Param(name=self._param_name(msg),
                     value=decode_param(msg.param_value, msg.param_type),
                     mav_type=int(msg.param_type), index=int(msg.param_index),
                     count=int(msg.param_count))

    def param_list(self, progress: Callable[[int, int], None] | None = None) -> list[Param]:
        """Every parameter, in index order.

        PARAM_REQUEST_LIST (resent up to 3 times while nothing comes back), then — whenever
        the stream is quiet for 0.5 s — PARAM_REQUEST_READ by index for every index of
        ``param_count`` still missing, for up to 5 rounds without progress.
        ``progress(received, count)`` after every new parameter.
        """
        got: dict[int, Param] = {}
        count: int | None = None
        with self.subscribe("PARAM_VALUE") as sub:
            req = M.MAVLink_param_request_list_message(self.sysid, self.compid)
            self.send(req)
            list_sends = 1
            rounds_without_progress = 0
            deadline = time.monotonic() + MISSION_TIMEOUT_S
            while count is None or len(got) < count:
                item = sub.get(deadline)
                if item is None:
                    if count is None:
                        if list_sends > PARAM_RETRIES:
                            raise self._error("no PARAM_VALUE in answer to PARAM_REQUEST_LIST",
                                              "TIMEOUT")
                        self.send(req)
                        list_sends += 1
                        deadline = time.monotonic() + MISSION_TIMEOUT_S
                        continue
                    if rounds_without_progress >= PARAM_ROUNDS:
                        missing = [i for i in range(count) if i not in got]
                        raise self._error(f"{len(missing)} of {count} parameters never arrived "
                                          f"(indices {missing[:10]})", "TIMEOUT")
                    rounds_without_progress += 1
                    for i in range(count):
                        if i not in got:
                            self.send(M.MAVLink_param_request_read_message(
                                self.sysid, self.compid, b"", i))
                    deadline = time.monotonic() + PARAM_QUIET_S
                    continue
                msg = item[1]
                n = int(msg.param_count)
                if count is None and n > 0:
                    count = n
                i = int(msg.param_index)
                if count is not None and 0 <= i < count and i not in got:
                    got[i] = self._param_from(msg)
                    rounds_without_progress = 0
                    if progress is not None:
                        progress(len(got), count)
                deadline = time.monotonic() + PARAM_QUIET_S
        return [got[i] for i in sorted(got)]

    def param_get(self, name: str) -> Param:
        """PARAM_REQUEST_READ by name (resent after 1 s, 3 times)."""
        self._check_param_name(name)
        texts: list[str] = []
        request = M.MAVLink_param_request_read_message(self.sysid, self.compid, name.encode("ascii"), -1)
        with self.subscribe("PARAM_VALUE", "STATUSTEXT") as sub:
            for _, msg in self._replies(sub, request, PARAM_RETRIES, PARAM_RESEND_S, texts):
                if self._param_name(msg) == name:
                    return self._param_from(msg)
        said = "; ".join(dict.fromkeys(t for t in texts if t))
        raise self._error(f"no PARAM_VALUE for {name}" + (f": {said}" if said else
                          f" after {PARAM_RETRIES + 1} requests"), "TIMEOUT")

    @staticmethod
    def _check_param_name(name: str) -> None:
        if not name or len(name) > 16 or not name.isascii():
            raise GcsError(f"parameter name {name!r} must be 1..16 ASCII characters", code="USAGE")

    def param_set(self, name: str, value: int | float | str, *, mav_type: int | None = None) -> Param:
        """Set ``name`` to ``value`` with the type the vehicle reports for it.

        The type comes from a PARAM_VALUE (read first unless ``mav_type`` is given); INT32
        and the other integer types are sent byte-wise. Done only when the echoed PARAM_VALUE
        carries exactly the value sent; an echo of another value is a refusal: GcsError
        "REJECTED" with the vehicle's STATUSTEXT (PARAM_ERROR's code when it sends one).
        """
        self._check_param_name(name)
        if mav_type is None:
            mav_type = self.param_get(name).mav_type
        wanted = _parse_param_value(value, mav_type, name)
        wire = encode_param(wanted, mav_type)
        expect = decode_param(wire, mav_type)
        texts: list[str] = []
        msg_set = M.MAVLink_param_set_message(self.sysid, self.compid, name.encode("ascii"),
                                              wire, mav_type)
        with self.subscribe("PARAM_VALUE", "STATUSTEXT", "PARAM_ERROR") as sub:
            for t, msg in self._replies(sub, msg_set, PARAM_RETRIES, PARAM_RESEND_S, texts):
                if self._param_name(msg) != name:
                    continue
                if msg.get_type() == "PARAM_ERROR":
                    code = _enum_name("MAV_PARAM_ERROR", msg.error, "MAV_PARAM_ERROR_")
                    reason = self._collect_reason(sub, texts, t)
                    raise self._error(reason or f"{name}: {code}", code)
                p = self._param_from(msg)
                if p.mav_type == mav_type and _same_value(p.value, expect):
                    return p
                reason = self._collect_reason(sub, texts, t)
                raise self._error(reason or f"{name} stayed {p.value} ({p.type_name})", "REJECTED")
        raise self._error(f"no PARAM_VALUE echo for {name} after {PARAM_RETRIES + 1} "
                          "PARAM_SET", "TIMEOUT")

    # -- missions ----------------------------------------------------------------------------
    def _mission_error(self, ack, sub, texts, t) -> GcsError:
        code = mission_result_name(ack.type)
        reason = self._collect_reason(sub, texts, t)
        return self._error(f"{code}" + (f": {reason}" if reason else ""), code)

    def mission_upload(self, items: Sequence[MissionItem],
                       progress: Callable[[int, int], None] | None = None) -> None:
        """Upload ``items`` (seq 0 = first item) with the mission protocol.

        MISSION_COUNT (resent after 1.5 s, up to 5 times, while no request came); each
        MISSION_REQUEST_INT / MISSION_REQUEST(seq) is answered with MISSION_ITEM_INT(seq);
        the vehicle re-requests lost items (250 ms); after 1.5 s of silence the last item is
        sent again (the vehicle repeats its final ACK if only that was lost), 5 times at
        most. MISSION_ACK ACCEPTED ends it; any other result → GcsError(result name, reason
        = STATUSTEXT). ``progress(items_sent, count)`` as items go out.
        """
        n = len(items)
        for i, it in enumerate(items):
            if it.seq != i:
                raise GcsError(f"mission item {i} has seq {it.seq}", code="USAGE")
        texts: list[str] = []
        msgs = [it.to_message(self.sysid, self.compid) for it in items]
        count_msg = M.MAVLink_mission_count_message(self.sysid, self.compid, n,
                                                    M.MAV_MISSION_TYPE_MISSION)
        with self.subscribe("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK",
                            "STATUSTEXT") as sub:
            self.send(count_msg)
            retries = 0
            last_sent: int | None = None
            highest = 0
            deadline = time.monotonic() + MISSION_TIMEOUT_S
            while True:
                item = sub.get(deadline)
                if item is None:
                    if retries >= MISSION_RETRIES:
                        where = ("MISSION_COUNT" if last_sent is None
                                 else f"item {last_sent}")
                        raise self._error(f"mission upload timed out after {where} "
                                          f"({retries} retries)", "TIMEOUT")
                    retries += 1
                    self.send(count_msg if last_sent is None else msgs[last_sent])
                    deadline = time.monotonic() + MISSION_TIMEOUT_S
                    continue
                t, msg = item
                kind = msg.get_type()
                if kind == "STATUSTEXT":
                    texts.append(_statustext_text(msg))
                    continue
                if not self._for_us(msg, self.source_system) or \
                        getattr(msg, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
                    continue
                if kind == "MISSION_ACK":
                    if msg.type != M.MAV_MISSION_ACCEPTED:
                        raise self._mission_error(msg, sub, texts, t)
                    if n and highest < n:
                        # ACCEPTED before every item was requested: not our upload's end
                        # (a stale ACK of an earlier transfer); keep going.
                        continue
                    if progress is not None:
                        progress(n, n)
                    return
                seq = int(msg.seq)
                if not 0 <= seq < n:
                    raise self._error(f"vehicle requested item {seq} of a {n}-item mission",
                                      "INVALID_SEQUENCE")
                self.send(msgs[seq])
                last_sent = seq
                retries = 0
                if seq + 1 > highest:
                    highest = seq + 1
                    if progress is not None:
                        progress(highest, n)
                deadline = time.monotonic() + MISSION_TIMEOUT_S

    def mission_clear(self) -> None:
        """MISSION_CLEAR_ALL, waiting for MISSION_ACK (1.5 s, 5 retries)."""
        texts: list[str] = []
        msg_clear = M.MAVLink_mission_clear_all_message(self.sysid, self.compid,
                                                        M.MAV_MISSION_TYPE_MISSION)
        with self.subscribe("MISSION_ACK", "STATUSTEXT") as sub:
            for t, msg in self._replies(sub, msg_clear, MISSION_RETRIES, MISSION_TIMEOUT_S, texts):
                if not self._for_us(msg, self.source_system):
                    continue
                if msg.type == M.MAV_MISSION_ACCEPTED:
                    return
                raise self._mission_error(msg, sub, texts, t)
        raise self._error("no MISSION_ACK for MISSION_CLEAR_ALL", "TIMEOUT")

    def mission_download(self, progress: Callable[[int, int], None] | None = None) -> list[MissionItem]:
        """The vehicle's mission: MISSION_REQUEST_LIST → COUNT, MISSION_REQUEST_INT per item
        (re-requested after 250 ms, 5 times), then MISSION_ACK ACCEPTED to the vehicle."""
        texts: list[str] = []
        with self.subscribe("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK",
                            "STATUSTEXT") as sub:
            def wait_for(kind: str, resend, timeout_s: float, what: str, seq=None):
                for t, msg in self._replies(sub, resend, MISSION_RETRIES, timeout_s, texts):
                    if not self._for_us(msg, self.source_system) or \
                            getattr(msg, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
                        continue
                    k = msg.get_type()
                    if k == "MISSION_ACK":
                        raise self._mission_error(msg, sub, texts, t)
                    if k == kind and (seq is None or int(msg.seq) == seq):
                        return msg
                raise self._error(f"mission download timed out waiting for {what}", "TIMEOUT")

            count_msg = wait_for("MISSION_COUNT", M.MAVLink_mission_request_list_message(
                self.sysid, self.compid, M.MAV_MISSION_TYPE_MISSION), MISSION_TIMEOUT_S,
                "MISSION_COUNT")
            n = int(count_msg.count)
            items = []
            for seq in range(n):
                msg = wait_for("MISSION_ITEM_INT", M.MAVLink_mission_request_int_message(
                    self.sysid, self.compid, seq, M.MAV_MISSION_TYPE_MISSION),
                    MISSION_ITEM_TIMEOUT_S, f"item {seq}", seq=seq)
                items.append(MissionItem.from_message(msg))
                if progress is not None:
                    progress(seq + 1, n)
            self.send(M.MAVLink_mission_ack_message(self.sysid, self.compid,
                                                    M.MAV_MISSION_ACCEPTED,
                                                    M.MAV_MISSION_TYPE_MISSION))
        return items


def _same_value(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return struct.pack("<f", a) == struct.pack("<f", b)
    return a == b


def _parse_param_value(value, mav_type: int, name: str):
    """``value`` (number or text from the command line) as the Python value of ``mav_type``."""
    is_int = _PARAM_FORMATS.get(mav_type, ("", False))[1]
    if isinstance(value, str):
        text = value.strip()
        try:
            if is_int:
                f = float(text)
                if not f.is_integer():
                    raise ValueError
                return int(f)
            return float(text)
        except ValueError:
            kind = "an integer" if is_int else "a number"
            raise GcsError(f"{name} is {param_type_name(mav_type)}: {value!r} is not {kind}",
                           code="USAGE") from None
    if is_int:
        if isinstance(value, float):
            if not value.is_integer():
                raise GcsError(f"{name} is {param_type_name(mav_type)}: {value!r} is not an "
                               "integer", code="USAGE")
            return int(value)
        return int(value)
    return float(value)
