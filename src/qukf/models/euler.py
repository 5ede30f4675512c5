"""Euler-angle model of the rigid body: the baseline of the all-attitude study.

The model of the coupled mode with the attitude written as Euler angles instead
of a quaternion, for a standard (Euclidean) UKF such as :class:`qukf.ukf.UKF` with no
quaternion blocks. It is *expected to fail* near pitch = +-90 deg, where the Euler-angle
kinematics are singular; the study shows that failure, nothing here avoids it.

Angles: ZYX (yaw, pitch, roll), ``R(phi, theta, psi) = Rz(psi) Ry(theta) Rx(phi)`` rotates
body vectors into the world (world z up, body FLU), so that ``q_wb = qz(psi) ⊗
qy(theta) ⊗ qx(phi)``. Roll ``phi`` and yaw ``psi`` are defined on (-pi, pi], pitch
``theta`` on [-pi/2, pi/2] when converted from a quaternion (:func:`euler_from_quaternion`);
the filter's state angles are not wrapped (only the attitude innovation is, by the caller).

State (declared in :data:`LAYOUT`) ``[euler_zyx = (phi, theta, psi) (rad), r_w, v_w, omega_b,
F_h, M_h]`` (18,): the coupled model's state with ``q_wb`` replaced by the three angles, so its
error state lines up with the coupled model's ``[rotation (3), r, v, omega, F_h, M_h]`` and
takes the same ``Q``, ``R`` and ``P0`` diagonals, the rotation's variances given to the three
angles (:func:`coupled_overrides` renames the coupled model's overrides).

Input ``u`` (6,) = ``[F_b (3, N, body), M_b (3, N m, body)]``: the rotors' body force and
torque, as for the quaternion models. Measured by :class:`EulerAttitude` (the angles
themselves) with the position and rate sensors of :mod:`qukf.sensors`.

Discretisation over ``dt``, with ``u`` and ``omega`` held over the step as in
:mod:`qukf.models.rigid_body`:

* angles: the Euler-rate kinematics ``d(phi, theta, psi)/dt = W(phi, theta) omega_b``
  (:func:`euler_rates`), ``W = [[1, s_phi t_theta, c_phi t_theta], [0, c_phi, -s_phi],
  [0, s_phi / c_theta, c_phi / c_theta]]``, integrated by one classical RK4 step (so the
  discretisation error is O(T^5) away from the singularity and the failure is the
  kinematics', not a crude integrator's); ``W`` grows without bound as ``c_theta -> 0``;
* ``a = R(phi, theta, psi) F_b / m - g E_z + F_h / m``, ``r_k = r + T v + T^2/2 a``,
  ``v_k = v + T a`` (the same as the quaternion model);
* ``omega_k = omega + T J^-1 (M_b - omega x J omega + M_h)``; ``F_h``, ``M_h`` random walks.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import jit, jit_inline
from qukf.dispatch import register_model
from qukf.layout import StateLayout, vector
from qukf.models import coupled
from qukf.models.params import ModelNoise, ModelParams
from qukf.models.rigid_body import RIGID_BODY_FIELDS, fill_rigid_body
from qukf.sensors.base import DirectSensor
from qukf.sensors.direct import direct_dtype

Array = NDArray[np.float64]

ANGLES = "euler_zyx"
# The coupled model's blocks, with the quaternion replaced by the three angles (the rotation's
# sigma0 and q given to each of them).
_Q = coupled.LAYOUT.block("q_wb")
LAYOUT = StateLayout("euler", (
    vector(ANGLES, "rad", "ZYX: roll, pitch, yaw", sigma0=_Q.sigma0[0], q=_Q.q[0],
           description="attitude as Euler angles"),
    *coupled.LAYOUT.blocks[1:],
))
NX_EULER = LAYOUT.nx
NU_EULER = 6
X_ANGLES = LAYOUT.slice(ANGLES)
_XA, _XR, _XV, _XW = (LAYOUT.offset(b) for b in (ANGLES, "r_w", "v_w", "omega_b"))
_XF, _XM = LAYOUT.offset("F_h"), LAYOUT.offset("M_h")

PARAMS = np.dtype([*RIGID_BODY_FIELDS, ("euler_zyx", np.int64)])


def fill(rec: np.ndarray, params: ModelParams, dt: float, delta: float = 0.0) -> None:
    """The parameter record of a step of ``dt`` s (no drag: the study's body has none)."""
    fill_rigid_body(rec, params.mass_kg, params.gravity_m_s2, dt, params.J, params.drag)


def record(params: ModelParams, dt: float | None = None) -> np.ndarray:
    """The one-element parameter record of a step of ``dt`` (default ``params.sample_time_s``) s."""
    rec = np.zeros(1, dtype=PARAMS)
    fill(rec, params, params.sample_time_s if dt is None else dt)
    return rec


def coupled_overrides(noise: ModelNoise) -> ModelNoise:
    """The coupled model's noise overrides for this layout: ``q_wb``'s go to the angles."""
    def rename(table: dict[str, tuple[float, ...]]) -> dict[str, tuple[float, ...]]:
        return {(ANGLES if k == "q_wb" else k): v for k, v in table.items()}

    return ModelNoise(q=rename(noise.q), sigma0=rename(noise.sigma0))


@jit
def euler_rates(phi: float, theta: float, wx: float, wy: float, wz: float) -> tuple[float, float, float]:
    """ZYX Euler-angle rates ``(phi_dot, theta_dot, psi_dot)`` (rad/s) of the body rate
    ``omega_b`` (rad/s, body) at roll ``phi`` and pitch ``theta`` (rad): ``W(phi, theta) omega_b``.

    Singular at ``cos(theta) = 0`` (pitch +-90 deg): the roll and yaw rates divide by it.
    """
    sp, cp = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    a = wy * sp + wz * cp
    return wx + a * math.sin(theta) / ct, wy * cp - wz * sp, a / ct


@jit
def rotate_zyx(phi: float, theta: float, psi: float, bx: float, by: float, bz: float) -> tuple[float, float, float]:
    """``R(phi, theta, psi) b`` = ``Rz(psi) Ry(theta) Rx(phi) b``: the body vector ``b`` in the world."""
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    ss, cs = math.sin(psi), math.cos(psi)
    # Rx(phi) b, then Ry(theta), then Rz(psi).
    y1, z1 = cp * by - sp * bz, sp * by + cp * bz
    x2, z2 = ct * bx + st * z1, -st * bx + ct * z1
    return cs * x2 - ss * y1, ss * x2 + cs * y1, z2


@jit
def _angles_rk4(phi: float, theta: float, psi: float, wx: float, wy: float, wz: float,
                T: float) -> tuple[float, float, float]:
    """One RK4 step over ``T`` of the Euler-angle kinematics with ``omega_b`` held."""
    k1 = euler_rates(phi, theta, wx, wy, wz)
    h = 0.5 * T
    k2 = euler_rates(phi + h * k1[0], theta + h * k1[1], wx, wy, wz)
    k3 = euler_rates(phi + h * k2[0], theta + h * k2[1], wx, wy, wz)
    k4 = euler_rates(phi + T * k3[0], theta + T * k3[1], wx, wy, wz)
    s = T / 6.0
    return (phi + s * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            theta + s * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            psi + s * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]))


