"""In-process formation flights: a leader and its followers, each vehicle its own plant,
firmware, serial link, Vicon and onboard node (runner.VehicleSim), talking MAVLink.

Every vehicle has the MAVLink autopilot `onboard --team` runs, with its one team link
(`team_autopilot`): after each control tick the autopilot's team streams — ODOMETRY and
POSITION_TARGET_LOCAL_NED every tick, HEARTBEAT and EXTENDED_SYS_STATE at their rates and at
once when they change (a leader that lands says so: team safety, docs/formation.md §5) — are
packed by pymavlink into one datagram, carried to every other vehicle through an
``ImpairedChannel`` per direction (the scenario's [mavlink_link]: delay, jitter, loss, bursts,
rate), parsed at the far end and handed to that vehicle's autopilot, as the lock-step processes
do through the TeamHub. The leader flies the scenario's path; each follower flies FOLLOWING
(onboard/flight.py) behind the vehicle its [formation] says. One event loop on the simulated
clock services whichever vehicle or channel is due next, so the team is deterministic for a seed.

Formation figures (docs/formation.md), per follower, from the *truth* of both vehicles — not
from what the follower believed: the desired position p_Fd = p_L − R_L d u of the leader's
true state, the distance error | ‖p_F − p_L‖ − d |, their RMSE and maximum after the
capture time, the capture time (first ‖p_Fd − p_F‖ < 0.05 m) and the leader timeouts the
follower's tracker counted.
"""

from __future__ import annotations

import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from onboard.guidance.follower import FollowerGuidance, Team, TrackerSettings
from onboard.guidance.formation import FormationGeometry
from onboard.links.mavlink.endpoints import pack_as_link
from onboard.links.mavlink.leader_link import flown_reference
from sim_vehicle.links.impairment import ImpairedChannel
from sim_vehicle.experiments import metrics
from sim_vehicle.experiments.metrics import CAUGHT_POSITION_M, FlightRecord
from sim_vehicle.flights.runner import FlightError, FlightResult, VehicleSim, fly_in_process
from sim_vehicle.experiments.scenario import Scenario


def fly_scenario_in_process(scenario: Scenario, condition: str = "nominal", *, seed: int | None = None,
                            progress=None, record: str | None = None) -> FlightResult:
    """The in-process flight `sim_vehicle fly` makes of any scenario: its team
    (`fly_team_in_process`) when it has a [formation] table, else its one vehicle (`fly_in_process`)."""
    fly = fly_team_in_process if scenario.formation is not None else fly_in_process
    return fly(scenario, condition, seed=seed, progress=progress, record=record)


