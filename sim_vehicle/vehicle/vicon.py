"""Emulated Vicon Tracker: the UDP object stream of the vehicle's truth pose.

Frames are captured at k / rate_hz (k = 0, 1, 2, ...) from the truth state the runner
passes, with Gaussian position noise (per axis, m) and rotation noise (a random rotation
vector, per axis, rad, applied in the body frame), then delivered `latency_s` later. A
frame is dropped with probability `dropout` (i.i.d.; the frame number still advances, so
a receiver sees the gap). Encoding is onboard/links/vicon.py — the codec the onboard
reader uses.
"""

from __future__ import annotations

import collections
import math
import socket

import numba
import numpy as np

from onboard.links import vicon as vc
from onboard.model import quaternion as quat

MAX_RATE_HZ = 100.0   # Vicon Tracker 3.10 streams objects at up to 100 Hz
NOISE_FRAMES_PER_DRAW = 64  # frames of noise per generator call (the stream is the same for any)


class ViconEmulator:
    def __init__(self, rate_hz: float = 50.0, *, position_noise_m: float = 0.0,
                 rotation_noise_rad: float = 0.0, latency_s: float = 0.0, dropout: float = 0.0,
                 outage_s: tuple[float, float] | None = None,
                 seed: int = 0, object_name: str = "hummingbird", pad_to: int | None = vc.DEFAULT_PAD_TO,
                 first_frame_number: int = 1):
        if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= MAX_RATE_HZ):
            raise ValueError(f"rate_hz must be in (0, {MAX_RATE_HZ:g}] (got {rate_hz})")
        for name, v in (("position_noise_m", position_noise_m), ("rotation_noise_rad", rotation_noise_rad),
                        ("latency_s", latency_s)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0 (got {v})")
        if not 0.0 <= dropout <= 1.0:
            raise ValueError(f"dropout must be a probability in [0, 1] (got {dropout})")
        vc._encode_name(object_name)          # refuse a bad name now, not at the first frame
        self.rate_hz = float(rate_hz)
        self.position_noise_m = position_noise_m
        self.rotation_noise_rad = rotation_noise_rad
        self.latency_s = latency_s
        self.dropout = dropout
        # A window [start, end) of plant time in which no frame gets through (the tracking
        # PC stops, the object leaves the volume): what the onboard mocap failsafe is for.
        self.outage_s = outage_s
        self.object_name = object_name
        self.pad_to = pad_to
        self._rng = np.random.default_rng(seed)
        self._noise = np.empty((0, 6))     # frames of noise drawn ahead (_measure)
        self._noise_next = 0
        self._next_k = 0
        self._next_capture_s = 0.0          # capture_time_s(_next_k)
        self._first_frame = first_frame_number
        self._queue: collections.deque[tuple[float, bytes]] = collections.deque()
        # next_event_s's answer, kept by sample (the only one that changes it): a runner asks
        # after every sample
        self.next_s = 0.0
        self.frames_captured = 0
        self.frames_dropped = 0

    def capture_time_s(self, k: int) -> float:
        return k / self.rate_hz

    def next_event_s(self) -> float:
        """The next capture or delivery time."""
        return self.next_s

    def measure(self, truth_x) -> tuple[np.ndarray, np.ndarray]:
        """(position_m, quaternion) as the cameras see them: truth plus noise."""
        p0, p1, p2, q = self._measure(truth_x)
        return np.array((p0, p1, p2)), q

    def _measure(self, truth_x) -> tuple[float, float, float, np.ndarray]:
        # A frame's noise (position, then rotation when there is rotation noise) is a row of
        # frames drawn in one generator call: standard_normal's stream is the same however it
        # is split into calls. With dropout a frame's draw and the dropout's alternate, so then
        # each frame draws its own.
        j = self._noise_next
        if j == len(self._noise):
            self._noise = self._rng.standard_normal((1 if self.dropout > 0.0 else NOISE_FRAMES_PER_DRAW,
                                                     6 if self.rotation_noise_rad > 0.0 else 3))
            j = 0
        self._noise_next = j + 1
        return _measure_kernel(np.asarray(truth_x, dtype=float), self._noise, j, self.position_noise_m,
                               self.rotation_noise_rad)

    def sample(self, t_s: float, truth_x) -> list[tuple[float, bytes]]:
        """Capture every frame due by t_s (with `truth_x` as the pose) and return the
        datagrams whose delivery time is ≤ t_s, as (deliver_t_s, bytes)."""
        t_due = t_s + 1e-9
        queue = self._queue
        t_capture = self._next_capture_s
        if t_capture <= t_due:
            self._capture(t_due, truth_x)
            t_capture = self._next_capture_s
        out = []
        while queue and queue[0][0] <= t_due:
            out.append(queue.popleft())
        self.next_s = queue[0][0] if queue and queue[0][0] < t_capture else t_capture
        return out

    def _capture(self, t_due: float, truth_x) -> None:
        """Capture every frame due by t_due into the delivery queue."""
        while self._next_capture_s <= t_due:
            k = self._next_k
            t_capture = self._next_capture_s          # capture_time_s(k)
            self._next_k += 1
            self._next_capture_s = self.capture_time_s(self._next_k)
            self.frames_captured += 1
            if self.dropout > 0.0 and self._rng.random() < self.dropout:
                self.frames_dropped += 1
                continue
            if self.outage_s is not None and self.outage_s[0] <= t_capture < self.outage_s[1]:
                self.frames_dropped += 1
                continue
            p0, p1, p2, q = self._measure(truth_x)
            datagram = vc.encode_pose((self._first_frame + k) & 0xFFFFFFFF, self.object_name, (p0, p1, p2), q,
                                      self.pad_to)
            self._queue.append((t_capture + self.latency_s, datagram))


@numba.njit(cache=True)
def _measure_kernel(x, noise, j, position_noise_m, rotation_noise_rad):
    """One frame's (p0, p1, p2, unit quaternion) from the truth state x and its noise n = noise[j]:
    p = x + σ n, dq of the rotation vector ρ n[3:6] (body frame), q ⊗ dq / |q ⊗ dq|, with the
    operations of the array form in its order. Its two norms are sqrt(v·v) summed term by term
    from 0.0 without FMA: what np.linalg.norm's OpenBLAS ddot gave for vectors this short on the
    machine the figures were flown on, so they stayed the same; unlike a BLAS call, the same on
    every machine (tests/unit/test_vicon.py holds the kernel to that sum)."""
    n = noise[j]
    s = position_noise_m
    p0, p1, p2 = x[0] + s * n[0], x[1] + s * n[1], x[2] + s * n[2]
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    if rotation_noise_rad > 0.0:
        r0, r1, r2 = rotation_noise_rad * n[3], rotation_noise_rad * n[4], rotation_noise_rad * n[5]
        a = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if a > 0.0:
            sa = math.sin(a / 2)
            q0, q1, q2, q3 = quat.multiply_scalars(q0, q1, q2, q3, math.cos(a / 2), sa * r0 / a, sa * r1 / a,
                                                    sa * r2 / a)
    norm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    q = np.empty(4)
    q[0], q[1], q[2], q[3] = q0 / norm, q1 / norm, q2 / norm, q3 / norm
    return p0, p1, p2, q


class ViconUdpSender:
    """Sends datagrams to the onboard Vicon reader (default 127.0.0.1:51001)."""

    def __init__(self, host: str = "127.0.0.1", port: int = vc.DEFAULT_PORT):
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.address = (host, port)
        self.sent = 0
        self.failed = 0

    def send(self, datagram: bytes) -> None:
        try:
            self._sock.sendto(datagram, self.address)
            self.sent += 1
        except (BlockingIOError, ConnectionRefusedError):
            self.failed += 1          # nobody listening / buffer full: the datagram is lost

    def source_address(self) -> tuple[str, int]:
        """The address the reader sees these datagrams come from. Connecting the socket to the
        reader lets the kernel choose it now (an unbound UDP socket has none before its first
        send); sending to the connected address works as before."""
        self._sock.connect(self.address)
        return tuple(self._sock.getsockname()[:2])

    def close(self) -> None:
        self._sock.close()
