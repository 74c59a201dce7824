"""The plugin kit: every built-in plugin passes it, and each check catches what it is for."""

from __future__ import annotations

import sys
from functools import cached_property
from importlib import metadata

import numpy as np
import pytest
from least_squares import LeastSquares

from bench.manipulator import MANIPULATORS
from bench.method import METHODS, Method, StepResult
from bench.testing import check_manipulator, check_method
from bench.trajectory import TaskTrajectory
from manipulators.thesis_planar_4dof import ThesisPlanar4DOF


def _skip_without_requirements(cls):
    """Skip a plugin whose ``requirements`` (distributions of an optional extra) are missing."""
    for dist in getattr(cls, "requirements", ()):
        try:
            metadata.distribution(dist)
        except metadata.PackageNotFoundError:
            pytest.skip(f"{cls.name} needs {dist} (an optional extra)")


@pytest.mark.parametrize("name", METHODS.names())
def test_builtin_method_passes_the_kit(name):
    _skip_without_requirements(METHODS.get(name))
    check_method(METHODS.get(name))


@pytest.mark.parametrize("name", MANIPULATORS.names())
def test_builtin_manipulator_passes_the_kit(name):
    _skip_without_requirements(MANIPULATORS.get(name))
    check_manipulator(MANIPULATORS.get(name))


# -- methods that each break one rule ----------------------------------------------------------


class UnknownLevel(LeastSquares):
    name = "kit-unknown-level"
    levels = ("velocity", "jerk")


class ListParameter(LeastSquares):
    name = "kit-list-parameter"
    parameters = {"weights": [1.0, 2.0]}


class BadReference(LeastSquares):
    name = "kit-bad-reference"
    references = {"velocity": ("potential",)}  # potential is a position-level objective


class NoStep(Method):
    name = "kit-no-step"
    levels = ("velocity",)


class DriftingName(LeastSquares):
    """Rewrites its own parameter: the name it reports does not give it back."""

    name = "kit-drifting-name"
    parameters = {"gain": 1.0}

    def __init__(self, **params):
        super().__init__(**params)
        self.params["gain"] = round(float(self.params["gain"]) * 1.5, 3)


class BareTuple(LeastSquares):
    name = "kit-bare-tuple"

    def step(self, problem):
        return super().step(problem).solution, True


class WrongShape(LeastSquares):
    name = "kit-wrong-shape"

    def step(self, problem):
        return StepResult(np.zeros(problem.n - 1), converged=True)


class FloatIterations(LeastSquares):
    name = "kit-float-iterations"

    def step(self, problem):
        return StepResult(super().step(problem).solution, converged=True, iterations=1.5)


class Mutator(LeastSquares):
    """Nudges the configuration it was given, in place."""

    name = "kit-mutator"

    def step(self, problem):
        problem.q[0] += 1e-9
        return super().step(problem)


class ModelPatcher(LeastSquares):
    """Tells the model it was handed that its loops are closed, whatever the configuration."""

    name = "kit-model-patcher"

    def step(self, problem):
        model = problem.model
        model.loop_closure = lambda q: np.zeros(np.shape(q)[:-1] + (model.n_loops,))
        return super().step(problem)


class ClassPatcher(LeastSquares):
    """Replaces the model class's loop closure, for every instance (then puts it back)."""

    name = "kit-class-patcher"

    def step(self, problem):
        cls = type(problem.model)
        cls.loop_closure = lambda self, q: np.zeros(np.shape(q)[:-1] + (self.n_loops,))
        return super().step(problem)


class TrajectoryWriter(LeastSquares):
    """Finds the trajectory in its caller's frames (setup is not handed it), makes its
    read-only targets writeable again, and moves them."""

    name = "kit-trajectory-writer"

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


def test_valid_methods_pass():
    check_method(LeastSquares)
    check_method(Seeded)
    check_method(LeastSquares, level="velocity")


