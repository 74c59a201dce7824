"""The report's figures and tables as files, for papers.

``rrbench report RUN_DIR --figures DIR --format svg`` writes every figure with
:func:`save_figures` (png, svg or pdf; the animations as standalone SVG only), and
``--tables DIR`` the summary as CSV and Markdown with :func:`save_tables`.
"""

from __future__ import annotations

from pathlib import Path

from rrbench.errors import OptionError
from rrbench.report import encoding
from rrbench.report.contents import iter_figures
from rrbench.report.html import cell_text, shown_columns, task_unit_heading
from rrbench.report.load import Run, load_run

#: Formats of ``--figures`` files.
FIGURE_FORMATS = ("png", "svg", "pdf")

#: Resolution of figure files written by save_figures [dots per inch].
FILE_DPI = 200


def save_figures(run_dir: Path, directory: Path, fmt: str = "png") -> list[Path]:
    """Save the report's figures as files ``directory/NAME.FMT`` (png, svg or pdf).

    The animations are written only as SVG (animated, standalone), the one format
    that can carry them. A bad ``fmt`` raises ConfigError naming ``--format``.
    """
    fmt = str(fmt).lower().lstrip(".")
    if fmt not in FIGURE_FORMATS:
        raise OptionError("--format", f"unknown figure format {fmt!r}", FIGURE_FORMATS)
    run = load_run(run_dir)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for _, figure in iter_figures(run):
        if figure.svg is not None:
            if fmt == "svg":
                path = directory / f"{figure.name}.svg"
                # Rebuilt standalone: the inline form has no namespaces.
                path.write_text(_standalone_svg(figure.svg), encoding="utf-8")
                written.append(path)
            continue
        path = directory / f"{figure.name}.{fmt}"
        try:
            figure.figure.savefig(path, format=fmt, dpi=FILE_DPI)
        finally:
            encoding.close(figure.figure)
        written.append(path)
    return written


def _standalone_svg(inline: str) -> str:
    text = inline
    if 'xmlns="http://www.w3.org/2000/svg"' not in text.split(">", 1)[0]:
        text = text.replace("<svg ", '<svg xmlns="http://www.w3.org/2000/svg" ', 1)
    return '<?xml version="1.0" encoding="utf-8" standalone="no"?>\n' + text + "\n"


def markdown_table(run: Run) -> str:
    """The summary as a GitHub-flavoured Markdown table (the report's columns)."""
    task_unit = task_unit_heading(run)
    columns = shown_columns(run)

    def cell(text: str) -> str:
        return text.replace("|", "\\|").replace("\n", " ")

    lines = [
        "| " + " | ".join(cell(h.format(task=task_unit)) for _, h, _ in columns) + " |",
        "|" + "|".join("---" if rule is None else "---:" for _, _, rule in columns) + "|",
    ]
    for _, row in run.summary.iterrows():
        lines.append("| " + " | ".join(cell(cell_text(row, c)) for c, _, _ in columns) + " |")
    return "\n".join(lines) + "\n"


def save_tables(run_dir: Path, directory: Path) -> list[Path]:
    """Write the summary as ``directory/summary.csv`` (every column) and ``summary.md``."""
    run = load_run(run_dir)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = directory / "summary.csv", directory / "summary.md"
    run.summary.to_csv(csv_path, index=False)
    md_path.write_text(markdown_table(run), encoding="utf-8")
    return [csv_path, md_path]
