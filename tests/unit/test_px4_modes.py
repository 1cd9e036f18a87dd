"""PX4 custom_mode / base_mode encoding (onboard.links.mavlink.px4_modes) against the table
in mavlink_autopilot.md and against pymavlink's own decoder."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink import px4_modes as pm
from onboard.links.mavlink.px4_modes import PX4Mode, ModeError

# The table of mavlink_autopilot.md, "Identity", copied verbatim (name, main, sub, custom_mode).
TABLE = [
    ("MANUAL", 1, 0, 65536),
    ("ALTCTL", 2, 0, 131072),
    ("POSCTL", 3, 0, 196608),
    ("AUTO.READY", 4, 1, 17039360),
    ("AUTO.TAKEOFF", 4, 2, 33816576),
    ("AUTO.LOITER", 4, 3, 50593792),
    ("AUTO.MISSION", 4, 4, 67371008),
    ("AUTO.RTL", 4, 5, 84148224),
    ("AUTO.LAND", 4, 6, 100925440),
    ("AUTO.FOLLOW_TARGET", 4, 8, 134479872),
    ("OFFBOARD", 6, 0, 393216),
    ("STABILIZED", 7, 0, 458752),
]
MANUAL_FAMILY = {PX4Mode.MANUAL, PX4Mode.ALTCTL, PX4Mode.POSCTL, PX4Mode.STABILIZED}


def test_table_covers_exactly_the_enum():
    assert {name for name, *_ in TABLE} == {m.name_px4 for m in PX4Mode}


@pytest.mark.parametrize("name,main,sub,custom", TABLE)
def test_encode_decode_table(name, main, sub, custom):
    mode = pm.from_name(name)
    assert (mode.main, mode.sub) == (main, sub)
    assert pm.encode(mode) == custom == mode.custom_mode
    assert pm.decode(custom) is mode
    assert pm.from_main_sub(main, sub) is mode
    assert pm.from_main_sub(float(main), float(sub)) is mode     # COMMAND_LONG floats
    assert pm.decode(np.uint32(custom)) is mode


def test_flag_values_match_pymavlink():
    m = mavlink2
    assert pm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == 1
    assert pm.MAV_MODE_FLAG_AUTO_ENABLED == m.MAV_MODE_FLAG_AUTO_ENABLED == 4
    assert pm.MAV_MODE_FLAG_GUIDED_ENABLED == m.MAV_MODE_FLAG_GUIDED_ENABLED == 8
    assert pm.MAV_MODE_FLAG_STABILIZE_ENABLED == m.MAV_MODE_FLAG_STABILIZE_ENABLED == 16
    assert pm.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED == m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED == 64
    assert pm.MAV_MODE_FLAG_SAFETY_ARMED == m.MAV_MODE_FLAG_SAFETY_ARMED == 128


@pytest.mark.parametrize("mode", list(PX4Mode))
@pytest.mark.parametrize("armed", [False, True])
def test_base_mode(mode, armed):
    family = (64 | 16) if mode in MANUAL_FAMILY else (4 | 8 | 16)
    expected = 1 | family | (128 if armed else 0)
    assert pm.base_mode(mode, armed) == expected
    assert pm.is_armed(pm.base_mode(mode, armed)) is armed


@pytest.mark.parametrize("mode", [m for m in PX4Mode if m is not PX4Mode.AUTO_READY])
def test_base_mode_and_sub_mode_agree_with_mavutil_px4_map(mode):
    # px4_map is what pymavlink/MAVProxy send in SET_MODE for PX4: (base_mode, main, sub).
    # It has no AUTO.READY entry (pymavlink cannot name that mode).
    name = pm.PYMAVLINK_NAMES[mode]
    base, main, sub = mavutil.px4_map[name]
    assert (main, sub) == (mode.main, mode.sub)
    assert base == pm.base_mode(mode, armed=False)


def _heartbeat_roundtrip(mode: PX4Mode, armed: bool):
    """Pack a HEARTBEAT with pymavlink (MAVLink 2) and parse it back with pymavlink."""
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    tx.robust_parsing = False
    msg = tx.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                              pm.base_mode(mode, armed), pm.encode(mode),
                              mavlink2.MAV_STATE_STANDBY)
    buf = msg.pack(tx)
    rx = mavlink2.MAVLink(None)
    msgs = rx.parse_buffer(buf)
    assert msgs is not None and len(msgs) == 1
    return msgs[0]


@pytest.mark.parametrize("mode", list(PX4Mode))
@pytest.mark.parametrize("armed", [False, True])
def test_pymavlink_heartbeat_decoder_agrees(mode, armed):
    hb = _heartbeat_roundtrip(mode, armed)
    assert hb.get_type() == "HEARTBEAT"
    assert hb.autopilot == 12 and hb.type == mavlink2.MAV_TYPE_QUADROTOR
    assert mavutil.mode_string_v10(hb) == pm.PYMAVLINK_NAMES[mode]
    # and our own decoder reads pymavlink's parse back to the same mode
    assert pm.decode(hb.custom_mode) is mode
    assert pm.is_armed(hb.base_mode) is armed
    assert bool(hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED) is armed


def test_pymavlink_names_documented():
    assert pm.PYMAVLINK_NAMES == {
        PX4Mode.MANUAL: "MANUAL", PX4Mode.ALTCTL: "ALTCTL", PX4Mode.POSCTL: "POSCTL",
        PX4Mode.AUTO_READY: "UNKNOWN", PX4Mode.AUTO_TAKEOFF: "TAKEOFF",
        PX4Mode.AUTO_LOITER: "LOITER", PX4Mode.AUTO_MISSION: "MISSION",
        PX4Mode.AUTO_RTL: "RTL", PX4Mode.AUTO_LAND: "LAND",
        PX4Mode.AUTO_FOLLOW_TARGET: "FOLLOWME", PX4Mode.OFFBOARD: "OFFBOARD",
        PX4Mode.STABILIZED: "STABILIZED",
    }


@pytest.mark.parametrize("custom,needle", [
    (5 << 16, "ACRO"),                       # real PX4 mode Tandem does not fly
    (8 << 16, "RATTITUDE"),
    ((4 << 16) | (7 << 24), "AUTO.RTGS"),
    ((4 << 16) | (9 << 24), "AUTO.PRECLAND"),
    (4 << 16, "unknown PX4 AUTO sub mode 0"),
    ((4 << 16) | (42 << 24), "unknown PX4 AUTO sub mode 42"),
    (99 << 16, "unknown PX4 main mode 99"),
    (0, "unknown PX4 main mode 0"),
    (5, "low 16 bits"),                      # an ArduCopter LOITER number
    ((1 << 16) | (3 << 24), "only valid with PX4 main mode 4"),
    (-1, "outside uint32"),
    (1 << 32, "outside uint32"),
])
def test_decode_rejects_with_reason(custom, needle):
    with pytest.raises(ModeError) as exc:
        pm.decode(custom)
    assert needle in exc.value.reason
    assert isinstance(exc.value, ValueError)


@pytest.mark.parametrize("bad", [65536.0, "65536", None])
def test_decode_rejects_non_integers(bad):
    with pytest.raises(ModeError, match="integer"):
        pm.decode(bad)


def test_from_main_sub_leniency_and_refusals():
    # outside AUTO, PX4 ignores the sub mode (DO_SET_MODE p3)
    assert pm.from_main_sub(6, 3) is PX4Mode.OFFBOARD
    assert pm.from_main_sub(1) is PX4Mode.MANUAL
    for main, sub in [(float("nan"), 0), (4.5, 0), (4, 2.5), (256, 0), (-1, 0), ("x", 0)]:
        with pytest.raises(ModeError):
            pm.from_main_sub(main, sub)


def test_from_name_accepts_px4_pymavlink_and_qgc_spellings():
    assert pm.from_name("AUTO.LOITER") is PX4Mode.AUTO_LOITER
    assert pm.from_name("loiter") is PX4Mode.AUTO_LOITER
    assert pm.from_name("Hold") is PX4Mode.AUTO_LOITER
    assert pm.from_name("FOLLOWME") is PX4Mode.AUTO_FOLLOW_TARGET
    assert pm.from_name("AUTO_RTL") is PX4Mode.AUTO_RTL
    with pytest.raises(ModeError, match="GUIDED"):
        pm.from_name("GUIDED")
    with pytest.raises(ModeError):
        pm.from_name("UNKNOWN")
