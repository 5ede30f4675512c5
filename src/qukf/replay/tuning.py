"""``qukf replay --tune auto``: the estimators' noise fitted to the log, on a contact-free window.

What is fitted, per estimator: one scale on the process noise of each of the model's two
wrench blocks (the force's and the torque's random walk, ``F_h`` and ``M_h``; the paper model's
observer states ``upsilon_f`` and ``upsilon_m``) and one scale on each fused sensor's ``R``
(attitude, position, rate, and the accelerometer and the gyro when the IMU is fused): five
numbers without the IMU, seven with it, each multiplying the value the run would otherwise
use (the configuration file's, else the model's or the sensor's declared default).

The criterion is the innovation likelihood (the prediction-error decomposition of a Kalman
filter's likelihood): over the window's updates, minus the log-likelihood of each update's
innovation ``nu`` (the stacked residuals of the sensors it fused) under its predicted
covariance ``S``::

    NLL = 1/2 sum_k [ log det S_k + nu_k^T S_k^-1 nu_k ]        (constant terms dropped)

It is the likelihood of the data under the filter's own noise model, so its maximum is where
the filter's predicted spread matches the innovations it meets, sensor by sensor and over time:
``R`` too small makes ``nu^T S^-1 nu`` large, ``R`` too large makes ``log det S`` large. The
wrench's process noise and the sensors' ``R`` are told apart by time: the random walk's share of
``S`` grows with the time since the last correction, and the innovations' correlation from step
to step is its signature; white sensor noise has none. The window must be contact-free (the
calibration window, where the external wrench is zero after the calibration): a push there is
read as process noise.

During the fit every gate is open (``gate_probability`` 1, no resets), so that the likelihood
sees every innovation, and the first :data:`FIT_SETTLE_S` of the window are left out of the sum
(the filter starts there from the measurements, its velocity unknown). The scales are searched
in log space by Nelder-Mead, within ``[1/SCALE_LIMIT, SCALE_LIMIT]``, from 1 (the values the run
would use), for at most :data:`FIT_MAX_EVALUATIONS` runs of the filter over the window.

The fit is judged on the rest of the flight by the replay's self-check (``consistency``) and by
the independent check of the force band (:mod:`qukf.replay.reference`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qukf.estimators import make_estimator, parse_name
from qukf.logs import FlightLog, LogError
from qukf.models import MODELS
from qukf.models.params import EstimatorConfig, ModelNoise, ModelParams, SensorNoise
from qukf.replay.calibration import Calibration
from qukf.replay.fused import POSE_SENSORS, estimator_sensors
from qukf.replay.stream import EventStep, LogInput, ReplayStream, build_stream
from qukf.sensors import UNITS

Array = NDArray[np.float64]

TUNE_MODES = ("off", "auto")
# The wrench's process-noise blocks of each model (force, torque).
WRENCH_BLOCKS = {"coupled": ("F_h", "M_h"), "paper": ("upsilon_f", "upsilon_m")}
# Left out of the likelihood at the window's start: the filter starts from the measurements,
# its velocity unknown (s).
FIT_SETTLE_S = 1.0
# The fewest updates the likelihood may be taken on.
FIT_MIN_UPDATES = 100
# The scales searched: within [1 / SCALE_LIMIT, SCALE_LIMIT] of the values the run would use.
SCALE_LIMIT = 1e3
# The filter runs the search may make, its first steps (a factor 4 on each scale, in log space)
# and its tolerances on the log-scales (a 2 % change) and on the negative log-likelihood per
# update (nats).
FIT_MAX_EVALUATIONS = 150
FIT_FIRST_STEP = math.log(4.0)
FIT_XATOL = 0.02
FIT_FATOL = 1e-4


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
    model_noise = ModelNoise(q, dict(noise.sigma0))
    cfg = dataclasses.replace(config, sensors=sensors)
    if key == "paper":
        cfg = dataclasses.replace(cfg, paper=model_noise)
    else:
        cfg = dataclasses.replace(cfg, coupled=model_noise)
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


def innovation_nll(estimator: str, stream: ReplayStream, params: ModelParams, config: EstimatorConfig,
                   t_from: float) -> tuple[float, int]:
    """``(NLL, updates)``: the module docstring's negative log-likelihood of the innovations of
    the updates at ``t >= t_from`` of ``estimator`` run over ``stream`` under ``config``."""
    own = estimator_sensors(estimator, stream.sensors)
    est = make_estimator(estimator, params, config, stream.x0, sensors=own, t0=stream.t0)
    s = est.sensors
    rows = {name: np.arange(s.residual_slices[name].start, s.residual_slices[name].stop) for name in s.names}
    total = [0.0, 0]  # the sum, the updates in it

    def add(names: tuple[str, ...]) -> None:
        nu, S = est.innovation, est.S
        if not names or est.t < t_from or nu is None or S is None or not math.isfinite(total[0]):
            return
        idx = np.concatenate([rows[m] for m in names])
        Sp = S[np.ix_(idx, idx)]
        sign, logdet = np.linalg.slogdet(Sp)
        if sign <= 0 or not math.isfinite(logdet):
            total[0] = math.inf
            return
        nup = nu[idx]
        total[0] += 0.5 * (logdet + float(nup @ np.linalg.solve(Sp, nup)))
        total[1] += 1

    step = EventStep(est, stream.u0, add, sensors=own)
    step.start(stream.t0)
    for ev in stream.events:
        step.take(ev)
    nll, n = float(total[0]), int(total[1])
    return nll, n


def tune(estimator: str, mode: str, log: FlightLog, u_in: LogInput, calibration: Calibration | None,
         params: ModelParams, config: EstimatorConfig, window: tuple[float, float] | None,
         progress: bool = False, sensors: Sequence[str] = POSE_SENSORS,
         sources: Mapping[str, str] | None = None) -> Tuning:
    """The tuning ``estimator`` runs with: ``mode`` ``"off"``: ``config`` as it is; ``"auto"``:
    the scales of the module docstring fitted on ``window`` (:class:`LogError` without one, or
    when it holds too few updates). ``sensors``: the replay's fused sensors; ``sources``: where
    the values ``config`` holds come from, where not from a configuration file
    (:func:`qukf.replay.defaults.flight_config`)."""
    base = base_values(estimator, config, sensors, sources)
    spreads = spread_values(estimator, config, sources)
    if mode == "off":
        return Tuning(config, {**base, **spreads})
    if mode != "auto":
        raise LogError(f"--tune: expected one of {', '.join(TUNE_MODES)}, got {mode!r}")
    if window is None:
        raise LogError("--tune auto: needs a contact-free window to fit on: give --calibrate T0:T1 or --calibrate auto")
    from scipy.optimize import minimize
    from tqdm import tqdm

    stream = _window_stream(log, u_in, calibration, window, sensors)
    t_from = stream.t0 + FIT_SETTLE_S
    limit = math.log(SCALE_LIMIT)
    bar = tqdm(total=FIT_MAX_EVALUATIONS, desc=f"tune {estimator}", unit="run", disable=not progress,
               mininterval=0.25)
    counted: list[int] = []

    def cost(theta: Array) -> float:
        bar.update()
        cfg = scaled_config(estimator, config, base, np.exp(theta).tolist(), open_gates=True)
        nll, n = innovation_nll(estimator, stream, params, cfg, t_from)
        counted.append(n)
        return nll / n if n else math.inf

    n_scales = len(base)
    theta0 = np.zeros(n_scales)
    before = cost(theta0)
    if counted[-1] < FIT_MIN_UPDATES:
        bar.close()
        raise LogError(f"--tune auto: the window {window[0]:.2f}..{window[1]:.2f} s holds {counted[-1]} updates "
                       f"after its first {FIT_SETTLE_S:g} s, fewer than {FIT_MIN_UPDATES}: give a longer --calibrate")
    simplex = np.vstack([theta0, theta0 + FIT_FIRST_STEP * np.eye(n_scales)])
    res = minimize(cost, theta0, method="Nelder-Mead", bounds=[(-limit, limit)] * n_scales,
                   options={"maxfev": FIT_MAX_EVALUATIONS - 1, "xatol": FIT_XATOL, "fatol": FIT_FATOL,
                            "initial_simplex": simplex})
    bar.close()
    scales = np.exp(res.x).tolist()
    cfg = scaled_config(estimator, config, base, scales)
    values = {k: Tuned(tuple(s * x for x in v.value), v.unit, "fitted")
              for (k, v), s in zip(base.items(), scales, strict=True)}
    values.update(spreads)
    fit = {"window_s": [float(window[0]), float(window[1])], "settle_s": FIT_SETTLE_S, "updates": counted[0],
           "scales": dict(zip(base, scales, strict=True)), "evaluations": int(res.nfev) + 1,
           "nll_per_update_before": before, "nll_per_update_after": float(res.fun),
           "criterion": "innovation likelihood, gates open"}
    return Tuning(cfg, values, fit)
