"""The quadrotor model of eq. (3.7)/(B.27) with rotors (3.52), as pure functions.

python-control style: ``f(t, x, u, params) -> xdot``. The same kernels serve the truth
plant (sim_vehicle.vehicle.plant integrates them in a numba loop) and the design models
(linearisation for LQR/iLQR).

State x (STATE_SIZE = 17)::

    x[IDX_P:IDX_P+3]        p   position, world frame (z up), m
    x[IDX_V:IDX_V+3]        v   velocity, world frame, m/s
    x[IDX_Q:IDX_Q+4]        q   unit quaternion, scalar first, body→world (R_q of B.12)
    x[IDX_W:IDX_W+3]        ω   angular velocity, body frame, rad/s
    x[IDX_ROTOR:IDX_ROTOR+4] Ω  rotor speeds, rad/s (≥ 0; direction is given by the spin)

Input u: commanded rotor speeds (4,) rad/s, clipped to [0, Ω_max] by the motor model.

Equations (with e = [0, 0, 1], s_i = Ω_i², r_i = (x_i, y_i, 0) the rotor positions and
σ_i = ±1 the spins of hummingbird.toml, +1 = counter-clockwise seen from above)::

    ṗ = v
    v̇ = −g e + (f/m) R_q e + F_ext/m                                        (3.7)
    q̇ = ½ q ⊗ [0, ω]                                                       (B.10)
    J ω̇ = −ω × Jω − ω × h_r + τ_rotors + τ_ext                              (3.7)/(B.27)
    Ω̇_i = K_m (clip(u_i, 0, Ω_max) − Ω_i)                                   (3.52)

    f = k_f Σ s_i                                                           (3.50)
    τ_rotors = Σ r_i × (k_f s_i e) − k_M Σ σ_i s_i e                        (3.51), (A.27)
    h_r = J_r Σ σ_i Ω_i e      (rotor angular momentum relative to the body)

Gyroscopic sign. The thesis writes G(ω) with Ω = Ω2 + Ω4 − Ω1 − Ω3 (A.38) and
ω̇x = … − (J_r/J_x) ω_y Ω (B.27). With our spins (1, 3 counter-clockwise; 2, 4
clockwise — the spins that make the drag moments give the thesis' yaw row
τψ ∝ f2 + f4 − f1 − f3) h_r = J_r(Ω1 + Ω3 − Ω2 − Ω4) e = −J_r Ω_thesis e, and
−ω × h_r = J_r Ω_thesis (ω_y, −ω_x, 0): the sign of (A.33)/(A.35), the opposite of
(A.37)/(B.27). We keep the physically derived sign (it conserves world-frame angular
momentum, tested); (B.27)'s sign and its yaw row cannot both hold for one spin assignment. At hover Σ σ_i Ω_i = 0, so the term only acts while a yaw torque is applied.

Optional (off by default, as in the thesis and DESIGN.md): the reaction torque of the
rotor accelerations, −J_r Σ σ_i Ω̇_i e, which completes d/dt(Jω + h_r). It is about 7×
the drag yaw torque during a yaw step at hover (J_r K_m / (2 Ω_h k_M) ≈ 6.9), so it matters
for yaw transients; enable it with ``pack_params(..., rotor_reaction_torque=True)``.
"""

from __future__ import annotations

import weakref

import numpy as np
from numba import njit

from onboard.model.airframe import Airframe

STATE_SIZE = 17
IDX_P = 0
IDX_V = 3
IDX_Q = 6
IDX_W = 10
IDX_ROTOR = 13

RIGID_STATE_SIZE = 13   # p, v, q, ω — the design model without rotor states

# Layout of the packed parameter vector (pack_params). Indices are part of the API so that
# other numba kernels (estimators, controllers) can read it.
P_MASS = 0
P_G = 1
P_J = 2            # 3 entries: Jx, Jy, Jz
P_JR = 5
P_KF = 6           # N / (rad/s)²
P_KM = 7           # N·m / (rad/s)²
P_KMOTOR = 8       # K_m, 1/s
P_ROTOR_MIN = 9    # rad/s (the mixer's floor; the motor model itself clips at 0)
P_ROTOR_MAX = 10   # rad/s
P_ROTOR_X = 11     # 4 entries, m
P_ROTOR_Y = 15     # 4 entries, m
P_SPIN = 19        # 4 entries, ±1
P_REACTION = 23    # 1.0: include −J_r Σ σ_i Ω̇_i about z
PARAMS_SIZE = 24


