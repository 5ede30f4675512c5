"""Running the estimators over a :class:`~qukf.replay.stream.ReplayStream`: each one's
per-update :class:`History` (and, with a lag, its fixed-lag smoothed estimates), the window
statistics, and the whole replay (:func:`replay`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qukf._jit import compile_tally
from qukf._progress import compiling_notice
from qukf.estimators import ESTIMATOR_NAMES, Estimator, make_estimator
from qukf.estimators.fixed_lag import FixedLagSmoother
from qukf.layout import PHYSICAL
from qukf.logs import FlightLog, LogError
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.replay.calibration import (
    Calibration,
    auto_window,
    fit_calibration,
    hold,
    kinematics,
)
from qukf.replay.coverage import Coverage, log_coverage
from qukf.replay.selfcheck import inside_band_count
from qukf.replay.stream import (
    DEFAULT_ESTIMATORS,
    FUSED,
    PROGRESS_MIN_EVENTS,
    WINDOW_GRID_HZ,
    LogInput,
    ReplayStream,
    _ns,
    build_stream,
    log_input,
)
from qukf.vehicles import STANDARD_GRAVITY_M_S2, Vehicle

Array = NDArray[np.float64]

# Events taken before the progress bar starts: enough for every path of a filter (an update of
# each sensor, a prediction), which compile on a cold cache.
WARM_EVENTS = 8


# --- running one estimator ------------------------------------------------------------------------
@dataclass
class History:
    """One estimator over a replay, one row per update (row 0: the start).

    ``t`` (K,) s; ``physical`` (K, 19) ``[q_wb, r_w, v_w, omega_b, F_h (N, world), M_h (N m,
    body)]``; ``x`` (K, nx) the filter's own state and ``P`` (K, n, n) its error covariance
    after each update (what a fixed-lag smoother needs); ``wrench_cov`` (K, 6, 6); ``nis``
    (K, G) per sensor (NaN when absent); ``innovation`` and ``innovation_var`` (K, my): the
    innovation and the diagonal of its covariance ``S`` (NaN for absent sensors);
    ``gates`` (G,) the chi-square gate of each sensor; ``sensor_names``; ``residual_slices``.
    """

    t: Array
    physical: Array
    x: Array
    P: Array
    wrench_cov: Array
    nis: Array
    innovation: Array
    innovation_var: Array
    gates: Array
    sensor_names: tuple[str, ...]
    residual_slices: dict[str, slice]
    health: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    smoothed: Smoothed | None = None


@dataclass
class Smoothed:
    """An estimator's fixed-lag smoothed estimates over a replay (``--smooth-lag``), one row per
    row of its :class:`History` (the same times): ``physical`` (K, 19), ``future_s`` (K,) the
    data past each row that its estimate saw (the lag, less over the last ``lag_s`` seconds and
    across a reset); ``wall_s`` the smoother's share of the replay's time; ``health`` its counters."""

    lag_s: float
    physical: Array
    future_s: Array
    wall_s: float
    health: dict[str, Any]


def run_estimator(name: str, stream: ReplayStream, params: ModelParams, config: EstimatorConfig,
                  progress: bool = True, smooth_lag_s: float | None = None) -> History:
    """Run the estimator ``name`` over ``stream`` and record its :class:`History`; with
    ``smooth_lag_s``, followed by its fixed-lag smoother (:class:`Smoothed`, one smoothed row
    per recorded row)."""
    est: Estimator = make_estimator(name, params, config, stream.x0, sensors=FUSED, t0=stream.t0)
    sm = FixedLagSmoother(est, smooth_lag_s, mark_all=False) if smooth_lag_s is not None else None
    # The calls that change the estimator go through its smoother when there is one.
    driver: Estimator | FixedLagSmoother = sm if sm is not None else est
    smoother_ns = 0
    s = est.sensors
    K = stream.n_updates + 1
    n = est.P.shape[0]
    t = np.empty(K)
    phys = np.empty((K, PHYSICAL.nx))
    xs = np.empty((K, est.x.shape[0]))
    Ps = np.empty((K, n, n))
    nis = np.full((K, len(s.names)), np.nan)
    innov = np.full((K, s.my), np.nan)
    innov_var = np.full((K, s.my), np.nan)
    res_slices = [s.residual_slices[nm] for nm in s.names]
    W = est.model.wrench_jacobian(est.params)

    def record(k: int, present: tuple[str, ...]) -> None:
        if sm is not None:
            sm.mark()
        t[k] = est.t
        est.estimate_into(phys[k])
        xs[k] = est.x
        Ps[k] = est.P
        if present:
            nis[k] = est.nis
            nu, S = est.innovation, est.S
            if nu is not None and S is not None:
                d = np.diag(S)
                for g, nm in enumerate(s.names):
                    if nm in present:
                        sl = res_slices[g]
                        innov[k, sl] = nu[sl]
                        innov_var[k, sl] = d[sl]

    from tqdm import tqdm

    def smoother_share() -> int:
        return sm.last_smoother_ns if sm is not None else 0

    t_start = time.perf_counter()
    compiled_before = compile_tally()
    held = stream.u0
    k = 1

    def take(ev: Any) -> None:
        nonlocal smoother_ns, held, k
        if ev.y is not None:
            driver.update(ev.names, ev.y, ev.t)
            smoother_ns += smoother_share()
            record(k, ev.names)
            k += 1
        if ev.u is not None:
            driver.predict_to(ev.t, held)  # up to t under the input held so far (nothing if just updated)
            smoother_ns += smoother_share()
            driver.predict_to(ev.t, ev.u)  # zero interval: the new input holds from t on
            smoother_ns += smoother_share()
            held = ev.u

    # The first events take every path of the filter (and compile it on a cold cache); the bar
    # starts after them, so that its rate is the replay's.
    warm = min(len(stream.events), WARM_EVENTS)
    with compiling_notice(f"the {name} replay", enabled=progress):
        driver.predict_to(stream.t0, stream.u0)
        smoother_ns += smoother_share()
        record(0, ())
        for ev in stream.events[:warm]:
            take(ev)
    show = progress and len(stream.events) >= PROGRESS_MIN_EVENTS
    for ev in tqdm(stream.events[warm:], desc=f"replay {name}", unit="event", disable=not show, mininterval=0.25,
                   initial=warm, total=len(stream.events)):
        take(ev)
    smoothed = None
    if sm is not None:
        t1 = time.perf_counter_ns()
        sm.finish()
        ts, x_s, future = sm.physical_series()
        smoother_ns += time.perf_counter_ns() - t1
        if ts.shape != t.shape or np.any(ts != t):
            raise RuntimeError(f"{name}: the smoothed rows are not at the recorded times")
        assert smooth_lag_s is not None
        smoothed = Smoothed(smooth_lag_s, x_s, future, smoother_ns * 1e-9, sm.health)
    # The wall time of the filter alone: without the smoother's share and numba's compilation.
    wall = (time.perf_counter() - t_start - (smoothed.wall_s if smoothed is not None else 0.0)
            - (compile_tally().seconds - compiled_before.seconds))
    wrench_cov = np.einsum("ij,kjl,ml->kim", W, Ps, W)
    return History(t, phys, xs, Ps, wrench_cov, nis, innov, innov_var, s.gates.copy(), s.names,
                   dict(s.residual_slices), est.health, wall, smoothed)


# --- statistics -------------------------------------------------------------------------------------
def on_grid(t: Array, values: Array, t0: float, t1: float, hz: float = WINDOW_GRID_HZ) -> Array:
    """``values`` (K, ...) recorded at ``t`` (K,) held (zero-order) on a uniform grid over [t0, t1)."""
    tg = t0 + np.arange(max(math.floor((t1 - t0) * hz), 1)) / hz
    out, _ = hold(t, values, tg)
    return out


def window_stats(h: History, t0: float, t1: float, physical: Array | None = None) -> dict[str, Any]:
    """Mean and RMS (about zero) over [t0, t1) of the wrench estimate, in time (held on a grid
    of :data:`WINDOW_GRID_HZ`): force (N, world), torque (N m, body). A window that opens before
    the estimation starts is judged from the start (its ``t0`` says where it was cut).
    ``physical``: other estimates at ``h``'s times (the smoothed ones; default ``h``'s own)."""
    t0 = max(t0, float(h.t[0]))
    est = h.physical if physical is None else physical
    w = on_grid(h.t, est[:, PHYSICAL.slice("F_h").start :], t0, t1)
    f, m = w[:, :3], w[:, 3:]
    return {"t0": t0, "t1": t1,
            "force_mean_n": f.mean(axis=0).tolist(), "force_rms_n": np.sqrt(np.mean(f**2, axis=0)).tolist(),
            "torque_mean_nm": m.mean(axis=0).tolist(), "torque_rms_nm": np.sqrt(np.mean(m**2, axis=0)).tolist()}


def nis_inside_fraction(h: History) -> float:
    """The share of the sensors' NIS values (every sensor of every update) inside
    ``chi2.ppf(NIS_BAND, dof)`` (NaN without updates)."""
    inside = total = 0
    for g, name in enumerate(h.sensor_names):
        v = h.nis[:, g]
        v = v[np.isfinite(v)]
        inside += inside_band_count(v, h.residual_slices[name].stop - h.residual_slices[name].start)
        total += v.size
    return inside / total if total else math.nan


WRENCH_LABELS = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")


def truth_rmse(h: History, log: FlightLog, physical: Array | None = None) -> dict[str, float] | None:
    """RMSE per wrench component against the log's ``true_wrench`` (held at each update's
    time), over every update; None when the log has no true wrench. ``physical``: other
    estimates at ``h``'s times (the smoothed ones; default ``h``'s own)."""
    if "true_wrench" not in log:
        return None
    tt, tw = log["true_wrench"].valid_samples()
    # On the estimators' integer-nanosecond clock: a log time such as 0.07000000000000001 s is
    # the instant 70 000 000 ns, the estimate's 0.07 s.
    truth, defined = hold(_ns(tt).astype(np.float64), tw, _ns(h.t).astype(np.float64))
    est = h.physical if physical is None else physical
    err = est[defined, PHYSICAL.slice("F_h").start :] - truth[defined]
    return dict(zip(WRENCH_LABELS, np.sqrt(np.mean(err**2, axis=0)).tolist(), strict=True))


# --- the whole replay ---------------------------------------------------------------------------
@dataclass
class ReplayResult:
    """Everything a replay computed (what :func:`summary` and the outputs are made of)."""

    log: FlightLog
    vehicle: Vehicle
    input: LogInput
    stream: ReplayStream
    calibration: Calibration | None
    windows: list[tuple[float, float]]
    histories: dict[str, History]
    calibration_fitted: bool = False  # True: fitted on this log (its window is this log's)
    parse_s: float = 0.0
    params: ModelParams | None = None
    coverage: Coverage | None = None  # what the log covers (qukf.replay.coverage)


def parse_window(text: str, option: str) -> tuple[float, float]:
    """``"T0:T1"`` -> ``(T0, T1)`` in s, ``T0 < T1``; :class:`LogError` naming the option."""
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a, b = float(parts[0]), float(parts[1])
    except ValueError:
        raise LogError(f"{option}: expected T0:T1 in seconds, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and a < b):
        raise LogError(f"{option}: expected T0:T1 with T0 < T1, got {text!r}")
    return a, b


def default_windows(stream: ReplayStream, calibration: Calibration | None, t_end: float) -> list[tuple[float, float]]:
    """One window: the whole flight after the calibration window (or after the start)."""
    t0 = stream.t0
    if calibration is not None and calibration.window_s is not None:
        t0 = max(t0, calibration.window_s[1])
    return [(t0, t_end)] if t_end > t0 else []


def replay(log: FlightLog, vehicle: Vehicle, estimators: Sequence[str] = DEFAULT_ESTIMATORS,
           calibrate: str | tuple[float, float] | None = None, calibration: Calibration | None = None,
           windows: Sequence[tuple[float, float]] = (), config: EstimatorConfig | None = None,
           gravity_m_s2: float = STANDARD_GRAVITY_M_S2, sample_time_s: float = 0.01, progress: bool = True,
           fit_drag: bool = True, smooth_lag_s: float | None = None) -> ReplayResult:
    """Replay ``log`` (already read) with ``vehicle``.

    ``calibrate``: ``(t0, t1)`` or ``"auto"`` to fit a calibration on this log
    (:func:`~qukf.replay.calibration.fit_calibration`); or ``calibration``: one to apply
    (from another flight of the same vehicle). ``windows``: the (t0, t1) of the statistics
    (default :func:`default_windows`). ``config``: the estimators' tuning; ``fit_drag`` False
    keeps the vehicle's drag in a fit; ``smooth_lag_s``: also each estimator's fixed-lag
    smoothed estimates (``<estimator>-smoothed`` in the summary). Every check of the
    inputs (vehicle, windows, calibration) happens before the first estimator runs.
    """
    unknown = [e for e in estimators if e not in ESTIMATOR_NAMES]
    if unknown:
        raise LogError(f"--estimators: unknown estimator {unknown[0]!r} (choose from: {', '.join(ESTIMATOR_NAMES)})")
    if not estimators:
        raise LogError("--estimators: give at least one estimator")
    if len(set(estimators)) != len(estimators):
        raise LogError(f"--estimators: an estimator is named twice in {','.join(estimators)}")
    u_in = log_input(log, vehicle)
    cov = log_coverage(log, FUSED, u_in.stream, u_in.t)
    cal = calibration
    if cal is not None and cal.vehicle and cal.vehicle != vehicle.name:
        raise LogError(f"--calibration: the calibration is of the vehicle {cal.vehicle!r}, this replay's vehicle is "
                       f"{vehicle.name!r}")
    if calibrate is not None:
        kin = kinematics(log, u_in.t, u_in.u)
        if calibrate == "auto":
            window, rule = auto_window(log, u_in.t, u_in.u, kin)
        elif isinstance(calibrate, tuple):
            window, rule = calibrate, "manual"
            cov.check_window(*window, "--calibrate")
        else:
            raise LogError(f"--calibrate: expected T0:T1 or auto, got {calibrate!r}")
        cal = fit_calibration(log, u_in.t, u_in.u, vehicle, window, gravity_m_s2, rule, kin, fit_drag=fit_drag)
    stream = build_stream(log, u_in, cal)
    t_end = log.span_s[1]
    wins = [tuple(w) for w in windows] if windows else default_windows(stream, cal if calibrate is not None else None,
                                                                       t_end)
    for a, b in wins:
        if b <= stream.t0 or a >= t_end:
            raise LogError(f"--window {a:g}:{b:g}: outside the replay ({stream.t0:.3f} .. {t_end:.3f} s)")
        if windows:
            cov.check_window(a, b, "--window")
    params = ModelParams.from_vehicle(vehicle, gravity_m_s2, sample_time_s,
                                      cal.drag_n_per_m_s if cal is not None else None)
    cfg = config if config is not None else EstimatorConfig()
    if smooth_lag_s is not None and not (math.isfinite(smooth_lag_s) and smooth_lag_s >= 0.0):
        raise LogError(f"--smooth-lag: must be a finite number of seconds >= 0, got {smooth_lag_s!r}")
    histories = {name: run_estimator(name, stream, params, cfg, progress, smooth_lag_s) for name in estimators}
    return ReplayResult(log, vehicle, u_in, stream, cal, [(float(a), float(b)) for a, b in wins], histories,
                        calibration_fitted=calibrate is not None, params=params, coverage=cov)
