"""Unit-quaternion algebra, vectorised over leading axes.

Conventions (fixed everywhere in qukf):

* scalar first: ``q = [w, x, y, z]``; Hamilton product (paper eq. (8));
* ``q_wb`` rotates body vectors into the world: ``v_w = to_matrix(q_wb) @ v_b``;
* rotation vectors ``p = angle * axis`` in radians, the shortest one (``|p| <= pi``);
* the manifold operators are a left (global) perturbation (eqs. (12)-(13)):
  ``boxplus(q, p) = from_rotvec(p) ⊗ q`` and ``boxminus(q1, q2) = to_rotvec(q1 ⊗ q2^-1)``.

Every function accepts arrays of shape ``(..., 4)``, ``(..., 3)`` or ``(..., 3, 3)``,
broadcasts the leading axes of its arguments, and returns float64 arrays. All of them are
free of NaN at the identity and at zero rotation. They loop, compiled, over the compiled
scalar kernels of :mod:`qukf.quaternion._kernels`, the same kernels the filters use.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import jit
from qukf.quaternion._kernels import (
    SMALL_ANGLE_RAD,
    SMALL_TAN_HALF_ANGLE_SQ,
    boxminus_into,
    boxplus_into,
    exp3,
    from_matrix_into,
    log4,
    mul4,
    to_matrix_into,
    weighted_mean_into,
)

__all__ = [
    "SMALL_ANGLE_RAD",
    "SMALL_TAN_HALF_ANGLE_SQ",
    "boxminus",
    "boxplus",
    "conjugate",
    "from_matrix",
    "from_rotvec",
    "identity",
    "multiply",
    "normalize",
    "to_matrix",
    "to_rotvec",
    "weighted_mean",
]

Array = NDArray[np.float64]


def _arr(a: ArrayLike, name: str, tail: tuple[int, ...]) -> Array:
    """``a`` as float64, checked to end in the axes ``tail``; the error names the argument."""
    out = np.asarray(a, dtype=np.float64)
    if out.ndim < len(tail) or out.shape[out.ndim - len(tail) :] != tail:
        raise ValueError(f"{name} must have shape (..., {', '.join(map(str, tail))}), got {out.shape}")
    return out


def _flat(arrays: list[Array], tails: list[tuple[int, ...]]) -> tuple[tuple[int, ...], list[Array]]:
    """Broadcast the leading axes and flatten them to one axis (C-contiguous copies)."""
    lead = np.broadcast_shapes(*(a.shape[: a.ndim - len(t)] for a, t in zip(arrays, tails, strict=True)))
    flats = [
        np.ascontiguousarray(np.broadcast_to(a, lead + t)).reshape((-1,) + t)
        for a, t in zip(arrays, tails, strict=True)
    ]
    return lead, flats


@jit
def _multiply_batch(p: Array, q: Array, out: Array) -> None:
    for i in range(p.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = mul4(
            p[i, 0], p[i, 1], p[i, 2], p[i, 3], q[i, 0], q[i, 1], q[i, 2], q[i, 3]
        )


@jit
def _exp_batch(v: Array, out: Array) -> None:
    for i in range(v.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = exp3(v[i, 0], v[i, 1], v[i, 2])


@jit
def _log_batch(q: Array, out: Array) -> None:
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = log4(q[i, 0], q[i, 1], q[i, 2], q[i, 3])


@jit
def _boxplus_batch(q: Array, v: Array, out: Array) -> None:
    for i in range(q.shape[0]):
        boxplus_into(q[i], v[i], out[i])


@jit
def _boxminus_batch(q1: Array, q2: Array, out: Array) -> None:
    for i in range(q1.shape[0]):
        boxminus_into(q1[i], q2[i], out[i])


@jit
def _to_matrix_batch(q: Array, out: Array) -> None:
    for i in range(q.shape[0]):
        to_matrix_into(q[i], out[i])


@jit
def _from_matrix_batch(R: Array, out: Array) -> None:
    for i in range(R.shape[0]):
        from_matrix_into(R[i], out[i])


def identity(shape: tuple[int, ...] = ()) -> Array:
    """Identity quaternions ``[1, 0, 0, 0]`` of shape ``shape + (4,)``."""
    out = np.zeros(shape + (4,))
    out[..., 0] = 1.0
    return out


def multiply(p: ArrayLike, q: ArrayLike) -> Array:
    """Hamilton product ``p ⊗ q`` (eq. (8)); ``(..., 4), (..., 4) -> (..., 4)``."""
    lead, (pf, qf) = _flat([_arr(p, "p", (4,)), _arr(q, "q", (4,))], [(4,), (4,)])
    out = np.empty_like(pf)
    _multiply_batch(pf, qf, out)
    return out.reshape(lead + (4,))


def conjugate(q: ArrayLike) -> Array:
    """``q^*  = [w, -x, -y, -z]``, the inverse of a unit quaternion; ``(..., 4)``."""
    out = _arr(q, "q", (4,)).copy()
    out[..., 1:] *= -1.0
    return out


def normalize(q: ArrayLike) -> Array:
    """``q / |q|``; ``(..., 4)``. Raises ``ValueError`` for a zero quaternion."""
    qa = _arr(q, "q", (4,))
    n = np.linalg.norm(qa, axis=-1, keepdims=True)
    if np.any(n == 0.0) or not np.all(np.isfinite(n)):
        raise ValueError("q must be finite and nonzero to be normalised")
    return qa / n


def to_matrix(q: ArrayLike) -> Array:
    """Body-to-world rotation matrix of a unit ``q`` (second line of eq. (9)); ``(..., 3, 3)``."""
    lead, (qf,) = _flat([_arr(q, "q", (4,))], [(4,)])
    out = np.empty((qf.shape[0], 3, 3))
    _to_matrix_batch(qf, out)
    return out.reshape(lead + (3, 3))


def from_matrix(R: ArrayLike) -> Array:
    """Unit quaternion (``w >= 0``) of a rotation matrix, by Shepperd's method; ``(..., 4)``.

    Never divides by ``4 w`` as eq. (10) does, so it is exact near 180-degree rotations.
    """
    lead, (Rf,) = _flat([_arr(R, "R", (3, 3))], [(3, 3)])
    out = np.empty((Rf.shape[0], 4))
    _from_matrix_batch(Rf, out)
    return out.reshape(lead + (4,))


def from_rotvec(v: ArrayLike) -> Array:
    """Exponential map: rotation vector (rad) to unit quaternion; ``(..., 3) -> (..., 4)``."""
    lead, (vf,) = _flat([_arr(v, "v", (3,))], [(3,)])
    out = np.empty((vf.shape[0], 4))
    _exp_batch(vf, out)
    return out.reshape(lead + (4,))


def to_rotvec(q: ArrayLike) -> Array:
    """Logarithm map: the shortest rotation vector (rad, ``|v| <= pi``); ``(..., 4) -> (..., 3)``."""
    lead, (qf,) = _flat([_arr(q, "q", (4,))], [(4,)])
    out = np.empty((qf.shape[0], 3))
    _log_batch(qf, out)
    return out.reshape(lead + (3,))


def boxplus(q: ArrayLike, v: ArrayLike) -> Array:
    """``q ⊕ v = from_rotvec(v) ⊗ q`` (eq. (12)), a world-frame perturbation; ``(..., 4)``."""
    lead, (qf, vf) = _flat([_arr(q, "q", (4,)), _arr(v, "v", (3,))], [(4,), (3,)])
    out = np.empty((qf.shape[0], 4))
    _boxplus_batch(qf, vf, out)
    return out.reshape(lead + (4,))


def boxminus(q1: ArrayLike, q2: ArrayLike) -> Array:
    """``q1 ⊖ q2 = to_rotvec(q1 ⊗ q2^-1)`` (eq. (13)), rad; ``(..., 3)``. Sign-independent."""
    lead, (af, bf) = _flat([_arr(q1, "q1", (4,)), _arr(q2, "q2", (4,))], [(4,), (4,)])
    out = np.empty((af.shape[0], 3))
    _boxminus_batch(af, bf, out)
    return out.reshape(lead + (3,))


def weighted_mean(qs: ArrayLike, weights: ArrayLike) -> Array:
    """Weighted mean of unit quaternions (eq. (14)), Markley's eigenvector method.

    ``qs``: ``(..., m, 4)``; ``weights``: ``(m,)`` or ``(..., m)``; returns ``(..., 4)``, the
    sign chosen so that ``mean . qs[..., 0, :] >= 0``. Insensitive to the sign of each input.
    """
    qa = _arr(qs, "qs", (4,))
    if qa.ndim < 2 or qa.shape[-2] == 0:
        raise ValueError(f"qs must have shape (..., m, 4) with m >= 1, got {qa.shape}")
    m = qa.shape[-2]
    wa = np.asarray(weights, dtype=np.float64)
    if wa.ndim < 1 or wa.shape[-1] != m:
        raise ValueError(f"weights must have shape (..., {m}) to match qs, got {wa.shape}")
    lead = np.broadcast_shapes(qa.shape[:-2], wa.shape[:-1])
    qf = np.ascontiguousarray(np.broadcast_to(qa, lead + (m, 4))).reshape(-1, m, 4)
    wf = np.ascontiguousarray(np.broadcast_to(wa, lead + (m,))).reshape(-1, m)
    out = np.empty((qf.shape[0], 4))
    _weighted_mean_batch(qf, wf, out)
    return out.reshape(lead + (4,))


@jit
def _weighted_mean_batch(qs: Array, w: Array, out: Array) -> None:
    for i in range(qs.shape[0]):
        weighted_mean_into(qs[i], w[i], out[i])
