"""The body-rate sensor: ``omega_b`` (rad/s, body) with white noise (SPEC §5; Table II:
1e-3 (rad/s)^2 per axis)."""

from __future__ import annotations

import numpy as np

from qukf._jit import jit
from qukf.sensors.base import SensorUnit, offsets_dtype


@jit
def h_rate(x: np.ndarray, u: np.ndarray, p: object, s: object, out: np.ndarray, o: int) -> None:
    """``out[o : o + 3] = omega_b`` of the state ``x``."""
    i = s.omega_b  # type: ignore[attr-defined]
    for k in range(3):
        out[o + k] = x[i + k]


@jit
def H_rate(x: np.ndarray, u: np.ndarray, p: object, s: object, out: np.ndarray, r: int) -> None:
    """Rows ``r : r + 3`` of the Jacobian: the identity on the rate's error columns."""
    e = s.omega_b_err  # type: ignore[attr-defined]
    for k in range(3):
        for j in range(out.shape[1]):
            out[r + k, j] = 0.0
        out[r + k, e + k] = 1.0


@jit
def simulate_rate(x_true: np.ndarray, noise: np.ndarray, s: object, out: np.ndarray, o: int, k: int) -> None:
    """``out[o : o + 3] = omega_true + noise[k : k + 3]`` (rad/s)."""
    i = s.omega_b_true  # type: ignore[attr-defined]
    for j in range(3):
        out[o + j] = x_true[i + j] + noise[k + j]


class Rate(SensorUnit):
    """The body-rate sensor (SPEC §5): ``omega_b``, 1e-3 (rad/s)^2 per axis."""

    name = "rate"
    ny, m, noise_dim = 3, 3, 3
    unit = "rad/s"
    variance = (1e-3, 1e-3, 1e-3)
    measures = "omega_b"
    reads = ("omega_b",)
    dtype = offsets_dtype("omega_b")
    h = h_rate
    H = H_rate
    simulate = simulate_rate


Rate.register()
