"""The MAVLink parameter micro-service (mavlink_autopilot.md, "Parameters"; DESIGN.md §7).

Pure: no sockets, no clock. The caller feeds received messages to ``ParamService.handle(msg,
t_s)`` and calls ``ParamService.tick(t_s)`` from its loop; both return the pymavlink messages
to send (``MAVLink_message`` objects of the MAVLink 2 ``common`` dialect). ``pack`` turns
them into bytes with a given pymavlink ``MAVLink`` instance (which owns system id, component
id and sequence numbers).

The table
---------
``ParamTable`` is a fixed, ordered list of ``ParamSpec`` (the protocol requires the set and
the index of each parameter never to change while the vehicle runs). Values start at their
defaults; ``set`` validates (unknown name, wrong Python type, NaN/Inf, out of range, a cross
check such as Routh–Hurwitz) and raises ``ParamError(reason)`` without changing anything.
REAL32 values are stored rounded to float32, so what ``get`` returns is exactly what goes on
the wire and what a client reads back (MAVSDK counts a set as done only when the echoed value
is *equal* to the one it sent, and of the same type).

Encoding (PX4 identity, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
-------------------------------------------------------------------------
``param_value`` is a float32 field. A REAL32 travels as itself. An INT32 travels *byte-wise*:
its four little-endian bytes reinterpreted as a float32 (21196 → 2.97e-41, a denormal; −1 →
a NaN bit pattern), never cast. This is what MAVSDK does for any autopilot but ArduPilot and
what PX4 and QGroundControl do; pymavlink has no support, so ``encode_int32`` /
``decode_int32`` do it. Caveat: pymavlink carries ``param_value`` as a Python float (a C
double), and CPython < 3.14 quietens *signalling* NaN bit patterns on the float32 → double →
float32 trip (it sets bit 22). Integers whose bytes are a signalling NaN
(2139095041..2143289343 and −8388607..−4194305) would therefore be corrupted in transit;
``encode_int32`` refuses them (ParamError) and ``ParamSpec`` refuses INT32 ranges that
contain them. Tandem's integers are all small, so this costs nothing.

The service
-----------
* Addressing: a request is ours when ``target_system`` equals our system id (exactly, as in
  PX4 — broadcast system 0 is not honoured, so a PARAM_SET sent "to everyone" cannot give a
  whole formation the same MAV_SYS_ID) and ``target_component`` is ours or 0 (MAV_COMP_ID_ALL,
  which QGroundControl uses). Anything else is ignored (no reply).
* PARAM_REQUEST_LIST starts (or restarts, like PX4) a paced stream of every parameter in
  index order, each PARAM_VALUE carrying its ``param_index`` and ``param_count``. Sent by
  ``tick``, never by ``handle``.
* Pacing (decision): the k-th parameter of a stream is due at ``t_list + k·interval_s``;
  each ``tick`` sends the due ones, at most ``max_per_tick``; a late loop does not catch up
  in a burst (the schedule slides). Defaults: 20 ms (50 PARAM_VALUE/s ≈ 1.9 kB/s on
  MAVLink 2, about a third of a 57600-baud radio — the spec asks for 30–50 % of the link at
  most) and 4 per tick; a table of 20 takes 0.4 s. MAVSDK restarts its 0.5 s get-all timeout
  at every PARAM_VALUE, QGroundControl and MAVProxy wait longer, so all tolerate this, and
  each of them re-requests any missed index with PARAM_REQUEST_READ.
* PARAM_REQUEST_READ: ``param_index ≥ 0`` reads by index (the name is ignored), −1 by name.
  Answered at once with one PARAM_VALUE (real index and count). Unknown: no PARAM_VALUE, but
  a STATUSTEXT (INFO) worded as PX4's, "[pm] unknown param: NAME" / "[pm] unknown param ID:
  N" — the spec has no error reply for this (PARAM_ERROR is still work in progress).
* PARAM_SET: always answered with PARAM_VALUE carrying the parameter's value after the
  attempt — the new one, or the unchanged old one when refused — plus, when refused, a
  STATUSTEXT (WARNING) giving the reason. Refused: a ``param_type`` other than the
  parameter's (MAVSDK then reports WrongType at once, because the echo's type differs), a
  REAL32 NaN/Inf, a value out of range or failing the table's cross check. A set of an
  unknown name cannot be echoed (there is no value to send): STATUSTEXT only, as PX4 does.
  Retries are harmless: the same set again yields the same PARAM_VALUE and fires no change
  callback. With ``param_error=True`` a refusal also sends PARAM_ERROR (id 345, WIP in
  common.xml) to the requester, which recent MAVSDK turns into DoesNotExist /
  ValueOutOfRange instead of retrying until its timeout; off by default.
* A value changed by anything else (``table.set`` from onboard code) is broadcast as a
  PARAM_VALUE at the next ``tick``, as the spec asks ("whenever a parameter ... changes").
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
import struct
from typing import Callable, Iterable, Sequence

from pymavlink.dialects.v20 import common as mavlink2

__all__ = [
    "ParamError", "ParamSpec", "ParamTable", "ParamService",
    "INT32", "REAL32", "MAV_PARAM_TYPE", "PARAM_ID_LEN", "STATUSTEXT_LEN",
    "float32", "encode_int32", "decode_int32", "encode_value", "decode_value",
    "pack", "tandem_param_specs", "tandem_parameters",
]

INT32 = "INT32"
REAL32 = "REAL32"
MAV_PARAM_TYPE = {INT32: mavlink2.MAV_PARAM_TYPE_INT32, REAL32: mavlink2.MAV_PARAM_TYPE_REAL32}
_TYPE_NAME = {v: k for k, v in MAV_PARAM_TYPE.items()}
PARAM_ID_LEN = 16            # char[16] param_id, no terminator when exactly 16 long
STATUSTEXT_LEN = 50          # char[50] STATUSTEXT.text
MAV_COMP_ID_ALL = 0
INT32_MIN, INT32_MAX = -(2 ** 31), 2 ** 31 - 1
_NAME_RE = re.compile(r"[A-Za-z0-9_]{1,16}\Z")

# Integers whose little-endian bytes form a float32 signalling NaN; see the module docstring.
_SNAN_RANGES = ((0x7F800001, 0x7FBFFFFF), (0xFF800001 - 2 ** 32, 0xFFBFFFFF - 2 ** 32))


class ParamError(ValueError):
    """A refused parameter operation; ``reason`` says why in words fit for a STATUSTEXT.

    ``error`` is the matching MAV_PARAM_ERROR code (1 does not exist, 2 out of range /
    invalid value; 7 type mismatch is not in pymavlink's enum yet but MAVSDK maps it).
    """

    def __init__(self, reason: str, error: int = mavlink2.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE):
        super().__init__(reason)
        self.reason = reason
        self.error = error


_ERR_DOES_NOT_EXIST = mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST
_ERR_RANGE = mavlink2.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
_ERR_TYPE_MISMATCH = 7       # MAV_PARAM_ERROR_TYPE_MISMATCH (newer common.xml; MAVSDK maps it)


# --------------------------------------------------------------------------------------
# Encoding

def float32(x: float) -> float:
    """``x`` rounded to the nearest float32 (returned as a Python float); ParamError if it
    does not fit (|x| > 3.4e38)."""
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        raise ParamError(f"{x!r} does not fit a float32", _ERR_RANGE) from None


def _is_snan_int(i: int) -> bool:
    return any(lo <= i <= hi for lo, hi in _SNAN_RANGES)


def encode_int32(i: int) -> float:
    """Byte-wise: the float32 whose four bytes are those of the int32 ``i``."""
    if isinstance(i, bool) or not isinstance(i, numbers.Integral):
        raise ParamError(f"{i!r} is not an integer", _ERR_RANGE)
    i = int(i)
    if not INT32_MIN <= i <= INT32_MAX:
        raise ParamError(f"{i} does not fit an int32", _ERR_RANGE)
    if _is_snan_int(i):
        raise ParamError(f"{i} is a float32 signalling-NaN bit pattern, which does not "
                         "survive pymavlink's float field", _ERR_RANGE)
    return struct.unpack("<f", struct.pack("<i", i))[0]


def decode_int32(f: float) -> int:
    """Inverse of ``encode_int32``: the int32 whose bytes are those of the float32 ``f``."""
    return struct.unpack("<i", struct.pack("<f", f))[0]


def encode_value(param_type: str, value: int | float) -> float:
    """The ``param_value`` field for a value of ``param_type`` ("INT32" or "REAL32")."""
    if param_type == INT32:
        return encode_int32(value)
    if param_type == REAL32:
        return float32(value)
    raise ParamError(f"unsupported parameter type {param_type!r}")


def decode_value(param_type: str, wire: float) -> int | float:
    """The value carried by a ``param_value`` field of ``param_type``."""
    if param_type == INT32:
        return decode_int32(wire)
    if param_type == REAL32:
        return float32(wire)
    raise ParamError(f"unsupported parameter type {param_type!r}")


# --------------------------------------------------------------------------------------
# The table

@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (≤ 16 of A–Z a–z 0–9 _), type "INT32" or "REAL32", default, min,
    max (inclusive), units and a one-line description. REAL32 numbers are stored as float32."""

    name: str
    type: str
    default: int | float
    min: int | float
    max: int | float
    units: str = ""
    description: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise ParamError(f"parameter name {self.name!r} must be 1..{PARAM_ID_LEN} "
                             "characters of A-Z, a-z, 0-9, _")
        if self.type not in MAV_PARAM_TYPE:
            raise ParamError(f"{self.name}: type must be INT32 or REAL32, not {self.type!r}")
        fields = {}
        for field in ("default", "min", "max"):
            v = getattr(self, field)
            try:
                fields[field] = self._coerce(v)
            except ParamError as e:
                raise ParamError(f"{self.name}: {field}: {e.reason}") from None
        for field, v in fields.items():
            object.__setattr__(self, field, v)
        if not self.min <= self.max:
            raise ParamError(f"{self.name}: min {self.min} > max {self.max}")
        if not self.min <= self.default <= self.max:
            raise ParamError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")
        if self.type == INT32:
            for lo, hi in _SNAN_RANGES:
                if self.min <= hi and lo <= self.max:
                    raise ParamError(f"{self.name}: range [{self.min}, {self.max}] contains "
                                     "float32 signalling-NaN bit patterns (not sendable)")

    @property
    def mav_type(self) -> int:
        """MAV_PARAM_TYPE of this parameter."""
        return MAV_PARAM_TYPE[self.type]

    def _coerce(self, value) -> int | float:
        """``value`` as stored (int, or float32-rounded float) or ParamError; no range check."""
        if isinstance(value, bool) or isinstance(value, (str, bytes)):
            raise ParamError(f"{value!r} is not a number", _ERR_RANGE)
        if self.type == INT32:
            if not isinstance(value, numbers.Integral):
                raise ParamError(f"{value!r} is not an integer (INT32)", _ERR_RANGE)
            value = int(value)
            if not INT32_MIN <= value <= INT32_MAX:
                raise ParamError(f"{value} does not fit an int32", _ERR_RANGE)
            return value
        if not isinstance(value, numbers.Real):
            raise ParamError(f"{value!r} is not a number", _ERR_RANGE)
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(f"{value} is not a finite number", _ERR_RANGE)
        return float32(value)

    def validate(self, value) -> int | float:
        """The value as it would be stored, or ParamError (type, NaN/Inf, range)."""
        v = self._coerce(value)
        if not self.min <= v <= self.max:
            units = f" {self.units}" if self.units else ""
            raise ParamError(f"{self.name}={_fmt(v)} out of range "
                             f"[{_fmt(self.min)}, {_fmt(self.max)}]{units}", _ERR_RANGE)
        if self.type == INT32 and _is_snan_int(v):       # unreachable after __post_init__
            raise ParamError(f"{self.name}={v} not sendable byte-wise", _ERR_RANGE)
        return v


def _fmt(v: int | float) -> str:
    return str(v) if isinstance(v, int) else f"{v:.7g}"


ChangeCallback = Callable[[str, "int | float", "int | float"], None]
CrossCheck = Callable[["ParamTable", str, "int | float"], "str | None"]


class ParamTable:
    """Fixed, ordered parameters with validated values, starting at the defaults.

    ``check(table, name, value) -> reason | None`` is an optional cross check run after the
    parameter's own validation (e.g. k_iz < k_pz·k_vz); a reason refuses the set.
    Change callbacks ``cb(name, old, new)`` run after a value actually changed.
    """

    def __init__(self, specs: Iterable[ParamSpec], check: CrossCheck | None = None):
        self._specs: tuple[ParamSpec, ...] = tuple(specs)
        if not self._specs:
            raise ParamError("a parameter table needs at least one parameter")
        if len(self._specs) > 0xFFFF:
            raise ParamError("more parameters than param_count (uint16) can count")
        self._index: dict[str, int] = {}
        for i, spec in enumerate(self._specs):
            if not isinstance(spec, ParamSpec):
                raise ParamError(f"entry {i} is not a ParamSpec: {spec!r}")
            if spec.name in self._index:
                raise ParamError(f"duplicate parameter name {spec.name}")
            self._index[spec.name] = i
        self._checks: list[CrossCheck] = [check] if check is not None else []
        self._values: list[int | float] = [s.default for s in self._specs]
        self._callbacks: list[ChangeCallback] = []

    # -- lookup
    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    @property
    def specs(self) -> tuple[ParamSpec, ...]:
        return self._specs

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self._specs)

    def index_of(self, name: str) -> int:
        """Index of ``name``; ParamError (does not exist) if unknown."""
        try:
            return self._index[name]
        except (KeyError, TypeError):
            raise ParamError(f"unknown param: {name}", _ERR_DOES_NOT_EXIST) from None

    def spec(self, key: str | int) -> ParamSpec:
        """Spec by name or by index; ParamError if unknown."""
        return self._specs[self._resolve(key)]

    def _resolve(self, key: str | int) -> int:
        if isinstance(key, str):
            return self.index_of(key)
        if isinstance(key, numbers.Integral) and not isinstance(key, bool) and 0 <= key < len(self._specs):
            return int(key)
        raise ParamError(f"unknown param ID: {key}", _ERR_DOES_NOT_EXIST)

    def get(self, key: str | int) -> int | float:
        """Current value by name or index."""
        return self._values[self._resolve(key)]

    def values(self) -> dict[str, int | float]:
        """Name → value, in table order."""
        return {s.name: v for s, v in zip(self._specs, self._values)}

    # -- change
    def validate(self, key: str | int, value) -> int | float:
        """The value ``set`` would store, or ParamError; changes nothing."""
        i = self._resolve(key)
        spec = self._specs[i]
        v = spec.validate(value)
        for check in self._checks:
            reason = check(self, spec.name, v)
            if reason:
                raise ParamError(f"{spec.name}={_fmt(v)}: {reason}", _ERR_RANGE)
        return v

    def add_check(self, check: CrossCheck) -> None:
        """Another cross check, run after those before it (e.g. one that knows the flight state)."""
        self._checks.append(check)

    def set(self, key: str | int, value) -> int | float:
        """Validate and store; returns the stored value (float32-rounded for REAL32).

        Raises ParamError(reason) and changes nothing when refused. Setting the current
        value again is accepted and fires no callback.
        """
        i = self._resolve(key)
        v = self.validate(i, value)
        old = self._values[i]
        if v != old or type(v) is not type(old):
            self._values[i] = v
            for cb in tuple(self._callbacks):
                cb(self._specs[i].name, old, v)
        return v

    def reset(self) -> None:
        """Every value back to its default (callbacks fire for those that change)."""
        for i, spec in enumerate(self._specs):
            old = self._values[i]
            if old != spec.default:
                self._values[i] = spec.default
                for cb in tuple(self._callbacks):
                    cb(spec.name, old, spec.default)

    def on_change(self, callback: ChangeCallback) -> Callable[[], None]:
        """Register ``callback(name, old, new)``; returns a function that unregisters it."""
        self._callbacks.append(callback)

        def remove() -> None:
            if callback in self._callbacks:
                self._callbacks.remove(callback)
        return remove


