"""Re-record the golden recordings of tests/replay/golden/ after an intended change:

    .venv/bin/python -m tests.replay.regen            # all four; writes golden/*.mcap and golden/summary.json
    .venv/bin/python -m tests.replay.regen --check    # record to a temporary folder and diff the summaries only

`summary.json` is what a reviewer diffs (`git diff tests/replay/golden/summary.json`): per
recording its flight time, control ticks, message count per channel, mode sequence, events
and a SHA-256 of every output stream (uplink bytes, MAVLink sent per link, team broadcast).
An unchanged summary means the new code sends the same bytes; a changed hash with the same
counts and modes is a numerical change; a changed mode sequence is a behaviour change.

The four recordings (docs/recording.md):
  hinf-quat-path1.mcap   `sim_vehicle fly hinf-quat-path1 --record` (40 s, in process)
  mavlink-session.mcap   a ground station's MAVLink session — arm, take-off, a 3-waypoint
                         mission, land — driven in process by tests/support/inprocess_autopilot.py
                         with pymavlink-built messages (packed and parsed as real bytes)
  formation-follower.mcap  the follower of tests/replay/scenarios/replay-formation-loss.toml
                         (20 % loss on the team link), `sim_vehicle fly ... --record DIR`
  mocap-loss.mcap        tests/replay/scenarios/replay-mocap-loss.toml: Vicon gone at 10 s, the
                         level descent and landing
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "golden"
SCENARIOS = HERE / "scenarios"


def record_path1(out: Path) -> None:
    from sim_vehicle.experiments.scenario import load_scenario
    from sim_vehicle.flights.runner import fly_in_process
    fly_in_process(load_scenario("hinf-quat-path1"), record=str(out))


def record_mocap_loss(out: Path) -> None:
    from sim_vehicle.experiments.scenario import load_scenario
    from sim_vehicle.flights.runner import fly_in_process
    fly_in_process(load_scenario(str(SCENARIOS / "replay-mocap-loss.toml")), record=str(out))


def record_formation(out: Path) -> None:
    from sim_vehicle.experiments.scenario import load_scenario
    from sim_vehicle.flights.team import fly_team_in_process
    with tempfile.TemporaryDirectory() as d:
        fly_team_in_process(load_scenario(str(SCENARIOS / "replay-formation-loss.toml")), record=d)
        shutil.copyfile(Path(d) / "vehicle2.mcap", out)          # the follower


def record_mavlink_session(out: Path) -> None:
    """Arm, take off, fly a 3-waypoint mission, land: a ground station's session."""
    from pymavlink.dialects.v20 import common as M

    from onboard.flight import Mode
    from onboard.recording.metadata import autopilot_metadata, node_metadata
    from onboard.recording.wrappers import RecordingAutopilot, RecordingNode
    from onboard.recording.writer import Recorder
    from sim_vehicle.experiments.scenario import load_scenario
    from sim_vehicle.flights.recording import scenario_metadata
    from tests.support.inprocess_autopilot import Sim

    s = Sim("sitl")
    sc = load_scenario("sitl")
    spec = sc.vehicles[0]
    meta = node_metadata("tests.support.inprocess_autopilot", spec.id, spec.airframe_path, sc.path, spec.controller,
                         spec.gains, auto_start=False, **scenario_metadata(sc, "nominal", None),
                         initial_state=[float(v) for v in s.vehicle.plant.x_view], harness_step_s=s.step_s)
    meta["autopilot"] = autopilot_metadata(s.ap, "plain")
    rec = Recorder(out, meta)
    x = s.vehicle.plant.x_view
    s.node = RecordingNode(s.node, rec, truth=lambda: x)
    s.ap = RecordingAutopilot(s.ap, rec, links={0: False})
    try:
        s.run(1.0)
        assert s.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == M.MAV_RESULT_ACCEPTED
        assert s.ack(M.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7)[0] == M.MAV_RESULT_ACCEPTED
        assert s.run(12.0, until=lambda s: s.core.mode is Mode.HOLDING), s.core.mode
        home = s.core.home_m
        items = []
        for i, (dx, dy, h) in enumerate([(1.0, 0.0, 1.5), (1.0, 1.0, 1.5), (0.0, 1.0, 1.0)]):
            lat, lon, _ = s.ap.origin.to_global([home[0] + dx, home[1] + dy, 0.0])
            items.append(M.MAVLink_mission_item_int_message(s.ap.sysid, 1, i, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                            M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, math.nan,
                                                            lat, lon, h, 0))
        assert s.upload_mission(items) == M.MAV_MISSION_ACCEPTED
        assert s.ack(M.MAV_CMD_MISSION_START, 0, 0)[0] == M.MAV_RESULT_ACCEPTED
        assert s.run(30.0, until=lambda s: s.core.mode is Mode.HOLDING), s.core.mode
        assert s.ack(M.MAV_CMD_NAV_LAND, *[float("nan")] * 7)[0] == M.MAV_RESULT_ACCEPTED
        assert s.run(15.0, until=lambda s: s.core.mode in (Mode.LANDED, Mode.ON_GROUND)), s.core.mode
        s.run(1.0)
    finally:
        s.node.close()


