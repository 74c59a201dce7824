"""Named problem suites: documented, seeded collections of trajectories per model.

A suite is a set of instances, each a (manipulator, trajectory) pair whose
trajectory begins anywhere in the workspace (absolute coordinates, see
:mod:`rrbench.trajectory`; the framework starts each at the rule of
:func:`rrbench.run.scenario.start_state`), plus the grids that ``rrbench run --suite NAME``
runs on them (levels, objectives, methods, seeds). The instances are data,
``bench/suites/data/NAME.json``, written by the script that found them
(``search_basin_switch`` for ``basin-switch``, ``build`` for the others), with
the numbers that qualified each one; the scripts are seeded, so re-running them
reproduces the files.

Suites (what each tests):

- ``basin-switch``: straight lines along which the global optimum of the
  position-level potential energy on ``thesis-planar-4dof`` jumps from one
  basin of the self-motion manifold to another, so that warm-started local
  ``slsqp`` ends >= 1 % above the optimum on part of the path;
- ``singular``: paths through and near singularities: on ``thesis-planar-4dof``
  lines along which the optimal configuration passes close to a
  direct-kinematic singularity (smallest singular value of g_p), and the path
  through the published start of the thesis; on ``planar-nr`` lines onto and
  just inside the boundary of the workspace, where the stretched arm is an
  inverse-kinematic singularity;
- ``limits``: lines along which the optimum sits on a joint limit (the
  reference's optimum has a stroke on its limit at every sampled point on
  ``thesis-planar-4dof``; lines that fold ``planar-nr`` onto its joint limits);
- ``random``: seeded random reachable lines, for statistics, on every model.

In a config grid a suite is a trajectory name: ``trajectories =
["suite:basin-switch"]`` expands, for each manipulator of the grid, to that
suite's trajectories on it (a grid whose manipulators have none is an error).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from rrbench.errors import ConfigError

DATA = Path(__file__).parent / "data"
#: Prefix that makes a trajectory name of a config grid stand for a suite.
PREFIX = "suite:"


@dataclass(frozen=True)
class Instance:
    """One problem of a suite: a manipulator identity and an absolute trajectory name."""

    manipulator: str
    trajectory: str
    kind: str = ""
    found: dict[str, Any] | None = None


@dataclass(frozen=True)
class Suite:
    """A named suite: what it tests, its instances and the grids ``--suite`` runs."""

    name: str
    description: str
    instances: tuple[Instance, ...]
    grids: tuple[dict[str, Any], ...]
    seeds: tuple[int, ...]
    search: dict[str, Any]

    def trajectories(self, manipulator: str) -> list[str]:
        """The suite's trajectory names on ``manipulator`` (a canonical identity), in order."""
        return [i.trajectory for i in self.instances if i.manipulator == manipulator]

    @property
    def manipulators(self) -> list[str]:
        """The manipulators the suite has instances on, in order of first appearance."""
        return list(dict.fromkeys(i.manipulator for i in self.instances))

    def config(self) -> dict[str, Any]:
        """The config mapping ``rrbench run --suite NAME`` runs (see rrbench.run.config)."""
        grids = []
        for grid in self.grids:
            grids.append({**grid, "trajectories": [PREFIX + self.name]})
        return {"run": {"name": f"suite-{self.name}", "seeds": list(self.seeds)}, "grid": grids}

    def config_text(self) -> str:
        """:meth:`config` as TOML, the run directory's config.toml (``rrbench run`` reads it)."""

        def value(v: object) -> str:
            if isinstance(v, list):
                return "[" + ", ".join(value(e) for e in v) + "]"
            return json.dumps(v)

        lines = [f"# rrbench run --suite {self.name}: {self.description}", "[run]"]
        lines += [f"{k} = {value(v)}" for k, v in self.config()["run"].items()]
        for grid in self.config()["grid"]:
            lines += ["", "[[grid]]"] + [f"{k} = {value(v)}" for k, v in grid.items()]
        return "\n".join(lines) + "\n"


def names() -> list[str]:
    """The names of the built-in suites (the data files), sorted."""
    return sorted(p.stem for p in DATA.glob("*.json"))


@cache
def get(name: str) -> Suite:
    """The built-in suite ``name``; ConfigError listing the suites if there is none."""
    path = DATA / f"{name}.json"
    if not path.is_file():
        raise ConfigError("suite", f"unknown suite {name!r}", names())
    from rrbench.manipulator import MANIPULATORS
    from rrbench.trajectory import TRAJECTORIES

    data = json.loads(path.read_text())
    # canonical identities, as scenarios carry them (so that reports find their suite)
    instances = tuple(
        Instance(
            MANIPULATORS.create(str(i["manipulator"])).identity,
            TRAJECTORIES.create(str(i["trajectory"])).identity,
            str(i.get("kind", "")),
            i.get("found"),
        )
        for i in data["instances"]
    )
    return Suite(
        name=name,
        description=str(data["description"]),
        instances=instances,
        grids=tuple(data["grids"]),
        seeds=tuple(int(s) for s in data.get("seeds", [0])),
        search=dict(data.get("search", {})),
    )


def expand(trajectory: str, manipulator: str, key: str) -> list[str]:
    """The trajectory names a grid entry stands for on ``manipulator``.

    ``suite:NAME`` gives the suite's trajectories on that manipulator (ConfigError at
    ``key`` if it has none); any other name stands for itself.
    """
    if not trajectory.startswith(PREFIX):
        return [trajectory]
    suite = get(trajectory[len(PREFIX) :].strip())
    found = suite.trajectories(manipulator)
    if not found:
        raise ConfigError(
            key,
            f"suite {suite.name!r} has no instance on {manipulator!r}",
            suite.manipulators,
        )
    return found


@cache
def _trajectory_identities(name: str) -> frozenset[str]:
    """The canonical identities of suite ``name``'s trajectories, read without making its
    manipulators (a model costs up to a second to make; a trajectory microseconds)."""
    from rrbench.trajectory import TRAJECTORIES

    data = json.loads((DATA / f"{name}.json").read_text())
    return frozenset(TRAJECTORIES.create(str(i["trajectory"])).identity for i in data["instances"])


def membership(trajectories: Iterable[str] | None = None) -> dict[tuple[str, str], list[str]]:
    """(manipulator, trajectory) -> the names of the suites that contain it.

    With ``trajectories`` (canonical identities, e.g. a run's), only the suites that have
    one of them are read whole: a run without suite scenarios makes no suite's models.
    """
    wanted = None if trajectories is None else set(trajectories)
    out: dict[tuple[str, str], list[str]] = {}
    for name in names():
        if wanted is not None and not wanted & _trajectory_identities(name):
            continue
        for inst in get(name).instances:
            out.setdefault((inst.manipulator, inst.trajectory), []).append(name)
    return out
