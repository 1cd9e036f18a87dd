"""``gcs``: the ground-station command line (a thin printing layer over ``gcs.Team``).

    gcs [--connect URL ...] [--sysid N[,N..]|all] [--timeout-s S] [--source-system N] COMMAND

Exit codes: 0 every selected vehicle accepted / the command succeeded; 1 a vehicle refused,
timed out or was not heard (one line per vehicle: ``vehicle N: refused (DENIED): reason``);
2 the request itself was invalid (command line, unknown path, bad mission file, unreadable
log) and nothing was sent; 130 interrupted by Ctrl-C (``watch`` and ``log record`` end with 0
on Ctrl-C, that being their normal end).
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import threading
import time
from typing import Callable

from gcs.errors import GcsError
from gcs.output import EXIT_FAIL, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from gcs.output import ProgressLine as _ProgressLine
from gcs.output import for_each as _for_each
from gcs.output import print_results as _print_results
from gcs.output import report_error as _report_error
from gcs.output import stop_on_signals

__all__ = ["main", "build_parser", "format_status_table"]

DEFAULT_URL = "udpin:0.0.0.0:14550"


# --------------------------------------------------------------------------------------
# argument parsing

def _sysid(text: str):
    if text.strip().lower() == "all":
        return None
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a system id 1..254 or 'all', got {text!r}")
    if not 1 <= v <= 254:
        raise argparse.ArgumentTypeError(f"system id must be 1..254, got {v}")
    return v


def _sysid_selection(text: str):
    """--sysid: None for 'all', else the named ids (N or N,N,..): naming them ends discovery as
    soon as each is heard, where 'all' waits out its settle window."""
    if text.strip().lower() == "all":
        return None
    ids = [_sysid(part) for part in text.split(",")]
    if None in ids:
        raise argparse.ArgumentTypeError(f"'all' cannot be part of a list, got {text!r}")
    return sorted(set(ids))


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}")
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def _altitude(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an altitude in metres, got {text!r}")
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"altitude must be a positive number of metres, got {text!r}")
    return v


def _source_system(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a system id 1..255, got {text!r}")
    if not 1 <= v <= 255:
        raise argparse.ArgumentTypeError(f"system id must be 1..255, got {v}")
    return v


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a UDP port 0..65535, got {text!r}")
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"port must be 0..65535 (0: a free one), got {v}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gcs", description="Ground station for a team of Tandem (PX4-like) vehicles.",
        epilog="Exit codes: 0 accepted, 1 refused / timed out / not heard, 2 invalid request.")
    p.add_argument("--connect", action="append", metavar="URL",
                   help=f"MAVLink link (repeatable; default {DEFAULT_URL}): udpin:HOST:PORT, "
                        "udpout:HOST:PORT, tcp:HOST:PORT, serial:DEVICE:BAUD")
    p.add_argument("--sysid", type=_sysid_selection, default=None, metavar="N[,N..]|all",
                   help="vehicle(s) to address (default all: every vehicle heard in the "
                        "discovery window; named ones: as soon as each is heard)")
    p.add_argument("--timeout-s", type=_positive, default=3.0, metavar="S",
                   help="discovery window: how long to wait for vehicle heartbeats (default 3)")
    p.add_argument("--source-system", type=_source_system, default=255, metavar="N",
                   help="our MAVLink system id (default 255)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing: sign every command, heartbeat and relayed message with the key of "
                        "FILE (64 hex characters, mode 0600) and drop unsigned telemetry (docs/signing.md)")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    sub.add_parser("status", help="one table row per vehicle")
    sub.add_parser("watch", help="the status table, refreshed every second until Ctrl-C")
    sub.add_parser("arm", help="arm (COMPONENT_ARM_DISARM 1)")
    d = sub.add_parser("disarm", help="disarm (COMPONENT_ARM_DISARM 0)")
    d.add_argument("--force", action="store_true", help="force (param2 = 21196), even in flight")

    def waitable(sp, what):
        sp.add_argument("--wait", action="store_true", help=f"wait until {what}")
        sp.add_argument("--wait-timeout-s", type=_positive, default=300.0, metavar="S",
                        help="give up waiting after S seconds (default 300)")

    t = sub.add_parser("takeoff", help="NAV_TAKEOFF")
    t.add_argument("alt", nargs="?", type=_altitude, metavar="ALT",
                   help="metres above home (default: the vehicle's MIS_TAKEOFF_ALT)")
    waitable(t, "at ALT (±0.2 m) in AUTO.LOITER")
    waitable(sub.add_parser("land", help="NAV_LAND"), "on the ground and disarmed")
    waitable(sub.add_parser("rtl", help="NAV_RETURN_TO_LAUNCH"), "on the ground and disarmed")
    sub.add_parser("hold", help="AUTO.LOITER (DO_SET_MODE 1, 4, 3)")
    f = sub.add_parser("fly", help="fly a thesis path / experiment by name (MAV_CMD_USER_1)")
    f.add_argument("path", metavar="PATH", help="name in onboard.guidance.paths.PATHS")
    waitable(f, "back in AUTO.LOITER")

    m = sub.add_parser("mission", help="mission upload / download / clear / start")
    msub = m.add_subparsers(dest="mission_command", metavar="ACTION", required=True)
    mu = msub.add_parser("upload", help="upload a QGC .plan, QGC WPL 110 or TOML mission")
    mu.add_argument("file", metavar="FILE")
    md = msub.add_parser("download", help="print or write the mission as QGC WPL 110 or a QGC .plan")
    md.add_argument("file", nargs="?", metavar="FILE")
    md.add_argument("--format", choices=("wpl", "plan"), default=None,
                    help="wpl (QGC WPL 110 text) or plan (QGC .plan JSON); default: plan for a FILE "
                         "ending in .plan, else wpl")
    msub.add_parser("clear", help="MISSION_CLEAR_ALL")
    ms = msub.add_parser("start", help="fly the uploaded mission from its first item (MISSION_START)")
    waitable(ms, "the mission is over (back in AUTO.LOITER)")

    pr = sub.add_parser("params", help="parameters")
    psub = pr.add_subparsers(dest="params_command", metavar="ACTION", required=True)
    pl = psub.add_parser("list", help="every parameter")
    pl.add_argument("--out", metavar="FILE", help="also write a QGC .params file")
    pg = psub.add_parser("get", help="one parameter")
    pg.add_argument("name", metavar="NAME")
    ps = psub.add_parser("set", help="set a parameter (type from the vehicle)")
    ps.add_argument("name", metavar="NAME")
    ps.add_argument("value", metavar="VALUE")

    _formation_parser(sub)
    se = sub.add_parser("session", help="a ground station that stays between commands: start / status / stop")
    sesub = se.add_subparsers(dest="session_command", metavar="ACTION", required=True)
    st = sesub.add_parser("start", help="start the background session (heartbeats; the other commands use it)")
    st.add_argument("--port", type=_port, default=0, metavar="N",
                    help="loopback UDP port for the commands (default: a free one)")
    sesub.add_parser("status", help="the session's pid, links and the vehicles it hears")
    sesub.add_parser("stop", help="stop the session (by its pid)")
    sv = sesub.add_parser("serve", help="the session process itself (what start runs in the background)")
    sv.add_argument("--port", type=_port, default=0)

    sg = sub.add_parser("signing", help="MAVLink 2 signing keys (docs/signing.md)")
    sgsub = sg.add_subparsers(dest="signing_command", metavar="ACTION", required=True)
    kg = sgsub.add_parser("keygen", help="write a new key file (mode 0600): random, or from a passphrase")
    kg.add_argument("file", metavar="FILE")
    kg.add_argument("--passphrase", action="store_true",
                    help="derive the key from a passphrase as MAVProxy's `signing setup` does (SHA-256); "
                         "asked on the terminal, or one line on stdin — never on the command line")
    kg.add_argument("--force", action="store_true", help="replace an existing FILE")

    lg = sub.add_parser("log", help="telemetry logs (.tlog)")
    lsub = lg.add_subparsers(dest="log_command", metavar="ACTION", required=True)
    lr = lsub.add_parser("record", help="every packet of the links into a .tlog")
    lr.add_argument("file", metavar="FILE.tlog")
    lr.add_argument("--duration-s", type=_positive, metavar="S", help="stop after S s")
    ls = lsub.add_parser("show", help="counts, time span, modes, STATUSTEXTs")
    ls.add_argument("file", metavar="FILE.tlog")
    ls.add_argument("--types", metavar="T,..", help="count only these message types")
    lp = lsub.add_parser("plot", help="PNG plots per vehicle")
    lp.add_argument("file", metavar="FILE.tlog")
    lp.add_argument("--out", required=True, metavar="DIR")
    return p


def _angle(text: str) -> float:
    from gcs.formation import parse_angle_deg
    try:
        return parse_angle_deg(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e))


def _distance(text: str) -> float:
    from gcs.formation import parse_distance_m
    try:
        return parse_distance_m(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e))


def _sysids(text: str) -> list[int]:
    from gcs.formation import parse_sysid_list
    try:
        return parse_sysid_list(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e))


def _non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}")
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return v


# options whose value may start with '-' (argparse would take "-15deg" for an option)
_SIGNED_OPTIONS = ("--rho", "--sigma")


def _join_signed_values(argv: list[str]) -> list[str]:
    """``--sigma -15deg`` → ``--sigma=-15deg`` (argparse only accepts plain negative numbers)."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in _SIGNED_OPTIONS and i + 1 < len(argv) and argv[i + 1][:2] not in ("--",) \
                and argv[i + 1].startswith("-") and len(argv[i + 1]) > 1 \
                and (argv[i + 1][1].isdigit() or argv[i + 1][1] == "."):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _formation_parser(sub) -> None:
    fm = sub.add_parser("formation", help="leader-follower formation: start / status / stop / relay",
                        description="Leader-follower formation (docs/formation.md). Angles take a "
                                    "deg or rad suffix; a bare number is degrees.")
    fsub = fm.add_subparsers(dest="formation_command", metavar="ACTION", required=True)
    st = fsub.add_parser("start", help="set TDM_FOL_* on the followers and switch them to "
                                       "AUTO.FOLLOW_TARGET")
    st.add_argument("--leader", type=_sysid, required=True, metavar="N", help="the leader's system id")
    st.add_argument("--followers", type=_sysids, required=True, metavar="N,..",
                    help="followers' system ids, in chain order")
    st.add_argument("--d", type=_distance, required=True, metavar="M",
                    help="distance d to the vehicle followed, metres (TDM_FOL_D)")
    st.add_argument("--rho", type=_angle, default=0.0, metavar="ANGLE",
                    help="incidence rho, > 0 below the leader (TDM_FOL_RHO; default 0)")
    st.add_argument("--sigma", type=_angle, default=0.0, metavar="ANGLE",
                    help="bearing sigma: 0 behind, -90deg left, 180deg ahead (TDM_FOL_SIG; default 0)")
    st.add_argument("--shape", choices=("star", "chain"), default="star",
                    help="star: all follow the leader (default); chain: each follows the previous")
    st.add_argument("--timeout-s", dest="leader_timeout_s", type=_positive, default=1.0, metavar="S",
                    help="leader silence before the follower holds (TDM_FOL_TO_S; default 1)")
    st.add_argument("--separation-m", type=_non_negative, default=0.8, metavar="M",
                    help="minimum distance to any vehicle (TDM_SEP_MIN; default 0.8)")
    ss = fsub.add_parser("status", help="desired and measured d / rho / sigma per follower")
    ss.add_argument("--followers", type=_sysids, metavar="N,..",
                    help="default: every vehicle whose TDM_FOL_LEAD is not 0")
    ss.add_argument("--watch", action="store_true", help="redraw every second until Ctrl-C")
    sp = fsub.add_parser("stop", help="AUTO.LOITER and TDM_FOL_LEAD 0 to the followers")
    sp.add_argument("--followers", type=_sysids, metavar="N,..",
                    help="default: every vehicle whose TDM_FOL_LEAD is not 0")
    rl = fsub.add_parser("relay", help="forward the leader's ODOMETRY to every other vehicle "
                                       "until Ctrl-C")
    rl.add_argument("--leader", type=_sysids, required=True, metavar="N[,..]",
                    help="vehicle(s) whose ODOMETRY to forward (a chain: every vehicle followed)")
    rl.add_argument("--rate-hz", type=_positive, default=50.0, metavar="HZ",
                    help="ODOMETRY rate asked of the leader and forwarded at most (default 50)")
    rl.add_argument("--duration-s", type=_positive, metavar="S", help="stop after S s")


