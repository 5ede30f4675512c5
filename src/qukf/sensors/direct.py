"""The kernels of a sensor that measures a 3-vector block of the state directly, with white
noise: ``y = x[block] + n`` (position, body rate). Each such unit declares its block and its
noise; these are its measurement function, Jacobian and simulated measurement.

The unit's record holds the block's offsets in the model state (``i``), the error state (``e``)
and the truth (``t``), after a marker field named after the unit (so that each unit is its own
registered type, :mod:`qukf.dispatch`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qukf._jit import jit, jit_inline

DIRECT_FIELDS: list[tuple[str, Any]] = [("i", np.int64), ("e", np.int64), ("t", np.int64)]


def direct_dtype(name: str) -> np.dtype[Any]:
    """The record dtype of the direct unit ``name``: its marker, then ``i``, ``e``, ``t``."""
    return np.dtype([(name, np.int64), *DIRECT_FIELDS])


@jit_inline
def h_direct(x: np.ndarray, u: np.ndarray, p: object, s: object, out: np.ndarray, o: int) -> None:
    """``out[o : o + 3] = x[block]``."""
    i = s.i  # type: ignore[attr-defined]
    for k in range(3):
        out[o + k] = x[i + k]


@jit_inline
def H_direct(x: np.ndarray, u: np.ndarray, p: object, s: object, out: np.ndarray, r: int) -> None:
    """Rows ``r : r + 3`` of the Jacobian (zero on entry): the identity on the block's error columns."""
    e = s.e  # type: ignore[attr-defined]
    for k in range(3):
        out[r + k, e + k] = 1.0


@jit
def simulate_direct(x_true: np.ndarray, noise: np.ndarray, s: object, out: np.ndarray, o: int, k: int) -> None:
    """``out[o : o + 3] = x_true[block] + noise[k : k + 3]``."""
    t = s.t  # type: ignore[attr-defined]
    for j in range(3):
        out[o + j] = x_true[t + j] + noise[k + j]
