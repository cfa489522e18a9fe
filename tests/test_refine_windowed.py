"""Windowed refinement (refine/windowed.py): long paths are refined window by window on one
B-spline, the whole path is judged again, the result does not depend on how busy the
machine is, and DE's path is kept (with the reason) when the refined one is no good."""

import multiprocessing as mp
import time
from dataclasses import replace as dataclasses_replace

import numpy as np
import pytest

from engine.bspline import clamped_basis, clamped_knots
from engine.current import CurrentField, LambVortex
from engine.evaluate import densify, evaluate_path
from engine.mission import WAYPOINT_SPACING_M
from engine.obstacles import MovingObstacle, ObstacleTracks, build_tracks
from engine.world import Vehicle, World
from maps.grid import OccupancyGrid
from refine.nlp import FEASIBILITY_TOL, HARD_CONSTRAINTS, RefineMargins, Refiner
from refine.windowed import (PathRefiner, WindowedRefiner, WindowSettings, _basis,
                             _shifted_world, refit_nested, route_ctrl)

VEH = Vehicle()  # 3 m/s, 10 deg/s, 10 m safety distance
# small windows keep the tests quick; the defaults are for real charts
SMALL = WindowSettings(free=8, step=4, span_safety=4.0, samples=37)

ISLANDS = ((600.0, 280.0), (1400.0, 330.0), (2200.0, 270.0))  # (y east, x north) centres


def _strip():
    """A 3 km x 600 m strip of water (x north 0-600, y east 0-3000), three islands of
    100 x 100 m on the middle line."""
    free = np.ones((60, 300), bool)
    for yc, xc in ISLANDS:
        r0 = 60 - int((xc + 50) / 10)
        c0 = int((yc - 50) / 10)
        free[r0:r0 + 10, c0:c0 + 10] = False
    return OccupancyGrid(free, 10.0)


def _route(n=1500):
    """A route from (300, 50) to (300, 2950) bending north of every island (clear of them
    by > 60 m), as a dense polyline."""
    y = np.linspace(50.0, 2950.0, n)
    x = 300.0 + sum(170.0 * np.exp(-((y - yc) / 260.0) ** 2) for yc, _ in ISLANDS)
    return np.column_stack([x, y, np.full(n, 10.0)])


def _worst(viol):
    return max(viol.get(k, 0.0) for k in HARD_CONSTRAINTS)


@pytest.fixture(scope="module")
def strip_world():
    grid = _strip()
    current = CurrentField.from_vortices([LambVortex(150.0, 1000.0, 900.0, 200.0)], grid)
    return World(grid, current, ObstacleTracks.empty(), VEH)


@pytest.fixture(scope="module")
def long_result(strip_world):
    ctrl = route_ctrl(_route(), 150.0)
    refiner = PathRefiner(strip_world, windows=SMALL)
    return ctrl, refiner, refiner.solve(ctrl)


# --- the global spline ----------------------------------------------------------------
def test_nested_refit_reproduces_de_spline():
    rng = np.random.default_rng(3)
    ctrl = np.vstack([[0, 0, 5], rng.uniform(0, 900, (5, 3)), [1000, 1000, 20]])
    new = refit_nested(ctrl, 4, 40)
    spans = new.shape[0] - 3
    assert spans >= 40 and spans % 4 == 0  # DE's 4 spans, nested
    assert np.array_equal(new[0], ctrl[0]) and np.array_equal(new[-1], ctrl[-1])
    assert np.allclose(clamped_basis(new.shape[0], 777) @ new,
                       clamped_basis(ctrl.shape[0], 777) @ ctrl, atol=1e-7)


def test_route_ctrl_follows_the_route():
    route = _route()
    ctrl = route_ctrl(route, 100.0)
    assert np.array_equal(ctrl[0], route[0]) and np.array_equal(ctrl[-1], route[-1])
    xyz = clamped_basis(ctrl.shape[0], 3000) @ ctrl
    # every route point has a spline point within 1 m
    d = np.min(np.linalg.norm(route[::10, None, :2] - xyz[None, :, :2], axis=2), axis=1)
    assert d.max() < 1.0


