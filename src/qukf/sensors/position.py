"""The position sensor: ``r_w`` (m, world) with white noise (Table II: 1e-4 m^2 per axis)."""

from __future__ import annotations

from qukf.sensors.base import DirectSensor
from qukf.sensors.direct import direct_dtype


class Position(DirectSensor):
    """The position sensor: ``r_w``, 1e-4 m^2 per axis."""

    name = "position"
    unit = "m"
    variance = (1e-4, 1e-4, 1e-4)
    measures = "r_w"
    reads = ("r_w",)
    dtype = direct_dtype("position")


Position.register()
