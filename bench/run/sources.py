"""What a scenario's numbers are made of, hashed for its cache key: the sources of its
plugins and of every project module they import (:func:`source_closure`,
:func:`plugin_source`, :func:`source_identity`), and the framework's grading version
(:func:`grading_version`).
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
from collections.abc import Mapping
from typing import Any

#: Framework modules whose code makes a scenario's numbers (the single-scenario pipeline,
#: the method loop, the step problems, the model layer, the grading): their source is the
#: grading version that every cache key holds.
GRADING_MODULES = (
    "rrbench.codegen",
    "rrbench.manipulator",
    "rrbench.method",
    "rrbench.run.integrity",
    "rrbench.run.metrics",
    "rrbench.run.sources",
    "rrbench.model",
    "rrbench.problem",
    "rrbench.run.reference",
    "rrbench.run.scenario",
)


@functools.lru_cache(maxsize=1)
def grading_version() -> str:
    """sha256 (16 hex digits) of the framework's grading code (GRADING_MODULES), computed
    once per process."""
    import importlib
    import inspect

    digest = hashlib.sha256()
    for name in GRADING_MODULES:
        digest.update(inspect.getsource(importlib.import_module(name)).encode())
    return digest.hexdigest()[:16]


#: Top-level packages of the project's own code: a plugin's imports of these (and of its
#: own top-level package) are part of its source for the cache key; others (numpy, scipy,
#: the standard library) are versioned packages, recorded in ``environment.json``.
PROJECT_PACKAGES = ("rrbench",)


#: An import statement, wherever it stands (module level, in a function, in a string):
#: ``import a.b, c as d`` or ``from .a import (b, c)``.
_IMPORT = re.compile(
    r"^[ \t]*(?:from[ \t]+(\.*[\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#;]+)"
    r"|import[ \t]+([^\n#;]+))",
    re.M,
)


def _imported_modules(name: str) -> tuple[str, ...]:
    """The modules ``name``'s source imports, anywhere in it (module level or inside a
    function), as absolute names; ``from a import b`` gives ``a`` and, if it is a
    module, ``a.b``. Read from the text (:data:`_IMPORT`, a tenth of the time of parsing
    it with the ``ast`` module), nothing is imported but the packages found; a line that
    only looks like an import (in a docstring) adds a module, so the closure is never
    smaller than the code's."""
    import importlib.util

    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
        return ()
    try:
        with open(spec.origin, encoding="utf-8") as handle:
            text = handle.read()
    except (OSError, ValueError):
        return ()
    package = name if spec.submodule_search_locations else name.rpartition(".")[0]
    found: list[str] = []
    for source, names, plain in _IMPORT.findall(text):
        if plain:
            found.extend(part.split()[0] for part in plain.split(",") if part.split())
            continue
        base = source.lstrip(".")
        level = len(source) - len(base)
        if level:
            parts = package.split(".")
            parent = ".".join(parts[: len(parts) - level + 1])
            base = f"{parent}.{base}" if base else parent
        found.append(base)
        for alias in names.strip("()").replace("\\\n", " ").split(","):
            words = alias.split()
            if words and words[0] != "*" and words[0].isidentifier():
                found.append(f"{base}.{words[0]}")
    return tuple(
        dict.fromkeys(f for f in found if f and all(p.isidentifier() for p in f.split(".")))
    )


@functools.lru_cache(maxsize=256)
def source_closure(module: str) -> tuple[str, ...]:
    """``module`` and every module of the project it imports, directly or through
    others (those under :data:`PROJECT_PACKAGES` or ``module``'s own top-level
    package), sorted: the code a plugin's numbers can depend on."""
    import importlib.util

    roots = {*PROJECT_PACKAGES, module.partition(".")[0]}
    seen: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen or name.partition(".")[0] not in roots:
            continue
        try:
            if importlib.util.find_spec(name) is None:
                continue
        except (ImportError, ValueError):  # ``a.b`` where ``b`` is a name, not a module
            continue
        seen.add(name)
        todo.extend(_imported_modules(name))
    return tuple(sorted(seen))


