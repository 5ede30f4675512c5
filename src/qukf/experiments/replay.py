"""``qukf replay``: the estimators on a logged flight, on the log's own time line.

    qukf replay LOG [--format acsl|csv|ulog] [--vehicle NAME|FILE|from-log [--mass-kg M]] [--mocap FILE]
                    [--calibrate T0:T1 | --calibrate auto | --calibration FILE] [--estimators NAME,...]
                    [--window T0:T1 ...] [--config FILE] [--out DIR] [--no-progress]

Times are in seconds from the log's first sample (:attr:`qukf.logs.FlightLog.time_origin`).

What is fed to the estimators
-----------------------------
* **Measurements**: the log's ``attitude``, ``position`` and ``rate`` streams (the paper's
  sensor set, :data:`FUSED`), each sample at its own time stamp, through the asynchronous API
  (:meth:`~qukf.estimators.Estimator.update`): samples of several sensors with the same time
  stamp are fused together in one update, the others as they come, so sensors at different
  rates are fused as they arrive. A repeated (stale) sample is not a measurement: it is skipped
  (the estimate is only predicted over it) and counted; a sample with a NaN field is dropped
  and counted. ``velocity`` and ``accelerometer`` stay in the stream but are not fused (no
  velocity sensor unit exists yet; the accelerometer belongs to the IMU work).
* **Input** ``u = [F_b, M_b]`` (body), held from each input sample until the next (zero-order
  hold), from the first of: ``rotor_thrust`` (N per rotor, clipped to ``[0, thrust_max_n]``
  of each rotor: a log of the allocation's requests leaves the motors' range when they
  saturate; through the vehicle's effectiveness matrix), ``motor_command`` (PX4's normalised
  commands clipped to 0..1, times each rotor's ``thrust_max_n``: a linear thrust model, PX4's
  own with ``THR_MDL_FAC`` 0 and jMAVSim's), ``thrust_torque`` (total thrust along body z and
  three torques). The rows clipped are counted. The vehicle's rotor count must match the log's. The calibration
  (:mod:`qukf.experiments.calibration`) is applied to it and its drag replaces the vehicle's.
* **Discretisation**: every prediction runs over its own interval (``predict_to(t, u)``), so a
  log at irregular rates is integrated on its own time line.
* **Initial state**: at the first instant every fused sensor has had a valid sample, from the
  latest sample of each (:func:`~qukf.estimators.initial_state`), the velocity from the log's
  ``velocity`` stream when it has one there (else zero), the wrench zero, ``P0`` configured.

Per-step history (:class:`History`: times, filtered model state and covariance after every
update) is kept, so that a fixed-lag smoother can be run over a replay later.

Outputs in DIR (written aside and moved in, never half-written): ``timeseries.npz``,
``replay.json`` (:func:`summary`), ``calibration.json`` when a calibration is used, and the
figures of :mod:`qukf.experiments.replay_figures`.

``qukf simulate --export-csv FILE`` (:func:`export_csv`) writes a simulated run in the CSV
schema (:mod:`qukf.logs.csvlog`), with the measured input the estimators got and the true
wrench: replaying it gives the in-loop estimator's numbers again.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import shutil
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from qukf._jit import compile_tally
from qukf._progress import compiling_notice
from qukf.configio import ConfigError
from qukf.estimators import ESTIMATOR_NAMES, Estimator, initial_state, make_estimator
from qukf.estimators.smoothing import FixedLagSmoother
from qukf.experiments.calibration import (
    Calibration,
    auto_window,
    fit_calibration,
    hold,
    kinematics,
    load_calibration,
    write_json_atomic,
)
from qukf.experiments.smoothed import smoothed_name
from qukf.filters.base import FilterInputError
from qukf.layout import PHYSICAL
from qukf.logs import FlightLog, LogError, body_wrench_from_thrust_torque, px4_rotor_geometry, read_log, write_csv
from qukf.models.params import EstimatorConfig, ModelParams
from qukf.sensors import UNITS, SensorSet
from qukf.vehicles import DEFAULT_VEHICLE, Rotor, Vehicle, resolve_vehicle

if TYPE_CHECKING:
    from qukf.sim.loop import SimResult

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

FUSED: tuple[str, ...] = ("attitude", "position", "rate")
DEFAULT_ESTIMATORS: tuple[str, ...] = ("qukf-coupled",)
FROM_LOG = "from-log"
# The default vehicle of each log format (a ULog has none: its vehicle must be named).
DEFAULT_VEHICLES = {"acsl": "acsl-x8", "csv": DEFAULT_VEHICLE}
# The estimates are resampled on this grid (zero-order hold of the posterior) for the window
# statistics, so that a mean is a mean over time whatever the rate of the updates (Hz).
WINDOW_GRID_HZ = 100.0
# The two-sided band of nis_inside_fraction: a consistent filter has this share of its NIS
# values inside chi2.ppf([0.025, 0.975], dof).
NIS_BAND = (0.025, 0.975)
# Events taken before the progress bar starts: enough for every path of a filter (an update of
# each sensor, a prediction), which compile on a cold cache.
WARM_EVENTS = 8
# A progress bar is shown from this many events on (about 25 s of an ACSL log with mocap).
PROGRESS_MIN_EVENTS = 5000
FIGURE_NAMES = ("replay_wrench.png", "replay_innovations.png", "replay_path.png")


# --- the vehicle --------------------------------------------------------------------------------
def disc_inertia(mass_kg: float, radius_m: float) -> tuple[tuple[float, float, float], ...]:
    """The inertia (kg m^2) of a uniform disc of the vehicle's mass and the radius of its
    farthest rotor: ``diag(m r^2/4, m r^2/4, m r^2/2)``. A rough default where the log states
    no inertia (jMAVSim's quadrotor: 0.0054 and 0.011 against its true 0.005 and 0.009)."""
    a = mass_kg * radius_m**2
    return ((a / 4, 0.0, 0.0), (0.0, a / 4, 0.0), (0.0, 0.0, a / 2))


def vehicle_from_log(log: FlightLog, mass_kg: float | None,
                     inertia_kg_m2: Sequence[float] | None = None) -> Vehicle:
    """A vehicle from the log's PX4 ``CA_ROTOR*`` parameters (:func:`qukf.logs.px4_rotor_geometry`:
    positions, axes, yaw torque per thrust; ``CA_ROTOR{i}_CT`` as each rotor's thrust at full
    command), with the mass ``mass_kg`` (the log does not state it) and the diagonal inertia
    ``inertia_kg_m2`` (default :func:`disc_inertia`). No drag."""
    if mass_kg is None:
        raise LogError("--vehicle from-log needs --mass-kg M (a log does not state the vehicle's mass)")
    if not log.parameters:
        raise LogError(f"{log.path}: --vehicle from-log needs a log with PX4 parameters (a ULog); this {log.format} "
                       f"log has none")
    try:
        geometry = px4_rotor_geometry(log.parameters)
    except LogError as exc:
        raise LogError(f"{log.path}: --vehicle from-log: {exc}") from None
    assert geometry.max_thrust_n is not None  # px4_rotor_geometry always sets it
    if inertia_kg_m2 is None:
        J = disc_inertia(mass_kg, float(np.max(np.linalg.norm(geometry.position_m, axis=1))))
    else:
        jx, jy, jz = (float(v) for v in inertia_kg_m2)
        J = ((jx, 0.0, 0.0), (0.0, jy, 0.0), (0.0, 0.0, jz))
    rotors = tuple(Rotor(position_m=tuple(map(float, geometry.position_m[i])),  # type: ignore[arg-type]
                         axis=tuple(map(float, geometry.axis[i])),  # type: ignore[arg-type]
                         spin=int(geometry.spin[i]), torque_per_thrust_m=float(geometry.torque_per_thrust_m[i]),
                         thrust_min_n=0.0, thrust_max_n=float(geometry.max_thrust_n[i]))
                   for i in range(geometry.n_rotors))
    try:
        return Vehicle(name=FROM_LOG, mass_kg=float(mass_kg), inertia_kg_m2=J, rotor=rotors)  # type: ignore[arg-type]
    except ConfigError as exc:
        raise LogError(f"--vehicle from-log: {exc}") from None


def replay_vehicle(spec: str | None, log: FlightLog, mass_kg: float | None = None,
                   inertia_kg_m2: Sequence[float] | None = None) -> Vehicle:
    """The vehicle of a replay: ``spec`` (a preset, a vehicle file or ``from-log``), by default
    the log format's (:data:`DEFAULT_VEHICLES`); ``mass_kg`` replaces a preset's mass."""
    if spec is None:
        if log.format not in DEFAULT_VEHICLES:
            raise LogError(f"{log.path}: a {log.format} log names no vehicle: give --vehicle NAME|FILE, or "
                           f"--vehicle {FROM_LOG} --mass-kg M")
        spec = DEFAULT_VEHICLES[log.format]
    if spec == FROM_LOG:
        return vehicle_from_log(log, mass_kg, inertia_kg_m2)
    try:
        v = resolve_vehicle(spec)
        if mass_kg is not None:
            v = dataclasses.replace(v, mass_kg=float(mass_kg))
        if inertia_kg_m2 is not None:
            jx, jy, jz = (float(x) for x in inertia_kg_m2)
            v = dataclasses.replace(v, inertia_kg_m2=((jx, 0.0, 0.0), (0.0, jy, 0.0), (0.0, 0.0, jz)))
    except ConfigError as exc:
        raise LogError(f"--vehicle: {exc}") from None
    return v


# --- the input --------------------------------------------------------------------------------
@dataclass(frozen=True)
class LogInput:
    """The logged input ``u = [F_b (N), M_b (N m)]`` (N, 6) body, held from ``t[i]`` (s) until
    ``t[i + 1]``; ``source`` says which stream it came from; ``clipped_rows``: rows with a rotor
    thrust clipped to its limit; ``dropped_rows``: stale or NaN rows left out."""

    t: Array
    u: Array
    source: str
    clipped_rows: int = 0
    dropped_rows: int = 0


def _rotor_count_check(log: FlightLog, vehicle: Vehicle, stream: str) -> None:
    k = log[stream].width
    if k != vehicle.n_rotors:
        raise LogError(f"{log.path}: the vehicle {vehicle.name!r} has {vehicle.n_rotors} rotors, the log's {stream} "
                       f"has {k} columns ({', '.join(log[stream].columns)})")


def log_input(log: FlightLog, vehicle: Vehicle) -> LogInput:
    """The input of the log through the vehicle (see the module docstring for the order of
    preference); :class:`LogError` when the rotor count does not match or the log has none."""
    for name in ("rotor_thrust", "motor_command"):
        if name in log:
            _rotor_count_check(log, vehicle, name)
    E = vehicle.effectiveness()
    hi = vehicle.thrust_max_n
    for name in ("rotor_thrust", "motor_command", "thrust_torque"):
        if name not in log:
            continue
        s = log[name]
        valid = s.valid
        t, v = s.t[valid], s.values[valid]
        clipped = 0
        if name == "thrust_torque":
            u = body_wrench_from_thrust_torque(v)
        else:
            top = 1.0 if name == "motor_command" else hi
            thrust = np.clip(v, 0.0, top) * (hi if name == "motor_command" else 1.0)
            clipped = int(np.count_nonzero(np.any((v > top) | (v < 0.0), axis=1)))
            u = thrust @ E.T
        t, u = _last_per_time(t, u)
        if t.size == 0:
            raise LogError(f"{log.path}: the {name} stream has no valid sample")
        return LogInput(t, u, f"{name} ({s.source})", clipped, int(np.count_nonzero(~valid)))
    raise LogError(f"{log.path}: the log has no input (no rotor_thrust, motor_command or thrust_torque stream)")


def _last_per_time(t: Array, v: Array) -> tuple[Array, Array]:
    """Rows with equal time stamps reduced to the last (the value held from then on)."""
    keep = np.ones(t.shape, dtype=np.bool_)
    keep[:-1] = np.diff(t) > 0.0
    return t[keep], v[keep]


# --- the measurement events -----------------------------------------------------------------------
@dataclass(frozen=True)
class SampleCounts:
    """Per fused sensor: rows in the log, stale rows (repeats), rows with NaN (dropped)."""

    rows: dict[str, int]
    stale: dict[str, int]
    dropped: dict[str, int]

    @property
    def totals(self) -> tuple[int, int, int]:
        return sum(self.rows.values()), sum(self.stale.values()), sum(self.dropped.values())


@dataclass(frozen=True)
class Event:
    """One instant of the replay: ``t`` s; the sensors sampled then (``names``, their
    measurements concatenated in ``y``), or none; the input held from then on, or None."""

    t: float
    names: tuple[str, ...]
    y: Array | None
    u: Array | None


@dataclass(frozen=True)
class ReplayStream:
    """What the replay runs on: the start (``t0`` s, the physical ``x0`` (19,), the input held
    from ``t0``) and the events after it, in time order, with the sample counts."""

    t0: float
    x0: Array
    u0: Array
    events: list[Event]
    counts: SampleCounts
    n_updates: int


def _ns(t: Array) -> NDArray[np.int64]:
    return np.round(np.asarray(t) * 1e9).astype(np.int64)


def build_stream(log: FlightLog, u_in: LogInput, calibration: Calibration | None) -> ReplayStream:
    """The events of the replay (see the module docstring); :class:`LogError` when a fused
    sensor has no valid sample."""
    rows, stale, dropped = {}, {}, {}
    samples: dict[str, tuple[NDArray[np.int64], Array]] = {}
    for name in FUSED:
        s = log.require(name)
        rows[name], stale[name] = s.n, s.stale_count
        dropped[name] = int(np.count_nonzero(s.fresh & s.nan_mask))
        t, v = s.valid_samples()
        if t.size == 0:
            raise LogError(f"{log.path}: the {name} stream has no valid sample")
        tn = _ns(t)
        keep = np.ones(tn.shape, dtype=np.bool_)
        keep[1:] = np.diff(tn) > 0  # two samples at one instant: the first is the measurement
        stale[name] += int(np.count_nonzero(~keep))
        samples[name] = (tn[keep], v[keep])
    u_t = _ns(u_in.t)
    u = calibration.apply(u_in.u) if calibration is not None else u_in.u
    t0_ns = max(max(int(tn[0]) for tn, _ in samples.values()), int(u_t[0]))
    sensors = SensorSet(tuple(UNITS[n] for n in FUSED), PHYSICAL)
    y0 = np.empty(sensors.ny)
    for name, (tn, v) in samples.items():
        y0[sensors.y_slices[name]] = v[np.searchsorted(tn, t0_ns, side="right") - 1]
    x0 = initial_state(sensors, y0)
    if "velocity" in log:
        tv, vv = log["velocity"].valid_samples()
        k = np.searchsorted(_ns(tv), t0_ns, side="right") - 1
        if k >= 0:
            x0[PHYSICAL.slice("v_w")] = vv[k]
    u0 = u[np.searchsorted(u_t, t0_ns, side="right") - 1]
    # Merge: (time, order, stream index, row); sensors before the input at one instant, so that
    # a sample at t is fused under the input held before t, and the new input holds from t on.
    keys_t, keys_o, keys_r = [], [], []
    for j, name in enumerate(FUSED):
        tn, _ = samples[name]
        sel = tn > t0_ns
        keys_t.append(tn[sel])
        keys_o.append(np.full(int(sel.sum()), j))
        keys_r.append(np.flatnonzero(sel))
    sel = u_t > t0_ns
    keys_t.append(u_t[sel])
    keys_o.append(np.full(int(sel.sum()), len(FUSED)))
    keys_r.append(np.flatnonzero(sel))
    kt, ko, kr = (np.concatenate(a) for a in (keys_t, keys_o, keys_r))
    order = np.lexsort((ko, kt))
    kt, ko, kr = kt[order], ko[order], kr[order]
    events: list[Event] = []
    n_updates = 0
    starts = np.flatnonzero(np.concatenate([[True], np.diff(kt) > 0])) if kt.size else np.zeros(0, dtype=np.int64)
    bounds = np.append(starts, kt.size)
    for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
        names: list[str] = []
        parts: list[Array] = []
        u_new = None
        for o, r in zip(ko[a:b].tolist(), kr[a:b].tolist(), strict=True):
            if o == len(FUSED):
                u_new = u[r]
            else:
                names.append(FUSED[o])
                parts.append(samples[FUSED[o]][1][r])
        y = np.concatenate(parts) if parts else None
        n_updates += y is not None
        events.append(Event(int(kt[a]) / 1e9, tuple(names), y, u_new))
    return ReplayStream(t0_ns / 1e9, x0, u0, events, SampleCounts(rows, stale, dropped), n_updates)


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
    from scipy.stats import chi2

    inside = total = 0
    for g, name in enumerate(h.sensor_names):
        dof = h.residual_slices[name].stop - h.residual_slices[name].start
        lo, hi = chi2.ppf(NIS_BAND, dof)
        v = h.nis[:, g]
        v = v[np.isfinite(v)]
        inside += int(np.count_nonzero((v >= lo) & (v <= hi)))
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
           gravity_m_s2: float = 9.81, sample_time_s: float = 0.01, progress: bool = True,
           fit_drag: bool = True, smooth_lag_s: float | None = None) -> ReplayResult:
    """Replay ``log`` (already read) with ``vehicle``.

    ``calibrate``: ``(t0, t1)`` or ``"auto"`` to fit a calibration on this log
    (:func:`~qukf.experiments.calibration.fit_calibration`); or ``calibration``: one to apply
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
    drag = cal.drag_n_per_m_s if cal is not None else tuple(vehicle.drag_n_per_m_s)
    params = ModelParams(mass_kg=vehicle.mass_kg, inertia=vehicle.inertia_kg_m2, g=gravity_m_s2,
                         T=sample_time_s, drag_n_per_m_s=drag)  # type: ignore[arg-type]
    cfg = config if config is not None else EstimatorConfig()
    if smooth_lag_s is not None and not (math.isfinite(smooth_lag_s) and smooth_lag_s >= 0.0):
        raise LogError(f"--smooth-lag: must be a finite number of seconds >= 0, got {smooth_lag_s!r}")
    histories = {name: run_estimator(name, stream, params, cfg, progress, smooth_lag_s) for name in estimators}
    return ReplayResult(log, vehicle, u_in, stream, cal, [(float(a), float(b)) for a, b in wins], histories,
                        calibration_fitted=calibrate is not None, params=params)


def log_name(log: FlightLog) -> str:
    """The file name of the log (the controller log's, for a merged ACSL log)."""
    return Path(log.path.split(" + mocap ")[0]).name


def summary(result: ReplayResult) -> dict[str, Any]:
    """``replay.json``: the layout of issue 11 (README), SI units, forces world, torques body.

    ``samples``, ``stale_samples``, ``dropped_samples``: rows of the fused sensor streams
    (attitude, position, rate, summed), the repeats among them, and the fresh ones with a NaN
    field plus the lines the reader skipped (a truncated last line). ``nis_inside_fraction``:
    :func:`nis_inside_fraction`; ``rejected_groups``: sensor samples rejected by their gate;
    ``windows``: :func:`window_stats`; ``truth_rmse`` only when the log has a true wrench.
    """
    log, cal = result.log, result.calibration
    rows, stale, dropped = result.stream.counts.totals
    t0, t1 = log.span_s
    calib = None
    if cal is not None:
        here = result.calibration_fitted and cal.window_s is not None
        calib = {"window_s": list(cal.window_s) if here and cal.window_s is not None else None,
                 "thrust_scale": cal.thrust_scale, "drag_n_per_m_s": list(cal.drag_n_per_m_s),
                 "force_offset_n": list(cal.force_offset_n), "torque_offset_nm": list(cal.torque_offset_nm)}
    ests: dict[str, Any] = {}
    for name, h in result.histories.items():
        entry: dict[str, Any] = {"wall_s": h.wall_s, "nis_inside_fraction": nis_inside_fraction(h),
                                 "rejected_groups": int(sum(h.health["rejected"].values())),
                                 "windows": [window_stats(h, a, b) for a, b in result.windows]}
        tr = truth_rmse(h, log)
        if tr is not None:
            entry["truth_rmse"] = tr
        ests[name] = entry
        sm = h.smoothed
        if sm is not None:
            sentry: dict[str, Any] = {
                "wall_s": sm.wall_s, "lag_s": sm.lag_s,
                # The rows whose estimate could not see every sample up to t + lag: the last lag_s
                # seconds (the data ends) and the rows before a chain break (a reset; "breaks").
                "rows_in_last_lag": int(np.count_nonzero(h.t > h.t[-1] - sm.lag_s)),
                "smoother": sm.health,
                "windows": [window_stats(h, a, b, sm.physical) for a, b in result.windows]}
            tr = truth_rmse(h, log, sm.physical)
            if tr is not None:
                sentry["truth_rmse"] = tr
            ests[smoothed_name(name)] = sentry
    return {"log": log_name(log), "format": log.format, "vehicle": result.vehicle.name,
            "duration_s": t1 - t0, "samples": rows, "stale_samples": stale,
            "dropped_samples": dropped + log.truncated_lines,
            "calibration": calib, "estimators": ests}


def key(name: str) -> str:
    """An estimator's name as an npz key prefix (``qukf-coupled`` -> ``qukf_coupled``)."""
    return name.replace("-", "_")


def timeseries(result: ReplayResult) -> dict[str, np.ndarray]:
    """The arrays of ``timeseries.npz``.

    ``t`` (K,) s, the times of the updates (row 0: the start), shared by every estimator; per
    estimator ``<name>_state`` (K, 19) ``[q_wb, r_w, v_w, omega_b, F_h, M_h]``,
    ``<name>_wrench`` (K, 6) ``[F_h (N, world), M_h (N m, body)]``, ``<name>_wrench_cov``
    (K, 6, 6), ``<name>_nis`` (K, G), ``<name>_innovation`` and ``<name>_innovation_var``
    (K, my), ``<name>_gates`` (G,) (names with ``_`` for ``-``); ``sensor_names`` (G,),
    ``sensor_residual_start``/``_stop`` (G,); ``u_t`` (N,) s and ``u`` (N, 6) the input fed
    (calibrated), ``u_logged`` (N, 6) before calibration; ``position_t``, ``position`` (M, 3)
    the measured position; ``true_wrench_t``, ``true_wrench`` when the log has one;
    ``calibration_window`` (2,) s (empty without one fitted on this log); ``windows`` (W, 2) s.
    """
    hs = list(result.histories.values())
    out: dict[str, np.ndarray] = {"t": hs[0].t, "estimator_names": np.array(list(result.histories), dtype=str)}
    w = PHYSICAL.slice("F_h").start
    for name, h in result.histories.items():
        if h.t.shape != hs[0].t.shape or np.any(h.t != hs[0].t):
            raise RuntimeError(f"{name}: its updates are not at the times of the others")
        k = key(name)
        out[f"{k}_state"] = h.physical
        out[f"{k}_wrench"] = h.physical[:, w:]
        out[f"{k}_wrench_cov"] = h.wrench_cov
        out[f"{k}_nis"] = h.nis
        out[f"{k}_innovation"] = h.innovation
        out[f"{k}_innovation_var"] = h.innovation_var
        out[f"{k}_gates"] = h.gates
        if h.smoothed is not None:
            ks = key(smoothed_name(name))
            out[f"{ks}_state"] = h.smoothed.physical
            out[f"{ks}_wrench"] = h.smoothed.physical[:, w:]
            out[f"{ks}_future_s"] = h.smoothed.future_s
    h0 = hs[0]
    out["sensor_names"] = np.array(h0.sensor_names, dtype=str)
    out["sensor_residual_start"] = np.array([h0.residual_slices[n].start for n in h0.sensor_names])
    out["sensor_residual_stop"] = np.array([h0.residual_slices[n].stop for n in h0.sensor_names])
    cal = result.calibration
    out["u_t"] = result.input.t
    out["u"] = cal.apply(result.input.u) if cal is not None else result.input.u
    out["u_logged"] = result.input.u
    out["position_t"], out["position"] = result.log["position"].valid_samples()
    if "true_wrench" in result.log:
        out["true_wrench_t"], out["true_wrench"] = result.log["true_wrench"].valid_samples()
    here = result.calibration_fitted and cal is not None and cal.window_s is not None
    out["calibration_window"] = np.array(cal.window_s if here and cal is not None else [], dtype=np.float64)
    out["windows"] = np.array(result.windows, dtype=np.float64).reshape(-1, 2)
    return out


def write_outputs(result: ReplayResult, out_dir: Path, figures: bool = True) -> list[Path]:
    """``timeseries.npz``, ``replay.json``, ``calibration.json`` (with a calibration) and the
    figures, all written into a folder beside ``out_dir`` and then moved into it: on an error
    nothing of this replay is left in ``out_dir``. Returns the paths written."""
    out_dir = Path(out_dir)
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=parent))
    try:
        ts = timeseries(result)
        info = summary(result)
        names = ["timeseries.npz", "replay.json"]
        np.savez(tmp / "timeseries.npz", **ts)  # type: ignore[arg-type]
        write_json_atomic(info, tmp / "replay.json")
        if result.calibration is not None:
            cal_json = result.calibration.to_json()
            if not result.calibration_fitted:
                cal_json["applied_to"] = log_name(result.log)
            write_json_atomic(cal_json, tmp / "calibration.json")
            names.append("calibration.json")
        if figures:
            from qukf.experiments.replay_figures import write_replay_figures

            names += [p.name for p in write_replay_figures(ts, info, tmp)]
        out_dir.mkdir(parents=True, exist_ok=True)
        paths = []
        for n in names:
            os.replace(tmp / n, out_dir / n)
            paths.append(out_dir / n)
        return paths
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def report_text(result: ReplayResult, info: Mapping[str, Any]) -> str:
    """What ``qukf replay`` prints: the log, the counts, the calibration, each estimator's
    windows (mean and RMS of force and torque), its wall time."""
    c = result.stream.counts
    lines = [f"{info['log']} ({info['format']}): {info['duration_s']:.3f} s, vehicle {info['vehicle']} "
             f"({result.vehicle.mass_kg:g} kg, {result.vehicle.n_rotors} rotors); input from {result.input.source}"
             + (f"; {result.input.clipped_rows} rows with a rotor thrust clipped at its limit"
                if result.input.clipped_rows else ""),
             f"parse {result.parse_s:.3f} s; estimation from t = {result.stream.t0:.3f} s, "
             f"{result.stream.n_updates} updates, {len(result.stream.events)} events"]
    for n in FUSED:
        lines.append(f"  {n:<9} {c.rows[n]:6d} rows, {c.stale[n]:6d} stale (prediction only), "
                     f"{c.dropped[n]:5d} with NaN (dropped)")
    if result.log.truncated_lines:
        lines.append(f"  truncated last line(s) skipped: {result.log.truncated_lines}")
    if result.calibration is not None:
        lines.append(result.calibration.summary())
    for name, e in info["estimators"].items():
        if "lag_s" in e:
            lines.append(f"{name}: smoothed with a lag of {e['lag_s']:g} s, {e['wall_s']:.3f} s wall (the smoother's "
                         f"share); {e['rows_in_last_lag']} rows in the last {e['lag_s']:g} s and "
                         f"{e['smoother']['breaks']} chain breaks (resets) see less than the lag of data")
        else:
            lines.append(f"{name}: {e['wall_s']:.3f} s wall, NIS inside its 95 % band "
                         f"{e['nis_inside_fraction']:.3f}, {e['rejected_groups']} sensor samples rejected by their "
                         "gate")
        for w in e["windows"]:
            lines.append(f"  {w['t0']:.2f}..{w['t1']:.2f} s: force mean {_vec(w['force_mean_n'])} N, "
                         f"RMS {_vec(w['force_rms_n'])} N (world); torque mean {_vec(w['torque_mean_nm'], 4)} N m, "
                         f"RMS {_vec(w['torque_rms_nm'], 4)} N m (body)")
        if "truth_rmse" in e:
            lines.append("  RMSE against the true wrench: " + ", ".join(
                f"{k} {v:.4g} {'N' if k[0] == 'F' else 'N m'}" for k, v in e["truth_rmse"].items()))
    return "\n".join(lines)


