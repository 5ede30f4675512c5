"""An independent check of a replay's force estimate and its uncertainty: the force the log's
own motion says was applied, and how often the estimate's ±2σ band holds it.

The reference is the rigid body's force balance with the input the estimators were fed
(calibrated, when a calibration is applied) and the drag they assume::

    F_ref,w = m (a_w + g e_z) - R F_b' + R (d * v_b)        (N, world; v_b = R^T v_w)

with ``a_w`` and ``v_w`` from the logged position, differentiated offline by the calibration's
Savitzky-Golay filter (:mod:`qukf.replay.kinematics`), and the input terms
smoothed by the same filter, so that both sides see the same low-pass. It uses no filter, no
process noise and no sensor noise model: it shares only the log and the model's equations with
the estimators. It is centred (non-causal) and smoothed over
:data:`~qukf.replay.kinematics.SMOOTH_S`, so it follows a force change a little earlier and
more softly than a causal estimate can; that disagreement counts against the estimate.

The reference has noise of its own: the position's, differentiated twice. Its standard
deviation per axis, ``sigma_ref = m sigma_r |c|``, takes the position noise ``sigma_r`` from the
log itself (a robust high-frequency estimate: the median absolute second difference of the
valid samples, ``sigma_r^2 = (1.4826 MAD)^2 / 6`` for white noise) and ``|c|``, the norm of the
Savitzky-Golay second-derivative coefficients at the position's own sample interval. With
motion-capture positions (0.1 mm) it is a few mN; with 10 mm positions at 100 Hz, about 0.1 N
per kilogram.

:func:`band_coverage` is the share of a window's grid points at which each force component of
the estimate lies within :data:`BAND_SIGMAS` standard deviations of the reference, the two
spreads combined (``sqrt(sigma_est^2 + sigma_ref^2)``). For a consistent estimate it is about
0.95; far below, the estimate is overconfident (or biased); at 1.0 with a wide band, the band
says little.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qukf.logs import FlightLog, LogError
from qukf.models.params import ModelParams
from qukf.replay.calibration import Calibration
from qukf.replay.defaults import white_noise_sigma
from qukf.replay.kinematics import (
    BLOCK_POINTS,
    SMOOTH_ORDER,
    SMOOTH_S,
    WINDOW_POINTS,
    grid_points,
    kinematics_blocks,
)
from qukf.replay.run import History
from qukf.replay.smoothing import savgol_weights
from qukf.replay.stream import LogInput

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# The band's half width, in the estimate's standard deviations (a two-sided 95 % band for a
# Gaussian error).
BAND_SIGMAS = 2.0
FORCE_LABELS = ("Fx", "Fy", "Fz")
# Below this share inside the band on some axis, a window's band is warned about: the share the
# self-check asks of the NIS (qukf.replay.selfcheck.INSIDE_MIN) for the same two-sided 95 % band.
BAND_COVERAGE_MIN = 0.8
# Windows with fewer grid points are not warned about (0.2 s at 100 Hz).
BAND_MIN_POINTS = 20
# The grid points band_coverage takes at a time (its temporaries are this long).
REFERENCE_BLOCK_POINTS = 1 << 16


@dataclass(frozen=True)
class ReferenceForce:
    """The reference force on the calibration's uniform grid: ``t`` (M,) s, ``f_w`` (M, 3) N
    (world, z up), ``ok`` (M,) True where every signal has a sample near; ``sigma_n`` (3,) N its
    own noise's standard deviation per axis (the module docstring)."""

    t: Array
    f_w: Array
    ok: BoolArray
    sigma_n: Array


def second_derivative_gain(dt_s: float) -> float:
    """The noise gain (1/s^2) of the Savitzky-Golay second derivative (cubic, over
    :data:`~qukf.replay.kinematics.SMOOTH_S`) on samples ``dt_s`` apart: the norm of its
    coefficients."""
    n = max(round(SMOOTH_S / dt_s) | 1, (SMOOTH_ORDER + 2) | 1)  # odd, and longer than the cubic
    return float(np.linalg.norm(savgol_weights(n, SMOOTH_ORDER, deriv=2, delta=dt_s)))


