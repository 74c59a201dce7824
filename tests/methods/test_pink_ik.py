"""pink: pin-pink's differential IK on urdf models, integrated and graded by the framework."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pink")
pytest.importorskip("pinocchio")

from rrbench.errors import ConfigError  # noqa: E402
from rrbench.lie import rotation_log  # noqa: E402
from rrbench.manipulator import MANIPULATORS  # noqa: E402
from rrbench.method import METHODS  # noqa: E402
from rrbench.methods.pink_ik import PinkIK  # noqa: E402
from rrbench.objectives import OBJECTIVES  # noqa: E402
from rrbench.problem import State, build_step  # noqa: E402
from rrbench.run.config import Scenario  # noqa: E402
from rrbench.run.scenario import run_scenario  # noqa: E402
from rrbench.testing import check_method  # noqa: E402
from rrbench.trajectory import TaskSample  # noqa: E402

PANDA = "urdf[robot=panda,task=pose]"
CIRCLE = "circle[radius=0.1,steps=100,duration=4.0]"


def _final_configuration(steps, model) -> np.ndarray:
    return np.array([steps[f"q_{name}"][-1] for name in model.joint_names])


@pytest.mark.parametrize("task", ["pose", "position"])
def test_tracks_a_circle_within_limits(task):
    model_spec = f"urdf[robot=panda,task={task}]"
    steps, summary = run_scenario(Scenario(model_spec, CIRCLE, "velocity", "kinetic", "pink", 0))
    assert summary["steps_done"] == 100 and summary["converged_fraction"] == 1.0
    # each step aims at the next instant's pose: the framework's integrated state tracks it
    assert summary["max_task_error"] < 1e-3
    assert summary["limit_violations"] == 0
    # soft tasks answer a problem of their own, not the step equations A u = b
    assert summary["status"] in ("ok", "infeasible"), summary["reason"]


def test_posture_task_resolves_the_redundancy_cyclically():
    # Around a closed path, minimum-norm rates drift along the self-motion; the posture task
    # pulls the arm back to its posture, so the joint path closes too.
    model = MANIPULATORS.create(PANDA)
    q0 = model.initial_configuration()
    drift = {}
    for cost in (0.0, 1e-3):
        steps, summary = run_scenario(
            Scenario(PANDA, CIRCLE, "velocity", "kinetic", f"pink[posture_cost={cost}]", 0)
        )
        assert summary["max_task_error"] < 1e-3
        drift[cost] = float(np.linalg.norm(_final_configuration(steps, model) - q0))
    assert drift[1e-3] < 1e-4 < 1e-2 < drift[0.0]


def test_one_step_reaches_the_next_pose_to_second_order():
    model = MANIPULATORS.create(PANDA)
    method = METHODS.create("pink[posture_cost=0.0]")
    objective = OBJECTIVES.create("kinetic")
    q = model.initial_configuration() + 0.1
    method.prepare(model)
    rate = np.array([0.05, -0.02, 0.03, 0.1, 0.0, -0.1])
    errors = []
    for dt in (0.02, 0.01):
        problem = build_step(
            model,
            "velocity",
            objective,
            TaskSample(0, 0.0, dt, model.task(q), rate, 0 * rate),
            State(q, 0 * q),
            0 * q,
        )
        out = method.step(problem)
        assert out.converged, out.message
        reached = model.frame_transform(q + out.solution * dt)
        target = model.task_transform(model.task(q) + rate * dt)
        rel = target[:3, :3] @ reached[:3, :3].T
        errors.append(
            np.hypot(
                np.linalg.norm(target[:3, 3] - reached[:3, 3]), np.linalg.norm(rotation_log(rel))
            )
        )
    # the first-order step leaves an O(dt^2) error: a quarter when dt halves
    assert errors[0] < 1e-4
    assert 0.15 < errors[1] / errors[0] < 0.35


def test_models_without_pinocchio_are_refused_and_the_kit_passes():
    _, summary = run_scenario(
        Scenario("panda-7dof[task=pose]", "line[steps=3]", "velocity", "kinetic", "pink", 0)
    )
    assert summary["status"] == "error"
    assert (
        "Refused: pink cannot run on panda-7dof[task=pose]: needs a serial urdf"
        in (summary["reason"])
    )
    _, summary = run_scenario(
        Scenario(PANDA, "line[steps=3]", "velocity", "kinetic", "pink[solver=no-such-qp]", 0)
    )
    assert summary["status"] == "error" and "no-such-qp" in summary["reason"]
    check_method(PinkIK)


@pytest.mark.parametrize(
    "spec",
    ["pink[position_cost=0.0]", "pink[posture_cost=-1.0]", "pink[damping=nan]"],
)
def test_bad_parameters_are_refused(spec):
    with pytest.raises(ConfigError):
        METHODS.create(spec)
