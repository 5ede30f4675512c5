"""The asynchronous estimator API: ``predict_to(t, u)`` over intervals of any length and
``update(sensor, y, t)`` as samples arrive, against the fixed-rate path and exact references."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.estimators import ESTIMATOR_NAMES, make_estimator
from qukf.filters.base import FilterInputError
from qukf.layout import PHYSICAL
from qukf.models import MODELS, EstimatorConfig, ModelParams
from qukf.models.params import FaultConfig

PARAMS = ModelParams()
CONFIG = EstimatorConfig()
HOVER_U = np.array([0.0, 0.0, PARAMS.mass_kg * PARAMS.gravity_m_s2, 0.0, 0.0, 0.0])
SIGMA = {"attitude": 1e-2, "position": 1e-2, "rate": np.sqrt(1e-3)}
STEPS = 300
# The sensors of the multi-rate test and their periods in fixed steps (100, 50 and 20 Hz).
PERIODS = {"attitude": 1, "position": 2, "rate": 5}
# Same kernels, the same operations, except that the step length is rebuilt from nanoseconds.
BIT_EXACT = 0.0
# The EKF's mean after an irregular interval against the model stepped over that interval
# (the same function; only the Python-side record differs): round-off.
SAME_CODE_TOL = 1e-12
# Each sensor on its own at its own rate still estimates the hover: position within this
# multiple of its noise, the wrench within these bounds (N, N m) over the last second.
POSITION_SIGMAS = 5.0
HOVER_WRENCH_TOL = (0.3, 0.1)


def truth_at(k: int) -> np.ndarray:
    """The hover with a slow drift, so the state moves: (19,) physical."""
    x = np.zeros(PHYSICAL.nx)
    x[PHYSICAL.slice("q_wb")] = qt.from_rotvec([0.0, 0.0, 0.001 * k])
    x[PHYSICAL.slice("r_w")] = (0.001 * k, 0.0, 1.0)
    return x


def measurements(rng: np.random.Generator) -> np.ndarray:
    ys = np.empty((STEPS, 10))
    for k in range(STEPS):
        x = truth_at(k)
        ys[k, 0:4] = qt.boxplus(x[0:4], SIGMA["attitude"] * rng.normal(size=3))
        ys[k, 4:7] = x[4:7] + SIGMA["position"] * rng.normal(size=3)
        ys[k, 7:10] = x[10:13] + SIGMA["rate"] * rng.normal(size=3)
    return ys


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_equal_intervals_give_the_fixed_rate_numbers_bit_for_bit(name: str, rng: np.random.Generator) -> None:
    ys = measurements(rng)
    fixed = make_estimator(name, PARAMS, CONFIG, truth_at(0))
    late = make_estimator(name, PARAMS, CONFIG, truth_at(0))
    for k in range(1, STEPS):
        u = HOVER_U * (1.0 + 0.001 * np.sin(k))
        fixed.step(u, ys[k])
        t = k * PARAMS.sample_time_s
        late.predict_to(t, u)
        late.update(("attitude", "position", "rate"), ys[k], t)
        np.testing.assert_array_equal(late.x, fixed.x)
        np.testing.assert_array_equal(late.P, fixed.P)
    assert late.health == fixed.health
    assert late.t == pytest.approx((STEPS - 1) * PARAMS.sample_time_s)


def _present(k: int) -> np.ndarray:
    return np.array([k % PERIODS[n] == 0 for n in ("attitude", "position", "rate")])


@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-paper"])
def test_sensors_at_100_50_and_20_hz_fuse_as_the_fixed_rate_path_with_masks(name: str,
                                                                            rng: np.random.Generator) -> None:
    """At each sample time the sensors that have a sample are fused together; in between, only
    the prediction runs. The asynchronous path, fed the samples with their own times, equals
    the fixed-rate path fed the same samples with the masks of who has one."""
    ys = measurements(rng)
    fixed = make_estimator(name, PARAMS, CONFIG, truth_at(0))
    late = make_estimator(name, PARAMS, CONFIG, truth_at(0))
    slices = {"attitude": slice(0, 4), "position": slice(4, 7), "rate": slice(7, 10)}
    for k in range(1, STEPS):
        present = _present(k)
        fixed.step(HOVER_U, ys[k], present)
        t = k * PARAMS.sample_time_s
        late.predict_to(t, HOVER_U)
        names = [n for n, p in zip(slices, present, strict=True) if p]
        if names:
            late.update(names, np.concatenate([ys[k, slices[n]] for n in names]), t)
        np.testing.assert_array_equal(late.x, fixed.x)
        np.testing.assert_array_equal(late.P, fixed.P)
    h = late.health
    # The fixed path counts each absent sensor as missing; each sensor was absent when it had no sample.
    assert fixed.health["missing"] == {n: sum(1 for k in range(1, STEPS) if k % PERIODS[n]) for n in PERIODS}
    assert h["rejected"] == fixed.health["rejected"]


@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-coupled"])
def test_each_sensor_fused_alone_at_its_own_rate_tracks_the_truth(name: str, rng: np.random.Generator) -> None:
    """Sequential single-sensor updates (attitude at 100 Hz, position at 50, rate at 20, each at
    its own time, offset within the step) keep the estimate on the truth."""
    ys = measurements(rng)
    est = make_estimator(name, PARAMS, CONFIG, truth_at(0))
    wrench = []
    for k in range(1, STEPS):
        t = k * PARAMS.sample_time_s
        est.predict_to(t, HOVER_U)
        est.update("attitude", ys[k, 0:4], t)
        if k % 2 == 0:
            est.update("position", ys[k, 4:7], t + 0.002)  # 2 ms later: a prediction first
        if k % 5 == 0:
            est.update("rate", ys[k, 7:10], t + 0.004)
        wrench.append(est.wrench)
    np.testing.assert_allclose(est.r_w, truth_at(STEPS - 1)[4:7], atol=POSITION_SIGMAS * SIGMA["position"])
    tail = np.abs(np.array(wrench)[-100:]).mean(axis=0)
    assert np.all(tail[:3] < HOVER_WRENCH_TOL[0]) and np.all(tail[3:] < HOVER_WRENCH_TOL[1]), tail
    assert est.health["late"] == 0


def test_irregular_intervals_discretise_the_model_over_each(rng: np.random.Generator) -> None:
    """The EKF's prediction is ``x <- f(x)``, ``P <- F P F^T + Q dt``: over irregular intervals
    its state and covariance are the model's, stepped with a record made for each interval."""
    model = MODELS["coupled"]
    est = make_estimator("ekf-coupled", PARAMS, CONFIG, truth_at(0))
    x, P = est.x, est.P
    q_density = est.q_density
    t = 0.0
    for dt in (0.01, 0.0037, 0.025, 0.01, 0.0001, 0.05):
        u = HOVER_U + rng.normal(scale=0.1, size=6)
        t += dt
        est.predict_to(t, u)
        rec = model.record(PARAMS, round(dt * 1e9) / 1e9)
        x_next, F = np.empty_like(x), np.empty((18, 18))
        model.f(x, u, rec[0], x_next)
        model.F(x, u, rec[0], F)
        x, P = x_next, F @ P @ F.T + np.diag(q_density * round(dt * 1e9) / 1e9)
        np.testing.assert_allclose(est.x, x, rtol=0, atol=SAME_CODE_TOL)
        np.testing.assert_allclose(est.P, P, rtol=1e-12, atol=1e-15)