def reference_blocks(log: FlightLog, u_in: LogInput, calibration: Calibration | None, params: ModelParams,
                     block_points: int = BLOCK_POINTS) -> tuple[Array, Iterator[ReferenceForce]]:
    """The reference of the module docstring for the replay of ``log`` with the input ``u_in``
    (calibrated by ``calibration`` when given: the input the estimators were fed; the
    calibration, affine row by row, is applied to the held input, the same numbers as holding
    the calibrated input) and the mass, gravity and drag of ``params``, on the log's grid:
    its noise ``sigma_n`` (3,) N, and the reference itself ``block_points`` grid points at a
    time, in time order (each block a :class:`ReferenceForce` of its own points; together the
    same numbers, to round-off, as the whole grid at once). :class:`LogError`, when the log is
    too short to differentiate, comes from the first block."""
    d = np.asarray(params.drag_n_per_m_s, dtype=np.float64)
    g_w = np.array([0.0, 0.0, params.gravity_m_s2])
    tp, r = log.require("position").valid_samples()
    dt = float(np.median(np.diff(tp))) if tp.size > 1 else math.nan
    sigma = params.mass_kg * white_noise_sigma(r) * (second_derivative_gain(dt) if dt > 0 else math.nan)

    def blocks() -> Iterator[ReferenceForce]:
        # The thrust is smoothed again over the block, so a block carries a window more on each
        # side than its derivatives need: its own points then see the numbers of the whole grid.
        for k, keep, _ in kinematics_blocks(log, u_in.t, u_in.u, 2 * (WINDOW_POINTS // 2), block_points):
            u = calibration.apply(k.u) if calibration is not None else k.u
            v_b = np.einsum("mji,mj->mi", k.R, k.v_w)  # R^T v_w
            body = u[:, :3] - d * v_b  # the rotors' force and the drag, body (N)
            thrust_w = k.smooth(np.einsum("mij,mj->mi", k.R, body))
            yield ReferenceForce(k.t[keep], params.mass_kg * (k.a_w[keep] + g_w) - thrust_w[keep], k.ok[keep], sigma)

    return sigma, blocks()


def reference_force(log: FlightLog, u_in: LogInput, calibration: Calibration | None,
                    params: ModelParams, block_points: int = BLOCK_POINTS) -> ReferenceForce:
    """:func:`reference_blocks` over the whole grid, in one :class:`ReferenceForce`.
    :class:`LogError` when the log is too short to differentiate."""
    sigma, blocks = reference_blocks(log, u_in, calibration, params, block_points)
    m = grid_points(log)
    t, f_w, ok = np.empty(m), np.empty((m, 3)), np.empty(m, dtype=np.bool_)
    i = 0
    for b in blocks:
        own = slice(i, i + b.t.size)
        t[own], f_w[own], ok[own] = b.t, b.f_w, b.ok
        i = own.stop
    return ReferenceForce(t, f_w, ok, sigma)


def _held(t: Array, values: Array, tg: Array) -> Array:
    """``values`` (K, ...) recorded at ``t`` (K,) held (zero-order) at ``tg`` (M,), clamped to
    the first row before ``t[0]``."""
    return values[np.clip(np.searchsorted(t, tg, side="right") - 1, 0, None)]


class BandTally:
    """The sums of :func:`band_coverage` for the history ``h`` over ``[t0, t1)`` with the
    reference's noise ``sigma_n`` (3,) N, taken over the reference's grid in pieces
    (:meth:`add`, in time order, each piece's points where it is defined and the estimation
    has started), :meth:`result` at the end."""

    def __init__(self, h: History, t0: float, t1: float, sigma_n: Array) -> None:
        self.h, self.t0, self.t1 = h, max(t0, float(h.t[0])), t1
        self.sigma_n = np.asarray(sigma_n, dtype=np.float64)
        self.inside, self.sq, self.total = np.zeros(3), np.zeros(3), np.zeros(3)
        self.points = 0

    def add(self, ref: ReferenceForce) -> None:
        """Count the grid points of ``ref`` (a piece of the grid, in time order) in the window,
        :data:`REFERENCE_BLOCK_POINTS` at a time (the temporaries stay small)."""
        h = self.h
        sig_ref = np.nan_to_num(self.sigma_n, nan=0.0)
        i0, i1 = (int(i) for i in np.searchsorted(ref.t, [self.t0, self.t1], side="left"))
        for a in range(i0, i1, REFERENCE_BLOCK_POINTS):
            block = a + np.flatnonzero(ref.ok[a : min(a + REFERENCE_BLOCK_POINTS, i1)])
            self.points += block.size
            tb = ref.t[block]
            est = _held(h.t, h.wrench[:, :3], tb)
            # the variance at every update where the history has it (its full records may be thinned)
            var_est = (_held(h.t, h.force_var, tb) if h.force_var is not None
                       else np.diagonal(_held(h.t_recorded, h.wrench_cov, tb), axis1=1, axis2=2)[:, :3])
            fb = ref.f_w[block]
            diff = est - fb
            self.inside += np.count_nonzero(np.abs(diff) <= BAND_SIGMAS * np.sqrt(var_est + sig_ref**2), axis=0)
            self.sq += np.einsum("ij,ij->j", diff, diff)
            self.total += fb.sum(axis=0)

    def result(self) -> dict[str, Any]:
        """:func:`band_coverage`'s entry from the pieces added."""
        out: dict[str, Any] = {"points": self.points, "sigmas": BAND_SIGMAS, "reference_sigma_n": self.sigma_n.tolist()}
        if self.points == 0:
            out.update({"band_coverage": dict.fromkeys(FORCE_LABELS, math.nan),
                        "difference_rms_n": [math.nan] * 3, "reference_mean_n": [math.nan] * 3})
            return out
        n = float(self.points)
        out.update({"band_coverage": dict(zip(FORCE_LABELS, (self.inside / n).tolist(), strict=True)),
                    "difference_rms_n": np.sqrt(self.sq / n).tolist(), "reference_mean_n": (self.total / n).tolist()})
        return out


def band_coverage(h: History, ref: ReferenceForce, t0: float, t1: float) -> dict[str, Any]:
    """Over the reference's grid points in ``[t0, t1)`` (where it is defined and the estimation
    has started): ``band_coverage`` per force axis, the share inside ``±BAND_SIGMAS`` of the
    combined spread (the module docstring); ``difference_rms_n`` (3,) the RMS of estimate minus
    reference (N); ``reference_mean_n`` (3,) the reference's mean and ``reference_sigma_n`` (3,)
    its noise (N); ``points``. NaN shares when the window has no point."""
    tally = BandTally(h, t0, t1, ref.sigma_n)
    tally.add(ref)
    return tally.result()


def try_band_coverages(log: FlightLog, u_in: LogInput, calibration: Calibration | None, params: ModelParams | None,
                       windows: Sequence[tuple[History, float, float]]) -> tuple[list[dict[str, Any]] | None, str]:
    """:func:`band_coverage` of each ``(history, t0, t1)`` of ``windows`` against the reference
    of :func:`reference_blocks`, made once, a block at a time (it is never held whole), or
    ``(None, why)`` when it cannot be made (no params, a log too short to differentiate)."""
    if params is None:
        return None, "no model parameters"
    try:
        sigma, blocks = reference_blocks(log, u_in, calibration, params)
        tallies = [BandTally(h, t0, t1, sigma) for h, t0, t1 in windows]
        for block in blocks:
            for tally in tallies:
                tally.add(block)
    except LogError as exc:
        return None, str(exc)
    return [tally.result() for tally in tallies], ""


def band_warnings(estimator: str, windows: list[dict[str, Any]]) -> list[str]:
    """One line for each window of ``estimator`` (its ``reference`` entries) whose band holds the
    reference on less than :data:`BAND_COVERAGE_MIN` of its points along some axis."""
    out = []
    for w in windows:
        ref = w.get("reference")
        if ref is None or ref["points"] < BAND_MIN_POINTS:
            continue
        low = {k: v for k, v in ref["band_coverage"].items() if v < BAND_COVERAGE_MIN}
        if low:
            axes = ", ".join(f"{k} {100 * v:.0f} %" for k, v in low.items())
            out.append(f"{estimator}: {w['t0']:.2f}..{w['t1']:.2f} s: the force's ±{ref['sigmas']:g}σ band holds the "
                       f"force balance of the log's own motion (m a - R F) on only {axes} of the window (at least "
                       f"{100 * BAND_COVERAGE_MIN:.0f} % expected): the band is too narrow there, or the estimate "
                       f"biased")
    return out