GOLDENS = {"hinf-quat-path1.mcap": record_path1, "mavlink-session.mcap": record_mavlink_session,
           "formation-follower.mcap": record_formation, "mocap-loss.mcap": record_mocap_loss}


def summarize(path: Path) -> dict:
    """The diffable summary of one recording (module docstring)."""
    from onboard.recording.reader import b64, read_recording
    rec = read_recording(path)
    counts: dict[str, int] = {}
    hashes: dict[str, "hashlib._Hash"] = {}
    modes, events = [], []
    ticks = [m.data["t_s"] for m in rec.messages if m.topic == "/clock/tick"]
    for m in rec.messages:
        counts[m.topic] = counts.get(m.topic, 0) + 1
        if m.topic in ("/asctec/uplink", "/team/tx") or m.topic.endswith("/tx"):
            hashes.setdefault(m.topic, hashlib.sha256()).update(b64(m.data["data"]))
        elif m.topic == "/tandem/mode":
            modes.append(m.data["mode"])
        elif m.topic == "/tandem/events":
            events.append(f"{m.data['t_s']:.3f} {m.data['severity']}: {m.data['text']}")
    meta = rec.metadata
    return {"driver": meta.get("driver"), "scenario": meta.get("scenario"), "controller": meta.get("controller"),
            "gains": meta.get("gains"), "flight_s": round(ticks[-1] - ticks[0], 3) if ticks else 0.0,
            "ticks": len(ticks), "bytes": path.stat().st_size, "truncated": rec.truncated,
            "messages": dict(sorted(counts.items())), "modes": modes, "events": events,
            "output_sha256": {k: h.hexdigest() for k, h in sorted(hashes.items())}}


def regenerate(out_dir: Path, names=None) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {}
    for name, record in GOLDENS.items():
        if names and name not in names:
            continue
        path = out_dir / name
        record(path)
        summary[name] = summarize(path)
        print(f"{path}: {summary[name]['bytes']} bytes, {summary[name]['ticks']} ticks, "
              f"{summary[name]['flight_s']} s", file=sys.stderr)
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.replay.regen", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true",
                    help="record into a temporary folder and compare the summaries with golden/summary.json")
    ap.add_argument("--only", action="append", default=None, metavar="NAME", choices=list(GOLDENS),
                    help="only this recording (repeatable)")
    args = ap.parse_args(argv)
    summary_path = GOLDEN / "summary.json"
    old = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    if args.check:
        with tempfile.TemporaryDirectory() as d:
            new = regenerate(Path(d), args.only)
        changed = {n: d for n in new if (d := _differences(_comparable(old.get(n, {})), _comparable(new[n])))}
        for n, lines in changed.items():
            print(f"{n}: differs from golden/summary.json", file=sys.stderr)
            for line in lines:
                print(f"  {line}", file=sys.stderr)
        return 1 if changed else 0
    new = regenerate(GOLDEN, args.only)
    merged = {**old, **new}
    summary_path.write_text(json.dumps(merged, indent=1, sort_keys=True) + "\n")
    print(f"{summary_path}: review with `git diff {summary_path.relative_to(HERE.parents[1])}`", file=sys.stderr)
    return 0


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """What a reviewer reads: each summary entry that changed, `key: old -> new` (a dict entry
    per sub-key)."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        else:
            out.append(f"{prefix}{key}: {a!r} -> {b!r}")
    return out


def _comparable(s: dict) -> dict:
    return {k: v for k, v in s.items() if k != "bytes"}     # the size moves with the software version string


if __name__ == "__main__":
    sys.exit(main())
