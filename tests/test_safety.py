"""engine.safety: the start/goal rule, the final check as flown, where a path fails, and
the checked thinning every export uses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import safety
from engine.current import CurrentField
from engine.evaluate import densify, evaluate_path
from engine.obstacles import MovingObstacle, StaticObstacle, build_tracks
from engine.world import Vehicle, World
from maps.errors import InputError
from maps.grid import OccupancyGrid

RES = 10.0


def _world(free=None, static=(), moving=(), current=None, shape=(250, 250), **veh):
    if free is None:
        free = np.ones(shape, bool)
    grid = OccupancyGrid(free, RES)
    cur = CurrentField.zeros(grid) if current is None else current(grid)
    tracks = build_tracks(static, moving, cur, 4000.0, dt_s=2.0)
    return World(grid=grid, current=cur, obstacles=tracks, vehicle=Vehicle(**veh))


def _island_world():
    free = np.ones((250, 250), bool)
    free[120:130, 120:130] = False  # a 100 m island, x in [1200, 1300], y in [1200, 1300]
    return _world(free)


# --- where a path fails ---------------------------------------------------------------------
def test_worst_violation_names_land_place_time_and_amount():
    w = _island_world()
    path = densify(np.array([[1250.0, 500.0, 10.0], [1250.0, 2000.0, 10.0]]), 5.0)
    ev = evaluate_path(w, path)
    v = safety.worst_violation(ev, w)
    assert v.constraint == "land"
    # the deepest point is the island's centre line: clearance -55 m there (half the island
    # plus half a pixel of the field's convention), 65 m short of the 10 m distance
    assert 1200 <= v.x <= 1300 and 1200 <= v.y <= 1300
    assert v.amount == pytest.approx(float(ev.excess["land"].max()))
    assert v.amount > 50
    assert v.t == pytest.approx(float(ev.t[v.index]))
    assert "on land" in v.detail and "10 m safety distance" in v.detail
    text = v.describe()
    assert text.startswith(f"land at x={v.x:.1f}, y={v.y:.1f} (")
    assert safety.worst_violation(evaluate_path(w, densify(
        np.array([[500.0, 500.0, 10.0], [500.0, 2000.0, 10.0]]), 5.0)), w) is None


def test_collisions_rank_before_kinematic_limits():
    w = _island_world()
    # through the island and a steep dive: both violated, land is reported first
    path = densify(np.array([[1250.0, 500.0, 5.0], [1250.0, 700.0, 90.0],
                             [1250.0, 2000.0, 90.0]]), 5.0)
    found = safety.violations(evaluate_path(w, path), w)
    names = [v.constraint for v in found]
    assert names[0] == "land" and "pitch" in names
    pitch = found[names.index("pitch")]
    assert 500 < pitch.y < 700 and "deg" in pitch.detail


def test_segment_violation_is_placed_at_the_segment_with_stride():
    w = _world()
    # a pitch violation on one segment, judged with timed chords of 2 samples
    path = np.array([[500.0, 500.0, 10.0], [500.0, 510.0, 10.0], [500.0, 520.0, 10.0],
                     [500.0, 530.0, 30.0], [500.0, 540.0, 30.0]])
    ev = evaluate_path(w, path, stride=2)
    v = safety.worst_violation(ev, w)
    assert v.constraint == "pitch"
    assert v.y == pytest.approx(530.0)  # the midpoint of chord 1 (samples 2..4)


def test_obstacle_violation_names_the_obstacle_and_its_radius_at_that_time():
    w = _world(static=[StaticObstacle(1000.0, 900.0, 40.0, 5.0)],
               moving=[MovingObstacle(1000.0, 1500.0, 30.0, (0.0, 0.0), 0.5, False)])
    path = densify(np.array([[1000.0, 200.0, 10.0], [1000.0, 2400.0, 10.0]]), 2.0)
    ev = evaluate_path(w, path)
    found = safety.violations(ev, w)
    assert found[0].constraint == "obstacle"
    v = found[0]
    # the moving one has grown to 30 + 0.5 t by the time the vehicle gets there: deeper
    assert v.obstacle == 2 and "moving obstacle 2" in v.detail
    assert abs(v.y - 1500.0) < 1.0
    assert f"{30 + 0.5 * v.t:.1f} m" in v.detail


# --- the final check as flown ---------------------------------------------------------------
def test_judge_route_sees_land_between_waypoints():
    """A thin island between two waypoints: the vertex-only evaluation misses it, the
    check of the legs does not."""
    free = np.ones((250, 250), bool)
    free[:, 125] = False  # a wall one pixel wide at y in [1250, 1260]
    free[:100, 125] = True  # with a gap in the north (rows 0-99: x in [1500, 2500])
    w = _world(free)
    wp = np.array([[1000.0, 1200.0, 10.0], [1000.0, 1310.0, 10.0]])
    assert evaluate_path(w, wp).feasible  # both vertices are 40-50 m from land
    chk = safety.judge_route(w, wp)
    assert not chk.feasible and chk.worst.constraint == "land"
    assert 1245 <= chk.worst.y <= 1265
    ok = safety.judge_route(w, np.array([[2000.0, 1200.0, 10.0], [2000.0, 1310.0, 10.0]]))
    assert ok.feasible and ok.min_land_gap_m > 0


def test_judge_route_matches_evaluate_path_on_a_planned_path():
    """On a dense path (10 m waypoints) the check's yaw rate is the evaluator's, and its
    obstacle gaps (computed in chunks) are the evaluator's obstacle excess."""
    w = _world(static=[StaticObstacle(1200.0, 1200.0, 50.0, 0.0)],
               moving=[MovingObstacle(800.0, 1400.0, 20.0, (0.2, -0.1), 0.01, False)],
               current=lambda g: CurrentField.uniform(0.3, -0.2, g))
    t = np.linspace(0, 1, 120)
    path = np.column_stack([400 + 1600 * t, 300 + 1800 * t + 300 * np.sin(3 * t),
                            10 + 5 * t])
    path = densify(path, 10.0)
    chk = safety.judge_route(w, path)
    ev = evaluate_path(w, path)
    assert np.allclose(chk.yaw_rate[1:-1], ev.yaw_rate, atol=1e-12)
    dense = evaluate_path(w, chk.xyz)
    assert np.allclose(chk.excess["obstacle"], dense.excess["obstacle"], atol=1e-9)
    assert np.allclose(chk.excess["land"], dense.excess["land"], atol=1e-12)
    assert np.allclose(chk.t, dense.t)
    small = safety.obstacle_gaps(w.obstacles, chk.xyz, chk.t, chunk_entries=7)[0]
    assert np.allclose(small, chk.obstacle_gap)


