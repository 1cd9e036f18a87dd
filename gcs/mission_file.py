"""Mission files: QGC WPL 110 text, QGC .plan JSON and Tandem's TOML schema (gcs/README.md, "Missions").

``load_mission(path)`` → ``MissionPlan``; ``MissionPlan.resolve(home)`` → the
``MissionItem`` list to upload (seq 0 = first real item, PX4 convention);
``format_qgc_wpl(items, home)`` writes a download back as QGC WPL 110.

QGC WPL 110 (what QGroundControl's "Save to file" writes for a .waypoints file)::

    QGC WPL 110
    0<TAB>1<TAB>0<TAB>16<TAB>0<TAB>0<TAB>0<TAB>0<TAB>47.3977<TAB>8.5456<TAB>488.0<TAB>1
    1<TAB>0<TAB>3<TAB>22<TAB>0<TAB>0<TAB>0<TAB>0<TAB>47.3977<TAB>8.5456<TAB>1.5<TAB>1

fields index, current, frame, command, param1..4, x, y, z, autocontinue. x/y are degrees for
global frames, metres for local ones. Line 0 is the home position: for a PX4 vehicle QGC
does not upload it (seq 0 on the vehicle is the first real item), and neither does ``gcs``:
items 1..n become seq 0..n−1 and DO_JUMP targets are decremented, exactly as QGC's
MissionManager does for PX4. A download is written with the vehicle's HOME_POSITION as line 0
and DO_JUMP targets incremented, so download → upload is the identity.

QGroundControl's own "Save" format is the ``.plan`` JSON file (QGC developer guide, "Plan File
Format"): ``{"fileType": "Plan", "version": 1, "groundStation", "mission": {"items": [...],
"plannedHomePosition": [lat, lon, alt AMSL], "firmwareType", "vehicleType", "cruiseSpeed",
"hoverSpeed", "version": 2}, "geoFence": {"circles", "polygons", "version": 2},
"rallyPoints": {"points", "version": 2}}``. A mission item is ``{"type": "SimpleItem",
"command", "frame", "params": [p1..p4, x/lat, y/lon, z] (null = NaN), "autoContinue",
"doJumpId"}``; ``doJumpId`` numbers the items from 1 (home is 0) and a DO_JUMP's param1 names
the target's doJumpId. ``parse_qgc_plan`` reads it (a ComplexItem — survey, corridor scan,
structure scan — is refused with the item and its kind: QGC expands it into simple items only
when it uploads; a geofence or rally points are refused because Tandem's vehicles answer
MAV_MISSION_UNSUPPORTED for those mission types), ``format_qgc_plan`` writes a download.

WPL 110 is read and written here and not with pymavlink's ``mavwp`` (MAVWPLoader), which
falls short in two ways a lab would meet: ``save`` writes latitude and longitude with ``%f``
— six decimals, up to 0.056 m off in latitude, so a download → upload of a Vicon-room
mission moves its waypoints (tests/unit/test_gcs_plan.py shows it) — and ``load`` reports a bad
line without its line number (``invalid waypoint line with 11 values``) and checks no frame,
command or index. The text format itself is the same (mavlink.io "File Formats").

Errors are GcsError(code "USAGE") whose reason names the file, the line (QGC) or the item
and key (TOML, .plan), and what is wrong.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import tomllib
from typing import Sequence

from pymavlink.dialects.v20 import common as mavlink2

from gcs.errors import GcsError
from onboard.links.mavlink.frames import GeodeticOrigin, position_from_ned_m
from onboard.links.mavlink.missions import MissionItem

__all__ = [
    "PlanItem", "MissionPlan", "load_mission", "parse_qgc_wpl", "parse_toml",
    "format_qgc_wpl", "parse_qgc_plan", "format_qgc_plan", "TOML_COMMANDS",
]

M = mavlink2
_GLOBAL_FRAMES = {M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_INT,
                  M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                  M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
_LOCAL_FRAMES = {M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_ENU, M.MAV_FRAME_LOCAL_OFFSET_NED,
                 M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED}
_INT32 = (-(2 ** 31), 2 ** 31 - 1)
QGC_HEADER = "QGC WPL 110"

TOML_COMMANDS = {
    "waypoint": M.MAV_CMD_NAV_WAYPOINT,
    "takeoff": M.MAV_CMD_NAV_TAKEOFF,
    "land": M.MAV_CMD_NAV_LAND,
    "rtl": M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    "loiter_time": M.MAV_CMD_NAV_LOITER_TIME,
    "delay": M.MAV_CMD_NAV_DELAY,
    "change_speed": M.MAV_CMD_DO_CHANGE_SPEED,
    "jump": M.MAV_CMD_DO_JUMP,
}
_SPEED_TYPES = {"air": 0, "ground": 1, "climb": 2, "descent": 3}


@dataclasses.dataclass(frozen=True)
class PlanItem:
    """One item of a mission file before it is bound to a vehicle.

    ``frame``/``x``/``y``/``z`` are as MISSION_ITEM carries them (x/y float: degrees for
    global frames, metres for local ones). ``relative_to_home`` items (TOML ``north_m`` /
    ``east_m`` / ``up_m``, or a position left out) carry metres north/east of home in x/y and
    are turned into lat/lon by ``resolve`` with the vehicle's home.
    ``where`` says where the item came from, for messages.
    """

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1
    relative_to_home: bool = False
    where: str = ""

    def to_mission_item(self, seq: int, origin: GeodeticOrigin | None) -> MissionItem:
        frame, x, y = self.frame, self.x, self.y
        if self.relative_to_home:
            if origin is None:
                raise GcsError(f"{self.where}: a position relative to home needs the vehicle's "
                               "HOME_POSITION", code="USAGE")
            try:
                lat, lon, _ = origin.to_global(position_from_ned_m([x, y, 0.0]))
            except (OverflowError, ValueError):
                lat = math.inf
            # a local offset so far that it leaves the globe (found by fuzz/fuzz_mission.py:
            # north_m = 4e114 resolved to a latitude no MISSION_ITEM_INT, nor QGC, can hold)
            if not abs(lat) <= 90e7:
                raise GcsError(f"{self.where}: north {x:g} m, east {y:g} m from home is off the globe "
                               "(latitude beyond ±90°)", code="USAGE")
            xi, yi = int(lat), int(lon)
        elif frame in _GLOBAL_FRAMES:
            xi, yi = _scaled(x, 1e7, self.where, "x"), _scaled(y, 1e7, self.where, "y")
        elif frame in _LOCAL_FRAMES:
            xi, yi = _scaled(x, 1e4, self.where, "x"), _scaled(y, 1e4, self.where, "y")
        else:
            xi, yi = _scaled(x, 1.0, self.where, "x"), _scaled(y, 1.0, self.where, "y")
        return MissionItem(seq=seq, frame=frame, command=self.command, current=self.current,
                           autocontinue=self.autocontinue, param1=self.param1,
                           param2=self.param2, param3=self.param3, param4=self.param4,
                           x=xi, y=yi, z=float(self.z))


def _scaled(v: float, scale: float, where: str, field: str) -> int:
    if not math.isfinite(v):
        raise GcsError(f"{where}: {field} must be finite, got {v}", code="USAGE")
    r = int(round(v * scale))
    if not _INT32[0] <= r <= _INT32[1]:
        raise GcsError(f"{where}: {field}={v} does not fit MISSION_ITEM_INT", code="USAGE")
    return r


@dataclasses.dataclass(frozen=True)
class MissionPlan:
    """A parsed mission file. ``home`` is the QGC file's line 0 (not uploaded), else None."""

    source: str
    format: str                      # "qgc-wpl" or "toml"
    items: tuple[PlanItem, ...]
    home: PlanItem | None = None

    @property
    def needs_home(self) -> bool:
        """Whether ``resolve`` needs the vehicle's home (any position relative to home)."""
        return any(it.relative_to_home for it in self.items)

    def resolve(self, home_lat_deg: float | None = None, home_lon_deg: float | None = None,
                home_alt_amsl_m: float = 0.0) -> list[MissionItem]:
        """The items to upload, seq 0.. ; home needed only when ``needs_home``."""
        origin = None
        if home_lat_deg is not None and home_lon_deg is not None:
            try:
                origin = GeodeticOrigin(home_lat_deg, home_lon_deg, home_alt_amsl_m)
            except ValueError as e:
                raise GcsError(f"unusable home position: {e}") from None
        return [it.to_mission_item(i, origin) for i, it in enumerate(self.items)]


