"""A thin stateful wrapper over the pure error-state EKF steps of :mod:`qukf.filters.ekf_core`.

It mirrors :class:`qukf.filters.ukf.UKF` (same attributes ``x``, ``P``, ``innovation``, ``S``,
``compiled`` and methods ``predict``, ``update``), so that the estimators can hold either.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import is_compiled, python_version
from qukf.filters.ekf_core import ekf_predict, ekf_update
from qukf.filters.ukf import _EMPTY, _matrix, check_quaternion_blocks

Array = NDArray[np.float64]


class EKF:
    """Error-state (multiplicative) EKF on a state of unit-quaternion blocks followed by numbers.

    Parameters
    ----------
    f : ``f(x, u, f_args, out)``, the process model over one step, writing (nx,) into ``out``.
    h : ``h(x, h_args, out)``, the measurement model, writing (ny,) into ``out``.
    F_jac : ``F_jac(x, u, f_args, out)``, the (n, n) error-state Jacobian of ``f`` at ``x``.
    H_jac : ``H_jac(x, h_args, out)``, the (m, n) error-state Jacobian of ``h`` at ``x``.
    f_args, h_args : float64 parameter arrays passed to ``f, F_jac`` and ``h, H_jac``.
    x0 : (nx,) initial state, ``x_quaternions`` unit quaternions ``[w, x, y, z]`` first.
    P0 : (n, n) initial error-state covariance, ``n = nx - x_quaternions``.
    Q : (n, n) process noise covariance per step.
    R : (m, m) measurement noise covariance, ``m = ny - y_quaternions``.
    x_quaternions, y_quaternions : number of leading quaternion blocks in ``x`` and ``y``.

    The Jacobians are those of the left perturbation ``q = exp(phi) ⊗ q_hat`` used by ⊕ / ⊖
    (see :mod:`qukf.filters.ekf_core`). When all four functions are numba functions the steps
    run compiled; otherwise the same source runs as plain Python.
    """

    def __init__(
        self,
        f: Callable[..., Any],
        h: Callable[..., Any],
        F_jac: Callable[..., Any],
        H_jac: Callable[..., Any],
        f_args: ArrayLike,
        h_args: ArrayLike,
        x0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        x_quaternions: int = 0,
        y_quaternions: int = 0,
    ) -> None:
        nq, nqy = int(x_quaternions), int(y_quaternions)
        if nq < 0 or nqy < 0:
            raise ValueError("x_quaternions and y_quaternions must be >= 0")
        x = np.array(x0, dtype=np.float64)
        if x.ndim != 1 or x.shape[0] < 4 * nq:
            raise ValueError(f"x0 must be a flat array of at least {4 * nq} numbers, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("x0 must be finite")
        self.nq, self.nqy = nq, nqy
        self.x = check_quaternion_blocks(x, nq, "x0")
        n = x.shape[0] - nq
        self.P = _matrix(P0, "P0", n)
        self.Q = _matrix(Q, "Q", n)
        self.R = _matrix(R, "R", None)
        self.f, self.h, self.F_jac, self.H_jac = f, h, F_jac, H_jac
        self.f_args = np.asarray(f_args, dtype=np.float64)
        self.h_args = np.asarray(h_args, dtype=np.float64)
        self._compiled = all(is_compiled(g) for g in (f, h, F_jac, H_jac))
        self._predict = ekf_predict if self._compiled else python_version(ekf_predict)
        self._update = ekf_update if self._compiled else python_version(ekf_update)
        self.innovation: Array | None = None
        self.S: Array | None = None

    @classmethod
    def from_inplace(cls, *args: Any, **kwargs: Any) -> EKF:
        """``EKF(...)`` under the name of ``UKF.from_inplace``, so that callers treat both alike.

        The in-place model form is the EKF's only form; the arguments are those of the class.
        """
        return cls(*args, **kwargs)

    @property
    def compiled(self) -> bool:
        """True when the steps run as compiled code (all four model functions are numba functions).

        False under ``NUMBA_DISABLE_JIT=1``, where nothing is compiled.
        """
        return self._compiled

    def predict(self, u: ArrayLike | None = None) -> None:
        """Propagate ``(x, P)`` over one step with input ``u`` (``None`` for no input)."""
        ua = _EMPTY if u is None else np.asarray(u, dtype=np.float64)
        self.x, self.P = self._predict(self.x, self.P, ua, self.Q, self.f, self.F_jac, self.f_args, self.nq)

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
            self.x, self.P, ya, self.R, self.h, self.H_jac, self.h_args, self.nq, self.nqy
        )
