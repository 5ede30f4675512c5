"""A run's configuration: the simulation's (plant, vehicle, sensors, control, duration, start,
seed), the estimators' tuning, the smoothing lag and the initial error, read from one TOML file.

Apart from :mod:`qukf.runs.run`, so that a command that only needs the configuration (a replay,
a live stream) does not import the simulation's loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from qukf import quaternion as qt
from qukf.configio import ConfigError
from qukf.layout import PHYSICAL
from qukf.models.params import EstimatorConfig
from qukf.sim.config import SimConfig, load_config_file

Array = NDArray[np.float64]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class InitialError:
    """How far every estimator starts from the state its first measurement gives
    (:class:`~qukf.runs.run.InitFromFirstMeasurement`; the truth in the loop has none): the attitude turned by
    ``exp(attitude_rad) ⊗ q`` (a rotation vector, rad, world frame, as the attitude sensor's
    noise), the position and the velocity offset (m, m/s, world)."""

    attitude_rad: Vec3 = (0.0, 0.0, 0.0)
    position_m: Vec3 = (0.0, 0.0, 0.0)
    velocity_m_s: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("attitude_rad", "position_m", "velocity_m_s"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ConfigError(f"{name}: must be 3 finite numbers, got {v!r}")

    def applied(self, x0: Array) -> Array:
        """The physical state ``x0`` (19,) offset by this error (a copy)."""
        x = np.array(x0, dtype=np.float64)
        q = PHYSICAL.slice("q_wb")
        x[q] = qt.boxplus(x[q], np.asarray(self.attitude_rad, dtype=np.float64))
        x[PHYSICAL.slice("r_w")] += self.position_m
        x[PHYSICAL.slice("v_w")] += self.velocity_m_s
        return x


@dataclass(frozen=True)
class RunConfig(SimConfig):
    """A whole run: the simulation (plant, vehicle, sensors, control, duration, start, seed) and
    the estimators' tuning, in one TOML file (tables ``[plant]``, ``[sensors]``, ``[control]``,
    ``[estimator]``, ``[initial_error]``, and top-level ``vehicle``, ``duration_s``, ``r0_m``,
    ``seed``)."""

    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    # Fixed-lag smoothing (s): each filter's estimate at t given the samples up to t + lag,
    # reported beside it as <estimator>-smoothed (qukf.runs.smoothed_estimates); None: off.
    smooth_lag_s: float | None = None
    # Every estimator's start offset from its first measurement's state; None: none.
    initial_error: InitialError | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        lag = self.smooth_lag_s
        if lag is not None and not (math.isfinite(lag) and lag >= 0.0):
            raise ConfigError(f"smooth_lag_s: must be a finite number of seconds >= 0, got {lag!r}")


def load_run_config(path: str | Path) -> RunConfig:
    """Read a :class:`RunConfig` from TOML; missing keys keep their defaults (``vehicle`` may name
    a preset or a vehicle file, relative to the run file's folder)."""
    return load_config_file(RunConfig, path)
