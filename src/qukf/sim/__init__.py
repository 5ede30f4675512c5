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

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from qukf.sim.config import PlantConfig, SensorConfig, SimConfig, load_sim_config
    from qukf.sim.loop import EstimateSeries, Estimator, SimResult, TruthEstimator, load_npz, simulate
    from qukf.sim.scenario import Scenario, Segment, default_scenario, hover_scenario, load_scenario

# The modules that hold the package's API, searched in this order when one of its names is first
# asked for: a module that needs only the configuration (qukf.sim.config) does not load the
# closed loop, which comes last.
_MODULES = ("config", "scenario", "loop")


def __getattr__(name: str) -> Any:
    if name in __all__:
        for home in _MODULES:
            module = importlib.import_module(f"qukf.sim.{home}")
            if hasattr(module, name):
                return getattr(module, name)
    raise AttributeError(f"module 'qukf.sim' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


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
