"""Gain synthesis of Theorems 3.2/3.3 (docs/control.md §4, docs/errata.md E5).

Expected numbers are worked out by hand here: γ = 1.05 → γ² = 1.1025,
γ²/(γ² − 1) = 1.1025/0.1025 = 10.756098.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.control.hinf_synthesis import (check_attitude, check_path, family_report, loop_margins,
                                            min_gamma_translational, proportional_bound, rate_bound,
                                            synthesize_attitude, synthesize_path, velocity_bound)

G = 1.05
R = 1.1025 / 0.1025                  # 10.756098
W2 = [0.0235, 0.0235, 0.0009]
W4 = [0.0043, 0.0043, 0.00156]
J = [4.4e-3, 4.4e-3, 8.8e-3]
KQ_QUOTED = [0.5, 0.5, 0.095]
KW_QUOTED = [0.07, 0.07, 0.025]


def test_k_pz_and_k_vz_path1():
    # (3.21): k_pz = sqrt(10.756098 × 1150) = sqrt(12369.51) = 111.218
    # (3.23): k_vz = sqrt(10.756098 × (10 + 2 × 111.218)) = sqrt(2500.10) = 50.001
    k_pz = float(proportional_bound(G, 1150.0))
    assert k_pz == pytest.approx(111.218, abs=1e-3)
    assert float(velocity_bound(G, 10.0, k_pz)) == pytest.approx(50.001, abs=1e-3)
    # with the quoted (rounded-up) k_pz = 112: sqrt(10.756098 × 234) = 50.169 > 50
    assert float(velocity_bound(G, 10.0, 112.0)) == pytest.approx(50.169, abs=1e-3)


def test_k_pz_and_k_vz_path2():
    # k_pz = sqrt(10.756098 × 1025) = sqrt(11025.0) = 105.000; k_vz = sqrt(10.756098 × 235) = 50.276
    k_pz = float(proportional_bound(G, 1025.0))
    assert k_pz == pytest.approx(105.000, abs=1e-3)
    assert float(velocity_bound(G, 25.0, k_pz)) == pytest.approx(50.276, abs=1e-3)


def test_attitude_synthesis():
    # (3.22) element-wise: K_q = sqrt(10.756098 × (0.0235, 0.0235, 0.0009)) = (0.502761, 0.502761, 0.098389)
    # (3.24) element-wise with that K_q:
    #   x: 10.756098 × (0.0043 − √3 × 4.4e-3 × 0.502761) = 10.756098 × 0.00046850 = 0.0050392 → 0.070987
    #   z: 10.756098 × (0.00156 − √3 × 8.8e-3 × 0.098389) = 10.756098 × 0.00006035 = 0.00064913 → 0.025478
    syn = synthesize_attitude(G, W2, W4, J)
    np.testing.assert_allclose(syn.k_q, [0.502761, 0.502761, 0.098389], atol=2e-6)
    np.testing.assert_allclose(syn.k_omega, [0.070987, 0.070987, 0.025478], atol=2e-5)
    # K_ω rounds to the quoted (0.07, 0.07, 0.025) and K_q,xy to 0.5, but K_qz = 0.0984 is
    # not the quoted 0.095: the thesis rounded K_qz down after using 0.0984 in (3.24).
    np.testing.assert_allclose(syn.k_omega, KW_QUOTED, atol=1e-3)
    assert abs(syn.k_q[2] - 0.095) > 0.003


def test_printed_k_omega_bound_is_vacuous():
    # ‖W4‖ − √3 ‖J‖ ‖K_q‖ = 0.0043 − 1.7320508 × 8.8e-3 × 0.5 = 0.0043 − 0.0076210 < 0
    assert np.all(rate_bound(G, W4, J, KQ_QUOTED, "printed") == 0.0)


def test_quoted_k_omega_z_needs_the_synthesised_k_qz():
    # With the quoted K_qz = 0.095: 10.756098 × (0.00156 − √3 × 8.8e-3 × 0.095) = 10.756098 × 0.00011203
    # = 0.0012050 → K_ωz ≥ 0.034713, so the quoted 0.025 falls 28 % short.
    b = rate_bound(G, W4, J, KQ_QUOTED, "element-wise")
    assert b[2] == pytest.approx(0.034713, abs=2e-5)
    # x with K_qx = 0.5: 10.756098 × (0.0043 − √3 × 4.4e-3 × 0.5) = 10.756098 × 0.00048946 → 0.072557
    assert b[0] == pytest.approx(0.072557, abs=2e-5)


def test_re_derived_k_omega_bound():
    # Signs of the error kinematics fixed: K_ω² ≥ γ²(W4 + J K_q)/(γ² − 1)
    # x: 10.756098 × (0.0043 + 0.0022) = 0.069915 → 0.264415; z: 10.756098 × (0.00156 + 0.000836) = 0.025772 → 0.160536
    np.testing.assert_allclose(rate_bound(G, W4, J, KQ_QUOTED, "re-derived"), [0.264415, 0.264415, 0.160536], atol=2e-6)


def _by(conds, eq, reading, text_start):
    [c] = [c for c in conds if c.equation == eq and c.reading == reading and c.text.startswith(text_start)]
    return c


def test_condition_report_for_the_quoted_attitude_gains():
    conds = check_attitude(G, W2, W4, J, KQ_QUOTED, KW_QUOTED)
    # C_q as printed: 0.5 × 0.07 × (1/1.1025 − 1) = −0.0032540 < 0: the sign slip.
    c = _by(conds, "(3.13)", "printed", "C_q = ")
    assert not c.holds and c.lhs[0] == pytest.approx(-0.0032540, abs=1e-7)
    # K_q: 0.25 vs 10.756098 × 0.0235 = 0.252768 → fails by 1.1 % in every reading.
    c = _by(conds, "(3.13)", "element-wise", "K_q²")
    assert not c.holds and c.margin[0] == pytest.approx(0.25 / 0.252768 - 1, abs=1e-5)
    assert _by(conds, "(3.14)", "printed", "‖K_w‖²").holds                       # vacuous
    assert not _by(conds, "(3.14)", "element-wise", "K_w²").holds
    # V ≥ 0 with C_q sign-corrected: C_q K_ω = 0.0032540 × 0.07 = 2.2778e-4 < J K_q² = 1.1e-3.
    c = _by(conds, "(3.13)", "element-wise", "C_q K_w")
    assert not c.holds and c.lhs[0] == pytest.approx(2.2778e-4, rel=1e-4) and c.rhs[0] == pytest.approx(1.1e-3)


def test_synthesised_gains_satisfy_their_own_bounds():
    syn = synthesize_path(G, [np.nan, np.nan, 1150.0], W2, [np.nan, np.nan, 10.0], W4, J)
    assert np.isnan(syn.k_p[0]) and syn.k_p[2] == pytest.approx(111.218, abs=1e-3)
    for c in syn.conditions:
        if c.reading == "element-wise" and c.equation in ("(3.21)", "(3.22)", "(3.23)", "(3.24)") and "≥ γ²" in c.text:
            assert np.all(c.lhs[list(c.axes)] >= c.rhs[list(c.axes)] * (1 - 1e-12)), c.describe()


def test_path_conditions_quoted_k_vz_marginally_fails():
    conds = check_path(G, [np.nan, np.nan, 1150.0], W2, [np.nan, np.nan, 10.0], W4, J,
                       [np.nan, np.nan, 112.0], [np.nan, np.nan, 50.0], KQ_QUOTED, KW_QUOTED)
    c = _by(conds, "(3.23)", "element-wise", "K_v²")
    # 2500 vs 10.756098 × (10 + 224) = 2516.93 → fails by 0.67 %
    assert c.axes == (2,) and not c.holds and c.rhs[2] == pytest.approx(2516.93, abs=0.01)
    assert _by(conds, "(3.21)", "element-wise", "K_p²").holds       # 12544 ≥ 12369.5
    # C_p K_v ≥ K_p² (V ≥ 0): 112 × 50 × (1 − 1/1.1025) × 50 = 26031.7 ≥ 12544
    c = _by(conds, "(3.21)", "element-wise", "C_p K_v")
    assert c.holds and c.lhs[2] == pytest.approx(26031.7, abs=0.1)


def test_min_gamma_for_the_flown_translational_gains():
    # r = k_v²/(2 k_p); γ_min = sqrt(r/(r − 1)). x/y (4, 4): r = 2 → √2. z (30, 11): r = 121/60 → 1.40830.
    assert min_gamma_translational(4.0, 4.0) == pytest.approx(math.sqrt(2))
    assert min_gamma_translational(30.0, 11.0) == pytest.approx(math.sqrt((121 / 60) / (121 / 60 - 1)))
    assert min_gamma_translational(4.0, 2.0) == math.inf


def test_loop_margins_known_case_and_the_thesis_z_loop():
    # k_p = 0, no rotor lag, no delay: L = k_v/s → crossover k_v, PM 90°, GM infinite.
    wc, pm, gm = loop_margins(0.0, 5.0, 1.0, motor_bandwidth_1_s=1e9, delay_s=0.0)
    assert wc == pytest.approx(5.0, rel=2e-3) and pm == pytest.approx(90.0, abs=0.5) and gm == math.inf
    # Pure delay on the same loop: PM = 90° − ωc τ = 90° − 5 × 0.1 rad = 61.35°.
    wc, pm, gm = loop_margins(0.0, 5.0, 1.0, motor_bandwidth_1_s=1e9, delay_s=0.1)
    assert pm == pytest.approx(90.0 - math.degrees(0.5), abs=0.5)
    # Thesis z gains, K_m = 20, 20 ms latency + half a 50 Hz sample: unstable.
    _, pm, gm = loop_margins(112.0, 50.0, 1.0, motor_bandwidth_1_s=20.0, delay_s=0.03)
    assert pm < 0 and gm < 0
    # Flown z gains with the integral term: ≥ 30° and ≥ 6 dB.
    _, pm, gm = loop_margins(30.0, 11.0, 1.0, k_i=20.0, motor_bandwidth_1_s=20.0, delay_s=0.03)
    assert pm >= 30 and gm >= 6


def test_family_report_runs_for_every_family():
    for fam in ("attitude", "path1", "path2", "experiments", "path1-thesis", "path2-thesis"):
        text = family_report(fam)
        assert "synthesised" in text and "FAILS" in text and "margins" in text


def test_gamma_must_exceed_one():
    with pytest.raises(ValueError):
        proportional_bound(1.0, 1.0)


def test_report_covers_quaternion_and_euler_families(capsys):
    """`python -m onboard.control.hinf_synthesis` prints every H∞ family of both gain files."""
    from onboard.control import hinf_euler, hinf_quat
    from onboard.control.hinf_synthesis import main
    main()
    out = capsys.readouterr().out
    for fam in hinf_quat.FAMILIES:
        assert f"== {fam}:" in out
    for fam in hinf_euler.FAMILIES:
        assert f"== euler/{fam}:" in out
