"""The worker processes that draw a command's figures, apart from the drawing itself (and from
matplotlib: a command imports this module without importing matplotlib).

* :func:`draw_all` runs the drawing jobs of one output folder (name -> a function that writes
  one figure) in processes forked then, one figure per task, when the machine has a second
  core; the jobs are inherited, not pickled;
* :class:`DrawingPool` forks those workers at a command's start instead, so that they import
  matplotlib (and draw a throw-away figure, which loads the fonts) on the other core while the
  command computes; its jobs reach the workers pickled (up to :data:`POOL_MAX_BYTES` of data:
  a larger run's figures are drawn by workers forked at the drawing).

Either way the files are the same as drawn in the calling process, which draws whatever the
workers could not (no fork, one core, a worker that died). A worker dies with the process that
forked it (Linux), so a killed command leaves none drawing into its temporary folder.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import warnings
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

__all__ = ["POOL_MAX_BYTES", "DrawingPool", "draw_all", "nbytes"]

# The most data (bytes, summed over the jobs) that a DrawingPool's jobs may carry: each job is
# pickled whole in this process before it is sent, so a larger run's figures are drawn by
# workers forked at the drawing instead, which inherit the data without a copy.
POOL_MAX_BYTES = 48 * 2**20


def nbytes(arrays: Mapping[str, Any]) -> int:
    """The bytes of the arrays among the values of ``arrays`` (what a drawing job carries)."""
    return sum(int(getattr(a, "nbytes", 0)) for a in arrays.values())


# prctl's option: the signal a process receives when its parent dies (Linux).
PR_SET_PDEATHSIG = 1

# What the forked workers draw: set just before they are forked, so that they inherit the jobs
# (and the time series the jobs draw from) instead of receiving a pickled copy.
_JOBS: Mapping[str, Callable[[], object]] | None = None


def _die_with_parent(parent_pid: int) -> None:
    """Worker initialiser: on Linux, ask the kernel to kill this worker when the process that
    forked it dies (``prctl(PR_SET_PDEATHSIG, SIGKILL)``), so that a killed ``qukf`` leaves no
    worker drawing on into its temporary folder; exit at once if it has died already."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL))
    except (OSError, AttributeError):  # not Linux: the worker ends when it finds its queue closed
        pass
    if os.getppid() != parent_pid:
        os._exit(1)


def _run_job(name: str) -> None:
    """Worker task: run job ``name`` of the inherited :data:`_JOBS`."""
    if _JOBS is None:
        raise RuntimeError("figure worker started without a job (needs the 'fork' start method)")
    _JOBS[name]()


def _call(job: Callable[[], object]) -> None:
    """Worker task of a :class:`DrawingPool`: run the (pickled) job."""
    job()


def _start_drawing_worker(parent_pid: int, warm: Callable[[], object] | None, turn: Any) -> None:
    """Initialiser of a :class:`DrawingPool`'s workers: die with the parent
    (:func:`_die_with_parent`), leave Ctrl-C to it (the parent shuts the pool; a worker
    interrupted in its imports would print a traceback of its own), then ``warm()`` holding the
    lock ``turn``: one worker at a time, so that the workers take one core from the command,
    not two."""
    import signal

    _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if warm is not None:
        with turn:
            warm()


def _fork_context() -> Any:
    """multiprocessing's 'fork' context, or None where a process may not fork workers here (no
    fork on this platform; a daemonic process, which may have no children)."""
    if multiprocessing.current_process().daemon:
        return None
    try:
        return multiprocessing.get_context("fork")
    except ValueError:
        return None


def _collect(pool: ProcessPoolExecutor, submit: Callable[[str], Future[None]], names: list[str]) -> set[str]:
    """Submit the jobs ``names`` to ``pool`` (``submit(name)``), in that order, and wait for
    them; the names of those done.

    An error raised by a job is raised here, unchanged, with a note naming the job (and the
    worker's traceback as its cause). If the pool itself fails (a fork refused, a worker
    killed), a warning is issued and the jobs not yet done are left to the caller.
    """
    done: set[str] = set()
    try:
        with warnings.catch_warnings():
            # Python >= 3.12 warns when a process with threads forks (here: tqdm's
            # monitor). The workers only draw: they take no lock such a thread may hold.
            warnings.filterwarnings("ignore", message=".*fork.*", category=DeprecationWarning)
            futures: dict[str, Future[None]] = {name: submit(name) for name in names}
    except (OSError, BrokenProcessPool) as exc:
        warnings.warn(f"drawing the figures in this process: could not start workers ({exc})",
                      RuntimeWarning, stacklevel=4)
        return done
    for name in names:
        try:
            futures[name].result()
        except BrokenProcessPool as exc:
            warnings.warn(f"drawing the rest of the figures in this process: a worker died ({exc})",
                          RuntimeWarning, stacklevel=4)
            return done
        except BaseException as exc:
            pool.shutdown(wait=True, cancel_futures=True)
            exc.add_note(f"(while drawing {name} in a worker process)")
            raise
        done.add(name)
    return done


