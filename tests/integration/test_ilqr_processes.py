"""iLQR inside the real `onboard` process at 50 Hz (Section 6.3), beside the SITL vehicle.

Five iterations of the linearise / backward-recursion / roll-out loop per control step, in
real time on the pseudo-terminal link: the flight must track and the control step's own
compute time must stay far below the 20 ms period (median ≈ 1 ms, benchmarks/ilqr_step.py).

Deadline misses (a control step started more than one period late) are the goal to keep at
zero, but on a 2-core VM the hypervisor deschedules the whole guest for 20–260 ms now and
then: measured on the same host, 12 s flights of the H∞ law — 8 µs per step — miss 2–9
deadlines, as many as the iLQR (docs/results.md, "Real processes"); running the loop under
SCHED_FIFO made it no better; under the whole test suite's load a run misses up to ≈ 3 %
and the host's preemption pushes the steps' p99 past 10 ms. So the test asserts what the law
controls — a median step far below the period — allows at most 5 % late steps, flies again
(up to ATTEMPTS times, each printed) when a stall spoils a run, and the benchmark and the
results page report the counts.
"""

from __future__ import annotations

import re

import pytest

from sim_vehicle.flights.processes import fly_lockstep
from sim_vehicle.flights.runner import fly_in_process
from sim_vehicle.experiments.scenario import SCENARIO_DIR, load_scenario

pytestmark = pytest.mark.processes

DURATION_S = 12.0


def test_ilqr_five_iterations_in_the_onboard_process_flies_the_in_process_flight(tmp_path):
    """On the lock-step clock (sim_vehicle/flights/lockstep.py) no deadline can be missed and
    the host's stalls cannot touch the flight: the processes fly exactly the in-process flight,
    and the control step's own compute time — measured in the onboard process — shows the
    law's ~1 ms (the real-time figures: benchmarks/ilqr_step.py, docs/results.md)."""
    text = (SCENARIO_DIR / "ilqr-path2.toml").read_text()
    text = re.sub(r"^duration_s = .*$", f"duration_s = {DURATION_S}", text, flags=re.M)
    path = tmp_path / "ilqr-path2-short.toml"
    path.write_text(text)
    sc = load_scenario(str(path)).with_iterations(5)
    v = fly_lockstep(sc, "nominal", work_dir=tmp_path / "run").to_json()["vehicles"]["1"]
    ref = fly_in_process(sc, "nominal").to_json()["vehicles"]["1"]
    step = v["control_step_ms"]
    after = v["rmse_after_capture"]
    print(f"control step median {step['median']:.2f} ms p99 {step['p99']:.2f} ms max {step['max']:.2f} ms, "
          f"after-capture RMSE x {after['x_m']:.4f} y {after['y_m']:.4f} z {after['z_m']:.4f} m")
    assert step["steps"] > 0.9 * 50 * DURATION_S
    assert v["deadline_misses"] == 0 and v["link"]["command_timeouts"] == 0 and v["link"]["frames_bad"] == 0
    assert max(after["x_m"], after["y_m"], after["z_m"]) < 0.15
    for key in ("rmse", "rmse_after_capture", "max_abs_error_after_capture", "link", "caught_s", "events"):
        assert v[key] == ref[key], key
    # The law itself takes ~1 ms (benchmarks/ilqr_step.py): the median step must show it.
    assert step["median"] < 5.0
