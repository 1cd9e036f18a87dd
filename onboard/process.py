"""The `onboard` process: real sockets and a real serial port around an `OnboardNode`.

This is the thin wrapper of the PX4 pattern: it owns the file descriptors and the wall
clock, waits on them with `selectors`, and hands every byte and every control instant to
the node, which holds all the logic. A real Hummingbird (XBee on /dev/ttyUSB0) and a real
Vicon system replace the SITL by changing the two endpoint arguments only.
"""

from __future__ import annotations

import gc
import json
import os
import selectors
import signal
import socket
import time

import numpy as np

from onboard.links.capture import DOWNLINK, CaptureTransport, CaptureWriter
from onboard.links.transport import open_transport
from onboard.node import OnboardNode


class MocapSocket:
    """The Vicon Tracker UDP object stream: bind and receive datagrams."""

    def __init__(self, url: str):
        scheme, _, rest = url.partition(":")
        host, _, port = rest.rpartition(":")
        if scheme != "udp" or not port.isdigit():
            raise ValueError(f"--mocap must look like udp:HOST:PORT (got {url!r})")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host or "0.0.0.0", int(port)))
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def read_all(self) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(self.sock.recv(65535))
            except BlockingIOError:
                return out

    def close(self) -> None:
        self.sock.close()


STALL_S = 0.05      # a wake-up this late is a stall of the host, not jitter


def scheduling() -> str:
    """This process's scheduling class as a user reads it: "SCHED_FIFO 10" or "normal"."""
    try:
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
    except (OSError, AttributeError):
        pass
    return "normal"


def current_cpu() -> int:
    """The CPU this process last ran on (field 39 of /proc/self/stat), −1 where unknown.
    Read only at a missed deadline: with it a late tick can be set beside what that CPU did
    meanwhile (sim_vehicle/flights/stall_probe.py)."""
    try:
        with open("/proc/self/stat", "rb") as fh:
            return int(fh.read().rsplit(b")", 1)[1].split()[36])
    except (OSError, IndexError, ValueError):
        return -1


