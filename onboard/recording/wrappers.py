"""Recording at the node's feeding points: wrappers with the interface of what they wrap.

`RecordingNode(node, recorder)` behaves as the `OnboardNode` it wraps (every other
attribute is the node's) and records each call — the bytes and the exact time the driver
handed in — before forwarding it, then what the node answered. `RecordingAutopilot` does
the same for `MavlinkAutopilot.handle` / `tick` and packs every message it answers as the
link will pack it (one pymavlink MAVLink object per link, the same sequence numbers), so
the recorded bytes are the bytes sent. A driver records by wrapping, one line each; the
node's logic is not copied anywhere.

Not recorded bit-exactly: MAVLink signing (the signature carries a wall-clock timestamp).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink.endpoints import pack_as_link
from onboard.recording.writer import KICK_EVERY_TICKS, Recorder

# The decoded channels (state, command, poses, truth) at 10 Hz of a 50 Hz loop, as PX4's
# logger keeps vehicle_local_position at 100 ms in its default profile: they are views for
# plots and a 3D panel, and at 50 Hz they were a third of a recording. Nothing is lost: the
# raw channels keep every byte at its instant, and `onboard replay` (its --plot) recomputes
# every tick's command from them (docs/recording.md, "Size").
DECODED_EVERY_TICKS = 5


def _round(values, digits: int) -> list:
    return [round(float(v), digits) for v in values]


class RecordingNode:
    """An `OnboardNode` that records its inputs and outputs (module docstring)."""

    def __init__(self, node, recorder: Recorder, truth=None):
        """`truth()`: the plant's true state vector where a simulator knows it (in process)."""
        d = self.__dict__
        d["_node"] = node
        d["recorder"] = recorder
        d["_truth"] = truth
        d["_ticks"] = 0
        d["_kick_due"] = False
        d["_seen"] = {"mode": None, "n_events": 0}     # what the decoded channels told so far (_decoded_messages)
        d["_frame"] = f"hummingbird{node.vehicle_id}"

    def __getattr__(self, name):
        return getattr(self._node, name)

    def __setattr__(self, name, value):
        setattr(self._node, name, value)

    # -- inputs
    def receive_vehicle(self, data: bytes, t_s: float) -> None:
        if data:
            self.recorder.write("/asctec/downlink", t_s, {"t_s": t_s, "data": bytes(data)})
        self._node.receive_vehicle(data, t_s)

    def receive_mocap(self, datagram: bytes, t_s: float) -> None:
        self.recorder.write("/vicon/datagram", t_s, {"t_s": t_s, "data": bytes(datagram)})
        self._node.receive_mocap(datagram, t_s)

    def idle(self) -> None:
        """The driver is done with the control step and waits: the writer thread gets its kick
        now, after every KICK_EVERY_TICKS ticks. Kicked from inside the tick, the OS could run
        the woken thread on the loop's CPU in the middle of the tick (a wake-up preemption; the
        thread then blocks on the GIL the loop holds), which showed in the step's p99."""
        if self._kick_due:
            self.__dict__["_kick_due"] = False
            self.recorder.kick()
        self._node.idle()

    def tick(self, t_s: float, wall_time_s: float | None = None) -> bytes:
        rec = self.recorder
        k = self._ticks
        self.__dict__["_ticks"] = k + 1
        # no wall clock (in process): the field is left out, not null (onboard/recording/schemas.py)
        rec.write("/clock/tick", t_s, {"tick": k, "t_s": t_s} if wall_time_s is None else
                  {"tick": k, "t_s": t_s, "wall_s": wall_time_s})
        out = self._node.tick(t_s, wall_time_s)
        if out:
            rec.write("/asctec/uplink", t_s, {"tick": k, "t_s": t_s, "data": bytes(out)})
        self._decoded(k, t_s)
        if k % KICK_EVERY_TICKS == 0:
            self.__dict__["_kick_due"] = True        # kicked when the driver is idle (idle)
        return out

    # -- decoded channels, for people
    def _decoded(self, k: int, t_s: float) -> None:
        """A snapshot of what the tick flew with, by reference only (cheap, in the loop): the
        core replaces its last state, reference and command every step and never changes them
        in place (the estimator hands out copies), and its events only grow. The comparisons
        and the messages are the recorder's (`_decoded_messages`, in its writer thread when it
        has one, in order with the writes)."""
        core = self._node.core
        truth = self._truth()[0:10].copy() if k % DECODED_EVERY_TICKS == 0 and self._truth is not None else None
        self.recorder.defer(_decoded_messages, self._seen, k, t_s, core.mode, core.events, len(core.events), truth,
                            core.last_state, core.last_reference, core.last_command, self._frame)

    def close(self) -> None:
        try:
            self._node.close()
        finally:
            self.recorder.close()
            if self.recorder.error is not None:
                import sys
                print(f"onboard: {self.recorder.error}", file=sys.stderr)