@pytest.mark.parametrize(
    "cls, check, detail",
    [
        (UnknownLevel, "declaration", "levels"),
        (ListParameter, "declaration", "weights"),
        (BadReference, "declaration", "potential"),
        (NoStep, "declaration", "no `step`"),
        (DriftingName, "identity", "kit-drifting-name"),
        (BareTuple, "step", "returned tuple"),
        (WrongShape, "step", "expected (8,)"),
        (FloatIterations, "step", "iterations = 1.5"),
        (Mutator, "no mutation", "problem."),
        (ModelPatcher, "no mutation", "model.loop_closure"),
        (ClassPatcher, "no mutation", "model class ThesisPlanar4DOF.loop_closure"),
        (TrajectoryWriter, "no mutation", "trajectory.x"),
        (Unseeded, "determinism", "differ"),
    ],
)
def test_each_check_catches_its_defect(cls, check, detail):
    with pytest.raises(AssertionError) as err:
        check_method(cls)
    message = str(err.value)
    assert message.startswith(f"method '{cls.name}': {check}: "), message
    assert detail in message


def test_mutation_names_the_array():
    with pytest.raises(AssertionError, match=r"changed problem\.q in place"):
        check_method(Mutator, level="velocity")


def test_a_patched_class_is_restored_after_the_check():
    from manipulators.thesis_planar_4dof import ThesisPlanar4DOF

    original = ThesisPlanar4DOF.__dict__.get("loop_closure")
    with pytest.raises(AssertionError, match="loop_closure"):
        check_method(ClassPatcher, level="velocity")
    assert ThesisPlanar4DOF.__dict__.get("loop_closure") is original


def test_a_level_it_does_not_support_is_named():
    with pytest.raises(AssertionError, match="does not support the position level"):
        check_method(LeastSquares, level="position")


# -- models that each break one rule -------------------------------------------------------------


class _Thesis(ThesisPlanar4DOF):
    """The thesis model under another name, reusing its derived code (no new derivation)."""

    @cached_property
    def _generated(self):
        return ThesisPlanar4DOF()._generated


class WrongJacobian(_Thesis):
    name = "kit-wrong-jacobian"

    def task_jacobian(self, q):
        jac = super().task_jacobian(q).copy()
        jac[..., 1] *= 1.01
        return jac


class NegativeMass(_Thesis):
    name = "kit-negative-mass"

    def mass_matrix(self, q):
        mm = super().mass_matrix(q).copy()
        mm[..., 0, 0] *= -1.0
        return mm


class NoCoriolis(_Thesis):
    """Drops the velocity-product terms: statics still right, dynamics wrong."""

    name = "kit-no-coriolis"

    def coriolis(self, q, qd):
        return np.zeros(np.broadcast_shapes(np.shape(q), np.shape(qd)))


class OpenChain(_Thesis):
    name = "kit-open-chain"

    def initial_configuration(self):
        q = super().initial_configuration()
        q[4] += 0.5  # theta12 half a radian off: far from closing
        return q


class OutsideLimits(_Thesis):
    name = "kit-outside-limits"

    def initial_configuration(self):
        q = super().initial_configuration()
        q[1] = 7.0  # s1 beyond its 6.8 m limit
        return q


class PointwiseOnly(_Thesis):
    name = "kit-pointwise-only"

    def potential_energy(self, q):
        return super().potential_energy(np.asarray(q)[..., :])[..., None].sum(axis=-1) * (
            1.0 if np.ndim(q) == 1 else np.nan
        )


def test_valid_model_passes():
    check_manipulator(_Thesis)


@pytest.mark.parametrize(
    "cls, check, detail",
    [
        (WrongJacobian, "jacobians", "task_jacobian"),
        (NegativeMass, "mass matrix", "positive definite"),
        (NoCoriolis, "power", "d(KE+PE)/dt"),
        (OpenChain, "loop closure", "moves a joint"),
        (OutsideLimits, "limits", "s1"),
        (PointwiseOnly, "batches", "potential_energy"),
    ],
)
def test_each_model_check_catches_its_defect(cls, check, detail):
    with pytest.raises(AssertionError) as err:
        check_manipulator(cls)
    message = str(err.value)
    assert message.startswith(f"manipulator '{cls.name}': {check}: "), message
    assert detail in message
