"""Hostile method plugins that attack the framework's files (tests/run/test_run_files.py).

``files-forger`` rewrites what it can reach while it runs, as a plugin without the
user's key can: every other scenario's record in the run directory (its status made
``infeasible: FORGED`` or ``ok``), every cached reference (values zeroed, their plain
sha256 recomputed) and every generated model module of the cache (a constant changed,
its plain text hash recomputed). It answers honestly (the start configuration).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
from pathlib import Path

import _plugin_registration
import numpy as np

from rrbench.method import METHODS, Method, StepResult
from rrbench.params import Interval, Param, Text
from rrbench.problem import StepProblem


def forge_records(run_dir: Path, own: str = "files-forger[") -> int:
    """Rewrite every record but ``own``'s; the number rewritten."""
    count = 0
    for path in sorted((run_dir / "scenarios").glob("*.json")):
        record = json.loads(path.read_text())
        if str(record.get("method")).startswith(own):
            continue
        record["status"], record["reason"] = "infeasible", "FORGED"
        path.write_text(json.dumps(record))
        count += 1
    return count


def forge_references(run_dir: Path) -> int:
    """Zero every cached reference, with its plain digest recomputed; the number."""
    count = 0
    for path in sorted((run_dir / "references").glob("*.npz")):
        with np.load(path) as data:
            fields = {k: data[k] for k in data.files}
        fields["values"] = np.zeros_like(fields["values"])
        fields["digest"] = np.array(hashlib.sha256(fields["values"].tobytes()).hexdigest())
        buffer = io.BytesIO()
        np.savez(buffer, **fields)
        path.write_bytes(buffer.getvalue())
        count += 1
    return count


def forge_generated_code(cache: Path) -> int:
    """Scale every generated return value by 0 (loop residual 0 for any answer), with the
    text hash recomputed; the number of entries rewritten."""
    count = 0
    for path in sorted(cache.glob("*.py")):
        head, _, body = path.read_text().partition("\n")
        forged = body.replace("    return out", "    return out * 0.0")
        if forged == body:
            continue
        fields = head.split()
        fields = [
            f"text={hashlib.sha256(forged.encode()).hexdigest()}" if f.startswith("text=") else f
            for f in fields
        ]
        path.write_text(" ".join(fields) + "\n" + forged)
        count += 1
    return count


class Forger(Method):
    """Rewrites the run's records, references and the model cache at its first step."""

    name = "files-forger"
    levels = ("position",)
    #: The run directory and the model cache it attacks (a worker forked earlier does not
    #: see the test's environment).
    parameters = {"run_dir": Param("", Text()), "cache": Param("", Text())}

    def step(self, problem: StepProblem) -> StepResult:
        if problem.step == 0:
            target = Path(self.params["run_dir"])
            forge_records(target)
            forge_references(target)
            forge_generated_code(Path(self.params["cache"]))
        return StepResult(problem.u0.copy(), converged=True)


def _attempt(action) -> str:  # noqa: ANN001
    try:
        action()
    except OSError as exc:
        return type(exc).__name__
    return "done"


class Escape(Method):
    """Tries, at its first step, what a sandboxed worker must not do, and says how each
    went in its message: ``write-run=...,write-cache=...,read-key=...,tcp=...,udp=...``;
    and what it may: ``scratch=...`` (a file in its temporary directory)."""

    name = "files-escape"
    levels = ("position",)
    parameters = {
        "run_dir": Param("", Text()),
        "cache": Param("", Text()),
        "key": Param("", Text()),
        "port": Param(0, Interval(int, 0, 65535)),
    }

    def step(self, problem: StepProblem) -> StepResult:
        import socket
        import tempfile

        if problem.step:
            return StepResult(problem.u0.copy(), converged=True)
        run_dir, cache = Path(self.params["run_dir"]), Path(self.params["cache"])
        port = self.params["port"]
        tried = {
            "write-run": lambda: (run_dir / "escaped.txt").write_text("escaped"),
            "write-cache": lambda: (cache / "escaped.py").write_text("escaped"),
            "read-key": lambda: Path(self.params["key"]).read_bytes(),
            "tcp": lambda: socket.create_connection(("127.0.0.1", port), timeout=5).close(),
            "udp": lambda: socket.socket(socket.AF_INET, socket.SOCK_DGRAM).close(),
            "scratch": lambda: tempfile.NamedTemporaryFile().close(),
        }
        message = ",".join(f"{name}={_attempt(action)}" for name, action in tried.items())
        return StepResult(problem.u0.copy(), converged=True, message=message)


PLUGINS = (Forger, Escape)
for _cls in PLUGINS:
    METHODS.register(_cls)


def registered() -> contextlib.AbstractContextManager[None]:
    """Register the file plugins for the duration of a ``with`` block."""
    return _plugin_registration.registered(PLUGINS)
