"""Gain synthesis for the H∞ quaternion laws: Theorems 3.2 and 3.3 of the thesis.

The theorems state lower bounds on the gains in terms of γ, the weights W1..W4 and J:

    (3.21)  ‖K_p‖² ≥ γ² ‖W1‖ / (γ² − 1)
    (3.22)  ‖K_q‖² ≥ γ² ‖W2‖ / (γ² − 1)           (= 3.13, third line)
    (3.23)  ‖K_v‖² ≥ γ² (‖W3‖ + 2‖K_p‖) / (γ² − 1)
    (3.24)  ‖K_ω‖² ≥ γ² (‖W4‖ − √3 ‖J‖ ‖K_q‖) / (γ² − 1)   (= 3.14)

plus the V ≥ 0 conditions (3.13 first lines, 3.21 first lines) with
C_q = K_q K_ω (1/γ² − 1) and C_p = K_p K_v (1 − 1/γ²).

The printed conditions contain sign slips (docs/errata.md E5): C_q as printed is negative
for every γ > 1, while V needs C_q > 0. This module evaluates three readings and says
which hold (docs/control.md §4 has the table and the derivation):

* ``printed``      — as printed, ‖·‖ the spectral norm (largest diagonal entry), C_q as printed;
* ``element-wise`` — DESIGN.md §4: each diagonal entry on its own, K_i = sqrt(γ² W_i/(γ² − 1)),
  (3.24) with J_i and K_q,i, V ≥ 0 with the sign of C_q corrected. For diagonal gains
  and weights the quadratic terms of the Hamiltonian separate per axis, so this is the
  reading in which the bounds are actually sufficient (the printed ‖K‖² ‖x‖² step needs
  the smallest entry, not the norm, because it multiplies the negative 1/γ² − 1);
* ``re-derived``   — our own re-derivation with the error kinematics of q̃ = q⁻¹ ⊗ q_d:
  d/dt q̃0 = −½ q̃ᵀω̃ and d/dt q̃ = ½ (q̃0 I − S(q̃)) ω̃ (both signs opposite to (3.10)/(3.16)).
  That makes C_q = K_q K_ω (1 − 1/γ²) > 0 consistently, turns the −√3‖J‖‖K_q‖ of (3.24)
  into +‖J K_q‖ (‖q̃0 I − S(q̃)‖ = 1 for a unit q̃) and gives V ≥ 0 ⇔ 2 C_q K_ω ≥ J K_q².

Synthesis (``synthesize_attitude`` / ``synthesize_path``) uses the element-wise reading,
which reproduces the quoted gains to rounding.

Euler-angle laws (Section 3.4): conditions (3.36)/(3.37) (attitude) and Theorem 3.4
(3.44)–(3.47) (path), in the same three readings:

    (3.36)  C_ζ K_η ≥ J K_ζ²,  C_ζ = K_ζ K_η (1 − 1/γ²),  ‖K_ζ‖² ≥ γ² ‖W2‖/(γ² − 1)   (= 3.45)
    (3.37)  ‖K_η‖² ≥ γ² (‖W4‖ + 2‖J‖‖K_ζ‖)/(γ² − 1)                                (= 3.47)
    (3.44)  ‖K_p‖² ≥ γ² ‖W1‖/(γ² − 1),  (3.46) ‖K_v‖² ≥ γ² (‖W3‖ + 2‖K_p‖)/(γ² − 1)

Here C_ζ carries the right sign, and redoing the Hamiltonian of (3.32)/(3.34) per axis gives
exactly the element-wise bounds (the C_ζ cross term cancels ζ̃ᵀK_ζK_η η̃ only if C_ζ is the
diagonal K_ζ K_η (1 − 1/γ²), not the scalar "C_ζ I" of (3.34)); V ≥ 0 is the pair of 2×2
blocks C_p K_v ≥ K_p² and C_ζ K_η ≥ J K_ζ² (the third printed line of Theorem 3.4 is not a
minor of that block-diagonal matrix). So ``re-derived`` = ``element-wise`` plus the block
conditions, and the cubic terms ζ̃ᵀK_ζ S(η̃)Jη̃, η̃ᵀK_η S(η̃)Jη̃ that the proof drops (they are
not zero for non-scalar gains) remain third order.

``python -m onboard.control.hinf_synthesis`` prints the report for every gain family of
configs/gains/hinf_quat.toml and configs/gains/hinf_euler.toml.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

SQRT3 = math.sqrt(3.0)


# --------------------------------------------------------------------------------------
# Bounds
# --------------------------------------------------------------------------------------

def _ratio(gamma: float) -> float:
    """γ²/(γ² − 1), the factor in every bound; needs γ > 1."""
    if not gamma > 1.0:
        raise ValueError(f"gamma must be > 1 for the bounds of Theorems 3.2/3.3 (got {gamma})")
    return gamma * gamma / (gamma * gamma - 1.0)


def proportional_bound(gamma: float, w) -> np.ndarray:
    """(3.21)/(3.22) element-wise: K ≥ sqrt(γ² W / (γ² − 1))."""
    return np.sqrt(_ratio(gamma) * np.asarray(w, dtype=float))


def velocity_bound(gamma: float, w3, k_p) -> np.ndarray:
    """(3.23) element-wise: K_v ≥ sqrt(γ² (W3 + 2 K_p) / (γ² − 1))."""
    return np.sqrt(_ratio(gamma) * (np.asarray(w3, dtype=float) + 2.0 * np.asarray(k_p, dtype=float)))


def rate_bound(gamma: float, w4, j, k_q, reading: str = "element-wise") -> np.ndarray:
    """(3.24)/(3.14) lower bound on K_ω; 0 where the right-hand side is negative (vacuous).

    ``printed``: scalar bound from ‖W4‖, ‖J‖, ‖K_q‖ (spectral norms), returned for all axes.
    ``element-wise``: W4_i − √3 J_i K_q,i per axis. ``re-derived``: W4_i + J_i K_q,i.
    """
    w4, j, k_q = (np.asarray(x, dtype=float) for x in (w4, j, k_q))
    if reading == "printed":
        rhs = _ratio(gamma) * (w4.max() - SQRT3 * j.max() * k_q.max())
        return np.full(3, math.sqrt(rhs) if rhs > 0.0 else 0.0)
    if reading == "element-wise":
        rhs = _ratio(gamma) * (w4 - SQRT3 * j * k_q)
    elif reading == "re-derived":
        rhs = _ratio(gamma) * (w4 + j * k_q)
    else:
        raise ValueError(f"unknown reading {reading!r}")
    return np.sqrt(np.maximum(rhs, 0.0))


def min_gamma_translational(k_p: float, k_v: float) -> float:
    """Smallest γ for which some W1, W3 > 0 make (k_p, k_v) satisfy (3.21) and (3.23).

    (3.21) holds for W1 = k_p² (γ² − 1)/γ² > 0 at any γ > 1; (3.23) needs
    k_v² > 2 k_p γ²/(γ² − 1), i.e. γ² > r/(r − 1) with r = k_v²/(2 k_p) > 1.
    Returns inf when r ≤ 1 (no γ works).
    """
    r = k_v * k_v / (2.0 * k_p)
    return math.sqrt(r / (r - 1.0)) if r > 1.0 else math.inf


# --------------------------------------------------------------------------------------
# Synthesis
# --------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class AttitudeSynthesis:
    k_q: np.ndarray
    k_omega: np.ndarray
    conditions: list


@dataclasses.dataclass(frozen=True)
class PathSynthesis:
    k_p: np.ndarray       # NaN where W1 is not given
    k_v: np.ndarray       # NaN where W1 or W3 is not given
    k_q: np.ndarray
    k_omega: np.ndarray
    conditions: list


def synthesize_attitude(gamma: float, w2, w4, j) -> AttitudeSynthesis:
    """Smallest gains meeting Theorem 3.2's bounds, element-wise (the DESIGN.md §4 reading)."""
    k_q = proportional_bound(gamma, w2)
    k_omega = rate_bound(gamma, w4, j, k_q, "element-wise")
    return AttitudeSynthesis(k_q, k_omega, check_attitude(gamma, w2, w4, j, k_q, k_omega))


