"""Attitude loop: fast nonsingular terminal sliding-mode control (FNTSMC).

    q_e = q_d^-1 ⊗ q  (flipped to w >= 0),  e = vector part of q_e,  omega_e = omega - omega_d
    s = omega_e + lambda1 e + lambda2 sig(e)^gamma1,            1 < gamma1 < 2
    s_dot = -k1 s - k2 sig(s)^rho,                                0 < rho < 1
    J omega_dot = U_tau - omega x J omega + M_h_hat   solved for U_tau

with ``sig(x)^a = |x|^a sign(x)`` element-wise. ``gamma1 > 1`` keeps the derivative of the
surface, ``gamma1 |e|^(gamma1-1) e_dot``, bounded at ``e = 0`` (nonsingular).

The error kinematics are ``e_dot = 1/2 (w_e omega_e + e x omega_e)`` (from
``q_e_dot = 1/2 q_e ⊗ [0, omega_e]``). The desired rate ``omega_d`` is the reference yaw rate
about world z, expressed in the body frame: ``omega_d = R(q)^T E_z psi_dot``; its derivative
``R^T E_z psi_ddot - omega x omega_d`` is fed forward. The slow tilt rate of the desired
attitude is left to the feedback (differentiating it would amplify estimation noise).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from qukf._jit import jit
from qukf.quaternion._kernels import mul4

if TYPE_CHECKING:
    from qukf.control.config import ControlConfig



class FntsmcParams(NamedTuple):
    """The attitude loop's gains and the inertia it uses (:func:`fntsmc_into`)."""

    lambda1: np.ndarray  # (3,) per body axis
    lambda2: np.ndarray  # (3,)
    k1: np.ndarray  # (3,)
    k2: np.ndarray  # (3,)
    gamma1: float
    rho: float
    # 1.0: subtract the estimated human torque; 0.0: do not (a factor, as in the position loop)
    torque_compensation: float
    J: np.ndarray  # (9,) kg m^2, row-major, body frame


def _axes(v: object) -> np.ndarray:
    return np.array(v, dtype=np.float64)


def fntsmc_params(cfg: ControlConfig, inertia_kg_m2: np.ndarray) -> FntsmcParams:
    """The attitude loop's parameters from resolved gains and the inertia (3, 3; kg m^2)."""
    return FntsmcParams(_axes(cfg.fntsmc_lambda1), _axes(cfg.fntsmc_lambda2), _axes(cfg.fntsmc_k1),
                        _axes(cfg.fntsmc_k2), float(cfg.fntsmc_gamma1), float(cfg.fntsmc_rho),  # type: ignore[arg-type]
                        1.0 if cfg.compensate_torque else 0.0,
                        np.ascontiguousarray(np.asarray(inertia_kg_m2, dtype=np.float64).reshape(9)))


@jit
def sig(x: float, a: float) -> float:
    """``|x|^a sign(x)``."""
    if x > 0.0:
        return x**a
    if x < 0.0:
        return -((-x) ** a)
    return 0.0


@jit
def error_quaternion(q_d: np.ndarray, q_wb: np.ndarray) -> tuple[float, float, float, float]:
    """``q_e = q_d^-1 ⊗ q`` flipped to ``w >= 0`` (the shorter way round)."""
    w, x, y, z = mul4(q_d[0], -q_d[1], -q_d[2], -q_d[3], q_wb[0], q_wb[1], q_wb[2], q_wb[3])
    if w < 0.0:
        return -w, -x, -y, -z
    return w, x, y, z


@jit
def fntsmc_into(q_wb: np.ndarray, omega_b: np.ndarray, q_d: np.ndarray, psi_dot: float,
                psi_ddot: float, m_h_b: np.ndarray, p: FntsmcParams, u_tau_out: np.ndarray) -> None:
    """Control moments ``u_tau_out`` (3, N m, body) that track the desired attitude ``q_d`` (4,).

    ``q_wb`` (4,), ``omega_b`` (3, rad/s): estimated attitude and body rate; ``psi_dot``,
    ``psi_ddot``: reference yaw rate and acceleration (rad/s, rad/s^2); ``m_h_b`` (3, N m):
    estimated human torque (body), subtracted when compensation is on.
    """
    ew, ex, ey, ez = error_quaternion(q_d, q_wb)
    w, x, y, z = q_wb[0], q_wb[1], q_wb[2], q_wb[3]
    # R(q)^T E_z: the world z axis in the body frame (third row of R).
    zb0 = 2.0 * (x * z - w * y)
    zb1 = 2.0 * (y * z + w * x)
    zb2 = 1.0 - 2.0 * (x * x + y * y)
    om = omega_b
    od = np.empty(3)
    od[0], od[1], od[2] = psi_dot * zb0, psi_dot * zb1, psi_dot * zb2
    od_dot = np.empty(3)
    od_dot[0] = psi_ddot * zb0 - (om[1] * od[2] - om[2] * od[1])
    od_dot[1] = psi_ddot * zb1 - (om[2] * od[0] - om[0] * od[2])
    od_dot[2] = psi_ddot * zb2 - (om[0] * od[1] - om[1] * od[0])
    oe0, oe1, oe2 = om[0] - od[0], om[1] - od[1], om[2] - od[2]
    e = np.empty(3)
    e[0], e[1], e[2] = ex, ey, ez
    e_dot = np.empty(3)
    e_dot[0] = 0.5 * (ew * oe0 + ey * oe2 - ez * oe1)
    e_dot[1] = 0.5 * (ew * oe1 + ez * oe0 - ex * oe2)
    e_dot[2] = 0.5 * (ew * oe2 + ex * oe1 - ey * oe0)
    oe = np.empty(3)
    oe[0], oe[1], oe[2] = oe0, oe1, oe2
    g1, rho = p.gamma1, p.rho
    alpha = np.empty(3)
    for i in range(3):
        l1, l2 = p.lambda1[i], p.lambda2[i]
        s = oe[i] + l1 * e[i] + l2 * sig(e[i], g1)
        de = l1 * e_dot[i] + l2 * g1 * abs(e[i]) ** (g1 - 1.0) * e_dot[i]
        alpha[i] = od_dot[i] - de - p.k1[i] * s - p.k2[i] * sig(s, rho)
    J = p.J
    h0 = J[0] * om[0] + J[1] * om[1] + J[2] * om[2]
    h1 = J[3] * om[0] + J[4] * om[1] + J[5] * om[2]
    h2 = J[6] * om[0] + J[7] * om[1] + J[8] * om[2]
    comp = p.torque_compensation
    # U_tau = J alpha + omega x J omega - M_h_hat
    u_tau_out[0] = J[0] * alpha[0] + J[1] * alpha[1] + J[2] * alpha[2] + (om[1] * h2 - om[2] * h1)
    u_tau_out[1] = J[3] * alpha[0] + J[4] * alpha[1] + J[5] * alpha[2] + (om[2] * h0 - om[0] * h2)
    u_tau_out[2] = J[6] * alpha[0] + J[7] * alpha[1] + J[8] * alpha[2] + (om[0] * h1 - om[1] * h0)
    for i in range(3):
        u_tau_out[i] -= comp * m_h_b[i]
