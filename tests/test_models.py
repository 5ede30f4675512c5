"""The estimation models of both modes: Jacobians, exact discretisation, the paper's observer."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from qukf import quaternion as qt
from qukf._jit import python_version
from qukf.configio import ConfigError, from_mapping
from qukf.filters.manifold import state_boxminus, state_boxplus
from qukf.models import (
    MODES,
    NE,
    NR,
    NX,
    NY,
    EstimatorConfig,
    F_transport,
    H_pose_rate,
    ModelParams,
    f_transport,
    h_pose_rate,
    pack_args,
    so3_right_jacobian_into,
    state_from_physical,
    upsilon_transition,
    wrench_from_state,
    wrench_jacobian,
)

# Central differences with this step (error-state units: rad, m, m/s, rad/s, N, N m).
FD_STEP = 1e-6
# Analytic vs finite-difference Jacobian: truncation O(FD_STEP^2) plus round-off
# O(eps |f| / FD_STEP) with |f| up to ~1e2 (Upsilon), so 1e-6 absolute is ample and tight.
JACOBIAN_ATOL = 1e-6
JACOBIAN_RTOL = 1e-6
# A closed form against a fine numerical reference of the same quantity.
EXACT_TOL = 1e-11
# The paper's observer against a constant wrench, after 3 s at e^-(A T) per step.
OBSERVER_TOL = 1e-8
STATES_PER_CASE = 5
RK4_SUBSTEPS = 2000
# The element-wise Jacobian against the same formulas in NumPy matrix form: only the order of
# the floating-point operations differs, on entries of magnitude up to ~1e2.
REFERENCE_TOL = 1e-12
# Rates (rad/s) that put |omega T| on both sides of the series threshold of J_r, and far past it.
RATE_SCALES = (1e-4, 0.5, 3.0, 40.0)
# Terms of the power series of J_r used by the reference; the first dropped one is below 1e-30.
SO3_SERIES_TERMS = 25


def full_inertia(rng: np.random.Generator) -> ModelParams:
    """Default mass and T, with a random full (non-diagonal) SPD inertia of the same scale."""
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    J = Q @ np.diag([3.2, 0.06, 3.3]) @ Q.T
    return ModelParams(inertia=0.5 * (J + J.T))


def random_state(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A state far from hover (tilted, moving, rotating at ~1 rad/s, with a wrench) and an input."""
    q = qt.from_rotvec(rng.uniform(-2.0, 2.0, size=3))
    x = np.concatenate([q, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3),
                        rng.normal(scale=2.0, size=6)])
    u = np.concatenate([rng.normal(scale=0.5, size=2), [rng.uniform(20.0, 50.0)], rng.normal(scale=0.5, size=3)])
    return x, u


def params_cases(rng: np.random.Generator) -> list[ModelParams]:
    return [ModelParams(), full_inertia(rng)]


def numeric_jacobian(g, x: np.ndarray, m: int, nqy: int) -> np.ndarray:
    """``d (g(x ⊕ dx) ⊖ g(x)) / d dx`` by central differences through ⊕ / ⊖; ``g`` -> (m + nqy,)."""
    gx = g(x)
    J = np.empty((m, NE))
    xp, xm = np.empty(NX), np.empty(NX)
    rp, rm = np.empty(m), np.empty(m)
    for j in range(NE):
        d = np.zeros(NE)
        d[j] = FD_STEP
        state_boxplus(x, d, 1, xp)
        state_boxplus(x, -d, 1, xm)
        state_boxminus(g(xp), gx, nqy, rp)
        state_boxminus(g(xm), gx, nqy, rm)
        J[:, j] = (rp - rm) / (2.0 * FD_STEP)
    return J


def step(x: np.ndarray, u: np.ndarray, args: np.ndarray) -> np.ndarray:
    out = np.empty(NX)
    f_transport(x, u, args, out)
    return out


