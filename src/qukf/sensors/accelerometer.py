"""The accelerometer: the specific force in the body frame (m/s^2) at the centre of mass, with a bias.

**Its model** (the coupled model, :mod:`qukf.models.coupled`). The coupled model's
translational dynamics are ``m v_dot = R(q) F_b + F_drag + F_h - m g E_z`` with
``F_drag = -R D R^T v`` (:mod:`qukf.models.rigid_body`); an accelerometer reads the
acceleration less gravity, in the body frame, ``f_b = R^T (v_dot + g E_z)``, plus its bias:

    f_b = (F_b + R(q)^T (F_h + F_drag)) / m + b_a = (F_b - D R(q)^T v + R(q)^T F_h) / m + b_a

with ``F_b = u[0:3]`` the rotors' body force (the input held over the last interval), ``F_h``
the human force (world) and ``b_a`` the bias block ``accel_bias_b`` (body,
:data:`qukf.sensors.imu.ACCEL_BIAS`). The acceleration is the state's: the human force enters
the reading exactly as it enters the dynamics, so the reading observes it directly (the bias
and the force are told apart by the position, which the force moves and the bias does not).

**The paper mode does not use it.** The paper's model (40) has no human force in ``v_dot``:
its wrench is the observer's output ``Upsilon + delta v`` (eq. (35)), which was built
(eqs. (32)-(36)) precisely so that no acceleration is needed. An accelerometer reading holds
``F_h / m``, which that process model says is not there; fusing it would make the velocity
model and the reading contradict each other whenever a person pushes. So the paper mode keeps
the paper's sensors (and the gyro, whose model it shares) when the set has an IMU, and the
accelerometer is a measurement of the coupled mode only.

Jacobian (left perturbation ``q = exp(phi) ⊗ q_hat``, so ``R^T = R_hat^T (I - [phi]x)`` to
first order, and ``d (R^T w) / d phi = R_hat^T [w]x``):

    d f_b / d phi = (R^T [F_h]x - D R^T [v]x) / m,   d f_b / d v = -D R^T / m,
    d f_b / d F_h = R^T / m,                          d f_b / d b_a = I.

Simulated from the truth :data:`qukf.sensors.imu.IMU_TRUTH`: ``f_b + b_a + n`` with the true
specific force and the true bias, ``n ~ N(0, 0.35^2 I)`` m/s^2 per sample by default.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qukf._jit import jit, jit_inline
from qukf.layout import PHYSICAL, StateLayout
from qukf.quaternion._kernels import rotate3, unrotate3
from qukf.sensors.base import SensorUnit
from qukf.sensors.imu import ACCEL_BIAS, ACCEL_NOISE_M_S2, SPECIFIC_FORCE, reading_into

DTYPE = np.dtype([("accelerometer", np.int64), ("v", np.int64), ("F", np.int64), ("b", np.int64),
                  ("v_err", np.int64), ("F_err", np.int64), ("b_err", np.int64), ("rot_err", np.int64),
                  ("f_true", np.int64), ("b_true", np.int64)])


@jit_inline
def h_accelerometer(x: np.ndarray, u: np.ndarray, p: Any, s: Any, out: np.ndarray, o: int) -> None:
    """``out[o : o + 3] = (F_b - D R^T v + R^T F_h) / m + b_a`` (m/s^2, body) of the state ``x``
    under the input ``u`` and the model's parameter record ``p`` (mass, drag)."""
    m = p.mass_kg
    iF, ib = s.F, s.b
    fx, fy, fz = unrotate3(x, x[iF], x[iF + 1], x[iF + 2])  # q_wb leads the state
    ax, ay, az = u[0] + fx, u[1] + fy, u[2] + fz
    if p.has_drag:
        iv = s.v
        d = p.drag_n_per_m_s
        bx, by, bz = unrotate3(x, x[iv], x[iv + 1], x[iv + 2])
        ax -= d[0] * bx
        ay -= d[1] * by
        az -= d[2] * bz
    out[o] = ax / m + x[ib]
    out[o + 1] = ay / m + x[ib + 1]
    out[o + 2] = az / m + x[ib + 2]


