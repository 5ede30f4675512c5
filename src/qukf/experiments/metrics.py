"""Accuracy metrics of SPEC §9, computed from a run's time series alone.

Everything here reads arrays keyed as in ``timeseries.npz`` (``t``, ``r_true``, ...,
``NAME_r``, ...), so the same functions score a fresh simulation, a saved one, or a replay.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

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
# SPEC §9: converged once the error stays within this fraction of the ramp's height.
CONVERGENCE_FRACTION = 0.10
# The error is judged after a centred moving average over this window (s). Unsmoothed, a
# single noise sample outside the band (the coupled QUKF's force noise is ~0.06 N per sample
# against a 0.1-0.2 N band) would make "stays within" fail seconds later, so t_c would measure
# the noise's extremes rather than the convergence. The raw value is reported beside it.
CONVERGENCE_SMOOTHING_S = 0.1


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
    """RMSE per component (SPEC §9) of estimator ``name`` from sample ``start`` on."""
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
    component's next ramp or the end of the run."""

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


def smooth(err: Array, t: Array, window_s: float) -> Array:
    """Centred moving average of ``err`` (N,) over ``window_s`` (s); unchanged if shorter than 2 samples."""
    if t.size < 2:
        return err
    n = round(window_s / float(t[1] - t[0]))
    if n < 2:
        return err
    kernel = np.ones(n) / n
    padded = np.pad(err, (n // 2, n - 1 - n // 2), mode="edge")
    return np.convolve(padded, kernel, mode="valid")


def convergence_time(t: Array, err: Array, ramp: Ramp) -> float:
    """Time (s) after ``ramp.t_end`` until ``|err|`` stays within 10 % of the ramp's height.

    ``err`` (N,) is the estimate's error in the ramp's component. Returns ``inf`` when the
    error is still outside the band at the end of the ramp's window.
    """
    band = CONVERGENCE_FRACTION * abs(ramp.height)
    sel = (t >= ramp.t_end - 1e-12) & (t <= ramp.t_window + 1e-12)
    tt, ee = t[sel], np.abs(err[sel])
    outside = np.flatnonzero(ee > band)
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == tt.size - 1:
        return float("inf")
    return float(tt[last + 1] - ramp.t_end)


RampResult = dict[str, float | str]


def convergence_times(ts: Mapping[str, Array], name: str,
                      smoothing_s: float = CONVERGENCE_SMOOTHING_S) -> tuple[dict[str, float], list[RampResult]]:
    """Per-component mean ``t_c`` (s) and the mean over components, plus each ramp's ``t_c``
    (on the error smoothed over ``smoothing_s``) and ``t_c_raw`` (unsmoothed)."""
    t = ts["t"]
    err = ts[f"{key(name)}_wrench"] - ts["wrench_true"]
    per_ramp: list[RampResult] = []
    by_comp: dict[str, list[float]] = {}
    for ramp in find_ramps(t, ts["wrench_true"]):
        c = WRENCH_NAMES.index(ramp.component)
        tc = convergence_time(t, smooth(err[:, c], t, smoothing_s), ramp)
        raw = convergence_time(t, err[:, c], ramp)
        per_ramp.append({"component": ramp.component, "t_end": ramp.t_end, "height": ramp.height, "t_c": tc,
                         "t_c_raw": raw})
        by_comp.setdefault(ramp.component, []).append(tc)
    summary = {comp: float(np.mean(v)) for comp, v in by_comp.items()}
    summary["mean"] = float(np.mean(list(summary.values()))) if summary else float("nan")
    return summary, per_ramp


def update_time_median_us(ts: Mapping[str, Array], name: str) -> float:
    """Median predict+update wall time (µs) of estimator ``name`` over the run."""
    return float(np.median(ts[f"{key(name)}_update_us"][1:]))


def improvement_percent(ekf: float, qukf: float) -> float:
    """``100 (EKF - QUKF) / EKF`` (SPEC §9): positive when the QUKF is better."""
    return 100.0 * (ekf - qukf) / ekf if ekf != 0.0 else float("nan")
