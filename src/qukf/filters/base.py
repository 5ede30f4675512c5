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

The hot path is lean: each ``predict``, ``update`` or ``step`` (both at once) is one compiled
call (a "checked" step: the per-sample checks of :mod:`qukf.filters.checks`, the step, the
gate counts) whose status is turned into errors and counts here; the step writes into a
workspace, into the spare one of two ``(x, P)`` buffer pairs (which then becomes the state:
nothing is allocated per step), and the last update's innovation, ``S``, NIS and acceptances
into buffers of the filter, which the properties hand out as copies. A call from Python costs
about 60 ns per array argument on top of the arithmetic, which is why the steps take few.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf.filters.checks import MEASUREMENT_NONE_PRESENT, NOT_FINITE, bad_quaternion_block, int_views

Array = NDArray[np.float64]
EMPTY = np.zeros(0)

# A quaternion block whose norm differs from 1 by more than this is refused rather than
# silently renormalised: it is almost certainly not a quaternion (wrong layout, scalar last...).
QUATERNION_NORM_TOLERANCE = 1e-6


class FilterInputError(ValueError):
    """A malformed argument of a filter: the message names it; the filter state is unchanged."""


class NonFiniteInputError(FilterInputError):
    """A strict filter's ``u``, or a present group of its ``y``, holds NaN or inf.

    A subclass of :class:`FilterInputError`, so that a caller with its own policy for such
    samples (drop the bad groups, hold the last input) can catch just this case.
    """


# Model-bound steps (see qukf.estimators.steps): each functional (predict, update) pair, and
# each in-place triple itself, maps to its in-place (predict, update, step) triple.
_BOUND_STEPS: dict[tuple[Any, ...], tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any]]] = {}


def register_bound_steps(functional: tuple[Callable[..., Any], Callable[..., Any]],
                         inplace: tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any]]) -> None:
    """Declare ``inplace = (predict_into, update_into, step_into)`` the workspace form of the
    model-bound steps ``functional = (predict, update)``; a filter given either as
    ``bound_steps`` then runs ``inplace``. They must compute what the generic steps compute."""
    triple = (inplace[0], inplace[1], inplace[2])
    _BOUND_STEPS[(functional[0], functional[1])] = triple
    _BOUND_STEPS[triple] = triple


def inplace_bound_steps(bound: Sequence[Callable[..., Any]]) -> tuple[Callable[..., Any], Callable[..., Any],
                                                                       Callable[..., Any]]:
    """The registered in-place triple of ``bound_steps`` (a ``TypeError`` if there is none)."""
    try:
        return _BOUND_STEPS[tuple(bound)]
    except (KeyError, TypeError):
        raise TypeError("bound_steps must be a (predict, update) pair registered with "
                        "qukf.filters.base.register_bound_steps") from None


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


def _read_only_copy(a: Array) -> Array:
    out = a.copy()
    out.flags.writeable = False
    return out


def _assign(buffer: Array, value: ArrayLike, name: str) -> None:
    """Write ``value`` into ``buffer`` in place, refusing another shape."""
    v = np.asarray(value, dtype=np.float64)
    if v.shape != buffer.shape:
        raise FilterInputError(f"{name} must have shape {buffer.shape}, got {v.shape}")
    buffer[...] = v


