"""The controllers' parameter records: :func:`pack_control_params` turns the gains
(:class:`~qukf.control.config.ControlConfig`) and the vehicle's constants into the packed
float64 arrays the three compiled controllers read (:class:`ControlParams`).

The gains (:mod:`qukf.control.config`) sit below the controllers, which read them; this module
sits above both.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from qukf.control.admittance import pack_admittance_params
from qukf.control.backstepping import pack_backstepping_params
from qukf.control.config import ControlConfig
from qukf.control.fntsmc import pack_fntsmc_params


class ControlParams(NamedTuple):
    """The packed float64 parameter arrays of the three compiled controllers."""

    admittance: np.ndarray  # see qukf.control.admittance.pack_admittance_params
    backstepping: np.ndarray  # see qukf.control.backstepping.pack_backstepping_params
    fntsmc: np.ndarray  # see qukf.control.fntsmc.pack_fntsmc_params


def pack_control_params(
    cfg: ControlConfig, mass_kg: float, gravity_m_s2: float, inertia_kg_m2: np.ndarray
) -> ControlParams:
    """Gains and model constants (the vehicle's mass (kg), gravity (m/s^2), the vehicle's inertia
    J (3, 3; kg m^2)) for the compiled controllers; gains left ``None`` take their defaults
    scaled to the vehicle (:meth:`ControlConfig.resolved`).

    Each controller module owns the layout of its array, next to the kernels that read it
    (numba's on-disk cache does not notice a constant changed in another file).
    """
    cfg = cfg.resolved(mass_kg, inertia_kg_m2)
    return ControlParams(
        pack_admittance_params(cfg),
        pack_backstepping_params(cfg, mass_kg, gravity_m_s2),
        pack_fntsmc_params(cfg, inertia_kg_m2),
    )
