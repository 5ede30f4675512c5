"""``filter.step(u, y)``: one compiled call that must equal ``predict(u)`` then ``update(y)``.

Equal means bit for bit (the same kernels run in the same order) in the state, the
covariance, the last update's diagnostics and every counter, and the same errors; a refused
input leaves the state unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba
import numpy as np
import pytest

from qukf.dispatch import measure, measure_jacobian, process, process_jacobian
from qukf.evaluation.bench import build_estimator, build_filter, measurement_stream
from qukf.filters.base import FilterInputError, NonFiniteInputError
from qukf.filters.ekf import EKF
from qukf.filters.records import InplaceModel
from qukf.filters.ukf import UKF

NAMES = ("qukf-paper", "qukf-coupled", "ekf-paper", "ekf-coupled")
STEPS = 200
# Same kernels, the model reached by a call through an argument or by name: equal to round-off.
SAME_CODE_TOL = 1e-12


def assert_same(a: UKF | EKF, b: UKF | EKF) -> None:
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
    np.testing.assert_array_equal(a.nis, b.nis)
    np.testing.assert_array_equal(a.accepted, b.accepted)
    np.testing.assert_array_equal(a.rejected, b.rejected)
    np.testing.assert_array_equal(a.consecutive_rejections, b.consecutive_rejections)
    assert (a.repairs, a.skipped) == (b.repairs, b.skipped)
    if a.innovation is None:
        assert b.innovation is None
    else:
        np.testing.assert_array_equal(a.innovation, b.innovation)
        np.testing.assert_array_equal(a.S, b.S)


def stream(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The hover stream with some samples that fail their gate and some partial ones."""
    u, ys = measurement_stream(STEPS, seed=int(rng.integers(1 << 31)))
    ys[50:53, 4:7] += 1.0  # a position jump: rejected by the gate three times
    return u, ys


def presence(k: int) -> np.ndarray | None:
    if k % 17 == 0:
        return np.array([True, False, True])
    if k % 29 == 0:
        return np.zeros(3, dtype=bool)  # nothing present: prediction only
    return None


@pytest.mark.parametrize("name", NAMES)
def test_step_equals_predict_then_update(name: str, rng: np.random.Generator) -> None:
    two, one = build_filter(name), build_filter(name)
    u, ys = stream(rng)
    for k in range(STEPS):
        uk = u * (1.0 + 0.01 * np.sin(k))
        two.predict(uk)
        two.update(ys[k], presence(k))
        one.step(uk, ys[k], presence(k))
        assert_same(two, one)
    assert int(two.rejected.sum()) > 0  # the gate path was exercised