# --------------------------------------------------------------------------------------
# output helpers

def _fmt(v, spec: str) -> str:
    if v is None:
        return "-"
    return format(v, spec)


_COLUMNS = [
    ("sys", 4, lambda s: str(s.sysid)),
    ("mode", 11, lambda s: s.mode),
    ("armed", 6, lambda s: "yes" if s.armed else "no"),
    ("landed", 10, lambda s: s.landed_state or "-"),
    ("north_m", 8, lambda s: _fmt(s.north_m, ".2f")),
    ("east_m", 8, lambda s: _fmt(s.east_m, ".2f")),
    ("down_m", 8, lambda s: _fmt(s.down_m, ".2f")),
    ("rel_alt_m", 9, lambda s: _fmt(s.rel_alt_m, ".2f")),
    ("roll_deg", 8, lambda s: _fmt(s.roll_deg, ".1f")),
    ("pitch_deg", 9, lambda s: _fmt(s.pitch_deg, ".1f")),
    ("yaw_deg", 8, lambda s: _fmt(s.yaw_deg, ".1f")),
    ("batt_v", 6, lambda s: _fmt(s.battery_v, ".2f")),
    ("batt_%", 6, lambda s: _fmt(s.battery_pct, ".0f")),
    ("link_%", 6, lambda s: _fmt(None if s.link_quality is None else 100 * s.link_quality, ".0f")),
    ("hb_age_s", 8, lambda s: _fmt(s.heartbeat_age_s, ".1f")),
    ("signed", 8, lambda s: s.signed or "-"),
    ("sig_rej", 7, lambda s: _fmt(s.signing_rejected, "d")),
]


