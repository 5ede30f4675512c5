"""Small dense linear algebra for the filter cores, written into caller-provided arrays.

The filters work on matrices of a few tens of rows (18 x 18 covariances, 9 x 9 innovation
covariances, 37 sigma points). At that size LAPACK through numba costs more in copies,
workspace allocation and call overhead than in arithmetic, so the factorisations and solves
are written out here; they allocate nothing. Matrix products, where BLAS wins already at
this size, go to ``np.dot`` with an ``out`` array (see :func:`scale_rows_into`), but for the
products with a sparse map (a Jacobian, a selection of states), which skip its zeros
(:func:`congruence_into`, :func:`congruence_sum_into`).

Conventions: ``*_into`` functions write their result into their last arguments and never
allocate; inputs are not modified unless the docstring says "in place". Loops are ordered so
that the innermost one runs along a contiguous row and is an ``axpy`` (``y += a x``), which
LLVM vectorises without reassociating any sum, so compiled and plain results agree to
round-off.
"""

from __future__ import annotations

import math

import numpy as np

from qukf._jit import jit, jit_inline


@jit
def cholesky_into(A: np.ndarray, L: np.ndarray) -> bool:
    """Lower Cholesky factor of the symmetric ``A`` (n, n) into ``L`` (n, n); True on success.

    Reads only the lower triangle of ``A`` (as LAPACK's ``potrf('L')`` does) and zeroes the
    strict upper triangle of ``L``. Fails (returns False, ``L`` partly written) when a pivot
    is not positive or is NaN: the matrix is not numerically positive definite. ``L`` may be
    ``A`` itself (in place): column ``j`` reads ``A``'s entries at or below row ``j`` of that
    column, which no earlier column wrote.

    Left-looking: each entry is a dot product over ``k = 0 .. j-1`` in that order. Its rows
    are done four at a time, four independent sums in flight instead of one chain of
    dependent additions (a third faster at n = 18, and the same sums, bit for bit).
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
        i = j + 1
        while i + 3 < n:
            t0, t1, t2, t3 = A[i, j], A[i + 1, j], A[i + 2, j], A[i + 3, j]
            for k in range(j):
                ljk = L[j, k]
                t0 -= L[i, k] * ljk
                t1 -= L[i + 1, k] * ljk
                t2 -= L[i + 2, k] * ljk
                t3 -= L[i + 3, k] * ljk
            L[i, j] = t0 * inv
            L[i + 1, j] = t1 * inv
            L[i + 2, j] = t2 * inv
            L[i + 3, j] = t3 * inv
            i += 4
        while i < n:
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t * inv
            i += 1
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
def symmetric_sum_into(A: np.ndarray, B: np.ndarray, s: float, out: np.ndarray) -> None:
    """``out = (C + C^T) / 2`` with ``C = A + s B`` (n, n), in one pass; ``out`` may be ``A``.

    The covariance updates ``P + Q`` and ``P - K Pxy^T`` each end with a symmetrisation, which
    removes the round-off asymmetry that would make Cholesky fail; fused, they read each pair
    ``(i, j), (j, i)`` once. ``s`` is ``+1`` or ``-1`` (exact).
    """
    n = A.shape[0]
    for i in range(n):
        out[i, i] = A[i, i] + s * B[i, i]
        for j in range(i + 1, n):
            a = 0.5 * ((A[i, j] + s * B[i, j]) + (A[j, i] + s * B[j, i]))
            out[i, j] = a
            out[j, i] = a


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


@jit_inline
def nonzero_rows(W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows of a sparse map ``W`` (k, n) as lists of their nonzero entries, in the order of
    the columns: ``count`` (k,), and in the first ``count[i]`` places of row ``i`` the columns
    ``cols`` (k, n) and the values ``vals`` (k, n). One pass over ``W``; the products below
    then walk the lists instead of testing every entry again."""
    k, n = W.shape
    count = np.empty(k, np.int64)
    cols = np.empty((k, n), np.int64)
    vals = np.empty((k, n))
    for i in range(k):
        c = 0
        for a in range(n):
            w = W[i, a]
            if w != 0.0:
                cols[i, c] = a
                vals[i, c] = w
                c += 1
        count[i] = c
    return count, cols, vals