class RecordingAutopilot:
    """A `MavlinkAutopilot` that records every message handed to it and every one it sends
    (module docstring). `links`: the links the autopilot already serves, {link_id: team}."""

    def __init__(self, autopilot, recorder: Recorder, links: dict | None = None):
        d = self.__dict__
        d["_ap"] = autopilot
        d["recorder"] = recorder
        d["_packers"] = {}
        for link_id, team in (links or {}).items():
            self._add_packer(link_id, team, t_s=0.0)

    def __getattr__(self, name):
        return getattr(self._ap, name)

    def __setattr__(self, name, value):
        # e.g. the process's `autopilot.time_scale = K`: part of what replay must rebuild
        if isinstance(value, (int, float, str, bool)) or value is None:
            self.recorder.write("/autopilot/config", 0.0, {"t_s": 0.0, "op": "set", "name": name, "value": value})
        setattr(self._ap, name, value)

    def _add_packer(self, link_id: int, team: bool, t_s: float) -> None:
        self.recorder.write("/autopilot/config", t_s, {"t_s": t_s, "op": "add_link", "link": int(link_id),
                                                       "team": bool(team)})
        self._packers[int(link_id)] = mavlink2.MAVLink(None, srcSystem=self._ap.sysid, srcComponent=self._ap.compid)

    def add_link(self, link_id: int, team: bool = False, **options) -> None:
        self._add_packer(link_id, team, t_s=0.0)
        self._ap.add_link(link_id, team=team, **options)     # signed=, serial= (docs/signing.md)

    def handle(self, msg, link_id: int, t_s: float, wall_s: float) -> list:
        d = {"link": int(link_id), "t_s": t_s, "data": bytes(msg.get_msgbuf()), "msg": msg.get_type()}
        if wall_s is not None:
            d["wall_s"] = wall_s
        self.recorder.write(f"/mavlink/{link_id}/rx", t_s, d)
        out = self._ap.handle(msg, link_id, t_s, wall_s)
        self._sent(out, t_s)
        return out

    def tick(self, t_s: float, wall_s: float) -> list:
        self.recorder.write("/autopilot/tick", t_s, {"t_s": t_s} if wall_s is None else {"t_s": t_s, "wall_s": wall_s})
        out = self._ap.tick(t_s, wall_s)
        self._sent(out, t_s)
        return out

    def _sent(self, pairs, t_s: float) -> None:
        packers, rec = self._packers, self.recorder
        for link_id, msg in pairs:
            for i in (packers if link_id is None else (link_id,)):
                mav = packers.get(i)
                if mav is None:
                    continue
                buf = pack_as_link(msg, mav)
                rec.write(f"/mavlink/{i}/tx", t_s, {"link": i, "t_s": t_s, "data": buf, "msg": msg.get_type()})


