"""`onboard replay` and `onboard capture-to-mcap`.

    onboard replay FILE.mcap [--param NAME=VALUE ...] [--gains FAMILY] [--controller NAME]
                   [--until T] [--report FILE.json] [--rate K] [--plot DIR] [--quiet]
    onboard capture-to-mcap IN.cap OUT.mcap [--time-base sim|unix]

`replay` exits 0 when every output is identical, 1 when they diverged, 2 when the file is
unreadable or not a recording (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from onboard.config import ConfigError
from onboard.recording.writer import RecordingError


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number (got {text!r})")
    return v


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a number (got {text!r})")
    return v


def _one_line(exc) -> str:
    """A refusal's reason on one line: a value the file holds may hold line breaks."""
    return str(exc).replace("\r", "\\r").replace("\n", "\\n")


def summary_line(report: dict) -> str:
    fd = report["first_divergence"]
    head = (f"{report['recording']}: {report['ticks_compared']} ticks, "
            f"{report['flight_s']:.1f} s replayed in {report['wall_s']:.2f} s (x{report['realtime_factor']:.0f})"
            + ("; truncated recording: compared what it holds" if report["truncated"] else ""))
    if report["identical"]:
        return head + ": identical"
    return (head + f": DIVERGED at tick {fd['tick']} t={fd['t_s']:.4f} s on {fd['channel']} field {fd['field']}: "
            f"recorded {fd['recorded']} replayed {fd['replayed']}; max |diff| "
            + ", ".join(f"{k} {v:.3g}" for k, v in report["max_abs_diff"].items()))


def replay_main(argv) -> int:
    from onboard.recording.rebuild import Overrides
    from onboard.recording.reader import read_recording
    from onboard.recording.replay import Replay, write_plots

    ap = argparse.ArgumentParser(prog="onboard replay", description="replay a flight recording through this "
                                 "code and compare every output (exit 0 identical, 1 diverged, 2 unreadable)")
    ap.add_argument("recording", help="an MCAP recording (onboard --record, sim_vehicle fly --record)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="replay with this parameter changed (repeatable; HINF_* also without an autopilot)")
    ap.add_argument("--gains", default=None, metavar="FAMILY", help="replay with this gain family")
    ap.add_argument("--controller", default=None, metavar="NAME", help="replay with this controller (what-if)")
    ap.add_argument("--until", type=_finite, default=None, metavar="T", help="stop after time T (s, recorded clock)")
    ap.add_argument("--report", default=None, metavar="FILE.json", help="write the report JSON here (- for stdout)")
    ap.add_argument("--rate", type=_positive, default=None, metavar="K",
                    help="replay at K times real time (default: as fast as possible)")
    ap.add_argument("--plot", default=None, metavar="DIR", help="plot recorded vs replayed commands into DIR")
    ap.add_argument("--quiet", action="store_true", help="no summary line")
    args = ap.parse_args(argv)
    try:
        rec = read_recording(args.recording)
    except RecordingError as exc:
        print(f"onboard replay: {_one_line(exc.reason)}", file=sys.stderr)
        return 2
    try:
        replay = Replay(rec, Overrides(args.controller, args.gains, tuple(args.param)), until_s=args.until,
                        rate=args.rate, keep_series=bool(args.plot))
    except (ConfigError, KeyError, ValueError, TypeError, RecordingError) as exc:
        # TypeError: a nested metadata field of another JSON type (the top level is checked by
        # rebuild.check_metadata): the file's fault, said in one line
        print(f"onboard replay: {args.recording}: cannot rebuild the node: {_one_line(exc)}", file=sys.stderr)
        return 2
    try:
        report = replay.run()
    except (KeyError, ValueError, TypeError) as exc:
        # a Tandem recording whose messages lack what replay needs: name it, no traceback
        print(f"onboard replay: {args.recording}: malformed recording: {type(exc).__name__}: {_one_line(exc)}",
              file=sys.stderr)
        return 2
    if args.plot:
        report["plots"] = write_plots(report, replay.series, args.plot)
    if args.report == "-":
        json.dump(report, sys.stdout, indent=1)
        print()
    elif args.report:
        from pathlib import Path
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        with open(args.report, "w") as fh:
            json.dump(report, fh, indent=1)
    if not args.quiet:
        print(summary_line(report), file=sys.stderr if args.report == "-" else sys.stdout)
    return 0 if report["identical"] else 1


def capture_to_mcap_main(argv) -> int:
    from onboard.recording.convert import capture_to_mcap
    ap = argparse.ArgumentParser(prog="onboard capture-to-mcap",
                                 description="convert a TNDMCAP link capture (--capture) to an MCAP recording "
                                             "of its bytes (/asctec/uplink and /asctec/downlink channels)")
    ap.add_argument("capture", help="a TNDMCAP file")
    ap.add_argument("out", help="the MCAP file to write")
    args = ap.parse_args(argv)
    try:
        n = capture_to_mcap(args.capture, args.out)
    except (RecordingError, ValueError, OSError) as exc:
        print(f"onboard capture-to-mcap: {exc}", file=sys.stderr)
        return 2
    print(f"{args.out}: {n} records")
    return 0
