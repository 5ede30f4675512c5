"""State-and-wrench estimators: (QUKF | EKF) x (model) x (sensor set), at a fixed rate or as
samples arrive.

Two ways to feed an :class:`Estimator`:

* **fixed rate** (the simulation's fast path): ``step(u, y, present)`` predicts over the
  model's sample time ``T`` under ``u`` and fuses the full measurement ``y`` of its sensor set
  (``present`` says which sensors it holds), in one compiled call;
* **a fast sensor** (an IMU at 1 kHz beside a 100 Hz pose): ``run(sensors, ys, dt, u)`` takes
  ``L`` samples of those sensors, one every ``dt`` s, each a prediction over ``dt`` and the
  update of that sample, in one compiled call (:meth:`~qukf.filters.base.ManifoldFilter.step_many`
  on a measurement model of just those sensors);
* **asynchronous** (sensor callbacks, logs at mixed rates): ``predict_to(t, u)`` advances the
  state to the time ``t`` (s) under the input ``u``, held over the interval, with the model
  discretised over that interval whatever its length; ``update(sensor, y, t)`` fuses one
  sensor's sample (or several sensors' at once: a tuple of names and their measurements
  concatenated), first predicting to ``t`` with the last input if ``t`` is ahead.

Time is kept in integer nanoseconds, so that equal intervals give exactly the model's ``T``
(``10_000_000 / 1e9 == 0.01``): the asynchronous path with equal intervals gives the
fixed-rate numbers bit for bit. A sample older than the state is late: it is counted and
dropped (or refused, when strict).

The input is ``u = [F_b (3, N, body), M_b (3, N m, body)]``, the rotors' force and torque.
The estimates are read from the properties, in the physical layout
:data:`qukf.layout.PHYSICAL` whatever the model's own state is.

Faults (tuned by ``config.faults`` and ``config.sensors``):

* each sensor is one measurement group with its own chi-square gate: a present sensor whose
  NIS exceeds its gate is rejected and counted; after ``reset_after`` consecutive rejections
  the states it measures are reset to its measurement (:meth:`Estimator.reset`); a sensor that
  measures no state directly (the IMU's) is counted and never reset;
* a non-finite sample is skipped and counted (default) or raises (``strict``); a malformed
  one (wrong shape, a quaternion far from unit norm, an unknown sensor) always raises
  :class:`~qukf.filters.base.FilterInputError` (a ``ValueError``) naming the argument, with
  the state and every counter unchanged; a quaternion near unit norm is normalised;
* the counts are in :attr:`Estimator.health`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import entry_point_after_first_call
from qukf.dispatch import argument
from qukf.filters.base import FilterInputError, NonFiniteInputError
from qukf.filters.ekf import EKF
from qukf.filters.linalg import congruence_into
from qukf.filters.ukf import UKF
from qukf.layout import KINEMATIC_BLOCKS, PHYSICAL
from qukf.models.model import RigidBodyModel
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.models.rigid_body import NU
from qukf.sensors import UNITS, SensorSet, SensorUnit

Array = NDArray[np.float64]
FilterKind = Literal["qukf", "ekf"]
FILTER_KINDS: tuple[FilterKind, ...] = ("qukf", "ekf")

NS_PER_S = 1_000_000_000
# A drift of the rejected position innovations counts as a velocity error when its slope
# exceeds this many standard deviations of the slope of pure measurement noise.
DRIFT_SIGNIFICANCE = 3.0
# The smallest quaternion norm initial_state normalises (below: not a quaternion).
MIN_QUATERNION_NORM = 1e-6
# The physical estimate's wrench, as a slice of the physical state.
WRENCH = slice(PHYSICAL.offset("F_h"), PHYSICAL.offset("M_h") + 3)


def to_ns(t_s: float) -> int:
    """A time in seconds as integer nanoseconds (the estimators' clock)."""
    return round(float(t_s) * NS_PER_S)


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


def innovation_drift(t: Array, nu: Array, var: Array) -> Array:
    """The significant drift (3,) of the innovations ``nu`` (n, 3) against the times ``t`` (n,) s.

    The least-squares slope per axis, where it exceeds :data:`DRIFT_SIGNIFICANCE` times its
    own standard deviation for innovations of variance ``var`` (3,) (white noise:
    ``var / sum (t - mean t)^2``); zero elsewhere, and for fewer than two samples. For the
    position sensor it is the velocity error that the rejected innovations show (m/s, world):
    a sensor jump gives a constant innovation (no drift), a wrong velocity a growing one.
    """
    if t.shape[0] < 2:
        return np.zeros(nu.shape[1])
    tc = t - t.mean()
    stt = float(tc @ tc)
    slope = tc @ (nu - nu.mean(axis=0)) / stt
    significant = np.abs(slope) > DRIFT_SIGNIFICANCE * np.sqrt(var / stt)
    return np.asarray(np.where(significant, slope, 0.0), dtype=np.float64)


def initial_state(sensors: SensorSet, y: ArrayLike) -> Array:
    """A physical initial state (19,) from a first measurement ``y`` of the sensor set.

    Each sensor that measures a kinematic block directly sets it (a quaternion normalised,
    whatever its norm, unless it is below :data:`MIN_QUATERNION_NORM`); the rest (velocity,
    wrench, and anything not measured) is zero, the attitude the identity if not measured.
    """
    ya = finite_vector(y, sensors.ny, "y")
    x = np.zeros(PHYSICAL.nx)
    x[PHYSICAL.slice("q_wb")] = (1.0, 0.0, 0.0, 0.0)
    for unit in sensors.units:
        if unit.measures not in KINEMATIC_BLOCKS:
            continue
        value = ya[sensors.y_slices[unit.name]]
        if unit.nqy:
            nrm = float(np.linalg.norm(value))
            if nrm < MIN_QUATERNION_NORM:
                s = sensors.y_slices[unit.name]
                raise FilterInputError(f"y[{s.start}:{s.stop}] must be a quaternion, its norm is {nrm:.3g}")
            value = value / nrm
        x[PHYSICAL.slice(unit.measures)] = value
    return x


def resolve_units(sensors: Sequence[str | type[SensorUnit]]) -> tuple[type[SensorUnit], ...]:
    """The unit classes of ``sensors`` (names or classes); an unknown name raises
    :class:`FilterInputError` naming it."""
    units: list[type[SensorUnit]] = []
    for s in sensors:
        if isinstance(s, str):
            if s not in UNITS:
                raise FilterInputError(f"sensors: unknown sensor {s!r} (known: {', '.join(UNITS)})")
            units.append(UNITS[s])
        else:
            units.append(s)
    return tuple(units)


def model_for(model: RigidBodyModel, sensors: Sequence[str | type[SensorUnit]]) -> RigidBodyModel:
    """``model`` with the bias blocks of the units ``sensors`` that its state lacks, in the
    units' order (:meth:`~qukf.models.model.RigidBodyModel.with_blocks`): the accelerometer's
    and the gyro's biases for an IMU. A unit the model cannot use (an accelerometer on the
    paper model, which has no ``F_h``) raises :class:`FilterInputError` naming both."""
    units = resolve_units(sensors)
    for u in units:
        if not u.usable_on(model.layout):
            missing = [b for b in u.requires if b not in model.layout]
            raise FilterInputError(f"sensors: the {model.name} model cannot use the {u.name} (its state has no "
                                   f"{', '.join(missing)})")
    blocks = tuple(b for u in units for b in u.bias_blocks if b.name not in model.layout)
    return model.with_blocks(blocks)


def sensor_set(sensors: Sequence[str | type[SensorUnit]], model: RigidBodyModel,
               config: EstimatorConfig | None = None) -> SensorSet:
    """The sensor set of the units ``sensors`` (names or classes) on ``model``'s state, with the
    filters' noise and gates of ``config`` (``config.sensors``; the units' defaults otherwise).
    An unknown sensor name raises :class:`FilterInputError` naming it."""
    units = resolve_units(sensors)
    cfg = config if config is not None else EstimatorConfig()
    unknown = sorted(set(cfg.sensors) - set(UNITS))
    if unknown:
        raise FilterInputError(f"estimator.sensors.{unknown[0]}: unknown sensor (known: {', '.join(UNITS)})")
    names = {u.name for u in units}
    variance = {k: v for k, v in cfg.sensor_variance().items() if k in names}
    gates = {k: v for k, v in cfg.gate_probabilities().items() if k in names}
    try:
        return SensorSet(units, model.layout, variance, gates)
    except ValueError as exc:
        raise FilterInputError(f"estimator.sensors.{exc}") from None


class Estimator:
    """A QUKF or an EKF on a model and a sensor set, estimating the state and the human wrench.

    Parameters
    ----------
    kind : ``"qukf"`` or ``"ekf"``.
    model : the estimation model (:data:`qukf.models.MODELS`: ``paper``, ``coupled``, ...).
    sensors : the sensor units (names or classes, e.g. ``("attitude", "position", "rate")``),
        or a :class:`~qukf.sensors.SensorSet` on the model's layout. Given as units, the model
        is extended with the bias blocks they need (:func:`model_for`: with an IMU, the
        accelerometer's and the gyro's biases, random walks).
    params : the physical constants the model assumes; ``params.sample_time_s`` is the fixed-rate step.
    config : the tuning (``delta``, sigma-point parameters, noise overrides, faults).
    x0 : (19,) the *physical* initial state ``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` (see
        :func:`initial_state`); the model's own state is made from it
        (:meth:`~qukf.models.model.RigidBodyModel.from_physical`).
    t0 : the time of ``x0``, s (the asynchronous clock's start).
    name : how the estimator is called in records (default ``"<kind>-<model>"``).
    """

    def __init__(self, kind: FilterKind, model: RigidBodyModel, sensors: Sequence[str | type[SensorUnit]] | SensorSet,
                 params: ModelParams, config: EstimatorConfig, x0: ArrayLike, t0: float = 0.0,
                 name: str | None = None) -> None:
        if kind not in FILTER_KINDS:
            raise ValueError(f"kind must be one of {list(FILTER_KINDS)}, got {kind!r}")
        if not isinstance(sensors, SensorSet):
            model = model_for(model, sensors)
        self._kind, self._model = kind, model
        self._name = name if name is not None else f"{kind}-{model.name}"
        self._params, self._config = params, config
        self._delta = config.delta
        layout = model.layout
        self._sensors = sensors if isinstance(sensors, SensorSet) else sensor_set(sensors, model, config)
        if self._sensors.layout is not layout:
            raise ValueError(f"the sensor set is on the {self._sensors.layout.name} state, "
                             f"the model's is {layout.name}")
        noise = config.noise(model.config_key)
        try:
            self._q_density = layout.q_density(noise.q)
            P0 = layout.p0(noise.sigma0)
        except ValueError as exc:
            raise FilterInputError(f"estimator.{model.config_key}.{exc}") from None
        self._sample_time_ns = to_ns(params.sample_time_s)
        self._dt_ns = self._sample_time_ns
        rec = model.record(params, params.sample_time_s, self._delta)
        x_model = model.from_physical(finite_vector(x0, PHYSICAL.nx, "x0"), rec)
        Qk = np.diag(self._q_density * params.sample_time_s)
        s = self._sensors
        # The filter always raises on a non-finite sample: this layer decides (strict or not).
        options: dict[str, Any] = {"groups": s.groups, "gates": s.gates, "strict": True, "input_dim": NU}
        self._filter: UKF | EKF
        if kind == "qukf":
            n_lin = model.n_linear if config.sigma == "reduced" else 0
            self._filter = UKF.from_model(rec, s.record, x_model, P0, Qk, s.R, config.alpha, config.beta,
                                          config.kappa, layout.nq, s.nqy, linear_tail=n_lin, **options)
        else:
            self._filter = EKF.from_model(rec, s.record, x_model, P0, Qk, s.R, layout.nq, s.nqy, **options)
        self._t_ns = to_ns(t0)
        self._strict = config.faults.strict
        self._reset_after = config.faults.reset_after
        self._last_u: Array = np.zeros(NU)
        self._have_u = False
        G = len(s.units)
        self._all = np.ones(G, dtype=np.bool_)
        self._y_buffer = np.full(s.ny, np.nan)
        # The position innovations (3,) of the current streak of rejections, with their times
        # (the last reset_after of them: all that a reset looks at).
        self._position = s.names.index("position") if "position" in s.names else -1
        self._streak: deque[tuple[int, Array]] = deque(maxlen=max(self._reset_after, 1))
        self._skipped = 0
        self._late = 0
        self._missing = np.zeros(G, dtype=np.int64)
        # The sensors fused at their own rate by run(): never counted missing from the other updates.
        self._own_rate = np.zeros(G, dtype=np.bool_)
        self._resets = np.zeros(G, dtype=np.int64)
        self._wrench_map = model.wrench_jacobian(rec)
        self._wrench_work = np.empty_like(self._wrench_map)  # congruence_into's scratch
        self._physical = np.empty(PHYSICAL.nx)
        self._p_arg = argument(self._filter.params)  # the filter's record, as compiled code takes it
        # estimate_into's compiled call, through its entry point after the first (qukf._jit): its
        # arguments are the filter's state buffers, the record and the caller's rows.
        self._physical_call = entry_point_after_first_call(
            model.physical, lambda ep: setattr(self, "_physical_call", ep))
        # The filter's measurement models beyond the first (the whole set): one per combination
        # of sensors that run() fuses, by their names, with the set's index of each of its sensors.
        self._subsets: dict[tuple[str, ...], tuple[int, SensorSet, NDArray[np.int64]]] = {}

    # --- construction helpers -----------------------------------------------------------------
    def _set_dt(self, dt_ns: int) -> None:
        """Discretise the model over ``dt_ns`` (when it differs from the current step)."""
        if dt_ns == self._dt_ns:
            return
        dt = dt_ns / NS_PER_S
        f = self._filter
        self._model.set_dt(f.params, self._params, dt, self._delta)
        np.fill_diagonal(f.Q, self._q_density * dt)  # Q is diagonal: its off-diagonal zeros stay
        self._dt_ns = dt_ns

    # --- the fixed-rate path ------------------------------------------------------------------
    def predict(self, u: ArrayLike) -> None:
        """Propagate over one fixed step ``T`` under ``u = [F_b (N), M_b (N m)]`` (6,, body)
        held over it.

        A malformed ``u`` raises :class:`FilterInputError` naming it, the state and the
        counters untouched. A non-finite ``u``, or a finite one under which the prediction is
        not finite (it overflows the model: a spike of 1e300), raises too when ``strict``;
        otherwise it is counted in ``health["skipped"]`` and the last good input is held over
        the step instead (with none yet, the step is not taken and the clock stays). A state
        that overflows the model under that input too raises: it has diverged.
        """
        self._predict_over(self._sample_time_ns, vector_view(u, NU, "u"))

    def _predict_over(self, dt_ns: int, ua: Array) -> None:
        self._set_dt(dt_ns)
        try:
            self._filter.predict(ua)  # checks u and the prediction in its compiled step
        except NonFiniteInputError as exc:
            if self._strict:
                if np.all(np.isfinite(ua)):
                    raise FilterInputError(str(exc)) from None
                raise FilterInputError(f"u must be finite, got {ua}") from None
            if not self._have_u:
                self._skipped += 1
                return
            try:  # the state overflowing the model under the last good input too: refuse
                self._filter.predict(self._last_u)
            except NonFiniteInputError:
                raise FilterInputError(f"u: the prediction is not finite under u = {ua} nor under the last "
                                       f"finite input {self._last_u}: the state has diverged") from None
            self._skipped += 1
        else:
            self._last_u[:] = ua
            self._have_u = True
        self._t_ns += dt_ns

    def update_all(self, y: ArrayLike | None, present: ArrayLike | None = None) -> None:
        """Fuse the full measurement ``y`` (ny,) of the sensor set (its units one after the
        other, :attr:`sensors`), at the current time.

        ``y = None``: a dropout of every sensor, prediction only. ``present`` (G,) bool, one
        per sensor in the set's order: the sensors ``y`` holds (default all); the numbers of
        an absent sensor are ignored and may be NaN. Present sensors that fail their gate are
        rejected and counted; a sensor rejected ``reset_after`` times in a row is reset to
        this measurement (:meth:`reset`).

        A malformed ``y`` or ``present`` raises :class:`FilterInputError` naming it, the state
        untouched; a near-unit quaternion is normalised. A non-finite number in a present
        sensor raises when ``strict``; otherwise that sensor is left out and the sample
        counted in ``health["skipped"]``.
        """
        if y is None:
            self._missing += 1
            return
        ya = vector_view(y, self._sensors.ny, "y")
        requested = None if present is None else self._mask(present)
        used = requested
        try:
            self._filter.update(ya, requested, u=self._last_u)  # raises, state untouched, on a bad quaternion
        except NonFiniteInputError:
            used = self._drop_non_finite(ya, self._mask(requested))
        self._after_update(ya, requested, used)

    def step(self, u: ArrayLike, y: ArrayLike | None, present: ArrayLike | None = None) -> None:
        """``predict(u)`` then ``update_all(y, present)``: the same result, counts and errors, in
        one compiled filter call for a clean sample (what the simulation calls every step
        after the first). A sample with a non-finite number takes the two calls."""
        if y is None:
            self.predict(u)
            self.update_all(None)
            return
        ua = vector_view(u, NU, "u")
        ya = vector_view(y, self._sensors.ny, "y")
        requested = None if present is None else self._mask(present)
        self._set_dt(self._sample_time_ns)
        try:
            self._filter.step(ua, ya, requested)  # raises, state untouched, on a bad quaternion
        except NonFiniteInputError:  # nothing was written: the two calls know what to do
            self.predict(ua)
            self.update_all(ya, present)
            return
        self._t_ns += self._sample_time_ns
        self._last_u[:] = ua
        self._have_u = True
        self._after_update(ya, requested, requested)

    # --- routine steps in a compiled loop (qukf.filters.routine) ------------------------------
    def routine_buffers(self, dt_ns: int | None = None) -> Any:
        """The filter's buffers for :func:`qukf.filters.routine.routine_step`, when the next
        steps of ``dt_ns`` each (default the fixed ``T``: :meth:`step`; a replay's samples at a
        steady interval: :meth:`update` with any of the sensors) may be taken by a compiled
        loop: the filter is compiled on a registered model, no rejection streak is open (so
        that the bookkeeping after a routine step has nothing to do) and, given ``dt_ns`` (a
        loop that predicts under the estimator's held input), it has an input to hold. The
        model is then discretised over ``dt_ns``. None otherwise: take the next step in Python."""
        f = self._filter
        if (dt_ns is not None and not self._have_u) or self._streak or bool(np.any(f.consecutive_rejections)):
            return None
        b = f.routine_buffers()
        if b is not None:
            self._set_dt(self._sample_time_ns if dt_ns is None else int(dt_ns))
        return b

    def took_routine_steps(self, steps: int, repairs: int, last_u: Array,
                           missing: NDArray[np.int64] | None = None) -> None:
        """Account for ``steps`` routine steps taken by a compiled loop from the filter's
        :meth:`~qukf.filters.base.ManifoldFilter.state_pairs` (each of the interval
        :meth:`routine_buffers` set), with ``repairs`` repairs, ``last_u`` (6,) the input held
        from the last one on, ``missing`` (G,) how many of the steps each sensor was absent
        from (None: none): what :meth:`step` or :meth:`update` would have kept."""
        self._filter.took_routine_steps(steps, repairs)
        if missing is not None:  # as _after_update counts them: not for a sensor at its own rate
            self._missing += np.where(self._own_rate, 0, missing)
        if steps > 0:
            self._t_ns += steps * self._dt_ns
            self._last_u[:] = last_u
            self._have_u = True

    # --- the asynchronous path ----------------------------------------------------------------
    @property
    def t(self) -> float:
        """The time of the current estimate, s."""
        return self._t_ns / NS_PER_S

    @property
    def t_ns(self) -> int:
        """The time of the current estimate, ns: the estimator's clock exactly (:func:`to_ns`)."""
        return self._t_ns

    @property
    def filter(self) -> UKF | EKF:
        """The filter the estimator drives (for code that follows it step by step, such as
        :class:`~qukf.estimators.fixed_lag.FixedLagSmoother`): read it, do not step it."""
        return self._filter

    @property
    def held_input(self) -> Array:
        """The input ``u = [F_b, M_b]`` (6,) held over the current interval (the last good one):
        the estimator's buffer, read it without modifying it."""
        return self._last_u

    @property
    def reset_counts(self) -> NDArray[np.int64]:
        """Resets per sensor (G,) so far (the estimator's buffer; ``health["resets"]`` by name)."""
        return self._resets

    def predict_to(self, t: float, u: ArrayLike) -> None:
        """Advance the state to the time ``t`` (s) under ``u = [F_b, M_b]`` (6,) held over the
        interval, the model discretised over it (any length). ``t`` equal to the current time
        does nothing but keep ``u`` as the input held from now on; an earlier ``t`` raises."""
        ua = vector_view(u, NU, "u")
        t_ns = to_ns(t)
        dt_ns = t_ns - self._t_ns
        if dt_ns < 0:
            raise FilterInputError(f"t: {t} s is before the estimate's time {self.t} s (predict_to goes forward)")
        if dt_ns == 0:
            if np.all(np.isfinite(ua)):
                self._last_u[:] = ua
                self._have_u = True
            return
        self._predict_over(dt_ns, ua)

    def update(self, sensor: str | Sequence[str], y: ArrayLike, t: float | None = None) -> None:
        """Fuse one sensor's sample ``y`` taken at ``t`` (s; default: now).

        ``sensor``: a sensor's name, or a sequence of names, with ``y`` their measurements
        concatenated in that order. If ``t`` is ahead of the estimate, the state is first
        predicted to ``t`` with the last input held; a ``t`` behind it is a late sample:
        counted in ``health["late"]`` and dropped (refused when strict). The checks, gates,
        resets and counts are those of :meth:`update_all`.
        """
        names = (sensor,) if isinstance(sensor, str) else tuple(sensor)
        s = self._sensors
        present = np.zeros(len(s.units), dtype=np.bool_)
        sizes = []
        for n in names:
            if n not in s.names:
                raise FilterInputError(f"sensor: no sensor {n!r} in this estimator's set {list(s.names)}")
            if present[s.index(n)]:
                raise FilterInputError(f"sensor: {n!r} is named twice")
            present[s.index(n)] = True
            sizes.append(s.y_slices[n].stop - s.y_slices[n].start)
        ya = vector_view(y, sum(sizes), "y")
        if t is not None:
            t_ns = to_ns(t)
            if t_ns < self._t_ns:
                if self._strict:
                    raise FilterInputError(f"t: a sample at {t} s is older than the estimate ({self.t} s)")
                self._late += 1
                return
            if t_ns > self._t_ns:
                if not self._have_u:
                    raise FilterInputError(f"t: {t} s is ahead of the estimate and no input has been given yet "
                                           "(call predict_to(t, u) first)")
                self._predict_over(t_ns - self._t_ns, self._last_u)
        buf = self._y_buffer
        buf[:] = np.nan
        o = 0
        for n, size in zip(names, sizes, strict=True):
            buf[s.y_slices[n]] = ya[o : o + size]
            o += size
        self.update_all(buf, present)

    def run(self, sensors: str | Sequence[str], ys: ArrayLike, dt: float, u: ArrayLike) -> None:
        """Fuse ``L`` samples of ``sensors``, one every ``dt`` s after the current time, under the
        input ``u`` (6,) held over all of them: for each row ``l`` of ``ys`` (L, ny of those
        sensors, concatenated in the order named), the prediction over ``dt`` and the update
        with that row. The clock ends ``L dt`` later.

        What a fast sensor needs (the IMU, at 1 kHz beside a 100 Hz pose): one compiled call
        for all ``L`` samples (:meth:`~qukf.filters.base.ManifoldFilter.step_many`), on a
        measurement model of just these sensors (built on the first call), so that an update
        evaluates only them. It is the filter arithmetic of ``predict_to(t + dt, u)`` then
        ``update(sensors, ys[l])`` for each row, with the residual of these sensors alone
        instead of the whole set's with the others absent: the same numbers to rounding. The
        gates and counts are those of :meth:`update_all`, except for the sensors "missing": the
        other sensors are not counted missing from these updates, nor these sensors from the
        others' from now on (each samples at its own rate); the resets are looked at after the last
        row (a sensor measuring no state directly is never reset); a non-finite number in ``u``
        or a row is handled as there, that row by the two calls.
        """
        names = (sensors,) if isinstance(sensors, str) else tuple(sensors)
        k, sub, _ = self._subset(names)
        ua = vector_view(u, NU, "u")
        Y = np.asarray(ys, dtype=np.float64)
        if Y.ndim != 2 or Y.shape[1] != sub.ny:
            raise FilterInputError(f"ys must have shape (L, {sub.ny}) for the sensors {list(names)}, got {Y.shape}")
        dt_ns = to_ns(dt)
        if dt_ns <= 0:
            raise FilterInputError(f"dt must be > 0 s, got {dt!r}")
        if sub.names != names:  # the subset keeps the set's order: reorder the columns to it
            Y = np.concatenate([Y[:, self._columns(names, sub, n)] for n in sub.names], axis=1)
        self._set_dt(dt_ns)
        f = self._filter
        row = 0
        L = Y.shape[0]
        while row < L:
            done = f.step_many(ua, Y[row:], None, k)
            if done:
                self._t_ns += done * dt_ns
                self._last_u[:] = ua
                self._have_u = True
                row += done
                self._after_update(Y[row - 1], None, None, k)
            if row < L:  # a sample the compiled path leaves out: the two calls, as predict_to + update
                self._predict_over(dt_ns, ua)
                self._update_subset(k, sub, Y[row])
                row += 1

    def _columns(self, names: tuple[str, ...], sub: SensorSet, name: str) -> slice:
        """The columns of sensor ``name`` in a row of ``ys`` given in the order ``names``."""
        o = 0
        for n in names:
            size = sub.y_slices[n].stop - sub.y_slices[n].start
            if n == name:
                return slice(o, o + size)
            o += size
        raise KeyError(name)

    def _subset(self, names: tuple[str, ...]) -> tuple[int, SensorSet, NDArray[np.int64]]:
        """The filter's measurement model of the sensors ``names`` (made on first use, with the
        set's noise and gates): ``(its index, its sensor set, the set's index of each sensor)``."""
        key = tuple(sorted(names))
        hit = self._subsets.get(key)
        if hit is not None:
            return hit
        s = self._sensors
        for n in names:
            if n not in s.names:
                raise FilterInputError(f"sensors: no sensor {n!r} in this estimator's set {list(s.names)}")
        if len(set(names)) != len(names):
            raise FilterInputError(f"sensors: a sensor is named twice in {list(names)}")
        ordered = [n for n in s.names if n in names]
        sub = s.subset(ordered)
        k = self._filter.add_measurement(sub.R, sub.nqy, sub.groups, sub.gates, sensors=sub.record)
        entry = (k, sub, np.array([s.index(n) for n in sub.names], dtype=np.int64))
        self._subsets[key] = entry
        self._own_rate[entry[2]] = True
        return entry

    def _update_subset(self, k: int, sub: SensorSet, y: Array) -> None:
        """Update with measurement model ``k`` (the sensors ``sub``) and the sample ``y``, at the
        current time, non-finite numbers handled as :meth:`update_all` does."""
        f = self._filter
        try:
            f.update(y, None, k, u=self._last_u)
            used = None
        except NonFiniteInputError:
            finite = np.array([bool(np.all(np.isfinite(y[sub.y_slices[n]]))) for n in sub.names])
            if self._strict:
                names = [n for n, ok in zip(sub.names, finite, strict=True) if not ok]
                raise FilterInputError(f"y must be finite in its present sensors; not finite: {names}") from None
            self._skipped += 1
            used = finite
            f.update(y, used, k, u=self._last_u)
        self._after_update(y, None, used, k)

    # --- bookkeeping ----------------------------------------------------------------------------
    def _mask(self, present: ArrayLike | None, name: str = "present") -> NDArray[np.bool_]:
        """The sensors present, (G,) bool in the set's order (``None``: all of them)."""
        G = len(self._sensors.units)
        if present is None:
            return self._all
        m = np.asarray(present)
        if m.shape != (G,) or not (m.dtype == np.bool_ or np.all((m == 0) | (m == 1))):
            raise FilterInputError(f"{name} must be {G} booleans, one per sensor {list(self._sensors.names)}, "
                                   f"got {present!r}")
        return m.astype(np.bool_)

    def _finite_sensors(self, y: Array) -> NDArray[np.bool_]:
        """Which sensors' numbers of ``y`` are all finite, (G,) bool."""
        return np.array([bool(np.all(np.isfinite(y[self._sensors.y_slices[n]]))) for n in self._sensors.names])

    def _after_update(self, y: Array, requested: NDArray[np.bool_] | None, used: NDArray[np.bool_] | None,
                      measurement: int = 0) -> None:
        """The bookkeeping of an update with ``y``: the sensors missing (not ``requested``), the
        position streak and the resets of persistently rejected sensors (``used``: the sensors
        the filter was given). ``measurement``: the filter's measurement model of the update
        (0: the whole set; else one of :meth:`run`'s, whose ``y`` holds just its sensors)."""
        if requested is not None:
            self._missing += ~requested & ~self._own_rate
        if not self._reset_after:
            return
        if measurement:
            self._reset_subset(y, measurement)
            return
        streaks = self._filter.consecutive_rejections.tolist()
        if self._position >= 0:
            self._track_position_streak(used, streaks[self._position])
        if max(streaks) >= self._reset_after:
            self._reset_persistent(y)

    def _reset_subset(self, y: Array, measurement: int) -> None:
        """:meth:`_reset_persistent` for a measurement model of :meth:`run` (no drift estimate)."""
        m = self._filter.measurement(measurement)
        if int(m.consecutive_rejections.max()) < self._reset_after:
            return
        sub = next(s for k, s, _ in self._subsets.values() if k == measurement)
        for g in np.flatnonzero(m.consecutive_rejections >= self._reset_after):
            name = sub.names[g]
            if sub.unit(name).measures is not None:
                self.reset(name, y[sub.y_slices[name]])
                self._resets[self._sensors.index(name)] += 1
            m.consecutive_rejections[g] = 0

    def _drop_non_finite(self, y: Array, present: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """The update of a sample with non-finite numbers in present sensors: raise when
        strict, else update with those sensors left out (counted in ``skipped``); returns the
        sensors used."""
        bad = present & ~self._finite_sensors(y)
        if self._strict:
            names = [n for n, b in zip(self._sensors.names, bad, strict=True) if b]
            raise FilterInputError(f"y must be finite in its present sensors; not finite: {names}")
        self._skipped += 1
        used = present & ~bad
        self._filter.update(y, used, u=self._last_u)
        return used

    def _track_position_streak(self, present: NDArray[np.bool_] | None, streak: int) -> None:
        """Keep the innovations of the position sensor's current streak of rejections
        (``streak``: its consecutive rejections after this update; 0 when it was accepted)."""
        if present is not None and not present[self._position]:
            return
        if streak == 0:
            if self._streak:
                self._streak.clear()
        else:
            nu = self._filter.innovation
            if nu is not None:
                self._streak.append((self._t_ns, nu[self._sensors.residual_slices["position"]]))

    def _reset_persistent(self, y: Array) -> None:
        """Reset every sensor rejected ``reset_after`` times in a row to its measurement in ``y``."""
        f = self._filter
        for g in np.flatnonzero(f.consecutive_rejections >= self._reset_after):
            if self._sensors.units[g].measures is None:  # nothing to reset: counted only
                f.consecutive_rejections[g] = 0
                continue
            drift = None
            if g == self._position:
                t = np.array([k for k, _ in self._streak], dtype=np.float64) / NS_PER_S
                nus = np.array([nu for _, nu in self._streak]).reshape(-1, 3)
                drift = innovation_drift(t, nus, np.diag(f.R)[self._sensors.residual_slices["position"]])
                self._streak.clear()
            self.reset(self._sensors.names[g], y[self._sensors.y_slices[self._sensors.names[g]]], drift)
            f.consecutive_rejections[g] = 0
            self._resets[g] += 1

    def reset(self, sensor: str, value: ArrayLike, velocity_drift: ArrayLike | None = None) -> None:
        """Reset the state the sensor measures directly to its measurement ``value``.

        The sensor's block (attitude ``q_wb``, position ``r_w``, rate ``omega_b``) is set to
        ``value`` (a quaternion normalised); its rows and columns of ``P`` become the sensor's
        ``R`` block, with zero cross terms. The *physical* wrench is kept: in the paper model,
        ``Upsilon = tau_h - delta [v, omega]`` follows a reset rate.

        ``velocity_drift`` (3,) m/s, for a position reset: the drift of the rejected
        innovations (:func:`innovation_drift`); its square is added to the velocity's
        variances, so that a velocity that had gone wrong (after a long dropout, say) is
        relearned from the next positions instead of having every one of them rejected. ``P``
        stays positive definite: block diagonal in a principal submatrix of ``P`` and ``R``'s
        block, plus a diagonal >= 0.
        """
        unit = self._sensors.unit(sensor)
        if unit.measures is None:
            raise FilterInputError(f"sensor: {sensor!r} measures no state block directly, nothing to reset")
        f = self._filter
        x, P = f.live_state()
        rec = f.params
        phys = self._model.physical_state(x, rec)
        v = np.asarray(value, dtype=np.float64)
        phys[PHYSICAL.slice(unit.measures)] = v / np.linalg.norm(v) if unit.nqy else v
        x_new = x.copy()
        x_new[: PHYSICAL.nx] = self._model.from_physical(phys, rec)[: PHYSICAL.nx]
        layout = self._model.layout
        e, r = layout.error_slice(unit.measures), self._sensors.residual_slices[sensor]
        P_new = P.copy()
        P_new[e, :] = 0.0
        P_new[:, e] = 0.0
        P_new[e, e] = f.R[r, r]
        if velocity_drift is not None:
            ev = layout.error_slice("v_w")
            P_new[ev, ev] += np.diag(np.asarray(velocity_drift, dtype=np.float64) ** 2)
        f.x, f.P = x_new, P_new

    # --- what it knows --------------------------------------------------------------------------
    @property
    def health(self) -> dict[str, Any]:
        """Counters since the start, JSON-ready.

        ``rejected``, ``resets``, ``missing``, ``consecutive_rejections``: per sensor, the
        updates in which it failed its gate, was reset to its measurement, was absent (a
        dropout; ``update_all(None)`` counts for every sensor; a sensor fused at its own rate by
        :meth:`run` is not counted absent from the others' updates), and its rejections in a row
        now; ``repairs``: covariances repaired after a failed Cholesky; ``skipped``: samples
        (``u`` or ``y``) with non-finite numbers, skipped in whole or in part; ``late``:
        samples older than the estimate, dropped. A sensor fused by :meth:`run` as well counts
        its rejections there too (its consecutive ones: the larger of the two).
        """
        f = self._filter
        rejected = f.rejected.copy()
        consecutive = f.consecutive_rejections.copy()
        for k, _, index in self._subsets.values():
            m = f.measurement(k)
            rejected[index] += m.rejected
            consecutive[index] = np.maximum(consecutive[index], m.consecutive_rejections)

        def per_sensor(a: NDArray[np.int64]) -> dict[str, int]:
            return {n: int(v) for n, v in zip(self._sensors.names, a, strict=True)}

        return {"rejected": per_sensor(rejected), "resets": per_sensor(self._resets),
                "missing": per_sensor(self._missing),
                "consecutive_rejections": per_sensor(consecutive),
                "repairs": int(f.repairs), "skipped": self._skipped + int(f.skipped), "late": self._late}

    @property
    def name(self) -> str:
        """The estimator's name, e.g. ``"qukf-coupled"``."""
        return self._name

    @property
    def kind(self) -> FilterKind:
        """The filter: ``"qukf"`` or ``"ekf"``."""
        return self._kind

    @property
    def model(self) -> RigidBodyModel:
        """The estimation model."""
        return self._model

    @property
    def mode(self) -> str:
        """The model's name (``"paper"``, ``"coupled"``, ...)."""
        return self._model.name

    @property
    def sensors(self) -> SensorSet:
        """The sensor set (its order is that of ``y`` and of ``present``)."""
        return self._sensors

    @property
    def params(self) -> np.ndarray:
        """The model's parameter record of the current step (a copy)."""
        return self._filter.params.copy()

    @property
    def q_density(self) -> Array:
        """The continuous process-noise density (n,) of the error state, per second (``Q_k = Q dt``)."""
        return self._q_density.copy()

    @property
    def compiled(self) -> bool:
        """True when the filter steps run compiled."""
        return self._filter.compiled

    @property
    def x(self) -> Array:
        """The filter's state (nx,) in the model's layout (a copy)."""
        return self._filter.live_state()[0].copy()

    @property
    def P(self) -> Array:
        """The error-state covariance (n, n) (a copy)."""
        return self._filter.live_state()[1].copy()

    def _phys(self) -> Array:
        self._model.physical(self._filter.live_state()[0], self._p_arg, self._physical)
        return self._physical

    @property
    def q_wb(self) -> Array:
        """Attitude, unit quaternion ``[w, x, y, z]`` rotating body into world (4,)."""
        return self._phys()[PHYSICAL.slice("q_wb")].copy()

    @property
    def r_w(self) -> Array:
        """Position of the centre of mass, m, world (3,)."""
        return self._phys()[PHYSICAL.slice("r_w")].copy()

    @property
    def v_w(self) -> Array:
        """Velocity, m/s, world (3,)."""
        return self._phys()[PHYSICAL.slice("v_w")].copy()

    @property
    def omega_b(self) -> Array:
        """Body angular rate, rad/s, body (3,)."""
        return self._phys()[PHYSICAL.slice("omega_b")].copy()

    @property
    def wrench(self) -> Array:
        """Human wrench estimate ``[F_h (N, world), M_h (N m, body)]`` (6,).

        Paper model: ``Upsilon + delta [v, omega]`` (eq. (35)); coupled: the wrench states.
        """
        return self._phys()[WRENCH].copy()

    def estimate_into(self, out: Array) -> None:
        """Write the physical estimate ``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` (19,) into ``out``
        in one compiled call (what the simulation records per step). ``out`` must be a
        contiguous float64 array of 19 numbers (refused otherwise, naming it)."""
        if not (out.dtype == np.float64 and out.flags.c_contiguous and out.shape == (PHYSICAL.nx,)):
            raise FilterInputError(f"out must be a contiguous float64 array of shape ({PHYSICAL.nx},), got "
                                   f"{out.dtype} {out.shape}{'' if out.flags.c_contiguous else ' strided'}")
        self._physical_call(self._filter.live_state()[0], self._p_arg, out)

    @property
    def wrench_cov(self) -> Array:
        """Covariance (6, 6) of :attr:`wrench`, ``W P W^T`` with the linear map ``W``
        (:attr:`wrench_map`), in one compiled call (:func:`~qukf.filters.linalg.congruence_into`;
        for the coupled model, whose ``W`` picks the wrench's states, ``P``'s block exactly)."""
        out = np.empty((6, 6))
        congruence_into(self._wrench_map, self._filter.live_state()[1], self._wrench_work, out)
        return out

    @property
    def wrench_map(self) -> Array:
        """The linear map ``W`` (6, n) from the error state to the wrench (a copy)."""
        return self._wrench_map.copy()

    @property
    def innovation(self) -> Array | None:
        """The last update's innovation ``y ⊖ y_hat`` (my,), or None before the first update."""
        return self._filter.innovation

    @property
    def S(self) -> Array | None:
        """The last update's innovation covariance (my, my), or None before the first update."""
        return self._filter.S

    @property
    def nis(self) -> Array:
        """The last update's NIS per sensor (G,) (NaN for an absent one)."""
        return self._filter.nis
