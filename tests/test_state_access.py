"""Loose ends of the state's access: the ``x`` and ``P`` setters validate as
the constructor does, a prediction that raises changes nothing (no counter either), a finite
input that overflows the model is refused like a non-finite one, and a sensor's reset gives the
covariance its documented structure, with the velocity widened by the drift of the rejected
position innovations.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.estimators import ESTIMATOR_NAMES, Estimator, make_estimator
from qukf.filters.base import FilterInputError, NonFiniteInputError
from qukf.models import MODELS, EstimatorConfig, ModelParams
from qukf.models.params import FaultConfig
from qukf.ukf import UKF

PARAMS = ModelParams()
CONFIG = EstimatorConfig()
STRICT = dataclasses.replace(CONFIG, faults=FaultConfig(strict=True))
HOVER_U = np.array([0.0, 0.0, PARAMS.mass_kg * PARAMS.gravity_m_s2, 0.0, 0.0, 0.0])
# A finite input that overflows every model: the velocity step is F dt / m ~ 1e306 m/s, whose
# square (in the covariance) is infinite.
OVERFLOWING_U = np.array([0.0, 0.0, 1e308, 0.0, 0.0, 0.0])
X0 = np.r_[1.0, 0, 0, 0, 0, 0, 1.0, np.zeros(12)]
STEPS_PER_S = round(1.0 / PARAMS.sample_time_s)

# A reset's blocks are compared with a twin that never resets, fed the same samples: the
# update before the reset is the same computation in both, so the blocks a reset leaves
# alone agree to round-off (the two filters run the same code on the same numbers).
TWIN_EQUALITY_TOL = 0.0
# P + d^2 - P is d^2 to a few ulps of P.
ROUND_OFF = 1e-15
# The position measurements drift away at this rate (m/s, world x) from an offset the gate
# rejects; the velocity variance of the reset grows by the drift's square within this fraction
# (the estimate's own velocity, ~0 at hover, is part of the innovations' slope).
DRIFT_M_S = 1.0
DRIFT_OFFSET_M = 1.0
DRIFT_REL_TOL = 0.05
RESET_AFTER = 10
# The attitude measurements are rotated by this much (rad, about body x) from some time on.
ATTITUDE_JUMP_RAD = 0.5


def snapshot(est: Estimator) -> tuple[np.ndarray, np.ndarray, str, float]:
    return est.x, est.P, json.dumps(est.health), est.t


def assert_unchanged(est: Estimator, before: tuple[np.ndarray, np.ndarray, str, float]) -> None:
    x, P, health, t = before
    np.testing.assert_array_equal(est.x, x)
    np.testing.assert_array_equal(est.P, P)
    assert json.dumps(est.health) == health
    assert est.t == t


def level_measurement(r_w: np.ndarray, q_wb: np.ndarray = X0[0:4]) -> np.ndarray:
    """The paper set's ``y = [q_wb, r_w, omega_b]`` (10,) of a body at rest."""
    return np.r_[q_wb, r_w, np.zeros(3)]


# --- the setters -----------------------------------------------------------------------------
def quaternion_ukf(x0: np.ndarray, P0: np.ndarray) -> UKF:
    """A generic UKF on a state ``[q (4), w (3)]`` (a quaternion block first)."""
    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.r_[qt.boxplus(x[0:4], 0.01 * x[4:7]), x[4:7]]

    def h(x: np.ndarray) -> np.ndarray:
        return x[4:7]

    return UKF(f, h, x0, P0, 1e-4 * np.eye(6), 1e-2 * np.eye(3), x_quaternions=1)


GOOD_X = np.r_[1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3]
GOOD_P = np.eye(6)
BAD_X = [
    (np.r_[np.nan, GOOD_X[1:]], r"finite"),
    (np.r_[1.5, GOOD_X[1:]], r"unit quaternion, its norm is 1.5"),
]
NOT_PD = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, -1.0])
ASYMMETRIC = np.eye(6) + np.triu(np.ones((6, 6)), 1) * 0.1
BAD_P = [
    (np.eye(5), r"shape"),
    (np.where(np.eye(6) > 0, np.nan, 0.0), r"finite"),
    (ASYMMETRIC, r"symmetric"),
    (NOT_PD, r"positive definite"),
]


