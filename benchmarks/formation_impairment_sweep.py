"""Formation distance error against the quality of the MAVLink link between the vehicles.

    python benchmarks/formation_impairment_sweep.py [--scenario NAME] [--burst-s B] [--seeds N]
                                                    [--out DIR] [--json FILE]

Flies `sim_vehicle.flights.team.fly_team_in_process` (leader and follower, each its own plant,
firmware, serial link, Vicon and onboard node; the leader's ODOMETRY through an impaired
channel) for every combination of i.i.d. loss 0, 5, 15, 30 % and one-way delay 0, 100,
200 ms, `--seeds` times each (default 1), and prints the follower's distance error after
capture (RMSE, m) as a table — rows loss, columns delay — and writes a plot of it. With
`--burst-s` the losses come in Gilbert–Elliott bursts of that mean length (same long-run
loss). Requirement (the formation issue): with 15 % loss and 100 ms delay the distance RMSE
stays ≤ 0.10 m.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from sim_vehicle.links.impairment import Impairment  # noqa: E402
from sim_vehicle.experiments.scenario import load_scenario  # noqa: E402
from sim_vehicle.flights.team import fly_team_in_process  # noqa: E402

LOSSES = (0.0, 0.05, 0.15, 0.30)
DELAYS_MS = (0.0, 100.0, 200.0)
REQUIRED_M = 0.10     # at 15 % loss, 100 ms


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="hinf-quat-formation1")
    ap.add_argument("--burst-s", type=float, default=0.0)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--out", default="out/bench", help="directory of the plot")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    table = np.zeros((len(LOSSES), len(DELAYS_MS), args.seeds))
    timeouts = np.zeros_like(table)
    runs = [(i, j, k) for i in range(len(LOSSES)) for j in range(len(DELAYS_MS)) for k in range(args.seeds)]
    for i, j, k in tqdm(runs, desc="impairment sweep", unit="flight", disable=not sys.stderr.isatty()):
        imp = Impairment(loss=LOSSES[i], delay_ms=DELAYS_MS[j], burst_s=args.burst_s)
        r = fly_team_in_process(dataclasses.replace(sc, mavlink_link=imp), "nominal", seed=sc.seed + k).to_json()
        f = next(v["formation"] for v in r["vehicles"].values() if v["role"] == "follower")
        table[i, j, k] = f["distance_rmse_after_capture_m"]
        timeouts[i, j, k] = f["leader_timeouts"]
    mean = table.mean(axis=2)
    print(f"{sc.name}: follower distance error after capture, RMSE (m); i.i.d. loss" if args.burst_s == 0 else
          f"{sc.name}: follower distance error after capture, RMSE (m); loss in bursts of mean {args.burst_s:g} s")
    print("loss \\ delay " + "".join(f"{d:>10.0f} ms" for d in DELAYS_MS))
    for i, loss in enumerate(LOSSES):
        print(f"{loss * 100:>10.0f} %  " + "".join(f"{mean[i, j]:>13.4f}" for j in range(len(DELAYS_MS))))
    at = mean[LOSSES.index(0.15), DELAYS_MS.index(100.0)]
    print(f"requirement: 15 % loss, 100 ms → {at:.4f} m (≤ {REQUIRED_M} m: {'met' if at <= REQUIRED_M else 'NOT met'}); "
          f"leader timeouts in the sweep: {int(timeouts.sum())}")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    for j, d in enumerate(DELAYS_MS):
        ax.plot([x * 100 for x in LOSSES], mean[:, j], "o-", label=f"delay {d:.0f} ms")
    ax.axhline(REQUIRED_M, color="k", ls=":", lw=1, label="requirement at 15 %, 100 ms")
    ax.set_xlabel("loss (%)")
    ax.set_ylabel("distance error RMSE after capture (m)")
    ax.set_title(f"{sc.name}: formation vs link quality")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    plot = out / f"formation-impairment-{sc.name}.png"
    fig.savefig(plot, dpi=110)
    print(f"plot: {plot}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "scenario": sc.name, "burst_s": args.burst_s, "losses": LOSSES, "delays_ms": DELAYS_MS,
            "distance_rmse_after_capture_m": mean.tolist(), "leader_timeouts": timeouts.sum(axis=2).tolist()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