@jit
def rows_product_into(count: np.ndarray, cols: np.ndarray, vals: np.ndarray, P: np.ndarray, T: np.ndarray) -> None:
    """``T = W P`` (k, m) for ``P`` (n, m) and ``W`` (k, n) given by its nonzero rows
    (:func:`nonzero_rows`): each row of ``T`` the sum, in the order of the columns of ``W``, of
    the rows of ``P`` that it weights (contiguous ``axpy`` loops)."""
    m = P.shape[1]
    for i in range(count.shape[0]):
        for b in range(m):
            T[i, b] = 0.0
        for p in range(count[i]):
            a, w = cols[i, p], vals[i, p]
            for b in range(m):
                T[i, b] += w * P[a, b]


@jit
def congruence_into(W: np.ndarray, P: np.ndarray, T: np.ndarray, out: np.ndarray) -> None:
    """``out = W P W^T`` (k, k) for ``W`` (k, n) and ``P`` (n, n), with ``T = W P`` (k, n) written
    on the way (scratch, or the product itself for a caller that needs it).

    ``W`` is a sparse map (a covariance of a few states, or of a few mixed; a Jacobian): the
    products skip its zeros (:func:`nonzero_rows`), so ``W P W^T`` costs its nonzeros times
    ``n`` twice, and a ``W`` whose rows pick single states with weight 1 returns ``P``'s entries
    exactly (each sum has one term, added to 0). Both products run over ``W``'s rows: ``T``'s
    rows as sums of ``P``'s (:func:`rows_product_into`), then each column ``j`` of ``out`` as
    the sum over row ``j``'s nonzeros, each sum in the order of ``b``; the entries are those of
    ``sum_b T[i, b] W[j, b]`` written out.
    """
    k = W.shape[0]
    count, cols, vals = nonzero_rows(W)
    rows_product_into(count, cols, vals, P, T)
    for i in range(k):
        for j in range(k):
            out[i, j] = 0.0
    for j in range(k):
        for p in range(count[j]):
            b, w = cols[j, p], vals[j, p]
            for i in range(k):
                out[i, j] += T[i, b] * w


# A map W with at most this share of nonzero entries is applied by skipping its zeros
# (congruence_sum_into), a denser one by BLAS's dense products. Measured on a 2-core AMD EPYC
# (compiled loops, the sparse path on the lower triangle only): random maps, each square one
# plus the identity as an F = I + dt A is, break even at about 0.4 of their entries for
# 18 x 18 (2.64 against 3.06 us at 0.34, 3.24 against 3.12 at 0.43) and 0.3 for 24 x 24 (4.99
# against 4.55 us at 0.33); 9 x 18 ones are quicker sparse up to 0.55 (1.59 against 1.69 us).
SPARSE_SHARE_MAX = 0.3


@jit
def congruence_sum_into(W: np.ndarray, P: np.ndarray, B: np.ndarray, T: np.ndarray, out: np.ndarray) -> None:
    """``out = W P W^T + B`` (k, k), exactly symmetric, for ``W`` (k, n), ``P`` (n, n) and
    ``B`` (k, k) symmetric, and ``T = W P`` (k, n) on the way (a Kalman filter's gain needs it).

    When at most :data:`SPARSE_SHARE_MAX` of ``W``'s entries are nonzero (counted each call: a
    Jacobian's zeros depend on the state), the products skip ``W``'s zeros (an EKF's
    ``F = I + dt A``, an ``H`` that picks states): ``T`` as in :func:`congruence_into`, then
    only the lower triangle, ``out[j, i] = sum_b T[i, b] W[j, b] + B[j, i]`` for ``i <= j``
    over row ``j``'s nonzeros in the order of ``b`` (the entry :func:`congruence_into` writes
    at ``(i, j)``), mirrored into the upper one. The symmetric result needs half the second
    product, and ``B``'s lower triangle only. A denser ``W`` goes to BLAS (``np.dot(W, P, T)``,
    ``np.dot(T, W.T, out)``), then ``out`` is symmetrised with ``B``
    (:func:`symmetric_sum_into`); the two ways agree to round-off.
    """
    k, n = W.shape
    count, cols, vals = nonzero_rows(W)
    nonzero = 0
    for i in range(k):
        nonzero += count[i]
    if nonzero > SPARSE_SHARE_MAX * k * n:
        np.dot(W, P, T)
        np.dot(T, W.T, out)
        symmetric_sum_into(out, B, 1.0, out)
        return
    rows_product_into(count, cols, vals, P, T)
    for j in range(k):
        cj, vj = cols[j], vals[j]
        for i in range(j + 1):
            s = 0.0
            for p in range(count[j]):
                s += T[i, cj[p]] * vj[p]
            s += B[j, i]
            out[j, i] = s
            out[i, j] = s


