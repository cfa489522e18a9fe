from dataclasses import replace

import numpy as np
import pytest

from engine.bspline import fit_free_ctrl
from engine.planner import make_fitness, plan_path, repair_seed, search_bounds
from engine.world import PlannerSettings
from maps.errors import InputError
from test_fitness import GOAL, START, _world

SMALL = PlannerSettings(population=30, iterations=60, seed=3, seed_from_reference=False)


@pytest.fixture(scope="module")
def world():
    return _world()


@pytest.fixture(scope="module")
def fitness(world, taichi_arch):
    return make_fitness(world, START, GOAL, SMALL)


def test_same_seed_same_path(world, fitness):
    a = plan_path(world, START, GOAL, SMALL, fitness=fitness)
    b = plan_path(world, START, GOAL, SMALL, fitness=fitness)
    c = plan_path(world, START, GOAL, replace(SMALL, seed=4), fitness=fitness)
    np.testing.assert_array_equal(a.ctrl, b.ctrl)
    np.testing.assert_array_equal(a.de.history_best_cost, b.de.history_best_cost)
    assert not np.array_equal(a.ctrl, c.ctrl)
    # control polygon holds start and goal; samples start and end there
    np.testing.assert_array_equal(a.ctrl[0], START)
    np.testing.assert_array_equal(a.ctrl[-1], GOAL)
    np.testing.assert_allclose(a.xyz[[0, -1]], [START, GOAL])
    assert a.xyz.shape == (fitness.S, 3)
    # the check is the dense path, every gap <= 2 m
    assert np.linalg.norm(np.diff(a.dense_xyz, axis=0), axis=1).max() <= 2.0
    assert a.de.nit == SMALL.iterations and a.de.nfev == SMALL.population * (SMALL.iterations + 1)
    assert a.de.history_best_cost.shape == (SMALL.iterations + 1,)
    assert np.all(np.diff(a.de.history_best_cost) <= 0)


def test_plan_is_feasible_and_near_straight_line_time(world, fitness):
    r = plan_path(world, START, GOAL, replace(SMALL, iterations=120), fitness=fitness)
    ev = r.evaluation
    assert ev.feasible, ev.max_violation
    # the straight line is clear of land here: the plan is within a few % of its time
    line = np.linspace(START, GOAL, 600)
    from engine.evaluate import evaluate_path
    t_line = evaluate_path(world, line).time_s
    assert ev.time_s < 1.05 * t_line
    lo, hi = search_bounds(world, SMALL.control_points).T
    free = r.ctrl[1:-1].reshape(-1)
    assert np.all(free >= lo) and np.all(free <= hi)


def test_seed_member_and_callback(world, fitness):
    seen = []
    guess = fit_free_ctrl(np.stack([START, GOAL]), START, GOAL, SMALL.control_points)
    r = plan_path(world, START, GOAL, replace(SMALL, seed_from_reference=True), init=guess,
                  fitness=fitness, callback=lambda g, c, p: seen.append((g, c, p)) or g >= 5)
    assert [s[0] for s in seen] == list(range(6)) and r.de.nit == 5
    # the (repaired) straight-line seed is in the initial population: the best member
    # from the start is at least as good as the seed
    c0 = fitness(guess.reshape(1, -1))[0][0]
    assert seen[0][1] <= c0 + 1e-9
    assert "callback" in r.de.message


def test_redraw_mode_runs_and_is_seeded(world, fitness):
    s = replace(SMALL, static_radius_mode="redraw", iterations=20)
    a = plan_path(world, START, GOAL, s, fitness=fitness)
    b = plan_path(world, START, GOAL, s, fitness=fitness)
    np.testing.assert_array_equal(a.ctrl, b.ctrl)
    assert np.isfinite(a.de.fun)