def synthesize_path(gamma: float, w1, w2, w3, w4, j) -> PathSynthesis:
    """Smallest gains meeting Theorem 3.3's bounds (3.21)–(3.24), element-wise.

    W1 and W3 are 3-vectors [x, y, z]; NaN entries (the thesis gives only W1z, W3z) yield
    NaN gains for that axis.
    """
    k_p = proportional_bound(gamma, w1)
    k_v = velocity_bound(gamma, w3, k_p)
    att = synthesize_attitude(gamma, w2, w4, j)
    conds = check_path(gamma, w1, w2, w3, w4, j, k_p, k_v, att.k_q, att.k_omega)
    return PathSynthesis(k_p, k_v, att.k_q, att.k_omega, conds)


# --------------------------------------------------------------------------------------
# Checking given gains
# --------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Condition:
    """One condition of a theorem, evaluated for given gains under one reading."""
    equation: str            # "(3.22)"
    text: str                # what is compared
    reading: str             # printed | element-wise | re-derived
    lhs: np.ndarray          # per axis (or one value repeated)
    rhs: np.ndarray
    axes: tuple = (0, 1, 2)  # the axes the condition applies to

    @property
    def holds(self) -> bool:
        idx = list(self.axes)
        return bool(np.all(self.lhs[idx] >= self.rhs[idx]))

    @property
    def margin(self) -> np.ndarray:
        """lhs/rhs − 1 per axis (negative: short by that fraction); ±inf where rhs ≤ 0."""
        rhs_pos = np.where(self.rhs > 0.0, self.rhs, 1.0)
        return np.where(self.rhs > 0.0, self.lhs / rhs_pos - 1.0,
                        np.where(self.lhs >= self.rhs, np.inf, -np.inf))

    def describe(self) -> str:
        idx = list(self.axes)
        fmt = lambda a: "[" + ", ".join(f"{v:.4g}" for v in np.asarray(a)[idx]) + "]"
        marg = ", ".join("ok" if m >= 0 else ("violated" if m == -np.inf else f"{100 * m:+.1f}%")
                         for m in self.margin[idx])
        return (f"{self.equation:<8} {self.reading:<12} {'holds' if self.holds else 'FAILS':<6} "
                f"{self.text}: {fmt(self.lhs)} >= {fmt(self.rhs)}  ({marg})")


