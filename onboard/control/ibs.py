"""Integral backstepping (IBS) path controllers (thesis Section 5.2.4, Fig. 5.1).

Two loops:

* Outer loop, the leader laws (5.26)–(5.28) (quaternion) / (5.29)–(5.31) (Euler), per axis
  i ∈ {x, y, z} with p̃ = p_d − p, p̄ = ∫ p̃ dt and

      ṽ_i = b_i p̃_i + ṗ_d,i + k_i p̄_i − ṗ_i                                   (5.11)
      a_i = p̈_d,i + (1 − b_i² + k_i) p̃_i + (b_i + c_i) ṽ_i − b_i k_i p̄_i       (5.26)–(5.28)

  a is the acceleration that makes ṽ̇ = −c ṽ − p̃ (5.15). (5.26): f = m (a_z + g)/R33 with
  R33 = q0² − q1² − q2² + q3² = cθ cφ of the *current* attitude (so (5.26) and (5.29) are the
  same number). (5.27)/(5.28): u_x = m a_x / f, u_y = m a_y / f are R13, R23 of the desired
  attitude (cf. (5.6), (6.1)).
* Inner loop, the H∞ attitude law: ``HinfQuatAttitude`` (IbsQuat) or ``HinfEulerAttitude``
  (IbsEuler), family ``attitude``, called with Reference(t_s, q_d, ω_d).

Desired attitude (the thesis does not say; errata E6, docs/control-ibs-pd2.md §2.2): the
thrust direction b3 = t/|t|, t = a + g e_z, is the unique unit vector with the printed
R13 : R23 : R33 = u_x : u_y : m(a_z + g)/f ratios, which at convergence (R33 = R33,d) gives
exactly (5.27)/(5.28). ψ_d of the path sets the heading as in hinf_quat._path_kernel
(b1 ⊥ [−sin ψ_d, cos ψ_d, 0], so ψ_d is the Z-Y-X yaw of q_d), and ω_d comes from the
reference jerk by differential flatness (feed-forward only, as hinf_quat; zero while the
tilt limit is active).

Anti-wind-up (docs/control-ibs-pd2.md §2.3): p̄_i integrates (rectangle rule over the time
between successive state.t_s) only while |p̃_i| < integral_zone_m[i] and the axis was not
saturated at the last step (z: thrust clipped to [f_min, f_max] or t_z floored; x, y: tilt
limit active); p̄_i is clamped so that the integral's share of a_i, c_i k_i |p̄_i|, never
exceeds integral_limit_m_s2[i]. reset() clears p̄ and the saturation flags.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from numba import njit

from onboard.config import read_family
from onboard.control.base import Controller
from onboard.control.hinf_quat import HinfQuatAttitude
from onboard.control.types import Command, Reference, VehicleState
from onboard.model.airframe import CONFIG_DIR, Airframe
from onboard.model.quaternion import from_rotation_matrix

GAINS_FILE = CONFIG_DIR / "gains" / "ibs.toml"
FAMILIES = ("quat-path", "euler-path", "quat-path1-thesis", "quat-path2-thesis", "euler-thesis")
RATE_FEEDFORWARD = ("none", "jerk")


@dataclasses.dataclass(frozen=True)
class IbsGains:
    """Outer-loop gains of one family (configs/gains/ibs.toml); vectors are [x, y, z]."""
    family: str
    b: np.ndarray                   # (3,) 1/s, virtual-velocity gain (5.9)
    c: np.ndarray                   # (3,) 1/s, velocity-error decay (5.15)
    k: np.ndarray                   # (3,) 1/s, integral gain in ṽ (5.9)
    integral_zone_m: np.ndarray     # (3,) integrate only while |p̃_i| is below this
    integral_limit_m_s2: np.ndarray  # (3,) |c_i k_i p̄_i| clamp
    max_tilt_rad: float = math.radians(35.0)
    rate_feedforward: str = "jerk"
    source: str = ""

    @property
    def pid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Equivalent PID on p̃: a − p̈_d = K_P p̃ + K_D p̃̇ + K_I p̄ (docs §2.1)."""
        b, c, k = self.b, self.c, self.k
        return 1.0 + k + b * c, b + c, c * k


def load_gains(family: str, path: str | Path = GAINS_FILE) -> IbsGains:
    """Read one family; a bad value raises ConfigError naming file, key and reason.

    b, c > 0 (positive diagonal matrices: (5.25) needs them), k ≥ 0. Then the per-axis
    closed loop s³ + (b + c) s² + (1 + bc + k) s + ck is Hurwitz for every value.
    """
    path = Path(path)
    cfg = read_family(path, family, FAMILIES)
    source = cfg.string("source")
    b = np.array(cfg.vector("b", 3, min=0.0, strict_min=True))
    c = np.array(cfg.vector("c", 3, min=0.0, strict_min=True))
    k = np.array(cfg.vector("k", 3, min=0.0))
    zone = np.array(cfg.vector("integral_zone_m", 3, min=0.0, strict_min=True))
    lim = np.array(cfg.vector("integral_limit_m_s2", 3, min=0.0))
    tilt = cfg.number("max_tilt_deg", min=0.0, strict_min=True, max=60.0)
    rate_ff = cfg.string("rate_feedforward", choices=list(RATE_FEEDFORWARD))
    cfg.string("notes", "")
    cfg.reject_unknown()
    return IbsGains(family=family, b=b, c=c, k=k, integral_zone_m=zone, integral_limit_m_s2=lim,
                    max_tilt_rad=math.radians(tilt), rate_feedforward=rate_ff, source=source)