@pytest.mark.parametrize(("bad", "match"), BAD_X)
def test_the_x_setter_refuses_what_the_constructor_refuses(bad: np.ndarray, match: str) -> None:
    with pytest.raises(FilterInputError, match=match):
        quaternion_ukf(bad, GOOD_P)
    f = quaternion_ukf(GOOD_X, GOOD_P)
    with pytest.raises(FilterInputError, match=match):
        f.x = bad
    np.testing.assert_array_equal(f.x, GOOD_X)


@pytest.mark.parametrize(("bad", "match"), BAD_P)
def test_the_P_setter_refuses_what_the_constructor_refuses(bad: np.ndarray, match: str) -> None:
    with pytest.raises(FilterInputError, match=match):
        quaternion_ukf(GOOD_X, bad)
    f = quaternion_ukf(GOOD_X, GOOD_P)
    with pytest.raises(FilterInputError, match=match):
        f.P = bad
    np.testing.assert_array_equal(f.P, GOOD_P)


def test_the_x_setter_refuses_another_shape() -> None:
    f = quaternion_ukf(GOOD_X, GOOD_P)
    with pytest.raises(FilterInputError, match=r"x must have shape \(7,\), got \(6,\)"):
        f.x = GOOD_X[:6]
    np.testing.assert_array_equal(f.x, GOOD_X)


def test_the_x_setter_renormalises_a_near_unit_quaternion() -> None:
    f = quaternion_ukf(GOOD_X, GOOD_P)
    f.x = np.r_[1.0 + 1e-9, GOOD_X[1:]]
    assert abs(np.linalg.norm(f.x[0:4]) - 1.0) < 1e-15


# --- a prediction that raises ------------------------------------------------------------------
@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
@pytest.mark.parametrize(("call", "match"), [
    (lambda e: e.predict(np.full(6, np.nan)), r"u must be finite"),
    (lambda e: e.predict(OVERFLOWING_U), r"the prediction under u = .* is not finite"),
    (lambda e: e.predict(HOVER_U[:4]), r"u must have shape \(6,\)"),
    (lambda e: e.predict_to(e.t - 0.01, HOVER_U), r"before the estimate's time"),
    (lambda e: e.predict_to(e.t + 0.013, OVERFLOWING_U), r"the prediction under u = .* is not finite"),
    (lambda e: e.step(OVERFLOWING_U, level_measurement(np.r_[0, 0, 1.0])), r"the prediction under u"),
])
def test_a_prediction_that_raises_changes_nothing(name: str, call, match: str) -> None:  # type: ignore[no-untyped-def]
    est = make_estimator(name, PARAMS, STRICT, X0)
    for _ in range(3):
        est.step(HOVER_U, level_measurement(np.r_[0, 0, 1.0]))
    before = snapshot(est)
    with pytest.raises(FilterInputError, match=match):
        call(est)
    assert_unchanged(est, before)


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_an_overflowing_input_is_skipped_and_the_last_good_one_held(name: str) -> None:
    est = make_estimator(name, PARAMS, CONFIG, X0)
    twin = make_estimator(name, PARAMS, CONFIG, X0)
    for e in (est, twin):
        e.step(HOVER_U, level_measurement(np.r_[0, 0, 1.0]))
    est.predict(OVERFLOWING_U)
    twin.predict(HOVER_U)
    np.testing.assert_array_equal(est.x, twin.x)
    np.testing.assert_array_equal(est.P, twin.P)
    assert np.all(np.isfinite(est.P))
    assert est.health["skipped"] == 1 and twin.health["skipped"] == 0
    assert est.t == twin.t


