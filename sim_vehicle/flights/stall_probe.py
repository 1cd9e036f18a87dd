"""The SITL host's stalls, measured independently of the flight software.

A SITL run shares one machine between the simulated vehicles and their onboard processes.
When that machine is a virtual machine, its host sometimes does not run it at all: on a
2-core Firecracker VM a loop that only reads the clock sees gaps of 20–100 ms about once a
second, on both cores at once (docs/results.md). An onboard process cannot tell such a
gap from its own slowness: it just wakes late and counts a missed control deadline.

``python -m sim_vehicle.flights.stall_probe --out FILE`` runs one probe thread pinned to each CPU,
at the highest real-time priority it can get (SCHED_FIFO; it falls back to the normal
class and says so). Each thread sleeps ``period_ms`` and records every wake-up that came
more than ``threshold_ms`` late. A probe at SCHED_FIFO preempts every normal process the
moment its timer fires, so load from Tandem's own processes does not make it late: its gaps
are the machine not running. The machine-wide stalls are the times no probe ran — the
intersection of the CPUs' gaps; the measurements showed that one CPU often stands still
while the other runs. On SIGTERM it writes FILE (JSON, flushed and fsynced)::

    {"priority": "SCHED_FIFO 50", "cpus": [0, 1], "period_ms": 2.0, "threshold_ms": 5.0,
     "started_s": ..., "stopped_s": ...,
     "stalls_s": [[start, end], ...],                   # no CPU ran
     "cpu_stalls_s": {"0": [[start, end], ...], ...}}   # this CPU did not run

in CLOCK_MONOTONIC seconds, the clock the onboard process stamps its late control ticks
with (and the CPU it woke on). ``explained_by_stalls`` says which late ticks a stall
accounts for. The probe is a
SITL tool: on a real vehicle there is no host to stall, and the onboard code knows nothing
of it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time

from sim_vehicle.flights.supervisor import StartupError, read_endpoints, stop_process

DEFAULT_PERIOD_MS = 2.0
DEFAULT_THRESHOLD_MS = 5.0
FIFO_PRIORITY = 50          # above any normal process, below the kernel's own threads (99)


def _raise_priority() -> str:
    """SCHED_FIFO for the calling thread if allowed, else the normal class; says which."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
        return f"SCHED_FIFO {FIFO_PRIORITY}"
    except (PermissionError, OSError, AttributeError):
        return "normal"


class _CpuProbe(threading.Thread):
    def __init__(self, cpu: int, period_s: float, threshold_s: float, stop: threading.Event):
        super().__init__(daemon=True, name=f"stall-probe-cpu{cpu}")
        self.cpu, self.period_s, self.threshold_s, self.stop = cpu, period_s, threshold_s, stop
        self.gaps: list[tuple[float, float]] = []
        self.priority = "normal"

    def run(self) -> None:
        try:
            os.sched_setaffinity(0, {self.cpu})        # 0: this thread (Linux tids)
        except OSError:
            pass
        self.priority = _raise_priority()
        last = time.monotonic()
        while not self.stop.is_set():
            time.sleep(self.period_s)
            now = time.monotonic()
            if now - last > self.period_s + self.threshold_s:
                self.gaps.append((last + self.period_s, now))
            last = now


