"""The Python API, for notebooks and scripts: :func:`run` a benchmark, :func:`load` a
finished one; both give a :class:`BenchmarkRun` (its summary and steps as pandas
DataFrames, its directory, :meth:`BenchmarkRun.report`). ``rrbench run`` and
``rrbench show`` call the same two functions.

::

    import rrbench

    result = rrbench.run("bench/configs/ik.toml", out="runs/ik")
    result.summary[["method", "status", "max_task_error"]]
    result.report()                      # runs/ik/report.html
    again = rrbench.load("runs/ik")      # the same tables, read back

``rrbench.run`` is also the name of the package that runs a benchmark
(:mod:`rrbench.run`); calling that package calls :func:`run`. Nothing here is imported
by ``import rrbench``: numpy, pandas and the model layer load on the first call.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd

    from rrbench.run.config import RunConfig
    from rrbench.run.directory import RunTables


class BenchmarkRun:
    """The results of a run in the run directory ``directory``.

    ``summary`` has one row per scenario (the verdict's columns, README's Verdicts),
    ``steps`` one row per step of every scenario (column ``scenario`` its label); both
    are read from the directory the first time they are asked for, unless given.
    ``partial`` says that the run was interrupted, and ``missing`` lists the scenarios
    it has not finished.
    """

    def __init__(self, directory: str | Path, summary: pd.DataFrame | None = None) -> None:
        self.directory = Path(directory)
        self._summary = summary
        self._tables: RunTables | None = None
        self._heads: RunTables | None = None

    @property
    def tables(self) -> RunTables:
        """The run directory's tables (:func:`rrbench.run.directory.read_run`), read once."""
        if self._tables is None:
            from rrbench.run.directory import read_run

            self._tables = read_run(self.directory)
        return self._tables

    def _summaries(self) -> RunTables:
        """The tables as read for the summary alone: the step table's file is checked but
        none of its columns is read (a run of a million steps is not loaded to show its
        summary); the full tables once they were read."""
        if self._tables is not None:
            return self._tables
        if self._heads is None:
            from rrbench.run.directory import read_run

            self._heads = read_run(self.directory, step_columns=())
        return self._heads

    @property
    def summary(self) -> pd.DataFrame:
        """One row per scenario: its identity, status, reason and verdict metrics."""
        return self._summary if self._summary is not None else self._summaries().summary

    @property
    def steps(self) -> pd.DataFrame:
        """One row per step of every scenario: states, residuals, gaps and timings."""
        return self.tables.steps

    @property
    def partial(self) -> bool:
        """Whether the run was interrupted before every scenario finished."""
        return self._summary is None and self._summaries().partial

    @property
    def missing(self) -> list[str]:
        """The labels of the scenarios an interrupted run has not finished."""
        return [] if self._summary is not None else list(self._summaries().missing)

    def report(self, out: str | Path | None = None) -> Path:
        """Write the HTML report (default ``directory/report.html``); its path."""
        from rrbench.report import write_report

        return write_report(self.directory, None if out is None else Path(out))

    def __repr__(self) -> str:
        return f"<BenchmarkRun {self.directory}: {len(self.summary)} scenarios>"


def run(
    config_or_path: str | Path | RunConfig | Mapping[str, Any] | None = None,
    out: str | Path | None = None,
    **options: Any,
) -> BenchmarkRun:
    """Run a benchmark into the run directory ``out``; the :class:`BenchmarkRun`.

    ``config_or_path`` is a TOML config file, a parsed config (``RunConfig``), a mapping
    shaped like a config file (``{"grid": [{"manipulators": [...], ...}]}``), or None
    for the default benchmark. ``out`` defaults to ``reports/<config name>-<time>``.
    ``options`` are those of :func:`rrbench.run.runner.run`: ``force``, ``progress``,
    ``executor`` (default ``"inline"``: this process; ``"processes"`` is what
    ``rrbench run`` uses), ``workers``, ``scheduler``, ``timeout``, ``wait``, ``sandbox``
    (an unknown one is a ``TypeError``). Scenarios finished in ``out`` by an earlier run
    are kept unless ``force``. A bad config raises :class:`~rrbench.errors.ConfigError`,
    an unusable ``out`` :class:`~rrbench.errors.RunDirectoryError`.
    """
    from rrbench.run import runner
    from rrbench.run.config import DEFAULT_CONFIG, RunConfig, load_config, parse_config
    from rrbench.run.worker import import_plugin_modules

    import_plugin_modules()  # RRBENCH_PLUGIN_MODULES, as every command does
    config_text = options.pop("config_text", None)
    if isinstance(config_or_path, RunConfig):
        config = config_or_path
    elif isinstance(config_or_path, Mapping):
        config = parse_config(config_or_path, source="<mapping>")
    else:
        path = DEFAULT_CONFIG if config_or_path is None else Path(config_or_path)
        config = load_config(path)
        if config_text is None:
            config_text = path.read_text(encoding="utf-8")
    directory = Path(out) if out is not None else runner.default_run_dir(config)
    summary = runner.run(config, directory, config_text=config_text, **options)
    return BenchmarkRun(directory, summary)


def load(run_dir: str | Path) -> BenchmarkRun:
    """The :class:`BenchmarkRun` of the run directory ``run_dir``, finished or interrupted,
    its summary read now (the step table's columns when first asked for): a directory
    that is not a run, or a damaged file in it, raises
    :class:`~rrbench.errors.RunDirectoryError` naming it."""
    result = BenchmarkRun(run_dir)
    result._summaries()  # read now, so that a bad directory fails here
    return result
