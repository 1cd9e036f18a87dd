"""Open-loop replay: rebuild the node from a recording, feed it every recorded input at its
recorded time, compare every output with the recording (ArduPilot's Replay + check_replay.py,
PX4's replay; docs/recording.md).

The inputs are replayed in the order they were recorded — the order the driver called the
node — through the node's and the autopilot's own entry points; nothing of their logic is
here. Compared exactly: the uplink bytes of every control tick, every MAVLink message the
vehicle sent on each link, the in-process team broadcast. After the first divergence the
replay goes on to the end (the node is fed the recorded inputs, not what it would have
caused), so the report gives the size of the difference over the whole flight too.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.asctec import protocol as hl
from onboard.recording.rebuild import Overrides, rebuild
from onboard.recording.reader import Recording, b64, read_recording
from onboard.links.mavlink.endpoints import pack_as_link

COMMAND_FIELDS = ("thrust_n", "tau_x_nm", "tau_y_nm", "tau_z_nm")


@dataclasses.dataclass
class _Compare:
    """Recorded vs replayed outputs of one channel, in order."""
    recorded: list
    replayed: int = 0


def _command(data: bytes):
    """(thrust, tau x, y, z) of the last control frame of an uplink chunk, or None."""
    last = None
    for pkt in hl.FrameParser("uplink").feed(data):
        if type(pkt) is hl.ControlThrustTorque:
            last = (pkt.thrust_n, *pkt.torque_body_nm)
    return last


def _uplink_difference(recorded: bytes, replayed: bytes):
    """(field, recorded, replayed) of the first difference of two uplink chunks."""
    a, b = _command(recorded), _command(replayed)
    if a is not None and b is not None:
        for name, x, y in zip(COMMAND_FIELDS, a, b):
            if x != y:
                return name, x, y
    return "bytes", recorded.hex(), replayed.hex()


def _mavlink_difference(recorded: bytes, replayed: bytes):
    """(field, recorded, replayed) of the first difference of two MAVLink messages."""
    p = mavlink2.MAVLink(None)
    p.robust_parsing = True
    try:
        a = (p.parse_buffer(recorded) or [None])[0]
        b = (mavlink2.MAVLink(None).parse_buffer(replayed) or [None])[0]
    except Exception:  # noqa: BLE001 - a recorded frame that does not parse: compare bytes
        a = b = None
    if a is None or b is None or a.get_type() in ("BAD_DATA", "UNKNOWN"):
        return "bytes", recorded.hex(), replayed.hex()
    if a.get_type() != b.get_type():
        return "message", a.get_type(), b.get_type()
    for name in a.get_fieldnames():
        x, y = getattr(a, name), getattr(b, name)
        if x != y and not (isinstance(x, float) and math.isnan(x) and math.isnan(y)):
            return f"{a.get_type()}.{name}", _plain(x), _plain(y)
    if a.get_seq() != b.get_seq():
        return f"{a.get_type()}.seq", a.get_seq(), b.get_seq()
    return f"{a.get_type()}.bytes", recorded.hex(), replayed.hex()


def _plain(v):
    if isinstance(v, (bytes, bytearray)):
        return v.hex()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


class Replay:
    """One replay of `recording` (see the module docstring); `run()` returns the report."""

    def __init__(self, recording: Recording, overrides: Overrides = Overrides(), *, until_s: float | None = None,
                 rate: float | None = None, keep_series: bool = False):
        """`keep_series`: keep every tick's recorded and replayed command (for --plot)."""
        self.rec = recording
        self.overrides = overrides
        self.until_s = until_s
        self.rate = rate
        self.node, self.autopilot = rebuild(recording.metadata, overrides)
        self.first = None
        self.mismatches = 0
        self.max_abs = {k: 0.0 for k in COMMAND_FIELDS}
        self.ticks = 0
        self.keep_series = keep_series
        self.series = {"t_s": [], "recorded": [], "replayed": []}       # commands, for --plot
        self._last_input = max((i for i, m in enumerate(recording.messages) if _is_input(m.topic)), default=-1)

    # -- comparison
    def _diverged(self, channel: str, t_s: float, field: str, recorded, replayed) -> None:
        self.mismatches += 1
        if self.first is None:
            self.first = {"tick": self.ticks - 1 if self.ticks else 0, "t_s": t_s, "channel": channel, "field": field,
                          "recorded": recorded, "replayed": replayed}

    def _compare(self, channel: str, comp: _Compare, t_s: float, data: bytes, index: int, kind: str) -> None:
        k = comp.replayed
        comp.replayed += 1
        if k >= len(comp.recorded):
            if self.rec.truncated and index >= self._last_input:
                return      # the cut fell between this input and what it caused
            self._diverged(channel, t_s, "count", len(comp.recorded), k + 1)
            return
        recorded = comp.recorded[k]
        if recorded != data:
            field, a, b = (_uplink_difference if kind == "uplink" else _mavlink_difference)(recorded, data)
            self._diverged(channel, t_s, field, a, b)

    # -- the run
    def run(self) -> dict:
        rec, node, ap = self.rec, self.node, self.autopilot
        uplink_rec: dict[int, bytes] = {}
        tx: dict[str, _Compare] = {}
        team_tx = _Compare([])
        for m in rec.messages:
            if m.topic == "/asctec/uplink":
                uplink_rec[m.data["tick"]] = b64(m.data["data"])
            elif m.topic.startswith("/mavlink/") and m.topic.endswith("/tx"):
                tx.setdefault(m.topic, _Compare([])).recorded.append(b64(m.data["data"]))
            elif m.topic == "/team/tx":
                team_tx.recorded.append(b64(m.data["data"]))
        uplink_replayed = 0
        packers: dict[int, object] = {}
        parsers: dict[int, object] = {}
        team_parsers: dict[int, object] = {}
        team_packer = mavlink2.MAVLink(None, srcSystem=node.vehicle_id, srcComponent=1)
        in_team = rec.metadata.get("team") is not None and rec.count("/team/tx") > 0 or rec.count("/team/rx") > 0
        if in_team:
            from onboard.links.mavlink.leader_link import deliver_team_datagram, team_broadcast_wire

        def sent(pairs, t_s: float, index: int) -> None:
            for link_id, msg in pairs:
                for i in (packers if link_id is None else (link_id,)):
                    mav = packers.get(i)
                    if mav is None:
                        continue
                    topic = f"/mavlink/{i}/tx"
                    self._compare(topic, tx.setdefault(topic, _Compare([])), t_s, pack_as_link(msg, mav), index, "mavlink")

        node.warm_up()          # compiled kernels loaded before the clock starts, as the process does
        wall0 = time.perf_counter()
        t_first = t_last = None
        n_inputs = 0
        for index, m in enumerate(rec.messages):
            topic, d = m.topic, m.data
            if not _is_input(topic) and topic != "/autopilot/config":
                continue
            t = d.get("t_s", 0.0)
            if self.until_s is not None and t > self.until_s:
                break
            if self.rate:
                if t_first is None:
                    t_first = t
                ahead = (t - t_first) / self.rate - (time.perf_counter() - wall0)
                if ahead > 0:
                    time.sleep(ahead)
            n_inputs += 1
            if topic == "/asctec/downlink":
                node.receive_vehicle(b64(d["data"]), t)
            elif topic == "/vicon/datagram":
                node.receive_mocap(b64(d["data"]), t)
            elif topic == "/clock/tick":
                k = d["tick"]
                self.ticks += 1
                out = node.tick(t, d.get("wall_s"))
                t_first = t if t_first is None else t_first
                t_last = t
                recorded = uplink_rec.get(k)
                if out:
                    uplink_replayed += 1
                if recorded is None and not out:
                    pass
                elif recorded is None:
                    if not (rec.truncated and index >= self._last_input):
                        self._diverged("/asctec/uplink", t, "count", None, out.hex())
                elif recorded != out:
                    field, a, b = _uplink_difference(recorded, out)
                    self._diverged("/asctec/uplink", t, field, a, b)
                if (recorded is not None or out) and (self.keep_series or recorded != out):
                    # equal bytes: equal commands, nothing to decode unless plotting
                    a, b = _command(recorded or b""), _command(out)
                    if a is not None and b is not None:
                        for name, x, y in zip(COMMAND_FIELDS, a, b):
                            self.max_abs[name] = max(self.max_abs[name], abs(x - y))
                        self.series["t_s"].append(t)
                        self.series["recorded"].append(a)
                        self.series["replayed"].append(b)
                if in_team:
                    wire = team_broadcast_wire(node.core, t, team_packer)
                    if wire is not None:
                        self._compare("/team/tx", team_tx, t, wire, index, "mavlink")
            elif topic == "/team/rx":
                src = d["source"]
                parser = team_parsers.setdefault(src, mavlink2.MAVLink(None))
                deliver_team_datagram(node.core.team, parser, b64(d["data"]), t)
            elif ap is None:
                continue
            elif topic == "/autopilot/config":
                if d["op"] == "add_link":
                    ap.add_link(d["link"], team=d["team"])
                    packers[d["link"]] = mavlink2.MAVLink(None, srcSystem=ap.sysid, srcComponent=ap.compid)
                elif d["op"] == "set":
                    setattr(ap, d["name"], d["value"])
            elif topic == "/autopilot/tick":
                sent(ap.tick(t, d.get("wall_s")), t, index)
            elif topic.endswith("/rx"):
                link = d["link"]
                parser = parsers.get(link)
                if parser is None:
                    parser = parsers[link] = mavlink2.MAVLink(None)
                    parser.robust_parsing = True
                for msg in parser.parse_buffer(b64(d["data"])) or []:
                    sent(ap.handle(msg, link, t, d.get("wall_s")), t, index)
        wall = time.perf_counter() - wall0
        node.close()

        channels = {}
        for m in rec.messages:
            channels.setdefault(m.topic, {"recorded": 0, "replayed": None})["recorded"] += 1
        for topic in channels:
            if _is_input(topic):
                channels[topic]["replayed"] = channels[topic]["recorded"] if self.until_s is None else None
        channels.setdefault("/asctec/uplink", {"recorded": 0, "replayed": 0})["replayed"] = uplink_replayed
        for topic, comp in tx.items():
            channels.setdefault(topic, {"recorded": 0, "replayed": 0})["replayed"] = comp.replayed
        if in_team:
            channels.setdefault("/team/tx", {"recorded": 0, "replayed": 0})["replayed"] = team_tx.replayed
        if self.until_s is None and self.first is None:
            # outputs the recording has and the replay never produced
            for topic, info in channels.items():
                if not _is_input(topic) and info["replayed"] is not None and info["replayed"] < info["recorded"]:
                    self._diverged(topic, t_last or 0.0, "count", info["recorded"], info["replayed"])
        flown = (t_last - t_first) if t_first is not None and t_last is not None else 0.0
        meta = rec.metadata
        return {
            "recording": str(rec.path),
            "identical": self.first is None,
            "ticks_compared": self.ticks,
            "first_divergence": self.first,
            "mismatches": self.mismatches,
            "max_abs_diff": self.max_abs,
            "channels": channels,
            "truncated": rec.truncated,
            "flight_s": flown,
            "wall_s": wall,
            "realtime_factor": flown / wall if wall > 0 else math.inf,
            "first_control_t_s": _first_control_t(rec),
            "recorded_with": {k: meta.get(k) for k in ("driver", "software", "controller", "gains", "scenario",
                                                      "condition", "vehicle_id")},
            "replayed_with": {"controller": self.overrides.controller or meta.get("controller"),
                              "gains": self.overrides.gains, "params": list(self.overrides.params)},
        }


