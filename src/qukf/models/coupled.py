"""The coupled model (our extension; the default in the control loop): the human
wrench is a state that drives the dynamics.

State (declared in :data:`LAYOUT`): ``[q_wb, r_w, v_w, omega_b, F_h (N, world), M_h (N m,
body)]``, 19 numbers, error state 18; each wrench component a random walk. A layout that
extends it with more random-walk blocks after the wrench (sensor biases) uses the same step.

    v_dot     = (R(q) F_b + F_drag + F_h) / m - g E_z
    omega_dot = J^-1 (M_b - omega x J omega + M_h)

discretised over the step as :mod:`qukf.models.rigid_body` says. Process noise (continuous,
``Q_k = Q dt``): our starting points, the paper has none for this model; ``P0`` is Table II's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qukf._jit import jit, jit_inline
from qukf.dispatch import register_model
from qukf.layout import Block, StateLayout, quaternion, vector
from qukf.models.model import RigidBodyModel
from qukf.models.params import ModelParams
from qukf.models.rigid_body import (
    E_OMEGA,
    E_R,
    E_V,
    RIGID_BODY_FIELDS,
    U_FORCE,
    U_TORQUE,
    X_OMEGA,
    X_V,
    attitude_step_into,
    drag_force_or_zero,
    fill_rigid_body,
    gyroscopic,
    kinematic_jacobian_into,
    motion_step_into,
    mv3,
)
from qukf.quaternion._kernels import rotate3

KINEMATIC_BLOCKS: tuple[Block, ...] = (
    quaternion("q_wb", "body to world", sigma0=1e-2, q=1e-4, description="attitude"),
    vector("r_w", "m", "world", sigma0=1e-1, q=1e-4, description="position"),
    vector("v_w", "m/s", "world", sigma0=1e-1, q=1e-4, description="velocity"),
    # The rate changes only through the torques (the rotors', the gyroscopic term's and the
    # human's, which M_h models as a random walk): a rate random walk on top would let the filter
    # explain a change of the rate as noise instead of torque (it cost the yaw torque 11-34 % of
    # its RMSE, README "Accuracy at the sensor limit"). 1e-8 keeps the block's Q positive.
    vector("omega_b", "rad/s", "body", sigma0=1e-1, q=1e-8, description="angular rate"),
)
WRENCH: tuple[Block, ...] = (
    vector("F_h", "N", "world", sigma0=1.0, q=1e-1, description="human force, a random walk"),
    vector("M_h", "N m", "body", sigma0=1.0, q=1e-3, description="human torque, a random walk"),
)
LAYOUT = StateLayout("coupled", KINEMATIC_BLOCKS + WRENCH)
# The linear tail (qukf.dispatch): from the wrench on, the step is affine in these blocks with
# the kinematic ones held, by a transition that does not depend on them (tail_coupled): the
# attitude's step reads only the rate at the start of the step, and the wrench enters the
# accelerations as a sum. So is any random-walk block after it.
LINEAR_TAIL = "F_h"
X_F = LAYOUT.offset("F_h")
X_M = LAYOUT.offset("M_h")
E_F = LAYOUT.error_offset("F_h")
E_M = LAYOUT.error_offset("M_h")

PARAMS = np.dtype([*RIGID_BODY_FIELDS, ("coupled_wrench", np.int64)])


def fill(rec: np.ndarray, params: ModelParams, dt: float, delta: float = 0.0) -> None:
    """The parameter record of a step of ``dt`` s (``delta`` is not used by this model)."""
    fill_rigid_body(rec, params.mass_kg, params.gravity_m_s2, dt, params.J, params.drag)
    rec[0]["coupled_wrench"] = 1


def fill_dt(rec: np.ndarray, params: ModelParams, dt: float, delta: float = 0.0) -> None:
    """What of :func:`fill`'s record depends on the step: its length ``dt`` (s)."""
    rec[0]["dt_s"] = dt


