"""DIR/report.md of a campaign (`sim_vehicle sweep`): what a control engineer reads first.

* the flights by status, per law (a law = the scenario, and the controller / iterations when
  swept);
* the envelope: per law and swept number factor, the success rate at each value (grid) or
  in each of up to 6 equal bins (sobol / lhs), and beside it the median and maximum of what
  each success test measured (the worst-axis RMSE, the follower's distance error; the
  median and minimum of the separation) — how far inside or past its limit the law is there;
* success maps over each pair of swept number factors (the `seed` replicate is averaged),
  one panel per law: success-map-A-B.png;
* the distribution of the worst position RMSE after capture (and of the follower's distance
  RMSE for formations) per law: rmse-distribution.png;
* the worst flights and every failing row with the `sim_vehicle fly …` command that re-flies it.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

BINS = 6
NOT_MAPPED = ("seed",)


def column(table, name):
    """A results column as an array: strings as objects, numbers as floats (nulls NaN); None
    when the table has no such column."""
    if name not in table.column_names:
        return None
    c = table.column(name)
    import pyarrow as pa
    if pa.types.is_string(c.type):
        return np.array(c.to_pylist(), dtype=object)
    return np.asarray(c.to_numpy(zero_copy_only=False), dtype=float)


def law_labels(table, swept: list[str]) -> np.ndarray:
    parts = [k for k in ("scenario", "controller", "gains", "iterations", "condition", "torque_disturbance")
             if k in swept and k in table.column_names]
    cols = [table.column(k).to_pylist() for k in parts]
    out = []
    for i in range(table.num_rows):
        bits = [str(cols[0][i])] if parts and parts[0] == "scenario" else []
        bits += [f"{k}={c[i]}" for k, c in zip(parts, cols) if k != "scenario"]
        out.append(" ".join(bits) or "all")
    return np.array(out, dtype=object)


def _levels(values: np.ndarray, is_range: bool, lo=None, hi=None):
    """(level index per row, level labels): distinct values, or BINS equal bins of a range."""
    if not is_range:
        levels = sorted(set(v for v in values.tolist() if not (isinstance(v, float) and math.isnan(v))))
        idx = np.array([levels.index(v) for v in values.tolist()])
        return idx, [f"{v:g}" for v in levels]
    edges = np.linspace(lo, hi, BINS + 1)
    idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, BINS - 1)
    return idx, [f"{edges[i]:.3g}–{edges[i + 1]:.3g}" for i in range(BINS)]


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.4f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"


def write_report(out: Path, meta: dict, table, summary, tested=()) -> Path:
    """`tested`: (results column, success key, limit, passes at or above it) of each success
    test (campaign.SUCCESS_COLUMNS): the envelope shows what each measured beside its rate."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    swept = list(meta["factors"])
    n = table.num_rows
    status = column(table, "status") if n else np.array([], dtype=object)
    ok = status == "ok"
    varied = [k for k in swept if isinstance(meta["factors"][k], dict) or len(meta["factors"][k]) > 1]
    laws = law_labels(table, varied) if n else np.array([], dtype=object)
    law_names = list(dict.fromkeys(laws.tolist()))
    ranges = {k: v for k, v in meta["factors"].items() if isinstance(v, dict)}
    numeric = [k for k in swept if k not in NOT_MAPPED and k in table.column_names
               and (k in ranges or (len(meta["factors"][k]) > 1
                                    and all(isinstance(x, (int, float)) for x in meta["factors"][k])))]
    lines = [f"# Campaign `{meta['name']}`", ""]
    if meta.get("description"):
        lines += [meta["description"], ""]
    lines += [f"{n} of {meta['flights']} flights in `results.parquet` ({meta['design']} design, seed {meta['seed']}; "
              f"success: {', '.join(f'{k} {v:g}' for k, v in meta['success'].items()) or 'none set'}; "
              f"diverged beyond {meta['diverged_m']:g} m). This run flew {summary.flown} in {summary.wall_s:.1f} s "
              f"wall ({summary.skipped} already there); the client's peak memory {summary.peak_rss_mb:.0f} MB.", "",
              "Campaign file: `" + Path(meta["file"]).name + "`; factors: "
              + "; ".join(f"`{k}` = {v}" for k, v in meta["factors"].items()), "",
              "## Flights by status", "",
              "| law | flights | " + " | ".join(("ok", "failed", "diverged", "error", "timeout")) + " | success |",
              "|---|---:|" + "---:|" * 6]
    for law in law_names:
        m = laws == law
        counts = [int(np.sum(status[m] == s)) for s in ("ok", "failed", "diverged", "error", "timeout")]
        lines.append(f"| {law} | {int(m.sum())} | " + " | ".join(map(str, counts))
                     + f" | {100.0 * counts[0] / max(1, m.sum()):.0f} % |")
    lines.append("")

    # -------- the envelope
    if numeric:
        lines += ["## Envelope: success rate by factor value", "",
                  "Each cell: the share of the law's flights at that value (over every other factor) that "
                  "passed the success test; below 100 % is where the law breaks.", ""]
    tested = [t for t in tested if t[0] in table.column_names]
    for k in numeric:
        vals = column(table, k)
        r = ranges.get(k)
        idx, labels = _levels(vals, r is not None, *(r["min"], r["max"]) if r else (None, None))
        lines += [f"### `{k}`", "", "| law | " + " | ".join(labels) + " |", "|---|" + "---:|" * len(labels)]
        for law in law_names:
            m = laws == law
            cells = []
            for j in range(len(labels)):
                mm = m & (idx == j)
                cells.append(f"{100.0 * ok[mm].mean():.0f} %" if mm.any() else "—")
            lines.append(f"| {law} | " + " | ".join(cells) + " |")
        lines.append("")
        for col, key, lim, at_least in tested:
            v = column(table, col).astype(float)
            # the extreme on the failing side: the largest error, the smallest separation
            worst, word = (np.min, "min") if at_least else (np.max, "max")
            lines += [f"`{col}` (the test: {key} {lim:g}), median / {word} of the law's flights at each value:", "",
                      "| law | " + " | ".join(labels) + " |", "|---|" + "---:|" * len(labels)]
            for law in law_names:
                cells = []
                for j in range(len(labels)):
                    x = v[(laws == law) & (idx == j)]
                    x = x[np.isfinite(x)]
                    cells.append(f"{_fmt(float(np.median(x)))} / {_fmt(float(worst(x)))}" if x.size else "—")
                lines.append(f"| {law} | " + " | ".join(cells) + " |")
            lines.append("")

    # -------- success maps
    figures = []
    for a, b in itertools.combinations(numeric, 2):
        va, vb = column(table, a), column(table, b)
        ra, rb = ranges.get(a), ranges.get(b)
        ia, la = _levels(va, ra is not None, *(ra["min"], ra["max"]) if ra else (None, None))
        ib, lb = _levels(vb, rb is not None, *(rb["min"], rb["max"]) if rb else (None, None))
        cols = min(len(law_names), 4)
        rows = math.ceil(len(law_names) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.2 * rows), squeeze=False)
        for ax, law in itertools.zip_longest(axes.flat, law_names):
            if law is None:
                ax.axis("off")
                continue
            grid = np.full((len(lb), len(la)), np.nan)
            for x in range(len(la)):
                for y in range(len(lb)):
                    mm = (laws == law) & (ia == x) & (ib == y)
                    if mm.any():
                        grid[y, x] = ok[mm].mean()
            ax.imshow(grid, origin="lower", cmap="RdYlGn", vmin=0.0, vmax=1.0, aspect="auto")
            for x in range(len(la)):
                for y in range(len(lb)):
                    if np.isfinite(grid[y, x]):
                        ax.text(x, y, f"{100 * grid[y, x]:.0f}", ha="center", va="center", fontsize=7)
            ax.set_xticks(range(len(la)), la, fontsize=6, rotation=45 if ra else 0)
            ax.set_yticks(range(len(lb)), lb, fontsize=6)
            ax.set_xlabel(a, fontsize=8)
            ax.set_ylabel(b, fontsize=8)
            ax.set_title(law, fontsize=8)
        fig.suptitle(f"{meta['name']}: success % over {a} × {b}", fontsize=9)
        fig.tight_layout()
        fn = f"success-map-{a}-{b}.png"
        fig.savefig(out / fn, dpi=110)
        plt.close(fig)
        figures.append(fn)
    if figures:
        lines += ["## Success maps", ""] + [f"![{fn}]({fn})" for fn in figures] + [""]

    # -------- RMSE distributions
    metrics = [("worst_rmse_after_capture_m", "worst position RMSE after capture (m)"),
               ("worst_distance_rmse_after_capture_m", "worst follower distance RMSE after capture (m)")]
    metrics = [(k, t) for k, t in metrics if k in table.column_names]
    if metrics and law_names:
        fig, axes = plt.subplots(1, len(metrics), figsize=(6.5 * len(metrics), 0.5 * len(law_names) + 2.2),
                                 squeeze=False)
        for ax, (k, title) in zip(axes.flat, metrics):
            v = column(table, k)
            data = [np.clip(v[(laws == law) & np.isfinite(v)], 1e-5, None) for law in law_names]
            ax.boxplot([d if d.size else [np.nan] for d in data], vert=False, whis=(5, 95))
            ax.set_yticks(range(1, len(law_names) + 1), law_names, fontsize=7)
            ax.set_xscale("log")
            for lim_key in ("rmse_after_capture_m", "distance_rmse_after_capture_m"):
                if lim_key in meta["success"] and k == "worst_" + lim_key:
                    ax.axvline(meta["success"][lim_key], color="r", ls="--", lw=1)
            ax.set_xlabel(title + " — whiskers 5–95 %, red: the success limit", fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "rmse-distribution.png", dpi=110)
        plt.close(fig)
        lines += ["## RMSE distributions", "", "![rmse-distribution.png](rmse-distribution.png)", "",
                  "| law | " + " | ".join(f"{k} median / p95 / max" for k, _ in metrics) + " |",
                  "|---|" + "---|" * len(metrics)]
        for law in law_names:
            cells = []
            for k, _ in metrics:
                v = column(table, k)[(laws == law)]
                v = v[np.isfinite(v)]
                cells.append(" / ".join(_fmt(float(x)) for x in (np.median(v), np.percentile(v, 95), v.max()))
                             if v.size else "—")
            lines.append(f"| {law} | " + " | ".join(cells) + " |")
        lines.append("")

    # -------- worst flights and the failing rows
    factor_cols = [k for k in swept if k in table.column_names]
    fcols = {k: table.column(k).to_pylist() for k in factor_cols}
    commands = table.column("command").to_pylist() if n else []
    errors = table.column("error").to_pylist() if n else []
    rownum = table.column("row").to_pylist() if n else []
    worst = column(table, "worst_rmse_after_capture_m") if "worst_rmse_after_capture_m" in table.column_names else None

    def describe(i):
        return ", ".join(f"{k}={fcols[k][i]:.4g}" if isinstance(fcols[k][i], float) else f"{k}={fcols[k][i]}"
                         for k in factor_cols)
    if worst is not None and n:
        order = sorted(range(n), key=lambda i: -(worst[i] if np.isfinite(worst[i]) else np.inf))[:10]
        lines += ["## The worst flights", "", "By worst position RMSE after capture (non-finite first).", "",
                  "| row | status | worst RMSE (m) | factors | re-fly |", "|---:|---|---:|---|---|"]
        for i in order:
            lines.append(f"| {rownum[i]} | {status[i]} | {_fmt(float(worst[i]))} | {describe(i)} | `{commands[i]}` |")
        lines.append("")
    failing = [i for i in range(n) if status[i] != "ok"]
    lines += [f"## Failing rows ({len(failing)})", "",
              "Each command re-flies its row exactly (the same results JSON; figures identical but the wall time).", ""]
    if failing:
        lines += ["| row | status | reason | factors | re-fly |", "|---:|---|---|---|---|"]
        for i in failing:
            reason = (errors[i] or "").replace("|", "\\|").replace("\n", " ")
            lines.append(f"| {rownum[i]} | {status[i]} | {reason} | {describe(i)} | `{commands[i]}` |")
    lines.append("")
    path = out / "report.md"
    tmp = path.with_suffix(".tmp")
    tmp.write_text("\n".join(lines))
    tmp.replace(path)
    return path
