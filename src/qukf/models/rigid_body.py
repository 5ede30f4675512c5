"""What every estimation model of a rigid body shares: its kinematic blocks, its parameters'
common fields, and the compiled numerics of one step and of its Jacobian.

Every model state begins with the kinematic blocks of :data:`qukf.layout.PHYSICAL`:
``[q_wb (4), r_w (3), v_w (3), omega_b (3)]`` (error state ``[phi (3), dr, dv, domega]``, with
the left perturbation ``q = exp(phi) ⊗ q_hat``, eq. (12)); the model's own blocks follow. The
offsets below are derived from that declaration.

The input held over a step is ``u = [F_b (3, N, body), M_b (3, N m, body)]``: the force and
torque the rotors produce (for the paper's system ``F_b = [0, 0, F_th]``, its eq. (18)).

Discretisation over ``dt`` (eq. (42)), everything evaluated at the start of the step:

* ``q_k = q ⊗ exp(omega dt)``, exact for a constant ``omega`` (eq. (40));
* ``a = (R(q) F_b + F_drag) / m - g E_z (+ F_h / m in the coupled model)``,
  ``r_k = r + dt v + dt^2/2 a``, ``v_k = v + dt a``;
* ``omega_k = omega + dt J^-1 (M_b - omega x J omega (+ M_h))``.

``F_drag = -R(q) D R(q)^T v``: the vehicle's linear drag, ``D = diag(drag)`` in the body
frame (N per m/s), zero for the paper's system.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from qukf._jit import jit, jit_inline
from qukf.layout import PHYSICAL, StateLayout
from qukf.quaternion._kernels import exp3, mul4, rotate3, unrotate3

# Offsets of the kinematic blocks, shared by every model state (checked by each model's layout).
X_Q = PHYSICAL.offset("q_wb")
X_R = PHYSICAL.offset("r_w")
X_V = PHYSICAL.offset("v_w")
X_OMEGA = PHYSICAL.offset("omega_b")
E_ROT = PHYSICAL.error_offset("q_wb")
E_R = PHYSICAL.error_offset("r_w")
E_V = PHYSICAL.error_offset("v_w")
E_OMEGA = PHYSICAL.error_offset("omega_b")
KINEMATIC = ("q_wb", "r_w", "v_w", "omega_b")
# q_wb leads every model state (quaternion blocks come first, and the kinematic blocks first of
# all), so the steps hand the state itself to the quaternion kernels, which read its first four
# numbers: a slice x[0:4] would cost a view (and its reference counting) per call.
assert X_Q == 0
# The input: the rotors' body force (3, N) and body torque (3, N m).
U_FORCE = 0
U_TORQUE = 3
NU = 6

# Below this |omega dt| (rad) the SO(3) Jacobian uses its series; the first dropped term is
# a^6 / 40320 ~ 2.5e-17, while the closed form loses digits to cancellation there.
SMALL_ANGLE_JACOBIAN_RAD = 1e-2

# The fields every rigid-body model's parameter record starts with.
RIGID_BODY_FIELDS: list[tuple[Any, ...]] = [
    ("mass_kg", np.float64),  # m, kg
    ("gravity_m_s2", np.float64),  # gravity, m/s^2, along -E_z of the world
    ("dt_s", np.float64),  # the length of this step, s
    ("J_kg_m2", np.float64, (3, 3)),  # inertia about the centre of mass, body frame
    ("J_inv", np.float64, (3, 3)),  # its inverse
    ("drag_n_per_m_s", np.float64, (3,)),  # linear drag per body axis, F_drag_b = -drag * v_b
    ("has_drag", np.int64),  # 1 when any drag coefficient is nonzero (0: the drag terms are skipped)
]


def check_kinematic_prefix(layout: StateLayout) -> None:
    """A model's layout must begin with the kinematic blocks, at the shared offsets."""
    if layout.names[: len(KINEMATIC)] != KINEMATIC:
        raise ValueError(f"layout {layout.name}: must begin with {list(KINEMATIC)}, got {list(layout.names)}")


def fill_rigid_body(rec: np.ndarray, mass_kg: float, gravity_m_s2: float, dt: float, J: np.ndarray,
                    drag: np.ndarray) -> None:
    """Write the common fields into the one-element record array ``rec``: the mass (kg), gravity
    (m/s^2), the step's length ``dt`` (s), the inertia ``J`` (kg m^2) and the drag (N per m/s)."""
    r = rec[0]
    r["mass_kg"] = mass_kg
    r["gravity_m_s2"] = gravity_m_s2
    r["dt_s"] = dt
    r["J_kg_m2"] = J
    r["J_inv"] = np.linalg.inv(J)
    r["drag_n_per_m_s"] = drag
    r["has_drag"] = int(bool(np.any(np.asarray(drag) != 0.0)))


