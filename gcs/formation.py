"""``gcs formation start|status|stop|relay``: the ground station's side of leader–follower flight.

The vehicle side (onboard/links/mavlink/autopilot.py, docs/mavlink.md "Formation") follows
the system ``TDM_FOL_LEAD`` in AUTO.FOLLOW_TARGET at the offset ``TDM_FOL_D`` / ``_RHO`` /
``_SIG`` (docs/formation.md: p_Fd = p_L − Rz(ψ_L) d [cosρ cosσ, cosρ sinσ, sinρ], Tandem's
world z up), using every ODOMETRY it receives from that system on any link. This module:

* pure parts (unit-tested): angle parsing (``parse_angle_deg``), the parameter plan of a
  star or chain (``formation_plan``, built on ``onboard.guidance.formation.chain_and_star``),
  the measured geometry of a follower in its leader's heading frame (``measure_formation``,
  the inverse of ``FormationGeometry.desired_position``) and its errors, the status table;
* the commands, on top of ``Team`` / ``VehicleLink`` (pymavlink for every byte).
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
import threading
import time
from typing import Iterable, Sequence

import numpy as np

from gcs import output
from gcs.errors import GcsError

__all__ = [
    "parse_angle_deg", "parse_sysid_list", "FollowerPlan", "formation_plan",
    "Measured", "measure_formation", "formation_errors", "desired_position_error_m",
    "VehicleState", "vehicle_state", "FormationRow", "format_formation_table",
    "PX4_SUB_FOLLOW_TARGET", "FOLLOW_PARAMS",
]

PX4_AUTO = 4
PX4_SUB_LOITER = 3
PX4_SUB_FOLLOW_TARGET = 8
FOLLOW_PARAMS = ("TDM_FOL_LEAD", "TDM_FOL_D", "TDM_FOL_RHO", "TDM_FOL_SIG")
ODOMETRY_ID = 331
MAV_CMD_SET_MESSAGE_INTERVAL = 511

# --------------------------------------------------------------------------------------
# input

_ANGLE = re.compile(r"^\s*([-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?)\s*(deg|rad|°)?\s*$",
                    re.IGNORECASE)
_DISTANCE = re.compile(r"^\s*([-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?)\s*(m)?\s*$")


def parse_angle_deg(text: str) -> float:
    """An angle in degrees from ``"-15deg"``, ``"0.26rad"``, ``"-15°"`` or a bare number
    (degrees). ValueError for anything else or a non-finite value."""
    m = _ANGLE.match(str(text))
    if not m:
        raise ValueError(f"expected an angle such as 15, 15deg or 0.26rad, got {text!r}")
    value = float(m.group(1))
    if not math.isfinite(value):
        raise ValueError(f"angle must be finite, got {text!r}")
    unit = (m.group(2) or "deg").lower()
    return math.degrees(value) if unit == "rad" else value


def parse_distance_m(text: str) -> float:
    """Metres from ``"2"`` or ``"2m"``; must be finite and > 0."""
    m = _DISTANCE.match(str(text))
    if not m:
        raise ValueError(f"expected a distance in metres such as 2 or 2m, got {text!r}")
    value = float(m.group(1))
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"distance must be a positive number of metres, got {text!r}")
    return value


def parse_sysid_list(text: str) -> list[int]:
    """``"2,3"`` → [2, 3]; every id 1..254; duplicates kept (``formation_plan`` refuses them)."""
    out = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            raise ValueError(f"empty system id in {text!r}")
        try:
            v = int(part)
        except ValueError:
            raise ValueError(f"expected system ids like 2,3, got {text!r}") from None
        if not 1 <= v <= 254:
            raise ValueError(f"system id must be 1..254, got {v}")
        out.append(v)
    return out


def wrap_deg(a: float) -> float:
    """An angle in (−180, 180]."""
    a = math.fmod(a, 360.0)
    if a <= -180.0:
        a += 360.0
    elif a > 180.0:
        a -= 360.0
    return a


@dataclasses.dataclass(frozen=True)
class FollowerPlan:
    """What ``formation start`` sets on one follower, in order, then DO_SET_MODE FOLLOW_TARGET."""

    sysid: int
    target: int                                  # the sysid it follows (TDM_FOL_LEAD)
    params: tuple[tuple[str, int | float], ...]


def formation_plan(leader: int, followers: Sequence[int], *, shape: str = "star",
                   distance_m: float, incidence_deg: float = 0.0, bearing_deg: float = 0.0,
                   timeout_s: float = 1.0, separation_m: float = 0.8) -> list[FollowerPlan]:
    """The parameters of every follower (GcsError USAGE for a request that cannot be flown).

    star: every follower follows ``leader``; chain: follower i follows follower i−1, the first
    the leader (``chain_and_star``). Each follower gets the same d, ρ, σ — in a chain that
    is the offset to the vehicle it follows. σ outside [−180, 180] is wrapped into it.
    ``TDM_FOL_HEAD``: the leader for every follower of a chain, 0 for a star.
    """
    from onboard.guidance.formation import chain_and_star
    followers = list(followers)
    if not followers:
        raise GcsError("no followers given", code="USAGE")
    try:
        assignment = chain_and_star(followers, shape, leader_id=leader)
    except ValueError as e:
        raise GcsError(str(e).replace("follower ids", "followers"), code="USAGE") from None
    if not (math.isfinite(distance_m) and distance_m > 0):
        raise GcsError(f"--d must be a positive distance, got {distance_m}", code="USAGE")
    if not (math.isfinite(incidence_deg) and -90.0 <= incidence_deg <= 90.0):
        raise GcsError(f"--rho must be within [-90, 90] deg, got {incidence_deg:g} deg", code="USAGE")
    if not math.isfinite(bearing_deg):
        raise GcsError(f"--sigma must be finite, got {bearing_deg}", code="USAGE")
    if not -180.0 <= bearing_deg <= 180.0:
        bearing_deg = wrap_deg(bearing_deg)
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        raise GcsError(f"--timeout-s must be positive, got {timeout_s}", code="USAGE")
    if not (math.isfinite(separation_m) and 0.1 <= separation_m <= 5.0):
        raise GcsError(f"--separation-m must be 0.1..5 m (TDM_SEP_MIN), got {separation_m}", code="USAGE")
    if separation_m >= distance_m:
        raise GcsError(f"--separation-m {separation_m:g} m is not below --d {distance_m:g} m: "
                       "the separation guard would keep every follower from its place",
                       code="USAGE")
    # the head: in a chain every follower takes its feed-forward and yaw from the formation's
    # leader (predecessor–leader following, docs/formation.md §4.1); 0 for a star (the vehicle
    # followed is the head), set explicitly so that a previous chain's head does not linger
    head = 0 if isinstance(shape, str) and shape == "star" else int(leader)
    return [FollowerPlan(f, int(assignment[f]), (
        ("TDM_FOL_LEAD", int(assignment[f])),
        ("TDM_FOL_HEAD", head),
        ("TDM_FOL_D", float(distance_m)),
        ("TDM_FOL_RHO", float(incidence_deg)),
        ("TDM_FOL_SIG", float(bearing_deg)),
        ("TDM_FOL_TO_S", float(timeout_s)),
        ("TDM_SEP_MIN", float(separation_m)),
    )) for f in followers]


# --------------------------------------------------------------------------------------
# geometry (Tandem world: x north, y west, z up; docs/formation.md)

@dataclasses.dataclass(frozen=True)
class Measured:
    """A follower's place seen from its leader: d u = Rz(ψ_L)ᵀ (p_L − p_F), u as in
    FormationGeometry. ``bearing_rad`` is NaN when the follower is straight above / below."""

    distance_m: float
    incidence_rad: float
    bearing_rad: float


def measure_formation(leader_position_m, leader_yaw_rad: float, follower_position_m) -> Measured:
    """The d, ρ, σ that put the follower where it is (inverse of p_F = p_L − Rz(ψ_L) d u).

    Positions in Tandem's world frame (z up), ψ_L the leader's Z-Y-X yaw (about z up).
    ρ > 0: the follower is below the leader; σ = 0: behind it; σ = −90°: to its left.
    """
    pl = np.asarray(leader_position_m, float)
    pf = np.asarray(follower_position_m, float)
    c, s = math.cos(leader_yaw_rad), math.sin(leader_yaw_rad)
    w = pl - pf
    v = np.array([c * w[0] + s * w[1], -s * w[0] + c * w[1], w[2]])     # Rz(ψ)ᵀ w
    d = float(np.linalg.norm(v))
    if d < 1e-12:
        return Measured(0.0, 0.0, math.nan)
    horizontal = math.hypot(v[0], v[1])
    rho = math.atan2(v[2], horizontal)
    sigma = math.atan2(v[1], v[0]) if horizontal > 1e-9 else math.nan
    return Measured(d, rho, sigma)


def formation_errors(distance_m: float, incidence_deg: float, bearing_deg: float,
                     measured: Measured) -> tuple[float, float, float]:
    """(measured − desired) distance [m], incidence [deg], bearing [deg, wrapped to ±180]."""
    e_d = measured.distance_m - distance_m
    e_rho = math.degrees(measured.incidence_rad) - incidence_deg
    e_sig = (wrap_deg(math.degrees(measured.bearing_rad) - bearing_deg)
             if math.isfinite(measured.bearing_rad) else math.nan)
    return e_d, e_rho, e_sig


def desired_position_error_m(leader_position_m, leader_yaw_rad: float, follower_position_m,
                             distance_m: float, incidence_deg: float, bearing_deg: float) -> float:
    """|p_F − p_Fd| with p_Fd from ``FormationGeometry`` (heading frame), the vehicle's own law."""
    from onboard.guidance.formation import FormationGeometry, heading_quaternion
    g = FormationGeometry(distance_m, math.radians(incidence_deg), math.radians(bearing_deg))
    p_fd = g.desired_position(np.asarray(leader_position_m, float), heading_quaternion(leader_yaw_rad))
    return float(np.linalg.norm(np.asarray(follower_position_m, float) - p_fd))


