"""Faults and bad input: dropouts, outlier gates, resets after a persistent
jump, non-finite samples, a large initial attitude error, the unit norm over a long run, the
sign of the measured quaternion, covariance health, and clear errors that leave the state alone.

The truth is the coupled model itself (its exact discretisation) under hover thrust with a
constant human wrench, so that every estimator's model is right and only the faults differ.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.configio import ConfigError
from qukf.estimators import ESTIMATOR_NAMES, Estimator, initial_state, make_estimator
from qukf.filters.base import FilterInputError
from qukf.layout import PHYSICAL
from qukf.models import MODELS, EstimatorConfig, ModelNoise, ModelParams, SensorNoise
from qukf.models.params import FaultConfig
from qukf.sensors import SENSOR_SETS, SensorSet, units_of

GROUP_NAMES = SENSOR_SETS["paper"]
PAPER_SET = SensorSet(units_of("paper"), PHYSICAL)
WrenchEstimator = Estimator


def initial_state_from_measurement(y: np.ndarray) -> np.ndarray:
    return initial_state(PAPER_SET, y)

PARAMS = ModelParams()
CONFIG = EstimatorConfig()
STRICT = dataclasses.replace(CONFIG, faults=FaultConfig(strict=True))
NO_GATES = dataclasses.replace(CONFIG, sensors={n: SensorNoise(gate_probability=1.0) for n in GROUP_NAMES})
HOVER_U = np.array([0.0, 0.0, PARAMS.mass_kg * PARAMS.gravity_m_s2, 0.0, 0.0, 0.0])
# Measurement noise standard deviations, Table II's R: attitude (rad), position (m), rate (rad/s).
SIGMA = np.r_[np.full(3, 1e-2), np.full(3, 1e-2), np.full(3, np.sqrt(1e-3))]
SIGMA_POS = 1e-2
# The truth: level hover at 1 m under a constant push (F_h world N, M_h body N m).
PUSH = np.array([0.5, -0.3, 0.2, 0.0, 0.0, 0.05])
STEPS_PER_S = round(1.0 / PARAMS.sample_time_s)

# Dropout: 2 s of measurements, 5 s of none, 3 s of measurements again.
DROPOUT_START, DROPOUT_STEPS, AFTER_STEPS = 2 * STEPS_PER_S, 5 * STEPS_PER_S, 3 * STEPS_PER_S
# The position variance at the end of the outage is at least this many times its value before.
DROPOUT_GROWTH_MIN = 100.0
# Recovered: RMS error over the last second (measured <= 6 mm, 0.03 m/s, 0.2 deg).
RECOVERED_POS_RMS_M = 0.02
RECOVERED_VEL_RMS_M_S = 0.1
RECOVERED_ATT_RMS_DEG = 1.0

# Spikes: one sample in SPIKE_EVERY carries a +-SPIKE_SIGMAS sigma error on every position axis.
SPIKE_SIGMAS = 20.0
SPIKE_EVERY = 25
SPIKE_STEPS = 3 * STEPS_PER_S
SPIKE_MAX_SHIFT_M = 0.01

# A persistent jump of the position measurement (m, world x).
JUMP_M = 1.0
JUMP_AT = STEPS_PER_S
# Before the reset the estimate stays this close to a twin run without the jump (it only
# predicts its position meanwhile), after it this close to the twin plus the jump (right
# after the reset it is one measurement, sigma 1 cm per axis); the velocity stays this close to the twin's (the
# reset cuts the position-velocity correlation; measured <= 0.03 m/s coupled, 0.13 paper).
JUMP_HOLD_M = 0.03
JUMP_FOLLOW_M = 0.05
JUMP_VEL_SHIFT_M_S = {"coupled": 0.1, "paper": 0.25}

# A 90 degree initial attitude error with a large initial attitude variance (rad^2).
ATT_ERROR_RAD = np.pi / 2
LARGE_P0_ROT = 1.0
HUGE_P0_ROT = (np.pi / 2) ** 2
CONVERGED_ATT_DEG = 1.0
CONVERGE_STEPS = 2 * STEPS_PER_S

# The long run: 10^5 steps of a torque-free tumble (the human carries the weight).
LONG_STEPS = 100_000
UNIT_NORM_TOL = 1e-12
TUMBLE_OMEGA = np.array([0.3, -0.2, 0.5])

SIGN_EQUALITY_TOL = 1e-12


def measure(x: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``y = [exp(n_att) ⊗ q, r + n_pos, omega + n_rate]`` (10,) of the state ``x`` (19,)."""
    return np.concatenate([qt.boxplus(x[0:4], n[0:3]), x[4:7] + n[3:6], x[10:13] + n[6:9]])


