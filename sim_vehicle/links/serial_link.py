"""Emulation of the XBee serial link between the ground computer and the HLP.

`BytePipe` is one direction of the link on an injected time (no wall clock inside):

* byte rate: ``baud / bits_per_byte`` (8N1 = 10 bits per byte: 57600 baud = 5760 B/s).
  Bytes leave one after another; byte i of the stream is on the far side at
  ``t_done(i) + latency`` with ``t_done(i) = max(t_write, t_done(i−1)) + 1/rate``.
* latency: a constant added to every byte (radio and driver delays).
* loss (seeded numpy Generator): ``loss_mode="chunk"`` (default) loses a whole write()
  call with probability `loss`, i.i.d. per chunk — the writers in Tandem write one frame
  per call, and an XBee loses whole RF packets; ``loss_mode="byte"`` loses each byte
  i.i.d. with probability `loss`. Lost bytes still take their air time.
* bounded buffer: bytes written but not yet on the air wait in a buffer of
  `buffer_bytes` (an XBee's serial buffer; default 512 B); what does not fit is dropped
  and counted in `bytes_dropped_overflow` (no flow control, as on the Hummingbird).

`LinkPair` is an in-memory duplex link (uplink = ground→vehicle, downlink =
vehicle→ground). `PtyEndpoint` and `UdpEndpoint` are the real-time ends the SITL vehicle
process uses: a pseudo-terminal (the onboard side opens `slave_path` with pyserial exactly
like /dev/ttyUSB0) and a UDP socket; both run the same pipes on a wall clock (injectable).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import socket
import time
import tty
from typing import Callable

import numpy as np

LOSS_MODES = ("chunk", "byte")


@dataclasses.dataclass(frozen=True)
class LinkParams:
    baud: int = 57600
    latency_s: float = 0.0
    loss: float = 0.0
    loss_mode: str = "chunk"
    buffer_bytes: int = 512
    bits_per_byte: int = 10

    def __post_init__(self):
        if self.baud <= 0:
            raise ValueError(f"baud must be > 0 (got {self.baud})")
        if not (self.latency_s >= 0.0 and math.isfinite(self.latency_s)):
            raise ValueError(f"latency_s must be finite and >= 0 (got {self.latency_s})")
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss must be a probability in [0, 1] (got {self.loss})")
        if self.loss_mode not in LOSS_MODES:
            raise ValueError(f"loss_mode must be one of {LOSS_MODES} (got {self.loss_mode!r})")
        if self.buffer_bytes <= 0:
            raise ValueError(f"buffer_bytes must be > 0 (got {self.buffer_bytes})")
        if self.bits_per_byte <= 0:
            raise ValueError(f"bits_per_byte must be > 0 (got {self.bits_per_byte})")

    @property
    def bytes_per_s(self) -> float:
        return self.baud / self.bits_per_byte


class BytePipe:
    """One direction of the link; see the module docstring. Times are seconds, monotonic."""

    def __init__(self, params: LinkParams | None = None, *, seed: int | np.random.SeedSequence = 0):
        self.params = params or LinkParams()
        self._period = 1.0 / self.params.bytes_per_s
        # the parameters write and _take read at every chunk, as attributes of the pipe
        self._latency_s = self.params.latency_s
        self._buffer_bytes = self.params.buffer_bytes
        self._loss = self.params.loss
        self._rng = np.random.default_rng(seed)
        # The chunks written and not yet wholly delivered, in write order, as (bytes, air time of
        # byte 0 finished, lost: a bool in chunk mode, a bool array per byte in byte mode);
        # only the first can be partly delivered: up to byte _head_next. Tuples, not objects:
        # one is made and read per frame.
        self._segments: collections.deque[tuple[bytes, float, bool | np.ndarray]] = collections.deque()
        self._head_next = 0
        self._line_free_s = -math.inf        # when the last accepted byte is off the air
        # when it is on the far side (_line_free_s + latency): what a runner asks after each write
        self.last_arrival_s = -math.inf
        self._last_t = -math.inf
        self.bytes_written = 0
        self.bytes_dropped_overflow = 0
        self.bytes_lost = 0
        self.chunks_lost = 0
        self.bytes_delivered = 0

    @property
    def byte_period_s(self) -> float:
        return self._period

    def buffered_bytes(self, t_s: float) -> int:
        """Bytes accepted but not yet fully on the air at t_s."""
        if self._line_free_s <= t_s:
            return 0
        return min(self.params.buffer_bytes, math.ceil((self._line_free_s - t_s) / self._period - 1e-9))

    def write(self, data: bytes, t_s: float) -> int:
        """Queue bytes at time t_s; returns how many fitted in the buffer (the rest are
        dropped and counted). Times must not go backwards."""
        if t_s < self._last_t - 1e-12:
            raise ValueError(f"time went backwards ({t_s} < {self._last_t})")
        if t_s > self._last_t:
            self._last_t = t_s
        n = len(data)
        if n == 0:
            return 0
        self.bytes_written += n
        line_free_s = self._line_free_s
        free = self._buffer_bytes if line_free_s <= t_s else self._buffer_bytes - self.buffered_bytes(t_s)
        if n > free:
            self.bytes_dropped_overflow += n - free
            data = data[:max(free, 0)]
            n = len(data)
            if n == 0:
                return 0
        p = self._loss
        if p <= 0.0:
            lost = False
        elif self.params.loss_mode == "chunk":
            lost = bool(self._rng.random() < p)
            if lost:
                self.chunks_lost += 1
        else:
            lost = self._rng.random(n) < p
            if not lost.any():
                lost = False
        start = line_free_s if line_free_s > t_s else t_s
        self._segments.append((bytes(data), start + self._period, lost))
        self._line_free_s = line_free_s = start + n * self._period
        self.last_arrival_s = line_free_s + self._latency_s
        return n

    def _take(self, t_s: float, timed: bool, whole: bool = False):
        out = []
        segs = self._segments
        if not segs:
            return out
        latency_s, period = self._latency_s, self._period
        horizon = t_s - latency_s
        limit = horizon + 1e-12
        i = self._head_next
        while segs:
            data, first, lost = segs[0]
            n = len(data)
            if first + i * period > limit:
                break
            if whole and first + (n - 1) * period > limit:
                break
            k = math.floor((horizon - first) / period + 1e-9) + 1
            if k > n:
                k = n
            chunk = data[i:k]
            if lost is True:
                self.bytes_lost += len(chunk)
                chunk = b""
            elif lost is not False:
                mask = lost[i:k]
                if mask.any():
                    self.bytes_lost += int(mask.sum())
                    chunk = bytes(b for b, m in zip(chunk, mask) if not m)
            if chunk:
                self.bytes_delivered += len(chunk)
                out.append((first + (k - 1) * period + latency_s, chunk) if timed else chunk)
            if k < n:
                i = k
                break
            segs.popleft()
            i = 0
        self._head_next = i
        return out

    def read(self, t_s: float) -> bytes:
        """All bytes that have arrived at the far side by t_s."""
        return b"".join(self._take(t_s, False))

    def read_chunks(self, t_s: float) -> bytes:
        """Like read, but only chunks whose last byte has arrived by t_s: the bytes of a chunk
        (one frame per write) come out together, as the receiving XBee's serial port and a
        USB-serial adapter's latency timer hand them to the host."""
        return b"".join(self._take(t_s, False, whole=True))

    def read_timed(self, t_s: float) -> list[tuple[float, bytes]]:
        """Like read, as (arrival time of the chunk's last byte, bytes) per written chunk."""
        return self._take(t_s, True)

    def next_delivery_s(self) -> float | None:
        """Arrival time of the next byte still in the pipe (None when empty)."""
        if not self._segments:
            return None
        _, first, _ = self._segments[0]
        return first + self._head_next * self._period + self._latency_s

    def next_chunk_delivery_s(self) -> float | None:
        """Arrival time of the last byte of the oldest chunk still in the pipe (None when
        empty): when read_chunks next has something."""
        if not self._segments:
            return None
        data, first, _ = self._segments[0]
        return first + (len(data) - 1) * self._period + self._latency_s

    def last_delivery_s(self) -> float | None:
        """Arrival time of the last byte in the pipe (None when empty)."""
        return self.last_arrival_s if self._segments else None

    def stats(self) -> dict[str, int]:
        return {"bytes_written": self.bytes_written, "bytes_delivered": self.bytes_delivered,
                "bytes_dropped_overflow": self.bytes_dropped_overflow,
                "bytes_lost": self.bytes_lost, "chunks_lost": self.chunks_lost}


