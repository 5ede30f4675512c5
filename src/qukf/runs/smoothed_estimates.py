"""Fixed-lag smoothing in ``qukf simulate`` (``--smooth-lag S``): each filter's estimate at ``t``
given the samples up to ``t + S``, reported beside it as ``<estimator>-smoothed``.

Each estimator of the run is followed by a
:class:`~qukf.estimators.fixed_lag.FixedLagSmoother` (the algorithm:
:mod:`qukf.filters.rts`). The smoothed estimates never reach the controllers (they come
``S`` late); the in-loop filter is smoothed like the others. The last ``S`` seconds of a run are
smoothed with the data there is, less than ``S`` (the last sample not at all): the metrics
count them, as the filters' own.

Times: the loop times each estimator's call as a whole; :func:`add_smoothed` puts back the
filter's own share as its ``update_us`` and gives the smoother's share (the link of each
prediction, the backward passes, the bookkeeping) as the smoothed series' ``update_us``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf.estimators.fixed_lag import FixedLagSmoother

if TYPE_CHECKING:
    from qukf.sim.loop import SimResult

Array = NDArray[np.float64]

SMOOTHED_SUFFIX = "-smoothed"
# The components of the smoothing table printed by qukf simulate (RMSE keys of metrics.json).
TABLE_COMPONENTS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz", "att_deg", "x", "vx")
END_NOTE = ("the last lag_s seconds of the run are smoothed with the data there is, less than lag_s "
            "(the last sample not at all); they count in the metrics")


def smoothed_name(name: str) -> str:
    """``qukf-coupled`` -> ``qukf-coupled-smoothed``."""
    return name + SMOOTHED_SUFFIX


class SmoothedRunEstimator:
    """A run's estimator (:class:`~qukf.runs.run.InitFromFirstMeasurement`) followed by its
    fixed-lag smoother of lag ``lag_s`` (s), for the simulation loop.

    It takes the loop's calls (``update_all``, ``predict``, ``step``) and reports the filter's
    own estimate, as the estimator it wraps; the smoother starts with the filter, at the first
    measurement. The nodes the loop records (after each ``update_all`` and ``step``) are the
    ones output (:meth:`~qukf.estimators.fixed_lag.FixedLagSmoother.mark`), so that the smoothed
    series has a row per recorded sample however often the filter predicts in between. It
    keeps, per call, the wall time of the filter's work and of the smoother's.
    """

    def __init__(self, inner: Any, lag_s: float) -> None:
        self.inner = inner
        self.name: str = inner.name
        self.lag_s = float(lag_s)
        self.smoother: FixedLagSmoother | None = None
        self.filter_ns: list[int] = []
        self.smoother_ns: list[int] = []
        self._totals = (0, 0)  # the smoother's time sums at the last record
        if getattr(inner, "step_imu", None) is not None:  # the loop's call with an IMU
            self.step_imu = self._step_imu

    def _record(self) -> None:
        """File the wall times of the calls since the last record."""
        assert self.smoother is not None
        f, s = self.smoother.total_filter_ns, self.smoother.total_smoother_ns
        self.filter_ns.append(f - self._totals[0])
        self.smoother_ns.append(s - self._totals[1])
        self._totals = (f, s)

    def update_all(self, y: ArrayLike) -> None:
        if self.smoother is None:
            self.inner.update_all(y)  # builds the filter at the first measurement
            if self.inner.filter is not None:
                self.smoother = FixedLagSmoother(self.inner.filter, self.lag_s, mark_all=False)
                self.smoother.mark()
            self.filter_ns.append(0)
            self.smoother_ns.append(0)
            return
        self.smoother.update_all(y)
        self.smoother.mark()
        self._record()

    def predict(self, u: ArrayLike) -> None:
        if self.smoother is None:
            self.inner.predict(u)
            return
        self.smoother.predict(u)
        self._record()

    def step(self, u: ArrayLike, y: ArrayLike) -> None:
        if self.smoother is None:
            self.update_all(y)
            return
        self.smoother.step(u, y)
        self.smoother.mark()
        self._record()

    def _step_imu(self, u: ArrayLike, imu: Array, y: Array) -> None:
        """The loop's call with an IMU (:func:`~qukf.runs.imu_feed.fuse_interval`): the IMU rows,
        then the pose sample, each a node of the smoother; the pose's node is output."""
        if self.smoother is None:
            self.update_all(y)
            return
        from qukf.runs.imu_feed import fuse_interval

        fuse_interval(self.smoother, self.inner.imu_feed, u, imu, y)
        self.smoother.mark()
        self._record()

    def estimate_into(self, out: Array) -> None:
        self.inner.estimate_into(out)

    q_wb = property(lambda self: self.inner.q_wb)
    r_w = property(lambda self: self.inner.r_w)
    v_w = property(lambda self: self.inner.v_w)
    omega_b = property(lambda self: self.inner.omega_b)
    wrench = property(lambda self: self.inner.wrench)


