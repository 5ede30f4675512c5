"""The four state-and-wrench estimators, (filter) x (model): ``qukf-paper``, ``qukf-coupled``,
``ekf-paper`` and ``ekf-coupled`` (SPEC §7, §7b, §8).

An estimator runs at the sample rate: after the plant has moved over one step under the input
``u = [F_th, U_tau]``, call ``predict(u)`` and then ``update(y)`` with the new measurement
``y = [q_wb, r_w, omega_b]``. Its estimates are then read from the properties. The filters
and models are those of :mod:`qukf.filters` and :mod:`qukf.models`; this layer knows nothing
of the simulation or of the controllers.

Faults (SPEC §10; tuned by :class:`~qukf.models.params.FaultConfig`, ``config.faults``):

* the measurement has three groups, :data:`GROUP_NAMES` = attitude (``y[0:4]``), position
  (``y[4:7]``) and rate (``y[7:10]``); ``update(y, present)`` takes a mask of the groups
  present (a dropout of some sensors: a partial update), ``update(None)`` is prediction only;
* each present group passes a chi-square gate on its NIS or is rejected and counted; after
  ``reset_after`` consecutive rejections of a group its states are reset to the measurement
  (:func:`reset_group`);
* a non-finite sample is skipped and counted (default) or raises (``strict``); a malformed
  one (wrong shape, a quaternion far from unit norm, a bad mask) always raises
  :class:`~qukf.filters.base.FilterInputError` (a ``ValueError``) naming the argument, with
  the state unchanged; a quaternion near unit norm is normalised;
* the counts are in :attr:`WrenchEstimator.health`.
"""

from __future__ import annotations

from collections import deque
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import is_compiled, jit
from qukf.estimators import steps
from qukf.filters.base import FilterInputError, NonFiniteInputError
from qukf.filters.ekf import EKF
from qukf.filters.ukf import UKF
from qukf.models.params import GROUP_NAMES, EstimatorConfig, Mode, ModelParams
from qukf.models.transport import (
    E_OMEGA,
    E_R,
    E_ROT,
    E_V,
    NU,
    NW,
    NX,
    NY,
    X_OMEGA,
    X_Q,
    X_R,
    X_V,
    F_transport,
    H_pose_rate,
    f_transport,
    h_pose_rate,
    pack_args,
    state_from_physical,
    wrench_from_state,
    wrench_jacobian,
)

Array = NDArray[np.float64]
FilterKind = Literal["qukf", "ekf"]

ESTIMATOR_NAMES: tuple[str, ...] = ("qukf-paper", "qukf-coupled", "ekf-paper", "ekf-coupled")

# The measurement groups (GROUP_NAMES order): the group of each of the 9 residual dimensions,
# the numbers of y (10,) each group holds, the states it measures and their error-state rows.
ATTITUDE, POSITION, RATE = 0, 1, 2
RESIDUAL_GROUPS = np.repeat(np.arange(len(GROUP_NAMES)), 3)
Y_SLICES: tuple[slice, slice, slice] = (slice(0, 4), slice(4, 7), slice(7, 10))
X_SLICES: tuple[slice, slice, slice] = (X_Q, X_R, X_OMEGA)
E_SLICES: tuple[slice, slice, slice] = (E_ROT, E_R, E_OMEGA)
# A drift of the rejected position innovations counts as a velocity error when its slope
# exceeds this many standard deviations of the slope of pure measurement noise.
DRIFT_SIGNIFICANCE = 3.0
# The smallest quaternion norm initial_state_from_measurement normalises (below: not a quaternion).
MIN_QUATERNION_NORM = 1e-6


def parse_name(name: str) -> tuple[FilterKind, Mode]:
    """``"qukf-coupled" -> ("qukf", "coupled")``; an unknown name raises ``ValueError``."""
    if name not in ESTIMATOR_NAMES:
        raise ValueError(f"unknown estimator {name!r}; known: {list(ESTIMATOR_NAMES)}")
    kind, mode = name.split("-")
    return kind, mode  # type: ignore[return-value]


def vector_view(a: ArrayLike, n: int, name: str) -> Array:
    """``a`` as a float64 vector of shape ``(n,)``, without a copy where it already is one (the
    filters copy what they keep), or a :class:`FilterInputError` naming it."""
    try:
        v = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise FilterInputError(f"{name} must be an array of {n} numbers, got {a!r}") from None
    if v.shape != (n,):
        raise FilterInputError(f"{name} must have shape ({n},), got {v.shape}")
    return v


