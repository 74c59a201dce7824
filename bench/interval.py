"""Interval arithmetic over numpy batches, and sympy expressions compiled into it.

An interval is an array of shape (2, ...): its lower ends, then its upper ends.
Every operation returns an enclosure of the exact range of its operation over its
arguments' intervals, widened outward: by one unit in the last place after +, -, x, /
and sqrt (which IEEE 754 rounds correctly), by WIDEN (relative) plus TINY after sin, cos
and general powers (libm's, within a few units), so that float rounding cannot make the
enclosure miss the exact value: lo <= f(x) <= hi for every x in the arguments' boxes.
A range that is unbounded (a division by an interval that holds 0) is (-inf, inf); an
end that comes out NaN (0 x inf) means unbounded too (:func:`finite_or_whole`).

:func:`compile_intervals` turns sympy expressions (Add, Mul, Pow with a rational
exponent, sin, cos, symbols and numbers: what the derived position-level expressions
of the models are made of) into one Python function of interval arguments, through
their common subexpressions (``sympy.cse``) so that each is evaluated once; anything
else raises ValueError naming it. The natural interval extension of an expression
encloses its range over a box; its width shrinks linearly with the box's
(:mod:`rrbench.methods.reference_certified` combines it with mean-value forms).
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

#: Relative outward widening of a result of sin, cos or a general power (numpy's are
#: within a few units in the last place; this is about eight).
WIDEN = 2e-15
#: Absolute outward widening of every result (below any physical quantity here; covers
#: underflow to 0).
TINY = 1e-300
#: Relative outward widening after a correctly rounded operation (just above 2^-52).
ULP = 2.3e-16

#: An interval array: shape (2, ...), [0] the lower ends, [1] the upper ends.
Interval = np.ndarray

_DIRECTIONS: dict[int, np.ndarray] = {}
_SIGNS: dict[int, np.ndarray] = {}


def _direction(ndim: int) -> np.ndarray:
    """(-inf, +inf) shaped (2, 1, ..., 1) to broadcast against an interval of ``ndim``."""
    if ndim not in _DIRECTIONS:
        shape = (2,) + (1,) * (ndim - 1)
        _DIRECTIONS[ndim] = np.array([-np.inf, np.inf]).reshape(shape)
        _SIGNS[ndim] = np.array([-1.0, 1.0]).reshape(shape)
    return _DIRECTIONS[ndim]


def widen(x: Interval) -> Interval:
    """``x`` moved outward by WIDEN |.| + TINY: for libm results (sin, cos, pow)."""
    _direction(x.ndim)
    return x + _SIGNS[x.ndim] * (np.abs(x) * WIDEN + TINY)


def _ulp(x: Interval) -> Interval:
    """``x`` moved outward by at least one unit in the last place: for +, -, x, / and sqrt,
    which IEEE 754 rounds correctly (within half a unit of the exact value).

    x -+ (ULP |x| + TINY), ULP > 2^-52: |x| 2^-52 is at least one unit in the last place
    of x, and the subtraction, itself rounded to nearest, cannot come back above x - ulp.
    """
    _direction(x.ndim)
    out = np.abs(x)
    out *= ULP
    out += TINY
    out *= _SIGNS[x.ndim]
    out += x
    return out


def point(x: Any) -> Interval:
    """The degenerate interval [x, x] (exact: a float is its own enclosure); a scalar
    becomes shape (2, 1), to broadcast against a batch (2, b)."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 0:
        x = x.reshape(1)
    return np.stack([x, x])


def interval(lo: Any, hi: Any) -> Interval:
    """The interval array with lower ends ``lo`` and upper ends ``hi`` (one shape)."""
    return np.stack([np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)])


def add(a: Interval, b: Interval) -> Interval:
    """a + b."""
    return _ulp(a + b)


def scale(k: float, a: Interval) -> Interval:
    """k a for a float k."""
    return _ulp(k * a) if k >= 0 else _ulp(k * a[::-1])


def shift(k: float, a: Interval) -> Interval:
    """k + a for a float k."""
    return _ulp(a + k)


