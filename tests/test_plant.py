"""The plant: free fall, hover, rigid-body kinematics, the human wrench, linear drag, and the
whole rigid body against scipy's solve_ivp."""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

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
from qukf.vehicles import Vehicle, preset

FREE_FALL_TOL_M = 1e-9  # z = z0 - g t^2 / 2 to 1e-9
HOVER_TOL_M = 1e-12  # hover thrust is an exact equilibrium
KINEMATICS_TOL = 1e-9  # RK4 at T/10 on a constant-rate rotation
UNIT_NORM_TOL = 1e-12
# RK4 at 1 ms against solve_ivp (DOP853, rtol 1e-10): over 2 s of a body tumbling at ~3 rad/s
# the two differ by ~2e-11 (RK4's (h omega)^4 per unit time, and the reference's own error);
# a wrong term (a diagonal J, drag in the world frame) moves the state by 1e-3 or more.
IVP_RTOL = 1e-10
IVP_TOL = 1e-9

PLANT = PlantConfig()
VEHICLE = preset("transport")
PP = plant_params(VEHICLE, PLANT)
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
    xs = _run(initial_state((0.3, -0.2, z0)), np.zeros(6), 200)
    t = np.arange(201) * T
    g = PLANT.gravity_m_s2
    np.testing.assert_allclose(xs[:, X_R + 2], z0 - 0.5 * g * t**2, atol=FREE_FALL_TOL_M, rtol=0)
    np.testing.assert_allclose(xs[:, X_V + 2], -g * t, atol=FREE_FALL_TOL_M, rtol=0)
    np.testing.assert_allclose(xs[:, X_R : X_R + 2], [[0.3, -0.2]] * 201, atol=FREE_FALL_TOL_M, rtol=0)


def test_hover_thrust_and_no_wrench_stays_put() -> None:
    x0 = initial_state((1.0, 2.0, 3.0))
    u = np.array([0.0, 0.0, VEHICLE.mass_kg * PLANT.gravity_m_s2, 0.0, 0.0, 0.0])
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
        u = np.zeros(6)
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
    u = np.array([0.5, -0.4, 10.0, 0.1, 0.2, 0.3])  # body force: x -> world x, y -> world z, z -> world -y
    wrench = np.array([1.0, 2.0, 3.0, 0.01, 0.02, 0.03])
    d = np.empty(N_STATE)
    derivative_into(x, u, wrench, PP, d)
    m, g = VEHICLE.mass_kg, PLANT.gravity_m_s2
    np.testing.assert_allclose(d[X_V : X_V + 3], [(1.0 + 0.5) / m, (2.0 - 10.0) / m, (3.0 - 0.4) / m - g],
                               atol=1e-12)
    np.testing.assert_allclose(d[X_W : X_W + 3], (u[3:] + wrench[3:]) / np.diag(VEHICLE.inertia), atol=1e-12)
    np.testing.assert_allclose(d[X_Q : X_Q + 4], 0.0, atol=1e-15)


def test_gyroscopic_term() -> None:
    x = initial_state((0.0, 0.0, 0.0))
    w_b = np.array([0.3, -0.5, 0.8])
    x[X_W : X_W + 3] = w_b
    d = np.empty(N_STATE)
    derivative_into(x, np.zeros(6), np.zeros(6), PP, d)
    J = VEHICLE.inertia
    np.testing.assert_allclose(d[X_W : X_W + 3], np.linalg.solve(J, -np.cross(w_b, J @ w_b)), atol=1e-12)


def test_constant_human_force_accelerates_the_hovering_body() -> None:
    # A 3 s push of 2 N along world x; during its hold (after the 1 s ramp) a = F / m exactly.
    sc = Scenario(segment=(Segment(name="push", start_s=0.0, end_s=3.0, Fx=2.0),))
    u = np.array([0.0, 0.0, VEHICLE.mass_kg * PLANT.gravity_m_s2, 0.0, 0.0, 0.0])
    xs = _run(initial_state((0.0, 0.0, 1.0)), u, 200, sc)
    a = np.diff(xs[100:, X_V]) / T
    np.testing.assert_allclose(a, 2.0 / VEHICLE.mass_kg, rtol=1e-9)
    np.testing.assert_allclose(xs[:, X_R + 2], 1.0, atol=HOVER_TOL_M)


def test_quaternion_stays_unit_and_step_wrapper_matches() -> None:
    x0 = initial_state((0.0, 0.0, 1.0))
    x0[X_W : X_W + 3] = [1.0, -2.0, 0.5]
    u = np.array([0.0, 0.0, 30.0, 0.2, -0.01, 0.1])
    xs = _run(x0, u, 300)
    np.testing.assert_allclose(np.linalg.norm(xs[:, X_Q : X_Q + 4], axis=1), 1.0, atol=UNIT_NORM_TOL)
    np.testing.assert_array_equal(step(x0, u, 0.0, VEHICLE, PLANT, NO_WRENCH), xs[1])