def load_mission(path) -> MissionPlan:
    """Parse a QGC WPL 110 file (recognised by its header) or a ``.toml`` mission."""
    p = pathlib.Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise GcsError(f"{p}: cannot read: {e.strerror or e}", code="USAGE") from None
    except UnicodeDecodeError as e:
        raise GcsError(f"{p}: not a text file ({e.reason})", code="USAGE") from None
    first = text.lstrip().split("\n", 1)[0].strip()
    if first.startswith("QGC WPL"):
        return parse_qgc_wpl(text, str(p))
    if p.suffix.lower() == ".plan" or first.startswith("{"):
        return parse_qgc_plan(text, str(p))
    if p.suffix.lower() == ".toml":
        return parse_toml(text, str(p))
    raise GcsError(f"{p}: neither a QGC WPL 110 file (first line {first[:30]!r}), a QGC .plan "
                   "nor a .toml mission", code="USAGE")


# --------------------------------------------------------------------------------------
# QGC WPL 110

def _enum_values(enum: str) -> set[int]:
    return {v for v in M.enums[enum] if not M.enums[enum][v].name.endswith("_ENUM_END")}


_MAV_CMDS = _enum_values("MAV_CMD")
_MAV_FRAMES = _enum_values("MAV_FRAME")


def parse_qgc_wpl(text: str, source: str = "<text>") -> MissionPlan:
    lines = text.splitlines()
    start = 0
    while start < len(lines) and not lines[start].strip():
        start += 1
    if start >= len(lines) or lines[start].strip() != QGC_HEADER:
        got = lines[start].strip() if start < len(lines) else ""
        raise GcsError(f"{source}:{start + 1}: expected header {QGC_HEADER!r}, got {got!r}",
                       code="USAGE")
    rows: list[PlanItem] = []
    for n in range(start + 1, len(lines)):
        line = lines[n]
        if not line.strip():
            continue
        where = f"{source}:{n + 1}"
        fields = line.rstrip("\r\n").split("\t") if "\t" in line else line.split()
        fields = [f.strip() for f in fields]
        while fields and fields[-1] == "":
            fields.pop()
        if len(fields) != 12:
            raise GcsError(f"{where}: expected 12 tab-separated fields (index current frame "
                           f"command p1 p2 p3 p4 x y z autocontinue), got {len(fields)}",
                           code="USAGE")
        ints = {}
        for i, name in ((0, "index"), (1, "current"), (2, "frame"), (3, "command"),
                        (11, "autocontinue")):
            try:
                f = float(fields[i])
                if not f.is_integer():
                    raise ValueError
                ints[name] = int(f)
            except ValueError:
                raise GcsError(f"{where}: {name} must be an integer, got {fields[i]!r}",
                               code="USAGE") from None
        floats = {}
        for i, name in ((4, "param1"), (5, "param2"), (6, "param3"), (7, "param4"),
                        (8, "x"), (9, "y"), (10, "z")):
            try:
                floats[name] = float(fields[i])
            except ValueError:
                raise GcsError(f"{where}: {name} must be a number, got {fields[i]!r}",
                               code="USAGE") from None
            if math.isinf(floats[name]):
                raise GcsError(f"{where}: {name} must not be infinite", code="USAGE")
        if ints["index"] != len(rows):
            raise GcsError(f"{where}: index {ints['index']} out of sequence (expected "
                           f"{len(rows)})", code="USAGE")
        if ints["current"] not in (0, 1) or ints["autocontinue"] not in (0, 1):
            raise GcsError(f"{where}: current and autocontinue must be 0 or 1", code="USAGE")
        if ints["frame"] not in _MAV_FRAMES:
            raise GcsError(f"{where}: unknown MAV_FRAME {ints['frame']}", code="USAGE")
        if ints["command"] not in _MAV_CMDS:
            raise GcsError(f"{where}: unknown MAV_CMD {ints['command']}", code="USAGE")
        for name in ("x", "y"):
            if not math.isnan(floats[name]):
                scale = 1e7 if ints["frame"] in _GLOBAL_FRAMES else (
                    1e4 if ints["frame"] in _LOCAL_FRAMES else 1.0)
                if not _INT32[0] <= round(floats[name] * scale) <= _INT32[1]:
                    raise GcsError(f"{where}: {name}={floats[name]} out of range for frame "
                                   f"{ints['frame']}", code="USAGE")
        rows.append(PlanItem(command=ints["command"], frame=ints["frame"],
                             current=ints["current"], autocontinue=ints["autocontinue"],
                             where=where, **floats))
    if not rows:
        raise GcsError(f"{source}: no items (a QGC WPL file starts with the home position "
                       "as item 0)", code="USAGE")
    home, items = rows[0], rows[1:]
    shifted = []
    for it in items:
        if it.command == M.MAV_CMD_DO_JUMP:
            target = it.param1
            if not float(target).is_integer() or not 1 <= target <= len(items):
                raise GcsError(f"{it.where}: DO_JUMP target {target:g} is not an item of the "
                               f"file (1..{len(items)}; item 0 is home)", code="USAGE")
            it = dataclasses.replace(it, param1=target - 1)
        shifted.append(it)
    return MissionPlan(source=source, format="qgc-wpl", items=tuple(shifted), home=home)


