"""``qukf replay --tune auto``: the estimators' noise fitted to the log, on a contact-free window.

``--tune auto`` is the default of a replay with ``--calibrate`` (the calibration's window is
the fit's); ``--tune off`` keeps the values the run would otherwise use.

What is fitted, per estimator: one scale on each fused sensor's ``R`` (attitude, position,
rate, and the accelerometer and the gyro when the IMU is fused) and one scale on the process
noise of the model's two wrench blocks together (the force's and the torque's random walk,
``F_h`` and ``M_h``; the paper model's observer states ``upsilon_f`` and ``upsilon_m``), which
keeps the ratio of the two that the rule of :mod:`qukf.replay.defaults` gives them. Each
multiplies the value the run would otherwise use (the configuration file's, else the rule's or
the declared default).

The criterion, in two parts that each answer one question of the data:

* **Each sensor's R: its NIS matched to its law.** A consistent filter's normalised innovation
  squared of a sensor of ``d`` residual dimensions follows a chi-square law of ``d`` degrees of
  freedom. The scale on the sensor's ``R`` is chosen so that the *median* of its NIS over the
  window is that law's median. Where ``R`` makes up the innovation covariance ``S`` this is the
  innovation likelihood's own condition for a scale on ``R`` (the NIS's mean equal to ``d``),
  taken on the median instead of the mean: real innovations have heavy tails (a gust, a
  marker swap), and the replay's self-check judges the share of NIS inside its band, which a
  few large values should not decide. It is solved by a secant iteration in log space on each
  scale (the NIS falls with its scale by the share of ``R`` in ``S``, measured from one
  iteration to the next), to a 2 % match (:data:`MATCH_RTOL`) or :data:`MATCH_MAX_ITER` runs.
* **The wrench's random walk: the innovation likelihood.** The NIS cannot tell a wrench that
  wanders from noisy sensors; the likelihood of the innovations (the prediction-error
  decomposition of a Kalman filter's likelihood) can, by time: the random walk's share of
  ``S`` grows with the time since the last correction, and the innovations' correlation from
  step to step is its signature, where white sensor noise has none. Over the window's
  updates, minus the log-likelihood of each update's innovation ``nu`` (the stacked residuals
  of the sensors it fused) under its predicted covariance ``S``::

      NLL = 1/2 sum_k [ log det S_k + nu_k^T S_k^-1 nu_k ]        (constant terms dropped)

  is minimised over the wrench's log-scale by bounded Brent search (to a factor
  :data:`WRENCH_XTOL`, at most :data:`WRENCH_MAX_EVALUATIONS` runs), with the sensors' scales
  matched first at the rule's wrench noise and matched again at the chosen one.

The window must be contact-free (the calibration window, where the external wrench is zero
after the calibration): a push there is read as process noise. During the fit every gate is
open (``gate_probability`` 1, no resets), so that every innovation counts, and the first
:data:`FIT_SETTLE_S` of the window are left out (the filter starts there from the
measurements, its velocity unknown). Every scale stays within ``[1/SCALE_LIMIT, SCALE_LIMIT]``.

The fit is judged on the rest of the flight by the replay's self-check (``consistency``) and by
the independent check of the force band (:mod:`qukf.replay.reference`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qukf._chi2 import chi2_quantile
from qukf.estimators import make_estimator, parse_name
from qukf.logs import FlightLog, LogError
from qukf.models import MODELS
from qukf.models.params import EstimatorConfig, ModelNoise, ModelParams, SensorNoise
from qukf.names import TUNE_MODES
from qukf.replay.calibration import Calibration, read_json
from qukf.replay.defaults import NOISE_FLOORS
from qukf.replay.fused import POSE_SENSORS, estimator_sensors
from qukf.replay.stream import EventStep, LogInput, ReplayStream, build_stream
from qukf.sensors import UNITS

Array = NDArray[np.float64]

# The wrench's process-noise blocks of each model (force, torque).
WRENCH_BLOCKS = {"coupled": ("F_h", "M_h"), "paper": ("upsilon_f", "upsilon_m")}
# Left out of the likelihood at the window's start: the filter starts from the measurements,
# its velocity unknown (s).
FIT_SETTLE_S = 1.0
# The fewest updates the likelihood may be taken on.
FIT_MIN_UPDATES = 100
# Every scale stays within [1 / SCALE_LIMIT, SCALE_LIMIT] of the value the run would use.
SCALE_LIMIT = 1e3
# The sensors' NIS matched to their law's median within this relative error, in at most this
# many runs of the filter; one step of the secant moves a scale by at most MATCH_MAX_STEP (a
# factor, in log space).
MATCH_RTOL = 0.02
MATCH_MAX_ITER = 8
MATCH_MAX_STEP = math.log(100.0)
# A sensor whose NIS falls by less than this per unit of its log-scale (about the share of its R
# in its innovation covariance S) is not matched: its innovations are the prediction's error, and
# a larger R would only hide them from the filter. It is held at its starting value. (Measured on
# the X8's nominal flight with the paper model: the attitude's R at 1000 times left its NIS median
# 4.8 times its law's, and the hover force's RMS along x went from 0.15 to 0.40 N.)
MATCH_MIN_SLOPE = 0.1
# A scale that moved by less than this (in log space) between two runs gives no slope.
MATCH_MIN_MOVE = 1e-12
# The wrench's scale: searched within [1 / WRENCH_SEARCH, WRENCH_SEARCH] of the rule's value and
# found to within the factor WRENCH_XTOL, in at most WRENCH_MAX_EVALUATIONS runs of the filter.
WRENCH_SEARCH = 100.0
WRENCH_XTOL = 1.25
WRENCH_MAX_EVALUATIONS = 12
# The matching runs after the wrench's search, at its scale.
REMATCH_MAX_ITER = 3


@dataclass(frozen=True)
class Tuned:
    """One value a replay's estimator used: ``value`` (k,), ``unit``, ``source`` (``"default"``:
    the model's or the sensor's declared value; ``"config"``: the configuration file's;
    ``"vehicle"``, ``"log"``: the rule of :mod:`qukf.replay.defaults`; ``"fitted"``:
    :func:`tune`'s)."""

    value: tuple[float, ...]
    unit: str
    source: str

    def to_json(self) -> dict[str, Any]:
        return {"value": list(self.value), "unit": self.unit, "source": self.source}