def test_a_late_sample_is_counted_and_dropped_or_refused_when_strict(rng: np.random.Generator) -> None:
    ys = measurements(rng)
    est = make_estimator("qukf-coupled", PARAMS, CONFIG, truth_at(0))
    est.predict_to(0.02, HOVER_U)
    x, P = est.x, est.P
    est.update("position", ys[1, 4:7], 0.01)
    np.testing.assert_array_equal(est.x, x)
    np.testing.assert_array_equal(est.P, P)
    assert est.health["late"] == 1
    strict = make_estimator("qukf-coupled", PARAMS, dataclasses.replace(CONFIG, faults=FaultConfig(strict=True)),
                            truth_at(0))
    strict.predict_to(0.02, HOVER_U)
    with pytest.raises(FilterInputError, match=r"t: a sample at 0.01 s is older than the estimate \(0.02 s\)"):
        strict.update("position", ys[1, 4:7], 0.01)


def test_predict_to_goes_forward_only_and_leaves_everything_on_a_refusal() -> None:
    est = make_estimator("ekf-paper", PARAMS, CONFIG, truth_at(0))
    est.predict_to(0.05, HOVER_U)
    x, P, health = est.x, est.P, est.health
    with pytest.raises(FilterInputError, match=r"t: 0.04 s is before the estimate's time 0.05 s"):
        est.predict_to(0.04, HOVER_U)
    with pytest.raises(FilterInputError, match=r"u must have shape \(6,\)"):
        est.predict_to(0.06, HOVER_U[:4])
    np.testing.assert_array_equal(est.x, x)
    np.testing.assert_array_equal(est.P, P)
    assert est.health == health and est.t == 0.05
    est.predict_to(0.05, 2.0 * HOVER_U)  # the same time: nothing moves, the input is kept
    np.testing.assert_array_equal(est.x, x)


def test_a_fixed_step_after_an_irregular_one_is_again_the_model_step(rng: np.random.Generator) -> None:
    """The record is rewritten for each new interval and back for the fixed step: a fixed step
    after an odd interval equals a fresh estimator's fixed step from the same state."""
    est = make_estimator("qukf-paper", PARAMS, CONFIG, truth_at(0))
    est.predict_to(0.0123, HOVER_U)
    ref = make_estimator("qukf-paper", PARAMS, CONFIG, truth_at(0))
    ref._filter.x, ref._filter.P = est._filter.x, est._filter.P
    y = measurements(rng)[1]
    est.step(HOVER_U, y)
    ref.step(HOVER_U, y)
    np.testing.assert_array_equal(est.x, ref.x)
    np.testing.assert_array_equal(est.P, ref.P)
