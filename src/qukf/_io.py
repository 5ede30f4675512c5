"""Writing outputs atomically: every file qukf writes goes to a hidden temporary file beside its
destination and is then moved into place (:func:`os.replace`), so that a reader, or a run
killed half-way, never leaves a half-written file under the destination's name; a failed write
leaves no temporary file behind.

* :func:`write_atomic` writes bytes or text;
* :func:`write_atomic_with` writes through a function given the temporary path (a figure's
  ``savefig``, :func:`numpy.savez`); the temporary path ends with the destination's suffix, so
  that such writers keep the format;
* :func:`write_json_atomic` writes JSON (non-finite numbers as ``null``, :func:`jsonable`);
* :func:`atomic_directory` writes a run's set of files into a folder as a whole: they are
  gathered in a hidden folder and replace the folder's earlier set only when all were written
  (see there for what "as a whole" means on a mount point or beside other files).
"""

from __future__ import annotations

import ctypes
import errno
import json
import math
import os
import re
import secrets
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def jsonable(v: Any) -> Any:
    """``v`` as JSON can hold it: every non-finite float as ``None`` (JSON has no infinity or
    NaN), numpy arrays and scalars as Python lists and numbers, through mappings (keys as
    strings), lists and tuples."""
    if type(v).__module__ == "numpy" and hasattr(v, "tolist"):  # an array or a scalar (numpy not imported here)
        return jsonable(v.tolist())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, Mapping):
        return {k if isinstance(k, str) else str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [jsonable(x) for x in v]
    return v


def temporary_beside(path: Path) -> Path:
    """A hidden name in ``path``'s folder, unique to this process and call, ending with the
    suffix of ``path`` (not created: the writer creates it, with the permissions of any file)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp{path.suffix}")


def write_atomic_with(path: str | Path, write: Callable[[Path], Any]) -> Path:
    """Call ``write(tmp)`` with a temporary path beside ``path``, then move the file written to
    ``path``; on an error the temporary file is removed and the error raised. ``path``'s folder
    must exist (a missing one is the :class:`OSError` of the write). Returns ``path``."""
    path = Path(path)
    tmp = temporary_beside(path)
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
    """``data`` as JSON (:func:`jsonable`: numpy values as Python ones, NaN and
    infinities as ``null``), one trailing newline, written atomically to ``path``."""
    return write_atomic(path, json.dumps(jsonable(data), indent=indent, ensure_ascii=ensure_ascii) + "\n")


# In a folder of outputs: the names of the files of the set written there last, one per line.
MANIFEST = ".qukf-outputs"
# The hidden staging folders of atomic_directory: ".<folder name>.<pid>.<random>.tmp".
_STAGING = re.compile(r"^\.(?P<name>.+)\.(?P<pid>[0-9]+)\.[A-Za-z0-9_]+\.tmp$")


def _exchange(a: Path, b: Path) -> bool:
    """Swap the paths ``a`` and ``b`` in one step (Linux's ``renameat2`` with
    ``RENAME_EXCHANGE``); False where the system or the file system cannot."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def process_alive(pid: int) -> bool:
    """Whether the process ``pid`` exists (this one's included)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_leftovers(folder: Path, name: str) -> None:
    """Remove the staging folders for ``name`` in ``folder`` left by processes that were killed."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for e in entries:
        m = _STAGING.match(e.name)
        if m and m["name"] == name and not process_alive(int(m["pid"])):
            shutil.rmtree(e.path, ignore_errors=True)


def _manifest(out_dir: Path) -> set[str] | None:
    """The names of the last set written into ``out_dir`` (None without a manifest)."""
    try:
        return {n for n in (out_dir / MANIFEST).read_text(encoding="utf-8").splitlines() if n}
    except OSError:
        return None


def _whole(out_dir: Path) -> bool:
    """Whether ``out_dir`` can be replaced as a whole: it does not exist yet, or it is a folder
    on its parent's file system (not a mount point) that holds nothing but the set written
    there last (or nothing at all)."""
    if not out_dir.exists():
        return True
    if not out_dir.is_dir() or out_dir.is_symlink() or os.path.ismount(out_dir):
        return False
    if out_dir.stat().st_dev != out_dir.resolve().parent.stat().st_dev:
        return False
    entries = {e.name for e in os.scandir(out_dir) if not _STAGING.match(e.name)}
    return entries <= (_manifest(out_dir) or set()) | {MANIFEST}


def _folder_mode(out_dir: Path) -> int:
    """The permissions a new folder gets (those of ``out_dir`` when it exists)."""
    if out_dir.is_dir():
        return out_dir.stat().st_mode & 0o7777
    mask = os.umask(0)
    os.umask(mask)
    return 0o777 & ~mask


@contextmanager
def atomic_directory(out_dir: str | Path) -> Iterator[tuple[Path, list[str]]]:
    """Write a run's set of files into ``out_dir`` as a whole: yields ``(tmp, names)``, a hidden
    staging folder and a list to which the caller appends the name of each file it wrote there.
    On a normal exit the set replaces the one written there last (listed in ``out_dir``'s
    :data:`MANIFEST`, whose files not in the new set are removed); on an error nothing
    changes. Staging folders left by a killed process are removed.

    When ``out_dir`` holds nothing but its last set (or does not exist), the staging folder is
    made beside it and the two folders are swapped in one step (``renameat2``; elsewhere two
    renames): a reader, or a kill at any moment, sees the whole old set or the whole new one.
    When it holds other files, or is a mount point, the staging folder is made inside it and
    the files are moved in one by one (each whole, the set not), leaving the other files alone.
    """
    out_dir = Path(out_dir)
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    whole = _whole(out_dir)
    stage_in = parent if whole else out_dir
    _remove_leftovers(stage_in, out_dir.name)
    mode = _folder_mode(out_dir)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.{os.getpid()}.", suffix=".tmp", dir=stage_in))
    names: list[str] = []
    try:
        yield tmp, names
        (tmp / MANIFEST).write_text("".join(f"{n}\n" for n in names), encoding="utf-8")
        if whole:
            os.chmod(tmp, mode)
            if not out_dir.exists():
                os.rename(tmp, out_dir)
            elif not _exchange(tmp, out_dir):  # tmp now holds the old set, removed below
                old = stage_in / f".{out_dir.name}.{os.getpid()}.old{secrets.token_hex(4)}.tmp"
                os.rename(out_dir, old)
                os.rename(tmp, out_dir)
                shutil.rmtree(old, ignore_errors=True)
        else:
            stale = (_manifest(out_dir) or set()) - set(names)
            for n in names:
                os.replace(tmp / n, out_dir / n)
            os.replace(tmp / MANIFEST, out_dir / MANIFEST)
            for n in stale:
                (out_dir / n).unlink(missing_ok=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def check_output_folder(out_dir: str | Path, option: str = "--out") -> Path:
    """``out_dir`` as a :class:`~pathlib.Path`, checked before any work: it must be a folder or
    not exist yet, and the nearest folder that exists on its way must be writable. An
    :class:`OSError` whose message names ``option`` otherwise."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise NotADirectoryError(f"{option}: {out_dir} exists and is not a folder")
    here = out_dir
    while not here.exists():
        if here.parent == here:
            break
        here = here.parent
    if not here.is_dir():
        raise NotADirectoryError(f"{option}: {out_dir}: {here} is not a folder")
    if not os.access(here, os.W_OK | os.X_OK):
        raise PermissionError(f"{option}: {out_dir}: cannot write into {here}")
    return out_dir


def check_output_file(path: str | Path, option: str) -> Path:
    """``path`` as a :class:`~pathlib.Path`, checked before any work: not a folder, in a folder
    that exists and can be written into. An :class:`OSError` whose message names ``option``
    otherwise."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{option}: {path} is a folder, not a file")
    folder = path.parent
    if not folder.exists():
        raise FileNotFoundError(f"{option}: {path}: the folder {folder} does not exist")
    if not folder.is_dir():
        raise NotADirectoryError(f"{option}: {path}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"{option}: {path}: cannot write into {folder}")
    return path
