"""The lock-step clock master: one simulated clock for every process of a flight.

Each `sim_vehicle serve` (role "vehicle") and each `onboard` (role "onboard") connects to the
master's Unix stream socket, says who it is, and from then on runs only on the simulated
time it is granted (the wire format: onboard/links/simclock.py). A vehicle pair is one
in-process runner split at the link boundary (runner.VehicleSide | OnboardNode):

1. GRANT the serve up to the onboard's next control tick T, with the uplink bytes the onboard
   wrote at its last tick ((t, length) per write). The serve reads exactly those from the pty
   and puts them into the uplink pipe at t, runs every instant up to and including T as the
   in-process loop does, writes each downlink chunk to the pty and sends each Vicon datagram
   as the link models deliver them, and says DONE with (kind, t, length) of each, in order.
2. GRANT the onboard the tick T with those fences. It reads exactly those bytes and datagrams
   (they are in the kernel already, so nothing a scheduler does can change what a step
   sees), feeds its node with the recorded stamps in order, ticks, writes the uplink and says
   DONE with (t, length) of the write and its next tick k·period.

The onboard emits only at its ticks, so one grant covers a whole control period of the serve
(conservative synchronisation with lookahead): two round trips per control period, whatever
the plant's 1 kHz steps, link deliveries and Vicon frames in between. The calls the node
gets are the in-process runner's, so the flights are the same by construction.

N vehicles share the clock: every round grants each vehicle due at the earliest tick, all
serves at once and each onboard as soon as its own serve has answered (the two cores work
in parallel), and a slow one paces all. One vehicle alone at full speed runs as a pair
(`_run_pair`): its serve grants its onboard directly, a horizon at a time. A participant that stops (SIGSTOP, a debugger, a host stall) only pauses
time: a warning after `warn_after_s` of wall time, an abort after `max_stall_s`. One that
dies (EOF on its connection) aborts the flight naming it, or — `on_death="remove"`, for
`sim_vehicle run` — is removed with its vehicle while the others fly on.

`speedup` None runs as fast as the participants allow; K paces simulated time at K × wall
time (the master sleeps before a grant that would run ahead). `stats()` has the achieved
realtime_factor (sim/wall), the pauses ridden out and their total wall time.
"""

from __future__ import annotations

import dataclasses
import math
import os
import select
import socket
import time

from onboard.links.simclock import LineReader, SimClockError, encode

PAUSE_S = 0.25        # an answer this late (wall) is a stall ridden out, not a slow step
# A pair run's horizon (simulated s): the master hears from the serve once per horizon, not
# once per tick. Short enough that a stall warning still names a stall (10 ticks take far
# under warn_after_s even at 1x), long enough that the master's turn costs nothing per tick.
PAIR_HORIZON_S = 0.2


def socket_path(work_dir) -> str:
    """The master's socket in `work_dir`, or in a fresh short temporary directory where that
    path would be too long for a Unix socket (about 107 bytes)."""
    import tempfile
    path = os.path.join(str(work_dir), "clock.sock")
    if len(path.encode()) > 100:
        path = os.path.join(tempfile.mkdtemp(prefix="tandem-clock-"), "clock.sock")
    return path


def past_the_end(instant, ends) -> bool:
    """The in-process runner's end rule (runner.VehicleSim.record_tick, whose t_end each onboard
    reports): `instant`, the last one visited, is at or past the latest vehicle's t_end, once
    every vehicle has one. The master's loop and a serve's pair run both end by it."""
    ends = list(ends)
    return instant is not None and bool(ends) and all(e is not None for e in ends) and instant >= max(ends)


def _serve_grant(t_s: float, uplink) -> dict:
    """A serve's grant: run every instant up to the onboard's tick at t_s, after taking in the
    uplink the onboard wrote at its last one ((t, length) per write)."""
    return {"op": "grant", "t_s": t_s, "uplink": uplink}


class LockstepError(RuntimeError):
    """The lock-step flight cannot go on; carries the reason (and who caused it)."""

    def __init__(self, reason: str, who: str | None = None):
        super().__init__(reason)
        self.who = who


@dataclasses.dataclass(eq=False)
class Participant:
    sock: socket.socket
    reader: LineReader
    role: str
    vehicle_id: int
    pid: int | None
    pair: bool = False        # can take a pair channel (onboard/links/simclock.py)

    @property
    def name(self) -> str:
        what = "sim_vehicle serve" if self.role == "vehicle" else "onboard"
        return f"{what} of vehicle {self.vehicle_id} (pid {self.pid})"