@pytest.mark.parametrize("mode", MODES)
def test_process_jacobian_matches_finite_differences(rng: np.random.Generator, mode: str) -> None:
    for params in params_cases(rng):
        args = pack_args(params, EstimatorConfig(), mode)  # type: ignore[arg-type]
        for _ in range(STATES_PER_CASE):
            x, u = random_state(rng)
            F = np.empty((NE, NE))
            F_transport(x, u, args, F)
            F_num = numeric_jacobian(lambda z, u=u, args=args: step(z, u, args), x, NE, 1)
            np.testing.assert_allclose(F, F_num, atol=JACOBIAN_ATOL, rtol=JACOBIAN_RTOL)


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def reference_process_jacobian(x: np.ndarray, u: np.ndarray, params: ModelParams, delta: float,
                               mode: str) -> np.ndarray:
    """The Jacobian of F_transport's docstring, block by block, as plain NumPy matrix algebra."""
    m, T, J = params.mass_kg, params.T, params.J
    Jinv = np.linalg.inv(J)
    q, omega = x[0:4], x[10:13]
    theta = omega * T
    # J_r = sum_k (-[theta]x)^k / (k + 1)!, valid at any angle with no small-angle branch.
    Jr, term = np.zeros((3, 3)), np.eye(3)
    for k in range(SO3_SERIES_TERMS):
        Jr += term
        term = term @ (-skew(theta)) / (k + 2)
    R_k = qt.to_matrix(qt.multiply(q, qt.from_rotvec(theta)))
    b = qt.to_matrix(q) @ u[0:3]
    C = skew(omega) @ J - skew(J @ omega)
    F = np.eye(NE)
    F[0:3, 9:12] = T * R_k @ Jr
    F[3:6, 0:3] = -T * T / (2.0 * m) * skew(b)
    F[3:6, 6:9] = T * np.eye(3)
    F[6:9, 0:3] = -T / m * skew(b)
    F[9:12, 9:12] = np.eye(3) - T * Jinv @ C
    if mode == "coupled":
        F[3:6, 12:15] = T * T / (2.0 * m) * np.eye(3)
        F[6:9, 12:15] = T / m * np.eye(3)
        F[9:12, 15:18] = T * Jinv
        return F
    E = scipy.linalg.expm(-delta * T * scipy.linalg.block_diag(np.eye(3) / m, Jinv))
    dc = np.zeros((6, NE))
    dc[0:3, 0:3] = skew(b)
    dc[0:3, 6:9] = -delta * np.eye(3)
    dc[3:6, 9:12] = C - delta * np.eye(3)
    F[12:18, :] = (np.eye(6) - E) @ dc
    F[12:18, 12:18] = E
    return F


@pytest.mark.parametrize("mode", MODES)
def test_process_jacobian_matches_a_matrix_form_reference(rng: np.random.Generator, mode: str) -> None:
    config = EstimatorConfig()
    for params in params_cases(rng):
        args = pack_args(params, config, mode)  # type: ignore[arg-type]
        for scale in RATE_SCALES:
            x, u = random_state(rng)
            x[10:13] = scale * rng.normal(size=3)
            F = np.full((NE, NE), np.nan)
            F_transport(x, u, args, F)
            F_ref = reference_process_jacobian(x, u, params, config.delta, mode)
            np.testing.assert_allclose(F, F_ref, rtol=0.0, atol=REFERENCE_TOL)


@pytest.mark.parametrize("mode", MODES)
def test_measurement_jacobian_matches_finite_differences(rng: np.random.Generator, mode: str) -> None:
    args = pack_args(ModelParams(), EstimatorConfig(), mode)  # type: ignore[arg-type]

    def h(z: np.ndarray) -> np.ndarray:
        out = np.empty(NY)
        h_pose_rate(z, args, out)
        return out

    for _ in range(STATES_PER_CASE):
        x, _ = random_state(rng)
        H = np.empty((NR, NE))
        H_pose_rate(x, args, H)
        np.testing.assert_allclose(H, numeric_jacobian(h, x, NR, 1), atol=JACOBIAN_ATOL, rtol=JACOBIAN_RTOL)


