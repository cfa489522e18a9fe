"""The reference planner's fast paths give the same numbers as the model they replace.

The DE seeds from the reference routes, so a speed-up of the reference stage must leave
every route array-equal: here against the straightforward formulas (copied from the
planner before the speed-ups, on the model's own lookups ``grid.clearance_at`` and
``CurrentField.sample``), and against routes recorded on main (63dd62d) for a bench chart.
"""

from pathlib import Path

import numpy as np
import pytest

from engine.current import CurrentField, LambVortex
from engine.kinematics import UNFLYABLE_SPEED_FRACTION, ground_speed
from engine.obstacles import ObstacleTracks, StaticObstacle, build_tracks
from engine.reference import ReferencePlanner, _segment_circle_clear
from engine.world import Vehicle, World
from maps.grid import OccupancyGrid

SCALE = Path(__file__).parent / "data" / "scale"


def _world(free, current=None, obstacles=None, res=10.0, **veh):
    grid = OccupancyGrid(free, res)
    return World(grid, current(grid) if callable(current) else CurrentField.zeros(grid),
                 obstacles or ObstacleTracks.empty(), Vehicle(**veh))


def _segments_model(rp, a, b, min_clearance):
    """``ReferencePlanner._segments`` as it was (every cut point checked, the model's
    lookups, ``ground_speed`` on (m, 3) arrays)."""
    w = rp.world
    m = a.shape[0]
    d = b - a
    L = np.hypot(d[:, 0], d[:, 1])
    n_sub = np.maximum(1, np.ceil(L / rp.step - 1e-12).astype(np.int64))
    mc = np.broadcast_to(np.asarray(min_clearance, float), (m,))
    t = np.full(m, np.inf)
    clear = np.zeros(m, dtype=bool)
    for i in range(m):
        pts = a[i] + (np.arange(n_sub[i] + 1) / n_sub[i])[:, None] * d[i]
        if not np.all(w.grid.clearance_at(pts) >= mc[i]):
            continue
        if not _segment_circle_clear(a[i:i + 1], b[i:i + 1], rp._obs_c, rp._obs_r)[0]:
            continue
        mid = a[i] + ((np.arange(n_sub[i]) + 0.5) / n_sub[i])[:, None] * d[i]
        e = d[i] / L[i] if L[i] > 0 else np.zeros(2)
        s, fly = ground_speed(np.array([e[0], e[1], 0.0]), w.current.sample(mid), rp.V)
        if not fly.all():
            continue
        clear[i] = True
        parts = np.bincount(np.zeros(n_sub[i], np.int64), weights=(L[i] / n_sub[i]) / s)
        t[i] = parts[0]
    return t, clear


def _mixed_world():
    """Two islands, a static obstacle and a vortex faster than the vehicle in its core
    (unflyable parts)."""
    free = np.ones((90, 77), bool)
    free[20:40, 25:45] = False
    free[60:64, 10:60] = False
    obs = build_tracks([StaticObstacle(650.0, 600.0, 40.0, 10.0)], [], None, 10.0)

    def vortex(grid):
        return CurrentField.from_vortices([LambVortex(300.0, 550.0, 9000.0, 60.0)], grid)

    return _world(free, vortex, obs)


def test_segments_are_the_models_numbers():
    """_segments (coarse-to-fine cut points, flat-gather lookups, per-segment directions, the
    forward speed alone) gives every segment's clearness and time exactly as the model."""
    w = _mixed_world()
    rp = ReferencePlanner(w)
    assert w.current.max_speed > rp.V  # some parts are unflyable
    rng = np.random.default_rng(11)
    a = rng.uniform(-5.0, 905.0, (600, 2))
    ang = rng.uniform(0.0, 2 * np.pi, 600)
    length = np.concatenate([rng.uniform(0.0, 60.0, 300), rng.uniform(60.0, 500.0, 300)])
    b = a + length[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    b[:5] = a[:5]  # zero length
    thr = np.where(rng.random(600) < 0.3, rng.uniform(0.0, 10.0, 600), rp.d_safe)
    t, clear = rp._segments(a, b, thr)
    t_ref, clear_ref = _segments_model(rp, a, b, thr)
    assert clear.any() and (~clear).any()
    np.testing.assert_array_equal(clear, clear_ref)
    np.testing.assert_array_equal(t, t_ref)


def test_forward_speed_is_ground_speed():
    from engine.reference import _speeds_forward

    rng = np.random.default_rng(5)
    ang = rng.uniform(0, 2 * np.pi, 4000)
    cu, cv = rng.normal(0, 2.0, 4000), rng.normal(0, 2.0, 4000)
    s, ok = _speeds_forward(np.cos(ang), np.sin(ang), cu, cv, 3.0)
    e = np.stack([np.cos(ang), np.sin(ang), np.zeros(4000)], axis=-1)
    ref, rok = ground_speed(e, np.stack([cu, cv], axis=-1), 3.0)
    assert (~rok).any()
    np.testing.assert_array_equal(s, ref)
    np.testing.assert_array_equal(ok, rok)
    np.testing.assert_array_equal(s[~ok], UNFLYABLE_SPEED_FRACTION * 3.0)


def test_lookups_at_the_chart_edges_and_beyond():
    w = _mixed_world()
    rp = ReferencePlanner(w)
    H, W = w.grid.shape
    x = np.concatenate([np.linspace(-30.0, H * 10.0 + 30.0, 97), [0.0, 5.0, H * 10.0 - 5.0]])
    y = np.concatenate([np.linspace(-30.0, W * 10.0 + 30.0, 89), [0.0, 5.0, W * 10.0 - 5.0]])
    xy = np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1).reshape(-1, 2)
    np.testing.assert_array_equal(rp._clearance_at(xy), w.grid.clearance_at(xy))
    np.testing.assert_array_equal(rp._sample(xy), w.current.sample(xy))


