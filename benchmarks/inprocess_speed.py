"""How fast a whole in-process flight runs: wall time, realtime factor, physics steps/s.

    python benchmarks/inprocess_speed.py [--runs N] [--scenario NAME ...] [--all] [--split] [--json FILE]

Flies `fly_in_process(load_scenario(name), condition)` — the real plant, the emulated
HLP/LLP firmware, the byte link, the Vicon emulator, the AscTec codec and the onboard node
on a simulated clock — `--runs` times per scenario (default 3). One extra warm-up flight
comes first and is not timed: it compiles the numba kernels or loads their on-disk cache.
Reports the best and the median of the timed runs. The best is the number to compare
(other load on the machine only ever makes a run slower), so on a shared machine use
more runs (e.g. --runs 5).

Wall time is the whole fly_in_process call (set-up included: what a user waits for); the
realtime factor is path duration / that wall time. The runner's own `realtime_factor`
(results JSON) times only its event loop; it is in the JSON as `realtime_loop_best`.
Physics steps/s counts the plant's 1 ms steps over the whole simulated time.

`--split` flies once more per scenario with a timer around each call the runner makes into
the onboard node (its inputs and its control tick) and into the vehicle side (plant,
firmware, serial-link and Vicon emulation), and says how the flight's time divides between
them and the runner's own loop (the timers' own cost, calibrated, taken off). The node's
share bounds what compiling the vehicle side alone can give: `node ceiling` is the
realtime factor if everything but the node cost nothing.

Requirement (README, DESIGN.md §8): in-process runs at least 50× faster than real time at
1 kHz physics on a 2-core machine, with margin. The target is 150×: a robustness campaign's
cost is this flight (docs/results.md, "In-process speed").
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_vehicle.flights.runner import fly_in_process  # noqa: E402
from sim_vehicle.experiments.scenario import load_scenario  # noqa: E402

DEFAULT_SCENARIOS = ("hinf-quat-path1",)
ALL_SCENARIOS = ("hinf-quat-path1", "hinf-quat-attitude", "exp-circle")
REQUIRED_REALTIME = 50.0
TARGET_REALTIME = 150.0
PHYSICS_DT_S = 0.001


def measure(name: str, condition: str, runs: int) -> dict:
    scenario = load_scenario(name)
    fly_in_process(scenario, condition)                  # warm-up: numba compile / cache load
    walls, loops, sims, cpus = [], [], [], []
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        result = fly_in_process(scenario, condition)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        loops.append(result.wall_s)
        # Simulated time: the whole flight from t = 0 (start-up before the path included),
        # which is what the plant integrated at 1 kHz.
        rec = result.vehicles[0].record
        sims.append(float(rec.t_s[-1]) + result.vehicles[0].path_t0_s)
    sim_s = sims[0]
    best, median = min(walls), statistics.median(walls)
    return {
        "scenario": name, "condition": condition, "runs": runs,
        "duration_s": scenario.duration_s,       # path time (what results.json calls duration)
        "simulated_s": sim_s,
        "wall_s": walls,
        "wall_best_s": best, "wall_median_s": median,
        "wall_loop_s": loops,
        # Same definition as results.json's realtime_factor: path duration / wall.
        "realtime_best": scenario.duration_s / best,
        "realtime_median": scenario.duration_s / median,
        "realtime_loop_best": scenario.duration_s / min(loops),
        # CPU time of this process: on a shared machine less disturbed by the others' load
        # than the wall time (not free of it: a busy sibling hyperthread slows every cycle).
        "cpu_s": cpus, "cpu_best_s": min(cpus),
        "realtime_cpu_best": scenario.duration_s / min(cpus),
        "realtime_simulated_best": sim_s / best,
        "physics_steps_per_s_best": sim_s / PHYSICS_DT_S / best,
    }


def split(name: str, condition: str) -> dict:
    """One more flight with every runner → node and runner → vehicle-side call timed
    (exclusive: the node's inputs are delivered from inside the vehicle side's runs of instants)."""
    from onboard.node import OnboardNode
    from sim_vehicle.flights.runner import VehicleSide

    clock = time.perf_counter
    per_input: dict[str, list] = {}      # node entry point -> [seconds, calls]
    vehicle = [0.0, 0]                   # the vehicle side's own [seconds, calls]
    in_step = [0.0]                      # node time spent inside the vehicle side's current run

    def node_call(f):
        mine = per_input.setdefault(f.__name__, [0.0, 0])

        def timed(*args):
            t0 = clock()
            r = f(*args)
            dt = clock() - t0
            in_step[0] += dt
            mine[0] += dt
            mine[1] += 1
            return r
        return timed

    def vehicle_call(f):
        def timed(*args):
            in_step[0] = 0.0
            t0 = clock()
            r = f(*args)
            vehicle[0] += clock() - t0 - in_step[0]
            vehicle[1] += 1
            return r
        return timed

    # what one timer costs: a timed no-op against a bare one (taken off every timed call)
    def nop(*args):
        return None
    n, timed_nop = 200_000, node_call(nop)
    t0 = clock()
    for _ in range(n):
        nop(1)
    bare = clock() - t0
    t0 = clock()
    for _ in range(n):
        timed_nop(1)
    per_call = max((clock() - t0 - bare) / n, 0.0)
    per_input.clear()

    patched = [(OnboardNode, a, node_call) for a in ("receive_vehicle", "receive_mocap", "tick", "idle")]
    # _run: the side's instants, one (step) or a run of them between two ticks (run_before)
    patched += [(VehicleSide, "_run", vehicle_call), (VehicleSide, "uplink", vehicle_call)]
    originals = [(cls, attr, getattr(cls, attr)) for cls, attr, _ in patched]
    scenario = load_scenario(name)
    for cls, attr, wrap in patched:
        setattr(cls, attr, wrap(getattr(cls, attr)))
    try:
        t0 = clock()
        fly_in_process(scenario, condition)
        wall = clock() - t0
    finally:
        for cls, attr, original in originals:
            setattr(cls, attr, original)
    node_calls = sum(k for _, k in per_input.values())
    node = sum(t for t, _ in per_input.values()) - node_calls * per_call
    # the node's timers ran inside the vehicle side's runs: their cost is in that time too
    vehicle_s = vehicle[0] - (vehicle[1] + node_calls) * per_call
    total = wall - (node_calls + vehicle[1]) * per_call
    return {"total_s": total, "node_s": node, "vehicle_side_s": vehicle_s, "runner_s": total - node - vehicle_s,
            "node_calls": node_calls, "vehicle_side_calls": vehicle[1], "timer_cost_s": per_call,
            "node_ceiling_realtime": scenario.duration_s / node,
            # what one call of each node input costs, and how many a flight makes
            "node_us_per_call": {k: max(1e6 * (t / n - per_call), 0.0) for k, (t, n) in per_input.items() if n},
            "node_calls_by_input": {k: n for k, (_, n) in per_input.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="timed runs per scenario after the warm-up (default 3)")
    ap.add_argument("--scenario", action="append", help=f"scenario name (repeatable; default {DEFAULT_SCENARIOS[0]})")
    ap.add_argument("--all", action="store_true", help=f"fly {', '.join(ALL_SCENARIOS)}")
    ap.add_argument("--condition", default="nominal", help="condition (default nominal)")
    ap.add_argument("--split", action="store_true",
                    help="also say how a flight's time divides between the onboard node, the vehicle side and the runner")
    ap.add_argument("--json", metavar="FILE", help="also write the numbers as JSON ('-' = stdout)")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error("--runs must be >= 1")
    names = ALL_SCENARIOS if args.all else tuple(args.scenario or DEFAULT_SCENARIOS)

    print(f"in-process flight speed — python {platform.python_version()}, {platform.machine()}, "
          f"{args.runs} timed run(s) after one warm-up, condition {args.condition}")
    print(f"{'scenario':<20} {'path s':>7} {'sim s':>7} {'wall best':>10} {'wall med':>9} "
          f"{'RT best':>8} {'RT med':>7} {'steps/s':>10} {'RT cpu':>7}")
    rows, ok = [], True
    for name in names:
        r = measure(name, args.condition, args.runs)
        rows.append(r)
        ok &= r["realtime_best"] >= REQUIRED_REALTIME
        print(f"{name:<20} {r['duration_s']:>7.1f} {r['simulated_s']:>7.2f} {r['wall_best_s']:>9.3f}s "
              f"{r['wall_median_s']:>8.3f}s {r['realtime_best']:>7.1f}x {r['realtime_median']:>6.1f}x "
              f"{r['physics_steps_per_s_best']:>10,.0f} {r['realtime_cpu_best']:>6.1f}x")
        if args.split:
            r["split"] = sp = split(name, args.condition)
            tot = sp["total_s"]
            print(f"{'':<20} split of one more flight ({tot:.3f}s): node {sp['node_s']:.3f}s "
                  f"({100 * sp['node_s'] / tot:.0f} %), vehicle side {sp['vehicle_side_s']:.3f}s "
                  f"({100 * sp['vehicle_side_s'] / tot:.0f} %), runner {sp['runner_s']:.3f}s "
                  f"({100 * sp['runner_s'] / tot:.0f} %); node ceiling {sp['node_ceiling_realtime']:.0f}x")
            print(f"{'':<20} node per call: " + ", ".join(
                f"{k} {us:.1f} us x {sp['node_calls_by_input'][k]}" for k, us in sp["node_us_per_call"].items()))
    print(f"load average {os.getloadavg()[0]:.1f}; RT cpu = path duration / the process' CPU time")
    print(f"realtime factor = path duration / wall time; requirement ≥ {REQUIRED_REALTIME:g}x, "
          f"target ≥ {TARGET_REALTIME:g}x")
    if args.json:
        doc = {"python": platform.python_version(), "machine": platform.machine(),
               "required_realtime": REQUIRED_REALTIME, "target_realtime": TARGET_REALTIME, "results": rows}
        text = json.dumps(doc, indent=2)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
