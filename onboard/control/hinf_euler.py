"""Nonlinear H∞ controllers in Euler-angle form (thesis Sections 3.4.1, 3.4.2, Appendix A).

* ``HinfEulerAttitude`` ("hinf-euler-attitude"): the attitude law (3.38)
  τ_E = K_ζ ζ̃ + K_η η̃ + G(η̃) with the reference thrust f = m g of (3.30).
* ``HinfEulerPath`` ("hinf-euler"): thrust (3.48) f = (k_pz z̃ + k_vz ṽ_z + g [+ z̈_d]) m/(cφ cθ)
  and torque (3.49) (= (3.38) about the desired attitude of the path), with the x/y coupling
  of the quaternion path law (docs/control.md §3, errata E6) reused, not copied.

Decisions (docs/control.md §8 has the derivations):

* ζ = [φ, θ, ψ] are the Z-Y-X angles of R_θ (3.29)/(A.5) (``onboard.model.euler``);
  ζ_d those of ``ref.quaternion``. ζ̃ = ζ_d − ζ with every entry wrapped to (−π, π], so a yaw
  error is taken the short way round. A positive roll gives ζ̃_φ < 0 and a negative
  (restoring) roll torque.
* η. The thesis sets η = ζ̇ = ω under its small-angle assumption (3.30). Tandem's default
  (``eta = "body-rate"``) keeps η = ω, the body rate, with η̃ = R(q̃) ω_d − ω exactly as the
  quaternion law (ω_d, a desired-body rate, mapped into the current body frame). Reasons:
  the design model J η̇ = S(η)Jη − G + τ_E of (3.32) is *exact* for η = ω (it is Euler's
  equation) and only approximate for η = ζ̇; the damping term −K_η ω is then passive at any
  attitude and has no singularity at θ = ±90°; and the inner-loop contract (desired body
  rates in ``ref.angular_velocity_rad_s``) is the same as ``HinfQuatAttitude``'s, so an outer
  loop can swap one for the other. ``eta = "euler-rate"`` uses the exact map instead,
  η = W(ζ) ω, η_d = W(ζ_d) ω_d, so that ζ̃̇ = η̃ holds exactly, as (3.32) states; it is
  kept for comparison (docs/control.md §8).
* G is the rotors' gyroscopic torque, cancelled as in the quaternion law: the plant is
  J ω̇ = −ω × Jω − ω × h_r + τ (h_r = J_r Σ spin_i Ω_i e_z), the thesis' G(ω) of (3.29)/(A.33)
  is ω × h_r, and the G(η̃) of the error model (3.32) evaluates, for η_d = 0, to +ω × h_r in
  the measured ω (docs/control.md §2, "The gyroscopic term G"). The law adds
  G = h_r [ω_y, −ω_x, 0]; it does not depend on the choice of η.

All per-step arithmetic runs in numba kernels. The path law calls the quaternion path
law's kernel for its desired attitude, desired rate and thrust (that thrust *is* (3.48):
the quaternion law divides by R33 = q0² − q1² − q2² + q3² = cφ cθ) and replaces its torque
by the Euler torque (3.49).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from numba import njit

from onboard.config import read_family
from onboard.control.base import Controller
from onboard.control.hinf_quat import (
    DesignWeights,
    HinfQuatGains,
    HinfQuatPath,
    _as_vec,
    _read_design,
    read_translational,
)
from onboard.control.types import Command, Reference, VehicleState
from onboard.model import euler
from onboard.model.airframe import CONFIG_DIR, Airframe
from onboard.model.quaternion import error, from_euler, rotation_matrix

GAINS_FILE = CONFIG_DIR / "gains" / "hinf_euler.toml"
FAMILIES = ("attitude", "path1", "path2", "attitude-thesis", "path-thesis")
ATTITUDE_FAMILIES = ("attitude", "attitude-thesis")
ETA_CHOICES = ("body-rate", "euler-rate")


# --------------------------------------------------------------------------------------
# Gains
# --------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class HinfEulerGains:
    """Gains of the H∞ Euler laws for one scenario family (configs/gains/hinf_euler.toml)."""
    family: str
    k_zeta: np.ndarray              # (3,) N·m/rad [φ, θ, ψ] (3.38)
    k_eta: np.ndarray               # (3,) N·m/(rad/s) (3.38)
    eta: str = "body-rate"          # what η is (module docstring)
    k_p: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))   # (3,) 1/s² [x, y, z]
    k_v: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))   # (3,) 1/s
    k_iz: float = 0.0               # 1/s³, z integral (0: (3.48) exactly)
    integral_zone_m: float = 0.3
    integral_limit_m_s2: float = 0.0
    max_tilt_rad: float = math.radians(35.0)
    z_acceleration_feedforward: bool = True
    rate_feedforward: str = "jerk"
    design: DesignWeights | None = None
    source: str = ""

    @property
    def has_position_loop(self) -> bool:
        return bool(np.all(self.k_p > 0.0) and np.all(self.k_v > 0.0))

    def guidance_gains(self) -> HinfQuatGains:
        """The translational part as HinfQuatGains, to drive the quaternion law's guidance.

        Only the position loop, tilt limit, feed-forward switches and z integral of the
        result are used; its attitude gains are placeholders (the Euler torque replaces the
        quaternion torque).
        """
        return HinfQuatGains(
            family=self.family, k_q=np.ones(3), k_omega=np.ones(3), k_p=self.k_p.copy(), k_v=self.k_v.copy(),
            k_iz=self.k_iz, integral_zone_m=self.integral_zone_m, integral_limit_m_s2=self.integral_limit_m_s2,
            max_tilt_rad=self.max_tilt_rad, z_acceleration_feedforward=self.z_acceleration_feedforward,
            rate_feedforward=self.rate_feedforward, design=self.design, source=self.source)


def load_gains(family: str, path: str | Path = GAINS_FILE) -> HinfEulerGains:
    """Read one family's gains; a bad value raises ConfigError naming file, key and reason.

    ``family`` is one of FAMILIES; ``attitude-thesis`` and ``path-thesis`` hold the thesis'
    quoted gains of Section 3.5 verbatim (not flyable at 50 Hz, docs/control.md §8).
    """
    path = Path(path)
    cfg = read_family(path, family, FAMILIES)
    source = cfg.string("source")
    k_zeta = np.array(cfg.vector("k_zeta", 3, min=0.0, strict_min=True))
    k_eta = np.array(cfg.vector("k_eta", 3, min=0.0, strict_min=True))
    eta = cfg.string("eta", choices=list(ETA_CHOICES))
    path_law = family not in ATTITUDE_FAMILIES
    design = _read_design(cfg.table("design"), path_law=path_law)
    kwargs = {}
    if path_law:
        kwargs = read_translational(cfg)
    cfg.string("notes", "")
    cfg.reject_unknown()
    return HinfEulerGains(family=family, k_zeta=k_zeta, k_eta=k_eta, eta=eta, design=design,
                          source=source, **kwargs)


# --------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------

_KZ, _KE = 0, 3
_JR, _ETA_EULER, _MASS, _G = 6, 7, 8, 9
_NPARAM = 10


@njit(cache=True)
def _euler_torque(q, omega, q_d, omega_d, params, rotor_speed, spin):
    """(3.38)/(3.49): τ_E = K_ζ ζ̃ + K_η η̃ + G.

    ``omega_d`` is the desired *body* rate (of the desired body frame), as in the
    quaternion law. Returns (τ, ζ̃, ω_d mapped into the current body frame).
    """
    zeta = euler.from_quaternion(q)
    zeta_d = euler.from_quaternion(q_d)
    e_zeta = euler.angle_error(zeta_d, zeta)
    e = error(q_d, q)
    w_d = rotation_matrix(e) @ omega_d            # desired-body rate seen in the current body frame
    if params[_ETA_EULER] != 0.0:
        # η = ζ̇ exactly: η̃ = W(ζ_d) ω_d − W(ζ) ω, so that ζ̃̇ = η̃ as (3.32) states.
        e_eta = euler.rate_matrix(zeta_d) @ omega_d - euler.rate_matrix(zeta) @ omega
    else:
        # η = ω (the thesis' small-angle η = ζ̇ ≈ ω, exact in J η̇ = τ): η̃ = R(q̃) ω_d − ω.
        e_eta = w_d - omega
    h_r = params[_JR] * (spin[0] * rotor_speed[0] + spin[1] * rotor_speed[1]
                         + spin[2] * rotor_speed[2] + spin[3] * rotor_speed[3])
    tau = np.empty(3)
    for i in range(3):
        tau[i] = params[_KZ + i] * e_zeta[i] + params[_KE + i] * e_eta[i]
    # G = ω × (h_r e_z): cancels the plant's −ω × h_r (docs/control.md §2).
    tau[0] += h_r * omega[1]
    tau[1] -= h_r * omega[0]
    return tau, e_zeta, w_d


@njit(cache=True)
def heading_setpoint(q, q_d):
    """q_d with its roll and pitch re-expressed for the CURRENT heading ψ (yaw kept at ψ_d).

    (3.49) drives φ → φ_d and θ → θ_d separately, but φ_d, θ_d of the guidance's q_d are
    tilts about the axes of the *desired* heading ψ_d, while φ, θ tilt the thrust about the
    axes of the current heading ψ. While ψ̃ ≠ 0 the thrust then points Rz(−ψ̃) away from
    where the position loop asked, a rotated actuator in the x/y loop. Solving
    b3_d = Rz(ψ) Ry(θ_c) Rx(φ_c) e3 for (φ_c, θ_c) with the measured ψ removes that: the
    thrust direction is the guidance's at every ψ, and at ψ = ψ_d the set-point is q_d itself.
    """
    r = rotation_matrix(q_d)
    zeta = euler.from_quaternion(q)
    psi_d = euler.from_quaternion(q_d)[2]
    c, s = math.cos(zeta[2]), math.sin(zeta[2])
    vx = c * r[0, 2] + s * r[1, 2]             # Rz(−ψ) b3_d = [cφ sθ, −sφ, cφ cθ]
    vy = -s * r[0, 2] + c * r[1, 2]
    phi_c = math.asin(min(1.0, max(-1.0, -vy)))
    theta_c = math.atan2(vx, r[2, 2])
    return from_euler(phi_c, theta_c, psi_d)


@njit(cache=True)
def _from_current_body(q, q_d, w_body):
    """ω_d of the desired body frame from its image R(q̃) ω_d in the current body frame."""
    return rotation_matrix(error(q_d, q)).T @ w_body


# --------------------------------------------------------------------------------------
# Controllers
# --------------------------------------------------------------------------------------

class _HinfEulerBase(Controller):
    gain_family = "path1"

    def __init__(self, airframe: Airframe, gains: HinfEulerGains | str | None = None):
        if isinstance(gains, str):
            gains = load_gains(gains)
        super().__init__(airframe, gains)
        g = self.gains
        p = np.zeros(_NPARAM)
        p[_KZ:_KZ + 3] = g.k_zeta
        p[_KE:_KE + 3] = g.k_eta
        p[_JR] = airframe.rotor_inertia_kg_m2
        p[_ETA_EULER] = float(ETA_CHOICES.index(g.eta))
        p[_MASS] = airframe.mass_kg
        p[_G] = airframe.gravity_m_s2
        self._params = p
        self._spin = airframe.rotor_spin.astype(np.float64)
        # Without rotor telemetry, assume hover: the spins cancel and G = 0.
        self._hover = np.full(4, airframe.hover_rotor_speed_rad_s)

    @classmethod
    def default_gains(cls) -> HinfEulerGains:
        return load_gains(cls.gain_family)

    def _rotors(self, state: VehicleState) -> np.ndarray:
        return self._hover if state.rotor_speed_rad_s is None else _as_vec(state.rotor_speed_rad_s, 4)


class HinfEulerAttitude(_HinfEulerBase):
    """Attitude stabilisation (3.38): τ_E = K_ζ ζ̃ + K_η η̃ + G, f = m g (3.30).

    Tracks ``ref.quaternion`` (→ ζ_d, Z-Y-X) and ``ref.angular_velocity_rad_s`` (desired
    body rates), exactly the inputs ``HinfQuatAttitude`` uses, so it serves as an inner loop
    (``Reference(t_s, quaternion=q_d, angular_velocity_rad_s=ω_d)``). Position, velocity
    and yaw fields of the reference are ignored. Any gain family works (only K_ζ, K_η, η
    are used). The Command logs q_d and ω_d mapped into the current body frame.
    """

    name = "hinf-euler-attitude"
    gain_family = "attitude"

    def compute(self, state: VehicleState, ref: Reference) -> Command:
        q_d = _as_vec(ref.quaternion, 4)
        tau, _, w_d = _euler_torque(_as_vec(state.quaternion, 4), _as_vec(state.angular_velocity_rad_s, 3),
                                    q_d, _as_vec(ref.angular_velocity_rad_s, 3), self._params,
                                    self._rotors(state), self._spin)
        return Command(thrust_n=float(self._params[_MASS] * self._params[_G]), torque_body_nm=tau,
                       desired_quaternion=q_d.copy(), desired_angular_velocity_rad_s=w_d)


class HinfEulerPath(_HinfEulerBase):
    """Path tracking: thrust (3.48), torque (3.49), x/y coupling of docs/control.md §3.

    The translational part — desired acceleration a = a_d + K_p p̃ + K_v ṽ, its direction
    as the desired attitude (ψ_d from the path), ω_d from the path jerk, the thrust (3.48)
    with its cφ cθ denominator (floored at 0.5), the tilt limit and the optional z integral
    with its anti-wind-up — is the quaternion path law's (``HinfQuatPath``), run with this
    family's translational gains; the torque is the Euler law (3.49) about that q_d, ω_d.
    Uses ``ref.position_m``, ``velocity_m_s``, ``acceleration_m_s2``, ``jerk_m_s3``,
    ``yaw_rad``, ``yaw_rate_rad_s``; ``reset()`` clears the z integral.
    """

    name = "hinf-euler"
    gain_family = "path1"

    def __init__(self, airframe: Airframe, gains: HinfEulerGains | str | None = None):
        super().__init__(airframe, gains)
        if not self.gains.has_position_loop:
            raise ValueError(f"gain family {self.gains.family!r} has no position gains; "
                             "hinf-euler needs a path family (path1, path2, path-thesis)")
        self._guidance = HinfQuatPath(airframe, self.gains.guidance_gains())

    def reset(self) -> None:
        self._guidance.reset()

    @property
    def integral_m_s2(self) -> float:
        """The z integral term now (m/s²), for logs."""
        return self._guidance.integral_m_s2

    def compute(self, state: VehicleState, ref: Reference) -> Command:
        guide = self._guidance.compute(state, ref)     # f of (3.48), q_d, R(q̃) ω_d
        q = _as_vec(state.quaternion, 4)
        q_g = guide.desired_quaternion
        q_d = heading_setpoint(q, q_g)                # roll/pitch for the current heading
        # The guidance's ω_d already seen in the current body frame stays what η̃ compares with.
        omega_d = _from_current_body(q, q_d, guide.desired_angular_velocity_rad_s)
        tau, _, w_d = _euler_torque(q, _as_vec(state.angular_velocity_rad_s, 3), q_d, omega_d,
                                    self._params, self._rotors(state), self._spin)
        # Log the guidance's q_d (the attitude aimed for); q_d here is a per-angle set-point.
        return Command(thrust_n=guide.thrust_n, torque_body_nm=tau, desired_quaternion=q_g,
                       desired_angular_velocity_rad_s=w_d)
