"""`sim_vehicle serve`: one simulated Hummingbird in real time, behind a real serial link.

The process owns a pseudo-terminal (or a UDP port) that the onboard process opens exactly
as it would open the XBee on /dev/ttyUSB0, and streams the Vicon Tracker UDP object
stream of the vehicle's pose. Plant and firmware run on a 1 ms tick against the wall
clock; the link emulation (57600 baud, latency, loss) paces the bytes.

The vehicle is held still until the first byte arrives from the ground (like a vehicle
sitting on its launch point while the ground station boots), so that an airborne start
does not run into the HLP's 300 ms command timeout before the onboard process is up.
Stdout carries one line per endpoint for whoever started it::

    LINK serial:/dev/pts/7:57600
    MOCAP udp:127.0.0.1:51001
    READY

`sim_vehicle run` starts one of these per vehicle with `vehicle_id` (which also names the
Vicon object `hummingbird<ID>`), `position_m` (the start position, overriding the
scenario's) and `speedup` K: the plant, the firmware, the link and the Vicon stream then run
on sim time = K·(wall time since the first uplink byte), and every sleep is scaled by 1/K.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import os
import select
import selectors
import signal
import time

import numpy as np

from onboard.flightlog import CsvLog
from onboard.links.asctec import protocol as proto
from sim_vehicle.flights.lockstep import PAUSE_S, past_the_end   # PAUSE_S: a round this late (wall) is a stall ridden out
from sim_vehicle.links.serial_link import PtyEndpoint, UdpEndpoint
from sim_vehicle.experiments.scenario import Scenario, VehicleSpec
from sim_vehicle.vehicle.vicon import ViconUdpSender
from sim_vehicle.vehicle.world import link_params, make_vehicle, make_vicon, seeds, vehicle_setup

TRUTH_COLUMNS = ["wall_s", "t_s"] + [f"x{i}" for i in range(17)]
TRUTH_PERIOD_S = 0.01


# The scripted hand of `serve --hand-tilt` (sim time from the first SUBSCRIPTION packet the
# HLP takes: the bench check's link set-up, which a loaded host may retry for seconds): three
# tilts of 25° — right side down (+roll), nose down (+pitch), nose left (+yaw) — each 1 s out,
# 1 s held, 1 s back, with 2 s level between them (the check prompts only once the vehicle has
# been still for 0.5 s); then level. The bench check's sign test asks for exactly these
# (onboard/bench.py).
HAND_TILT_SCRIPT = ((3.0, 0), (8.0, 1), (13.0, 2))     # (start s, axis 0 roll / 1 pitch / 2 yaw)
HAND_TILT_RAD = math.radians(25.0)


def hand_pose(t_s: float, script=HAND_TILT_SCRIPT) -> tuple[np.ndarray, np.ndarray]:
    """(quaternion, body rates) of the scripted hand at `t_s`; `script`: its (start s, axis) tilts."""
    from onboard.model.quaternion import from_euler
    angles = [0.0, 0.0, 0.0]
    rates = np.zeros(3)
    for start, axis in script:
        u = t_s - start
        if 0.0 <= u < 3.0:
            # smooth ramps: a = A (1 − cos πu)/2 out, hold, back
            if u < 1.0:
                angles[axis] = HAND_TILT_RAD * 0.5 * (1.0 - math.cos(math.pi * u))
                w = HAND_TILT_RAD * 0.5 * math.pi * math.sin(math.pi * u)
            elif u < 2.0:
                angles[axis], w = HAND_TILT_RAD, 0.0
            else:
                v = u - 2.0
                angles[axis] = HAND_TILT_RAD * 0.5 * (1.0 + math.cos(math.pi * v))
                w = -HAND_TILT_RAD * 0.5 * math.pi * math.sin(math.pi * v)
            rates[axis] = w          # one axis at a time from level: Euler rate = body rate
    return from_euler(*angles), rates


FAULTS = {"swap-roll-pitch": "the IMU reports roll as pitch and pitch as roll (and their rates)",
          "no-imu-subscription": "the HLP ignores SUBSCRIPTION's IMU period (the IMU stays at 20 ms)",
          "crc-errors=RATE": "this fraction of downlink frames goes out with a corrupted CRC",
          "vicon-name=NAME": "the Vicon stream names the vehicle's object NAME"}


def parse_faults(items) -> dict:
    """`--fault` strings → {name: value}; ValueError naming the bad one."""
    out: dict = {}
    for item in items:
        name, sep, value = item.partition("=")
        if name in ("swap-roll-pitch", "no-imu-subscription") and not sep:
            out[name] = True
        elif name == "crc-errors" and sep:
            try:
                rate = float(value)
            except ValueError:
                rate = -1.0
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"--fault {item!r}: the rate must be a number in [0, 1]")
            out[name] = rate
        elif name == "vicon-name" and sep and value:
            out[name] = value
        else:
            raise ValueError(f"--fault {item!r}: expected one of {', '.join(FAULTS)}")
    return out


def served_vehicle(scenario: Scenario, *, vehicle_index: int = 0, vehicle_id: int | None = None,
                   position_m=None) -> VehicleSpec:
    """The vehicle `serve` flies: the scenario's vehicle `vehicle_index`, or, with `vehicle_id`,
    the scenario's vehicle of that id if it lists one and otherwise its first vehicle as a
    template renamed to that id; `position_m` (x, y, z) replaces the start position."""
    spec = scenario.vehicles[vehicle_index]
    if vehicle_id is not None:
        if not 1 <= int(vehicle_id) <= 254:
            raise ValueError(f"vehicle id must be 1..254 (got {vehicle_id})")
        spec = next((v for v in scenario.vehicles if v.id == vehicle_id), spec)
        spec = dataclasses.replace(spec, id=int(vehicle_id))
    if position_m is not None:
        position = tuple(float(v) for v in position_m)
        if len(position) != 3 or not all(math.isfinite(v) for v in position):
            raise ValueError(f"position must be three finite numbers x,y,z in m (got {position_m!r})")
        spec = dataclasses.replace(spec, position_m=position)
    return spec


class SimClock:
    """Sim time: 0 until started, then speedup·(monotonic − t0)."""

    def __init__(self, speedup: float = 1.0, monotonic=time.monotonic):
        if not (math.isfinite(speedup) and speedup > 0.0):
            raise ValueError(f"speedup must be a positive number (got {speedup})")
        self.speedup = float(speedup)
        self._monotonic = monotonic
        self.t0: float | None = None

    def start(self) -> None:
        self.t0 = self._monotonic()

    def __call__(self) -> float:
        if self.t0 is None:
            return 0.0
        if self.speedup == 1.0:
            return self._monotonic() - self.t0
        return self.speedup * (self._monotonic() - self.t0)

    def wall_s(self, sim_s: float) -> float:
        """How long `sim_s` of sim time lasts on the wall clock."""
        return sim_s if self.speedup == 1.0 else sim_s / self.speedup


def mocap_cut_by_sigusr1() -> dict:
    """SIGUSR1 cuts the Vicon stream, the next one restores it (``{"on": True}`` while cut): the
    markers covered, the tracking PC stopped — the mocap-loss failsafe of one vehicle of a team,
    on demand (a test aid of both clocks' serve)."""
    cut = {"on": False}

    def _toggle(signum, frame):
        cut["on"] = not cut["on"]

    signal.signal(signal.SIGUSR1, _toggle)
    return cut


def serve(scenario: Scenario, condition: str, *, vehicle_index: int = 0, link: str = "pty",
          mocap_host: str = "127.0.0.1", mocap_port: int = 51001, truth_log: str | None = None,
          capture: str | None = None, summary: str | None = None, seed: int | None = None,
          duration_s: float | None = None, out=print, vehicle_id: int | None = None,
          position_m=None, speedup: float = 1.0, faults: dict | None = None, hand_tilt: bool = False,
          pty_fds: tuple[int, int] | None = None) -> int:
    """`faults` (test aids of the bench check, parse_faults): injected vehicle faults;
    `hand_tilt`: while the vehicle rests on the floor with its motors off, a scripted hand
    tilts it (HAND_TILT_SCRIPT) — the operator of the bench check's sign test; `pty_fds`: the
    (master, slave) of the pty its launcher opened (serial_link.open_raw_pty), served instead of
    a new one."""
    spec = served_vehicle(scenario, vehicle_index=vehicle_index, vehicle_id=vehicle_id, position_m=position_m)
    sim_clock = SimClock(speedup)
    cond = scenario.condition(condition)
    setup = vehicle_setup(scenario, cond, spec)
    faults = dict(faults or {})
    if faults:
        hlp = dataclasses.replace(setup.firmware.hlp,
                                  fault_swap_roll_pitch=bool(faults.get("swap-roll-pitch", False)),
                                  fault_ignore_imu_subscription=bool(faults.get("no-imu-subscription", False)),
                                  fault_crc_error_rate=float(faults.get("crc-errors", 0.0)))
        setup = dataclasses.replace(setup, firmware=dataclasses.replace(setup.firmware, hlp=hlp))
    sd = seeds(scenario, spec.id, seed)
    # Load every compiled kernel on a throw-away copy first, so the real clock never waits
    # for numba once it runs.
    spare = make_vehicle(setup, sd["firmware"])
    spare.advance_to(0.05)
    make_vicon(scenario, spec, sd["vicon"]).sample(0.05, spare.plant.x_view)
    vehicle = make_vehicle(setup, sd["firmware"])
    vicon = make_vicon(scenario, spec, sd["vicon"])
    if "vicon-name" in faults:
        vicon.object_name = str(faults["vicon-name"])
    # as onboard/process.py: what lives for the whole run leaves the collector's reach, so a
    # full collection does not hold the plant's clock for tens of ms
    gc.collect()
    gc.freeze()
    params = link_params(scenario)
    clock = {"t0": None}

    if link == "pty":
        endpoint = PtyEndpoint(params, seed=sd["link"], clock=sim_clock, fds=pty_fds)
    elif link.startswith("udp:"):
        host, _, port = link[4:].rpartition(":")
        endpoint = UdpEndpoint(host or "127.0.0.1", int(port), params, seed=sd["link"], clock=sim_clock)
    else:
        raise ValueError(f"--link must be pty or udp:HOST:PORT (got {link!r})")
    writer = None
    if capture:
        from onboard.links.capture import TIME_BASE_SIM, CaptureWriter
        writer = CaptureWriter(capture, metadata={"end": "vehicle", "scenario": scenario.name,
                                                  "condition": condition}, clock=sim_clock,
                               time_base=TIME_BASE_SIM)
    sender = ViconUdpSender(mocap_host, mocap_port)
    log = CsvLog(truth_log, TRUTH_COLUMNS) if truth_log else None

    stopping = {"flag": False}

    def _stop(signum, frame):
        stopping["flag"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    mocap_cut = mocap_cut_by_sigusr1()

    out(f"LINK {endpoint.spec}")
    out(f"MOCAP udp:{mocap_host}:{mocap_port}")
    out("READY")
    sel = selectors.DefaultSelector()
    sel.register(endpoint.fileno(), selectors.EVENT_READ)
    next_truth = 0.0
    late_ms = 0
    hand_t0 = None
    try:
        while not stopping["flag"]:
            if clock["t0"] is None:
                # Held until the ground speaks: the first uplink byte starts the clock.
                if sel.select(0.05):
                    sim_clock.start()
                    clock["t0"] = sim_clock.t0
                    clock["t0_wall"] = time.time()
                continue
            now = sim_clock()
            if hand_tilt and not vehicle.motors_on:
                if hand_t0 is None and vehicle.hlp.packets_by_type.get(proto.TYPE_SUBSCRIPTION):
                    hand_t0 = now
                vehicle.plant.hold_by_hand(*hand_pose(now - hand_t0 if hand_t0 is not None else -1.0))
            up = endpoint.poll(now)
            if up:
                if writer:
                    writer.write(0, up)
                vehicle.receive(up, now)
            for t_emit, data in vehicle.advance_to(now):
                if writer:
                    writer.write(1, data)
                endpoint.send(data, t_emit)
            endpoint.flush(now)
            x = vehicle.plant.x_view
            for _, datagram in vicon.sample(now, x):
                if not mocap_cut["on"]:
                    sender.send(datagram)
            if log is not None and now >= next_truth:
                log.write([time.time(), vehicle.t_s] + x.tolist())
                next_truth += TRUTH_PERIOD_S
            if duration_s is not None and now >= duration_s:
                break
            # Sleep to the next millisecond tick or the next link delivery, whichever is first;
            # wake early when the ground writes.
            due = [now + 0.001 - (now % 0.001)]
            nd = endpoint.next_due_s()
            if nd is not None:
                due.append(nd)
            wait = min(due) - sim_clock()
            if wait < -0.005:
                late_ms += 1
            sel.select(max(0.0, sim_clock.wall_s(wait)))
    finally:
        counters = dict(vehicle.counters)
        counters["late_ticks"] = late_ms
        counters["t_s"] = vehicle.t_s
        # The wall-clock instant of plant t = 0: truth samples are placed on the wall clock
        # by their plant time, not by when the (possibly late) loop wrote them.
        counters["t0_wall_s"] = clock.get("t0_wall")
        counters["touchdowns"] = [list(td) for td in vehicle.plant.touchdowns]
        if speedup != 1.0:
            counters["speedup"] = float(speedup)
        if vehicle_id is not None:
            counters["vehicle_id"] = spec.id
        if summary:
            with open(summary, "w") as fh:
                json.dump(counters, fh, indent=1)
        if log is not None:
            log.close()
        if writer is not None:
            writer.close()
        sender.close()
        endpoint.close()
        sel.close()
    return 0


FENCE_TIMEOUT_S = 10.0      # fenced bytes are in the kernel before the grant names them: only a bug waits this long


def serve_lockstep(scenario: Scenario, condition: str, clock_address: str, *,
                   mocap_host: str = "127.0.0.1", mocap_port: int = 51001, truth_log: str | None = None,
                   summary: str | None = None, seed: int | None = None, out=print,
                   vehicle_id: int | None = None, position_m=None, pty_fds: tuple[int, int] | None = None) -> int:
    """`serve --clock lockstep:ADDRESS`: the vehicle side of a lock-step flight (`pty_fds` as
    in `serve`).

    Runs exactly the in-process runner's vehicle side (runner.VehicleSide: plant, firmware,
    both BytePipes, the Vicon emulator) on the simulated time the clock master grants
    (sim_vehicle/flights/lockstep.py). Each GRANT names the onboard's next control tick and
    the uplink bytes it wrote at its last one ((t, length) per write): those are read from the
    pty and written into the uplink pipe at t, then every instant up to the tick is run; each
    downlink chunk is written to the pty and each Vicon datagram sent when the model delivers
    it, and the DONE reports both ((kind, t, length), in order) so that the onboard feeds its
    node exactly those, with those stamps. The truth log gets one row per control tick,
    stamped with simulated time only (wall_s NaN: two runs give byte-identical logs).

    On a RUN (a single vehicle at --speedup max, over the pair channel the master handed
    both processes) the serve plays the master's part for its onboard up to a horizon: the
    same grants and the same end rule, straight to the onboard, and one DONE to the master
    per horizon — the master is off the path of every control period."""
    from onboard.links.simclock import ClockClient, read_exactly
    from sim_vehicle.flights.runner import VehicleSide

    spec = served_vehicle(scenario, vehicle_id=vehicle_id, position_m=position_m)
    cond = scenario.condition(condition)
    # Load every compiled kernel on a throw-away copy first (as the wall-clock serve does):
    # otherwise the first grant loads them, seconds of wall time inside the flight loop.
    VehicleSide(scenario, cond, spec, seed).step_until(0.0, 0.05, lambda d, t: None, lambda d, t: None)
    side = VehicleSide(scenario, cond, spec, seed)
    gc.collect()
    gc.freeze()
    endpoint = PtyEndpoint(link_params(scenario), fds=pty_fds)   # its fds only: the pipes are the side's
    sender = ViconUdpSender(mocap_host, mocap_port)
    log = CsvLog(truth_log, TRUTH_COLUMNS) if truth_log else None
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)           # Ctrl-C goes to the master, which stops us
    mocap_cut = mocap_cut_by_sigusr1()     # at whatever simulated instant it arrives: not repeatable
    out(f"LINK {endpoint.spec}")
    out(f"MOCAP udp:{mocap_host}:{mocap_port}")
    client = ClockClient(clock_address, "vehicle", spec.id, pair=True)
    out("READY")
    fd = endpoint.master_fd
    delivered: list = []
    downlink = bytearray()

    def to_pty(data: bytes, t: float) -> None:
        downlink.extend(data)            # written once per grant: one syscall, the fence keeps the chunks
        delivered.append(("v", t, len(data)))

    def flush_pty() -> None:
        view = memoryview(downlink)
        while view:
            try:
                n = os.write(fd, view)
            except BlockingIOError:
                select.select([], [fd], [], 1.0)
                continue
            view = view[n:]
        view.release()
        downlink.clear()

    def to_mocap(datagram: bytes, t: float) -> None:
        if mocap_cut["on"]:
            return                         # never sent: not in the fence either
        before = sender.sent
        sender.send(datagram)
        if sender.sent > before:
            delivered.append(("m", t, len(datagram)))

    t = 0.0
    # told once, with the first DONE: the onboard's mocap fence then reads only this sender
    # (simclock.FencedSocket), so a datagram from outside the run cannot take a frame's place
    mocap_from = list(sender.source_address())

    def grant(uplink, t_s: float) -> dict:
        """The vehicle side of one round: the onboard's uplink in, every instant up to its tick
        t_s run; the DONE with the fences of what went out."""
        nonlocal t, delivered, mocap_from
        for t_w, n in uplink:
            side.uplink(read_exactly(fd, int(n), FENCE_TIMEOUT_S, f"vehicle {spec.id} uplink"), float(t_w))
        delivered = []
        t = side.step_until(t, t_s, to_pty, to_mocap)
        flush_pty()
        if log is not None:
            log.write([math.nan, t] + side.x_view.tolist())
        done = {"op": "done", "t_s": t, "inputs": delivered, "t_before_s": side.t_before_tick}
        if mocap_from is not None:
            done["mocap_from"], mocap_from = mocap_from, None
        return done

    # A pair run's state: what the master's loop keeps per vehicle (lockstep.ClockMaster.run)
    pair = {"next_s": 0.0, "uplink": [], "t_end": None, "last": None}

    def over(instant) -> bool:
        return past_the_end(instant, [pair["t_end"]])

    def pair_run(until_s: float):
        """Rounds with the onboard over the pair channel, the master's loop for one vehicle
        (same grants, same end rule), while the tick is at most `until_s`; the DONE for the
        master, or None if the onboard went away (the master names it) or a stop came."""
        rounds, pauses, paused_s = 0, 0, 0.0
        wall_start = wall = time.monotonic()
        ended = False
        while True:
            sim_s = pair["next_s"]
            g = grant(pair["uplink"], sim_s)
            instants = [x for x in (pair["last"], g["t_before_s"]) if x is not None]
            if instants and over(max(instants)):
                ended = True                   # in process, the loop ended before this tick
                break
            og = {"op": "grant", "t_s": g["t_s"], "inputs": g["inputs"]}
            if "mocap_from" in g:
                og["mocap_from"] = g["mocap_from"]
            if not client.send_pair(og):
                return None
            while True:
                r, via_pair = client.receive_any()
                if via_pair or r["op"] == "stop":
                    break
            if not via_pair:
                return r                       # the master's stop
            pair["uplink"] = r.get("uplink", [])
            pair["next_s"] = float(r["next_s"])
            pair["t_end"] = r.get("t_end_s")
            pair["last"] = r["t_s"] if pair["last"] is None else max(pair["last"], r["t_s"])
            rounds += 1
            now = time.monotonic()
            if now - wall > PAUSE_S:           # a stop of either process, ridden out
                pauses += 1
                paused_s += now - wall
            wall = now
            if over(pair["last"]):
                ended = True
                break
            if pair["next_s"] > until_s:
                break
        return {"op": "done", "over": ended, "sim_s": sim_s, "rounds": rounds, "next_s": pair["next_s"],
                "wall_s": time.monotonic() - wall_start, "pauses": pauses, "paused_s": paused_s}

    reason = "stopped"
    try:
        while True:
            msg = client.receive()
            if msg["op"] == "stop":
                reason = msg.get("reason", "stopped")
                break
            if msg["op"] == "grant":
                client.send(grant(msg.get("uplink", ()), float(msg["t_s"])))
            elif msg["op"] == "run":
                done = pair_run(float(msg["until_s"]))
                if done is None:
                    continue                   # the onboard died: the master stops us
                if done["op"] == "stop":
                    reason = done.get("reason", "stopped")
                    break
                client.send(done)
    finally:
        counters = dict(side.vehicle.counters)
        counters["late_ticks"] = 0
        counters["t_s"] = side.vehicle.t_s
        counters["t0_wall_s"] = None
        counters["clock"] = "lockstep"
        counters["touchdowns"] = [list(td) for td in side.vehicle.plant.touchdowns]
        counters["stop_reason"] = reason
        if vehicle_id is not None:
            counters["vehicle_id"] = spec.id
        if summary:
            with open(summary, "w") as fh:
                json.dump(counters, fh, indent=1)
                fh.flush()
                os.fsync(fh.fileno())
        if log is not None:
            log.close()
        sender.close()
        endpoint.close()
        client.close()
    return 0