def plugin_source(cls: type, memo: dict[Any, str] | None = None) -> str:
    """sha256 (16 hex digits) over the sources of the modules of ``cls`` and of its
    bases, and of every project module they import (:func:`source_closure`): a plugin
    changes its key when its file, a base class's file or a helper module it calls
    (``methods/_convex.py``, ``bench/ga/``) changes.

    ``memo`` (a dict the caller keeps for one run) holds each class's and each module's
    digest once computed, so that a run reads and hashes every source once, not once
    per scenario; without it every call reads the files again (an edit shows at once)."""
    import importlib
    import inspect

    from rrbench.registry import source_hash

    if memo is not None and ("class", cls) in memo:
        return memo["class", cls]
    modules: set[str] = set()
    digest = hashlib.sha256()
    for klass in cls.__mro__:
        if klass.__module__ != "builtins":
            digest.update(source_hash(klass).encode())
            modules.update(source_closure(klass.__module__))
    for name in sorted(modules):
        text_digest = memo.get(("module", name)) if memo is not None else None
        if text_digest is None:
            try:
                text = inspect.getsource(importlib.import_module(name))
            except (ImportError, OSError, TypeError):
                text = name
            text_digest = hashlib.sha256(text.encode()).hexdigest()
            if memo is not None:
                memo["module", name] = text_digest
        digest.update(name.encode() + b"\0" + bytes.fromhex(text_digest))
    out = digest.hexdigest()[:16]
    if memo is not None:
        memo["class", cls] = out
    return out


def source_identity(
    scenario: Any, memo: dict[Any, Any] | None = None, with_method: bool = True
) -> dict[str, str]:
    """The sources that make a scenario's numbers, hashed: its method, manipulator,
    objective, trajectory and reference plugins, the data its model reads
    (``data_hash``, where a model has one) and the grading version. Without
    ``with_method``, all but the method's (what a reference's values depend on; a grading
    process, which loads no method, computes it).

    The reference source is that of every plugin declaring a reference for the
    scenario's level and objective (``references``), the one
    :func:`rrbench.run.reference.reference_for` picks among them included: which one
    qualifies on the model (``certifies``, for ``reference-certified`` a compiled
    symbolic chart) is decided where the scenario is graded, not in every run's cache
    keys; a change to any of them re-grades the scenario.

    ``memo``: as :func:`plugin_source`'s, one per run (it also keeps each manipulator
    configuration's model class and data)."""
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

    objective = OBJECTIVES.class_of(scenario.objective)
    found = memo.get(("model", scenario.manipulator)) if memo is not None else None
    if found is None:
        model = MANIPULATORS.create(scenario.manipulator)
        found = (type(model), str(getattr(model, "data_hash", "")))
        if memo is not None:
            memo["model", scenario.manipulator] = found
    model_cls, data = found
    references = [  # the project's own only (rrbench.run.reference.reference_for)
        cls
        for cls in METHODS
        if METHODS.is_builtin(cls) and objective.name in cls.references.get(scenario.level, ())
    ]
    identity = {}
    if with_method:
        identity["method_source"] = plugin_source(METHODS.class_of(scenario.method), memo)
    return identity | {
        "manipulator_source": plugin_source(model_cls, memo),
        # data a model reads besides its source (a URDF file: urdf's data_hash)
        "manipulator_data": data,
        "objective_source": plugin_source(objective, memo),
        "trajectory_source": plugin_source(TRAJECTORIES.class_of(scenario.trajectory), memo),
        "reference_source": ",".join(plugin_source(cls, memo) for cls in references),
        "grading_version": grading_version(),
    }


def reference_ident(scenario: Any, sources: Mapping[str, str] | None = None) -> str:
    """What keys a scenario's reference values in their cache: its :func:`source_identity`
    without the method's source (``sources``, as the runner hashed them, or computed
    here), as sorted JSON. A grading process, which loads no method, computes the same."""
    if sources is None:
        sources = source_identity(scenario, with_method=False)
    return json.dumps({k: v for k, v in sources.items() if k != "method_source"}, sort_keys=True)


def scenario_method_params(scenario: Any) -> Mapping[str, object]:
    """The resolved parameters of ``scenario``'s method, made from its registry: only for
    a caller that grades in its own process (a test); the pipeline's grading takes them
    from the task (:attr:`rrbench.run.protocol.ScenarioTask.method_params`) and makes no
    method."""
    from rrbench.method import METHODS

    return METHODS.create(scenario.method).params