@dataclass(frozen=True)
class Tuning:
    """An estimator's tuning: ``config`` (what it runs with), ``values`` (name -> :class:`Tuned`:
    ``<block>.q``, ``sensors.<name>.variance`` and ``<block>.sigma0``), and with a fit, ``fit``:
    its window, the scales, the evaluations and the negative log-likelihood per update before
    and after."""

    config: EstimatorConfig
    values: dict[str, Tuned]
    fit: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: v.to_json() for k, v in self.values.items()}
        if self.fit is not None:
            out["fit"] = self.fit
        return out


def _names(estimator: str) -> tuple[str, tuple[str, str]]:
    _, model = parse_name(estimator)
    key = MODELS[model].config_key
    return key, WRENCH_BLOCKS[key]


def _block_values(estimator: str, config: EstimatorConfig, kind: str, src: Mapping[str, str]) -> dict[str, Tuned]:
    """The two wrench blocks' ``kind`` (``"q"``, unit^2/s, or ``"sigma0"``, unit) under ``config``."""
    _, model = parse_name(estimator)
    key, blocks = _names(estimator)
    layout = MODELS[model].layout
    given_all = config.noise(key).q if kind == "q" else config.noise(key).sigma0
    out: dict[str, Tuned] = {}
    for b in blocks:
        blk = layout.block(b)
        given = given_all.get(b)
        declared = blk.q if kind == "q" else blk.sigma0
        out[f"{b}.{kind}"] = Tuned(tuple(given) if given is not None else tuple(declared),
                                   f"({blk.unit})^2/s" if kind == "q" else blk.unit,
                                   src.get(f"{b}.{kind}", "config") if given is not None else "default")
    return out


def base_values(estimator: str, config: EstimatorConfig, sensors: Sequence[str] = POSE_SENSORS,
                sources: Mapping[str, str] | None = None) -> dict[str, Tuned]:
    """The values the estimator runs with under ``config`` that :func:`tune` may scale, with
    where each comes from: the two wrench blocks' process-noise densities (``<block>.q``,
    unit^2/s) and the variance of each sensor of ``sensors`` it fuses
    (``sensors.<name>.variance``, unit^2). A value ``config`` holds is ``"config"`` unless
    ``sources`` names another source for it (the rule of
    :func:`qukf.replay.defaults.flight_config`)."""
    src = dict(sources or {})
    out = _block_values(estimator, config, "q", src)
    for s in estimator_sensors(estimator, sensors):
        unit = UNITS[s]
        given_var = config.sensors[s].variance if s in config.sensors else None
        name = f"sensors.{s}.variance"
        out[name] = Tuned(tuple(given_var) if given_var is not None else tuple(unit.variance), f"({unit.unit})^2",
                          src.get(name, "config") if given_var is not None else "default")
    return out


