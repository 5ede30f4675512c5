"""The paper's model (eqs. (32)-(36), (40)): the wrench is seen through the
observer state ``Upsilon`` and never enters the dynamics.

State (declared in :data:`LAYOUT`): ``[q_wb, r_w, v_w, omega_b, Upsilon_F (N), Upsilon_M
(N m)]``, 19 numbers, error state 18. The estimated wrench is ``tau_h = Upsilon + delta
[v, omega]`` (eq. (35)). Process noise and ``P0`` are Table II's.

The ``Upsilon`` block is discretised exactly: ``Upsilon_k = E Upsilon + (I - E)(G + W u - Gamma)``
with ``E = expm(-A dt)``, ``A = delta M^-1`` (eq. (36)), the exact solution of
``Upsilon_dot = A (-Upsilon + G + W u - Gamma)`` (eq. (35)) for inputs held over the step. An
explicit Euler step would diverge: on the pitch axis ``dt A = 0.01 * 72 / 0.061 = 11.8``. ``E``
is block diagonal, ``exp(-delta dt / m) I_3`` for the force and ``expm(-delta dt J^-1)`` for the
torque, computed when the record is filled from the eigen-decomposition of ``J`` (exact for a
full, non-diagonal ``J``). ``W u`` holds the known forces: ``-(R(q) F_b + F_drag)`` and ``-M_b``.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from qukf._jit import jit, jit_inline
from qukf.dispatch import register_model
from qukf.layout import StateLayout, quaternion, vector
from qukf.models.model import RigidBodyModel
from qukf.models.params import ModelParams
from qukf.models.rigid_body import (
    E_OMEGA,
    E_ROT,
    E_V,
    RIGID_BODY_FIELDS,
    U_FORCE,
    U_TORQUE,
    X_OMEGA,
    X_V,
    add_drag_jacobian,
    add_product3,
    add_skew,
    attitude_step_into,
    drag_force_or_zero,
    fill_rigid_body,
    gyroscopic,
    gyroscopic_jacobian,
    kinematic_jacobian_into,
    motion_step_into,
    mv3,
    set_block3,
)
from qukf.quaternion._kernels import rotate3

LAYOUT = StateLayout("paper", (
    quaternion("q_wb", "body to world", sigma0=1e-2, q=1e-4, description="attitude"),
    vector("r_w", "m", "world", sigma0=1e-1, q=1e-4, description="position"),
    vector("v_w", "m/s", "world", sigma0=1e-1, q=1e-1, description="velocity"),
    vector("omega_b", "rad/s", "body", sigma0=1e-1, q=1e-3, description="angular rate"),
    vector("upsilon_f", "N", "world", sigma0=1.0, q=1e-2, description="observer state, force (eq. (32))"),
    vector("upsilon_m", "N m", "body", sigma0=1.0, q=1e-2, description="observer state, torque (eq. (32))"),
))
# The linear tail (qukf.dispatch): from the observer state on, the step is affine in these
# blocks with the kinematic ones held, by a transition that does not depend on them
# (tail_paper): Upsilon_k = E Upsilon + (I - E) c, and no kinematic block reads Upsilon. So is
# any random-walk block after it.
LINEAR_TAIL = "upsilon_f"
X_UF = LAYOUT.offset("upsilon_f")
X_UM = LAYOUT.offset("upsilon_m")
E_UF = LAYOUT.error_offset("upsilon_f")
E_UM = LAYOUT.error_offset("upsilon_m")

PARAMS = np.dtype([*RIGID_BODY_FIELDS,
                   ("delta", np.float64),  # observer gain, Gamma = delta chi_dot (eq. (36))
                   ("e_force", np.float64),  # exp(-delta dt / m): force block of E = expm(-A dt)
                   ("e_torque", np.float64, (3, 3))])  # expm(-delta dt J^-1): torque block of E


@functools.lru_cache(maxsize=16)
def _inertia_axes(J_flat: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The eigenvalues (3,) and eigenvectors (3, 3) of the symmetric part of the inertia whose
    nine numbers are ``J_flat`` (row-major, kg m^2): taken once per inertia, not once per step
    of a new length (a replay's irregular intervals)."""
    J = np.array(J_flat).reshape(3, 3)
    lam, V = np.linalg.eigh(0.5 * (J + J.T))
    lam.flags.writeable = False
    V.flags.writeable = False
    return lam, V


