"""The smoother of the filter core (qukf.filters.rts): the unscented and the extended RTS
recursion against the linear Kalman/RTS reference (exact on a linear-Gaussian model), the
fixed-lag buffer (lags, varying intervals, missing updates, marks, chain breaks, a growing ring)
and the manifold case on a small quaternion model."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from qukf import quaternion as qt
from qukf._jit import python_version
from qukf.filters import linear
from qukf.filters import rts as sm
from qukf.filters.ekf import EKF
from qukf.filters.records import InplaceModel, ProcessModel
from qukf.filters.ukf import UKF

Array = NDArray[np.float64]

# The UKF and EKF on a linear model are the Kalman filter up to round-off (sums in another order,
# the UKF's mean through 2n+1 weighted points, a Joseph-form EKF update); a few hundred steps of
# it stay within this relative tolerance of the closed form (the estimates are O(1)).
LINEAR_TOL = 1e-9
MASS_KG = 2.0
STEP_NS = 10_000_000  # 10 ms
R_POS = 1e-4  # m^2, position noise
QC = np.diag([1e-8, 1e-8, 0.2])  # continuous noise of [r, v, F]: m^2/s, (m/s)^2/s, N^2/s
P0 = np.diag([0.1**2, 0.1**2, 1.0])
N_STEPS = 200
EMPTY = np.zeros(0)


def channel(dt: float) -> tuple[Array, Array]:
    """The 1-D force channel ``r' = v, v' = F / m, F' = w``: ``(Phi, Qd)`` over ``dt`` s."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0 / MASS_KG], [0.0, 0.0, 0.0]])
    return linear.discretize(A, QC, dt)


# --- the linear model in the filters' in-place form (plain Python: fast to start, and the same
# source as the compiled path) -----------------------------------------------------------------


def f_lin(x: Array, u: Array, args: Array, out: Array) -> None:
    out[:] = args.reshape(3, 3) @ x


def F_lin(x: Array, u: Array, args: Array, out: Array) -> None:
    out[:, :] = args.reshape(3, 3)


def h_lin(x: Array, args: Array, out: Array) -> None:
    out[0] = x[0]


def H_lin(x: Array, args: Array, out: Array) -> None:
    out[0, :] = (1.0, 0.0, 0.0)


def linear_filter(kind: str, args: Array, Q: Array) -> UKF | EKF:
    R = np.array([[R_POS]])
    if kind == "ukf":
        return UKF.from_inplace(InplaceModel(f_lin, h_lin, args, EMPTY), np.zeros(3), P0, Q, R)
    return EKF(InplaceModel(f_lin, h_lin, args, EMPTY, F_lin, H_lin), np.zeros(3), P0, Q, R)


def link_for(kind: str, filt: UKF | EKF, args: Array) -> sm.LinkFunction:
    """The link of an in-place filter, reading its current ``args`` and ``Q``."""
    n = filt.Q.shape[0]
    if kind == "ukf":
        assert isinstance(filt, UKF)
        ws, scratch = sm.ukf_link_workspace(3, n, filt.wm, filt.wc, 0)
        step: Callable[..., int] = python_version(sm.ukf_link_checked)
        pm = ProcessModel(filt.Q, f_lin, None, args, 0, filt.c)
        return lambda r, s: step(r[0][s], r[1][s], EMPTY, pm, ws, scratch, r[2][s], r[3][s], r[4][s])
    ews, escratch = sm.ekf_link_workspace(n)
    estep: Callable[..., int] = python_version(sm.ekf_link_checked)
    epm = ProcessModel(filt.Q, f_lin, F_lin, args, 0, None)
    return lambda r, s: estep(r[0][s], r[1][s], EMPTY, epm, ews, escratch, r[2][s], r[3][s], r[4][s])


def simulate_channel(rng: np.random.Generator, dts: Array) -> tuple[Array, Array]:
    """A true trajectory (N, 3) of the channel over the intervals ``dts`` (N-1,) and its position
    measurements (N,)."""
    x = np.array([0.0, 0.0, 1.0])
    xs = [x]
    for dt in dts:
        Phi, Qd = channel(float(dt))
        x = Phi @ x + np.linalg.cholesky(Qd + 1e-30 * np.eye(3)) @ rng.standard_normal(3)
        xs.append(x)
    truth = np.array(xs)
    return truth, truth[:, 0] + np.sqrt(R_POS) * rng.standard_normal(truth.shape[0])