def _is_input(topic: str) -> bool:
    return topic in ("/asctec/downlink", "/vicon/datagram", "/clock/tick", "/autopilot/tick", "/team/rx") or (
        topic.startswith("/mavlink/") and topic.endswith("/rx"))


def _first_control_t(rec: Recording):
    """The time of the first recorded tick that sent a control command: from there a gain acts."""
    for m in rec.messages:
        if m.topic == "/asctec/uplink" and _command(b64(m.data["data"])) is not None:
            return m.data["t_s"]
    return None


def replay_file(path, overrides: Overrides = Overrides(), **kw) -> dict:
    """Read and replay `path`; RecordingError if unreadable."""
    return Replay(read_recording(path), overrides, **kw).run()


def write_plots(report: dict, series: dict, out_dir) -> list:
    """Recorded vs replayed command, one PNG per field, in `out_dir`."""
    from pathlib import Path

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(series["t_s"])
    a = np.asarray(series["recorded"]).reshape(-1, 4)
    b = np.asarray(series["replayed"]).reshape(-1, 4)
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for i, name in enumerate(COMMAND_FIELDS):
        axes[i].plot(t, a[:, i], label="recorded", lw=1.2)
        axes[i].plot(t, b[:, i], label="replayed", lw=0.9, ls="--")
        axes[i].set_ylabel(name)
    fd = report.get("first_divergence")
    if fd:
        for ax in axes:
            ax.axvline(fd["t_s"], color="r", lw=0.6)
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"replay of {Path(report['recording']).name}: " + ("identical" if report["identical"] else
                 f"diverged at t = {fd['t_s']:.3f} s ({fd['channel']} {fd['field']})"))
    path = out / "replay_commands.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [str(path)]
