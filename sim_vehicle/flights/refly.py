"""Closed-loop re-fly of a recording: `sim_vehicle refly FILE.mcap` (docs/recording.md).

Open-loop replay (onboard/recording/replay.py) feeds the node the recorded vehicle bytes,
which after the first difference no longer match what the new code would have caused. A
re-fly instead puts a simulated Hummingbird (plant, firmware, serial-link emulation, Vicon)
at the recording's initial state, rebuilds the node from the recording with the overrides,
and replays only what came from *outside* the vehicle, at its recorded times:

* the ground station's MAVLink (every /mavlink/<i>/rx message, handed to the autopilot at
  the same instant relative to the control tick as recorded);
* the team's datagrams (/team/rx: the leader states a follower heard, losses included);
* the recorded mocap outages (gaps of more than 0.1 s in /vicon/datagram, and after its last
  frame): no Vicon frame reaches the node in them.

Then it says how the flown trajectory differs from the recorded one: RMSE per axis, the
largest distance, the mode sequences. The truth is compared where the recording has it (in
process), the estimate otherwise (a real flight). The loop is the fixed-step one of the
in-process autopilot harness (tests/support/inprocess_autopilot.py), at the recording's step
where it says one (`harness_step_s`), else 1 ms.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from onboard.recording.rebuild import Overrides, rebuild
from onboard.recording.reader import b64, read_recording
from onboard.recording.writer import RecordingError

GAP_S = 0.1                 # a Vicon silence this long is an outage of the recording, not jitter
TOLERANCE_M = 0.05


class ReflyError(RuntimeError):
    """A recording that cannot be re-flown; carries the reason."""


def _scenario(meta: dict, scenario_name: str | None):
    from sim_vehicle.experiments.scenario import load_scenario
    if scenario_name:
        return load_scenario(scenario_name)
    text = meta.get("scenario_toml")
    if text:
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / f"{meta.get('scenario', 'recorded')}.toml"
            p.write_text(text)
            sc = load_scenario(str(p))
        if meta.get("iterations") is not None:
            sc = sc.with_iterations(meta["iterations"])
        return sc
    if meta.get("scenario"):
        return load_scenario(meta["scenario"])
    return load_scenario("sitl")


def _first_pose(rec, object_name: str):
    from onboard.links.vicon import ViconError, decode_frame, pose_from_object
    for m in rec.messages:
        if m.topic == "/vicon/datagram":
            try:
                obj = decode_frame(b64(m.data["data"])).find(object_name)
            except ViconError:
                continue
            if obj is not None:
                p, q = pose_from_object(obj)
                return tuple(float(v) for v in p), tuple(float(v) for v in q)
    return None


def _rotors_turning(rec) -> bool:
    from onboard.links.asctec import protocol as hl
    parser = hl.FrameParser("downlink")
    for m in rec.messages:
        if m.topic == "/asctec/downlink":
            for pkt in parser.feed(b64(m.data["data"])):
                if type(pkt) is hl.Imu:
                    return max(pkt.rotor_speed_rad_s) > 100.0
    return False


def _first_control_t(messages) -> float | None:
    from onboard.recording.replay import _command
    for t, data in messages:
        if _command(data) is not None:
            return t
    return None


def _outages(rec, t_end: float) -> list[tuple[float, float]]:
    ts = [m.data["t_s"] for m in rec.messages if m.topic == "/vicon/datagram"]
    if not ts:
        return [(0.0, math.inf)]
    out = [(a, b) for a, b in zip(ts, ts[1:]) if b - a > GAP_S]
    if t_end - ts[-1] > GAP_S:
        out.append((ts[-1] + 1e-9, math.inf))
    return out


def _collapse(modes):
    out = []
    for m in modes:
        if not out or out[-1] != m:
            out.append(m)
    return out


def refly(path, overrides: Overrides = Overrides(), *, scenario: str | None = None, step_s: float | None = None) -> dict:
    from sim_vehicle.links.serial_link import LinkPair
    from sim_vehicle.vehicle.world import link_params, make_vehicle, make_vicon, seeds, vehicle_setup

    rec = read_recording(path)
    meta = rec.metadata
    sc = _scenario(meta, scenario)
    cond = sc.condition(meta.get("condition") or "nominal")
    vid = meta.get("vehicle_id", sc.vehicles[0].id)
    spec = next((v for v in sc.vehicles if v.id == vid), sc.vehicles[0])
    if not meta.get("scenario_toml") and not meta.get("scenario"):
        # a real flight: start where its first Vicon frame saw the vehicle, rotors turning if
        # its first IMU frame says so
        pose = _first_pose(rec, meta.get("mocap_object") or f"hummingbird{vid}")
        if pose is not None:
            spec = dataclasses.replace(spec, id=vid, position_m=pose[0], quaternion=pose[1],
                                       start="airborne" if _rotors_turning(rec) else "ground")
    setup = vehicle_setup(sc, cond, spec)
    sd = seeds(sc, spec.id, meta.get("seed"))
    vehicle = make_vehicle(setup, sd["firmware"])
    vicon = make_vicon(sc, spec, sd["vicon"])
    link = LinkPair(link_params(sc), seed=sd["link"])
    node, ap = rebuild(meta, overrides)
    core = node.core
    x = vehicle.plant.x_view

    # the ground-side inputs, each with its phase: before or after the control tick of its instant
    ground, last_tick_t = [], None
    for m in rec.messages:
        d = m.data
        if m.topic == "/clock/tick":
            last_tick_t = d["t_s"]
        elif m.topic == "/autopilot/config" and ap is not None:
            if d["op"] == "add_link":
                ap.add_link(d["link"], team=d["team"])
            elif d["op"] == "set":
                setattr(ap, d["name"], d["value"])
        elif (m.topic.startswith("/mavlink/") and m.topic.endswith("/rx")) or m.topic == "/team/rx":
            after = last_tick_t is not None and last_tick_t == d["t_s"]
            ground.append((d["t_s"], after, m.topic, d))
    ticks = [m.data["t_s"] for m in rec.messages if m.topic == "/clock/tick"]
    if not ticks:
        raise ReflyError(f"{path}: no control ticks recorded")
    t_end = ticks[-1]
    outages = _outages(rec, t_end)
    dt = float(step_s or meta.get("harness_step_s") or 0.001)
    period = 1.0 / node.control_rate_hz
    parsers: dict = {}
    team_parsers: dict = {}
    if ground and any(topic == "/team/rx" for _, _, topic, _ in ground):
        from onboard.links.mavlink.leader_link import deliver_team_datagram

    def deliver(item, t):
        _, _, topic, d = item
        if topic == "/team/rx":
            p = team_parsers.setdefault(d["source"], mavlink2.MAVLink(None))
            deliver_team_datagram(core.team, p, b64(d["data"]), t)
            return
        if ap is None:
            return
        p = parsers.get(d["link"])
        if p is None:
            p = parsers[d["link"]] = mavlink2.MAVLink(None)
            p.robust_parsing = True
        for msg in p.parse_buffer(b64(d["data"])) or []:
            ap.handle(msg, d["link"], t, t)

    def in_outage(t):
        return any(a <= t < b for a, b in outages)

    flown_t, flown_truth, flown_est, modes = [], [], [], [core.mode.value]
    uplinks = []                                  # (t, bytes) of the re-flight, to align on its first command
    gi = 0
    t = 0.0
    next_ctrl = 0.0
    k = 0
    wall0 = time.perf_counter()
    while t < t_end - 1e-12:
        t = round(t + dt, 9)
        for t_emit, data in vehicle.advance_to(t):
            link.downlink.write(data, t_emit)
        node.receive_vehicle(link.downlink.read(t), t)
        vehicle.receive(link.uplink.read(t), t)
        for t_deliver, datagram in vicon.sample(t, x):
            if not in_outage(t_deliver):
                node.receive_mocap(datagram, t_deliver)
        while gi < len(ground) and ground[gi][0] <= t + 1e-12 and not (ground[gi][1] and ground[gi][0] >= t - 1e-12):
            deliver(ground[gi], t)
            gi += 1
        if t >= next_ctrl - 1e-12:
            next_ctrl += period
            out = node.tick(t)
            if out:
                link.uplink.write(out, t)
                if len(uplinks) < 200:
                    uplinks.append((t, out))
            if ap is not None:
                ap.tick(t, t)
            modes.append(core.mode.value)
            st = core.last_state
            flown_t.append(t)
            flown_truth.append(np.array(x[0:3]))
            flown_est.append(np.array(st.position_m) if st is not None and st.t_s == t else np.full(3, np.nan))
            k += 1
        while gi < len(ground) and ground[gi][0] <= t + 1e-12:
            deliver(ground[gi], t)
            gi += 1
    wall = time.perf_counter() - wall0
    node.close()

    truth = [m.data for m in rec.messages if m.topic == "/tandem/truth"]
    if truth:
        what = "truth"
        rt = np.array([d["t_s"] for d in truth])
        rp = np.array([[d["x_m"], d["y_m"], d["z_m"]] for d in truth])
        fp = np.array(flown_truth)
    else:
        what = "estimate"
        states = [m.data for m in rec.messages if m.topic == "/tandem/state"]
        rt = np.array([d["t_s"] for d in states])
        rp = np.array([[d["x_m"], d["y_m"], d["z_m"]] for d in states]).reshape(-1, 3)
        fp = np.array(flown_est)
    # The re-flight's clock starts with its plant; a real flight's onboard clock with its
    # process, seconds earlier. Set the two side by side at their first control command
    # (a session's commands are replayed at their recorded times, so there the shift is ~0).
    t_rec0 = _first_control_t((m.data["t_s"], b64(m.data["data"])) for m in rec.messages
                              if m.topic == "/asctec/uplink")
    t_fly0 = _first_control_t(uplinks)
    shift = (t_fly0 - t_rec0) if t_rec0 is not None and t_fly0 is not None else 0.0
    ft = np.array(flown_t) - shift
    inside = (rt >= ft[0]) & (rt <= ft[-1]) if len(ft) else np.zeros(len(rt), bool)
    rt, rp = rt[inside], rp[inside]
    fi = np.column_stack([np.interp(rt, ft, fp[:, i]) for i in range(3)]) if len(rt) else np.zeros((0, 3))
    ok = np.all(np.isfinite(fi), axis=1) & np.all(np.isfinite(rp), axis=1)
    err = fi[ok] - rp[ok]
    rec_modes = _collapse(m.data["mode"] for m in rec.messages if m.topic == "/tandem/mode")
    flown_modes = _collapse(modes)
    rmse = {ax: float(np.sqrt(np.mean(err[:, i] ** 2))) if len(err) else float("nan")
            for i, ax in enumerate(("x_m", "y_m", "z_m"))}
    dev = np.linalg.norm(err, axis=1) if len(err) else np.zeros(0)
    return {
        "recording": str(path), "compared": what, "samples": int(len(err)), "flight_s": float(t_end),
        "rmse_m": rmse, "rmse_3d_m": float(np.sqrt(np.mean(dev ** 2))) if len(dev) else float("nan"),
        "max_deviation_m": float(dev.max()) if len(dev) else float("nan"),
        "max_deviation_t_s": float(rt[ok][int(dev.argmax())]) if len(dev) else None,
        "modes_recorded": rec_modes, "modes_reflown": flown_modes, "same_modes": rec_modes == flown_modes,
        "ground_inputs": len(ground), "mocap_outages_s": [[a, b if math.isfinite(b) else None] for a, b in outages],
        "step_s": dt, "time_shift_s": shift, "wall_s": wall, "truncated": rec.truncated,
        "scenario": sc.name, "controller": overrides.controller or meta.get("controller"),
        "params": list(overrides.params), "gains": overrides.gains or meta.get("gains"),
    }


def main_refly(args) -> int:
    import json
    import sys
    try:
        report = refly(args.recording, Overrides(args.controller, args.gains, tuple(args.param)),
                       scenario=args.scenario, step_s=args.step_s)
    except (RecordingError, ReflyError) as exc:
        print(f"sim_vehicle refly: {exc}", file=sys.stderr)
        return 2
    except (KeyError, ValueError, TypeError) as exc:     # metadata of the wrong shape: the file's fault
        print(f"sim_vehicle refly: {args.recording}: {exc}", file=sys.stderr)
        return 2
    within = report["same_modes"] and report["rmse_3d_m"] <= args.tolerance_m
    report["tolerance_m"] = args.tolerance_m
    report["within_tolerance"] = within
    if args.json == "-":
        json.dump(report, sys.stdout, indent=1)
        print()
    elif args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1))
    r = report["rmse_m"]
    line = (f"{args.recording}: re-flown {report['flight_s']:.1f} s in {report['wall_s']:.1f} s; {report['compared']} "
            f"RMSE x {r['x_m']:.4f} y {r['y_m']:.4f} z {r['z_m']:.4f} m, max deviation {report['max_deviation_m']:.4f} m"
            f" at t={report['max_deviation_t_s'] or 0:.2f} s; modes "
            + ("the same" if report["same_modes"] else f"DIFFER: recorded {report['modes_recorded']} re-flown "
               f"{report['modes_reflown']}"))
    print(line, file=sys.stderr if args.json == "-" else sys.stdout)
    return 0 if within else 1
