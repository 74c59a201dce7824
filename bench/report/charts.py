"""Light charts written as SVG text with numpy and string formatting (no matplotlib).

The figures drawn from the run's timings (the wall time of every step) change in every
run, so the figure cache cannot keep them: drawn with matplotlib they cost a tenth of a
second each, most of the report's time. A :class:`Chart` is a plain description of
panels of points and lines; :meth:`Chart.svg` writes it in about a millisecond and
:meth:`Chart.savefig` draws the same description with matplotlib for file export (PNG,
PDF). Conventions are those of bench.report.figures: units on every axis, a legend
above the axes, values beyond a robust axis drawn as triangles on its edge, edged in
:data:`bench.report.figures.CLIP_COLOUR`, with a note that counts them.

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

#: SVG units (CSS pixels) per inch: bench.report.figures.DPI.
PX_PER_INCH = 100
#: One point [px]: 1/72 in.
PT = PX_PER_INCH / 72.0
#: Font sizes [pt]: tick and axis labels (matplotlib's "medium"), legend and notes.
FONT_PT, SMALL_PT, NOTE_PT = 10.0, 8.33, 6.94
FONT_FAMILY = "DejaVu Sans, Verdana, Arial, sans-serif"
GRID_COLOUR = "#b0b0b0"
#: Marker kinds: filled dot and disc, cross, and the clip triangles (the way the value went).
MARKERS = (".", "o", "x", "^", "v")
SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


@dataclass
class Series:
    """Points (x, y) of one series: markers, a line through them, or both; NaN and
    infinite points are left out. ``size`` is the marker size [pt] (matplotlib's ``ms``),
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

    def points(self) -> np.ndarray:
        """The finite points, shape (n, 2)."""
        xy = np.column_stack([np.asarray(self.x, dtype=float), np.asarray(self.y, dtype=float)])
        return xy[np.all(np.isfinite(xy), axis=1)]


@dataclass
class Panel:
    """One set of axes: limits, scales, labels [with units], its series and a note
    written small in red in its lower right corner (the count of clipped values)."""

    xlabel: str
    ylabel: str
    xlim: tuple[float, float]
    ylim: tuple[float, float]
    xlog: bool = False
    ylog: bool = False
    series: list[Series] = field(default_factory=list)
    note: str = ""


@dataclass
class Chart:
    """A figure of ``panels`` side by side, ``width`` x ``height`` [in], with margins
    [in] (left, right, bottom, top, gap between panels) and a legend above the first
    panel of every labelled series."""

    width: float
    height: float
    panels: list[Panel]
    margins: tuple[float, float, float, float, float] = (0.8, 0.15, 0.5, 0.42, 0.8)
    title: str = ""

    def boxes(self) -> list[tuple[float, float, float, float]]:
        """Each panel's axes box (x0, y0, x1, y1) [px], y downwards."""
        left, right, bottom, top, gap = (m * PX_PER_INCH for m in self.margins)
        w, h = self.width * PX_PER_INCH, self.height * PX_PER_INCH
        n = len(self.panels)
        each = (w - left - right - (n - 1) * gap) / max(n, 1)
        return [
            (left + i * (each + gap), top, left + i * (each + gap) + each, h - bottom)
            for i in range(n)
        ]

    def svg(self, standalone: bool = False) -> str:
        """The chart as an SVG document (an XML prologue first with ``standalone``)."""
        w, h = self.width * PX_PER_INCH, self.height * PX_PER_INCH
        parts = [
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0f}" height="{h:.0f}" '
            f'viewBox="0 0 {w:.0f} {h:.0f}" font-family="{FONT_FAMILY}" '
            f'font-size="{FONT_PT * PT:.1f}">',
            f"<title>{_esc(self.title)}</title>" if self.title else "",
            f'<rect width="{w:.0f}" height="{h:.0f}" fill="#ffffff"/>',
        ]
        for i, (panel, box) in enumerate(zip(self.panels, self.boxes(), strict=True)):
            parts.append(_panel_svg(panel, box, f"rr-axes-{i}"))
        if self.panels:
            parts.append(_legend_svg(self.panels[0], self.boxes()[0]))
        parts.append("</svg>")
        text = "".join(parts)
        if standalone:
            return '<?xml version="1.0" encoding="utf-8" standalone="no"?>\n' + text + "\n"
        return text

    def matplotlib(self) -> Figure:
        """The same chart drawn by matplotlib (for PNG and PDF files)."""
        from bench.report import figures as figs

        fig = figs._new_figure(self.width, self.height, layout=None)
        axes = fig.subplots(1, len(self.panels), squeeze=False)[0]
        left, right, bottom, top, gap = self.margins
        figs._grid_margins(fig, 1, len(self.panels), left, right, bottom, top, gap, 0.0)
        for ax, panel in zip(axes, self.panels, strict=True):
            for s in panel.series:
                xy = s.points()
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
                ax.plot(xy[:, 0], xy[:, 1], **style)
            ax.set_xscale("log" if panel.xlog else "linear")
            ax.set_yscale("log" if panel.ylog else "linear")
            figs._no_minor_ticks(ax)
            ax.set_xlim(*panel.xlim)
            ax.set_ylim(*panel.ylim)
            ax.set_xlabel(panel.xlabel)
            ax.set_ylabel(panel.ylabel)
            ax.grid(True, which="major", alpha=0.3)
            if panel.note:
                _mpl_note(ax, panel.note)
        figs._legend_above(axes[0], ncols=2)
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


