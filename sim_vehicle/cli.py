"""`sim_vehicle`: fly scenarios against the simulated Hummingbird.

    sim_vehicle fly SCENARIO_OR_TOML [--condition C] [--json FILE|-] [--plot DIR] [--processes]
    sim_vehicle serve SCENARIO_OR_TOML [--condition C] [--link pty|udp:HOST:PORT] [--mocap-port P]
                      [--vehicle-id ID] [--position-m=X,Y,Z] [--speedup K]
    sim_vehicle run -n N [--scenario NAME] [--condition C] [--speedup K] [--work-dir DIR]
    sim_vehicle refly FILE.mcap [--controller NAME] [--gains FAMILY] [--param NAME=VALUE ...] [--json FILE|-]
    sim_vehicle list
    sim_vehicle reproduce [--chapter 3|4|5|6|all] [--table T ...] [--scenario NAME ...] --out DIR [--json FILE]
                          [--jobs N | --workers N | --scheduler tcp://HOST:PORT]
    sim_vehicle sweep CAMPAIGN.toml --out DIR [--scheduler tcp://HOST:PORT | --workers N] [--resume]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys

from onboard.config import ConfigError


def _host_stall_note(v: dict) -> str:
    n = v.get("deadline_misses_host_stall")
    if n is None or not v.get("deadline_misses"):
        return ""
    return f" ({n} while the CPU stood still — host stalls, {v['deadline_misses'] - n} others)"


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return f"{v:.4f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.1e}"


def results_table(result_json: dict) -> str:
    """A readable table of one flight, with the thesis' values where it prints them."""
    from sim_vehicle.experiments.metrics import ERROR_KEYS
    from sim_vehicle.experiments.thesis_tables import thesis_values

    thesis = thesis_values(result_json["scenario"], result_json["condition"])
    lines = [f"{result_json['scenario']} / {result_json['condition']} / {result_json['controller']} "
             f"({result_json['run']}): {result_json['duration_s']:.1f} s flown in {result_json['wall_s']:.1f} s "
             f"(x{result_json['realtime_factor']:.1f} real time); caught at "
             f"{_fmt(result_json['caught_s'])} s"]
    for vid, v in result_json["vehicles"].items():
        header = f"{'':>6} {'RMSE':>9} {'thesis':>9} {'ratio':>7} {'RMSE>cap':>9} {'max>cap':>9} {'thesis max':>10}"
        lines.append(f"vehicle {vid} — errors (m for x, y, z); 'cap' = after {result_json['capture_s']:g} s capture")
        lines.append(header)
        for k in ERROR_KEYS + (("yaw_rad",) if "yaw_rad" in v["rmse"] else ()):
            t_rmse = thesis["rmse"].get(k)
            ratio = v["rmse"][k] / t_rmse if t_rmse else None
            lines.append(f"{k:>6} {_fmt(v['rmse'][k]):>9} {_fmt(t_rmse):>9} "
                         f"{(f'{ratio:.2f}' if ratio is not None else '—'):>7} "
                         f"{_fmt(v['rmse_after_capture'][k]):>9} {_fmt(v['max_abs_error_after_capture'][k]):>9} "
                         f"{_fmt(thesis['max'].get(k)):>10}")
        link = v["link"]
        lines.append(f"link: {link['frames_sent']} frames sent, {link['frames_bad']} bad, "
                     f"{link['command_timeouts']} command timeouts; missed control deadlines: "
                     f"{v.get('deadline_misses', 0)}" + _host_stall_note(v))
        if "control_step_ms" in v and v["control_step_ms"].get("steps"):
            c = v["control_step_ms"]
            lines.append(f"control step compute time: median {c['median']:.2f} ms, p99 {c['p99']:.2f} ms, "
                         f"max {c['max']:.2f} ms over {c['steps']} steps"
                         + (f"; onboard scheduled {v['onboard_scheduling']}" if "onboard_scheduling" in v else ""))
        if "formation" in v:
            f = v["formation"]
            lines.append(f"formation ({v['role']}): distance error after capture RMSE "
                         f"{_fmt(f['distance_rmse_after_capture_m'])} m, max {_fmt(f['distance_max_error_after_capture_m'])} m; "
                         f"position RMSE {_fmt(f['position_rmse_after_capture_m'])} m; captured at "
                         f"{_fmt(f['capture_time_s'])} s; leader timeouts {f['leader_timeouts']}")
        for rec in v.get("disturbance_recovery", []):
            lines.append(f"push {rec['magnitude_n']:+.1f} N along {rec['axis']} at {rec['start_s']:.2f} s: "
                         f"peak error {rec['peak_error_m']:.3f} m, back within 0.05 m after "
                         f"{_fmt(rec['recovery_s'])} s")
    hs = result_json.get("host_stalls")
    if hs is not None:
        cpus = ", ".join(f"CPU {c} {f['count']} ({f['stalled_s']:.2f} s, max {f['max_ms']:.0f} ms)"
                         for c, f in hs["cpus"].items())
        lines.append(f"host stalls over {hs['probed_s']:.0f} s (stall probe, {hs['probe_priority']}): {cpus}; "
                     f"whole machine {hs['machine']['count']} ({hs['machine']['stalled_s']:.2f} s)")
    if thesis["rmse"]:
        lines.append("thesis: the published figure for the same scenario and condition; ratio = Tandem / thesis. "
                     "See docs/results.md for how the two differ.")
    return "\n".join(lines)


