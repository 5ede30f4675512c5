"""The estimation models (paper, coupled): Jacobians, exact discretisation, drag, the paper's
observer, the declared layouts and their noise, and the configuration of their overrides."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from qukf import quaternion as qt
from qukf._jit import python_version
from qukf.configio import ConfigError, from_mapping
from qukf.dispatch import measure, measure_jacobian
from qukf.filters.manifold import state_boxminus, state_boxplus
from qukf.layout import PHYSICAL
from qukf.models import MODELS, MODES, EstimatorConfig, ModelNoise, ModelParams, RigidBodyModel
from qukf.models.paper import upsilon_transition
from qukf.models.rigid_body import so3_right_jacobian_into
from qukf.sensors import SensorSet, units_of

NX = PHYSICAL.nx  # both models' states have the physical state's 19 numbers
NE = PHYSICAL.n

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
    """The default, a full inertia, and a full inertia with drag."""
    full = full_inertia(rng)
    drag = ModelParams(inertia=full.inertia, drag_n_per_m_s=(0.3, 0.7, 1.1))
    return [ModelParams(), full, drag]


def record(model: RigidBodyModel, params: ModelParams, config: EstimatorConfig | None = None) -> np.ndarray:
    return model.record(params, params.sample_time_s, (config or EstimatorConfig()).delta)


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


def step(x: np.ndarray, u: np.ndarray, model: RigidBodyModel, rec: np.ndarray) -> np.ndarray:
    out = np.empty(NX)
    model.f(x, u, rec[0], out)
    return out


@pytest.mark.parametrize("mode", MODES)
def test_process_jacobian_matches_finite_differences(rng: np.random.Generator, mode: str) -> None:
    model = MODELS[mode]
    for params in params_cases(rng):
        rec = record(model, params)
        for _ in range(STATES_PER_CASE):
            x, u = random_state(rng)
            F = np.empty((NE, NE))
            model.F(x, u, rec[0], F)
            F_num = numeric_jacobian(lambda z, u=u, rec=rec: step(z, u, model, rec), x, NE, 1)
            np.testing.assert_allclose(F, F_num, atol=JACOBIAN_ATOL, rtol=JACOBIAN_RTOL)


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def reference_process_jacobian(x: np.ndarray, u: np.ndarray, params: ModelParams, delta: float,
                               mode: str) -> np.ndarray:
    """The Jacobian of F_transport's docstring, block by block, as plain NumPy matrix algebra."""
    m, T, J = params.mass_kg, params.sample_time_s, params.J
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
    model = MODELS[mode]
    for params in params_cases(rng)[:2]:  # the reference has no drag (finite differences check it)
        rec = record(model, params, config)
        for scale in RATE_SCALES:
            x, u = random_state(rng)
            x[10:13] = scale * rng.normal(size=3)
            F = np.full((NE, NE), np.nan)
            model.F(x, u, rec[0], F)
            F_ref = reference_process_jacobian(x, u, params, config.delta, mode)
            np.testing.assert_allclose(F, F_ref, rtol=0.0, atol=REFERENCE_TOL)


@pytest.mark.parametrize("mode", MODES)
def test_measurement_jacobian_matches_finite_differences(rng: np.random.Generator, mode: str) -> None:
    model = MODELS[mode]
    rec = record(model, ModelParams())
    sensors = SensorSet(units_of("paper"), model.layout)
    s = sensors.record

    for _ in range(STATES_PER_CASE):
        x, u = random_state(rng)

        def h(z: np.ndarray, u: np.ndarray = u) -> np.ndarray:
            out = np.empty(sensors.ny)
            measure(z, u, rec[0], s[0], out)
            return out

        H = np.full((sensors.my, NE), np.nan)
        measure_jacobian(x, u, rec[0], s[0], H)
        np.testing.assert_allclose(H, numeric_jacobian(h, x, sensors.my, sensors.nqy), atol=JACOBIAN_ATOL,
                                   rtol=JACOBIAN_RTOL)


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
    model = MODELS[mode]
    rec = record(model, ModelParams(sample_time_s=T))
    for omega in (np.array([3.0, -4.0, 6.0]), np.array([0.0, 0.0, 0.0]), rng.normal(size=3)):
        x, u = random_state(rng)
        x[10:13] = omega
        q_ref = rk4_quaternion(x[0:4], omega, T, RK4_SUBSTEPS)
        np.testing.assert_allclose(step(x, u, model, rec)[0:4], q_ref, atol=EXACT_TOL)


