"""The acceleration-level study from a run directory: joint-rate figures and the table.

``write_acceleration_figures(run_dir, out_dir)`` reads the run's ``summary.parquet``
and ``steps.parquet`` (for instance of ``rrbench run bench/configs/acceleration.toml``),
keeps the acceleration-level scenarios and writes

- one PNG per (manipulator, trajectory), a panel per objective: the norm of the
  actuator rates ||qd_a|| = sqrt(sum_i qd_a,i^2) [rad/s and m/s, as the
  actuators' units mix] against time [s], one curve per scheme (method
  configuration), on a log scale,
  a cross where a scheme left the manifold (``diverged``): the Hollerbach-Suh
  blow-up of the local torque norm and what its fixes do;
- ``acceleration_table.csv`` and ``acceleration_table.md``: per scheme the steps
  completed, max task error, max loop-closure residual, peak ||qd_a||, the
  median and largest optimality gap to the exact reference of every visited
  state (as graded by the framework), and the method's time (setup and steps).

``python -m rrbench.report.accel_figures RUN_DIR [OUT_DIR]`` does the same from a shell
(OUT_DIR defaults to RUN_DIR/acceleration-figures).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from rrbench.core import Status

#: Columns of the table, with their headings.
TABLE_COLUMNS = {
    "manipulator": "manipulator",
    "objective": "objective",
    "method": "scheme",
    "status": "status",
    "steps_completed": "steps",
    "max_task_error": "max task err",
    "max_loop_residual": "max loop res",
    "peak_rate_norm": "peak |qd_a|",
    "median_gap": "median gap",
    "max_gap": "max gap",
    "total_time": "time [s]",
}


def _active_rate_columns(steps: Any, manipulator: str) -> list[str]:
    from rrbench.manipulator import MANIPULATORS

    model = MANIPULATORS.create(manipulator)
    return [f"qd_{model.joint_names[i]}" for i in model.active]


def acceleration_table(summary: Any, steps: Any) -> Any:
    """One row per acceleration-level scenario of a run (pandas frames in, frame out)."""
    import pandas as pd

    rows = []
    accel = summary[summary["level"] == "acceleration"]
    for _, row in accel.iterrows():
        mine = steps[steps["scenario"] == row["scenario"]]
        cols = _active_rate_columns(mine, row["manipulator"])
        rates = mine[cols].to_numpy(dtype=float) if len(mine) else np.zeros((0, len(cols)))
        peak = float(np.max(np.linalg.norm(rates, axis=1))) if len(rates) else np.nan
        rows.append(
            {
                "manipulator": row["manipulator"],
                "trajectory": row["trajectory"],
                "objective": row["objective"],
                "method": row["method"],
                "status": row["status"],
                "steps_completed": f"{int(row.get('steps_done', 0))}/{int(row.get('steps', 0))}",
                "max_task_error": row.get("max_task_error", np.nan),
                "max_loop_residual": row.get("max_loop_residual", np.nan),
                "peak_rate_norm": peak,
                "median_gap": row.get("median_gap", np.nan),
                "max_gap": row.get("max_gap", np.nan),
                "total_time": row.get("total_time", np.nan),
            }
        )
    return pd.DataFrame(rows)


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return "-" if not np.isfinite(value) else f"{value:.2g}"
    return str(value)


def markdown_table(table: Any) -> str:
    """The table in Markdown, with TABLE_COLUMNS' headings."""
    cols = [c for c in TABLE_COLUMNS if c in table.columns]
    lines = ["| " + " | ".join(TABLE_COLUMNS[c] for c in cols) + " |"]
    lines.append("|" + "|".join("---" for _ in cols) + "|")
    for _, row in table.iterrows():
        cells = [f"`{row[c]}`" if c == "method" else _fmt(row[c]) for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _stem(*parts: str) -> str:
    return re.sub(r"[^A-Za-z0-9.=-]+", "_", "__".join(parts)).strip("_")


def write_acceleration_figures(
    run_dir: str | Path, out_dir: str | Path | None = None
) -> list[Path]:
    """Write the figures and the table of a run's acceleration level; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "acceleration-figures"
    out.mkdir(parents=True, exist_ok=True)
    summary = pd.read_parquet(run_dir / "summary.parquet")
    steps = pd.read_parquet(run_dir / "steps.parquet")
    table = acceleration_table(summary, steps)
    written = []
    if len(table):
        table.to_csv(out / "acceleration_table.csv", index=False)
        (out / "acceleration_table.md").write_text(markdown_table(table))
        written += [out / "acceleration_table.csv", out / "acceleration_table.md"]
    accel = summary[summary["level"] == "acceleration"]
    for (manipulator, trajectory), group in accel.groupby(
        ["manipulator", "trajectory"], sort=False
    ):
        objectives = list(dict.fromkeys(group["objective"]))
        fig, axes = plt.subplots(
            len(objectives), 1, figsize=(13.5, 2.9 * len(objectives)), sharex=True, squeeze=False
        )
        for ax, objective in zip(axes[:, 0], objectives, strict=True):
            for _, row in group[group["objective"] == objective].iterrows():
                mine = steps[steps["scenario"] == row["scenario"]]
                if not len(mine):
                    continue
                cols = _active_rate_columns(mine, manipulator)
                norm = np.maximum(np.linalg.norm(mine[cols].to_numpy(dtype=float), axis=1), 1e-6)
                label = f"{row['method']} ({row['status']}, {len(mine)} steps)"
                (line,) = ax.plot(mine["t"], norm, label=label, lw=1.3)
                if row["status"] == Status.DIVERGED:
                    ax.plot(mine["t"].iloc[-1], norm[-1], "x", color=line.get_color(), ms=8)
            ax.set_yscale("log")
            ax.set_ylabel("||qd_a||")
            ax.set_title(f"{objective}: {manipulator}, {trajectory}", fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        axes[-1, 0].set_xlabel("t [s]")
        fig.tight_layout()
        path = out / f"rate_norm__{_stem(manipulator, trajectory)}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    """``python -m rrbench.report.accel_figures RUN_DIR [OUT_DIR]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not 1 <= len(args) <= 2:
        print("usage: python -m rrbench.report.accel_figures RUN_DIR [OUT_DIR]", file=sys.stderr)
        return 2
    for path in write_acceleration_figures(*args):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