class LinkPair:
    """In-memory duplex link: `uplink` (ground→vehicle) and `downlink` (vehicle→ground)
    with the same parameters and independent random streams."""

    def __init__(self, params: LinkParams | None = None, *, seed: int = 0,
                 downlink_params: LinkParams | None = None):
        ss = np.random.SeedSequence(seed)
        up_seed, down_seed = ss.spawn(2)
        self.uplink = BytePipe(params, seed=up_seed)
        self.downlink = BytePipe(downlink_params or params, seed=down_seed)


class _RealTimeEndpoint:
    """Shared part of the pty and UDP ends: two pipes on a wall clock."""

    def __init__(self, params: LinkParams | None, seed: int, clock: Callable[[], float]):
        self.params = params or LinkParams()
        self._clock = clock
        pair = LinkPair(self.params, seed=seed)
        self.uplink = pair.uplink          # ground -> vehicle
        self.downlink = pair.downlink      # vehicle -> ground
        self.bytes_dropped_no_reader = 0

    def _now(self, now_s: float | None) -> float:
        return self._clock() if now_s is None else now_s

    def next_due_s(self) -> float | None:
        """When a whole chunk next arrives at either end (None when both pipes are empty)."""
        times = [t for t in (self.uplink.next_chunk_delivery_s(), self.downlink.next_chunk_delivery_s())
                 if t is not None]
        return min(times) if times else None

    def send(self, data: bytes, now_s: float | None = None) -> None:
        """Vehicle → ground: queue into the downlink pipe and deliver what is due."""
        now = self._now(now_s)
        self.downlink.write(data, now)
        self.flush(now)


