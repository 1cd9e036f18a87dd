"""How a campaign scales on Dask: 1 vs 2 local workers, and Dask's overhead against a bare loop.

    python benchmarks/campaign_scaling.py [--flights 200] [--scenario hinf-quat-path1]
                                          [--duration-s 40] [--rounds 1] [--batch N] [--json FILE]

Builds a campaign of `--flights` flights of one scenario (a grid over the `seed` replicate,
so each flight has its own noise and all cost the same) and flies it three ways:

1. **bare loop**: `campaign.fly_row` over the design in one process, nothing else;
2. **Dask, 1 worker**: the sweep's own path — `fanout.fan_out` on a LocalCluster of one
   single-threaded worker process, rows through the RowWriter into a parquet dataset;
3. **Dask, 2 workers**: the same with two.

Each way runs in a fresh Python process of its own, and its time ("whole") is that process'
life, from its start to its exit, as a user waits for it: the interpreter, the imports, the
numba kernels loaded from their cache by the first flight, and for Dask the cluster's start
and stop. So all three pay the same fixed costs but Dask's own; nothing is warmed up for one
way and not for another. Beside it, each way reports its flights alone (from its first
flight — for Dask, the cluster's first task — to its last row) and its CPU seconds, all
processes included (the bare loop's process, or the client, its scheduler, the fork server
and the workers): the figure the machine's other load disturbs least. Speed-up = (1 worker)
/ (2 workers); overhead = (1 worker − bare loop) / bare loop. Requirements (issue 14):
speed-up ≥ 1.8, overhead ≤ 5 %. A drift of the host's speed between the ways moves the
flights' own cost (`time.thread_time` of the thread that flies each, printed as its ratio to
the bare loop's); "beside the flights' threads" is Dask's overhead without it: the wall time
no flight's thread spent, against the bare loop's, over the bare loop's wall. Every way
flies the same rows: the script checks that their figures are identical.

A shared machine's speed drifts by more than 5 % within minutes, so `--rounds N` flies the
three ways N times, alternately (bare, 1, 2, bare, 1, 2, ...), and judges each round's
ratios and their median: a drift between two ways of one round moves one round, not the
verdict. Read the load average printed with them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# The campaign module (numpy, numba) is imported where it is used, so that a Dask way's
# process can start its workers' imports before it, as `sim_vehicle sweep` does (main).
from sim_vehicle.experiments import fanout  # noqa: E402

WAYS = {"bare": 0, "dask1": 1, "dask2": 2}      # way -> Dask workers (0: the bare loop)


def write_campaign(scenario: str, flights: int, duration_s: float | None, path: Path) -> Path:
    text = (f'[campaign]\nname = "scaling"\nseed = 1\nbatch_rows = 32\n'
            f'success = {{ rmse_after_capture_m = 0.05 }}\n[factors]\nscenario = ["{scenario}"]\n'
            f'seed = {list(range(1, flights + 1))}\n')
    if duration_s is not None:
        text += f"duration_s = {duration_s!r}\n"
    path.write_text(text)
    return path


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
    from sim_vehicle.experiments.campaign import fly_row
    c0 = time.thread_time()
    row = fly_row(spec, settings)
    return row, time.thread_time() - c0


# ---------------------------------------------------------------- one way, in its own process

def run_way(way: str, toml: Path, out: Path, batch: int | None) -> dict:
    """Fly the campaign one way in this (fresh) process; its inner times, and the bare loop's rows
    (a Dask way's are in its parquet dataset, which fly_way reads once the process has ended)."""
    t0 = time.perf_counter()
    from sim_vehicle.experiments import campaign as cp
    camp = cp.load_campaign(toml)
    design, settings = cp.expand(camp), cp.settings_of(camp)
    workers = WAYS[way]
    if workers == 0:
        t1 = time.perf_counter()
        out_rows = [timed_fly_row(spec, settings) for spec in design]
        t_end = time.perf_counter()
        return {"start_s": t1 - t0, "flights_s": t_end - t1, "stop_s": 0.0,
                "cpu_flights_s": sum(c for _, c in out_rows), "rows": [r for r, _ in out_rows]}
    started = {}
    writer = cp.RowWriter(out / "results.parquet", 32)

    def announce(_text: str) -> None:       # the cluster is up, the first tasks go now
        started["t"] = time.perf_counter()
    t_last, flight_cpu = t0, 0.0
    for _spec, (row, cpu_s) in fanout.fan_out(timed_fly_row, design, workers=workers, args=(settings,),
                                              in_process=False, batch=batch, announce=announce,
                                              preload=fanout.FLIGHT_MODULES):
        writer.add(row)
        flight_cpu += cpu_s
        t_last = time.perf_counter()
    writer.flush()
    t_end = time.perf_counter()
    return {"start_s": started["t"] - t0, "flights_s": t_last - started["t"], "stop_s": t_end - t_last,
            "cpu_flights_s": flight_cpu}


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def fly_way(way: str, toml: Path, tmp: Path, batch: int | None) -> dict:
    """run_way in a fresh process: its whole life (wall) and its CPU, every process of the
    way included: a child's own children count once it has reaped them, and a Dask way's
    process reaps its fork server, which reaped the workers (fanout.workers_prestarted)."""
    out = tmp / f"{way}-{time.monotonic_ns()}"
    out.mkdir()
    result = out / "way.json"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--way", way, "--campaign", str(toml),
           "--way-out", str(out), "--way-json", str(result)]
    if batch is not None:
        cmd += ["--batch", str(batch)]
    c0, t0 = _children_cpu_s(), time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu_s() - c0
    if proc.returncode != 0:
        raise SystemExit(f"campaign_scaling: the {way} run failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    res = json.loads(result.read_text())
    res.update(wall_s=wall, cpu_s=cpu)
    if "rows" not in res:       # a Dask way's rows are in its dataset: read here, outside its timed life
        from sim_vehicle.experiments.campaign import read_results
        res["rows"] = read_results(out).to_pylist()
    return res


def one_round(toml: Path, tmp: Path, batch: int | None) -> tuple[dict, bool]:
    ways = {way: fly_way(way, toml, tmp, batch) for way in WAYS}
    rows = {way: _figures(w.pop("rows")) for way, w in ways.items()}
    same = _same(rows["bare"], rows["dask1"]) and _same(rows["bare"], rows["dask2"])
    b, d1, d2 = ways["bare"], ways["dask1"], ways["dask2"]
    return {"bare_loop": b, "dask_1_worker": d1, "dask_2_workers": d2,
            "speedup_2_vs_1": d1["wall_s"] / d2["wall_s"],
            "speedup_2_vs_1_flights": d1["flights_s"] / d2["flights_s"],
            "dask_overhead": (d1["wall_s"] - b["wall_s"]) / b["wall_s"],
            "dask_overhead_flights": (d1["flights_s"] - b["flights_s"]) / b["flights_s"],
            # what Dask adds beyond the flights' own threads (its start, stop, tasks, results):
            # the wall time no flight's thread spent, against the bare loop's; a drift of the
            # host's speed between the ways moves the flights' CPU with their wall, not this
            "dask_overhead_own": ((d1["wall_s"] - d1["cpu_flights_s"]) - (b["wall_s"] - b["cpu_flights_s"])) / b["wall_s"],
            "dask_overhead_cpu_1_worker": (d1["cpu_s"] - b["cpu_s"]) / b["cpu_s"],
            "dask_overhead_cpu_2_workers": (d2["cpu_s"] - b["cpu_s"]) / b["cpu_s"],
            # the flights' own threads: what one flight costs inside a worker against a plain process
            "dask_flight_cpu_ratio_1_worker": d1["cpu_flights_s"] / b["cpu_flights_s"],
            "dask_flight_cpu_ratio_2_workers": d2["cpu_flights_s"] / b["cpu_flights_s"],
            "loadavg_after": os.getloadavg()}, same


RATIOS = ("speedup_2_vs_1", "speedup_2_vs_1_flights", "dask_overhead", "dask_overhead_flights", "dask_overhead_own",
          "dask_overhead_cpu_1_worker", "dask_overhead_cpu_2_workers",
          "dask_flight_cpu_ratio_1_worker", "dask_flight_cpu_ratio_2_workers")


def _print_round(k: int, r: dict) -> None:
    b, d1, d2 = r["bare_loop"], r["dask_1_worker"], r["dask_2_workers"]
    print(f"round {k}  (load average {r['loadavg_after'][0]:.1f} after)")
    print(f"  {'':24} {'whole':>7} {'start':>6} {'flights':>8} {'stop':>5} {'CPU':>7}")
    for label, w in (("bare loop (1 process)", b), ("Dask, 1 worker", d1), ("Dask, 2 workers", d2)):
        print(f"  {label:24} {w['wall_s']:7.1f} {w['start_s']:6.1f} {w['flights_s']:8.1f} {w['stop_s']:5.1f} {w['cpu_s']:7.1f}")
    print(f"  Dask overhead {100 * r['dask_overhead']:+.1f} % whole, {100 * r['dask_overhead_flights']:+.1f} % flights "
          f"only, {100 * r['dask_overhead_cpu_1_worker']:+.1f} % CPU, {100 * r['dask_overhead_own']:+.1f} % beside the "
          f"flights' threads; speed-up 2 vs 1 worker "
          f"{r['speedup_2_vs_1']:.2f}x whole, {r['speedup_2_vs_1_flights']:.2f}x flights only; a flight's own "
          f"thread in a worker x{r['dask_flight_cpu_ratio_1_worker']:.3f} / x{r['dask_flight_cpu_ratio_2_workers']:.3f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=200)
    ap.add_argument("--scenario", default="hinf-quat-path1")
    ap.add_argument("--duration-s", type=float, default=None, help="override the scenario's length")
    ap.add_argument("--rounds", type=int, default=1, help="fly the three ways this many times, alternately")
    ap.add_argument("--json", default=None, metavar="FILE")
    ap.add_argument("--batch", type=int, default=None, metavar="N",
                    help="flights per Dask task (default: the sweep's choice, fanout.task_batch)")
    # one way in this process (what the rounds start)
    ap.add_argument("--way", choices=sorted(WAYS), help=argparse.SUPPRESS)
    ap.add_argument("--campaign", help=argparse.SUPPRESS)
    ap.add_argument("--way-out", help=argparse.SUPPRESS)
    ap.add_argument("--way-json", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.way:          # a Dask way starts and stops its workers' fork server as `sim_vehicle sweep` does
        with fanout.workers_prestarted("sim_vehicle.experiments.campaign", WAYS[args.way] > 0):
            res = run_way(args.way, Path(args.campaign), Path(args.way_out), args.batch)
            Path(args.way_json).write_text(json.dumps(res))
        fanout.skip_exit_collection()         # every way's process ends as `sim_vehicle sweep` does
        return 0
    rounds, same = [], True
    load0 = os.getloadavg()
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    print(f"campaign scaling — {args.flights} flights of {args.scenario}"
          f"{'' if args.duration_s is None else f' ({args.duration_s:g} s)'}, {os.cpu_count()} CPUs, "
          f"flights per task {args.batch or fanout.task_batch(args.flights, 1)} (1 worker) / "
          f"{args.batch or fanout.task_batch(args.flights, 2)} (2), {args.rounds} round(s), "
          f"load average {load0[0]:.1f} before ({when} UTC); seconds, each way a fresh process", flush=True)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        toml = write_campaign(args.scenario, args.flights, args.duration_s, tmp / "scaling.toml")
        for k in range(1, args.rounds + 1):
            r, ok = one_round(toml, tmp, args.batch)
            same = same and ok
            rounds.append(r)
            _print_round(k, r)
    med = {key: statistics.median(r[key] for r in rounds) for key in RATIOS}
    res = {"python": platform.python_version(), "cpus": os.cpu_count(), "flights": args.flights,
           "scenario": args.scenario, "duration_s": args.duration_s,
           "flights_per_task": {str(w): args.batch or fanout.task_batch(args.flights, w) for w in (1, 2)},
           "when_utc": when, "loadavg_before": load0, "loadavg_after": os.getloadavg(),
           "rounds": rounds, **med,
           "bare_loop_s": statistics.median(r["bare_loop"]["wall_s"] for r in rounds),
           "rows_identical": same}
    print(f"median of {len(rounds)} round(s): Dask overhead vs the bare loop {100 * med['dask_overhead']:+.1f} % whole, "
          f"{100 * med['dask_overhead_flights']:+.1f} % flights only, {100 * med['dask_overhead_cpu_1_worker']:+.1f} % "
          f"CPU, {100 * med['dask_overhead_own']:+.1f} % beside the flights' threads (requirement ≤ 5 %); speed-up 2 vs 1 worker {med['speedup_2_vs_1']:.2f}x whole, "
          f"{med['speedup_2_vs_1_flights']:.2f}x flights only (requirement ≥ 1.8)")
    print(f"rows identical in all three, every round: {same}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