def _v3(x) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    return np.full(3, float(a)) if a.ndim == 0 else a


def check_attitude(gamma: float, w2, w4, j, k_q, k_omega) -> list[Condition]:
    """Theorem 3.2: (3.13) V ≥ 0 and the K_q bound, (3.14) the K_ω bound, three readings."""
    return _attitude_conditions(gamma, w2, w4, j, k_q, k_omega, "(3.13)", "(3.13)", "(3.14)")


def _attitude_conditions(gamma, w2, w4, j, k_q, k_omega, eq_v, eq_q, eq_w) -> list[Condition]:
    w2, w4, j, k_q, k_w = (np.asarray(x, dtype=float) for x in (w2, w4, j, k_q, k_omega))
    r = _ratio(gamma)
    c_q_printed = k_q * k_w * (1.0 / gamma ** 2 - 1.0)
    c_q = -c_q_printed
    return [
        Condition(eq_v, "C_q = K_q K_w (1/γ² − 1) > 0", "printed", c_q_printed, np.zeros(3)),
        Condition(eq_v, "C_q K_w ≥ J K_q²", "printed", c_q_printed * k_w, j * k_q ** 2),
        Condition(eq_v, "C_q K_w ≥ J K_q², C_q = K_q K_w (1 − 1/γ²)", "element-wise", c_q * k_w, j * k_q ** 2),
        Condition(eq_v, "2 C_q K_w ≥ J K_q²", "re-derived", 2.0 * c_q * k_w, j * k_q ** 2),
        Condition(eq_q, "‖K_q‖² ≥ γ²‖W2‖/(γ²−1)", "printed", _v3(k_q.max() ** 2), _v3(r * w2.max())),
        Condition(eq_q, "K_q² ≥ γ² W2/(γ²−1)", "element-wise", k_q ** 2, r * w2),
        Condition(eq_w, "‖K_w‖² ≥ γ²(‖W4‖ − √3‖J‖‖K_q‖)/(γ²−1)", "printed",
                  _v3(k_w.max() ** 2), _v3(r * (w4.max() - SQRT3 * j.max() * k_q.max()))),
        Condition(eq_w, "K_w² ≥ γ²(W4 − √3 J K_q)/(γ²−1)", "element-wise", k_w ** 2, r * (w4 - SQRT3 * j * k_q)),
        Condition(eq_w, "K_w² ≥ γ²(W4 + J K_q)/(γ²−1)", "re-derived", k_w ** 2, r * (w4 + j * k_q)),
    ]


