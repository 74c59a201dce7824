"""The run directory's files: never written through a link, verified when read.

A hostile plugin (tests/plugins/rrbench_file_plugins.py) rewrites other scenarios'
records, the cached references and the generated model code, recomputing every plain
hash; a crafted run directory holds symbolic links where rrbench writes. Each is
detected or refused: a forged record runs again, a forged reference or module is not
used, a link is a one-line error (exit status 2) naming it, its target untouched.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from rrbench import cli, codegen
from rrbench.run import directory, reference, runner
from rrbench.run.config import parse_config
from rrbench.run.local import InlineExecutor, ProcessExecutor

PLUGINS = Path(__file__).parents[1] / "plugins"


@pytest.fixture
def forger(monkeypatch):
    monkeypatch.syspath_prepend(str(PLUGINS))
    import rrbench_file_plugins

    with rrbench_file_plugins.registered():
        yield rrbench_file_plugins


def _config(methods, steps=3):
    grid = {
        "manipulators": ["thesis-planar-4dof"],
        "trajectories": [f"thesis-trajectory-1[steps={steps},duration=0.3]"],
        "levels": ["position"],
        "objectives": ["potential"],
        "methods": list(methods),
    }
    return parse_config({"run": {"seeds": [0]}, "grid": [grid]})


def _row(summary, method):
    """The summary row of ``method`` without the timings and the digest (which covers them),
    NaN written as a string so that rows compare equal."""
    row = summary[summary["method"] == method].iloc[0].to_dict()
    assert directory.RECORD_DIGEST not in row  # the seal of a file, not a column
    skip = set(runner.TIMING_COLUMNS)
    return {k: "nan" if v != v else v for k, v in row.items() if k not in skip}


@pytest.mark.parametrize("executor", ["inline", "processes"])
def test_a_plugin_that_forges_records_references_and_code_is_found_out(
    executor, forger, tmp_path, monkeypatch, capsys
):
    from rrbench.manipulator import MANIPULATORS

    MANIPULATORS.create("thesis-planar-4dof")  # its generated code in the session cache
    cache = tmp_path / "cache"
    cache.mkdir()
    for entry in [*codegen.SHIPPED.glob("*.py"), *codegen.cache_dir().glob("*.py")]:
        shutil.copy(entry, cache)  # the model code a plugin could find in the user's cache
    monkeypatch.setenv("RRBENCH_CACHE_DIR", str(cache))
    make = {"inline": InlineExecutor, "processes": lambda: ProcessExecutor(workers=1)}[executor]
    out = tmp_path / "run"
    # slsqp's record is on disk before the forger runs (graded out of process, a record
    # may otherwise be written after the next scenario's method started)
    honest = runner.run(_config(["slsqp"]), out, progress=False, executor=make())
    hostile = f"files-forger[run_dir={out},cache={cache}]"
    runner.run(_config(["slsqp", hostile]), out, progress=False, executor=make())
    records = [json.loads(p.read_text()) for p in (out / "scenarios").glob("*.json")]
    assert {r["reason"] for r in records if r["method"] == "slsqp"} == {"FORGED"}
    entries = sorted(cache.glob("*.py"))
    assert entries and all(
        codegen._verified(p.read_text(), p.stem.rpartition("_")[2]) is None
        for p in entries
        if "return out * 0.0" in p.read_text()
    )
    assert any("return out * 0.0" in p.read_text() for p in entries)
    assert forger.forge_references(out) >= 1  # zeroed again, after the run's own rewrite
    for path in (out / "references").glob("*.npz"):  # per step, or one whole-path value
        whole = path.stem.startswith("path-")
        loaded = reference._load_cached(path, path.stem, *((1, None) if whole else (3,)))
        assert loaded is None  # not used: recomputed

    capsys.readouterr()
    resumed = runner.run(_config(["slsqp", hostile]), out, progress=False, executor=make())
    assert "does not match the digest" in capsys.readouterr().err
    assert _row(resumed, "slsqp") == _row(honest, "slsqp")  # its record and gaps, honest
    for path in (out / "references").glob("*.npz"):
        whole = path.stem.startswith("path-")
        loaded = reference._load_cached(path, path.stem, *((1, None) if whole else (3,)))
        assert loaded is not None  # rewritten, verified


def test_a_record_edited_by_hand_runs_again(tmp_path, capsys):
    out = tmp_path / "run"
    first = runner.run(_config(["slsqp"]), out, progress=False)
    (path,) = (out / "scenarios").glob("*.json")
    record = json.loads(path.read_text())
    record["max_task_error"] = 0.0
    path.write_text(json.dumps(record))
    capsys.readouterr()
    again = runner.run(_config(["slsqp"]), out, progress=False)
    assert "does not match the digest" in capsys.readouterr().err
    assert _row(again, "slsqp") == _row(first, "slsqp")


ENTRIES = [".rrbench-lock", "config.toml", "references", "scenarios", ".report.html.tmp"]
ENTRIES += ["resolved.json", "summary.parquet", "environment.json", "thesis-figures"]


def _crafted(tmp_path: Path, entry: str) -> tuple[Path, Path]:
    """A run directory (its marker) whose ``entry`` links to a file of the user's."""
    out = tmp_path / "shared-run"
    out.mkdir()
    (out / runner.MARKER).write_text('{"rrbench": "run directory", "format": 1}\n')
    victim = tmp_path / "victim"
    victim.write_text("the user's own file\n")
    (out / entry).symlink_to(victim)
    return out, victim


