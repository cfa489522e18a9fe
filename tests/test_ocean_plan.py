"""Issue 12: planning through a current that varies in time and depth (engine side)."""

import numpy as np
import pytest

from engine.bspline import clamped_basis
from engine.current import CurrentField, LambVortex
from engine.evaluate import evaluate_path, evaluate_paths
from engine.fitness import TaichiFitness, path_samples
from engine.obstacles import ObstacleTracks
from engine.world import World
from maps.grid import OccupancyGrid

START = np.array([60.0, 60.0, 5.0])
GOAL = np.array([850.0, 900.0, 25.0])


def _varying_field(grid, nt=9, nz=4, uneven=True):
    """A forecast table: a vortex pattern scaled by a tide in time and a depth profile,
    on uneven time and depth axes (the reader keeps the file's)."""
    base = CurrentField.from_vortices([LambVortex(500, 300, 900, 150),
                                       LambVortex(200, 800, -700, 120)], grid)
    times = np.cumsum(np.r_[-300.0, np.linspace(200, 400, nt - 1)]) if uneven else \
        np.arange(nt) * 300.0 - 300.0
    depths = np.array([0.5, 10.0, 35.0, 80.0])[:nz]
    tide = np.cos(2 * np.pi * times / 1500.0)[:, None, None, None]
    prof = np.array([1.0, 0.8, 0.3, -0.2])[:nz][None, :, None, None]
    u = base.u_north[None, None] * tide * prof + 0.3 * prof
    v = base.v_east[None, None] * (0.5 + 0.5 * tide) * prof - 0.2 * tide
    return CurrentField.from_table(base.x0, base.y0, base.dx, base.dy, u, v, times, depths)


def _world(field=None):
    free = np.ones((80, 100), bool)
    free[30:50, 60:72] = False
    grid = OccupancyGrid(free, 12.0)
    return World(grid, field if field is not None else _varying_field(grid),
                 ObstacleTracks.empty())


def _population(rng, n=40, k=5):
    X = np.concatenate([rng.uniform(0, 960, (n, k, 1)), rng.uniform(0, 1200, (n, k, 1)),
                        rng.uniform(-5, 110, (n, k, 1))], axis=2).reshape(n, 3 * k)
    s = np.linspace(0.15, 0.85, k)
    X[:8] = (START + s[:, None] * (GOAL - START)).reshape(-1) + rng.normal(0, 15, (8, 3 * k))
    return X


def test_table_sample_is_the_16_corner_rule_and_freezes():
    grid = OccupancyGrid(np.ones((80, 100), bool), 12.0)
    f = _varying_field(grid)
    assert f.varying and not f.steady and f.layered
    rng = np.random.default_rng(0)
    xy = rng.uniform(-50, 1300, (200, 2))
    t = rng.uniform(-500, 4000, 200)
    z = rng.uniform(-5, 120, 200)
    got = f.sample(xy, z=z, t=t)
    for k in range(0, 200, 17):  # frozen layer = the same numbers
        np.testing.assert_allclose(f.at(t[k], z[k]).sample(xy[k]), got[k], atol=1e-12)
    # node values exactly at nodes, times and depths
    ts, zs, ut, vt = f.table
    nodes = f.node_xy
    np.testing.assert_allclose(f.sample(nodes[3, 4], z=zs[2], t=ts[5]),
                               [ut[5, 2, 3, 4], vt[5, 2, 3, 4]], atol=1e-12)
    # max speed covers every time and depth
    assert f.max_speed == pytest.approx(np.hypot(ut, vt).max())
    # one layer for the whole plan
    g = f.at_depth(20.0)
    assert not g.layered and not g.steady
    np.testing.assert_allclose(g.sample(xy, t=t), f.sample(xy, z=20.0, t=t), atol=1e-12)


