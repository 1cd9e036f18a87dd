"""Compute time of one iLQR control step (onboard/control/ilqr.py): median and 99th percentile.

    python benchmarks/ilqr_step.py [--family path] [--steps N] [--json FILE]

The state sequence is flight-like: the controller itself flies `euler-path1` from its
start point ([2, 0, 0], 1 m below the path, yaw error π/6) on the truth plant at 50 Hz, so
the solves include the capture transient and the steady tracking. That flight is recorded
once with the default gains; then each iteration count (1 and 5, the thesis' cases) replays
the same (state, reference) sequence through a fresh controller and times every
compute() with perf_counter. One warm-up step first compiles or loads the numba kernels.

Requirement (task brief): one compute() with 5 iterations well under 5 ms at 50 Hz on a
2-core machine beside the simulator; target median ≤ 2 ms.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from onboard.control.ilqr import Ilqr, load_gains  # noqa: E402
from onboard.control.types import VehicleState  # noqa: E402
from onboard.guidance.paths import make_path  # noqa: E402
from onboard.model.airframe import load_airframe  # noqa: E402
from onboard.model.mixer import mix  # noqa: E402
from sim_vehicle.vehicle.plant import Plant, initial_state  # noqa: E402

REQUIRED_MS = 5.0
TARGET_MEDIAN_MS = 2.0


def flight_sequence(family: str, steps: int):
    af = load_airframe()
    path = make_path("euler-path1")
    ctrl = Ilqr(af, family)
    plant = Plant(af, initial_state(af, position_m=(2.0, 0.0, 0.0), rotors="hover"), ground_z_m=None)
    seq = []
    for _ in range(steps):
        x = plant.x.copy()
        st = VehicleState(t_s=plant.t_s, position_m=x[0:3], velocity_m_s=x[3:6], quaternion=x[6:10],
                          angular_velocity_rad_s=x[10:13])
        ref = path.reference(plant.t_s)
        seq.append((st, ref))
        cmd = ctrl.compute(st, ref)
        plant.advance(20, mix(cmd.thrust_n, cmd.torque_body_nm, af))
    return af, seq


def measure(af, seq, gains) -> dict:
    ctrl = Ilqr(af, gains)
    ctrl.compute(*seq[0])            # warm-up (numba compile / cache load)
    ctrl.reset()
    times = []
    for st, ref in seq:
        t0 = time.perf_counter()
        ctrl.compute(st, ref)
        times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1e3
    return {"iterations": gains.iterations, "horizon_steps": gains.horizon_steps, "dt_s": gains.dt_s,
            "steps": len(times), "median_ms": float(statistics.median(ms)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--family", default="path", help="gain family of configs/gains/ilqr.toml (default path)")
    ap.add_argument("--steps", type=int, default=500, help="control steps (50 Hz) to replay (default 500 = 10 s)")
    ap.add_argument("--json", metavar="FILE", help="also write the numbers as JSON ('-' = stdout)")
    args = ap.parse_args(argv)
    if args.steps < 2:
        ap.error("--steps must be >= 2")
    base = load_gains(args.family)
    af, seq = flight_sequence(args.family, args.steps)
    print(f"iLQR step time — python {platform.python_version()}, {platform.machine()}, family {args.family}, "
          f"N = {base.horizon_steps} × {base.dt_s * 1e3:g} ms, {args.steps} steps of euler-path1")
    print(f"{'iterations':>10} {'median ms':>10} {'p99 ms':>8} {'max ms':>8}")
    rows, ok = [], True
    for it in (1, 5):
        r = measure(af, seq, dataclasses.replace(base, iterations=it))
        rows.append(r)
        ok &= r["p99_ms"] < REQUIRED_MS
        print(f"{it:>10} {r['median_ms']:>10.3f} {r['p99_ms']:>8.3f} {r['max_ms']:>8.3f}")
    print(f"requirement: 5 iterations < {REQUIRED_MS:g} ms (p99); target median ≤ {TARGET_MEDIAN_MS:g} ms")
    if args.json:
        doc = {"python": platform.python_version(), "machine": platform.machine(), "family": args.family,
               "required_ms": REQUIRED_MS, "target_median_ms": TARGET_MEDIAN_MS, "results": rows}
        text = json.dumps(doc, indent=2)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
