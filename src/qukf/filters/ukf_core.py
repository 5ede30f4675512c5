"""The unscented Kalman filter on quaternion-block states, as pure step functions.

``ukf_predict(x, P, ...) -> (x, P, repairs)`` and
``ukf_update(x, P, ...) -> (x, P, innovation, S, repairs)`` implement SPEC §7, the paper's
eqs. (48)-(62), for any state made of ``nq`` unit-quaternion blocks followed by Euclidean
numbers (see :mod:`qukf.filters.manifold`). They know nothing of the model: it enters as two
functions,

* ``f(x, u, args, out)``: writes the state after one step into ``out`` (nx,);
* ``h(x, args, out)``: writes the predicted measurement into ``out`` (ny,),

and the manifold enters only through ⊕, ⊖ and the weighted mean.

Two choices differ from the paper's Algorithm 1 and are deliberate (SPEC §7):

* the measurement step draws its sigma points afresh from the predicted ``(x, P)``, which
  includes ``Q``; then a linear-Gaussian model gives exactly the Kalman filter;
* the constant ``1`` the paper appends to the state (N = 20) is not part of the state: it has
  zero variance and would make the covariance singular.

Structure, for speed and for numba's cache: the arithmetic lives in array-only kernels
(:func:`sigma_points`, :func:`predicted_moments`, :func:`unscented_correct`) that numba
caches on disk. The two steps that call the model functions are thin and compiled per process
(:func:`qukf._jit.jit_uncached`). A model can bind its own functions into equally thin,
cacheable steps by writing the same few lines with its functions called by name.

Covariance health (SPEC §10): every returned covariance is symmetrised; a covariance whose
Cholesky factorisation fails is repaired (:mod:`qukf.filters.covariance`) and the repair is
counted in the steps' ``repairs`` output.
"""

from __future__ import annotations

import math

import numpy as np

from qukf._jit import is_compiled, jit, jit_uncached, python_version
from qukf.filters.covariance import cholesky_repaired, symmetrize
from qukf.filters.gating import gate_groups, take
from qukf.filters.manifold import state_boxminus, state_boxplus, state_mean


