"""The qukf flight-log CSV: one row per sample, in our conventions; its writer and reader.

Schema (version 1). A header row, then one row per time step, cells separated by ``,``. Names
carry their frame and unit; column order is free (the writer uses the order below). An empty
cell, or ``nan``, means "no sample" of that sensor in that row (the reader keeps NaN, the
replay skips that sensor's sample). Frames are ours: world z up, body FLU (x forward, y left,
z up) at the centre of mass; quaternions scalar first, Hamilton, ``q_wb`` rotating body vectors
into the world.

=====================================================  ========  ================================
columns                                                required  meaning
=====================================================  ========  ================================
``t_s``                                                yes       time (s), non-decreasing; the
                                                                 first row's is the log's origin
``q_wb_w, q_wb_x, q_wb_y, q_wb_z``                     yes       attitude, unit quaternion
``r_w_x_m, r_w_y_m, r_w_z_m``                          yes       position (m), world
``v_w_x_m_s, v_w_y_m_s, v_w_z_m_s``                    no        velocity (m/s), world
``omega_b_x_rad_s, omega_b_y_rad_s, omega_b_z_rad_s``  yes       body rate (rad/s), body
``T1_n, ..., Tk_n``                                    one of    thrust of rotor i (N) along its
                                                       these     axis (rotor order and geometry
                                                       two       are the vehicle's)
``thrust_b_z_n, torque_b_x_n_m, torque_b_y_n_m,``                total thrust along body +z (N)
``torque_b_z_n_m``                                               and rotor torques (N m), body
``acc_b_x_m_s2, acc_b_y_m_s2, acc_b_z_m_s2``           no        accelerometer: specific force
                                                                 (m/s^2), body (+9.81 z at rest)
``gyro_b_x_rad_s, gyro_b_y_rad_s, gyro_b_z_rad_s``     no        raw gyro (rad/s), body
``f_h_w_x_n, f_h_w_y_n, f_h_w_z_n,``                   no        the true external wrench
``m_h_b_x_n_m, m_h_b_y_n_m, m_h_b_z_n_m``                        (simulations): force (N) world,
                                                                 torque (N m) body
=====================================================  ========  ================================

The measurement columns of a row are samples taken at ``t_s``; the actuation columns (rotor
thrusts, or total thrust and torques) are what was applied from ``t_s`` until the next row's.
A group of columns (the three of a vector) is all present or all absent; an unknown column is
an error (a misspelt optional column would otherwise be ignored). Rotor columns run
``T1_n .. Tk_n`` without gaps. :func:`write_csv` writes each number in the shortest form that
reads back to the same float64 (or with ``significant_digits``), so :func:`read_csv` returns
exactly what was written; NaN is written as an empty cell. The reader gives every row
``fresh`` True (a CSV holds samples, not repeats) and subtracts the first ``t_s``, so a file
whose first ``t_s`` is 0 comes back bit for bit. A quaternion within 1e-9 of unit norm is
taken as it is (a written one comes back bit for bit), one farther off but within 1 % is
divided by its norm (five or six decimals, as spreadsheets and other tools write them), and
one farther than 1 % from unit is NaN. A leading UTF-8 byte-order mark is ignored.
"""

from __future__ import annotations

import io
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qukf._io import temporary_beside, write_atomic_with
from qukf._memory import release_free_memory
from qukf.logs.core import Array, FlightLog, LogError, make_stream
from qukf.logs.frames import QUAT_EXACT_TOL, unit_quaternions_or_nan
from qukf.logs.text import check_time_column, count_line_ends, iter_text_chunks, parse_float