def intersect(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The intervals covered by both sorted interval lists."""
    out, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if lo < hi:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def machine_stalls(per_cpu: list[list[tuple[float, float]]]) -> list[tuple[float, float]]:
    """When no CPU ran its probe: the intersection over every CPU's gaps."""
    if not per_cpu:
        return []
    out = sorted(per_cpu[0])
    for gaps in per_cpu[1:]:
        out = intersect(out, sorted(gaps))
    return out


def stalled_time_s(stalls: list[tuple[float, float]], start_s: float, end_s: float) -> float:
    """How much of [start_s, end_s] the stalls cover."""
    return sum(max(0.0, min(hi, end_s) - max(lo, start_s)) for lo, hi in stalls)


def explained_by_stalls(late_ticks_s, probe: dict, period_s: float) -> int:
    """How many late control ticks a stall of the machine accounts for.

    `late_ticks_s`: (due, ran[, cpu]) per missed deadline, as the onboard summary lists them;
    `probe`: what run_probe wrote. A tick due at `due` that ran at `ran` missed its deadline
    by being more than one period late. It is the host's doing when, without the time the
    CPU it woke on stood still in between (every CPU, when it does not say which), it would
    have run within the period: ran − due − stalled ≤ period."""
    machine = [tuple(s) for s in probe.get("stalls_s", [])]
    per_cpu = {int(c): [tuple(s) for s in gaps] for c, gaps in probe.get("cpu_stalls_s", {}).items()}
    n = 0
    for entry in late_ticks_s:
        due, ran = float(entry[0]), float(entry[1])
        stalls = per_cpu.get(int(entry[2]) if len(entry) > 2 else -1, machine)
        if ran - due - stalled_time_s(stalls, due, ran) <= period_s:
            n += 1
    return n


def run_probe(out_path: str, period_ms: float = DEFAULT_PERIOD_MS, threshold_ms: float = DEFAULT_THRESHOLD_MS) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    cpus = sorted(os.sched_getaffinity(0))
    probes = [_CpuProbe(c, period_ms * 1e-3, threshold_ms * 1e-3, stop) for c in cpus]
    started = time.monotonic()
    for p in probes:
        p.start()
    print("READY", flush=True)
    while not stop.is_set():
        stop.wait(0.5)
    for p in probes:
        p.join(timeout=1.0)
    priorities = sorted({p.priority for p in probes})
    data = {"priority": priorities[0] if len(priorities) == 1 else ", ".join(priorities), "cpus": cpus,
            "period_ms": period_ms, "threshold_ms": threshold_ms, "started_s": started,
            "stopped_s": time.monotonic(),
            "stalls_s": [list(s) for s in machine_stalls([p.gaps for p in probes])],
            "cpu_stalls_s": {str(p.cpu): [list(g) for g in p.gaps] for p in probes}}
    tmp = out_path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(data, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, out_path)
    return 0


class StallProbe:
    """The probe as a child process of a SITL run: start(), then stop() → its JSON (None when
    it could not run)."""

    def __init__(self, out_path):
        self.out_path = str(out_path)
        self.proc = None

    def start(self, timeout_s: float = 10.0) -> "StallProbe":
        self.proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle.flights.stall_probe", "--out", self.out_path],
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        try:
            read_endpoints(self.proc, timeout_s, what="the stall probe")
        except StartupError:
            self.proc = None
        return self

    def stop(self) -> dict | None:
        if self.proc is None:
            return None
        stop_process(self.proc)
        self.proc = None
        try:
            with open(self.out_path) as fh:
                return json.load(fh)
        except (OSError, ValueError):
            return None


def summary(probe: dict | None) -> dict | None:
    """What a results JSON says of the host: the probe's priority, and per CPU and for the
    whole machine how often and how long it stood still."""
    if probe is None:
        return None
    def figures(stalls):
        d = [hi - lo for lo, hi in stalls]
        return {"count": len(d), "stalled_s": float(sum(d)), "max_ms": float(max(d) * 1e3) if d else 0.0}
    return {"probe_priority": probe["priority"], "probed_s": probe["stopped_s"] - probe["started_s"],
            "machine": figures(probe["stalls_s"]),
            "cpus": {c: figures(g) for c, g in probe["cpu_stalls_s"].items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_vehicle.flights.stall_probe", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="JSON file written on SIGTERM")
    ap.add_argument("--period-ms", type=float, default=DEFAULT_PERIOD_MS)
    ap.add_argument("--threshold-ms", type=float, default=DEFAULT_THRESHOLD_MS)
    args = ap.parse_args(argv)
    return run_probe(args.out, args.period_ms, args.threshold_ms)


if __name__ == "__main__":
    raise SystemExit(main())
