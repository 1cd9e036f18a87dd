"""`sim_vehicle run -n 2 --speedup K` on the lock-step clock, flown by MAVSDK (asyncio API):
both vehicles at once arm, take off, fly a 3-waypoint mission and land; meanwhile a
pymavlink listener on the ground-station port measures how fast each vehicle's
`time_boot_ms` (ATTITUDE) advances against the wall clock.

    python benchmarks/lockstep_run_mavsdk.py [--speedup 4] [--window-s 0]

Prints per vehicle the phases with their wall times, the failsafe/warning events the
onboard logged, and the measured time_boot_ms rate / wall (target: K ± 5 %), and the
launcher's pace line: how long the clock slept waiting for the pace and how fast the rounds
themselves went — a pace short of K with ~0 s slept is CPU-bound, not the pacing. With
`--window-s W` (e.g. 60 at --speedup 1) it only measures the rate over W s of wall time.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.support.sitl_run import start_sitl, stop_sitl  # noqa: E402

TAKEOFF_ALT_M = 1.5


def listen_time_boot(port: int, stop: threading.Event, out: dict) -> None:
    from pymavlink import mavutil
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250)
    last_hb = 0.0
    while not stop.is_set():
        msg = m.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
        now = time.monotonic()
        if now - last_hb > 1.0:        # a ground station's heartbeat, as QGroundControl sends
            m.mav.heartbeat_send(6, 8, 0, 0, 0)
            last_hb = now
        if msg is None:
            continue
        s = msg.get_srcSystem()
        out.setdefault(s, {"first": (now, msg.time_boot_ms)})["last"] = (now, msg.time_boot_ms)


async def fly_one(port: int, speedup: float, log) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from tests.interop.test_mavsdk import Drone, _healthy, _offset, _t, _until
    from mavsdk.asyncio.plugins.mission import MissionItem, MissionPlan
    k = max(1.0, speedup)
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as mav:
        await _t(mav.add_any_connection(f"udpin://0.0.0.0:{port}"))
        system = await _t(mav.first_autopilot(timeout_s=10.0), 12.0)
        d = Drone(mav, system)
        t0 = time.monotonic()
        try:
            await _until("health", d.telemetry.health, _healthy, 15.0)
            home = await _t(d.telemetry.home())
            await _t(d.action.set_takeoff_altitude(TAKEOFF_ALT_M))
            await _t(d.action.arm())
            await _t(d.action.takeoff())
            await _until("take-off altitude", d.telemetry.position,
                         lambda p: abs(p.relative_altitude_m - TAKEOFF_ALT_M) < 0.2, 20.0 / k + 5)
            log(port, f"airborne at {TAKEOFF_ALT_M} m after {time.monotonic() - t0:.1f} s wall")
            items = []
            for north, east in [(0.0, 1.0), (1.0, 1.0), (0.0, 0.0)]:
                lat, lon = _offset(home.latitude_deg, home.longitude_deg, north, east)
                items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=TAKEOFF_ALT_M,
                                         speed_m_s=0.8, is_fly_through=False, acceptance_radius_m=0.15,
                                         yaw_deg=0.0, loiter_time_s=0.0,
                                         vehicle_action=MissionItem.VehicleAction.NONE))
            await _t(d.mission.set_return_to_launch_after_mission(False))
            await _t(d.mission.upload_mission(MissionPlan(items)), 10.0)
            await _t(d.mission.start_mission())
            await _until("mission finished", d.mission.mission_progress,
                         lambda p: p.current == p.total == len(items), 40.0 / k + 10, 0.05)
            log(port, f"mission 3/3 after {time.monotonic() - t0:.1f} s wall")
            await _t(d.action.land())
            await _until("landed", d.telemetry.in_air, lambda v: not v, 40.0 / k + 10, 0.05)
            await _until("disarmed", d.telemetry.armed, lambda v: not v, 15.0 / k + 10, 0.05)
            pos = await _t(d.telemetry.position_velocity_ned())
            log(port, f"landed and disarmed after {time.monotonic() - t0:.1f} s wall at "
                      f"{pos.position.north_m:.2f}, {pos.position.east_m:.2f}")
        finally:
            d.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument("--window-s", type=float, default=0.0, help="only measure time_boot_ms over this wall window")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="tandem-run-mavsdk-") as tmp:
        sitl = start_sitl(Path(tmp), 2, "--speedup", f"{args.speedup:g}")
        rates: dict = {}
        stop = threading.Event()
        th = threading.Thread(target=listen_time_boot, args=(sitl.gcs_port, stop, rates), daemon=True)
        th.start()
        ok = True
        try:
            if args.window_s > 0:
                time.sleep(args.window_s)
            else:
                def log(port, text):
                    print(f"vehicle on {port}: {text}", flush=True)

                async def both():
                    await asyncio.gather(*(fly_one(sitl.api_port + i, args.speedup, log) for i in range(2)))
                try:
                    asyncio.run(both())
                except BaseException as exc:      # noqa: BLE001 - reported, then the logs
                    ok = False
                    print(f"FAILED: {exc!r}")
        finally:
            stop.set()
            th.join(2)
            logs = sitl.logs()
            stop_sitl(sitl)
            # the launcher's last word: the pace it reached and what limited it (ClockMaster.pace_summary)
            pace = [line for line in sitl.stderr().splitlines() if "lock-step pace" in line]
        for s, r in sorted(rates.items()):
            (w0, b0), (w1, b1) = r["first"], r["last"]
            ratio = (b1 - b0) / 1000.0 / (w1 - w0) if w1 > w0 else float("nan")
            err = ratio / args.speedup - 1.0
            print(f"sysid {s}: time_boot_ms advanced {(b1 - b0) / 1000:.2f} s in {w1 - w0:.2f} s wall: "
                  f"{ratio:.3f}x ({100 * err:+.1f} % of {args.speedup:g}x)")
        for line in pace:
            print(line.strip())
        events = [line for line in logs.splitlines() if "WARNING" in line or "failsafe" in line.lower()
                  or "CRITICAL" in line]
        print(f"warning/failsafe lines in the logs: {len(events)}")
        for line in events[:20]:
            print("  " + line)
    return 0 if ok and not math.isnan(0.0) else 1


if __name__ == "__main__":
    sys.exit(main())
