"""The hand-written dense kernels of the filter cores against LAPACK (through NumPy)."""

from __future__ import annotations

import numpy as np
import pytest

from qukf.filters.linalg import cholesky_into, lu_solve_into, symmetric_sum_into

# Both sides are backward stable; for the well-conditioned matrices below they agree to a
# few ulps of the largest entry.
LAPACK_TOL = 1e-12
# Sizes across the four-row unrolling of the Cholesky kernel (remainders 0..3) and past 18.
SIZES = (1, 2, 3, 4, 5, 6, 7, 8, 9, 17, 18, 19, 25)


def spd(rng: np.random.Generator, n: int) -> np.ndarray:
    M = rng.normal(size=(n, 2 * n + 3))
    return M @ M.T / (2 * n + 3) + 0.1 * np.eye(n)


@pytest.mark.parametrize("n", SIZES)
def test_cholesky_equals_lapack(rng: np.random.Generator, n: int) -> None:
    A = spd(rng, n)
    A_upper_garbage = A.copy()
    A_upper_garbage[np.triu_indices(n, 1)] = np.nan  # only the lower triangle is read
    L = np.full((n, n), 7.0)
    assert cholesky_into(A_upper_garbage, L)
    np.testing.assert_allclose(L, np.linalg.cholesky(A), rtol=0, atol=LAPACK_TOL)
    assert np.all(np.triu(L, 1) == 0.0)
    np.testing.assert_allclose(L @ L.T, A, rtol=0, atol=LAPACK_TOL)


@pytest.mark.parametrize("n", (1, 5, 18))
def test_cholesky_refuses_what_is_not_positive_definite(rng: np.random.Generator, n: int) -> None:
    A = spd(rng, n)
    w, V = np.linalg.eigh(A)
    w[0] = -1e-3
    L = np.empty((n, n))
    assert not cholesky_into((V * w) @ V.T, L)
    B = A.copy()
    B[n - 1, n - 1] = np.nan
    assert not cholesky_into(B, L)


@pytest.mark.parametrize("n", (1, 3, 9, 18))
def test_lu_solve_equals_lapack(rng: np.random.Generator, n: int) -> None:
    A = rng.normal(size=(n, n)) + 3.0 * np.eye(n)
    B = rng.normal(size=(n, 18))
    Z = B.copy()
    assert lu_solve_into(A.copy(), Z)
    np.testing.assert_allclose(Z, np.linalg.solve(A, B), rtol=0, atol=LAPACK_TOL)
    assert not lu_solve_into(np.zeros((n, n)), B.copy())


def test_symmetric_sum(rng: np.random.Generator) -> None:
    A, B = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
    out = np.empty((6, 6))
    symmetric_sum_into(A, B, -1.0, out)
    C = A - B
    np.testing.assert_array_equal(out, out.T)
    np.testing.assert_allclose(out, 0.5 * (C + C.T), rtol=0, atol=1e-15)


def _sparse_map(rng: np.random.Generator, k: int, n: int, share: float) -> np.ndarray:
    """A (k, n) map with about ``share`` of its entries nonzero (and -0.0 among its zeros)."""
    W = rng.normal(size=(k, n)) * (rng.random((k, n)) < share)
    W[W == 0.0] = -0.0 if k % 2 else 0.0
    return W


@pytest.mark.parametrize(("k", "n", "share"), [(18, 18, 0.2), (18, 18, 0.3), (9, 18, 0.06), (6, 19, 0.5),
                                               (18, 18, 1.0), (3, 5, 0.0)])
def test_congruence_sum_is_the_symmetrised_w_p_wt_plus_b_by_either_path(rng: np.random.Generator, k: int, n: int,
                                                                        share: float) -> None:
    from qukf.filters.linalg import SPARSE_SHARE_MAX, congruence_sum_into

    W, P, B = _sparse_map(rng, k, n, share), spd(rng, n), spd(rng, k)
    T, out = np.full((k, n), np.nan), np.full((k, k), np.nan)
    congruence_sum_into(W, P, B, T, out)
    scale = float(np.abs(W).max(initial=1.0)) ** 2 * float(np.abs(P).max()) + float(np.abs(B).max())
    np.testing.assert_allclose(T, W @ P, rtol=0, atol=LAPACK_TOL * scale)
    np.testing.assert_allclose(out, W @ P @ W.T + B, rtol=0, atol=LAPACK_TOL * scale)
    np.testing.assert_array_equal(out, out.T)
    if np.count_nonzero(W) <= SPARSE_SHARE_MAX * k * n:  # the sparse path: its sums written out
        expected = np.empty((k, k))
        for j in range(k):
            for i in range(j + 1):  # the lower triangle, in the order of b, then mirrored
                c = 0.0
                for b in range(n):
                    if W[j, b] != 0.0:
                        c += T[i, b] * W[j, b]
                expected[j, i] = expected[i, j] = c + B[j, i]
        np.testing.assert_array_equal(out, expected)
        written = np.zeros((k, n))  # T as rows_product_into writes it: the rows of P, in order
        for i in range(k):
            for a in range(n):
                if W[i, a] != 0.0:
                    written[i] += W[i, a] * P[a]
        np.testing.assert_array_equal(T, written)


