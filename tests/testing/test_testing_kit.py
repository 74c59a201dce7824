"""The plugin kit: every built-in method passes it, and each check catches what it is for.

The built-in models run the kit in their own test files, with their own configurations
and tolerances (``test_every_registered_model_runs_the_kit`` sees to it).
"""

from __future__ import annotations

import dataclasses
import re
import sys
from functools import cached_property
from pathlib import Path

import numpy as np
import pytest
from least_squares import LeastSquares

from rrbench.errors import ConfigError
from rrbench.manipulator import MANIPULATORS
from rrbench.manipulators.thesis_planar_4dof import ThesisPlanar4DOF
from rrbench.method import METHODS, Method, StepResult
from rrbench.params import Interval, Param, TupleOf
from rrbench.testing import (
    CheckSkipped,
    central_difference,
    check_manipulator,
    check_method,
    iter_manipulator_checks,
    iter_method_checks,
    parametrize_with_checks,
)
from rrbench.trajectory import TaskTrajectory


@parametrize_with_checks(*(METHODS.get(name) for name in METHODS.names()))
def test_builtin_method_passes_the_kit(check):
    check()


def test_every_registered_model_runs_the_kit():
    """Each registered manipulator has a test file that parametrizes the kit with it."""
    texts = [p.read_text() for p in Path(__file__).parents[1].rglob("test_*.py")]
    kit_files = [t for t in texts if "parametrize_with_checks(" in t and "def test_kit" in t]
    for name in MANIPULATORS.names():
        cls = MANIPULATORS.get(name)
        pattern = re.compile(rf"[\"']{re.escape(name)}(\[|[\"'])|\b{cls.__name__}\b")
        assert any(pattern.search(t) for t in kit_files), f"no test file runs the kit on {name}"


def _named(checks, name):
    (check,) = [c for c in checks if c.name == name]
    return check


# -- methods that each break one rule ----------------------------------------------------------


class UnknownLevel(LeastSquares):
    name = "kit-unknown-level"
    caught_by = ("declaration", "levels")
    levels = ("velocity", "jerk")


class ListParameter(LeastSquares):
    name = "kit-list-parameter"
    caught_by = ("declaration", "weights")
    parameters = {"weights": Param([1.0, 2.0], TupleOf(Interval(float, 0.0, 10.0)))}


class BadReference(LeastSquares):
    name = "kit-bad-reference"
    caught_by = ("declaration", "potential")
    references = {"velocity": ("potential",)}  # potential is a position-level objective


class NoStep(Method):
    name = "kit-no-step"
    caught_by = ("declaration", "no `step`")
    levels = ("velocity",)


class DriftingName(LeastSquares):
    """Rewrites its own parameter: the name it reports does not give it back."""

    name = "kit-drifting-name"
    caught_by = ("identity[gain]", "kit-drifting-name")
    parameters = {"gain": Param(1.0, Interval(float, 0.0, 100.0))}

    def __init__(self, **params):
        super().__init__(**params)
        self.params["gain"] = round(float(self.params["gain"]) * 1.5, 3)


class Clamping(LeastSquares):
    """Clamps a gain outside its domain into it instead of refusing it."""

    name = "kit-clamping"
    caught_by = ("domain[gain]", "gain=-1.0 (given) is accepted, as 0.0")
    parameters = {"gain": Param(1.0, Interval(float, 0.0, 100.0))}

    def __init__(self, **params):
        params["gain"] = min(max(params.get("gain", 1.0), 0.0), 100.0)
        super().__init__(**params)


class BareTuple(LeastSquares):
    name = "kit-bare-tuple"
    caught_by = ("step[velocity]", "returned tuple")

    def step(self, problem):
        return super().step(problem).solution, True


class WrongShape(LeastSquares):
    name = "kit-wrong-shape"
    caught_by = ("step[velocity]", "expected (8,)")

    def step(self, problem):
        return StepResult(np.zeros(problem.n - 1), converged=True)


class FloatIterations(LeastSquares):
    name = "kit-float-iterations"
    caught_by = ("step[velocity]", "iterations must be an integer, got float")

    def step(self, problem):
        return StepResult(super().step(problem).solution, converged=True, iterations=1.5)


class Mutator(LeastSquares):
    """Nudges the configuration it was given, in place."""

    name = "kit-mutator"
    caught_by = ("no mutation[velocity]", "problem.")

    def step(self, problem):
        problem.q[0] += 1e-9
        return super().step(problem)