@dataclasses.dataclass(frozen=True)
class VehicleState:
    position_m: np.ndarray           # Tandem world
    yaw_rad: float                   # Tandem yaw (about z up)
    age_s: float | None              # since the message(s) arrived
    source: str                      # "ODOMETRY" | "LOCAL_POSITION_NED+ATTITUDE"


def vehicle_state(vehicle) -> VehicleState | None:
    """A vehicle's latest position and yaw: its ODOMETRY (LOCAL_NED), else LOCAL_POSITION_NED
    and ATTITUDE; None when it sent neither."""
    from onboard.links.mavlink import frames
    from onboard.links.mavlink.leader_link import leader_state_from_message
    from onboard.model.quaternion import to_euler
    odo = vehicle.message("ODOMETRY")
    if odo is not None:
        try:
            s = leader_state_from_message(odo, odo.get_srcSystem())    # the vehicles' own decoder
            return VehicleState(s.position_m, float(to_euler(s.quaternion)[2]), vehicle.message_age_s("ODOMETRY"),
                                "ODOMETRY")
        except ValueError:
            pass
    lp, att = vehicle.message("LOCAL_POSITION_NED"), vehicle.message("ATTITUDE")
    if lp is None or att is None:
        return None
    try:
        p = frames.position_from_ned_m([lp.x, lp.y, lp.z])
        yaw = frames.yaw_from_ned_rad(att.yaw)
    except ValueError:
        return None
    ages = [a for a in (vehicle.message_age_s("LOCAL_POSITION_NED"), vehicle.message_age_s("ATTITUDE"))
            if a is not None]
    return VehicleState(p, yaw, max(ages) if ages else None, "LOCAL_POSITION_NED+ATTITUDE")


