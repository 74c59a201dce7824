"""The summary a run prints in the terminal (``rrbench run``, ``rrbench show``): as wide as
the terminal, the scenarios that did not end ok with their reasons last.
"""

from __future__ import annotations

import math
from typing import Any

from rrbench.core import STOPPED, Status, inert

#: An "ok" scenario whose max task error exceeds this [task units] is marked in the summary:
#: it ran to the end without tracking its task (configuration-control's 0.27 m, say).
TASK_ERROR_MARK = 1e-2


#: Terminal summary columns, most important first: (column, heading). The last ones are
#: dropped first when the terminal is too narrow.
TERMINAL_COLUMNS = (
    ("method", "method"),
    ("problem", "level/objective"),  # pos, vel, acc
    ("status", "status"),
    ("feasible_fraction", "feasible"),
    ("max_task_error", "task err"),
    ("max_loop_residual", "loop res"),
    ("objective_integral", "obj integral"),
    ("gap_within_1e-06", "gap<=1e-6"),
    ("path_gap", "path gap"),
    ("total_time", "time [s]"),
    ("manipulator", "manipulator"),
    ("trajectory", "trajectory"),
    ("seed", "seed"),
)


#: Levels as the terminal summary writes them.
LEVEL_SHORT = {"position": "pos", "velocity": "vel", "acceleration": "acc"}


#: Columns summed or averaged over the steps done: partial for a stopped scenario (†).
PARTIAL = ("objective_integral", "gap_within_1e-06", "feasible_fraction")


def _cell(value: object) -> str:
    import numpy as np

    if isinstance(value, (float, np.floating)):
        return f"{float(value):.3g}" if math.isfinite(float(value)) else "-"
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    text = inert(value)  # a plugin's text: no control character reaches the terminal
    return "-" if text in ("nan", "None", "") else text


def _fit(text: str, width: int) -> str:
    return text if len(text) <= width else text[: max(width - 1, 0)] + "…"


def terminal_summary(summary: Any, width: int | None = None, reasons: bool = True) -> str:
    """The summary table for a terminal ``width`` characters wide (default: this
    terminal's, shutil.get_terminal_size), then the scenarios that did not end ok with
    their reasons. Columns are dropped from the least important (TERMINAL_COLUMNS) and
    method names shortened with "…" until every line fits; identity columns with one
    value for the whole run are said once above the table. "ok*" marks an ok scenario
    whose max task error exceeds TASK_ERROR_MARK; "†" a number of a stopped scenario
    that covers the steps it did only."""
    import shutil

    width = max(int(width or shutil.get_terminal_size((100, 24)).columns), 40)
    rows = []
    for _, r in summary.iterrows():
        row = {c: _cell(r[c]) if c in r else "-" for c, _ in TERMINAL_COLUMNS if c != "problem"}
        level = str(r.get("level", ""))
        row["problem"] = f"{LEVEL_SHORT.get(level, level)}/{r.get('objective', '')}"
        status = str(r.get("status", ""))
        error = float(r["max_task_error"]) if "max_task_error" in r else math.nan
        if status == Status.OK and error > TASK_ERROR_MARK:
            row["status"] = "ok*"
        if status in STOPPED:
            for c in PARTIAL:
                if row.get(c, "-") != "-":
                    row[c] += "†"
        rows.append(row)
    present = [(c, h) for c, h in TERMINAL_COLUMNS if c == "problem" or c in summary]
    constant = [
        (c, h)
        for c, h in present
        if c in ("manipulator", "trajectory", "seed") and len({r[c] for r in rows}) <= 1
    ]
    columns = [ch for ch in present if ch not in constant]

    def widths(cols: list[tuple[str, str]]) -> list[int]:
        return [max([len(h)] + [len(r[c]) for r in rows]) for c, h in cols]

    def total(w: list[int]) -> int:
        return sum(w) + 2 * (len(w) - 1)

    w = widths(columns)
    if total(w) > width:  # shorten the method names first, then drop the last columns
        w[0] = min(w[0], max(20, width // 5))
    while len(columns) > 3 and total(w) > width:
        columns, w = columns[:-1], w[:-1]
    if total(w) > width:
        w[0] = max(8, w[0] - (total(w) - width))
    right = {c for c, _ in columns[3:] if c not in ("manipulator", "trajectory")}

    def line(cells: list[str]) -> str:
        out = []
        for (c, _), k, text in zip(columns, w, cells, strict=True):
            text = _fit(text, k)
            out.append(text.rjust(k) if c in right else text.ljust(k))
        return _fit("  ".join(out).rstrip(), width)

    lines = []
    if constant:
        lines.append(_fit(", ".join(f"{h}: {rows[0][c]}" for c, h in constant), width))
    lines.append(line([h for _, h in columns]))
    lines += [line([r[c] for c, _ in columns]) for r in rows]
    dropped = [h for c, h in present if (c, h) not in columns and (c, h) not in constant]
    notes = []
    if any(r["status"] == "ok*" for r in rows):
        notes.append(f"ok*: ran to the end, but its max task error is above {TASK_ERROR_MARK:g}")
    if any("†" in v for r in rows for v in r.values()):
        notes.append("†: over the steps done before the scenario stopped")
    if dropped:
        notes.append("not shown at this width: " + ", ".join(dropped))
    if notes:
        lines += [""] + [_fit(n, width) for n in notes]
    text = "\n".join(lines)
    return text + ("\n" + not_ok_summary(summary, width).rstrip("\n") if reasons else "")


def not_ok_summary(summary: Any, width: int | None = None) -> str:
    """The scenarios that did not end ok, one wrapped paragraph each with its reason,
    after a blank line and a heading ("" when every scenario ended ok)."""
    import shutil
    import textwrap

    width = max(int(width or shutil.get_terminal_size((100, 24)).columns), 40)
    bad = [r for _, r in summary.iterrows() if str(r.get("status", "")) != Status.OK]
    if not bad:
        return ""
    lines = ["", f"not ok ({len(bad)} of {len(summary)}):"]
    several = "manipulator" in summary and summary["manipulator"].nunique() > 1
    for r in bad:
        head = inert(f"  {r['status']}: {r['method']} {r['level']}/{r['objective']}")
        if several:
            head += inert(f" on {r['manipulator']}")
        text = f"{head}: {_cell(r.get('reason', ''))}"
        lines += textwrap.wrap(text, width, subsequent_indent="      ", break_on_hyphens=False)
    return "\n".join(lines) + "\n"
