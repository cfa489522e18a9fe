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
