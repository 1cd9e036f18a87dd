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
import enum
import math
from typing import Hashable, Mapping

import numpy as np

from onboard.model.quaternion import multiply
from onboard.model.vector import all_finite, norm

_UNIT_Q_TOL = 1e-3     # MAVLink carries float32 quaternions: |‖q‖ − 1| ~ 1e-7; 1e-3 means "not a quaternion"
_PUSH_MARGIN_M = 1e-9  # push just past the sphere so round-off never leaves a set-point at r − 1e-16
# Time constant of the low-pass on the leader's finite-differenced velocity (docs/formation.md
# §2.1): cut-off 1/(2πτ) ≈ 0.8 Hz, well above the formation paths' manoeuvres (the helix turns at
# 0.05 Hz) and well below the 50 Hz sample rate where the difference's noise lives; lag ≈ τ + Δt/2.
ACCEL_FILTER_TAU_S = 0.2
# A planned acceleration (the source's feed-forward, receive_planned_acceleration) is used for this
# long after its arrival: ten 50 Hz periods, so that a few lost messages do not switch the
# feed-forward to the (noisier, lagging) estimate and back.
PLANNED_ACCEL_TIMEOUT_S = 0.2


def propagate_quaternion(q: np.ndarray, omega_body_rad_s: np.ndarray, dt_s: float) -> np.ndarray:
    """q(t + Δt) = q ⊗ exp(½ ω Δt): exact solution of q̇ = ½ q ⊗ [0, ω] (B.10) for constant body ω."""
    w = np.asarray(omega_body_rad_s, float)
    n = norm(w)
    half = 0.5 * n * dt_s
    if n < 1e-12:
        return np.asarray(q, float).copy()
    # dq = [cos ½nΔt, sin(½nΔt) ω/n] on floats, the array form's operations ((sin · ω_i) / n)
    # in its order, so the same numbers: a follower propagates every teammate every tick
    sh = math.sin(half)
    w0, w1, w2 = w.tolist()
    dq = np.array((math.cos(half), sh * w0 / n, sh * w1 / n, sh * w2 / n))
    out = multiply(np.asarray(q, dtype=np.float64), dq)
    return out / norm(out)


