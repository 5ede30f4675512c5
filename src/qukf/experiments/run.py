"""The main experiment: the human-guidance scenario with one estimator in the loop and the rest
beside it, scored and reported like the paper's Section V (Table III, Figures 3-6).

This is the only module that wires the simulation and control layer to the estimators.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import qukf
from qukf.configio import ConfigError, jsonable, to_mapping
from qukf.estimators import ESTIMATOR_NAMES, Estimator, initial_state, make_estimator, parse_name, units_for
from qukf.experiments import metrics as mx
from qukf.experiments.report import convergence_markdown, table_iii_markdown
from qukf.layout import PHYSICAL
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.sensors import SENSOR_SETS, UNITS, SensorSet, check_set, imu_units_of, pose_units_of
from qukf.sim.config import SimConfig, imu_substeps, load_config_file
from qukf.sim.loop import Estimator as LoopEstimator
from qukf.sim.loop import LoopKernels, SimResult, TruthEstimator, simulate
from qukf.sim.scenario import Scenario, default_scenario, load_scenario
from qukf.vehicles import describe

Array = NDArray[np.float64]
DEFAULT_IN_LOOP = "qukf-coupled"
# The report names the run's compilation on a line of its own when it took at least this long
# (s); a warm cache's run compiles only the few uncached wrappers, in well under it.
REPORTED_COMPILE_S = 0.5


@dataclass(frozen=True)
class RunConfig(SimConfig):
    """A whole run: the simulation (plant, vehicle, sensors, control, duration, start, seed) and
    the estimators' tuning, in one TOML file (tables ``[plant]``, ``[sensors]``, ``[control]``,
    ``[estimator]``, and top-level ``vehicle``, ``duration_s``, ``r0_m``, ``seed``)."""

    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    # Fixed-lag smoothing (s): each filter's estimate at t given the samples up to t + lag,
    # reported beside it as <estimator>-smoothed (qukf.experiments.smoothed); None: off.
    smooth_lag_s: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        lag = self.smooth_lag_s
        if lag is not None and not (math.isfinite(lag) and lag >= 0.0):
            raise ConfigError(f"smooth_lag_s: must be a finite number of seconds >= 0, got {lag!r}")


def load_run_config(path: str | Path) -> RunConfig:
    """Read a :class:`RunConfig` from TOML; missing keys keep their defaults (``vehicle`` may name
    a preset or a vehicle file, relative to the run file's folder)."""
    return load_config_file(RunConfig, path)


def model_params(config: SimConfig) -> ModelParams:
    """What the estimators assume: the vehicle's mass, inertia and linear drag, the plant's
    gravity and sample time."""
    v, plant = config.vehicle, config.plant
    return ModelParams(mass_kg=v.mass_kg, inertia=tuple(map(tuple, v.inertia)),  # type: ignore[arg-type]
                       g=plant.gravity_m_s2, T=plant.sample_time_s,
                       drag_n_per_m_s=tuple(v.drag_n_per_m_s))  # type: ignore[arg-type]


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
        (:mod:`qukf.experiments.closed_loop`)."""
        from qukf.experiments.closed_loop import stretch_runner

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


@dataclass(frozen=True)
class ImuFeed:
    """How an estimator takes the simulator's IMU samples (:meth:`InitFromFirstMeasurement.take_imu`).

    names : the IMU units it fuses; columns : their columns in the simulator's IMU rows (None:
    all, in order); dt_s : the IMU's sample interval; pose_y, pose_present : a buffer of the
    estimator's whole measurement and the mask of the sensors sampled every ``T`` (None when
    the estimator has no other sensor than those).
    """

    names: tuple[str, ...]
    columns: NDArray[np.int64] | None
    dt_s: float
    pose_y: Array | None
    pose_present: NDArray[np.bool_] | None


def fuse_interval(target: Any, feed: ImuFeed, u: ArrayLike, imu: Array, y: Array) -> None:
    """One sample time of a run with an IMU: the IMU rows ``imu`` (L, 3 per simulated unit)
    under ``u``, then the pose sample ``y``. ``target``: the estimator, or a smoother following
    it (anything with ``run`` and ``update_all`` as :class:`~qukf.estimators.Estimator`'s)."""
    target.run(feed.names, imu if feed.columns is None else imu[:, feed.columns], feed.dt_s, u)
    if feed.pose_y is None:
        target.update_all(y)
    else:
        feed.pose_y[: y.shape[0]] = y
        target.update_all(feed.pose_y, feed.pose_present)


def imu_feed(name: str, config: RunConfig) -> ImuFeed | None:
    """What the estimator ``name`` takes of the IMU of ``config``'s sensor set (None: nothing)."""
    set_name = config.sensors.set
    sim_imu = [u.name for u in imu_units_of(set_name)]
    if not sim_imu:
        return None
    _, model = parse_name(name)
    own = units_for(model, set_name)
    names = tuple(n for n in sim_imu if n in own)
    if not names:
        return None
    cols = None if list(names) == sim_imu else np.concatenate(
        [np.arange(3 * sim_imu.index(n), 3 * sim_imu.index(n) + 3) for n in names])
    plant = config.plant
    dt = imu_substeps(plant, config.sensors.imu) * plant.sample_time_s / plant.rk4_substeps
    # The estimator's set orders its units quaternion ones first, then as named: the pose
    # sensors (attitude, position, rate) lead it, the IMU follows.
    pose = [u.name for u in pose_units_of(set_name)]
    ordered = [n for n in own if UNITS[n].nqy] + [n for n in own if not UNITS[n].nqy]
    if ordered[: len(pose)] != pose:
        raise ConfigError(f"sensors.set: the sensors sampled every T must lead the set, got {ordered}")
    ny = sum(UNITS[n].ny for n in ordered)
    present = np.array([n in pose for n in ordered], dtype=np.bool_)
    return ImuFeed(names=names, columns=cols, dt_s=dt, pose_y=np.full(ny, np.nan), pose_present=present)


def make_run_estimator(name: str, config: RunConfig) -> LoopEstimator:
    """The estimator ``name`` (``truth`` or one of :data:`ESTIMATOR_NAMES`) for a run; with an
    IMU in the sensor set, one that fuses it at its rate (:func:`imu_feed`)."""
    if name == "truth":
        return TruthEstimator(config)
    if name not in ESTIMATOR_NAMES:
        raise ConfigError(f"in_loop: unknown estimator {name!r} (choose from: truth, {', '.join(ESTIMATOR_NAMES)})")
    params = model_params(config)
    set_name = config.sensors.set
    est = InitFromFirstMeasurement(
        name, SensorSet(pose_units_of(set_name), PHYSICAL),
        lambda x0: make_estimator(name, params, config.estimator, x0, sensors=set_name))
    feed = imu_feed(name, config)
    if feed is not None:
        est.take_imu(feed)
    return est


def with_sensors(config: RunConfig, sensors: str | None) -> RunConfig:
    """``config`` with the named sensor set (when given); an unknown name is a
    :class:`ConfigError` naming the known ones."""
    if sensors is None:
        return config
    if sensors not in SENSOR_SETS:
        raise ConfigError(f"unknown sensor set {sensors!r} (choose from: {', '.join(SENSOR_SETS)})")
    return dataclasses.replace(config, sensors=dataclasses.replace(config.sensors, set=sensors))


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
                 threads: int | None = None) -> tuple[SimResult, float]:
    """Simulate with ``in_loop`` feeding the controllers and the ``estimators`` beside it.

    ``estimators``: the names of :data:`ESTIMATOR_NAMES` that run beside the one in the loop
    (default: all of them); ``rng``: the run's generator (default ``default_rng(config.seed)``,
    see :func:`~qukf.sim.loop.simulate`). Returns the result and the wall time (s) of the
    simulation, without the time numba spent compiling (``result.compile_s``). ``health_out``,
    if given, receives each filter's fault counters (gate rejections, resets, repairs, skipped
    samples). With ``config.smooth_lag_s`` set, every
    estimator is followed by its fixed-lag smoother and the result holds the smoothed series
    too (``<name>-smoothed``, :mod:`qukf.experiments.smoothed`); ``smoothing_out``, if given,
    receives the smoothers' counters. ``threads``: those of :func:`~qukf.sim.loop.simulate`.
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
        from qukf.experiments import smoothed as sm

        smoothed = sm.wrap([e for e in plain if isinstance(e, InitFromFirstMeasurement)], config.smooth_lag_s)
        by_name = {w.name: w for w in smoothed}
        run_ests = [by_name.get(e.name, e) for e in plain]
    t0 = time.perf_counter()
    result = simulate(config, scenario, run_ests[0], tuple(run_ests[1:]), progress=progress, rng=rng, threads=threads)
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
            # Steps the in-loop estimator took in compiled stretches (qukf.experiments.closed_loop):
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
    from qukf.experiments.smoothed import smoothing_section

    return {"smoothing": smoothing_section(config.smooth_lag_s, info or {})}


def write_outputs(result: SimResult, metrics: dict[str, Any], out_dir: Path) -> list[Path]:
    """``timeseries.npz``, ``metrics.json``, ``table.md`` and the four figures into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / "timeseries.npz", out_dir / "metrics.json", out_dir / "table.md"]
    result.save_npz(paths[0])
    paths[1].write_text(json.dumps(jsonable(metrics), indent=2, ensure_ascii=False) + "\n")
    paths[2].write_text(report_markdown(metrics))
    names = [result.in_loop] if result.in_loop in ESTIMATOR_NAMES else []
    names += [n for n in ESTIMATOR_NAMES if n in result.estimates and n not in names]
    from qukf.experiments.figures import write_figures  # matplotlib only when figures are drawn

    paths += write_figures(result.to_arrays(), names, out_dir)
    return paths


