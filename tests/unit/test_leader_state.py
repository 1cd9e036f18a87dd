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
    tr = LeaderTracker(max_accel_m_s2=5.0, accel_filter_tau_s=0.0)     # τ = 0: the raw difference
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


def test_receive_keeps_every_field_of_the_sample():
    # receive copies a sample field by field (dataclasses.replace written out): a field added to
    # LeaderState must be carried too
    import dataclasses
    extra = dict(source_id=7, jerk_m_s3=np.array([0.1, 0.2, 0.3]), angular_acceleration_rad_s2=np.array([1.0, 2.0, 3.0]))
    s = dataclasses.replace(sample(1.0, a=(0.5, 0.0, 0.0)), **extra)
    tr = LeaderTracker()
    assert tr.receive(s, 1.0)
    for f in dataclasses.fields(LeaderState):
        np.testing.assert_array_equal(getattr(tr.newest, f.name), getattr(s, f.name), err_msg=f.name)


def test_an_estimate_asked_twice_is_computed_once_and_cannot_be_changed():
    tr = LeaderTracker(timeout_s=2.0)
    tr.receive(sample(0.0, v=(1.0, 0.0, 0.0), w=(0.0, 0.0, 0.5)), 0.0)
    e = tr.estimate(0.3)
    assert tr.estimate(0.3) is e                      # the same instant, nothing new: the same object
    with pytest.raises(ValueError):
        e.position_m[0] = 0.0                         # read-only: a caller cannot change the next one's
    assert tr.estimate(0.31) is not e
    # anything the estimate depends on makes a new one: a sample, a planned acceleration, the timeout
    for change in (lambda: tr.receive(sample(0.1, v=(1.0, 0.0, 0.0)), 0.1),
                   lambda: tr.receive_planned_acceleration([0.0, 1.0, 0.0], 0.3),
                   lambda: setattr(tr, "timeout_s", 0.1)):
        before = tr.estimate(0.3)
        change()
        after = tr.estimate(0.3)
        assert after is not before
        assert not np.array_equal(after.position_m, before.position_m)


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


def test_a_guard_without_a_positive_distance_is_refused():
    with pytest.raises(ValueError, match="min_separation_m"):
        SeparationGuard(0.0)


# -- the filtered acceleration estimate (docs/formation.md §2.1) ----------------------------------

def test_the_differenced_acceleration_is_low_passed_with_the_stated_time_constant():
    tau = 0.2
    tr = LeaderTracker(max_accel_m_s2=5.0, accel_filter_tau_s=tau)
    assert LeaderTracker().accel_filter_tau_s == pytest.approx(0.2)          # the default
    tr.receive(sample(0.00, v=(0.00, 0, 0)), 0.00)
    tr.receive(sample(0.02, v=(0.02, 0, 0)), 0.02)      # raw 1 m/s²: the first difference initialises
    np.testing.assert_allclose(tr.estimate(0.02).acceleration_m_s2, [1.0, 0, 0], atol=1e-12)
    tr.receive(sample(0.04, v=(0.02, 0, 0)), 0.04)      # raw 0: a_f = 1 + (1 − e^(−0.1))(0 − 1) = e^(−0.1)
    np.testing.assert_allclose(tr.estimate(0.04).acceleration_m_s2, [math.exp(-0.1), 0, 0], atol=1e-12)
    tr.receive(sample(0.08, v=(0.02, 0, 0)), 0.08)      # a lost sample: Δt = 0.04, α = 1 − e^(−0.2)
    np.testing.assert_allclose(tr.estimate(0.08).acceleration_m_s2, [math.exp(-0.3), 0, 0], atol=1e-12)
    # the extrapolation uses the filtered value: p + vΔt + ½aΔt²
    e = tr.estimate(0.18)
    np.testing.assert_allclose(e.position_m, [1 + 0.02 * 0.1 + 0.5 * math.exp(-0.3) * 0.01, 2, 3], atol=1e-12)


def test_a_single_wild_velocity_is_clamped_before_it_enters_the_filter():
    tr = LeaderTracker(max_accel_m_s2=5.0, accel_filter_tau_s=0.2)
    tr.receive(sample(0.00, v=(0, 0, 0)), 0.00)
    tr.receive(sample(0.02, v=(0, 0, 0)), 0.02)         # a_f = 0
    tr.receive(sample(0.04, v=(10.0, 0, 0)), 0.04)      # raw 500 m/s² → 5 before filtering
    np.testing.assert_allclose(tr.estimate(0.04).acceleration_m_s2, [5.0 * (1 - math.exp(-0.1)), 0, 0], atol=1e-12)


