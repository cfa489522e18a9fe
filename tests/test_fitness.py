import numpy as np
import pytest

from engine.bspline import clamped_basis
from engine.current import CurrentField, LambVortex
from engine.evaluate import evaluate_path
from engine.evaluate import evaluate_paths
from engine.fitness import (TaichiFitness, draw_static_radii, numpy_population_cost,
                            path_samples)
from engine.obstacles import MovingObstacle, StaticObstacle, build_tracks
from engine.world import World
from maps.grid import OccupancyGrid

START = np.array([60.0, 60.0, 5.0])
GOAL = np.array([850.0, 900.0, 25.0])


def _world(current=True, obstacles=True):
    free = np.ones((80, 100), bool)
    free[30:50, 60:72] = False  # an island
    free[:6, 70:] = False  # a strip of coast in the north-east
    grid = OccupancyGrid(free, 12.0)
    cur = (CurrentField.from_vortices([LambVortex(500, 300, 900, 150),
                                       LambVortex(200, 800, -700, 120)], grid)
           if current else CurrentField.zeros(grid))
    tracks = (build_tracks([StaticObstacle(700, 500, 40, 5), StaticObstacle(300, 900, 25, 3)],
                           [MovingObstacle(300, 700, 30, (0.5, 0.2)),
                            MovingObstacle(800, 200, 20, (-0.3, 0.6), growth=0.02)],
                           cur, 3000.0)
              if obstacles else None)
    if tracks is None:
        from engine.obstacles import ObstacleTracks
        tracks = ObstacleTracks.empty()
    return World(grid, cur, tracks)


def _population(rng, n=40):
    X = np.concatenate([rng.uniform(0, 960, (n, 5, 1)), rng.uniform(0, 1200, (n, 5, 1)),
                        rng.uniform(-5, 110, (n, 5, 1))], axis=2).reshape(n, 15)
    # members near the straight line (small penalties: the time term dominates)
    s = np.linspace(0.15, 0.85, 5)
    line = (START + s[:, None] * (GOAL - START)).reshape(-1)
    X[:8] = line + rng.normal(0, 15, (8, 15))
    X[8] = line
    return X


@pytest.fixture(scope="module")
def world():
    return _world()


@pytest.mark.parametrize("stride", [1, 3])
def test_batch_is_the_evaluator_per_path(world, stride):
    """evaluate_paths on a batch gives each path's evaluate_path numbers exactly."""
    rng = np.random.default_rng(0)
    X = _population(rng, 25)
    B = clamped_basis(7, 151)
    xyz = path_samples(X, START, GOAL, B)
    batch = evaluate_paths(world, xyz, stride=stride)
    for i in range(X.shape[0]):
        ev = evaluate_path(world, xyz[i], stride=stride)
        assert batch.cost[i] == ev.cost and batch.penalty[i] == ev.penalty
        assert batch.time_s[i] == ev.time_s and batch.n_hits[i] == ev.n_hits
        member = batch.member(i)
        assert member.max_violation == ev.max_violation and member.feasible == ev.feasible


