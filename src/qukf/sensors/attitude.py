"""The attitude sensor: the unit quaternion ``q_wb`` itself, with a left rotation-vector noise.

Measurement ``y = q_wb`` (4,), residual ``y ⊖ h(x) = log(y ⊗ h(x)^-1)`` (3, rad; eq. (58)),
simulated as ``y = exp(n) ⊗ q_true``, ``n ~ N(0, var I_3)``. Table II's variance:
1e-4 rad^2 per axis.
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit, jit_inline
from qukf.quaternion._kernels import boxplus4
from qukf.sensors.base import SensorUnit, offsets_dtype


@jit_inline
def h_attitude(x: np.ndarray, u: np.ndarray, p: object, s: object, out: np.ndarray, o: int) -> None:
    """``out[o : o + 4] = q_wb`` of the state ``x``."""
    i = s.q_wb  # type: ignore[attr-defined]
    for k in range(4):
        out[o + k] = x[i + k]


@jit_inline
def H_attitude(x: np.ndarray, u: np.ndarray, p: object, s: object, out: np.ndarray, r: int) -> None:
    """Rows ``r : r + 3`` of the Jacobian (zero on entry): the identity on the attitude's error columns (the
    residual is the rotation vector of the left perturbation itself)."""
    e = s.q_wb_err  # type: ignore[attr-defined]
    for k in range(3):
        out[r + k, e + k] = 1.0


@jit
def simulate_attitude(x_true: np.ndarray, noise: np.ndarray, s: object, out: np.ndarray, o: int, k: int) -> None:
    """``out[o : o + 4] = exp(n) ⊗ q_true`` with ``n = noise[k : k + 3]`` (rad)."""
    i = s.q_wb_true  # type: ignore[attr-defined]
    w, qx, qy, qz = boxplus4(x_true[i], x_true[i + 1], x_true[i + 2], x_true[i + 3], noise[k], noise[k + 1],
                             noise[k + 2])
    out[o], out[o + 1], out[o + 2], out[o + 3] = w, qx, qy, qz


class Attitude(SensorUnit):
    """The attitude sensor: ``q_wb``, 1e-4 rad^2 per axis."""

    name = "attitude"
    ny, m, nqy, noise_dim = 4, 3, 1, 3
    unit = "rad"
    variance = (1e-4, 1e-4, 1e-4)
    measures = "q_wb"
    reads = ("q_wb",)
    dtype = offsets_dtype("q_wb")
    h = h_attitude
    H = H_attitude
    simulate = simulate_attitude
    tail_affine = True  # it reads q_wb alone, which no linear tail holds


Attitude.register()