class ClockMaster:
    pipeline = True     # grant each onboard once its own serve has answered (False: after every serve)
    # and grant each serve its next period as soon as its own onboard has answered, before the
    # round's other onboards have (run_ahead; False: at the start of the next round)
    run_ahead = True

    def __init__(self, address: str, *, speedup: float | None = None, max_stall_s: float = 30.0,
                 warn_after_s: float = 2.0, on_death: str = "abort", log=print):
        if on_death not in ("abort", "remove"):
            raise ValueError(f"on_death must be abort or remove (got {on_death!r})")
        self.address = str(address)
        self.speedup = speedup
        self.max_stall_s = float(max_stall_s)
        self.warn_after_s = float(warn_after_s)
        self.on_death = on_death
        self.log = log
        self.server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            os.unlink(self.address)
        except FileNotFoundError:
            pass
        self.server.bind(self.address)
        self.server.listen(64)
        self.participants: dict[tuple[str, int], Participant] = {}
        self.removed: list[str] = []
        self.sim_s = 0.0
        self.pauses = 0
        self.paused_s = 0.0
        self.rounds = 0
        self.serve_grants_ahead = 0       # serve grants sent before their round (run())
        self.wall0: float | None = None
        self.wall_end: float | None = None
        self._pace_anchor: tuple[float, float] | None = None     # (wall, sim) the pacing counts from
        # What limits a paced run: the wall time slept waiting for the pace (the run could go
        # faster) and the rounds that came due already late (it could not: CPU-bound)
        self.pace_slept_s = 0.0
        self.pace_late_rounds = 0
        self.pace_rounds = 0

    # -- registration ----------------------------------------------------------------------
    def accept(self, expected: set[tuple[str, int]] | int, timeout_s: float, alive=None) -> None:
        """Wait until every (role, vehicle id) of `expected` has said hello — or, given a
        number N, until N vehicles have both their serve and their onboard joined (a clock
        started by hand: `sim_vehicle clock`). `alive()` is called meanwhile and may raise (a
        child that exited before joining)."""
        deadline = time.monotonic() + timeout_s
        pending: list[tuple[socket.socket, LineReader]] = []

        def complete() -> bool:
            if isinstance(expected, int):
                return len(self.vehicles()) >= expected
            return expected <= set(self.participants)
        while not complete():
            if time.monotonic() > deadline:
                if isinstance(expected, int):
                    raise LockstepError(f"{len(self.vehicles())} of {expected} vehicle(s) joined the lock-step "
                                        f"clock within {timeout_s:g} s (joined: {sorted(self.participants)})")
                missing = sorted(expected - set(self.participants))
                raise LockstepError(f"these did not join the lock-step clock within {timeout_s:g} s: "
                                    + ", ".join(f"{r} {v}" for r, v in missing))
            if alive is not None:
                alive()
            ready, _, _ = select.select([self.server] + [s for s, _ in pending], [], [], 0.2)
            for s in ready:
                if s is self.server:
                    conn, _ = self.server.accept()
                    pending.append((conn, LineReader(conn)))
                    continue
                reader = next(r for c, r in pending if c is s)
                if not reader.feed():
                    pending = [(c, r) for c, r in pending if c is not s]
                    s.close()
                    continue
                while reader.pending():
                    msg = reader.take()
                    if msg.get("op") != "hello":
                        raise LockstepError(f"a clock participant spoke before saying hello: {msg!r}")
                    key = (str(msg.get("role")), int(msg.get("id", 0)))
                    if key in self.participants:
                        raise LockstepError(f"two participants say they are {key[0]} {key[1]}")
                    self.participants[key] = Participant(s, reader, key[0], key[1], msg.get("pid"),
                                                         bool(msg.get("pair", False)))
                    pending = [(c, r) for c, r in pending if c is not s]
                    break

    # -- exchanges ------------------------------------------------------------------------
    def _died(self, p: Participant) -> None:
        """EOF on p's connection: abort, or remove its vehicle (both its processes)."""
        if self.on_death == "abort":
            raise LockstepError(f"{p.name} died (its clock connection closed)", p.name)
        self.log(f"lockstep: {p.name} died: vehicle {p.vehicle_id} removed from the clock; the others fly on")
        self.removed.append(p.name)
        self.remove_vehicle(p.vehicle_id, reason=f"{p.name} died")

    def remove_vehicle(self, vehicle_id: int, reason: str = "finished") -> None:
        for role in ("vehicle", "onboard"):
            p = self.participants.pop((role, vehicle_id), None)
            if p is not None:
                try:
                    p.sock.sendall(encode({"op": "stop", "reason": reason}))
                except OSError:
                    pass
                p.sock.close()

    def _send(self, key, msg) -> None:
        p = self.participants.get(key)
        if p is None:
            return
        try:
            p.sock.sendall(encode(msg))
        except OSError:
            self._died(p)

    def exchange(self, grants: dict[tuple[str, int], dict], busy_s=None, on_reply=None,
                 sent=frozenset()) -> dict[tuple[str, int], dict]:
        """Send every grant, then wait for every answer (a participant removed meanwhile has
        none). Watches every connection, so a death anywhere is seen at once. `busy_s(replies)`:
        the wall time the answers say was work, not a stall (a pair run's horizon).
        `on_reply(key, reply)` may return further grants, sent at once and waited for too
        (an onboard granted as soon as its own serve has answered). `sent`: the keys of
        `grants` sent already (a serve run ahead): only waited for."""
        grants = dict(grants)
        send = self._send
        for key, msg in list(grants.items()):
            if key not in sent:
                send(key, msg)
        replies: dict[tuple[str, int], dict] = {}
        t_start = time.monotonic()
        warned = False
        while True:
            waiting = [k for k in grants if k in self.participants and k not in replies]
            if not waiting:
                break
            for k in list(waiting):
                p = self.participants.get(k)
                if p is not None and p.reader.pending():
                    replies[k] = self._take(p)
                    for key, msg in ((on_reply(k, replies[k]) or {}) if on_reply is not None else {}).items():
                        grants[key] = msg
                        send(key, msg)
            waiting = [k for k in grants if k in self.participants and k not in replies]
            if not waiting:
                break
            socks = {p.sock: p for p in self.participants.values()}
            ready, _, _ = select.select(list(socks), [], [], 0.5)
            for s in ready:
                p = socks[s]
                if (p.role, p.vehicle_id) not in self.participants:
                    continue
                if not p.reader.feed():
                    self._died(p)
            waited = time.monotonic() - t_start
            if waited > self.warn_after_s and not warned:
                who = ", ".join(self.participants[k].name for k in waiting if k in self.participants)
                self.log(f"lockstep: waiting {waited:.1f} s (wall) for {who} at t = {self.sim_s:.3f} s: "
                         f"simulated time is paused (abort after {self.max_stall_s:g} s)")
                warned = True
            if waited > self.max_stall_s:
                who = ", ".join(self.participants[k].name for k in waiting if k in self.participants)
                raise LockstepError(f"{who} did not answer within --max-stall-s {self.max_stall_s:g} s "
                                    f"(t = {self.sim_s:.3f} s)", who)
        waited = time.monotonic() - t_start
        if busy_s is not None:
            waited -= busy_s(replies)
        if waited > PAUSE_S:
            self.pauses += 1
            self.paused_s += waited
            if warned:
                self.log(f"lockstep: resumed after {waited:.1f} s")
            if self._pace_anchor is not None:
                # paced runs do not race to catch a pause up: the pause does not count
                self._pace_anchor = (self._pace_anchor[0] + waited, self._pace_anchor[1])
        return replies

    def _take(self, p: Participant) -> dict:
        try:
            msg = p.reader.take()
        except SimClockError as exc:
            raise LockstepError(f"{p.name}: {exc}", p.name) from None
        if msg.get("op") == "error":
            raise LockstepError(f"{p.name}: {msg.get('reason')}", p.name)
        return msg

    def _pace(self, t_s: float) -> None:
        if self.speedup is None:
            return
        now = time.monotonic()
        if self._pace_anchor is None:
            self._pace_anchor = (now, t_s)
            return
        wall_a, sim_a = self._pace_anchor
        due = wall_a + (t_s - sim_a) / self.speedup
        self.pace_rounds += 1
        if due > now:
            time.sleep(due - now)
            self.pace_slept_s += due - now
        else:
            self.pace_late_rounds += 1
        # behind (a slow step, a busy host): no sleep until simulated time has caught up, so
        # that over a minute the pace is K × wall time (ArduPilot's SIM_SPEEDUP sleep debt)

    # -- the flight -----------------------------------------------------------------------
    def vehicles(self) -> list[int]:
        return sorted({v for (r, v) in self.participants if r == "vehicle"}
                      & {v for (r, v) in self.participants if r == "onboard"})

    def run(self, progress=None, team=None, on_round=None) -> None:
        """Fly until the in-process runner's loop would have ended — it runs while any vehicle's
        t_end (path start + duration, or a second after landing: runner.VehicleSim.record_tick,
        which each onboard reports) is ahead of the last instant it visited — or until no
        vehicle is left. `team`, if given, delivers the team radio's datagrams between the
        serves' and the onboards' half of each round (sim_vehicle/links/team_hub.py);
        `on_round()` is called after each round (a supervisor's log pump)."""
        if self._pair_eligible(team):
            return self._run_pair(progress, on_round)
        next_s = {v: 0.0 for v in self.vehicles()}
        uplink = {v: [] for v in next_s}
        t_end: dict[int, float | None] = {v: None for v in next_s}
        last_instant = None
        self.wall0 = time.monotonic()
        next_progress = 1.0
        # Serves granted their next period already (run ahead): a serve's grant depends only on
        # its own onboard's answer (the uplink it wrote, its next tick), so it may run while the
        # round's other onboards still work and while this process routes the team radio — the
        # two cores stay busy across the round's end. Only where nothing can end the flight
        # before that period (see can_run_ahead), as fast as it goes, and in a flight that
        # aborts on a death (`run`'s removals keep the round barrier).
        ahead: set[int] = set()
        run_ahead = self.pipeline and self.run_ahead and self.speedup is None and self.on_death == "abort"

        def over(instant) -> bool:
            return past_the_end(instant, t_end.values())

        def can_run_ahead(r) -> bool:
            # The loop ends after a round once its last instant is past every vehicle's t_end
            # (past_the_end). The round's answers can only lower a known t_end to a second after
            # a tick of it (a landing: runner.VehicleSim.record_tick), so with every t_end known
            # before the round and this tick before the latest, this round cannot be the last.
            ends = list(t_end.values())
            return all(e is not None for e in ends) and float(r["t_s"]) < max(ends)
        try:
            while next_s:
                t = min(next_s.values())
                group = [v for v in sorted(next_s) if next_s[v] == t]
                self._pace(t)
                self.sim_s = t
                serve_grants = {("vehicle", v): _serve_grant(next_s[v], uplink[v]) for v in group}
                granted_ahead = {("vehicle", v) for v in group if v in ahead}
                ahead.difference_update(group)
                # The team radio's deliveries before t depend only on what was sent at earlier
                # ticks: its fences are ready before any serve answers.
                fences = {("onboard", v): {} for v in group}
                if team is not None:
                    team.before_ticks(t, fences)

                def onboard_grant(v, r) -> dict:
                    g = {"op": "grant", "t_s": r["t_s"], "inputs": r["inputs"], **fences[("onboard", v)]}
                    if "mocap_from" in r:        # the serve's Vicon source: the onboard's fence reads only it
                        g["mocap_from"] = r["mocap_from"]
                    return g
                if not self.pipeline or over(t):
                    # this may be the last round (every instant of it is before t): hear every
                    # serve before any onboard ticks, as the in-process loop would stop here
                    replies = self.exchange(serve_grants, sent=granted_ahead)
                    grants = {}
                    instants = [last_instant]
                    for v in group:
                        r = replies.get(("vehicle", v))
                        if r is None or ("onboard", v) not in self.participants:
                            continue
                        grants[("onboard", v)] = onboard_grant(v, r)
                        instants.append(r.get("t_before_s"))
                    if team is not None:
                        instants.append(team.last_delivery_s)
                    instants = [x for x in instants if x is not None]
                    if instants and over(max(instants)):
                        break                        # in process, the loop ended before these ticks
                    replies = self.exchange(grants)
                else:
                    # Not the last round: each onboard is granted as soon as its own serve has
                    # answered, so one vehicle's onboard works while another's serve still does
                    # (no barrier between the halves of a round; the same grants).
                    def on_reply(key, r):
                        role, v = key
                        if role == "vehicle" and ("onboard", v) in self.participants:
                            return {("onboard", v): onboard_grant(v, r)}
                        if role == "onboard" and run_ahead and can_run_ahead(r):
                            # the grant the next round would send this serve, sent now
                            self._send(("vehicle", v), _serve_grant(float(r["next_s"]), r.get("uplink", [])))
                            ahead.add(v)
                            self.serve_grants_ahead += 1
                        return None
                    replies = self.exchange(serve_grants, on_reply=on_reply, sent=granted_ahead)
                    replies = {k: r for k, r in replies.items() if k[0] == "onboard"}
                sent = {}
                for (_, v), r in replies.items():
                    uplink[v] = r.get("uplink", [])
                    next_s[v] = float(r["next_s"])
                    t_end[v] = r.get("t_end_s")
                    sent[v] = r
                    last_instant = r["t_s"] if last_instant is None else max(last_instant, r["t_s"])
                if team is not None:
                    team.after_ticks(sent)
                self.rounds += 1
                alive = set(self.vehicles())
                for v in list(next_s):
                    if v not in alive:
                        next_s.pop(v)
                        t_end.pop(v, None)
                if over(last_instant):
                    break
                if on_round is not None:
                    on_round()
                if progress is not None and t >= next_progress:
                    progress(t)
                    next_progress += 1.0
        finally:
            self.wall_end = time.monotonic()

    def _pair_eligible(self, team) -> bool:
        """A pair run: one vehicle, no team radio, as fast as it goes (a paced run sleeps per
        tick anyway), and both its processes able to take a pair channel."""
        vs = self.vehicles()
        return (team is None and self.speedup is None and len(vs) == 1
                and all(self.participants[(r, vs[0])].pair for r in ("vehicle", "onboard")))

    def _run_pair(self, progress, on_round) -> None:
        """One vehicle: hand its serve and onboard the two ends of a socket pair and let the
        serve grant the onboard's ticks itself, a horizon at a time — the same grants and the
        same end rule as run(), so the same flight, with two wake-ups per control period
        instead of four and none of them in this process. Deaths and stalls are still seen
        here: EOF on either clock connection, a horizon that does not come back."""
        v = self.vehicles()[0]
        serve = ("vehicle", v)
        ends = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            for role, end in zip(("vehicle", "onboard"), ends):
                p = self.participants[(role, v)]
                try:
                    socket.send_fds(p.sock, [encode({"op": "pair"})], [end.fileno()])
                except OSError:
                    self._died(p)
        finally:
            for end in ends:
                end.close()                  # theirs now: EOF on the pair is a death of one of them
        self.wall0 = time.monotonic()
        next_progress = 1.0
        next_s = 0.0
        try:
            while serve in self.participants:
                self.sim_s = next_s
                replies = self.exchange({serve: {"op": "run", "until_s": next_s + PAIR_HORIZON_S}},
                                        busy_s=lambda rs: sum(float(r.get("wall_s", 0.0)) for r in rs.values()))
                r = replies.get(serve)
                if r is None:
                    break
                self.sim_s = float(r["sim_s"])
                self.rounds += int(r["rounds"])
                self.pauses += int(r.get("pauses", 0))
                self.paused_s += float(r.get("paused_s", 0.0))
                if r.get("over"):
                    break
                next_s = float(r["next_s"])
                if on_round is not None:
                    on_round()
                if progress is not None and self.sim_s >= next_progress:
                    progress(self.sim_s)
                    next_progress = math.floor(self.sim_s) + 1.0
        finally:
            self.wall_end = time.monotonic()

    def stats(self) -> dict:
        wall = (self.wall_end or time.monotonic()) - (self.wall0 or time.monotonic())
        return {"clock": "lockstep", "sim_s": self.sim_s, "clock_wall_s": wall,
                "realtime_factor": self.sim_s / wall if wall > 0 else float("inf"),
                "pauses": self.pauses, "paused_s": self.paused_s, "rounds": self.rounds,
                "serve_grants_ahead": self.serve_grants_ahead,
                "removed": list(self.removed), "pace_slept_s": self.pace_slept_s,
                "pace_late_rounds": self.pace_late_rounds, "pace_rounds": self.pace_rounds}

    def pace_summary(self) -> str:
        """One line on a paced run: the pace reached and what limited it."""
        st = self.stats()
        if self.speedup is None or not self.pace_rounds:
            return f"lock-step: {st['sim_s']:.1f} s simulated in {st['clock_wall_s']:.1f} s wall ({st['realtime_factor']:.2f}x)"
        busy = st["clock_wall_s"] - self.pace_slept_s - self.paused_s
        return (f"lock-step pace: {st['sim_s']:.1f} s simulated in {st['clock_wall_s']:.1f} s wall "
                f"({st['realtime_factor']:.2f}x of {self.speedup:g}x asked); slept {self.pace_slept_s:.1f} s waiting "
                f"for the pace, {self.pace_late_rounds} of {self.pace_rounds} rounds came due late, "
                f"{self.paused_s:.1f} s paused; the rounds themselves took {busy:.1f} s "
                f"(as fast as they go: {st['sim_s'] / busy if busy > 0 else float('inf'):.2f}x)")

    def close(self) -> None:
        for key in list(self.participants):
            p = self.participants.pop(key)
            try:
                p.sock.sendall(encode({"op": "stop", "reason": "the flight is over"}))
            except OSError:
                pass
            p.sock.close()
        self.server.close()
        try:
            os.unlink(self.address)
        except OSError:
            pass


__all__ = ["ClockMaster", "LockstepError", "Participant", "PAUSE_S", "socket_path"]
