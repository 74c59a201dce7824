"""The chapter 9 reproduction: figures and tables from a small real run of the three resolutions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rrbench.report.thesis_figures import (
    FIGURES,
    potential_energy_check,
    select_resolutions,
    write_thesis_figures,
)
from rrbench.run import runner
from rrbench.run.config import load_config, parse_config

CONFIG = Path(__file__).resolve().parents[2] / "bench" / "configs" / "thesis.toml"
SMALL = "hybrid-ga[population=8,generations=3,population_warm=4,generations_warm=1]"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    config = parse_config(
        {
            "run": {"name": "thesis-small", "seeds": [0]},
            "grid": [
                {
                    "manipulators": ["thesis-planar-4dof"],
                    "trajectories": ["line[dx=-0.2,dy=-0.1,duration=1.0,steps=14]"],
                    "levels": ["position", "velocity", "acceleration"],
                    "objectives": ["potential", "kinetic", "power"],
                    "methods": [SMALL],
                }
            ],
        }
    )
    out = tmp_path_factory.mktemp("thesis-run")
    summary = runner.run(config, out, progress=False)
    return out, summary


def test_the_shipped_config_runs_the_three_thesis_resolutions():
    config = load_config(CONFIG)
    pairs = {(s.level, s.objective, s.method, s.trajectory) for s in config.scenarios}
    assert pairs == {
        ("position", "potential", "hybrid-ga", "thesis-trajectory-1"),
        ("velocity", "kinetic", "hybrid-ga", "thesis-trajectory-1"),
        ("acceleration", "power", "hybrid-ga", "thesis-trajectory-1"),
    }


def test_figures_and_tables_are_written(small_run, tmp_path):
    run_dir, summary = small_run
    assert set(summary["level"]) == {"position", "velocity", "acceleration"}
    paths = write_thesis_figures(run_dir, tmp_path / "figures", optima_steps=4)
    names = {p.name for p in paths}
    for stem, *_ in FIGURES:
        assert f"{stem}.png" in names
    for table in ("local_optima", "potential_energy_check"):
        assert {f"{table}.csv", f"{table}.md"} <= names
    for path in paths:
        assert path.is_file() and path.stat().st_size > 0
        if path.suffix == ".png":
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    optima = pd.read_csv(tmp_path / "figures" / "local_optima.csv")
    assert set(optima["level"]) == {"position", "velocity", "acceleration"}
    assert (optima.groupby(["level", "step"])["rank"].min() == 1).all()
    pos = optima[optima["level"] == "position"]
    assert pos["step"].nunique() == 4
    # The run's answers were the best optimum the separate re-solve met (the thesis's check).
    best = optima[optima["rank"] == 1]
    assert (best["gap"].abs() <= 1e-6).all(), best
    # At the position level the re-solve meets several local optima (the landscape of ch. 8).
    assert (pos.groupby("step")["optima"].first() >= 2).all()
    # The convex velocity-level problem has a single local optimum at every step (ch. 10).
    assert (optima[optima["level"] == "velocity"]["optima"] == 1).all()


def test_potential_energy_is_lowest_for_potential_energy_optimization(small_run):
    run_dir, _ = small_run
    steps = pd.read_parquet(run_dir / "steps.parquet")
    summary = pd.read_parquet(run_dir / "summary.parquet")
    resolutions = select_resolutions(steps, summary)
    check = potential_energy_check(resolutions)
    # The acceleration level stops early (bang-bang power, see bench/method.py): the
    # comparison runs over the steps it did on the manifold, the velocity level over all.
    assert check["acceleration"].notna().sum() >= 3
    assert check["velocity"].notna().all()
    assert check["holds"].all(), check
    # ... and strictly so where the published start is far from the optimum (ch. 9).
    assert (check["position"] < check["velocity"] - 1.0).all()


def test_a_diverged_resolution_does_not_flatten_figure_9_9():
    import pandas as pd

    from rrbench.report.thesis_figures import _figure

    t = np.linspace(0, 4, 400)
    finished = pd.DataFrame({"t": t, "power": np.sin(t), "method": "qp-acceleration"})
    diverged = pd.DataFrame({"t": t[:5], "power": [0, 1e3, 1e8, 1e12, 1e15], "method": "slsqp"})
    finished.attrs["status"], diverged.attrs["status"] = "ok", "diverged"
    fig = _figure({"velocity": finished, "acceleration": diverged}, "power", "P [W]", "9.9")
    lo, hi = fig.axes[0].get_ylim()
    assert (
        -1.0 < lo < -0.75 and 1.0 < hi < 1.2
    )  # sin over [0, 4]; the 1e15 W of the diverged one is clipped
    import matplotlib.pyplot as plt

    plt.close(fig)
