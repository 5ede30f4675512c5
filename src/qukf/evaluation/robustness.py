"""Did an estimator survive a run? Non-finite states and divergence, from the run's series alone.

An estimator's run is

* **non-finite** when any number of its estimate (attitude, position, velocity, rate, wrench)
  is not finite at any sample;
* **diverged** when its attitude error stays above :data:`DIVERGED_ATTITUDE_DEG` for at least
  :data:`DIVERGED_FOR_S`, or its force error (the norm of the error of ``F_h``, world frame)
  stays above :data:`DIVERGED_FORCE_N` for at least :data:`DIVERGED_FOR_S`: ``n``
  consecutive samples above the threshold with ``n T >= DIVERGED_FOR_S`` (100 samples at
  100 Hz; a non-finite error counts as above).

Beside the estimators, the flight itself: the vehicle has **lost control** once it turns upside
down (its body z axis more than :data:`LOST_CONTROL_TILT_DEG` from the world's), which says why
an estimator's errors may have grown (the controllers, not the estimator, failed first).

Everything reads the arrays of a run keyed as in ``timeseries.npz`` (:mod:`qukf.runs.metrics`),
so a fresh run, a saved one, or synthetic arrays in a test are judged alike.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from qukf.runs import metrics as mx
from qukf.sim.loop import ESTIMATE_FIELDS

Array = NDArray[np.float64]

DIVERGED_ATTITUDE_DEG = 10.0
DIVERGED_FORCE_N = 5.0
DIVERGED_FOR_S = 1.0
LOST_CONTROL_TILT_DEG = 90.0
# Slack (s) on the comparison of a stretch's length with DIVERGED_FOR_S (sample counts times T
# in floating point).
TIME_TOL_S = 1e-9
RULE = (f"attitude error above {DIVERGED_ATTITUDE_DEG:g} deg for {DIVERGED_FOR_S:g} s, or force error above "
        f"{DIVERGED_FORCE_N:g} N for {DIVERGED_FOR_S:g} s")


class Stretch(NamedTuple):
    """Consecutive samples above a threshold: the first one's time (s), how long they last
    (s: their number times the sample time) and the largest error among them (inf when one is
    not finite)."""

    start_s: float
    duration_s: float
    peak: float


def stretches_above(t: Array, err: Array, threshold: float) -> list[Stretch]:
    """Every stretch of consecutive samples of ``err`` (N,) above ``threshold`` at times ``t``
    (N,) s, evenly spaced; a non-finite error counts as above."""
    if t.size == 0:
        return []
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    above = ~(err <= threshold)  # NaN is above
    edges = np.flatnonzero(np.diff(np.r_[0, above.astype(np.int8), 0]))
    out = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        part = err[a:b]
        peak = float(np.max(part)) if np.all(np.isfinite(part)) else math.inf
        out.append(Stretch(float(t[a]), float((b - a) * dt), peak))
    return out


def first_lasting(t: Array, err: Array, threshold: float, for_s: float = DIVERGED_FOR_S) -> Stretch | None:
    """The first stretch of ``err`` above ``threshold`` lasting at least ``for_s`` (s), or None."""
    return next((s for s in stretches_above(t, err, threshold) if s.duration_s >= for_s - TIME_TOL_S), None)


def finite_max(err: Array) -> float | None:
    """The largest finite value of ``err``; None when none is finite."""
    finite = err[np.isfinite(err)]
    return float(np.max(finite)) if finite.size else None


@dataclass(frozen=True)
class Verdict:
    """One estimator's robustness in one run (see the module docstring): ``reason`` says why
    it is non-finite or diverged (None when neither), from when (s; the earlier of the two);
    the largest finite attitude (deg) and force (N) errors over the run."""

    non_finite: bool
    diverged: bool
    reason: str | None
    since_s: float | None
    max_attitude_error_deg: float | None
    max_force_error_n: float | None

    def record(self) -> dict[str, Any]:
        """The verdict as a run file holds it (with ``exception`` None: the run finished)."""
        return {"non_finite": self.non_finite, "diverged": self.diverged, "reason": self.reason,
                "since_s": self.since_s, "exception": None, "max_attitude_error_deg": self.max_attitude_error_deg,
                "max_force_error_n": self.max_force_error_n}


def _describe(what: str, unit: str, s: Stretch) -> str:
    peak = "non-finite" if not math.isfinite(s.peak) else f"up to {s.peak:.3g} {unit}"
    return f"{what} error {peak} for {s.duration_s:.3g} s from t = {s.start_s:.2f} s"


def attitude_error_deg(ts: Mapping[str, Array], name: str) -> Array:
    """Estimator ``name``'s attitude error (N,) deg."""
    return np.degrees(mx.attitude_error_rad(ts[f"{mx.key(name)}_q"], ts["q_true"]))


