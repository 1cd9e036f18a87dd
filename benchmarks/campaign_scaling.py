"""How a campaign scales on Dask: 1 vs 2 local workers, and Dask's overhead against a bare loop.

    python benchmarks/campaign_scaling.py [--flights 200] [--scenario hinf-quat-path1]
                                          [--duration-s 40] [--json FILE]

Builds a campaign of `--flights` flights of one scenario (a grid over the `seed` replicate,
so each flight has its own noise and all cost the same) and flies it three ways:

1. **bare loop**: `campaign.fly_row` over the design in this process, nothing else;
2. **Dask, 1 worker**: the sweep's own path — `campaign.fan_out` on a LocalCluster of one
   single-threaded worker process, rows through the RowWriter into a parquet dataset;
3. **Dask, 2 workers**: the same with two.

Each Dask time includes starting and stopping the cluster (what a user waits for); the
cluster start alone is reported beside it. Speed-up = (1 worker) / (2 workers); overhead =
(1 worker − bare loop) / bare loop. Requirements (issue 14): speed-up ≥ 1.8, overhead ≤ 5 %.
Beside the wall times it reports CPU seconds — the workers' (flights and Dask's own threads)
and the client's against the bare loop's — which a shared machine's load disturbs far less:
the CPU overhead of Dask for the same flights; and the CPU of the threads that flew the
flights alone (`time.thread_time` around each `fly_row`), which says whether a flight itself
costs more inside a worker than in a plain process. Every way flies the same rows: the script
checks that their figures are identical.

The machine's load changes all three: run it on an idle machine, or compare the numbers of
one run only, and read the load average printed with them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_vehicle.experiments import campaign as cp  # noqa: E402


def _design(scenario: str, flights: int, duration_s: float | None, tmp: Path):
    text = (f'[campaign]\nname = "scaling"\nseed = 1\nbatch_rows = 32\n'
            f'success = {{ rmse_after_capture_m = 0.05 }}\n[factors]\nscenario = ["{scenario}"]\n'
            f'seed = {list(range(1, flights + 1))}\n')
    if duration_s is not None:
        text += f"duration_s = {duration_s!r}\n"
    path = tmp / "scaling.toml"
    path.write_text(text)
    camp = cp.load_campaign(path)
    return camp, cp.expand(camp)


def _figures(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in sorted(r.items()) if k != "wall_s"} for r in sorted(rows, key=lambda r: r["row"])]


def _same(a: list[dict], b: list[dict]) -> bool:
    def eq(x, y):
        return x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
    return len(a) == len(b) and all(ra.keys() == rb.keys() and all(eq(ra[k], rb[k]) for k in ra)
                                    for ra, rb in zip(a, b))


def timed_fly_row(spec: dict, settings: dict) -> tuple[dict, float]:
    """fly_row and the CPU seconds of the thread that flew it: the flight's own cost, apart
    from whatever else its process (a worker's event loop) spends."""
    c0 = time.thread_time()
    row = cp.fly_row(spec, settings)
    return row, time.thread_time() - c0


def bare_loop(design, settings) -> tuple[float, float, list[dict], float]:
    t0, c0 = time.perf_counter(), time.process_time()
    out = [timed_fly_row(spec, settings) for spec in design]
    return (time.perf_counter() - t0, time.process_time() - c0, [r for r, _ in out],
            sum(c for _, c in out))


def _warm(design0, settings):
    def warm():
        cp.fly_row(design0, settings)     # imports, numba cache load, scenario cache: as the bare loop's warm-up
    return warm


def dask_run(design, settings, workers: int, out: Path, batch: int | None = None) -> dict:
    """Times of the sweep's path on `workers`: the whole (cluster start and stop included),
    the cluster start (with each worker's warm-up flight), and the flights alone (from the
    warmed cluster to the last row)."""
    started = {}
    t0 = time.perf_counter()
    writer = cp.RowWriter(out / "results.parquet", 32)

    def announce(_msg: str) -> None:
        started["t"] = time.perf_counter()
    cpu = {}

    def hook(client, phase: str) -> None:
        # CPU seconds of every worker process (flights + Dask's own threads) and of this client
        cpu[phase] = (sum(client.run(time.process_time).values()), time.process_time())
    t_last = t0
    flight_cpu = 0.0
    for _spec, (row, cpu_s) in cp.fan_out(timed_fly_row, design, workers=workers, args=(settings,),
                                          in_process=False, announce=announce, batch=batch,
                                          warmup=_warm(design[0], settings), client_hook=hook):
        writer.add(row)
        flight_cpu += cpu_s
        t_last = time.perf_counter()
    writer.flush()
    t_end = time.perf_counter()
    return {"wall_s": t_end - t0, "start_s": started["t"] - t0, "flights_s": t_last - started["t"],
            "stop_s": t_end - t_last,
            "cpu_workers_s": cpu["end"][0] - cpu["start"][0], "cpu_client_s": cpu["end"][1] - cpu["start"][1],
            "cpu_flights_s": flight_cpu,
            "rows": cp.read_results(out).to_pylist()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=200)
    ap.add_argument("--scenario", default="hinf-quat-path1")
    ap.add_argument("--duration-s", type=float, default=None, help="override the scenario's length")
    ap.add_argument("--json", default=None, metavar="FILE")
    ap.add_argument("--batch", type=int, default=None, metavar="N",
                    help="flights per Dask task (default: the sweep's choice, campaign.task_batch)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        camp, design = _design(args.scenario, args.flights, args.duration_s, tmp)
        settings = cp.settings_of(camp)
        cp.fly_row(design[0], settings)          # numba compile / cache load, scenario cache: not timed
        load0 = os.getloadavg()
        t_bare, cpu_bare, rows_bare, cpu_bare_flights = bare_loop(design, settings)
        d1 = dask_run(design, settings, 1, tmp / "w1", args.batch)
        d2 = dask_run(design, settings, 2, tmp / "w2", args.batch)
        load1 = os.getloadavg()
    same = _same(_figures(rows_bare), _figures(d1.pop("rows"))) and _same(_figures(rows_bare), _figures(d2.pop("rows")))
    res = {"python": platform.python_version(), "cpus": os.cpu_count(), "flights": args.flights,
           "scenario": args.scenario, "duration_s": args.duration_s,
           "flights_per_task": {str(w): args.batch or cp.task_batch(args.flights, w) for w in (1, 2)},
           "when_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
           "loadavg_before": load0, "loadavg_after": load1,
           "bare_loop_s": t_bare, "dask_1_worker": d1, "dask_2_workers": d2,
           "speedup_2_vs_1": d1["wall_s"] / d2["wall_s"],
           "speedup_2_vs_1_flights": d1["flights_s"] / d2["flights_s"],
           "dask_overhead": (d1["wall_s"] - t_bare) / t_bare,
           "dask_overhead_flights": (d1["flights_s"] - t_bare) / t_bare,
           "bare_loop_cpu_s": cpu_bare,
           # CPU time is what the machine's other load disturbs least: Dask's overhead as the CPU
           # its workers and client spent beyond the bare loop's, for the same flights
           "dask_overhead_cpu_1_worker": (d1["cpu_workers_s"] + d1["cpu_client_s"] - cpu_bare) / cpu_bare,
           "dask_overhead_cpu_2_workers": (d2["cpu_workers_s"] + d2["cpu_client_s"] - cpu_bare) / cpu_bare,
           # the flights' own threads: what one flight costs inside a worker against a plain process
           "bare_loop_cpu_flights_s": cpu_bare_flights,
           "dask_flight_cpu_ratio_1_worker": d1["cpu_flights_s"] / cpu_bare_flights,
           "dask_flight_cpu_ratio_2_workers": d2["cpu_flights_s"] / cpu_bare_flights,
           "rows_identical": same}
    print(f"campaign scaling — {args.flights} flights of {args.scenario}"
          f"{'' if args.duration_s is None else f' ({args.duration_s:g} s)'}, {os.cpu_count()} CPUs, "
          f"flights per task {res['flights_per_task']['1']} (1 worker) / {res['flights_per_task']['2']} (2), "
          f"load average {load0[0]:.1f} before, {load1[0]:.1f} after ({res['when_utc']} UTC)")
    print(f"{'':24} {'whole':>8} {'start':>7} {'flights':>8} {'stop':>6}")
    print(f"{'bare loop (1 process)':24} {t_bare:8.1f} {'':>7} {t_bare:8.1f}")
    for label, d in (("Dask, 1 worker", d1), ("Dask, 2 workers", d2)):
        print(f"{label:24} {d['wall_s']:8.1f} {d['start_s']:7.1f} {d['flights_s']:8.1f} {d['stop_s']:6.1f}")
    print(f"Dask overhead vs the bare loop: {100 * res['dask_overhead']:+.1f} % whole, "
          f"{100 * res['dask_overhead_flights']:+.1f} % flights only (requirement ≤ 5 %)")
    print(f"CPU: bare loop {cpu_bare:.1f} s; Dask 1 worker {d1['cpu_workers_s']:.1f} s workers + {d1['cpu_client_s']:.1f} s client "
          f"({100 * res['dask_overhead_cpu_1_worker']:+.1f} %); 2 workers {d2['cpu_workers_s']:.1f} s + {d2['cpu_client_s']:.1f} s "
          f"({100 * res['dask_overhead_cpu_2_workers']:+.1f} %)")
    print(f"CPU of the flights' own threads: bare loop {cpu_bare_flights:.1f} s; in a worker "
          f"{d1['cpu_flights_s']:.1f} s (x{res['dask_flight_cpu_ratio_1_worker']:.3f}, 1 worker), "
          f"{d2['cpu_flights_s']:.1f} s (x{res['dask_flight_cpu_ratio_2_workers']:.3f}, 2 workers)")
    print(f"speed-up 2 vs 1 worker: {res['speedup_2_vs_1']:.2f} x whole, {res['speedup_2_vs_1_flights']:.2f} x "
          f"flights only (requirement ≥ 1.8)")
    print(f"rows identical in all three: {same}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
