"""Estimation models of the payload-transport system, shared by the QUKF and the EKF.

State (19 numbers) ``x = [q_wb (4), r_w (3), v_w (3), omega_b (3), w (6)]``:

* ``q_wb`` unit quaternion, scalar first, rotating body vectors into the world (SPEC §1);
* ``r_w`` position (m) and ``v_w`` velocity (m/s) of the centre of mass, world frame;
* ``omega_b`` body angular rate (rad/s), body frame;
* ``w`` the wrench states: the observer's ``Upsilon`` (N, N m) in the **paper** mode (SPEC §7,
  eqs. (32)-(36), (40)), or ``[F_h (N, world), M_h (N m, body)]`` in the **coupled** mode
  (SPEC §7b), where the wrench is a random walk that drives ``v_dot`` and ``omega_dot``.

Error state (18 numbers, where covariances live): ``[phi (3), dr, dv, domega, dw]`` with the
left perturbation ``q = exp(phi) ⊗ q_hat`` (eq. (12)) and ``+`` on the rest. The paper appends
a constant ``1`` to the state (N = 20) only to write the discretisation as one matrix
exponential, eqs. (41)-(42). That entry has zero variance, so with it the covariance would be
singular; it is left out of the state and of the covariance here, and the affine terms it
carries are written out explicitly.

Input ``u = [F_b (3, N, body), M_b (3, N m, body)]`` (6,): the rotors' body wrench, held over the step.
Measurement ``y = [q_wb (4), r_w (3), omega_b (3)]`` (10,), residual ``y ⊖ h(x)`` (9,) (eq. (58)).

Discretisation over ``T`` (eq. (42), SPEC §7), everything evaluated at the start of the step:

* ``q_k = q ⊗ exp(omega T) = exp(1/2 Xi(omega) T) q``, exact for constant ``omega``;
* ``a = R(q) F_b / m - g E_z (+ F_h / m)``, ``r_k = r + T v + T^2/2 a``, ``v_k = v + T a``;
* ``omega_k = omega + T J^-1 (M_b - omega x J omega (+ M_h))``;
* paper: ``Upsilon_k = E Upsilon + (I - E)(G + W u - Gamma)`` with ``E = expm(-A T)``,
  ``A = delta M^-1``, the exact solution of ``Upsilon_dot = A (-Upsilon + G + W u - Gamma)``
  (eq. (35)) for inputs held over the step. An explicit Euler step would diverge: on the pitch
  axis ``T A = 0.01 * 72 / 0.061 = 11.8``. ``E`` is computed once, when the parameters are
  packed, from the eigen-decomposition of ``J``; it is exact for a full (non-diagonal) ``J``;
* coupled: ``w_k = w``.

All parameters travel in one float64 array ``args`` built by :func:`pack_args`; the compiled
functions read it by the ``A_*`` offsets below. One definition per mode serves both filters:
``f_transport``/``h_pose_rate`` for the UKF, plus ``F_transport``/``H_pose_rate`` for the EKF.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import jit
from qukf.models.params import MODES, EstimatorConfig, Mode, ModelParams
from qukf.quaternion._kernels import exp3, mul4, rotate3

Array = NDArray[np.float64]

# Sizes: state, error state, input, measurement, measurement residual, wrench.
NX = 19
NE = 18
NU = 6
NY = 10
NR = 9
NW = 6

# Layout of the state x (19,) and of the error state (18,), for Python-level slicing.
X_Q = slice(0, 4)
X_R = slice(4, 7)
X_V = slice(7, 10)
X_OMEGA = slice(10, 13)
X_W = slice(13, 19)
E_ROT = slice(0, 3)
E_R = slice(3, 6)
E_V = slice(6, 9)
E_OMEGA = slice(9, 12)
E_W = slice(12, 18)

# Offsets into the packed parameter array (see pack_args).
A_MASS = 0  # m_s, kg
A_G = 1  # g, m/s^2
A_T = 2  # T, s
A_DELTA = 3  # delta, observer gain (paper mode)
A_MODE = 4  # MODE_PAPER or MODE_COUPLED
A_J = 5  # J (3x3 row-major), kg m^2
A_JINV = 14  # J^-1 (3x3 row-major)
A_EF = 23  # exp(-delta T / m_s): force block of E = expm(-A T)
A_EM = 24  # expm(-delta J^-1 T) (3x3 row-major): torque block of E
N_ARGS = A_EM + 9

MODE_PAPER = 0.0
MODE_COUPLED = 1.0
MODE_FLAGS: dict[Mode, float] = {"paper": MODE_PAPER, "coupled": MODE_COUPLED}

# Below this |omega T| (rad) the SO(3) Jacobian uses its series; the first dropped term is
# a^6 / 40320 ~ 2.5e-17, while the closed form loses digits to cancellation there.
SMALL_ANGLE_JACOBIAN_RAD = 1e-2


def upsilon_transition(params: ModelParams, delta: float) -> Array:
    """``E = expm(-A T)`` (6, 6), ``A = delta M^-1``, ``M = blkdiag(m_s I_3, J)`` (eq. (36)).

    ``E`` is block diagonal: ``exp(-delta T / m_s) I_3`` for the force part and
    ``expm(-delta J^-1 T)`` for the torque part (element-wise only for a diagonal ``J``).
    """
    E = np.zeros((6, 6))
    E[:3, :3] = math.exp(-delta * params.T / params.mass_kg) * np.eye(3)
    # J is symmetric positive definite (ModelParams checks it), so J = V diag(lam) V^T with V
    # orthogonal and expm(-delta T J^-1) = V diag(exp(-delta T / lam)) V^T exactly: no general
    # matrix exponential (and no scipy.linalg import) needed.
    J = np.asarray(params.J, dtype=np.float64)
    lam, V = np.linalg.eigh(0.5 * (J + J.T))
    E[3:, 3:] = (V * np.exp(-delta * params.T / lam)) @ V.T
    return E


def pack_args(params: ModelParams, config: EstimatorConfig, mode: Mode) -> Array:
    """All parameters of one model mode as the float64 array (N_ARGS,) the compiled code reads."""
    if mode not in MODE_FLAGS:
        raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
    J = params.J
    E = upsilon_transition(params, config.delta)
    args = np.zeros(N_ARGS)
    args[A_MASS] = params.mass_kg
    args[A_G] = params.g
    args[A_T] = params.T
    args[A_DELTA] = config.delta
    args[A_MODE] = MODE_FLAGS[mode]
    args[A_J : A_J + 9] = J.ravel()
    args[A_JINV : A_JINV + 9] = np.linalg.inv(J).ravel()
    args[A_EF] = E[0, 0]
    args[A_EM : A_EM + 9] = E[3:, 3:].ravel()
    return args


def mode_of(args: Array) -> Mode:
    """The mode an ``args`` array was packed for."""
    return "coupled" if args[A_MODE] == MODE_COUPLED else "paper"


@jit
def _mv3(args: np.ndarray, base: int, a: float, b: float, c: float) -> tuple[float, float, float]:
    """``M v`` for the 3x3 matrix stored row-major at ``args[base : base + 9]``."""
    return (
        args[base] * a + args[base + 1] * b + args[base + 2] * c,
        args[base + 3] * a + args[base + 4] * b + args[base + 5] * c,
        args[base + 6] * a + args[base + 7] * b + args[base + 8] * c,
    )


@jit
def _cross(ax: float, ay: float, az: float, bx: float, by: float, bz: float) -> tuple[float, float, float]:
    """``a x b``."""
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@jit
def _gyroscopic(x: np.ndarray, args: np.ndarray) -> tuple[float, float, float]:
    """``omega x J omega`` (N m, body) at the state ``x``."""
    wx, wy, wz = x[10], x[11], x[12]
    jx, jy, jz = _mv3(args, A_J, wx, wy, wz)
    return _cross(wx, wy, wz, jx, jy, jz)


@jit
def f_transport(x: np.ndarray, u: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
    """One step of the process model (eqs. (40)-(42), SPEC §7 / §7b), ``x`` (19,) -> ``out`` (19,).

    ``u = [F_b, M_b]`` (6,) held over ``T``; ``args`` from :func:`pack_args` selects the
    mode. ``out`` must not alias ``x``. See the module docstring for the discretisation.
    """
    m, g, T = args[A_MASS], args[A_G], args[A_T]
    coupled = args[A_MODE] == MODE_COUPLED
    wx, wy, wz = x[10], x[11], x[12]
    # Attitude: q ⊗ exp(omega T), renormalised against round-off.
    ew, ex, ey, ez = exp3(wx * T, wy * T, wz * T)
    qw, qx, qy, qz = mul4(x[0], x[1], x[2], x[3], ew, ex, ey, ez)
    inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    out[0], out[1], out[2], out[3] = qw * inv, qx * inv, qy * inv, qz * inv
    # Translation: the rotors' force R(q) F_b in the world, constant acceleration over the step.
    bx, by, bz = rotate3(x[0:4], u[0], u[1], u[2])
    ax, ay, az = bx / m, by / m, bz / m - g
    # Rotation: body torque M_b - omega x J omega.
    cx, cy, cz = _gyroscopic(x, args)
    tx, ty, tz = u[3] - cx, u[4] - cy, u[5] - cz
    if coupled:
        ax += x[13] / m
        ay += x[14] / m
        az += x[15] / m
        tx += x[16]
        ty += x[17]
        tz += x[18]
    dwx, dwy, dwz = _mv3(args, A_JINV, tx, ty, tz)
    h2 = 0.5 * T * T
    out[4] = x[4] + T * x[7] + h2 * ax
    out[5] = x[5] + T * x[8] + h2 * ay
    out[6] = x[6] + T * x[9] + h2 * az
    out[7] = x[7] + T * ax
    out[8] = x[8] + T * ay
    out[9] = x[9] + T * az
    out[10] = wx + T * dwx
    out[11] = wy + T * dwy
    out[12] = wz + T * dwz
    if coupled:
        for i in range(13, 19):
            out[i] = x[i]
        return
    # Paper mode: Upsilon_k = E Upsilon + (I - E) c with c = G + W u - Gamma (eq. (35)):
    # force part  c_F = m g E_z - R(q) F_b - delta v,
    # torque part c_M = omega x J omega - M_b - delta omega.
    delta = args[A_DELTA]
    eF = args[A_EF]
    out[13] = eF * x[13] + (1.0 - eF) * (-bx - delta * x[7])
    out[14] = eF * x[14] + (1.0 - eF) * (-by - delta * x[8])
    out[15] = eF * x[15] + (1.0 - eF) * (m * g - bz - delta * x[9])
    mx, my, mz = cx - u[3] - delta * wx, cy - u[4] - delta * wy, cz - u[5] - delta * wz
    # E_M Upsilon_M + (I - E_M) c_M = c_M + E_M (Upsilon_M - c_M).
    px, py, pz = _mv3(args, A_EM, x[16] - mx, x[17] - my, x[18] - mz)
    out[16] = mx + px
    out[17] = my + py
    out[18] = mz + pz


@jit
def h_pose_rate(x: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
    """Measurement model (eq. (57)): ``out = [q_wb, r_w, omega_b]`` (10,) from ``x`` (19,)."""
    for i in range(7):
        out[i] = x[i]
    for i in range(3):
        out[7 + i] = x[10 + i]


@jit
def wrench_from_state(x: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
    """The estimated human wrench ``[F_h (N, world), M_h (N m, body)]`` (6,) from ``x`` (19,).

    Paper mode: ``tau_h_hat = Upsilon + Gamma = Upsilon + delta [v, omega]`` (eq. (35));
    coupled mode: the wrench states themselves.
    """
    if args[A_MODE] == MODE_COUPLED:
        for i in range(6):
            out[i] = x[13 + i]
    else:
        delta = args[A_DELTA]
        for i in range(6):
            out[i] = x[13 + i] + delta * x[7 + i]


# A 3x3 matrix as nine floats, row-major, so that the Jacobian helpers allocate nothing.
Mat3 = tuple[float, float, float, float, float, float, float, float, float]


@jit
def _so3_jacobian_coefficients(a2: float) -> tuple[float, float]:
    """``((1 - cos a)/a^2, (a - sin a)/a^3)`` at ``a^2 = |theta|^2``, by series for small ``a``."""
    a = math.sqrt(a2)
    if a < SMALL_ANGLE_JACOBIAN_RAD:
        return 0.5 - a2 / 24.0 + a2 * a2 / 720.0, 1.0 / 6.0 - a2 / 120.0 + a2 * a2 / 5040.0
    return (1.0 - math.cos(a)) / a2, (a - math.sin(a)) / (a2 * a)


@jit
def so3_right_jacobian_into(tx: float, ty: float, tz: float, out: np.ndarray) -> None:
    """Right Jacobian of SO(3) at the rotation vector ``theta`` (rad), into ``out`` (3, 3).

    ``J_r = I - (1 - cos a)/a^2 [theta]x + (a - sin a)/a^3 [theta]x^2``, ``a = |theta|``, so
    that ``exp(theta + d) = exp(theta) ⊗ exp(J_r d)`` to first order in ``d``.
    """
    a2 = tx * tx + ty * ty + tz * tz
    b, c = _so3_jacobian_coefficients(a2)
    # [t]x^2 = t t^T - a^2 I.
    t = (tx, ty, tz)
    for i in range(3):
        for j in range(3):
            out[i, j] = c * t[i] * t[j]
        out[i, i] += 1.0 - c * a2
    out[0, 1] += b * tz
    out[0, 2] -= b * ty
    out[1, 0] -= b * tz
    out[1, 2] += b * tx
    out[2, 0] += b * ty
    out[2, 1] -= b * tx


@jit
def _add_skew(out: np.ndarray, r0: int, c0: int, s: float, vx: float, vy: float, vz: float) -> None:
    """``out[r0:r0+3, c0:c0+3] += s [v]x``."""
    out[r0, c0 + 1] -= s * vz
    out[r0, c0 + 2] += s * vy
    out[r0 + 1, c0] += s * vz
    out[r0 + 1, c0 + 2] -= s * vx
    out[r0 + 2, c0] -= s * vy
    out[r0 + 2, c0 + 1] += s * vx


@jit
def _gyroscopic_jacobian(x: np.ndarray, args: np.ndarray) -> Mat3:
    """``d (omega x J omega) / d omega = [omega]x J - [J omega]x`` (3, 3), as nine floats."""
    wx, wy, wz = x[10], x[11], x[12]
    # Column j of [omega]x J is omega x J[:, j].
    c00, c10, c20 = _cross(wx, wy, wz, args[A_J], args[A_J + 3], args[A_J + 6])
    c01, c11, c21 = _cross(wx, wy, wz, args[A_J + 1], args[A_J + 4], args[A_J + 7])
    c02, c12, c22 = _cross(wx, wy, wz, args[A_J + 2], args[A_J + 5], args[A_J + 8])
    jx, jy, jz = _mv3(args, A_J, wx, wy, wz)
    return (c00, c01 + jz, c02 - jy,
            c10 - jz, c11, c12 + jx,
            c20 + jy, c21 - jx, c22)


@jit
def _add_product3(out: np.ndarray, r0: int, c0: int, s: float, args: np.ndarray, base: int, m: Mat3) -> None:
    """``out[r0:r0+3, c0:c0+3] += s A m``, ``A`` the 3x3 matrix row-major at ``args[base : base + 9]``."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    for i in range(3):
        a0, a1, a2 = args[base + 3 * i], args[base + 3 * i + 1], args[base + 3 * i + 2]
        out[r0 + i, c0] += s * (a0 * m00 + a1 * m10 + a2 * m20)
        out[r0 + i, c0 + 1] += s * (a0 * m01 + a1 * m11 + a2 * m21)
        out[r0 + i, c0 + 2] += s * (a0 * m02 + a1 * m12 + a2 * m22)


