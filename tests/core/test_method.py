"""The shared stepping loop: integration, statuses, and what a bad method turns into."""

from __future__ import annotations

import numpy as np
import pytest
from least_squares import LeastSquares

from rrbench.errors import RRBenchError
from rrbench.method import METHODS, Method, SetupSignatureError, StepResult
from rrbench.objectives import OBJECTIVES
from rrbench.params import TOLERANCE, Interval, Param, Text
from rrbench.registry import Registry
from rrbench.trajectory import TRAJECTORIES


@pytest.fixture(scope="module")
def short_arc():
    return TRAJECTORIES.create("thesis-trajectory-1[steps=30,duration=3.0]").generate(None)


@pytest.fixture(scope="module")
def fine_arc():
    return TRAJECTORIES.create("thesis-trajectory-1[steps=150,duration=3.0]").generate(None)


def _start(thesis, trajectory):
    return thesis.assemble(thesis.initial_configuration(), target=trajectory.x[0]).q


def test_integrator_parameters_only_for_integrated_levels():
    class PositionOnly(Method):
        name = "test-position-only"
        levels = ("position",)
        parameters = {"tol": Param(1e-6, TOLERANCE)}

    assert PositionOnly.defaults() == {"tol": 1e-6}
    assert LeastSquares.defaults() == {
        "feedback_gain": 0.0,
        "project": False,
        "integrator": "explicit",
        "null_damping": 0.0,
        "null_metric": "inertia",
    }


def test_velocity_integration_follows_the_thesis_scheme(thesis, short_arc):
    q0 = _start(thesis, short_arc)
    res = LeastSquares().resolve(
        thesis, short_arc, "velocity", OBJECTIVES.create("kinetic"), q0, np.zeros(8)
    )
    assert res.status == "ok"
    assert res.steps_done == short_arc.n_steps
    # q_{k+1} = q_k + qd_k dt (7.103)
    np.testing.assert_allclose(res.q[1:], res.q[:-1] + res.qd[:-1] * short_arc.dt, atol=1e-14)
    np.testing.assert_allclose(
        thesis.task_jacobian(res.q) @ res.qd[..., None], short_arc.xd[..., None], atol=1e-9
    )


def test_feedback_and_projection_reduce_drift(thesis, short_arc):
    q0 = _start(thesis, short_arc)
    kinetic = OBJECTIVES.create("kinetic")
    errors = {}
    for spec in ({}, {"feedback_gain": 20.0}, {"project": True}):
        res = LeastSquares(**spec).resolve(thesis, short_arc, "velocity", kinetic, q0)
        task = np.linalg.norm(thesis.task(res.q) - short_arc.x, axis=-1).max()
        loop = np.abs(thesis.loop_closure(res.q)).max()
        errors[tuple(spec)] = (task, loop)
    open_task, open_loop = errors[()]
    assert open_loop > 1e-5  # the thesis's open-loop integration drifts off the manifold
    assert errors[("feedback_gain",)][0] < open_task / 3
    assert errors[("feedback_gain",)][1] < open_loop / 3
    assert errors[("project",)][1] < 1e-10


def test_acceleration_level_tracks_with_consistent_integration(thesis, fine_arc):
    q0 = _start(thesis, fine_arc)
    res = LeastSquares(feedback_gain=10.0).resolve(
        thesis, fine_arc, "acceleration", OBJECTIVES.create("power"), q0, np.zeros(8)
    )
    assert res.status == "ok"
    dt = fine_arc.dt
    np.testing.assert_allclose(res.qd[1:], res.qd[:-1] + res.qdd[:-1] * dt, atol=1e-12)
    np.testing.assert_allclose(res.q[1:], res.q[:-1] + res.qd[:-1] * dt, atol=1e-12)
    assert np.linalg.norm(thesis.task(res.q) - fine_arc.x, axis=-1).max() < 5e-3