@pytest.mark.parametrize("angle", [0.0, 1e-5, 5e-3, 2e-2, 1.0, 3.0])
def test_so3_right_jacobian_both_branches(rng: np.random.Generator, angle: float) -> None:
    axis = rng.normal(size=3)
    theta = angle * axis / np.linalg.norm(axis)
    Jr = np.empty((3, 3))
    so3_right_jacobian_into(*theta, Jr)
    # exp(theta + d) = exp(theta) ⊗ exp(J_r d): the right-hand rotation of the difference.
    num = np.empty((3, 3))
    base = qt.from_rotvec(theta)
    for j in range(3):
        d = np.zeros(3)
        d[j] = FD_STEP
        plus = qt.to_rotvec(qt.multiply(qt.conjugate(base), qt.from_rotvec(theta + d)))
        minus = qt.to_rotvec(qt.multiply(qt.conjugate(base), qt.from_rotvec(theta - d)))
        num[:, j] = (plus - minus) / (2.0 * FD_STEP)
    np.testing.assert_allclose(Jr, num, atol=JACOBIAN_ATOL)


def rk4_quaternion(q: np.ndarray, omega: np.ndarray, T: float, steps: int) -> np.ndarray:
    """``q_dot = 1/2 q ⊗ [0, omega]`` by classical RK4 with ``steps`` substeps."""

    def qdot(p: np.ndarray) -> np.ndarray:
        return 0.5 * qt.multiply(p, np.concatenate([[0.0], omega]))

    h = T / steps
    for _ in range(steps):
        k1 = qdot(q)
        k2 = qdot(q + 0.5 * h * k1)
        k3 = qdot(q + 0.5 * h * k2)
        k4 = qdot(q + h * k3)
        q = q + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return q / np.linalg.norm(q)


@pytest.mark.parametrize("mode", MODES)
def test_quaternion_step_is_exact_for_constant_rate(rng: np.random.Generator, mode: str) -> None:
    T = 0.05  # five times the default, so that |omega T| reaches ~0.4 rad
    args = pack_args(ModelParams(T=T), EstimatorConfig(), mode)  # type: ignore[arg-type]
    for omega in (np.array([3.0, -4.0, 6.0]), np.array([0.0, 0.0, 0.0]), rng.normal(size=3)):
        x, u = random_state(rng)
        x[10:13] = omega
        q_ref = rk4_quaternion(x[0:4], omega, T, RK4_SUBSTEPS)
        np.testing.assert_allclose(step(x, u, args)[0:4], q_ref, atol=EXACT_TOL)


def upsilon_reference(x: np.ndarray, u: np.ndarray, params: ModelParams, delta: float) -> np.ndarray:
    """``Upsilon(T)`` of ``Upsilon_dot = A (-Upsilon + c)`` with ``c`` held: one expm of the
    augmented 7x7 system ``[Upsilon; 1]`` (the paper's constant state, eqs. (41)-(42))."""
    m, g, J = params.mass_kg, params.g, params.J
    v, omega = x[7:10], x[10:13]
    b = qt.to_matrix(x[0:4]) @ u[0:3]
    c = np.concatenate([np.array([0.0, 0.0, m * g]) - b - delta * v,
                        np.cross(omega, J @ omega) - u[3:6] - delta * omega])
    A = delta * np.linalg.inv(scipy.linalg.block_diag(m * np.eye(3), J))
    aug = np.zeros((7, 7))
    aug[:6, :6] = -A
    aug[:6, 6] = A @ c
    return (scipy.linalg.expm(aug * params.T) @ np.concatenate([x[13:19], [1.0]]))[:6]


def test_upsilon_step_is_exact(rng: np.random.Generator) -> None:
    config = EstimatorConfig()
    for params in params_cases(rng):
        args = pack_args(params, config, "paper")
        for _ in range(STATES_PER_CASE):
            x, u = random_state(rng)
            ref = upsilon_reference(x, u, params, config.delta)
            scale = max(1.0, np.abs(ref).max())
            np.testing.assert_allclose(step(x, u, args)[13:19], ref, atol=EXACT_TOL * scale)