# --- start and goals ------------------------------------------------------------------------
def _coast_world(**kw):
    free = np.ones((250, 250), bool)
    free[:, :50] = False  # land west of y = 500
    return _world(free, **kw)


def test_endpoints_inside_the_safety_distance_are_refused():
    w = _coast_world()
    with pytest.raises(InputError, match=r"start \[1000.0, 503.0, 10.0\] is 3.0 m from land, "
                                         r"inside the vehicle's 10 m safety distance"):
        safety.check_endpoints(w, [1000.0, 503.0, 10.0], [[1000.0, 1500.0, 10.0]])
    with pytest.raises(InputError, match=r"goal 2 .* is 5.0 m from land"):
        safety.check_endpoints(w, [1000.0, 1000.0, 10.0],
                               [[1000.0, 1500.0, 10.0], [2000.0, 505.0, 10.0]])
    s, (g,) = safety.check_endpoints(w, [1000.0, 510.5, 10.0], [[1000.0, 1500.0, 10.0]])
    assert s.tolist() == [1000.0, 510.5, 10.0] and g.shape == (3,)


def test_endpoints_inside_obstacles_are_named():
    w = _coast_world(static=[StaticObstacle(1000.0, 1500.0, 40.0, 5.0)],
                     moving=[MovingObstacle(1500.0, 1000.0, 30.0, (0.5, 0.0), None, False)])
    with pytest.raises(InputError, match=r"goal \[1010.0, 1500.0, 10.0\] is inside static "
                                         r"obstacle 1 \(centre \[1000, 1500\], collision "
                                         r"radius 50.0 m; the goal is 10.0 m from its centre"):
        safety.check_endpoints(w, [1000.0, 1000.0, 10.0], [[1010.0, 1500.0, 10.0]])
    with pytest.raises(InputError, match=r"start .* is inside moving obstacle 2 at t = 0"):
        safety.check_endpoints(w, [1510.0, 1000.0, 10.0], [[2000.0, 2000.0, 10.0]])
    # a goal under a moving obstacle at t = 0 is not an input error: it moves on
    safety.check_endpoints(w, [2000.0, 2000.0, 10.0], [[1510.0, 1000.0, 10.0]])


