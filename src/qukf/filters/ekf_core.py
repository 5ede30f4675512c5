"""The error-state (multiplicative) extended Kalman filter, as pure step functions.

``ekf_predict(x, P, ...) -> (x, P, repairs)`` and
``ekf_update_gated(x, P, ...) -> (x, P, innovation, S, nis, accepted, repairs)``
are the EKF baseline of SPEC §8 for any state made of ``nq`` unit-quaternion blocks followed
by Euclidean numbers (see :mod:`qukf.filters.manifold`). The mean lives on the manifold; the
covariance lives in the ``n``-dimensional error state (3 per quaternion block), where the
true state is ``x = x_hat ⊕ dx`` with the left perturbation ``q = exp(phi) ⊗ q_hat``.

The model enters as four functions, the two of the UKF core and their error-state Jacobians:

* ``f(x, u, args, out)``: the state after one step, into ``out`` (nx,);
* ``F_jac(x, u, args, out)``: ``d (f(x ⊕ dx) ⊖ f(x)) / d dx`` at ``dx = 0``, into ``out`` (n, n);
* ``h(x, args, out)``: the predicted measurement, into ``out`` (ny,);
* ``H_jac(x, args, out)``: ``d (h(x ⊕ dx) ⊖ h(x)) / d dx`` at ``dx = 0``, into ``out`` (my, n).

The steps are

* predict: ``x <- f(x, u)``, ``P <- F P F^T + Q``, with ``F`` taken at the prior mean;
* update: ``nu = y ⊖ h(x)``, ``S = H P H^T + R``, ``K = P H^T S^-1``, ``x <- x ⊕ K nu`` and the
  Joseph form ``P <- (I - K H) P (I - K H)^T + K R K^T``, symmetrised.

After the injection ``x ⊕ K nu`` the error state is re-centred on the new mean without the
reset Jacobian ``I - [K nu]x / 2`` of the rotation block, as usual for a multiplicative EKF
and as the UKF core does too (it changes ``P`` by a relative ``|K nu| / 2``, a few mrad here).

Compiled by numba when the four model functions are numba functions; with plain Python ones
the same source runs through :func:`qukf._jit.python_version`.

Structure (as in :mod:`qukf.filters.ukf_core`): the linear algebra lives in array-only kernels
cached on disk (:func:`ekf_covariance_predict_into`, :func:`ekf_correct_into`) that write into
a flat workspace (:func:`ekf_workspace`, :func:`ekf_views`) and output arrays; the two steps
that call the model functions (:func:`ekf_predict_into`, :func:`ekf_update_into`) are thin and
compiled per process without a disk cache (:func:`qukf._jit.jit_uncached`: numba records
function arguments by identity, so such an entry is never hit by a later process). The
functional forms (:func:`ekf_predict`, :func:`ekf_update_gated`, :func:`ekf_correct`,
:func:`ekf_covariance_predict`) allocate and call them.

The products skip the zero entries of the Jacobians (:func:`qukf.filters.linalg.sandwich_into`):
``F`` is mostly identity and zero blocks and ``H`` a selection, so ``F P F^T`` costs a fraction
of a dense product, exactly.
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit, jit_uncached
from qukf.filters.covariance import factor_or_repair
from qukf.filters.gating import (
    count_used,
    gate_groups_into,
    gather_used,
    gather_used_rows,
    gather_used_vector,
)
from qukf.filters.linalg import (
    lu_solve_into,
    sandwich_into,
    sparse_matmul_into,
    symmetrize_inplace,
    take_view,
    transpose_into,
)
from qukf.filters.manifold import state_boxminus, state_boxplus


@jit
def ekf_workspace(n: int, ny: int, my: int) -> np.ndarray:
    """The flat float64 scratch of one EKF, (size,): see :func:`ekf_views` for its layout."""
    return np.zeros(5 * n * n + 6 * my * n + 3 * my * my + 2 * my + ny)


@jit
def ekf_views(ws: np.ndarray, n: int, ny: int, my: int) -> tuple[
        np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
        np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
        np.ndarray]:
    """The named scratch arrays inside a workspace of :func:`ekf_workspace` (views, no copies).

    Returns ``(F, T1, T2, L, A, yh, H, HP, Pxy, Ag, Su, Ru, KT, K, Hu, gb, nuu)``: ``F`` (n, n)
    the Jacobian of ``f``, ``T1, T2`` (n, n) product scratch, ``L`` (n, n) a Cholesky factor,
    ``A`` (n, n) ``I - K H``; ``yh`` (ny,) predicted measurement, ``H``, ``HP`` (my, n) the
    Jacobian of ``h`` and ``H P``, ``Pxy`` (n, my) ``P H^T``, ``Ag, Su, Ru`` (my, my) gate block,
    used ``S`` and ``R``, ``KT`` (my, n) the gain transposed, ``K`` (n, my), ``Hu`` (my, n) used
    rows of ``H``, ``gb`` (my, 1) gate right-hand side, ``nuu`` (my,) used innovation.
    """
    o = 0
    F, o = take_view(ws, o, n, n)
    T1, o = take_view(ws, o, n, n)
    T2, o = take_view(ws, o, n, n)
    L, o = take_view(ws, o, n, n)
    A, o = take_view(ws, o, n, n)
    H, o = take_view(ws, o, my, n)
    HP, o = take_view(ws, o, my, n)
    Pxy, o = take_view(ws, o, n, my)
    Ag, o = take_view(ws, o, my, my)
    Su, o = take_view(ws, o, my, my)
    Ru, o = take_view(ws, o, my, my)
    KT, o = take_view(ws, o, my, n)
    K, o = take_view(ws, o, n, my)
    Hu, o = take_view(ws, o, my, n)
    gb, o = take_view(ws, o, my, 1)
    nuu = ws[o : o + my]
    o += my
    yh = ws[o : o + ny]  # last, so that ny = 0 leaves every other view where it is
    o += ny
    if o > ws.shape[0]:
        raise ValueError("workspace too small: make it with ekf_workspace(n, ny, my)")
    return F, T1, T2, L, A, yh, H, HP, Pxy, Ag, Su, Ru, KT, K, Hu, gb, nuu


@jit
def ekf_covariance_predict_into(P: np.ndarray, F: np.ndarray, Q: np.ndarray, ws: np.ndarray,
                                P_out: np.ndarray) -> int:
    """``P_out = F P F^T + Q`` (n, n), symmetrised and repaired if it is not positive definite;
    returns the number of repairs. ``ws`` a workspace of :func:`ekf_workspace` (its ``F`` view
    may be the ``F`` given)."""
    n = P.shape[0]
    _, T1, T2, L, _, _, _, _, _, _, _, _, _, _, _, _, _ = ekf_views(ws, n, 0, 0)
    sandwich_into(F, P, T1, T2, P_out)
    for i in range(n):
        for j in range(n):
            P_out[i, j] += Q[i, j]
    symmetrize_inplace(P_out)
    return factor_or_repair(P_out, L)


@jit
def ekf_correct_into(
    x: np.ndarray,
    P: np.ndarray,
    nu: np.ndarray,
    H: np.ndarray,
    R: np.ndarray,
    nq: int,
    groups: np.ndarray,
    present: np.ndarray,
    gates: np.ndarray,
    ws: np.ndarray,
    x_out: np.ndarray,
    P_out: np.ndarray,
    S_out: np.ndarray,
    nis_out: np.ndarray,
    acc_out: np.ndarray,
) -> int:
    """The Kalman correction for an innovation ``nu`` (m,); returns the number of repairs.

    ``H`` (m, n) the error-state measurement Jacobian, ``R`` (m, m), ``ws`` a workspace of
    :func:`ekf_workspace`. ``S = H P H^T + R``, ``K = P H^T S^-1``, ``x <- x ⊕ K nu``, Joseph
    form ``P_post = (I - K H) P (I - K H)^T + K R K^T``, on the residual dimensions whose
    group is present and passes its gate (:func:`qukf.filters.gating.gate_groups_into`).
    Writes ``x_out``, ``P_out``, ``S_out`` (that of the full measurement), ``nis_out`` and
    ``acc_out``. Should the used ``S`` be exactly singular, nothing is applied and every
    group counts as rejected.
    """
    n, m = P.shape[0], nu.shape[0]
    _, T1, T2, L, A, _, _, HP, Pxy, Ag, Su, Ru, KT, K, Hu, gb, nuu = ekf_views(ws, n, 0, m)
    sparse_matmul_into(H, P, HP)
    transpose_into(HP, Pxy)  # P H^T, P being symmetric
    sparse_matmul_into(H, Pxy, S_out)
    for i in range(m):
        for j in range(m):
            S_out[i, j] += R[i, j]
    symmetrize_inplace(S_out)
    gate_groups_into(nu, S_out, groups, present, gates, Ag, gb, nis_out, acc_out)
    k = count_used(groups, acc_out)
    if k > 0:
        Sk, Kt = Su[:k, :k], KT[:k]
        gather_used(S_out, groups, acc_out, Sk)
        gather_used_rows(HP, groups, acc_out, Kt)  # (P H^T)^T = H P
        # K^T = S_u^-1 (P H_u^T)^T, a solve with S rather than an explicit inverse.
        if not lu_solve_into(Sk, Kt):
            for g in range(acc_out.shape[0]):
                acc_out[g] = False
            k = 0
    if k == 0:
        x_out[:] = x
        P_out[:, :] = P
        return 0
    Kt, Kk, Hk, Rk = KT[:k], K[:, :k], Hu[:k], Ru[:k, :k]
    transpose_into(Kt, Kk)
    gather_used_rows(H, groups, acc_out, Hk)
    gather_used(R, groups, acc_out, Rk)
    gather_used_vector(nu, groups, acc_out, nuu)
    dx = T1[0]  # scratch row (n,): T1 is free until the Joseph products below
    for i in range(n):
        s = 0.0
        for l in range(k):
            s += Kk[i, l] * nuu[l]
        dx[i] = s
    state_boxplus(x, dx, nq, x_out)
    # A = I - K H_u, row by row: A[i, :] = e_i - sum_l K[i, l] H_u[l, :].
    for i in range(n):
        for j in range(n):
            A[i, j] = 1.0 if i == j else 0.0
        for l in range(k):
            a = Kk[i, l]
            if a != 0.0:
                for j in range(n):
                    A[i, j] -= a * Hk[l, j]
    sandwich_into(A, P, T1, T2, P_out)  # (I - K H) P (I - K H)^T
    # K R K^T into T1, with Pxy and HP (no longer needed) as the product scratch.
    sandwich_into(Kk, Rk, Pxy[:, :k], HP[:k], T1)
    for i in range(n):
        for j in range(n):
            P_out[i, j] += T1[i, j]
    symmetrize_inplace(P_out)
    return factor_or_repair(P_out, L)
@jit_uncached
def ekf_predict_into(
    x: np.ndarray,
    P: np.ndarray,
    u: np.ndarray,
    Q: np.ndarray,
    f,  # a numba or Python function f(x, u, args, out)
    F_jac,  # its error-state Jacobian F_jac(x, u, args, out)
    args: np.ndarray,
    nq: int,
    ws: np.ndarray,
    x_out: np.ndarray,
    P_out: np.ndarray,
) -> int:
    """Time update: ``x_out = f(x, u)``, ``P_out = F P F^T + Q``; returns the number of repairs.

    ``x`` (nx,) with ``nq`` leading quaternion blocks, ``P`` (n, n) error-state covariance,
    ``u`` the input passed to ``f`` and ``F_jac``, ``Q`` (n, n) process noise for this step,
    ``args`` the model parameters, ``ws`` a workspace of :func:`ekf_workspace`. ``nq`` is
    unused by the arithmetic (the model's ``f`` handles the manifold) and kept for a
    signature parallel to the UKF core's.
    """
    F = ekf_views(ws, P.shape[0], 0, 0)[0]
    f(x, u, args, x_out)
    F_jac(x, u, args, F)
    return ekf_covariance_predict_into(P, F, Q, ws, P_out)


@jit_uncached
def ekf_update_into(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    R: np.ndarray,
    h,  # a numba or Python function h(x, args, out)
    H_jac,  # its error-state Jacobian H_jac(x, args, out)
    args: np.ndarray,
    nq: int,
    nqy: int,
    groups: np.ndarray,
    present: np.ndarray,
    gates: np.ndarray,
    ws: np.ndarray,
    x_out: np.ndarray,
    P_out: np.ndarray,
    nu_out: np.ndarray,
    S_out: np.ndarray,
    nis_out: np.ndarray,
    acc_out: np.ndarray,
) -> int:
    """Measurement update with groups, gates and missing groups; returns the number of repairs.

    ``y`` (ny,) begins with ``nqy`` quaternion blocks; ``R`` (my, my), ``my = ny - nqy``.
    Writes the posterior, the innovation ``nu_out = y ⊖ h(x)`` (my,), ``S_out = H P H^T + R``
    (my, my) of the full measurement, ``nis_out`` and ``acc_out`` (G,).
    """
    ny = y.shape[0]
    views = ekf_views(ws, P.shape[0], ny, ny - nqy)
    yh, H = views[5], views[6]
    h(x, args, yh)
    H_jac(x, args, H)
    state_boxminus(y, yh, nqy, nu_out)
    return ekf_correct_into(x, P, nu_out, H, R, nq, groups, present, gates, ws, x_out, P_out, S_out, nis_out,
                            acc_out)


@jit
def ekf_covariance_predict(P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, int]:
    """``(F P F^T + Q, repairs)``: the functional form of :func:`ekf_covariance_predict_into`."""
    n = P.shape[0]
    P_out = np.empty((n, n))
    repairs = ekf_covariance_predict_into(P, F, Q, ekf_workspace(n, 0, 0), P_out)
    return P_out, repairs


@jit
def ekf_correct(
    x: np.ndarray,
    P: np.ndarray,
    nu: np.ndarray,
    H: np.ndarray,
    R: np.ndarray,
    nq: int,
    groups: np.ndarray,
    present: np.ndarray,
    gates: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """``(x_post, P_post, S, nis, accepted, repairs)``: the functional form of :func:`ekf_correct_into`."""
    n, m, G = P.shape[0], nu.shape[0], present.shape[0]
    x_out, P_out, S, nis = np.empty(x.shape[0]), np.empty((n, n)), np.empty((m, m)), np.empty(G)
    acc = np.zeros(G, dtype=np.bool_)
    repairs = ekf_correct_into(x, P, nu, H, R, nq, groups, present, gates, ekf_workspace(n, 0, m), x_out, P_out,
                               S, nis, acc)
    return x_out, P_out, S, nis, acc, repairs


@jit_uncached
def ekf_predict(
    x: np.ndarray,
    P: np.ndarray,
    u: np.ndarray,
    Q: np.ndarray,
    f,  # a numba or Python function f(x, u, args, out)
    F_jac,  # its error-state Jacobian F_jac(x, u, args, out)
    args: np.ndarray,
    nq: int,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Time update: ``(x, P) -> (f(x, u), F P F^T + Q, repairs)``; the functional form of
    :func:`ekf_predict_into`."""
    n = P.shape[0]
    x_out = np.empty(x.shape[0])
    P_out = np.empty((n, n))
    repairs = ekf_predict_into(x, P, u, Q, f, F_jac, args, nq, ekf_workspace(n, 0, 0), x_out, P_out)
    return x_out, P_out, repairs


@jit_uncached
def ekf_update_gated(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    R: np.ndarray,
    h,  # a numba or Python function h(x, args, out)
    H_jac,  # its error-state Jacobian H_jac(x, args, out)
    args: np.ndarray,
    nq: int,
    nqy: int,
    groups: np.ndarray,
    present: np.ndarray,
    gates: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Measurement update with groups, gates and missing groups; the functional form of
    :func:`ekf_update_into`.

    Returns ``(x_post, P_post, nu, S, nis, accepted, repairs)``.
    """
    n, ny = P.shape[0], y.shape[0]
    my, G = ny - nqy, present.shape[0]
    x_out, P_out, nu, S, nis = np.empty(x.shape[0]), np.empty((n, n)), np.empty(my), np.empty((my, my)), np.empty(G)
    acc = np.zeros(G, dtype=np.bool_)
    repairs = ekf_update_into(x, P, y, R, h, H_jac, args, nq, nqy, groups, present, gates,
                              ekf_workspace(n, ny, my), x_out, P_out, nu, S, nis, acc)
    return x_out, P_out, nu, S, nis, acc, repairs
