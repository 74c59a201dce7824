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
_ULPS: dict[int, np.ndarray] = {}
_TINYS: dict[int, np.ndarray] = {}


def _direction(ndim: int) -> np.ndarray:
    """(-inf, +inf) shaped (2, 1, ..., 1) to broadcast against an interval of ``ndim``."""
    if ndim not in _DIRECTIONS:
        shape = (2,) + (1,) * (ndim - 1)
        _DIRECTIONS[ndim] = np.array([-np.inf, np.inf]).reshape(shape)
        _SIGNS[ndim] = np.array([-1.0, 1.0]).reshape(shape)
        _ULPS[ndim] = _SIGNS[ndim] * ULP
        _TINYS[ndim] = _SIGNS[ndim] * TINY
    return _DIRECTIONS[ndim]


def widen(x: Interval) -> Interval:
    """``x`` moved outward by WIDEN |.| + TINY: for libm results (sin, cos, pow)."""
    _direction(x.ndim)
    return x + _SIGNS[x.ndim] * (np.abs(x) * WIDEN + TINY)


def _ulp(x: Interval) -> Interval:
    """``x`` moved outward by at least one unit in the last place: for +, -, x, / and sqrt,
    which IEEE 754 rounds correctly (within half a unit of the exact value).

    (x -+ ULP |x|) -+ TINY, ULP > 2^-52: |x| 2^-52 is at least one unit in the last place
    of x, and the subtraction, itself rounded to nearest, cannot come back above x - ulp;
    the second, also rounded to nearest, moves a result that underflowed to 0 outward and
    cannot move any other one back inward.
    """
    _direction(x.ndim)
    out = np.abs(x)
    out *= _ULPS[x.ndim]
    out += x
    out += _TINYS[x.ndim]
    return out


def _pair(lo: np.ndarray, hi: np.ndarray) -> Interval:
    """The interval array of lower ends ``lo`` and upper ends ``hi`` (one shape)."""
    return np.array((lo, hi))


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


def sub(a: Interval, b: Interval) -> Interval:
    """a - b."""
    return _ulp(a - b[::-1])


def neg(a: Interval) -> Interval:
    """-a (exact)."""
    return -a[::-1]


def scale(k: float, a: Interval) -> Interval:
    """k a for a float k; exact (no widening) for k = +-2^j, j >= 0, which can only
    overflow to an infinite end (outward), never round."""
    exact = k != 0 and math.frexp(abs(k))[0] == 0.5 and abs(k) >= 1.0
    out = k * a if k >= 0 else k * a[::-1]
    return out if exact else _ulp(out)


def shift(k: float, a: Interval) -> Interval:
    """k + a for a float k."""
    return _ulp(a + k)


def mul(a: Interval, b: Interval) -> Interval:
    """a b: the extremes of the four products of end points.

    A product 0 x inf is NaN, and NaN propagates to the result's ends; the callers
    (:func:`finite_or_whole`) read a NaN end as unbounded.
    """
    p = a[:, None] * b[None]  # (2, 2, ...): a_i b_j
    low, high = np.minimum(p[0], p[1]), np.maximum(p[0], p[1])
    return _ulp(_pair(np.minimum(low[0], low[1]), np.maximum(high[0], high[1])))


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
        # |a| = [max(0, a_lo, -a_hi), max(a_hi, -a_lo)], on which x^n is increasing
        size = np.maximum(a, -a[::-1])
        np.maximum(size[0], 0.0, out=size[0])
        with np.errstate(over="ignore"):
            even = size * size if n == 2 else size**n
        return _ulp(even) if n == 2 else widen(even)
    a = np.maximum(a, 0.0)
    if exponent == 0.5:
        return _ulp(np.sqrt(a))
    with np.errstate(divide="ignore", over="ignore"):
        if exponent > 0:
            return widen(a**exponent)
        top = np.where(a[0] > 0, a[0] ** exponent, np.inf)
        return widen(_pair(a[1] ** exponent, top))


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
    extrema = _EXTREMA.reshape((2,) + (1,) * lo.ndim)
    with np.errstate(invalid="ignore"):
        ends = np.sin(a)
        # the first maximum (row 0) and the first minimum (row 1) at or after lo
        first = np.ceil((lo - extrema) * (1.0 / (2 * math.pi)))
        first *= 2 * math.pi
        first += extrema
        inside = first <= hi + 1e-15 * (1 + np.abs(hi))
        inside |= ~(hi - lo < 2 * math.pi)
    high = np.where(inside[0], 1.0, np.maximum(ends[0], ends[1]))
    low = np.where(inside[1], -1.0, np.minimum(ends[0], ends[1]))
    return np.clip(widen(_pair(low, high)), -1.0, 1.0)


def cos(a: Interval) -> Interval:
    """cos a = sin(a + pi/2), the shift enclosed."""
    return sin(shift(math.pi / 2, a))


def sincos(a: Interval) -> tuple[Interval, Interval]:
    """(sin a, cos a) in one pass: each the end points' values, and +-1 where one of its
    maxima (pi/2, resp. 0, + 2 k pi) or minima (-pi/2, resp. pi, + 2 k pi) lies inside;
    [-1, 1] for a width of 2 pi or more (as :func:`sin`, with cos of the end points)."""
    lo, hi = a[0], a[1]
    extrema = _BOTH_EXTREMA.reshape((4,) + (1,) * lo.ndim)
    with np.errstate(invalid="ignore"):
        ends = np.array((np.sin(a), np.cos(a)))  # (2 functions, 2 ends, ...)
        first = np.ceil((lo - extrema) * (1.0 / (2 * math.pi)))
        first *= 2 * math.pi
        first += extrema
        inside = first <= hi + 1e-15 * (1 + np.abs(hi))
        inside |= ~(hi - lo < 2 * math.pi)
    high = np.where(inside[0::2], 1.0, np.maximum(ends[:, 0], ends[:, 1]))
    low = np.where(inside[1::2], -1.0, np.minimum(ends[:, 0], ends[:, 1]))
    both = np.clip(widen(np.array((low, high))), -1.0, 1.0)  # (2 ends, 2 functions, ...)
    return both[:, 0], both[:, 1]