@jit
def ukf_weights(n: int, alpha: float, beta: float, kappa: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Sigma-point weights (eq. (52)) for an ``n``-dimensional error state.

    ``alpha, beta, kappa`` are the textbook names of the paper's ``phi, gamma, sigma``.
    Returns ``(wm, wc, c)``: mean and covariance weights, each (2n+1,), and the squared spread
    ``c = n + lambda``, ``lambda = alpha^2 (n + kappa) - n`` (the paper's ``eta``).
    """
    lam = alpha * alpha * (n + kappa) - n
    c = n + lam
    wm = np.full(2 * n + 1, 0.5 / c)
    wc = np.full(2 * n + 1, 0.5 / c)
    wm[0] = lam / c
    wc[0] = lam / c + 1.0 - alpha * alpha + beta
    return wm, wc, c


@jit
def sigma_points(x: np.ndarray, P: np.ndarray, nq: int, c: float, X: np.ndarray) -> tuple[np.ndarray, int]:
    """The ``2n + 1`` sigma points (eqs. (48)-(50)) written into ``X`` (2n+1, nx).

    ``X[0] = x``, ``X[1+j] = x ⊕ s_j``, ``X[1+n+j] = x ⊕ (-s_j)``, with ``s_j`` the columns of
    ``sqrt(c) chol(P)``. Returns ``(P_used, repairs)``: ``P`` itself, or its repair when its
    Cholesky factorisation failed (``repairs`` = 1).
    """
    n = P.shape[0]
    L, P_used, repairs = cholesky_repaired(P)
    s = math.sqrt(c)
    d = np.empty(n)
    X[0, :] = x
    for j in range(n):
        for i in range(n):
            d[i] = s * L[i, j]
        state_boxplus(x, d, nq, X[1 + j])
        for i in range(n):
            d[i] = -d[i]
        state_boxplus(x, d, nq, X[1 + n + j])
    return P_used, repairs


@jit
def weighted_outer(A: np.ndarray, B: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``sum_i w_i A_i B_i^T`` over the rows of ``A`` (m, a) and ``B`` (m, b): (a, b)."""
    Aw = np.ascontiguousarray(A.T) * w  # (a, m); each column scaled by its weight
    return Aw @ B


@jit
def predicted_moments(
    Xp: np.ndarray, Q: np.ndarray, nq: int, wm: np.ndarray, wc: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of the propagated sigma points ``Xp`` (m, nx) (eqs. (54)-(56)).

    The quaternion blocks are averaged by eq. (14), the rest by the weighted sum; the
    covariance is built from the ``⊖`` residuals, plus ``Q`` (n, n), and symmetrised.
    """
    m, nx = Xp.shape
    n = Q.shape[0]
    xm = np.empty(nx)
    state_mean(Xp, wm, nq, xm)
    D = np.empty((m, n))
    for i in range(m):
        state_boxminus(Xp[i], xm, nq, D[i])
    return xm, symmetrize(weighted_outer(D, D, wc) + Q)


@jit
def unscented_correct(
    x: np.ndarray,
    P: np.ndarray,
    X: np.ndarray,
    Y: np.ndarray,
    y: np.ndarray,
    R: np.ndarray,
    nq: int,
    nqy: int,
    wm: np.ndarray,
    wc: np.ndarray,
    groups: np.ndarray,
    present: np.ndarray,
    gates: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The measurement correction (eqs. (58)-(62)) from sigma points ``X`` and their images ``Y``.

    ``X`` (m, nx) were drawn from ``(x, P)``; ``Y`` (m, ny) ``= h(X)``; ``y`` (ny,) begins with
    ``nqy`` quaternion blocks; ``R`` (my, my), ``my = ny - nqy``.

    Gating and partial updates: each residual dimension belongs to a group, ``groups`` (my,)
    of ints in ``0..G-1``. A group takes part only if it is ``present`` (G,) and its
    normalised innovation squared ``NIS_g = nu_g^T S_gg^-1 nu_g`` does not exceed ``gates[g]``
    (``inf`` disables the gate). Returns ``(x_post, P_post, nu, S, nis, accepted)``: the
    innovation ``nu = y ⊖ y_hat`` (my,) and its covariance ``S`` (my, my) of the full
    measurement, ``nis`` (G,) (NaN for absent groups) and ``accepted`` (G,).
    """
    m, nx = X.shape
    n = P.shape[0]
    ny = Y.shape[1]
    my = ny - nqy
    ym = np.empty(ny)
    state_mean(Y, wm, nqy, ym)
    Dx = np.empty((m, n))
    Dy = np.empty((m, my))
    for i in range(m):
        state_boxminus(X[i], x, nq, Dx[i])
        state_boxminus(Y[i], ym, nqy, Dy[i])
    S = symmetrize(weighted_outer(Dy, Dy, wc) + R)
    Pxy = weighted_outer(Dx, Dy, wc)
    nu = np.empty(my)
    state_boxminus(y, ym, nqy, nu)

    nis, accepted, idx = gate_groups(nu, S, groups, present, gates)
    if idx.shape[0] == 0:
        return x.copy(), P.copy(), nu, S, nis, accepted
    S_u = take(S, idx, idx)
    Pxy_u = take(Pxy, np.arange(n), idx)
    # K = Pxy S^-1, computed as a solve with the symmetric S rather than an explicit inverse.
    K = np.ascontiguousarray(np.linalg.solve(S_u, Pxy_u.T).T)
    x_post = np.empty(nx)
    state_boxplus(x, K @ nu[idx], nq, x_post)
    P_post = symmetrize(P - K @ S_u @ K.T)
    return x_post, P_post, nu, S, nis, accepted


@jit_uncached
def ukf_predict(
    x: np.ndarray,
    P: np.ndarray,
    u: np.ndarray,
    Q: np.ndarray,
    f,  # a numba or Python function f(x, u, args, out)
    args: np.ndarray,
    nq: int,
    wm: np.ndarray,
    wc: np.ndarray,
    c: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Time update (eqs. (51), (54)-(56)): ``(x, P) -> (x_pred, P_pred, repairs)``.

    ``x`` (nx,), ``P`` (n, n) error-state covariance, ``u`` input passed to ``f``, ``Q`` (n, n)
    process noise for this step, ``args`` model parameters passed to ``f``.
    """
    m = 2 * P.shape[0] + 1
    X = np.empty((m, x.shape[0]))
    _, repairs = sigma_points(x, P, nq, c, X)
    Xp = np.empty_like(X)
    for i in range(m):
        f(X[i], u, args, Xp[i])
    xm, Pp = predicted_moments(Xp, Q, nq, wm, wc)
    return xm, Pp, repairs


@jit_uncached
def ukf_update_gated(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    R: np.ndarray,
    h,  # a numba or Python function h(x, args, out)
    args: np.ndarray,
    nq: int,
    nqy: int,
    wm: np.ndarray,
    wc: np.ndarray,
    c: float,
    groups: np.ndarray,
    present: np.ndarray,
    gates: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Measurement update with groups, gates and missing groups (see :func:`unscented_correct`).

    Returns ``(x_post, P_post, nu, S, nis, accepted, repairs)``.
    """
    m = 2 * P.shape[0] + 1
    X = np.empty((m, x.shape[0]))
    P_used, repairs = sigma_points(x, P, nq, c, X)
    Y = np.empty((m, y.shape[0]))
    for i in range(m):
        h(X[i], args, Y[i])
    xp, Pp, nu, S, nis, acc = unscented_correct(x, P_used, X, Y, y, R, nq, nqy, wm, wc, groups, present, gates)
    return xp, Pp, nu, S, nis, acc, repairs


def ukf_update(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    R: np.ndarray,
    h,  # a numba or Python function h(x, args, out)
    args: np.ndarray,
    nq: int,
    nqy: int,
    wm: np.ndarray,
    wc: np.ndarray,
    c: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Measurement update (eqs. (57)-(62)): ``(x, P, y) -> (x_post, P_post, nu, S, repairs)``.

    ``y`` (ny,) begins with ``nqy`` quaternion blocks; ``R`` (my, my) with ``my = ny - nqy``.
    Returns the posterior, the innovation ``nu = y ⊖ y_hat`` (my,) and its covariance
    ``S = P_yy`` (my, my), for gating and consistency checks. Every component is used: one
    group, always present, no gate. Runs compiled when ``h`` is a numba function.
    """
    my = R.shape[0]
    step = ukf_update_gated if is_compiled(h) else python_version(ukf_update_gated)
    xp, Pp, nu, S, _, _, repairs = step(x, P, y, R, h, args, nq, nqy, wm, wc, c, np.zeros(my, dtype=np.int64),
                                        np.ones(1, dtype=np.bool_), np.full(1, np.inf))
    return xp, Pp, nu, S, repairs
