"""Compile (or load) every numba kernel once, before the suite starts: `make test` runs it.

The kernels are cached on disk (``@njit(cache=True)``), but a fresh clone has no cache yet, and
the suite's workers and their SITL processes would each compile the same kernels at the same
moment (measured on 2 cores: the first run of a fresh clone took 44 s longer than the next).
A short in-process flight of every controller, in attitude and in path mode, and one formation
calls each kernel with the types a flight uses, so that every later process loads it instead.

    python -m tests.support.warm_kernels
"""

from __future__ import annotations

import dataclasses
import sys
import time

SCENARIOS = ("hinf-quat-path1", "hinf-euler-path1", "ibs-quat-path1", "ibs-euler-path1", "lqr-path1",
             "ilqr-path1", "hinf-quat-attitude", "pd2-quat-attitude", "hinf-quat-formation1")
FLIGHT_S = 0.5


def main() -> int:
    from sim_vehicle.experiments.scenario import load_scenario
    from sim_vehicle.flights.team import fly_scenario_in_process
    t0 = time.perf_counter()
    for name in SCENARIOS:
        sc = dataclasses.replace(load_scenario(name), duration_s=FLIGHT_S)
        fly_scenario_in_process(sc)
    print(f"numba kernels ready ({len(SCENARIOS)} short flights, {time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
