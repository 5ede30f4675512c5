"""A thin stateful wrapper over the pure UKF step functions of :mod:`qukf.filters.ukf_core`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import is_compiled, python_version
from qukf.filters.ukf_core import ukf_predict, ukf_update, ukf_weights

Array = NDArray[np.float64]
_EMPTY = np.zeros(0)

# A quaternion block of x0 whose norm differs from 1 by more than this is refused rather than
# silently renormalised: it is almost certainly not a quaternion (wrong layout, scalar last...).
QUATERNION_NORM_TOLERANCE = 1e-6


def _matrix(a: ArrayLike, name: str, n: int | None) -> Array:
    """``a`` as a symmetric positive-definite (n, n) matrix (any square size if ``n`` is None)."""
    m = np.array(a, dtype=np.float64)
    if n is None and m.ndim == 2:
        n = m.shape[0]
    if m.shape != (n, n):
        raise ValueError(f"{name} must have shape ({n}, {n}), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be finite")
    if not np.allclose(m, m.T, rtol=1e-12, atol=1e-15):
        raise ValueError(f"{name} must be symmetric")
    try:
        np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be positive definite") from None
    return m


def check_quaternion_blocks(x: Array, nq: int, name: str) -> Array:
    """Renormalise the ``nq`` leading quaternion blocks of ``x``; refuse ones far from unit."""
    x = x.copy()
    for b in range(nq):
        blk = x[4 * b : 4 * b + 4]
        nrm = float(np.linalg.norm(blk))
        if abs(nrm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise ValueError(f"{name}[{4 * b}:{4 * b + 4}] must be a unit quaternion, its norm is {nrm:.6g}")
        x[4 * b : 4 * b + 4] = blk / nrm
    return x


def _adapt_f(f: Callable[..., Any]) -> Callable[..., Any]:
    """Turn a user's ``f(x, u) -> x_next`` into the core's in-place ``f(x, u, args, out)``."""
    if is_compiled(f):

        @numba.njit
        def f_inplace(x, u, args, out):  # type: ignore[no-untyped-def]
            out[:] = f(x, u)

        return f_inplace  # type: ignore[no-any-return]

    def f_py(x: Array, u: Any, args: Array, out: Array) -> None:
        out[:] = f(x, None if u is _EMPTY else u)

    return f_py


def _adapt_h(h: Callable[..., Any]) -> Callable[..., Any]:
    """Turn a user's ``h(x) -> y`` into the core's in-place ``h(x, args, out)``."""
    if is_compiled(h):

        @numba.njit
        def h_inplace(x, args, out):  # type: ignore[no-untyped-def]
            out[:] = h(x)

        return h_inplace  # type: ignore[no-any-return]

    def h_py(x: Array, args: Array, out: Array) -> None:
        out[:] = h(x)

    return h_py


class UKF:
    """Unscented Kalman filter on a state of unit-quaternion blocks followed by numbers.

    Parameters
    ----------
    f : ``f(x, u) -> x_next``, the process model over one step, on flat float64 arrays.
    h : ``h(x) -> y``, the measurement model.
    x0 : (nx,) initial state, ``x_quaternions`` unit quaternions ``[w, x, y, z]`` first.
    P0 : (n, n) initial error-state covariance, ``n = nx - x_quaternions`` (3 per quaternion).
    Q : (n, n) process noise covariance per step, in the error-state dimension.
    R : (m, m) measurement noise covariance, ``m = ny - y_quaternions``.
    alpha, beta, kappa : sigma-point parameters (the paper's phi, gamma, sigma; eq. (52)).
    x_quaternions, y_quaternions : number of leading quaternion blocks in ``x`` and ``y``.

    When both ``f`` and ``h`` are numba-jitted, the whole step runs compiled; otherwise the
    same step functions run as plain Python, calling ``f`` once per sigma point.
    """

    def __init__(
        self,
        f: Callable[..., Any],
        h: Callable[..., Any],
        x0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        alpha: float = 1.0,
        beta: float = 2.0,
        kappa: float = 0.0,
        x_quaternions: int = 0,
        y_quaternions: int = 0,
    ) -> None:
        self._init(_adapt_f(f), _adapt_h(h), _EMPTY, _EMPTY, x0, P0, Q, R, alpha, beta, kappa,
                   x_quaternions, y_quaternions)

    @classmethod
    def from_inplace(
        cls,
        f: Callable[..., Any],
        h: Callable[..., Any],
        f_args: ArrayLike,
        h_args: ArrayLike,
        x0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        alpha: float = 1.0,
        beta: float = 2.0,
        kappa: float = 0.0,
        x_quaternions: int = 0,
        y_quaternions: int = 0,
    ) -> UKF:
        """A filter on the core's in-place model form ``f(x, u, f_args, out)``, ``h(x, h_args, out)``.

        The form the compiled models of :mod:`qukf.models` use: no allocation per sigma point.
        """
        self = cls.__new__(cls)
        self._init(f, h, np.asarray(f_args, dtype=np.float64), np.asarray(h_args, dtype=np.float64),
                   x0, P0, Q, R, alpha, beta, kappa, x_quaternions, y_quaternions)
        return self

    def _init(
        self,
        f: Callable[..., Any],
        h: Callable[..., Any],
        f_args: Array,
        h_args: Array,
        x0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        alpha: float,
        beta: float,
        kappa: float,
        nq: int,
        nqy: int,
    ) -> None:
        if nq < 0 or nqy < 0:
            raise ValueError("x_quaternions and y_quaternions must be >= 0")
        x = np.array(x0, dtype=np.float64)
        if x.ndim != 1 or x.shape[0] < 4 * nq:
            raise ValueError(f"x0 must be a flat array of at least {4 * nq} numbers, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("x0 must be finite")
        self.nq, self.nqy = int(nq), int(nqy)
        self.x = check_quaternion_blocks(x, self.nq, "x0")
        n = x.shape[0] - self.nq
        self.P = _matrix(P0, "P0", n)
        self.Q = _matrix(Q, "Q", n)
        self.R = _matrix(R, "R", None)
        if alpha <= 0.0:
            raise ValueError(f"alpha must be > 0, got {alpha}")
        if alpha * alpha * (n + kappa) <= 0.0:
            raise ValueError(f"alpha^2 (n + kappa) must be > 0, got n={n}, kappa={kappa}")
        self.wm, self.wc, self.c = ukf_weights(n, float(alpha), float(beta), float(kappa))
        self.f, self.h = f, h
        self.f_args, self.h_args = f_args, h_args
        compiled = is_compiled(f) and is_compiled(h)
        self._predict = ukf_predict if compiled else python_version(ukf_predict)
        self._update = ukf_update if compiled else python_version(ukf_update)
        self.innovation: Array | None = None
        self.S: Array | None = None

    @property
    def compiled(self) -> bool:
        """True when the steps run as compiled code (both model functions are numba functions)."""
        return self._predict is ukf_predict

    def predict(self, u: ArrayLike | None = None) -> None:
        """Propagate ``(x, P)`` over one step with input ``u`` (``None`` for no input)."""
        ua = _EMPTY if u is None else np.asarray(u, dtype=np.float64)
        self.x, self.P = self._predict(self.x, self.P, ua, self.Q, self.f, self.f_args,
                                       self.nq, self.wm, self.wc, self.c)

    def update(self, y: ArrayLike) -> None:
        """Correct ``(x, P)`` with the measurement ``y`` (ny,), quaternion blocks first."""
        ya = np.asarray(y, dtype=np.float64)
        if ya.ndim != 1 or ya.shape[0] - self.nqy != self.R.shape[0]:
            raise ValueError(
                f"y must have {self.R.shape[0] + self.nqy} numbers to match R and y_quaternions, "
                f"got shape {ya.shape}"
            )
        if self.nqy:
            ya = check_quaternion_blocks(ya, self.nqy, "y")
        self.x, self.P, self.innovation, self.S = self._update(
            self.x, self.P, ya, self.R, self.h, self.h_args, self.nq, self.nqy, self.wm, self.wc, self.c
        )
