"""A ground-station stall in a wall-clock hover: SIGSTOP the onboard process, both command modes.

    python benchmarks/ground_stall.py [--mode thrust-torque|attitude ...] [--stall-s 0.3 --stall-s 1.0]
                                      [--json FILE] [--work-dir DIR]

Per (mode, stall) one flight with real processes on the wall clock: `sim_vehicle serve
exp-hover` (pseudo-terminal link, Vicon UDP on a free port, truth log) and `onboard --path
exp-hover --command-mode MODE` (take-off to 1.5 m and hover). Once the vehicle has hovered
steadily for 3 s (truth within 0.05 m of 1.5 m and 3° of level), the onboard process is stopped with SIGSTOP for the stall and continued with
SIGCONT — the ground computer freezing, as this host's 200–440 ms stalls do. The HLP holds
the last command until its 300 ms timeout, then hands the vehicle to the LLP's level descent
and takes commands back after 300 ms of good packets. In thrust-torque mode the last command
is a torque (held, it spins the vehicle up); in attitude mode an attitude (held, the LLP keeps
it).

Figures, from the vehicle's truth log (plant state at 100 Hz, wall-clock stamped), over the
stall and the `--after-s` (default 8 s) that follow it: the largest tilt (deg; also over the
stall alone, `max_tilt_during_stall_deg`), the largest
distance from the pre-stall hover point (m), the lowest height (m), the LLP's emergencies and
the HLP's command timeouts (vehicle summary), and the recovery time: from SIGCONT until the
vehicle is back within 0.1 m of the hover point and stays there (null: not recovered).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim_vehicle.flights.supervisor import read_endpoints, stop_process  # noqa: E402
from sim_vehicle.links.ports import free_udp_port  # noqa: E402

MODES = ("thrust-torque", "attitude")
HOVER_TIMEOUT_S = 60.0     # onboard start → a steady hover at 1.5 m (exp-hover), at most
STEADY_S = 3.0             # the stall comes after this long within STEADY_M and STEADY_TILT_DEG of 1.5 m
STEADY_M = 0.05
STEADY_TILT_DEG = 3.0
RECOVERED_M = 0.1


def _wait_steady_hover(truth_path: Path, proc, timeout_s: float) -> float:
    """Poll the truth log until the vehicle has hovered steadily at 1.5 m for STEADY_S (a
    fixed wait was not enough on a loaded host: the onboard's start-up took seconds longer);
    the wall time waited. RuntimeError when it never does."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        time.sleep(0.5)
        if proc.poll() is not None:
            raise RuntimeError("onboard exited before hovering")
        rows = _truth(truth_path) if truth_path.exists() else []
        if not rows:
            continue
        t_end = rows[-1][0]
        recent = [r for r in rows if r[0] >= t_end - STEADY_S]
        if rows[0][0] < t_end - STEADY_S and all(abs(r[3] - 1.5) < STEADY_M and abs(r[1]) < 0.2 and abs(r[2]) < 0.2
                                                  and math.degrees(r[4]) < STEADY_TILT_DEG for r in recent):
            return time.monotonic() - t0
    raise RuntimeError(f"no steady hover at 1.5 m within {timeout_s:g} s (host overloaded?)")


def _truth(path: Path) -> list[tuple[float, float, float, float, float]]:
    """(wall_s, x, y, z, tilt_rad) rows of a serve truth log."""
    rows = []
    with open(path) as fh:
        r = csv.reader(fh)
        header = next(r, None)
        if header is None:
            return rows                   # not written yet
        i = {k: header.index(k) for k in ("wall_s", "x0", "x1", "x2", "x7", "x8")}
        for row in r:
            try:
                q1, q2 = float(row[i["x7"]]), float(row[i["x8"]])
                r33 = max(-1.0, min(1.0, 1.0 - 2.0 * (q1 * q1 + q2 * q2)))
                rows.append((float(row[i["wall_s"]]), float(row[i["x0"]]), float(row[i["x1"]]),
                             float(row[i["x2"]]), math.acos(r33)))
            except (ValueError, IndexError):
                continue          # a last line cut short by the stop
    return rows


def figures(truth, stop_wall: float, cont_wall: float, after_s: float) -> dict:
    pre = [r for r in truth if stop_wall - 1.0 <= r[0] < stop_wall]
    if not pre:
        raise RuntimeError("no truth samples before the stall")
    p0 = [sum(r[k] for r in pre) / len(pre) for k in (1, 2, 3)]
    win = [r for r in truth if stop_wall <= r[0] <= cont_wall + after_s]
    during = [r for r in win if r[0] <= cont_wall]
    dist = [math.dist(p0, r[1:4]) for r in win]
    recovered = None
    for k, r in enumerate(win):
        if r[0] >= cont_wall and all(d < RECOVERED_M for d in dist[k:]):
            recovered = r[0] - cont_wall
            break
    return {"hover_point_m": [round(v, 3) for v in p0],
            "max_tilt_deg": round(math.degrees(max(r[4] for r in win)), 2),
            "max_tilt_during_stall_deg": round(math.degrees(max(r[4] for r in during)), 2),
            "max_distance_m": round(max(dist), 3),
            "min_height_m": round(min(r[3] for r in win), 3),
            "recovery_s": None if recovered is None else round(recovered, 2),
            "samples": len(win)}


def fly_stall(mode: str, stall_s: float, work: Path, *, after_s: float = 8.0,
              scenario: str = "exp-hover") -> dict:
    """One hover with one SIGSTOP stall of the onboard; the figures above (a dict)."""
    work.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    truth, vsum, osum = work / "truth.csv", work / "vehicle.json", work / "onboard.json"
    serve = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.cli", "serve", scenario, "--mocap-port", str(port),
         "--truth-log", str(truth), "--summary", str(vsum)],
        stdout=subprocess.PIPE, stderr=open(work / "serve.err", "wb"), cwd=ROOT)
    onboard = None
    try:
        ends = read_endpoints(serve, 60.0)
        onboard = subprocess.Popen(
            [sys.executable, "-m", "onboard.cli", "--vehicle", ends["LINK"], "--mocap", f"udp:127.0.0.1:{port}",
             "--path", scenario, "--controller", "hinf-quat", "--gains", "experiments",
             "--command-mode", mode, "--summary", str(osum), "--log", str(work / "onboard.csv")],
            stderr=open(work / "onboard.err", "wb"), cwd=ROOT)
        try:
            _wait_steady_hover(truth, onboard, HOVER_TIMEOUT_S)
        except RuntimeError as exc:
            raise RuntimeError(f"{exc}: {(work / 'onboard.err').read_text()[-2000:]}") from None
        stop_wall = time.time()
        os.kill(onboard.pid, signal.SIGSTOP)
        time.sleep(stall_s)
        os.kill(onboard.pid, signal.SIGCONT)
        cont_wall = time.time()
        time.sleep(after_s + 0.5)
    finally:
        if onboard is not None:
            try:
                os.kill(onboard.pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
            stop_process(onboard)
        stop_process(serve)
        serve.stdout.close()
    out = {"mode": mode, "stall_s": stall_s, "measured_stall_s": round(cont_wall - stop_wall, 3)}
    out.update(figures(_truth(truth), stop_wall, cont_wall, after_s))
    v = json.loads(vsum.read_text()) if vsum.exists() else {}
    out["llp_emergencies"] = v.get("emergencies")
    out["hlp_command_timeouts"] = v.get("command_timeouts")
    out["motor_stops"] = v.get("motor_stops")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mode", action="append", choices=MODES, default=None)
    ap.add_argument("--stall-s", action="append", type=float, default=None)
    ap.add_argument("--after-s", type=float, default=8.0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--work-dir", default=None)
    args = ap.parse_args(argv)
    modes = args.mode or list(MODES)
    stalls = args.stall_s or [0.3, 1.0]
    base = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="tandem-stall-"))
    rows = []
    print("| stall | mode | max tilt (deg) | max distance (m) | min height (m) | LLP emergencies | recovery (s) |")
    print("|---|---|---|---|---|---|---|")
    for stall in stalls:
        for mode in modes:
            r = fly_stall(mode, stall, base / f"{mode}-{stall:g}", after_s=args.after_s)
            rows.append(r)
            rec = "not recovered" if r["recovery_s"] is None else f"{r['recovery_s']:.2f}"
            print(f"| {r['measured_stall_s']:.2f} s | {mode} | {r['max_tilt_deg']:.1f} | {r['max_distance_m']:.3f} | "
                  f"{r['min_height_m']:.2f} | {r['llp_emergencies']} | {rec} |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "work_dir": str(base)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