def run(node: OnboardNode, vehicle_url: str, mocap_url: str, *, duration_s: float | None = None,
        capture: str | None = None, summary: str | None = None, log=print,
        autopilot=None, mavlink_urls: tuple[str, ...] = (), tlog: str | None = None,
        time_scale: float = 1.0, team_urls: tuple[str, ...] = (), rt_priority: int = 0,
        signing=None, unsigned_urls: tuple[str, ...] = (), clock: str = "wall") -> int:
    """Run the loop until SIGTERM/SIGINT (or `duration_s` of path time).

    `autopilot` (a MavlinkAutopilot) speaks on every `mavlink_urls` link
    (onboard/links/mavlink/endpoints.py); `tlog` records both directions of all of them.
    `time_scale`: the control clock runs this many times faster than the wall clock — the
    SITL's `--speedup`; failsafes on ground-station heartbeats stay on the wall clock.
    `team_urls`: MAVLink links to the other vehicles of a team (ODOMETRY every control step).
    `rt_priority` > 0: the loop runs at SCHED_FIFO of that priority where allowed — asked for
    only now, after start-up: the imports and kernel loading before it are heavy, and at
    real-time priority they starved the simulators sharing the machine (a SITL team lost its
    vehicle links in its first second).
    `signing` (a signing.VehicleSigning): every MAVLink link, team links included, signs and
    refuses unsigned messages, except those of `unsigned_urls` (accept unsigned: a local
    serial / USB link, docs/signing.md); the signing state is saved at most every second and
    at the stop.
    `clock`: "wall" (the host's monotonic clock) or "lockstep:ADDRESS" (onboard/links/simclock.py):
    the same body — node feeding, control step, autopilot, logs, events, summary — driven by
    the wall clock or by the grants of a lock-step clock master.
    """
    from onboard.links.simclock import parse_clock
    clock_kind, clock_address = parse_clock(clock)
    node.warm_up()
    # Everything alive now (modules, compiled kernels, pymavlink's tables, the node) lives as
    # long as the process: moved out of the collector's reach, a full collection in flight
    # walks only what the flight itself allocates instead of stopping the loop for tens of ms.
    gc.collect()
    gc.freeze()
    if rt_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(rt_priority)))
        except (PermissionError, OSError) as exc:
            log(f"onboard[{node.vehicle_id}] --rt-priority {rt_priority} not granted ({exc}): normal scheduling")
    link = open_transport(vehicle_url)
    if capture:
        link = CaptureTransport(link, CaptureWriter(capture, metadata={"end": "onboard", "link": vehicle_url}))
    mocap = MocapSocket(mocap_url)
    sel = selectors.DefaultSelector()
    sel.register(link.fileno(), selectors.EVENT_READ, "vehicle")
    sel.register(mocap.fileno(), selectors.EVENT_READ, "mocap")
    endpoints = {}
    team_links: list[int] = []
    team_sent = {"n": 0}
    tlog_writer = None
    if autopilot is not None:
        from onboard.links.mavlink.endpoints import open_endpoint
        from onboard.links.mavlink.tlog import TlogWriter
        tlog_writer = TlogWriter(tlog) if tlog else None
        autopilot.time_scale = time_scale
        for i, url in enumerate(tuple(mavlink_urls) + tuple(team_urls)):
            unsigned_ok = url in unsigned_urls
            sign_kw = {} if signing is None else signing.endpoint_kwargs(accept_unsigned=unsigned_ok)
            ep = open_endpoint(url, i, sysid=autopilot.sysid, compid=autopilot.compid, tlog=tlog_writer,
                               **sign_kw)
            team = i >= len(mavlink_urls)
            ep.coalesce = team                            # team links: one datagram per instant
            endpoints[i] = ep
            autopilot.add_link(i, team=team, signed=signing is not None and not unsigned_ok,
                               serial=url.startswith("serial:"))
            if team:
                # Read at each control step, not woken for: four teammates send 200 datagrams a
                # second, and the tracker ages each sample by its source stamp, so reading it up
                # to a period later changes nothing it computes (its staleness bound is 0.5 s).
                team_links.append(i)
            else:
                sel.register(ep.fileno(), selectors.EVENT_READ, i)
            log(f"onboard[{node.vehicle_id}] MAVLink link {i}: {url}"
                + ("" if signing is None else " (signed" + (", accepts unsigned)" if unsigned_ok else ")")))
        if signing is not None:
            # SETUP_SIGNING the autopilot accepted: every link re-keyed, the key file rewritten
            autopilot.on_setup_signing = lambda key, ts: signing.replace_key(endpoints.values(), key, ts)
            log(f"onboard[{node.vehicle_id}] signing: key {signing.key.fingerprint}, state {signing.state.path}"
                + ("" if signing.state.loaded_clean is not False else " (last stop unclean: timestamps raised)"))

    def send(pairs) -> None:
        per_link: dict[int, list] = {}      # in order, per link: a coalescing link sends them at once
        for link_id, msg in pairs:
            for i in (endpoints if link_id is None else (link_id,)):
                per_link.setdefault(i, []).append(msg)
        for i, msgs in per_link.items():
            if i in endpoints:
                n = endpoints[i].send(msgs)
                if n and i in team_links:      # datagrams on the team radio (the lock-step hub's fences)
                    team_sent["n"] += 1 if endpoints[i].coalesce else len(msgs)

    stopping = {"flag": False}

    def _stop(signum, frame):
        stopping["flag"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)

    t0 = time.monotonic()
    if autopilot is not None:
        autopilot.unix_epoch_s = time.time()     # SYSTEM_TIME's Unix time of control time 0
    scale = float(time_scale)
    period = 1.0 / (node.control_rate_hz * scale)           # wall seconds per control period
    next_tick = t0
    late_s: list[tuple] = []    # (due, ran, cpu) of each missed deadline: CLOCK_MONOTONIC s, the CPU it woke on

    # The feeding points: one function per input kind, the only places the node and the
    # autopilot get input — a recorder or a replay driver wraps exactly these.
    def feed_vehicle(data: bytes, t: float) -> None:
        node.receive_vehicle(data, t)

    def feed_mocap(datagram: bytes, t: float) -> None:
        node.receive_mocap(datagram, t)

    def feed_mavlink(i: int, msg, t: float, wall: float) -> None:
        send(autopilot.handle(msg, i, t, wall))

    def read_link(i: int, wall: float, t: float | None = None) -> None:
        t = (wall - t0) * scale if t is None else t
        for msg in endpoints[i].read():
            feed_mavlink(i, msg, t, wall)
        feed_refused(i, wall)

    def feed_refused(i: int, wall: float) -> None:
        refused = endpoints[i].take_refused()     # refused for their signature (docs/signing.md)
        if refused:
            send(autopilot.signing_refused(i, refused, wall))

    def service(timeout_s: float) -> None:
        for key, _ in sel.select(timeout_s):
            wall = time.monotonic()
            t = (wall - t0) * scale
            if key.data == "vehicle":
                data = link.read()
                if data:
                    feed_vehicle(data, t)
            elif key.data == "mocap":
                for datagram in mocap.read_all():
                    feed_mocap(datagram, t)
            else:
                read_link(key.data, wall)

    step_s: list[float] = []        # compute time of each control step (estimate, guidance, law)
    state = {"n_events": 0, "first_uplink": None}

    def control_step(t: float, now: float) -> bytes:
        """The control instant t (`now` the monotonic wall clock): node tick, uplink write,
        autopilot streams, events to the log."""
        c0 = time.perf_counter()
        out = node.tick(t, wall_time_s=time.time())
        step_s.append(time.perf_counter() - c0)
        if out:
            if state["first_uplink"] is None:
                state["first_uplink"] = now - t0
            link.write(out)
        if autopilot is not None:
            send(autopilot.tick(t, now))
            if signing is not None:
                try:
                    signing.save(endpoints.values())
                except Exception as exc:     # SigningError (disk): fly on, say so
                    log(f"onboard[{node.vehicle_id}] {exc}")
        for ev in node.core.events[state["n_events"]:]:
            log(f"onboard[{node.vehicle_id}] t={ev.t_s:7.3f} {ev.severity.upper()}: {ev.text}")
        state["n_events"] = len(node.core.events)
        node.idle()                     # the step is done: a recorder's writer may work now
        return out

    foreign: dict = {}
    try:
        if clock_kind == "lockstep":
            state["first_uplink"] = 0.0          # the plant's clock is the simulated clock: no offset
            _lockstep_loop(node, clock_address, link, mocap, endpoints, team_links, stopping, duration_s,
                           feed_vehicle, feed_mocap, feed_mavlink, read_link, control_step, team_sent,
                           feed_refused, foreign)
        while clock_kind == "wall" and not stopping["flag"]:
            service(max(0.0, next_tick - time.monotonic()))
            now = time.monotonic()
            if now >= next_tick:
                if now - next_tick > STALL_S:
                    # Woken very late (the host descheduled us): what arrived meanwhile sits
                    # unread in the buffers, and a link-loss check must not blame the vehicle
                    # for it. Only for real stalls: after an ordinary late wake-up the command
                    # goes out first (measured: draining first then costs tracking accuracy).
                    service(0.0)
                    now = time.monotonic()
                if now - next_tick > period:
                    late_s.append((next_tick, now, current_cpu()))   # a missed control deadline, reported
                    next_tick = now
                for i in team_links:
                    read_link(i, now)
                t = (now - t0) * scale
                control_step(t, now)
                next_tick += period
                if duration_s is not None and node.finished(t, duration_s):
                    break
    finally:
        node.deadline_misses = len(late_s)
        if summary:
            extra = {}
            if autopilot is not None:        # MAVLink counters: rx_packets, rx_bad, rx_unknown, ...
                extra["mavlink"] = {"links": {str(i): {"url": ep.url, **ep.stats} for i, ep in endpoints.items()},
                                    "messages_in": autopilot.messages_in}
                if signing is not None:       # counts and the key's fingerprint; never the key
                    extra["mavlink"]["signing"] = {
                        "key_fingerprint": signing.key.fingerprint, "state": str(signing.state.path),
                        "rejected": autopilot.signing_rejected, "rejected_by_type": autopilot.signing_rejected_by_type,
                        "unsigned_ignored": autopilot.unsigned_ignored}
            extra["clock"] = clock_kind
            if foreign:
                extra["lockstep"] = {"foreign_datagrams": foreign}
            write_summary(node, summary, first_uplink_s=state["first_uplink"], control_step_ms=step_stats_ms(step_s),
                          control_period_s=period, late_ticks_s=late_s, **extra)
        node.close()
        if signing is not None and endpoints:
            try:
                signing.save(endpoints.values(), clean=True, force=True)
            except Exception as exc:          # SigningError: say it, finish stopping
                log(f"onboard[{node.vehicle_id}] {exc}")
        for ep in endpoints.values():
            ep.close()
        if tlog_writer is not None:
            tlog_writer.close()
        sel.close()
        link.close()
        mocap.close()
    log(f"onboard[{node.vehicle_id}] stopped: {node.summary_line()}; missed control deadlines: {len(late_s)}")
    return 0