# --- refinement -------------------------------------------------------------------------
def test_long_path_goes_to_windows_short_one_to_the_whole_program(strip_world):
    refiner = PathRefiner(strip_world, windows=SMALL)
    assert refiner.uses_windows(route_ctrl(_route(), 150.0))
    short = np.array([[300.0, 50, 10], [300, 300, 10], [310, 600, 10], [300, 900, 10.0]])
    assert not refiner.uses_windows(short)  # 0.9 km: samples 6 m apart in one program


def test_windows_refine_a_long_path_and_the_whole_path_is_judged(strip_world, long_result):
    ctrl, refiner, r = long_result
    assert r.success, r.message
    assert "windows" in r.message
    windows = {e["window"] for e in r.rounds_log}
    assert len(windows) >= 10  # the path is cut into many windows
    # the returned path re-judged here, as the front door does: densified, whole
    ev = evaluate_path(strip_world, densify(r.xyz, WAYPOINT_SPACING_M))
    assert _worst(ev.max_violation) <= FEASIBILITY_TOL
    if _worst(r.max_violation_before) <= FEASIBILITY_TOL:
        assert r.time_after_s <= r.time_before_s * (1 + 1e-9)
    assert r.time_after_s < r.time_before_s  # it did improve the route
    assert np.allclose(r.ctrl[0], ctrl[0]) and np.allclose(r.ctrl[-1], ctrl[-1])
    # one clamped spline: the returned samples lie on r.ctrl's spline (so the joints
    # between windows are as smooth as the spline: C2 for cubic)
    assert np.allclose(evaluate_path(strip_world, r.xyz).time_s, r.time_after_s)
    # every window not kept unsolved (cannot gain) was solved at least once
    solved = {e["window"] for e in r.rounds_log if e.get("status") != "skipped_stationary"}
    assert r.iterations > 0 and r.rounds >= len(solved) > 0


def test_no_time_limit_and_the_same_result_on_a_busy_machine(strip_world, long_result):
    """Work bounded by iterations only: no CPU- or wall-time option anywhere, and the
    same path gives byte-identical results with the machine kept busy."""
    ctrl, refiner, r = long_result
    for opts in (Refiner.default_ipopt_options(), refiner.windowed.ipopt_options,
                 refiner.whole.ipopt_options):
        assert not any("time" in k for k in opts), opts  # max_cpu_time, max_wall_time
        assert opts["max_iter"] > 0
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    busy = [ctx.Process(target=_spin, args=(stop,), daemon=True) for _ in range(2)]
    for p in busy:
        p.start()
    try:
        time.sleep(0.5)
        again = PathRefiner(strip_world, windows=SMALL).solve(ctrl)  # a fresh program
    finally:
        stop.set()
        for p in busy:
            p.join(timeout=10)
    assert again.success == r.success and again.iterations == r.iterations
    assert np.array_equal(again.ctrl, r.ctrl) and np.array_equal(again.xyz, r.xyz)
    assert again.time_after_s == r.time_after_s


def _spin(stop):
    x = 0
    while not stop.is_set():
        for _ in range(10000):
            x += 1


def test_moving_obstacle_is_avoided_at_the_time_of_passage():
    """A moving obstacle crosses the route where the vehicle passes it, ~900 s in: the
    windows see it at their entry time and the refined path clears it."""
    grid = _strip()
    world0 = World(grid, CurrentField.zeros(grid), ObstacleTracks.empty(), VEH)
    route = _route()
    ev = evaluate_path(world0, route)
    k = int(np.searchsorted(np.asarray(ev.t), 600.0))
    x, y = route[k, :2]
    # it moves north at 0.3 m/s and sits on the route at t = 600 s
    obs = MovingObstacle(x - 0.3 * 600.0, y, 25.0, (0.3, 0.0), drifts_with_current=False)
    tracks = build_tracks([], [obs], CurrentField.zeros(grid), 2000.0)
    world = World(grid, CurrentField.zeros(grid), tracks, VEH)
    ctrl = route_ctrl(route, 150.0)
    r = PathRefiner(world, windows=SMALL).solve(ctrl)
    assert r.max_violation_before["obstacle"] > 1.0  # the route runs into it
    assert r.success, r.message
    ev = evaluate_path(world, densify(r.xyz, WAYPOINT_SPACING_M))
    assert ev.obstacle_max_violation.max() == 0.0 and _worst(ev.max_violation) <= 1e-6