@jit_inline
def forward_substitute_into(L: np.ndarray, B: np.ndarray, z: np.ndarray) -> None:
    """``B <- L^-1 B`` and ``z <- L^-1 z`` in place, in one pass, for ``L`` (k, k) lower
    triangular (only its lower triangle is read), ``B`` (k, m) (``m`` may be 0) and ``z`` (k,):
    row by row, each row less the rows above it weighted by ``L``, then times ``1 / L[r, r]``
    (contiguous ``axpy`` loops over ``B``'s rows)."""
    k, m = L.shape[0], B.shape[1]
    for r in range(k):
        zr = z[r]
        for c in range(r):
            lrc = L[r, c]
            zr -= lrc * z[c]
            for i in range(m):
                B[r, i] -= lrc * B[c, i]
        inv = 1.0 / L[r, r]
        z[r] = zr * inv
        for i in range(m):
            B[r, i] *= inv


@jit
def kalman_correction_into(P: np.ndarray, S: np.ndarray, C: np.ndarray, nu: np.ndarray, dx: np.ndarray,
                           P_out: np.ndarray) -> bool:
    """The Kalman correction from a measurement's moments, through the Cholesky factor of ``S``.

    ``P`` (n, n) the prior covariance (its lower triangle is read), ``S`` (k, k) the innovation
    covariance, ``C`` (k, n) the cross-covariance transposed (``Pxy^T``; ``H P`` in an EKF),
    ``nu`` (k,) the innovation. Writes ``dx = K nu`` (n,) and ``P_out = P - K S K^T`` (n, n,
    exactly symmetric), with ``K = C^T S^-1``; returns False, with nothing written, when ``S``
    is not numerically positive definite (its factorisation fails). ``S``, ``C`` and ``nu``
    are overwritten (``S``'s lower triangle by its factor ``L``, ``C`` by ``W``, ``nu`` by
    ``z``).

    With ``S = L L^T``, ``W = L^-1 C`` and ``z = L^-1 nu`` (:func:`forward_substitute_into`):
    ``K nu = W^T z`` and ``K S K^T = C^T S^-1 C = W^T W``. So the
    gain is never formed: the factor costs ``k^3 / 6``, the substitution ``k^2 n / 2`` and the
    symmetric ``W^T W`` ``k n^2 / 2`` (its lower triangle, mirrored), where a solve for
    ``K^T`` with partial pivoting and the whole product ``K C`` cost ``k^3 / 3 + k^2 n`` and
    ``k n^2``.
    """
    k, n = C.shape
    if not cholesky_into(S, S):  # in place: column j reads only A's rows >= j, not yet written
        return False
    forward_substitute_into(S, C, nu)
    for i in range(n):
        dx[i] = 0.0
    for r in range(k):
        a = nu[r]
        for i in range(n):
            dx[i] += a * C[r, i]
    for i in range(n):
        for j in range(i + 1):
            P_out[i, j] = P[i, j]
    for r in range(k):
        for i in range(n):
            a = C[r, i]
            for j in range(i + 1):
                P_out[i, j] -= a * C[r, j]
    for i in range(n):
        for j in range(i):
            P_out[j, i] = P_out[i, j]
    return True