def run_buffer(kind: str, dts: Array, z: Array, lag_ns: int, step_ns: int = STEP_NS,
               measured: NDArray[np.bool_] | None = None, mark_every: int = 1,
               restart_at: int | None = None) -> tuple[sm.FixedLagBuffer, Array, Array]:
    """Filter the channel and feed the buffer: returns it (finished) with the filtered means
    (N, 3) and the node times (N,) ns. ``measured[k]`` False: node k is a prediction only;
    ``restart_at``: break the chain there (the filtered state taken as a reset state)."""
    n_nodes = z.shape[0]
    measured = np.ones(n_nodes, dtype=np.bool_) if measured is None else measured
    Phi, Qd = channel(float(dts[0]))
    args = Phi.ravel().copy()
    filt = linear_filter(kind, args, Qd)
    if measured[0]:
        filt.update(z[0:1])
    buf = sm.FixedLagBuffer(0, 3, 3, lag_ns, step_ns, mark_all=mark_every == 1)
    t = np.zeros(n_nodes, dtype=np.int64)
    buf.start(0, filt.x, filt.P)
    if mark_every != 1:
        buf.mark()
    link = link_for(kind, filt, args)
    xf = [filt.x]
    for k in range(1, n_nodes):
        t[k] = t[k - 1] + round(float(dts[k - 1]) * 1e9)
        Phi, Qd = channel(float(dts[k - 1]))
        args[:] = Phi.ravel()
        filt.Q[...] = Qd
        filt.predict()
        if measured[k]:
            filt.update(z[k : k + 1])
        if restart_at is not None and k == restart_at:
            buf.restart(int(t[k]), filt.x, filt.P)
        else:
            buf.advance(int(t[k]), filt.x, filt.P, link)
        if mark_every != 1 and k % mark_every == 0:
            buf.mark()
        xf.append(filt.x)
    buf.finish()
    return buf, np.array(xf), t


def closed_form_rts(dts: Array, z: Array, measured: NDArray[np.bool_]) -> tuple[Array, Array, Array, Array,
                                                                                 list[Array]]:
    """An independent Kalman filter with a transition per interval and the RTS gains:
    ``(x_f, P_f, x_p, P_p, gains)`` with ``gains[k] = P_f[k] Phi_k^T P_p[k+1]^-1``."""
    N = z.shape[0]
    H = np.array([[1.0, 0.0, 0.0]])
    x, P = np.zeros(3), P0.copy()
    x_f, P_f, x_p, P_p = np.empty((N, 3)), np.empty((N, 3, 3)), np.empty((N, 3)), np.empty((N, 3, 3))
    Phis = []
    for k in range(N):
        if k > 0:
            Phi, Qd = channel(float(dts[k - 1]))
            Phis.append(Phi)
            x, P = Phi @ x, Phi @ P @ Phi.T + Qd
        x_p[k], P_p[k] = x, P
        if measured[k]:
            S = H @ P @ H.T + R_POS
            K = P @ H.T / S
            x = x + (K * (z[k] - x[0])).ravel()
            P = P - K @ H @ P
        x_f[k], P_f[k] = x, P
    gains = [P_f[k] @ Phis[k].T @ np.linalg.inv(P_p[k + 1]) for k in range(N - 1)]
    return x_f, P_f, x_p, P_p, gains


def closed_form_smoothed(x_f: Array, x_p: Array, gains: list[Array], e: int, k: int) -> Array:
    """The mean of node ``k`` given the data up to node ``e`` (RTS from ``e`` down to ``k``)."""
    x = x_f[e]
    for j in range(e - 1, k - 1, -1):
        x = x_f[j] + gains[j] @ (x - x_p[j + 1])
    return x


