"""What a user sees while numba compiles: a first notice, a progress line at least every few
seconds, one closing line, and a tally that the run's reported times subtract."""

from __future__ import annotations

import io
import time
from typing import Any

import numpy as np
import pytest

from qukf._jit import compile_tally, is_compiled, jit_uncached
from qukf._progress import PROGRESS_EVERY_S, compiled_text, compiling_notice, notice_text, repeating

# A slow block long enough for several progress lines at PROGRESS_LINE_EVERY_S.
PROGRESS_LINE_EVERY_S = 0.05
SLOW_BLOCK_S = 0.4


def fresh_kernel(name: str) -> Any:
    """A function numba has not compiled yet, counted as one of qukf's kernels."""

    def probe(x: np.ndarray) -> float:
        return float(np.sum(x * x))

    probe.__module__ = f"qukf.{name}"
    compiled = jit_uncached(probe)
    if not is_compiled(compiled):
        pytest.skip("NUMBA_DISABLE_JIT is set: nothing compiles")
    return compiled


def test_a_compiling_block_prints_a_notice_progress_lines_and_a_closing_line() -> None:
    kernel = fresh_kernel("probe_for_the_notice")
    out = io.StringIO()
    with compiling_notice("the kernels", after_s=0.0, stream=out, every_s=PROGRESS_LINE_EVERY_S):
        kernel(np.arange(3.0))
        time.sleep(SLOW_BLOCK_S)
    lines = out.getvalue().splitlines()
    assert lines[0] == notice_text("the kernels")
    progress = lines[1:-1]
    assert len(progress) >= 2
    assert all(line.startswith("qukf: compiling: ") and "kernels done" in line and line.endswith(" s so far")
               for line in progress)
    assert lines[-1].startswith("qukf: compiled 1 kernels in ")


def test_a_slow_block_that_compiles_nothing_prints_nothing() -> None:
    out = io.StringIO()
    with compiling_notice("the kernels", after_s=0.0, stream=out, every_s=PROGRESS_LINE_EVERY_S):
        time.sleep(SLOW_BLOCK_S)
    assert out.getvalue() == ""


def test_no_output_for_a_fast_block_or_when_disabled() -> None:
    out = io.StringIO()
    with compiling_notice("the kernels", after_s=60.0, stream=out):
        pass
    with compiling_notice("the kernels", enabled=False, after_s=0.0, stream=out):
        time.sleep(0.05)
    assert out.getvalue() == ""


def test_the_promise_of_a_line_every_five_seconds() -> None:
    assert 0.0 < PROGRESS_EVERY_S <= 5.0


def test_the_tally_counts_a_compilation_and_its_time() -> None:
    compiled = fresh_kernel("probe_for_the_tally")
    before = compile_tally()
    assert compiled(np.arange(3.0)) == 5.0
    after = compile_tally()
    assert after.loaded == before.loaded
    assert after.kernels - before.kernels == 1
    assert after.seconds > before.seconds
    compiled(np.arange(4.0))  # same signature: nothing more compiles
    assert compile_tally().kernels == after.kernels
    assert compiled_text(after).startswith(f"qukf: compiled {after.kernels} kernels in ")


def test_repeating_prints_its_line_until_the_block_ends() -> None:
    out = io.StringIO()
    with repeating(lambda: "a line", every_s=PROGRESS_LINE_EVERY_S, stream=out):
        time.sleep(SLOW_BLOCK_S)
    after = out.getvalue()
    time.sleep(3 * PROGRESS_LINE_EVERY_S)
    assert out.getvalue() == after  # stopped with the block
    assert len(after.splitlines()) >= 2 and set(after.splitlines()) == {"a line"}
