"""Nonlinear H∞ controllers in quaternion form (thesis Sections 3.2.1–3.2.4).

* ``HinfQuatAttitude`` ("hinf-quat-attitude"): the attitude law (3.15)
  τ = K_q q̃ + K_ω ω̃ + G(ω̃) with the reference thrust f = m g of Section 3.2.1.
* ``HinfQuatPath`` ("hinf-quat"): the path law, thrust (3.25) and torque (3.26), with the
  x/y coupling the thesis leaves unspecified (Fig. 3.1, docs/errata.md E6) designed here:
  the translational part of (3.20) is realised as a desired acceleration, whose
  direction gives the desired attitude q_d and whose derivative gives ω_d.

Conventions (docs/control.md has the derivations):

* q̃ = q⁻¹ ⊗ q_d, short way round (quaternion.error, errata E9); its vector part is the
  attitude error in the current body frame. A positive roll of the vehicle gives a
  negative q̃1 and so a negative (restoring) roll torque.
* ω̃ = R(q̃) ω_d − ω: ω_d is a rate of the desired body frame, mapped into the current
  body frame before it is compared with the gyro.
* G is the gyroscopic torque of the rotors. The plant is J ω̇ = −ω × Jω − ω × h_r + τ with
  h_r = J_r Σ spin_i Ω_i e_z (rotor angular momentum, spins of hummingbird.toml), i.e.
  (3.7) with G(ω) = ω × h_r. The error model J ω̃̇ = S(ω̃)Jω̃ + G(ω̃) − τ (3.16) writes the
  same term as a function of the error; with ω_d = 0 it is +ω × h_r, so the law adds
  G = ω × h_r = h_r [ω_y, −ω_x, 0] and cancels the rotors' gyroscopic torque exactly.

All the arithmetic of one step runs in one numba kernel (``_path_kernel`` /
``_attitude_kernel``) on small float64 arrays; the classes only unpack the dataclasses,
so a step costs ≈ 8 µs (path) / 4 µs (attitude) on the development machine.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from numba import njit, types

from onboard.config import ConfigReader, read_family
from onboard.control.base import Controller
from onboard.control.types import Command, Reference, VehicleState
from onboard.model.airframe import CONFIG_DIR, Airframe
from onboard.model.quaternion import error, from_rotation_matrix, rotation_matrix

GAINS_FILE = CONFIG_DIR / "gains" / "hinf_quat.toml"
FAMILIES = ("attitude", "path1", "path2", "experiments", "path1-thesis", "path2-thesis")
RATE_FEEDFORWARD = ("none", "jerk")


# --------------------------------------------------------------------------------------
# Gains
# --------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class DesignWeights:
    """The synthesis inputs of Theorems 3.2/3.3, kept so the synthesis can be re-run.

    W2, W4 are diagonals (3-vectors). For the path laws the thesis gives only the z
    entries of W1 and W3 (w1z, w3z); they are None for the attitude family.
    """
    gamma: float
    w2: np.ndarray
    w4: np.ndarray
    w1z: float | None = None
    w3z: float | None = None


@dataclasses.dataclass(frozen=True)
class HinfQuatGains:
    """Gains of the H∞ quaternion laws for one scenario family (configs/gains/hinf_quat.toml)."""
    family: str
    k_q: np.ndarray                 # (3,) N·m per unit of quaternion vector error (3.15)
    k_omega: np.ndarray             # (3,) N·m/(rad/s) (3.15)
    k_p: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))   # (3,) 1/s² [x, y, z] (3.20)
    k_v: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))   # (3,) 1/s (3.20)
    k_iz: float = 0.0               # 1/s³, z integral gain (0: the thesis law (3.25) exactly)
    integral_zone_m: float = 0.3    # integrate only while |z̃| is below this (no wind-up in climbs)
    integral_limit_m_s2: float = 0.0   # |i_z| clamp; 0.4 g covers a ±30 % mass error
    max_tilt_rad: float = math.radians(35.0)
    z_acceleration_feedforward: bool = True
    rate_feedforward: str = "jerk"
    design: DesignWeights | None = None
    source: str = ""

    @property
    def has_position_loop(self) -> bool:
        return bool(np.all(self.k_p > 0.0) and np.all(self.k_v > 0.0))


def load_gains(family: str, path: str | Path = GAINS_FILE) -> HinfQuatGains:
    """Read one family's gains; a bad value raises ConfigError naming file, key and reason.

    ``family`` is one of FAMILIES; the ``*-thesis`` families hold the thesis' quoted gains
    verbatim (not flyable at 50 Hz with link latency, docs/control.md §5).
    """
    path = Path(path)
    cfg = read_family(path, family, FAMILIES)
    source = cfg.string("source")
    k_q = np.array(cfg.vector("k_q", 3, min=0.0, strict_min=True))
    k_omega = np.array(cfg.vector("k_omega", 3, min=0.0, strict_min=True))
    design = _read_design(cfg.table("design"), path_law=(family != "attitude"))
    kwargs = {}
    if family != "attitude":
        kwargs = read_translational(cfg)
    cfg.string("notes", "")
    cfg.reject_unknown()
    return HinfQuatGains(family=family, k_q=k_q, k_omega=k_omega, design=design, source=source, **kwargs)


def read_translational(cfg: ConfigReader) -> dict:
    """The translational gains of a path family (k_pxy, k_vxy, k_pz, k_vz, k_iz, the integral
    zone and limit, the tilt limit, the feed-forwards) as HinfQuatGains fields; shared by the
    Euler path law, whose translational part is this law's (hinf_euler.py)."""
    k_pxy = cfg.number("k_pxy", min=0.0, strict_min=True)
    k_vxy = cfg.number("k_vxy", min=0.0, strict_min=True)
    k_pz = cfg.number("k_pz", min=0.0, strict_min=True)
    k_vz = cfg.number("k_vz", min=0.0, strict_min=True)
    tilt = cfg.number("max_tilt_deg", min=0.0, strict_min=True, max=60.0)
    k_iz = cfg.number("k_iz", min=0.0)
    if k_iz >= k_pz * k_vz:
        # Routh–Hurwitz for s³ + k_vz s² + k_pz s + k_iz.
        raise cfg.error("k_iz", f"must be < k_pz * k_vz = {k_pz * k_vz:g} for a stable z loop (got {k_iz:g})")
    return dict(
        k_iz=k_iz,
        integral_zone_m=cfg.number("integral_zone_m", min=0.0, strict_min=True),
        integral_limit_m_s2=cfg.number("integral_limit_m_s2", min=0.0),
        k_p=np.array([k_pxy, k_pxy, k_pz]),
        k_v=np.array([k_vxy, k_vxy, k_vz]),
        max_tilt_rad=math.radians(tilt),
        z_acceleration_feedforward=cfg.boolean("z_acceleration_feedforward"),
        rate_feedforward=cfg.string("rate_feedforward", choices=list(RATE_FEEDFORWARD)),
    )


