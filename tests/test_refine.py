"""CasADi/Ipopt refinement (refine/): interpolants agree with the engine, the refit is
exact, refine repairs kinematic and obstacle violations, and it never returns a slower
or infeasible path (the evaluator is the judge)."""

import casadi as ca
import numpy as np
import pytest

from engine.bspline import basis_at, clamped_basis
from engine.current import CurrentField, LambVortex
from engine.evaluate import evaluate_path
from engine.obstacles import MovingObstacle, ObstacleTracks, StaticObstacle, build_tracks
from engine.world import Vehicle, World
from maps.errors import InputError
from maps.grid import OccupancyGrid
from refine.interpolants import (clearance_function, current_function, grid_interpolant,
                                 obstacle_functions)
from refine.nlp import (FEASIBILITY_TOL, HARD_CONSTRAINTS, Refiner, arc_length_parameters,
                        default_n_ctrl, refit_ctrl, refine_path)

# a vehicle that turns slowly (minimum turn radius V / psi_dot_max = 60 m) and climbs gently
VEH = Vehicle(yaw_rate_max_rad_s=0.05, pitch_max_rad=0.2)


@pytest.fixture(scope="module")
def open_grid():
    return OccupancyGrid(np.ones((80, 80), bool), 10.0)  # 800 m x 800 m of water


@pytest.fixture(scope="module")
def vortex(open_grid):
    return CurrentField.from_vortices([LambVortex(400.0, 350.0, 1500.0, 120.0)], open_grid)


def _worst(viol):
    return max(viol.get(k, 0.0) for k in HARD_CONSTRAINTS)


def _check_contract(world, ctrl_de, r):
    """What every RefineResult must satisfy, re-judged here by the evaluator."""
    ev = evaluate_path(world, r.xyz)
    assert ev.time_s == pytest.approx(r.time_after_s if r.success else r.time_before_s)
    if r.success:
        assert _worst(ev.max_violation) <= FEASIBILITY_TOL
        if _worst(r.max_violation_before) <= FEASIBILITY_TOL:  # DE's was feasible
            assert r.time_after_s <= r.time_before_s * (1 + 1e-9)
        assert np.allclose(r.ctrl[0], ctrl_de[0]) and np.allclose(r.ctrl[-1], ctrl_de[-1])
    else:
        assert np.array_equal(r.ctrl, ctrl_de)
        assert r.message and "DE's path kept" in r.message


# --- interpolants ---------------------------------------------------------------------
def test_current_interpolant_reproduces_current_field_sample():
    rng = np.random.default_rng(3)
    # nx != ny and asymmetric values: a transposed (C-order) table cannot pass
    field = CurrentField(5.0, 15.0, 10.0, 20.0, rng.normal(size=(7, 4)), rng.normal(size=(7, 4)))
    f = current_function(field)
    pts = np.column_stack([rng.uniform(-30, 110, 300), rng.uniform(-30, 110, 300)])  # some outside
    z, t = rng.uniform(1, 100, len(pts)), rng.uniform(0, 3000, len(pts))
    got = np.array(f.map(len(pts))(pts.T, z[None], t[None])).T
    assert np.allclose(got, field.sample(pts, z, t), atol=1e-12)
    # the Fortran order matters: the same table flattened in C order gives other values
    xs, ys = 5.0 + 10.0 * np.arange(7), 15.0 + 20.0 * np.arange(4)
    wrong = ca.interpolant("c_order", "linear", [xs, ys], field.u_north.ravel(order="C"))
    inside = pts[(pts[:, 0] > 5) & (pts[:, 0] < 65) & (pts[:, 1] > 15) & (pts[:, 1] < 75)]
    assert not np.allclose(np.array(wrong.map(len(inside))(inside.T)).ravel(),
                           field.sample(inside)[:, 0], atol=1e-3)


