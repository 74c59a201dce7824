"""The genetic operators of the hybrid GA, each against its formula (thesis 8.2-8.10)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rrbench.ga.operators import (
    SearchBox,
    arithmetic_crossover,
    average_crossover,
    nonuniform_delta,
    nonuniform_mutation,
    rank_probabilities,
    roulette_select,
)


@pytest.fixture
def box():
    return SearchBox(
        lower=np.array([3.2, -1.0, 0.0]),
        upper=np.array([6.8, 2.0, 2 * math.pi]),
        periodic=np.array([False, False, True]),
    )


@pytest.mark.parametrize("size", [2, 5, 20, 101])
def test_rank_probabilities_sum_to_one_and_decrease_linearly(size):
    q, q0 = 1.6 / size, 0.4 / size  # q + q0 = 2 / P: (8.2)-(8.3) exactly
    p = rank_probabilities(size, q, q0)
    assert p.shape == (size,)
    assert p.sum() == pytest.approx(1.0, abs=1e-14)
    assert p[0] == pytest.approx(q, rel=1e-12)  # the best chromosome
    assert p[-1] == pytest.approx(q0, rel=1e-12)  # the worst
    r = (q - q0) / (size - 1)  # (8.3)
    np.testing.assert_allclose(np.diff(p), -r, rtol=1e-9, atol=1e-16)  # (8.2)


def test_rank_probabilities_rescale_other_pairs_and_keep_their_ratio():
    p = rank_probabilities(10, 0.5, 0.1)
    assert p.sum() == pytest.approx(1.0)
    assert p[0] / p[-1] == pytest.approx(5.0)
    assert np.allclose(np.diff(np.diff(p)), 0.0)
    np.testing.assert_allclose(rank_probabilities(4, 0.25, 0.25), 0.25)  # no pressure
    with pytest.raises(ValueError):
        rank_probabilities(10, 0.1, 0.2)  # the best would be less likely than the worst


def test_roulette_wheel_draws_each_slot_with_its_probability():
    rng = np.random.default_rng(7)
    p = rank_probabilities(6, 1.8 / 6, 0.2 / 6)
    draws = 200_000
    picks = roulette_select(p, draws, rng)
    assert picks.min() >= 0 and picks.max() <= 5
    freq = np.bincount(picks, minlength=6) / draws
    # binomial standard error is below 1.1e-3 here; 5 sigma
    np.testing.assert_allclose(freq, p, atol=5.5e-3)
    assert len(np.unique(roulette_select(p, 50, rng))) < 50  # with replacement


def test_arithmetic_crossover_formula_and_average_midpoint():
    x1, x2 = np.array([1.0, 4.0, -2.0]), np.array([3.0, 0.0, 2.0])
    a, b = arithmetic_crossover(x1, x2, 0.3, 0.7)
    np.testing.assert_allclose(a, 0.3 * x1 + 0.7 * x2)  # (8.6)
    np.testing.assert_allclose(b, 0.3 * x2 + 0.7 * x1)  # (8.7)
    a, b = arithmetic_crossover(x1, x2)  # average convex: l1 = l2 = 1/2
    np.testing.assert_allclose(a, [2.0, 2.0, 0.0])
    np.testing.assert_allclose(b, [2.0, 2.0, 0.0])


def test_average_crossover_pairs_parents_with_probability_pc():
    rng = np.random.default_rng(3)
    parents = rng.normal(size=(8, 3))
    always, crossed = average_crossover(parents, 1.0, rng)
    assert crossed.all()
    midpoints = 0.5 * (parents[0::2] + parents[1::2])
    np.testing.assert_allclose(always[0::2], midpoints)
    np.testing.assert_allclose(always[1::2], midpoints)
    never, crossed = average_crossover(parents, 0.0, rng)
    assert not crossed.any()
    np.testing.assert_array_equal(never, parents)
    odd, crossed = average_crossover(parents[:5], 1.0, rng)
    np.testing.assert_array_equal(odd[4], parents[4])  # the unpaired parent is copied
    assert not crossed[4]
    many = rng.normal(size=(20_000, 1))
    _, crossed = average_crossover(many, 0.8, rng)
    assert crossed.mean() == pytest.approx(0.8, abs=0.02)


def test_nonuniform_delta_is_the_formula_and_vanishes_at_the_last_generation():
    y, r = np.array([2.0, 0.5]), np.array([0.25, 1.0])
    np.testing.assert_allclose(nonuniform_delta(3, 10, y, r, 3.0), y * r * 0.7**3)  # (8.10)
    np.testing.assert_allclose(nonuniform_delta(10, 10, y, r, 3.0), 0.0)
    np.testing.assert_allclose(nonuniform_delta(0, 10, y, r, 3.0), y * r)
    with pytest.raises(ValueError):
        nonuniform_delta(11, 10, y, r, 3.0)


def test_nonuniform_mutation_stays_in_the_box_and_its_spread_shrinks(box):
    rng = np.random.default_rng(11)
    population = box.sample(rng, 4000)
    spreads = []
    for t in (0, 5, 8, 9.5):
        mutated, mask = nonuniform_mutation(population, box, t, 10, rng, pm=1.0, b=3.0)
        assert mask.all()
        assert box.contains(mutated).all()
        change = np.abs(mutated - population)
        spreads.append(change.mean(axis=0))
        # |change| = r (1 - t/T)^b times the distance to the chosen bound (8.8)-(8.9): its
        # mean over r ~ U[0, 1] and a fair choice of side is (1 - t/T)^b / 2 times the
        # mean distance to the two bounds, i.e. (1 - t/T)^b / 4 times the box width.
        expected = (1 - t / 10) ** 3 / 4 * box.width
        np.testing.assert_allclose(change.mean(axis=0), expected, rtol=0.06, atol=1e-12)
    spreads = np.array(spreads)
    assert np.all(np.diff(spreads, axis=0) < 0)


def test_nonuniform_mutation_touches_genes_with_probability_pm(box):
    rng = np.random.default_rng(5)
    population = box.sample(rng, 50_000)
    mutated, mask = nonuniform_mutation(population, box, 0, 10, rng, pm=0.01, b=3.0)
    assert mask.mean() == pytest.approx(0.01, abs=0.001)
    np.testing.assert_array_equal(mutated[~mask], population[~mask])
    assert np.all(mutated[mask] != population[mask])


def test_search_box_wraps_periodic_angles_into_one_turn(box):
    x = np.array([[4.0, 0.5, -0.5], [4.0, 0.5, 7.0]])
    wrapped = box.wrap(x)
    np.testing.assert_allclose(wrapped[:, :2], x[:, :2])
    np.testing.assert_allclose(wrapped[:, 2], [2 * math.pi - 0.5, 7.0 - 2 * math.pi])
    assert box.contains(box.sample(np.random.default_rng(0), 100)).all()
    with pytest.raises(ValueError):
        SearchBox(np.zeros(2), np.ones(2), np.array([True, False]))  # not one turn
    with pytest.raises(ValueError):
        SearchBox(np.zeros(2), np.array([1.0, np.inf]), np.zeros(2, bool))  # unbounded
