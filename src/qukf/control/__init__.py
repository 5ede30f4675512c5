"""Controllers of the aerial transport system: admittance outer loop, backstepping
position loop, FNTSMC attitude loop. Compiled kernels on named parameter records
(:mod:`qukf.control.params`); see :mod:`qukf.control.config` for the gains.

This package never imports the estimator layer (``qukf.filters``, ``qukf.estimators``,
``qukf.models``): the controllers see only arrays of estimates.
"""

from qukf.control.admittance import (
    N_REF,
    admittance_accel_into,
    admittance_advance,
    initial_reference,
    reference_response,
)
from qukf.control.backstepping import backstepping_into, desired_attitude_into
from qukf.control.config import ControlConfig
from qukf.control.fntsmc import fntsmc_into
from qukf.control.params import ControlParams, control_params

__all__ = [
    "N_REF",
    "ControlConfig",
    "ControlParams",
    "admittance_accel_into",
    "admittance_advance",
    "backstepping_into",
    "control_params",
    "desired_attitude_into",
    "fntsmc_into",
    "initial_reference",
    "reference_response",
]
