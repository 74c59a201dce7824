"""Run the scenarios of a config and write a run directory.

Layout of a run directory::

    config.toml          the config as given
    resolved.json        the expanded scenarios, each with its cache key
    environment.json     versions, git commit, platform, date, wall time, and the
                         load averages at the start and the end of the run (and of
                         the scenarios run alone)
    scenarios/KEY.parquet, scenarios/KEY.json
                         one finished scenario's steps and summary, written
                         atomically as soon as it ends
    motions/KEY.json     the mechanism's motion as the report draws it
                         (rrbench.report.mechanism), recorded where the model was built
    references/KEY.npz   position-level reference values, keyed like the scenarios
                         and rebuilt by ``force`` (rrbench.run.reference)
    steps.parquet / steps.csv       every step of every scenario (tidy: one row a step);
                         not rewritten by a run that ran nothing and holds the same
                         scenarios (steps.parquet's attribute step_keys says which)
    summary.parquet / summary.csv   one row per scenario
    .rrbench-run         marks the directory as a run directory: a run refuses a
                         directory with other files and no marker
    .rrbench-lock        locked by the run writing the directory (a second run is
                         refused, naming the holder's pid)

The cache key of a scenario (:func:`rrbench.run.scenario.scenario_key`) is a hash of the
scenario (method configuration, manipulator, trajectory, level, objective, seed), of the
source of the method, manipulator, objective, trajectory and reference plugin modules and
of the framework's grading code (:func:`rrbench.run.sources.source_identity`); re-running a
config in the same directory skips scenarios already finished (ok, unconverged,
diverged, infeasible: results of the method) and re-runs those that failed
(error, invalid, timeout), which are never cached. A record is reused only if
it reads back whole and the key stored in it is its file name; otherwise it is
run again, with a warning.

Scenarios run through an executor (:mod:`rrbench.run.executors`: in this process, in
a fresh worker process each, killed at their timeout, or on a Dask cluster), and are
graded in processes where no plugin code ran; this process alone writes the run
directory, one scenario at a time as each ends, so a run killed at any moment and
started again loses no finished scenario and duplicates none. The tables at the end
are built from the records this process wrote, as it holds them, never read back
from ``scenarios/`` (where a plugin's worker could have written). A scenario whose
method answers within a wall-clock budget (TRAC-IK's ``timeout``: :func:`runs_alone`)
runs after the others, one at a time, with no other scenario of the run beside it; its
record says ``ran_alone``.
"""

from __future__ import annotations

import datetime as _dt
import io
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rrbench.core import inert
from rrbench.errors import OptionError, RunDirectoryError
from rrbench.files import (
    atomic_write,
    open_lock,
    real_directory,
    refuse_link,
    text_path,
)
from rrbench.run.config import RunConfig, Scenario
from rrbench.run.directory import (
    RECORD_DIGEST,
    DamagedRecord,
    finished_record,
    json_default,
    record_digest,
)
from rrbench.run.environment import environment, load_average
from rrbench.run.scenario import scenario_key

if TYPE_CHECKING:
    from rrbench.run.protocol import Executor, ScenarioOutcome, ScenarioTask

SCENARIO_COLUMNS = ("scenario", "method", "manipulator", "trajectory", "level", "objective", "seed")
#: Columns measured in seconds of this machine: the only ones that differ between two
#: runs of the same scenarios (whichever executor ran them).
TIMING_COLUMNS = (
    "wall_time",
    "cpu_time",
    "median_step_time",
    "p95_step_time",
    "median_step_cpu_time",
    "total_time",
    "setup_time",
    "grading_time",
)


def runs_alone(scenario: Scenario) -> bool:
    """Whether ``scenario``'s method answers within a wall-clock budget
    (:meth:`rrbench.method.Method.wall_clock_budgeted`): the runner runs such scenarios one at a
    time, after the others, with no other scenario of the run beside them."""
    from rrbench.method import METHODS

    try:
        return METHODS.create(scenario.method).wall_clock_budgeted()
    except Exception:  # a plugin this process cannot build: its worker will say why
        return False


def _parquet_bytes(frame: Any) -> bytes:
    """``frame`` as the bytes of a Parquet file (no index)."""

    buffer = io.BytesIO()
    frame.to_parquet(buffer, index=False)
    return buffer.getvalue()


def _csv_bytes(frame: Any) -> bytes:
    """``frame`` as CSV text (no index), UTF-8."""
    return frame.to_csv(index=False).encode("utf-8")