class Faulty(Method):
    name = "test-faulty"
    levels = ("position",)
    parameters = {"mode": Param("raise", Text()), "at": Param(2, Interval(int, 0, None))}

    def step(self, problem):
        if problem.step < self.params["at"]:
            return StepResult(problem.u0, converged=True)
        mode = self.params["mode"]
        if mode == "raise":
            raise RuntimeError("solver exploded")
        if mode == "nan":
            return StepResult(np.full(problem.n, np.nan), converged=True)
        if mode == "shape":
            return StepResult(np.zeros(3), converged=True)
        if mode == "tuple":
            return problem.u0, True
        if mode == "unconverged":
            return StepResult(problem.u0, converged=False, message="iteration limit")
        raise AssertionError(mode)


@pytest.mark.parametrize(
    "mode, status, reason",
    [
        ("raise", "error", "step 2: RuntimeError: solver exploded"),
        ("nan", "diverged", "step 2: non-finite solution"),
        ("shape", "invalid", "step 2: solution has shape (3,), expected (8,)"),
        ("tuple", "invalid", "step 2: returned tuple"),
    ],
)
def test_faults_become_statuses(thesis, short_arc, mode, status, reason):
    res = Faulty(mode=mode).resolve(
        thesis,
        short_arc,
        "position",
        OBJECTIVES.create("potential"),
        thesis_q := _start(thesis, short_arc),
    )
    assert res.status == status
    assert res.reason == reason
    assert res.steps_done == 2
    np.testing.assert_allclose(res.q[:2], np.stack([thesis_q] * 2))


def test_unconverged_steps_are_kept_and_counted(thesis, short_arc):
    res = Faulty(mode="unconverged", at=25).resolve(
        thesis, short_arc, "position", OBJECTIVES.create("potential"), _start(thesis, short_arc)
    )
    assert res.status == "unconverged"
    assert res.steps_done == short_arc.n_steps
    assert res.converged.sum() == 25
    assert res.reason.startswith("5 of 30 steps did not converge (first: step 25: iteration limit")


def test_timeout_between_steps(thesis, short_arc):
    class Slow(Method):
        name = "test-slow"
        levels = ("position",)

        def step(self, problem):
            import time

            time.sleep(0.02)
            return StepResult(problem.u0, converged=True)

    res = Slow().resolve(
        thesis,
        short_arc,
        "position",
        OBJECTIVES.create("potential"),
        _start(thesis, short_arc),
        timeout=0.05,
    )
    assert res.status == "timeout"
    assert 0 < res.steps_done < short_arc.n_steps


def test_divergence_stops_an_integrated_scenario(thesis, short_arc):
    class Runaway(Method):
        name = "test-runaway"
        levels = ("velocity",)

        def step(self, problem):
            return StepResult(np.full(problem.n, 100.0), converged=True)

    res = Runaway().resolve(
        thesis, short_arc, "velocity", OBJECTIVES.create("kinetic"), _start(thesis, short_arc)
    )
    assert res.status == "diverged"
    assert res.steps_done == 2
    assert "left the task or loop-closure manifold" in res.reason


def test_slsqp_is_registered_and_tracks_at_every_level(thesis, fine_arc):
    assert "slsqp" in METHODS.names()
    q0 = _start(thesis, fine_arc)
    for level, objective in (("position", "potential"), ("velocity", "kinetic")):
        res = METHODS.create(
            "slsqp[feedback_gain=10.0]" if level == "velocity" else "slsqp"
        ).resolve(thesis, fine_arc, level, OBJECTIVES.create(objective), q0, np.zeros(8))
        assert res.status in ("ok", "unconverged"), res.reason
        assert res.converged.mean() > 0.9
        err = np.linalg.norm(thesis.task(res.q) - fine_arc.x, axis=-1)
        assert err.max() < (1e-6 if level == "position" else 2e-3)
        assert np.all(res.q[:, 1:4] >= thesis.lower[1:4] - 1e-9)
        assert np.all(res.q[:, 1:4] <= thesis.upper[1:4] + 1e-9)


