"""Leader–follower formation geometry and the follower's reference (thesis 4.2.1, 4.5).

The follower's desired position is a point fixed in the leader's frame,

    p_Fd = p_L − R d u,   u = [cosρ cosσ, cosρ sinσ, sinρ]                 (4.2.1, 4.5)

with distance d, incidence ρ and bearing σ. The thesis prints R_Lq^T. With R_q of (B.12)
mapping body → world (DESIGN.md §3), a vector fixed in the leader's body is R_Lq u in the
world, so Tandem uses **R, not R^T** (docs/formation.md, erratum F1): with the leader yawed
90° and σ = ρ = 0, R puts the follower behind the leader (p_L − d·forward), R^T puts it in
front. The printed R^T is right only if R_Lq denotes world → body.

``frame="heading"`` (default) rotates u by the leader's yaw only, R = Rz(ψ_L): a
quadrotor tilts to accelerate, and rotating u by the full attitude would move the
follower's set-point by ≈ d·sin(tilt) every time the leader accelerates (0.35 m for d = 2 m
at 10°), a disturbance the follower would have to chase. ``frame="attitude"`` is the full
R_Lq as printed (transpose corrected). Decision F2 in docs/formation.md.

``follower_reference`` returns the Reference the follower's path law tracks: p_Fd and
its derivatives v_Fd = v_L − Ṙ d u, a_Fd = a_L − R̈ d u, j_Fd = j_L − R⃛ d u (feed-forward,
4.3.2 uses v̇_Fd), the leader's yaw and yaw rate (4.2.1: "the follower keeps its yaw angle
the same as the leader"). ``chain_and_star`` builds who-follows-whom for a team.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Hashable, Iterable, Mapping

import numpy as np

from onboard.control.types import Reference
from onboard.guidance.leader_state import LeaderState
from onboard.model.quaternion import from_euler, rotation_matrix, skew

FRAMES = ("heading", "attitude")
_EZ = skew(np.array([0.0, 0.0, 1.0]))   # S(e_z) of (B.6)


def _skew(v) -> np.ndarray:
    return skew(np.asarray(v, dtype=np.float64))


def _rz(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def heading_quaternion(yaw_rad: float) -> np.ndarray:
    """Level attitude with yaw ψ (from_euler(0, 0, ψ), B.13)."""
    return from_euler(0.0, 0.0, float(yaw_rad))


def yaw_and_rates(q: np.ndarray, omega_body_rad_s: np.ndarray,
                  omega_dot_body_rad_s2: np.ndarray | None = None) -> tuple[float, float, float]:
    """Heading ψ = atan2(R21, R11) (the Z-Y-X yaw of B.14) and its first two derivatives.

    From Ṙ = R S(ω), R̈ = R (S(ω)² + S(ω̇)) (B.10): with a = R11, b = R21, n = a² + b²,
    ψ̇ = (a ḃ − b ȧ)/n and ψ̈ = (a b̈ − b ä)/n − ψ̇ ṅ/n. Singular only at pitch ±90°.
    """
    r = rotation_matrix(np.asarray(q, dtype=np.float64))
    s = _skew(np.asarray(omega_body_rad_s, float))
    sd = _skew(np.zeros(3) if omega_dot_body_rad_s2 is None else np.asarray(omega_dot_body_rad_s2, float))
    rd = r @ s
    rdd = r @ (s @ s + sd)
    a, b = r[0, 0], r[1, 0]
    ad, bd = rd[0, 0], rd[1, 0]
    add, bdd = rdd[0, 0], rdd[1, 0]
    n = a * a + b * b
    yaw = math.atan2(b, a)
    yaw_rate = (a * bd - b * ad) / n
    yaw_acc = (a * bdd - b * add) / n - yaw_rate * 2.0 * (a * ad + b * bd) / n
    return yaw, yaw_rate, yaw_acc


@dataclasses.dataclass(frozen=True)
class FormationGeometry:
    """Follower offset d, ρ (incidence, above the leader's x-y plane), σ (bearing from x).

    p_Fd = p_L − R d u: σ = 0, ρ = 0 puts the follower d behind the leader; σ = −π/2 (the
    thesis' experiments, 4.8) puts it to the leader's left (+y body); ρ > 0 puts it below.
    """
    distance_m: float
    incidence_rad: float
    bearing_rad: float
    frame: str = "heading"

    def __post_init__(self):
        if self.frame not in FRAMES:
            raise ValueError(f"unknown formation frame {self.frame!r}; use one of {FRAMES}")
        for name in ("distance_m", "incidence_rad", "bearing_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if self.distance_m < 0.0:
            raise ValueError(f"distance_m must be >= 0, got {self.distance_m}")

    @property
    def offset_leader_m(self) -> np.ndarray:
        """d u in the leader's frame (the vector from the follower's set-point to the leader)."""
        cr, sr = math.cos(self.incidence_rad), math.sin(self.incidence_rad)
        cs, ss = math.cos(self.bearing_rad), math.sin(self.bearing_rad)
        return self.distance_m * np.array([cr * cs, cr * ss, sr])

    def rotation(self, leader_quaternion: np.ndarray) -> np.ndarray:
        """The leader frame → world rotation the offset turns with (Rz(ψ_L) or R_Lq)."""
        r = rotation_matrix(np.asarray(leader_quaternion, dtype=np.float64))
        if self.frame == "attitude":
            return r
        return _rz(math.atan2(r[1, 0], r[0, 0]))

    def desired_position(self, leader_position_m: np.ndarray, leader_quaternion: np.ndarray) -> np.ndarray:
        """p_Fd = p_L − R d u (4.2.1 with R, not R^T: erratum F1)."""
        return np.asarray(leader_position_m, float) - self.rotation(leader_quaternion) @ self.offset_leader_m


def follower_reference(leader: LeaderState, geometry: FormationGeometry, t_s: float) -> Reference:
    """The follower's Reference at t_s from the leader's state at t_s.

    ``leader`` must describe the leader at t_s (``LeaderTracker.estimate(t_s)``); nothing
    is extrapolated here. Missing acceleration, jerk or angular acceleration count as 0;
    the jerk's rotational part assumes ψ⃛ = 0 (heading) or ω̈ = 0 (attitude), which the
    link does not carry.
    """
    return _rigid_reference(leader, geometry.frame, geometry.offset_leader_m, t_s)


def predecessor_leader_reference(predecessor: LeaderState, head: LeaderState, geometry: FormationGeometry,
                                 t_s: float) -> Reference:
    """Predecessor–leader following (docs/formation.md §4.1): the spacing from the predecessor,
    the motion of the formation's head.

    Position: p_Fd = p_P − R_H d u, the geometry's offset from the vehicle followed (its
    *measured* position), turned by the head's frame R_H. Everything else is the motion of
    the point p_Fd rigidly attached to the head: with r = p_Fd − p_H = −R_H u',
    u' = R_Hᵀ (p_H − p_Fd), the same formulas as ``follower_reference`` with u' in place of
    d u — v = v_H − Ṙ_H u' (= v_H + ω_H × r in the heading frame, ω_H = ψ̇_H e_z), a = a_H − R̈_H u',
    j = j_H − R⃛_H u', and the head's yaw and yaw rate. A chain follower that took its
    feed-forward from its predecessor would be fed the predecessor's *measured* motion, its
    tracking error included, and the error would grow link by link (string instability);
    the head's motion carries no follower's error. With the head as predecessor u' = d u
    and this is exactly ``follower_reference``.
    """
    r_h = geometry.rotation(head.quaternion)
    p_fd = np.asarray(predecessor.position_m, float) - r_h @ geometry.offset_leader_m
    u_head = r_h.T @ (np.asarray(head.position_m, float) - p_fd)
    ref = _rigid_reference(head, geometry.frame, u_head, t_s)
    return dataclasses.replace(ref, position_m=p_fd)


def _rigid_reference(leader: LeaderState, frame: str, u: np.ndarray, t_s: float) -> Reference:
    """The motion of the point p_L − R u fixed in the leader's frame (R per ``frame``)."""
    q = np.asarray(leader.quaternion, float)
    q = q / np.linalg.norm(q)
    w = np.asarray(leader.angular_velocity_rad_s, float)
    wd = np.zeros(3) if leader.angular_acceleration_rad_s2 is None else np.asarray(leader.angular_acceleration_rad_s2, float)
    a_l = np.zeros(3) if leader.acceleration_m_s2 is None else np.asarray(leader.acceleration_m_s2, float)
    j_l = np.zeros(3) if leader.jerk_m_s3 is None else np.asarray(leader.jerk_m_s3, float)
    u = np.asarray(u, float)
    yaw, yaw_rate, yaw_acc = yaw_and_rates(q, w, wd)
    if frame == "heading":
        # R = Rz(ψ): Ṙ = ψ̇ S(e_z) R, R̈ = (ψ̈ S + ψ̇² S²) R, R⃛ = (3ψ̇ψ̈ S² + ψ̇³ S³) R (ψ⃛ = 0)
        r = _rz(yaw)
        s = _EZ
        rd = yaw_rate * s @ r
        rdd = (yaw_acc * s + yaw_rate ** 2 * s @ s) @ r
        rddd = (3.0 * yaw_rate * yaw_acc * s @ s + yaw_rate ** 3 * s @ s @ s) @ r
    else:
        # R = R_Lq: Ṙ = R S(ω), R̈ = R (S² + Ṡ), R⃛ = R (S³ + 2 S Ṡ + Ṡ S) (ω̈ = 0), from (B.10)
        r = rotation_matrix(np.asarray(q, dtype=np.float64))
        s, sd = _skew(w), _skew(wd)
        rd = r @ s
        rdd = r @ (s @ s + sd)
        rddd = r @ (s @ s @ s + 2.0 * s @ sd + sd @ s)
    return Reference(
        t_s=float(t_s),
        position_m=np.asarray(leader.position_m, float) - r @ u,
        velocity_m_s=np.asarray(leader.velocity_m_s, float) - rd @ u,
        acceleration_m_s2=a_l - rdd @ u,
        jerk_m_s3=j_l - rddd @ u,
        yaw_rad=yaw,
        yaw_rate_rad_s=yaw_rate,
        quaternion=heading_quaternion(yaw),
        # as the paths do: a heading-only attitude turning at ψ̇ (the thesis' ω_Fd = 0 of 4.3.1
        # would fight the yaw following it asks for)
        angular_velocity_rad_s=np.array([0.0, 0.0, yaw_rate]))


