"""Running the estimators over a :class:`~qukf.replay.stream.ReplayStream`: each one's
per-update :class:`History` (and, with a lag, its fixed-lag smoothed estimates), the window
statistics, and the whole replay (:func:`replay`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from qukf._jit import compile_tally
from qukf._memory import check_memory, release_free_memory
from qukf._progress import compiling_notice
from qukf.estimators import ESTIMATOR_NAMES, Estimator, make_estimator
from qukf.estimators.fixed_lag import FixedLagSmoother
from qukf.layout import PHYSICAL
from qukf.logs import FlightLog, LogError
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.names import DEFAULT_ESTIMATORS
from qukf.replay.calibration import Calibration, auto_window, fit_calibration
from qukf.replay.contact import contact_spans, flight_windows, without
from qukf.replay.coverage import Coverage, log_coverage
from qukf.replay.defaults import DEFAULTS_MODES, flight_config
from qukf.replay.fused import estimator_sensors, fused_set, replay_sensors
from qukf.replay.kinematics import hold
from qukf.replay.routine import WRENCH_OFFSET, HistoryRecords, StretchRunner
from qukf.replay.selfcheck import inside_band_count
from qukf.replay.stream import (
    PROGRESS_MIN_EVENTS,
    WINDOW_GRID_HZ,
    EventStep,
    LogInput,
    ReplayStream,
    _ns_float,
    build_stream,
    log_input,
)
from qukf.replay.tuning import TUNE_MODES, Tuning, tune
from qukf.vehicles import STANDARD_GRAVITY_M_S2, Vehicle

Array = NDArray[np.float64]

# Events taken before the progress bar starts: enough for every path of a filter (an update of
# each sensor, a prediction), which compile on a cold cache.
WARM_EVENTS = 8


# --- running one estimator ------------------------------------------------------------------------
def check_record_every(record_every: int) -> None:
    """:class:`LogError` unless ``record_every`` is a whole number >= 1."""
    if isinstance(record_every, bool) or not isinstance(record_every, int) or record_every < 1:
        raise LogError(f"--record-every: must be a whole number >= 1, got {record_every!r}")


def recorded_rows(n_rows: int, record_every: int) -> NDArray[np.int64]:
    """The rows of a history of ``n_rows`` whose full record is kept: every ``record_every``-th
    from row 0, and always the last (a series' end is never dropped)."""
    check_record_every(record_every)
    rows = np.arange(0, n_rows, record_every, dtype=np.int64)
    return rows if rows.size == 0 or rows[-1] == n_rows - 1 else np.append(rows, n_rows - 1)


@dataclass
class History:
    """One estimator over a replay, one row per update (row 0: the start).

    At every update: ``t`` (K,) s; ``wrench`` (K, 6) ``[F_h (N, world), M_h (N m, body)]``;
    ``nis`` (K, G) per sensor (NaN when absent): what the statistics and the self-check are
    taken on. At the recorded updates ``rows`` (R,) (indices into ``t``: every
    ``record_every``-th and the last, :func:`recorded_rows`): ``physical`` (R, 19) ``[q_wb,
    r_w, v_w, omega_b, F_h, M_h]``; ``wrench_cov`` (R, 6, 6); ``innovation`` and
    ``innovation_var`` (R, my): the innovation and the diagonal of its covariance ``S`` (NaN
    for absent sensors). ``gates`` (G,) the chi-square gate of each sensor; ``sensor_names``;
    ``residual_slices``. ``force_var`` (K, 3) N^2: the force's variances (the diagonal of its
    covariance) at every update (the reference check's band; None in a history built without it).
    """

    t: Array
    wrench: Array
    nis: Array
    rows: NDArray[np.int64]
    physical: Array
    wrench_cov: Array
    innovation: Array
    innovation_var: Array
    gates: Array
    sensor_names: tuple[str, ...]
    residual_slices: dict[str, slice]
    record_every: int = 1
    health: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    smoothed: Smoothed | None = None
    force_var: Array | None = None

    @property
    def t_recorded(self) -> Array:
        """(R,) s the times of the recorded updates."""
        return self.t[self.rows]


@dataclass
class Smoothed:
    """An estimator's fixed-lag smoothed estimates over a replay (``--smooth-lag``) at the rows
    of its :class:`History`: ``wrench`` (K, 6) at every update; ``physical`` (R, 19) and
    ``future_s`` (R,) at the recorded ones: the data past each row that its estimate saw (the
    lag, less over the last ``lag_s`` seconds and across a reset); ``wall_s`` the smoother's
    share of the replay's time; ``health`` its counters."""

    lag_s: float
    wrench: Array
    physical: Array
    future_s: Array
    wall_s: float
    health: dict[str, Any]


def _record_numbers(n_residual: int, smooth: bool) -> int:
    """The numbers (float64) of one recorded row of a :class:`History`: the state, the wrench's
    covariance, the innovation and its variance (and the smoothed state and its future)."""
    return PHYSICAL.nx + 36 + 2 * n_residual + (PHYSICAL.nx + 1 if smooth else 0)


def history_bytes(n_updates: int, n_sensors: int, n_residual: int, record_every: int, smooth: bool) -> int:
    """The bytes one estimator's :class:`History` takes for ``n_updates`` updates: the time,
    the wrench, the force's variances and the G sensors' NIS at every update, :func:`_record_numbers` at
    each recorded one; with a lag, the smoother's whole states at every update (what it hands back before
    they are thinned) and its wrench."""
    k = n_updates + 1
    r = k // record_every + 1
    per_update = 1 + 6 + 3 + n_sensors + (PHYSICAL.nx + 1 + 6 if smooth else 0)
    return 8 * (k * per_update + r * _record_numbers(n_residual, smooth))


# What the estimators' full records (the state, the wrench's covariance, the innovations, in
# timeseries.npz) may take in memory by default: a flight of 15 minutes at 100 Hz fits whole;
# a longer log keeps every N-th (--record-every auto). The statistics see every update anyway.
RECORD_BUDGET_BYTES = 64 << 20
# The estimators' own bookkeeping, the window grids and the outputs' temporaries over and above
# history_bytes (from the measured peak of a 200 MB CSV's replay).
REPLAY_MEMORY_MARGIN = 1.5


def auto_record_every(n_updates: int, n_residual: int, n_estimators: int, smooth: bool,
                      budget_bytes: int = RECORD_BUDGET_BYTES) -> int:
    """The smallest ``record_every`` whose full records, for ``n_estimators``, fit in
    ``budget_bytes`` (1 for one estimator over a log of up to 15 minutes at 100 Hz)."""
    per_row = 8 * n_estimators * _record_numbers(n_residual, smooth)
    return max(1, math.ceil((n_updates + 1) * per_row / budget_bytes))


def run_estimator(name: str, stream: ReplayStream, params: ModelParams, config: EstimatorConfig,
                  progress: bool = True, smooth_lag_s: float | None = None, record_every: int = 1,
                  stretches: bool = True) -> History:
    """Run the estimator ``name`` over ``stream`` and record its :class:`History` (the full
    record every ``record_every``-th update); with ``smooth_lag_s``, followed by its fixed-lag
    smoother (:class:`Smoothed`, one smoothed row per update). It fuses the stream's sensors
    that its model can use (:func:`~qukf.replay.fused.estimator_sensors`), and records at every
    event with a sensor's sample (a prediction only, NIS NaN, where it fuses none of them).
    ``stretches``: take the routine stretches of events in compiled calls
    (:mod:`qukf.replay.routine`; the same records, bit for bit; never with a smoother); False
    takes every event in Python (the reference the tests hold them to)."""
    own = estimator_sensors(name, stream.sensors)
    est: Estimator = make_estimator(name, params, config, stream.x0, sensors=own, t0=stream.t0)
    sm = FixedLagSmoother(est, smooth_lag_s, mark_all=False) if smooth_lag_s is not None else None
    # The calls that change the estimator go through its smoother when there is one.
    driver: Estimator | FixedLagSmoother = sm if sm is not None else est
    smoother_ns = 0
    s = est.sensors
    K = stream.n_updates + 1
    rows = recorded_rows(K, record_every)
    R = rows.size
    t = np.empty(K)
    rec = HistoryRecords(wrench=np.empty((K, 6)), force_var=np.empty((K, 3)), nis=np.full((K, len(s.names)), np.nan),
                         rows=rows, physical=np.empty((R, PHYSICAL.nx)), wrench_cov=np.empty((R, 6, 6)),
                         innovation=np.full((R, s.my), np.nan), innovation_var=np.full((R, s.my), np.nan))
    res_slices = [s.residual_slices[nm] for nm in s.names]
    w0 = WRENCH_OFFSET
    row = np.empty(PHYSICAL.nx)
    j = 0  # the next recorded row (rows[j])

    def record(k: int, present: tuple[str, ...]) -> None:
        nonlocal j
        if sm is not None:
            sm.mark()
        t[k] = est.t
        est.estimate_into(row)
        rec.wrench[k] = row[w0:]
        cov = est.wrench_cov
        rec.force_var[k] = cov.diagonal()[:3]
        if present:
            rec.nis[k] = est.nis
        if j < R and rows[j] == k:
            rec.physical[j] = row
            rec.wrench_cov[j] = cov
            nu, S = est.innovation, est.S
            if present and nu is not None and S is not None:
                d = np.diag(S)
                for g, nm in enumerate(s.names):
                    if nm in present:
                        sl = res_slices[g]
                        rec.innovation[j, sl] = nu[sl]
                        rec.innovation_var[j, sl] = d[sl]
            j += 1

    from tqdm import tqdm

    def smoother_share() -> int:
        return sm.last_smoother_ns if sm is not None else 0

    t_start = time.perf_counter()
    compiled_before = compile_tally()
    k = 1

    def tally() -> None:
        nonlocal smoother_ns
        smoother_ns += smoother_share()

    def recorded(names: tuple[str, ...]) -> None:
        nonlocal k
        record(k, names)
        k += 1

    step = EventStep(driver, stream.u0, recorded, tally, own)
    take = step.take
    events = stream.events

    # The first events take every path of the filter (and compile it on a cold cache); the bar
    # starts after them, so that its rate is the replay's.
    warm = min(len(events), WARM_EVENTS)
    with compiling_notice(f"the {name} replay", enabled=progress):
        step.start(stream.t0)
        record(0, ())
        for ev in events[:warm]:
            take(ev)
    runner = StretchRunner(est, events, rec, t) if stretches and sm is None else None
    if runner is not None and not runner.eligible.any():
        runner = None
    show = progress and len(events) >= PROGRESS_MIN_EVENTS
    with tqdm(desc=f"replay {name}", unit="event", disable=not show, mininterval=0.25, initial=warm,
              total=len(events)) as bar:
        i = warm
        while i < len(events):
            if runner is not None:
                taken, j = runner.take(i, k, j, step)
                if taken:
                    k += taken
                    i += taken
                    bar.update(taken)
                    continue
            take(events[i])
            i += 1
            bar.update(1)
    smoothed = None
    if sm is not None:
        t1 = time.perf_counter_ns()
        sm.finish()
        ts, x_s, future = sm.physical_series()
        smoother_ns += time.perf_counter_ns() - t1
        if ts.shape != t.shape or np.any(ts != t):
            raise RuntimeError(f"{name}: the smoothed rows are not at the recorded times")
        assert smooth_lag_s is not None
        smoothed = Smoothed(smooth_lag_s, x_s[:, w0:].copy(), x_s[rows], future[rows], smoother_ns * 1e-9, sm.health)
        del x_s
    # The wall time of the filter alone: without the smoother's share and numba's compilation.
    wall = (time.perf_counter() - t_start - (smoothed.wall_s if smoothed is not None else 0.0)
            - (compile_tally().seconds - compiled_before.seconds))
    return History(t=t, **rec._asdict(), gates=s.gates.copy(), sensor_names=s.names,
                   residual_slices=dict(s.residual_slices), record_every=record_every, health=est.health, wall_s=wall,
                   smoothed=smoothed)


# --- statistics -------------------------------------------------------------------------------------
def window_grid(t0: float, t1: float, hz: float = WINDOW_GRID_HZ, points: slice = slice(None)) -> Array:
    """The uniform grid (s) over [t0, t1) at ``hz`` on which a window's estimates are judged
    (at least its first point); ``points``: only those of its points (the same numbers)."""
    return t0 + np.arange(*points.indices(max(math.floor((t1 - t0) * hz), 1))) / hz


def grid_moments(t: Array, values: Array, t0: float, t1: float, hz: float = WINDOW_GRID_HZ,
                 block_points: int | None = None) -> tuple[Array, Array]:
    """The mean and the mean square (k,) of ``values`` (K, k) recorded at ``t`` (K,), held
    (zero-order) on :func:`window_grid`, without holding them there: each recorded row weighs
    as many grid points as it is held over (counted ``block_points`` grid points at a time,
    default :data:`STATS_BLOCK_ROWS`), so memory is that of the K rows, not of the grid."""
    step = STATS_BLOCK_ROWS if block_points is None else block_points
    n_grid = max(math.floor((t1 - t0) * hz), 1)

    def held_rows(points: slice) -> NDArray[np.int64]:  # the row each of these grid points holds
        return np.clip(np.searchsorted(t, window_grid(t0, t1, hz, points), side="right") - 1, 0, None)

    first, last = int(held_rows(slice(0, 1))[0]), int(held_rows(slice(n_grid - 1, n_grid))[0])
    counts = np.zeros(last - first + 1)
    for b0 in range(0, n_grid, step):
        k = held_rows(slice(b0, b0 + step))
        counts[int(k[0]) - first : int(k[-1]) - first + 1] += np.bincount(k - k[0])
    rows = values[first : last + 1]
    n = float(n_grid)
    return counts @ rows / n, np.einsum("i,ij,ij->j", counts, rows, rows) / n


def window_stats(h: History, t0: float, t1: float, wrench: Array | None = None) -> dict[str, Any]:
    """Mean and RMS (about zero) over [t0, t1) of the wrench estimate, in time (held on a grid
    of :data:`WINDOW_GRID_HZ`): force (N, world), torque (N m, body). A window that opens before
    the estimation starts is judged from the start (its ``t0`` says where it was cut).
    ``wrench``: other estimates (K, 6) at ``h``'s times (the smoothed ones; default ``h``'s own)."""
    t0 = max(t0, float(h.t[0]))
    mean, ms = grid_moments(h.t, h.wrench if wrench is None else wrench, t0, t1)
    rms = np.sqrt(ms)
    return {"t0": t0, "t1": t1, "force_mean_n": mean[:3].tolist(), "force_rms_n": rms[:3].tolist(),
            "torque_mean_nm": mean[3:].tolist(), "torque_rms_nm": rms[3:].tolist()}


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
# Rows a statistic over a whole replay takes at a time (its temporaries are this long).
STATS_BLOCK_ROWS = 1 << 16


def truth_rmse(h: History, log: FlightLog, wrench: Array | None = None) -> dict[str, float] | None:
    """RMSE per wrench component against the log's ``true_wrench`` (held at each update's
    time), over every update; None when the log has no true wrench. ``wrench``: other
    estimates (K, 6) at ``h``'s times (the smoothed ones; default ``h``'s own)."""
    if "true_wrench" not in log:
        return None
    tt, tw = log["true_wrench"].valid_samples()
    # On the estimators' integer-nanosecond clock: a log time such as 0.07000000000000001 s is
    # the instant 70 000 000 ns, the estimate's 0.07 s.
    tt_ns = _ns_float(tt)
    est = h.wrench if wrench is None else wrench
    sq = np.zeros(6)
    n = 0
    for a in range(0, h.t.size, STATS_BLOCK_ROWS):  # a block at a time: the temporaries stay small
        truth, defined = hold(tt_ns, tw, _ns_float(h.t[a : a + STATS_BLOCK_ROWS]))
        err = est[a : a + STATS_BLOCK_ROWS][defined] - truth[defined]
        sq += np.einsum("ij,ij->j", err, err)
        n += err.shape[0]
    return dict(zip(WRENCH_LABELS, (np.sqrt(sq / n) if n else np.full(6, np.nan)).tolist(), strict=True))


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
    tunings: dict[str, Tuning] = field(default_factory=dict)  # each estimator's (qukf.replay.tuning)
    contact: list[tuple[float, float]] = field(default_factory=list)  # on the ground or held (qukf.replay.contact)

    @property
    def sensors(self) -> tuple[str, ...]:
        """The sensors the replay fused (each estimator those of them its model can use: its
        history's ``sensor_names``)."""
        return self.stream.sensors

    @property
    def record_every(self) -> int:
        """Every how many updates the histories hold a full record (the same for each)."""
        return next(iter(self.histories.values())).record_every if self.histories else 1


class Recording(NamedTuple):
    """What a replay keeps of each estimator: with ``smooth_lag_s``, also its fixed-lag
    smoothed estimates (``<estimator>-smoothed`` in the summary); the full record of one update
    in ``record_every`` (default None: :func:`auto_record_every`); ``force``: run even when
    the records are estimated not to fit in the memory available."""

    smooth_lag_s: float | None = None
    record_every: int | None = None
    force: bool = False


# The default: no smoothing, the records as auto_record_every says, the memory checked.
DEFAULT_RECORDING = Recording()


class Fitting(NamedTuple):
    """What a replay takes from the log and fits to it besides the calibration's window:
    ``fit_drag`` False keeps the vehicle's drag in a calibration; ``tune`` ``"auto"`` fits the
    sensors' noise on the calibration window, ``"full"`` the wrench's random walk too
    (:mod:`qukf.replay.tuning`), ``"off"`` keeps the configuration's, None (the default) is
    ``"auto"`` when the replay fits a calibration (``calibrate``) and ``"off"`` otherwise;
    ``sensors``: the sensors fused (``--sensors``; default None: every one the log has,
    :func:`~qukf.replay.fused.replay_sensors`); ``defaults``: where the values the
    configuration leaves out come from, ``"flight"`` the rule from the vehicle and the log
    (:mod:`qukf.replay.defaults`), ``"vehicle"`` its part from the vehicle alone (a live
    stream's), ``"simulation"`` the declared defaults of qukf's simulated scenario."""

    fit_drag: bool = True
    tune: str | None = None
    sensors: tuple[str, ...] | None = None
    defaults: str = "flight"


DEFAULT_FITTING = Fitting()


def default_windows(stream: ReplayStream, calibration: Calibration | None, t_end: float,
                    contact: Sequence[tuple[float, float]] = ()) -> list[tuple[float, float]]:
    """The flight from the start without the stretches of ``contact`` (on the ground, or held;
    :func:`qukf.replay.contact.flight_windows`) and without the calibration window fitted on this
    log (the fit's own data): a window per stretch left, of at least 1 s. When none is left, the
    flight after the calibration window (or after the start), whole."""
    t0 = stream.t0
    fitted = [calibration.window_s] if calibration is not None and calibration.window_s is not None else []
    wins = [w for flight in flight_windows(t0, t_end, contact) for w in without(flight, fitted)]
    if wins:
        return wins
    t0 = max([t0] + [b for _, b in fitted])
    return [(t0, t_end)] if t_end > t0 else []


def replay(log: FlightLog, vehicle: Vehicle, estimators: Sequence[str] = DEFAULT_ESTIMATORS,
           calibrate: str | tuple[float, float] | None = None, calibration: Calibration | None = None,
           windows: Sequence[tuple[float, float]] = (), config: EstimatorConfig | None = None,
           gravity_m_s2: float = STANDARD_GRAVITY_M_S2, sample_time_s: float = 0.01, progress: bool = True,
           fitting: Fitting = DEFAULT_FITTING, recording: Recording = DEFAULT_RECORDING) -> ReplayResult:
    """Replay ``log`` (already read) with ``vehicle``.

    ``calibrate``: ``(t0, t1)`` or ``"auto"`` to fit a calibration on this log
    (:func:`~qukf.replay.calibration.fit_calibration`); or ``calibration``: one to apply
    (from another flight of the same vehicle). ``windows``: the (t0, t1) of the statistics
    (default :func:`default_windows`). ``config``: the estimators' tuning; ``fitting``: whether
    a calibration fits drag, and whether the estimators' noise is fitted on its window
    (:class:`Fitting`); ``recording``: what is kept of each estimator
    (:class:`Recording`). Every check of the inputs (vehicle, windows, calibration, and that
    the histories fit in the memory available, unless ``recording.force``) happens before the
    first estimator runs.
    """
    if fitting.tune is not None and fitting.tune not in TUNE_MODES:
        raise LogError(f"--tune: expected one of {', '.join(TUNE_MODES)}, got {fitting.tune!r}")
    tune_mode = fitting.tune if fitting.tune is not None else ("auto" if calibrate is not None else "off")
    if fitting.defaults not in DEFAULTS_MODES:
        raise LogError(f"--defaults: expected one of {', '.join(DEFAULTS_MODES)}, got {fitting.defaults!r}")
    if tune_mode != "off" and calibrate is None:
        raise LogError(f"--tune {tune_mode}: needs a contact-free window to fit on: give --calibrate T0:T1 or "
                       "--calibrate auto")
    unknown = [e for e in estimators if e not in ESTIMATOR_NAMES]
    if unknown:
        raise LogError(f"--estimators: unknown estimator {unknown[0]!r} (choose from: {', '.join(ESTIMATOR_NAMES)})")
    if not estimators:
        raise LogError("--estimators: give at least one estimator")
    if len(set(estimators)) != len(estimators):
        raise LogError(f"--estimators: an estimator is named twice in {','.join(estimators)}")
    fused = replay_sensors(log, fitting.sensors)
    own = {name: estimator_sensors(name, fused) for name in estimators}
    u_in = log_input(log, vehicle)
    cov = log_coverage(log, fused, u_in.stream, u_in.t)
    cal = calibration
    if cal is not None and cal.vehicle and cal.vehicle != vehicle.name:
        raise LogError(f"--calibration: the calibration is of the vehicle {cal.vehicle!r}, this replay's vehicle is "
                       f"{vehicle.name!r}")
    if calibrate is not None:
        if calibrate == "auto":
            window, rule = auto_window(log, u_in.t, u_in.u, vehicle.mass_kg * gravity_m_s2)
        elif isinstance(calibrate, tuple):
            window, rule = calibrate, "manual"
            cov.check_window(*window, "--calibrate")
        else:
            raise LogError(f"--calibrate: expected T0:T1 or auto, got {calibrate!r}")
        cal = fit_calibration(log, u_in.t, u_in.u, vehicle, window, gravity_m_s2, rule,
                              fit_drag=fitting.fit_drag)
    stream = build_stream(log, u_in, cal, fused)
    release_free_memory()  # what building the events freed (the merge's temporaries)
    t_end = log.span_s[1]
    contact = contact_spans(log, u_in.t, u_in.u, vehicle.mass_kg * gravity_m_s2, t_end)
    wins = [tuple(w) for w in windows] if windows else default_windows(stream, cal if calibrate is not None else None,
                                                                       t_end, contact)
    for a, b in wins:
        if b <= stream.t0 or a >= t_end:
            raise LogError(f"--window {a:g}:{b:g}: outside the replay ({stream.t0:.3f} .. {t_end:.3f} s)")
        if windows:
            cov.check_window(a, b, "--window")
    params = ModelParams.from_vehicle(vehicle, gravity_m_s2, sample_time_s,
                                      cal.drag_n_per_m_s if cal is not None else None)
    cfg, sources = flight_config(config if config is not None else EstimatorConfig(), vehicle, gravity_m_s2, log,
                                 fused, fitting.defaults)
    smooth_lag_s, record_every, force = recording
    if smooth_lag_s is not None and not (math.isfinite(smooth_lag_s) and smooth_lag_s >= 0.0):
        raise LogError(f"--smooth-lag: must be a finite number of seconds >= 0, got {smooth_lag_s!r}")
    my = {name: fused_set(s).my for name, s in own.items()}
    smooth = smooth_lag_s is not None
    every = record_every if record_every is not None else auto_record_every(stream.n_updates, max(my.values()),
                                                                            len(estimators), smooth)
    check_record_every(every)
    if not force:
        need = sum(history_bytes(stream.n_updates, len(own[name]), my[name], every, smooth) for name in estimators)
        check_memory(int(REPLAY_MEMORY_MARGIN * need),
                     f"the replay's records ({stream.n_updates} updates, {len(estimators)} estimators, every "
                     f"{every} recorded)", "give fewer --estimators or a larger --record-every, or insist with --force")
    tune_window = cal.window_s if calibrate is not None and cal is not None else None
    tunings = {name: tune(name, tune_mode, log, u_in, cal, params, cfg, tune_window, progress, fused, sources,
                          required=fitting.tune is not None) for name in estimators}
    histories = {}
    for name in estimators:
        histories[name] = run_estimator(name, stream, params, tunings[name].config, progress, smooth_lag_s, every)
        release_free_memory()
    return ReplayResult(log, vehicle, u_in, stream, cal, [(float(a), float(b)) for a, b in wins], histories,
                        calibration_fitted=calibrate is not None, params=params, coverage=cov, tunings=tunings,
                        contact=contact)