def spread_values(estimator: str, config: EstimatorConfig,
                  sources: Mapping[str, str] | None = None) -> dict[str, Tuned]:
    """The two wrench blocks' initial spreads (``<block>.sigma0``, their unit) under ``config``,
    with their source as :func:`base_values` gives it (not fitted)."""
    return _block_values(estimator, config, "sigma0", dict(sources or {}))


def _with_model_noise(config: EstimatorConfig, key: str, noise: ModelNoise) -> EstimatorConfig:
    """``config`` with ``noise`` as the model table ``key``'s (``"paper"`` or ``"coupled"``)."""
    if key == "paper":
        return dataclasses.replace(config, paper=noise)
    return dataclasses.replace(config, coupled=noise)


def scaled_config(estimator: str, config: EstimatorConfig, base: dict[str, Tuned], scales: Sequence[float],
                  open_gates: bool = False) -> EstimatorConfig:
    """``config`` with the values of ``base`` times ``scales`` (one per value of ``base``, in its
    order): the force block's q, the torque block's, then each fused sensor's R; with
    ``open_gates``, every gate open and no resets (the fit's)."""
    key, blocks = _names(estimator)
    noise = config.noise(key)
    q = dict(noise.q)
    for b, s in zip(blocks, scales[:2], strict=True):
        q[b] = tuple(s * v for v in base[f"{b}.q"].value)
    sensors = dict(config.sensors)
    fused = [k.split(".")[1] for k in base if k.startswith("sensors.")]
    for name, s in zip(fused, scales[2:], strict=True):
        old = sensors.get(name, SensorNoise())
        sensors[name] = SensorNoise(tuple(s * v for v in base[f"sensors.{name}.variance"].value),
                                    1.0 if open_gates else old.gate_probability)
    cfg = _with_model_noise(dataclasses.replace(config, sensors=sensors), key, ModelNoise(q, dict(noise.sigma0)))
    if open_gates:
        cfg = dataclasses.replace(cfg, faults=dataclasses.replace(cfg.faults, reset_after=0))
    return cfg


def cut_log(log: FlightLog, t0: float, t1: float = math.inf) -> FlightLog:
    """``log`` with only its samples in ``[t0, t1]`` (s), every stream cut alike."""
    streams = {}
    for name, s in log.streams.items():
        keep = (s.t >= t0) & (s.t <= t1)
        streams[name] = dataclasses.replace(s, t=s.t[keep], values=s.values[keep], fresh=s.fresh[keep])
    return dataclasses.replace(log, streams=streams)


def _window_stream(log: FlightLog, u_in: LogInput, calibration: Calibration | None,
                   window: tuple[float, float], sensors: Sequence[str] = POSE_SENSORS) -> ReplayStream:
    """The replay's events over ``window`` only, started there from the measurements."""
    cut = cut_log(log, *window)
    k = max(int(np.searchsorted(u_in.t, window[0], side="right")) - 1, 0)  # the input held at the start
    j = int(np.searchsorted(u_in.t, window[1], side="right"))
    u_cut = dataclasses.replace(u_in, t=np.maximum(u_in.t[k:j], window[0]), u=u_in.u[k:j])
    return build_stream(cut, u_cut, calibration, sensors)


@dataclass(frozen=True)
class WindowRun:
    """One run of an estimator over the fit's window: ``nll`` (the module docstring's negative
    log-likelihood over its ``updates`` updates from the settle time on; infinity when a
    covariance was not positive definite) and ``nis`` (sensor -> the NIS of its updates, (K,))."""

    nll: float
    updates: int
    nis: dict[str, Array]

    def median_mismatch(self, dof: Mapping[str, int]) -> dict[str, float]:
        """Per sensor, ``log(median NIS / chi-square median)``: how far its NIS lies above (>0)
        or below its law; 0 for a sensor with no update in the window."""
        out = {}
        for name, d in dof.items():
            v = self.nis[name]
            v = v[np.isfinite(v) & (v > 0)]
            out[name] = math.log(float(np.median(v)) / chi2_quantile(0.5, d)) if v.size else 0.0
        return out