@pytest.mark.parametrize("start, goal, message", [
    ([1000.0, 1000.0, 10.0], [1000.0, 1000.0, 10.0], r"goal .* is at the start .*0.00 m apart"),
    ([1000.0, 1000.0, 10.0], [1000.3, 1000.0, 10.0], r"nothing to plan"),
    ([1000.0, 1000.0, 10.0], [3000.0, 1000.0, 10.0], r"off the chart \(x must be in"),
    ([1000.0, 100.0, 10.0], [2000.0, 1000.0, 10.0], r"start .* is on land"),
    ([1000.0, 1000.0, 500.0], [2000.0, 1000.0, 10.0], r"depth z = 500"),
    ([float("nan"), 1000.0, 10.0], [2000.0, 1000.0, 10.0], r"three finite numbers"),
])
def test_endpoint_rules(start, goal, message):
    with pytest.raises(InputError, match=message):
        safety.check_endpoints(_coast_world(), start, [goal])


def test_labels_and_error_class_are_the_callers():
    class Mine(InputError):
        pass

    with pytest.raises(Mine, match=r"^s.json: goal 2 \[1000.0, 100.0, 10.0\] is on land"):
        safety.check_endpoints(_coast_world(), [1000.0, 1000.0, 10.0],
                               [[2000.0, 1000.0, 10.0], [1000.0, 100.0, 10.0]],
                               labels=("s.json: start", ["s.json: goal 1", "s.json: goal 2"]),
                               error=Mine)


def test_planner_and_scenario_share_the_rule():
    """plan_path refuses what the scenario refuses, with the same words."""
    from engine.planner import plan_path
    from engine.world import PlannerSettings

    w = _coast_world()
    with pytest.raises(InputError, match=r"start .* is 3.0 m from land"):
        plan_path(w, [1000.0, 503.0, 10.0], [1000.0, 1500.0, 10.0], PlannerSettings())
    with pytest.raises(InputError, match=r"is at the start"):
        plan_path(w, [1000.0, 1000.0, 10.0], [1000.0, 1000.0, 10.0], PlannerSettings())


# --- checked thinning -------------------------------------------------------------------------
def _hugging_route(gap_m: float, R: float = 100.0):
    """A path that follows 120 degrees of a static obstacle's edge (radius R at
    (1200, 1200)) at gap_m from it, entering and leaving along tangents: vertices 5 m
    apart on the arc, 10 m on the straights (as a planned mission's waypoints)."""
    w = _world(static=[StaticObstacle(1200.0, 1200.0, R, 0.0)])
    r = R + gap_m
    phi = np.linspace(5 * math.pi / 6, math.pi / 6, 43)  # over the north of the disc
    arc = np.column_stack([1200.0 + r * np.sin(phi), 1200.0 + r * np.cos(phi),
                           np.full(phi.size, 10.0)])
    t_in = np.array([-math.cos(phi[0]), math.sin(phi[0]), 0.0])
    t_out = np.array([-math.cos(phi[-1]), math.sin(phi[-1]), 0.0])
    path = np.vstack([arc[0] - 400.0 * t_in, arc, arc[-1] + 400.0 * t_out])
    return w, densify(path, 10.0)


