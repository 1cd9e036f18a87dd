"""A bidirectional UDP relay that impairs a MAVLink link between two processes.

Each direction has its own `ImpairedChannel` (sim_vehicle/links/impairment.py) on the wall clock
(``time.monotonic``), seeded ``SeedSequence([seed, 0])`` for A→B and ``[seed, 1]`` for B→A.

Wiring
------
A MAVLink UDP endpoint answers the last address it heard from, so the relay keeps one
socket per side and each process only ever sees the relay:

::

    process A                        relay                            process B
    udp:127.0.0.1:PA   ──►  sock_a (listen, PA)                       udpin:HOST:PB
                            sock_b (ephemeral)  ──► forward HOST:PB ──►
                       ◄──  sock_a → last writer on sock_a  ◄── sock_b ◄── replies

* ``listen_a`` is where side A sends (A gets ``udp:127.0.0.1:PA``, PA = the relay's
  ``address_a`` port; port 0 lets the OS choose). Side A must speak first — Tandem's ``udp:``
  endpoints do (heartbeats); until then B→A datagrams have nowhere to go and are counted
  in ``no_peer``. Replies go to whoever last wrote to sock_a.
* ``forward_b`` is where side B listens (its fixed ``udpin:`` / MAVSDK ``udpin://`` port,
  or a ground station's 14550). B sees datagrams coming from ``address_b`` and answers
  there; whatever arrives on sock_b, from any address, goes to A.

Example: ``onboard`` normally links to ``udp:127.0.0.1:14540`` (MAVSDK listening). Start
``python -m sim_vehicle.links.udp_impairer --listen 127.0.0.1:0 --forward 127.0.0.1:14540
--delay-ms 100 --loss 0.05``, read the port P it prints and give onboard
``udp:127.0.0.1:P`` instead. With a fixed local port on A's URL (``udp:H:P/LOCAL``) nothing
changes: the relay answers the address A sends from.

Sending never raises: OSErrors (e.g. ICMP port unreachable when B is not up yet) are
counted in ``tx_errors`` and the datagram is gone, as on a real network.

Standalone: ``python -m sim_vehicle.links.udp_impairer --listen HOST:PORT --forward HOST:PORT
[--delay-ms D --jitter-ms J --loss P --burst-s B --rate-bps R --queue-bytes Q --reorder
--seed N]`` prints ``LISTEN host:port FORWARD host:port VIA host:port`` (flushed) when
bound, runs until SIGTERM / SIGINT, then prints the counters as one JSON line and exits 0.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import signal
import socket
import sys
import threading
import time
from typing import Callable

import numpy as np

from sim_vehicle.links.impairment import DEFAULT_QUEUE_BYTES, ImpairedChannel, Impairment

__all__ = ["UdpImpairer", "main", "parse_hostport"]

_RECV_BYTES = 65535
# Longest select() sleep with nothing due: stop() wakes the loop through a socketpair, so
# this only bounds how late a clock step could be noticed.
_MAX_WAIT_S = 0.5


def parse_hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"expected HOST:PORT (got {text!r})")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"bad port in {text!r}") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"port out of range in {text!r}")
    return host, p


class UdpImpairer:
    """The relay as a thread; sockets are bound in the constructor, so ``address_a`` /
    ``address_b`` are known before ``start()``. ``impairment_ba`` (default: the same as
    A→B) impairs the B→A direction."""

    def __init__(self, listen_a: tuple[str, int], forward_b: tuple[str, int],
                 impairment: Impairment | None = None, seed: int = 0, *,
                 impairment_ba: Impairment | None = None, bind_b: tuple[str, int] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        imp_ab = impairment or Impairment.none()
        imp_ba = impairment_ba if impairment_ba is not None else imp_ab
        self.forward_b = (socket.gethostbyname(forward_b[0]), int(forward_b[1]))
        self.ab = ImpairedChannel(imp_ab, np.random.SeedSequence([int(seed), 0]))
        self.ba = ImpairedChannel(imp_ba, np.random.SeedSequence([int(seed), 1]))
        self._clock = clock
        self.peer_a: tuple[str, int] | None = None
        self.peer_b: tuple[str, int] | None = None
        self.no_peer = 0
        self.tx_errors = 0
        self.rx_errors = 0
        self._lock = threading.Lock()      # counters/stats read from other threads
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.sock_a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock_b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._wake_r, self._wake_w = socket.socketpair()
        try:
            self.sock_a.bind(listen_a)
            # B side binds where it can reach forward_b: loopback stays on loopback.
            if bind_b is None:
                bind_b = ("127.0.0.1" if self.forward_b[0].startswith("127.") else "0.0.0.0", 0)
            self.sock_b.bind(bind_b)
            for s in (self.sock_a, self.sock_b, self._wake_r):
                s.setblocking(False)
        except OSError:
            self._close_sockets()
            raise
        self.address_a = self.sock_a.getsockname()
        self.address_b = self.sock_b.getsockname()

    # -- lifecycle
    def start(self) -> "UdpImpairer":
        if self._closed:
            raise RuntimeError("UdpImpairer was stopped; make a new one")
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="udp-impairer", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and close the sockets (idempotent). Datagrams in flight are
        discarded (they stay counted in ``in_flight``)."""
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise RuntimeError("udp-impairer thread did not stop")
        self._close_sockets()

    def _close_sockets(self) -> None:
        self._closed = True
        for s in (self.sock_a, self.sock_b, self._wake_r, self._wake_w):
            s.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stats(self) -> dict:
        with self._lock:
            return {"a_to_b": self.ab.stats(), "b_to_a": self.ba.stats(),
                    "no_peer": self.no_peer, "tx_errors": self.tx_errors,
                    "rx_errors": self.rx_errors,
                    "address_a": list(self.address_a), "address_b": list(self.address_b),
                    "forward_b": list(self.forward_b),
                    "peer_a": list(self.peer_a) if self.peer_a else None}

    # -- loop
    def _run(self) -> None:
        socks = [self.sock_a, self.sock_b, self._wake_r]
        while not self._stop.is_set():
            with self._lock:
                due = min(self.ab.next_due_s(), self.ba.next_due_s())
            wait = _MAX_WAIT_S if math.isinf(due) else min(_MAX_WAIT_S, max(0.0, due - self._clock()))
            try:
                ready, _, _ = select.select(socks, [], [], wait)
            except OSError:       # a socket closed under us: stop() raced the loop
                break
            if self._stop.is_set():
                break
            with self._lock:
                if self.sock_a in ready:
                    self._receive(self.sock_a, self.ab, side_a=True)
                if self.sock_b in ready:
                    self._receive(self.sock_b, self.ba, side_a=False)
                now = self._clock()
                for data in self.ab.deliver(now):
                    self._send(self.sock_b, data, self.forward_b)
                for data in self.ba.deliver(now):
                    if self.peer_a is None:
                        self.no_peer += 1
                    else:
                        self._send(self.sock_a, data, self.peer_a)

    def _receive(self, sock: socket.socket, channel: ImpairedChannel, side_a: bool) -> None:
        # Drain everything readable: one select() per datagram would cap the relay's rate.
        while True:
            try:
                data, addr = sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:   # a late ICMP error of an earlier send
                self.rx_errors += 1
                continue
            except OSError:
                self.rx_errors += 1
                return
            if side_a:
                self.peer_a = addr
            else:
                self.peer_b = addr
            channel.send(self._clock(), data)

    def _send(self, sock: socket.socket, data: bytes, addr) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            self.tx_errors += 1


