"""From a flight log to what the estimators are fed: the vehicle (a preset, a file or the
log's own rotor parameters), the input held between its samples, and the time-ordered
measurement events (:class:`ReplayStream`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np
from numpy.typing import NDArray

from qukf._jit import jit
from qukf.configio import ConfigError
from qukf.estimators import initial_state
from qukf.layout import PHYSICAL
from qukf.logs import FlightLog, LogError, body_wrench_from_thrust_torque, px4_rotor_geometry
from qukf.names import FROM_LOG
from qukf.replay.calibration import Calibration
from qukf.replay.fused import POSE_SENSORS, fused_set, starting_sensors
from qukf.sensors import UNITS
from qukf.vehicles import DEFAULT_VEHICLE, Rotor, Vehicle, resolve_vehicle

Array = NDArray[np.float64]


# The default vehicle of each log format (a ULog has none: its vehicle must be named).
DEFAULT_VEHICLES = {"acsl": "acsl-x8", "csv": DEFAULT_VEHICLE}
# The estimates are resampled on this grid (zero-order hold of the posterior) for the window
# statistics, so that a mean is a mean over time whatever the rate of the updates (Hz).
WINDOW_GRID_HZ = 100.0
# The two-sided band of nis_inside_fraction: a consistent filter has this share of its NIS
# values inside chi2.ppf([0.025, 0.975], dof).
NIS_BAND = (0.025, 0.975)
# A progress bar is shown from this many events on (about 25 s of an ACSL log with mocap).
PROGRESS_MIN_EVENTS = 5000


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
    stream: str  # the name of the log's stream it came from (rotor_thrust, motor_command, thrust_torque)
    clipped_rows: int = 0
    dropped_rows: int = 0


def _rotor_count_check(log: FlightLog, vehicle: Vehicle, stream: str) -> None:
    k = log[stream].width
    if k != vehicle.n_rotors:
        raise LogError(f"{log.path}: the vehicle {vehicle.name!r} has {vehicle.n_rotors} rotors, the log's {stream} "
                       f"has {k} columns ({', '.join(log[stream].columns)})")


def command_thrust_n(command: Array, vehicle: Vehicle) -> Array:
    """The rotor thrusts (N, k) N of normalised motor commands ``command`` (N, k) (0..1, PX4's
    ``actuator_motors``; a live stream's PWM outputs through the vehicle's ``pwm_min_us`` and
    ``pwm_max_us``): the linear rule ``clip(command, 0, 1) * thrust_max_n`` of each rotor."""
    return np.clip(command, 0.0, 1.0) * vehicle.thrust_max_n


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
        t, v = s.valid_samples()
        clipped = 0
        if name == "thrust_torque":
            u = body_wrench_from_thrust_torque(v)
        else:
            top = 1.0 if name == "motor_command" else hi
            thrust = command_thrust_n(v, vehicle) if name == "motor_command" else np.clip(v, 0.0, hi)
            clipped = int(np.count_nonzero(np.any((v > top) | (v < 0.0), axis=1)))
            u = thrust @ E.T
        t, u = _last_per_time(t, u)
        if t.size == 0:
            raise LogError(f"{log.path}: the {name} stream has no valid sample")
        return LogInput(t, u, f"{name} ({s.source})", name, clipped, int(np.count_nonzero(~valid)))
    raise LogError(f"{log.path}: the log has no input (no rotor_thrust, motor_command or thrust_torque stream)")


def _last_per_time(t: Array, v: Array) -> tuple[Array, Array]:
    """Rows with equal time stamps reduced to the last (the value held from then on)."""
    keep = np.ones(t.shape, dtype=np.bool_)
    keep[:-1] = np.diff(t) > 0.0
    return (t, v) if keep.all() else (t[keep], v[keep])


# --- the measurement events -----------------------------------------------------------------------
@dataclass(frozen=True)
class SampleCounts:
    """Per fused sensor: rows in the log, stale rows (repeats), rows with NaN (dropped). A
    fresh row whose every number is NaN holds no sample at all (a CSV of several rates: the
    rows of the others): it is in none of these counts, only in ``absent``."""

    rows: dict[str, int]
    stale: dict[str, int]
    dropped: dict[str, int]
    absent: dict[str, int] = dataclasses.field(default_factory=dict)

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


class Events(Sequence[Event]):
    """The replay's events in time order, built one at a time from the merged sample keys (a
    list of :class:`Event` s would hold a few hundred bytes per log row; the keys kept hold 5
    bytes a key and 16 an instant).

    ``kt`` (E,) the keys' times (ns), ``ko`` (E,) which stream (an index into ``names``, the
    fused sensors, or ``len(names)`` for the input), ``kr`` (E,) the row in that stream, in time
    order (sensors before the input at one instant); ``samples`` each fused sensor's
    measurements (M, dim) and ``u`` the input (N, 6). Kept: each instant's time and where its
    keys start, ``ko`` and ``kr``."""

    def __init__(self, kt: NDArray[np.int64], ko: NDArray[np.int8], kr: NDArray[np.int32], samples: Sequence[Array],
                 u: Array, names: Sequence[str] = POSE_SENSORS) -> None:
        self.names = tuple(names)
        starts = np.flatnonzero(np.concatenate([[True], np.diff(kt) > 0])) if kt.size else np.zeros(0, dtype=np.int64)
        self._t_ns = kt[starts]
        self._bounds = np.append(starts, kt.size)
        self._ko = ko
        self._kr = kr
        self._samples = tuple(samples)
        self._u = u
        # the instants with a sensor's key: each one update of the estimators
        self.n_updates = int(np.count_nonzero(np.logical_or.reduceat(ko < len(self.names), starts))) if kt.size else 0

    def __len__(self) -> int:
        return int(self._bounds.size - 1)

    @overload
    def __getitem__(self, i: int) -> Event: ...

    @overload
    def __getitem__(self, i: slice) -> Sequence[Event]: ...

    def __getitem__(self, i: int | slice) -> Event | Sequence[Event]:
        if isinstance(i, slice):
            return [self._event(j) for j in range(*i.indices(len(self)))]
        if not -len(self) <= i < len(self):
            raise IndexError(f"event {i} of {len(self)}")
        return self._event(i % len(self))

    def __iter__(self) -> Iterator[Event]:
        return self.iter_from(0)

    def iter_from(self, start: int) -> Iterator[Event]:
        """The events from the ``start``-th on, built as they are taken."""
        for j in range(start, len(self)):
            yield self._event(j)

    @property
    def t_ns(self) -> NDArray[np.int64]:
        """(E,) each event's time, ns (the estimators' clock): read it, do not modify it."""
        return self._t_ns

    @property
    def samples(self) -> tuple[Array, ...]:
        """Each fused sensor's measurements (M, dim), in the order of :attr:`names`."""
        return self._samples

    @property
    def inputs(self) -> Array:
        """The input's rows (N, 6), held from each of their keys on."""
        return self._u

    def keys(self, j0: int, j1: int) -> tuple[NDArray[np.int8], NDArray[np.int32], NDArray[np.int64]]:
        """The keys of the events ``j0 .. j1 - 1``: ``(stream, row, event)`` (K,) each: the
        stream (an index into :attr:`names`, or ``len(names)`` for the input), the row in it,
        and the event of each key counted from ``j0``."""
        a, b = int(self._bounds[j0]), int(self._bounds[j1])
        event = np.repeat(np.arange(j1 - j0, dtype=np.int64), np.diff(self._bounds[j0 : j1 + 1]))
        return self._ko[a:b], self._kr[a:b], event

    def _event(self, j: int) -> Event:
        a, b = int(self._bounds[j]), int(self._bounds[j + 1])
        names: list[str] = []
        parts: list[Array] = []
        u_new = None
        n_sensors = len(self.names)
        for o, r in zip(self._ko[a:b].tolist(), self._kr[a:b].tolist(), strict=True):
            if o == n_sensors:
                u_new = self._u[r]
            else:
                names.append(self.names[o])
                parts.append(self._samples[o][r])
        y = np.concatenate(parts) if parts else None
        return Event(int(self._t_ns[j]) / 1e9, tuple(names), y, u_new)


