"""Parametrized plugin names (benchopt style).

A plugin configuration is identified by its parametrized name, e.g.
``slsqp[ftol=1e-10,maxiter=50]``: the plugin name followed by an optional bracketed list of
``key=value`` pairs. That one string is at once the CLI filter, the results-table key and the
plot label, so it has a canonical form
(`canonical_name`): only the parameters that differ from their defaults, in declaration order, with
values written by `format_value`.

Supported parameter types (the type of the declared default decides): bool, int, float, str,
tuple of those, and None (meaning "optional"; then "none", a float or a string is accepted).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping

from bench.errors import ConfigError

_TRUE = frozenset({"true", "1", "yes"})
_FALSE = frozenset({"false", "0", "no"})


def parse_name(text: str) -> tuple[str, dict[str, str]]:
    """Split a parametrized name into the plugin name and its raw (string) parameters.

    ``"slsqp[ftol=1e-10, maxiter=50]"`` gives ``("slsqp", {"ftol": "1e-10", "maxiter": "50"})``
    and ``"slsqp"`` gives ``("slsqp", {})``. Whitespace around names, keys and values is ignored.
    Tuple values are written in parentheses, ``hold[joints=(s1,theta)]``; commas inside
    parentheses do not separate parameters. Values are returned verbatim (stripped); `coerce`
    converts them. Malformed text raises `ConfigError` whose key is `text`.
    """

    def fail(message: str) -> ConfigError:
        return ConfigError(text, message)

    open_at = text.find("[")
    head = text if open_at < 0 else text[:open_at]
    name = head.strip()
    if "]" in head:
        raise fail("unbalanced ']' without a matching '['")
    if not name:
        raise fail("missing plugin name")
    if any(c in "(),=" or c.isspace() for c in name):
        raise fail(f"invalid plugin name {name!r}")
    if open_at < 0:
        return name, {}
    close_at = text.find("]", open_at + 1)
    if close_at < 0:
        raise fail("unbalanced '[': missing ']'")
    body = text[open_at + 1 : close_at]
    if "[" in body:
        raise fail("nested '[' inside the parameter list")
    junk = text[close_at + 1 :].strip()
    if junk:
        raise fail(f"unexpected text {junk!r} after ']'")
    return name, _parse_params(body, fail)


def _parse_params(body: str, fail: Callable[[str], ConfigError]) -> dict[str, str]:
    """Parse ``key=value, key=(a,b)`` (the inside of the brackets) into a dict of raw strings."""
    items: list[str] = []
    depth = start = 0
    for i, c in enumerate(body):
        if c == "(":
            depth += 1
        elif c == ")":
            depth -= 1
            if depth < 0:
                raise fail("unbalanced ')' in the parameter list")
        elif c == "," and depth == 0:
            items.append(body[start:i])
            start = i + 1
    if depth:
        raise fail("unbalanced '(' in the parameter list")
    items.append(body[start:])
    if len(items) == 1 and not items[0].strip():
        return {}  # "name[]"
    params: dict[str, str] = {}
    for item in items:
        if not item.strip():
            raise fail("empty parameter (stray ',')")
        key, eq, value = (part.strip() for part in item.partition("="))
        if not eq:
            raise fail(f"parameter {item.strip()!r} is missing '='")
        if not key:
            raise fail(f"empty parameter key in {item.strip()!r}")
        if not key.isidentifier():
            raise fail(f"invalid parameter key {key!r}")
        if key in params:
            raise fail(f"duplicate parameter {key!r}")
        if not value:
            raise fail(f"missing value for parameter {key!r}")
        params[key] = value
    return params


def coerce(key: str, raw: str, default: object) -> object:
    """Convert the raw string `raw` of parameter `key` to the type of its `default`.

    bool: true/false/1/0/yes/no (case-insensitive); int: ``int(raw)``; float: ``float(raw)``
    (``1e-10``, ``inf``, ``-inf``; NaN is refused); str: the stripped text; tuple: ``(a,b)``
    (parentheses optional, ``()`` is empty, ``(a,)`` or ``(a)`` one element), each element coerced
    like the default's first element (str if the default is empty); None: ``none`` gives None,
    otherwise a float if it parses, else the string. A bad value raises `ConfigError(key, ...)`,
    e.g. "expected a float, got 'abc'". An unsupported default type is a plugin bug: `TypeError`.
    """
    text = raw.strip()
    if isinstance(default, bool):
        if text.lower() in _TRUE:
            return True
        if text.lower() in _FALSE:
            return False
        raise ConfigError(key, f"expected a bool (true/false/yes/no/1/0), got {raw!r}")
    if isinstance(default, int):
        try:
            return int(text)
        except ValueError:
            raise ConfigError(key, f"expected an int, got {raw!r}") from None
    if isinstance(default, float):
        return _to_float(key, raw)
    if isinstance(default, str):
        return text
    if isinstance(default, tuple):
        inner = text[1:-1] if text.startswith("(") and text.endswith(")") else text
        if "(" in inner or ")" in inner:
            raise ConfigError(key, f"expected a flat tuple like (a,b), got {raw!r}")
        parts = [part.strip() for part in inner.split(",")]
        if parts[-1] == "":
            parts.pop()  # "()" and the trailing comma of "(a,)"
        if "" in parts:
            raise ConfigError(key, f"empty element in tuple {raw!r}")
        element = default[0] if default else ""
        return tuple(coerce(key, part, element) for part in parts)
    if default is None:
        if text.lower() == "none":
            return None
        try:
            return _to_float(key, raw)
        except ConfigError:
            return text
    raise TypeError(f"parameter {key!r}: unsupported default type {type(default).__name__}")


def _to_float(key: str, raw: str) -> float:
    """`float(raw)` that refuses NaN and reports failures as `ConfigError`."""
    try:
        value = float(raw)
    except ValueError:
        raise ConfigError(key, f"expected a float, got {raw!r}") from None
    if math.isnan(value):
        raise ConfigError(key, f"expected a float, got {raw!r} (NaN is not allowed)")
    return value


def format_value(v: object) -> str:
    """Canonical text of a parameter value, the inverse of `coerce`.

    bool -> "true"/"false"; int -> ``str(v)``; float -> ``repr(float(v))`` (so integer-valued
    floats keep their ".0", e.g. "100.0", and 1e-10 is "1e-10"); tuple -> "(a,b)" with elements
    formatted recursively; None -> "none"; str (and anything else) -> ``str(v)``.
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        return repr(float(v))
    if isinstance(v, tuple):
        return "(" + ",".join(format_value(e) for e in v) + ")"
    if v is None:
        return "none"
    return str(v)


