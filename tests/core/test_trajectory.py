import math

import numpy as np
import pytest

from rrbench.errors import ConfigError
from rrbench.trajectory import (
    TRAJECTORIES,
    Circle,
    Line,
    TaskSample,
    TaskTrajectory,
    path_trajectory,
    quintic_time_scaling,
)

START = np.array([1.2, -0.4, 0.3])


def assert_derivative(f, df, t):
    """df matches the second-order finite-difference derivative of f; the truncation error is
    O(dt^2), below 0.1 % of the signal at the sampling used here."""
    fd = np.gradient(f, t, axis=0, edge_order=2)
    assert np.max(np.abs(fd - df)) <= 2e-3 * np.max(np.abs(df))


def assert_rest_to_rest(traj):
    for array in (traj.xd, traj.xdd):
        np.testing.assert_allclose(array[[0, -1]], 0.0, atol=1e-12)


def test_quintic_boundary_conditions():
    s, ds, dds = quintic_time_scaling(np.array([0.0, 1.0]))
    np.testing.assert_allclose(s, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(ds, [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(dds, [0.0, 0.0], atol=1e-15)


def test_quintic_derivatives_and_shape():
    tau = np.linspace(0.0, 1.0, 2001)
    s, ds, dds = quintic_time_scaling(tau)
    np.testing.assert_allclose(s, 10 * tau**3 - 15 * tau**4 + 6 * tau**5, atol=1e-14)
    assert np.all(np.diff(s) > 0)
    np.testing.assert_allclose(s[1000], 0.5)
    np.testing.assert_allclose(ds.max(), 1.875)  # peak speed at tau = 1/2
    assert_derivative(s, ds, tau)
    assert_derivative(ds, dds, tau)


@pytest.mark.parametrize("spec", ["line", "line[dx=0.3,dy=0.8,duration=2.0,steps=120]"])
def test_line(spec):
    gen = TRAJECTORIES.create(spec)
    traj = gen.generate(START)
    dx, dy = gen.params["dx"], gen.params["dy"]
    assert traj.name == gen.identity
    assert traj.n_steps == gen.params["steps"]
    assert traj.task_dim == 3
    assert math.isclose(traj.t[-1], gen.params["duration"])
    np.testing.assert_allclose(traj.x[0], START)
    np.testing.assert_allclose(traj.x[-1], START + [dx, dy, 0.0], atol=1e-12)
    np.testing.assert_allclose(traj.x[:, 2], START[2])
    # every point lies on the segment
    along = (traj.x[:, :2] - START[:2]) / [dx, dy]
    np.testing.assert_allclose(along[:, 0], along[:, 1], atol=1e-12)
    assert_rest_to_rest(traj)
    assert_derivative(traj.x, traj.xd, traj.t)
    assert_derivative(traj.xd, traj.xdd, traj.t)


@pytest.mark.parametrize(
    "spec", ["circle", "circle[radius=0.2,sweep=3.0,start_angle=2.0,duration=3.0,steps=300]"]
)
def test_circle(spec):
    gen = TRAJECTORIES.create(spec)
    traj = gen.generate(START)
    r, sweep, a0 = gen.params["radius"], gen.params["sweep"], gen.params["start_angle"]
    centre = START[:2] - r * np.array([math.cos(a0), math.sin(a0)])
    np.testing.assert_allclose(traj.x[0], START)
    np.testing.assert_allclose(np.linalg.norm(traj.x[:, :2] - centre, axis=1), r)
    end = centre + r * np.array([math.cos(a0 + sweep), math.sin(a0 + sweep)])
    np.testing.assert_allclose(traj.x[-1, :2], end, atol=1e-12)
    np.testing.assert_allclose(traj.x[:, 2], START[2])
    np.testing.assert_allclose(traj.xd[:, 2], 0.0)
    # counter-clockwise for sweep > 0: angular momentum about the centre is non-negative
    rel = traj.x[:, :2] - centre
    assert np.all(rel[:, 0] * traj.xd[:, 1] - rel[:, 1] * traj.xd[:, 0] >= -1e-12)
    assert_rest_to_rest(traj)
    assert_derivative(traj.x, traj.xd, traj.t)
    assert_derivative(traj.xd, traj.xdd, traj.t)


def test_full_circle_returns_to_start():
    traj = Circle().generate(START)
    np.testing.assert_allclose(traj.x[-1], START, atol=1e-12)
    assert np.ptp(traj.x[:, 0]) == pytest.approx(2 * 0.5, rel=1e-4)


def test_planar_task_and_builtins_registered():
    assert {"line", "circle"} <= set(TRAJECTORIES.names())
    assert TRAJECTORIES.get("line") is Line
    traj = Line(dx=1.0, dy=0.0).generate(np.array([0.0, 0.0]))
    np.testing.assert_allclose(traj.x[-1], [1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    ("spec", "key"),
    [
        ("line[duration=0]", "line[duration]"),
        ("line[duration=-1]", "line[duration]"),
        ("line[duration=inf]", "line[duration]"),
        ("line[steps=1]", "line[steps]"),
        ("line[dx=inf]", "line[dx]"),
        ("circle[radius=0]", "circle[radius]"),
        ("circle[radius=-0.1]", "circle[radius]"),
        ("circle[steps=0]", "circle[steps]"),
        ("circle[sweep=-inf]", "circle[sweep]"),
        ("circle[steps=2.5]", "circle[steps]"),
    ],
)
def test_bad_parameters_name_the_key(spec, key):
    with pytest.raises(ConfigError) as info:
        TRAJECTORIES.create(spec)
    assert info.value.key == key


def test_bad_parameter_given_directly():
    with pytest.raises(ConfigError, match=r"'line\[steps\]'.*an integer in \[2, "):
        Line(steps=1)


def test_task_dimension_must_be_at_least_two():
    with pytest.raises(ConfigError, match="dimension >= 2"):
        Line().generate(np.array([0.5]))
    with pytest.raises(ConfigError, match="dimension >= 2"):
        Circle().generate(np.array([0.5]))


def test_path_trajectory_applies_the_chain_rule():
    # p(s) = s^2 (m = 1): x = s^2, xd = 2 s s_dot, xdd = 2 s_dot^2 + 2 s s_ddot
    def square(s):
        column = s[:, None]
        return column**2, 2 * column, np.full_like(column, 2.0)

    duration = 2.0
    traj = path_trajectory("sq", square, duration, 5)
    s, ds, dds = quintic_time_scaling(np.linspace(0, 1, 5))
    np.testing.assert_allclose(traj.t, [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(traj.x[:, 0], s**2)
    np.testing.assert_allclose(traj.xd[:, 0], 2 * s * ds / duration)
    np.testing.assert_allclose(traj.xdd[:, 0], 2 * (ds / duration) ** 2 + 2 * s * dds / duration**2)
    with pytest.raises(ValueError):
        path_trajectory("sq", lambda s: (s, s, s), 0.0, 5)
    with pytest.raises(ValueError):
        path_trajectory("sq", lambda s: (s, s, s), 1.0, 1)


def make(t, m=2, **override):
    n = len(t)
    arrays = {"x": np.zeros((n, m)), "xd": np.zeros((n, m)), "xdd": np.zeros((n, m))}
    arrays.update(override)
    return TaskTrajectory("test", np.asarray(t, dtype=float), **arrays)


def test_task_trajectory_properties_and_immutability():
    source = np.zeros((4, 2))
    traj = make([0.0, 0.1, 0.2, 0.3], x=source)
    assert (traj.n_steps, traj.task_dim) == (4, 2)
    assert traj.dt == pytest.approx(0.1)
    with pytest.raises(ValueError):
        traj.x[0, 0] = 1.0  # read-only copy
    source[0, 0] = 1.0
    assert traj.x[0, 0] == 0.0


def test_sample_k_is_row_k_with_its_instant_and_step():
    x = np.arange(8.0).reshape(4, 2)
    traj = make([0.5, 0.6, 0.7, 0.8], x=x, xd=-x, xdd=2 * x)
    sample = traj.sample(np.int64(2))
    assert isinstance(sample, TaskSample) and type(sample.step) is int
    assert (sample.step, sample.t, sample.dt) == (2, 0.7, traj.dt)
    for got, row in ((sample.x, x[2]), (sample.xd, -x[2]), (sample.xdd, 2 * x[2])):
        np.testing.assert_array_equal(got, row)
        assert not got.flags.writeable  # a view of the trajectory's read-only arrays
    with pytest.raises(AttributeError):
        sample.t = 0.0  # frozen
    for k in (-1, 4):
        with pytest.raises(IndexError, match=f"sample {k} of 4"):
            traj.sample(k)


@pytest.mark.parametrize(
    ("t", "override", "complaint"),
    [
        ([0.0, 0.1, 0.3], {}, "uniformly"),
        ([0.0, 0.1, 0.2 * (1 + 1e-7)], {}, "uniformly"),
        ([0.0, -0.1, -0.2], {}, "strictly increasing"),
        ([0.0, 0.0, 0.0], {}, "strictly increasing"),
        ([0.0], {}, "N >= 2"),
        ([0.0, 0.1, 0.2], {"x": np.zeros((2, 2))}, "shape"),
        ([0.0, 0.1, 0.2], {"xd": np.zeros((3, 3))}, "shape"),
        ([0.0, 0.1, 0.2], {"xdd": np.zeros(3)}, "shape"),
        ([0.0, 0.1, 0.2], {"xd": np.full((3, 2), np.nan)}, "non-finite"),
        ([0.0, 0.1, np.inf], {}, "non-finite"),
    ],
)
def test_task_trajectory_validation(t, override, complaint):
    with pytest.raises(ValueError, match=complaint):
        make(t, **override)


def test_task_trajectory_accepts_rounding_in_uniform_steps():
    t = np.arange(1000) * 0.01  # not exactly uniform in floating point
    assert make(t).dt == pytest.approx(0.01)


def test_thesis_trajectory_1_is_the_documented_stand_in(thesis):
    from rrbench.trajectory import TRAJECTORIES

    traj = TRAJECTORIES.create("thesis-trajectory-1").generate(np.zeros(2))
    assert traj.n_steps == 400
    np.testing.assert_allclose(traj.x[0], [4.5775, 6.4999])
    np.testing.assert_allclose(traj.xd[[0, -1]], 0.0, atol=1e-12)
    np.testing.assert_allclose(traj.xdd[[0, -1]], 0.0, atol=1e-12)
    tip0 = thesis.task(thesis.initial_configuration())
    np.testing.assert_allclose(traj.x[0], tip0, atol=1e-4)
    # Reachable with margin: over every point, some (theta, phi) on the chart puts
    # all strokes 0.6 m inside their limits.
    theta, phi = np.meshgrid(np.linspace(0, 2 * np.pi, 72), np.linspace(0, 2 * np.pi, 72))
    q = thesis.from_chart(traj.x[::10, None, None, :], theta, phi)
    slack = np.minimum(q - thesis.lower, thesis.upper - q)[..., 1:4].min(axis=-1)
    assert slack.reshape(len(traj.x[::10]), -1).max(axis=-1).min() > 0.6
