"""Sensor units: each file is one sensor, both ways (how it measures the truth, for the
simulator, and its measurement model with its Jacobian and noise, for the estimators).

* :mod:`qukf.sensors.attitude`, :mod:`qukf.sensors.position`, :mod:`qukf.sensors.rate`: the
  paper's sensor set (SPEC §5);
* :mod:`qukf.sensors.base`: what a unit is (:class:`SensorUnit`) and how units make one
  measurement (:class:`SensorSet`).

Sets are named (:data:`SENSOR_SETS`): ``paper`` is the paper's attitude, position and rate.
"""

from qukf.sensors.attitude import Attitude
from qukf.sensors.base import DEFAULT_GATE_PROBABILITY, SensorSet, SensorUnit
from qukf.sensors.position import Position
from qukf.sensors.rate import Rate

# Every unit, by name.
UNITS: dict[str, type[SensorUnit]] = {u.name: u for u in (Attitude, Position, Rate)}
# The named sensor sets (``--sensors NAME``).
SENSOR_SETS: dict[str, tuple[str, ...]] = {"paper": ("attitude", "position", "rate")}


def units_of(set_name: str) -> tuple[type[SensorUnit], ...]:
    """The units of the named set (a ``KeyError`` naming the known sets otherwise)."""
    try:
        return tuple(UNITS[n] for n in SENSOR_SETS[set_name])
    except KeyError:
        raise KeyError(f"unknown sensor set {set_name!r}; known: {list(SENSOR_SETS)}") from None


__all__ = ["DEFAULT_GATE_PROBABILITY", "SENSOR_SETS", "UNITS", "Attitude", "Position", "Rate", "SensorSet",
           "SensorUnit", "units_of"]