def finite_vector(a: ArrayLike, n: int, name: str) -> Array:
    """``a`` as a finite float64 vector of shape ``(n,)``, or a :class:`FilterInputError` naming it."""
    v = vector_view(a, n, name)
    if not np.all(np.isfinite(v)):
        raise FilterInputError(f"{name} must be finite, got {v}")
    return v


def group_mask(present: ArrayLike | None, name: str = "present") -> NDArray[np.bool_]:
    """The groups present, (3,) bool in :data:`GROUP_NAMES` order (``None``: all of them)."""
    if present is None:
        return np.ones(len(GROUP_NAMES), dtype=np.bool_)
    m = np.asarray(present)
    if m.shape != (len(GROUP_NAMES),) or not (m.dtype == np.bool_ or np.all((m == 0) | (m == 1))):
        raise FilterInputError(f"{name} must be {len(GROUP_NAMES)} booleans, one per group "
                               f"{list(GROUP_NAMES)}, got {present!r}")
    return m.astype(np.bool_)


def finite_groups(y: Array) -> NDArray[np.bool_]:
    """Which groups of ``y`` (10,) hold only finite numbers, (3,) bool."""
    return np.array([bool(np.all(np.isfinite(y[s]))) for s in Y_SLICES])


def initial_state_from_measurement(y: ArrayLike) -> Array:
    """A physical initial state (19,) from a first measurement ``y = [q, r, omega]`` (10,).

    ``q_wb``, ``r_w`` and ``omega_b`` are taken from ``y`` (the quaternion normalised, whatever
    its norm, as long as it is not below :data:`MIN_QUATERNION_NORM`), the velocity and the
    wrench are zero: ``[q, r, 0, omega, 0]``.
    """
    ya = finite_vector(y, NY, "y")
    nrm = float(np.linalg.norm(ya[0:4]))
    if nrm < MIN_QUATERNION_NORM:
        raise FilterInputError(f"y[0:4] must be a quaternion, its norm is {nrm:.3g}")
    return np.concatenate([ya[0:4] / nrm, ya[4:7], np.zeros(3), ya[7:10], np.zeros(NW)])


