"""``qukf study attitude|regimes``: outputs, the summary, the progress bar, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from qukf.cli import main

EXIT_BAD_INPUT = 2


def test_study_attitude_writes_its_json_and_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "att"
    assert main(["study", "attitude", "--runs", "2", "--seed", "4", "--duration", "3", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "all-attitude study: 2 runs of 3 s, seed 4" in captured.out
    assert "euler-ukf" in captured.out and "attitude RMSE" in captured.out
    assert "study attitude" in captured.err and "2/2" in captured.err  # the progress bar
    data = json.loads((out / "attitude.json").read_text())
    assert data["runs"] == 2 and set(data["estimators"]) == {"qukf", "ekf", "euler-ukf"}
    assert (out / "attitude.png").is_file()


def test_study_regimes_writes_its_json_and_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "reg"
    assert main(["study", "regimes", "--runs", "1", "--duration", "0.5", "--out", str(out), "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "QUKF better (interval excludes 0)" in captured.out
    assert captured.err == ""  # --no-progress
    data = json.loads((out / "regimes.json").read_text())
    assert data["runs"] == 1 and "init-att-170" in data["regimes"]
    assert (out / "regimes.png").is_file()


@pytest.mark.parametrize(("study", "key"), [("attitude", ("truth", "vehicle")), ("regimes", ("vehicle",))])
def test_a_study_flies_the_vehicle_it_is_given(study: str, key: tuple[str, ...], tmp_path: Path) -> None:
    out = tmp_path / study
    assert main(["study", study, "--runs", "1", "--duration", "0.5", "--vehicle", "jmavsim-quad", "--out", str(out),
                 "--no-progress"]) == 0
    data = json.loads((out / f"{study}.json").read_text())
    for k in key:
        data = data[k]
    assert data == "jmavsim-quad"


@pytest.mark.parametrize(("args", "message"), [
    (["attitude", "--runs", "0"], "--runs: must be at least 1, got 0"),
    (["regimes", "--runs", "1", "--vehicle", "no-such-vehicle"], "--vehicle: "),
    (["regimes", "--runs", "2", "--seed", "-1"], "--seed: must be >= 0, got -1"),
    (["attitude", "--runs", "1", "--duration", "-3"], "--duration: must be a positive number of seconds"),
    (["attitude", "--runs", "1", "--duration", "0.005"], "duration: must cover at least two sample times"),
])
def test_bad_arguments_are_one_line_errors(args: list[str], message: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", *args, "--out", str(tmp_path / "o"), "--no-progress"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("qukf: error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_study_needs_a_study_and_runs(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study"]) == EXIT_BAD_INPUT
    assert main(["study", "attitude"]) == EXIT_BAD_INPUT
    assert "--runs" in capsys.readouterr().err