def upsilon_transition(params: ModelParams, delta: float, dt: float) -> np.ndarray:
    """``E = expm(-A dt)`` (6, 6), ``A = delta M^-1``, ``M = blkdiag(m_s I_3, J)`` (eq. (36)).

    ``E`` is block diagonal: ``exp(-delta dt / m_s) I_3`` for the force part and
    ``expm(-delta J^-1 dt)`` for the torque part (element-wise only for a diagonal ``J``).
    """
    E = np.zeros((6, 6))
    E[:3, :3] = math.exp(-delta * dt / params.mass_kg) * np.eye(3)
    # J is symmetric positive definite (ModelParams checks it), so J = V diag(lam) V^T with V
    # orthogonal and expm(-delta dt J^-1) = V diag(exp(-delta dt / lam)) V^T exactly: no general
    # matrix exponential (and no scipy.linalg import) needed.
    lam, V = _inertia_axes(tuple(np.asarray(params.J, dtype=np.float64).ravel().tolist()))
    E[3:, 3:] = (V * np.exp(-delta * dt / lam)) @ V.T
    return E


def fill(rec: np.ndarray, params: ModelParams, dt: float, delta: float) -> None:
    """The parameter record of a step of ``dt`` s with the observer gain ``delta``."""
    fill_rigid_body(rec, params.mass_kg, params.gravity_m_s2, dt, params.J, params.drag)
    fill_dt(rec, params, dt, delta)


def fill_dt(rec: np.ndarray, params: ModelParams, dt: float, delta: float) -> None:
    """What of :func:`fill`'s record depends on the step's length ``dt`` (s) and on ``delta``:
    them, and the observer's transition over the step."""
    if not (math.isfinite(delta) and delta > 0.0):
        raise ValueError(f"delta: the paper model's observer gain must be finite and > 0, got {delta!r}")
    rec[0]["dt_s"] = dt
    E = upsilon_transition(params, delta, dt)
    rec[0]["delta"] = delta
    rec[0]["e_force"] = E[0, 0]
    rec[0]["e_torque"] = E[3:, 3:]


@jit_inline
def f_paper(x: np.ndarray, u: np.ndarray, p: Any, out: np.ndarray) -> None:
    """One step of the paper's model (eqs. (40)-(42)): ``x`` (19,) -> ``out`` (19,),
    ``u = [F_b, M_b]`` (6,) held over ``p.dt_s``. ``out`` must not alias ``x``. Blocks after
    ``Upsilon`` (a model :meth:`~qukf.models.model.RigidBodyModel.with_blocks`) are random
    walks (copied)."""
    m, g, dt = p.mass_kg, p.gravity_m_s2, p.dt_s
    attitude_step_into(x, dt, out)
    rx, ry, rz = rotate3(x, u[U_FORCE], u[U_FORCE + 1], u[U_FORCE + 2])
    fx, fy, fz = drag_force_or_zero(x, x[X_V], x[X_V + 1], x[X_V + 2], p)
    bx, by, bz = rx + fx, ry + fy, rz + fz  # the known forces: the rotors' and the drag
    ax, ay, az = bx / m, by / m, bz / m - g
    wx, wy, wz = x[X_OMEGA], x[X_OMEGA + 1], x[X_OMEGA + 2]
    cx, cy, cz = gyroscopic(wx, wy, wz, p.J_kg_m2)
    tx, ty, tz = u[U_TORQUE] - cx, u[U_TORQUE + 1] - cy, u[U_TORQUE + 2] - cz
    dwx, dwy, dwz = mv3(p.J_inv, tx, ty, tz)
    motion_step_into(x, dt, ax, ay, az, dwx, dwy, dwz, out)
    # Upsilon_k = E Upsilon + (I - E) c with c = G + W u - Gamma (eq. (35)):
    # force part  c_F = m g E_z - (R(q) F_b + F_drag) - delta v,
    # torque part c_M = omega x J omega - M_b - delta omega.
    delta = p.delta
    eF = p.e_force
    out[X_UF] = eF * x[X_UF] + (1.0 - eF) * (-bx - delta * x[X_V])
    out[X_UF + 1] = eF * x[X_UF + 1] + (1.0 - eF) * (-by - delta * x[X_V + 1])
    out[X_UF + 2] = eF * x[X_UF + 2] + (1.0 - eF) * (m * g - bz - delta * x[X_V + 2])
    mx = cx - u[U_TORQUE] - delta * wx
    my = cy - u[U_TORQUE + 1] - delta * wy
    mz = cz - u[U_TORQUE + 2] - delta * wz
    # E_M Upsilon_M + (I - E_M) c_M = c_M + E_M (Upsilon_M - c_M).
    px, py, pz = mv3(p.e_torque, x[X_UM] - mx, x[X_UM + 1] - my, x[X_UM + 2] - mz)
    out[X_UM] = mx + px
    out[X_UM + 1] = my + py
    out[X_UM + 2] = mz + pz
    for i in range(X_UM + 3, x.shape[0]):  # blocks after the observer state: random walks (sensor biases)
        out[i] = x[i]


