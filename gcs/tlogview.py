"""Reading telemetry logs: ``summarize_tlog`` (``gcs log show``) and ``plot_tlog``
(``gcs log plot``). The file is read with ``mavutil.mavlink_connection(path)`` — any standard
.tlog (QGroundControl, MAVProxy, ``gcs log record``, the Tandem vehicles' own logs).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import pathlib
from typing import Iterable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil                                   # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2           # noqa: E402

from gcs.errors import GcsError                                 # noqa: E402

__all__ = ["TlogSummary", "StatusText", "summarize_tlog", "plot_tlog", "read_tlog"]

M = mavlink2


@dataclasses.dataclass(frozen=True)
class StatusText:
    t_unix_s: float
    sysid: int
    severity: str
    text: str


@dataclasses.dataclass
class TlogSummary:
    """What ``gcs log show`` prints."""

    path: str
    packets: int = 0
    t_first_unix_s: float | None = None
    t_last_unix_s: float | None = None
    counts_by_type: dict[str, int] = dataclasses.field(default_factory=dict)
    counts_by_system: dict[int, int] = dataclasses.field(default_factory=dict)
    counts_by_system_type: dict[int, dict[str, int]] = dataclasses.field(default_factory=dict)
    modes_by_system: dict[int, list[str]] = dataclasses.field(default_factory=dict)
    statustexts: list[StatusText] = dataclasses.field(default_factory=list)

    @property
    def duration_s(self) -> float:
        if self.t_first_unix_s is None:
            return 0.0
        return self.t_last_unix_s - self.t_first_unix_s


def read_tlog(path) -> Iterable:
    """Every decodable message of the tlog at ``path`` (with ``_timestamp`` = Unix s)."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise GcsError(f"{p}: no such file", code="USAGE")
    try:
        conn = mavutil.mavlink_connection(str(p), dialect="common", robust_parsing=True)
    except Exception as e:
        raise GcsError(f"{p}: cannot open: {e}", code="USAGE") from None
    try:
        while True:
            try:
                msg = conn.recv_match()
            except Exception as e:
                raise GcsError(f"{p}: unreadable tlog: {e}", code="USAGE") from None
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            yield msg
    finally:
        conn.close()


def _sev(severity: int) -> str:
    e = M.enums["MAV_SEVERITY"].get(int(severity))
    return e.name.replace("MAV_SEVERITY_", "") if e else str(severity)


def summarize_tlog(path, types: Iterable[str] | None = None) -> TlogSummary:
    """Counts per message type and per system, time span, modes seen (vehicle heartbeats,
    in order, consecutive repeats dropped) and every STATUSTEXT. ``types`` restricts the
    counts to those message types (the modes and STATUSTEXTs are always reported)."""
    wanted = None if types is None else {t.strip().upper() for t in types if t.strip()}
    s = TlogSummary(path=str(path))
    by_type = collections.Counter()
    by_sys = collections.Counter()
    by_sys_type: dict[int, collections.Counter] = collections.defaultdict(collections.Counter)
    for msg in read_tlog(path):
        kind = msg.get_type()
        sysid = msg.get_srcSystem()
        t = float(getattr(msg, "_timestamp", 0.0))
        s.packets += 1
        s.t_first_unix_s = t if s.t_first_unix_s is None else min(s.t_first_unix_s, t)
        s.t_last_unix_s = t if s.t_last_unix_s is None else max(s.t_last_unix_s, t)
        if wanted is None or kind in wanted:
            by_type[kind] += 1
            by_sys[sysid] += 1
            by_sys_type[sysid][kind] += 1
        if kind == "HEARTBEAT" and msg.autopilot != M.MAV_AUTOPILOT_INVALID \
                and msg.type != M.MAV_TYPE_GCS:
            mode = mavutil.mode_string_v10(msg)
            modes = s.modes_by_system.setdefault(sysid, [])
            if not modes or modes[-1] != mode:
                modes.append(mode)
        elif kind == "STATUSTEXT":
            text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else msg.text
            s.statustexts.append(StatusText(t, sysid, _sev(msg.severity), text.rstrip("\0")))
    if s.packets == 0:
        raise GcsError(f"{path}: no MAVLink packets in the file", code="USAGE")
    s.counts_by_type = dict(sorted(by_type.items()))
    s.counts_by_system = dict(sorted(by_sys.items()))
    s.counts_by_system_type = {k: dict(sorted(v.items())) for k, v in sorted(by_sys_type.items())}
    return s