def format_status_table(statuses) -> str:
    """The ``status`` table (header + one row per VehicleStatus)."""
    head = " ".join(f"{name:>{w}}" for name, w, _ in _COLUMNS)
    rows = [" ".join(f"{fn(s):>{w}}" for _, w, fn in _COLUMNS) for s in statuses]
    return "\n".join([head] + rows)


def _fmt_value(v) -> str:
    return str(v) if isinstance(v, int) else f"{v:.7g}"


# --------------------------------------------------------------------------------------
# commands

def _open_team(args):
    from gcs.team import Team
    urls = args.connect
    if not urls:
        # a running `gcs session` holds the ground-station port and keeps the heartbeat going:
        # go through it (gcs/session.py)
        from gcs.session import running_session
        session = running_session()
        urls = [session["client_url"]] if session is not None else [DEFAULT_URL]
    return Team(urls, source_system=args.source_system,
                signing_key=getattr(args, "signing_key_obj", None)).open()


def _load_signing_key(args) -> None:
    if args.signing_key:
        from onboard.links.mavlink.signing import SigningError, load_key_file
        try:
            args.signing_key_obj = load_key_file(args.signing_key)
        except SigningError as e:
            raise GcsError(f"--signing-key: {e.reason}", code="USAGE") from None


def _cmd_signing(args) -> int:
    """``gcs signing keygen FILE [--passphrase] [--force]``: prints where, never the key."""
    import getpass
    from onboard.links.mavlink.signing import SigningError, SigningKey, key_from_passphrase, write_key_file
    import secrets
    try:
        if args.passphrase:
            if sys.stdin.isatty():
                phrase = getpass.getpass("passphrase: ")
                if getpass.getpass("again: ") != phrase:
                    raise GcsError("the passphrases differ; nothing written", code="USAGE")
            else:
                phrase = sys.stdin.readline().rstrip("\r\n")
            key = key_from_passphrase(phrase)
        else:
            key = SigningKey(secrets.token_bytes(32))
        write_key_file(args.file, key, overwrite=args.force)
    except SigningError as e:
        raise GcsError(e.reason, code="USAGE") from None
    print(f"{args.file}: signing key {key.fingerprint} written (mode 0600)"
          + (" from the passphrase (MAVProxy: signing key PASSPHRASE)" if args.passphrase else ""))
    return EXIT_OK


