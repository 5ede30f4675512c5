"""Routine stretches of a replay: runs of events that one compiled call takes whole.

A replay takes its events one at a time through :class:`~qukf.replay.stream.EventStep`, whose
Python (the estimator's checks and bookkeeping, the history's record of the update) costs
several times the filter's compiled step: a dense log of a million rows spends most of its
replay there. A run of events needs none of that Python when each event is *routine*:

* it brings a sample of at least one sensor the estimator fuses (an IMU-rate log's events
  bring the IMU's and, now and then, a pose sensor's),
* it comes one steady interval after the event before it (so that the model is discretised
  once for the whole run),
* and its update is a routine step of the filter (:mod:`qukf.filters.routine`): a finite input
  held, every sensor of the event accepted by its gate, no sensor in a streak of rejections.

:meth:`StretchRunner.take` finds the longest such run from an event, takes it in
:func:`replay_stretch_into` (the filter's routine steps, the prediction over the interval and
the update in one compiled call each, and the history's records of each update), and hands
the counts back to the estimator (the samples each sensor missed among them). The first event
that is not routine ends the run, with the filter as it was before that event, and goes
through EventStep, which takes it with every check. What a stretch records is what
EventStep's path records, bit for bit: the same compiled kernels in the same order
(``tests/test_replay_routine.py``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from qukf._jit import jit
from qukf.dispatch import physical_state
from qukf.estimators import Estimator
from qukf.filters.linalg import congruence_into
from qukf.filters.routine import NOT_ROUTINE, routine_step
from qukf.layout import PHYSICAL
from qukf.replay.stream import Events, EventStep

Array = NDArray[np.float64]

# The events a stretch looks at first, and at most: it doubles while whole stretches are
# routine and starts again from the least after one that was not, so that a log with frequent
# rejections does not build long inputs that it then leaves unused.
STRETCH_MIN_EVENTS = 64
STRETCH_MAX_EVENTS = 8192
# The fewest events a stretch is started for: building its inputs costs about what Python
# takes for one event, so a log whose intervals change at almost every event (a motion
# capture's jittery clock) is left to Python rather than taken in stretches of one.
STRETCH_MIN_RUN = 4
# The physical state [q_wb, r_w, v_w, omega_b, F_h, M_h]: its size, and where the wrench starts.
PHYSICAL_NX = PHYSICAL.nx
WRENCH_OFFSET = PHYSICAL.offset("F_h")


class HistoryRecords(NamedTuple):
    """The arrays a replay's history fills (the fields of :class:`~qukf.replay.run.History` of
    the same names): at every update ``k``, ``wrench`` (K, 6), ``force_var`` (K, 3) the force's
    variances (the diagonal of its covariance), ``nis`` (K, G); at its recorded updates ``rows``
    (R,) (indices into the updates), ``physical`` (R, 19), ``wrench_cov`` (R, 6, 6),
    ``innovation`` and ``innovation_var`` (R, my)."""

    wrench: Array
    force_var: Array
    nis: Array
    rows: NDArray[np.int64]
    physical: Array
    wrench_cov: Array
    innovation: Array
    innovation_var: Array


class UpdateOutputs(NamedTuple):
    """The buffers the filter's update writes (:meth:`~qukf.filters.base.Measurement.live_outputs`):
    ``nu`` (my,), ``S`` (my, my), ``nis`` (G,)."""

    nu: Array
    S: Array
    nis: Array


class StretchInput(NamedTuple):
    """A stretch's events: ``Y`` (L, ny) each one's measurement in the estimator's sensor order
    (NaN for a sensor it does not bring), ``present`` (L, G) the sensors it brings, ``U``
    (L + 1, 6) the input held over the interval before each (and, last, the one held after the
    stretch); ``W`` (6, n) the map from the error state to the wrench and ``T`` (6, n) the
    scratch of its congruence (:func:`~qukf.filters.linalg.congruence_into`); ``res_start``,
    ``res_stop`` (G,) each sensor's dimensions in the residual (``[start, stop)``)."""

    Y: Array
    present: NDArray[np.bool_]
    U: Array
    W: Array
    T: Array
    res_start: NDArray[np.int64]
    res_stop: NDArray[np.int64]