@jit
def _set_column3(out: np.ndarray, r0: int, c: int, s: float, vx: float, vy: float, vz: float) -> None:
    """``out[r0:r0+3, c] = s v``."""
    out[r0, c] = s * vx
    out[r0 + 1, c] = s * vy
    out[r0 + 2, c] = s * vz


@jit
def _set_block3(out: np.ndarray, r0: int, c0: int, m: Mat3) -> None:
    """``out[r0:r0+3, c0:c0+3] = m``."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    _set_column3(out, r0, c0, 1.0, m00, m10, m20)
    _set_column3(out, r0, c0 + 1, 1.0, m01, m11, m21)
    _set_column3(out, r0, c0 + 2, 1.0, m02, m12, m22)


@jit
def F_transport(x: np.ndarray, u: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
    """Error-state Jacobian of :func:`f_transport`, ``d (f(x ⊕ dx) ⊖ f(x)) / d dx`` (18, 18).

    With the left perturbation ``q = exp(phi) ⊗ q_hat`` and ``b = R(q) F_b`` (world):

    * attitude: ``d phi_k/d phi = I``, ``d phi_k / d omega = T R(q_k) J_r(omega T)`` with
      ``q_k = q ⊗ exp(omega T)`` and ``J_r`` the SO(3) right Jacobian; evaluated as
      ``T R(q) J_l(omega T)``, since ``R(exp(theta)) J_r(theta) = J_l(theta) = J_r(theta)^T``;
    * ``d b / d phi = -[b]x``, so ``d v_k/d phi = -T/m [b]x``, ``d r_k/d phi = -T^2/(2m) [b]x``;
    * ``d omega_k / d omega = I - T J^-1 ([omega]x J - [J omega]x)``;
    * coupled: ``d v_k / d F_h = T/m I``, ``d r_k / d F_h = T^2/(2m) I``,
      ``d omega_k / d M_h = T J^-1``, ``d w_k / d w = I``;
    * paper: ``d Upsilon_k / d Upsilon = E``, and ``(I - E)`` times the derivatives of
      ``c = G + W u - Gamma``: ``d c_F/d phi = [b]x``, ``d c_F/d v = -delta I``,
      ``d c_M / d omega = [omega]x J - [J omega]x - delta I``.

    Allocates nothing: every 3x3 product is written element by element into ``out``.
    """
    m, T = args[A_MASS], args[A_T]
    coupled = args[A_MODE] == MODE_COUPLED
    out[:, :] = 0.0
    for i in range(NE):
        out[i, i] = 1.0
    q = x[0:4]
    # Attitude w.r.t. omega, as R(q) J_l(theta): no q_k and no R(q_k) to form. Column j of
    # J_l = (1 - c a^2) I + b [theta]x + c theta theta^T, rotated by rotate3.
    tx, ty, tz = x[10] * T, x[11] * T, x[12] * T
    a2 = tx * tx + ty * ty + tz * tz
    b, c = _so3_jacobian_coefficients(a2)
    d = 1.0 - c * a2
    rx, ry, rz = rotate3(q, d + c * tx * tx, b * tz + c * ty * tx, -b * ty + c * tz * tx)
    _set_column3(out, 0, 9, T, rx, ry, rz)
    rx, ry, rz = rotate3(q, -b * tz + c * tx * ty, d + c * ty * ty, b * tx + c * tz * ty)
    _set_column3(out, 0, 10, T, rx, ry, rz)
    rx, ry, rz = rotate3(q, b * ty + c * tx * tz, -b * tx + c * ty * tz, d + c * tz * tz)
    _set_column3(out, 0, 11, T, rx, ry, rz)
    # Translation w.r.t. attitude and velocity.
    bx, by, bz = rotate3(q, u[0], u[1], u[2])
    _add_skew(out, 3, 0, -0.5 * T * T / m, bx, by, bz)
    _add_skew(out, 6, 0, -T / m, bx, by, bz)
    for i in range(3):
        out[3 + i, 6 + i] = T
    # Rotation rate w.r.t. rate.
    C = _gyroscopic_jacobian(x, args)
    _add_product3(out, 9, 9, -T, args, A_JINV, C)
    if coupled:
        for i in range(3):
            out[3 + i, 12 + i] = 0.5 * T * T / m
            out[6 + i, 12 + i] = T / m
            for j in range(3):
                out[9 + i, 15 + j] = T * args[A_JINV + 3 * i + j]
        return
    delta = args[A_DELTA]
    eF = args[A_EF]
    _add_skew(out, 12, 0, 1.0 - eF, bx, by, bz)
    for i in range(3):
        out[12 + i, 6 + i] = -(1.0 - eF) * delta
        out[12 + i, 12 + i] = eF
        for j in range(3):
            out[15 + i, 15 + j] = args[A_EM + 3 * i + j]
    # (I - E_M)(C - delta I) = D - E_M D with D = C - delta I.
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = C
    D = (c00 - delta, c01, c02, c10, c11 - delta, c12, c20, c21, c22 - delta)
    _set_block3(out, 15, 9, D)
    _add_product3(out, 15, 9, -1.0, args, A_EM, D)


@jit
def H_pose_rate(x: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
    """Error-state Jacobian of :func:`h_pose_rate`, ``d (h(x ⊕ dx) ⊖ h(x)) / d dx`` (9, 18).

    The measurement picks attitude, position and rate, so the Jacobian is a selection:
    identity blocks at error-state columns 0:3, 3:6 and 9:12.
    """
    out[:, :] = 0.0
    for i in range(3):
        out[i, i] = 1.0
        out[3 + i, 3 + i] = 1.0
        out[6 + i, 9 + i] = 1.0


def wrench_jacobian(args: Array) -> Array:
    """``d wrench / d dx`` (6, 18): the linear map from the error state to the wrench estimate.

    Paper mode: ``[0 | 0 | delta I_6 on (v, omega) | I_6 on Upsilon]``; coupled: ``I_6`` on
    the wrench states. The wrench's covariance is ``W P W^T``.
    """
    W = np.zeros((NW, NE))
    W[:, E_W] = np.eye(NW)
    if mode_of(args) == "paper":
        W[0:3, E_V] = args[A_DELTA] * np.eye(3)
        W[3:6, E_OMEGA] = args[A_DELTA] * np.eye(3)
    return W


def state_from_physical(x_physical: ArrayLike, args: Array) -> Array:
    """The model state (19,) from ``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` (19,).

    The inverse of :func:`wrench_from_state`: in the paper mode the wrench slot becomes
    ``Upsilon = tau_h - delta [v, omega]`` (eq. (32)); in the coupled mode it is unchanged.
    """
    x = np.array(x_physical, dtype=np.float64)
    if x.shape != (NX,):
        raise ValueError(f"the physical state must have shape ({NX},), got {x.shape}")
    if mode_of(args) == "paper":
        x[X_W] = x[X_W] - args[A_DELTA] * np.concatenate([x[X_V], x[X_OMEGA]])
    return x