def upsilon_reference(x: np.ndarray, u: np.ndarray, params: ModelParams, delta: float) -> np.ndarray:
    """``Upsilon(T)`` of ``Upsilon_dot = A (-Upsilon + c)`` with ``c`` held: one expm of the
    augmented 7x7 system ``[Upsilon; 1]`` (the paper's constant state, eqs. (41)-(42))."""
    m, g, J = params.mass_kg, params.gravity_m_s2, params.J
    v, omega = x[7:10], x[10:13]
    R = qt.to_matrix(x[0:4])
    b = R @ u[0:3] - R @ (params.drag * (R.T @ v))  # the rotors' force plus the (known) drag
    c = np.concatenate([np.array([0.0, 0.0, m * g]) - b - delta * v,
                        np.cross(omega, J @ omega) - u[3:6] - delta * omega])
    A = delta * np.linalg.inv(scipy.linalg.block_diag(m * np.eye(3), J))
    aug = np.zeros((7, 7))
    aug[:6, :6] = -A
    aug[:6, 6] = A @ c
    return (scipy.linalg.expm(aug * params.sample_time_s) @ np.concatenate([x[13:19], [1.0]]))[:6]


def test_upsilon_step_is_exact(rng: np.random.Generator) -> None:
    config = EstimatorConfig()
    model = MODELS["paper"]
    for params in params_cases(rng):
        rec = record(model, params, config)
        for _ in range(STATES_PER_CASE):
            x, u = random_state(rng)
            ref = upsilon_reference(x, u, params, config.delta)
            scale = max(1.0, np.abs(ref).max())
            np.testing.assert_allclose(step(x, u, model, rec)[13:19], ref, atol=EXACT_TOL * scale)


def test_upsilon_step_is_stable_where_euler_diverges(rng: np.random.Generator) -> None:
    params, config = ModelParams(), EstimatorConfig()
    # The premise: on the pitch axis T A = T delta / J_yy = 11.8, so |1 - T A| > 1 (Euler diverges).
    TA_pitch = params.sample_time_s * config.delta / params.J[1, 1]
    assert TA_pitch == pytest.approx(11.8, abs=0.05)
    assert abs(1.0 - TA_pitch) > 1.0
    E = upsilon_transition(params, config.delta, params.sample_time_s)
    assert np.max(np.abs(np.linalg.eigvals(E))) < 1.0
    # Iterating the step from a large Upsilon with v = omega = 0 and constant input settles on
    # c = G + W u (no blow-up), monotonically bounded by the start.
    model = MODELS["paper"]
    rec = record(model, params, config)
    x, u = random_state(rng)
    x[7:13] = 0.0
    x[13:19] = 1e3
    start = np.abs(x[13:19]).max()
    for _ in range(500):
        x_next = step(x, u, model, rec)
        assert np.abs(x_next[13:19]).max() <= start
        x[13:19] = x_next[13:19]
    c = np.concatenate([np.array([0.0, 0.0, params.mass_kg * params.gravity_m_s2]) - qt.to_matrix(x[0:4]) @ u[0:3],
                        -u[3:6]])
    np.testing.assert_allclose(x[13:19], c, atol=EXACT_TOL * start)


