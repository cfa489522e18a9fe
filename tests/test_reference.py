"""The reference planner: graph search in the current, an oracle for travel time."""

import numpy as np
import pytest

from engine.current import CurrentField, LambVortex
from engine.evaluate import densify, evaluate_path
from engine.obstacles import ObstacleTracks, StaticObstacle, build_tracks
from engine.reference import ReferencePlanner, UnreachableError, reference_path
from engine.world import Vehicle, World
from maps.errors import InputError
from maps.grid import OccupancyGrid


def _world(free, current=None, obstacles=None, res=10.0, **veh):
    grid = OccupancyGrid(free, res)
    return World(grid, current(grid) if callable(current) else CurrentField.zeros(grid),
                 obstacles or ObstacleTracks.empty(), Vehicle(**veh))


@pytest.mark.parametrize("n_directions", [8, 16, 32])
def test_still_open_water_is_the_straight_line(n_directions):
    w = _world(np.ones((80, 90), bool))
    start, goal = np.array([55.0, 40.0, 10.0]), np.array([731.0, 812.0, 30.0])
    r = reference_path(w, start, goal, n_directions=n_directions)
    straight = np.linalg.norm(goal - start) / 3.0
    assert r.time_s <= 1.03 * straight
    assert r.time_s == pytest.approx(straight, rel=1e-9)  # the shortcut pass straightens it
    assert np.allclose(r.xyz[0], start) and np.allclose(r.xyz[-1], goal)
    assert r.evaluation.feasible
    assert np.linalg.norm(np.diff(r.xyz, axis=0), axis=1).max() <= 5.0 + 1e-9


def test_goes_around_land():
    free = np.ones((60, 60), bool)
    free[10:60, 28:32] = False  # a wall from the south edge up to row 10 (x = 100 m)
    w = _world(free, safety_distance_m=10.0)
    start, goal = np.array([50.0, 100.0, 10.0]), np.array([50.0, 500.0, 10.0])
    r = reference_path(w, start, goal)
    ev = r.evaluation
    assert ev.max_violation["land"] == 0.0 and ev.n_hits == 0
    assert np.all(w.grid.clearance_at(r.xyz[:, :2]) >= 10.0)
    assert r.xyz[:, 0].max() > 500.0  # over the wall's northern end (x = 500 m)
    straight = np.linalg.norm(goal - start) / 3.0
    assert r.time_s > 2.0 * straight
    # and no faster than the detour's lower bound (start -> wall tip -> goal)
    tip = np.array([510.0, 300.0])
    bound = (np.linalg.norm(tip - start[:2]) + np.linalg.norm(goal[:2] - tip)) / 3.0
    assert r.time_s >= bound and r.time_s <= 1.05 * bound


def test_separate_water_body_is_unreachable_and_names_the_goal():
    free = np.ones((40, 40), bool)
    free[:, 18:22] = False  # the chart cut in two
    w = _world(free)
    with pytest.raises(UnreachableError, match=r"goal \[200.0, 350.0, 10.0\]") as info:
        reference_path(w, [200.0, 50.0, 10.0], [200.0, 350.0, 10.0])
    assert isinstance(info.value, InputError)


def test_avoids_static_obstacles():
    obs = build_tracks([StaticObstacle(400.0, 400.0, 80.0, 10.0)], [], None, 10.0)
    w = _world(np.ones((80, 80), bool), obstacles=obs)
    r = reference_path(w, [100.0, 100.0, 10.0], [700.0, 700.0, 10.0])
    assert r.evaluation.max_violation["obstacle"] == 0.0
    d = np.hypot(r.xyz[:, 0] - 400.0, r.xyz[:, 1] - 400.0)
    assert d.min() >= 100.0 - 1e-9


def test_in_a_current_it_is_no_slower_than_the_straight_line():
    def vortex(grid):
        return CurrentField.from_vortices([LambVortex(400.0, 500.0, 3000.0, 150.0)], grid)

    w = _world(np.ones((80, 100), bool), vortex)
    start, goal = np.array([150.0, 500.0, 10.0]), np.array([650.0, 500.0, 10.0])
    r = reference_path(w, start, goal, n_directions=16)
    straight = evaluate_path(w, densify(np.array([start, goal]), 5.0))
    assert r.evaluation.flyable.all()
    assert r.time_s < straight.time_s  # it uses the vortex's favourable side
    # against the current in the middle: the route leaves the straight line
    assert np.abs(r.xyz[:, 1] - 500.0).max() > 50.0
    # the evaluator's time, the returned time, agree
    assert r.time_s == pytest.approx(evaluate_path(w, r.xyz).time_s)


