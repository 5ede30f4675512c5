"""Rotor geometry in our body frame (FLU, origin at the centre of mass), from the logs' vehicles.

A :class:`RotorGeometry` says, for rotor ``i`` of thrust ``T_i`` (N, along its axis ``a_i``),
the force and torque it applies to the body (FLU)::

    F_i = T_i a_i
    M_i = p_i x (T_i a_i) + spin_i c_i T_i a_i

with ``p_i`` its position (m), ``spin_i`` = +1 or -1 the sign of its reaction torque about its
own axis, and ``c_i`` >= 0 its torque per thrust (m). :meth:`RotorGeometry.wrench` sums them
into the 6-vector ``[F_b, M_b]`` the estimators take as input.

Two vehicles are known here:

* :func:`acsl_x8_geometry`: the ACSL X8 coaxial octocopter of the ACSL flight logs. Its
  mixer (``include/flightstack/control/vehicle_info.hpp`` of the ACSL flight stack, FRD,
  z down) puts motor ``i`` at ``(sx_i l_x, sy_i l_y)`` with a yaw torque ``yaw_i c f_i``
  about +z (down); in FRD a thrust ``f_i`` acts along -z, so
  ``U2 = sum -y_i f_i`` (roll), ``U3 = sum x_i f_i`` (pitch), ``U4 = sum yaw_i c f_i``.
  In FLU (``y -> -y``, ``z -> -z``) the yaw sign flips: ``spin_i = -yaw_i``.
  The logged per-motor thrusts ``T1..T8`` reproduce the logged ``U1..U4`` through it to the
  logs' printing precision (see ``tests/test_logs_acsl.py``).
* :func:`px4_rotor_geometry`: any PX4 multirotor, from its ``CA_ROTOR*`` parameters. PX4's
  control allocation (``ActuatorEffectivenessRotors``) models rotor ``i`` in FRD as thrust
  ``CT_i u_i a_i`` and moment ``CT_i u_i (p_i x a_i) - CT_i u_i KM_i a_i``. The half turn about
  x keeps cross products, so in FLU ``spin_i c_i = -KM_i``: ``c_i = |KM_i|``,
  ``spin_i = -sign(KM_i)``. With the usual downward axis ``a = (0, 0, -1)`` FRD, ``KM > 0``
  gives a yaw torque about +z FRD (down), i.e. about -z FLU: for the jMAVSim quadrotor of
  PX4's simulator that is rotors 0 and 1, as the simulator's source says.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from qukf.logs.core import Array, LogError, _readonly
from qukf.logs.frames import ned_frd_vectors_to_ours

# A rotor axis read from parameters must be a direction: shorter than this it is unset (zero).
AXIS_MIN_NORM = 1e-6


@dataclass(frozen=True)
class RotorGeometry:
    """``n`` rotors in the body frame (FLU, origin at the centre of mass).

    ``position_m`` (n, 3) m; ``axis`` (n, 3) unit vectors, the direction of each rotor's thrust
    (``[0, 0, 1]`` for a flat multirotor); ``spin`` (n,) +1/-1 and ``torque_per_thrust_m``
    (n,) >= 0 m: the reaction torque ``spin_i c_i T_i a_i`` (see the module docstring);
    ``max_thrust_n`` (n,) N, ``min_thrust_n`` (n,) N or ``None`` when the source does not
    say; ``source``: where the numbers come from. The arrays are read-only copies.
    """

    position_m: Array
    axis: Array
    spin: Array
    torque_per_thrust_m: Array
    max_thrust_n: Array | None = None
    min_thrust_n: Array | None = None
    source: str = ""

    def __post_init__(self) -> None:
        p = _readonly(self.position_m, np.float64)
        a = _readonly(self.axis, np.float64)
        s = _readonly(self.spin, np.float64)
        c = _readonly(self.torque_per_thrust_m, np.float64)
        n = p.shape[0] if p.ndim == 2 else -1
        if p.shape != (n, 3) or a.shape != (n, 3) or s.shape != (n,) or c.shape != (n,) or n < 1:
            raise LogError(f"rotor geometry: position_m and axis must be (n, 3), spin and torque_per_thrust_m (n,); "
                           f"got {p.shape}, {a.shape}, {s.shape}, {c.shape}")
        if not np.allclose(np.linalg.norm(a, axis=1), 1.0, rtol=0.0, atol=1e-9):
            raise LogError("rotor geometry: every axis must be a unit vector")
        if not np.all(np.abs(s) == 1.0):
            raise LogError(f"rotor geometry: spin must be +1 or -1, got {s.tolist()}")
        if np.any(c < 0.0) or not np.all(np.isfinite(c)):
            raise LogError(f"rotor geometry: torque_per_thrust_m must be finite and >= 0, got {c.tolist()}")
        object.__setattr__(self, "position_m", p)
        object.__setattr__(self, "axis", a)
        object.__setattr__(self, "spin", s)
        object.__setattr__(self, "torque_per_thrust_m", c)
        for name in ("max_thrust_n", "min_thrust_n"):
            v = getattr(self, name)
            if v is not None:
                v = _readonly(v, np.float64)
                if v.shape != (n,):
                    raise LogError(f"rotor geometry: {name} must have shape ({n},), got {v.shape}")
                object.__setattr__(self, name, v)

    @property
    def n_rotors(self) -> int:
        return int(self.position_m.shape[0])

    def effectiveness(self) -> Array:
        """(6, n): column ``i`` is rotor ``i``'s ``[F_b, M_b]`` per newton of its thrust."""
        force = self.axis
        moment = np.cross(self.position_m, self.axis) + (self.spin * self.torque_per_thrust_m)[:, None] * self.axis
        return np.concatenate([force, moment], axis=1).T

    def wrench(self, thrust_n: ArrayLike) -> Array:
        """(..., n) rotor thrusts (N) -> (..., 6) ``[F_b (N), M_b (N m)]``, body FLU."""
        thrust = np.asarray(thrust_n, dtype=np.float64)
        if thrust.shape[-1:] != (self.n_rotors,):
            raise ValueError(f"thrust_n must have shape (..., {self.n_rotors}), got {thrust.shape}")
        out: Array = thrust @ self.effectiveness().T
        return out