# --------------------------------------------------------------------------------------
# The service

def _param_id(raw) -> str:
    """param_id of a message as a str (pymavlink gives str when parsed, bytes when built)."""
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).split(b"\0", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\0", 1)[0][:PARAM_ID_LEN]


def _statustext(severity: int, text: str) -> mavlink2.MAVLink_statustext_message:
    data = text.encode("ascii", errors="replace")[:STATUSTEXT_LEN]
    return mavlink2.MAVLink_statustext_message(severity, data)


class ParamService:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET responder over a ParamTable.

    ``handle(msg, t_s)`` and ``tick(t_s)`` return lists of pymavlink messages to send;
    ``t_s`` is the caller's monotonic clock in seconds. See the module docstring for the
    addressing, pacing and refusal rules.
    """

    def __init__(self, table: ParamTable, sysid: int, compid: int = 1, *,
                 interval_s: float = 0.02, max_per_tick: int = 4, param_error: bool = False):
        if not (isinstance(sysid, int) and 1 <= sysid <= 255):
            raise ValueError(f"sysid must be 1..255, got {sysid!r}")
        if not (isinstance(compid, int) and 1 <= compid <= 255):
            raise ValueError(f"compid must be 1..255, got {compid!r}")
        if not (math.isfinite(interval_s) and interval_s >= 0.0):
            raise ValueError(f"interval_s must be finite and >= 0, got {interval_s!r}")
        if not (isinstance(max_per_tick, int) and max_per_tick >= 1):
            raise ValueError(f"max_per_tick must be an int >= 1, got {max_per_tick!r}")
        self.table = table
        self.sysid = sysid
        self.compid = compid
        self.interval_s = float(interval_s)
        self.max_per_tick = max_per_tick
        self.param_error = param_error
        self._stream_next: int | None = None    # next index of the list stream, None: idle
        self._stream_t0 = 0.0                   # the k-th parameter is due at t0 + k·interval
        self._changed: list[int] = []           # changed by others, to broadcast at next tick
        self._own_set = False
        table.on_change(self._on_table_change)

    # -- state
    @property
    def streaming(self) -> bool:
        """True while a PARAM_REQUEST_LIST stream is still being sent."""
        return self._stream_next is not None

    def value_message(self, key: str | int) -> mavlink2.MAVLink_param_value_message:
        """PARAM_VALUE for one parameter (by name or index) with its index and the count."""
        i = self.table._resolve(key)
        spec = self.table.specs[i]
        return mavlink2.MAVLink_param_value_message(
            spec.name.encode("ascii"), encode_value(spec.type, self.table.get(i)),
            spec.mav_type, len(self.table), i)

    def is_for_us(self, msg) -> bool:
        """Addressed to our system and to our component or to all components."""
        return (getattr(msg, "target_system", None) == self.sysid
                and getattr(msg, "target_component", None) in (self.compid, MAV_COMP_ID_ALL))

    # -- input
    def handle(self, msg, t_s: float) -> list:
        """Messages to send in answer to ``msg`` (empty for anything not ours)."""
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return []
        if not self.is_for_us(msg):
            return []
        if kind == "PARAM_REQUEST_LIST":
            self._stream_next = 0
            self._stream_t0 = float(t_s)
            return []
        if kind == "PARAM_REQUEST_READ":
            return self._read(msg)
        return self._set(msg)

    def _read(self, msg) -> list:
        if msg.param_index >= 0:
            if msg.param_index < len(self.table):
                return [self.value_message(int(msg.param_index))]
            return self._refusal(msg, f"[pm] unknown param ID: {msg.param_index}",
                                 mavlink2.MAV_SEVERITY_INFO, _ERR_DOES_NOT_EXIST)
        name = _param_id(msg.param_id)
        if name in self.table:
            return [self.value_message(name)]
        return self._refusal(msg, f"[pm] unknown param: {name}",
                             mavlink2.MAV_SEVERITY_INFO, _ERR_DOES_NOT_EXIST, name=name)

    def _set(self, msg) -> list:
        name = _param_id(msg.param_id)
        if name not in self.table:
            return self._refusal(msg, f"[pm] unknown param: {name}",
                                 mavlink2.MAV_SEVERITY_INFO, _ERR_DOES_NOT_EXIST, name=name)
        spec = self.table.spec(name)
        if msg.param_type != spec.mav_type:
            sent = _TYPE_NAME.get(msg.param_type, f"type {msg.param_type}")
            reason = f"{name}: sent as {sent}, is {spec.type}"
            return [self.value_message(name)] + self._refusal(
                msg, reason, mavlink2.MAV_SEVERITY_WARNING, _ERR_TYPE_MISMATCH, name=name)
        try:
            value = decode_value(spec.type, msg.param_value)
            self._own_set = True
            try:
                self.table.set(name, value)
            finally:
                self._own_set = False
        except ParamError as e:
            reason = e.reason if e.reason.startswith(name) else f"{name}: {e.reason}"
            return [self.value_message(name)] + self._refusal(
                msg, reason, mavlink2.MAV_SEVERITY_WARNING, e.error, name=name)
        return [self.value_message(name)]

    def _refusal(self, msg, text: str, severity: int, error: int, name: str = "") -> list:
        out = [_statustext(severity, text)]
        if self.param_error:
            index = -1 if name else int(msg.param_index)
            out.append(mavlink2.MAVLink_param_error_message(
                msg.get_srcSystem(), msg.get_srcComponent(), name.encode("ascii", "replace"),
                index, error))
        return out

    def _on_table_change(self, name: str, old, new) -> None:
        if not self._own_set:
            i = self.table.index_of(name)
            if i not in self._changed:
                self._changed.append(i)

    # -- output
    def tick(self, t_s: float) -> list:
        """Due messages: PARAM_VALUE for values changed by others, then the paced stream."""
        out = [self.value_message(i) for i in self._changed]
        self._changed.clear()
        if self._stream_next is None:
            return out
        n = len(self.table)
        k = self._stream_next
        sent = 0
        while k < n and sent < self.max_per_tick and t_s >= self._stream_t0 + k * self.interval_s - 1e-9:
            out.append(self.value_message(k))
            k += 1
            sent += 1
        if k < n and t_s >= self._stream_t0 + k * self.interval_s:
            # capped while behind: slide the schedule instead of bursting later
            self._stream_t0 = t_s + self.interval_s - k * self.interval_s
        self._stream_next = k if k < n else None
        return out


def pack(msgs: Sequence | object, mav) -> bytes:
    """Wire bytes of one message or a list of them, packed by pymavlink ``MAVLink`` ``mav``
    (its srcSystem/srcComponent, sequence numbers and protocol version are used)."""
    if not isinstance(msgs, (list, tuple)):
        msgs = [msgs]
    return b"".join(m.pack(mav) for m in msgs)


# --------------------------------------------------------------------------------------
# Tandem's table

# The laws TDM_CTRL chooses among, in a fixed order (the index is the contract): those that fly
# a position reference. The attitude-only laws (hinf-quat-attitude, hinf-euler-attitude, pd2)
# cannot hold a vehicle in place and are not offered.
FLIGHT_CONTROLLERS = ("hinf-quat", "hinf-euler", "ibs-quat", "ibs-euler", "lqr", "ilqr")


def tandem_param_specs(gain_family: str = "path1") -> tuple[ParamSpec, ...]:
    """Tandem's parameters, in their fixed order.

    Gain defaults are read from configs/gains/hinf_quat.toml (``gain_family``, default
    ``path1``) so the file stays the one source of truth; min/max are sanity bounds that
    contain every family in that file (the thesis' k_pz = 112, k_vz = 50), not stability
    bounds — the table's cross check adds Routh–Hurwitz for the z loop.
    ``TDM_PATH`` is an index into ``onboard.guidance.paths.PATHS`` in its insertion order
    (0 path1, 1 path2, 2 path2-printed, 3 attitude, 4 exp-hover, 5 exp-square,
    6 exp-circle, 7 exp-spiral, 8 euler-path1, 9 euler-path2, 10 formation-path1, 11 formation-path2, 12 exp-formation-square, 13 exp-formation-helix, 14 exp-formation-eight). ``TDM_CTRL`` is an index into
    ``FLIGHT_CONTROLLERS``.
    """
    from onboard.control.hinf_quat import load_gains
    from onboard.guidance.paths import PATHS

    g = load_gains(gain_family)
    if not g.has_position_loop:
        raise ParamError(f"gain family {gain_family!r} has no position loop")
    paths = list(PATHS)
    return (
        ParamSpec("MAV_SYS_ID", INT32, 1, 1, 254, "",
                  "MAVLink system id (not 245, MAVSDK's default; 255 is the GCS)"),
        ParamSpec("MIS_TAKEOFF_ALT", REAL32, 1.5, 0.3, 10.0, "m", "take-off altitude above home"),
        ParamSpec("RTL_RETURN_ALT", REAL32, 1.5, 0.3, 10.0, "m", "altitude of the return to home"),
        ParamSpec("MPC_XY_CRUISE", REAL32, 0.5, 0.05, 2.0, "m/s", "speed of moves, missions and returns"),
        ParamSpec("MPC_Z_VEL_MAX_UP", REAL32, 0.4, 0.05, 1.5, "m/s", "climb speed of take-offs"),
        ParamSpec("MPC_LAND_SPEED", REAL32, 0.3, 0.05, 1.0, "m/s", "descent speed of landings"),
        ParamSpec("NAV_ACC_RAD", REAL32, 0.15, 0.02, 2.0, "m", "a waypoint is reached within this"),
        ParamSpec("COM_DISARM_PRFLT", REAL32, 10.0, 1.0, 60.0, "s", "disarm when armed this long without a take-off"),
        ParamSpec("COM_OF_LOSS_T", REAL32, 1.0, 0.1, 5.0, "s", "offboard set-point silence before Hold"),
        ParamSpec("COM_DL_LOSS_T", REAL32, 5.0, -1.0, 300.0, "s",
                  "ground-station heartbeat silence before Hold (wall clock; -1 off)"),
        ParamSpec("TDM_DL_LAND_T", REAL32, 15.0, -1.0, 600.0, "s",
                  "ground-station heartbeat silence before landing (wall clock; -1 off)"),
        ParamSpec("TDM_MOCAP_TO_S", REAL32, 0.25, 0.05, 2.0, "s", "mocap silence before the level descent"),
        ParamSpec("TDM_LINK_TO_S", REAL32, 0.2, 0.05, 2.0, "s", "vehicle-link silence before LINK_LOST"),
        ParamSpec("TDM_PATH", INT32, paths.index("path1"), 0, len(paths) - 1, "",
                  "path: index into PATHS (" + ", ".join(paths) + ")"),
        ParamSpec("TDM_CTRL", INT32, 0, 0, len(FLIGHT_CONTROLLERS) - 1, "",
                  "controller: index into (" + ", ".join(FLIGHT_CONTROLLERS) + "); on the floor, "
                  "or in the air when TDM_CTRL_AIRSW allows and the switch is bumpless"),
        ParamSpec("TDM_CTRL_AIRSW", INT32, 0, 0, 1, "",
                  "1: allow a bumpless controller switch in the air (0: on the floor only)"),
        ParamSpec("TDM_FOL_LEAD", INT32, 0, 0, 254, "",
                  "formation: system id of the vehicle to follow (0: none); AUTO.FOLLOW_TARGET follows it"),
        ParamSpec("TDM_FOL_HEAD", INT32, 0, 0, 254, "",
                  "formation: system id of the formation's head (0: the vehicle followed); a chain follower "
                  "keeps its offset from TDM_FOL_LEAD and takes feed-forward and yaw from the head"),
        ParamSpec("TDM_FOL_D", REAL32, 2.0, 0.0, 20.0, "m", "formation: distance d to the leader"),
        ParamSpec("TDM_FOL_RHO", REAL32, 0.0, -90.0, 90.0, "deg", "formation: incidence angle rho"),
        ParamSpec("TDM_FOL_SIG", REAL32, 0.0, -180.0, 180.0, "deg", "formation: bearing angle sigma"),
        ParamSpec("TDM_FOL_TO_S", REAL32, 1.0, 0.1, 10.0, "s", "formation: leader silence before Hold"),
        ParamSpec("TDM_SEP_MIN", REAL32, 0.8, 0.1, 5.0, "m", "separation guard: minimum distance to any vehicle heard"),
        ParamSpec("HINF_KQ_XY", REAL32, float(g.k_q[0]), 1e-4, 5.0, "N.m", "k_q roll/pitch"),
        ParamSpec("HINF_KQ_Z", REAL32, float(g.k_q[2]), 1e-4, 5.0, "N.m", "k_q yaw"),
        ParamSpec("HINF_KW_XY", REAL32, float(g.k_omega[0]), 1e-5, 1.0, "N.m.s/rad", "k_omega roll/pitch"),
        ParamSpec("HINF_KW_Z", REAL32, float(g.k_omega[2]), 1e-5, 1.0, "N.m.s/rad", "k_omega yaw"),
        ParamSpec("HINF_KP_XY", REAL32, float(g.k_p[0]), 0.01, 100.0, "1/s^2", "k_p x/y"),
        ParamSpec("HINF_KV_XY", REAL32, float(g.k_v[0]), 0.01, 50.0, "1/s", "k_v x/y"),
        ParamSpec("HINF_KP_Z", REAL32, float(g.k_p[2]), 0.01, 500.0, "1/s^2", "k_p z"),
        ParamSpec("HINF_KV_Z", REAL32, float(g.k_v[2]), 0.01, 200.0, "1/s", "k_v z"),
        ParamSpec("HINF_KI_Z", REAL32, float(g.k_iz), 0.0, 1000.0, "1/s^3",
                  "k_iz z integral (must be < k_pz k_vz)"),
        ParamSpec("HINF_TILT_MAX", REAL32, math.degrees(g.max_tilt_rad), 5.0, 60.0, "deg",
                  "largest commanded tilt"),
        # team safety (docs/mavlink.md "Failsafes"), after the others: the indices above stay
        ParamSpec("NAV_DLL_ACT", INT32, 0, 0, 3, "",
                  "ground-station heartbeat loss: 0 off (PX4's default), 1 Hold after COM_DL_LOSS_T then land "
                  "after TDM_DL_LAND_T, 2 Return, 3 Land (at COM_DL_LOSS_T); every vehicle, followers included"),
        ParamSpec("TDM_FOL_MIN_ALT", REAL32, 0.5, 0.0, 10.0, "m",
                  "floor of references from another vehicle or a GCS (follow, offboard, mission, hold) above "
                  "home once flown above it, except in a landing (0: none)"),
        ParamSpec("TDM_FOL_LDG_ACT", INT32, 0, 0, 2, "",
                  "follower, leader landing/landed/disarmed/failsafe: 0 hold at a safe altitude, 1 land, "
                  "2 follow a commanded landing down to a stop (motors off)"),
        ParamSpec("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "s",
                  "on the floor in follow/offboard/mission/hold with the reference at the floor: motors "
                  "stopped after this (-1 never)"),
        # appended, not inserted: a parameter's index is what PARAM_VALUE counts
        ParamSpec("TDM_CMD_MODE", INT32, 0, 0, 1, "",
                  "command mode: 0 thrust-torque (CONTROL_THRUST_TORQUE), 1 attitude (CONTROL_LL to the "
                  "LLP's attitude controller); on the floor, or in the air when TDM_CTRL_AIRSW allows and "
                  "the switch is bumpless"),
    )


def _tandem_check(table: ParamTable, name: str, value) -> str | None:
    if name in ("COM_DL_LOSS_T", "TDM_DL_LAND_T"):
        t = {k: table.get(k) for k in ("COM_DL_LOSS_T", "TDM_DL_LAND_T")}
        t[name] = value
        if t["COM_DL_LOSS_T"] >= 0 and t["TDM_DL_LAND_T"] >= 0 and t["TDM_DL_LAND_T"] <= t["COM_DL_LOSS_T"]:
            return "need TDM_DL_LAND_T > COM_DL_LOSS_T"
    if name in ("TDM_FOL_LEAD", "TDM_FOL_HEAD") and value != 0 and value == table.get("MAV_SYS_ID"):
        return "a vehicle cannot follow itself"
    if name == "MAV_SYS_ID" and value == 245:
        return "245 is MAVSDK's own default system id"
    if name in ("HINF_KP_Z", "HINF_KV_Z", "HINF_KI_Z"):
        z = {k: table.get(k) for k in ("HINF_KP_Z", "HINF_KV_Z", "HINF_KI_Z")}
        z[name] = value
        if not z["HINF_KI_Z"] < z["HINF_KP_Z"] * z["HINF_KV_Z"]:
            return f"need KI_Z<KP_Z*KV_Z={z['HINF_KP_Z'] * z['HINF_KV_Z']:.4g}"
    return None


def set_from_text(table: ParamTable, items) -> None:
    """`--param NAME=VALUE` overrides (onboard, sim_vehicle run, onboard replay): each checked as
    a PARAM_SET is; ValueError with the item and the reason."""
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in table:
            raise ValueError(f"--param {item!r}: expected NAME=VALUE with a known NAME")
        try:
            table.set(name, float(text) if table.spec(name).type == "REAL32" else int(text))
        except (ValueError, ParamError) as exc:
            raise ValueError(f"--param {item!r}: {exc}") from None


def tandem_parameters(gain_family: str = "path1") -> ParamTable:
    """Tandem's default ParamTable (``tandem_param_specs``) with its cross checks."""
    return ParamTable(tandem_param_specs(gain_family), check=_tandem_check)
