"""A thin stateful wrapper over the pure UKF step functions of :mod:`qukf.filters.ukf_core`.

Three ways to give it a model: plain functions ``f(x, u) -> x_next`` and ``h(x) -> y``
(:class:`UKF`), in-place functions with parameter arrays (:meth:`UKF.from_inplace`, on an
:class:`~qukf.filters.records.InplaceModel`), or the
record of a registered model and sensor set (:meth:`UKF.from_model`, see
:mod:`qukf.dispatch`), whose compiled steps numba caches on disk.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import is_compiled, python_version
from qukf.dispatch import argument, model_functions, tail_size
from qukf.filters.base import FilterInputError, ManifoldFilter, Measurement, as_args
from qukf.filters.records import EMPTY, InplaceModel
from qukf.filters.ukf_core import (
    ukf_filter_workspace,
    ukf_model_predict,
    ukf_model_run,
    ukf_model_step,
    ukf_model_update,
    ukf_predict_checked,
    ukf_step_checked,
    ukf_update_checked,
    ukf_views,
    ukf_weights,
)

Array = NDArray[np.float64]


# The compiled adapters made so far, keyed by the user's compiled function: the filter's step is
# compiled around the adapter (numba cannot cache that step on disk), so a second filter on the
# same f or h reuses the first's compiled step instead of compiling it again. They live as long
# as the process, as numba's compiled functions do (an adapter holds its function).
_F_ADAPTERS: dict[Any, Any] = {}
_H_ADAPTERS: dict[Any, Any] = {}


def _adapt_f(f: Callable[..., Any]) -> Callable[..., Any]:
    """Turn a user's ``f(x, u) -> x_next`` into the core's in-place ``f(x, u, args, out)``."""
    if is_compiled(f):
        if f not in _F_ADAPTERS:

            @numba.njit
            def f_inplace(x, u, args, out):  # type: ignore[no-untyped-def]
                out[:] = f(x, u)

            _F_ADAPTERS[f] = f_inplace
        return _F_ADAPTERS[f]  # type: ignore[no-any-return]

    def f_py(x: Array, u: Any, args: Array, out: Array) -> None:
        out[:] = f(x, None if u is EMPTY or len(u) == 0 else u)

    return f_py


def _adapt_h(h: Callable[..., Any]) -> Callable[..., Any]:
    """Turn a user's ``h(x) -> y`` into the core's in-place ``h(x, args, out)``."""
    if is_compiled(h):
        if h not in _H_ADAPTERS:

            @numba.njit
            def h_inplace(x, args, out):  # type: ignore[no-untyped-def]
                out[:] = h(x)

            _H_ADAPTERS[h] = h_inplace
        return _H_ADAPTERS[h]  # type: ignore[no-any-return]

    def h_py(x: Array, args: Array, out: Array) -> None:
        out[:] = h(x)

    return h_py


class UKF(ManifoldFilter):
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
    linear_tail : (:meth:`from_model` only) the last error-state directions, in which the
        registered model's step is affine with a transition it declares
        (:func:`qukf.dispatch.register_model`'s ``tail``): its predictions take them in closed
        form, with ``2 (n - linear_tail) + 1`` model calls instead of ``2n + 1``, the same
        filter to round-off (:func:`~qukf.filters.ukf_core.ukf_predict_end`). Default 0.
    groups, gates, strict, input_dim : measurement groups, their chi-square gates, what a
        non-finite sample does, the length of ``u`` (see :class:`~qukf.filters.base.ManifoldFilter`).

    When both ``f`` and ``h`` are numba-jitted, the whole step runs compiled; otherwise the
    same step functions run as plain Python, calling ``f`` once per sigma point.
    """

    c: float  # the squared sigma-point spread (ukf_weights)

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
        **options: Any,
    ) -> None:
        self._setup(InplaceModel(_adapt_f(f), _adapt_h(h)), None, (x0, P0, Q, R), (alpha, beta, kappa),
                    (x_quaternions, y_quaternions), options)

    @classmethod
    def from_inplace(
        cls,
        model: InplaceModel,
        x0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        alpha: float = 1.0,
        beta: float = 2.0,
        kappa: float = 0.0,
        x_quaternions: int = 0,
        y_quaternions: int = 0,
        **options: Any,
    ) -> UKF:
        """A filter on the core's in-place model form (:class:`~qukf.filters.records.InplaceModel`:
        ``f(x, u, f_args, out)``, ``h(x, h_args, out)``; the Jacobians are not used): no
        allocation per sigma point. Compiled when both are numba functions, but not cached
        across processes (numba cannot cache a step that takes functions as arguments): for a
        model used in every run, register it and use :meth:`from_model`. The other arguments
        are those of the class."""
        self = cls.__new__(cls)
        inplace = InplaceModel(model.f, model.h, as_args(model.f_args), as_args(model.h_args))
        self._setup(inplace, None, (x0, P0, Q, R), (alpha, beta, kappa), (x_quaternions, y_quaternions), options)
        return self

    @classmethod
    def from_model(
        cls,
        params: np.ndarray,
        sensors: np.ndarray,
        x0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        alpha: float = 1.0,
        beta: float = 2.0,
        kappa: float = 0.0,
        x_quaternions: int = 0,
        y_quaternions: int = 0,
        **options: Any,
    ) -> UKF:
        """A filter on a registered model: ``params`` the one-element record of its parameters,
        ``sensors`` that of a registered sensor set (:mod:`qukf.dispatch`). The steps
        are compiled once per model and sensor set and cached on disk. ``params`` is the
        filter's own (:attr:`params`): write into it to change a parameter (a step's length)."""
        self = cls.__new__(cls)
        self._setup(None, (params, sensors), (x0, P0, Q, R), (alpha, beta, kappa), (x_quaternions, y_quaternions),
                    options)
        return self

    def _setup(self, inplace: InplaceModel | None, records: tuple[np.ndarray, np.ndarray] | None,
               moments: tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike], spread: tuple[float, float, float],
               quaternions: tuple[int, int], options: dict[str, Any]) -> None:
        """Build the filter on ``inplace`` functions or on the ``records`` ``(params, sensors)`` of
        a registered model, from ``moments`` ``(x0, P0, Q, R)``, the sigma-point ``spread``
        ``(alpha, beta, kappa)``, the ``quaternions`` ``(x_quaternions, y_quaternions)`` and the
        keyword ``options`` of the class."""
        x0, P0, Q, R = moments
        alpha, beta, kappa = spread
        groups, gates = options.pop("groups", None), options.pop("gates", None)
        n_lin = options.pop("linear_tail", 0)
        self._init_state(x0, P0, Q, quaternions[0], options.pop("strict", True))
        self.input_dim = options.pop("input_dim", None)
        if options:
            raise TypeError(f"unexpected keyword arguments: {sorted(options)}")
        n = self._P.shape[0]
        if not alpha > 0.0:
            raise FilterInputError(f"alpha must be > 0, got {alpha}")
        if not alpha * alpha * (n + kappa) > 0.0:
            raise FilterInputError(f"alpha^2 (n + kappa) must be > 0, got n={n}, kappa={kappa}")
        self.wm, self.wc, self.c = ukf_weights(n, float(alpha), float(beta), float(kappa))
        sensors = None
        if not (isinstance(n_lin, int | np.integer) and 0 <= n_lin < n):
            raise FilterInputError(f"linear_tail must be an integer in [0, {n}), got {n_lin!r}")
        if n_lin and records is None:
            raise FilterInputError("linear_tail needs a filter on a registered model (from_model), whose tail's "
                                   "transition is registered")
        if records is not None:
            params, sensors = records
            tail = tail_size(params.dtype, n)
            if n_lin > tail:
                raise FilterInputError(f"linear_tail: model {model_functions(params.dtype).name!r} has a linear "
                                       f"tail of {tail} directions, got {n_lin}")
            self.n_lin = int(n_lin)
            self._records = params
            self._records_arg = argument(params)
            self._compiled = is_compiled(ukf_model_predict)
            self._predict = ukf_model_predict if self._compiled else python_version(ukf_model_predict)
            self._update = ukf_model_update if self._compiled else python_version(ukf_model_update)
            self._step = ukf_model_step if self._compiled else python_version(ukf_model_step)
            self._run = ukf_model_run if self._compiled else python_version(ukf_model_run)
        else:
            assert inplace is not None
            self.f, self.h = inplace.f, inplace.h
            self.f_args, self.h_args = inplace.f_args, inplace.h_args
            self._compiled = is_compiled(self.f) and is_compiled(self.h)
            self._predict = ukf_predict_checked if self._compiled else python_version(ukf_predict_checked)
            self._update = ukf_update_checked if self._compiled else python_version(ukf_update_checked)
            self._step = ukf_step_checked if self._compiled else python_version(ukf_step_checked)
        self.add_measurement(R, quaternions[1], groups, gates, sensors=sensors)

    def _bind_measurement(self, m: Measurement) -> None:
        n = self._P.shape[0]
        ws, iws = ukf_filter_workspace(self._x.shape[0], n, m.ny, m.my, self.wm, self.wc, m._groups0, m._gates0,
                                       m.nqy, self.n_lin)
        self._bind_buffers(m, ws, iws, ukf_views(ws, n, m.ny, m.my, m.n_groups))
