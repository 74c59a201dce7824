"""A finished run's tables without the columns that are seconds of this machine.

Shared by the tests that compare two runs (executors, resume): everything else in
``summary.parquet`` and ``steps.parquet`` must be identical between them.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from rrbench.run.runner import TIMING_COLUMNS


def untimed(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` without :data:`~rrbench.run.runner.TIMING_COLUMNS` (those it has)."""
    return table.drop(columns=[c for c in TIMING_COLUMNS if c in table])


def untimed_tables(out: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The summary and step tables of the run directory ``out``, by :func:`untimed`."""
    summary = pd.read_parquet(out / "summary.parquet")
    steps = pd.read_parquet(out / "steps.parquet")
    return untimed(summary), untimed(steps)
