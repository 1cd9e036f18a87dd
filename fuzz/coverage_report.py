"""Line and branch coverage of each fuzz target's modules by the inputs the fuzzer kept.

    python fuzz/coverage_report.py [--only TARGET ...]

Replays fuzz/corpus/<target> and out/fuzz/corpus/<target> (what ``make fuzz`` found) through
the harness under coverage.py, one process per target, and prints the coverage of the modules
the target is about (TARGET_MODULES); also written to out/fuzz/coverage.json. libFuzzer's
``cov``/``ft`` figures (fuzz/run.py) count edges of all instrumented code; these are the
percentages of the target's own lines.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import _harness

TARGET_MODULES = {
    "asctec_downlink": ["onboard/links/asctec/protocol.py"],
    "asctec_uplink": ["onboard/links/asctec/protocol.py"],
    "hlp": ["sim_vehicle/vehicle/firmware/hlp.py", "sim_vehicle/vehicle/firmware/board.py"],
    "vicon": ["onboard/links/vicon.py"],
    "capture": ["onboard/links/capture.py"],
    "scenario": ["sim_vehicle/experiments/scenario.py", "onboard/config.py"],
    "gains": ["onboard/config.py"],
    "airframe": ["onboard/model/airframe.py", "onboard/config.py"],
    "mission": ["gcs/mission_file.py"],
    "tlog": ["gcs/tlogview.py", "onboard/links/mavlink/tlog.py"],
    "autopilot": ["onboard/links/mavlink/autopilot.py", "onboard/links/mavlink/commands.py",
                  "onboard/links/mavlink/params.py", "onboard/links/mavlink/missions.py",
                  "onboard/links/mavlink/offboard.py", "onboard/links/mavlink/responders.py",
                  "onboard/flight.py"],
}

_CHILD = """
import sys, importlib, json, coverage
sys.path[:0] = [{root!r}, {here!r}]
from pathlib import Path
target, files = {target!r}, {files!r}
cov = coverage.Coverage(branch=True, include=[str(Path({root!r}) / f) for f in files], data_file=None)
cov.start()
harness = importlib.import_module("fuzz_" + target)
n = 0
for d in {dirs!r}:
    p = Path(d)
    if p.is_dir():
        for f in sorted(p.iterdir()):
            try:
                harness.TestOneInput(f.read_bytes())
            except Exception as exc:   # a crash input: counted, the report goes on
                print("CRASH", f, type(exc).__name__, exc, file=sys.stderr)
            n += 1
cov.stop()
out = {{"target": target, "inputs": n, "modules": {{}}}}
for f in files:
    a = cov.analysis2(str(Path({root!r}) / f))
    lines, missing = len(a[1]), len(a[3])
    out["modules"][f] = round(100.0 * (lines - missing) / max(lines, 1), 1)
print(json.dumps(out))
"""


def report(target: str) -> dict:
    dirs = [str(_harness.CORPUS / target), str(_harness.ROOT / "out" / "fuzz" / "corpus" / target)]
    code = _CHILD.format(root=str(_harness.ROOT), here=str(_harness.HERE), target=target,
                         files=TARGET_MODULES[target], dirs=dirs)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=_harness.ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"{target}: coverage run failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None)
    args = ap.parse_args(argv)
    results = []
    for t in args.only or sorted(TARGET_MODULES):
        r = report(t)
        results.append(r)
        mods = ", ".join(f"{m} {pct:.1f} %" for m, pct in r["modules"].items())
        print(f"{t:16s} {r['inputs']:5d} inputs  {mods}", flush=True)
    out = _harness.ROOT / "out" / "fuzz" / "coverage.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
