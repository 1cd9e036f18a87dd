"""Analytic reference paths: the thesis' simulation paths and experiment trajectories.

Every path follows the ``Path`` protocol: ``name``, ``duration_s``, the initial conditions
the thesis states (``initial_position_m``, ``initial_quaternion``) and
``reference(t_s) -> Reference`` with position, velocity, acceleration, jerk, yaw and yaw
rate, all analytic (no finite differences), so the path law can feed forward z̈_d and
derive ω_d from the jerk. ``make_path(name)`` builds one from the registry ``PATHS``.

Paths (docs/paths.md has the details):

* ``path1``          Section 3.3.2, first path (a rising circle).
* ``path2-printed``  Section 3.3.2, second path exactly as printed — it jumps 2 m in x
  and z at t = 10 s and its y = 0.1 tan(πt/20) diverges at t = 10 s and t = 30 s
  (docs/errata.md E4). Flagged; near the singularities y is clipped with a
  ``PathSingularityWarning`` (``strict=True`` raises ``PathSingularityError`` instead).
* ``path2``          Tandem's repaired second path, used for comparisons.
* ``euler-path1``, ``euler-path2``  Section 3.5.2, the two circles of the Euler-angle
  chapter (also flown by IBS-Euler, 5.3.2, and iLQR/LQR, 6.5.2).
* ``attitude``       hold an attitude (for hinf-quat-attitude).
* ``exp-hover``, ``exp-square``, ``exp-circle``, ``exp-spiral``: the flights of Section
  3.6.2, built from rest-to-rest segments whose speed profile has C² velocity ramps, so
  position, velocity, acceleration and jerk are continuous everywhere; each takes off
  from and lands on the floor (z = 0) at rest.

Times before 0 evaluate at 0; after ``duration_s`` formula paths keep following their
formula and segment trajectories hold their final point (they end at rest).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import warnings
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from onboard.control.types import Reference
from onboard.model.quaternion import from_euler

_Q_MINUS_IDENTITY = np.array([-1.0, 0.0, 0.0, 0.0])   # Q(0) of Section 3.3.2 (= identity attitude)
_Q_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


class PathSingularityWarning(UserWarning):
    """A printed path was evaluated where it is singular; the value returned is clipped."""


class PathSingularityError(ValueError):
    """A printed path was evaluated where it is singular (strict mode)."""


@runtime_checkable
class Path(Protocol):
    name: str
    duration_s: float
    initial_position_m: np.ndarray
    initial_quaternion: np.ndarray

    def reference(self, t_s: float) -> Reference: ...


class _Heading:
    """A path's constant yaw ψ_d (no yaw rate) with its level quaternion from_euler(0, 0, ψ_d)
    and zero body rate, computed once: each reference gets copies (a numba call and an array
    per control step otherwise). The formula paths hand it p, v, a, j as views of one array of
    their 12 components (one array allocated instead of four)."""

    def __init__(self, yaw_rad: float):
        self.yaw_rad = float(yaw_rad)
        self._quaternion = from_euler(0.0, 0.0, self.yaw_rad)
        self._angular_velocity_rad_s = np.zeros(3)

    def reference(self, t: float, p, v, a, j) -> Reference:
        return Reference(t, p, v, a, j, self.yaw_rad, 0.0, self._quaternion.copy(),
                         self._angular_velocity_rad_s.copy())


# --------------------------------------------------------------------------------------
# Thesis paths, Section 3.3.2
# --------------------------------------------------------------------------------------

class Path1:
    """x = 0.5 sin(πt/2), y = 0.5 cos(πt/2), z = 1 + 0.1 t, q3d = 0 (Section 3.3.2).

    p(0) = [0, 0.5, 0], Q(0) = [−1, 0, 0, 0]. The thesis does not state the run length;
    its disturbances end at 30.25 s, so 40 s is used.
    """

    name = "path1"

    def __init__(self, duration_s: float = 40.0):
        self.duration_s = float(duration_s)
        self.initial_position_m = np.array([0.0, 0.5, 0.0])
        self.initial_quaternion = _Q_MINUS_IDENTITY.copy()
        self._heading = _Heading(0.0)

    # The amplitudes of the derivatives, computed once: 0.5 w, 0.5 w², 0.5 w³ are the left
    # factors of the products 0.5 * w * c, 0.5 * w * w * s, 0.5 * w ** 3 * c as Python
    # evaluates them (left to right), so each component is the same float.
    _W = math.pi / 2.0
    _V = 0.5 * _W
    _A = 0.5 * _W * _W
    _J = 0.5 * _W ** 3

    def reference(self, t_s: float) -> Reference:
        t = max(float(t_s), 0.0)
        s, c = math.sin(self._W * t), math.cos(self._W * t)
        k_v, k_a, k_j = self._V, self._A, self._J
        pvaj = np.array([0.5 * s, 0.5 * c, 1.0 + 0.1 * t, k_v * c, -k_v * s, 0.1,
                         -k_a * s, -k_a * c, 0.0, -k_j * c, k_j * s, 0.0])
        return self._heading.reference(t, pvaj[0:3], pvaj[3:6], pvaj[6:9], pvaj[9:12])


_W2 = math.pi / 20.0   # the angular rate of every term of path 2


class Path2Printed:
    """Path 2 of Section 3.3.2 exactly as printed (FLAGGED, docs/errata.md E4).

    0 ≤ t < 10:  x = 0, y = 0, z = 3 − 2 cos(πt/20)
    10 ≤ t ≤ 30: x = 2 sin(πt/20), y = 0.1 tan(πt/20), z = 5 − 2 cos(πt/20)

    x and z jump by 2 m at t = 10 s; y → −∞ as t → 10⁺ and → +∞ as t → 30⁻. Where
    |0.1 tan(πt/20)| would exceed ``y_clip_m``, y is held at ±y_clip_m with zero
    derivatives and a PathSingularityWarning is issued (once per instance), or
    PathSingularityError is raised when ``strict``.
    """

    name = "path2-printed"
    flagged = True
    discontinuities_s = (10.0,)
    singularities_s = (10.0, 30.0)

    def __init__(self, duration_s: float = 30.0, y_clip_m: float = 0.5, strict: bool = False):
        if not y_clip_m > 0.0:
            raise ValueError("y_clip_m must be > 0")
        self.duration_s = float(duration_s)
        self.y_clip_m = float(y_clip_m)
        self.strict = bool(strict)
        self.initial_position_m = np.zeros(3)
        self.initial_quaternion = _Q_MINUS_IDENTITY.copy()
        self._warned = False
        self._heading = _Heading(0.0)

    def reference(self, t_s: float) -> Reference:
        t = max(float(t_s), 0.0)
        th = _W2 * t
        s, c = math.sin(th), math.cos(th)
        if t < 10.0:
            p = np.array([0.0, 0.0, 3.0 - 2.0 * c])
            v = np.array([0.0, 0.0, 2.0 * _W2 * s])
            a = np.array([0.0, 0.0, 2.0 * _W2 ** 2 * c])
            j = np.array([0.0, 0.0, -2.0 * _W2 ** 3 * s])
            return self._heading.reference(t, p, v, a, j)
        p = np.array([2.0 * s, 0.0, 5.0 - 2.0 * c])
        v = np.array([2.0 * _W2 * c, 0.0, 2.0 * _W2 * s])
        a = np.array([-2.0 * _W2 ** 2 * s, 0.0, 2.0 * _W2 ** 2 * c])
        j = np.array([-2.0 * _W2 ** 3 * c, 0.0, -2.0 * _W2 ** 3 * s])
        # y = 0.1 tan θ: y' = 0.1 ω sec²θ, y'' = 0.2 ω² sec²θ tanθ, y''' = 0.2 ω³ sec²θ (1 + 3 tan²θ)
        if abs(c) * self.y_clip_m <= 0.1 * abs(s):
            msg = (f"path2-printed: y = 0.1 tan(πt/20) is singular at t = 10 s and 30 s; at t = {t:.3f} s "
                   f"|y| exceeds {self.y_clip_m:g} m and is clipped (use the repaired 'path2')")
            if self.strict:
                raise PathSingularityError(msg)
            if not self._warned:
                warnings.warn(msg, PathSingularityWarning, stacklevel=2)
                self._warned = True
            p[1] = math.copysign(self.y_clip_m, s * c)
        else:
            tn = s / c
            sec2 = 1.0 + tn * tn
            p[1] = 0.1 * tn
            v[1] = 0.1 * _W2 * sec2
            a[1] = 0.2 * _W2 ** 2 * sec2 * tn
            j[1] = 0.2 * _W2 ** 3 * sec2 * (1.0 + 3.0 * tn * tn)
        return self._heading.reference(t, p, v, a, j)


_Y2_PEAK_U = math.atan(1.0 / math.sqrt(5.0))    # where sin u cos⁵u peaks (tan²u = 1/5)
_Y2_AMPLITUDE = 0.1 / (math.sin(_Y2_PEAK_U) * math.cos(_Y2_PEAK_U) ** 5)   # peak |y| = 0.1 m


class Path2:
    """Tandem's repaired path 2 (docs/paths.md): continuous, bounded, same shape.

    z = 3 − 2 cos(πt/20) on the whole run: the printed part-2 z minus its 2 m jump.
    x = 0 for t < 10, then 2 sin(πt/20) − 2: the printed x minus its 2 m jump, a
    semicircle of radius 2 in the x-z plane that meets the vertical climb tangentially.
    y = 0 for t < 10, then A sin φ cos⁵ φ with φ = π(t − 20)/20: bounded, |y| ≤ 0.1 m, zero
    at both ends with a five-fold zero at t = 10 s (so y is smooth through its jerk), and
    like the printed tan it rises through 0 at t = 20 s.

    Position, velocity and jerk are continuous everywhere; the acceleration steps by
    v²/R = (π/10)²/2 ≈ 0.049 m/s² in x at t = 10 s, the curvature step of a line meeting a
    circle tangentially (a 0.29° step of the feed-forward tilt).
    """

    name = "path2"

    def __init__(self, duration_s: float = 30.0):
        self.duration_s = float(duration_s)
        self.initial_position_m = np.zeros(3)
        self.initial_quaternion = _Q_MINUS_IDENTITY.copy()
        self._heading = _Heading(0.0)

    def reference(self, t_s: float) -> Reference:
        t = max(float(t_s), 0.0)
        w = _W2
        s, c = math.sin(w * t), math.cos(w * t)
        p = np.array([0.0, 0.0, 3.0 - 2.0 * c])
        v = np.array([0.0, 0.0, 2.0 * w * s])
        a = np.array([0.0, 0.0, 2.0 * w * w * c])
        j = np.array([0.0, 0.0, -2.0 * w ** 3 * s])
        if t >= 10.0:
            p[0], v[0], a[0], j[0] = 2.0 * s - 2.0, 2.0 * w * c, -2.0 * w * w * s, -2.0 * w ** 3 * c
            u = w * (t - 20.0)
            su, cu = math.sin(u), math.cos(u)
            A = _Y2_AMPLITUDE
            # f = sin u cos⁵u and its u-derivatives
            s2, c2 = su * su, cu * cu
            p[1] = A * su * cu ** 5
            v[1] = A * w * (c2 ** 3 - 5.0 * s2 * c2 * c2)
            a[1] = A * w * w * (-16.0 * su * cu ** 5 + 20.0 * su * s2 * cu * c2)
            j[1] = A * w ** 3 * (-16.0 * c2 ** 3 + 140.0 * s2 * c2 * c2 - 60.0 * s2 * s2 * c2)
        return self._heading.reference(t, p, v, a, j)


class _CirclePath:
    """x = x0 + r·f(ωt + φ0), y = y0 + r·g(ωt + φ0) on a circle, z = 1 + 0.1 t, constant yaw.

    Written as p = c + r [cos θ, sin θ] with θ = ωt + θ0, so one analytic derivative chain
    serves both circles of Section 3.5.2.
    """

    name = ""

    def __init__(self, radius_m: float, omega_rad_s: float, theta0_rad: float, yaw_rad: float,
                 initial_position_m, duration_s: float = 40.0, initial_quaternion=_Q_IDENTITY):
        self.radius_m = float(radius_m)
        self.omega_rad_s = float(omega_rad_s)
        self.theta0_rad = float(theta0_rad)
        self.yaw_rad = float(yaw_rad)
        self.duration_s = float(duration_s)
        self.initial_position_m = np.asarray(initial_position_m, dtype=float)
        self.initial_quaternion = np.array(initial_quaternion, dtype=float)   # [φ, θ, ψ](0) = 0 (3.5.2)
        self._heading = _Heading(self.yaw_rad)

    def reference(self, t_s: float) -> Reference:
        t = max(float(t_s), 0.0)
        r, w = self.radius_m, self.omega_rad_s
        th = w * t + self.theta0_rad
        c, s = math.cos(th), math.sin(th)
        pvaj = np.array([r * c, r * s, 1.0 + 0.1 * t, -r * w * s, r * w * c, 0.1,
                         -r * w * w * c, -r * w * w * s, 0.0, r * w ** 3 * s, -r * w ** 3 * c, 0.0])
        return self._heading.reference(t, pvaj[0:3], pvaj[3:6], pvaj[6:9], pvaj[9:12])


class EulerPath1(_CirclePath):
    """x = 2 cos(πt/80), y = 2 sin(πt/80), z = 1 + 0.1 t, ψ_d = π/6 (Section 3.5.2, first path).

    p(0) = [2, 0, 0], [φ, θ, ψ](0) = 0. Flown by the Euler-angle laws of Sections 3.5.2 and
    5.3.2 and by iLQR/LQR in Section 6.5.2 ("the trajectories of Subsection 3.4.2"). The run
    length is not stated; 40 s as for the quaternion paths.
    """

    name = "euler-path1"

    def __init__(self, duration_s: float = 40.0):
        super().__init__(2.0, math.pi / 80.0, 0.0, math.pi / 6.0, [2.0, 0.0, 0.0], duration_s)


class EulerPath2(_CirclePath):
    """x = 0.5 sin(0.5 t), y = 0.5 cos(0.5 t), z = 1 + 0.1 t, ψ_d = 0 (Section 3.5.2, second path).

    p(0) = [0, 0.5, 0], [φ, θ, ψ](0) = 0. As a circle p = r [cos θ, sin θ] with
    θ = π/2 − 0.5 t, i.e. ω = −0.5 rad/s.
    """

    name = "euler-path2"

    def __init__(self, duration_s: float = 40.0):
        super().__init__(0.5, -0.5, math.pi / 2.0, 0.0, [0.0, 0.5, 0.0], duration_s)


class FormationPath1(_CirclePath):
    """The leader's first path of Section 4.4: x = 2 cos(tπ/80), y = 2 sin(tπ/80), z = 1 + 0.1 t,
    q_L3d = 0; p_L(0) = [2, 0, 0], Q(0) = [−1, 0, 0, 0] (euler-path1 with ψ_d = 0)."""

    name = "formation-path1"

    def __init__(self, duration_s: float = 40.0):
        super().__init__(2.0, math.pi / 80.0, 0.0, 0.0, [2.0, 0.0, 0.0], duration_s, _Q_MINUS_IDENTITY)


class FormationPath2(_CirclePath):
    """The leader's second path of Section 4.4: x = sin(tπ/20), y = cos(tπ/20), z = 1 + 0.1 t,
    q_L3d = 0; p_L(0) = [0, 1, 0], Q(0) = [−1, 0, 0, 0]. As a circle θ = π/2 − πt/20."""

    name = "formation-path2"

    def __init__(self, duration_s: float = 40.0):
        super().__init__(1.0, -math.pi / 20.0, math.pi / 2.0, 0.0, [0.0, 1.0, 0.0], duration_s, _Q_MINUS_IDENTITY)


class AttitudeHold:
    """Hold an attitude (Section 3.3.1 scenarios, for hinf-quat-attitude).

    The thesis does not state the initial attitude of its attitude runs; the default
    starts from roll 20°, pitch −15°, yaw 10° and holds the identity attitude at 1 m.
    """

    name = "attitude"

    def __init__(self, duration_s: float = 10.0, hold_quaternion=(1.0, 0.0, 0.0, 0.0),
                 initial_euler_deg=(20.0, -15.0, 10.0), position_m=(0.0, 0.0, 1.0)):
        q = np.asarray(hold_quaternion, dtype=float)
        if q.shape != (4,) or not np.isclose(np.linalg.norm(q), 1.0, atol=1e-6):
            raise ValueError("hold_quaternion must be a unit quaternion [q0, q1, q2, q3]")
        self.duration_s = float(duration_s)
        self.hold_quaternion = q
        r, pch, y = (math.radians(x) for x in initial_euler_deg)
        self.initial_quaternion = from_euler(r, pch, y)
        self.initial_position_m = np.asarray(position_m, dtype=float)

    def reference(self, t_s: float) -> Reference:
        t = max(float(t_s), 0.0)
        q = self.hold_quaternion
        yaw = math.atan2(2.0 * (q[0] * q[3] + q[1] * q[2]), q[0] ** 2 + q[1] ** 2 - q[2] ** 2 - q[3] ** 2)
        return Reference(t_s=t, position_m=self.initial_position_m.copy(), yaw_rad=yaw,
                         quaternion=q.copy(), angular_velocity_rad_s=np.zeros(3))


# --------------------------------------------------------------------------------------
# Segment trajectories (experiments, Section 3.6.2)
# --------------------------------------------------------------------------------------

class SpeedProfile:
    """Rest-to-rest motion over a distance: C² velocity ramps, optional cruise.

    The speed rises as V S(u), S(u) = 10u³ − 15u⁴ + 6u⁵ (u = t/T_r), so velocity,
    acceleration and jerk all start and end at zero: segments chained at rest are C³.
    Peak acceleration is 1.875 V/T_r; a distance too short for the ramps lowers V.
    """

    def __init__(self, distance: float, max_speed: float, max_accel: float):
        if distance < 0 or max_speed <= 0 or max_accel <= 0:
            raise ValueError("distance >= 0, max_speed > 0 and max_accel > 0 required")
        self.distance = float(distance)
        v = float(max_speed)
        t_r = 1.875 * v / max_accel
        if self.distance < v * t_r:                      # no room to cruise: triangle-like
            v = math.sqrt(self.distance * max_accel / 1.875)
            t_r = 1.875 * v / max_accel
        self.speed, self.ramp_s = v, t_r
        self.cruise_s = (self.distance / v - t_r) if v > 0 else 0.0
        self.duration_s = 2.0 * t_r + self.cruise_s if v > 0 else 0.0

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        """(s, ṡ, s̈, s⃛) at time t in [0, duration]."""
        if self.duration_s == 0.0:
            return 0.0, 0.0, 0.0, 0.0
        v, tr, tc = self.speed, self.ramp_s, self.cruise_s
        t = min(max(t, 0.0), self.duration_s)
        if t < tr:
            u = t / tr
            return (v * tr * (2.5 * u ** 4 - 3.0 * u ** 5 + u ** 6), v * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5),
                    v / tr * (30 * u ** 2 - 60 * u ** 3 + 30 * u ** 4), v / tr ** 2 * (60 * u - 180 * u ** 2 + 120 * u ** 3))
        if t <= tr + tc:
            return 0.5 * v * tr + v * (t - tr), v, 0.0, 0.0
        s, sd, sdd, sddd = self(self.duration_s - t)        # mirror image of the ramp-up
        return self.distance - s, sd, -sdd, sddd


class _Line:
    def __init__(self, p0, p1):
        self.p0, self.p1 = np.asarray(p0, float), np.asarray(p1, float)
        d = self.p1 - self.p0
        self.length = float(np.linalg.norm(d))
        self.tangent = d / self.length if self.length > 0 else np.zeros(3)

    def at(self, s):
        """c(s), c'(s), c''(s), c'''(s) for arc length s."""
        z = np.zeros(3)
        return self.p0 + self.tangent * s, self.tangent, z, z


class _Helix:
    """Circle (dz = 0) or helix about a vertical axis through (cx, cy), by arc length."""

    def __init__(self, center_xy, radius, theta0, sweep, z0, dz):
        self.cx, self.cy = center_xy
        self.r, self.th0, self.sweep, self.z0, self.dz = radius, theta0, sweep, z0, dz
        self.length = math.hypot(radius * sweep, dz)
        self.k = sweep / self.length          # dθ/ds

    def at(self, s):
        th = self.th0 + self.k * s
        c, sn, r, k = math.cos(th), math.sin(th), self.r, self.k
        p = np.array([self.cx + r * c, self.cy + r * sn, self.z0 + self.dz * s / self.length])
        d1 = np.array([-r * sn * k, r * c * k, self.dz / self.length])
        d2 = np.array([-r * c * k * k, -r * sn * k * k, 0.0])
        d3 = np.array([r * sn * k ** 3, -r * c * k ** 3, 0.0])
        return p, d1, d2, d3


@dataclasses.dataclass
class _Segment:
    label: str
    curve: object | None          # None: hold
    profile: SpeedProfile | None
    duration_s: float
    hold_point: np.ndarray | None = None

    def state(self, t):
        if self.curve is None:
            z = np.zeros(3)
            return self.hold_point.copy(), z, z.copy(), z.copy()
        s, sd, sdd, sddd = self.profile(t)
        c, c1, c2, c3 = self.curve.at(s)
        # Chain rule for p(t) = c(s(t)).
        return c, c1 * sd, c2 * sd * sd + c1 * sdd, c3 * sd ** 3 + 3.0 * c2 * sd * sdd + c1 * sddd


class SegmentTrajectory:
    """A chain of rest-to-rest segments (moves along lines and helices, and holds)."""

    def __init__(self, name: str, start_m, max_speed_m_s: float = 0.5, max_accel_m_s2: float = 0.5,
                 vertical_speed_m_s: float = 0.4, landing_speed_m_s: float = 0.3, description: str = ""):
        self.name = name
        self.description = description
        self.initial_position_m = np.asarray(start_m, float)
        self.initial_quaternion = _Q_IDENTITY.copy()
        self.v_max, self.a_max = max_speed_m_s, max_accel_m_s2
        self._heading = _Heading(0.0)
        self.v_vert, self.v_land = vertical_speed_m_s, landing_speed_m_s
        self.segments: list[_Segment] = []
        self._starts: list[float] = []
        self._end = self.initial_position_m.copy()
        self.duration_s = 0.0

    # builders -------------------------------------------------------------------------
    def _add(self, seg: _Segment, end) -> "SegmentTrajectory":
        self._starts.append(self.duration_s)
        self.segments.append(seg)
        self.duration_s += seg.duration_s
        self._end = np.asarray(end, float)
        return self

    def hold(self, seconds: float, label: str = "hold") -> "SegmentTrajectory":
        return self._add(_Segment(label, None, None, float(seconds), self._end.copy()), self._end)

    def line_to(self, point, label: str = "move", speed: float | None = None) -> "SegmentTrajectory":
        line = _Line(self._end, point)
        prof = SpeedProfile(line.length, speed or self.v_max, self.a_max)
        return self._add(_Segment(label, line, prof, prof.duration_s), point)

    def helix(self, center_xy, sweep_rad: float, dz: float = 0.0, label: str = "arc") -> "SegmentTrajectory":
        cx, cy = center_xy
        x0, y0, z0 = self._end
        r = math.hypot(x0 - cx, y0 - cy)
        h = _Helix((cx, cy), r, math.atan2(y0 - cy, x0 - cx), sweep_rad, z0, dz)
        prof = SpeedProfile(h.length, self.v_max, self.a_max)
        end = h.at(h.length)[0]
        return self._add(_Segment(label, h, prof, prof.duration_s), end)

    def take_off(self, altitude_m: float) -> "SegmentTrajectory":
        x, y, _ = self._end
        return self.line_to([x, y, altitude_m], "take-off", self.v_vert)

    def land(self) -> "SegmentTrajectory":
        x, y, _ = self._end
        return self.line_to([x, y, 0.0], "landing", self.v_land)

    # evaluation -----------------------------------------------------------------------
    def segment_at(self, t_s: float) -> tuple[int, float]:
        t = min(max(float(t_s), 0.0), self.duration_s)
        i = max(bisect.bisect_right(self._starts, t) - 1, 0)
        return i, t - self._starts[i]

    def reference(self, t_s: float) -> Reference:
        t = max(float(t_s), 0.0)
        i, tau = self.segment_at(t)
        p, v, a, j = self.segments[i].state(tau)
        return self._heading.reference(t, p, v, a, j)

    @property
    def boundaries_s(self) -> list[float]:
        return self._starts[1:] + [self.duration_s]


def exp_hover(hover_s: float = 60.0) -> SegmentTrajectory:
    """Section 3.6.2 / Fig. 3.21: take off to 1.5 m, hover 60 s, land."""
    return (SegmentTrajectory("exp-hover", [0, 0, 0], description="take off to 1.5 m, hover, land")
            .hold(1.0, "on the floor").take_off(1.5).hold(hover_s, "hover").land().hold(2.0, "landed"))


def exp_square() -> SegmentTrajectory:
    """Trajectory (1): take off, hover at 1.5 m, 1 m along x, a 2 m square, land.

    The square is centred on the origin (sides x, y = ±1), so the 1 m move along x ends at
    the middle of its +x side; it is flown counter-clockwise, stopping at each corner.
    """
    tr = SegmentTrajectory("exp-square", [0, 0, 0], description="hover at 1.5 m, 1 m along x, 2 m square, land")
    tr.hold(1.0, "on the floor").take_off(1.5).hold(5.0, "hover").line_to([1, 0, 1.5], "1 m along x").hold(2.0)
    for corner in ([1, 1, 1.5], [-1, 1, 1.5], [-1, -1, 1.5], [1, -1, 1.5], [1, 0, 1.5]):
        tr.line_to(corner, "square side").hold(1.0, "corner")
    return tr.hold(1.0).land().hold(2.0, "landed")


def exp_circle() -> SegmentTrajectory:
    """Trajectory (2): take off, hover at 1.5 m, 1 m along x, a 2 m diameter circle, land.

    The circle is centred on the origin, so the 1 m move puts the vehicle on it; one
    counter-clockwise lap from rest to rest.
    """
    return (SegmentTrajectory("exp-circle", [0, 0, 0], description="hover at 1.5 m, 1 m along x, 2 m circle, land")
            .hold(1.0, "on the floor").take_off(1.5).hold(5.0, "hover").line_to([1, 0, 1.5], "1 m along x")
            .hold(2.0).helix((0.0, 0.0), 2.0 * math.pi, 0.0, "circle").hold(2.0).land().hold(2.0, "landed"))


def exp_spiral(turns: float = 2.0) -> SegmentTrajectory:
    """Trajectory (3): take off, hover at 0.5 m, a vertical spiral 1.5 m high on a 2 m
    circle, 1 m towards the origin, land.

    The spiral is centred on the origin (radius 1 m); reaching it from the take-off point
    needs a 1 m move along x, which the thesis does not mention. Two counter-clockwise
    turns end above the start point, from where the 1 m move towards the origin leads
    back above the take-off point.
    """
    return (SegmentTrajectory("exp-spiral", [0, 0, 0], description="hover at 0.5 m, spiral 1.5 m up on a 2 m circle, 1 m to the origin, land")
            .hold(1.0, "on the floor").take_off(0.5).hold(5.0, "hover").line_to([1, 0, 0.5], "onto the circle")
            .hold(2.0).helix((0.0, 0.0), 2.0 * math.pi * turns, 1.5, "spiral").hold(2.0)
            .line_to([0, 0, 2.0], "1 m towards the origin").hold(2.0).land().hold(2.0, "landed"))


PATHS: dict[str, Callable[..., Path]] = {
    "path1": Path1,
    "path2": Path2,
    "path2-printed": Path2Printed,
    "attitude": AttitudeHold,
    "exp-hover": exp_hover,
    "exp-square": exp_square,
    "exp-circle": exp_circle,
    "exp-spiral": exp_spiral,
    # Appended, not inserted: the index of a path is a contract (MAVLink TDM_PATH, MAV_CMD_TDM_FLY_PATH).
    "euler-path1": EulerPath1,
    "euler-path2": EulerPath2,
    "formation-path1": FormationPath1,
    "formation-path2": FormationPath2,
}


def make_path(name: str, **kwargs) -> Path:
    """Build the path registered as ``name`` (keyword arguments go to its constructor)."""
    try:
        factory = PATHS[name]
    except KeyError:
        raise KeyError(f"unknown path {name!r} (known: {', '.join(PATHS)})") from None
    return factory(**kwargs)


__all__ = ["Path", "PATHS", "make_path", "PathSingularityWarning", "PathSingularityError",
           "Path1", "Path2", "Path2Printed", "AttitudeHold", "SegmentTrajectory", "SpeedProfile"]


# --------------------------------------------------------------------------------------
# Leader trajectories of the formation experiments (Section 4.8)
# --------------------------------------------------------------------------------------
# Appended after the registry on purpose: PATHS gains them at its end, so no existing
# path index (the MAVLink contract) moves.

def _formation_start(name: str, description: str) -> SegmentTrajectory:
    """Both vehicles take off to 0.5 m, where "the formation controllers started" (4.8)."""
    return (SegmentTrajectory(name, [0, 0, 0], description=description)
            .hold(1.0, "on the floor").take_off(0.5).hold(3.0, "hover"))   # the formation starts here


def exp_formation_square() -> SegmentTrajectory:
    """Section 4.8, test 1 (the leader): take off to 0.5 m, climb to 1.5 m, 1 m forward
    along x, a 2 m square, land. The square is exp-square's (centred on the origin, sides
    x, y = ±1, counter-clockwise from the middle of its +x side, stopping at each corner)."""
    tr = _formation_start("exp-formation-square", "formation test 1: 0.5 m, climb to 1.5 m, 1 m along x, 2 m square, land")
    tr.line_to([0, 0, 1.5], "climb to 1.5 m", tr.v_vert).hold(2.0, "hover at 1.5 m")
    tr.line_to([1, 0, 1.5], "1 m along x").hold(2.0)
    for corner in ([1, 1, 1.5], [-1, 1, 1.5], [-1, -1, 1.5], [1, -1, 1.5], [1, 0, 1.5]):
        tr.line_to(corner, "square side").hold(1.0, "corner")
    return tr.hold(1.0).land().hold(2.0, "landed")


def exp_formation_helix(turns: float = 2.0) -> SegmentTrajectory:
    """Section 4.8, test 2 (the leader): take off to 0.5 m, a helix 1.5 m high on a 2 m
    diameter circle (exp-spiral's: centred on the origin, two counter-clockwise turns from
    0.5 m to 2.0 m), 1 m towards the origin, land."""
    tr = _formation_start("exp-formation-helix", "formation test 2: 0.5 m, helix 1.5 m up on a 2 m circle, 1 m to the origin, land")
    return (tr.line_to([1, 0, 0.5], "onto the circle").hold(2.0)
            .helix((0.0, 0.0), 2.0 * math.pi * turns, 1.5, "helix").hold(2.0)
            .line_to([0, 0, 2.0], "1 m towards the origin").hold(2.0).land().hold(2.0, "landed"))


def exp_formation_eight(radius_m: float = 1.0) -> SegmentTrajectory:
    """Section 4.8, test 3 (the leader): take off to 0.5 m, a figure eight at that height,
    land. The thesis gives no size or height: two 1 m radius lobes (the 2 m circle of the
    other tests) touching at the take-off point, centred on (±1, 0); the +x lobe
    counter-clockwise, then the −x lobe clockwise, each from rest to rest (a stop at the
    crossing: the lobes' curvature changes sign there)."""
    r = float(radius_m)
    tr = _formation_start("exp-formation-eight", "formation test 3: 0.5 m, a figure eight of two 1 m lobes at 0.5 m, land")
    return (tr.helix((r, 0.0), 2.0 * math.pi, 0.0, "eight: +x lobe").hold(1.0, "crossing")
            .helix((-r, 0.0), -2.0 * math.pi, 0.0, "eight: -x lobe").hold(2.0).land().hold(2.0, "landed"))


PATHS["exp-formation-square"] = exp_formation_square
PATHS["exp-formation-helix"] = exp_formation_helix
PATHS["exp-formation-eight"] = exp_formation_eight
