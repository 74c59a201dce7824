"""What a reader needs to reproduce a run, as ``environment.json`` records it: versions,
git commits, platform, the BLAS kernels, and the load averages around the run
(:func:`environment`, :func:`load_warning`).
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

from rrbench.errors import RRBenchError
from rrbench.run.config import RunConfig


def _git_commit(directory: Path) -> str | None:
    """The commit checked out where ``directory`` lies (None outside a git checkout)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=directory,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return out.stdout.strip() if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


#: The top-level package of this distribution (pyproject.toml's one import root): its
#: plugins' distribution is known without asking importlib.metadata to map every installed one.
OWN_PACKAGES = {"rrbench": "rrbench"}


def _distributions_of(packages: set[str]) -> list[str]:
    """The distributions that provide the top-level ``packages``: rrbench for its own
    (:data:`OWN_PACKAGES`); for any other, :func:`importlib.metadata.packages_distributions`,
    which reads every installed distribution's file list (0.5 to 3 s), so only then."""
    found = [OWN_PACKAGES[p] for p in sorted(packages) if p in OWN_PACKAGES]
    foreign = sorted(packages - OWN_PACKAGES.keys())
    if foreign:
        from importlib import metadata

        owners = metadata.packages_distributions()
        for top in foreign:
            found += owners.get(top, [])
    return found


def blas_kernels() -> list[dict[str, Any]]:
    """The OpenBLAS libraries loaded in this process (numpy's, importing it; scipy's if
    loaded), each with the kernel it picked for this CPU (``openblas_get_corename``, which
    ``OPENBLAS_CORETYPE`` overrides) and its thread count: what the last bits of a linear
    solve depend on. Empty where /proc/self/maps is not readable (not Linux)."""
    import ctypes

    import numpy  # noqa: F401  (loads its BLAS)

    try:
        with open("/proc/self/maps") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line.lower()})
    except OSError:
        return []
    found = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        # plain OpenBLAS, and the symbol-prefixed builds numpy and scipy wheels bundle
        for get, suffix in (
            ("openblas_get", ""),
            ("scipy_openblas_get", "64_"),
            ("scipy_openblas_get", ""),
        ):
            corename = getattr(lib, f"{get}_corename{suffix}", None)
            if corename is None:
                continue
            corename.restype = ctypes.c_char_p
            threads = getattr(lib, f"{get}_num_threads{suffix}", None)
            found.append(
                {
                    "library": Path(path).name,
                    "kernel": (corename() or b"").decode(errors="replace"),
                    "threads": int(threads()) if threads is not None else None,
                }
            )
            break
    return found


def environment(config: RunConfig | None = None) -> dict[str, Any]:
    """Versions, git commit, platform and date: what a reader needs to reproduce a run.

    With the run's ``config``: ``config_file`` (its path), ``plugin_files`` (the file of
    every method and manipulator class its scenarios use) and the versions of the
    distributions those plugins come from; ``git_commit`` is that of the checkout the
    config file lies in (else of the one this package was loaded from, else None:
    after ``pip install .`` the framework itself is no checkout), ``rrbench_commit``
    that of this package's own checkout.
    """
    from importlib import metadata

    dists = ["rrbench", "numpy", "scipy", "sympy", "pandas", "pyarrow", "cvxpy", "clarabel"]
    dists += ["matplotlib"]
    files: dict[str, str] = {}
    config_file = None
    if config is not None:
        from rrbench.manipulator import MANIPULATORS
        from rrbench.method import METHODS
        from rrbench.registry import plugin_files

        classes = []
        for scenario in config.scenarios:
            pairs = ((METHODS, scenario.method), (MANIPULATORS, scenario.manipulator))
            for registry, spec in pairs:
                try:
                    classes.append(registry.class_of(spec))
                except RRBenchError:
                    continue
        files = plugin_files(dict.fromkeys(classes))
        dists += _distributions_of({qualified.split(".")[0] for qualified in files})
        if config.source and config.source != "<config>" and Path(config.source).exists():
            config_file = str(Path(config.source).resolve())
    versions = {}
    for dist in dict.fromkeys(dists):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    own = _git_commit(Path(__file__).resolve().parent)
    commit = _git_commit(Path(config_file).parent) if config_file else None
    return {
        "python": sys.version.split()[0],
        "versions": versions,
        "git_commit": commit or own,
        "rrbench_commit": own,
        "config_file": config_file,
        "plugin_files": files,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpu_count": os.cpu_count(),
        "blas": blas_kernels(),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def load_average() -> list[float] | None:
    """The 1, 5 and 15-minute load averages (``os.getloadavg``); None where there are none."""
    try:
        return list(os.getloadavg())
    except (AttributeError, OSError):
        return None


def load_warning(env: dict[str, Any]) -> str:
    """A warning when the 1-minute load average of the run's ``environment.json`` exceeded the
    cores while its timed scenarios ran (its start and end samples; those of the scenarios run
    alone where there were any), else "": the timings then include waiting for a core."""
    load = env.get("load_average") or {}
    cores = env.get("cpu_count") or 0
    keys = ("alone_start", "alone_end") if "alone_start" in load else ("start", "end")
    samples = [float(load[k][0]) for k in keys if load.get(k)]
    if not cores or not samples or max(samples) <= cores:
        return ""
    shown = ", ".join(f"{v:.2f}" for v in samples)
    return (
        f"the load average ({shown}) exceeded the {cores} cores while timed scenarios ran: "
        "step times include waiting for a core (compare CPU times, or rerun on a quieter machine)"
    )
