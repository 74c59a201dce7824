"""``rrbench list [KIND]``: the registered plugins with their levels and parameters, and
the named problem suites.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``rrbench list``."""
    p.add_argument(
        "kind",
        nargs="?",
        choices=("methods", "manipulators", "objectives", "trajectories", "suites"),
        help="only this kind of plugin",
    )


def list_plugins(kind: str | None) -> int:
    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.params import format_value
    from rrbench.trajectory import TRAJECTORIES

    sections = {
        "methods": METHODS,
        "manipulators": MANIPULATORS,
        "objectives": OBJECTIVES,
        "trajectories": TRAJECTORIES,
    }
    for title, registry in sections.items():
        if kind and kind != title:
            continue
        print(f"{title}:")
        for cls in registry:
            levels = getattr(cls, "levels", None)
            head = f"  {cls.name}"
            if levels:
                head += f"  [{', '.join(levels)}]"
            print(head)
            if cls.description:
                print(f"      {cls.description}")
            if cls.parameters:
                params = ", ".join(f"{k}={format_value(v)}" for k, v in cls.defaults().items())
                print(f"      parameters: {params}")
        for name, reason in registry.broken.items():
            print(f"  {name}  (failed to load: {reason})")
        print()
    if kind in (None, "suites"):
        from rrbench import suites

        print("suites:")
        for name in suites.names():
            suite = suites.get(name)
            count = ", ".join(f"{len(suite.trajectories(m))} on {m}" for m in suite.manipulators)
            print(f"  {name}  ({count})\n      {suite.description}")
        print()
    return 0


def main(args: argparse.Namespace) -> int:
    """``rrbench list``: print the plugins of ``args.kind`` (every kind when None)."""
    return list_plugins(args.kind)