def test_evaluator_times_each_segment_at_its_time_of_passage():
    """A spatially uniform current switching direction in time: the evaluator's segment
    times follow the switch (the frozen field would not)."""
    grid = OccupancyGrid(np.ones((50, 50), bool), 20.0)
    nx, ny = CurrentField.zeros(grid).shape
    times = np.array([0.0, 100.0, 100.002, 1e5])
    u = np.zeros((4, 1, nx, ny))
    u[:2] = 1.0  # +1 m/s north until t = 100 s, then -1 m/s
    u[2:] = -1.0
    f = CurrentField.from_table(0.0, 0.0, 1.0 * (grid.extent_m[0] / (nx - 1)),
                                grid.extent_m[1] / (ny - 1), u, np.zeros_like(u), times,
                                [0.0])
    world = World(grid, f, ObstacleTracks.empty())
    xs = np.linspace(0, 900, 91)
    path = np.stack([xs + 20, np.full_like(xs, 500.0), np.full_like(xs, 5.0)], axis=1)
    ev = evaluate_path(world, path)
    V = world.vehicle.speed_mps
    # 10 m segments at 4 m/s while entered at t <= 100 s (t = 0, 2.5, ..., 100: 41 of
    # them), then at 2 m/s
    fast = 41
    expect = fast * 2.5 + (90 - fast) * 10.0 / (V - 1.0)
    assert ev.time_s == pytest.approx(expect, rel=1e-9)


@pytest.mark.parametrize("n_ctrl,stride", [(7, 1), (7, 4), (5, 3)])
def test_kernel_matches_evaluator_in_time_and_depth(taichi_arch, n_ctrl, stride):
    world = _world()
    rng = np.random.default_rng(3)
    X = _population(rng, 50, n_ctrl - 2)
    B = clamped_basis(n_ctrl, 181)
    fit = TaichiFitness(world, START, GOAL, B, stride=stride)
    out = fit.evaluate(X)
    xyz = path_samples(X, START, GOAL, B)
    twin = evaluate_paths(world, xyz, stride=stride)
    np.testing.assert_allclose(out["cost"], twin.cost, rtol=1e-5)
    np.testing.assert_allclose(out["time_s"], twin.time_s, rtol=1e-5)
    np.testing.assert_array_equal(out["n_hits"], twin.n_hits)
    # and the field matters: a frozen one gives other times
    frozen = World(world.grid, world.current.at(0.0, None), world.obstacles)
    assert np.max(np.abs(evaluate_paths(frozen, xyz, stride=stride).time_s
                         - twin.time_s) / twin.time_s) > 1e-3


def test_refinement_interpolant_is_the_sample_rule_in_time_and_depth():
    """current_function of a forecast table: CasADi's values (Fortran order) equal
    CurrentField.sample in x, y, z, t, clamped beyond every axis."""
    from refine.interpolants import current_function

    grid = OccupancyGrid(np.ones((80, 100), bool), 12.0)
    for f in (_varying_field(grid), _varying_field(grid).at_depth(20.0)):
        c = current_function(f)
        rng = np.random.default_rng(5)
        xy = rng.uniform(-50, 1300, (60, 2))
        z = rng.uniform(-5, 120, 60)
        t = rng.uniform(-800, 4000, 60)
        got = np.array([np.asarray(c(xy[k], z[k], t[k])).ravel() for k in range(60)])
        np.testing.assert_allclose(got, f.sample(xy, z=z, t=t), rtol=0, atol=1e-12)


def _tidal_world(free=None, V=2.0):
    """A spatially uniform current turning with a 3 h tide, records every 300 s."""
    from engine.world import Vehicle

    free = np.ones((60, 60), bool) if free is None else free
    grid = OccupancyGrid(free, 20.0)
    nx, ny = CurrentField.zeros(grid).shape
    times = np.arange(0.0, 4 * 3600.0 + 1, 300.0)
    w = 2 * np.pi / (3 * 3600.0)
    u = np.broadcast_to((0.1 + 0.9 * np.cos(w * times))[:, None, None, None],
                        (times.size, 1, nx, ny))
    v = np.broadcast_to((0.7 * np.sin(w * times))[:, None, None, None], u.shape)
    base = CurrentField.zeros(grid)
    f = CurrentField.from_table(base.x0, base.y0, base.dx, base.dy, u, v, times, [0.0])
    return World(grid, f, ObstacleTracks.empty(), Vehicle(speed_mps=V))