def test_noise_is_attenuated_and_a_constant_acceleration_is_kept():
    rng = np.random.default_rng(1)
    raw, filt = LeaderTracker(accel_filter_tau_s=0.0, max_accel_m_s2=100.0), LeaderTracker(max_accel_m_s2=100.0)
    err_raw, err_filt = [], []
    for k in range(300):
        t = 0.02 * k
        v = (1.0 * t + rng.normal(0.0, 0.01), 0.0, 0.0)   # a = 1 m/s², 1 cm/s velocity noise
        for tr in (raw, filt):
            tr.receive(sample(t, v=v), t)
        if k > 50:
            err_raw.append(raw.estimate(t).acceleration_m_s2[0] - 1.0)
            err_filt.append(filt.estimate(t).acceleration_m_s2[0] - 1.0)
    assert abs(np.mean(err_filt)) < 0.05                 # unbiased for a constant acceleration
    assert np.std(err_filt) < 0.25 * np.std(err_raw)      # √(Δt/2τ) ≈ 0.22 of the raw noise


def test_a_timeout_gap_restarts_the_filter():
    tr = LeaderTracker(timeout_s=0.5, accel_filter_tau_s=0.2)
    tr.receive(sample(0.00, v=(0, 0, 0)), 0.00)
    tr.receive(sample(0.02, v=(0.04, 0, 0)), 0.02)      # 2 m/s²
    tr.receive(sample(1.02, v=(3.0, 0, 0)), 1.02)       # after a 1 s gap: 0, not a difference across it
    np.testing.assert_allclose(tr.estimate(1.02).acceleration_m_s2, [0, 0, 0], atol=1e-12)
    tr.receive(sample(1.04, v=(3.02, 0, 0)), 1.04)      # the next difference initialises afresh: 1 m/s²
    np.testing.assert_allclose(tr.estimate(1.04).acceleration_m_s2, [1.0, 0, 0], atol=1e-9)
    with pytest.raises(ValueError, match="accel_filter_tau_s"):
        LeaderTracker(accel_filter_tau_s=-0.1)


def test_the_sources_planned_acceleration_replaces_the_estimate_while_fresh():
    tr = LeaderTracker(max_accel_m_s2=5.0, accel_filter_tau_s=0.0)
    tr.receive(sample(0.00, v=(0, 0, 0)), 0.00)
    tr.receive(sample(0.02, v=(0.04, 0, 0)), 0.02)      # differenced: 2 m/s² in x
    assert tr.receive_planned_acceleration([0.0, 0.5, 0.0], 0.02)
    assert tr.using_planned_acceleration(0.02)
    np.testing.assert_allclose(tr.estimate(0.10).acceleration_m_s2, [0, 0.5, 0], atol=1e-12)
    np.testing.assert_allclose(tr.estimate(0.22).acceleration_m_s2, [0, 0.5, 0], atol=1e-12)   # 0.2 s: still
    np.testing.assert_allclose(tr.estimate(0.2201).acceleration_m_s2, [2.0, 0, 0], atol=1e-12)  # stale: the estimate
    assert not tr.using_planned_acceleration(0.2201)
    assert tr.receive_planned_acceleration([30.0, 40.0, 0.0], 0.3)           # clamped to the bound
    np.testing.assert_allclose(tr.acceleration_m_s2(0.3), [3.0, 4.0, 0.0], atol=1e-12)
    assert not tr.receive_planned_acceleration([math.nan, 0, 0], 0.3)
    assert not tr.receive_planned_acceleration([1.0, 2.0], 0.3)
    assert tr.planned_rejected == 2 and tr.planned_accepted == 2


# -- the guard's margin and braking distance (docs/formation.md §3.1) -------------------------------

def test_the_margin_widens_the_keep_out_sphere_for_the_set_point():
    g = SeparationGuard(0.8, margin_m=0.15)
    s, limited = g.apply([5, 0, 0], [0.9, 0.0, 0.0], {"leader": np.zeros(3)})       # inside r + margin
    np.testing.assert_allclose(s, [0.95, 0.0, 0.0], atol=1e-8)
    assert limited
    s, limited = g.apply([5, 0, 0], [1.0, 0.0, 0.0], {"leader": np.zeros(3)})       # clear: unchanged
    np.testing.assert_array_equal(s, [1.0, 0.0, 0.0])
    assert not limited
    # commanded onto the leader: stops r + margin short, on its own side
    s, _ = g.apply([3.0, 0.0, 1.0], [0.0, 0.0, 1.0], {"leader": np.array([0.0, 0.0, 1.0])})
    np.testing.assert_allclose(s, [0.95, 0.0, 1.0], atol=1e-8)
    with pytest.raises(ValueError, match="margin_m"):
        SeparationGuard(0.8, margin_m=-0.1)