@pytest.mark.parametrize("n_ctrl,stride", [(7, 1), (7, 4), (7, 3), (12, 2), (5, 4)])
def test_kernel_matches_evaluator(world, taichi_arch, n_ctrl, stride):
    rng = np.random.default_rng(1)
    X = _population(rng, 60)
    if n_ctrl != 7:  # a different control-point count: the same compiled kernel
        X = np.concatenate([rng.uniform(0, 960, (60, n_ctrl - 2, 1)),
                            rng.uniform(0, 1200, (60, n_ctrl - 2, 1)),
                            rng.uniform(-5, 110, (60, n_ctrl - 2, 1))], axis=2).reshape(60, -1)
    B = clamped_basis(n_ctrl, 181)
    fit = TaichiFitness(world, START, GOAL, B, stride=stride)
    out = fit.evaluate(X)
    xyz = path_samples(X, START, GOAL, B)
    evs = [evaluate_path(world, p, stride=stride) for p in xyz]
    costs = np.array([e.cost for e in evs])
    pens = np.array([e.penalty for e in evs])
    np.testing.assert_allclose(out["cost"], costs, rtol=1e-5)
    np.testing.assert_allclose(out["penalty"], pens, rtol=1e-5, atol=1e-6)
    # and the batched evaluator to rounding
    twin = evaluate_paths(world, xyz, stride=stride)
    np.testing.assert_allclose(out["cost"], twin.cost, rtol=1e-10)
    np.testing.assert_allclose(out["time_s"], twin.time_s, rtol=1e-12)
    np.testing.assert_array_equal(out["n_hits"], twin.n_hits)
    if n_ctrl == 7:  # the straight member over water has (almost) only its time
        assert out["penalty"][8] < 0.01 * out["cost"][8]
    assert fit.n_launches == 1


def test_kernel_still_water_time_is_length_over_speed(taichi_arch):
    w = _world(current=False, obstacles=False)
    B = clamped_basis(7, 120)
    X = _population(np.random.default_rng(2), 10)[:9]
    out = TaichiFitness(w, START, GOAL, B).evaluate(X)
    xyz = path_samples(X, START, GOAL, B)
    length = np.linalg.norm(np.diff(xyz, axis=1), axis=2).sum(axis=1)
    np.testing.assert_allclose(out["time_s"], length / w.vehicle.speed_mps, rtol=1e-12)


def test_redrawn_static_radii(world, taichi_arch):
    rng = np.random.default_rng(3)
    X = _population(rng, 20)
    B = clamped_basis(7, 100)
    radii = draw_static_radii(world.obstacles, np.random.default_rng(4))
    assert np.isnan(radii[2:]).all() and np.all(radii[:2] >= 0)
    radii[0] = 400.0  # a huge static obstacle: costs rise
    fit = TaichiFitness(world, START, GOAL, B)
    c_fixed, _ = fit(X)
    c_drawn, _ = fit(X, static_radii=radii)
    c_twin, _ = numpy_population_cost(world, START, GOAL, X, B, static_radii=radii)
    c_eval, _ = numpy_population_cost(world, START, GOAL, X, B, static_radii=radii,
                                      per_member=True)
    np.testing.assert_allclose(c_drawn, c_twin, rtol=1e-10)
    np.testing.assert_allclose(c_drawn, c_eval, rtol=1e-5)
    assert np.all(c_drawn >= c_fixed - 1e-9) and np.any(c_drawn > c_fixed + 1.0)


def test_kernel_serial_equals_parallel(world, taichi_arch):
    X = _population(np.random.default_rng(5), 30)
    B = clamped_basis(7, 64)
    a = TaichiFitness(world, START, GOAL, B, parallel=True).evaluate(X)
    b = TaichiFitness(world, START, GOAL, B, parallel=False).evaluate(X)
    np.testing.assert_allclose(a["cost"], b["cost"], rtol=1e-12)
    with pytest.raises(ValueError, match="population"):
        TaichiFitness(world, START, GOAL, B)(X[:, :12])


def test_auto_parallel_picks_by_population_size(world, taichi_arch, monkeypatch):
    """parallel=None: one thread for small populations, the threads for large ones (on
    the CPU backend), each kernel built on first use; the numbers do not change."""
    import engine.fitness as fitness_mod

    monkeypatch.setattr(fitness_mod, "AUTO_PARALLEL_WORK", 64 * 40)
    X = _population(np.random.default_rng(5), 60)
    B = clamped_basis(7, 64)
    fit = TaichiFitness(world, START, GOAL, B)
    assert fit.parallel is None and not fit.runs_parallel(30) and fit.runs_parallel(40)
    small = fit.evaluate(X[:30])
    assert fit._slots[30]["spread"] == 1
    big = fit.evaluate(X)
    assert fit._slots[60]["spread"] > 1
    ref = TaichiFitness(world, START, GOAL, B, parallel=False).evaluate(X)
    np.testing.assert_allclose(small["cost"], ref["cost"][:30], rtol=1e-12)
    np.testing.assert_allclose(big["cost"], ref["cost"], rtol=1e-12)
    assert TaichiFitness(world, START, GOAL, B, parallel=True).runs_parallel(1)


