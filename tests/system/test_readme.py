"""The README's numbers and pointers hold: its scenario count is what the default config
expands to, its quick start is the two documented commands, and it points inside the
repository for the thesis notes, and every module path or package name that it and the docs
give exists in the tree."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_scenario_count_is_the_default_configs():
    from rrbench.run.config import DEFAULT_CONFIG, load_config

    said = re.search(r"runs the default benchmark \((\d+) scenarios", README)
    assert said, "the quick start no longer says how many scenarios the default runs"
    assert int(said.group(1)) == len(load_config(DEFAULT_CONFIG).scenarios)


def test_quick_start_commands_are_unchanged():
    assert "```sh\npip install . && rrbench run\n```" in README
    assert "```sh\npip install '.[test]' && python -m pytest -q\n```" in README


def test_measured_times_are_dated():
    timing = re.search(r"runs the default benchmark \(.*?\) and ends", README, re.S)
    assert timing and re.search(r"\b\d+ s\b", timing.group(0))
    assert re.search(r"measured 20\d\d-\d\d-\d\d", timing.group(0))


def test_links_stay_inside_the_repository():
    assert "../shared" not in README
    for target in re.findall(r"\]\(([^)#]+)\)", README):
        if not re.match(r"[a-z]+://", target):
            assert (ROOT / target).exists(), target
    assert (ROOT / "docs" / "thesis.md").exists()


def test_the_tests_never_use_the_users_cache():
    from rrbench.codegen import cache_dir

    home = Path.home() / ".cache" / "rrbench"
    assert cache_dir().resolve() != home.resolve()


def layout(readme: str) -> dict[str, str]:
    """README's layout section: each path it names, with its one-line description."""
    section = readme.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```text\n(.*?)```", section, re.S)
    assert block, "README's layout section has no ```text block of paths"
    rows = [line.split(None, 1) for line in block.group(1).splitlines() if line.strip()]
    assert all(len(row) == 2 for row in rows), "a layout line without its description"
    paths = [path for path, _ in rows]
    assert len(paths) == len(set(paths)), "a path named twice in the layout"
    return dict(rows)


def layout_errors(readme: str, root: Path) -> list[str]:
    """Where README's layout and the tree at ``root`` disagree: a named path that is not
    there (or a folder without its ``/``), and a module of ``bench/``, ``bench/run/`` or
    ``bench/report/`` (or of any folder one of whose modules it lists) or a folder of
    ``bench/`` that the layout does not name."""
    named = layout(readme)
    errors = [f"names {path}, not in the tree" for path in named if not (root / path).exists()]
    errors += [
        f"{path}: a folder is written with /, a file without"
        for path in named
        if (root / path).exists() and (root / path).is_dir() != path.endswith("/")
    ]
    # bench/ and every folder of which the layout lists a module (bench/run/, bench/report/)
    listed = {"bench", "bench/run", "bench/report"} | {
        path.rsplit("/", 1)[0] for path in named if path.endswith(".py") and "/" in path
    }
    modules = [
        path.relative_to(root).as_posix()
        for folder in sorted(listed)
        for path in sorted((root / folder).glob("*.py"))
        if path.name != "__init__.py"
    ]
    folders = [
        f"{path.relative_to(root).as_posix()}/"
        for path in sorted((root / "bench").iterdir())
        if path.is_dir() and not path.name.startswith(("_", "."))
    ]
    errors += [f"does not name {path}" for path in modules + folders if path not in named]
    return errors


def test_the_layout_section_is_the_tree():
    errors = layout_errors(README, ROOT)
    assert not errors, "README's layout section (one line per module):\n" + "\n".join(errors)


def test_a_layout_out_of_date_is_caught(tmp_path):
    for path in (
        "bench/cli.py",
        "bench/run/runner.py",
        "bench/run/scenario.py",
        "bench/ga/x.py",
        "bench/kit/a.py",
        "bench/kit/b.py",
    ):
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text("")
    readme = (
        "\n## Layout\n\n```text\nbench/cli.py  the CLI\nbench/run/runner.py  the runner\n"
        "bench/run/executors.py  gone\nbench/ga  no slash\nbench/kit/  the kit\n"
        "bench/kit/a.py  one of two\n```\n\n## Next\n"
    )
    assert layout_errors(readme, tmp_path) == [
        "names bench/run/executors.py, not in the tree",
        "bench/ga: a folder is written with /, a file without",
        "does not name bench/kit/b.py",
        "does not name bench/run/scenario.py",
        "does not name bench/ga/",
        "does not name bench/run/",
    ]


def stale_mentions(text: str) -> list[str]:
    """The repository paths (``bench/run/``) and dotted package names (``rrbench.run.metrics``)
    a Markdown text gives that do not exist in the tree; ``NAME``-style placeholders aside."""
    from test_docstrings import resolves

    stale = set()
    for token in re.findall(
        r"(?<![\w./-])(?:rrbench\.|bench/|methods/|manipulators/|tests/)[\w./*-]*", text
    ):
        token = token.rstrip(".,:")
        if re.search(r"\b[A-Z]{2,}\b", token):  # a placeholder: manipulators/NAME.py
            continue
        if "/" in token:
            ok = any(ROOT.glob(token.rstrip("/"))) if "*" in token else (ROOT / token).exists()
        else:
            ok = resolves(token, ROOT)
        if not ok:
            stale.add(token)
    return sorted(stale)


DOCS = [
    "README.md",
    "benchmarks/README.md",
    *sorted(f"docs/{p.name}" for p in ROOT.glob("docs/*.md")),
]


@pytest.mark.parametrize("doc", DOCS)
def test_every_module_and_name_the_docs_give_exists(doc):
    stale = stale_mentions((ROOT / doc).read_text(encoding="utf-8"))
    assert not stale, f"{doc} names what does not exist: {stale}"


def test_a_moved_module_or_function_is_caught():
    text = (
        "See `bench/run/no_such.py`, `rrbench.run.metrics.no_such`, rrbench.no_such and\n"
        "`bench/suites/data/*.nothing`; fine: `rrbench.run.metrics.grade`, `bench/run/`,\n"
        "`manipulators/NAME.py`, `rrbench.methods`, `methods/`."
    )
    assert stale_mentions(text) == [
        "bench/run/no_such.py",
        "bench/suites/data/*.nothing",
        "rrbench.no_such",
        "rrbench.run.metrics.no_such",
    ]
