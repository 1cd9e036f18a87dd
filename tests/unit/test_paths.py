"""Reference paths (onboard/guidance/paths.py, docs/paths.md)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from onboard.control.types import Reference
from onboard.guidance.paths import (PATHS, Path, PathSingularityError, PathSingularityWarning, SpeedProfile,
                                    make_path)

W2 = math.pi / 20


def sample(path, t0, t1, dt=1e-3):
    ts = np.arange(t0, t1, dt)
    refs = [path.reference(t) for t in ts]
    P = np.array([r.position_m for r in refs])
    V = np.array([r.velocity_m_s for r in refs])
    A = np.array([r.acceleration_m_s2 for r in refs])
    J = np.array([r.jerk_m_s3 for r in refs])
    return ts, P, V, A, J


def fd_error(ts, X, dX, skip=()):
    """max |central difference of X − dX| away from the instants in skip."""
    dt = ts[1] - ts[0]
    num = (X[2:] - X[:-2]) / (2 * dt)
    mask = np.ones(len(ts) - 2, bool)
    for s in skip:
        mask &= np.abs(ts[1:-1] - s) > 3 * dt
    return np.abs(num - dX[1:-1])[mask].max()


def test_registry_and_protocol():
    assert set(PATHS) >= {"path1", "path2", "path2-printed", "attitude", "exp-hover", "exp-square",
                          "exp-circle", "exp-spiral"}
    for name in PATHS:
        p = make_path(name)
        assert isinstance(p, Path) and p.name == name and p.duration_s > 0
        assert p.initial_position_m.shape == (3,) and p.initial_quaternion.shape == (4,)
        assert isinstance(p.reference(0.5), Reference)
    with pytest.raises(KeyError, match="unknown path"):
        make_path("path3")


def test_thesis_initial_conditions():
    p1, p2 = make_path("path1"), make_path("path2")
    np.testing.assert_array_equal(p1.initial_position_m, [0, 0.5, 0])
    np.testing.assert_array_equal(p1.initial_quaternion, [-1, 0, 0, 0])
    np.testing.assert_array_equal(p2.initial_position_m, [0, 0, 0])
    np.testing.assert_array_equal(p2.initial_quaternion, [-1, 0, 0, 0])
    np.testing.assert_array_equal(make_path("path2-printed").initial_quaternion, [-1, 0, 0, 0])


def test_path1_values():
    p = make_path("path1")
    # t = 1: x = 0.5 sin(π/2) = 0.5, y = 0.5 cos(π/2) = 0, z = 1.1; v = (0, −0.5 π/2, 0.1)
    r = p.reference(1.0)
    np.testing.assert_allclose(r.position_m, [0.5, 0.0, 1.1], atol=1e-12)
    np.testing.assert_allclose(r.velocity_m_s, [0.0, -0.25 * math.pi, 0.1], atol=1e-12)
    np.testing.assert_allclose(r.acceleration_m_s2, [-0.125 * math.pi ** 2, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(p.reference(0.0).position_m, [0.0, 0.5, 1.0])
    assert r.yaw_rad == 0.0 and r.yaw_rate_rad_s == 0.0


def test_euler_paths_are_the_printed_formulas():
    """Section 3.5.2: path 1 x = 2 cos(tπ/80), y = 2 sin(tπ/80), ψ = π/6; path 2 x = 0.5 sin(0.5t),
    y = 0.5 cos(0.5t), ψ = 0; both z = 1 + 0.1 t, starting from the stated initial positions."""
    p1, p2 = make_path("euler-path1"), make_path("euler-path2")
    np.testing.assert_array_equal(p1.initial_position_m, [2.0, 0.0, 0.0])
    np.testing.assert_array_equal(p2.initial_position_m, [0.0, 0.5, 0.0])
    for t in (0.0, 3.7, 19.0, 40.0):
        r1, r2 = p1.reference(t), p2.reference(t)
        np.testing.assert_allclose(r1.position_m, [2 * math.cos(t * math.pi / 80), 2 * math.sin(t * math.pi / 80),
                                                   1 + 0.1 * t], atol=1e-12)
        np.testing.assert_allclose(r2.position_m, [0.5 * math.sin(0.5 * t), 0.5 * math.cos(0.5 * t), 1 + 0.1 * t],
                                   atol=1e-12)
        assert r1.yaw_rad == pytest.approx(math.pi / 6) and r2.yaw_rad == 0.0
        assert r1.yaw_rate_rad_s == 0.0 and r2.yaw_rate_rad_s == 0.0


def test_formation_paths_are_the_printed_formulas():
    """Section 4.4: leader path 1 x = 2 cos(tπ/80), y = 2 sin(tπ/80); path 2 x = sin(tπ/20),
    y = cos(tπ/20); both z = 1 + 0.1 t, q_L3d = 0, Q(0) = [−1, 0, 0, 0]."""
    p1, p2 = make_path("formation-path1"), make_path("formation-path2")
    np.testing.assert_array_equal(p1.initial_position_m, [2.0, 0.0, 0.0])
    np.testing.assert_array_equal(p2.initial_position_m, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(p2.initial_quaternion, [-1.0, 0.0, 0.0, 0.0])
    for t in (0.0, 3.7, 19.0, 40.0):
        np.testing.assert_allclose(p1.reference(t).position_m, [2 * math.cos(t * math.pi / 80),
                                                               2 * math.sin(t * math.pi / 80), 1 + 0.1 * t], atol=1e-12)
        np.testing.assert_allclose(p2.reference(t).position_m, [math.sin(t * math.pi / 20),
                                                               math.cos(t * math.pi / 20), 1 + 0.1 * t], atol=1e-12)
        assert p1.reference(t).yaw_rad == 0.0 and p2.reference(t).yaw_rad == 0.0


@pytest.mark.parametrize("name", ["path1", "path2", "euler-path1", "euler-path2", "formation-path1",
                                  "formation-path2", "exp-hover", "exp-square",
                                  "exp-circle", "exp-spiral", "attitude", "exp-formation-square",
                                  "exp-formation-helix", "exp-formation-eight"])
def test_derivatives_match_finite_differences(name):
    p = make_path(name)
    ts, P, V, A, J = sample(p, 0.0, p.duration_s)
    skip = (10.0,) if name == "path2" else ()        # path2: documented acceleration step at 10 s
    assert fd_error(ts, P, V, skip) < 1e-5
    assert fd_error(ts, V, A, skip) < 1e-4
    assert fd_error(ts, A, J, skip) < 5e-3            # O(dt²·snap) for the segment ramps


def test_path2_printed_is_as_printed():
    p = make_path("path2-printed")
    # t = 5: z = 3 − 2 cos(π/4) = 1.585786; t = 20: x = 2 sin π = 0, y = 0.1 tan π = 0, z = 5 − 2 cos π = 7
    np.testing.assert_allclose(p.reference(5.0).position_m, [0, 0, 3 - 2 * math.cos(math.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(p.reference(20.0).position_m, [0, 0, 7], atol=1e-12)
    # t = 25: y = 0.1 tan(5π/4) = 0.1, ẏ = 0.1 (π/20) sec²(5π/4) = 0.1 × 0.15708 × 2
    r = p.reference(25.0)
    assert r.position_m[1] == pytest.approx(0.1) and r.velocity_m_s[1] == pytest.approx(0.1 * W2 * 2)
    # the 2 m jumps in x and z at t = 10 s
    with pytest.warns(PathSingularityWarning):
        a, b = p.reference(10.0 - 1e-9).position_m, p.reference(10.0).position_m
    assert b[0] - a[0] == pytest.approx(2.0, abs=1e-6) and b[2] - a[2] == pytest.approx(2.0, abs=1e-6)
    assert p.flagged and p.singularities_s == (10.0, 30.0)
    ts, P, V, A, J = sample(make_path("path2-printed"), 12.0, 28.0)   # away from the singularities
    assert fd_error(ts, P, V) < 1e-5 and fd_error(ts, V, A) < 1e-4 and fd_error(ts, A, J) < 1e-3


def test_path2_printed_clips_with_a_warning_or_raises_near_the_singularities():
    p = make_path("path2-printed")
    with pytest.warns(PathSingularityWarning, match="singular"):
        r = p.reference(10.001)
    assert abs(r.position_m[1]) == pytest.approx(0.5) and r.velocity_m_s[1] == 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert p.reference(29.999).position_m[1] == pytest.approx(0.5)   # warned once per instance
        assert p.reference(20.0).position_m[1] == pytest.approx(0.0, abs=1e-12)
    strict = make_path("path2-printed", strict=True)
    with pytest.raises(PathSingularityError):
        strict.reference(10.0)
    strict.reference(20.0)
    for t in np.arange(10.0, 30.0, 0.01):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert abs(p.reference(t).position_m[1]) <= 0.5


def test_repaired_path2_continuity_shape_and_bounds():
    p = make_path("path2")
    ts, P, V, A, J = sample(p, 0.0, 30.0)
    assert np.abs(np.diff(P, axis=0)).max() < 1e-3        # continuous: no 2 m jump
    assert np.abs(np.diff(V, axis=0)).max() < 1e-4
    assert np.abs(np.diff(J, axis=0)).max() < 1e-4
    # The only acceleration step: v²/R = (π/10)²/2 = 2ω² ≈ 0.0493 m/s² in x at t = 10 s.
    step = np.abs(np.diff(A, axis=0))
    assert step[:, 1:].max() < 1e-4
    i = int(np.argmax(step[:, 0]))
    assert ts[i] == pytest.approx(10.0, abs=2e-3) and step[i, 0] == pytest.approx(2 * W2 ** 2, rel=1e-3)
    assert np.abs(P[:, 1]).max() == pytest.approx(0.1, abs=1e-6)   # bounded y, peak 0.1 m
    # Shape: z = 3 − 2 cos(πt/20) (1 → 3 → 5 → 3); x = 0 for t < 10, then the semicircle of
    # radius 2 about (x, z) = (−2, 3): (x + 2)² + (z − 3)² = 4.
    np.testing.assert_allclose(p.reference(20.0).position_m, [-2.0, 0.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(p.reference(30.0).position_m, [-4.0, 0.0, 3.0], atol=1e-12)
    arc = ts >= 10.0
    np.testing.assert_allclose((P[arc, 0] + 2) ** 2 + (P[arc, 2] - 3) ** 2, 4.0, atol=1e-9)
    # y rises through 0 at t = 20 s like the printed tan and peaks at ±0.1 m where
    # tan²φ = 1/5 (the maximum of sin φ cos⁵ φ): t = 20 ± atan(1/√5)/(π/20) = 20 ± 2.6772 s.
    assert p.reference(20.0).velocity_m_s[1] > 0
    assert p.reference(20.0 + 2.67723).position_m[1] == pytest.approx(0.1, abs=1e-7)
    assert p.reference(20.0 - 2.67723).position_m[1] == pytest.approx(-0.1, abs=1e-7)
    # Part 1 is the printed part 1.
    np.testing.assert_allclose(p.reference(5.0).position_m, make_path("path2-printed").reference(5.0).position_m)


@pytest.mark.parametrize("name,hover_z", [("exp-hover", 1.5), ("exp-square", 1.5), ("exp-circle", 1.5), ("exp-spiral", 0.5),
                                         ("exp-formation-square", 0.5), ("exp-formation-helix", 0.5),
                                         ("exp-formation-eight", 0.5)])
def test_experiment_trajectories_are_smooth_and_land_on_the_floor(name, hover_z):
    p = make_path(name)
    ts, P, V, A, J = sample(p, 0.0, p.duration_s + 1.0)
    # Continuity of position, velocity, acceleration and jerk (steps over 1 ms).
    for X, tol in ((P, 1e-3), (V, 1e-3), (A, 2e-3), (J, 2e-2)):
        assert np.abs(np.diff(X, axis=0)).max() < tol
    # Take-off from the floor at rest; landing ends on the floor at rest and stays there.
    np.testing.assert_allclose(P[0], [0, 0, 0])
    assert np.abs(V[0]).max() == 0 and np.abs(A[0]).max() == 0
    end = ts >= p.duration_s - 1.0
    assert np.abs(P[end, 2]).max() < 1e-12 and np.abs(V[end]).max() < 1e-12 and np.abs(A[end]).max() < 1e-12
    assert P[:, 2].min() >= -1e-12
    # Speeds and accelerations stay in the sensible range.
    assert np.linalg.norm(V, axis=1).max() <= 0.5 + 1e-9
    # tangential ≤ 0.5 m/s² plus, on the circle and spiral, centripetal v²/R ≤ 0.25 m/s²
    assert np.linalg.norm(A, axis=1).max() <= 0.6
    # It hovers at the stated altitude right after the take-off.
    i = next(k for k, s in enumerate(p.segments) if s.label == "hover")
    t_hover = p._starts[i] + 0.5 * p.segments[i].duration_s
    np.testing.assert_allclose(p.reference(t_hover).position_m, [0, 0, hover_z], atol=1e-12)


def test_exp_hover_hovers_60_s():
    p = make_path("exp-hover")
    [seg] = [s for s in p.segments if s.label == "hover"]
    assert seg.duration_s == 60.0


def test_exp_square_visits_the_corners_of_a_2m_square():
    p = make_path("exp-square")
    ts, P, *_ = sample(p, 0.0, p.duration_s, dt=0.01)
    for corner in ([1, 1, 1.5], [-1, 1, 1.5], [-1, -1, 1.5], [1, -1, 1.5]):
        assert np.linalg.norm(P - corner, axis=1).min() < 1e-9
    high = P[:, 2] > 1.5 - 1e-9
    assert np.abs(P[high, :2]).max() == pytest.approx(1.0)       # sides at x, y = ±1
    # The move before the square is 1 m along x.
    assert any(s.label == "1 m along x" and np.allclose(s.curve.p1 - s.curve.p0, [1, 0, 0]) for s in p.segments)


def test_exp_circle_is_a_2m_diameter_circle():
    p = make_path("exp-circle")
    [seg] = [s for s in p.segments if s.label == "circle"]
    i = p.segments.index(seg)
    ts = np.linspace(p._starts[i], p._starts[i] + seg.duration_s, 400)
    P = np.array([p.reference(t).position_m for t in ts])
    np.testing.assert_allclose(np.hypot(P[:, 0], P[:, 1]), 1.0, atol=1e-12)
    np.testing.assert_allclose(P[:, 2], 1.5)
    ang = np.unwrap(np.arctan2(P[:, 1], P[:, 0]))
    assert ang[-1] - ang[0] == pytest.approx(2 * math.pi)


def test_exp_spiral_rises_1_5m_on_a_2m_circle_then_moves_1m_to_the_origin():
    p = make_path("exp-spiral")
    [seg] = [s for s in p.segments if s.label == "spiral"]
    i = p.segments.index(seg)
    ts = np.linspace(p._starts[i], p._starts[i] + seg.duration_s, 800)
    P = np.array([p.reference(t).position_m for t in ts])
    np.testing.assert_allclose(np.hypot(P[:, 0], P[:, 1]), 1.0, atol=1e-12)
    assert P[0, 2] == pytest.approx(0.5) and P[-1, 2] == pytest.approx(2.0)
    [move] = [s for s in p.segments if s.label == "1 m towards the origin"]
    np.testing.assert_allclose(move.curve.p1, [0, 0, 2.0])
    assert move.curve.length == pytest.approx(1.0)
    np.testing.assert_allclose(p.reference(p.duration_s).position_m, [0, 0, 0], atol=1e-12)


def test_speed_profile():
    prof = SpeedProfile(2.0, 0.5, 0.5)
    assert prof(prof.duration_s)[0] == pytest.approx(2.0)
    assert prof(0.0) == (0.0, 0.0, 0.0, 0.0) and prof(prof.duration_s)[1:] == pytest.approx((0, 0, 0))
    ts = np.linspace(0, prof.duration_s, 4001)
    acc = np.array([prof(t)[2] for t in ts])
    assert np.abs(acc).max() == pytest.approx(0.5, rel=1e-3)
    short = SpeedProfile(0.1, 0.5, 0.5)          # too short to cruise: the speed is lowered
    assert short.speed < 0.5 and short(short.duration_s)[0] == pytest.approx(0.1)


def test_attitude_path_holds_the_requested_attitude():
    p = make_path("attitude")
    r = p.reference(3.0)
    np.testing.assert_array_equal(r.quaternion, [1, 0, 0, 0])
    np.testing.assert_array_equal(r.angular_velocity_rad_s, [0, 0, 0])
    assert abs(p.initial_quaternion[0]) < 0.99          # it starts away from the held attitude
    with pytest.raises(ValueError):
        make_path("attitude", hold_quaternion=(1, 1, 0, 0))


# --- the leader trajectories of the formation experiments (Section 4.8) ---------------------

def _segment(p, label):
    """(start, end) time of the first segment labelled `label`."""
    for seg, t0 in zip(p.segments, [0.0] + p.boundaries_s):
        if seg.label == label:
            return t0, t0 + seg.duration_s
    raise AssertionError(f"{p.name}: no segment {label!r}")


@pytest.mark.parametrize("name", ["exp-formation-square", "exp-formation-helix", "exp-formation-eight"])
def test_formation_experiments_take_off_to_half_a_metre_first_and_are_appended(name):
    names = list(PATHS)
    assert names.index(name) > names.index("formation-path2")        # appended: no older index moved
    assert names[:12] == ["path1", "path2", "path2-printed", "attitude", "exp-hover", "exp-square", "exp-circle",
                          "exp-spiral", "euler-path1", "euler-path2", "formation-path1", "formation-path2"]
    p = make_path(name)
    t0, t1 = _segment(p, "hover")
    for t in np.linspace(t0, t1, 7):
        np.testing.assert_allclose(p.reference(t).position_m, [0, 0, 0.5], atol=1e-12)
    assert p.reference(0.5).position_m[2] == 0.0


def test_exp_formation_square_climbs_to_1_5m_moves_1m_along_x_and_flies_the_2m_square():
    p = make_path("exp-formation-square")
    _, t1 = _segment(p, "climb to 1.5 m")
    np.testing.assert_allclose(p.reference(t1).position_m, [0, 0, 1.5], atol=1e-12)
    _, t1 = _segment(p, "1 m along x")
    np.testing.assert_allclose(p.reference(t1).position_m, [1, 0, 1.5], atol=1e-12)
    ts, P, *_ = sample(p, t1, _segment(p, "landing")[0], dt=0.01)
    assert P[:, 0].max() == pytest.approx(1.0) and P[:, 0].min() == pytest.approx(-1.0)
    assert P[:, 1].max() == pytest.approx(1.0) and P[:, 1].min() == pytest.approx(-1.0)
    np.testing.assert_allclose(P[:, 2], 1.5, atol=1e-12)
    on_side = np.isclose(np.abs(P[:, 0]), 1.0, atol=1e-9) | np.isclose(np.abs(P[:, 1]), 1.0, atol=1e-9)
    assert on_side.all()                                   # always on the square's outline


def test_exp_formation_helix_rises_1_5m_on_a_2m_circle_then_1m_to_the_origin():
    p = make_path("exp-formation-helix")
    t0, t1 = _segment(p, "helix")
    ts, P, *_ = sample(p, t0, t1, dt=0.01)
    np.testing.assert_allclose(np.hypot(P[:, 0], P[:, 1]), 1.0, atol=1e-9)     # 2 m diameter
    assert P[0, 2] == pytest.approx(0.5) and P[-1, 2] == pytest.approx(2.0)     # 1.5 m high
    assert np.all(np.diff(P[:, 2]) >= -1e-12)
    _, t2 = _segment(p, "1 m towards the origin")
    np.testing.assert_allclose(p.reference(t2).position_m, [0, 0, 2.0], atol=1e-12)
    assert np.linalg.norm(p.reference(t2).position_m - P[-1]) == pytest.approx(1.0)


def test_exp_formation_eight_is_two_1m_lobes_flown_in_opposite_senses():
    p = make_path("exp-formation-eight")
    for label, cx, sense in (("eight: +x lobe", 1.0, 1.0), ("eight: -x lobe", -1.0, -1.0)):
        t0, t1 = _segment(p, label)
        ts, P, V, *_ = sample(p, t0, t1, dt=0.01)
        np.testing.assert_allclose(np.hypot(P[:, 0] - cx, P[:, 1]), 1.0, atol=1e-9)
        np.testing.assert_allclose(P[:, 2], 0.5, atol=1e-12)
        np.testing.assert_allclose(P[0], [0, 0, 0.5], atol=1e-12)
        np.testing.assert_allclose(P[-1], [0, 0, 0.5], atol=1e-9)              # both lobes through the crossing
        lz = (P[:, 0] - cx) * V[:, 1] - P[:, 1] * V[:, 0]                      # angular momentum about the lobe centre
        assert np.all(sense * lz >= -1e-12) and (sense * lz).max() > 0.4         # +x counter-clockwise, −x clockwise
    ts, P, *_ = sample(p, 0.0, p.duration_s, dt=0.01)
    assert P[:, 0].min() == pytest.approx(-2.0, abs=1e-6) and P[:, 0].max() == pytest.approx(2.0, abs=1e-6)