# --------------------------------------------------------------------------------------
# the status table

@dataclasses.dataclass(frozen=True)
class FormationRow:
    follower: int
    leader: int | None
    mode: str
    d_m: float | None = None                 # desired (the follower's TDM_FOL_*)
    rho_deg: float | None = None
    sigma_deg: float | None = None
    measured: Measured | None = None
    pos_err_m: float | None = None
    age_s: float | None = None
    note: str = ""


def make_row(follower, leader, desired: tuple[int, float, float, float] | None, note: str = "") -> FormationRow:
    """One table row from the two VehicleLinks (``leader`` None if not heard) and the
    follower's (TDM_FOL_LEAD, D, RHO, SIG)."""
    lead = None if desired is None else int(desired[0])
    d = rho = sig = None
    if desired is not None:
        _, d, rho, sig = desired
    sf = vehicle_state(follower)
    sl = vehicle_state(leader) if leader is not None else None
    measured = pos_err = age = None
    if sf is not None and sl is not None:
        measured = measure_formation(sl.position_m, sl.yaw_rad, sf.position_m)
        if d is not None:
            pos_err = desired_position_error_m(sl.position_m, sl.yaw_rad, sf.position_m, d, rho, sig)
        ages = [a for a in (sf.age_s, sl.age_s) if a is not None]
        age = max(ages) if ages else None
    elif lead and leader is None and not note:
        note = f"vehicle {lead} not heard"
    elif sf is None and not note:
        note = "no position"
    return FormationRow(follower.sysid, lead, follower.mode, d, rho, sig, measured, pos_err, age, note)


