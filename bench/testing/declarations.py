"""The checks every plugin shares: its declaration (name, description, parameters), its
identity (a parametrized name round-trips through a registry) and its domains (each value
a parameter's domain calls invalid is refused)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from rrbench.params import Param, format_value, parse_name
from rrbench.registry import Plugin, Registry, check_declarations
from rrbench.testing.checks import Check, CheckSkipped, _fail, _require

_SUPPORTED_DEFAULTS = (bool, int, float, str, tuple, type(None))


def _label(cls: type, kind: str) -> str:
    name = getattr(cls, "name", None)
    return f"{kind} {name!r}" if isinstance(name, str) else f"{kind} {cls.__qualname__}"


def _needs_requirements(cls: type) -> None:
    """Skip, saying so, a plugin whose ``requirements`` (an optional extra) are missing."""
    from importlib import metadata

    for dist in getattr(cls, "requirements", ()):
        try:
            metadata.distribution(dist)
        except metadata.PackageNotFoundError:
            raise CheckSkipped(f"{cls.name} needs {dist} (an optional extra)") from None


def _check_declaration(cls: type, base: type, label: str) -> None:
    """Name, description and parameters."""
    name = getattr(cls, "name", None)
    _require(
        isinstance(cls, type) and issubclass(cls, base),
        label,
        "declaration",
        f"not a subclass of {base.__name__}",
    )
    _require(isinstance(name, str) and name, label, "declaration", "no string `name`")
    try:
        ok = parse_name(name) == (name, {})
    except Exception:
        ok = False
    _require(ok, label, "declaration", f"{name!r} is not a valid plugin name")
    _require(
        isinstance(getattr(cls, "description", ""), str),
        label,
        "declaration",
        "`description` is not a string",
    )
    try:
        check_declarations(cls)  # each parameter a Param(default, domain), default inside
    except ValueError as exc:
        _fail(label, "declaration", str(exc))
    for key, declared in cls.parameters.items():
        default = declared.default
        if isinstance(default, tuple):
            _require(
                all(isinstance(e, _SUPPORTED_DEFAULTS[:4]) for e in default),
                label,
                "declaration",
                f"parameter {key}={default!r}: tuple elements must be bool, int, float or str",
            )


def _changed(default: object, domain: Any = None) -> list[object]:
    """Values of the same type as ``default`` that differ from it, the likeliest first
    (the other declared options of ``domain``; halves and doubles of a number)."""
    others = [v for v in getattr(domain, "values", ()) if v != default]
    if others:
        return others
    if isinstance(default, bool):
        return [not default]
    if isinstance(default, int):
        return [default + 1, default - 1]
    if isinstance(default, float):
        if not np.isfinite(default):
            return [1.0]
        values = [default * 2.0 + 1.0, default / 2.0, default + 0.5, default - 0.5]
        return [v for v in dict.fromkeys(values) if v != default]
    if isinstance(default, str):
        return [default + "x" if default else "x"]
    if isinstance(default, tuple):
        from rrbench.params import TupleOf, element_default

        shaped = []  # a tuple of the declared element type and length
        if isinstance(domain, TupleOf):
            size = domain.length or domain.multiple_of or 1
            element = element_default(domain, default)
            shaped = [tuple([element if element != "" else "x"] * size)]
        return [v for v in shaped if v != default] + [default[:-1] if default else ("x",)]
    return [1.5]  # None: "optional", a float is accepted


def _registry_of(cls: type[Plugin], label: str) -> Registry[Any]:
    registry: Registry[Any] = Registry("plugin")
    try:
        registry.register(cls)
    except (TypeError, ValueError) as exc:
        _fail(label, "identity", f"the registry refuses it: {exc}")
    return registry


def _check_default_identity(cls: type[Plugin], label: str) -> None:
    _registry_of(cls, label)
    default = cls()
    _require(
        default.identity == cls.name,
        label,
        "identity",
        f"the default configuration is named {default.identity!r}, not {cls.name!r}",
    )


def _check_identity(cls: type[Plugin], label: str, key: str) -> None:
    """``name[key=value]`` with a changed value parses back to the same parameters and name."""
    from rrbench.errors import ConfigError

    registry = _registry_of(cls, label)
    default = cls.parameters[key].default
    candidates = _changed(default, cls.parameters[key].domain)
    refused, reason = [], ""
    for value in candidates:
        try:
            plugin = cls(**{key: value})
            break
        except (ConfigError, ValueError) as exc:
            refused.append(repr(value))
            reason = reason or f"{type(exc).__name__}: {exc}"
            # a refusal that lists the accepted values (ConfigError.accepted) names one to try
            accepted = getattr(exc, "accepted", None) or []
            candidates += [
                v for v in accepted if type(v) is type(default) and v not in (default, *candidates)
            ]
    else:
        raise CheckSkipped(f"{label} refuses {key} = {', '.join(refused)} ({reason})")
    name = plugin.identity
    try:
        again = registry.create(name)
    except Exception as exc:
        _fail(label, "identity", f"{name!r} does not parse back: {type(exc).__name__}: {exc}")
    _require(
        again.params == plugin.params,
        label,
        "identity",
        f"{name!r} gives the parameters {again.params}, not {plugin.params}",
    )
    _require(
        again.identity == name,
        label,
        "identity",
        f"{name!r} is named {again.identity!r} once parsed",
    )


def _check_domain(cls: type[Plugin], label: str, key: str) -> None:
    """Each value that the domain of ``key`` calls invalid (:meth:`Domain.invalid`) is refused
    with a ConfigError naming ``name[key]``, given to the class and given in a parametrized
    name; a value it accepts comes back as the domain's type."""
    from rrbench.errors import ConfigError

    registry = _registry_of(cls, label)
    declared = cls.parameters[key]
    for bad in declared.domain.invalid():
        spec = f"{cls.name}[{key}={format_value(bad)}]"
        for route in ("given", "named"):
            try:
                plugin = cls(**{key: bad}) if route == "given" else registry.create(spec)
            except ConfigError as exc:
                _require(
                    exc.key == f"{cls.name}[{key}]",
                    label,
                    "domain",
                    f"{key}={format_value(bad)} ({route}) is refused under the key {exc.key!r}",
                )
                continue
            except Exception as exc:
                _fail(
                    label,
                    "domain",
                    f"{key}={format_value(bad)} ({route}) raises {type(exc).__name__}: {exc}, "
                    "not a ConfigError",
                )
            _fail(
                label,
                "domain",
                f"{key}={format_value(bad)} ({route}) is accepted, as {plugin.params[key]!r}, "
                f"though outside {declared.domain.describe()}",
            )
    made = cls(**{key: declared.default})
    _require(
        type(made.params[key]) is type(declared.domain.cast(declared.default)),
        label,
        "domain",
        f"the default of {key} comes back as {type(made.params[key]).__name__}",
    )


