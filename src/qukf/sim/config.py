"""Configuration of the simulated world: plant (simulation settings), vehicle, sensors
and the run.

Each class is a frozen dataclass that validates itself and raises
:class:`qukf.configio.ConfigError` naming the offending field; :func:`load_sim_config` reads a
:class:`SimConfig` from TOML (unknown keys are refused) and :func:`qukf.configio.dump_toml`
writes one back.

The vehicle (mass, inertia, drag, rotors, :mod:`qukf.vehicles`) is the run's top-level
``vehicle``: in a TOML file either ``vehicle = "NAME|FILE"`` (a preset name, or a vehicle file,
relative to the run file's folder) or the whole vehicle as a ``[vehicle]`` table (as
:func:`qukf.configio.dump_toml` writes it). ``[plant]`` keeps only the simulation settings.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from qukf.configio import ConfigError, from_mapping, nonnegative, positive, read_toml, require, to_mapping
from qukf.control.config import ControlConfig
from qukf.sensors.imu import (
    ACCEL_BIAS0_M_S2,
    ACCEL_BIAS_RW_M_S3,
    GYRO_BIAS0_RAD_S,
    GYRO_BIAS_RW_RAD_S2,
    IMU_RATE_HZ,
)
from qukf.vehicles import (
    DEFAULT_VEHICLE,
    STANDARD_GRAVITY_M_S2,
    Vehicle,
    check_hover,
    preset,
    resolve_vehicle,
    vehicle_from_mapping,
)

Vec3 = tuple[float, float, float]
C = TypeVar("C", bound="SimConfig")

# Keys that [plant] had before vehicles were data, and where each lives now.
MOVED_PLANT_KEYS = {
    "mass_kg": "the vehicle's mass_kg",
    "inertia_kg_m2": "the vehicle's inertia_kg_m2",
    "beam_length_m": "the vehicle's rotor positions",
    "u_max_n": "each rotor's thrust_max_n",
    "l1_m": "the vehicle's rotor positions",
    "l2_m": "the vehicle's rotor positions",
    "rotor_arm_m": "the vehicle's rotor positions",
    "drag_constant_n_m_s2": "each rotor's torque_per_thrust_m (k_m / k_t)",
    "allocation_weights": "the vehicle's allocation (weights 1)",
}


@dataclass(frozen=True)
class PlantConfig:
    """Simulation settings of the world the vehicle flies in (defaults: the paper's, Section V-A).

    Everything about the vehicle itself (mass, inertia, drag, rotors) is the run's
    ``vehicle`` (:class:`qukf.vehicles.Vehicle`).
    """

    # Gravity g (m/s^2), along -E_z of the world.
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2
    # Sample time T (s) of sensors, estimators and controllers.
    sample_time_s: float = 0.01
    # RK4 substeps per T (the plant integrates at T / rk4_substeps).
    rk4_substeps: int = 10
    # Thrust constant k_t (N s^2) of the rotor-speed sensing: rotor speed varpi = sqrt(T / k_t).
    thrust_constant_n_s2: float = 1.0e-5

    def __post_init__(self) -> None:
        positive(self.gravity_m_s2, "gravity_m_s2")
        positive(self.sample_time_s, "sample_time_s")
        require(self.rk4_substeps >= 1, "rk4_substeps", f"must be >= 1, got {self.rk4_substeps}")
        positive(self.thrust_constant_n_s2, "thrust_constant_n_s2")


def default_vehicle() -> Vehicle:
    """The default vehicle: the ``transport`` preset (the paper's system)."""
    return preset(DEFAULT_VEHICLE)


def vehicle_control(vehicle: Vehicle) -> ControlConfig:
    """The vehicle's ``[control]`` table as a validated :class:`ControlConfig` (errors name
    ``control.FIELD``)."""
    return from_mapping(ControlConfig, vehicle.control, "control")


@dataclass(frozen=True)
class ImuConfig:
    """The simulated IMU's rate and biases (its white noise is each unit's
    ``variance``, per sample). Defaults: :mod:`qukf.sensors.imu`.

    Each axis's bias is ``b(t) = b_0 + w(t)``: a constant ``b_0 ~ N(0, bias0^2)`` drawn per run
    and a random walk with ``Var(w(t + dt) - w(t)) = bias_rw^2 dt``.
    """

    # Sample rate (Hz): a divisor of the plant's substep rate (rk4_substeps / sample_time_s)
    # that falls on every sample time T (1000, 500, 200, 100 Hz with the defaults).
    rate_hz: float = IMU_RATE_HZ
    # Accelerometer bias random walk (m/s^3/sqrt(Hz)) and turn-on bias (m/s^2, standard deviation per axis).
    accel_bias_rw_m_s3: float = ACCEL_BIAS_RW_M_S3
    accel_bias0_m_s2: float = ACCEL_BIAS0_M_S2
    # Gyro bias random walk (rad/s^2/sqrt(Hz)) and turn-on bias (rad/s, standard deviation per axis).
    gyro_bias_rw_rad_s2: float = GYRO_BIAS_RW_RAD_S2
    gyro_bias0_rad_s: float = GYRO_BIAS0_RAD_S

    def __post_init__(self) -> None:
        positive(self.rate_hz, "rate_hz")
        for name in ("accel_bias_rw_m_s3", "accel_bias0_m_s2", "gyro_bias_rw_rad_s2", "gyro_bias0_rad_s"):
            nonnegative(getattr(self, name), name)


# An IMU rate counts as a divisor of the substep rate when the ratio is within this (relative)
# of an integer: floating-point rates such as 1000 / 3 Hz are refused.
IMU_RATE_RTOL = 1e-9


def imu_substeps(plant: PlantConfig, imu: ImuConfig) -> int:
    """Plant substeps per IMU sample; the IMU's grid must fall on the substeps and on every
    sample time ``T``, else a :class:`ConfigError` naming ``imu.rate_hz`` and the rates allowed."""
    n_sub = plant.rk4_substeps
    sub_rate = n_sub / plant.sample_time_s
    ratio = sub_rate / imu.rate_hz
    s = round(ratio)
    if s < 1 or abs(ratio - s) > IMU_RATE_RTOL * ratio or n_sub % s:
        allowed = ", ".join(f"{sub_rate / d:g}" for d in range(1, n_sub + 1) if n_sub % d == 0)
        raise ConfigError(f"imu.rate_hz: {imu.rate_hz:g} Hz does not divide the plant's {sub_rate:g} Hz substeps "
                          f"into its {1.0 / plant.sample_time_s:g} Hz samples (choose from: {allowed})")
    return s


@dataclass(frozen=True)
class SensorFaultConfig:
    """Faults of the simulated sensors sampled every ``T`` (not the IMU's), each sensor on its
    own (:func:`qukf.sim.sensors.draw_faults`): dropouts, runs of samples in which it measures
    nothing (NaN), and outliers, samples with a spike added to its noise. The run's first sample
    (the estimators start from it) is never faulted.
    """

    # Rate (1/s) at which a dropout starts, per sensor; its length is exponential with mean
    # dropout_mean_s (at least one sample).
    dropout_rate_hz: float = 0.0
    dropout_mean_s: float = 0.0
    # Probability per sample and sensor of an outlier: outlier_sigma standard deviations of the
    # sensor's noise (per component) added along a direction uniform on the sphere.
    outlier_probability: float = 0.0
    outlier_sigma: float = 0.0

    def __post_init__(self) -> None:
        for name in ("dropout_rate_hz", "dropout_mean_s", "outlier_sigma"):
            nonnegative(getattr(self, name), name)
        p = self.outlier_probability
        require(math.isfinite(p) and 0.0 <= p <= 1.0, "outlier_probability", f"must lie in [0, 1], got {p!r}")


@dataclass(frozen=True)
class SensorConfig:
    """The simulated sensors: which set, and the truth's noise.

    set : a named sensor set of :data:`qukf.sensors.SENSOR_SETS` (``paper``: attitude,
        position, rate at every sample; ``paper+imu``: and an accelerometer and a gyro at
        ``imu.rate_hz``).
    variance : the simulated noise variance per sensor name and residual component (its
        unit squared: rad^2, m^2, (rad/s)^2, (m/s^2)^2 per sample), overriding the sensor's
        default (Table II's R; the IMU's :mod:`qukf.sensors.imu`), e.g.
        ``{"position": (4e-4, 4e-4, 4e-4)}``.
    rotor_speed_var_rad2_s2 : noise variance of each measured rotor speed ((rad/s)^2); 0: the
        rotor speeds are exact.
    imu : the IMU's rate and biases (:class:`ImuConfig`; used by a set with an IMU).
    faults : dropouts and outliers of the sensors sampled every ``T``
        (:class:`SensorFaultConfig`); None: none.
    """

    set: str = "paper"
    variance: dict[str, tuple[float, ...]] = field(default_factory=dict)
    rotor_speed_var_rad2_s2: float = 0.0
    imu: ImuConfig = field(default_factory=ImuConfig)
    faults: SensorFaultConfig | None = None

    def __post_init__(self) -> None:
        from qukf.sensors import SENSOR_SETS, UNITS

        require(self.set in SENSOR_SETS, "set", f"must be one of {list(SENSOR_SETS)}, got {self.set!r}")
        object.__setattr__(self, "variance", {k: tuple(float(x) for x in v) for k, v in self.variance.items()})
        for name, values in self.variance.items():
            require(name in SENSOR_SETS[self.set], f"variance.{name}",
                    f"no such sensor in the {self.set!r} set {list(SENSOR_SETS[self.set])}")
            m = UNITS[name].m
            require(len(values) == m, f"variance.{name}", f"must have {m} numbers, got {len(values)}")
            for i, v in enumerate(values):
                nonnegative(v, f"variance.{name}[{i}]")
        nonnegative(self.rotor_speed_var_rad2_s2, "rotor_speed_var_rad2_s2")


@dataclass(frozen=True)
class SimConfig:
    """One closed-loop run: plant, sensors, controllers, duration, start point and seed."""

    plant: PlantConfig = field(default_factory=PlantConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    # Overrides of the controller gains; they win over the vehicle's [control] table, which
    # wins over the defaults (scaled to the vehicle, see qukf.control.config).
    control: ControlConfig = field(default_factory=ControlConfig)
    # The vehicle: a preset or a vehicle file (see the module docstring).
    vehicle: Vehicle = field(default_factory=default_vehicle)
    # Length of the run (s); the run has round(duration_s / T) steps.
    duration_s: float = 65.0
    # Start point r_0 (m, world): the system starts at rest, level, hovering here.
    r0_m: Vec3 = (0.0, 0.0, 1.0)
    # Seed of the one numpy Generator behind every random draw of the run.
    seed: int = 0

    def __post_init__(self) -> None:
        from qukf.sensors import imu_units_of

        if imu_units_of(self.sensors.set):
            try:
                imu_substeps(self.plant, self.sensors.imu)
            except ConfigError as exc:
                raise ConfigError(f"sensors.{exc}") from None
        positive(self.duration_s, "duration_s")
        require(self.duration_s >= self.plant.sample_time_s, "duration_s",
                f"must be at least one sample time T = {self.plant.sample_time_s}, got {self.duration_s}")
        require(all(math.isfinite(c) for c in self.r0_m), "r0_m", f"must be finite, got {self.r0_m!r}")
        require(self.seed >= 0, "seed", f"must be >= 0, got {self.seed}")
        require(isinstance(self.vehicle, Vehicle), "vehicle", f"must be a Vehicle, got {type(self.vehicle).__name__}")
        try:
            check_hover(self.vehicle, self.plant.gravity_m_s2)
            vehicle_control(self.vehicle)
        except ConfigError as exc:
            raise ConfigError(f"vehicle {self.vehicle.name!r}: {exc}") from None

    def control_gains(self) -> ControlConfig:
        """Every controller gain in effect: ``control`` over the vehicle's ``[control]`` over the
        defaults scaled to the vehicle (:meth:`ControlConfig.resolved`)."""
        v = self.vehicle
        return self.control.over(vehicle_control(v)).resolved(v.mass_kg, v.inertia)

    @property
    def n_steps(self) -> int:
        """Number of control steps N = round(duration / T)."""
        return round(self.duration_s / self.plant.sample_time_s)


def config_from_mapping(cls: type[C], data: Mapping[str, Any], base_dir: str | Path | None = None) -> C:
    """Build ``cls`` (:class:`SimConfig` or a subclass) from the tables of a run file.

    ``vehicle`` may be a preset name or a vehicle file (relative to ``base_dir``) or a whole
    ``[vehicle]`` table; a ``[plant]`` key that moved to the vehicle is refused with its new place.
    """
    data = dict(data)
    plant = data.get("plant")
    if isinstance(plant, Mapping):
        for key in plant:
            if key in MOVED_PLANT_KEYS:
                raise ConfigError(f"plant.{key}: moved to the vehicle ({MOVED_PLANT_KEYS[key]}); name the vehicle "
                                  "with the top-level key vehicle = \"NAME|FILE\" (see `qukf vehicles`)")
    spec = data.pop("vehicle", None)
    vehicle: Vehicle | None = None
    if isinstance(spec, str):
        try:
            vehicle = resolve_vehicle(spec, base_dir)
        except ConfigError as exc:
            raise ConfigError(f"vehicle: {exc}") from None
    elif isinstance(spec, Mapping):
        try:
            vehicle = vehicle_from_mapping(spec)
        except ConfigError as exc:
            raise ConfigError(f"vehicle.{exc}") from None
    elif spec is not None:
        raise ConfigError(f"vehicle: must be a preset name, a file name or a table, got {spec!r}")
    if vehicle is not None:  # as a table again (checked), for from_mapping to build in place
        data["vehicle"] = to_mapping(vehicle)
    return from_mapping(cls, data)


def load_config_file(cls: type[C], path: str | Path) -> C:
    """Read ``cls`` from a TOML run file (see :func:`config_from_mapping`); errors name the file."""
    p = Path(path)
    data = read_toml(p, "run configuration")
    try:
        return config_from_mapping(cls, data, p.parent)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def load_sim_config(path: str | Path) -> SimConfig:
    """Read a :class:`SimConfig` from TOML; missing keys keep their defaults."""
    return load_config_file(SimConfig, path)


def with_vehicle(config: C, spec: str | None) -> C:
    """``config`` with its vehicle replaced by the one ``spec`` names (``NAME|FILE``), if given."""
    return config if spec is None else dataclasses.replace(config, vehicle=resolve_vehicle(spec))


__all__ = [
    "ConfigError",
    "ImuConfig",
    "PlantConfig",
    "SensorConfig",
    "SensorFaultConfig",
    "SimConfig",
    "config_from_mapping",
    "imu_substeps",
    "load_config_file",
    "load_sim_config",
    "vehicle_control",
    "with_vehicle",
]