def test_fast_launch_matches_plain_kernel_call(world, taichi_arch):
    # the direct launch (buffers and launch context reused) gives the ordinary Taichi
    # call's numbers bit for bit, for new populations in the same buffers, other sizes,
    # redrawn radii, and non-contiguous input; results are fresh arrays
    B = clamped_basis(7, 64)
    fit = TaichiFitness(world, START, GOAL, B)
    rng = np.random.default_rng(11)
    radii = draw_static_radii(world.obstacles, np.random.default_rng(2))
    kept = []
    for n, sr in ((30, None), (30, None), (7, radii), (30, radii), (1, None)):
        X = _population(rng, max(n, 9))[:n]
        fit.fast_launch = True
        a = fit.evaluate(X, static_radii=sr)
        c_fast, p_fast = fit(np.asfortranarray(X), static_radii=sr)
        fit.fast_launch = False
        b = fit.evaluate(X, static_radii=sr)
        for k in ("cost", "penalty", "time_s", "n_hits"):
            np.testing.assert_array_equal(a[k], b[k])
        np.testing.assert_array_equal(c_fast, b["cost"])
        np.testing.assert_array_equal(p_fast, b["penalty"])
        kept.append((a["cost"], b["cost"].copy()))
    assert all(np.array_equal(x, y) for x, y in kept)  # not overwritten by later calls
    assert any(slot["launch"] for slot in fit._slots.values())  # the direct launch was used


def test_kernel_vertical_and_degenerate_segments(world, taichi_arch):
    # from the chart corner (x = y = z = 0, so B @ ctrl is exact): free points straight
    # below it (segments with no horizontal extent: the heading is carried, pitch is
    # 90 deg) and a member with every free point on it (zero-length segments)
    start = np.zeros(3)
    B = clamped_basis(7, 90)
    below = np.array([[0.0, 0.0, z] for z in (20.0, 40.0, 60.0, 80.0, 90.0)])
    X = np.stack([below.reshape(-1), np.zeros(15)])
    out = TaichiFitness(world, start, GOAL, B).evaluate(X)
    xyz = path_samples(X, start, GOAL, B)
    assert np.any(np.all(np.diff(xyz[0], axis=0)[:, :2] == 0, axis=1))
    assert np.any(np.all(np.diff(xyz[1], axis=0) == 0, axis=1))
    for i in range(2):
        ev = evaluate_path(world, xyz[i])
        assert out["cost"][i] == pytest.approx(ev.cost, rel=1e-9)
        assert out["n_hits"][i] == ev.n_hits


