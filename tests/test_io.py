"""The one atomic writer (qukf._io): a file appears whole under its name or not at all, and a
failed write leaves neither a temporary file nor a changed destination."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from qukf._io import atomic_directory, write_atomic, write_atomic_with, write_json_atomic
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
    assert _left(out) == ["a.txt"]
    with pytest.raises(RuntimeError), atomic_directory(tmp_path / "failed") as (tmp, names):
        (tmp / "b.txt").write_text("b")
        names.append("b.txt")
        raise RuntimeError
    assert _left(tmp_path) == ["run"]