def _fmt(v: float) -> str:
    v = float(v)
    if math.isnan(v):
        return "nan"
    if v.is_integer() and abs(v) < 1e15:
        return str(int(v)) if v != 0 or math.copysign(1, v) > 0 else "0"
    return repr(v)


def _fmt_xy(frame: int, v: int) -> str:
    if frame in _GLOBAL_FRAMES:
        return f"{v / 1e7:.7f}"
    if frame in _LOCAL_FRAMES:
        return f"{v / 1e4:.4f}"
    return str(int(v))


def format_qgc_wpl(items: Sequence[MissionItem], home: tuple[float, float, float] | None = None) -> str:
    """QGC WPL 110 text of a vehicle's mission: line 0 = home (lat, lon, alt AMSL m; zeros if
    unknown), items as lines 1..n with DO_JUMP targets + 1."""
    lat, lon, alt = home if home is not None else (0.0, 0.0, 0.0)
    out = [QGC_HEADER,
           "\t".join(["0", "1", str(M.MAV_FRAME_GLOBAL), str(M.MAV_CMD_NAV_WAYPOINT),
                      "0", "0", "0", "0", f"{lat:.7f}", f"{lon:.7f}", _fmt(alt), "1"])]
    for i, it in enumerate(items):
        p1 = it.param1 + 1 if it.command == M.MAV_CMD_DO_JUMP else it.param1
        out.append("\t".join([str(i + 1), str(int(it.current)), str(it.frame), str(it.command),
                              _fmt(p1), _fmt(it.param2), _fmt(it.param3), _fmt(it.param4),
                              _fmt_xy(it.frame, it.x), _fmt_xy(it.frame, it.y), _fmt(it.z),
                              str(int(it.autocontinue))]))
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------------------
# QGC .plan (JSON)

