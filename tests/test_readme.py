"""The README's numbers and pointers hold: its scenario count is what the default config
expands to, its quick start is the two documented commands, and it points inside the
repository for the thesis notes."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_scenario_count_is_the_default_configs():
    from bench.run.config import DEFAULT_CONFIG, load_config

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
    from bench.codegen import cache_dir

    home = Path.home() / ".cache" / "rrbench"
    assert cache_dir().resolve() != home.resolve()