def test_bad_inputs(world, fitness):
    with pytest.raises(InputError, match="on land"):
        plan_path(world, np.array([480.0, 780.0, 5.0]), GOAL, SMALL, fitness=fitness)
    with pytest.raises(InputError, match="off the chart"):
        plan_path(world, START, np.array([5000.0, 10.0, 5.0]), SMALL, fitness=fitness)
    with pytest.raises(InputError, match="static_radius_mode"):
        plan_path(world, START, GOAL, replace(SMALL, static_radius_mode="x"), fitness=fitness)
    with pytest.raises(InputError, match="control points"):
        plan_path(world, START, GOAL, replace(SMALL, control_points=6), fitness=fitness)


def test_repair_seed_never_worse(world, fitness):
    bounds = search_bounds(world, SMALL.control_points)
    x0 = fit_free_ctrl(np.stack([START, GOAL]), START, GOAL, SMALL.control_points).reshape(-1)
    x0 = x0 + np.tile([0.0, 250.0, 0.0], SMALL.control_points)  # pushed onto the island side
    c0 = fitness(x0[None])[0][0]
    x, c, n = repair_seed(fitness, x0, bounds, 40.0)
    assert c < c0 and c == pytest.approx(fitness(x[None])[0][0])
    assert np.all(x >= bounds[:, 0]) and np.all(x <= bounds[:, 1])


def test_search_world_margin(world):
    from engine.planner import search_margin_m, search_world

    m = search_margin_m(START, GOAL, 201, detour=1.0)
    # the spacing of 201 samples on the straight line, over sqrt(2) (clearance Lipschitz)
    assert m == pytest.approx(np.linalg.norm(GOAL - START) / 200 / np.sqrt(2))
    assert search_margin_m(START, GOAL, 201, detour=2.0) == pytest.approx(2 * m)
    sw = search_world(world, m)
    assert sw.vehicle.safety_distance_m == pytest.approx(world.vehicle.safety_distance_m + m)
    np.testing.assert_allclose(sw.obstacles.radius, world.obstacles.radius + m)
    np.testing.assert_allclose(sw.obstacles.nominal_radius, world.obstacles.nominal_radius + m)
    assert sw.grid is world.grid and sw.current is world.current
    assert search_world(world, 0.0) is world


def test_init_polyline_is_fitted(world, fitness):
    line = np.linspace(START, GOAL, 50)
    seen = []
    s = replace(SMALL, seed_from_reference=True, iterations=1)
    plan_path(world, START, GOAL, s, init=line, fitness=fitness,
              callback=lambda g, c, p: seen.append(c))
    guess = fit_free_ctrl(line, START, GOAL, SMALL.control_points)
    assert seen[0] <= fitness(guess.reshape(1, -1))[0][0] + 1e-9
    with pytest.raises(InputError, match="init"):
        plan_path(world, START, GOAL, s, init=np.zeros((4, 2)), fitness=fitness)


def test_control_points_for_route_follows_a_winding_route():
    from engine.planner import control_points_for_route, route_deviation_m

    # a zig-zag of 9 legs 300 m wide: 5 free points cannot follow it, more can
    t = np.linspace(0.0, 1.0, 10)
    zig = np.stack([100 + 800 * t, 300 + 300 * (np.arange(10) % 2), 10 + 0 * t], axis=1)
    a, b = zig[0], zig[-1]
    d5 = route_deviation_m(zig, a, b, 5)
    n = control_points_for_route(zig, a, b, 5, tol_m=40.0)
    assert d5 > 40.0 and n > 5 and route_deviation_m(zig, a, b, n) <= 40.0
    assert route_deviation_m(zig, a, b, n - 1) > 40.0  # the fewest that do
    # a straight route keeps the count asked for (never lowered)
    line = np.linspace(a, b, 20)
    assert control_points_for_route(line, a, b, 5, tol_m=1.0) == 5
    assert control_points_for_route(line, a, b, 3, tol_m=1.0) == 3


def test_auto_control_points_in_plan_path(world, taichi_arch):
    # a route that bends hard around the island: seeding raises the control points
    route = np.array([START, [200.0, 500.0, 10.0], [300.0, 1000.0, 10.0], [500.0, 1000.0, 10.0],
                      [520.0, 700.0, 10.0], [700.0, 650.0, 10.0], [850.0, 1100.0, 15.0], GOAL])
    s = replace(SMALL, control_points=3, seed_from_reference=True, iterations=2, population=12)
    auto = plan_path(world, START, GOAL, s, init=route)
    fixed = plan_path(world, START, GOAL, replace(s, auto_control_points=False), init=route)
    assert fixed.ctrl.shape == (5, 3)
    assert auto.ctrl.shape[0] > 5