def window_run(estimator: str, stream: ReplayStream, params: ModelParams, config: EstimatorConfig,
               t_from: float, likelihood: bool = True) -> WindowRun:
    """``estimator`` run over ``stream`` under ``config``: its sensors' NIS at the updates at
    ``t >= t_from`` (s), and with ``likelihood`` its likelihood there (else ``nll`` is 0)."""
    own = estimator_sensors(estimator, stream.sensors)
    est = make_estimator(estimator, params, config, stream.x0, sensors=own, t0=stream.t0)
    s = est.sensors
    rows = {name: np.arange(s.residual_slices[name].start, s.residual_slices[name].stop) for name in s.names}
    group = {name: g for g, name in enumerate(s.names)}
    nis: dict[str, list[float]] = {name: [] for name in s.names}
    total = [0.0, 0]  # the sum, the updates in it

    def add(names: tuple[str, ...]) -> None:
        nu, S = est.innovation, est.S
        if not names or est.t < t_from or nu is None or S is None or not math.isfinite(total[0]):
            return
        per_group = est.nis
        for m in names:
            nis[m].append(float(per_group[group[m]]))
        total[1] += 1
        if not likelihood:
            return
        idx = np.concatenate([rows[m] for m in names])
        Sp = S[np.ix_(idx, idx)]
        sign, logdet = np.linalg.slogdet(Sp)
        if sign <= 0 or not math.isfinite(logdet):
            total[0] = math.inf
            return
        nup = nu[idx]
        total[0] += 0.5 * (logdet + float(nup @ np.linalg.solve(Sp, nup)))

    step = EventStep(est, stream.u0, add, sensors=own)
    step.start(stream.t0)
    for ev in stream.events:
        step.take(ev)
    return WindowRun(float(total[0]), int(total[1]), {k: np.asarray(v) for k, v in nis.items()})


def _floor_scale(sensor: str, variance: Sequence[float]) -> float | None:
    """The scale that brings the smallest component of ``sensor``'s ``variance`` to the
    defaults' floor (:data:`qukf.replay.defaults.NOISE_FLOORS`, squared); None without a floor
    or a positive variance."""
    floor = NOISE_FLOORS.get(sensor, 0.0) ** 2
    least = min(variance)
    return floor / least if floor > 0.0 and least > 0.0 else None


def lowest_scale(sensor: str, variance: Sequence[float]) -> float:
    """The smallest scale the fit may put on ``sensor``'s ``variance`` (its unit squared): the
    one that brings its smallest component to the floor (:func:`_floor_scale`), never above 1
    (a value already below the floor, from a configuration file, is not raised) nor below
    ``1 / SCALE_LIMIT``. A logged signal smoother than the floor is most often a flight
    stack's filtered one: trusting it more than the floor would trust it more than the model
    predicts (on the X8's mocap the match would go on to a 30 µm position)."""
    s = _floor_scale(sensor, variance)
    return 1.0 / SCALE_LIMIT if s is None else min(1.0, max(1.0 / SCALE_LIMIT, s))


def _floor_bound(sensor: str, variance: Sequence[float]) -> bool:
    """Whether :func:`lowest_scale` of ``sensor``'s ``variance`` is the floor's own scale
    (:func:`_floor_scale`, within the search's limit and not above 1)."""
    s = _floor_scale(sensor, variance)
    return s is not None and 1.0 / SCALE_LIMIT <= s <= 1.0


