"""Figures 3-6 of the paper, drawn from a run's time series (plotting only reads results).

Drawing is most of the cost of writing a run's outputs, so it is kept cheap by the means of
:mod:`qukf._figures` (no pyplot, fixed margins, M4-reduced lines, forked workers), and legends
have explicit locations.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from qukf import quaternion as qt
from qukf._figures import PNG_OPTIONS, fixed_layout, line, new_figure, ticks
from qukf._figures import warm_up as plotting_warm_up
from qukf._io import write_atomic_with
from qukf.runs.metrics import key
from qukf.sim.sensors import measured_set

Array = NDArray[np.float64]
DPI = 110
# The paper-mode estimates are an order of magnitude noisier: drawn first and light, so that
# the coupled ones stay visible. Each QUKF nearly equals its EKF and is drawn over it, broken
# (dotted, dashed) over a wider solid line, so that both stay visible where they coincide.
STYLE = {
    "ekf-paper": {"color": "tab:orange", "ls": "-", "lw": 1.4, "alpha": 0.55, "zorder": 1},
    "qukf-paper": {"color": "tab:green", "ls": ":", "lw": 1.0, "alpha": 0.8, "zorder": 2},
    "ekf-coupled": {"color": "tab:red", "ls": "-", "lw": 1.4, "zorder": 3},
    "qukf-coupled": {"color": "tab:blue", "ls": "--", "lw": 1.0, "zorder": 4},
}
TRUTH: dict[str, Any] = {"color": "k", "lw": 1.2, "label": "truth", "zorder": 5}
MEAS: dict[str, Any] = {"color": "0.65", "lw": 0.5, "label": "measured"}
# Time axes: about four labelled ticks (0, 20, 40, 60 s for the 65 s run), as tight_layout's
# narrower axes used to get from the default locator; fewer ticks are also fewer objects to draw.
TIME_TICKS = 4
# Grid figures: margins and gaps in inches (room for the tick labels and the axis labels, the
# title above, the legend row below).
MARGINS = {"left": 0.8, "right": 0.2, "top": 0.6, "bottom": 0.95, "wspace": 0.8, "hspace": 0.3}


def _style(name: str) -> dict[str, Any]:
    return {"lw": 0.9, "label": name, **STYLE.get(name, {})}


def draw_order(names: Sequence[str]) -> list[str]:
    """``names`` in the order they are drawn (see :data:`STYLE`); unknown names last."""
    rank = list(STYLE)
    return sorted(names, key=lambda n: rank.index(n) if n in rank else len(rank))


def _grid_figure(nrows: int, ncols: int, width: float, height: float) -> tuple[Figure, NDArray[Any]]:
    """A figure with an ``nrows`` x ``ncols`` grid of axes sharing the time axis, laid out
    with :data:`MARGINS`."""
    fig = new_figure(width, height, DPI)
    axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False)
    fixed_layout(fig, nrows, ncols, **MARGINS)
    axes[0, 0].xaxis.set_major_locator(ticks(TIME_TICKS))  # shared by all the axes
    for ax in axes.flat:
        ax.yaxis.set_major_locator(ticks())
    return fig, axes


def _legend(fig: Figure) -> None:
    """One legend for the figure, in a row centred below the grid."""
    handles, labels = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), frameon=False)


def fig3_trajectory(ts: Mapping[str, Array], names: Sequence[str], path: Path) -> None:
    """3-D path of the payload with the human's force as arrows (paper Fig. 3)."""
    fig = new_figure(7.5, 6.5, DPI)
    ax = fig.add_subplot(projection="3d")
    fig.subplots_adjust(left=0.0, right=0.97, bottom=0.02, top=0.95)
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
    write_atomic_with(path, lambda tmp: fig.savefig(tmp, dpi=DPI, **PNG_OPTIONS))


Row = tuple[str, str, str, Sequence[str], str]


def _component(ax: Axes, axe: Axes, t: Array, truth: Array, meas: Array | None, estimates: Mapping[str, Array],
               label: str, unit: str) -> None:
    """One component: measurement, truth and estimates on ``ax``, estimation errors on ``axe``."""
    if meas is not None:
        line(ax, t, meas, MEAS)
    line(ax, t, truth, TRUTH)
    for name, est in estimates.items():
        line(ax, t, est, _style(name))
        line(axe, t, est - truth, _style(name))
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
    fig, axes = _grid_figure(2 * len(rows), ncol, 4.2 * ncol, 2.1 * 2 * len(rows))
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
    write_atomic_with(path, lambda tmp: fig.savefig(tmp, dpi=DPI, **PNG_OPTIONS))