def test_clearance_interpolant_matches_grid():
    free = np.ones((30, 45), bool)
    free[5:12, 20:40] = False  # an off-centre island: rows and columns differ
    grid = OccupancyGrid(free, 10.0)
    f = clearance_function(grid)
    rng = np.random.default_rng(4)
    pts = np.column_stack([rng.uniform(-20, 320, 400), rng.uniform(-20, 470, 400)])
    got = np.array(f.map(len(pts))(pts.T)).ravel()
    assert np.allclose(got, grid.clearance_at(pts), atol=1e-9)


def test_obstacle_interpolant_matches_tracks(vortex):
    tracks = build_tracks([StaticObstacle(300.0, 300.0, 20.0, 3.0)],
                          [MovingObstacle(100.0, 500.0, 15.0, (0.4, -0.3)),
                           MovingObstacle(600.0, 200.0, 10.0, (-0.2, 0.1))], vortex, 300.0)
    f = obstacle_functions(tracks)
    t = np.linspace(-10.0, 350.0, 57)  # before 0 and after the horizon too: held
    center, radius = tracks.at(t)
    for j in range(tracks.n_obs):
        got = np.array(f.map(len(t))(np.full((1, len(t)), j), t[None, :])).T
        assert np.allclose(got[:, :2], center[:, j], atol=1e-9)
        assert np.allclose(got[:, 2], radius[:, j], atol=1e-9)
    assert obstacle_functions(ObstacleTracks.empty()) is None


def test_single_node_axis_is_held_like_the_engine():
    """One node along x: constant in x, linear in y, as CurrentField.sample."""
    table = np.array([[2.0, 4.0]])
    field = CurrentField(5.0, 5.0, 10.0, 10.0, table, table)
    f = grid_interpolant("one", 5.0, 10.0, 5.0, 10.0, table)
    pts = np.array([[-50.0, 5.0], [500.0, 10.0], [5.0, 40.0], [7.0, 12.5]])
    got = np.array(f.map(len(pts))(pts.T)).ravel()
    assert np.allclose(got, field.sample(pts)[:, 0])
    assert got[1] == pytest.approx(3.0)


# --- control points -------------------------------------------------------------------
def test_refit_to_doubled_spans_is_exact():
    rng = np.random.default_rng(5)
    ctrl = np.vstack([[0, 0, 5], rng.uniform(0, 500, (5, 3)), [600, 600, 20]])
    n = default_n_ctrl(len(ctrl))
    assert n == 11
    new = refit_ctrl(ctrl, n)
    assert np.array_equal(new[0], ctrl[0]) and np.array_equal(new[-1], ctrl[-1])
    assert np.allclose(clamped_basis(n, 333) @ new, clamped_basis(7, 333) @ ctrl, atol=1e-8)


def test_arc_length_parameters_space_samples_evenly():
    ctrl = np.array([[0, 0, 5], [900, 0, 5], [905, 5, 5], [910, 10, 5.0]])  # bunched end
    u = arc_length_parameters(ctrl, 31)
    assert u[0] == 0.0 and u[-1] == 1.0 and np.all(np.diff(u) > 0)
    pts = basis_at(u, 4) @ ctrl
    d = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert d.max() / d.min() < 1.05


# --- refinement -----------------------------------------------------------------------
def test_repairs_yaw_rate(open_grid):
    """A right-angle corner of radius ~20 m breaks the 60 m turn radius: refine fixes it."""
    world = World(open_grid, CurrentField.zeros(open_grid), ObstacleTracks.empty(), VEH)
    ctrl = np.array([[100, 300, 10], [250, 300, 10], [300, 300, 10], [310, 310, 10],
                     [310, 360, 10], [310, 600, 10.0]])
    r = refine_path(world, ctrl)
    assert r.max_violation_before["yaw_rate"] > 0.1  # DE's corner: > 3x the limit
    assert r.success, r.message
    assert r.max_violation_after["yaw_rate"] <= FEASIBILITY_TOL
    assert r.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert r.iterations > 0 and r.solve_time_s > 0 and r.rounds >= 1
    assert r.n_rows_on == (0, 0)  # open water, no obstacles: no land or obstacle rows on
    _check_contract(world, ctrl, r)


