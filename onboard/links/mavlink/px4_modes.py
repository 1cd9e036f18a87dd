"""PX4 flight-mode encoding for HEARTBEAT, DO_SET_MODE and SET_MODE (mavlink_autopilot.md,
"Identity — the choice everything else hangs on").

Tandem identifies as ``MAV_AUTOPILOT_PX4`` because MAVSDK, pymavlink/MAVProxy and
QGroundControl all branch on ``HEARTBEAT.autopilot`` and then decode ``custom_mode`` the PX4
way::

    custom_mode = (main << 16) | (sub << 24)        # low 16 bits are zero

``base_mode`` = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1) | SAFETY_ARMED (128) when armed |
MANUAL_INPUT (64) | STABILIZE (16) for the manual family (MANUAL, STABILIZED, ALTCTL,
POSCTL) | AUTO (4) | GUIDED (8) | STABILIZE (16) for AUTO.* and OFFBOARD. These are the flags
of pymavlink's ``mavutil.px4_map``; pymavlink ≥ 2.4.4x decodes the mode from ``custom_mode``
alone, older versions also looked at the MANUAL_INPUT / AUTO|GUIDED bits, so they must be
right.

Names. ``PX4Mode.name_px4`` is PX4's own name ("AUTO.LOITER"), used in STATUSTEXT and docs.
pymavlink's ``mode_string_v10`` prints a different, shorter set (``PYMAVLINK_NAMES``:
"LOITER", "MISSION", "RTL", "LAND", "TAKEOFF", "FOLLOWME", ...) and has no name for
AUTO.READY, which it shows as "UNKNOWN"; MAVProxy's ``mode`` command takes those short
names.

Pure: no I/O, no state.
"""

from __future__ import annotations

import enum
import math
import operator

__all__ = [
    "ModeError", "PX4Mode", "PYMAVLINK_NAMES",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED", "MAV_MODE_FLAG_AUTO_ENABLED",
    "MAV_MODE_FLAG_GUIDED_ENABLED", "MAV_MODE_FLAG_STABILIZE_ENABLED",
    "MAV_MODE_FLAG_MANUAL_INPUT_ENABLED", "MAV_MODE_FLAG_SAFETY_ARMED",
    "encode", "decode", "from_main_sub", "from_name", "base_mode", "is_armed",
]

# MAV_MODE_FLAG values (common.xml). Spelled out rather than imported so that this module
# stays free of the pymavlink dialect import; the tests check them against pymavlink.
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_TEST_ENABLED = 2
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_HIL_ENABLED = 32
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128

_MANUAL_FAMILY_FLAGS = MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
_AUTO_FAMILY_FLAGS = (MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
                      | MAV_MODE_FLAG_STABILIZE_ENABLED)

# PX4 main modes (px4_custom_mode.h) that exist but Tandem does not fly, so that a refusal
# can say "not supported" instead of "unknown".
_PX4_UNSUPPORTED_MAIN = {5: "ACRO", 8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}
_PX4_UNSUPPORTED_AUTO_SUB = {7: "AUTO.RTGS", 9: "AUTO.PRECLAND", 10: "AUTO.VTOL_TAKEOFF"}
_PX4_AUTO_MAIN = 4


class ModeError(ValueError):
    """A custom_mode, (main, sub) pair or name that Tandem cannot fly; ``reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class PX4Mode(enum.Enum):
    """The PX4 modes Tandem flies; value = (main, sub) of the table in mavlink_autopilot.md."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    AUTO_READY = (4, 1)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)          # PX4 "Hold"
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    AUTO_FOLLOW_TARGET = (4, 8)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def main(self) -> int:
        """PX4 main mode (DO_SET_MODE param 2)."""
        return self.value[0]

    @property
    def sub(self) -> int:
        """PX4 sub mode (DO_SET_MODE param 3); 0 outside AUTO."""
        return self.value[1]

    @property
    def custom_mode(self) -> int:
        return encode(self)

    @property
    def name_px4(self) -> str:
        """PX4's spelling: "AUTO.LOITER", "OFFBOARD", ..."""
        return self.name.replace("AUTO_", "AUTO.", 1)

    @property
    def is_auto_family(self) -> bool:
        """AUTO.* and OFFBOARD: the vehicle flies itself (base_mode AUTO|GUIDED|STABILIZE)."""
        return self.main == _PX4_AUTO_MAIN or self is PX4Mode.OFFBOARD


# What pymavlink.mavutil.mode_string_v10 prints for each mode of a MAV_AUTOPILOT_PX4
# heartbeat (mavutil.interpret_px4_mode, pymavlink 2.4.50). Checked by the tests.
PYMAVLINK_NAMES: dict[PX4Mode, str] = {
    PX4Mode.MANUAL: "MANUAL",
    PX4Mode.ALTCTL: "ALTCTL",
    PX4Mode.POSCTL: "POSCTL",
    PX4Mode.AUTO_READY: "UNKNOWN",      # pymavlink has no name for sub mode 1
    PX4Mode.AUTO_TAKEOFF: "TAKEOFF",
    PX4Mode.AUTO_LOITER: "LOITER",
    PX4Mode.AUTO_MISSION: "MISSION",
    PX4Mode.AUTO_RTL: "RTL",
    PX4Mode.AUTO_LAND: "LAND",
    PX4Mode.AUTO_FOLLOW_TARGET: "FOLLOWME",
    PX4Mode.OFFBOARD: "OFFBOARD",
    PX4Mode.STABILIZED: "STABILIZED",
}

