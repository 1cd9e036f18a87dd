"""`sim_vehicle fly --record`: an in-process vehicle's onboard node recorded to MCAP
(onboard/recording). One call per vehicle wraps its node; the flight runs as before.

The metadata hold, besides what rebuilds the node, the scenario (its TOML text), condition
and seed and the plant's initial state, which is what `sim_vehicle refly` starts from.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from onboard.recording.metadata import node_metadata
from onboard.recording.wrappers import RecordingNode
from onboard.recording.writer import Recorder


def scenario_metadata(scenario, condition: str, seed) -> dict:
    try:
        toml_text = Path(scenario.file).read_text()
    except (OSError, TypeError, AttributeError):   # a scenario not from a file: its name is still recorded
        toml_text = None
    link = scenario.mavlink_link
    return {"scenario": scenario.name, "scenario_toml": toml_text, "condition": condition, "seed": seed,
            "iterations": scenario.iterations,
            "mavlink_link": dataclasses.asdict(link) if dataclasses.is_dataclass(link) else None}


def record_vehicle(sim, path, scenario, condition: str, seed=None, *, team=None, follower=None,
                   scenario_source: str | None = None, autopilot: dict | None = None) -> RecordingNode:
    """Wrap `sim.node` (a runner.VehicleSim) in a RecordingNode writing `path`; returns it.
    `scenario_source`: the name or file the scenario was loaded from (default its name);
    `autopilot`: the metadata of the vehicle's autopilot (metadata.autopilot_metadata), which
    the caller wraps in a RecordingAutopilot on the returned node's recorder."""
    spec = scenario.vehicles[[v.id for v in scenario.vehicles].index(sim.spec.id)]
    if Path(path).is_dir():
        path = team_paths(path, [spec.id])[spec.id]          # --record DIR of one vehicle
    meta = node_metadata("sim_vehicle fly", spec.id, spec.airframe_path, scenario.path, spec.controller, spec.gains,
                         rate_hz=scenario.control_rate_hz, imu_period_ms=scenario.imu.period_ms,
                         controller_options=scenario.options_for(spec), team=team, follower=follower,
                         **scenario_metadata(scenario, condition, seed),
                         initial_state=[float(v) for v in sim.x_view])
    if scenario_source is not None:
        meta["scenario_source"] = scenario_source
    if autopilot is not None:
        meta["autopilot"] = autopilot
    x = sim.x_view
    sim.node = RecordingNode(sim.node, Recorder(path, meta), truth=lambda: x)
    return sim.node


def team_paths(record_dir, vehicle_ids) -> dict:
    """`--record DIR` of a team: DIR/vehicle<ID>.mcap, one file per vehicle."""
    d = Path(record_dir)
    return {vid: d / f"vehicle{vid}.mcap" for vid in vehicle_ids}