@jit_inline
def f_euler(x: np.ndarray, u: np.ndarray, p: object, out: np.ndarray) -> None:
    """One step of the Euler-angle model over ``p.dt_s``, ``x`` (18,) -> ``out`` (18,), ``u``
    (6,) ``[F_b, M_b]`` held over the step (see the module docstring). ``out`` must not alias ``x``."""
    m, g, T = p.mass_kg, p.gravity_m_s2, p.dt_s  # type: ignore[attr-defined]
    J, Ji = p.J_kg_m2, p.J_inv  # type: ignore[attr-defined]
    phi, theta, psi = x[_XA], x[_XA + 1], x[_XA + 2]
    wx, wy, wz = x[_XW], x[_XW + 1], x[_XW + 2]
    out[_XA], out[_XA + 1], out[_XA + 2] = _angles_rk4(phi, theta, psi, wx, wy, wz, T)
    # Translation: the body force in the world, constant acceleration over the step.
    bx, by, bz = rotate_zyx(phi, theta, psi, u[0], u[1], u[2])
    ax, ay, az = (bx + x[_XF]) / m, (by + x[_XF + 1]) / m, (bz + x[_XF + 2]) / m - g
    h2 = 0.5 * T * T
    for i in range(3):
        a = (ax, ay, az)[i]
        out[_XR + i] = x[_XR + i] + T * x[_XV + i] + h2 * a
        out[_XV + i] = x[_XV + i] + T * a
    # Rotation: J^-1 (M_b - omega x J omega + M_h).
    hx = J[0, 0] * wx + J[0, 1] * wy + J[0, 2] * wz
    hy = J[1, 0] * wx + J[1, 1] * wy + J[1, 2] * wz
    hz = J[2, 0] * wx + J[2, 1] * wy + J[2, 2] * wz
    tx = u[3] + x[_XM] - (wy * hz - wz * hy)
    ty = u[4] + x[_XM + 1] - (wz * hx - wx * hz)
    tz = u[5] + x[_XM + 2] - (wx * hy - wy * hx)
    out[_XW] = wx + T * (Ji[0, 0] * tx + Ji[0, 1] * ty + Ji[0, 2] * tz)
    out[_XW + 1] = wy + T * (Ji[1, 0] * tx + Ji[1, 1] * ty + Ji[1, 2] * tz)
    out[_XW + 2] = wz + T * (Ji[2, 0] * tx + Ji[2, 1] * ty + Ji[2, 2] * tz)
    for i in range(_XF, x.shape[0]):
        out[i] = x[i]


