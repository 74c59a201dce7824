"""Reading a run directory, finished or interrupted (:func:`read_run`, the one reader:
the CLI, the API, the report and ``rrbench compare`` go through it), and the signed
scenario records it holds (:func:`finished_record`, :func:`record_digest`).
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rrbench.core import FAILED
from rrbench.errors import RunDirectoryError
from rrbench.files import (
    keyed_digest,
    read_no_link,
    secret,
    text_path,
    verify_digest,
)


def json_default(value: object) -> object:
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


class DamagedRecord(Exception):
    """A scenario record on disk that cannot be used (it is run again)."""


#: The field of a scenario record that holds its keyed digest (:func:`record_digest`).
RECORD_DIGEST = "record_digest"


def record_digest(record: dict[str, Any], table: bytes) -> str | None:
    """The keyed digest (:func:`rrbench.files.keyed_digest`) of a scenario record: its
    summary (every field but this digest, as canonical JSON) and the bytes of its step
    table. The runner writes it into the record; a record or table changed since (by a
    plugin's worker, by hand) no longer matches it, and is run again."""
    return keyed_digest("scenario-record", *_digest_parts(record, table))


def _digest_parts(record: dict[str, Any], table: bytes) -> tuple[str, bytes]:
    fields = {k: v for k, v in record.items() if k != RECORD_DIGEST}
    return json.dumps(fields, sort_keys=True, default=json_default), hashlib.sha256(table).digest()


def finished_record(scen_dir: Path, key: str) -> tuple[dict[str, Any], Any] | None:
    """The summary and step table of a scenario finished in an earlier run, or None.

    None when there is no record, or it is of a status that is not cached
    (:data:`rrbench.core.FAILED`); :class:`DamagedRecord`, saying what is wrong, for a record
    that does not read back whole: its summary is not a JSON object with a status,
    the key stored in it is not its file name (a record copied over another), its
    keyed digest (:func:`record_digest`) does not match its summary and step table, its
    step table is missing or unreadable, or holds another number of steps. The summary
    returned has no digest field.
    """
    import pandas as pd

    path = scen_dir / f"{key}.json"
    try:
        text = read_no_link(path).decode("utf-8")
    except FileNotFoundError:
        return None  # never finished (a run killed between its two files, or never run)
    except (OSError, UnicodeDecodeError) as exc:
        raise DamagedRecord(f"{path.name}: unreadable ({exc})") from None
    try:
        record = json.loads(text)
    except json.JSONDecodeError:
        raise DamagedRecord(f"{path.name}: not valid JSON (truncated?)") from None
    if not isinstance(record, dict) or not isinstance(record.get("status"), str):
        raise DamagedRecord(f"{path.name}: not a scenario record")
    if record.get("key") != key:
        raise DamagedRecord(f"{path.name}: holds the record of key {record.get('key')!r}")
    if record["status"] in FAILED:
        return None
    table = scen_dir / f"{key}.parquet"
    try:
        data = read_no_link(table)
    except FileNotFoundError:
        raise DamagedRecord(f"{table.name}: missing") from None
    except OSError as exc:
        raise DamagedRecord(f"{table.name}: unreadable ({exc.strerror or exc})") from None
    try:
        frame = pd.read_parquet(io.BytesIO(data))
    except Exception as exc:  # pyarrow raises many kinds for a damaged file
        raise DamagedRecord(f"{table.name}: unreadable ({type(exc).__name__})") from None
    if secret() is not None and not verify_digest(
        record.get(RECORD_DIGEST), "scenario-record", *_digest_parts(record, data)
    ):
        raise DamagedRecord(
            f"{path.name}: does not match the digest this run directory's runner wrote "
            "(changed since, or not written by rrbench under this user's key)"
        )
    record.pop(RECORD_DIGEST, None)  # the file's seal, not a column of the summary
    done = record.get("steps_done")
    if isinstance(done, int) and len(frame) != done:
        raise DamagedRecord(f"{table.name}: {len(frame)} steps, its summary says {done}")
    return record, frame


@dataclass
class RunTables:
    """The tables of a run directory as :func:`read_run` finds them."""

    summary: Any
    steps: Any
    resolved: dict[str, Any]
    #: Labels of the scenarios of resolved.json without a usable record (an interrupted run).
    missing: list[str] = field(default_factory=list)
    #: True for a run that did not end: assembled from scenarios/, without summary.parquet.
    partial: bool = False


#: Columns every summary table has (a Parquet file without them is not a run's summary).
SUMMARY_COLUMNS = ("method", "level", "objective", "status")


def _read_table(
    path: Path, columns: tuple[str, ...], what: str, only: Sequence[str] | None = None
) -> Any:
    """The Parquet table at ``path`` (with ``only``, just those of its columns that it
    has), or a :class:`RunDirectoryError` naming the file."""
    import pandas as pd

    try:
        if only is not None:
            import pyarrow.parquet as pq

            present = set(pq.read_schema(path).names)
            frame = pd.read_parquet(path, columns=[c for c in only if c in present])
        else:
            frame = pd.read_parquet(path)
    except FileNotFoundError:
        raise RunDirectoryError(
            path, f"missing (the run's {what}); run it again to rebuild it"
        ) from None
    except Exception as exc:  # pyarrow's many errors for a damaged or foreign file
        raise RunDirectoryError(
            path,
            f"not a readable Parquet file ({type(exc).__name__}); damaged or "
            "truncated? Run the config again into the same directory to rebuild it",
        ) from None
    absent = [c for c in columns if c not in frame.columns]
    if absent and len(frame.columns) and len(frame):  # an empty table: no step was done
        raise RunDirectoryError(path, f"not an rrbench {what} (no column {absent[0]!r})")
    return frame


def read_run(run_dir: Path, step_columns: Sequence[str] | None = None) -> RunTables:
    """Read the summary and step tables of a run directory, finished or interrupted.

    ``step_columns``: read only these columns of the step table (those it has), for a
    reader that needs a few of a large run's columns (``rrbench compare``: the clocks).

    A finished run has summary.parquet and steps.parquet; an interrupted one (no
    summary.parquet) is assembled from the records of scenarios/ that read back
    whole, and the others are listed in ``missing``. A file that is damaged,
    missing or not rrbench's raises :class:`RunDirectoryError` naming it, for a
    one-line error (exit status 2), never a traceback.
    """
    import pandas as pd

    run_dir = text_path(run_dir, "run directory")
    resolved_path = run_dir / "resolved.json"
    resolved: Any = {}
    if resolved_path.exists():
        try:
            resolved = json.loads(resolved_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RunDirectoryError(resolved_path, f"not readable JSON ({exc})") from None
        if not isinstance(resolved, dict) or not isinstance(resolved.get("scenarios", []), list):
            raise RunDirectoryError(
                resolved_path,
                "not a run's resolved.json (expected a JSON object with a list 'scenarios')",
            )
    expected = [e for e in resolved.get("scenarios", []) if isinstance(e, dict)]
    if (run_dir / "summary.parquet").exists():
        summary = _read_table(run_dir / "summary.parquet", SUMMARY_COLUMNS, "summary table")
        if not len(summary.columns):
            raise RunDirectoryError(
                run_dir / "summary.parquet",
                "not an rrbench summary table (no column)",
            )
        needed = ("scenario",) if step_columns is not None else ("scenario", "step")
        steps = _read_table(run_dir / "steps.parquet", needed, "step table", step_columns)
        return RunTables(summary, steps, resolved)
    if not ((run_dir / "scenarios").is_dir() and expected):
        raise RunDirectoryError(run_dir, "not a run directory (no summary.parquet, no scenarios/)")
    rows, frames, missing = [], [], []
    for entry in expected:
        key = str(entry.get("key", ""))
        try:
            found = finished_record(run_dir / "scenarios", key)
            if found is None:  # not finished, or failed: its summary alone, if any
                record = json.loads((run_dir / "scenarios" / f"{key}.json").read_text())
                if isinstance(record, dict):
                    record.pop(RECORD_DIGEST, None)
                found = (record, pd.DataFrame()) if isinstance(record, dict) else None
        except (DamagedRecord, OSError, ValueError):
            found = None
        if found is None:
            missing.append(str(entry.get("label", key)))
            continue
        rows.append(found[0])
        frames.append(found[1])
    if not rows:
        raise RunDirectoryError(run_dir, "an interrupted run with no finished scenario yet")
    nonempty = [f for f in frames if len(f)]
    steps = pd.concat(nonempty, ignore_index=True) if nonempty else pd.DataFrame()
    if step_columns is not None:
        steps = steps[[c for c in step_columns if c in steps.columns]]
    return RunTables(pd.DataFrame(rows), steps, resolved, missing, partial=True)
