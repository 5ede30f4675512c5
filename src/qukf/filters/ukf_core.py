"""The unscented Kalman filter on quaternion-block states, as pure step functions.

``ukf_predict(x, P, ...) -> (x, P, repairs)`` and
``ukf_update(x, P, ...) -> (x, P, innovation, S, repairs)`` implement the paper's
QUKF, eqs. (48)-(62), for any state made of ``nq`` unit-quaternion blocks followed by Euclidean
numbers (see :mod:`qukf.filters.manifold`). They know nothing of the model: it enters as two
functions,

* ``f(x, u, args, out)``: writes the state after one step into ``out`` (nx,);
* ``h(x, args, out)``: writes the predicted measurement into ``out`` (ny,),

and the manifold enters only through ⊕, ⊖ and the weighted mean.

Two choices differ from the paper's Algorithm 1 and are deliberate:

* the measurement step draws its sigma points afresh from the predicted ``(x, P)``, which
  includes ``Q``; then a linear-Gaussian model gives exactly the Kalman filter;
* the constant ``1`` the paper appends to the state (N = 20) is not part of the state: it has
  zero variance and would make the covariance singular.

Structure, for speed and for numba's cache:

* the arithmetic lives in array-only kernels that numba caches on disk
  (:func:`sigma_points_into`, :func:`predicted_moments_into`, :func:`unscented_correct_into`),
  called through the kernels before and after the model calls (:func:`ukf_predict_begin`,
  :func:`ukf_predict_end`, :func:`ukf_update_begin`, :func:`ukf_update_end`);
* they write into a caller-provided workspace (:func:`ukf_workspace`, named views by
  :func:`ukf_views`, inlined so that unused views cost nothing) and output arrays, so a step
  allocates nothing per sigma point, and the filter wrapper allocates only the new ``x`` and
  ``P`` per step; the sigma-point loops go through the row-wise ⊕/⊖ of
  :mod:`qukf.filters.manifold` (no array view per row);
* the steps that call the model functions (:func:`ukf_predict_checked`,
  :func:`ukf_update_checked`, and :func:`ukf_step_checked`, both in one call) are a few
  lines of glue around those kernels, compiled per process (:func:`qukf._jit.jit_uncached`);
  they include the filter wrapper's per-sample checks and gate counts
  (:mod:`qukf.filters.checks`), so that one ``predict``, ``update`` or ``step`` is one call
  from Python. The same few lines with the functions found from the types of the model's
  records (:mod:`qukf.dispatch`) are the model-bound steps (:func:`ukf_model_predict`,
  :func:`ukf_model_update`, :func:`ukf_model_step`, :func:`ukf_model_run`), cached on disk;
* a step takes the filter's constants and buffers as three named records, built once by the
  filter (:mod:`qukf.filters.records`): the process model, the measurement model and the
  step's buffers;
* :func:`ukf_predict`, :func:`ukf_update_gated`, :func:`ukf_update` and the other
  functional forms allocate a workspace and their outputs and call the same kernels:
  one implementation, two calling conventions.

Covariance health: every returned covariance is symmetrised; a covariance whose
Cholesky factorisation fails is repaired (:mod:`qukf.filters.covariance`) and the repair is
counted in the steps' ``repairs`` output. The gain is never formed: the correction goes
through the Cholesky factor ``L`` of ``S_u`` (``K nu = W^T L^-1 nu`` and ``K S_u K^T = W^T W``
with ``W = L^-1 Pxy_u^T``, :func:`qukf.filters.linalg.kalman_correction_into`); should ``S_u``
not be numerically positive definite, the update is not applied and every group counts as
rejected.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from qukf._jit import is_compiled, jit, jit_inline, jit_uncached, python_version
from qukf.dispatch import measure, measure_tail_jacobian, process, process_tail
from qukf.filters.checks import (
    MEASUREMENT_NONE_PRESENT,
    MEASUREMENT_OK,
    NOT_FINITE,
    all_finite,
    int_views,
    int_workspace,
    prediction_finite,
    prepare_measurement,
    settle_functional_predict,
    settle_functional_update,
)
from qukf.filters.covariance import factor_or_repair
from qukf.filters.gating import (
    count_used,
    gate_groups_into,
    gather_used,
    gather_used_rows,
    gather_used_vector,
    tally_gates,
)
from qukf.filters.linalg import kalman_correction_into, scale_rows_into, symmetric_sum_into
from qukf.filters.manifold import rows_boxminus, rows_boxplus, state_boxminus, state_boxplus, state_mean
from qukf.filters.records import MeasurementModel, ProcessModel, StepWork

Workspace = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class SigmaWeights(NamedTuple):
    """The sigma-point weights of :func:`ukf_weights`: ``wm``, ``wc`` (2n+1,) and ``c``."""

    wm: np.ndarray
    wc: np.ndarray
    c: float


@jit
def ukf_weights(n: int, alpha: float, beta: float, kappa: float) -> SigmaWeights:
    """Sigma-point weights (eq. (52)) for an ``n``-dimensional error state.

    ``alpha, beta, kappa`` are the textbook names of the paper's ``phi, gamma, sigma``.
    Returns ``(wm, wc, c)`` (:class:`SigmaWeights`): mean and covariance weights, each
    (2n+1,), and the squared spread ``c = n + lambda``, ``lambda = alpha^2 (n + kappa) - n``
    (the paper's ``eta``).
    """
    lam = alpha * alpha * (n + kappa) - n
    c = n + lam
    wm = np.full(2 * n + 1, 0.5 / c)
    wc = np.full(2 * n + 1, 0.5 / c)
    wm[0] = lam / c
    wc[0] = lam / c + 1.0 - alpha * alpha + beta
    return SigmaWeights(wm, wc, c)


@jit
def ukf_workspace(nx: int, n: int, ny: int, my: int, G: int) -> Workspace:
    """The float buffers of one filter, named by :func:`ukf_views`.

    ``nx``, ``n``: state and error-state sizes; ``ny``, ``my``: measurement and residual sizes;
    ``G`` measurement groups (0, 0, 0 for a workspace that only predicts). One 2-D buffer per
    row width (``n``, ``nx``, ``ny``, ``my``, 1) and one flat buffer, so that every matrix view
    is a slice of whole rows: C-contiguous, as BLAS wants it, and made without ``reshape``
    (which costs a call into numba's runtime per view). The views a prediction uses come before
    those whose offsets depend on ``ny``, ``my`` or ``G``, so that a predict-only view of any
    workspace finds them. Besides the scratch it holds the filter's weights, gates and last
    update's outputs, so that a step takes all of them in one argument. About 40 kB for the
    19-state transport model.
    """
    m = 2 * n + 1
    return (np.zeros((3 * n + 2 * m + 2 * my, n)), np.zeros((2 * m, nx)), np.zeros((m, ny)),
            np.zeros((2 * m + n + 3 * my, my)), np.zeros((my, 1)),
            np.zeros(4 * m + n + ny + my + G + ny + my + G))


class UKFViews(NamedTuple):
    """The arrays inside a workspace of :func:`ukf_workspace`, by name (views, no copies), with
    ``m = 2n + 1``.

    The scratch of the steps: ``L, Pu`` (n, n) Cholesky factor and covariance used; ``X, Xp``
    (m, nx) sigma points and their images under ``f``; ``D, Dw`` (m, n)
    state residuals, weighted; ``Jt`` (n, n), of which a prediction with a linear tail of
    ``n_lin`` directions uses the first ``n_lin`` rows (:func:`ukf_predict_end`); ``d`` (n,) an
    offset; ``Y`` (m, ny) the images under ``h``; ``Dy, Dwy`` (m, my) measurement residuals,
    weighted; ``Pxy`` (n, my); ``Ag, Su`` (my, my) gate block and used innovation covariance;
    ``Cu`` (my, n) the used rows of the cross-covariance transposed (then overwritten by
    :func:`~qukf.filters.linalg.kalman_correction_into`); ``gb`` (my, 1) gate
    right-hand side; ``H`` (my, n) the measurement's Jacobian at the mean, whose tail columns
    an update with a linear tail uses (:func:`update_tail_rows_into`); ``ym`` (ny,) predicted
    measurement; ``nuu`` (my,) used innovation.

    The filter's own arrays: the weights ``wm, wc`` (m,) and the prediction's ``wmp, wcp``
    (m,: the same, with the central weights raised for a linear tail, see
    :func:`ukf_filter_workspace`), the gates (G,), the checked measurement ``y_work`` (ny,),
    and the last update's innovation ``nu`` (my,), ``nis`` (G,) and ``S`` (my, my).
    """

    L: np.ndarray
    Pu: np.ndarray
    X: np.ndarray
    Xp: np.ndarray
    D: np.ndarray
    Dw: np.ndarray
    Jt: np.ndarray
    d: np.ndarray
    Y: np.ndarray
    Dy: np.ndarray
    Dwy: np.ndarray
    Pxy: np.ndarray
    Ag: np.ndarray
    Su: np.ndarray
    Cu: np.ndarray
    H: np.ndarray
    gb: np.ndarray
    ym: np.ndarray
    nuu: np.ndarray
    wm: np.ndarray
    wc: np.ndarray
    wmp: np.ndarray
    wcp: np.ndarray
    gates: np.ndarray
    y_work: np.ndarray
    nu: np.ndarray
    nis: np.ndarray
    S: np.ndarray


@jit_inline
def ukf_views(ws: Workspace, n: int, ny: int, my: int, G: int) -> UKFViews:
    """The named arrays (:class:`UKFViews`) of a workspace of :func:`ukf_workspace` made for
    ``n`` error-state numbers, ``ny`` measured numbers, ``my`` residual dimensions and ``G``
    groups. A step that only predicts may give ``ny = my = G = 0``: what it uses comes first,
    so that it finds it. Inlined into its compiled callers, where the views that a caller does
    not read cost nothing.
    """
    m = 2 * n + 1
    Wn, Wnx, Wny, Wmy, W1, v = ws
    o = 2 * n
    o2 = o + 2 * m + n
    p3 = 2 * m + n
    o3 = 4 * m + n
    o4 = o3 + ny + my
    o5 = o4 + G + ny
    return UKFViews(
        L=Wn[0:n], Pu=Wn[n : 2 * n],
        X=Wnx[0:m], Xp=Wnx[m : 2 * m],
        D=Wn[o : o + m], Dw=Wn[o + m : o + 2 * m], Jt=Wn[o + 2 * m : o2],
        d=v[4 * m : o3],
        Y=Wny[0:m, 0:ny],
        Dy=Wmy[0:m], Dwy=Wmy[m : 2 * m], Pxy=Wmy[2 * m : p3],
        Ag=Wmy[p3 : p3 + my], Su=Wmy[p3 + my : p3 + 2 * my],
        Cu=Wn[o2 : o2 + my], H=Wn[o2 + my : o2 + 2 * my],
        gb=W1[0:my],
        ym=v[o3 : o3 + ny], nuu=v[o3 + ny : o4],
        wm=v[0:m], wc=v[m : 2 * m], wmp=v[2 * m : 3 * m], wcp=v[3 * m : 4 * m],
        gates=v[o4 : o4 + G], y_work=v[o4 + G : o5],
        nu=v[o5 : o5 + my], nis=v[o5 + my : o5 + my + G],
        S=Wmy[p3 + 2 * my : p3 + 3 * my],
    )


@jit
def sigma_points_into(x: np.ndarray, P: np.ndarray, nq: int, c: float, na: int, L: np.ndarray,
                      P_used: np.ndarray, D: np.ndarray, X: np.ndarray) -> int:
    """The ``2 na + 1`` sigma points (eqs. (48)-(50)) along the first ``na`` columns of the
    factor, written into the first rows of ``X`` (m, nx): ``na = n`` for all ``2n + 1``.

    ``X[0] = x``, ``X[1+j] = x ⊕ s_j``, ``X[1+na+j] = x ⊕ (-s_j)``, with ``s_j`` the columns of
    ``sqrt(c) chol(P)``; their offsets ``0, s_j, -s_j`` are written into the rows of ``D``
    (m, n): the state residuals ``X_i ⊖ x`` the measurement update needs, exactly (no round
    trip through ⊖). ``P_used`` (n, n) receives ``P``, or its repair when its Cholesky
    factorisation failed; ``L`` (n, n) its whole factor. Returns the number of repairs (0 or 1).
    """
    n = P.shape[0]
    P_used[:, :] = P
    repairs = factor_or_repair(P_used, L)
    s = math.sqrt(c)
    D[0, :] = 0.0
    for j in range(na):
        for i in range(n):
            v = s * L[i, j]
            D[1 + j, i] = v
            D[1 + na + j, i] = -v
    m = 2 * na + 1
    rows_boxplus(x, D[:m], nq, X[:m])
    X[0, :] = x  # exactly x, not x renormalised by ⊕ 0
    return repairs


@jit
def tail_rows_into(L: np.ndarray, Jt: np.ndarray, na: int, D: np.ndarray, Dw: np.ndarray) -> None:
    """The linear tail's share of the predicted covariance, as ``n_lin`` rows after the
    ``2 na + 1`` sigma residuals: ``D[2 na + 1 + k] = Dw[2 na + 1 + k] = (J L_bb)[:, k]``.

    ``L`` (n, n) the factor the sigma points were drawn from, ``L_bb = L[na:, na:]`` its tail
    block (lower triangular); ``Jt`` (n_lin, n) the tail's transition transposed, row ``k`` the
    derivative of the step's image (in error coordinates) along tail direction ``k``. Each row
    enters the covariance with weight 1: ``sum_k (J L_bb)_k (J L_bb)_k^T = J L_bb L_bb^T J^T``.
    """
    n, nl = L.shape[0], Jt.shape[0]
    r0 = 2 * na + 1
    for k in range(nl):
        for i in range(n):
            D[r0 + k, i] = 0.0
        for l in range(k, nl):  # L_bb[l, k] = 0 above the diagonal
            a = L[na + l, na + k]
            for i in range(n):
                D[r0 + k, i] += a * Jt[l, i]
        for i in range(n):
            Dw[r0 + k, i] = D[r0 + k, i]


@jit
def predicted_moments_into(Xp: np.ndarray, Q: np.ndarray, nq: int, wm: np.ndarray, wc: np.ndarray,
                           D: np.ndarray, Dw: np.ndarray, x_out: np.ndarray, P_out: np.ndarray) -> None:
    """Mean and covariance of the propagated sigma points ``Xp`` (r, nx) (eqs. (54)-(56)).

    The quaternion blocks are averaged by eq. (14), the rest by the weighted sum, with the
    weights ``wm`` (first r used); the covariance ``sum_i wc_i D_i D_i^T + Q`` is built from the
    ``⊖`` residuals in the first ``r`` rows of ``D`` (and ``Dw = wc D``), plus every further row
    of ``D`` (rows ``r`` on, already weighted in ``Dw``: the linear tail's, see
    :func:`tail_rows_into`), ``Q`` (n, n), and symmetrised. Results in ``x_out`` (nx,),
    ``P_out`` (n, n).
    """
    r = Xp.shape[0]
    state_mean(Xp, wm, nq, x_out)
    rows_boxminus(Xp, x_out, nq, D[:r])
    scale_rows_into(D[:r], wc, Dw[:r])
    np.dot(Dw.T, D, P_out)
    symmetric_sum_into(P_out, Q, 1.0, P_out)


@jit
def update_tail_rows_into(L: np.ndarray, H: np.ndarray, na: int, D: np.ndarray, Dy: np.ndarray,
                          Dwy: np.ndarray) -> int:
    """The linear tail's share of an update's sums, as rows after the ``r = 2 na + 1`` sigma
    residuals; returns how many rows the sums take: ``r``, or ``r + n_lin`` when the
    measurement reads the tail.

    ``L`` (n, n) the factor the sigma points were drawn from, ``L_bb = L[na:, na:]`` its tail
    block; ``H`` (my, n) the measurement's Jacobian, whose tail columns ``H_b`` are exact (the
    measurement is affine in the tail). A tail direction's two sigma points have images
    ``h(x) ± s H_b L_bb[:, k]``: with weight ``w = 1 / (2c)`` each they add
    ``L_bb[:, k] (H_b L_bb[:, k])^T`` to ``Pxy`` and ``(H_b L_bb)_k (H_b L_bb)_k^T`` to ``S``
    (``2 w s^2 = 1``), and ``2 w`` to the central weight of the mean (``wmp``, ``wcp``). So
    row ``r + k`` of ``D`` is ``L[:, na + k]``, and that of ``Dy`` and ``Dwy`` is
    ``(H_b L_bb)_k``, each of weight 1. A measurement that does not read the tail
    (``H_b = 0``, the pose sensors) needs no rows.
    """
    n, my = L.shape[0], H.shape[0]
    nl = n - na
    r = 2 * na + 1
    reads = False
    for i in range(my):
        for l in range(nl):
            if H[i, na + l] != 0.0:
                reads = True
    if not reads:
        return r
    for k in range(nl):
        for i in range(n):
            D[r + k, i] = L[i, na + k]
        for i in range(my):
            t = 0.0
            for l in range(k, nl):  # L_bb[l, k] = 0 above the diagonal
                t += H[i, na + l] * L[na + l, na + k]
            Dy[r + k, i] = t
            Dwy[r + k, i] = t
    return r + nl


@jit
def unscented_correct_into(x: np.ndarray, R: np.ndarray, nq: int, nqy: int, n_lin: int, present: np.ndarray,
                           ws: Workspace, iws: np.ndarray, x_out: np.ndarray, P_out: np.ndarray) -> None:
    """The measurement correction (eqs. (58)-(62)) from sigma points ``X`` and their images ``Y``.

    Everything but the state comes from the views of ``ws`` (:func:`ukf_views`, a workspace of
    :func:`ukf_workspace`) and ``iws`` (:func:`~qukf.filters.checks.int_views`): ``X`` (m, nx)
    were drawn from ``(x, P)``, with ``P`` (n, n) as used in ``Pu`` and the residuals
    ``X_i ⊖ x`` in ``D`` (m, n) (:func:`ukf_draw_sigma_points` writes all three); ``Y`` (m, ny)
    ``= h(X)``; the checked measurement ``y_work`` (ny,) begins with ``nqy`` quaternion
    blocks; ``R`` (my, my), ``my = ny - nqy``. With a linear tail of ``n_lin > 0`` directions
    (in which the measurement is affine), only the first ``2 (n - n_lin) + 1`` sigma points
    were drawn and measured, and ``H`` holds the measurement's Jacobian at the mean: the tail
    enters in closed form (:func:`update_tail_rows_into`), the same correction to round-off.

    Gating and partial updates: each residual dimension belongs to a group, ``groups`` (my,)
    of ints in ``0..G-1`` (in ``iws``). A group takes part only if it is ``present`` (G,) and
    its normalised innovation squared ``NIS_g = nu_g^T S_gg^-1 nu_g`` does not exceed
    ``gates[g]`` (``inf`` disables the gate). Writes ``x_out`` (nx,), ``P_out`` (n, n), and
    into the views the innovation ``nu = y ⊖ y_hat`` (my,) and its covariance ``S``
    (my, my) of the full measurement, ``nis`` (G,) (NaN for absent groups) and the
    acceptances (G,).

    With ``u`` the used dimensions: ``K = Pxy_u S_u^-1``, ``x_out = x ⊕ K nu_u`` and
    ``P_out = P - K S_u K^T = P - K Pxy_u^T`` (since ``K S_u = Pxy_u``), exactly symmetric,
    through the Cholesky factor of ``S_u`` (:func:`~qukf.filters.linalg.kalman_correction_into`).
    """
    n, my, G = P_out.shape[0], R.shape[0], present.shape[0]
    ny = my + nqy
    v = ukf_views(ws, n, ny, my, G)
    groups, _, acc, _, _ = int_views(iws, my, ny, G)
    P, nu, S = v.Pu, v.nu, v.S
    na = n - n_lin
    r = prediction_points(n, n_lin)
    rows = r
    wm, wc = v.wm, v.wc
    if n_lin > 0:
        rows = update_tail_rows_into(v.L, v.H, na, v.D, v.Dy, v.Dwy)
        wm, wc = v.wmp, v.wcp
    Y, Dy, Dwy, D = v.Y[:r], v.Dy[:rows], v.Dwy[:rows], v.D[:rows]
    state_mean(Y, wm, nqy, v.ym)
    rows_boxminus(Y, v.ym, nqy, Dy[:r])
    # One weighted copy of the measurement residuals serves both sums:
    # S = sum wc_i Dy_i Dy_i^T + R and Pxy = sum wc_i D_i Dy_i^T.
    scale_rows_into(Dy[:r], wc, Dwy[:r])
    np.dot(Dwy.T, Dy, S)
    symmetric_sum_into(S, R, 1.0, S)
    np.dot(D.T, Dwy, v.Pxy)
    state_boxminus(v.y_work, v.ym, nqy, nu)

    gate_groups_into(nu, S, groups, present, v.gates, v.Ag, v.gb, v.nis, acc)
    k = count_used(groups, acc)
    d = v.d
    if k > 0:
        Sk, Ck, nuu = v.Su[:k, :k], v.Cu[:k], v.nuu[:k]
        gather_used(S, groups, acc, Sk)
        gather_used_rows(v.Pxy.T, groups, acc, Ck)  # Pxy_u^T
        gather_used_vector(nu, groups, acc, nuu)
        if not kalman_correction_into(P, Sk, Ck, nuu, d, P_out):  # d = K nu_u, P - K S_u K^T
            for g in range(acc.shape[0]):
                acc[g] = False
            k = 0
    if k == 0:
        x_out[:] = x
        P_out[:, :] = P
        return
    state_boxplus(x, d, nq, x_out)


@jit
def sigma_points(x: np.ndarray, P: np.ndarray, nq: int, c: float, X: np.ndarray) -> tuple[np.ndarray, int]:
    """Functional form of :func:`sigma_points_into` (all ``2n + 1``): fills ``X``, returns
    ``(P_used, repairs)``."""
    n = P.shape[0]
    L = np.empty((n, n))
    P_used = np.empty((n, n))
    repairs = sigma_points_into(x, P, nq, c, n, L, P_used, np.empty((2 * n + 1, n)), X)
    return P_used, repairs


@jit
def prediction_points(n: int, n_lin: int) -> int:
    """The sigma points a prediction sends through the model: ``2 (n - n_lin) + 1`` for an
    error state of ``n`` directions whose last ``n_lin`` form a linear tail
    (:func:`ukf_predict_end`); ``2n + 1`` for ``n_lin = 0``."""
    return 2 * (n - n_lin) + 1


@jit
def ukf_predict_begin(x: np.ndarray, P: np.ndarray, u: np.ndarray, nq: int, c: float, n_lin: int,
                      ws: Workspace) -> int:
    """The time update up to the model: check ``u``, draw the sigma points into ``ws``, along
    the ``n - n_lin`` directions that go through the model (all of them for ``n_lin = 0``).

    Returns the number of repairs of ``P`` (0 or 1), or
    :data:`~qukf.filters.checks.NOT_FINITE` (nothing written) for a non-finite ``u``. Then
    the caller writes ``f(X_i)`` into the first :func:`prediction_points` rows of ``Xp``
    (:func:`ukf_views`), the tail's transition into ``Jt`` when ``n_lin > 0``, and calls
    :func:`ukf_predict_end`.
    """
    if not all_finite(u):
        return NOT_FINITE
    return ukf_draw_sigma_points(x, P, nq, c, P.shape[0] - n_lin, ws)


@jit
def ukf_predict_end(Q: np.ndarray, nq: int, n_lin: int, ws: Workspace, x_out: np.ndarray, P_out: np.ndarray) -> int:
    """The time update after the model: the moments of the propagated sigma points
    (eqs. (54)-(56)) into ``x_out`` (nx,), ``P_out`` (n, n). Returns 0, or
    :data:`~qukf.filters.checks.NOT_FINITE` when they are not finite
    (:func:`~qukf.filters.checks.prediction_finite`).

    The linear tail (``n_lin > 0``), in closed form. Order the error state as ``[a, b]``, ``b``
    the last ``n_lin`` directions, and let the step be affine in ``b`` with the state ``a``
    held: ``f(a, b + e) = f(a, b) + J e`` in error coordinates, with ``J`` (n, n_lin) free of
    ``b`` and nothing on the quaternion blocks (the model declares such a tail, and writes
    ``J`` transposed into ``Jt``). The factor ``L`` of ``P`` is lower triangular, so its last
    ``n_lin`` columns move ``b`` alone, by ``±s L_bb[:, k]``, and their sigma points map to
    ``f(x) ± s J L_bb[:, k]``: no model call needed. Their ``2 n_lin`` images, each of weight
    ``w = 1 / (2c)``, add ``2 n_lin w f(x)`` to the weighted sums of the mean (the ± parts
    cancel, also in eq. (14)'s ``sum w q q^T``, where their quaternions are the central one's),
    and ``2 n_lin w D_0 D_0^T + J L_bb L_bb^T J^T`` to the covariance (``2 w s^2 = 1``). So the
    central weights grow by ``2 n_lin w`` (``wmp, wcp``), and the tail's share enters as
    ``n_lin`` rows of weight 1 (:func:`tail_rows_into`): the same filter as all ``2n + 1``
    points, to round-off.
    """
    n = Q.shape[0]
    v = ukf_views(ws, n, 0, 0, 0)
    na = n - n_lin
    r = prediction_points(n, n_lin)
    if n_lin > 0:
        tail_rows_into(v.L, v.Jt[:n_lin], na, v.D, v.Dw)
    predicted_moments_into(v.Xp[:r], Q, nq, v.wmp, v.wcp, v.D[: r + n_lin], v.Dw[: r + n_lin], x_out, P_out)
    return 0 if prediction_finite(x_out, P_out) else NOT_FINITE


@jit
def ukf_measurement_check(y: np.ndarray, present: np.ndarray, nqy: int, tol: float, ws: Workspace,
                          iws: np.ndarray, n: int) -> int:
    """Check ``y`` into the filter's ``y_work`` (:func:`~qukf.filters.checks.prepare_measurement`,
    against ``present`` and the quaternion tolerance ``tol``; ``n`` the error-state size) and
    return its status. It depends on nothing but the measurement: :func:`ukf_step_checked`
    runs it before the prediction, so that a refused ``y`` leaves everything unchanged."""
    ny = y.shape[0]
    my, G = ny - nqy, present.shape[0]
    y_work = ukf_views(ws, n, ny, my, G).y_work
    _, y_group, _, _, _ = int_views(iws, my, ny, G)
    return prepare_measurement(y, present, y_group, nqy, tol, y_work)


@jit
def ukf_draw_sigma_points(x: np.ndarray, P: np.ndarray, nq: int, c: float, na: int, ws: Workspace) -> int:
    """The sigma points of ``(x, P)`` along its first ``na`` directions (``n`` for an update)
    and their residuals into ``ws``; returns the number of repairs (0 or 1)."""
    v = ukf_views(ws, P.shape[0], 0, 0, 0)
    return sigma_points_into(x, P, nq, c, na, v.L, v.Pu, v.D, v.X)


@jit
def ukf_update_begin(x: np.ndarray, P: np.ndarray, y: np.ndarray, nq: int, nqy: int, c: float, n_lin: int,
                     present: np.ndarray, tol: float, ws: Workspace, iws: np.ndarray) -> int:
    """The measurement update up to the model: :func:`ukf_measurement_check`, then, if it
    passed, the sigma points of ``(x, P)`` drawn afresh (:func:`ukf_draw_sigma_points`), along
    the directions outside the linear tail of ``n_lin`` (all for ``n_lin = 0``).

    Returns a negative status of :mod:`qukf.filters.checks` (nothing else written), or the
    number of repairs (0 or 1); then the caller writes ``h(X_i)`` into the first
    :func:`prediction_points` rows of ``Y`` (:func:`ukf_views`), the Jacobian at ``X[0]`` into
    ``H`` when ``n_lin > 0``, and calls :func:`ukf_update_end`.
    """
    status = ukf_measurement_check(y, present, nqy, tol, ws, iws, P.shape[0])
    if status != MEASUREMENT_OK:
        return status
    return ukf_draw_sigma_points(x, P, nq, c, P.shape[0] - n_lin, ws)


@jit
def ukf_update_end(x: np.ndarray, R: np.ndarray, nq: int, nqy: int, n_lin: int, present: np.ndarray,
                   ws: Workspace, iws: np.ndarray, x_out: np.ndarray, P_out: np.ndarray) -> None:
    """The measurement update after the model: the correction (:func:`unscented_correct_into`,
    with a linear tail of ``n_lin`` directions) into ``x_out``, ``P_out`` and the filter's
    innovation, ``S``, NIS and acceptances, and the gate counts
    (:func:`~qukf.filters.gating.tally_gates`)."""
    my, G = R.shape[0], present.shape[0]
    _, _, acc, rejected, consecutive = int_views(iws, my, my + nqy, G)
    unscented_correct_into(x, R, nq, nqy, n_lin, present, ws, iws, x_out, P_out)
    tally_gates(present, acc, rejected, consecutive)


# --- the steps: the glue between the kernels and the model --------------------------------------
# Each takes the filter's records (qukf.filters.records): the process model ``pm``, the
# measurement model ``mm`` and the buffers ``work``. The ``*_checked`` steps call the model's
# in-place functions (``pm.f``, ``mm.h``), compiled per process; the ``ukf_model_*`` steps find
# the model and the sensors from the types of their records (qukf.dispatch: ``pm.f_args`` is
# the model's parameter record, a one-element structured array, ``mm.h_args`` the sensor
# set's), compiled per model and sensor set and cached on disk like any kernel. Every update
# takes the input ``u`` held over the last interval (a sensor such as an accelerometer measures
# what the input does; an in-place ``h`` does not take it).


@jit_uncached
def ukf_predict_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, pm: ProcessModel, ws: Workspace,
                        x_out: np.ndarray, P_out: np.ndarray) -> int:
    """Time update (eqs. (51), (54)-(56)) into ``x_out`` (nx,), ``P_out`` (n, n).

    ``x`` (nx,), ``P`` (n, n) error-state covariance, ``u`` input passed to ``pm.f``, ``pm``
    the process model (:class:`~qukf.filters.records.ProcessModel`: ``Q`` (n, n) for this step,
    ``f(x, u, f_args, out)``, ``nq``, ``c`` the squared spread of :func:`ukf_weights`), ``ws``
    a workspace of :func:`ukf_workspace` holding the weights. Returns the number of repairs,
    or :data:`~qukf.filters.checks.NOT_FINITE` (nothing written) for a non-finite ``u``. The
    glue between :func:`ukf_predict_begin`, the model and :func:`ukf_predict_end`.
    """
    status = ukf_predict_begin(x, P, u, pm.nq, pm.c, 0, ws)
    if status >= 0:
        v = ukf_views(ws, P.shape[0], 0, 0, 0)
        X, Xp = v.X, v.Xp
        for i in range(X.shape[0]):
            pm.f(X[i], u, pm.f_args, Xp[i])
        if ukf_predict_end(pm.Q, pm.nq, 0, ws, x_out, P_out) < 0:
            return NOT_FINITE
    return status


@jit_uncached
def ukf_update_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, pm: ProcessModel,
                       mm: MeasurementModel, present: np.ndarray, work: StepWork, x_out: np.ndarray,
                       P_out: np.ndarray) -> int:
    """Measurement update with groups, gates and missing groups, sigma points drawn afresh from
    ``(x, P)`` (see :func:`unscented_correct_into`), behind the filter's measurement check.

    ``y`` (ny,) the measurement of ``mm`` (:class:`~qukf.filters.records.MeasurementModel`,
    whose ``h(x, h_args, out)`` is called; ``u`` is not used), ``present`` (G,) its groups
    present. ``work.ws`` (:func:`ukf_workspace`) holds the weights and gates and receives the
    innovation, ``S`` and NIS (:func:`ukf_views`); ``work.iws``
    (:func:`~qukf.filters.checks.int_workspace`) the groups and receives the acceptances and
    the gate counts. Returns the number of repairs, or the negative status of
    :func:`ukf_update_begin` with nothing written. The glue between
    :func:`ukf_update_begin`, the model and :func:`ukf_update_end`.
    """
    ws, iws = work.ws, work.iws
    status = ukf_update_begin(x, P, y, pm.nq, mm.nqy, pm.c, 0, present, mm.tol, ws, iws)
    if status >= 0:
        v = ukf_views(ws, P.shape[0], y.shape[0], 0, 0)
        X, Y = v.X, v.Y
        for i in range(X.shape[0]):
            mm.h(X[i], mm.h_args, Y[i])
        ukf_update_end(x, mm.R, pm.nq, mm.nqy, 0, present, ws, iws, x_out, P_out)
    return status


@jit_uncached
def ukf_step_checked(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, pm: ProcessModel,
                     mm: MeasurementModel, present: np.ndarray, work: StepWork, x_out: np.ndarray,
                     P_out: np.ndarray) -> tuple[int, int]:
    """:func:`ukf_predict_checked` then :func:`ukf_update_checked` in one call, through the
    predicted ``work.x_mid`` (nx,), ``work.P_mid`` (n, n), into ``x_out``, ``P_out``.

    The inputs are checked first, ``u`` then ``y``: ``(NOT_FINITE, 0)`` or ``(0, status)``
    of a refused ``y`` return with nothing written. Otherwise returns the repairs of the
    prediction and of the update, or ``(repairs, MEASUREMENT_NONE_PRESENT)`` when no group is
    present (then ``x_out``, ``P_out`` hold the prediction).
    """
    if not all_finite(u):
        return NOT_FINITE, 0
    ws, iws, x_mid, P_mid = work
    nq, nqy, c = pm.nq, mm.nqy, pm.c
    n = P.shape[0]
    sy = ukf_measurement_check(y, present, nqy, mm.tol, ws, iws, n)
    if sy != MEASUREMENT_OK and sy != MEASUREMENT_NONE_PRESENT:
        return 0, sy
    sp = ukf_predict_begin(x, P, u, nq, c, 0, ws)
    v = ukf_views(ws, n, y.shape[0], 0, 0)
    X, Xp, Y = v.X, v.Xp, v.Y
    for i in range(X.shape[0]):
        pm.f(X[i], u, pm.f_args, Xp[i])
    if sy == MEASUREMENT_NONE_PRESENT:
        if ukf_predict_end(pm.Q, nq, 0, ws, x_out, P_out) < 0:
            return NOT_FINITE, sy
        return sp, sy
    if ukf_predict_end(pm.Q, nq, 0, ws, x_mid, P_mid) < 0:
        return NOT_FINITE, 0
    su = ukf_draw_sigma_points(x_mid, P_mid, nq, c, n, ws)
    for i in range(X.shape[0]):
        mm.h(X[i], mm.h_args, Y[i])
    ukf_update_end(x_mid, mm.R, nq, nqy, 0, present, ws, iws, x_out, P_out)
    return sp, su


@jit_inline
def model_predict_points(u: np.ndarray, pm: ProcessModel, ws: Workspace, n: int) -> None:
    """The registered model of ``pm.f_args`` on the prediction's sigma points in ``ws``
    (:func:`prediction_points` of them, drawn by :func:`ukf_predict_begin`) into ``Xp``, and,
    for a linear tail (``pm.n_lin > 0``), its transition at the mean ``X[0]`` into ``Jt``
    (:func:`qukf.dispatch.process_tail`)."""
    v = ukf_views(ws, n, 0, 0, 0)
    X, Xp = v.X, v.Xp
    p = pm.f_args[0]
    for i in range(prediction_points(n, pm.n_lin)):
        process(X[i], u, p, Xp[i])
    if pm.n_lin > 0:
        process_tail(X[0], u, p, v.Jt[: pm.n_lin])


@jit_inline
def model_measure_points(u: np.ndarray, pm: ProcessModel, mm: MeasurementModel, ws: Workspace, n: int,
                         ny: int) -> None:
    """The registered sensor set of ``mm.h_args`` on an update's sigma points in ``ws``
    (:func:`prediction_points` of them for its linear tail of ``mm.n_lin`` directions, drawn
    by :func:`ukf_update_begin`) into ``Y``, and, for a tail, its Jacobian at the mean ``X[0]``
    into ``H`` (:func:`qukf.dispatch.measure_tail_jacobian`)."""
    v = ukf_views(ws, n, ny, 0, 0)
    X, Y = v.X, v.Y
    p, s = pm.f_args[0], mm.h_args[0]
    for i in range(prediction_points(n, mm.n_lin)):
        measure(X[i], u, p, s, Y[i])
    if mm.n_lin > 0:
        my = ny - mm.nqy
        measure_tail_jacobian(X[0], u, p, s, ukf_views(ws, n, ny, my, 0).H)


@jit
def ukf_model_predict(x: np.ndarray, P: np.ndarray, u: np.ndarray, pm: ProcessModel, ws: Workspace,
                      x_out: np.ndarray, P_out: np.ndarray) -> int:
    """:func:`ukf_predict_checked` with ``f`` the registered model of the record ``pm.f_args``."""
    status = ukf_predict_begin(x, P, u, pm.nq, pm.c, pm.n_lin, ws)
    if status >= 0:
        model_predict_points(u, pm, ws, P.shape[0])
        if ukf_predict_end(pm.Q, pm.nq, pm.n_lin, ws, x_out, P_out) < 0:
            return NOT_FINITE
    return status


@jit
def ukf_model_update(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, pm: ProcessModel,
                     mm: MeasurementModel, present: np.ndarray, work: StepWork, x_out: np.ndarray,
                     P_out: np.ndarray) -> int:
    """:func:`ukf_update_checked` with ``h`` the registered sensor set of the record ``mm.h_args``."""
    ws, iws = work.ws, work.iws
    status = ukf_update_begin(x, P, y, pm.nq, mm.nqy, pm.c, mm.n_lin, present, mm.tol, ws, iws)
    if status >= 0:
        model_measure_points(u, pm, mm, ws, P.shape[0], y.shape[0])
        ukf_update_end(x, mm.R, pm.nq, mm.nqy, mm.n_lin, present, ws, iws, x_out, P_out)
    return status


@jit
def ukf_model_step(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, pm: ProcessModel,
                   mm: MeasurementModel, present: np.ndarray, work: StepWork, x_out: np.ndarray,
                   P_out: np.ndarray) -> tuple[int, int]:
    """:func:`ukf_step_checked` with the registered model of ``pm.f_args`` and sensor set of
    ``mm.h_args``."""
    if not all_finite(u):
        return NOT_FINITE, 0
    ws, iws, x_mid, P_mid = work
    nq, nqy, c = pm.nq, mm.nqy, pm.c
    n = P.shape[0]
    sy = ukf_measurement_check(y, present, nqy, mm.tol, ws, iws, n)
    if sy != MEASUREMENT_OK and sy != MEASUREMENT_NONE_PRESENT:
        return 0, sy
    sp = ukf_predict_begin(x, P, u, nq, c, pm.n_lin, ws)
    model_predict_points(u, pm, ws, n)
    if sy == MEASUREMENT_NONE_PRESENT:
        if ukf_predict_end(pm.Q, nq, pm.n_lin, ws, x_out, P_out) < 0:
            return NOT_FINITE, sy
        return sp, sy
    if ukf_predict_end(pm.Q, nq, pm.n_lin, ws, x_mid, P_mid) < 0:
        return NOT_FINITE, 0
    su = ukf_draw_sigma_points(x_mid, P_mid, nq, c, n - mm.n_lin, ws)
    model_measure_points(u, pm, mm, ws, n, y.shape[0])
    ukf_update_end(x_mid, mm.R, nq, nqy, mm.n_lin, present, ws, iws, x_out, P_out)
    return sp, su


@jit
def ukf_model_run(x: np.ndarray, P: np.ndarray, u: np.ndarray, ys: np.ndarray, pm: ProcessModel,
                  mm: MeasurementModel, present: np.ndarray, work: StepWork, x_alt: np.ndarray,
                  P_alt: np.ndarray) -> tuple[int, int]:
    """:func:`ukf_model_step` on each row of ``ys`` (L, ny) in turn, all under the input ``u``
    and the mask ``present``: the state moves between ``(x, P)`` and ``(x_alt, P_alt)`` (row
    ``l`` reads one pair and writes the other), so that after an odd number of rows it is in
    ``(x_alt, P_alt)``.

    Stops before the first row that :func:`ukf_model_step` refuses (a non-finite ``u``, or a
    ``y`` it would not use, except for ``MEASUREMENT_NONE_PRESENT``), leaving the state of the
    rows before it. Returns ``(rows done, repairs)``: the same numbers, bit for bit, as that
    many calls of :func:`ukf_model_step`.
    """
    if not all_finite(u):
        return 0, 0
    repairs = 0
    for l in range(ys.shape[0]):
        if l % 2 == 0:
            sp, su = ukf_model_step(x, P, u, ys[l], pm, mm, present, work, x_alt, P_alt)
        else:
            sp, su = ukf_model_step(x_alt, P_alt, u, ys[l], pm, mm, present, work, x, P)
        if sp < 0 or (su < 0 and su != MEASUREMENT_NONE_PRESENT):
            return l, repairs
        repairs += sp + max(su, 0)
    return ys.shape[0], repairs


@jit
def ukf_filter_workspace(nx: int, n: int, ny: int, my: int, wm: np.ndarray, wc: np.ndarray, groups: np.ndarray,
                         gates: np.ndarray, nqy: int, n_lin: int) -> tuple[Workspace, np.ndarray]:
    """``(ws, iws)`` of a filter: :func:`ukf_workspace` with the weights and gates written in,
    and :func:`~qukf.filters.checks.int_workspace` with the groups. ``n_lin`` the directions of
    the model's linear tail that its predictions take in closed form (0: none): the central
    weights of the prediction, ``wmp[0]`` and ``wcp[0]``, carry the ``2 n_lin`` sigma points it
    does not send through the model (:func:`ukf_predict_end`)."""
    G = gates.shape[0]
    ws = ukf_workspace(nx, n, ny, my, G)
    v = ukf_views(ws, n, ny, my, G)
    v.wm[:] = wm
    v.wc[:] = wc
    v.wmp[:] = wm
    v.wcp[:] = wc
    if n_lin > 0:
        v.wmp[0] += 2 * n_lin * wm[1]
        v.wcp[0] += 2 * n_lin * wc[1]
    v.gates[:] = gates
    v.nis[:] = np.nan
    return ws, int_workspace(groups, nqy, ny, G)


def ukf_predict(x: np.ndarray, P: np.ndarray, u: np.ndarray, Q: np.ndarray, f: Callable[..., Any], args: np.ndarray,
                nq: int, weights: SigmaWeights) -> tuple[np.ndarray, np.ndarray, int]:
    """Time update (eqs. (51), (54)-(56)): ``(x, P) -> (x_pred, P_pred, repairs)``.

    ``f(x, u, args, out)`` a numba or Python function; ``weights`` (:class:`SigmaWeights`,
    ``(wm, wc, c)``) from :func:`ukf_weights`. The functional form of
    :func:`ukf_predict_checked` (allocates its workspace and outputs; compiled when ``f`` is a
    numba function). A non-finite ``u`` raises ``ValueError``.
    """
    nx, n = x.shape[0], P.shape[0]
    x_out, P_out = np.empty(nx), np.empty((n, n))
    wm, wc, c = weights
    ws, _ = ukf_filter_workspace(nx, n, 0, 0, wm, wc, np.zeros(0, dtype=np.int64), np.zeros(0), 0, 0)
    step = ukf_predict_checked if is_compiled(f) else python_version(ukf_predict_checked)
    status = step(x, P, u, ProcessModel(Q, f, None, args, nq, c, 0), ws, x_out, P_out)
    return x_out, P_out, settle_functional_predict(status)


def ukf_update_gated(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray, h: Callable[..., Any],
                     args: np.ndarray, nq: int, nqy: int, weights: SigmaWeights, groups: np.ndarray,
                     present: np.ndarray, gates: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Measurement update with groups, gates and missing groups (see :func:`unscented_correct_into`).

    ``h(x, args, out)`` a numba or Python function; ``weights`` from :func:`ukf_weights`;
    ``groups`` (my,), ``present`` (G,), ``gates`` (G,). Returns
    ``(x_post, P_post, nu, S, nis, accepted, repairs)``; the functional form of
    :func:`ukf_update_checked` (compiled when ``h`` is a numba function; present quaternion
    blocks of ``y`` are renormalised, not checked; see
    :func:`~qukf.filters.checks.settle_functional_update` for the other outcomes).
    """
    nx, n, ny = x.shape[0], P.shape[0], y.shape[0]
    my, G = ny - nqy, present.shape[0]
    x_out, P_out = np.empty(nx), np.empty((n, n))
    wm, wc, c = weights
    ws, iws = ukf_filter_workspace(nx, n, ny, my, wm, wc, groups, gates, nqy, 0)
    pm = ProcessModel(np.empty((n, n)), None, None, args, nq, c, 0)  # Q: not used by an update
    mm = MeasurementModel(R, h, None, args, nqy, np.inf, 0)
    step = ukf_update_checked if is_compiled(h) else python_version(ukf_update_checked)
    work = StepWork(ws, iws, x_out, P_out)  # an update leaves x_mid, P_mid alone
    status = step(x, P, np.zeros(0), y, pm, mm, present, work, x_out, P_out)
    v = ukf_views(ws, n, ny, my, G)
    nu, S, nis, acc = v.nu.copy(), v.S.copy(), v.nis.copy(), int_views(iws, my, ny, G)[2].astype(np.bool_)
    return x_out, P_out, nu, S, nis, acc, settle_functional_update(status, x, P, x_out, P_out, nu, S, nis, acc)


def ukf_update(x: np.ndarray, P: np.ndarray, y: np.ndarray, R: np.ndarray, h: Callable[..., Any], args: np.ndarray,
               nq: int, nqy: int, weights: SigmaWeights) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Measurement update (eqs. (57)-(62)): ``(x, P, y) -> (x_post, P_post, nu, S, repairs)``.

    ``y`` (ny,) begins with ``nqy`` quaternion blocks; ``R`` (my, my) with ``my = ny - nqy``;
    ``weights`` from :func:`ukf_weights`. Returns the posterior, the innovation
    ``nu = y ⊖ y_hat`` (my,) and its covariance ``S = P_yy`` (my, my), for gating and
    consistency checks. Every component is used: one group, always present, no gate. Runs
    compiled when ``h`` is a numba function.
    """
    my = R.shape[0]
    xp, Pp, nu, S, _, _, repairs = ukf_update_gated(x, P, y, R, h, args, nq, nqy, weights,
                                                    np.zeros(my, dtype=np.int64), np.ones(1, dtype=np.bool_),
                                                    np.full(1, np.inf))
    return xp, Pp, nu, S, repairs
