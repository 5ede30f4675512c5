"""States made of unit-quaternion blocks followed by Euclidean numbers, and their ⊕ / ⊖ / mean.

A state ``x`` with ``nq`` quaternions and ``ne`` Euclidean components is stored flat:
``x = [q_1 (4), ..., q_nq (4), e (ne)]``, ``nx = 4 nq + ne``. Its error state (the tangent
space, where covariances live) is ``[phi_1 (3), ..., phi_nq (3), de (ne)]``,
``n = 3 nq + ne``. The filters touch the manifold only through the three functions here,
which apply eqs. (12)-(14) blockwise and ``+``, ``-``, the weighted sum on the rest.
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit
from qukf.quaternion._kernels import boxminus4, boxplus4, weighted_mean_into


@jit
def state_boxplus(x: np.ndarray, dx: np.ndarray, nq: int, out: np.ndarray) -> None:
    """``out = x ⊕ dx`` (eq. (62)): quaternion blocks by eq. (12), the rest by ``+``.

    The blocks go through the scalar kernels with indices, not through slices: a view per
    block would cost more than its arithmetic.
    """
    for b in range(nq):
        i, e = 4 * b, 3 * b
        w, qx, qy, qz = boxplus4(x[i], x[i + 1], x[i + 2], x[i + 3], dx[e], dx[e + 1], dx[e + 2])
        out[i] = w
        out[i + 1] = qx
        out[i + 2] = qy
        out[i + 3] = qz
    o, e = 4 * nq, 3 * nq
    for j in range(x.shape[0] - o):
        out[o + j] = x[o + j] + dx[e + j]


@jit
def state_boxminus(x1: np.ndarray, x2: np.ndarray, nq: int, out: np.ndarray) -> None:
    """``out = x1 ⊖ x2`` (eqs. (56), (61)): quaternion blocks by eq. (13), the rest by ``-``."""
    for b in range(nq):
        i, e = 4 * b, 3 * b
        px, py, pz = boxminus4(x1[i], x1[i + 1], x1[i + 2], x1[i + 3], x2[i], x2[i + 1], x2[i + 2], x2[i + 3])
        out[e] = px
        out[e + 1] = py
        out[e + 2] = pz
    o, e = 4 * nq, 3 * nq
    for j in range(x1.shape[0] - o):
        out[e + j] = x1[o + j] - x2[o + j]


# The row-wise forms below are what the sigma-point loops call: one call for all the rows, with
# indices into the 2-D arrays, where a call per row would build two array views per row (in
# numba a view costs more than a 19-number ⊖). They compute exactly what the forms above do.


@jit
def rows_boxplus(x: np.ndarray, D: np.ndarray, nq: int, out: np.ndarray) -> None:
    """``out[i] = x ⊕ D[i]`` for every row: ``x`` (nx,), ``D`` (m, n), ``out`` (m, nx)."""
    o, e = 4 * nq, 3 * nq
    ne = x.shape[0] - o
    for r in range(D.shape[0]):
        for b in range(nq):
            i, k = 4 * b, 3 * b
            w, qx, qy, qz = boxplus4(x[i], x[i + 1], x[i + 2], x[i + 3], D[r, k], D[r, k + 1], D[r, k + 2])
            out[r, i] = w
            out[r, i + 1] = qx
            out[r, i + 2] = qy
            out[r, i + 3] = qz
        for j in range(ne):
            out[r, o + j] = x[o + j] + D[r, e + j]


@jit
def rows_boxminus(X: np.ndarray, x: np.ndarray, nq: int, out: np.ndarray) -> None:
    """``out[i] = X[i] ⊖ x`` for every row: ``X`` (m, nx), ``x`` (nx,), ``out`` (m, n)."""
    o, e = 4 * nq, 3 * nq
    ne = x.shape[0] - o
    for r in range(X.shape[0]):
        for b in range(nq):
            i, k = 4 * b, 3 * b
            px, py, pz = boxminus4(X[r, i], X[r, i + 1], X[r, i + 2], X[r, i + 3], x[i], x[i + 1], x[i + 2],
                                   x[i + 3])
            out[r, k] = px
            out[r, k + 1] = py
            out[r, k + 2] = pz
        for j in range(ne):
            out[r, e + j] = X[r, o + j] - x[o + j]


@jit
def state_mean(X: np.ndarray, wm: np.ndarray, nq: int, out: np.ndarray) -> None:
    """Weighted mean of the rows of ``X`` (m, nx) (eqs. (54)-(55)).

    Quaternion blocks by the eigenvector method of eq. (14), the rest as ``sum_i wm_i X_i``.
    """
    for b in range(nq):
        weighted_mean_into(X[:, 4 * b : 4 * b + 4], wm, out[4 * b : 4 * b + 4])
    # Row by row (an axpy along each contiguous row, which vectorises): each component is still
    # summed over i = 0, 1, ... in order, so the result is that of the plain loop, bit for bit.
    nx = X.shape[1]
    for j in range(4 * nq, nx):
        out[j] = 0.0
    for i in range(X.shape[0]):
        wi = wm[i]
        for j in range(4 * nq, nx):
            out[j] += wi * X[i, j]
