"""Every docstring of ``bench/``, ``methods/`` and ``manipulators/`` is in the package's one
markup style (reST inline markup in prose, see ``docs/contributing.md``), and every
cross-reference it makes to the package names something that exists.

The check reads the sources with :mod:`ast` (nothing is imported) and names each offence
as ``path:line: what``.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("bench", "methods", "manipulators")
#: The import root the folders install under (pyproject.toml's package-dir), longest first.
IMPORT_NAMES = {
    "rrbench.methods": "methods",
    "rrbench.manipulators": "manipulators",
    "rrbench": "bench",
}

#: The Python-domain roles the docstrings use; any other ``:name:`` role is a typo or a
#: foreign dialect.
ROLES = frozenset({"mod", "func", "class", "meth", "attr", "data", "exc", "obj"})

_LITERAL = re.compile(r"``\S(?:.*?\S)?``", re.S)
_ROLE = re.compile(r":([A-Za-z][\w-]*(?::[A-Za-z][\w-]*)?):`([^`]*)`")
_HYPERLINK = re.compile(r"`[^`]+`__?(?!\w)")
_SECTION = re.compile(
    r"^\s*(Args|Arguments|Parameters|Params|Other Parameters|Keyword Args|Keyword Arguments"
    r"|Returns?|Yields?|Raises|Attributes|Examples?|Notes?|See Also|Warnings?|Todo"
    r"|References)\s*:\s*$"
)
_UNDERLINE = re.compile(r"^\s*([-=~^*+#])\1{2,}\s*$")
_FIELD = re.compile(r"^\s*:(param|parameter|arg|type|returns?|rtype|raises?|yields?)\b")
_HEADING = re.compile(r"^\s*#{1,6}\s+\S")
_FENCE = re.compile(r"^\s*(```|~~~)")
_MARKDOWN_LINK = re.compile(r"\[[^\]\n]+\]\((?:https?://|\.{0,2}/)[^)\s]*\)")


def _line_of(text: str, position: int) -> int:
    return text.count("\n", 0, position)


def markup_problems(text: str) -> list[tuple[int, str]]:
    """Offences against the house style in one docstring, as ``(line offset, message)``.

    The line offset counts from the docstring's first line. Flagged: a single-backtick span
    that is neither a role's target nor a hyperlink (Markdown code; write ``literal``), an
    unclosed ``literal``, a role outside :data:`ROLES`, Google section headers
    (``Args:`` alone on a line), numpydoc or heading underlines, Sphinx field lists
    (``:param x:``), Markdown headings, fenced code and links.
    """
    problems: list[tuple[int, str]] = []
    lines = text.split("\n")
    for number, line in enumerate(lines):
        if _FENCE.match(line):
            problems.append((number, "Markdown fenced code: indent a literal block after '::'"))
        elif _HEADING.match(line):
            problems.append((number, "Markdown heading: docstrings have no headings"))
        if _SECTION.match(line):
            section = line.strip().rstrip(":").strip()
            problems.append((number, f"Google-style section '{section}:': say it in prose"))
        if _FIELD.match(line):
            problems.append((number, "field list (':param x:'): say it in prose"))
        if number and lines[number - 1].strip() and _UNDERLINE.match(line):
            problems.append((number, "underlined section (numpydoc or heading): use prose"))
        for link in _MARKDOWN_LINK.finditer(line):
            problems.append((number, f"Markdown link {link.group(0)!r}: use `text <url>`_"))

    if text.count("``") % 2:
        where = text.rfind("``")
        problems.append((_line_of(text, where), "unclosed ``literal``"))
    # Blank out what is allowed (same length, so positions keep their lines), then any
    # backtick left is Markdown-style code or a default-role span.
    rest = _LITERAL.sub(lambda m: " " * len(m.group(0)), text)
    for role in _ROLE.finditer(rest):
        if role.group(1) not in ROLES:
            problems.append((_line_of(rest, role.start()), f"unknown role ':{role.group(1)}:'"))
    rest = _ROLE.sub(lambda m: " " * len(m.group(0)), rest)
    rest = _HYPERLINK.sub(lambda m: " " * len(m.group(0)), rest)
    for tick in re.finditer(r"`[^`\n]*`?", rest):
        span = tick.group(0)
        problems.append(
            (_line_of(rest, tick.start()), f"single-backtick {span!r}: write ``literal``")
        )
    return problems


def _module_file(dotted: str, root: Path) -> Path | None:
    """The file of the module ``dotted`` (``rrbench.run.runner``) in the tree at ``root``."""
    for name, folder in IMPORT_NAMES.items():
        if dotted == name or dotted.startswith(name + "."):
            dotted = folder + dotted[len(name) :]
            break
    else:
        return None
    base = root.joinpath(*dotted.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _top_level(tree: ast.Module) -> dict[str, ast.AST]:
    """The names a module binds at its top level (defs, classes, assignments, imports)."""
    names: dict[str, ast.AST] = {}

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                names[node.name] = node
            elif isinstance(node, ast.Assign | ast.AnnAssign | ast.AugAssign):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for target in targets:
                    for name in ast.walk(target):
                        if isinstance(name, ast.Name):
                            names[name.id] = node
            elif isinstance(node, ast.Import | ast.ImportFrom):
                for alias in node.names:
                    names[(alias.asname or alias.name).split(".")[0]] = node
            elif isinstance(node, ast.If | ast.Try | ast.With):
                for block in ("body", "orelse", "finalbody", "handlers"):
                    for part in getattr(node, block, []):
                        visit(part.body if isinstance(part, ast.ExceptHandler) else [part])

    visit(tree.body)
    return names


def _all_names(tree: ast.Module) -> set[str]:
    """Every name a module binds anywhere, attributes of ``self`` included."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.alias):
            names.add((node.asname or node.name).split(".")[0])
        elif isinstance(node, ast.arg):
            names.add(node.arg)
    return names


