"""The leader's state as the follower knows it: time-stamped, aged, extrapolated (DESIGN.md §6).

The thesis (4.2.1) assumes the follower *knows* the leader's pose, velocity and
acceleration. In Tandem the leader state travels over a link (MAVLink between onboard
processes, possibly relayed by the GCS as in the thesis' experiments, 4.8), so it arrives
late, at a finite rate and sometimes not at all. This module is the follower side:

* ``LeaderState``    one sample, stamped AT THE SOURCE (``t_source_s``, the leader's clock).
* ``LeaderTracker``  accepts/rejects samples, extrapolates the newest one to the
  follower's time, ages it and declares a timeout (the follower then falls back to hold).
* ``SeparationGuard`` keeps any set-point out of every other vehicle's keep-out sphere.

Clocks: ``clock_offset_s`` maps source time into receiver time (receiver = source +
offset). SITL processes on one host share the host clock, so the offset is 0. A real team
must estimate it, e.g. MAVLink TIMESYNC (round-trip, offset = midpoint estimate) or NTP/PTP
on the companion computers; with an offset error ε every age is off by ε and the
extrapolated position by ≈ v·ε.

Pure code: no I/O, no clock — every time is passed in.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Hashable, Mapping

import numpy as np

from onboard.model.quaternion import multiply

_UNIT_Q_TOL = 1e-3     # MAVLink carries float32 quaternions: |‖q‖ − 1| ~ 1e-7; 1e-3 means "not a quaternion"
_PUSH_MARGIN_M = 1e-9  # push just past the sphere so round-off never leaves a set-point at r − 1e-16


def propagate_quaternion(q: np.ndarray, omega_body_rad_s: np.ndarray, dt_s: float) -> np.ndarray:
    """q(t + Δt) = q ⊗ exp(½ ω Δt): exact solution of q̇ = ½ q ⊗ [0, ω] (B.10) for constant body ω."""
    w = np.asarray(omega_body_rad_s, float)
    n = float(np.linalg.norm(w))
    half = 0.5 * n * dt_s
    if n < 1e-12:
        return np.asarray(q, float).copy()
    dq = np.concatenate(([math.cos(half)], math.sin(half) * w / n))
    out = multiply(np.asarray(q, dtype=np.float64), dq)
    return out / np.linalg.norm(out)


def _clamp_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


@dataclasses.dataclass
class LeaderState:
    """One leader sample. Vectors in the world frame except ω (body), q body→world (B.12).

    ``acceleration_m_s2`` may be None: the tracker then estimates it from successive
    velocities. ``jerk_m_s3`` and ``angular_acceleration_rad_s2`` are optional extras the
    formation feed-forward uses when present (treated as 0 otherwise).
    """
    t_source_s: float                       # stamped at the source, in the source's clock
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    acceleration_m_s2: np.ndarray | None = None
    quaternion: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    angular_velocity_rad_s: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    source_id: Hashable = None
    jerk_m_s3: np.ndarray | None = None
    angular_acceleration_rad_s2: np.ndarray | None = None


def _valid(sample: LeaderState) -> bool:
    try:
        if not math.isfinite(float(sample.t_source_s)):
            return False
        for name, size in (("position_m", 3), ("velocity_m_s", 3), ("quaternion", 4),
                           ("angular_velocity_rad_s", 3), ("acceleration_m_s2", 3),
                           ("jerk_m_s3", 3), ("angular_acceleration_rad_s2", 3)):
            v = getattr(sample, name)
            if v is None and name in ("acceleration_m_s2", "jerk_m_s3", "angular_acceleration_rad_s2"):
                continue
            a = np.asarray(v, float)
            if a.shape != (size,) or not np.all(np.isfinite(a)):
                return False
        return abs(float(np.linalg.norm(np.asarray(sample.quaternion, float))) - 1.0) <= _UNIT_Q_TOL
    except (TypeError, ValueError):
        return False


class LeaderTracker:
    """Follower-side view of one leader.

    ``receive(sample, t_rx_s)`` accepts a sample unless it is invalid (non-finite, wrong
    shape, non-unit quaternion), out of order (t_source ≤ newest accepted) or stale (older
    than ``max_age_s`` on arrival, in the receiver's clock). ``estimate(t_s)`` extrapolates
    the newest sample; ``timed_out(t_s)`` says when it is too old to follow.
    """

    def __init__(self, timeout_s: float = 1.0, max_age_s: float = 0.5, max_accel_m_s2: float = 5.0,
                 clock_offset_s: float = 0.0, propagate_attitude: bool = True):
        for name, v in (("timeout_s", timeout_s), ("max_age_s", max_age_s), ("max_accel_m_s2", max_accel_m_s2)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not math.isfinite(clock_offset_s):
            raise ValueError(f"clock_offset_s must be finite, got {clock_offset_s!r}")
        self.timeout_s = float(timeout_s)
        self.max_age_s = float(max_age_s)
        self.max_accel_m_s2 = float(max_accel_m_s2)
        self.clock_offset_s = float(clock_offset_s)
        self.propagate_attitude = bool(propagate_attitude)
        self.accepted = 0
        self.rejected_stale = 0
        self.rejected_out_of_order = 0
        self.rejected_invalid = 0
        self.timeouts = 0          # transitions fresh → timed out
        self.rejoins = 0           # transitions timed out → fresh (a sample came back)
        self._newest: LeaderState | None = None
        self._accel: np.ndarray = np.zeros(3)   # clamped acceleration used for the newest sample
        self._was_timed_out = False

    # -- bookkeeping -----------------------------------------------------------------
    def _rx_time(self, t_source_s: float) -> float:
        return t_source_s + self.clock_offset_s

    def _update(self, t_s: float) -> bool:
        """Timed-out state at t_s; counts a transition into it (time only ever passes in)."""
        if self._newest is None:
            return True
        out = (t_s - self._rx_time(self._newest.t_source_s)) > self.timeout_s   # strictly: not AT the timeout
        if out and not self._was_timed_out:
            self.timeouts += 1
        self._was_timed_out = out
        return out

    # -- API -------------------------------------------------------------------------
    @property
    def newest(self) -> LeaderState | None:
        return self._newest

    def receive(self, sample: LeaderState, t_rx_s: float) -> bool:
        """Accept or reject one sample arriving at receiver time t_rx_s."""
        self._update(t_rx_s)     # a gap longer than the timeout counts even if nobody asked meanwhile
        if not _valid(sample):
            self.rejected_invalid += 1
            return False
        t_src = float(sample.t_source_s)
        if self._newest is not None and t_src <= self._newest.t_source_s:
            self.rejected_out_of_order += 1
            return False
        if t_rx_s - self._rx_time(t_src) > self.max_age_s:
            self.rejected_stale += 1
            return False
        q = np.asarray(sample.quaternion, float)
        clean = dataclasses.replace(
            sample, t_source_s=t_src,
            position_m=np.array(sample.position_m, float),
            velocity_m_s=np.array(sample.velocity_m_s, float),
            acceleration_m_s2=None if sample.acceleration_m_s2 is None else np.array(sample.acceleration_m_s2, float),
            quaternion=q / np.linalg.norm(q),
            angular_velocity_rad_s=np.array(sample.angular_velocity_rad_s, float))
        if clean.acceleration_m_s2 is not None:
            accel = clean.acceleration_m_s2
        elif self._newest is not None and t_src - self._newest.t_source_s <= self.timeout_s:
            # finite difference of the last two accepted velocities; across a timeout gap it
            # would average over a manoeuvre the follower never saw, so use 0 there.
            accel = (clean.velocity_m_s - self._newest.velocity_m_s) / (t_src - self._newest.t_source_s)
        else:
            accel = np.zeros(3)
        # a single bad velocity sample (or a violent manoeuvre) must not fling the set-point:
        # the Hummingbird cannot follow more than a few m/s² anyway.
        self._accel = _clamp_norm(accel, self.max_accel_m_s2)
        if self._was_timed_out:
            self.rejoins += 1
        self._was_timed_out = False
        self._newest = clean
        self.accepted += 1
        return True

    def age_s(self, t_s: float) -> float:
        """Receiver time since the newest accepted sample was taken (inf before any)."""
        if self._newest is None:
            return math.inf
        return t_s - self._rx_time(self._newest.t_source_s)

    def timed_out(self, t_s: float) -> bool:
        """True once age > timeout_s (and before any sample); a new sample clears it (rejoin)."""
        return self._update(t_s)

    def estimate(self, t_s: float) -> LeaderState | None:
        """The newest sample extrapolated to receiver time t_s, or None before any sample.

        p + vΔt + ½aΔt², v + aΔt with ‖a‖ ≤ max_accel_m_s2, q propagated with the body
        rates (held if ``propagate_attitude`` is False), ω held. Δt is clamped to
        [0, timeout_s]: past the timeout the follower should hold anyway, and a quadratic
        must not run away; a sample stamped after t_s (clock offset error) is used as is.
        The result is stamped with the instant it describes, in the source clock.
        """
        self._update(t_s)
        s = self._newest
        if s is None:
            return None
        dt = min(max(t_s - self._rx_time(s.t_source_s), 0.0), self.timeout_s)
        a = self._accel
        q = propagate_quaternion(s.quaternion, s.angular_velocity_rad_s, dt) if self.propagate_attitude \
            else s.quaternion.copy()
        return LeaderState(
            t_source_s=s.t_source_s + dt,
            position_m=s.position_m + s.velocity_m_s * dt + 0.5 * a * dt * dt,
            velocity_m_s=s.velocity_m_s + a * dt,
            acceleration_m_s2=a.copy(),
            quaternion=q,
            angular_velocity_rad_s=s.angular_velocity_rad_s.copy(),
            source_id=s.source_id)


class SeparationGuard:
    """Keeps a set-point at least ``min_separation_m`` from every other vehicle.

    Whatever guidance asks for, the set-point is pushed radially out of each other
    vehicle's keep-out sphere (centre: that vehicle's current position), repeatedly over all
    of them since one push can land in a neighbour's sphere. A set-point exactly on another
    vehicle is pushed back toward the own vehicle along the line own → other (so the own
    vehicle stops short instead of flying through the other), or straight up when own and
    other coincide. If the pushes do not settle (a set-point wedged between tightly packed
    vehicles) the set-point is lifted to min_separation_m above the highest other vehicle,
    which is clear of every sphere by construction.
    """

    def __init__(self, min_separation_m: float = 0.8, max_iterations: int = 50):
        if not (math.isfinite(min_separation_m) and min_separation_m > 0.0):
            raise ValueError(f"min_separation_m must be finite and > 0, got {min_separation_m!r}")
        self.min_separation_m = float(min_separation_m)
        self.max_iterations = int(max_iterations)

    def _clear(self, s: np.ndarray, others: list[np.ndarray]) -> bool:
        return all(np.linalg.norm(s - o) >= self.min_separation_m for o in others)

    def apply(self, own_position_m, setpoint_m, others: Mapping[Hashable, np.ndarray]) -> tuple[np.ndarray, bool]:
        """Return (safe set-point, limited) where limited says the set-point was changed."""
        own = np.asarray(own_position_m, float)
        s = np.array(setpoint_m, float)
        pos = [np.asarray(p, float) for p in others.values()]
        r = self.min_separation_m
        push = r + _PUSH_MARGIN_M
        limited = False
        for _ in range(self.max_iterations):
            if self._clear(s, pos):
                return s, limited
            for o in pos:
                d = s - o
                n = float(np.linalg.norm(d))
                if n >= r:
                    continue
                if n > 1e-9:
                    direction = d / n
                else:
                    back = own - o
                    nb = float(np.linalg.norm(back))
                    direction = back / nb if nb > 1e-9 else np.array([0.0, 0.0, 1.0])
                s = o + push * direction
                limited = True
        if not self._clear(s, pos):
            s[2] = max(o[2] for o in pos) + push
            limited = True
        return s, limited

    @staticmethod
    def min_distance(positions: Mapping[Hashable, np.ndarray]) -> float:
        """Smallest pairwise distance between the vehicles (inf for fewer than two)."""
        pts = [np.asarray(p, float) for p in positions.values()]
        best = math.inf
        for i in range(len(pts)):
            for j in range(i + 1, len(pts)):
                best = min(best, float(np.linalg.norm(pts[i] - pts[j])))
        return best