def _cmd_session(args) -> int:
    from gcs import session
    sc = args.session_command
    _load_signing_key(args)          # `gcs --signing-key F session start`: a signing session
    if sc == "start":
        return session.start(args.connect or [DEFAULT_URL], port=args.port, source_system=args.source_system,
                             signing_key_file=args.signing_key)
    if sc == "stop":
        return session.stop()
    if sc == "status":
        return session.status()
    return session.serve(args.connect or [DEFAULT_URL], session.session_file(), port=args.port,
                         source_system=args.source_system, signing_key=getattr(args, "signing_key_obj", None))


def _select(team, args):
    return team.wait_for_vehicles(args.sysid, timeout_s=args.timeout_s)


def _path_index(name: str) -> int:
    from onboard.guidance.paths import PATHS
    names = list(PATHS)
    if name not in names:
        raise GcsError(f"unknown path {name!r} (known: {', '.join(names)})", code="USAGE")
    return names.index(name)


def _cmd_status(args, team) -> int:
    vehicles = _select(team, args)
    t_end = time.monotonic() + 1.5
    for v in vehicles:
        kinds = ("LOCAL_POSITION_NED", "ATTITUDE", "EXTENDED_SYS_STATE", "SYS_STATUS")
        if v.signed_state() not in (None, "no"):
            kinds += ("NAMED_VALUE_INT",)        # SIGN_REJ, 1 Hz from a signed vehicle
        for kind in kinds:
            v.wait_message(kind, max(0.0, t_end - time.monotonic()))
    print(format_status_table([v.status() for v in vehicles]))
    return EXIT_OK