def _identity_checks(
    cls: type[Plugin], label: str, plugin_name: str, guard: Callable[[], None]
) -> Iterator[Check]:
    def default() -> None:
        guard()
        _check_default_identity(cls, label)

    yield Check(label, "identity", default, plugin_name)
    params = getattr(cls, "parameters", None)
    for key in params if isinstance(params, dict) else ():

        def one(key: str = key) -> None:
            guard()
            _check_identity(cls, label, key)

        def domain(key: str = key) -> None:
            guard()
            _check_domain(cls, label, key)

        yield Check(label, f"identity[{key}]", one, plugin_name)
        if isinstance(params[key], Param) and params[key].domain.invalid():
            # a flag or a free string has no invalid value of its type to try
            yield Check(label, f"domain[{key}]", domain, plugin_name)


def _check_derived(cls: type, spec: object, label: str) -> None:
    """A model parameter declared ``derived=False`` leaves ``describe()`` unchanged."""
    for key, declared in cls.parameters.items():
        if getattr(declared, "derived", True):
            continue
        other = _another_value(declared.default, declared.domain)
        if other is None:
            continue
        _require(
            cls(**{key: other}).spec == spec,
            label,
            "declaration",
            f"parameter {key} is declared derived=False, but describe() changes with it "
            f"({key}={other!r}): the generated code would be shared by different models",
        )


def _another_value(default: object, domain: Any) -> object | None:
    """A value of ``domain`` other than ``default`` (None if none is found)."""
    candidates: list[object] = []
    if isinstance(default, bool):
        candidates = [not default]
    elif isinstance(default, (int, float)):
        candidates = [default * 2 + 1, default / 2, default + 1]
    return next((c for c in candidates if c != default and domain.contains(c)), None)
