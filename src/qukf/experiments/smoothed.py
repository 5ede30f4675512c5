"""Fixed-lag smoothing in ``qukf simulate`` (``--smooth-lag S``): each filter's estimate at ``t``
given the samples up to ``t + S``, reported beside it as ``<estimator>-smoothed``.

Each estimator of the run is followed by a
:class:`~qukf.estimators.smoothing.FixedLagSmoother` (the algorithm:
:mod:`qukf.filters.smoother`). The smoothed estimates never reach the controllers (they come
``S`` late); the in-loop filter is smoothed like the others. The last ``S`` seconds of a run are
smoothed with the data there is, less than ``S`` (the last sample not at all): the metrics
count them, as the filters' own.

Times: the loop times each estimator's call as a whole; :func:`add_smoothed` puts back the
filter's own share as its ``update_us`` and gives the smoother's share (the link of each
prediction, the backward passes, the bookkeeping) as the smoothed series' ``update_us``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf.estimators.smoothing import FixedLagSmoother
from qukf.sim.loop import E_Q, E_R, E_V, E_W, E_WRENCH, EstimateSeries, SimResult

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
    """A run's estimator (:class:`~qukf.experiments.run.InitFromFirstMeasurement`) followed by its
    fixed-lag smoother of lag ``lag_s`` (s), for the simulation loop.

    It takes the loop's calls (``update_all``, ``predict``, ``step``) and reports the filter's
    own estimate, as the estimator it wraps; the smoother starts with the filter, at the first
    measurement. The nodes the loop records (after each ``update_all`` and ``step``) are the
    ones output (:meth:`~qukf.estimators.smoothing.FixedLagSmoother.mark`), so that the smoothed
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
        """The loop's call with an IMU (:func:`~qukf.experiments.run.fuse_interval`): the IMU rows,
        then the pose sample, each a node of the smoother; the pose's node is output."""
        if self.smoother is None:
            self.update_all(y)
            return
        from qukf.experiments.run import fuse_interval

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


# --- the smoother's cost (outside the tests: timing belongs to benchmarks) --------------------


def smoother_cost(estimator: str = "qukf-coupled", lag_s: float = 0.5, rate_hz: float = 100.0,
                  output_hz: float | None = None, duration_s: float = 10.0, seed: int = 0,
                  repeats: int = 3) -> dict[str, float]:
    """What the fixed-lag smoother costs beside its estimator, in µs (wall time, this machine).

    The estimator hovers (the hover input held; the paper sensor set every 10 ms, noise from
    ``default_rng(seed)``) and predicts at ``rate_hz`` through ``predict_to``; the smoother
    outputs the nodes at ``output_hz`` (default: every node) with the lag ``lag_s``. Returns,
    each the lowest of ``repeats`` runs: ``estimator_us``, the median of the estimator's own
    calls per prediction; ``link_us``, the smoother's median per prediction that outputs
    nothing (the link: the prediction again and the gain, and the bookkeeping);
    ``output_us``, its median per prediction that outputs a node (the link and a backward pass
    over ``lag_s * rate_hz`` links); ``per_second_ms``, the smoother's cost per second of data
    at those medians."""
    from qukf.estimators import make_estimator
    from qukf.experiments.run import RunConfig, model_params
    from qukf.layout import PHYSICAL
    from qukf.quaternion import boxplus

    config = RunConfig()
    params = model_params(config)
    x0 = np.zeros(PHYSICAL.nx)
    x0[0] = 1.0
    x0[PHYSICAL.slice("r_w")] = config.r0_m
    u = np.array([0.0, 0.0, params.mass_kg * params.g, 0.0, 0.0, 0.0])
    step_ns = round(1e9 / rate_hz)
    pose_every = max(1, round(rate_hz / 100.0))
    out_every = 1 if output_hz is None else max(1, round(rate_hz / output_hz))
    n = round(duration_s * rate_hz)
    best: dict[str, float] = {}
    for _ in range(repeats):
        rng = np.random.default_rng(seed)
        est = make_estimator(estimator, params, config.estimator, x0)
        sm = FixedLagSmoother(est, lag_s, mark_all=out_every == 1)
        own: list[int] = []
        quiet: list[int] = []
        busy: list[int] = []
        for k in range(1, n + 1):
            before = sm.buffer.outputs
            sm.predict_to(k * step_ns / 1e9, u)
            f_ns, s_ns = sm.last_filter_ns, sm.last_smoother_ns
            if k % pose_every == 0:
                y = np.r_[boxplus(x0[0:4], 0.01 * rng.standard_normal(3)), x0[4:7] + 0.01 * rng.standard_normal(3),
                          0.01 * rng.standard_normal(3)]
                sm.update_all(y)
                f_ns += sm.last_filter_ns
                s_ns += sm.last_smoother_ns
            if out_every > 1 and k % out_every == 0:
                sm.mark()
            own.append(f_ns)
            (busy if sm.buffer.outputs > before else quiet).append(s_ns)
        link = float(np.median(quiet)) * 1e-3 if quiet else float("nan")
        output = float(np.median(busy)) * 1e-3
        outputs_per_s = rate_hz / out_every
        per_s = (output * outputs_per_s + (link if quiet else 0.0) * (rate_hz - outputs_per_s)) * 1e-3
        result = {"estimator_us": float(np.median(own)) * 1e-3, "link_us": link, "output_us": output,
                  "per_second_ms": per_s}
        for key, value in result.items():
            best[key] = min(best.get(key, np.inf), value)
    return best


def main() -> None:
    """``python -m qukf.experiments.smoothed``: the smoother's cost at 100 Hz (lags 0.1, 0.25,
    0.5 s) and at 1 kHz (lag 0.5 s, outputs at 100 Hz and at 1 kHz), for the coupled QUKF and
    EKF, as a markdown table."""
    rows: list[tuple[str, float, float, float, dict[str, float]]] = []
    for est in ("qukf-coupled", "ekf-coupled"):
        for lag in (0.1, 0.25, 0.5):
            rows.append((est, lag, 100.0, 100.0, smoother_cost(est, lag, 100.0)))
        rows.append((est, 0.5, 1000.0, 100.0, smoother_cost(est, 0.5, 1000.0, 100.0, duration_s=5.0)))
        rows.append((est, 0.5, 1000.0, 1000.0, smoother_cost(est, 0.5, 1000.0, None, duration_s=5.0)))
    print("| estimator | lag (s) | predictions (Hz) | outputs (Hz) | links per output | estimator µs per "
          "prediction | smoother µs per prediction without / with an output | smoother ms per s of data |")
    print("|---|---|---|---|---|---|---|---|")
    for est, lag, rate, out_hz, r in rows:
        link = "—" if np.isnan(r["link_us"]) else f"{r['link_us']:.1f}"
        print(f"| {est} | {lag:g} | {rate:g} | {out_hz:g} | {lag * rate:g} | {r['estimator_us']:.1f} | "
              f"{link} / {r['output_us']:.1f} | {r['per_second_ms']:.1f} |")


if __name__ == "__main__":
    main()
