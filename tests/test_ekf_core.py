"""The generic error-state EKF against an exact Kalman filter, and its wrapper's checks."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from qukf import quaternion as qt
from qukf.filters.ekf import EKF
from qukf.filters.records import InplaceModel
from test_ukf import kalman_filter, linear_model

# On a linear-Gaussian model the EKF is the Kalman filter: equal to round-off.
KF_EQUALITY_TOL = 1e-9
STEPS = 50

# The linear model travels in ``args`` as [nx, nu, ny, F (nx*nx), B (nx*nu), H (ny*nx)].


def pack_linear(F: np.ndarray, B: np.ndarray, H: np.ndarray) -> np.ndarray:
    return np.concatenate([[F.shape[0], B.shape[1], H.shape[0]], F.ravel(), B.ravel(), H.ravel()])


@numba.njit
def unpack(args):  # type: ignore[no-untyped-def]
    nx, nu, ny = int(args[0]), int(args[1]), int(args[2])
    i = 3
    F = args[i : i + nx * nx].copy().reshape((nx, nx))
    i += nx * nx
    B = args[i : i + nx * nu].copy().reshape((nx, nu))
    i += nx * nu
    H = args[i : i + ny * nx].copy().reshape((ny, nx))
    return F, B, H


def lin_f(x, u, args, out):  # type: ignore[no-untyped-def]
    F, B, _ = unpack(args)
    out[:] = F @ x + B @ u


def lin_F(x, u, args, out):  # type: ignore[no-untyped-def]
    out[:, :] = unpack(args)[0]


def lin_h(x, args, out):  # type: ignore[no-untyped-def]
    out[:] = unpack(args)[2] @ x


def lin_H(x, args, out):  # type: ignore[no-untyped-def]
    out[:, :] = unpack(args)[2]


PLAIN = (lin_f, lin_h, lin_F, lin_H)
COMPILED = tuple(numba.njit(fn) for fn in PLAIN)


@pytest.mark.parametrize("compiled", [False, True])
def test_ekf_equals_kalman_filter_on_linear_model(rng: np.random.Generator, compiled: bool) -> None:
    F, B, H, Q, R = linear_model(rng)
    x0 = rng.normal(size=4)
    P0 = np.diag(rng.uniform(0.5, 2.0, size=4))
    us = rng.normal(size=(STEPS, 2))
    ys = rng.normal(size=(STEPS, 2))
    args = pack_linear(F, B, H)
    fns = COMPILED if compiled else PLAIN
    filt = EKF.from_inplace(InplaceModel(fns[0], fns[1], args, args, fns[2], fns[3]), x0, P0, Q, R)
    assert filt.compiled is (compiled and not numba.config.DISABLE_JIT)
    xs, Ps, nus, Ss = [], [], [], []
    for u, y in zip(us, ys, strict=True):
        filt.predict(u)
        x_prior, P_prior = filt.x.copy(), filt.P.copy()
        filt.update(y)
        assert filt.innovation is not None and filt.S is not None
        nus.append(filt.innovation - (y - H @ x_prior))
        Ss.append(filt.S - (H @ P_prior @ H.T + R))
        xs.append(filt.x.copy())
        Ps.append(filt.P.copy())
    xs_kf, Ps_kf = kalman_filter(F, B, H, Q, R, x0, P0, us, ys)
    np.testing.assert_allclose(np.array(xs), xs_kf, atol=KF_EQUALITY_TOL, rtol=0)
    np.testing.assert_allclose(np.array(Ps), Ps_kf, atol=KF_EQUALITY_TOL, rtol=0)
    np.testing.assert_allclose(np.array(nus), 0.0, atol=KF_EQUALITY_TOL)
    np.testing.assert_allclose(np.array(Ss), 0.0, atol=KF_EQUALITY_TOL)


# A quaternion state [q, omega] with a constant-rate model: the update must inject on the manifold.
DT = 0.01


def att_f(x, u, args, out):  # type: ignore[no-untyped-def]
    out[:] = x
    out[0:4] = qt.multiply(x[0:4], qt.from_rotvec(x[4:7] * DT))


def att_F(x, u, args, out):  # type: ignore[no-untyped-def]
    out[:, :] = np.eye(6)
    out[0:3, 3:6] = DT * qt.to_matrix(x[0:4])  # first order in omega DT


def att_h(x, args, out):  # type: ignore[no-untyped-def]
    out[:] = x[0:4]


def att_H(x, args, out):  # type: ignore[no-untyped-def]
    out[:, :] = 0.0
    out[0:3, 0:3] = np.eye(3)


def test_quaternion_update_is_multiplicative_and_unit() -> None:
    """One update from the identity towards a measured rotation: the correction is applied as
    ``exp(K nu) ⊗ q`` with the closed-form gain of a diagonal prior, and q stays unit."""
    p_att, r_att = 0.04, 0.01
    P0 = np.diag([p_att] * 3 + [1.0] * 3)
    filt = EKF.from_inplace(InplaceModel(att_f, att_h, [], [], att_F, att_H), np.r_[1.0, 0, 0, 0, 0, 0, 0], P0,
                            np.eye(6) * 1e-6, np.eye(3) * r_att, x_quaternions=1, y_quaternions=1)
    rotvec = np.array([0.1, -0.2, 0.05])
    filt.update(-qt.from_rotvec(rotvec))  # the measured quaternion's sign is irrelevant
    gain = p_att / (p_att + r_att)
    np.testing.assert_allclose(filt.x[0:4], qt.from_rotvec(gain * rotvec), atol=KF_EQUALITY_TOL)
    np.testing.assert_allclose(np.diag(filt.P)[0:3], p_att * (1 - gain), atol=KF_EQUALITY_TOL)
    assert filt.innovation is not None
    np.testing.assert_allclose(filt.innovation, rotvec, atol=KF_EQUALITY_TOL)


def test_wrong_measurement_length_leaves_state_unchanged() -> None:
    filt = EKF.from_inplace(InplaceModel(att_f, att_h, [], [], att_F, att_H), np.r_[1.0, 0, 0, 0, 0, 0, 0], np.eye(6),
                            np.eye(6) * 1e-3, np.eye(3), x_quaternions=1, y_quaternions=1)
    x, P = filt.x.copy(), filt.P.copy()
    with pytest.raises(ValueError, match="y must have 4 numbers"):
        filt.update(np.zeros(3))
    np.testing.assert_array_equal(filt.x, x)
    np.testing.assert_array_equal(filt.P, P)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"P0": -np.eye(6)}, "P0 must be positive definite"),
        ({"Q": np.eye(5)}, r"Q must have shape \(6, 6\)"),
        ({"x0": np.r_[2.0, 0, 0, 0, 0, 0, 0]}, r"x0\[0:4\] must be a unit quaternion"),
        ({"x0": np.r_[np.nan, 0, 0, 0, 0, 0, 0]}, "x0 must be finite"),
    ],
)
def test_bad_construction_names_the_argument(kwargs: dict, match: str) -> None:
    base = {"x0": np.r_[1.0, 0, 0, 0, 0, 0, 0], "P0": np.eye(6), "Q": np.eye(6), "R": np.eye(3)} | kwargs
    with pytest.raises(ValueError, match=match):
        EKF.from_inplace(InplaceModel(att_f, att_h, [], [], att_F, att_H), x_quaternions=1, y_quaternions=1, **base)


def test_a_joint_s_that_is_not_positive_definite_leaves_the_state_and_rejects_every_group() -> None:
    """Each group's block of ``S`` passes its gate, but together they are not positive
    definite (a ``P`` no filter would hold, given to the kernel directly): nothing is applied."""
    from qukf.filters.checks import int_views
    from qukf.filters.ekf_core import ekf_correct_into, ekf_filter_workspace, ekf_views

    n, my = 2, 2
    P = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3 and -1; each diagonal entry positive
    R = 1e-6 * np.eye(my)
    groups, gates = np.array([0, 1]), np.full(2, np.inf)
    ws, iws = ekf_filter_workspace(n, my, my, groups, gates, 0)
    v = ekf_views(ws, n, my, my, 2)
    v.H[:, :] = np.eye(2)
    v.nu[:] = [0.1, -0.2]
    x, x_out, P_out = np.array([5.0, 6.0]), np.full(2, np.nan), np.full((2, 2), np.nan)
    present = np.ones(2, dtype=np.bool_)
    assert ekf_correct_into(x, P, R, 0, 0, present, ws, iws, x_out, P_out) == 0
    accepted = int_views(iws, my, my, 2)[2]
    assert np.all(np.isfinite(v.nis)) and not np.any(accepted)  # the gates passed; the update did not
    np.testing.assert_array_equal(x_out, x)
    np.testing.assert_array_equal(P_out, P)
