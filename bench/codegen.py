"""Turn sympy expressions into vectorised numpy functions, and cache them on disk.

Every generated function takes arrays whose last axis holds the joint variables
(``q`` of shape ``(..., n)``, ``qd`` of shape ``(..., n)``) and returns an array of
shape ``(..., *out_shape)``: one call evaluates a whole batch of configurations.
The generated source is plain numpy, written to a cache directory as a Python
module, so that a warm start imports it without touching sympy.

Integrity: the first line of a cache entry records its key, the sha256 of the
expressions it was generated from (:func:`expression_hash`), the sha256 of the
rest of its text and a keyed digest of the three (HMAC-SHA256 under the user's key,
:func:`rrbench.files.keyed_digest`). An entry is used only if its key is the one asked
for, its text matches its hash (one edited constant does not) and its keyed digest
holds (an entry rewritten with its plain hashes recomputed, by a process without the
user's key, does not), and it is executed from that verified text; otherwise it is
rebuilt. A process without the key (a worker under ``--sandbox``, which can write no
cache either) checks the plain hashes only. The expression hash is checked only
when asked (``RRBENCH_CODEGEN_VERIFY=1``, or ``verify=True``): that costs the
derivation a cache exists to avoid, and the key already hashes every source the
expressions come from.

Shipped entries: the package carries the entries of the models of the default
benchmark (:data:`SHIPPED`, package data written by ``python -m rrbench.shipped``),
so that a first run does not derive them with sympy (seconds to tens of seconds a
model). A miss in the cache directory is looked up there, under the same key and with
the same checks (the key names the sources, the integrity line the text; the
expressions again under ``RRBENCH_CODEGEN_VERIFY=1``); an entry whose sources changed
has another key and is simply not found.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from rrbench.files import atomic_write, keyed_digest, read_no_link, secret, verify_digest

#: Bump when the generated code changes shape, so that old caches are not reused.
CODEGEN_VERSION = "1"
#: Start of the integrity line that opens every cache entry.
HEADER_PREFIX = "# rrbench-codegen"
#: Environment variable that makes every cache hit re-derive and compare its expressions.
VERIFY_ENV = "RRBENCH_CODEGEN_VERIFY"
#: The entries shipped with the package (package data), looked up after the cache.
SHIPPED = Path(__file__).parent / "generated"
#: The text of every entry this process loaded or built, by file name.
_TEXTS: dict[str, str] = {}
#: While :func:`rrbench.shipped.model_entries` runs: the entries asked for (file name: text).
RECORDING: list[dict[str, str]] = []


@dataclass(frozen=True)
class FunctionDef:
    """One function to generate.

    ``args`` maps each argument name to the sympy symbols that its last axis holds,
    in order; ``expr`` is a sympy scalar or Matrix (a column Matrix gives a vector
    output of shape ``(k,)``, other matrices keep their ``(r, c)`` shape).
    """

    args: Sequence[tuple[str, Sequence[Any]]]
    expr: Any
    vector: bool = True
    doc: str = ""


def cache_dir() -> Path:
    """Directory of generated modules: ``$RRBENCH_CACHE_DIR``, else ``$XDG_CACHE_HOME/rrbench``."""
    env = os.environ.get("RRBENCH_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rrbench"


def _function_source(name: str, fdef: FunctionDef) -> str:
    import sympy
    from sympy.printing.numpy import NumPyPrinter

    # Rename the argument symbols to safe local names (a joint may be called anything).
    local: dict[Any, Any] = {}
    lines_unpack: list[str] = []
    for arg, symbols in fdef.args:
        for i, sym in enumerate(symbols):
            loc = sympy.Symbol(f"{arg}_{i}")
            local[sym] = loc
            lines_unpack.append(f"    {arg}_{i} = {arg}[..., {i}]")

    expr = fdef.expr
    if isinstance(expr, sympy.MatrixBase):
        shape: tuple[int, ...] = tuple(expr.shape)
        if fdef.vector and shape[1] == 1:
            shape = (shape[0],)
        entries = list(expr)
    else:
        shape = ()
        entries = [sympy.sympify(expr)]
    entries = [sympy.sympify(e).xreplace(local) for e in entries]

    replacements, reduced = sympy.cse(entries, symbols=sympy.numbered_symbols("t_"))
    printer = NumPyPrinter({"fully_qualified_modules": True, "allow_unknown_functions": False})

    first = fdef.args[0][0]
    lines = [f"def {name}({', '.join(a for a, _ in fdef.args)}):"]
    if fdef.doc:
        lines.append(f'    """{fdef.doc}"""')
    for arg, _ in fdef.args:
        lines.append(f"    {arg} = numpy.asarray({arg}, dtype=float)")
    if len(fdef.args) > 1:
        lines.append(
            "    batch = numpy.broadcast_shapes("
            + ", ".join(f"{a}.shape[:-1]" for a, _ in fdef.args)
            + ")"
        )
    else:
        lines.append(f"    batch = {first}.shape[:-1]")
    lines.extend(lines_unpack)
    for sym, sub in replacements:
        lines.append(f"    {sym} = {printer.doprint(sub)}")
    lines.append(f"    out = numpy.zeros(batch + {shape!r})")
    for flat, value in enumerate(reduced):
        if value == 0:
            continue
        index = _unravel(flat, shape)
        lines.append(f"    out[(...,) + {index!r}] = {printer.doprint(value)}")
    lines.append("    return out")
    return "\n".join(lines)


def _unravel(flat: int, shape: tuple[int, ...]) -> tuple[int, ...]:
    if not shape:
        return ()
    index = []
    for dim in reversed(shape):
        index.append(flat % dim)
        flat //= dim
    return tuple(reversed(index))


def generate_source(functions: Mapping[str, FunctionDef], header: str = "") -> str:
    """Python source of a module defining every function of ``functions``."""
    parts = [f'"""Generated by rrbench.codegen (version {CODEGEN_VERSION}). {header}"""', ""]
    parts.append("import numpy")
    parts.append("")
    for name, fdef in functions.items():
        parts.append("")
        parts.append(_function_source(name, fdef))
        parts.append("")
    return "\n".join(parts)


def source_key(*parts: str) -> str:
    """Stable cache key: sha256 over the parts and the code generator's own version."""
    digest = hashlib.sha256(CODEGEN_VERSION.encode())
    for part in parts:
        digest.update(b"\0")
        digest.update(part.encode())
    return digest.hexdigest()[:24]


