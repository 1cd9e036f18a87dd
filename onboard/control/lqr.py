"""LQR around hover (thesis Section 6.4, eqs. (6.21)–(6.23)).

Design model. The thesis linearises (6.1) at hover (Q = [1, 0, 0, 0], v = 0, ω = 0) into
(6.21) and solves the Riccati equation for K_c = R⁻¹ Bᵀ P (6.23). Here A, B are not typed
in: they are the central-difference Jacobians (``dynamics.linearize``) of
``dynamics.rigid_body_f`` — the same ``_rigid_body_into`` kernel the truth plant
integrates — at p = 0, v = 0, q = [1, 0, 0, 0], ω = 0, u = [m g, 0, 0, 0]. The q0 row and
column are dropped (q̇0 = 0 and ∂/∂q0 = 0 to first order at identity), leaving the
12-state error model

    δx = [δp (3), δv (3), δq (3), δω (3)],   δu = [f − m g, τx, τy, τz]

with δq the *quaternion vector part* (the thesis' own attitude coordinates, not Euler
angles): δq = vec(q_ref⁻¹ ⊗ q), short way round (``quaternion.error(q, q_ref)``), so the
q ≡ −q ambiguity of DESIGN.md §3 cannot flip the torque. To first order this is δq̇ = ½ δω
and δv̇ = 2 g [δq2, −δq1, 0] + δf/m e, i.e. (6.21) — whose printed rows v̇x = −2 q2 g,
v̇y = 2 q1 g have the opposite sign to (6.1)/(B.12) (R13 ≈ 2 q2, R23 ≈ −2 q1); the
Jacobian of the plant's own function settles it (tests/unit/test_lqr.py).

Law. K = R⁻¹ Bᵀ P with P from ``scipy.linalg.solve_continuous_are`` (the steady state of
the Riccati equation under (6.22)/(6.23), the thesis' t_f → ∞ LQR), and

    u = u_hover + u_ff − K (x − x_ref),   thrust clipped to 4 k_f [Ω_min², Ω_max²].

Reference state. Yaw: the model is yaw-invariant, so the position and velocity errors are
rotated into the reference-yaw frame (Rz(ψ_ref)ᵀ) and q_ref contains Rz(ψ_ref); the rate
reference is [0, 0, ψ̇_ref]. Acceleration feed-forward (``acceleration_feedforward``):
the thesis' LQR law is pure state feedback about hover (u = −K_c δx, Section 6.4), so the
``thesis`` family has it off. When on, the reference acceleration a (yaw frame) enters as
the equilibrium of the linear model that produces it: f_ff = m a_z and a reference tilt
q_ref = q_yaw ⊗ normalise([1, −a_y/(2g), a_x/(2g), 0]), so a constant-acceleration path is
tracked with zero error by the linear model instead of with a lag.

There is no cancellation of the rotor gyroscopic torque (the design model has h_r = 0, exact
at hover) and no 1/R33 thrust correction: this is the linear law of (6.23), as in the thesis.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import scipy.linalg

from onboard.config import read_family
from onboard.control.base import Controller
from onboard.control.types import Command, Reference, VehicleState
from onboard.model import dynamics as dyn
from onboard.model.airframe import CONFIG_DIR, Airframe
from onboard.model.quaternion import error, multiply, normalize

GAINS_FILE = CONFIG_DIR / "gains" / "lqr.toml"
FAMILIES = ("hover", "thesis")

STATE_SIZE = 12
INPUT_SIZE = 4
# The 13-state rigid-body indices kept in the 12-state error model (q0 dropped).
_KEEP = [i for i in range(dyn.RIGID_STATE_SIZE) if i != dyn.IDX_Q]


@dataclasses.dataclass(frozen=True)
class LqrGains:
    """LQR weights of one family (configs/gains/lqr.toml): Q, R diagonals of (6.22)."""
    family: str
    q_diag: np.ndarray               # (12,) [p, v, δq, ω] weights
    r_diag: np.ndarray               # (4,) [f, τx, τy, τz] weights
    acceleration_feedforward: bool = False
    source: str = ""

    @property
    def q(self) -> np.ndarray:
        return np.diag(self.q_diag)

    @property
    def r(self) -> np.ndarray:
        return np.diag(self.r_diag)


def load_gains(family: str = "hover", path: str | Path = GAINS_FILE) -> LqrGains:
    """Read one family's weights; a bad value raises ConfigError naming file, key and reason.

    Position and attitude weights must be > 0 (then (Q^½, A) is detectable: the chain
    p ← v ← δq ← ω is observed through p and δq) and R must be positive definite, so the
    Riccati equation has a stabilising solution.
    """
    path = Path(path)
    cfg = read_family(path, family, FAMILIES)
    source = cfg.string("source")
    q_p = cfg.vector("q_position", 3, min=0.0, strict_min=True)
    q_v = cfg.vector("q_velocity", 3, min=0.0)
    q_q = cfg.vector("q_attitude", 3, min=0.0, strict_min=True)
    q_w = cfg.vector("q_rate", 3, min=0.0)
    r_f = cfg.number("r_thrust", min=0.0, strict_min=True)
    r_t = cfg.vector("r_torque", 3, min=0.0, strict_min=True)
    ff = cfg.boolean("acceleration_feedforward")
    cfg.string("notes", "")
    cfg.reject_unknown()
    return LqrGains(family=family, q_diag=np.array(q_p + q_v + q_q + q_w),
                    r_diag=np.array([r_f] + r_t), acceleration_feedforward=ff, source=source)


def hover_point(airframe: Airframe) -> tuple[np.ndarray, np.ndarray]:
    """The 13-state hover equilibrium of the design model and its input [m g, 0, 0, 0]."""
    x = np.zeros(dyn.RIGID_STATE_SIZE)
    x[dyn.IDX_Q] = 1.0
    u = np.array([airframe.mass_kg * airframe.gravity_m_s2, 0.0, 0.0, 0.0])
    return x, u


def hover_model(airframe: Airframe) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the 12-state error model: Jacobians of dynamics.rigid_body_f at hover."""
    x0, u0 = hover_point(airframe)
    a13, b13 = dyn.linearize(dyn.rigid_body_f, 0.0, x0, u0, airframe)
    return a13[np.ix_(_KEEP, _KEEP)], b13[_KEEP, :]