# Parameter vector layout of the outer-loop kernel.
_B, _C, _K = 0, 3, 6
_MASS, _G, _TAN_TILT, _FMIN, _FMAX, _R33_MIN, _TZ_MIN, _RATE_FF = range(9, 17)
_NPARAM = 17


@njit(cache=True)
def _outer_kernel(p, v, q, p_d, v_d, a_d, j_d, yaw_d, yaw_rate_d, p_bar, params):
    """(5.26)–(5.28) → (f, q_d, ω_d, a, tilt_limited, thrust_saturated)."""
    a = np.empty(3)
    for i in range(3):
        b, c, k = params[_B + i], params[_C + i], params[_K + i]
        ep = p_d[i] - p[i]
        ev = b * ep + v_d[i] + k * p_bar[i] - v[i]                          # ṽ (5.11)
        a[i] = a_d[i] + (1.0 - b * b + k) * ep + (b + c) * ev - b * k * p_bar[i]
    g = params[_G]
    tx, ty, tz = a[0], a[1], a[2] + g
    floored = tz < params[_TZ_MIN]
    if floored:
        tz = params[_TZ_MIN]
    # Tilt limit: keep the vertical part, shorten the horizontal one (as hinf_quat).
    h = math.sqrt(tx * tx + ty * ty)
    h_max = tz * params[_TAN_TILT]
    limited = h > h_max
    if limited:
        tx *= h_max / h
        ty *= h_max / h
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    b3 = np.array([tx / n, ty / n, tz / n])
    sy, cy = math.sin(yaw_d), math.cos(yaw_d)
    b1 = np.array([cy * b3[2], sy * b3[2], -sy * b3[1] - cy * b3[0]])      # y_c × b3
    b1 /= math.sqrt(b1[0] * b1[0] + b1[1] * b1[1] + b1[2] * b1[2])
    b2 = np.array([b3[1] * b1[2] - b3[2] * b1[1], b3[2] * b1[0] - b3[0] * b1[2], b3[0] * b1[1] - b3[1] * b1[0]])
    r_d = np.empty((3, 3))
    for i in range(3):
        r_d[i, 0] = b1[i]
        r_d[i, 1] = b2[i]
        r_d[i, 2] = b3[i]
    q_d = from_rotation_matrix(r_d)
    # (5.26)/(5.29): f = m (a_z + g)/R33, R33 of the current attitude (= cθ cφ), floored.
    r33 = q[0] * q[0] - q[1] * q[1] - q[2] * q[2] + q[3] * q[3]
    if r33 < params[_R33_MIN]:
        r33 = params[_R33_MIN]
    f = params[_MASS] * tz / r33
    sat = floored or f <= params[_FMIN] or f >= params[_FMAX]
    f = min(max(f, params[_FMIN]), params[_FMAX])
    # ω_d by differential flatness from the reference jerk (hinf_quat._path_kernel, step 4).
    w_d = np.zeros(3)
    if params[_RATE_FF] > 0.0 and not limited:
        d3 = j_d[0] * b3[0] + j_d[1] * b3[1] + j_d[2] * b3[2]
        h0 = (j_d[0] - d3 * b3[0]) / n
        h1 = (j_d[1] - d3 * b3[1]) / n
        h2 = (j_d[2] - d3 * b3[2]) / n
        w_d[0] = -(h0 * b2[0] + h1 * b2[1] + h2 * b2[2])
        w_d[1] = h0 * b1[0] + h1 * b1[1] + h2 * b1[2]
    w_d[2] = (yaw_rate_d * (1.0 - r_d[2, 0] * r_d[2, 0]) - r_d[2, 1] * w_d[1]) / r_d[2, 2]
    return f, q_d, w_d, a, limited, sat


def _as_vec(x, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"expected a vector of {n} numbers, got shape {a.shape}")
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


