"""Receding-horizon iterative LQR (thesis Chapter 6, eqs. (6.1)–(6.20), Appendix C).

Model (6.1)/(6.2). The design model is ``dynamics.rigid_body_f`` — the ``_rigid_body_into``
kernel the truth plant integrates — with u = [f, τx, τy, τz] (N, N·m), no rotor lag and
h_r = 0, discretised by one classical RK4 step of dt (quaternion renormalised):
x_{k+1} = F(x_k, u_k) (6.2). The rollout, the Jacobians and the backward pass are numba
kernels on preallocated float64 arrays.

Error coordinates. The thesis' state is the 13-vector x = [p, v, q, ω] (6.1). A quaternion
has 3 degrees of freedom and q ≡ −q, so the recursion runs on the 12-state tangent
coordinates of lqr.py:

    δx = [δp (3), δv (3), δq (3), δω (3)],   q = q̄ ⊗ [√(1 − |δq|²), δq]

i.e. δq is the vector part of q̄⁻¹ ⊗ q in the nominal body frame, taken the short way
round. A_k, B_k (6.4) are the exact Jacobians of F in these coordinates (RK4 chain rule
through the four stages, forward-mode in ``_step_jacobian``; tests/unit/test_ilqr.py checks
them against finite differences of F). At hover they reduce to the discretised (6.21).

Deviation form of (6.3)–(6.19). The printed recursion carries Q x_k and R u_k, which is
the cost (6.3) only if x_k and u_k are measured from the reference (the thesis itself
calls δx_k in (6.14) "the error between the actual quadrotor state and the desired
state"). We write, along the nominal (x̄_k, ū_k) and the reference (x_k^r, u_k^r):

    e_k = x̄_k ⊖ x_k^r = [p̄ − p^r, v̄ − v^r, vec(q^r⁻¹ ⊗ q̄) (short way), ω̄ − ω^r]
    ũ_k = ū_k − u_k^r        (u^r = [m |a^r + g e|, ω^r × J ω^r], the reference input)
    J = ½ e_Nᵀ Q_N e_N + ½ Σ_{k<N} (e_kᵀ Q e_k + ũ_kᵀ R ũ_k)

To first order e(x̄_k ⊕ δx) = e_k + E_k δx with E_k = I except the attitude block
e₀ I + [e]× (from q_e ⊗ [1, δq]), so the printed symbols map as

    Q → Q_k = E_kᵀ Q E_k,   Q x_k → q_k = E_kᵀ Q e_k,   u_k → ũ_k,
    Q_N → E_Nᵀ Q_N E_N,     Q_N (x_N − x*) → E_Nᵀ Q_N e_N                    (6.12)

and (6.15)–(6.19) are used literally (``_backward``):

    G = B_kᵀ S_{k+1} B_k + R
    K = G⁻¹ B_kᵀ S_{k+1} A_k  (6.15),  K_ν = G⁻¹ B_kᵀ  (6.16),  K_u = G⁻¹ R  (6.17)
    S_k = A_kᵀ S_{k+1} (A_k − B_k K) + Q_k                                    (6.18)
    ν_k = (A_k − B_k K)ᵀ ν_{k+1} − Kᵀ R ũ_k + q_k                             (6.19)
    δu_k = −K δx_k − K_ν ν_{k+1} − K_u ũ_k,   u*_k = ū_k + δu_k               (6.14)/(6.20)

where δx_k = x*_k ⊖ x̄_k along the new trajectory (a closed-loop forward pass; δx_0 = 0
because every rollout starts at the measured state). Near the reference E_k = I and this
is the thesis' recursion with x_k ← e_k. With ``line_search`` the open-loop part of
δu_k (−K_ν ν − K_u ũ) is scaled by α ∈ {1, ½, ¼, ⅛, 1/16} and the first α that lowers J is
kept (α = 1 is the thesis); without it α = 1 always.

Receding horizon. Each compute(): (a) the reference over N steps is extrapolated from
the one `Reference` received (``_reference_into``): constant-jerk Taylor polynomial for
p, v, a and constant yaw rate; q^r, ω^r and f^r follow from differential flatness (body z
along a + g e, heading ψ, ω from the jerk). With ``reference = "attitude"`` the
reference attitude and rate are held over the horizon. (b) the nominal inputs are the
previous solution shifted by the elapsed steps (the reference input u^r at the first step
and for the tail). (c)–(e) as above, repeated ``iterations`` times; (f) the first input is
applied, thrust clipped to 4 k_f [Ω_min², Ω_max²].

Terminal weight. ``terminal = "diagonal"`` uses Q_N as given (the thesis); ``"riccati"``
uses the infinite-horizon cost-to-go of the hover model (the fixed point of (6.18) with A,
B the hover Jacobians of F, Q and R), so that near hover the law is the discrete LQR for
any horizon and the horizon only adds the preview of the path.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from numba import njit

from onboard.config import ConfigReader, read_family
from onboard.control.base import Controller
from onboard.control.types import Command, Reference, VehicleState
from onboard.model import dynamics as dyn
from onboard.model.airframe import CONFIG_DIR, Airframe
from onboard.model.quaternion import from_euler as _from_euler, to_euler as _to_euler

# The attitude the law "aims for" (Command.desired_quaternion, what the attitude command mode
# hands the LLP, docs/control.md §9): its own plan this far ahead. Of 1, 3, 6 and 10 steps of
# 20 ms, 6 gave the lowest after-capture RMSE on both ilqr-path1 and ilqr-path2 in attitude
# mode (x 0.0009 / 0.0036 m; one step ahead: 0.0057 / 0.0249 m) — the LLP's loop lags the plan.
AIM_AHEAD_S = 0.12

GAINS_FILE = CONFIG_DIR / "gains" / "ilqr.toml"
FAMILIES = ("path", "attitude", "thesis")
REFERENCE_MODES = ("path", "attitude")
TERMINAL_MODES = ("diagonal", "riccati")

NX = 13          # model state [p, v, q, ω]
NE = 12          # error / tangent coordinates [δp, δv, δq, δω]
NU = 4           # [f, τx, τy, τz]
_ALPHAS = np.array([1.0, 0.5, 0.25, 0.125, 0.0625])


# --------------------------------------------------------------------------------------
# Gains
# --------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class IlqrGains:
    """One family of configs/gains/ilqr.toml: horizon, iterations, Q, Q_N, R of (6.3).

    Diagonals are in the 12-state error coordinates [p (m), v (m/s), δq (1), ω (rad/s)]
    and u = [f (N), τ (N·m)]. ``dataclasses.replace(g, iterations=5)`` is a valid gains
    object: the controller derives everything else in its constructor.
    """
    family: str
    iterations: int                  # iLQR passes (b)–(e) per control step (thesis: 1 and 5)
    horizon_steps: int               # N of (6.3)
    dt_s: float                      # model step; the control period for the warm start
    q_diag: np.ndarray               # (12,) Q of (6.3)
    q_terminal_diag: np.ndarray      # (12,) Q_N of (6.3) (used with terminal = "diagonal")
    r_diag: np.ndarray               # (4,) R of (6.3)
    terminal: str = "diagonal"       # "diagonal" | "riccati"
    reference: str = "path"          # "path" (flatness preview) | "attitude" (hold q_ref, ω_ref)
    line_search: bool = False
    source: str = ""


def _weights(cfg: ConfigReader, prefix: str, strict_p: bool = False) -> list[float]:
    return (cfg.vector(f"{prefix}position", 3, min=0.0) + cfg.vector(f"{prefix}velocity", 3, min=0.0)
            + cfg.vector(f"{prefix}attitude", 3, min=0.0) + cfg.vector(f"{prefix}rate", 3, min=0.0))


def load_gains(family: str = "path", path: str | Path = GAINS_FILE) -> IlqrGains:
    """Read one family; a bad value raises ConfigError(file, key, reason).

    Q, Q_N ≥ 0 (so S_k stays positive semi-definite) and R > 0 (so G of (6.15) is
    positive definite for every S_{k+1}); 1 ≤ iterations ≤ 20, 1 ≤ N ≤ 500, 1 ms ≤ dt ≤ 0.1 s.
    """
    path = Path(path)
    cfg = read_family(path, family, FAMILIES)
    source = cfg.string("source")
    cfg.string("notes", "")
    iterations = cfg.integer("iterations", min=1, max=20)
    horizon = cfg.integer("horizon_steps", min=1, max=500)
    dt = cfg.number("dt_s", min=0.001, max=0.1)
    reference = cfg.string("reference", choices=list(REFERENCE_MODES))
    terminal = cfg.string("terminal", choices=list(TERMINAL_MODES))
    line_search = cfg.boolean("line_search")
    q = _weights(cfg, "q_")
    r = [cfg.number("r_thrust", min=0.0, strict_min=True)] + cfg.vector("r_torque", 3, min=0.0, strict_min=True)
    qn = _weights(cfg, "q_terminal_") if terminal == "diagonal" else [0.0] * NE
    cfg.reject_unknown()
    return IlqrGains(family=family, iterations=iterations, horizon_steps=horizon, dt_s=dt,
                     q_diag=np.array(q), q_terminal_diag=np.array(qn), r_diag=np.array(r),
                     terminal=terminal, reference=reference, line_search=line_search, source=source)


def _check_gains(g: IlqrGains) -> None:
    """The same limits as load_gains, for gains built or replaced in code (ValueError)."""
    if isinstance(g.iterations, bool) or not isinstance(g.iterations, (int, np.integer)) or not 1 <= g.iterations <= 20:
        raise ValueError(f"iLQR iterations must be an integer in 1..20 (got {g.iterations!r})")
    if isinstance(g.horizon_steps, bool) or not isinstance(g.horizon_steps, (int, np.integer)) or not 1 <= g.horizon_steps <= 500:
        raise ValueError(f"iLQR horizon_steps must be an integer in 1..500 (got {g.horizon_steps!r})")
    if not 0.001 <= float(g.dt_s) <= 0.1:
        raise ValueError(f"iLQR dt_s must be in [0.001, 0.1] s (got {g.dt_s!r})")
    for name, v, n in (("q_diag", g.q_diag, NE), ("q_terminal_diag", g.q_terminal_diag, NE), ("r_diag", g.r_diag, NU)):
        a = np.asarray(v, dtype=float)
        if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a < 0.0):
            raise ValueError(f"iLQR {name} must be {n} finite numbers >= 0")
    if np.any(np.asarray(g.r_diag) <= 0.0):
        raise ValueError("iLQR r_diag must be > 0")
    if g.terminal not in TERMINAL_MODES or g.reference not in REFERENCE_MODES:
        raise ValueError(f"iLQR terminal/reference must be in {TERMINAL_MODES}/{REFERENCE_MODES}")


# --------------------------------------------------------------------------------------
# Kernels: model, Jacobians, reference, cost, backward and forward passes
# --------------------------------------------------------------------------------------

@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _rk4_into(x, u, p, dt, out, k1, k2, k3, k4, xt):
    """x_{k+1} = F(x_k, u_k) (6.2): one RK4 step of rigid_body_f, |q| renormalised."""
    h2 = 0.5 * dt
    dyn._rigid_body_into(x, u[0], u[1], u[2], u[3], 0.0, 0.0, 0.0, 0.0, p, k1)
    for j in range(NX):
        xt[j] = x[j] + h2 * k1[j]
    dyn._rigid_body_into(xt, u[0], u[1], u[2], u[3], 0.0, 0.0, 0.0, 0.0, p, k2)
    for j in range(NX):
        xt[j] = x[j] + h2 * k2[j]
    dyn._rigid_body_into(xt, u[0], u[1], u[2], u[3], 0.0, 0.0, 0.0, 0.0, p, k3)
    for j in range(NX):
        xt[j] = x[j] + dt * k3[j]
    dyn._rigid_body_into(xt, u[0], u[1], u[2], u[3], 0.0, 0.0, 0.0, 0.0, p, k4)
    s = dt / 6.0
    for j in range(NX):
        out[j] = x[j] + s * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    nq = math.sqrt(out[6] * out[6] + out[7] * out[7] + out[8] * out[8] + out[9] * out[9])
    for j in range(6, 10):
        out[j] /= nq


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def rk4_step(x, u, p, dt):
    """F(x, u) of (6.2) as a function (tests, benchmarks); the kernels use _rk4_into."""
    out = np.empty(NX)
    w = np.empty((5, NX))
    _rk4_into(x, u, p, dt, out, w[0], w[1], w[2], w[3], w[4])
    return out


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _jvp(x, u, dx, du, p, out):
    """∂f/∂x dx + ∂f/∂u du of rigid_body_f (h_r = 0): the analytic Jacobian of (6.1)."""
    m = p[dyn.P_MASS]
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    d0, d1, d2, d3 = dx[6], dx[7], dx[8], dx[9]
    wx, wy, wz = x[10], x[11], x[12]
    dwx, dwy, dwz = dx[10], dx[11], dx[12]
    a = u[0] / m
    da = du[0] / m
    out[0] = dx[3]
    out[1] = dx[4]
    out[2] = dx[5]
    out[3] = da * 2.0 * (q1 * q3 + q0 * q2) + a * 2.0 * (d1 * q3 + q1 * d3 + d0 * q2 + q0 * d2)
    out[4] = da * 2.0 * (q2 * q3 - q0 * q1) + a * 2.0 * (d2 * q3 + q2 * d3 - d0 * q1 - q0 * d1)
    out[5] = (da * (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3)
              + a * 2.0 * (q0 * d0 - q1 * d1 - q2 * d2 + q3 * d3))
    out[6] = 0.5 * (-d1 * wx - d2 * wy - d3 * wz - q1 * dwx - q2 * dwy - q3 * dwz)
    out[7] = 0.5 * (d0 * wx - d3 * wy + d2 * wz + q0 * dwx - q3 * dwy + q2 * dwz)
    out[8] = 0.5 * (d3 * wx + d0 * wy - d1 * wz + q3 * dwx + q0 * dwy - q1 * dwz)
    out[9] = 0.5 * (-d2 * wx + d1 * wy + d0 * wz - q2 * dwx + q1 * dwy + q0 * dwz)
    jx = p[dyn.P_J]
    jy = p[dyn.P_J + 1]
    jz = p[dyn.P_J + 2]
    out[10] = (du[1] - (jz - jy) * (dwy * wz + wy * dwz)) / jx
    out[11] = (du[2] - (jx - jz) * (dwx * wz + wx * dwz)) / jy
    out[12] = (du[3] - (jy - jx) * (dwx * wy + wx * dwy)) / jz


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _step_jacobian(x, u, p, dt, a_out, b_out, st, ks, y, dx, du, dxs, dks, tmp):
    """A_k, B_k of (6.4): exact Jacobians of F in the 12-state tangent coordinates.

    Forward-mode chain rule through the four RK4 stages, one column at a time (16 JVPs of
    the analytic model Jacobian), then the renormalisation: δq_out = vec(n⁻¹ ⊗ dy_q)/|y_q|.
    """
    h2 = 0.5 * dt
    # Stage states X_i and slopes k_i of the RK4 step.
    for j in range(NX):
        st[0, j] = x[j]
    dyn._rigid_body_into(st[0], u[0], u[1], u[2], u[3], 0.0, 0.0, 0.0, 0.0, p, ks[0])
    for j in range(NX):
        st[1, j] = x[j] + h2 * ks[0, j]
    dyn._rigid_body_into(st[1], u[0], u[1], u[2], u[3], 0.0, 0.0, 0.0, 0.0, p, ks[1])
    for j in range(NX):
        st[2, j] = x[j] + h2 * ks[1, j]
    dyn._rigid_body_into(st[2], u[0], u[1], u[2], u[3], 0.0, 0.0, 0.0, 0.0, p, ks[2])
    for j in range(NX):
        st[3, j] = x[j] + dt * ks[2, j]
    dyn._rigid_body_into(st[3], u[0], u[1], u[2], u[3], 0.0, 0.0, 0.0, 0.0, p, ks[3])
    s6 = dt / 6.0
    for j in range(NX):
        y[j] = x[j] + s6 * (ks[0, j] + 2.0 * ks[1, j] + 2.0 * ks[2, j] + ks[3, j])
    ny = math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
    n0, n1, n2, n3 = y[6] / ny, y[7] / ny, y[8] / ny, y[9] / ny
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    for c in range(NE + NU):
        for j in range(NX):
            dx[j] = 0.0
        for j in range(NU):
            du[j] = 0.0
        if c < 6:
            dx[c] = 1.0
        elif c < 9:
            # dq = q ⊗ [0, e_i]: the tangent direction of q ⊗ [√(1−|δ|²), δ].
            b1 = 1.0 if c == 6 else 0.0
            b2 = 1.0 if c == 7 else 0.0
            b3 = 1.0 if c == 8 else 0.0
            dx[6] = -(q1 * b1 + q2 * b2 + q3 * b3)
            dx[7] = q0 * b1 + q2 * b3 - q3 * b2
            dx[8] = q0 * b2 + q3 * b1 - q1 * b3
            dx[9] = q0 * b3 + q1 * b2 - q2 * b1
        elif c < NE:
            dx[c + 1] = 1.0
        else:
            du[c - NE] = 1.0
        # Stage 1..4 directional derivatives.
        _jvp(st[0], u, dx, du, p, dks[0])
        for j in range(NX):
            dxs[j] = dx[j] + h2 * dks[0, j]
        _jvp(st[1], u, dxs, du, p, dks[1])
        for j in range(NX):
            dxs[j] = dx[j] + h2 * dks[1, j]
        _jvp(st[2], u, dxs, du, p, dks[2])
        for j in range(NX):
            dxs[j] = dx[j] + dt * dks[2, j]
        _jvp(st[3], u, dxs, du, p, dks[3])
        for j in range(NX):
            tmp[j] = dx[j] + s6 * (dks[0, j] + 2.0 * dks[1, j] + 2.0 * dks[2, j] + dks[3, j])
        # Back to tangent coordinates at the new nominal n = y_q/|y_q|.
        e0, e1, e2, e3 = tmp[6], tmp[7], tmp[8], tmp[9]
        v1 = (n0 * e1 - e0 * n1 - (n2 * e3 - n3 * e2)) / ny
        v2 = (n0 * e2 - e0 * n2 - (n3 * e1 - n1 * e3)) / ny
        v3 = (n0 * e3 - e0 * n3 - (n1 * e2 - n2 * e1)) / ny
        if c < NE:
            for j in range(6):
                a_out[j, c] = tmp[j]
            a_out[6, c] = v1
            a_out[7, c] = v2
            a_out[8, c] = v3
            for j in range(3):
                a_out[9 + j, c] = tmp[10 + j]
        else:
            cc = c - NE
            for j in range(6):
                b_out[j, cc] = tmp[j]
            b_out[6, cc] = v1
            b_out[7, cc] = v2
            b_out[8, cc] = v3
            for j in range(3):
                b_out[9 + j, cc] = tmp[10 + j]


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _local(x, xbar, out):
    """out = x ⊖ x̄: [Δp, Δv, vec(q̄⁻¹ ⊗ q) short way, Δω]; returns the scalar part used."""
    for j in range(6):
        out[j] = x[j] - xbar[j]
    a0, a1, a2, a3 = xbar[6], -xbar[7], -xbar[8], -xbar[9]
    b0, b1, b2, b3 = x[6], x[7], x[8], x[9]
    s = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
    v1 = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
    v2 = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
    v3 = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
    if s < 0.0:               # q ≡ −q: the short way round
        s, v1, v2, v3 = -s, -v1, -v2, -v3
    out[6] = v1
    out[7] = v2
    out[8] = v3
    for j in range(3):
        out[9 + j] = x[10 + j] - xbar[10 + j]
    return s


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def retract(xbar, dx):
    """x̄ ⊕ δx (the inverse of _local for |δq| < 1): q = q̄ ⊗ [√(1−|δq|²), δq]."""
    out = np.empty(NX)
    for j in range(6):
        out[j] = xbar[j] + dx[j]
    b1, b2, b3 = dx[6], dx[7], dx[8]
    b0 = math.sqrt(max(0.0, 1.0 - b1 * b1 - b2 * b2 - b3 * b3))
    a0, a1, a2, a3 = xbar[6], xbar[7], xbar[8], xbar[9]
    out[6] = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
    out[7] = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
    out[8] = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
    out[9] = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
    for j in range(3):
        out[10 + j] = xbar[10 + j] + dx[9 + j]
    return out


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def local(x, xbar):
    """x ⊖ x̄ as a function (tests)."""
    out = np.empty(NE)
    _local(x, xbar, out)
    return out


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _reference_into(p0, v0, a0, j0, yaw0, yaw_rate, q_att, w_att, attitude, p, dt, xr, ur):
    """Reference states x^r_0..N and inputs u^r_0..N−1 over the horizon.

    Path: constant-jerk Taylor polynomial of the received reference, constant yaw rate;
    attitude and rate by flatness: body z ∥ a + g e, body x in the heading plane,
    ω_x = −h·y_b, ω_y = h·x_b with h = ż_b = (j − (z_b·j) z_b)/|a + g e|, ω_z = ψ̇ e·z_b.
    Attitude: q_att and ω_att held. u^r = [m |a + g e| (m g held for attitude), ω × Jω].
    """
    n_steps = ur.shape[0]
    m = p[dyn.P_MASS]
    g = p[dyn.P_G]
    jx = p[dyn.P_J]
    jy = p[dyn.P_J + 1]
    jz = p[dyn.P_J + 2]
    for k in range(n_steps + 1):
        tau = k * dt
        if attitude:
            for i in range(3):
                xr[k, i] = p0[i]
                xr[k, 3 + i] = 0.0
                xr[k, 10 + i] = w_att[i]
            for i in range(4):
                xr[k, 6 + i] = q_att[i]
            f = m * g
        else:
            t1 = 0.0
            t2 = 0.0
            t3 = 0.0
            for i in range(3):
                xr[k, i] = p0[i] + tau * (v0[i] + tau * (0.5 * a0[i] + tau * j0[i] / 6.0))
                xr[k, 3 + i] = v0[i] + tau * (a0[i] + 0.5 * tau * j0[i])
            t1 = a0[0] + tau * j0[0]
            t2 = a0[1] + tau * j0[1]
            t3 = a0[2] + tau * j0[2] + g
            if t3 < 0.1 * g:          # never ask for an inverted thrust vector
                t3 = 0.1 * g
            nt = math.sqrt(t1 * t1 + t2 * t2 + t3 * t3)
            f = m * nt
            zx, zy, zz = t1 / nt, t2 / nt, t3 / nt
            psi = yaw0 + yaw_rate * tau
            cx, cy = math.cos(psi), math.sin(psi)
            # y_b = z_b × x_c / |·|, x_b = y_b × z_b (x_c = [cos ψ, sin ψ, 0])
            yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx
            ny = math.sqrt(yx * yx + yy * yy + yz * yz)
            yx, yy, yz = yx / ny, yy / ny, yz / ny
            xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
            # Shepperd: quaternion of R = [x_b y_b z_b]
            tr = xx + yy + zz
            if tr > 0.0:
                s = 2.0 * math.sqrt(tr + 1.0)
                qa, qb, qc, qd = 0.25 * s, (yz - zy) / s, (zx - xz) / s, (xy - yx) / s
            elif xx > yy and xx > zz:
                s = 2.0 * math.sqrt(1.0 + xx - yy - zz)
                qa, qb, qc, qd = (yz - zy) / s, 0.25 * s, (yx + xy) / s, (zx + xz) / s
            elif yy > zz:
                s = 2.0 * math.sqrt(1.0 + yy - xx - zz)
                qa, qb, qc, qd = (zx - xz) / s, (yx + xy) / s, 0.25 * s, (zy + yz) / s
            else:
                s = 2.0 * math.sqrt(1.0 + zz - xx - yy)
                qa, qb, qc, qd = (xy - yx) / s, (zx + xz) / s, (zy + yz) / s, 0.25 * s
            nq = math.sqrt(qa * qa + qb * qb + qc * qc + qd * qd)
            xr[k, 6] = qa / nq
            xr[k, 7] = qb / nq
            xr[k, 8] = qc / nq
            xr[k, 9] = qd / nq
            zj = zx * j0[0] + zy * j0[1] + zz * j0[2]
            hx = (j0[0] - zj * zx) / nt
            hy = (j0[1] - zj * zy) / nt
            hz = (j0[2] - zj * zz) / nt
            xr[k, 10] = -(hx * yx + hy * yy + hz * yz)
            xr[k, 11] = hx * xx + hy * xy + hz * xz
            xr[k, 12] = yaw_rate * zz
        if k < n_steps:
            wx, wy, wz = xr[k, 10], xr[k, 11], xr[k, 12]
            ur[k, 0] = f
            ur[k, 1] = (jz - jy) * wy * wz       # ω × Jω: holds a constant ω_ref
            ur[k, 2] = (jx - jz) * wx * wz
            ur[k, 3] = (jy - jx) * wx * wy


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _rollout_cost(x0, us, xr, ur, p, dt, qd, qn, rd, xs, e, w):
    """Open-loop rollout of us from x0 into xs and its cost J of (6.3) (deviation form)."""
    n_steps = us.shape[0]
    for j in range(NX):
        xs[0, j] = x0[j]
    cost = 0.0
    for k in range(n_steps):
        _rk4_into(xs[k], us[k], p, dt, xs[k + 1], w[0], w[1], w[2], w[3], w[4])
        cost += _stage_cost(xs[k], us[k], xr[k], ur[k], qd, rd, e)
    return cost + _terminal_cost(xs[n_steps], xr[n_steps], qn, e)


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _stage_cost(x, u, xr, ur, qd, rd, e):
    _local(x, xr, e)
    c = 0.0
    for j in range(NE):
        c += qd[j] * e[j] * e[j]
    for j in range(NU):
        d = u[j] - ur[j]
        c += rd[j] * d * d
    return 0.5 * c


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _terminal_cost(x, xr, qn, e):
    _local(x, xr, e)
    c = 0.0
    for i in range(NE):
        s = 0.0
        for j in range(NE):
            s += qn[i, j] * e[j]
        c += e[i] * s
    return 0.5 * c


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _cost_expansion(xs, us, xr, ur, qd, qn, qk_h, qk_g, ut, e, em, tmp):
    """Q_k = E_kᵀ Q E_k, q_k = E_kᵀ Q e_k (k < N; Q_N at N) and ũ_k = ū_k − u^r_k."""
    n_steps = us.shape[0]
    for k in range(n_steps + 1):
        s = _local(xs[k], xr[k], e)
        # E = I except the attitude block e₀ I + [e]× (d vec(q_e ⊗ [1, δ]) / dδ).
        for i in range(NE):
            for j in range(NE):
                em[i, j] = 1.0 if i == j else 0.0
        em[6, 6] = s
        em[7, 7] = s
        em[8, 8] = s
        em[6, 7] = -e[8]
        em[6, 8] = e[7]
        em[7, 6] = e[8]
        em[7, 8] = -e[6]
        em[8, 6] = -e[7]
        em[8, 7] = e[6]
        if k < n_steps:
            for i in range(NE):
                for j in range(NE):
                    qk_h[k, i, j] = 0.0
            for i in range(NE):
                for j in range(NE):
                    if i < 6 or i > 8 or j < 6 or j > 8:
                        qk_h[k, i, j] = qd[i] if i == j else 0.0
            for i in range(6, 9):
                for j in range(6, 9):
                    acc = 0.0
                    for l in range(6, 9):
                        acc += em[l, i] * qd[l] * em[l, j]
                    qk_h[k, i, j] = acc
            for i in range(NE):
                acc = 0.0
                for l in range(NE):
                    acc += em[l, i] * qd[l] * e[l]
                qk_g[k, i] = acc
            for j in range(NU):
                ut[k, j] = us[k, j] - ur[k, j]
        else:
            # Terminal: Q_N may be full (riccati): Eᵀ Q_N E, Eᵀ Q_N e.
            for i in range(NE):
                acc = 0.0
                for l in range(NE):
                    acc += qn[i, l] * e[l]
                tmp[i] = acc
            for i in range(NE):
                acc = 0.0
                for l in range(NE):
                    acc += em[l, i] * tmp[l]
                qk_g[k, i] = acc
            for i in range(NE):
                for j in range(NE):
                    acc = 0.0
                    for l in range(NE):
                        acc += qn[i, l] * em[l, j]
                    qk_h[k, i, j] = acc
            # qk_h[N] currently Q_N E; left-multiply by Eᵀ (only rows 6..8 of E differ).
            for j in range(NE):
                c6, c7, c8 = qk_h[k, 6, j], qk_h[k, 7, j], qk_h[k, 8, j]
                for i in range(6, 9):
                    qk_h[k, i, j] = em[6, i] * c6 + em[7, i] * c7 + em[8, i] * c8


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _backward(a, b, qh, qg, r, ut, k_fb, k_ff):
    """The backward recursion (6.15)–(6.19) for any n states, m inputs.

    a (N, n, n), b (N, n, m), qh (N+1, n, n) = Q_k (qh[N] = S_N), qg (N+1, n) = q_k
    (qg[N] = ν_N), r (m, m), ut (N, m) = ũ_k. Writes K_k (N, m, n) of (6.15) and
    k_ff (N, m) = −K_ν ν_{k+1} − K_u ũ_k (the open-loop part of (6.14)). Returns S_0, ν_0.
    """
    n_steps = a.shape[0]
    n = a.shape[1]
    m = b.shape[2]
    s = qh[n_steps].copy()
    nu = qg[n_steps].copy()
    sa = np.empty((n, n))
    sb = np.empty((n, m))
    gm = np.empty((m, m))
    h = np.empty((m, n + 1))
    h0 = np.empty((m, n + 1))
    s_new = np.empty((n, n))
    nu_new = np.empty(n)
    for k in range(n_steps - 1, -1, -1):
        ak = a[k]
        bk = b[k]
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for l in range(n):
                    acc += s[i, l] * ak[l, j]
                sa[i, j] = acc
            for j in range(m):
                acc = 0.0
                for l in range(n):
                    acc += s[i, l] * bk[l, j]
                sb[i, j] = acc
        # G = Bᵀ S B + R; right-hand sides [Bᵀ S A | Bᵀ ν + R ũ]
        for i in range(m):
            for j in range(m):
                acc = r[i, j]
                for l in range(n):
                    acc += bk[l, i] * sb[l, j]
                gm[i, j] = acc
            for j in range(n):
                acc = 0.0
                for l in range(n):
                    acc += bk[l, i] * sa[l, j]
                h[i, j] = acc
            acc = 0.0
            for l in range(n):
                acc += bk[l, i] * nu[l]
            for l in range(m):
                acc += r[i, l] * ut[k, l]
            h[i, n] = acc
        for i in range(m):
            for j in range(n + 1):
                h0[i, j] = h[i, j]
        # Cholesky G = L Lᵀ in place (G is symmetric positive definite: R > 0, S ⪰ 0).
        for i in range(m):
            for j in range(i + 1):
                acc = gm[i, j]
                for l in range(j):
                    acc -= gm[i, l] * gm[j, l]
                if i == j:
                    gm[i, i] = math.sqrt(acc)
                else:
                    gm[i, j] = acc / gm[j, j]
        for c in range(n + 1):
            for i in range(m):           # forward substitution
                acc = h[i, c]
                for l in range(i):
                    acc -= gm[i, l] * h[l, c]
                h[i, c] = acc / gm[i, i]
            for i in range(m - 1, -1, -1):   # back substitution with Lᵀ
                acc = h[i, c]
                for l in range(i + 1, m):
                    acc -= gm[l, i] * h[l, c]
                h[i, c] = acc / gm[i, i]
        # h[:, :n] = K (6.15); h[:, n] = K_ν ν + K_u ũ (6.16), (6.17)
        for i in range(m):
            for j in range(n):
                k_fb[k, i, j] = h[i, j]
            k_ff[k, i] = -h[i, n]
        # S_k = Aᵀ S (A − B K) + Q_k = Aᵀ (S A) − (Bᵀ S A)ᵀ K + Q_k     (6.18)
        for i in range(n):
            for j in range(i, n):
                acc = qh[k, i, j]
                for l in range(n):
                    acc += ak[l, i] * sa[l, j]
                for l in range(m):
                    acc -= h0[l, i] * h[l, j]
                s_new[i, j] = acc
        for i in range(n):
            for j in range(i):
                s_new[i, j] = s_new[j, i]
        # ν_k = (A − B K)ᵀ ν_{k+1} − Kᵀ R ũ_k + q_k = Aᵀν − Kᵀ(Bᵀν + Rũ) + q_k      (6.19)
        for i in range(n):
            acc = qg[k, i]
            for l in range(n):
                acc += ak[l, i] * nu[l]
            for l in range(m):
                acc -= h[l, i] * h0[l, n]
            nu_new[i] = acc
        for i in range(n):
            nu[i] = nu_new[i]
            for j in range(n):
                s[i, j] = s_new[i, j]
    return s, nu


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _forward(x0, xs, us, k_fb, k_ff, alpha, xr, ur, p, dt, qd, qn, rd, xn, un, dx, e, w):
    """Closed-loop pass: u*_k = ū_k − K_k (x*_k ⊖ x̄_k) + α k_ff,k (6.14)/(6.20); returns J."""
    n_steps = us.shape[0]
    for j in range(NX):
        xn[0, j] = x0[j]
    cost = 0.0
    for k in range(n_steps):
        _local(xn[k], xs[k], dx)
        for i in range(NU):
            acc = us[k, i] + alpha * k_ff[k, i]
            for j in range(NE):
                acc -= k_fb[k, i, j] * dx[j]
            un[k, i] = acc
        _rk4_into(xn[k], un[k], p, dt, xn[k + 1], w[0], w[1], w[2], w[3], w[4])
        cost += _stage_cost(xn[k], un[k], xr[k], ur[k], qd, rd, e)
    return cost + _terminal_cost(xn[n_steps], xr[n_steps], qn, e)


@njit(cache=True, error_model="numpy")   # inf/NaN, never an exception mid-flight
def _solve(x0, xr, ur, us, xs, p, dt, qd, qn, rd, r, iterations, line_search, alphas,
           a, b, qh, qg, ut, k_fb, k_ff, xn, un, jac_st, jac_ks, jac_y, jac_dx, jac_du,
           jac_dxs, jac_dks, vec12, vec12b, mat12, w):
    """`iterations` iLQR passes from the nominal `us` (in: warm start, out: solution).

    Returns (cost, iterations accepted). xs holds the trajectory of the returned us.
    """
    n_steps = us.shape[0]
    cost = _rollout_cost(x0, us, xr, ur, p, dt, qd, qn, rd, xs, vec12, w)
    if not math.isfinite(cost):
        # A diverged warm start: restart from the reference inputs.
        for k in range(n_steps):
            for j in range(NU):
                us[k, j] = ur[k, j]
        cost = _rollout_cost(x0, us, xr, ur, p, dt, qd, qn, rd, xs, vec12, w)
    accepted = 0
    for _ in range(iterations):
        for k in range(n_steps):
            _step_jacobian(xs[k], us[k], p, dt, a[k], b[k], jac_st, jac_ks, jac_y, jac_dx, jac_du,
                           jac_dxs, jac_dks, vec12b)
        _cost_expansion(xs, us, xr, ur, qd, qn, qh, qg, ut, vec12, mat12, vec12b)
        _backward(a, b, qh, qg, r, ut, k_fb, k_ff)
        n_alpha = alphas.shape[0] if line_search else 1
        improved = False
        for ia in range(n_alpha):
            c_new = _forward(x0, xs, us, k_fb, k_ff, alphas[ia], xr, ur, p, dt, qd, qn, rd, xn, un,
                             vec12b, vec12, w)
            if (not line_search and math.isfinite(c_new)) or c_new < cost:
                improved = True
                break
        if not improved:
            break
        cost = c_new
        accepted += 1
        for k in range(n_steps):
            for j in range(NU):
                us[k, j] = un[k, j]
        for k in range(n_steps + 1):
            for j in range(NX):
                xs[k, j] = xn[k, j]
    return cost, accepted


# --------------------------------------------------------------------------------------
# Python-side helpers
# --------------------------------------------------------------------------------------

def hover_jacobians(airframe: Airframe, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the discrete model F at hover in tangent coordinates (≈ (6.21) discretised)."""
    p = dyn.pack_params(airframe)
    x = np.zeros(NX)
    x[6] = 1.0
    u = np.array([airframe.mass_kg * airframe.gravity_m_s2, 0.0, 0.0, 0.0])
    return step_jacobian(x, u, p, dt_s)


