"""rrbench: benchmarking redundancy-resolution methods of redundant manipulators.

The Python API (:mod:`rrbench.api`): ``rrbench.run(config_or_path, out=None, **options)``
runs a benchmark and ``rrbench.load(run_dir)`` reads a finished one, each giving a
:class:`~rrbench.api.BenchmarkRun`. ``import rrbench`` loads neither numpy nor pandas:
they come with the first call.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rrbench import run  # the package, callable as rrbench.api.run (see rrbench/run)

if TYPE_CHECKING:
    from pathlib import Path

    from rrbench.api import BenchmarkRun

__version__ = "0.1.0"
__all__ = ["load", "run"]


def load(run_dir: str | Path) -> BenchmarkRun:
    """The results of the run directory ``run_dir``: see :func:`rrbench.api.load`."""
    from rrbench.api import load as load_run

    return load_run(run_dir)
