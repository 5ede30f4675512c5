"""An independent check of a replay's force estimate and its uncertainty: the force the log's
own motion says was applied, and how often the estimate's ±2σ band holds it.

The reference is the rigid body's force balance with the input the estimators were fed
(calibrated, when a calibration is applied) and the drag they assume::

    F_ref,w = m (a_w + g e_z) - R F_b' + R (d * v_b)        (N, world; v_b = R^T v_w)

with ``a_w`` and ``v_w`` from the logged position, differentiated offline by the calibration's
Savitzky-Golay filter (:func:`qukf.replay.calibration.kinematics`), and the input terms
smoothed by the same filter, so that both sides see the same low-pass. It uses no filter, no
process noise and no sensor noise model: it shares only the log and the model's equations with
the estimators. It is centred (non-causal) and smoothed over
:data:`~qukf.replay.calibration.SMOOTH_S`, so it follows a force change a little earlier and
more softly than a causal estimate can; that disagreement counts against the estimate.

:func:`band_coverage` is the share of a window's grid points at which each force component of
the estimate lies within :data:`BAND_SIGMAS` of its standard deviation from the reference. For a
consistent estimate and an exact reference it is about 0.95; far below, the estimate is
overconfident (or biased); at 1.0 with a wide band, the band says little.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qukf.logs import FlightLog, LogError
from qukf.models.params import ModelParams
from qukf.replay.calibration import Calibration, kinematics
from qukf.replay.run import History
from qukf.replay.stream import LogInput

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# The band's half width, in the estimate's standard deviations (a two-sided 95 % band for a
# Gaussian error).
BAND_SIGMAS = 2.0
FORCE_LABELS = ("Fx", "Fy", "Fz")


@dataclass(frozen=True)
class ReferenceForce:
    """The reference force on the calibration's uniform grid: ``t`` (M,) s, ``f_w`` (M, 3) N
    (world, z up), ``ok`` (M,) True where every signal has a sample near."""

    t: Array
    f_w: Array
    ok: BoolArray


def reference_force(log: FlightLog, u_in: LogInput, calibration: Calibration | None,
                    params: ModelParams) -> ReferenceForce:
    """The reference of the module docstring for the replay of ``log`` with the input ``u_in``
    (calibrated by ``calibration`` when given: the input the estimators were fed) and the mass,
    gravity and drag of ``params``. :class:`LogError` when the log is too short to
    differentiate."""
    u = calibration.apply(u_in.u) if calibration is not None else u_in.u
    k = kinematics(log, u_in.t, u)
    d = np.asarray(params.drag_n_per_m_s, dtype=np.float64)
    v_b = np.einsum("mji,mj->mi", k.R, k.v_w)  # R^T v_w
    body = k.u[:, :3] - d * v_b  # the rotors' force and the drag, body (N)
    thrust_w = k.smooth(np.einsum("mij,mj->mi", k.R, body))
    f = params.mass_kg * (k.a_w + np.array([0.0, 0.0, params.gravity_m_s2])) - thrust_w
    return ReferenceForce(k.t, f, k.ok)


def _held(t: Array, values: Array, tg: Array) -> Array:
    """``values`` (K, ...) recorded at ``t`` (K,) held (zero-order) at ``tg`` (M,), clamped to
    the first row before ``t[0]``."""
    return values[np.clip(np.searchsorted(t, tg, side="right") - 1, 0, None)]


def band_coverage(h: History, ref: ReferenceForce, t0: float, t1: float) -> dict[str, Any]:
    """Over the reference's grid points in ``[t0, t1)`` (where it is defined and the estimation
    has started): ``band_coverage`` per force axis, the share inside ``±BAND_SIGMAS σ``;
    ``difference_rms_n`` (3,) the RMS of estimate minus reference (N); ``reference_mean_n`` (3,)
    the reference's mean (N); ``points``. NaN shares when the window has no point."""
    sel = ref.ok & (ref.t >= max(t0, float(h.t[0]))) & (ref.t < t1)
    tg = ref.t[sel]
    out: dict[str, Any] = {"points": int(tg.size), "sigmas": BAND_SIGMAS}
    if tg.size == 0:
        out.update({"band_coverage": dict.fromkeys(FORCE_LABELS, math.nan),
                    "difference_rms_n": [math.nan] * 3, "reference_mean_n": [math.nan] * 3})
        return out
    est = _held(h.t, h.wrench[:, :3], tg)
    sigma = np.sqrt(np.diagonal(_held(h.t_recorded, h.wrench_cov, tg), axis1=1, axis2=2)[:, :3])
    diff = est - ref.f_w[sel]
    inside = np.abs(diff) <= BAND_SIGMAS * sigma
    out.update({"band_coverage": dict(zip(FORCE_LABELS, inside.mean(axis=0).tolist(), strict=True)),
                "difference_rms_n": np.sqrt(np.mean(diff**2, axis=0)).tolist(),
                "reference_mean_n": ref.f_w[sel].mean(axis=0).tolist()})
    return out


def try_reference_force(log: FlightLog, u_in: LogInput, calibration: Calibration | None,
                        params: ModelParams | None) -> tuple[ReferenceForce | None, str]:
    """:func:`reference_force`, or ``(None, why)`` when it cannot be made (no params, a log too
    short to differentiate)."""
    if params is None:
        return None, "no model parameters"
    try:
        return reference_force(log, u_in, calibration, params), ""
    except LogError as exc:
        return None, str(exc)