def test_sway_margin_is_opt_in_and_bounded(world, taichi_arch):
    from engine.planner import current_gradient_bound, sway_margin_mps, search_world

    g = current_gradient_bound(world.current)
    assert g > 0
    # a point q metres from a node moves the interpolated current by at most g q
    cur = world.current
    p = np.array([[400.0, 300.0]])
    for d in (np.array([[7.0, 0.0]]), np.array([[0.0, -5.0]]), np.array([[3.0, 4.0]])):
        assert np.linalg.norm(cur.sample(p + d) - cur.sample(p)) <= g * np.linalg.norm(d) + 1e-12
    m = sway_margin_mps(world, 10.0)
    assert m == pytest.approx(min(5.0 * g, 0.25 * world.vehicle.sway_max_mps))
    sw = search_world(world, 0.0, m)
    assert sw.vehicle.sway_max_mps == pytest.approx(world.vehicle.sway_max_mps - m)
    f0 = make_fitness(world, START, GOAL, SMALL, n_samples=41)
    f1 = make_fitness(world, START, GOAL, SMALL, n_samples=41, sway_margin=True)
    assert f0.world.vehicle.sway_max_mps == world.vehicle.sway_max_mps
    assert f1.world.vehicle.sway_max_mps < world.vehicle.sway_max_mps


def test_sample_count_follows_seeding(world, taichi_arch):
    from engine.planner import (SAMPLE_DETOUR, SAMPLE_DETOUR_SEEDED, sample_detour,
                                search_margin_m, search_n_samples)

    seeded, paper = replace(SMALL, seed_from_reference=True), SMALL
    assert sample_detour(seeded) == SAMPLE_DETOUR_SEEDED < SAMPLE_DETOUR == sample_detour(paper)
    m = seeded.time_stride
    n_s = search_n_samples(world, START, GOAL, sample_detour(seeded), m)
    n_p = search_n_samples(world, START, GOAL, sample_detour(paper), m)
    assert n_s < n_p
    assert (n_s - 1) % m == 0 and (n_p - 1) % m == 0  # whole timed chords
    assert n_s - m < search_n_samples(world, START, GOAL, sample_detour(seeded)) <= n_s
    # spacing along a path detour x the distance stays at the safety distance
    d = np.linalg.norm(GOAL - START)
    assert SAMPLE_DETOUR * d / (n_p - 1) <= world.vehicle.safety_distance_m
    f = make_fitness(world, START, GOAL, seeded)
    assert f.S == n_s and f.stride == m
    with pytest.raises(InputError, match="time_stride"):
        make_fitness(world, START, GOAL, seeded, n_samples=n_s + 1)
    assert f.margin_m == pytest.approx(search_margin_m(START, GOAL, n_s, SAMPLE_DETOUR_SEEDED))


def test_early_stop_gives_the_same_search(world, fitness):
    """plan_path passes the parents' costs as the bound to a TaichiFitness: the search
    (every generation's best and median) is that of the full evaluation."""
    def full(X, static_radii=None):  # a plain callable: evaluated in full
        return fitness(X, static_radii)

    full.world, full.margin_m, full.stride = fitness.world, fitness.margin_m, fitness.stride
    full.S = fitness.S
    a = plan_path(world, START, GOAL, SMALL, fitness=fitness)
    b = plan_path(world, START, GOAL, SMALL, fitness=full)
    np.testing.assert_array_equal(a.ctrl, b.ctrl)
    np.testing.assert_array_equal(a.de.history_best_cost, b.de.history_best_cost)
    np.testing.assert_array_equal(a.de.history_median_cost, b.de.history_median_cost)
    np.testing.assert_array_equal(a.de.population_cost, b.de.population_cost)