@dataclass(frozen=True)
class ReplayStream:
    """What the replay runs on: the start (``t0`` s, the physical ``x0`` (19,), the input held
    from ``t0``) and the events after it, in time order (:class:`Events`), with the sample
    counts; ``sensors``: the fused sensors (the names its events carry)."""

    t0: float
    x0: Array
    u0: Array
    events: Events
    counts: SampleCounts
    sensors: tuple[str, ...] = POSE_SENSORS

    @property
    def n_updates(self) -> int:
        """The events with a sensor's sample (each one update of the estimators)."""
        return self.events.n_updates


def _ns(t: Array) -> NDArray[np.int64]:
    """The times ``t`` (s) on the estimators' clock: whole nanoseconds."""
    return _ns_float(t).astype(np.int64)


def _ns_float(t: Array) -> Array:
    """The whole nanoseconds of :func:`_ns` as float64 (exact below 2**53 ns, 104 days), in
    one array the size of ``t``."""
    out: Array = np.multiply(t, 1e9)
    return np.round(out, out=out)


@jit
def merge_keys(times: NDArray[np.int64], starts: NDArray[np.int64], heads: NDArray[np.int64],
               kt: NDArray[np.int64], ko: NDArray[np.int8], kr: NDArray[np.int32]) -> int:
    """Merge S streams of strictly increasing times, stream ``j`` being ``times[starts[j] :
    starts[j + 1]]`` (ns) taken from ``heads[j]`` on, into the keys ``kt`` (time), ``ko``
    (stream) and ``kr`` (row in the stream) in time order, the lower stream first at one
    instant (the order of a sort by time, then stream). Returns the keys written. One pass over
    the keys, with no index array or sorted copies: a long log's keys are tens of MB each."""
    S = starts.size - 1
    head = heads.copy()
    n = 0
    while True:
        best = -1
        best_t = 0
        for j in range(S):
            if head[j] < starts[j + 1] and (best < 0 or times[head[j]] < best_t):
                best = j
                best_t = times[head[j]]
        if best < 0:
            return n
        kt[n] = best_t
        ko[n] = best
        kr[n] = head[best] - starts[best]
        head[best] += 1
        n += 1


