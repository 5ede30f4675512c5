"""The one atomic writer (qukf._io): a file appears whole under its name or not at all, and a
failed write leaves neither a temporary file nor a changed destination."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qukf._io import (
    MANIFEST,
    atomic_directory,
    check_output_folder,
    write_atomic,
    write_atomic_with,
    write_json_atomic,
)
from qukf.configio import jsonable


def _left(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_text_and_bytes_are_written_whole(tmp_path: Path) -> None:
    assert write_atomic(tmp_path / "a.txt", "µ line\n") == tmp_path / "a.txt"
    assert (tmp_path / "a.txt").read_text(encoding="utf-8") == "µ line\n"
    write_atomic(tmp_path / "b.bin", b"\x00\x01")
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    assert _left(tmp_path) == ["a.txt", "b.bin"]
    with pytest.raises(OSError):
        write_atomic(tmp_path / "missing" / "c.txt", "c")  # the folder is the caller's


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "out.png"
    path.write_bytes(b"old")

    def half(tmp: Path) -> None:
        assert tmp.parent == tmp_path and tmp.name.startswith(".out.png.") and tmp.suffix == ".png"
        tmp.write_bytes(b"ha")
        raise KeyboardInterrupt  # a kill half-way

    with pytest.raises(KeyboardInterrupt):
        write_atomic_with(path, half)
    assert path.read_bytes() == b"old"
    assert _left(tmp_path) == ["out.png"]


def test_writers_that_add_a_suffix_keep_the_destination(tmp_path: Path) -> None:
    write_atomic_with(tmp_path / "t.npz", lambda tmp: np.savez(tmp, x=np.arange(3.0)))
    with np.load(tmp_path / "t.npz") as z:
        np.testing.assert_array_equal(z["x"], np.arange(3.0))
    assert _left(tmp_path) == ["t.npz"]


def test_json_holds_numpy_values_and_no_non_finite_number(tmp_path: Path) -> None:
    data = {"a": np.float64(1.5), "b": np.arange(2), "c": [math.nan, math.inf, np.float32(2.0)], 3: (True,)}
    write_json_atomic(tmp_path / "m.json", data, indent=None)
    text = (tmp_path / "m.json").read_text()
    assert text == '{"a": 1.5, "b": [0, 1], "c": [null, null, 2.0], "3": [true]}\n'
    assert json.loads(text) == jsonable(data)


def test_a_directory_appears_whole_or_not_at_all(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with atomic_directory(out) as (tmp, names):
        (tmp / "a.txt").write_text("a")
        names.append("a.txt")
        assert not out.exists()
    assert _left(out) == [MANIFEST, "a.txt"]
    with pytest.raises(RuntimeError), atomic_directory(tmp_path / "failed") as (tmp, names):
        (tmp / "b.txt").write_text("b")
        names.append("b.txt")
        raise RuntimeError
    assert _left(tmp_path) == ["run"]


def _write_set(out: Path, files: dict[str, str]) -> None:
    with atomic_directory(out) as (tmp, names):
        for name, text in files.items():
            (tmp / name).write_text(text)
            names.append(name)


def test_a_set_replaces_the_last_one_as_a_whole(tmp_path: Path) -> None:
    out = tmp_path / "run"
    _write_set(out, {"a.txt": "1", "b.txt": "1"})
    inode = out.stat().st_ino
    _write_set(out, {"a.txt": "2", "c.txt": "2"})
    assert _left(out) == [MANIFEST, "a.txt", "c.txt"]  # b.txt, of the last set only, is gone
    assert (out / "a.txt").read_text() == "2" and (out / MANIFEST).read_text() == "a.txt\nc.txt\n"
    assert out.stat().st_ino != inode  # the folder was swapped whole
    assert _left(tmp_path) == ["run"]


def test_other_files_in_the_folder_are_left_alone(tmp_path: Path) -> None:
    out = tmp_path / "results"
    _write_set(out, {"a.txt": "1", "b.txt": "1"})
    (out / "mine.txt").write_text("the user's")
    (out / "sub").mkdir()
    _write_set(out, {"a.txt": "2"})
    assert _left(out) == [MANIFEST, "a.txt", "mine.txt", "sub"]
    assert (out / "a.txt").read_text() == "2" and (out / "mine.txt").read_text() == "the user's"


def test_what_a_killed_writer_left_aside_is_removed(tmp_path: Path) -> None:
    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                           check=True)
    dead_pid = int(child.stdout)  # a process that has ended
    left = tmp_path / f".run.{dead_pid}.abc123.tmp"
    left.mkdir()
    (left / "a.txt").write_text("half")
    alive = tmp_path / f".run.{os.getpid()}.def456.tmp"  # this process's: not touched
    alive.mkdir()
    _write_set(tmp_path / "run", {"a.txt": "1"})
    assert _left(tmp_path) == [alive.name, "run"]


def test_the_output_folder_is_checked_before_the_work(tmp_path: Path) -> None:
    assert check_output_folder(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    (tmp_path / "a_file").write_text("")
    with pytest.raises(NotADirectoryError, match=r"--out: .*a_file exists and is not a folder"):
        check_output_folder(tmp_path / "a_file")
    with pytest.raises(NotADirectoryError, match=r"--out: .*a_file/run: .*a_file is not a folder"):
        check_output_folder(tmp_path / "a_file" / "run")