def _read_design(cfg: ConfigReader, path_law: bool) -> DesignWeights:
    gamma = cfg.number("gamma", min=1.0, strict_min=True)   # the bounds need γ > 1
    w2 = np.array(cfg.vector("w2", 3, min=0.0, strict_min=True))
    w4 = np.array(cfg.vector("w4", 3, min=0.0, strict_min=True))
    w1z = cfg.number("w1z", min=0.0, strict_min=True) if path_law else None
    w3z = cfg.number("w3z", min=0.0, strict_min=True) if path_law else None
    cfg.reject_unknown()
    return DesignWeights(gamma=gamma, w2=w2, w4=w4, w1z=w1z, w3z=w3z)


# --------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------

# Layout of the parameter vector the kernels read (built once per controller).
_KQ, _KW, _KP, _KV = 0, 3, 6, 9
_MASS, _G, _TAN_TILT, _FMIN, _FMAX, _JR, _ZFF, _RATE_FF, _R33_MIN, _TZ_MIN, _KIZ, _IZONE, _ILIM = range(12, 25)
_SPIN = 25                    # the rotors' spins (+1 counter-clockwise seen from above), 4 entries
_NPARAM = 29


@njit(cache=True)
def _attitude_torque(q, omega, q_d, omega_d, params, rotor_speed, tau):
    """(3.15)/(3.26): τ = K_q q̃ + K_ω ω̃ + G, written into `tau`. Returns (q̃, ω_d in the
    current body frame)."""
    e = error(q_d, q)                              # q̃ = q⁻¹ ⊗ q_d, e0 ≥ 0 (errata E9)
    w_d = rotation_matrix(e) @ omega_d             # desired-body rate seen in the current body frame
    h_r = params[_JR] * (params[_SPIN] * rotor_speed[0] + params[_SPIN + 1] * rotor_speed[1]
                         + params[_SPIN + 2] * rotor_speed[2] + params[_SPIN + 3] * rotor_speed[3])
    for i in range(3):
        tau[i] = params[_KQ + i] * e[1 + i] + params[_KW + i] * (w_d[i] - omega[i])
    # G = ω × (h_r e_z): cancels the plant's −ω × h_r (module docstring, docs/control.md §2).
    tau[0] += h_r * omega[1]
    tau[1] -= h_r * omega[0]
    return e, w_d


