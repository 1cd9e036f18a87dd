"""benchmarks/inprocess_speed.py --split: where an in-process flight's time goes."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from onboard.node import OnboardNode
from sim_vehicle.flights.runner import VehicleSide

_spec = importlib.util.spec_from_file_location(
    "inprocess_speed", Path(__file__).resolve().parents[2] / "benchmarks" / "inprocess_speed.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_the_split_adds_up_and_leaves_the_classes_as_they_were():
    before = {a: getattr(OnboardNode, a) for a in ("receive_vehicle", "receive_mocap", "tick", "idle")}
    before.update({f"side.{a}": getattr(VehicleSide, a) for a in ("step", "_run", "uplink")})
    sp = bench.split("hinf-quat-attitude", "nominal")
    after = {a: getattr(OnboardNode, a) for a in ("receive_vehicle", "receive_mocap", "tick", "idle")}
    after.update({f"side.{a}": getattr(VehicleSide, a) for a in ("step", "_run", "uplink")})
    assert after == before
    # every part measured and none over-corrected for the timers' cost (the runner's is what
    # is left of the whole flight)
    assert 0 < sp["node_s"] < sp["total_s"] and 0 < sp["vehicle_side_s"] < sp["total_s"]
    assert sp["runner_s"] > 0 and sp["timer_cost_s"] > 0
    # 50 Hz control ticks (each with its idle), 100 Hz IMU and 50 Hz Vicon deliveries at least
    duration_s = bench.load_scenario("hinf-quat-attitude").duration_s
    assert sp["node_calls"] > 5 * 50 * duration_s
    # the side's time taken per run: at each tick its instant (step), the instants up to the next
    # tick (run_before) and the uplink
    assert sp["vehicle_side_calls"] > 3 * 50 * duration_s
    assert sp["node_ceiling_realtime"] == duration_s / sp["node_s"]
    by_input = sp["node_calls_by_input"]
    assert set(by_input) == {"receive_vehicle", "receive_mocap", "tick", "idle"}
    assert by_input["tick"] == by_input["idle"] and sum(by_input.values()) == sp["node_calls"]
    assert by_input["receive_vehicle"] > 1.8 * by_input["receive_mocap"]      # 100 Hz IMU, 50 Hz Vicon
    assert all(sp["node_us_per_call"][k] > 0 for k in ("receive_vehicle", "receive_mocap", "tick"))
