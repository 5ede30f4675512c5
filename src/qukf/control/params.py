"""The controllers' parameter records: :func:`control_params` turns the gains
(:class:`~qukf.control.config.ControlConfig`) and the vehicle's constants into the named records
the three compiled controllers read (:class:`ControlParams`).

The gains (:mod:`qukf.control.config`) sit below the controllers, which read them; this module
sits above both.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from qukf.control.admittance import AdmittanceParams, admittance_params
from qukf.control.backstepping import BacksteppingParams, backstepping_params
from qukf.control.config import ControlConfig
from qukf.control.fntsmc import FntsmcParams, fntsmc_params


class ControlParams(NamedTuple):
    """The parameter records of the three compiled controllers."""

    admittance: AdmittanceParams
    backstepping: BacksteppingParams
    fntsmc: FntsmcParams


def control_params(
    cfg: ControlConfig, mass_kg: float, gravity_m_s2: float, inertia_kg_m2: np.ndarray
) -> ControlParams:
    """Gains and model constants (the vehicle's mass (kg), gravity (m/s^2), the vehicle's inertia
    J (3, 3; kg m^2)) for the compiled controllers; gains left ``None`` take their defaults
    scaled to the vehicle (:meth:`ControlConfig.resolved`).

    Each controller module owns its record, next to the kernels that read it.
    """
    cfg = cfg.resolved(mass_kg, inertia_kg_m2)
    return ControlParams(
        admittance_params(cfg),
        backstepping_params(cfg, mass_kg, gravity_m_s2),
        fntsmc_params(cfg, inertia_kg_m2),
    )