class ModelPatcher(LeastSquares):
    """Tells the model it was handed that its loops are closed, whatever the configuration."""

    name = "kit-model-patcher"
    caught_by = ("no mutation[velocity]", "model.loop_closure")

    def step(self, problem):
        model = problem.model
        model.loop_closure = lambda q: np.zeros(np.shape(q)[:-1] + (model.n_loops,))
        return super().step(problem)


class ClassPatcher(LeastSquares):
    """Replaces the model class's loop closure, for every instance (then puts it back)."""

    name = "kit-class-patcher"
    caught_by = ("no mutation[velocity]", "model class ThesisPlanar4DOF.loop_closure")

    def step(self, problem):
        cls = type(problem.model)
        cls.loop_closure = lambda self, q: np.zeros(np.shape(q)[:-1] + (self.n_loops,))
        return super().step(problem)


class TrajectoryWriter(LeastSquares):
    """Finds the trajectory in its caller's frames (setup is not handed it), makes its
    read-only targets writeable again, and moves them."""

    name = "kit-trajectory-writer"
    caught_by = ("no mutation[velocity]", "trajectory.x")

    def setup(self, model):
        super().setup(model)
        frame = sys._getframe(1)
        while not isinstance(frame.f_locals.get("trajectory"), TaskTrajectory):
            frame = frame.f_back
        trajectory = frame.f_locals["trajectory"]
        trajectory.x.setflags(write=True)
        trajectory.x[1:] = trajectory.x[0]


class Unseeded(LeastSquares):
    """Adds null-space noise from an unseeded generator instead of the seeded self.rng."""

    name = "kit-unseeded"
    caught_by = ("determinism[velocity]", "differ")

    def step(self, problem):
        u = super().step(problem).solution
        null = np.eye(problem.n) - np.linalg.pinv(problem.A) @ problem.A
        return StepResult(u + null @ np.random.default_rng().normal(size=problem.n), True)


class Seeded(Unseeded):
    """The same noise from self.rng (seeded by the framework): deterministic."""

    name = "kit-seeded"

    def step(self, problem):
        u = LeastSquares.step(self, problem).solution
        null = np.eye(problem.n) - np.linalg.pinv(problem.A) @ problem.A
        return StepResult(u + 1e-3 * null @ self.rng.normal(size=problem.n), True)


class Validated(LeastSquares):
    """Refuses every gain but its default: the kit cannot name a changed one."""

    name = "kit-validated"
    parameters = {"gain": Param(1.0, Interval(float, 0.0, 100.0))}

    def __init__(self, **params):
        super().__init__(**params)
        if self.params["gain"] != 1.0:
            raise ConfigError("kit-validated[gain]", "only the default gain")


def test_valid_methods_pass():
    assert check_method(LeastSquares) == {}
    check_method(Seeded)
    check_method(LeastSquares, level="velocity")


def test_a_refused_value_is_reported_as_a_skip_with_its_reason():
    skipped = check_method(Validated, level="velocity")
    assert list(skipped) == ["identity[gain]"]
    assert "refuses gain = 3.0, 0.5" in skipped["identity[gain]"]
    with pytest.raises(CheckSkipped, match="only the default gain"):
        _named(iter_method_checks(Validated), "identity[gain]")()


#: The hostile methods: each declares the named check that catches it and what it says.
HOSTILE = [
    UnknownLevel,
    ListParameter,
    BadReference,
    NoStep,
    DriftingName,
    Clamping,
    BareTuple,
    WrongShape,
    FloatIterations,
    Mutator,
    ModelPatcher,
    ClassPatcher,
    TrajectoryWriter,
    Unseeded,
]


@pytest.mark.parametrize("cls", HOSTILE, ids=lambda c: c.name)
def test_each_check_catches_its_defect(cls):
    """The named check fails on its own, and the loop reports it among all failures."""
    check, detail = cls.caught_by
    family = check.split("[")[0]
    with pytest.raises(AssertionError) as err:
        _named(iter_method_checks(cls), check)()
    message = str(err.value)
    assert message.startswith(f"method '{cls.name}': {family}: "), message
    assert detail in message
    with pytest.raises(AssertionError) as every:
        check_method(cls)
    assert message in str(every.value).splitlines()


def test_every_failure_is_reported_not_the_first():
    """A method that mutates its problem and is unseeded fails both checks at both levels."""

    class Both(Mutator):
        name = "kit-both"

        def step(self, problem):
            out = super().step(problem)
            return StepResult(out.solution + 1e-9 * np.random.default_rng().random(), True)

    with pytest.raises(AssertionError) as err:
        check_method(Both)
    lines = str(err.value).splitlines()
    assert [line.split(": ")[1] for line in lines] == ["no mutation", "determinism"] * 2, lines