def _progress_bar(total_s: float, label: str, enabled: bool):
    if not enabled:
        return None, lambda: None
    from tqdm import tqdm
    bar = tqdm(total=round(total_s), desc=label, unit="s", file=sys.stderr, leave=False)

    def update(t_s: float) -> None:
        bar.n = min(round(total_s), int(t_s))
        bar.refresh()
    return update, bar.close


def cmd_fly(args) -> int:
    from sim_vehicle.flights.team import fly_scenario_in_process
    from sim_vehicle.experiments.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    scenario.condition(args.condition)
    variant = _variant_factors(args)
    if variant and args.processes:
        # the processes read the scenario from its file: a variant would not reach them
        opts = ", ".join(f"--{o}" for o, factor, _t in VARIANT_OPTIONS if factor in variant)
        raise SystemExit(f"sim_vehicle fly: {opts} fly in process only (without --processes)")
    if "controller" in variant or "gains" in variant:
        variant["iterations"] = args.iterations    # for the law flown instead (variants.apply_factors)
    else:
        try:
            scenario = scenario.with_iterations(args.iterations)
        except ValueError as exc:
            raise SystemExit(f"sim_vehicle fly: --iterations: {exc}") from None
    scenario = scenario.with_command_mode(args.command_mode)
    from sim_vehicle.links.impairment import impairment_from_args
    try:
        scenario = dataclasses.replace(scenario, mavlink_link=impairment_from_args(args, base=scenario.mavlink_link))
    except ValueError as exc:
        raise SystemExit(f"sim_vehicle fly: {exc}") from None
    from sim_vehicle.experiments.variants import VariantError, apply_factors
    try:
        scenario = apply_factors(scenario, args.condition, variant)
    except VariantError as exc:
        opt = {factor: o for o, factor, _t in VARIANT_OPTIONS}.get(exc.factor, exc.factor.replace("_", "-"))
        raise SystemExit(f"sim_vehicle fly: --{opt}: {exc.reason}") from None
    show = not args.quiet and sys.stderr.isatty()
    if args.record and args.processes and args.clock == "wall":
        raise SystemExit("sim_vehicle fly: --record with --processes records on the lock-step clock (the "
                         "default); on --clock wall record the onboard process itself with `onboard ... --record`")
    speedup = args.speedup
    if args.processes and args.clock == "lockstep":
        if args.capture:
            raise SystemExit("sim_vehicle fly: --capture records the wall-clock links: use it with --clock wall")
        from sim_vehicle.flights.processes import fly_lockstep
        update, close = _progress_bar(scenario.duration_s, f"{scenario.name} (lock-step processes, sim s)", show)
        try:
            result = fly_lockstep(scenario, args.condition, seed=args.seed, progress=update, work_dir=args.work_dir,
                                  speedup=speedup, max_stall_s=args.max_stall_s, record=args.record)
        finally:
            close()
    elif args.processes:
        from sim_vehicle.flights.processes import fly_processes, fly_team_processes
        update, close = _progress_bar(scenario.duration_s + 5, f"{scenario.name} (processes, wall s)", show)
        try:
            if scenario.formation is not None:
                result = fly_team_processes(scenario, args.condition, seed=args.seed, progress=update,
                                            work_dir=args.work_dir)
            else:
                result = fly_processes(scenario, args.condition, seed=args.seed, progress=update,
                                       work_dir=args.work_dir, capture=args.capture)
        finally:
            close()
    else:
        update, close = _progress_bar(scenario.duration_s, f"{scenario.name} (sim s)", show)
        try:
            result = fly_scenario_in_process(scenario, args.condition, seed=args.seed, progress=update,
                                             record=args.record)
        finally:
            close()
    data = result.to_json()
    if args.plot:
        from sim_vehicle.experiments.plots import write_flight_plots
        for v in result.vehicles:
            write_flight_plots(v.record, args.plot, f"{scenario.name} / {args.condition}")
    if args.json == "-":
        json.dump(data, sys.stdout, indent=1)
        print()
    else:
        if args.json:
            from pathlib import Path
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            with open(args.json, "w") as fh:
                json.dump(data, fh, indent=1)
        print(results_table(data))
        if args.plot:
            print(f"plots: {args.plot}/")
    return 0