def test_shifted_world_sees_the_tracks_later():
    grid = _strip()
    obs = MovingObstacle(100.0, 100.0, 20.0, (0.5, 0.2), drifts_with_current=False)
    tracks = build_tracks([], [obs], CurrentField.zeros(grid), 1000.0)
    world = World(grid, CurrentField.zeros(grid), tracks, VEH)
    t0 = 3 * tracks.dt_s
    shifted = _shifted_world(world, t0).obstacles
    t = tracks.dt_s * np.arange(tracks.n_t - 3)
    for a, b in zip(shifted.at(t), tracks.at(t + t0)):
        assert np.allclose(a, b)
    assert _shifted_world(world, 0.0) is world


def test_unrepairable_long_path_keeps_de_with_the_reason():
    """A wall of land closes the strip: no path exists, so the refined one cannot be
    feasible and DE's path comes back unchanged with why."""
    grid = _strip()
    free = grid.free.copy()
    free[:, 150:153] = False
    grid = OccupancyGrid(free, 10.0)
    world = World(grid, CurrentField.zeros(grid), ObstacleTracks.empty(), VEH)
    y = np.linspace(50.0, 2950.0, 400)
    route = np.column_stack([np.full_like(y, 300.0), y, np.full_like(y, 10.0)])
    ctrl = route_ctrl(route, 150.0)
    refiner = PathRefiner(world, windows=SMALL)
    assert refiner.uses_windows(ctrl)
    r = refiner.solve(ctrl)
    assert not r.success
    assert np.array_equal(r.ctrl, ctrl)
    assert "DE's path kept" in r.message and "violates" in r.message
    assert evaluate_path(world, r.xyz).time_s == pytest.approx(r.time_before_s)


def test_window_settings_are_checked():
    with pytest.raises(ValueError):
        WindowSettings(free=4, step=5)
    with pytest.raises(ValueError):
        WindowSettings(samples=4)


def test_windows_cover_every_free_control_point(strip_world):
    ctrl = WindowedRefiner(strip_world, windows=SMALL).global_ctrl(route_ctrl(_route(), 150.0))
    wins = WindowedRefiner(strip_world, windows=SMALL)._windows(ctrl)
    covered = np.zeros(ctrl.shape[0], bool)
    for w in wins:
        covered[w.first:w.first + SMALL.free] = True
        knots = clamped_knots(ctrl.shape[0], 4)
        assert w.u[0] <= knots[w.first] and w.u[-1] >= knots[w.first + SMALL.free + 3]
    assert covered[1:-1].all() and not covered[0] and not covered[-1]


def test_a_spline_that_stands_still_is_refined_around(strip_world):
    """Coincident control points (a DE polygon can have them) make windows whose samples
    sit on top of each other: those windows keep their points, the rest are refined."""
    ctrl = route_ctrl(_route(), 150.0)
    ctrl = np.vstack([ctrl[:10], np.repeat(ctrl[10:11], 12, axis=0), ctrl[11:]])
    r = WindowedRefiner(strip_world, windows=SMALL).solve(ctrl)
    assert any(e["status"] == "degenerate_window" for e in r.rounds_log)
    assert np.all(np.isfinite(r.xyz))
    if not r.success:
        assert "DE's path kept" in r.message and np.array_equal(r.ctrl, ctrl)


def test_a_path_deep_in_land_is_kept_at_once():
    """A route through the middle of a 600 m island: 310 m into land, far beyond what
    windows moving their points 40 m each can repair: DE's path, the reason, no solve."""
    free = np.ones((60, 300), bool)
    free[:, 120:180] = False
    grid = OccupancyGrid(free, 10.0)
    world = World(grid, CurrentField.zeros(grid), ObstacleTracks.empty(), VEH)
    y = np.linspace(50.0, 2950.0, 400)
    ctrl = route_ctrl(np.column_stack([np.full_like(y, 300.0), y, np.full_like(y, 10.0)]),
                      150.0)
    r = WindowedRefiner(world, windows=SMALL).solve(ctrl)
    assert not r.success and r.iterations == 0 and np.array_equal(r.ctrl, ctrl)
    assert "into land" in r.message and "DE's path kept" in r.message