@jit_inline
def F_paper(x: np.ndarray, u: np.ndarray, p: Any, out: np.ndarray) -> None:
    """Error-state Jacobian of :func:`f_paper` (18, 18): the kinematic blocks'
    (:func:`~qukf.models.rigid_body.kinematic_jacobian_into`), then ``d Upsilon_k / d Upsilon = E``
    and ``(I - E)`` times the derivatives of ``c = G + W u - Gamma``: ``d c_F/d phi = [b]x``
    (``b = R(q) F_b``), ``d c_F/d v = -delta I``, ``d c_M / d omega = [omega]x J - [J omega]x -
    delta I`` (and, with drag, ``-(I - E)`` times the drag force's derivatives)."""
    kinematic_jacobian_into(x, u, p, out)
    delta = p.delta
    eF = p.e_force
    bx, by, bz = rotate3(x, u[U_FORCE], u[U_FORCE + 1], u[U_FORCE + 2])
    add_skew(out, E_UF, E_ROT, 1.0 - eF, bx, by, bz)
    for i in range(3):
        out[E_UF + i, E_V + i] = -(1.0 - eF) * delta
        out[E_UF + i, E_UF + i] = eF
        for j in range(3):
            out[E_UM + i, E_UM + j] = p.e_torque[i, j]
    if p.has_drag:  # c_F holds -F_drag
        add_drag_jacobian(out, E_UF, -(1.0 - eF), x, p.drag_n_per_m_s)
    # (I - E_M)(C - delta I) = D - E_M D with D = C - delta I.
    C = gyroscopic_jacobian(x[X_OMEGA], x[X_OMEGA + 1], x[X_OMEGA + 2], p.J_kg_m2)
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = C
    D = (c00 - delta, c01, c02, c10, c11 - delta, c12, c20, c21, c22 - delta)
    set_block3(out, E_UM, E_OMEGA, D)
    add_product3(out, E_UM, E_OMEGA, -1.0, p.e_torque, D)


@jit_inline
def tail_paper(x: np.ndarray, u: np.ndarray, p: Any, out: np.ndarray) -> None:
    """The transition of the last ``k = out.shape[0]`` directions of the linear tail
    (:data:`LINEAR_TAIL` on), transposed, into ``out`` (k, n): row ``j`` the image of direction
    ``n - k + j``, ``E = expm(-A dt)``'s column for the observer state (eq. (36)), the
    direction itself for any later random-walk block."""
    k, n = out.shape
    out[:, :] = 0.0
    for j in range(k):
        d = n - k + j
        if E_UF <= d < E_UF + 3:
            out[j, d] = p.e_force
        elif E_UM <= d < E_UM + 3:
            for i in range(3):
                out[j, E_UM + i] = p.e_torque[i, d - E_UM]
        else:
            out[j, d] = 1.0


@jit
def physical_paper(x: np.ndarray, p_arr: np.ndarray, out: np.ndarray) -> None:
    """The physical state (19,) of a paper-model state: the kinematic blocks as they are, the
    wrench ``tau_h = Upsilon + delta [v, omega]`` (eq. (35)); ``p_arr`` the parameter record."""
    for i in range(X_UF):
        out[i] = x[i]
    delta = p_arr[0].delta
    for i in range(3):
        out[X_UF + i] = x[X_UF + i] + delta * x[X_V + i]
        out[X_UM + i] = x[X_UM + i] + delta * x[X_OMEGA + i]


register_model("paper", PARAMS, f_paper, F_paper, physical_paper, tail_paper, LAYOUT.error_offset(LINEAR_TAIL))

PAPER = RigidBodyModel("paper", LAYOUT, PARAMS, f_paper, F_paper, physical_paper, fill, observer_delta=True,
                       fill_dt=fill_dt)