_PLAN_ALT_MODE = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT: 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: 1,
                  M.MAV_FRAME_GLOBAL: 2, M.MAV_FRAME_GLOBAL_INT: 2}   # QGC AltitudeMode: 1 relative, 2 AMSL


def _plan_number(v, where: str, key: str) -> float:
    if v is None:
        return math.nan                          # QGC writes NaN as null
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise GcsError(f"{where}: {key} must be a number or null, got {v!r}", code="USAGE")
    if math.isinf(v):
        raise GcsError(f"{where}: {key} must not be infinite", code="USAGE")
    return float(v)


def parse_qgc_plan(text: str, source: str = "<text>") -> MissionPlan:
    import json
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise GcsError(f"{source}:{e.lineno}: not JSON: {e.msg}", code="USAGE") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        got = doc.get("fileType") if isinstance(doc, dict) else type(doc).__name__
        raise GcsError(f"{source}: fileType: expected \"Plan\" (a QGroundControl .plan), got {got!r}",
                       code="USAGE")
    if doc.get("version") != 1:
        raise GcsError(f"{source}: version: expected 1 (the QGC plan format), got {doc.get('version')!r}",
                       code="USAGE")
    fence = doc.get("geoFence") or {}
    n_fence = len(fence.get("polygons") or []) + len(fence.get("circles") or []) if isinstance(fence, dict) else 1
    if n_fence:
        raise GcsError(f"{source}: geoFence: {n_fence} fence shape(s): the vehicle does not support geofence "
                       "missions (MAV_MISSION_TYPE_FENCE is answered MAV_MISSION_UNSUPPORTED); delete them "
                       "in QGC's Plan view (GeoFence) and save again", code="USAGE")
    rally = doc.get("rallyPoints") or {}
    n_rally = len(rally.get("points") or []) if isinstance(rally, dict) else 1
    if n_rally:
        raise GcsError(f"{source}: rallyPoints: {n_rally} rally point(s): the vehicle does not support rally "
                       "missions (MAV_MISSION_TYPE_RALLY is answered MAV_MISSION_UNSUPPORTED); delete them "
                       "in QGC's Plan view (Rally) and save again", code="USAGE")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise GcsError(f"{source}: mission.items: missing (a plan must contain at least one mission item)",
                       code="USAGE")
    home = None
    hp = mission.get("plannedHomePosition")
    if hp is not None:
        if not (isinstance(hp, list) and len(hp) == 3):
            raise GcsError(f"{source}: mission.plannedHomePosition: expected [lat, lon, alt], got {hp!r}",
                           code="USAGE")
        lat, lon, alt = (_plan_number(v, f"{source}: mission.plannedHomePosition", "value") for v in hp)
        home = PlanItem(command=M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL, x=lat, y=lon, z=alt,
                        current=1, where=f"{source}: plannedHomePosition")
    rows: list[PlanItem] = []
    jump_ids: dict[int, int] = {}
    for i, it in enumerate(mission["items"]):
        where = f"{source}: mission.items[{i}]"
        if not isinstance(it, dict):
            raise GcsError(f"{where}: expected an object, got {it!r}", code="USAGE")
        kind = it.get("type")
        if kind == "ComplexItem":
            raise GcsError(f"{where}: a ComplexItem ({it.get('complexItemType', '?')}) is not supported: "
                           "QGC expands it only when it uploads; fly it from QGC, or plan it as simple "
                           "waypoints", code="USAGE")
        if kind != "SimpleItem":
            raise GcsError(f"{where}: type: expected \"SimpleItem\", got {kind!r}", code="USAGE")
        cmd, frame = it.get("command"), it.get("frame")
        if not isinstance(cmd, int) or isinstance(cmd, bool) or cmd not in _MAV_CMDS:
            raise GcsError(f"{where}: command: unknown MAV_CMD {cmd!r}", code="USAGE")
        if not isinstance(frame, int) or isinstance(frame, bool) or frame not in _MAV_FRAMES:
            raise GcsError(f"{where}: frame: unknown MAV_FRAME {frame!r}", code="USAGE")
        params = it.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise GcsError(f"{where}: params: expected 7 values (param1..4, x/lat, y/lon, z), got {params!r}",
                           code="USAGE")
        p = [_plan_number(v, where, f"params[{k}]") for k, v in enumerate(params)]
        auto = it.get("autoContinue", True)
        if not isinstance(auto, bool):
            raise GcsError(f"{where}: autoContinue must be true or false, got {auto!r}", code="USAGE")
        jid = it.get("doJumpId")
        if jid is not None:
            if not isinstance(jid, int) or isinstance(jid, bool) or jid in jump_ids:
                raise GcsError(f"{where}: doJumpId {jid!r} is not a unique integer", code="USAGE")
            jump_ids[jid] = len(rows)
        for k, scale_name in ((4, "x"), (5, "y")):
            if not math.isnan(p[k]):
                scale = 1e7 if frame in _GLOBAL_FRAMES else (1e4 if frame in _LOCAL_FRAMES else 1.0)
                if not _INT32[0] <= round(p[k] * scale) <= _INT32[1]:
                    raise GcsError(f"{where}: params[{k}] ({scale_name}) = {p[k]} out of range for frame {frame}",
                                   code="USAGE")
        rows.append(PlanItem(command=cmd, frame=frame, param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                             x=p[4], y=p[5], z=p[6], autocontinue=int(auto), where=where))
    if not rows:
        raise GcsError(f"{source}: mission.items: no items (a plan must contain at least one mission item)",
                       code="USAGE")
    out = []
    for it in rows:
        if it.command == M.MAV_CMD_DO_JUMP:
            target = it.param1
            if not float(target).is_integer() or int(target) not in jump_ids:
                raise GcsError(f"{it.where}: DO_JUMP target {target:g} is no item's doJumpId "
                               f"(have {sorted(jump_ids)})", code="USAGE")
            it = dataclasses.replace(it, param1=float(jump_ids[int(target)]))
        out.append(it)
    return MissionPlan(source=source, format="qgc-plan", items=tuple(out), home=home)