def test_repairs_pitch_in_a_current(open_grid, vortex):
    world = World(open_grid, vortex, ObstacleTracks.empty(), VEH)
    ctrl = np.array([[100, 100, 5], [200, 200, 5], [260, 260, 60], [500, 500, 60],
                     [700, 700, 60.0]])
    refiner = Refiner(world)
    r = refiner.solve(ctrl)
    assert r.max_violation_before["pitch"] > 0.0
    assert r.success, r.message
    # the program and the evaluator agree on what the path costs (same kinematics, the
    # same sampled current through the interpolant), on the program's own samples
    T_eval = evaluate_path(world, refiner.samples(r.ctrl, r.u)).time_s
    assert r.rounds_log[-1]["program_time_s"] == pytest.approx(T_eval, rel=1e-4)
    assert np.abs(r.evaluation_after.theta).max() <= VEH.pitch_max_rad + FEASIBILITY_TOL
    _check_contract(world, ctrl, r)


def test_avoids_static_and_moving_obstacles(open_grid, vortex):
    tracks = build_tracks([StaticObstacle(400.0, 400.0, 25.0, 2.0)],
                          [MovingObstacle(250.0, 450.0, 20.0, (0.0, -0.5),
                                          drifts_with_current=False)], vortex, 2000.0)
    world = World(open_grid, vortex, tracks, VEH)
    ctrl = np.array([[100, 100, 10], [250, 250, 10], [400, 400, 10], [550, 550, 10],
                     [700, 700, 10.0]])
    r = refine_path(world, ctrl)
    assert r.max_violation_before["obstacle"] > 10.0  # straight through the static one
    assert r.success, r.message
    assert r.evaluation_after.obstacle_max_violation.max() == 0.0
    _check_contract(world, ctrl, r)


def test_keeps_a_good_path_or_improves_it_and_never_returns_worse(open_grid, vortex):
    """Several feasible and infeasible starts in one reused program: the contract holds."""
    world = World(open_grid, vortex, ObstacleTracks.empty(), VEH)
    rng = np.random.default_rng(11)
    refiner = Refiner(world, max_rounds=2)
    solver = None
    for _ in range(3):
        goal = np.array([rng.uniform(500, 700), rng.uniform(500, 700), 20.0])
        start = np.array([100.0, 100.0, 10.0])
        free = start + np.linspace(0.2, 0.8, 4)[:, None] * (goal - start)
        free[:, :2] += rng.normal(0, 40, (4, 2))
        ctrl = np.vstack([start, free, goal])
        r = refiner.solve(ctrl)
        _check_contract(world, ctrl, r)
        if solver is None:
            solver = refiner._solver
        assert refiner._solver is solver  # built once, the same program for every goal


def test_unrepairable_path_is_returned_with_a_reason():
    """A path through the middle of a wide island cannot be fixed within the trust region:
    DE's path comes back, unchanged, with the reason."""
    free = np.ones((60, 60), bool)
    free[20:40, 10:50] = False
    grid = OccupancyGrid(free, 10.0)
    world = World(grid, CurrentField.zeros(grid), ObstacleTracks.empty(), VEH)
    ctrl = np.array([[100, 300, 10], [250, 300, 10], [300, 300, 10], [350, 300, 10],
                     [500, 300, 10.0]])
    r = refine_path(world, ctrl)
    assert not r.success
    assert r.max_violation_before["land"] > 50.0
    _check_contract(world, ctrl, r)
    assert np.allclose(r.xyz, r.evaluation_before.xyz)


def test_bad_control_polygon_is_an_input_error(open_grid):
    world = World(open_grid, CurrentField.zeros(open_grid), ObstacleTracks.empty(), VEH)
    with pytest.raises(InputError, match="shape"):
        Refiner(world).solve(np.zeros((4, 2)))
    with pytest.raises(InputError, match="non-finite.*row 1"):
        Refiner(world).solve(np.array([[0, 0, 5], [np.nan, 1, 5], [9, 9, 5.0]]))
