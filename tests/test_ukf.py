"""The generic UKF against exact references."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.ukf import UKF

# On a linear-Gaussian model the UKF must reproduce the Kalman filter to round-off.
KF_EQUALITY_TOL = 1e-9
# The quaternion in the state stays unit to this over long runs.
UNIT_NORM_TOL = 1e-12


def linear_model(rng: np.random.Generator, nx: int = 4, ny: int = 2):
    dt = 0.1
    F = np.eye(nx) + dt * rng.normal(size=(nx, nx)) * 0.3
    B = rng.normal(size=(nx, 2))
    H = rng.normal(size=(ny, nx))
    A = rng.normal(size=(nx, nx))
    Q = 0.01 * (A @ A.T + np.eye(nx))
    C = rng.normal(size=(ny, ny))
    R = 0.1 * (C @ C.T + np.eye(ny))
    return F, B, H, Q, R


def kalman_filter(F, B, H, Q, R, x, P, us, ys):
    """The textbook Kalman filter, written out independently of qukf."""
    xs, Ps = [], []
    for u, y in zip(us, ys, strict=True):
        x = F @ x + B @ u
        P = F @ P @ F.T + Q
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (y - H @ x)
        P = (np.eye(len(x)) - K @ H) @ P
        xs.append(x)
        Ps.append(P)
    return np.array(xs), np.array(Ps)


# One linear model for every weighting below, its f and h defined once: numba compiles the
# filter's step around a given pair of compiled functions (it cannot cache that step on disk),
# so a fresh pair per test would compile it again for each.
LINEAR_SEED = 20261224
F_LIN, B_LIN, H_LIN, Q_LIN, R_LIN = linear_model(np.random.default_rng(LINEAR_SEED))


def f_lin(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return F_LIN @ x + B_LIN @ u


def h_lin(x: np.ndarray) -> np.ndarray:
    return H_LIN @ x


LINEAR_FNS = {False: (f_lin, h_lin), True: (numba.njit(f_lin), numba.njit(h_lin))}


@pytest.mark.parametrize(("alpha", "beta", "kappa"), [(1.0, 0.0, 0.0), (1.0, 2.0, 0.0), (0.5, 2.0, 1.0)])
@pytest.mark.parametrize("compiled", [False, True])
def test_ukf_equals_kalman_filter_on_linear_model(
    rng: np.random.Generator, alpha: float, beta: float, kappa: float, compiled: bool
) -> None:
    F, B, H, Q, R = F_LIN, B_LIN, H_LIN, Q_LIN, R_LIN
    x0 = rng.normal(size=4)
    P0 = np.diag(rng.uniform(0.5, 2.0, size=4))
    us = rng.normal(size=(50, 2))
    ys = rng.normal(size=(50, 2))
    f, h = LINEAR_FNS[compiled]
    filt = UKF(f, h, x0, P0, Q, R, alpha=alpha, beta=beta, kappa=kappa)
    assert filt.compiled is compiled
    xs, Ps = [], []
    for u, y in zip(us, ys, strict=True):
        filt.predict(u)
        filt.update(y)
        xs.append(filt.x.copy())
        Ps.append(filt.P.copy())
    xs_kf, Ps_kf = kalman_filter(F, B, H, Q, R, x0, P0, us, ys)
    np.testing.assert_allclose(np.array(xs), xs_kf, atol=KF_EQUALITY_TOL, rtol=0)
    np.testing.assert_allclose(np.array(Ps), Ps_kf, atol=KF_EQUALITY_TOL, rtol=0)


def test_predict_without_input(rng: np.random.Generator) -> None:
    F, _, H, Q, R = linear_model(rng)
    filt = UKF(lambda x, u: F @ x, lambda x: H @ x, np.zeros(4), np.eye(4), Q, R)
    filt.predict(None)
    filt.predict()
    np.testing.assert_allclose(filt.P, F @ (F @ F.T + Q) @ F.T + Q, atol=KF_EQUALITY_TOL)


DT = 0.01


@numba.njit
def attitude_f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """State [q_wb, omega_b]: q <- q ⊗ exp(omega dt), omega a random walk."""
    out = x.copy()
    a = np.sqrt(x[4] ** 2 + x[5] ** 2 + x[6] ** 2) * DT
    c, s = np.cos(a / 2), (np.sin(a / 2) / a * DT if a > 1e-12 else DT / 2)
    ew, ex, ey, ez = c, s * x[4], s * x[5], s * x[6]
    w, i, j, k = x[0], x[1], x[2], x[3]
    out[0] = w * ew - i * ex - j * ey - k * ez
    out[1] = w * ex + i * ew + j * ez - k * ey
    out[2] = w * ey - i * ez + j * ew + k * ex
    out[3] = w * ez + i * ey - j * ex + k * ew
    return out


@numba.njit
def attitude_h(x: np.ndarray) -> np.ndarray:
    return x[:4].copy()


def test_attitude_random_walk_converges_and_stays_unit(rng: np.random.Generator) -> None:
    steps = 10_000
    sigma_att = 0.02  # rad, attitude measurement noise
    q_true = qt.from_rotvec([2.0, -1.0, 0.5])  # far from the filter's initial guess
    omega_true = np.array([0.3, -0.2, 0.1])
    q0 = qt.identity()
    filt = UKF(attitude_f, attitude_h, np.r_[q0, 0.0, 0.0, 0.0], np.diag([4.0] * 3 + [1.0] * 3),
               np.diag([1e-8] * 3 + [1e-6] * 3), np.eye(3) * sigma_att**2,
               x_quaternions=1, y_quaternions=1)
    errors, norms = [], []
    for _ in range(steps):
        omega_true = omega_true + 1e-3 * rng.normal(size=3)
        q_true = attitude_f(np.r_[q_true, omega_true], np.zeros(0))[:4]
        y = qt.boxplus(q_true, sigma_att * rng.normal(size=3))
        if rng.uniform() < 0.5:
            y = -y  # the measured quaternion's sign is arbitrary
        filt.predict()
        filt.update(y)
        errors.append(np.linalg.norm(qt.boxminus(filt.x[:4], q_true)))
        norms.append(np.linalg.norm(filt.x[:4]))
    errors = np.array(errors)
    assert np.max(np.abs(np.array(norms) - 1.0)) < UNIT_NORM_TOL
    # After convergence the attitude error is well below the measurement noise per sample.
    assert np.sqrt(np.mean(errors[steps // 2 :] ** 2)) < 0.5 * sigma_att
    np.testing.assert_allclose(filt.x[4:], omega_true, atol=0.05)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"P0": -np.eye(4)}, "P0 must be positive definite"),
        ({"P0": np.eye(3)}, r"P0 must have shape \(4, 4\)"),
        ({"Q": np.ones((4, 4)) + np.eye(4) * 1e-20}, "Q must be positive definite"),
        ({"R": np.array([[1.0, 0.5], [0.0, 1.0]])}, "R must be symmetric"),
        ({"x0": np.array([np.nan, 0, 0, 0])}, "x0 must be finite"),
        ({"alpha": 0.0}, "alpha must be > 0"),
    ],
)
def test_bad_construction_names_the_argument(rng: np.random.Generator, kwargs: dict, match: str) -> None:
    F, _, H, Q, R = linear_model(rng)
    args = {"x0": np.zeros(4), "P0": np.eye(4), "Q": Q, "R": R} | kwargs
    with pytest.raises(ValueError, match=match):
        UKF(lambda x, u: F @ x, lambda x: H @ x, **args)


def test_non_unit_quaternion_in_x0_is_refused() -> None:
    with pytest.raises(ValueError, match=r"x0\[0:4\] must be a unit quaternion"):
        UKF(attitude_f, attitude_h, np.r_[2.0, 0, 0, 0, 0, 0, 0], np.eye(6), np.eye(6), np.eye(3),
            x_quaternions=1, y_quaternions=1)


def test_wrong_measurement_length_leaves_state_unchanged() -> None:
    filt = UKF(attitude_f, attitude_h, np.r_[1.0, 0, 0, 0, 0, 0, 0], np.eye(6), np.eye(6) * 1e-3,
               np.eye(3), x_quaternions=1, y_quaternions=1)
    x, P = filt.x.copy(), filt.P.copy()
    with pytest.raises(ValueError, match="y must have 4 numbers"):
        filt.update(np.zeros(3))
    np.testing.assert_array_equal(filt.x, x)
    np.testing.assert_array_equal(filt.P, P)


def test_input_of_the_wrong_length_is_refused() -> None:
    filt = UKF(attitude_f, attitude_h, np.r_[1.0, 0, 0, 0, 0, 0, 0], np.eye(6), np.eye(6) * 1e-3,
               np.eye(3), x_quaternions=1, y_quaternions=1, input_dim=2)
    x = filt.x.copy()
    with pytest.raises(ValueError, match=r"u must have 2 numbers \(input_dim\)"):
        filt.predict(np.zeros(3))
    np.testing.assert_array_equal(filt.x, x)
    filt.predict(np.zeros(2))


def test_filters_on_the_same_compiled_functions_share_their_compiled_step() -> None:
    f, h = LINEAR_FNS[True]
    a = UKF(f, h, np.zeros(4), np.eye(4), Q_LIN, R_LIN)
    b = UKF(f, h, np.ones(4), 2 * np.eye(4), Q_LIN, R_LIN)
    assert a.process_model.f is b.process_model.f
    assert a.measurement(0).h is b.measurement(0).h
