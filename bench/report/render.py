"""Drawing the report's figures into HTML fragments, section by section.

Every figure of the report is a light chart (:mod:`rrbench.report.charts`: SVG text written
with numpy in milliseconds, drawn from the columns it shows), so the report draws them
all anew every time, in this process: no figure cache, no drawing workers.
:func:`render_sections` returns every section's figures as HTML fragments: charts
embedded as base64 SVG images (:mod:`rrbench.report.encoding`), animations as inline SVG
players.
"""

from __future__ import annotations

import re

from rrbench.report import encoding
from rrbench.report import figures as figs
from rrbench.report.contents import section_figures, section_ids
from rrbench.report.html import esc
from rrbench.report.load import Run


def _figure_html(figure: figs.ReportFigure, anchor: str) -> str:
    body, kind = _figure_body(figure)
    return (
        f'<figure class="rr-figure {kind} {esc(figure.name.rsplit("-", 1)[-1])}" '
        f'id="{esc(anchor)}">{body}<figcaption><b>{esc(figure.title)}.</b> '
        f"{esc(figure.caption)}</figcaption></figure>"
    )


def _figure_body(figure: figs.ReportFigure) -> tuple[str, str]:
    """The embedded form of a figure (an ``<img>`` or an animation player) and its kind."""
    if figure.svg is not None:
        duration = re.search(r'dur="([0-9.eE+-]+)s"', figure.svg)
        seconds = float(duration.group(1)) if duration else 1.0
        svg = figure.svg.replace(' xmlns="http://www.w3.org/2000/svg"', "", 1)
        body = (
            f'<div class="rr-player" data-duration="{seconds:.6g}">{svg}'
            '<div class="controls"><button type="button">Pause</button>'
            f'<input type="range" min="0" max="{seconds:.6g}" step="any" value="0" '
            'aria-label="time"><output>t = 0.00 s</output></div></div>'
        )
        return body, "animation"
    return encoding.image_html(figure.figure, esc(figure.title)), "image"


def section_html(run: Run, section: str) -> list[str]:
    """The rendered figures of one section as HTML fragments (each figure freed once drawn)."""
    out = []
    for k, figure in enumerate(section_figures(run, section)):
        try:
            out.append(_figure_html(figure, f"{section}-fig-{k + 1}"))
        finally:
            encoding.close(figure.figure)
    return out


def render_sections(run: Run) -> dict[str, list[str]]:
    """Every section's figures as HTML fragments, by section id."""
    return {s: section_html(run, s) for s in section_ids(run)}
