"""Admittance outer loop: the reference moves like a virtual mass pushed by the
estimated human force, and its heading like a virtual inertia twisted by the estimated yaw torque.

    M_v r_ref_ddot + C_v r_ref_dot + K_v (r_ref - r_0) = F_h_hat      (world frame)
    J_v psi_ddot   + c_v psi_dot                        = M_hz_hat     (about world z)

Reference state ``ref`` (8,) = ``[r_ref (3, m), r_ref_dot (3, m/s), psi (rad), psi_dot (rad/s)]``;
its accelerations ``acc`` (4,) = ``[r_ref_ddot (3, m/s^2), psi_ddot (rad/s^2)]``. One control
step computes ``acc`` from the current reference, feeds ``(ref, acc)`` to the inner loops, then
advances the reference over ``T`` with ``acc`` held (exact for constant acceleration). The
fixed point of the discrete velocity update is the continuous one, ``F / C_v``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from qukf._jit import jit

if TYPE_CHECKING:
    from qukf.control.config import ControlConfig

REF_R = 0  # r_ref, 3
REF_V = 3  # r_ref_dot, 3
REF_PSI = 6  # reference yaw
REF_PSI_DOT = 7  # reference yaw rate
N_REF = 8



class AdmittanceParams(NamedTuple):
    """The admittance's virtual dynamics, as the kernels below read them."""

    mass_kg: float  # virtual mass M_v
    damping_n_s_m: float  # virtual damping C_v
    stiffness_n_m: float  # virtual stiffness K_v
    yaw_inertia_kg_m2: float  # yaw virtual inertia J_v
    yaw_damping_n_m_s: float  # yaw virtual damping c_v


def admittance_params(cfg: ControlConfig) -> AdmittanceParams:
    """The admittance's parameters from resolved gains (every one set)."""
    return AdmittanceParams(float(cfg.admittance_mass_kg), float(cfg.admittance_damping_n_s_m),  # type: ignore[arg-type]
                            float(cfg.admittance_stiffness_n_m), float(cfg.yaw_inertia_kg_m2),  # type: ignore[arg-type]
                            float(cfg.yaw_damping_n_m_s))  # type: ignore[arg-type]


def initial_reference(r0_m: np.ndarray | tuple[float, float, float], psi0_rad: float = 0.0) -> np.ndarray:
    """Reference at rest at ``r0_m`` with heading ``psi0_rad``: ``ref`` (8,)."""
    ref = np.zeros(N_REF)
    ref[REF_R : REF_R + 3] = r0_m
    ref[REF_PSI] = psi0_rad
    return ref


@jit
def admittance_accel_into(ref: np.ndarray, f_h_w: np.ndarray, m_hz: float, r0_w: np.ndarray,
                          p: AdmittanceParams, acc_out: np.ndarray) -> None:
    """``acc_out`` (4,) from the reference ``ref`` (8,), the estimated human force ``f_h_w``
    (3, N, world), the estimated yaw torque ``m_hz`` (N m) and the rest point ``r0_w`` (3, m)."""
    for i in range(3):
        acc_out[i] = (f_h_w[i] - p.damping_n_s_m * ref[REF_V + i]
                      - p.stiffness_n_m * (ref[REF_R + i] - r0_w[i])) / p.mass_kg
    acc_out[3] = (m_hz - p.yaw_damping_n_m_s * ref[REF_PSI_DOT]) / p.yaw_inertia_kg_m2


@jit
def admittance_advance(ref: np.ndarray, acc: np.ndarray, T: float) -> None:
    """Advance ``ref`` (8,) in place over ``T`` (s) with the accelerations ``acc`` (4,) held."""
    for i in range(3):
        ref[REF_R + i] += T * ref[REF_V + i] + 0.5 * T * T * acc[i]
        ref[REF_V + i] += T * acc[i]
    ref[REF_PSI] += T * ref[REF_PSI_DOT] + 0.5 * T * T * acc[3]
    ref[REF_PSI_DOT] += T * acc[3]


@jit
def reference_response(wrench: np.ndarray, ref0: np.ndarray, r0_w: np.ndarray, p: AdmittanceParams,
                       sample_time_s: float) -> np.ndarray:
    """The reference (n, 8) driven by a human wrench ``wrench`` (n, 6) sampled every
    ``sample_time_s``: the admittance model alone, for analysis and tests. Row k is the
    reference at step k (before the update)."""
    n = wrench.shape[0]
    out = np.empty((n, N_REF))
    ref = ref0.copy()
    acc = np.empty(4)
    for k in range(n):
        out[k] = ref
        admittance_accel_into(ref, wrench[k, 0:3], wrench[k, 5], r0_w, p, acc)
        admittance_advance(ref, acc, sample_time_s)
    return out
