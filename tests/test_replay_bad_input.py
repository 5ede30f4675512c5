"""Bad input to ``qukf replay``: one line on stderr (``qukf: error: ...``) naming what is wrong,
exit status 2, no traceback, and nothing written into the output folder (an earlier replay's
files there are left as they were). A truncated last line is not an error: it is skipped and
counted."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from conftest import REPO, SHARED_DATA
from qukf.cli import main

EXAMPLE = REPO / "examples" / "flight-example.csv"
ULG = SHARED_DATA / "px4-sitl" / "sample_px4_events.ulg"


def _fails(argv: list[str], out: Path, capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    """Run ``qukf replay ... --out out``; check the one-line error, its status and the folder."""
    out.mkdir(exist_ok=True)
    marker = out / "earlier.txt"
    marker.write_text("an earlier replay's file")
    code = main(["replay", *argv, "--out", str(out), "--no-progress"])
    captured = capsys.readouterr()
    err = captured.err
    assert code == 2, err
    assert err.startswith("qukf: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err + captured.out
    for n in needles:
        assert n in err, (n, err)
    assert sorted(p.name for p in out.iterdir()) == ["earlier.txt"]
    assert marker.read_text() == "an earlier replay's file"
    assert not any(p.name.startswith(".") for p in out.parent.iterdir())  # no folder left aside
    return err


def _csv_lines() -> list[str]:
    return EXAMPLE.read_text().splitlines()


def test_an_unreadable_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fails([str(tmp_path / "absent.log")], tmp_path / "out", capsys, "absent.log", "cannot read")
    (tmp_path / "a_dir").mkdir()
    _fails([str(tmp_path / "a_dir")], tmp_path / "out", capsys, "a_dir", "cannot read")


def test_a_fifo_is_refused_without_blocking(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "flight.csv"
    os.mkfifo(fifo)
    _fails([str(fifo)], tmp_path / "out", capsys, "flight.csv", "not a regular file")


def test_an_out_that_is_a_file_is_refused_before_the_replay(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    import qukf.replay.run

    def no_replay(*args: object, **kwargs: object) -> None:
        raise AssertionError("the replay started")

    monkeypatch.setattr(qukf.replay.run, "replay", no_replay)  # what the command imports when it runs
    (tmp_path / "a_file").write_text("")
    assert main(["replay", str(EXAMPLE), "--out", str(tmp_path / "a_file"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"qukf: error: --out: {tmp_path / 'a_file'} exists and is not a folder"


@pytest.mark.parametrize("window", ["3:200", "0:1e9", "-5:2"])
def test_a_window_beyond_the_log_is_refused(window: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fails([str(EXAMPLE), f"--window={window}"], tmp_path / "out", capsys, f"--window {window.replace('1e9', '1e+09')}",
           "reaches beyond what every stream the replay needs covers, 0.000 .. 3.590 s")


def test_an_unknown_format(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.txt"
    junk.write_text("hello,world\n1,2\n")
    _fails([str(junk)], tmp_path / "out", capsys, "unknown log format")
    _fails([str(EXAMPLE), "--format", "parquet"], tmp_path / "out", capsys, "unknown log format 'parquet'")
    _fails([str(EXAMPLE), "--format", "bag"], tmp_path / "out", capsys, "not a ROS bag")


def test_a_missing_column_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = _csv_lines()
    header = lines[0].split(",")
    j = header.index("r_w_z_m")
    bad = tmp_path / "no_z.csv"
    bad.write_text("\n".join(",".join(c for i, c in enumerate(ln.split(",")) if i != j) for ln in lines) + "\n")
    _fails([str(bad)], tmp_path / "out", capsys, "missing column 'r_w_z_m'")


def test_a_truncated_last_line_is_skipped_and_counted(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = _csv_lines()
    cut = tmp_path / "cut.csv"
    cut.write_text("\n".join(lines) + "\n" + lines[-1][: len(lines[-1]) // 2])  # a write stopped mid-line
    out = tmp_path / "out"
    assert main(["replay", str(cut), "--out", str(out), "--no-progress", "--no-figures"]) == 0
    text = capsys.readouterr().out
    assert "truncated last line(s) skipped: 1" in text
    info = json.loads((out / "replay.json").read_text())
    assert info["dropped_samples"] == 1 and info["samples"] == 3 * (len(lines) - 1)


def test_time_going_backwards_names_the_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = _csv_lines()
    lines[5], lines[6] = lines[6], lines[5]
    bad = tmp_path / "back.csv"
    bad.write_text("\n".join(lines) + "\n")
    _fails([str(bad)], tmp_path / "out", capsys, "line 7: time goes backwards (t_s 0.04 after 0.05)")


def test_a_vehicle_whose_rotor_count_does_not_match_the_log(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    _fails([str(EXAMPLE), "--vehicle", "jmavsim-quad"], tmp_path / "out", capsys, "jmavsim-quad", "4 rotors",
           "8 columns")


def test_a_ulog_with_an_octocopter_and_from_log_without_a_mass(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    if not ULG.exists():
        pytest.skip(f"the PX4 log is not there: {ULG}")
    pytest.importorskip("pyulog", reason="the ulog extra (pyulog) is not installed")
    _fails([str(ULG), "--vehicle", "acsl-x8"], tmp_path / "out", capsys, "8 rotors", "motor_command has 4 columns")
    _fails([str(ULG)], tmp_path / "out", capsys, "names no vehicle", "--vehicle from-log --mass-kg M")
    _fails([str(ULG), "--vehicle", "from-log"], tmp_path / "out", capsys, "needs --mass-kg")
    _fails([str(EXAMPLE), "--vehicle", "from-log", "--mass-kg", "2"], tmp_path / "out", capsys, "PX4 parameters")


def test_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    _fails([str(EXAMPLE), "--window", "3:1"], out, capsys, "--window", "T0 < T1")
    _fails([str(EXAMPLE), "--window", "40:50"], out, capsys, "--window 40:50", "outside the replay")
    _fails([str(EXAMPLE), "--calibrate", "soon"], out, capsys, "--calibrate", "T0:T1")
    _fails([str(EXAMPLE), "--calibrate", "1:1.2"], out, capsys, "usable samples")
    _fails([str(EXAMPLE), "--estimators", "qukf-fancy"], out, capsys, "unknown estimator 'qukf-fancy'")
    _fails([str(EXAMPLE), "--vehicle", "no-such-vehicle"], out, capsys, "no-such-vehicle")
    _fails([str(EXAMPLE), "--no-drag"], out, capsys, "--no-drag")
    _fails([str(EXAMPLE), "--inertia-kg-m2", "1,2"], out, capsys, "--inertia-kg-m2")
    bad = tmp_path / "cal.json"
    bad.write_text("[1, 2]")
    _fails([str(EXAMPLE), "--calibration", str(bad)], out, capsys, "not a calibration file")
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"vehicle": "acsl-x8", "thrust_scale": 0.7, "drag_n_per_m_s": [0, 0, 0],
                                 "force_offset_n": [0, 0, 0], "torque_offset_nm": [0, 0, 0]}))
    _fails([str(EXAMPLE), "--calibration", str(other)], out, capsys, "vehicle 'acsl-x8'", "'transport'")
