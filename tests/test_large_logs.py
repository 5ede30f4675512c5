"""Large logs: the CSV is read a chunk at a time and gives what a whole read gives; the fast
parser agrees with the cell-by-cell one wherever it answers; the events are built as they are
taken; the histories keep every update's wrench and NIS and a full record of one update in N;
the memory a replay plans bounds what it takes."""

from __future__ import annotations

import itertools
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import qukf.logs.text as text
from conftest import REPO
from qukf._memory import RunTooLarge
from qukf.cli import main
from qukf.logs import LogError, read_log
from qukf.logs.csvlog import _parse_fast, read_csv
from qukf.logs.text import parse_float
from qukf.replay.kinematics import hold
from qukf.replay.outputs import summary
from qukf.replay.run import (
    RECORD_BUDGET_BYTES,
    Recording,
    auto_record_every,
    grid_moments,
    history_bytes,
    recorded_rows,
    replay,
    window_grid,
)
from qukf.vehicles import preset

EXAMPLE = REPO / "examples" / "flight-example.csv"
EXIT_BAD_INPUT = 2
TRANSPORT = preset("transport")
# Chunks far smaller than the example log, so that it spans many of them.
SMALL_CHUNK_BYTES = 1500
# The moments from the hold's counts and from the grid itself differ in the order of their sums.
MOMENT_RTOL = 1e-12
# The plan is an estimate from above, but not a wild one.
PLAN_OVER_MEASURED_MAX = 3.0


def _same_log(a: Path | str, chunk_bytes: int, monkeypatch: pytest.MonkeyPatch) -> None:
    whole = read_csv(a)
    monkeypatch.setattr(text, "CHUNK_BYTES", chunk_bytes)
    chunked = read_csv(a)
    assert whole.streams.keys() == chunked.streams.keys()
    for name, s in whole.streams.items():
        c = chunked.streams[name]
        np.testing.assert_array_equal(s.t, c.t)
        np.testing.assert_array_equal(s.values, c.values)
    assert (whole.notes, whole.truncated_lines) == (chunked.notes, chunked.truncated_lines)


