"""PD² attitude controller (thesis Section 5.3.1.1, eq. (5.32); its ref. [31]).

``Pd2Attitude`` ("pd2"): the law (5.32) as read here (docs/control-ibs-pd2.md §1):

    τ = ω × Jω + G + (μ3 + μ2 μ1) q̃ + μ1 J q̃̇ + μ2 ω̃,        f = m g

Conventions as in hinf_quat.py: q̃ = q⁻¹ ⊗ q_d short way round, its vector part in the
current body frame; ω̃ = R(q̃) ω_d − ω; G = ω × h_r cancels the rotors' gyroscopic torque.

Readings (errata E20, E21 of the report):

* "μ1 J q̃" is read as μ1 J q̃̇ (the printed term has units N·m only if μ1 is s⁻²·…, and
  the backstepping that produces (μ3 + μ2 μ1) needs the derivative). q̃̇ is not
  differentiated numerically: it is the error kinematics q̃̇ = ½ (q̃0 I − S(q̃)) ω̃
  (exact for q̃ = q⁻¹ ⊗ q_d with ω̃ as above), so the law stays memoryless.
* Signs: with z = ω̃ + μ1 q̃ and V = 2 μ3 (1 − q̃0) + ½ zᵀ J z, the law with *plus* signs
  gives J ż = −μ2 z − μ3 q̃ and V̇ = −μ3 q̃ᵀ μ1 q̃ − zᵀ μ2 z ≤ 0 (for ω_d = 0). The printed
  minus signs belong to the error q_d⁻¹ ⊗ q of ref. [31]; with the q̃ of (3.15) (whose
  gains are positive with plus signs) they would be destabilising.

μ1, μ2 are per-axis (diagonal), μ3 a scalar (the Lyapunov argument above needs μ3 scalar,
μ1, μ2 only diagonal). Linearised per axis the loop is
s² + (μ1/2 + μ2/J) s + (μ3 + μ1 μ2)/(2J); configs/gains/pd2.toml chooses μ so that this is
exactly the H∞ attitude loop's s² + (K_ω/J) s + K_q/(2J).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from numba import njit

from onboard.config import read_family
from onboard.control.base import Controller
from onboard.control.types import Command, Reference, VehicleState
from onboard.model.airframe import CONFIG_DIR, Airframe
from onboard.model.quaternion import error, rotation_matrix

GAINS_FILE = CONFIG_DIR / "gains" / "pd2.toml"
FAMILIES = ("attitude",)


@dataclasses.dataclass(frozen=True)
class Pd2Gains:
    """μ gains of (5.32) (configs/gains/pd2.toml)."""
    family: str
    mu1: np.ndarray        # (3,) 1/s: slope of the backstepping surface z = ω̃ + μ1 q̃
    mu2: np.ndarray        # (3,) N·m/(rad/s): gain on z
    mu3: float             # N·m per unit of quaternion vector error
    source: str = ""


def load_gains(family: str = "attitude", path: str | Path = GAINS_FILE) -> Pd2Gains:
    """Read one family; a bad value raises ConfigError naming file, key and reason."""
    path = Path(path)
    cfg = read_family(path, family, FAMILIES)
    source = cfg.string("source")
    mu1 = np.array(cfg.vector("mu1", 3, min=0.0, strict_min=True))
    mu2 = np.array(cfg.vector("mu2", 3, min=0.0, strict_min=True))
    mu3 = cfg.number("mu3", min=0.0, strict_min=True)
    cfg.string("notes", "")
    cfg.reject_unknown()
    return Pd2Gains(family=family, mu1=mu1, mu2=mu2, mu3=mu3, source=source)


@njit(cache=True)
def _pd2_kernel(q, omega, q_d, omega_d, mu1, mu2, mu3, inertia, h_r):
    """(5.32): returns (τ, q̃, ω_d in the current body frame)."""
    e = error(q_d, q)                               # q̃ = q⁻¹ ⊗ q_d, e0 ≥ 0
    w_d = rotation_matrix(e) @ omega_d
    wt = w_d - omega                                # ω̃
    # q̃̇ (vector part) = ½ (q̃0 ω̃ − q̃ × ω̃): exact error kinematics, no differentiation.
    ed = np.empty(3)
    ed[0] = 0.5 * (e[0] * wt[0] - (e[2] * wt[2] - e[3] * wt[1]))
    ed[1] = 0.5 * (e[0] * wt[1] - (e[3] * wt[0] - e[1] * wt[2]))
    ed[2] = 0.5 * (e[0] * wt[2] - (e[1] * wt[1] - e[2] * wt[0]))
    jw = inertia * omega
    tau = np.empty(3)
    # ω × Jω cancels the plant's −ω × Jω.
    tau[0] = omega[1] * jw[2] - omega[2] * jw[1]
    tau[1] = omega[2] * jw[0] - omega[0] * jw[2]
    tau[2] = omega[0] * jw[1] - omega[1] * jw[0]
    for i in range(3):
        tau[i] += (mu3 + mu2[i] * mu1[i]) * e[1 + i] + mu1[i] * inertia[i] * ed[i] + mu2[i] * wt[i]
    # G = ω × (h_r e_z), as in hinf_quat._attitude_torque.
    tau[0] += h_r * omega[1]
    tau[1] -= h_r * omega[0]
    return tau, e, w_d


def _as_vec(x, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"expected a vector of {n} numbers, got shape {a.shape}")
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


class Pd2Attitude(Controller):
    """PD² attitude stabilisation (5.32), f = m g.

    Tracks ``ref.quaternion`` and ``ref.angular_velocity_rad_s`` (desired body rates); the
    position part of the reference is ignored. Memoryless. The Command logs q_d and ω_d
    mapped into the current body frame.
    """

    name = "pd2"
    gain_family = "attitude"

    def __init__(self, airframe: Airframe, gains: Pd2Gains | str | None = None):
        if isinstance(gains, str):
            gains = load_gains(gains)
        super().__init__(airframe, gains)
        g = self.gains
        self._mu1 = np.ascontiguousarray(g.mu1, dtype=np.float64)
        self._mu2 = np.ascontiguousarray(g.mu2, dtype=np.float64)
        self._mu3 = float(g.mu3)
        self._inertia = np.ascontiguousarray(airframe.inertia_kg_m2, dtype=np.float64)
        self._jr = float(airframe.rotor_inertia_kg_m2)
        self._spin = airframe.rotor_spin.astype(np.float64)
        self._f = float(airframe.mass_kg * airframe.gravity_m_s2)

    @classmethod
    def default_gains(cls) -> Pd2Gains:
        return load_gains(cls.gain_family)

    def compute(self, state: VehicleState, ref: Reference) -> Command:
        # Without rotor telemetry assume hover: the spins cancel and G = 0.
        h_r = 0.0 if state.rotor_speed_rad_s is None else \
            self._jr * float(self._spin @ _as_vec(state.rotor_speed_rad_s, 4))
        q_d = _as_vec(ref.quaternion, 4)
        tau, _, w_d = _pd2_kernel(_as_vec(state.quaternion, 4), _as_vec(state.angular_velocity_rad_s, 3),
                                  q_d, _as_vec(ref.angular_velocity_rad_s, 3), self._mu1, self._mu2,
                                  self._mu3, self._inertia, h_r)
        return Command(thrust_n=self._f, torque_body_nm=tau, desired_quaternion=q_d.copy(),
                       desired_angular_velocity_rad_s=w_d)