def pack_params(airframe: Airframe, *, rotor_reaction_torque: bool = False) -> np.ndarray:
    """Everything the numba kernels need, as one float64 vector (layout: P_* constants)."""
    p = np.zeros(PARAMS_SIZE)
    p[P_MASS] = airframe.mass_kg
    p[P_G] = airframe.gravity_m_s2
    p[P_J:P_J + 3] = np.asarray(airframe.inertia_kg_m2, dtype=float)
    p[P_JR] = airframe.rotor_inertia_kg_m2
    p[P_KF] = airframe.thrust_coeff_n_per_rad_s2
    p[P_KM] = airframe.moment_coeff_nm_per_rad_s2
    p[P_KMOTOR] = airframe.motor_bandwidth_1_s
    p[P_ROTOR_MIN] = airframe.rotor_speed_min_rad_s
    p[P_ROTOR_MAX] = airframe.rotor_speed_max_rad_s
    pos = np.asarray(airframe.rotor_position_m, dtype=float)
    p[P_ROTOR_X:P_ROTOR_X + 4] = pos[:, 0]
    p[P_ROTOR_Y:P_ROTOR_Y + 4] = pos[:, 1]
    p[P_SPIN:P_SPIN + 4] = np.asarray(airframe.rotor_spin, dtype=float)
    p[P_REACTION] = 1.0 if rotor_reaction_torque else 0.0
    return p


# Packed parameters per Airframe object, for f() and the mixer, which are called often.
# Airframe holds ndarrays and so is unhashable: key on id() and drop the entry when the
# object is collected, so that a recycled id can never return stale parameters.
_PACKED: dict[int, np.ndarray] = {}


def packed_params(airframe: Airframe) -> np.ndarray:
    """pack_params(airframe), computed once per Airframe object (read-only)."""
    key = id(airframe)
    p = _PACKED.get(key)
    if p is None:
        p = pack_params(airframe)
        p.setflags(write=False)
        _PACKED[key] = p
        weakref.finalize(airframe, _PACKED.pop, key, None)
    return p


def _as_params(params) -> np.ndarray:
    if isinstance(params, Airframe):
        return packed_params(params)
    return np.asarray(params, dtype=np.float64)


# ---------------------------------------------------------------------------- kernels


@njit(cache=True)
def torque_disturbance_nm(kind, t_s):
    """The thesis' attitude disturbances, N·m: kind 1 = d1 (3.27), 2 = d2 (3.28), else 0."""
    if kind == 1:
        return 0.01 + 0.01 * np.sin(0.024 * np.pi * t_s) + 0.05 * np.sin(1.32 * np.pi * t_s)
    if kind == 2:
        return 0.1 + 0.1 * np.cos(0.24 * np.pi * t_s) + 0.5 * np.sin(1.32 * np.pi * t_s)
    return 0.0


@njit(cache=True)
def _derivative_into(x, u, p, fx, fy, fz, tqx, tqy, tqz, out):
    """xdot of the 17-state model into `out`, no allocation (the plant's inner loop)."""
    kf = p[P_KF]
    km = p[P_KM]
    kmot = p[P_KMOTOR]
    wmax = p[P_ROTOR_MAX]

    # Rotor forces and moments: f_i = k_f Ω_i² (3.50) along body z at r_i, drag
    # −σ_i k_M Ω_i² about z (3.51); τ = Σ r_i × f_i gives (y_i f_i, −x_i f_i) (A.27).
    thrust = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    hz = 0.0
    hz_dot = 0.0
    for i in range(4):
        w = x[13 + i]
        s = w * w
        thrust += s
        tx += p[P_ROTOR_Y + i] * s
        ty -= p[P_ROTOR_X + i] * s
        tz -= p[P_SPIN + i] * s
        hz += p[P_SPIN + i] * w
        # Motor model (3.52): first order towards the command, saturated in [0, Ω_max].
        c = u[i]
        if c < 0.0:
            c = 0.0
        elif c > wmax:
            c = wmax
        wdot = kmot * (c - w)
        out[13 + i] = wdot
        hz_dot += p[P_SPIN + i] * wdot
    thrust *= kf
    tx *= kf
    ty *= kf
    tz *= km
    hz *= p[P_JR]

    mz = tz + tqz
    if p[P_REACTION] != 0.0:
        mz -= p[P_JR] * hz_dot
    _rigid_body_into(x, thrust, tx + tqx, ty + tqy, mz, hz, fx, fy, fz, p, out)