# --- 3-vector and 3x3 numerics, on floats (nothing allocated) ---------------------------------

# A 3x3 matrix as nine floats, row-major, so that the Jacobian helpers allocate nothing.
Mat3 = tuple[float, float, float, float, float, float, float, float, float]


@jit_inline
def mv3(M: np.ndarray, a: float, b: float, c: float) -> tuple[float, float, float]:
    """``M v`` for a 3x3 array ``M``."""
    return (
        M[0, 0] * a + M[0, 1] * b + M[0, 2] * c,
        M[1, 0] * a + M[1, 1] * b + M[1, 2] * c,
        M[2, 0] * a + M[2, 1] * b + M[2, 2] * c,
    )


@jit_inline
def cross(ax: float, ay: float, az: float, bx: float, by: float, bz: float) -> tuple[float, float, float]:
    """``a x b``."""
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@jit_inline
def gyroscopic(wx: float, wy: float, wz: float, J: np.ndarray) -> tuple[float, float, float]:
    """``omega x J omega`` (N m, body)."""
    jx, jy, jz = mv3(J, wx, wy, wz)
    return cross(wx, wy, wz, jx, jy, jz)


@jit
def gyroscopic_jacobian(wx: float, wy: float, wz: float, J: np.ndarray) -> Mat3:
    """``d (omega x J omega) / d omega = [omega]x J - [J omega]x`` (3, 3), as nine floats."""
    # Column j of [omega]x J is omega x J[:, j].
    c00, c10, c20 = cross(wx, wy, wz, J[0, 0], J[1, 0], J[2, 0])
    c01, c11, c21 = cross(wx, wy, wz, J[0, 1], J[1, 1], J[2, 1])
    c02, c12, c22 = cross(wx, wy, wz, J[0, 2], J[1, 2], J[2, 2])
    jx, jy, jz = mv3(J, wx, wy, wz)
    return (c00, c01 + jz, c02 - jy,
            c10 - jz, c11, c12 + jx,
            c20 + jy, c21 - jx, c22)


@jit_inline
def drag_force(q: np.ndarray, vx: float, vy: float, vz: float, d: np.ndarray) -> tuple[float, float, float]:
    """``F_drag = -R(q) D R(q)^T v`` (N, world) for the velocity ``v`` (m/s, world)."""
    bx, by, bz = unrotate3(q, vx, vy, vz)
    return rotate3(q, -d[0] * bx, -d[1] * by, -d[2] * bz)


@jit
def drag_force_or_zero(q: np.ndarray, vx: float, vy: float, vz: float, p: Any) -> tuple[float, float, float]:
    """:func:`drag_force` when the record ``p`` has drag, else zero: one call with no reassignment
    in a branch of the (IR-inlined) model step, whose zero adds exactly nothing. ``q`` may be the
    state itself (its first four numbers are ``q_wb``)."""
    if p.has_drag:
        return drag_force(q, vx, vy, vz, p.drag_n_per_m_s)
    return 0.0, 0.0, 0.0


@jit
def drag_matrix(q: np.ndarray, d: np.ndarray) -> Mat3:
    """``A = R(q) D R(q)^T = sum_k d_k c_k c_k^T`` (3, 3) with ``c_k`` the columns of ``R(q)``,
    as nine floats: ``F_drag = -A v``."""
    ax, ay, az = rotate3(q, 1.0, 0.0, 0.0)
    bx, by, bz = rotate3(q, 0.0, 1.0, 0.0)
    cx, cy, cz = rotate3(q, 0.0, 0.0, 1.0)
    d0, d1, d2 = d[0], d[1], d[2]
    a01 = d0 * ax * ay + d1 * bx * by + d2 * cx * cy
    a02 = d0 * ax * az + d1 * bx * bz + d2 * cx * cz
    a12 = d0 * ay * az + d1 * by * bz + d2 * cy * cz
    return (d0 * ax * ax + d1 * bx * bx + d2 * cx * cx, a01, a02,
            a01, d0 * ay * ay + d1 * by * by + d2 * cy * cy, a12,
            a02, a12, d0 * az * az + d1 * bz * bz + d2 * cz * cz)


@jit
def so3_jacobian_coefficients(a2: float) -> tuple[float, float]:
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
    b, c = so3_jacobian_coefficients(a2)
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
def add_skew(out: np.ndarray, r0: int, c0: int, s: float, vx: float, vy: float, vz: float) -> None:
    """``out[r0:r0+3, c0:c0+3] += s [v]x``."""
    out[r0, c0 + 1] -= s * vz
    out[r0, c0 + 2] += s * vy
    out[r0 + 1, c0] += s * vz
    out[r0 + 1, c0 + 2] -= s * vx
    out[r0 + 2, c0] -= s * vy
    out[r0 + 2, c0 + 1] += s * vx