def test_congruence_of_a_sparse_map_is_its_sums_written_out(rng: np.random.Generator) -> None:
    from qukf.filters.linalg import congruence_into

    W, P = _sparse_map(rng, 6, 18, 0.2), spd(rng, 18)
    T, out = np.full((6, 18), np.nan), np.full((6, 6), np.nan)
    congruence_into(W, P, T, out)
    np.testing.assert_allclose(T, W @ P, rtol=0, atol=LAPACK_TOL * float(np.abs(W).max()) ** 2)
    written_out = np.zeros((6, 6))
    for i in range(6):
        for j in range(6):
            for b in range(18):
                if W[j, b] != 0.0:
                    written_out[i, j] += T[i, b] * W[j, b]
    np.testing.assert_array_equal(out, written_out)


def test_a_selection_returns_the_selected_entries_exactly(rng: np.random.Generator) -> None:
    from qukf.filters.linalg import congruence_into, congruence_sum_into

    P = spd(rng, 18)
    pick = [3, 0, 17, 9]
    W = np.zeros((4, 18))
    W[np.arange(4), pick] = 1.0
    T, out = np.empty((4, 18)), np.empty((4, 4))
    congruence_into(W, P, T, out)
    np.testing.assert_array_equal(T, P[pick])
    np.testing.assert_array_equal(out, P[np.ix_(pick, pick)])
    congruence_sum_into(W, P, np.zeros((4, 4)), T, out)
    np.testing.assert_array_equal(out, P[np.ix_(pick, pick)])


@pytest.mark.parametrize(("k", "n"), [(1, 1), (3, 18), (9, 18), (6, 24), (18, 18)])
def test_kalman_correction_is_the_gain_applied(rng: np.random.Generator, k: int, n: int) -> None:
    """``dx = K nu`` and ``P - K S K^T`` with ``K = C^T S^-1``, against NumPy's solve; the
    result exactly symmetric, and ``P``'s upper triangle never read."""
    from qukf.filters.linalg import kalman_correction_into

    A = spd(rng, n + k)  # a joint covariance of state and measurement: S and C consistent with P
    P, C, S = A[:n, :n], A[n:, :n], A[n:, n:]
    nu = rng.normal(size=k)
    K = np.linalg.solve(S, C).T
    P_upper_garbage = P.copy()
    P_upper_garbage[np.triu_indices(n, 1)] = np.nan
    dx, P_out = np.full(n, np.nan), np.full((n, n), np.nan)
    assert kalman_correction_into(P_upper_garbage, S.copy(), C.copy(), nu.copy(), dx, P_out)
    scale = float(np.abs(A).max())
    np.testing.assert_allclose(dx, K @ nu, rtol=0, atol=LAPACK_TOL * scale * float(np.abs(nu).max()))
    np.testing.assert_allclose(P_out, P - K @ S @ K.T, rtol=0, atol=LAPACK_TOL * scale)
    np.testing.assert_array_equal(P_out, P_out.T)
    assert np.all(np.linalg.eigvalsh(P_out) > 0.0)  # a conditional covariance of a positive-definite joint one


def test_kalman_correction_refuses_an_s_that_is_not_positive_definite(rng: np.random.Generator) -> None:
    from qukf.filters.linalg import kalman_correction_into

    P, C = spd(rng, 6), rng.normal(size=(3, 6))
    S = spd(rng, 3)
    w, V = np.linalg.eigh(S)
    w[0] = -1e-6
    dx, P_out = np.full(6, np.nan), np.full((6, 6), np.nan)
    assert not kalman_correction_into(P, (V * w) @ V.T, C.copy(), np.ones(3), dx, P_out)
    assert np.all(np.isnan(dx)) and np.all(np.isnan(P_out))  # nothing written


def test_cholesky_in_place_equals_the_factor_into_another_array(rng: np.random.Generator) -> None:
    for n in (1, 4, 9, 18):
        A = spd(rng, n)
        L = np.empty((n, n))
        assert cholesky_into(A, L)
        B = A.copy()
        assert cholesky_into(B, B)
        np.testing.assert_array_equal(B, L)
