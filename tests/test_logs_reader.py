"""Telling the formats apart, the entry point's errors, the data structure's guarantees, and the
package's import boundary."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, SHARED_DATA
from qukf.logs import STANDARD_STREAMS, FlightLog, LogError, Stream, detect_format, read_log
from qukf.logs.ulog import ULOG_MAGIC

ACSL_LINE = "[2024-06-13 11:56:33.143795] [0x0000007f887dd010] [LogDataTag] [0x00000af8] [1] Current time [s], \n"


def test_the_format_is_told_from_the_content(tmp_path: Path) -> None:
    ulog = tmp_path / "a.bin"
    ulog.write_bytes(ULOG_MAGIC + b"\x01" + bytes(8))
    acsl = tmp_path / "b.txt"
    acsl.write_text(ACSL_LINE)
    csv = tmp_path / "c.log"
    csv.write_text("t_s,q_wb_w\n")
    assert (detect_format(ulog), detect_format(acsl), detect_format(csv)) == ("ulog", "acsl", "csv")
    assert detect_format(REPO / "examples" / "flight-example.csv") == "csv"


@pytest.mark.parametrize(("name", "fmt"), [("acsl-x8/log_20240613_115633.log", "acsl"),
                                           ("acsl-x8/mocap_log_20240613_115633.log", "acsl"),
                                           ("px4-sitl/sample_px4_events.ulg", "ulog")])
def test_the_real_logs_are_told_apart(name: str, fmt: str) -> None:
    path = SHARED_DATA / name
    if not path.exists():
        pytest.skip(f"flight data not found: {path} (the shared data folder is absent)")
    assert detect_format(path) == fmt


def test_an_unknown_format_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("time,x,y\n0,1,2\n")
    with pytest.raises(LogError, match=r"notes.txt: unknown log format"):
        read_log(path)
    with pytest.raises(LogError, match=r"unknown log format 'parquet' \(choose from: acsl, csv, ulog, bag\)"):
        read_log(path, format="parquet")


def test_an_unreadable_or_empty_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"missing.log: cannot read the file"):
        read_log(tmp_path / "missing.log")
    with pytest.raises(LogError, match=r"cannot read the file"):
        read_log(tmp_path)  # a directory
    empty = tmp_path / "empty.log"
    empty.write_text("")
    with pytest.raises(LogError, match=r"empty.log: empty file"):
        read_log(empty)
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"t_s,q\xff\xfe\n")
    with pytest.raises(LogError, match=r"not a text log"):
        read_log(binary)


def test_mocap_goes_with_acsl_only(tmp_path: Path) -> None:
    csv = tmp_path / "c.csv"
    csv.write_text("t_s,q_wb_w\n")
    with pytest.raises(LogError, match="--mocap merges an ACSL mocap log"):
        read_log(csv, mocap=csv)


def test_a_stream_is_read_only_and_checks_its_shapes() -> None:
    s = Stream("rate", t=[0.0, 0.1], values=[[1, 2, 3], [4, 5, 6]], fresh=[True, False],
               columns=("x", "y", "z"), unit="rad/s", frame="body FLU")
    with pytest.raises(ValueError, match="read-only"):
        s.values[0, 0] = 9.0
    assert s.stale_count == 1 and s.nan_count == 0 and s.valid.tolist() == [True, False]
    with pytest.raises(LogError, match="time goes backwards at sample 1"):
        Stream("rate", t=[0.1, 0.0], values=np.zeros((2, 3)), fresh=[True, True], columns=("x", "y", "z"),
               unit="rad/s", frame="")
    with pytest.raises(LogError, match=r"values must have shape \(2, k\)"):
        Stream("rate", t=[0.0, 0.1], values=np.zeros((3, 3)), fresh=[True, True], columns=("x", "y", "z"),
               unit="rad/s", frame="")
    with pytest.raises(LogError, match="stream 'rate' must have 3 columns, got 2"):
        FlightLog("x", "csv", {"rate": Stream("rate", t=[0.0], values=[[1.0, 2.0]], fresh=[True],
                                              columns=("x", "y"), unit="", frame="")})
    log = FlightLog("x", "csv", {"rate": s})
    with pytest.raises(LogError, match="the log has no 'attitude' stream"):
        log.require("attitude")
    assert set(STANDARD_STREAMS) >= {"attitude", "position", "velocity", "rate", "accelerometer", "gyro",
                                     "true_wrench", "rotor_thrust", "thrust_torque", "motor_command"}


def test_a_log_pickles_read_only_with_its_shared_time(tmp_path: Path) -> None:
    import pickle

    s = Stream("rate", t=[0.0, 0.1], values=[[1, 2, 3], [4, 5, 6]], fresh=[True, False],
               columns=("x", "y", "z"), unit="rad/s", frame="body FLU", source="a topic")
    g = Stream("gyro", t=s.t, values=[[7, 8, 9], [1, 2, 3]], fresh=[True, True],
               columns=("x", "y", "z"), unit="rad/s", frame="body FLU")
    log = FlightLog("x.csv", "csv", {"rate": s, "gyro": g}, parameters={"MPC_THR_HOVER": 0.5}, time_origin="first",
                    time_origin_unix_us=12, truncated_lines=1, dropped_rows=2, metadata={"ver": "1"}, notes=("a note",))
    back = pickle.loads(pickle.dumps(log))
    assert (back.path, back.format, back.time_origin, back.time_origin_unix_us, back.truncated_lines,
            back.dropped_rows, back.notes) == ("x.csv", "csv", "first", 12, 1, 2, ("a note",))
    assert dict(back.parameters) == {"MPC_THR_HOVER": 0.5} and dict(back.metadata) == {"ver": "1"}
    for name in ("rate", "gyro"):
        a, b = log[name], back[name]
        assert (b.name, b.columns, b.unit, b.frame, b.source) == (a.name, a.columns, a.unit, a.frame, a.source)
        for field in ("t", "values", "fresh"):
            np.testing.assert_array_equal(getattr(b, field), getattr(a, field))
            assert not getattr(b, field).flags.writeable
    assert back["rate"].t is back["gyro"].t
    with pytest.raises(TypeError):
        back.streams["attitude"] = s  # type: ignore[index]


def test_the_package_imports_nothing_from_the_filters_models_estimators_or_simulation() -> None:
    code = ("import sys, qukf.logs; "
            "print(','.join(m for m in sys.modules if m.split('.')[:2] in "
            "(['qukf', 'filters'], ['qukf', 'models'], ['qukf', 'estimators'], ['qukf', 'sim'])))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == ""


@pytest.mark.parametrize("ending", ["\n", "\r\n"])
@pytest.mark.parametrize("last_ends", [True, False])
def test_a_text_log_read_a_chunk_at_a_time_is_its_lines(tmp_path: Path, ending: str, last_ends: bool) -> None:
    """Chunks of one line, of a few and of the whole file give the file's lines in order, with
    their numbers, the byte-order mark dropped, the last chunk marked, and whether the file
    ended with a line end."""
    from qukf.logs.text import iter_text_chunks

    lines = ["t_s,x", "", "0.0,1.5", "0.1,  é", "0.2,3.5"] + [f"{0.3 + i},{i}" for i in range(30)]
    path = tmp_path / "log.csv"
    path.write_bytes(("\ufeff" + ending.join(lines) + (ending if last_ends else "")).encode("utf-8"))
    for chunk_bytes in (1, 40, 1 << 20):
        chunks = list(iter_text_chunks(path, chunk_bytes))
        got = [ln for c in chunks for ln in c.lines]
        assert got == lines
        assert [c.first_line for c in chunks] == list(np.cumsum([1] + [len(c.lines) for c in chunks[:-1]]))
        assert [c.last for c in chunks] == [False] * (len(chunks) - 1) + [True]
        assert [c.ends_with_newline for c in chunks] == [False] * (len(chunks) - 1) + [last_ends]
