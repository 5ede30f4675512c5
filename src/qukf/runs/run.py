"""The main experiment: the human-guidance scenario with one estimator in the loop and the rest
beside it, scored and reported like the paper's Section V (Table III, Figures 3-6).

Here, in the runs layer (:mod:`qukf.runs`), the simulation and the controllers meet the estimators;
the commands, the replay, the evaluations and the studies build on it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import qukf
from qukf.configio import ConfigError, to_mapping
from qukf.estimators import ESTIMATOR_NAMES, Estimator, initial_state, make_estimator, parse_name, units_for
from qukf.models.params import ModelParams
from qukf.runs import metrics as mx
from qukf.runs.config import InitialError as InitialError  # re-exported: the run's records live there
from qukf.runs.config import RunConfig as RunConfig
from qukf.runs.config import load_run_config as load_run_config
from qukf.runs.imu_feed import ImuFeed, fuse_interval, imu_feed
from qukf.sensors import SENSOR_SETS, UNITS, SensorSet, check_set
from qukf.sim.config import SimConfig
from qukf.sim.loop import Estimator as LoopEstimator
from qukf.sim.loop import LoopKernels, SimResult, TruthEstimator, simulate
from qukf.sim.scenario import Scenario, default_scenario, load_scenario
from qukf.sim.sensors import simulated_set
from qukf.vehicles import describe

Array = NDArray[np.float64]
DEFAULT_IN_LOOP = "qukf-coupled"


def model_params(config: SimConfig) -> ModelParams:
    """What the estimators assume: the vehicle's mass, inertia and linear drag, the plant's
    gravity and sample time."""
    return ModelParams.from_vehicle(config.vehicle, config.plant.gravity_m_s2, config.plant.sample_time_s)


class InitFromFirstMeasurement:
    """An estimator that starts from its first measurement.

    The first ``update_all(y)`` builds the filter at the physical state of ``y``
    (:func:`~qukf.estimators.initial_state`: the measured blocks from ``y``, velocity and wrench
    zero) with the configured ``P0`` instead of correcting; every later call goes to the filter.
    """

    def __init__(self, name: str, sensors: SensorSet, factory: Callable[[Array], Estimator]) -> None:
        self.name = name
        self._sensors = sensors
        self._factory = factory
        self.filter: Estimator | None = None
        self._imu: ImuFeed | None = None

    def predict(self, u: ArrayLike) -> None:
        if self.filter is not None:
            self.filter.predict(u)

    def update_all(self, y: ArrayLike) -> None:
        if self.filter is None:
            self.filter = self._factory(initial_state(self._sensors, y))
        else:
            self.filter.update_all(y)

    def _get(self) -> Estimator:
        if self.filter is None:
            raise RuntimeError(f"{self.name}: no measurement yet")
        return self.filter

    def step(self, u: ArrayLike, y: ArrayLike) -> None:
        if self.filter is None:  # nothing to predict yet
            self.update_all(y)
        else:
            self.filter.step(u, y)

    def compiled_stretch(self, loop: LoopKernels) -> Callable[[int, int], int] | None:
        """The loop's compiled stretches for this estimator, run alone in the loop
        (:mod:`qukf.runs.closed_loop`)."""
        from qukf.runs.closed_loop import stretch_runner

        return stretch_runner(lambda: self.filter, loop)

    def take_imu(self, feed: ImuFeed) -> None:
        """Fuse the simulator's IMU samples as :class:`ImuFeed` says (gives this estimator
        :meth:`step_imu`, which the loop calls instead of ``predict`` and ``update_all``)."""
        self._imu = feed
        self.step_imu = self._step_imu

    @property
    def imu_feed(self) -> ImuFeed | None:
        """How this estimator takes the IMU samples (None: it does not)."""
        return self._imu

    def _step_imu(self, u: ArrayLike, imu: Array, y: Array) -> None:
        """The IMU samples ``imu`` (L, 3 per simulated IMU unit) of the last interval, one every
        ``dt``, under ``u``, then the other sensors' sample ``y`` at its end."""
        if self.filter is None:  # nothing to predict yet
            self.update_all(y)
            return
        assert self._imu is not None
        fuse_interval(self.filter, self._imu, u, imu, y)

    def estimate_into(self, out: Array) -> None:
        self._get().estimate_into(out)

    q_wb = property(lambda self: self._get().q_wb)
    r_w = property(lambda self: self._get().r_w)
    v_w = property(lambda self: self._get().v_w)
    omega_b = property(lambda self: self._get().omega_b)
    wrench = property(lambda self: self._get().wrench)


