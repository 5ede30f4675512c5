"""The filter steps bound to the transport model, compiled once and cached on disk.

The generic steps of :mod:`qukf.filters.ukf_core` and :mod:`qukf.filters.ekf_core` take the
model functions as arguments, which numba cannot cache across processes (see
:func:`qukf._jit.jit_uncached`): every process would compile them anew, tens of seconds for
four estimators. Here the same few lines of glue call :func:`~qukf.models.transport.f_transport`
and :func:`~qukf.models.transport.h_pose_rate` (and their Jacobians) by name, so numba caches
them like any kernel. The algorithm itself lives in the shared array-only kernels
(:func:`~qukf.filters.ukf_core.sigma_points_into`,
:func:`~qukf.filters.ukf_core.predicted_moments_into`,
:func:`~qukf.filters.ukf_core.unscented_correct_into`,
:func:`~qukf.filters.ekf_core.ekf_covariance_predict_into`,
:func:`~qukf.filters.ekf_core.ekf_correct_into`); ``tests/test_steps.py`` checks that these
steps equal the generic ones to round-off.

Each step comes in the two calling conventions of the cores: ``*_checked`` (a workspace and
output arrays, behind the filter wrapper's input checks, with its gate counts: what the
wrappers call) and the functional form (allocates and returns; the signature of the generic
step without the function arguments). The pairs are registered with
:func:`qukf.filters.base.register_bound_steps`, so a filter given the functional pair as
``bound_steps`` runs the ``*_checked`` one.
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit
from qukf.filters.base import register_bound_steps
from qukf.filters.checks import (
    MEASUREMENT_OK,
    NOT_FINITE,
    all_finite,
    int_views,
    prepare_measurement,
    settle_functional_predict,
    settle_functional_update,
)
from qukf.filters.ekf_core import Workspace as EKFWorkspace
from qukf.filters.ekf_core import (
    ekf_correct_into,
    ekf_covariance_predict_into,
    ekf_filter_views,
    ekf_filter_workspace,
    ekf_views,
    ekf_workspace,
)
from qukf.filters.gating import tally_gates
from qukf.filters.manifold import state_boxminus
from qukf.filters.ukf_core import Workspace as UKFWorkspace
from qukf.filters.ukf_core import (
    predicted_moments_into,
    sigma_points_into,
    ukf_filter_views,
    ukf_filter_workspace,
    ukf_views,
    unscented_correct_into,
)
from qukf.models.transport import F_transport, H_pose_rate, f_transport, h_pose_rate


@jit
def qukf_predict_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, Q: np.ndarray, args: np.ndarray, nq: int,
                         c: float, ws: UKFWorkspace, x_out: np.ndarray, P_out: np.ndarray) -> int:
    """:func:`qukf.filters.ukf_core.ukf_predict_checked` with ``f = f_transport``."""
    if not all_finite(u):
        return NOT_FINITE
    nx, n = x.shape[0], P.shape[0]
    L, Pu, _, X, Xp, D, Dw, d, _, _, _, _, _, _, _, _, _, _, _ = ukf_views(ws, nx, n, 0, 0)
    wm, wc, _, _, _, _, _ = ukf_filter_views(ws, n, 0, 0, 0)
    repairs = sigma_points_into(x, P, nq, c, L, Pu, d, X)
    for i in range(X.shape[0]):
        f_transport(X[i], u, args, Xp[i])
    predicted_moments_into(Xp, Q, nq, wm, wc, D, Dw, x_out, P_out)
    return repairs


@jit
def qukf_update_checked(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray, args: np.ndarray, nq: int,
                        nqy: int, c: float, present: np.ndarray, tol: float, ws: UKFWorkspace, iws: np.ndarray,
                        x_out: np.ndarray, P_out: np.ndarray) -> int:
    """:func:`qukf.filters.ukf_core.ukf_update_checked` with ``h = h_pose_rate``."""
    nx, n, ny = x.shape[0], P.shape[0], y.shape[0]
    my, G = ny - nqy, present.shape[0]
    wm, wc, gates, y_work, nu, nis, S = ukf_filter_views(ws, n, ny, my, G)
    groups, y_group, acc, rejected, consecutive = int_views(iws, my, ny, G)
    status = prepare_measurement(y, present, y_group, nqy, tol, y_work)
    if status != MEASUREMENT_OK:
        return status
    L, Pu, _, X, _, _, _, d, Y, _, _, _, _, _, _, _, _, _, _ = ukf_views(ws, nx, n, ny, my)
    repairs = sigma_points_into(x, P, nq, c, L, Pu, d, X)
    for i in range(X.shape[0]):
        h_pose_rate(X[i], args, Y[i])
    unscented_correct_into(x, Pu, X, Y, y_work, R, nq, nqy, wm, wc, groups, present, gates, ws,
                           x_out, P_out, nu, S, nis, acc)
    tally_gates(present, acc, rejected, consecutive)
    return repairs


@jit
def ekf_predict_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, Q: np.ndarray, args: np.ndarray, nq: int,
                        ws: EKFWorkspace, x_out: np.ndarray, P_out: np.ndarray) -> int:
    """:func:`qukf.filters.ekf_core.ekf_predict_checked` with ``f = f_transport``, ``F_jac = F_transport``."""
    if not all_finite(u):
        return NOT_FINITE
    F = ekf_views(ws, P.shape[0], 0, 0)[0]
    f_transport(x, u, args, x_out)
    F_transport(x, u, args, F)
    return ekf_covariance_predict_into(P, F, Q, ws, P_out)


@jit
def ekf_update_checked(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray, args: np.ndarray, nq: int,
                       nqy: int, present: np.ndarray, tol: float, ws: EKFWorkspace, iws: np.ndarray,
                       x_out: np.ndarray, P_out: np.ndarray) -> int:
    """:func:`qukf.filters.ekf_core.ekf_update_checked` with ``h = h_pose_rate``, ``H_jac = H_pose_rate``."""
    n, ny = P.shape[0], y.shape[0]
    my, G = ny - nqy, present.shape[0]
    gates, y_work, nu, nis, S = ekf_filter_views(ws, n, ny, my, G)
    groups, y_group, acc, rejected, consecutive = int_views(iws, my, ny, G)
    status = prepare_measurement(y, present, y_group, nqy, tol, y_work)
    if status != MEASUREMENT_OK:
        return status
    views = ekf_views(ws, n, ny, my)
    yh, H = views[16], views[4]
    h_pose_rate(x, args, yh)
    H_pose_rate(x, args, H)
    state_boxminus(y_work, yh, nqy, nu)
    repairs = ekf_correct_into(x, P, nu, H, R, nq, groups, present, gates, ws, x_out, P_out, S, nis, acc)
    tally_gates(present, acc, rejected, consecutive)
    return repairs


@jit
def qukf_predict(x: np.ndarray, P: np.ndarray, u: np.ndarray, Q: np.ndarray, args: np.ndarray, nq: int,
                 wm: np.ndarray, wc: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`qukf.filters.ukf_core.ukf_predict` with ``f = f_transport``."""
    nx, n = x.shape[0], P.shape[0]
    x_out, P_out = np.empty(nx), np.empty((n, n))
    ws, _ = ukf_filter_workspace(nx, n, 0, 0, wm, wc, np.zeros(0, dtype=np.int64), np.zeros(0), 0)
    status = qukf_predict_checked(x, P, u, Q, args, nq, c, ws, x_out, P_out)
    return x_out, P_out, settle_functional_predict(status)