def mul(a: Interval, b: Interval) -> Interval:
    """a b: the extremes of the four products of end points.

    A product 0 x inf is NaN, and NaN propagates to the result's ends; the callers
    (:func:`finite_or_whole`) read a NaN end as unbounded.
    """
    p1, p2, p3, p4 = a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]
    low = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
    high = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    return _ulp(np.stack([low, high]))


def finite_or_whole(a: Interval) -> Interval:
    """``a`` with a NaN end (from 0 x inf, inf - inf) read as -inf or +inf."""
    return np.where(np.isnan(a), _direction(a.ndim), a)


def power(a: Interval, exponent: float) -> Interval:
    """a ** exponent for an integer or a rational exponent.

    Integer n > 0: monotone for odd n, |a| ** n for even n (0 when a holds 0). A
    non-integer exponent is defined for a >= 0 only: the part of a below 0 is dropped
    (its range there does not exist). A negative exponent is the reciprocal, unbounded
    when the base holds 0.
    """
    if float(exponent).is_integer():
        n = int(exponent)
        if n == 0:
            return point(np.ones(a.shape[1:]))
        if n < 0:
            return reciprocal(power(a, -n))
        if n == 1:
            return a
        if n % 2:
            with np.errstate(over="ignore"):
                return widen(a**n)
        holds_zero = (a[0] <= 0) & (a[1] >= 0)
        with np.errstate(over="ignore"):
            even = a * a if n == 2 else a**n
        low = np.where(holds_zero, 0.0, np.min(even, axis=0))
        out = np.stack([low, np.max(even, axis=0)])
        return _ulp(out) if n == 2 else widen(out)
    a = np.maximum(a, 0.0)
    if exponent == 0.5:
        return _ulp(np.sqrt(a))
    with np.errstate(divide="ignore", over="ignore"):
        if exponent > 0:
            return widen(a**exponent)
        top = np.where(a[0] > 0, a[0] ** exponent, np.inf)
        return widen(np.stack([a[1] ** exponent, top]))


def reciprocal(a: Interval) -> Interval:
    """1 / a; the whole line when a holds 0."""
    holds_zero = (a[0] <= 0) & (a[1] >= 0)
    with np.errstate(divide="ignore"):
        out = 1.0 / a[::-1]
    return _ulp(np.where(holds_zero, _direction(a.ndim), out))


def sin(a: Interval) -> Interval:
    """sin a: the end points' values, and +-1 where a maximum (pi/2 + 2 k pi) or a
    minimum (-pi/2 + 2 k pi) lies inside; [-1, 1] for a width of 2 pi or more."""
    lo, hi = a[0], a[1]
    ends = np.sin(a)
    low, high = np.min(ends, axis=0), np.max(ends, axis=0)
    with np.errstate(invalid="ignore"):
        # the first maximum at or after lo, and the first minimum at or after lo
        k_max = np.ceil((lo - math.pi / 2) / (2 * math.pi))
        k_min = np.ceil((lo + math.pi / 2) / (2 * math.pi))
        slack = 1e-15 * (1 + np.abs(hi))
        has_max = math.pi / 2 + 2 * math.pi * k_max <= hi + slack
        has_min = -math.pi / 2 + 2 * math.pi * k_min <= hi + slack
    wide = ~(hi - lo < 2 * math.pi)
    high = np.where(has_max | wide, 1.0, high)
    low = np.where(has_min | wide, -1.0, low)
    return np.clip(widen(np.stack([low, high])), -1.0, 1.0)


def cos(a: Interval) -> Interval:
    """cos a = sin(a + pi/2), the shift enclosed."""
    return sin(shift(math.pi / 2, a))


def lower_of_linear(center: np.ndarray, grad: Interval, half: np.ndarray) -> np.ndarray:
    """min over |d_i| <= half_i and g in grad of center + g . d = center - sum_i half_i max|g_i|.

    ``center`` (...,), ``grad`` (2, ..., r) and ``half`` (..., r): the mean-value form's
    lower end, rounded down.
    """
    reach = np.max(np.abs(grad), axis=0)
    with np.errstate(invalid="ignore"):
        drop = np.sum(np.where(half > 0, reach * half, 0.0), axis=-1)
    lo = center - drop
    return lo - ((np.abs(center) + drop) * WIDEN * (half.shape[-1] + 2) + TINY)


