"""Routine steps: a filter's fixed-rate step taken inside a compiled loop, without Python.

A filter on a registered model steps in one compiled call (``ukf_model_step``,
``ekf_model_step``), but the Python around it (the filter's wrapper, an estimator's
bookkeeping, a simulation's loop) costs about as much again at the paper's rates. A compiled
loop can take the steps itself when nothing would happen in that Python: a step is
*routine* when its input is finite, its measurement is usable, every group is present and
every group is accepted. Then the wrappers have only to count, which the loop does for them
and hands back in one call (:meth:`~qukf.filters.base.ManifoldFilter.took_routine_steps`).

:func:`routine_step` takes one step from ``(x, P)`` into ``(x_out, P_out)`` and says whether
it was routine. When it was not, it leaves the filter as it found it: the state pair it read
is untouched (the step wrote only the other pair), and the gate counters, the one thing a
step updates in place, are put back from the copy taken before it. The loop then stops and
hands that step to the Python path, which takes it again, from the same state, with its
own checks, errors and bookkeeping. The other buffers a step writes (the innovation, ``S``,
NIS, the checked measurement) are written again by that step.

The filter's buffers travel as one named tuple (:class:`StepBuffers`, made by the filter's
:meth:`routine_buffers`); which step runs is decided by its type, when the loop is compiled.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numba.core import types
from numba.extending import overload

from qukf._jit import jit
from qukf.filters.checks import int_views
from qukf.filters.ekf_core import ekf_model_step
from qukf.filters.ukf_core import ukf_model_step

# The value of routine_step for a step that was not routine.
NOT_ROUTINE = -1


class StepBuffers(NamedTuple):
    """What the filter's compiled step takes besides the state pairs, the input and the
    measurement: the filter's own arrays (no copies), and ``iws_saved``, scratch of the shape
    of ``iws``. ``c`` is the UKF's squared sigma-point spread (:func:`ukf_weights`), None for an
    EKF: it chooses the step, ``ukf_model_step`` or ``ekf_model_step``."""

    Q: np.ndarray
    R: np.ndarray
    p_arr: np.ndarray
    s_arr: np.ndarray
    nq: int
    nqy: int
    c: float | None
    present: np.ndarray
    tol: float
    ws: Any
    iws: np.ndarray
    x_mid: np.ndarray
    P_mid: np.ndarray
    iws_saved: np.ndarray


def model_step(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, b: Any, x_out: np.ndarray,
               P_out: np.ndarray) -> tuple[int, int]:
    """The filter's compiled step (predict with ``u``, update with ``y``, every group present)
    for the buffers ``b``: ``ukf_model_step`` or ``ekf_model_step``. Returns its statuses."""
    if b.c is not None:
        return ukf_model_step(x, P, u, y, b.Q, b.R, b.p_arr, b.s_arr, b.nq, b.nqy, b.c, b.present, b.tol,  # type: ignore[no-any-return]
                              b.ws, b.iws, b.x_mid, b.P_mid, x_out, P_out)
    return ekf_model_step(x, P, u, y, b.Q, b.R, b.p_arr, b.s_arr, b.nq, b.nqy, b.present, b.tol, b.ws,  # type: ignore[no-any-return]
                          b.iws, b.x_mid, b.P_mid, x_out, P_out)


@overload(model_step, inline="always")
def _model_step_overload(x, P, u, y, b, x_out, P_out):  # type: ignore[no-untyped-def]
    if not (isinstance(b, types.NamedTuple) and b.instance_class is StepBuffers):
        return None
    if not isinstance(b.types[b.fields.index("c")], types.NoneType):
        def ukf_impl(x, P, u, y, b, x_out, P_out):  # type: ignore[no-untyped-def]
            return ukf_model_step(x, P, u, y, b.Q, b.R, b.p_arr, b.s_arr, b.nq, b.nqy, b.c, b.present, b.tol,
                                  b.ws, b.iws, b.x_mid, b.P_mid, x_out, P_out)

        return ukf_impl

    def ekf_impl(x, P, u, y, b, x_out, P_out):  # type: ignore[no-untyped-def]
        return ekf_model_step(x, P, u, y, b.Q, b.R, b.p_arr, b.s_arr, b.nq, b.nqy, b.present, b.tol, b.ws,
                              b.iws, b.x_mid, b.P_mid, x_out, P_out)

    return ekf_impl


@jit
def routine_step(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, b: Any, x_out: np.ndarray,
                 P_out: np.ndarray) -> int:
    """One step from ``(x, P)`` into ``(x_out, P_out)`` with the buffers ``b``; returns its
    repairs (>= 0) when it was routine (see the module docstring), else
    :data:`NOT_ROUTINE`, with the gate counters put back as they were."""
    b.iws_saved[:] = b.iws
    sp, su = model_step(x, P, u, y, b, x_out, P_out)
    if sp >= 0 and su >= 0:
        G = b.present.shape[0]
        _, _, accepted, _, consecutive = int_views(b.iws, b.R.shape[0], y.shape[0], G)
        routine = True
        for g in range(G):
            if accepted[g] != 1 or consecutive[g] != 0:
                routine = False
        if routine:
            return sp + su  # type: ignore[no-any-return]
    b.iws[:] = b.iws_saved
    return NOT_ROUTINE
