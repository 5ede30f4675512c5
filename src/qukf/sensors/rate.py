"""The body-rate sensor: ``omega_b`` (rad/s, body) with white noise (Table II:
1e-3 (rad/s)^2 per axis)."""

from __future__ import annotations

from qukf.sensors.base import DirectSensor
from qukf.sensors.direct import direct_dtype


class Rate(DirectSensor):
    """The body-rate sensor: ``omega_b``, 1e-3 (rad/s)^2 per axis."""

    name = "rate"
    unit = "rad/s"
    variance = (1e-3, 1e-3, 1e-3)
    measures = "omega_b"
    reads = ("omega_b",)
    dtype = direct_dtype("rate")


Rate.register()