# `sim_vehicle fly` options of the campaign factors (sim_vehicle/experiments/variants.py), so
# that every row of a `sim_vehicle sweep` re-flies with one command.
VARIANT_OPTIONS = (("controller", "controller", str), ("gains", "gains", str),
                   ("duration-s", "duration_s", float), ("mass-factor", "mass_factor", float),
                   ("inertia-factor", "inertia_factor", float), ("push-n", "push_n", float),
                   ("torque-disturbance", "torque_disturbance", str), ("mocap-noise-m", "mocap_noise_m", float),
                   ("distance-m", "d_m", float), ("incidence-deg", "rho_deg", float),
                   ("bearing-deg", "sigma_deg", float))


def _variant_factors(args) -> dict:
    """The campaign factors given on the command line, checked against the campaign's ranges."""
    from sim_vehicle.experiments.campaign import FACTORS
    out = {}
    for opt, factor, _t in VARIANT_OPTIONS:
        v = getattr(args, factor, None)
        if v is None:
            continue
        spec = FACTORS[factor]
        if spec.kind == "float" and ((spec.lo is not None and (v <= spec.lo if spec.strict_lo else v < spec.lo))
                                     or (spec.hi is not None and v > spec.hi)):
            raise SystemExit(f"sim_vehicle fly: --{opt}: must be {'>' if spec.strict_lo else '>='} {spec.lo:g} "
                             f"and <= {spec.hi:g} (got {v:g})")
        out[factor] = v
    return out


def _add_variant_arguments(parser) -> None:
    g = parser.add_argument_group("campaign factors (the flight a `sim_vehicle sweep` row names)")
    helps = {"controller": "fly this controller instead of the scenario's (with --gains)",
             "gains": "its gain table",
             "duration_s": "the flight's length, s (longer than the scenario's capture_s)",
             "mass_factor": "x the condition's plant mass (truth only; the controller keeps the nominal model)",
             "inertia_factor": "x the condition's plant inertia",
             "push_n": "add the scenario's `disturbed` force pulses with this magnitude, N",
             "torque_disturbance": "none, d1 (3.27) or d2 (3.28) on the attitude",
             "mocap_noise_m": "Vicon position noise, m (1 sigma)",
             "d_m": "formation: every follower's distance d, m", "rho_deg": "formation: incidence rho, deg",
             "sigma_deg": "formation: bearing sigma, deg"}
    for opt, factor, typ in VARIANT_OPTIONS:
        kw = {"choices": ["none", "d1", "d2"]} if factor == "torque_disturbance" else {}
        g.add_argument("--" + opt, dest=factor, type=typ if typ is str else _finite, default=None,
                       metavar=factor.upper() if typ is not str or kw else "NAME", help=helps[factor], **kw)


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number (got {text!r})")
    return value


def cmd_sweep(args) -> int:
    if args.scheduler and args.workers:
        raise SystemExit("sim_vehicle sweep: --scheduler or --workers, not both")
    import os

    from sim_vehicle.experiments import fanout
    workers = args.workers or os.cpu_count() or 1
    # A LocalCluster's workers start importing now, beside this process' own imports and its
    # checks of the campaign file (docs/results.md "Scale"); a refused file stops them.
    with fanout.workers_prestarted("sim_vehicle.experiments.campaign",
                                   fanout.starts_local_cluster(workers, args.scheduler)):
        from sim_vehicle.experiments.campaign import SweepError, sweep
        try:
            s = sweep(args.campaign, args.out, workers=workers, scheduler=args.scheduler,
                      resume=args.resume, progress=not args.quiet and sys.stderr.isatty(),
                      announce=lambda m: print(m, flush=True))
        except SweepError as exc:
            print(f"sim_vehicle sweep: {exc}", file=sys.stderr)
            return 2
    fanout.skip_exit_collection()
    counts = ", ".join(f"{k} {v}" for k, v in s.counts.items() if v)
    print(f"{s.out}/results.parquet: {sum(s.counts.values())} of {s.total} flights ({counts}); flew {s.flown} "
          f"in {s.wall_s:.1f} s, {s.skipped} already there; client peak memory {s.peak_rss_mb:.0f} MB")
    if s.interrupted:
        print(f"interrupted: the finished flights are in {s.out}; `--resume` flies the rest", file=sys.stderr)
        return 130
    print(f"report: {s.out}/report.md")
    return 0