def body_wrench_from_thrust_torque(thrust_torque: ArrayLike) -> Array:
    """THE 4 -> 6 INPUT CONVERSION. (..., 4) ``[F_th, Mx, My, Mz]`` (total thrust along body +z
    in N, torques in N m, body FLU: the ``thrust_torque`` stream) -> (..., 6) ``[F_b, M_b]`` =
    ``[0, 0, F_th, Mx, My, Mz]``, the estimators' generalised input."""
    tt = np.asarray(thrust_torque, dtype=np.float64)
    if tt.shape[-1:] != (4,):
        raise ValueError(f"thrust_torque must have shape (..., 4), got {tt.shape}")
    out = np.zeros(tt.shape[:-1] + (6,))
    out[..., 2:] = tt
    return out


# --- The ACSL X8 (facts from the ACSL flight stack's vehicle description and mixer) ---------
ACSL_X8_LX_M = 0.0881269  # motor arm offset along x (m)
ACSL_X8_LY_M = 0.1083450  # motor arm offset along y (m)
ACSL_X8_C_M = 0.01  # propeller drag coefficient: yaw torque per thrust (m)
ACSL_X8_THRUST_LIMITS_N = (0.3, 9.5)  # each motor (N)
ACSL_X8_MASS_KG = 1.920
# Inertia about the centre of mass in FRD (kg m^2), as the flight stack states it.
ACSL_X8_INERTIA_FRD = ((2.271990e-02, -6.557000e-06, -1.003498e-03),
                       (-6.557000e-06, 2.202047e-02, 5.658400e-06),
                       (-1.003498e-03, 5.658400e-06, 1.614693e-02))
# Motor i (1..8) of the flight stack's mixer, FRD: signs of x and y, and of the yaw torque about
# +z FRD (down). Coaxial pairs (1, 6), (2, 5), (3, 8), (4, 7) share x, y with opposite yaw signs.
ACSL_X8_MIXER_FRD = ((+1, +1, +1), (+1, -1, -1), (-1, -1, +1), (-1, +1, -1),
                     (+1, -1, +1), (+1, +1, -1), (-1, +1, +1), (-1, -1, -1))
ACSL_X8_COAXIAL_PAIRS = ((1, 6), (2, 5), (3, 8), (4, 7))


def acsl_x8_mixer_frd() -> Array:
    """(4, 8): ``[U1, U2, U3, U4] = M @ [f_1 .. f_8]`` in the flight stack's own FRD terms
    (``U1`` total thrust along -z FRD, ``U2..U4`` roll, pitch, yaw torques about FRD axes)."""
    m = np.zeros((4, 8))
    for i, (sx, sy, syaw) in enumerate(ACSL_X8_MIXER_FRD):
        x, y = sx * ACSL_X8_LX_M, sy * ACSL_X8_LY_M
        m[:, i] = (1.0, -y, x, syaw * ACSL_X8_C_M)
    return m