def test_closing_speed_adds_its_braking_distance_and_opening_adds_nothing():
    g = SeparationGuard(0.8, margin_m=0.15, brake_accel_m_s2=2.5, max_brake_distance_m=1.0)
    other = {"o": np.zeros(3)}
    # own at x = 2 flying at −1 m/s towards a hovering vehicle: 1²/(2·2.5) = 0.2 m more
    assert g.radius_m([2, 0, 0], [0, 0, 0], [-1, 0, 0], [0, 0, 0]) == pytest.approx(1.15)
    s, limited = g.apply([2, 0, 0], [1.1, 0, 0], other, [-1, 0, 0], {"o": np.zeros(3)})
    np.testing.assert_allclose(s, [1.15, 0, 0], atol=1e-8)
    assert limited
    # the other closing on us counts the same; moving apart or sideways does not
    assert g.radius_m([2, 0, 0], [0, 0, 0], [0, 0, 0], [1, 0, 0]) == pytest.approx(1.15)
    assert g.radius_m([2, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0]) == pytest.approx(0.95)
    assert g.radius_m([2, 0, 0], [0, 0, 0], [0, 3, 0], [0, 0, 0]) == pytest.approx(0.95)
    # capped: a bad velocity cannot send the set-point away
    assert g.radius_m([2, 0, 0], [0, 0, 0], [-50, 0, 0], [0, 0, 0]) == pytest.approx(1.95)
    # without velocities: r + margin
    s, limited = g.apply([2, 0, 0], [1.1, 0, 0], other)
    np.testing.assert_array_equal(s, [1.1, 0, 0])
    assert not limited


def test_the_team_guard_uses_the_margin_and_drops_the_feed_forward_only_when_it_moves():
    from onboard.control.types import Reference
    from onboard.guidance.follower import GUARD_MARGIN_M, Team
    team = Team(1, min_separation_m=0.8)
    team.receive(sample(0.0, p=(0.0, 0.0, 1.0), v=(0, 0, 0)), 0.0)
    ref = Reference(t_s=0.0, position_m=np.array([0.9, 0.0, 1.0]), velocity_m_s=np.array([0.3, 0.0, 0.0]))
    out = team.guard_reference(ref, np.array([3.0, 0.0, 1.0]), 0.0, np.zeros(3))
    assert np.linalg.norm(out.position_m - [0, 0, 1]) == pytest.approx(0.8 + GUARD_MARGIN_M, abs=1e-8)
    np.testing.assert_array_equal(out.velocity_m_s, np.zeros(3))
    far = Reference(t_s=0.0, position_m=np.array([1.5, 0.0, 1.0]), velocity_m_s=np.array([0.3, 0.0, 0.0]))
    assert team.guard_reference(far, np.array([3.0, 0.0, 1.0]), 0.0, np.zeros(3)) is far
    team.configure(1.0, 1.0)                                  # a new distance keeps the margin
    assert team.guard.margin_m == pytest.approx(GUARD_MARGIN_M) and team.guard.min_separation_m == 1.0


def test_a_vehicle_inside_the_sphere_is_stopped_on_its_side_when_its_set_point_lies_past_the_other():
    g = SeparationGuard(0.8, margin_m=0.15)
    other = {"o": np.zeros(3)}
    # own at 0.9 m (inside r + margin), set-point 2 m beyond the other: stop on the own side
    s, limited = g.apply([0.9, 0, 0], [-2.0, 0, 0], other)
    np.testing.assert_allclose(s, [0.95, 0, 0], atol=1e-8)
    assert limited
    # the same set-point with the own vehicle outside the sphere: only the sphere check (clear)
    s, limited = g.apply([3.0, 0, 0], [-2.0, 0, 0], other)
    np.testing.assert_array_equal(s, [-2.0, 0, 0])
    assert not limited
    # inside, but the way to the set-point leads away from the other: unchanged
    s, limited = g.apply([0.9, 0, 0], [2.0, 0.5, 0], other)
    np.testing.assert_array_equal(s, [2.0, 0.5, 0])
    assert not limited