def build_stream(log: FlightLog, u_in: LogInput, calibration: Calibration | None,
                 sensors: Sequence[str] = POSE_SENSORS) -> ReplayStream:
    """The events of the replay fusing ``sensors`` (see :mod:`qukf.replay`); :class:`LogError`
    when a fused sensor has no valid sample.

    The start ``t0`` is the first instant at which every fused sensor that measures a state
    (attitude, position, rate) has had a valid sample, and the input too (the IMU's samples
    set no state: they are fused from the first after ``t0``; with no other sensor, the start
    waits for them too)."""
    names = tuple(sensors)
    rows, stale, dropped, absent = {}, {}, {}, {}
    samples: dict[str, tuple[NDArray[np.int64], Array]] = {}
    for name in names:
        s = log.require(name)
        empty = int(np.count_nonzero(s.fresh & np.all(np.isnan(s.values), axis=1)))
        rows[name], stale[name], absent[name] = s.n - empty, s.stale_count, empty
        dropped[name] = int(np.count_nonzero(s.fresh & s.nan_mask)) - empty
        t, v = s.valid_samples()
        if t.size == 0:
            raise LogError(f"{log.path}: the {name} stream has no valid sample")
        tn = _ns(t)
        keep = np.ones(tn.shape, dtype=np.bool_)
        keep[1:] = np.diff(tn) > 0  # two samples at one instant: the first is the measurement
        stale[name] += int(np.count_nonzero(~keep))
        samples[name] = (tn, v) if keep.all() else (tn[keep], v[keep])
    u_t = _ns(u_in.t)
    u = calibration.apply(u_in.u) if calibration is not None else u_in.u
    starters = starting_sensors(names)
    t0_ns = max(max(int(samples[n][0][0]) for n in starters), int(u_t[0]))
    layout = fused_set(names)
    y0 = np.zeros(layout.ny)
    for name in starters:
        tn, v = samples[name]
        y0[layout.y_slices[name]] = v[np.searchsorted(tn, t0_ns, side="right") - 1]
    x0 = initial_state(layout, y0)
    if "velocity" in log:
        tv, vv = log["velocity"].valid_samples()
        k = np.searchsorted(_ns(tv), t0_ns, side="right") - 1
        if k >= 0:
            x0[PHYSICAL.slice("v_w")] = vv[k]
    u0 = u[np.searchsorted(u_t, t0_ns, side="right") - 1]
    # Merge: (time, stream index, row) after t0; sensors before the input at one instant, so that
    # a sample at t is fused under the input held before t, and the new input holds from t on.
    times_of = [samples[name][0] for name in names] + [u_t]
    starts = np.cumsum([0] + [t.size for t in times_of], dtype=np.int64)
    heads = starts[:-1] + np.array([np.searchsorted(t, t0_ns, side="right") for t in times_of], dtype=np.int64)
    total = int(np.sum(starts[1:] - heads))
    if int(np.max(starts[1:] - starts[:-1])) >= 2**31:
        raise LogError(f"{log.path}: a stream of more than 2**31 samples is beyond a replay")
    kt = np.empty(total, dtype=np.int64)
    ko = np.empty(total, dtype=np.int8)
    kr = np.empty(total, dtype=np.int32)
    merge_keys(np.concatenate(times_of), starts, heads, kt, ko, kr)
    events = Events(kt, ko, kr, [samples[name][1] for name in names], u, names)
    return ReplayStream(t0_ns / 1e9, x0, u0, events, SampleCounts(rows, stale, dropped, absent), names)


