"""Formation geometry and the follower reference (onboard/guidance/formation.py, docs/formation.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.guidance.formation import (FormationGeometry, chain_and_star, follower_reference, heading_quaternion,
                                        predecessor_leader_reference, rotation_matrix, validate_assignment,
                                        yaw_and_rates)
from onboard.guidance.leader_state import LeaderState, propagate_quaternion
from onboard.model import quaternion as quat

P_L = np.array([1.0, 2.0, 3.0])
Q_YAW90 = np.array([math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)])
Q_YAW180 = np.array([0.0, 0.0, 0.0, 1.0])
Q_PITCH30 = np.array([math.cos(math.radians(15)), 0.0, math.sin(math.radians(15)), 0.0])   # nose down 30°


def leader(q=(1.0, 0.0, 0.0, 0.0), p=P_L, v=(0.0, 0.0, 0.0), a=None, w=(0.0, 0.0, 0.0), wd=None, j=None):
    return LeaderState(t_source_s=0.0, position_m=np.array(p, float), velocity_m_s=np.array(v, float),
                       acceleration_m_s2=None if a is None else np.array(a, float), quaternion=np.array(q, float),
                       angular_velocity_rad_s=np.array(w, float), source_id="leader",
                       jerk_m_s3=None if j is None else np.array(j, float),
                       angular_acceleration_rad_s2=None if wd is None else np.array(wd, float))


@pytest.mark.parametrize("frame", ["heading", "attitude"])
@pytest.mark.parametrize("q, expected", [
    ((1.0, 0.0, 0.0, 0.0), [-1.0, 2.0, 3.0]),    # yaw 0: forward is +x, behind is x − 2
    (Q_YAW90, [1.0, 0.0, 3.0]),                   # yaw 90°: forward is +y, behind is y − 2 (R^T would give y = 4, in front)
    (Q_YAW180, [3.0, 2.0, 3.0]),                  # yaw 180°: forward is −x, behind is x + 2
])
def test_behind_the_leader_turns_with_it(frame, q, expected):
    g = FormationGeometry(2.0, 0.0, 0.0, frame=frame)
    np.testing.assert_allclose(g.desired_position(P_L, np.array(q)), expected, atol=1e-12)


def test_printed_transpose_would_put_the_follower_in_front():
    g = FormationGeometry(2.0, 0.0, 0.0)
    r = rotation_matrix(Q_YAW90)
    printed = P_L - r.T @ g.offset_leader_m
    forward = r @ np.array([1.0, 0.0, 0.0])
    assert np.dot(printed - P_L, forward) == pytest.approx(2.0)          # the thesis' R^T: in front
    assert np.dot(g.desired_position(P_L, Q_YAW90) - P_L, forward) == pytest.approx(-2.0)


def test_incidence_and_bearing():
    # σ = −π/2, ρ = π/6, d = 2: d u = [0, −√3, 1] → p_Fd = p_L − d u = [1, 2 + √3, 2]: left of and below the leader
    g = FormationGeometry(2.0, math.pi / 6, -math.pi / 2)
    np.testing.assert_allclose(g.offset_leader_m, [0.0, -1.7320508075688772, 1.0], atol=1e-12)
    np.testing.assert_allclose(g.desired_position(P_L, np.array([1.0, 0, 0, 0])), [1.0, 3.7320508075688772, 2.0],
                               atol=1e-12)
    # yaw 90°, σ = +π/2, ρ = 0: body-left offset [0, 2, 0] is world −x; follower at x + 2 (the leader's right)
    g = FormationGeometry(2.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(g.desired_position(P_L, Q_YAW90), [3.0, 2.0, 3.0], atol=1e-12)
    # thesis 4.8 first test: d = 2, ρ = π/12, σ = −π/2, level leader at yaw 0, z = 1.5
    g = FormationGeometry(2.0, math.pi / 12, -math.pi / 2)
    np.testing.assert_allclose(g.desired_position([0.0, 0.0, 1.5], np.array([1.0, 0, 0, 0])),
                               [0.0, 1.9318516525781366, 0.9823619097949585], atol=1e-12)


def test_tilted_leader_attitude_vs_heading():
    # leader pitched 30° nose down: body x is world [cos30, 0, −sin30]
    att = FormationGeometry(2.0, 0.0, 0.0, frame="attitude")
    hdg = FormationGeometry(2.0, 0.0, 0.0, frame="heading")
    np.testing.assert_allclose(att.desired_position(P_L, Q_PITCH30), [1.0 - 1.7320508075688772, 2.0, 4.0], atol=1e-12)
    np.testing.assert_allclose(hdg.desired_position(P_L, Q_PITCH30), [-1.0, 2.0, 3.0], atol=1e-12)   # tilt ignored
    # yaw 90° then pitch 30°: heading frame still behind along −y, level
    q = quat.multiply(Q_YAW90, Q_PITCH30)
    np.testing.assert_allclose(hdg.desired_position(P_L, q), [1.0, 0.0, 3.0], atol=1e-12)


def test_bad_geometry_refused():
    with pytest.raises(ValueError, match="frame"):
        FormationGeometry(2.0, 0.0, 0.0, frame="body")
    with pytest.raises(ValueError, match="distance_m"):
        FormationGeometry(-1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        FormationGeometry(1.0, math.nan, 0.0)


# --- derivatives against finite differences -------------------------------------------------

def circling_leader(t, yaw_fn):
    """Leader on a rising circle (radius 1.5 m, 0.8 rad/s) with yaw ψ(t), level; analytic derivatives."""
    R, W = 1.5, 0.8
    c, s = math.cos(W * t), math.sin(W * t)
    psi, psid, psidd = yaw_fn(t)
    return leader(q=heading_quaternion(psi), p=[R * c, R * s, 1.0 + 0.1 * t], v=[-R * W * s, R * W * c, 0.1],
                  a=[-R * W * W * c, -R * W * W * s, 0.0], j=[R * W ** 3 * s, -R * W ** 3 * c, 0.0],
                  w=[0.0, 0.0, psid], wd=[0.0, 0.0, psidd])


def varying_yaw(t):
    return 0.5 * t + 0.3 * math.sin(1.3 * t), 0.5 + 0.39 * math.cos(1.3 * t), -0.507 * math.sin(1.3 * t)


def constant_rate_yaw(t):
    return 0.2 + 0.7 * t, 0.7, 0.0


def series(make, geometry, t0=0.0, t1=6.0, dt=1e-3):
    ts = np.arange(t0, t1, dt)
    refs = [follower_reference(make(t), geometry, t) for t in ts]
    return ts, {k: np.array([getattr(r, k) for r in refs])
                for k in ("position_m", "velocity_m_s", "acceleration_m_s2", "jerk_m_s3", "yaw_rad", "yaw_rate_rad_s")}


def fd_max_error(ts, x, dx):
    h = ts[1] - ts[0]
    return np.abs((x[2:] - x[:-2]) / (2 * h) - dx[1:-1]).max()


GEOM = dict(distance_m=2.0, incidence_rad=math.pi / 12, bearing_rad=-math.pi / 3)


@pytest.mark.parametrize("frame", ["heading", "attitude"])
def test_derivatives_circle_with_varying_yaw(frame):
    ts, s = series(lambda t: circling_leader(t, varying_yaw), FormationGeometry(**GEOM, frame=frame))
    assert fd_max_error(ts, s["position_m"], s["velocity_m_s"]) < 1e-5
    assert fd_max_error(ts, s["velocity_m_s"], s["acceleration_m_s2"]) < 1e-5
    assert fd_max_error(ts, np.unwrap(s["yaw_rad"]), s["yaw_rate_rad_s"]) < 1e-5
    # the follower is not simply the leader's path shifted: the offset swings with the yaw
    assert np.ptp(s["velocity_m_s"][:, 0] - np.array([circling_leader(t, varying_yaw).velocity_m_s[0] for t in ts])) > 1.0


def test_jerk_exact_for_constant_yaw_rate():
    ts, s = series(lambda t: circling_leader(t, constant_rate_yaw), FormationGeometry(**GEOM))
    assert fd_max_error(ts, s["acceleration_m_s2"], s["jerk_m_s3"]) < 1e-5


def tumbling_leader(t, w=np.array([0.2, -0.3, 0.5]), q0=None):
    """Leader hovering at P_L with constant body rates from a tilted start: q(t) = q0 ⊗ exp(½ωt), exact."""
    q0 = quat.from_euler(0.25, -0.15, 0.4) if q0 is None else q0
    return leader(q=propagate_quaternion(q0, w, t), w=w)


def test_attitude_frame_derivatives_tilted_and_rotating():
    ts, s = series(tumbling_leader, FormationGeometry(**GEOM, frame="attitude"), t1=4.0)
    assert fd_max_error(ts, s["position_m"], s["velocity_m_s"]) < 1e-5
    assert fd_max_error(ts, s["velocity_m_s"], s["acceleration_m_s2"]) < 1e-5
    assert fd_max_error(ts, s["acceleration_m_s2"], s["jerk_m_s3"]) < 1e-5


def test_heading_frame_derivatives_tilted_and_rotating():
    ts, s = series(tumbling_leader, FormationGeometry(**GEOM, frame="heading"), t1=4.0)
    assert fd_max_error(ts, s["position_m"], s["velocity_m_s"]) < 1e-5
    assert fd_max_error(ts, s["velocity_m_s"], s["acceleration_m_s2"]) < 1e-5
    # the heading frame's set-point stays at the fixed height offset −d sinρ, whatever the tilt
    np.testing.assert_allclose(s["position_m"][:, 2], 3.0 - 2.0 * math.sin(math.pi / 12), atol=1e-12)


# --- yaw following ----------------------------------------------------------------------------

def test_follower_takes_the_leaders_yaw():
    ref = follower_reference(leader(q=Q_YAW90, w=[0.0, 0.0, 0.4], a=[0.5, 0.0, 0.0]), FormationGeometry(2.0, 0, 0), 7.5)
    assert ref.t_s == 7.5
    assert ref.yaw_rad == pytest.approx(math.pi / 2)
    assert ref.yaw_rate_rad_s == pytest.approx(0.4)
    np.testing.assert_allclose(ref.quaternion, [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(ref.angular_velocity_rad_s, [0.0, 0.0, 0.4])
    # p = [1, 0, 3]; Ṙ d u = ψ̇ e_z × (R d u) = 0.4 e_z × [0, 2, 0] = [−0.8, 0, 0] → v_Fd = [0.8, 0, 0]
    np.testing.assert_allclose(ref.position_m, [1.0, 0.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(ref.velocity_m_s, [0.8, 0.0, 0.0], atol=1e-12)
    # R̈ d u = ψ̇² e_z × (e_z × [0, 2, 0]) = [0, −0.32, 0] → a_Fd = a_L + [0, 0.32, 0]
    np.testing.assert_allclose(ref.acceleration_m_s2, [0.5, 0.32, 0.0], atol=1e-12)


def test_yaw_rate_of_a_rolled_leader():
    # rolled 60°, body rate about body z only: ψ̇ = (sinφ ω_y + cosφ ω_z)/cosθ = 0.5 · 0.6
    q = quat.from_euler(math.pi / 3, 0.0, 0.3)
    yaw, rate, _ = yaw_and_rates(q, np.array([0.0, 0.0, 0.6]))
    assert yaw == pytest.approx(0.3)
    assert rate == pytest.approx(0.3)
    ref = follower_reference(leader(q=q, w=[0.0, 0.0, 0.6]), FormationGeometry(1.0, 0.0, 0.0), 0.0)
    np.testing.assert_allclose(ref.quaternion, heading_quaternion(0.3), atol=1e-12)   # level: no roll copied


# --- team shapes ------------------------------------------------------------------------------

def test_star_and_chain():
    assert chain_and_star(["f1", "f2", "f3"], "star") == {"f1": "leader", "f2": "leader", "f3": "leader"}
    assert chain_and_star(["f1", "f2", "f3"], "chain") == {"f1": "leader", "f2": "f1", "f3": "f2"}
    assert chain_and_star([2, 3], "chain", leader_id=1) == {2: 1, 3: 2}
    assert chain_and_star([], "chain") == {}
    assert chain_and_star(["a", "b", "c"], {"a": "leader", "b": "a", "c": "a"}) == {"a": "leader", "b": "a", "c": "a"}


def test_team_refusals():
    with pytest.raises(ValueError, match="duplicate follower ids: 'f1'"):
        chain_and_star(["f1", "f2", "f1"], "star")
    with pytest.raises(ValueError, match="leader 'leader' is listed"):
        chain_and_star(["f1", "leader"], "chain")
    with pytest.raises(ValueError, match="unknown team shape 'ring'"):
        chain_and_star(["f1"], "ring")
    with pytest.raises(ValueError, match="unknown id 'ghost'"):
        chain_and_star(["a", "b"], {"a": "leader", "b": "ghost"})
    with pytest.raises(ValueError, match=r"unknown id\(s\) \['z'\]"):
        chain_and_star(["a"], {"a": "leader", "z": "a"})
    with pytest.raises(ValueError, match="follow nobody"):
        chain_and_star(["a", "b"], {"a": "leader"})
    with pytest.raises(ValueError, match="cycle: 'b' -> 'c' -> 'b'"):
        chain_and_star(["a", "b", "c"], {"a": "leader", "b": "c", "c": "b"})
    with pytest.raises(ValueError, match="cycle: 'a' follows itself"):
        validate_assignment({"a": "a"})
    with pytest.raises(ValueError, match="cannot follow"):
        validate_assignment({"leader": "a", "a": "leader"})


@pytest.mark.parametrize("frame", ["heading", "attitude"])
def test_angular_acceleration_feeds_forward(frame):
    # level leader at rest starting to yaw, ω̇ = [0, 0, 1]: R̈ d u = S(ω̇) [2, 0, 0] = [0, 2, 0] → a_Fd = [0, −2, 0]
    ref = follower_reference(leader(wd=[0.0, 0.0, 1.0]), FormationGeometry(2.0, 0.0, 0.0, frame=frame), 0.0)
    np.testing.assert_allclose(ref.acceleration_m_s2, [0.0, -2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ref.velocity_m_s, [0.0, 0.0, 0.0], atol=1e-12)
    assert yaw_and_rates(np.array([1.0, 0, 0, 0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))[2] == pytest.approx(1.0)


# -- predecessor–leader following (docs/formation.md §4.1) -----------------------------------------

def _fields(ref):
    return [ref.position_m, ref.velocity_m_s, ref.acceleration_m_s2, ref.jerk_m_s3, [ref.yaw_rad, ref.yaw_rate_rad_s],
            ref.quaternion, ref.angular_velocity_rad_s]


@pytest.mark.parametrize("frame", ["heading", "attitude"])
def test_with_the_head_as_predecessor_it_is_exactly_the_star_formula(frame):
    q = quat.from_euler(0.1, -0.2, 0.7)
    lead = leader(q=q, v=(0.5, -0.2, 0.1), a=(0.3, 0.1, -0.2), w=(0.1, -0.3, 0.4), wd=(0.2, 0.0, -0.1), j=(1, 2, 3))
    g = FormationGeometry(2.0, math.radians(10), math.radians(-60), frame)
    star = follower_reference(lead, g, 1.0)
    plf = predecessor_leader_reference(lead, lead, g, 1.0)
    for a, b in zip(_fields(star), _fields(plf)):
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_a_chain_follower_keeps_its_spacing_from_the_predecessor_and_moves_with_the_head():
    # head at the origin, yaw 0, turning at ψ̇ = 0.5 rad/s, flying 1 m/s along x; predecessor at
    # (1.5, 0.1, 0) with a wild velocity and acceleration that must not reach the feed-forward
    head = leader(p=(0, 0, 0), v=(1.0, 0, 0), a=(0, 0, 0), w=(0, 0, 0.5))
    pred = leader(p=(1.5, 0.1, 0.0), v=(9.0, -9.0, 9.0), a=(5.0, 5.0, 5.0), w=(0, 0, -3.0))
    g = FormationGeometry(1.5, 0.0, math.pi)           # σ = 180°: 1.5 m ahead of the one followed
    ref = predecessor_leader_reference(pred, head, g, 2.0)
    np.testing.assert_allclose(ref.position_m, [3.0, 0.1, 0.0], atol=1e-12)     # p_P + 1.5 e_x
    # rigid motion about the head, r = p_Fd − p_H = (3.0, 0.1, 0): v = v_H + ω × r, a = ω × (ω × r)
    np.testing.assert_allclose(ref.velocity_m_s, [1.0 - 0.5 * 0.1, 0.5 * 3.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ref.acceleration_m_s2, [-0.25 * 3.0, -0.25 * 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(ref.jerk_m_s3, [0.125 * 0.1, -0.125 * 3.0, 0.0], atol=1e-12)   # ω × (ω × (ω × r))
    assert ref.yaw_rad == pytest.approx(0.0) and ref.yaw_rate_rad_s == pytest.approx(0.5)
    # the offset turns with the head's heading, not the predecessor's
    head90 = leader(q=Q_YAW90, p=(0, 0, 0))
    pred_other_yaw = leader(q=Q_YAW180, p=(0.0, 1.5, 0.0))
    ref = predecessor_leader_reference(pred_other_yaw, head90, g, 0.0)
    np.testing.assert_allclose(ref.position_m, [0.0, 3.0, 0.0], atol=1e-12)
    assert ref.yaw_rad == pytest.approx(math.pi / 2)


def _tracked_team(states):
    from onboard.guidance.follower import Team
    team = Team(9)
    for vid, (p, v, w) in states.items():
        st = leader(p=p, v=v, w=w)
        st.source_id = vid
        team.receive(st, 0.0)
    return team


def test_follower_guidance_uses_the_head_when_heard_and_falls_back_to_the_predecessor():
    from onboard.guidance.follower import FollowerGuidance
    g = FormationGeometry(1.5, 0.0, math.pi)
    team = _tracked_team({1: ((0, 0, 0), (1.0, 0, 0), (0, 0, 0.5)), 2: ((1.5, 0.1, 0), (2.0, 0, 0), (0, 0, 0))})
    plf = FollowerGuidance(team, 2, g, head_id=1)
    ref = plf.reference(0.0)
    assert plf.head_used
    np.testing.assert_allclose(ref.velocity_m_s, [0.95, 1.5, 0.0], atol=1e-9)      # the head's motion
    np.testing.assert_allclose(ref.position_m, [3.0, 0.1, 0.0], atol=1e-9)
    star = FollowerGuidance(team, 2, g)                                            # head_id None: as before
    assert star.head_id == 2
    np.testing.assert_allclose(star.reference(0.0).velocity_m_s, [2.0, 0, 0], atol=1e-9)
    assert not star.head_used
    assert FollowerGuidance(team, 2, g, head_id=0).head_id == 2                   # TDM_FOL_HEAD 0
    # the head not heard: the predecessor alone
    team2 = _tracked_team({2: ((1.5, 0.1, 0), (2.0, 0, 0), (0, 0, 0))})
    lone = FollowerGuidance(team2, 2, g, head_id=1)
    np.testing.assert_allclose(lone.reference(0.0).velocity_m_s, [2.0, 0, 0], atol=1e-9)
    assert not lone.head_used
    # the head silent past its timeout: back to the predecessor; the predecessor silent: None
    team.tracker(2).receive(dataclasses_replace(team.tracker(2).newest, t_source_s=2.0), 2.0)
    assert plf.reference(2.0) is not None and not plf.head_used
    assert plf.reference(4.0) is None


def dataclasses_replace(obj, **kw):
    import dataclasses
    return dataclasses.replace(obj, **kw)
