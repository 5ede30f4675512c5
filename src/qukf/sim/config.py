"""Configuration of the simulated world: plant (simulation settings), vehicle, sensors (SPEC §5)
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
from qukf.vehicles import DEFAULT_VEHICLE, Vehicle, check_hover, preset, resolve_vehicle, vehicle_from_mapping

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
    """Simulation settings of the world the vehicle flies in (SPEC §2 defaults).

    Everything about the vehicle itself (mass, inertia, drag, rotors) is the run's
    ``vehicle`` (:class:`qukf.vehicles.Vehicle`).
    """

    # Gravity g (m/s^2), along -E_z of the world.
    gravity_m_s2: float = 9.81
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
class SensorConfig:
    """The simulated sensors (SPEC §5): which set, and the truth's noise.

    set : a named sensor set of :data:`qukf.sensors.SENSOR_SETS` (``paper``: attitude,
        position, rate at every sample).
    variance : the simulated noise variance per sensor name and residual component (its
        unit squared: rad^2, m^2, (rad/s)^2), overriding the sensor's default (Table II's R),
        e.g. ``{"position": (4e-4, 4e-4, 4e-4)}``.
    rotor_speed_var_rad2_s2 : noise variance of each measured rotor speed ((rad/s)^2); 0: the
        rotor speeds are exact.
    """

    set: str = "paper"
    variance: dict[str, tuple[float, ...]] = field(default_factory=dict)
    rotor_speed_var_rad2_s2: float = 0.0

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


__all__ = ["ConfigError", "PlantConfig", "SensorConfig", "SimConfig", "config_from_mapping", "load_config_file",
           "load_sim_config", "vehicle_control", "with_vehicle"]
