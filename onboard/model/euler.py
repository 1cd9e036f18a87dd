"""Z-Y-X Euler angles (roll φ, pitch θ, yaw ψ) for the Euler-angle design model.

Thesis Section 3.4 and Appendix A (eqs. (A.1)–(A.38)): ζ = [φ, θ, ψ], R_θ = Rz(ψ) Ry(θ) Rx(φ)
(body → world, the matrix printed after (3.29)). Tandem's state carries quaternions
(DESIGN.md §3); these helpers convert and give the exact Euler-rate map that the thesis
replaces by η = ζ̇ ≈ ω under its small-angle assumption ((3.30)).

All functions are numba kernels so that the per-step controller arithmetic stays in
compiled code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from onboard.model.quaternion import to_euler


@njit(cache=True)
def wrap_angle(a):
    """a wrapped to (−π, π]: angle errors are taken the short way round."""
    return a - 2.0 * math.pi * math.ceil((a - math.pi) / (2.0 * math.pi))


@njit(cache=True)
def from_quaternion(q):
    """ζ = [φ, θ, ψ] (rad) of a unit quaternion; (B.14) via quaternion.to_euler.

    q and −q give the same angles. θ ∈ [−π/2, π/2]; at θ = ±π/2 (gimbal lock) φ and ψ are
    not separately defined — the Euler laws are not meant for that region.
    """
    return to_euler(q)


@njit(cache=True)
def angle_error(zeta_d, zeta):
    """ζ̃ = ζ_d − ζ, each entry wrapped to (−π, π] (ψ_d = 179°, ψ = −179° is a 2° error)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = wrap_angle(zeta_d[i] - zeta[i])
    return out


@njit(cache=True)
def rate_matrix(zeta):
    """W(ζ) with ζ̇ = W(ζ) ω (ω body rates), Z-Y-X angles (Appendix A, (A.5) inverted).

        φ̇ = ω_x + sφ tθ ω_y + cφ tθ ω_z
        θ̇ =        cφ ω_y    − sφ ω_z
        ψ̇ =       (sφ ω_y    + cφ ω_z)/cθ

    Singular at θ = ±π/2. At ζ = 0 it is the identity: the thesis' η = ζ̇ = ω.
    """
    sphi, cphi = math.sin(zeta[0]), math.cos(zeta[0])
    cth = math.cos(zeta[1])
    tth = math.tan(zeta[1])
    w = np.empty((3, 3))
    w[0, 0] = 1.0
    w[0, 1] = sphi * tth
    w[0, 2] = cphi * tth
    w[1, 0] = 0.0
    w[1, 1] = cphi
    w[1, 2] = -sphi
    w[2, 0] = 0.0
    w[2, 1] = sphi / cth
    w[2, 2] = cphi / cth
    return w
