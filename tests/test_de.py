import numpy as np
import pytest

from engine.de import (DEParams, DifferentialEvolution, binomial_crossover, donor_vectors,
                       draw_distinct, minimize_de, mutants, reflect_into, select)
from maps.errors import InputError


def test_donor_is_normalised_convex_combination():
    X = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 8.0], [1.0, 1.0]])
    r = np.array([[0, 1, 2]])
    lam = np.array([[0.5, 0.25, 0.25]])  # weights sum to 1 already
    np.testing.assert_allclose(donor_vectors(X, r, lam), [[1.0, 2.0]])
    # unnormalised lambdas: weights lam / sum lam (sum to 1)
    lam2 = np.array([[1.0, 0.5, 0.5]])
    np.testing.assert_allclose(donor_vectors(X, r, lam2), [[1.0, 2.0]])
    # and mutant = donor + F (x_r1 - x_r2)
    np.testing.assert_allclose(mutants(X, r, lam2, np.array([0.5])), [[1.0 - 2.0, 2.0]])


def test_mutants_equal_donor_plus_scaled_difference_exactly():
    rng = np.random.default_rng(7)
    X = rng.normal(size=(12, 5))
    r = draw_distinct(rng, 12)
    lam = rng.random((12, 3))
    F = rng.uniform(0.2, 0.8, 12)
    X0 = X.copy()
    expect = donor_vectors(X, r, lam) + F[:, None] * (X[r[:, 0]] - X[r[:, 1]])
    np.testing.assert_array_equal(mutants(X, r, lam, F), expect)  # same operations
    np.testing.assert_array_equal(X, X0)  # the population is not touched


def test_donor_inside_hull_random():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(10, 4))
    r = draw_distinct(rng, 10)
    lam = rng.random((10, 3))
    d = donor_vectors(X, r, lam)
    # donor lies in the box spanned by its three members
    lo = X[r].min(axis=1)
    hi = X[r].max(axis=1)
    assert np.all(d >= lo - 1e-12) and np.all(d <= hi + 1e-12)


def test_draw_distinct():
    rng = np.random.default_rng(0)
    r = draw_distinct(rng, 5)
    for i, row in enumerate(draw_distinct(rng, 5)):
        assert len(set(row.tolist()) | {i}) == 4
    r = draw_distinct(rng, 100)
    assert r.min() >= 0 and r.max() < 100
    assert all(len({*row, i}) == 4 for i, row in enumerate(r.tolist()))
    # uniform over the 4 x 3 x 2 ordered triples a row of P = 5 can have
    from collections import Counter

    counts = Counter(tuple(draw_distinct(rng, 5)[2].tolist()) for _ in range(6000))
    assert len(counts) == 24 and all(2 not in t for t in counts)
    assert 250 - 80 < min(counts.values()) and max(counts.values()) < 250 + 80  # ~5 sigma
    with pytest.raises(InputError, match="at least 4"):
        draw_distinct(rng, 3)


def test_forced_crossover_index():
    parent = np.zeros((3, 4))
    mutant = np.ones((3, 4))
    rand = np.full((3, 4), 0.9)  # never <= CR
    k = np.array([2, 0, 3])
    U = binomial_crossover(parent, mutant, rand, 0.2, k)
    np.testing.assert_array_equal(U, np.eye(4)[k])
    rand[0, 1] = 0.2  # rand_j <= CR takes the mutant too
    U = binomial_crossover(parent, mutant, rand, 0.2, k)
    np.testing.assert_array_equal(U[0], [0, 1, 1, 0])


def test_selection_keeps_better():
    parent = np.array([[0.0], [1.0], [2.0]])
    trial = np.array([[10.0], [11.0], [12.0]])
    X, c, better = select(parent, np.array([1.0, 5.0, 3.0]), trial, np.array([2.0, 4.0, 3.0]))
    np.testing.assert_array_equal(X.ravel(), [0.0, 11.0, 12.0])  # tie goes to the trial
    np.testing.assert_array_equal(c, [1.0, 4.0, 3.0])
    np.testing.assert_array_equal(better, [False, True, True])


def test_reflect_into_bounds():
    rng = np.random.default_rng(0)
    low, high = np.zeros(3), np.ones(3)
    x = reflect_into(np.array([[-0.25, 1.5, 0.5], [5.0, -7.0, 1.0]]), low, high, rng)
    np.testing.assert_allclose(x[0], [0.25, 0.5, 0.5])
    assert np.all((x >= 0) & (x <= 1))
    inside = np.array([[0.0, 1.0, 0.5]])  # on the bounds counts as inside: unchanged
    np.testing.assert_array_equal(reflect_into(inside, low, high, rng), inside)


def test_ask_tell_greedy_never_worse_and_bounded():
    rng = np.random.default_rng(3)
    bounds = np.array([[-5.0, 5.0]] * 6)
    de = DifferentialEvolution(bounds, DEParams(population=20), rng)
    f = lambda X: np.sum(X ** 2, axis=1)
    X = de.ask()
    de.tell(f(X))
    prev = de.cost.copy()
    for _ in range(30):
        U = de.ask()
        assert np.all(U >= -5) and np.all(U <= 5)
        de.tell(f(U))
        assert np.all(de.cost <= prev)
        prev = de.cost.copy()
    r = de.result()
    assert r.nit == 30 and r.nfev == 20 * 31
    assert r.history_best_cost.shape == (31,)
    assert np.all(np.diff(r.history_best_cost) <= 0)


def test_shifted_quadratic_reaches_optimum():
    opt = np.array([1.5, -2.0, 0.25, 3.0, -0.75])
    f = lambda X: np.sum((X - opt) ** 2, axis=1)
    r = minimize_de(f, [[-5, 5]] * 5, population=40, iterations=300, rng=7)
    np.testing.assert_allclose(r.x, opt, atol=1e-3)
    assert r.fun < 1e-6 and r.success


def test_same_seed_same_result_and_penalty_history():
    f = lambda X: (np.sum(np.abs(X), axis=1) + 1.0, np.abs(X[:, 0]))
    a = minimize_de(f, [[-1, 2]] * 3, population=10, iterations=15, rng=np.random.default_rng(5))
    b = minimize_de(f, [[-1, 2]] * 3, population=10, iterations=15, rng=np.random.default_rng(5))
    c = minimize_de(f, [[-1, 2]] * 3, population=10, iterations=15, rng=np.random.default_rng(6))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.history_best_penalty, b.history_best_penalty)
    assert not np.array_equal(a.population, c.population)
    assert a.penalty == pytest.approx(abs(a.x[0]))


def test_init_member_and_callback_stop():
    calls = []
    init = np.array([[0.1, 0.2]])
    r = minimize_de(lambda X: np.sum(X ** 2, 1), [[-1, 1], [-1, 1]], population=8,
                    iterations=50, rng=0, init=init,
                    callback=lambda g, c, p: calls.append(g) or g >= 3)
    assert calls == [0, 1, 2, 3] and r.nit == 3
    assert r.fun <= 0.05 + 1e-12


def test_bad_params():
    with pytest.raises(InputError, match="population"):
        DEParams(population=3)
    with pytest.raises(InputError, match="CR"):
        DEParams(CR=1.5)
    with pytest.raises(InputError, match="bounds"):
        DifferentialEvolution([[1.0, 0.0]], DEParams(), np.random.default_rng())
    with pytest.raises(InputError, match="Generator"):
        DifferentialEvolution([[0.0, 1.0]], DEParams(), None)
