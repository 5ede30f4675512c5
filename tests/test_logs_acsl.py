"""ACSL flight-stack logs: small logs written here (frames, staleness, placeholders, every bad
input) and the two real flights of ``../shared/data/acsl-x8/`` (rates, staleness against the
log's own odometry time, the mocap merge, the X8 motor geometry against U1..U4)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from conftest import SHARED_DATA
from qukf.logs import LogError, acsl_x8_geometry, acsl_x8_mixer_frd, body_wrench_from_thrust_torque, read_log
from qukf.logs.acsl import (
    CTRL_INITIAL,
    CTRL_POS,
    CTRL_QUAT,
    CTRL_RATE,
    CTRL_TIME,
    CTRL_U,
    CTRL_VEL,
    MOCAP_POS,
    MOCAP_QUAT,
    MOCAP_STAMP,
    MOCAP_TIME,
    read_acsl_table,
)
from qukf.logs.geometry import ACSL_X8_MASS_KG, RotorGeometry
from qukf.quaternion import conjugate, from_rotvec, multiply, to_matrix, to_rotvec

ACSL = SHARED_DATA / "acsl-x8"
FLIGHTS = ("20240613_115633", "20240729_163817")
EXACT = 1e-12
INITIAL_US = 1_718_294_193_138_008
G = 9.81
THRUST_COLS = tuple(f"Thrust motors X8COPTER T{i} [N]" for i in range(1, 9))
QUAD_COLS = tuple(f"Thrust motors QUADCOPTER T{i} [N]" for i in range(1, 5))
CTRL_COLUMNS = (CTRL_INITIAL, CTRL_TIME, "Odometry time [s]", *CTRL_POS, *CTRL_QUAT, *CTRL_VEL, *CTRL_RATE,
                *CTRL_U, *QUAD_COLS, *THRUST_COLS)
MOCAP_COLUMNS = (MOCAP_STAMP, MOCAP_TIME, *MOCAP_POS, *MOCAP_QUAT)


# --- writing small ACSL logs ---
def _line(n: int, tag: str, cells: list[str]) -> str:
    return f"[2024-06-13 11:56:33.{n:06d}] [0x0000007f887dd010] [{tag}] [0x00000af8] [{n}] " + ", ".join(cells) + ", "


def _ctrl_row(t: float, pos: tuple[float, ...] = (1.0, 2.0, -3.0), q: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0),
              vel: tuple[float, ...] = (0.1, 0.2, 0.3), rate: tuple[float, ...] = (0.01, 0.02, 0.03),
              u: tuple[float, ...] = (20.0, 0.1, 0.2, 0.3), thrust: tuple[float, ...] | None = None) -> list[str]:
    thrust = thrust if thrust is not None else tuple(2.5 for _ in range(8))
    values = (INITIAL_US, t, t, *pos, *q, *vel, *rate, *u, 0, 0, 0, 0, *thrust)
    return [repr(v) if isinstance(v, float) else str(v) for v in values]


def _write(path: Path, columns: tuple[str, ...], rows: list[list[str]], tag: str = "LogDataTag",
           tail: str = "\n") -> Path:
    lines = [_line(1, tag, list(columns))] + [_line(i + 2, tag, r) for i, r in enumerate(rows)]
    path.write_text("\n".join(lines) + tail)
    return path


def _ctrl(tmp_path: Path, rows: list[list[str]], **kw: str) -> Path:
    return _write(tmp_path / "log_test.log", CTRL_COLUMNS, rows, **kw)


def _mocap_row(stamp_us: int, pos: tuple[float, ...] = (0.5, -0.5, -1.0),
               q: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)) -> list[str]:
    return [str(stamp_us), repr((stamp_us - INITIAL_US) / 1e6), *map(repr, pos), *map(repr, q)]


def _yaw_ned(deg: float) -> tuple[float, ...]:
    h = math.radians(deg) / 2
    return (math.cos(h), 0.0, 0.0, math.sin(h))


# --- small logs ---
def test_a_controller_log_comes_out_in_our_frames(tmp_path: Path) -> None:
    rows = [_ctrl_row(0.05 + 0.01 * i, q=_yaw_ned(30.0)) for i in range(3)]
    rows[1] = _ctrl_row(0.06, pos=(1.5, 2.0, -3.0), q=_yaw_ned(30.0))
    log = read_log(_ctrl(tmp_path, rows))
    assert log.format == "acsl"
    np.testing.assert_allclose(log["attitude"].values[0], from_rotvec([0.0, 0.0, math.radians(-30.0)]), atol=EXACT)
    np.testing.assert_array_equal(log["position"].values[0], [1.0, -2.0, 3.0])
    np.testing.assert_array_equal(log["velocity"].values[0], [0.1, -0.2, -0.3])
    np.testing.assert_array_equal(log["rate"].values[0], [0.01, -0.02, -0.03])
    np.testing.assert_array_equal(log["thrust_torque"].values[0], [20.0, 0.1, -0.2, -0.3])
    assert log["rotor_thrust"].width == 8 and log.metadata["vehicle"] == "X8COPTER"
    np.testing.assert_allclose(log["rate"].t, [0.0, 0.01, 0.02], atol=EXACT)
    assert log.time_origin_unix_us == INITIAL_US + 50_000


def test_repeated_odometry_is_stale_per_stream_and_the_controller_output_is_always_fresh(tmp_path: Path) -> None:
    rows = [_ctrl_row(0.05, pos=(1.0, 2.0, -3.0)),
            _ctrl_row(0.06, pos=(1.0, 2.0, -3.0)),  # everything repeats
            _ctrl_row(0.07, pos=(1.1, 2.0, -3.0)),  # a new position; attitude, velocity, rate repeat
            _ctrl_row(0.08, pos=(1.2, 2.0, -3.0), rate=(0.5, 0.5, 0.5))]
    log = read_log(_ctrl(tmp_path, rows))
    np.testing.assert_array_equal(log["position"].fresh, [True, False, True, True])
    np.testing.assert_array_equal(log["attitude"].fresh, [True, False, False, False])
    np.testing.assert_array_equal(log["rate"].fresh, [True, False, False, True])
    np.testing.assert_array_equal(log["thrust_torque"].fresh, [True] * 4)
    assert log.counts["position"].stale == 1 and log.counts["attitude"].stale == 3
    t, v = log["position"].valid_samples()
    np.testing.assert_allclose(t, [0.0, 0.02, 0.03], atol=EXACT)
    np.testing.assert_array_equal(v[:, 0], [1.0, 1.1, 1.2])


def test_the_placeholder_odometry_before_the_first_one_is_nan(tmp_path: Path) -> None:
    rows = [_ctrl_row(0.05, pos=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0)), _ctrl_row(0.06)]
    log = read_log(_ctrl(tmp_path, rows))
    for name in ("attitude", "position", "velocity", "rate"):
        assert log.counts[name].nan == 1, name
        assert np.all(np.isnan(log[name].values[0])) and not np.any(np.isnan(log[name].values[1]))
    assert log.counts["thrust_torque"].nan == 0
    assert any("placeholder" in n for n in log.notes)


def test_a_nan_field_is_kept_as_nan_and_counted(tmp_path: Path) -> None:
    rows = [_ctrl_row(0.05), _ctrl_row(0.06, pos=(1.1, 2.0, -3.0)), _ctrl_row(0.07, pos=(1.2, 2.0, -3.0))]
    rows[1][CTRL_COLUMNS.index(CTRL_POS[1])] = "nan"
    rows[2][CTRL_COLUMNS.index(CTRL_U[2])] = "-nan"  # as C++ prints it
    log = read_log(_ctrl(tmp_path, rows))
    assert log.counts["position"].nan == 1 and np.isnan(log["position"].values[1, 1])
    assert log["position"].values[1, 0] == 1.1
    assert log.counts["thrust_torque"].nan == 1 and np.isnan(log["thrust_torque"].values[2, 2])
    assert log.counts["attitude"].nan == 0
    np.testing.assert_array_equal(log["position"].valid, [True, False, True])


def test_a_truncated_last_line_is_skipped_and_counted(tmp_path: Path) -> None:
    path = _ctrl(tmp_path, [_ctrl_row(0.05), _ctrl_row(0.06, pos=(1.1, 2.0, -3.0))])
    text = path.read_text()
    path.write_text(text + _line(99, "LogDataTag", _ctrl_row(0.07))[:150])  # cut mid-line, no newline
    log = read_log(path)
    assert log.truncated_lines == 1
    assert log["position"].n == 2


def test_a_complete_last_line_without_a_newline_is_kept(tmp_path: Path) -> None:
    log = read_log(_ctrl(tmp_path, [_ctrl_row(0.05), _ctrl_row(0.06, pos=(1.1, 2.0, -3.0))], tail=""))
    assert log.truncated_lines == 0 and log["position"].n == 2


def test_time_going_backwards_names_the_line(tmp_path: Path) -> None:
    rows = [_ctrl_row(0.05), _ctrl_row(0.07), _ctrl_row(0.06)]
    with pytest.raises(LogError, match=r"line 4: time goes backwards"):
        read_log(_ctrl(tmp_path, rows))


def test_a_missing_column_is_named(tmp_path: Path) -> None:
    i = CTRL_COLUMNS.index(CTRL_QUAT[2])
    cols = CTRL_COLUMNS[:i] + CTRL_COLUMNS[i + 1:]
    rows = [_ctrl_row(0.05)[:i] + _ctrl_row(0.05)[i + 1:]]
    with pytest.raises(LogError, match=r"missing column 'Quaternion q2 \[-\]'"):
        read_log(_write(tmp_path / "log.log", cols, rows))


def test_a_short_line_in_the_middle_is_an_error_naming_it(tmp_path: Path) -> None:
    rows = [_ctrl_row(0.05), _ctrl_row(0.06)[:10], _ctrl_row(0.07)]
    with pytest.raises(LogError, match=r"line 3: 11 fields, the header has 3[0-9]"):
        read_log(_ctrl(tmp_path, rows))


def test_a_cell_that_is_not_a_number_names_line_and_column(tmp_path: Path) -> None:
    rows = [_ctrl_row(0.05), _ctrl_row(0.06)]
    rows[1][CTRL_COLUMNS.index(CTRL_VEL[0])] = "fast"
    with pytest.raises(LogError, match=r"line 3: column 'Velocity x \[m/s\]': not a number: 'fast'"):
        read_log(_ctrl(tmp_path, rows))


def test_lines_of_another_tag_are_dropped_and_counted(tmp_path: Path) -> None:
    path = _ctrl(tmp_path, [_ctrl_row(0.05)])
    path.write_text(path.read_text() + _line(7, "OtherTag", ["1", "2"]) + "\n"
                    + _line(8, "LogDataTag", _ctrl_row(0.06, pos=(1.1, 2.0, -3.0))) + "\n")
    log = read_log(path)
    assert log.dropped_rows == 1 and log["position"].n == 2


def _mixed_log(tmp_path: Path) -> Path:
    """A controller log with everything a reader meets: blank lines, a short line and a line of
    another tag in the middle, a cell that is not a number in a column nobody reads, and a
    last line cut mid-write."""
    rows = [_ctrl_row(0.05 + 0.01 * i, pos=(1.0 + 0.1 * i, 2.0, -3.0)) for i in range(40)]
    rows[7][CTRL_COLUMNS.index("Odometry time [s]")] = "wrapped"
    rows[9][CTRL_COLUMNS.index(CTRL_POS[2])] = ""
    path = _ctrl(tmp_path, rows)
    lines = path.read_text().split("\n")
    lines[12:12] = ["", _line(99, "OtherTag", ["1", "2"]), "   "]
    lines[30:30] = [_line(98, "OtherTag", _ctrl_row(9.0))]
    path.write_text("\n".join(lines).rstrip("\n") + "\n" + _line(97, "LogDataTag", _ctrl_row(1.0))[:120])
    return path


def test_a_log_read_a_chunk_at_a_time_is_the_same_table(tmp_path: Path) -> None:
    """Chunks of one line, of a few lines and the whole file give the same numbers, line
    numbers, counts and remembered bad cells."""
    path = _mixed_log(tmp_path)
    whole = read_acsl_table(path)
    assert whole.n_rows == 40 and whole.truncated_lines == 1 and whole.dropped_rows == 2
    for chunk_bytes in (1, 700, 5000):
        part = read_acsl_table(path, chunk_bytes=chunk_bytes)
        np.testing.assert_array_equal(part.values, whole.values)
        np.testing.assert_array_equal(part.line_nos, whole.line_nos)
        assert (part.columns, part.bad, part.truncated_lines, part.dropped_rows, part.tag) == (
            whole.columns, whole.bad, whole.truncated_lines, whole.dropped_rows, whole.tag)


def test_a_bad_cell_in_a_column_nobody_reads_is_no_error_until_it_is_read(tmp_path: Path) -> None:
    path = _mixed_log(tmp_path)
    log = read_log(path)
    assert log["position"].n == 40 and np.isnan(log["position"].values[9, 2])
    with pytest.raises(LogError, match=r"line 9: column 'Odometry time \[s\]': not a number: 'wrapped'"):
        read_acsl_table(path).column("Odometry time [s]")


# Beyond the numbers it keeps, a reader holds one chunk of text at a time: the chunk's bytes,
# then its text and its lines, and the lines of the chunk before, which its caller still holds
# (3.96 times a chunk, measured on CPython 3.11). On a log of eight chunks, this bound fails a
# reader that holds all the file's lines at once (12.0 times, the whole file as one chunk).
ACSL_PEAK_PER_CHUNK_BYTE = 6.0


def test_reading_a_long_log_holds_its_numbers_and_one_chunk(tmp_path: Path) -> None:
    import tracemalloc

    rows = [_ctrl_row(0.01 * i, pos=(1.0 + 1e-3 * i, 2.0, -3.0)) for i in range(12_000)]
    path = _ctrl(tmp_path, rows)
    chunk_bytes = path.stat().st_size // 8
    tracemalloc.start()
    try:
        table = read_acsl_table(path, chunk_bytes=chunk_bytes)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert table.n_rows == 12_000
    beyond = peak - table.values.base.nbytes  # the numbers' whole buffer, sized by the line ends
    assert beyond <= ACSL_PEAK_PER_CHUNK_BYTE * chunk_bytes, f"{beyond / chunk_bytes:.2f} x a chunk"


def test_only_the_thrust_columns_that_are_not_all_zero_are_read(tmp_path: Path) -> None:
    thrust = tuple(float(i) for i in range(1, 9))
    log = read_log(_ctrl(tmp_path, [_ctrl_row(0.05, thrust=thrust)]))
    np.testing.assert_array_equal(log["rotor_thrust"].values[0], thrust)
    assert log["rotor_thrust"].columns == tuple(f"T{i}" for i in range(1, 9))
    none = read_log(_ctrl(tmp_path, [_ctrl_row(0.05, thrust=(0.0,) * 8)]))
    assert "rotor_thrust" not in none


def _mocap(tmp_path: Path, rows: list[list[str]]) -> Path:
    return _write(tmp_path / "mocap_log_test.log", MOCAP_COLUMNS, rows, tag="MocapTag")


def test_the_mocap_merge_places_the_mocap_on_the_controllers_time_line(tmp_path: Path) -> None:
    ctrl = _ctrl(tmp_path, [_ctrl_row(0.05 + 0.01 * i, pos=(0.01 * i, 0.0, 0.0)) for i in range(5)])
    stamps = [INITIAL_US + 52_000 + 3_000 * i for i in range(6)]
    rows = [_mocap_row(s, pos=(0.5, -0.5, -1.0 - 0.001 * (i // 2)), q=_yaw_ned(30.0)) for i, s in enumerate(stamps)]
    rows[5] = _mocap_row(stamps[5], pos=(0.0, 0.0, 0.0), q=(0.0, 0.0, 0.0, 0.0))  # tracking lost
    log = read_log(ctrl, mocap=_mocap(tmp_path, rows))
    att, pos = log["attitude"], log["position"]
    np.testing.assert_allclose(pos.t, (np.array(stamps) - INITIAL_US - 50_000) / 1e6, atol=EXACT)
    np.testing.assert_array_equal(pos.fresh, [True, False, True, False, True, True])
    np.testing.assert_allclose(pos.values[0], [0.5, 0.5, 1.0], atol=EXACT)
    np.testing.assert_allclose(att.values[0], from_rotvec([0.0, 0.0, math.radians(-30.0)]), atol=EXACT)
    assert pos.nan_count == 1 and att.nan_count == 1 and np.all(np.isnan(pos.values[5]))
    assert "attitude_odometry" in log and "position_odometry" in log
    assert "rate" in log and "velocity" in log  # from the controller
    assert log.time_origin_unix_us == INITIAL_US + 50_000


def test_a_mocap_log_that_does_not_overlap_is_refused(tmp_path: Path) -> None:
    ctrl = _ctrl(tmp_path, [_ctrl_row(0.05), _ctrl_row(0.06)])
    later = _mocap(tmp_path, [_mocap_row(INITIAL_US + 3_600_000_000 + 1_000 * i) for i in range(3)])
    with pytest.raises(LogError, match="does not overlap the controller log"):
        read_log(ctrl, mocap=later)


def test_the_mocap_argument_must_be_a_mocap_log_and_the_path_a_controller_log(tmp_path: Path) -> None:
    ctrl = _ctrl(tmp_path, [_ctrl_row(0.05)])
    mocap = _mocap(tmp_path, [_mocap_row(INITIAL_US + 52_000)])
    with pytest.raises(LogError, match="not an ACSL mocap log"):
        read_log(ctrl, mocap=ctrl)
    with pytest.raises(LogError, match="is a mocap log"):
        read_log(mocap, mocap=mocap)
    alone = read_log(mocap)
    assert set(alone.streams) == {"attitude", "position"}


# --- the X8 geometry (no data needed) ---
def test_the_x8_geometry_gives_each_motor_the_torques_of_the_lead_engineers_derivation() -> None:
    lx, ly, c = 0.0881269, 0.1083450, 0.01
    g = acsl_x8_geometry()
    # motor 1 at FRD (+lx, +ly), yaw +c: roll -ly, pitch +lx, yaw +c in FRD -> FLU: (-ly, -lx, -c)
    np.testing.assert_allclose(g.wrench(np.eye(8)[0]), [0.0, 0.0, 1.0, -ly, -lx, -c], atol=EXACT)
    # motor 3 at FRD (-lx, -ly), yaw +c: roll +ly, pitch -lx, yaw +c -> FLU (+ly, +lx, -c)
    np.testing.assert_allclose(g.wrench(np.eye(8)[2]), [0.0, 0.0, 1.0, ly, lx, -c], atol=EXACT)
    for a, b in ((1, 6), (2, 5), (3, 8), (4, 7)):  # coaxial pairs: one place, opposite spins
        np.testing.assert_array_equal(g.position_m[a - 1], g.position_m[b - 1])
        assert g.spin[a - 1] == -g.spin[b - 1]
    # the FRD mixer and the FLU geometry say the same thing
    thrust = np.linspace(1.0, 8.0, 8)
    u = acsl_x8_mixer_frd() @ thrust
    np.testing.assert_allclose(g.wrench(thrust), [0.0, 0.0, u[0], u[1], -u[2], -u[3]], atol=EXACT)


# --- the real flights ---
def _need(*names: str) -> list[Path]:
    paths = [ACSL / n for n in names]
    for p in paths:
        if not p.exists():
            pytest.skip(f"flight data not found: {p} (the shared data folder is absent)")
    return paths


@pytest.fixture(scope="module", params=FLIGHTS)
def flight(request: pytest.FixtureRequest) -> tuple[str, object]:
    ctrl, mocap = _need(f"log_{request.param}.log", f"mocap_log_{request.param}.log")
    return request.param, read_log(ctrl, mocap=mocap)


def test_the_controller_log_runs_at_100_hz_and_its_odometry_repeats(flight: tuple[str, object]) -> None:
    _, log = flight
    rows = log["thrust_torque"]  # type: ignore[index]
    assert rows.rate_hz() == pytest.approx(100.0, rel=0.01)  # README: the controller log runs at 100 Hz
    for name in ("rate", "velocity", "attitude_odometry", "position_odometry"):
        s = log[name]  # type: ignore[index]
        assert 0 < s.stale_count < s.n // 2, name
        assert s.rate_hz() < 0.9 * rows.rate_hz(), name  # the odometry updates more slowly
        stale = np.nonzero(~s.fresh)[0]
        np.testing.assert_array_equal(s.values[stale], s.values[stale - 1])  # a stale row repeats its predecessor


def test_staleness_agrees_with_the_logs_own_odometry_time() -> None:
    # The 2024-07-29 log stamps its odometry ('Odometry time [s]'): an independent reference.
    (path,) = _need("log_20240729_163817.log")
    table = read_acsl_table(path)
    odom_t = table.column("Odometry time [s]")
    new_odometry = np.r_[True, np.diff(odom_t) > 0]
    log = read_log(path)
    agree = np.mean(log["position"].fresh == new_odometry)
    assert agree > 0.999


def test_the_motor_thrusts_reproduce_u1_to_u4_through_the_x8_geometry_to_the_printed_digits() -> None:
    # The logs print six significant digits: each number is off by at most half a unit of its
    # sixth digit. The residual of U = M T is bounded by the rounding of T through |M| plus U's own.
    def half_ulp6(x: np.ndarray) -> np.ndarray:
        ax = np.abs(x)
        exp = np.floor(np.log10(np.where(ax > 0, ax, 1.0)))
        return np.where(ax > 0, 0.5 * 10.0 ** (exp - 5), 0.0)

    m = acsl_x8_mixer_frd()
    flipped_yaw = m * [[1], [1], [1], [-1]]
    swapped_roll_pitch = m[[0, 2, 1, 3]]
    for flight in FLIGHTS:
        (path,) = _need(f"log_{flight}.log")
        table = read_acsl_table(path)
        thrust = table.columns_of(tuple(f"Thrust motors X8COPTER T{i} [N]" for i in range(1, 9)))
        u = table.columns_of(CTRL_U)
        bound = half_ulp6(thrust) @ np.abs(m).T + half_ulp6(u)
        slack = 1.0 + 1e-6  # the float64 arithmetic of the check itself
        assert np.all(np.abs(thrust @ m.T - u) <= bound * slack), flight
        flying = u[:, 0] > 0
        for wrong in (flipped_yaw, swapped_roll_pitch):
            off = np.abs(thrust[flying] @ wrong.T - u[flying]) > bound[flying] * slack
            assert np.mean(np.any(off, axis=1)) > 0.5  # a wrong geometry misses on most rows
        # and the same in our frames, through the FLU geometry and the reader's thrust_torque
        log = read_log(path)
        w = acsl_x8_geometry().wrench(log["rotor_thrust"].values)
        tt = log["thrust_torque"].values
        np.testing.assert_allclose(w, body_wrench_from_thrust_torque(tt), rtol=0, atol=float(np.max(bound)) * slack)


def test_the_nominal_flights_mean_thrust_in_the_air_is_the_readmes_26_4_n_against_m_g_18_8_n() -> None:
    ctrl, mocap = _need("log_20240613_115633.log", "mocap_log_20240613_115633.log")
    log = read_log(ctrl, mocap=mocap)
    tm, pos = log["position"].valid_samples()
    ground = float(np.median(pos[tm < 5.0, 2]))
    tt = log["thrust_torque"]
    height = np.interp(tt.t, tm, pos[:, 2]) - ground
    airborne = (height > 0.2) & (tt.values[:, 0] > 0)
    assert height.max() > 0.8  # z up: the vehicle climbs to about 1 m
    assert float(np.mean(tt.values[airborne, 0])) == pytest.approx(26.4, abs=0.2)
    assert ACSL_X8_MASS_KG * G == pytest.approx(18.8, abs=0.05)


def test_the_mocap_and_the_odometry_agree_once_the_odometry_lag_and_origin_are_removed() -> None:
    ctrl, mocap = _need("log_20240613_115633.log", "mocap_log_20240613_115633.log")
    log = read_log(ctrl, mocap=mocap)
    tm, pm = log["position"].valid_samples()
    to, po = log["position_odometry"].valid_samples()
    air = (to > 11.0) & (to < 28.0)
    lags_s = np.arange(-0.1, 0.1001, 0.005)
    rms = []
    for lag in lags_s:
        d = np.stack([np.interp(to[air] - lag, tm, pm[:, k]) for k in range(3)], axis=1) - po[air]
        rms.append(float(np.sqrt(np.mean(np.sum((d - d.mean(axis=0)) ** 2, axis=1)))))
    best = int(np.argmin(rms))
    assert 0.0 < lags_s[best] < 0.06  # the odometry lags the motion capture by tens of ms
    assert rms[best] < 0.05  # m, against a flight spanning metres


def _integrated_rate_matches_attitude(log: object, attitude: str, lo: float, hi: float) -> None:
    ta, q = log[attitude].valid_samples()  # type: ignore[index]
    tr, w = log["rate"].valid_samples()  # type: ignore[index]
    edges = np.arange(lo, hi, 0.25)
    i0, i1 = np.searchsorted(ta, edges[:-1]), np.searchsorted(ta, edges[1:])
    rot_b = to_rotvec(multiply(conjugate(q[i0]), q[i1]))  # body-frame rotation over each window
    integ = np.array([np.trapezoid(w[(tr >= a) & (tr <= b)], tr[(tr >= a) & (tr <= b)], axis=0)
                      for a, b in zip(ta[i0], ta[i1])])
    for k in range(3):
        assert np.corrcoef(rot_b[:, k], integ[:, k])[0, 1] > 0.8, (attitude, k)
        gain = np.dot(rot_b[:, k], integ[:, k]) / np.dot(integ[:, k], integ[:, k])
        assert 0.7 < gain < 1.3, (attitude, k, gain)


def test_the_body_rate_integrates_to_the_attitude(flight: tuple[str, object]) -> None:
    name, log = flight
    hi = 28.0 if name == FLIGHTS[0] else 18.0  # the second flight loses control after about 18.7 s
    _integrated_rate_matches_attitude(log, "attitude", 11.0, hi)
    _integrated_rate_matches_attitude(log, "attitude_odometry", 11.0, hi)


def test_on_the_ground_the_body_z_axis_points_up(flight: tuple[str, object]) -> None:
    _, log = flight
    t, q = log["attitude"].valid_samples()  # type: ignore[index]
    z_up = to_matrix(q[t < 5.0])[:, 2, 2]
    assert np.all(z_up > 0.99)


def test_rotor_geometry_is_plain_data_the_lead_can_use() -> None:
    g = acsl_x8_geometry()
    assert isinstance(g, RotorGeometry) and g.n_rotors == 8
    np.testing.assert_array_equal(g.axis, np.tile([0.0, 0.0, 1.0], (8, 1)))
    assert set(g.spin.tolist()) == {-1.0, 1.0}
    np.testing.assert_array_equal(g.torque_per_thrust_m, 0.01)
    assert g.max_thrust_n is not None and np.all(g.max_thrust_n == 9.5)
    with pytest.raises(ValueError, match="read-only"):
        g.position_m[0, 0] = 1.0
