"""The figures of thesis chapter 9 from a run directory, and the local optima of ten steps.

``write_thesis_figures(run_dir, out_dir)`` reads the run's ``steps.parquet``
(for instance of ``rrbench run bench/configs/thesis.toml``), takes for each
level the resolution of its thesis objective -- potential energy at the position
level, kinetic energy at the velocity level, total power at the acceleration
level (7.1), (7.66), (7.108) -- preferring ``hybrid-ga`` and the first seed, and
writes, as PNG files named after the figures they stand for:

- Figures 9.1, 9.2: the tip's x_c and y_c [m] against time [s], desired and
  achieved by each resolution;
- Figures 9.3-9.6: the active joints s1, s2, s3 [m] and theta [rad] against
  time, one curve per resolution;
- Figures 9.7-9.9: potential energy, kinetic energy [J] and total power [W]
  against time, the three resolutions overlaid (the steps table's
  ``potential_energy``, ``kinetic_energy`` and ``power``, computed by the
  framework for every level alike), so that "potential energy is at its minimum
  for potential energy optimization" (chapter 10) can be seen;

and two tables, as CSV and Markdown:

- ``local_optima``: for ten evenly spaced steps of each resolution, the step
  problem rebuilt from the recorded state (rrbench.problem.build_step) and solved
  again, separately, by the resolution's method with a fresh setup; every
  distinct local optimum it meets (``hybrid-ga``'s ``last_optima``) with its
  objective value, next to the value the run recorded -- the thesis's own
  evidence of global optimality (chapter 10);
- ``potential_energy_check``: the potential energy of the three resolutions at
  their common steps, and whether the position-level one is the lowest.

A resolution that stopped early (the acceleration level diverges, see
bench/method.py) is drawn over the steps it did, and its legend says so.
``python -m rrbench.report.thesis_figures RUN_DIR [OUT_DIR]`` does the same from a shell.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from rrbench.core import STOPPED, Status

#: The thesis's objective at each level (ch. 7).
THESIS_OBJECTIVES = {"position": "potential", "velocity": "kinetic", "acceleration": "power"}
LEVEL_NAMES = {
    "position": "potential energy, position level",
    "velocity": "kinetic energy, velocity level",
    "acceleration": "total power, acceleration level",
}
COLOURS = {"position": "#1f77b4", "velocity": "#d62728", "acceleration": "#2ca02c"}
#: (file stem, thesis figure, steps-table column, axis label)
FIGURES = (
    ("figure_9_1_tip_x", "9.1", "x_c", "x_c [m]"),
    ("figure_9_2_tip_y", "9.2", "y_c", "y_c [m]"),
    ("figure_9_3_s1", "9.3", "q_s1", "s1 [m]"),
    ("figure_9_4_s2", "9.4", "q_s2", "s2 [m]"),
    ("figure_9_5_s3", "9.5", "q_s3", "s3 [m]"),
    ("figure_9_6_theta", "9.6", "q_theta", "theta [rad]"),
    ("figure_9_7_potential_energy", "9.7", "potential_energy", "potential energy [J]"),
    ("figure_9_8_kinetic_energy", "9.8", "kinetic_energy", "kinetic energy [J]"),
    ("figure_9_9_power", "9.9", "power", "total power [W]"),
)


def select_resolutions(steps: Any, summary: Any | None = None) -> dict[str, Any]:
    """The steps of each level's thesis resolution, by level (levels absent are left out).

    Among the scenarios of (level, thesis objective), ``hybrid-ga`` configurations
    come first, then the others by name; the lowest seed is taken. The frames are
    sorted by step and carry ``attrs["scenario"]`` and ``attrs["status"]``.
    """
    chosen: dict[str, Any] = {}
    for level, objective in THESIS_OBJECTIVES.items():
        rows = steps[(steps["level"] == level) & (steps["objective"] == objective)]
        if rows.empty:
            continue
        keys = rows[["method", "seed", "scenario"]].drop_duplicates()
        keys = keys.assign(ga=~keys["method"].str.startswith("hybrid-ga"))
        first = keys.sort_values(["ga", "method", "seed"]).iloc[0]
        frame = rows[rows["scenario"] == first["scenario"]].sort_values("step").copy()
        frame.attrs["scenario"] = str(first["scenario"])
        status, reason = Status.OK, ""
        if summary is not None and "scenario" in summary:
            match = summary[summary["scenario"] == first["scenario"]]
            if len(match):
                status = str(match["status"].iloc[0])
                reason = str(match["reason"].iloc[0]) if "reason" in match else ""
        frame.attrs["status"], frame.attrs["reason"] = status, reason
        chosen[level] = frame
    return chosen


def _label(level: str, frame: Any) -> str:
    label = f"{LEVEL_NAMES[level]} ({frame['method'].iloc[0]})"
    if frame.attrs.get("status") in STOPPED:
        label += f": {frame.attrs['status']} after {len(frame)} steps"
    return label


def _figure(resolutions: dict[str, Any], column: str, ylabel: str, title: str) -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2), layout="constrained")
    desired = f"{column}_desired"
    for level, frame in resolutions.items():
        if desired in frame and level == next(iter(resolutions)):
            ax.plot(frame["t"], frame[desired], color="0.6", lw=3.0, label="desired (trajectory 1)")
    for level, frame in resolutions.items():
        marker = "o" if len(frame) < 20 else None
        ax.plot(
            frame["t"],
            frame[column],
            color=COLOURS[level],
            lw=1.4,
            marker=marker,
            ms=3,
            label=_label(level, frame),
        )
    from rrbench.report.figures import _robust_y

    # The axes of every report figure (rrbench.report.figures.robust_limits): a resolution that
    # diverged (the acceleration level's power runs to 1e15 W) does not flatten the others.
    _robust_y(
        ax,
        [
            (
                frame["t"].to_numpy(dtype=float),
                frame[column].to_numpy(dtype=float),
                COLOURS[level],
                frame.attrs.get("status") not in STOPPED,
            )
            for level, frame in resolutions.items()
        ],
    )
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def potential_energy_check(
    resolutions: dict[str, Any], rel_tol: float = 1e-6, manifold_tol: float = 0.1
) -> Any:
    """Potential energy [J] of each resolution at the steps they share, and the check of ch. 10.

    ``holds`` is True where the position-level resolution's energy U*_k, the minimum
    over the configurations at the task point x_d(t_k), is no more than every other
    resolution's U_k, within

        slack_k = rel_tol |U*_k| + L (task_error_k + loop_residual_k),

    since an integrated resolution lags its task point and drifts off its loops by
    those amounts [m] (the explicit scheme of (7.103), (7.113)-(7.115)), and the
    minimum moves with the task point at a slope L [J/m], taken as twice the largest
    |U*_{k+1} - U*_k| / |x_d,k+1 - x_d,k| along the position-level resolution. A state
    further than ``manifold_tol`` [m] off its task point or loops (the recorded state at
    which a resolution diverged) is no configuration of the mechanism there: NaN.
    """
    import pandas as pd

    if "position" not in resolutions:
        raise ValueError("the run has no position-level potential-energy resolution")
    pos = resolutions["position"]
    table = pos[["step", "t", "potential_energy"]].rename(columns={"potential_energy": "position"})
    u_star = pos["potential_energy"].to_numpy(float)
    tip = pos[[c for c in pos.columns if c.endswith("_desired")]].to_numpy(float)
    moved = np.linalg.norm(np.diff(tip, axis=0), axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        slopes = np.abs(np.diff(u_star)) / moved
    slope = 2.0 * float(np.max(slopes[moved > 0], initial=0.0))
    others = []
    for level in ("velocity", "acceleration"):
        if level not in resolutions:
            continue
        frame = resolutions[level]
        drift = frame["task_error"].to_numpy(float) + frame["loop_residual"].to_numpy(float)
        on = drift <= manifold_tol
        other = pd.DataFrame(
            {
                "step": frame["step"].to_numpy(),
                level: np.where(on, frame["potential_energy"].to_numpy(float), np.nan),
                f"{level}_slack": np.where(on, slope * drift, np.nan),
            }
        )
        table = table.merge(other, on="step", how="inner")
        others.append(level)
    holds = np.ones(len(table), dtype=bool)
    slack = rel_tol * table["position"].abs().to_numpy() + 1e-9
    for level in others:
        bound = table[level].to_numpy() + table[f"{level}_slack"].to_numpy()
        holds &= ~(table["position"].to_numpy() > bound + slack)
    table["holds"] = holds
    table.attrs["slope"] = slope
    return table.reset_index(drop=True)


def local_optima(resolutions: dict[str, Any], count: int = 10, manifold_tol: float = 0.1) -> Any:
    """Re-solve ``count`` evenly spaced steps of each resolution; one row per optimum met.

    The steps are spread over those whose recorded state is within ``manifold_tol``
    [m] of its task point and loops (see :func:`potential_energy_check`).

    One row per distinct objective value met at a step: level, objective, method,
    step, t, rank (1 = best), value (objective units), points (how many distinct
    optima have that value: more than one where the optimum is not isolated, as at
    a degenerate LP step), recorded (the run's value at that step), gap =
    (recorded - best) / max(1, |best|), and optima (distinct local optima in all).
    """
    import pandas as pd

    from rrbench.manipulator import MANIPULATORS
    from rrbench.method import METHODS
    from rrbench.objectives import OBJECTIVES
    from rrbench.problem import State, build_step
    from rrbench.trajectory import TRAJECTORIES

    rows: list[dict[str, Any]] = []
    for level, frame in resolutions.items():
        head = frame.iloc[0]
        model = MANIPULATORS.create(str(head["manipulator"]))
        trajectory = TRAJECTORIES.create(str(head["trajectory"])).generate(
            model.task(model.initial_configuration())
        )
        objective = OBJECTIVES.create(str(head["objective"]))
        names = model.joint_names
        q = frame[[f"q_{j}" for j in names]].to_numpy(float)
        qd = frame[[f"qd_{j}" for j in names]].to_numpy(float)
        qdd = frame[[f"qdd_{j}" for j in names]].to_numpy(float)
        unknown = {"position": q, "velocity": qd, "acceleration": qdd}[level]
        drift = frame["task_error"].to_numpy(float) + frame["loop_residual"].to_numpy(float)
        valid = np.flatnonzero(drift <= manifold_tol)  # not the state at which it diverged
        if valid.size == 0:
            continue
        spots = np.round(np.linspace(0, valid.size - 1, min(count, valid.size))).astype(int)
        picks = np.unique(valid[spots])
        for i in picks:
            k = int(frame["step"].iloc[i])
            method = METHODS.create(str(head["method"]))
            method.prepare(model, int(head["seed"]))
            if i > 0:
                u0 = unknown[i - 1]
            elif level == "position":
                u0 = model.initial_configuration()
            else:
                u0 = np.zeros(model.n_joints)
            gain = float(method.params.get("feedback_gain", 0.0))
            state, warm = State(q[i], qd[i]), np.asarray(u0, dtype=float).copy()
            problem = build_step(
                model, level, objective, trajectory.sample(k), state, warm, feedback_gain=gain
            )
            out = method.step(problem)
            optima = getattr(method, "last_optima", None)
            if not optima:
                optima = [(float(problem.cost(out.solution)), np.asarray(out.solution))]
            values = sorted(float(v) for v, _ in optima)
            recorded = float(frame["objective_value"].iloc[i])
            for rank, (value, points) in enumerate(_distinct_values(values), start=1):
                rows.append(
                    {
                        "level": level,
                        "objective": str(head["objective"]),
                        "method": str(head["method"]),
                        "step": k,
                        "t": float(frame["t"].iloc[i]),
                        "rank": rank,
                        "value": value,
                        "points": points,
                        "recorded": recorded,
                        "gap": (recorded - values[0]) / max(1.0, abs(values[0])),
                        "optima": len(values),
                    }
                )
    return pd.DataFrame(rows)


def _distinct_values(values: list[float], rel_tol: float = 1e-9) -> list[tuple[float, int]]:
    """Sorted values merged where equal within rel_tol max(1, |v|): (value, how many)."""
    out: list[tuple[float, int]] = []
    for value in values:
        if out and abs(value - out[-1][0]) <= rel_tol * max(1.0, abs(out[-1][0])):
            out[-1] = (out[-1][0], out[-1][1] + 1)
        else:
            out.append((value, 1))
    return out


def _markdown(table: Any, title: str) -> str:
    """A Markdown table (no extra dependency): header, rule, one line a row."""

    def cell(value: object) -> str:
        if isinstance(value, (float, np.floating)):
            return f"{value:.6g}"
        return str(value)

    cols = list(table.columns)
    lines = [f"# {title}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in table.itertuples(index=False):
        lines.append("| " + " | ".join(cell(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


def write_thesis_figures(run_dir: Path, out_dir: Path, optima_steps: int = 10) -> list[Path]:
    """Write Figures 9.1-9.9 (PNG) and the local-optima and chapter-10 tables; return the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    run_dir, out_dir = Path(run_dir), Path(out_dir)
    steps = pd.read_parquet(run_dir / "steps.parquet")
    summary_path = run_dir / "summary.parquet"
    summary = pd.read_parquet(summary_path) if summary_path.exists() else None
    resolutions = select_resolutions(steps, summary)
    if not resolutions:
        raise ValueError(
            f"{run_dir}: no scenario of a thesis resolution "
            "(potential/position, kinetic/velocity, power/acceleration)"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    trajectory = next(iter(resolutions.values()))["trajectory"].iloc[0]
    for stem, number, column, ylabel in FIGURES:
        fig = _figure(resolutions, column, ylabel, f"Figure {number} ({trajectory})")
        path = out_dir / f"{stem}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)

    optima = local_optima(resolutions, optima_steps)
    for suffix, text in (
        (".csv", optima.to_csv(index=False)),
        (".md", _markdown(optima, f"Local optima met at {optima_steps} steps per resolution")),
    ):
        path = out_dir / f"local_optima{suffix}"
        path.write_text(text)
        written.append(path)
    if "position" in resolutions:
        check = potential_energy_check(resolutions)
        for suffix, text in (
            (".csv", check.to_csv(index=False)),
            (".md", _markdown(check, "Potential energy at the common steps (chapter 10)")),
        ):
            path = out_dir / f"potential_energy_check{suffix}"
            path.write_text(text)
            written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    """``python -m rrbench.report.thesis_figures RUN_DIR [OUT_DIR]``.

    OUT_DIR defaults to RUN_DIR/thesis.
    """
    args = sys.argv[1:] if argv is None else argv
    if not args or len(args) > 2 or args[0] in ("-h", "--help"):
        print("usage: python -m rrbench.report.thesis_figures RUN_DIR [OUT_DIR]", file=sys.stderr)
        return 2
    run_dir = Path(args[0])
    out_dir = Path(args[1]) if len(args) > 1 else run_dir / "thesis"
    for path in write_thesis_figures(run_dir, out_dir):
        print(path)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
