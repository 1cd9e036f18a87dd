"""`onboard`: the control-loop process of one vehicle.

    onboard --vehicle serial:/dev/pts/N:57600 --mocap udp:0.0.0.0:51001 \\
            --path path1 --controller hinf-quat --gains path1

The vehicle link is any transport of onboard.links.transport (`serial:PATH:BAUD` — a
pseudo-terminal of the SITL or the XBee on /dev/ttyUSB0 — or `udp:HOST:PORT`); the mocap
stream is the Vicon Tracker UDP object stream.
"""

from __future__ import annotations

import argparse
import sys

from onboard.config import ConfigError
from onboard.flight import FlightSettings
from onboard.model.airframe import DEFAULT_AIRFRAME, load_airframe


def build_node(vehicle_id: int, airframe_path, path_name: str, controller_name: str, gains: str,
               rate_hz: float = 50.0, imu_period_ms: int = 10, log_path: str | None = None,
               mocap_object: str | None = None, auto_start: bool = True, controller_options: dict | None = None,
               team=None, follower=None):
    """Everything one vehicle flies with; shared by the process and the in-process runner.

    `controller_options` replace fields of the gain record (e.g. {"iterations": 5} for iLQR)."""
    from onboard.control import make_controller
    from onboard.guidance.paths import make_path
    from onboard.node import OnboardNode

    airframe = load_airframe(airframe_path)
    path = make_path(path_name)
    controller = make_controller(controller_name, airframe, gains, **(controller_options or {}))
    descent = make_controller("hinf-quat-attitude", airframe, descent_gains(controller_name, gains))
    lands = float(path.reference(path.duration_s).position_m[2]) <= 0.02
    settings = FlightSettings(control_rate_hz=rate_hz, imu_period_ms=imu_period_ms, land_at_end=lands,
                              auto_start=auto_start)
    return OnboardNode(vehicle_id, airframe, controller, path, flight_settings=settings,
                       descent_controller=descent, log_path=log_path, mocap_object=mocap_object,
                       team=team, follower=follower)


def descent_gains(controller_name: str, gains: str) -> str:
    """The gain family of the mocap-loss descent, which holds the attitude with the H∞
    attitude law (3.15): the flying law's own family when it is an H∞ quaternion one (same
    attitude gains as in flight), the quoted attitude family otherwise."""
    from onboard.control.hinf_quat import FAMILIES
    return gains if controller_name.startswith("hinf-quat") and gains in FAMILIES else "attitude"