T_COLUMN = "t_s"
# Stream name -> its columns, in the writer's order (rotor_thrust: T1_n .. Tk_n, see ROTOR_COLUMN).
CSV_GROUPS: dict[str, tuple[str, ...]] = {
    "attitude": ("q_wb_w", "q_wb_x", "q_wb_y", "q_wb_z"),
    "position": ("r_w_x_m", "r_w_y_m", "r_w_z_m"),
    "velocity": ("v_w_x_m_s", "v_w_y_m_s", "v_w_z_m_s"),
    "rate": ("omega_b_x_rad_s", "omega_b_y_rad_s", "omega_b_z_rad_s"),
    "thrust_torque": ("thrust_b_z_n", "torque_b_x_n_m", "torque_b_y_n_m", "torque_b_z_n_m"),
    "accelerometer": ("acc_b_x_m_s2", "acc_b_y_m_s2", "acc_b_z_m_s2"),
    "gyro": ("gyro_b_x_rad_s", "gyro_b_y_rad_s", "gyro_b_z_rad_s"),
    "true_wrench": ("f_h_w_x_n", "f_h_w_y_n", "f_h_w_z_n", "m_h_b_x_n_m", "m_h_b_y_n_m", "m_h_b_z_n_m"),
}
REQUIRED_GROUPS = ("attitude", "position", "rate")
ACTUATION_GROUPS = ("rotor_thrust", "thrust_torque")
ROTOR_COLUMN = re.compile(r"^T([1-9][0-9]*)_n$")
# What check_csv_header reads: enough for a header of every column of the schema and more.
HEADER_PROBE_BYTES = 65536
# The writer's column order: t, then these streams (rotor_thrust's columns after rate's).
WRITE_ORDER = ("attitude", "position", "velocity", "rate", "rotor_thrust", "thrust_torque",
               "accelerometer", "gyro", "true_wrench")
# Magnitudes no multirotor's log can hold, in each stream's unit (far beyond any real one: a
# position 1000 km away, 1000 rad/s, a hundred tonnes of thrust); a cell beyond is a damaged
# or mis-scaled number, and no sample of its sensor.
IMPLAUSIBLE_ABOVE: dict[str, float] = {
    "position": 1e6,  # m
    "velocity": 1e3,  # m/s
    "rate": 1e3,  # rad/s
    "gyro": 1e3,  # rad/s
    "accelerometer": 1e4,  # m/s^2
    "rotor_thrust": 1e6,  # N
    "thrust_torque": 1e6,  # N, N m
    "true_wrench": 1e6,  # N, N m
}
# A replay samples a multirotor at tens of Hz or more: a median step between rows above this
# is a t_s in other units (ms or µs), not a flight log at that rate.
MAX_MEDIAN_ROW_STEP_S = 1.0


def rotor_columns(k: int) -> tuple[str, ...]:
    """``("T1_n", ..., "Tk_n")``."""
    return tuple(f"T{i}_n" for i in range(1, k + 1))


def _format(x: float, digits: int | None) -> str:
    if math.isnan(x):
        return ""
    return repr(x) if digits is None else f"{x:.{digits}g}"


def _as_2d(name: str, a: ArrayLike, n: int, width: int | None) -> Array:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] != n or (arr.shape[1] != width if width is not None else arr.shape[1] < 1):
        want = f"({n}, {width})" if width is not None else f"({n}, k)"
        raise LogError(f"write_csv: {name} must have shape {want}, got {arr.shape}")
    return arr