@njit(cache=True)
def _attitude_kernel(q, omega, q_d, omega_d, params, rotor_speed):
    tau = np.empty(3)
    e, w_d = _attitude_torque(q, omega, q_d, omega_d, params, rotor_speed, tau)
    return params[_MASS] * params[_G], tau, w_d


# The path kernel is compiled for exactly this signature (C-contiguous float64 vectors, float
# scalars) and checks the vectors' lengths itself, so that a step can hand it the estimate's
# and the reference's arrays as they are: numba's dispatcher refuses any other type with a
# TypeError, the kernel a wrong length with a ValueError, and only then does compute() convert
# (or refuse with the reason) through _as_vec — nine conversions a step cost more than the law.
# It writes [τ, q_d, ω_d in the body frame] into the caller's `out` and returns only floats:
# an array a kernel returns costs its boxing, more than the caller's np.empty.
_VEC = types.float64[::1]
_PATH_SIGNATURE = (_VEC,) * 8 + (types.float64,) * 3 + (types.boolean, types.float64) + (_VEC,) * 3
_PATH_VECTOR_LENGTHS = (3, 3, 4, 3, 3, 3, 3, 3)


@njit([_PATH_SIGNATURE], cache=True)
def _path_kernel(p, v, q, omega, p_d, v_d, a_d, j_d, yaw_d, yaw_rate_d, i_z, integrate, dt, params,
                 rotor_speed, out):
    """One step of the path law: (3.20) translational part → q_d, ω_d; (3.25) thrust; (3.26) torque.
    With `integrate`, first the Euler step of i_z = k_iz ∫ z̃ dt over `dt`, frozen outside the
    zone (anti-wind-up); writes [τ, q_d, ω_d in the body frame] into `out` (10) and returns
    (f, i_z)."""
    if (p.shape[0] != 3 or v.shape[0] != 3 or q.shape[0] != 4 or omega.shape[0] != 3 or p_d.shape[0] != 3
            or v_d.shape[0] != 3 or a_d.shape[0] != 3 or j_d.shape[0] != 3 or rotor_speed.shape[0] != 4
            or out.shape[0] != 10):
        raise ValueError("a vector of the wrong length")
    if integrate:
        ez = p_d[2] - p[2]
        if abs(ez) < params[_IZONE]:
            # min(max(i_z + k_iz z̃ dt, −lim), lim), as Python's min and max pick
            lim = params[_ILIM]
            i_z = i_z + params[_KIZ] * ez * dt
            if -lim > i_z:
                i_z = -lim
            if lim < i_z:
                i_z = lim
    # The vectors of the step are scalars (each small array is an allocation), the operations
    # those of the vector forms in the comments, term for term.
    g = params[_G]
    # desired acceleration a = a_d + K_p p̃ + K_v ṽ (u of (3.20), sign as in docs)
    ax = a_d[0] + params[_KP] * (p_d[0] - p[0]) + params[_KV] * (v_d[0] - v[0])
    ay = a_d[1] + params[_KP + 1] * (p_d[1] - p[1]) + params[_KV + 1] * (v_d[1] - v[1])
    az = a_d[2] + params[_KP + 2] * (p_d[2] - p[2]) + params[_KV + 2] * (v_d[2] - v[2])
    if params[_ZFF] == 0.0:
        az -= a_d[2]    # (3.25) exactly as printed, without the z̈_d feed-forward
    # Thrust vector per unit mass, t = a + g e; it must point up to define an attitude.
    tx, ty, tz = ax, ay, az + g
    if tz < params[_TZ_MIN]:
        tz = params[_TZ_MIN]
    # Tilt limit: keep the vertical part (altitude first), shorten the horizontal part.
    h = math.sqrt(tx * tx + ty * ty)
    h_max = tz * params[_TAN_TILT]
    limited = h > h_max
    if limited:
        tx *= h_max / h
        ty *= h_max / h
    c = math.sqrt(tx * tx + ty * ty + tz * tz)
    b30, b31, b32 = tx / c, ty / c, tz / c                  # b3 = t / |t|
    # Yaw: b1 ⊥ y_c = [−sin ψ, cos ψ, 0] makes ψ_d the Z-Y-X yaw of R_d (= q3d of the thesis
    # for small tilt); b1 = y_c × b3 is well defined below 90° of tilt.
    sy, cy = math.sin(yaw_d), math.cos(yaw_d)
    b10, b11, b12 = cy * b32, sy * b32, -sy * b31 - cy * b30
    n1 = math.sqrt(b10 * b10 + b11 * b11 + b12 * b12)
    b10, b11, b12 = b10 / n1, b11 / n1, b12 / n1            # b1 /= |b1|
    # b2 = b3 × b1
    b20, b21, b22 = b31 * b12 - b32 * b11, b32 * b10 - b30 * b12, b30 * b11 - b31 * b10
    r_d = np.empty((3, 3))                                  # R_d = [b1 b2 b3]
    r_d[0, 0], r_d[1, 0], r_d[2, 0] = b10, b11, b12
    r_d[0, 1], r_d[1, 1], r_d[2, 1] = b20, b21, b22
    r_d[0, 2], r_d[1, 2], r_d[2, 2] = b30, b31, b32
    q_d = from_rotation_matrix(r_d)
    # (3.25): f = (k_pz z̃ + k_vz ṽ_z + g [+ z̈_d]) m / (q0² − q1² − q2² + q3²); the
    # denominator is R33 of the current attitude, floored so a large tilt cannot blow it up.
    r33 = q[0] * q[0] - q[1] * q[1] - q[2] * q[2] + q[3] * q[3]
    if r33 < params[_R33_MIN]:
        r33 = params[_R33_MIN]
    # i_z: the z integral term (an extension, docs/control.md §3.3); it corrects the thrust
    # magnitude only, as a mass error would, and not the thrust direction.
    f = params[_MASS] * (tz + i_z) / r33
    f = min(max(f, params[_FMIN]), params[_FMAX])
    # ω_d by differential flatness: with the reference jerk as ṫ, ṫ = ċ b3 + c (ω × b3) and
    # ω × b3 = ω_y b1 − ω_x b2 give ω_x = −h·b2, ω_y = h·b1, h = (ṫ − (b3·ṫ) b3)/c.
    w_d = np.zeros(3)
    if params[_RATE_FF] > 0.0 and not limited:
        jx, jy = j_d[0], j_d[1]
        jz = j_d[2] if params[_ZFF] != 0.0 else 0.0
        d3 = jx * b30 + jy * b31 + jz * b32
        h0 = (jx - d3 * b30) / c
        h1 = (jy - d3 * b31) / c
        h2 = (jz - d3 * b32) / c
        w_d[0] = -(h0 * b20 + h1 * b21 + h2 * b22)
        w_d[1] = h0 * b10 + h1 * b11 + h2 * b12
    # Yaw rate: ψ̇ = (sin φ ω_y + cos φ ω_z)/cos θ (Z-Y-X), written with R_d's last row.
    w_d[2] = (yaw_rate_d * (1.0 - r_d[2, 0] * r_d[2, 0]) - r_d[2, 1] * w_d[1]) / r_d[2, 2]
    e, w_body = _attitude_torque(q, omega, q_d, w_d, params, rotor_speed, out[0:3])
    out[3:7] = q_d
    out[7:10] = w_body
    return f, i_z