def cmd_serve(args) -> int:
    from sim_vehicle.experiments.scenario import load_scenario
    from sim_vehicle.flights.serve import serve

    from sim_vehicle.flights.serve import parse_faults
    scenario = load_scenario(args.scenario)
    scenario.condition(args.condition)
    try:
        faults = parse_faults(args.fault)
    except ValueError as exc:
        raise SystemExit(f"sim_vehicle serve: {exc}") from None
    if args.pty_fds is not None and args.link != "pty":
        print("sim_vehicle serve: --pty-fds is a pty link's (--link pty)", file=sys.stderr)
        return 2
    kind, address = args.clock
    if kind == "lockstep":
        if args.link != "pty":
            print("sim_vehicle serve: --clock lockstep serves a pty link (--link pty)", file=sys.stderr)
            return 2
        if args.capture or args.duration_s is not None:
            print("sim_vehicle serve: --capture and --duration-s are wall-clock options; on a lock-step clock "
                  "the master says when the flight ends", file=sys.stderr)
            return 2
        if faults or args.hand_tilt:
            print("sim_vehicle serve: --fault and --hand-tilt are bench-check aids of the wall-clock serve",
                  file=sys.stderr)
            return 2
        from sim_vehicle.flights.serve import serve_lockstep
        return serve_lockstep(scenario, args.condition, address, mocap_host=args.mocap_host,
                              mocap_port=args.mocap_port, truth_log=args.truth_log, summary=args.summary,
                              seed=args.seed, out=lambda s: print(s, flush=True), vehicle_id=args.vehicle_id,
                              position_m=args.position_m, pty_fds=args.pty_fds)
    return serve(scenario, args.condition, link=args.link, pty_fds=args.pty_fds, mocap_host=args.mocap_host, mocap_port=args.mocap_port,
                 truth_log=args.truth_log, capture=args.capture, summary=args.summary, seed=args.seed,
                 duration_s=args.duration_s, out=lambda s: print(s, flush=True),
                 vehicle_id=args.vehicle_id, position_m=args.position_m, speedup=args.speedup,
                 faults=faults, hand_tilt=args.hand_tilt)


def cmd_clock(args) -> int:
    """`sim_vehicle clock --listen PATH`: the lock-step master alone; the vehicles' serve and
    onboard processes join with --clock lockstep:PATH. A dead vehicle is removed; the clock
    ends when none is left, or at Ctrl-C."""
    from sim_vehicle.flights.lockstep import ClockMaster, LockstepError

    def say(s: str) -> None:
        print(f"sim_vehicle clock: {s}", file=sys.stderr, flush=True)
    try:
        master = ClockMaster(args.listen, speedup=args.speedup, max_stall_s=args.max_stall_s,
                             on_death="remove", log=say)
    except OSError as exc:
        say(f"cannot listen on {args.listen}: {exc}")
        return 2
    try:
        say(f"listening on {args.listen}; waiting for {args.n} vehicle(s)")
        master.accept(args.n, args.join_timeout_s)
        say(f"vehicles {master.vehicles()} joined; running "
            + ("as fast as they go" if args.speedup is None else f"at {args.speedup:g}x"))
        master.run()
        st = master.stats()
        say(f"done: {st['sim_s']:.2f} s simulated in {st['clock_wall_s']:.2f} s "
            f"(x{st['realtime_factor']:.1f}), {st['pauses']} pause(s), {st['paused_s']:.1f} s paused")
        return 0
    except LockstepError as exc:
        say(str(exc))
        return 1
    except KeyboardInterrupt:
        say("interrupted: stopping the participants")
        return 0
    finally:
        master.close()


