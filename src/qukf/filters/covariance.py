"""Covariance health, shared by the UKF and EKF cores.

Every covariance a step returns is symmetrised. One that fails its Cholesky factorisation is
repaired by a documented strategy, symmetrise and then floor the eigenvalues, and the repair
is counted; a ``LinAlgError`` never reaches the user.
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit
from qukf.filters.linalg import cholesky_into

# A covariance that fails Cholesky has its eigenvalues floored at this fraction of its largest
# one (and at least EIGENVALUE_FLOOR_ABS): it keeps P's orientation and scale while making it
# safely positive definite (a condition number of at most 1e12).
EIGENVALUE_FLOOR_REL = 1e-12
EIGENVALUE_FLOOR_ABS = 1e-15


@jit
def symmetrize(P: np.ndarray) -> np.ndarray:
    """``(P + P^T) / 2``: removes the round-off asymmetry that would make Cholesky fail."""
    return 0.5 * (P + P.T)


@jit
def _scaled_identity_into(P: np.ndarray) -> None:
    """``P <- s I`` with ``s`` the largest finite diagonal entry of ``P`` (at least 1)."""
    n = P.shape[0]
    scale = 1.0
    for i in range(n):
        if np.isfinite(P[i, i]) and P[i, i] > scale:
            scale = P[i, i]
    for i in range(n):
        for j in range(n):
            P[i, j] = scale if i == j else 0.0


@jit
def repair_covariance(P: np.ndarray) -> np.ndarray:
    """A positive-definite stand-in for a broken ``P``: symmetrise, then floor the eigenvalues.

    Eigenvalues below ``max(EIGENVALUE_FLOOR_REL * lambda_max, EIGENVALUE_FLOOR_ABS)`` are
    raised to that floor. A non-finite ``P`` is beyond repair: it becomes the identity scaled
    by its largest finite diagonal entry (at least 1), which keeps the filter alive and honest
    about its ignorance.
    """
    if not np.all(np.isfinite(P)):
        S = P.copy()
        _scaled_identity_into(S)
        return S
    S = symmetrize(P)
    lam, V = np.linalg.eigh(S)
    floor = max(EIGENVALUE_FLOOR_REL * max(lam[-1], 0.0), EIGENVALUE_FLOOR_ABS)
    lam = np.maximum(lam, floor)
    return symmetrize((V * lam) @ V.T)


@jit
def factor_or_repair(P: np.ndarray, L: np.ndarray) -> int:
    """Factor ``P`` (n, n) into its lower Cholesky factor ``L``, repairing ``P`` in place first
    if the factorisation fails. Returns the number of repairs (0 or 1).

    The repair is :func:`repair_covariance` (the only allocation, on this rare path). Should
    even the repaired matrix fail to factorise (a floor at round-off level), ``P`` becomes
    the identity scaled by its largest finite diagonal entry, which always factorises.
    """
    if cholesky_into(P, L):
        return 0
    P[:, :] = repair_covariance(P)
    if not cholesky_into(P, L):
        _scaled_identity_into(P)
        cholesky_into(P, L)
    return 1


