"""A logged flight on a uniform time grid, differentiated offline: the motion that the
calibration fits the input to and the reference force checks the estimate against.

The logged position is interpolated onto a uniform grid of :data:`GRID_HZ` (a not-a-knot
cubic spline through the valid samples) and **differentiated** by a Savitzky-Golay filter
(:data:`SMOOTH_S` long, cubic) into ``v_w`` and ``a_w``; the logged body rate likewise into
``omega_dot_b``; the attitude is interpolated (normalised linear), the input held (zero-order
hold, as logged). The filter is centred, so this is offline and non-causal: it is for the fit
and the check only, never for the replay.

One grid per log. Its points are ``t_k = t_0 + k / GRID_HZ`` from the position's first valid
sample ``t_0`` to its last; :func:`kinematics` gives the points of a span, and
:func:`kinematics_blocks` the whole grid a block at a time. Both give, at every point, the
numbers of the whole grid computed at once (to round-off), so that a long log needs memory for
one block and not for its whole grid:

* the Savitzky-Golay filter is a fixed window of :data:`WINDOW_POINTS`, so a point is the same
  in any stretch of the grid that holds its window (a block is extended by that much on each
  side and the extension dropped; at the grid's own ends the filter's end rule applies, as for
  the whole grid);
* the spline is fitted to the knots of the stretch and :data:`SPLINE_MARGIN_KNOTS` more on each
  side. A not-a-knot cubic spline's end condition reaches into it by a factor of about
  ``2 - sqrt(3) = 0.27`` per knot, so 64 knots away it has fallen by ``1e-36``, far below the
  round-off of the numbers themselves.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qukf.logs import FlightLog, LogError
from qukf.quaternion import to_matrix
from qukf.replay.smoothing import savgol
from qukf.replay.spline import MIN_KNOTS, not_a_knot_spline

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# The uniform grid the log is resampled onto (Hz): the fastest logged input rate (the ACSL
# controller's 100 Hz); slower logs are interpolated up to it.
GRID_HZ = 100.0
# Length of the Savitzky-Golay window that differentiates position and rate (s), cubic: long
# enough that the second derivative of millimetre-noise mocap positions has a noise below
# 0.1 m/s^2 (0.2 N on the X8), short against the flights' manoeuvres (seconds).
SMOOTH_S = 0.5
SMOOTH_ORDER = 3
# The window in grid points (odd).
WINDOW_POINTS = round(SMOOTH_S * GRID_HZ) | 1
# A grid point is usable when a valid sample of each signal lies within this (s): PX4's
# position comes at 10 Hz (0.1 s apart), so a point is never farther than 0.05 s from one
# in a clean stretch; a longer gap (tracking lost, the estimator flagging itself invalid) is
# left out.
MAX_GAP_S = 0.15
# The knots beyond a stretch's own that its spline is fitted through (the module docstring).
SPLINE_MARGIN_KNOTS = 64
# The grid points kinematics_blocks gives at a time (about 1.5 kB each while a block is made).
BLOCK_POINTS = 1 << 13


def interpolate_quaternions(t: Array, q: Array, tg: Array) -> Array:
    """Unit quaternions (M, 4) at the times ``tg`` (M,) from samples ``(t (N,), q (N, 4))``:
    normalised linear interpolation between the neighbours (the second one's sign aligned to
    the first), held at the ends."""
    k = np.clip(np.searchsorted(t, tg, side="right") - 1, 0, max(t.size - 2, 0))
    if t.size == 1:
        return np.repeat(q[:1], tg.size, axis=0)
    q0, q1 = q[k], q[k + 1]
    sign = np.where(np.sum(q0 * q1, axis=1) < 0.0, -1.0, 1.0)[:, None]
    span = t[k + 1] - t[k]
    w = np.clip((tg - t[k]) / np.where(span > 0.0, span, 1.0), 0.0, 1.0)[:, None]
    out = (1.0 - w) * q0 + w * sign * q1
    result: Array = out / np.linalg.norm(out, axis=1, keepdims=True)
    return result


def near_samples(t: Array, tg: Array, max_gap_s: float = MAX_GAP_S) -> BoolArray:
    """(M,) True where a sample time of ``t`` lies within ``max_gap_s`` of ``tg``."""
    if t.size == 0:
        return np.zeros(tg.shape, dtype=np.bool_)
    k = np.clip(np.searchsorted(t, tg), 1, t.size - 1) if t.size > 1 else np.zeros(tg.shape, dtype=np.int64)
    d = np.abs(t[k] - tg)
    if t.size > 1:
        d = np.minimum(d, np.abs(t[k - 1] - tg))
    out: BoolArray = d <= max_gap_s
    return out


def hold(t: Array, values: Array, tg: Array) -> tuple[Array, BoolArray]:
    """Zero-order hold: the last sample at or before each ``tg``; ``(values (M, k), defined (M,))``."""
    k = np.searchsorted(t, tg, side="right") - 1
    defined = k >= 0
    return values[np.clip(k, 0, None)], defined


@dataclass(frozen=True)
class Kinematics:
    """The log on (a stretch of) its grid: ``t`` (M,) s; ``r_w``, ``v_w``, ``a_w`` (M, 3) world
    (m, m/s, m/s^2); ``R`` (M, 3, 3) body -> world; ``omega_b``, ``omega_dot_b`` (M, 3) body
    (rad/s, rad/s^2); ``u`` (M, 6) the logged input held (N, N m, body); ``ok`` (M,) every
    signal has a sample near; ``window_points``: the filter's length in grid points."""

    t: Array
    r_w: Array
    v_w: Array
    a_w: Array
    R: Array
    omega_b: Array
    omega_dot_b: Array
    u: Array
    ok: BoolArray
    window_points: int

    def smooth(self, x: Array) -> Array:
        """The Savitzky-Golay smoothing (deriv 0) of ``x`` (M, ...) along the stretch (its ends
        taken as the series' ends)."""
        return savgol(x, self.window_points, SMOOTH_ORDER)

    def part(self, keep: slice) -> Kinematics:
        """The points ``keep`` of the stretch (views, no copy)."""
        arrays = {f.name: getattr(self, f.name)[keep] for f in dataclasses.fields(self) if f.name != "window_points"}
        return dataclasses.replace(self, **arrays)


