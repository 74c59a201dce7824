"""rrbench.chart: the chart's axes, the grid of masked objective values and its minima, the
embedding in which nearest configurations are found."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import position_problem

from rrbench.chart import ChartGrid, chart_axes, embed, periodic_axes
from rrbench.manipulator import MANIPULATORS


@pytest.fixture(scope="module")
def model(thesis):
    return thesis


_problem = position_problem


def test_periodic_axes_exclude_their_end_point(model):
    axes, periodic = chart_axes(model, 8)
    assert periodic == periodic_axes(model) == [True, True]
    for axis in axes:
        assert len(axis) == 8 and axis[0] == 0.0
        np.testing.assert_allclose(np.diff(axis), 2 * math.pi / 8)


def test_embedding_distance_wraps_revolute_joints(model):
    q = model.initial_configuration()
    turned = q.copy()
    turned[0] += 2 * math.pi
    np.testing.assert_allclose(embed(model, q), embed(model, turned), atol=1e-12)
    moved = q.copy()
    moved[1] += 0.5  # s1, prismatic: distance 0.5 in the embedding
    assert np.linalg.norm(embed(model, moved) - embed(model, q)) == pytest.approx(0.5)


def test_a_model_without_a_chart_is_refused():
    arm = MANIPULATORS.create("3-rprr")  # its link-angle chart is not declared
    assert not arm.chart_names
    with pytest.raises(NotImplementedError):
        arm.chart(np.zeros(3), np.zeros(3))


def test_chart_grid_minima_are_feasible_local_minima_best_first(model, potential):
    q0 = model.initial_configuration()
    problem = _problem(model, potential, model.task(q0), q0)
    grid = ChartGrid(problem, 48)
    cells, floors = grid.minima()
    assert len(cells) >= 2  # the published tip point has several local minima
    values = grid.values[tuple(cells.T)]
    assert np.all(np.isfinite(values)) and np.all(np.diff(values) >= 0)
    assert np.all(floors <= values)
    for cell in cells:
        i, j = cell
        around = grid.values[
            np.ix_([(i - 1) % 48, i, (i + 1) % 48], [(j - 1) % 48, j, (j + 1) % 48])
        ]
        assert grid.values[i, j] <= around.min()
        q = grid.configuration(cell)
        assert np.all((q >= model.lower) & (q <= model.upper))
        np.testing.assert_allclose(model.task(q), model.task(q0), atol=1e-12)
        np.testing.assert_allclose(model.loop_closure(q), 0.0, atol=1e-12)
    # the cell found for a grid configuration is that cell
    assert np.array_equal(grid.cells_of(model, [grid.configuration(cells[1])])[0], cells[1])
