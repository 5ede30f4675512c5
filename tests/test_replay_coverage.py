"""What a log covers: a stream that ends early, a gap, and windows outside the covered span,
each a warning line (or a refusal) and an entry in ``replay.json``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from qukf.cli import main
from qukf.replay.coverage import GAP_INTERVALS, stream_coverage

EXAMPLE = REPO / "examples" / "flight-example.csv"
ROTORS = [f"T{i}_n" for i in range(1, 9)]
POSITION = ["r_w_x_m", "r_w_y_m", "r_w_z_m"]


def _edited(tmp_path: Path, columns: list[str], t_from: float, t_to: float) -> Path:
    """The example log with ``columns`` emptied for rows with ``t_from <= t_s < t_to``."""
    rows = EXAMPLE.read_text().splitlines()
    header = rows[0].split(",")
    js = [header.index(c) for c in columns]
    for i in range(1, len(rows)):
        cells = rows[i].split(",")
        if t_from <= float(cells[0]) < t_to:
            for j in js:
                cells[j] = ""
        rows[i] = ",".join(cells)
    path = tmp_path / "edited.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


def _replay(argv: list[str], out: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, dict]:
    code = main(["replay", *argv, "--vehicle", "transport", "--estimators", "qukf-coupled", "--out", str(out),
                 "--no-figures", "--no-progress"])
    err = capsys.readouterr().err
    info = json.loads((out / "replay.json").read_text()) if code == 0 else {}
    return code, err, info


def test_gaps_are_stretches_longer_than_ten_median_intervals() -> None:
    t = np.r_[np.arange(0.0, 1.0, 0.01), np.arange(1.5, 2.0, 0.01)]
    c = stream_coverage("position", t)
    assert c.median_interval_s == pytest.approx(0.01)
    assert len(c.gaps) == 1 and c.gaps[0][0] == pytest.approx(0.99) and c.gaps[0][1] == pytest.approx(1.5)
    short = np.r_[np.arange(0.0, 1.0, 0.01), 0.99 + GAP_INTERVALS * 0.01 - 1e-3]  # just below a gap
    assert stream_coverage("position", short).gaps == ()


def test_an_input_that_ends_early_is_warned_about_and_bounds_the_windows(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    log = _edited(tmp_path, ROTORS, 2.0, 99.0)
    code, err, info = _replay([str(log)], tmp_path / "out", capsys)
    assert code == 0, err
    assert "qukf: warning: edited.csv: the rotor_thrust stream ends at 1.990 s, 1.500 s before the others " \
           "(3.490 s): after it the replay holds its last value" in err, err
    assert info["coverage"]["rotor_thrust"]["t1"] == pytest.approx(1.99)
    assert info["coverage"]["position"] == {"t0": 0.0, "t1": pytest.approx(3.49), "gaps": [], "gaps_total": 0}
    assert len(info["warnings"]) == 1
    code, err, _ = _replay([str(log), "--window", "1:3"], tmp_path / "out2", capsys)
    assert code == 2 and "--window 1:3: reaches beyond what every stream the replay needs covers, " \
        "0.000 .. 2.090 s" in err, err  # the input's last sample and ten of its intervals
    code, err, _ = _replay([str(log), "--calibrate", "0.2:3.4"], tmp_path / "out3", capsys)
    assert code == 2 and "--calibrate 0.2:3.4: reaches beyond" in err, err


def test_a_gap_in_a_sensor_is_warned_about(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, err, info = _replay([str(_edited(tmp_path, POSITION, 1.0, 2.0))], tmp_path / "out", capsys)
    assert code == 0, err
    assert "the position stream has a gap of 1.010 s (0.990 .. 2.000 s; its median interval is 0.01 s)" in err, err
    [[a, b]] = info["coverage"]["position"]["gaps"]
    assert (a, b) == (pytest.approx(0.99), pytest.approx(2.0))


def test_a_log_that_covers_everything_gives_no_warning(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, err, info = _replay([str(EXAMPLE)], tmp_path / "out", capsys)
    assert code == 0 and "warning" not in err, err
    assert info["warnings"] == [] and set(info["coverage"]) == {"attitude", "position", "rate", "rotor_thrust"}


def test_many_gaps_are_told_in_a_few_lines_and_listed_whole_in_the_json() -> None:
    from qukf.logs import FlightLog
    from qukf.logs.core import make_stream
    from qukf.replay.coverage import GAP_LINES_MAX, log_coverage

    t = np.arange(0.0, 30.0, 0.01)
    lengths = [0.2, 0.3, 0.25, 0.9, 0.4, 0.35, 0.5, 0.45]  # s, one gap starting at each whole 3 s
    keep = np.ones(t.size, dtype=bool)
    for k, g in enumerate(lengths):
        keep &= ~((t > 3.0 * (k + 1)) & (t < 3.0 * (k + 1) + g))
    pos = make_stream("position", t[keep], np.zeros((int(keep.sum()), 3)), np.ones(int(keep.sum()), dtype=bool), "x")
    log = FlightLog(path="gappy.csv", format="csv", streams={"position": pos})
    cov = log_coverage(log, ["position"], "thrust_torque", t)
    told = [w for w in cov.warnings if "position" in w]
    assert len(told) == GAP_LINES_MAX + 1, told
    assert told[0].startswith("the position stream has a gap of 0.200 s (3.000 .. 3.200 s")
    # from the last sample before a gap to the first after it; the fourth, 0.9 s, is the longest of the rest
    assert told[-1] == (f"the position stream has {len(lengths) - GAP_LINES_MAX} more gaps, the longest of all "
                        "0.900 s (12.000 .. 12.900 s); replay.json lists each under coverage"), told[-1]
    listed = cov.to_json()["position"]
    assert len(listed["gaps"]) == listed["gaps_total"] == len(lengths)


def test_a_bursty_stream_lists_its_first_gaps_and_counts_them_all() -> None:
    from qukf.replay.coverage import GAPS_LISTED_MAX

    # samples in pairs 1 ms apart, the pairs 20 ms apart: the median interval is 1 ms (one more
    # short interval than long ones), so every 19 ms stretch is a gap; one of 30 ms late on
    pairs = np.arange(0.0, 50.0, 0.02)
    pairs[-10:] += 0.01
    t = np.sort(np.r_[pairs, pairs + 0.001, pairs[-1] + 0.002])
    c = stream_coverage("position", t)
    assert c.median_interval_s == pytest.approx(0.001)
    assert c.gaps_total == pairs.size - 1 > GAPS_LISTED_MAX
    assert len(c.gaps) == GAPS_LISTED_MAX and c.gaps[0] == (pytest.approx(0.001), pytest.approx(0.02))
    a, b = c.longest  # type: ignore[misc]
    assert (a, b) == (pytest.approx(pairs[-11] + 0.001), pytest.approx(pairs[-10]))
    assert c.to_json()["gaps_total"] == c.gaps_total
