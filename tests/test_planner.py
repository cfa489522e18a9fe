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
    from engine.planner import (SAMPLE_DETOUR, SAMPLE_DETOUR_SEEDED, end_samples,
                                sample_detour, search_margin_m, search_n_samples,
                                search_parameters)

    seeded, paper = replace(SMALL, seed_from_reference=True), SMALL
    assert sample_detour(seeded) == SAMPLE_DETOUR_SEEDED < SAMPLE_DETOUR == sample_detour(paper)
    m = seeded.time_stride
    n_s = search_n_samples(world, START, GOAL, sample_detour(seeded), m)
    n_p = search_n_samples(world, START, GOAL, sample_detour(paper), m)
    assert n_s < n_p
    assert (n_s - 1) % m == 0 and (n_p - 1) % m == 0  # whole timed chords
    # the uniform parts (without the finer ends, engine.planner.search_parameters)
    u_s = n_s - 2 * end_samples(n_s, m)
    u_1 = search_n_samples(world, START, GOAL, sample_detour(seeded))
    u_1 -= 2 * end_samples(u_1, 1)
    assert u_s - m < u_1 <= u_s
    # spacing along a path detour x the distance stays at the safety distance
    d = np.linalg.norm(GOAL - START)
    assert SAMPLE_DETOUR * d / (n_p - 1 - 2 * end_samples(n_p, m)) <= world.vehicle.safety_distance_m
    f = make_fitness(world, START, GOAL, seeded)
    assert f.S == n_s and f.stride == m
    with pytest.raises(InputError, match="time_stride"):
        make_fitness(world, START, GOAL, seeded, n_samples=n_s + 1)
    assert f.margin_m == pytest.approx(search_margin_m(START, GOAL, u_s, SAMPLE_DETOUR_SEEDED))
    u = search_parameters(n_s, m)
    assert u.shape == (n_s,) and u[0] == 0.0 and u[-1] == 1.0 and np.all(np.diff(u) > 0)
    assert np.diff(u)[0] < np.diff(u)[n_s // 2] / 4  # the ends sampled more finely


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


# --- issue 10 item 3: seeds from several routes, a search sized to the route -------------
def _island_world(obstacles=None):
    from engine.current import CurrentField
    from engine.obstacles import ObstacleTracks
    from engine.world import Vehicle, World
    from maps.grid import OccupancyGrid

    free = np.ones((100, 120), bool)
    free[30:70, 40:80] = False  # an island: x in [300, 700] m, y in [400, 800] m
    grid = OccupancyGrid(free, 10.0)
    return World(grid, CurrentField.zeros(grid), obstacles or ObstacleTracks.empty(),
                 Vehicle())


ISLAND_START, ISLAND_GOAL = np.array([520.0, 100.0, 10.0]), np.array([540.0, 1100.0, 10.0])
SEEDED = PlannerSettings(population=30, iterations=40, seed=3)


def _sides(world):
    from engine.reference import ReferencePlanner

    alts = ReferencePlanner(world).plan_alternatives(ISLAND_START, ISLAND_GOAL, k=4)
    north = [a for a in alts if a.xyz[:, 0].max() > 700.0]
    south = [a for a in alts if a.xyz[:, 0].min() < 300.0]
    assert north and south
    return alts, north[0], south[0]


def test_alternative_seed_finds_the_other_side_of_the_island(taichi_arch, monkeypatch):
    """A moving obstacle (which the reference planner does not see) parks in the north
    passage. Seeded with the north route alone and a population all around it (no
    uniform members) the search cannot get past it; seeded with the alternatives too it
    takes the south side, feasible, and says so; and the default population (half of it
    the paper's uniform members) finds the south side even from the north route alone."""
    import engine.planner as planner
    from engine.obstacles import MovingObstacle, build_tracks

    open_world = _island_world()
    alts, north, south = _sides(open_world)
    assert alts[0] is north  # the reference's first choice is the north side
    blocker = MovingObstacle(850.0, 600.0, 170.0, (0.0, 0.0), growth=0.0)
    world = _island_world(build_tracks([], [blocker], None, 2000.0))
    default = plan_path(world, ISLAND_START, ISLAND_GOAL, SEEDED, init=north.xyz)
    assert default.evaluation.feasible and default.dense_xyz[:, 0].min() < 300.0
    monkeypatch.setattr(planner, "UNIFORM_FRACTION", 0.0)
    only_north = plan_path(world, ISLAND_START, ISLAND_GOAL, SEEDED, init=north.xyz)
    assert not only_north.evaluation.feasible  # stuck behind the obstacle
    both = plan_path(world, ISLAND_START, ISLAND_GOAL, SEEDED, init=[a.xyz for a in alts])
    assert both.evaluation.feasible, both.evaluation.max_violation
    assert both.dense_xyz[:, 0].min() < 300.0  # south of the island
    s = both.seeds
    assert s["n_seeds"] == len(alts)
    assert s["best_seed"] == alts.index(south) == s["nearest_seed"]
    assert s["improvement_s"] >= 0.0
    assert both.de.fun <= s["best_seed_cost"]
    assert both.de.fun < only_north.de.fun


def test_seeded_search_improves_on_its_seed_and_seeds_differ(taichi_arch):
    """The population is a cloud around the seeds: the search improves on the repaired
    seed, and another RNG seed gives another path (it no longer returns the seed)."""
    world = _island_world()
    alts, _, _ = _sides(world)
    paper = replace(SEEDED, population=100, iterations=200)  # the paper's sizes
    a = plan_path(world, ISLAND_START, ISLAND_GOAL, paper, init=[r.xyz for r in alts])
    b = plan_path(world, ISLAND_START, ISLAND_GOAL, replace(paper, seed=4),
                  init=[r.xyz for r in alts])
    for r in (a, b):
        assert r.seeds["improvement_s"] > 0.0
        assert r.de.fun == pytest.approx(r.seeds["best_seed_cost"] - r.seeds["improvement_s"])
        assert r.evaluation.feasible
    assert not np.array_equal(a.ctrl, b.ctrl)
    # the same seed, the same path
    c = plan_path(world, ISLAND_START, ISLAND_GOAL, paper, init=[r.xyz for r in alts])
    np.testing.assert_array_equal(a.ctrl, c.ctrl)


def test_clear_route_pushes_a_hugging_route_off_the_shore():
    from engine.planner import clear_route

    world = _island_world()
    # along the island's north shore at 12 m, then on to the goal
    route = np.array([[520.0, 100.0, 10.0], [712.0, 400.0, 10.0], [712.0, 800.0, 10.0],
                      [540.0, 1100.0, 10.0]])
    out = clear_route(world, route, 30.0)
    np.testing.assert_allclose(out[[0, -1]], route[[0, -1]])
    clr = world.grid.clearance_at(out[:, :2])
    assert clr.min() >= 30.0 - 0.5
    assert world.grid.clearance_at(route[1:3, :2]).max() < 13.0  # it was hugging


def test_sample_budget_bounds_the_search_and_widens_the_margin():
    from engine.planner import SAMPLE_BUDGET, end_samples, search_margin_m, seed_sampling

    world = _island_world()
    settings = PlannerSettings()
    short = np.array([ISLAND_START, [850.0, 600.0, 10.0], ISLAND_GOAL])
    n, margin = seed_sampling(world, ISLAND_START, ISLAND_GOAL, settings, [short])
    length = np.linalg.norm(np.diff(short, axis=0), axis=1).sum()
    assert (n - 1) % settings.time_stride == 0
    assert n >= length / world.vehicle.safety_distance_m  # one per safety distance
    assert margin == pytest.approx(length / (n - 1 - 2 * end_samples(n, 4)) / np.sqrt(2.0))
    # a zig-zag 40x longer than the budget allows: capped, the margin grows to match
    zig = np.array([[100.0 + 800.0 * (k % 2), 100.0 + k, 10.0] for k in range(300)])
    n2, m2 = seed_sampling(world, zig[0], zig[-1], settings, [zig])
    assert n2 <= SAMPLE_BUDGET
    assert m2 > margin
    assert m2 == pytest.approx(np.linalg.norm(np.diff(zig, axis=0), axis=1).sum()
                               / (n2 - 1 - 2 * end_samples(n2, 4)) / np.sqrt(2.0))
    # without route seeds: the straight-line count and margin
    n3, m3 = seed_sampling(world, ISLAND_START, ISLAND_GOAL, settings, [])
    assert m3 == pytest.approx(search_margin_m(ISLAND_START, ISLAND_GOAL,
                                               n3 - 2 * end_samples(n3, 4), 1.0))


def test_violated_components_are_the_control_points_near_the_violation(taichi_arch):
    from engine.planner import violated_components

    world = _island_world()
    settings = replace(SEEDED, control_points=20)
    fit = make_fitness(world, ISLAND_START, ISLAND_GOAL, settings)
    # a route through open water except where it clips the island's two north corners
    route = np.array([ISLAND_START, [690.0, 420.0, 10.0], [900.0, 600.0, 10.0],
                      [690.0, 780.0, 10.0], ISLAND_GOAL])
    x = fit_free_ctrl(route, ISLAND_START, ISLAND_GOAL, 20).reshape(-1)
    comps = violated_components(fit, ISLAND_START, ISLAND_GOAL, x)
    assert comps.size > 0 and comps.size % 3 == 0
    moved = np.unique(comps // 3)
    pts = x.reshape(-1, 3)
    far = np.hypot(pts[:, 0] - 700.0, np.minimum(np.abs(pts[:, 1] - 400.0),
                                                 np.abs(pts[:, 1] - 800.0)))
    assert far[moved].max() < 250.0  # only control points near the two corners
    middle = int(np.argmin(np.hypot(pts[:, 0] - 900.0, pts[:, 1] - 600.0)))
    assert middle not in moved and 0 not in moved and 19 not in moved
    clear = fit_free_ctrl(np.array([ISLAND_START, [900.0, 300.0, 10.0], [900.0, 900.0, 10.0],
                                    ISLAND_GOAL]), ISLAND_START, ISLAND_GOAL, 20).reshape(-1)
    assert violated_components(fit, ISLAND_START, ISLAND_GOAL, clear).size == 0


def test_dense_samples_are_equal_in_arc_length_where_the_spline_slows():
    """Control points bunched (as the search leaves them) slow the spline; its dense
    samples must still be about DENSE_STEP_M apart, never centimetres (a waypoint list of
    such legs turns an export's millimetre rounding into degrees of heading)."""
    from engine.planner import DENSE_STEP_M, dense_samples

    ctrl = np.array([[0, 0, 10], [100, 0, 10], [100.2, 0.1, 10], [100.3, 0.1, 10],
                     [100.4, 0.2, 10], [200, 50, 10], [300, 50, 10]], float)
    xyz = dense_samples(ctrl, 4)
    gaps = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    assert gaps.max() <= DENSE_STEP_M
    assert gaps.min() >= 0.8 * DENSE_STEP_M
    np.testing.assert_allclose(xyz[[0, -1]], ctrl[[0, -1]])


def _fit_route_unbounded(route, a, b, n_min, tol_m, n_max):
    """fit_route's count search as it was before the bounded deviation: every fit's
    whole Hausdorff deviation, by engine.bspline.spline_at."""
    from scipy.spatial import cKDTree

    from engine.bspline import control_polygon
    from engine.planner import dense_samples, route_samples

    tried, (pts, tree) = {}, route_samples(route)

    def dev(n):
        if n not in tried:
            curve = dense_samples(control_polygon(a, b, fit_free_ctrl(route, a, b, n)), 4)
            tried[n] = max(cKDTree(curve[:, :2]).query(pts)[0].max(),
                           tree.query(curve[:, :2])[0].max())
        return tried[n]

    lo = hi = n_min
    while dev(hi) > tol_m and hi < n_max:
        lo, hi = hi, min(2 * hi, n_max)
    if dev(hi) <= tol_m:
        while hi - lo > 1 and dev(lo) > tol_m:
            mid = (lo + hi) // 2
            if dev(mid) <= tol_m:
                hi = mid
            else:
                lo = mid
        return lo if dev(lo) <= tol_m else hi
    return min(tried, key=tried.get)


def test_route_deviation_bound_only_stops_a_fit_outside_it():
    from engine.planner import fit_free_ctrl, route_deviation_m, route_samples

    t = np.linspace(0.0, 1.0, 10)
    zig = np.stack([100 + 800 * t, 300 + 300 * (np.arange(10) % 2), 10 + 0 * t], axis=1)
    a, b = zig[0], zig[-1]
    sampled = route_samples(zig)
    for n in (3, 5, 8, 12, 20, 40):
        free = fit_free_ctrl(zig, a, b, n)
        whole = route_deviation_m(zig, a, b, n, free=free, sampled=sampled)
        for bound in (1.0, 10.0, 40.0, 1e6):
            got = route_deviation_m(zig, a, b, n, free=free, sampled=sampled, bound=bound)
            # the same verdict; within the bound the whole value, outside a lower bound
            assert (got <= bound) == (whole <= bound)
            assert got == whole if whole <= bound else bound < got <= whole + 1e-12


@pytest.mark.parametrize("legs,width,tol", [(9, 300.0, 40.0), (30, 120.0, 15.0),
                                            (60, 40.0, 8.0)])
def test_fit_route_picks_the_count_the_unbounded_search_picks(legs, width, tol):
    from engine.planner import fit_route, max_control_points

    rng = np.random.default_rng(legs)
    t = np.linspace(0.0, 1.0, legs + 1)
    zig = np.stack([100 + 40.0 * legs * t,
                    300 + width * (np.arange(legs + 1) % 2) + rng.uniform(0, 20, legs + 1),
                    10 + 0 * t], axis=1)
    a, b = zig[0], zig[-1]
    n_max = max_control_points(zig, tol, 5)
    n, free = fit_route(zig, a, b, 5, tol_m=tol)
    assert n == _fit_route_unbounded(zig, a, b, 5, tol, n_max)
    np.testing.assert_array_equal(free, fit_free_ctrl(zig, a, b, n))
    # none within reach (a tiny n_max): the closest of those tried, by its whole deviation
    n2, _ = fit_route(zig, a, b, 2, tol_m=0.01, n_max=6)
    assert n2 == _fit_route_unbounded(zig, a, b, 2, 0.01, 6)


def test_surely_parallel_tells_a_long_search_before_the_chart_is_loaded():
    from engine.fitness import AUTO_PARALLEL_WORK
    from engine.planner import _ensure_taichi, prepare_search, surely_parallel
    from engine.scenario import parse_scenario

    _ensure_taichi()

    def scenario(goal, population=100, start=(100, 100, 10)):
        return parse_scenario({"start": start, "goal": goal, "vehicle": {"safety_distance": 10.0},
                               "planner": {"population": population}})

    # 100 members x 2001 samples (20 km / 10 m + 1) >= AUTO_PARALLEL_WORK; 2 km: 201 x 100 < it
    assert 100 * 2001 >= AUTO_PARALLEL_WORK > 100 * 201
    assert surely_parallel(scenario([20100, 100, 10]))
    assert not surely_parallel(scenario([2100, 100, 10]))
    assert not surely_parallel(scenario([20100, 100, 10], population=10))
    # latitude/longitude positions are not on the chart yet: nothing is told (nor loaded)
    geo = scenario([20100, 100, 10], start={"lat": 49.0, "lon": -58.1, "depth": 10})
    assert not surely_parallel(geo) and not prepare_search(geo)
    assert not prepare_search(scenario([2100, 100, 10]))
    assert prepare_search(scenario([20100, 100, 10]))  # loads the parallel form


def test_prepare_search_loads_the_form_the_search_launches():
    from engine.bspline import clamped_basis
    from engine.fitness import TaichiFitness
    from engine.kernel import population_cost_kernel
    from engine.planner import _ensure_taichi, prepare_search
    from engine.scenario import parse_scenario

    _ensure_taichi()
    world = _world()
    X = np.random.default_rng(0).uniform(200, 800, (6, 15))
    ser = TaichiFitness(world, START, GOAL, clamped_basis(7, 65), parallel=False)
    want = ser(X)[0]  # the serial form is there
    assert prepare_search(parse_scenario({"start": [100, 100, 10], "goal": [20100, 100, 10],
                                          "planner": {"population": 100}}))
    compiled = population_cost_kernel()._primal.compiled_kernels
    n_forms = len(compiled)
    par = TaichiFitness(world, START, GOAL, clamped_basis(7, 65), parallel=True)
    np.testing.assert_allclose(par(X)[0], want, rtol=1e-12)
    assert len(compiled) == n_forms  # the parallel launch compiled nothing more