def check_path(gamma: float, w1, w2, w3, w4, j, k_p, k_v, k_q, k_omega) -> list[Condition]:
    """Theorem 3.3: V ≥ 0 conditions and (3.21)–(3.24). Axes with NaN weights are skipped."""
    w1, w3, k_p, k_v = (_v3(x) for x in (w1, w3, k_p, k_v))
    w2, w4, j, k_q, k_w = (np.asarray(x, dtype=float) for x in (w2, w4, j, k_q, k_omega))
    r = _ratio(gamma)
    trans_axes = tuple(i for i in range(3) if math.isfinite(w1[i]) and math.isfinite(w3[i])
                       and math.isfinite(k_p[i]) and math.isfinite(k_v[i]))
    c_p = k_p * k_v * (1.0 - 1.0 / gamma ** 2)
    c_q_printed = k_q * k_w * (1.0 / gamma ** 2 - 1.0)
    c_q = -c_q_printed

    def third(cq):
        # As printed: C_p C_q K_v K_w ≥ C_p J K_q² K_v − J K_q² K_p² + C_q K_p² K_w (index by index).
        return c_p * cq * k_v * k_w, c_p * j * k_q ** 2 * k_v - j * k_q ** 2 * k_p ** 2 + cq * k_p ** 2 * k_w

    def sn(a):  # spectral norm of a diagonal over the given axes
        return float(np.max(np.abs(a[list(trans_axes)]))) if trans_axes else math.nan

    out = [
        Condition("(3.21)", "C_p C_q ≥ 0", "printed", c_p * c_q_printed, np.zeros(3), trans_axes),
        Condition("(3.21)", "C_p C_q ≥ 0, C_q = K_q K_w (1 − 1/γ²)", "element-wise", c_p * c_q, np.zeros(3), trans_axes),
        Condition("(3.21)", "C_p K_v ≥ K_p²", "element-wise", c_p * k_v, k_p ** 2, trans_axes),
        Condition("(3.21)", "C_p C_q K_v K_w ≥ C_p J K_q² K_v − J K_q² K_p² + C_q K_p² K_w", "printed",
                  *third(c_q_printed), axes=trans_axes),
        Condition("(3.21)", "same, C_q = K_q K_w (1 − 1/γ²)", "element-wise", *third(c_q), axes=trans_axes),
        Condition("(3.21)", "‖K_p‖² ≥ γ²‖W1‖/(γ²−1)", "printed", _v3(sn(k_p) ** 2), _v3(r * sn(w1)), trans_axes),
        Condition("(3.21)", "K_p² ≥ γ² W1/(γ²−1)", "element-wise", k_p ** 2, r * w1, trans_axes),
        Condition("(3.23)", "‖K_v‖² ≥ γ²(‖W3‖ + 2‖K_p‖)/(γ²−1)", "printed",
                  _v3(sn(k_v) ** 2), _v3(r * (sn(w3) + 2.0 * sn(k_p))), trans_axes),
        Condition("(3.23)", "K_v² ≥ γ²(W3 + 2 K_p)/(γ²−1)", "element-wise", k_v ** 2, r * (w3 + 2.0 * k_p), trans_axes),
    ]
    return out + _attitude_conditions(gamma, w2, w4, j, k_q, k_w, "V>=0", "(3.22)", "(3.24)")


# --------------------------------------------------------------------------------------
# Linear loop margins (for the flown gains; docs/control.md §5)
# --------------------------------------------------------------------------------------

def loop_margins(k_p: float, k_v: float, plant_gain: float = 1.0, *, k_i: float = 0.0,
                 motor_bandwidth_1_s: float = 20.0, delay_s: float = 0.02) -> tuple[float, float, float]:
    """Crossover (rad/s), phase margin (deg) and gain margin (dB) of one PD(+I) loop.

    L(s) = (k_i/s + k_p + k_v s) b / s² · K_m/(s + K_m) · e^{−s τ}: a double integrator
    with input gain b (1/m for position, 1/(2J) for the quaternion vector part, since
    q̃ ≈ θ/2), the first-order rotors (3.52) and a pure delay τ standing for the link and
    sensor latency plus half a sample of the zero-order hold. A linear, single-axis
    check, not a proof; it is what rules out the thesis' k_vz = 50 at 50 Hz.
    """
    w = np.logspace(-2, 3.5, 40000)
    s = 1j * w
    L = (k_i / s + k_p + k_v * s) * plant_gain / s ** 2 * motor_bandwidth_1_s / (s + motor_bandwidth_1_s) * np.exp(-s * delay_s)
    mag = np.abs(L)
    phase = np.degrees(np.unwrap(np.angle(L)))
    above = np.nonzero(mag >= 1.0)[0]
    if len(above) == 0:
        return 0.0, math.inf, math.inf
    ic = min(above[-1] + 1, len(w) - 1)
    wc = float(w[ic])
    shift = 360.0 * math.ceil(-phase[ic] / 360.0 - 1.0)   # put phase(ωc) in (−360, 0]
    phase = phase + shift
    pm = 180.0 + float(phase[ic])
    # Phase crossover: where the phase, past its peak (the PD lead), falls through −180°.
    peak = int(np.argmax(phase))
    later = np.nonzero(phase[peak:] <= -180.0)[0]
    gm = -20.0 * math.log10(float(mag[peak + later[0]])) if len(later) else math.inf
    return wc, pm, gm