def report_markdown(metrics: Mapping[str, Any]) -> str:
    """Table III and the convergence table, as written to ``table.md`` and printed."""
    cl = metrics["closed_loop"]
    sensors = metrics.get("sensors", {}).get("set", "paper")
    on = "" if sensors == "paper" else f", sensors {sensors}"
    return (
        f"RMSE on the scenario, seed {metrics['seed']}, {metrics['in_loop']} in the loop{on} "
        "(paper columns: the paper's Table III, for reference)\n\n"
        + table_iii_markdown(metrics["filters"])
        + "\nConvergence after each wrench ramp (SPEC §9) and time per update\n\n"
        + convergence_markdown(metrics["filters"])
        + ("" if sensors == "paper" else
           "(with the IMU, the time per update is that of one sample time T: its IMU samples and the pose)\n")
        + f"\nClosed loop: RMS tracking error {cl['tracking_rms_m']:.4f} m, peak rotor thrust "
        f"{cl['peak_rotor_thrust_n']:.2f} N of {cl['rotor_limit_n']:.2f} N, "
        f"{cl['saturation_steps']} saturated steps, simulation wall time {cl['simulate_wall_s']:.2f} s\n"
        + (f"Compilation (first run only, not in the times above): {cl['compile_s']:.1f} s\n"
           if cl.get("compile_s", 0.0) >= REPORTED_COMPILE_S else "")
        + vehicle_summary(metrics)
        + _smoothing_table(metrics)
    )


def _smoothing_table(metrics: Mapping[str, Any]) -> str:
    if "smoothing" not in metrics:
        return ""
    from qukf.experiments.smoothed import smoothing_markdown

    return "\n" + smoothing_markdown(metrics)


def vehicle_summary(metrics: Mapping[str, Any]) -> str:
    """One line: the vehicle flown and when its rotors last saturated ("" for metrics without it)."""
    v = metrics.get("vehicle")
    if not v:
        return ""
    d, cl = v["description"], metrics["closed_loop"]
    lo = min(r["thrust_min_n"] for r in d["rotor"])
    hi = max(r["thrust_max_n"] for r in d["rotor"])
    last = cl.get("last_saturation_s")
    sat = ("no rotor saturated" if last is None else
           f"rotors last saturated at {last:.2f} s, {cl['saturation_steps_after_1s']} saturated steps after 1 s")
    return f"Vehicle {v['name']}: {d['mass_kg']:g} kg, {d['n_rotors']} rotors of {lo:g}-{hi:g} N; {sat}\n"


def with_seed(config: RunConfig, seed: int | None) -> RunConfig:
    """``config`` with its seed replaced (when ``seed`` is given)."""
    return config if seed is None else dataclasses.replace(config, seed=seed)