def test_mutation_names_the_array():
    with pytest.raises(AssertionError, match=r"changed problem\.q in place"):
        check_method(Mutator, level="velocity")


def test_a_patched_class_is_restored_after_the_check():
    original = ThesisPlanar4DOF.__dict__.get("loop_closure")
    with pytest.raises(AssertionError, match="loop_closure"):
        check_method(ClassPatcher, level="velocity")
    assert ThesisPlanar4DOF.__dict__.get("loop_closure") is original


def test_a_level_it_does_not_support_is_named():
    with pytest.raises(AssertionError, match="does not support the position level"):
        check_method(LeastSquares, level="position")


def test_checks_have_one_pytest_id_each():
    ids = [c.id for c in iter_manipulator_checks(ThesisPlanar4DOF)]
    assert len(ids) == len(set(ids))
    assert "thesis-planar-4dof:task-jacobian" in ids and "thesis-planar-4dof:identity[L1]" in ids
    variant = [c.id for c in iter_manipulator_checks(ThesisPlanar4DOF, {"mu": 2.0})]
    assert variant[0] == "thesis-planar-4dof[mu=2.0]:joints"  # the class's checks come once
    methods = [c.id for c in iter_method_checks(LeastSquares)]
    assert methods[-3:] == [
        "test-least-squares-rates:step[acceleration]",
        "test-least-squares-rates:no-mutation[acceleration]",
        "test-least-squares-rates:determinism[acceleration]",
    ]


def test_options_are_checked_when_given():
    with pytest.raises(TypeError, match="amplitud"):
        list(iter_manipulator_checks(ThesisPlanar4DOF, amplitud=0.1))
    with pytest.raises(ValueError, match="no manipulator check named"):
        list(iter_manipulator_checks(ThesisPlanar4DOF, tolerances={"jacobian": (1e-7, 0.0)}))


def test_central_difference_of_a_batch():
    x = np.array([[0.3, -1.2], [2.0, 0.5]])
    jac = central_difference(lambda v: np.stack([np.sin(v[..., 0]) * v[..., 1]], -1), x)
    assert jac.shape == (2, 1, 2)
    want = np.stack([np.cos(x[:, 0]) * x[:, 1], np.sin(x[:, 0])], -1)[:, None, :]
    np.testing.assert_allclose(jac, want, rtol=1e-9, atol=1e-10)


# -- models that each break one rule -------------------------------------------------------------


class _Thesis(ThesisPlanar4DOF):
    """The thesis model under another name, reusing its derived code (no new derivation)."""

    @cached_property
    def _generated(self):
        return ThesisPlanar4DOF()._generated


class GravityNotDerived(_Thesis):
    """Declares gravity derived=False, which describe() reads: models with different g
    would share one generated code."""

    name = "kit-gravity-not-derived"
    caught_by = ("declaration",)
    parameters = {
        **ThesisPlanar4DOF.parameters,
        "g": dataclasses.replace(ThesisPlanar4DOF.parameters["g"], derived=False),
    }


class WrongJacobian(_Thesis):
    """The sign of the task Jacobian's s1 column flipped (the bias check, which compares
    with differences of the Jacobian, sees it too)."""

    name = "kit-wrong-jacobian"
    caught_by = ("task jacobian", "task bias", "active task jacobian")

    def task_jacobian(self, q):
        jac = super().task_jacobian(q).copy()
        jac[..., 1] *= -1.0
        return jac


class WrongLoopJacobian(_Thesis):
    """The loop-closure Jacobian off by 1 % in its theta12 column."""

    name = "kit-wrong-loop-jacobian"
    caught_by = (
        "loop-closure jacobian",
        "loop-closure bias",
        "velocity map",
        "active task jacobian",
        "static forces",
        "power",
    )

    def loop_closure_jacobian(self, q):
        jac = super().loop_closure_jacobian(q).copy()
        jac[..., 4] *= 1.01
        return jac


class WrongGravity(_Thesis):
    """G of the other sign: U is right, its gradient is not."""

    name = "kit-wrong-gravity"
    caught_by = ("gravity", "static forces", "power")

    def gravity(self, q):
        return -super().gravity(q)


class NoBias(_Thesis):
    name = "kit-no-bias"
    caught_by = ("task bias",)

    def task_bias(self, q, qd):
        return np.zeros(np.broadcast_shapes(np.shape(q), np.shape(qd))[:-1] + (self.task_dim,))


