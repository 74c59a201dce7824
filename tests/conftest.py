"""Shared fixtures: one generated-code cache per test session, and the thesis model."""

from __future__ import annotations

import numpy as np
import pytest


def pytest_configure(config: pytest.Config) -> None:
    """Point the model and figure caches at a fresh directory, before collection imports
    any test module (a module that builds a model on import would otherwise write into
    the user's ~/.cache/rrbench), so that tests exercise the derivation too. An explicit
    RRBENCH_CACHE_DIR is kept."""
    import os
    import tempfile

    if "RRBENCH_CACHE_DIR" not in os.environ:
        directory = tempfile.mkdtemp(prefix="rrbench-test-cache-")
        os.environ["RRBENCH_CACHE_DIR"] = directory
        config._rrbench_cache = directory  # type: ignore[attr-defined]


def pytest_report_header(config: pytest.Config) -> str:
    """Which BLAS kernel and thread count this run's linear algebra used (the last bits of a
    result depend on them: OPENBLAS_CORETYPE, OPENBLAS_NUM_THREADS), from threadpoolctl."""
    import scipy.linalg  # noqa: F401  (loads scipy's own BLAS beside numpy's)

    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return "blas: threadpoolctl not installed, kernel unknown"
    found = sorted(
        {
            f"{info.get('internal_api')} {info.get('version')} {info.get('architecture')}, "
            f"{info.get('num_threads')} threads"
            for info in threadpool_info()
            if info.get("user_api") == "blas"
        }
    )
    return "blas: " + ("; ".join(found) or "none found")


def pytest_unconfigure(config: pytest.Config) -> None:
    import os
    import shutil

    directory = getattr(config, "_rrbench_cache", None)
    if directory:
        shutil.rmtree(directory, ignore_errors=True)
        os.environ.pop("RRBENCH_CACHE_DIR", None)


def registered_model(spec: str, name: str):
    """A module-scoped fixture ``name``: the registered model ``spec``, created once."""

    def create():
        from rrbench.manipulator import MANIPULATORS

        return MANIPULATORS.create(spec)

    return pytest.fixture(scope="module", name=name)(create)


@pytest.fixture(scope="session")
def thesis():
    from rrbench.manipulators.thesis_planar_4dof import ThesisPlanar4DOF

    return ThesisPlanar4DOF()


@pytest.fixture(scope="session")
def thesis_closed(thesis):
    """The published initial configuration with its loops closed to machine precision."""
    q0 = thesis.initial_configuration()
    assembly = thesis.assemble(q0, target=thesis.task(q0))
    assert assembly.converged
    return assembly.q


def regular_configuration(thesis) -> np.ndarray:
    """A closed configuration at the published tip, far from direct-kinematic singularity.

    The published configuration itself lies close to one (the smallest singular
    value of dg/dq_p there is about 0.02), where the passive joints react
    violently to actuator motion; derivative tests want a well-conditioned point.
    """
    tip = thesis.task(thesis.initial_configuration())
    theta, phi = np.meshgrid(np.linspace(0, 2 * np.pi, 90), np.linspace(0, 2 * np.pi, 90))
    q = thesis.from_chart(tip, theta, phi).reshape(-1, 8)
    inside = np.all((q > thesis.lower + 0.2) & (q < thesis.upper - 0.2), axis=-1)
    sigma = np.linalg.svd(thesis.loop_closure_jacobian(q)[:, :, thesis.passive])[1][:, -1]
    return q[np.argmax(np.where(inside, sigma, 0.0))]


@pytest.fixture(scope="session")
def thesis_regular(thesis):
    """:func:`regular_configuration` of the thesis model."""
    return regular_configuration(thesis)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def potential():
    """The potential-energy objective (the thesis's position-level criterion)."""
    from rrbench.objectives import OBJECTIVES

    return OBJECTIVES.create("potential")


def position_problem(model, objective, target, u0, step: int = 0):
    """One position-level step of ``model`` to the task point ``target``, warm-started at
    (and coming from) the configuration ``u0``."""
    from rrbench.problem import State, build_step
    from rrbench.trajectory import TaskSample

    zeros = np.zeros(model.task_dim)
    sample = TaskSample(step, 0.0, 0.1, np.asarray(target, dtype=float), zeros, zeros)
    return build_step(model, "position", objective, sample, State(u0), u0)
