"""The figures of ``qukf replay``, drawn from its results only (``timeseries.npz`` as a dict of
arrays, ``replay.json`` as a dict; see :func:`qukf.replay.outputs.timeseries`).

* ``replay_wrench.png``: each estimator's force (N, world) and torque (N m, body) over the
  flight with its +-2 sigma band (from the wrench covariance), its smoothed estimate dashed
  (``--smooth-lag``), the calibration window and the contact spans (on the ground or held)
  shaded, the statistics windows marked;
* ``replay_innovations.png``: per fused sensor, its innovation components with +-2 sqrt(S_ii)
  (the first estimator's), and its NIS against the chi-square gate that rejects a sample;
* ``replay_path.png``: the measured 3-D path, the first estimator's, the calibration window's
  stretch highlighted.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

from qukf._figures import PNG_OPTIONS, line, new_figure, ticks
from qukf._figures import warm_up as plotting_warm_up
from qukf.layout import PHYSICAL

DPI = 90
COLORS = {"qukf-coupled": "tab:blue", "ekf-coupled": "tab:red", "qukf-paper": "tab:green", "ekf-paper": "tab:orange"}
CAL_SHADE: dict[str, Any] = {"color": "gold", "alpha": 0.25, "lw": 0, "label": "calibration window"}
CONTACT_SHADE: dict[str, Any] = {"color": "0.5", "alpha": 0.15, "lw": 0, "label": "on the ground or held"}
WINDOW_EDGE: dict[str, Any] = {"color": "0.4", "lw": 0.7, "ls": ":"}
NOTE_BOX: dict[str, Any] = {"boxstyle": "round", "facecolor": "white", "edgecolor": "0.8", "alpha": 0.8}
# At most this many points per band and NIS series (every k-th update; the lines are M4-reduced
# instead): the figures stay small and quick.
MAX_POINTS = 4000
AXES_LABELS = ("x", "y", "z")
# Intervals between the y ticks of an innovation panel (about; a row of the figure is 2.2 in tall).
INNOVATION_Y_BINS = 5
# The y-range of the wrench panels covers the estimates and their bands from this long after the
# start on (s): the first second's bands are the initial covariance's (1 N, 1 N m), not news.
YLIM_AFTER_S = 1.0


def _figure(width: float, height: float) -> Figure:
    return new_figure(width, height, DPI)


def _cheap_ticks(axes: np.ndarray, y_bins: int | Literal["auto"] = "auto") -> None:
    """Only the visible ticks on every axis of the grid ``axes`` (matplotlib's ``Tick`` objects are
    most of a figure's drawing time): at most about ``y_bins`` intervals on a linear y-axis,
    the time axis's ticks on the bottom row only (the rows above share it), and on the
    logarithmic axes no minor ticks and labels without mathtext (``0.01``, ``1e+04``)."""
    axes.flat[0].xaxis.set_major_locator(ticks())  # shared by all the axes
    for ax in axes[:-1].flat:
        ax.xaxis.set_tick_params(which="both", bottom=False, labelbottom=False)
    for ax in axes.flat:
        if ax.get_yscale() == "log":
            ax.yaxis.set_major_locator(LogLocator(numticks=5))
            ax.yaxis.set_minor_locator(NullLocator())
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
        else:
            ax.yaxis.set_major_locator(ticks(y_bins))


def _key(name: str) -> str:
    return name.replace("-", "_")


def _names(ts: Mapping[str, np.ndarray]) -> list[str]:
    return [str(n) for n in ts["estimator_names"].tolist()]


def _stride(n: int) -> slice:
    return slice(None, None, max(1, n // MAX_POINTS))


def _mark_windows(ax: Axes, ts: Mapping[str, np.ndarray], label: bool) -> None:
    cw = ts["calibration_window"]
    if cw.size == 2:
        ax.axvspan(float(cw[0]), float(cw[1]), **{**CAL_SHADE, "label": CAL_SHADE["label"] if label else None})
    # contact: the wrench estimated there is the ground's or a holder's (a file from before has none)
    t0, t1 = float(ts["t"][0]), float(ts["t"][-1])  # clipped to the estimates: the axes keep their span
    spans = [(max(a, t0), min(b, t1)) for a, b in (ts["contact"].tolist() if "contact" in ts else [])]
    for i, (a, b) in enumerate([(a, b) for a, b in spans if b > a]):
        ax.axvspan(a, b, **{**CONTACT_SHADE, "label": CONTACT_SHADE["label"] if label and i == 0 else None})
    for i, (a, b) in enumerate(ts["windows"].tolist()):
        ax.axvline(a, **WINDOW_EDGE, label="statistics window" if label and i == 0 else None)
        ax.axvline(b, **WINDOW_EDGE)


def wrench_figure(ts: Mapping[str, np.ndarray], info: Mapping[str, Any], path: Path) -> Path:
    """Force and torque estimates with +-2 sigma bands (see the module docstring)."""
    fig = _figure(10.0, 6.5)
    axes = fig.subplots(3, 2, sharex=True)
    t = ts["t"]
    sl = _stride(t.size)
    late = t >= t[0] + YLIM_AFTER_S
    lo, hi = np.full(6, np.inf), np.full(6, -np.inf)
    for name in _names(ts):
        k = _key(name)
        w, cov = ts[f"{k}_wrench"], ts[f"{k}_wrench_cov"]
        sd = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))
        c = COLORS.get(name, None)
        for j in range(6):
            ax = axes[j % 3, j // 3]
            ax.fill_between(t[sl], (w[:, j] - 2 * sd[:, j])[sl], (w[:, j] + 2 * sd[:, j])[sl], color=c, alpha=0.2,
                            lw=0, label=f"{name} ±2σ" if j == 0 else None)
            line(ax, t, w[:, j], {"color": c, "lw": 0.8, "label": name if j == 0 else None})
            smoothed = ts.get(f"{k}_smoothed_wrench")
            if smoothed is not None:
                line(ax, t, smoothed[:, j], {"color": c, "lw": 0.9, "ls": "--",
                                             "label": f"{name}, smoothed" if j == 0 else None})
            if np.any(late):
                lo[j] = min(lo[j], float(np.min(w[late, j] - 2 * sd[late, j])))
                hi[j] = max(hi[j], float(np.max(w[late, j] + 2 * sd[late, j])))
    if "true_wrench" in ts:
        tt, tw = ts["true_wrench_t"], ts["true_wrench"]
        for j in range(6):
            line(axes[j % 3, j // 3], tt, tw[:, j], {"color": "k", "lw": 0.8, "label": "true" if j == 0 else None})
            lo[j], hi[j] = min(lo[j], float(tw[:, j].min())), max(hi[j], float(tw[:, j].max()))
    for j in range(6):
        ax = axes[j % 3, j // 3]
        _mark_windows(ax, ts, j == 0)
        ax.axhline(0.0, color="0.7", lw=0.5)
        if np.isfinite(lo[j]) and np.isfinite(hi[j]):
            pad = 0.05 * max(hi[j] - lo[j], 1e-3)
            ax.set_ylim(lo[j] - pad, hi[j] + pad)
        what = f"F_h{AXES_LABELS[j % 3]} (N, world)" if j < 3 else f"M_h{AXES_LABELS[j % 3]} (N m, body)"
        ax.set_ylabel(what, fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[2]:
        ax.set_xlabel("t (s from the log's first sample)", fontsize=8)
    cal = info.get("calibration")
    cal_text = ("no calibration" if cal is None else
                f"thrust scale {cal['thrust_scale']:.3f}, drag {np.round(cal['drag_n_per_m_s'], 2).tolist()} N s/m")
    fig.suptitle(f"{info['log']} ({info['vehicle']}): external wrench estimate; {cal_text}", fontsize=9)
    axes[0, 0].legend(fontsize=6, loc="upper left", ncol=2)
    _cheap_ticks(axes)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.93, bottom=0.08, hspace=0.15, wspace=0.22)
    fig.savefig(path, **PNG_OPTIONS)
    return path


def _innovation_ylim(ax: Axes, t: np.ndarray, nu: np.ndarray, var: np.ndarray) -> None:
    """The y-range of an innovation panel: its innovations and +-2 sqrt(S_ii) from
    :data:`YLIM_AFTER_S` on (the first updates' are the initial covariance's, not news)."""
    late = t >= t[0] + YLIM_AFTER_S if t.size else t.astype(bool)
    spread = np.concatenate([np.abs(nu[late]).ravel(), 2.0 * np.sqrt(var[late]).ravel()])
    spread = spread[np.isfinite(spread)]
    if spread.size:
        top = 1.05 * max(float(spread.max()), 1e-12)
        ax.set_ylim(-top, top)


def innovations_figure(ts: Mapping[str, np.ndarray], info: Mapping[str, Any], path: Path) -> Path:
    """Per sensor the first estimator fused (a row each): innovations with +-2 sqrt(S_ii), and
    the NIS against its gate."""
    name = _names(ts)[0]
    k = _key(name)
    prefix = f"{k}_" if f"{k}_sensor_names" in ts else ""
    sensors = [str(s) for s in ts[f"{prefix}sensor_names"].tolist()]
    start, stop = ts[f"{prefix}sensor_residual_start"], ts[f"{prefix}sensor_residual_stop"]
    t = ts["t"]
    nu, var, nis, gates = ts[f"{k}_innovation"], ts[f"{k}_innovation_var"], ts[f"{k}_nis"], ts[f"{k}_gates"]
    fig = _figure(10.0, 2.2 * len(sensors) + 0.6)
    axes = fig.subplots(len(sensors), 2, sharex=True, squeeze=False)
    units = {"attitude": "rad", "position": "m", "rate": "rad/s", "accelerometer": "m/s²", "gyro": "rad/s"}
    for g, s in enumerate(sensors):
        a, b = int(start[g]), int(stop[g])
        have = np.isfinite(nu[:, a])
        tt = t[have]
        sl = _stride(tt.size)
        ax = axes[g, 0]
        for j in range(a, b):
            c = f"C{j - a}"
            sd = np.sqrt(var[have, j])
            line(ax, tt, nu[have, j], {"color": c, "lw": 0.6, "label": AXES_LABELS[j - a]})
            line(ax, tt, 2 * sd, {"color": c, "lw": 0.5, "ls": "--"})
            line(ax, tt, -2 * sd, {"color": c, "lw": 0.5, "ls": "--"})
        _innovation_ylim(ax, tt, nu[have, a:b], var[have, a:b])
        ax.set_ylabel(f"{s} innovation ({units.get(s, '')})", fontsize=8)
        if g == 0:  # the colours and the dashes are the same on every row
            ax.legend(fontsize=6, loc="upper right", ncol=3, title="dashed: ±2√S", title_fontsize=6)
        ax = axes[g, 1]
        v = nis[have, g]
        ax.semilogy(tt[sl], np.clip(v[sl], 1e-4, None), ".", ms=1.5, color="tab:blue")
        ax.axhline(float(gates[g]), color="tab:red", lw=0.8)
        n_out = int(np.count_nonzero(v > gates[g]))
        ax.set_ylabel(f"{s} NIS", fontsize=8)
        # a text, not a legend: a legend's boxes cost a tenth of the figure
        ax.text(0.99, 0.97, f"gate (red) {float(gates[g]):.2f}: {n_out} of {v.size} above", transform=ax.transAxes,
                ha="right", va="top", fontsize=6, bbox=NOTE_BOX)
        for ax in axes[g]:
            _mark_windows(ax, ts, False)
            ax.tick_params(labelsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t (s from the log's first sample)", fontsize=8)
    fig.suptitle(f"{info['log']}: innovations of {name} and their gates", fontsize=9)
    _cheap_ticks(axes, y_bins=INNOVATION_Y_BINS)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.93, bottom=0.08, hspace=0.15, wspace=0.22)
    fig.savefig(path, **PNG_OPTIONS)
    return path


def path_figure(ts: Mapping[str, np.ndarray], info: Mapping[str, Any], path: Path) -> Path:
    """The measured 3-D path and the first estimator's (world, m)."""
    fig = _figure(6.0, 5.0)
    ax = fig.add_subplot(projection="3d")
    tp, p = ts["position_t"], ts["position"]
    name = _names(ts)[0]
    t, r = ts["t"], ts[f"{_key(name)}_state"][:, PHYSICAL.slice("r_w")]
    sp, sr = _stride(tp.size), _stride(t.size)
    cw = ts["calibration_window"]
    if cw.size == 2:  # drawn first, wide and light: the lines stay visible over it
        sel = (tp >= cw[0]) & (tp <= cw[1])
        ax.plot(p[sel, 0], p[sel, 1], p[sel, 2], color="gold", lw=5.0, alpha=0.45, label="calibration window")
    ax.plot(p[sp, 0], p[sp, 1], p[sp, 2], color="0.35", lw=0.8, label="measured")
    ax.plot(r[sr, 0], r[sr, 1], r[sr, 2], color=COLORS.get(name, "tab:blue"), lw=0.8, ls="--", label=name)
    ax.scatter(*p[0], color="tab:green", s=12, label="start")
    ax.scatter(*p[-1], color="tab:red", s=12, label="end")
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.set_zlabel("z (m, up)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"{info['log']}: path (world frame)", fontsize=9)
    fig.savefig(path, **PNG_OPTIONS)
    return path


def warm_up() -> None:
    """What a figure worker does while the command computes (:func:`qukf._figures.warm_up`)."""
    plotting_warm_up(DPI)


# Each figure's file and the function that draws it.
DRAWS = {"replay_wrench.png": wrench_figure, "replay_innovations.png": innovations_figure,
         "replay_path.png": path_figure}


def draw(file: str, ts: Mapping[str, np.ndarray], info: Mapping[str, Any], path: Path) -> Path:
    """The figure ``file`` (a key of :data:`DRAWS`) into ``path``."""
    return DRAWS[file](ts, info, path)