@njit(cache=True)
def _rigid_body_into(x, thrust, mx, my, mz, hz, fx, fy, fz, p, out):
    """The rigid body of (3.7) into out[0:13]: thrust f along body z, body moments
    (mx, my, mz), rotor angular momentum hz along body z, world force (fx, fy, fz).

    One copy of the equations for the plant (17 states, with rotors) and the design model
    (13 states, thrust and torques in)."""
    m = p[P_MASS]
    q0 = x[6]
    q1 = x[7]
    q2 = x[8]
    q3 = x[9]
    wx = x[10]
    wy = x[11]
    wz = x[12]
    # ṗ = v
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    # v̇ = −g e + (f/m) R_q e + F/m (3.7); R_q e is the third column of (B.12), as in (B.24).
    a = thrust / m
    out[3] = a * 2.0 * (q1 * q3 + q0 * q2) + fx / m
    out[4] = a * 2.0 * (q2 * q3 - q0 * q1) + fy / m
    out[5] = a * (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) - p[P_G] + fz / m
    # q̇ = ½ q ⊗ [0, ω] (B.10)/(B.23)
    out[6] = 0.5 * (-q1 * wx - q2 * wy - q3 * wz)
    out[7] = 0.5 * (q0 * wx - q3 * wy + q2 * wz)
    out[8] = 0.5 * (q3 * wx + q0 * wy - q1 * wz)
    out[9] = 0.5 * (-q2 * wx + q1 * wy + q0 * wz)
    # J ω̇ = −ω × Jω − ω × h_r + τ (3.7): full Euler equation, not the small-angle (A.31).
    jx = p[P_J]
    jy = p[P_J + 1]
    jz = p[P_J + 2]
    # ω × (Jω + h_r e) with h_r along body z.
    cx = wy * (jz * wz + hz) - wz * jy * wy
    cy = wz * jx * wx - wx * (jz * wz + hz)
    cz = wx * jy * wy - wy * jx * wx
    out[10] = (mx - cx) / jx
    out[11] = (my - cy) / jy
    out[12] = (mz - cz) / jz


@njit(cache=True)
def _rk4_into(t, x, u, p, dt, fx, fy, fz, tqx, tqy, tqz, dist_kind, ax, ay, az,
              out, k1, k2, k3, k4, xt):
    """One classical RK4 step into `out` (may alias `x`), quaternion renormalised.

    The external force is held over the step; the body torque is tq + axes·d(t) with the
    smooth disturbance d (kind 0/1/2) evaluated at each stage time, so it keeps 4th order.
    """
    n = x.shape[0]
    h2 = 0.5 * dt
    d = torque_disturbance_nm(dist_kind, t)
    _derivative_into(x, u, p, fx, fy, fz, tqx + ax * d, tqy + ay * d, tqz + az * d, k1)
    for j in range(n):
        xt[j] = x[j] + h2 * k1[j]
    d = torque_disturbance_nm(dist_kind, t + h2)
    _derivative_into(xt, u, p, fx, fy, fz, tqx + ax * d, tqy + ay * d, tqz + az * d, k2)
    for j in range(n):
        xt[j] = x[j] + h2 * k2[j]
    _derivative_into(xt, u, p, fx, fy, fz, tqx + ax * d, tqy + ay * d, tqz + az * d, k3)
    for j in range(n):
        xt[j] = x[j] + dt * k3[j]
    d = torque_disturbance_nm(dist_kind, t + dt)
    _derivative_into(xt, u, p, fx, fy, fz, tqx + ax * d, tqy + ay * d, tqz + az * d, k4)
    s = dt / 6.0
    for j in range(n):
        out[j] = x[j] + s * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    # RK4 does not preserve |q| = 1; project back after every step.
    nq = np.sqrt(out[6] * out[6] + out[7] * out[7] + out[8] * out[8] + out[9] * out[9])
    for j in range(6, 10):
        out[j] /= nq


@njit(cache=True)
def derivative(t, x, u, p, force_world_n, torque_body_nm):
    """xdot of (3.7)/(B.27) with rotors (3.52) and an external wrench.

    t s, x (17,), u commanded rotor speeds (4,) rad/s, p = pack_params(airframe),
    force_world_n (3,) world frame, torque_body_nm (3,) body frame.
    """
    out = np.empty(STATE_SIZE)
    _derivative_into(x, u, p, force_world_n[0], force_world_n[1], force_world_n[2],
                     torque_body_nm[0], torque_body_nm[1], torque_body_nm[2], out)
    return out


