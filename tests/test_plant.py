"""The plant (18): free fall, hover, rigid-body kinematics and the human wrench."""

from __future__ import annotations

import numpy as np

from qukf import quaternion as quat
from qukf.sim.config import PlantConfig
from qukf.sim.plant import (
    N_STATE,
    X_Q,
    X_R,
    X_V,
    X_W,
    derivative_into,
    initial_state,
    integrate_zoh,
    plant_params,
    step,
)
from qukf.sim.scenario import Scenario, Segment, hover_scenario

FREE_FALL_TOL_M = 1e-9  # issue 3: z = z0 - g t^2 / 2 to 1e-9
HOVER_TOL_M = 1e-12  # hover thrust is an exact equilibrium
KINEMATICS_TOL = 1e-9  # RK4 at T/10 on a constant-rate rotation
UNIT_NORM_TOL = 1e-12

PLANT = PlantConfig()
PP = plant_params(PLANT)
T = PLANT.sample_time_s
NO_WRENCH = hover_scenario()


def _run(x: np.ndarray, u: np.ndarray, n_steps: int, scenario: Scenario = NO_WRENCH) -> np.ndarray:
    """States (n_steps + 1, 13) from x under the held input u."""
    out = np.empty((n_steps + 1, N_STATE))
    out[0] = x
    xs = x.copy()
    table = scenario.table()
    for k in range(n_steps):
        integrate_zoh(xs, u, k * T, T, PLANT.rk4_substeps, table, scenario.ramp_s, PP)
        out[k + 1] = xs
    return out


def test_free_fall_without_input() -> None:
    z0 = 5.0
    xs = _run(initial_state((0.3, -0.2, z0)), np.zeros(4), 200)
    t = np.arange(201) * T
    g = PLANT.gravity_m_s2
    np.testing.assert_allclose(xs[:, X_R + 2], z0 - 0.5 * g * t**2, atol=FREE_FALL_TOL_M, rtol=0)
    np.testing.assert_allclose(xs[:, X_V + 2], -g * t, atol=FREE_FALL_TOL_M, rtol=0)
    np.testing.assert_allclose(xs[:, X_R : X_R + 2], [[0.3, -0.2]] * 201, atol=FREE_FALL_TOL_M, rtol=0)


def test_hover_thrust_and_no_wrench_stays_put() -> None:
    x0 = initial_state((1.0, 2.0, 3.0))
    u = np.array([PLANT.mass_kg * PLANT.gravity_m_s2, 0.0, 0.0, 0.0])
    xs = _run(x0, u, 1000)
    np.testing.assert_allclose(xs, np.broadcast_to(x0, xs.shape), atol=HOVER_TOL_M, rtol=0)


def test_torque_free_spin_about_a_principal_axis() -> None:
    # omega is in the body frame: q(t) = q0 ⊗ exp(omega t), with a tilted q0 so that
    # a world-frame (left) rate would give a different answer.
    q0 = quat.from_rotvec([0.4, -0.3, 0.2])
    for axis in range(3):
        x0 = initial_state((0.0, 0.0, 0.0))
        x0[X_Q : X_Q + 4] = q0
        x0[X_W + axis] = 0.7
        u = np.array([0.0, 0.0, 0.0, 0.0])
        xs = _run(x0, u, 100)
        t = np.arange(101) * T
        w = np.zeros((101, 3))
        w[:, axis] = 0.7 * t
        expected = quat.multiply(q0, quat.from_rotvec(w))
        sign = np.sign(np.sum(expected * xs[:, X_Q : X_Q + 4], axis=1))[:, None]
        np.testing.assert_allclose(xs[:, X_Q : X_Q + 4], sign * expected, atol=KINEMATICS_TOL)
        np.testing.assert_allclose(xs[:, X_W + axis], 0.7, atol=KINEMATICS_TOL)


def test_derivative_thrust_direction_and_wrench_terms() -> None:
    x = initial_state((0.0, 0.0, 0.0))
    x[X_Q : X_Q + 4] = quat.from_rotvec([np.pi / 2, 0.0, 0.0])  # body z -> world -y
    u = np.array([10.0, 0.1, 0.2, 0.3])
    wrench = np.array([1.0, 2.0, 3.0, 0.01, 0.02, 0.03])
    d = np.empty(N_STATE)
    derivative_into(x, u, wrench, PP, d)
    m, g = PLANT.mass_kg, PLANT.gravity_m_s2
    np.testing.assert_allclose(d[X_V : X_V + 3], [1.0 / m, (2.0 - 10.0) / m, 3.0 / m - g], atol=1e-12)
    np.testing.assert_allclose(d[X_W : X_W + 3], (u[1:] + wrench[3:]) / np.diag(PLANT.inertia), atol=1e-12)
    np.testing.assert_allclose(d[X_Q : X_Q + 4], 0.0, atol=1e-15)


def test_gyroscopic_term() -> None:
    x = initial_state((0.0, 0.0, 0.0))
    w_b = np.array([0.3, -0.5, 0.8])
    x[X_W : X_W + 3] = w_b
    d = np.empty(N_STATE)
    derivative_into(x, np.zeros(4), np.zeros(6), PP, d)
    J = PLANT.inertia
    np.testing.assert_allclose(d[X_W : X_W + 3], np.linalg.solve(J, -np.cross(w_b, J @ w_b)), atol=1e-12)


def test_constant_human_force_accelerates_the_hovering_body() -> None:
    # A 3 s push of 2 N along world x; during its hold (after the 1 s ramp) a = F / m exactly.
    sc = Scenario(segment=(Segment(name="push", start_s=0.0, end_s=3.0, Fx=2.0),))
    u = np.array([PLANT.mass_kg * PLANT.gravity_m_s2, 0.0, 0.0, 0.0])
    xs = _run(initial_state((0.0, 0.0, 1.0)), u, 200, sc)
    a = np.diff(xs[100:, X_V]) / T
    np.testing.assert_allclose(a, 2.0 / PLANT.mass_kg, rtol=1e-9)
    np.testing.assert_allclose(xs[:, X_R + 2], 1.0, atol=HOVER_TOL_M)


def test_quaternion_stays_unit_and_step_wrapper_matches() -> None:
    x0 = initial_state((0.0, 0.0, 1.0))
    x0[X_W : X_W + 3] = [1.0, -2.0, 0.5]
    xs = _run(x0, np.array([30.0, 0.2, -0.01, 0.1]), 300)
    np.testing.assert_allclose(np.linalg.norm(xs[:, X_Q : X_Q + 4], axis=1), 1.0, atol=UNIT_NORM_TOL)
    np.testing.assert_array_equal(step(x0, np.array([30.0, 0.2, -0.01, 0.1]), 0.0, PLANT, NO_WRENCH), xs[1])
