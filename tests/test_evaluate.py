"""The path evaluator (docs/model.md) and the obstacle tracks it judges against."""

import numpy as np
import pytest

from engine.current import CurrentField, LambVortex
from engine.evaluate import CONSTRAINTS, densify, evaluate_path
from engine.obstacles import (MovingObstacle, ObstacleTracks, StaticObstacle, build_tracks)
from engine.world import PenaltyWeights, Vehicle, World
from maps.grid import OccupancyGrid


def _world(current=None, obstacles=None, free=None, vehicle=None, res=10.0):
    grid = OccupancyGrid(np.ones((200, 200), bool) if free is None else free, res)
    return World(grid, current if current is not None else CurrentField.zeros(grid),
                 obstacles if obstacles is not None else ObstacleTracks.empty(),
                 vehicle or Vehicle())


def _line(a, b, n=101):
    return np.linspace(np.asarray(a, float), np.asarray(b, float), n)


def test_no_current_time_is_length_over_speed():
    w = _world()
    xyz = np.array([[100.0, 100.0, 10.0], [400.0, 500.0, 10.0], [900.0, 300.0, 12.0]])
    ev = evaluate_path(w, densify(xyz, 5.0))
    L = np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum()
    assert ev.length_m == pytest.approx(L)
    assert ev.time_s == pytest.approx(L / 3.0)
    assert ev.t[0] == 0.0 and np.all(np.diff(ev.t) > 0)
    assert ev.cost == pytest.approx(ev.time_s + ev.penalty)


@pytest.mark.parametrize("c, expect", [((1.0, 0.0), 3.0 + 1.0), ((-1.0, 0.0), 3.0 - 1.0),
                                       ((0.0, 1.0), np.sqrt(8.0)), ((0.0, -1.0), np.sqrt(8.0))])
def test_uniform_current_gives_zermelo_times(c, expect):
    grid = OccupancyGrid(np.ones((200, 200), bool), 10.0)
    w = _world(CurrentField.uniform(*c, grid))
    xyz = _line([100.0, 1000.0, 10.0], [1500.0, 1000.0, 10.0], 57)
    ev = evaluate_path(w, xyz)
    assert ev.time_s == pytest.approx(1400.0 / expect, rel=1e-12)
    assert ev.flyable.all() and ev.feasible
    # the water-referenced speed is V in the body frame
    assert np.allclose(ev.u**2 + ev.v**2 + ev.w**2, 9.0)


def test_current_stronger_than_V_across_is_unflyable_and_reported():
    grid = OccupancyGrid(np.ones((200, 200), bool), 10.0)
    w = _world(CurrentField.uniform(0.0, 3.5, grid))
    xyz = _line([100.0, 1000.0, 10.0], [1500.0, 1000.0, 10.0], 29)
    ev = evaluate_path(w, xyz)
    assert not ev.flyable.any() and not ev.feasible
    assert ev.max_violation["current"] == pytest.approx(50.0)  # every segment: its length
    assert ev.time_s == pytest.approx(1400.0 / 0.3)
    for name in ("psi", "theta", "u", "v", "w", "yaw_rate", "t"):
        assert np.all(np.isfinite(getattr(ev, name))), name
    assert np.isfinite(ev.cost) and ev.penalty >= 10.0 * 1400.0


def test_every_constraint_is_reported_separately():
    veh = Vehicle(depth_min_m=5.0, depth_max_m=50.0, pitch_max_rad=0.1)
    w = _world(vehicle=veh)
    ev = evaluate_path(w, np.array([[100.0, 100.0, 2.0], [200.0, 100.0, 60.0]]))
    assert set(ev.excess) == set(CONSTRAINTS) == set(ev.max_violation)
    assert ev.max_violation["depth"] == pytest.approx(10.0)  # 60 - 50
    assert ev.excess["depth"][0] == pytest.approx(3.0)
    assert ev.max_violation["pitch"] == pytest.approx(np.arctan2(58.0, 100.0) - 0.1)
    assert ev.theta[0] < 0  # diving
    assert ev.max_violation["land"] == 0.0 and ev.n_hits == 0
    wts = PenaltyWeights()
    assert ev.penalty == pytest.approx(wts.depth * 13.0 + wts.pitch * ev.max_violation["pitch"])