# -- compiling sympy expressions ---------------------------------------------------------
def _source(expr: Any, names: dict[Any, str]) -> str:
    """Python source of ``expr`` in interval operations; symbols looked up in ``names``."""
    import sympy as sp

    if expr in names:
        return names[expr]
    if expr.is_Number or expr in (sp.pi, sp.E):
        value = float(expr)
        return f"_iv.point({value!r})"
    if isinstance(expr, sp.Add):
        number = sum((float(a) for a in expr.args if a.is_Number), 0.0)
        terms = [_source(a, names) for a in expr.args if not a.is_Number]
        out = terms[0]
        for term in terms[1:]:
            out = f"_iv.add({out}, {term})"
        return f"_iv.shift({number!r}, {out})" if number else out
    if isinstance(expr, sp.Mul):
        number = math.prod(float(a) for a in expr.args if a.is_Number)
        factors = [_source(a, names) for a in expr.args if not a.is_Number]
        out = factors[0]
        for factor in factors[1:]:
            out = f"_iv.mul({out}, {factor})"
        return f"_iv.scale({number!r}, {out})" if number != 1.0 else out
    if isinstance(expr, sp.Pow):
        if not expr.exp.is_Rational:
            raise ValueError(f"interval compilation: a non-rational exponent in {expr}")
        return f"_iv.power({_source(expr.base, names)}, {float(expr.exp)!r})"
    if isinstance(expr, sp.sin):
        return f"_iv.sin({_source(expr.args[0], names)})"
    if isinstance(expr, sp.cos):
        return f"_iv.cos({_source(expr.args[0], names)})"
    raise ValueError(f"interval compilation: unsupported {type(expr).__name__} in {expr}")


def interval_source(arguments: Sequence[Any], outputs: Sequence[Any], name: str) -> str:
    """Source of ``def name(*arguments) -> list of intervals``, one per output expression."""
    import sympy as sp

    symbols = list(arguments)
    names = {s: f"a{i}" for i, s in enumerate(symbols)}
    replacements, reduced = sp.cse(list(outputs), symbols=sp.numbered_symbols("_cse"))
    lines = [f"def {name}({', '.join(names[s] for s in symbols)}):"]
    for i, (symbol, value) in enumerate(replacements):
        lines.append(f"    t{i} = {_source(value, names)}")
        names[symbol] = f"t{i}"
    outs = []
    for expr in reduced:
        free = expr.free_symbols - set(names)
        if free:
            raise ValueError(f"interval compilation: unknown symbols {sorted(map(str, free))}")
        outs.append(_source(sp.sympify(expr), names))
    lines.append(f"    return [{', '.join(outs)}]")
    return "\n".join(lines) + "\n"


def compile_intervals(
    key: str, build: Callable[[], tuple[Sequence[Any], Sequence[Any]]], name: str = "enclose"
) -> Callable[..., list[Interval]]:
    """The interval function of the expressions ``build`` returns, cached on disk by ``key``.

    ``build()`` gives (arguments, outputs): sympy symbols and expressions. Its source is
    written once to the code cache (rrbench.codegen.cache_dir, file ``interval_KEY.py``,
    atomically) and read back by later processes, which then need no sympy; ``key``
    must name everything the expressions depend on.
    """
    from rrbench.codegen import cache_dir

    digest = hashlib.sha256((key + _SELF_HASH).encode()).hexdigest()[:24]
    path = cache_dir() / f"interval_{digest}.py"
    try:
        text = path.read_text()
    except OSError:
        text = ""
    if not text.startswith(f"# interval {digest}\n"):
        arguments, outputs = build()
        text = f"# interval {digest}\n" + interval_source(arguments, outputs, name)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
        os.replace(tmp, path)
    namespace: dict[str, Any] = {"_iv": _module()}
    exec(compile(text, str(path), "exec"), namespace)  # noqa: S102 - our own generated code
    return namespace[name]


def _module() -> Any:
    import sys

    return sys.modules[__name__]


def _self_hash() -> str:
    from pathlib import Path

    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()


_SELF_HASH = _self_hash()