@pytest.fixture
def uniform() -> tuple[Array, Array, Array]:
    rng = np.random.default_rng(11)
    dts = np.full(N_STEPS - 1, STEP_NS * 1e-9)
    truth, z = simulate_channel(rng, dts)
    return dts, truth, z


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_a_lag_covering_the_run_is_the_rts_smoother(kind: str, uniform: tuple[Array, Array, Array]) -> None:
    dts, _, z = uniform
    Phi, Qd = channel(STEP_NS * 1e-9)
    x_f, P_f, x_p, P_p = linear.kalman_filter(Phi, Qd, np.zeros((N_STEPS, 3)), np.zeros(3), P0,
                                              np.tile([[[1.0, 0.0, 0.0]]], (N_STEPS, 1, 1)), np.array([R_POS]),
                                              z[:, None])
    x_s, _ = linear.rts_smoother(Phi, x_f, P_f, x_p, P_p)
    buf, xf, _ = run_buffer(kind, dts, z, lag_ns=N_STEPS * STEP_NS)
    np.testing.assert_allclose(xf, x_f, rtol=LINEAR_TOL, atol=LINEAR_TOL)
    node, t_ns, out, future = buf.take()
    np.testing.assert_array_equal(node, np.arange(N_STEPS))
    np.testing.assert_allclose(out, x_s, rtol=LINEAR_TOL, atol=LINEAR_TOL)
    np.testing.assert_array_equal(future, t_ns[-1] - t_ns)
    # and the smoothing matters here: the smoothed force differs from the filtered one
    assert np.max(np.abs(out[:, 2] - xf[:, 2])) > 100 * LINEAR_TOL


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
@pytest.mark.parametrize("lag_steps", [0, 1, 10, 25])
def test_a_lag_of_k_steps_is_the_rts_smoother_of_the_data_up_to_t_plus_k(
        kind: str, lag_steps: int, uniform: tuple[Array, Array, Array]) -> None:
    dts, _, z = uniform
    Phi, Qd = channel(STEP_NS * 1e-9)
    H = np.tile([[[1.0, 0.0, 0.0]]], (N_STEPS, 1, 1))
    x_f, P_f, x_p, P_p = linear.kalman_filter(Phi, Qd, np.zeros((N_STEPS, 3)), np.zeros(3), P0, H,
                                              np.array([R_POS]), z[:, None])
    _, C = linear.rts_smoother(Phi, x_f, P_f, x_p, P_p)
    idx = np.arange(N_STEPS, dtype=np.int64)
    ref = np.stack([linear.fixed_lag(x_f, x_p, C, lag_steps, idx, c) for c in range(3)], axis=1)
    buf, _, t_ns = run_buffer(kind, dts, z, lag_ns=lag_steps * STEP_NS)
    node, _, out, future = buf.take()
    np.testing.assert_array_equal(node, idx)
    np.testing.assert_allclose(out, ref, rtol=LINEAR_TOL, atol=LINEAR_TOL)
    # every node saw `lag` of data past it, except the last ones, which saw what there was
    np.testing.assert_array_equal(future, np.minimum(lag_steps * STEP_NS, t_ns[-1] - t_ns))
    # independently: the RTS smoother of a run truncated at node k + lag, at node k
    for k in (0, 57, N_STEPS - lag_steps - 1):
        e = k + lag_steps
        tf, tP, tp, tPp = linear.kalman_filter(Phi, Qd, np.zeros((e + 1, 3)), np.zeros(3), P0, H[: e + 1],
                                               np.array([R_POS]), z[: e + 1, None])
        np.testing.assert_allclose(out[k], linear.rts_smoother(Phi, tf, tP, tp, tPp)[0][k], rtol=LINEAR_TOL,
                                   atol=LINEAR_TOL)


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_varying_intervals_missing_updates_and_a_growing_ring(kind: str) -> None:
    """Intervals of 2-15 ms (the asynchronous API's), a third of the nodes without a measurement,
    and a ring sized for 15 ms steps, which must grow: each output is the closed-form RTS
    smoother of the data up to the last node at or before t_k + lag."""
    rng = np.random.default_rng(5)
    dts = rng.uniform(0.002, 0.015, size=N_STEPS - 1).round(6)
    _, z = simulate_channel(rng, dts)
    measured = rng.uniform(size=N_STEPS) > 1 / 3
    lag_ns = 60_000_000
    buf, xf, t = run_buffer(kind, dts, z, lag_ns, step_ns=15_000_000, measured=measured)
    x_f, _, x_p, _, gains = closed_form_rts(dts, z, measured)
    np.testing.assert_allclose(xf, x_f, rtol=LINEAR_TOL, atol=LINEAR_TOL)
    assert buf.cap > 60 // 15 + 1 + sm.RING_SLACK  # it grew
    node, _, out, future = buf.take()
    np.testing.assert_array_equal(node, np.arange(N_STEPS))
    for k in range(N_STEPS):
        e = int(np.flatnonzero(t <= t[k] + lag_ns)[-1])
        np.testing.assert_allclose(out[k], closed_form_smoothed(x_f, x_p, gains, e, k), rtol=LINEAR_TOL,
                                   atol=LINEAR_TOL)
        assert future[k] == t[e] - t[k]


def test_marked_nodes_are_the_same_estimates(uniform: tuple[Array, Array, Array]) -> None:
    dts, _, z = uniform
    every, _, _ = run_buffer("ukf", dts, z, lag_ns=20 * STEP_NS)
    marked, _, _ = run_buffer("ukf", dts, z, lag_ns=20 * STEP_NS, mark_every=7)
    _, _, x_all, _ = every.take()
    n_m, _, x_m, _ = marked.take()
    np.testing.assert_array_equal(n_m, np.arange(0, N_STEPS, 7))
    np.testing.assert_array_equal(x_m, x_all[n_m])


