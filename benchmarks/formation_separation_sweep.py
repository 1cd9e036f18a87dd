"""Separation from truth over every formation scenario and condition (the separation guard's
requirement: never closer than the scenario's min_separation_m, docs/formation.md §3.1).

    python benchmarks/formation_separation_sweep.py [--scenarios A,B] [--conditions C,D] [--json FILE]

Flies `sim_vehicle.flights.team.fly_team_in_process` for every scenario with a [formation] table ×
conditions (default nominal, disturbed, leader-disturbed, plus30, minus30) and prints, per cell,
the smallest truth distance between any two vehicles after take-off (the smallest of the
followers' `formation.min_separation_m`), the scenario's min_separation_m, and the distance
RMSE after capture of the worst follower. Exit status 1 if a cell is below its
min_separation_m. In process, one flight at a time.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tqdm import tqdm  # noqa: E402

from sim_vehicle.experiments.scenario import SCENARIO_DIR, load_scenario  # noqa: E402
from sim_vehicle.flights.team import fly_team_in_process  # noqa: E402

CONDITIONS = ("nominal", "disturbed", "leader-disturbed", "plus30", "minus30")


def formation_scenarios() -> list[str]:
    out = []
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        try:
            sc = load_scenario(path.stem)
        except Exception:           # a file that is not a flyable scenario (e.g. sitl.toml)
            continue
        if sc.formation is not None:
            out.append(path.stem)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", help="comma-separated (default: every scenario with a [formation])")
    ap.add_argument("--conditions", default=",".join(CONDITIONS))
    ap.add_argument("--json", help="write the cells here")
    args = ap.parse_args(argv)
    names = args.scenarios.split(",") if args.scenarios else formation_scenarios()
    conditions = args.conditions.split(",")
    cells = []
    wall0 = time.perf_counter()
    for name, cond in tqdm([(n, c) for n in names for c in conditions], desc="flights", unit="flight"):
        sc = load_scenario(name)
        if cond not in sc.conditions:
            cells.append({"scenario": name, "condition": cond, "skipped": "no such condition"})
            continue
        try:
            res = fly_team_in_process(sc, cond)
        except Exception as exc:     # a flight that cannot be flown is a cell too, with the reason
            cells.append({"scenario": name, "condition": cond, "error": f"{type(exc).__name__}: {exc}"})
            continue
        js = res.to_json()["vehicles"]
        fol = [v["formation"] for v in js.values() if v.get("role") == "follower"]
        cells.append({"scenario": name, "condition": cond, "required_m": sc.formation.min_separation_m,
                      "min_separation_m": min(f["min_separation_m"] for f in fol),
                      "worst_distance_rmse_m": max(f["distance_rmse_after_capture_m"] for f in fol),
                      "guard_steps": sum(f.get("separation_guard_steps", 0) for f in fol)})
    wall = time.perf_counter() - wall0
    bad = 0
    print(f"\n{'scenario':28s} {'condition':17s} {'min sep m':>9s} {'req m':>6s} {'worst RMSE m':>12s} {'guard':>6s}")
    for c in cells:
        if "skipped" in c:
            print(f"{c['scenario']:28s} {c['condition']:17s} n/a ({c['skipped']})")
            continue
        if "error" in c:
            bad += 1
            print(f"{c['scenario']:28s} {c['condition']:17s} ERROR {c['error']}")
            continue
        ok = c["min_separation_m"] >= c["required_m"]
        bad += not ok
        print(f"{c['scenario']:28s} {c['condition']:17s} {c['min_separation_m']:9.3f} {c['required_m']:6.2f} "
              f"{c['worst_distance_rmse_m']:12.4f} {c['guard_steps']:6d}{'' if ok else '  VIOLATED'}")
    print(f"{len(cells)} flights in {wall:.0f} s wall; {bad} cell(s) below min_separation_m or failed")
    if args.json:
        Path(args.json).write_text(json.dumps({"cells": cells, "wall_s": wall}, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
