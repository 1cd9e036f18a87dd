"""The MAVLink command micro-service (mavlink_autopilot.md, "Commands"; DESIGN.md §7).

Pure: no sockets, no clock. The caller feeds received messages to ``CommandService.handle(msg,
t_s)``; it returns the pymavlink messages to send (``MAVLink_message`` objects of the MAVLink 2
``common`` dialect; ``params.pack`` turns them into bytes). Commands themselves are
implemented by *handlers* registered per MAV_CMD id; this module only does the protocol.

Protocol rules (mavlink.io "Command Protocol", common.xml COMMAND_ACK / MAV_RESULT)
------------------------------------------------------------------------------------
* Addressing: COMMAND_LONG / COMMAND_INT are ours when ``target_system`` equals our system id
  (exactly, as ``params`` does: a command broadcast to system 0 is not honoured, so nothing
  can arm a whole formation at once) and ``target_component`` is ours or 0 (MAV_COMP_ID_ALL).
  Anything else: no reply at all.
* Every command that is ours gets exactly one COMMAND_ACK (``handle`` returns it first),
  addressed to the sender: ``target_system`` / ``target_component`` = ``msg.get_srcSystem()``
  / ``get_srcComponent()``. The ACK is sent by whoever packs it; pack with a MAVLink instance
  whose srcComponent is ``compid`` (1, the autopilot).
* Results: unknown command → MAV_RESULT_UNSUPPORTED (no STATUSTEXT). A handler's refusal —
  DENIED (invalid parameters; retrying the same will not work), TEMPORARILY_REJECTED (busy /
  not now; retrying later should work), FAILED (valid but cannot succeed until something is
  fixed) — adds a STATUSTEXT (severity WARNING) carrying ``CommandResult.reason`` (≤ 50
  characters are sent). IN_PROGRESS carries ``progress`` (0..100, or 255 "unknown" when the
  handler gives None); a long-running handler must later send its own final COMMAND_ACK
  (``ack_message`` builds one) — this service sends exactly one ACK per received command.
  ``progress`` is 0 for every other result (older common.xml calls it result_param1, a
  command-specific reason code; a handler may set ``CommandResult.progress`` for that too).
  ``result_param2`` is ``CommandResult.param2`` (int32, default 0 = "unused/unknown"; the
  spec says a non-zero value must be a command-specific enum documented with the MAV_CMD).
* Retries (decision): MAVSDK resends an unanswered COMMAND_LONG after 0.5 s, up to 3 times,
  incrementing ``confirmation``. A COMMAND_LONG with ``confirmation > 0`` from the same
  sender (system, component), with the same command id and bit-identical parameters, less
  than ``retry_window_s`` (default 1.0 s) after the previous attempt of that command, is a
  retry: it is answered with the previous result (ACK and, for a refusal, the STATUSTEXT
  again, since it may have been lost as well) and the handler is not called again. The
  window is measured from the latest attempt, so MAVSDK's whole 0.5/1.0/1.5 s sequence is
  covered. ``confirmation == 0`` is always a new command. COMMAND_INT has no confirmation
  field, so it cannot be told from a deliberate repeat: it always runs (as in PX4); handlers
  of COMMAND_INT commands must be idempotent on their own (e.g. DO_REPOSITION to the same
  point is).
* Parameters reach a handler as a tuple of 7 floats. COMMAND_LONG: param1..param7. COMMAND_INT:
  param1..param4, x, y, z, where x and y (int32) are converted by frame: global frames
  (MAV_FRAME_GLOBAL*, incl. *_INT, *_RELATIVE_ALT*, *_TERRAIN_ALT*) carry degrees·1e7 →
  degrees; local frames (MAV_FRAME_LOCAL_*, BODY_*, *_OFFSET_NED) carry metres·1e4 → metres;
  any other frame (e.g. MAV_FRAME_MISSION) → float(x) unscaled. INT32_MAX in x or y means
  "unused/default" (common.xml) and becomes NaN. The frame is in ``CommandContext.frame``.
* NaN means "default / unchanged" (mavlink_autopilot.md) and is passed through to handlers,
  which must treat it so. ±Inf is never meaningful for a MAV_CMD parameter: a command with an
  infinite parameter is refused with DENIED and a STATUSTEXT before its handler is called,
  unless the handler was registered with ``allow_inf=True``.
* A handler that raises, or returns something other than a CommandResult with a valid
  MAV_RESULT, yields MAV_RESULT_FAILED and a STATUSTEXT naming the exception; ``handle``
  never raises for any received message.

Built-in handlers
-----------------
MAV_CMD_REQUEST_MESSAGE (512) and MAV_CMD_SET_MESSAGE_INTERVAL (511) delegate to callbacks
given at construction, so the stream scheduler can plug in without knowing the protocol:
``on_request_message(msg_id: int, params: tuple) -> CommandResult`` (param1 = message id;
all 7 params passed on: param2..param6 are message-specific, param7 the response target) and
``on_set_interval(msg_id: int, interval_us: int) -> CommandResult`` (param2: −1 disable, 0
default rate, > 0 interval in µs). The service checks that the message id is an integer
0..16777215 and the interval an integer ≥ −1 (else DENIED with a reason). Without a callback
the command is UNSUPPORTED. A callback that raises → FAILED, like any handler.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink.params import STATUSTEXT_LEN

__all__ = [
    "CommandResult", "CommandContext", "CommandService", "Handler",
    "ack_message", "command_params", "MAV_RESULT_NAMES", "REFUSALS",
]

MAV_COMP_ID_ALL = 0
INT32_MAX = 2 ** 31 - 1
PROGRESS_UNKNOWN = 255
MAX_MSG_ID = 2 ** 24 - 1

MAV_RESULT_NAMES = {k: v.name for k, v in mavlink2.enums["MAV_RESULT"].items()
                    if not v.name.endswith("_ENUM_END")}              # value -> name
REFUSALS = frozenset({mavlink2.MAV_RESULT_DENIED, mavlink2.MAV_RESULT_FAILED,
                      mavlink2.MAV_RESULT_TEMPORARILY_REJECTED})

_GLOBAL_FRAMES = frozenset(
    v for k, v in vars(mavlink2).items()
    if k.startswith("MAV_FRAME_GLOBAL") and isinstance(v, int))
_LOCAL_FRAMES = frozenset(
    v for k, v in vars(mavlink2).items()
    if isinstance(v, int) and (k.startswith("MAV_FRAME_LOCAL") or k.startswith("MAV_FRAME_BODY")))


@dataclasses.dataclass(frozen=True)
class CommandResult:
    """What a handler answers: a MAV_RESULT, a reason (sent as STATUSTEXT with a refusal),
    ``progress`` (IN_PROGRESS percentage 0..100, None = unknown → 255; for other results an
    optional command-specific code, None → 0) and ``param2`` (COMMAND_ACK.result_param2)."""

    result: int
    reason: str = ""
    progress: int | None = None
    param2: int = 0


@dataclasses.dataclass(frozen=True)
class CommandContext:
    """How a command arrived: ``kind`` "COMMAND_LONG" / "COMMAND_INT", the command id, the
    sender, ``frame`` (COMMAND_INT only, else None), ``confirmation`` (COMMAND_LONG only,
    else 0), the caller's time and the received message."""

    kind: str
    command: int
    src_system: int
    src_component: int
    frame: int | None
    confirmation: int
    t_s: float
    msg: object


