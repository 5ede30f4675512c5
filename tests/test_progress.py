"""The compiling notice printed before a progress bar (issue 10, loose ends)."""

from __future__ import annotations

import io
import time

from qukf._progress import compiling_notice, notice_text

# How long the slow block waits for the notice before the test gives up (the timer fires at 0 s).
WAIT_FOR_NOTICE_S = 5.0


def test_notice_is_printed_while_a_slow_block_runs() -> None:
    out = io.StringIO()
    with compiling_notice("the kernels", after_s=0.0, stream=out):
        deadline = time.monotonic() + WAIT_FOR_NOTICE_S
        while not out.getvalue() and time.monotonic() < deadline:
            time.sleep(0.01)
    assert out.getvalue() == notice_text("the kernels") + "\n"
    assert "compiling the kernels" in out.getvalue()


def test_no_notice_for_a_fast_block_or_when_disabled() -> None:
    out = io.StringIO()
    with compiling_notice("the kernels", after_s=60.0, stream=out):
        pass
    with compiling_notice("the kernels", enabled=False, after_s=0.0, stream=out):
        time.sleep(0.05)
    assert out.getvalue() == ""