def step_jacobian(x, u, p, dt_s) -> tuple[np.ndarray, np.ndarray]:
    """A_k, B_k of (6.4) at (x, u) (allocating wrapper of the kernel)."""
    a = np.empty((NE, NE))
    b = np.empty((NE, NU))
    _step_jacobian(np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(u, dtype=np.float64),
                   np.ascontiguousarray(p, dtype=np.float64), float(dt_s), a, b,
                   np.empty((4, NX)), np.empty((4, NX)), np.empty(NX), np.empty(NX), np.empty(NU),
                   np.empty(NX), np.empty((4, NX)), np.empty(NX))
    return a, b


def backward_pass(a, b, q_stage, q_grad, r, u_dev):
    """(K (N,m,n), k_ff (N,m), S_0, ν_0) of (6.15)–(6.19) for a given linear-quadratic problem.

    q_stage (N+1, n, n): Q_k with q_stage[N] = S_N; q_grad (N+1, n): q_k with q_grad[N] = ν_N.
    """
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    n_steps, _, m = b.shape
    k_fb = np.empty((n_steps, m, a.shape[1]))
    k_ff = np.empty((n_steps, m))
    s0, nu0 = _backward(a, b, np.ascontiguousarray(q_stage, dtype=np.float64),
                        np.ascontiguousarray(q_grad, dtype=np.float64),
                        np.ascontiguousarray(r, dtype=np.float64), np.ascontiguousarray(u_dev, dtype=np.float64),
                        k_fb, k_ff)
    return k_fb, k_ff, s0, nu0