# --------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------

THESIS_QUOTED = {
    "attitude": dict(k_q=[0.5, 0.5, 0.095], k_omega=[0.07, 0.07, 0.025]),
    "path1": dict(k_q=[0.5, 0.5, 0.095], k_omega=[0.07, 0.07, 0.025], k_pz=112.0, k_vz=50.0),
    "path2": dict(k_q=[0.5, 0.5, 0.095], k_omega=[0.07, 0.07, 0.025], k_pz=105.0, k_vz=50.0),
}


def family_report(family: str, airframe=None) -> str:
    """Text report for one gain family: synthesised vs quoted vs flown, conditions, margins."""
    from onboard.control.hinf_quat import load_gains
    from onboard.model.airframe import load_airframe

    af = airframe or load_airframe()
    gains = load_gains(family)
    d = gains.design
    j = af.inertia_kg_m2
    g3 = lambda a: "(" + ", ".join(f"{x:g}" for x in a) + ")"
    lines = [f"== {family}: {gains.source}", f"   gamma = {d.gamma:g}, W2 = {g3(d.w2)}, W4 = {g3(d.w4)}"
             + ("" if d.w1z is None else f", W1z = {d.w1z:g}, W3z = {d.w3z:g}")]
    att = synthesize_attitude(d.gamma, d.w2, d.w4, j)
    quoted = THESIS_QUOTED.get(family.replace("-thesis", ""), THESIS_QUOTED["path1"])
    f3 = lambda a: "(" + ", ".join(f"{x:.4g}" for x in a) + ")"
    lines.append(f"   K_q      synthesised {f3(att.k_q)}  quoted {f3(quoted['k_q'])}  flown {f3(gains.k_q)}")
    lines.append(f"   K_omega  synthesised {f3(att.k_omega)}  quoted {f3(quoted['k_omega'])}  flown {f3(gains.k_omega)}"
                 f"  [printed (3.24): >= {rate_bound(d.gamma, d.w4, j, att.k_q, 'printed')[0]:.4g}, "
                 f"re-derived: >= {f3(rate_bound(d.gamma, d.w4, j, gains.k_q, 're-derived'))}]")
    if d.w1z is not None:
        kpz = float(proportional_bound(d.gamma, d.w1z))
        kvz = float(velocity_bound(d.gamma, d.w3z, kpz))
        lines.append(f"   k_pz     synthesised {kpz:.4g}  quoted {quoted.get('k_pz', float('nan')):g}  flown {gains.k_p[2]:g}")
        lines.append(f"   k_vz     synthesised {kvz:.4g} (with k_pz = {kpz:.4g}; "
                     f"{float(velocity_bound(d.gamma, d.w3z, quoted['k_pz'])):.4g} with the quoted k_pz)  "
                     f"quoted {quoted.get('k_vz', float('nan')):g}  flown {gains.k_v[2]:g}")
        lines.append(f"   k_pxy, k_vxy flown {gains.k_p[0]:g}, {gains.k_v[0]:g}; k_iz flown {gains.k_iz:g}")
        for name, (kp, kv) in {"xy": (gains.k_p[0], gains.k_v[0]), "z": (gains.k_p[2], gains.k_v[2])}.items():
            lines.append(f"   flown {name}: (3.21)/(3.23) satisfiable for gamma >= {min_gamma_translational(kp, kv):.3f}")
        conds = check_path(d.gamma, [math.nan, math.nan, d.w1z], d.w2, [math.nan, math.nan, d.w3z], d.w4, j,
                           [math.nan, math.nan, gains.k_p[2]], [math.nan, math.nan, gains.k_v[2]], gains.k_q, gains.k_omega)
        lines.append("   conditions for the flown gains (z axis for the translational ones):")
    else:
        conds = check_attitude(d.gamma, d.w2, d.w4, j, gains.k_q, gains.k_omega)
        lines.append("   conditions for the flown gains:")
    lines += ["     " + c.describe() for c in conds]
    jx = float(j[0])
    for lat in (0.010, 0.020):
        tau = lat + 0.01  # + half a 50 Hz sample (zero-order hold)
        wc, pm, gm = loop_margins(0.5 * gains.k_q[0], gains.k_omega[0], 1.0 / jx, delay_s=tau)
        msg = f"   margins at 50 Hz, {1000 * lat:.0f} ms latency: roll/pitch wc {wc:.1f} rad/s PM {pm:.0f} deg GM {gm:.1f} dB"
        if gains.has_position_loop:
            wc, pm, gm = loop_margins(gains.k_p[2], gains.k_v[2], 1.0, k_i=gains.k_iz, delay_s=tau)
            msg += f"; z wc {wc:.1f} rad/s PM {pm:.0f} deg GM {gm:.1f} dB"
        lines.append(msg)
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Euler-angle laws: (3.36)/(3.37) and Theorem 3.4 (3.44)–(3.47)
# --------------------------------------------------------------------------------------