def lqr_gain(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """K = R⁻¹ Bᵀ P (6.23) with P the stabilising solution of the CARE; returns (K, P)."""
    p = scipy.linalg.solve_continuous_are(a, b, q, r)
    return np.linalg.solve(r, b.T @ p), p


def _as_vec(x, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"expected a vector of {n} numbers, got shape {a.shape}")
    return a


class LqrHover(Controller):
    """LQR about hover (6.21)–(6.23) on the 12-state error model [δp, δv, δq, δω].

    Uses ``ref.position_m``, ``velocity_m_s``, ``yaw_rad``, ``yaw_rate_rad_s`` and (with
    ``acceleration_feedforward``) ``acceleration_m_s2``; ``ref.quaternion`` and the jerk
    are ignored. Memoryless. ``self.k`` is the 4×12 gain, ``self.a``/``self.b`` the model.
    """

    name = "lqr"
    gain_family = "hover"

    def __init__(self, airframe: Airframe, gains: LqrGains | str | None = None):
        if isinstance(gains, str):
            gains = load_gains(gains)
        super().__init__(airframe, gains)
        self.a, self.b = hover_model(airframe)
        self.k, self.p = lqr_gain(self.a, self.b, self.gains.q, self.gains.r)
        closed = np.linalg.eigvals(self.a - self.b @ self.k)
        if not np.all(closed.real < 0.0):
            raise ValueError(f"LQR family {self.gains.family!r}: closed loop not Hurwitz (max Re = {closed.real.max():g})")
        kf = airframe.thrust_coeff_n_per_rad_s2
        self._f_hover = airframe.mass_kg * airframe.gravity_m_s2
        self._f_min = 4.0 * kf * airframe.rotor_speed_min_rad_s ** 2
        self._f_max = 4.0 * kf * airframe.rotor_speed_max_rad_s ** 2
        self._mass = airframe.mass_kg
        self._g = airframe.gravity_m_s2

    @classmethod
    def default_gains(cls) -> LqrGains:
        return load_gains(cls.gain_family)

    def compute(self, state: VehicleState, ref: Reference) -> Command:
        yaw = float(ref.yaw_rad)
        c, s = math.cos(yaw), math.sin(yaw)
        rz_t = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])     # world → yaw frame
        q_ref = np.array([math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)])
        f_ff = 0.0
        if self.gains.acceleration_feedforward:
            acc = rz_t @ _as_vec(ref.acceleration_m_s2, 3)
            f_ff = self._mass * acc[2]
            tilt = normalize(np.array([1.0, -acc[1] / (2.0 * self._g), acc[0] / (2.0 * self._g), 0.0]))
            q_ref = multiply(q_ref, tilt)
        dx = np.empty(STATE_SIZE)
        dx[0:3] = rz_t @ (_as_vec(state.position_m, 3) - _as_vec(ref.position_m, 3))
        dx[3:6] = rz_t @ (_as_vec(state.velocity_m_s, 3) - _as_vec(ref.velocity_m_s, 3))
        q = normalize(_as_vec(state.quaternion, 4))
        dx[6:9] = error(q, q_ref)[1:]                      # vec(q_ref⁻¹ ⊗ q), short way
        w_ref = np.array([0.0, 0.0, float(ref.yaw_rate_rad_s)])
        dx[9:12] = _as_vec(state.angular_velocity_rad_s, 3) - w_ref
        du = -(self.k @ dx)
        thrust = min(max(self._f_hover + f_ff + float(du[0]), self._f_min), self._f_max)
        return Command(thrust_n=float(thrust), torque_body_nm=np.ascontiguousarray(du[1:4]),
                       desired_quaternion=self._aimed_attitude(q_ref, dx),
                       desired_angular_velocity_rad_s=w_ref)

    def _aimed_attitude(self, q_ref: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """The attitude this law drives towards: where its torque (6.22) vanishes with the
        rates on the reference, K_τq δq* = −(K_τp δp + K_τv δv), so q* = q_ref ⊗ [·, δq*].
        This is the LQR's translational part as an attitude set-point (the attitude command
        mode sends it to the LLP); at the reference it is q_ref."""
        k = self.k
        dq = -np.linalg.solve(k[1:4, 6:9], k[1:4, 0:6] @ dx[0:6])
        n2 = float(dq @ dq)
        if n2 > 0.25:                     # more than 60° away: keep the direction, cap the size
            dq *= 0.5 / math.sqrt(n2)
            n2 = 0.25
        return normalize(multiply(q_ref, np.array([math.sqrt(1.0 - n2), dq[0], dq[1], dq[2]])))