def riccati_cost_to_go(a, b, q, r, tol: float = 1e-11, max_steps: int = 100_000) -> np.ndarray:
    """The fixed point of (6.18) with fixed A, B (the discrete LQR's P), iterated from S = Q.

    Iterating rather than calling a DARE solver also covers weights that leave modes
    undetectable (the attitude family weights neither position nor velocity): those
    modes then simply keep zero cost-to-go.
    """
    s = np.array(q, dtype=float)
    for _ in range(max_steps):
        g = b.T @ s @ b + r
        k = np.linalg.solve(g, b.T @ s @ a)
        s_new = a.T @ s @ (a - b @ k) + q
        s_new = 0.5 * (s_new + s_new.T)
        if np.max(np.abs(s_new - s)) <= tol * max(1.0, np.max(np.abs(s_new))):
            return s_new
        s = s_new
    raise ValueError("Riccati iteration for the terminal weight did not converge")


def _as_vec(x, n: int) -> np.ndarray:
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"expected a vector of {n} numbers, got shape {a.shape}")
    return a


class Ilqr(Controller):
    """Receding-horizon iLQR (6.2)–(6.20) on the nonlinear model (6.1); see the module doc.

    Uses ``ref.position_m``, ``velocity_m_s``, ``acceleration_m_s2``, ``jerk_m_s3``,
    ``yaw_rad``, ``yaw_rate_rad_s`` (``reference = "path"``) or ``ref.position_m``,
    ``quaternion``, ``angular_velocity_rad_s`` (``"attitude"``). State: the warm-start
    input sequence and the time it belongs to (cleared by reset()). After compute(),
    ``last_cost`` and ``last_accepted`` describe the solve; ``nominal_u``/``nominal_x``
    hold the optimised sequence.
    """

    name = "ilqr"
    gain_family = "path"

    def __init__(self, airframe: Airframe, gains: IlqrGains | str | None = None):
        if isinstance(gains, str):
            gains = load_gains(gains)
        super().__init__(airframe, gains)
        g = self.gains
        _check_gains(g)
        n = int(g.horizon_steps)
        self._n = n
        self._dt = float(g.dt_s)
        self._iterations = int(g.iterations)
        self._attitude = g.reference == "attitude"
        self._p = dyn.pack_params(airframe)
        self._qd = np.ascontiguousarray(g.q_diag, dtype=np.float64)
        self._rd = np.ascontiguousarray(g.r_diag, dtype=np.float64)
        self._r = np.diag(self._rd)
        if g.terminal == "riccati":
            a, b = hover_jacobians(airframe, self._dt)
            self._qn = np.ascontiguousarray(riccati_cost_to_go(a, b, np.diag(self._qd), self._r))
        else:
            self._qn = np.ascontiguousarray(np.diag(np.asarray(g.q_terminal_diag, dtype=np.float64)))
        kf = airframe.thrust_coeff_n_per_rad_s2
        self._f_min = 4.0 * kf * airframe.rotor_speed_min_rad_s ** 2
        self._f_max = 4.0 * kf * airframe.rotor_speed_max_rad_s ** 2
        # Preallocated work arrays: the kernels allocate nothing per step.
        self._x0 = np.empty(NX)
        self._xr = np.empty((n + 1, NX))
        self._ur = np.empty((n, NU))
        self._us = np.empty((n, NU))
        self._xs = np.empty((n + 1, NX))
        self._a = np.empty((n, NE, NE))
        self._b = np.empty((n, NE, NU))
        self._qh = np.empty((n + 1, NE, NE))
        self._qg = np.empty((n + 1, NE))
        self._ut = np.empty((n, NU))
        self._kfb = np.empty((n, NU, NE))
        self._kff = np.empty((n, NU))
        self._xn = np.empty((n + 1, NX))
        self._un = np.empty((n, NU))
        self._jac = (np.empty((4, NX)), np.empty((4, NX)), np.empty(NX), np.empty(NX), np.empty(NU),
                     np.empty(NX), np.empty((4, NX)))
        self._v12 = np.empty(NE)
        self._v12b = np.empty(NE)
        self._m12 = np.empty((NE, NE))
        self._w = np.empty((5, NX))
        self._alphas = _ALPHAS.copy()
        self._zero3 = np.zeros(3)
        self.reset()

    @classmethod
    def default_gains(cls) -> IlqrGains:
        return load_gains(cls.gain_family)

    def reset(self) -> None:
        self._t_prev: float | None = None
        self.last_cost = math.nan
        self.last_accepted = 0

    @property
    def nominal_u(self) -> np.ndarray:
        return self._us.copy()

    @property
    def nominal_x(self) -> np.ndarray:
        return self._xs.copy()

    @property
    def reference_x(self) -> np.ndarray:
        return self._xr.copy()

    def _warm_start(self, t_s: float) -> None:
        """Shift the previous solution by the elapsed steps; reference inputs elsewhere."""
        n, us, ur = self._n, self._us, self._ur
        shift = -1
        if self._t_prev is not None:
            shift = int(round((t_s - self._t_prev) / self._dt))
        if 0 <= shift < n and np.all(np.isfinite(us)):
            if shift:
                us[: n - shift] = us[shift:]
                us[n - shift:] = ur[n - shift:]
        else:
            us[:] = ur

    def compute(self, state: VehicleState, ref: Reference) -> Command:
        x0 = self._x0
        x0[0:3] = _as_vec(state.position_m, 3)
        x0[3:6] = _as_vec(state.velocity_m_s, 3)
        q = _as_vec(state.quaternion, 4)
        x0[6:10] = q / math.sqrt(float(q @ q))
        x0[10:13] = _as_vec(state.angular_velocity_rad_s, 3)
        q_att = _as_vec(ref.quaternion, 4)
        q_att = q_att / math.sqrt(float(q_att @ q_att))
        _reference_into(_as_vec(ref.position_m, 3), _as_vec(ref.velocity_m_s, 3),
                        _as_vec(ref.acceleration_m_s2, 3), _as_vec(ref.jerk_m_s3, 3),
                        float(ref.yaw_rad), float(ref.yaw_rate_rad_s), q_att,
                        _as_vec(ref.angular_velocity_rad_s, 3), self._attitude, self._p, self._dt,
                        self._xr, self._ur)
        t_s = float(state.t_s)
        self._warm_start(t_s)
        j = self._jac
        cost, accepted = _solve(x0, self._xr, self._ur, self._us, self._xs, self._p, self._dt, self._qd,
                                self._qn, self._rd, self._r, self._iterations, bool(self.gains.line_search),
                                self._alphas, self._a, self._b, self._qh, self._qg, self._ut, self._kfb,
                                self._kff, self._xn, self._un, j[0], j[1], j[2], j[3], j[4], j[5], j[6],
                                self._v12, self._v12b, self._m12, self._w)
        self.last_cost, self.last_accepted = float(cost), int(accepted)
        self._t_prev = t_s
        u0 = self._us[0]
        if not np.all(np.isfinite(u0)):
            # Never hand a non-finite command on: fall back to the reference input.
            self._us[:] = self._ur
            self._t_prev = None
            u0 = self._ur[0]
        thrust = min(max(float(u0[0]), self._f_min), self._f_max)
        # What it aims for: the attitude and rates of its own plan AIM_AHEAD_S ahead (the
        # solved trajectory xs of u*), not the reference's — this is what the attitude command
        # mode hands the LLP; with the fall-back above, the reference's.
        # The plan's tilt with the reference's heading and yaw rate: the plan starts at the
        # present yaw, so its yaw one step ahead hardly differs from it and would not pull a
        # heading error in, and its yaw rate (planned for torques) made a yaw-rate loop
        # oscillate (±40° on ilqr-path1 in the attitude command mode).
        k = min(self._n, max(1, int(round(AIM_AHEAD_S / self._dt))))
        if np.all(np.isfinite(self._xs[k])) and self._t_prev is not None:
            roll, pitch, _ = _to_euler(self._xs[k, 6:10])
            yaw_ref = _to_euler(self._xr[k, 6:10])[2]
            q_aim, w_aim = _from_euler(roll, pitch, yaw_ref), self._xs[k, 10:13].copy()
            w_aim[2] = self._xr[k, 12]      # and the reference's yaw rate: the plan's fights a yaw-rate loop
        else:
            q_aim, w_aim = self._xr[0, 6:10].copy(), self._xr[0, 10:13].copy()
        return Command(thrust_n=float(thrust), torque_body_nm=np.array(u0[1:4]),
                       desired_quaternion=q_aim, desired_angular_velocity_rad_s=w_aim)