def sensor_set_of(ts: Mapping[str, Array]) -> str:
    """The name of the sensor set the run's measurements are of (``ts["sensor_set"]``; the
    paper's for a file written before it was recorded)."""
    return str(ts["sensor_set"]) if "sensor_set" in ts else "paper"


def measured(ts: Mapping[str, Array], sensor: str) -> Array:
    """The columns of ``ts["y_meas"]`` (N, ny) that ``sensor`` (a unit's name) measured."""
    return ts["y_meas"][:, measured_set(sensor_set_of(ts)).y_slices[sensor]]


def fig4_position_velocity(ts: Mapping[str, Array], names: Sequence[str], path: Path) -> None:
    """Position and velocity: truth, measurement, estimates and errors (paper Fig. 4)."""
    rows = [("r_true", "r", "position", ("x", "y", "z"), "m"),
            ("v_true", "v", "linear velocity (world)", ("vx", "vy", "vz"), "m/s")]
    _grid(ts, names, rows, "Position and velocity estimates", path, meas={"r_true": measured(ts, "position")})


def fig5_attitude_rates(ts: Mapping[str, Array], names: Sequence[str], path: Path) -> None:
    """Quaternion and body rates: truth, measurement, estimates and errors (paper Fig. 5).

    The quaternion is drawn with the sign that keeps it continuous and close to the truth;
    its error is shown as the rotation vector ``q_est ⊖ q_true`` in degrees.
    """
    t = ts["t"]
    fig, axes = _grid_figure(4, 4, 16, 10)
    q_true = ts["q_true"]
    q_meas = measured(ts, "attitude")
    q_meas = q_meas * np.sign(np.sum(q_meas * q_true, axis=1, keepdims=True))
    q_est = {}
    for name in names:
        qe = ts[f"{key(name)}_q"]
        q_est[name] = qe * np.sign(np.sum(qe * q_true, axis=1, keepdims=True))
    for j, comp in enumerate("wxyz"):
        ax = axes[0, j]
        line(ax, t, q_meas[:, j], MEAS)
        line(ax, t, q_true[:, j], TRUTH)
        for name in names:
            line(ax, t, q_est[name][:, j], _style(name))
        ax.set_ylabel(f"q_{comp} (-)")
        ax.grid(alpha=0.3)
    errors = {name: np.degrees(qt.boxminus(ts[f"{key(name)}_q"], q_true)) for name in names}
    for j, comp in enumerate(("x", "y", "z", "angle")):
        ax = axes[1, j]
        for name, e in errors.items():
            line(ax, t, e[:, j] if j < 3 else np.linalg.norm(e, axis=1), _style(name))
        ax.set_ylabel(f"attitude error {comp} (deg)")
        ax.grid(alpha=0.3)
    w_true, w_meas = ts["omega_true"], measured(ts, "rate")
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
    write_atomic_with(path, lambda tmp: fig.savefig(tmp, dpi=DPI, **PNG_OPTIONS))


def fig6_wrench(ts: Mapping[str, Array], names: Sequence[str], path: Path) -> None:
    """True and estimated human force and torque, with errors (paper Fig. 6); the title names
    the sensor set when it is not the paper's (``ts["sensor_set"]``)."""
    wt = ts["wrench_true"]
    split = {"F_true": wt[:, :3], "M_true": wt[:, 3:]}
    for name in names:
        w = ts[f"{key(name)}_wrench"]
        split[f"{key(name)}_F"] = w[:, :3]
        split[f"{key(name)}_M"] = w[:, 3:]
    split["t"] = ts["t"]
    rows = [("F_true", "F", "human force (world frame)", ("F_hx", "F_hy", "F_hz"), "N"),
            ("M_true", "M", "human torque (body frame)", ("M_hx", "M_hy", "M_hz"), "N m")]
    sensors = sensor_set_of(ts)
    title = "External wrench estimates" + ("" if sensors == "paper" else f" (sensors {sensors})")
    _grid(split, names, rows, title, path)


FIGURES = {
    "fig3_trajectory.png": fig3_trajectory,
    "fig4_position_velocity.png": fig4_position_velocity,
    "fig5_attitude_rates.png": fig5_attitude_rates,
    "fig6_wrench.png": fig6_wrench,
}


def draw_figure(ts: Mapping[str, Array], names: Sequence[str], out_dir: Path, fname: str) -> None:
    """Draw figure ``fname`` of :data:`FIGURES` into ``out_dir``; ``names`` are the estimators,
    in-loop first."""
    draw: Callable[[Mapping[str, Array], Sequence[str], Path], None] = FIGURES[fname]
    draw(ts, names if draw is fig3_trajectory else draw_order(names), out_dir / fname)


def warm_up() -> None:
    """What a figure worker does while the command computes (:func:`qukf._figures.warm_up`)."""
    plotting_warm_up(DPI)