# --- a general rigid body against solve_ivp -------------------------------------------------
# A body with a full (non-diagonal) inertia, linear drag, a time-varying rotor wrench held per
# sample and a human wrench from a scenario, tumbling at a few rad/s.
TUMBLER = Vehicle(
    name="tumbler", mass_kg=1.3,
    inertia_kg_m2=((0.031, 0.004, -0.006), (0.004, 0.022, 0.003), (-0.006, 0.003, 0.045)),
    rotor=preset("jmavsim-quad").rotor, drag_n_per_m_s=(0.3, 0.5, 0.2))
TUMBLE_SCENARIO = Scenario(ramp_s=0.3, segment=(Segment(name="shove", start_s=0.2, end_s=1.4, Fx=1.5, Fz=-2.0,
                                                        Mx=0.03, My=-0.02, Mz=0.05),))
IVP_T = 0.01  # s, the sample time of the held wrench
IVP_SUB = 10  # RK4 substeps per sample


def _reference_derivative(t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The rigid body written independently with matrices (the model of qukf.sim.plant)."""
    q = x[0:4] / np.linalg.norm(x[0:4])
    v, w = x[7:10], x[10:13]
    R = quat.to_matrix(q)
    J = TUMBLER.inertia
    wrench = TUMBLE_SCENARIO.wrench(t)
    f_body = u[0:3] - TUMBLER.drag * (R.T @ v)
    a = (R @ f_body + wrench[0:3]) / TUMBLER.mass_kg - np.array([0.0, 0.0, PLANT.gravity_m_s2])
    w_dot = np.linalg.solve(J, u[3:6] + wrench[3:6] - np.cross(w, J @ w))
    q_dot = 0.5 * quat.multiply(q, np.r_[0.0, w])
    return np.concatenate([q_dot, v, a, w_dot])


def test_the_plant_matches_solve_ivp_on_a_tumbling_body_with_full_inertia(rng: np.random.Generator) -> None:
    pp = plant_params(TUMBLER, PLANT)
    x = initial_state((0.0, 0.0, 1.0))
    x[X_Q : X_Q + 4] = quat.from_rotvec([0.3, -0.5, 0.9])
    x[X_V : X_V + 3] = [0.4, -0.3, 0.2]
    x[X_W : X_W + 3] = [2.0, -3.0, 1.5]
    ref = x.copy()
    table = TUMBLE_SCENARIO.table()
    worst = 0.0
    n = 200  # 2 s
    for k in range(n):
        t0 = k * IVP_T
        # a time-varying rotor wrench (body force and torque), held over each sample
        u = np.array([0.4 * np.sin(3 * t0), -0.3 * np.cos(2 * t0), 14.0 + 2.0 * np.sin(5 * t0),
                      0.02 * np.cos(4 * t0), 0.03 * np.sin(t0), -0.01]) + rng.normal(scale=0.01, size=6)
        integrate_zoh(x, u, t0, IVP_T, IVP_SUB, table, TUMBLE_SCENARIO.ramp_s, pp)
        sol = solve_ivp(_reference_derivative, (t0, t0 + IVP_T), ref, args=(u,), method="DOP853",
                        rtol=IVP_RTOL, atol=1e-12)
        ref = sol.y[:, -1]
        ref[0:4] /= np.linalg.norm(ref[0:4])
        worst = max(worst, float(np.max(np.abs(x - ref))))
    assert np.max(np.abs(ref[X_W : X_W + 3])) > 1.0  # still tumbling: the gyroscopic terms matter
    assert worst < IVP_TOL, worst


def test_linear_drag_decays_the_body_velocity() -> None:
    # Level, no rotors, gravity balanced by a body force: v_b decays as exp(-d t / m) per axis,
    # and the drag acts along the body axes (a yawed body mixes the world axes).
    pp = plant_params(TUMBLER, PLANT)
    x = initial_state((0.0, 0.0, 1.0))
    x[X_Q : X_Q + 4] = quat.from_rotvec([0.0, 0.0, 0.7])
    v_b0 = np.array([1.0, -2.0, 0.5])
    x[X_V : X_V + 3] = quat.to_matrix(x[X_Q : X_Q + 4]) @ v_b0
    u = np.array([0.0, 0.0, TUMBLER.mass_kg * PLANT.gravity_m_s2, 0.0, 0.0, 0.0])
    for k in range(100):
        integrate_zoh(x, u, k * T, T, PLANT.rk4_substeps, NO_WRENCH.table(), 1.0, pp)
    v_b = quat.to_matrix(x[X_Q : X_Q + 4]).T @ x[X_V : X_V + 3]
    expected = v_b0 * np.exp(-np.array(TUMBLER.drag_n_per_m_s) * 1.0 / TUMBLER.mass_kg)
    np.testing.assert_allclose(v_b, expected, rtol=1e-9)