def test_coarse_representatives_are_the_models():
    """The coarse pieces' representative cells: the clearest cell (capped at a block
    more than the safety distance), then the one nearest the block's centre."""
    w = _mixed_world()
    rp = ReferencePlanner(w, coarse_cell_px=5)
    cg = rp._coarse_graph()
    H, W, f = rp.H, rp.W, cg.f
    cells = np.flatnonzero(rp.mask)
    ci, cj = cells // W, cells % W
    off = 0.5 * (f - 1)
    score = (np.minimum(rp._clr_flat[cells], rp.d_safe + f * rp.res)
             - 1e-3 * rp.res * ((ci % f - off) ** 2 + (cj % f - off) ** 2))
    lab = cg.lab[cells]
    for k in range(cg.n):
        mine = lab == k + 1
        best = score[mine].max()
        assert cg.rep_cell[k] == cells[mine][np.flatnonzero(score[mine] == best)[0]]


def test_bench_chart_routes_are_mains():
    """portland_500 (a chart the speed-ups were not tuned on): the main reference route
    and every alternative (the DE's seeds) array-equal to those main (63dd62d) gave,
    recorded in tests/data/scale/portland_500_references.npz. A change of the routes on
    purpose re-records the file (and says by how much the seeds moved)."""
    from engine.mission import _references, _world as mission_world
    from engine.scenario import load_scenario, scenario_grid

    sc = load_scenario(SCALE / "portland_500.json")
    resolved, world = mission_world(sc, scenario_grid(sc))
    s = resolved.scenario
    (ref,) = _references(world, np.asarray(s.start, float), [np.asarray(s.goals[0], float)])
    want = np.load(SCALE / "portland_500_references.npz")
    np.testing.assert_array_equal(ref.waypoints, want["goal1_main_waypoints"])
    np.testing.assert_array_equal(ref.xyz, want["goal1_main_xyz"])
    alts = ref.stats["alternatives"]
    assert len(alts) == sum(k.startswith("goal1_alt") for k in want.files)
    for j, xyz in enumerate(alts, start=1):
        np.testing.assert_array_equal(xyz, want[f"goal1_alt{j}_xyz"])
    np.testing.assert_array_equal(
        np.array([ref.time_s] + list(ref.stats["alternative_times_s"])), want["goal1_times_s"])


def test_fine_graph_edges_near_obstacles_are_the_segment_tests():
    """Every lattice edge between two nodes is in the fine graph exactly when its segment
    keeps off every static obstacle (open water, no current: nothing else removes it);
    the obstacles' close nodes are found once per graph, not per move."""
    obs = build_tracks([StaticObstacle(200.0, 230.0, 45.0, 10.0),
                        StaticObstacle(420.0, 180.0, 25.0, 10.0),
                        StaticObstacle(300.0, 460.0, 60.0, 10.0)], [], None, 10.0)
    w = _world(np.ones((55, 60), bool), obstacles=obs)
    rp = ReferencePlanner(w)
    H, W = rp.H, rp.W
    for moves in (None, [(1, 0), (0, 1), (2, 1), (1, -3)]):
        g = rp._fine_graph(rp.mask, moves)
        got = set(zip(*(g.cells[x] for x in g.csr.nonzero())))
        want, blocked = set(), 0
        cells = np.flatnonzero(rp.mask)
        I, J = cells // W, cells % W
        for di, dj in (rp.moves if moves is None else moves):
            ok = (I + di < H) & (J + dj >= 0) & (J + dj < W)
            a, b = cells[ok], cells[ok] + di * W + dj
            ok = rp.mask.reshape(-1)[b]
            a, b = a[ok], b[ok]
            pa, pb = rp._cell_xy(a), rp._cell_xy(b)
            clear = _segment_circle_clear(pa, pb, rp._obs_c, rp._obs_r)
            blocked += int((~clear).sum())
            want |= set(zip(a[clear].tolist(), b[clear].tolist()))
            want |= set(zip(b[clear].tolist(), a[clear].tolist()))
        assert blocked > 0
        assert got == want


def test_polish_with_kept_segments_is_the_polish():
    """The polish that reuses a corner's segments to an unmoved neighbour moves every
    corner exactly as the polish that checked them all, around an island in a vortex:
    tests/data/polish_island_vortex.npz holds that polish's corners, recorded with
    63dd62d's ``ReferencePlanner._polish`` on this world (a polish that never
    invalidated its kept segments would move them differently)."""
    from engine.evaluate import densify

    free = np.ones((100, 120), bool)
    free[30:70, 40:80] = False

    def vortex(grid):
        return CurrentField.from_vortices([LambVortex(500.0, 250.0, 2500.0, 150.0)], grid)

    rp = ReferencePlanner(_world(free, vortex))
    route = np.array([[480.0, 100.0], [800.0, 380.0], [790.0, 830.0], [520.0, 1100.0]])
    corners = densify(np.column_stack([route, np.zeros(4)]), rp.INSERT_M)[:, :2]
    rec = np.load(Path(__file__).parent / "data" / "polish_island_vortex.npz")
    np.testing.assert_array_equal(corners, rec["corners"])
    got = rp._polish(corners)
    want = rec["polished"]
    assert np.abs(got - corners).max() > 0  # the polish moved corners
    np.testing.assert_array_equal(got, want)
