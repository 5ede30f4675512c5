"""What the figures of ``qukf simulate`` and ``qukf replay`` draw with, kept cheap: drawing is
most of the cost of writing a run's outputs.

* plain :class:`~matplotlib.figure.Figure` objects on the Agg canvas (no pyplot, nothing to
  close: a figure is freed with its last reference);
* margins fixed in inches instead of measured by ``tight_layout`` (:func:`fixed_layout`);
* locators that return only the ticks inside the view (:func:`ticks`);
* time series through an M4 reduction at the axes' pixel width (:func:`line`);
* PNG compression level 1 (:data:`PNG_OPTIONS`);
* the figures of one output folder drawn in forked worker processes, one figure per task
  (:func:`draw_all`), when the machine has a second core; the files are the same either way;
* or by a helper forked at a command's start (:class:`DrawingPool`), which imports matplotlib
  while the command computes, and at the drawing forks the processes that draw.

This module knows nothing of drones or of results: it only draws what it is given.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from numpy.typing import NDArray

from qukf._figure_workers import DrawingPool, draw_all

__all__ = ["BINS_PER_PIXEL", "PNG_OPTIONS", "DrawingPool", "draw_all", "fixed_layout", "line", "m4", "new_figure",
           "ticks", "warm_up"]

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


def warm_up(dpi: float) -> None:
    """Draw and discard a small figure with text and a line at ``dpi`` (what a figure helper
    does while its command computes): it loads the fonts and the PNG writer."""
    import io

    fig = new_figure(1.0, 1.0, dpi)
    ax = fig.add_subplot()
    ax.plot([0.0, 1.0], [0.0, 1.0])
    ax.set_title("qukf", fontsize=9)
    fig.savefig(io.BytesIO(), format="png", **PNG_OPTIONS)
