"""The filter steps bound to the transport model, compiled once and cached on disk.

The generic steps of :mod:`qukf.filters.ukf_core` and :mod:`qukf.filters.ekf_core` take the
model functions as arguments, which numba cannot cache across processes (see
:func:`qukf._jit.jit_uncached`): every process would compile them anew, tens of seconds for
four estimators. Here the same few lines of glue call :func:`~qukf.models.transport.f_transport`
and :func:`~qukf.models.transport.h_pose_rate` (and their Jacobians) by name, so numba caches
them like any kernel. The algorithm itself lives in the shared array-only kernels
(:func:`~qukf.filters.ukf_core.sigma_points`, :func:`~qukf.filters.ukf_core.predicted_moments`,
:func:`~qukf.filters.ukf_core.unscented_correct`, :func:`~qukf.filters.ekf_core.ekf_correct`);
``tests/test_steps.py`` checks that these steps equal the generic ones to round-off.

The signatures are those of the generic steps without the function arguments.
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit
from qukf.filters.ekf_core import ekf_correct, ekf_covariance_predict
from qukf.filters.manifold import state_boxminus
from qukf.filters.ukf_core import predicted_moments, sigma_points, unscented_correct
from qukf.models.transport import F_transport, H_pose_rate, f_transport, h_pose_rate


@jit
def qukf_predict(x: np.ndarray, P: np.ndarray, u: np.ndarray, Q: np.ndarray, args: np.ndarray, nq: int,
                 wm: np.ndarray, wc: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`qukf.filters.ukf_core.ukf_predict` with ``f = f_transport``."""
    m = 2 * P.shape[0] + 1
    X = np.empty((m, x.shape[0]))
    _, repairs = sigma_points(x, P, nq, c, X)
    Xp = np.empty_like(X)
    for i in range(m):
        f_transport(X[i], u, args, Xp[i])
    xm, Pp = predicted_moments(Xp, Q, nq, wm, wc)
    return xm, Pp, repairs


@jit
def qukf_update(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray, args: np.ndarray, nq: int, nqy: int,
                wm: np.ndarray, wc: np.ndarray, c: float, groups: np.ndarray, present: np.ndarray,
                gates: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                            np.ndarray, int]:
    """:func:`qukf.filters.ukf_core.ukf_update_gated` with ``h = h_pose_rate``."""
    m = 2 * P.shape[0] + 1
    X = np.empty((m, x.shape[0]))
    P_used, repairs = sigma_points(x, P, nq, c, X)
    Y = np.empty((m, y.shape[0]))
    for i in range(m):
        h_pose_rate(X[i], args, Y[i])
    xp, Pp, nu, S, nis, acc = unscented_correct(x, P_used, X, Y, y, R, nq, nqy, wm, wc, groups, present, gates)
    return xp, Pp, nu, S, nis, acc, repairs


@jit
def ekf_predict(x: np.ndarray, P: np.ndarray, u: np.ndarray, Q: np.ndarray, args: np.ndarray,
                nq: int) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`qukf.filters.ekf_core.ekf_predict` with ``f = f_transport``, ``F_jac = F_transport``."""
    n = P.shape[0]
    xp = np.empty(x.shape[0])
    f_transport(x, u, args, xp)
    F = np.empty((n, n))
    F_transport(x, u, args, F)
    Pp, repairs = ekf_covariance_predict(P, F, Q)
    return xp, Pp, repairs


@jit
def ekf_update(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray, args: np.ndarray, nq: int, nqy: int,
               groups: np.ndarray, present: np.ndarray, gates: np.ndarray) -> tuple[
                   np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """:func:`qukf.filters.ekf_core.ekf_update_gated` with ``h = h_pose_rate``, ``H_jac = H_pose_rate``."""
    ny = y.shape[0]
    my = ny - nqy
    yh = np.empty(ny)
    h_pose_rate(x, args, yh)
    H = np.empty((my, P.shape[0]))
    H_pose_rate(x, args, H)
    nu = np.empty(my)
    state_boxminus(y, yh, nqy, nu)
    x_post, P_post, S, nis, accepted, repairs = ekf_correct(x, P, nu, H, R, nq, groups, present, gates)
    return x_post, P_post, nu, S, nis, accepted, repairs
