"""Estimation models of the payload-transport system and their parameters.

One model definition per mode (``paper``: the paper's observer state ``Upsilon``, SPEC §7;
``coupled``: the wrench as a random-walk state that drives the dynamics, SPEC §7b), written as
compiled in-place functions on flat float64 arrays, shared by the QUKF and the EKF.
"""

from qukf.models.params import (
    MODES,
    CoupledNoiseConfig,
    EstimatorConfig,
    Mode,
    ModelParams,
    NoiseConfig,
)
from qukf.models.transport import (
    NE,
    NR,
    NU,
    NW,
    NX,
    NY,
    F_transport,
    H_pose_rate,
    f_transport,
    h_pose_rate,
    pack_args,
    so3_right_jacobian_into,
    state_from_physical,
    upsilon_transition,
    wrench_from_state,
    wrench_jacobian,
)

__all__ = [
    "MODES",
    "NE",
    "NR",
    "NU",
    "NW",
    "NX",
    "NY",
    "CoupledNoiseConfig",
    "EstimatorConfig",
    "F_transport",
    "H_pose_rate",
    "Mode",
    "ModelParams",
    "NoiseConfig",
    "f_transport",
    "h_pose_rate",
    "pack_args",
    "so3_right_jacobian_into",
    "state_from_physical",
    "upsilon_transition",
    "wrench_from_state",
    "wrench_jacobian",
]