@jit
def qukf_update(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray, args: np.ndarray, nq: int, nqy: int,
                wm: np.ndarray, wc: np.ndarray, c: float, groups: np.ndarray, present: np.ndarray,
                gates: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                            np.ndarray, int]:
    """:func:`qukf.filters.ukf_core.ukf_update_gated` with ``h = h_pose_rate``."""
    nx, n, ny = x.shape[0], P.shape[0], y.shape[0]
    my, G = ny - nqy, present.shape[0]
    x_out, P_out = np.empty(nx), np.empty((n, n))
    ws, iws = ukf_filter_workspace(nx, n, ny, my, wm, wc, groups, gates, nqy)
    status = qukf_update_checked(x, P, y, R, args, nq, nqy, c, present, np.inf, ws, iws, x_out, P_out)
    _, _, _, _, nu, nis, S = ukf_filter_views(ws, n, ny, my, G)
    nu, S, nis, acc = nu.copy(), S.copy(), nis.copy(), int_views(iws, my, ny, G)[2] == 1
    return x_out, P_out, nu, S, nis, acc, settle_functional_update(status, x, P, x_out, P_out, nu, S, nis, acc)


@jit
def ekf_predict(x: np.ndarray, P: np.ndarray, u: np.ndarray, Q: np.ndarray, args: np.ndarray,
                nq: int) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`qukf.filters.ekf_core.ekf_predict` with ``f = f_transport``, ``F_jac = F_transport``."""
    n = P.shape[0]
    x_out, P_out = np.empty(x.shape[0]), np.empty((n, n))
    status = ekf_predict_checked(x, P, u, Q, args, nq, ekf_workspace(n, 0, 0, 0), x_out, P_out)
    return x_out, P_out, settle_functional_predict(status)


@jit
def ekf_update(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray, args: np.ndarray, nq: int, nqy: int,
               groups: np.ndarray, present: np.ndarray, gates: np.ndarray) -> tuple[
                   np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """:func:`qukf.filters.ekf_core.ekf_update_gated` with ``h = h_pose_rate``, ``H_jac = H_pose_rate``."""
    n, ny = P.shape[0], y.shape[0]
    my, G = ny - nqy, present.shape[0]
    x_out, P_out = np.empty(x.shape[0]), np.empty((n, n))
    ws, iws = ekf_filter_workspace(n, ny, my, groups, gates, nqy)
    status = ekf_update_checked(x, P, y, R, args, nq, nqy, present, np.inf, ws, iws, x_out, P_out)
    _, _, nu, nis, S = ekf_filter_views(ws, n, ny, my, G)
    nu, S, nis, acc = nu.copy(), S.copy(), nis.copy(), int_views(iws, my, ny, G)[2] == 1
    return x_out, P_out, nu, S, nis, acc, settle_functional_update(status, x, P, x_out, P_out, nu, S, nis, acc)


register_bound_steps((qukf_predict, qukf_update), (qukf_predict_checked, qukf_update_checked))
register_bound_steps((ekf_predict, ekf_update), (ekf_predict_checked, ekf_update_checked))