class Progress:
    """Progress on stderr: a line redrawn in place on a terminal, a line per scenario otherwise.

    Several scenarios may run at once (parallel executors); the terminal line shows
    the finished count, how many are running and the step of the first of them.
    """

    def __init__(self, total: int, enabled: bool = True) -> None:
        self.total = total
        self.done = 0
        self.enabled = enabled
        self.tty = enabled and sys.stderr.isatty()
        self._last = 0.0
        self._running: dict[str, tuple[int, int]] = {}
        self._start = time.perf_counter()

    def start(self, label: str) -> None:
        label = inert(label)
        self._running[label] = (0, 0)
        self._draw(force=True)

    def step(self, label: str, k: int, n: int) -> None:
        label = inert(label)
        self._running[label] = (k, n)
        self._draw(force=k == n)

    def _draw(self, force: bool = False) -> None:
        if not self.tty:
            return
        now = time.perf_counter()
        if not force and now - self._last < 0.1:
            return
        self._last = now
        width = 20
        partial = sum(k / n for k, n in self._running.values() if n)
        frac = min((self.done + partial) / max(self.total, 1), 1.0)
        bar = "#" * int(width * frac) + "-" * (width - int(width * frac))
        text = f"\r[{bar}] {self.done}/{self.total} done"
        if self._running:
            label, (k, n) = next(iter(self._running.items()))
            label = label if len(label) <= 60 else label[:57] + "..."
            if len(self._running) > 1:
                text += f", {len(self._running)} running"
            text += f"  {label}  step {k}/{n}"
        sys.stderr.write(text[:150].ljust(150)[:150])
        sys.stderr.flush()

    def finish(self, label: str, status: str, seconds: float, cached: bool = False) -> None:
        self.done += 1
        label, status = inert(label), inert(status)
        self._running.pop(label, None)
        if not self.enabled:
            return
        note = "cached" if cached else f"{seconds:.1f} s"
        line = f"[{self.done}/{self.total}] {status:<11} {label} ({note})"
        if self.tty:
            sys.stderr.write("\r" + " " * 150 + "\r")
        sys.stderr.write(line + "\n")
        sys.stderr.flush()
        self._draw(force=True)

    def close(self) -> None:
        if self.enabled:
            if self.tty:
                sys.stderr.write("\r" + " " * 150 + "\r")
            sys.stderr.write(
                f"{self.done} scenarios in {time.perf_counter() - self._start:.1f} s\n"
            )


def default_run_dir(config: RunConfig, root: Path = Path("reports")) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return root / f"{config.name}-{stamp}"


#: Longest text kept in a table cell (a step's message, a scenario's reason) [characters].
TEXT_LIMIT = 2000
#: The file that marks a directory as an rrbench run directory.
MARKER = ".rrbench-run"
#: The file a run holds locked while it writes into its run directory.
LOCK = ".rrbench-lock"


def _cap_text(value: object) -> object:
    """``value``, a string cut to :data:`TEXT_LIMIT` characters (with a note of the cut)."""
    if isinstance(value, str) and len(value) > TEXT_LIMIT:
        return value[:TEXT_LIMIT] + f"... [{len(value) - TEXT_LIMIT} more characters]"
    return value


def _is_run_dir(path: Path) -> bool:
    """Whether ``path`` is an rrbench run directory (its marker, or an older run's layout)."""
    return (path / MARKER).is_file() or (
        (path / "resolved.json").is_file() and (path / "scenarios").is_dir()
    )


#: The entries a run or its report writes in a run directory, besides scenarios/ and
#: references/ and what those hold: none may be a symbolic link (:func:`check_entries`).
WRITTEN_ENTRIES = (
    ".rrbench-run",
    ".rrbench-lock",
    "config.toml",
    "resolved.json",
    "environment.json",
    "summary.parquet",
    "summary.csv",
    "steps.parquet",
    "steps.csv",
    "report.html",
    "scenarios",
    "references",
    "thesis-figures",
)


def check_entries(out: Path) -> None:
    """Refuse a run directory in which something rrbench writes is a symbolic link:
    :data:`WRITTEN_ENTRIES`, a temporary file (``.*.tmp``), an entry of ``scenarios/``,
    ``references/`` or ``thesis-figures/`` (:class:`rrbench.files.LinkedEntryError`, one
    line naming it). A shared or downloaded run directory with
    ``config.toml -> ~/.bashrc`` is never written through."""
    out = Path(out)
    if not out.is_dir():
        return
    for name in WRITTEN_ENTRIES:
        refuse_link(out / name)
    for entry in out.glob(".*.tmp"):
        refuse_link(entry)
    for sub in ("scenarios", "references", "thesis-figures"):
        if (out / sub).is_dir():
            for entry in (out / sub).iterdir():
                refuse_link(entry)