def test_the_refinement_aims_inside_the_hard_limits_so_rounded_exports_keep_them(strip_world):
    """A path refined onto a limit would fail the export's check once its waypoints are
    rounded to the millimetre (2 m legs: ~0.03 deg of pitch); the refinement's world has
    its limits moved inside by EXPORT_HEADROOM, the surge limits excepted (the vehicle
    flies at V = surge_max), and the whole-path and windowed programs both use it."""
    import math

    from refine.windowed import EXPORT_HEADROOM, with_headroom

    veh = strip_world.vehicle
    inner = with_headroom(strip_world).vehicle
    assert inner.pitch_max_rad == pytest.approx(veh.pitch_max_rad - math.radians(0.1))
    assert inner.depth_max_m < veh.depth_max_m and inner.depth_min_m > veh.depth_min_m
    assert inner.yaw_rate_max_rad_s < veh.yaw_rate_max_rad_s
    assert inner.sway_max_mps < veh.sway_max_mps
    assert inner.safety_distance_m > veh.safety_distance_m
    assert (inner.surge_max_mps, inner.surge_min_mps) == (veh.surge_max_mps, veh.surge_min_mps)
    assert "surge_max_mps" not in EXPORT_HEADROOM
    # 0.1 deg covers a millimetre of rounding at each end of a 1.9 m leg
    assert math.degrees(math.atan(0.002 / 1.9)) < 0.1
    r = PathRefiner(strip_world, order=4)
    for world in (r.world, r.whole.world, r.windowed.world):
        assert world.vehicle == inner


# --- what makes the windows fast (refinefast) ------------------------------------------
def _still_world():
    grid = _strip()
    return World(grid, CurrentField.zeros(grid), ObstacleTracks.empty(), VEH)


def _straight(bump_m=0.0, n=600):
    """A straight route 100 m north of the islands' line (clear of them by > 130 m), with
    a smooth sideways bump of ``bump_m`` centred at y = 1500 m."""
    y = np.linspace(50.0, 2950.0, n)
    x = 100.0 + bump_m * np.exp(-((y - 1500.0) / 120.0) ** 2)
    return np.column_stack([x, y, np.full(n, 10.0)])


def test_a_window_that_cannot_gain_keeps_its_points_bit_for_bit_without_a_solve():
    """A straight path in still water is optimal: every window is feasible and its
    predicted gain ~0, so no window is solved and the spline comes back unchanged."""
    world = _still_world()
    settings = dataclasses_replace(SMALL, step=SMALL.free)
    refiner = WindowedRefiner(world, windows=settings)
    ctrl = route_ctrl(_straight(), 150.0)
    r = refiner.solve(ctrl)
    assert r.success, r.message
    assert r.iterations == 0 and r.rounds == 0
    assert all(e["status"] == "skipped_stationary" for e in r.rounds_log)
    assert "kept unsolved (cannot gain)" in r.message
    assert np.array_equal(r.ctrl, refiner.global_ctrl(ctrl))


def test_the_predicted_gain_is_what_a_solve_finds_and_no_less():
    """A 12 m sideways bump in still water: the windows on the bump are predicted to
    gain about what their solve then gains (and never less); the windows away from it
    are skipped and keep their points bit for bit; the bump is smoothed out."""
    world = _still_world()
    # the bump's windows gain 1e-4 to 1e-3 of their time: below the default threshold
    # (1e-3, which keeps the whole bump), so the rule is tested at 1e-4
    settings = dataclasses_replace(SMALL, step=SMALL.free, skip_gain_rel=1e-4)
    ctrl = route_ctrl(_straight(12.0), 150.0)
    solved = WindowedRefiner(world, windows=dataclasses_replace(settings, skip_gain_rel=0.0))
    solved.build()
    g = solved.global_ctrl(ctrl)
    knots = clamped_knots(g.shape[0], 4)
    _, u_fine, _, ev = solved._judge(g)
    checked = 0
    for win in solved._windows(g):
        B = _basis(win.u, knots, 4, win.cols)
        ctrl_w = g[np.clip(win.cols, 0, g.shape[0] - 1)]
        t_entry = float(np.interp(win.u[0], u_fine, np.asarray(ev.t)))
        t_seg = t_entry + np.asarray(evaluate_path(world, B @ ctrl_w).t)[:-1]
        predicted = solved.predicted_gain(ctrl_w, B, t_seg)
        _, info = solved._solve_window(g, win, t_entry, 1, [])
        assert info["feasible_before"]
        gain = info["time_before_s"] - info["time_after_s"]
        assert gain <= 1.05 * predicted + 1e-6, (win.first, gain, predicted)
        if predicted > 1e-3:  # on the bump: the model is local and good
            assert gain >= 0.5 * predicted, (win.first, gain, predicted)
            checked += 1
    assert checked >= 1
    fast = WindowedRefiner(world, windows=settings)
    r = fast.solve(ctrl)
    assert r.success, r.message
    skipped = [e["window"] for e in r.rounds_log if e["status"] == "skipped_stationary"]
    solved_w = {e["window"] for e in r.rounds_log} - set(skipped)
    assert skipped and solved_w
    for first in skipped:  # windows do not overlap (step = free)
        sl = slice(first, first + settings.free)
        assert np.array_equal(r.ctrl[sl], g[sl])
    assert r.time_after_s < r.time_before_s - 1e-3  # it gained
    xyz = clamped_basis(r.ctrl.shape[0], 3000) @ r.ctrl
    # the bump shrinks (one sweep of windows that do not overlap: the windows either
    # side of a joint each move it only partly there)
    assert np.abs(xyz[:, 0] - 100.0).max() < 10.0


