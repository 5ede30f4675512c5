"""Vehicles as data: any multirotor from a vehicle file (TOML), and the shipped presets.

- :mod:`qukf.vehicles.model`: :class:`Vehicle` and :class:`Rotor` (validated), the
  effectiveness matrix, the allocation (eqs. (19)-(25) with sub-vehicles, minimum-norm rotor
  thrusts without), the hover check;
- :mod:`qukf.vehicles.files`: vehicle files and the presets ``transport`` (the paper's two
  quadrotors on a beam, the default), ``acsl-x8`` and ``jmavsim-quad``.

Plain data: this package imports only :mod:`qukf.configio` and numpy, so that the simulation,
the controllers and the estimators can all read a vehicle.
"""

from qukf.vehicles.files import (
    DEFAULT_VEHICLE,
    TRANSPORT,
    load_vehicle,
    preset,
    preset_names,
    resolve_vehicle,
    vehicle_from_mapping,
)
from qukf.vehicles.model import (
    STANDARD_GRAVITY_M_S2,
    Allocation,
    Rotor,
    SubVehicle,
    Vehicle,
    allocation,
    check_hover,
    describe,
    effectiveness,
    hover_thrusts_n,
    min_norm_matrix,
    rotor_allocation_matrix,
    sub_vehicles,
)

__all__ = [
    "DEFAULT_VEHICLE",
    "STANDARD_GRAVITY_M_S2",
    "TRANSPORT",
    "Allocation",
    "Rotor",
    "SubVehicle",
    "Vehicle",
    "allocation",
    "check_hover",
    "describe",
    "effectiveness",
    "hover_thrusts_n",
    "load_vehicle",
    "min_norm_matrix",
    "preset",
    "preset_names",
    "resolve_vehicle",
    "rotor_allocation_matrix",
    "sub_vehicles",
    "vehicle_from_mapping",
]