def test_upsilon_step_is_stable_where_euler_diverges(rng: np.random.Generator) -> None:
    params, config = ModelParams(), EstimatorConfig()
    # The premise: on the pitch axis T A = T delta / J_yy = 11.8, so |1 - T A| > 1 (Euler diverges).
    TA_pitch = params.T * config.delta / params.J[1, 1]
    assert TA_pitch == pytest.approx(11.8, abs=0.05)
    assert abs(1.0 - TA_pitch) > 1.0
    E = upsilon_transition(params, config.delta)
    assert np.max(np.abs(np.linalg.eigvals(E))) < 1.0
    # Iterating the step from a large Upsilon with v = omega = 0 and constant input settles on
    # c = G + W u (no blow-up), monotonically bounded by the start.
    args = pack_args(params, config, "paper")
    x, u = random_state(rng)
    x[7:13] = 0.0
    x[13:19] = 1e3
    start = np.abs(x[13:19]).max()
    for _ in range(500):
        x_next = step(x, u, args)
        assert np.abs(x_next[13:19]).max() <= start
        x[13:19] = x_next[13:19]
    c = np.concatenate([np.array([0.0, 0.0, params.mass_kg * params.g]) - qt.to_matrix(x[0:4]) @ u[0:3],
                        -u[3:6]])
    np.testing.assert_allclose(x[13:19], c, atol=EXACT_TOL * start)


def test_paper_observer_converges_to_a_constant_wrench(rng: np.random.Generator) -> None:
    """A truth with a constant wrench, at an equilibrium of the coupled model: constant velocity,
    constant yaw rate, thrust tilted to balance gravity and F_h, U_tau balancing M_h. Fed with
    this consistent data, the paper's ``Upsilon + delta chi_dot`` converges to the wrench."""
    params, config = ModelParams(), EstimatorConfig()
    m, g = params.mass_kg, params.g
    F_h = np.array([1.5, -1.0, 0.5])
    M_h = np.array([0.2, -0.1, 0.15])
    thrust = m * g * np.array([0.0, 0.0, 1.0]) - F_h  # R(q) E_z F_th = m g E_z - F_h
    z = thrust / np.linalg.norm(thrust)
    q = qt.from_rotvec(np.cross([0.0, 0.0, 1.0], z) / np.linalg.norm(np.cross([0.0, 0.0, 1.0], z))
                       * np.arccos(z[2]))
    omega = np.array([0.0, 0.0, 0.3])  # about the body z axis: the thrust direction stays put
    u = np.concatenate([[0.0, 0.0, np.linalg.norm(thrust)], np.cross(omega, params.J @ omega) - M_h])
    truth = np.concatenate([q, [0.0, 0.0, 1.0], [0.4, -0.2, 0.1], omega, F_h, M_h])
    coupled, paper = pack_args(params, config, "coupled"), pack_args(params, config, "paper")
    obs = state_from_physical(np.concatenate([truth[:13], np.zeros(6)]), paper)  # wrench guess 0
    tau = np.empty(6)
    for _ in range(300):
        ups = step(obs, u, paper)[13:19]
        truth = step(truth, u, coupled)
        obs = np.concatenate([truth[:13], ups])
    np.testing.assert_allclose(truth[7:13], [0.4, -0.2, 0.1, *omega], atol=EXACT_TOL)  # equilibrium held
    wrench_from_state(obs, paper, tau)
    np.testing.assert_allclose(tau, np.concatenate([F_h, M_h]), atol=OBSERVER_TOL)


def test_wrench_enters_dynamics_only_in_coupled_mode(rng: np.random.Generator) -> None:
    params = ModelParams()
    x, u = random_state(rng)
    for mode in MODES:
        args = pack_args(params, EstimatorConfig(), mode)  # type: ignore[arg-type]
        x2 = x.copy()
        x2[13:19] += 1.0
        dv = step(x2, u, args)[7:13] - step(x, u, args)[7:13]
        expected = params.T * np.concatenate([np.ones(3) / params.mass_kg,
                                              np.linalg.solve(params.J, np.ones(3))])
        np.testing.assert_allclose(dv, expected if mode == "coupled" else 0.0, atol=EXACT_TOL)