def test_window_settings_check_the_skip_fraction():
    with pytest.raises(ValueError):
        WindowSettings(skip_gain_rel=-1e-4)
    assert WindowSettings().skip_gain_rel > 0


def test_windows_far_from_obstacles_use_the_program_without_obstacle_rows():
    """One static obstacle near y = 1500: windows there get the program with obstacle
    rows, windows 1 km away the one without; the refined path clears the obstacle."""
    from engine.obstacles import StaticObstacle

    grid = _strip()
    obs = StaticObstacle(100.0, 1500.0, 30.0, 0.0)
    tracks = build_tracks([obs], [], CurrentField.zeros(grid), 2000.0)
    world = World(grid, CurrentField.zeros(grid), tracks, VEH)
    refiner = WindowedRefiner(world, windows=SMALL)
    assert refiner.program.n_layers == 1 and refiner.program_clear.n_layers == 0
    near = _straight()[(np.abs(_straight()[:, 1] - 1500.0) < 200.0)]
    far = _straight()[(np.abs(_straight()[:, 1] - 2500.0) < 200.0)]
    banded = refiner.basis_band.astype(float)  # a basis inside the band
    assert refiner._program_for(near, banded) is refiner.program
    assert refiner._program_for(far, banded) is refiner.program_clear
    r = PathRefiner(world, windows=SMALL).solve(route_ctrl(_straight(), 150.0))
    assert r.max_violation_before["obstacle"] > 1.0  # the straight route runs through it
    assert r.success, r.message
    ev = evaluate_path(world, densify(r.xyz, WAYPOINT_SPACING_M))
    assert _worst(ev.max_violation) <= FEASIBILITY_TOL


def test_track_circles_hold_a_moving_obstacle_at_every_time():
    from refine.windowed import _track_circles

    grid = _strip()
    obs = MovingObstacle(100.0, 100.0, 20.0, (0.5, 0.2), drifts_with_current=False)
    tracks = build_tracks([], [obs], CurrentField.zeros(grid), 1000.0)
    centre, reach = _track_circles(tracks)
    assert centre.shape[0] > 1 and reach.max() < 0.5 * np.hypot(500.0, 200.0)  # a chain
    c, rad = tracks.at(np.linspace(-50.0, 1200.0, 2001))  # between table times too
    # at every time some circle holds the obstacle
    held = np.linalg.norm(c[:, 0, None, :] - centre[None], axis=-1) + rad[:, 0, None] \
        <= reach[None] + 1e-9
    assert held.any(axis=1).all()
    one, _ = _track_circles(build_tracks([], [obs], CurrentField.zeros(grid), 0.0))
    assert one.shape == (1, 2)  # a single table time: one circle