def _as_vec(x, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"expected a vector of {n} numbers, got shape {a.shape}")
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


# --------------------------------------------------------------------------------------
# Controllers
# --------------------------------------------------------------------------------------

class _HinfQuatBase(Controller):
    gain_family = "path1"

    def __init__(self, airframe: Airframe, gains: HinfQuatGains | str | None = None):
        if isinstance(gains, str):
            gains = load_gains(gains)
        super().__init__(airframe, gains)
        g = self.gains
        kf = airframe.thrust_coeff_n_per_rad_s2
        p = np.zeros(_NPARAM)
        p[_KQ:_KQ + 3] = g.k_q
        p[_KW:_KW + 3] = g.k_omega
        p[_KP:_KP + 3] = g.k_p
        p[_KV:_KV + 3] = g.k_v
        p[_MASS] = airframe.mass_kg
        p[_G] = airframe.gravity_m_s2
        p[_TAN_TILT] = math.tan(g.max_tilt_rad)
        p[_FMIN] = 4.0 * kf * airframe.rotor_speed_min_rad_s ** 2
        p[_FMAX] = 4.0 * kf * airframe.rotor_speed_max_rad_s ** 2
        p[_JR] = airframe.rotor_inertia_kg_m2
        p[_ZFF] = 1.0 if g.z_acceleration_feedforward else 0.0
        p[_RATE_FF] = float(RATE_FEEDFORWARD.index(g.rate_feedforward))
        p[_R33_MIN] = 0.5                       # cos 60°: at most doubles the thrust (3.25)
        p[_TZ_MIN] = p[_FMIN] / airframe.mass_kg
        p[_KIZ] = g.k_iz
        p[_IZONE] = g.integral_zone_m
        p[_ILIM] = g.integral_limit_m_s2
        p[_SPIN:_SPIN + 4] = airframe.rotor_spin
        self._params = p
        self._f_min_n, self._f_max_n = float(p[_FMIN]), float(p[_FMAX])   # Python floats: compared every step
        # Without rotor telemetry, assume hover: the spins cancel and G = 0.
        self._hover = np.full(4, airframe.hover_rotor_speed_rad_s)

    @classmethod
    def default_gains(cls) -> HinfQuatGains:
        return load_gains(cls.gain_family)

    def _rotors(self, state: VehicleState) -> np.ndarray:
        return self._hover if state.rotor_speed_rad_s is None else _as_vec(state.rotor_speed_rad_s, 4)