def prepare_run_dir(out: Path) -> None:
    """Create the run directory ``out``, or check that an existing one is a run directory.

    A directory that holds files but is not a run directory (no marker file) is
    refused with :class:`RunDirectoryError`: a run never replaces a user's files.
    """
    text_path(out, "--out")
    if out.exists() and not out.is_dir():
        raise RunDirectoryError(out, "exists and is not a directory; give --out a directory")
    check_entries(out)
    if out.is_dir() and any(out.iterdir()) and not _is_run_dir(out):
        raise RunDirectoryError(
            out,
            f"the directory holds files and is not an rrbench run directory (no {MARKER}); "
            "choose a new or empty --out directory",
        )
    out.mkdir(parents=True, exist_ok=True)
    if not (out / MARKER).is_file():
        atomic_write(out / MARKER, json.dumps({"rrbench": "run directory", "format": 1}) + "\n")


class RunLock:
    """An exclusive lock on a run directory for the life of a run (``with RunLock(out):``).

    A second run into a directory in use is refused at once with a
    :class:`RunDirectoryError` naming the holder's process id, or, with ``wait``,
    waits for it. The lock is the kernel's (``flock``): it goes with the process
    that holds it, even after a SIGKILL, so no stale lock is ever left behind.
    """

    def __init__(self, out: Path, wait: bool = False) -> None:
        self.path = Path(out) / LOCK
        self.wait = wait
        self._file: Any = None

    def __enter__(self) -> RunLock:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows: no lock
            return self
        handle = open_lock(self.path)  # held for the life of the run; a link is refused
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            if not self.wait:
                handle.close()
                raise RunDirectoryError(
                    self.path.parent,
                    f"in use by another rrbench run (pid {holder}); wait for it to end, or "
                    "pass --wait",
                ) from None
            print(f"rrbench: waiting for the run of pid {holder} to end", file=sys.stderr)
            fcntl.flock(handle, fcntl.LOCK_EX)
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        self._file = handle
        return self

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            self._file.close()  # releases the lock
            self._file = None


class _Recorder:
    """Writes each finished scenario atomically, as it ends; feeds the progress display."""

    def __init__(self, scen_dir: Path, bar: Progress, alone: frozenset[str] = frozenset()) -> None:
        self.scen_dir = scen_dir
        self.bar = bar
        self.frames: dict[str, Any] = {}
        #: Keys of the scenarios run with no other scenario beside them (:func:`runs_alone`).
        self.alone = alone
        self.records: dict[str, dict[str, Any]] = {}

    def started(self, task: ScenarioTask) -> None:
        self.bar.start(task.scenario.label)

    def stepped(self, task: ScenarioTask, step: int, steps: int) -> None:
        self.bar.step(task.scenario.label, step, steps)

    def finished(self, task: ScenarioTask, outcome: ScenarioOutcome) -> None:
        import pandas as pd

        scenario, key = task.scenario, task.key
        ident = dict(scenario=scenario.label, **scenario.as_dict())
        ident.pop("timeout")
        frame = pd.DataFrame(outcome.steps)
        for col in frame.columns:
            if frame[col].dtype == object:
                frame[col] = frame[col].map(_cap_text)
        for col, value in reversed(list(ident.items())):
            frame.insert(0, col, value)
        # The step table first, the summary last: a summary on disk means a finished scenario.
        table = _parquet_bytes(frame)
        atomic_write(self.scen_dir / f"{key}.parquet", table)
        motion = self.scen_dir.parent / "motions" / f"{key}.json"
        if outcome.motion:
            real_directory(motion.parent)
            atomic_write(motion, json.dumps(outcome.motion, default=json_default))
        else:
            motion.unlink(missing_ok=True)  # an earlier run's drawing of another result
        record = dict(ident, key=key, **{k: _cap_text(v) for k, v in outcome.summary.items()})
        record["ran_alone"] = key in self.alone
        signed = dict(record, **{RECORD_DIGEST: record_digest(record, table)})
        atomic_write(self.scen_dir / f"{key}.json", json.dumps(signed, default=json_default))
        self.bar.finish(scenario.label, str(outcome.summary.get("status")), outcome.seconds)
        self.frames[key] = frame
        self.records[key] = json.loads(json.dumps(record, default=json_default))


