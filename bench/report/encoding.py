"""Encoding a figure for the page: a chart's SVG or a matplotlib figure's PNG as an
``<img>`` with its picture inline (a data URI), a matplotlib figure as SVG text.

The report embeds every figure, so that the page opens from disk with no network access.
"""

from __future__ import annotations

import io
import re
from typing import TYPE_CHECKING, Any

import numpy as np

from rrbench.report import charts

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def image_html(fig: Figure | charts.Chart, alt: str) -> str:
    """The ``<img>`` of a figure, its picture inline as a data URI: a PNG of a matplotlib
    figure (:func:`render_png`), the SVG of a :class:`rrbench.report.charts.Chart`. ``alt``
    is HTML-escaped text."""
    import base64

    if isinstance(fig, charts.Chart):
        data = base64.b64encode(fig.svg().encode("utf-8")).decode("ascii")
        return f'<img src="data:image/svg+xml;base64,{data}" alt="{alt}">'
    data = base64.b64encode(render_png(fig)).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{alt}">'


def render_png(fig: Figure, colours: int = 256) -> bytes:
    """The figure as a PNG with an adaptive palette of ``colours`` (about a third of the
    size of full colour; antialiased line art loses nothing visible)."""
    from PIL import Image

    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    image = Image.fromarray(rgba[..., :3].copy(), "RGB")
    # fast octree: a tenth of median cut's time, and smaller files on line art
    image = image.quantize(colors=colours, method=Image.Quantize.FASTOCTREE, dither=0)
    out = io.BytesIO()
    image.save(out, format="PNG")
    return out.getvalue()


_SVG_STRIP = (
    re.compile(r"<\?xml.*?\?>", re.S),
    re.compile(r"<!DOCTYPE.*?>", re.S),
    re.compile(r"<!--.*?-->", re.S),
    re.compile(r"<metadata>.*?</metadata>", re.S),
    re.compile(r"<style[^>]*>.*?</style>", re.S),
    re.compile(r'\s+xmlns(:\w+)?="[^"]*"'),
)


def render_svg(fig: Figure, inline: bool = False, salt: str = "rr") -> str:
    """The figure as SVG text (text kept as text). ``inline`` strips what HTML does not
    need and must not carry: the XML prologue, DOCTYPE, namespace URIs, metadata,
    comments and the global style sheet; ``xlink:href`` becomes ``href``. ``salt`` makes
    the element ids unique when several SVGs share one page (and keeps them reproducible)."""
    import matplotlib

    out = io.StringIO()
    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": salt}):
        fig.savefig(out, format="svg", metadata={"Date": None})
    text = out.getvalue()
    if inline:
        for pattern in _SVG_STRIP:
            text = pattern.sub("", text)
        text = text.replace("xlink:href=", "href=").strip()
    return text


def close(fig: Any) -> None:
    """Release a figure's memory (figures made here are not tracked by pyplot)."""
    if fig is not None:
        fig.clear()