def _plan_value(v: float):
    v = float(v)
    if math.isnan(v):
        return None
    return int(v) if v.is_integer() and abs(v) < 1e15 else v


def format_qgc_plan(items: Sequence[MissionItem], home: tuple[float, float, float] | None = None) -> str:
    """A vehicle's mission as a QGC .plan (JSON): doJumpId = position + 1, DO_JUMP targets
    as doJumpIds, plannedHomePosition = the vehicle's home (zeros when unknown)."""
    import json
    lat, lon, alt = home if home is not None else (0.0, 0.0, 0.0)
    out_items = []
    for i, it in enumerate(items):
        if it.frame in _GLOBAL_FRAMES:
            x, y = it.x / 1e7, it.y / 1e7
        elif it.frame in _LOCAL_FRAMES:
            x, y = it.x / 1e4, it.y / 1e4
        else:
            x, y = float(it.x), float(it.y)
        p1 = it.param1 + 1 if it.command == M.MAV_CMD_DO_JUMP else it.param1
        entry = {"autoContinue": bool(it.autocontinue), "command": int(it.command), "doJumpId": i + 1,
                 "frame": int(it.frame),
                 "params": [_plan_value(v) for v in (p1, it.param2, it.param3, it.param4)] + [
                     _plan_value(round(x, 7)), _plan_value(round(y, 7)), _plan_value(it.z)],
                 "type": "SimpleItem"}
        if it.frame in _PLAN_ALT_MODE:
            entry.update({"AMSLAltAboveTerrain": None, "Altitude": _plan_value(it.z),
                          "AltitudeMode": _PLAN_ALT_MODE[it.frame]})
        out_items.append(entry)
    doc = {"fileType": "Plan",
           "geoFence": {"circles": [], "polygons": [], "version": 2},
           "groundStation": "Tandem gcs",
           "mission": {"cruiseSpeed": 0.5, "firmwareType": M.MAV_AUTOPILOT_PX4, "globalPlanAltitudeMode": 1,
                       "hoverSpeed": 0.5, "items": out_items,
                       "plannedHomePosition": [round(lat, 7), round(lon, 7), _plan_value(alt)],
                       "vehicleType": M.MAV_TYPE_QUADROTOR, "version": 2},
           "rallyPoints": {"points": [], "version": 2},
           "version": 1}
    return json.dumps(doc, indent=4) + "\n"


