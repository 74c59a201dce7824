"""Parametrized plugin names (benchopt style).

A plugin configuration is identified by its parametrized name, e.g.
``slsqp[ftol=1e-10,maxiter=50]``: the plugin name followed by an optional bracketed list of
``key=value`` pairs. That one string is at once the CLI filter, the results-table key and the
plot label, so it has a canonical form
(:func:`canonical_name`): only the parameters that differ from their defaults, in declaration order,
with values written by :func:`format_value`.

A plugin declares each parameter once, as a :class:`Param`: its default and its
:class:`Domain` (``"ftol": Param(1e-9, TOLERANCE)``). The domain says which values are
accepted and of what type a value is: raw strings are coerced to the default's type
(bool, int, float, str, tuple of those), a value inside the domain is converted to the
domain's type (:meth:`Domain.cast`, so that ``plugin.params["ftol"]`` is a float even when
given as ``1``), and a value outside it is refused, naming the value and the domain.
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from rrbench.errors import ConfigError

_TRUE = frozenset({"true", "1", "yes"})
_FALSE = frozenset({"false", "0", "no"})


def parse_name(text: str) -> tuple[str, dict[str, str]]:
    """Split a parametrized name into the plugin name and its raw (string) parameters.

    ``"slsqp[ftol=1e-10, maxiter=50]"`` gives ``("slsqp", {"ftol": "1e-10", "maxiter": "50"})``
    and ``"slsqp"`` gives ``("slsqp", {})``. Whitespace around names, keys and values is ignored.
    Tuple values are written in parentheses, ``hold[joints=(s1,theta)]``; commas inside
    parentheses do not separate parameters. Values are returned verbatim (stripped); :func:`coerce`
    converts them. Malformed text raises :class:`ConfigError` whose key is ``text``.

    Each text is parsed once per process (:func:`_parse_name` is memoized): a scenario's
    names are read back by the config, the worker, the grading and the report.
    """
    name, items = _parse_name(text)
    return name, dict(items)


@functools.lru_cache(maxsize=4096)
def _parse_name(text: str) -> tuple[str, tuple[tuple[str, str], ...]]:
    """:func:`parse_name`'s work, its parameters as (key, raw value) pairs."""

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
        return name, ()
    close_at = text.find("]", open_at + 1)
    if close_at < 0:
        raise fail("unbalanced '[': missing ']'")
    body = text[open_at + 1 : close_at]
    if "[" in body:
        raise fail("nested '[' inside the parameter list")
    junk = text[close_at + 1 :].strip()
    if junk:
        raise fail(f"unexpected text {junk!r} after ']'")
    return name, tuple(_parse_params(body, fail).items())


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


def coerce(key: str, raw: str, default: object, domain: Domain | None = None) -> object:
    """Convert the raw string ``raw`` of parameter ``key`` to the type of its ``default``.

    bool: true/false/1/0/yes/no (case-insensitive); int: ``int(raw)``; float: ``float(raw)``
    (``1e-10``, ``inf``, ``-inf``; NaN is refused); str: the stripped text; tuple: ``(a,b)``
    (parentheses optional, ``()`` is empty, ``(a,)`` or ``(a)`` one element), each element coerced
    like the element type of ``domain`` (a :class:`TupleOf`) if given, else like the default's
    first element (str if the default is empty); None: ``none`` gives None,
    otherwise a float if it parses, else the string. A bad value raises ``ConfigError(key, ...)``,
    e.g. "expected a float, got 'abc'". An unsupported default type is a plugin bug: ``TypeError``.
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
        element = element_default(domain, default)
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
    """``float(raw)`` that refuses NaN and reports failures as :class:`ConfigError`."""
    try:
        value = float(raw)
    except ValueError:
        raise ConfigError(key, f"expected a float, got {raw!r}") from None
    if math.isnan(value):
        raise ConfigError(key, f"expected a float, got {raw!r} (NaN is not allowed)")
    return value


def format_value(v: object) -> str:
    """Canonical text of a parameter value, the inverse of :func:`coerce`.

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


def canonical_name(name: str, params: Mapping[str, object], parameters: Mapping[str, Param]) -> str:
    """The identity string of plugin ``name`` configured with ``params``.

    Lists only the parameters whose value differs (``!=``) from its declared default, in the
    order of ``parameters`` (declaration order), as ``key=format_value(value)`` joined by ","
    without spaces: ``slsqp[ftol=1e-10,maxiter=50]``, or plain ``slsqp`` when none differ.
    Keys of ``params`` absent from ``parameters`` raise ``ValueError`` (they would silently
    drop out of the identity).
    """
    extra = [k for k in params if k not in parameters]
    if extra:
        raise ValueError(f"{name}: parameters {extra} are not declared")
    changed = [
        f"{k}={format_value(params[k])}"
        for k, declared in parameters.items()
        if k in params and params[k] != declared.default
    ]
    return f"{name}[{','.join(changed)}]" if changed else name