def test_slsqp_position_level_reaches_a_minimum(thesis, short_arc):
    """At the first point the slsqp answer is a KKT point: no feasible descent nearby."""
    from rrbench.manipulators.thesis_planar_4dof import ThesisPlanar4DOF

    assert isinstance(thesis, ThesisPlanar4DOF)
    res = METHODS.create("slsqp").resolve(
        thesis, short_arc, "position", OBJECTIVES.create("potential"), _start(thesis, short_arc)
    )
    q = res.q[0]
    tip = short_arc.x[0]
    theta, phi = q[0], thesis.platform_angle(q)
    # Neighbours on the self-motion manifold (same tip) within the limits are no lower.
    dth, dph = np.meshgrid(np.linspace(-0.05, 0.05, 11), np.linspace(-0.05, 0.05, 11))
    nearby = thesis.from_chart(tip, theta + dth, phi + dph).reshape(-1, 8)
    ok = np.all((nearby >= thesis.lower) & (nearby <= thesis.upper), axis=-1)
    assert ok.sum() > 5
    assert thesis.potential_energy(nearby[ok]).min() >= thesis.potential_energy(q) - 1e-6


def test_prepare_seeds_rng_then_hands_setup_the_model(thesis):
    class Recorder(LeastSquares):
        name = "test-setup-recorder"

        def setup(self, model):
            super().setup(model)
            self.handed = (model, self.rng.random())

    method = Recorder()
    method.prepare(thesis, 7)
    assert method.handed == (thesis, np.random.default_rng(7).random())
    generator = np.random.default_rng(3)
    method.prepare(thesis, generator)
    assert method.rng is generator  # a Generator is taken as it is


def test_resolve_seeds_rng_before_setup(thesis, short_arc):
    class SeedReader(LeastSquares):
        name = "test-seed-reader"

        def setup(self, model):
            self.first_draw = self.rng.random()

    method = SeedReader()
    q0 = _start(thesis, short_arc)
    res = method.resolve(thesis, short_arc, "velocity", OBJECTIVES.create("kinetic"), q0, seed=5)
    assert res.status == "ok"
    assert method.first_draw == np.random.default_rng(5).random()


def test_old_setup_signature_is_refused_naming_the_class_and_the_new_one():
    with pytest.raises(SetupSignatureError) as err:

        class OldStyle(LeastSquares):
            name = "test-old-style"

            def setup(self, model, level, objective, trajectory, rng):
                super().setup(model, level, objective, trajectory, rng)

    message = str(err.value)
    assert "test_method" in message and "OldStyle" in message
    assert "setup(self, model, level, objective, trajectory, rng)" in message
    assert "def setup(self, model: Manipulator) -> None" in message and "self.rng" in message
    assert isinstance(err.value, RRBenchError)  # the CLI prints it without a traceback


def test_a_setup_that_accepts_setup_model_is_fine(thesis):
    class Optional(LeastSquares):
        name = "test-optional-setup"

        def setup(self, model, *extra, verbose=False):
            super().setup(model)
            self.handed = (model, extra, verbose)

    method = Optional()
    method.prepare(thesis)
    assert method.handed == (thesis, (), False)


def test_discovery_skips_an_old_setup_plugin_with_the_message(tmp_path, monkeypatch):
    package = tmp_path / "rrbench_old_setup_pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "old.py").write_text(
        "from rrbench.method import Method\n\n\n"
        "class Old(Method):\n"
        '    name = "old-setup"\n'
        '    levels = ("position",)\n\n'
        "    def setup(self, model, level, objective, trajectory, rng):\n"
        "        pass\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    registry = Registry("method", package="rrbench_old_setup_pkg")
    with pytest.warns(RuntimeWarning, match=r"rrbench_old_setup_pkg\.old\.Old: setup\("):
        assert registry.names() == []
    assert registry.broken["rrbench_old_setup_pkg.old"].startswith("SetupSignatureError: ")
