"""Mixer: total thrust and body torques ↔ rotor speeds, through the allocation matrix.

[f, τx, τy, τz] = A Ω² with A = Airframe.allocation_matrix() (τ = Σ r_i × f_i plus the
drag moments; for hummingbird.toml this is (A.27)/(A.38)). `mix` solves Ω² = A⁻¹ w and
fits the result into [Ω_min², Ω_max²]:

Saturation priority (attitude first, as the thesis' torque laws assume their torque arrives):

1. roll and pitch torques are kept;
2. the yaw torque is given up first: it is scaled by the largest α ∈ [0, 1] that fits;
3. if thrust + roll/pitch alone do not fit, the collective thrust is shifted (by the
   smallest amount, up or down) until they do — then yaw gets whatever fits after that;
4. only if the roll/pitch differential is wider than the rotor range itself is it scaled
   down (largest factor that fits with some thrust shift).

`mix_with_status` also returns a bit mask of what was given up (SAT_* flags).
"""

from __future__ import annotations

import weakref

import numpy as np
from numba import njit

from onboard.model.airframe import Airframe

SAT_YAW = 1          # yaw torque reduced
SAT_THRUST = 2       # collective thrust shifted
SAT_ROLL_PITCH = 4   # roll/pitch torque scaled down


@njit(cache=True)
def _shift_interval(s, t, lo, hi):
    """The interval [cmin, cmax] of c with lo ≤ s + c t ≤ hi element-wise (t > 0)."""
    cmin = -np.inf
    cmax = np.inf
    for i in range(4):
        a = (lo - s[i]) / t[i]
        b = (hi - s[i]) / t[i]
        if a > cmin:
            cmin = a
        if b < cmax:
            cmax = b
    return cmin, cmax


@njit(cache=True)
def _max_fraction(s, d, lo, hi):
    """Largest α ∈ [0, 1] with lo ≤ s + α d ≤ hi, given that s itself fits."""
    alpha = 1.0
    for i in range(4):
        v = s[i] + d[i]
        if v > hi and d[i] > 0.0:
            a = (hi - s[i]) / d[i]
            if a < alpha:
                alpha = a
        elif v < lo and d[i] < 0.0:
            a = (lo - s[i]) / d[i]
            if a < alpha:
                alpha = a
    return max(alpha, 0.0)


@njit(cache=True)
def _mix_kernel(thrust_n, tx, ty, tz, a_inv, lo, hi, out):
    """Rotor speeds into `out`; returns the SAT_* bit mask. lo, hi bound Ω² (rad²/s²)."""
    if not (np.isfinite(thrust_n) and np.isfinite(tx) and np.isfinite(ty) and np.isfinite(tz)):
        raise ValueError("mix: thrust and torques must be finite")
    t = a_inv[:, 0]
    s0 = np.empty(4)    # thrust + roll/pitch
    yaw = np.empty(4)   # yaw part
    rp = np.empty(4)    # roll/pitch part
    for i in range(4):
        rp[i] = a_inv[i, 1] * tx + a_inv[i, 2] * ty
        s0[i] = t[i] * thrust_n + rp[i]
        yaw[i] = a_inv[i, 3] * tz
    status = 0
    fits = True
    for i in range(4):
        if s0[i] < lo or s0[i] > hi:
            fits = False
    if not fits:
        cmin, cmax = _shift_interval(s0, t, lo, hi)
        if cmin > cmax:
            # Even a thrust shift cannot fit the roll/pitch differential: bisect for the
            # largest roll/pitch scale β that fits with some shift.
            status |= SAT_ROLL_PITCH
            b_lo, b_hi = 0.0, 1.0
            for _ in range(60):
                beta = 0.5 * (b_lo + b_hi)
                for i in range(4):
                    s0[i] = t[i] * thrust_n + beta * rp[i]
                cmin, cmax = _shift_interval(s0, t, lo, hi)
                if cmin <= cmax:
                    b_lo = beta
                else:
                    b_hi = beta
            for i in range(4):
                s0[i] = t[i] * thrust_n + b_lo * rp[i]
            cmin, cmax = _shift_interval(s0, t, lo, hi)
            if cmin > cmax:          # rounding at the boundary: meet in the middle
                cmin = cmax = 0.5 * (cmin + cmax)
        c = 0.0
        if c < cmin:
            c = cmin
        elif c > cmax:
            c = cmax
        if c != 0.0:
            status |= SAT_THRUST
        for i in range(4):
            s0[i] += c * t[i]
    alpha = _max_fraction(s0, yaw, lo, hi)
    if alpha < 1.0:
        status |= SAT_YAW
    for i in range(4):
        s = s0[i] + alpha * yaw[i]
        # Clip the last ulp of rounding so that the sqrt and the limits always hold.
        if s < lo:
            s = lo
        elif s > hi:
            s = hi
        out[i] = np.sqrt(s)
    return status