def test_a_restart_breaks_the_chain(uniform: tuple[Array, Array, Array]) -> None:
    """The nodes before a break get the data up to the node before it (nothing smoothed across),
    and the new chain starts at the break's state."""
    dts, _, z = uniform
    lag_ns, m = 30 * STEP_NS, 120
    buf, _, _ = run_buffer("ekf", dts, z, lag_ns, restart_at=m)
    node, _, out, future = buf.take()
    np.testing.assert_array_equal(node, np.arange(N_STEPS))
    assert buf.breaks == 1
    # before: the run truncated at node m - 1, finished there
    before, _, _ = run_buffer("ekf", dts[: m - 1], z[:m], lag_ns)
    _, _, out_before, fut_before = before.take()
    np.testing.assert_array_equal(out[:m], out_before)
    np.testing.assert_array_equal(future[:m], fut_before)
    assert np.all(future[m - 30 : m] < lag_ns)
    # after: nothing of the old chain reaches the new one; the node at the break is its state
    # smoothed by the new chain's data only, so it differs from the unbroken run's
    unbroken, _, _ = run_buffer("ekf", dts, z, lag_ns)
    _, _, out_unbroken, _ = unbroken.take()
    np.testing.assert_array_equal(out[m + 30 :], out_unbroken[m + 30 :])  # the chains agree once lag past
    assert not np.allclose(out[m - 5 : m], out_unbroken[m - 5 : m])


def test_the_buffer_refuses_time_going_back_and_a_negative_lag() -> None:
    with pytest.raises(ValueError, match="lag"):
        sm.FixedLagBuffer(0, 3, 3, -1, STEP_NS)
    buf = sm.FixedLagBuffer(0, 3, 3, 0, STEP_NS)
    buf.start(STEP_NS, np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="not after"):
        buf.advance(STEP_NS, np.zeros(3), np.eye(3), lambda *a: 0)


def test_the_offline_rts_backward_is_the_buffer_over_the_whole_run(uniform: tuple[Array, Array, Array]) -> None:
    dts, _, z = uniform
    lag_ns = N_STEPS * STEP_NS
    buf, xf, _ = run_buffer("ukf", dts, z, lag_ns)
    # every link is still in the ring of a lag that covers the run
    links = [buf.link_at(j) for j in range(N_STEPS)]
    xp = np.array([lk[2] for lk in links])
    GT = np.array([lk[4] for lk in links])
    np.testing.assert_array_equal(sm.rts_backward(xf, xp, GT, 0), buf.take()[2])


# --- the manifold case: attitude and a world-frame rate, the attitude measured ----------------

DT_Q = 0.01  # s
ATT_NOISE_RAD = 0.05
RATE_Q = 0.05  # (rad/s)^2 / s, the rate's random walk
ATT_Q = 1e-6  # rad^2 / s


def f_att(x: Array, u: Array, args: Array, out: Array) -> None:
    """``q' = exp(omega dt) ⊗ q``, ``omega' = omega`` (world-frame rate)."""
    out[0:4] = qt.boxplus(x[0:4], x[4:7] * args[0])
    out[4:7] = x[4:7]


def so3_left_jacobian(p: Array) -> Array:
    a = float(np.linalg.norm(p))
    K = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    if a < 1e-8:
        return np.eye(3) + 0.5 * K
    return np.eye(3) + (1 - np.cos(a)) / a**2 * K + (a - np.sin(a)) / a**3 * K @ K


def F_att(x: Array, u: Array, args: Array, out: Array) -> None:
    """Error-state Jacobian of :func:`f_att` (left perturbation): ``d phi' / d phi = R(omega dt)``,
    ``d phi' / d omega = J_l(omega dt) dt``, ``d omega' / d omega = I``."""
    p = x[4:7] * args[0]
    out[:, :] = 0.0
    out[0:3, 0:3] = qt.to_matrix(qt.from_rotvec(p))
    out[0:3, 3:6] = so3_left_jacobian(p) * args[0]
    out[3:6, 3:6] = np.eye(3)


def h_att(x: Array, args: Array, out: Array) -> None:
    out[0:4] = x[0:4]


