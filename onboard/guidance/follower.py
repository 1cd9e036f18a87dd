"""What a vehicle of a team knows of the others, and what a follower flies (docs/formation.md).

* ``Team``: one ``LeaderTracker`` per vehicle heard (every vehicle broadcasts its state), and
  the ``SeparationGuard`` that keeps this vehicle's set-point clear of every one of them
  "whatever the set-points say" — applied by the flight core to every reference it flies.
* ``FollowerGuidance``: the follower's reference, the tracked leader through the formation
  geometry (thesis 4.2.1), or None once the leader has timed out (the core then holds and
  rejoins when it returns). In a chain (``head_id`` given, not the vehicle followed) the
  spacing is kept from the predecessor and the feed-forward and yaw come from the head
  (predecessor–leader following, docs/formation.md §4.1).

Pure: every time is passed in.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from onboard.control.types import Reference
from onboard.guidance.formation import FormationGeometry, follower_reference, predecessor_leader_reference
from onboard.guidance.leader_state import (ACCEL_FILTER_TAU_S, STOPPING, LeaderActivity, LeaderState, LeaderTracker,
                                           SeparationGuard, _clamp_norm)

# The separation guard's allowance (docs/formation.md §3.1): the set-point is kept
# r + GUARD_MARGIN_M + v_c²/(2 GUARD_BRAKE_ACCEL_M_S2) from every other vehicle. 0.15 m covers
# the followers' largest position errors in the disturbed and ±30 % conditions once the
# feed-forward is filtered (0.1–0.15 m peaks); 2.5 m/s² is half the tracker's acceleration
# bound, what the vehicle can surely spend on braking while also holding its height.
GUARD_MARGIN_M = 0.15
GUARD_BRAKE_ACCEL_M_S2 = 2.5
# The avoidance on the actual state (docs/formation.md §3.2), for a vehicle that yields: its
# weight fades in over the first AVOID_RAMP_M inside the braking radius and is held until the
# vehicle is AVOID_HYSTERESIS_M further out (no on/off chatter); the acceleration it adds is
# bounded by AVOID_MAX_ACCEL_M_S2, the trackers' acceleration bound, what the Hummingbird flies.
AVOID_RAMP_M = 0.2
AVOID_HYSTERESIS_M = 0.1
AVOID_MAX_ACCEL_M_S2 = 5.0


@dataclasses.dataclass(frozen=True)
class TrackerSettings:
    timeout_s: float = 1.0          # leader silence before the follower holds (the default)
    max_age_s: float = 0.5          # a sample older than this on arrival is stale
    max_accel_m_s2: float = 5.0     # bound of the extrapolation's acceleration
    accel_filter_tau_s: float = ACCEL_FILTER_TAU_S   # low-pass of the differenced velocity (0: raw)


class Team:
    """The other vehicles as this one hears them, and the separation guard against them."""

    def __init__(self, own_id: int, settings: TrackerSettings = TrackerSettings(), min_separation_m: float = 0.8,
                 guard_margin_m: float = GUARD_MARGIN_M, guard_brake_accel_m_s2: float = GUARD_BRAKE_ACCEL_M_S2):
        self.own_id = int(own_id)
        self.settings = settings
        self.guard_margin_m = float(guard_margin_m)
        self.guard_brake_accel_m_s2 = float(guard_brake_accel_m_s2)
        self.guard = self._make_guard(min_separation_m)
        self.trackers: dict[int, LeaderTracker] = {}
        self.guard_limited = 0                  # control steps in which the guard moved the set-point
        self.avoidance_steps = 0                # control steps flown with the avoidance term (§3.2)
        # per other vehicle, the avoidance weight of the last step (its hysteresis, §3.2)
        self.avoidance_weight: dict[int, float] = {}

    def configure(self, timeout_s: float, min_separation_m: float) -> None:
        """New leader timeout (for the trackers that exist and those to come) and guard distance."""
        self.settings = dataclasses.replace(self.settings, timeout_s=float(timeout_s))
        for tr in self.trackers.values():
            tr.timeout_s = self.settings.timeout_s
        self.guard = self._make_guard(min_separation_m)

    def _make_guard(self, min_separation_m: float) -> SeparationGuard:
        return SeparationGuard(min_separation_m, margin_m=self.guard_margin_m,
                               brake_accel_m_s2=self.guard_brake_accel_m_s2)

    def tracker(self, vehicle_id: int) -> LeaderTracker:
        if vehicle_id not in self.trackers:
            s = self.settings
            self.trackers[vehicle_id] = LeaderTracker(timeout_s=s.timeout_s, max_age_s=s.max_age_s,
                                                      max_accel_m_s2=s.max_accel_m_s2,
                                                      accel_filter_tau_s=s.accel_filter_tau_s)
        return self.trackers[vehicle_id]

    def receive(self, state: LeaderState, t_rx_s: float) -> bool:
        """A state another vehicle sent; our own echo is ignored. True when accepted."""
        if state.source_id == self.own_id:
            return False
        return self.tracker(state.source_id).receive(state, t_rx_s)

    def receive_activity(self, source_id: int, activity: LeaderActivity, t_rx_s: float) -> bool:
        """Another vehicle's own status (flying, landing, landed, disarmed, failsafe descent)."""
        if int(source_id) == self.own_id:
            return False
        return self.tracker(int(source_id)).receive_activity(activity, t_rx_s)

    def receive_planned_acceleration(self, source_id: int, acceleration_m_s2, t_rx_s: float) -> bool:
        """Another vehicle's planned (feed-forward) acceleration (its POSITION_TARGET_LOCAL_NED)."""
        if int(source_id) == self.own_id:
            return False
        return self.tracker(int(source_id)).receive_planned_acceleration(acceleration_m_s2, t_rx_s)

    def states(self, t_s: float) -> dict[int, LeaderState]:
        """Every vehicle still heard, extrapolated to t_s; the silent ones are left out."""
        out = {}
        for vid, tr in self.trackers.items():
            if not tr.timed_out(t_s):
                est = tr.estimate(t_s)
                if est is not None:
                    out[vid] = est
        return out

    def guard_reference(self, ref: Reference, own_position_m: np.ndarray, t_s: float,
                        own_velocity_m_s: np.ndarray | None = None, yielding: bool = False) -> Reference:
        """`ref` kept clear of every other vehicle (docs/formation.md §3, §3.2).

        The set-point guard, always: the position moved r + margin (plus, for a yielding vehicle,
        the braking distance of the closing speed) clear of every other vehicle; when moved,
        the feed-forward is dropped too (it would carry the vehicle on into the keep-out sphere).

        `yielding` (a follower; the head has right of way, §3.2): also the avoidance on the
        ACTUAL state — closing on a vehicle it cannot stop short of, the reference keeps its
        set-point but loses the velocity that closes on that vehicle and gets a braking
        acceleration away from it, faded in and held with hysteresis (`avoidance_weight`).
        A reference nothing acts on is returned as it is (the same object)."""
        states = self.states(t_s)
        for vid in list(self.avoidance_weight):
            if vid not in states:
                del self.avoidance_weight[vid]      # silent: nothing to avoid, restart its hysteresis
        if not states:
            return ref
        others = {vid: st.position_m for vid, st in states.items()}
        velocities = {vid: st.velocity_m_s for vid, st in states.items()}
        avoid = np.zeros(3)
        vel = None
        if yielding and own_velocity_m_s is not None:
            for vid in states:
                w = self.guard.avoidance_weight(own_position_m, own_velocity_m_s, others[vid], velocities[vid],
                                                self.avoidance_weight.get(vid, 0.0), AVOID_RAMP_M, AVOID_HYSTERESIS_M)
                if w <= 0.0:
                    self.avoidance_weight.pop(vid, None)
                    continue
                self.avoidance_weight[vid] = w
                a, u, other_speed_m_s = self.guard.avoidance_terms(own_position_m, own_velocity_m_s, others[vid],
                                                                   velocities[vid], w, AVOID_MAX_ACCEL_M_S2)
                avoid = avoid + a
                if vel is None:
                    vel = np.array(ref.velocity_m_s, float)
                # the reference must not carry the vehicle onto the other one: its velocity along
                # n̂ is raised (by the weight's share) to the other vehicle's, never lowered
                excess_m_s = other_speed_m_s - float(np.dot(vel, u))
                if excess_m_s > 0.0:
                    vel = vel + w * excess_m_s * u
        else:
            self.avoidance_weight.clear()
        # The head (right of way) keeps the plain r + margin: a braking radius there made it
        # back away from a follower closing on it, and the follower, whose reference is the
        # head's position, chased it (§3.2).
        sp, limited = self.guard.apply(own_position_m, ref.position_m, others,
                                       own_velocity_m_s if yielding else None, velocities)
        if vel is not None:
            self.avoidance_steps += 1
            if limited:
                self.guard_limited += 1
            return dataclasses.replace(ref, position_m=sp, velocity_m_s=vel,
                                       acceleration_m_s2=np.asarray(ref.acceleration_m_s2, float)
                                       + _clamp_norm(avoid, AVOID_MAX_ACCEL_M_S2))
        if not limited:
            return ref
        self.guard_limited += 1
        return dataclasses.replace(ref, position_m=sp, velocity_m_s=np.zeros(3), acceleration_m_s2=np.zeros(3),
                                   jerk_m_s3=np.zeros(3))


