"""The simulated world: a multirotor (:mod:`qukf.vehicles`; by default the paper's two quadrotors
rigidly carrying a beam) guided by a person.

- :mod:`qukf.sim.config`: plant (simulation settings), vehicle, sensor and run configuration;
- :mod:`qukf.sim.plant`: the rigid body of eq. (18) under the rotors' wrench and linear drag, RK4 with
  zero-order hold;
- :mod:`qukf.sim.allocation`: the vehicle's allocation (for the transport eqs. (19)-(25) and rotor
  mixing, eq. (16)) with saturation, and the wrench of the clipped rotors;
- :mod:`qukf.sim.sensors`: noisy measurements from one seeded generator;
- :mod:`qukf.sim.scenario`: the human wrench as data;
- :mod:`qukf.sim.loop`: the closed loop, :class:`TruthEstimator` and :class:`SimResult`.

Nothing here imports the estimator layer (``qukf.filters``, ``qukf.estimators``, ``qukf.models``).
"""

from qukf.sim.config import PlantConfig, SensorConfig, SimConfig, load_sim_config
from qukf.sim.loop import EstimateSeries, Estimator, SimResult, TruthEstimator, load_npz, simulate
from qukf.sim.scenario import Scenario, Segment, default_scenario, hover_scenario, load_scenario

__all__ = [
    "EstimateSeries",
    "Estimator",
    "PlantConfig",
    "Scenario",
    "Segment",
    "SensorConfig",
    "SimConfig",
    "SimResult",
    "TruthEstimator",
    "default_scenario",
    "hover_scenario",
    "load_npz",
    "load_scenario",
    "load_sim_config",
    "simulate",
]
