"""The filter steps bound to the transport model, compiled once and cached on disk.

The generic steps of :mod:`qukf.filters.ukf_core` and :mod:`qukf.filters.ekf_core` take the
model functions as arguments, which numba cannot cache across processes (see
:func:`qukf._jit.jit_uncached`): every process would compile them anew, tens of seconds for
four estimators. Here the same few lines of glue call :func:`~qukf.models.transport.f_transport`
and :func:`~qukf.models.transport.h_pose_rate` (and their Jacobians) by name, so numba caches
them like any kernel. The algorithm itself lives in the shared array-only kernels
(:func:`~qukf.filters.ukf_core.ukf_predict_begin`, :func:`~qukf.filters.ukf_core.ukf_predict_end`,
:func:`~qukf.filters.ukf_core.ukf_update_begin`, :func:`~qukf.filters.ukf_core.ukf_update_end`,
:func:`~qukf.filters.ekf_core.ekf_covariance_predict_into`,
:func:`~qukf.filters.ekf_core.ekf_correct_into`); ``tests/test_steps.py`` checks that these
steps equal the generic ones to round-off.

Each step comes in the two calling conventions of the cores: ``*_checked`` (a workspace and
output arrays, behind the filter wrapper's input checks, with its gate counts: what the
wrappers call; ``*_step_checked`` is predict and update in one call) and the functional form
(allocates and returns; the signature of the generic step without the function arguments).
They are registered with :func:`qukf.filters.base.register_bound_steps`, so a filter given
the functional pair as ``bound_steps`` runs the ``*_checked`` triple.
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit
from qukf.filters.base import register_bound_steps
from qukf.filters.checks import (
    MEASUREMENT_NONE_PRESENT,
    MEASUREMENT_OK,
    NOT_FINITE,
    all_finite,
    int_views,
    settle_functional_predict,
    settle_functional_update,
)
from qukf.filters.ekf_core import Workspace as EKFWorkspace
from qukf.filters.ekf_core import (
    ekf_covariance_predict_into,
    ekf_filter_views,
    ekf_filter_workspace,
    ekf_model_views,
    ekf_update_begin,
    ekf_update_end,
    ekf_workspace,
)
from qukf.filters.ukf_core import Workspace as UKFWorkspace
from qukf.filters.ukf_core import (
    ukf_draw_sigma_points,
    ukf_filter_views,
    ukf_filter_workspace,
    ukf_measurement_check,
    ukf_predict_begin,
    ukf_predict_end,
    ukf_sigma_views,
    ukf_update_begin,
    ukf_update_end,
)
from qukf.models.transport import F_transport, H_pose_rate, f_transport, h_pose_rate


@jit
def qukf_predict_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, Q: np.ndarray, args: np.ndarray, nq: int,
                         c: float, ws: UKFWorkspace, x_out: np.ndarray, P_out: np.ndarray) -> int:
    """:func:`qukf.filters.ukf_core.ukf_predict_checked` with ``f = f_transport``."""
    status = ukf_predict_begin(x, P, u, nq, c, ws)
    if status >= 0:
        X, Xp, _ = ukf_sigma_views(ws, x.shape[0], P.shape[0], 0)
        for i in range(X.shape[0]):
            f_transport(X[i], u, args, Xp[i])
        ukf_predict_end(Q, nq, ws, x_out, P_out)
    return status


@jit
def qukf_update_checked(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray, args: np.ndarray, nq: int,
                        nqy: int, c: float, present: np.ndarray, tol: float, ws: UKFWorkspace, iws: np.ndarray,
                        x_out: np.ndarray, P_out: np.ndarray) -> int:
    """:func:`qukf.filters.ukf_core.ukf_update_checked` with ``h = h_pose_rate``."""
    status = ukf_update_begin(x, P, y, nq, nqy, c, present, tol, ws, iws)
    if status >= 0:
        X, _, Y = ukf_sigma_views(ws, x.shape[0], P.shape[0], y.shape[0])
        for i in range(X.shape[0]):
            h_pose_rate(X[i], args, Y[i])
        ukf_update_end(x, R, nq, nqy, present, ws, iws, x_out, P_out)
    return status


@jit
def ekf_predict_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, Q: np.ndarray, args: np.ndarray, nq: int,
                        ws: EKFWorkspace, x_out: np.ndarray, P_out: np.ndarray) -> int:
    """:func:`qukf.filters.ekf_core.ekf_predict_checked` with ``f = f_transport``, ``F_jac = F_transport``."""
    if not all_finite(u):
        return NOT_FINITE
    F = ekf_model_views(ws, P.shape[0], 0, 0)[0]
    f_transport(x, u, args, x_out)
    F_transport(x, u, args, F)
    return ekf_covariance_predict_into(P, F, Q, ws, P_out)


@jit
def ekf_update_checked(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray, args: np.ndarray, nq: int,
                       nqy: int, present: np.ndarray, tol: float, ws: EKFWorkspace, iws: np.ndarray,
                       x_out: np.ndarray, P_out: np.ndarray) -> int:
    """:func:`qukf.filters.ekf_core.ekf_update_checked` with ``h = h_pose_rate``, ``H_jac = H_pose_rate``."""
    n = P.shape[0]
    status = ekf_update_begin(y, present, nqy, tol, ws, iws, n)
    if status != MEASUREMENT_OK:
        return status
    _, yh, H = ekf_model_views(ws, n, y.shape[0], R.shape[0])
    h_pose_rate(x, args, yh)
    H_pose_rate(x, args, H)
    return ekf_update_end(x, P, R, nq, nqy, present, ws, iws, x_out, P_out)


@jit
def qukf_step_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, Q: np.ndarray, R: np.ndarray,
                      f_args: np.ndarray, h_args: np.ndarray, nq: int, nqy: int, c: float, present: np.ndarray,
                      tol: float, ws: UKFWorkspace, iws: np.ndarray, x_mid: np.ndarray, P_mid: np.ndarray,
                      x_out: np.ndarray, P_out: np.ndarray) -> tuple[int, int]:
    """:func:`qukf.filters.ukf_core.ukf_step_checked` with ``f = f_transport``, ``h = h_pose_rate``."""
    if not all_finite(u):
        return NOT_FINITE, 0
    nx, n, ny = x.shape[0], P.shape[0], y.shape[0]
    sy = ukf_measurement_check(y, present, nqy, tol, ws, iws, n)
    if sy != MEASUREMENT_OK and sy != MEASUREMENT_NONE_PRESENT:
        return 0, sy
    sp = ukf_predict_begin(x, P, u, nq, c, ws)
    X, Xp, Y = ukf_sigma_views(ws, nx, n, ny)
    for i in range(X.shape[0]):
        f_transport(X[i], u, f_args, Xp[i])
    if sy == MEASUREMENT_NONE_PRESENT:
        ukf_predict_end(Q, nq, ws, x_out, P_out)
        return sp, sy
    ukf_predict_end(Q, nq, ws, x_mid, P_mid)
    su = ukf_draw_sigma_points(x_mid, P_mid, nq, c, ws)
    for i in range(X.shape[0]):
        h_pose_rate(X[i], h_args, Y[i])
    ukf_update_end(x_mid, R, nq, nqy, present, ws, iws, x_out, P_out)
    return sp, su


@jit
def ekf_step_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, Q: np.ndarray, R: np.ndarray,
                     f_args: np.ndarray, h_args: np.ndarray, nq: int, nqy: int, present: np.ndarray, tol: float,
                     ws: EKFWorkspace, iws: np.ndarray, x_mid: np.ndarray, P_mid: np.ndarray, x_out: np.ndarray,
                     P_out: np.ndarray) -> tuple[int, int]:
    """:func:`qukf.filters.ekf_core.ekf_step_checked` with the transport model and its Jacobians."""
    if not all_finite(u):
        return NOT_FINITE, 0
    n, ny, my = P.shape[0], y.shape[0], R.shape[0]
    sy = ekf_update_begin(y, present, nqy, tol, ws, iws, n)
    if sy != MEASUREMENT_OK and sy != MEASUREMENT_NONE_PRESENT:
        return 0, sy
    F, yh, H = ekf_model_views(ws, n, ny, my)
    if sy == MEASUREMENT_NONE_PRESENT:
        f_transport(x, u, f_args, x_out)
        F_transport(x, u, f_args, F)
        return ekf_covariance_predict_into(P, F, Q, ws, P_out), sy
    f_transport(x, u, f_args, x_mid)
    F_transport(x, u, f_args, F)
    sp = ekf_covariance_predict_into(P, F, Q, ws, P_mid)
    h_pose_rate(x_mid, h_args, yh)
    H_pose_rate(x_mid, h_args, H)
    return sp, ekf_update_end(x_mid, P_mid, R, nq, nqy, present, ws, iws, x_out, P_out)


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


register_bound_steps((qukf_predict, qukf_update), (qukf_predict_checked, qukf_update_checked, qukf_step_checked))
register_bound_steps((ekf_predict, ekf_update), (ekf_predict_checked, ekf_update_checked, ekf_step_checked))