def fly_team_in_process(scenario: Scenario, condition: str = "nominal", *, seed: int | None = None,
                        progress=None, leader_cut_s: tuple[float, float] | None = None,
                        record: str | None = None) -> FlightResult:
    """Fly every vehicle of a [formation] scenario; `progress(t_s)` is called ~1/s.
    `leader_cut_s` = (start, end): the leader's outgoing links carry nothing in that window of
    simulated time (a radio cut: the followers' timeout and rejoin). `record`: a directory,
    one MCAP recording per vehicle (vehicle<ID>.mcap) of its node and its team link."""
    form = scenario.formation
    if form is None:
        raise FlightError(f"{scenario.name}: no [formation] table: fly it with fly_in_process")
    cond = scenario.condition(condition)
    settings = TrackerSettings(timeout_s=form.timeout_s)
    sims: dict[int, VehicleSim] = {}
    teams: dict[int, Team] = {}
    autopilots: dict = {}
    for spec in scenario.vehicles:
        team = Team(spec.id, settings, form.min_separation_m)
        follower = None
        if spec.id in form.followers:
            f = form.followers[spec.id]
            # head = the formation's leader: a chain follower takes its feed-forward from it
            # (predecessor–leader following); for a star it is the vehicle followed itself
            follower = FollowerGuidance(team, f.follows, FormationGeometry(f.distance_m, f.incidence_rad,
                                                                           f.bearing_rad, form.frame),
                                        head_id=form.leader)
        teams[spec.id] = team
        sim = sims[spec.id] = VehicleSim(scenario, cond, spec, seed, team=team, follower=follower)
        autopilots[spec.id] = team_autopilot(sim.node, scenario, spec)
        if record:
            from sim_vehicle.flights.recording import record_vehicle, team_paths
            from onboard.recording.metadata import autopilot_metadata
            from onboard.recording.wrappers import RecordingAutopilot
            meta = autopilot_metadata(autopilots[spec.id], "build_autopilot", **team_autopilot_args(scenario, spec),
                                      follower_from_params=False)
            node = record_vehicle(sim, team_paths(record, [spec.id])[spec.id], scenario, condition, seed,
                                  team=team, follower=follower, autopilot=meta)
            autopilots[spec.id] = RecordingAutopilot(autopilots[spec.id], node.recorder, links={TEAM_LINK: True})
    base = np.random.SeedSequence([scenario.seed if seed is None else seed, 4242])
    channels = {}
    for a in sims:
        for b in sims:
            if a != b:
                channels[(a, b)] = ImpairedChannel(scenario.mavlink_link,
                                                   seed=int(base.spawn(1)[0].generate_state(1)[0]))
    packers = {vid: mavlink2.MAVLink(None, srcSystem=vid, srcComponent=1) for vid in sims}
    parsers = {key: mavlink2.MAVLink(None) for key in channels}

    def send(vid: int, t_s: float, pairs) -> None:
        """What `vid`'s autopilot sent at `t_s`, on its team link: one datagram (the endpoint's
        coalescing, onboard/process.py) to every other vehicle, unless the leader's radio is cut."""
        msgs = [m for link, m in pairs if link in (None, TEAM_LINK)]
        if not msgs or (leader_cut_s is not None and vid == form.leader and leader_cut_s[0] <= t_s < leader_cut_s[1]):
            return
        wire = b"".join(pack_as_link(m, packers[vid]) for m in msgs)
        for (a, b), ch in channels.items():
            if a == vid:
                ch.send(t_s, wire)

    t = 0.0
    next_progress = 1.0
    wall0 = time.perf_counter()
    while any(t < s.t_end for s in sims.values()):
        t_next = min(min(s.next_event_s() for s in sims.values()),
                     min((c.next_due_s() for c in channels.values()), default=math.inf))
        t = max(t, t_next)
        for vid, sim in sims.items():
            if sim.next_event_s() <= t:
                sim.step(t)
                if sim.ticked:
                    # the autopilot's control instant, its wall clock the simulated one (as in a
                    # lock-step onboard without a ground station): the team's ODOMETRY is
                    # stamped and aged on it
                    send(vid, t, autopilots[vid].tick(t, t))
        for (a, b), ch in channels.items():
            if ch.next_due_s() <= t:
                for datagram in ch.deliver(t):
                    for msg in parsers[(a, b)].parse_buffer(datagram) or []:
                        send(b, t, autopilots[b].handle(msg, TEAM_LINK, t, t))
        if progress is not None and t >= next_progress:
            progress(t)
            next_progress += 1.0
    wall = time.perf_counter() - wall0
    if record:
        for sim in sims.values():
            sim.node.close()

    results = {vid: sim.result() for vid, sim in sims.items()}
    extra = {}
    for vid, f in form.followers.items():
        tr = teams[vid].tracker(f.follows)
        extra[vid] = {"leader_states_rejected": int(tr.rejected_stale + tr.rejected_out_of_order
                                                    + tr.rejected_invalid + autopilots[vid].team_states_bad),
                      "separation_guard_steps": int(teams[vid].guard_limited)}
    add_formation_figures(scenario, results, {vid: teams[vid].tracker(f.follows).timeouts
                                              for vid, f in form.followers.items()}, extra)
    ordered = [results[v.id] for v in scenario.vehicles]
    return FlightResult(scenario, condition, ordered, wall, "in-process")


TEAM_LINK = 0          # the one link of an in-process vehicle's autopilot: its team radio


def team_params(form, spec) -> list[str]:
    """The parameters ("NAME=VALUE") a vehicle of a [formation] flies with: its team's timeout
    and separation and, for a follower, whom it follows and where. The lock-step processes pass
    them as `onboard --param` (processes.py); the in-process team builds its autopilots with them."""
    params = [f"TDM_FOL_TO_S={form.timeout_s}", f"TDM_SEP_MIN={form.min_separation_m}"]
    if spec.id in form.followers:
        fs = form.followers[spec.id]
        params += [f"TDM_FOL_LEAD={fs.follows}", f"TDM_FOL_HEAD={form.leader}", f"TDM_FOL_D={fs.distance_m}",
                   f"TDM_FOL_RHO={math.degrees(fs.incidence_rad)}", f"TDM_FOL_SIG={math.degrees(fs.bearing_rad)}"]
    return params


def team_autopilot_args(scenario: Scenario, spec) -> dict:
    """onboard/cli.py's build_autopilot arguments of a team vehicle of a scenario run (no pilot)."""
    return {"path_name": scenario.path, "gains": spec.gains, "origin": None,
            "param_overrides": team_params(scenario.formation, spec)}