Handler = Callable[[tuple, CommandContext], CommandResult]


def ack_message(command: int, res: CommandResult, target_system: int,
                target_component: int) -> mavlink2.MAVLink_command_ack_message:
    """COMMAND_ACK for ``command`` with result ``res`` to the given requester."""
    if res.result == mavlink2.MAV_RESULT_IN_PROGRESS:
        progress = PROGRESS_UNKNOWN if res.progress is None else res.progress
    else:
        progress = 0 if res.progress is None else res.progress
    progress = min(max(int(progress), 0), 255)
    param2 = min(max(int(res.param2), -(2 ** 31)), INT32_MAX)
    return mavlink2.MAVLink_command_ack_message(
        int(command), int(res.result), progress, param2, int(target_system), int(target_component))


def _statustext(severity: int, text: str) -> mavlink2.MAVLink_statustext_message:
    return mavlink2.MAVLink_statustext_message(
        severity, text.encode("ascii", errors="replace")[:STATUSTEXT_LEN])


def _xy(value: int, frame: int) -> float:
    if value == INT32_MAX:
        return math.nan
    if frame in _GLOBAL_FRAMES:
        return value / 1e7
    if frame in _LOCAL_FRAMES:
        return value / 1e4
    return float(value)


def command_params(msg) -> tuple:
    """The 7 parameters of a COMMAND_LONG or COMMAND_INT as floats (see module docstring)."""
    if msg.get_type() == "COMMAND_INT":
        return (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                _xy(int(msg.x), int(msg.frame)), _xy(int(msg.y), int(msg.frame)), float(msg.z))
    return tuple(float(getattr(msg, f"param{i}")) for i in range(1, 8))


