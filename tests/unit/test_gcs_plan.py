"""QGroundControl .plan files (gcs/mission_file.py): the format of QGC's developer guide
("Plan File Format"), read and written; and why WPL 110 does not go through pymavlink's mavwp."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as M

from gcs.errors import GcsError
from gcs.mission_file import format_qgc_plan, format_qgc_wpl, load_mission, parse_qgc_plan, parse_qgc_wpl

EXAMPLE = Path(__file__).resolve().parents[2] / "configs" / "missions" / "qgc-square.plan"
HOME = (47.397742, 8.545594, 488.0)


def same(a, b) -> bool:
    """Item lists equal, NaN equal to NaN (an unset yaw)."""
    import dataclasses

    def key(items):
        return [tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in dataclasses.astuple(it))
                for it in items]
    return key(a) == key(b)


def _doc(items, **extra):
    d = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
         "geoFence": {"circles": [], "polygons": [], "version": 2},
         "rallyPoints": {"points": [], "version": 2},
         "mission": {"items": items, "plannedHomePosition": list(HOME), "version": 2, "firmwareType": 12}}
    d.update(extra)
    return json.dumps(d)


def _wp(i, lat=47.3977, lon=8.5456, alt=1.5, cmd=16, params=None):
    return {"type": "SimpleItem", "command": cmd, "frame": 3, "doJumpId": i, "autoContinue": True,
            "params": params or [0, 0, 0, None, lat, lon, alt]}


def test_the_example_plan_is_take_off_three_waypoints_loiter_land():
    plan = load_mission(EXAMPLE)
    assert plan.format == "qgc-plan"
    items = plan.resolve()
    assert [it.command for it in items] == [M.MAV_CMD_NAV_TAKEOFF] + [M.MAV_CMD_NAV_WAYPOINT] * 3 + [
        M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LAND]
    assert [it.seq for it in items] == list(range(6))
    assert all(it.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT for it in items)
    assert math.isnan(items[0].param4)                   # null in the file = NaN (keep heading)
    assert items[1].x == 473977510 and items[4].param1 == 3.0
    assert plan.home.x == pytest.approx(HOME[0]) and plan.home.z == 488.0


def test_a_download_written_as_plan_reads_back_to_the_same_items_jumps_included():
    items = parse_qgc_plan(_doc([_wp(1), _wp(2, lat=47.39771234), {"type": "SimpleItem", "command": M.MAV_CMD_DO_JUMP,
                                 "frame": 2, "doJumpId": 3, "autoContinue": True,
                                 "params": [2, 3, 0, 0, 0, 0, 0]}])).resolve()
    assert items[2].param1 == 1.0                       # doJumpId 2 is the second item: vehicle seq 1
    text = format_qgc_plan(items, HOME)
    doc = json.loads(text)
    assert doc["fileType"] == "Plan" and doc["version"] == 1 and doc["mission"]["plannedHomePosition"] == list(HOME)
    assert doc["mission"]["items"][2]["params"][0] == 2   # written as the target's doJumpId again
    assert doc["mission"]["items"][0]["params"][3] is None
    assert same(parse_qgc_plan(text).resolve(), items)
    # and the same mission through WPL 110 is the same items too
    assert same(parse_qgc_wpl(format_qgc_wpl(items, HOME)).resolve(), items)


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d.update(fileType="Mission"), 'fileType: expected "Plan"'),
    (lambda d: d.update(version=2), "version: expected 1"),
    (lambda d: d["geoFence"]["polygons"].append({"polygon": [[0, 0], [0, 1], [1, 1]], "inclusion": True}),
     "geoFence: 1 fence shape(s): the vehicle does not support geofence missions"),
    (lambda d: d["rallyPoints"]["points"].append([47.3, 8.5, 10]), "rallyPoints: 1 rally point(s)"),
    (lambda d: d["mission"]["items"].append({"type": "ComplexItem", "complexItemType": "survey"}),
     "mission.items[1]: a ComplexItem (survey) is not supported"),
    (lambda d: d["mission"]["items"][0].update(params=[0, 0, 0]), "mission.items[0]: params: expected 7 values"),
    (lambda d: d["mission"]["items"][0].update(command=99999), "mission.items[0]: command: unknown MAV_CMD 99999"),
    (lambda d: d["mission"]["items"][0]["params"].__setitem__(4, "north"), "params[4] must be a number or null"),
    (lambda d: d["mission"].update(items=[]), "mission.items: no items"),
    (lambda d: d["mission"]["items"].append({"type": "SimpleItem", "command": M.MAV_CMD_DO_JUMP, "frame": 2,
                                              "doJumpId": 2, "params": [7, 1, 0, 0, 0, 0, 0]}),
     "DO_JUMP target 7 is no item's doJumpId"),
])
def test_bad_plans_are_refused_with_file_key_and_reason(tmp_path, mutate, words):
    d = json.loads(_doc([_wp(1)]))
    mutate(d)
    f = tmp_path / "bad.plan"
    f.write_text(json.dumps(d))
    with pytest.raises(GcsError) as e:
        load_mission(f)
    assert str(f) in e.value.reason and words in e.value.reason


def test_a_plan_that_is_not_json_names_the_line(tmp_path):
    f = tmp_path / "broken.plan"
    f.write_text('{\n  "fileType": "Plan",\n  oops\n}\n')
    with pytest.raises(GcsError) as e:
        load_mission(f)
    assert f"{f}:3: not JSON" in e.value.reason


def test_pymavlink_mavwp_falls_short_a_wpl_round_trip_moves_waypoints(tmp_path):
    """Why gcs keeps its own WPL 110 reader/writer: mavwp's save writes lat/lon with %f (six
    decimals), so a download → upload moves a Vicon-room waypoint by centimetres; gcs's is exact."""
    from pymavlink import mavwp
    items = parse_qgc_plan(_doc([_wp(1, lat=47.39774249, lon=8.54559449)])).resolve()
    wp = mavwp.MAVWPLoader()
    wp.add(M.MAVLink_mission_item_message(1, 1, 0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 1, 1,
                                          0, 0, 0, 0, *HOME))
    it = items[0]
    wp.add(M.MAVLink_mission_item_message(1, 1, 1, it.frame, it.command, 0, 1, it.param1, it.param2, it.param3,
                                          it.param4, it.x / 1e7, it.y / 1e7, it.z))
    path = tmp_path / "mavwp.waypoints"
    wp.save(str(path))
    back = load_mission(path).resolve()[0]
    north_err_m = abs(back.x - it.x) * 1e-7 * math.pi / 180 * 6378137.0
    assert north_err_m > 0.04                             # mavwp: 4.4 cm off in latitude alone
    assert same(parse_qgc_wpl(format_qgc_wpl(items, HOME)).resolve()[:1], [it])    # ours: exact
