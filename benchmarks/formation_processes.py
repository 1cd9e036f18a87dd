"""Formation flights over real processes, in real time: what the team keeps, what the host takes.

    python benchmarks/formation_processes.py [--runs 2] [--scenario NAME ...] [--json FILE]

Flies each scenario with `sim_vehicle fly --processes` (a `serve` and an `onboard` process per
vehicle, ODOMETRY + POSITION_TARGET over loopback UDP through the team hub, the stall probe
beside them) `--runs` times and prints per run and follower the distance RMSE and maximum
after capture, the capture time and leader timeouts, and per vehicle the missed control
deadlines: all of them, those a stall of the host explains (the CPU the onboard woke on stood
still for all but one period of the lateness, sim_vehicle/flights/stall_probe.py) and the rest; and
the control step's p99. Defaults: the leader + follower scenarios the issue names and the
five-vehicle star and chain.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_vehicle.flights.processes import fly_team_processes  # noqa: E402
from sim_vehicle.experiments.scenario import load_scenario  # noqa: E402

SCENARIOS = ["hinf-quat-formation1", "exp-formation-helix", "exp-formation-helix-team", "exp-formation-helix-chain"]


def fly(name: str) -> dict:
    return fly_team_processes(load_scenario(name), "nominal").to_json()


def rows(name: str, run: int, result: dict) -> list[str]:
    out = []
    hs = result.get("host_stalls") or {}
    cpus = hs.get("cpus", {})
    stalled = " ".join(f"CPU{c} {f['stalled_s'] / hs['probed_s'] * 100:.1f} %" for c, f in cpus.items())
    out.append(f"{name} run {run}: {result['duration_s']:.1f} s flown in {result['wall_s']:.1f} s; "
               f"host stood still: {stalled or 'not probed'}")
    for vid, v in result["vehicles"].items():
        miss = v["deadline_misses"]
        host = v.get("deadline_misses_host_stall")
        step = v.get("control_step_ms") or {}
        line = (f"  vehicle {vid} {v['role']:>8}: missed deadlines {miss:4d} (host {host if host is not None else '—'}, "
                f"others {miss - host if host is not None else '—'}), step p99 {step.get('p99', float('nan')):.2f} ms")
        f = v.get("formation")
        if f:
            line += (f"; distance RMSE {f['distance_rmse_after_capture_m']:.4f} m, max "
                     f"{f['distance_max_error_after_capture_m']:.4f} m, captured {f['capture_time_s']} s, "
                     f"leader timeouts {f['leader_timeouts']}, min separation {f['min_separation_m']:.3f} m")
        out.append(line)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--scenario", action="append", help="scenario name (repeatable; default: the four above)")
    ap.add_argument("--json", help="write every run's results JSON here")
    args = ap.parse_args(argv)
    from tqdm import tqdm
    names = args.scenario or SCENARIOS
    runs = [(n, k) for n in names for k in range(1, args.runs + 1)]
    results = {}
    lines = []
    for name, k in tqdm(runs, desc="flights", unit="flight", file=sys.stderr):
        res = fly(name)
        results.setdefault(name, []).append(res)
        lines += rows(name, k, res)
    print("\n".join(lines))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