def cmd_run(args) -> int:
    from sim_vehicle.flights.run import PortPlan, run_vehicles
    from sim_vehicle.experiments.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    scenario.condition(args.condition)
    ports = PortPlan(mocap=args.mocap_base_port, mavlink=args.mavlink_base_port,
                     mavlink_local=args.mavlink_local_base_port, gcs=args.gcs_port,
                     gcs_local=args.gcs_local_base_port)
    from sim_vehicle.links.impairment import impairment_from_args
    try:
        impairment = impairment_from_args(args, base=scenario.mavlink_link)
    except ValueError as exc:
        raise SystemExit(f"sim_vehicle run: {exc}") from None
    import os
    signing_key = None
    if args.signing_key:
        from onboard.links.mavlink.signing import SigningError, load_key_file
        try:
            load_key_file(args.signing_key)          # refused here, before anything starts
        except SigningError as exc:
            print(f"sim_vehicle run: --signing-key: {exc.reason}", file=sys.stderr)
            return 2
        signing_key = os.path.abspath(args.signing_key)
    elif args.unsigned_api:
        print("sim_vehicle run: --unsigned-api needs --signing-key", file=sys.stderr)
        return 2
    if args.clock == "wall" and args.speedup is None:
        print("sim_vehicle run: --speedup max needs --clock lockstep (a wall clock has no 'as fast as possible')",
              file=sys.stderr)
        return 2
    return run_vehicles(scenario, args.n, condition=args.condition, speedup=args.speedup,
                        work_dir=args.work_dir, ports=ports, params=tuple(args.param), impairment=impairment,
                        signing_key=signing_key, unsigned_api=args.unsigned_api, record_dir=args.record,
                        keep_going=args.keep_going, clock=args.clock, max_stall_s=args.max_stall_s)


