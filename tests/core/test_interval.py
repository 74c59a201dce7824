"""rrbench.interval: every operation encloses the exact range of its arguments' boxes
(checked against dense samples), rounding outward; compiled sympy expressions do too."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from rrbench import interval as iv


def _boxes(rng, n=200, scale=3.0, positive=False):
    a = rng.normal(scale=scale, size=n)
    b = a + rng.exponential(scale=scale / 3, size=n)
    if positive:
        a, b = np.abs(a) + 1e-3, np.abs(a) + 1e-3 + (b - a)
    return iv.interval(a, b)


def _samples(box, rng, k=400):
    t = rng.random((k, box.shape[1]))
    inside = box[0] + t * (box[1] - box[0])
    return np.concatenate([box, inside])  # the end points too


def _encloses(box, values):
    assert np.all(values >= box[0]) and np.all(values <= box[1])


@pytest.mark.parametrize(
    "name, fun, exact, positive",
    [
        ("add", lambda a, b: iv.add(a, b), lambda x, y: x + y, False),
        ("sub", lambda a, b: iv.sub(a, b), lambda x, y: x - y, False),
        ("neg", lambda a, b: iv.neg(a), lambda x, y: -x, False),
        ("scale by 4 (exact)", lambda a, b: iv.scale(4.0, a), lambda x, y: 4.0 * x, False),
        ("scale by -2 (exact)", lambda a, b: iv.scale(-2.0, a), lambda x, y: -2.0 * x, False),
        ("mul", lambda a, b: iv.mul(a, b), lambda x, y: x * y, False),
        ("scale", lambda a, b: iv.scale(-2.5, a), lambda x, y: -2.5 * x, False),
        ("shift", lambda a, b: iv.shift(1e8, a), lambda x, y: 1e8 + x, False),
        ("square", lambda a, b: iv.power(a, 2), lambda x, y: x**2, False),
        ("cube", lambda a, b: iv.power(a, 3), lambda x, y: x**3, False),
        ("fourth", lambda a, b: iv.power(a, 4), lambda x, y: x**4, False),
        ("sqrt", lambda a, b: iv.power(a, 0.5), lambda x, y: np.sqrt(x), True),
        ("-3/2", lambda a, b: iv.power(a, -1.5), lambda x, y: x**-1.5, True),
        ("1/6", lambda a, b: iv.power(a, 1 / 6), lambda x, y: x ** (1 / 6), True),
        ("reciprocal", lambda a, b: iv.power(a, -1), lambda x, y: 1 / x, True),
        ("sin", lambda a, b: iv.sin(a), lambda x, y: np.sin(x), False),
        ("cos", lambda a, b: iv.cos(a), lambda x, y: np.cos(x), False),
        ("sincos: sin", lambda a, b: iv.sincos(a)[0], lambda x, y: np.sin(x), False),
        ("sincos: cos", lambda a, b: iv.sincos(a)[1], lambda x, y: np.cos(x), False),
    ],
)
def test_each_operation_encloses_its_range(name, fun, exact, positive):
    rng = np.random.default_rng(3)
    a, b = _boxes(rng, positive=positive), _boxes(rng)
    out = fun(a, b)
    xa, xb = _samples(a, rng), _samples(b, rng)
    with np.errstate(all="ignore"):
        _encloses(out, exact(xa, xb))


def test_a_division_by_an_interval_holding_zero_is_unbounded():
    out = iv.reciprocal(iv.interval([-1.0, 1.0], [1.0, 2.0]))
    assert out[0, 0] == -math.inf and out[1, 0] == math.inf
    assert out[0, 1] <= 0.5 <= 1.0 <= out[1, 1]


def test_sin_of_a_wide_interval_is_the_whole_range_and_results_round_outward():
    out = iv.sin(iv.interval([0.0, 1.0], [7.0, 1.0]))
    np.testing.assert_array_equal(out[:, 0], [-1.0, 1.0])
    assert out[0, 1] < math.sin(1.0) < out[1, 1]  # a point, widened
    third = iv.mul(iv.point(1.0), iv.point(0.1))
    assert third[0, 0] < 0.1 < third[1, 0]


def test_a_compiled_expression_encloses_its_range(tmp_path, monkeypatch):
    monkeypatch.setenv("RRBENCH_CACHE_DIR", str(tmp_path))
    x, y = sp.symbols("x y", real=True)
    expr = sp.sqrt((x - 2 * sp.cos(y)) ** 2 + 1) * sp.sin(x * y) - x**3 / (3 + y**2)
    expr += sp.sin(sp.pi / 5) * sp.cos(x * y) + sp.cos(y + sp.pi / 6) * sp.sin(y + sp.pi / 6)
    fun = iv.compile_intervals("test-expression", lambda: ([x, y], [expr, sp.diff(expr, x)]))
    assert list(tmp_path.glob("interval_*.py"))  # cached on disk
    rng = np.random.default_rng(5)
    bx, by = _boxes(rng, scale=1.0), _boxes(rng, scale=1.0)
    value, slope = fun(bx, by)
    exact = sp.lambdify([x, y], [expr, sp.diff(expr, x)], "numpy")
    sx, sy = _samples(bx, rng), _samples(by, rng)
    got = exact(sx, sy)
    _encloses(value, got[0])
    _encloses(slope, got[1])


def test_an_unsupported_expression_is_refused():
    x = sp.symbols("x")
    with pytest.raises(ValueError, match="unsupported"):
        iv.interval_source([x], [sp.exp(x)], "f")


def test_only_exact_scalings_skip_the_widening():
    """k = +-2^j, j >= 0, is exact; 0.5 (which can round a subnormal) and 3 are widened."""
    x = iv.point(0.1)
    for k in (1.0, 2.0, -4.0, 1024.0):
        assert np.array_equal(iv.scale(k, x)[:, 0], [k * 0.1, k * 0.1])
    for k in (0.5, 3.0, -0.25):
        out = iv.scale(k, x)[:, 0]
        assert out[0] < k * 0.1 < out[1]
    tiny = iv.point(5e-324)  # the smallest subnormal: halving it rounds to 0
    assert iv.scale(0.5, tiny)[0, 0] < 0.0 < iv.scale(0.5, tiny)[1, 0]


def test_constants_are_computed_once_when_the_module_loads():
    x = sp.symbols("x", real=True)
    source = iv.interval_source([x], [sp.sin(x + sp.pi / 6) * sp.sqrt(3) - x], "f")
    body = source.split("def f", 1)[1]
    assert "3.14159" not in body and "point(3.0)" not in body  # pi/6 and sqrt(3) hoisted
    assert "_iv.sub(" in body  # a - b, not a + (-1) b