@jit_inline
def f_coupled(x: np.ndarray, u: np.ndarray, p: Any, out: np.ndarray) -> None:
    """One step of the coupled model (eqs. (40)-(42) with the wrench in the dynamics):
    ``x`` (nx,) -> ``out`` (nx,), ``u = [F_b, M_b]`` (6,) held over ``p.dt_s``. ``out`` must
    not alias ``x``. Blocks after the wrench are random walks (copied)."""
    m, g, dt = p.mass_kg, p.gravity_m_s2, p.dt_s
    attitude_step_into(x, dt, out)
    # Translation: the rotors' force R(q) F_b in the world, constant acceleration over the step.
    bx, by, bz = rotate3(x, u[U_FORCE], u[U_FORCE + 1], u[U_FORCE + 2])
    ax, ay, az = bx / m, by / m, bz / m - g
    # Rotation: body torque M_b - omega x J omega.
    wx, wy, wz = x[X_OMEGA], x[X_OMEGA + 1], x[X_OMEGA + 2]
    cx, cy, cz = gyroscopic(wx, wy, wz, p.J_kg_m2)
    tx, ty, tz = u[U_TORQUE] - cx, u[U_TORQUE + 1] - cy, u[U_TORQUE + 2] - cz
    ax += x[X_F] / m
    ay += x[X_F + 1] / m
    az += x[X_F + 2] / m
    tx += x[X_M]
    ty += x[X_M + 1]
    tz += x[X_M + 2]
    fx, fy, fz = drag_force_or_zero(x, x[X_V], x[X_V + 1], x[X_V + 2], p)
    ax += fx / m
    ay += fy / m
    az += fz / m
    dwx, dwy, dwz = mv3(p.J_inv, tx, ty, tz)
    motion_step_into(x, dt, ax, ay, az, dwx, dwy, dwz, out)
    for i in range(X_F, x.shape[0]):
        out[i] = x[i]


@jit_inline
def wrench_gains(p: Any) -> tuple[float, float, float]:
    """``(dt^2/(2m), dt/m, dt)``: how the wrench enters the step (eq. (42)), ``d r_k / d F_h =
    dt^2/(2m) I``, ``d v_k / d F_h = dt/m I`` and ``d omega_k / d M_h = dt J^-1``."""
    dt, m = p.dt_s, p.mass_kg
    return 0.5 * dt * dt / m, dt / m, dt


@jit_inline
def tail_coupled(x: np.ndarray, u: np.ndarray, p: Any, out: np.ndarray) -> None:
    """The transition of the last ``k = out.shape[0]`` directions of the linear tail
    (:data:`LINEAR_TAIL` on), transposed, into ``out`` (k, n): row ``j`` the image of direction
    ``n - k + j``. The wrench's reach the position, velocity and rate by :func:`wrench_gains`
    and stay (random walks), as any later block's do."""
    k, n = out.shape
    out[:, :] = 0.0
    cr, cv, dt = wrench_gains(p)
    for j in range(k):
        d = n - k + j
        out[j, d] = 1.0
        if E_F <= d < E_F + 3:
            out[j, E_R + d - E_F] = cr
            out[j, E_V + d - E_F] = cv
        elif E_M <= d < E_M + 3:
            for i in range(3):
                out[j, E_OMEGA + i] = dt * p.J_inv[i, d - E_M]


@jit_inline
def F_coupled(x: np.ndarray, u: np.ndarray, p: Any, out: np.ndarray) -> None:
    """Error-state Jacobian of :func:`f_coupled` (n, n): the kinematic blocks'
    (:func:`~qukf.models.rigid_body.kinematic_jacobian_into`) plus the wrench's columns
    (:func:`wrench_gains`; ``d w_k / d w = I``, and the identity on any later random-walk
    block)."""
    kinematic_jacobian_into(x, u, p, out)
    cr, cv, dt = wrench_gains(p)
    Ji = p.J_inv
    for i in range(3):
        out[E_R + i, E_F + i] = cr
        out[E_V + i, E_F + i] = cv
        for j in range(3):
            out[E_OMEGA + i, E_M + j] = dt * Ji[i, j]


@jit
def physical_coupled(x: np.ndarray, p_arr: np.ndarray, out: np.ndarray) -> None:
    """The physical state (19,) of a coupled-model state: its first 19 numbers."""
    for i in range(out.shape[0]):
        out[i] = x[i]


register_model("coupled", PARAMS, f_coupled, F_coupled, physical_coupled, tail_coupled,
               LAYOUT.error_offset(LINEAR_TAIL))


COUPLED = RigidBodyModel("coupled", LAYOUT, PARAMS, f_coupled, F_coupled, physical_coupled, fill, fill_dt=fill_dt)


def with_blocks(name: str, blocks: tuple[Block, ...]) -> RigidBodyModel:
    """The coupled model with more random-walk blocks after the wrench (sensor biases, say):
    :meth:`RigidBodyModel.with_blocks`."""
    return COUPLED.with_blocks(blocks, name)