class Mixer:
    """The mixer of one airframe, with A and A⁻¹ computed once (hot-loop form of `mix`)."""

    def __init__(self, airframe: Airframe):
        a = airframe.allocation_matrix()
        if np.linalg.matrix_rank(a) < 4:
            raise ValueError(f"airframe {airframe.name!r}: allocation matrix is singular; "
                             "check rotor positions and spins")
        self.allocation = a
        self.allocation.setflags(write=False)
        self.allocation_inv = np.ascontiguousarray(np.linalg.inv(a))
        self.allocation_inv.setflags(write=False)
        if not np.all(self.allocation_inv[:, 0] > 0.0):
            raise ValueError(f"airframe {airframe.name!r}: collective thrust does not raise "
                             "every rotor; the saturation logic needs it")
        self.rotor_speed_min_rad_s = airframe.rotor_speed_min_rad_s
        self.rotor_speed_max_rad_s = airframe.rotor_speed_max_rad_s
        self._lo = airframe.rotor_speed_min_rad_s ** 2
        self._hi = airframe.rotor_speed_max_rad_s ** 2

    def mix(self, thrust_n: float, torque_body_nm, out: np.ndarray | None = None) -> np.ndarray:
        """Rotor speeds (4,) rad/s; pass `out` (float64 (4,)) to avoid an allocation."""
        if out is None:
            out = np.empty(4)
        _mix_kernel(float(thrust_n), float(torque_body_nm[0]), float(torque_body_nm[1]),
                    float(torque_body_nm[2]), self.allocation_inv, self._lo, self._hi, out)
        return out

    def mix_with_status(self, thrust_n: float, torque_body_nm) -> tuple[np.ndarray, int]:
        out = np.empty(4)
        status = _mix_kernel(float(thrust_n), float(torque_body_nm[0]), float(torque_body_nm[1]),
                             float(torque_body_nm[2]), self.allocation_inv, self._lo, self._hi, out)
        return out, int(status)

    def forward(self, rotor_speed_rad_s) -> tuple[float, np.ndarray]:
        w = np.asarray(rotor_speed_rad_s, dtype=np.float64)
        wrench = self.allocation @ (w * w)
        return float(wrench[0]), wrench[1:4].copy()


# One Mixer per Airframe object (unhashable: key on id, dropped when the airframe dies).
_MIXERS: dict[int, Mixer] = {}


def mixer_for(airframe: Airframe) -> Mixer:
    key = id(airframe)
    m = _MIXERS.get(key)
    if m is None:
        m = Mixer(airframe)
        _MIXERS[key] = m
        weakref.finalize(airframe, _MIXERS.pop, key, None)
    return m


def mix(thrust_n: float, torque_body_nm, airframe: Airframe) -> np.ndarray:
    """Rotor speeds (4,) rad/s for total thrust (N) and body torques (N·m), saturated."""
    return mixer_for(airframe).mix(thrust_n, torque_body_nm)


def mix_with_status(thrust_n: float, torque_body_nm, airframe: Airframe) -> tuple[np.ndarray, int]:
    """Like mix, plus the SAT_* bit mask of what saturation gave up (0 = exact)."""
    return mixer_for(airframe).mix_with_status(thrust_n, torque_body_nm)


def mixer_forward(rotor_speed_rad_s, airframe: Airframe) -> tuple[float, np.ndarray]:
    """(thrust_n, torque_body_nm (3,)) produced by the rotor speeds: A Ω²."""
    return mixer_for(airframe).forward(rotor_speed_rad_s)
