"""The lock-step clock's wire format and its participant end: the one codec both the clock
master (sim_vehicle/flights/lockstep.py) and every participant (`sim_vehicle serve`,
`onboard`) use. It lives here because onboard never imports sim_vehicle.

A participant connects to the master's Unix stream socket (EOF on it = the participant
died), says who it is, and then answers each GRANT with a DONE::

    → {"op": "hello", "role": "vehicle"|"onboard", "id": 1, "pid": 1234, "pair": true}
    ← {"op": "grant", "t_s": 0.02, ...fences...}
    → {"op": "done", ...what it delivered or wrote...}
    ← {"op": "stop"}

A participant that says `"pair": true` can be handed one end of a socket pair
(`{"op": "pair"}` with the descriptor attached, SCM_RIGHTS): the master then lets the serve
grant its onboard directly over it, for a horizon of ticks at a time (`{"op": "run",
"until_s": H}`), with the same grant/done messages — two wake-ups per control period
instead of four, and none of them in the master (sim_vehicle/flights/lockstep.py).

One JSON object per line. Times travel as float64 exactly: Python's json writes a float as
its repr, the shortest text that reads back as the same float, so a stamp the serve computed
is the stamp the onboard feeds its node, bit for bit.

`--clock` values (`parse_clock`): ``wall`` (the host's monotonic clock, today's real-time
mode) or ``lockstep:PATH`` (join the master listening on the Unix socket PATH).
"""

from __future__ import annotations

import collections
import json
import math
import os
import socket
import time

ROLES = ("vehicle", "onboard")
CLOCK_KINDS = ("lockstep", "wall")


class SimClockError(RuntimeError):
    """The clock connection failed or said something this end does not understand."""


def parse_clock(text: str) -> tuple[str, str | None]:
    """("wall", None) or ("lockstep", ADDRESS) from a --clock value; ValueError with the reason."""
    kind, sep, address = str(text).partition(":")
    if kind == "wall" and not sep:
        return "wall", None
    if kind == "lockstep":
        if not address:
            raise ValueError(f"--clock lockstep needs the clock master's address: lockstep:PATH (got {text!r})")
        return "lockstep", address
    raise ValueError(f"--clock must be wall or lockstep:PATH (got {text!r}; kinds: {', '.join(CLOCK_KINDS)})")


def parse_speedup(text) -> float | None:
    """None for "max" (as fast as the machine allows), else a finite K > 0; ValueError with the reason."""
    if isinstance(text, str) and text.strip().lower() == "max":
        return None
    try:
        k = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"--speedup must be a number K > 0 or 'max' (got {text!r})") from None
    if not (math.isfinite(k) and k > 0.0):
        raise ValueError(f"--speedup must be a finite number K > 0 or 'max' (got {text!r})")
    return k


# One encoder for every message: json.dumps with options builds a new one per call, and the
# clock master encodes a few hundred messages per simulated second.
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=True)


def encode(msg: dict) -> bytes:
    return (_ENCODER.encode(msg) + "\n").encode()


class LineReader:
    """Messages out of a stream socket: one JSON object per line. `fds`: also take the file
    descriptors sent along (SCM_RIGHTS) into `self.fds`, in order."""

    def __init__(self, sock: socket.socket, fds: bool = False):
        self.sock = sock
        self._buf = b""
        self._take_fds = fds
        self.fds: list[int] = []

    def pending(self) -> bool:
        return b"\n" in self._buf

    def feed(self) -> bool:
        """Read what the socket has (blocking once); False at EOF."""
        try:
            if self._take_fds:
                data, fds, _, _ = socket.recv_fds(self.sock, 1 << 16, 4)
                self.fds.extend(fds)
            else:
                data = self.sock.recv(1 << 16)
        except ConnectionResetError:
            data = b""
        if not data:
            return False
        self._buf += data
        return True

    def take(self) -> dict:
        line, _, self._buf = self._buf.partition(b"\n")
        try:
            msg = json.loads(line.decode())        # str: json skips guessing the encoding
        except ValueError as exc:
            raise SimClockError(f"malformed clock message {line[:80]!r}: {exc}") from None
        if not isinstance(msg, dict) or "op" not in msg:
            raise SimClockError(f"clock message without an op: {line[:80]!r}")
        return msg


