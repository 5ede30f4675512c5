"""Routine steps: a filter's fixed-rate step taken inside a compiled loop, without Python.

A filter on a registered model steps in one compiled call (``ukf_model_step``,
``ekf_model_step``), but the Python around it (the filter's wrapper, an estimator's
bookkeeping, a simulation's loop) costs about as much again at the paper's rates. A compiled
loop can take the steps itself when nothing would happen in that Python: a step is
*routine* when its input is finite, its measurement is usable, every group it has (the
buffers' ``present``: every group, or a replay's sensors of that instant) is accepted, and no
group is in a streak of rejections. Then the wrappers have only to count, which the loop does for them
and hands back in one call (:meth:`~qukf.filters.base.ManifoldFilter.took_routine_steps`).

:func:`routine_step` takes one step from ``(x, P)`` into ``(x_out, P_out)`` and says whether
it was routine. When it was not, it leaves the filter as it found it: the state pair it read
is untouched (the step wrote only the other pair), and the gate counters, the one thing a
step updates in place, are put back from the copy taken before it. The loop then stops and
hands that step to the Python path, which takes it again, from the same state, with its
own checks, errors and bookkeeping. The other buffers a step writes (the innovation, ``S``,
NIS, the checked measurement) are written again by that step.

The filter's records and buffers travel as one named tuple (:class:`StepBuffers`, made by the
filter's :meth:`routine_buffers`); which step runs is decided by its type, when the loop is
compiled.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numba.core import types
from numba.extending import overload

from qukf._jit import jit
from qukf.filters.checks import int_views
from qukf.filters.ekf_core import ekf_model_step
from qukf.filters.records import MeasurementModel, ProcessModel, StepWork
from qukf.filters.ukf_core import ukf_model_step

# The value of routine_step for a step that was not routine.
NOT_ROUTINE = -1


class StepBuffers(NamedTuple):
    """What the filter's compiled step takes besides the state pairs, the input and the
    measurement: the filter's own records (:mod:`qukf.filters.records`; no copies), ``present``
    (G,) bool the groups the step has (the filter's all-true mask; a loop that steps with
    fewer puts its own array here and rewrites it before each step), ``iws_saved``, scratch of
    the shape of ``work.iws``, and ``p_arr``, the model's parameter record
    (``process.f_args``), for a loop that reads the estimate through it. The type of
    ``process.c``, the UKF's squared sigma-point spread or None for an EKF, chooses the step:
    ``ukf_model_step`` or ``ekf_model_step``."""

    process: ProcessModel
    measurement: MeasurementModel
    present: np.ndarray
    work: StepWork
    iws_saved: np.ndarray
    p_arr: np.ndarray


def model_step(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, b: Any, x_out: np.ndarray,
               P_out: np.ndarray) -> tuple[int, int]:
    """The filter's compiled step (predict with ``u``, update with ``y``, the groups
    ``b.present``) for the buffers ``b``: ``ukf_model_step`` or ``ekf_model_step``. Returns its statuses."""
    step = ukf_model_step if b.process.c is not None else ekf_model_step
    return step(x, P, u, y, b.process, b.measurement, b.present, b.work, x_out, P_out)  # type: ignore[no-any-return]


@overload(model_step, inline="always")
def _model_step_overload(x, P, u, y, b, x_out, P_out):  # type: ignore[no-untyped-def]
    if not (isinstance(b, types.NamedTuple) and b.instance_class is StepBuffers):
        return None
    process = b.types[b.fields.index("process")]
    if not isinstance(process.types[process.fields.index("c")], types.NoneType):
        def ukf_impl(x, P, u, y, b, x_out, P_out):  # type: ignore[no-untyped-def]
            return ukf_model_step(x, P, u, y, b.process, b.measurement, b.present, b.work, x_out, P_out)

        return ukf_impl

    def ekf_impl(x, P, u, y, b, x_out, P_out):  # type: ignore[no-untyped-def]
        return ekf_model_step(x, P, u, y, b.process, b.measurement, b.present, b.work, x_out, P_out)

    return ekf_impl


@jit
def routine_step(x: np.ndarray, P: np.ndarray, u: np.ndarray, y: np.ndarray, b: Any, x_out: np.ndarray,
                 P_out: np.ndarray) -> int:
    """One step from ``(x, P)`` into ``(x_out, P_out)`` with the buffers ``b``; returns its
    repairs (>= 0) when it was routine (see the module docstring), else
    :data:`NOT_ROUTINE`, with the gate counters put back as they were."""
    iws = b.work.iws
    b.iws_saved[:] = iws
    sp, su = model_step(x, P, u, y, b, x_out, P_out)
    if sp >= 0 and su >= 0:
        G = b.present.shape[0]
        _, _, accepted, _, consecutive = int_views(iws, b.measurement.R.shape[0], y.shape[0], G)
        routine = True
        for g in range(G):  # every group present accepted, none in a streak of rejections
            if (b.present[g] and accepted[g] != 1) or consecutive[g] != 0:
                routine = False
        if routine:
            return sp + su  # type: ignore[no-any-return]
    iws[:] = b.iws_saved
    return NOT_ROUTINE