@pytest.mark.parametrize("mode", MODES)
def test_wrench_map_round_trip_and_jacobian(rng: np.random.Generator, mode: str) -> None:
    args = pack_args(ModelParams(), EstimatorConfig(), mode)  # type: ignore[arg-type]
    x_phys, _ = random_state(rng)
    x = state_from_physical(x_phys, args)
    tau = np.empty(6)
    wrench_from_state(x, args, tau)
    np.testing.assert_allclose(tau, x_phys[13:19], atol=EXACT_TOL)
    # The wrench is linear in the state, so its error-state Jacobian is exact for any step.
    dx = rng.normal(size=NE)
    xp, tau_p = np.empty(NX), np.empty(6)
    state_boxplus(x, dx, 1, xp)
    wrench_from_state(xp, args, tau_p)
    np.testing.assert_allclose(tau_p - tau, wrench_jacobian(args) @ dx, atol=EXACT_TOL)


@pytest.mark.parametrize("mode", MODES)
def test_compiled_and_plain_python_models_agree(rng: np.random.Generator, mode: str) -> None:
    args = pack_args(ModelParams(), EstimatorConfig(), mode)  # type: ignore[arg-type]
    x, u = random_state(rng)
    for fn, shape, call in ((f_transport, (NX,), lambda g, o: g(x, u, args, o)),
                            (F_transport, (NE, NE), lambda g, o: g(x, u, args, o))):
        a, b = np.empty(shape), np.empty(shape)
        call(fn, a)
        call(python_version(fn), b)
        np.testing.assert_allclose(a, b, atol=EXACT_TOL)


def test_noise_defaults_follow_table_ii_and_spec_7b() -> None:
    c = EstimatorConfig()
    assert (c.delta, c.alpha, c.beta, c.kappa) == (72.0, 1.0, 2.0, 0.0)
    T = 0.01
    np.testing.assert_allclose(np.diag(c.paper.q_discrete(T)),
                               T * np.repeat([1e-4, 1e-4, 1e-1, 1e-3, 1e-2, 1e-2], 3))
    np.testing.assert_allclose(np.diag(c.coupled.q_discrete(T)),
                               T * np.repeat([1e-4, 1e-4, 1e-4, 1e-4, 1e-1, 1e-3], 3))
    for noise in (c.paper, c.coupled):
        np.testing.assert_allclose(np.diag(noise.r_matrix()), np.repeat([1e-4, 1e-4, 1e-3], 3))
        np.testing.assert_allclose(np.diag(noise.p0_matrix()),
                                   np.repeat([1e-4, 1e-2, 1e-2, 1e-2, 1.0, 1.0], 3))


def test_config_overrides_keep_each_modes_defaults() -> None:
    c = from_mapping(EstimatorConfig, {"delta": 50, "coupled": {"q_force": [0.5, 0.5, 0.2]}})
    assert c.delta == 50.0
    assert c.coupled.q_force == (0.5, 0.5, 0.2)
    assert c.coupled.q_vel == (1e-4, 1e-4, 1e-4)  # still the coupled default, not Table II's
    assert c.paper == EstimatorConfig().paper


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: from_mapping(EstimatorConfig, {"delta": -1.0}), "delta: must be finite and > 0"),
        (lambda: from_mapping(EstimatorConfig, {"paper": {"r_pos": [1e-4, 0.0, 1e-4]}}), r"paper.r_pos\[1\]"),
        (lambda: from_mapping(EstimatorConfig, {"paper": {"q_wrench": [1, 1, 1]}}),
         "paper.q_wrench: unknown key"),
        (lambda: ModelParams(inertia=((1.0, 0.5, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))),
         "inertia: must be symmetric"),
        (lambda: ModelParams(inertia=np.diag([1.0, -1.0, 1.0])), "inertia: must be positive definite"),
        (lambda: ModelParams(mass_kg=0.0), "mass_kg"),
    ],
)
def test_invalid_configuration_names_the_field(build, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        build()


def test_pack_args_refuses_unknown_mode() -> None:
    with pytest.raises(ValueError, match="mode must be one of"):
        pack_args(ModelParams(), EstimatorConfig(), "hybrid")  # type: ignore[arg-type]
