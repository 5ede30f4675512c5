"""Writing outputs atomically: every file qukf writes goes to a hidden temporary file beside its
destination and is then moved into place (:func:`os.replace`), so that a reader, or a run
killed half-way, never leaves a half-written file under the destination's name; a failed write
leaves no temporary file behind.

* :func:`write_atomic` writes bytes or text;
* :func:`write_atomic_with` writes through a function given the temporary path (a figure's
  ``savefig``, :func:`numpy.savez`); the temporary path ends with the destination's suffix, so
  that such writers keep the format;
* :func:`write_json_atomic` writes JSON (non-finite numbers as ``null``, :func:`qukf.configio.jsonable`);
* :func:`atomic_directory` gathers several files in a hidden folder beside the destination
  folder and moves them in only when all were written.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from qukf.configio import jsonable


def _temporary_beside(path: Path) -> Path:
    """A hidden name in ``path``'s folder, unique to this process and call, ending with the
    suffix of ``path`` (not created: the writer creates it, with the permissions of any file)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp{path.suffix}")


def write_atomic_with(path: str | Path, write: Callable[[Path], Any]) -> Path:
    """Call ``write(tmp)`` with a temporary path beside ``path``, then move the file written to
    ``path``; on an error the temporary file is removed and the error raised. ``path``'s folder
    must exist (a missing one is the :class:`OSError` of the write). Returns ``path``."""
    path = Path(path)
    tmp = _temporary_beside(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_atomic(path: str | Path, data: bytes | str, encoding: str = "utf-8") -> Path:
    """Write ``data`` (bytes as they are, text in ``encoding`` with ``\\n`` line ends) to ``path``
    atomically (:func:`write_atomic_with`). Returns ``path``."""
    if isinstance(data, bytes):
        return write_atomic_with(path, lambda tmp: tmp.write_bytes(data))
    return write_atomic_with(path, lambda tmp: tmp.write_text(data, encoding=encoding, newline="\n"))


def write_json_atomic(path: str | Path, data: Any, indent: int | None = 2, ensure_ascii: bool = False) -> Path:
    """``data`` as JSON (:func:`qukf.configio.jsonable`: numpy values as Python ones, NaN and
    infinities as ``null``), one trailing newline, written atomically to ``path``."""
    return write_atomic(path, json.dumps(jsonable(data), indent=indent, ensure_ascii=ensure_ascii) + "\n")


@contextmanager
def atomic_directory(out_dir: str | Path) -> Iterator[tuple[Path, list[str]]]:
    """Write a set of files into ``out_dir`` together: yields ``(tmp, names)``, a hidden folder
    beside ``out_dir`` and a list to which the caller appends the name of each file it wrote
    there; on a normal exit they are moved into ``out_dir`` (created if needed), on an error
    none is, and the hidden folder is removed either way."""
    out_dir = Path(out_dir)
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=parent))
    names: list[str] = []
    try:
        yield tmp, names
        out_dir.mkdir(parents=True, exist_ok=True)
        for n in names:
            os.replace(tmp / n, out_dir / n)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
