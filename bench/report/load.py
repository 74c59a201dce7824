"""Reading a run directory into what the report needs.

:func:`load_run` reads a run directory written by :func:`rrbench.run.runner.run` (config.toml,
resolved.json, environment.json, summary.parquet, steps.parquet; or, for a run that was
interrupted, the per-scenario files under ``scenarios/``, the scenarios without a result
listed in :attr:`Run.missing`) into a :class:`Run`: the summary, each scenario's steps,
the metadata, each scenario's recorded motion (:meth:`Run.motion`), and the plugins the
figures ask about (:meth:`Run.model`, for runs recorded before motions were, which keeps
the reason of a model that no longer loads; :func:`objective_units`). :func:`problem_groups`
groups the scenarios that solved the same problem.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rrbench.core import STOPPED, Status
from rrbench.errors import RunDirectoryError
from rrbench.report import figures as figs

if TYPE_CHECKING:
    import pandas as pd

    from rrbench.manipulator import Manipulator
    from rrbench.report.mechanism import Motion


#: Statuses never starred nor put on a Pareto front: stopped early, or with an infeasible
#: step (rrbench.run.metrics.grade); their numbers are not comparable with feasible runs'.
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

    motions: dict[str, Motion | None] = field(default_factory=dict)

    def motion(self, index: int) -> Motion | None:
        """The recorded motion of summary row ``index`` (``motions/KEY.json``,
        :mod:`rrbench.report.mechanism`); for a record written before motions were, made
        from its model here (seconds: the model's symbolic description); None when
        there is neither."""
        row = self.summary.iloc[index]
        label = str(row["scenario"])
        if label not in self.motions:
            from rrbench.report.mechanism import Motion, motion_record

            found = None
            key = row.get("key")
            if isinstance(key, str) and key:
                path = self.directory / "motions" / f"{key}.json"
                try:
                    found = Motion.from_json(json.loads(path.read_text(encoding="utf-8")))
                except (OSError, ValueError):
                    found = None
            steps = self.steps.get(label)
            if found is None and steps is not None and len(steps):
                model = self.model(str(row["manipulator"]))
                cols = [f"q_{n}" for n in model.joint_names] if model is not None else []
                if model is not None and all(c in steps for c in cols):
                    try:
                        q = steps[cols].to_numpy(dtype=float)
                        found = motion_record(model, q, steps["t"].to_numpy(dtype=float))
                    except Exception:  # a model that cannot draw this motion: none
                        found = None
            self.motions[label] = found
        return self.motions[label]

    def figure(
        self, name: str, title: str, caption: str, draw: Callable[[], Any], svg: bool = False
    ) -> figs.ReportFigure:
        """A report figure drawn by ``draw()``: a :class:`rrbench.report.charts.Chart`, or
        animated SVG text with ``svg`` (every figure is drawn anew, in milliseconds)."""
        drawn = draw()
        if svg:
            return figs.ReportFigure(name, title, caption, svg=drawn)
        return figs.ReportFigure(name, title, caption, drawn)

    def model(self, identity: str) -> Manipulator | None:
        """The manipulator of a scenario (None, with the reason kept, if it cannot load)."""
        if identity not in self.models:
            from rrbench.manipulator import MANIPULATORS

            try:
                self.models[identity] = MANIPULATORS.create(identity)
            except Exception as exc:  # a model removed since the run: draw without it
                self.models[identity] = None
                self.model_errors[identity] = f"{type(exc).__name__}: {exc}"
        return self.models[identity]


def _read_json(path: Path) -> dict[str, Any]:
    """The JSON object in ``path`` ({} if there is none); RunDirectoryError naming
    a file that is not UTF-8 JSON text or holds another value than an object."""
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}
    except UnicodeDecodeError as exc:
        raise RunDirectoryError(path, f"not UTF-8 text (byte {exc.start})") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise RunDirectoryError(path, f"not readable JSON ({exc})") from None
    if not isinstance(value, dict):
        raise RunDirectoryError(path, f"expected a JSON object, got a {type(value).__name__}")
    return value


def _read_text(path: Path) -> str:
    """The UTF-8 text of ``path`` ("" if there is none); RunDirectoryError naming a binary one."""
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return ""
    except UnicodeDecodeError as exc:
        raise RunDirectoryError(
            path, f"not UTF-8 text (byte {exc.start}); a config is a TOML text file"
        ) from None


def load_run(run_dir: Path) -> Run:
    """Read a run directory (:func:`rrbench.run.directory.read_run`: RRBenchError naming a bad
    file)."""

    from rrbench.run.directory import read_run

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
        config_text=_read_text(config_path),
        missing=missing,
    )
    run.colours = figs.method_colours([str(m) for m in summary.get("method", [])])
    return run


def objective_units(objective: str) -> str:
    """The units of an objective configuration's value, "" if it is not installed here."""
    from rrbench.objectives import OBJECTIVES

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
