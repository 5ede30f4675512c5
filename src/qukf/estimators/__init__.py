"""State-and-wrench estimators for the control loop: (QUKF | EKF) x (paper | coupled model)."""

from qukf.estimators.wrench import (
    ESTIMATOR_NAMES,
    WrenchEstimator,
    initial_state_from_measurement,
    make_estimator,
    parse_name,
)

__all__ = [
    "ESTIMATOR_NAMES",
    "WrenchEstimator",
    "initial_state_from_measurement",
    "make_estimator",
    "parse_name",
]
