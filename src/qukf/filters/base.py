"""What every filter wrapper shares: input checks, measurement groups, gates and counters.

The UKF and EKF wrappers are thin: they hold ``(x, P)`` and call pure step functions. This
base class does the rest once, the same way for both:

* it checks its construction arguments and every ``u`` and ``y`` (shapes, finiteness,
  quaternion norms) and raises :class:`FilterInputError` (a ``ValueError``) naming the
  argument, leaving the state unchanged;
* it splits the measurement residual into groups (each with an optional chi-square gate) and
  takes, with each ``y``, which groups are present: a missing group is not used, a missing
  ``y`` (``None``) means prediction only;
* it counts covariance repairs, rejected groups and skipped samples.

A filter may have several measurement models (:class:`Measurement`: a sensor set with its own
noise, groups, gates, buffers and counts; the first is the constructor's). An estimator fusing
sensors that arrive at different rates keeps one per combination it sees, so that each update
evaluates only the sensors that have a sample.

The hot path is lean: each ``predict``, ``update`` or ``step`` (both at once) is one compiled
call (a "checked" step: the per-sample checks of :mod:`qukf.filters.checks`, the step, the
gate counts) whose status is turned into errors and counts here; the step writes into a
workspace, into the spare one of two ``(x, P)`` buffer pairs (which then becomes the state:
nothing is allocated per step), and the last update's innovation, ``S``, NIS and acceptances
into buffers of the filter, which the properties hand out as copies. A call from Python costs
about 60 ns per array argument on top of the arithmetic, which is why the steps take few: the
filter's constants and buffers travel in named records built once (:mod:`qukf.filters.records`:
the process model, one measurement model and its buffers, each workspace a few arrays whose
views the compiled code names), and every step is called through its entry point.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeGuard

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import entry_point_after_first_call
from qukf.dispatch import argument, set_is_tail_affine
from qukf.filters.checks import MEASUREMENT_NONE_PRESENT, NOT_FINITE, bad_quaternion_block, int_views
from qukf.filters.errors import FilterInputError, NonFiniteInputError
from qukf.filters.records import EMPTY, MeasurementModel, ProcessModel, StepWork
from qukf.filters.routine import StepBuffers

Array = NDArray[np.float64]

_FLOAT64 = np.dtype(np.float64)


def _is_flat_float64(a: object) -> TypeGuard[Array]:
    """Whether ``a`` is already what the compiled steps take: a contiguous 1-D float64 ndarray
    (the usual input, which the full checks of :meth:`ManifoldFilter._checked_u` and
    :meth:`Measurement.checked_y` would then return as it is; this test takes half their time,
    about 0.3 µs of a step's 1.4 µs of checks in Python). ``is`` on the dtype: numpy's native
    float64 descriptor is one object; any other float64 (byte-swapped, with metadata) takes
    the full path."""
    return type(a) is np.ndarray and a.dtype is _FLOAT64 and a.ndim == 1 and a.flags.c_contiguous


# A quaternion block whose norm differs from 1 by more than this is refused rather than
# silently renormalised: it is almost certainly not a quaternion (wrong layout, scalar last...).
QUATERNION_NORM_TOLERANCE = 1e-6


def checked_matrix(a: ArrayLike, name: str, n: int | None) -> Array:
    """``a`` as a symmetric positive-definite (n, n) matrix (any square size if ``n`` is None)."""
    m = np.array(a, dtype=np.float64)
    if n is None and m.ndim == 2:
        n = m.shape[0]
    if m.shape != (n, n):
        raise FilterInputError(f"{name} must have shape ({n}, {n}), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise FilterInputError(f"{name} must be finite")
    if not np.allclose(m, m.T, rtol=1e-12, atol=1e-15):
        raise FilterInputError(f"{name} must be symmetric")
    try:
        np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        raise FilterInputError(f"{name} must be positive definite") from None
    return m


def check_quaternion_blocks(x: Array, nq: int, name: str, skip: Sequence[int] = ()) -> Array:
    """A copy of ``x`` with its ``nq`` leading quaternion blocks renormalised.

    Blocks whose norm is off by more than :data:`QUATERNION_NORM_TOLERANCE` are refused;
    blocks listed in ``skip`` are left as they are.
    """
    x = x.copy()
    for b in range(nq):
        if b in skip:
            continue
        blk = x[4 * b : 4 * b + 4]
        nrm = float(np.linalg.norm(blk))
        if not abs(nrm - 1.0) <= QUATERNION_NORM_TOLERANCE:
            raise FilterInputError(f"{name}[{4 * b}:{4 * b + 4}] must be a unit quaternion, its norm is {nrm:.6g}")
        x[4 * b : 4 * b + 4] = blk / nrm
    return x


def as_args(a: ArrayLike) -> np.ndarray:
    """The parameter array handed to a model function: an array as it is (a record array keeps
    its fields), anything else as float64."""
    return a if isinstance(a, np.ndarray) else np.asarray(a, dtype=np.float64)


def _read_only_copy(a: Array) -> Array:
    out = a.copy()
    out.flags.writeable = False
    return out


def _groups_and_gates(R: Array, nqy: int, groups: ArrayLike | None,
                      gates: ArrayLike | None) -> tuple[NDArray[np.int64], Array]:
    """Checked groups (my,) and gates (G,) of a measurement with noise ``R`` (my, my)."""
    my = R.shape[0]
    g = np.zeros(my, dtype=np.int64) if groups is None else np.array(groups, dtype=np.int64)
    if g.shape != (my,) or (my and (g.min() < 0)):
        raise FilterInputError(f"groups must be {my} non-negative ints, one per residual dimension, got {g}")
    n_groups = int(g.max()) + 1 if my else 0
    if my and set(np.unique(g)) != set(range(n_groups)):
        raise FilterInputError(f"groups must number the groups 0..G-1 without gaps, got {g}")
    for b in range(nqy):
        if len(set(g[3 * b : 3 * b + 3])) != 1:
            raise FilterInputError(f"groups: the 3 residual dimensions of quaternion block {b} must share a group")
    gt = np.full(n_groups, np.inf) if gates is None else np.array(gates, dtype=np.float64)
    if gt.shape != (n_groups,) or np.any(np.isnan(gt)) or np.any(gt <= 0):
        raise FilterInputError(f"gates must be {n_groups} positive thresholds (inf: no gate), got {gt}")
    return g, gt


class Measurement:
    """One measurement model of a filter: what it measures, its noise, groups and gates, the
    buffers its updates write and the counts of its gates.

    Built by the filters (:meth:`ManifoldFilter.add_measurement`), never directly. Attributes:
    ``R`` (my, my), ``nqy`` leading quaternion blocks of ``y`` (ny = my + nqy numbers),
    ``groups`` (my,) the group of each residual dimension, ``gates`` (G,) NIS thresholds,
    ``rejected`` and ``consecutive_rejections`` (G,) gate counts (views into the filter's
    integer buffer: modify them in place), and the binding of the measurement function: ``h``
    with ``h_args`` (an in-place function ``h(x, args, out)``), or ``sensors`` (the record of a
    registered sensor set, :mod:`qukf.dispatch`); once bound, ``model`` and ``work``, the
    records its compiled steps take (:mod:`qukf.filters.records`).
    """

    def __init__(self, R: Array, nqy: int, groups: NDArray[np.int64], gates: Array,
                 h: Callable[..., Any] | None, h_args: Array, sensors: np.ndarray | None) -> None:
        self._R, self.nqy = R, nqy
        self.my = R.shape[0]
        self.ny = self.my + nqy
        self.n_groups = gates.shape[0]
        self._groups0, self._gates0 = groups, gates
        self.h, self.h_args, self.sensors = h, h_args, sensors
        # The form the compiled steps take (qukf.dispatch.argument); the same memory.
        self.sensors_arg = None if sensors is None else argument(sensors)
        self.all_present = np.ones(self.n_groups, dtype=np.bool_)
        self.updated = False
        # The compiled update and step of this measurement (and the run of several steps, for a
        # filter on a registered model), called through their entry points after the first
        # call (set by the filter, entry_point_after_first_call).
        self.update_call: Callable[..., Any]
        self.step_call: Callable[..., Any]
        self.run_call: Callable[..., Any] | None = None

    @property
    def R(self) -> Array:
        """The noise ``(my, my)``: the filter's buffer. Assign to change it (checked as the
        constructor checks it, written in place: the compiled steps keep reading the same array)."""
        return self._R

    @R.setter
    def R(self, value: ArrayLike) -> None:
        self._R[...] = checked_matrix(value, "R", self.my)

    def bind(self, model: MeasurementModel, work: StepWork, views: Any) -> None:
        """Take the records and buffers made by the filter: ``model`` what the steps take of this
        measurement, ``work`` its buffers (the workspace ``work.ws`` and the integer buffer
        ``work.iws``: groups, acceptances, gate counts), and ``views``, the named views of the
        workspace (``ukf_views`` or ``ekf_views``), of which it keeps the gates, the checked
        measurement and the last update's innovation, NIS and ``S``."""
        self.model, self.work = model, work
        self.ws, self.iws = work.ws, work.iws
        self.groups, self.y_group, self._accepted, self.rejected, self.consecutive_rejections = int_views(
            work.iws, self.my, self.ny, self.n_groups)
        self.gates, self.y_work = views.gates, views.y_work
        self._nu, self._nis, self._S = views.nu, views.nis, views.S

    def live_outputs(self) -> tuple[Array, Array, Array]:
        """``(nu (my,), S (my, my), nis (G,))``: the buffers into which every update writes its
        innovation, its covariance and the NIS per group, without copies (for a compiled loop
        that reads them after each of its steps). Do not modify them."""
        return self._nu, self._S, self._nis

    @property
    def innovation(self) -> Array | None:
        """The last update's innovation ``y ⊖ y_hat`` (my,) (a copy), or None before the first."""
        return self._nu.copy() if self.updated else None

    @property
    def S(self) -> Array | None:
        """The last update's innovation covariance (my, my) (a copy), or None before the first."""
        return self._S.copy() if self.updated else None

    @property
    def nis(self) -> Array:
        """The last update's NIS per group (G,) (NaN for an absent group or before the first)."""
        return self._nis.copy()

    @property
    def accepted(self) -> NDArray[np.bool_]:
        """Which groups the last update used (G,)."""
        return self._accepted == 1

    def checked_y(self, y: ArrayLike, present: ArrayLike | None) -> tuple[Array, NDArray[np.bool_]]:
        """``y`` as a float64 vector of the right length and ``present`` as (G,) bools."""
        if present is None and _is_flat_float64(y) and y.shape[0] == self.ny:
            return y, self.all_present
        ya = np.asarray(y, dtype=np.float64)
        if not ya.flags.c_contiguous:  # the compiled steps take contiguous arrays only
            ya = np.ascontiguousarray(ya)
        if ya.ndim != 1 or ya.shape[0] != self.ny:
            raise FilterInputError(f"y must have {self.ny} numbers to match R and y_quaternions, got shape {ya.shape}")
        if present is None:
            return ya, self.all_present
        pres = np.array(present, dtype=np.bool_)
        if pres.shape != (self.n_groups,):
            raise FilterInputError(f"present must be {self.n_groups} booleans, one per group, got {pres}")
        return ya, pres