def run(
    config: RunConfig,
    out: Path,
    force: bool = False,
    progress: bool = True,
    config_text: str | None = None,
    executor: str | Executor = "inline",
    workers: int | None = None,
    scheduler: str | None = None,
    timeout: float | None = None,
    wait: bool = False,
    sandbox: bool = False,
) -> Any:
    """Run every scenario of ``config`` into the run directory ``out``; returns the summary.

    ``executor`` is a name of :data:`rrbench.run.executors.EXECUTORS` (with ``workers`` and
    ``scheduler``) or an :class:`~rrbench.run.protocol.Executor`; the Python API runs in
    this process by default (``inline``), ``rrbench run`` in a pool of worker
    processes. ``timeout`` [s], when given, replaces every scenario's time limit
    (it is not part of the cache key). Scenarios finished in an earlier run into
    ``out`` are kept unless ``force``; a kept record that does not read back whole
    is run again, and the run says so on standard error.

    ``out`` must be new, empty or a run directory (:func:`prepare_run_dir`), and is
    locked for the run (:class:`RunLock`; ``wait`` waits for a run that holds it).
    ``sandbox``: every worker enters :func:`rrbench.run.sandbox.enter` before the
    scenario's plugin code runs, writing only beneath a scratch directory of the run
    (removed at its end); a ConfigError naming ``--sandbox`` where the kernel cannot, or
    with the ``inline`` executor (which has no worker to restrict).
    """
    import dataclasses

    from rrbench.run.executors import make_executor
    from rrbench.run.protocol import Executor

    runner_executor = (
        executor if isinstance(executor, Executor) else make_executor(executor, workers, scheduler)
    )
    scenarios = list(config.scenarios)
    if timeout is not None:
        scenarios = [dataclasses.replace(s, timeout=float(timeout)) for s in scenarios]
    scratch = ""
    if sandbox:
        from rrbench.run import sandbox as sandboxing

        reason = sandboxing.unsupported()
        if reason is not None:
            raise OptionError("--sandbox", reason)
        if runner_executor.name == "inline":
            raise OptionError(
                "--sandbox",
                "needs worker processes: not with --executor inline, which runs "
                "the plugins in this process",
            )
    out = Path(out)
    prepare_run_dir(out)
    with RunLock(out, wait=wait):
        if sandbox:
            scratch = tempfile.mkdtemp(prefix="rrbench-scratch-")
        try:
            return _run_locked(
                config, out, force, progress, config_text, runner_executor, scenarios, scratch
            )
        finally:
            if scratch:
                shutil.rmtree(scratch, ignore_errors=True)


#: Scenarios from which a run says on standard error that it hashes their sources (0.6 s
#: of wall for 7,500 scenarios of one grid at load 4, 2026-12-21: seconds for 100,000).
HASH_NOTE_AT = 10_000


