"""The functional forms that ``qukf.ukf`` exports (``ukf_predict``, ``ukf_update``,
``ukf_update_gated``, ``sigma_points``) against exact references: on a linear-Gaussian model
they are the Kalman filter to round-off, the gated update with an open gate is the plain one,
a closed gate or an absent group leaves the prior, and the sigma points carry the mean and
covariance they were drawn from."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from qukf.ukf import sigma_points, ukf_predict, ukf_update, ukf_update_gated, ukf_weights

KF_EQUALITY_TOL = 1e-9  # the UKF against the Kalman filter on a linear model (as in test_ukf)
MOMENT_TOL = 1e-12  # the sigma points' weighted mean and covariance against x and P
NX, NY, NU = 4, 2, 2
NO_ARGS = np.zeros(0)


def _model(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    F = np.eye(NX) + 0.03 * rng.normal(size=(NX, NX))
    B = rng.normal(size=(NX, NU))
    H = rng.normal(size=(NY, NX))
    A, C = rng.normal(size=(NX, NX)), rng.normal(size=(NY, NY))
    return F, B, H, 0.01 * (A @ A.T + np.eye(NX)), 0.1 * (C @ C.T + np.eye(NY))


def _functions(F: np.ndarray, B: np.ndarray, H: np.ndarray, compiled: bool) -> tuple:
    def f(x, u, args, out):  # type: ignore[no-untyped-def]
        out[:] = F @ x + B @ u

    def h(x, args, out):  # type: ignore[no-untyped-def]
        out[:] = H @ x

    return (numba.njit(f), numba.njit(h)) if compiled else (f, h)


@pytest.mark.parametrize("compiled", [False, True])
def test_predict_and_update_are_the_kalman_filter(rng: np.random.Generator, compiled: bool) -> None:
    F, B, H, Q, R = _model(rng)
    f, h = _functions(F, B, H, compiled)
    w = ukf_weights(NX, 1.0, 2.0, 0.0)
    x, P = rng.normal(size=NX), np.diag(rng.uniform(0.5, 2.0, NX))
    xk, Pk = x.copy(), P.copy()
    for _ in range(20):
        u, y = rng.normal(size=NU), rng.normal(size=NY)
        x, P, repairs = ukf_predict(x, P, u, Q, f, NO_ARGS, 0, w)
        assert repairs == 0
        xk, Pk = F @ xk + B @ u, F @ Pk @ F.T + Q
        np.testing.assert_allclose(x, xk, atol=KF_EQUALITY_TOL, rtol=0)
        np.testing.assert_allclose(P, Pk, atol=KF_EQUALITY_TOL, rtol=0)
        x, P, nu, S, repairs = ukf_update(x, P, y, R, h, NO_ARGS, 0, 0, w)
        assert repairs == 0
        Sk = H @ Pk @ H.T + R
        K = Pk @ H.T @ np.linalg.inv(Sk)
        nuk = y - H @ xk
        xk, Pk = xk + K @ nuk, (np.eye(NX) - K @ H) @ Pk
        np.testing.assert_allclose(nu, nuk, atol=KF_EQUALITY_TOL, rtol=0)
        np.testing.assert_allclose(S, Sk, atol=KF_EQUALITY_TOL, rtol=0)
        np.testing.assert_allclose(x, xk, atol=KF_EQUALITY_TOL, rtol=0)
        np.testing.assert_allclose(P, Pk, atol=KF_EQUALITY_TOL, rtol=0)


def test_the_gated_update_with_an_open_gate_is_the_plain_update(rng: np.random.Generator) -> None:
    F, B, H, _, R = _model(rng)
    _, h = _functions(F, B, H, compiled=False)
    w = ukf_weights(NX, 1.0, 2.0, 0.0)
    x, P, y = rng.normal(size=NX), np.eye(NX), rng.normal(size=NY)
    plain = ukf_update(x, P, y, R, h, NO_ARGS, 0, 0, w)
    xg, Pg, nu, S, nis, accepted, repairs = ukf_update_gated(
        x, P, y, R, h, NO_ARGS, 0, 0, w, np.zeros(NY, dtype=np.int64), np.ones(1, dtype=np.bool_),
        np.full(1, np.inf))
    for a, b in zip((xg, Pg, nu, S), plain[:4], strict=True):
        np.testing.assert_array_equal(a, b)
    assert repairs == plain[4] == 0
    assert accepted.tolist() == [True]
    np.testing.assert_allclose(nis, [nu @ np.linalg.solve(S, nu)], rtol=1e-12)


@pytest.mark.parametrize("case", ["closed gate", "absent group"])
def test_a_rejected_or_absent_group_leaves_the_prior(rng: np.random.Generator, case: str) -> None:
    F, B, H, _, R = _model(rng)
    _, h = _functions(F, B, H, compiled=False)
    w = ukf_weights(NX, 1.0, 2.0, 0.0)
    x, P, y = rng.normal(size=NX), np.eye(NX), rng.normal(size=NY)
    present = np.array([case != "absent group"])
    gates = np.zeros(1) if case == "closed gate" else np.full(1, np.inf)
    xg, Pg, nu, _, nis, accepted, repairs = ukf_update_gated(
        x, P, y, R, h, NO_ARGS, 0, 0, w, np.zeros(NY, dtype=np.int64), present, gates)
    np.testing.assert_array_equal(xg, x)
    np.testing.assert_array_equal(Pg, P)
    assert accepted.tolist() == [False] and repairs == 0
    if case == "absent group":
        assert np.all(np.isnan(nu)) and np.all(np.isnan(nis))
    else:
        assert nis[0] > 0.0


def test_sigma_points_carry_the_mean_and_covariance(rng: np.random.Generator) -> None:
    A = rng.normal(size=(NX, NX))
    P = A @ A.T + 0.1 * np.eye(NX)
    x = rng.normal(size=NX)
    wm, wc, c = ukf_weights(NX, 0.5, 2.0, 1.0)
    X = np.empty((2 * NX + 1, NX))
    P_used, repairs = sigma_points(x, P, 0, c, X)
    assert repairs == 0
    np.testing.assert_array_equal(P_used, P)
    np.testing.assert_array_equal(X[0], x)
    np.testing.assert_allclose(wm @ X, x, atol=MOMENT_TOL, rtol=0)
    D = X - x
    np.testing.assert_allclose((wc[1:, None] * D[1:]).T @ D[1:], P, atol=MOMENT_TOL * np.abs(P).max(), rtol=0)
