"""The generated model code shipped with the package: the default benchmark's models.

``bench/generated/`` (package data) holds the cache entries of :mod:`rrbench.codegen` that the
models of the default benchmark load, so that a first run imports them instead of deriving
them with sympy (:data:`rrbench.codegen.SHIPPED`, looked up after the cache, with the cache's
checks). After a change to one of those models, to ``bench/model.py`` or to
``bench/codegen.py`` (their sources are part of every key), write them again::

    python -m rrbench.shipped

(a test fails until then: the entries shipped must be those the models load).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from rrbench import codegen


def default_models() -> list[str]:
    """The manipulator identities of the default benchmark (bench/configs/default.toml)."""
    from rrbench.run.config import DEFAULT_CONFIG, load_config

    config = load_config(DEFAULT_CONFIG)
    return list(dict.fromkeys(s.manipulator for s in config.scenarios))


def model_entries(identities: Sequence[str]) -> dict[str, str]:
    """The generated entries (file name: text) the models ``identities`` load: their
    derived functions and those of their criteria, built here where missing."""
    import numpy as np

    from rrbench.manipulator import MANIPULATORS
    from rrbench.run.worker import import_plugin_modules

    import_plugin_modules()
    asked: dict[str, str] = {}
    codegen.RECORDING.append(asked)
    try:
        for identity in identities:
            model = MANIPULATORS.create(identity)
            q = np.asarray(model.initial_configuration(), dtype=float)
            model.task(q)
            for criterion in model.criteria:
                model.criterion(criterion, q)
    finally:
        codegen.RECORDING.remove(asked)
    return asked


def ship(identities: Sequence[str] | None = None, directory: Path = codegen.SHIPPED) -> list[Path]:
    """Write the entries of ``identities`` (default: :func:`default_models`) into
    ``directory`` (default: the package's :data:`rrbench.codegen.SHIPPED`), removing any other entry
    there; the paths written. Their keyed digest is left out (``mac=-``): shipped
    entries are installed code, checked by their plain hashes only."""
    entries = model_entries(default_models() if identities is None else identities)
    directory.mkdir(parents=True, exist_ok=True)
    for old in directory.glob("*.py"):
        if old.name not in entries:
            old.unlink()
    written = []
    for name, text in sorted(entries.items()):
        path = directory / name
        head, _, body = text.partition("\n")  # no digest under this machine's user key
        head = " ".join("mac=-" if f.startswith("mac=") else f for f in head.split())
        path.write_text(f"{head}\n{body}")
        written.append(path)
    return written


if __name__ == "__main__":  # python -m rrbench.shipped
    if sys.argv[1:]:
        print("usage: python -m rrbench.shipped", file=sys.stderr)
        sys.exit(2)
    for shipped in ship():
        print(shipped)
