"""A thin stateful wrapper over the pure error-state EKF steps of :mod:`qukf.filters.ekf_core`.

It mirrors :class:`qukf.filters.ukf.UKF` (same attributes ``x``, ``P``, ``innovation``, ``S``,
``compiled`` and methods ``predict``, ``update``, ``step``), so that the estimators can hold either.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from qukf._jit import is_compiled, python_version
from qukf.dispatch import argument
from qukf.filters.base import FilterInputError, ManifoldFilter, Measurement, as_args
from qukf.filters.ekf_core import (
    ekf_filter_workspace,
    ekf_model_predict,
    ekf_model_run,
    ekf_model_step,
    ekf_model_update,
    ekf_predict_checked,
    ekf_step_checked,
    ekf_update_checked,
    ekf_views,
)
from qukf.filters.records import InplaceModel


class EKF(ManifoldFilter):
    """Error-state (multiplicative) EKF on a state of unit-quaternion blocks followed by numbers.

    Parameters
    ----------
    model : the in-place model (:class:`~qukf.filters.records.InplaceModel`) with its Jacobians:
        ``f(x, u, f_args, out)``, the process model over one step, writing (nx,) into ``out``;
        ``h(x, h_args, out)``, the measurement model, writing (ny,) into ``out``;
        ``F_jac(x, u, f_args, out)``, the (n, n) error-state Jacobian of ``f`` at ``x``;
        ``H_jac(x, h_args, out)``, the (m, n) error-state Jacobian of ``h`` at ``x``;
        ``f_args, h_args`` the parameter arrays passed to ``f, F_jac`` and ``h, H_jac``.
    x0 : (nx,) initial state, ``x_quaternions`` unit quaternions ``[w, x, y, z]`` first.
    P0 : (n, n) initial error-state covariance, ``n = nx - x_quaternions``.
    Q : (n, n) process noise covariance per step.
    R : (m, m) measurement noise covariance, ``m = ny - y_quaternions``.
    x_quaternions, y_quaternions : number of leading quaternion blocks in ``x`` and ``y``.
    groups, gates, strict, input_dim : measurement groups, their chi-square gates, what a
        non-finite sample does, the length of ``u`` (see :class:`~qukf.filters.base.ManifoldFilter`).

    The Jacobians are those of the left perturbation ``q = exp(phi) ⊗ q_hat`` used by ⊕ / ⊖
    (see :mod:`qukf.filters.ekf_core`). When all four functions are numba functions the steps
    run compiled; otherwise the same source runs as plain Python. :meth:`from_model` builds
    one on a registered model and sensor set instead (:mod:`qukf.dispatch`).
    """

    def __init__(
        self,
        model: InplaceModel,
        x0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        x_quaternions: int = 0,
        y_quaternions: int = 0,
        groups: ArrayLike | None = None,
        gates: ArrayLike | None = None,
        strict: bool = True,
        input_dim: int | None = None,
    ) -> None:
        if model.F_jac is None or model.H_jac is None:
            raise FilterInputError("model: an EKF needs the Jacobians F_jac and H_jac of its in-place model")
        self.f, self.h, self.F_jac, self.H_jac = model.f, model.h, model.F_jac, model.H_jac
        self.f_args = as_args(model.f_args)
        self.h_args = as_args(model.h_args)
        self._compiled = all(is_compiled(g) for g in (self.f, self.h, self.F_jac, self.H_jac))
        self._predict = ekf_predict_checked if self._compiled else python_version(ekf_predict_checked)
        self._update = ekf_update_checked if self._compiled else python_version(ekf_update_checked)
        self._step = ekf_step_checked if self._compiled else python_version(ekf_step_checked)
        self._finish(x0, P0, Q, R, x_quaternions, y_quaternions, groups, gates, strict, input_dim, None)

    def _finish(self, x0: ArrayLike, P0: ArrayLike, Q: ArrayLike, R: ArrayLike, nq: int, nqy: int,
                groups: ArrayLike | None, gates: ArrayLike | None, strict: bool, input_dim: int | None,
                sensors: np.ndarray | None) -> None:
        self._init_state(x0, P0, Q, nq, strict)
        self.input_dim = input_dim
        self.add_measurement(R, nqy, groups, gates, sensors=sensors)

    @classmethod
    def from_inplace(cls, *args: Any, **kwargs: Any) -> EKF:
        """``EKF(...)`` under the name of ``UKF.from_inplace``, so that callers treat both alike.

        The in-place model form is the EKF's only function form; the arguments are those of the class.
        """
        return cls(*args, **kwargs)

    @classmethod
    def from_model(cls, params: np.ndarray, sensors: np.ndarray, x0: ArrayLike, P0: ArrayLike, Q: ArrayLike,
                   R: ArrayLike, x_quaternions: int = 0, y_quaternions: int = 0, groups: ArrayLike | None = None,
                   gates: ArrayLike | None = None, strict: bool = True, input_dim: int | None = None) -> EKF:
        """An EKF on a registered model (``params``, its parameter record) and sensor set
        (``sensors``), as :meth:`qukf.filters.ukf.UKF.from_model`; both need registered Jacobians."""
        self = cls.__new__(cls)
        self._records = params
        self._records_arg = argument(params)
        self._compiled = is_compiled(ekf_model_predict)
        self._predict = ekf_model_predict if self._compiled else python_version(ekf_model_predict)
        self._update = ekf_model_update if self._compiled else python_version(ekf_model_update)
        self._step = ekf_model_step if self._compiled else python_version(ekf_model_step)
        self._run = ekf_model_run if self._compiled else python_version(ekf_model_run)
        self._finish(x0, P0, Q, R, x_quaternions, y_quaternions, groups, gates, strict, input_dim, sensors)
        return self

    def _bind_measurement(self, m: Measurement) -> None:
        n = self._P.shape[0]
        ws, iws = ekf_filter_workspace(n, m.ny, m.my, m._groups0, m._gates0, m.nqy)
        self._bind_buffers(m, ws, iws, ekf_views(ws, n, m.ny, m.my, m.n_groups))