def write_csv(path: str | Path, t_s: ArrayLike, q_wb: ArrayLike, r_w: ArrayLike, omega_b: ArrayLike, *,
              v_w: ArrayLike | None = None, rotor_thrust_n: ArrayLike | None = None,
              thrust_torque: ArrayLike | None = None, accelerometer: ArrayLike | None = None,
              gyro: ArrayLike | None = None, true_wrench: ArrayLike | None = None,
              significant_digits: int | None = None) -> None:
    """Write a flight log in the schema of this module (see the module docstring).

    ``t_s`` (N,) s, non-decreasing; ``q_wb`` (N, 4); ``r_w`` (N, 3) m world; ``omega_b``
    (N, 3) rad/s body; optional ``v_w`` (N, 3) m/s world, ``rotor_thrust_n`` (N, k) N,
    ``thrust_torque`` (N, 4) ``[F_th N, Mx, My, Mz N m]`` body, ``accelerometer`` (N, 3) m/s^2
    body specific force, ``gyro`` (N, 3) rad/s body, ``true_wrench`` (N, 6) ``[F_h world N,
    M_h body N m]``; at least one of ``rotor_thrust_n`` and ``thrust_torque``. NaN is written as
    an empty cell. ``significant_digits`` (default: the shortest exact form) rounds every
    number. The file is written aside and moved into place: never half-written.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1:
        raise LogError(f"write_csv: t_s must have shape (N,), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise LogError("write_csv: t_s must be finite")
    if np.any(np.diff(t) < 0.0):
        raise LogError(f"write_csv: t_s goes backwards at row {int(np.argmax(np.diff(t) < 0.0)) + 1}")
    if rotor_thrust_n is None and thrust_torque is None:
        raise LogError("write_csv: give rotor_thrust_n or thrust_torque (or both)")
    if significant_digits is not None and not 1 <= significant_digits <= 17:
        raise LogError(f"write_csv: significant_digits must be 1..17, got {significant_digits}")
    n = t.shape[0]
    given: dict[str, tuple[str, ArrayLike | None]] = {  # stream -> (argument, array)
        "attitude": ("q_wb", q_wb), "position": ("r_w", r_w), "velocity": ("v_w", v_w),
        "rate": ("omega_b", omega_b), "rotor_thrust": ("rotor_thrust_n", rotor_thrust_n),
        "thrust_torque": ("thrust_torque", thrust_torque), "accelerometer": ("accelerometer", accelerometer),
        "gyro": ("gyro", gyro), "true_wrench": ("true_wrench", true_wrench)}
    groups = [name for name in WRITE_ORDER if given[name][1] is not None]
    blocks = [t[:, None]]
    for g in groups:
        arg, a = given[g]
        assert a is not None  # the groups are the arrays given
        blocks.append(_as_2d(arg, a, n, None if g == "rotor_thrust" else len(CSV_GROUPS[g])))
    rotors = blocks[1 + groups.index("rotor_thrust")].shape[1] if "rotor_thrust" in groups else 0
    header = _header(groups, rotors)
    table = np.concatenate(blocks, axis=1)

    def write(tmp: Path) -> None:
        with tmp.open("w", encoding="utf-8", newline="\n") as f:
            f.write(",".join(header) + "\n")
            for row in table.tolist():
                f.write(_format_row(row, significant_digits))

    write_atomic_with(path, write)


def _header(groups: Sequence[str], rotor_count: int) -> list[str]:
    """The header's cells: ``t_s``, then each group's columns (``rotor_thrust``: ``rotor_count``)."""
    out = [T_COLUMN]
    for g in groups:
        out.extend(rotor_columns(rotor_count) if g == "rotor_thrust" else CSV_GROUPS[g])
    return out


def _format_row(row: Sequence[float], digits: int | None) -> str:
    """One line of the CSV (its newline included): the numbers, NaN as an empty cell."""
    return ",".join(_format(x, digits) for x in row) + "\n"


class CsvWriter:
    """A CSV of the schema written row by row as samples come (a live stream's), so that memory
    does not grow with the rows: the header of ``t_s`` and the ``groups`` (stream names in
    :data:`WRITE_ORDER`; ``rotor_thrust`` with ``rotor_count`` columns), then one line per
    :meth:`write`. The lines go to a temporary file beside ``path`` that :meth:`close` moves into
    place (never half-written; :meth:`abort`, or an error inside ``with``, removes it).
    ``significant_digits`` as for :func:`write_csv`."""

    def __init__(self, path: str | Path, groups: Sequence[str], rotor_count: int = 0,
                 significant_digits: int | None = None) -> None:
        unknown = [g for g in groups if g not in WRITE_ORDER]
        if unknown:
            raise LogError(f"CsvWriter: unknown stream {unknown[0]!r} (choose from: {', '.join(WRITE_ORDER)})")
        if not any(g in ACTUATION_GROUPS for g in groups) or not all(g in groups for g in REQUIRED_GROUPS):
            raise LogError(f"CsvWriter: the groups must hold {', '.join(REQUIRED_GROUPS)} and an input "
                           f"({' or '.join(ACTUATION_GROUPS)}), got {list(groups)}")
        if "rotor_thrust" in groups and rotor_count < 1:
            raise LogError(f"CsvWriter: rotor_thrust needs rotor_count >= 1, got {rotor_count}")
        self.path = Path(path)
        self.groups = tuple(g for g in WRITE_ORDER if g in groups)
        self._widths = {g: rotor_count if g == "rotor_thrust" else len(CSV_GROUPS[g]) for g in self.groups}
        self._digits = significant_digits
        self._tmp = temporary_beside(self.path)
        self._file = self._tmp.open("w", encoding="utf-8", newline="\n")
        self._file.write(",".join(_header(self.groups, rotor_count)) + "\n")
        self.rows = 0
        self._last_t = -math.inf

    def write(self, t_s: float, values: Mapping[str, ArrayLike]) -> None:
        """One row at ``t_s`` (s, not before the previous row's): each group's numbers from
        ``values`` (by stream name), NaN (empty cells) for a group it does not hold."""
        if not (math.isfinite(t_s) and t_s >= self._last_t):
            raise LogError(f"CsvWriter: t_s must be finite and not before the previous row's, got {t_s!r} after "
                           f"{self._last_t!r}")
        row = [float(t_s)]
        for g in self.groups:
            w = self._widths[g]
            v = values.get(g)
            if v is None:
                row.extend([math.nan] * w)
                continue
            a = np.asarray(v, dtype=np.float64).reshape(-1)
            if a.size != w:
                raise LogError(f"CsvWriter: {g} must have {w} numbers, got {a.size}")
            row.extend(a.tolist())
        self._file.write(_format_row(row, self._digits))
        self._last_t = t_s
        self.rows += 1

    def close(self) -> int:
        """Move the file into place; returns its rows."""
        self._file.close()
        os.replace(self._tmp, self.path)
        return self.rows

    def abort(self) -> None:
        """Close and remove the temporary file (nothing is written at ``path``)."""
        self._file.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> CsvWriter:
        return self

    def __exit__(self, kind: object, *rest: object) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


def _groups_of(header: Sequence[str], path: str) -> tuple[dict[str, list[int]], int]:
    """Stream name -> the header indices of its columns (in the schema's order); the index of t_s."""
    index: dict[str, int] = {}
    for i, name in enumerate(header):
        if not name:
            raise LogError(f"{path}: line 1: empty column name (column {i + 1})")
        if name in index:
            raise LogError(f"{path}: line 1: column {name!r} appears twice")
        index[name] = i
    if T_COLUMN not in index:
        raise LogError(f"{path}: missing column {T_COLUMN!r}")
    known = {T_COLUMN} | {c for cols in CSV_GROUPS.values() for c in cols}
    rotors = {}
    for name in index:
        m = ROTOR_COLUMN.match(name)
        if m is not None:
            rotors[int(m.group(1))] = name
        elif name not in known:
            raise LogError(f"{path}: unknown column {name!r} (the schema is in qukf.logs.csvlog)")
    groups: dict[str, list[int]] = {}
    for gname, cols in CSV_GROUPS.items():
        present = [c for c in cols if c in index]
        if not present:
            if gname in REQUIRED_GROUPS:
                raise LogError(f"{path}: missing column {cols[0]!r}")
            continue
        for c in cols:
            if c not in index:
                raise LogError(f"{path}: missing column {c!r} ({gname} needs {', '.join(cols)})")
        groups[gname] = [index[c] for c in cols]
    if rotors:
        k = max(rotors)
        for i in range(1, k + 1):
            if i not in rotors:
                raise LogError(f"{path}: missing column 'T{i}_n' (rotor columns run T1_n .. T{k}_n)")
        groups["rotor_thrust"] = [index[rotors[i]] for i in range(1, k + 1)]
    if not any(g in groups for g in ACTUATION_GROUPS):
        raise LogError(f"{path}: missing column 'T1_n' or 'thrust_b_z_n' (per-rotor thrusts or total thrust "
                       f"and torques)")
    return groups, index[T_COLUMN]


def _unusable_cells(values: Array, name: str, columns: Sequence[str], line_nos: NDArray[np.int64]) -> str:
    """Set to NaN (no sample) the rows of the stream ``name``'s ``values`` (N, k) that hold an
    infinite or an implausible number (:data:`IMPLAUSIBLE_ABOVE`), in place; a note naming how
    many, and the first one's line and column, or ``""``."""
    limit = IMPLAUSIBLE_ABOVE.get(name, math.inf)
    with np.errstate(invalid="ignore"):
        bad_cells = np.isinf(values) | (np.abs(values) > limit)
    rows = np.flatnonzero(bad_cells.any(axis=1))
    if not rows.size:
        return ""
    i = int(rows[0])
    j = int(np.flatnonzero(bad_cells[i])[0])
    first = float(values[i, j])
    why = "infinite" if math.isinf(first) else f"beyond {limit:g} in magnitude"
    values[rows] = np.nan
    return (f"{rows.size} {name} sample(s) hold an infinite or implausible number and are no sample "
            f"(the first: line {line_nos[i]}, column {columns[j]!r}: {first!r}, {why})")


def _filled(text: str) -> str:
    """``text`` (lines joined by ``\\n``) with every empty cell written ``nan``: what the
    fast parser reads (it takes no empty field)."""
    # Two passes: ",,," becomes ",nan,," and then ",nan,nan,".
    text = text.replace(",,", ",nan,").replace(",,", ",nan,")
    text = text.replace("\n,", "\nnan,").replace(",\n", ",nan\n")
    if text.startswith(","):
        text = "nan" + text
    if text.endswith(","):
        text += "nan"
    return text


def _parse_fast(lines: list[str], width: int) -> Array | None:
    """The numbers of ``lines`` (every one a data row of ``width`` cells) through numpy's C
    parser, or None when it cannot take them all (a blank line, a cell count that differs, a
    cell it does not read): the caller then parses them cell by cell, which names the fault.
    Where it succeeds its numbers are those of :func:`~qukf.logs.text.parse_float` (both read
    a decimal correctly rounded; it is the stricter of the two, so it never takes a cell the
    other refuses)."""
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data"
            table = np.loadtxt(io.StringIO(_filled("\n".join(lines))), delimiter=",", comments=None,
                               dtype=np.float64, ndmin=2)
    except ValueError:
        return None
    return table if table.shape == (len(lines), width) else None


def _header_line(lines: Sequence[str]) -> tuple[int, list[str]] | None:
    """The index of the first non-blank line of ``lines`` and its cells (the header), or None."""
    i = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    return None if i is None else (i, [c.strip() for c in lines[i].split(",")])


def check_csv_header(path: str | Path) -> None:
    """The checks :func:`read_csv` makes on the header (a missing, unknown, empty or repeated
    column), on the file's first whole lines of about :data:`HEADER_PROBE_BYTES` (one chunk of
    :func:`~qukf.logs.text.iter_text_chunks`, which reads one more ahead): :class:`LogError` as
    read_csv's; nothing when they pass or the header lies beyond them (read_csv then tells)."""
    chunk = next(iter_text_chunks(path, HEADER_PROBE_BYTES), None)
    found = None if chunk is None else _header_line(chunk.lines)
    if found is not None:
        _groups_of(found[1], str(path))


def read_csv(path: str | Path) -> FlightLog:
    """Read a flight-log CSV (the schema of this module) into a :class:`FlightLog`.

    :class:`LogError` for an unreadable file, a missing or unknown column (named), a row with
    the wrong number of cells, a cell that is not a number, or an empty or decreasing ``t_s``
    (the line named). A last line with fewer cells than the header (a write cut short) is
    skipped and counted in ``truncated_lines``. The file is read a chunk at a time
    (:func:`~qukf.logs.text.iter_text_chunks`), each parsed by numpy's C parser where it can,
    into each stream's own array, sized beforehand by the file's line count
    (:func:`~qukf.logs.text.count_line_ends`): memory is the streams' numbers and one chunk,
    never the table twice, and time is linear in the file's size.
    """
    capacity = count_line_ends(path) + 1  # at least the data rows: a last line may lack its end
    header: list[str] | None = None
    groups: dict[str, list[int]] = {}
    t_index = 0
    t = np.empty(0)
    line_nos = np.empty(0, dtype=np.int64)
    columns: dict[str, Array] = {}  # stream -> (capacity, k), filled a chunk at a time
    n = 0
    truncated = 0
    short_line: tuple[int, int] | None = None  # (line, cells) of a short line, allowed if the file's last

    def store(block: Array, numbers: NDArray[np.int64]) -> None:
        nonlocal n
        m = block.shape[0]
        t[n : n + m] = block[:, t_index]
        line_nos[n : n + m] = numbers
        for name, idx in groups.items():
            columns[name][n : n + m] = block[:, idx]
        n += m

    for chunk in iter_text_chunks(path):
        lines, first = chunk.lines, chunk.first_line
        if header is None:
            found = _header_line(lines)
            if found is None:
                continue
            i, header = found
            groups, t_index = _groups_of(header, str(path))
            t = np.empty(capacity)
            line_nos = np.empty(capacity, dtype=np.int64)
            columns = {name: np.empty((capacity, len(idx))) for name, idx in groups.items()}
            lines, first = lines[i + 1 :], first + i + 1
        if not lines:
            continue
        if short_line is not None and any(ln.strip() for ln in lines):
            raise LogError(f"{path}: line {short_line[0]}: {short_line[1]} cells, the header has {len(header)}")
        fast = _parse_fast(lines, len(header))
        if fast is not None:
            store(fast, np.arange(first, first + len(lines), dtype=np.int64))
            continue
        rows: list[tuple[int, list[str]]] = []
        numbered = [(first + i, ln) for i, ln in enumerate(lines) if ln.strip()]
        for k, (line_no, line) in enumerate(numbered):
            cells = line.split(",")
            if len(cells) != len(header):
                if k == len(numbered) - 1 and len(cells) < len(header):
                    short_line = (line_no, len(cells))  # the file's last line, unless more follow
                    continue
                raise LogError(f"{path}: line {line_no}: {len(cells)} cells, the header has {len(header)}")
            rows.append((line_no, cells))
        store(np.array([[parse_float(c, path, ln, header[j]) for j, c in enumerate(cells)]
                        for ln, cells in rows], dtype=np.float64).reshape(len(rows), len(header)),
              np.array([ln for ln, _ in rows], dtype=np.int64))
    if header is None:
        raise LogError(f"{path}: empty file")
    if short_line is not None:
        truncated = 1
    t, line_nos = t[:n], line_nos[:n]
    for j in np.nonzero(np.isnan(t))[0][:1]:
        raise LogError(f"{path}: line {line_nos[j]}: {T_COLUMN} is empty")
    check_time_column(t, line_nos, path, T_COLUMN)
    step_s = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    if step_s > MAX_MEDIAN_ROW_STEP_S:
        raise LogError(f"{path}: column {T_COLUMN!r}: the median step between rows is {step_s:g} s; "
                       f"{T_COLUMN} must be in seconds (is it in ms or µs?)")
    t0 = float(t[0]) if t.size else 0.0
    notes = []
    streams = {}
    fresh = np.ones(t.shape, dtype=np.bool_)
    fresh.flags.writeable = False
    # One time column, shared by every stream: an array of its own (t is a view of the buffer
    # sized by the line count, which each stream would otherwise copy), read-only.
    t = np.array(t, copy=True)
    t -= t0  # in place: the same numbers as t - t0
    t.flags.writeable = False
    for name in WRITE_ORDER:
        if name not in groups:
            continue
        values = columns.pop(name)[:n]
        note = _unusable_cells(values, name, [header[j] for j in groups[name]], line_nos)
        if note:
            notes.append(note)
        if name == "attitude":
            values, n_bad = unit_quaternions_or_nan(values, normalise=True, unchanged_within=QUAT_EXACT_TOL)
            if n_bad:
                notes.append(f"{n_bad} quaternion(s) are not unit (norm off by more than 1 %): NaN")
        cols = tuple(header[j] for j in groups[name])
        streams[name] = make_stream(name, t, values, fresh, f"{path}: {', '.join(cols)}",
                                    columns=cols if name == "rotor_thrust" else None)
    if t0 != 0.0:
        notes.append(f"the first row's t_s is {t0!r} s: every t is t_s minus that")
    columns, line_nos = {}, np.empty(0, dtype=np.int64)  # the line-count-sized buffers go
    release_free_memory()  # and their pages, and the chunks', to the system
    return FlightLog(path=str(path), format="csv", streams=streams, parameters={},
                     time_origin=f"the first row (t_s = {t0!r} s)", time_origin_unix_us=None,
                     truncated_lines=truncated, dropped_rows=0, notes=tuple(notes))