def canonical_name(name: str, params: Mapping[str, object], defaults: Mapping[str, object]) -> str:
    """The identity string of plugin `name` configured with `params`.

    Lists only the parameters whose value differs (``!=``) from the default, in the order of
    `defaults` (declaration order), as ``key=format_value(value)`` joined by "," without spaces:
    ``slsqp[ftol=1e-10,maxiter=50]``, or plain ``slsqp`` when none differ. Keys of `params` absent
    from `defaults` raise `ValueError` (they would silently drop out of the identity).
    """
    extra = [k for k in params if k not in defaults]
    if extra:
        raise ValueError(f"{name}: parameters {extra} are not declared")
    changed = [
        f"{k}={format_value(params[k])}"
        for k, default in defaults.items()
        if k in params and params[k] != default
    ]
    return f"{name}[{','.join(changed)}]" if changed else name


def resolve_params(
    kind: str, name: str, raw: Mapping[str, str], defaults: Mapping[str, object]
) -> dict[str, object]:
    """Full parameter dict of plugin `name` (a `kind`, e.g. "method"): `defaults` updated with the
    `coerce`d `raw` values. An undeclared key ``k`` raises ``ConfigError(key="name[k]", ...)``
    listing the accepted keys; a bad value raises `ConfigError` with the same key form."""
    resolved = dict(defaults)
    for k, text in raw.items():
        key = f"{name}[{k}]"
        if k not in defaults:
            raise ConfigError(key, f"unknown parameter '{k}' of {kind} '{name}'", list(defaults))
        resolved[k] = coerce(key, text, defaults[k])
    return resolved