class ManifoldFilter:
    """State, covariance, checks and counters of a filter on quaternion-block states.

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
    """

    input_dim: int | None = None
    _compiled = False

    @property
    def compiled(self) -> bool:
        """True when the steps run compiled (every model function is a numba function).

        False under ``NUMBA_DISABLE_JIT=1``, where nothing is compiled.
        """
        return self._compiled


    def _init_state(
        self,
        x0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        x_quaternions: int,
        y_quaternions: int,
        groups: ArrayLike | None,
        gates: ArrayLike | None,
        strict: bool,
    ) -> None:
        nq, nqy = int(x_quaternions), int(y_quaternions)
        if nq < 0 or nqy < 0:
            raise FilterInputError("x_quaternions and y_quaternions must be >= 0")
        x = np.array(x0, dtype=np.float64)
        if x.ndim != 1 or x.shape[0] < 4 * nq:
            raise FilterInputError(f"x0 must be a flat array of at least {4 * nq} numbers, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise FilterInputError("x0 must be finite")
        self.nq, self.nqy = nq, nqy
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
        self.Q = checked_matrix(Q, "Q", n)
        self.R = checked_matrix(R, "R", None)
        my = self.R.shape[0]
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
        self.groups, self.gates, self.strict = g, gt, bool(strict)
        self.n_groups = n_groups
        self._all_present = np.ones(n_groups, dtype=np.bool_)
        self._ny = my + nqy
        self._updated = False
        self.repairs = 0
        self.skipped = 0

    def _bind_buffers(self, iws: NDArray[np.int64], gates: Array, y_work: Array, nu: Array, nis: Array,
                      S: Array) -> None:
        """Take the filter's buffers, views into its workspaces (made by the subclass): the
        integer one of :func:`~qukf.filters.checks.int_workspace` (groups, acceptances, gate
        counts), and the gates, the checked measurement and the last update's innovation, NIS
        and ``S``. ``groups``, ``gates``, ``rejected`` and ``consecutive_rejections`` stay
        public attributes: they are these views (modify them in place)."""
        my, G = self.R.shape[0], self.n_groups
        self._iws = iws
        self.groups, self._y_group, self._accepted, self.rejected, self.consecutive_rejections = int_views(
            iws, my, self._ny, G)
        self.gates, self._y, self._nu, self._nis, self._S = gates, y_work, nu, nis, S

    # --- the two steps the filters implement --------------------------------------------
    def _predict_checked(self, u: Array, x_out: Array, P_out: Array) -> int:
        """Write the prediction from ``(self._x, self._P)`` into ``x_out``, ``P_out``; return the
        repairs, or :data:`~qukf.filters.checks.NOT_FINITE` for a non-finite ``u``."""
        raise NotImplementedError

    def _update_checked(self, y: Array, present: NDArray[np.bool_], x_out: Array, P_out: Array) -> int:
        """Check ``y`` into ``self._y`` and, if it passes, write the posterior into ``x_out``,
        ``P_out``, the innovation, ``S``, NIS and acceptances into the buffers of
        :meth:`_bind_buffers`, and count the gates; return the repairs or a negative status of
        :mod:`qukf.filters.checks`."""
        raise NotImplementedError

    # --- the last update's diagnostics ---------------------------------------------------
    @property
    def innovation(self) -> Array | None:
        """The last update's innovation ``y ⊖ y_hat`` (m,) (a copy), or None before the first."""
        return self._nu.copy() if self._updated else None

    @property
    def S(self) -> Array | None:
        """The last update's innovation covariance (m, m) (a copy), or None before the first."""
        return self._S.copy() if self._updated else None

    @property
    def nis(self) -> Array:
        """The last update's NIS per group (G,) (NaN for an absent group or before the first)."""
        return self._nis.copy()

    @property
    def accepted(self) -> NDArray[np.bool_]:
        """Which groups the last update used (G,)."""
        return self._accepted == 1

    def _step_checked(self, u: Array, y: Array, present: NDArray[np.bool_], x_out: Array,
                      P_out: Array) -> tuple[int, int]:
        """Predict with ``u`` and update with ``y`` from ``(self._x, self._P)`` in one compiled call
        (through the mid-step buffers ``_x_mid``, ``_P_mid``) into ``x_out``, ``P_out``.

        Returns ``(predict status, update status)``: ``(NOT_FINITE, 0)`` for a non-finite
        ``u`` and ``(0, status)`` for a ``y`` that :meth:`update` would refuse (except
        ``MEASUREMENT_NONE_PRESENT``), with nothing written; else the repairs of each half, the
        second being ``MEASUREMENT_NONE_PRESENT`` when only the prediction was made."""
        raise NotImplementedError

    def _commit(self) -> None:
        """Make the spare pair, which the step just wrote, the state."""
        self._x, self._x_next = self._x_next, self._x
        self._P, self._P_next = self._P_next, self._P

    # --- the state ----------------------------------------------------------------------
    @property
    def x(self) -> Array:
        """The state estimate (nx,), quaternion blocks first: a read-only copy.

        Assign to change it (``f.x = x_new``, same shape); the copy is read-only so that an
        in-place edit such as ``f.x[0] = 1`` fails loudly instead of changing nothing.
        """
        return _read_only_copy(self._x)

    @x.setter
    def x(self, value: ArrayLike) -> None:
        _assign(self._x, value, "x")

    def live_state(self) -> tuple[Array, Array]:
        """``(x, P)`` as the filter holds them, without a copy: for a loop that reads the state
        every step. Do not modify them, and do not keep them past the next step, which
        reuses these buffers."""
        return self._x, self._P

    @property
    def P(self) -> Array:
        """The error-state covariance (n, n): a read-only copy (assign to change it, as :attr:`x`)."""
        return _read_only_copy(self._P)

    @P.setter
    def P(self, value: ArrayLike) -> None:
        _assign(self._P, value, "P")

    # --- the per-sample checks, shared by predict, update and step ---------------------------
    def _checked_u(self, u: ArrayLike | None) -> Array:
        ua = EMPTY if u is None else np.asarray(u, dtype=np.float64)
        if ua.ndim != 1:
            raise FilterInputError(f"u must be a flat array, got shape {ua.shape}")
        # A compiled model indexes u without bounds checks: a short u would be read past its end.
        if self.input_dim is not None and ua.shape[0] != self.input_dim:
            raise FilterInputError(f"u must have {self.input_dim} numbers (input_dim), got shape {ua.shape}")
        return ua

    def _checked_y(self, y: ArrayLike, present: ArrayLike | None) -> tuple[Array, NDArray[np.bool_]]:
        ya = np.asarray(y, dtype=np.float64)
        if ya.ndim != 1 or ya.shape[0] != self._ny:
            raise FilterInputError(f"y must have {self._ny} numbers to match R and y_quaternions, got shape {ya.shape}")
        if present is None:
            return ya, self._all_present
        pres = np.array(present, dtype=np.bool_)
        if pres.shape != (self.n_groups,):
            raise FilterInputError(f"present must be {self.n_groups} booleans, one per group, got {pres}")
        return ya, pres

    def _refuse_u(self) -> None:
        """A non-finite ``u``: raise when strict, else count the skipped sample."""
        if self.strict:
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
        if status < 0:  # NOT_FINITE, the only refusal
            self._refuse_u()
            return
        self._commit()
        self.repairs += status

    def update(self, y: ArrayLike | None, present: ArrayLike | None = None) -> None:
        """Correct ``(x, P)`` with the measurement ``y`` (ny,), quaternion blocks first.

        ``y = None`` does nothing (a dropout: prediction only). ``present`` (G,) bool says
        which measurement groups ``y`` holds; the values of absent groups are ignored and may
        be NaN. Present groups that fail their gate are rejected and counted. Checks, in
        order: the shapes; a non-finite value in a present group (an error, or a skipped
        sample when not strict); no group present (nothing to do); a present quaternion block
        that is not unit within :data:`QUATERNION_NORM_TOLERANCE` (an error; it is
        renormalised otherwise).
        """
        if y is None:
            return
        ya, pres = self._checked_y(y, present)
        status = self._update_checked(ya, pres, self._x_next, self._P_next)
        if status < 0:
            self._refuse_y(status, ya)
            return
        self._commit()
        self._updated = True
        self.repairs += status

    def step(self, u: ArrayLike | None, y: ArrayLike | None, present: ArrayLike | None = None) -> None:
        """``predict(u)`` then ``update(y, present)``, in one compiled call.

        The same result, counts and errors as the two calls, at about half the call overhead:
        for a filter in a real-time loop, where one sample brings both an input and a
        measurement. One difference: a ``y`` that is refused with an error (a quaternion off
        unit norm, a non-finite value when strict) is refused before the prediction, so the
        state is left as it was, where the two calls would have kept the prediction.
        """
        if y is None:
            self.predict(u)
            return
        ua = self._checked_u(u)
        ya, pres = self._checked_y(y, present)
        sp, su = self._step_checked(ua, ya, pres, self._x_next, self._P_next)
        if sp < 0:  # u not finite, nothing written: what predict(u) would do, then update(y)
            self._refuse_u()
            self.update(ya, pres)
            return
        if su < 0 and su != MEASUREMENT_NONE_PRESENT:  # y refused before the prediction
            self._refuse_y(su, ya)  # raises, unless a non-finite y is to be skipped
            self.predict(ua)
            return
        self._commit()
        self.repairs += sp
        if su >= 0:
            self._updated = True
            self.repairs += su