@pytest.mark.parametrize("entry", ENTRIES)
def test_run_refuses_a_linked_entry_in_one_line(entry, tmp_path, capsys):
    out, victim = _crafted(tmp_path, entry)
    config = tmp_path / "c.toml"
    config.write_text(
        '[[grid]]\nmanipulators = ["thesis-planar-4dof"]\n'
        'trajectories = ["thesis-trajectory-1[steps=2,duration=0.2]"]\n'
        'levels = ["position"]\nobjectives = ["potential"]\nmethods = ["slsqp"]\n'
    )
    code = cli.main(["run", str(config), "--out", str(out), "--executor", "inline", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.count("\n") == 0 and f"{out / entry}: is a symbolic link" in err
    assert victim.read_text() == "the user's own file\n"


@pytest.mark.parametrize("entry", ["report.html", ".report.html.tmp"])
def test_report_refuses_a_linked_entry_in_one_line(entry, tmp_path, capsys):
    out, victim = _crafted(tmp_path, entry)
    code = cli.main(["report", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and f"{entry}: is a symbolic link" in err
    assert victim.read_text() == "the user's own file\n"


def test_a_linked_record_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    runner.run(_config(["slsqp"]), out, progress=False)
    (path,) = (out / "scenarios").glob("*.json")
    elsewhere = tmp_path / "elsewhere.json"
    path.rename(elsewhere)
    path.symlink_to(elsewhere)
    code = cli.main(["run", "--out", str(out), "--executor", "inline", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and f"{path}: is a symbolic link" in err


def _escape_run(tmp_path, sandbox: bool) -> dict[str, str]:
    """What ``files-escape`` managed in a worker, with or without the sandbox."""
    import socket

    import pandas as pd

    from rrbench import files

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    out = tmp_path / ("boxed" if sandbox else "open")
    cache = codegen.cache_dir()
    cache.mkdir(parents=True, exist_ok=True)  # the default models may all be shipped
    name = (
        f"files-escape[run_dir={out},cache={cache},key={files.key_path()},"
        f"port={server.getsockname()[1]}]"
    )
    try:
        runner.run(
            _config([name], steps=2),
            out,
            progress=False,
            executor=ProcessExecutor(workers=1),
            sandbox=sandbox,
        )
    finally:
        server.close()
    files.secret()  # the key exists for the plugin to try
    steps = pd.read_parquet(out / "steps.parquet")
    message = str(steps["message"].iloc[0])
    return dict(item.split("=") for item in message.split(","))


@pytest.mark.skipif(
    __import__("rrbench.run.sandbox", fromlist=["x"]).unsupported() is not None,
    reason="this kernel cannot sandbox (rrbench run --sandbox is refused; tested below)",
)
def test_a_sandboxed_worker_writes_only_its_scratch_and_opens_no_connection(forger, tmp_path):
    opened = _escape_run(tmp_path, sandbox=False)
    assert set(opened.values()) == {"done"}  # what the plugin does unsandboxed
    boxed = _escape_run(tmp_path, sandbox=True)
    assert boxed == {
        "write-run": "PermissionError",
        "write-cache": "PermissionError",
        "read-key": "PermissionError",
        "tcp": "PermissionError",
        "udp": "PermissionError",
        "scratch": "done",
    }
    assert not (tmp_path / "boxed" / "escaped.txt").exists()
    (codegen.cache_dir() / "escaped.py").unlink()  # the unsandboxed run's


def test_sandbox_is_refused_in_one_line_where_it_cannot_run(tmp_path, capsys, monkeypatch):
    from rrbench.run import sandbox

    monkeypatch.setattr(sandbox, "unsupported", lambda: "needs Landlock (test)")
    code = cli.main(["run", "--out", str(tmp_path / "a"), "--sandbox", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == "rrbench: error: option '--sandbox': needs Landlock (test)"
    assert not (tmp_path / "a").exists()
    monkeypatch.setattr(sandbox, "unsupported", lambda: None)
    code = cli.main(["run", "--out", str(tmp_path / "b"), "--sandbox", "--executor", "inline"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "not with --executor inline" in err and "\n" not in err