def _segment_distance(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from `point` to the segment a–b."""
    ab = b - a
    den = float(np.dot(ab, ab))
    k = 0.0 if den < 1e-18 else min(max(float(np.dot(point - a, ab)) / den, 0.0), 1.0)
    return norm(point - (a + k * ab))


def _clamp_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = norm(v)
    return v * (limit / n) if n > limit else v


class LeaderActivity(enum.Enum):
    """What a vehicle of the team is doing, as its own status says (its HEARTBEAT and
    EXTENDED_SYS_STATE, decoded by the MAVLink layer). A follower never follows a vehicle that
    is not flying into the ground (docs/formation.md §5): the last four are STOPPING."""
    FLYING = "flying"
    TAKING_OFF = "taking off"
    LANDING = "landing"
    LANDED = "landed"
    DISARMED = "disarmed"
    FAILSAFE = "in a failsafe descent"


STOPPING = (LeaderActivity.LANDING, LeaderActivity.LANDED, LeaderActivity.DISARMED, LeaderActivity.FAILSAFE)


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
            if a.shape != (size,) or not all_finite(a):
                return False
        return abs(norm(np.asarray(sample.quaternion, float)) - 1.0) <= _UNIT_Q_TOL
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
                 clock_offset_s: float = 0.0, propagate_attitude: bool = True,
                 accel_filter_tau_s: float = ACCEL_FILTER_TAU_S):
        for name, v in (("timeout_s", timeout_s), ("max_age_s", max_age_s), ("max_accel_m_s2", max_accel_m_s2)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(accel_filter_tau_s) and accel_filter_tau_s >= 0.0):
            raise ValueError(f"accel_filter_tau_s must be finite and >= 0, got {accel_filter_tau_s!r}")
        self.accel_filter_tau_s = float(accel_filter_tau_s)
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
        self._accel_filtered: np.ndarray | None = None   # low-pass state (None: not started)
        self._planned: tuple[np.ndarray, float] | None = None   # (source's planned acceleration, t_rx)
        self.planned_accepted = 0
        self.planned_rejected = 0
        self._was_timed_out = False
        self._estimate_cache = None       # (inputs, settings, estimate) of the last estimate()
        self.activity: LeaderActivity | None = None   # the source's own status; None: never heard
        self.activity_t_rx_s: float | None = None
        # said it flies (or takes off) at least once: only then is a landing a landing — a team
        # of a scenario run starts airborne while the leader's status still says "on the ground"
        self.seen_flying = False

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
        # dataclasses.replace(sample, ...) written out: it costs more than the rest of a receive
        clean = LeaderState(
            t_source_s=t_src,
            position_m=np.array(sample.position_m, float),
            velocity_m_s=np.array(sample.velocity_m_s, float),
            acceleration_m_s2=None if sample.acceleration_m_s2 is None else np.array(sample.acceleration_m_s2, float),
            quaternion=q / norm(q),
            angular_velocity_rad_s=np.array(sample.angular_velocity_rad_s, float),
            source_id=sample.source_id, jerk_m_s3=sample.jerk_m_s3,
            angular_acceleration_rad_s2=sample.angular_acceleration_rad_s2)
        if clean.acceleration_m_s2 is not None:
            accel = clean.acceleration_m_s2            # the source's own: used as it is
            self._accel_filtered = None
        elif self._newest is not None and t_src - self._newest.t_source_s <= self.timeout_s:
            dt = t_src - self._newest.t_source_s
            # finite difference of the last two accepted velocities, clamped first so that one
            # bad velocity sample cannot dominate the filter ...
            raw = _clamp_norm((clean.velocity_m_s - self._newest.velocity_m_s) / dt, self.max_accel_m_s2)
            # ... then a first-order low-pass, exact for any sample interval (losses):
            # a_f ← a_f + (1 − e^(−Δt/τ)) (a_raw − a_f). A raw difference of 50 Hz velocities
            # multiplies the estimator's velocity noise by √2/Δt ≈ 70; fed forward it excited the
            # follower's attitude loop (−30 % inertia diverged) and was re-differenced along a
            # chain. τ = 0 is the raw difference. The first difference after a start or a gap
            # initialises the filter (a constant acceleration is then exact at once).
            if self._accel_filtered is None or self.accel_filter_tau_s == 0.0:
                self._accel_filtered = raw
            else:
                alpha = 1.0 - math.exp(-dt / self.accel_filter_tau_s)
                self._accel_filtered = self._accel_filtered + alpha * (raw - self._accel_filtered)
            accel = self._accel_filtered
        else:
            # the first sample, or across a timeout gap: a difference would average over a
            # manoeuvre the follower never saw, so use 0 and restart the filter
            accel = np.zeros(3)
            self._accel_filtered = None
        # a violent manoeuvre must not fling the set-point: the Hummingbird cannot follow more
        # than a few m/s² anyway.
        self._accel = _clamp_norm(accel, self.max_accel_m_s2)
        if self._was_timed_out:
            self.rejoins += 1
        self._was_timed_out = False
        self._newest = clean
        self.accepted += 1
        return True

    def receive_activity(self, activity: LeaderActivity, t_rx_s: float) -> bool:
        """The source's own status (what it says it is doing), arriving at t_rx_s. Kept until
        the next one: a status is a state, not a sample, and a leader that said it landed has
        landed until it says otherwise. Not a LeaderActivity: refused (False)."""
        if not isinstance(activity, LeaderActivity) or not math.isfinite(t_rx_s):
            return False
        self.activity, self.activity_t_rx_s = activity, float(t_rx_s)
        if activity in (LeaderActivity.FLYING, LeaderActivity.TAKING_OFF):
            self.seen_flying = True
        return True

    def receive_planned_acceleration(self, acceleration_m_s2, t_rx_s: float) -> bool:
        """The source's own planned (feed-forward) acceleration, world frame, arriving at t_rx_s.

        A vehicle that flies a reference knows the acceleration it means to have exactly and
        without noise (docs/formation.md §2.1); while one arrived within
        ``PLANNED_ACCEL_TIMEOUT_S`` it replaces the differenced estimate in ``estimate``.
        Not finite or wrong shape: refused (False)."""
        try:
            a = np.array(acceleration_m_s2, float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != (3,) or not all_finite(a) or not math.isfinite(t_rx_s):
            self.planned_rejected += 1
            return False
        self._planned = (_clamp_norm(a, self.max_accel_m_s2), float(t_rx_s))
        self.planned_accepted += 1
        return True

    def acceleration_m_s2(self, t_s: float) -> np.ndarray:
        """The acceleration ``estimate`` uses at t_s: the source's planned one while it is fresh
        (received at most PLANNED_ACCEL_TIMEOUT_S ago), else the filtered difference."""
        if self._planned is not None and 0.0 <= t_s - self._planned[1] <= PLANNED_ACCEL_TIMEOUT_S:
            return self._planned[0].copy()
        return self._accel.copy()

    def using_planned_acceleration(self, t_s: float) -> bool:
        return self._planned is not None and 0.0 <= t_s - self._planned[1] <= PLANNED_ACCEL_TIMEOUT_S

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
        # A follower asks for the same instant more than once per tick (the separation guard's
        # view of every vehicle, then its leader's for the set-point): the second time gets
        # the same, read-only, object, as long as nothing it depends on has changed.
        inputs = (s, self._planned, self._accel)          # replaced, never changed in place
        settings = (t_s, self.timeout_s, self.clock_offset_s, self.propagate_attitude)
        c = self._estimate_cache
        if c is not None and c[1] == settings and all(x is y for x, y in zip(c[0], inputs)):
            return c[2]
        dt = min(max(t_s - self._rx_time(s.t_source_s), 0.0), self.timeout_s)
        a = self.acceleration_m_s2(t_s)          # a copy
        q = propagate_quaternion(s.quaternion, s.angular_velocity_rad_s, dt) if self.propagate_attitude \
            else s.quaternion.copy()
        # p + vΔt + ½aΔt², v + aΔt on floats: the array form's operations in its order
        p0, p1, p2 = s.position_m.tolist()
        v0, v1, v2 = s.velocity_m_s.tolist()
        a0, a1, a2 = a.tolist()
        out = LeaderState(
            t_source_s=s.t_source_s + dt,
            position_m=np.array((p0 + v0 * dt + 0.5 * a0 * dt * dt, p1 + v1 * dt + 0.5 * a1 * dt * dt,
                                 p2 + v2 * dt + 0.5 * a2 * dt * dt)),
            velocity_m_s=np.array((v0 + a0 * dt, v1 + a1 * dt, v2 + a2 * dt)),
            acceleration_m_s2=a,
            quaternion=q,
            angular_velocity_rad_s=s.angular_velocity_rad_s.copy(),
            source_id=s.source_id)
        for v in (out.position_m, out.velocity_m_s, a, q, out.angular_velocity_rad_s):
            v.flags.writeable = False
        self._estimate_cache = (inputs, settings, out)
        return out


class SeparationGuard:
    """Keeps a set-point clear of every other vehicle: at least ``min_separation_m``, plus a margin.

    Whatever guidance asks for, the set-point is pushed radially out of each other
    vehicle's keep-out sphere (centre: that vehicle's current position), repeatedly over all
    of them since one push can land in a neighbour's sphere. A set-point exactly on another
    vehicle is pushed back toward the own vehicle along the line own → other (so the own
    vehicle stops short instead of flying through the other), or straight up when own and
    other coincide. If the pushes do not settle (a set-point wedged between tightly packed
    vehicles) the set-point is lifted above the highest other vehicle by its sphere's radius,
    which is clear of every sphere by construction.

    The sphere's radius for the *set-point* is r + ``margin_m`` + v_c²/(2 ``brake_accel_m_s2``)
    (docs/formation.md §3.1): the vehicle is never exactly on its set-point, so keeping only the
    set-point at r lets tracking errors eat into r (a chain under pushes came to 0.67 m of
    0.8). ``margin_m`` is the allowance for tracking error; v_c is the speed at which the own
    vehicle closes on the other (given both velocities; 0 when opening or not given), and the
    second term the distance it needs to stop from it. Both default to 0 (the plain guard).
    """

    def __init__(self, min_separation_m: float = 0.8, max_iterations: int = 50, margin_m: float = 0.0,
                 brake_accel_m_s2: float = math.inf, max_brake_distance_m: float = 1.0):
        if not (math.isfinite(min_separation_m) and min_separation_m > 0.0):
            raise ValueError(f"min_separation_m must be finite and > 0, got {min_separation_m!r}")
        if not (math.isfinite(margin_m) and margin_m >= 0.0):
            raise ValueError(f"margin_m must be finite and >= 0, got {margin_m!r}")
        if not (brake_accel_m_s2 > 0.0):
            raise ValueError(f"brake_accel_m_s2 must be > 0 (inf: no braking term), got {brake_accel_m_s2!r}")
        if not (math.isfinite(max_brake_distance_m) and max_brake_distance_m >= 0.0):
            raise ValueError(f"max_brake_distance_m must be finite and >= 0, got {max_brake_distance_m!r}")
        self.min_separation_m = float(min_separation_m)
        self.max_iterations = int(max_iterations)
        self.margin_m = float(margin_m)
        self.brake_accel_m_s2 = float(brake_accel_m_s2)
        self.max_brake_distance_m = float(max_brake_distance_m)

    def radius_m(self, own_position_m, other_position_m, own_velocity_m_s=None, other_velocity_m_s=None) -> float:
        """Keep-out radius for the set-point around one other vehicle: r + margin + braking distance.

        v_c = −(v_own − v_other)·n̂, n̂ the unit vector other → own (> 0: closing); the braking
        distance v_c²/(2 a_b) is capped at ``max_brake_distance_m`` so that one bad velocity
        sample cannot push the set-point far away.
        """
        r = self.min_separation_m + self.margin_m
        if own_velocity_m_s is None or other_velocity_m_s is None or not math.isfinite(self.brake_accel_m_s2):
            return r
        rel = np.asarray(own_position_m, float) - np.asarray(other_position_m, float)
        n = norm(rel)
        if n < 1e-9:
            return r
        closing = -float(np.dot(np.asarray(own_velocity_m_s, float) - np.asarray(other_velocity_m_s, float), rel)) / n
        if closing <= 0.0:
            return r
        return r + min(closing * closing / (2.0 * self.brake_accel_m_s2), self.max_brake_distance_m)

    @staticmethod
    def _clear(s: np.ndarray, others: list[np.ndarray], radii: list[float]) -> bool:
        return all(norm(s - o) >= r for o, r in zip(others, radii))

    def apply(self, own_position_m, setpoint_m, others: Mapping[Hashable, np.ndarray],
              own_velocity_m_s=None, others_velocity_m_s: Mapping[Hashable, np.ndarray] | None = None
              ) -> tuple[np.ndarray, bool]:
        """Return (safe set-point, limited) where limited says the set-point was changed.

        Without velocities (or with the default brake_accel_m_s2 = inf) the radius is
        r + margin_m for every vehicle."""
        own = np.asarray(own_position_m, float)
        s = np.array(setpoint_m, float)
        keys = list(others.keys())
        pos = [np.asarray(others[k], float) for k in keys]
        vel = others_velocity_m_s or {}
        radii = [self.radius_m(own, p, own_velocity_m_s, vel.get(k)) for k, p in zip(keys, pos)]
        limited = False
        # The own vehicle already inside a sphere, its set-point beyond the other vehicle (the
        # straight way there passes through the sphere: a set-point that swung round, a
        # swap of places): a clear set-point alone would lead it past the other. Stop it on its
        # own side instead, on the sphere, until the way is clear (the closing speed has made
        # the sphere larger, so this starts while there is room to brake).
        for o, r in zip(pos, radii):
            away = own - o
            n_away = norm(away)
            # ... only when the way leads further in than the vehicle already is (leaving is free)
            if 1e-9 < n_away < r and _segment_distance(o, own, s) < n_away - 1e-9:
                s = o + (r + _PUSH_MARGIN_M) * away / n_away
                limited = True
        for _ in range(self.max_iterations):
            if self._clear(s, pos, radii):
                return s, limited
            for o, r in zip(pos, radii):
                d = s - o
                n = norm(d)
                if n >= r:
                    continue
                if n > 1e-9:
                    direction = d / n
                else:
                    back = own - o
                    nb = norm(back)
                    direction = back / nb if nb > 1e-9 else np.array([0.0, 0.0, 1.0])
                s = o + (r + _PUSH_MARGIN_M) * direction
                limited = True
        if not self._clear(s, pos, radii):
            s[2] = max(o[2] + r for o, r in zip(pos, radii)) + _PUSH_MARGIN_M
            limited = True
        return s, limited

    def avoidance_weight(self, own_position_m, own_velocity_m_s, other_position_m, other_velocity_m_s,
                         previous_weight: float = 0.0, ramp_m: float = 0.2, hysteresis_m: float = 0.1) -> float:
        """How much the avoidance on the actual state (docs/formation.md §3.2) acts against one
        other vehicle, 0..1, given the weight of the previous step.

        With n the distance and R = ``radius_m`` (r + margin + the braking distance of the
        closing speed), the vehicle can no longer stop outside r + margin once n < R: the weight
        rises over the first ``ramp_m`` inside R, w_on = clip((R − n)/ramp, 0, 1) — a continuous
        function of the state, so the term fades in instead of switching on. Once acting, it
        is held until the vehicle is ``hysteresis_m`` further out, w_hold = clip((R + h − n)/ramp,
        0, 1): w = max(w_on, min(w_prev, w_hold)). Without the band, braking shrinks v_c, hence R,
        hence the weight, and the vehicle closes again — the on/off chatter that threw the iLQR
        follower off (§3.2). Coincident vehicles (no direction): 0, the set-point guard lifts."""
        own = np.asarray(own_position_m, float)
        n = norm(own - np.asarray(other_position_m, float))
        if n < 1e-9:
            return 0.0
        radius = self.radius_m(own, other_position_m, own_velocity_m_s, other_velocity_m_s)
        ramp = max(float(ramp_m), 1e-9)
        w_on = min(max((radius - n) / ramp, 0.0), 1.0)
        w_hold = min(max((radius + float(hysteresis_m) - n) / ramp, 0.0), 1.0)
        return max(w_on, min(float(previous_weight), w_hold))

    def avoidance_terms(self, own_position_m, own_velocity_m_s, other_position_m, other_velocity_m_s,
                        weight: float, max_accel_m_s2: float = 5.0) -> tuple[np.ndarray, np.ndarray, float]:
        """(acceleration_m_s2, n̂, v_other·n̂) of the avoidance against one other vehicle at `weight`.

        n̂ is the unit vector other → own and v_c = −(v_own − v_other)·n̂ the closing speed. The
        acceleration is w · min(v_c²/(2 (n − r)), a_max) along n̂: the constant deceleration that
        ends the closing exactly at r (n − r floored at 5 cm: inside r, as hard as allowed),
        bounded by what the vehicle can fly. Opening or sideways (v_c ≤ 0): no acceleration —
        leaving is free. The caller also keeps the reference velocity from closing faster than
        the other vehicle moves along n̂ (it returns v_other·n̂ for that). An acceleration, not a
        moved set-point, because a receding-horizon law flies a feed-forward at once while a
        position error builds only as the vehicle goes on."""
        own = np.asarray(own_position_m, float)
        rel = own - np.asarray(other_position_m, float)
        n = norm(rel)
        if n < 1e-9 or weight <= 0.0:
            return np.zeros(3), np.zeros(3), 0.0
        u = rel / n
        v_o = np.asarray(other_velocity_m_s, float)
        closing_m_s = -float(np.dot(np.asarray(own_velocity_m_s, float) - v_o, u))
        accel = np.zeros(3)
        if closing_m_s > 0.0:
            room_m = max(n - self.min_separation_m, 0.05)
            accel = float(weight) * min(closing_m_s * closing_m_s / (2.0 * room_m), float(max_accel_m_s2)) * u
        return accel, u, float(np.dot(v_o, u))