def test_paper_observer_converges_to_a_constant_wrench(rng: np.random.Generator) -> None:
    """A truth with a constant wrench, at an equilibrium of the coupled model: constant velocity,
    constant yaw rate, thrust tilted to balance gravity and F_h, U_tau balancing M_h. Fed with
    this consistent data, the paper's ``Upsilon + delta chi_dot`` converges to the wrench."""
    params, config = ModelParams(), EstimatorConfig()
    m, g = params.mass_kg, params.gravity_m_s2
    F_h = np.array([1.5, -1.0, 0.5])
    M_h = np.array([0.2, -0.1, 0.15])
    thrust = m * g * np.array([0.0, 0.0, 1.0]) - F_h  # R(q) E_z F_th = m g E_z - F_h
    z = thrust / np.linalg.norm(thrust)
    q = qt.from_rotvec(np.cross([0.0, 0.0, 1.0], z) / np.linalg.norm(np.cross([0.0, 0.0, 1.0], z))
                       * np.arccos(z[2]))
    omega = np.array([0.0, 0.0, 0.3])  # about the body z axis: the thrust direction stays put
    u = np.concatenate([[0.0, 0.0, np.linalg.norm(thrust)], np.cross(omega, params.J @ omega) - M_h])
    truth = np.concatenate([q, [0.0, 0.0, 1.0], [0.4, -0.2, 0.1], omega, F_h, M_h])
    coupled, paper = MODELS["coupled"], MODELS["paper"]
    rc, rp = record(coupled, params, config), record(paper, params, config)
    obs = paper.from_physical(np.concatenate([truth[:13], np.zeros(6)]), rp)  # wrench guess 0
    for _ in range(300):
        ups = step(obs, u, paper, rp)[13:19]
        truth = step(truth, u, coupled, rc)
        obs = np.concatenate([truth[:13], ups])
    np.testing.assert_allclose(truth[7:13], [0.4, -0.2, 0.1, *omega], atol=EXACT_TOL)  # equilibrium held
    tau = paper.physical_state(obs, rp)[PHYSICAL.slice("F_h").start :]
    np.testing.assert_allclose(tau, np.concatenate([F_h, M_h]), atol=OBSERVER_TOL)


def test_wrench_enters_dynamics_only_in_coupled_mode(rng: np.random.Generator) -> None:
    params = ModelParams()
    x, u = random_state(rng)
    for mode in MODES:
        model = MODELS[mode]
        rec = record(model, params)
        x2 = x.copy()
        x2[13:19] += 1.0
        dv = step(x2, u, model, rec)[7:13] - step(x, u, model, rec)[7:13]
        expected = params.sample_time_s * np.concatenate([np.ones(3) / params.mass_kg,
                                              np.linalg.solve(params.J, np.ones(3))])
        np.testing.assert_allclose(dv, expected if mode == "coupled" else 0.0, atol=EXACT_TOL)


@pytest.mark.parametrize("mode", MODES)
def test_wrench_map_round_trip_and_jacobian(rng: np.random.Generator, mode: str) -> None:
    model = MODELS[mode]
    rec = record(model, ModelParams())
    x_phys, _ = random_state(rng)
    x = model.from_physical(x_phys, rec)
    phys = model.physical_state(x, rec)
    np.testing.assert_allclose(phys, x_phys, atol=EXACT_TOL)
    # The wrench is linear in the state, so its error-state Jacobian is exact for any step.
    dx = rng.normal(size=NE)
    xp = np.empty(NX)
    state_boxplus(x, dx, 1, xp)
    w = PHYSICAL.slice("F_h").start
    np.testing.assert_allclose(model.physical_state(xp, rec)[w:] - phys[w:], model.wrench_jacobian(rec) @ dx,
                               atol=EXACT_TOL)