def test_the_generic_filter_refuses_an_overflowing_prediction() -> None:
    """``x -> 1e100 x``: the second prediction's variance (1e400) overflows."""
    for strict in (True, False):
        f = UKF(lambda x, u: x * 1e100, lambda x: x, GOOD_X[4:], np.eye(3), np.eye(3), np.eye(3), strict=strict)
        f.predict(None)
        x, P = f.x, f.P
        if strict:
            with pytest.raises(NonFiniteInputError, match=r"the prediction under u = \[\] is not finite"):
                f.predict(None)
        else:
            f.predict(None)
            assert f.skipped == 1
        np.testing.assert_array_equal(f.x, x)
        np.testing.assert_array_equal(f.P, P)


# --- resets ------------------------------------------------------------------------------------
def run_pair(name: str, ys: np.ndarray) -> tuple[Estimator, Estimator, int]:
    """An estimator that resets after RESET_AFTER rejections and a twin that never does, fed
    ``ys``; stops right after the first reset. Returns both and the step of the reset."""
    resetting = make_estimator(name, PARAMS, dataclasses.replace(CONFIG, faults=FaultConfig(reset_after=RESET_AFTER)),
                               X0)
    twin = make_estimator(name, PARAMS, dataclasses.replace(CONFIG, faults=FaultConfig(reset_after=0)), X0)
    for k, y in enumerate(ys):
        for e in (resetting, twin):
            e.step(HOVER_U, y)
        if sum(resetting.health["resets"].values()):
            return resetting, twin, k
    raise AssertionError("no reset happened")


def reset_blocks(est: Estimator, block: str) -> tuple[slice, slice]:
    layout = est.model.layout
    return layout.error_slice(block), est.sensors.residual_slices[{"q_wb": "attitude", "r_w": "position"}[block]]


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_an_attitude_reset_gives_its_block_the_sensor_noise_and_no_cross_terms(name: str) -> None:
    jump = qt.from_rotvec(np.array([ATTITUDE_JUMP_RAD, 0.0, 0.0]))
    ys = np.array([level_measurement(np.r_[0, 0, 1.0], jump if k >= STEPS_PER_S else X0[0:4])
                   for k in range(2 * STEPS_PER_S)])
    est, twin, k = run_pair(name, ys)
    assert k == STEPS_PER_S + RESET_AFTER - 1
    e, r = reset_blocks(est, "q_wb")
    P, P_twin = est.P, twin.P
    R = est.sensors.R
    np.testing.assert_array_equal(P[e, e], R[r, r])
    rest = np.ones(P.shape[0], dtype=bool)
    rest[e] = False
    assert np.all(P[e][:, rest] == 0.0) and np.all(P[rest][:, e] == 0.0)
    np.testing.assert_allclose(P[np.ix_(rest, rest)], P_twin[np.ix_(rest, rest)], rtol=0, atol=TWIN_EQUALITY_TOL)
    np.testing.assert_allclose(est.q_wb, ys[k, 0:4], rtol=0, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(P) > 0.0)


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_a_position_reset_widens_the_velocity_by_the_drift_of_the_rejected_innovations(name: str) -> None:
    t = np.arange(2 * STEPS_PER_S) * PARAMS.sample_time_s
    start = STEPS_PER_S
    r_x = np.where(np.arange(t.size) >= start, DRIFT_OFFSET_M + DRIFT_M_S * (t - t[start]), 0.0)
    ys = np.array([level_measurement(np.r_[r_x[k], 0.0, 1.0]) for k in range(t.size)])
    est, twin, k = run_pair(name, ys)
    assert k == start + RESET_AFTER - 1
    assert est.health["resets"]["position"] == 1
    layout = est.model.layout
    e, r = reset_blocks(est, "r_w")
    ev = layout.error_slice("v_w")
    P, P_twin = est.P, twin.P
    R = est.sensors.R
    np.testing.assert_array_equal(P[e, e], R[r, r])
    others = np.ones(P.shape[0], dtype=bool)
    others[e] = False
    assert np.all(P[e][:, others] == 0.0)
    widening = np.diag(P[ev, ev] - P_twin[ev, ev])
    # x drifts: its variance grows by the drift's square; y and z do not drift: unchanged.
    assert widening[0] == pytest.approx(DRIFT_M_S**2, rel=DRIFT_REL_TOL)
    np.testing.assert_array_equal(widening[1:], 0.0)
    off = P[ev, ev] - np.diag(np.diag(P[ev, ev]))
    np.testing.assert_array_equal(off, P_twin[ev, ev] - np.diag(np.diag(P_twin[ev, ev])))
    unrelated = others.copy()
    unrelated[ev] = False
    np.testing.assert_array_equal(P[np.ix_(unrelated, unrelated)], P_twin[np.ix_(unrelated, unrelated)])
    assert np.all(np.linalg.eigvalsh(P) > 0.0)


