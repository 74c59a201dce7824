"""The report's figure style, shared by the matplotlib figures (:mod:`rrbench.report.figures`)
and the light SVG charts (:mod:`rrbench.report.charts`): figure canvases, margins in
inches, legends, and the one robust-axis rule of every comparison figure.

A leaf of the report room: it imports neither of them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: Resolution of the raster figures [dots per inch].
DPI = 100


def new_figure(width: float, height: float, layout: str | None = "constrained") -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def grid_margins(
    fig: Figure,
    nrows: int,
    ncols: int,
    left: float,
    right: float,
    bottom: float,
    top: float,
    wgap: float,
    hgap: float,
) -> None:
    """Place a grid of subplots with margins and gaps given in inches (cheaper than a
    layout engine for figures with many axes)."""
    width, height = fig.get_size_inches()
    axes_w = (width - left - right - (ncols - 1) * wgap) / ncols
    axes_h = (height - top - bottom - (nrows - 1) * hgap) / nrows
    fig.subplots_adjust(
        left=left / width,
        right=1 - right / width,
        bottom=bottom / height,
        top=1 - top / height,
        wspace=wgap / axes_w,
        hspace=hgap / axes_h,
    )


def no_minor_ticks(ax: Axes) -> None:
    """Drop minor ticks: on log axes over many decades they cost more to draw than all
    else in the figure, and the grid follows the major ticks anyway."""
    from matplotlib.ticker import NullLocator

    ax.xaxis.set_minor_locator(NullLocator())
    ax.yaxis.set_minor_locator(NullLocator())


def legend_above(ax: Axes, ncols: int = 2) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(
            loc="lower left",
            bbox_to_anchor=(0.0, 1.01),
            ncols=ncols,
            frameon=False,
            fontsize="small",
            borderaxespad=0.0,
        )


#: Tukey's fence factor of :func:`robust_limits`: values beyond k IQR of the quartiles are
#: outliers (k = 3: Tukey's "far out").
FENCE = 3.0
#: Marker colour and note of values drawn clipped at an axis edge.
CLIP_COLOUR = "#c0392b"


def robust_limits(
    values: Sequence[np.ndarray] | np.ndarray,
    include: Sequence[float] = (),
    pad: float = 0.05,
) -> tuple[float, float]:
    """Axis limits that a few wild values cannot decide: the range of the finite values,
    cut at Tukey's fences [Q1 - k IQR, Q3 + k IQR] (k = :data:`FENCE`, quartiles of all
    values pooled), widened to hold ``include`` (e.g. 0 for bars, joint limits) and
    padded by ``pad`` of the span. The one rule of every comparison figure: pass only
    the values of the scenarios that ran to the end (a diverged one must not decide
    the axes of the others) and mark what falls outside with
    :func:`rrbench.report.figures.mark_clipped`.
    """
    if isinstance(values, np.ndarray):
        values = [values]
    pooled = [np.asarray(v, dtype=float).ravel() for v in values]
    data = np.concatenate(pooled) if pooled else np.zeros(0)
    data = data[np.isfinite(data)]
    extra = [float(v) for v in include if math.isfinite(float(v))]
    if data.size == 0 and not extra:
        return (0.0, 1.0)
    if data.size:
        q1, q3 = np.percentile(data, [25.0, 75.0])
        iqr = q3 - q1
        lo = max(float(data.min()), q1 - FENCE * iqr)
        hi = min(float(data.max()), q3 + FENCE * iqr)
    else:
        lo = hi = extra[0]
    lo, hi = min([lo, *extra]), max([hi, *extra])
    span = hi - lo
    if not span > 0:
        span = max(abs(hi), 1.0) * 0.1
    return (lo - pad * span, hi + pad * span)