def _independent_gaps(world, wp, step=0.5):
    """Obstacle and land gaps of straight legs, judged here without engine.safety, and
    whether they break any limit (the yaw rate on the legs at the 10 m waypoint step,
    the rest at ``step``)."""
    dense = densify(np.asarray(wp, float), step)
    ev = evaluate_path(world, dense)
    c, r = world.obstacles.at(ev.t)
    gap = (np.hypot(dense[:, None, 0] - c[..., 0], dense[:, None, 1] - c[..., 1]) - r).min(1)
    land = world.grid.clearance_at(dense[:, :2]) - world.vehicle.safety_distance_m
    yaw = evaluate_path(world, densify(np.asarray(wp, float), 10.0)).max_violation["yaw_rate"]
    ok = yaw <= 1e-9 and all(v <= 1e-9 for k, v in ev.max_violation.items() if k != "yaw_rate")
    return gap, land, ok


def test_naive_thinning_cuts_into_an_obstacle_the_checked_one_does_not():
    w, path = _hugging_route(gap_m=0.3)
    assert safety.judge_route(w, path).feasible
    naive = path[safety.douglas_peucker(path, 3.0, 60)]
    gap, _, _ = _independent_gaps(w, naive)
    assert gap.min() < -1.0  # chords of a 3 m tolerance cut well inside the disc

    cw = safety.checked_waypoints(w, path, margin_m=1.0)
    # the arc keeps its planned vertices (no shortcut there can keep 1 m), the straights
    # are thinned
    assert len(cw.xyz) < len(path) / 2
    assert np.allclose(cw.xyz, path[cw.index])
    assert cw.index[0] == 0 and cw.index[-1] == len(path) - 1
    gap, _, ok = _independent_gaps(w, cw.xyz)
    assert gap.min() >= -1e-6 and ok
    # every leg that skips planned vertices keeps the margin, or the planned path's own
    # gap where that is smaller (0.3 m: the arc hugs the disc)
    planned, _, _ = _independent_gaps(w, path, step=10.0)
    shortcut = np.diff(cw.index) > 1
    assert shortcut.sum() >= 2
    for k in np.flatnonzero(shortcut):
        g, _, _ = _independent_gaps(w, cw.xyz[k:k + 2])
        a, b = cw.index[k], cw.index[k + 1]
        assert g.min() >= min(1.0, planned[a:b + 1].min()) - 0.011, k
    assert cw.check.feasible and cw.t[-1] == pytest.approx(cw.check.time_s)


def test_checked_thinning_with_room_keeps_the_margin_everywhere():
    w, path = _hugging_route(gap_m=4.0)
    cw = safety.checked_waypoints(w, path, margin_m=1.0)
    gap, _, ok = _independent_gaps(w, cw.xyz)
    assert gap.min() >= 1.0 - 0.011 and ok
    assert len(cw.xyz) < 40


def test_checked_thinning_judges_the_round_trip():
    """The export's own rounding (here: 0.6 m towards the obstacle's centre) is what is
    judged and returned."""
    w, path = _hugging_route(gap_m=4.0)

    def towards(xyz):
        d = xyz[:, :2] - 1200.0
        n = d / np.linalg.norm(d, axis=1, keepdims=True)
        return np.column_stack([xyz[:, :2] - 0.6 * n, xyz[:, 2]])

    cw = safety.checked_waypoints(w, path, margin_m=1.0, roundtrip=towards)
    assert not np.allclose(cw.xyz, path[cw.index])
    shortcut = np.diff(cw.index) > 1
    for k in np.flatnonzero(shortcut):
        g, _, _ = _independent_gaps(w, cw.xyz[k:k + 2])
        assert g.min() >= 1.0 - 0.011


def test_checked_thinning_judges_moving_obstacles_at_the_new_times():
    """A moving obstacle crosses the route; the thinned route is timed on its own legs."""
    mv = MovingObstacle(2000.0, 1200.0, 25.0, (-1.0, 0.0), 0.0, False)
    w = _world(moving=[mv])
    t = np.linspace(0.0, 1.0, 400)
    path = np.column_stack([300 + 1500 * t, 400 + 1600 * t + 120 * np.sin(2 * np.pi * t),
                            np.full(t.size, 15.0)])
    path = densify(path, 10.0)
    if not safety.judge_route(w, path).feasible:  # pragma: no cover - the setup itself
        pytest.skip("the test route itself is not clear")
    ev = evaluate_path(w, path)
    cw = safety.checked_waypoints(w, path, ev.t, margin_m=1.0)
    gap, land, ok = _independent_gaps(w, cw.xyz)
    assert gap.min() >= -1e-6 and land.min() >= -1e-6 and ok
    assert cw.planned_t is not None and cw.summary()["max_time_shift_s"] >= 0


