"""What a vehicle of a team knows of the others, and what a follower flies (docs/formation.md).

* ``Team``: one ``LeaderTracker`` per vehicle heard (every vehicle broadcasts its state), and
  the ``SeparationGuard`` that keeps this vehicle's set-point clear of every one of them
  "whatever the set-points say" — applied by the flight core to every reference it flies.
* ``FollowerGuidance``: the follower's reference, the tracked leader through the formation
  geometry (thesis 4.2.1), or None once the leader has timed out (the core then holds and
  rejoins when it returns).

Pure: every time is passed in.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from onboard.control.types import Reference
from onboard.guidance.formation import FormationGeometry, follower_reference
from onboard.guidance.leader_state import LeaderState, LeaderTracker, SeparationGuard


@dataclasses.dataclass(frozen=True)
class TrackerSettings:
    timeout_s: float = 1.0          # leader silence before the follower holds (the default)
    max_age_s: float = 0.5          # a sample older than this on arrival is stale
    max_accel_m_s2: float = 5.0     # bound of the extrapolation's acceleration


class Team:
    """The other vehicles as this one hears them, and the separation guard against them."""

    def __init__(self, own_id: int, settings: TrackerSettings = TrackerSettings(), min_separation_m: float = 0.8):
        self.own_id = int(own_id)
        self.settings = settings
        self.guard = SeparationGuard(min_separation_m)
        self.trackers: dict[int, LeaderTracker] = {}
        self.guard_limited = 0                  # control steps in which the guard moved the set-point

    def configure(self, timeout_s: float, min_separation_m: float) -> None:
        """New leader timeout (for the trackers that exist and those to come) and guard distance."""
        self.settings = dataclasses.replace(self.settings, timeout_s=float(timeout_s))
        for tr in self.trackers.values():
            tr.timeout_s = self.settings.timeout_s
        self.guard = SeparationGuard(min_separation_m)

    def tracker(self, vehicle_id: int) -> LeaderTracker:
        if vehicle_id not in self.trackers:
            s = self.settings
            self.trackers[vehicle_id] = LeaderTracker(timeout_s=s.timeout_s, max_age_s=s.max_age_s,
                                                      max_accel_m_s2=s.max_accel_m_s2)
        return self.trackers[vehicle_id]

    def receive(self, state: LeaderState, t_rx_s: float) -> bool:
        """A state another vehicle sent; our own echo is ignored. True when accepted."""
        if state.source_id == self.own_id:
            return False
        return self.tracker(state.source_id).receive(state, t_rx_s)

    def positions(self, t_s: float) -> dict[int, np.ndarray]:
        """Where every vehicle still heard is now (extrapolated); the silent ones are left out."""
        out = {}
        for vid, tr in self.trackers.items():
            if not tr.timed_out(t_s):
                est = tr.estimate(t_s)
                if est is not None:
                    out[vid] = est.position_m
        return out

    def guard_reference(self, ref: Reference, own_position_m: np.ndarray, t_s: float) -> Reference:
        """`ref` with its position moved clear of every other vehicle; when moved, its
        feed-forward is dropped too (it would carry the vehicle on into the keep-out sphere)."""
        others = self.positions(t_s)
        if not others:
            return ref
        sp, limited = self.guard.apply(own_position_m, ref.position_m, others)
        if not limited:
            return ref
        self.guard_limited += 1
        return dataclasses.replace(ref, position_m=sp, velocity_m_s=np.zeros(3), acceleration_m_s2=np.zeros(3),
                                   jerk_m_s3=np.zeros(3))


class FollowerGuidance:
    """The follower's set-point: the tracked leader (4.2.1) through `geometry`."""

    def __init__(self, team: Team, leader_id: int, geometry: FormationGeometry):
        self.team = team
        self.leader_id = int(leader_id)
        self.geometry = geometry

    @property
    def leader(self) -> LeaderTracker:
        return self.team.tracker(self.leader_id)

    def leader_lost(self, t_s: float) -> bool:
        return self.leader.timed_out(t_s)

    def reference(self, t_s: float) -> Reference | None:
        """p_Fd and its feed-forward, the leader's yaw; None while the leader is lost."""
        if self.leader_lost(t_s):
            return None
        est = self.leader.estimate(t_s)
        return None if est is None else follower_reference(est, self.geometry, t_s)


__all__ = ["TrackerSettings", "Team", "FollowerGuidance"]