class HinfQuatAttitude(_HinfQuatBase):
    """Attitude stabilisation (3.15): τ = K_q q̃ + K_ω ω̃ + G, f = m g (Section 3.2.1).

    Tracks ``ref.quaternion`` and ``ref.angular_velocity_rad_s`` (desired body rates);
    position, velocity and yaw fields of the reference are ignored. Any gain family works
    (only K_q, K_ω are used). The Command logs q_d and ω_d mapped into the current body
    frame (the ω_d that enters ω̃).
    """

    name = "hinf-quat-attitude"
    gain_family = "attitude"

    def compute(self, state: VehicleState, ref: Reference) -> Command:
        q_d = _as_vec(ref.quaternion, 4)
        f, tau, w_d = _attitude_kernel(_as_vec(state.quaternion, 4), _as_vec(state.angular_velocity_rad_s, 3),
                                       q_d, _as_vec(ref.angular_velocity_rad_s, 3), self._params,
                                       self._rotors(state))
        return Command(thrust_n=float(f), torque_body_nm=tau, desired_quaternion=q_d.copy(),
                       desired_angular_velocity_rad_s=w_d)


class HinfQuatPath(_HinfQuatBase):
    """Path tracking: thrust (3.25), torque (3.26), x/y coupling of docs/control.md §3.

    Uses ``ref.position_m``, ``velocity_m_s``, ``acceleration_m_s2``, ``jerk_m_s3``,
    ``yaw_rad`` and ``yaw_rate_rad_s``; ``ref.quaternion`` is ignored (q_d is computed).
    The only internal state is the optional z integral term (``gains.k_iz``), advanced by
    the time between successive ``state.t_s``; ``reset()`` clears it.
    """

    name = "hinf-quat"
    gain_family = "path1"

    def __init__(self, airframe: Airframe, gains: HinfQuatGains | str | None = None):
        super().__init__(airframe, gains)
        if not self.gains.has_position_loop:
            raise ValueError(f"gain family {self.gains.family!r} has no position gains; "
                             "hinf-quat needs a path family (path1, path2, experiments)")
        self._integrating = self.gains.k_iz > 0.0     # asked every step
        self.reset()

    def reset(self) -> None:
        self._i_z = 0.0
        self._t_prev: float | None = None
        self._saturated = False

    @property
    def integral_m_s2(self) -> float:
        """The z integral term now (m/s²), for logs."""
        return self._i_z

    def compute(self, state: VehicleState, ref: Reference) -> Command:
        # i_z's step runs in the kernel, over the time since the last call; frozen while the
        # last thrust command was saturated (anti-wind-up).
        integrate, dt = False, 0.0
        if self._integrating:
            t = float(state.t_s)
            dt = 0.0 if self._t_prev is None else min(max(t - self._t_prev, 0.0), 0.1)
            integrate = not self._saturated
        rotors = state.rotor_speed_rad_s
        if rotors is None:
            rotors = self._hover
        yaw_d, yaw_rate_d = float(ref.yaw_rad), float(ref.yaw_rate_rad_s)
        out = np.empty(10)
        try:
            f, i_z = _path_kernel(state.position_m, state.velocity_m_s, state.quaternion,
                                  state.angular_velocity_rad_s, ref.position_m, ref.velocity_m_s,
                                  ref.acceleration_m_s2, ref.jerk_m_s3, yaw_d, yaw_rate_d, self._i_z,
                                  integrate, dt, self._params, rotors, out)
        except (TypeError, ValueError):
            # not all float64 C arrays of the right lengths: converted (a copy, so also from a
            # read-only array), or refused with the reason
            vectors = (state.position_m, state.velocity_m_s, state.quaternion, state.angular_velocity_rad_s,
                       ref.position_m, ref.velocity_m_s, ref.acceleration_m_s2, ref.jerk_m_s3)
            vectors = tuple(np.array(_as_vec(x, n)) for x, n in zip(vectors, _PATH_VECTOR_LENGTHS))
            f, i_z = _path_kernel(*vectors, yaw_d, yaw_rate_d, self._i_z, integrate, dt, self._params,
                                  np.array(self._rotors(state)), out)
        if self._integrating:
            self._t_prev = t
        self._i_z = i_z
        self._saturated = f <= self._f_min_n or f >= self._f_max_n
        return Command(f, out[0:3], out[3:7], out[7:10])
