"""What `onboard --record` costs the control loop, and what a recording weighs.

    python benchmarks/recording_overhead.py [--pairs 3] [--duration-s 20]
    python benchmarks/recording_overhead.py --cpu        # the tick's own CPU time, in process

Flies path 1 with real `sim_vehicle serve` + `onboard` processes (pty, Vicon UDP), alternately
without and with `--record`, and reads each onboard summary's control step compute time
(`control_step_ms`: the node's tick, which with --record includes writing its messages and,
every 0.5 s, finishing a compressed chunk). Prints median / p99 / max per run, the medians of
the p99 over the runs, their ratio, and the recording's size per second of flight.
Requirement (issue 13): p99 with --record within 10 % of without.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_vehicle.experiments.scenario import SCENARIO_DIR  # noqa: E402
from sim_vehicle.flights.processes import _read_endpoints  # noqa: E402
from sim_vehicle.links.ports import free_udp_port  # noqa: E402


def fly(work: Path, duration_s: float, record: bool) -> dict:
    port = free_udp_port()
    serve = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "serve", str(SCENARIO_DIR / "hinf-quat-path1.toml"),
                              "--mocap-port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    try:
        link = _read_endpoints(serve, 60.0)["LINK"]
        summary = work / "summary.json"
        rec = work / "flight.mcap"
        cmd = [sys.executable, "-m", "onboard.cli", "--vehicle", link, "--mocap", f"udp:127.0.0.1:{port}",
               "--path", "path1", "--gains", "path1", "--duration-s", str(duration_s), "--summary", str(summary)]
        if record:
            cmd += ["--record", str(rec)]
        subprocess.run(cmd, stderr=subprocess.DEVNULL, timeout=duration_s + 120, check=True)
    finally:
        serve.terminate()
        serve.wait(10)
    out = json.loads(summary.read_text())["control_step_ms"]
    if record:
        out["bytes"] = rec.stat().st_size
        out["bytes_per_s"] = rec.stat().st_size / duration_s
    return out


class _TimedTick:
    """Times each tick of the wrapped node in CPU time of this thread (the host's load, which
    the wall-clock figures of a shared 2-core machine are full of, does not count)."""

    def __init__(self, node):
        self.__dict__["_node"] = node
        self.__dict__["cpu_ns"] = []

    def __getattr__(self, name):
        return getattr(self._node, name)

    def __setattr__(self, name, value):
        setattr(self._node, name, value)

    def tick(self, t_s, wall_time_s=None):
        c0 = time.thread_time_ns()
        out = self._node.tick(t_s, wall_time_s)
        self.cpu_ns.append(time.thread_time_ns() - c0)
        return out


def cpu(record: bool, work: Path) -> dict:
    """Path 1 in process; the tick's CPU time with a threaded recorder (as `onboard --record`)."""
    import numpy as np

    from onboard.recording.wrappers import RecordingNode
    from onboard.recording.writer import Recorder
    from sim_vehicle.experiments.scenario import load_scenario
    from sim_vehicle.flights.runner import VehicleSim
    sc = load_scenario("hinf-quat-path1")
    sim = VehicleSim(sc, sc.condition("nominal"), sc.vehicles[0], None)
    if record:
        sim.node = RecordingNode(sim.node, Recorder(work / "cpu.mcap", {"driver": "benchmark"}, threaded=True))
    timed = sim.node = _TimedTick(sim.node)
    t = 0.0
    while t < sim.t_end:
        t = max(t, sim.next_event_s())
        sim.step(t)
    sim.node.close()
    ms = np.asarray(timed.cpu_ns[50:]) / 1e6          # after the first second (kernels warm)
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)), "steps": int(ms.size)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--cpu", action="store_true", help="the tick's CPU time in process instead of real processes")
    args = ap.parse_args()
    if args.cpu:
        with tempfile.TemporaryDirectory() as d:
            res = {rec: [cpu(rec, Path(d)) for _ in range(args.pairs)] for rec in (False, True)}
        for rec, rs in res.items():
            for r in rs:
                print(f"{'--record' if rec else 'plain   '}: tick CPU median {r['median']:.3f} ms, p99 {r['p99']:.3f} ms "
                      f"over {r['steps']} ticks")
        p = {rec: statistics.median(r["p99"] for r in rs) for rec, rs in res.items()}
        print(f"median of p99: {p[False]:.3f} ms plain, {p[True]:.3f} ms --record (x{p[True] / p[False]:.3f})")
        return 0
    runs = {False: [], True: []}
    with tempfile.TemporaryDirectory() as d:
        for i in range(args.pairs):
            for record in (False, True):
                r = fly(Path(d), args.duration_s, record)
                runs[record].append(r)
                print(f"pair {i + 1} {'--record' if record else 'plain   '}: median {r['median']:.3f} ms, p99 "
                      f"{r['p99']:.3f} ms, max {r['max']:.2f} ms over {r['steps']} steps"
                      + (f"; {r['bytes'] / 1e3:.0f} kB, {r['bytes_per_s'] / 1e3:.1f} kB/s" if record else ""))
    p99 = {k: statistics.median(r["p99"] for r in v) for k, v in runs.items()}
    med = {k: statistics.median(r["median"] for r in v) for k, v in runs.items()}
    print(f"median of p99: {p99[False]:.3f} ms plain, {p99[True]:.3f} ms --record (x{p99[True] / p99[False]:.3f}); "
          f"median of medians {med[False]:.3f} / {med[True]:.3f} ms; "
          f"{statistics.median(r['bytes_per_s'] for r in runs[True]) / 1e3:.1f} kB per second of flight")
    return 0


if __name__ == "__main__":
    sys.exit(main())
