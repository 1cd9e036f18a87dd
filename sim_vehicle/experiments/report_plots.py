"""Figures of `sim_vehicle reproduce`, in the manner of the thesis' figures: every condition
of one scenario in one figure (Figures 3.2, 3.4–3.5, 5.4, 6.1–6.3 ...).

Path scenarios: the 3-D path beside x, y, z vs time, the desired path in black.
Formation: the team's 3-D paths, and the leader–follower distance vs time (one panel per path).
Attitude scenarios: q0..q3 vs time, the desired attitude in black. matplotlib Agg.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# The thesis' line styles in order: nominal red dotted, disturbed blue, +x% magenta dotted,
# −x% black dashed (Section 3.3.2's legend), then more if a figure has more runs.
STYLES = (("r", ":"), ("b", "-"), ("m", ":"), ("k", "--"), ("g", "-."), ("c", "-"), ("y", "--"))


def _style(i: int) -> dict:
    color, ls = STYLES[i % len(STYLES)]
    return {"color": color, "linestyle": ls, "lw": 1.4}


def _quaternion_in_reference_hemisphere(record) -> np.ndarray:
    q = record.truth[:, 6:10].copy()
    q[np.sum(q * record.ref_quaternion, axis=1) < 0] *= -1.0    # q ≡ −q: plot beside q_d
    return q


def _bounded(values: np.ndarray, limit: float) -> np.ndarray:
    """A diverging run would flatten every other curve: clip what is drawn (not what is reported)."""
    return np.clip(np.where(np.isfinite(values), values, np.nan), -limit, limit)


def write_group_figure(path: str | Path, title: str, kind: str, series: list[tuple[str, object]]) -> Path:
    """`series`: (label, FlightRecord) per condition; the first record's reference is drawn as desired."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ref = series[0][1]
    if kind == "attitude":
        fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
        for i, ax in enumerate(axes):
            ax.plot(ref.t_s, ref.ref_quaternion[:, i], "k-", lw=1.0, label="desired")
            for j, (label, rec) in enumerate(series):
                q = _quaternion_in_reference_hemisphere(rec)
                ax.plot(rec.t_s, _bounded(q[:, i], 1.0), label=label, **_style(j))
            ax.set_ylabel(f"q{i}")
            ax.grid(alpha=0.3)
        axes[0].legend(loc="best", fontsize=8)
        axes[0].set_title(f"{title}: quaternion components")
        axes[-1].set_xlabel("t (s)")
    else:
        fig = plt.figure(figsize=(13, 7))
        grid = fig.add_gridspec(3, 2, width_ratios=(1.1, 1.0))
        ax3 = fig.add_subplot(grid[:, 0], projection="3d")
        ax3.plot(*ref.ref_position_m.T, "k-", lw=1.2, label="desired")
        span = float(np.nanmax(np.abs(ref.ref_position_m))) + 2.0
        for j, (label, rec) in enumerate(series):
            ax3.plot(*_bounded(rec.truth[:, 0:3], span).T, label=label, **_style(j))
        ax3.set_xlabel("x (m)")
        ax3.set_ylabel("y (m)")
        ax3.set_zlabel("z (m)")
        ax3.set_title(f"{title}: path")
        ax3.legend(loc="upper left", fontsize=8)
        axes = [fig.add_subplot(grid[i, 1]) for i in range(3)]
        for i, (ax, name) in enumerate(zip(axes, "xyz")):
            ax.plot(ref.t_s, ref.ref_position_m[:, i], "k-", lw=1.0, label="desired")
            for j, (label, rec) in enumerate(series):
                ax.plot(rec.t_s, _bounded(rec.truth[:, i], span), label=label, **_style(j))
            ax.set_ylabel(f"{name} (m)")
            ax.grid(alpha=0.3)
        axes[0].set_title(f"{title}: positions")
        axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_team_figure(path: str | Path, title: str, series: list[tuple[str, object, object]]) -> Path:
    """The team's 3-D paths (Figures 4.2, 5.14, 6.8 ...): `series` = (label, leader record, follower
    record) per condition, one colour per condition, the leader thick, the follower thin, the
    leader's desired path in black."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(projection="3d")
    ref = series[0][1]
    ax.plot(*ref.ref_position_m.T, "k-", lw=1.0, label="leader desired")
    span = float(np.nanmax(np.abs(ref.ref_position_m))) + 4.0
    for j, (label, leader, follower) in enumerate(series):
        st = _style(j)
        ax.plot(*_bounded(leader.truth[:, 0:3], span).T, label=f"{label}: leader", **st)
        ax.plot(*_bounded(follower.truth[:, 0:3], span).T, label=f"{label}: follower",
                **dict(st, lw=0.8, alpha=0.75))
        ax.scatter(*follower.truth[0, 0:3], color=st["color"], marker="o", s=12)
        ax.scatter(*leader.truth[0, 0:3], color=st["color"], marker="^", s=16)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{title}: leader (thick) and follower (thin); start ▲ leader, ● follower")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_distance_figure(path: str | Path, title: str,
                          panels: list[tuple[str, float | None, list[tuple[str, np.ndarray, np.ndarray]]]]) -> Path:
    """The leader–follower distance vs time (Figures 4.8, 5.20, 6.14): one panel per path, every
    condition in it; `panels` = (panel title, desired d, [(label, t_s, distance_m)])."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 3.2 * len(panels)), squeeze=False)
    for ax, (name, desired, curves) in zip(axes[:, 0], panels):
        if desired is not None:
            ax.axhline(desired, color="k", lw=1.0, label=f"desired d = {desired:g} m")
        for j, (label, t, d) in enumerate(curves):
            top = 3.0 * (desired or float(np.nanmax(d)) or 1.0)
            ax.plot(t, _bounded(d, top), label=label, **_style(j))
        ax.set_ylabel("‖p_F − p_L‖ (m)")
        ax.set_title(f"{title}: {name}")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