def make_run_estimator(name: str, config: RunConfig) -> LoopEstimator:
    """The estimator ``name`` (``truth`` or one of :data:`ESTIMATOR_NAMES`) for a run; with an
    IMU in the sensor set, one that fuses it at its rate (:func:`imu_feed`)."""
    if name == "truth":
        return TruthEstimator(config)
    if name not in ESTIMATOR_NAMES:
        raise ConfigError(f"in_loop: unknown estimator {name!r} (choose from: truth, {', '.join(ESTIMATOR_NAMES)})")
    params = model_params(config)
    set_name = config.sensors.set
    error = config.initial_error
    est = InitFromFirstMeasurement(
        name, simulated_set(config.sensors),
        lambda x0: make_estimator(name, params, config.estimator, x0 if error is None else error.applied(x0),
                                  sensors=set_name))
    feed = imu_feed(name, config)
    if feed is not None:
        est.take_imu(feed)
    return est


def with_sensors(config: RunConfig, sensors: str | None) -> RunConfig:
    """``config`` with its simulated and estimated sensor set named ``sensors``
    (:data:`qukf.sensors.SENSOR_SETS`), when given: the configured noise variances of the new
    set's sensors are kept, those of the others dropped. An unknown name is a
    :class:`ConfigError` naming the known ones."""
    if sensors is None:
        return config
    if sensors not in SENSOR_SETS:
        raise ConfigError(f"unknown sensor set {sensors!r} (choose from: {', '.join(SENSOR_SETS)})")
    keep = {k: v for k, v in config.sensors.variance.items() if k in SENSOR_SETS[sensors]}
    return dataclasses.replace(config, sensors=dataclasses.replace(config.sensors, set=sensors, variance=keep))


def sensor_report(config: RunConfig) -> dict[str, Any]:
    """What ``metrics.json`` records of the sensors: the set, each simulated sensor's rate
    (Hz), unit, noise (variance per component and standard deviation, per sample) and, for
    the IMU, its biases, and the sensors each estimator fuses."""
    set_name = config.sensors.set
    imu = config.sensors.imu
    rate = 1.0 / config.plant.sample_time_s
    units: dict[str, Any] = {}
    for n in check_set(set_name):
        u = UNITS[n]
        var = [float(v) for v in config.sensors.variance.get(n, u.variance)]
        entry: dict[str, Any] = {"rate_hz": imu.rate_hz if u.imu else rate, "unit": u.unit, "variance": var,
                                 "std": [math.sqrt(v) for v in var]}
        if n == "accelerometer":
            entry.update(bias_random_walk=imu.accel_bias_rw_m_s3, bias_random_walk_unit="m/s^3/sqrt(Hz)",
                         bias0_std=imu.accel_bias0_m_s2, bias0_unit="m/s^2")
        elif n == "gyro":
            entry.update(bias_random_walk=imu.gyro_bias_rw_rad_s2, bias_random_walk_unit="rad/s^2/sqrt(Hz)",
                         bias0_std=imu.gyro_bias0_rad_s, bias0_unit="rad/s")
        units[n] = entry
    fused = {e: list(units_for(parse_name(e)[1], set_name)) for e in ESTIMATOR_NAMES}
    return {"set": set_name, "units": units, "fused_by": fused,
            "rotor_speed_variance_rad2_s2": config.sensors.rotor_speed_var_rad2_s2}


RUN_ESTIMATORS = ("truth", *ESTIMATOR_NAMES)


def scenario_or_default(path: str | Path | None, config: SimConfig | None = None) -> Scenario:
    """The scenario file ``path`` as written, else the default scenario scaled to the vehicle of
    ``config`` (:func:`qukf.sim.scenario.default_scenario`)."""
    if path is not None:
        return load_scenario(path)
    return default_scenario(config.vehicle if config is not None else None)


