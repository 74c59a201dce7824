"""Generated numpy code (bench/codegen.py): values, batch shapes, the on-disk cache."""

from __future__ import annotations

import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from rrbench import codegen, shipped
from rrbench.codegen import FunctionDef, generate_source, load_or_build, source_key

# A joint may be called anything: a Python keyword and a dotted name must not leak
# into the generated source.
A, B, C = sp.symbols("lambda x.y c")
V = sp.symbols("v0:3")


def _compile(functions: dict[str, FunctionDef]) -> dict[str, object]:
    namespace: dict[str, object] = {}
    exec(compile(generate_source(functions), "<generated>", "exec"), namespace)
    return namespace


def _pointwise(expr, symbols, points: np.ndarray) -> np.ndarray:
    """Reference values: sympy.lambdify at every point of the batch, one at a time."""
    ref = sp.lambdify(list(symbols), expr, "numpy")
    flat = points.reshape(-1, points.shape[-1])
    values = [np.asarray(ref(*row), dtype=float) for row in flat]
    return np.array(values).reshape(points.shape[:-1] + values[0].shape)


SCALAR = sp.sin(A) * sp.exp(B) + sp.sqrt(C**2 + 1) - A * B * C / 3
VECTOR = sp.Matrix([sp.cos(A + B), sp.atan2(B, C + 3), A**2 * sp.sin(A + B) - C])
MATRIX = sp.Matrix([[A * B, sp.cos(C)], [sp.sin(A + B) ** 2, A - 2 * C], [sp.tanh(B), B * C]])


@pytest.fixture
def functions():
    args = [("q", (A, B, C))]
    return _compile(
        {
            "scalar": FunctionDef(args, SCALAR, doc="A scalar."),
            "vector": FunctionDef(args, VECTOR),
            "matrix": FunctionDef(args, MATRIX, vector=False),
            "column": FunctionDef(args, VECTOR, vector=False),
        }
    )