def _vec(v: Sequence[float], digits: int = 3) -> str:
    return "[" + ", ".join(f"{x:+.{digits}f}" for x in v) + "]"


# --- the command line ---------------------------------------------------------------------------
def add_parser(sub: Any) -> None:
    """Add the ``replay`` subcommand to the subparsers ``sub`` of :mod:`qukf.cli`."""
    p = sub.add_parser("replay", help="run the estimators on a flight log (ACSL, CSV, PX4 ULog), with calibration",
                       description="Replay a flight log through the estimators on the log's own time line. Times are "
                       "in seconds from the log's first sample.")
    p.add_argument("log", type=Path, help="the flight log (ACSL controller log, qukf CSV or PX4 ULog)")
    p.add_argument("--format", help="the log's format: acsl, csv or ulog (default: told from the content)")
    p.add_argument("--vehicle", help=f"a preset (see `qukf vehicles`), a vehicle file, or {FROM_LOG} (a ULog's "
                   f"CA_ROTOR* parameters, with --mass-kg); default acsl-x8 for ACSL logs, {DEFAULT_VEHICLE} for CSV")
    p.add_argument("--mass-kg", type=float, help=f"the vehicle's mass (kg): needed with {FROM_LOG}, replaces a "
                   "preset's otherwise")
    p.add_argument("--inertia-kg-m2", help="diagonal inertia JXX,JYY,JZZ (kg m^2, body); default with "
                   f"{FROM_LOG}: a uniform disc of the rotors' radius")
    p.add_argument("--mocap", type=Path, help="the ACSL mocap log of the flight, merged by time stamp")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--calibrate", metavar="T0:T1|auto", help="fit thrust scale, drag and offsets over this "
                   "contact-free window (or the first steady hover after take-off) and apply them")
    g.add_argument("--calibration", type=Path, metavar="FILE", help="apply a calibration.json of another flight "
                   "of the same vehicle")
    p.add_argument("--no-drag", action="store_true", help="with --calibrate: fit no drag (it stays the vehicle's)")
    p.add_argument("--estimators", default=",".join(DEFAULT_ESTIMATORS),
                   help=f"comma-separated, from: {', '.join(ESTIMATOR_NAMES)} (default {','.join(DEFAULT_ESTIMATORS)})")
    p.add_argument("--window", action="append", default=[], metavar="T0:T1",
                   help="a window of the statistics (repeatable); default: the flight after the calibration window")
    p.add_argument("--config", type=Path, help="run configuration (TOML) whose [estimator] table tunes the "
                   "estimators and [plant] gives gravity")
    p.add_argument("--smooth-lag", type=float, metavar="S", help="also each estimator's fixed-lag smoothed "
                   "estimate, given the samples up to t + S seconds, as <estimator>-smoothed")
    p.add_argument("--out", type=Path, help="output directory (default results/replay-<log name>)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--no-figures", action="store_true", help="write no figures")