SHAPES = ("star", "chain")


def validate_assignment(assignment: Mapping[Hashable, Hashable], leader_id: Hashable = "leader") -> dict:
    """Check a who-follows-whom map: every target is the leader or a follower, no cycles."""
    out = dict(assignment)
    if leader_id in out:
        raise ValueError(f"the leader {leader_id!r} cannot follow anyone")
    for f, target in out.items():
        if target == f:
            raise ValueError(f"cycle: {f!r} follows itself")
        if target != leader_id and target not in out:
            raise ValueError(f"unknown id {target!r} (followed by {f!r})")
    for f in out:
        seen = [f]
        cur = out[f]
        while cur != leader_id:
            if cur in seen:
                loop = " -> ".join(repr(x) for x in seen[seen.index(cur):] + [cur])
                raise ValueError(f"cycle: {loop}")
            seen.append(cur)
            cur = out[cur]
    return out


def chain_and_star(follower_ids: Iterable[Hashable], shape: str | Mapping[Hashable, Hashable] = "star",
                   leader_id: Hashable = "leader") -> dict:
    """For each follower id, the id it follows.

    ``"star"``: everyone follows the leader (each with its own FormationGeometry);
    ``"chain"``: follower i follows follower i−1, the first follows the leader. A mapping
    is taken as an explicit tree over ``follower_ids`` and validated. Duplicate ids, the
    leader listed as a follower, unknown ids and cycles raise ValueError.
    """
    ids = list(follower_ids)
    dupes = sorted({repr(i) for i in ids if ids.count(i) > 1})
    if dupes:
        raise ValueError(f"duplicate follower ids: {', '.join(dupes)}")
    if leader_id in ids:
        raise ValueError(f"the leader {leader_id!r} is listed as a follower")
    if isinstance(shape, Mapping):
        extra = [k for k in shape if k not in ids]
        missing = [i for i in ids if i not in shape]
        if extra:
            raise ValueError(f"unknown id(s) {extra!r} in the assignment")
        if missing:
            raise ValueError(f"follower(s) {missing!r} follow nobody")
        return validate_assignment(shape, leader_id)
    if shape == "star":
        return {f: leader_id for f in ids}
    if shape == "chain":
        return {f: (leader_id if k == 0 else ids[k - 1]) for k, f in enumerate(ids)}
    raise ValueError(f"unknown team shape {shape!r}; use one of {SHAPES} or a mapping")
