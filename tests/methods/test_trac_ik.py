"""trac-ik: TRAC-IK through pytracik on urdf models, graded by the framework.

Small sizes, generous timeouts (the machine is shared; TRAC-IK's answer depends on its clock).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pytracik")
pytest.importorskip("pinocchio")

from rrbench.errors import ConfigError, Refused  # noqa: E402
from rrbench.manipulator import MANIPULATORS  # noqa: E402
from rrbench.method import METHODS  # noqa: E402
from rrbench.methods.trac_ik import TracIK, chain_joints, quaternion_xyzw  # noqa: E402
from rrbench.objectives import OBJECTIVES  # noqa: E402
from rrbench.problem import State, build_step  # noqa: E402
from rrbench.run.config import Scenario  # noqa: E402
from rrbench.run.scenario import run_scenario  # noqa: E402
from rrbench.testing import check_method  # noqa: E402
from rrbench.trajectory import TaskSample  # noqa: E402


def _quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _setup(spec: str, model_spec: str):
    model = MANIPULATORS.create(model_spec)
    method = METHODS.create(spec)
    objective = OBJECTIVES.create("joint-limit")
    method.prepare(model)
    return model, method, objective


def _problem(model, objective, target, seed):
    zeros = np.zeros_like(target)
    return build_step(
        model,
        "position",
        objective,
        TaskSample(0, 0.0, 0.01, target, zeros, zeros),
        State(seed, 0 * seed),
        seed.copy(),
    )


def test_quaternion_in_xyzw_order_round_trips():
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(200, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    # rotations by nearly pi about each axis (trace near -1) take the other branches
    quats = np.concatenate([quats, [[1, 1e-9, 0, 0], [0, 1, 1e-9, 0], [0, 0, 1, 1e-9]]])
    for q in quats:
        q = q / np.linalg.norm(q)
        got = np.array(quaternion_xyzw(_quaternion_matrix(*q)))
        assert min(np.abs(got - q).max(), np.abs(got + q).max()) < 1e-9


def test_chain_of_the_panda_urdf():
    model = MANIPULATORS.create("urdf[robot=panda,task=pose]")
    base, joints = chain_joints(model.urdf_text, model.frame_name)
    assert base == "panda_link0"
    assert joints == list(model.joint_names) == [f"panda_joint{i}" for i in range(1, 8)]
    with pytest.raises(Refused, match="trac-ik cannot run: the URDF has no link 'no_such_link'"):
        chain_joints(model.urdf_text, "no_such_link")


def _reach_random_goals(model, method, objective, seed):
    """Three targets, the tip at configurations drawn uniformly within the limits (generator
    ``seed``), each solved from the initial configuration: every step must converge. Yields
    (target, the step's solution)."""
    rng = np.random.default_rng(seed)
    start = model.initial_configuration()
    for goal in rng.uniform(model.lower, model.upper, size=(3, model.n_joints)):
        target = model.task(goal)
        out = method.step(_problem(model, objective, target, start))
        assert out.converged, out.message
        yield target, out.solution


@pytest.mark.parametrize("solve_type", ["Speed", "Distance", "Manip1", "Manip2"])
def test_solves_random_reachable_poses_within_limits(solve_type, capfd):
    model, method, objective = _setup(
        f"trac-ik[solve_type={solve_type},timeout=0.05,tolerance=1e-8]",
        "urdf[robot=panda,task=pose]",
    )
    # KDL's warning about the Panda's root inertia went to the captured C stdout, not ours
    assert "inertia" not in capfd.readouterr().out
    for target, q in _reach_random_goals(model, method, objective, seed=1):
        assert np.all(q >= model.lower) and np.all(q <= model.upper)
        assert float(model.task_error(q, target)) <= 1e-6


def test_position_task_is_solved_with_sampled_orientations():
    model, method, objective = _setup(
        "trac-ik[timeout=0.05,tolerance=1e-8]", "urdf[robot=panda,task=position]"
    )
    for target, q in _reach_random_goals(model, method, objective, seed=2):
        assert np.linalg.norm(model.task(q) - target) <= 1e-6


def test_unreachable_target_is_an_unconverged_step():
    model, method, objective = _setup(
        "trac-ik[timeout=0.002,orientation_tries=1]", "urdf[robot=panda,task=position]"
    )
    seed = model.initial_configuration()
    out = method.step(_problem(model, objective, np.array([2.0, 0.0, 0.5]), seed))
    assert not out.converged and "no solution" in out.message
    np.testing.assert_array_equal(out.solution, seed)


def test_graded_by_the_framework_along_a_trajectory():
    scenario = Scenario(
        "urdf[robot=panda,task=pose]",
        "line[dx=0.1,dy=0.05,steps=6,duration=1.0]",
        "position",
        "joint-limit",
        "trac-ik[timeout=0.05,tolerance=1e-8]",
        0,
    )
    steps, summary = run_scenario(scenario)
    assert summary["status"] == "ok", summary["reason"]
    assert summary["feasible_fraction"] == 1.0
    assert summary["limit_violations"] == 0


def test_models_without_a_urdf_are_refused_and_the_kit_passes():
    scenario = Scenario(
        "panda-7dof[task=pose]", "line[steps=3]", "position", "joint-limit", "trac-ik", 0
    )
    _, summary = run_scenario(scenario)
    assert summary["status"] == "error"
    assert (
        "Refused: trac-ik cannot run on panda-7dof[task=pose]: needs a serial urdf"
        in (summary["reason"])
    )
    check_method(TracIK)


@pytest.mark.parametrize(
    "spec",
    [
        "trac-ik[solve_type=Fast]",
        "trac-ik[timeout=0.0]",
        "trac-ik[tolerance=-1e-5]",
        "trac-ik[tolerance=nan]",
        "trac-ik[orientation_tries=-1]",
    ],
)
def test_bad_parameters_are_refused(spec):
    with pytest.raises(ConfigError):
        METHODS.create(spec)