@pytest.mark.parametrize("mode", MODES)
def test_compiled_and_plain_python_models_agree(rng: np.random.Generator, mode: str) -> None:
    model = MODELS[mode]
    rec = record(model, ModelParams(drag_n_per_m_s=(0.3, 0.7, 1.1)))
    x, u = random_state(rng)
    plain = rec.view(np.recarray)  # the plain-Python functions read p.mass_kg (qukf.dispatch.argument)
    for fn, shape in ((model.f, (NX,)), (model.F, (NE, NE))):
        a, b = np.empty(shape), np.empty(shape)
        fn(x, u, rec[0], a)
        python_version(fn)(x, u, plain[0], b)
        np.testing.assert_allclose(a, b, atol=EXACT_TOL)


def test_declared_noise_follows_table_ii_and_the_coupled_tuning() -> None:
    c = EstimatorConfig()
    assert (c.delta, c.alpha, c.beta, c.kappa) == (72.0, 1.0, 2.0, 0.0)
    np.testing.assert_allclose(MODELS["paper"].layout.q_density(), np.repeat([1e-4, 1e-4, 1e-1, 1e-3, 1e-2, 1e-2], 3))
    # The coupled model's starting densities, with the angular rate's tuned down to 1e-8: the rate changes
    # only through the torques (models/coupled.py; judged on seed 1, README)
    np.testing.assert_allclose(MODELS["coupled"].layout.q_density(),
                               np.repeat([1e-4, 1e-4, 1e-4, 1e-8, 1e-1, 1e-3], 3))
    for model in MODELS.values():
        np.testing.assert_allclose(np.diag(model.layout.p0()), np.repeat([1e-4, 1e-2, 1e-2, 1e-2, 1.0, 1.0], 3),
                                   rtol=1e-15)
        np.testing.assert_allclose(np.diag(SensorSet(units_of("paper"), model.layout).R),
                                   np.repeat([1e-4, 1e-4, 1e-3], 3))


def test_config_overrides_name_blocks_and_keep_each_models_defaults() -> None:
    c = from_mapping(EstimatorConfig, {"delta": 50, "coupled": {"q": {"F_h": [0.5, 0.5, 0.2]}},
                                       "sensors": {"position": {"variance": [4e-4, 4e-4, 4e-4]}}})
    assert c.delta == 50.0
    layout = MODELS["coupled"].layout
    q = layout.q_density(c.coupled.q)
    np.testing.assert_array_equal(q[layout.error_slice("F_h")], [0.5, 0.5, 0.2])
    np.testing.assert_array_equal(q[layout.error_slice("v_w")], [1e-4] * 3)  # still the coupled default
    assert c.paper == EstimatorConfig().paper
    assert c.sensor_variance() == {"position": (4e-4, 4e-4, 4e-4)}