def team_autopilot(node, scenario: Scenario, spec):
    """The MAVLink autopilot of an in-process team vehicle, as `onboard --team URL --param ...`
    builds it for a scenario run, with its team link (TEAM_LINK). The vehicle keeps the Team
    and FollowerGuidance it was built with (the core's; the autopilot uses those)."""
    from onboard.cli import build_autopilot
    a = team_autopilot_args(scenario, spec)
    autopilot = build_autopilot(node, spec.id, a["path_name"], a["gains"], a["origin"], a["param_overrides"],
                                scenario_run=True)
    autopilot.add_link(TEAM_LINK, team=True)
    return autopilot


def _flown_reference(sim: VehicleSim, t_s: float):
    """The reference a vehicle broadcasts after its tick at `t_s` (leader_link.flown_reference)."""
    return flown_reference(sim.core, t_s)


def add_formation_figures(scenario: Scenario, results: dict, leader_timeouts: dict, extra: dict | None = None) -> None:
    """Set every VehicleResult's role and each follower's formation figures (in place)."""
    form = scenario.formation
    for vid, res in results.items():
        res.role = "leader" if vid == form.leader else "follower"
        if vid in form.followers:
            f = form.followers[vid]
            geometry = FormationGeometry(f.distance_m, f.incidence_rad, f.bearing_rad, form.frame)
            res.formation = formation_figures(res.record, res.shared_t0_s, results[f.follows].record,
                                              results[f.follows].shared_t0_s, geometry, scenario.capture_s)
            res.formation["leader_timeouts"] = int(leader_timeouts.get(vid, 0))
            res.formation["min_separation_m"] = min_separation_m(res.record, res.shared_t0_s,
                                                                 [(o.record, o.shared_t0_s) for ov, o in results.items()
                                                                  if ov != vid])
            res.formation.update((extra or {}).get(vid, {}))


TAKEOFF_HEIGHT_M = 0.05    # "after take-off": the vehicle 5 cm above where its record starts


def min_separation_m(own: FlightRecord, own_t0_s: float, others: list, takeoff_height_m: float = TAKEOFF_HEIGHT_M) -> float:
    """Smallest truth distance from this vehicle to ANY other vehicle, from its take-off (first
    sample `takeoff_height_m` above its first recorded height) to the end of its record; each
    other vehicle's truth interpolated onto this one's absolute time, only where both recorded.
    inf with no other vehicle or no overlap; NaN if this vehicle never took off."""
    z = own.truth[:, 2]
    up = np.nonzero(z > z[0] + takeoff_height_m)[0]
    if up.size == 0:
        return float("nan")
    t_abs = own.t_s[up[0]:] + own_t0_s
    p = own.truth[up[0]:, 0:3]
    best = math.inf
    for rec, t0 in others:
        ot = rec.t_s + t0
        inside = (t_abs >= ot[0]) & (t_abs <= ot[-1])
        if not inside.any():
            continue
        q = np.column_stack([np.interp(t_abs[inside], ot, rec.truth[:, i]) for i in range(3)])
        best = min(best, float(np.linalg.norm(p[inside] - q, axis=1).min()))
    return best


def formation_figures(follower: FlightRecord, follower_t0_s: float, leader: FlightRecord, leader_t0_s: float,
                      geometry: FormationGeometry, capture_s: float) -> dict:
    """The follower's formation errors from both vehicles' truth (module docstring)."""
    t_abs = follower.t_s + follower_t0_s
    lt = leader.t_s + leader_t0_s
    inside = (t_abs >= lt[0]) & (t_abs <= lt[-1])
    t_abs, pf = t_abs[inside], follower.truth[inside, 0:3]
    t_rel = follower.t_s[inside]
    pl = np.column_stack([np.interp(t_abs, lt, leader.truth[:, i]) for i in range(3)])
    ql = np.column_stack([np.interp(t_abs, lt, leader.truth[:, 6 + i]) for i in range(4)])
    ql /= np.linalg.norm(ql, axis=1, keepdims=True)
    pfd = np.array([geometry.desired_position(p, q) for p, q in zip(pl, ql)])
    pos_err = np.linalg.norm(pfd - pf, axis=1)
    dist_err = np.abs(np.linalg.norm(pf - pl, axis=1) - geometry.distance_m)
    after = t_rel >= capture_s
    caught = np.nonzero(pos_err < CAUGHT_POSITION_M)[0]
    rmse = metrics.rmse
    return {
        "distance_rmse_after_capture_m": rmse(dist_err[after]),
        "distance_max_error_after_capture_m": float(dist_err[after].max()) if after.any() else float("nan"),
        "position_rmse_after_capture_m": rmse(pos_err[after]),
        "capture_time_s": float(t_rel[caught[0]]) if caught.size else None,
        "min_distance_to_leader_m": float(np.linalg.norm(pf - pl, axis=1).min()) if len(pf) else float("nan"),
    }


__all__ = ["fly_team_in_process", "formation_figures", "add_formation_figures", "min_separation_m"]
