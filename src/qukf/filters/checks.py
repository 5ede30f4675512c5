"""The per-sample input checks of the filter wrappers, compiled.

:class:`~qukf.filters.base.ManifoldFilter` checks every ``u`` and ``y`` before a step. Done
with NumPy calls these checks cost more than a compiled filter step (each ``np.all`` is
microseconds of call overhead); here they run in one compiled pass that reports a status
code, and the wrapper turns a code into the same :class:`~qukf.filters.base.FilterInputError`
(or skipped-sample count) as before. Nothing here raises.

The filters run these checks inside their compiled "checked" steps (``*_checked`` in
:mod:`qukf.filters.ukf_core`, :mod:`qukf.filters.ekf_core` and :mod:`qukf.estimators.steps`):
check, step and gate counting in one call from Python, whose status says what happened.
"""

from __future__ import annotations

import math

import numpy as np

from qukf._jit import jit, jit_inline

# Status codes of the checks, and of the checked steps (which return the number of covariance
# repairs, >= 0, when they ran). BAD_QUATERNION_BLOCK - b names quaternion block b of y. A
# prediction returns NOT_FINITE for a non-finite u and for a finite u under which the
# predicted mean or covariance is not finite (prediction_finite); either way it wrote
# nothing the filter keeps.
MEASUREMENT_OK = 0
NOT_FINITE = -1
MEASUREMENT_NONE_PRESENT = -2
BAD_QUATERNION_BLOCK = -3


def bad_quaternion_block(status: int) -> int:
    """The block ``b`` that the status ``BAD_QUATERNION_BLOCK - b`` names."""
    return BAD_QUATERNION_BLOCK - status


@jit
def all_finite(a: np.ndarray) -> bool:
    """True if every entry of the flat ``a`` is finite."""
    for i in range(a.shape[0]):
        if not np.isfinite(a[i]):
            return False
    return True


@jit
def diagonal_finite(P: np.ndarray) -> bool:
    """True if the diagonal of a predicted covariance ``P`` (n, n) is finite.

    The diagonal suffices. ``P = sum_i w_i D_i D_i^T + Q`` (UKF) or ``F P F^T + Q`` (EKF), with
    ``Q`` finite: an entry ``P_jk`` is non-finite only through a non-finite deviation
    component ``D_ij`` or ``D_ik`` (a Jacobian row ``F_j`` or ``F_k``), which makes ``P_jj`` or
    ``P_kk`` non-finite as well (``inf`` or, where terms cancel, NaN). So ``n`` tests instead
    of ``n^2`` on every prediction.
    """
    for i in range(P.shape[0]):
        if not np.isfinite(P[i, i]):
            return False
    return True


@jit
def prediction_finite(x: np.ndarray, P: np.ndarray) -> bool:
    """True if a predicted mean ``x`` (nx,) and its covariance ``P`` (n, n) are finite
    (:func:`diagonal_finite`): a finite input can still overflow the model (a rotor-speed
    spike of 1e300), and such a prediction must not become the state."""
    return all_finite(x) and diagonal_finite(P)