@njit(cache=True)
def rk4_step(t, x, u, p, dt, force_world_n, torque_body_nm):
    """x(t + dt) by one RK4 step with u and the wrench held, quaternion renormalised."""
    out = np.empty(STATE_SIZE)
    k1 = np.empty(STATE_SIZE)
    k2 = np.empty(STATE_SIZE)
    k3 = np.empty(STATE_SIZE)
    k4 = np.empty(STATE_SIZE)
    xt = np.empty(STATE_SIZE)
    _rk4_into(t, x, u, p, dt, force_world_n[0], force_world_n[1], force_world_n[2],
              torque_body_nm[0], torque_body_nm[1], torque_body_nm[2], 0, 0.0, 0.0, 0.0,
              out, k1, k2, k3, k4, xt)
    return out


@njit(cache=True)
def _specific_force_body(x, p, fx, fy, fz):
    # a − g_world expressed in the body frame: (f/m) e + R_qᵀ F/m (the gravity cancels).
    m = p[P_MASS]
    thrust = 0.0
    for i in range(4):
        thrust += x[13 + i] * x[13 + i]
    thrust *= p[P_KF]
    q0 = x[6]
    q1 = x[7]
    q2 = x[8]
    q3 = x[9]
    out = np.empty(3)
    # R_qᵀ F: rows of R_qᵀ are the columns of (B.12).
    out[0] = ((q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3) * fx + 2.0 * (q1 * q2 + q0 * q3) * fy
              + 2.0 * (q1 * q3 - q0 * q2) * fz) / m
    out[1] = (2.0 * (q1 * q2 - q0 * q3) * fx + (q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3) * fy
              + 2.0 * (q2 * q3 + q0 * q1) * fz) / m
    out[2] = (2.0 * (q1 * q3 + q0 * q2) * fx + 2.0 * (q2 * q3 - q0 * q1) * fy
              + (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) * fz) / m + thrust / m
    return out


@njit(cache=True)
def rigid_body_derivative(t, x, u, p):
    """Design model: 13 states (p, v, q, ω), input u = [thrust_n, τx, τy, τz] (N, N·m).

    (3.7) without rotor states: no motor lag and no rotor gyroscopic term (h_r = 0, exact
    at hover where Σ σ_i Ω_i = 0). This is the model the thesis' controllers are written for.
    """
    out = np.empty(RIGID_STATE_SIZE)
    _rigid_body_into(x, u[0], u[1], u[2], u[3], 0.0, 0.0, 0.0, 0.0, p, out)
    return out


# ------------------------------------------------------------------ Python-facing API

_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


def f(t: float, x, u, params) -> np.ndarray:
    """xdot = f(t, x, u, params) without external wrench (python-control / scipy style).

    params: an Airframe or a vector from pack_params().
    """
    return derivative(float(t), np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64),
                      _as_params(params), _ZERO3, _ZERO3)


def rigid_body_f(t: float, x, u, params) -> np.ndarray:
    """rigid_body_derivative with an Airframe or packed params; u = [thrust_n, τx, τy, τz]."""
    return rigid_body_derivative(float(t), np.asarray(x, dtype=np.float64),
                                 np.asarray(u, dtype=np.float64), _as_params(params))


def specific_force_body(x, p, force_world_n=None) -> np.ndarray:
    """What an ideal accelerometer at the centre of mass reads, body frame, m/s².

    (v̇ + g e) rotated into the body: thrust/m along body z plus the external force. At
    hover ≈ [0, 0, +g]; in free fall 0. (Ground reaction is the plant's business.)
    """
    x = np.asarray(x, dtype=np.float64)
    p = _as_params(p)
    if force_world_n is None:
        return _specific_force_body(x, p, 0.0, 0.0, 0.0)
    fw = np.asarray(force_world_n, dtype=np.float64)
    return _specific_force_body(x, p, fw[0], fw[1], fw[2])


def hover_rotor_speeds_rad_s(airframe: Airframe) -> np.ndarray:
    """The four equal rotor speeds whose thrust is m g (all torques zero)."""
    return np.full(4, airframe.hover_rotor_speed_rad_s)


def linearize(fun, t: float, x, u, params, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference Jacobians A = ∂fun/∂x, B = ∂fun/∂u at (t, x, u).

    fun: f or rigid_body_f (or any fun(t, x, u, params)). The quaternion is perturbed in
    all four components (no projection), which is what a 17/13-state LQR sees.
    """
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    p = _as_params(params)
    n, m = x.size, u.size
    a = np.empty((n, n))
    b = np.empty((n, m))
    for j in range(n):
        h = eps * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        a[:, j] = (fun(t, xp, u, p) - fun(t, xm, u, p)) / (2.0 * h)
    for j in range(m):
        h = eps * max(1.0, abs(u[j]))
        up, um = u.copy(), u.copy()
        up[j] += h
        um[j] -= h
        b[:, j] = (fun(t, x, up, p) - fun(t, x, um, p)) / (2.0 * h)
    return a, b