def resolves(target: str, root: Path) -> bool:
    """Whether a qualified target (``rrbench.run.runner.run``) names a module or a name in one."""
    parts = target.split(".")
    for cut in range(len(parts), 0, -1):
        path = _module_file(".".join(parts[:cut]), root)
        if path is None:
            continue
        rest = parts[cut:]
        if not rest:
            return True
        bound = _top_level(ast.parse(path.read_text(encoding="utf-8")))
        node = bound.get(rest[0])
        if node is None:
            return False
        return len(rest) == 1 or _has_member(node, rest[1])
    return False


def _has_member(node: ast.AST, name: str) -> bool:
    """Whether ``name`` can be an attribute of what ``node`` binds (checked for a class only)."""
    if not isinstance(node, ast.ClassDef):
        return True
    members = {
        bound
        for statement in node.body
        for bound in _all_names(ast.Module(body=[statement], type_ignores=[]))
    }
    # An inherited member is not in the class body: accept it when the class has bases.
    return name in members or bool(node.bases)


def reference_problems(text: str, tree: ast.Module, root: Path) -> list[tuple[int, str]]:
    """Roles whose target does not exist, as ``(line offset, message)``.

    A target qualified with one of :data:`PACKAGES` must name a module of the tree or a name
    it binds; an unqualified one must be bound somewhere in its own module, and
    ``Class.member`` of a class of the module must be a member of it.
    """
    problems: list[tuple[int, str]] = []
    local = None
    top = _top_level(tree)
    for role in _ROLE.finditer(_LITERAL.sub(lambda m: " " * len(m.group(0)), text)):
        target = role.group(2).strip().lstrip("~.")
        target = target.split("<")[-1].rstrip(">").strip()  # :func:`title <target>`
        head = target.split(".")[0]
        if head == "rrbench":
            ok = resolves(target, root)
        elif "." in target:
            if head not in top:
                continue  # another library's name, ``html.escape``
            ok = _has_member(top[head], target.split(".")[1])
        else:
            local = _all_names(tree) if local is None else local
            ok = head in local
        if not ok:
            problems.append((_line_of(text, role.start()), f"{role.group(0)} names nothing"))
    return problems


def docstrings(tree: ast.Module) -> list[tuple[int, str]]:
    """Each docstring of a module (module, classes, functions) with its first line number."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if (
                body
                and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)
            ):
                found.append((body[0].value.lineno, body[0].value.value))
    return sorted(found)


def check_source(source: str, label: str, root: Path = ROOT) -> list[str]:
    """Every offence of one module's docstrings, each as ``label:line: message``."""
    tree = ast.parse(source)
    report = []
    for first, text in docstrings(tree):
        found = markup_problems(text) + reference_problems(text, tree, root)
        report += [f"{label}:{first + offset}: {message}" for offset, message in sorted(found)]
    return report


def package_modules(root: Path = ROOT) -> list[Path]:
    """The Python modules of :data:`PACKAGES`, sorted."""
    return sorted(path for package in PACKAGES for path in (root / package).rglob("*.py"))


def test_every_docstring_is_in_the_house_style():
    report = []
    for path in package_modules():
        label = path.relative_to(ROOT).as_posix()
        report += check_source(path.read_text(encoding="utf-8"), label)
    assert not report, f"{len(report)} docstring offences:\n" + "\n".join(report)


