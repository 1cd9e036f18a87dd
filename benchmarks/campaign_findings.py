"""The tables of docs/results.md's "shipped campaigns, full size", from a campaign's results.

    python benchmarks/campaign_findings.py out/formation-envelope
    python benchmarks/campaign_findings.py out/single-envelope

Reads DIR/results.parquet (`sim_vehicle sweep`) and prints, per law, what the report's
one-factor tables average away: for the formation envelope the success by loss for each loss
pattern and the distance error under i.i.d. loss; for the single-vehicle envelope the success
by push, and without a push the success over the plant's mass × inertia (three bins each)
with the RMSE of a plant within ±17 % of nominal.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_vehicle.experiments.campaign import read_results  # noqa: E402
from sim_vehicle.experiments.campaign_report import column  # noqa: E402


def _pct(mask: np.ndarray, of: np.ndarray) -> str:
    """The share of `mask` among the rows `of` selects, in %; a dash where it selects none."""
    return f"{100 * mask[of].mean():3.0f}" if of.any() else "  —"


def _cm(values: np.ndarray, of: np.ndarray, how=np.median) -> str:
    return f"{100 * how(values[of]):5.2f}" if of.any() else "    —"


def _cols(table, *names):
    return [column(table, n) for n in names]


def _distinct(values: np.ndarray) -> list:
    """The values a column takes, in their first order of appearance (laws) or sorted (numbers)."""
    seen = list(dict.fromkeys(values.tolist()))
    return seen if values.dtype.kind in "OUS" else sorted(seen)


def formation(table) -> None:
    law, status, loss, burst, err, sep = _cols(table, "scenario", "status", "link_loss", "link_burst_s",
                                               "worst_distance_max_error_after_capture_m", "min_separation_m")
    ok, laws, losses = status == "ok", _distinct(law), _distinct(loss)
    print("success % by link_loss (" + ", ".join(f"{x:g}" for x in losses) + ")")
    for name in laws:
        for b in _distinct(burst):
            m = (law == name) & (burst == b)
            cells = " ".join(_pct(ok, m & (loss == x)) for x in losses)
            print(f"  {name:22s} {'i.i.d.' if b == 0 else f'bursts {b:g} s':12s} {cells}")
    print("distance max error after capture under i.i.d. loss (cm): median / max; smallest separation (m)")
    for name in laws:
        m = (law == name) & (burst == 0)
        print(f"  {name:22s} {_cm(err, m)} / {_cm(err, m, np.max)}; separation {sep[law == name].min():.2f}")


def single(table) -> None:
    law, status, mass, inertia, push, rmse = _cols(table, "scenario", "status", "mass_factor", "inertia_factor",
                                                   "push_n", "worst_rmse_after_capture_m")
    ok, laws, pushes = status == "ok", _distinct(law), _distinct(push)
    print("success % (diverged %) by push_n (" + ", ".join(f"{p:g} N" for p in pushes) + ")")
    for name in laws:
        cells = []
        for p in pushes:
            m = (law == name) & (push == p)
            cells.append(f"{_pct(ok, m)} ({_pct(status == 'diverged', m)})")
        print(f"  {name:18s} " + "  ".join(cells))
    edges = [0.5, 5 / 6, 7 / 6, 1.5]
    bins = list(zip(edges, edges[1:]))
    label = " ".join(f"{a:.2f}-{b:.2f}" for a, b in bins)
    print(f"no push: success % over inertia (rows: {label}) x mass (columns, the same bins)")
    for name in laws:
        rows = []
        for a, b in bins:
            cells = []
            for c, d in bins:
                m = (law == name) & (push == 0) & (inertia >= a) & (inertia <= b) & (mass >= c) & (mass <= d)
                cells.append(_pct(ok, m))
            rows.append(" ".join(cells))
        print(f"  {name:18s} " + " | ".join(rows))
    near = (mass > 5 / 6) & (mass < 7 / 6) & (inertia > 5 / 6) & (inertia < 7 / 6)
    print("plant within ±17 %: median worst-axis RMSE after capture (cm) by push_n")
    for name in laws:
        cells = [_cm(rmse, (law == name) & near & (push == p)) for p in pushes]
        print(f"  {name:18s} " + " ".join(cells))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", help="a campaign's --out DIR")
    args = ap.parse_args(argv)
    table = read_results(args.dir)
    if "link_loss" in table.column_names:
        formation(table)
    elif "push_n" in table.column_names:
        single(table)
    else:
        print(f"{args.dir}: neither a formation (link_loss) nor a single-vehicle (push_n) envelope", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