def resolve_params(
    kind: str, name: str, raw: Mapping[str, str], parameters: Mapping[str, Param]
) -> dict[str, object]:
    """Full parameter dict of plugin ``name`` (a ``kind``, e.g. "method"): the declared
    defaults updated with the ``raw`` values converted by :func:`coerce`. An undeclared key
    ``k`` raises ``ConfigError(key="name[k]", ...)`` listing the accepted keys; a value that
    does not parse raises :class:`ConfigError` with the same key form (the domains are
    checked by :func:`typed_params`)."""
    resolved = {k: declared.default for k, declared in parameters.items()}
    for k, text in raw.items():
        key = f"{name}[{k}]"
        if k not in parameters:
            raise ConfigError(key, f"unknown parameter '{k}' of {kind} '{name}'", list(parameters))
        resolved[k] = coerce(key, text, parameters[k].default, parameters[k].domain)
    return resolved


# -- parameter domains (scikit-learn's ``_parameter_constraints``, checked once) -------------


class Domain:
    """The values a parameter accepts; a plugin declares one per key, in its :class:`Param`.

    The framework checks every configured value against it (:func:`typed_params`),
    once, when the plugin is created, and refuses a value outside it with a
    ConfigError naming the plugin, the key and the domain: a plugin writes no
    checks of its own, and no casts (:meth:`cast`).
    """

    #: The type raw strings are coerced to (the element type, for tuples).
    type: type = object

    def contains(self, value: object) -> bool:
        """Whether ``value`` is accepted."""
        raise NotImplementedError

    def describe(self) -> str:
        """The accepted values in words ("a finite number in (0, 1)"), for messages."""
        raise NotImplementedError

    def cast(self, value: object) -> object:
        """``value`` (already :meth:`contains`-checked) as the declared type: an int 1 given to
        a float interval is 1.0, a numpy integer an int. The default returns it unchanged."""
        return value

    def invalid(self) -> list[object]:
        """Values outside the domain, for the kit's checks that they are refused."""
        return []


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class Interval(Domain):
    """Finite numbers of ``type`` (int or float) between ``low`` and ``high`` (None: unbounded).

    ``closed`` is "both", "left", "right" or "neither": which ends belong to the
    interval. NaN is never inside, nor +-inf unless ``infinite`` (for a parameter
    where inf means "no limit", e.g. an unlimited joint).
    """

    type: type
    low: float | None = None
    high: float | None = None
    closed: str = "both"
    infinite: bool = False

    def contains(self, value: object) -> bool:
        if self.type is int:
            if not isinstance(value, numbers.Integral) or isinstance(value, bool):
                return False
        elif not _is_real(value):
            return False
        v = float(value)  # type: ignore[arg-type]
        if math.isnan(v) or (math.isinf(v) and not self.infinite):
            return False
        if self.low is not None:
            if v < self.low or (v == self.low and self.closed not in ("both", "left")):
                return False
        if self.high is not None:
            if v > self.high or (v == self.high and self.closed not in ("both", "right")):
                return False
        return True

    def describe(self) -> str:
        left = "[" if self.closed in ("both", "left") and self.low is not None else "("
        right = "]" if self.closed in ("both", "right") and self.high is not None else ")"
        low = "-inf" if self.low is None else format_value(self.type(self.low))
        high = "inf" if self.high is None else format_value(self.type(self.high))
        kind = "an integer" if self.type is int else "a number"
        kind = kind if self.infinite or self.type is int else "a finite number"
        return f"{kind} in {left}{low}, {high}{right}"

    def cast(self, value: object) -> object:
        """``int(value)`` or ``float(value)``, as ``type`` says."""
        return self.type(value)

    def invalid(self) -> list[object]:
        out: list[object] = []
        if self.low is not None:
            out.append(self.type(self.low - 1) if self.type is int else self.low - 1.0)
            if self.closed not in ("both", "left"):
                out.append(self.type(self.low))
        if self.high is not None:
            out.append(self.type(self.high + 1) if self.type is int else self.high * 2 + 1.0)
        if self.type is float:
            out += [-math.inf] if self.infinite else [math.inf, -math.inf]
        return out


@dataclass(frozen=True)
class Options(Domain):
    """One of the strings ``values``."""

    values: tuple[str, ...]
    type: type = str

    def contains(self, value: object) -> bool:
        return isinstance(value, str) and value in self.values

    def describe(self) -> str:
        return "one of " + ", ".join(self.values)

    def invalid(self) -> list[object]:
        return ["no-such-option"]


@dataclass(frozen=True)
class Flag(Domain):
    """A bool."""

    type: type = bool

    def contains(self, value: object) -> bool:
        return isinstance(value, bool)

    def describe(self) -> str:
        return "true or false"


@dataclass(frozen=True)
class Text(Domain):
    """Any string (a name checked later against what the model declares, a file path)."""

    type: type = str

    def contains(self, value: object) -> bool:
        return isinstance(value, str)

    def describe(self) -> str:
        return "a string"


