"""The team's radio between SITL vehicles: one UDP hub every onboard process's team link
points at (`onboard --team udp:127.0.0.1:HUB/LOCAL`), forwarding each datagram to every
other member — the shared channel of a team's radios, as mavlink-router's UDP fan-out does.

Members are learned from the datagrams themselves (a member is an address that has sent);
each ordered pair (sender, receiver) gets its own ImpairedChannel on the wall clock
(sim_vehicle/links/impairment.py), so `--link-loss 0.15` loses 15 % of what each vehicle hears,
independently per receiver. A thread; `stop()` by the process that started it.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time

import numpy as np

from sim_vehicle.links.impairment import ImpairedChannel, Impairment
from sim_vehicle.links.ports import free_udp_port

_IDLE_WAIT_S = 0.05


def _hub_stats(hub) -> dict:
    """Members, datagrams forwarded and every channel's counters summed: the same figures for
    the wall-clock and the lock-step radio."""
    sums = {}
    for ch in hub.channels.values():
        for k, v in ch.stats().items():
            if isinstance(v, (int, float)):
                sums[k] = sums.get(k, 0) + v
    return {"members": len(hub.members), "forwarded": hub.forwarded, **sums}


class TeamHub:
    def __init__(self, host: str = "127.0.0.1", port: int = 0, impairment: Impairment | None = None,
                 seed: int = 1, clock=time.monotonic):
        self.impairment = impairment or Impairment.none()
        self._seeds = np.random.SeedSequence([seed, 7])
        self._clock = clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.members: list[tuple[str, int]] = []
        self.channels: dict[tuple, ImpairedChannel] = {}
        self.forwarded = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="team-hub", daemon=True)

    def start(self) -> "TeamHub":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    def stats(self) -> dict:
        return _hub_stats(self)

    def _channel(self, src, dst) -> ImpairedChannel:
        key = (src, dst)
        if key not in self.channels:
            self.channels[key] = ImpairedChannel(self.impairment, seed=int(self._seeds.spawn(1)[0].generate_state(1)[0]))
        return self.channels[key]

    def _run(self) -> None:
        while not self._stop.is_set():
            now = self._clock()
            due = min((ch.next_due_s() for ch in self.channels.values()), default=float("inf"))
            wait = min(max(due - now, 0.0), _IDLE_WAIT_S)
            ready, _, _ = select.select([self.sock], [], [], wait)
            now = self._clock()
            if ready:
                while True:
                    try:
                        data, addr = self.sock.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    if addr not in self.members:
                        self.members.append(addr)
                    for dst in self.members:
                        if dst != addr:
                            self._channel(addr, dst).send(now, data)
            for (src, dst), ch in self.channels.items():
                if ch.next_due_s() <= now:
                    for data in ch.deliver(now):
                        try:
                            self.sock.sendto(data, dst)
                            self.forwarded += 1
                        except OSError:
                            pass          # a member that went away: its datagrams are lost, as on a radio



class HubError(RuntimeError):
    """The lock-step team radio cannot go on (a fenced datagram that never came); the reason."""


class LockstepHub:
    """The team's radio on the lock-step clock (sim_vehicle/flights/lockstep.py): the same
    fan-out as TeamHub, but its ImpairedChannels send and deliver at simulated instants and
    every datagram is fenced, so a team flight over processes is the in-process team loop
    (sim_vehicle/flights/team.py) datagram for datagram:

    * after the onboards' ticks at t: each reported how many datagrams it sent on its team
      link; exactly those are read from the hub's socket and sent into the channel of every
      other member at t, senders in the scenario's vehicle order (the in-process order);
    * before the next ticks at T: every channel delivers at each of its instants < T — as in
      process, a datagram due at the very instant of a tick is heard after that tick — to the
      member's port, and the member's grant names each (t, length) to read and feed with t.

    The channels' seeds are the in-process team's ([seed, 4242], one spawn per ordered pair
    in vehicle order). Runs inside the clock master's process: no thread, no wall clock.
    """

    FENCE_TIMEOUT_S = 10.0

    def __init__(self, host: str = "127.0.0.1", impairment: Impairment | None = None, seed: int = 1,
                 members: list[int] = ()):
        self.impairment = impairment or Impairment.none()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.members = list(members)
        self.local_ports: dict[int, int] = {}
        for vid in self.members:
            # each member's own port, which the member binds later: outside the ephemeral range,
            # so that no socket bound meanwhile takes it (links/ports.py)
            self.local_ports[vid] = free_udp_port(host)
        self._vid_of_port = {port: vid for vid, port in self.local_ports.items()}
        base = np.random.SeedSequence([seed, 4242])
        self.channels: dict[tuple[int, int], ImpairedChannel] = {}
        for a in self.members:
            for b in self.members:
                if a != b:
                    self.channels[(a, b)] = ImpairedChannel(self.impairment,
                                                            seed=int(base.spawn(1)[0].generate_state(1)[0]))
        self.forwarded = 0
        self.master = None
        self.last_delivery_s = None          # the last instant a channel delivered at

    def member_url(self, vehicle_id: int) -> str:
        """The --team URL of a member: the hub, from the member's own local port."""
        return f"udp:{self.address[0]}:{self.address[1]}/{self.local_ports[vehicle_id]}"

    def bind_members(self, master) -> None:
        self.master = master

    def before_ticks(self, t_s: float, grants: dict) -> None:
        """Deliver what is due before the ticks at t_s; add each member's fences to its grant."""
        fences: dict[int, list] = {}
        while True:
            due = min((ch.next_due_s() for ch in self.channels.values()), default=math.inf)
            if not due < t_s:
                break
            self.last_delivery_s = due
            for (a, b), ch in self.channels.items():
                if ch.next_due_s() <= due:
                    for data in ch.deliver(due):
                        if b not in self.local_ports:
                            continue
                        try:
                            self.sock.sendto(data, (self.address[0], self.local_ports[b]))
                        except OSError:
                            continue       # a member that went away: its datagrams are lost, as on a radio
                        self.forwarded += 1
                        fences.setdefault(b, []).append([due, len(data)])
        for b, fence in fences.items():
            g = grants.get(("onboard", b))
            if g is not None:
                g["team"] = fence
            # a member without a grant this round (removed) simply never reads them

    def after_ticks(self, replies: dict) -> None:
        """Take the datagrams the onboards sent at their ticks into the channels."""
        expected = {v: int(r.get("team_sent", 0)) for v, r in replies.items()}
        got: dict[int, list] = {v: [] for v in expected}
        left = sum(expected.values())
        deadline = time.monotonic() + self.FENCE_TIMEOUT_S
        while left > 0:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                if time.monotonic() > deadline:
                    raise HubError(f"team hub: {left} fenced datagram(s) did not arrive within "
                                       f"{self.FENCE_TIMEOUT_S:g} s") from None
                select.select([self.sock], [], [], 0.5)
                continue
            except ConnectionRefusedError:
                continue
            vid = self._vid_of_port.get(addr[1])
            if vid is None or vid not in got:
                continue         # not a member's (or a removed member's late one)
            got[vid].append(data)
            left -= 1
        for a in self.members:
            if a not in replies:
                continue
            t_a = float(replies[a]["t_s"])
            for data in got[a]:
                for b in self.members:
                    if b != a:
                        self.channels[(a, b)].send(t_a, data)

    def stats(self) -> dict:
        return _hub_stats(self)

    def close(self) -> None:
        self.sock.close()


__all__ = ["TeamHub", "LockstepHub", "HubError"]