def expression_hash(functions: Mapping[str, FunctionDef]) -> str:
    """sha256 over every function's name, argument symbols, expression (sympy srepr)
    and output form: what a cache entry was generated from."""
    import sympy

    digest = hashlib.sha256()
    for name in sorted(functions):
        fdef = functions[name]
        args = [(arg, [str(sym) for sym in symbols]) for arg, symbols in fdef.args]
        digest.update(repr((name, args, fdef.vector)).encode())
        digest.update(sympy.srepr(fdef.expr).encode())
    return digest.hexdigest()


def _text_hash(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _with_header(key: str, expressions: str, source: str) -> str:
    """``source`` preceded by its integrity line (see the module docstring)."""
    text = _text_hash(source)
    mac = keyed_digest("codegen", key, expressions, text) or "-"
    line = f"{HEADER_PREFIX} key={key} expressions={expressions} text={text} mac={mac}"
    return f"{line}\n{source}"


def _verified(text: str, key: str, keyed: bool = True) -> tuple[str, str] | None:
    """(expression hash, body) of a cache entry whose header holds, else None.

    The header holds when its key is ``key``, the body's sha256 is its ``text`` and,
    where this process has the user's key (:func:`rrbench.files.secret`) and ``keyed`` (an
    entry of the cache, not one shipped with the package), its ``mac`` is the keyed
    digest of key, expression hash and text hash: an entry rewritten with its plain
    hashes recomputed, by a process without the user's key, does not hold.
    """
    head, _, body = text.partition("\n")
    fields = dict(f.split("=", 1) for f in head.split()[2:] if "=" in f)
    if not head.startswith(HEADER_PREFIX + " ") or fields.get("key") != key:
        return None
    if fields.get("text") != _text_hash(body) or "expressions" not in fields:
        return None
    if (
        keyed
        and secret() is not None
        and not verify_digest(
            fields.get("mac"), "codegen", key, fields["expressions"], fields["text"]
        )
    ):
        return None
    return fields["expressions"], body


def _import_text(text: str, path: Path, module_name: str) -> ModuleType:
    """A module executed from ``text`` (already verified), named ``module_name``."""
    spec = importlib.util.spec_from_loader(module_name, loader=None, origin=str(path))
    assert spec is not None
    module = importlib.util.module_from_spec(spec)
    module.__file__ = str(path)
    exec(compile(text, str(path), "exec"), module.__dict__)
    return module


def load_or_build(
    key: str,
    prefix: str,
    build: Callable[[], Mapping[str, FunctionDef]],
    required: Sequence[str] = (),
    verify: bool | None = None,
) -> ModuleType:
    """Import the generated module for ``key`` from the cache, building it on a miss.

    ``build`` is called only on a miss; its functions are generated, written
    atomically (temporary file then rename, so concurrent workers never read a
    half-written module) with their integrity line, and imported. A cache entry
    whose integrity line does not hold (see the module docstring), that does not
    import, or that lacks one of the ``required`` functions, is rebuilt; with
    ``verify`` (default: ``$RRBENCH_CODEGEN_VERIFY`` set to 1) so is one whose
    expressions differ from those ``build`` derives now.
    """
    directory = cache_dir()
    name = f"{prefix}_{key}.py"
    path = directory / name
    module_name = f"rrbench_generated_{prefix.replace('-', '_')}_{key}"
    if module_name in sys.modules:
        for asked in RECORDING:
            asked[name] = _TEXTS.get(name, "")
        return sys.modules[module_name]
    if verify is None:
        verify = os.environ.get(VERIFY_ENV, "") == "1"
    functions = build() if verify else None
    expected = expression_hash(functions) if functions is not None else None
    for place in (path, SHIPPED / name):  # the cache, then the package's own entries
        try:
            text = read_no_link(place).decode("utf-8")  # a link is not read
            # the cache's entries carry the user's keyed digest; the package's own are
            # installed code, trusted as the rest of the package
            entry = _verified(text, key, keyed=place == path)
        except (OSError, UnicodeDecodeError):
            continue
        if entry is None or (expected is not None and entry[0] != expected):
            continue
        try:
            module = _import_text(text, place, module_name)
        except Exception:  # a damaged entry: try the next, else rebuild it
            continue
        if all(callable(getattr(module, f, None)) for f in required):
            sys.modules[module_name] = module
            _remember(name, text)
            return module
    functions = build() if functions is None else functions
    source = generate_source(functions, header=f"key {key}")
    text = _with_header(key, expression_hash(functions), source)
    try:
        directory.mkdir(parents=True, exist_ok=True)  # the user's cache may be a link
        if os.path.islink(path):  # a link where the entry goes: removed, never written through
            os.unlink(path)
        atomic_write(path, text)
    except OSError:  # a read-only cache (a sandboxed worker): used from memory, not kept
        pass
    module = _import_text(text, path, module_name)
    sys.modules[module_name] = module
    _remember(name, text)
    return module


def _remember(name: str, text: str) -> None:
    _TEXTS[name] = text
    for asked in RECORDING:
        asked[name] = text
