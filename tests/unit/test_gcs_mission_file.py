"""Mission files of ``gcs``: QGC WPL 110 and the TOML schema (gcs/README.md)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs import GcsError
from gcs.mission_file import format_qgc_wpl, load_mission, parse_qgc_wpl, parse_toml
from onboard.links.mavlink.missions import MissionItem

M = mavlink2

QGC = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1
1\t0\t3\t22\t0\t0\t0\tnan\t47.397742\t8.545594\t1.5\t1
2\t0\t3\t16\t2.5\t0.3\t0\t90\t47.3978\t8.5457\t2\t1
3\t0\t2\t177\t2\t3\t0\t0\t0\t0\t0\t1
4\t0\t2\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""


def test_qgc_skips_home_and_shifts_jump_targets():
    plan = parse_qgc_wpl(QGC, "m.waypoints")
    assert plan.home.x == pytest.approx(47.397742) and plan.home.z == 488.0
    items = plan.resolve()
    assert [it.seq for it in items] == [0, 1, 2, 3]
    assert [it.command for it in items] == [22, 16, 177, 20]
    assert math.isnan(items[0].param4)
    assert (items[1].x, items[1].y, items[1].z) == (473978000, 85457000, 2.0)
    assert (items[1].param1, items[1].param4) == (2.5, 90.0)
    assert items[2].param1 == 1.0          # file item 2 → seq 1
    assert not plan.needs_home


def test_qgc_round_trip_is_the_identity():
    items = parse_qgc_wpl(QGC).resolve()
    text = format_qgc_wpl(items, home=(47.397742, 8.545594, 488.0))
    again = parse_qgc_wpl(text).resolve()
    assert text.splitlines()[0] == "QGC WPL 110"
    assert text.splitlines()[4].split("\t")[3:5] == ["177", "2"]
    for a, b in zip(items, again):
        for f in ("seq", "frame", "command", "x", "y", "z", "param1", "param2", "param3", "autocontinue"):
            assert getattr(a, f) == getattr(b, f), f
    assert math.isnan(again[0].param4)
    assert format_qgc_wpl(again, home=(47.397742, 8.545594, 488.0)) == text
    # float32 values as they come back from a vehicle survive too
    wire = [MissionItem(0, M.MAV_FRAME_LOCAL_NED, 16, param2=0.30000001192092896, x=12345, y=-6789, z=1.25)]
    back = parse_qgc_wpl(format_qgc_wpl(wire)).resolve()
    assert (back[0].param2, back[0].x, back[0].y, back[0].z) == (0.30000001192092896, 12345, -6789, 1.25)


@pytest.mark.parametrize("text, where, words", [
    ("QGC WPL 100\n", ":1:", "header"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\n", ":2:", "12 tab-separated"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n2\t0\t3\t16\t0\t0\t0\t0\t1\t2\t3\t1\n",
     ":3:", "out of sequence"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n1\t0\t3\t16\tx\t0\t0\t0\t1\t2\t3\t1\n",
     ":3:", "param1 must be a number"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n1\t0\t3\t99999\t0\t0\t0\t0\t1\t2\t3\t1\n",
     ":3:", "unknown MAV_CMD 99999"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n1\t0\t77\t16\t0\t0\t0\t0\t1\t2\t3\t1\n",
     ":3:", "unknown MAV_FRAME"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n1\t0\t2\t177\t0\t1\t0\t0\t0\t0\t0\t1\n",
     ":3:", "DO_JUMP target 0"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n1\t0\t3\t16\t0\t0\t0\t0\t500\t2\t3\t1\n",
     ":3:", "out of range"),
    ("QGC WPL 110\n", "", "no items"),
])
def test_qgc_errors_name_file_line_and_reason(text, where, words):
    with pytest.raises(GcsError) as e:
        parse_qgc_wpl(text, "bad.waypoints")
    assert e.value.reason.startswith("bad.waypoints" + where), e.value.reason
    assert words in e.value.reason and e.value.code == "USAGE"


TOML = """
[[item]]
command = "takeoff"
up_m = 1.5

[[item]]
command = "waypoint"
north_m = 3.0
east_m = 1.0
up_m = 2.0
hold_s = 1.0
yaw_deg = 45

[[item]]
command = "change_speed"
speed_m_s = 0.5