@jit
def add_product3(out: np.ndarray, r0: int, c0: int, s: float, A: np.ndarray, m: Mat3) -> None:
    """``out[r0:r0+3, c0:c0+3] += s A m`` for a 3x3 array ``A``."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    for i in range(3):
        a0, a1, a2 = A[i, 0], A[i, 1], A[i, 2]
        out[r0 + i, c0] += s * (a0 * m00 + a1 * m10 + a2 * m20)
        out[r0 + i, c0 + 1] += s * (a0 * m01 + a1 * m11 + a2 * m21)
        out[r0 + i, c0 + 2] += s * (a0 * m02 + a1 * m12 + a2 * m22)


@jit
def add_block3(out: np.ndarray, r0: int, c0: int, s: float, m: Mat3) -> None:
    """``out[r0:r0+3, c0:c0+3] += s m``."""
    for i in range(3):
        for j in range(3):
            out[r0 + i, c0 + j] += s * m[3 * i + j]


@jit
def set_column3(out: np.ndarray, r0: int, c: int, s: float, vx: float, vy: float, vz: float) -> None:
    """``out[r0:r0+3, c] = s v``."""
    out[r0, c] = s * vx
    out[r0 + 1, c] = s * vy
    out[r0 + 2, c] = s * vz


@jit
def set_block3(out: np.ndarray, r0: int, c0: int, m: Mat3) -> None:
    """``out[r0:r0+3, c0:c0+3] = m``."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    set_column3(out, r0, c0, 1.0, m00, m10, m20)
    set_column3(out, r0, c0 + 1, 1.0, m01, m11, m21)
    set_column3(out, r0, c0 + 2, 1.0, m02, m12, m22)


@jit
def add_drag_jacobian(out: np.ndarray, row: int, s: float, x: np.ndarray, d: np.ndarray) -> None:
    """``out[row:row+3, :] += s d F_drag / d dx`` at the state ``x``, ``F_drag = -A v`` with
    ``A = R D R^T``: ``d F_drag / d phi = [A v]x - A [v]x`` (the left perturbation rotates ``A``),
    ``d F_drag / d v = -A``."""
    q = x  # q_wb leads the state: the quaternion kernels read its first four numbers
    vx, vy, vz = x[X_V], x[X_V + 1], x[X_V + 2]
    A = drag_matrix(q, d)
    avx = A[0] * vx + A[1] * vy + A[2] * vz
    avy = A[3] * vx + A[4] * vy + A[5] * vz
    avz = A[6] * vx + A[7] * vy + A[8] * vz
    add_skew(out, row, E_ROT, s, avx, avy, avz)
    # -A [v]x: its column j is -A (v x e_j) = A (e_j x v).
    for j in range(3):
        cx, cy, cz = cross(1.0 if j == 0 else 0.0, 1.0 if j == 1 else 0.0, 1.0 if j == 2 else 0.0, vx, vy, vz)
        out[row, E_ROT + j] += s * (A[0] * cx + A[1] * cy + A[2] * cz)
        out[row + 1, E_ROT + j] += s * (A[3] * cx + A[4] * cy + A[5] * cz)
        out[row + 2, E_ROT + j] += s * (A[6] * cx + A[7] * cy + A[8] * cz)
    add_block3(out, row, E_V, -s, A)


# --- one step of the kinematic blocks ----------------------------------------------------------


@jit_inline
def attitude_step_into(x: np.ndarray, dt: float, out: np.ndarray) -> None:
    """``out[q] = q ⊗ exp(omega dt)`` (eqs. (15), (40)), renormalised against round-off."""
    wx, wy, wz = x[X_OMEGA], x[X_OMEGA + 1], x[X_OMEGA + 2]
    ew, ex, ey, ez = exp3(wx * dt, wy * dt, wz * dt)
    qw, qx, qy, qz = mul4(x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3], ew, ex, ey, ez)
    inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    out[X_Q], out[X_Q + 1], out[X_Q + 2], out[X_Q + 3] = qw * inv, qx * inv, qy * inv, qz * inv


