"""Configuration of the simulated world: plant (SPEC §2), sensors (SPEC §5) and the run.

Each class is a frozen dataclass that validates itself and raises
:class:`qukf.configio.ConfigError` naming the offending field; :func:`load_sim_config` reads a
:class:`SimConfig` from TOML (unknown keys are refused) and :func:`qukf.configio.dump_toml`
writes one back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from qukf.configio import ConfigError, load_toml, nonnegative, positive, require
from qukf.control.config import ControlConfig
from qukf.sim.allocation import configuration_matrix, min_norm_matrix, mixing_matrix

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

# An inertia matrix counts as symmetric when J - J^T is below this (kg m^2), relative to |J|.
SYMMETRY_RTOL = 1e-9


@dataclass(frozen=True)
class PlantConfig:
    """The lumped rigid body (18) and its actuators (Section V-A and SPEC §2 defaults)."""

    # Total mass m_s of both UAVs and the beam (kg).
    mass_kg: float = 3.49
    # Inertia J about the centre of mass, body frame (kg m^2); the beam lies along body y.
    inertia_kg_m2: Mat3 = ((3.227, 0.0, 0.0), (0.0, 0.061, 0.0), (0.0, 0.0, 3.277))
    # Gravity g (m/s^2), along -E_z of the world.
    gravity_m_s2: float = 9.81
    # Beam length L (m); sets the default UAV positions +-L/2 along body y.
    beam_length_m: float = 2.0
    # Sample time T (s) of sensors, estimators and controllers.
    sample_time_s: float = 0.01
    # RK4 substeps per T (the plant integrates at T / rk4_substeps).
    rk4_substeps: int = 10
    # Maximum total thrust of one UAV, u_max (N); each rotor is limited to u_max / 4.
    u_max_n: float = 35.0
    # UAV 1 and UAV 2 positions from the centre of mass, body frame (m); None: [0, +-L/2, 0].
    l1_m: Vec3 | None = None
    l2_m: Vec3 | None = None
    # Rotor arm iota (m): distance from a UAV's centre to each rotor axis.
    rotor_arm_m: float = 0.2
    # Thrust constant k_t (N s^2): rotor thrust f = k_t varpi^2.
    thrust_constant_n_s2: float = 1.0e-5
    # Drag constant k_m (N m s^2): rotor drag moment k_m varpi^2; nu = k_m / k_t.
    drag_constant_n_m_s2: float = 1.6e-7
    # Allocation weights kappa_ij (-) of the cost (23), [u_11..u_14, u_21..u_24].
    allocation_weights: tuple[float, ...] = (1.0,) * 8

    def __post_init__(self) -> None:
        positive(self.mass_kg, "mass_kg")
        J = np.asarray(self.inertia_kg_m2, dtype=float)
        require(J.shape == (3, 3) and bool(np.all(np.isfinite(J))), "inertia_kg_m2",
                "must be a finite 3x3 matrix")
        scale = float(np.max(np.abs(J))) or 1.0
        require(bool(np.all(np.abs(J - J.T) <= SYMMETRY_RTOL * scale)), "inertia_kg_m2",
                f"must be symmetric, got {J.tolist()}")
        require(bool(np.all(np.linalg.eigvalsh(J) > 0.0)), "inertia_kg_m2",
                f"must be positive definite, got eigenvalues {np.linalg.eigvalsh(J).tolist()}")
        positive(self.gravity_m_s2, "gravity_m_s2")
        positive(self.beam_length_m, "beam_length_m")
        positive(self.sample_time_s, "sample_time_s")
        require(self.rk4_substeps >= 1, "rk4_substeps", f"must be >= 1, got {self.rk4_substeps}")
        positive(self.u_max_n, "u_max_n")
        for name in ("l1_m", "l2_m"):
            v = getattr(self, name)
            require(v is None or all(math.isfinite(c) for c in v), name, f"must be finite, got {v!r}")
        positive(self.rotor_arm_m, "rotor_arm_m")
        positive(self.thrust_constant_n_s2, "thrust_constant_n_s2")
        positive(self.drag_constant_n_m_s2, "drag_constant_n_m_s2")
        require(len(self.allocation_weights) == 8, "allocation_weights",
                f"must have 8 elements, got {len(self.allocation_weights)}")
        for i, k in enumerate(self.allocation_weights):
            positive(k, f"allocation_weights[{i}]")
        weight_n = self.mass_kg * self.gravity_m_s2
        require(8 * self.rotor_limit_n > weight_n, "u_max_n",
                f"rotor limit below hover thrust: 8 rotors x u_max/4 = {8 * self.rotor_limit_n:g} N "
                f"cannot lift m g = {weight_n:g} N")
        f_hover = self.hover_rotor_thrusts_n()
        require(bool(np.all(f_hover < self.rotor_limit_n)), "u_max_n",
                f"rotor limit below hover thrust: u_max/4 = {self.rotor_limit_n:g} N, but hovering "
                f"needs up to {float(np.max(f_hover)):g} N on one rotor")

    @property
    def l1(self) -> Vec3:
        """UAV 1 position from the centre of mass, body frame (m)."""
        return self.l1_m if self.l1_m is not None else (0.0, 0.5 * self.beam_length_m, 0.0)

    @property
    def l2(self) -> Vec3:
        """UAV 2 position from the centre of mass, body frame (m)."""
        return self.l2_m if self.l2_m is not None else (0.0, -0.5 * self.beam_length_m, 0.0)

    @property
    def rotor_limit_n(self) -> float:
        """Per-rotor thrust limit u_max / 4 (N)."""
        return 0.25 * self.u_max_n

    @property
    def inertia(self) -> np.ndarray:
        """J (3, 3) as an array (kg m^2, body frame)."""
        return np.asarray(self.inertia_kg_m2, dtype=float)

    def hover_rotor_thrusts_n(self) -> np.ndarray:
        """Rotor thrusts (8, N) that the allocation asks for to hover level: [m g, 0, 0, 0]."""
        C = configuration_matrix(np.asarray(self.l1), np.asarray(self.l2))
        B = min_norm_matrix(C, np.asarray(self.allocation_weights))
        unmix = np.linalg.inv(mixing_matrix(self.rotor_arm_m,
                                            self.drag_constant_n_m_s2 / self.thrust_constant_n_s2))
        u_c = B @ np.array([self.mass_kg * self.gravity_m_s2, 0.0, 0.0, 0.0])
        return np.asarray((unmix @ u_c.reshape(2, 4).T).T.reshape(8))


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
    control: ControlConfig = field(default_factory=ControlConfig)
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

    @property
    def n_steps(self) -> int:
        """Number of control steps N = round(duration / T)."""
        return round(self.duration_s / self.plant.sample_time_s)


def load_sim_config(path: str | Path) -> SimConfig:
    """Read a :class:`SimConfig` from TOML; missing keys keep their defaults."""
    return load_toml(SimConfig, path)


__all__ = ["ConfigError", "PlantConfig", "SensorConfig", "SimConfig", "load_sim_config"]