def _cmd_watch(args, team) -> int:
    out = sys.stdout
    try:
        while True:
            vehicles = [v for s, v in team.vehicles.items()
                        if args.sysid is None or s in args.sysid]
            text = format_status_table([v.status() for v in vehicles])
            if not vehicles:
                text += f"\n(waiting for vehicles on {', '.join(team.urls)})"
            out.write("\x1b[H\x1b[2J" + time.strftime("%H:%M:%S  gcs watch  (Ctrl-C ends)\n")
                      + text + "\n")
            out.flush()
            time.sleep(1.0)
    except KeyboardInterrupt:
        return EXIT_OK


def _simple_command(action: str, fn: Callable):
    def run(args, team) -> int:
        vehicles = _select(team, args)
        return _print_results(_for_each(vehicles, fn), lambda s, _: f"vehicle {s}: {action} accepted")
    return run


def _waiting_command(args, team, action: str, command: Callable, wait: Callable | None) -> int:
    vehicles = _select(team, args)
    line = _ProgressLine()

    def run(v):
        result = command(v)
        if args.wait and wait is not None:
            wait(v, result, lambda text: line.update(v.sysid, text))
        return result

    results = _for_each(vehicles, run)
    line.end()
    done = "done" if args.wait else "accepted"
    return _print_results(results, lambda s, _: f"vehicle {s}: {action} {done}")