@dataclasses.dataclass
class _Series:
    t: list = dataclasses.field(default_factory=list)
    cols: list = dataclasses.field(default_factory=list)

    def add(self, t, *values):
        self.t.append(t)
        self.cols.append(values)

    def col(self, i):
        return [c[i] for c in self.cols]


def plot_tlog(path, out_dir) -> list[str]:
    """PNG plots per vehicle into ``out_dir``; returns the file paths written.

    For each system that sent LOCAL_POSITION_NED or ATTITUDE:
    ``vehicle<N>_path.png`` (flown path from LOCAL_POSITION_NED, desired path from
    POSITION_TARGET_LOCAL_NED when present, north up / east right),
    ``vehicle<N>_altitude.png`` (−z flown and desired vs time) and
    ``vehicle<N>_attitude.png`` (roll/pitch/yaw from ATTITUDE, degrees vs time).
    Time is seconds since the first packet of the file.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos: dict[int, _Series] = collections.defaultdict(_Series)
    target: dict[int, _Series] = collections.defaultdict(_Series)
    att: dict[int, _Series] = collections.defaultdict(_Series)
    t0 = None
    for msg in read_tlog(path):
        t = float(getattr(msg, "_timestamp", 0.0))
        t0 = t if t0 is None else t0
        kind = msg.get_type()
        sysid = msg.get_srcSystem()
        if kind == "LOCAL_POSITION_NED":
            pos[sysid].add(t - t0, msg.x, msg.y, msg.z)
        elif kind == "POSITION_TARGET_LOCAL_NED":
            # type_mask bits 0..2 set = position ignored
            if not msg.type_mask & 0b111:
                target[sysid].add(t - t0, msg.x, msg.y, msg.z)
        elif kind == "ATTITUDE":
            att[sysid].add(t - t0, math.degrees(msg.roll), math.degrees(msg.pitch),
                           math.degrees(msg.yaw))
    systems = sorted(set(pos) | set(att))
    if not systems:
        raise GcsError(f"{path}: no LOCAL_POSITION_NED or ATTITUDE to plot", code="USAGE")
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[str] = []

    def save(fig, name):
        f = out / name
        fig.tight_layout()
        fig.savefig(f, dpi=100)
        plt.close(fig)
        written.append(str(f))

    for sysid in systems:
        p, d, a = pos.get(sysid), target.get(sysid), att.get(sysid)
        if p is not None:
            fig, ax = plt.subplots(figsize=(6, 6))
            if d is not None:
                ax.plot(d.col(1), d.col(0), "--", label="desired (POSITION_TARGET_LOCAL_NED)")
            ax.plot(p.col(1), p.col(0), label="flown (LOCAL_POSITION_NED)")
            ax.set_xlabel("east [m]")
            ax.set_ylabel("north [m]")
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(True)
            ax.legend(loc="best", fontsize="small")
            ax.set_title(f"vehicle {sysid}: horizontal path")
            save(fig, f"vehicle{sysid}_path.png")

            fig, ax = plt.subplots(figsize=(8, 4))
            if d is not None:
                ax.plot(d.t, [-z for z in d.col(2)], "--", label="desired")
            ax.plot(p.t, [-z for z in p.col(2)], label="flown")
            ax.set_xlabel("time [s]")
            ax.set_ylabel("altitude (−down) [m]")
            ax.grid(True)
            ax.legend(loc="best", fontsize="small")
            ax.set_title(f"vehicle {sysid}: altitude")
            save(fig, f"vehicle{sysid}_altitude.png")
        if a is not None:
            fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
            for i, (ax, name) in enumerate(zip(axes, ("roll", "pitch", "yaw"))):
                ax.plot(a.t, a.col(i))
                ax.set_ylabel(f"{name} [deg]")
                ax.grid(True)
            axes[-1].set_xlabel("time [s]")
            axes[0].set_title(f"vehicle {sysid}: attitude")
            save(fig, f"vehicle{sysid}_attitude.png")
    return written
