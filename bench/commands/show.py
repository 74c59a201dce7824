"""``rrbench show RUN_DIR``: the summary table of a run directory, finished or interrupted."""

from __future__ import annotations

import argparse
from pathlib import Path

from rrbench.core import inert
from rrbench.report.terminal import not_ok_summary, terminal_summary


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``rrbench show``."""
    p.add_argument("run_dir", type=Path)
    p.add_argument("--all-columns", action="store_true", help="every summary column")


def main(args: argparse.Namespace) -> int:
    """``rrbench show`` with the parsed ``args``; the exit status."""
    from rrbench import api

    result = api.load(args.run_dir)  # one line naming a damaged or missing file
    summary = result.summary
    if args.all_columns:  # every column, in blocks as wide as the terminal
        import shutil

        width = shutil.get_terminal_size((100, 24)).columns
        text = summary.to_string(index=False, line_width=width, max_colwidth=width // 3)
        print(inert(text))
    else:
        from rrbench.report.suites import terminal_tables

        print(terminal_summary(summary, reasons=False))
        print(terminal_tables(args.run_dir), end="")
        print(not_ok_summary(summary), end="")
    if result.partial:
        print(
            f"partial run (interrupted): {len(summary)} of {len(summary) + len(result.missing)} "
            "scenarios finished; run the config again into this directory to finish it"
        )
    return 0