def euler_rate_bound(gamma: float, w4, j, k_zeta, reading: str = "element-wise") -> np.ndarray:
    """(3.37)/(3.47) lower bound on K_η: K_η² ≥ γ² (W4 + 2 J K_ζ)/(γ² − 1).

    ``printed``: one bound from the spectral norms ‖W4‖, ‖J‖, ‖K_ζ‖, returned for all axes;
    ``element-wise`` and ``re-derived`` (the same for the Euler laws): per axis.
    """
    w4, j, k_z = (np.asarray(x, dtype=float) for x in (w4, j, k_zeta))
    if reading == "printed":
        return np.full(3, math.sqrt(_ratio(gamma) * (w4.max() + 2.0 * j.max() * k_z.max())))
    if reading in ("element-wise", "re-derived"):
        return np.sqrt(_ratio(gamma) * (w4 + 2.0 * j * k_z))
    raise ValueError(f"unknown reading {reading!r}")


def synthesize_euler_attitude(gamma: float, w2, w4, j) -> AttitudeSynthesis:
    """Smallest (K_ζ, K_η) meeting (3.36)/(3.37) element-wise; returned as (k_q, k_omega) fields."""
    k_z = proportional_bound(gamma, w2)
    k_e = euler_rate_bound(gamma, w4, j, k_z)
    return AttitudeSynthesis(k_z, k_e, check_euler_attitude(gamma, w2, w4, j, k_z, k_e))


def synthesize_euler_path(gamma: float, w1, w2, w3, w4, j) -> PathSynthesis:
    """Smallest gains meeting Theorem 3.4's bounds (3.44)–(3.47), element-wise (NaN: weight not given)."""
    k_p = proportional_bound(gamma, w1)
    k_v = velocity_bound(gamma, w3, k_p)
    att = synthesize_euler_attitude(gamma, w2, w4, j)
    conds = check_euler_path(gamma, w1, w2, w3, w4, j, k_p, k_v, att.k_q, att.k_omega)
    return PathSynthesis(k_p, k_v, att.k_q, att.k_omega, conds)


def check_euler_attitude(gamma: float, w2, w4, j, k_zeta, k_eta) -> list[Condition]:
    """(3.36) V ≥ 0 and the K_ζ bound, (3.37) the K_η bound, three readings."""
    return _euler_attitude_conditions(gamma, w2, w4, j, k_zeta, k_eta, "(3.36)", "(3.36)", "(3.37)")


def _euler_attitude_conditions(gamma, w2, w4, j, k_zeta, k_eta, eq_v, eq_z, eq_e) -> list[Condition]:
    w2, w4, j, k_z, k_e = (np.asarray(x, dtype=float) for x in (w2, w4, j, k_zeta, k_eta))
    r = _ratio(gamma)
    c_z = k_z * k_e * (1.0 - 1.0 / gamma ** 2)
    # As printed, C_ζ is one scalar (V has C_ζ I): take the spectral norm of the diagonal.
    c_z_printed = float(np.max(c_z))
    return [
        Condition(eq_v, "C_ζ K_η ≥ J K_ζ², C_ζ scalar = ‖K_ζ K_η‖(1 − 1/γ²)", "printed",
                  _v3(c_z_printed * k_e.max()), _v3(j.max() * k_z.max() ** 2)),
        Condition(eq_v, "C_ζ K_η ≥ J K_ζ², C_ζ = K_ζ K_η (1 − 1/γ²)", "element-wise", c_z * k_e, j * k_z ** 2),
        Condition(eq_v, "2×2 block of V: C_ζ K_η ≥ J K_ζ² per axis", "re-derived", c_z * k_e, j * k_z ** 2),
        Condition(eq_z, "‖K_ζ‖² ≥ γ²‖W2‖/(γ²−1)", "printed", _v3(k_z.max() ** 2), _v3(r * w2.max())),
        Condition(eq_z, "K_ζ² ≥ γ² W2/(γ²−1)", "element-wise", k_z ** 2, r * w2),
        Condition(eq_e, "‖K_η‖² ≥ γ²(‖W4‖ + 2‖J‖‖K_ζ‖)/(γ²−1)", "printed",
                  _v3(k_e.max() ** 2), _v3(r * (w4.max() + 2.0 * j.max() * k_z.max()))),
        Condition(eq_e, "K_η² ≥ γ²(W4 + 2 J K_ζ)/(γ²−1)", "element-wise", k_e ** 2, r * (w4 + 2.0 * j * k_z)),
    ]