def test_plan_many_shares_one_search():
    w = _world(np.ones((50, 50), bool))
    rp = ReferencePlanner(w)
    goals = [[400.0, 400.0, 10.0], [50.0, 450.0, 20.0]]
    many = rp.plan_many([100.0, 100.0, 10.0], goals)
    assert len(many) == 2
    for res, g in zip(many, goals):
        one = rp.plan([100.0, 100.0, 10.0], g)
        assert res.time_s == pytest.approx(one.time_s)
        assert np.allclose(res.xyz[-1], g)


def test_start_closer_to_land_than_the_safety_distance_still_leaves():
    free = np.ones((40, 40), bool)
    free[:, 20:] = False  # land east of y = 200
    w = _world(free, safety_distance_m=20.0)
    start = np.array([100.0, 195.0, 10.0])  # 5 m from the shore
    r = reference_path(w, start, [300.0, 50.0, 10.0])
    assert np.allclose(r.xyz[0], start)
    clr = w.grid.clearance_at(r.xyz[:, :2])
    assert clr.min() >= 5.0 - 1e-9  # never closer to land than where it started
    assert np.all(clr[r.xyz[:, 1] < 170.0] >= 20.0)


# --- issue 10: coarse-to-fine search, distinct routes, the lattice optimum -------------
def _island_world(current=None):
    free = np.ones((100, 120), bool)
    free[30:70, 40:80] = False  # an island: x in [300, 700] m, y in [400, 800] m
    return _world(free, current)


def test_island_in_the_middle_gives_both_sides_as_alternatives():
    w = _island_world()
    rp = ReferencePlanner(w)
    start, goal = [480.0, 100.0, 10.0], [520.0, 1100.0, 10.0]
    alts = rp.plan_alternatives(start, goal, k=4)
    assert len(alts) >= 2
    times = [a.time_s for a in alts]
    assert times == sorted(times)
    assert len({a.stats["route_key"] for a in alts}) == len(alts)
    north = [a for a in alts if a.xyz[:, 0].max() > 700.0]
    south = [a for a in alts if a.xyz[:, 0].min() < 300.0]
    assert north and south  # the two sides of the island
    for a in alts:
        assert a.evaluation.max_violation["land"] == 0.0
        assert np.allclose(a.xyz[0], start) and np.allclose(a.xyz[-1], goal)
    # the main route is plan()'s, and the other side costs about the same here
    assert min(times) == pytest.approx(rp.plan(start, goal).time_s, rel=0.01)
    assert max(times) < 1.05 * min(times)


def test_alternatives_in_open_water_are_just_the_route():
    w = _world(np.ones((60, 60), bool))
    alts = ReferencePlanner(w).plan_alternatives([100.0, 100.0, 10.0], [500.0, 450.0, 10.0])
    assert len(alts) == 1


def test_route_key_tells_the_sides_of_an_island_apart():
    rp = ReferencePlanner(_island_world())
    north = np.array([[480.0, 100.0], [750.0, 400.0], [750.0, 800.0], [520.0, 1100.0]])
    south = north.copy()
    south[1:3, 0] = 250.0
    wiggly = north.copy()
    wiggly[1, 0] = 800.0
    assert rp.route_key(north) != rp.route_key(south)
    assert rp.route_key(north) == rp.route_key(wiggly)