# The linear tail, the wrench's (qukf.dispatch): it enters the step as in the coupled model, and
# the error offsets are the coupled model's, so its transition is too.
LINEAR_TAIL = "F_h"
assert all(LAYOUT.error_offset(b) == coupled.LAYOUT.error_offset(b) for b in ("r_w", "v_w", "omega_b", "F_h", "M_h"))
register_model("euler", PARAMS, f_euler, None, tail=coupled.tail_coupled, tail_from=LAYOUT.error_offset(LINEAR_TAIL))


class EulerAttitude(DirectSensor):
    """The attitude sensor's reading as ZYX Euler angles, for the Euler model: ``y = euler_zyx``
    (3, rad). The caller turns the quaternion reading into angles next to the prediction
    (:func:`qukf.estimators.euler.euler_measurement`); its noise is the attitude sensor's."""

    name = "euler_attitude"
    unit = "rad"
    variance = (1e-4, 1e-4, 1e-4)
    measures = ANGLES
    reads = (ANGLES,)
    dtype = direct_dtype("euler_attitude")


EulerAttitude.register()


# --- conversions (vectorised NumPy; off the filter's hot path) -------------------------------
def euler_from_quaternion(q: ArrayLike) -> Array:
    """ZYX Euler angles ``[phi, theta, psi]`` (..., 3) rad of unit quaternions ``q_wb`` (..., 4).

    ``phi, psi`` in (-pi, pi], ``theta`` in [-pi/2, pi/2]; ``sin(theta)`` is clipped to
    [-1, 1] against round-off. At ``theta = +-pi/2`` only ``phi -+ psi`` is defined (gimbal
    lock): near it, small changes of ``q`` move ``phi`` and ``psi`` by large amounts.
    """
    qa = np.asarray(q, dtype=np.float64)
    w, x, y, z = qa[..., 0], qa[..., 1], qa[..., 2], qa[..., 3]
    phi = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    psi = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([phi, theta, psi], axis=-1)


def quaternion_from_euler(e: ArrayLike) -> Array:
    """Unit quaternions ``q_wb = qz(psi) ⊗ qy(theta) ⊗ qx(phi)`` (..., 4) of ZYX angles (..., 3) rad."""
    ea = np.asarray(e, dtype=np.float64)
    hp, ht, hs = 0.5 * ea[..., 0], 0.5 * ea[..., 1], 0.5 * ea[..., 2]
    cp, sp, ct, st, cs, ss = np.cos(hp), np.sin(hp), np.cos(ht), np.sin(ht), np.cos(hs), np.sin(hs)
    return np.stack([cp * ct * cs + sp * st * ss,
                     sp * ct * cs - cp * st * ss,
                     cp * st * cs + sp * ct * ss,
                     cp * ct * ss - sp * st * cs], axis=-1)


def body_rates_from_euler_rates(angles: ArrayLike, rates: ArrayLike) -> Array:
    """The body rates ``omega_b`` (..., 3) rad/s of ZYX angles (..., 3) rad changing at
    ``(phi', theta', psi')`` (..., 3) rad/s: ``W^-1`` applied, ``[phi' - psi' s_theta,
    theta' c_phi + psi' s_phi c_theta, -theta' s_phi + psi' c_phi c_theta]``, smooth everywhere
    (the inverse of :func:`euler_rates`, which is singular at ``c_theta = 0``)."""
    a, d = np.asarray(angles, dtype=np.float64), np.asarray(rates, dtype=np.float64)
    sp, cp, st, ct = np.sin(a[..., 0]), np.cos(a[..., 0]), np.sin(a[..., 1]), np.cos(a[..., 1])
    return np.stack([d[..., 0] - d[..., 2] * st, d[..., 1] * cp + d[..., 2] * sp * ct,
                     -d[..., 1] * sp + d[..., 2] * cp * ct], axis=-1)


def wrap_angle(a: ArrayLike) -> Array:
    """Angles (rad) wrapped to [-pi, pi)."""
    return np.asarray((np.asarray(a, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi)


def euler_state_from_physical(x_physical: ArrayLike) -> Array:
    """The Euler model's state (18,) of the physical state ``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` (19,)."""
    xp = np.asarray(x_physical, dtype=np.float64)
    if xp.shape != (NX_EULER + 1,):
        raise ValueError(f"the physical state must have shape ({NX_EULER + 1},), got {xp.shape}")
    return np.concatenate([euler_from_quaternion(xp[0:4]), xp[4:]])


def physical_from_euler_state(x: ArrayLike) -> Array:
    """The physical state ``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` (19,) of an Euler state (18,)."""
    xa = np.asarray(x, dtype=np.float64)
    return np.concatenate([quaternion_from_euler(xa[0:3]), xa[3:]])
