"""A 1 % change of each HINF_* gain, replayed against a recording: is it caught, and how soon
after the first control tick (issue 13, "catches a change")?

    python benchmarks/replay_gain_sensitivity.py [tests/replay/golden/hinf-quat-path1.mcap] [--percent 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from onboard.links.mavlink.params import tandem_parameters  # noqa: E402
from onboard.recording.reader import read_recording  # noqa: E402
from onboard.recording.rebuild import Overrides  # noqa: E402
from onboard.recording.replay import Replay  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", nargs="?", default="tests/replay/golden/hinf-quat-path1.mcap")
    ap.add_argument("--percent", type=float, default=1.0)
    ap.add_argument("--family", default="path1", help="the gain family flown (the HINF_* defaults)")
    args = ap.parse_args()
    rec = read_recording(args.recording)
    table = tandem_parameters(args.family)
    worst = 0.0
    for name in table.names:
        if not name.startswith("HINF_"):
            continue
        value = table.get(name) * (1.0 + args.percent / 100.0)
        r = Replay(rec, Overrides(params=(f"{name}={value!r}",))).run()
        fd = r["first_divergence"]
        after = None if fd is None else fd["t_s"] - r["first_control_t_s"]
        worst = max(worst, after if after is not None else float("inf"))
        print(f"{name:14s} {table.get(name):10.5g} -> {value:10.5g}: "
              + ("NOT CAUGHT" if fd is None else
                 f"diverged at tick {fd['tick']} t={fd['t_s']:.3f} s ({after:.2f} s after the first control tick "
                 f"at {r['first_control_t_s']:.2f} s) on {fd['field']}; max |d thrust| {r['max_abs_diff']['thrust_n']:.3g} N"))
    print(f"latest first divergence after the first control tick: {worst:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
