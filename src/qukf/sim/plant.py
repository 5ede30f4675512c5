"""The plant: a rigid body (the paper's eq. (18) for the transport) under the rotors' wrench,
linear drag and the human's wrench.

State ``x`` (13,) = ``[q_wb (4), r_w (3, m), v_w (3, m/s), omega_b (3, rad/s)]``
(:data:`qukf.layout.KINEMATIC`, offsets ``X_*``): the unit
quaternion (scalar first) rotating body vectors into the world, the centre-of-mass position and
velocity in the world frame, and the body angular rate. Input ``u = [F_b (3, N), M_b (3, N m)]``
(body frame): the rotors' wrench through the effectiveness matrix. Human wrench
``[F_h (3, N, world), M_h (3, N m, body)]``. Linear drag ``D = diag(d)`` (N per m/s, body axes).

    q_dot     = 1/2 q ⊗ [0, omega]
    r_dot     = v
    v_dot     = R(q) (F_b - D R(q)^T v) / m - g E_z + F_h / m
    omega_dot = J^-1 (M_b - omega x J omega + M_h)

The world force is ``R e_x F_x + R e_y F_y + R e_z F_z`` with each column of ``R`` from
``rotate3``: for the transport (``F_x = F_y = 0``, no drag) the extra terms are exact zeros and
the arithmetic is that of eq. (18).

Integration: classical RK4 with step ``T / n_sub``, the input ``u`` held over the whole ``T``
(zero-order hold), the human wrench evaluated at each RK4 stage time from the scenario table,
and ``q`` renormalised after every substep.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from qukf._jit import jit, jit_inline
from qukf.layout import KINEMATIC
from qukf.quaternion._kernels import rotate3, unrotate3
from qukf.sim.scenario import wrench_at_into

if TYPE_CHECKING:
    from qukf.sim.config import PlantConfig
    from qukf.sim.scenario import Scenario
    from qukf.vehicles import Vehicle

# The plant's state is the kinematic layout (qukf.layout.KINEMATIC), the physical one without the wrench.
X_Q = KINEMATIC.offset("q_wb")
X_R = KINEMATIC.offset("r_w")
X_V = KINEMATIC.offset("v_w")
X_W = KINEMATIC.offset("omega_b")
N_STATE = KINEMATIC.nx
# The derivative kernel below indexes the state directly, in this order.
assert (X_Q, X_R, X_V, X_W, N_STATE) == (0, 4, 7, 10, 13)



class PlantParams(NamedTuple):
    """The rigid body and the world, as the kernels below read them (:func:`plant_params`)."""

    mass_kg: float  # m_s
    gravity_m_s2: float  # g
    J: np.ndarray  # (9,) kg m^2, row-major, body frame
    J_inv: np.ndarray  # (9,) J^-1, row-major
    drag: np.ndarray  # (3,) linear drag d, N per m/s, body axes


def plant_params(vehicle: Vehicle, plant: PlantConfig) -> PlantParams:
    """The vehicle's mass, inertia and drag, and the world's gravity, for the kernels."""
    J = vehicle.inertia
    return PlantParams(float(vehicle.mass_kg), float(plant.gravity_m_s2), np.ascontiguousarray(J.reshape(9)),
                       np.ascontiguousarray(np.linalg.inv(J).reshape(9)),
                       np.array(vehicle.drag, dtype=np.float64))


def initial_state(r0_m: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """At rest and level at ``r0_m`` (m, world): ``x`` (13,)."""
    x = np.zeros(N_STATE)
    x[X_Q] = 1.0
    x[X_R : X_R + 3] = r0_m
    return x


@jit
def derivative_into(x: np.ndarray, u: np.ndarray, wrench: np.ndarray, p: PlantParams,
                    out: np.ndarray) -> None:
    """``out = x_dot`` (13,) for the rotors' body wrench ``u`` (6,) and the human wrench ``wrench`` (6,)."""
    qw, qx, qy, qz = x[0], x[1], x[2], x[3]
    wx, wy, wz = x[10], x[11], x[12]
    # q_dot = 1/2 q ⊗ [0, omega]  (eq. (15), omega in the body frame)
    out[0] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[1] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[2] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[3] = 0.5 * (qw * wz + qx * wy - qy * wx)
    out[4] = x[7]
    out[5] = x[8]
    out[6] = x[9]
    m = p.mass_kg
    q = x[0:4]
    # The body axes in the world: the columns of R(q).
    ax, ay, az = rotate3(q, 1.0, 0.0, 0.0)
    cx, cy, cz = rotate3(q, 0.0, 1.0, 0.0)
    bx, by, bz = rotate3(q, 0.0, 0.0, 1.0)
    # Body force: the rotors' minus the linear drag of the body velocity v_b = R^T v.
    vx, vy, vz = x[7], x[8], x[9]
    d = p.drag
    fx = u[0] - d[0] * (ax * vx + ay * vy + az * vz)
    fy = u[1] - d[1] * (cx * vx + cy * vy + cz * vz)
    fz = u[2] - d[2] * (bx * vx + by * vy + bz * vz)
    out[7] = (ax * fx + cx * fy + bx * fz + wrench[0]) / m
    out[8] = (ay * fx + cy * fy + by * fz + wrench[1]) / m
    out[9] = (az * fx + cz * fy + bz * fz + wrench[2]) / m - p.gravity_m_s2
    J = p.J
    Ji = p.J_inv
    hx = J[0] * wx + J[1] * wy + J[2] * wz
    hy = J[3] * wx + J[4] * wy + J[5] * wz
    hz = J[6] * wx + J[7] * wy + J[8] * wz
    tx = u[3] + wrench[3] - (wy * hz - wz * hy)
    ty = u[4] + wrench[4] - (wz * hx - wx * hz)
    tz = u[5] + wrench[5] - (wx * hy - wy * hx)
    out[10] = Ji[0] * tx + Ji[1] * ty + Ji[2] * tz
    out[11] = Ji[3] * tx + Ji[4] * ty + Ji[5] * tz
    out[12] = Ji[6] * tx + Ji[7] * ty + Ji[8] * tz


