"""Reading a text log: its lines with their numbers, and whether the last one was cut short."""

from __future__ import annotations

import math
import stat
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from qukf.logs.core import LogError


@dataclass(frozen=True)
class TextChunk:
    """Whole lines of a text file, without their line ends: ``lines[i]`` is line
    ``first_line + i``; ``last`` marks the file's last chunk, ``ends_with_newline`` whether the
    file ends with a line end (known, and set, on the last chunk only)."""

    first_line: int
    lines: list[str]
    last: bool
    ends_with_newline: bool


# The bytes a chunked reader takes at a time (it reads whole lines: at least this many bytes,
# to the end of a line). A few MiB keep the per-chunk overhead negligible and the memory flat.
CHUNK_BYTES = 4 << 20

# A UTF-8 byte-order mark, which some spreadsheet programs write at the start of a CSV.
BYTE_ORDER_MARK = "\ufeff"


def regular_file(path: str | Path) -> Path:
    """``path`` as a :class:`~pathlib.Path` when it names a regular file (or a link to one);
    :class:`LogError` naming it otherwise: a missing or unreadable file, a folder, or a FIFO,
    a device or a socket (which would block a reader, or never end)."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
    except OSError as exc:
        raise LogError(f"{path}: cannot read the file: {exc.strerror or exc}") from None
    if stat.S_ISDIR(mode):
        raise LogError(f"{path}: cannot read the file: it is a folder")
    if not stat.S_ISREG(mode):
        raise LogError(f"{path}: cannot read the file: not a regular file (a FIFO, a device or a socket)")
    return p


def read_bytes(path: str | Path, limit: int | None = None) -> bytes:
    """The regular file's bytes (its first ``limit`` only, when given); :class:`LogError`
    naming the file when it cannot be read."""
    p = regular_file(path)
    try:
        with p.open("rb") as f:
            return f.read() if limit is None else f.read(limit)
    except OSError as exc:
        raise LogError(f"{path}: cannot read the file: {exc.strerror or exc}") from None


def iter_text_chunks(path: str | Path, chunk_bytes: int | None = None) -> Iterator[TextChunk]:
    """The regular file as UTF-8 text (lines split at ``\\n`` or ``\\r\\n``, a leading
    byte-order mark dropped), in :class:`TextChunk` s of about ``chunk_bytes`` each, read one at
    a time (default :data:`CHUNK_BYTES`): memory stays at a chunk whatever the file's size.
    :class:`LogError` naming the file (and the byte) when it cannot be read or is not UTF-8."""
    size = CHUNK_BYTES if chunk_bytes is None else chunk_bytes
    p = regular_file(path)
    offset, line_no = 0, 1
    try:
        with p.open("rb") as f:
            # One chunk's bytes, then its text, then its lines, each let go once the next is made:
            # a reader holds about three times a chunk, and the one its caller still holds.
            data = b"".join(f.readlines(size))
            while data:
                last = not f.peek(1)  # nothing left to read: this chunk is the file's last
                try:
                    text = data.decode("utf-8")
                except UnicodeDecodeError as exc:
                    raise LogError(f"{path}: not a text log (byte {offset + exc.start} is not UTF-8)") from None
                offset += len(data)
                del data
                if line_no == 1:
                    text = text.removeprefix(BYTE_ORDER_MARK)
                ends = text.endswith("\n")
                lines = text.split("\n")
                del text
                if ends:
                    lines.pop()
                for i, ln in enumerate(lines):
                    if ln.endswith("\r"):
                        lines[i] = ln[:-1]
                yield TextChunk(line_no, lines, last, ends and last)
                line_no += len(lines)
                del lines
                data = b"".join(f.readlines(size))
    except OSError as exc:
        raise LogError(f"{path}: cannot read the file: {exc.strerror or exc}") from None


def count_line_ends(path: str | Path, chunk_bytes: int | None = None) -> int:
    """The ``\\n`` in the regular file, counted ``chunk_bytes`` at a time (default
    :data:`CHUNK_BYTES`; a bound on its lines, less one when its last line has no end): what a
    reader sizes its arrays by before it parses, so that it never holds a table twice.
    :class:`LogError` naming the file when it cannot be read."""
    size = CHUNK_BYTES if chunk_bytes is None else chunk_bytes
    p = regular_file(path)
    n = 0
    try:
        with p.open("rb") as f:
            for block in iter(lambda: f.read(size), b""):
                n += block.count(b"\n")
    except OSError as exc:
        raise LogError(f"{path}: cannot read the file: {exc.strerror or exc}") from None
    return n


def parse_float(cell: str, path: str | Path, line_no: int, column: str) -> float:
    """A number cell: empty, ``nan`` or ``-nan`` (as C++ prints it) is NaN; anything else that
    is not a number is a :class:`LogError` naming the line and column."""
    s = cell.strip()
    if not s:
        return math.nan
    try:
        return float(s)
    except ValueError:
        raise LogError(f"{path}: line {line_no}: column {column!r}: not a number: {s!r}") from None


def check_time_column(t: NDArray[np.float64], line_nos: Sequence[int] | NDArray[np.int64], path: str | Path,
                      name: str) -> None:
    """A log's time column ``t`` (N,) must be finite and never decrease: else a
    :class:`LogError` naming the line (``line_nos[i]`` is the line of ``t[i]``)."""
    for j in np.nonzero(~np.isfinite(t))[0][:1]:
        raise LogError(f"{path}: line {line_nos[j]}: {name} is not finite")
    back = np.nonzero(np.diff(t) < 0.0)[0]
    if back.size:
        j = int(back[0]) + 1
        raise LogError(f"{path}: line {line_nos[j]}: time goes backwards ({name} {float(t[j])!r} "
                       f"after {float(t[j - 1])!r})")
