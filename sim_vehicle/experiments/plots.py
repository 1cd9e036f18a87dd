"""Figures of one flight, in the manner of the thesis' Figures 3.4–3.11.

`write_flight_plots(record, out_dir, title)` writes PNGs: the 3-D path desired vs. flown,
positions vs. time, quaternion components, angular rates, thrust and torques, and rotor
speeds. matplotlib's Agg backend: no screen needed.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sim_vehicle.experiments.metrics import FlightRecord  # noqa: E402

RAD_S_TO_RPM = 60.0 / (2.0 * np.pi)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_flight_plots(record: FlightRecord, out_dir: str | Path, title: str) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = record.t_s
    x = record.truth
    written = []

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*record.ref_position_m.T, "k-", lw=1.2, label="desired")
    ax.plot(*x[:, 0:3].T, "r:", lw=1.5, label="flown")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{title}: path")
    ax.legend()
    written.append(_save(fig, out / "path_3d.png"))

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, name in enumerate("xyz"):
        axes[i].plot(t, record.ref_position_m[:, i], "k-", lw=1.2, label="desired")
        axes[i].plot(t, x[:, i], "r:", lw=1.5, label="flown")
        axes[i].set_ylabel(f"{name} (m)")
        axes[i].grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[0].set_title(f"{title}: positions")
    axes[-1].set_xlabel("t (s)")
    written.append(_save(fig, out / "positions.png"))

    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    q = x[:, 6:10].copy()
    q[np.sum(q * record.ref_quaternion, axis=1) < 0] *= -1.0   # q ≡ −q: plot in q_d's hemisphere
    qc = record.commanded_quaternion
    has_cmd = qc is not None and np.isfinite(qc).all() and not np.allclose(qc, record.ref_quaternion)
    if has_cmd:
        qc = qc.copy()
        qc[np.sum(qc * record.ref_quaternion, axis=1) < 0] *= -1.0
    for i in range(4):
        axes[i].plot(t, record.ref_quaternion[:, i], "k-", lw=1.2,
                     label="desired (path heading)" if has_cmd else "desired")
        if has_cmd:
            axes[i].plot(t, qc[:, i], "g--", lw=1.0, label="commanded q_d (x/y coupling)")
        axes[i].plot(t, q[:, i], "r:", lw=1.5, label="flown")
        axes[i].set_ylabel(f"q{i}")
        axes[i].grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[0].set_title(f"{title}: quaternion components")
    axes[-1].set_xlabel("t (s)")
    written.append(_save(fig, out / "quaternion.png"))

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, name in enumerate(("ω_x", "ω_y", "ω_z")):
        axes[i].plot(t, x[:, 10 + i], "b-", lw=1.0)
        axes[i].set_ylabel(f"{name} (rad/s)")
        axes[i].grid(alpha=0.3)
    axes[0].set_title(f"{title}: angular velocity (body)")
    axes[-1].set_xlabel("t (s)")
    written.append(_save(fig, out / "angular_rates.png"))

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    axes[0].plot(t, record.thrust_n, "k-", lw=1.0)
    axes[0].set_ylabel("thrust (N)")
    axes[0].grid(alpha=0.3)
    for i, name in enumerate(("τ_x", "τ_y", "τ_z")):
        axes[1].plot(t, record.torque_body_nm[:, i], lw=1.0, label=name)
    axes[1].set_ylabel("torque (N·m)")
    axes[1].legend(loc="best")
    axes[1].grid(alpha=0.3)
    axes[0].set_title(f"{title}: commanded thrust and torques")
    axes[-1].set_xlabel("t (s)")
    written.append(_save(fig, out / "thrust_torques.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    for i in range(4):
        ax.plot(t, x[:, 13 + i] * RAD_S_TO_RPM, lw=1.0, label=f"rotor {i + 1}")
    ax.set_ylabel("rotor speed (rpm)")
    ax.set_xlabel("t (s)")
    ax.set_title(f"{title}: rotor speeds")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    written.append(_save(fig, out / "rotor_speeds.png"))
    return written