_BY_MAIN_SUB = {m.value: m for m in PX4Mode}


def encode(mode: PX4Mode) -> int:
    """HEARTBEAT.custom_mode of ``mode``: ``(main << 16) | (sub << 24)``."""
    return (mode.main << 16) | (mode.sub << 24)


def _whole(x, what: str) -> int:
    try:
        value = float(x)
    except (TypeError, ValueError):
        raise ModeError(f"{what} must be a number, got {x!r}") from None
    if not math.isfinite(value) or value != int(value) or not 0 <= value <= 255:
        raise ModeError(f"{what} must be a whole number 0..255, got {x!r}")
    return int(value)


def from_main_sub(main: int, sub: int = 0) -> PX4Mode:
    """Mode of a (main, sub) pair, as DO_SET_MODE carries them in params 2 and 3.

    COMMAND_LONG params are floats, so integral floats (4.0) are accepted; NaN, fractions
    and values outside 0..255 are not. Outside AUTO PX4 ignores the sub mode, so a non-zero ``sub`` with a non-AUTO ``main`` is
    accepted (MAVSDK sends 0, other clients may not). Raises ModeError otherwise.
    """
    main = _whole(main, "PX4 main mode")
    sub = _whole(sub, "PX4 sub mode")
    if main != _PX4_AUTO_MAIN:
        sub = 0
    mode = _BY_MAIN_SUB.get((main, sub))
    if mode is not None:
        return mode
    if main in _PX4_UNSUPPORTED_MAIN:
        raise ModeError(f"PX4 mode {_PX4_UNSUPPORTED_MAIN[main]} (main {main}) is not "
                        "supported by Tandem")
    if main == _PX4_AUTO_MAIN:
        if sub in _PX4_UNSUPPORTED_AUTO_SUB:
            raise ModeError(f"PX4 mode {_PX4_UNSUPPORTED_AUTO_SUB[sub]} (main 4, sub {sub}) "
                            "is not supported by Tandem")
        raise ModeError(f"unknown PX4 AUTO sub mode {sub} (main 4)")
    raise ModeError(f"unknown PX4 main mode {main} (sub {sub})")


def decode(custom_mode: int) -> PX4Mode:
    """PX4Mode of a HEARTBEAT / SET_MODE ``custom_mode``; ModeError (with reason) otherwise."""
    try:
        custom_mode = operator.index(custom_mode)     # int or numpy integer, not float
    except TypeError:
        raise ModeError(f"custom_mode must be an integer, got {custom_mode!r}") from None
    if not 0 <= custom_mode <= 0xFFFFFFFF:
        raise ModeError(f"custom_mode {custom_mode} is outside uint32")
    if custom_mode & 0xFFFF:
        # PX4 keeps the low 16 bits zero; a value there is most likely an ArduPilot mode
        # number sent to the wrong autopilot type, so say so rather than guess.
        raise ModeError(f"custom_mode {custom_mode} (0x{custom_mode:08x}) has non-zero low "
                        "16 bits: not a PX4 custom_mode")
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    mode = _BY_MAIN_SUB.get((main, sub))
    if mode is None:
        try:
            # A non-AUTO main with a stray sub is decodable but not canonical; refuse it
            # here (the strict wire decode) and leave leniency to from_main_sub.
            from_main_sub(main, sub)
        except ModeError as exc:
            raise ModeError(f"custom_mode {custom_mode}: {exc.reason}") from None
        raise ModeError(f"custom_mode {custom_mode}: sub mode {sub} is only valid with "
                        f"PX4 main mode 4 (AUTO), not {main}")
    return mode


def from_name(name: str) -> PX4Mode:
    """Mode of a PX4 name ("AUTO.LOITER") or a pymavlink/MAVProxy name ("LOITER")."""
    key = str(name).strip().upper()
    for mode in PX4Mode:
        if key in (mode.name_px4, mode.name) or (key == PYMAVLINK_NAMES[mode]
                                                 and key != "UNKNOWN"):
            return mode
    if key == "HOLD":
        return PX4Mode.AUTO_LOITER      # QGroundControl's label for AUTO.LOITER
    raise ModeError(f"unknown PX4 mode name {name!r}")


def base_mode(mode: PX4Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode for ``mode``: custom-mode bit, armed bit, mode-family bits."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    flags |= _AUTO_FAMILY_FLAGS if mode.is_auto_family else _MANUAL_FAMILY_FLAGS
    if armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def is_armed(base_mode_: int) -> bool:
    """Whether a HEARTBEAT.base_mode says armed (MAV_MODE_FLAG_SAFETY_ARMED)."""
    return bool(int(base_mode_) & MAV_MODE_FLAG_SAFETY_ARMED)