class FollowerGuidance:
    """The follower's set-point: the tracked leader (4.2.1) through `geometry`.

    ``head_id``: the formation's leader (the head of a chain). None or the vehicle followed:
    the plain formula (star). Otherwise predecessor–leader following: the offset from
    ``leader_id`` (the predecessor), the feed-forward and yaw from the head, and the plain
    formula on the predecessor alone while the head is not heard (``head_used`` says which).
    """

    def __init__(self, team: Team, leader_id: int, geometry: FormationGeometry, head_id: int | None = None):
        self.team = team
        self.leader_id = int(leader_id)
        self.geometry = geometry
        self.head_id = self.leader_id if head_id is None or int(head_id) == 0 else int(head_id)
        self.head_used = False          # the last reference took its feed-forward from the head

    @property
    def leader(self) -> LeaderTracker:
        return self.team.tracker(self.leader_id)

    @property
    def head(self) -> LeaderTracker:
        return self.team.tracker(self.head_id)

    def leader_lost(self, t_s: float) -> bool:
        return self.leader.timed_out(t_s)

    @property
    def leader_activity(self) -> LeaderActivity | None:
        """What the leader says it is doing (None: it never said; a team without status messages,
        as the in-process formation scenarios fly)."""
        return self.leader.activity

    def leader_stopping(self) -> LeaderActivity | None:
        """The leader's activity when it is landing, landed, disarmed or in a failsafe descent —
        a vehicle a follower must not follow into the ground (docs/formation.md §5) — else None."""
        act = self.leader.activity
        return act if act in STOPPING and self.leader.seen_flying else None

    def leader_flying(self) -> bool:
        """True unless the leader said it is doing something other than flying: a follower that
        held for its leader's landing rejoins only once it flies again."""
        return self.leader.activity in (None, LeaderActivity.FLYING)

    def reference(self, t_s: float) -> Reference | None:
        """p_Fd and its feed-forward, the leader's (head's) yaw; None while the leader is lost."""
        self.head_used = False
        if self.leader_lost(t_s):
            return None
        est = self.leader.estimate(t_s)
        if est is None:
            return None
        if self.head_id != self.leader_id and not self.head.timed_out(t_s):
            head = self.head.estimate(t_s)
            if head is not None:
                self.head_used = True
                return predecessor_leader_reference(est, head, self.geometry, t_s)
        return follower_reference(est, self.geometry, t_s)


__all__ = ["TrackerSettings", "Team", "FollowerGuidance", "LeaderActivity", "STOPPING", "GUARD_MARGIN_M", "GUARD_BRAKE_ACCEL_M_S2",
           "AVOID_RAMP_M", "AVOID_HYSTERESIS_M", "AVOID_MAX_ACCEL_M_S2"]