def test_banded_basis_is_exact_for_every_order(world, taichi_arch):
    """The kernel's basis rows hold every nonzero of the basis (orders 2-6, fewer control
    points than the order too), and the kernel agrees with the evaluator on each."""
    from engine.fitness import kernel_basis, sparse_basis

    for n_ctrl, n_s in ((7, 90), (12, 150), (4, 33)):
        B = clamped_basis(n_ctrl, n_s)
        first, w = sparse_basis(B)
        assert w.shape == (n_s, min(4, n_ctrl))
        dense = np.zeros_like(B)
        np.put_along_axis(dense, first[:, None] + np.arange(w.shape[1]), w, axis=1)
        np.testing.assert_array_equal(dense, B)  # the band holds every nonzero
    rng = np.random.default_rng(7)
    for n_ctrl, order in ((7, 2), (7, 3), (9, 5), (9, 6), (3, 4), (5, 4)):
        B = clamped_basis(n_ctrl, 97, order)
        first, rows, band = kernel_basis(B)
        dense = np.zeros_like(B)
        for k in range(rows.shape[1]):
            ok = first + k < n_ctrl
            dense[np.arange(97)[ok], (first + k)[ok]] += rows[ok, k]
        np.testing.assert_array_equal(dense, B)
        X = np.concatenate([rng.uniform(0, 960, (20, n_ctrl - 2, 1)),
                            rng.uniform(0, 1200, (20, n_ctrl - 2, 1)),
                            rng.uniform(0, 110, (20, n_ctrl - 2, 1))], axis=2).reshape(20, -1)
        out = TaichiFitness(world, START, GOAL, B, stride=4).evaluate(X)
        xyz = path_samples(X.reshape(20, n_ctrl - 2, 3), START, GOAL, B)
        twin = evaluate_paths(world, xyz, stride=4)
        np.testing.assert_allclose(out["cost"], twin.cost, rtol=1e-10)
        np.testing.assert_array_equal(out["n_hits"], twin.n_hits)


def test_skipped_lookups_match_on_a_steep_clearance_field(taichi_arch):
    # the kernel skips clearance and moving-obstacle lookups where a Lipschitz bound
    # from the last lookup rules out an excess; with a clearance field much steeper than
    # a distance field (and a fast obstacle) the bound must follow, so the costs still
    # match the twin
    from dataclasses import replace as dc_replace

    w = _world()
    g = w.grid
    steep = OccupancyGrid(g.free, g.meters_per_pixel, g.georef,
                          np.where(g.clearance_m > 0, 3.0 * g.clearance_m, g.clearance_m)
                          + 40.0 * np.sin(np.arange(g.shape[1]) / 2.0)[None, :])
    tracks = build_tracks([StaticObstacle(700, 500, 40, 5)],
                          [MovingObstacle(100, 100, 30, (2.5, 2.5), growth=0.05)],
                          w.current, 3000.0)
    ws = dc_replace(w, grid=steep, obstacles=tracks)
    X = _population(np.random.default_rng(9), 30)
    B = clamped_basis(7, 150)
    out = TaichiFitness(ws, START, GOAL, B).evaluate(X)
    twin = evaluate_paths(ws, path_samples(X, START, GOAL, B))
    np.testing.assert_allclose(out["cost"], twin.cost, rtol=1e-10)
    np.testing.assert_array_equal(out["n_hits"], twin.n_hits)
    assert np.any(twin.n_hits > 0)


def test_stride_times_the_chords_and_checks_every_sample(world):
    """With stride m the time is that of the polyline through every m-th sample, and the
    land, depth and obstacle terms are those of all samples at interpolated times."""
    from engine.evaluate import sample_times

    rng = np.random.default_rng(4)
    xyz = path_samples(_population(rng, 10), START, GOAL, clamped_basis(7, 121))[3]
    ev = evaluate_path(world, xyz, stride=4)
    coarse = evaluate_path(world, xyz[::4])
    assert ev.time_s == coarse.time_s
    np.testing.assert_array_equal(ev.dt, coarse.dt)
    np.testing.assert_array_equal(ev.t[::4], coarse.t)
    assert ev.excess["land"].shape == (121,) and ev.excess["sway"].shape == (30,)
    # in between, the time grows linearly along each chord
    np.testing.assert_allclose(ev.t[1:4], coarse.t[0] + coarse.dt[0] * np.array([1, 2, 3]) / 4)
    np.testing.assert_array_equal(sample_times(np.array([0.0, 2.0]), np.array([2.0]), 1),
                                  [0.0, 2.0])
    np.testing.assert_allclose(sample_times(np.array([[0.0, 2.0, 5.0]]),
                                            np.array([[2.0, 3.0]]), 2),
                               [[0.0, 1.0, 2.0, 3.5, 5.0]])
    with pytest.raises(ValueError, match="stride"):
        evaluate_path(world, xyz, stride=7)  # 120 segments are not a multiple of 7
    with pytest.raises(ValueError, match="stride"):
        TaichiFitness(world, START, GOAL, clamped_basis(7, 121), stride=7)