@jit
def replay_stretch_into(k0: int, j0: int, inp: StretchInput, pairs: tuple[Array, Array, Array, Array], b: Any,
                        out: UpdateOutputs, rec: HistoryRecords) -> tuple[int, int, int]:
    """The routine steps of a stretch (:class:`StretchInput`), from the filter's state pairs
    ``pairs`` ``(x, P, x_spare, P_spare)`` (alternating) with its buffers ``b`` (``b.present``
    rewritten with each event's sensors), recording update ``k0 + i`` after step ``i`` into
    ``rec`` (its recorded rows from ``rows[j0]`` on; the innovations of the sensors the event
    brings, as the Python path records them).

    Returns ``(steps, repairs, j)``: the steps taken (all of them, or up to the first that
    was not routine, left as it was found), the filter's repairs over them and the next
    recorded row.
    """
    x, P, x_spare, P_spare = pairs
    row = np.empty(PHYSICAL_NX)
    cov = np.empty((6, 6))
    rows = rec.rows
    j = j0
    repairs = 0
    for i in range(inp.Y.shape[0]):
        even = i % 2 == 0
        x_in, P_in = (x, P) if even else (x_spare, P_spare)
        x_out, P_out = (x_spare, P_spare) if even else (x, P)
        b.present[:] = inp.present[i]
        s = routine_step(x_in, P_in, inp.U[i], inp.Y[i], b, x_out, P_out)
        if s == NOT_ROUTINE:
            return i, repairs, j
        repairs += s
        k = k0 + i
        physical_state(x_out, b.p_arr, row)
        congruence_into(inp.W, P_out, inp.T, cov)
        for a in range(6):
            rec.wrench[k, a] = row[WRENCH_OFFSET + a]
        for a in range(3):
            rec.force_var[k, a] = cov[a, a]
        rec.nis[k] = out.nis
        if j < rows.shape[0] and rows[j] == k:
            rec.physical[j] = row
            rec.wrench_cov[j] = cov
            for g in range(inp.res_start.shape[0]):
                if inp.present[i, g]:
                    for d in range(inp.res_start[g], inp.res_stop[g]):
                        rec.innovation[j, d] = out.nu[d]
                        rec.innovation_var[j, d] = out.S[d, d]
            j += 1
    return inp.Y.shape[0], repairs, j


@jit
def steady_runs_into(t_ns: NDArray[np.int64], eligible: NDArray[np.bool_], out: NDArray[np.int64]) -> None:
    """Into ``out`` (E,): from each event ``i`` on, how many events make one steady run with it.
    Event ``i`` goes on the run of event ``i - 1`` when both are ``eligible`` and it comes one
    interval after it, that interval equal to the one before (``t_ns`` (E,) ns); a run's length
    from ``i`` is then one more than from ``i + 1`` when ``i + 1`` goes on, else 1. One pass
    from the end: a long log's run lengths need no temporaries the size of its events."""
    n = t_ns.shape[0]
    if n == 0:
        return
    out[n - 1] = 1
    for i in range(n - 2, -1, -1):
        j = i + 1
        goes_on = (j >= 2 and eligible[j] and eligible[j - 1]
                   and t_ns[j] - t_ns[j - 1] == t_ns[j - 1] - t_ns[j - 2])
        out[i] = out[j] + 1 if goes_on else 1