#: The maxima (pi/2 + 2 k pi) and minima (-pi/2 + 2 k pi) of sin.
_EXTREMA = np.array([math.pi / 2, -math.pi / 2])
#: Those of sin, then those of cos (0 + 2 k pi, pi + 2 k pi).
_BOTH_EXTREMA = np.array([math.pi / 2, -math.pi / 2, 0.0, math.pi])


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
class _Writer:
    """Python source of expressions in interval operations.

    ``names``: the source name of each symbol (arguments, common subexpressions). A
    subexpression free of the arguments (pi / 6, sqrt(3)) is computed once, when the
    module loads (``prelude``), not at every call.
    """

    def __init__(self, names: dict[Any, str]) -> None:
        self.names = dict(names)
        self.constant: set[Any] = set()  # common subexpressions free of the arguments
        self.prelude: list[str] = []
        self.lines: list[str] = []  # the function's body
        self._hoisted: dict[Any, str] = {}
        self._trig: dict[Any, str] = {}  # argument -> name of its (sin, cos) pair

    def is_constant(self, expr: Any) -> bool:
        return all(s in self.constant for s in expr.free_symbols)

    def hoist(self, expr: Any) -> str:
        """The module-level name of the constant ``expr``."""
        if expr not in self._hoisted:
            text = self.source(expr, top=True)  # hoists the constants inside it first
            name = f"k{len(self._hoisted)}"
            self.prelude.append(f"{name} = {text}")
            self._hoisted[expr] = name
        return self._hoisted[expr]

    def source(self, expr: Any, top: bool = False) -> str:
        """Python source of ``expr``; ``top``: do not hoist ``expr`` itself."""
        import sympy as sp

        if expr in self.names:
            return self.names[expr]
        if expr.is_Number or expr in (sp.pi, sp.E):
            return f"_iv.point({float(expr)!r})"
        if not top and self.is_constant(expr):
            return self.hoist(expr)
        if isinstance(expr, sp.Add):
            number = sum((float(a) for a in expr.args if a.is_Number), 0.0)
            plus, minus = [], []
            for a in expr.args:
                if not a.is_Number:
                    negative = a.could_extract_minus_sign()
                    (minus if negative else plus).append(self.source(-a if negative else a))
            out = plus[0] if plus else f"_iv.neg({minus.pop(0)})"
            for term in plus[1:]:
                out = f"_iv.add({out}, {term})"
            for term in minus:
                out = f"_iv.sub({out}, {term})"
            return f"_iv.shift({number!r}, {out})" if number else out
        if isinstance(expr, sp.Mul):
            number = math.prod(float(a) for a in expr.args if a.is_Number)
            factors = [self.source(a) for a in expr.args if not a.is_Number]
            out = factors[0]
            for factor in factors[1:]:
                out = f"_iv.mul({out}, {factor})"
            if number == -1.0:
                return f"_iv.neg({out})"
            return f"_iv.scale({number!r}, {out})" if number != 1.0 else out
        if isinstance(expr, sp.Pow):
            if not expr.exp.is_Rational:
                raise ValueError(f"interval compilation: a non-rational exponent in {expr}")
            return f"_iv.power({self.source(expr.base)}, {float(expr.exp)!r})"
        if isinstance(expr, (sp.sin, sp.cos)):
            which = 0 if isinstance(expr, sp.sin) else 1
            arg = expr.args[0]
            if self.is_constant(arg):
                return f"_iv.{type(expr).__name__}({self.source(arg)})"
            if arg not in self._trig:  # sin and cos of one argument: one pass
                name = f"sc{len(self._trig)}"
                self.lines.append(f"    {name} = _iv.sincos({self.source(arg)})")
                self._trig[arg] = name
            return f"{self._trig[arg]}[{which}]"
        raise ValueError(f"interval compilation: unsupported {type(expr).__name__} in {expr}")


def interval_source(arguments: Sequence[Any], outputs: Sequence[Any], name: str) -> str:
    """Source of ``def name(*arguments) -> list of intervals``, one per output expression."""
    import sympy as sp

    symbols = list(arguments)
    writer = _Writer({s: f"a{i}" for i, s in enumerate(symbols)})
    replacements, reduced = sp.cse(list(outputs), symbols=sp.numbered_symbols("_cse"))
    for i, (symbol, value) in enumerate(replacements):
        line = f"t{i} = {writer.source(value, top=True)}"
        if writer.is_constant(value):
            writer.prelude.append(line)
            writer.constant.add(symbol)
        else:
            writer.lines.append(f"    {line}")
        writer.names[symbol] = f"t{i}"
    outs = []
    for expr in reduced:
        free = expr.free_symbols - set(writer.names)
        if free:
            raise ValueError(f"interval compilation: unknown symbols {sorted(map(str, free))}")
        outs.append(writer.source(sp.sympify(expr)))
    lines = [*writer.prelude, f"def {name}({', '.join(f'a{i}' for i in range(len(symbols)))}):"]
    lines += writer.lines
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