[[item]]
command = "loiter_time"
time_s = 4

[[item]]
command = "waypoint"
lat_deg = 47.3978
lon_deg = 8.5457
rel_alt_m = 2.5

[[item]]
command = "delay"
delay_s = 2

[[item]]
command = "jump"
to_item = 1
repeat = 2

[[item]]
command = "land"

[[item]]
command = "rtl"
"""


def test_toml_schema_items():
    plan = parse_toml(TOML, "m.toml")
    assert plan.needs_home
    with pytest.raises(GcsError, match="HOME_POSITION"):
        plan.resolve()
    items = plan.resolve(47.0, 8.0, 400.0)
    cmds = [it.command for it in items]
    assert cmds == [22, 16, 178, 19, 16, 93, 177, 21, 20]
    to, wp, speed, loiter, gwp, delay, jump, land, rtl = items
    assert (to.x, to.y, to.z, to.frame) == (470000000, 80000000, 1.5, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert wp.x > 470000000 and wp.y > 80000000 and (wp.param1, wp.param4, wp.z) == (1.0, 45.0, 2.0)
    assert (speed.frame, speed.param1, speed.param2) == (M.MAV_FRAME_MISSION, 1.0, 0.5)
    assert (loiter.x, loiter.y, loiter.z, loiter.param1) == (wp.x, wp.y, 2.0, 4.0)   # stays at wp
    assert (gwp.x, gwp.y, gwp.z) == (473978000, 85457000, 2.5)
    assert (delay.param1, jump.param1, jump.param2) == (2.0, 1.0, 2.0)
    assert (land.x, land.y) == (gwp.x, gwp.y)                                         # lands there
    assert rtl.frame == M.MAV_FRAME_MISSION
    for it in items:
        assert it.validate(len(items)) == M.MAV_MISSION_ACCEPTED, it


@pytest.mark.parametrize("body, words", [
    ('[[item]]\nup_m = 1\n', "item[0]: missing 'command'"),
    ('[[item]]\ncommand = "fly"\n', "item[0] key 'command': unknown command 'fly'"),
    ('[[item]]\ncommand = "waypoint"\nnorth_m = 1\neast_m = 1\nup_m = 1\nnort_m = 2\n',
     "item[0] (waypoint) key 'nort_m': not a key of waypoint"),
    ('[[item]]\ncommand = "waypoint"\nnorth_m = 1\neast_m = 1\n', "needs a position"),
    ('[[item]]\ncommand = "waypoint"\nnorth_m = 1\nlon_deg = 1\nup_m = 1\n', "mixes local keys"),
    ('[[item]]\ncommand = "waypoint"\nnorth_m = "1"\neast_m = 1\nup_m = 1\n',
     "key 'north_m': must be a number"),
    ('[[item]]\ncommand = "takeoff"\nup_m = 1\n[[item]]\ncommand = "jump"\nto_item = 5\n',
     "item[1] (jump) key 'to_item': must be the index of another item"),
    ('[[item]]\ncommand = "loiter_time"\ntime_s = 3\n', "no earlier item"),
    ('[[item]]\ncommand = "delay"\n', "key 'delay_s': required"),
    ('[[item]]\ncommand = "change_speed"\nspeed_m_s = 1\nspeed_type = "warp"\n', "key 'speed_type'"),
    ('[mission]\nname = 1\n', "unknown top-level key(s) mission"),
    ('[[item]\ncommand = "rtl"\n', "TOML syntax error"),
])
def test_toml_errors_name_file_item_key_and_reason(body, words):
    with pytest.raises(GcsError) as e:
        parse_toml(body, "bad.toml")
    assert e.value.reason.startswith("bad.toml: "), e.value.reason
    assert words in e.value.reason, e.value.reason


def test_load_mission_dispatches_on_header_and_suffix(tmp_path):
    q = tmp_path / "a.txt"
    q.write_text(QGC)
    assert load_mission(q).format == "qgc-wpl"
    t = tmp_path / "b.toml"
    t.write_text(TOML)
    assert load_mission(t).format == "toml"
    other = tmp_path / "c.txt"
    other.write_text("hello\n")
    with pytest.raises(GcsError, match="neither a QGC WPL 110 file"):
        load_mission(other)
    with pytest.raises(GcsError, match="cannot read"):
        load_mission(tmp_path / "missing.toml")