FENCE_TIMEOUT_S = 10.0      # fenced bytes are in the kernel before the grant names them: only a bug waits this long


def _lockstep_loop(node: OnboardNode, address: str, link, mocap, endpoints: dict, team_links: list, stopping: dict,
                   duration_s: float | None, feed_vehicle, feed_mocap, feed_mavlink, read_link, control_step,
                   team_sent: dict, feed_refused, foreign: dict) -> None:
    """The lock-step driver: each GRANT of the clock master (sim_vehicle/flights/lockstep.py)
    is one control tick at its `t_s`, fenced by what the vehicle delivered before it — per
    downlink chunk and Vicon datagram, in order, its delivery instant and length. Exactly
    those are read from the serial port and the mocap socket (they are in the kernel: the
    serve wrote them before it said DONE) and fed with those stamps; then the tick, whose
    uplink write is reported back (t, length) for the serve to ingest before it runs past t.
    The next tick is k·period, as the in-process runner counts them. A grant comes from the
    master or, on a pair channel, from the serve itself; the answer goes where it came from."""
    from onboard.flight import Mode
    from onboard.links.simclock import ClockClient, FencedSocket, read_exactly

    # pair: a single vehicle's serve may grant the ticks itself, straight to us (simclock.py)
    client = ClockClient(address, "onboard", node.vehicle_id, pair=True)
    period = 1.0 / node.control_rate_hz
    fd = link.fileno()
    gcs_links = [i for i in endpoints if i not in team_links]
    mocap_in = FencedSocket(mocap.sock, f"onboard {node.vehicle_id} mocap")
    team_in = (FencedSocket(endpoints[team_links[0]]._sock, f"onboard {node.vehicle_id} team link",
                            sender=endpoints[team_links[0]].fixed_remote) if team_links else None)
    # read while waiting for a grant, so that a flood from outside cannot push a fenced
    # datagram out of the kernel's buffer (FencedSocket.drain)
    fenced = [mocap_in] if team_in is None else [mocap_in, team_in]
    k = 0
    t_end = None
    try:
        while not stopping["flag"]:
            msg, via_pair = client.receive_any(drain=fenced)
            if msg["op"] == "stop":
                break
            if msg["op"] != "grant":
                continue
            t = float(msg["t_s"])
            if "mocap_from" in msg:          # the serve's Vicon socket, before any of its frames
                mocap_in.sender = tuple(msg["mocap_from"])
            inputs = msg.get("inputs", ())
            nbytes = sum(int(n) for kind, _, n in inputs if kind == "v")
            data = read_exactly(fd, nbytes, FENCE_TIMEOUT_S, f"onboard {node.vehicle_id} downlink") if nbytes else b""
            if data and isinstance(link, CaptureTransport):
                link.writer.write(DOWNLINK, data)      # read past the wrapper: record it here
            pos = 0
            for kind, t_in, n in inputs:
                n = int(n)
                if kind == "v":
                    feed_vehicle(data[pos:pos + n], float(t_in))
                    pos += n
                else:
                    feed_mocap(mocap_in.recv(n, FENCE_TIMEOUT_S), float(t_in))
            # The autopilot's wall reading: the host's where a wall-paced peer (a ground station)
            # is attached, else the shared simulated clock — the team's ODOMETRY is stamped and
            # aged on it (autopilot._odometry / _on_odometry), exactly and the same in every run.
            now = time.monotonic() if gcs_links else t
            for i in gcs_links:              # wall-paced peers (ground stations): what is there now
                read_link(i, now, t)
            fence = msg.get("team", ())
            if fence and team_links:
                ep = endpoints[team_links[0]]
                for t_in, n in fence:
                    datagram = team_in.recv(int(n), FENCE_TIMEOUT_S)
                    t_in = float(t_in)
                    for m in ep.parse_datagram(datagram, ep.fixed_remote):
                        feed_mavlink(team_links[0], m, t_in, t_in if not gcs_links else now)
                feed_refused(team_links[0], now)      # a badly signed datagram on the team radio
            team_sent["n"] = 0
            out = control_step(t, now)
            k += 1
            finished = duration_s is not None and node.finished(t, duration_s)
            # When the flight ends is the master's call, by the in-process runner's rule
            # (runner.VehicleSim.record_tick): path start + duration, or a second after landing.
            core = node.core
            if core.path_t0_s is not None and duration_s is not None:
                if t_end is None:
                    t_end = core.path_t0_s + duration_s
                if core.mode in (Mode.LANDED, Mode.LINK_LOST):
                    t_end = min(t_end, t + 1.0)
            client.reply(via_pair, {"op": "done", "t_s": t, "uplink": [[t, len(out)]] if out else [],
                         "next_s": k * period, "finished": bool(finished), "team_sent": team_sent["n"],
                         "t_end_s": t_end})
    finally:
        # datagrams from outside the run, dropped (FencedSocket): in the summary's "lockstep"
        foreign["mocap"] = mocap_in.foreign
        foreign["team"] = team_in.foreign if team_in is not None else 0
        client.close()


