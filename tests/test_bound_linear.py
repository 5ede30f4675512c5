"""The linear-Gaussian tools behind ``qukf bound`` (:mod:`qukf.filters.linear`), each against
an independent reference: the discretisation against closed forms and numerical quadrature, the
Kalman filter, the RTS smoother and the fixed-lag smoother against the posterior mean of the
joint Gaussian of the whole trajectory, the filter's steady state against the discrete
algebraic Riccati equation, and the constant-force case against a least-squares fit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm, solve_discrete_are

from qukf.filters import linear

# Closed forms and matrix exponentials agree to rounding on these small, well-scaled matrices.
EXACT_TOL = 1e-12
# quad_vec's adaptive Gauss-Kronrod rule, asked for this relative accuracy.
QUAD_TOL = 1e-11
# The filter, smoother and batch solves on 15-step problems: a few hundred flops of rounding on
# numbers of order 1 (the batch solve's condition number is below 1e4 here).
BATCH_TOL = 1e-9
# The Riccati recursion converges geometrically; after 2000 steps it is at the fixed point.
DARE_TOL = 1e-9


def chain(m: float = 3.49) -> np.ndarray:
    """``[r, v, F]`` with ``r' = v``, ``v' = F / m``."""
    A = np.zeros((3, 3))
    A[0, 1], A[1, 2] = 1.0, 1.0 / m
    return A


def test_discretisation_of_the_force_chain_equals_its_closed_form() -> None:
    m, q, T = 3.49, 0.37, 0.01
    a = 1.0 / m
    Qc = np.zeros((3, 3))
    Qc[2, 2] = q
    Phi, Qd = linear.discretize(chain(m), Qc, T)
    Phi_exact = np.array([[1.0, T, a * T**2 / 2], [0.0, 1.0, a * T], [0.0, 0.0, 1.0]])
    Qd_exact = q * np.array([[a**2 * T**5 / 20, a**2 * T**4 / 8, a * T**3 / 6],
                             [a**2 * T**4 / 8, a**2 * T**3 / 3, a * T**2 / 2],
                             [a * T**3 / 6, a * T**2 / 2, T]])
    np.testing.assert_allclose(Phi, Phi_exact, rtol=EXACT_TOL, atol=0.0)
    np.testing.assert_allclose(Qd, Qd_exact, rtol=EXACT_TOL, atol=0.0)


def test_discretisation_of_any_model_equals_the_integral(rng: np.random.Generator) -> None:
    n, T = 4, 0.3
    A = rng.normal(size=(n, n))
    G = rng.normal(size=(n, 2))
    Qc = G @ G.T
    Phi, Qd = linear.discretize(A, Qc, T)
    integral, _ = quad_vec(lambda s: expm(A * s) @ Qc @ expm(A.T * s), 0.0, T, epsrel=QUAD_TOL)
    np.testing.assert_allclose(Phi, expm(A * T), rtol=EXACT_TOL, atol=EXACT_TOL)
    np.testing.assert_allclose(Qd, integral, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(Qd, Qd.T)


def test_first_order_hold_of_the_chain_equals_its_closed_form() -> None:
    T = 0.01
    Phi, G0, G1 = linear.foh_input(chain(), np.array([[0.0], [1.0], [0.0]]), T)
    np.testing.assert_allclose(Phi, expm(chain() * T), rtol=EXACT_TOL, atol=0.0)
    np.testing.assert_allclose(G0[:, 0], [T**2 / 3, T / 2, 0.0], rtol=EXACT_TOL, atol=1e-18)
    np.testing.assert_allclose(G1[:, 0], [T**2 / 6, T / 2, 0.0], rtol=EXACT_TOL, atol=1e-18)


def test_first_order_hold_of_any_model_equals_the_integral(rng: np.random.Generator) -> None:
    n, p, T = 3, 2, 0.2
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, p))
    _, G0, G1 = linear.foh_input(A, B, T)
    g0, _ = quad_vec(lambda s: expm(A * (T - s)) @ B * (1.0 - s / T), 0.0, T, epsrel=QUAD_TOL)
    g1, _ = quad_vec(lambda s: expm(A * (T - s)) @ B * (s / T), 0.0, T, epsrel=QUAD_TOL)
    np.testing.assert_allclose(G0, g0, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(G1, g1, rtol=1e-9, atol=1e-12)


# --- the filter and smoothers against the joint Gaussian -------------------------------------
def random_problem(rng: np.random.Generator, N: int = 15, n: int = 3, m: int = 2):
    """A small time-varying problem with known inputs and missing measurements."""
    Phi = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    G = rng.normal(size=(n, n))
    Qd = 0.05 * G @ G.T + 0.01 * np.eye(n)
    d = rng.normal(size=(N, n))
    x0 = rng.normal(size=n)
    L0 = rng.normal(size=(n, n))
    P0 = L0 @ L0.T + 0.5 * np.eye(n)
    H = rng.normal(size=(N, m, n))
    R = rng.uniform(0.1, 1.0, size=m)
    z = rng.normal(size=(N, m)) * 3.0
    z[rng.uniform(size=(N, m)) < 0.3] = np.nan
    z[0, 0] = np.nan
    return Phi, Qd, d, x0, P0, H, R, z


def joint_gaussian(Phi, Qd, d, x0, P0):
    """Mean (N n,) and covariance (N n, N n) of the whole trajectory ``[x_0, ..., x_{N-1}]``."""
    N, n = d.shape
    mu = np.empty((N, n))
    mu[0] = x0
    for k in range(1, N):
        mu[k] = Phi @ mu[k - 1] + d[k]
    # x_k - mu_k = Phi^k e_0 + sum_{i=1..k} Phi^(k-i) w_i
    T = np.zeros((N * n, N * n))
    for k in range(N):
        for i in range(k + 1):
            T[k * n : (k + 1) * n, i * n : (i + 1) * n] = np.linalg.matrix_power(Phi, k - i)
    S = np.zeros((N * n, N * n))
    S[:n, :n] = P0
    for i in range(1, N):
        S[i * n : (i + 1) * n, i * n : (i + 1) * n] = Qd
    return mu.reshape(-1), T @ S @ T.T


def posterior_mean(mu, Sigma, H, R, z, last_step):
    """Mean of the trajectory given the measurements of steps ``0..last_step`` (Gaussian
    conditioning of the joint distribution, no recursion)."""
    N, m, n = H.shape
    rows, ys, rs = [], [], []
    for k in range(last_step + 1):
        for c in range(m):
            if np.isfinite(z[k, c]):
                row = np.zeros(N * n)
                row[k * n : (k + 1) * n] = H[k, c]
                rows.append(row)
                ys.append(z[k, c])
                rs.append(R[c])
    if not rows:
        return mu.reshape(N, n)
    Hs, y = np.array(rows), np.array(ys)
    S = Hs @ Sigma @ Hs.T + np.diag(rs)
    return (mu + Sigma @ Hs.T @ np.linalg.solve(S, y - Hs @ mu)).reshape(N, n)


def test_filter_smoother_and_fixed_lag_equal_the_joint_gaussian_posterior(rng: np.random.Generator) -> None:
    Phi, Qd, d, x0, P0, H, R, z = random_problem(rng)
    N, n = d.shape
    x_f, P_f, x_p, P_p = linear.kalman_filter(Phi, Qd, d, x0, P0, H, R, z)
    x_s, C = linear.rts_smoother(Phi, x_f, P_f, x_p, P_p)
    mu, Sigma = joint_gaussian(Phi, Qd, d, x0, P0)
    for k in range(N):
        np.testing.assert_allclose(x_f[k], posterior_mean(mu, Sigma, H, R, z, k)[k], rtol=0, atol=BATCH_TOL)
    np.testing.assert_allclose(x_s, posterior_mean(mu, Sigma, H, R, z, N - 1), rtol=0, atol=BATCH_TOL)
    idx = np.arange(N, dtype=np.int64)
    for lag in (0, 1, 4):
        for comp in range(n):
            got = linear.fixed_lag(x_f, x_p, C, lag, idx, comp)
            want = [posterior_mean(mu, Sigma, H, R, z, min(k + lag, N - 1))[k, comp] for k in range(N)]
            np.testing.assert_allclose(got, want, rtol=0, atol=BATCH_TOL)


def test_filter_covariance_equals_the_joint_gaussian_posterior(rng: np.random.Generator) -> None:
    Phi, Qd, d, x0, P0, H, R, z = random_problem(rng, N=8)
    N, n = d.shape
    _, P_f, _, _ = linear.kalman_filter(Phi, Qd, d, x0, P0, H, R, z)
    _, Sigma = joint_gaussian(Phi, Qd, d, x0, P0)
    k = N - 1
    rows = [np.eye(N * n)[k * n : (k + 1) * n]]
    meas = [(j, c) for j in range(N) for c in range(H.shape[1]) if np.isfinite(z[j, c])]
    Hs = np.array([np.concatenate([np.zeros(j * n), H[j, c], np.zeros((N - j - 1) * n)]) for j, c in meas])
    S = Hs @ Sigma @ Hs.T + np.diag([R[c] for _, c in meas])
    E = rows[0]
    P_post = E @ Sigma @ E.T - E @ Sigma @ Hs.T @ np.linalg.solve(S, Hs @ Sigma @ E.T)
    np.testing.assert_allclose(P_f[k], P_post, rtol=0, atol=BATCH_TOL)


def test_steady_state_covariance_equals_the_dare_solution() -> None:
    T, q, r = 0.01, 0.2, 1e-4
    Qc = np.zeros((3, 3))
    Qc[2, 2] = q
    Phi, Qd = linear.discretize(chain(), Qc, T)
    N = 2000
    H = np.zeros((N, 1, 3))
    H[:, 0, 0] = 1.0
    z = np.zeros((N, 1))
    _, P_f, _, P_p = linear.kalman_filter(Phi, Qd, np.zeros((N, 3)), np.zeros(3), np.eye(3), H, np.array([r]), z)
    P_dare = solve_discrete_are(Phi.T, H[0].T, Qd, np.array([[r]]))
    np.testing.assert_allclose(P_p[-1], P_dare, rtol=DARE_TOL, atol=0.0)
    K_dare = P_dare @ H[0].T / (H[0] @ P_dare @ H[0].T + r)
    np.testing.assert_allclose(P_f[-1], P_dare - K_dare @ H[0] @ P_dare, rtol=DARE_TOL, atol=1e-30)


def test_constant_force_with_q_zero_equals_least_squares(rng: np.random.Generator) -> None:
    """With no process noise the filter's last estimate is the (prior-regularised) least-squares
    fit of ``r(t) = r0 + v0 t + F t^2 / (2 m) + known`` to the positions."""
    m, T, N, r_var = 3.49, 0.01, 200, 1e-4
    Phi, Qd = linear.discretize(chain(m), np.zeros((3, 3)), T)
    a_known = 0.3 * np.sin(np.arange(N) * T)  # a known acceleration, held over each step
    d = np.zeros((N, 3))
    d[1:, 0] = a_known[:-1] * T**2 / 2
    d[1:, 1] = a_known[:-1] * T
    truth = np.array([0.2, -0.1, 1.7])
    x = truth.copy()
    r_true = np.empty(N)
    for k in range(N):
        if k:
            x = Phi @ x + d[k]
        r_true[k] = x[0]
    y = r_true + np.sqrt(r_var) * rng.standard_normal(N)
    x0, P0 = np.zeros(3), np.diag([1.0, 1.0, 100.0])
    H = np.zeros((N, 1, 3))
    H[:, 0, 0] = 1.0
    x_f, *_ = linear.kalman_filter(Phi, Qd, d, x0, P0, H, np.array([r_var]), y[:, None])
    # Least squares over theta = x_0: r_k = e_0^T Phi^k theta + (known part), with the prior as rows.
    known = np.zeros(N)
    acc = np.zeros(3)
    rows = np.empty((N, 3))
    for k in range(N):
        if k:
            acc = Phi @ acc + d[k]
        known[k] = acc[0]
        rows[k] = np.linalg.matrix_power(Phi, k)[0]
    W = np.concatenate([rows / np.sqrt(r_var), np.diag(1.0 / np.sqrt(np.diag(P0)))])
    b = np.concatenate([(y - known) / np.sqrt(r_var), x0 / np.sqrt(np.diag(P0))])
    theta, *_ = np.linalg.lstsq(W, b, rcond=None)
    x_last = np.linalg.matrix_power(Phi, N - 1) @ theta + acc
    np.testing.assert_allclose(x_f[-1], x_last, rtol=1e-8, atol=1e-10)
    assert abs(x_f[-1, 2] - truth[2]) < 0.5  # and the fit found the force (noise: ~0.1 N)


def test_fixed_lag_refuses_a_negative_lag() -> None:
    with pytest.raises(ValueError, match="lag"):
        linear.fixed_lag(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2, 2)), -1, np.arange(3), 0)
