"""The :class:`Check` object, the skip it may raise, and the loop that runs many.

A check is one named conformance check of one plugin; :func:`run_checks` runs a list of
them and reports every failure at once, :func:`check_params` makes them ``pytest.param``
objects with one id each.
"""

from __future__ import annotations

import dataclasses
import unittest
from collections.abc import Callable, Iterable
from typing import Any


class CheckSkipped(unittest.SkipTest):
    """A check that cannot run, and why (pytest reports it as a skip with this reason)."""


@dataclasses.dataclass(frozen=True)
class Check:
    """One named conformance check of one plugin: calling it runs the check.

    ``plugin`` is the label of the messages (``manipulator 'planar-nr'``), ``name`` the
    check's (``task jacobian``, ``step[velocity]``); ``id`` is the pytest id.
    """

    plugin: str
    name: str
    run: Callable[[], None] = dataclasses.field(repr=False, compare=False)
    plugin_name: str = ""

    @property
    def id(self) -> str:
        return f"{self.plugin_name or self.plugin}:{self.name.replace(' ', '-')}"

    def __call__(self) -> None:
        self.run()


def _fail(plugin: str, check: str, detail: str) -> None:
    raise AssertionError(f"{plugin}: {check}: {detail}")


def _require(ok: object, plugin: str, check: str, detail: str) -> None:
    if not ok:
        _fail(plugin, check, detail)


def run_checks(checks: Iterable[Check]) -> dict[str, str]:
    """Run every check; one ``AssertionError`` listing all the failures, one a line.

    A check that raises something other than ``AssertionError`` is a failure too, named
    by its exception. Returns the skipped checks, ``{name: reason}``.
    """
    failures: list[str] = []
    skipped: dict[str, str] = {}
    for check in checks:
        try:
            check()
        except CheckSkipped as exc:
            skipped[check.name] = str(exc)
        except AssertionError as exc:
            failures.append(str(exc))
        except Exception as exc:
            failures.append(f"{check.plugin}: {check.name}: raised {type(exc).__name__}: {exc}")
    if failures:
        raise AssertionError("\n".join(failures))
    return skipped


def check_params(checks: Iterable[Check]) -> list[Any]:
    """The checks as ``pytest.param`` objects, one id each (``plugin:check-name``)."""
    import pytest

    return [pytest.param(check, id=check.id) for check in checks]
