"""The acceleration study's figures and table (bench/report/accel_figures.py) from a small run."""

from __future__ import annotations

import numpy as np
import pandas as pd

from rrbench.report.accel_figures import acceleration_table, main, markdown_table
from rrbench.run import runner
from rrbench.run.config import parse_config


def test_figures_and_table_from_a_run(tmp_path):
    config = parse_config(
        {
            "grid": [
                {
                    "manipulators": ["planar-nr[g=0.0]"],
                    "trajectories": ["circle[steps=60,duration=6.0]"],
                    "levels": ["acceleration"],
                    "objectives": ["force-norm", "inertia-force-norm"],
                    "methods": ["qp-force", "qp-force[null_damping=5.0]"],
                },
                {  # another level is left out of the table
                    "manipulators": ["planar-nr"],
                    "trajectories": ["circle[steps=20,duration=2.0]"],
                    "levels": ["velocity"],
                    "objectives": ["kinetic"],
                    "methods": ["qp-velocity"],
                },
            ]
        }
    )
    run_dir = tmp_path / "run"
    summary = runner.run(config, run_dir, progress=False)
    out = tmp_path / "figures"
    assert main([str(run_dir), str(out)]) == 0
    pngs = sorted(out.glob("rate_norm__*.png"))
    assert len(pngs) == 1  # one per manipulator and trajectory
    assert all(p.stat().st_size > 5000 for p in pngs)
    table = pd.read_csv(out / "acceleration_table.csv")
    assert len(table) == 4 and set(table["objective"]) == {"force-norm", "inertia-force-norm"}
    steps = pd.read_parquet(run_dir / "steps.parquet")
    for _, row in table.iterrows():
        mine = steps[(steps["method"] == row["method"]) & (steps["objective"] == row["objective"])]
        rates = mine[["qd_q1", "qd_q2", "qd_q3"]].to_numpy()
        assert row["peak_rate_norm"] == np.max(np.sqrt(np.sum(rates**2, axis=1)))
        ours = summary[
            (summary["method"] == row["method"]) & (summary["objective"] == row["objective"])
        ]
        assert row["max_task_error"] == ours["max_task_error"].iloc[0]
        assert row["steps_completed"] == f"{ours['steps_done'].iloc[0]}/60"
    # the exact QP is its own reference; the damped scheme pays for its damping
    exact = table[table["method"] == "qp-force"]
    assert np.all(exact["max_gap"] <= 1e-9)
    assert np.all(table[table["method"] == "qp-force[null_damping=5.0]"]["median_gap"] > 0)
    text = (out / "acceleration_table.md").read_text()
    assert text.count("\n") == 6 and "`qp-force[null_damping=5.0]`" in text
    assert markdown_table(acceleration_table(summary, steps)) == text


def test_usage_error():
    assert main([]) == 2
