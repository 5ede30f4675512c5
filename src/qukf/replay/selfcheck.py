"""A replay's check of itself: whether each sensor's innovations are as large as the filter
expects them to be, and whether a fitted calibration is plausible.

**Consistency per sensor.** On the judged windows (the replay's statistics windows), a
sensor's normalised innovation squared (NIS) should follow a chi-square law with the sensor's
residual dimension as its degrees of freedom. The verdict:

* ``consistent`` when at least :data:`INSIDE_MIN` of its NIS values lie inside the two-sided
  95 % band of that law;
* otherwise ``overconfident`` when the mean NIS exceeds the degrees of freedom: the innovations
  are larger than the filter's covariance says, so it believes the sensor or its own
  prediction more than the data support, and the force's ±2σ band is too narrow;
* otherwise ``underconfident``: the innovations are smaller than expected, and the force's
  band is wider than its errors.

A sensor with fewer than :data:`MIN_SAMPLES` NIS values in the windows gets no verdict
(``null``). The share inside and not the mean decides first, because NIS values are
correlated over time and have heavy tails (gate rejections); the mean says which way.

**Calibration.** A fitted thrust scale outside :data:`PLAUSIBLE_THRUST_SCALE` is warned about:
the window most likely holds a load or a contact, which the scale absorbs (a payload reads as a
weaker thrust), or the vehicle file's mass or thrust limits are not the vehicle's. A replay
with no calibration whose window's mean vertical force exceeds :data:`UNCALIBRATED_FORCE_OF_WEIGHT`
of the vehicle's weight is warned about too: that is most often the flight stack's thrust model
against the vehicle file's mass, not a push, and a calibration removes it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from qukf._chi2 import chi2_quantile
from qukf.replay.defaults import NOISE_FLOORS
from qukf.replay.stream import NIS_BAND
from qukf.sensors import UNITS

# A sensor is consistent when at least this share of its NIS values lies inside their band.
INSIDE_MIN = 0.8
# Fewer NIS values than this in the judged windows: no verdict.
MIN_SAMPLES = 20
# A variance within this relative distance of its floor sits at it (a fitted one is the floor
# times a scale and its inverse, to round-off).
FLOOR_RTOL = 1e-9
# A fitted thrust scale outside this range is implausible (-).
PLAUSIBLE_THRUST_SCALE = (0.5, 2.0)
# Without a calibration, a window's mean vertical force beyond this share of the vehicle's
# weight is warned about (-): a flight stack's thrust model off by tens of per cent (the X8's
# logged hover thrust is 40 % above its weight) reads as a steady vertical force of that size,
# which a push held over a whole window seldom is.
UNCALIBRATED_FORCE_OF_WEIGHT = 0.1


def inside_band_count(nis: np.ndarray, dof: int) -> int:
    """How many of the finite NIS values ``nis`` lie inside the two-sided 95 % chi-square band
    of ``dof`` degrees of freedom (:data:`~qukf.replay.stream.NIS_BAND`)."""
    lo, hi = (chi2_quantile(p, dof) for p in NIS_BAND)
    return int(np.count_nonzero((nis >= lo) & (nis <= hi)))


def sensor_consistency(nis: np.ndarray, t: np.ndarray, dof: int,
                       windows: Sequence[tuple[float, float]]) -> dict[str, Any]:
    """The NIS ``nis`` (K,) of one sensor at the update times ``t`` (K,) s, over ``windows``:
    ``{"nis_inside_fraction", "nis_mean", "dof", "samples", "verdict"}`` (see the module
    docstring; the fraction, the mean and the verdict are None without enough samples)."""
    judged = np.zeros(t.shape, dtype=np.bool_)
    for a, b in windows:
        judged |= (t >= a) & (t <= b)
    v = nis[judged & np.isfinite(nis)]
    out: dict[str, Any] = {"nis_inside_fraction": None, "nis_mean": None, "dof": dof, "samples": int(v.size),
                           "verdict": None}
    if v.size < MIN_SAMPLES:
        return out
    inside = inside_band_count(v, dof) / v.size
    mean = float(np.mean(v))
    verdict = "consistent" if inside >= INSIDE_MIN else "overconfident" if mean > dof else "underconfident"
    return {**out, "nis_inside_fraction": inside, "nis_mean": mean, "verdict": verdict}


WHAT_IT_MEANS = {
    "overconfident": "its innovations are larger than the filter expects, so the force's ±2σ band is too narrow "
                     "to be believed",
    "underconfident": "its innovations are smaller than the filter expects, so the force's ±2σ band is wider than "
                      "its errors",
}


def floored_sensors(tuning: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The sensors of an estimator's ``tuning`` (``replay.json``'s, :meth:`Tuning.to_json
    <qukf.replay.tuning.Tuning.to_json>`) whose variance, taken from the log or fitted, sits at
    its floor (:data:`qukf.replay.defaults.NOISE_FLOORS`, its smallest component within
    :data:`FLOOR_RTOL`): the log's own noise estimate, or the fit, would have gone below it.
    ``{sensor: {"sigma", "unit"}}``."""
    out: dict[str, dict[str, Any]] = {}
    for key, entry in tuning.items():
        parts = key.split(".")
        if len(parts) != 3 or parts[0] != "sensors" or parts[2] != "variance":
            continue
        sensor = parts[1]
        floor = NOISE_FLOORS.get(sensor, 0.0)
        if floor > 0.0 and entry.get("source") in ("log", "fitted") and min(entry["value"]) <= floor**2 * (
                1.0 + FLOOR_RTOL):
            out[sensor] = {"sigma": floor, "unit": UNITS[sensor].unit}
    return out


