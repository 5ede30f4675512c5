"""The worker processes that draw a command's figures, apart from the drawing itself (and from
matplotlib: a command imports this module without importing matplotlib).

* :func:`draw_all` runs the drawing jobs of one output folder (name -> a function that writes
  one figure) in processes forked then, one figure per task, when the machine has a second
  core; the jobs are inherited, not pickled;
* :class:`DrawingPool` forks one helper process at a command's start instead: it imports
  matplotlib (and draws a throw-away figure, which loads the fonts) on the other core while
  the command computes, and at the drawing forks the processes that draw, which inherit all
  that; the jobs reach it pickled (up to :data:`POOL_MAX_BYTES` of data: a larger run's
  figures are drawn by processes forked by the command at the drawing). The helper may first
  run one other task, the command's first step (:meth:`DrawingPool.first_result`);
* :func:`start_drawing` sends the jobs to that helper and returns at once, so that the command
  writes its other outputs while they are drawn.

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

from qukf._cores import local_cores

__all__ = ["POOL_MAX_BYTES", "Drawing", "DrawingPool", "draw_all", "nbytes", "start_drawing"]

# The most data (bytes) that a DrawingPool's jobs may carry together: they are pickled in this
# process before they are sent, so a larger run's figures are drawn by workers forked at the
# drawing instead, which inherit the data without a copy.
POOL_MAX_BYTES = 48 * 2**20


def figure_workers(most: int) -> int:
    """The processes that draw a command's figures: ``most``, at most the cores this process may
    use (1: they are drawn in this process)."""
    return max(1, min(most, local_cores()))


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


def _call(job: Callable[[], Any]) -> Any:
    """Task of a :class:`DrawingPool`'s helper: run the (pickled) function; its result."""
    return job()


def _start_helper(parent_pid: int) -> None:
    """Initialiser of a :class:`DrawingPool`'s helper process: die with the parent
    (:func:`_die_with_parent`), and leave Ctrl-C to it (the parent shuts the pool; a helper
    interrupted in its imports would print a traceback of its own)."""
    import signal

    _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _fork_context() -> Any:
    """multiprocessing's 'fork' context, or None where a process may not fork workers here (no
    fork on this platform; a daemonic process, which may have no children)."""
    if multiprocessing.current_process().daemon:
        return None
    try:
        return multiprocessing.get_context("fork")
    except ValueError:
        return None