# -- the avoidance on the actual state, right of way (docs/formation.md §3.2) ---------------------

def _avoid_team():
    from onboard.guidance.follower import Team
    team = Team(1, min_separation_m=0.8)                     # r 0.8, margin 0.15, a_b 2.5 m/s²
    team.receive(sample(0.0, p=(0.0, 0.0, 1.0), v=(0, 0, 0)), 0.0)   # another vehicle hovering at the origin
    return team


def _far_ref(v=(-0.5, 0.0, 0.0)):
    from onboard.control.types import Reference
    # the set-point is 3 m out, well clear: only the vehicle's own state can bring the avoidance in
    return Reference(t_s=0.0, position_m=np.array([3.0, 0.0, 1.0]), velocity_m_s=np.array(v, float),
                     acceleration_m_s2=np.array([0.1, 0.2, 0.3]))


def test_a_yielding_vehicle_approaching_at_speed_gets_a_braking_term_of_the_expected_size():
    team = _avoid_team()
    ref = _far_ref()
    # own at 1.0 m closing at 1 m/s: R = 0.95 + 1²/(2·2.5) = 1.15, weight (1.15 − 1.0)/0.2 = 0.75;
    # deceleration that stops at r: 1²/(2·(1.0 − 0.8)) = 2.5 m/s², ×0.75 = 1.875 m/s² along +x (away)
    out = team.guard_reference(ref, np.array([1.0, 0.0, 1.0]), 0.0, np.array([-1.0, 0.0, 0.0]), yielding=True)
    np.testing.assert_allclose(out.acceleration_m_s2, [0.1 + 1.875, 0.2, 0.3], atol=1e-12)
    # the reference velocity closed at 0.5 m/s on a hovering vehicle: 0.75 of it removed
    np.testing.assert_allclose(out.velocity_m_s, [-0.5 + 0.75 * 0.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(out.position_m, ref.position_m)        # the set-point is kept
    assert team.avoidance_weight == {"leader": pytest.approx(0.75)} and team.avoidance_steps == 1
    # faster and closer: capped at AVOID_MAX_ACCEL_M_S2
    from onboard.guidance.follower import AVOID_MAX_ACCEL_M_S2
    out = _avoid_team().guard_reference(ref, np.array([0.9, 0.0, 1.0]), 0.0, np.array([-3.0, 0.0, 0.0]), yielding=True)
    np.testing.assert_allclose(out.acceleration_m_s2, [0.1 + AVOID_MAX_ACCEL_M_S2, 0.2, 0.3], atol=1e-12)
    # the other vehicle closing on a hovering own vehicle counts the same (relative velocity)
    team = _avoid_team()
    team.receive(sample(0.02, p=(0.0, 0.0, 1.0), v=(1.0, 0, 0)), 0.02)
    out = team.guard_reference(_far_ref((0.0, 0.0, 0.0)), np.array([1.02, 0.0, 1.0]), 0.02, np.zeros(3), yielding=True)
    # at 0.02 s it is extrapolated to x = 0 (+ v·0 s): n = 1.02, R = 1.15, w = 0.65; 1/(2·0.22)·0.65
    assert out.acceleration_m_s2[0] == pytest.approx(0.1 + 0.65 / 0.44)
    np.testing.assert_allclose(out.velocity_m_s, [0.65 * 1.0, 0, 0], atol=1e-12)  # not slower than the other along n̂


def test_an_opening_or_clear_vehicle_and_its_reference_are_untouched_bit_for_bit():
    team = _avoid_team()
    ref = _far_ref()
    # opening at 1 m/s from 1.0 m (outside r + margin): nothing, the very same object
    assert team.guard_reference(ref, np.array([1.0, 0.0, 1.0]), 0.0, np.array([1.0, 0.0, 0.0]), yielding=True) is ref
    # clear: 3 m out closing at 1 m/s (R = 1.15)
    assert team.guard_reference(ref, np.array([3.0, 0.0, 1.0]), 0.0, np.array([-1.0, 0.0, 0.0]), yielding=True) is ref
    # sideways at 1 m/s: no closing speed, R = 0.95 < 1.0
    assert team.guard_reference(ref, np.array([1.0, 0.0, 1.0]), 0.0, np.array([0.0, 1.0, 0.0]), yielding=True) is ref
    assert team.avoidance_steps == 0 and team.avoidance_weight == {}


def test_the_head_never_yields_and_keeps_the_plain_set_point_guard():
    from onboard.control.types import Reference
    team = _avoid_team()
    ref = _far_ref()
    # the approach that gives a yielding vehicle a braking term leaves the head's reference alone
    assert team.guard_reference(ref, np.array([1.0, 0.0, 1.0]), 0.0, np.array([-1.0, 0.0, 0.0])) is ref
    assert team.guard_reference(ref, np.array([1.0, 0.0, 1.0]), 0.0, np.array([-1.0, 0.0, 0.0]),
                                yielding=False) is ref
    assert team.avoidance_steps == 0
    # its set-point guard is r + margin (0.95) without the braking distance: 1.1 m stays ...
    near = Reference(t_s=0.0, position_m=np.array([1.1, 0.0, 1.0]))
    assert team.guard_reference(near, np.array([2.0, 0.0, 1.0]), 0.0, np.array([-1.0, 0.0, 0.0])) is near
    # ... whereas a yielding vehicle's set-point is kept 0.95 + 0.2 = 1.15 m away
    out = team.guard_reference(near, np.array([2.0, 0.0, 1.0]), 0.0, np.array([-1.0, 0.0, 0.0]), yielding=True)
    assert out.position_m[0] == pytest.approx(1.15, abs=1e-8)
    # and a set-point onto the other vehicle is still refused for the head
    onto = Reference(t_s=0.0, position_m=np.array([0.0, 0.0, 1.0]))
    out = team.guard_reference(onto, np.array([3.0, 0.0, 1.0]), 0.0, np.zeros(3))
    np.testing.assert_allclose(out.position_m, [0.95, 0.0, 1.0], atol=1e-8)


def test_hysteresis_holds_the_term_until_the_vehicle_is_clear():
    team = _avoid_team()
    ref = _far_ref()
    v_own = np.array([-0.5, 0.0, 0.0])
    # n = 1.0 closing at 0.5 m/s: R = 0.95 + 0.05 = 1.0, at the edge: a fresh team does nothing
    fresh = _avoid_team()
    assert fresh.guard_reference(ref, np.array([1.0, 0.0, 1.0]), 0.0, v_own, yielding=True) is ref
    # engaged first (n = 0.98 at 1 m/s: R = 1.15, w = 0.85), the same state keeps it:
    # w = min(0.85, (1.0 + 0.1 − 1.0)/0.2 = 0.5) = 0.5, braking 0.5·0.25/(2·0.2) = 0.3125 m/s²
    team.guard_reference(ref, np.array([0.98, 0.0, 1.0]), 0.0, np.array([-1.0, 0.0, 0.0]), yielding=True)
    assert team.avoidance_weight["leader"] == pytest.approx(0.85)
    out = team.guard_reference(ref, np.array([1.0, 0.0, 1.0]), 0.0, v_own, yielding=True)
    assert team.avoidance_weight["leader"] == pytest.approx(0.5)
    assert out.acceleration_m_s2[0] == pytest.approx(0.1 + 0.3125)
    # stopped at 1.0 m: R = 0.95, the band shrinks with it, w = min(0.5, (1.05 − 1.0)/0.2) = 0.25 —
    # still held although a fresh team would not act here at all
    out = team.guard_reference(ref, np.array([1.0, 0.0, 1.0]), 0.0, np.zeros(3), yielding=True)
    assert team.avoidance_weight["leader"] == pytest.approx(0.25)
    np.testing.assert_allclose(out.acceleration_m_s2, ref.acceleration_m_s2)   # no closing: no braking,
    np.testing.assert_allclose(out.velocity_m_s, [-0.5 + 0.25 * 0.5, 0, 0])   # the closing reference still cut
    # clear: beyond R + h = 1.05 m the weight is gone, the reference untouched
    assert team.guard_reference(ref, np.array([1.06, 0.0, 1.0]), 0.0, np.zeros(3), yielding=True) is ref
    assert team.avoidance_weight == {}


def test_the_weight_is_continuous_as_the_vehicle_closes():
    g = SeparationGuard(0.8, margin_m=0.15, brake_accel_m_s2=2.5)
    ws = [g.avoidance_weight([x, 0, 0], [-1.0, 0, 0], [0, 0, 0], [0, 0, 0]) for x in np.linspace(1.3, 0.85, 46)]
    assert ws[0] == 0.0 and ws[-1] == 1.0
    assert max(np.diff(ws)) <= 0.01 / 0.2 + 1e-12 and min(np.diff(ws)) >= 0.0   # 1 cm steps: ≤ 0.05 each
