"""Compiled stretches of the closed loop: plant, sensors, the in-loop filter and the controllers
in one compiled call per stretch of steps.

The simulation's Python loop (:func:`qukf.sim.loop.simulate`) calls a few compiled kernels per
step; with the paper's 100 Hz and one filter, the Python between them costs about a third of a
run (a Monte Carlo campaign's budget). When the in-loop estimator runs alone, the
loop hands it :class:`~qukf.sim.loop.LoopKernels`, and :func:`stretch_runner` returns the
callable that takes whole steps in :func:`closed_loop_into`: the same kernels in the same
order (``observe``, the filter's step, the physical estimate, ``actuate``), so that every
record is the one the Python loop writes, bit for bit.

The filter steps are *routine steps* (:mod:`qukf.filters.routine`): a step that is not (a
rejected sensor, a refused sample) ends the stretch before it, with the filter as it was, and
the loop takes that step in Python, with all of the estimator's checks and bookkeeping. A
stretch starts only when the estimator says it may (:meth:`Estimator.routine_buffers`).

``update_us``: each step's filter call timed inside the stretch on the clock of
``time.perf_counter_ns`` (:mod:`qukf._clock`), so it is the compiled step alone, without the
Python call around it that the loop's own timing includes.

This is the experiment layer: the only one that may join the simulation to a filter.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from qukf._clock import COMPILED_CLOCK, monotonic_ns
from qukf._jit import jit
from qukf.dispatch import physical_state
from qukf.estimators import Estimator
from qukf.filters.routine import NOT_ROUTINE, routine_step
from qukf.sim.loop import LoopKernels, LoopParams, LoopRecords, actuate, observe

# A filter's two state pairs (x, P, x_spare, P_spare) (ManifoldFilter.state_pairs).
StatePairs = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@jit
def closed_loop_into(k0: int, k1: int, c: LoopParams, r: LoopRecords, pairs: StatePairs, b: Any) -> tuple[int, int]:
    """Steps ``k0 .. k1 - 1`` (``k0 >= 1``) of the closed loop (:class:`~qukf.sim.loop.LoopKernels`)
    with the filter's routine steps (buffers ``b``) from its state pairs ``pairs``
    ``(x, P, x_spare, P_spare)``, the pairs alternating.

    Returns ``(k, repairs)``: ``k`` the first step not taken (``k1``, or the first step that
    was not routine, whose ``observe`` has run and which the caller takes again), and the
    filter's repairs over the steps taken.
    """
    x, P, x_spare, P_spare = pairs
    repairs = 0
    for k in range(k0, k1):
        observe(k, c, r)
        even = (k - k0) % 2 == 0
        x_in, P_in = (x, P) if even else (x_spare, P_spare)
        x_out, P_out = (x_spare, P_spare) if even else (x, P)
        t0 = monotonic_ns()
        s = routine_step(x_in, P_in, r.u_meas_log[k - 1], r.y_log[k], b, x_out, P_out)
        t1 = monotonic_ns()
        if s == NOT_ROUTINE:
            return k, repairs
        repairs += s
        r.update_us[k] = (t1 - t0) * 1e-3
        physical_state(x_out, b.p_arr, r.est_log[k])
        actuate(k, c, r)
    return k1, repairs


def stretch_runner(get_estimator: Callable[[], Estimator | None], loop: LoopKernels
                   ) -> Callable[[int, int], int] | None:
    """The ``run(k0, k1) -> k`` of the loop's compiled stretches for the estimator that
    ``get_estimator()`` returns (None before it exists), or None when stretches cannot run
    here (no compiled clock: not Linux, or numba disabled). ``run`` takes no step (returns
    ``k0``) while the estimator may not take routine steps."""
    if not COMPILED_CLOCK:
        return None
    def run(k0: int, k1: int) -> int:
        est = get_estimator()
        if est is None or k0 < 1:
            return k0
        b = est.routine_buffers()
        if b is None:
            return k0
        k, repairs = closed_loop_into(k0, k1, loop.params, loop.records, est.filter.state_pairs(), b)
        if k > k0:
            est.took_routine_steps(k - k0, repairs, loop.records.u_meas_log[k - 2])
        return int(k)

    return run
