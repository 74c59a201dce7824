"""What the fork server loads once, before any plugin of the run: the framework and its own plugins.

Importing this module imports the framework's grading, the solver libraries methods
import inside ``step`` (whose first import would otherwise be timed as part of a first
step) and the project's own plugins (every registry's package, without its entry
points: :meth:`rrbench.registry.Registry.discover_builtins`) with their import graphs
(:func:`rrbench.run.sources.source_closure`). The fork server of
:mod:`rrbench.run.local` imports it, so that each worker process, forked fresh for one
scenario, starts with all of it loaded, and a grading process starts with no
third-party plugin code loaded. A module that fails to import is skipped (the
registries report a broken plugin themselves when a worker looks it up).
"""

from __future__ import annotations

import importlib

#: The framework's grading, sympy (the models' descriptions are symbolic: 3 s of import
#: on a loaded machine, per scenario if a worker had to do it) and the solver libraries
#: methods import inside ``step``.
WARM_IMPORTS = (
    "rrbench.run.scenario",
    "rrbench.run.metrics",
    "rrbench.run.reference",
    "rrbench.model",
    "rrbench.codegen",
    "sympy",
    "scipy.optimize",
    "scipy.linalg",
    "cvxpy",
)


def warm() -> None:
    """Import :data:`WARM_IMPORTS` and discover every registry's built-in plugins."""
    import warnings

    for name in WARM_IMPORTS:
        try:
            importlib.import_module(name)
        except ImportError:
            pass
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.trajectory import TRAJECTORIES

    with warnings.catch_warnings():  # a broken built-in is reported where it is used
        warnings.simplefilter("ignore")
        for registry in (METHODS, MANIPULATORS, OBJECTIVES, TRAJECTORIES):
            registry.discover_builtins()
    # Each built-in model's description, once: sympy's caches and its lazily imported
    # modules are then warm in every fork (a description is symbolic, about 0.5 s cold).
    for cls in list(MANIPULATORS._classes.values()):
        try:
            len(cls().joints)
        except Exception:  # a model that needs parameters or an optional library
            continue
    from rrbench.run import sources

    # The import graphs of the built-in plugins, read once (seconds): a worker's key check
    # (rrbench.run.worker.check_key) then only hashes the sources as they are on disk.
    sources.grading_version()
    for registry in (METHODS, MANIPULATORS, OBJECTIVES, TRAJECTORIES):
        for cls in list(registry._classes.values()):
            for klass in cls.__mro__:
                if klass.__module__ != "builtins":
                    sources.source_closure(klass.__module__)


warm()