def test_an_unsafe_path_cannot_be_exported():
    w = _island_world()
    path = densify(np.array([[1250.0, 500.0, 10.0], [1250.0, 2000.0, 10.0]]), 10.0)
    with pytest.raises(safety.UnsafeExportError, match="land at x="):
        safety.checked_waypoints(w, path)


def test_douglas_peucker_keeps_the_ends_and_the_cap():
    t = np.linspace(0, 4 * np.pi, 500)
    xyz = np.column_stack([t * 100, 300 * np.sin(t), np.full(t.size, 10.0)])
    idx = safety.douglas_peucker(xyz, 3.0, 20)
    assert idx[0] == 0 and idx[-1] == 499 and len(idx) <= 20
    assert np.all(np.diff(idx) > 0)
    assert len(safety.douglas_peucker(xyz, 3.0, None)) > 20


# --- the exports' checks made cheaper, with the same verdicts ---------------------------------
def _same_waypoints(a, b):
    assert np.array_equal(a.xyz, b.xyz) and np.array_equal(a.index, b.index)
    assert np.array_equal(a.t, b.t) and a.rounds == b.rounds and a.full_path == b.full_path
    assert a.summary() == b.summary()


def test_checked_waypoints_given_the_final_check_is_as_without(monkeypatch):
    """``planned=`` the final check of the path: the same waypoints, times and summary as
    judging the planned path again; a check of another path, world or step is judged
    anew (judge_route is called for the planned path then)."""
    w, path = _hugging_route(gap_m=0.3)
    final = safety.judge_route(w, path)
    plain = safety.checked_waypoints(w, path, margin_m=1.0)
    calls = []
    real = safety.judge_route
    monkeypatch.setattr(safety, "judge_route", lambda world, wp, **kw: calls.append(
        np.asarray(wp).shape) or real(world, wp, **kw))
    given = safety.checked_waypoints(w, path, margin_m=1.0, planned=final)
    _same_waypoints(plain, given)
    assert path.shape not in calls  # the planned path was not judged again
    other_path = path.copy()
    other_path[5, 0] += 1e-9
    for stale in (safety.judge_route(w, other_path), real(w, path, step_m=1.0),
                  real(_hugging_route(gap_m=0.3)[0], path), "not a check"):
        calls.clear()
        again = safety.checked_waypoints(w, path, margin_m=1.0, planned=stale)
        _same_waypoints(plain, again)
        assert path.shape in calls


def test_a_failing_final_check_given_still_refuses_the_export():
    w = _island_world()
    path = densify(np.array([[1250.0, 500.0, 10.0], [1250.0, 2000.0, 10.0]]), 10.0)
    with pytest.raises(safety.UnsafeExportError, match="land at x="):
        safety.checked_waypoints(w, path, planned=safety.judge_route(w, path))


def test_a_given_thinning_is_only_a_start_and_the_check_still_decides():
    w, path = _hugging_route(gap_m=0.3)
    plain = safety.checked_waypoints(w, path, margin_m=1.0)
    given = safety.checked_waypoints(w, path, margin_m=1.0,
                                     thinned=safety.douglas_peucker(path, 3.0, 60))
    _same_waypoints(plain, given)
    odd = safety.checked_waypoints(w, path, margin_m=1.0, thinned=[len(path) // 2])
    assert odd.index[0] == 0 and odd.index[-1] == len(path) - 1  # the ends are kept
    assert odd.check.feasible  # legs split until the route passes, whatever the start


def test_a_route_check_keeps_its_own_waypoints():
    """A path edited in place after its final check is not taken for the checked one."""
    w, path = _hugging_route(gap_m=0.3)
    final = safety.judge_route(w, path)
    assert safety.same_route_check(final, w, path)
    path[5, 0] += 50.0
    assert not safety.same_route_check(final, w, path)