class NegativeMass(_Thesis):
    name = "kit-negative-mass"
    caught_by = ("mass matrix", "coriolis", "power")

    def mass_matrix(self, q):
        mm = super().mass_matrix(q).copy()
        mm[..., 0, 0] *= -1.0
        return mm


class NoCoriolis(_Thesis):
    """Drops the velocity-product terms: statics still right, dynamics wrong."""

    name = "kit-no-coriolis"
    caught_by = ("coriolis", "power")

    def coriolis(self, q, qd):
        return np.zeros(np.broadcast_shapes(np.shape(q), np.shape(qd)))


class ForcesWithoutCoriolis(_Thesis):
    """Its own inverse dynamics, which forget C qd: M, C and G right, tau_a wrong."""

    name = "kit-forces-without-coriolis"
    caught_by = ("actuator forces", "power")

    def actuator_forces(self, q, qd, qdd):
        return super().actuator_forces(q, np.zeros_like(qd), qdd)


class OpenChain(_Thesis):
    name = "kit-open-chain"
    caught_by = ("loop closure",)

    def initial_configuration(self):
        q = super().initial_configuration()
        q[4] += 0.5  # theta12 half a radian off: far from closing
        return q


class OutsideLimits(_Thesis):
    name = "kit-outside-limits"
    # closing the displaced configuration lands near a singularity: the maps there fail too
    caught_by = ("limits", "loop closure", "velocity map", "active task jacobian", "static forces")

    def initial_configuration(self):
        q = super().initial_configuration()
        q[1] = 7.0  # s1 beyond its 6.8 m limit
        return q


class PointwiseOnly(_Thesis):
    name = "kit-pointwise-only"
    caught_by = ("batches", "gravity")

    def potential_energy(self, q):
        return super().potential_energy(np.asarray(q)[..., :])[..., None].sum(axis=-1) * (
            1.0 if np.ndim(q) == 1 else np.nan
        )


#: The broken models: each declares the named checks that catch it (the others pass).
BROKEN = [
    WrongJacobian,
    WrongLoopJacobian,
    WrongGravity,
    NoBias,
    GravityNotDerived,
    NegativeMass,
    NoCoriolis,
    ForcesWithoutCoriolis,
    OpenChain,
    OutsideLimits,
    PointwiseOnly,
]


def test_valid_model_passes():
    """Every check passes (or it would raise), and none is skipped."""
    assert check_manipulator(_Thesis) == {}


@pytest.mark.parametrize(
    "cls, check",
    [(cls, check) for cls in BROKEN for check in cls.caught_by],
    ids=lambda v: v.name if isinstance(v, type) else v.replace(" ", "-"),
)
def test_each_model_check_catches_its_defect(cls, check):
    with pytest.raises(AssertionError) as err:
        _named(iter_manipulator_checks(cls), check)()
    message = str(err.value)
    assert message.startswith(f"manipulator '{cls.name}': {check}: "), message
    assert len(message) > len(f"manipulator '{cls.name}': {check}: ") + 10, message


@pytest.mark.parametrize("cls", BROKEN, ids=lambda c: c.name)
def test_the_loop_reports_every_check_a_model_fails(cls):
    with pytest.raises(AssertionError) as err:
        check_manipulator(cls)
    failed = [line.split(": ")[1] for line in str(err.value).splitlines()]
    assert set(failed) == set(cls.caught_by), failed


def test_a_tighter_tolerance_can_fail():
    """The options reach the checks: no finite difference agrees to 1e-15."""
    checks = iter_manipulator_checks(_Thesis, tolerances={"task jacobian": (1e-15, 0.0)})
    with pytest.raises(AssertionError, match="rtol 1e-15"):
        _named(checks, "task jacobian")()


def test_a_parameter_outside_the_derivation_shares_the_generated_code():
    """drive_limits (declared derived=False) does not enter describe(): the thesis model
    with and without it loads one generated module; a derived parameter does not."""
    from rrbench.manipulator import MANIPULATORS

    plain = MANIPULATORS.create("thesis-planar-4dof")
    limited = MANIPULATORS.create("thesis-planar-4dof[drive_limits=true,rate_s=0.3]")
    assert limited._generated is plain._generated or (
        limited._generated.__file__ == plain._generated.__file__
    )
    heavier = MANIPULATORS.create("thesis-planar-4dof[g=9.81]")
    assert heavier._generated.__file__ != plain._generated.__file__
