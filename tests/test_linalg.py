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
