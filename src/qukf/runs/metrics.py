"""Accuracy metrics (RMSE per component, convergence after each wrench ramp), computed from a
run's time series alone.

Everything here reads arrays keyed as in ``timeseries.npz`` (``t``, ``r_true``, ...,
``NAME_r``, ...), so the same functions score a fresh simulation, a saved one, or a replay.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qukf import quaternion as qt

Array = NDArray[np.float64]

# Component names of the RMSE table, in order, with their units.
RMSE_UNITS: dict[str, str] = {
    "x": "m", "y": "m", "z": "m",
    "vx": "m/s", "vy": "m/s", "vz": "m/s",
    "p": "rad/s", "q": "rad/s", "r": "rad/s",
    "att_deg": "deg",
    "Fx": "N", "Fy": "N", "Fz": "N",
    "Mx": "N m", "My": "N m", "Mz": "N m",
}
WRENCH_NAMES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
# A ramp of the true wrench is where its sample-to-sample change exceeds this (N or N m per
# sample); the raised-cosine ramps of 1 N over 1 s change by up to 1.6e-2 per 10 ms sample.
RAMP_SLOPE_THRESHOLD = 1e-9
# Converged once the error stays within this fraction of the ramp's height.
CONVERGENCE_FRACTION = 0.10
# t_c is judged causally, twice: on the raw error ("t_c_raw") and on the error after a trailing
# moving average over this window ("t_c"): the mean of the last round(window / T) samples up to and
# including the current one (10 samples at 100 Hz; fewer at the start of the run), a filter an
# online monitor could run, with a group delay of (n - 1) T / 2 = 45 ms. Unfiltered, a single
# noise sample outside the band (the coupled QUKF's force noise is ~0.06 N per sample against a
# 0.1-0.2 N band) makes "stays within" fail, so the raw t_c measures the noise's extremes.
CONVERGENCE_SMOOTHING_S = 0.1
# A ramp counts as converged only if its error, once inside the band for good, stays there for at
# least this long (s) before its window ends: 20 samples at 100 Hz, twice the filter's window, so
# that an error which enters the band at (or just before) the window's end does not count.
CONVERGENCE_DWELL_S = 0.2
# Slack (s) on comparisons of sample times (multiples of T computed in floating point).
TIME_TOL_S = 1e-9


def key(name: str) -> str:
    """The npz key prefix of an estimator: its name with ``-`` written ``_``."""
    return name.replace("-", "_")


def rms(a: Array, axis: int = 0) -> Array:
    """Root mean square along ``axis``."""
    return np.sqrt(np.mean(np.square(a), axis=axis))


def attitude_error_rad(q_est: Array, q_true: Array) -> Array:
    """Rotation angle (rad) of ``q_est ⊖ q_true`` per sample; (N, 4), (N, 4) -> (N,)."""
    return np.linalg.norm(qt.boxminus(q_est, q_true), axis=-1)


def rmse(ts: Mapping[str, Array], name: str, start: int = 0) -> dict[str, float]:
    """RMSE per component of estimator ``name`` from sample ``start`` on."""
    k = key(name)
    s = slice(start, None)
    out: dict[str, float] = {}
    for label, est, true in (("r", "r", "r_true"), ("v", "v", "v_true"), ("w", "omega", "omega_true")):
        e = rms(ts[f"{k}_{est}"][s] - ts[true][s])
        names = {"r": ("x", "y", "z"), "v": ("vx", "vy", "vz"), "w": ("p", "q", "r")}[label]
        out.update({n: float(v) for n, v in zip(names, e, strict=True)})
    out["att_deg"] = float(np.degrees(rms(attitude_error_rad(ts[f"{k}_q"][s], ts["q_true"][s]))))
    e = rms(ts[f"{k}_wrench"][s] - ts["wrench_true"][s])
    out.update({n: float(v) for n, v in zip(WRENCH_NAMES, e, strict=True)})
    return {n: out[n] for n in RMSE_UNITS}


@dataclass(frozen=True)
class Ramp:
    """One ramp of one component of the true wrench: it ends at ``t_end`` (s) having changed by
    ``height`` (N or N m); its convergence is judged until ``t_window`` (s), the start of the
    next ramp of any component or the end of the run."""

    component: str
    t_start: float
    t_end: float
    height: float
    t_window: float


def find_ramps(t: Array, wrench_true: Array) -> list[Ramp]:
    """The ramps of each wrench component, found from the true wrench (N, 6) itself.

    A ramp's convergence window ends where the next ramp of any component starts (that ramp
    disturbs the estimate of every coupled component), or at the end of the run.
    """
    spans: list[tuple[int, int, int]] = []  # (component, first step, last step + 1)
    for c in range(len(WRENCH_NAMES)):
        moving = np.abs(np.diff(wrench_true[:, c])) > RAMP_SLOPE_THRESHOLD  # (N-1,), step i -> i+1
        edges = np.flatnonzero(np.diff(np.r_[0, moving.astype(np.int8), 0]))
        spans += [(c, int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    starts = np.array(sorted({a for _, a, _ in spans}), dtype=np.int64)
    ramps = []
    for c, a, b in sorted(spans, key=lambda s: (s[0], s[1])):
        later = starts[starts >= b]
        window_end = t[later[0]] if later.size else t[-1]
        ramps.append(Ramp(WRENCH_NAMES[c], float(t[a]), float(t[b]), float(wrench_true[b, c] - wrench_true[a, c]),
                          float(window_end)))
    return ramps


def trailing_mean(err: Array, t: Array, window_s: float) -> Array:
    """Causal moving average of ``err`` (N,): sample k is the mean of samples ``k - n + 1 .. k``
    with ``n = round(window_s / T)`` (of ``0 .. k`` while fewer than ``n`` exist); ``err`` itself
    (a copy) when ``n < 2`` or ``t`` has fewer than 2 samples. A non-finite sample spoils only
    the ``n`` outputs whose window holds it."""
    if t.size < 2:
        return err.copy()
    n = round(window_s / float(t[1] - t[0]))
    if n < 2:
        return err.copy()
    sums = np.convolve(err, np.ones(n))[: err.size]  # sums[k] = err[max(0, k-n+1)] + ... + err[k]
    return sums / np.minimum(np.arange(1, err.size + 1), n)


def convergence_time(t: Array, err: Array, ramp: Ramp, dwell_s: float = CONVERGENCE_DWELL_S) -> float:
    """Time (s) from ``ramp.t_end`` until ``|err|`` enters, for good, the band of 10 % of the
    ramp's height.

    ``err`` (N,) is the estimate's error in the ramp's component (raw or already filtered
    causally). Judged on the samples from ``ramp.t_end`` to ``ramp.t_window``: the answer is
    the time of the first sample after which every sample of the window lies inside the band
    (``|err| <= band``; a non-finite error is outside), provided it leaves at least ``dwell_s``
    (s) of window. Returns ``inf`` ("not converged") when the error is outside at the window's
    last sample or enters with less than ``dwell_s`` left.
    """
    band = CONVERGENCE_FRACTION * abs(ramp.height)
    sel = (t >= ramp.t_end - TIME_TOL_S) & (t <= ramp.t_window + TIME_TOL_S)
    tt, ee = t[sel], np.abs(err[sel])
    outside = np.flatnonzero(~(ee <= band))  # NaN counts as outside
    enter = int(outside[-1]) + 1 if outside.size else 0
    if enter >= tt.size or tt[-1] - tt[enter] < dwell_s - TIME_TOL_S:
        return float("inf")
    return float(tt[enter] - ramp.t_end)


RampResult = dict[str, float | str]


def convergence_times(ts: Mapping[str, Array], name: str, smoothing_s: float = CONVERGENCE_SMOOTHING_S,
                      dwell_s: float = CONVERGENCE_DWELL_S) -> tuple[dict[str, float], list[RampResult]]:
    """Per-component mean ``t_c`` (s) and the mean over components, plus each ramp's
    ``t_c`` (on the error after a trailing moving average over ``smoothing_s``), ``t_c_raw``
    (on the raw error) and ``window_end_s`` (the end of the window it was judged in)."""
    t = ts["t"]
    err = ts[f"{key(name)}_wrench"] - ts["wrench_true"]
    per_ramp: list[RampResult] = []
    for ramp in find_ramps(t, ts["wrench_true"]):
        c = WRENCH_NAMES.index(ramp.component)
        tc = convergence_time(t, trailing_mean(err[:, c], t, smoothing_s), ramp, dwell_s)
        raw = convergence_time(t, err[:, c], ramp, dwell_s)
        per_ramp.append({"component": ramp.component, "t_end": ramp.t_end, "height": ramp.height,
                         "window_end_s": ramp.t_window, "t_c": tc, "t_c_raw": raw})
    return convergence_summary(per_ramp, "t_c"), per_ramp


def convergence_summary(per_ramp: Sequence[Mapping[str, float | str]], field: str = "t_c") -> dict[str, float]:
    """The mean of ``field`` (``t_c`` or ``t_c_raw``, s) over each component's ramps (``inf`` if
    one of them did not converge), in the order the components first appear, and ``mean``, the
    mean of those means (``nan`` without ramps)."""
    by_comp: dict[str, list[float]] = {}
    for r in per_ramp:
        by_comp.setdefault(str(r["component"]), []).append(float(r[field]))
    summary = {comp: float(np.mean(v)) for comp, v in by_comp.items()}
    summary["mean"] = float(np.mean(list(summary.values()))) if summary else float("nan")
    return summary


def convergence_metrics(ts: Mapping[str, Array], name: str) -> dict[str, Any]:
    """What ``metrics.json`` holds of estimator ``name``'s convergence: ``t_c`` (filtered) and
    ``t_c_raw`` per component and their mean, and ``t_c_ramps``, every ramp's values."""
    summary, per_ramp = convergence_times(ts, name)
    return {"t_c": summary, "t_c_raw": convergence_summary(per_ramp, "t_c_raw"), "t_c_ramps": per_ramp}


def update_time_median_us(ts: Mapping[str, Array], name: str) -> float:
    """Median predict+update wall time (µs) of estimator ``name`` over the run."""
    return float(np.median(ts[f"{key(name)}_update_us"][1:]))


def improvement_percent(ekf: float, qukf: float) -> float:
    """``100 (EKF - QUKF) / EKF``: positive when the QUKF is better."""
    return 100.0 * (ekf - qukf) / ekf if ekf != 0.0 else float("nan")