def step_stats_ms(step_s) -> dict:
    """Median, 99th percentile and maximum of the control steps' compute times, in ms: what
    the loop itself costs, apart from the host's scheduling (a deadline miss can be either)."""
    if not step_s:
        return {"steps": 0}
    ms = np.asarray(step_s) * 1e3
    return {"steps": int(ms.size), "median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max())}


def write_summary(node: OnboardNode, path: str, **extra) -> None:
    """What the flight came to, as JSON: link counters, events, deadline misses."""
    core = node.core
    data = {"vehicle_id": node.vehicle_id, "mode": core.mode.value, "path_t0_s": core.path_t0_s,
            "link": node.link_stats(), "deadline_misses": node.deadline_misses,
            "mocap_frames": node.estimator.mocap_frames, "mocap_frames_bad": node.mocap_frames_bad,
            "leader_timeouts": core.follower.leader.timeouts if core.follower is not None else 0,
            "scheduling": scheduling(),
            "events": [{"t_s": e.t_s, "severity": e.severity, "text": e.text} for e in core.events]}
    if core.follower is not None:
        tr = core.follower.leader
        data["leader_states_rejected"] = int(tr.rejected_stale + tr.rejected_out_of_order + tr.rejected_invalid)
    if core.team is not None:
        data["separation_guard_steps"] = int(core.team.guard_limited)
    data.update(extra)
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        json.dump(data, fh, indent=1)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)         # readers never see half a file