def _inertia(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise LogError(f"--inertia-kg-m2: expected JXX,JYY,JZZ in kg m^2, got {text!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) and v > 0 for v in vals):
        raise LogError(f"--inertia-kg-m2: expected three numbers > 0, got {text!r}")
    return vals[0], vals[1], vals[2]


def command(args: argparse.Namespace) -> int:
    """``qukf replay``: read, check, calibrate, run, write, print. Bad input is a
    :class:`~qukf.configio.ConfigError` naming it (the CLI prints it in one line)."""
    from qukf.experiments.run import RunConfig, load_run_config

    try:
        config = load_run_config(args.config) if args.config is not None else RunConfig()
        estimators = [e.strip() for e in args.estimators.split(",") if e.strip()]
        windows = [parse_window(w, "--window") for w in args.window]
        calibrate: str | tuple[float, float] | None = None
        if args.calibrate is not None:
            calibrate = "auto" if args.calibrate == "auto" else parse_window(args.calibrate, "--calibrate")
        elif args.no_drag:
            raise LogError("--no-drag: goes with --calibrate T0:T1|auto")
        calibration = load_calibration(args.calibration) if args.calibration is not None else None
        inertia = _inertia(args.inertia_kg_m2)
        if args.mass_kg is not None and not (math.isfinite(args.mass_kg) and args.mass_kg > 0):
            raise LogError(f"--mass-kg: must be > 0, got {args.mass_kg!r}")
        t0 = time.perf_counter()
        log = read_log(args.log, format=args.format, mocap=args.mocap)
        parse_s = time.perf_counter() - t0
        vehicle = replay_vehicle(args.vehicle, log, args.mass_kg, inertia)
        result = replay(log, vehicle, estimators, calibrate, calibration, windows, config.estimator,
                        gravity_m_s2=config.plant.gravity_m_s2, sample_time_s=config.plant.sample_time_s,
                        progress=not args.no_progress, fit_drag=not args.no_drag, smooth_lag_s=args.smooth_lag)
    except (LogError, FilterInputError) as exc:
        raise ConfigError(str(exc)) from None
    result.parse_s = parse_s
    out = args.out if args.out is not None else Path("results") / f"replay-{Path(log_name(log)).stem}"
    paths = write_outputs(result, out, figures=not args.no_figures)
    print(report_text(result, summary(result)))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


# --- the round trip: a simulation as a CSV log ------------------------------------------------------
def export_csv(result: SimResult, path: str | Path) -> None:
    """Write the simulated run ``result`` as a flight-log CSV (:mod:`qukf.logs.csvlog`).

    Row ``k`` (``t_s`` = ``t_k``) holds the measurement the estimators got at ``t_k``
    (``y_meas``: attitude, position, body rate), the measured input they were fed over
    ``[t_k, t_k+1]`` (``u_measured``: total thrust and torques, rebuilt from the measured
    rotor speeds) and the true human wrench at ``t_k``; every number in full precision. The
    simulation's measurement must be the paper's (attitude, position, rate) and its rotors'
    force along body z only. :class:`LogError` otherwise.
    """
    y, u = result.y_meas, result.u_measured
    if y.shape[1] != 10:
        raise LogError(f"--export-csv: the measurement has {y.shape[1]} numbers; the CSV holds the paper's sensor "
                       "set (attitude 4, position 3, rate 3)")
    if np.any(u[:, :2] != 0.0):
        raise LogError("--export-csv: the rotors' body force has x or y components (tilted rotors): the CSV "
                       "schema's input is a thrust along body z and three torques")
    write_csv(path, result.t, q_wb=y[:, 0:4], r_w=y[:, 4:7], omega_b=y[:, 7:10], thrust_torque=u[:, 2:6],
              true_wrench=result.wrench_true)