class _Fit:
    """The fit's runs of one estimator over its window, counted (and shown on ``bar``)."""

    def __init__(self, estimator: str, stream: ReplayStream, params: ModelParams, config: EstimatorConfig,
                 base: dict[str, Tuned], bar: Any) -> None:
        self.estimator, self.stream, self.params, self.config, self.base = estimator, stream, params, config, base
        self.t_from = stream.t0 + FIT_SETTLE_S
        self.sensors = [k.split(".")[1] for k in base if k.startswith("sensors.")]
        self.dof = {name: UNITS[name].m for name in self.sensors}
        self.low_r = np.log([lowest_scale(name, base[f"sensors.{name}.variance"].value) for name in self.sensors])
        self.high_r = np.full(len(self.sensors), math.log(SCALE_LIMIT))
        self.held = np.zeros(len(self.sensors), dtype=np.bool_)  # not matched (MATCH_MIN_SLOPE)
        self.bar = bar
        self.runs = 0

    def run(self, log_wrench: float, log_r: Array, likelihood: bool) -> WindowRun:
        """The window under the wrench's log-scale and the sensors' log-scales ``log_r``."""
        self.runs += 1
        self.bar.update()
        scales = [math.exp(log_wrench)] * 2 + np.exp(log_r).tolist()
        return window_run(self.estimator, self.stream, self.params,
                          scaled_config(self.estimator, self.config, self.base, scales, open_gates=True), self.t_from,
                          likelihood)

    def mismatch(self, x: Array, r: WindowRun) -> tuple[Array, float, float]:
        """Per sensor, its NIS median's log-ratio to its law's under the log-scales ``x`` (the run
        ``r``); the sum of their squares (which run matches best); and the largest size of those
        neither held nor at a bound in the direction they push (0 when there is nothing left to
        do)."""
        mis = np.array(list(r.median_mismatch(self.dof).values()))
        pinned = ((x <= self.low_r) & (mis < 0.0)) | ((x >= self.high_r) & (mis > 0.0))  # at a bound, pushed out
        pinned |= self.held
        free = np.abs(mis[~pinned])
        return mis, float(np.sum(mis**2)), float(free.max()) if free.size else 0.0

    def match(self, log_wrench: float, log_r: Array, max_iter: int, likelihood: bool = False,
              first: WindowRun | None = None) -> tuple[Array, WindowRun]:
        """The sensors' log-scales whose NIS medians match their law (the module docstring),
        from ``log_r``, at the wrench's log-scale, with their run (its likelihood taken with
        ``likelihood``). Should the iteration not converge, or converge (at a bound) to a worse
        match than it began with, the best-matched of the runs made (the least sum of squared
        log-ratios). ``first``: the run at ``log_r``, when already made."""
        x = log_r.copy()
        r = first if first is not None else self.run(log_wrench, x, likelihood)
        mis, worst, to_do = self.mismatch(x, r)
        start = best = (worst, x.copy(), r)
        prev: tuple[Array, Array] | None = None
        for _ in range(max_iter - 1):
            if to_do <= math.log1p(MATCH_RTOL):
                break
            slope = np.ones_like(x)
            if prev is not None:  # the NIS's fall per log-scale, measured: the share of R in S
                dx, dm = x - prev[0], mis - prev[1]
                moved = np.abs(dx) > MATCH_MIN_MOVE
                slope[moved] = np.minimum(-dm[moved] / dx[moved], 1.0)
                self.held |= moved & (slope < MATCH_MIN_SLOPE)
            prev = (x.copy(), mis)
            step = np.where(self.held, 0.0, np.clip(mis / np.maximum(slope, MATCH_MIN_SLOPE), -MATCH_MAX_STEP,
                                                    MATCH_MAX_STEP))
            x = np.where(self.held, log_r, np.clip(x + step, self.low_r, self.high_r))
            r = self.run(log_wrench, x, likelihood)
            mis, worst, to_do = self.mismatch(x, r)
            if worst < best[0]:
                best = (worst, x.copy(), r)
        if to_do <= math.log1p(MATCH_RTOL) and worst <= start[0]:
            return x, r  # matched (or held at the bounds), and no worse than where it began
        return best[1], best[2]