def push_truth(steps: int, wrench: np.ndarray = PUSH, u: np.ndarray = HOVER_U,
               omega: np.ndarray | None = None) -> np.ndarray:
    """The true states (steps + 1, 19) of the coupled model from a level hover at 1 m."""
    model = MODELS["coupled"]
    rec = model.record(PARAMS)
    xs = np.empty((steps + 1, 19))
    xs[0] = np.r_[1.0, 0, 0, 0, 0, 0, 1.0, np.zeros(3), np.zeros(3) if omega is None else omega, wrench]
    for k in range(steps):
        model.f(xs[k], u, rec[0], xs[k + 1])
    return xs


def measurements(xs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Noisy measurements (len(xs), 10) of the true states ``xs``, drawn from ``rng``."""
    n = rng.standard_normal((xs.shape[0], 9)) * SIGMA
    return np.concatenate([qt.boxplus(xs[:, 0:4], n[:, 0:3]), xs[:, 4:7] + n[:, 3:6], xs[:, 10:13] + n[:, 6:9]],
                          axis=1)


def start(name: str, y0: np.ndarray, config: EstimatorConfig = CONFIG) -> WrenchEstimator:
    return make_estimator(name, PARAMS, config, initial_state_from_measurement(y0))


def att_err_deg(q: np.ndarray, q_true: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(qt.boxminus(q, q_true))))


def rms(a: np.ndarray) -> float:
    """RMS of a series of scalars (n,) or of the norms of a series of vectors (n, d)."""
    sq = a**2 if a.ndim == 1 else np.sum(a**2, axis=-1)
    return float(np.sqrt(np.mean(sq)))


def snapshot(est: WrenchEstimator) -> tuple[np.ndarray, np.ndarray, str]:
    return est.x, est.P, json.dumps(est.health)


def assert_unchanged(est: WrenchEstimator, before: tuple[np.ndarray, np.ndarray, str]) -> None:
    x, P, health = before
    np.testing.assert_array_equal(est.x, x)
    np.testing.assert_array_equal(est.P, P)
    assert json.dumps(est.health) == health


# --- 1. dropouts --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_five_second_dropout_grows_the_covariance_and_the_estimate_recovers(
        rng: np.random.Generator, name: str) -> None:
    steps = DROPOUT_START + DROPOUT_STEPS + AFTER_STEPS
    xs = push_truth(steps)
    ys = measurements(xs, rng)
    est = start(name, ys[0])
    pos_var, errs = [], []
    for k in range(1, steps + 1):
        est.predict(HOVER_U)
        outage = DROPOUT_START <= k < DROPOUT_START + DROPOUT_STEPS
        est.update_all(None if outage else ys[k])
        P = est.P
        np.testing.assert_array_equal(P, P.T)  # symmetric after every step
        pos_var.append(np.trace(P[3:6, 3:6]))
        errs.append((est.r_w - xs[k, 4:7], est.v_w - xs[k, 7:10], att_err_deg(est.q_wb, xs[k, 0:4])))
    # pos_var[k - 1] is at step k: from the last step before the outage to its last step
    during = np.array(pos_var[DROPOUT_START - 2 : DROPOUT_START + DROPOUT_STEPS - 1])
    assert np.all(np.diff(during) > 0.0), "the position variance must grow at every step of the outage"
    assert during[-1] > DROPOUT_GROWTH_MIN * during[0]
    assert est.health["missing"] == dict.fromkeys(GROUP_NAMES, DROPOUT_STEPS)
    tail = errs[-STEPS_PER_S:]
    assert rms(np.array([e[0] for e in tail])) < RECOVERED_POS_RMS_M
    assert rms(np.array([e[1] for e in tail])) < RECOVERED_VEL_RMS_M_S
    assert rms(np.array([e[2] for e in tail])) < RECOVERED_ATT_RMS_DEG
    assert est.health["repairs"] == 0


@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-paper"])
def test_a_mask_of_present_groups_is_a_partial_update(rng: np.random.Generator, name: str) -> None:
    """Without the position group the update equals one whose position values are garbage."""
    xs = push_truth(20)
    ys = measurements(xs, rng)
    a, b = start(name, ys[0]), start(name, ys[0])
    for k in range(1, 21):
        a.predict(HOVER_U)
        b.predict(HOVER_U)
        garbage = ys[k].copy()
        garbage[4:7] = np.nan
        a.update_all(ys[k], present=[True, False, True])
        b.update_all(garbage, present=np.array([1, 0, 1]))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
    assert a.health["missing"] == {"attitude": 0, "position": 20, "rate": 0}
    assert b.health["skipped"] == 0  # absent values are not looked at


# --- 2. outliers -------------------------------------------------------------------------
def spiky(ys: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """``ys`` with a +-20 sigma error on every position axis of one sample in SPIKE_EVERY."""
    out = np.array(ys, copy=True)
    idx = np.arange(SPIKE_EVERY, out.shape[0], SPIKE_EVERY)
    out[idx, 4:7] += SPIKE_SIGMAS * SIGMA_POS * rng.choice([-1.0, 1.0], size=(idx.size, 3))
    return out, idx.size


def run_positions(name: str, ys: np.ndarray, config: EstimatorConfig) -> tuple[np.ndarray, WrenchEstimator]:
    est = start(name, ys[0], config)
    rs = []
    for y in ys[1:]:
        est.predict(HOVER_U)
        est.update_all(y)
        rs.append(est.r_w)
    return np.array(rs), est


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_twenty_sigma_position_spikes_move_the_state_less_than_1cm(rng: np.random.Generator, name: str) -> None:
    ys = measurements(push_truth(SPIKE_STEPS), rng)
    bad, n_spikes = spiky(ys, rng)
    clean, _ = run_positions(name, ys, CONFIG)
    gated, est = run_positions(name, bad, CONFIG)
    assert np.max(np.linalg.norm(gated - clean, axis=1)) < SPIKE_MAX_SHIFT_M
    assert est.health["rejected"]["position"] >= n_spikes
    assert est.health["resets"]["position"] == 0
    # The same spikes without the gates do move the state (the test can fail).
    ungated, _ = run_positions(name, bad, NO_GATES)
    assert np.max(np.linalg.norm(ungated - clean, axis=1)) > SPIKE_MAX_SHIFT_M


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
@pytest.mark.parametrize("reset_after", [5, 10])
def test_a_1m_position_jump_is_rejected_then_reset_after_n(rng: np.random.Generator, name: str,
                                                           reset_after: int) -> None:
    """Compared with a twin run on the same measurements without the jump."""
    steps = JUMP_AT + 2 * STEPS_PER_S
    ys = measurements(push_truth(steps), rng)
    jumped = ys.copy()
    jumped[JUMP_AT:, 4] += JUMP_M
    config = dataclasses.replace(CONFIG, faults=FaultConfig(reset_after=reset_after))
    est, twin = start(name, jumped[0], config), start(name, ys[0], config)
    offset = np.array([JUMP_M, 0.0, 0.0])
    for k in range(1, steps + 1):
        for e, y in ((est, jumped[k]), (twin, ys[k])):
            e.predict(HOVER_U)
            e.update_all(y)
        n_since = k - JUMP_AT + 1  # measurements since the jump, this one included
        assert np.linalg.norm(est.v_w - twin.v_w) < JUMP_VEL_SHIFT_M_S[est.mode], k
        if 1 <= n_since < reset_after:
            assert est.health["consecutive_rejections"]["position"] == n_since
            assert np.linalg.norm(est.r_w - twin.r_w) < JUMP_HOLD_M
        if n_since == reset_after:
            assert est.health["resets"]["position"] == 1
            np.testing.assert_array_equal(est.r_w, jumped[k, 4:7])  # reset to the measurement
        if n_since >= reset_after:
            assert np.linalg.norm(est.r_w - (twin.r_w + offset)) < JUMP_FOLLOW_M
    health = est.health
    assert health["resets"] == {"attitude": 0, "position": 1, "rate": 0}
    assert health["rejected"]["position"] >= reset_after


# --- 3./4. non-finite samples --------------------------------------------------------------
@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-paper"])
def test_nan_samples_are_skipped_and_counted_by_default(rng: np.random.Generator, name: str) -> None:
    xs = push_truth(30)
    ys = measurements(xs, rng)
    est, twin = start(name, ys[0]), start(name, ys[0])
    for k in range(1, 11):
        for e in (est, twin):
            e.predict(HOVER_U)
            e.update_all(ys[k])
    # A NaN input: the last finite one is held over the step.
    est.predict([np.nan, 0.0, 0.0, 0.0, 0.0, 0.0])
    twin.predict(HOVER_U)
    np.testing.assert_array_equal(est.x, twin.x)
    # An all-NaN measurement: nothing to update with.
    before = est.x, est.P
    est.update_all(np.full(10, np.nan))
    np.testing.assert_array_equal(est.x, before[0])
    np.testing.assert_array_equal(est.P, before[1])
    # NaN in the position group only: the other groups are used.
    y = ys[11].copy()
    y[5] = np.inf
    est.update_all(y)
    twin.update_all(ys[11], present=[True, False, True])
    np.testing.assert_array_equal(est.x, twin.x)
    np.testing.assert_array_equal(est.P, twin.P)
    assert est.health["skipped"] == 3
    assert twin.health["skipped"] == 0
    assert np.all(np.isfinite(est.x)) and np.all(np.isfinite(est.P))


def test_an_input_nan_before_any_finite_input_skips_the_step() -> None:
    est = make_estimator("qukf-coupled", PARAMS, CONFIG, push_truth(0)[0])
    before = est.x, est.P
    est.predict(np.full(6, np.nan))
    np.testing.assert_array_equal(est.x, before[0])
    np.testing.assert_array_equal(est.P, before[1])
    assert est.health["skipped"] == 1


@pytest.mark.parametrize(("method", "value", "match"), [
    ("predict", [np.nan, 0.0, 0.0, 0.0, 0.0, 0.0], r"u must be finite"),
    ("update_all", np.r_[1.0, 0, 0, 0, 0, np.nan, 1, 0, 0, 0], r"y must be finite .*'position'"),
    ("update_all", np.r_[np.nan, 0, 0, 0, 0, 0, 1, 0, 0, 0], r"y must be finite .*'attitude'"),
])
def test_strict_mode_raises_on_nan_and_leaves_the_state(method: str, value: np.ndarray, match: str) -> None:
    est = make_estimator("qukf-coupled", PARAMS, STRICT, push_truth(0)[0])
    before = snapshot(est)
    with pytest.raises(FilterInputError, match=match):
        getattr(est, method)(value)
    assert_unchanged(est, before)


# --- large initial attitude error ----------------------------------------------------------
def with_p0_rot(config: EstimatorConfig, mode: str, p0_rot: float) -> EstimatorConfig:
    noise = config.noise(mode)
    sigma0 = {**noise.sigma0, "q_wb": (float(np.sqrt(p0_rot)),) * 3}
    return dataclasses.replace(config, **{mode: dataclasses.replace(noise, sigma0=sigma0)})


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
@pytest.mark.parametrize(("p0_rot", "resets_allowed"), [(LARGE_P0_ROT, False), (HUGE_P0_ROT, True)])
def test_a_90_degree_initial_attitude_error_converges(rng: np.random.Generator, name: str, p0_rot: float,
                                                      resets_allowed: bool) -> None:
    """With sigma = 57 deg the first update takes the measurement in. With sigma = 90 deg the
    QUKF's attitude sigma points spread beyond pi (sqrt(18) sigma), its S comes out too small
    and the gate rejects the attitude until the reset: it still converges, and never fails."""
    xs = push_truth(CONVERGE_STEPS, wrench=np.zeros(6))
    ys = measurements(xs, rng)
    x0 = initial_state_from_measurement(ys[0])
    x0[0:4] = qt.multiply(qt.from_rotvec(ATT_ERROR_RAD * np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)), x0[0:4])
    config = with_p0_rot(CONFIG, name.split("-")[1], p0_rot)
    est = make_estimator(name, PARAMS, config, x0)
    assert att_err_deg(est.q_wb, xs[0, 0:4]) == pytest.approx(np.degrees(ATT_ERROR_RAD), abs=2.0)
    for k in range(1, CONVERGE_STEPS + 1):
        est.predict(HOVER_U)
        est.update_all(ys[k])
        assert np.all(np.isfinite(est.x)) and np.all(np.isfinite(est.P))
    assert att_err_deg(est.q_wb, xs[-1, 0:4]) < CONVERGED_ATT_DEG
    assert np.all(np.linalg.eigvalsh(est.P) > 0.0)
    health = est.health
    assert health["repairs"] == 0
    if not resets_allowed:
        assert health["resets"] == dict.fromkeys(GROUP_NAMES, 0)


# --- unit norm over 10^5 steps -------------------------------------------------------------
def test_quaternion_stays_unit_over_1e5_steps(rng: np.random.Generator) -> None:
    """A torque-free tumble with no thrust, the human holding the weight (F_h = m g up)."""
    weight = np.r_[0.0, 0.0, PARAMS.mass_kg * PARAMS.gravity_m_s2, 0.0, 0.0, 0.0]
    xs = push_truth(LONG_STEPS, wrench=weight, u=np.zeros(6), omega=TUMBLE_OMEGA)
    ys = measurements(xs, rng)
    x0 = xs[0].copy()
    est = make_estimator("qukf-coupled", PARAMS, CONFIG, x0)
    if not est.compiled:
        pytest.skip("10^5 steps need the compiled estimator (NUMBA_DISABLE_JIT is set)")
    u = np.zeros(6)
    worst = 0.0
    for k in range(1, LONG_STEPS + 1):
        est.predict(u)
        est.update_all(ys[k])
        worst = max(worst, abs(float(np.linalg.norm(est.q_wb)) - 1.0))
    assert worst < UNIT_NORM_TOL
    assert att_err_deg(est.q_wb, xs[-1, 0:4]) < CONVERGED_ATT_DEG
    assert est.health["repairs"] == 0


# --- the sign of the measured quaternion ----------------------------------------------------
@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_minus_q_as_the_measurement_gives_the_same_result(rng: np.random.Generator, name: str) -> None:
    xs = push_truth(50)
    ys = measurements(xs, rng)
    flipped = ys.copy()
    flipped[:, 0:4] *= -1.0
    a = make_estimator(name, PARAMS, CONFIG, initial_state_from_measurement(ys[0]))
    b = make_estimator(name, PARAMS, CONFIG, initial_state_from_measurement(ys[0]))
    for k in range(1, 51):
        a.predict(HOVER_U)
        b.predict(HOVER_U)
        a.update_all(ys[k])
        b.update_all(flipped[k])
        qa, qb = a.q_wb, b.q_wb
        np.testing.assert_allclose(qb * np.sign(qa @ qb), qa, atol=SIGN_EQUALITY_TOL, rtol=0)
        np.testing.assert_allclose(b.x[4:], a.x[4:], atol=SIGN_EQUALITY_TOL, rtol=0)
        np.testing.assert_allclose(b.P, a.P, atol=SIGN_EQUALITY_TOL, rtol=0)


# --- covariance health ---------------------------------------------------------------------
@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-coupled"])
def test_a_broken_covariance_is_repaired_and_counted(name: str) -> None:
    est = make_estimator(name, PARAMS, CONFIG, push_truth(0)[0])
    # Not positive definite, so its Cholesky factorisation fails. The P setter refuses such a
    # matrix, so the test reaches inside, into the live buffer: no public way to break it.
    est._filter.live_state()[1][0, 0] = -1.0
    est.predict(HOVER_U)
    est.update_all(measure(push_truth(1)[1], np.zeros(9)))
    assert est.health["repairs"] >= 1
    assert np.all(np.isfinite(est.P)) and np.all(np.linalg.eigvalsh(est.P) > 0.0)
    np.testing.assert_array_equal(est.P, est.P.T)
    json.dumps(est.health)  # the counts are JSON-ready, for the results


# --- bad input: a clear error naming the argument, the state unchanged ----------------------
Y_OK = np.r_[1.0, 0, 0, 0, 0, 0, 1.0, 0, 0, 0]


@pytest.mark.parametrize(("method", "args", "match"), [
    ("predict", ([1.0, 0.0, 0.0],), r"u must have shape \(6,\), got \(3,\)"),
    ("predict", (np.zeros((1, 6)),), r"u must have shape \(6,\)"),
    ("predict", (["a", "b", "c", "d", "e", "f"],), r"u must be an array of 6 numbers"),
    ("update_all", (np.zeros(9),), r"y must have shape \(10,\), got \(9,\)"),
    ("update_all", (np.r_[1.1, Y_OK[1:]],), r"y\[0:4\] must be a unit quaternion, its norm is 1.1"),
    ("update_all", (np.r_[0.0, Y_OK[1:]],), r"y\[0:4\] must be a unit quaternion, its norm is 0"),
    ("update_all", (Y_OK, [True, False]), r"present must be 3 booleans"),
    ("update_all", (Y_OK, [2, 0, 1]), r"present must be 3 booleans"),
])
def test_malformed_sample_is_refused_naming_it_and_the_state_is_unchanged(method: str, args: tuple,
                                                                         match: str) -> None:
    est = make_estimator("qukf-coupled", PARAMS, CONFIG, push_truth(0)[0])
    est.predict(HOVER_U)
    est.update_all(Y_OK)
    before = snapshot(est)
    with pytest.raises(ValueError, match=match):
        getattr(est, method)(*args)
    assert_unchanged(est, before)


def test_a_near_unit_quaternion_is_normalised() -> None:
    est = make_estimator("qukf-coupled", PARAMS, CONFIG, push_truth(0)[0])
    y = Y_OK.copy()
    y[0:4] = qt.from_rotvec([0.01, 0.0, 0.0]) * (1.0 + 1e-8)
    est.predict(HOVER_U)
    est.update_all(y)
    assert abs(np.linalg.norm(est.q_wb) - 1.0) < UNIT_NORM_TOL


X0_OK = np.r_[1.0, 0, 0, 0, 0, 0, 1.0, np.zeros(12)]


@pytest.mark.parametrize(("build", "match"), [
    (lambda: make_estimator("qukf-coupled", PARAMS, CONFIG, X0_OK[:18]), r"x0 must have shape \(19,\)"),
    (lambda: make_estimator("qukf-coupled", PARAMS, CONFIG, np.r_[np.nan, X0_OK[1:]]), r"x0 must be finite"),
    (lambda: make_estimator("ekf-paper", PARAMS, CONFIG, np.r_[2.0, X0_OK[1:]]),
     r"x0\[0:4\] must be a unit quaternion"),
    (lambda: make_estimator("ukf-coupled", PARAMS, CONFIG, X0_OK), r"unknown estimator 'ukf-coupled'"),
    (lambda: initial_state_from_measurement(np.r_[0, 0, 0, 0, Y_OK[4:]]), r"y\[0:4\] must be a quaternion"),
    (lambda: initial_state_from_measurement(np.r_[Y_OK[:9], np.nan]), r"y must be finite"),
    (lambda: ModelParams(sample_time_s=0.0), r"sample_time_s: must be finite and > 0, got 0.0"),
    (lambda: ModelParams(sample_time_s=-0.01), r"sample_time_s: must be finite and > 0"),
    (lambda: SensorNoise(gate_probability=1.5), r"gate_probability: must lie in \(0, 1\]"),
    (lambda: SensorNoise(gate_probability=0.0), r"gate_probability: must lie in \(0, 1\]"),
    (lambda: make_estimator("qukf-coupled", PARAMS, dataclasses.replace(
        CONFIG, sensors={"position": SensorNoise(variance=(1e-4, 1e-4))}), X0_OK),
     r"estimator.sensors.variance.position: must be 3 finite numbers > 0"),
    (lambda: make_estimator("qukf-coupled", PARAMS, dataclasses.replace(
        CONFIG, coupled=ModelNoise(q={"upsilon_f": (1.0, 1.0, 1.0)})), X0_OK),
     r"estimator.coupled.q.upsilon_f: no such block in the coupled state"),
    (lambda: FaultConfig(reset_after=-1), r"reset_after: must be an integer >= 0"),
    (lambda: SensorNoise(variance=(1e-4, -1.0, 1e-4)), r"variance\[1\]: must be finite and > 0"),
    (lambda: EstimatorConfig(delta=0.0), r"delta: must be finite and > 0"),
])
def test_invalid_construction_or_configuration_is_refused_naming_it(build, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=match):
        build()


def test_fault_config_reads_from_toml_with_its_path_in_errors() -> None:
    from qukf.configio import from_mapping

    c = from_mapping(EstimatorConfig, {"faults": {"reset_after": 3, "strict": True},
                                       "sensors": {"attitude": {"gate_probability": 0.99},
                                                   "position": {"gate_probability": 1.0}}})
    assert c.faults.reset_after == 3 and c.faults.strict
    gates = make_estimator("qukf-coupled", PARAMS, c, X0_OK).sensors.gates
    assert gates[1] == np.inf and gates[0] == pytest.approx(11.3448667)
    assert make_estimator("qukf-coupled", PARAMS, CONFIG, X0_OK).sensors.gates == pytest.approx([16.2662362] * 3)
    with pytest.raises(ConfigError, match=r"faults.reset_after: must be an integer"):
        from_mapping(EstimatorConfig, {"faults": {"reset_after": 1.5}})