def _position(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres (got {text!r})")
    return values


def _speedup(text: str):
    """--speedup: "max" (None: as fast as the processes allow) or a finite K > 0."""
    from onboard.links.simclock import parse_speedup
    try:
        return parse_speedup(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _clock(text: str):
    """--clock: ("wall", None) or ("lockstep", ADDRESS)."""
    from onboard.links.simclock import parse_clock
    try:
        return parse_clock(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"expected a positive number (got {text!r})")
    return value


def _pty_fds(text: str) -> tuple[int, int]:
    """--pty-fds: two open file descriptors, MASTER,SLAVE."""
    try:
        fds = tuple(int(v) for v in text.split(","))
    except ValueError:
        fds = ()
    if len(fds) != 2 or not all(_is_open(fd) for fd in fds):
        raise argparse.ArgumentTypeError(f"expected two open file descriptors MASTER,SLAVE (got {text!r})")
    return fds


def _is_open(fd: int) -> bool:
    import os
    try:
        os.fstat(fd)
    except (OSError, OverflowError, ValueError):
        return False
    return fd > 2


def _vehicle_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 254:
        raise argparse.ArgumentTypeError(f"expected a vehicle id 1..254 (got {text!r})")
    return value


def _iterations(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 1 <= n <= 50:
        raise argparse.ArgumentTypeError(f"must be 1..50, got {n}")
    return n


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 254:
        raise argparse.ArgumentTypeError(f"expected 1..254 vehicles (got {text!r})")
    return value


def _jobs(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive number of worker processes (got {text!r})")
    return value


def cmd_list(args) -> int:
    from sim_vehicle.experiments.scenario import available_scenarios, load_scenario
    for name in available_scenarios():
        sc = load_scenario(name)
        print(f"{name:22s} {sc.description}")
        print(f"{'':22s} conditions: {', '.join(sorted(sc.conditions))}")
    return 0


def cmd_reproduce(args) -> int:
    import shlex

    from sim_vehicle.experiments.reproduce import reproduce, select_formation, select_tables
    tables = select_tables(args.chapter, args.table, args.scenario)
    formation = select_formation(args.chapter, args.scenario, args.table)
    if not tables and not formation:
        named = ", ".join((args.table or []) + (args.scenario or []))
        raise SystemExit(f"sim_vehicle reproduce: no table or formation scenario of chapter {args.chapter} among {named}")
    # The report's "How to rerun" gives the command that makes this very report.
    words = ["sim_vehicle", "reproduce"]
    if args.chapter != "all":
        words += ["--chapter", args.chapter]
    for t in args.table or []:
        words += ["--table", t]
    for sc in args.scenario or []:
        words += ["--scenario", sc]
    words += ["--out", args.out] + (["--json", args.json] if args.json else [])
    command = shlex.join(words)
    data = reproduce(tables, args.out, args.json, jobs=args.jobs, scheduler=args.scheduler,
                     progress=not args.quiet and sys.stderr.isatty(), command=command, formation=formation)
    from sim_vehicle.experiments.fanout import skip_exit_collection
    skip_exit_collection()
    runs = data["runs"].values()
    bad = sum(r["status"] != "ok" for r in runs)
    print(f"{args.out}/report.md: tables {', '.join(tables) or 'none'}; formation scenarios {len(formation)}; {len(runs)} flights, {bad} failed or not available; "
          f"{len(data['flagged'])} cells outside [0.5, 2] x thesis; {data['meta']['wall_s']:.1f} s")
    if args.json:
        print(f"json: {args.json}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sim_vehicle", description="Tandem's simulated AscTec Hummingbird.")
    sub = ap.add_subparsers(dest="command", required=True)

    fly = sub.add_parser("fly", help="fly one scenario and report the thesis' figures")
    fly.add_argument("scenario", help="a scenario name (sim_vehicle list) or a TOML file")
    fly.add_argument("--condition", default="nominal", help="nominal, d1, d2, disturbed, plus30, minus30, ...")
    fly.add_argument("--json", default=None, metavar="FILE|-", help="write the results JSON (- for stdout)")
    fly.add_argument("--plot", default=None, metavar="DIR", help="write PNG plots to DIR")
    fly.add_argument("--processes", action="store_true",
                     help="real sim_vehicle and onboard processes over a pseudo-terminal, in real time")
    fly.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    fly.add_argument("--iterations", type=_iterations, default=None, metavar="N",
                     help="iLQR iterations per control step (the thesis flies 1 and 5)")
    fly.add_argument("--command-mode", default=None, choices=("thrust-torque", "attitude"),
                     help="every vehicle's command mode (default: the scenario's [controller] command_mode): "
                          "thrust-torque (CONTROL_THRUST_TORQUE) or attitude (CONTROL_LL, the LLP's own "
                          "attitude controller)")
    from sim_vehicle.links.impairment import add_impairment_arguments
    add_impairment_arguments(fly)      # --link-delay-ms ... : the MAVLink links between the vehicles
    _add_variant_arguments(fly)        # --mass-factor, --push-n, ... : a campaign row's factors
    fly.add_argument("--work-dir", default=None, help="--processes: keep the processes' logs here")
    fly.add_argument("--capture", action="store_true", help="--processes: record the serial link at both ends")
    fly.add_argument("--quiet", action="store_true", help="no progress bar")
    fly.add_argument("--record", default=None, metavar="FILE.mcap|DIR",
                     help="record the onboard node's every input and output to an MCAP file (a team: DIR, one "
                          "vehicle<ID>.mcap per vehicle); replay it with `onboard replay` (docs/recording.md)")
    fly.add_argument("--clock", default="lockstep", choices=["lockstep", "wall"],
                     help="--processes: lockstep (default: every process on one simulated clock, "
                          "deterministic, stalls only pause time) or wall (real time, with the stall probe)")
    fly.add_argument("--speedup", type=_speedup, default="max", metavar="K|max",
                     help="--processes --clock lockstep: max (default: as fast as the processes allow) or "
                          "K > 0 (simulated time paced at K times wall time)")
    fly.add_argument("--max-stall-s", type=_positive, default=30.0, metavar="S",
                     help="--clock lockstep: abort when a process has not answered for S s of wall time "
                          "(default 30; a warning after 2 s)")
    fly.set_defaults(func=cmd_fly)

    srv = sub.add_parser("serve", help="run one simulated vehicle in real time behind a pty and a Vicon stream")
    srv.add_argument("scenario", help="a scenario name or a TOML file (initial conditions, sensors, link)")
    srv.add_argument("--condition", default="nominal")
    srv.add_argument("--link", default="pty", help="pty (default) or udp:HOST:PORT")
    srv.add_argument("--pty-fds", type=_pty_fds, default=None, metavar="MASTER,SLAVE",
                     help="--link pty: serve the pseudo-terminal its launcher opened and passed down as these "
                          "two file descriptors (the launcher knows the link at once and starts the onboard "
                          "alongside, instead of after this process is up)")
    srv.add_argument("--mocap-host", default="127.0.0.1", help="where to send the Vicon stream")
    srv.add_argument("--mocap-port", type=int, default=51001)
    srv.add_argument("--truth-log", default=None, help="CSV log of the truth state at 100 Hz")
    srv.add_argument("--capture", default=None, help="record every link byte to this capture file")
    srv.add_argument("--summary", default=None, help="JSON counters at exit")
    srv.add_argument("--seed", type=int, default=None)
    srv.add_argument("--duration-s", type=float, default=None, help="stop after this much simulated time")
    srv.add_argument("--vehicle-id", type=_vehicle_id, default=None, metavar="ID",
                     help="serve this vehicle (the scenario's vehicle of that id, else its first one renamed); "
                          "also names the Vicon object hummingbird<ID>")
    srv.add_argument("--position-m", type=_position, default=None, metavar="X,Y,Z",
                     help="start position in m (x north, y west, z up) instead of the scenario's; "
                          "write --position-m=X,Y,Z when X is negative")
    srv.add_argument("--speedup", type=_positive, default=1.0, metavar="K",
                     help="run plant, firmware, link and Vicon at K times wall time (default 1; on a "
                          "lock-step clock the master paces)")
    srv.add_argument("--fault", action="append", default=[], metavar="FAULT",
                     help="test aid for the bench check (onboard --bench), repeatable: swap-roll-pitch, "
                          "no-imu-subscription, crc-errors=RATE, vicon-name=NAME")
    srv.add_argument("--hand-tilt", action="store_true",
                     help="test aid for the bench check: while resting with the motors off, a scripted hand "
                          "tilts the vehicle 25 deg right side down, nose down and nose left, 4 s apart from 3 s on")
    srv.add_argument("--clock", type=_clock, default="wall", metavar="wall|lockstep:PATH",
                     help="wall: real time (default); lockstep:PATH: run on the simulated time granted by the "
                          "lock-step clock master listening on the Unix socket PATH (sim_vehicle clock)")
    srv.set_defaults(func=cmd_serve)

    run = sub.add_parser("run", help="multi-vehicle SITL: N simulated vehicles with their onboard autopilots, "
                                     "until Ctrl-C")
    run.add_argument("-n", type=_count, default=1, metavar="N", help="number of vehicles (default 1)")
    run.add_argument("--scenario", default="sitl", help="scenario name or TOML file (default sitl)")
    run.add_argument("--condition", default="nominal")
    run.add_argument("--speedup", type=_speedup, default=1.0, metavar="K|max",
                     help="simulated time runs at K times wall time (default 1); max: as fast as the "
                          "processes go (lock-step only)")
    run.add_argument("--clock", default="lockstep", choices=["lockstep", "wall"],
                     help="lockstep (default): every process on one simulated clock paced at --speedup; "
                          "wall: each process on the host's clock")
    run.add_argument("--max-stall-s", type=_positive, default=30.0, metavar="S",
                     help="--clock lockstep: stop when a process has not answered for S s of wall time")
    run.add_argument("--work-dir", default=None, metavar="DIR",
                     help="logs and flight logs here (default: a fresh temporary directory)")
    run.add_argument("--mocap-base-port", type=int, default=51001, metavar="P",
                     help="vehicle i's Vicon stream goes to 127.0.0.1:P+i (default 51001)")
    run.add_argument("--mavlink-base-port", type=int, default=14540, metavar="P",
                     help="vehicle i's API MAVLink link talks to 127.0.0.1:P+i (default 14540)")
    run.add_argument("--mavlink-local-base-port", type=int, default=14580, metavar="P",
                     help="... from onboard's local port P+i (default 14580)")
    run.add_argument("--gcs-port", type=int, default=14550, metavar="P",
                     help="every vehicle's ground-station MAVLink link talks to 127.0.0.1:P (default 14550)")
    run.add_argument("--gcs-local-base-port", type=int, default=18570, metavar="P",
                     help="... from onboard's local port P+i (default 18570)")
    run.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                     help="a MAVLink parameter for every vehicle's autopilot at boot (repeatable)")
    run.add_argument("--signing-key", default=None, metavar="FILE",
                     help="MAVLink 2 signing: every vehicle signs every link with this key (also what the team "
                          "radio carries) and refuses unsigned messages; state next to the key (docs/signing.md)")
    run.add_argument("--unsigned-api", action="store_true",
                     help="with --signing-key: the API links (P+i, MAVSDK's) also accept unsigned messages — "
                          "the local-link exception; the ground-station links stay signed-only")
    run.add_argument("--record", default=None, metavar="DIR",
                     help="each onboard autopilot records its flight to DIR/vehicle<ID>.mcap (docs/recording.md)")
    run.add_argument("--keep-going", action="store_true",
                     help="a process that dies is reported and the others run on (default: stop them all)")
    add_impairment_arguments(run)      # the team radio between the vehicles (N > 1)
    run.set_defaults(func=cmd_run)

    rf = sub.add_parser("refly", help="re-fly a recording closed-loop: a SITL vehicle at its initial state, its "
                                      "ground-side inputs replayed against this code (docs/recording.md)")
    rf.add_argument("recording", help="an MCAP recording (sim_vehicle fly --record, onboard --record)")
    rf.add_argument("--controller", default=None, metavar="NAME", help="re-fly with this controller")
    rf.add_argument("--gains", default=None, metavar="FAMILY", help="re-fly with this gain family")
    rf.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="re-fly with this parameter changed (repeatable)")
    rf.add_argument("--scenario", default=None, metavar="NAME",
                    help="the vehicle to fly (default: the recording's scenario; a real flight's: sitl, at its "
                         "first Vicon pose)")
    rf.add_argument("--step-s", type=_positive, default=None, metavar="S", help="simulation step (default 1 ms)")
    rf.add_argument("--tolerance-m", type=_positive, default=0.05, metavar="M",
                    help="exit 0 when the 3-D RMSE is within this and the modes are the same (default 0.05)")
    rf.add_argument("--json", default=None, metavar="FILE|-", help="write the report JSON")
    rf.set_defaults(func=lambda a: __import__("sim_vehicle.flights.refly", fromlist=["main_refly"]).main_refly(a))
    clk = sub.add_parser("clock", help="a lock-step clock master for hand-started serve/onboard processes "
                                       "(each started with --clock lockstep:PATH)")
    clk.add_argument("--listen", required=True, metavar="PATH", help="the Unix socket to listen on")
    clk.add_argument("-n", type=_count, default=1, metavar="N",
                     help="start once N vehicles (a serve and an onboard each) have joined (default 1)")
    clk.add_argument("--speedup", type=_speedup, default=1.0, metavar="K|max",
                     help="simulated time paced at K times wall time (default 1), or max")
    clk.add_argument("--max-stall-s", type=_positive, default=30.0, metavar="S",
                     help="give up when a process has not answered for S s of wall time (default 30)")
    clk.add_argument("--join-timeout-s", type=_positive, default=300.0, metavar="S",
                     help="how long to wait for the N vehicles to join (default 300)")
    clk.set_defaults(func=cmd_clock)

    lst = sub.add_parser("list", help="list the scenarios and their conditions")
    lst.set_defaults(func=cmd_list)

    import os

    from sim_vehicle.experiments.thesis_tables import FORMATION, TABLES
    rep = sub.add_parser("reproduce", help="fly every flight behind the thesis' tables 3.2-6.2 and its formation "
                                           "figures and write a thesis-vs-Tandem report (report.md, figures, JSON)")
    rep.add_argument("--chapter", choices=["3", "4", "5", "6", "all"], default="all",
                     help="tables and formation results of this chapter (4: formation only)")
    formation_names = [sc for f in FORMATION.values() for sc in f.scenario_names]
    rep.add_argument("--scenario", action="append", default=None, choices=formation_names, metavar="NAME",
                     help="only this formation scenario (repeatable; alone: no table): " + ", ".join(formation_names))
    rep.add_argument("--table", action="append", default=None, choices=list(TABLES), metavar="T",
                     help=f"only this table (repeatable): {', '.join(TABLES)}")
    rep.add_argument("--out", required=True, metavar="DIR", help="report.md and the figures go here")
    rep.add_argument("--json", default=None, metavar="FILE", help="every number of the report, keyed as printed")
    rep.add_argument("--jobs", type=_jobs, default=os.cpu_count() or 1, metavar="N",
                     help="flights in parallel worker processes (default: one per CPU)")
    rep.add_argument("--workers", type=_jobs, dest="jobs", metavar="N",
                     help="the same as --jobs: N local Dask worker processes (1: in this process)")
    rep.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                     help="fly on this Dask cluster instead of local workers")
    rep.add_argument("--quiet", action="store_true", help="no progress bar")
    rep.set_defaults(func=cmd_reproduce)

    swp = sub.add_parser("sweep", help="fly a robustness campaign (a design of flights from a TOML file) on Dask "
                                       "and write results.parquet, campaign.json and report.md")
    swp.add_argument("campaign", help="the campaign file (schema: configs/campaigns/README.md)")
    swp.add_argument("--out", required=True, metavar="DIR", help="results.parquet, campaign.json, report.md go here")
    swp.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="a running Dask scheduler")
    swp.add_argument("--workers", type=_jobs, default=None, metavar="N",
                     help="a local Dask cluster of N worker processes (default: one per CPU; 1: in this process)")
    swp.add_argument("--resume", action="store_true", help="fly only the rows DIR does not hold yet")
    swp.add_argument("--quiet", action="store_true", help="no progress bar")
    swp.set_defaults(func=cmd_sweep)

    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"sim_vehicle: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - FlightError and friends: the reason, not a traceback
        from sim_vehicle.flights.runner import FlightError
        if isinstance(exc, FlightError):
            print(f"sim_vehicle: flight failed: {exc}", file=sys.stderr)
            return 1
        from onboard.recording.writer import RecordingError
        if isinstance(exc, RecordingError):
            print(f"sim_vehicle: {exc.reason}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