def test_chord_reach_bounds_every_sample_of_its_chord():
    """chord_reach_weights: every sample of chord c lies within sum_i W[c, i] |leg_i|_1 of
    the chord's first vertex (what lets the kernel skip a chord's inner samples)."""
    from engine.bspline import control_polygon
    from engine.fitness import chord_reach_weights

    rng = np.random.default_rng(7)
    for n_ctrl, S, m in ((7, 229, 4), (10, 121, 3), (5, 41, 8)):
        B = clamped_basis(n_ctrl, S)
        W = chord_reach_weights(B, m)
        assert W.shape == ((S - 1) // m, n_ctrl - 1) and np.all(W >= 0)
        for _ in range(20):
            ctrl = rng.normal(0, 500, (n_ctrl, 3))
            xyz = B @ ctrl
            legs = np.abs(np.diff(ctrl[:, :2], axis=0)).sum(axis=1)
            reach = W @ legs
            for c in range(W.shape[0]):
                seg = xyz[c * m: c * m + m + 1, :2]
                moved = np.abs(seg - seg[0]).sum(axis=1).max()
                assert moved <= reach[c] * (1 + 1e-12) + 1e-9
    # a straight, evenly spread polygon: the bound is not loose by much
    ctrl = np.linspace([0.0, 0.0, 10.0], [0.0, 600.0, 10.0], 7)
    B = clamped_basis(7, 61)
    W = chord_reach_weights(B, 4)
    xyz = B @ ctrl
    moved = np.abs(xyz[4::4, 1] - xyz[:-4:4, 1])
    assert np.all(W @ np.full(6, 100.0) <= 3.0 * moved + 1e-9)


def test_skipping_chords_keeps_the_numbers(world, taichi_arch):
    """Members in open water far from everything (their inner samples skipped) and members
    grazing land and obstacles give the evaluator's numbers for every stride."""
    rng = np.random.default_rng(11)
    X = _population(rng, 40)
    B = clamped_basis(7, 241)
    xyz = path_samples(X, START, GOAL, B)
    for m in (2, 4, 8):
        out = TaichiFitness(world, START, GOAL, B, stride=m).evaluate(X)
        ev = [evaluate_path(world, p, stride=m) for p in xyz]
        np.testing.assert_allclose(out["cost"], [e.cost for e in ev], rtol=1e-5)
        np.testing.assert_array_equal(out["n_hits"], [e.n_hits for e in ev])


def test_bound_stops_only_members_sure_to_exceed_it(world, taichi_arch):
    """With a bound a member either gets its exact numbers (cost <= bound, or it ran to
    the goal) or stops with a partial cost that is still above the bound."""
    rng = np.random.default_rng(21)
    X = _population(rng, 60)
    fit = TaichiFitness(world, START, GOAL, clamped_basis(7, 121), stride=4)
    full = fit.evaluate(X)
    assert full["complete"].all()
    # bounds around the true costs: some members below theirs, some far above
    bound = full["cost"] * rng.choice([0.3, 0.9, 0.999, 1.0, 1.5], X.shape[0])
    part = fit.evaluate(X, bound=bound)
    stopped = ~part["complete"]
    assert stopped.any() and (~stopped).any()
    assert np.all(part["cost"][stopped] > bound[stopped])
    assert np.all(part["cost"][stopped] < full["cost"][stopped])  # it did stop early
    for k in ("cost", "penalty", "time_s", "n_hits"):
        np.testing.assert_array_equal(part[k][~stopped], full[k][~stopped])
    # the comparison DE makes is the same either way
    np.testing.assert_array_equal(part["cost"] <= bound, full["cost"] <= bound)
    # no member at or under its bound ever stops; inf and NaN mean no bound
    assert part["complete"][full["cost"] <= bound].all()
    for b in (np.inf, np.full(X.shape[0], np.nan)):
        np.testing.assert_array_equal(fit(X, bound=b)[0], full["cost"])
    with pytest.raises(ValueError, match="bound"):
        fit(X, bound=np.ones(3))


def test_stride_still_sees_a_hairpin_inside_a_chord(world, taichi_arch):
    """A turn between two timed vertices (here a back-and-forth inside chord 0) shows as
    a yaw-rate excess with stride 4, though the chords themselves run straight; the
    kernel and the twin agree with the evaluator on it."""
    x = np.array([0.0, 10.0, 20.0, 12.0, 40.0, 50.0, 60.0, 70.0, 80.0])
    xyz = np.stack([START[0] + x, np.full(9, START[1]), np.full(9, 20.0)], axis=1)
    ev = evaluate_path(world, xyz, stride=4)
    assert ev.excess["yaw_rate"].shape == (7,)
    assert ev.excess["yaw_rate"][[1, 2]].min() > 0  # samples 2 and 3 turn round
    assert evaluate_path(world, xyz[::4]).excess["yaw_rate"].max() == 0.0  # chords: straight
    # a genome whose spline folds back on itself between vertices
    B = clamped_basis(7, 41)
    rng = np.random.default_rng(3)
    X = _population(rng, 12)
    X[0] = np.ravel([[START[0] + 300, START[1], 20], [START[0] + 320, START[1], 20],
                     [START[0] + 200, START[1] + 5, 20], [START[0] + 400, START[1] + 5, 20],
                     [GOAL[0], GOAL[1], 20]])
    paths = path_samples(X, START, GOAL, B)
    evs = [evaluate_path(world, p, stride=4) for p in paths]
    assert evs[0].excess["yaw_rate"].max() > 0
    out = TaichiFitness(world, START, GOAL, B, stride=4).evaluate(X)
    np.testing.assert_allclose(out["cost"], [e.cost for e in evs], rtol=1e-5)
    twin = evaluate_paths(world, paths, stride=4)
    np.testing.assert_allclose(twin.cost, [e.cost for e in evs], rtol=1e-9)


def test_one_compiled_kernel_serves_every_size_and_world(world, taichi_arch):
    """Other sample counts, control-point counts, strides, goals, obstacle sets and charts
    use the kernel already compiled: no second compile in the process."""
    from dataclasses import replace as dc_replace

    from engine.kernel import population_cost_kernel
    from engine.obstacles import ObstacleTracks

    kernel = population_cost_kernel()
    X7 = _population(np.random.default_rng(1), 12)
    TaichiFitness(world, START, GOAL, clamped_basis(7, 121), stride=4)(X7)
    compiled = set(kernel._primal.compiled_kernels)
    other = _world(current=False)
    small = OccupancyGrid(np.ones((40, 50), bool), 25.0)
    worlds = (world, dc_replace(world, obstacles=ObstacleTracks.empty()), other,
              World(small, CurrentField.uniform(0.3, -0.2, small), ObstacleTracks.empty()))
    for w in worlds:
        for n_ctrl, S, m in ((7, 61, 4), (9, 301, 3), (5, 41, 1)):
            X = np.random.default_rng(S).uniform(0, 900, (12, 3 * (n_ctrl - 2)))
            TaichiFitness(w, START, GOAL - 10.0, clamped_basis(n_ctrl, S), stride=m)(X)
    assert set(kernel._primal.compiled_kernels) == compiled


def test_device_arrays_and_new_ends_give_the_same_numbers(world, taichi_arch):
    """The world in Taichi ndarrays (as on a GPU) gives the NumPy-pointer numbers; moving
    the end points of a built fitness equals building one for them."""
    X = _population(np.random.default_rng(4), 30)
    B = clamped_basis(7, 121)
    a = TaichiFitness(world, START, GOAL, B, stride=4).evaluate(X)
    b = TaichiFitness(world, START, GOAL, B, stride=4, device_arrays=True).evaluate(X)
    for k in ("cost", "penalty", "time_s", "n_hits"):
        np.testing.assert_array_equal(a[k], b[k])
    goal2 = np.array([700.0, 1000.0, 30.0])
    moved = TaichiFitness(world, START, GOAL, B, stride=4)
    moved(X)
    moved.set_endpoints(START, goal2)
    fresh = TaichiFitness(world, START, goal2, B, stride=4)
    np.testing.assert_array_equal(moved(X)[0], fresh(X)[0])
    # new obstacle tables (another count and length) in a built fitness: its numbers
    tracks = build_tracks([StaticObstacle(400, 600, 50, 4)],
                          [MovingObstacle(200, 300, 30, (0.4, 0.4)),
                           MovingObstacle(600, 900, 20, (-0.2, 0.3)),
                           MovingObstacle(500, 500, 25, (0.0, -0.5), growth=0.01)],
                          world.current, 1800.0)
    moved.set_obstacles(tracks)
    from dataclasses import replace as dc_replace

    direct = TaichiFitness(dc_replace(world, obstacles=tracks), START, goal2, B, stride=4)
    np.testing.assert_array_equal(moved(X)[0], direct(X)[0])
    twin = evaluate_paths(dc_replace(world, obstacles=tracks),
                          path_samples(X, START, goal2, B), stride=4)
    np.testing.assert_allclose(moved(X)[0], twin.cost, rtol=1e-10)


class _Recorder:
    """A TaichiFitness seen through the search: counts calls and early stops; with
    ``bounded=False`` it does not take a bound (the DE then evaluates every trial fully)."""

    def __init__(self, fit, bounded):
        self.fit, self.takes_bound = fit, bounded
        self.calls = self.bounded_calls = self.stopped = 0

    def __call__(self, X, static_radii=None, bound=None):
        self.calls += 1
        self.bounded_calls += bound is not None
        out = self.fit.evaluate(X, static_radii, bound=bound)
        self.stopped += int((~out["complete"]).sum())
        return out["cost"], out["penalty"]


def test_search_with_the_parents_bound_is_the_search_without_it(world, taichi_arch):
    """The planner's DE (engine.planner._search) gives its parents' costs as bounds, so
    that a losing trial stops early; nothing it returns may depend on that: the same best,
    the same final population and costs, the same histories (best and median, cost and
    penalty) as the search that evaluates every trial to the goal."""
    from engine.planner import _search, search_bounds
    from engine.world import PlannerSettings

    rng = np.random.default_rng(5)
    n_free = 7
    s = np.linspace(0.1, 0.9, n_free)
    line = (START + s[:, None] * (GOAL - START)).reshape(-1)
    members = line + rng.normal(0, 20, (4, 3 * n_free))  # seeds near the straight line
    settings = PlannerSettings(population=24, iterations=30, seed=3)
    bounds = search_bounds(world, n_free)
    fit = TaichiFitness(world, START, GOAL, clamped_basis(n_free + 2, 121), stride=4)
    got = {}
    for bounded in (True, False):
        rec = _Recorder(fit, bounded)
        got[bounded] = (_search(rec, bounds, settings, members, None, world.obstacles), rec)
    (a, rec_a), (b, rec_b) = got[True], got[False]
    # the bounded search did use its bounds, and they stopped trials; the other did not
    assert rec_a.bounded_calls == settings.iterations and rec_a.stopped > 0
    assert rec_b.bounded_calls == 0 and rec_b.stopped == 0
    assert a.history_best_cost[-1] < a.history_best_cost[0]  # it improved on its seeds
    for name in ("x", "population", "population_cost", "history_best_cost",
                 "history_best_penalty", "history_median_cost", "history_median_penalty"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.fun, a.penalty, a.nit, a.nfev, a.message) == (b.fun, b.penalty, b.nit, b.nfev,
                                                           b.message)