@dataclass(frozen=True)
class _Signals:
    """A log's valid position, attitude and rate samples at distinct times, and its grid: ``t0``
    (s) the first point, ``points`` how many."""

    tp: Array
    p: Array
    tq: Array
    q: Array
    tr: Array
    w: Array
    t0: float
    points: int


def _strictly_increasing(t: Array, v: Array) -> tuple[Array, Array]:
    """Samples with repeated time stamps merged (the first kept): interpolation needs distinct
    times. The arrays themselves (no copy) when the times are distinct already."""
    keep = np.ones(t.shape, dtype=np.bool_)
    keep[1:] = np.diff(t) > 0.0
    if keep.all():
        return t, v
    return t[keep], v[keep]


def _points(t0: float, t1: float) -> int:
    return math.floor((t1 - t0) / (1.0 / GRID_HZ)) + 1


def grid_points(log: FlightLog) -> int:
    """How many points the log's grid has (0 without a valid position sample)."""
    tp, _ = log.require("position").valid_samples()
    return _points(float(tp[0]), float(tp[-1])) if tp.size else 0


def _signals(log: FlightLog) -> _Signals:
    tp, p = _strictly_increasing(*log.require("position").valid_samples())
    tq, q = log.require("attitude").valid_samples()
    tr, w = _strictly_increasing(*log.require("rate").valid_samples())
    for name, t in (("position", tp), ("attitude", tq), ("rate", tr)):
        if t.size < MIN_KNOTS:
            raise LogError(f"{log.path}: the {name} stream has {t.size} valid samples at distinct times, "
                           "too few to calibrate")
    return _Signals(tp, p, tq, q, tr, w, float(tp[0]), _points(float(tp[0]), float(tp[-1])))