def _same_params(a: tuple, b: tuple) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


def _cmd_name(command: int) -> str:
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"command {command}"


@dataclasses.dataclass
class _Recent:
    params: tuple
    result: CommandResult
    t_s: float


class CommandService:
    """COMMAND_LONG / COMMAND_INT responder dispatching to registered handlers."""

    def __init__(self, sysid: int, compid: int = 1, *,
                 on_request_message: Callable[[int, tuple], CommandResult] | None = None,
                 on_set_interval: Callable[[int, int], CommandResult] | None = None,
                 retry_window_s: float = 1.0):
        if not (isinstance(sysid, int) and 1 <= sysid <= 255):
            raise ValueError(f"sysid must be 1..255, got {sysid!r}")
        if not (isinstance(compid, int) and 1 <= compid <= 255):
            raise ValueError(f"compid must be 1..255, got {compid!r}")
        if not (math.isfinite(retry_window_s) and retry_window_s >= 0.0):
            raise ValueError(f"retry_window_s must be finite and >= 0, got {retry_window_s!r}")
        self.sysid = sysid
        self.compid = compid
        self.retry_window_s = float(retry_window_s)
        self._handlers: dict[int, tuple[Handler, bool]] = {}
        self._recent: dict[tuple[int, int, int], _Recent] = {}
        self._on_request_message = on_request_message
        self._on_set_interval = on_set_interval
        if on_request_message is not None:
            self.register(mavlink2.MAV_CMD_REQUEST_MESSAGE, self._request_message)
        if on_set_interval is not None:
            self.register(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, self._set_interval)

    # -- registration
    def register(self, command_id: int, handler: Handler, *, allow_inf: bool = False,
                 replace: bool = False) -> None:
        """Handle MAV_CMD ``command_id`` with ``handler(params, ctx) -> CommandResult``.
        ``allow_inf``: let ±Inf parameters through (else DENIED before the call).
        Registering an id twice is a ValueError unless ``replace``."""
        if not (isinstance(command_id, int) and 0 <= command_id <= 65535):
            raise ValueError(f"command_id must be 0..65535, got {command_id!r}")
        if not callable(handler):
            raise ValueError(f"handler for {command_id} is not callable")
        if command_id in self._handlers and not replace:
            raise ValueError(f"{_cmd_name(command_id)} already has a handler")
        self._handlers[command_id] = (handler, bool(allow_inf))

    def supports(self, command_id: int) -> bool:
        return command_id in self._handlers

    def is_for_us(self, msg) -> bool:
        """Addressed to our system and to our component or to all components."""
        return (getattr(msg, "target_system", None) == self.sysid
                and getattr(msg, "target_component", None) in (self.compid, MAV_COMP_ID_ALL))

    # -- input
    def handle(self, msg, t_s: float) -> list:
        """Messages to send in answer to ``msg``: for a command that is ours, one COMMAND_ACK
        (first) and possibly a STATUSTEXT; empty for anything else."""
        kind = msg.get_type()
        if kind not in ("COMMAND_LONG", "COMMAND_INT") or not self.is_for_us(msg):
            return []
        command = int(msg.command)
        src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        params = command_params(msg)
        confirmation = int(msg.confirmation) if kind == "COMMAND_LONG" else 0
        key = (src[0], src[1], command)
        t_s = float(t_s)

        prev = self._recent.get(key)
        if (prev is not None and kind == "COMMAND_LONG" and confirmation > 0
                and 0.0 <= t_s - prev.t_s < self.retry_window_s
                and _same_params(prev.params, params)):
            prev.t_s = t_s                      # the window slides with each retry
            return self._answer(command, prev.result, src)

        ctx = CommandContext(kind, command, src[0], src[1],
                             int(msg.frame) if kind == "COMMAND_INT" else None,
                             confirmation, t_s, msg)
        res = self._run(command, params, ctx)
        self._expire(t_s)
        self._recent[key] = _Recent(params, res, t_s)
        return self._answer(command, res, src)

    def _run(self, command: int, params: tuple, ctx: CommandContext) -> CommandResult:
        entry = self._handlers.get(command)
        if entry is None:
            return CommandResult(mavlink2.MAV_RESULT_UNSUPPORTED)
        handler, allow_inf = entry
        if not allow_inf:
            bad = [i + 1 for i, p in enumerate(params) if math.isinf(p)]
            if bad:
                return CommandResult(mavlink2.MAV_RESULT_DENIED,
                                     f"{_cmd_name(command)}: param{bad[0]} is infinite")
        try:
            res = handler(params, ctx)
        except Exception as e:                  # never crash the link on a handler bug
            return CommandResult(mavlink2.MAV_RESULT_FAILED,
                                 f"{_cmd_name(command)} failed: {type(e).__name__}: {e}")
        if not isinstance(res, CommandResult) or res.result not in MAV_RESULT_NAMES:
            return CommandResult(mavlink2.MAV_RESULT_FAILED,
                                 f"{_cmd_name(command)}: bad handler result")
        try:
            int(res.param2), int(res.progress or 0)
        except (TypeError, ValueError, OverflowError):
            return CommandResult(mavlink2.MAV_RESULT_FAILED,
                                 f"{_cmd_name(command)}: bad handler result")
        return res

    def _answer(self, command: int, res: CommandResult, src: tuple[int, int]) -> list:
        out = [ack_message(command, res, src[0], src[1])]
        if res.result in REFUSALS:
            reason = res.reason or f"{_cmd_name(command)}: {MAV_RESULT_NAMES[res.result]}"
            out.append(_statustext(mavlink2.MAV_SEVERITY_WARNING, reason))
        return out

    def _expire(self, t_s: float) -> None:
        if len(self._recent) > 64:
            self._recent = {k: v for k, v in self._recent.items()
                            if 0.0 <= t_s - v.t_s < self.retry_window_s}

    # -- built-ins
    def _request_message(self, params: tuple, ctx: CommandContext) -> CommandResult:
        msg_id = _as_int(params[0])
        if msg_id is None or not 0 <= msg_id <= MAX_MSG_ID:
            return CommandResult(mavlink2.MAV_RESULT_DENIED,
                                 f"REQUEST_MESSAGE: bad message id {params[0]}")
        return self._on_request_message(msg_id, params)

    def _set_interval(self, params: tuple, ctx: CommandContext) -> CommandResult:
        msg_id = _as_int(params[0])
        if msg_id is None or not 0 <= msg_id <= MAX_MSG_ID:
            return CommandResult(mavlink2.MAV_RESULT_DENIED,
                                 f"SET_MESSAGE_INTERVAL: bad message id {params[0]}")
        interval = _as_int(params[1])
        if interval is None or interval < -1:
            return CommandResult(mavlink2.MAV_RESULT_DENIED,
                                 f"SET_MESSAGE_INTERVAL: bad interval {params[1]}")
        return self._on_set_interval(msg_id, interval)


def _as_int(x: float) -> int | None:
    if not math.isfinite(x) or x != int(x):
        return None
    return int(x)
