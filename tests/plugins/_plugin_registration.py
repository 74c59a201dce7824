"""Registering a test module's plugins for one test, shared by the modules of tests/plugins.

Importing a plugin module registers its classes (as a worker process does when a scenario
names one); in the test process, :func:`registered` adds them for one ``with`` block and
removes them again, so that the built-in registry seen by other tests stays intact.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator

from rrbench.method import METHODS, Method


@contextlib.contextmanager
def registered(plugins: Iterable[type[Method]]) -> Iterator[None]:
    """Register ``plugins`` in :data:`~rrbench.method.METHODS` for the duration of the block."""
    plugins = tuple(plugins)
    METHODS.names()  # discover the built-ins first, so that only ours are removed after
    for cls in plugins:
        METHODS.register(cls)
    try:
        yield
    finally:
        for cls in plugins:
            METHODS._classes.pop(cls.name, None)