def tune(estimator: str, mode: str, log: FlightLog, u_in: LogInput, calibration: Calibration | None,
         params: ModelParams, config: EstimatorConfig, window: tuple[float, float] | None,
         progress: bool = False, sensors: Sequence[str] = POSE_SENSORS,
         sources: Mapping[str, str] | None = None, required: bool = True) -> Tuning:
    """The tuning ``estimator`` runs with: ``mode`` ``"off"``: ``config`` as it is; ``"auto"``:
    the sensors' scales of the module docstring fitted on ``window``, ``"full"`` the wrench's
    too (:class:`LogError` without a window, or when it holds too few updates; unless not
    ``required``, the default's case: then ``config`` as it is, the fit ``skipped`` with the
    reason). ``sensors``: the replay's fused sensors; ``sources``: where the values ``config``
    holds come from, where not from a configuration file
    (:func:`qukf.replay.defaults.flight_config`)."""
    base = base_values(estimator, config, sensors, sources)
    spreads = spread_values(estimator, config, sources)
    if mode == "off":
        return Tuning(config, {**base, **spreads})
    if mode not in TUNE_MODES:
        raise LogError(f"--tune: expected one of {', '.join(TUNE_MODES)}, got {mode!r}")
    if window is None:
        raise LogError(f"--tune {mode}: needs a contact-free window to fit on: give --calibrate T0:T1 or "
                       "--calibrate auto")
    from tqdm import tqdm

    with_wrench = mode == "full"
    total = MATCH_MAX_ITER + (WRENCH_MAX_EVALUATIONS + REMATCH_MAX_ITER if with_wrench else 0)
    bar = tqdm(total=total, desc=f"tune {estimator}", unit="run", disable=not progress, mininterval=0.25)
    fit = _Fit(estimator, _window_stream(log, u_in, calibration, window, sensors), params, config, base, bar)
    n_r = len(fit.sensors)
    first = fit.run(0.0, np.zeros(n_r), True)
    if first.updates < FIT_MIN_UPDATES:
        bar.close()
        why = (f"the window {window[0]:.2f}..{window[1]:.2f} s holds {first.updates} updates after its first "
               f"{FIT_SETTLE_S:g} s, fewer than {FIT_MIN_UPDATES}")
        if not required:
            return Tuning(config, {**base, **spreads}, {"mode": mode, "skipped": why})
        raise LogError(f"--tune {mode}: {why}: give a longer --calibrate")
    # the first run is at scale 1 on each sensor, which lies within its bounds (lowest_scale <= 1)
    log_r, last = fit.match(0.0, np.zeros(n_r), MATCH_MAX_ITER, likelihood=not with_wrench, first=first)
    stages = {"match": fit.runs}
    log_w = 0.0
    if with_wrench:
        from scipy.optimize import minimize_scalar

        limit = math.log(WRENCH_SEARCH)

        def cost(lw: float) -> float:
            r = fit.run(lw, log_r, True)
            return r.nll / r.updates if r.updates else math.inf

        res = minimize_scalar(cost, bounds=(-limit, limit), method="bounded",
                              options={"xatol": math.log(WRENCH_XTOL), "maxiter": WRENCH_MAX_EVALUATIONS})
        log_w = float(res.x)
        stages["wrench"] = fit.runs - stages["match"]
        log_r, last = fit.match(log_w, log_r, REMATCH_MAX_ITER, likelihood=True)
        stages["rematch"] = fit.runs - stages["match"] - stages["wrench"]
    bar.close()
    scales = [math.exp(log_w)] * 2 + np.exp(log_r).tolist()
    cfg = scaled_config(estimator, config, base, scales)
    not_matched = [n for n, h in zip(fit.sensors, fit.held, strict=True) if bool(h)]
    held = {f"sensors.{n}.variance" for n in not_matched}
    fitted = [k for k in base if (with_wrench or k.startswith("sensors.")) and k not in held]
    values = {k: Tuned(tuple(sc * x for x in v.value), v.unit, "fitted") if k in fitted else v
              for (k, v), sc in zip(base.items(), scales, strict=True)}
    values.update(spreads)
    mismatch = last.median_mismatch(fit.dof)
    # Held at the floor: at the lowest scale, that bound the floor's (not the search's limit, nor
    # a configured value already below the floor), the NIS still below its law (it wanted less).
    floored = {n: NOISE_FLOORS[n] for n, x, lo in zip(fit.sensors, log_r, fit.low_r, strict=True)
               if x <= lo and mismatch[n] < 0.0 and f"sensors.{n}.variance" in fitted
               and _floor_bound(n, base[f"sensors.{n}.variance"].value)}
    info = {"mode": mode, "window_s": [float(window[0]), float(window[1])], "settle_s": FIT_SETTLE_S,
            "updates": first.updates, "scales": {k: sc for k, sc in zip(base, scales, strict=True) if k in fitted},
            "evaluations": fit.runs, "evaluations_per_stage": stages,
            "nll_per_update_before": first.nll / first.updates,
            "nll_per_update_after": last.nll / last.updates if last.updates else None,
            "nis_median_over_chi2_median": {k: math.exp(v) for k, v in mismatch.items()},
            "not_matched": not_matched,
            "held_at_floor": {n: {"sigma": sigma, "unit": UNITS[n].unit} for n, sigma in floored.items()},
            "criterion": "each sensor's NIS median matched to its chi-square law's" + (
                "; the wrench's random walk by the innovation likelihood" if with_wrench else "") + "; gates open"}
    return Tuning(cfg, values, info)