def _span_points(log: FlightLog, s: _Signals, span_s: tuple[float, float] | None) -> tuple[int, int]:
    """The grid points ``[i0, i1)`` within ``span_s`` (all of them by default); :class:`LogError`
    when they are fewer than the filter's window."""
    i0, i1 = 0, s.points
    if span_s is not None:
        h = 1.0 / GRID_HZ
        i0 = max(i0, math.ceil((span_s[0] - s.t0) / h))
        i1 = min(i1, math.floor((span_s[1] - s.t0) / h) + 1)
    if i1 - i0 < WINDOW_POINTS:
        raise LogError(f"{log.path}: {max(i1 - i0 - 1, 0) / GRID_HZ:.3f} s of position is too short to calibrate "
                       f"(needs {SMOOTH_S} s)")
    return i0, i1


def _on_grid(s: _Signals, u_t: Array, u: Array, a: int, b: int) -> Kinematics:
    """The kinematics of the grid points ``[a, b)``, computed on them alone (the filter's end
    rule at both ends; the spline through their knots and SPLINE_MARGIN_KNOTS more each side)."""
    h = 1.0 / GRID_HZ
    tg = s.t0 + h * np.arange(a, b)
    k0 = max(int(np.searchsorted(s.tp, tg[0], side="right")) - 1 - SPLINE_MARGIN_KNOTS, 0)
    k1 = min(int(np.searchsorted(s.tp, tg[-1], side="left")) + 1 + SPLINE_MARGIN_KNOTS, s.tp.size)
    k0 = max(min(k0, k1 - MIN_KNOTS), 0)
    r = not_a_knot_spline(s.tp[k0:k1], s.p[k0:k1], tg)
    n = WINDOW_POINTS
    v = savgol(r, n, SMOOTH_ORDER, deriv=1, delta=h)
    acc = savgol(r, n, SMOOTH_ORDER, deriv=2, delta=h)
    R = to_matrix(interpolate_quaternions(s.tq, s.q, tg))
    omega = np.stack([np.interp(tg, s.tr, s.w[:, k]) for k in range(3)], axis=1)
    omega_s = savgol(omega, n, SMOOTH_ORDER)
    omega_dot = savgol(omega, n, SMOOTH_ORDER, deriv=1, delta=h)
    uh, defined = hold(u_t, u, tg)
    ok = near_samples(s.tp, tg) & near_samples(s.tq, tg) & near_samples(s.tr, tg) & defined
    return Kinematics(tg, r, v, acc, R, omega_s, omega_dot, uh, ok, n)


def kinematics(log: FlightLog, u_t: Array, u: Array, span_s: tuple[float, float] | None = None) -> Kinematics:
    """The log's position, attitude, rate and input ``(u_t (N,), u (N, 6))`` at the points of
    its grid within ``span_s`` (s; default: all of them), with the derivatives of the module
    docstring. :class:`LogError` when there is too little to use."""
    s = _signals(log)
    i0, i1 = _span_points(log, s, span_s)
    half = WINDOW_POINTS // 2
    a, b = max(i0 - half, 0), min(i1 + half, s.points)
    return _on_grid(s, u_t, u, a, b).part(slice(i0 - a, i1 - a))


def kinematics_blocks(log: FlightLog, u_t: Array, u: Array, margin_points: int = WINDOW_POINTS // 2,
                      block_points: int = BLOCK_POINTS) -> Iterator[tuple[Kinematics, slice, int]]:
    """The log's whole grid (as :func:`kinematics`), ``block_points`` points at a time: each
    block's kinematics over its own points and ``margin_points`` more on each side (fewer at
    the grid's ends), the slice of its own points in it, and the index of its first own point
    on the grid (of :func:`grid_points`). A caller that filters the block again (``smooth``)
    asks for a margin of a window more, and keeps only its own points.
    :class:`LogError` when there is too little to use."""
    s = _signals(log)
    _span_points(log, s, None)
    margin = max(margin_points, WINDOW_POINTS // 2)
    for i0 in range(0, s.points, block_points):
        i1 = min(i0 + block_points, s.points)
        b = min(i1 + margin, s.points)
        a = max(min(i0 - margin, b - WINDOW_POINTS), 0)  # never shorter than the filter's window
        yield _on_grid(s, u_t, u, a, b), slice(i0 - a, i1 - a), i0