@pytest.mark.parametrize(
    ("name", "expr", "shape"),
    [("scalar", SCALAR, ()), ("vector", VECTOR, (3,)), ("matrix", MATRIX, (3, 2))],
)
def test_single_point_matches_lambdify(functions, rng, name, expr, shape):
    q = rng.normal(size=3)
    out = functions[name](q)
    assert out.shape == shape
    expected = _pointwise(expr, (A, B, C), q).reshape(shape)
    np.testing.assert_allclose(out, expected, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize(
    ("name", "expr", "shape"),
    [("scalar", SCALAR, ()), ("vector", VECTOR, (3,)), ("matrix", MATRIX, (3, 2))],
)
def test_batch_matches_lambdify(functions, rng, name, expr, shape):
    q = rng.normal(size=(3, 2, 3))
    out = functions[name](q)
    assert out.shape == (3, 2) + shape
    expected = _pointwise(expr, (A, B, C), q).reshape((3, 2) + shape)
    np.testing.assert_allclose(out, expected, rtol=1e-13, atol=1e-14)
    # every batch entry equals the single-point evaluation
    for i in range(3):
        for j in range(2):
            np.testing.assert_allclose(out[i, j], functions[name](q[i, j]), rtol=1e-15)


def test_column_matrix_keeps_its_shape_without_vector(functions, rng):
    q = rng.normal(size=(3, 2, 3))
    assert functions["column"](q).shape == (3, 2, 3, 1)
    np.testing.assert_allclose(functions["column"](q)[..., 0], functions["vector"](q))


def test_plain_lists_are_accepted(functions):
    np.testing.assert_allclose(
        functions["vector"]([0.1, 0.2, 0.3]), functions["vector"](np.array([0.1, 0.2, 0.3]))
    )


def test_constant_and_zero_entries_broadcast():
    args = [("q", (A, B))]
    ns = _compile(
        {
            "mixed": FunctionDef(args, sp.Matrix([[0, 2.5], [A * B, sp.pi], [0, 0]]), vector=False),
            "const_scalar": FunctionDef(args, sp.Integer(7)),
            "zero_scalar": FunctionDef(args, sp.Integer(0)),
            "zero_vector": FunctionDef(args, sp.zeros(2, 1)),
            "empty": FunctionDef(args, sp.zeros(0, 1)),
        }
    )
    q = np.arange(12.0).reshape(3, 2, 2)
    mixed = ns["mixed"](q)
    assert mixed.shape == (3, 2, 3, 2)
    np.testing.assert_array_equal(mixed[..., 0, 0], 0.0)
    np.testing.assert_array_equal(mixed[..., 0, 1], 2.5)
    np.testing.assert_array_equal(mixed[..., 1, 0], q[..., 0] * q[..., 1])
    np.testing.assert_allclose(mixed[..., 1, 1], np.pi)
    np.testing.assert_array_equal(mixed[..., 2, :], 0.0)

    const = ns["const_scalar"](q)
    assert const.shape == (3, 2)
    np.testing.assert_array_equal(const, 7.0)
    assert ns["const_scalar"](q[0, 0]).shape == ()
    assert float(ns["const_scalar"](q[0, 0])) == 7.0

    zero = ns["zero_scalar"](q)
    assert zero.shape == (3, 2)
    np.testing.assert_array_equal(zero, 0.0)
    assert ns["zero_vector"](q).shape == (3, 2, 2)
    np.testing.assert_array_equal(ns["zero_vector"](q), 0.0)
    assert ns["empty"](q).shape == (3, 2, 0)


def test_two_arguments_broadcast_their_batch_shapes(rng):
    qs = sp.symbols("q0:2")
    qds = sp.symbols("qd0:2")
    expr = sp.Matrix(
        [
            sp.cos(qs[0]) * qds[0] * qds[1],  # both arguments
            qds[1] ** 2,  # velocity only
            sp.sin(qs[1]),  # position only
            sp.Float(1.5),  # neither
        ]
    )
    ns = _compile({"f": FunctionDef([("q", qs), ("qd", qds)], expr)})
    q = rng.normal(size=(3, 1, 2))
    qd = rng.normal(size=(2, 2))
    out = ns["f"](q, qd)
    assert out.shape == (3, 2, 4)
    ref = sp.lambdify([*qs, *qds], expr, "numpy")
    for i in range(3):
        for j in range(2):
            expected = np.asarray(ref(*q[i, 0], *qd[j]), dtype=float).ravel()
            np.testing.assert_allclose(out[i, j], expected, rtol=1e-14)
    # one unbatched argument broadcasts against a batched one, in either position
    assert ns["f"](q[0, 0], qd).shape == (2, 4)
    assert ns["f"](q, qd[0]).shape == (3, 1, 4)
    np.testing.assert_allclose(ns["f"](q[0, 0], qd)[1], out[0, 1], rtol=1e-15)
    with pytest.raises(ValueError):
        ns["f"](rng.normal(size=(3, 2)), rng.normal(size=(4, 2)))


def test_generated_source_is_plain_numpy():
    source = generate_source({"f": FunctionDef([("q", (A, B, C))], VECTOR)})
    assert "import numpy" in source
    assert "sympy" not in source.replace("Generated by rrbench.codegen", "")
    assert "lambda" not in source and "x.y" not in source
    compile(source, "<generated>", "exec")


# -- the on-disk cache --------------------------------------------------------------


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh cache directory, and no generated test module left in sys.modules."""
    monkeypatch.setenv("RRBENCH_CACHE_DIR", str(tmp_path))
    yield tmp_path
    for name in [m for m in sys.modules if m.startswith("rrbench_generated_cgtest")]:
        del sys.modules[name]


class _Build:
    """A build callable that counts its calls."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self) -> dict[str, FunctionDef]:
        self.calls += 1
        return {"f": FunctionDef([("q", (A, B))], sp.Matrix([A * B, A + 2 * B]))}


def _paths(key: str, tmp_path):
    path = tmp_path / f"cgtest_{key}.py"
    module_name = f"rrbench_generated_cgtest_{key}"
    return path, module_name


def _built_once(cache):
    """A fresh key's entry built into ``cache`` and its module dropped from sys.modules, so
    that the next load reads the file: (key, the file, the build, the file's text)."""
    key = source_key("test_codegen", uuid.uuid4().hex)
    path, module_name = _paths(key, cache)
    build = _Build()
    load_or_build(key, "cgtest", build)
    del sys.modules[module_name]
    return key, path, build, path.read_text()


def test_cache_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("RRBENCH_CACHE_DIR", str(tmp_path / "here"))
    assert codegen.cache_dir() == tmp_path / "here"
    monkeypatch.delenv("RRBENCH_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert codegen.cache_dir() == tmp_path / "xdg" / "rrbench"


def test_load_or_build_builds_on_a_miss_then_imports_from_disk(cache):
    key = source_key("test_codegen", uuid.uuid4().hex)
    path, module_name = _paths(key, cache)
    build = _Build()
    assert not path.exists()

    module = load_or_build(key, "cgtest", build)
    assert build.calls == 1
    assert path.exists()
    assert sys.modules[module_name] is module
    np.testing.assert_allclose(module.f([2.0, 3.0]), [6.0, 8.0])

    # same process: the imported module is reused
    assert load_or_build(key, "cgtest", build) is module
    assert build.calls == 1

    # a fresh process: nothing imported yet, the file is on disk
    del sys.modules[module_name]

    def must_not_build():
        raise AssertionError("build called on a cache hit")

    fresh = load_or_build(key, "cgtest", must_not_build)
    assert fresh is not module
    assert sys.modules[module_name] is fresh
    np.testing.assert_allclose(fresh.f(np.array([[2.0, 3.0], [1.0, -1.0]])), [[6, 8], [-1, -1]])
    assert not list(cache.glob("*.tmp"))  # written atomically, no leftovers


def test_corrupted_cache_entry_is_rebuilt(cache):
    key, path, build, good = _built_once(cache)

    garbage = "def f(q:\n    this is not python ((( \x00\n" * 7
    assert len(garbage) != len(good)  # no stale bytecode can match it
    path.write_text(garbage)

    module = load_or_build(key, "cgtest", build)
    assert build.calls == 2
    np.testing.assert_allclose(module.f([2.0, 3.0]), [6.0, 8.0])
    assert path.read_text() == good
    compile(path.read_text(), str(path), "exec")


def test_different_keys_and_prefixes_are_different_files(cache):
    k1 = source_key("test_codegen", uuid.uuid4().hex)
    k2 = source_key("test_codegen", uuid.uuid4().hex)
    build = _Build()
    m1 = load_or_build(k1, "cgtest", build)
    m2 = load_or_build(k2, "cgtest", build)
    m3 = load_or_build(k1, "cgtest-other", build)
    assert build.calls == 3
    assert len({id(m1), id(m2), id(m3)}) == 3
    assert (cache / f"cgtest-other_{k1}.py").exists()
    del sys.modules[f"rrbench_generated_cgtest_other_{k1}"]


def test_source_key_changes_when_any_part_changes():
    parts = ["module", "Class", "params", "source"]
    key = source_key(*parts)
    assert key == source_key(*parts)  # stable
    assert len(key) == 24 and all(c in "0123456789abcdef" for c in key)
    for i in range(len(parts)):
        changed = list(parts)
        changed[i] += "x"
        assert source_key(*changed) != key, i
    assert source_key(*parts[:-1]) != key  # a part removed
    assert source_key(*parts, "") != key  # a part added, even an empty one
    assert source_key("ab", "c") != source_key("a", "bc")  # parts are separated
    assert source_key(*reversed(parts)) != key  # order matters


def test_source_key_depends_on_codegen_version(monkeypatch):
    key = source_key("a", "b")
    monkeypatch.setattr(codegen, "CODEGEN_VERSION", codegen.CODEGEN_VERSION + "-next")
    assert source_key("a", "b") != key


def test_cache_entry_missing_a_required_function_is_rebuilt(tmp_path, monkeypatch):
    import sympy

    from rrbench import codegen

    monkeypatch.setenv("RRBENCH_CACHE_DIR", str(tmp_path))
    x = sympy.Symbol("x")
    calls = []

    def build():
        calls.append(1)
        return {"double": codegen.FunctionDef([("q", [x])], 2 * x)}

    key = codegen.source_key("missing-function-test")
    (tmp_path / f"t_{key}.py").write_text("import numpy\n")  # valid Python, no functions
    module = codegen.load_or_build(key, "t", build, required=("double",))
    assert calls == [1]
    assert module.double(np.array([3.0])) == 6.0


def test_an_edited_constant_is_caught_and_rebuilt(cache):
    """A cache entry whose text no longer matches its recorded hash is not used."""
    key, path, build, good = _built_once(cache)
    assert good.startswith(f"{codegen.HEADER_PREFIX} key={key} expressions=")
    edited = good.replace("2 * q_1", "3 * q_1").replace("2*q_1", "3*q_1")
    assert edited != good
    path.write_text(edited)

    module = load_or_build(key, "cgtest", build)
    assert build.calls == 2  # rebuilt, not served
    np.testing.assert_allclose(module.f([2.0, 3.0]), [6.0, 8.0])
    assert path.read_text() == good


def test_an_entry_under_another_key_is_not_used(cache):
    k1 = source_key("test_codegen", uuid.uuid4().hex)
    k2 = source_key("test_codegen", uuid.uuid4().hex)
    build = _Build()
    load_or_build(k1, "cgtest", build)
    p1, _ = _paths(k1, cache)
    p2, name2 = _paths(k2, cache)
    p2.write_text(p1.read_text())  # a valid entry, copied over another key's file
    load_or_build(k2, "cgtest", build)
    assert build.calls == 2
    assert f"key={k2} " in p2.read_text().partition("\n")[0]
    del sys.modules[name2]


def test_verify_rebuilds_an_entry_whose_expressions_changed(cache, monkeypatch):
    key = source_key("test_codegen", uuid.uuid4().hex)
    path, module_name = _paths(key, cache)
    load_or_build(key, "cgtest", _Build())
    del sys.modules[module_name]

    def other():
        return {"f": FunctionDef([("q", (A, B))], sp.Matrix([A * B, A + 5 * B]))}

    # without verification the key is trusted (it hashes the expressions' sources)
    assert load_or_build(key, "cgtest", other).f([2.0, 3.0])[1] == 8.0
    del sys.modules[module_name]
    monkeypatch.setenv(codegen.VERIFY_ENV, "1")
    assert load_or_build(key, "cgtest", other).f([2.0, 3.0])[1] == 17.0
    assert codegen.expression_hash(other()) in path.read_text().partition("\n")[0]
    del sys.modules[module_name]


def _fresh_models(monkeypatch, tmp_path):
    """Forget every generated model module (a new process), with an empty cache."""
    monkeypatch.setenv("RRBENCH_CACHE_DIR", str(tmp_path / "empty-cache"))
    for name in [m for m in sys.modules if m.startswith("rrbench_generated_")]:
        monkeypatch.delitem(sys.modules, name)


def test_the_shipped_entries_are_those_of_the_default_models_and_verify():
    """bench/generated/ holds exactly the entries the default benchmark's models load,
    each one whose integrity line holds; regenerate with ``python -m rrbench.shipped``
    after a change to a model, bench/model.py or bench/codegen.py."""
    wanted = shipped.model_entries(shipped.default_models())
    files = {p.name: p.read_text() for p in codegen.SHIPPED.glob("*.py")}
    assert sorted(files) == sorted(wanted), "stale: run python -m rrbench.shipped"
    for name, text in files.items():
        key = name.rsplit("_", 1)[1].removesuffix(".py")
        assert codegen._verified(text, key, keyed=False) is not None, name


def test_a_first_run_loads_the_shipped_models_without_sympy(tmp_path, monkeypatch):
    import rrbench.model
    from rrbench.manipulator import MANIPULATORS

    _fresh_models(monkeypatch, tmp_path)

    def no_derivation(spec):
        raise AssertionError("derived with sympy although the entry is shipped")

    monkeypatch.setattr(rrbench.model, "derive", no_derivation)
    for identity in shipped.default_models():
        model = MANIPULATORS.create(identity)
        q = model.initial_configuration()
        assert np.all(np.isfinite(model.task(q)))
        assert Path(model._generated.__file__).parent == codegen.SHIPPED
    assert not (tmp_path / "empty-cache").exists()  # nothing derived, nothing written


def test_verify_rederives_a_shipped_entry_and_accepts_it(tmp_path, monkeypatch):
    from rrbench.manipulator import MANIPULATORS

    _fresh_models(monkeypatch, tmp_path)
    monkeypatch.setenv(codegen.VERIFY_ENV, "1")
    identity = next(m for m in shipped.default_models() if m.startswith("planar-nr"))
    model = MANIPULATORS.create(identity)
    model.task(model.initial_configuration())
    # re-derived, the same expressions: the shipped entry is used, none is written
    assert Path(model._generated.__file__).parent == codegen.SHIPPED
    assert not (tmp_path / "empty-cache").exists()


def _forged(good: str, key: str) -> str:
    """``good`` with one constant changed and its plain hashes recomputed, as a plugin
    without the user's key can: the expression hash kept, the text hash redone."""
    head, _, body = good.partition("\n")
    body = body.replace("2 * q_1", "3 * q_1").replace("2*q_1", "3*q_1")
    fields = dict(f.split("=", 1) for f in head.split()[2:])
    text = codegen._text_hash(body)
    line = f"{codegen.HEADER_PREFIX} key={key} expressions={fields['expressions']} text={text}"
    return f"{line} mac={fields['mac']}\n{body}"


@pytest.mark.parametrize("verify", ["0", "1"])
def test_an_entry_rewritten_with_its_plain_hashes_recomputed_is_rebuilt(cache, monkeypatch, verify):
    monkeypatch.setenv(codegen.VERIFY_ENV, verify)
    key, path, build, good = _built_once(cache)
    assert " mac=" in good.partition("\n")[0] and " mac=-" not in good
    path.write_text(_forged(good, key))
    assert codegen._verified(_forged(good, key), key) is None  # the keyed digest fails
    module = load_or_build(key, "cgtest", build)
    np.testing.assert_allclose(module.f([2.0, 3.0]), [6.0, 8.0])  # not the forged 3 * q_1
    assert path.read_text() == good


def test_a_linked_entry_is_not_read_nor_written_through(cache, tmp_path):
    key, path, build, good = _built_once(cache)
    victim = tmp_path / "victim.py"
    victim.write_text(good)  # a valid entry, elsewhere
    path.unlink()
    path.symlink_to(victim)
    module = load_or_build(key, "cgtest", build)
    assert build.calls == 2  # the link is not read as a cache hit
    np.testing.assert_allclose(module.f([2.0, 3.0]), [6.0, 8.0])
    assert not path.is_symlink() and victim.read_text() == good


def test_a_cache_directory_that_is_a_link_is_used(tmp_path, monkeypatch):
    real = tmp_path / "real-cache"
    real.mkdir()
    (tmp_path / "cache").symlink_to(real)  # ~/.cache on another disk, say
    monkeypatch.setenv("RRBENCH_CACHE_DIR", str(tmp_path / "cache"))
    key = source_key("test_codegen", uuid.uuid4().hex)
    module = load_or_build(key, "cgtest", _Build())
    np.testing.assert_allclose(module.f([2.0, 3.0]), [6.0, 8.0])
    assert list(real.glob(f"cgtest_{key}.py"))
    del sys.modules[module.__name__]