def run_scenario(config: RunConfig, scenario: Scenario, in_loop: str = DEFAULT_IN_LOOP,
                 progress: bool = True,
                 health_out: dict[str, dict[str, Any]] | None = None,
                 estimators: Sequence[str] | None = None,
                 rng: np.random.Generator | None = None,
                 smoothing_out: dict[str, dict[str, Any]] | None = None,
                 threads: int | None = None, force: bool = False) -> tuple[SimResult, float]:
    """Simulate with ``in_loop`` feeding the controllers and the ``estimators`` beside it.

    ``estimators``: the names of :data:`ESTIMATOR_NAMES` that run beside the one in the loop
    (default: all of them); ``rng``: the run's generator (default ``default_rng(config.seed)``,
    see :func:`~qukf.sim.loop.simulate`). Returns the result and the wall time (s) of the
    simulation, without the time numba spent compiling (``result.compile_s``). ``health_out``,
    if given, receives each filter's fault counters (gate rejections, resets, repairs, skipped
    samples). With ``config.smooth_lag_s`` set, every
    estimator is followed by its fixed-lag smoother and the result holds the smoothed series
    too (``<name>-smoothed``, :mod:`qukf.runs.smoothed_estimates`); ``smoothing_out``, if given,
    receives the smoothers' counters. ``threads`` and ``force``: those of
    :func:`~qukf.sim.loop.simulate`.
    """
    names = ESTIMATOR_NAMES if estimators is None else tuple(estimators)
    unknown = [n for n in names if n not in ESTIMATOR_NAMES]
    if unknown:
        raise ConfigError(f"estimators: unknown estimator {unknown[0]!r} (choose from: {', '.join(ESTIMATOR_NAMES)})")
    loop_est = make_run_estimator(in_loop, config)
    beside = tuple(make_run_estimator(n, config) for n in names if n != in_loop)
    plain = (loop_est, *beside)
    run_ests: list[Any] = list(plain)
    smoothed: list[Any] = []
    if config.smooth_lag_s is not None:
        from qukf.runs import smoothed_estimates as sm

        smoothed = sm.wrap([e for e in plain if isinstance(e, InitFromFirstMeasurement)], config.smooth_lag_s)
        by_name = {w.name: w for w in smoothed}
        run_ests = [by_name.get(e.name, e) for e in plain]
    t0 = time.perf_counter()
    result = simulate(config, scenario, run_ests[0], tuple(run_ests[1:]), progress=progress, rng=rng, threads=threads,
                      force=force)
    wall_s = time.perf_counter() - t0 - result.compile_s
    if smoothed:
        info = sm.add_smoothed(result, smoothed)
        if smoothing_out is not None:
            smoothing_out.update(info)
    if health_out is not None:
        for est in plain:
            if isinstance(est, InitFromFirstMeasurement) and est.filter is not None:
                health_out[est.name] = est.filter.health
    return result, wall_s


def score(ts: Mapping[str, Array], names: list[str]) -> dict[str, dict[str, Any]]:
    """RMSE, convergence times and median update time of each estimator in ``names``."""
    out: dict[str, dict[str, Any]] = {}
    for name in names:
        out[name] = {"rmse": mx.rmse(ts, name), **mx.convergence_metrics(ts, name),
                     "update_us_median": mx.update_time_median_us(ts, name)}
    return out


def build_metrics(result: SimResult, config: RunConfig, wall_s: float,
                  health: Mapping[str, dict[str, Any]] | None = None,
                  smoothing: Mapping[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """Everything ``qukf simulate`` prints, in the ``metrics.json`` layout of the README;
    ``health`` (optional, from :func:`run_scenario`) adds each filter's fault counters,
    ``smoothing`` (its ``smoothing_out``) the smoothers' under ``"smoothing"``; the smoothed
    series are scored as the filters are, as ``<estimator>-smoothed``."""
    ts = result.to_arrays()
    names = [n for n in ESTIMATOR_NAMES if n in result.estimates]
    names += [f"{n}-smoothed" for n in names if f"{n}-smoothed" in result.estimates]
    filters = score(ts, names)
    for name, h in (health or {}).items():
        if name in filters:
            filters[name]["health"] = h
    return {
        "seed": config.seed,
        "in_loop": result.in_loop,
        "version": qukf.__version__,
        "vehicle": {"name": config.vehicle.name,
                    "description": describe(config.vehicle, config.plant.gravity_m_s2)},
        "config": to_mapping(config),
        "control_gains": to_mapping(config.control_gains()),
        "sensors": sensor_report(config),
        "filters": filters,
        "closed_loop": {
            "tracking_rms_m": result.tracking_error_rms_m(),
            "peak_rotor_thrust_n": result.peak_rotor_thrust_n(),
            "rotor_limit_n": result.rotor_limit_n,
            "saturation_steps": result.saturation_count,
            "saturation_steps_after_1s": result.saturation_steps_after(1.0),
            "last_saturation_s": result.last_saturation_s(),
            "simulate_wall_s": wall_s,
            # numba's compilation in this run (first run only), left out of simulate_wall_s.
            "compile_s": result.compile_s,
            # Steps the in-loop estimator took in compiled stretches (qukf.runs.closed_loop):
            # their update time is the compiled filter step alone.
            "compiled_steps": result.compiled_steps,
        },
        "units": {"rmse": mx.RMSE_UNITS, "t_c": "s",
                  "update_us_median": "µs" if config.sensors.set == "paper" else
                  "µs per sample time T (the IMU's samples of the interval and the pose)"},
        **_smoothing_entry(config, smoothing),
    }


def _smoothing_entry(config: RunConfig, info: Mapping[str, dict[str, Any]] | None) -> dict[str, Any]:
    """``{"smoothing": ...}`` of ``metrics.json`` for a run with a smoothing lag, else ``{}``."""
    if config.smooth_lag_s is None:
        return {}
    from qukf.runs.smoothed_estimates import smoothing_section

    return {"smoothing": smoothing_section(config.smooth_lag_s, info or {})}


def with_seed(config: RunConfig, seed: int | None) -> RunConfig:
    """``config`` with its seed replaced (when ``seed`` is given)."""
    return config if seed is None else dataclasses.replace(config, seed=seed)
