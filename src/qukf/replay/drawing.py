"""The drawing jobs of ``qukf replay``, apart from its numerics and from matplotlib: the
figures' helper (:func:`drawing_pool`) is forked before the command imports numba, and the
jobs it runs are functions of this module, pickled by name, which import the figures' module
(:mod:`qukf.replay.figures`, and so matplotlib) only where they run.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from qukf._figure_workers import DrawingPool, figure_workers

__all__ = ["FIGURES", "FIGURE_WORKERS", "draw_figure", "drawing_pool", "warm_figures"]

# Worker processes that draw the three figures (at most the number of cores; 1 draws here).
FIGURE_WORKERS = 2
# The figures (qukf.replay.figures), the costliest first: with two workers, one draws the first
# while the other draws the rest.
FIGURES = ("replay_innovations.png", "replay_wrench.png", "replay_path.png")


def warm_figures() -> None:
    """What a :func:`drawing_pool`'s helper does while the replay computes: import the figures'
    module (and so matplotlib) and draw a throw-away figure."""
    from qukf.replay.figures import warm_up

    warm_up()


def draw_figure(file: str, ts: Mapping[str, Any], info: Mapping[str, Any], path: Path) -> None:
    """Draw the figure ``file`` (one of :data:`FIGURES`) into ``path`` from the replay's results
    (``ts`` as ``timeseries.npz`` holds them, ``info`` as ``replay.json``): a job pickled by name
    to the helper, which imports the figures' module, so that the command need not."""
    from qukf.replay.figures import draw

    draw(file, ts, info, path)


def drawing_pool(figures: bool = True, first: Callable[[], Any] | None = None) -> DrawingPool:
    """The helper process that will draw a replay's figures (in :data:`FIGURE_WORKERS` processes,
    at most the cores), forked now, so that it imports matplotlib while the replay computes;
    give it to :func:`qukf.replay.outputs.write_outputs`, and leave it (a context manager) when
    done. ``first`` (a picklable function: reading the log) runs in it before that, its result
    :meth:`~qukf._figure_workers.DrawingPool.first_result`. Without ``figures`` the helper only
    runs ``first``; without either, the pool is empty."""
    if not figures and first is None:
        return DrawingPool(1)
    return DrawingPool(figure_workers(FIGURE_WORKERS), warm=warm_figures if figures else None, first=first)
