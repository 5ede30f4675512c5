"""The gyro: the body angular rate (rad/s, body) with a bias.

Model ``y = omega_b + b_g`` with ``b_g`` the bias block ``gyro_bias_b`` (body,
:data:`qukf.sensors.imu.GYRO_BIAS`); Jacobian the identity on the rate's and on the bias's
error columns. Every model has ``omega_b``, so the paper mode uses it too. Simulated from the
truth :data:`qukf.sensors.imu.IMU_TRUTH`: ``omega_b + b_g + n``, ``n ~ N(0, 0.015^2 I)`` rad/s
per sample by default. The bias is told apart from the rate by the attitude and the unbiased
rate sensor of the paper's set.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qukf._jit import jit, jit_inline
from qukf.layout import PHYSICAL, StateLayout
from qukf.sensors.base import SensorUnit
from qukf.sensors.imu import GYRO_BIAS, GYRO_NOISE_RAD_S, reading_into

DTYPE = np.dtype([("gyro", np.int64), ("w", np.int64), ("b", np.int64), ("w_err", np.int64), ("b_err", np.int64),
                  ("w_true", np.int64), ("b_true", np.int64)])


@jit_inline
def h_gyro(x: np.ndarray, u: np.ndarray, p: Any, s: Any, out: np.ndarray, o: int) -> None:
    """``out[o : o + 3] = omega_b + b_g``."""
    iw, ib = s.w, s.b
    for k in range(3):
        out[o + k] = x[iw + k] + x[ib + k]


@jit_inline
def H_gyro(x: np.ndarray, u: np.ndarray, p: Any, s: Any, out: np.ndarray, r: int) -> None:
    """Rows ``r : r + 3`` of the Jacobian (zero on entry): the identity on the rate's and the bias's columns."""
    ew, eb = s.w_err, s.b_err
    for k in range(3):
        out[r + k, ew + k] = 1.0
        out[r + k, eb + k] = 1.0


@jit
def simulate_gyro(x_true: np.ndarray, noise: np.ndarray, s: Any, out: np.ndarray, o: int, k: int) -> None:
    """``out[o : o + 3] = omega_b + b_g + noise[k : k + 3]`` from the truth :data:`IMU_TRUTH`."""
    reading_into(x_true, s.w_true, s.b_true, noise, k, out, o)


class Gyro(SensorUnit):
    """The gyro: body rate with a bias, 0.015^2 (rad/s)^2 per sample."""

    name = "gyro"
    ny, m, noise_dim = 3, 3, 3
    unit = "rad/s"
    variance = (GYRO_NOISE_RAD_S**2,) * 3
    measures = None
    reads = ("omega_b", GYRO_BIAS.name)
    requires = ("omega_b",)
    bias_blocks = (GYRO_BIAS,)
    imu = True
    dtype = DTYPE
    h = h_gyro
    H = H_gyro
    simulate = simulate_gyro
    tail_affine = True  # omega_b + b_g: the bias enters as a sum

    @classmethod
    def fields(cls, layout: StateLayout, truth: StateLayout = PHYSICAL) -> dict[str, int]:
        """The offsets of the rate and the bias in the model state, its error state and the truth."""
        for b in cls.reads:
            if b not in layout:
                raise ValueError(f"sensor {cls.name}: the {layout.name} state has no block {b!r} to measure")
        return {"w": layout.offset("omega_b"), "b": layout.offset(GYRO_BIAS.name),
                "w_err": layout.error_offset("omega_b"), "b_err": layout.error_offset(GYRO_BIAS.name),
                "w_true": truth.offset_or("omega_b"), "b_true": truth.offset_or(GYRO_BIAS.name)}


Gyro.register()
