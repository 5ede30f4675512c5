"""Estimation models of a rigid body guided by a person, and their parameters.

One module per model, each declaring its state once (:class:`~qukf.layout.StateLayout`) and
registering its compiled step and Jacobian for the type of its parameter record
(:mod:`qukf.dispatch`), shared by the QUKF and the EKF:

* :mod:`qukf.models.paper`: the paper's model, the observer state ``Upsilon``;
* :mod:`qukf.models.coupled`: the wrench as a random-walk state that drives the dynamics;
* :mod:`qukf.models.rigid_body`: what they share (kinematic blocks, one step, Jacobians);
* :mod:`qukf.models.params`: the physical constants they assume and the estimators' tuning.
"""

from qukf.models.coupled import COUPLED
from qukf.models.model import RigidBodyModel
from qukf.models.paper import PAPER
from qukf.models.params import (
    MODES,
    EstimatorConfig,
    FaultConfig,
    Mode,
    ModelNoise,
    ModelParams,
    SensorNoise,
)

# The models, by name.
MODELS: dict[str, RigidBodyModel] = {m.name: m for m in (PAPER, COUPLED)}

__all__ = [
    "COUPLED",
    "MODELS",
    "MODES",
    "PAPER",
    "EstimatorConfig",
    "FaultConfig",
    "Mode",
    "ModelNoise",
    "ModelParams",
    "RigidBodyModel",
    "SensorNoise",
]
