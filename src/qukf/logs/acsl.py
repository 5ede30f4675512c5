"""ACSL flight-stack logs (the ACSL X8's): the controller log and the mocap log.

Format: text, one sample per line, five bracketed fields ``[time] [thread] [tag] [id] [n]``
then comma-separated values, each line ending in ``", "``; the first line holds the column
names with their units. Lines of another tag than the header's are dropped (and counted); a
last line with fewer fields than the header is a write cut short by the end of the flight: it
is skipped and counted (:attr:`FlightLog.truncated_lines`); any other line with the wrong
number of fields, a cell that is not a number in a column the reader reads, or a time stamp
earlier than the previous line's is a :class:`LogError` naming the line. ``nan`` cells are kept
as NaN. The file is read a chunk at a time into the numbers of the columns it reads; the
others are skipped unparsed.

Frames: world NED, body FRD, quaternion scalar first (``q0``); turned into ours by
:mod:`qukf.logs.frames`. Streams of a controller log (``log_*.log``, 100 Hz rows):

* ``attitude``, ``position``, ``velocity``, ``rate``: the flight stack's odometry
  (``Quaternion q0..q3``, ``Position``, ``Velocity``, ``Angular velocity``). The odometry
  updates less often than the controller writes rows, so rows repeat it: a row whose values
  equal the previous row's exactly is marked not fresh, per stream. (The ``Odometry time [s]``
  column is not used: in the 2024-06-13 log it holds 1.8445e13 s on every row, an unsigned
  subtraction that wrapped; in the 2024-07-29 log its repeats agree with the repeated values on
  all but one row.) Before its first odometry the controller logs a placeholder (position 0,
  quaternion ``[1, 0, 0, 0]``, all exact): those rows become NaN.
* ``thrust_torque``: ``[U1, U2, -U3, -U4]`` (``U control input U1 [N]`` total thrust, ``U2..U4
  [Nm]`` body torques in FRD; FLU flips y and z). A new controller output every row: all fresh.
* ``rotor_thrust``: ``Thrust motors <VEHICLE> T1..Tn [N]`` of the vehicle whose columns are not
  all zero (``X8COPTER`` in these logs, whose ``QUADCOPTER`` columns are zero), in the flight
  stack's motor order; see :func:`qukf.logs.geometry.acsl_x8_geometry`. These are the
  allocation's outputs before the motors' 0.3..9.5 N limits: they leave that range when the
  vehicle saturates. All fresh.

With ``mocap=`` (the ``mocap_log_*.log`` of the same flight), ``attitude`` and ``position``
come from the motion capture at its own time stamps (``Mocap Quaternion``, ``Mocap position``,
about 350 rows/s of which about 100/s are new poses; repeats are not fresh; a row with an
all-zero pose, written when the tracking is lost, becomes NaN); the odometry's own become
``attitude_odometry`` and ``position_odometry``. Velocity and rate stay the controller's: the
mocap's angular velocity and velocity are zero on three rows in four and spike to hundreds of
rad/s on the others.

Time: the controller log's ``Initial timestamp`` (unix microseconds, the same on every row) is
the instant its ``Current time [s]`` counts from; the mocap log's ``Mocap timestamp`` is the
unix time (us) of each mocap row, and its ``Mocap time [s]`` counts from that same initial
timestamp (to the 50 us of its printed digits). The merge places each mocap row at
``(Mocap timestamp - Initial timestamp) / 1e6`` s on the controller's time line. The controller's
odometry lags the motion capture: its position matches the mocap's delayed by about 30 ms. ``t = 0``
of every stream is the earliest sample of the log (the controller's first row in these logs).

The flight stack re-zeroes its odometry's position at arming (about 9 s into these logs), so the
odometry ``position`` jumps there by the take-off point's distance from the mocap origin; the
reader notes every jump larger than :data:`POSITION_JUMP_M` between consecutive valid samples.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from qukf.logs.core import Array, BoolArray, FlightLog, LogError, Stream, make_stream, repeats_previous
from qukf.logs.frames import ned_frd_quaternions_to_ours, ned_frd_vectors_to_ours, unit_quaternions_or_nan
from qukf.logs.text import check_time_column, count_line_ends, iter_text_chunks, parse_float

# The five bracketed fields that open every ACSL log line: [time] [thread] [tag] [id] [n].
ACSL_PREFIX = re.compile(r"^\s*\[([^\]]*)\]\s*\[([^\]]*)\]\s*\[([^\]]*)\]\s*\[([^\]]*)\]\s*\[([^\]]*)\]\s?")

CTRL_TIME = "Current time [s]"
CTRL_INITIAL = "Initial timestamp"
CTRL_POS = ("Position x [m]", "Position y [m]", "Position z [m]")
CTRL_QUAT = ("Quaternion q0 [-]", "Quaternion q1 [-]", "Quaternion q2 [-]", "Quaternion q3 [-]")
CTRL_VEL = ("Velocity x [m/s]", "Velocity y [m/s]", "Velocity z [m/s]")
CTRL_RATE = ("Angular velocity x [rad/s]", "Angular velocity y [rad/s]", "Angular velocity z [rad/s]")
CTRL_U = ("U control input U1 [N]", "U control input U2 [Nm]", "U control input U3 [Nm]", "U control input U4 [Nm]")
THRUST_COLUMN = re.compile(r"^Thrust motors (\S+) T(\d+) \[N\]$")

MOCAP_STAMP = "Mocap timestamp"
MOCAP_TIME = "Mocap time [s]"
MOCAP_POS = ("Mocap position x [m]", "Mocap position y [m]", "Mocap position z [m]")
MOCAP_QUAT = ("Mocap Quaternion q0 [-]", "Mocap Quaternion q1 [-]", "Mocap Quaternion q2 [-]",
              "Mocap Quaternion q3 [-]")

# A position that moves farther than this between consecutive valid samples (10 ms apart at
# 100 Hz: 20 m/s, far beyond these indoor flights) is a reset of the estimator's origin, not a
# motion; it is noted.
POSITION_JUMP_M = 0.2
# The mocap's own time origin ('Mocap timestamp' - 'Mocap time [s]') agrees with the controller's
# 'Initial timestamp' to the printing precision of 'Mocap time [s]' (6 significant digits: 50 us
# at 10..100 s); farther apart than this the two logs were started separately, which is noted.
MOCAP_ORIGIN_TOL_US = 1000.0
# At most this many jumps are listed one by one in the notes.
MAX_JUMP_NOTES = 5
# The columns read_log reads (besides the per-motor thrusts, THRUST_COLUMN): only these are
# parsed and kept.
READ_COLUMNS = frozenset((CTRL_TIME, CTRL_INITIAL, *CTRL_POS, *CTRL_QUAT, *CTRL_VEL, *CTRL_RATE, *CTRL_U,
                          MOCAP_STAMP, MOCAP_TIME, *MOCAP_POS, *MOCAP_QUAT))


def read_by_reader(name: str) -> bool:
    """Whether :func:`read_log` reads the column ``name`` (:data:`READ_COLUMNS`, the thrusts)."""
    return name in READ_COLUMNS or THRUST_COLUMN.match(name) is not None


@dataclass(frozen=True)
class AcslTable:
    """The data lines of one ACSL log as numbers: ``values[j]`` the kept columns' numbers of
    the ``j``-th data line (line ``line_nos[j]`` of the file); ``columns`` maps each kept
    column's name to its place in a row.

    A cell that is not a number is kept as NaN and remembered, the first of each column in
    ``bad`` (the column's place in a row -> the error naming its line, column and text):
    reading that column raises it, as the format says; a column nobody reads may hold anything.
    """

    path: str
    tag: str
    columns: dict[str, int]
    values: Array
    line_nos: NDArray[np.int64]
    bad: dict[int, str]
    truncated_lines: int
    dropped_rows: int

    @property
    def n_rows(self) -> int:
        return int(self.line_nos.shape[0])

    def has(self, name: str) -> bool:
        return name in self.columns

    def column(self, name: str) -> Array:
        """(N,) the numbers of column ``name``; :class:`LogError` if the log has no such column
        or one of its cells is not a number (naming the first such line)."""
        if name not in self.columns:
            raise LogError(f"{self.path}: missing column {name!r}")
        i = self.columns[name]
        if i in self.bad:
            raise LogError(self.bad[i])
        return self.values[:, i].copy()

    def columns_of(self, names: tuple[str, ...]) -> Array:
        """(N, len(names)) the numbers of the columns ``names``."""
        for name in names:  # name the first missing one before reading anything
            if name not in self.columns:
                raise LogError(f"{self.path}: missing column {name!r}")
        for name in names:
            if self.columns[name] in self.bad:
                raise LogError(self.bad[self.columns[name]])
        return self.values[:, [self.columns[n] for n in names]]  # one copy, the columns side by side

    def check_time(self, t: Array, name: str) -> None:
        """``t`` must be finite and never decrease; the error names the line
        (:func:`~qukf.logs.text.check_time_column`)."""
        check_time_column(t, self.line_nos, self.path, name)


class _Rows:
    """The numbers of an ACSL log's data lines, filled a line at a time into arrays sized once
    by the file's line ends (:func:`~qukf.logs.text.count_line_ends`), so that the reader
    never holds the file's text beyond one chunk."""

    def __init__(self, path: str, capacity: int, columns: dict[str, int]) -> None:
        self.path = path
        self.index = sorted(columns.values())  # cells to read, in the file's order
        self.slot = {c: k for k, c in enumerate(self.index)}
        self.names = {c: name for name, c in columns.items()}
        self.values = np.empty((capacity, len(self.index)))
        self.line_nos = np.empty(capacity, dtype=np.int64)
        self.bad: dict[int, str] = {}
        self.n = 0

    def add(self, line_no: int, cells: list[str]) -> None:
        row = self.values[self.n]
        try:  # the usual line: every cell a number (float() takes the padding spaces)
            row[:] = [float(cells[c]) for c in self.index]
        except ValueError:  # an empty cell, or one that is not a number: each by the format's rule
            for k, c in enumerate(self.index):
                try:
                    row[k] = parse_float(cells[c], self.path, line_no, self.names[c])
                except LogError as exc:
                    row[k] = math.nan
                    self.bad.setdefault(c, str(exc))
        self.line_nos[self.n] = line_no
        self.n += 1

    def table(self, tag: str, columns: dict[str, int], truncated: int, dropped: int) -> AcslTable:
        by_slot = {name: self.slot[c] for name, c in columns.items()}
        bad = {self.slot[c]: v for c, v in self.bad.items()}
        return AcslTable(self.path, tag, by_slot, self.values[: self.n], self.line_nos[: self.n], bad,
                         truncated, dropped)


def read_acsl_table(path: str | Path, chunk_bytes: int | None = None,
                    keep: Callable[[str], bool] | None = None) -> AcslTable:
    """The header and data lines of an ACSL log (see the module docstring for the rules), read a
    chunk of about ``chunk_bytes`` at a time (:func:`~qukf.logs.text.iter_text_chunks`); only
    the columns whose names ``keep`` accepts are parsed and kept (every named one by default)."""
    capacity = count_line_ends(path, chunk_bytes) + 1
    tag, n_cells = "", 0
    columns: dict[str, int] = {}
    rows: _Rows | None = None
    truncated = dropped = 0
    # A line with too few fields (or no ACSL prefix) is a write cut short only when it is the
    # file's last non-blank line: it waits here until the next non-blank line says otherwise.
    pending: tuple[int, re.Match[str] | None, list[str]] | None = None
    for chunk in iter_text_chunks(path, chunk_bytes):
        for k, line in enumerate(chunk.lines):
            if not line.strip():
                continue
            line_no = chunk.first_line + k
            m = ACSL_PREFIX.match(line)
            if rows is None:  # the header
                if m is None:
                    raise LogError(f"{path}: line {line_no}: not an ACSL log line (no five bracketed fields)")
                tag = m.group(3)
                header_cells = line[m.end():].split(",")
                names = [c.strip() for c in header_cells]
                columns = {name: i for i, name in enumerate(names) if name and (keep is None or keep(name))}
                n_cells = len(header_cells)
                rows = _Rows(str(path), capacity, columns)
                continue
            if pending is not None:  # not the last line after all
                dropped += _not_last(path, pending, tag, n_cells)
                pending = None
            cells = line[m.end():].split(",") if m is not None else []
            if m is None or len(cells) < n_cells:
                pending = (line_no, m, cells)
                continue
            if m.group(3) != tag:
                dropped += 1
                continue
            if len(cells) != n_cells:
                raise LogError(f"{path}: line {line_no}: {len(cells)} fields, the header has {n_cells}")
            rows.add(line_no, cells)
    if rows is None:
        raise LogError(f"{path}: empty file")
    if pending is not None:  # the flight stack was stopped mid-line
        truncated += 1
    return rows.table(tag, columns, truncated, dropped)


def _not_last(path: str | Path, line: tuple[int, re.Match[str] | None, list[str]], tag: str, n_cells: int) -> int:
    """A short line that turned out not to be the last: 1 (dropped) if it is of another tag,
    else the :class:`LogError` naming it."""
    line_no, m, cells = line
    if m is None:
        raise LogError(f"{path}: line {line_no}: not an ACSL log line (no five bracketed fields)")
    if m.group(3) != tag:
        return 1
    raise LogError(f"{path}: line {line_no}: {len(cells)} fields, the header has {n_cells}")


def _fresh(values: Array) -> BoolArray:
    return ~repeats_previous(values)


def _jump_notes(stream: Stream, threshold_m: float) -> list[str]:
    t, v = stream.valid_samples()
    if t.size < 2:
        return []
    step = np.linalg.norm(np.diff(v, axis=0), axis=1)
    big = np.nonzero(step > threshold_m)[0]
    notes = [f"{stream.name} jumps by {step[k]:.3f} m at t = {t[k + 1]:.3f} s (between valid samples)"
             for k in big[:MAX_JUMP_NOTES]]
    if big.size > MAX_JUMP_NOTES:
        notes.append(f"{stream.name}: {big.size - MAX_JUMP_NOTES} more jumps larger than {threshold_m} m")
    return notes


def _thrust_group(table: AcslTable) -> tuple[str, tuple[str, ...]] | None:
    """The vehicle whose per-motor thrust columns are not all zero, and those columns in motor
    order; ``None`` when every group is zero or absent."""
    groups: dict[str, dict[int, str]] = {}
    for name in table.columns:
        m = THRUST_COLUMN.match(name)
        if m is not None:
            groups.setdefault(m.group(1), {})[int(m.group(2))] = name
    live = []
    for vehicle, by_index in groups.items():
        if sorted(by_index) != list(range(1, len(by_index) + 1)):
            raise LogError(f"{table.path}: the thrust columns of {vehicle} are not T1..Tn")
        names = tuple(by_index[i] for i in sorted(by_index))
        if np.any(table.columns_of(names) != 0.0):
            live.append((vehicle, names))
    if len(live) > 1:
        raise LogError(f"{table.path}: thrust columns of several vehicles are non-zero: "
                       f"{', '.join(v for v, _ in live)}")
    return live[0] if live else None


@dataclass(frozen=True)
class _Part:
    """Streams of one ACSL file before the common time origin is applied (times in seconds
    from ``ref_us``, unix microseconds)."""

    streams: dict[str, tuple[Array, Array, BoolArray, str]]  # name -> (t, values, fresh, source)
    ref_us: int | None
    notes: list[str]
    vehicle: str | None = None


def _attitude(quat_raw: Array, placeholder: BoolArray) -> tuple[Array, int]:
    """NED/FRD quaternions -> ours, normalised; placeholder rows and non-unit ones NaN."""
    q = ned_frd_quaternions_to_ours(quat_raw)
    q[placeholder] = np.nan
    return unit_quaternions_or_nan(q, normalise=True)


def _controller(table: AcslTable, odometry_suffix: str) -> _Part:
    t = table.column(CTRL_TIME)
    table.check_time(t, CTRL_TIME)
    notes: list[str] = []
    ref_us: int | None = None
    if table.has(CTRL_INITIAL) and table.n_rows:
        init = table.column(CTRL_INITIAL)
        ref_us = int(init[0])
        if np.any(init != init[0]):
            notes.append(f"'{CTRL_INITIAL}' changes within the log; the first row's is used")
    pos_raw = table.columns_of(CTRL_POS)
    quat_raw = table.columns_of(CTRL_QUAT)
    rate_raw = table.columns_of(CTRL_RATE)
    vel_raw = table.columns_of(CTRL_VEL) if all(table.has(c) for c in CTRL_VEL) else None
    u_raw = table.columns_of(CTRL_U)
    placeholder = np.all(pos_raw == 0.0, axis=1) & np.all(quat_raw == [1.0, 0.0, 0.0, 0.0], axis=1)
    n_ph = int(np.count_nonzero(placeholder))
    if n_ph:
        notes.append(f"{n_ph} controller row(s) hold the placeholder odometry (position 0, quaternion "
                     f"[1, 0, 0, 0]) logged before the first odometry: NaN")
    streams: dict[str, tuple[Array, Array, BoolArray, str]] = {}
    q_ours, n_bad = _attitude(quat_raw, placeholder)
    if n_bad:
        notes.append(f"{n_bad} odometry quaternion(s) are not unit (norm off by more than 1 %): NaN")
    streams["attitude" + odometry_suffix] = (t, q_ours, _fresh(quat_raw),
                                             f"{table.path}: {', '.join(CTRL_QUAT)} (NED/FRD)")
    columns: tuple[str, ...]
    for name, raw, columns in (("position" + odometry_suffix, pos_raw, CTRL_POS), ("velocity", vel_raw, CTRL_VEL),
                            ("rate", rate_raw, CTRL_RATE)):
        if raw is None:
            continue
        ours = ned_frd_vectors_to_ours(raw)
        ours[placeholder] = np.nan
        streams[name] = (t, ours, _fresh(raw), f"{table.path}: {', '.join(columns)} (NED/FRD)")
    all_fresh = np.ones(t.shape, dtype=np.bool_)
    streams["thrust_torque"] = (t, u_raw * [1.0, 1.0, -1.0, -1.0], all_fresh,
                                f"{table.path}: [U1, U2, -U3, -U4] (FRD torques -> FLU)")
    group = _thrust_group(table)
    vehicle = None
    if group is not None:
        vehicle, cols = group
        streams["rotor_thrust"] = (t, table.columns_of(cols), all_fresh,
                                   f"{table.path}: Thrust motors {vehicle} T1..T{len(cols)} [N]")
    return _Part(streams, ref_us, notes, vehicle)


def _mocap(table: AcslTable, ref_us: int | None) -> _Part:
    stamp = table.column(MOCAP_STAMP)
    table.check_time(stamp, MOCAP_STAMP)
    notes: list[str] = []
    if ref_us is None:
        ref_us = int(stamp[0]) if stamp.size else 0
    elif table.has(MOCAP_TIME) and stamp.size:
        own_origin = float(np.median(stamp - table.column(MOCAP_TIME) * 1e6))
        if abs(own_origin - ref_us) > MOCAP_ORIGIN_TOL_US:
            notes.append(f"the mocap log counts its time from {(own_origin - ref_us) / 1e6:+.6f} s after the "
                         f"controller's initial timestamp; merged by the unix time stamps")
    t = (stamp - ref_us) / 1e6
    pos_raw = table.columns_of(MOCAP_POS)
    quat_raw = table.columns_of(MOCAP_QUAT)
    fresh_pose = _fresh(np.concatenate([pos_raw, quat_raw], axis=1))
    lost = np.all(pos_raw == 0.0, axis=1) & np.all(quat_raw == 0.0, axis=1)
    q_ours, n_bad = _attitude(quat_raw, lost)
    pos = ned_frd_vectors_to_ours(pos_raw)
    pos[lost] = np.nan
    if np.any(lost):
        notes.append(f"{int(np.count_nonzero(lost))} mocap rows hold an all-zero pose (tracking lost): NaN")
    if n_bad:
        notes.append(f"{n_bad} mocap quaternion(s) are not unit (norm off by more than 1 %): NaN")
    streams = {
        "attitude": (t, q_ours, fresh_pose, f"{table.path}: {', '.join(MOCAP_QUAT)} (NED/FRD)"),
        "position": (t, pos, fresh_pose, f"{table.path}: {', '.join(MOCAP_POS)} (NED)"),
    }
    return _Part(streams, ref_us, notes)


def _is_mocap(table: AcslTable) -> bool:
    return table.has(MOCAP_STAMP)


def read_acsl(path: str | Path, mocap: str | Path | None = None) -> FlightLog:
    """Read an ACSL controller log (optionally merged with its mocap log) or a mocap log alone.

    See the module docstring for the streams, frames, staleness and time alignment.
    :class:`LogError` for an unreadable file, a missing column (named), a line with the wrong
    number of fields or time going backwards (the line named), or a mocap log that does not
    overlap the controller log in time.
    """
    table = read_acsl_table(path, keep=read_by_reader)
    if _is_mocap(table):
        if mocap is not None:
            raise LogError(f"{path}: is a mocap log; give the controller log as the path and this one as mocap=")
        parts = [_mocap(table, None)]
        tables = [table]
        sources = str(path)
    else:
        if not table.has(CTRL_TIME):
            raise LogError(f"{path}: missing column {CTRL_TIME!r} (neither a controller nor a mocap log)")
        mtable = None
        if mocap is not None:
            mtable = read_acsl_table(mocap, keep=read_by_reader)
            if not _is_mocap(mtable):
                raise LogError(f"{mocap}: not an ACSL mocap log (missing column {MOCAP_STAMP!r})")
        ctrl = _controller(table, "_odometry" if mtable is not None else "")
        parts = [ctrl]
        tables = [table]
        sources = str(path)
        if mtable is not None:
            if ctrl.ref_us is None:
                raise LogError(f"{path}: missing column {CTRL_INITIAL!r}, needed to merge the mocap log")
            mo = _mocap(mtable, ctrl.ref_us)
            tc, tm = ctrl.streams["thrust_torque"][0], mo.streams["position"][0]
            if tc.size and tm.size and (tm[-1] < tc[0] or tm[0] > tc[-1]):
                raise LogError(f"{mocap}: does not overlap the controller log in time (mocap {tm[0]:.3f} .. "
                               f"{tm[-1]:.3f} s, controller {tc[0]:.3f} .. {tc[-1]:.3f} s after its initial timestamp)")
            parts.append(mo)
            tables.append(mtable)
            sources = f"{path} + mocap {mocap}"
    firsts = [s[0][0] for p in parts for s in p.streams.values() if s[0].size]
    origin = min(firsts) if firsts else 0.0
    streams: dict[str, Stream] = {}
    for p in parts:
        for name, (t, values, fresh, source) in p.streams.items():
            cols: tuple[str, ...] | None = None
            if name in ("attitude_odometry", "position_odometry"):
                cols = ("w", "x", "y", "z") if name.startswith("attitude") else ("x", "y", "z")
            unit = {"attitude_odometry": "-", "position_odometry": "m"}.get(name)
            frame = {"attitude_odometry": "q_wb (the flight stack's odometry): body FLU -> world z up",
                     "position_odometry": "world z up, origin re-zeroed by the flight stack at arming"}.get(name)
            if name == "rotor_thrust":
                cols = tuple(f"T{i + 1}" for i in range(values.shape[1]))
            streams[name] = make_stream(name, t - origin, values, fresh, source, columns=cols, unit=unit, frame=frame)
    notes = [n for p in parts for n in p.notes]
    for name in ("position", "position_odometry"):
        if name in streams:
            notes.extend(_jump_notes(streams[name], POSITION_JUMP_M))
    ref_us = parts[0].ref_us
    origin_us = None if ref_us is None else ref_us + round(float(origin) * 1e6)
    if _is_mocap(table):
        what = "the mocap log's first row"
    else:
        what = ("the earliest row of the controller and mocap logs" if len(parts) > 1
                else "the controller log's first row")
    metadata = {"tag": table.tag}
    if parts[0].vehicle is not None:
        metadata["vehicle"] = parts[0].vehicle
        metadata["rotors"] = str(streams["rotor_thrust"].width)
    return FlightLog(path=sources, format="acsl", streams=streams, parameters={},
                     time_origin=f"{what} (unix {origin_us} us)" if origin_us is not None else what,
                     time_origin_unix_us=origin_us,
                     truncated_lines=sum(tb.truncated_lines for tb in tables),
                     dropped_rows=sum(tb.dropped_rows for tb in tables),
                     metadata=metadata, notes=tuple(notes))
