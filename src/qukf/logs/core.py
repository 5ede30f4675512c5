"""The data a flight-log reader returns: :class:`Stream`, :class:`FlightLog`, :class:`LogError`.

Every reader (ACSL text logs, PX4 ULog, the qukf CSV, ROS bags) turns its format into the same thing: a
:class:`FlightLog` holding named :class:`Stream` s, each a time series in the project's
conventions (world z up, body FLU, quaternion scalar first ``q_wb``, SI units). The standard
stream names and their layouts are :data:`STANDARD_STREAMS`; a reader may add streams of its
own (for example ``attitude_odometry``: the flight stack's own attitude beside the motion
capture's), documented by its module.

A sample is *valid* when it is fresh (a new measurement, not a repeat of the previous row's
value, see :attr:`Stream.fresh`) and has no NaN component. A replay should use only valid
samples; :meth:`Stream.valid_samples` returns them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
LogFormat = Literal["acsl", "csv", "ulog", "bag"]
LOG_FORMATS: tuple[LogFormat, ...] = ("acsl", "csv", "ulog", "bag")


class LogError(ValueError):
    """A flight log that cannot be read as asked; the one-line message names what is wrong
    (the file, the line or message, the column or topic)."""


@dataclass(frozen=True)
class StreamSpec:
    """The layout of a standard stream: its width (``None``: one column per rotor), the names of
    its columns, their units and the frame they are expressed in."""

    width: int | None
    columns: tuple[str, ...]
    unit: str
    frame: str


# The standard streams (the replay relies on these names and layouts). The measurements are
# samples taken at t; the actuation streams (rotor_thrust, thrust_torque, motor_command) are
# commands applied from t until the next sample (a zero-order hold).
STANDARD_STREAMS: Mapping[str, StreamSpec] = MappingProxyType({
    "attitude": StreamSpec(4, ("w", "x", "y", "z"), "-",
                           "q_wb: rotates body (FLU) vectors into the world (z up); scalar first"),
    "position": StreamSpec(3, ("x", "y", "z"), "m", "r_w: world, z up"),
    "velocity": StreamSpec(3, ("x", "y", "z"), "m/s", "v_w: world, z up"),
    "rate": StreamSpec(3, ("x", "y", "z"), "rad/s", "omega_b: body FLU"),
    "accelerometer": StreamSpec(3, ("x", "y", "z"), "m/s^2", "specific force (a - g), body FLU"),
    "gyro": StreamSpec(3, ("x", "y", "z"), "rad/s", "raw IMU body rate, body FLU"),
    "true_wrench": StreamSpec(6, ("F_hx", "F_hy", "F_hz", "M_hx", "M_hy", "M_hz"), "N, N m",
                              "F_h world (z up), M_h body FLU"),
    "rotor_thrust": StreamSpec(None, (), "N", "thrust of rotor i along its own axis (see RotorGeometry); "
                               "held from t until the next sample"),
    "thrust_torque": StreamSpec(4, ("F_th", "Mx", "My", "Mz"), "N, N m",
                                "F_th: total thrust along body +z; M: rotor torque about the centre of mass, "
                                "body FLU; held from t until the next sample"),
    "motor_command": StreamSpec(None, (), "-", "normalised motor command 0..1 (PX4 actuator_motors); "
                                "held from t until the next sample"),
})

# The attitude streams whose rows must be unit quaternions.
QUATERNION_STREAMS = ("attitude",)


def _readonly(a: ArrayLike, dtype: type) -> NDArray[Any]:
    """``a`` as a read-only array of ``dtype``: a copy, unless it is one already that owns its
    memory (no one can write to it then), which streams of one log then share (their time)."""
    if isinstance(a, np.ndarray) and a.dtype == dtype and not a.flags.writeable and a.base is None:
        return a
    out: NDArray[Any] = np.array(a, dtype=dtype, copy=True)
    out.flags.writeable = False
    return out


def _unpickled_stream(name: str, t: Array, values: Array, fresh: BoolArray, columns: tuple[str, ...], unit: str,
                      frame: str, source: str) -> Stream:
    """A :class:`Stream` from its pickle: its arrays (fresh copies, which only the unpickler
    holds) made read-only in place, so that streams that shared their time still do."""
    for a in (t, values, fresh):
        a.flags.writeable = False
    return Stream(name, t, values, fresh, columns, unit, frame, source)


@dataclass(frozen=True)
class Stream:
    """One signal of a flight log: ``N`` samples of ``k`` numbers.

    ``t`` (N,) s, from the log's time origin (:attr:`FlightLog.time_origin`), non-decreasing;
    ``values`` (N, k) in our conventions (the layout of :data:`STANDARD_STREAMS` [name]);
    ``fresh`` (N,) bool: False where the row repeats the previous sample (the log wrote a row
    but the sensor had no new measurement), True for a new measurement; NaN in ``values`` means
    "no sample" (the log's NaN, or a placeholder the reader recognised, see the notes of the
    log). ``columns`` (k,) names the columns, ``unit`` and ``frame`` describe them, ``source``
    says where in the log they came from. The arrays are read-only copies.
    """

    name: str
    t: Array
    values: Array
    fresh: BoolArray
    columns: tuple[str, ...]
    unit: str
    frame: str
    source: str = ""

    def __post_init__(self) -> None:
        t = _readonly(self.t, np.float64)
        values = _readonly(self.values, np.float64)
        fresh = _readonly(self.fresh, np.bool_)
        if t.ndim != 1:
            raise LogError(f"stream {self.name!r}: t must have shape (N,), got {t.shape}")
        if values.ndim != 2 or values.shape[0] != t.shape[0]:
            raise LogError(f"stream {self.name!r}: values must have shape ({t.shape[0]}, k), got {values.shape}")
        if fresh.shape != t.shape:
            raise LogError(f"stream {self.name!r}: fresh must have shape {t.shape}, got {fresh.shape}")
        if len(self.columns) != values.shape[1]:
            raise LogError(f"stream {self.name!r}: {len(self.columns)} column names for {values.shape[1]} columns")
        if not np.all(np.isfinite(t)):
            raise LogError(f"stream {self.name!r}: non-finite time stamp")
        if t.size > 1 and np.any(np.diff(t) < 0.0):
            k = int(np.argmax(np.diff(t) < 0.0)) + 1
            raise LogError(f"stream {self.name!r}: time goes backwards at sample {k}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "fresh", fresh)

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # Unpickled (a log read in a helper process) through the constructor, read-only again.
        return (_unpickled_stream, tuple(getattr(self, f.name) for f in fields(self)))

    @property
    def n(self) -> int:
        """Number of samples (rows), fresh or not."""
        return int(self.t.shape[0])

    @property
    def width(self) -> int:
        """Number of columns ``k``."""
        return int(self.values.shape[1])

    @property
    def nan_mask(self) -> BoolArray:
        """(N,) True where a sample has a NaN component (no sample of this sensor)."""
        return np.any(np.isnan(self.values), axis=1)

    @property
    def valid(self) -> BoolArray:
        """(N,) True for the samples a replay should use: fresh and without NaN."""
        return self.fresh & ~self.nan_mask

    @property
    def stale_count(self) -> int:
        """Rows that repeat the previous sample (``fresh`` False)."""
        return int(np.count_nonzero(~self.fresh))

    @property
    def nan_count(self) -> int:
        """Samples with a NaN component."""
        return int(np.count_nonzero(self.nan_mask))

    def valid_samples(self) -> tuple[Array, Array]:
        """``(t (M,) s, values (M, k))`` of the valid samples only (the stream's own read-only
        arrays when every sample is valid)."""
        v = self.valid
        if v.all():
            return self.t, self.values
        return self.t[v], self.values[v]

    @property
    def span_s(self) -> tuple[float, float]:
        """``(first, last)`` time stamp (s); ``(nan, nan)`` for an empty stream."""
        if self.n == 0:
            return (math.nan, math.nan)
        return (float(self.t[0]), float(self.t[-1]))

    def rate_hz(self, valid_only: bool = True) -> float:
        """Mean sample rate (Hz): (samples - 1) over their time span; of the valid samples only
        (the sensor's real rate) unless ``valid_only`` is False (the rate of the log's rows)."""
        t = self.t[self.valid] if valid_only else self.t
        if t.size < 2 or t[-1] <= t[0]:
            return math.nan
        return float((t.size - 1) / (t[-1] - t[0]))


@dataclass(frozen=True)
class StreamCounts:
    """The counters of one stream: rows, stale rows (repeats), samples with NaN."""

    rows: int
    stale: int
    nan: int


@dataclass(frozen=True)
class FlightLog:
    """A flight log read into our conventions.

    ``path``: the file (or rosbag2 folder) read (and the merged files, see ``notes``);
    ``format``: ``"acsl"``, ``"csv"``, ``"ulog"`` or ``"bag"`` (a ROS bag); ``streams``: name ->
    :class:`Stream` (the standard names of :data:`STANDARD_STREAMS`, and any documented extras);
    ``parameters``: the log's parameters (PX4's, name -> value), empty when the format has none;
    ``time_origin``: what ``t = 0`` is (a sentence); ``time_origin_unix_us``: the same instant
    in unix microseconds when the log says so, else ``None``; ``truncated_lines``: incomplete
    last lines skipped (0 or 1 per file read); ``dropped_rows``: rows the reader skipped (for
    example lines of another tag), explained in ``notes``; ``metadata``: facts of the log as
    strings (vehicle, software); ``notes``: what the reader found and did, one sentence each
    (placeholders set to NaN, resets of the flight stack's estimator, ...).
    """

    path: str
    format: LogFormat
    streams: Mapping[str, Stream]
    parameters: Mapping[str, float] = field(default_factory=dict)
    time_origin: str = ""
    time_origin_unix_us: int | None = None
    truncated_lines: int = 0
    dropped_rows: int = 0
    metadata: Mapping[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.format not in LOG_FORMATS:
            raise LogError(f"unknown log format {self.format!r} (choose from: {', '.join(LOG_FORMATS)})")
        for name, stream in self.streams.items():
            if stream.name != name:
                raise LogError(f"stream stored as {name!r} is named {stream.name!r}")
            spec = STANDARD_STREAMS.get(name)
            if spec is not None and spec.width is not None and stream.width != spec.width:
                raise LogError(f"stream {name!r} must have {spec.width} columns, got {stream.width}")
        object.__setattr__(self, "streams", MappingProxyType(dict(self.streams)))
        object.__setattr__(self, "parameters", MappingProxyType(dict(self.parameters)))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # Pickled (a log read in a helper process) with plain dicts: a mapping proxy has no pickle.
        values = (getattr(self, f.name) for f in fields(self))
        return (FlightLog, tuple(dict(v) if isinstance(v, MappingProxyType) else v for v in values))

    def __getitem__(self, name: str) -> Stream:
        return self.require(name)

    def __contains__(self, name: object) -> bool:
        return name in self.streams

    def require(self, name: str) -> Stream:
        """The stream ``name``; :class:`LogError` naming it when the log has none."""
        try:
            return self.streams[name]
        except KeyError:
            have = ", ".join(self.streams) or "none"
            raise LogError(f"{self.path}: the log has no {name!r} stream (it has: {have})") from None

    @property
    def counts(self) -> dict[str, StreamCounts]:
        """Per stream: rows, stale rows, samples with NaN."""
        return {k: StreamCounts(s.n, s.stale_count, s.nan_count) for k, s in self.streams.items()}

    @property
    def span_s(self) -> tuple[float, float]:
        """The earliest and latest time stamp over all streams (s)."""
        spans = [s.span_s for s in self.streams.values() if s.n > 0]
        if not spans:
            return (math.nan, math.nan)
        return (min(a for a, _ in spans), max(b for _, b in spans))

    def summary(self) -> str:
        """A few lines for people: per stream its rows, valid rate, stale and NaN counts, span."""
        t0, t1 = self.span_s
        lines = [f"{self.path} ({self.format}): {t1 - t0:.3f} s, t = 0 is {self.time_origin or 'the first sample'}"]
        for name, s in self.streams.items():
            a, b = s.span_s
            lines.append(f"  {name:<20} {s.n:6d} rows, {s.rate_hz(valid_only=False):7.2f} Hz rows, "
                         f"{s.rate_hz():7.2f} Hz valid, {s.stale_count:5d} stale, {s.nan_count:4d} NaN, "
                         f"{a:8.3f} .. {b:8.3f} s  [{s.unit}; {s.frame}]")
        if self.truncated_lines or self.dropped_rows:
            lines.append(f"  truncated lines skipped: {self.truncated_lines}, rows dropped: {self.dropped_rows}")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


def repeats_previous(values: Array) -> BoolArray:
    """(N,) True where row ``i`` equals row ``i - 1`` exactly in every column (row 0: False).

    This is how a repeated (stale) sample is recognised in a log that writes a row per
    controller step whatever the sensor did: a new measurement of a real sensor printed with
    six significant digits never repeats all its components exactly. NaN never equals NaN,
    so a NaN row is never a repeat.
    """
    out = np.zeros(values.shape[0], dtype=np.bool_)
    if values.shape[0] > 1:
        out[1:] = np.all(values[1:] == values[:-1], axis=1)
    return out


def make_stream(name: str, t: ArrayLike, values: ArrayLike, fresh: ArrayLike, source: str,
                columns: tuple[str, ...] | None = None, unit: str | None = None,
                frame: str | None = None) -> Stream:
    """A :class:`Stream` with the columns, unit and frame of the standard stream ``name``
    (given explicitly for a stream outside :data:`STANDARD_STREAMS` or one column per rotor)."""
    values = np.asarray(values, dtype=np.float64)
    spec = STANDARD_STREAMS.get(name)
    if columns is None:
        if spec is not None and spec.width is not None:
            columns = spec.columns
        else:
            columns = tuple(str(i + 1) for i in range(values.shape[1]))
    if unit is None:
        unit = spec.unit if spec is not None else "-"
    if frame is None:
        frame = spec.frame if spec is not None else ""
    return Stream(name=name, t=np.asarray(t, dtype=np.float64), values=values,
                  fresh=np.asarray(fresh, dtype=np.bool_), columns=columns, unit=unit, frame=frame, source=source)