def H_att(x: Array, args: Array, out: Array) -> None:
    out[:, :] = 0.0
    out[0:3, 0:3] = np.eye(3)


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_smoothing_on_the_manifold_lowers_the_attitude_error(kind: str) -> None:
    rng = np.random.default_rng(3)
    n_steps = 400
    Q = np.diag([ATT_Q * DT_Q] * 3 + [RATE_Q * DT_Q] * 3)
    R = ATT_NOISE_RAD**2 * np.eye(3)
    x = np.r_[qt.from_rotvec([0.3, -0.2, 2.5]), 0.4, -0.3, 0.5]
    args = np.array([DT_Q])
    truth, ys = [], []
    for _ in range(n_steps):
        truth.append(x)
        ys.append(qt.boxplus(x[0:4], ATT_NOISE_RAD * rng.standard_normal(3)))
        nxt = np.empty(7)
        f_att(x, EMPTY, args, nxt)
        w = np.sqrt(np.diag(Q)) * rng.standard_normal(6)
        x = np.r_[qt.boxplus(nxt[0:4], w[0:3]), nxt[4:7] + w[3:6]]
    x0 = np.r_[ys[0], 0.0, 0.0, 0.0]
    P0q = np.diag([ATT_NOISE_RAD**2] * 3 + [1.0] * 3)
    filt: Any
    if kind == "ukf":
        filt = UKF.from_inplace(InplaceModel(f_att, h_att, args, EMPTY), x0, P0q, Q, R, x_quaternions=1,
                                y_quaternions=1)
        ws, scratch = sm.ukf_link_workspace(7, 6, filt.wm, filt.wc, 0)
        step = python_version(sm.ukf_link_checked)

        def link(r: sm.Ring, s: int) -> int:
            return int(step(r[0][s], r[1][s], EMPTY, ProcessModel(Q, f_att, None, args, 1, filt.c), ws, scratch,
                            r[2][s], r[3][s], r[4][s]))
    else:
        filt = EKF(InplaceModel(f_att, h_att, args, EMPTY, F_att, H_att), x0, P0q, Q, R, x_quaternions=1,
                   y_quaternions=1)
        ews, escratch = sm.ekf_link_workspace(6)
        estep = python_version(sm.ekf_link_checked)

        def link(r: sm.Ring, s: int) -> int:
            return int(estep(r[0][s], r[1][s], EMPTY, ProcessModel(Q, f_att, F_att, args, 1, None), ews, escratch,
                             r[2][s], r[3][s], r[4][s]))
    buf = sm.FixedLagBuffer(1, 7, 6, 10 * STEP_NS, STEP_NS)
    buf.start(0, filt.x, filt.P)
    xf = [filt.x]
    for k in range(1, n_steps):
        filt.step(None, ys[k])
        buf.advance(k * STEP_NS, filt.x, filt.P, link)
        xf.append(filt.x)
    buf.finish()
    out = buf.take()[2]
    xt = np.array(truth)
    skip = 50  # after the filter's initial transient
    err_f = np.linalg.norm(qt.boxminus(np.array(xf)[skip:, 0:4], xt[skip:, 0:4]), axis=1)
    err_s = np.linalg.norm(qt.boxminus(out[skip:, 0:4], xt[skip:, 0:4]), axis=1)
    assert np.all(np.abs(np.linalg.norm(out[:, 0:4], axis=1) - 1.0) < 1e-12)  # unit quaternions
    rms_f, rms_s = np.sqrt(np.mean(err_f**2)), np.sqrt(np.mean(err_s**2))
    # the filter's attitude error, then the smoother's: well below it (a lag of 10 samples of
    # 0.05 rad noise on a rate the filter must estimate)
    assert rms_s < 0.8 * rms_f
    rate_f = np.sqrt(np.mean((np.array(xf)[skip:, 4:] - xt[skip:, 4:]) ** 2))
    rate_s = np.sqrt(np.mean((out[skip:, 4:] - xt[skip:, 4:]) ** 2))
    assert rate_s < rate_f


def test_the_gain_is_a_solve_with_the_predicted_covariance() -> None:
    rng = np.random.default_rng(0)
    n = 18
    A = rng.normal(size=(n, n))
    CT = rng.normal(size=(n, n))
    GT, W = np.empty((n, n)), np.empty((n, n))
    for P in (A @ A.T + n * np.eye(n), 0.5 * (A + A.T)):  # positive definite, then indefinite (the fallback)
        assert sm.gain_into(CT, P, W, GT)
        np.testing.assert_allclose(P @ GT, CT, rtol=0, atol=1e-10)
    assert not sm.gain_into(CT, np.zeros((n, n)), W, GT)
    np.testing.assert_array_equal(GT, 0.0)
