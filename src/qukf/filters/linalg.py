"""Small dense linear algebra for the filter cores, written into caller-provided arrays.

The filters work on matrices of a few tens of rows (18 x 18 covariances, 9 x 9 innovation
covariances, 37 sigma points). At that size LAPACK through numba costs more in copies,
workspace allocation and call overhead than in arithmetic, so the factorisations and solves
are written out here; they allocate nothing. The one product large enough for BLAS to win, the
weighted Gram matrix of the sigma-point residuals (see :func:`scale_rows_into`), calls it
through ``np.dot`` with an ``out`` array.

Conventions: ``*_into`` functions write their result into their last arguments and never
allocate; inputs are not modified unless the docstring says "in place". Loops are ordered so
that the innermost one runs along a contiguous row and is an ``axpy`` (``y += a x``), which
LLVM vectorises without reassociating any sum, so compiled and plain results agree to
round-off.
"""

from __future__ import annotations

import math

import numpy as np

from qukf._jit import jit


@jit
def take_view(ws: np.ndarray, o: int, rows: int, cols: int) -> tuple[np.ndarray, int]:
    """``ws[o : o + rows * cols]`` of a flat workspace as a C-contiguous (rows, cols) view, and
    the offset after it."""
    return ws[o : o + rows * cols].reshape((rows, cols)), o + rows * cols


@jit
def cholesky_into(A: np.ndarray, L: np.ndarray) -> bool:
    """Lower Cholesky factor of the symmetric ``A`` (n, n) into ``L`` (n, n); True on success.

    Reads only the lower triangle of ``A`` (as LAPACK's ``potrf('L')`` does) and zeroes the
    strict upper triangle of ``L``. Fails (returns False, ``L`` partly written) when a pivot
    is not positive or is NaN: the matrix is not numerically positive definite.
    """
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:  # also catches NaN
            return False
        d = math.sqrt(s)
        L[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t * inv
        for i in range(j):
            L[i, j] = 0.0
    return True


@jit
def lu_solve_into(A: np.ndarray, B: np.ndarray) -> bool:
    """Solve ``A Z = B`` in place: ``B`` (k, r) becomes ``Z = A^-1 B``; ``A`` (k, k) is destroyed.

    Gaussian elimination with partial pivoting (rows swapped physically), the method of
    LAPACK's ``gesv`` and ``np.linalg.solve``. Returns False when a pivot is exactly zero
    (``A`` singular; ``B`` is then partly reduced and meaningless).
    """
    k = A.shape[0]
    r = B.shape[1]
    for col in range(k):
        p = col
        big = abs(A[col, col])
        for i in range(col + 1, k):
            a = abs(A[i, col])
            if a > big:
                big, p = a, i
        if big == 0.0:
            return False
        if p != col:
            for j in range(col, k):
                A[col, j], A[p, j] = A[p, j], A[col, j]
            for j in range(r):
                B[col, j], B[p, j] = B[p, j], B[col, j]
        inv = 1.0 / A[col, col]
        for i in range(col + 1, k):
            fac = A[i, col] * inv
            if fac != 0.0:
                for j in range(col + 1, k):
                    A[i, j] -= fac * A[col, j]
                for j in range(r):
                    B[i, j] -= fac * B[col, j]
    for i in range(k - 1, -1, -1):
        for l in range(i + 1, k):
            a = A[i, l]
            if a != 0.0:
                for j in range(r):
                    B[i, j] -= a * B[l, j]
        inv = 1.0 / A[i, i]
        for j in range(r):
            B[i, j] *= inv
    return True


@jit
def symmetrize_inplace(P: np.ndarray) -> None:
    """``P <- (P + P^T) / 2`` in place: removes the round-off asymmetry that would make
    Cholesky fail."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            a = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = a
            P[j, i] = a


@jit
def transpose_into(A: np.ndarray, out: np.ndarray) -> None:
    """``out = A^T``; ``A`` (p, q), ``out`` (q, p)."""
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            out[j, i] = A[i, j]


@jit
def sparse_matmul_into(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """``out = A B`` for ``A`` (p, q), ``B`` (q, r), skipping the zero entries of ``A``.

    Row ``i`` of the product is accumulated as ``sum_k A[i, k] B[k, :]``, one contiguous
    ``axpy`` per nonzero ``A[i, k]``. Exact for any ``A``; fast when ``A`` is sparse, as the
    models' Jacobians are (mostly identity and zero blocks). A zero ``A[i, k]`` contributes
    nothing even where ``B[k, :]`` is not finite (exact arithmetic, not IEEE's ``0 * inf``).
    """
    p, q = A.shape
    r = B.shape[1]
    for i in range(p):
        for j in range(r):
            out[i, j] = 0.0
        for k in range(q):
            a = A[i, k]
            if a != 0.0:
                for j in range(r):
                    out[i, j] += a * B[k, j]


@jit
def sandwich_into(A: np.ndarray, B: np.ndarray, AB: np.ndarray, ABt: np.ndarray, out: np.ndarray) -> None:
    """``out = A B A^T`` for a symmetric ``B`` (q, q) and ``A`` (p, q), skipping zeros of ``A``.

    ``AB`` (p, q) and ``ABt`` (q, p) are scratch. Uses ``A (A B)^T = A B^T A^T``, which is
    ``A B A^T`` because ``B`` is symmetric, so both products run along rows.
    """
    sparse_matmul_into(A, B, AB)
    transpose_into(AB, ABt)
    sparse_matmul_into(A, ABt, out)


@jit
def scale_rows_into(A: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:
    """``out[i, :] = w_i A[i, :]`` for ``A`` (m, a), ``w`` (m,) (weights may be negative).

    With it a weighted sum of outer products ``sum_i w_i A_i B_i^T`` is the single BLAS
    product ``np.dot(out.T, B)`` (written with ``out=``, so nothing is allocated).
    """
    for i in range(A.shape[0]):
        wi = w[i]
        for j in range(A.shape[1]):
            out[i, j] = wi * A[i, j]
