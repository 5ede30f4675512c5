"""The IMU: the accelerometer and the gyro in the simulator (against the plant's own
velocity, by finite differences), their biases (random-walk statistics, the estimators'
estimates of the drawn biases), their models and Jacobians, and the paper set left as it was."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.special import gammaincinv

from qukf import quaternion as qt
from qukf.dispatch import argument, measure, measure_jacobian
from qukf.estimators import model_for, units_for
from qukf.filters.base import FilterInputError
from qukf.filters.manifold import state_boxplus
from qukf.models import COUPLED, MODELS, PAPER, ModelParams
from qukf.runs.run import RunConfig, make_run_estimator, model_params, with_sensors
from qukf.sensors import UNITS, SensorSet, imu_units_of
from qukf.sensors.imu import (
    ACCEL_BIAS,
    ACCEL_BIAS0_M_S2,
    ACCEL_BIAS_RW_M_S3,
    ACCEL_NOISE_M_S2,
    GYRO_BIAS,
    GYRO_BIAS0_RAD_S,
    GYRO_BIAS_RW_RAD_S2,
    GYRO_NOISE_RAD_S,
    IMU_TRUTH,
)
from qukf.sim.config import ImuConfig, SensorConfig
from qukf.sim.loop import TruthEstimator, simulate
from qukf.sim.scenario import Scenario, Segment
from qukf.sim.sensors import draw_imu
from qukf.vehicles import preset

G = 9.81
DELTA = 72.0  # the paper model's observer gain (its record needs one)
# A short scenario with a push and a twist inside its 4 s, so that the human force, the
# attitude and the rate all move while the IMU samples.
SCENARIO = Scenario(ramp_s=0.5, segment=(Segment(name="push", start_s=0.5, end_s=3.5, Fx=2.0, Fz=1.0, Mz=0.1),))
DURATION_S = 4.0
# The transport with linear drag, so that the specific force's drag term is tested too.
DRAG = (0.3, 0.5, 0.8)

# The specific force against a second-order finite difference of the plant's velocity over one
# 1 ms substep: the truncation error is h^2/6 |a''| with |a''| of order |omega|^2 |a| ~ 1 m/s^4
# here, ~2e-7 m/s^2, and RK4's own error is far below it. A missing term (the drag, the human
# force, R instead of R^T) is 1e-2 m/s^2 or more.
FD_TOL_M_S2 = 1e-5
# The accelerometer's model on the true state against the simulator's specific force: the same
# arithmetic in another order, round-off on ~10 m/s^2.
MODEL_TOL_M_S2 = 1e-12
# Jacobians against central differences through ⊕ (step 1e-6 in error-state units).
FD_STEP = 1e-6
JACOBIAN_ATOL = 1e-6
# Random-walk and noise statistics: a sample variance of M draws has relative standard
# deviation sqrt(2 / M); the checks allow 5 of them.
SIGMAS = 5.0
# The drawn turn-on biases over this many seeds.
BIAS0_SEEDS = 2000


def imu_config(drag: bool = False, noise: bool = True) -> RunConfig:
    """A paper+imu run of DURATION_S (optionally with drag; without IMU noise: variance 0)."""
    cfg = with_sensors(dataclasses.replace(RunConfig(), duration_s=DURATION_S), "paper+imu")
    if drag:
        cfg = dataclasses.replace(cfg, vehicle=dataclasses.replace(preset("transport"), drag_n_per_m_s=DRAG))
    if not noise:
        zero = {"accelerometer": (0.0, 0.0, 0.0), "gyro": (0.0, 0.0, 0.0)}
        cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, variance=zero))
    return cfg


@pytest.fixture(scope="module")
def truth_run():
    """A drag vehicle with the truth in the loop and a noise-free IMU (biases still drawn)."""
    cfg = imu_config(drag=True, noise=False)
    return cfg, simulate(cfg, SCENARIO, TruthEstimator(cfg), progress=False)


def test_the_accelerometer_reads_the_plants_acceleration_less_gravity_in_the_body_frame(truth_run) -> None:
    cfg, res = truth_run
    imu = res.imu
    h = 1.0 / imu.rate_hz
    L = round(cfg.plant.sample_time_s * imu.rate_hz)
    # The state at every substep node: t = 0, then each sample; v (M + 1, 3).
    x0 = np.concatenate([res.q_true[0], res.r_true[0], res.v_true[0], res.omega_true[0]])
    x = np.concatenate([x0[None, :], imu.x])
    v = x[:, 7:10]
    M = imu.t.shape[0]
    a = np.empty((M, 3))
    j = (np.arange(M) % L) + 1  # sample l is the j-th of its step, j = 1..L (j = L: the step's end)
    # Within one step the input is held, so the velocity is smooth there: central differences
    # for j < L, the one-sided second-order difference at the step's end (the left limit).
    inner = j < L
    li = np.flatnonzero(inner) + 1  # index into v of the sample
    a[inner] = (v[li + 1] - v[li - 1]) / (2 * h)
    le = np.flatnonzero(~inner) + 1
    a[~inner] = (3 * v[le] - 4 * v[le - 1] + v[le - 2]) / (2 * h)
    a[:, 2] += G
    f_fd = np.einsum("mba,mb->ma", qt.to_matrix(imu.x[:, 0:4]), a)  # R^T (dv/dt + g E_z)
    accel = imu.accel_b - imu.bias[:, 0:3]  # the bias removed (no white noise in this run)
    assert np.max(np.abs(accel - f_fd)) < FD_TOL_M_S2
    # It does measure something: the human force moves it by F / m ~ 0.6 m/s^2.
    assert np.ptp(accel[:, 0]) > 0.3
    # The gyro: the plant's rate plus its bias.
    np.testing.assert_allclose(imu.gyro_b - imu.bias[:, 3:6], imu.x[:, 10:13], rtol=0, atol=1e-15)


def test_the_accelerometer_model_on_the_true_state_is_the_simulators_specific_force(truth_run) -> None:
    cfg, res = truth_run
    imu = res.imu
    model = model_for(COUPLED, ("accelerometer",))
    params = model_params(cfg)
    rec = model.record(params)
    s = SensorSet((UNITS["accelerometer"],), model.layout)
    L = round(cfg.plant.sample_time_s * imu.rate_hz)
    wrench = SCENARIO.wrench(imu.t)
    out = np.empty(3)
    worst = 0.0
    for m in range(0, imu.t.shape[0], 7):
        x = np.zeros(model.layout.nx)
        x[0:13] = imu.x[m]
        x[model.layout.slice("F_h")] = wrench[m, 0:3]
        x[model.layout.slice("M_h")] = wrench[m, 3:6]
        x[model.layout.slice(ACCEL_BIAS.name)] = imu.bias[m, 0:3]
        u = res.u_applied[m // L]  # the input held over the interval that ends at the sample
        measure(x, u, argument(rec)[0], argument(s.record)[0], out)
        worst = max(worst, float(np.max(np.abs(out - imu.accel_b[m]))))
    assert worst < MODEL_TOL_M_S2


def test_the_imu_leaves_the_flight_and_the_other_sensors_draws_as_they_were() -> None:
    # With the truth in the loop, the controllers see the same estimate whatever the sensors:
    # the plant must fly the same trajectory and the paper sensors read the same numbers, bit
    # for bit (the IMU's draws come after theirs, from the same generator).
    paper = dataclasses.replace(RunConfig(), duration_s=DURATION_S)
    imu = with_sensors(paper, "paper+imu")
    a = simulate(paper, SCENARIO, TruthEstimator(paper), progress=False)
    b = simulate(imu, SCENARIO, TruthEstimator(imu), progress=False)
    for name in ("r_true", "v_true", "q_true", "omega_true", "y_meas", "u_applied", "u_measured"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.imu is None and b.imu is not None
    assert b.imu.y.shape == (round(DURATION_S * 1000), 6)
    # The IMU's last sample of each step is at the next sample time, on the plant's state there.
    np.testing.assert_array_equal(b.imu.x[9::10][:-1, 4:7], b.r_true[1:])


def test_bias_random_walks_and_noise_have_the_configured_statistics() -> None:
    sensors = SensorConfig(set="paper+imu")
    dt = 1e-3
    M = 50_000
    d = draw_imu(np.random.default_rng(3), M, sensors, dt)
    steps = np.diff(d.bias, axis=0)
    rw = np.repeat([ACCEL_BIAS_RW_M_S3, GYRO_BIAS_RW_RAD_S2], 3) ** 2 * dt
    tol = SIGMAS * math.sqrt(2.0 / steps.shape[0])
    np.testing.assert_allclose(steps.var(axis=0) / rw, 1.0, atol=tol)
    assert np.all(np.abs(steps.mean(axis=0)) < SIGMAS * np.sqrt(rw / steps.shape[0]))
    white = np.repeat([ACCEL_NOISE_M_S2, GYRO_NOISE_RAD_S], 3) ** 2
    np.testing.assert_allclose(d.noise.var(axis=0) / white, 1.0, atol=SIGMAS * math.sqrt(2.0 / M))
    # The turn-on bias: one draw per run, N(0, bias0^2) per axis, over many seeds.
    b0 = np.array([draw_imu(np.random.default_rng(s), 1, sensors, dt).bias[0] for s in range(BIAS0_SEEDS)])
    sd0 = np.repeat([ACCEL_BIAS0_M_S2, GYRO_BIAS0_RAD_S], 3)
    # b(t_0) = b_0 + one walk step, whose variance is negligible beside bias0^2.
    np.testing.assert_allclose(b0.std(axis=0) / sd0, 1.0, atol=SIGMAS * math.sqrt(0.5 / BIAS0_SEEDS))
    # Seeded: the same generator state, the same draws.
    again = draw_imu(np.random.default_rng(3), M, sensors, dt)
    assert np.array_equal(again.bias, d.bias) and np.array_equal(again.noise, d.noise)


def test_the_configured_imu_rate_samples_every_few_substeps_and_a_bad_rate_is_refused() -> None:
    cfg = dataclasses.replace(imu_config(), duration_s=0.5)
    cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, imu=ImuConfig(rate_hz=200.0)))
    res = simulate(cfg, SCENARIO, TruthEstimator(cfg), progress=False)
    np.testing.assert_allclose(res.imu.t, (np.arange(100) + 1) * 5e-3, rtol=0, atol=1e-15)
    from qukf.configio import ConfigError

    with pytest.raises(ConfigError, match=r"^sensors\.imu\.rate_hz: 300 Hz does not divide .*1000, 500, 200, 100"):
        dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, imu=ImuConfig(rate_hz=300.0)))


def _numeric_jacobian(h, x: np.ndarray, n: int, m: int) -> np.ndarray:
    J = np.empty((m, n))
    xp, xm = np.empty_like(x), np.empty_like(x)
    for j in range(n):
        d = np.zeros(n)
        d[j] = FD_STEP
        state_boxplus(x, d, 1, xp)
        state_boxplus(x, -d, 1, xm)
        J[:, j] = (h(xp) - h(xm)) / (2 * FD_STEP)
    return J


@pytest.mark.parametrize("drag", [(0.0, 0.0, 0.0), DRAG])
@pytest.mark.parametrize("mode", ["coupled", "paper"])
def test_imu_jacobians_match_finite_differences(rng: np.random.Generator, mode: str, drag: tuple) -> None:
    units = [UNITS[n] for n in units_for(mode, "paper+imu") if UNITS[n].imu]
    model = model_for(MODELS[mode], units)
    lay = model.layout
    params = ModelParams(drag_n_per_m_s=drag)
    rec = argument(model.record(params, params.sample_time_s, DELTA))
    s = SensorSet(units, lay)
    sa = argument(s.record)
    for _ in range(5):
        x = rng.normal(size=lay.nx)
        x[0:4] = qt.from_rotvec(rng.uniform(-2.0, 2.0, size=3))
        u = np.concatenate([rng.normal(scale=0.5, size=2), [rng.uniform(20.0, 50.0)], rng.normal(scale=0.5, size=3)])

        def h(z: np.ndarray, u: np.ndarray = u) -> np.ndarray:
            out = np.empty(s.ny)
            measure(z, u, rec[0], sa[0], out)
            return out

        H = np.full((s.my, lay.n), np.nan)
        measure_jacobian(x, u, rec[0], sa[0], H)
        np.testing.assert_allclose(H, _numeric_jacobian(h, x, lay.n, s.my), rtol=1e-6, atol=JACOBIAN_ATOL)


def test_the_models_carry_the_imu_biases_as_declared_random_walks() -> None:
    coupled = model_for(COUPLED, units_for("coupled", "paper+imu"))
    assert coupled.layout.names[-2:] == (ACCEL_BIAS.name, GYRO_BIAS.name)
    lay = coupled.layout
    np.testing.assert_allclose(lay.sigma0()[lay.error_slice(ACCEL_BIAS.name)], ACCEL_BIAS0_M_S2)
    np.testing.assert_allclose(lay.q_density()[lay.error_slice(GYRO_BIAS.name)], GYRO_BIAS_RW_RAD_S2**2)
    # The paper model takes the gyro (and its bias) but not the accelerometer.
    assert units_for("paper", "paper+imu") == ("attitude", "position", "rate", "gyro")
    assert model_for(PAPER, units_for("paper", "paper+imu")).layout.names[-1] == GYRO_BIAS.name
    with pytest.raises(FilterInputError, match=r"the paper model cannot use the accelerometer .*F_h"):
        model_for(PAPER, ("accelerometer",))
    # Biases are random walks: the step copies them, the Jacobian is the identity there.
    for model in (coupled, model_for(PAPER, ("gyro",))):
        rec = argument(model.record(ModelParams(), 0.01, DELTA))
        x = np.zeros(model.layout.nx)
        x[0] = 1.0
        x[-3:] = (0.1, -0.2, 0.3)
        out = np.empty_like(x)
        model.f(x, np.array([0, 0, 30.0, 0, 0, 0]), rec[0], out)
        np.testing.assert_array_equal(out[-3:], x[-3:])
    assert imu_units_of("paper") == ()
    assert IMU_TRUTH.nx == 28


def test_the_estimators_learn_the_drawn_biases() -> None:
    # A hover with a push: after 15 s each coupled estimator's bias estimates are within three
    # of their own standard deviations of the truth, and those are well below the turn-on
    # spread it started from (it has learned the bias, and says how well).
    cfg = dataclasses.replace(imu_config(), duration_s=15.0, seed=4)
    scenario = Scenario(ramp_s=1.0, segment=(Segment(name="push", start_s=3.0, end_s=9.0, Fx=1.5, Fy=-1.0),))
    ests = [make_run_estimator(n, cfg) for n in ("qukf-coupled", "ekf-coupled", "ekf-paper")]
    res = simulate(cfg, scenario, ests[0], tuple(ests[1:]), progress=False)
    b_true = res.imu.bias[-1]
    for est in ests:
        f = est.filter
        lay = f.model.layout
        blocks = [(ACCEL_BIAS.name, slice(0, 3), ACCEL_BIAS0_M_S2), (GYRO_BIAS.name, slice(3, 6), GYRO_BIAS0_RAD_S)]
        for block, cols, sd0 in blocks:
            if block not in lay:
                continue
            est_b = f.x[lay.slice(block)]
            sd = np.sqrt(np.diag(f.P)[lay.error_slice(block)])
            err = est_b - b_true[cols]
            assert np.all(np.abs(err) <= 3.0 * sd), (est.name, block, err, sd)
            assert np.all(sd < 0.5 * sd0), (est.name, block, sd)
    assert units_for("paper", "paper+imu")[-1] == "gyro"


def test_an_unknown_set_is_refused_with_the_known_ones() -> None:
    from qukf.configio import ConfigError

    with pytest.raises(ConfigError, match=r"unknown sensor set 'imu' \(choose from: paper, paper\+imu\)"):
        with_sensors(RunConfig(), "imu")
    with pytest.raises(ValueError, match="unknown sensor set 'imu'; known: paper, paper\\+imu"):
        units_for("coupled", "imu")
    with pytest.raises(ConfigError, match=r"^sensors\.set: must be one of \['paper', 'paper\+imu'\]"):
        from qukf.configio import from_mapping

        from_mapping(RunConfig, {"sensors": {"set": "imu"}})


def test_gates_of_the_imu_are_chi_square_quantiles() -> None:
    s = SensorSet(tuple(UNITS[n] for n in ("accelerometer", "gyro")), IMU_TRUTH)
    np.testing.assert_allclose(s.gates, 2.0 * gammaincinv(1.5, 0.999))
    np.testing.assert_allclose(np.diag(s.R), [ACCEL_NOISE_M_S2**2] * 3 + [GYRO_NOISE_RAD_S**2] * 3)