class ClockClient:
    """A participant's end of the clock connection."""

    def __init__(self, address: str, role: str, vehicle_id: int, timeout_s: float = 30.0, pair: bool = False):
        if role not in ROLES:
            raise SimClockError(f"unknown clock role {role!r} (roles: {', '.join(ROLES)})")
        self.address, self.role, self.vehicle_id = address, role, int(vehicle_id)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock.connect(address)
                break
            except (FileNotFoundError, ConnectionRefusedError) as exc:
                if time.monotonic() > deadline:
                    raise SimClockError(f"no lock-step clock at {address}: {exc}") from None
                time.sleep(0.05)
        self.reader = LineReader(self.sock, fds=pair)
        self.pair: socket.socket | None = None       # the direct channel to the vehicle's other process
        self._pair_reader: LineReader | None = None
        hello = {"op": "hello", "role": role, "id": self.vehicle_id, "pid": os.getpid()}
        if pair:
            hello["pair"] = True
        self.send(hello)

    def send(self, msg: dict) -> None:
        try:
            self.sock.sendall(encode(msg))
        except OSError as exc:
            raise SimClockError(f"the lock-step clock at {self.address} went away: {exc}") from None

    def receive(self) -> dict:
        """The next message from the master (blocks); {"op": "stop"} when the master is gone —
        a participant without its clock has nothing left to do."""
        return self.receive_any()[0]

    def receive_any(self, drain=()) -> tuple[dict, bool]:
        """(message, whether it came over the pair channel): the next one from the master or
        from the vehicle's other process, whichever comes first (blocks). The master's
        `{"op": "pair"}` is taken here: its descriptor becomes the pair channel. EOF on the
        pair channel (the other process died) only closes it — the master says what follows.
        `drain`: FencedSockets to drain whenever they have datagrams while this waits."""
        import select
        while True:
            if self.reader.pending():
                msg = self.reader.take()
                if msg.get("op") == "pair":
                    self._open_pair()
                    continue
                return msg, False
            if self._pair_reader is not None and self._pair_reader.pending():
                return self._pair_reader.take(), True
            socks = [self.sock] if self.pair is None else [self.sock, self.pair]
            try:
                ready, _, _ = select.select(socks + [f.sock for f in drain], [], [])
            except InterruptedError:
                continue
            for f in drain:
                if f.sock in ready:
                    f.drain()
            if self.sock in ready and not self.reader.feed():
                return {"op": "stop", "reason": "clock connection closed"}, False
            if self.pair is not None and self.pair in ready and not self._pair_reader.feed():
                self.pair.close()
                self.pair = self._pair_reader = None

    def _open_pair(self) -> None:
        if not self.reader.fds:
            raise SimClockError("the clock master sent a pair channel without its descriptor")
        if self.pair is not None:
            self.pair.close()
        self.pair = socket.socket(fileno=self.reader.fds.pop(0))
        self._pair_reader = LineReader(self.pair)

    def send_pair(self, msg: dict) -> bool:
        """To the vehicle's other process; False when the pair channel is gone (it died)."""
        if self.pair is None:
            return False
        try:
            self.pair.sendall(encode(msg))
            return True
        except OSError:
            self.pair.close()
            self.pair = self._pair_reader = None
            return False

    def reply(self, via_pair: bool, msg: dict) -> None:
        """Answer a message where it came from."""
        if via_pair:
            self.send_pair(msg)
        else:
            self.send(msg)

    def close(self) -> None:
        for s in (self.sock, self.pair):
            if s is None:
                continue
            try:
                s.close()
            except OSError:
                pass


def read_exactly(fd: int, n: int, timeout_s: float, what: str) -> bytes:
    """Exactly n bytes from a (non-blocking) file descriptor: a fence says they were written
    before the grant, so they are in the kernel or about to be; SimClockError after `timeout_s`."""
    import select
    out = bytearray()
    deadline = time.monotonic() + timeout_s
    while len(out) < n:
        try:
            chunk = os.read(fd, n - len(out))
        except (BlockingIOError, InterruptedError):
            chunk = None
        if chunk:
            out += chunk
            continue
        if chunk == b"":
            raise SimClockError(f"{what}: end of file with {n - len(out)} of {n} fenced bytes unread")
        left = deadline - time.monotonic()
        if left <= 0:
            raise SimClockError(f"{what}: {len(out)} of the {n} fenced bytes arrived within {timeout_s:g} s")
        select.select([fd], [], [], min(left, 1.0))
    return bytes(out)


