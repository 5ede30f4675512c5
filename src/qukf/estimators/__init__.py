"""State-and-wrench estimators: (QUKF | EKF) x (model) x (sensor set).

:class:`Estimator` (:mod:`qukf.estimators.estimator`) runs at a fixed rate (``step``) or as
samples arrive (``predict_to``, ``update``). The four named estimators of the paper's study are
``qukf-paper``, ``qukf-coupled``, ``ekf-paper`` and ``ekf-coupled`` (:data:`ESTIMATOR_NAMES`,
built by :func:`make_estimator`). :class:`FixedLagSmoother`
(:mod:`qukf.estimators.fixed_lag`) follows an estimator and gives its fixed-lag smoothed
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
    model_for,
    resolve_units,
    sensor_set,
)
from qukf.estimators.fixed_lag import FixedLagSmoother
from qukf.models import MODELS, EstimatorConfig, ModelParams
from qukf.names import ESTIMATOR_NAMES
from qukf.sensors import UNITS, check_set

DEFAULT_SENSORS = "paper"


def units_for(model: str, sensors: str) -> tuple[str, ...]:
    """The units of the named sensor set that the model ``model`` (``"paper"``, ``"coupled"``)
    fuses: all of them, except those its state cannot use. The paper model skips the
    accelerometer: its velocity model (40) has no human force, whose effect is what an
    accelerometer reads (see :mod:`qukf.sensors.accelerometer`); it keeps the gyro. An
    unknown set raises ``ValueError`` naming the known ones."""
    try:
        names = check_set(sensors)
    except KeyError as exc:
        raise ValueError(str(exc).strip("'\"")) from None
    layout = MODELS[model].layout
    return tuple(n for n in names if UNITS[n].usable_on(layout))


def parse_name(name: str) -> tuple[FilterKind, str]:
    """``"qukf-coupled" -> ("qukf", "coupled")``; an unknown name raises ``ValueError``."""
    if name not in ESTIMATOR_NAMES:
        raise ValueError(f"unknown estimator {name!r}; known: {list(ESTIMATOR_NAMES)}")
    kind, model = name.split("-", 1)
    return kind, model  # type: ignore[return-value]


def make_estimator(name: str, params: ModelParams, config: EstimatorConfig, x0: ArrayLike,
                   sensors: str | Sequence[str] = DEFAULT_SENSORS, t0: float = 0.0) -> Estimator:
    """The estimator called ``name`` (one of :data:`ESTIMATOR_NAMES`) with the sensor set
    ``sensors`` (a name of :data:`qukf.sensors.SENSOR_SETS`, whose units the model can use
    (:func:`units_for`), or the units' names), started at the physical state ``x0`` (19,) at
    time ``t0`` (s). With an IMU the model carries its biases (:func:`model_for`)."""
    kind, model = parse_name(name)
    units = units_for(model, sensors) if isinstance(sensors, str) else tuple(sensors)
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
    "model_for",
    "parse_name",
    "resolve_units",
    "sensor_set",
    "units_for",
]