def _run_locked(
    config: RunConfig,
    out: Path,
    force: bool,
    progress: bool,
    config_text: str | None,
    runner_executor: Executor,
    scenarios: list[Scenario],
    scratch: str = "",
) -> Any:
    """:func:`run` once the run directory is checked and locked (``scratch``: the sandbox's
    scratch root, "" without a sandbox)."""
    import pandas as pd

    from rrbench.method import METHODS
    from rrbench.run.protocol import ScenarioTask
    from rrbench.run.worker import grading_modules, plugin_modules

    scen_dir = out / "scenarios"
    real_directory(scen_dir)
    stale_files = [*scen_dir.glob(".*.tmp"), *out.glob(".*.tmp"), *out.glob("motions/.*.tmp")]
    for stale in stale_files:  # a run killed mid-write
        stale.unlink(missing_ok=True)
    if force:  # the references graded with are rebuilt too, not only the scenarios
        shutil.rmtree(out / "references", ignore_errors=True)
    started = time.perf_counter()
    if config_text is not None:
        atomic_write(out / "config.toml", config_text)
    from rrbench.run.sources import source_identity

    memo: dict[Any, Any] = {}  # each plugin's sources read and hashed once in the run
    noted = progress and len(scenarios) >= HASH_NOTE_AT
    if noted:  # seconds of silence before the progress bar otherwise
        print(f"rrbench: hashing {len(scenarios)} scenarios ...", file=sys.stderr, flush=True)
    hashing = time.perf_counter()
    sources = [source_identity(s, memo) for s in scenarios]
    keys = [scenario_key(s, ident) for s, ident in zip(scenarios, sources, strict=True)]
    if noted:
        seconds = time.perf_counter() - hashing
        print(f"rrbench: hashed {len(scenarios)} scenarios in {seconds:.1f} s", file=sys.stderr)
    resolved = [
        dict(s.as_dict(), key=k, label=s.label) for s, k in zip(scenarios, keys, strict=True)
    ]
    atomic_write(
        out / "resolved.json",
        json.dumps({"name": config.name, "source": config.source, "scenarios": resolved}, indent=2),
    )

    bar = Progress(len(scenarios), enabled=progress)
    tasks = []
    kept: dict[str, tuple[dict[str, Any], Any]] = {}
    damaged = []
    for index, (scenario, key) in enumerate(zip(scenarios, keys, strict=True)):
        try:
            cached = None if force else finished_record(scen_dir, key)
        except DamagedRecord as exc:
            cached = None
            damaged.append(str(exc))
            print(f"rrbench: warning: scenarios/{exc}: running it again", file=sys.stderr)
        if cached is not None:
            kept[key] = cached
            bar.finish(scenario.label, str(cached[0]["status"]), 0.0, cached=True)
            continue
        tasks.append(
            ScenarioTask(
                index,
                key,
                scenario,
                reference_cache=str(out / "references"),
                plugin_modules=plugin_modules(scenario),
                method_params=tuple(METHODS.create(scenario.method).params.items()),
                grading_modules=grading_modules(scenario),
                sources=sources[index],
                sandbox=scratch,
            )
        )
    alone = [t for t in tasks if runs_alone(t.scenario)]
    recorder = _Recorder(scen_dir, bar, frozenset(t.key for t in alone))
    load = {"start": load_average()}
    runner_executor.execute([t for t in tasks if t.key not in recorder.alone], recorder)
    if alone:
        load["alone_start"] = load_average()
        for task in alone:  # one at a time: nothing of this run beside a wall-clock budget
            runner_executor.execute([task], recorder)
        load["alone_end"] = load_average()
    load["end"] = load_average()
    bar.close()

    summaries, frames = [], []
    for key in keys:  # from memory: what a plugin wrote into scenarios/ meanwhile is not read
        if key in kept:
            summaries.append(kept[key][0])
            frames.append(kept[key][1])
        else:
            summaries.append(recorder.records[key])
            frames.append(recorder.frames[key])
    summary = pd.DataFrame(summaries)
    nonempty = [f for f in frames if len(f)]
    steps_all = (
        pd.concat(nonempty, ignore_index=True)
        if nonempty
        else pd.DataFrame(columns=[*SCENARIO_COLUMNS, "step"])  # no scenario did a step
    )
    env = environment(config)
    env["wall_time"] = time.perf_counter() - started
    env["scenarios"] = len(keys)
    env["executed"] = len(tasks)
    env["damaged_records"] = damaged
    env["executor"] = runner_executor.describe()
    env["load_average"] = load
    atomic_write(out / "environment.json", json.dumps(env, indent=2))
    summary.attrs["environment"] = json.dumps(env)
    atomic_write(out / "summary.parquet", _parquet_bytes(summary))
    atomic_write(out / "summary.csv", _csv_bytes(summary))
    if tasks or damaged or not _same_step_tables(out, keys):
        steps_all.attrs["environment"] = json.dumps(env)
        steps_all.attrs[STEP_KEYS] = keys
        # the CSV first: a steps.parquet that names these keys means both are written
        atomic_write(out / "steps.csv", _csv_bytes(steps_all))
        atomic_write(out / "steps.parquet", _parquet_bytes(steps_all))
    return summary


#: The attribute of steps.parquet that lists the keys of the scenarios it holds, in order.
STEP_KEYS = "step_keys"


def _same_step_tables(out: Path, keys: list[str]) -> bool:
    """Whether ``out`` already holds the step tables of the scenarios ``keys``, in that
    order (a re-run that ran nothing rewrites neither: steps.csv costs seconds to write),
    as the attribute :data:`STEP_KEYS` of its ``steps.parquet`` says; its environment
    attribute is then the run's that wrote them."""
    import pyarrow.parquet as pq

    if not (out / "steps.csv").is_file():
        return False
    try:
        meta = pq.read_schema(out / "steps.parquet").metadata or {}
        attrs = json.loads(meta.get(b"PANDAS_ATTRS", b"{}"))
    except Exception:  # missing, unreadable or foreign: write it again
        return False
    return isinstance(attrs, dict) and attrs.get(STEP_KEYS) == keys
