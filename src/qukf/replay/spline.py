"""The cubic spline the calibration resamples the logged position by, in numpy (SciPy's
``scipy.interpolate`` takes about half a second to import, a quarter of a short replay).

:func:`not_a_knot_spline` equals ``scipy.interpolate.CubicSpline(t, y, axis=0)(tg)`` (its
default ``bc_type="not-a-knot"``) to round-off; a test checks it.

The spline is found, as SciPy does, through its slopes ``s_i`` at the knots. With
``h_i = t_{i+1} - t_i`` and the chord slopes ``m_i = (y_{i+1} - y_i) / h_i``, continuity of the
second derivative at each interior knot gives

    h_i s_{i-1} + 2 (h_{i-1} + h_i) s_i + h_{i-1} s_{i+1} = 3 (h_i m_{i-1} + h_{i-1} m_i),

and "not a knot" (the third derivative continuous at the second and the last-but-one knot)
closes the system with one row at each end:

    h_1 s_0 + (h_0 + h_1) s_1 = ((h_0 + 2 d) h_1 m_0 + h_0^2 m_1) / d,      d = t_2 - t_0.

The end rows are not diagonally dominant, so they are eliminated first: the first row taken
from the second (both hold ``h_1 s_0``) leaves ``(h_0 + h_1) s_1 + h_0 s_2``, and likewise at
the other end. The interior system, rows 1 .. N-2, is then closed and strictly diagonally
dominant, and :func:`solve_tridiagonal` solves it by cyclic reduction without pivoting (which
is stable there); ``s_0`` and ``s_{N-1}`` follow from the end rows.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

MIN_KNOTS = 4


def solve_tridiagonal(lower: Array, diag: Array, upper: Array, rhs: Array) -> Array:
    """``x`` (N, ...) with ``lower_i x_{i-1} + diag_i x_i + upper_i x_{i+1} = rhs_i``.

    ``lower``, ``diag``, ``upper`` (N,) (``lower[0]`` and ``upper[-1]`` are ignored); ``rhs``
    (N,) or (N, k). Parallel cyclic reduction: step ``j`` eliminates, from every row, its
    neighbours ``2^j`` rows away, so that after ``ceil(log2 N)`` steps of whole-array operations
    each row holds one unknown. No pivoting: the matrix must be diagonally dominant (cyclic
    reduction keeps it so, and is then stable)."""
    n = diag.size
    a = np.array(lower, dtype=np.float64)
    b = np.array(diag, dtype=np.float64)
    c = np.array(upper, dtype=np.float64)
    d = np.array(rhs, dtype=np.float64)
    extra = (1,) * (d.ndim - 1)
    a[0] = 0.0
    c[-1] = 0.0
    step = 1
    while step < n:
        # the neighbours `step` rows above and below; outside the system an identity row
        # (a = c = d = 0, b = 1), which changes nothing
        b_up, b_dn = np.ones(n), np.ones(n)
        a_up, c_up, a_dn, c_dn = (np.zeros(n) for _ in range(4))
        d_up, d_dn = np.zeros(d.shape), np.zeros(d.shape)
        b_up[step:], a_up[step:], c_up[step:], d_up[step:] = b[:-step], a[:-step], c[:-step], d[:-step]
        b_dn[:-step], a_dn[:-step], c_dn[:-step], d_dn[:-step] = b[step:], a[step:], c[step:], d[step:]
        alpha = -a / b_up
        gamma = -c / b_dn
        b = b + alpha * c_up + gamma * a_dn
        d = d + alpha.reshape(-1, *extra) * d_up + gamma.reshape(-1, *extra) * d_dn
        a = alpha * a_up
        c = gamma * c_dn
        step *= 2
    x: Array = d / b.reshape(-1, *extra)
    return x


def not_a_knot_spline(t: Array, y: Array, tg: Array) -> Array:
    """The not-a-knot cubic spline through ``(t (N,), y (N, ...))`` at the times ``tg`` (M,),
    shape (M, ...); ``t`` strictly increasing, ``N >= 4``; beyond the ends the end pieces go on."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = t.size
    if n < MIN_KNOTS:
        raise ValueError(f"not_a_knot_spline: needs at least {MIN_KNOTS} knots, got {n}")
    if not np.all(np.diff(t) > 0.0):
        raise ValueError("not_a_knot_spline: the knot times must be strictly increasing")
    extra = (1,) * (y.ndim - 1)
    h = np.diff(t)
    hc = h.reshape(-1, *extra)
    m = np.diff(y, axis=0) / hc
    # interior rows i = 1 .. n-2 (see the module docstring)
    lower = h[1:].copy()
    diag = 2.0 * (h[:-1] + h[1:])
    upper = h[:-1].copy()
    rhs = 3.0 * (hc[1:] * m[:-1] + hc[:-1] * m[1:])
    # the end rows, and their elimination from the first and last interior rows
    d0 = t[2] - t[0]
    rhs0 = ((h[0] + 2.0 * d0) * h[1] * m[0] + h[0] ** 2 * m[1]) / d0
    d1 = t[-1] - t[-3]
    rhs1 = (h[-1] ** 2 * m[-2] + (2.0 * d1 + h[-1]) * h[-2] * m[-1]) / d1
    diag[0] -= d0
    rhs[0] = rhs[0] - rhs0
    diag[-1] -= d1
    rhs[-1] = rhs[-1] - rhs1
    s = np.empty(y.shape)
    s[1:-1] = solve_tridiagonal(lower, diag, upper, rhs)
    s[0] = (rhs0 - d0 * s[1]) / h[1]
    s[-1] = (rhs1 - d1 * s[-2]) / h[-2]
    # each piece as a cubic in z = tg - t_k: ((c3 z + c2) z + s_k) z + y_k
    k = np.clip(np.searchsorted(t, tg, side="right") - 1, 0, n - 2)
    tmp = (s[:-1] + s[1:] - 2.0 * m) / hc
    c3 = tmp / hc
    c2 = (m - s[:-1]) / hc - tmp
    z = (np.asarray(tg, dtype=np.float64) - t[k]).reshape(-1, *extra)
    out: Array = ((c3[k] * z + c2[k]) * z + s[k]) * z + y[k]
    return out
