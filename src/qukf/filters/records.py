"""The named records a filter's compiled steps take, built once per filter and measurement model.

A step of :mod:`qukf.filters.ukf_core` or :mod:`qukf.filters.ekf_core` needs some twenty
arrays and numbers; they travel in three named tuples, which numba takes as arguments (its
fields by name, a ``None`` field typed as such, so that which code runs is settled when the
step is compiled):

* :class:`ProcessModel`, what the prediction needs: the process noise, the process model
  (in-place functions, or ``None`` for a registered model found from its record) and its
  parameters, the quaternion blocks of the state and the UKF's sigma-point spread;
* :class:`MeasurementModel`, the same for one measurement model;
* :class:`StepWork`, the buffers a step writes.

The filter wrappers (:mod:`qukf.filters.base`) build them when they are made and when a
measurement model is added, and hand the same records to every step: the records hold the
filter's own buffers (``Q``, ``R`` and the workspaces are edited in place, never replaced),
so a step reads what the filter holds now. A call from Python unboxes a record's arrays as
it would the same arrays given one by one (about 50 ns each), so the records cost nothing per
step; only the dispatcher's typing of a named tuple is slow (microseconds), which the filters
avoid by calling the steps' entry points (:func:`qukf._jit.entry_point_after_first_call`).

The arithmetic kernels below the steps take plain arrays, never these records: a record that
holds functions cannot be cached on disk (:func:`qukf._jit.jit_uncached`).

:class:`InplaceModel` is the public form of a model given as in-place functions
(:meth:`qukf.filters.ukf.UKF.from_inplace`, :class:`qukf.filters.ekf.EKF`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

EMPTY = np.zeros(0)


class InplaceModel(NamedTuple):
    """A model as in-place functions on flat float64 arrays, with their parameter arrays.

    ``f(x, u, f_args, out)`` writes the state after one step (nx,) into ``out``;
    ``h(x, h_args, out)`` the predicted measurement (ny,). An EKF also needs their error-state
    Jacobians (:mod:`qukf.filters.ekf_core`): ``F_jac(x, u, f_args, out)`` (n, n) and
    ``H_jac(x, h_args, out)`` (my, n). ``f_args``, ``h_args``: anything array-like (a record
    array keeps its fields; see :func:`qukf.filters.base.as_args`).
    """

    f: Callable[..., Any]
    h: Callable[..., Any]
    f_args: Any = EMPTY
    h_args: Any = EMPTY
    F_jac: Callable[..., Any] | None = None
    H_jac: Callable[..., Any] | None = None


class ProcessModel(NamedTuple):
    """What a filter's prediction takes besides the state and the input.

    ``Q`` (n, n) the process noise of a step (the filter's buffer); ``f`` the in-place process
    model ``f(x, u, f_args, out)`` and ``F_jac`` its Jacobian (EKF), or ``None`` for a
    registered model; ``f_args`` their parameters, or the registered model's one-element
    parameter record (:func:`qukf.dispatch.argument`); ``nq`` the quaternion blocks leading
    the state; ``c`` the UKF's squared sigma-point spread
    (:func:`~qukf.filters.ukf_core.ukf_weights`), ``None`` for an EKF; ``n_lin`` the
    directions of the registered model's linear tail that a UKF prediction takes in closed
    form (:func:`~qukf.filters.ukf_core.ukf_predict_end`), 0 for all through the model (and
    always for an EKF or an in-place model).
    """

    Q: np.ndarray
    f: Any
    F_jac: Any
    f_args: np.ndarray
    nq: int
    c: Any  # float for a UKF, None for an EKF
    n_lin: int = 0


class MeasurementModel(NamedTuple):
    """What an update with one measurement model takes besides the state, the process model and
    the measurement.

    ``R`` (my, my) its noise (the measurement's buffer); ``h`` the in-place measurement model
    ``h(x, h_args, out)`` and ``H_jac`` its Jacobian (EKF), or ``None`` for a registered sensor
    set; ``h_args`` their parameters, or the sensor set's one-element record; ``nqy`` the
    quaternion blocks leading ``y`` (``ny = my + nqy``); ``tol`` the largest difference from
    1 of a measured quaternion's norm that is renormalised rather than refused; ``n_lin`` the
    directions of the model's linear tail that a UKF update takes in closed form (the
    prediction's, when every unit of the registered sensor set is affine in it,
    :func:`qukf.dispatch.set_is_tail_affine`; else 0).
    """

    R: np.ndarray
    h: Any
    H_jac: Any
    h_args: np.ndarray
    nqy: int
    tol: float
    n_lin: int = 0


class StepWork(NamedTuple):
    """The buffers a step writes: ``ws`` the float workspace of the measurement model
    (:func:`~qukf.filters.ukf_core.ukf_workspace` or :func:`~qukf.filters.ekf_core.ekf_workspace`:
    a tuple of arrays, named by ``ukf_views`` and ``ekf_views``), ``iws`` its integer one
    (:func:`~qukf.filters.checks.int_workspace`), and ``x_mid`` (nx,), ``P_mid`` (n, n) where a
    step keeps the prediction before its update."""

    ws: Any
    iws: np.ndarray
    x_mid: np.ndarray
    P_mid: np.ndarray
