"""Controller gains, as a validated configuration.

The controllers run at ``1/T`` on the in-loop estimator's estimate. Every gain is a field of
:class:`ControlConfig` with its role documented next to it; :func:`~qukf.control.params.control_params`
turns the configuration (plus the vehicle's mass and inertia, which the controllers need for
their model-based terms) into one named record per controller.

Defaults for any vehicle. A field left ``None`` takes its default (:data:`DEFAULTS`), chosen
for the paper's transport system (the ``transport`` preset's mass and ``J_zz``,
:data:`REFERENCE_MASS_KG` and :data:`REFERENCE_YAW_INERTIA_KG_M2`, read from its vehicle file)
and written per unit mass and inertia, so that every vehicle gets the same closed-loop behaviour:

- the backstepping gains ``K1, K2`` (1/s) and every FNTSMC gain set accelerations; the
  controllers multiply them by the vehicle's mass and full inertia ``J``. They are the same
  numbers for every vehicle. The slow yaw loop (poles -1, -2 1/s) was chosen for the
  transport's small yaw authority (rotor drag alone, about 0.55 N m at hover, 0.17 rad/s^2);
  it asks for yaw accelerations any multirotor has;
- the admittance acts on the load: its virtual mass, damping and stiffness are scaled by
  ``m / REFERENCE_MASS_KG`` and the yaw admittance's virtual inertia and damping by
  ``J_zz / REFERENCE_YAW_INERTIA_KG_M2``. With the default scenario scaled the same way (:mod:`qukf.sim.scenario`), the
  reference moves along the same path for every vehicle.

For the transport the ratios are exactly 1, so its gains are exactly the documented numbers.
A vehicle file's ``[control]`` table and a run configuration's ``[control]`` override fields
(:meth:`ControlConfig.over`): the run's win over the vehicle's, which win over the defaults.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from qukf.configio import nonnegative, positive, require
from qukf.vehicles import TRANSPORT, preset

Vec3 = tuple[float, float, float]

# The reference vehicle of the default gains: the paper's transport system, from its vehicle file.
REFERENCE_MASS_KG = preset(TRANSPORT).mass_kg
REFERENCE_YAW_INERTIA_KG_M2 = float(preset(TRANSPORT).inertia[2, 2])

Scale = Literal["", "mass", "yaw_inertia"]


@dataclass(frozen=True)
class ControlConfig:
    """Admittance, backstepping and FNTSMC gains. Units are SI; frames as noted.

    Every field is optional: ``None`` takes the default of :data:`DEFAULTS` scaled to the
    vehicle (see the module docstring); the defaults are given in the comments, for the
    transport.
    """

    # --- Admittance (outer loop): M_v r_ref_ddot + C_v r_ref_dot + K_v (r_ref - r_0) = F_h_hat,
    # the same scalar on every world axis (times I_3). Defaults scale with m / REFERENCE_MASS_KG.
    # Virtual mass (kg; default 1.0): how sluggishly the reference starts moving under a push.
    admittance_mass_kg: float | None = None
    # Virtual damping (N s/m; default 1.59): steady reference speed = push / damping (2 N -> 1.26 m/s).
    admittance_damping_n_s_m: float | None = None
    # Virtual stiffness (N/m; default 0) pulling the reference back to r_0; 0 lets the load stay where left.
    admittance_stiffness_n_m: float | None = None
    # Yaw admittance J_v psi_ddot + c_v psi_dot = M_hz_hat (defaults scale with J_zz / REFERENCE_YAW_INERTIA_KG_M2):
    # virtual yaw inertia (kg m^2; default 1.0) ...
    yaw_inertia_kg_m2: float | None = None
    # ... and virtual yaw damping (N m s; default 1.59): steady yaw rate = twist / damping.
    yaw_damping_n_m_s: float | None = None

    # --- Backstepping position loop: e1 = r - r_ref, e2 = v - (r_ref_dot - K1 e1).
    # The error obeys e1'' + (K1 + K2) e1' + (1 + K1 K2) e1 = 0: with 2.5 and 2.5 the poles are
    # -2.5 +- 1.0j (1/s), well below the attitude loop's bandwidth. The same for every vehicle.
    # K1 (1/s; default 2.5): rate at which the virtual velocity pulls the position error to zero.
    backstepping_k1: float | None = None
    # K2 (1/s; default 2.5): rate at which the velocity error e2 is driven to zero.
    backstepping_k2: float | None = None

    # --- FNTSMC attitude loop: s = omega_e + lambda1 e + lambda2 sig(e)^gamma1,
    # s_dot = -k1 s - k2 sig(s)^rho, with e the vector part of q_e (about half the angle).
    # Gains are per body axis [roll x, pitch y, yaw z]. They set accelerations (the inertia
    # multiplies them), so neither the vehicle nor a very anisotropic J changes the response:
    # the same numbers for every vehicle. Near e = 0 the loop has the poles -k1 and -lambda1/2.
    # Yaw is slow on purpose: the transport's only yaw actuator is rotor drag (about 0.55 N m of
    # authority at hover, and the admittance's own yaw acceleration already takes up to 0.39 N m
    # of it in the default scenario); yaw errors do not move the load.
    # lambda1 (1/s; default [16, 16, 2]): linear part of the sliding surface; on the surface the
    # angle decays at lambda1/2 (8 1/s roll and pitch, 1 1/s yaw).
    fntsmc_lambda1: Vec3 | None = None
    # lambda2 (1/s; default [5, 5, 1]): weight of the terminal term sig(e)^gamma1, which speeds
    # up large errors.
    fntsmc_lambda2: Vec3 | None = None
    # gamma1 (-; default 1.5), in (1, 2): exponent of the terminal term; > 1 keeps the law nonsingular.
    fntsmc_gamma1: float | None = None
    # k1 (1/s; default [10, 10, 2]): linear reaching rate of the surface s.
    fntsmc_k1: Vec3 | None = None
    # k2 (rad^(1-rho)/s^(2-rho); default [0.1, 0.1, 0.02]): fast-terminal reaching term. Kept
    # small: its gain is unbounded near s = 0, so it amplifies estimation noise, and in discrete
    # time it chatters with an amplitude ~ (T k2 / 2)^(1/(1-rho)).
    fntsmc_k2: Vec3 | None = None
    # rho (-; default 0.5), in (0, 1): exponent of the terminal reaching term.
    fntsmc_rho: float | None = None

    # --- Feed-forward of the estimated wrench. With the force compensated, the load moves as
    # the admittance model says instead of being pushed off its reference.
    # Subtract the estimated human force F_h_hat in the position loop (default true).
    compensate_force: bool | None = None
    # Subtract the estimated human torque M_h_hat in the attitude loop (default true).
    compensate_torque: bool | None = None
    # Warm-up (s; default 1.0): the estimated wrench enters the admittance and the feed-forward
    # scaled by min(1, t / wrench_warmup_s), while the estimator settles from its initial
    # covariance (Table II's P0 gives the wrench 1 N^2: its first estimates jump by tenths of a
    # N and N m, which fed forward at once saturate the rotors). 0 uses the estimate from the start.
    wrench_warmup_s: float | None = None

    def __post_init__(self) -> None:
        def check(name: str, fn: Any) -> None:
            v = getattr(self, name)
            if v is not None:
                fn(v, name)

        check("admittance_mass_kg", positive)
        check("admittance_damping_n_s_m", positive)
        check("admittance_stiffness_n_m", nonnegative)
        check("wrench_warmup_s", nonnegative)
        check("yaw_inertia_kg_m2", positive)
        check("yaw_damping_n_m_s", positive)
        check("backstepping_k1", positive)
        check("backstepping_k2", positive)
        for name, fn in (("fntsmc_lambda1", positive), ("fntsmc_lambda2", nonnegative), ("fntsmc_k1", positive),
                         ("fntsmc_k2", nonnegative)):
            v = getattr(self, name)
            if v is not None:
                for i in range(3):
                    fn(v[i], f"{name}[{i}]")
        g1 = self.fntsmc_gamma1
        require(g1 is None or (math.isfinite(g1) and 1.0 < g1 < 2.0), "fntsmc_gamma1",
                f"must be in (1, 2), got {g1!r}")
        rho = self.fntsmc_rho
        require(rho is None or (math.isfinite(rho) and 0.0 < rho < 1.0), "fntsmc_rho",
                f"must be in (0, 1), got {rho!r}")

    def over(self, base: ControlConfig) -> ControlConfig:
        """The fields given here, the rest from ``base``."""
        return dataclasses.replace(base, **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                                            if getattr(self, f.name) is not None})

    def resolved(self, mass_kg: float, inertia_kg_m2: np.ndarray) -> ControlConfig:
        """Every field filled: the given ones as they are, the others the defaults of
        :data:`DEFAULTS` scaled to the vehicle of mass ``mass_kg`` (kg) and inertia
        ``inertia_kg_m2`` (3, 3; kg m^2)."""
        factor = {"": 1.0, "mass": mass_kg / REFERENCE_MASS_KG,
                  "yaw_inertia": float(np.asarray(inertia_kg_m2)[2, 2]) / REFERENCE_YAW_INERTIA_KG_M2}
        filled = {}
        for name, (value, scale) in DEFAULTS.items():
            if getattr(self, name) is None:
                filled[name] = value * factor[scale] if scale else value
        return dataclasses.replace(self, **filled)


# The default of every ControlConfig field, for the transport, and what it scales with (see the
# module docstring); x 1.0 is exact, so the transport's defaults are exactly these numbers.
DEFAULTS: dict[str, tuple[Any, Scale]] = {
    "admittance_mass_kg": (1.0, "mass"),
    "admittance_damping_n_s_m": (1.59, "mass"),
    "admittance_stiffness_n_m": (0.0, "mass"),
    "yaw_inertia_kg_m2": (1.0, "yaw_inertia"),
    "yaw_damping_n_m_s": (1.59, "yaw_inertia"),
    "backstepping_k1": (2.5, ""),
    "backstepping_k2": (2.5, ""),
    "fntsmc_lambda1": ((16.0, 16.0, 2.0), ""),
    "fntsmc_lambda2": ((5.0, 5.0, 1.0), ""),
    "fntsmc_gamma1": (1.5, ""),
    "fntsmc_k1": ((10.0, 10.0, 2.0), ""),
    "fntsmc_k2": ((0.1, 0.1, 0.02), ""),
    "fntsmc_rho": (0.5, ""),
    "compensate_force": (True, ""),
    "compensate_torque": (True, ""),
    "wrench_warmup_s": (1.0, ""),
}
