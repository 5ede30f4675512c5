"""Measurement groups, missing groups and chi-square innovation gates.

A measurement's residual dimensions are split into groups (for the transport system:
attitude, position, rate). A group takes part in an update only when it is present and its
normalised innovation squared ``NIS_g = nu_g^T S_gg^-1 nu_g`` passes its gate, the test that
PX4's EKF2 and ArduPilot's EKF3 apply per sensor (their test ratio ``NIS / gate`` <= 1).
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit
from qukf.filters.linalg import cholesky_into, forward_substitute_into


@jit
def gate_groups_into(
    nu: np.ndarray,
    S: np.ndarray,
    groups: np.ndarray,
    present: np.ndarray,
    gates: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    nis: np.ndarray,
    accepted: np.ndarray,
) -> None:
    """Decide which measurement groups an update uses.

    ``nu`` (m,) innovation, ``S`` (m, m) its covariance, ``groups`` (m,) the group (``0..G-1``)
    of each dimension, ``present`` (G,) bool, ``gates`` (G,) NIS thresholds (``inf``: no gate).
    Writes ``nis`` (G,) (NaN where absent) and ``accepted`` (G,) bool. ``A`` (m, m) and
    ``b`` (m, 1) are scratch. ``NIS_g = nu_g^T S_gg^-1 nu_g = |L^-1 nu_g|^2`` comes from the
    Cholesky factor ``L`` of the block ``S_gg`` (a principal block of a positive-definite
    ``S``) and a forward substitution; a block that is not numerically positive definite
    gives NaN, and a NaN NIS never passes a gate.
    """
    m = nu.shape[0]
    for g in range(present.shape[0]):
        nis[g] = np.nan
        accepted[g] = False
        if not present[g]:
            continue
        k = 0
        for i in range(m):
            if groups[i] == g:
                col = 0
                for j in range(i + 1):  # the lower triangle, which the factor reads
                    if groups[j] == g:
                        A[k, col] = S[i, j]
                        col += 1
                b[k, 0] = nu[i]
                k += 1
        Ak = A[:k, :k]
        v = np.nan
        if cholesky_into(Ak, Ak):
            z = b[:k, 0]
            forward_substitute_into(Ak, Ak[:, :0], z)  # z = L^-1 nu_g; no matrix beside it
            v = 0.0
            for r in range(k):
                v += z[r] * z[r]
        nis[g] = v
        accepted[g] = np.isfinite(v) and v <= gates[g]


@jit
def count_used(groups: np.ndarray, accepted: np.ndarray) -> int:
    """The number of residual dimensions whose group is accepted."""
    k = 0
    for j in range(groups.shape[0]):
        if accepted[groups[j]]:
            k += 1
    return k


@jit
def gather_used(M: np.ndarray, groups: np.ndarray, accepted: np.ndarray, out: np.ndarray) -> None:
    """``out[:k, :k] = M[u][:, u]`` with ``u`` the dimensions of the accepted groups, in order."""
    m = groups.shape[0]
    r = 0
    for i in range(m):
        if accepted[groups[i]]:
            c = 0
            for j in range(m):
                if accepted[groups[j]]:
                    out[r, c] = M[i, j]
                    c += 1
            r += 1


@jit
def gather_used_rows(M: np.ndarray, groups: np.ndarray, accepted: np.ndarray, out: np.ndarray) -> None:
    """``out[:k, :] = M[u, :]`` for ``M`` (m, n): the used rows of ``M`` (of a cross-covariance
    ``C`` (n, m), ``M = C.T`` gives its used columns as rows)."""
    r = 0
    for i in range(groups.shape[0]):
        if accepted[groups[i]]:
            for j in range(M.shape[1]):
                out[r, j] = M[i, j]
            r += 1


@jit
def gather_used_vector(v: np.ndarray, groups: np.ndarray, accepted: np.ndarray, out: np.ndarray) -> None:
    """``out[:k] = v[u]``."""
    r = 0
    for j in range(groups.shape[0]):
        if accepted[groups[j]]:
            out[r] = v[j]
            r += 1


@jit
def tally_gates(present: np.ndarray, accepted: np.ndarray, rejected: np.ndarray, consecutive: np.ndarray) -> None:
    """Count, in place, each present group that failed its gate: ``rejected`` (G,) in total and
    ``consecutive`` (G,) since that group's last acceptance (reset by an acceptance; an
    absent group keeps its count)."""
    for g in range(present.shape[0]):
        if present[g] and not accepted[g]:
            rejected[g] += 1
            consecutive[g] += 1
        elif accepted[g]:
            consecutive[g] = 0