def _cmd_takeoff(args, team) -> int:
    def command(v):
        v.takeoff(args.alt)
        if args.wait:
            if args.alt is not None:
                return args.alt
            return float(v.param_get("MIS_TAKEOFF_ALT").value)
        return args.alt

    def wait(v, alt, progress):
        v.wait_takeoff(alt, timeout_s=args.wait_timeout_s, progress=progress)

    return _waiting_command(args, team, "takeoff", command, wait)


def _cmd_land(args, team) -> int:
    return _waiting_command(args, team, "land", lambda v: v.land(),
                            lambda v, _, pr: v.wait_landed(timeout_s=args.wait_timeout_s,
                                                           progress=pr))


def _cmd_rtl(args, team) -> int:
    return _waiting_command(args, team, "rtl", lambda v: v.rtl(),
                            lambda v, _, pr: v.wait_landed(timeout_s=args.wait_timeout_s,
                                                           progress=pr))


def _cmd_fly(args, team) -> int:
    index = args.path_index
    return _waiting_command(args, team, f"fly {args.path}", lambda v: v.fly_path(index),
                            lambda v, _, pr: v.wait_path_done(timeout_s=args.wait_timeout_s,
                                                              progress=pr))


def _progress_bars(vehicles, unit: str):
    from tqdm import tqdm
    bars = {v.sysid: tqdm(total=0, desc=f"vehicle {v.sysid}", unit=unit, position=i,
                          leave=True, file=sys.stderr, dynamic_ncols=True)
            for i, v in enumerate(vehicles)}
    lock = threading.Lock()

    def progress_for(sysid):
        def progress(done, total):
            with lock:
                bar = bars[sysid]
                if bar.total != total:
                    bar.total = total
                bar.n = done
                bar.refresh()
        return progress

    def close():
        for bar in bars.values():
            bar.close()
    return progress_for, close


def _cmd_mission(args, team) -> int:
    action = args.mission_command
    vehicles = _select(team, args)
    if action == "clear":
        return _print_results(_for_each(vehicles, lambda v: v.mission_clear()),
                              lambda s, _: f"vehicle {s}: mission cleared")
    if action == "start":
        return _waiting_command(args, team, "mission start", lambda v: v.mission_start(),
                                lambda v, _, pr: v.wait_path_done(timeout_s=args.wait_timeout_s,
                                                                  progress=pr))
    if action == "upload":
        plan = args.plan
        progress_for, close = _progress_bars(vehicles, "item")

        def upload(v):
            if plan.needs_home:
                home = v.home_position()
                items = plan.resolve(home.lat_deg, home.lon_deg, home.alt_amsl_m)
            else:
                items = plan.resolve()
            v.mission_upload(items, progress=progress_for(v.sysid))
            return len(items)
        try:
            results = _for_each(vehicles, upload)
        finally:
            close()
        return _print_results(results, lambda s, n: f"vehicle {s}: mission of {n} items uploaded")
    # download
    from gcs.mission_file import format_qgc_plan, format_qgc_wpl
    fmt = args.format or ("plan" if args.file and str(args.file).lower().endswith(".plan") else "wpl")
    writer = format_qgc_plan if fmt == "plan" else format_qgc_wpl
    progress_for, close = _progress_bars(vehicles, "item") if args.file else (lambda s: None, lambda: None)

    def download(v):
        items = v.mission_download(progress=progress_for(v.sysid))
        try:
            h = v.home_position(timeout_s=1.5)
            home = (h.lat_deg, h.lon_deg, h.alt_amsl_m)
        except GcsError:
            home = None
        return items, writer(items, home)
    try:
        results = _for_each(vehicles, download)
    finally:
        close()

    def ok(sysid, value):
        items, text = value
        if not args.file:
            return (f"# vehicle {sysid}: {len(items)} items\n" if len(vehicles) > 1 else "") + text.rstrip("\n")
        path = pathlib.Path(args.file)
        if len(vehicles) > 1:
            path = path.with_name(f"{path.stem}-{sysid}{path.suffix}")
        path.write_text(text)
        return f"vehicle {sysid}: {len(items)} items written to {path}"
    return _print_results(results, ok)


