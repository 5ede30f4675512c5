"""Figures 3-6 of the paper, drawn from a run's time series (plotting only reads results)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from qukf import quaternion as qt
from qukf.experiments.metrics import key

Array = NDArray[np.float64]
DPI = 110
# The paper-mode estimates are an order of magnitude noisier: drawn first, thin and light, so
# that the coupled ones stay visible; each QUKF is drawn over its EKF, which it nearly equals.
STYLE = {
    "ekf-paper": {"color": "tab:orange", "ls": "-", "lw": 0.5, "alpha": 0.55, "zorder": 1},
    "qukf-paper": {"color": "tab:green", "ls": "-", "lw": 0.5, "alpha": 0.55, "zorder": 2},
    "ekf-coupled": {"color": "tab:red", "ls": "-", "lw": 1.4, "zorder": 3},
    "qukf-coupled": {"color": "tab:blue", "ls": "--", "lw": 1.0, "zorder": 4},
}
TRUTH: dict[str, Any] = {"color": "k", "lw": 1.2, "label": "truth", "zorder": 5}
MEAS: dict[str, Any] = {"color": "0.65", "lw": 0.5, "label": "measured"}


def _style(name: str) -> dict[str, Any]:
    return {"lw": 0.9, "label": name, **STYLE.get(name, {})}


def draw_order(names: Sequence[str]) -> list[str]:
    """``names`` in the order they are drawn (see :data:`STYLE`); unknown names last."""
    rank = list(STYLE)
    return sorted(names, key=lambda n: rank.index(n) if n in rank else len(rank))


def _legend(fig: Figure) -> None:
    handles, labels = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), frameon=False)
    fig.tight_layout(rect=(0, 0.04, 1, 1))


def fig3_trajectory(ts: Mapping[str, Array], names: Sequence[str], path: Path) -> None:
    """3-D path of the payload with the human's force as arrows (paper Fig. 3)."""
    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    r = ts["r_true"]
    ax.plot(r[:, 0], r[:, 1], r[:, 2], **TRUTH)
    if names:
        re = ts[f"{key(names[0])}_r"]
        ax.plot(re[:, 0], re[:, 1], re[:, 2], **_style(names[0]))
    F = ts["wrench_true"][:, :3]
    step = max(1, len(r) // 60)
    idx = np.arange(0, len(r), step)
    idx = idx[np.linalg.norm(F[idx], axis=1) > 1e-3]
    span = float(np.ptp(r, axis=0).max()) or 1.0
    scale = 0.15 * span / max(float(np.abs(F).max()), 1e-9)
    ax.quiver(r[idx, 0], r[idx, 1], r[idx, 2], *(scale * F[idx].T), color="tab:red", lw=1.0,
              label="human force (arrow length ∝ |F_h|)")
    ax.scatter(*r[0], color="g", s=30, label="start")
    ax.scatter(*r[-1], color="m", s=30, label="end")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("Trajectory under human guidance")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


Row = tuple[str, str, str, Sequence[str], str]


def _component(ax: plt.Axes, axe: plt.Axes, t: Array, truth: Array, meas: Array | None,
               estimates: Mapping[str, Array], label: str, unit: str) -> None:
    """One component: measurement, truth and estimates on ``ax``, estimation errors on ``axe``."""
    if meas is not None:
        ax.plot(t, meas, **MEAS)
    ax.plot(t, truth, **TRUTH)
    for name, est in estimates.items():
        ax.plot(t, est, **_style(name))
        axe.plot(t, est - truth, **_style(name))
    ax.set_ylabel(f"{label} ({unit})")
    axe.set_ylabel(f"{label} error ({unit})")
    ax.grid(alpha=0.3)
    axe.grid(alpha=0.3)


def _grid(ts: Mapping[str, Array], names: Sequence[str], rows: Sequence[Row], title: str, path: Path,
          meas: Mapping[str, Array] | None = None) -> None:
    """Rows of (true key, estimate suffix, quantity, component labels, unit), each followed by
    a row of estimation errors."""
    t = ts["t"]
    ncol = max(len(r[3]) for r in rows)
    fig, axes = plt.subplots(2 * len(rows), ncol, figsize=(4.2 * ncol, 2.1 * 2 * len(rows)), sharex=True,
                             squeeze=False)
    for i, (true_key, suffix, quantity, comps, unit) in enumerate(rows):
        truth = ts[true_key]
        for j, comp in enumerate(comps):
            m = meas[true_key][:, j] if meas is not None and true_key in meas else None
            _component(axes[2 * i, j], axes[2 * i + 1, j], t, truth[:, j], m,
                       {name: ts[f"{key(name)}_{suffix}"][:, j] for name in names}, f"{comp}", unit)
        for j in range(len(comps), ncol):
            axes[2 * i, j].set_visible(False)
            axes[2 * i + 1, j].set_visible(False)
        axes[2 * i, 0].set_title(quantity, loc="left", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(title)
    _legend(fig)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def fig4_position_velocity(ts: Mapping[str, Array], names: Sequence[str], path: Path) -> None:
    """Position and velocity: truth, measurement, estimates and errors (paper Fig. 4)."""
    rows = [("r_true", "r", "position", ("x", "y", "z"), "m"),
            ("v_true", "v", "linear velocity (world)", ("vx", "vy", "vz"), "m/s")]
    _grid(ts, names, rows, "Position and velocity estimates", path, meas={"r_true": ts["y_meas"][:, 4:7]})


def fig5_attitude_rates(ts: Mapping[str, Array], names: Sequence[str], path: Path) -> None:
    """Quaternion and body rates: truth, measurement, estimates and errors (paper Fig. 5).

    The quaternion is drawn with the sign that keeps it continuous and close to the truth;
    its error is shown as the rotation vector ``q_est ⊖ q_true`` in degrees.
    """
    t = ts["t"]
    fig, axes = plt.subplots(4, 4, figsize=(16, 10), sharex=True)
    q_true = ts["q_true"]
    q_meas = ts["y_meas"][:, :4] * np.sign(np.sum(ts["y_meas"][:, :4] * q_true, axis=1, keepdims=True))
    for j, comp in enumerate("wxyz"):
        ax = axes[0, j]
        ax.plot(t, q_meas[:, j], **MEAS)
        ax.plot(t, q_true[:, j], **TRUTH)
        for name in names:
            qe = ts[f"{key(name)}_q"]
            qe = qe * np.sign(np.sum(qe * q_true, axis=1, keepdims=True))
            ax.plot(t, qe[:, j], **_style(name))
        ax.set_ylabel(f"q_{comp} (-)")
        ax.grid(alpha=0.3)
    for j, comp in enumerate(("x", "y", "z", "angle")):
        ax = axes[1, j]
        for name in names:
            e = np.degrees(qt.boxminus(ts[f"{key(name)}_q"], q_true))
            ax.plot(t, e[:, j] if j < 3 else np.linalg.norm(e, axis=1), **_style(name))
        ax.set_ylabel(f"attitude error {comp} (deg)")
        ax.grid(alpha=0.3)
    w_true, w_meas = ts["omega_true"], ts["y_meas"][:, 7:10]
    for j, comp in enumerate("pqr"):
        _component(axes[2, j], axes[3, j], t, w_true[:, j], w_meas[:, j],
                   {name: ts[f"{key(name)}_omega"][:, j] for name in names}, comp, "rad/s")
    axes[2, 3].set_visible(False)
    axes[3, 3].set_visible(False)
    axes[0, 0].set_title("quaternion", loc="left", fontsize=10)
    axes[2, 0].set_title("body rates", loc="left", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle("Attitude and angular-rate estimates")
    _legend(fig)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def fig6_wrench(ts: Mapping[str, Array], names: Sequence[str], path: Path) -> None:
    """True and estimated human force and torque, with errors (paper Fig. 6)."""
    wt = ts["wrench_true"]
    split = {"F_true": wt[:, :3], "M_true": wt[:, 3:]}
    for name in names:
        w = ts[f"{key(name)}_wrench"]
        split[f"{key(name)}_F"] = w[:, :3]
        split[f"{key(name)}_M"] = w[:, 3:]
    split["t"] = ts["t"]
    rows = [("F_true", "F", "human force (world frame)", ("F_hx", "F_hy", "F_hz"), "N"),
            ("M_true", "M", "human torque (body frame)", ("M_hx", "M_hy", "M_hz"), "N m")]
    _grid(split, names, rows, "External wrench estimates", path)


FIGURES = {
    "fig3_trajectory.png": fig3_trajectory,
    "fig4_position_velocity.png": fig4_position_velocity,
    "fig5_attitude_rates.png": fig5_attitude_rates,
    "fig6_wrench.png": fig6_wrench,
}


def write_figures(ts: Mapping[str, Array], names: Sequence[str], out_dir: Path) -> list[Path]:
    """Draw the four figures into ``out_dir``; ``names`` are the estimators, in-loop first."""
    paths = []
    for fname, draw in FIGURES.items():
        p = out_dir / fname
        draw(ts, names if draw is fig3_trajectory else draw_order(names), p)
        paths.append(p)
    return paths