def test_a_window_is_judged_on_the_whole_paths_samples_inside_it_too():
    """The whole path's verification samples inside a window count for it: a violation
    there is the window's, even where its own sampling misses it."""
    grid = _strip()
    free = grid.free.copy()
    free[:, 150:153] = False  # a 30 m wall across the strip at y = 1500-1530
    world = World(OccupancyGrid(free, 10.0), CurrentField.zeros(grid),
                  ObstacleTracks.empty(), VEH)
    refiner = WindowedRefiner(world, windows=SMALL)
    g = refiner.global_ctrl(route_ctrl(_straight(), 150.0))
    knots = clamped_knots(g.shape[0], 4)
    win = next(w for w in refiner._windows(g) if w.u_lo < 0.5 < w.u_hi)
    ctrl_w = g[np.clip(win.cols, 0, g.shape[0] - 1)]
    assert refiner._checker(win, knots, None, 0.0)(ctrl_w, {"land": 0.0}) == {"land": 0.0}
    u_check = np.linspace(win.u_lo, win.u_hi, 200)[1:-1]
    merged = refiner._checker(win, knots, u_check, 0.0)(ctrl_w, {"land": 0.0})
    assert merged["land"] > 10.0  # it crosses the wall: 10 m safety distance and more


# --- one thread for Ipopt's BLAS, rounds that stop when they stall -------------------
def test_ipopt_blas_runs_on_one_thread_during_a_solve_and_the_path_does_not_depend_on_it(
        strip_world, long_result, monkeypatch):
    """CasADi's own OpenBLAS (MUMPS's; threadpoolctl does not see it) is held to one
    thread while a path is refined and given back after; set to more threads outside,
    the refined path is byte for byte the one refined before."""
    from refine import nlp

    lib = nlp._casadi_openblas()
    if lib is None:
        pytest.skip("this CasADi has no OpenBLAS of its own")
    get, put = lib
    seen = []
    orig = nlp.Refiner._solve_round

    def spy(self, guess, state):
        seen.append(get())
        return orig(self, guess, state)

    monkeypatch.setattr(nlp.Refiner, "_solve_round", spy)
    ctrl, _, r = long_result
    before = get()
    put(3)
    try:
        again = PathRefiner(strip_world, windows=SMALL).solve(ctrl)
        assert get() == 3  # given back
    finally:
        put(before)
    assert seen and set(seen) == {1}
    assert np.array_equal(again.ctrl, r.ctrl) and again.time_after_s == r.time_after_s


def test_stalled_means_no_violation_shrank():
    from refine.windowed import _stalled

    assert not _stalled({"land": 0.5}, None)  # the first round
    assert _stalled({"land": 0.5}, {"land": 0.5})
    assert _stalled({"land": 0.6}, {"land": 0.5})
    assert _stalled({"land": 0.5, "yaw_rate": 0.01}, {"land": 0.5})  # a new one: no help
    assert not _stalled({"land": 0.4}, {"land": 0.5})
    assert not _stalled({"land": 0.5, "yaw_rate": 0.001}, {"land": 0.5, "yaw_rate": 0.01})
    assert not _stalled({"land": 0.5}, {"land": 0.5, "yaw_rate": 0.01})  # one went away


def test_a_window_stops_its_rounds_once_a_tightening_shrinks_no_violation(strip_world,
                                                                        monkeypatch):
    """A violation the window's points cannot reach (here one its checker always adds)
    gets two rounds, not max_rounds: the second shows the tightening did not help."""
    wr = WindowedRefiner(strip_world, windows=SMALL)
    wr.build()
    g = wr.global_ctrl(route_ctrl(_route(), 150.0))
    win = wr._windows(g)[1]

    def unreachable(*_args):
        return lambda ctrl_w, viol: {**viol, "land": max(viol.get("land", 0.0), 0.5)}

    monkeypatch.setattr(wr, "_checker", unreachable)
    log = []
    new, info = wr._solve_window(g, win, 0.0, 1, log, u_check=None)
    assert SMALL.max_rounds >= 3
    assert info["rounds"] == 2 and info["status"] in ("Solve_Succeeded",
                                                      "Solved_To_Acceptable_Level")
    assert log[-1]["stalled"] and log[-1]["violated"]["land"] == pytest.approx(0.5)
    assert "stalled" not in log[-2]