def check_euler_path(gamma: float, w1, w2, w3, w4, j, k_p, k_v, k_zeta, k_eta) -> list[Condition]:
    """Theorem 3.4: V ≥ 0 conditions and (3.44)–(3.47). Axes with NaN weights are skipped."""
    w1, w3, k_p, k_v = (_v3(x) for x in (w1, w3, k_p, k_v))
    w2, w4, j, k_z, k_e = (np.asarray(x, dtype=float) for x in (w2, w4, j, k_zeta, k_eta))
    r = _ratio(gamma)
    axes = tuple(i for i in range(3) if all(math.isfinite(a[i]) for a in (w1, w3, k_p, k_v)))
    c_p = k_p * k_v * (1.0 - 1.0 / gamma ** 2)
    c_z = k_z * k_e * (1.0 - 1.0 / gamma ** 2)
    # Third printed line: C_p C_ζ K_v K_η ≥ C_p J K_ζ² K_v − J K_ζ² K_p² + C_ζ K_p² K_η, index by index.
    lhs3 = c_p * c_z * k_v * k_e
    rhs3 = c_p * j * k_z ** 2 * k_v - j * k_z ** 2 * k_p ** 2 + c_z * k_p ** 2 * k_e

    def sn(a):
        return float(np.max(np.abs(a[list(axes)]))) if axes else math.nan

    out = [
        Condition("(3.44)", "C_p C_ζ ≥ 0", "element-wise", c_p * c_z, np.zeros(3), axes),
        Condition("(3.44)", "C_p K_v ≥ K_p²", "element-wise", c_p * k_v, k_p ** 2, axes),
        Condition("(3.44)", "C_p C_ζ K_v K_η ≥ C_p J K_ζ² K_v − J K_ζ² K_p² + C_ζ K_p² K_η", "element-wise",
                  lhs3, rhs3, axes),
        Condition("(3.44)", "‖K_p‖² ≥ γ²‖W1‖/(γ²−1)", "printed", _v3(sn(k_p) ** 2), _v3(r * sn(w1)), axes),
        Condition("(3.44)", "K_p² ≥ γ² W1/(γ²−1)", "element-wise", k_p ** 2, r * w1, axes),
        Condition("(3.46)", "‖K_v‖² ≥ γ²(‖W3‖ + 2‖K_p‖)/(γ²−1)", "printed",
                  _v3(sn(k_v) ** 2), _v3(r * (sn(w3) + 2.0 * sn(k_p))), axes),
        Condition("(3.46)", "K_v² ≥ γ²(W3 + 2 K_p)/(γ²−1)", "element-wise", k_v ** 2, r * (w3 + 2.0 * k_p), axes),
    ]
    return out + _euler_attitude_conditions(gamma, w2, w4, j, k_z, k_e, "(3.44)", "(3.45)", "(3.47)")


THESIS_QUOTED_EULER = {
    "attitude": dict(k_zeta=[10.0, 50.0, 50.0], k_eta=[0.1, 8.09, 8.4]),
    "path": dict(k_zeta=[10.0, 50.0, 50.0], k_eta=[0.1, 8.09, 8.4], k_pz=90.0, k_vz=50.0),
}