def test_yaw_rate_at_a_corner():
    w = _world()
    xyz = np.array([[100.0, 100.0, 10.0], [115.0, 100.0, 10.0], [115.0, 85.0, 10.0]])
    ev = evaluate_path(w, xyz)
    assert ev.yaw_rate.shape == (1,)
    assert ev.yaw_rate[0] == pytest.approx(-(np.pi / 2) / 5.0)  # -90 deg over 0.5 (5 + 5) s
    assert ev.max_violation["yaw_rate"] == pytest.approx(np.pi / 10 - Vehicle().yaw_rate_max_rad_s)


def test_land_and_safety_distance():
    free = np.ones((50, 50), bool)
    free[:, 25:] = False  # land east of y = 250
    w = _world(free=free)
    ok = evaluate_path(w, _line([100, 100, 10], [400, 100, 10], 31))
    assert ok.max_violation["land"] == 0.0
    near = evaluate_path(w, _line([100, 245, 10], [400, 245, 10], 31))  # 5 m from the shore
    assert near.max_violation["land"] == pytest.approx(5.0, abs=1e-9)
    assert near.n_hits == 31 and not near.feasible
    on = evaluate_path(w, _line([100, 100, 10], [100, 400, 10], 31))
    assert on.max_violation["land"] > 100.0


def test_static_obstacle_radius_plus_k_sigma():
    tracks = build_tracks([StaticObstacle(500.0, 500.0, 30.0, 5.0)], [], None, 100.0,
                          k_sigma=2.0)
    c, r = tracks.at(np.array([0.0, 50.0, 1e6]))
    assert np.allclose(r, 40.0) and np.allclose(c, [500.0, 500.0])
    w = _world(obstacles=tracks)
    ev = evaluate_path(w, _line([100, 465, 10], [900, 465, 10], 161))  # 35 m from the centre
    assert ev.max_violation["obstacle"] == pytest.approx(5.0)
    assert ev.obstacle_max_violation.shape == (1,)
    assert ev.n_hits > 0 and not ev.feasible
    assert tracks.nominal_radius[0] == 30.0 and tracks.sigma[0] == 5.0 and tracks.is_static[0]
    redrawn = tracks.with_static_radii([10.0])
    assert evaluate_path(_world(obstacles=redrawn), ev.xyz).max_violation["obstacle"] == 0.0


def _crossing(t_cross_obstacle):
    """Vehicle flies north along y = 500 and reaches (600, 500) at t = 500/3 s; an obstacle
    moving east at 1 m/s along x = 600 reaches y = 500 at t_cross_obstacle."""
    ob = MovingObstacle(600.0, 500.0 - t_cross_obstacle, 20.0, (0.0, 1.0), 0.0, False)
    tracks = build_tracks([], [ob], None, 2000.0, dt_s=2.0)
    return _world(obstacles=tracks)


def test_moving_obstacle_is_hit_when_the_vehicle_arrives_with_it():
    xyz = _line([100.0, 500.0, 10.0], [1100.0, 500.0, 10.0], 201)
    ev = evaluate_path(_crossing(500.0 / 3.0), xyz)
    assert ev.max_violation["obstacle"] == pytest.approx(20.0, abs=0.1)
    assert ev.n_hits > 0
    # a frozen snapshot at t = 0 would have missed it: the obstacle was 167 m away
    assert ev.obstacle_excess[:, 0].argmax() == 100


def test_moving_obstacle_is_missed_when_the_vehicle_passes_first():
    xyz = _line([100.0, 500.0, 10.0], [1100.0, 500.0, 10.0], 201)
    ev = evaluate_path(_crossing(500.0 / 3.0 + 60.0), xyz)
    assert ev.max_violation["obstacle"] == 0.0 and ev.n_hits == 0 and ev.feasible


