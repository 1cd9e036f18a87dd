"""``make fuzz``: every harness of this folder, one after the other, for FUZZ_S seconds each.

    python fuzz/run.py [--seconds S] [--runs N] [--only TARGET ...] [--summary FILE]

Each harness runs as its own process (``python fuzz/fuzz_<target>.py -max_total_time=S``)
from out/fuzz/corpus/<target> (where it adds the inputs it finds) seeded by the committed
fuzz/corpus/<target>. libFuzzer's last status line gives the figures reported here and in
out/fuzz/summary.json: executions, ``cov`` (edges of the instrumented Tandem code reached)
and ``ft`` (features), and the crash file if one was found (under out/fuzz/artifacts/). The
exit status is 1 when any harness crashed.
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import _harness

STATUS = re.compile(r"^#(\d+)\s+\w+\s+cov: (\d+) ft: (\d+).*?exec/s: (\d+)")
# libFuzzer writes crash-, timeout-, oom- and leak- units for failures, slow-unit- for inputs
# slower than -report_slow_units (not a failure)
CRASH = re.compile(r"Test unit written to (\S*(?:crash|timeout|oom|leak)-\S+)")


def targets() -> list[str]:
    return sorted(p.stem.removeprefix("fuzz_") for p in _harness.HERE.glob("fuzz_*.py"))


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_one(target: str, seconds: int, runs: int | None = None) -> dict:
    """One harness for `seconds`, or until `runs` executions if that comes first."""
    cmd = [sys.executable, str(_harness.HERE / f"fuzz_{target}.py"), f"-max_total_time={seconds}",
           "-timeout=60", "-report_slow_units=30", "-rss_limit_mb=4096", "-print_final_stats=1"]
    if runs:
        cmd.append(f"-runs={runs}")
    t0 = time.monotonic()
    cpu0 = _children_cpu_s()
    proc = subprocess.run(cmd, cwd=_harness.ROOT, capture_output=True, text=True)
    cpu_s = _children_cpu_s() - cpu0
    log = proc.stdout + proc.stderr
    (_harness.ROOT / "out" / "fuzz").mkdir(parents=True, exist_ok=True)
    (_harness.ROOT / "out" / "fuzz" / f"{target}.log").write_text(log)
    # cpu_s: what the harness got of a CPU (on a shared machine, at nice 19, less than seconds)
    res = {"target": target, "seconds": round(time.monotonic() - t0, 1), "cpu_s": round(cpu_s, 1), "executions": 0,
           "cov": 0, "ft": 0, "exec_per_s": 0, "crash": None, "returncode": proc.returncode}
    for line in log.splitlines():
        m = STATUS.match(line)
        if m:
            res["executions"], res["cov"], res["ft"], res["exec_per_s"] = map(int, m.groups())
        m = CRASH.search(line)
        if m:
            res["crash"] = m.group(1)
    m = re.search(r"stat::number_of_executed_units:\s+(\d+)", log)
    if m:
        res["executions"] = int(m.group(1))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=int, default=60, help="per harness (default 60)")
    ap.add_argument("--runs", type=int, default=None,
                    help="stop a harness after this many executions if its time is not up first "
                         "(issue 15: 1000000)")
    ap.add_argument("--only", nargs="*", default=None, help="these targets only")
    ap.add_argument("--summary", default=None, help="where to write the figures "
                                                    "(default out/fuzz/summary.json)")
    args = ap.parse_args(argv)
    unknown = sorted(set(args.only or ()) - set(targets()))
    if unknown:
        ap.error(f"unknown target(s) {', '.join(unknown)} (one of {', '.join(targets())})")
    results = []
    for t in args.only or targets():
        print(f"fuzz {t}: {args.seconds} s ...", flush=True)
        r = run_one(t, args.seconds, args.runs)
        results.append(r)
        print(f"  {r['executions']} executions in {r['seconds']} s ({r['cpu_s']} s of CPU), cov {r['cov']}, "
              f"ft {r['ft']}, {r['exec_per_s']} exec/s" + (f", CRASH {r['crash']}" if r["crash"] else ""), flush=True)
        # written after every harness, so a long run stopped half-way keeps its figures
        out = Path(args.summary) if args.summary else _harness.ROOT / "out" / "fuzz" / "summary.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"summary: {out}")
    bad = [r["target"] for r in results if r["crash"] or r["returncode"] not in (0,)]
    if bad:
        print("crashed: " + ", ".join(bad))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