@jit
def _cross_row(out: np.ndarray, r: int, c: int, s: float, ax: float, ay: float, az: float, bx: float, by: float,
               bz: float) -> None:
    """``out[r, c : c + 3] += s (a x b)``."""
    out[r, c] += s * (ay * bz - az * by)
    out[r, c + 1] += s * (az * bx - ax * bz)
    out[r, c + 2] += s * (ax * by - ay * bx)


@jit_inline
def H_accelerometer(x: np.ndarray, u: np.ndarray, p: Any, s: Any, out: np.ndarray, r: int) -> None:
    """Rows ``r : r + 3`` of the Jacobian (zero on entry), see the module docstring: row ``i`` of
    ``R^T`` is ``c_i^T``, with ``c_i = R e_i`` the body axis ``i`` in the world, and row ``i``
    of ``R^T [w]x`` is ``(c_i x w)^T``."""
    inv_m = 1.0 / p.mass_kg
    iF, iv = s.F, s.v
    eF, ev, eb, er = s.F_err, s.v_err, s.b_err, s.rot_err
    Fx, Fy, Fz = x[iF], x[iF + 1], x[iF + 2]
    vx, vy, vz = x[iv], x[iv + 1], x[iv + 2]
    d = p.drag_n_per_m_s
    for i in range(3):
        cx, cy, cz = rotate3(x, 1.0 if i == 0 else 0.0, 1.0 if i == 1 else 0.0, 1.0 if i == 2 else 0.0)
        _cross_row(out, r + i, er, inv_m, cx, cy, cz, Fx, Fy, Fz)
        out[r + i, eF] = inv_m * cx
        out[r + i, eF + 1] = inv_m * cy
        out[r + i, eF + 2] = inv_m * cz
        if p.has_drag:
            di = d[i] * inv_m
            _cross_row(out, r + i, er, -di, cx, cy, cz, vx, vy, vz)
            out[r + i, ev] = -di * cx
            out[r + i, ev + 1] = -di * cy
            out[r + i, ev + 2] = -di * cz
        out[r + i, eb + i] = 1.0


@jit
def simulate_accelerometer(x_true: np.ndarray, noise: np.ndarray, s: Any, out: np.ndarray, o: int, k: int) -> None:
    """``out[o : o + 3] = f_b + b_a + noise[k : k + 3]`` from the truth :data:`IMU_TRUTH`."""
    reading_into(x_true, s.f_true, s.b_true, noise, k, out, o)


class Accelerometer(SensorUnit):
    """The accelerometer: specific force in the body frame, 0.35^2 (m/s^2)^2 per sample."""

    name = "accelerometer"
    ny, m, noise_dim = 3, 3, 3
    unit = "m/s^2"
    variance = (ACCEL_NOISE_M_S2**2,) * 3
    measures = None
    reads = ("q_wb", "v_w", "F_h", ACCEL_BIAS.name)
    requires = ("q_wb", "v_w", "F_h")
    bias_blocks = (ACCEL_BIAS,)
    imu = True
    dtype = DTYPE
    h = h_accelerometer
    H = H_accelerometer
    simulate = simulate_accelerometer
    tail_affine = True  # R^T F_h / m + b_a: affine in F_h and the bias with q_wb and v_w held

    @classmethod
    def fields(cls, layout: StateLayout, truth: StateLayout = PHYSICAL) -> dict[str, int]:
        """The offsets of ``v_w``, ``F_h`` and the bias in the model state and its error state,
        and those of the specific force and the bias in the truth (-1 when the truth has none)."""
        for b in cls.reads:
            if b not in layout:
                raise ValueError(f"sensor {cls.name}: the {layout.name} state has no block {b!r} to measure")
        return {"v": layout.offset("v_w"), "F": layout.offset("F_h"), "b": layout.offset(ACCEL_BIAS.name),
                "v_err": layout.error_offset("v_w"), "F_err": layout.error_offset("F_h"),
                "b_err": layout.error_offset(ACCEL_BIAS.name), "rot_err": layout.error_offset("q_wb"),
                "f_true": truth.offset_or(SPECIFIC_FORCE.name), "b_true": truth.offset_or(ACCEL_BIAS.name)}


Accelerometer.register()