@jit
def physical_state_into(x: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
    """``out`` (19,) = the physical state ``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` of the model
    state ``x`` (19,): the first 13 numbers as they are, the wrench by
    :func:`~qukf.models.transport.wrench_from_state` (eq. (35) in the paper mode)."""
    for i in range(NX - NW):
        out[i] = x[i]
    wrench_from_state(x, args, out[NX - NW : NX])


def wrench_of(x: Array, args: Array) -> Array:
    """The physical wrench ``[F_h, M_h]`` (6,) of the model state ``x`` (19,)."""
    out = np.empty(NW)
    wrench_from_state(x, args, out)
    return out


def innovation_drift(t: Array, nu: Array, var: Array) -> Array:
    """The significant drift (3,) of the innovations ``nu`` (n, 3) against the times ``t`` (n,) s.

    The least-squares slope per axis, where it exceeds :data:`DRIFT_SIGNIFICANCE` times its
    own standard deviation for innovations of variance ``var`` (3,) (white noise:
    ``var / sum (t - mean t)^2``); zero elsewhere, and for fewer than two samples. For the
    position group it is the velocity error that the rejected innovations show (m/s, world):
    a sensor jump gives a constant innovation (no drift), a wrong velocity a growing one.
    """
    if t.shape[0] < 2:
        return np.zeros(nu.shape[1])
    tc = t - t.mean()
    stt = float(tc @ tc)
    slope = tc @ (nu - nu.mean(axis=0)) / stt
    significant = np.abs(slope) > DRIFT_SIGNIFICANCE * np.sqrt(var / stt)
    return np.asarray(np.where(significant, slope, 0.0), dtype=np.float64)


def reset_group(x: Array, P: Array, R: Array, y: Array, group: int, args: Array,
                velocity_drift: Array | None = None) -> tuple[Array, Array]:
    """``(x, P)`` with the states of one measurement group reset to the measurement ``y`` (10,).

    ``x`` (19,) model state, ``P`` (18, 18), ``R`` (9, 9), ``group`` an index into
    :data:`GROUP_NAMES`: attitude sets ``q_wb`` to ``y[0:4]`` (normalised), position ``r_w``
    to ``y[4:7]``, rate ``omega_b`` to ``y[7:10]``. The group's rows and columns of ``P``
    become ``R``'s block, with zero cross terms. The *physical* wrench is kept: in the paper
    mode, ``Upsilon = tau_h - delta [v, omega]`` follows a reset rate.

    ``velocity_drift`` (3,) m/s, for a position reset: the drift of the rejected innovations
    (:func:`innovation_drift`); its square is added to the velocity's variances, so that a
    velocity that had gone wrong (after a long dropout, say) is relearned from the next
    positions instead of having every one of them rejected. ``P`` stays positive definite:
    block diagonal in a principal submatrix of ``P`` and ``R``'s block, plus a diagonal >= 0.
    """
    phys = np.concatenate([x[:13], wrench_of(x, args)])
    value = y[Y_SLICES[group]]
    phys[X_SLICES[group]] = value / np.linalg.norm(value) if group == ATTITUDE else value
    e, r = E_SLICES[group], slice(3 * group, 3 * group + 3)
    P_new = P.copy()
    P_new[e, :] = 0.0
    P_new[:, e] = 0.0
    P_new[e, e] = R[r, r]
    if velocity_drift is not None:
        P_new[E_V, E_V] += np.diag(np.asarray(velocity_drift) ** 2)
    return state_from_physical(phys, args), P_new


class WrenchEstimator:
    """A QUKF or an EKF on the paper or the coupled model, estimating state and human wrench.

    Parameters
    ----------
    name : one of :data:`ESTIMATOR_NAMES`.
    params : the physical constants the model assumes.
    config : the filter tuning (``delta``, sigma-point parameters, noise per mode).
    x0 : (19,) the *physical* initial state ``[q_wb, r_w, v_w, omega_b, F_h, M_h]``, the same
        for every estimator (see :func:`initial_state_from_measurement`); in the paper mode it
        is turned into the model state with ``Upsilon = tau_h - delta [v, omega]``.

    The filter's own state and covariance are :attr:`x` (19,) and :attr:`P` (18, 18), in the
    layout of :mod:`qukf.models.transport` (so ``x[13:19]`` is ``Upsilon`` in the paper mode).
    Gates, resets and the stream behaviour come from ``config.faults`` (see the module
    docstring); their counts are in :attr:`health`.
    """

    def __init__(self, name: str, params: ModelParams, config: EstimatorConfig, x0: ArrayLike) -> None:
        kind, mode = parse_name(name)
        self._name, self._kind, self._mode = name, kind, mode
        self._args = pack_args(params, config, mode)
        x_model = state_from_physical(finite_vector(x0, NX, "x0"), self._args)
        noise = config.noise(mode)
        Qk, R, P0 = noise.q_discrete(params.T), noise.r_matrix(), noise.p0_matrix()
        faults = config.faults
        # The filter always raises on a non-finite sample: this layer decides (strict or not)
        # before it calls the filter.
        gating: dict[str, Any] = {"groups": RESIDUAL_GROUPS, "gates": faults.gates(), "strict": True}
        self._filter: UKF | EKF
        # The model-bound steps are the generic ones with the functions bound in, cacheable by numba.
        compiled = is_compiled(steps.qukf_predict)
        bound: tuple[Any, Any] | None
        if kind == "qukf":
            bound = (steps.qukf_predict, steps.qukf_update) if compiled else None
            self._filter = UKF.from_inplace(f_transport, h_pose_rate, self._args, self._args, x_model, P0,
                                            Qk, R, config.alpha, config.beta, config.kappa, 1, 1,
                                            bound_steps=bound, input_dim=NU, **gating)
        else:
            bound = (steps.ekf_predict, steps.ekf_update) if compiled else None
            self._filter = EKF.from_inplace(f_transport, h_pose_rate, F_transport, H_pose_rate, self._args,
                                            self._args, x_model, P0, Qk, R, 1, 1, bound_steps=bound, input_dim=NU,
                                            **gating)
        self._strict = faults.strict
        self._reset_after = faults.reset_after
        self._last_u: Array | None = None
        self._T = params.T
        self._step = 0  # predict calls so far: the time index of the innovations below
        # The position innovations (3,) of the current streak of rejections, with their steps
        # (the last reset_after of them: all that a reset looks at).
        self._streak: deque[tuple[int, Array]] = deque(maxlen=max(self._reset_after, 1))
        self._skipped = 0
        self._missing = np.zeros(len(GROUP_NAMES), dtype=np.int64)
        self._resets = np.zeros(len(GROUP_NAMES), dtype=np.int64)
        self._wrench_map = wrench_jacobian(self._args)

    def predict(self, u: ArrayLike) -> None:
        """Propagate over one step under ``u = [F_th (N), U_tau (N m, body)]`` (4,) held over it.

        A malformed ``u`` raises :class:`FilterInputError` naming it, the state untouched. A
        non-finite ``u`` raises too when ``strict``; otherwise it is counted in
        ``health["skipped"]`` and the last finite input is held over the step instead (with
        none yet, the step is not taken).
        """
        ua = vector_view(u, NU, "u")
        self._step += 1
        try:
            self._filter.predict(ua)  # checks finiteness in its compiled step
        except NonFiniteInputError:
            if self._strict:
                raise FilterInputError(f"u must be finite, got {ua}") from None
            self._skipped += 1
            if self._last_u is not None:
                self._filter.predict(self._last_u)
            return
        self._last_u = ua.copy()

    def update(self, y: ArrayLike | None, present: ArrayLike | None = None) -> None:
        """Correct with ``y = [q_wb (4), r_w (3) m, omega_b (3) rad/s]`` (10,).

        ``y = None``: a dropout of every sensor, prediction only. ``present`` (3,) bool, in
        :data:`GROUP_NAMES` order: the groups ``y`` holds (default all); the numbers of an
        absent group are ignored and may be NaN. Present groups that fail their chi-square
        gate are rejected and counted; a group rejected ``reset_after`` times in a row is
        reset to this measurement (:func:`reset_group`).

        A malformed ``y`` or ``present`` (wrong shape, a quaternion whose norm is off by more
        than the filter's tolerance) raises :class:`FilterInputError` naming it, the state
        untouched; a near-unit quaternion is normalised. A non-finite number in a present
        group raises when ``strict``; otherwise that group is left out and the sample counted
        in ``health["skipped"]``.
        """
        if y is None:
            self._missing += 1
            return
        ya = vector_view(y, NY, "y")
        requested = None if present is None else group_mask(present)
        used = requested
        try:
            # The filter checks finiteness in its compiled step: a clean sample costs nothing
            # here; only a bad one takes the slow path.
            self._filter.update(ya, requested)  # raises, state untouched, on a non-unit quaternion
        except NonFiniteInputError:
            used = self._drop_non_finite(ya, group_mask(requested))
        self._after_update(ya, requested, used)

    def step(self, u: ArrayLike, y: ArrayLike | None, present: ArrayLike | None = None) -> None:
        """``predict(u)`` then ``update(y, present)``: the same result, counts and errors, in one
        compiled filter call for a clean sample (what the simulation calls every step after
        the first). A sample with a non-finite number takes the two calls."""
        if y is None:
            self.predict(u)
            self.update(None)
            return
        ua = vector_view(u, NU, "u")
        ya = vector_view(y, NY, "y")
        requested = None if present is None else group_mask(present)
        try:
            self._filter.step(ua, ya, requested)  # raises, state untouched, on a non-unit quaternion
        except NonFiniteInputError:  # nothing was written: the two calls know what to do
            self.predict(ua)
            self.update(ya, present)
            return
        self._step += 1
        self._last_u = ua.copy()
        self._after_update(ya, requested, requested)

    def _after_update(self, y: Array, requested: NDArray[np.bool_] | None, used: NDArray[np.bool_] | None) -> None:
        """The bookkeeping of an update with ``y``: the groups missing (not ``requested``), the
        position streak and the resets of persistently rejected groups (``used``: the groups
        the filter was given)."""
        if requested is not None:
            self._missing += ~requested
        if self._reset_after:
            streaks = self._filter.consecutive_rejections.tolist()
            self._track_position_streak(used, streaks[POSITION])
            if max(streaks) >= self._reset_after:
                self._reset_persistent(y)

    def _drop_non_finite(self, y: Array, present: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """The update of a sample with non-finite numbers in present groups: raise when strict,
        else update with those groups left out (counted in ``skipped``); returns the groups
        used."""
        bad = present & ~finite_groups(y)
        if self._strict:
            names = [n for n, b in zip(GROUP_NAMES, bad, strict=True) if b]
            raise FilterInputError(f"y must be finite in its present groups; not finite: {names}")
        self._skipped += 1
        used = present & ~bad
        self._filter.update(y, used)
        return used

    def _track_position_streak(self, present: NDArray[np.bool_] | None, streak: int) -> None:
        """Keep the innovations of the position group's current streak of rejections
        (``streak``: its consecutive rejections after this update; 0 when it was accepted)."""
        if present is not None and not present[POSITION]:
            return
        if streak == 0:
            if self._streak:
                self._streak.clear()
        else:
            nu = self._filter.innovation
            if nu is not None:
                self._streak.append((self._step, nu[3 * POSITION : 3 * POSITION + 3]))

    def _reset_persistent(self, y: Array) -> None:
        """Reset every group rejected ``reset_after`` times in a row to the measurement ``y``."""
        if self._reset_after == 0:
            return
        f = self._filter
        for g in np.flatnonzero(f.consecutive_rejections >= self._reset_after):
            drift = None
            if g == POSITION:
                t = np.array([k for k, _ in self._streak], dtype=np.float64) * self._T
                nus = np.array([nu for _, nu in self._streak]).reshape(-1, 3)
                drift = innovation_drift(t, nus, np.diag(f.R)[3 * POSITION : 3 * POSITION + 3])
                self._streak.clear()
            f.x, f.P = reset_group(f.x, f.P, f.R, y, int(g), self._args, drift)
            f.consecutive_rejections[g] = 0
            self._resets[g] += 1

    @property
    def health(self) -> dict[str, Any]:
        """Counters since the start (SPEC §10), JSON-ready.

        ``rejected``, ``resets``, ``missing``: per group (:data:`GROUP_NAMES`), the updates in
        which the group failed its gate, was reset to the measurement, or was absent (a
        dropout; ``update(None)`` counts for every group); ``consecutive_rejections`` per
        group now; ``repairs``: covariances repaired after a failed Cholesky; ``skipped``:
        samples (``u`` or ``y``) with non-finite numbers, skipped in whole or in part.
        """
        f = self._filter

        def per_group(a: NDArray[np.int64]) -> dict[str, int]:
            return {n: int(v) for n, v in zip(GROUP_NAMES, a, strict=True)}

        return {"rejected": per_group(f.rejected), "resets": per_group(self._resets),
                "missing": per_group(self._missing), "consecutive_rejections": per_group(f.consecutive_rejections),
                "repairs": int(f.repairs), "skipped": self._skipped + int(f.skipped)}

    @property
    def name(self) -> str:
        """The estimator's name, e.g. ``"qukf-coupled"``."""
        return self._name

    @property
    def kind(self) -> FilterKind:
        """The filter: ``"qukf"`` or ``"ekf"``."""
        return self._kind

    @property
    def mode(self) -> Mode:
        """The model: ``"paper"`` or ``"coupled"``."""
        return self._mode

    @property
    def args(self) -> Array:
        """The packed model parameters (a copy)."""
        return self._args.copy()

    @property
    def compiled(self) -> bool:
        """True when the filter steps run compiled."""
        return self._filter.compiled

    @property
    def x(self) -> Array:
        """The filter's state (19,) in the model's layout (a copy)."""
        return self._filter.live_state()[0].copy()

    @property
    def P(self) -> Array:
        """The error-state covariance (18, 18) (a copy)."""
        return self._filter.live_state()[1].copy()

    @property
    def q_wb(self) -> Array:
        """Attitude, unit quaternion ``[w, x, y, z]`` rotating body into world (4,)."""
        return self._filter.live_state()[0][X_Q].copy()

    @property
    def r_w(self) -> Array:
        """Position of the centre of mass, m, world (3,)."""
        return self._filter.live_state()[0][X_R].copy()

    @property
    def v_w(self) -> Array:
        """Velocity, m/s, world (3,)."""
        return self._filter.live_state()[0][X_V].copy()

    @property
    def omega_b(self) -> Array:
        """Body angular rate, rad/s, body (3,)."""
        return self._filter.live_state()[0][X_OMEGA].copy()

    @property
    def wrench(self) -> Array:
        """Human wrench estimate ``[F_h (N, world), M_h (N m, body)]`` (6,).

        Paper mode: ``Upsilon + delta [v, omega]`` (eq. (35)); coupled mode: the wrench states.
        """
        return wrench_of(self._filter.live_state()[0], self._args)

    def estimate_into(self, out: Array) -> None:
        """Write the physical estimate ``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` (19,) into ``out``:
        every property above in one compiled call (what the simulation records per step)."""
        physical_state_into(self._filter.live_state()[0], self._args, out)

    @property
    def wrench_cov(self) -> Array:
        """Covariance (6, 6) of :attr:`wrench`, ``W P W^T`` with the linear map ``W`` (6, 18)."""
        W = self._wrench_map
        return W @ self._filter.live_state()[1] @ W.T

    @property
    def innovation(self) -> Array | None:
        """The last update's innovation ``y ⊖ y_hat`` (9,), or None before the first update."""
        nu = self._filter.innovation
        return None if nu is None else nu.copy()

    @property
    def S(self) -> Array | None:
        """The last update's innovation covariance (9, 9), or None before the first update."""
        S = self._filter.S
        return None if S is None else S.copy()


def make_estimator(name: str, params: ModelParams, config: EstimatorConfig, x0: ArrayLike) -> WrenchEstimator:
    """The estimator called ``name`` (one of :data:`ESTIMATOR_NAMES`), started at ``x0`` (19,)."""
    return WrenchEstimator(name, params, config, x0)