class StretchRunner:
    """The routine stretches of one estimator's replay over ``events`` (see the module
    docstring), recording into ``rec`` and ``t`` (K,) s."""

    def __init__(self, est: Estimator, events: Events, rec: HistoryRecords, t: Array) -> None:
        self._est, self._events, self._rec, self._t = est, events, rec, t
        s = est.sensors
        names = events.names
        self._columns = [(names.index(n), s.y_slices[n]) for n in s.names]
        self._own = np.array([names.index(n) for n in s.names], dtype=np.int64)
        self._input = len(names)
        self._ny = s.ny
        W = est.wrench_map
        self._W, self._T = W, np.empty_like(W)
        self._out = UpdateOutputs(*est.filter.measurement(0).live_outputs())
        self._present = np.empty(len(s.names), dtype=np.bool_)  # the steps' mask, rewritten per event
        self._res_start = np.array([s.residual_slices[n].start for n in s.names], dtype=np.int64)
        self._res_stop = np.array([s.residual_slices[n].stop for n in s.names], dtype=np.int64)
        self._size = STRETCH_MIN_EVENTS
        self.eligible = self._eligible_events()
        self._run = self._steady_runs()

    def _eligible_events(self) -> NDArray[np.bool_]:
        """(E,) which events bring a sample of a sensor the estimator fuses (found a block of
        events at a time, so that the temporaries stay small)."""
        ev = self._events
        out = np.zeros(len(ev), dtype=np.bool_)
        for a in range(0, len(ev), STRETCH_MAX_EVENTS * 16):
            b = min(len(ev), a + STRETCH_MAX_EVENTS * 16)
            stream, _, event = ev.keys(a, b)
            out[a:b] = np.bincount(event[np.isin(stream, self._own)], minlength=b - a) > 0
        return out

    def _steady_runs(self) -> NDArray[np.int64]:
        """(E,) the events, from each one on, that are eligible and one interval apart, the
        interval of its own arrival (the most a stretch started there can take)."""
        t = self._events.t_ns
        out = np.empty(t.size, dtype=np.int64)
        steady_runs_into(t, self.eligible, out)
        return out

    def take(self, j: int, k: int, r: int, step: EventStep) -> tuple[int, int]:
        """Take the routine stretch that starts at event ``j`` (the ``k``-th update, the next
        recorded row ``r``) and returns ``(events taken, next recorded row)``: 0 events when
        event ``j`` is not routine (take it through ``step``). ``step.held`` follows the
        inputs taken, as if ``step`` had taken them."""
        ev, est = self._events, self._est
        if j >= len(ev) or not self.eligible[j] or self._run[j] < STRETCH_MIN_RUN:
            return 0, r
        dt_ns = int(ev.t_ns[j]) - est.t_ns
        b = est.routine_buffers(dt_ns) if dt_ns > 0 else None
        if b is None:
            return 0, r
        b = b._replace(present=self._present)  # the filter's own all-true mask stays as it is
        j1 = min(len(ev), j + self._size)
        t_ns = ev.t_ns[j:j1]
        n = t_ns.size
        ok = self.eligible[j:j1].copy()
        ok[1:] &= np.diff(t_ns) == dt_ns
        L = n if ok.all() else int(np.argmin(ok))
        stream, key_row, event = ev.keys(j, j + L)
        # Each event's measurement as Estimator.update builds it: NaN where a sensor is absent.
        Y = np.full((L, self._ny), np.nan)
        present = np.zeros((L, self._present.size), dtype=np.bool_)
        for g, (o, sl) in enumerate(self._columns):
            mine = stream == o
            Y[event[mine], sl] = ev.samples[o][key_row[mine]]
            present[event[mine], g] = True
        # The input held before each event: the last finite one of an earlier event of the
        # stretch, or the estimator's held one (what Estimator.update predicts with).
        keys = stream == self._input
        u_row = np.full(L, -1, dtype=np.int64)
        u_row[event[keys]] = key_row[keys]
        inputs = ev.inputs
        given = u_row >= 0
        finite = given.copy()
        finite[given] = np.isfinite(inputs[u_row[given]]).all(axis=1)
        last = np.maximum.accumulate(np.where(finite, np.arange(L), -1))
        U = np.empty((L + 1, 6))
        U[0] = est.held_input
        U[1:] = np.where((last >= 0)[:, None], inputs[u_row[np.maximum(last, 0)]], U[0])
        inp = StretchInput(Y, present, U, self._W, self._T, self._res_start, self._res_stop)
        steps, repairs, r = replay_stretch_into(k, r, inp, est.filter.state_pairs(), b, self._out, self._rec)
        if steps:
            est.took_routine_steps(steps, repairs, U[steps], missing=steps - present[:steps].sum(axis=0))
            self._t[k : k + steps] = t_ns[:steps] / 1e9
            held = np.flatnonzero(given[:steps])
            if held.size:
                step.held = inputs[u_row[held[-1]]]
        self._size = min(2 * self._size, STRETCH_MAX_EVENTS) if steps == n else STRETCH_MIN_EVENTS
        return steps, r
