"""Reading a run directory into what the report needs.

:func:`load_run` reads a run directory written by :func:`bench.run.runner.run` (config.toml,
resolved.json, environment.json, summary.parquet, steps.parquet; or, for a run that was
interrupted, the per-scenario files under ``scenarios/``, the scenarios without a result
listed in :attr:`Run.missing`) into a :class:`Run`: the summary, each scenario's steps,
the metadata, and the plugins the figures ask about (:meth:`Run.model`, which keeps the
reason of a model that no longer loads; :func:`objective_units`). :func:`problem_groups`
groups the scenarios that solved the same problem.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.core import STOPPED, Status
from bench.report import figures as figs

if TYPE_CHECKING:
    import pandas as pd

    from bench.manipulator import Manipulator
    from bench.report.render import FigureCache


#: Statuses never starred nor put on a Pareto front: stopped early, or with an infeasible
#: step (bench.run.metrics.grade); their numbers are not comparable with feasible runs'.
UNRANKED = (*STOPPED, Status.INFEASIBLE)
#: The columns that make a problem: its scenarios differ by method configuration and seed.
PROBLEM_KEYS = ("manipulator", "trajectory", "level", "objective")


@dataclass
class Run:
    """The tables and metadata of a run directory, with what the figures need."""

    directory: Path
    summary: pd.DataFrame
    steps: dict[str, pd.DataFrame]
    environment: dict[str, Any]
    resolved: dict[str, Any]
    config_text: str
    #: Scenarios of resolved.json without a result (an interrupted run): labels.
    missing: list[str] = field(default_factory=list)
    colours: dict[str, str] = field(default_factory=dict)
    models: dict[str, Manipulator | None] = field(default_factory=dict)
    model_errors: dict[str, str] = field(default_factory=dict)

    #: Where drawn figures are kept for reuse (None: draw every figure).
    cache: FigureCache | None = None
    #: While set, :meth:`figure` draws nothing (render_sections counts the misses).
    probe: bool = False
    hashes: dict[tuple[str, tuple[str, ...] | None], str] = field(default_factory=dict)

    def data_hash(self, scenario: str, columns: Sequence[str] | None = None) -> str:
        """A digest of one scenario's numbers: its steps and summary row without the
        timing columns (timings differ from run to run and are drawn anew every time; the
        rest is reproducible bit for bit, so an unchanged scenario's drawings can be
        reused). With ``columns``, only those columns of its steps (those a figure draws)."""
        key = (scenario, tuple(columns) if columns is not None else None)
        if key not in self.hashes:
            import hashlib

            from bench.run.runner import TIMING_COLUMNS

            digest = hashlib.sha256()
            frame = self.steps.get(scenario)
            rows = self.summary[self.summary["scenario"].astype(str) == scenario]
            if columns is not None:
                frame = frame[[c for c in columns if c in frame]] if frame is not None else None
                rows = None
            for table in (frame, rows):
                if table is None:
                    continue
                table = table.drop(columns=[c for c in TIMING_COLUMNS if c in table])
                table = table.reindex(sorted(map(str, table.columns)), axis=1)
                numbers = table.select_dtypes(include="number")
                others = table.drop(columns=list(numbers.columns))
                # numbers by their bytes, in one block; text and the rest by printed form
                digest.update("\x1f".join(numbers.columns).encode() + b"\0")
                digest.update(np.ascontiguousarray(numbers.to_numpy(dtype=float)).tobytes())
                digest.update("\x1f".join(others.columns).encode() + b"\0")
                for column in others.columns:  # (object arrays' bytes would be addresses)
                    digest.update("\x1f".join(map(str, others[column].tolist())).encode())
            self.hashes[key] = digest.hexdigest()
        return self.hashes[key]

    def figure(
        self,
        name: str,
        title: str,
        caption: str,
        data: object,
        draw: Callable[[], Any],
        svg: bool = False,
        light: bool = False,
    ) -> figs.ReportFigure:
        """A report figure drawn by ``draw()`` (a matplotlib figure, or SVG text with
        ``svg``), or its embedded form from the figure cache when the same code drew it
        from the same ``data`` before. A ``light`` figure (a chart drawn in milliseconds
        from the run's timings) is drawn every time and never cached."""
        if light:
            if self.probe:
                return figs.ReportFigure(name, title, caption, light=True)
            return figs.ReportFigure(name, title, caption, draw(), light=True)
        key = self.cache.key(name, data, self) if self.cache is not None else None
        body = self.cache.get(key) if key is not None and self.cache is not None else None
        if body is not None:
            return figs.ReportFigure(name, title, caption, embedded=body, key=key)
        if self.probe:  # counting what is not cached: draw nothing
            return figs.ReportFigure(name, title, caption, key=key)
        drawn = draw()
        if svg:
            return figs.ReportFigure(name, title, caption, svg=drawn, key=key)
        return figs.ReportFigure(name, title, caption, drawn, key=key)

    def model(self, identity: str) -> Manipulator | None:
        """The manipulator of a scenario (None, with the reason kept, if it cannot load)."""
        if identity not in self.models:
            from bench.manipulator import MANIPULATORS

            try:
                self.models[identity] = MANIPULATORS.create(identity)
            except Exception as exc:  # a model removed since the run: draw without it
                self.models[identity] = None
                self.model_errors[identity] = f"{type(exc).__name__}: {exc}"
        return self.models[identity]


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def load_run(run_dir: Path) -> Run:
    """Read a run directory (:func:`bench.run.runner.read_run`: RRBenchError naming a bad file)."""

    from bench.run.runner import read_run

    run_dir = Path(run_dir)
    tables = read_run(run_dir)  # one-line errors naming a damaged or missing file
    summary, steps_all, resolved, missing = (
        tables.summary,
        tables.steps,
        tables.resolved,
        tables.missing,
    )
    summary = summary.reset_index(drop=True)
    steps: dict[str, pd.DataFrame] = {}
    if len(steps_all) and "scenario" in steps_all:
        for label, frame in steps_all.groupby("scenario", sort=False):
            steps[str(label)] = frame.sort_values("step").reset_index(drop=True)
    config_path = run_dir / "config.toml"
    run = Run(
        directory=run_dir,
        summary=summary,
        steps=steps,
        environment=_read_json(run_dir / "environment.json"),
        resolved=resolved,
        config_text=config_path.read_text() if config_path.exists() else "",
        missing=missing,
    )
    run.colours = figs.method_colours([str(m) for m in summary.get("method", [])])
    return run


def objective_units(objective: str) -> str:
    """The units of an objective configuration's value, "" if it is not installed here."""
    from bench.objectives import OBJECTIVES

    try:
        return str(OBJECTIVES.class_of(objective).units)
    except Exception:
        return ""


def problem_groups(run: Run) -> list[tuple[dict[str, Any], list[int]]]:
    """Summary rows grouped by problem (manipulator, trajectory, level, objective),
    in order of first appearance; only problems with two scenarios or more."""
    groups: dict[tuple[str, ...], list[int]] = {}
    for i, row in run.summary.iterrows():
        groups.setdefault(tuple(str(row[k]) for k in PROBLEM_KEYS), []).append(int(i))
    return [
        (dict(zip(PROBLEM_KEYS, key, strict=True)), rows)
        for key, rows in groups.items()
        if len(rows) >= 2
    ]