def euler_family_report(family: str, airframe=None) -> str:
    """Report for one hinf_euler.toml family: synthesised vs quoted vs flown, conditions, margins."""
    from onboard.control.hinf_euler import load_gains
    from onboard.model.airframe import load_airframe

    af = airframe or load_airframe()
    gains = load_gains(family)
    d = gains.design
    j = af.inertia_kg_m2
    g3 = lambda a: "(" + ", ".join(f"{x:g}" for x in a) + ")"
    f3 = lambda a: "(" + ", ".join(f"{x:.4g}" for x in a) + ")"
    lines = [f"== euler/{family}: {gains.source}",
             f"   eta = {gains.eta}; gamma = {d.gamma:g}, W2 = {g3(d.w2)}, W4 = {g3(d.w4)}"
             + ("" if d.w1z is None else f", W1z = {d.w1z:g}, W3z = {d.w3z:g}")]
    att = synthesize_euler_attitude(d.gamma, d.w2, d.w4, j)
    quoted = THESIS_QUOTED_EULER["attitude" if d.w1z is None else "path"]
    lines.append(f"   K_zeta   synthesised {f3(att.k_q)}  quoted {f3(quoted['k_zeta'])}  flown {f3(gains.k_zeta)}")
    lines.append(f"   K_eta    synthesised {f3(att.k_omega)}  quoted {f3(quoted['k_eta'])}  flown {f3(gains.k_eta)}"
                 f"  [with the quoted K_zeta: >= {f3(euler_rate_bound(d.gamma, d.w4, j, quoted['k_zeta']))}; "
                 f"printed (norms): >= {euler_rate_bound(d.gamma, d.w4, j, quoted['k_zeta'], 'printed')[0]:.4g}]")
    if d.w1z is not None:
        kpz = float(proportional_bound(d.gamma, d.w1z))
        kvz = float(velocity_bound(d.gamma, d.w3z, kpz))
        lines.append(f"   k_pz     synthesised {kpz:.4g}  quoted {quoted['k_pz']:g}  flown {gains.k_p[2]:g}")
        lines.append(f"   k_vz     synthesised {kvz:.4g} (with k_pz = {kpz:.4g}; "
                     f"{float(velocity_bound(d.gamma, d.w3z, quoted['k_pz'])):.4g} with the quoted k_pz)  "
                     f"quoted {quoted['k_vz']:g}  flown {gains.k_v[2]:g}")
        lines.append(f"   k_pxy, k_vxy flown {gains.k_p[0]:g}, {gains.k_v[0]:g}; k_iz flown {gains.k_iz:g}")
        conds = check_euler_path(d.gamma, [math.nan, math.nan, d.w1z], d.w2, [math.nan, math.nan, d.w3z], d.w4, j,
                                 [math.nan, math.nan, gains.k_p[2]], [math.nan, math.nan, gains.k_v[2]],
                                 gains.k_zeta, gains.k_eta)
        lines.append("   conditions for the flown gains (z axis for the translational ones):")
    else:
        conds = check_euler_attitude(d.gamma, d.w2, d.w4, j, gains.k_zeta, gains.k_eta)
        lines.append("   conditions for the flown gains:")
    lines += ["     " + c.describe() for c in conds]
    for lat in (0.010, 0.020):
        tau = lat + 0.01  # + half a 50 Hz sample (zero-order hold)
        parts = []
        for name, i in (("roll", 0), ("pitch", 1), ("yaw", 2)):
            # Small-angle design model (A.32): J_i ζ̈_i = τ_i, so the plant gain is 1/J_i (no ½ as for q̃).
            wc, pm, gm = loop_margins(gains.k_zeta[i], gains.k_eta[i], 1.0 / float(j[i]), delay_s=tau)
            nyq = " (beyond Nyquist: not realisable at 50 Hz)" if wc > math.pi * 50.0 else ""
            parts.append(f"{name} wc {wc:.1f} rad/s PM {pm:.0f} deg GM {gm:.1f} dB{nyq}")
        if gains.has_position_loop:
            wc, pm, gm = loop_margins(gains.k_p[2], gains.k_v[2], 1.0, k_i=gains.k_iz, delay_s=tau)
            parts.append(f"z wc {wc:.1f} rad/s PM {pm:.0f} deg GM {gm:.1f} dB")
        lines.append(f"   margins at 50 Hz, {1000 * lat:.0f} ms latency: " + "; ".join(parts))
    return "\n".join(lines)


def main() -> None:  # pragma: no cover - a report printer
    from onboard.control import hinf_euler, hinf_quat
    print("######## H-infinity, quaternion form (Theorems 3.2, 3.3; configs/gains/hinf_quat.toml)\n")
    for fam in hinf_quat.FAMILIES:
        print(family_report(fam))
        print()
    print("######## H-infinity, Euler-angle form ((3.36)/(3.37), Theorem 3.4; configs/gains/hinf_euler.toml)\n")
    for fam in hinf_euler.FAMILIES:
        print(euler_family_report(fam))
        print()


if __name__ == "__main__":  # pragma: no cover
    main()