def test_an_override_of_a_block_the_model_has_not_is_refused() -> None:
    with pytest.raises(ValueError, match=r"q\.F_h: no such block in the paper state"):
        MODELS["paper"].layout.q_density(ModelNoise(q={"F_h": (1.0, 1.0, 1.0)}).q)


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: from_mapping(EstimatorConfig, {"delta": -1.0}), "delta: must be finite and > 0"),
        (lambda: from_mapping(EstimatorConfig, {"sensors": {"position": {"variance": [1e-4, 0.0, 1e-4]}}}),
         r"sensors.position.variance\[1\]"),
        (lambda: from_mapping(EstimatorConfig, {"paper": {"q_wrench": [1, 1, 1]}}),
         "paper.q_wrench: unknown key"),
        (lambda: from_mapping(EstimatorConfig, {"coupled": {"sigma0": {"F_h": [1.0, -1.0, 1.0]}}}),
         r"coupled.sigma0.F_h\[1\]: must be finite and > 0"),
        (lambda: ModelParams(inertia=((1.0, 0.5, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))),
         "inertia: must be symmetric"),
        (lambda: ModelParams(inertia=np.diag([1.0, -1.0, 1.0])), "inertia: must be positive definite"),
        (lambda: ModelParams(mass_kg=0.0), "mass_kg"),
        (lambda: ModelParams(drag_n_per_m_s=(0.1, -0.1, 0.0)), r"drag_n_per_m_s\[1\]: must be finite and >= 0"),
    ],
)
def test_invalid_configuration_names_the_field(build, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        build()


def test_the_paper_model_refuses_a_bad_observer_gain() -> None:
    with pytest.raises(ValueError, match="delta: the paper model's observer gain must be finite and > 0"):
        MODELS["paper"].record(ModelParams(), 0.01, 0.0)


@pytest.mark.parametrize("mode", MODES)
def test_drag_enters_the_dynamics_as_minus_r_d_rt_v(rng: np.random.Generator, mode: str) -> None:
    """With drag, the velocity step changes by exactly dt (-R D R^T v) / m against no drag."""
    model = MODELS[mode]
    d = np.array([0.3, 0.7, 1.1])
    x, u = random_state(rng)
    base = ModelParams()
    with_drag = ModelParams(drag_n_per_m_s=tuple(d))  # type: ignore[arg-type]
    dv = step(x, u, model, record(model, with_drag))[7:10] - step(x, u, model, record(model, base))[7:10]
    R = qt.to_matrix(x[0:4])
    np.testing.assert_allclose(dv, base.sample_time_s * (-R @ (d * (R.T @ x[7:10]))) / base.mass_kg, atol=EXACT_TOL)


@pytest.mark.parametrize("mode", MODES)
def test_a_step_of_any_length_is_the_model_over_that_length(rng: np.random.Generator, mode: str) -> None:
    """The record made for dt gives the step over dt (the asynchronous path): at rest with the
    rotors balancing gravity, two half steps are one full step."""
    model = MODELS[mode]
    params = ModelParams()
    x = np.concatenate([qt.identity(), [0.0, 0.0, 1.0], [0.3, -0.2, 0.1], np.zeros(3), np.zeros(6)])
    x = model.from_physical(x, record(model, params))
    u = np.array([0.0, 0.0, params.mass_kg * params.gravity_m_s2, 0.0, 0.0, 0.0])
    full = step(x, u, model, model.record(params, 0.02, 72.0))
    half = model.record(params, 0.01, 72.0)
    twice = step(step(x, u, model, half), u, model, half)
    np.testing.assert_allclose(twice, full, atol=EXACT_TOL)


def test_model_params_from_the_transport_vehicle_are_the_defaults() -> None:
    from qukf.vehicles import preset

    transport = preset("transport")
    assert ModelParams.from_vehicle(transport, 9.81, 0.01) == ModelParams()
    calibrated = ModelParams.from_vehicle(transport, 9.80665, 0.005, drag_n_per_m_s=(0.1, 0.2, 0.3))
    assert calibrated.drag_n_per_m_s == (0.1, 0.2, 0.3)
    assert calibrated.gravity_m_s2 == 9.80665 and calibrated.sample_time_s == 0.005
    assert calibrated.mass_kg == transport.mass_kg and calibrated.J.tolist() == transport.inertia.tolist()


@pytest.mark.parametrize("name", sorted(MODELS))
def test_set_dt_gives_the_record_fill_makes(name: str) -> None:
    """A record rewritten for a new step (``set_dt``, only its fields that depend on the step) is
    the record ``fill`` makes for that step, field by field, bit for bit; for a full inertia too,
    and for a model with more blocks (the IMU's biases)."""
    from qukf.sensors.imu import ACCEL_BIAS, GYRO_BIAS

    rng = np.random.default_rng(11)
    params = full_inertia(rng)
    for model in (MODELS[name], MODELS[name].with_blocks((ACCEL_BIAS, GYRO_BIAS))):
        rec = model.record(params, 0.01, 2.0)
        for dt in (0.0037, 0.01, 1e-6, 0.25):
            model.set_dt(rec, params, dt, 2.0)
            fresh = model.record(params, dt, 2.0)
            for field in model.dtype.names or ():
                np.testing.assert_array_equal(rec[0][field], fresh[0][field], err_msg=f"{name}: {field} at dt {dt}")
