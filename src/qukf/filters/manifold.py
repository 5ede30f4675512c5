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
from qukf.quaternion._kernels import boxminus_into, boxplus_into, weighted_mean_into


@jit
def error_dim(nx: int, nq: int) -> int:
    """Error-state dimension ``n = nx - nq`` of a state with ``nq`` quaternion blocks."""
    return nx - nq


@jit
def state_boxplus(x: np.ndarray, dx: np.ndarray, nq: int, out: np.ndarray) -> None:
    """``out = x ⊕ dx`` (eq. (62)): quaternion blocks by eq. (12), the rest by ``+``."""
    for b in range(nq):
        boxplus_into(x[4 * b : 4 * b + 4], dx[3 * b : 3 * b + 3], out[4 * b : 4 * b + 4])
    for j in range(x.shape[0] - 4 * nq):
        out[4 * nq + j] = x[4 * nq + j] + dx[3 * nq + j]


@jit
def state_boxminus(x1: np.ndarray, x2: np.ndarray, nq: int, out: np.ndarray) -> None:
    """``out = x1 ⊖ x2`` (eqs. (56), (61)): quaternion blocks by eq. (13), the rest by ``-``."""
    for b in range(nq):
        boxminus_into(x1[4 * b : 4 * b + 4], x2[4 * b : 4 * b + 4], out[3 * b : 3 * b + 3])
    for j in range(x1.shape[0] - 4 * nq):
        out[3 * nq + j] = x1[4 * nq + j] - x2[4 * nq + j]


@jit
def state_mean(X: np.ndarray, wm: np.ndarray, nq: int, out: np.ndarray) -> None:
    """Weighted mean of the rows of ``X`` (m, nx) (eqs. (54)-(55)).

    Quaternion blocks by the eigenvector method (14), the rest as ``sum_i wm_i X_i``.
    """
    m = X.shape[0]
    for b in range(nq):
        weighted_mean_into(X[:, 4 * b : 4 * b + 4], wm, out[4 * b : 4 * b + 4])
    for j in range(4 * nq, X.shape[1]):
        s = 0.0
        for i in range(m):
            s += wm[i] * X[i, j]
        out[j] = s
