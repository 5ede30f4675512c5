"""Controller gains (SPEC §3), as a validated configuration and as the packed arrays the compiled
controllers read.

The controllers run at ``1/T`` on the in-loop estimator's estimate. Every gain is a field of
:class:`ControlConfig` with its role documented next to it; :func:`pack_control_params` turns
the configuration (plus the plant's mass and inertia, which the controllers need for their
model-based terms) into one float64 array per controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from qukf.configio import nonnegative, positive, require

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ControlConfig:
    """Admittance, backstepping and FNTSMC gains (SPEC §3). Units are SI; frames as noted."""

    # --- Admittance (outer loop): M_v r_ref_ddot + C_v r_ref_dot + K_v (r_ref - r_0) = F_h_hat,
    # the same scalar on every world axis (times I_3).
    # Virtual mass (kg): how sluggishly the reference starts moving under a push.
    admittance_mass_kg: float = 1.0
    # Virtual damping (N s/m): steady reference speed = push / damping (2 N -> 1.26 m/s).
    admittance_damping_n_s_m: float = 1.59
    # Virtual stiffness (N/m) pulling the reference back to r_0; 0 lets the load stay where left.
    admittance_stiffness_n_m: float = 0.0
    # Yaw admittance J_v psi_ddot + c_v psi_dot = M_hz_hat: virtual yaw inertia (kg m^2) ...
    yaw_inertia_kg_m2: float = 1.0
    # ... and virtual yaw damping (N m s): steady yaw rate = twist / damping.
    yaw_damping_n_m_s: float = 1.59

    # --- Backstepping position loop: e1 = r - r_ref, e2 = v - (r_ref_dot - K1 e1).
    # The error obeys e1'' + (K1 + K2) e1' + (1 + K1 K2) e1 = 0: with 2.5 and 2.5 the poles are
    # -2.5 +- 1.0j (1/s), well below the attitude loop's bandwidth.
    # K1 (1/s): rate at which the virtual velocity pulls the position error to zero.
    backstepping_k1: float = 2.5
    # K2 (1/s): rate at which the velocity error e2 is driven to zero.
    backstepping_k2: float = 2.5

    # --- FNTSMC attitude loop: s = omega_e + lambda1 e + lambda2 sig(e)^gamma1,
    # s_dot = -k1 s - k2 sig(s)^rho, with e the vector part of q_e (about half the angle).
    # Gains are per body axis [roll x, pitch y, yaw z]. They set accelerations (the inertia
    # multiplies them), so the very anisotropic J does not change the response. Near e = 0 the
    # loop has the poles -k1 and -lambda1/2. Yaw is slow on purpose: its only actuator is rotor
    # drag (about 0.55 N m of authority at hover, and the admittance's own yaw acceleration
    # already takes up to 0.39 N m of it in the default scenario); yaw errors do not move the load.
    # lambda1 (1/s): linear part of the sliding surface; on the surface the angle decays at
    # lambda1/2 (8 1/s roll and pitch, 1 1/s yaw).
    fntsmc_lambda1: Vec3 = (16.0, 16.0, 2.0)
    # lambda2 (1/s): weight of the terminal term sig(e)^gamma1, which speeds up large errors.
    fntsmc_lambda2: Vec3 = (5.0, 5.0, 1.0)
    # gamma1 (-), in (1, 2): exponent of the terminal term; > 1 keeps the law nonsingular.
    fntsmc_gamma1: float = 1.5
    # k1 (1/s): linear reaching rate of the surface s (10 1/s roll and pitch, 2 1/s yaw).
    fntsmc_k1: Vec3 = (10.0, 10.0, 2.0)
    # k2 (rad^(1-rho)/s^(2-rho)): fast-terminal reaching term. Kept small: its gain is unbounded
    # near s = 0, so it amplifies estimation noise, and in discrete time it chatters with an
    # amplitude ~ (T k2 / 2)^(1/(1-rho)).
    fntsmc_k2: Vec3 = (0.1, 0.1, 0.02)
    # rho (-), in (0, 1): exponent of the terminal reaching term.
    fntsmc_rho: float = 0.5

    # --- Feed-forward of the estimated wrench. With the force compensated, the load moves as
    # the admittance model says instead of being pushed off its reference (SPEC §3).
    compensate_force: bool = True
    # Subtract the estimated human torque M_h_hat in the attitude loop.
    compensate_torque: bool = True
    # Warm-up (s): the estimated wrench enters the admittance and the feed-forward scaled by
    # min(1, t / wrench_warmup_s), while the estimator settles from its initial covariance
    # (Table II's P0 gives the wrench 1 N^2: its first estimates jump by tenths of a N and N m,
    # which fed forward at once saturate the rotors). 0 uses the estimate from the start.
    wrench_warmup_s: float = 1.0

    def __post_init__(self) -> None:
        positive(self.admittance_mass_kg, "admittance_mass_kg")
        positive(self.admittance_damping_n_s_m, "admittance_damping_n_s_m")
        nonnegative(self.admittance_stiffness_n_m, "admittance_stiffness_n_m")
        nonnegative(self.wrench_warmup_s, "wrench_warmup_s")
        positive(self.yaw_inertia_kg_m2, "yaw_inertia_kg_m2")
        positive(self.yaw_damping_n_m_s, "yaw_damping_n_m_s")
        positive(self.backstepping_k1, "backstepping_k1")
        positive(self.backstepping_k2, "backstepping_k2")
        for i in range(3):
            positive(self.fntsmc_lambda1[i], f"fntsmc_lambda1[{i}]")
            nonnegative(self.fntsmc_lambda2[i], f"fntsmc_lambda2[{i}]")
            positive(self.fntsmc_k1[i], f"fntsmc_k1[{i}]")
            nonnegative(self.fntsmc_k2[i], f"fntsmc_k2[{i}]")
        g1 = self.fntsmc_gamma1
        require(math.isfinite(g1) and 1.0 < g1 < 2.0, "fntsmc_gamma1", f"must be in (1, 2), got {g1!r}")
        rho = self.fntsmc_rho
        require(math.isfinite(rho) and 0.0 < rho < 1.0, "fntsmc_rho", f"must be in (0, 1), got {rho!r}")


class ControlParams(NamedTuple):
    """The packed float64 parameter arrays of the three compiled controllers."""

    admittance: np.ndarray  # see qukf.control.admittance.pack_admittance_params
    backstepping: np.ndarray  # see qukf.control.backstepping.pack_backstepping_params
    fntsmc: np.ndarray  # see qukf.control.fntsmc.pack_fntsmc_params


def pack_control_params(
    cfg: ControlConfig, mass_kg: float, gravity_m_s2: float, inertia_kg_m2: np.ndarray
) -> ControlParams:
    """Gains and model constants (mass, gravity, inertia J (3, 3)) for the compiled controllers.

    Each controller module owns the layout of its array, next to the kernels that read it
    (numba's on-disk cache does not notice a constant changed in another file).
    """
    from qukf.control.admittance import pack_admittance_params
    from qukf.control.backstepping import pack_backstepping_params
    from qukf.control.fntsmc import pack_fntsmc_params

    return ControlParams(
        pack_admittance_params(cfg),
        pack_backstepping_params(cfg, mass_kg, gravity_m_s2),
        pack_fntsmc_params(cfg, inertia_kg_m2),
    )