def acsl_x8_geometry() -> RotorGeometry:
    """The ACSL X8's eight motors in our body frame (FLU), in the flight stack's order 1..8
    (rotor index ``i - 1``). The motors' height above the centre of mass is not stated: 0."""
    frd = np.array([[sx * ACSL_X8_LX_M, sy * ACSL_X8_LY_M, 0.0] for sx, sy, _ in ACSL_X8_MIXER_FRD])
    lo, hi = ACSL_X8_THRUST_LIMITS_N
    return RotorGeometry(
        position_m=ned_frd_vectors_to_ours(frd),
        axis=np.tile([0.0, 0.0, 1.0], (8, 1)),
        spin=-np.array([syaw for _, _, syaw in ACSL_X8_MIXER_FRD], dtype=np.float64),
        torque_per_thrust_m=np.full(8, ACSL_X8_C_M),
        max_thrust_n=np.full(8, hi), min_thrust_n=np.full(8, lo),
        source="ACSL flight stack vehicle_info.hpp (X8COPTER mixer), converted FRD -> FLU")


def acsl_x8_inertia_flu() -> Array:
    """(3, 3) kg m^2: the X8's inertia about its centre of mass in FLU, ``C I_frd C`` with
    ``C = diag(1, -1, -1)`` (the x-y and x-z products change sign, y-z does not)."""
    c = np.diag([1.0, -1.0, -1.0])
    out: Array = c @ np.array(ACSL_X8_INERTIA_FRD) @ c
    return out


# --- PX4: the geometry from the CA_ROTOR* parameters ---
def _param(parameters: Mapping[str, float], name: str, default: float | None = None) -> float:
    if name in parameters:
        return float(parameters[name])
    if default is None:
        raise LogError(f"missing parameter {name}")
    return default


def px4_rotor_geometry(parameters: Mapping[str, float]) -> RotorGeometry:
    """The rotors PX4 believes in, from its parameters, in our body frame (FLU).

    Reads ``CA_ROTOR_COUNT`` and, per rotor ``i``, ``CA_ROTOR{i}_PX/PY/PZ`` (FRD, m; ``PZ``
    defaults to 0), ``CA_ROTOR{i}_AX/AY/AZ`` (FRD; default ``(0, 0, -1)``, thrust upward),
    ``CA_ROTOR{i}_KM`` (m, PX4's moment ratio) and ``CA_ROTOR{i}_CT`` (N at full command; this
    is ``max_thrust_n``, what PX4 assumes, not necessarily the truth). The yaw sign mapping
    ``spin = -sign(KM)`` is explained in the module docstring. :class:`LogError` names a
    missing parameter.
    """
    n = int(_param(parameters, "CA_ROTOR_COUNT"))
    if n < 1:
        raise LogError(f"CA_ROTOR_COUNT must be >= 1, got {n}")
    pos, axis, spin, c, ct = [], [], [], [], []
    for i in range(n):
        p = [_param(parameters, f"CA_ROTOR{i}_PX"), _param(parameters, f"CA_ROTOR{i}_PY"),
             _param(parameters, f"CA_ROTOR{i}_PZ", 0.0)]
        a = np.array([_param(parameters, f"CA_ROTOR{i}_AX", 0.0), _param(parameters, f"CA_ROTOR{i}_AY", 0.0),
                      _param(parameters, f"CA_ROTOR{i}_AZ", -1.0)])
        norm = float(np.linalg.norm(a))
        if norm < AXIS_MIN_NORM:
            a, norm = np.array([0.0, 0.0, -1.0]), 1.0
        km = _param(parameters, f"CA_ROTOR{i}_KM")
        thrust = _param(parameters, f"CA_ROTOR{i}_CT")
        if not (math.isfinite(thrust) and thrust > 0.0):
            raise LogError(f"CA_ROTOR{i}_CT must be > 0, got {thrust}")
        pos.append(p)
        axis.append(a / norm)
        spin.append(-1.0 if km > 0.0 else 1.0)
        c.append(abs(km))
        ct.append(thrust)
    return RotorGeometry(position_m=ned_frd_vectors_to_ours(np.array(pos)),
                         axis=ned_frd_vectors_to_ours(np.array(axis)),
                         spin=np.array(spin), torque_per_thrust_m=np.array(c),
                         max_thrust_n=np.array(ct),
                         source="PX4 CA_ROTOR* parameters, converted FRD -> FLU")