def test_drifting_obstacle_follows_the_current():
    grid = OccupancyGrid(np.ones((200, 200), bool), 10.0)
    cur = CurrentField.uniform(0.5, -0.2, grid)
    drift = MovingObstacle(1000.0, 1000.0, 10.0, (0.1, 0.0), None, True)
    fixed = MovingObstacle(1000.0, 1000.0, 10.0, (0.1, 0.0), None, False)
    tr = build_tracks([], [drift, fixed], cur, 400.0, dt_s=2.0, growth_per_current=0.05)
    c, r = tr.at(np.array([0.0, 101.0, 400.0, 5000.0]))
    assert np.allclose(c[1, 0], [1000.0 + 0.6 * 101.0, 1000.0 - 0.2 * 101.0])
    assert np.allclose(c[2, 1], [1000.0 + 0.1 * 400.0, 1000.0])
    assert np.allclose(c[3], c[2])  # held after the horizon
    speed = np.hypot(0.5, 0.2)
    assert np.allclose(r[2], 10.0 + 0.05 * speed * 400.0)  # default growth ~ |current|


def test_drifting_obstacle_circles_a_vortex():
    grid = OccupancyGrid(np.ones((200, 200), bool), 10.0)
    v = LambVortex(1000.0, 1000.0, 2000.0, 300.0)
    cur = CurrentField.from_vortices([v], grid)
    ob = MovingObstacle(1400.0, 1000.0, 10.0, (0.0, 0.0), 0.0, True)
    tr = build_tracks([], [ob], cur, 1200.0, dt_s=2.0)
    c = tr.center[0]
    dist = np.hypot(c[:, 0] - 1000.0, c[:, 1] - 1000.0)
    assert np.max(np.abs(dist - 400.0)) < 2.0  # stays on its streamline
    ang = np.unwrap(np.arctan2(c[:, 1] - 1000.0, c[:, 0] - 1000.0))
    assert ang[-1] < -0.5  # counter-clockwise on the chart: from north towards west (y < 0)


def test_tracks_interpolate_linearly_and_broadcast():
    ob = MovingObstacle(0.0, 0.0, 5.0, (1.0, 2.0), 0.5, False)
    tr = build_tracks([StaticObstacle(10.0, 10.0, 3.0)], [ob], None, 10.0, dt_s=4.0)
    assert tr.n_t == 4 and tr.horizon_s == 12.0
    c, r = tr.at(np.array([[1.0, 5.0], [7.0, 100.0]]))
    assert c.shape == (2, 2, 2, 2) and r.shape == (2, 2, 2)
    assert np.allclose(c[0, 1, 1], [5.0, 10.0]) and np.allclose(r[0, 1, 1], 7.5)
    assert np.allclose(c[1, 1, 1], [12.0, 24.0])
    assert np.allclose(r[..., 0], 3.0)
    c0, r0 = tr.at(5.0)
    assert c0.shape == (2, 2) and r0.shape == (2,)
    e = ObstacleTracks.empty()
    assert e.n_obs == 0 and e.at(np.zeros(3))[1].shape == (3, 0)


def test_densify_keeps_vertices_and_bounds_the_step():
    xyz = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 3.0, 4.0], [10.0, 3.0, 4.0]])
    d = densify(xyz, 2.0)
    steps = np.linalg.norm(np.diff(d, axis=0), axis=1)
    assert steps.max() <= 2.0 + 1e-12
    for p in xyz:
        assert np.any(np.all(np.isclose(d, p), axis=1))
    assert np.allclose(d[0], xyz[0]) and np.allclose(d[-1], xyz[-1])
    assert steps.sum() == pytest.approx(15.0)


def test_zero_length_segments_are_harmless():
    w = _world()
    xyz = np.array([[100.0, 100.0, 10.0], [100.0, 100.0, 10.0], [200.0, 100.0, 10.0],
                    [200.0, 100.0, 10.0]])
    ev = evaluate_path(w, xyz)
    assert ev.time_s == pytest.approx(100.0 / 3.0)
    assert np.all(np.isfinite(ev.yaw_rate)) and ev.feasible


def test_bad_path_is_rejected():
    w = _world()
    with pytest.raises(ValueError, match="shape"):
        evaluate_path(w, np.zeros((1, 3)))
    with pytest.raises(ValueError, match="vertex 1"):
        evaluate_path(w, np.array([[0.0, 0, 0], [np.nan, 0, 0]]))