def _draw_forked(jobs: Mapping[str, Callable[[], object]], workers: int) -> set[str]:
    """Run the jobs in ``workers`` processes forked now, in the order given; the names of those
    done (see :func:`_collect`). The workers inherit the jobs: nothing is pickled."""
    global _JOBS
    context = _fork_context()
    if context is None:
        return set()
    _JOBS = jobs
    # Objects that exist now are left alone by the workers' garbage collector, which would
    # otherwise touch (and so copy) every page of the inherited heap: ~0.1 s of a 0.9 s draw.
    gc.freeze()
    try:
        with ProcessPoolExecutor(workers, mp_context=context, initializer=_die_with_parent,
                                 initargs=(os.getpid(),)) as pool:
            return _collect(pool, lambda name: pool.submit(_run_job, name), list(jobs))
    finally:
        gc.unfreeze()
        _JOBS = None


class DrawingPool:
    """Drawing processes forked *before* the work whose figures they will draw.

    A command that writes figures spends about half a second importing matplotlib (and
    drawing a first figure loads its fonts). Forked at the command's start, ``workers``
    processes do that, one after the other, on the machine's other core while this one
    computes (``warm``: a function that imports the drawing modules and draws a throw-away
    figure), and then draw the figures given to :func:`draw_all`, which reach them pickled:
    the jobs should be functions that this process has imported (pickled by name) and that
    import the drawing modules themselves, so that this process never imports matplotlib. The
    files are the same as drawn in this process. On a machine with one core, without fork, or
    when the workers cannot start, the pool is empty (:attr:`started` False) and
    :func:`draw_all` draws as it would without it.

    Use it as a context manager around the work: leaving it shuts the workers down (they also
    die with this process, and ignore Ctrl-C, which is this process's to handle).
    """

    def __init__(self, workers: int, warm: Callable[[], object] | None = None) -> None:
        self._pool: ProcessPoolExecutor | None = None
        context = _fork_context() if workers > 1 else None
        if context is None:
            return
        try:
            self._pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_start_drawing_worker,
                                             initargs=(os.getpid(), warm, context.Lock()))
            # With fork, the first task forks every worker at once; each then warms up.
            self._pool.submit(gc.collect)
        except (OSError, BrokenProcessPool) as exc:
            warnings.warn(f"the figures will be drawn in this process: could not start workers ({exc})",
                          RuntimeWarning, stacklevel=2)
            self.close()

    @property
    def started(self) -> bool:
        """Whether the workers were started (and not yet shut down)."""
        return self._pool is not None

    def takes(self, n_jobs: int, payload_bytes: int) -> bool:
        """Whether the pool should draw ``n_jobs`` jobs that each carry ``payload_bytes``: it
        has started, and their pickles stay within :data:`POOL_MAX_BYTES`."""
        return self.started and n_jobs * payload_bytes <= POOL_MAX_BYTES

    def draw(self, jobs: Mapping[str, Callable[[], object]]) -> set[str]:
        """Draw the (picklable) jobs in the workers, in the order given; the names of those done
        (see :func:`_collect`); none when the pool is not :attr:`started`."""
        pool = self._pool
        if pool is None:
            return set()
        return _collect(pool, lambda name: pool.submit(_call, jobs[name]), list(jobs))

    def close(self, wait: bool = True) -> None:
        """Shut the workers down: idle ones exit at once. With ``wait`` a worker still warming
        up is waited for; without (an error ends the command), it is terminated, so that a bad
        input's one line is not followed by a second of matplotlib's import."""
        pool = self._pool
        if pool is None:
            return
        self._pool = None
        # concurrent.futures keeps its processes in a private mapping; without it (another
        # Python) the workers end when they find the pool shut, as with ``wait``.
        workers = [] if wait else list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=wait, cancel_futures=True)
        for proc in workers:
            proc.terminate()

    def __enter__(self) -> DrawingPool:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        # On an error (a bad log, Ctrl-C) the command ends at once: workers that may still be
        # importing matplotlib are terminated, not waited for.
        self.close(wait=exc_type is None)


def draw_all(jobs: Mapping[str, Callable[[], object]], workers: int, pool: DrawingPool | None = None) -> None:
    """Run every drawing job of ``jobs`` (name -> a function that writes one figure): in the
    workers of ``pool`` when it has started (the jobs are then pickled to them), else in
    ``workers`` processes forked now when ``workers > 1`` (the costliest jobs should come first,
    so that the workers finish at about the same time), and whatever they left in this one."""
    if pool is not None and pool.started:
        done = pool.draw(jobs)
    else:
        done = _draw_forked(jobs, workers) if workers > 1 and len(jobs) > 1 else set()
    for name, job in jobs.items():
        if name not in done:
            job()
