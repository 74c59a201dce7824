"""Benchmark configuration: a TOML file describing grids of scenarios.

A scenario is one manipulator, task trajectory, resolution level, objective,
method configuration and seed. A config lists grids; each grid is expanded as
the product of its lists, keeping the combinations where the objective is
defined at the level and the method supports it::

    [run]
    name = "default"       # run-directory prefix
    seeds = [0]            # every scenario runs once per seed
    timeout = 600          # per-scenario wall-time limit [s]

    [[grid]]
    manipulators = ["thesis-planar-4dof"]
    trajectories = ["thesis-trajectory-1"]
    levels = ["position", "velocity", "acceleration"]
    objectives = ["potential", "kinetic", "power"]
    methods = ["slsqp", "slsqp[ftol=1e-12]"]
    timeout = 120          # optional: overrides [run] timeout for this grid
    tolerances = {task = 1e-5}  # optional: feasibility tolerances (rrbench.run.metrics.Tolerances)

Every name may carry parameters (``circle[radius=0.3]``); a bad key, value or
name is reported with the key it came from and the accepted values. A trajectory
``suite:NAME`` stands for the named suite's trajectories on each manipulator of
the grid (:mod:`rrbench.suites`).
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from rrbench.core import LEVELS
from rrbench.errors import ConfigError, RRBenchError, UnknownPluginError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

RUN_KEYS = ("name", "seeds", "timeout", "description", "figures")
#: Extra figure sets a config may ask for at the end of its run ([run] figures = [...]).
FIGURE_SETS = ("thesis",)
GRID_KEYS = (
    "manipulators",
    "trajectories",
    "levels",
    "objectives",
    "methods",
    "seeds",
    "timeout",
    "tolerances",
)
TOP_KEYS = ("run", "grid")
#: Largest seed: seeds are stored as 64-bit integers in the result tables.
MAX_SEED = 2**63 - 1
DEFAULT_CONFIG = Path(__file__).parents[1] / "configs" / "default.toml"


@dataclass(frozen=True)
class Scenario:
    """One cell of the grid; names are canonical parametrized identities."""

    manipulator: str
    trajectory: str
    level: str
    objective: str
    method: str
    seed: int
    timeout: float | None = None
    #: Feasibility tolerances of this scenario that override the model's and the
    #: defaults (rrbench.run.metrics.Tolerances), as sorted (name, value) pairs.
    tolerances: tuple[tuple[str, float], ...] = ()

    @property
    def label(self) -> str:
        """Human-readable identity, unique within a run."""
        return (
            f"{self.method} | {self.manipulator} | {self.trajectory} | "
            f"{self.level}/{self.objective} | seed {self.seed}"
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "manipulator": self.manipulator,
            "trajectory": self.trajectory,
            "level": self.level,
            "objective": self.objective,
            "seed": self.seed,
            "timeout": self.timeout,
            # only where declared, so that other scenarios keep their identity
            **({"tolerances": _tolerance_text(self.tolerances)} if self.tolerances else {}),
        }


def _tolerance_text(tolerances: tuple[tuple[str, float], ...]) -> str:
    return ",".join(f"{k}={v:g}" for k, v in tolerances)


def _tolerances(value: object, key: str) -> tuple[tuple[str, float], ...]:
    """A grid's ``tolerances`` table as sorted (name, value) pairs; ConfigError if bad."""
    import math

    from rrbench.run.metrics import Tolerances

    accepted = [f.name for f in fields(Tolerances)]
    if not isinstance(value, Mapping):
        raise ConfigError(key, f"expected a table of tolerances, got {value!r}", accepted)
    pairs = []
    for name, number in value.items():
        if name not in accepted:
            raise ConfigError(f"{key}.{name}", f"unknown tolerance {name!r}", accepted)
        if isinstance(number, bool) or not isinstance(number, (int, float)) or not number > 0:
            raise ConfigError(f"{key}.{name}", f"expected a positive number, got {number!r}")
        pairs.append((str(name), float(number) if math.isfinite(number) else math.inf))
    return tuple(sorted(pairs))


@dataclass
class RunConfig:
    """A parsed config: its run options and the expanded scenarios."""

    name: str
    scenarios: list[Scenario]
    source: str
    raw: dict[str, Any] = field(default_factory=dict)
    skipped: int = 0
    figures: list[str] = field(default_factory=list)


def _string_list(value: object, key: str) -> list[str]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(key, f"expected a non-empty list of names, got {value!r}")
    return list(value)


def _seeds(value: object, key: str) -> list[int]:
    if isinstance(value, int) and not isinstance(value, bool):
        value = [value]
    if (
        not isinstance(value, list)
        or not value
        or not all(
            isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= MAX_SEED for v in value
        )
    ):
        raise ConfigError(
            key, f"expected a list of integers in [0, 2**63 - 1] (64-bit seeds), got {value!r}"
        )
    return list(value)


def _timeout(value: object, key: str) -> float | None:
    if value is None:
        return None
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ConfigError(key, f"expected a positive, finite number of seconds, got {value!r}")
    return float(value)


def _unknown_keys(table: Mapping[str, Any], accepted: tuple[str, ...], where: str) -> None:
    for key in table:
        if key not in accepted:
            name = f"{where}.{key}" if where else key
            raise ConfigError(name, "unknown key", accepted=accepted)


