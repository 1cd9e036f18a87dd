"""The team's radio between SITL vehicles: one UDP hub every onboard process's team link
points at (`onboard --team udp:127.0.0.1:HUB/LOCAL`), forwarding each datagram to every
other member — the shared channel of a team's radios, as mavlink-router's UDP fan-out does.

Members are learned from the datagrams themselves (a member is an address that has sent);
each ordered pair (sender, receiver) gets its own ImpairedChannel on the wall clock
(sim_vehicle/links/impairment.py), so `--link-loss 0.15` loses 15 % of what each vehicle hears,
independently per receiver. A thread; `stop()` by the process that started it.
"""

from __future__ import annotations

import select
import socket
import threading
import time

import numpy as np

from sim_vehicle.links.impairment import ImpairedChannel, Impairment

_IDLE_WAIT_S = 0.05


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
        sums = {}
        for ch in self.channels.values():
            for k, v in ch.stats().items():
                if isinstance(v, (int, float)):
                    sums[k] = sums.get(k, 0) + v
        return {"members": len(self.members), "forwarded": self.forwarded, **sums}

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


__all__ = ["TeamHub"]