# --- times free of a lower bound; windows sampled when their stage starts -------------
def test_a_window_whose_first_samples_are_close_together_is_solved(strip_world):
    """A window's first samples a fraction of its mean spacing apart have normalised
    times below Ipopt's bound_push (0.01); with a lower bound 0 on them the push made
    three of them equal and the yaw-rate row divided by a zero time at Ipopt's first
    iterate (Invalid_Number_Detected: Stockholm's front door, window 169). The times
    after the first are free now (the time rows keep them increasing)."""
    settings = dataclasses_replace(SMALL, samples=91, skip_gain_rel=0.0)
    # the spacing rows' floor below the bunched samples' (0.25 of the mean spacing)
    refiner = WindowedRefiner(strip_world, windows=settings,
                              margins=RefineMargins(min_spacing_fraction=0.2))
    refiner.build()
    g = refiner.global_ctrl(route_ctrl(_route(), 150.0))
    win = refiner._windows(g)[3]
    u = win.u.copy()
    # the first three samples 1/4 of a spacing apart: times ~0.003, 0.006, 0.008
    u[1:4] = u[0] + (u[4] - u[0]) * np.array([0.0625, 0.125, 0.1875])
    bunched = dataclasses_replace(win, u=u)
    prog = refiner.program
    lbx, ubx = prog._bounds(g[win.first:win.first + settings.free])
    tau = slice(3 * settings.free + 3 * prog.n_samples, 3 * settings.free + 4 * prog.n_samples)
    assert lbx[tau][0] == ubx[tau][0] == 0.0 and np.all(np.isneginf(lbx[tau][1:]))
    log = []
    new, info = refiner._solve_window(g, bunched, 0.0, 1, log)
    assert info["status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level"), info
    assert info["iterations"] > 0 and new is not None and np.all(np.isfinite(new))


def test_a_stage_samples_its_windows_on_the_path_as_the_stage_starts(strip_world):
    """Red-black: the second stage's windows are sampled (equal arc length) on the path
    after the first stage's results are merged, not on the path at the sweep's start
    (their neighbours move the outer spans of their supports, and samples placed
    before bunch there)."""
    refiner = WindowedRefiner(strip_world, windows=SMALL, processes=1)
    seen = []
    orig = refiner._solve_window

    def spy(ctrl, win, *a, **k):
        seen.append((ctrl.copy(), win))
        return orig(ctrl, win, *a, **k)

    refiner._solve_window = spy
    ctrl = route_ctrl(_route(), 150.0)
    r = refiner.solve(ctrl)
    assert r.success, r.message
    at_start = {w.first: w.u for w in refiner._windows(refiner.global_ctrl(ctrl))}
    moved = 0
    for cur, win in seen:
        assert np.array_equal(win.u, refiner._windows(cur, [win.first])[0].u)
        moved += not np.array_equal(win.u, at_start.get(win.first, win.u))
    assert moved > 0  # some window's neighbours had moved before its stage


class _SolverSpy:
    """A window program's Ipopt solver that records each call's arguments and solution."""

    def __init__(self, solver):
        self.solver, self.calls = solver, []

    def __call__(self, **args):
        sol = self.solver(**args)
        self.calls.append((args, np.asarray(sol["x"]).ravel()))
        return sol

    def stats(self):
        return self.solver.stats()


def test_a_window_fixes_the_slack_of_every_land_row_that_is_off_at_zero(strip_world):
    """A land row that is off is the constant 1 whatever its slack, and the slack only
    costs: it is fixed at 0 (Ipopt then leaves it out of the program), and the slacks of
    the rows that are on stay free."""
    settings = dataclasses_replace(SMALL, skip_gain_rel=0.0)
    refiner = WindowedRefiner(strip_world, windows=settings, processes=1)
    refiner.build()
    prog = refiner.program
    spy = _SolverSpy(prog._program.solver)
    prog._program = dataclasses_replace(prog._program, solver=spy)
    r = refiner.solve(route_ctrl(_route(), 150.0))
    assert r.success, r.message
    S = prog.n_samples
    rounds = [e for e in r.rounds_log if "land_rows" in e]
    assert len(rounds) == len(spy.calls) > 0
    mixed = 0
    for (args, x), entry in zip(spy.calls, rounds):
        ub = np.asarray(args["ubx"]).ravel()[-S:]
        fixed = ub == 0.0
        assert int(fixed.sum()) == S - entry["land_rows"]
        assert np.all(np.isposinf(ub[~fixed]))
        assert np.all(x[-S:][fixed] == 0.0)
        mixed += 0 < entry["land_rows"] < S
    assert mixed > 0  # some window had land rows both on and off


