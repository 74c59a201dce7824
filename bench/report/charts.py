"""Light charts written as SVG text with numpy and string formatting (no matplotlib).

Every figure of the report is one: drawn with matplotlib a figure costs a tenth of a
second or more, and a report of many scenarios minutes. A :class:`Chart` is a plain
description of panels (in a row or a grid) of points and lines, bars, bands and discs;
:meth:`Chart.svg` writes it in milliseconds and :meth:`Chart.savefig` draws the same
description with matplotlib for file export (PNG, PDF). Conventions are those of
rrbench.report.figures: units on every axis, a legend above the axes, values beyond a
robust axis drawn as triangles on its edge, edged in
:data:`rrbench.report.figures.CLIP_COLOUR`, with a note that counts them.

The SVG text is written by :mod:`rrbench.report.svg`, which also holds the geometry
(:data:`~rrbench.report.svg.PX_PER_INCH`, points) and the axes' ticks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rrbench.report.svg import (
    FONT_FAMILY,
    FONT_PT,
    PT,
    PX_PER_INCH,
    _esc,
    _legend_svg,
    _panel_svg,
    _Scale,
    ident,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass
class Series:
    """Points (x, y) of one series: markers, a line through them, or both; NaN and
    infinite points are left out, and break the line (as in matplotlib: one series can
    draw many segments). ``size`` is the marker size [pt] (matplotlib's ``ms``),
    ``width`` the line width [pt]; ``edge`` the marker's edge colour (default: none);
    ``clip`` False draws it outside the axes too (the clip triangles on the edge)."""

    x: np.ndarray
    y: np.ndarray
    colour: str
    marker: str = ""
    line: str = ""
    size: float = 3.5
    width: float = 1.0
    edge: str = ""
    label: str = ""
    opacity: float = 1.0
    clip: bool = True
    #: The line as steps (each value held until the next x: matplotlib's ``where="post"``).
    step: bool = False
    #: Markers as outlines in ``edge`` (rings), not filled.
    hollow: bool = False
    #: Round line ends (a link of a mechanism), not butt ones.
    round_caps: bool = False

    def points(self) -> np.ndarray:
        """The finite points, shape (n, 2)."""
        xy = self.all_points()
        return xy[np.all(np.isfinite(xy), axis=1)]

    def all_points(self) -> np.ndarray:
        """Every point, finite or not (a line breaks at the others), shape (n, 2)."""
        return np.column_stack([np.asarray(self.x, dtype=float), np.asarray(self.y, dtype=float)])


@dataclass
class Bar:
    """A horizontal bar at ``y`` from the axis origin (0, or the left edge of a log axis)
    to ``value``, in ``colour`` (hatched and faded when ``hatched``: a scenario stopped
    early); ``text`` is written over it, at the left of the axes."""

    y: float
    value: float
    colour: str
    hatched: bool = False
    text: str = ""


@dataclass
class Band:
    """A horizontal band of the axes from y = ``lo`` to ``hi`` (e.g. a range beyond a
    joint limit), filled in ``colour`` under everything else."""

    lo: float
    hi: float
    colour: str


@dataclass
class Circle:
    """A disc of radius ``r`` about (x, y) in data units (an obstacle's surface of
    influence), filled in ``colour`` at ``opacity``, edged dashed in ``edge``."""

    x: float
    y: float
    r: float
    colour: str
    edge: str = "#555555"
    opacity: float = 0.35


@dataclass
class Panel:
    """One set of axes: limits, scales, labels [with units], its series and bars, and a
    note written small in red (the count of clipped values) in its lower right corner,
    or above it on the right with ``note_above``. ``yticks``: (value, label) pairs that
    replace the numeric ticks of the y axis (the categories of a bar chart; labels may
    hold line breaks); ``grid``: the axes whose ticks get grid lines. ``title`` is written
    above the axes; ``equal`` gives both axes one scale (a length in the plane), the
    limits widened about their centres to fill the box; ``bands`` and ``circles`` are
    drawn under the series; ``legend_columns``: entries a row of the legend above."""

    xlabel: str
    ylabel: str
    xlim: tuple[float, float]
    ylim: tuple[float, float]
    xlog: bool = False
    ylog: bool = False
    series: list[Series] = field(default_factory=list)
    note: str = ""
    bars: list[Bar] = field(default_factory=list)
    yticks: list[tuple[float, str]] | None = None
    grid: str = "xy"
    note_above: bool = False
    title: str = ""
    equal: bool = False
    bands: list[Band] = field(default_factory=list)
    circles: list[Circle] = field(default_factory=list)
    legend_columns: int = 2
    #: Tick labels on each axis (False where a neighbour's shared axis labels it).
    xticklabels: bool = True
    yticklabels: bool = True


@dataclass
class Chart:
    """A figure of ``panels`` side by side (or in rows of ``columns``, ``row_gap`` [in]
    apart), ``width`` x ``height`` [in], with margins [in] (left, right, bottom, top, gap
    between panels) and above each panel a legend of its labelled series, or with
    ``legend="right"`` the first panel's in the right margin."""

    width: float
    height: float
    panels: list[Panel]
    margins: tuple[float, float, float, float, float] = (0.8, 0.15, 0.5, 0.42, 0.8)
    title: str = ""
    legend: str = "above"
    columns: int = 0
    row_gap: float = 0.5

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows, columns) of the panels."""
        n = max(len(self.panels), 1)
        cols = min(self.columns, n) if self.columns > 0 else n
        return math.ceil(n / cols), cols

    def boxes(self) -> list[tuple[float, float, float, float]]:
        """Each panel's axes box (x0, y0, x1, y1) [px], y downwards."""
        left, right, bottom, top, gap = (m * PX_PER_INCH for m in self.margins)
        w, h = self.width * PX_PER_INCH, self.height * PX_PER_INCH
        rows, cols = self.grid_shape
        vgap = self.row_gap * PX_PER_INCH
        each = (w - left - right - (cols - 1) * gap) / cols
        tall = (h - top - bottom - (rows - 1) * vgap) / rows
        out = []
        for i in range(len(self.panels)):
            r, c = divmod(i, cols)
            x0, y0 = left + c * (each + gap), top + r * (tall + vgap)
            out.append((x0, y0, x0 + each, y0 + tall))
        return out

    def limits(self, index: int) -> tuple[tuple[float, float], tuple[float, float]]:
        """The x and y limits panel ``index`` is drawn with: its own, or for an
        ``equal`` panel widened about their centres until one unit is as long on both
        axes (matplotlib's ``adjustable="datalim"``)."""
        panel = self.panels[index]
        if not panel.equal or panel.xlog or panel.ylog:
            return panel.xlim, panel.ylim
        x0, y0, x1, y1 = self.boxes()[index]
        (a, b), (c, d) = panel.xlim, panel.ylim
        per = max(abs(b - a) / max(x1 - x0, 1e-9), abs(d - c) / max(y1 - y0, 1e-9))
        half_x, half_y = per * (x1 - x0) / 2, per * (y1 - y0) / 2
        mx, my = (a + b) / 2, (c + d) / 2
        return (mx - half_x, mx + half_x), (my - half_y, my + half_y)

    def transform(self, index: int) -> tuple[_Scale, _Scale]:
        """The maps from data to pixels of panel ``index``'s x and y axes."""
        x0, y0, x1, y1 = self.boxes()[index]
        xlim, ylim = self.limits(index)
        panel = self.panels[index]
        return _Scale(xlim, panel.xlog, x0, x1), _Scale(ylim, panel.ylog, y1, y0)

    def svg(self, standalone: bool = False, extra: str = "", salt: str = "") -> str:
        """The chart as an SVG document (an XML prologue first with ``standalone``);
        ``extra`` (SVG elements, e.g. an animated group drawn with :meth:`transform`) is
        drawn over everything; ``salt`` prefixes the ids of clip paths and patterns, so
        that several charts on one page keep theirs apart."""
        w, h = self.width * PX_PER_INCH, self.height * PX_PER_INCH
        parts = [
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0f}" height="{h:.0f}" '
            f'viewBox="0 0 {w:.0f} {h:.0f}" font-family="{FONT_FAMILY}" '
            f'font-size="{FONT_PT * PT:.1f}">',
            f"<title>{_esc(self.title)}</title>" if self.title else "",
            f'<rect width="{w:.0f}" height="{h:.0f}" fill="#ffffff"/>',
        ]
        prefix = f"rr-{ident(salt)}-axes" if salt else "rr-axes"
        boxes = self.boxes()
        for i, (panel, box) in enumerate(zip(self.panels, boxes, strict=True)):
            parts.append(_panel_svg(panel, box, f"{prefix}-{i}", *self.transform(i)))
        if self.panels:
            if self.legend == "right":
                parts.append(_legend_svg(self.panels[0], boxes[-1], True))
            else:
                parts.extend(
                    _legend_svg(panel, box, False)
                    for panel, box in zip(self.panels, boxes, strict=True)
                )
        parts.append(extra)
        parts.append("</svg>")
        text = "".join(parts)
        if standalone:
            return '<?xml version="1.0" encoding="utf-8" standalone="no"?>\n' + text + "\n"
        return text

    def matplotlib(self) -> Figure:
        """The same chart drawn by matplotlib (for PNG and PDF files)."""
        from rrbench.report import style as look

        fig = look.new_figure(self.width, self.height, layout=None)
        rows, cols = self.grid_shape
        grid = fig.subplots(rows, cols, squeeze=False)
        axes = [grid[i // cols][i % cols] for i in range(rows * cols)]
        left, right, bottom, top, gap = self.margins
        look.grid_margins(fig, rows, cols, left, right, bottom, top, gap, self.row_gap)
        for ax in axes[len(self.panels) :]:
            ax.set_visible(False)
        for i, (ax, panel) in enumerate(zip(axes, self.panels, strict=False)):
            _mpl_panel(ax, panel)
            if self.legend != "right" and i > 0:
                look.legend_above(ax, ncols=panel.legend_columns)
        if self.legend == "right":
            handles, labels = axes[0].get_legend_handles_labels()
            if handles:
                fig.legend(
                    handles,
                    labels,
                    loc="upper left",
                    bbox_to_anchor=(1 - (right - 0.1) / self.width, 1 - top / self.height),
                    frameon=False,
                    fontsize="small",
                )
        else:
            look.legend_above(axes[0], ncols=self.panels[0].legend_columns)
        return fig

    def savefig(self, path: str | Path, format: str = "svg", dpi: float = PX_PER_INCH) -> None:
        """Write the chart to ``path``: its own SVG, or PNG/PDF drawn by matplotlib."""
        if format == "svg":
            Path(path).write_text(self.svg(standalone=True), encoding="utf-8")
            return
        fig = self.matplotlib()
        try:
            fig.savefig(path, format=format, dpi=dpi)
        finally:
            fig.clear()

    def clear(self) -> None:
        """Nothing to free (a chart holds its arrays only); as a matplotlib figure's."""


def _mpl_panel(ax: object, panel: Panel) -> None:
    """Draw ``panel`` on matplotlib axes ``ax``."""
    from rrbench.report import style as look

    ax.set_xscale("log" if panel.xlog else "linear")  # type: ignore[attr-defined]
    ax.set_yscale("log" if panel.ylog else "linear")  # type: ignore[attr-defined]
    for band in panel.bands:
        ax.axhspan(band.lo, band.hi, color=band.colour, lw=0)  # type: ignore[attr-defined]
    if panel.circles:
        from matplotlib.patches import Circle as Disc

        for c in panel.circles:
            ax.add_patch(  # type: ignore[attr-defined]
                Disc(
                    (c.x, c.y),
                    c.r,
                    facecolor=c.colour,
                    alpha=c.opacity,
                    edgecolor=c.edge,
                    ls="--",
                    lw=1.0,
                )
            )
    for bar in panel.bars:
        start = panel.xlim[0] if panel.xlog else 0.0
        (patch,) = ax.barh(  # type: ignore[attr-defined]
            [bar.y], [bar.value - start], left=start, color=bar.colour, edgecolor="#333333", lw=0.6
        )
        if bar.hatched:
            patch.set_hatch("///")
            patch.set_alpha(0.6)
        if bar.text:
            ax.annotate(  # type: ignore[attr-defined]
                bar.text,
                (0, bar.y),
                xycoords=("axes fraction", "data"),
                xytext=(4, 0),
                textcoords="offset points",
                va="center",
                fontsize="small",
                color="#111111",
            )
    for s in panel.series:
        xy = s.points() if s.step else s.all_points()
        style = {
            "color": s.colour,
            "marker": s.marker or None,
            "ls": s.line or "none",
            "ms": s.size,
            "lw": s.width,
            "alpha": s.opacity,
            "clip_on": s.clip,
            "label": s.label or None,
        }
        if s.edge:
            style.update(mec=s.edge, mew=1.0)
        if s.hollow:
            style.update(mfc="none")
        if s.round_caps:
            style.update(solid_capstyle="round")
        if s.step:
            ax.step(xy[:, 0], xy[:, 1], where="post", **style)  # type: ignore[attr-defined]
        else:
            ax.plot(xy[:, 0], xy[:, 1], **style)  # type: ignore[attr-defined]
    look.no_minor_ticks(ax)  # type: ignore[arg-type]
    ax.set_xlim(*panel.xlim)  # type: ignore[attr-defined]
    ax.set_ylim(*panel.ylim)  # type: ignore[attr-defined]
    if panel.yticks is not None:
        values = [v for v, _ in panel.yticks]
        ax.set_yticks(values, [t for _, t in panel.yticks], fontsize="small")  # type: ignore[attr-defined]
    for name, log in (("x", panel.xlog), ("y", panel.ylog)):
        if not log and not (name == "y" and panel.yticks is not None):
            ax.ticklabel_format(axis=name, useOffset=False)  # type: ignore[attr-defined]
    if panel.equal:
        ax.set_aspect("equal", adjustable="datalim")  # type: ignore[attr-defined]
    if not panel.xticklabels:
        ax.xaxis.set_tick_params(labelbottom=False)  # type: ignore[attr-defined]
    if not panel.yticklabels:
        ax.yaxis.set_tick_params(labelleft=False)  # type: ignore[attr-defined]
    if panel.title:
        ax.set_title(panel.title, fontsize="medium")  # type: ignore[attr-defined]
    ax.set_xlabel(panel.xlabel)  # type: ignore[attr-defined]
    ax.set_ylabel(panel.ylabel)  # type: ignore[attr-defined]
    if panel.grid:
        axis = "both" if panel.grid == "xy" else panel.grid
        ax.grid(True, which="major", axis=axis, alpha=0.3)  # type: ignore[attr-defined]
    if panel.note and panel.note_above:
        ax.set_title(panel.note, fontsize="small", color=look.CLIP_COLOUR, loc="right")  # type: ignore[attr-defined]
    elif panel.note:
        _mpl_note(ax, panel.note)


# -- axes ------------------------------------------------------------------------------


def auto_limits(
    values: Sequence[np.ndarray], log: bool = False, margin: float = 0.05
) -> tuple[float, float]:
    """The range of the finite ``values`` (positive ones on a log axis) widened by
    ``margin`` of its span on each side (in log units on a log axis), as matplotlib's
    autoscaling does; (0, 1), or (0.1, 10) on a log axis, without such a value."""
    pooled = np.concatenate([np.asarray(v, dtype=float).ravel() for v in values] or [np.zeros(0)])
    pooled = pooled[np.isfinite(pooled) & ((pooled > 0) if log else True)]
    if not pooled.size:
        return (0.1, 10.0) if log else (0.0, 1.0)
    lo, hi = float(pooled.min()), float(pooled.max())
    if log:
        lo, hi = math.log10(lo), math.log10(hi)
    span = hi - lo if hi > lo else 2.0 * (1.0 if log else max(abs(hi), 1.0))
    lo, hi = lo - margin * span, hi + margin * span
    return (10.0**lo, 10.0**hi) if log else (lo, hi)


def _mpl_note(ax: object, text: str) -> None:
    from rrbench.report.style import CLIP_COLOUR

    ax.text(  # type: ignore[attr-defined]
        0.99,
        0.01,
        text,
        transform=ax.transAxes,  # type: ignore[attr-defined]
        ha="right",
        va="bottom",
        fontsize="x-small",
        color=CLIP_COLOUR,
        bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.0},
    )


def robust_log_limits(
    values: Sequence[np.ndarray], decades: float = 4.0, pad: float = 0.05
) -> tuple[float, float]:
    """Limits of a log axis over the positive finite ``values``: all of them when they
    span at most ``decades`` decades (a log axis shows that much legibly), else
    rrbench.report.figures.robust_limits of their logarithms, so that a few wild values
    do not decide the axis; padded by ``pad`` of the span in log units. (1e-3, 1) when
    there is no positive value."""
    from rrbench.report.style import robust_limits

    logs = []
    for v in values:
        v = np.asarray(v, dtype=float)
        logs.append(np.log10(v[np.isfinite(v) & (v > 0)]))
    pooled = np.concatenate(logs) if logs else np.zeros(0)
    if not pooled.size:
        return (1e-3, 1.0)
    lo, hi = float(pooled.min()), float(pooled.max())
    if hi - lo > decades:
        lo, hi = robust_limits(logs, pad=0.0)
    span = hi - lo if hi > lo else 1.0
    return (10.0 ** (lo - pad * span), 10.0 ** (hi + pad * span))


def edge_markers(
    x: np.ndarray, y: np.ndarray, limits: tuple[float, float], colour: str, size: float = 7.0
) -> tuple[list[Series], int]:
    """Triangles on the edge of a y axis with ``limits`` for the points of (x, y) beyond
    it, pointing the way they went, in ``colour`` edged in
    :data:`rrbench.report.style.CLIP_COLOUR`; and how many there are."""
    from rrbench.report.style import CLIP_COLOUR

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    out, count = [], 0
    for edge, where, marker in ((limits[1], y > limits[1], "^"), (limits[0], y < limits[0], "v")):
        if where.any():
            count += int(where.sum())
            out.append(
                Series(
                    x[where],
                    np.full(int(where.sum()), edge),
                    colour,
                    marker,
                    size=size,
                    edge=CLIP_COLOUR,
                    clip=False,
                )
            )
    return out, count
