"""How fast lock-step flights over real processes run, beside the same flight in process.

    python benchmarks/lockstep_speed.py [--runs N] [--scenario NAME ...] [--json FILE]

For each scenario (default hinf-quat-path1 and the five-vehicle exp-formation-helix-team):
the in-process flight (runner / team loop) and `fly --processes` on the lock-step clock at
`--speedup max` (sim_vehicle/flights/lockstep.py: one serve and one onboard per vehicle, the
team radio in the master). Printed per flight: the realtime factor (simulated s / wall s of
the flight loop; the lock-step one excludes the processes' start-up, printed apart), and
the CPU seconds all processes spent per simulated second (self + children; for lock-step
from /proc over the flight loop only, start-up excluded) —
the figure that does not depend on what else the machine runs. Best of `--runs` (default 1;
other load only ever makes a run slower). Targets (issue 12): hinf-quat-path1 ≥ 20×,
exp-formation-helix-team ≥ 3× on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_vehicle.experiments.scenario import load_scenario  # noqa: E402

DEFAULT_SCENARIOS = ("hinf-quat-path1", "exp-formation-helix-team")
TARGETS = {"hinf-quat-path1": 20.0, "exp-formation-helix-team": 3.0}


def _cpu() -> float:
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def in_process(sc) -> dict:
    from sim_vehicle.flights.team import fly_scenario_in_process
    cpu0 = _cpu()
    r = fly_scenario_in_process(sc)
    cpu = _cpu() - cpu0
    sim = sc.duration_s
    return {"realtime_factor": sim / r.wall_s, "wall_s": r.wall_s, "cpu_s_per_sim_s": cpu / sim}


def lockstep(sc) -> dict:
    from sim_vehicle.flights.processes import fly_lockstep
    r = fly_lockstep(sc, log=lambda s: None)
    cpu = r.clock["cpu_s"]        # the flight loop's, start-up excluded (every process, /proc)
    sim = r.clock["sim_s"]
    return {"realtime_factor": sim / r.wall_s, "wall_s": r.wall_s, "startup_s": r.clock["startup_s"],
            "cpu_s_per_sim_s": cpu / sim, "processes": 2 * len(sc.vehicles), "pauses": r.clock["pauses"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--scenario", action="append", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = {"cpus": os.cpu_count(), "load_avg_1min": os.getloadavg()[0], "flights": {}}
    for name in args.scenario or DEFAULT_SCENARIOS:
        sc = load_scenario(name)
        best = {}
        for kind, fn in (("in_process", in_process), ("lockstep", lockstep)):
            runs = [fn(sc) for _ in range(max(1, args.runs))]
            best[kind] = max(runs, key=lambda r: r["realtime_factor"])
        out["flights"][name] = best
        ip, ls = best["in_process"], best["lockstep"]
        print(f"{name:28s} in-process {ip['realtime_factor']:6.1f}x ({ip['cpu_s_per_sim_s']:.3f} CPU s/sim s)   "
              f"lock-step processes {ls['realtime_factor']:6.1f}x ({ls['cpu_s_per_sim_s']:.3f} CPU s/sim s, "
              f"{ls['processes']} processes, start-up {ls['startup_s']:.1f} s)   target >= {TARGETS.get(name, 0):g}x",
              flush=True)
    print(f"machine: {out['cpus']} CPUs, 1-min load average {out['load_avg_1min']:.1f} at the end")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
