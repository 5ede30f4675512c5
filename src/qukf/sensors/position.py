"""The position sensor: ``r_w`` (m, world) with white noise (SPEC §5; Table II: 1e-4 m^2 per axis)."""

from __future__ import annotations

import numpy as np

from qukf._jit import jit
from qukf.sensors.base import SensorUnit, offsets_dtype


@jit
def h_position(x: np.ndarray, u: np.ndarray, p: object, s: object, out: np.ndarray, o: int) -> None:
    """``out[o : o + 3] = r_w`` of the state ``x``."""
    i = s.r_w  # type: ignore[attr-defined]
    for k in range(3):
        out[o + k] = x[i + k]


@jit
def H_position(x: np.ndarray, u: np.ndarray, p: object, s: object, out: np.ndarray, r: int) -> None:
    """Rows ``r : r + 3`` of the Jacobian: the identity on the position's error columns."""
    e = s.r_w_err  # type: ignore[attr-defined]
    for k in range(3):
        for j in range(out.shape[1]):
            out[r + k, j] = 0.0
        out[r + k, e + k] = 1.0


@jit
def simulate_position(x_true: np.ndarray, noise: np.ndarray, s: object, out: np.ndarray, o: int, k: int) -> None:
    """``out[o : o + 3] = r_true + noise[k : k + 3]`` (m)."""
    i = s.r_w_true  # type: ignore[attr-defined]
    for j in range(3):
        out[o + j] = x_true[i + j] + noise[k + j]


class Position(SensorUnit):
    """The position sensor (SPEC §5): ``r_w``, 1e-4 m^2 per axis."""

    name = "position"
    ny, m, noise_dim = 3, 3, 3
    unit = "m"
    variance = (1e-4, 1e-4, 1e-4)
    measures = "r_w"
    reads = ("r_w",)
    dtype = offsets_dtype("r_w")
    h = h_position
    H = H_position
    simulate = simulate_position


Position.register()
