"""Flood the onboard's mocap port of a lock-step flight from outside the run, as fast as one
socket sends, and compare the flight with the same flight undisturbed: under lock-step it
must be the same flight (the fences read only the serve's datagrams, simclock.FencedSocket),
and no fence may time out because the kernel's buffer overflowed.

    python benchmarks/lockstep_flood.py [--scenario hinf-quat-path1] [--runs 3] [--pause-s 0]

Each run: `fly --processes` with a thread that, from the moment the onboard process exists
until the flight ends, sends Vicon frames of the right length with a wrong pose to the port
the onboard was given (`--mocap udp:127.0.0.1:PORT` on its command line). Prints one JSON
line per run (datagrams sent, the onboard's count of foreign datagrams it dropped, whether
the figures are the undisturbed flight's); exit 1 when a run fails or differs.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.lockstep_stalls import flown_figures  # noqa: E402
from onboard.links import vicon  # noqa: E402
from sim_vehicle.flights.supervisor import children_of  # noqa: E402

def _flood(proc: subprocess.Popen, sent: dict, pause_s: float = 0.0) -> None:
    """From the moment the fly process has an onboard child until it exits: forged frames to
    that onboard's mocap port, in bursts of 100 back to back, `pause_s` between bursts."""
    frame = vicon.encode_frame(vicon.ViconFrame(7, (vicon.object_from_pose("hummingbird", (5.0, 5.0, 3.0),
                                                                           (1.0, 0.0, 0.0, 0.0)),)))
    port = None
    while port is None and proc.poll() is None:
        for cmd in children_of(proc.pid).values():
            m = re.search(r"onboard\.cli .*--mocap udp:127\.0\.0\.1:(\d+)", cmd)
            if m:
                port = int(m.group(1))
        time.sleep(0.005)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        while proc.poll() is None:
            for _ in range(100):
                try:
                    s.sendto(frame, ("127.0.0.1", port))
                    sent["n"] += 1
                except OSError:
                    pass
            if pause_s:
                time.sleep(pause_s)


def fly(scenario: str, work: Path, flood: bool, pause_s: float = 0.0) -> tuple[dict, dict]:
    out = work / "result.json"
    cmd = [sys.executable, "-m", "sim_vehicle.cli", "fly", scenario, "--processes", "--json", str(out),
           "--work-dir", str(work / "logs"), "--quiet"]
    t0 = time.monotonic()
    sent = {"n": 0}
    with open(work / "fly.err", "wb") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
    th = threading.Thread(target=_flood, args=(proc, sent, pause_s)) if flood else None
    if th is not None:
        th.start()
    proc.wait()
    if th is not None:
        th.join()
    run = {"sent": sent["n"], "wall_s": round(time.monotonic() - t0, 2)}
    if proc.returncode != 0:
        run["error"] = (work / "fly.err").read_text()[-600:].strip()
        return run, {}
    summary = work / "logs" / "onboard.json"
    if summary.exists():
        run["dropped"] = json.loads(summary.read_text()).get("lockstep", {}).get("foreign_datagrams")
    return run, json.loads(out.read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="hinf-quat-path1")
    ap.add_argument("--runs", type=int, default=3, help="flooded flights (default 3)")
    ap.add_argument("--pause-s", type=float, default=0.0,
                    help="pause after each burst of 100 datagrams (default 0: as fast as the socket sends)")
    args = ap.parse_args()
    ok = True
    with tempfile.TemporaryDirectory(prefix="tandem-flood-") as tmp:
        base_dir = Path(tmp) / "undisturbed"
        base_dir.mkdir()
        _, base = fly(args.scenario, base_dir, flood=False)
        if not base:
            raise SystemExit(f"the undisturbed flight failed: {(base_dir / 'fly.err').read_text()[-2000:]}")
        for i in range(args.runs):
            work = Path(tmp) / f"flooded{i}"
            work.mkdir()
            run, result = fly(args.scenario, work, flood=True, pause_s=args.pause_s)
            run["identical"] = bool(result) and flown_figures(result) == flown_figures(base)
            ok &= run["identical"]
            print(json.dumps({"run": i + 1, **run}), flush=True)
    print(f"{'every flooded flight was the undisturbed one' if ok else 'a flooded flight failed or differed'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