def _f(v, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def _deg(rad):
    return None if rad is None else math.degrees(rad)


def _err(row: FormationRow, i: int):
    if row.measured is None or row.d_m is None:
        return None
    return formation_errors(row.d_m, row.rho_deg, row.sigma_deg, row.measured)[i]


_COLUMNS = [
    ("follower", 8, lambda r: str(r.follower)),
    ("leader", 6, lambda r: "-" if not r.leader else str(r.leader)),
    ("mode", 11, lambda r: r.mode),
    ("d_m", 6, lambda r: _f(r.d_m, ".2f")),
    ("rho_deg", 7, lambda r: _f(r.rho_deg, ".1f")),
    ("sig_deg", 7, lambda r: _f(r.sigma_deg, ".1f")),
    ("meas_d_m", 8, lambda r: _f(r.measured and r.measured.distance_m, ".3f")),
    ("meas_rho", 8, lambda r: _f(_deg(r.measured and r.measured.incidence_rad), ".1f")),
    ("meas_sig", 8, lambda r: _f(_deg(r.measured and r.measured.bearing_rad), ".1f")),
    ("err_d_m", 7, lambda r: _f(_err(r, 0), "+.3f")),
    ("err_rho", 7, lambda r: _f(_err(r, 1), "+.1f")),
    ("err_sig", 7, lambda r: _f(_err(r, 2), "+.1f")),
    ("pos_err_m", 9, lambda r: _f(r.pos_err_m, ".3f")),
    ("age_s", 5, lambda r: _f(r.age_s, ".2f")),
]


def format_formation_table(rows: Iterable[FormationRow]) -> str:
    """Header + one row per follower (a note, e.g. "vehicle 1 not heard", at the end)."""
    head = " ".join(f"{name:>{w}}" for name, w, _ in _COLUMNS)
    lines = [head]
    for r in rows:
        line = " ".join(f"{fn(r):>{w}}" for _, w, fn in _COLUMNS)
        lines.append(line + (f"  ({r.note})" if r.note else ""))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# commands (args from gcs.cli's parser; team = an open gcs.Team)

def _same(a, b) -> bool:
    if isinstance(a, int) and isinstance(b, int):
        return a == b
    import struct
    return struct.pack("<f", float(a)) == struct.pack("<f", float(b))


def _read_follow_params(v) -> tuple[int, float, float, float]:
    vals = [v.param_get(name).value for name in FOLLOW_PARAMS]
    return int(vals[0]), float(vals[1]), float(vals[2]), float(vals[3])


def cmd_start(args, team) -> int:
    plans = args.formation_plan
    wanted = [args.leader] + [p.sysid for p in plans]
    # every vehicle must be heard before anything is sent (heartbeats only until then)
    try:
        team.wait_for_vehicles(wanted, timeout_s=args.timeout_s)
    except GcsError as e:
        raise GcsError(f"unknown vehicle: {e.reason}; nothing was sent", sysid=e.sysid,
                       code=e.code) from None
    by_sysid = {p.sysid: p for p in plans}

    def start(v):
        plan = by_sysid[v.sysid]
        for name, value in plan.params:
            v.param_set(name, value)
        for name, value in plan.params:                      # read back, verify
            got = v.param_get(name).value
            if not _same(got, value):
                raise GcsError(f"{name} reads back {got}, not {value}", sysid=v.sysid, code="REJECTED")
        v.set_px4_mode(PX4_AUTO, PX4_SUB_FOLLOW_TARGET)
        return plan

    results = output.for_each([team.vehicle(p.sysid) for p in plans], start)
    return output.print_results(results, lambda s, p: (
        f"vehicle {s}: following {p.target} at d {args.d:g} m, rho {args.rho:g} deg, "
        f"sigma {dict(p.params)['TDM_FOL_SIG']:g} deg: accepted"))


def _followers_of(team, args, vehicles) -> dict[int, tuple[int, float, float, float] | GcsError]:
    """sysid → (TDM_FOL_LEAD, D, RHO, SIG) of the followers to show / stop: --followers, or
    every heard vehicle whose TDM_FOL_LEAD ≠ 0."""
    results = output.for_each(vehicles, _read_follow_params)
    out = {}
    for sysid, (ok, value) in sorted(results.items()):
        if args.followers is not None and sysid not in args.followers:
            continue
        if ok and args.followers is None and value[0] == 0:
            continue
        out[sysid] = value
    return out


def _rows(team, params: dict) -> list[FormationRow]:
    rows = []
    vehicles = team.vehicles
    for sysid, p in sorted(params.items()):
        v = vehicles.get(sysid)
        if v is None:
            continue
        if isinstance(p, GcsError):
            rows.append(make_row(v, None, None, note=f"parameters: {p.reason}"))
            continue
        leader = vehicles.get(p[0]) if p[0] else None
        rows.append(make_row(v, leader, p, note="" if p[0] else "TDM_FOL_LEAD 0: not a follower"))
    return rows


def _status_vehicles(team, args):
    if args.followers is not None:
        return team.wait_for_vehicles(args.followers, timeout_s=args.timeout_s)
    return team.wait_for_vehicles(None, timeout_s=args.timeout_s)


def cmd_status(args, team) -> int:
    if args.watch:
        return _watch(args, team)
    vehicles = _status_vehicles(team, args)
    params = _followers_of(team, args, vehicles)
    if args.followers is not None:        # only they were waited for: their leaders are measured too
        unheard = {p[0] for p in params.values() if not isinstance(p, GcsError) and p[0]} - set(team.vehicles)
        try:
            team.wait_for_vehicles(unheard, timeout_s=args.timeout_s)
        except GcsError:
            pass                          # the row says "vehicle N not heard"
    t_end = time.monotonic() + 1.5
    for sysid, p in params.items():
        ids = [sysid] + ([p[0]] if not isinstance(p, GcsError) and p[0] else [])
        for i in ids:
            v = team.vehicles.get(i)
            if v is not None:
                v.wait_message("ODOMETRY", max(0.0, t_end - time.monotonic()))
    if not params:
        print(f"no vehicle is following (TDM_FOL_LEAD is 0 on "
              f"{', '.join(str(v.sysid) for v in vehicles)})")
        return 0
    print(format_formation_table(_rows(team, params)))
    return 1 if any(isinstance(p, GcsError) for p in params.values()) else 0


def _watch(args, team) -> int:
    params: dict = {}
    lock = threading.Lock()
    stop = threading.Event()

    def refresh():                     # the desired geometry: re-read every 5 s
        while not stop.is_set():
            vehicles = [v for s, v in team.vehicles.items()
                        if args.followers is None or s in args.followers]
            if vehicles:
                got = _followers_of(team, args, vehicles)
                with lock:
                    params.clear()
                    params.update(got)
            stop.wait(5.0 if vehicles else 0.5)

    t = threading.Thread(target=refresh, daemon=True, name="gcs-formation-params")
    t.start()
    out = sys.stdout
    try:
        while True:
            with lock:
                current = dict(params)
            text = format_formation_table(_rows(team, current))
            if not team.vehicles:
                text += f"\n(waiting for vehicles on {', '.join(team.urls)})"
            elif not current:
                text += "\n(no follower yet: TDM_FOL_LEAD is 0 on every vehicle heard)"
            out.write("\x1b[H\x1b[2J" + time.strftime("%H:%M:%S  gcs formation status  (Ctrl-C ends)\n")
                      + text + "\n")
            out.flush()
            time.sleep(1.0)
    except KeyboardInterrupt:
        return 0
    finally:
        stop.set()


def cmd_stop(args, team) -> int:
    vehicles = _status_vehicles(team, args)
    if args.followers is not None:
        targets = vehicles
    else:
        params = _followers_of(team, args, vehicles)
        failed = {s: p for s, p in params.items() if isinstance(p, GcsError)}
        for s, e in failed.items():
            print(output.report_error(e, s), file=sys.stderr)
        targets = [team.vehicle(s) for s in params if s not in failed]
        if not targets:
            print("no vehicle is following (TDM_FOL_LEAD is 0 on "
                  f"{', '.join(str(v.sysid) for v in vehicles)})")
            return 1 if failed else 0

    def stop(v):
        following = v.px4_main_sub == (PX4_AUTO, PX4_SUB_FOLLOW_TARGET)
        if following:          # only a following vehicle: a landing one must keep landing
            v.hold()
        v.param_set("TDM_FOL_LEAD", 0)
        return following

    results = output.for_each(targets, stop)
    return output.print_results(results, lambda s, held: (
        f"vehicle {s}: formation stopped (" + ("AUTO.LOITER, " if held else
                                               f"was not following: {team.vehicle(s).mode}, ")
        + "TDM_FOL_LEAD 0)"))


def cmd_relay(args, team) -> int:
    """Forward every ODOMETRY of the leader(s) to every other vehicle heard, byte for byte,
    at most ``rate_hz`` per leader, and its HEARTBEAT and EXTENDED_SYS_STATE, until Ctrl-C
    (or ``--duration-s``)."""
    leaders = args.relay_leaders
    team.wait_for_vehicles(leaders, timeout_s=args.timeout_s)
    try:                                   # the others: their heartbeats come within 1 s
        team.wait_for_vehicles(None, timeout_s=min(args.timeout_s, 2.1))
    except GcsError:
        pass
    period = 1.0 / args.rate_hz
    interval_set = []
    for s in leaders:          # ask for ODOMETRY at the relay rate on the link we hear it on
        try:
            team.vehicle(s).command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (ODOMETRY_ID, round(1e6 * period)))
            interval_set.append(s)
        except GcsError as e:
            print(f"vehicle {s}: ODOMETRY at {args.rate_hz:g} Hz not granted ({e.reason}); "
                  "relaying what it sends", file=sys.stderr)
    counts: dict[tuple[int, int], int] = {}
    received = {s: 0 for s in leaders}
    lock = threading.Lock()
    stop = threading.Event()

    def pump(leader):
        v = team.vehicle(leader)
        t_next = 0.0
        # the leader's HEARTBEAT and EXTENDED_SYS_STATE too, as they come (a few a second): what
        # it is doing, so that a relayed follower holds while it lands (docs/formation.md §5)
        with v.subscribe("ODOMETRY", "HEARTBEAT", "EXTENDED_SYS_STATE") as sub:
            while not stop.is_set():
                got = sub.get(time.monotonic() + 0.2)
                if got is None:
                    continue
                t, msg = got
                if msg.get_srcComponent() != v.compid:
                    continue
                if msg.get_type() != "ODOMETRY":
                    for sysid, other in team.vehicles.items():
                        if sysid != leader and other.route is not None:
                            try:
                                team.forward(msg, other)
                            except GcsError:
                                pass
                    continue
                with lock:
                    received[leader] += 1
                if t < t_next - 0.5 * period:            # rate cap, tolerant of jitter
                    continue
                t_next = max(t_next, t - period) + period
                for sysid, other in team.vehicles.items():
                    if sysid == leader or other.route is None:
                        continue
                    try:
                        team.forward(msg, other)
                    except GcsError:
                        continue
                    with lock:
                        counts[(leader, sysid)] = counts.get((leader, sysid), 0) + 1

    threads = [threading.Thread(target=pump, args=(s,), daemon=True, name=f"gcs-relay-{s}")
               for s in leaders]
    for th in threads:
        th.start()
    line = output.ProgressLine()
    t0 = time.monotonic()

    def summary() -> str:
        with lock:
            parts = []
            for s in leaders:
                to = ", ".join(f"{d} ({n})" for (l, d), n in sorted(counts.items()) if l == s)
                parts.append(f"vehicle {s}: {received[s]} ODOMETRY received, forwarded to "
                             + (to or "nobody"))
            return "; ".join(parts)

    try:
        with output.stop_on_signals(stop):
            while not stop.is_set() and (args.duration_s is None or time.monotonic() - t0 < args.duration_s):
                stop.wait(0.2)
                line.update(0, f"{time.monotonic() - t0:.0f} s: {summary()}")
    finally:
        stop.set()
        for th in threads:
            th.join(timeout=1.0)
        line.end()
        for s in interval_set:                  # back to the vehicle's default rate
            try:
                team.vehicle(s).command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (ODOMETRY_ID, 0), retries=1)
            except (GcsError, KeyboardInterrupt):
                pass
    elapsed = time.monotonic() - t0
    total = sum(counts.values())
    print(f"relayed {total} ODOMETRY in {elapsed:.1f} s: {summary()}")
    sys.stdout.flush()
    return 0
