"""Progress reporting: what the user sees while numba compiles, before a progress bar.

numba compiles qukf's kernels on their first call (a minute or two on a fresh installation;
read from the on-disk cache in a second or so afterwards). A progress bar started before that
would show the compilation as the rate of its first step (a 28-hour ETA). The loops therefore
run their first steps inside :func:`compiling_notice`, which says that it compiles, repeats
every :data:`PROGRESS_EVERY_S` how many kernels are done and for how long, and ends with one
line for the whole compilation; the bar starts after it. The run's own times leave the compile
out (:func:`qukf._jit.compile_tally` measures it).
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TextIO

from qukf._jit import CompileTally, compile_tally

# The first line is printed only when the block is still running after this long: a warm
# cache loads in well under it, a compilation takes far longer.
NOTICE_AFTER_S = 1.0
# A progress line at least this often while the compilation goes on (the promise is 5 s).
PROGRESS_EVERY_S = 4.0
# How often a block that has not compiled yet is looked at again (s).
POLL_S = 0.25


def notice_text(what: str) -> str:
    """The first line printed while ``what`` compiles."""
    return f"qukf: compiling {what} (first run only; later runs read numba's cache)..."


def progress_text(done: CompileTally) -> str:
    """A progress line: kernels compiled of those loaded, and the seconds spent."""
    return (f"qukf: compiling: {done.kernels} kernels done (of at most {done.loaded} loaded), "
            f"{done.seconds:.0f} s so far")


def compiled_text(done: CompileTally) -> str:
    """The closing line, once the block compiled anything."""
    return (f"qukf: compiled {done.kernels} kernels in {done.seconds:.1f} s "
            "(once: later runs read them from numba's cache)")


def _since(start: CompileTally) -> CompileTally:
    now = compile_tally()
    return CompileTally(now.kernels - start.kernels, now.seconds - start.seconds, now.loaded)


def repeat_line(stop: threading.Event, every_s: float, line: Callable[[], str], out: TextIO) -> None:
    """Print ``line()`` to ``out`` every ``every_s`` seconds until ``stop`` is set."""
    while not stop.wait(every_s):
        print(line(), file=out, flush=True)


@contextmanager
def _on_thread(work: Callable[[threading.Event], None]) -> Iterator[None]:
    """While the block runs, ``work(stop)`` on a daemon thread; ``stop`` is set, and the
    thread joined, when the block ends."""
    stop = threading.Event()
    ticker = threading.Thread(target=work, args=(stop,), name="qukf-progress", daemon=True)
    ticker.start()
    try:
        yield
    finally:
        stop.set()
        ticker.join()


@contextmanager
def repeating(line: Callable[[], str], every_s: float = PROGRESS_EVERY_S,
              stream: TextIO | None = None) -> Iterator[None]:
    """While the block runs, :func:`repeat_line` on a thread of its own (default stream stderr)."""
    out = stream if stream is not None else sys.stderr
    with _on_thread(lambda stop: repeat_line(stop, every_s, line, out)):
        yield


@contextmanager
def compiling_notice(what: str, enabled: bool = True, after_s: float = NOTICE_AFTER_S,
                     stream: TextIO | None = None, every_s: float = PROGRESS_EVERY_S) -> Iterator[None]:
    """While the block runs and numba compiles: :func:`notice_text` to ``stream`` (default
    stderr) once the block has run ``after_s`` seconds, then :func:`progress_text` every
    ``every_s`` seconds, and :func:`compiled_text` at its end. Nothing when ``enabled`` is
    False, when the block ends sooner than ``after_s``, or when it compiles nothing."""
    if not enabled:
        yield
        return
    out = stream if stream is not None else sys.stderr
    start = compile_tally()
    told = threading.Event()

    def compiling() -> bool:
        return compile_tally().seconds > start.seconds

    def tell(stop: threading.Event) -> None:
        # Only a block that compiles is announced: a long block on a warm cache (a replay of
        # a long log) prints nothing here, its progress bar says the rest.
        if stop.wait(after_s):
            return
        while not compiling():
            if stop.wait(POLL_S):
                return
        print(notice_text(what), file=out, flush=True)
        told.set()
        repeat_line(stop, every_s, lambda: progress_text(_since(start)), out)

    try:
        with _on_thread(tell):
            yield
    finally:
        if told.is_set():
            print(compiled_text(_since(start)), file=out, flush=True)
