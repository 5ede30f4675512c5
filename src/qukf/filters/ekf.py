"""A thin stateful wrapper over the pure error-state EKF steps of :mod:`qukf.filters.ekf_core`.

It mirrors :class:`qukf.filters.ukf.UKF` (same attributes ``x``, ``P``, ``innovation``, ``S``,
``compiled`` and methods ``predict``, ``update``, ``step``), so that the estimators can hold either.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import is_compiled, python_version
from qukf.filters.base import QUATERNION_NORM_TOLERANCE, ManifoldFilter, inplace_bound_steps
from qukf.filters.ekf_core import (
    ekf_filter_views,
    ekf_filter_workspace,
    ekf_predict_checked,
    ekf_step_checked,
    ekf_update_checked,
)

Array = NDArray[np.float64]


class EKF(ManifoldFilter):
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
    groups, gates, strict : measurement groups, their chi-square gates, and what a non-finite
        sample does (see :class:`~qukf.filters.base.ManifoldFilter`).
    bound_steps : optional ``(predict, update)`` compiled with the model bound in (see
        :meth:`qukf.filters.ukf.UKF.from_inplace`).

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
        groups: ArrayLike | None = None,
        gates: ArrayLike | None = None,
        strict: bool = True,
        bound_steps: tuple[Callable[..., Any], Callable[..., Any]] | None = None,
        input_dim: int | None = None,
    ) -> None:
        self._init_state(x0, P0, Q, R, x_quaternions, y_quaternions, groups, gates, strict)
        self.input_dim = input_dim
        self._bound = None if bound_steps is None else inplace_bound_steps(bound_steps)
        n, ny, my = self._P.shape[0], self._ny, self.R.shape[0]
        self._ws, iws = ekf_filter_workspace(n, ny, my, self.groups, self.gates, self.nqy)
        self._bind_buffers(iws, *ekf_filter_views(self._ws, n, ny, my, self.n_groups))
        self.f, self.h, self.F_jac, self.H_jac = f, h, F_jac, H_jac
        self.f_args = np.asarray(f_args, dtype=np.float64)
        self.h_args = np.asarray(h_args, dtype=np.float64)
        self._compiled = all(is_compiled(g) for g in (f, h, F_jac, H_jac))
        self._predict = ekf_predict_checked if self._compiled else python_version(ekf_predict_checked)
        self._update = ekf_update_checked if self._compiled else python_version(ekf_update_checked)
        self._step = ekf_step_checked if self._compiled else python_version(ekf_step_checked)

    @classmethod
    def from_inplace(cls, *args: Any, **kwargs: Any) -> EKF:
        """``EKF(...)`` under the name of ``UKF.from_inplace``, so that callers treat both alike.

        The in-place model form is the EKF's only form; the arguments are those of the class.
        """
        return cls(*args, **kwargs)

    def _predict_checked(self, u: Array, x_out: Array, P_out: Array) -> int:
        if self._bound is not None:
            return self._bound[0](self._x, self._P, u, self.Q, self.f_args, self.nq, self._ws,  # type: ignore[no-any-return]
                                  x_out, P_out)
        return self._predict(self._x, self._P, u, self.Q, self.f, self.F_jac, self.f_args, self.nq,  # type: ignore[no-any-return]
                             self._ws, x_out, P_out)

    def _update_checked(self, y: Array, present: NDArray[np.bool_], x_out: Array, P_out: Array) -> int:
        if self._bound is not None:
            return self._bound[1](self._x, self._P, y, self.R, self.h_args, self.nq, self.nqy,  # type: ignore[no-any-return]
                                  present, QUATERNION_NORM_TOLERANCE, self._ws, self._iws, x_out, P_out)
        return self._update(self._x, self._P, y, self.R, self.h, self.H_jac, self.h_args, self.nq,  # type: ignore[no-any-return]
                            self.nqy, present, QUATERNION_NORM_TOLERANCE, self._ws, self._iws, x_out, P_out)

    def _step_checked(self, u: Array, y: Array, present: NDArray[np.bool_], x_out: Array,
                      P_out: Array) -> tuple[int, int]:
        if self._bound is not None:
            return self._bound[2](self._x, self._P, u, y, self.Q, self.R, self.f_args, self.h_args,  # type: ignore[no-any-return]
                                  self.nq, self.nqy, present, QUATERNION_NORM_TOLERANCE, self._ws, self._iws,
                                  self._x_mid, self._P_mid, x_out, P_out)
        return self._step(self._x, self._P, u, y, self.Q, self.R, self.f, self.F_jac, self.h,  # type: ignore[no-any-return]
                          self.H_jac, self.f_args, self.h_args, self.nq, self.nqy, present, QUATERNION_NORM_TOLERANCE,
                          self._ws, self._iws, self._x_mid, self._P_mid, x_out, P_out)
