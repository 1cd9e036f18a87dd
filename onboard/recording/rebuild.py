"""The rebuild of a recording's node from its metadata (onboard/recording/metadata.py).

The metadata are `build_node`'s arguments (onboard/cli.py) with the airframe file's content,
the team setup (the in-process team's Team and FollowerGuidance), the autopilot's builder,
its parameter table at the start of the recording, and the software version. Replay and
re-fly build the node from them with the same functions the drivers use, with overrides
(another controller, gain family or parameter values: ArduPilot Replay's --parm).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile

from onboard.recording.writer import RecordingError

# A gain family for each controller when a what-if replay changes the controller and the
# recorded family is not one of the new controller's (configs/gains/*.toml).
DEFAULT_FAMILY = {"lqr": "hover", "ilqr": "path", "pd2": "path1", "ibs-quat": "path1", "ibs-euler": "path1"}


@dataclasses.dataclass
class Overrides:
    controller: str | None = None
    gains: str | None = None
    params: tuple[str, ...] = ()          # "NAME=VALUE"


# The metadata's top-level fields that rebuild reads, and their JSON types: a recording is
# outside input, so a field of another type is refused by name, not met as a TypeError deep
# inside build_node (found by fuzz/fuzz_recording.py: "airframe_toml": null).
_NUMBER = (int, float)
_FIELDS = {"vehicle_id": (int,), "airframe_toml": (str,), "path": (str,), "controller": (str,), "gains": (str,),
           "airframe_path": (str,), "rate_hz": _NUMBER, "imu_period_ms": _NUMBER, "mocap_object": (str, type(None)),
           "auto_start": (bool,), "controller_options": (dict, type(None)), "team": (dict, type(None)),
           "autopilot": (dict, type(None))}
# JSON's names of Python's types, bool before int (a bool is an int to isinstance)
_JSON_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string", dict: "an object",
               list: "an array", type(None): "null"}


def _json_type(v) -> str:
    return next((name for t, name in _JSON_NAMES.items() if isinstance(v, t)), type(v).__name__)


def check_metadata(meta) -> None:
    """RecordingError naming the key when a field rebuild reads is missing or of another type."""
    if not isinstance(meta, dict):
        raise RecordingError(f"metadata: expected an object, got {_json_type(meta)}")
    for key in ("vehicle_id", "airframe_toml", "path", "controller", "gains"):
        if key not in meta:
            raise RecordingError(f"metadata: key {key!r} missing")
    for key, types in _FIELDS.items():
        if key not in meta:
            continue
        v = meta[key]
        ok = isinstance(v, types) and not (isinstance(v, bool) and bool not in types)
        if not ok:
            want = " or ".join(_JSON_NAMES[t] for t in types)
            raise RecordingError(f"metadata: key {key!r}: expected {want}, got {_json_type(v)}")


class _AirframeFile:
    """The recorded airframe content as a file for load_airframe (which names it in errors)."""

    def __init__(self, text: str, name: str):
        fd, self.path = tempfile.mkstemp(prefix="airframe-", suffix=".toml")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        self.name = name

    def close(self) -> None:
        try:
            os.unlink(self.path)
        except OSError:
            pass


def rebuild(meta: dict, overrides: Overrides = Overrides()):
    """(node, autopilot or None) from a recording's metadata. ValueError / ConfigError /
    KeyError with the reason for an override that does not apply."""
    from onboard.cli import build_autopilot, build_node
    from onboard.control import CONTROLLERS

    check_metadata(meta)
    controller = overrides.controller or meta["controller"]
    if controller not in CONTROLLERS:
        raise ValueError(f"--controller {controller!r}: unknown (one of {', '.join(CONTROLLERS)})")
    gains = overrides.gains or meta["gains"]
    options = dict(meta.get("controller_options") or {})
    if overrides.controller and overrides.controller != meta["controller"]:
        options = {}
        if overrides.gains is None:
            gains = _family_for(controller, meta["gains"])
    team = follower = None
    tm = meta.get("team")
    if tm:
        from onboard.guidance.follower import FollowerGuidance, Team, TrackerSettings
        from onboard.guidance.formation import FormationGeometry
        team = Team(tm["own_id"], TrackerSettings(**tm["settings"]), tm["min_separation_m"],
                    guard_margin_m=tm["guard_margin_m"], guard_brake_accel_m_s2=tm["guard_brake_accel_m_s2"])
        f = tm.get("follower")
        if f:
            follower = FollowerGuidance(team, f["leader_id"], FormationGeometry(**f["geometry"]), head_id=f["head_id"])
    airframe = _AirframeFile(meta["airframe_toml"], meta.get("airframe_path", "airframe.toml"))
    try:
        node = build_node(meta["vehicle_id"], airframe.path, meta["path"], controller, gains,
                          rate_hz=meta.get("rate_hz", 50.0), imu_period_ms=meta.get("imu_period_ms", 10),
                          mocap_object=meta.get("mocap_object"), auto_start=meta.get("auto_start", True),
                          controller_options=options, team=team, follower=follower)
    finally:
        airframe.close()
    am = meta.get("autopilot")
    autopilot = None
    hinf = [p for p in overrides.params if p.startswith("HINF_")]
    if am:
        if am["builder"] == "build_autopilot":
            a = am["args"]
            autopilot = build_autopilot(node, am["sysid"], a["path_name"], gains if overrides.gains else a["gains"],
                                        a.get("origin"), a.get("param_overrides", ()))
            if a.get("follower_from_params") and autopilot.params.get("TDM_FOL_LEAD"):
                node.core.follower = autopilot.follower_guidance()
        else:
            from onboard.links.mavlink.autopilot import MavlinkAutopilot
            autopilot = MavlinkAutopilot(node.core, sysid=am["sysid"], compid=am.get("compid", 1))
        _restore_params(autopilot, am.get("params", {}), skip=("TDM_CTRL",) if overrides.controller else ())
        if overrides.controller:
            from onboard.links.mavlink.params import FLIGHT_CONTROLLERS
            if controller in FLIGHT_CONTROLLERS and "TDM_CTRL" in autopilot.params:
                autopilot.params.set("TDM_CTRL", FLIGHT_CONTROLLERS.index(controller))
        from onboard.links.mavlink.params import set_from_text
        set_from_text(autopilot.params, overrides.params)
        # The overrides are the boot-time values of this replay (PX4's replay applies the log's
        # parameters before the modules start): not announced as PARAM_VALUE changes, which
        # would be a difference on the MAVLink link at the first tick rather than the change's.
        autopilot.param_service._changed.clear()
    elif overrides.params:
        # no autopilot in the recording: HINF_* act on the H∞ law's gain record as the
        # autopilot's parameters do (autopilot.hinf_gains_from_params); nothing else applies
        others = [p for p in overrides.params if not p.startswith("HINF_")]
        if others:
            raise ValueError(f"--param {others[0]!r}: this recording has no autopilot; only HINF_* apply")
        _apply_hinf(node, hinf, meta)
    return node, autopilot


def _family_for(controller: str, recorded: str) -> str:
    from onboard.control import make_controller
    from onboard.model.airframe import load_airframe
    try:
        make_controller(controller, load_airframe(), recorded)
        return recorded
    except Exception:  # noqa: BLE001 - not a family of this controller: its default one
        return DEFAULT_FAMILY.get(controller, recorded)


def _restore_params(autopilot, recorded: dict, skip=()) -> None:
    table = autopilot.params
    for name, value in recorded.items():
        if name in skip or name not in table:
            continue
        if table.get(name) != value and not (isinstance(value, float) and math.isnan(value)):
            table.set(name, value)


def _apply_hinf(node, items, meta) -> None:
    """HINF_* overrides of a recording without an autopilot: checked against the parameter
    table's ranges, put into the flown law's gain record (and the descent law's, as the
    autopilot does)."""
    from onboard.links.mavlink.autopilot import hinf_gains_from_params
    from onboard.links.mavlink.params import tandem_parameters
    core = node.core
    g = getattr(core.controller, "gains", None)
    if not hasattr(g, "k_q"):
        raise ValueError(f"--param {items[0]!r}: the controller {core.controller.name!r} has no H∞ gains")
    table = tandem_parameters()
    values = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in table:
            raise ValueError(f"--param {item!r}: expected NAME=VALUE with a known HINF_* NAME")
        try:
            values[name] = float(text)
        except ValueError:
            raise ValueError(f"--param {item!r}: {text!r} is not a number") from None
        spec = table.spec(name)
        if not spec.min <= values[name] <= spec.max:
            raise ValueError(f"--param {item!r}: outside {spec.min:g}..{spec.max:g}")
    new = hinf_gains_from_params(g, values)
    core.controller = type(core.controller)(core.airframe, new)
    if core.descent_controller is not None and hasattr(getattr(core.descent_controller, "gains", None), "k_q"):
        core.descent_controller = type(core.descent_controller)(core.airframe, new)