def test_time_dependent_dijkstra_is_the_fixed_point_of_its_edge_times():
    """The label-setting search gives the earliest arrivals that a label-correcting
    relaxation to convergence (Bellman-Ford on tau_e(t)) gives: exact for FIFO times."""
    from engine.reference import ReferencePlanner

    free = np.ones((60, 60), bool)
    free[20:40, 25:30] = False  # an island to go around
    rp = ReferencePlanner(_tidal_world(free), method="lattice", n_directions=16)
    res = rp.plan([100.0, 100.0, 5.0], [1100.0, 1050.0, 5.0])
    assert res.stats["time_dependent"]["records"] > 1
    fg = rp._full_graph()
    dist, _ = rp._fine_search(fg, np.array([100.0, 100.0]))
    # Bellman-Ford on the same edges and times
    times = np.array([t for t, _ in rp._layers])
    tails = np.repeat(np.arange(fg.n), np.diff(fg.csr.indptr))
    heads = fg.csr.indices
    W = fg.layer_w
    best = np.full(fg.n + 1, np.inf)
    s_cells, s_t = rp._link(np.array([100.0, 100.0]), outgoing=True)
    s_nodes = fg.ids[s_cells]
    np.minimum.at(best, s_nodes[s_nodes >= 0], s_t[s_nodes >= 0])
    for _ in range(400):
        a = best[tails]
        ok = np.isfinite(a)
        tau = np.array([np.interp(a[e], times, W[e]) if ok[e] else np.inf
                        for e in range(tails.size)])
        new = best.copy()
        np.minimum.at(new, heads, a + tau)
        if np.array_equal(new, best):
            break
        best = new
    np.testing.assert_allclose(dist[:fg.n], best[:fg.n], rtol=1e-12, atol=1e-9)


def test_time_dependent_reference_beats_the_frozen_one_in_a_tide():
    from engine.evaluate import evaluate_path
    from engine.reference import ReferencePlanner

    world = _tidal_world()
    start, goal = np.array([60.0, 60.0, 5.0]), np.array([1150.0, 1100.0, 5.0])
    td = ReferencePlanner(world).plan(start, goal)
    frozen_world = World(world.grid, world.current.at(0.0), world.obstacles, world.vehicle)
    fr = ReferencePlanner(frozen_world).plan(start, goal)
    flown = evaluate_path(world, fr.xyz if fr.xyz.shape[0] > 2 else fr.xyz).time_s
    assert td.time_s <= flown * (1 + 1e-9)
    # and it is the time the evaluator gives its route in the true world
    assert td.time_s == pytest.approx(evaluate_path(world, td.xyz).time_s, rel=1e-12)


def test_moving_obstacles_drift_in_the_time_varying_current():
    """A drifting obstacle in a spatially uniform current that reverses at t = 100 s
    goes out and comes back (Heun steps on the current at each step's time)."""
    from engine.obstacles import MovingObstacle, build_tracks

    grid = OccupancyGrid(np.ones((50, 50), bool), 20.0)
    nx, ny = CurrentField.zeros(grid).shape
    times = np.array([0.0, 100.0, 100.0 + 1e-6, 1e4])
    u = np.zeros((4, 1, nx, ny))
    u[:2], u[2:] = 0.5, -0.5
    base = CurrentField.zeros(grid)
    f = CurrentField.from_table(base.x0, base.y0, base.dx, base.dy, u, np.zeros_like(u),
                                times, [0.0])
    tr = build_tracks([], [MovingObstacle(500.0, 500.0, 20.0, (0.0, 0.0), growth=0.0)], f,
                      200.0, dt_s=10.0)
    x = tr.center[0, :, 0]
    assert x[10] == pytest.approx(550.0, abs=1e-9)  # 0.5 m/s for 100 s
    # Heun's step 100 -> 110 s averages +0.5 and -0.5 (net 0); then 9 steps back at 0.5
    assert x[11] == pytest.approx(550.0, abs=1e-9)
    assert x[20] == pytest.approx(505.0, abs=1e-9)
    # a steady field's drift is what it was (t is not read)
    still = build_tracks([], [MovingObstacle(500.0, 500.0, 20.0, (0.0, 0.0), growth=0.0)],
                         f.at(0.0), 200.0, dt_s=10.0)
    assert still.center[0, 20, 0] == pytest.approx(600.0, abs=1e-9)
