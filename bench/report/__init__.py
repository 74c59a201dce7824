"""Reading a run: the self-contained HTML report, its figures, and run comparisons.

``rrbench report RUN_DIR [--out FILE] [--figures DIR --format svg] [--tables DIR]``
(:func:`main`) writes one HTML file that opens from disk in any browser without network
access (:func:`write_report`), and optionally the same figures and tables as files.
The report is built by:

- :mod:`rrbench.report.load`: reads a run directory (also a partial one) into a
  :class:`~rrbench.report.load.Run`, with the models and objectives its figures ask about.
- :mod:`rrbench.report.contents`: the report's sections and the figures each shows.
- :mod:`rrbench.report.render`: draws them into HTML fragments, in milliseconds each.
- :mod:`rrbench.report.html`: the page (metadata, summary table, what did not end ok, the
  sections), every text escaped; its style sheet and scripts are package data in ``assets/``.
- :mod:`rrbench.report.export`: the figures and tables as files (``--figures``, ``--tables``).
- :mod:`rrbench.report.figures`: the figures' visual vocabulary; they are drawn by
  :mod:`~rrbench.report.series`, :mod:`~rrbench.report.mechanism` and
  :mod:`~rrbench.report.comparison` (with :mod:`~rrbench.report.statistics`) as light charts
  (:mod:`~rrbench.report.charts`), embedded by :mod:`~rrbench.report.encoding`.

Beside it: :mod:`rrbench.report.thesis_figures`, :mod:`rrbench.report.accel_figures` (the
stand-ins for the thesis's figures and the acceleration study), :mod:`rrbench.report.suites`
(suite-level tables and figures) and :mod:`rrbench.report.compare` (``rrbench compare RUN_A
RUN_B``).

This module imports its parts when called, so that importing one of them (the figures, the
comparison) does not load the others.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

from rrbench.errors import OptionError

if TYPE_CHECKING:
    from rrbench.report.load import Run


def render_html(run: Run) -> str:
    """The whole report of ``run`` as one HTML document (its figures drawn by
    :func:`rrbench.report.render.render_sections`)."""
    from rrbench.report.html import page
    from rrbench.report.render import render_sections

    return page(run, render_sections(run))


def write_report(run_dir: Path, out: Path | None = None) -> Path:
    """Write the HTML report of ``run_dir`` (default ``run_dir/report.html``); its path."""
    from rrbench.files import refuse_link

    path = Path(out) if out is not None else Path(run_dir) / "report.html"
    refuse_link(path)  # a link is refused (one line), never written through
    for stale in path.parent.glob(f".{path.name}.*tmp"):
        refuse_link(stale)
    if path.is_dir():
        raise OptionError("--out", f"{path} is a directory; give the report's file name")
    from rrbench.report.load import load_run

    run = load_run(run_dir)
    text = render_html(run)
    path.parent.mkdir(parents=True, exist_ok=True)
    from rrbench.files import atomic_write

    atomic_write(path, text)  # a new temporary file, renamed: nothing written through a link
    return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``rrbench report``."""
    from rrbench.report.export import FIGURE_FORMATS

    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory")
    parser.add_argument("--out", type=Path, metavar="FILE", help="default: RUN_DIR/report.html")
    parser.add_argument(
        "--figures", type=Path, metavar="DIR", help="also save every figure as a file in DIR"
    )
    parser.add_argument(
        "--format",
        default=None,
        metavar="FMT",
        help=f"format of --figures files: {', '.join(FIGURE_FORMATS)} (default: png)",
    )
    parser.add_argument(
        "--tables", type=Path, metavar="DIR", help="also save the summary as CSV and Markdown"
    )


def main(args: argparse.Namespace) -> int:
    """``rrbench report``: write the report (and figures, tables); print what was written.

    User errors (not a run directory, a bad --format) raise RunDirectoryError or
    OptionError, which the CLI reports in one line with exit status 2.
    """
    from rrbench.report.export import FIGURE_FORMATS, save_figures, save_tables

    given = getattr(args, "format", None)
    if given is not None and getattr(args, "figures", None) is None:
        raise OptionError("--format", "applies to --figures files: give --figures DIR too")
    fmt = str(given or "png").lower()
    if getattr(args, "figures", None) is not None and fmt not in FIGURE_FORMATS:
        raise OptionError("--format", f"unknown figure format {fmt!r}", FIGURE_FORMATS)
    tic = time.perf_counter()
    path = write_report(args.run_dir, getattr(args, "out", None))
    size = path.stat().st_size
    print(f"report: {path} ({size / 1e6:.2f} MB, {time.perf_counter() - tic:.1f} s)")
    if getattr(args, "figures", None) is not None:
        files = save_figures(args.run_dir, args.figures, fmt)
        print(f"figures: {len(files)} files in {args.figures}")
    if getattr(args, "tables", None) is not None:
        files = save_tables(args.run_dir, args.tables)
        print("tables: " + ", ".join(str(f) for f in files))
    return 0