def open_raw_pty() -> tuple[int, int]:
    """(master fd, slave fd) of a new pseudo-terminal in raw mode: no echo, no line editing,
    no CR/LF translation — a byte pipe like a UART."""
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave


class PtyEndpoint(_RealTimeEndpoint):
    """A pseudo-terminal: the onboard side opens `slave_path` (``serial:<path>:57600``)."""

    def __init__(self, params: LinkParams | None = None, *, seed: int = 0,
                 clock: Callable[[], float] = time.monotonic, fds: tuple[int, int] | None = None):
        """`fds`: (master, slave) of a pty from open_raw_pty that this process inherited."""
        super().__init__(params, seed, clock)
        self.master_fd, self._slave_fd = open_raw_pty() if fds is None else fds
        os.set_blocking(self.master_fd, False)
        self.slave_path = os.ttyname(self._slave_fd)

    @property
    def spec(self) -> str:
        return f"serial:{self.slave_path}:{self.params.baud}"

    def poll(self, now_s: float | None = None) -> bytes:
        """Read what the onboard side wrote, pass it through the uplink pipe, and return
        the uplink bytes that have arrived at the vehicle by now."""
        now = self._now(now_s)
        while True:
            try:
                data = os.read(self.master_fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:      # EIO: no slave open (cannot happen while we hold it)
                break
            if not data:
                break
            self.uplink.write(data, now)
        return self.uplink.read_chunks(now)

    def flush(self, now_s: float | None = None) -> None:
        """Write the downlink frames that have fully arrived to the pty: a frame at a time,
        not each millisecond's few bytes — the onboard process wakes once per frame instead
        of up to 1000 times a second, and with five vehicles on two cores those wake-ups
        (and this process's writes) were a quarter of the machine."""
        due = self.downlink.read_chunks(self._now(now_s))
        while due:
            try:
                n = os.write(self.master_fd, due)
            except BlockingIOError:
                # nobody reads the slave and the pty buffer is full: bytes are lost, as on a UART
                self.bytes_dropped_no_reader += len(due)
                return
            due = due[n:]

    def fileno(self) -> int:
        return self.master_fd

    def close(self) -> None:
        for fd in (self.master_fd, self._slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass


class UdpEndpoint(_RealTimeEndpoint):
    """The vehicle's UDP end: listens at (host, port); replies go to the last sender."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, params: LinkParams | None = None, *,
                 seed: int = 0, clock: Callable[[], float] = time.monotonic):
        super().__init__(params, seed, clock)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.setblocking(False)
        self.peer = None

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()[:2]

    @property
    def spec(self) -> str:
        host, port = self.address
        return f"udp:{host}:{port}"

    def poll(self, now_s: float | None = None) -> bytes:
        now = self._now(now_s)
        while True:
            try:
                data, addr = self._sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionResetError:
                continue
            self.peer = addr
            self.uplink.write(data, now)
        return self.uplink.read_chunks(now)

    def flush(self, now_s: float | None = None) -> None:
        due = self.downlink.read_chunks(self._now(now_s))      # whole frames, as the pty end
        if not due:
            return
        if self.peer is None:
            self.bytes_dropped_no_reader += len(due)
            return
        try:
            self._sock.sendto(due, self.peer)
        except (BlockingIOError, ConnectionRefusedError):
            self.bytes_dropped_no_reader += len(due)

    def fileno(self) -> int:
        return self._sock.fileno()

    def close(self) -> None:
        self._sock.close()