# --- the step the replay and the live stream share -----------------------------------------------
class EventStep:
    """The per-event step of a replay, and of a live stream (:mod:`qukf.live`): one
    implementation, so that a stream's estimates are a replay's.

    ``driver``: the estimator (or its fixed-lag smoother); ``u0`` (6,) the input held from the
    start. :meth:`take` an :class:`~qukf.replay.stream.Event`: the update with the sensors
    sampled at its ``t`` (first predicting to ``t`` under the input held so far), then
    ``on_update(names)`` (the estimate after it is the update's), then, with a new input, the
    prediction up to ``t`` under the held one (nothing when just updated) and the new input
    held from ``t`` on. ``after_call()`` follows each call of the driver (the replay's tally of
    its smoother's time). ``sensors``: the sensors the driver fuses (None: every one the
    events name; a replay's paper model leaves the accelerometer out): an event's others are
    left out of its update, and an event with none of them is a prediction to its ``t``
    (``on_update(())`` then, so that every estimator of a replay records at the same instants)."""

    def __init__(self, driver: Any, u0: Array, on_update: Callable[[tuple[str, ...]], None] | None = None,
                 after_call: Callable[[], None] | None = None, sensors: Collection[str] | None = None) -> None:
        self.driver = driver
        self.held = u0
        self._on_update = on_update
        self._after = after_call
        self._keep = frozenset(sensors) if sensors is not None else None

    def _own(self, names: tuple[str, ...], y: Array) -> tuple[tuple[str, ...], Array]:
        """The part of an event's sample ``y`` (of the sensors ``names``) that the driver fuses."""
        keep = self._keep
        if keep is None or keep.issuperset(names):
            return names, y
        own: list[str] = []
        parts: list[Array] = []
        o = 0
        for n in names:
            k = UNITS[n].ny
            if n in keep:
                own.append(n)
                parts.append(y[o : o + k])
            o += k
        return tuple(own), (np.concatenate(parts) if parts else y[:0])

    def _called(self) -> None:
        if self._after is not None:
            self._after()

    def start(self, t0: float) -> None:
        """Hold ``u0`` from ``t0`` (s), the driver's start."""
        self.driver.predict_to(t0, self.held)
        self._called()

    def take(self, ev: Event) -> None:
        """One event (see the class docstring)."""
        d = self.driver
        if ev.y is not None:
            names, y = self._own(ev.names, ev.y)
            if names:
                d.update(names, y, ev.t)
            else:
                d.predict_to(ev.t, self.held)
            self._called()
            if self._on_update is not None:
                self._on_update(names)
        if ev.u is not None:
            d.predict_to(ev.t, self.held)  # up to t under the input held so far (nothing if just updated)
            self._called()
            d.predict_to(ev.t, ev.u)  # zero interval: the new input holds from t on
            self._called()
            self.held = ev.u