def force_error_n(ts: Mapping[str, Array], name: str) -> Array:
    """The norm (N,) N of estimator ``name``'s error of the human force (world frame)."""
    return np.asarray(np.linalg.norm(ts[f"{mx.key(name)}_wrench"][:, :3] - ts["wrench_true"][:, :3], axis=1),
                      dtype=np.float64)


def verdict(ts: Mapping[str, Array], name: str) -> Verdict:
    """Estimator ``name``'s :class:`Verdict` over the run ``ts``."""
    t = ts["t"]
    k = mx.key(name)
    bad = np.zeros(t.shape[0], dtype=np.bool_)
    for part, _, _ in ESTIMATE_FIELDS:
        bad |= ~np.all(np.isfinite(ts[f"{k}_{part}"].reshape(t.shape[0], -1)), axis=1)
    first_bad = float(t[np.argmax(bad)]) if bad.any() else None
    att, force = attitude_error_deg(ts, name), force_error_n(ts, name)
    lasting = [(what, unit, first_lasting(t, err, limit)) for what, unit, err, limit in
               (("attitude", "deg", att, DIVERGED_ATTITUDE_DEG), ("force", "N", force, DIVERGED_FORCE_N))]
    reasons = [] if first_bad is None else [f"non-finite estimate from t = {first_bad:.2f} s"]
    reasons += [_describe(what, unit, s) for what, unit, s in lasting if s is not None]
    starts = [s.start_s for _, _, s in lasting if s is not None] + ([] if first_bad is None else [first_bad])
    return Verdict(non_finite=first_bad is not None, diverged=any(s is not None for _, _, s in lasting),
                   reason="; ".join(reasons) or None, since_s=min(starts) if starts else None,
                   max_attitude_error_deg=finite_max(att), max_force_error_n=finite_max(force))


def tilt_deg(q_wb: Array) -> Array:
    """The angle (N,) deg between the body z axis and the world's, of the attitudes ``q_wb``
    (N, 4) ``[w, x, y, z]``: ``acos(R_zz)``, ``R_zz = 1 - 2 (x^2 + y^2)``."""
    r_zz = 1.0 - 2.0 * (q_wb[:, 1] ** 2 + q_wb[:, 2] ** 2)
    return np.asarray(np.degrees(np.arccos(np.clip(r_zz, -1.0, 1.0))), dtype=np.float64)


def lost_control_s(ts: Mapping[str, Array]) -> float | None:
    """When (s) the vehicle first turned more than :data:`LOST_CONTROL_TILT_DEG` from upright
    (a non-finite attitude counts), or None."""
    lost = ~(tilt_deg(ts["q_true"]) <= LOST_CONTROL_TILT_DEG)
    return float(ts["t"][np.argmax(lost)]) if lost.any() else None


def truth_non_finite(ts: Mapping[str, Array]) -> bool:
    """Whether the simulated truth itself (the plant's state) has a non-finite number."""
    return not all(bool(np.all(np.isfinite(ts[k]))) for k in ("q_true", "r_true", "v_true", "omega_true"))