def test_current_on_move_matches_the_field():
    def vortex(grid):
        return CurrentField.from_vortices([LambVortex(300.0, 280.0, 2500.0, 120.0)], grid)

    w = _world(np.ones((60, 70), bool), vortex)
    rp = ReferencePlanner(w)
    I0, J0 = np.nonzero(np.ones((60, 70), bool))
    for di, dj in [(1, 0), (0, 1), (2, -1), (3, 2), (5, 4)]:
        ok = (I0 + di < 60) & (J0 + dj >= 0) & (J0 + dj < 70)  # edges inside the chart
        I, J = I0[ok], J0[ok]
        for f in (0.1, 0.5, 0.9, 1.0):
            pts = np.stack([(I + 0.5 + f * di) * 10.0, (J + 0.5 + f * dj) * 10.0], axis=-1)
            got = rp._current_on_move(I, J, di, dj, f)
            assert got.shape == (I.size, 2)
            assert np.allclose(got, w.current.sample(pts), rtol=0, atol=1e-12)


def test_clear_matches_checking_every_cut_point():
    free = np.ones((60, 60), bool)
    free[20:40, 25:35] = False
    w = _world(free)
    rp = ReferencePlanner(w)
    rng = np.random.default_rng(3)
    a = rng.uniform(5, 595, (400, 2))
    b = rng.uniform(5, 595, (400, 2))
    got = rp._clear(a, b, 10.0)
    n = np.maximum(1, np.ceil(np.hypot(*(b - a).T) / rp.step - 1e-12).astype(int))
    want = np.array([all(w.grid.clearance_at(a[i] + k / n[i] * (b[i] - a[i])) >= 10.0
                         for k in range(n[i] + 1)) for i in range(len(a))])
    assert np.array_equal(got, want)


@pytest.mark.parametrize("n_directions", [16, 32])
def test_corridor_search_is_no_slower_than_the_whole_lattice(n_directions):
    def vortices(grid):
        return CurrentField.from_vortices([LambVortex(400.0, 500.0, 2500.0, 150.0),
                                           LambVortex(900.0, 300.0, -2000.0, 200.0)], grid)

    free = np.ones((120, 110), bool)
    free[40:55, 20:70] = False
    free[75:85, 45:100] = False
    w = _world(free, vortices)
    start, goal = [150.0, 150.0, 10.0], [1100.0, 950.0, 10.0]
    fast = ReferencePlanner(w, n_directions=n_directions).plan(start, goal)
    full = ReferencePlanner(w, n_directions=n_directions, method="lattice").plan(start, goal)
    assert fast.evaluation.max_violation["land"] == 0.0
    assert fast.time_s <= full.time_s * (1 + 1e-6)


def test_planner_against_an_exact_lattice_optimum():
    """tools/lattice_optimum.py (80 directions, whole chart) on a small chart with an
    island and a vortex: the planner is within 0.5 % of it (it may be faster: its
    corners leave the lattice)."""
    from tools.lattice_optimum import lattice_optimum

    def vortex(grid):
        return CurrentField.from_vortices([LambVortex(500.0, 300.0, 2500.0, 150.0)], grid)

    w = _island_world(vortex)
    start, goal = [480.0, 100.0, 10.0], [560.0, 1100.0, 10.0]
    opt = lattice_optimum(w, start, [goal], reach=5, log=lambda m: None)[0]
    r = ReferencePlanner(w).plan(start, goal)
    assert r.time_s <= 1.005 * opt["evaluated_time_s"]
    assert opt["lattice_time_s"] == pytest.approx(opt["evaluated_time_s"], rel=1e-6)


def test_lattice_optimum_is_close_to_zermelo_in_open_water():
    from tools.lattice_optimum import open_water_check

    rows = open_water_check(reach=5, size=40)
    assert all(1.0 - 1e-9 <= r["ratio"] <= 1.0065 for r in rows)


def test_a_corridor_that_misses_the_goal_widens_then_searches_the_chart():
    free = np.ones((60, 60), bool)
    free[10:60, 28:32] = False
    w = _world(free)
    start, goal = [50.0, 100.0, 10.0], [50.0, 500.0, 10.0]
    want = ReferencePlanner(w).plan(start, goal)
    rp = ReferencePlanner(w)
    cg = rp._coarse_graph()
    real = cg.plan_corridor

    def starved(*args):
        info = real(*args)
        info["corridor"] = lambda widen: np.zeros_like(rp.mask)  # nothing to search
        return info

    cg.plan_corridor = starved
    got = rp.plan(start, goal)
    assert got.stats["region"] == "chart"
    assert len(got.stats["fallbacks"]) == 2
    assert got.time_s == pytest.approx(want.time_s, rel=1e-3)