def _canonical(registry: Any, spec: str, key: str) -> str:
    try:
        return registry.create(spec).identity
    except UnknownPluginError:
        raise
    except ConfigError as exc:
        raise ConfigError(f"{key} ({exc.key})", exc.message, exc.accepted) from None
    except RRBenchError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(key, str(exc)) from None


def parse_config(data: Mapping[str, Any], source: str = "<config>") -> RunConfig:
    """Validate a config mapping and expand its grids into scenarios."""
    from rrbench import suites
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

    _unknown_keys(data, TOP_KEYS, "")
    run = data.get("run", {})
    if not isinstance(run, Mapping):
        raise ConfigError("run", "expected a table")
    _unknown_keys(run, RUN_KEYS, "run")
    name = run.get("name", Path(source).stem if source != "<config>" else "run")
    if (
        not isinstance(name, str)
        or not name
        or name in (".", "..")
        or any(c in name for c in "/\\")
        or not name.isprintable()
    ):
        raise ConfigError(
            "run.name",
            f"expected a file-name-safe string (no '/', '\\' or control characters), got {name!r}",
        )
    figures = run.get("figures", [])
    figures = [figures] if isinstance(figures, str) else figures
    if not isinstance(figures, list):
        raise ConfigError("run.figures", f"expected a list of names, got {figures!r}")
    for i, name in enumerate(figures):
        if name not in FIGURE_SETS:
            raise ConfigError(f"run.figures[{i}]", f"unknown figure set {name!r}", FIGURE_SETS)
    run_seeds = _seeds(run.get("seeds", [0]), "run.seeds")
    run_timeout = _timeout(run.get("timeout", 600), "run.timeout")
    grids = data.get("grid")
    if not isinstance(grids, list) or not grids:
        raise ConfigError("grid", "expected at least one [[grid]] table")

    scenarios: list[Scenario] = []
    seen: set[Scenario] = set()
    skipped = 0
    for g, grid in enumerate(grids):
        where = f"grid[{g}]"
        if not isinstance(grid, Mapping):
            raise ConfigError(where, "expected a table")
        _unknown_keys(grid, GRID_KEYS, where)
        lists = {}
        for key in ("manipulators", "trajectories", "levels", "objectives", "methods"):
            if key not in grid:
                raise ConfigError(f"{where}.{key}", "missing")
            lists[key] = _string_list(grid[key], f"{where}.{key}")
        for i, level in enumerate(lists["levels"]):
            if level not in LEVELS:
                raise ConfigError(
                    f"{where}.levels[{i}]", f"unknown level {level!r}", accepted=LEVELS
                )
        seeds = _seeds(grid["seeds"], f"{where}.seeds") if "seeds" in grid else run_seeds
        timeout = (
            _timeout(grid["timeout"], f"{where}.timeout") if "timeout" in grid else run_timeout
        )
        tolerances = (
            _tolerances(grid["tolerances"], f"{where}.tolerances") if "tolerances" in grid else ()
        )
        manipulators = [
            _canonical(MANIPULATORS, s, f"{where}.manipulators[{i}]")
            for i, s in enumerate(lists["manipulators"])
        ]
        # "suite:NAME" stands for the suite's trajectories on each manipulator (rrbench.suites)
        pairs = [
            (man, _canonical(TRAJECTORIES, t, f"{where}.trajectories[{i}]"))
            for man in manipulators
            for i, s in enumerate(lists["trajectories"])
            for t in suites.expand(s, man, f"{where}.trajectories[{i}]")
        ]
        objectives = [
            (_canonical(OBJECTIVES, s, f"{where}.objectives[{i}]"), OBJECTIVES.class_of(s))
            for i, s in enumerate(lists["objectives"])
        ]
        methods = [
            (_canonical(METHODS, s, f"{where}.methods[{i}]"), METHODS.class_of(s))
            for i, s in enumerate(lists["methods"])
        ]
        count = 0
        for (man, traj), level, (obj, obj_cls), (meth, meth_cls), seed in itertools.product(
            pairs, lists["levels"], objectives, methods, seeds
        ):
            if level not in obj_cls.levels or level not in meth_cls.levels:
                skipped += 1
                continue
            scenario = Scenario(man, traj, level, obj, meth, seed, timeout, tolerances)
            count += 1
            if scenario not in seen:
                seen.add(scenario)
                scenarios.append(scenario)
        if count == 0:
            raise ConfigError(
                where,
                "no scenario: no objective of the grid is defined at a level that one of its "
                "methods supports",
            )
    return RunConfig(
        name=name,
        scenarios=scenarios,
        source=source,
        raw=dict(data),
        skipped=skipped,
        figures=list(figures),
    )


def load_config(path: str | Path | None = None) -> RunConfig:
    """Read and expand a TOML config; ``None`` gives the built-in default benchmark."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise RRBenchError(
            f"{path}: not a UTF-8 text file (byte {exc.start}); a config is a TOML text file"
        ) from None
    except FileNotFoundError:
        raise RRBenchError(f"config file not found: {path}") from None
    except OSError as exc:
        raise RRBenchError(f"cannot read config {path}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
        return parse_config(data, source=str(path))
    except tomllib.TOMLDecodeError as exc:
        raise RRBenchError(f"{path}: invalid TOML: {exc}") from None
    except RecursionError:
        raise RRBenchError(
            f"{path}: nested too deeply to read (arrays or tables inside one another beyond "
            "Python's recursion limit); a config is a few levels of tables and lists"
        ) from None
