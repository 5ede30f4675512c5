"""Generated flight-log CSVs, damaged in every way a file can be (columns missing, repeated or
reordered; cells empty, non-finite, huge or not numbers; rows repeated, reordered or cut),
replayed: each ends either in a result or in one line on stderr with exit status 2, never in a
traceback, and a failed replay writes nothing."""

from __future__ import annotations

import contextlib
import io

import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from conftest import REPO
from qukf.cli import main

EXAMPLE = REPO / "examples" / "flight-example.csv"
ROWS = EXAMPLE.read_text().splitlines()
HEADER = ROWS[0].split(",")
BODY = [r.split(",") for r in ROWS[1:120]]  # 1.2 s of the example: short replays
EXIT_BAD_INPUT = 2
# Cells a damaged file may hold in place of a number: numbers a reader must cope with, and
# cells that are no number at all (which end the replay in one line).
ODD_NUMBERS = ["", "nan", "-nan", "NaN", "inf", "-inf", "1e300", "-1e300", "1e-300", "0", " 3 ", "-0"]
NOT_NUMBERS = ["x", "1,2", "1e", "--1"]


@st.composite
def damaged_csv(draw: st.DrawFn) -> str:
    cols = list(range(len(HEADER)))
    if draw(st.integers(0, 4)) == 0:  # columns dropped
        cols = [c for c in cols if not draw(st.booleans()) or c == 0] if draw(st.booleans()) else cols[:-1]
    if draw(st.integers(0, 2)) == 0:  # columns reordered (t_s first, mostly)
        rest = draw(st.permutations(cols[1:]))
        cols = [cols[0], *rest] if draw(st.integers(0, 3)) else draw(st.permutations(cols))
    if draw(st.integers(0, 7)) == 0:  # a column repeated
        cols = [*cols, draw(st.sampled_from(cols))]
    body = [list(r) for r in BODY]
    for _ in range(draw(st.integers(0, 8))):  # cells damaged
        i, j = draw(st.integers(0, len(body) - 1)), draw(st.integers(0, len(HEADER) - 1))
        body[i][j] = draw(st.sampled_from(NOT_NUMBERS if draw(st.integers(0, 9)) == 0 else ODD_NUMBERS))
    if draw(st.integers(0, 3)) == 0:  # rows repeated
        i = draw(st.integers(0, len(body) - 1))
        body[i:i] = [body[i]] * draw(st.integers(1, 5))
    if draw(st.integers(0, 5)) == 0:  # two rows swapped
        i, j = draw(st.integers(0, len(body) - 1)), draw(st.integers(0, len(body) - 1))
        body[i], body[j] = body[j], body[i]
    if draw(st.integers(0, 3)) == 0:  # rows cut
        body = body[: draw(st.integers(0, len(body)))]
    lines = [",".join(HEADER[c] for c in cols)] + [",".join(r[c] for c in cols) for r in body]
    text = "\n".join(lines) + "\n"
    if draw(st.integers(0, 5)) == 0:  # the last line cut mid-way
        text = text[: draw(st.integers(0, len(text)))]
    return text


@settings(max_examples=60, derandomize=True)
@given(text=damaged_csv())
def test_a_damaged_log_ends_in_a_result_or_one_line(text: str, tmp_path_factory: pytest.TempPathFactory) -> None:
    folder = tmp_path_factory.mktemp("fuzz")
    log = folder / "flight.csv"
    log.write_text(text)
    out = folder / "out"
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
        code = main(["replay", str(log), "--vehicle", "transport", "--estimators", "qukf-coupled", "--out", str(out),
                     "--no-figures", "--no-progress"])
    err = stderr.getvalue()
    assert "Traceback" not in err
    event("a result" if code == 0 else "one line")
    if code == 0:
        assert (out / "replay.json").is_file()
    else:
        assert code == EXIT_BAD_INPUT, err
        assert err.startswith("qukf: error: ") and err.count("\n") == 1, err
        assert not out.exists()