@jit
def _axpy_into(x: np.ndarray, a: float, k: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        out[i] = x[i] + a * k[i]


@jit
def normalize_quaternion(x: np.ndarray) -> None:
    """Rescale ``x[0:4]`` to unit norm in place."""
    inv = 1.0 / math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + x[3] * x[3])
    for i in range(4):
        x[i] *= inv


@jit
def integrate_zoh(x: np.ndarray, u: np.ndarray, t0: float, T: float, n_sub: int, table: np.ndarray,
                  ramp: float, p: PlantParams) -> None:
    """Advance ``x`` (13,) in place from ``t0`` to ``t0 + T`` (s) with ``u`` (6,) held.

    ``n_sub`` RK4 substeps; the human wrench is evaluated from the scenario ``table`` at
    each stage time ``t, t + h/2, t + h``; ``q`` is renormalised after every substep.
    (:func:`integrate_zoh_sampled` recording nothing.)
    """
    integrate_zoh_sampled(x, u, t0, T, n_sub, table, ramp, p, 0, np.empty((0, N_STATE)), np.empty((0, 3)))


@jit_inline
def _rk4_substep(x: np.ndarray, u: np.ndarray, h: float, w0: np.ndarray, wm: np.ndarray, w1: np.ndarray,
                 p: PlantParams, k1: np.ndarray, k2: np.ndarray, k3: np.ndarray, k4: np.ndarray,
                 xs: np.ndarray) -> None:
    """One RK4 substep of ``h`` s in place, the human wrench ``w0, wm, w1`` at its start, middle
    and end, then ``q`` renormalised: the arithmetic of one substep of :func:`integrate_zoh`."""
    derivative_into(x, u, w0, p, k1)
    _axpy_into(x, 0.5 * h, k1, xs)
    derivative_into(xs, u, wm, p, k2)
    _axpy_into(x, 0.5 * h, k2, xs)
    derivative_into(xs, u, wm, p, k3)
    _axpy_into(x, h, k3, xs)
    derivative_into(xs, u, w1, p, k4)
    for i in range(N_STATE):
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    normalize_quaternion(x)


@jit
def specific_force_into(x: np.ndarray, u: np.ndarray, wrench: np.ndarray, p: PlantParams, scratch: np.ndarray,
                        out: np.ndarray) -> None:
    """The specific force ``f_b = R^T (v_dot + g E_z)`` (3,, m/s^2, body) at the state ``x``
    (13,) under the rotors' wrench ``u`` and the human wrench ``wrench``, from the plant's own
    derivative (:func:`derivative_into`): ``(F_b - D v_b + R^T F_h) / m``, what an ideal
    accelerometer at the centre of mass reads. ``scratch`` (13,)."""
    derivative_into(x, u, wrench, p, scratch)
    fx, fy, fz = unrotate3(x, scratch[7], scratch[8], scratch[9] + p.gravity_m_s2)
    out[0], out[1], out[2] = fx, fy, fz


@jit
def integrate_zoh_sampled(x: np.ndarray, u: np.ndarray, t0: float, T: float, n_sub: int, table: np.ndarray,
                          ramp: float, p: PlantParams, every: int, x_samples: np.ndarray,
                          f_samples: np.ndarray) -> None:
    """:func:`integrate_zoh`, recording the state after every ``every`` substeps: row ``j`` of
    ``x_samples`` (n_sub / every, 13) and of ``f_samples`` (n_sub / every, 3) at
    ``t0 + (j + 1) every h`` (``h = T / n_sub``), the latter the specific force there
    (:func:`specific_force_into`, with the input held over the step that ends there: an IMU
    sampling at the end of each of its intervals). ``every <= 0`` records nothing (the
    sample arrays are not touched)."""
    h = T / n_sub
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    xs = np.empty(N_STATE)
    w0 = np.empty(6)
    wm = np.empty(6)
    w1 = np.empty(6)
    wrench_at_into(t0, table, ramp, w1)
    for s in range(n_sub):
        t = t0 + s * h
        w0[:] = w1
        wrench_at_into(t + 0.5 * h, table, ramp, wm)
        wrench_at_into(t + h, table, ramp, w1)
        _rk4_substep(x, u, h, w0, wm, w1, p, k1, k2, k3, k4, xs)
        if every > 0 and (s + 1) % every == 0:
            j = (s + 1) // every - 1
            x_samples[j] = x
            specific_force_into(x, u, w1, p, k1, f_samples[j])


def step(x: np.ndarray, u: np.ndarray, t0: float, vehicle: Vehicle, plant: PlantConfig,
         scenario: Scenario) -> np.ndarray:
    """Convenience wrapper: the state (13,) one sample time ``T`` after ``x`` at ``t0`` under the
    rotors' body wrench ``u`` (6,)."""
    out = np.array(x, dtype=float)
    integrate_zoh(out, np.asarray(u, dtype=float), float(t0), plant.sample_time_s, plant.rk4_substeps,
                  scenario.table(), scenario.ramp_s, plant_params(vehicle, plant))
    return out