def python_filters(kind: str) -> tuple[UKF | EKF, UKF | EKF]:
    """Two plain-Python filters (the generic steps, not the model-bound ones) on a small
    quaternion model: attitude driven by a rate input, attitude measured."""

    def f(x: np.ndarray, u: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
        from qukf import quaternion as qt

        out[0:4] = qt.boxplus(x[0:4], 0.01 * (u + x[4:7]))
        out[4:7] = x[4:7]

    def h(x: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
        out[:] = x[0:4]

    def F(x: np.ndarray, u: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
        out[:, :] = np.eye(6)
        out[0:3, 3:6] = 0.01 * np.eye(3)

    def H(x: np.ndarray, args: np.ndarray, out: np.ndarray) -> None:
        out[:, :] = 0.0
        out[0:3, 0:3] = np.eye(3)

    x0 = np.r_[1.0, 0.0, 0.0, 0.0, 0.1, 0.0, -0.1]
    P0, Q, R = 0.1 * np.eye(6), 1e-4 * np.eye(6), 1e-3 * np.eye(3)
    none = np.zeros(0)
    make: Callable[[], Any]
    if kind == "ukf":
        def make() -> UKF:
            return UKF.from_inplace(InplaceModel(f, h, none, none), x0, P0, Q, R, 1.0, 2.0, 0.0, 1, 1, input_dim=3)
    else:
        def make() -> EKF:
            return EKF(InplaceModel(f, h, none, none, F, H), x0, P0, Q, R, 1, 1, input_dim=3)
    return make(), make()


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_step_equals_predict_then_update_in_plain_python(kind: str, rng: np.random.Generator) -> None:
    from qukf import quaternion as qt

    two, one = python_filters(kind)
    assert not one.compiled
    for _ in range(30):
        u = 0.3 * rng.normal(size=3)
        y = qt.boxplus(qt.identity(), 0.05 * rng.normal(size=3))
        two.predict(u)
        two.update(y)
        one.step(u, y)
        assert_same(two, one)


@pytest.mark.parametrize("name", ["qukf-paper", "ekf-coupled"])
def test_step_refusals_leave_the_state_unchanged(name: str) -> None:
    u, ys = measurement_stream(3)
    f = build_filter(name)
    x, P = f.x.copy(), f.P.copy()
    bad_q = ys[0].copy()
    bad_q[0:4] *= 1.5
    with pytest.raises(FilterInputError, match=r"y\[0:4\] must be a unit quaternion"):
        f.step(u, bad_q)
    with pytest.raises(NonFiniteInputError, match="u must be finite"):
        f.step(np.r_[np.nan, u[1:]], ys[0])
    nan_y = ys[0].copy()
    nan_y[5] = np.nan
    with pytest.raises(NonFiniteInputError, match="y must be finite"):
        f.step(u, nan_y)
    with pytest.raises(FilterInputError, match="u must have"):
        f.step(u[:3], ys[0])
    np.testing.assert_array_equal(f.x, x)
    np.testing.assert_array_equal(f.P, P)
    assert f.skipped == 0


@pytest.mark.parametrize("name", ["qukf-paper", "ekf-coupled"])
def test_inputs_in_any_form_step_as_the_contiguous_float64_vectors_they_stand_for(name: str) -> None:
    # A contiguous float64 vector is taken as it is; any other form of the same numbers (a
    # list, a strided view, big-endian, with a present mask) goes through the full checks.
    u, ys = measurement_stream(40)
    wide = np.zeros((ys.shape[0], 2 * ys.shape[1]))
    wide[:, ::2] = ys
    forms: list[Callable[[int], tuple[Any, Any, Any]]] = [
        lambda k: (u, ys[k], None),
        lambda k: (u.tolist(), ys[k].tolist(), None),
        lambda k: (np.repeat(u, 2)[::2], wide[k, ::2], None),
        lambda k: (u.astype(">f8"), ys[k].astype(">f8"), None),
        lambda k: (u, ys[k], np.ones(3, dtype=bool)),
    ]
    filters = [build_filter(name) for _ in forms]
    for k in range(ys.shape[0]):
        for f, form in zip(filters, forms, strict=True):
            uk, yk, present = form(k)
            f.step(uk, yk, present)
    for f in filters[1:]:
        assert_same(filters[0], f)
    with pytest.raises(FilterInputError, match="y must have"):
        filters[0].step(u, ys[0][:-1])  # a short contiguous vector is still refused
    with pytest.raises(FilterInputError, match="u must have"):
        filters[0].step(u[:-1], ys[0])


@pytest.mark.parametrize("name", ["qukf-coupled", "ekf-paper"])
def test_step_skips_like_the_two_calls_when_not_strict(name: str) -> None:
    u, ys = measurement_stream(4)
    two, one = build_filter(name), build_filter(name)
    for f in (two, one):
        f.strict = False
    nan_u = np.r_[np.nan, u[1:]]
    nan_y = ys[1].copy()
    nan_y[0] = np.nan
    for uk, yk in ((nan_u, ys[0]), (u, nan_y), (u, None), (u, ys[2])):
        two.predict(uk)
        two.update(yk)
        one.step(uk, yk)
        assert_same(two, one)
    assert one.skipped == 2


def test_estimator_step_equals_predict_then_update_through_faults(rng: np.random.Generator) -> None:
    """The estimator layer's step, through dropouts, a sensor jump that ends in a reset,
    non-finite samples (skipped, not strict) and partial updates."""
    from qukf.estimators import make_estimator
    from qukf.evaluation.bench import hover_state
    from qukf.models.params import EstimatorConfig, ModelParams

    params, cfg = ModelParams(), EstimatorConfig()
    assert not cfg.faults.strict and cfg.faults.reset_after > 0
    u, ys = measurement_stream(300, seed=int(rng.integers(1 << 31)))
    ys[100:140, 4:7] += 0.5  # a jump that outlasts reset_after
    ys[60, 7] = np.nan
    for name in ("qukf-coupled", "ekf-paper"):
        two = make_estimator(name, params, cfg, hover_state())
        one = make_estimator(name, params, cfg, hover_state())
        for k in range(ys.shape[0]):
            uk = np.r_[np.nan, u[1:]] if k == 30 else u
            yk = None if k % 41 == 0 else ys[k]
            pres = np.array([True, k % 13 != 0, True])
            two.predict(uk)
            two.update_all(yk, pres)
            one.step(uk, yk, pres)
            np.testing.assert_array_equal(two.x, one.x)
            np.testing.assert_array_equal(two.P, one.P)
            assert two.health == one.health
        assert one.health["resets"]["position"] > 0
        assert one.health["skipped"] == 2


@numba.njit
def _f_adapter(x, u, p_arr, out):  # type: ignore[no-untyped-def]
    process(x, u, p_arr[0], out)


@numba.njit
def _F_adapter(x, u, p_arr, out):  # type: ignore[no-untyped-def]
    process_jacobian(x, u, p_arr[0], out)


_U0 = np.zeros(6)


@numba.njit
def _h_adapter(x, s_arr, out):  # type: ignore[no-untyped-def]
    # The pose and rate sensors read neither the input nor the model's record.
    measure(x, _U0, s_arr[0], s_arr[0], out)


@numba.njit
def _H_adapter(x, s_arr, out):  # type: ignore[no-untyped-def]
    measure_jacobian(x, _U0, s_arr[0], s_arr[0], out)


@pytest.mark.parametrize("name", ["qukf-paper", "ekf-coupled"])
def test_generic_compiled_step_equals_the_model_step(name: str, rng: np.random.Generator) -> None:
    """The generic compiled step (the model passed in as functions, as a user's numba functions
    would be) equals the step on the registered model, cached on disk."""
    est = build_estimator(name)
    bound = est._filter
    p_arr, s_arr = bound.params, est.sensors.record
    s = est.sensors
    x0, P0, Q = bound.x.copy(), bound.P.copy(), bound.Q.copy()
    opts: dict[str, Any] = {"groups": s.groups, "gates": s.gates, "input_dim": 6}
    generic: UKF | EKF
    if est.kind == "qukf":
        generic = UKF.from_inplace(InplaceModel(_f_adapter, _h_adapter, p_arr, s_arr), x0, P0, Q, s.R, 1.0, 2.0,
                                   0.0, 1, 1, **opts)
    else:
        generic = EKF(InplaceModel(_f_adapter, _h_adapter, p_arr, s_arr, _F_adapter, _H_adapter), x0, P0, Q, s.R, 1,
                      1, **opts)
    assert generic.compiled and bound.compiled and generic._records is None and bound._records is not None
    u, ys = stream(rng)
    for k in range(40):
        bound.step(u, ys[k], presence(k))
        generic.step(u, ys[k], presence(k))
        np.testing.assert_allclose(generic.x, bound.x, rtol=0, atol=SAME_CODE_TOL)
        np.testing.assert_allclose(generic.P, bound.P, rtol=0, atol=SAME_CODE_TOL)
