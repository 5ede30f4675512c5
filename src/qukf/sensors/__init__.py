"""Sensor units: each file is one sensor, both ways (how it measures the truth, for the
simulator, and its measurement model with its Jacobian and noise, for the estimators).

* :mod:`qukf.sensors.attitude`, :mod:`qukf.sensors.position`, :mod:`qukf.sensors.rate`: the
  paper's sensor set, sampled every ``T``;
* :mod:`qukf.sensors.accelerometer`, :mod:`qukf.sensors.gyro`: the IMU, sampled at its own
  rate (default 1 kHz), each with a bias that the estimation model carries as a random walk
  (:mod:`qukf.sensors.imu`: their defaults and the truth they measure);
* :mod:`qukf.sensors.base`: what a unit is (:class:`SensorUnit`) and how units make one
  measurement (:class:`SensorSet`).

Sets are named (:data:`SENSOR_SETS`, ``--sensors NAME``): ``paper`` is the paper's attitude,
position and rate; ``paper+imu`` adds the accelerometer and the gyro.
"""

from qukf.sensors.accelerometer import Accelerometer
from qukf.sensors.attitude import Attitude
from qukf.sensors.base import DEFAULT_GATE_PROBABILITY, SensorSet, SensorUnit
from qukf.sensors.gyro import Gyro
from qukf.sensors.position import Position
from qukf.sensors.rate import Rate

# Every unit, by name.
UNITS: dict[str, type[SensorUnit]] = {u.name: u for u in (Attitude, Position, Rate, Accelerometer, Gyro)}
# The named sensor sets (``--sensors NAME``).
SENSOR_SETS: dict[str, tuple[str, ...]] = {"paper": ("attitude", "position", "rate"),
                                           "paper+imu": ("attitude", "position", "rate", "accelerometer", "gyro")}


def check_set(set_name: str) -> tuple[str, ...]:
    """The unit names of the named set, or a ``KeyError`` naming the known sets."""
    try:
        return SENSOR_SETS[set_name]
    except (KeyError, TypeError):
        raise KeyError(f"unknown sensor set {set_name!r}; known: {', '.join(SENSOR_SETS)}") from None


def units_of(set_name: str) -> tuple[type[SensorUnit], ...]:
    """The units of the named set (a ``KeyError`` naming the known sets otherwise)."""
    return tuple(UNITS[n] for n in check_set(set_name))


def pose_units_of(set_name: str) -> tuple[type[SensorUnit], ...]:
    """The units of the named set sampled every ``T`` (not the IMU's)."""
    return tuple(u for u in units_of(set_name) if not u.imu)


def imu_units_of(set_name: str) -> tuple[type[SensorUnit], ...]:
    """The IMU units of the named set (sampled at the IMU's rate), in the set's order."""
    return tuple(u for u in units_of(set_name) if u.imu)


__all__ = ["DEFAULT_GATE_PROBABILITY", "SENSOR_SETS", "UNITS", "Accelerometer", "Attitude", "Gyro", "Position",
           "Rate", "SensorSet", "SensorUnit", "check_set", "imu_units_of", "pose_units_of", "units_of"]