def _cmd_params(args, team) -> int:
    action = args.params_command
    vehicles = _select(team, args)
    if action == "get":
        return _print_results(
            _for_each(vehicles, lambda v: v.param_get(args.name)),
            lambda s, p: f"vehicle {s}: {p.name} = {_fmt_value(p.value)} ({p.type_name})")
    if action == "set":
        return _print_results(
            _for_each(vehicles, lambda v: v.param_set(args.name, args.value)),
            lambda s, p: f"vehicle {s}: {p.name} = {_fmt_value(p.value)} ({p.type_name}) set")
    progress_for, close = _progress_bars(vehicles, "param")
    try:
        results = _for_each(vehicles, lambda v: v.param_list(progress=progress_for(v.sysid)))
    finally:
        close()
    if args.out:
        lines = ["# Onboard parameters (gcs params list)", "#",
                 "# Vehicle-Id Component-Id Name Value Type"]
        for sysid, (ok, params) in sorted(results.items()):
            if ok:
                lines += [f"{sysid}\t1\t{p.name}\t{_fmt_value(p.value)}\t{p.mav_type}" for p in params]
        pathlib.Path(args.out).write_text("\n".join(lines) + "\n")

    def ok(sysid, params):
        width = max((len(p.name) for p in params), default=4)
        rows = [f"vehicle {sysid}: {len(params)} parameters"]
        rows += [f"  {p.name:<{width}}  {_fmt_value(p.value):>14}  {p.type_name}" for p in params]
        if args.out:
            rows.append(f"  (written to {args.out})")
        return "\n".join(rows)
    return _print_results(results, ok)


def _cmd_log(args) -> int:
    action = args.log_command
    if action == "show":
        from gcs.tlogview import summarize_tlog
        types = args.types.split(",") if args.types else None
        s = summarize_tlog(args.file, types)
        print(f"{s.path}: {s.packets} packets, {s.duration_s:.1f} s "
              f"({time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(s.t_first_unix_s))} .. "
              f"{time.strftime('%H:%M:%S', time.localtime(s.t_last_unix_s))})")
        print("messages per type:")
        for k, n in s.counts_by_type.items():
            print(f"  {k:<28} {n:>8}")
        print("messages per system:")
        for sysid, n in s.counts_by_system.items():
            print(f"  system {sysid:<3} {n:>8}")
        print("modes seen:")
        for sysid, modes in s.modes_by_system.items():
            print(f"  system {sysid}: {' -> '.join(modes)}")
        print(f"STATUSTEXT ({len(s.statustexts)}):")
        for st in s.statustexts:
            t = st.t_unix_s - s.t_first_unix_s
            print(f"  {t:8.2f} s  system {st.sysid}  {st.severity:<9} {st.text}")
        return EXIT_OK
    if action == "plot":
        from gcs.tlogview import plot_tlog
        for f in plot_tlog(args.file, args.out):
            print(f)
        return EXIT_OK
    return None      # record: needs links


