"""Progress reporting: the compiling notice that comes before a progress bar.

numba compiles qukf's kernels on their first call (a few minutes on a fresh installation; read
from the on-disk cache in a second or so afterwards). A progress bar started before that would
show the compilation as the rate of its first step (a 28-hour ETA). The loops therefore run
their first steps inside :func:`compiling_notice` and start the bar after them.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TextIO

# The notice is printed only when the first steps are still running after this long: a warm
# cache loads in well under it, a compilation takes far longer.
NOTICE_AFTER_S = 1.0


def notice_text(what: str) -> str:
    """The one line printed while ``what`` compiles."""
    return f"qukf: compiling {what} (first run only; later runs read numba's cache)..."


@contextmanager
def compiling_notice(what: str, enabled: bool = True, after_s: float = NOTICE_AFTER_S,
                     stream: TextIO | None = None) -> Iterator[None]:
    """Print :func:`notice_text` to ``stream`` (default stderr) if the block is still running
    after ``after_s`` seconds; nothing when ``enabled`` is False or the block ends sooner."""
    if not enabled:
        yield
        return
    out = stream if stream is not None else sys.stderr

    def tell() -> None:
        print(notice_text(what), file=out, flush=True)

    timer = threading.Timer(after_s, tell)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