class _IbsBase(Controller):
    """Outer loop (5.26)–(5.28)/(5.29)–(5.31) around an H∞ attitude inner loop."""

    gain_family = "quat-path"
    inner_family = "attitude"

    def _make_inner(self, airframe: Airframe) -> Controller:
        raise NotImplementedError

    def __init__(self, airframe: Airframe, gains: IbsGains | str | None = None):
        if isinstance(gains, str):
            gains = load_gains(gains)
        super().__init__(airframe, gains)
        g = self.gains
        kf = airframe.thrust_coeff_n_per_rad_s2
        p = np.zeros(_NPARAM)
        p[_B:_B + 3] = g.b
        p[_C:_C + 3] = g.c
        p[_K:_K + 3] = g.k
        p[_MASS] = airframe.mass_kg
        p[_G] = airframe.gravity_m_s2
        p[_TAN_TILT] = math.tan(g.max_tilt_rad)
        p[_FMIN] = 4.0 * kf * airframe.rotor_speed_min_rad_s ** 2
        p[_FMAX] = 4.0 * kf * airframe.rotor_speed_max_rad_s ** 2
        p[_R33_MIN] = 0.5                       # cos 60°: at most doubles the thrust
        p[_TZ_MIN] = p[_FMIN] / airframe.mass_kg
        p[_RATE_FF] = float(RATE_FEEDFORWARD.index(g.rate_feedforward))
        self._params = p
        ck = g.c * g.k
        # |p̄_i| ≤ limit_i / (c_i k_i); an axis with k_i = 0 has no integral at all.
        self._bar_max = np.where(ck > 0.0, g.integral_limit_m_s2 / np.where(ck > 0.0, ck, 1.0), 0.0)
        self.inner = self._make_inner(airframe)
        self.reset()

    @classmethod
    def default_gains(cls) -> IbsGains:
        return load_gains(cls.gain_family)

    def reset(self) -> None:
        self._p_bar = np.zeros(3)
        self._t_prev: float | None = None
        self._tilt_limited = False
        self._thrust_saturated = False
        self.inner.reset()

    @property
    def integral_m_s(self) -> np.ndarray:
        """p̄ = ∫ p̃ dt now (m·s), [x, y, z], for logs and tests."""
        return self._p_bar.copy()

    def _integrate(self, t: float, e_p: np.ndarray) -> None:
        dt = 0.0 if self._t_prev is None else min(max(t - self._t_prev, 0.0), 0.1)
        self._t_prev = t
        g = self.gains
        frozen = (self._tilt_limited, self._tilt_limited, self._thrust_saturated)
        for i in range(3):
            if frozen[i] or abs(e_p[i]) >= g.integral_zone_m[i]:
                continue
            lim = self._bar_max[i]
            self._p_bar[i] = min(max(self._p_bar[i] + e_p[i] * dt, -lim), lim)

    def compute(self, state: VehicleState, ref: Reference) -> Command:
        p = _as_vec(state.position_m, 3)
        p_d = _as_vec(ref.position_m, 3)
        q = _as_vec(state.quaternion, 4)
        self._integrate(float(state.t_s), p_d - p)
        f, q_d, w_d, _, limited, sat = _outer_kernel(
            p, _as_vec(state.velocity_m_s, 3), q, p_d, _as_vec(ref.velocity_m_s, 3),
            _as_vec(ref.acceleration_m_s2, 3), _as_vec(ref.jerk_m_s3, 3), float(ref.yaw_rad),
            float(ref.yaw_rate_rad_s), self._p_bar, self._params)
        self._tilt_limited = bool(limited)
        self._thrust_saturated = bool(sat)
        inner = self.inner.compute(state, Reference(t_s=ref.t_s, quaternion=self._attitude_setpoint(q, q_d),
                                                    angular_velocity_rad_s=w_d))
        return Command(thrust_n=float(f), torque_body_nm=inner.torque_body_nm, desired_quaternion=q_d,
                       desired_angular_velocity_rad_s=inner.desired_angular_velocity_rad_s)


    def _attitude_setpoint(self, q: np.ndarray, q_d: np.ndarray) -> np.ndarray:
        """What the inner loop is asked to track for the outer loop's q_d (q_d itself)."""
        return q_d


class IbsQuat(_IbsBase):
    """IBS path tracking, quaternion form: (5.26)–(5.28) + H∞ quaternion attitude law (3.15).

    Uses ``ref.position_m``, ``velocity_m_s``, ``acceleration_m_s2``, ``jerk_m_s3``,
    ``yaw_rad``, ``yaw_rate_rad_s``; ``ref.quaternion`` is ignored (q_d is computed).
    """

    name = "ibs-quat"
    gain_family = "quat-path"

    def _make_inner(self, airframe: Airframe) -> Controller:
        return HinfQuatAttitude(airframe, self.inner_family)


class IbsEuler(_IbsBase):
    """IBS path tracking, Euler form: (5.29)–(5.31) + H∞ Euler attitude law (3.38).

    (5.29)'s cθ cφ is R33 of the current attitude, so the outer loop is the quaternion one;
    only the inner loop differs.
    """

    name = "ibs-euler"
    gain_family = "euler-path"

    def _make_inner(self, airframe: Airframe) -> Controller:
        from onboard.control.hinf_euler import HinfEulerAttitude   # the colleague's law, not a copy
        return HinfEulerAttitude(airframe, self.inner_family)

    def _attitude_setpoint(self, q: np.ndarray, q_d: np.ndarray) -> np.ndarray:
        # The per-angle law (3.38) tilts about the current heading's axes: re-express q_d's
        # tilt there, as HinfEulerPath does, or a yaw error rotates the thrust (hinf_euler.py).
        from onboard.control.hinf_euler import heading_setpoint
        return heading_setpoint(q, q_d)