def _cmd_log_record(args, team) -> int:
    from onboard.links.mavlink.tlog import TlogWriter
    path = pathlib.Path(args.file)
    try:
        writer = TlogWriter(path)
    except (OSError, ValueError) as e:
        raise GcsError(f"{path}: cannot write: {e}", code="USAGE") from None
    count = [0]
    lock = threading.Lock()

    def listener(buf, t_unix):
        with lock:
            writer.write(buf, t_unix)
            count[0] += 1
    team.add_packet_listener(listener)
    t0 = time.monotonic()
    line = _ProgressLine()
    stop = threading.Event()
    try:
        # Ctrl-C is this command's normal end: it sets `stop` (never a KeyboardInterrupt inside
        # the progress line's or the writer's lock), then the tlog is closed and synced
        with stop_on_signals(stop):
            while not stop.wait(0.2) and (args.duration_s is None or time.monotonic() - t0 < args.duration_s):
                line.update(0, f"{count[0]} packets, {len(team.vehicles)} vehicles, "
                               f"{time.monotonic() - t0:.0f} s")
    finally:
        team.remove_packet_listener(listener)
        with lock:
            writer.close()
        line.end()
    print(f"{count[0]} packets written to {path}")
    return EXIT_OK


def _cmd_formation(args, team) -> int:
    from gcs import formation
    return {"start": formation.cmd_start, "status": formation.cmd_status,
            "stop": formation.cmd_stop, "relay": formation.cmd_relay}[args.formation_command](args, team)


_LINK_COMMANDS = {
    "status": _cmd_status,
    "watch": _cmd_watch,
    "arm": _simple_command("arm", lambda v: v.arm()),
    "hold": _simple_command("hold", lambda v: v.hold()),
    "takeoff": _cmd_takeoff,
    "land": _cmd_land,
    "rtl": _cmd_rtl,
    "fly": _cmd_fly,
    "mission": _cmd_mission,
    "params": _cmd_params,
    "formation": _cmd_formation,
}


def _validate(args) -> None:
    """Checks made before any link is opened (GcsError USAGE → exit 2, nothing sent)."""
    if args.command == "formation":
        from gcs.formation import formation_plan
        if args.formation_command == "start":
            args.formation_plan = formation_plan(
                args.leader, args.followers, shape=args.shape, distance_m=args.d,
                incidence_deg=args.rho, bearing_deg=args.sigma,
                timeout_s=args.leader_timeout_s, separation_m=args.separation_m)
        elif args.formation_command == "relay":
            ids = args.leader
            dupes = sorted({i for i in ids if ids.count(i) > 1})
            if dupes:
                raise GcsError(f"duplicate leaders: {', '.join(map(str, dupes))}", code="USAGE")
            args.relay_leaders = ids
        elif args.followers is not None:
            ids = args.followers
            dupes = sorted({i for i in ids if ids.count(i) > 1})
            if dupes:
                raise GcsError(f"duplicate followers: {', '.join(map(str, dupes))}", code="USAGE")
    elif args.command == "fly":
        args.path_index = _path_index(args.path)
    elif args.command == "mission" and args.mission_command == "upload":
        from gcs.mission_file import load_mission
        args.plan = load_mission(args.file)
    elif args.command == "params" and args.params_command in ("get", "set"):
        if not args.name or len(args.name) > 16 or not args.name.isascii():
            raise GcsError(f"parameter name {args.name!r} must be 1..16 ASCII characters",
                           code="USAGE")


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(_join_signed_values(list(sys.argv[1:] if argv is None else argv)))
    except SystemExit as e:                 # argparse: 0 for --help, 2 for errors
        return int(e.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        _validate(args)
        if args.command == "signing":
            return _cmd_signing(args)
        if args.command == "session":
            return _cmd_session(args)
        _load_signing_key(args)
        if args.command == "log":
            code = _cmd_log(args)
            if code is not None:
                return code
        team = _open_team(args)
        try:
            if args.command == "disarm":
                force = args.force
                return _simple_command("disarm", lambda v: v.disarm(force))(args, team)
            if args.command == "log":
                return _cmd_log_record(args, team)
            return _LINK_COMMANDS[args.command](args, team)
        finally:
            team.close()
    except GcsError as e:
        print(_report_error(e), file=sys.stderr)
        return EXIT_USAGE if e.code == "USAGE" else EXIT_FAIL
    except KeyboardInterrupt:
        print("gcs: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
