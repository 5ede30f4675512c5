"""What the figures of ``qukf simulate`` and ``qukf replay`` draw with, kept cheap: drawing is
most of the cost of writing a run's outputs.

* plain :class:`~matplotlib.figure.Figure` objects on the Agg canvas (no pyplot, nothing to
  close: a figure is freed with its last reference);
* margins fixed in inches instead of measured by ``tight_layout`` (:func:`fixed_layout`);
* locators that return only the ticks inside the view (:func:`ticks`);
* time series through an M4 reduction at the axes' pixel width (:func:`line`);
* PNG compression level 1 (:data:`PNG_OPTIONS`);
* the figures of one output folder drawn in forked worker processes, one figure per task
  (:func:`draw_all`), when the machine has a second core; the files are the same either way.

This module knows nothing of drones or of results: it only draws what it is given.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import warnings
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from numpy.typing import NDArray

Array = NDArray[np.float64]
# PNG compression: level 1 writes files about 10 % larger than the default 6, in 2/3 of the time.
PNG_OPTIONS: dict[str, Any] = {"pil_kwargs": {"compress_level": 1}}
# Time series are drawn through an M4 reduction (first, min, max and last sample of each of
# BINS_PER_PIXEL bins per pixel column of the axes): it keeps every extreme, so the lines look
# the same (only the dashes of a dashed line fall elsewhere) at a fraction of the vertices the
# rasteriser would stroke for every sample.
BINS_PER_PIXEL = 2


def new_figure(width: float, height: float, dpi: float) -> Figure:
    """A figure of ``width`` x ``height`` inches at ``dpi`` on the Agg canvas, outside pyplot's
    registry."""
    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def fixed_layout(fig: Figure, nrows: int, ncols: int, *, left: float, right: float, top: float, bottom: float,
                 wspace: float, hspace: float) -> None:
    """Margins and gaps fixed in inches: as readable as ``tight_layout`` for a grid of axes, but
    without measuring every tick label (which took about half of the drawing time)."""
    w, h = fig.get_size_inches()
    ax_w = (w - left - right - (ncols - 1) * wspace) / ncols
    ax_h = (h - top - bottom - (nrows - 1) * hspace) / nrows
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace / ax_w, hspace=hspace / ax_h)


class _VisibleTicks(MaxNLocator):
    """:class:`~matplotlib.ticker.MaxNLocator` returning only the ticks inside the view.

    matplotlib builds a ``Tick`` (the costliest artist) for every location a locator returns,
    also for the one or two beyond each end that it never draws; leaving those out changes
    nothing on the page.
    """

    def __call__(self) -> Any:
        locs = np.asarray(super().__call__())
        if self.axis is None or locs.size == 0:
            return locs
        lo, hi = sorted(self.axis.get_view_interval())
        tol = 1e-9 * (hi - lo)
        return locs[(locs >= lo - tol) & (locs <= hi + tol)]


def ticks(nbins: int | Literal["auto"] = "auto") -> MaxNLocator:
    """The default locator's ticks (``nbins``, steps 1, 2, 2.5, 5, 10), the visible ones only."""
    return _VisibleTicks(nbins=nbins, steps=[1, 2, 2.5, 5, 10])


def m4(t: Array, y: Array, bins: int) -> tuple[Array, Array]:
    """``(t, y)`` reduced to the first, lowest, highest and last sample of each of ``bins``
    equal runs of samples, in time order; unchanged if short or not all finite (gaps)."""
    n = len(y)
    per = -(-n // max(bins, 1))
    if per < 3 or not np.all(np.isfinite(y)):
        return t, y
    nb = -(-n // per)
    idx = np.minimum(np.arange(nb * per).reshape(nb, per), n - 1)
    runs = y[idx]
    rows = np.arange(nb)
    keep = np.sort(np.stack([idx[:, 0], idx[rows, runs.argmin(axis=1)], idx[rows, runs.argmax(axis=1)],
                             idx[:, -1]], axis=1), axis=1).ravel()
    keep = keep[np.r_[True, np.diff(keep) != 0]]
    return t[keep], y[keep]


def line(ax: Axes, t: Array, y: Array, style: Mapping[str, Any]) -> None:
    """Plot the time series ``y(t)`` on ``ax`` through :func:`m4` at the axes' pixel width."""
    ax.plot(*m4(t, y, int(BINS_PER_PIXEL * ax.bbox.width)), **style)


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


def _draw_forked(jobs: Mapping[str, Callable[[], object]], workers: int) -> set[str]:
    """Run the jobs in ``workers`` forked processes, in the order given; the names of those done.

    An error raised by a job is raised here, unchanged, with a note naming the job (and the
    worker's traceback as its cause). If the pool itself fails (no 'fork' start method, a fork
    refused, a worker killed), a warning is issued and the jobs not yet done are left to the
    caller.
    """
    global _JOBS
    if multiprocessing.current_process().daemon:  # a daemonic process may not have children
        return set()
    try:
        context = multiprocessing.get_context("fork")
    except ValueError:  # no fork on this platform
        return set()
    done: set[str] = set()
    _JOBS = jobs
    # Objects that exist now are left alone by the workers' garbage collector, which would
    # otherwise touch (and so copy) every page of the inherited heap: ~0.1 s of a 0.9 s draw.
    gc.freeze()
    try:
        with ProcessPoolExecutor(workers, mp_context=context, initializer=_die_with_parent,
                                 initargs=(os.getpid(),)) as pool:
            try:
                with warnings.catch_warnings():
                    # Python >= 3.12 warns when a process with threads forks (here: tqdm's
                    # monitor). The workers only draw: they take no lock such a thread may hold.
                    warnings.filterwarnings("ignore", message=".*fork.*", category=DeprecationWarning)
                    futures: dict[str, Future[None]] = {name: pool.submit(_run_job, name) for name in jobs}
            except (OSError, BrokenProcessPool) as exc:
                warnings.warn(f"drawing the figures in this process: could not start workers ({exc})",
                              RuntimeWarning, stacklevel=3)
                return done
            for name in jobs:
                try:
                    futures[name].result()
                except BrokenProcessPool as exc:
                    warnings.warn(f"drawing the rest of the figures in this process: a worker died ({exc})",
                                  RuntimeWarning, stacklevel=3)
                    return done
                except BaseException as exc:
                    pool.shutdown(wait=True, cancel_futures=True)
                    exc.add_note(f"(while drawing {name} in a worker process)")
                    raise
                done.add(name)
    finally:
        gc.unfreeze()
        _JOBS = None
    return done


def draw_all(jobs: Mapping[str, Callable[[], object]], workers: int) -> None:
    """Run every drawing job of ``jobs`` (name -> a function that writes one figure), in
    ``workers`` forked processes when ``workers > 1`` (the costliest jobs should come first, so
    that the workers finish at about the same time), and whatever they left in this one."""
    done = _draw_forked(jobs, workers) if workers > 1 and len(jobs) > 1 else set()
    for name, job in jobs.items():
        if name not in done:
            job()
