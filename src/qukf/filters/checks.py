"""The per-sample input checks of the filter wrappers, compiled (SPEC §10).

:class:`~qukf.filters.base.ManifoldFilter` checks every ``u`` and ``y`` before a step. Done
with NumPy calls these checks cost more than a compiled filter step (each ``np.all`` is
microseconds of call overhead); here they run in one compiled pass that reports a status
code, and the wrapper turns a code into the same :class:`~qukf.filters.base.FilterInputError`
(or skipped-sample count) as before. Nothing here raises.
"""

from __future__ import annotations

import math

import numpy as np

from qukf._jit import jit

# Status codes of prepare_measurement; a positive code b + 1 names the quaternion block b
# whose norm is off.
MEASUREMENT_OK = 0
MEASUREMENT_NOT_FINITE = -1
MEASUREMENT_NONE_PRESENT = -2


@jit
def all_finite(a: np.ndarray) -> bool:
    """True if every entry of the flat ``a`` is finite."""
    for i in range(a.shape[0]):
        if not np.isfinite(a[i]):
            return False
    return True


@jit
def prepare_measurement(y: np.ndarray, present: np.ndarray, y_group: np.ndarray, nqy: int, tol: float,
                        out: np.ndarray) -> int:
    """Check a measurement and write the one the step uses into ``out`` (ny,).

    ``y`` (ny,) with ``nqy`` leading quaternion blocks; ``present`` (G,) which groups it
    holds; ``y_group`` (ny,) the group of each number of ``y``. In order, as the checks are
    documented in :meth:`~qukf.filters.base.ManifoldFilter.update`:

    1. a non-finite value in a present group: :data:`MEASUREMENT_NOT_FINITE`;
    2. no group present: :data:`MEASUREMENT_NONE_PRESENT`;
    3. a present quaternion block whose norm differs from 1 by more than ``tol``: ``b + 1``
       for block ``b``;
    4. otherwise :data:`MEASUREMENT_OK`, and ``out`` holds ``y`` with absent values set to 0,
       absent quaternion blocks set to the identity (placeholders, never used) and present
       ones renormalised.
    """
    ny = y.shape[0]
    for j in range(ny):
        if present[y_group[j]]:
            if not np.isfinite(y[j]):
                return MEASUREMENT_NOT_FINITE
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
            return b + 1
        for i in range(4):
            out[o + i] = out[o + i] / nrm
    return MEASUREMENT_OK
