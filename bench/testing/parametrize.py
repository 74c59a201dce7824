"""``pytest`` parametrization over the named checks of any plugin, method or manipulator."""

from __future__ import annotations

from typing import Any

from rrbench.method import Method
from rrbench.params import parse_name
from rrbench.registry import Plugin, Registry
from rrbench.testing.checks import Check, check_params
from rrbench.testing.manipulators import iter_manipulator_checks
from rrbench.testing.methods import iter_method_checks


def parametrize_with_checks(*plugins: type[Plugin] | str, **options: Any) -> Any:
    """A ``pytest.mark.parametrize`` over the checks of ``plugins``, argument ``check``.

    A plugin is a class or the parametrized name of a registered one
    (``"planar-nr[n=7]"``). A :class:`~rrbench.method.Method` gets
    :func:`iter_method_checks`, a :class:`~rrbench.manipulator.Manipulator`
    :func:`iter_manipulator_checks`, both with ``options``. Nothing is built or run at
    collection: each check builds what it needs on first use, once per plugin.
    """
    import pytest

    checks: list[Check] = []
    for plugin in plugins:
        params: dict[str, object] = {}
        if isinstance(plugin, str):
            from rrbench.manipulator import MANIPULATORS
            from rrbench.method import METHODS

            name = parse_name(plugin)[0]
            registry: Registry[Any] = MANIPULATORS if name in MANIPULATORS else METHODS
            made = registry.create(plugin)
            plugin = type(made)
            params = {k: v for k, v in made.params.items() if v != plugin.parameters[k].default}
        if issubclass(plugin, Method):
            if params:
                raise ValueError(f"the method checks run the default configuration: {params}")
            checks += iter_method_checks(plugin, **options)
        else:
            checks += iter_manipulator_checks(plugin, params, **options)  # type: ignore[arg-type]
    return pytest.mark.parametrize("check", check_params(checks))