# --------------------------------------------------------------------------------------
# TOML

_POSITION_KEYS = {"north_m", "east_m", "up_m", "lat_deg", "lon_deg", "rel_alt_m"}
_KEYS = {
    "waypoint": _POSITION_KEYS | {"hold_s", "acceptance_radius_m", "yaw_deg"},
    "takeoff": _POSITION_KEYS | {"yaw_deg"},
    "land": _POSITION_KEYS - {"up_m", "rel_alt_m"} | {"yaw_deg"},
    "rtl": set(),
    "loiter_time": _POSITION_KEYS | {"time_s", "yaw_deg"},
    "delay": {"delay_s"},
    "change_speed": {"speed_m_s", "speed_type"},
    "jump": {"to_item", "repeat"},
}
_COMMON_KEYS = {"command", "autocontinue"}


def parse_toml(text: str, source: str = "<text>") -> MissionPlan:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise GcsError(f"{source}: TOML syntax error: {e}", code="USAGE") from None
    extra = set(doc) - {"item"}
    if extra:
        raise GcsError(f"{source}: unknown top-level key(s) {', '.join(sorted(extra))} "
                       "(a mission is a list of [[item]] tables)", code="USAGE")
    raw = doc.get("item", [])
    if not isinstance(raw, list) or not all(isinstance(t, dict) for t in raw):
        raise GcsError(f"{source}: 'item' must be an array of tables ([[item]])", code="USAGE")
    items: list[PlanItem] = []
    last_pos: tuple[bool, float, float, float] | None = None   # (relative, x, y, alt)
    for i, table in enumerate(raw):
        item, pos = _toml_item(table, i, len(raw), source, last_pos)
        if pos is not None:
            last_pos = pos
        items.append(item)
    return MissionPlan(source=source, format="toml", items=tuple(items))