def test_every_window_of_a_winding_path_fits_the_basis_band(strip_world):
    """The window programs' spline rows hold only the basis band's entries; every window
    of the strip's winding route (first, middle, last, and a later sweep's centred ones)
    has no nonzero outside it, and the band is much narrower than the window."""
    for settings in (SMALL, WindowSettings()):
        refiner = WindowedRefiner(strip_world, windows=settings)
        band = refiner.basis_band
        assert band.shape == (settings.samples, settings.free + 2 * (refiner.order + 1))
        assert band.sum(axis=1).max() <= refiner.order + 2 * 3
        g = refiner.global_ctrl(route_ctrl(_route(), 150.0))
        knots = clamped_knots(g.shape[0], refiner.order)
        n = g.shape[0]
        firsts = [w.first for w in refiner._windows(g)]
        centred = refiner._centred_firsts(g, np.linspace(0.05, 0.95, 7))
        wins = refiner._windows(g) + refiner._windows(g, centred)
        assert len(wins) > len(firsts) >= 3
        for win in wins:
            B = _basis(win.u, knots, refiner.order, win.cols)
            assert refiner.program.fits_basis(B), (settings, win.first, n)


def test_a_banded_window_program_solves_as_the_dense_one(strip_world):
    """The banded program (its basis parameter only the band's entries, column by
    column) and the dense one give the same window solve; a window whose basis is outside
    the band gets the dense program."""
    settings = dataclasses_replace(SMALL, skip_gain_rel=0.0)
    banded = WindowedRefiner(strip_world, windows=settings, processes=1)
    dense = WindowedRefiner(strip_world, windows=settings, processes=1)
    dense.program.fits_basis = lambda B: False  # every window outside the band
    g = banded.global_ctrl(route_ctrl(_route(), 150.0))
    win = banded._windows(g)[2]
    knots = clamped_knots(g.shape[0], banded.order)
    B = _basis(win.u, knots, banded.order, win.cols)
    assert banded._program_for(B @ g[np.clip(win.cols, 0, g.shape[0] - 1)], B) \
        is banded.program
    assert dense._program_for(B, B).basis_band is None
    new_b, info_b = banded._solve_window(g, win, 0.0, 1, [])
    new_d, info_d = dense._solve_window(g, win, 0.0, 1, [])
    assert info_b["status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level"), info_b
    assert info_b["iterations"] == info_d["iterations"] > 0
    assert new_b is not None and new_d is not None
    np.testing.assert_allclose(new_b, new_d, atol=1e-6)
    assert abs(info_b["time_after_s"] - info_d["time_after_s"]) < 1e-6
    with pytest.raises(ValueError, match="outside"):
        banded.program._basis_values(np.ones_like(B))


def test_a_basis_band_of_the_wrong_shape_is_refused(strip_world):
    from maps.errors import InputError

    prog = Refiner(strip_world, 10, 20, fixed_ends=2, basis_band=np.ones((19, 10), bool))
    with pytest.raises(InputError, match="basis_band"):
        prog.build(10, 20)


def test_a_window_kept_unsolved_builds_no_program_for_its_basis():
    """The program (banded or dense) is chosen only for a window that is solved: a
    window outside the band that cannot gain does not build the dense program (the
    default run's goal 1 has three such windows, all kept unsolved; building it cost
    ~0.4 s of CPU on the front door's critical path)."""
    world = _still_world()
    # one process: a worker would build its own copy, out of sight here
    refiner = WindowedRefiner(world, windows=dataclasses_replace(SMALL, step=SMALL.free),
                              processes=1)
    refiner.program.fits_basis = lambda B: False  # every window outside the band
    r = refiner.solve(route_ctrl(_straight(), 150.0))
    assert r.success and r.rounds == 0, r.message
    assert all(p._program is None for p in refiner._dense.values())
    # and a window that is solved builds it
    r = refiner.solve(route_ctrl(_straight(bump_m=40.0), 150.0))
    assert r.rounds > 0, r.message
    assert refiner._dense[refiner.program.n_layers]._program is not None