def _decoded_messages(seen, k, t_s, mode, events, n_events, truth, st, ref, command, frame):
    """The decoded channels of one tick from RecordingNode._decoded's snapshot; `seen` (the
    mode and the number of events told so far) is updated here, in the order of the ticks."""
    out = []
    mode = mode.value
    if mode != seen["mode"]:
        seen["mode"] = mode
        out.append(("/tandem/mode", t_s, {"t_s": t_s, "mode": mode}))
    if n_events > seen["n_events"]:
        for ev in events[seen["n_events"]:n_events]:
            out.append(("/tandem/events", t_s, {"t_s": ev.t_s, "severity": ev.severity, "text": ev.text}))
        seen["n_events"] = n_events
    if k % DECODED_EVERY_TICKS:
        return out                  # between the 10 Hz samples
    stamp = {"sec": int(t_s), "nsec": int(round((t_s - int(t_s)) * 1e9)) % 1000000000}
    if truth is not None:
        x = _round(truth, 7)       # plant state: p(3), v(3), q(4)
        out.append(("/tandem/truth", t_s, {"t_s": t_s, "x_m": x[0], "y_m": x[1], "z_m": x[2],
                                           "q0": x[6], "q1": x[7], "q2": x[8], "q3": x[9]}))
        out.append(("/tandem/truth_pose", t_s, {"timestamp": stamp, "frame_id": "world", "pose": {
            "position": {"x": x[0], "y": x[1], "z": x[2]}, "orientation": {"x": x[7], "y": x[8], "z": x[9], "w": x[6]}}}))
    if st is None or st.t_s != t_s:
        return out                  # the core did not fly this tick
    # rounded far below what the estimate resolves (µm, 1e-7): the low digits of a float64
    # are noise that no compressor shrinks, and these channels are for plots only
    p, v, q, w = (_round(st.position_m, 6), _round(st.velocity_m_s, 6), _round(st.quaternion, 7),
                  _round(st.angular_velocity_rad_s, 6))
    cmd = None if command is None else (float(command.thrust_n), *(float(x) for x in command.torque_body_nm))
    state = {"t_s": t_s, "mode": mode, "x_m": p[0], "y_m": p[1], "z_m": p[2],
             "vx_m_s": v[0], "vy_m_s": v[1], "vz_m_s": v[2], "q0": q[0], "q1": q[1], "q2": q[2], "q3": q[3],
             "wx_rad_s": w[0], "wy_rad_s": w[1], "wz_rad_s": w[2]}
    if ref is not None:             # no reference: left out, not null (onboard/recording/schemas.py)
        r = _round(ref.position_m, 6)
        state.update(ref_x_m=r[0], ref_y_m=r[1], ref_z_m=r[2])
    out.append(("/tandem/state", t_s, state))
    if cmd is not None:
        c = _round(cmd, 7)
        out.append(("/tandem/command", t_s, {"t_s": t_s, "thrust_n": round(cmd[0], 6), "tau_x_nm": c[1],
                                             "tau_y_nm": c[2], "tau_z_nm": c[3]}))
    # The mocap world is x north, y west, z up (right-handed, z up like Foxglove's);
    # the quaternion is scalar-first (q0 = w).
    pose = {"position": {"x": p[0], "y": p[1], "z": p[2]},
            "orientation": {"x": q[1], "y": q[2], "z": q[3], "w": q[0]}}
    out.append(("/tandem/pose", t_s, {"timestamp": stamp, "frame_id": "world", "pose": pose}))
    out.append(("/tf", t_s, {"transforms": [{"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": frame,
                                             "translation": pose["position"], "rotation": pose["orientation"]}]}))
    return out


def record_onboard(node, autopilot, args):
    """`onboard ... --record FILE`: (RecordingNode, RecordingAutopilot or None) around the node
    and autopilot onboard/cli.py built from `args`, with the metadata to rebuild them."""
    import sys

    from onboard.recording.metadata import autopilot_metadata, node_metadata
    meta = node_metadata("onboard", args.id, args.airframe, args.path, args.controller, args.gains,
                         rate_hz=args.rate_hz, imu_period_ms=args.imu_period_ms, mocap_object=args.mocap_object,
                         auto_start=not args.mavlink,
                         controller_options={} if args.iterations is None else {"iterations": args.iterations},
                         argv=list(sys.argv), vehicle_link=args.vehicle, mocap=args.mocap,
                         mavlink=list(args.mavlink), team_links=list(args.team), time_scale=args.time_scale)
    if autopilot is not None:
        meta["autopilot"] = autopilot_metadata(autopilot, "build_autopilot", path_name=args.path, gains=args.gains,
                                               origin=args.origin, param_overrides=list(args.param),
                                               follower_from_params=not args.mavlink)
    recorder = Recorder(args.record, meta, threaded=True)     # the real-time loop only queues
    return RecordingNode(node, recorder), (RecordingAutopilot(autopilot, recorder) if autopilot is not None else None)