# -- standalone process -------------------------------------------------------------------

def _build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m sim_vehicle.links.udp_impairer",
                                 description="Impairing UDP relay for a MAVLink link (see the module docstring).")
    ap.add_argument("--listen", required=True, metavar="HOST:PORT",
                    help="where side A sends (PORT 0: the OS chooses; printed)")
    ap.add_argument("--forward", required=True, metavar="HOST:PORT", help="where side B listens")
    ap.add_argument("--delay-ms", type=float, default=0.0)
    ap.add_argument("--jitter-ms", type=float, default=0.0)
    ap.add_argument("--loss", type=float, default=0.0)
    ap.add_argument("--burst-s", type=float, default=0.0)
    ap.add_argument("--rate-bps", type=float, default=0.0)
    ap.add_argument("--queue-bytes", type=int, default=DEFAULT_QUEUE_BYTES)
    ap.add_argument("--reorder", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = _build_parser()
    args = ap.parse_args(argv)
    try:
        listen = parse_hostport(args.listen)
        forward = parse_hostport(args.forward)
        imp = Impairment(delay_ms=args.delay_ms, jitter_ms=args.jitter_ms, loss=args.loss,
                         burst_s=args.burst_s, rate_bps=args.rate_bps,
                         queue_bytes=args.queue_bytes, reorder=args.reorder)
    except ValueError as exc:
        ap.error(str(exc))
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    try:
        relay = UdpImpairer(listen, forward, imp, args.seed)
    except OSError as exc:
        print(f"udp_impairer: cannot bind: {exc}", file=sys.stderr)
        return 2
    relay.start()
    a, b = relay.address_a, relay.address_b
    print(f"LISTEN {a[0]}:{a[1]} FORWARD {forward[0]}:{forward[1]} VIA {b[0]}:{b[1]}", flush=True)
    try:
        while not done.wait(0.2):     # a timed wait so the signal handler gets to run
            pass
    finally:
        relay.stop()
    print(json.dumps({"impairment": imp.to_dict(), **relay.stats()}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
