"""The model-bound, cached steps equal the generic steps with the model passed in."""

from __future__ import annotations

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.estimators import steps
from qukf.filters.ekf_core import ekf_predict, ekf_update_gated
from qukf.filters.ukf_core import ukf_predict, ukf_update_gated, ukf_weights
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.models.transport import F_transport, H_pose_rate, f_transport, h_pose_rate, pack_args

# Same source, same kernels, same order of operations: equal to round-off.
SAME_CODE_TOL = 1e-12


@pytest.mark.parametrize("mode", ["paper", "coupled"])
def test_bound_steps_equal_generic_steps(rng: np.random.Generator, mode: str) -> None:
    params, cfg = ModelParams(), EstimatorConfig()
    args = pack_args(params, cfg, mode)
    noise = cfg.noise(mode)
    Q, R = noise.q_discrete(params.T), noise.r_matrix()
    wm, wc, c = ukf_weights(18, 1.0, 2.0, 0.0)
    groups = np.repeat(np.arange(3), 3).astype(np.int64)
    gates = np.array([np.inf, 20.0, np.inf])
    for _ in range(5):
        x = np.r_[qt.from_rotvec(0.3 * rng.normal(size=3)), rng.normal(size=15)]
        P = noise.p0_matrix() * rng.uniform(0.5, 2.0)
        u = np.r_[0.1 * rng.normal(size=2), 34.0, 0.1 * rng.normal(size=3)]
        y = np.r_[qt.boxplus(x[:4], 0.01 * rng.normal(size=3)), x[4:7] + 0.01 * rng.normal(size=3),
                  x[10:13] + 0.03 * rng.normal(size=3)]
        present = rng.uniform(size=3) < 0.8
        got = steps.qukf_predict(x, P, u, Q, args, 1, wm, wc, c)
        ref = ukf_predict(x, P, u, Q, f_transport, args, 1, wm, wc, c)
        for a, b in zip(got, ref, strict=True):
            np.testing.assert_allclose(a, b, atol=SAME_CODE_TOL, rtol=0)
        got = steps.qukf_update(x, P, y, R, args, 1, 1, wm, wc, c, groups, present, gates)
        ref = ukf_update_gated(x, P, y, R, h_pose_rate, args, 1, 1, wm, wc, c, groups, present, gates)
        for a, b in zip(got, ref, strict=True):
            np.testing.assert_allclose(a, b, atol=SAME_CODE_TOL, rtol=0)
        got = steps.ekf_predict(x, P, u, Q, args, 1)
        ref = ekf_predict(x, P, u, Q, f_transport, F_transport, args, 1)
        for a, b in zip(got, ref, strict=True):
            np.testing.assert_allclose(a, b, atol=SAME_CODE_TOL, rtol=0)
        got = steps.ekf_update(x, P, y, R, args, 1, 1, groups, present, gates)
        ref = ekf_update_gated(x, P, y, R, h_pose_rate, H_pose_rate, args, 1, 1, groups, present, gates)
        for a, b in zip(got, ref, strict=True):
            np.testing.assert_allclose(a, b, atol=SAME_CODE_TOL, rtol=0)