def build_autopilot(node, sysid: int, path_name: str, gains: str, origin: str | None = None,
                    param_overrides=()):
    """The MAVLink autopilot around a node; `origin` "LAT,LON,ALT" or None (PX4's SITL home);
    `param_overrides` "NAME=VALUE" strings, checked like a PARAM_SET (ValueError says why)."""
    from onboard.guidance.paths import PATHS
    from onboard.links.mavlink.autopilot import DEFAULT_ORIGIN, MavlinkAutopilot
    from onboard.links.mavlink.frames import GeodeticOrigin
    from onboard.links.mavlink.params import ParamError, tandem_parameters

    geo = DEFAULT_ORIGIN
    if origin is not None:
        try:
            lat, lon, alt = (float(v) for v in origin.split(","))
        except ValueError:
            raise ValueError(f"--origin must be LAT,LON,ALT (got {origin!r})") from None
        geo = GeodeticOrigin(lat, lon, alt)
    from onboard.control.hinf_quat import FAMILIES
    from onboard.links.mavlink.params import FLIGHT_CONTROLLERS
    # The HINF_* defaults come from the flying family when it is an H∞ quaternion one.
    params = tandem_parameters(gains if gains in FAMILIES and gains != "attitude" else "path1")
    params.set("TDM_PATH", list(PATHS).index(path_name))
    params.set("MAV_SYS_ID", sysid)                 # before the overrides: their checks may use it
    if node.core.controller.name in FLIGHT_CONTROLLERS:
        params.set("TDM_CTRL", FLIGHT_CONTROLLERS.index(node.core.controller.name))
    for item in param_overrides:
        name, sep, text = item.partition("=")
        if not sep or name not in params:
            raise ValueError(f"--param {item!r}: expected NAME=VALUE with a known NAME")
        try:
            params.set(name, float(text) if params.spec(name).type == "REAL32" else int(text))
        except (ValueError, ParamError) as exc:
            raise ValueError(f"--param {item!r}: {exc}") from None
    return MavlinkAutopilot(node.core, sysid=sysid, origin=geo, params=params)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="onboard", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicle", required=True, help="vehicle link: serial:PATH:BAUD or udp:HOST:PORT")
    ap.add_argument("--mocap", default="udp:0.0.0.0:51001", help="Vicon stream to listen on (udp:HOST:PORT)")
    ap.add_argument("--mocap-object", default=None, help="Vicon object name (default hummingbirdN)")
    ap.add_argument("--id", type=int, default=1, help="vehicle id (1..254)")
    ap.add_argument("--airframe", default=str(DEFAULT_AIRFRAME), help="airframe TOML file")
    ap.add_argument("--path", required=True,
                    help="path or experiment to fly (onboard.guidance.paths); with --mavlink, the "
                         "default of parameter TDM_PATH, flown when a pilot says so")
    ap.add_argument("--mavlink", action="append", default=[], metavar="URL",
                    help="be a MAVLink autopilot on this link (repeatable): udp:HOST:PORT[/LOCAL_PORT], "
                         "udpin:HOST:PORT or serial:DEVICE:BAUD; the vehicle then waits on the ground for "
                         "a pilot instead of flying --path at once")
    ap.add_argument("--team", action="append", default=[], metavar="URL",
                    help="a MAVLink link to the other vehicles of a team (repeatable; this "
                         "vehicle's ODOMETRY every control step; theirs feed the formation and the separation guard)")
    ap.add_argument("--origin", default=None, metavar="LAT,LON,ALT",
                    help="geodetic origin of the mocap world (deg, deg, m AMSL; default PX4's SITL home "
                         "47.397742,8.545594,488)")
    ap.add_argument("--tlog", default=None, help="record every MAVLink packet of every link to this tlog")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="set a MAVLink parameter at boot (repeatable; docs/mavlink.md lists them)")
    ap.add_argument("--time-scale", type=float, default=1.0,
                    help="run the control clock this many times faster than the wall clock (SITL speed-up)")
    ap.add_argument("--controller", default="hinf-quat", help="controller name")
    ap.add_argument("--gains", required=True, help="gain table, e.g. path1")
    ap.add_argument("--iterations", type=int, default=None, metavar="N",
                    help="iLQR iterations per control step (the thesis flies 1 and 5; default: the gain table's)")
    ap.add_argument("--rate-hz", type=float, default=50.0, help="control-loop rate")
    ap.add_argument("--imu-period-ms", type=int, default=10, help="IMU stream period to subscribe")
    ap.add_argument("--duration-s", type=float, default=None,
                    help="exit this long after the path started (default: run until Ctrl-C)")
    ap.add_argument("--log", default=None, help="flight log CSV (estimate, reference, command)")
    ap.add_argument("--capture", default=None, help="record every link byte to this capture file")
    ap.add_argument("--summary", default=None, help="write a JSON summary (link counters, events) at exit")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="run the control loop at SCHED_FIFO priority N (1..99) once it starts, where "
                         "the system allows it (CAP_SYS_NICE); 0 = normal scheduling (default)")
    ap.add_argument("--clock", default="wall", metavar="wall|lockstep:PATH",
                    help="wall: the host's clock (default); lockstep:PATH: take simulated time from the "
                         "lock-step clock master listening on the Unix socket PATH (sim_vehicle clock)")
    args = ap.parse_args(argv)

    from onboard.links.simclock import parse_clock
    try:
        parse_clock(args.clock)
    except ValueError as exc:
        ap.error(str(exc))
    if not 1 <= args.id <= 254:
        ap.error("--id must be 1..254")
    if not 0.1 <= args.time_scale <= 20.0:
        ap.error("--time-scale must be 0.1..20")
    if not 0 <= args.rt_priority <= 99:
        ap.error("--rt-priority must be 0..99")
    autopilot = None
    try:
        node = build_node(args.id, args.airframe, args.path, args.controller, args.gains,
                          rate_hz=args.rate_hz, imu_period_ms=args.imu_period_ms, log_path=args.log,
                          mocap_object=args.mocap_object, auto_start=not args.mavlink,
                          controller_options={} if args.iterations is None else {"iterations": args.iterations})
        if args.mavlink or args.team:
            autopilot = build_autopilot(node, args.id, args.path, args.gains, args.origin, args.param)
            if not args.mavlink and autopilot.params.get("TDM_FOL_LEAD"):
                # a scenario run of a follower (no pilot): it follows from the start (FOLLOWING)
                node.core.follower = autopilot.follower_guidance()
        elif args.param:
            ap.error("--param needs --mavlink or --team (the parameters are the autopilot's)")
    except (ConfigError, KeyError, ValueError) as exc:
        print(f"onboard: {exc}", file=sys.stderr)
        return 2
    from onboard.links.simclock import SimClockError
    from onboard.links.transport import TransportError
    from onboard.process import run
    try:
        return run(node, args.vehicle, args.mocap, duration_s=args.duration_s, capture=args.capture, summary=args.summary,
                   log=lambda s: print(s, file=sys.stderr, flush=True), autopilot=autopilot,
                   mavlink_urls=tuple(args.mavlink), tlog=args.tlog, time_scale=args.time_scale,
                   team_urls=tuple(args.team), rt_priority=args.rt_priority,
                   clock=args.clock)
    except (TransportError, OSError, ValueError, SimClockError) as exc:
        print(f"onboard: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
