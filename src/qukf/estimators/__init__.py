"""State-and-wrench estimators: (QUKF | EKF) x (model) x (sensor set).

:class:`Estimator` (:mod:`qukf.estimators.estimator`) runs at a fixed rate (``step``) or as
samples arrive (``predict_to``, ``update``). The four named estimators of the paper's study are
``qukf-paper``, ``qukf-coupled``, ``ekf-paper`` and ``ekf-coupled`` (:data:`ESTIMATOR_NAMES`,
built by :func:`make_estimator`). :class:`FixedLagSmoother`
(:mod:`qukf.estimators.smoothing`) follows an estimator and gives its fixed-lag smoothed
estimates. This layer knows nothing of the simulation or of the controllers.
"""

from __future__ import annotations

from collections.abc import Sequence

from numpy.typing import ArrayLike

from qukf.estimators.estimator import (
    FILTER_KINDS,
    Estimator,
    FilterKind,
    initial_state,
    innovation_drift,
    sensor_set,
)
from qukf.estimators.smoothing import FixedLagSmoother
from qukf.models import MODELS, EstimatorConfig, ModelParams
from qukf.sensors import SENSOR_SETS

ESTIMATOR_NAMES: tuple[str, ...] = ("qukf-paper", "qukf-coupled", "ekf-paper", "ekf-coupled")
DEFAULT_SENSORS = "paper"


def parse_name(name: str) -> tuple[FilterKind, str]:
    """``"qukf-coupled" -> ("qukf", "coupled")``; an unknown name raises ``ValueError``."""
    if name not in ESTIMATOR_NAMES:
        raise ValueError(f"unknown estimator {name!r}; known: {list(ESTIMATOR_NAMES)}")
    kind, model = name.split("-", 1)
    return kind, model  # type: ignore[return-value]


def make_estimator(name: str, params: ModelParams, config: EstimatorConfig, x0: ArrayLike,
                   sensors: str | Sequence[str] = DEFAULT_SENSORS, t0: float = 0.0) -> Estimator:
    """The estimator called ``name`` (one of :data:`ESTIMATOR_NAMES`) with the sensor set
    ``sensors`` (a name of :data:`qukf.sensors.SENSOR_SETS` or the units' names), started at
    the physical state ``x0`` (19,) at time ``t0`` (s)."""
    kind, model = parse_name(name)
    units = SENSOR_SETS[sensors] if isinstance(sensors, str) else tuple(sensors)
    return Estimator(kind, MODELS[model], units, params, config, x0, t0=t0, name=name)


__all__ = [
    "DEFAULT_SENSORS",
    "ESTIMATOR_NAMES",
    "FILTER_KINDS",
    "Estimator",
    "FilterKind",
    "FixedLagSmoother",
    "initial_state",
    "innovation_drift",
    "make_estimator",
    "parse_name",
    "sensor_set",
]
