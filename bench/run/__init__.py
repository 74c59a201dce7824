"""Running a benchmark: from a config file to a directory of tidy tables.

The layers, each a module of this package:

- :mod:`rrbench.run.config`: the TOML grid, parsed and checked into
  :class:`~rrbench.run.config.Scenario` records (no numpy, no model layer).
- :mod:`rrbench.run.scenario`: one scenario, from its description to its graded step table
  (its cache key, its start state, :func:`~rrbench.run.scenario.run_scenario`), the pipeline
  the runner, the executors' workers and the plugin kit share.
- :mod:`rrbench.run.runner`: the run directory (marker, lock, cached records, tables,
  ``environment.json``) and the loop that hands scenarios to an executor.
- :mod:`rrbench.run.metrics` and :mod:`rrbench.run.reference`: the framework's verdict,
  computed from state the method never held, and the certified references it grades
  against.
- :mod:`rrbench.run.executors`: where scenarios run (in this process, in worker processes,
  on a Dask cluster) and are graded (in processes where no plugin code ran), made of
  :mod:`rrbench.run.protocol` (tasks, outcomes, framed messages), :mod:`rrbench.run.worker`
  (inside a worker process), :mod:`rrbench.run.warm` (what the fork server loads),
  :mod:`rrbench.run.isolation` (nothing a run starts outlives it), :mod:`rrbench.run.local`
  (this machine's executors) and :mod:`rrbench.run.dask_backend` (a Dask cluster). None of
  them imports the runner.

This package is also the Python API's ``rrbench.run(config_or_path, out=None, **options)``:
calling it calls :func:`rrbench.api.run` (the package and the function share the name,
and a package imported as ``rrbench.run`` replaces any function of that name on
``rrbench``, so the package is made callable instead). Importing it loads nothing else.
"""

from __future__ import annotations

import sys
import types
from typing import Any


class _CallableRunPackage(types.ModuleType):
    """The ``rrbench.run`` package, callable as :func:`rrbench.api.run`."""

    def __call__(self, config_or_path: Any = None, out: Any = None, **options: Any) -> Any:
        """``rrbench.run(config_or_path, out=None, **options)``: see :func:`rrbench.api.run`."""
        from rrbench.api import run

        return run(config_or_path, out, **options)


sys.modules[__name__].__class__ = _CallableRunPackage