class FencedSocket:
    """The datagrams a fence names, read from one UDP socket and from one sender only.

    A fence says how many datagrams of which lengths the run delivered before a grant; a
    datagram from anyone else (a process outside the run writing to the port) must not take
    one's place, or the step would see other bytes than the in-process flight. So datagrams
    from another address than `sender` are dropped and counted in `foreign`. The team link's
    sender is the hub (the link's fixed remote); the mocap's is the serve's Vicon socket, which
    the master's first grant names (`mocap_from`); until a sender is known, the first fenced
    datagram's is kept.

    A flood from outside must not fill the kernel's buffer (a few hundred datagrams) and make
    it drop the run's next datagram. Once the sender is known the socket is connected to it,
    so the kernel itself turns everyone else's datagrams away (they are no longer counted);
    before that, while the participant waits for a grant, it `drain`s the socket. What drain
    reads from the sender, or before the sender is known, is held here for the fences, at
    most MAX_HELD datagrams; past that the oldest of the address holding the most is dropped
    (and counted in `foreign`), so a flooder evicts its own."""

    MAX_HELD = 4096
    RECEIVE_BUFFER_BYTES = 4 << 20   # asked of the kernel (net.core.rmem_max caps it): room before the first drain

    def __init__(self, sock: socket.socket, what: str, sender=None):
        self.sock = sock
        try:
            if sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) < self.RECEIVE_BUFFER_BYTES:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.RECEIVE_BUFFER_BYTES)
        except OSError:
            pass
        self.what = what
        self.foreign = 0
        self._held: dict = {}            # address -> deque of (arrival number, datagram)
        self._n_held = 0
        self._arrivals = 0
        self._sender = None
        self.sender = sender

    @property
    def sender(self):
        return self._sender

    @sender.setter
    def sender(self, address) -> None:
        self._sender = tuple(address) if address is not None else None
        if self._sender is not None:
            self._connect()
            for addr in [a for a in self._held if a != self._sender]:
                self._n_held -= len(self._held[addr])
                self.foreign += len(self._held.pop(addr))

    @property
    def held(self) -> int:
        """Datagrams read ahead of the fences that name them (drain)."""
        return self._n_held

    def _connect(self) -> None:
        # A connected UDP socket receives from its peer only (what the kernel queued before
        # stays in the queue: drain and recv still filter it)
        try:
            self.sock.connect(self._sender)
        except OSError:
            pass

    def drain(self) -> None:
        """Read every datagram the socket has now, without waiting (see the class)."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue
            if self._sender is not None and addr != self._sender:
                self.foreign += 1
                continue
            self._held.setdefault(addr, collections.deque()).append((self._arrivals, data))
            self._arrivals += 1
            self._n_held += 1
            if self._n_held > self.MAX_HELD:
                most = max(self._held, key=lambda a: len(self._held[a]))
                self._held[most].popleft()
                if not self._held[most]:
                    del self._held[most]
                self._n_held -= 1
                self.foreign += 1

    def _take_held(self) -> bytes | None:
        if self._sender is None:
            # until a sender is known, the first fenced datagram's is kept (the class)
            self.sender = min(self._held, key=lambda a: self._held[a][0][0])
        queue = self._held.get(self._sender)
        if not queue:
            return None
        data = queue.popleft()[1]
        self._n_held -= 1
        if not queue:
            del self._held[self._sender]
        return data

    def recv(self, length: int, timeout_s: float) -> bytes:
        """The next fenced datagram, which must be `length` bytes long; SimClockError when it
        does not come within `timeout_s` or has another length. (Read through `drain`: one
        place where datagrams come off the socket and foreign ones are told apart.)"""
        import select
        deadline = time.monotonic() + timeout_s
        while True:
            data = self._take_held() if self._n_held else None
            if data is not None:
                break
            self.drain()
            if self._n_held:
                continue
            left = deadline - time.monotonic()
            if left <= 0:
                raise SimClockError(f"{self.what}: a fenced datagram did not arrive within {timeout_s:g} s")
            select.select([self.sock], [], [], min(left, 1.0))
        if len(data) != length:
            raise SimClockError(f"{self.what}: a {len(data)}-byte datagram where the fence says {length}")
        return data


__all__ = ["ClockClient", "SimClockError", "parse_clock", "parse_speedup", "read_exactly", "FencedSocket",
           "encode", "LineReader", "ROLES", "CLOCK_KINDS"]