def test_a_reset_without_drift_does_not_widen() -> None:
    est = make_estimator("qukf-coupled", PARAMS, CONFIG, X0)
    est.step(HOVER_U, level_measurement(np.r_[0, 0, 1.0]))
    P0 = est.P
    est.reset("position", np.r_[0.5, 0.0, 1.0])
    ev = MODELS["coupled"].layout.error_slice("v_w")
    np.testing.assert_array_equal(est.P[ev, ev], P0[ev, ev])
    est.reset("position", np.r_[0.5, 0.0, 1.0], velocity_drift=np.r_[0.0, 0.2, 0.0])
    np.testing.assert_allclose(np.diag(est.P[ev, ev] - P0[ev, ev]), [0.0, 0.04, 0.0], rtol=0, atol=ROUND_OFF)


# --- the compiled calls through their entry points ----------------------------------------------
def test_strided_inputs_give_the_contiguous_results() -> None:
    """The steps call the compiled code through entry points that do not check layouts: an input
    that is a strided view (a column of a log) must be made contiguous before, and give the same
    numbers as a contiguous copy."""
    ys = np.stack([level_measurement(np.r_[0.01 * k, 0.0, 1.0]) for k in range(5)], axis=1)  # (10, 5)
    us = np.stack([HOVER_U] * 5, axis=1)  # (6, 5)
    a = make_estimator("ekf-coupled", PARAMS, CONFIG, X0)
    b = make_estimator("ekf-coupled", PARAMS, CONFIG, X0)
    for k in range(5):
        assert not ys[:, k].flags.c_contiguous
        a.step(us[:, k], ys[:, k])
        b.step(us[:, k].copy(), ys[:, k].copy())
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)


def test_q_and_r_are_assigned_in_place_and_checked() -> None:
    f = quaternion_ukf(GOOD_X, GOOD_P)
    Q, R = f.Q, f.R
    f.Q = 2e-4 * np.eye(6)
    f.measurement(0).R = 2e-2 * np.eye(3)
    assert f.Q is Q and f.R is R  # the same buffers, which the compiled steps read
    np.testing.assert_array_equal(f.Q, 2e-4 * np.eye(6))
    np.testing.assert_array_equal(f.R, 2e-2 * np.eye(3))
    with pytest.raises(FilterInputError, match="Q must be symmetric"):
        f.Q = ASYMMETRIC
    with pytest.raises(FilterInputError, match=r"R must have shape \(3, 3\)"):
        f.measurement(0).R = np.eye(2)
    np.testing.assert_array_equal(f.Q, 2e-4 * np.eye(6))


def test_after_the_first_call_the_entry_point_is_installed_and_agrees() -> None:
    import numba

    from qukf._jit import entry_point_after_first_call, is_compiled

    @numba.njit
    def axpy(a: float, x: np.ndarray, y: np.ndarray) -> float:
        return float(np.sum(a * x + y))

    installed: list[object] = []
    call = entry_point_after_first_call(axpy, installed.append)
    x, y = np.arange(3.0), np.ones(3)
    assert call(2.0, x, y) == axpy(2.0, x, y)
    if is_compiled(axpy):
        (ep,) = installed
        assert ep is not axpy and ep(2.0, x, y) == axpy(2.0, x, y)  # type: ignore[operator]
    else:
        assert call is axpy