@jit_inline
def motion_step_into(x: np.ndarray, dt: float, ax: float, ay: float, az: float, dwx: float, dwy: float,
                     dwz: float, out: np.ndarray) -> None:
    """``r_k, v_k, omega_k`` with the accelerations ``a`` (m/s^2, world) and ``omega_dot``
    (rad/s^2, body) held over ``dt`` (eq. (42)): exact for constant accelerations."""
    h2 = 0.5 * dt * dt
    out[X_R] = x[X_R] + dt * x[X_V] + h2 * ax
    out[X_R + 1] = x[X_R + 1] + dt * x[X_V + 1] + h2 * ay
    out[X_R + 2] = x[X_R + 2] + dt * x[X_V + 2] + h2 * az
    out[X_V] = x[X_V] + dt * ax
    out[X_V + 1] = x[X_V + 1] + dt * ay
    out[X_V + 2] = x[X_V + 2] + dt * az
    out[X_OMEGA] = x[X_OMEGA] + dt * dwx
    out[X_OMEGA + 1] = x[X_OMEGA + 1] + dt * dwy
    out[X_OMEGA + 2] = x[X_OMEGA + 2] + dt * dwz


@jit_inline
def kinematic_jacobian_into(x: np.ndarray, u: np.ndarray, p: Any, out: np.ndarray) -> None:
    """The error-state Jacobian of the kinematic blocks' step, without the wrench terms, into
    ``out`` (n, n) (set to the identity first).

    With the left perturbation ``q = exp(phi) ⊗ q_hat`` and ``b = R(q) F_b`` (world):

    * attitude: ``d phi_k/d phi = I``, ``d phi_k / d omega = dt R(q_k) J_r(omega dt)`` with
      ``q_k = q ⊗ exp(omega dt)`` and ``J_r`` the SO(3) right Jacobian; evaluated as
      ``dt R(q) J_l(omega dt)``, since ``R(exp(theta)) J_r(theta) = J_l(theta) = J_r(theta)^T``;
    * ``d b / d phi = -[b]x``, so ``d v_k/d phi = -dt/m [b]x``, ``d r_k/d phi = -dt^2/(2m) [b]x``;
    * ``d omega_k / d omega = I - dt J^-1 ([omega]x J - [J omega]x)``;
    * drag ``F_drag = -A v``, ``A = R D R^T``: ``d F_drag / d v = -A`` and
      ``d F_drag / d phi = [A v]x - A [v]x``, entering ``v_k`` with ``dt/m`` and ``r_k`` with
      ``dt^2/(2m)``.

    Allocates nothing: every 3x3 product is written element by element into ``out``.
    """
    dt, m = p.dt_s, p.mass_kg
    out[:, :] = 0.0
    for i in range(out.shape[0]):
        out[i, i] = 1.0
    q = x  # q_wb leads the state: the quaternion kernels read its first four numbers
    # Attitude w.r.t. omega, as R(q) J_l(theta): no q_k and no R(q_k) to form. Column j of
    # J_l = (1 - c a^2) I + b [theta]x + c theta theta^T, rotated by rotate3.
    tx, ty, tz = x[X_OMEGA] * dt, x[X_OMEGA + 1] * dt, x[X_OMEGA + 2] * dt
    a2 = tx * tx + ty * ty + tz * tz
    b, c = so3_jacobian_coefficients(a2)
    d = 1.0 - c * a2
    rx, ry, rz = rotate3(q, d + c * tx * tx, b * tz + c * ty * tx, -b * ty + c * tz * tx)
    set_column3(out, E_ROT, E_OMEGA, dt, rx, ry, rz)
    rx, ry, rz = rotate3(q, -b * tz + c * tx * ty, d + c * ty * ty, b * tx + c * tz * ty)
    set_column3(out, E_ROT, E_OMEGA + 1, dt, rx, ry, rz)
    rx, ry, rz = rotate3(q, b * ty + c * tx * tz, -b * tx + c * ty * tz, d + c * tz * tz)
    set_column3(out, E_ROT, E_OMEGA + 2, dt, rx, ry, rz)
    # Translation w.r.t. attitude and velocity.
    bx, by, bz = rotate3(q, u[U_FORCE], u[U_FORCE + 1], u[U_FORCE + 2])
    add_skew(out, E_R, E_ROT, -0.5 * dt * dt / m, bx, by, bz)
    add_skew(out, E_V, E_ROT, -dt / m, bx, by, bz)
    for i in range(3):
        out[E_R + i, E_V + i] = dt
    if p.has_drag:
        add_drag_jacobian(out, E_R, 0.5 * dt * dt / m, x, p.drag_n_per_m_s)
        add_drag_jacobian(out, E_V, dt / m, x, p.drag_n_per_m_s)
    # Rotation rate w.r.t. rate.
    C = gyroscopic_jacobian(x[X_OMEGA], x[X_OMEGA + 1], x[X_OMEGA + 2], p.J_kg_m2)
    add_product3(out, E_OMEGA, E_OMEGA, -dt, p.J_inv, C)
