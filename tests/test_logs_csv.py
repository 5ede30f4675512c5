"""The qukf flight-log CSV: an exact round trip, NaN as "no sample", and every bad input."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from qukf.logs import CSV_GROUPS, LogError, check_log, read_log, rotor_columns, write_csv
from qukf.logs.csvlog import HEADER_PROBE_BYTES, T_COLUMN
from qukf.logs.frames import QUAT_EXACT_TOL

EXAMPLE = REPO / "examples" / "flight-example.csv"
EXAMPLE_MAX_BYTES = 100_000
N = 40


def _arrays(rng: np.random.Generator, n: int = N) -> dict[str, np.ndarray]:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return {
        "t_s": np.cumsum(np.r_[0.0, rng.uniform(0.001, 0.02, n - 1)]),
        "q_wb": q,
        "r_w": rng.normal(size=(n, 3)),
        "omega_b": rng.normal(size=(n, 3)),
        "v_w": rng.normal(size=(n, 3)),
        "rotor_thrust_n": rng.uniform(0.0, 9.0, size=(n, 8)),
        "thrust_torque": rng.normal(size=(n, 4)),
        "accelerometer": rng.normal(size=(n, 3)),
        "gyro": rng.normal(size=(n, 3)),
        "true_wrench": rng.normal(size=(n, 6)),
    }


STREAM_OF = {"q_wb": "attitude", "r_w": "position", "omega_b": "rate", "v_w": "velocity",
             "rotor_thrust_n": "rotor_thrust", "thrust_torque": "thrust_torque",
             "accelerometer": "accelerometer", "gyro": "gyro", "true_wrench": "true_wrench"}


def test_the_csv_round_trips_exactly(tmp_path: Path, rng: np.random.Generator) -> None:
    a = _arrays(rng)
    a["r_w"][3, 1] = np.nan  # no position sample in row 3
    a["accelerometer"][5:8] = np.nan
    a["q_wb"][10] = np.nan
    path = tmp_path / "flight.csv"
    write_csv(path, **a)
    log = read_log(path)
    assert log.format == "csv" and log.truncated_lines == 0
    np.testing.assert_array_equal(log["rate"].t, a["t_s"])
    for key, name in STREAM_OF.items():
        np.testing.assert_array_equal(log[name].values, a[key], err_msg=name)  # NaN == NaN here
        assert np.all(log[name].fresh)
        assert log[name].t is log["rate"].t  # one time column in memory, not one per stream
    assert log.counts["position"].nan == 1 and log.counts["accelerometer"].nan == 3
    assert log.counts["attitude"].nan == 1 and log.counts["rate"].nan == 0
    assert log["rotor_thrust"].columns == rotor_columns(8)
    header = path.read_text().splitlines()[0].split(",")
    assert header[0] == T_COLUMN and header[1:5] == list(CSV_GROUPS["attitude"])


def test_the_optional_columns_may_be_left_out(tmp_path: Path, rng: np.random.Generator) -> None:
    a = _arrays(rng)
    path = tmp_path / "flight.csv"
    write_csv(path, a["t_s"], a["q_wb"], a["r_w"], a["omega_b"], thrust_torque=a["thrust_torque"])
    log = read_log(path)
    assert set(log.streams) == {"attitude", "position", "rate", "thrust_torque"}


def test_significant_digits_round_every_number(tmp_path: Path, rng: np.random.Generator) -> None:
    a = _arrays(rng, 5)
    path = tmp_path / "flight.csv"
    write_csv(path, **a, significant_digits=6)
    log = read_log(path)
    rounded = np.array([float(f"{x:.6g}") for x in a["r_w"].ravel()]).reshape(a["r_w"].shape)
    np.testing.assert_array_equal(log["position"].values, rounded)
    assert not np.array_equal(log["position"].values, a["r_w"])


def test_a_time_origin_other_than_zero_is_subtracted_and_noted(tmp_path: Path, rng: np.random.Generator) -> None:
    a = _arrays(rng, 5)
    a["t_s"] = a["t_s"] + 100.0
    path = tmp_path / "flight.csv"
    write_csv(path, **a)
    log = read_log(path)
    np.testing.assert_array_equal(log["rate"].t, a["t_s"] - 100.0)
    assert any("first row's t_s is 100.0" in n for n in log.notes)


def test_an_empty_cell_is_no_sample_of_that_sensor(tmp_path: Path) -> None:
    path = tmp_path / "flight.csv"
    path.write_text("t_s,q_wb_w,q_wb_x,q_wb_y,q_wb_z,r_w_x_m,r_w_y_m,r_w_z_m,omega_b_x_rad_s,omega_b_y_rad_s,"
                    "omega_b_z_rad_s,T1_n\n"
                    "0,1,0,0,0,1,2,3,0.1,0.2,0.3,5\n"
                    "0.01,1,0,0,0,,2,3,0.1,0.2,0.3,5\n"
                    "0.02,1,0,0,0,1,2,3,nan,0.2,0.3,5\n")
    log = read_log(path)
    np.testing.assert_array_equal(log["position"].valid, [True, False, True])
    np.testing.assert_array_equal(log["rate"].valid, [True, True, False])
    assert log["position"].values[1, 1] == 2.0


def test_the_writer_checks_its_arrays_and_writes_nothing_on_error(tmp_path: Path, rng: np.random.Generator) -> None:
    a = _arrays(rng, 5)
    path = tmp_path / "flight.csv"
    with pytest.raises(LogError, match=r"r_w must have shape \(5, 3\)"):
        write_csv(path, a["t_s"], a["q_wb"], a["r_w"][:, :2], a["omega_b"], thrust_torque=a["thrust_torque"])
    with pytest.raises(LogError, match="give rotor_thrust_n or thrust_torque"):
        write_csv(path, a["t_s"], a["q_wb"], a["r_w"], a["omega_b"])
    with pytest.raises(LogError, match="t_s goes backwards at row 2"):
        write_csv(path, a["t_s"][[0, 2, 1, 3, 4]], a["q_wb"], a["r_w"], a["omega_b"], thrust_torque=a["thrust_torque"])
    assert list(tmp_path.iterdir()) == []


def _csv(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "flight.csv"
    path.write_text(text)
    return path


HEADER = "t_s,q_wb_w,q_wb_x,q_wb_y,q_wb_z,r_w_x_m,r_w_y_m,r_w_z_m,omega_b_x_rad_s,omega_b_y_rad_s,omega_b_z_rad_s,T1_n"
ROW = ",1,0,0,0,1,2,3,0.1,0.2,0.3,5"


def test_a_missing_column_is_named(tmp_path: Path) -> None:
    text = HEADER.replace(",omega_b_y_rad_s", "") + "\n" + "0" + ROW.replace(",0.2", "", 1) + "\n"
    with pytest.raises(LogError, match=r"missing column 'omega_b_y_rad_s'"):
        read_log(_csv(tmp_path, text))
    with pytest.raises(LogError, match=r"missing column 'T1_n' or 'thrust_b_z_n'"):
        read_log(_csv(tmp_path, HEADER.replace(",T1_n", "") + "\n"), format="csv")
    with pytest.raises(LogError, match=r"missing column 'T2_n'"):
        read_log(_csv(tmp_path, HEADER + ",T3_n\n0" + ROW + ",5\n"))
    with pytest.raises(LogError, match=r"missing column 't_s'"):
        read_log(_csv(tmp_path, "time," + HEADER[4:] + "\n"), format="csv")


def test_an_unknown_or_repeated_column_is_named(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"unknown column 'v_w_x_ms'"):
        read_log(_csv(tmp_path, HEADER + ",v_w_x_ms\n0" + ROW + ",1\n"))
    with pytest.raises(LogError, match=r"column 'T1_n' appears twice"):
        read_log(_csv(tmp_path, HEADER + ",T1_n\n0" + ROW + ",1\n"))


BAD_HEADERS = {
    "missing": HEADER.replace(",omega_b_y_rad_s", ""),
    "unknown": HEADER + ",v_w_x_ms",
    "repeated": HEADER + ",T1_n",
    "empty": HEADER + ",",
    "no time": "time," + HEADER[4:],
    "no thrust": HEADER.replace(",T1_n", ""),
}


@pytest.mark.parametrize("case", sorted(BAD_HEADERS))
def test_the_header_check_tells_what_the_reader_tells(tmp_path: Path, case: str) -> None:
    path = _csv(tmp_path, "\ufeff\n" + BAD_HEADERS[case] + "\n0" + ROW + "\n")
    with pytest.raises(LogError) as read:
        read_log(path, format="csv")
    with pytest.raises(LogError) as checked:
        check_log(path, format="csv")
    assert str(checked.value) == str(read.value)


def test_the_header_check_reads_the_header_alone(tmp_path: Path) -> None:
    good = _csv(tmp_path, HEADER + "\n0" + ROW + "\n0.01" + ROW.replace(",2,", ",two,") + "\n")
    assert check_log(good) == "csv"  # the bad cell is the reader's to tell
    with pytest.raises(LogError, match="line 3: column 'r_w_y_m': not a number"):
        read_log(good)
    late = tmp_path / "late.csv"  # a header beyond what the check reads: left to the reader
    late.write_text("\n" * (HEADER_PROBE_BYTES + 1) + BAD_HEADERS["unknown"] + "\n")
    assert check_log(late, format="csv") == "csv"
    with pytest.raises(LogError, match="unknown column 'v_w_x_ms'"):
        read_log(late, format="csv")


def test_a_truncated_last_line_is_skipped_and_counted(tmp_path: Path) -> None:
    text = HEADER + "\n0" + ROW + "\n0.01" + ROW + "\n0.02,1,0,0"
    log = read_log(_csv(tmp_path, text))
    assert log.truncated_lines == 1 and log["position"].n == 2


def test_time_going_backwards_names_the_line(tmp_path: Path) -> None:
    text = HEADER + "\n0" + ROW + "\n0.02" + ROW + "\n0.01" + ROW + "\n"
    with pytest.raises(LogError, match=r"line 4: time goes backwards"):
        read_log(_csv(tmp_path, text))


def test_bad_rows_name_their_line(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"line 2: 11 cells, the header has 12"):
        read_log(_csv(tmp_path, HEADER + "\n0,1,0,0,0,1,2,3,0.1,0.2,0.3\n0.01" + ROW + "\n"))
    with pytest.raises(LogError, match=r"line 3: column 'r_w_y_m': not a number: 'two'"):
        read_log(_csv(tmp_path, HEADER + "\n0" + ROW + "\n0.01" + ROW.replace(",2,", ",two,") + "\n"))
    with pytest.raises(LogError, match=r"line 3: t_s is empty"):
        read_log(_csv(tmp_path, HEADER + "\n0" + ROW + "\n" + ROW + "\n"))


def test_a_quaternion_far_from_unit_is_no_sample(tmp_path: Path) -> None:
    log = read_log(_csv(tmp_path, HEADER + "\n0" + ROW + "\n0.01" + ROW.replace(",1,", ",2,", 1) + "\n"))
    np.testing.assert_array_equal(log["attitude"].valid, [True, False])


def test_the_example_file_reads_and_is_small() -> None:
    assert EXAMPLE.stat().st_size < EXAMPLE_MAX_BYTES
    log = read_log(EXAMPLE)
    assert {"attitude", "position", "rate", "rotor_thrust", "thrust_torque", "true_wrench"} <= set(log.streams)
    assert all(s.nan_count == 0 for s in log.streams.values())
    assert log["rate"].rate_hz() == pytest.approx(100.0, rel=1e-3)  # the simulation's 10 ms step
    assert np.max(log["true_wrench"].values[:, 0]) > 1.9  # the first push (2 N forward) is in it
    assert np.all(log["thrust_torque"].values[:, 0] > 0.0)  # thrust along body +z


def test_rounded_quaternions_are_normalised_and_a_byte_order_mark_is_ignored(tmp_path: Path) -> None:
    rows = EXAMPLE.read_text().splitlines()
    header = rows[0].split(",")
    q_cols = [header.index(c) for c in ("q_wb_w", "q_wb_x", "q_wb_y", "q_wb_z")]
    out = [rows[0]]
    for row in rows[1:]:
        cells = row.split(",")
        for j in q_cols:
            cells[j] = f"{float(cells[j]):.5f}"
        out.append(",".join(cells))
    path = tmp_path / "rounded.csv"
    path.write_text("\ufeff" + "\n".join(out) + "\n", encoding="utf-8")
    _, q = read_log(path)["attitude"].valid_samples()
    assert q.shape[0] > 0
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0.0, atol=QUAT_EXACT_TOL)
    assert read_log(path).format == "csv"


def test_a_fifo_or_a_device_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "log.csv"
    os.mkfifo(fifo)
    with pytest.raises(LogError, match=r"log.csv: cannot read the file: not a regular file"):
        read_log(fifo)
    with pytest.raises(LogError, match=r"not a regular file"):
        read_log("/dev/zero", format="csv")


def _example_with(tmp_path: Path, column: str, line_no: int, cell: str) -> Path:
    rows = EXAMPLE.read_text().splitlines()
    j = rows[0].split(",").index(column)
    cells = rows[line_no - 1].split(",")
    cells[j] = cell
    rows[line_no - 1] = ",".join(cells)
    path = tmp_path / "edited.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("cell, why", [("inf", "inf, infinite"), ("-1e300", "-1e+300, beyond 1e+06 in magnitude")])
def test_an_infinite_or_implausible_cell_is_no_sample_and_is_named(tmp_path: Path, cell: str, why: str) -> None:
    before = read_log(EXAMPLE)["position"].nan_count
    log = read_log(_example_with(tmp_path, "r_w_y_m", 22, cell))
    assert log["position"].nan_count == before + 1
    assert np.all(np.isfinite(log["position"].valid_samples()[1]))
    assert any("1 position sample(s)" in n and f"line 22, column 'r_w_y_m': {why}" in n for n in log.notes), log.notes


def test_a_time_column_in_other_units_is_refused(tmp_path: Path) -> None:
    rows = EXAMPLE.read_text().splitlines()
    t = rows[0].split(",").index(T_COLUMN)
    for i in range(1, len(rows)):
        cells = rows[i].split(",")
        cells[t] = repr(float(cells[t]) * 1e6)
        rows[i] = ",".join(cells)
    path = tmp_path / "micros.csv"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(LogError, match=r"micros.csv: column 't_s': the median step between rows is 10000 s; "
                                       r"t_s must be in seconds"):
        read_log(path)


def test_the_row_writer_writes_what_write_csv_writes(tmp_path: Path, rng: np.random.Generator) -> None:
    from qukf.logs.csvlog import CsvWriter

    n, k = 50, 4
    t = np.cumsum(rng.uniform(0.005, 0.02, n))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    r, w, v = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    thrust = rng.uniform(0.0, 5.0, (n, k))
    v[::7] = np.nan  # a group without a sample in some rows: empty cells
    write_csv(tmp_path / "whole.csv", t, q, r, w, v_w=v, rotor_thrust_n=thrust)
    with CsvWriter(tmp_path / "rows.csv", ("attitude", "position", "velocity", "rate", "rotor_thrust"), k) as out:
        for i in range(n):
            row = {"attitude": q[i], "position": r[i], "rate": w[i], "rotor_thrust": thrust[i]}
            if not np.isnan(v[i, 0]):
                row["velocity"] = v[i]
            out.write(float(t[i]), row)
        assert not (tmp_path / "rows.csv").exists()  # in place only when closed
    assert (tmp_path / "rows.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    # an error inside the block leaves nothing behind; bad rows are one line each
    with pytest.raises(LogError, match="rotor_thrust must have 4 numbers"):
        with CsvWriter(tmp_path / "bad.csv", ("attitude", "position", "rate", "rotor_thrust"), k) as out:
            out.write(0.0, {"rotor_thrust": [1.0]})
    with pytest.raises(LogError, match="not before the previous row"):
        with CsvWriter(tmp_path / "bad.csv", ("attitude", "position", "rate", "rotor_thrust"), k) as out:
            out.write(1.0, {})
            out.write(0.5, {})
    with pytest.raises(LogError, match="an input"):
        CsvWriter(tmp_path / "bad.csv", ("attitude", "position", "rate"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rows.csv", "whole.csv"]