def _toml_item(t: dict, i: int, n: int, source: str, last_pos):
    where = f"{source}: item[{i}]"

    def err(msg: str, key: str | None = None) -> GcsError:
        at = f" key {key!r}" if key else ""
        return GcsError(f"{where}{at}: {msg}", code="USAGE")

    if "command" not in t:
        raise err(f"missing 'command' (one of {', '.join(TOML_COMMANDS)})")
    cmd_name = t["command"]
    if not isinstance(cmd_name, str) or cmd_name not in TOML_COMMANDS:   # a table or a list is not hashable
        raise err(f"unknown command {cmd_name!r} (one of {', '.join(TOML_COMMANDS)})", "command")
    where = f"{where} ({cmd_name})"
    allowed = _KEYS[cmd_name] | _COMMON_KEYS
    for k in t:
        if k not in allowed:
            raise err(f"not a key of {cmd_name} (allowed: {', '.join(sorted(allowed))})", k)

    def num(key: str, default=None, *, required=False, minimum=None, integer=False):
        if key not in t:
            if required:
                raise err("required", key)
            return default
        v = t[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise err(f"must be a number, got {v!r}", key)
        v = float(v)
        if not math.isfinite(v):
            raise err(f"must be finite, got {v}", key)
        if integer and not v.is_integer():
            raise err(f"must be an integer, got {v:g}", key)
        if minimum is not None and v < minimum:
            raise err(f"must be >= {minimum:g}, got {v:g}", key)
        return v

    autocontinue = t.get("autocontinue", True)
    if not isinstance(autocontinue, bool):
        raise err("must be true or false", "autocontinue")
    command = TOML_COMMANDS[cmd_name]
    local = {"north_m", "east_m", "up_m"} & set(t)
    glob = {"lat_deg", "lon_deg", "rel_alt_m"} & set(t)
    if local and glob:
        raise err("mixes local keys (north_m/east_m/up_m) with global ones "
                  "(lat_deg/lon_deg/rel_alt_m)", sorted(local | glob)[0])
    for a, b in (("north_m", "east_m"), ("lat_deg", "lon_deg")):
        if (a in t) != (b in t):
            raise err(f"needs both {a} and {b}", a if a not in t else b)
    if "lat_deg" in t:
        lat = num("lat_deg")
        if not -90 <= lat <= 90:
            raise err(f"must be within ±90, got {lat:g}", "lat_deg")
        lon = num("lon_deg")
        if not -180 <= lon <= 180:
            raise err(f"must be within ±180, got {lon:g}", "lon_deg")
        horizontal = (False, lat, lon)
    elif "north_m" in t:
        horizontal = (True, num("north_m"), num("east_m"))
    else:
        horizontal = None
    alt_key = "up_m" if "up_m" in t else ("rel_alt_m" if "rel_alt_m" in t else None)
    alt = num(alt_key) if alt_key else None
    yaw = num("yaw_deg", math.nan)
    frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    p = [0.0, 0.0, 0.0, 0.0]
    pos = None

    def need_position():
        nonlocal horizontal, alt
        if horizontal is None:
            if last_pos is None:
                raise err("needs a position (north_m/east_m or lat_deg/lon_deg): there is no "
                          "earlier item to take it from")
            horizontal = last_pos[:3]
        if alt is None:
            if last_pos is None:
                raise err("needs an altitude (up_m or rel_alt_m): there is no earlier item "
                          "to take it from")
            alt = last_pos[3]

    if cmd_name == "waypoint":
        if horizontal is None or alt is None:
            raise err("needs a position: north_m, east_m, up_m (metres from home) or "
                      "lat_deg, lon_deg, rel_alt_m")
        p = [num("hold_s", 0.0, minimum=0.0), num("acceptance_radius_m", 0.0, minimum=0.0),
             0.0, yaw]
    elif cmd_name == "takeoff":
        if alt is None:
            raise err("needs an altitude (up_m or rel_alt_m)")
        if alt <= 0:
            raise err(f"must be > 0, got {alt:g}", alt_key)
        if horizontal is None:
            horizontal = (True, 0.0, 0.0)           # above home
        p = [0.0, 0.0, 0.0, yaw]
    elif cmd_name == "land":
        if horizontal is None:
            horizontal = last_pos[:3] if last_pos is not None else (True, 0.0, 0.0)
        alt = 0.0
        p = [0.0, 0.0, 0.0, yaw]
    elif cmd_name == "loiter_time":
        need_position()
        p = [num("time_s", required=True, minimum=0.0), 0.0, 0.0, yaw]
    elif cmd_name == "rtl":
        frame = M.MAV_FRAME_MISSION
    elif cmd_name == "delay":
        frame = M.MAV_FRAME_MISSION
        p = [num("delay_s", required=True, minimum=0.0), -1.0, -1.0, -1.0]
    elif cmd_name == "change_speed":
        frame = M.MAV_FRAME_MISSION
        st = t.get("speed_type", "ground")
        if st not in _SPEED_TYPES:
            raise err(f"must be one of {', '.join(_SPEED_TYPES)}, got {st!r}", "speed_type")
        p = [float(_SPEED_TYPES[st]), num("speed_m_s", required=True, minimum=0.0), -1.0, 0.0]
    elif cmd_name == "jump":
        frame = M.MAV_FRAME_MISSION
        target = num("to_item", required=True, integer=True)
        if not 0 <= target < n or int(target) == i:
            raise err(f"must be the index of another item (0..{n - 1}, not {i}), got "
                      f"{target:g}", "to_item")
        p = [target, num("repeat", 1.0, integer=True, minimum=-1.0), 0.0, 0.0]
    x = y = 0.0
    relative = False
    if frame != M.MAV_FRAME_MISSION:
        relative, x, y = horizontal
        pos = (relative, x, y, alt)
    item = PlanItem(command=command, frame=frame, param1=p[0], param2=p[1], param3=p[2],
                    param4=p[3], x=x, y=y, z=float(alt) if alt is not None else 0.0,
                    autocontinue=int(autocontinue), relative_to_home=relative, where=where)
    return item, pos
