"""The four estimators, (QUKF | EKF) x (paper | coupled), on hover and on a constant push; the
fixed-rate and the asynchronous paths; the sensor sets."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numba
import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.estimators import ESTIMATOR_NAMES, initial_state, make_estimator, parse_name
from qukf.filters.base import FilterInputError
from qukf.layout import PHYSICAL
from qukf.models import MODELS, EstimatorConfig, ModelParams, SensorNoise
from qukf.models.params import FaultConfig
from qukf.sensors import SensorSet, units_of

PAPER_SET = SensorSet(units_of("paper"), PHYSICAL)


def initial_state_from_measurement(y: np.ndarray) -> np.ndarray:
    return initial_state(PAPER_SET, y)

PARAMS = ModelParams()
CONFIG = EstimatorConfig()
HOVER_U = np.array([0.0, 0.0, PARAMS.mass_kg * PARAMS.gravity_m_s2, 0.0, 0.0, 0.0])
HOVER_STEPS = 200
# Measurement noise standard deviations, Table II's R: attitude rad, position m, rate rad/s.
SIGMA_ATT, SIGMA_POS, SIGMA_RATE = 1e-2, 1e-2, np.sqrt(1e-3)

UNIT_NORM_TOL = 1e-12
# RMS of the wrench estimate over the second half of a 2 s hover with no wrench (N, N m).
# The paper mode's estimate Upsilon + delta chi_dot carries the velocity's noise times
# delta = 72 (measured: force ~0.6-0.9 N, torque ~0.1 N m over 30 seeds); the coupled mode's
# wrench is a slow random-walk state (measured: ~0.1 N, ~0.05 N m).
HOVER_WRENCH_RMS_TOL = {"paper": (1.5, 0.3), "coupled": (0.2, 0.1)}
# A constant push on the coupled model: the mean estimate over the last second of four is
# this close to the applied wrench (measured over 20 seeds: <= 0.08 N, <= 0.02 N m).
FORCE_RECOVERY_TOL = 0.2
TORQUE_RECOVERY_TOL = 0.05
PUSH_STEPS = 400
PUSH_TAIL = 100


def measure(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A noisy measurement ``[q, r, omega]`` (10,) of the true state ``x`` (19,)."""
    return np.concatenate([qt.boxplus(x[0:4], SIGMA_ATT * rng.normal(size=3)),
                           x[4:7] + SIGMA_POS * rng.normal(size=3),
                           x[10:13] + SIGMA_RATE * rng.normal(size=3)])


