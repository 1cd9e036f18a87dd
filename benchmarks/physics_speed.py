"""How fast the truth plant integrates: physics steps per second and the realtime factor.

    python benchmarks/physics_speed.py [--steps N] [--dt 0.001]

Runs the Hummingbird plant hovering with the d1 torque disturbance and force pulses on
(the in-loop work of a disturbed run; no floor, so that no step takes the cheap resting path), advancing in chunks of 1, 10 and 20 steps as the
in-process simulation does between firmware ticks. The first call compiles (or loads the
numba cache) and is not timed. Requirement (DESIGN.md §8, plant brief): ≥ 300k steps/s,
so that firmware, codecs and controller fit in a 50× realtime budget at 1 kHz.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from onboard.model.airframe import load_airframe  # noqa: E402
from sim_vehicle.vehicle.plant import Disturbances, ForcePulse, Plant, initial_state  # noqa: E402

CHUNKS = (1, 10, 20)
REQUIRED_STEPS_PER_S = 300_000


def measure(chunk: int, steps: int, dt_s: float) -> float:
    af = load_airframe()
    dist = Disturbances(force_pulses=[ForcePulse("z", -2.0, 10.0, 0.25), ForcePulse("x", 2.0, 20.0, 0.25),
                                      ForcePulse("y", 2.0, 30.0, 0.25)], torque="d1")
    plant = Plant(af, initial_state(af, position_m=(0.0, 0.0, 1.0), rotors="hover"), dt_s=dt_s,
                  disturbances=dist, ground_z_m=None)   # no floor: every step is a flight step
    cmd = np.full(4, af.hover_rotor_speed_rad_s)
    plant.advance(chunk, cmd)                      # compile / load the cache
    calls = max(1, steps // chunk)
    t0 = time.perf_counter()
    for _ in range(calls):
        plant.advance(chunk, cmd)
    elapsed = time.perf_counter() - t0
    return calls * chunk / elapsed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1_000_000, help="steps per chunk size (default 1e6)")
    ap.add_argument("--dt", type=float, default=0.001, help="physics step, s (default 0.001)")
    args = ap.parse_args(argv)
    print(f"plant physics speed — python {platform.python_version()}, {platform.machine()}, "
          f"dt = {args.dt * 1e3:g} ms, {args.steps:,} steps per case")
    print(f"{'chunk':>6} {'steps/s':>14} {'realtime x':>12}  requirement {REQUIRED_STEPS_PER_S:,} steps/s")
    ok = True
    for chunk in CHUNKS:
        rate = measure(chunk, args.steps, args.dt)
        passed = rate >= REQUIRED_STEPS_PER_S
        ok &= passed
        print(f"{chunk:>6} {rate:>14,.0f} {rate * args.dt:>12,.0f}  {'ok' if passed else 'BELOW'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
