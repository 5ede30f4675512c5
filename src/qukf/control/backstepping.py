"""Backstepping position loop and the desired attitude.

    e1 = r - r_ref,   e2 = v - (r_ref_dot - K1 e1)
    a  = r_ref_ddot - K1 (v - r_ref_dot) - e1 - K2 e2
    f  = m_s (a + g E_z) - F_h_hat        (world frame, N; F_h_hat only if compensated)
    F_th = f . R(q) E_z                   (thrust along the current body z axis)

With ``V = |e1|^2/2 + |e2|^2/2`` this gives ``V_dot = -K1 |e1|^2 - K2 |e2|^2`` when the thrust
vector is achieved; the error obeys ``e1'' + (K1 + K2) e1' + (1 + K1 K2) e1 = 0``.
The desired attitude points the body z axis along ``f`` and the body x axis as close as
possible to the reference heading ``[cos psi, sin psi, 0]``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from qukf._jit import jit
from qukf.quaternion._kernels import from_matrix_into, rotate3

if TYPE_CHECKING:
    from qukf.control.config import ControlConfig

# Below this thrust magnitude (N) the thrust direction is undefined; the attitude stays level.
MIN_THRUST_N = 1e-9



class BacksteppingParams(NamedTuple):
    """The position loop's gains and the model constants it uses (:func:`backstepping_into`)."""

    k1_1_s: float  # K1
    k2_1_s: float  # K2
    # 1.0: subtract the estimated human force; 0.0: do not (a factor, so that either way the
    # arithmetic is one multiply-add)
    force_compensation: float
    mass_kg: float  # m_s
    gravity_m_s2: float  # g


def backstepping_params(cfg: ControlConfig, mass_kg: float, gravity_m_s2: float) -> BacksteppingParams:
    """The position loop's parameters from resolved gains, the vehicle's mass (kg) and gravity
    (m/s^2)."""
    return BacksteppingParams(float(cfg.backstepping_k1), float(cfg.backstepping_k2),  # type: ignore[arg-type]
                              1.0 if cfg.compensate_force else 0.0, float(mass_kg), float(gravity_m_s2))


@jit
def backstepping_into(r_w: np.ndarray, v_w: np.ndarray, q_wb: np.ndarray, r_ref: np.ndarray,
                      v_ref: np.ndarray, a_ref: np.ndarray, f_h_w: np.ndarray, p: BacksteppingParams,
                      f_out: np.ndarray) -> float:
    """Desired thrust vector ``f_out`` (3, N, world); returns the thrust ``F_th`` (N).

    ``r_w``, ``v_w`` (3,): estimated position and velocity (world); ``q_wb`` (4,): estimated
    attitude; ``r_ref``, ``v_ref``, ``a_ref`` (3,): the admittance reference and its first two
    derivatives; ``f_h_w`` (3,): estimated human force (N, world); ``p`` from
    :func:`backstepping_params`.
    """
    k1 = p.k1_1_s
    k2 = p.k2_1_s
    m = p.mass_kg
    comp = p.force_compensation
    for i in range(3):
        e1 = r_w[i] - r_ref[i]
        dv = v_w[i] - v_ref[i]
        e2 = dv + k1 * e1
        a = a_ref[i] - k1 * dv - e1 - k2 * e2
        f_out[i] = m * a - comp * f_h_w[i]
    f_out[2] += m * p.gravity_m_s2
    bx, by, bz = rotate3(q_wb, 0.0, 0.0, 1.0)
    return f_out[0] * bx + f_out[1] * by + f_out[2] * bz


@jit
def desired_attitude_into(f_w: np.ndarray, psi_rad: float, q_out: np.ndarray) -> None:
    """``q_out`` (4,): body z along ``f_w`` (3,), body x towards the heading ``psi_rad``."""
    n = math.sqrt(f_w[0] * f_w[0] + f_w[1] * f_w[1] + f_w[2] * f_w[2])
    if n < MIN_THRUST_N:
        zx, zy, zz = 0.0, 0.0, 1.0
    else:
        zx, zy, zz = f_w[0] / n, f_w[1] / n, f_w[2] / n
    cx, cy = math.cos(psi_rad), math.sin(psi_rad)
    # y_d = z_d x x_c, normalised; x_d = y_d x z_d.
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx
    ny = math.sqrt(yx * yx + yy * yy + yz * yz)
    if ny < MIN_THRUST_N:  # thrust horizontal along the heading: keep y_d horizontal
        yx, yy, yz, ny = -cy, cx, 0.0, 1.0
    yx, yy, yz = yx / ny, yy / ny, yz / ny
    xx = yy * zz - yz * zy
    xy = yz * zx - yx * zz
    xz = yx * zy - yy * zx
    R = np.empty((3, 3))
    R[0, 0], R[1, 0], R[2, 0] = xx, xy, xz
    R[0, 1], R[1, 1], R[2, 1] = yx, yy, yz
    R[0, 2], R[1, 2], R[2, 2] = zx, zy, zz
    from_matrix_into(R, q_out)
