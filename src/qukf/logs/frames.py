"""NED world / FRD body data into ours (world z up, body FLU): the rotation of pi about x.

Both pairs of frames share the x axis (north / forward) and differ by a half turn about it, so
every vector, in the world or in the body, maps by ``C = diag(1, -1, -1)``:
``(x, y, z) -> (x, -y, -z)``. An attitude ``q_wb`` (body FRD -> world NED) becomes ours by
``R = C R_ned C``, which for the quaternion ``[w, x, y, z]`` (scalar first) is
``[w, x, -y, -z]`` (conjugation by the unit quaternion ``[0, 1, 0, 0]``). Read physically: a
yaw of +30 deg in NED (nose turning east, clockwise seen from above) is a yaw of -30 deg in
ours (about z up); a nose-up pitch is a positive pitch in FRD and a negative one in FLU, still
nose up; a roll stays the same (right wing down is positive in both).

Moments follow the same map (the half turn is a proper rotation, so cross products are
preserved): a torque ``[Mx, My, Mz]`` about FRD axes is ``[Mx, -My, -Mz]`` about FLU axes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from qukf.logs.core import Array, BoolArray

# A unit quaternion read from a log is rounded (six significant digits in ACSL's text, float32
# in a ULog: norm errors below 1e-4). Farther than this from unit, it is not a rounded unit
# quaternion but a placeholder or garbage (ACSL's motion capture writes all zeros when it
# loses the vehicle), and the sample becomes NaN.
QUAT_NORM_TOL = 0.01
# A quaternion written with all its digits (qukf's own CSV) reads back with a norm within a
# few 1e-16 of 1; the CSV reader leaves quaternions this close to unit as they are, so that
# such a file comes back bit for bit, and divides the others (within QUAT_NORM_TOL) by their
# norm. It is below the estimators' own tolerance (QUATERNION_NORM_TOLERANCE, 1e-6, in
# qukf.filters.base; a test checks the two), so every quaternion a reader passes on is one
# the estimators accept.
QUAT_EXACT_TOL = 1e-9

_FLIP_VEC = np.array([1.0, -1.0, -1.0])
_FLIP_QUAT = np.array([1.0, 1.0, -1.0, -1.0])


def ned_frd_vectors_to_ours(v: ArrayLike) -> Array:
    """(..., 3) vectors in NED (world) or FRD (body) -> the same vectors in ours (world z up,
    body FLU): ``(x, y, z) -> (x, -y, -z)``."""
    out = np.asarray(v, dtype=np.float64)
    if out.shape[-1:] != (3,):
        raise ValueError(f"vectors must have shape (..., 3), got {out.shape}")
    return out * _FLIP_VEC + 0.0  # + 0.0: a flipped 0 reads 0, not -0


def ned_frd_quaternions_to_ours(q: ArrayLike) -> Array:
    """(..., 4) ``q_wb`` (body FRD -> world NED, scalar first) -> ``q_wb`` (body FLU -> world z
    up): ``[w, x, y, z] -> [w, x, -y, -z]``. The norm is left alone (see
    :func:`unit_quaternions_or_nan`)."""
    out = np.asarray(q, dtype=np.float64)
    if out.shape[-1:] != (4,):
        raise ValueError(f"quaternions must have shape (..., 4), got {out.shape}")
    return out * _FLIP_QUAT + 0.0


def quaternion_norm_bad(q: Array) -> BoolArray:
    """(N,) True where the quaternion's norm is farther than :data:`QUAT_NORM_TOL` from 1
    (NaN rows are not counted here: they are NaN already)."""
    norm = np.linalg.norm(q, axis=-1)
    bad: BoolArray = np.abs(norm - 1.0) > QUAT_NORM_TOL
    return bad


def unit_quaternions_or_nan(q: ArrayLike, normalise: bool, unchanged_within: float = 0.0) -> tuple[Array, int]:
    """Rows of ``q`` (N, 4) with a norm within :data:`QUAT_NORM_TOL` of 1, divided by their
    norm if ``normalise`` (but for those whose norm is within ``unchanged_within`` of 1, left
    as they are); the other rows NaN. Returns ``(q, number of rows set to NaN)``."""
    out = np.array(q, dtype=np.float64)
    bad = quaternion_norm_bad(out)
    out[bad] = np.nan
    if normalise:
        norm = np.linalg.norm(out, axis=-1)
        rescale = ~(np.abs(norm - 1.0) <= unchanged_within)  # NaN rows too: they stay NaN
        out[rescale] /= norm[rescale, None]
    return out, int(np.count_nonzero(bad))
