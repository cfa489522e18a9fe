"""The seafloor (issue 12): the depth limit min(depth_max, seafloor - bottom clearance),
conservative, in the evaluator, its batched form, the Taichi kernel and the refinement;
shallow cells as land."""

import numpy as np
import pytest

from engine.bspline import clamped_basis
from engine.current import CurrentField, LambVortex
from engine.evaluate import evaluate_path, evaluate_paths
from engine.fitness import TaichiFitness, path_samples
from engine.obstacles import ObstacleTracks
from engine.seafloor import (cell_seafloor, grid_with_shallows_as_land, min_filter3,
                             seafloor_limits, surface_cell_min)
from engine.world import Vehicle, World
from maps.grid import OccupancyGrid

RES = 12.0
START = np.array([60.0, 60.0, 5.0])
GOAL = np.array([850.0, 900.0, 25.0])


def _seafloor(shape, res):
    """A seafloor as a file gives it: bilinear between nodes 47 m apart (coarser than the
    chart, not aligned with its cells) holding a ridge across the chart. Returns the
    function depth(x, y) and the cells' shallowest seafloor as the planner computes it
    (engine.seafloor: centre, corners, edge crossings, nodes inside)."""
    from scipy.interpolate import RegularGridInterpolator

    H, W = shape
    nx = np.arange(-30.0, H * res + 60.0, 47.0)
    ny = np.arange(-20.0, W * res + 60.0, 47.0)
    X, Y = np.meshgrid(nx, ny, indexing="ij")
    nodes = (80.0 + 0.02 * Y - 60.0 * np.exp(-(((X - 0.9 * Y) / 160.0) ** 2))
             + 5.0 * np.sin(X / 70.0))
    f = RegularGridInterpolator((nx, ny), nodes)

    def depth(x, y):
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        return f(np.stack([x.ravel(), y.ravel()], axis=-1)).reshape(x.shape)

    r, c = np.mgrid[0:H, 0:W]
    rr, cc = np.mgrid[0:H + 1, 0:W + 1]
    centre = depth((H - r - 0.5) * res, (c + 0.5) * res)
    fi, fj = ((H - rr) * res - nx[0]) / 47.0, (cc * res - ny[0]) / 47.0
    node_rc = np.stack([np.floor(H - X.ravel() / res), np.floor(Y.ravel() / res)], axis=-1)
    cells = cell_seafloor(np.minimum(centre, surface_cell_min(nodes, fi, fj)), None,
                          node_rc, nodes.ravel())
    return depth, cells


def _world(seafloor=True, vehicle=None):
    free = np.ones((80, 100), bool)
    free[30:50, 60:72] = False
    grid = OccupancyGrid(free, RES)
    cur = CurrentField.from_vortices([LambVortex(500, 300, 900, 150)], grid)
    veh = vehicle or Vehicle()
    floor = None
    if seafloor:
        _, cells = _seafloor(grid.shape, RES)
        floor, closed = seafloor_limits(cells, RES, veh.depth_min_m, veh.depth_max_m,
                                        veh.bottom_clearance_m)
        grid = grid_with_shallows_as_land(grid, closed)
    return World(grid, cur, ObstacleTracks.empty(), vehicle=veh, seafloor=floor)


def _population(rng, n=40, K=5):
    X = np.concatenate([rng.uniform(0, 960, (n, K, 1)), rng.uniform(0, 1200, (n, K, 1)),
                        rng.uniform(-5, 110, (n, K, 1))], axis=2).reshape(n, 3 * K)
    s = np.linspace(0.15, 0.85, K)
    line = (START + s[:, None] * (GOAL - START)).reshape(-1)
    X[:8] = line + rng.normal(0, 15, (8, 3 * K))
    X[8] = line
    return X


def test_the_interpolated_limit_is_never_deeper_than_the_seafloor_allows():
    """Anywhere in a cell, the limit used is <= the true allowed depth there (the exact
    seafloor function minus the clearance; the file coarser than the chart)."""
    w = _world()
    depth = _seafloor(w.grid.shape, RES)[0]
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 1, (400_000, 2)) * np.array(w.grid.extent_m)
    lim = w.seafloor.at(xy)
    truth = np.minimum(w.vehicle.depth_max_m, depth(xy[:, 0], xy[:, 1]) - 5.0)
    assert (lim <= truth + 1e-9).all()
    # and never deeper than the cell's own limit
    assert (lim <= w.seafloor.cell_limit_at(xy) + 1e-9).all()
    # not needlessly shallow either: within a few metres of the truth on this smooth floor
    assert np.median(truth - lim) < 3.0


def test_min_filter_and_closing():
    a = np.full((5, 6), 50.0)
    a[2, 3] = 3.0
    f = min_filter3(a)
    assert (f[1:4, 2:5] == 3.0).all() and f[0, 0] == 50.0 and f.sum() == 50.0 * 21 + 3.0 * 9
    floor, closed = seafloor_limits(a + 5.0, 10.0, 1.0, 30.0, 5.0)
    assert closed.sum() == 0  # 8 - 5 = 3 >= depth_min 1
    floor, closed = seafloor_limits(a, 10.0, 1.0, 30.0, 5.0)
    assert closed[2, 3] and closed.sum() == 1  # 3 - 5 < 1: no allowed depth
    assert floor.limit_north_up.max() == 30.0  # depth_max caps it


def test_the_evaluator_judges_depth_against_the_seafloor():
    w = _world()
    # a straight path at 70 m across the ridge (seafloor ~25 m there)
    xyz = np.linspace([100.0, 100.0, 70.0], [800.0, 1000.0, 70.0], 400)
    ev = evaluate_path(w, xyz)
    lim = w.seafloor.at(xyz[:, :2])
    np.testing.assert_array_equal(ev.excess["depth"], np.maximum(0.0, 70.0 - lim))
    assert ev.max_violation["depth"] > 30.0 and not ev.feasible
    # the same path under a world without the seafloor: no depth excess
    ev0 = evaluate_path(_world(seafloor=False), xyz)
    assert ev0.max_violation["depth"] == 0.0
    # following the limit from above is fine
    xyz2 = xyz.copy()
    xyz2[:, 2] = np.clip(lim - 0.5, 1.0, None)
    assert evaluate_path(w, xyz2).max_violation["depth"] == 0.0


@pytest.mark.parametrize("n_ctrl,stride", [(7, 1), (7, 4), (12, 3)])
def test_kernel_matches_evaluator_with_a_seafloor(taichi_arch, n_ctrl, stride):
    w = _world()
    rng = np.random.default_rng(1)
    X = _population(rng, 60, n_ctrl - 2)
    B = clamped_basis(n_ctrl, 181)
    fit = TaichiFitness(w, START, GOAL, B, stride=stride)
    out = fit.evaluate(X)
    xyz = path_samples(X, START, GOAL, B)
    twin = evaluate_paths(w, xyz, stride=stride)
    assert (twin.excess["depth"].max(axis=1) > 0).sum() > 10  # many go below the limit
    np.testing.assert_allclose(out["cost"], twin.cost, rtol=1e-10)
    np.testing.assert_allclose(out["penalty"], twin.penalty, rtol=1e-9, atol=1e-7)
    np.testing.assert_array_equal(out["n_hits"], twin.n_hits)
    # the seafloor matters to these numbers: without it the penalties differ
    out0 = TaichiFitness(_world(seafloor=False), START, GOAL, B, stride=stride).evaluate(X)
    assert (out0["penalty"] < out["penalty"] - 1.0).sum() > 10
