"""The SVG writing of the report's light charts (:mod:`rrbench.report.charts` holds what
a chart is): axes with round ticks, panels of points and lines, bars, bands and discs,
legends, all as SVG text written with numpy and string formatting.

Geometry: :data:`PX_PER_INCH` SVG units per inch (the report's PNG resolution, so an
SVG chart shows at the size of its PNG neighbours); sizes given in points (line widths,
marker sizes, fonts, as matplotlib takes them) are converted at 1 pt = 1/72 in. The
chart's parts are read by their fields only: this module never imports the charts.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rrbench.report.charts import Bar, Panel, Series

#: SVG units (CSS pixels) per inch: rrbench.report.figures.DPI.
PX_PER_INCH = 100
#: One point [px]: 1/72 in.
PT = PX_PER_INCH / 72.0
#: Font sizes [pt]: tick and axis labels (matplotlib's "medium"), legend and notes.
FONT_PT, SMALL_PT, NOTE_PT = 10.0, 8.33, 6.94
FONT_FAMILY = "DejaVu Sans, Verdana, Arial, sans-serif"
GRID_COLOUR = "#b0b0b0"
SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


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


def ident(text: str) -> str:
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


def coords(values: np.ndarray) -> list[str]:
    """Pixel coordinates as text, to 0.1 px: the floats rounded, then printed by ``str``
    (C speed; a chart of many points writes hundreds of thousands of them)."""
    return list(map(str, np.round(np.asarray(values, dtype=float), 1).tolist()))


def _polyline(px: np.ndarray, py: np.ndarray) -> str:
    """``M x0 y0 x1 y1 ...``: after a moveto, further pairs are linetos (SVG path syntax)."""
    flat = np.empty(2 * len(px))
    flat[0::2], flat[1::2] = px, py
    return "M" + " ".join(coords(flat))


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
            qx, qy = coords(px[keep]), coords(py[keep])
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
    return "".join(map(template.format, coords(px + dx), coords(py + dy)))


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
    swatch = dataclasses.replace(
        s,
        x=np.array([x, x + 1.8 * size]) if s.line else np.array([x + 0.9 * size]),
        y=np.full(2 if s.line else 1, y),
        marker=s.marker if not s.line else "",
        label="",
        clip=True,
        step=False,
        round_caps=False,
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
