"""The unscented Kalman filter on quaternion-block states, as pure step functions.

``ukf_predict(x, P, ...) -> (x, P)`` and ``ukf_update(x, P, ...) -> (x, P, innovation, S)``
implement SPEC §7, the paper's eqs. (48)-(62), for any state made of ``nq`` unit-quaternion
blocks followed by Euclidean numbers (see :mod:`qukf.filters.manifold`). They know nothing of
the model: it enters as two functions,

* ``f(x, u, args, out)``: writes the state after one step into ``out`` (nx,);
* ``h(x, args, out)``: writes the predicted measurement into ``out`` (ny,),

and the manifold enters only through ⊕, ⊖ and the weighted mean.

These functions are compiled by numba when ``f`` and ``h`` are numba functions; with plain
Python ``f`` and ``h`` the very same source runs through :func:`qukf._jit.python_version`.

Two choices differ from the paper's Algorithm 1 and are deliberate (SPEC §7):

* the measurement step draws its sigma points afresh from the predicted ``(x, P)``, which
  includes ``Q``; then a linear-Gaussian model gives exactly the Kalman filter;
* the constant ``1`` the paper appends to the state (N = 20) is not part of the state: it has
  zero variance and would make the covariance singular.
"""

from __future__ import annotations

import math

import numpy as np

from qukf._jit import jit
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
def sigma_points(x: np.ndarray, P: np.ndarray, nq: int, c: float, X: np.ndarray) -> None:
    """The ``2n + 1`` sigma points (eqs. (48)-(50)) written into ``X`` (2n+1, nx).

    ``X[0] = x``, ``X[1+j] = x ⊕ s_j``, ``X[1+n+j] = x ⊕ (-s_j)``, with ``s_j`` the columns of
    ``sqrt(c) chol(P)``. ``P`` must be symmetric positive definite.
    """
    n = P.shape[0]
    L = np.linalg.cholesky(P)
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


@jit
def weighted_outer(A: np.ndarray, B: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``sum_i w_i A_i B_i^T`` over the rows of ``A`` (m, a) and ``B`` (m, b): (a, b)."""
    Aw = A.T * w  # (a, m); each column scaled by its weight
    return Aw @ B


@jit
def symmetrize(P: np.ndarray) -> np.ndarray:
    """``(P + P^T) / 2``: removes the round-off asymmetry that would make Cholesky fail."""
    return 0.5 * (P + P.T)


@jit
def ukf_predict(
    x: np.ndarray,
    P: np.ndarray,
    u: np.ndarray,
    Q: np.ndarray,
    f,
    args: np.ndarray,
    nq: int,
    wm: np.ndarray,
    wc: np.ndarray,
    c: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Time update (eqs. (51), (54)-(56)): ``(x, P) -> (x_pred, P_pred)``.

    ``x`` (nx,), ``P`` (n, n) error-state covariance, ``u`` input passed to ``f``, ``Q`` (n, n)
    process noise for this step, ``args`` model parameters passed to ``f``.
    """
    n = P.shape[0]
    nx = x.shape[0]
    m = 2 * n + 1
    X = np.empty((m, nx))
    sigma_points(x, P, nq, c, X)
    Xp = np.empty((m, nx))
    for i in range(m):
        f(X[i], u, args, Xp[i])
    xm = np.empty(nx)
    state_mean(Xp, wm, nq, xm)
    D = np.empty((m, n))
    for i in range(m):
        state_boxminus(Xp[i], xm, nq, D[i])
    Pp = weighted_outer(D, D, wc) + Q
    return xm, symmetrize(Pp)


@jit
def ukf_update(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    R: np.ndarray,
    h,
    args: np.ndarray,
    nq: int,
    nqy: int,
    wm: np.ndarray,
    wc: np.ndarray,
    c: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Measurement update (eqs. (57)-(62)): ``(x, P, y) -> (x_post, P_post, nu, S)``.

    ``y`` (ny,) begins with ``nqy`` quaternion blocks; ``R`` (my, my) with ``my = ny - nqy``.
    Returns the posterior, the innovation ``nu = y ⊖ y_hat`` (my,) and its covariance
    ``S = P_yy`` (my, my), for gating and consistency checks.
    """
    n = P.shape[0]
    nx = x.shape[0]
    ny = y.shape[0]
    my = ny - nqy
    m = 2 * n + 1
    X = np.empty((m, nx))
    sigma_points(x, P, nq, c, X)
    Y = np.empty((m, ny))
    for i in range(m):
        h(X[i], args, Y[i])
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
    # K = Pxy S^-1, computed as a solve with the symmetric S rather than an explicit inverse.
    K = np.linalg.solve(S, Pxy.T).T
    x_post = np.empty(nx)
    state_boxplus(x, K @ nu, nq, x_post)
    P_post = symmetrize(P - K @ S @ K.T)
    return x_post, P_post, nu, S