# --- a replay's tuning, reused (qukf stream --tuning replay.json) ---------------------------------
def load_replay_tuning(path: str | Path, estimator: str, vehicle: str | None = None) -> dict[str, Tuned]:
    """The values the estimator ``estimator`` ran with in the replay whose ``replay.json`` is
    ``path`` (``estimators.<name>.tuning``: the wrench blocks' ``q`` and ``sigma0``, each fused
    sensor's variance, with units and sources; the fit's record is left out). ``vehicle``: the
    vehicle they are to be used on, refused when the replay's was another. :class:`LogError`,
    naming the file and what is wrong, for a file that is not a replay's, a replay without that
    estimator, or a value that is not finite numbers > 0 of the unit its model expects."""
    p = Path(path)
    data = read_json(p, "the replay's tuning", "a replay.json")
    if not isinstance(data, dict) or not isinstance(data.get("estimators"), dict):
        raise LogError(f"{p}: not a replay.json (no 'estimators' table)")
    if vehicle is not None and data.get("vehicle") not in (None, "", vehicle):
        raise LogError(f"{p}: the replay is of the vehicle {data['vehicle']!r}, not {vehicle!r}")
    entry = data["estimators"].get(estimator)
    if not isinstance(entry, dict):
        raise LogError(f"{p}: the replay has no {estimator} estimator (it ran: "
                       f"{', '.join(map(str, data['estimators'])) or 'none'})")
    table = entry.get("tuning")
    if not isinstance(table, dict):
        raise LogError(f"{p}: the replay's {estimator} has no 'tuning' table")
    key, blocks = _names(estimator)
    expected = {**_block_values(estimator, EstimatorConfig(), "q", {}),
                **_block_values(estimator, EstimatorConfig(), "sigma0", {})}
    out: dict[str, Tuned] = {}
    for name, v in table.items():
        if name == "fit":
            continue
        if name.startswith("sensors.") and name.endswith(".variance") and name.split(".")[1] in UNITS:
            unit = UNITS[name.split(".")[1]]
            want = (f"({unit.unit})^2", len(unit.variance))
        elif name in expected:
            want = (expected[name].unit, len(expected[name].value))
        else:
            raise LogError(f"{p}: estimators.{estimator}.tuning: {name!r} is not a value of the {key} model's "
                           f"tuning (its blocks: {', '.join(blocks)}; or sensors.<name>.variance)")
        value = v.get("value") if isinstance(v, dict) else None
        ok = (isinstance(value, list) and len(value) == want[1]
              and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) and x > 0
                      for x in value))
        if not ok or v.get("unit") != want[0]:
            raise LogError(f"{p}: estimators.{estimator}.tuning.{name}: expected {want[1]} finite numbers > 0 in "
                           f"{want[0]}, got {v!r}")
        assert isinstance(value, list)
        out[name] = Tuned(tuple(float(x) for x in value), want[0], str(v.get("source", "")))
    return out


def with_tuning(config: EstimatorConfig, estimator: str, values: Mapping[str, Tuned]) -> EstimatorConfig:
    """``config`` with each of ``values`` (:func:`load_replay_tuning`) that it does not give
    itself: a configuration file overrides a reused tuning, which overrides the rule of
    :mod:`qukf.replay.defaults`. Gate probabilities stay ``config``'s."""
    key, _ = _names(estimator)
    noise = config.noise(key)
    q, sigma0 = dict(noise.q), dict(noise.sigma0)
    sensors = dict(config.sensors)
    for name, v in values.items():
        head, kind = name.rsplit(".", 1)
        if name.startswith("sensors."):
            old = sensors.get(head.split(".")[1], SensorNoise())
            if old.variance is None:
                sensors[head.split(".")[1]] = SensorNoise(v.value, old.gate_probability)
        else:
            table = q if kind == "q" else sigma0
            table.setdefault(head, v.value)
    return _with_model_noise(dataclasses.replace(config, sensors=sensors), key, ModelNoise(q, sigma0))