@dataclass(frozen=True)
class TupleOf(Domain):
    """A tuple whose elements are in ``element``; of ``length`` elements (or a multiple of
    ``multiple_of``, e.g. 3 for obstacles (x, y, r)), if given. Raw strings of the
    elements are coerced to ``element.type``, even when the default is empty."""

    element: Domain
    length: int | None = None
    multiple_of: int | None = None

    @property
    def type(self) -> type:  # type: ignore[override]
        return self.element.type

    def contains(self, value: object) -> bool:
        if not isinstance(value, tuple):
            return False
        if self.length is not None and len(value) != self.length:
            return False
        if self.multiple_of and len(value) % self.multiple_of:
            return False
        return all(self.element.contains(v) for v in value)

    def describe(self) -> str:
        size = ""
        if self.length is not None:
            size = f"{self.length} "
        elif self.multiple_of:
            size = f"a multiple of {self.multiple_of} "
        return f"a tuple of {size}elements, each {self.element.describe()}"

    def cast(self, value: object) -> object:
        """The tuple with each element cast by ``element``."""
        return tuple(self.element.cast(v) for v in value)  # type: ignore[attr-defined]

    def invalid(self) -> list[object]:
        bad = self.element.invalid()
        return [tuple([bad[0]] * (self.length or self.multiple_of or 1))] if bad else []


def element_default(domain: Domain | None, default: tuple) -> object:
    """What a tuple parameter's elements are coerced like: the domain's type, else the
    default's first element, else a string."""
    if isinstance(domain, TupleOf):
        return {bool: False, int: 0, float: 0.0}.get(domain.type, "")
    return default[0] if default else ""


@dataclass(frozen=True)
class Param:
    """One declared parameter of a plugin: its ``default`` and its ``domain``.

    ``parameters = {"ftol": Param(1e-9, TOLERANCE), "maxiter": Param(200, ITERATIONS)}``:
    the registry refuses a plugin whose parameters are not all :class:`Param` (scikit-learn's
    rule that the constraints' keys equal the parameters), or whose default lies outside
    its domain.

    ``derived=False`` marks a model parameter that does not enter its ``describe()`` (a
    drive limit, say): the generated code is keyed without it, so that every value shares
    one derivation. The kit checks the claim (the spec is the same for another value).
    """

    default: object
    domain: Domain
    derived: bool = True


def typed_params(
    name: str,
    values: Mapping[str, object],
    parameters: Mapping[str, Param],
    ordered: tuple[tuple[str, str], ...] = (),
) -> dict[str, object]:
    """The full parameters of plugin ``name``: the declared defaults updated with ``values``,
    each checked against its domain and cast to its type (:meth:`Domain.cast`).

    A value outside its domain, or an ``ordered`` pair (a, b) with ``a >= b``, raises
    ConfigError with key ``name[key]`` saying the domain and the value, e.g.
    ``config key 'slsqp[ftol]': slsqp's parameter ftol must be a finite number in (0, 1), got
    -1.0``; an undeclared key ``ConfigError`` listing the declared ones.
    """
    for key in values:
        if key not in parameters:
            raise ConfigError(
                f"{name}[{key}]", f"unknown parameter '{key}' of '{name}'", list(parameters)
            )
    out: dict[str, object] = {}
    for key, declared in parameters.items():
        value = values.get(key, declared.default)
        domain = declared.domain
        if not domain.contains(value):
            raise ConfigError(
                f"{name}[{key}]",
                f"{name}'s parameter {key} must be {domain.describe()}, got {format_value(value)}",
                domain.values if isinstance(domain, Options) else None,
            )
        out[key] = domain.cast(value)
    for low, high in ordered:
        if out[low] >= out[high]:  # type: ignore[operator]
            raise ConfigError(
                f"{name}[{high}]",
                f"{name}'s parameter {high} must exceed {low} ({format_value(out[low])}), "
                f"got {format_value(out[high])}",
            )
    return out


#: Common domains of the built-in plugins.
POSITIVE = Interval(float, 0.0, None, closed="neither")
NON_NEGATIVE = Interval(float, 0.0, None)
PROBABILITY = Interval(float, 0.0, 1.0)
#: A tolerance: a finite number in (0, 1).
TOLERANCE = Interval(float, 0.0, 1.0, closed="neither")
#: An iteration budget: 1 to a million.
ITERATIONS = Interval(int, 1, 10**6)
#: A length of a mechanism [m]: positive, at most a kilometre.
LENGTH = Interval(float, 0.0, 1e3, closed="right")
#: A mass [kg] or a mass per length [kg/m]: positive, at most a thousand tonnes.
MASS = Interval(float, 0.0, 1e6, closed="right")
#: Gravity [m/s^2]: 0 (none) to 100.
GRAVITY = Interval(float, 0.0, 100.0)
#: A number of trajectory steps: 2 to a million.
STEPS = Interval(int, 2, 10**6)
#: A duration [s]: positive, at most a day.
DURATION = Interval(float, 0.0, 86400.0, closed="right")
