"""Leader-state tracking and the separation guard (onboard/guidance/leader_state.py, docs/formation.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.guidance.leader_state import LeaderState, LeaderTracker, SeparationGuard

S = math.sqrt(0.5)


def sample(t, p=(1.0, 2.0, 3.0), v=(0.0, 0.0, 0.0), a=None, q=(1.0, 0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)):
    return LeaderState(t_source_s=t, position_m=np.array(p, float), velocity_m_s=np.array(v, float),
                       acceleration_m_s2=None if a is None else np.array(a, float), quaternion=np.array(q, float),
                       angular_velocity_rad_s=np.array(w, float), source_id="leader")


def test_empty_tracker():
    tr = LeaderTracker()
    assert tr.estimate(5.0) is None
    assert tr.age_s(5.0) == math.inf
    assert tr.timed_out(5.0)            # nothing to follow: hold
    assert tr.timeouts == 0             # but never was fresh, so no transition


def test_accept_and_age():
    tr = LeaderTracker()
    assert tr.receive(sample(10.0), 10.05)
    assert tr.accepted == 1
    assert tr.age_s(10.3) == pytest.approx(0.3)
    assert not tr.timed_out(10.3)


def test_stale_rejected_on_arrival():
    tr = LeaderTracker(max_age_s=0.5)
    assert not tr.receive(sample(10.0), 10.6)
    assert tr.rejected_stale == 1 and tr.accepted == 0
    assert tr.receive(sample(10.0), 10.5)             # exactly max_age old: still acceptable
    assert tr.accepted == 1


def test_clock_offset_maps_source_to_receiver_time():
    tr = LeaderTracker(max_age_s=0.5, clock_offset_s=2.0)   # receiver = source + 2 s
    assert tr.receive(sample(8.0), 10.1)                    # 0.1 s old, not 2.1 s
    assert tr.age_s(10.4) == pytest.approx(0.4)
    assert not LeaderTracker(max_age_s=0.5).receive(sample(8.0), 10.1)


def test_out_of_order_rejected():
    tr = LeaderTracker()
    assert tr.receive(sample(10.0, p=(1, 0, 0)), 10.01)
    assert not tr.receive(sample(9.9, p=(9, 9, 9)), 10.02)
    assert not tr.receive(sample(10.0, p=(9, 9, 9)), 10.03)     # equal stamp: a duplicate
    assert tr.rejected_out_of_order == 2
    np.testing.assert_array_equal(tr.newest.position_m, [1, 0, 0])


@pytest.mark.parametrize("bad", [
    sample(1.0, p=(math.nan, 0, 0)),
    sample(1.0, v=(0, math.inf, 0)),
    sample(1.0, a=(0, 0, math.nan)),
    sample(1.0, q=(1.0, 0.0, 0.0, 0.1)),      # ‖q‖ = 1.005
    sample(1.0, q=(0.0, 0.0, 0.0, 0.0)),
    sample(1.0, w=(0.0, math.nan, 0.0)),
    sample(math.nan),
    LeaderState(1.0, np.zeros(2), np.zeros(3)),   # wrong shape
])
def test_invalid_rejected(bad):
    tr = LeaderTracker()
    assert not tr.receive(bad, 1.0)
    assert tr.rejected_invalid == 1 and tr.accepted == 0 and tr.estimate(1.0) is None


def test_slightly_non_unit_quaternion_is_normalised():
    tr = LeaderTracker()
    assert tr.receive(sample(0.0, q=(1.0000001, 0.0, 0.0, 0.0)), 0.0)
    assert np.linalg.norm(tr.newest.quaternion) == pytest.approx(1.0, abs=1e-15)


def test_extrapolation_with_clamped_acceleration():
    tr = LeaderTracker(max_accel_m_s2=5.0, timeout_s=1.0)
    tr.receive(sample(0.0, p=(1, 2, 3), v=(1, 0, 0), a=(6, 8, 0)), 0.0)   # ‖a‖ = 10 → [3, 4, 0]
    e = tr.estimate(0.2)
    # p + vΔt + ½aΔt² = [1 + 0.2 + 0.06, 2 + 0.08, 3]; v + aΔt = [1.6, 0.8, 0]
    np.testing.assert_allclose(e.position_m, [1.26, 2.08, 3.0], atol=1e-12)
    np.testing.assert_allclose(e.velocity_m_s, [1.6, 0.8, 0.0], atol=1e-12)
    np.testing.assert_allclose(e.acceleration_m_s2, [3.0, 4.0, 0.0], atol=1e-12)
    assert e.t_source_s == pytest.approx(0.2) and e.source_id == "leader"
    # Δt clamped to the timeout: at t = 3 s the estimate is the one at 1 s
    e = tr.estimate(3.0)
    np.testing.assert_allclose(e.position_m, [1 + 1 + 1.5, 2 + 2, 3], atol=1e-12)
    np.testing.assert_allclose(e.velocity_m_s, [4.0, 4.0, 0.0], atol=1e-12)
    # a query before the sample's time uses the sample as is
    np.testing.assert_allclose(tr.estimate(-0.1).position_m, [1, 2, 3])


def test_acceleration_estimated_from_velocities():
    tr = LeaderTracker(max_accel_m_s2=5.0)
    tr.receive(sample(0.0, p=(0, 0, 0), v=(0, 0, 0)), 0.0)
    np.testing.assert_allclose(tr.estimate(0.1).position_m, [0, 0, 0])   # one sample: a = 0
    tr.receive(sample(0.1, p=(0.01, 0, 0), v=(0.2, 0, 0)), 0.1)           # a = 0.2/0.1 = 2 m/s²
    e = tr.estimate(0.6)                                                 # Δt = 0.5
    np.testing.assert_allclose(e.acceleration_m_s2, [2.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(e.position_m, [0.01 + 0.1 + 0.25, 0, 0], atol=1e-12)
    np.testing.assert_allclose(e.velocity_m_s, [1.2, 0, 0], atol=1e-12)
    tr.receive(sample(0.2, p=(0.03, 0, 0), v=(1.2, 0, 0)), 0.2)           # 10 m/s² → clamped to 5
    np.testing.assert_allclose(tr.estimate(0.2).acceleration_m_s2, [5.0, 0.0, 0.0], atol=1e-12)


def test_attitude_propagated_or_held():
    tr = LeaderTracker(timeout_s=2.0)
    tr.receive(sample(0.0, w=(0.0, 0.0, math.pi / 2)), 0.0)
    np.testing.assert_allclose(tr.estimate(1.0).quaternion, [S, 0, 0, S], atol=1e-12)    # 90° of yaw in 1 s
    np.testing.assert_allclose(tr.estimate(1.0).angular_velocity_rad_s, [0, 0, math.pi / 2])
    held = LeaderTracker(timeout_s=2.0, propagate_attitude=False)
    held.receive(sample(0.0, w=(0.0, 0.0, math.pi / 2)), 0.0)
    np.testing.assert_allclose(held.estimate(1.0).quaternion, [1, 0, 0, 0])


def test_timeout_exactly_and_rejoin():
    tr = LeaderTracker(timeout_s=1.0)
    tr.receive(sample(0.0), 0.0)
    eps = 1e-9
    assert not tr.timed_out(1.0 - eps)
    assert not tr.timed_out(1.0)            # strictly after the timeout, never at it
    assert tr.timeouts == 0
    assert tr.timed_out(1.0 + eps)
    assert tr.timed_out(1.2)
    assert tr.timeouts == 1                 # one transition, however often asked
    assert tr.receive(sample(1.5), 1.5)     # the leader is back: rejoin
    assert not tr.timed_out(1.5) and tr.rejoins == 1
    assert tr.timed_out(2.5 + eps)
    assert tr.timeouts == 2


def test_gap_seen_only_by_receive_counts_as_timeout():
    tr = LeaderTracker(timeout_s=1.0)
    tr.receive(sample(0.0), 0.0)
    tr.receive(sample(3.0), 3.0)
    assert tr.timeouts == 1 and tr.rejoins == 1 and not tr.timed_out(3.0)


def test_bad_tracker_parameters():
    with pytest.raises(ValueError, match="timeout_s"):
        LeaderTracker(timeout_s=0.0)
    with pytest.raises(ValueError, match="clock_offset_s"):
        LeaderTracker(clock_offset_s=math.nan)


# --- separation guard -----------------------------------------------------------------------

def dist(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)))


def test_safe_setpoint_unchanged():
    g = SeparationGuard(0.8)
    s, limited = g.apply([5, 0, 1], [2.0, 0.0, 0.0], {"leader": np.zeros(3)})
    np.testing.assert_array_equal(s, [2.0, 0.0, 0.0])
    assert not limited


def test_pushed_radially_out():
    g = SeparationGuard(0.8)
    s, limited = g.apply([5, 0, 0], [0.4, 0.0, 0.0], {"leader": np.zeros(3)})
    np.testing.assert_allclose(s, [0.8, 0.0, 0.0], atol=1e-8)
    assert limited and dist(s, [0, 0, 0]) >= 0.8


def test_commanded_onto_the_leader():
    g = SeparationGuard(0.8)
    leader = np.array([0.0, 0.0, 1.0])
    s, limited = g.apply([3.0, 0.0, 1.0], leader.copy(), {"leader": leader})
    # stops short, on its own side of the leader
    np.testing.assert_allclose(s, [0.8, 0.0, 1.0], atol=1e-8)
    assert limited and dist(s, leader) >= 0.8
    # own vehicle, set-point and leader all coincide: straight up
    s, _ = g.apply(leader, leader, {"leader": leader})
    np.testing.assert_allclose(s, [0.0, 0.0, 1.8], atol=1e-8)


def test_several_vehicles():
    g = SeparationGuard(0.8)
    others = {"a": np.zeros(3), "b": np.array([5.0, 0.0, 0.0]), "c": np.array([0.0, 5.0, 0.0])}
    s, limited = g.apply([2, 2, 0], [4.6, 0.0, 0.0], others)      # only b's sphere is violated
    np.testing.assert_allclose(s, [4.2, 0.0, 0.0], atol=1e-8)
    # overlapping spheres: a set-point between two close vehicles ends clear of both
    others = {"a": np.zeros(3), "b": np.array([1.0, 0.0, 0.0])}
    for sp in ([0.5, 0.1, 0.0], [0.5, 0.0, 0.0], [0.2, -0.3, 0.1]):
        s, limited = g.apply([0.5, 3.0, 0.0], sp, others)
        assert limited and min(dist(s, o) for o in others.values()) >= 0.8
    # wedged in a tight cluster: still clear of every vehicle
    ring = {i: np.array([0.5 * math.cos(k), 0.5 * math.sin(k), 0.0]) for i, k in enumerate(np.linspace(0, 2 * math.pi, 7))}
    s, limited = g.apply([0, 0, 0], [0.0, 0.0, 0.0], ring)
    assert limited and min(dist(s, o) for o in ring.values()) >= 0.8


def test_min_distance():
    assert SeparationGuard.min_distance({"a": [0, 0, 0], "b": [3, 4, 0], "c": [0, 0, 1]}) == pytest.approx(1.0)
    assert SeparationGuard.min_distance({"a": [0, 0, 0]}) == math.inf
    with pytest.raises(ValueError, match="min_separation_m"):
        SeparationGuard(0.0)