def _collect(pool: ProcessPoolExecutor, names: list[str]) -> set[str]:
    """Submit the inherited jobs ``names`` (of :data:`_JOBS`) to ``pool``, in that order, and wait
    for them; the names of those done.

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
            futures: dict[str, Future[None]] = {name: pool.submit(_run_job, name) for name in names}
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
            return _collect(pool, list(jobs))
    finally:
        gc.unfreeze()
        _JOBS = None


class DrawingPool:
    """A helper process forked *before* the work whose figures it will draw.

    A command that writes figures spends about half a second importing matplotlib (and
    drawing a first figure loads its fonts). Forked at the command's start, the helper does
    that once, on the machine's other core, while this process computes (``warm``: a function
    that imports the drawing modules and draws a throw-away figure). The figures given to
    :func:`draw_all` then reach it pickled, in one batch, and it forks ``workers`` processes
    that draw them in parallel, each inheriting the warm imports. The jobs should be functions
    that this process has imported (pickled by name) and that import the drawing modules
    themselves, so that this process never imports matplotlib. The files are the same as drawn
    in this process.

    ``first``, a picklable function of no arguments, runs in the helper before it warms up
    (a command's first step, reading its input, while this process loads its compiler); its
    result is :meth:`first_result`.

    With one core (``workers`` 1), without fork, or when the helper cannot start, the pool is
    empty (:attr:`started` False): :func:`draw_all` draws as it would without it, and
    :meth:`first_result` calls ``first`` here. Use it as a context manager around the work:
    leaving it shuts the helper down (it also dies with this process, and ignores Ctrl-C,
    which is this process's to handle).
    """

    def __init__(self, workers: int, warm: Callable[[], object] | None = None,
                 first: Callable[[], Any] | None = None) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._workers = workers
        self._first = first
        self._first_future: Future[Any] | None = None
        context = _fork_context() if workers > 1 else None
        if context is None:
            return
        try:
            self._pool = ProcessPoolExecutor(1, mp_context=context, initializer=_start_helper,
                                             initargs=(os.getpid(),))
            # The first task forks the helper; it runs its tasks in the order given.
            if first is not None:
                self._first_future = self._pool.submit(_call, first)
            if warm is not None or first is None:
                self._pool.submit(_call, warm if warm is not None else gc.collect)
        except (OSError, BrokenProcessPool) as exc:
            warnings.warn(f"the figures will be drawn in this process: could not start a helper ({exc})",
                          RuntimeWarning, stacklevel=2)
            self.close()

    @property
    def started(self) -> bool:
        """Whether the helper was started (and not yet shut down)."""
        return self._pool is not None

    def first_result(self) -> Any:
        """What ``first`` returned (in the helper, or here when the pool is empty or the helper
        died); an error it raised is raised here."""
        future, self._first_future = self._first_future, None
        first, self._first = self._first, None
        if first is None:
            raise RuntimeError("this DrawingPool was given no first task, or its result was taken")
        if future is not None:
            try:
                return future.result()
            except BrokenProcessPool:
                pass
        return first()

    def takes(self, payload_bytes: int) -> bool:
        """Whether the pool should draw jobs that carry ``payload_bytes`` together: it has
        started, and their pickle stays within :data:`POOL_MAX_BYTES`."""
        return self.started and payload_bytes <= POOL_MAX_BYTES

    def start(self, jobs: Mapping[str, Callable[[], object]]) -> Future[None] | None:
        """Send the (picklable) jobs to the helper, which starts drawing them at once; None when
        the pool is not :attr:`started` or could not take them. Wait with :meth:`finish`."""
        pool = self._pool
        if pool is None:
            return None
        try:
            # In the helper, draw_all forks the processes that draw: they inherit its imports, its
            # loaded fonts and the jobs' (unpickled) data.
            return pool.submit(draw_all, dict(jobs), self._workers)
        except (OSError, BrokenProcessPool, RuntimeError) as exc:
            warnings.warn(f"drawing the figures in this process: the helper is gone ({exc})",
                          RuntimeWarning, stacklevel=3)
            return None

    def finish(self, drawing: Future[None] | None) -> bool:
        """Wait for the jobs sent by :meth:`start` (``drawing``); whether the helper drew them
        all: False when it died or never had them (a warning is issued if it died, and the
        caller draws them). An error raised by a job is raised here, with a note naming the job."""
        if drawing is None:
            return False
        try:
            drawing.result()
        except BrokenProcessPool as exc:
            warnings.warn(f"drawing the figures in this process: the helper died ({exc})",
                          RuntimeWarning, stacklevel=3)
            return False
        except BaseException:
            self.close(wait=False)
            raise
        return True

    def draw(self, jobs: Mapping[str, Callable[[], object]]) -> set[str]:
        """Draw the (picklable) jobs in the helper's processes and wait (:meth:`start`, then
        :meth:`finish`); the names of those done; none when the pool is not :attr:`started`."""
        return set(jobs) if self.finish(self.start(jobs)) else set()

    def close(self, wait: bool = True) -> None:
        """Shut the helper down: idle, it exits at once. With ``wait`` a helper still busy (warming
        up) is waited for; without (an error ends the command), it is terminated, so that a bad
        input's one line is not followed by a second of matplotlib's import."""
        pool = self._pool
        if pool is None:
            return
        self._pool = None
        self._first_future = None
        # concurrent.futures keeps its processes in a private mapping; without it (another
        # Python) the helper ends when it finds the pool shut, as with ``wait``.
        workers = [] if wait else list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=wait, cancel_futures=True)
        for proc in workers:
            proc.terminate()

    def __enter__(self) -> DrawingPool:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        # On an error (a bad log, Ctrl-C) the command ends at once: a helper that may still be
        # importing matplotlib is terminated, not waited for.
        self.close(wait=exc_type is None)


class Drawing:
    """Figures being drawn (:func:`start_drawing`): :meth:`finish` waits for them, and draws here
    whatever the helper could not."""

    def __init__(self, jobs: Mapping[str, Callable[[], object]], workers: int, pool: DrawingPool | None) -> None:
        self._jobs = jobs
        self._workers = workers
        self._pool = pool if pool is not None and pool.started else None
        self._future = self._pool.start(jobs) if self._pool is not None else None

    def finish(self) -> None:
        """Wait for the figures; draw here (or in processes forked now) those not drawn."""
        if self._pool is not None:
            done = set(self._jobs) if self._pool.finish(self._future) else set()
        else:
            jobs, workers = self._jobs, self._workers
            done = _draw_forked(jobs, workers) if workers > 1 and len(jobs) > 1 else set()
        for name, job in self._jobs.items():
            if name not in done:
                try:
                    job()
                except BaseException as exc:
                    exc.add_note(f"(while drawing {name})")
                    raise


def start_drawing(jobs: Mapping[str, Callable[[], object]], workers: int, pool: DrawingPool | None = None) -> Drawing:
    """Start drawing ``jobs`` (name -> a function that writes one figure) in ``pool``'s helper
    when it has started (the jobs are then pickled to it), so that this process may write its
    other outputs meanwhile; :meth:`Drawing.finish` waits (and, without a pool, draws them in
    ``workers`` processes forked then, or here)."""
    return Drawing(jobs, workers, pool)


def draw_all(jobs: Mapping[str, Callable[[], object]], workers: int, pool: DrawingPool | None = None) -> None:
    """Run every drawing job of ``jobs`` (name -> a function that writes one figure): in
    ``pool``'s helper when it has started (the jobs are then pickled to it), else in ``workers``
    processes forked now when ``workers > 1`` (the costliest jobs should come first, so that
    the workers finish at about the same time), and whatever they left in this one."""
    start_drawing(jobs, workers, pool).finish()