def test_unreachable_goal_is_named_with_several_goals():
    free = np.ones((40, 40), bool)
    free[:, 18:22] = False
    rp = ReferencePlanner(_world(free))
    with pytest.raises(UnreachableError, match=r"goal 2 \[200.0, 350.0, 10.0\]"):
        rp.plan_many([200.0, 50.0, 10.0], [[300.0, 100.0, 10.0], [200.0, 350.0, 10.0]])


def test_speeds_are_ground_speed_both_ways():
    """reference._speeds gives engine.kinematics.ground_speed's numbers exactly, forwards
    and backwards, flyable or not."""
    from engine.kinematics import ground_speed
    from engine.reference import _speeds

    rng = np.random.default_rng(4)
    ang = rng.uniform(0, 2 * np.pi, 5000)
    e0, e1 = np.cos(ang), np.sin(ang)
    cu, cv = rng.normal(0, 2.0, 5000), rng.normal(0, 2.0, 5000)
    e = np.stack([e0, e1, np.zeros(5000)], axis=-1)
    c = np.stack([cu, cv], axis=-1)
    s_f, ok_f, s_b, ok_b = _speeds(e0, e1, cu, cv, 3.0)
    ref_f, rok_f = ground_speed(e, c, 3.0)
    ref_b, rok_b = ground_speed(-e, c, 3.0)
    assert (~rok_f).any() and rok_f.any()
    np.testing.assert_array_equal(s_f, ref_f)
    np.testing.assert_array_equal(ok_f, rok_f)
    np.testing.assert_array_equal(s_b, ref_b)
    np.testing.assert_array_equal(ok_b, rok_b)
    # one direction for all (a lattice move)
    s_f, _, s_b, _ = _speeds(0.6, 0.8, cu, cv, 3.0)
    np.testing.assert_array_equal(s_f, ground_speed(np.array([0.6, 0.8, 0.0]), c, 3.0)[0])
    np.testing.assert_array_equal(s_b, ground_speed(-np.array([0.6, 0.8, 0.0]), c, 3.0)[0])


def test_fine_graph_is_scipys_canonical_csr():
    """_csr_by_rows (no sort) gives the CSR that scipy builds from the same entries."""
    from scipy import sparse

    def vortex(grid):
        return CurrentField.from_vortices([LambVortex(300.0, 280.0, 2500.0, 120.0)], grid)

    free = np.ones((60, 70), bool)
    free[20:30, 25:40] = False
    rp = ReferencePlanner(_world(free, vortex))
    for moves in (None, [(1, 0), (0, 1)], [(2, 1), (0, 1), (1, -3)]):
        g = rp._fine_graph(rp.mask, moves).csr
        coo = g.tocoo()
        ref = sparse.csr_matrix((coo.data, (coo.row, coo.col)), shape=g.shape)
        np.testing.assert_array_equal(g.indptr, ref.indptr)
        np.testing.assert_array_equal(g.indices, ref.indices)
        np.testing.assert_array_equal(g.data, ref.data)
        assert g.nnz > 0


def test_clearance_and_current_lookups_are_the_models():
    """The planner's own flat-gather lookups give grid.clearance_at's and
    CurrentField.sample's numbers exactly (inside, on the nodes, outside the chart)."""
    def vortex(grid):
        return CurrentField.from_vortices([LambVortex(300.0, 280.0, 2500.0, 120.0)], grid)

    free = np.ones((60, 70), bool)
    free[20:30, 25:40] = False
    w = _world(free, vortex)
    rp = ReferencePlanner(w)
    rng = np.random.default_rng(7)
    xy = np.vstack([rng.uniform(-20.0, 720.0, (4000, 2)),
                    (np.stack(np.nonzero(free), axis=-1)[:500] + 0.5) * 10.0,
                    [[0.0, 0.0], [600.0, 700.0], [5.0, 695.0]]])
    np.testing.assert_array_equal(rp._clearance_at(xy), w.grid.clearance_at(xy))
    assert rp._current_on_cells
    np.testing.assert_array_equal(rp._sample(xy), w.current.sample(xy))
