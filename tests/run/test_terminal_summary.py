"""The summary that `rrbench run` and `rrbench show` print: as wide as the terminal, the
non-ok scenarios with their reasons last, "ok" with a large task error marked."""

from __future__ import annotations

import pandas as pd
import pytest

from rrbench.report.terminal import TASK_ERROR_MARK, terminal_summary


def _summary() -> pd.DataFrame:
    base = {
        "manipulator": "thesis-planar-4dof",
        "trajectory": "thesis-trajectory-1",
        "seed": 0,
        "reason": "",
        "max_loop_residual": 1e-12,
        "objective_integral": 3.45,
        "gap_within_1e-06": 1.0,
        "total_time": 0.5,
    }
    rows = [
        dict(
            base,
            method="slsqp",
            level="velocity",
            objective="kinetic",
            status="ok",
            max_task_error=1e-9,
        ),
        dict(
            base,
            method="configuration-control",
            level="velocity",
            objective="kinetic",
            status="ok",
            max_task_error=0.273,
        ),
        dict(
            base,
            method="augmented-jacobian[joints=(theta12,theta3p),feedback_gain=10.0]",
            level="velocity",
            objective="kinetic",
            status="unconverged",
            max_task_error=0.07,
            reason="22 of 400 steps did not converge (first: step 305: algorithmic "
            "singularity: cond(J_a)=1.02e+03 > 1000)",
        ),
        dict(
            base,
            method="lp-acceleration",
            level="acceleration",
            objective="power",
            status="diverged",
            max_task_error=14.1,
            objective_integral=-7.49e13,
            reason="step 5: state left the task or loop-closure manifold by 14.1 (> 1)",
        ),
    ]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("width", [40, 60, 80, 100, 132, 200])
def test_every_line_fits_the_width(width):
    text = terminal_summary(_summary(), width)
    assert max(len(line) for line in text.splitlines()) <= width
    assert text.count("\n") >= 4 + 2  # header, four rows, and the not-ok part


def test_non_ok_scenarios_end_the_summary_with_their_reasons():
    text = terminal_summary(_summary(), 100)
    tail = text.split("not ok (2 of 4):", 1)[1]
    joined = " ".join(tail.split())  # reasons are wrapped, never cut
    assert "diverged: lp-acceleration acceleration/power" in joined
    assert "loop-closure manifold by 14.1 (> 1)" in joined
    assert "cond(J_a)=1.02e+03 > 1000)" in joined


def test_ok_with_a_large_task_error_is_marked_and_partial_numbers_flagged():
    text = terminal_summary(_summary(), 140)
    rows = {line.split()[0]: line for line in text.splitlines() if line and line[0] != " "}
    assert " ok* " in rows["configuration-control"]
    assert " ok " in rows["slsqp"] + " " and "ok*" not in rows["slsqp"]
    assert "-7.49e+13†" in rows["lp-acceleration"]
    assert f"above {TASK_ERROR_MARK:g}" in text and "†:" in text
    # the columns that are the same for every scenario are said once, not repeated
    assert text.splitlines()[0].startswith("manipulator: thesis-planar-4dof")


def test_narrow_terminals_drop_the_last_columns_and_say_so():
    wide, narrow = terminal_summary(_summary(), 200), terminal_summary(_summary(), 70)
    assert "time [s]" in wide and "time [s]" not in narrow.splitlines()[1]
    assert "not shown at this width:" in narrow and "time [s]" in narrow