def wrap(estimators: Sequence[Any], lag_s: float) -> list[SmoothedRunEstimator]:
    """Each estimator followed by its smoother (the truth pass-through is never wrapped)."""
    return [SmoothedRunEstimator(e, lag_s) for e in estimators]


def add_smoothed(result: SimResult, wrapped: Sequence[SmoothedRunEstimator]) -> dict[str, dict[str, Any]]:
    """Finish each smoother and add its series to ``result.estimates`` as ``<name>-smoothed``
    (the filter's ``update_us`` becomes its own share of each call, see the module docstring).
    Returns each smoother's counters (:attr:`FixedLagSmoother.health`) and the data past the
    samples that the estimates saw, keyed by the smoothed name."""
    from qukf.sim.loop import E_Q, E_R, E_V, E_W, E_WRENCH, EstimateSeries  # here: a replay imports no simulation

    n = result.t.shape[0]
    info: dict[str, dict[str, Any]] = {}
    for w in wrapped:
        if w.smoother is None:
            continue
        w.smoother.finish()
        t, x, future = w.smoother.physical_series()
        if t.shape[0] != n:
            raise RuntimeError(f"{w.name}: the smoother output {t.shape[0]} estimates for {n} samples")
        if len(w.filter_ns) == n:
            own = np.asarray(w.filter_ns, dtype=np.float64) * 1e-3
            result.estimates[w.name].update_us[1:] = own[1:]  # the first call built the filter: the loop's time
        name = smoothed_name(w.name)
        result.estimates[name] = EstimateSeries(
            name=name, q=x[:, E_Q : E_Q + 4].copy(), r=x[:, E_R : E_R + 3].copy(), v=x[:, E_V : E_V + 3].copy(),
            omega=x[:, E_W : E_W + 3].copy(), wrench=x[:, E_WRENCH : E_WRENCH + 6].copy(),
            update_us=np.asarray(w.smoother_ns, dtype=np.float64) * 1e-3)
        info[name] = {"health": w.smoother.health, "future_s_min": float(future.min()),
                      "samples_with_less_than_lag": int(np.sum(future < w.lag_s - 1e-9))}
    return info


def smoothing_section(lag_s: float, info: Mapping[str, dict[str, Any]]) -> dict[str, Any]:
    """The ``"smoothing"`` entry of ``metrics.json``."""
    return {"lag_s": lag_s, "estimators": sorted(info), "end_of_run": END_NOTE, "smoothers": dict(info)}


def smoothing_markdown(metrics: Mapping[str, Any]) -> str:
    """RMSE of each filter and its smoothed estimate, side by side ("" without smoothing)."""
    sm = metrics.get("smoothing")
    if not sm:
        return ""
    filters = metrics["filters"]
    units = metrics.get("units", {}).get("rmse", {})
    head = ["estimator"] + [f"{c} ({units.get(c, '')})".replace(" ()", "") for c in TABLE_COMPONENTS] + \
        ["smoother µs/step"]
    lines = [f"Fixed-lag smoothing, lag {sm['lag_s']:g} s: RMSE filtered / smoothed", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in sm["estimators"]:
        base = name[: -len(SMOOTHED_SUFFIX)]
        if base not in filters:
            continue
        f, s = filters[base]["rmse"], filters[name]["rmse"]
        row = [base] + [f"{f[c]:.4g} / {s[c]:.4g}" for c in TABLE_COMPONENTS] + \
            [f"{filters[name]['update_us_median']:.1f}"]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"
