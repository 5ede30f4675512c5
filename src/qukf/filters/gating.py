"""Measurement groups, missing groups and chi-square innovation gates (SPEC §10).

A measurement's residual dimensions are split into groups (for the transport system:
attitude, position, rate). A group takes part in an update only when it is present and its
normalised innovation squared ``NIS_g = nu_g^T S_gg^-1 nu_g`` passes its gate, the test that
PX4's EKF2 and ArduPilot's EKF3 apply per sensor (their test ratio ``NIS / gate`` <= 1).
"""

from __future__ import annotations

import numpy as np

from qukf._jit import jit


@jit
def gate_groups(
    nu: np.ndarray, S: np.ndarray, groups: np.ndarray, present: np.ndarray, gates: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decide which residual dimensions an update uses.

    ``nu`` (m,) innovation, ``S`` (m, m) its covariance, ``groups`` (m,) the group (``0..G-1``)
    of each dimension, ``present`` (G,) bool, ``gates`` (G,) NIS thresholds (``inf``: no gate).
    Returns ``(nis, accepted, idx)``: ``nis`` (G,) (NaN where absent), ``accepted`` (G,) bool,
    and ``idx`` the indices of the dimensions to use, in order.
    """
    G = present.shape[0]
    nis = np.full(G, np.nan)
    accepted = np.zeros(G, dtype=np.bool_)
    for g in range(G):
        if not present[g]:
            continue
        sel = np.flatnonzero(groups == g)
        nu_g = nu[sel]
        S_g = np.ascontiguousarray(S[sel][:, sel])
        v = nu_g @ np.linalg.solve(S_g, nu_g)
        nis[g] = v
        accepted[g] = np.isfinite(v) and v <= gates[g]
    m = nu.shape[0]
    use = np.zeros(m, dtype=np.bool_)
    for j in range(m):
        use[j] = accepted[groups[j]]
    return nis, accepted, np.flatnonzero(use)


@jit
def take(M: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``M[rows][:, cols]`` as a contiguous array (numba lacks fancy indexing on two axes)."""
    out = np.empty((rows.shape[0], cols.shape[0]))
    for i in range(rows.shape[0]):
        for j in range(cols.shape[0]):
            out[i, j] = M[rows[i], cols[j]]
    return out
