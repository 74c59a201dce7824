"""Light charts written as SVG text with numpy and string formatting (no matplotlib).

Every figure of the report is one: drawn with matplotlib a figure costs a tenth of a
second or more, and a report of many scenarios minutes. A :class:`Chart` is a plain
description of panels (in a row or a grid) of points and lines, bars, bands and discs;
:meth:`Chart.svg` writes it in milliseconds and :meth:`Chart.savefig` draws the same
description with matplotlib for file export (PNG, PDF). Conventions are those of
rrbench.report.figures: units on every axis, a legend above the axes, values beyond a
robust axis drawn as triangles on its edge, edged in
:data:`rrbench.report.figures.CLIP_COLOUR`, with a note that counts them.

Geometry: :data:`PX_PER_INCH` SVG units per inch (the report's PNG resolution, so an
SVG chart shows at the size of its PNG neighbours); sizes given in points (line widths,
marker sizes, fonts, as matplotlib takes them) are converted at 1 pt = 1/72 in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: SVG units (CSS pixels) per inch: rrbench.report.figures.DPI.
PX_PER_INCH = 100
#: One point [px]: 1/72 in.
PT = PX_PER_INCH / 72.0
#: Font sizes [pt]: tick and axis labels (matplotlib's "medium"), legend and notes.
FONT_PT, SMALL_PT, NOTE_PT = 10.0, 8.33, 6.94
FONT_FAMILY = "DejaVu Sans, Verdana, Arial, sans-serif"
GRID_COLOUR = "#b0b0b0"
SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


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
        prefix = f"rr-{_ident(salt)}-axes" if salt else "rr-axes"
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


def nice_ticks(lo: float, hi: float, target: int = 6) -> np.ndarray:
    """About ``target`` round tick values (1, 2, 2.5 or 5 times a power of ten apart)
    within [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return np.array([lo]) if math.isfinite(lo) else np.zeros(0)
    raw = (hi - lo) / max(target, 1)
    magnitude = 10.0 ** math.floor(math.log10(raw))
    step = next(m * magnitude for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * magnitude >= raw)
    first = math.ceil(lo / step - 1e-9)
    last = math.floor(hi / step + 1e-9)
    return np.arange(first, last + 1) * step


def log_ticks(lo: float, hi: float, target: int = 7) -> np.ndarray:
    """Tick values of a log axis over [lo, hi] (both > 0): the decades (every few over a
    wide range), or 1, 2 and 5 times them where fewer than two decades fall inside (1 to
    9 times them within less than a decade)."""
    a, b = math.log10(lo), math.log10(hi)
    decades = np.arange(math.ceil(a - 1e-9), math.floor(b + 1e-9) + 1)
    if len(decades) >= 2:
        stride = max(1, math.ceil(len(decades) / target))
        return 10.0 ** decades[decades % stride == 0]
    base = np.arange(math.floor(a) - 1, math.ceil(b) + 1)
    for mantissas in ((1.0, 2.0, 5.0), tuple(range(1, 10))):
        ticks = (np.array(mantissas, dtype=float)[None, :] * 10.0 ** base[:, None]).ravel()
        ticks = ticks[(ticks >= lo * (1 - 1e-9)) & (ticks <= hi * (1 + 1e-9))]
        if len(ticks) >= 2:
            return ticks
    return np.array([lo, hi])


def tick_label(value: float, log: bool, step: float = 0.0) -> str:
    """The text of a tick: powers of ten as 10 with a superscript exponent on a log axis,
    else as many decimals as the tick spacing ``step`` needs."""
    if log:
        exponent = math.log10(value)
        mantissa = value / 10.0 ** math.floor(exponent + 1e-9)
        power = "10" + str(math.floor(exponent + 1e-9)).translate(SUPERSCRIPT)
        return power if abs(mantissa - 1.0) < 1e-6 else f"{mantissa:.2g}×{power}"
    if value == 0:
        return "0"
    if abs(value) >= 1e5 or abs(value) < 1e-4:
        return f"{value:.3g}"
    decimals = max(0, -math.floor(math.log10(step) + 1e-9)) if step > 0 else 3
    if step > 0 and abs(step / 10.0 ** math.floor(math.log10(step)) - 2.5) < 1e-9:
        decimals += 1
    return f"{value:.{decimals}f}"


class _Scale:
    """Data to pixels along one axis (linear or log), ``lim`` onto [p0, p1]."""

    def __init__(self, lim: tuple[float, float], log: bool, p0: float, p1: float) -> None:
        self.limits = lim
        lo, hi = (math.log10(v) for v in lim) if log else lim
        self.lo, self.span, self.log, self.p0, self.p1 = lo, (hi - lo) or 1.0, log, p0, p1

    def __call__(self, values: np.ndarray) -> np.ndarray:
        v = np.asarray(values, dtype=float)
        if self.log:
            with np.errstate(divide="ignore", invalid="ignore"):
                v = np.log10(v)
        return self.p0 + (v - self.lo) / self.span * (self.p1 - self.p0)


def _num(value: float) -> str:
    return f"{value:.1f}".rstrip("0").rstrip(".")


def _ident(text: str) -> str:
    """``text`` made safe as part of an XML id (letters, digits and hyphens)."""
    import re

    return re.sub(r"[^A-Za-z0-9-]", "-", text)


def _esc(text: str) -> str:
    import html

    return html.escape(text, quote=True)


def _text(x: float, y: float, text: str, attrs: str = "", size: float = FONT_PT * PT) -> str:
    """A ``<text>`` at (x, y) [px], its lines (``text`` split at line breaks) centred
    on ``y`` one above the other."""
    lines = text.split("\n")
    if len(lines) == 1:
        return f'<text x="{_num(x)}" y="{_num(y)}"{attrs}>{_esc(text)}</text>'
    first = y - (len(lines) - 1) * 0.6 * size
    spans = "".join(
        f'<tspan x="{_num(x)}" y="{_num(first + i * 1.2 * size)}">{_esc(line)}</tspan>'
        for i, line in enumerate(lines)
    )
    return f"<text{attrs}>{spans}</text>"


def _panel_svg(
    panel: Panel, box: tuple[float, float, float, float], clip_id: str, sx: _Scale, sy: _Scale
) -> str:
    x0, y0, x1, y1 = box
    xlim, ylim = sx.limits, sy.limits
    out = []
    tick = 3.5 * PT
    grid, marks, labels = [], [], []
    widest = 0.0  # of the y tick labels [px], estimated at 0.6 em a character
    for axis, scale, lim, log in (
        ("x", sx, xlim, panel.xlog),
        ("y", sy, ylim, panel.ylog),
    ):
        lo, hi = min(lim), max(lim)
        if axis == "y" and panel.yticks is not None:
            values = np.array([v for v, _ in panel.yticks], dtype=float)
            texts = [t for _, t in panel.yticks]
            size = SMALL_PT * PT
        else:
            values = log_ticks(lo, hi) if log else nice_ticks(lo, hi)
            step = float(np.min(np.diff(values))) if len(values) > 1 else 0.0
            texts = [tick_label(float(v), log, step) for v in values]
            size = FONT_PT * PT
        font = f' font-size="{size:.1f}"' if size != FONT_PT * PT else ""
        for text, p in zip(texts, scale(values), strict=True):
            on_grid = axis in panel.grid
            if axis == "x":
                if on_grid:
                    grid.append(f"M{_num(p)} {_num(y0)}V{_num(y1)}")
                marks.append(f"M{_num(p)} {_num(y1)}v{_num(tick)}")
                if panel.xticklabels:
                    labels.append(
                        _text(
                            p, y1 + tick + FONT_PT * PT, text, ' text-anchor="middle"' + font, size
                        )
                    )
            else:
                if on_grid:
                    grid.append(f"M{_num(x0)} {_num(p)}H{_num(x1)}")
                marks.append(f"M{_num(x0)} {_num(p)}h{_num(-tick)}")
                if not panel.yticklabels:
                    continue
                longest = max(len(line) for line in text.split("\n"))
                widest = max(widest, 0.6 * size * longest)
                labels.append(
                    _text(
                        x0 - tick - 2,
                        p,
                        text,
                        ' text-anchor="end" dominant-baseline="central"' + font,
                        size,
                    )
                )
    if grid:
        out.append(
            f'<path d="{"".join(grid)}" stroke="{GRID_COLOUR}" stroke-opacity="0.3" '
            f'stroke-width="{0.8 * PT:.2f}" fill="none"/>'
        )
    out.append(
        f'<clipPath id="{clip_id}"><rect x="{_num(x0)}" y="{_num(y0)}" '
        f'width="{_num(x1 - x0)}" height="{_num(y1 - y0)}"/></clipPath>'
    )
    clipped = [s for s in panel.series if s.clip]
    free = [s for s in panel.series if not s.clip]
    out.append(f'<g clip-path="url(#{clip_id})">')
    for band in panel.bands:
        top, bottom = sorted(float(v) for v in sy(np.array([band.hi, band.lo])))
        out.append(
            f'<rect x="{_num(x0)}" y="{_num(top)}" width="{_num(x1 - x0)}" '
            f'height="{_num(bottom - top)}" fill="{band.colour}"/>'
        )
    for c in panel.circles:
        cx, cy = float(sx(np.array([c.x]))[0]), float(sy(np.array([c.y]))[0])
        rx = abs(float(sx(np.array([c.x + c.r]))[0]) - cx)
        ry = abs(float(sy(np.array([c.y + c.r]))[0]) - cy)
        out.append(
            f'<ellipse cx="{_num(cx)}" cy="{_num(cy)}" rx="{_num(rx)}" ry="{_num(ry)}" '
            f'fill="{c.colour}" fill-opacity="{c.opacity:g}" stroke="{c.edge}" '
            f'stroke-width="{PT:.2f}"{_dash("--", 1.0)}/>'
        )
    out.extend(_bar_svg(b, sx, sy, panel, f"{clip_id}-hatch") for b in panel.bars)
    out.extend(_series_svg(s, sx, sy) for s in clipped)
    out.append("</g>")
    if any(b.hatched for b in panel.bars):
        out.append(
            f'<pattern id="{clip_id}-hatch" width="6" height="6" patternUnits="userSpaceOnUse" '
            'patternTransform="rotate(45)"><path d="M0 0V6" stroke="#333333" '
            'stroke-width="1"/></pattern>'
        )
    out.append(
        f'<rect x="{_num(x0)}" y="{_num(y0)}" width="{_num(x1 - x0)}" '
        f'height="{_num(y1 - y0)}" fill="none" stroke="#000000" stroke-width="{0.8 * PT:.2f}"/>'
    )
    out.append(
        f'<path d="{"".join(marks)}" stroke="#000000" stroke-width="{0.8 * PT:.2f}" fill="none"/>'
    )
    out.extend(_series_svg(s, sx, sy) for s in free)
    for bar in panel.bars:
        if bar.text:
            out.append(
                _text(
                    x0 + 4 * PT,
                    float(sy(np.array([bar.y]))[0]),
                    bar.text,
                    f' dominant-baseline="central" font-size="{SMALL_PT * PT:.1f}" fill="#111111"',
                    SMALL_PT * PT,
                )
            )
    out.append("".join(labels))
    out.append(
        f'<text x="{_num((x0 + x1) / 2)}" y="{_num(y1 + tick + 2.4 * FONT_PT * PT)}" '
        f'text-anchor="middle">{_esc(panel.xlabel)}</text>'
    )
    if panel.title:
        out.append(
            f'<text x="{_num((x0 + x1) / 2)}" y="{_num(y0 - 0.5 * FONT_PT * PT)}" '
            f'text-anchor="middle">{_esc(panel.title)}</text>'
        )
    if panel.ylabel:
        ylabel_x = x0 - tick - 2 - widest - 0.7 * FONT_PT * PT
        out.append(
            f'<text transform="translate({_num(ylabel_x)} {_num((y0 + y1) / 2)}) rotate(-90)" '
            f'text-anchor="middle">{_esc(panel.ylabel)}</text>'
        )
    if panel.note:
        from rrbench.report.style import CLIP_COLOUR

        where = f'y="{_num(y0 - 4)}"' if panel.note_above else f'y="{_num(y1 - 3)}"'
        size = SMALL_PT if panel.note_above else NOTE_PT
        out.append(
            f'<text x="{_num(x1 - 3)}" {where} text-anchor="end" '
            f'font-size="{size * PT:.1f}" fill="{CLIP_COLOUR}" stroke="#ffffff" '
            f'stroke-width="3" stroke-opacity="0.8" paint-order="stroke">'
            f"{_esc(panel.note)}</text>"
        )
    return "".join(out)


def _bar_svg(bar: Bar, sx: _Scale, sy: _Scale, panel: Panel, hatch_id: str) -> str:
    """A bar 0.8 high, from the origin (the left edge of a log axis) to its value."""
    if not math.isfinite(bar.value):
        return ""
    start = float(sx(np.array([panel.xlim[0] if panel.xlog else 0.0]))[0])
    end = float(sx(np.array([bar.value]))[0]) if not (panel.xlog and bar.value <= 0) else start
    top, bottom = (float(v) for v in sy(np.array([bar.y - 0.4, bar.y + 0.4])))
    x, w = min(start, end), abs(end - start)
    y, h = min(top, bottom), abs(bottom - top)
    rect = (
        f'<rect x="{_num(x)}" y="{_num(y)}" width="{_num(w)}" height="{_num(h)}" '
        f'fill="{bar.colour}" stroke="#333333" stroke-width="{0.6 * PT:.2f}"'
    )
    if not bar.hatched:
        return rect + "/>"
    return (
        rect.replace("<rect ", '<rect opacity="0.6" ', 1)
        + "/>"
        + f'<rect x="{_num(x)}" y="{_num(y)}" width="{_num(w)}" height="{_num(h)}" '
        f'fill="url(#{hatch_id})" opacity="0.6"/>'
    )


def _dash(line: str, width: float) -> str:
    pattern = {"--": (3.7, 1.6), ":": (1.0, 1.65), "-.": (6.4, 1.6, 1.0, 1.6)}.get(line)
    if not pattern:
        return ""
    return f' stroke-dasharray="{",".join(_num(v * width * PT) for v in pattern)}"'


def _coords(values: np.ndarray) -> list[str]:
    """Pixel coordinates as text, to 0.1 px: the floats rounded, then printed by ``str``
    (C speed; a chart of many points writes hundreds of thousands of them)."""
    return list(map(str, np.round(np.asarray(values, dtype=float), 1).tolist()))


def _polyline(px: np.ndarray, py: np.ndarray) -> str:
    """``M x0 y0 x1 y1 ...``: after a moveto, further pairs are linetos (SVG path syntax)."""
    flat = np.empty(2 * len(px))
    flat[0::2], flat[1::2] = px, py
    return "M" + " ".join(_coords(flat))


def _series_svg(s: Series, sx: _Scale, sy: _Scale) -> str:
    xy = s.all_points()
    if not len(xy):
        return ""
    with np.errstate(invalid="ignore"):
        px, py = sx(xy[:, 0]), sy(xy[:, 1])
    keep = np.isfinite(px) & np.isfinite(py)
    out = []
    opacity = f' opacity="{s.opacity:g}"' if s.opacity < 1 else ""
    if s.line and keep.sum() >= 2:
        if s.step:  # hold each value until the next x
            qx, qy = _coords(px[keep]), _coords(py[keep])
            d = f"M{qx[0]} {qy[0]}" + "".join(map("H{}V{}".format, qx[1:], qy[1:]))
        else:  # one sub-path per run of finite points
            edges = np.flatnonzero(np.diff(np.concatenate([[False], keep, [False]]).astype(int)))
            d = "".join(
                _polyline(px[i:j], py[i:j])
                for i, j in zip(edges[::2], edges[1::2], strict=True)
                if j - i >= 2
            )
        caps = ' stroke-linecap="round"' if s.round_caps else ""
        out.append(
            f'<path class="rr-line" d="{d}" fill="none" stroke="{s.colour}" '
            f'stroke-width="{s.width * PT:.2f}" stroke-linejoin="round"{caps}'
            f"{_dash(s.line, s.width)}{opacity}/>"
        )
    px, py = px[keep], py[keep]
    if s.marker:
        out.append(_markers_svg(s, px, py, opacity))
    return "".join(out)


def _at(px: np.ndarray, py: np.ndarray, dx: float, dy: float, then: str) -> str:
    """``M x y`` at each point offset by (dx, dy) [px], each followed by ``then``
    (relative commands: the same shape at every point)."""
    template = "M{} {}" + then.replace("{", "{{").replace("}", "}}")
    return "".join(map(template.format, _coords(px + dx), _coords(py + dy)))


def _markers_svg(s: Series, px: np.ndarray, py: np.ndarray, opacity: str) -> str:
    """Markers as one path: dots and discs as round-capped zero-length strokes, crosses
    as two strokes, triangles as filled outlines."""
    r = s.size * PT / 2
    cls = f'class="rr-marker" data-marker="{s.marker}"'
    if s.marker == "o" and s.hollow:  # rings in the edge colour
        arc = (
            f"a{_num(r)} {_num(r)} 0 1 0 {_num(2 * r)} 0a{_num(r)} {_num(r)} 0 1 0 {_num(-2 * r)} 0"
        )
        d = _at(px, py, -r, 0.0, arc)
        return (
            f'<path class="rr-marker" data-marker="ring" d="{d}" fill="none" '
            f'stroke="{s.edge or s.colour}" '
            f'stroke-width="{PT:.2f}"{opacity}/>'
        )
    if s.marker in (".", "o"):
        diameter = r + PT if s.marker == "." else 2 * r  # a point: half a disc, and its edge
        d = _at(px, py, 0.0, 0.0, "h0")
        edge = ""
        if s.edge:  # an edged disc: the edge colour underneath, one point wider
            edge = (
                f'<path d="{d}" stroke="{s.edge}" stroke-width="{diameter + 2 * PT:.2f}" '
                f'stroke-linecap="round" fill="none"{opacity}/>'
            )
        return edge + (
            f'<path {cls} d="{d}" stroke="{s.colour}" stroke-width="{diameter:.2f}" '
            f'stroke-linecap="round" fill="none"{opacity}/>'
        )
    side = _num(2 * r)
    if s.marker == "s":  # squares, edged in ``edge`` if given
        d = _at(px, py, -r, -r, f"h{side}v{side}h-{side}Z")
        edge = f' stroke="{s.edge}" stroke-width="{PT:.2f}"' if s.edge else ""
        return f'<path {cls} d="{d}" fill="{s.colour}"{edge}{opacity}/>'
    if s.marker == "x":
        d = _at(px, py, -r, -r, f"l{side} {side}m0 -{side}l-{side} {side}")
        return (
            f'<path {cls} d="{d}" stroke="{s.colour}" stroke-width="{max(1.0, s.width) * PT:.2f}" '
            f'fill="none"{opacity}/>'
        )
    # a triangle whose tip points the way the value went: (tip, base corner) offsets
    tip, corner = {
        "^": ((0, -r), (r, r)),
        "v": ((0, r), (r, -r)),
        ">": ((r, 0), (-r, r)),
        "<": ((-r, 0), (r, r)),
    }[s.marker]
    if s.marker in "<>":
        first, second = (corner[0], -corner[1]), corner
    else:
        first, second = (-corner[0], corner[1]), corner
    legs = (
        f"l{_num(first[0] - tip[0])} {_num(first[1] - tip[1])}"
        f"l{_num(second[0] - first[0])} {_num(second[1] - first[1])}Z"
    )
    d = _at(px, py, tip[0], tip[1], legs)
    edge = f' stroke="{s.edge}" stroke-width="{PT:.2f}"' if s.edge else ""
    return f'<path {cls} d="{d}" fill="{s.colour}"{edge}{opacity}/>'


def _legend_entry(s: Series, x: float, y: float, size: float) -> str:
    """One legend entry at (x, y) [px]: a swatch of ``s`` (a short line, or its marker)
    and its label, in font ``size`` [px]."""
    swatch = Series(
        np.array([x, x + 1.8 * size]) if s.line else np.array([x + 0.9 * size]),
        np.full(2 if s.line else 1, y),
        s.colour,
        s.marker if not s.line else "",
        s.line,
        s.size,
        s.width,
        s.edge,
        opacity=s.opacity,
        hollow=s.hollow,
    )
    ident = _Scale((0.0, 1.0), False, 0.0, 1.0)
    attrs = f' font-size="{size:.1f}" dominant-baseline="central"'
    return _series_svg(swatch, ident, ident) + _text(x + 2.4 * size, y, s.label, attrs, size)


def _legend_svg(panel: Panel, box: tuple[float, float, float, float], right: bool) -> str:
    """The labelled series of ``panel``: in rows of ``panel.legend_columns`` above ``box``
    (its axes), or with ``right`` in a column to the right of ``box`` (the last axes)."""
    entries = [s for s in panel.series if s.label]
    size = SMALL_PT * PT
    x0, y0, x1, _ = box
    out = []
    if right:
        y = y0 + 0.6 * size
        for s in entries:
            lines = s.label.count("\n") + 1
            out.append(
                _legend_entry(s, x1 + 0.15 * PX_PER_INCH, y + (lines - 1) * 0.6 * size, size)
            )
            y += (lines * 1.2 + 0.5) * size
    else:
        per_row = max(1, panel.legend_columns)
        rows = math.ceil(len(entries) / per_row)
        for i, s in enumerate(entries):
            x = x0 + (i % per_row) * (x1 - x0) / per_row + size
            y = y0 - 4 - (rows - 1 - i // per_row + 0.4) * 1.5 * size
            out.append(_legend_entry(s, x, y, size))
    return '<g class="rr-legend">' + "".join(out) + "</g>" if out else ""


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