class ManifoldFilter:
    """State, covariance, measurement models, checks and counters of a filter on
    quaternion-block states.

    Parameters (keyword arguments of both :class:`~qukf.filters.ukf.UKF` and
    :class:`~qukf.filters.ekf.EKF`)
    ----------
    x0, P0, Q, R, x_quaternions, y_quaternions : as documented by the filters.
    groups : (m,) ints, the group of each measurement-residual dimension (default: one group).
    gates : (G,) NIS thresholds per group, e.g. ``scipy.stats.chi2.ppf(0.999, dof)``;
        ``inf`` (the default) disables a gate.
    input_dim : the length every ``u`` must have (None: not checked). Give it for compiled
        models, which would read a short ``u`` past its end.
    strict : if True (default), a non-finite ``u`` or ``y`` raises :class:`FilterInputError`;
        if False, such a sample is skipped (the step is not taken) and counted in ``skipped``.

    ``R``, ``groups``, ``gates``, ``rejected``, ``consecutive_rejections``, ``innovation``,
    ``S``, ``nis`` and ``accepted`` are those of the first measurement model; the others are
    reached with :meth:`measurement`.
    """

    input_dim: int | None = None
    _compiled = False
    # The squared sigma-point spread of a UKF (ukf_weights), which its steps take; None for a
    # filter without sigma points (it chooses the step of a routine step, qukf.filters.routine).
    c: float | None = None
    # The directions of the model's linear tail that a UKF's predictions take in closed form
    # (qukf.filters.ukf_core.ukf_predict_end); 0: every direction through the model.
    n_lin: int = 0
    # The compiled (or plain-Python) steps a filter calls: set by each filter class.
    _predict: Callable[..., Any]
    _update: Callable[..., Any]
    _step: Callable[..., Any]
    # The compiled run of several steps, for a filter on a registered model (None: one call a step).
    _run: Callable[..., Any] | None = None
    # The prediction as called (bound by _bind_calls), with the records it takes: the process
    # model and the workspace of the first measurement model.
    _predict_call: Callable[..., Any]
    _process: ProcessModel
    _predict_ws: Any

    @property
    def compiled(self) -> bool:
        """True when the steps run compiled (every model function is a numba function).

        False under ``NUMBA_DISABLE_JIT=1``, where nothing is compiled.
        """
        return self._compiled

    def _init_state(self, x0: ArrayLike, P0: ArrayLike, Q: ArrayLike, x_quaternions: int, strict: bool) -> None:
        nq = int(x_quaternions)
        if nq < 0:
            raise FilterInputError("x_quaternions must be >= 0")
        x = np.array(x0, dtype=np.float64)
        if x.ndim != 1 or x.shape[0] < 4 * nq:
            raise FilterInputError(f"x0 must be a flat array of at least {4 * nq} numbers, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise FilterInputError("x0 must be finite")
        self.nq = nq
        n = x.shape[0] - nq
        # The state and covariance live in two pairs of buffers: a step writes its result into
        # the spare pair and the pairs swap, so that a step allocates nothing from Python (two
        # fresh arrays per step cost about half a microsecond here). The public x and P are
        # copies; see the properties.
        self._x = check_quaternion_blocks(x, nq, "x0")
        self._P = checked_matrix(P0, "P0", n)
        self._x_next, self._P_next = np.empty_like(self._x), np.empty_like(self._P)
        # Where step() keeps the predicted pair before its update.
        self._x_mid, self._P_mid = np.empty_like(self._x), np.empty_like(self._P)
        self._Q = checked_matrix(Q, "Q", n)
        self.strict = bool(strict)
        self._measurements: list[Measurement] = []
        self.repairs = 0
        self.skipped = 0

    @property
    def Q(self) -> Array:
        """The process noise of a step ``(n, n)``: the filter's buffer (edit it in place or
        assign; an assignment is checked as ``Q`` is at construction and written in place)."""
        return self._Q

    @Q.setter
    def Q(self, value: ArrayLike) -> None:
        self._Q[...] = checked_matrix(value, "Q", self._Q.shape[0])

    # --- measurement models -------------------------------------------------------------------
    def add_measurement(self, R: ArrayLike, y_quaternions: int = 0, groups: ArrayLike | None = None,
                        gates: ArrayLike | None = None, h: Callable[..., Any] | None = None,
                        h_args: ArrayLike | None = None, sensors: np.ndarray | None = None) -> int:
        """Add a measurement model and return its index (for ``update(..., measurement=k)``).

        ``R`` (my, my) its noise, ``y_quaternions`` the leading quaternion blocks of its ``y``,
        ``groups`` and ``gates`` as for the constructor; the measurement function is either an
        in-place ``h(x, h_args, out)`` (the filter's own ``h`` when neither is given) or the
        record ``sensors`` of a registered sensor set (:mod:`qukf.dispatch`), for a
        filter built on a registered model (``from_model``).
        """
        nqy = int(y_quaternions)
        if nqy < 0:
            raise FilterInputError("y_quaternions must be >= 0")
        Rm = checked_matrix(R, "R", None)
        if Rm.shape[0] < 3 * nqy:
            raise FilterInputError(f"R must have at least {3 * nqy} rows for {nqy} quaternion blocks, got {Rm.shape}")
        g, gt = _groups_and_gates(Rm, nqy, groups, gates)
        if sensors is not None and self._records is None:
            raise FilterInputError("sensors=... needs a filter on a registered model (from_model)")
        if sensors is None and self._records is not None:
            raise FilterInputError("a filter on a registered model measures through a registered sensor set "
                                   "(sensors=...)")
        m = Measurement(Rm, nqy, g, gt, h if h is not None else self.h,
                        self.h_args if h_args is None else as_args(h_args), sensors)
        if not self._measurements:
            f_args = self.f_args if self._records_arg is None else self._records_arg
            self._process = ProcessModel(self._Q, self.f, self.F_jac, f_args, self.nq, self.c, self.n_lin)
        self._bind_measurement(m)
        self._bind_calls(m)
        if not self._measurements:
            self._predict_ws = m.ws
        self._measurements.append(m)
        return len(self._measurements) - 1

    def _bind_buffers(self, m: Measurement, ws: Any, iws: NDArray[np.int64], views: Any) -> None:
        """Hand ``m`` its records (:mod:`qukf.filters.records`): its measurement model and its
        buffers, the workspace ``ws`` with its named ``views`` and the integer buffer ``iws``."""
        h_args = m.h_args if m.sensors_arg is None else m.sensors_arg
        n_lin = self.n_lin if m.sensors is not None and set_is_tail_affine(m.sensors.dtype) else 0
        model = MeasurementModel(m._R, m.h, self.H_jac, h_args, m.nqy, QUATERNION_NORM_TOLERANCE, n_lin)
        m.bind(model, StepWork(ws, iws, self._x_mid, self._P_mid), views)

    def _bind_calls(self, m: Measurement) -> None:
        """The steps' compiled calls, each through its entry point after its first call
        (:func:`~qukf._jit.entry_point_after_first_call`): the update and step of ``m``, and
        with the first measurement the prediction. Their arguments keep their types: buffers
        of the filter and of ``m``, and inputs made contiguous float64 by the checks."""
        m.update_call = entry_point_after_first_call(self._update, lambda ep: setattr(m, "update_call", ep))
        m.step_call = entry_point_after_first_call(self._step, lambda ep: setattr(m, "step_call", ep))
        if self._run is not None:
            m.run_call = entry_point_after_first_call(self._run, lambda ep: setattr(m, "run_call", ep))
        if not self._measurements:
            self._predict_call = entry_point_after_first_call(self._predict,
                                                              lambda ep: setattr(self, "_predict_call", ep))

    # The model as in-place functions (None for a filter on a registered model; the Jacobians
    # for an EKF): the default binding of a measurement's function is the filter's own h;
    # and the record of the model's parameters (for a filter from_model).
    f: Callable[..., Any] | None = None
    h: Callable[..., Any] | None = None
    F_jac: Callable[..., Any] | None = None
    H_jac: Callable[..., Any] | None = None
    f_args: Array = EMPTY
    h_args: Array = EMPTY
    _records: np.ndarray | None = None
    _records_arg: np.ndarray | None = None

    def _bind_measurement(self, m: Measurement) -> None:
        """Make the workspace of ``m`` and bind its buffers (:meth:`_bind_buffers`)."""
        raise NotImplementedError

    @property
    def process_model(self) -> ProcessModel:
        """The record of the filter's process model that its compiled steps take
        (:class:`~qukf.filters.records.ProcessModel`): ``Q``, the model and its parameters, the
        quaternion blocks and the sigma-point spread, the filter's own arrays (no copies)."""
        return self._process

    @property
    def params(self) -> np.ndarray:
        """The model's parameter record of a filter ``from_model`` (the filter's own array)."""
        if self._records is None:
            raise AttributeError("params: this filter is not on a registered model (see from_model)")
        return self._records

    def measurement(self, k: int = 0) -> Measurement:
        """The measurement model ``k`` (0: the constructor's)."""
        try:
            return self._measurements[k]
        except (IndexError, TypeError):
            raise FilterInputError(f"measurement must be one of 0..{len(self._measurements) - 1}, got {k!r}") from None

    @property
    def measurements(self) -> int:
        """How many measurement models the filter has."""
        return len(self._measurements)

    # The first measurement model's attributes, as the filter's own.
    R = property(lambda self: self._measurements[0].R)
    nqy = property(lambda self: self._measurements[0].nqy)
    groups = property(lambda self: self._measurements[0].groups)
    gates = property(lambda self: self._measurements[0].gates)
    n_groups = property(lambda self: self._measurements[0].n_groups)
    rejected = property(lambda self: self._measurements[0].rejected)
    consecutive_rejections = property(lambda self: self._measurements[0].consecutive_rejections)

    # --- the steps, on the filter's records ------------------------------------------------
    # Each is one compiled call (the filter class chooses which: _predict, _update, _step,
    # _run), taking the state pair, the sample and the records built once
    # (qukf.filters.records): the process model, the measurement model and its buffers.
    def _predict_checked(self, u: Array, x_out: Array, P_out: Array) -> int:
        """Write the prediction from ``(self._x, self._P)`` into ``x_out``, ``P_out``; return the
        repairs, or :data:`~qukf.filters.checks.NOT_FINITE` for a non-finite ``u``."""
        return self._predict_call(self._x, self._P, u, self._process, self._predict_ws, x_out, P_out)  # type: ignore[no-any-return]

    def _update_checked(self, m: Measurement, u: Array, y: Array, present: NDArray[np.bool_], x_out: Array,
                        P_out: Array) -> int:
        """Check ``y`` into ``m``'s buffers and, if it passes, write the posterior into
        ``x_out``, ``P_out``, the innovation, ``S``, NIS and acceptances into ``m``'s buffers,
        and count the gates; return the repairs or a negative status of
        :mod:`qukf.filters.checks`. ``u`` is the input held over the last interval (for
        sensors that measure what it does)."""
        return m.update_call(self._x, self._P, u, y, self._process, m.model, present, m.work,  # type: ignore[no-any-return]
                             x_out, P_out)

    def _step_checked(self, m: Measurement, u: Array, y: Array, present: NDArray[np.bool_], x_out: Array,
                      P_out: Array) -> tuple[int, int]:
        """Predict with ``u`` and update with ``y`` (measurement ``m``) from ``(self._x, self._P)``
        in one compiled call (through the mid-step buffers ``_x_mid``, ``_P_mid``) into
        ``x_out``, ``P_out``.

        Returns ``(predict status, update status)``: ``(NOT_FINITE, 0)`` for a non-finite
        ``u`` and ``(0, status)`` for a ``y`` that :meth:`update` would refuse (except
        ``MEASUREMENT_NONE_PRESENT``), with nothing written; else the repairs of each half, the
        second being ``MEASUREMENT_NONE_PRESENT`` when only the prediction was made."""
        return m.step_call(self._x, self._P, u, y, self._process, m.model, present, m.work,  # type: ignore[no-any-return]
                           x_out, P_out)

    def _run_checked(self, m: Measurement, u: Array, ys: Array, present: NDArray[np.bool_]) -> tuple[int, int, bool]:
        """:meth:`_step_checked` on each row of ``ys`` until one it refuses (see
        :meth:`step_many`); returns ``(rows done, repairs, swapped)``, ``swapped`` when the
        state is left in the spare pair (to commit). A filter on a registered model runs all
        rows in one compiled call; any other takes one call per row and commits as it goes."""
        if m.run_call is not None:
            done, repairs = m.run_call(self._x, self._P, u, ys, self._process, m.model, present, m.work,
                                       self._x_next, self._P_next)
            return done, repairs, done % 2 == 1
        repairs = 0
        for k in range(ys.shape[0]):
            sp, su = self._step_checked(m, u, ys[k], present, self._x_next, self._P_next)
            if sp < 0 or (su < 0 and su != MEASUREMENT_NONE_PRESENT):
                return k, repairs, False
            self._commit()
            repairs += sp + max(su, 0)
        return ys.shape[0], repairs, False

    # --- the last update's diagnostics (first measurement model) ----------------------------
    @property
    def innovation(self) -> Array | None:
        """The last update's innovation ``y ⊖ y_hat`` (m,) (a copy), or None before the first."""
        return self._measurements[0].innovation

    @property
    def S(self) -> Array | None:
        """The last update's innovation covariance (m, m) (a copy), or None before the first."""
        return self._measurements[0].S

    @property
    def nis(self) -> Array:
        """The last update's NIS per group (G,) (NaN for an absent group or before the first)."""
        return self._measurements[0].nis

    @property
    def accepted(self) -> NDArray[np.bool_]:
        """Which groups the last update used (G,)."""
        return self._measurements[0].accepted

    def _commit(self) -> None:
        """Make the spare pair, which the step just wrote, the state."""
        self._x, self._x_next = self._x_next, self._x
        self._P, self._P_next = self._P_next, self._P

    # --- the state ----------------------------------------------------------------------
    @property
    def x(self) -> Array:
        """The state estimate (nx,), quaternion blocks first: a read-only copy.

        Assign to change it (``f.x = x_new``): it is checked as ``x0`` is (same shape, finite,
        unit quaternion blocks, which are renormalised). The copy is read-only so that an
        in-place edit such as ``f.x[0] = 1`` fails loudly instead of changing nothing.
        """
        return _read_only_copy(self._x)

    @x.setter
    def x(self, value: ArrayLike) -> None:
        v = np.asarray(value, dtype=np.float64)
        if v.shape != self._x.shape:
            raise FilterInputError(f"x must have shape {self._x.shape}, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise FilterInputError("x must be finite")
        self._x[...] = check_quaternion_blocks(v, self.nq, "x")

    # --- routine steps in a compiled loop (qukf.filters.routine) ---------------------------
    def routine_buffers(self) -> StepBuffers | None:
        """The buffers of :func:`qukf.filters.routine.routine_step` for this filter's first
        measurement model, or None when it cannot take routine steps (a filter not on a
        registered model, or not compiled). Valid until the filter is changed."""
        m = self._measurements[0]
        if self._records_arg is None or m.sensors_arg is None or not self._compiled:
            return None
        return StepBuffers(self._process, m.model, m.all_present, m.work, np.empty_like(m.iws), self._records_arg)

    def state_pairs(self) -> tuple[Array, Array, Array, Array]:
        """``(x, P, x_spare, P_spare)``: the state and the spare pair, as the filter holds them
        (no copies). A compiled loop steps from one pair into the other and back; after it
        took ``k`` steps, :meth:`took_routine_steps` makes the right pair the state."""
        return self._x, self._P, self._x_next, self._P_next

    def took_routine_steps(self, steps: int, repairs: int) -> None:
        """Account for ``steps`` routine steps taken by a compiled loop from :meth:`state_pairs`
        (the pairs alternating, the first step writing the spare pair) with ``repairs`` repairs
        in all: the counts :meth:`step` would have kept."""
        if steps % 2 == 1:
            self._commit()
        self.repairs += repairs
        if steps > 0:
            self._measurements[0].updated = True

    def live_state(self) -> tuple[Array, Array]:
        """``(x, P)`` as the filter holds them, without a copy: for a loop that reads the state
        every step. Do not modify them, and do not keep them past the next step, which
        reuses these buffers."""
        return self._x, self._P

    @property
    def P(self) -> Array:
        """The error-state covariance (n, n): a read-only copy. Assign to change it; it is
        checked as ``P0`` is (shape, finite, symmetric, positive definite)."""
        return _read_only_copy(self._P)

    @P.setter
    def P(self, value: ArrayLike) -> None:
        self._P[...] = checked_matrix(value, "P", self._P.shape[0])

    # --- the per-sample checks, shared by predict, update and step ---------------------------
    def _checked_u(self, u: ArrayLike | None) -> Array:
        if _is_flat_float64(u) and (self.input_dim is None or u.shape[0] == self.input_dim):
            return u
        ua = EMPTY if u is None else np.asarray(u, dtype=np.float64)
        if not ua.flags.c_contiguous:  # the compiled steps take contiguous arrays only
            ua = np.ascontiguousarray(ua)
        if ua.ndim != 1:
            raise FilterInputError(f"u must be a flat array, got shape {ua.shape}")
        # A compiled model indexes u without bounds checks: a short u would be read past its end.
        if self.input_dim is not None and ua.shape[0] != self.input_dim:
            raise FilterInputError(f"u must have {self.input_dim} numbers (input_dim), got shape {ua.shape}")
        return ua

    def _refuse_u(self, u: Array) -> None:
        """A refused prediction (a non-finite ``u``, or a finite one under which the predicted
        state is not finite): raise when strict, else count the skipped sample."""
        if self.strict:
            if np.all(np.isfinite(u)):
                raise NonFiniteInputError(f"u: the prediction under u = {u} is not finite "
                                          "(the input or the state overflows the model)")
            raise NonFiniteInputError("u must be finite")
        self.skipped += 1

    def _refuse_y(self, status: int, y: Array) -> None:
        """A ``y`` the checked update refused (a negative ``status``): raise, count it as
        skipped (non-finite, not strict) or nothing (no group present)."""
        if status == NOT_FINITE:
            if self.strict:
                raise NonFiniteInputError("y must be finite in its present groups")
            self.skipped += 1
            return
        if status == MEASUREMENT_NONE_PRESENT:
            return
        b = bad_quaternion_block(status)
        nrm = float(np.linalg.norm(y[4 * b : 4 * b + 4]))
        raise FilterInputError(f"y[{4 * b}:{4 * b + 4}] must be a unit quaternion, its norm is {nrm:.6g}")

    # --- public API ------------------------------------------------------------------------
    def predict(self, u: ArrayLike | None = None) -> None:
        """Propagate ``(x, P)`` over one step with input ``u`` (``None`` for no input)."""
        ua = self._checked_u(u)
        status = self._predict_checked(ua, self._x_next, self._P_next)
        if status < 0:  # NOT_FINITE (u or the prediction), the only refusal
            self._refuse_u(ua)
            return
        self._commit()
        self.repairs += status

    def update(self, y: ArrayLike | None, present: ArrayLike | None = None, measurement: int = 0,
               u: ArrayLike | None = None) -> None:
        """Correct ``(x, P)`` with the measurement ``y`` (ny,) of measurement model
        ``measurement`` (default the first), quaternion blocks first.

        ``y = None`` does nothing (a dropout: prediction only). ``present`` (G,) bool says
        which measurement groups ``y`` holds; the values of absent groups are ignored and may
        be NaN. Present groups that fail their gate are rejected and counted. ``u``: the input
        held over the last interval, for sensors that measure what it does (a filter on a
        registered model; default zeros). Checks, in order: the shapes; a non-finite value in
        a present group (an error, or a skipped sample when not strict); no group present
        (nothing to do); a present quaternion block that is not unit within
        :data:`QUATERNION_NORM_TOLERANCE` (an error; it is renormalised otherwise).
        """
        if y is None:
            return
        m = self.measurement(measurement)
        ya, pres = m.checked_y(y, present)
        ua = self._zero_u if u is None else self._checked_u(u)
        status = self._update_checked(m, ua, ya, pres, self._x_next, self._P_next)
        if status < 0:
            self._refuse_y(status, ya)
            return
        self._commit()
        m.updated = True
        self.repairs += status

    @property
    def _zero_u(self) -> Array:
        return np.zeros(self.input_dim) if self.input_dim else EMPTY

    def step(self, u: ArrayLike | None, y: ArrayLike | None, present: ArrayLike | None = None,
             measurement: int = 0) -> None:
        """``predict(u)`` then ``update(y, present, measurement, u)``, in one compiled call.

        The same result, counts and errors as the two calls, at about half the call overhead:
        for a filter in a real-time loop, where one sample brings both an input and a
        measurement. One difference: a ``y`` that is refused with an error (a quaternion off
        unit norm, a non-finite value when strict) is refused before the prediction, so the
        state is left as it was, where the two calls would have kept the prediction.
        """
        if y is None:
            self.predict(u)
            return
        m = self.measurement(measurement)
        ua = self._checked_u(u)
        ya, pres = m.checked_y(y, present)
        sp, su = self._step_checked(m, ua, ya, pres, self._x_next, self._P_next)
        if sp < 0:  # u or its prediction not finite, nothing kept: what predict(u) would do, then update(y)
            self._refuse_u(ua)
            self.update(ya, pres, measurement)
            return
        if su < 0 and su != MEASUREMENT_NONE_PRESENT:  # y refused before the prediction
            self._refuse_y(su, ya)  # raises, unless a non-finite y is to be skipped
            self.predict(ua)
            return
        self._commit()
        self.repairs += sp
        if su >= 0:
            m.updated = True
            self.repairs += su

    def step_many(self, u: ArrayLike | None, ys: ArrayLike, present: ArrayLike | None = None,
                  measurement: int = 0) -> int:
        """``step(u, ys[l], present, measurement)`` for the rows ``l`` of ``ys`` (L, ny) in turn,
        each a sample one step after the last, all under the input ``u``: in one compiled call
        for a filter on a registered model (a sensor sampled faster than anything else, say).

        Returns how many rows it took: all of them (L), with the same results and counts as
        that many calls of :meth:`step`, bit for bit, or fewer when it met a row that
        :meth:`step` would refuse or skip (a non-finite ``u`` or value in a present group, a
        quaternion off unit norm): it stops before that row, with the rows before it taken,
        and leaves it to the caller (:meth:`step` on it raises or skips it as documented).
        """
        m = self.measurement(measurement)
        ua = self._checked_u(u)
        Y = np.asarray(ys, dtype=np.float64)
        if Y.ndim != 2 or Y.shape[1] != m.ny:
            raise FilterInputError(f"ys must have shape (L, {m.ny}), one measurement per row, got {Y.shape}")
        pres = m.checked_y(np.zeros(m.ny), present)[1]
        if Y.shape[0] == 0:
            return 0
        done, repairs, swapped = self._run_checked(m, ua, np.ascontiguousarray(Y), pres)
        if swapped:
            self._commit()
        self.repairs += repairs
        if done and bool(np.any(pres)):
            m.updated = True
        return done