# -- axes ------------------------------------------------------------------------------


def nice_ticks(lo: float, hi: float, target: int = 6) -> np.ndarray:
    """About ``target`` round tick values (1, 2, 2.5 or 5 times a power of ten apart)
    within [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return np.array([lo]) if math.isfinite(lo) else np.zeros(0)
    raw = (hi - lo) / max(target - 1, 1)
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


def _esc(text: str) -> str:
    import html

    return html.escape(text, quote=True)


def _panel_svg(panel: Panel, box: tuple[float, float, float, float], clip_id: str) -> str:
    x0, y0, x1, y1 = box
    sx = _Scale(panel.xlim, panel.xlog, x0, x1)
    sy = _Scale(panel.ylim, panel.ylog, y1, y0)
    out = []
    tick = 3.5 * PT
    grid, marks, labels = [], [], []
    widest = 0.0  # of the y tick labels [px], estimated at 0.6 em a character
    for axis, scale, lim, log in (
        ("x", sx, panel.xlim, panel.xlog),
        ("y", sy, panel.ylim, panel.ylog),
    ):
        lo, hi = min(lim), max(lim)
        values = log_ticks(lo, hi) if log else nice_ticks(lo, hi)
        step = float(np.min(np.diff(values))) if len(values) > 1 else 0.0
        for v, p in zip(values, scale(values), strict=True):
            text = _esc(tick_label(float(v), log, step))
            if axis == "x":
                grid.append(f"M{_num(p)} {_num(y0)}V{_num(y1)}")
                marks.append(f"M{_num(p)} {_num(y1)}v{_num(tick)}")
                labels.append(
                    f'<text x="{_num(p)}" y="{_num(y1 + tick + FONT_PT * PT)}" '
                    f'text-anchor="middle">{text}</text>'
                )
            else:
                widest = max(widest, 0.6 * FONT_PT * PT * len(tick_label(float(v), log, step)))
                grid.append(f"M{_num(x0)} {_num(p)}H{_num(x1)}")
                marks.append(f"M{_num(x0)} {_num(p)}h{_num(-tick)}")
                labels.append(
                    f'<text x="{_num(x0 - tick - 2)}" y="{_num(p)}" text-anchor="end" '
                    f'dominant-baseline="central">{text}</text>'
                )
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
    out.extend(_series_svg(s, sx, sy) for s in clipped)
    out.append("</g>")
    out.append(
        f'<rect x="{_num(x0)}" y="{_num(y0)}" width="{_num(x1 - x0)}" '
        f'height="{_num(y1 - y0)}" fill="none" stroke="#000000" stroke-width="{0.8 * PT:.2f}"/>'
    )
    out.append(
        f'<path d="{"".join(marks)}" stroke="#000000" stroke-width="{0.8 * PT:.2f}" fill="none"/>'
    )
    out.extend(_series_svg(s, sx, sy) for s in free)
    out.append("".join(labels))
    out.append(
        f'<text x="{_num((x0 + x1) / 2)}" y="{_num(y1 + tick + 2.4 * FONT_PT * PT)}" '
        f'text-anchor="middle">{_esc(panel.xlabel)}</text>'
    )
    ylabel_x = x0 - tick - 2 - widest - 0.7 * FONT_PT * PT
    out.append(
        f'<text transform="translate({_num(ylabel_x)} {_num((y0 + y1) / 2)}) rotate(-90)" '
        f'text-anchor="middle">{_esc(panel.ylabel)}</text>'
    )
    if panel.note:
        from bench.report.figures import CLIP_COLOUR

        out.append(
            f'<text x="{_num(x1 - 3)}" y="{_num(y1 - 3)}" text-anchor="end" '
            f'font-size="{NOTE_PT * PT:.1f}" fill="{CLIP_COLOUR}" stroke="#ffffff" '
            f'stroke-width="3" stroke-opacity="0.8" paint-order="stroke">'
            f"{_esc(panel.note)}</text>"
        )
    return "".join(out)


def _dash(line: str, width: float) -> str:
    pattern = {"--": (3.7, 1.6), ":": (1.0, 1.65), "-.": (6.4, 1.6, 1.0, 1.6)}.get(line)
    if not pattern:
        return ""
    return f' stroke-dasharray="{",".join(_num(v * width * PT) for v in pattern)}"'


def _series_svg(s: Series, sx: _Scale, sy: _Scale) -> str:
    xy = s.points()
    if not len(xy):
        return ""
    px, py = sx(xy[:, 0]), sy(xy[:, 1])
    keep = np.isfinite(px) & np.isfinite(py)
    px, py = px[keep], py[keep]
    out = []
    opacity = f' opacity="{s.opacity:g}"' if s.opacity < 1 else ""
    if s.line and len(px) >= 2:
        d = "M" + "L".join(f"{_num(a)} {_num(b)}" for a, b in zip(px, py, strict=True))
        out.append(
            f'<path class="rr-line" d="{d}" fill="none" stroke="{s.colour}" '
            f'stroke-width="{s.width * PT:.2f}" stroke-linejoin="round"'
            f"{_dash(s.line, s.width)}{opacity}/>"
        )
    if s.marker:
        out.append(_markers_svg(s, px, py, opacity))
    return "".join(out)


def _markers_svg(s: Series, px: np.ndarray, py: np.ndarray, opacity: str) -> str:
    """Markers as one path: dots and discs as round-capped zero-length strokes, crosses
    as two strokes, triangles as filled outlines."""
    r = s.size * PT / 2
    pts = zip(px, py, strict=True)
    cls = f'class="rr-marker" data-marker="{s.marker}"'
    if s.marker in (".", "o"):
        diameter = r + PT if s.marker == "." else 2 * r  # a point: half a disc, and its edge
        d = "".join(f"M{_num(a)} {_num(b)}h0" for a, b in pts)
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
    if s.marker == "x":
        d = "".join(
            f"M{_num(a - r)} {_num(b - r)}l{_num(2 * r)} {_num(2 * r)}m0 -{_num(2 * r)}"
            f"l-{_num(2 * r)} {_num(2 * r)}"
            for a, b in pts
        )
        return (
            f'<path {cls} d="{d}" stroke="{s.colour}" stroke-width="{max(1.0, s.width) * PT:.2f}" '
            f'fill="none"{opacity}/>'
        )
    sign = -1.0 if s.marker == "^" else 1.0  # the tip points the way the value went
    d = "".join(
        f"M{_num(a)} {_num(b + sign * r)}L{_num(a - r)} {_num(b - sign * r)}"
        f"L{_num(a + r)} {_num(b - sign * r)}Z"
        for a, b in pts
    )
    edge = f' stroke="{s.edge}" stroke-width="{PT:.2f}"' if s.edge else ""
    return f'<path {cls} d="{d}" fill="{s.colour}"{edge}{opacity}/>'


def _legend_svg(panel: Panel, box: tuple[float, float, float, float]) -> str:
    """The labelled series of ``panel`` in a row above its axes (two per line)."""
    entries = [s for s in panel.series if s.label]
    if not entries:
        return ""
    x0, y0, x1, _ = box
    size = SMALL_PT * PT
    column = (x1 - x0) / 2
    rows = math.ceil(len(entries) / 2)
    out = []
    for i, s in enumerate(entries):
        x = x0 + (i % 2) * column + size
        y = y0 - 4 - (rows - 1 - i // 2) * 1.5 * size - 0.6 * size
        swatch = Series(
            np.array([x, x + 1.6 * size]) if s.line else np.array([x + 0.8 * size]),
            np.full(2 if s.line else 1, y),
            s.colour,
            s.marker,
            s.line,
            s.size,
            s.width,
            s.edge,
            opacity=s.opacity,
        )
        ident = _Scale((0.0, 1.0), False, 0.0, 1.0)
        out.append(_series_svg(swatch, ident, ident))
        out.append(
            f'<text x="{_num(x + 2.2 * size)}" y="{_num(y)}" font-size="{size:.1f}" '
            f'dominant-baseline="central">{_esc(s.label)}</text>'
        )
    return '<g class="rr-legend">' + "".join(out) + "</g>"


def _mpl_note(ax: object, text: str) -> None:
    from bench.report.figures import CLIP_COLOUR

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
    bench.report.figures.robust_limits of their logarithms, so that a few wild values
    do not decide the axis; padded by ``pad`` of the span in log units. (1e-3, 1) when
    there is no positive value."""
    from bench.report.figures import robust_limits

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