def test_the_packages_have_modules_to_check():
    modules = package_modules()
    assert {path.relative_to(ROOT).parts[0] for path in modules} == set(PACKAGES)
    assert len(modules) > 50


# -- the check fails where it should -------------------------------------------------------

BAD = {
    "single backtick": ('"""Return the `value`."""\n', 1, "single-backtick '`value`'"),
    "unclosed literal": ('"""x\n\nThe ``value` here."""\n', 3, "unclosed ``literal``"),
    "google args": (
        'def f(x):\n    """Add one.\n\n    Args:\n        x: a number.\n    """\n',
        4,
        "Google-style section 'Args:'",
    ),
    "google returns": (
        '"""Add one.\n\nReturns:\n    the sum.\n"""\n',
        3,
        "Google-style section 'Returns:'",
    ),
    "numpydoc": (
        '"""Add one.\n\nParameters\n----------\nx : float\n"""\n',
        4,
        "underlined section",
    ),
    "field list": ('"""Add one.\n\n:param x: a number\n"""\n', 3, "field list"),
    "markdown heading": ('"""Add one.\n\n## Details\n"""\n', 3, "Markdown heading"),
    "markdown fence": ('"""Add one.\n\n```python\nf(1)\n```\n"""\n', 3, "Markdown fenced code"),
    "markdown link": ('"""See [the docs](https://example.org)."""\n', 1, "Markdown link"),
    "unknown role": ('"""See :fun:`run`."""\ndef run():\n    pass\n', 1, "unknown role ':fun:'"),
    "stale qualified": ('"""See :func:`rrbench.run.runner.no_such`."""\n', 1, "names nothing"),
    "stale member": (
        '"""See :meth:`rrbench.problem.StepProblem.no_such`."""\n',
        1,
        "names nothing",
    ),
    "stale local member": (
        '"""See :meth:`Solver.no_such`."""\nclass Solver:\n    def step(self):\n        pass\n',
        1,
        "names nothing",
    ),
    "stale module": ('"""See :mod:`rrbench.no_such_module`."""\n', 1, "names nothing"),
    "stale local": ('"""See :func:`helper`."""\n', 1, "names nothing"),
}


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A small package tree for the cross-references to resolve against."""
    (tmp_path / "bench" / "run").mkdir(parents=True)
    (tmp_path / "bench" / "__init__.py").write_text('"""The package."""\n')
    (tmp_path / "bench" / "run" / "__init__.py").write_text('"""Running."""\n')
    (tmp_path / "bench" / "run" / "config.py").write_text('DEFAULT_CONFIG = "default.toml"\n')
    (tmp_path / "bench" / "run" / "runner.py").write_text("def run():\n    pass\n")
    (tmp_path / "bench" / "problem.py").write_text(
        "class StepProblem:\n    def active_form(self):\n        pass\n"
    )
    return tmp_path


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_docstring_is_named_with_its_line(case, tree):
    source, line, message = BAD[case]
    report = check_source(source, "bad.py", tree)
    assert any(entry.startswith(f"bad.py:{line}: ") and message in entry for entry in report), (
        report
    )


def test_a_class_and_a_method_docstring_are_checked_too(tree):
    source = 'class A:\n    """An `A`."""\n\n    def f(self):\n        """The `f`."""\n'
    report = check_source(source, "bad.py", tree)
    assert [entry.split(": ")[0] for entry in report] == ["bad.py:2", "bad.py:5"]


def test_the_house_style_passes(tree):
    good = (
        '"""Solve one step: ``u = A^+ b`` [rad/s], see :func:`helper` and\n'
        ":class:`~rrbench.problem.StepProblem`, :meth:`rrbench.problem.StepProblem.active_form`,\n"
        ":data:`rrbench.run.config.DEFAULT_CONFIG`, :mod:`rrbench.run`,\n"
        ":func:`rrbench.run.runner.run`,\n"
        ":func:`html.escape`, :meth:`Solver.step`.\n\n"
        "A ``literal that spans\nlines``, a literal holding a backtick: ``a`b``, a link\n"
        "`Hollerbach and Suh <https://doi.org/10.1109/56.2083>`_, ``Returns:`` as a literal,\n"
        "a bound 0 <= q ** 2 <= 1, and a sentence with Parameters: ``n`` in it.\n"
        '"""\n\n\ndef helper():\n    pass\n\n\nclass Solver:\n    def step(self):\n        pass\n'
    )
    assert check_source(good, "good.py", tree) == []
