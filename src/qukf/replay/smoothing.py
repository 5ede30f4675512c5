"""The Savitzky-Golay filter the calibration and the reference check differentiate the log by,
in numpy (SciPy's ``scipy.signal`` takes about a second to import, more than a short replay).

Over each window of ``window`` samples (odd), a polynomial of degree ``order`` is fitted by least
squares, and its ``deriv``-th derivative at the window's centre is the filtered value: a fixed
linear combination of the window's samples. At the series' ends (the first and last
``window // 2`` samples), the polynomial fitted to the first (last) ``window`` samples is
evaluated at their positions: SciPy's ``mode="interp"``. The results equal
``scipy.signal.savgol_filter(x, window, order, deriv, delta, axis=0, mode="interp")`` to
round-off (a test checks it).

With the positions ``s = 0 .. window-1`` of a window, centred and scaled, ``u = (s - c) / L``
(``c = L = window // 2``), the Vandermonde matrix ``V[s, p] = u_s^p`` and its pseudo-inverse
``V+`` (the least-squares fit ``coefficients = V+ x``), the ``deriv``-th derivative at the
positions ``s_i`` is ``E V+ x`` with ``E[i, p] = p!/(p - deriv)! u_i^(p - deriv)`` (0 for
``p < deriv``), divided by ``(delta L)^deriv``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def _check(window: int, order: int, deriv: int) -> None:
    if window < 1 or window % 2 == 0:
        raise ValueError(f"savgol: the window must be a positive odd number of samples, got {window}")
    if not 0 <= order < window:
        raise ValueError(f"savgol: the order must lie in [0, window), got {order} for a window of {window}")
    if deriv < 0:
        raise ValueError(f"savgol: the derivative must be >= 0, got {deriv}")


def _derivative_rows(u: Array, order: int, deriv: int) -> Array:
    """``E`` (len(u), order + 1): the ``deriv``-th derivative of ``u^p`` at each ``u``."""
    E = np.zeros((u.size, order + 1))
    for p in range(deriv, order + 1):
        E[:, p] = math.factorial(p) / math.factorial(p - deriv) * u ** (p - deriv)
    return E


def _fit_matrix(window: int, order: int, deriv: int, delta: float, positions: Array) -> Array:
    """``E V+ / delta^deriv`` (len(positions), window): the window's samples to the fitted
    polynomial's ``deriv``-th derivative at ``positions`` (0 .. window-1). The polynomial is in
    ``u = (s - c) / L``, the positions centred on the window and scaled into [-1, 1], which keeps
    ``V`` well conditioned; each derivative then carries a factor ``1 / L``."""
    c = window // 2
    L = float(max(c, 1))
    u = (np.arange(window, dtype=np.float64) - c) / L
    V = u[:, None] ** np.arange(order + 1)
    E = _derivative_rows((positions - c) / L, order, deriv)
    out: Array = E @ np.linalg.pinv(V) / (delta * L) ** deriv
    return out


def savgol_weights(window: int, order: int, deriv: int = 0, delta: float = 1.0) -> Array:
    """(window,) the weights of the window's samples, oldest first, that give the filtered value
    at its centre (the correlation kernel: SciPy's ``savgol_coeffs(..., use="dot")``)."""
    _check(window, order, deriv)
    return _fit_matrix(window, order, deriv, delta, np.array([window // 2], dtype=np.float64))[0]


def savgol(x: ArrayLike, window: int, order: int, deriv: int = 0, delta: float = 1.0) -> Array:
    """The Savitzky-Golay filter of ``x`` (N, ...) along its first axis (see the module
    docstring); ``delta`` the sample interval (the derivative's unit is x's per delta^deriv).
    ``ValueError`` for a bad window or a series shorter than it."""
    _check(window, order, deriv)
    a = np.asarray(x, dtype=np.float64)
    n = a.shape[0]
    if n < window:
        raise ValueError(f"savgol: {n} samples, fewer than the window of {window}")
    flat = a.reshape(n, -1)
    half = window // 2
    out = np.empty_like(flat)
    h = savgol_weights(window, order, deriv, delta)
    windows = np.lib.stride_tricks.sliding_window_view(flat, window, axis=0)  # (n - window + 1, k, window)
    out[half : n - half] = windows @ h
    edge_first = _fit_matrix(window, order, deriv, delta, np.arange(half, dtype=np.float64))
    edge_last = _fit_matrix(window, order, deriv, delta, np.arange(window - half, window, dtype=np.float64))
    out[:half] = edge_first @ flat[:window]
    out[n - half :] = edge_last @ flat[n - window :]
    return out.reshape(a.shape)