def consistency_warnings(estimator: str, consistency: Mapping[str, Mapping[str, Any]],
                         floored: Mapping[str, Mapping[str, Any]] | None = None) -> list[str]:
    """One line for each sensor of ``estimator`` whose verdict is not ``consistent``.
    ``floored``: the sensors whose noise is held at its floor (:func:`floored_sensors`); an
    underconfident one's line says so, since the floor, not the log's noise, sets its band."""
    out = []
    for sensor, c in consistency.items():
        if c["verdict"] in WHAT_IT_MEANS:
            line = (f"{estimator}: {sensor}: NIS inside its 95 % band on {100 * c['nis_inside_fraction']:.0f} % "
                    f"of {c['samples']} samples (at least {100 * INSIDE_MIN:.0f} % expected), mean "
                    f"{c['nis_mean']:.3g} for {c['dof']} degrees of freedom: {c['verdict']}; "
                    f"{WHAT_IT_MEANS[c['verdict']]}")
            floor = (floored or {}).get(sensor)
            if floor is not None and c["verdict"] == "underconfident":
                line += (f" (its noise is held at the floor, σ >= {floor['sigma']:g} {floor['unit']}: the log's "
                         f"{sensor} is smoother than that, most often a flight stack's filtered signal, which the "
                         f"filter is not allowed to trust further)")
            out.append(line)
    return out


def calibration_warnings(thrust_scale: float | None, fitted: bool) -> list[str]:
    """A line when a thrust scale fitted on this log is implausible (empty otherwise)."""
    lo, hi = PLAUSIBLE_THRUST_SCALE
    if thrust_scale is None or not fitted or (lo <= thrust_scale <= hi and math.isfinite(thrust_scale)):
        return []
    return [f"calibration: the fitted thrust scale {thrust_scale:.3g} is implausible (outside {lo:g} to {hi:g}): the "
            f"window may hold a load or a contact, which the scale absorbs; calibrate on a flight without them and "
            f"apply it here with --calibration FILE, or check the vehicle file's mass and thrust limits"]


def uncalibrated_warnings(estimator: str, windows: Sequence[Mapping[str, Any]], weight_n: float) -> list[str]:
    """For a replay with no calibration: a line for each of ``estimator``'s ``windows``
    (:func:`~qukf.replay.run.window_stats`) whose mean vertical force (N, world z) exceeds
    :data:`UNCALIBRATED_FORCE_OF_WEIGHT` of ``weight_n``."""
    out = []
    for w in windows:
        fz = float(w["force_mean_n"][2])
        if abs(fz) > UNCALIBRATED_FORCE_OF_WEIGHT * weight_n:
            out.append(f"{estimator}: {w['t0']:.2f}..{w['t1']:.2f} s: a mean vertical force of {fz:+.2f} N, "
                       f"{100 * abs(fz) / weight_n:.0f} % of the vehicle's weight, with no calibration: most often "
                       f"the logged thrust and the vehicle file's mass disagree, not a push; calibrate on a "
                       f"contact-free hover (--calibrate auto, or --calibrate T0:T1), or apply another flight's with "
                       f"--calibration FILE")
    return out
