"""Stop one process of a lock-step flight three times (SIGSTOP ... SIGCONT) and compare the
results with an undisturbed flight: under lock-step they must be identical (a stop only
pauses simulated time) with no HLP command timeout; under --clock wall the same stops show
as missed control deadlines and command timeouts.

    python benchmarks/lockstep_stalls.py [--scenario hinf-quat-path1] [--target serve|onboard|master]
                                         [--clock lockstep|wall] [--stops 0.5,1.5,3.0] [--speedup 1]

Prints one JSON line per flight and the comparison; exit 1 when lock-step results differ.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_vehicle.flights.supervisor import children_of  # noqa: E402

# what differs between two runs of one flight without its figures differing (the machine, the pacing)
IGNORED = ("wall_s", "realtime_factor", "startup_s", "paused_s", "pauses", "host_stalls", "cpu_s")


def _rows(path: Path) -> int:
    try:
        with open(path, "rb") as fh:
            return fh.read().count(b"\n")
    except OSError:
        return 0


def fly(scenario: str, clock: str, work: Path, target: str | None, stops: list[float], speedup: str) -> dict:
    out = work / "result.json"
    cmd = [sys.executable, "-m", "sim_vehicle.cli", "fly", scenario, "--processes", "--clock", clock,
           "--json", str(out), "--work-dir", str(work / "logs"), "--quiet"]
    if clock == "lockstep":
        cmd += ["--speedup", speedup]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=open(work / "fly.err", "wb"))
    if target is not None:
        key = "sim_vehicle.cli serve" if target == "serve" else "onboard.cli"
        victim = proc.pid if target == "master" else None     # the fly process: clock master and team radio
        deadline = time.monotonic() + 120
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            for c, cmd in children_of(proc.pid).items():
                if key in cmd:
                    victim = c
            time.sleep(0.1)
        # stop it in flight: once the onboard has logged 5 s of control ticks
        logs = work / "logs"
        while proc.poll() is None and max((_rows(p) for p in logs.glob("onboard*.csv")), default=0) < 250:
            time.sleep(0.1)
        for s in stops:
            if proc.poll() is not None:
                break
            try:
                os.kill(victim, signal.SIGSTOP)
            except ProcessLookupError:
                break
            time.sleep(s)
            os.kill(victim, signal.SIGCONT)
            time.sleep(1.0)
    proc.wait()
    if proc.returncode != 0:
        raise SystemExit(f"fly exited {proc.returncode}: {(work / 'fly.err').read_text()[-2000:]}")
    return json.loads(out.read_text())


def flown_figures(d: dict) -> dict:
    """A results JSON without IGNORED: what two runs of one lock-step flight must share."""
    d = {k: v for k, v in d.items() if k not in IGNORED}
    for v in d["vehicles"].values():
        v.pop("control_step_ms", None)
        v.pop("onboard_scheduling", None)
    return d


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="hinf-quat-path1")
    ap.add_argument("--target", choices=["serve", "onboard", "master"], default="onboard",
                    help="the process to stop: a serve, an onboard, or the fly process itself (the clock "
                         "master, which also carries the team radio)")
    ap.add_argument("--clock", choices=["lockstep", "wall"], default="lockstep")
    ap.add_argument("--stops", default="0.5,1.5,3.0", help="seconds each stop lasts, comma-separated")
    ap.add_argument("--speedup", default="1", help="lock-step pacing of both flights (default 1: the stops land in flight)")
    args = ap.parse_args()
    stops = [float(s) for s in args.stops.split(",")]
    with tempfile.TemporaryDirectory(prefix="tandem-stalls-") as tmp:
        a, b = Path(tmp) / "undisturbed", Path(tmp) / "stopped"
        a.mkdir()
        b.mkdir()
        base = fly(args.scenario, args.clock, a, None, [], args.speedup)
        hit = fly(args.scenario, args.clock, b, args.target, stops, args.speedup)
    for name, r in (("undisturbed", base), ("stopped", hit)):
        print(json.dumps({"flight": name, "clock": r.get("clock"), "pauses": r.get("pauses"),
                          "paused_s": r.get("paused_s"),
                          "vehicles": {vid: {"command_timeouts": v["link"]["command_timeouts"],
                                             "deadline_misses": v["deadline_misses"],
                                             "rmse_after_capture": v["rmse_after_capture"]}
                                       for vid, v in r["vehicles"].items()}}))
    same = flown_figures(base) == flown_figures(hit)
    print(json.dumps({"stopped": args.target, "stops_s": stops, "clock": args.clock, "identical": same}))
    return 0 if same or args.clock == "wall" else 1


if __name__ == "__main__":
    sys.exit(main())
