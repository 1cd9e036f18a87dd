"""What a recording must hold to rebuild its node (onboard/recording/rebuild.py rebuilds it).

`build_node`'s arguments (onboard/cli.py) with the airframe file's content, the team setup
(an in-process follower's Team and FollowerGuidance), the autopilot's builder and its
parameter table at the start of the recording; the Recorder adds the software version.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from onboard.recording.writer import RecordingError


def node_metadata(driver: str, vehicle_id: int, airframe_path, path_name: str, controller_name: str, gains: str, *,
                  rate_hz: float = 50.0, imu_period_ms: int = 10, mocap_object: str | None = None,
                  auto_start: bool = True, controller_options: dict | None = None, team=None, follower=None,
                  **extra) -> dict:
    """The metadata of a recording of a node built by `build_node` with these arguments;
    `team`/`follower`: the Team and FollowerGuidance objects handed to it (in-process teams)."""
    try:
        airframe_toml = Path(airframe_path).read_text()
    except OSError as exc:
        raise RecordingError(f"{airframe_path}: cannot read the airframe file: {exc.strerror}") from None
    meta = {"driver": driver, "vehicle_id": int(vehicle_id), "airframe_path": _portable(airframe_path),
            "airframe_toml": airframe_toml, "path": path_name, "controller": controller_name, "gains": gains,
            "rate_hz": float(rate_hz), "imu_period_ms": int(imu_period_ms), "mocap_object": mocap_object,
            "auto_start": bool(auto_start), "controller_options": dict(controller_options or {}),
            "team": team_metadata(team, follower) if team is not None else None, "autopilot": None}
    meta.update(extra)
    return meta


def team_metadata(team, follower) -> dict:
    s = team.settings
    out = {"own_id": team.own_id, "settings": dataclasses.asdict(s), "min_separation_m": team.guard.min_separation_m,
           "guard_margin_m": team.guard_margin_m, "guard_brake_accel_m_s2": team.guard_brake_accel_m_s2,
           "follower": None}
    if follower is not None:
        g = follower.geometry
        out["follower"] = {"leader_id": follower.leader_id, "head_id": follower.head_id,
                           "geometry": {"distance_m": g.distance_m, "incidence_rad": g.incidence_rad,
                                        "bearing_rad": g.bearing_rad, "frame": g.frame}}
    return out


def autopilot_metadata(autopilot, builder: str, **args) -> dict:
    """`builder`: "build_autopilot" (onboard/cli.py, with its `args`) or "plain"
    (MavlinkAutopilot(core, sysid=...) with the default parameter table)."""
    params = autopilot.params
    return {"builder": builder, "sysid": autopilot.sysid, "compid": autopilot.compid, "args": args,
            "params": {name: params.get(name) for name in params.names}}


def _portable(path) -> str:
    """A path inside the source tree relative to it (a recording made here names the same file
    on any checkout); any other path as given. Replay uses the recorded content anyway."""
    root = Path(__file__).resolve().parents[2]
    try:
        return str(Path(path).resolve().relative_to(root))
    except ValueError:
        return str(path)