@jit
def prepare_measurement(y: np.ndarray, present: np.ndarray, y_group: np.ndarray, nqy: int, tol: float,
                        out: np.ndarray) -> int:
    """Check a measurement and write the one the step uses into ``out`` (ny,).

    ``y`` (ny,) with ``nqy`` leading quaternion blocks; ``present`` (G,) which groups it
    holds; ``y_group`` (ny,) the group of each number of ``y``. In order, as the checks are
    documented in :meth:`~qukf.filters.base.ManifoldFilter.update`:

    1. a non-finite value in a present group: :data:`NOT_FINITE`;
    2. no group present: :data:`MEASUREMENT_NONE_PRESENT`;
    3. a present quaternion block whose norm differs from 1 by more than ``tol``:
       ``BAD_QUATERNION_BLOCK - b`` for block ``b``;
    4. otherwise :data:`MEASUREMENT_OK`, and ``out`` holds ``y`` with absent values set to 0,
       absent quaternion blocks set to the identity (placeholders, never used) and present
       ones renormalised.
    """
    ny = y.shape[0]
    for j in range(ny):
        if present[y_group[j]]:
            if not np.isfinite(y[j]):
                return NOT_FINITE
            out[j] = y[j]
        else:
            out[j] = 0.0
    any_present = False
    for g in range(present.shape[0]):
        if present[g]:
            any_present = True
    if not any_present:
        return MEASUREMENT_NONE_PRESENT
    for b in range(nqy):
        o = 4 * b
        if not present[y_group[o]]:
            out[o] = 1.0
            continue
        nrm = math.sqrt(out[o] * out[o] + out[o + 1] * out[o + 1] + out[o + 2] * out[o + 2] + out[o + 3] * out[o + 3])
        if not abs(nrm - 1.0) <= tol:
            return BAD_QUATERNION_BLOCK - b
        for i in range(4):
            out[o + i] = out[o + i] / nrm
    return MEASUREMENT_OK


@jit
def y_groups(groups: np.ndarray, nqy: int, ny: int) -> np.ndarray:
    """The group (ny,) of each number of a measurement ``y`` from the group (my,) of each
    residual dimension: quaternion block ``b`` (4 numbers) is residual ``3b .. 3b+2``."""
    out = np.empty(ny, dtype=np.int64)
    for b in range(nqy):
        for i in range(4):
            out[4 * b + i] = groups[3 * b]
    for j in range(ny - 4 * nqy):
        out[4 * nqy + j] = groups[3 * nqy + j]
    return out


@jit
def int_workspace(groups: np.ndarray, nqy: int, ny: int, G: int) -> np.ndarray:
    """A filter's integer buffer (my + ny + 3 G,): see :func:`int_views`; groups filled in."""
    my = groups.shape[0]
    iws = np.zeros(my + ny + 3 * G, dtype=np.int64)
    iws[0:my] = groups
    iws[my : my + ny] = y_groups(groups, nqy, ny)
    return iws


@jit_inline
def int_views(iws: np.ndarray, my: int, ny: int, G: int) -> tuple[
        np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(groups, y_group, accepted, rejected, consecutive)``: views of a filter's integer buffer.

    ``groups`` (my,) the group of each residual dimension, ``y_group`` (ny,) of each number of
    ``y``; per group (G,): ``accepted`` (0/1) by the last update, ``rejected`` in total and
    ``consecutive`` rejections since the last acceptance. One array, so that a step takes
    them in one argument (each array argument costs a compiled call tens of nanoseconds).
    """
    o = my + ny
    return iws[0:my], iws[my:o], iws[o : o + G], iws[o + G : o + 2 * G], iws[o + 2 * G : o + 3 * G]


@jit
def settle_functional_update(status: int, x: np.ndarray, P: np.ndarray, x_out: np.ndarray, P_out: np.ndarray,
                             nu: np.ndarray, S: np.ndarray, nis: np.ndarray, accepted: np.ndarray) -> int:
    """The outcome of a checked update for the functional (allocating) forms: the repairs, or,
    when no group is present, the prior in ``x_out``, ``P_out`` with NaN ``nu``, ``S``, ``nis``
    and nothing accepted (0 repairs). A non-finite present value raises ``ValueError``."""
    if status == NOT_FINITE:
        raise ValueError("y must be finite in its present groups")
    if status != MEASUREMENT_NONE_PRESENT:
        return status
    x_out[:] = x
    P_out[:, :] = P
    nu[:] = np.nan
    S[:, :] = np.nan
    nis[:] = np.nan
    accepted[:] = False
    return 0


@jit
def settle_functional_predict(status: int) -> int:
    """The repairs of a checked prediction for the functional forms (``ValueError`` for a
    non-finite input or prediction)."""
    if status == NOT_FINITE:
        raise ValueError("u and the prediction under it must be finite")
    return status
