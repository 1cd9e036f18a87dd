"""`onboard`: the control-loop process of one vehicle.

    onboard --vehicle serial:/dev/pts/N:57600 --mocap udp:0.0.0.0:51001 \\
            --path path1 --controller hinf-quat --gains path1

The vehicle link is any transport of onboard.links.transport (`serial:PATH:BAUD` — a
pseudo-terminal of the SITL or the XBee on /dev/ttyUSB0 — or `udp:HOST:PORT`); the mocap
stream is the Vicon Tracker UDP object stream.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from onboard.config import ConfigError
from onboard.flight import FlightSettings
from onboard.model.airframe import DEFAULT_AIRFRAME, load_airframe


def build_node(vehicle_id: int, airframe_path, path_name: str, controller_name: str, gains: str,
               rate_hz: float = 50.0, imu_period_ms: int = 10, log_path: str | None = None,
               mocap_object: str | None = None, auto_start: bool = True, controller_options: dict | None = None,
               team=None, follower=None, command_mode: str = "thrust-torque", attitude_lead_s: float | None = None):
    """Everything one vehicle flies with; shared by the process and the in-process runner.

    `controller_options` replace fields of the gain record (e.g. {"iterations": 5} for iLQR).
    `command_mode`: "thrust-torque" or "attitude" (onboard.control.attitude_mode);
    `attitude_lead_s`: the attitude mode's lead on the LLP's lag (default AttitudeCommander's)."""
    from onboard.control.attitude_mode import check_command_mode
    from onboard.control import make_controller
    from onboard.guidance.paths import make_path
    from onboard.node import OnboardNode

    airframe = load_airframe(airframe_path)
    path = make_path(path_name)
    controller = make_controller(controller_name, airframe, gains, **(controller_options or {}))
    descent = make_controller("hinf-quat-attitude", airframe, descent_gains(controller_name, gains))
    lands = float(path.reference(path.duration_s).position_m[2]) <= 0.02
    settings = FlightSettings(control_rate_hz=rate_hz, imu_period_ms=imu_period_ms, land_at_end=lands,
                              auto_start=auto_start, command_mode=check_command_mode(command_mode))
    if auto_start:
        # a scenario run flies the thesis' experiment as written: its follower takes off and
        # lands with its leader (docs/formation.md §5; SCENARIO_PARAMS for --team runs)
        settings = dataclasses.replace(settings, min_altitude_m=0.0, leader_landing_action=2, disarm_land_s=-1.0)
    node = OnboardNode(vehicle_id, airframe, controller, path, flight_settings=settings,
                       descent_controller=descent, log_path=log_path, mocap_object=mocap_object,
                       team=team, follower=follower)
    if attitude_lead_s is not None:
        from onboard.control.attitude_mode import AttitudeCommander
        node.attitude_commander = AttitudeCommander(lead_s=attitude_lead_s)
    return node


def descent_gains(controller_name: str, gains: str) -> str:
    """The gain family of the mocap-loss descent, which holds the attitude with the H∞
    attitude law (3.15): the flying law's own family when it is an H∞ quaternion one (same
    attitude gains as in flight), the quoted attitude family otherwise."""
    from onboard.control.hinf_quat import FAMILIES
    return gains if controller_name.startswith("hinf-quat") and gains in FAMILIES else "attitude"


# The parameters of a scenario run (no pilot, `onboard --team` without --mavlink: `sim_vehicle fly
# --processes`): the thesis' formation experiments take the follower off and land it with its
# leader, so it follows the landing down, has no floor and no disarm on the floor while it waits
# there for the leader's climb (docs/formation.md §5). --param overrides them.
SCENARIO_PARAMS = (("TDM_FOL_MIN_ALT", 0.0), ("TDM_FOL_LDG_ACT", 2), ("COM_DISARM_LAND", -1.0))


def build_autopilot(node, sysid: int, path_name: str, gains: str, origin: str | None = None,
                    param_overrides=(), scenario_run: bool = False):
    """The MAVLink autopilot around a node; `origin` "LAT,LON,ALT" or None (PX4's SITL home);
    `param_overrides` "NAME=VALUE" strings, checked like a PARAM_SET (ValueError says why).
    `scenario_run`: no pilot (SCENARIO_PARAMS before the overrides)."""
    from onboard.guidance.paths import PATHS
    from onboard.links.mavlink.autopilot import DEFAULT_ORIGIN, MavlinkAutopilot
    from onboard.links.mavlink.frames import GeodeticOrigin
    from onboard.links.mavlink.params import set_from_text, tandem_parameters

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
    if scenario_run:
        for name, value in SCENARIO_PARAMS:
            params.set(name, value)
    from onboard.control.attitude_mode import COMMAND_MODES
    params.set("TDM_CMD_MODE", COMMAND_MODES.index(node.core.command_mode))
    set_from_text(params, param_overrides)
    return MavlinkAutopilot(node.core, sysid=sysid, origin=geo, params=params)


def _local_link(url: str) -> bool:
    """A serial link, or a UDP link whose every address is loopback (docs/signing.md)."""
    import ipaddress
    scheme, _, rest = url.partition(":")
    if scheme == "serial":
        return True
    if scheme not in ("udp", "udpin"):
        return False
    host = rest.partition("/")[0].rpartition(":")[0]
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="onboard", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicle", required=True, help="vehicle link: serial:PATH:BAUD or udp:HOST:PORT")
    ap.add_argument("--mocap", default="udp:0.0.0.0:51001", help="Vicon stream to listen on (udp:HOST:PORT)")
    ap.add_argument("--mocap-object", default=None, help="Vicon object name (default hummingbirdN)")
    ap.add_argument("--id", type=int, default=1, help="vehicle id (1..254)")
    ap.add_argument("--airframe", default=str(DEFAULT_AIRFRAME), help="airframe TOML file")
    ap.add_argument("--path", default=None,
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
    ap.add_argument("--gains", default=None, help="gain table, e.g. path1 (required unless --bench)")
    ap.add_argument("--bench", action="store_true",
                    help="the bench check before a first real flight (motors never started): link (ACKs, "
                         "IMU/STATUS rates, timesync, CRC errors), the IMU's signs by tilting the vehicle by "
                         "hand as prompted (against the Vicon pose with --mocap), the Vicon object; prints a "
                         "pass/fail table, exit 0 when all pass (docs/hardware.md)")
    ap.add_argument("--bench-no-signs", action="store_true", help="--bench without the hand-tilt sign test")
    ap.add_argument("--bench-no-mocap", action="store_true", help="--bench without a mocap stream")
    ap.add_argument("--bench-step-timeout-s", type=float, default=20.0, metavar="S",
                    help="--bench: how long to wait for each hand tilt (default 20 s)")
    ap.add_argument("--iterations", type=int, default=None, metavar="N",
                    help="iLQR iterations per control step (the thesis flies 1 and 5; default: the gain table's)")
    ap.add_argument("--command-mode", default="thrust-torque", choices=("thrust-torque", "attitude"),
                    help="what goes to the HLP: thrust-torque (CONTROL_THRUST_TORQUE, Tandem's extension "
                         "packet, the thesis' architecture) or attitude (CONTROL_LL to the LLP's own attitude "
                         "controller: the stock ETH asctec_hl firmware); parameter TDM_CMD_MODE in flight")
    ap.add_argument("--attitude-lead-s", type=float, default=None, metavar="S",
                    help="attitude mode: lead on the law's planned roll/pitch rates, 2*zeta/omega_n of the "
                         "LLP's attitude loop (default 0.2 s, the emulated LLP's; measure a real one, docs/hardware.md)")
    ap.add_argument("--rate-hz", type=float, default=50.0, help="control-loop rate")
    ap.add_argument("--imu-period-ms", type=int, default=10, help="IMU stream period to subscribe")
    ap.add_argument("--duration-s", type=float, default=None,
                    help="exit this long after the path started (default: run until Ctrl-C)")
    ap.add_argument("--log", default=None, help="flight log CSV (estimate, reference, command)")
    ap.add_argument("--capture", default=None, help="record every link byte to this capture file")
    ap.add_argument("--summary", default=None, help="write a JSON summary (link counters, events) at exit")
    ap.add_argument("--signing-key", default=None, metavar="FILE",
                    help="MAVLink 2 signing on every MAVLink link, team links included: sign with the key "
                         "of FILE (one line of 64 hex characters, mode 0600; `gcs signing keygen`) and refuse "
                         "unsigned messages (docs/signing.md)")
    ap.add_argument("--signing-state", default=None, metavar="FILE",
                    help="where the signing timestamps persist across restarts (default: next to the key, "
                         "KEYFILE.vehicleID.state)")
    ap.add_argument("--mavlink-unsigned", action="append", default=[], metavar="URL",
                    help="with --signing-key: a MAVLink link (like --mavlink) that also accepts unsigned "
                         "messages — a local serial/USB link (serial:...) or a loopback UDP link only")
    ap.add_argument("--record", default=None, metavar="FILE.mcap",
                    help="record every input and output of the flight software (vehicle link bytes, mocap, "
                         "MAVLink, control ticks) to an MCAP file for `onboard replay` (docs/recording.md)")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="run the control loop at SCHED_FIFO priority N (1..99) once it starts, where "
                         "the system allows it (CAP_SYS_NICE); 0 = normal scheduling (default)")
    ap.add_argument("--clock", default="wall", metavar="wall|lockstep:PATH",
                    help="wall: the host's clock (default); lockstep:PATH: take simulated time from the "
                         "lock-step clock master listening on the Unix socket PATH (sim_vehicle clock)")
    args = ap.parse_args(argv)

    if args.bench:
        return _bench(args)
    if args.path is None or args.gains is None:
        ap.error("the following arguments are required: " + ", ".join(
            n for n, v in (("--path", args.path), ("--gains", args.gains)) if v is None))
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
    signing = None
    if args.mavlink_unsigned and not args.signing_key:
        ap.error("--mavlink-unsigned needs --signing-key (without a key every link accepts unsigned)")
    if args.signing_state and not args.signing_key:
        ap.error("--signing-state needs --signing-key")
    for url in args.mavlink_unsigned:
        if not _local_link(url):
            ap.error(f"--mavlink-unsigned {url}: only a serial link or a loopback UDP link may accept "
                     f"unsigned messages")
    if args.signing_key:
        from onboard.links.mavlink.signing import SigningError, VehicleSigning
        state = args.signing_state or f"{args.signing_key}.vehicle{args.id}.state"
        try:
            signing = VehicleSigning.from_files(args.signing_key, state)
        except SigningError as exc:
            print(f"onboard: --signing-key: {exc.reason}", file=sys.stderr)
            return 2
    try:
        node = build_node(args.id, args.airframe, args.path, args.controller, args.gains,
                          rate_hz=args.rate_hz, imu_period_ms=args.imu_period_ms, log_path=args.log,
                          mocap_object=args.mocap_object, auto_start=not (args.mavlink or args.mavlink_unsigned),
                          controller_options={} if args.iterations is None else {"iterations": args.iterations},
                          command_mode=args.command_mode, attitude_lead_s=args.attitude_lead_s)
        if args.mavlink or args.team or args.mavlink_unsigned:
            piloted = bool(args.mavlink or args.mavlink_unsigned)
            autopilot = build_autopilot(node, args.id, args.path, args.gains, args.origin, args.param,
                                        scenario_run=not piloted)
            if not piloted and autopilot.params.get("TDM_FOL_LEAD"):
                # a scenario run of a follower (no pilot): it follows from the start (FOLLOWING)
                node.core.follower = autopilot.follower_guidance()
        elif args.param:
            ap.error("--param needs --mavlink or --team (the parameters are the autopilot's)")
        if args.record:
            from onboard.recording.wrappers import record_onboard
            node, autopilot = record_onboard(node, autopilot, args)
    except (ConfigError, KeyError, ValueError) as exc:
        print(f"onboard: {exc}", file=sys.stderr)
        return 2
    from onboard.links.simclock import SimClockError
    from onboard.links.transport import TransportError
    from onboard.process import run
    try:
        return run(node, args.vehicle, args.mocap, duration_s=args.duration_s, capture=args.capture, summary=args.summary,
                   log=lambda s: print(s, file=sys.stderr, flush=True), autopilot=autopilot,
                   mavlink_urls=tuple(args.mavlink) + tuple(args.mavlink_unsigned), tlog=args.tlog,
                   time_scale=args.time_scale, team_urls=tuple(args.team), rt_priority=args.rt_priority,
                   signing=signing, unsigned_urls=tuple(args.mavlink_unsigned), clock=args.clock)
    except (TransportError, OSError, ValueError, SimClockError) as exc:
        print(f"onboard: {exc}", file=sys.stderr)
        return 1


def _bench(args) -> int:
    import dataclasses

    from onboard.bench import BenchSettings, run_bench
    from onboard.links.transport import TransportError
    from onboard.node import mocap_object_name
    if not 0.5 <= args.bench_step_timeout_s <= 600:
        print("onboard: --bench-step-timeout-s must be 0.5..600", file=sys.stderr)
        return 2
    settings = dataclasses.replace(BenchSettings(), imu_period_ms=args.imu_period_ms,
                                   signs=not args.bench_no_signs, step_timeout_s=args.bench_step_timeout_s)
    try:
        return run_bench(args.vehicle, None if args.bench_no_mocap else args.mocap,
                         args.mocap_object or mocap_object_name(args.id), settings,
                         out=lambda s: print(s, flush=True))
    except (TransportError, OSError, ValueError) as exc:
        print(f"onboard: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