def hover_truth() -> np.ndarray:
    return np.concatenate([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0], np.zeros(3), np.zeros(3), np.zeros(6)])


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_hover_is_finite_unit_and_wrench_free(rng: np.random.Generator, name: str) -> None:
    truth = hover_truth()
    est = make_estimator(name, PARAMS, CONFIG, initial_state_from_measurement(measure(truth, rng)))
    assert est.name == name
    if not numba.config.DISABLE_JIT:
        assert est.compiled
    wrenches = []
    for _ in range(HOVER_STEPS):
        est.predict(HOVER_U)
        est.update_all(measure(truth, rng))
        wrenches.append(est.wrench)
        assert abs(np.linalg.norm(est.q_wb) - 1.0) < UNIT_NORM_TOL
    for value in (est.x, est.P, est.q_wb, est.r_w, est.v_w, est.omega_b, est.wrench, est.innovation, est.S):
        assert value is not None and np.all(np.isfinite(value))
    assert est.x.shape == (19,) and est.P.shape == (18, 18) and est.wrench.shape == (6,)
    assert est.innovation is not None and est.innovation.shape == (9,)
    assert est.S is not None and est.S.shape == (9, 9)
    assert np.all(np.linalg.eigvalsh(est.wrench_cov) > 0.0)
    W = est.model.wrench_jacobian(est.params)  # the wrench's covariance is W P W^T, in both modes
    np.testing.assert_array_equal(est.wrench_cov, W @ est.P @ W.T)
    np.testing.assert_allclose(est.r_w, truth[4:7], atol=5 * SIGMA_POS)
    tail = np.array(wrenches)[HOVER_STEPS // 2 :]
    rms = np.sqrt(np.mean(tail**2, axis=0))
    force_tol, torque_tol = HOVER_WRENCH_RMS_TOL[est.mode]
    assert np.all(rms[:3] < force_tol), rms
    assert np.all(rms[3:] < torque_tol), rms


@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-coupled"])
def test_coupled_mode_recovers_a_constant_push(rng: np.random.Generator, name: str) -> None:
    """Truth: the coupled model itself (exact discrete dynamics) under hover thrust with a
    constant F_h and M_hz; the system drifts away as the push accelerates it."""
    wrench = np.array([1.0, -0.8, 0.5, 0.0, 0.0, 0.1])
    truth = hover_truth()
    truth[13:19] = wrench
    model = MODELS["coupled"]
    rec = model.record(PARAMS)
    est = make_estimator(name, PARAMS, CONFIG, initial_state_from_measurement(measure(truth, rng)))
    estimates = []
    nxt = np.empty(19)
    for _ in range(PUSH_STEPS):
        model.f(truth, HOVER_U, rec[0], nxt)
        truth = nxt.copy()
        est.predict(HOVER_U)
        est.update_all(measure(truth, rng))
        estimates.append(est.wrench)
    err = np.mean(np.array(estimates)[-PUSH_TAIL:], axis=0) - wrench
    assert np.all(np.abs(err[:3]) < FORCE_RECOVERY_TOL), err
    assert np.all(np.abs(err[3:]) < TORQUE_RECOVERY_TOL), err


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_initial_wrench_is_the_physical_one_in_both_modes(rng: np.random.Generator, name: str) -> None:
    x0 = np.concatenate([qt.from_rotvec([0.1, 0.2, -0.3]), [1.0, 2.0, 3.0], [0.5, -0.5, 0.2],
                         [0.1, -0.2, 0.3], [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]])
    est = make_estimator(name, PARAMS, CONFIG, x0)
    np.testing.assert_allclose(est.wrench, x0[13:19], atol=1e-12)
    np.testing.assert_allclose(est.v_w, x0[7:10])
    np.testing.assert_allclose(est.omega_b, x0[10:13])
    assert est.innovation is None and est.S is None


@pytest.mark.parametrize(
    ("method", "value", "match"),
    [
        ("predict", [np.nan, 0.0, 0.0, 0.0, 0.0, 0.0], "u must be finite"),
        ("predict", [1.0, 0.0, 0.0], r"u must have shape \(6,\)"),
        ("update_all", np.r_[1.0, 0, 0, 0, 0, 0, np.inf, 0, 0, 0], "y must be finite"),
        ("update_all", np.zeros(9), r"y must have shape \(10,\)"),
    ],
)
def test_malformed_input_is_refused_and_state_untouched(method: str, value: list, match: str) -> None:
    # strict: a non-finite sample raises (by default a stream skips it; see tests/test_faults.py)
    strict = dataclasses.replace(CONFIG, faults=FaultConfig(strict=True))
    est = make_estimator("qukf-coupled", PARAMS, strict, hover_truth())
    x, P = est.x, est.P
    with pytest.raises(ValueError, match=match):
        getattr(est, method)(value)
    np.testing.assert_array_equal(est.x, x)
    np.testing.assert_array_equal(est.P, P)


def test_names() -> None:
    assert [parse_name(n) for n in ESTIMATOR_NAMES] == [
        ("qukf", "paper"), ("qukf", "coupled"), ("ekf", "paper"), ("ekf", "coupled")]
    with pytest.raises(ValueError, match="unknown estimator 'ukf-paper'"):
        make_estimator("ukf-paper", PARAMS, CONFIG, hover_truth())


def test_initial_state_from_measurement() -> None:
    y = np.r_[2.0 * qt.from_rotvec([0.1, 0.0, 0.0]), 1.0, 2.0, 3.0, 0.1, 0.2, 0.3]
    x0 = initial_state_from_measurement(y)
    np.testing.assert_allclose(x0, np.r_[qt.from_rotvec([0.1, 0.0, 0.0]), 1.0, 2.0, 3.0, 0, 0, 0,
                                         0.1, 0.2, 0.3, np.zeros(6)])


def test_unknown_sensors_are_refused_naming_them() -> None:
    with pytest.raises(FilterInputError, match="sensors: unknown sensor 'sonar'"):
        make_estimator("qukf-coupled", PARAMS, CONFIG, hover_truth(), sensors=("attitude", "sonar"))
    est = make_estimator("qukf-coupled", PARAMS, CONFIG, hover_truth())
    with pytest.raises(FilterInputError, match="sensor: no sensor 'gps' in this estimator's set"):
        est.update("gps", np.zeros(3))
    with pytest.raises(FilterInputError, match=r"sensor: 'position' is named twice"):
        est.update(("position", "position"), np.zeros(6))
    cfg = dataclasses.replace(CONFIG, sensors={"sonar": SensorNoise()})
    with pytest.raises(FilterInputError, match=r"estimator\.sensors\.sonar: unknown sensor"):
        make_estimator("qukf-coupled", PARAMS, cfg, hover_truth())


def test_estimator_layer_does_not_import_simulation_or_control() -> None:
    code = ("import sys, qukf.estimators; "
            "bad = [m for m in sys.modules if m.startswith(('qukf.sim', 'qukf.control'))]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
