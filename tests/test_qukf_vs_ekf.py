"""The README's statement "QUKF and EKF agree on the default scenario to 3.5e-4 N".

Measured (seed 0, the whole 65 s default scenario, qukf-coupled in the loop, ekf-coupled beside
it on the same stream): the largest difference between their wrench estimates is 3.47e-4 N
(F_hz, at t = 36.56 s); the torque estimates differ by at most 2.8e-6 N m. The check is two-sided:
the difference must be at most the stated size, and it must not be zero (the two estimators
would give the same numbers if both names were wired to one filter).
"""

from __future__ import annotations

import numpy as np
import pytest

from qukf.runs.run import RunConfig, run_scenario
from qukf.sim.scenario import default_scenario

# The size the README states (N); not a tolerance to widen: if this fails, the README is wrong.
README_AGREEMENT_N = 3.5e-4


@pytest.fixture(scope="module")
def wrench_difference() -> np.ndarray:
    config = RunConfig()
    assert config.seed == 0 and config.duration_s == 65.0 and config.vehicle.name == "transport"  # as the README
    result, _ = run_scenario(config, default_scenario(config.vehicle), "qukf-coupled", progress=False,
                             estimators=("qukf-coupled", "ekf-coupled"))
    return np.asarray(result.estimates["qukf-coupled"].wrench - result.estimates["ekf-coupled"].wrench)


def test_the_coupled_qukf_and_ekf_agree_to_the_readme_s_size(wrench_difference: np.ndarray) -> None:
    assert np.all(np.isfinite(wrench_difference))
    assert np.max(np.abs(wrench_difference)) <= README_AGREEMENT_N


def test_they_are_two_different_filters(wrench_difference: np.ndarray) -> None:
    assert np.max(np.abs(wrench_difference[:, 0:3])) > 0.0
    assert np.max(np.abs(wrench_difference[:, 3:6])) > 0.0