def test_a_csv_read_in_small_chunks_is_the_csv_read_whole(monkeypatch: pytest.MonkeyPatch) -> None:
    _same_log(EXAMPLE, SMALL_CHUNK_BYTES, monkeypatch)


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def test_empty_cells_blank_lines_and_a_truncated_last_line_across_chunks(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    lines = _lines(EXAMPLE)
    header, rows = lines[0], lines[1:]
    ncol = header.count(",") + 1
    edited = [header]
    for i, row in enumerate(rows):
        cells = row.split(",")
        if i % 7 == 3:
            cells[4] = ""  # an empty cell in the middle: that attitude sample is dropped
        if i % 11 == 5:
            cells[-1] = ""  # an empty last cell
        edited.append(",".join(cells))
        if i % 13 == 0:
            edited.append("")  # a blank line
    edited.append(",".join(rows[-1].split(",")[: ncol // 2]))  # cut short: skipped and counted
    path = tmp_path / "edited.csv"
    path.write_text("\n".join(edited) + "\n")
    _same_log(path, SMALL_CHUNK_BYTES, monkeypatch)
    log = read_csv(path)
    assert log.truncated_lines == 1
    assert np.count_nonzero(np.isnan(log["attitude"].values[:, 0])) == len(range(3, len(rows), 7))


def test_a_short_line_that_is_not_the_last_is_named_even_when_the_next_chunk_holds_the_rest(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    lines = _lines(EXAMPLE)
    ncol = lines[0].count(",") + 1
    k = 40
    lines[k] = ",".join(lines[k].split(",")[: ncol - 2])
    path = tmp_path / "short.csv"
    path.write_text("\n".join(lines) + "\n")
    # a chunk boundary right after the short line (its line is the last of its chunk)
    monkeypatch.setattr(text, "CHUNK_BYTES", len("\n".join(lines[: k + 1])) - 5)
    with pytest.raises(LogError, match=rf"line {k + 1}: {ncol - 2} cells, the header has {ncol}"):
        read_csv(path)


CELL = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(width=32).map(lambda x: f"{x:.5g}"),
    st.integers(-10**20, 10**20).map(str),
    st.sampled_from(["", " ", "nan", "-nan", "NaN", "inf", "-Infinity", " 1.5 ", "1_0", "0x1p3", "1e", "--1",
                     "#", "1.0f", "+.5", "5.", "1e-400", "1e400", "\u0661"]),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(CELL, min_size=3, max_size=3), min_size=1, max_size=6))
def test_the_fast_parser_gives_the_cell_parsers_numbers_wherever_it_answers(rows: list[list[str]]) -> None:
    lines = [",".join(r) for r in rows]
    fast = _parse_fast(lines, 3)
    try:
        slow = np.array([[parse_float(c, "f", 1, "c") for c in r] for r in rows])
    except LogError:
        assert fast is None  # it never takes a cell the cell parser refuses
        return
    if fast is not None:
        np.testing.assert_array_equal(fast, slow)  # NaN where NaN, and every bit of every number
        assert np.array_equal(np.signbit(fast), np.signbit(slow))


def test_the_events_built_as_taken_are_those_indexed_and_sliced() -> None:
    result = replay(read_log(EXAMPLE), TRANSPORT, ["qukf-coupled"], progress=False)
    events = result.stream.events
    listed = list(events)
    assert len(listed) == len(events) and len(events) > 100
    for j in (0, 1, len(events) // 2, len(events) - 1, -1):
        a, b = events[j], listed[j]
        assert (a.t, a.names) == (b.t, b.names)
        assert (a.y is None and b.y is None) or np.array_equal(a.y, b.y)  # type: ignore[arg-type]
        assert (a.u is None and b.u is None) or np.array_equal(a.u, b.u)  # type: ignore[arg-type]
    assert [e.t for e in events[10:20:3]] == [e.t for e in listed[10:20:3]]
    assert [e.t for e in events.iter_from(len(events) - 3)] == [e.t for e in listed[-3:]]
    with pytest.raises(IndexError):
        events[len(events)]
    assert result.stream.n_updates == sum(e.y is not None for e in listed)
    assert all(b.t > a.t for a, b in itertools.pairwise(listed))


@pytest.mark.parametrize(("n", "every", "want"), [(1, 1, [0]), (5, 1, [0, 1, 2, 3, 4]), (7, 3, [0, 3, 6]),
                                                  (8, 3, [0, 3, 6, 7]), (2, 5, [0, 1])])
def test_the_recorded_rows_are_every_nth_and_the_last(n: int, every: int, want: list[int]) -> None:
    assert recorded_rows(n, every).tolist() == want


def test_record_every_thins_the_records_and_leaves_every_statistic_alone() -> None:
    log = read_log(EXAMPLE)
    full = replay(log, TRANSPORT, ["qukf-coupled"], progress=False)
    thin = replay(log, TRANSPORT, ["qukf-coupled"], progress=False, recording=Recording(record_every=3))
    hf, ht = full.histories["qukf-coupled"], thin.histories["qukf-coupled"]
    np.testing.assert_array_equal(hf.t, ht.t)
    np.testing.assert_array_equal(hf.wrench, ht.wrench)
    np.testing.assert_array_equal(hf.nis, ht.nis)
    assert ht.rows.tolist() == recorded_rows(hf.t.size, 3).tolist() and ht.rows[-1] == hf.t.size - 1
    np.testing.assert_array_equal(ht.physical, hf.physical[ht.rows])
    np.testing.assert_array_equal(ht.wrench_cov, hf.wrench_cov[ht.rows])
    np.testing.assert_array_equal(ht.innovation, hf.innovation[ht.rows])
    sf, st_ = summary(full), summary(thin)
    assert (sf["record_every"], st_["record_every"]) == (1, 3)
    for key in ("windows", "consistency", "nis_inside_fraction", "truth_rmse"):
        assert sf["estimators"]["qukf-coupled"].get(key) == st_["estimators"]["qukf-coupled"].get(key), key


def test_auto_records_a_normal_flight_whole_and_thins_only_beyond_the_budget() -> None:
    quarter_hour_100hz = 15 * 60 * 100
    assert auto_record_every(quarter_hour_100hz, 9, 1, False) == 1
    n = 10 * quarter_hour_100hz
    every = auto_record_every(n, 9, 1, False)
    assert every > 1
    records = history_bytes(n, 3, 9, every, False) - history_bytes(n, 3, 9, n + 1, False)  # less the per-update part
    assert records <= RECORD_BUDGET_BYTES * (1 + 1 / every)
    assert history_bytes(n, 3, 9, every - 1, False) - history_bytes(n, 3, 9, n + 1, False) > RECORD_BUDGET_BYTES


def _traced_peak_bytes(log_path: Path) -> int:
    log = read_log(log_path)
    tracemalloc.start()
    try:
        replay(log, TRANSPORT, ["qukf-coupled"], progress=False)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_the_plan_bounds_the_memory_a_replay_takes_per_update(tmp_path: Path) -> None:
    lines = _lines(EXAMPLE)
    header, rows = lines[0], lines[1:]
    t = [float(r.split(",", 1)[0]) for r in rows]
    span = t[-1] - t[0] + (t[1] - t[0])
    path = tmp_path / "twice.csv"
    path.write_text("\n".join([header] + rows + [f"{ti + span!r},{r.split(',', 1)[1]}" for ti, r in zip(t, rows,
                                                                                                      strict=True)])
                    + "\n")
    _traced_peak_bytes(EXAMPLE)  # compiled before it is measured
    measured = _traced_peak_bytes(path) - _traced_peak_bytes(EXAMPLE)
    n_once = replay(read_log(EXAMPLE), TRANSPORT, ["qukf-coupled"], progress=False).stream.n_updates
    planned = history_bytes(2 * n_once, 3, 9, 1, False) - history_bytes(n_once, 3, 9, 1, False)
    assert measured < 1.5 * planned < PLAN_OVER_MEASURED_MAX * measured, (measured, planned)


def test_a_replay_too_large_for_the_memory_is_refused_in_one_line_unless_forced(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import qukf._memory as memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 1000)
    out = tmp_path / "out"
    argv = ["replay", str(EXAMPLE), "--out", str(out), "--no-progress", "--no-figures"]
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("qukf: error: the replay's records (") and err.count("\n") == 1, err
    assert "--record-every" in err and "--force" in err and not out.exists()
    with pytest.raises(RunTooLarge):
        replay(read_log(EXAMPLE), TRANSPORT, ["qukf-coupled"], progress=False)
    assert main(argv + ["--force"]) == 0
    assert math.isfinite(summary(replay(read_log(EXAMPLE), TRANSPORT, ["qukf-coupled"], progress=False,
                                        recording=Recording(force=True)))["duration_s"])


@pytest.mark.parametrize("value", ["0", "-2", "x", "1.5"])
def test_a_bad_record_every_is_one_line(value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["replay", str(EXAMPLE), "--out", str(tmp_path / "o"), "--no-progress", "--record-every", value]
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err == f"qukf: error: --record-every: expected a whole number >= 1 or auto, got {value!r}\n"


def test_the_npz_holds_the_recorded_rows(tmp_path: Path) -> None:
    out = tmp_path / "o"
    assert main(["replay", str(EXAMPLE), "--out", str(out), "--no-progress", "--no-figures",
                 "--record-every", "4"]) == 0
    with np.load(out / "timeseries.npz") as ts:
        K = ts["t"].size
        assert ts["record_every"].tolist() == [4]
        assert ts["qukf_coupled_state"].shape[0] == K and ts["qukf_coupled_nis"].shape[0] == K
        full = replay(read_log(EXAMPLE), TRANSPORT, ["qukf-coupled"], progress=False).histories["qukf-coupled"]
        np.testing.assert_array_equal(ts["t"], full.t[recorded_rows(full.t.size, 4)])


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=40, unique=True), st.floats(-1.0, 9.0),
       st.floats(0.005, 5.0), st.integers(0, 2**32 - 1))
def test_the_moments_from_the_holds_counts_are_those_of_the_grid(times: list[float], t0: float, length: float,
                                                                  seed: int) -> None:
    t = np.sort(np.array(times))
    values = np.random.default_rng(seed).normal(size=(t.size, 6))
    mean, ms = grid_moments(t, values, t0, t0 + length)
    held, _ = hold(t, values, window_grid(t0, t0 + length))
    np.testing.assert_allclose(mean, held.mean(axis=0), rtol=MOMENT_RTOL, atol=MOMENT_RTOL)
    np.testing.assert_allclose(ms, np.mean(held**2, axis=0), rtol=MOMENT_RTOL, atol=MOMENT_RTOL)


def test_the_truth_rmse_block_by_block_is_the_rmse_over_every_update(monkeypatch: pytest.MonkeyPatch) -> None:
    import qukf.replay.run as run

    log = read_log(EXAMPLE)
    assert "true_wrench" in log
    h = replay(log, TRANSPORT, ["qukf-coupled"], progress=False).histories["qukf-coupled"]
    tt, tw = log["true_wrench"].valid_samples()
    truth, defined = hold(np.round(tt * 1e9), tw, np.round(h.t * 1e9))
    want = np.sqrt(np.mean((h.wrench[defined] - truth[defined]) ** 2, axis=0))
    monkeypatch.setattr(run, "STATS_BLOCK_ROWS", 7)  # many blocks, the last one short
    got = run.truth_rmse(h, log)
    assert got is not None
    np.testing.assert_allclose(list(got.values()), want, rtol=MOMENT_RTOL)


def test_the_npy_written_in_blocks_is_the_bytes_numpy_writes(rng: np.random.Generator) -> None:
    import io

    from qukf.replay.outputs import write_npy

    big = rng.normal(size=(103, 19))
    arrays = [big, big[:, 13:], rng.normal(size=(41, 6, 6)), rng.normal(size=57), np.empty((0, 3)),
              np.array(["attitude", "gyro"]), np.array([7]), np.array(2.5), np.asfortranarray(big),
              rng.integers(0, 9, size=(33, 2)).astype(np.int8), big[::3]]
    for a in arrays:
        want = io.BytesIO()
        np.lib.format.write_array(want, a, allow_pickle=False)
        for block in (1, 64, 1000, 1 << 20):  # one row at a time, a few rows, one block
            got = io.BytesIO()
            write_npy(got, a, block_bytes=block)
            assert got.getvalue() == want.getvalue(), (a.shape, a.dtype, block)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=40, unique=True), st.floats(-1.0, 9.0),
       st.floats(0.005, 5.0), st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_the_moments_counted_a_block_at_a_time_are_those_counted_at_once(times: list[float], t0: float,
                                                                         length: float, block: int, seed: int) -> None:
    t = np.sort(np.array(times))
    values = np.random.default_rng(seed).normal(size=(t.size, 6))
    whole = grid_moments(t, values, t0, t0 + length, block_points=10**9)
    blocks = grid_moments(t, values, t0, t0 + length, block_points=block)
    for a, b in zip(whole, blocks, strict=True):
        np.testing.assert_array_equal(a, b)  # the same counts, so the same numbers
    grid = window_grid(t0, t0 + length)
    np.testing.assert_array_equal(np.concatenate([window_grid(t0, t0 + length, points=slice(a, a + block))
                                                  for a in range(0, grid.size, block)]), grid)


def test_whole_nanoseconds_as_floats_are_those_of_the_integer_clock(rng: np.random.Generator) -> None:
    from qukf.replay.stream import _ns, _ns_float

    t = np.concatenate([rng.uniform(0.0, 1e5, 10_000), np.arange(1000) * 0.01, [0.07000000000000001, 0.5e-9, 1.5e-9]])
    whole_ns = np.round(t * 1e9).astype(np.int64)  # the clock: seconds rounded to whole nanoseconds
    assert _ns(t).dtype == np.int64
    np.testing.assert_array_equal(_ns(t), whole_ns)
    np.testing.assert_array_equal(_ns_float(t), whole_ns.astype(np.float64))


# glibc's mallopt parameter for the size above which malloc maps memory instead of using the heap.
M_MMAP_THRESHOLD = -3
FREED_MIB = 160  # twenty 8 MiB arrays


def test_releasing_free_memory_gives_the_heaps_holes_back_to_the_system() -> None:
    import subprocess
    import sys

    probe = f"""
import ctypes, os, sys
import numpy as np
from qukf._memory import release_free_memory
libc = ctypes.CDLL(None)
if not hasattr(libc, "malloc_trim") or not os.path.exists("/proc/self/statm"):
    print("skip"); sys.exit()
libc.mallopt({M_MMAP_THRESHOLD}, 64 << 20)  # 8 MiB arrays then come from the heap
def rss_mib():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
arrays = [np.ones(1 << 20) for _ in range(20)]
pin = np.ones(1 << 20)  # above them in the heap: freeing them leaves a hole free() cannot trim
del arrays
before = rss_mib()
ok = release_free_memory()
print(ok, before - rss_mib())
"""
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.split()
    if out == ["skip"]:
        pytest.skip("the C library has no malloc_trim (not glibc), or no /proc")
    ok, released_mib = out[0] == "True", float(out[1])
    assert ok and released_mib > 0.8 * FREED_MIB, out
