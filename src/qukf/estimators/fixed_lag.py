"""Fixed-lag smoothing of an estimator: its estimate at ``t`` given the samples up to ``t + lag``.

:class:`FixedLagSmoother` wraps an :class:`~qukf.estimators.estimator.Estimator` and takes the
same calls (``step``, ``predict``, ``update_all``, ``predict_to``, ``update``, ``reset``),
which it passes on; after each it files the estimator's filtered state as a node of the
chain that :class:`qukf.filters.rts.FixedLagBuffer` smooths (the Rauch-Tung-Striebel
backward recursion on the manifold, for the UKF and the EKF alike):

* a call that advances the estimator's clock (a prediction, whatever its interval: the fixed
  step or ``predict_to``'s) makes a new node, and the link to it from the previous node is the
  filter's own prediction over that interval, computed again by the filter core's kernels
  (:func:`~qukf.filters.rts.ukf_model_link`, :func:`~qukf.filters.rts.ekf_model_link`)
  with the input the estimator held, the model discretised over the interval and its ``Q``;
* a call that does not (another sensor's sample at the same time, a rejected or missing
  sample) replaces the newest node's posterior; a prediction without update is a node too
  (its posterior is its prediction);
* a **reset** (a sensor rejected ``reset_after`` times in a row, or :meth:`reset`) breaks the
  chain: the nodes still waiting are output from the node before the reset, with less than
  the lag of data, and the chain starts again at the reset state. Nothing is smoothed across a
  reset: the reset state is the faulty sensor's measurement, not a posterior;
* :meth:`finish` at the end of the data outputs the last ``lag`` seconds with the data there
  is (less than the lag; the last node as filtered). Every node is output once.

The smoothed series (:meth:`series`, :meth:`physical_series`) are the model states and the
physical states (:data:`qukf.layout.PHYSICAL`) of the nodes in time order, with how much data
past each node its estimate saw. Costs: see :meth:`FixedLagSmoother.last_cost_ns` and the
README. The wrapper must see every call that changes the estimator (do not call the
estimator directly while it is wrapped).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._jit import entry_point_after_first_call
from qukf.dispatch import argument
from qukf.estimators.estimator import NS_PER_S, Estimator, to_ns
from qukf.filters.ekf import EKF
from qukf.filters.rts import (
    FixedLagBuffer,
    LinkFunction,
    Ring,
    ekf_link_workspace,
    ekf_model_link_slot,
    ukf_link_workspace,
    ukf_model_link_slot,
)
from qukf.filters.ukf import UKF
from qukf.layout import PHYSICAL

Array = NDArray[np.float64]


def estimator_internals(est: Estimator) -> tuple[UKF | EKF, Array, NDArray[np.int64]]:
    """The estimator's filter, the input it holds over the current interval (6,) and its reset
    counters per sensor (G,), as they are now.

    (:attr:`~qukf.estimators.estimator.Estimator.filter`, ``held_input``, ``reset_counts``)."""
    return est.filter, est.held_input, est.reset_counts


def link_function(est: Estimator) -> LinkFunction:
    """The link of the estimator's filter: its prediction from a node under the input it holds,
    with its process model (:class:`~qukf.filters.records.ProcessModel`: the model record and
    ``Q``, the filter's own, so that each call reads those of the current interval), and the
    smoother gain (:func:`~qukf.filters.rts.ukf_model_link` or
    :func:`~qukf.filters.rts.ekf_model_link`), called through its entry point after the first
    call (:func:`~qukf._jit.entry_point_after_first_call`: the arguments keep their types)."""
    f = est.filter
    n = f.Q.shape[0]
    pm = f.process_model
    ws: Any
    if isinstance(f, UKF):
        ws, scratch = ukf_link_workspace(f.live_state()[0].shape[0], n, f.wm, f.wc, f.n_lin)
        slot: Callable[..., int] = ukf_model_link_slot
    else:
        ws, scratch = ekf_link_workspace(n)
        slot = ekf_model_link_slot
    call = slot

    def install(entry_point: Callable[..., int]) -> None:
        nonlocal call
        call = entry_point

    call = entry_point_after_first_call(slot, install)

    def link(ring: Ring, s: int) -> int:
        return int(call(ring, s, est.held_input, pm, ws, scratch))

    return link


class FixedLagSmoother:
    """An estimator followed by its fixed-lag smoother (see the module docstring).

    ``estimator``: the :class:`~qukf.estimators.estimator.Estimator` to follow, from its
    current state on (its first node); ``lag_s``: the lag (s, >= 0; 0 gives the filtered
    estimates back); ``mark_all``: output every node (default), or only those marked with
    :meth:`mark` (for a filter that predicts faster than the estimates are wanted).
    """

    def __init__(self, estimator: Estimator, lag_s: float, mark_all: bool = True) -> None:
        lag = float(lag_s)
        if not (np.isfinite(lag) and lag >= 0.0):
            raise ValueError(f"lag_s: the smoothing lag must be a finite number of seconds >= 0, got {lag_s!r}")
        self.estimator = estimator
        self.lag_s = lag
        f, _, resets = estimator_internals(estimator)
        self._filter = f
        self._resets_seen = resets.tobytes()
        layout = estimator.model.layout
        step_ns = max(to_ns(float(f.params[0]["dt_s"])), 1)  # the current interval: it sizes the ring
        self.buffer = FixedLagBuffer(layout.nq, layout.nx, layout.n, to_ns(lag), step_ns, mark_all)
        self._link = link_function(estimator)
        self._t_ns: int = estimator._t_ns
        x, P = f.live_state()
        self.buffer.start(self._t_ns, x, P)
        self._p_arg = argument(f.params)
        self.last_filter_ns = 0  # the wall time (ns) of the last call's estimator work
        self.last_smoother_ns = 0  # and of the smoother's own (links, passes, bookkeeping)
        self.total_filter_ns = 0  # and their sums over all calls
        self.total_smoother_ns = 0

    # --- the estimator's calls --------------------------------------------------------------
    def step(self, u: ArrayLike, y: ArrayLike | None, present: ArrayLike | None = None) -> None:
        """:meth:`Estimator.step <qukf.estimators.estimator.Estimator.step>`, then file the node."""
        t0 = time.perf_counter_ns()
        try:
            self.estimator.step(u, y, present)
        finally:
            self._follow(t0)

    def predict(self, u: ArrayLike) -> None:
        """:meth:`Estimator.predict <qukf.estimators.estimator.Estimator.predict>`, then file the node."""
        t0 = time.perf_counter_ns()
        try:
            self.estimator.predict(u)
        finally:
            self._follow(t0)

    def update_all(self, y: ArrayLike | None, present: ArrayLike | None = None) -> None:
        """:meth:`Estimator.update_all <qukf.estimators.estimator.Estimator.update_all>`, then file the node."""
        t0 = time.perf_counter_ns()
        try:
            self.estimator.update_all(y, present)
        finally:
            self._follow(t0)

    def predict_to(self, t: float, u: ArrayLike) -> None:
        """:meth:`Estimator.predict_to <qukf.estimators.estimator.Estimator.predict_to>`, then file the node."""
        t0 = time.perf_counter_ns()
        try:
            self.estimator.predict_to(t, u)
        finally:
            self._follow(t0)

    def update(self, sensor: str | Sequence[str], y: ArrayLike, t: float | None = None) -> None:
        """:meth:`Estimator.update <qukf.estimators.estimator.Estimator.update>`, then file the node."""
        t0 = time.perf_counter_ns()
        try:
            self.estimator.update(sensor, y, t)
        finally:
            self._follow(t0)

    def run(self, sensors: str | Sequence[str], ys: ArrayLike, dt: float, u: ArrayLike) -> None:
        """:meth:`Estimator.run <qukf.estimators.estimator.Estimator.run>`, a node filed per row.

        The estimator runs one row at a time (each row is a node of the smoother: its link is
        the prediction over ``dt``), so it loses the compiled batch of ``run`` but computes the
        same numbers. ``last_filter_ns`` and ``last_smoother_ns`` are the sums over the rows."""
        Y = np.asarray(ys, dtype=np.float64)
        if Y.ndim != 2:
            raise ValueError(f"ys must have shape (L, ny), got {Y.shape}")
        filter_ns, smoother_ns = self.total_filter_ns, self.total_smoother_ns
        for row in range(Y.shape[0]):
            t0 = time.perf_counter_ns()
            try:
                self.estimator.run(sensors, Y[row : row + 1], dt, u)
            finally:
                self._follow(t0)
        self.last_filter_ns = self.total_filter_ns - filter_ns
        self.last_smoother_ns = self.total_smoother_ns - smoother_ns

    def reset(self, sensor: str, value: ArrayLike, velocity_drift: ArrayLike | None = None) -> None:
        """:meth:`Estimator.reset <qukf.estimators.estimator.Estimator.reset>`: a chain break."""
        t0 = time.perf_counter_ns()
        self.estimator.reset(sensor, value, velocity_drift)
        t1 = time.perf_counter_ns()
        x, P = self._filter.live_state()
        self.buffer.restart(self._t_ns, x, P)
        self.last_filter_ns, self.last_smoother_ns = t1 - t0, time.perf_counter_ns() - t1
        self.total_filter_ns += self.last_filter_ns
        self.total_smoother_ns += self.last_smoother_ns

    def _follow(self, t0: int) -> None:
        """File the estimator's state after a call that began at ``t0`` (ns, perf counter)."""
        t1 = time.perf_counter_ns()
        est = self.estimator
        t_ns = est.t_ns  # the estimator's clock, exactly (est.t is its float)
        x, P = self._filter.live_state()
        resets = est.reset_counts.tobytes()  # cheaper than a sum: the counters only ever grow
        if resets != self._resets_seen:
            self._resets_seen = resets
            self.buffer.restart(t_ns, x, P)
        elif t_ns > self._t_ns:
            self.buffer.advance(t_ns, x, P, self._link)
        else:
            self.buffer.replace(x, P)
        self._t_ns = t_ns
        self.last_filter_ns = t1 - t0
        self.last_smoother_ns = time.perf_counter_ns() - t1
        self.total_filter_ns += self.last_filter_ns
        self.total_smoother_ns += self.last_smoother_ns

    def mark(self) -> None:
        """Output the newest node (with ``mark_all`` off)."""
        self.buffer.mark()

    def finish(self) -> None:
        """The end of the data: output the nodes still waiting with the data there is."""
        self.buffer.finish()

    # --- the smoothed series ----------------------------------------------------------------
    def series(self) -> tuple[Array, Array, Array]:
        """``(t_s, x, future_s)``: the times (K,) s of the nodes output so far, their smoothed
        model states (K, nx) and the data past each (K,) s that its estimate saw."""
        _, t_ns, x, fut = self.buffer.take()
        return t_ns / NS_PER_S, x, fut / NS_PER_S

    def physical_series(self) -> tuple[Array, Array, Array]:
        """:meth:`series` with the physical states (K, 19)
        ``[q_wb, r_w, v_w, omega_b, F_h, M_h]`` instead of the model's."""
        t, x, fut = self.series()
        out = np.empty((x.shape[0], PHYSICAL.nx))
        physical = self.estimator.model.physical
        for k in range(x.shape[0]):
            physical(x[k], self._p_arg, out[k])
        return t, out, fut

    @property
    def health(self) -> dict[str, Any]:
        """The smoother's counters: chain breaks, links with a singular predicted covariance
        (zero gain), covariance repairs in the links, nodes output and waiting."""
        b = self.buffer
        return {"breaks": b.breaks, "gain_singular": b.gain_singular, "link_repairs": b.link_repairs,
                "outputs": b.outputs, "waiting": b.waiting}
