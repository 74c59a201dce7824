"""Performance benchmarks of rrbench (pytest-benchmark); not part of the test suite.

Run them from the repository root, saving the results as JSON::

    python -m pytest benchmarks --benchmark-only --benchmark-autosave

and compare a later change with the last saved run (``.benchmarks/``)::

    python -m pytest benchmarks --benchmark-only --benchmark-compare

``--benchmark-json=FILE`` writes one file instead; ``--default-rounds N`` runs the
whole default benchmark N times per executor (default 1), e.g. the median of three
for the speed-up of ``processes`` over ``serial``::

    python -m pytest benchmarks/test_bench_default.py --benchmark-only --default-rounds 3

The generated model code is taken from the usual cache (``$RRBENCH_CACHE_DIR``,
default ``~/.cache/rrbench``) and loaded before anything is timed.
"""

from __future__ import annotations

import numpy as np
import pytest

from rrbench.manipulator import Manipulator


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--default-rounds",
        type=int,
        default=1,
        help="rounds of the whole default benchmark per executor (default 1)",
    )


@pytest.fixture(scope="session")
def thesis() -> Manipulator:
    """The thesis model with its generated code loaded (so no benchmark times the loading)."""
    from rrbench.manipulator import MANIPULATORS

    model = MANIPULATORS.create("thesis-planar-4dof")
    model.task(model.initial_configuration())
    return model


@pytest.fixture(scope="session")
def thesis_closed(thesis: Manipulator) -> np.ndarray:
    """The published initial configuration, closed onto the manifold."""
    q0 = thesis.initial_configuration()
    return thesis.assemble(q0, target=thesis.task(q0)).q


@pytest.fixture(scope="session")
def rng() -> np.random.Generator:
    return np.random.default_rng(7)
