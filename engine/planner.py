"""The DE path planner: a B-spline from ``start`` to ``goal`` searched with the paper's DE.

:func:`plan_path` runs the search in stages: check the end points and settings; size the
search to its seed routes (:func:`seed_sampling`: samples along the longest route, within
a budget; :func:`seeded_control_points`: each route cleared off the shore, control points
where it winds); build the population fitness (:func:`make_fitness`: the Taichi kernel of
``engine.kernel``, no compile); fit each route once and repair it where it breaks a
constraint (:func:`repair_seed`); fill the population with the seeds and a cloud around
them (:func:`seeded_population`); run :func:`engine.de.minimize_de`; judge the best path
densified to :data:`DENSE_STEP_M` with ``engine.evaluate.evaluate_path`` in the true
world (:func:`_checked_best`) and report what the search gained on its seeds
(:func:`seed_report`).

Contracts:

* genome: the free control points flattened ``[x1, y1, z1, ...]`` (NED metres), x in
  [0, chart height], y in [0, chart width], z in [depth_min, depth_max]
  (:func:`search_bounds`);
* samples: parameter-uniform with finer ends (:func:`search_parameters`),
  :func:`search_n_samples` -- the safety distance apart along
  a path :func:`sample_detour` times the start-goal distance, rounded up so that the
  timed-chord stride divides the steps;
* search world: the fitness scores paths in :func:`search_world`, the world with the
  safety distance and every obstacle radius grown by :func:`search_margin_m` (the
  sample spacing / sqrt 2, so that a path clear at its samples is clear between them);
  ``PlanResult.evaluation`` judges the best path in the true world;
* static radius modes (``settings.static_radius_mode``): "fixed" judges static obstacles
  by radius + k sigma; "redraw" draws nominal + N(0, sigma) each generation and scores
  parents and trials under the same draw (docs/model.md);
* reproducibility: the search's only randomness is ``numpy.random.default_rng(
  settings.seed)``; the same settings give the same path.

Design notes and measurements (sample density, margins, seeding) are in docs/model.md and
docs/performance.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from engine.bspline import (basis_at, clamped_basis, control_polygon, effective_order, fit_free_ctrl,
                            n_samples_for, spline_at, spline_at_fast, spline_samples)
from engine.de import DEResult, minimize_de
from engine.fitness import TaichiFitness, draw_static_radii
from engine.safety import check_endpoints
from maps.errors import InputError

DENSE_STEP_M = 2.0
"""Spacing of the final check of the best path (m)."""

SAMPLE_DETOUR = 1.5
"""Samples per path, unseeded search: the safety distance apart along a path
``SAMPLE_DETOUR`` times the start-goal distance (:func:`engine.bspline.n_samples_for`).
An unseeded search's parameter-uniform samples spread unevenly where its first members
wander; 1.0 let moving obstacles slip between samples (docs/model.md)."""

SAMPLE_DETOUR_SEEDED = 1.0
"""The same, for a search seeded from a route (its fit spreads the control points along
the route)."""

ROUTE_TOLERANCE = 2.0
"""``auto_control_points``: the seed's spline fit must follow its route within this many
safety distances (:func:`control_points_for_route`)."""

SAMPLE_BUDGET = 4097
"""The most samples per path a seeded search scores (:func:`seed_sampling`): with the
population, a bound on the fitness' cost per generation."""

SEED_CLOUD = 0.1
"""The spread of a seeded population around its seeds, in safety distances
(:func:`seeded_population`)."""

FULL_REPAIR_MAX_DIM = 60
"""Seeds with genomes up to this long are repaired on every component (the repair also
shortens them); longer ones only where they break a constraint."""

END_STEPS = 2
"""The search samples each end step of a path this many times the stride more finely
(:func:`search_parameters`)."""

CHECK_TRIES = 8
"""Members of the final population judged at the 2 m check, cheapest first, before the
repaired seeds are (:func:`plan_path`, when DE's best breaks a hard limit there)."""

CHECK_SLOWER = 0.02
"""A fallback for DE's best at the 2 m check may take at most this fraction more time."""

MAX_FREE_CONTROL_POINTS = 400
"""The most free control points a route seed raises the search to (genome 3x that)."""

SEED_TOLERANCE = 2.0
"""``auto_control_points`` for the search's seeds: each cleared route is followed within
this many safety distances (:func:`seeded_control_points`; the same as
:data:`ROUTE_TOLERANCE`). On the bench charts 1.0 and 2.0 end equally near the lattice
optimum (2.0's fits may dip ~4 m into the safety distance at 24 km, which the repair and
the search remove), 2.0 with about half the control points; on the default run 2.0 is
0.3 % faster (1099.3 s against 1102.5 s, goal 1); 0.5 doubled the control points for
0.1 %."""

LIPSCHITZ = float(np.sqrt(2.0))
"""Bound on how fast clearance falls along a path, m per m (docs/model.md: the bilinear
interpolant has |d/dx|, |d/dy| <= 1)."""


@dataclass(frozen=True, eq=False)
class PlanResult:
    """A DE plan.

    Attributes:
        ctrl: (n_ctrl, 3) control polygon, start and goal included.
        xyz: (n_samples, 3) the spline samples the search scored.
        dense_xyz: (M, 3) the spline sampled at <= 2 m (what ``evaluation`` judges).
        evaluation: ``engine.evaluate.PathEvaluation`` of ``dense_xyz`` in the true world.
        de: the search's :class:`engine.de.DEResult` (per-generation history included;
            its costs are the search world's).
        timings_s: wall-clock seconds: "setup" (seeding, fitness, seed repair),
            "search", "check", "total".
        n_samples: samples per path during the search.
        seed: the seed of the search's Generator.
        margin_m: the search margin (m) the fitness used (0 for a plain fitness).
        stride: samples per timed chord during the search.
        seeds: :func:`seed_report` (None for an unseeded search).
    """

    ctrl: np.ndarray
    xyz: np.ndarray
    dense_xyz: np.ndarray
    evaluation: object
    de: DEResult
    timings_s: dict = field(default_factory=dict)
    n_samples: int = 0
    seed: int = 0
    margin_m: float = 0.0
    stride: int = 1
    seeds: dict | None = None


def search_bounds(world, n_free: int) -> np.ndarray:
    """(3 n_free, 2) bounds of the genome: the chart's extent and the depth limits."""
    xm, ym = world.grid.extent_m
    v = world.vehicle
    one = np.array([[0.0, xm], [0.0, ym], [v.depth_min_m, v.depth_max_m]])
    return np.tile(one, (n_free, 1))


def _ensure_taichi():
    from engine.backend import init_taichi

    try:
        init_taichi("cpu")
    except RuntimeError:  # already initialised on another backend: use that one
        pass


def surely_parallel(scenario) -> bool:
    """Whether the search of some goal of ``scenario`` (engine.scenario.Scenario) will
    run its population over the threads (``TaichiFitness.runs_parallel``, the default
    rule), told before the chart is loaded: a GPU always; on the CPU, when the population
    times the fewest samples any of its searches can have (one per safety distance along
    the straight start-goal line, :func:`engine.bspline.n_samples_for` with no detour)
    reaches ``engine.fitness.AUTO_PARALLEL_WORK``. False where the positions are not NED
    metres yet (latitude/longitude) or Taichi is not started."""
    from engine.backend import current_arch
    from engine.fitness import AUTO_PARALLEL_WORK

    try:
        arch = current_arch()
        start = np.asarray(scenario.start, dtype=float).reshape(3)
        goals = [np.asarray(g, dtype=float).reshape(3) for g in scenario.goals]
    except (TypeError, ValueError, RuntimeError):
        return False
    if arch != "cpu":
        return True
    d_safe = float(scenario.vehicle.safety_distance_m)
    fewest = max(n_samples_for(start, g, d_safe, detour=1.0) for g in goals)
    return int(scenario.planner.population) * fewest >= AUTO_PARALLEL_WORK


def prepare_search(scenario) -> bool:
    """Load now what :func:`plan_path` will need for ``scenario``, for a caller that
    would otherwise wait (``engine.mission`` while its helper loads the chart): SciPy's
    B-spline module (the seeds' fits, :func:`route_deviation_m`) and, where the search
    will surely use it (:func:`surely_parallel`), the kernel's parallel form
    (``engine.kernel.warm_up(serial=False)``; Taichi must be started), which otherwise
    loads on the search's first launch (0.35-0.75 s at 24 km). Returns whether that
    form was loaded. Nothing it does changes a result."""
    import scipy.interpolate  # noqa: F401 - engine.bspline.spline_at_fast

    if not surely_parallel(scenario):
        return False
    from engine.kernel import warm_up

    warm_up(serial=False)
    return True


def check_settings(settings) -> None:
    """InputError naming the setting where ``settings`` (PlannerSettings) cannot be
    searched with."""
    mode = settings.static_radius_mode
    if mode not in ("fixed", "redraw"):
        raise InputError(f"planner static_radius_mode must be 'fixed' or 'redraw', got {mode!r}")
    if int(settings.control_points) < 1:
        raise InputError(f"planner control_points must be >= 1, got {settings.control_points}")
    if int(settings.time_stride) < 1:
        raise InputError(f"planner time_stride must be >= 1, got {settings.time_stride}")


def end_samples(n_samples: int, stride: int = 1) -> int:
    """How many of ``n_samples`` :func:`search_parameters` puts inside the first and the
    last step (each): ``END_STEPS`` x ``stride``, when the path has samples to spare
    (at least 8 uniform steps left), else 0."""
    e = END_STEPS * max(int(stride), 1)
    return e if int(n_samples) - 2 * e >= 9 else 0


def search_parameters(n_samples: int, stride: int = 1) -> np.ndarray:
    """The spline parameters of the search's samples, (n_samples,) in [0, 1]: uniform,
    except that the first and the last step each hold :func:`end_samples` more,
    evenly. A clamped spline bends hardest at its ends when its first or last free
    control point closes on the end point (a hook shorter than a sample step, which the
    2 m check sees and uniform samples did not); ends sampled this finely show it to
    the search. ``n_samples - 1`` stays a multiple of ``stride``."""
    n = int(n_samples)
    e = end_samples(n, stride)
    if e == 0:
        return np.linspace(0.0, 1.0, n)
    u = np.linspace(0.0, 1.0, n - 2 * e)
    head = np.linspace(0.0, u[1], e + 2)[1:-1]
    tail = np.linspace(u[-2], 1.0, e + 2)[1:-1]
    return np.concatenate([u[:1], head, u[1:-1], tail, u[-1:]])


def search_margin_m(start, goal, n_samples: int, detour: float = SAMPLE_DETOUR) -> float:
    """Margin added to the safety distance and to every obstacle radius while searching:
    ``spacing / sqrt(2)``, the spacing that of ``n_samples`` samples along a path
    ``detour`` times the start-goal distance.

    Between two samples ``D`` apart, no point is more than ``D / 2`` from a sample, and
    clearance falls by at most sqrt(2) m per metre (docs/model.md), the distance to an
    obstacle's edge by at most 1 m per metre (plus its own motion, well under 0.4 of the
    vehicle's ground speed here): samples kept ``D / sqrt(2)`` beyond a limit keep the
    chord between them within it. Without a margin the optimum is tangent to land or an
    obstacle at the samples and nibbles a few centimetres between them. Where a path is
    longer than ``detour`` times the distance its samples are further apart; the final
    2 m check (``PlanResult.evaluation``) judges it in the true world.
    """
    d = float(np.linalg.norm(np.asarray(goal, float) - np.asarray(start, float)))
    return float(detour) * d / max(int(n_samples) - 1, 1) / LIPSCHITZ


def current_gradient_bound(current) -> float:
    """A bound G (1/s) on how fast the sampled current changes: |c(p) - c(q)| <= G |p - q|
    for the bilinear field (the largest node differences per metre along each axis)."""
    def axis(f, h, ax):
        return float(np.abs(np.diff(f, axis=ax)).max(initial=0.0)) / h

    # every time and depth of a forecast (CurrentField.table)
    _, _, u, v = current.table if hasattr(current, "table") else (
        None, None, current.u_north, current.v_east)
    gu = np.hypot(axis(u, current.dx, -2), axis(u, current.dy, -1))
    gv = np.hypot(axis(v, current.dx, -2), axis(v, current.dy, -1))
    g = float(np.hypot(gu, gv))
    drift = getattr(current, "drifting", None)
    if drift is not None:  # a Lamb vortex's gradient peaks at its core: G / (2 pi d^2)
        g += float(np.sum(np.abs(drift[:, 2]) / (2.0 * np.pi * drift[:, 3] ** 2))) * 1.01
    return g


def sway_margin_mps(world, spacing_m: float) -> float:
    """How much the search lowers the sway limit: G x spacing / 2
    (:func:`current_gradient_bound`), the most the current (so the sway, |c x heading|,
    for one heading) can differ between a segment's midpoint, where the model samples it,
    and any point of the segment; at most a quarter of the limit. The curve's turning
    between samples is not covered: the final 2 m check still judges the path."""
    g = current_gradient_bound(world.current) * 0.5 * float(spacing_m)
    return float(min(g, 0.25 * world.vehicle.sway_max_mps))


def search_world(world, margin_m: float, sway_margin: float = 0.0):
    """The world the search scores paths in: safety distance and obstacle radii
    (table and nominal) grown by ``margin_m``, the sway limit lowered by ``sway_margin``
    (m/s). The final check uses the true world."""
    from dataclasses import replace

    from engine.obstacles import ObstacleTracks

    if margin_m <= 0 and sway_margin <= 0:
        return world
    veh = replace(world.vehicle, safety_distance_m=world.vehicle.safety_distance_m + margin_m,
                  sway_max_mps=max(world.vehicle.sway_max_mps - sway_margin, 0.0))
    obs = world.obstacles
    if obs.n_obs:
        obs = ObstacleTracks(obs.dt_s, obs.center, obs.radius + margin_m, obs.is_static,
                             obs.nominal_radius + margin_m, obs.sigma)
    return replace(world, vehicle=veh, obstacles=obs)


def search_n_samples(world, start, goal, detour: float = SAMPLE_DETOUR,
                     stride: int = 1) -> int:
    """Samples per path during the search: the safety distance apart along a path
    ``detour`` times the start-goal distance (at least 32), rounded up so that
    ``stride`` divides the number of steps (:func:`aligned_samples`), plus the end
    samples (:func:`with_end_samples`)."""
    n = n_samples_for(start, goal, world.vehicle.safety_distance_m, detour=detour)
    return with_end_samples(aligned_samples(n, stride), stride)


def with_end_samples(n_uniform: int, stride: int = 1) -> int:
    """The sample count whose uniform part (:func:`search_parameters`) is
    ``n_uniform``: that plus 2 :func:`end_samples`."""
    e = END_STEPS * max(int(stride), 1)
    return int(n_uniform) + (2 * e if int(n_uniform) >= 9 else 0)


def aligned_samples(n: int, stride: int) -> int:
    """The least count >= ``n`` whose ``n - 1`` steps ``stride`` divides."""
    m = max(int(stride), 1)
    return 1 + m * -(-(max(int(n), 2) - 1) // m)


def sample_detour(settings) -> float:
    """The detour the sample count assumes: :data:`SAMPLE_DETOUR_SEEDED` when the search
    is seeded from the reference route, else :data:`SAMPLE_DETOUR`."""
    return SAMPLE_DETOUR_SEEDED if settings.seed_from_reference else SAMPLE_DETOUR


def make_fitness(world, start, goal, settings, n_samples: int | None = None, *,
                 margin_m: float | None = None, detour: float | None = None,
                 sway_margin: bool = False, kind: str = "taichi"):
    """The population fitness :func:`plan_path` would build: a
    ``engine.fitness.TaichiFitness`` (``kind="numpy"``: the same numbers from
    ``engine.fitness.NumpyFitness``, the baseline). Building one compiles nothing (the
    kernel is compiled once per process); reuse it for several plans of one
    world/start/goal/settings to skip its NumPy setup too.

    It scores paths in :func:`search_world` (margin default :func:`search_margin_m`);
    ``fitness.world`` is that world, ``fitness.margin_m`` the margin. ``n_samples``
    defaults to :func:`search_n_samples` (``detour``, default :func:`sample_detour`, sets
    both). ``sway_margin``: also lower the sway limit by :func:`sway_margin_mps` (off by
    default; docs/model.md).

    Raises InputError for a stride < 1 or a sample count whose steps it does not divide.
    """
    from engine.fitness import NumpyFitness

    n_ctrl = int(settings.control_points) + 2
    stride = int(settings.time_stride)
    if stride < 1:
        raise InputError(f"planner time_stride must be >= 1, got {settings.time_stride}")
    if detour is None:
        detour = sample_detour(settings)
    if n_samples is None:
        n_samples = search_n_samples(world, start, goal, detour, stride)
    elif (int(n_samples) - 1) % stride:
        raise InputError(f"n_samples - 1 = {int(n_samples) - 1} must be a multiple of "
                         f"planner time_stride {stride} (try {aligned_samples(n_samples, stride)})")
    if margin_m is None:
        margin_m = search_margin_m(start, goal, n_samples - 2 * end_samples(n_samples, stride),
                                   detour)
    basis = basis_at(search_parameters(n_samples, stride), n_ctrl, settings.spline_order)
    # the sample spacing margin_m stands for, times the samples per timed chord
    sway = sway_margin_mps(world, stride * LIPSCHITZ * margin_m) if sway_margin else 0.0
    sworld = search_world(world, margin_m, sway)
    if kind == "numpy":
        fit = NumpyFitness(sworld, start, goal, basis, stride=stride)
    elif kind == "taichi":
        _ensure_taichi()
        fit = TaichiFitness(sworld, start, goal, basis, stride=stride)
    else:
        raise ValueError(f"fitness kind must be 'taichi' or 'numpy', got {kind!r}")
    fit.margin_m = float(margin_m)
    return fit


def dense_samples(ctrl, order: int, step_m: float = DENSE_STEP_M, *,
                  evaluate: Callable | None = None) -> np.ndarray:
    """The spline of ``ctrl`` sampled at (nearly) equal arc length, no gap above
    ``step_m``: (M, 3), the end points included.

    Parameter-uniform samples crowd where the curve slows (control points bunched by the
    search), down to centimetres apart; a waypoint list of such legs turns millimetre
    rounding (an export's lat/lon) into degrees of heading, and the yaw-rate check fails on
    what is a smooth path. So the arc length is tabulated on a parameter-uniform sampling
    four times finer than the control polygon needs and the samples are placed by it.

    ``evaluate(u, ctrl, order) -> (m, 3)``: the spline evaluator (default
    ``engine.bspline.spline_at``; :func:`route_deviation_m` passes SciPy's, the same
    points to ~1e-12 m, several times faster)."""
    spline_at_ = spline_at if evaluate is None else evaluate
    ctrl = np.asarray(ctrl, float)
    poly = np.linalg.norm(np.diff(ctrl, axis=0), axis=1).sum()  # >= the curve's length
    n_fine = max(4 * int(np.ceil(poly / step_m)) + 1, 2)
    u = np.linspace(0.0, 1.0, n_fine)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(
        np.diff(spline_at_(u, ctrl, order), axis=0), axis=1))])
    if arc[-1] <= 0.0:
        return spline_at_(np.array([0.0, 1.0]), ctrl, order)
    n = max(int(np.ceil(arc[-1] / (0.95 * step_m))), 1) + 1
    for _ in range(6):
        xyz = spline_at_(np.interp(np.linspace(0.0, arc[-1], n), arc, u), ctrl, order)
        gap = np.linalg.norm(np.diff(xyz, axis=0), axis=1).max()
        if gap <= step_m:
            return xyz
        n = int(np.ceil(n * gap / step_m * 1.05)) + 1
    return xyz


def route_deviation_m(route, start, goal, n_free: int, order: int = 4,
                      step_m: float = DENSE_STEP_M, free=None, sampled=None,
                      bound: float | None = None) -> float:
    """How far the least-squares spline fit of ``n_free`` free control points strays from
    a route: the horizontal Hausdorff distance (m) between the route and the fitted
    curve, both sampled every ``step_m``. ``free``: the fit, if already made;
    ``sampled``: the route's :func:`route_samples` for ``step_m``, if already made.

    ``bound``: where some point of the curve is further than ``bound`` from the route,
    such a distance is returned without the rest (every eighth curve point is measured
    first, then the others; a lower bound of the deviation, above ``bound``: enough to
    tell that the fit is not within it).
    The curve is sampled with :func:`engine.bspline.spline_at_fast` (SciPy's evaluator:
    the same points to ~1e-12 m)."""
    from scipy.spatial import cKDTree

    route = np.asarray(route, dtype=float)
    if free is None:
        free = fit_free_ctrl(route, start, goal, int(n_free), order)
    curve = dense_samples(control_polygon(start, goal, free), order, step_m,
                          evaluate=spline_at_fast)[:, :2]
    pts, tree = route_samples(route, step_m) if sampled is None else sampled
    if bound is not None:  # a fit off its route is usually off it for many points
        off = float(tree.query(curve[::8])[0].max())
        if off > bound:
            return off
    off = float(tree.query(curve)[0].max())  # curve -> route: the route's tree is made
    if bound is not None and off > bound:
        return off
    return float(max(cKDTree(curve).query(pts)[0].max(), off))


def route_samples(route, step_m: float = DENSE_STEP_M):
    """The route (M, 3) sampled every ``step_m`` along its horizontal length, (Q, 2),
    and a ``scipy.spatial.cKDTree`` of those points: what :func:`route_deviation_m`
    measures a fit against (made once for the several fits of :func:`fit_route`)."""
    from scipy.spatial import cKDTree

    route = np.asarray(route, dtype=float)
    seg = np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / step_m)) + 1, 2))
    pts = np.stack([np.interp(q, s, route[:, 0]), np.interp(q, s, route[:, 1])], axis=1)
    return pts, cKDTree(pts)


def fit_route(route, start, goal, n_min: int, *, tol_m: float, order: int = 4,
              n_max: int | None = None, fits: dict | None = None) -> tuple[int, np.ndarray]:
    """The fewest free control points, from ``n_min`` up to ``n_max``, whose spline fit
    follows ``route`` within ``tol_m`` (:func:`route_deviation_m`), the closest-fitting
    count tried if none does, and that fit: (n_free, (n_free, 3) control points).

    The count follows how the route winds, not its length: a straight route keeps
    ``n_min`` however long it is, a winding channel gets what its bends need. Found by
    doubling from ``n_min`` then bisecting (the deviation falls, near enough
    monotonically, with the count), so about 2 log2(n / n_min) fits. ``n_max`` defaults
    to :func:`max_control_points` (bounded by the route's length in ``tol_m`` units).

    Where a channel winds, the paper's 5 free points cannot bend with it: the seeded
    member then starts off the fast route and the search settles on a slower one.
    :func:`plan_path` uses this with ``tol_m`` = :data:`ROUTE_TOLERANCE` x the safety
    distance when it seeds from a route (``auto_control_points``).

    ``fits``: a dict that receives every count tried -> its fit (n, 3), to reuse them.
    """
    n_min = max(int(n_min), 1)
    if n_max is None:
        n_max = max_control_points(route, tol_m, n_min)
    n_max = max(int(n_max), n_min)
    tried = {}  # n -> (deviation, or a lower bound of it above tol_m; the fit)
    sampled = route_samples(route)

    def dev(n):  # only compared with tol_m, so a fit found outside it stops there
        if n not in tried:
            free = fit_free_ctrl(route, start, goal, n, order)
            tried[n] = (route_deviation_m(route, start, goal, n, order, free=free,
                                          sampled=sampled, bound=tol_m), free)
        return tried[n][0]

    lo, hi = n_min, n_min
    while dev(hi) > tol_m and hi < n_max:
        lo, hi = hi, min(2 * hi, n_max)
    if dev(hi) <= tol_m:
        while hi - lo > 1 and dev(lo) > tol_m:  # the least count within tol_m
            mid = (lo + hi) // 2
            if dev(mid) <= tol_m:
                hi = mid
            else:
                lo = mid
        n = lo if dev(lo) <= tol_m else hi
    else:  # none within tol_m: the closest, by its whole deviation
        n = min(tried, key=lambda m: route_deviation_m(route, start, goal, m, order,
                                                       free=tried[m][1], sampled=sampled))
    if fits is not None:
        fits.update((m, f) for m, (_, f) in tried.items())
    return n, tried[n][1]


def max_control_points(route, tol_m: float, n_min: int = 1) -> int:
    """The most free control points :func:`fit_route` tries for ``route``: one per 4
    ``tol_m`` of its length (a B-spline span cannot follow bends much tighter than the
    tolerance anyway), at least ``max(2 n_min, n_min + 6)``, at most
    :data:`MAX_FREE_CONTROL_POINTS`."""
    route = np.asarray(route, float)
    length = float(np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1).sum())
    by_length = int(np.ceil(length / max(4.0 * float(tol_m), 1e-9)))
    return int(min(max(by_length, 2 * n_min, n_min + 6), max(MAX_FREE_CONTROL_POINTS, n_min)))


def control_points_for_route(route, start, goal, n_min: int, *, tol_m: float,
                             order: int = 4, n_max: int | None = None) -> int:
    """The free control-point count of :func:`fit_route`."""
    return fit_route(route, start, goal, n_min, tol_m=tol_m, order=order, n_max=n_max)[0]


def repair_seed(fitness, x0, bounds, step_m: float, *, min_step_m: float = 0.5,
                max_iter: int = 300, active=None):
    """Compass search from genome ``x0``: each round scores x +- h e_j for every
    component j in one fitness call (2 D members), moves to the best if it lowers the
    cost, else halves h; stops below ``min_step_m`` or after ``max_iter`` rounds.

    Used on the least-squares fit of the reference route before it seeds the DE: the fit
    of a few control points grazes land in a winding channel, and a greedy local repair
    keeps it in the fast route's basin.

    ``active``: the components to move (default all; an empty set: no repair, the
    seed's cost only); given, the repair stops as soon as the seed breaks nothing (the
    search does the rest). Where they fall into separate runs of control points (B-spline
    support is local, so runs far apart shape different stretches of the path), each
    round also tries the best move of every run at once and keeps it when it beats the
    best single move: a long route's repairs go on side by side, not one per round.
    Deterministic (no random draws). A fitness that ``takes_bound`` (TaichiFitness) gets
    the current cost as the candidates' bound (one that loses stops early; the moves are
    the same). Returns (x, cost, n_rounds).
    """
    x = np.clip(np.asarray(x0, float).reshape(-1), bounds[:, 0], bounds[:, 1])
    D = x.size
    bounded = getattr(fitness, "takes_bound", False)

    def cost(X, bound):
        out = fitness(X, bound=bound) if bounded else fitness(X)
        pen[0] = out[1]
        return out[0]

    pen = [None]
    c0, p0 = (a[0] for a in fitness(x[None])[:2])
    h = float(step_m)
    comps = np.arange(D) if active is None else np.unique(np.asarray(active, int))
    it = 0
    if comps.size == 0:
        return x, float(c0), 0
    eye = np.eye(D)[comps]
    scale = np.where(np.arange(D) % 3 == 2, 0.2, 1.0)  # depth steps smaller
    pts = comps // 3
    group = np.concatenate([[0], np.cumsum(np.diff(pts) > 4)])  # runs of control points
    group = np.concatenate([group, group])  # the + and - moves
    n_groups = int(group[-1]) + 1
    for it in range(max_iter):
        if h < min_step_m or (active is not None and p0 <= 0.0):
            break
        cand = np.vstack([x + h * eye * scale, x - h * eye * scale])
        cand = np.clip(cand, bounds[:, 0], bounds[:, 1])
        c = cost(cand, c0)
        pc = pen[0]
        k = int(np.argmin(c))
        if not c[k] < c0:
            h *= 0.5
            continue
        if n_groups > 1 and active is not None:
            step = np.zeros(D)
            n_moved = 0
            for g in range(n_groups):
                idx = np.nonzero(group == g)[0]
                j = idx[int(np.argmin(c[idx]))]
                if c[j] < c0:
                    step += cand[j] - x
                    n_moved += 1
            if n_moved > 1:
                joint = np.clip(x + step, bounds[:, 0], bounds[:, 1])
                cj = float(cost(joint[None], c[k])[0])
                if cj < c[k]:
                    x, c0, p0 = joint, cj, float(pen[0][0])
                    continue
        x, c0, p0 = cand[k], float(c[k]), float(pc[k])
    return x, float(c0), it


def plan_path(world, start, goal, settings, *, init=None, fitness=None,
              callback: Callable | None = None) -> PlanResult:
    """Plan a path from ``start`` to ``goal`` ((3,) NED metres, in water) with the paper's
    DE in ``world`` (engine.world.World) under ``settings`` (engine.world.
    PlannerSettings).

    Args:
        init: seeds for the initial population, used when ``settings.seed_from_reference``:
            an (M, 3) route (e.g. ``ReferenceResult.xyz``), fitted by least squares; an
            (n_free, 3) control-point guess; or a list of such (several distinct routes,
            e.g. the reference route and ``ReferencePlanner.plan_alternatives``' other
            sides of islands, one member each). Each route is cleared
            (:func:`clear_route`), fitted once and repaired (:func:`repair_seed`); the
            repaired seeds come first in the population and the rest of it is a cloud
            around them (:func:`seeded_population`). None with that setting: the
            reference planner's route.
        fitness: a population fitness to reuse (:func:`make_fitness`), ``f(X (P, D),
            static_radii=None) -> (cost, penalty)``; its ``S`` (samples) is used and, when
            present, its ``world``, ``margin_m`` and ``stride``; one with ``takes_bound``
            true is also called with ``bound=`` (see TaichiFitness). Default: built here,
            with samples for the longest route seed (:func:`seed_sampling`).
        callback: ``callback(generation, best_cost, best_penalty)`` after the initial
            population (generation 0) and every generation; returning True stops.

    With ``settings.auto_control_points`` and no ``fitness``, a route seed raises the
    control points to :func:`control_points_for_route` (never lowers them).

    Returns:
        :class:`PlanResult` (``seeds``: what each seed cost and how much the search
        improved on the best); the same settings (seed included) give the same path.

    Raises:
        InputError: an end point off the chart or on land, a bad setting, a malformed
            seed, or a given fitness whose control points do not match.
    """
    t_start = time.perf_counter()
    start, (goal,) = check_endpoints(world, start, [goal])
    check_settings(settings)
    seeds = _seed_shapes(world, start, goal, settings, init)
    fits = {}  # seed index -> its fitted control points
    if fitness is None:
        n_samples, margin = seed_sampling(world, start, goal, settings, seeds)
        n_free, fits = seeded_control_points(world, start, goal, settings, seeds,
                                             margin_m=margin)
        settings = replace(settings, control_points=n_free)
        fitness = make_fitness(world, start, goal, settings, n_samples, margin_m=margin)
    n_free = int(settings.control_points)
    if getattr(fitness, "K", n_free + 2) != n_free + 2:
        raise InputError(f"the given fitness has {fitness.K - 2} free control points; "
                         f"settings need {n_free}")
    bounds = search_bounds(world, n_free)
    members, seed_costs = _repaired_members(fitness, seeds, fits, start, goal, settings,
                                            bounds, world.vehicle.safety_distance_m)
    population = (None if members is None else seeded_population(
        members, seed_costs, bounds, int(settings.population),
        world.vehicle.safety_distance_m, np.random.default_rng([int(settings.seed), 1])))
    t_setup = time.perf_counter()

    result = _search(fitness, bounds, settings, population, callback,
                     getattr(fitness, "world", world).obstacles)
    t_search = time.perf_counter()

    n_ctrl = n_free + 2
    order = effective_order(n_ctrl, settings.spline_order)
    n_samples = int(getattr(fitness, "S", None) or search_n_samples(
        world, start, goal, sample_detour(settings), int(settings.time_stride)))
    result, ctrl, dense, evaluation = _checked_best(world, start, goal, order, result,
                                                    members, seed_costs)
    xyz = spline_at(search_parameters(n_samples, int(getattr(fitness, "stride", 1))), ctrl,
                    order)
    t_end = time.perf_counter()
    return PlanResult(
        ctrl=ctrl, xyz=xyz, dense_xyz=dense, evaluation=evaluation, de=result,
        timings_s={"setup": t_setup - t_start, "search": t_search - t_setup,
                   "check": t_end - t_search, "total": t_end - t_start},
        n_samples=n_samples, seed=int(settings.seed),
        margin_m=float(getattr(fitness, "margin_m", 0.0)),
        stride=int(getattr(fitness, "stride", settings.time_stride)),
        seeds=seed_report(members, seed_costs, result))


def _checked_best(world, start, goal, order, result, members, seed_costs):
    """DE's best judged at <= :data:`DENSE_STEP_M` in the true world: (result, ctrl,
    dense, evaluation). A bend tighter than the search's samples can resolve (a control
    point pulled up to the goal, a hook between two samples) is only seen there; if the
    best breaks a hard limit, the next members of the final population (cheapest first,
    up to :data:`CHECK_TRIES`) and then the repaired seeds are judged, and the first that
    passes and is at most :data:`CHECK_SLOWER` slower than the best is returned instead
    (``result`` then names it in its message and carries its cost). None passing: DE's
    best, as it is (the refinement's to repair)."""
    from dataclasses import replace as _replace

    from engine.evaluate import evaluate_path

    def judge(x):
        ctrl = control_polygon(start, goal, x)
        dense = dense_samples(ctrl, order)
        return ctrl, dense, evaluate_path(world, dense)

    best = judge(result.x)
    if best[2].feasible or members is None:
        return (result,) + best
    order_pop = np.argsort(result.population_cost, kind="stable")[1:CHECK_TRIES]
    tries = [(result.population[i], float(result.population_cost[i]),
              f"member {int(r) + 1} of the final population") for r, i in enumerate(order_pop, 1)]
    tries += [(members[i], float(seed_costs[i]), f"seed {i}")
              for i in np.argsort(seed_costs, kind="stable")]
    # nearly as fast as DE's best: a much slower fallback would hide a path the refinement
    # can repair (a dive under an adverse current a degree over the pitch limit: the flat
    # seed is three times slower)
    slowest = float(best[2].time_s) * (1.0 + CHECK_SLOWER)
    for x, cost, label in tries:
        got = judge(x)
        if got[2].feasible and float(got[2].time_s) <= slowest:
            msg = f"{result.message}; DE's best broke a limit at the 2 m check: {label} kept"
            return (_replace(result, x=np.array(x), fun=cost, message=msg),) + got
    return (result,) + best


def seed_report(members, seed_costs, result) -> dict | None:
    """How the search did against its seeds (None when unseeded): "seed_costs" (each
    repaired seed's cost in the search world, in the order given), "best_seed" (index of
    the cheapest), "best_seed_cost", "improvement_s" (best seed's cost minus the
    search's best, >= 0: Eq. 10 never loses a member), "improvement_fraction" (of the
    best seed's cost), and "nearest_seed": the seed whose genome the result is closest
    to (which route won)."""
    if members is None:
        return None
    costs = [float(c) for c in seed_costs]
    b = int(np.argmin(costs))
    gain = costs[b] - float(result.fun)
    near = int(np.argmin(np.linalg.norm(np.asarray(members) - result.x[None], axis=1)))
    return {"n_seeds": len(costs), "seed_costs": costs, "best_seed": b,
            "best_seed_cost": costs[b], "improvement_s": gain,
            "improvement_fraction": gain / costs[b] if np.isfinite(costs[b]) and costs[b] else 0.0,
            "nearest_seed": near}


def route_length_m(route) -> float:
    """3-D length of a polyline (M, 3) (m)."""
    return float(np.linalg.norm(np.diff(np.asarray(route, float), axis=0), axis=1).sum())


def seed_sampling(world, start, goal, settings, seeds) -> tuple[int, float]:
    """Samples per path and search margin for a search from ``seeds``: one sample per
    safety distance along the longest route seed (never fewer than
    :func:`search_n_samples` gives, never more than :data:`SAMPLE_BUDGET`, aligned to the
    stride), and the margin :func:`search_margin_m` for that spacing along that route.
    Without route seeds: :func:`search_n_samples` and its margin. The budget bounds the
    fitness' cost per generation (population x samples) however long the route: past it
    the samples spread out and the margin grows with them."""
    stride = int(settings.time_stride)
    detour = sample_detour(settings)
    n = search_n_samples(world, start, goal, detour, stride)
    n_free = int(settings.control_points)
    routes = [s for s in seeds if s.shape[0] != n_free]
    if not routes:
        return n, search_margin_m(start, goal, n - 2 * end_samples(n, stride), detour)
    length = max(route_length_m(r) for r in routes)
    d_safe = world.vehicle.safety_distance_m
    want = int(np.ceil(length / max(d_safe, 1e-9))) + 1
    budget = 1 + stride * ((SAMPLE_BUDGET - 1) // stride)
    n = max(n, min(with_end_samples(aligned_samples(want, stride), stride), budget))
    d = float(np.linalg.norm(np.asarray(goal, float) - np.asarray(start, float)))
    along = max(length, detour * d)
    return n, along / (n - 1 - 2 * end_samples(n, stride)) / LIPSCHITZ


def clear_route(world, route, target_m: float, *, step_m: float | None = None,
                n_iter: int = 24) -> np.ndarray:
    """The route (M, 3), resampled every half cell, with its points pushed up the
    clearance gradient until each has ``target_m`` of clearance (or stands on a ridge:
    a channel narrower than twice that keeps its middle). The end points stay; the
    target near them falls to their own clearance plus the distance to them, so no
    point is pushed across a bend that the end point itself sits in.

    The reference route keeps exactly the safety distance at its corners; the search
    wants that plus its margin plus the fit's tolerance, or the fitted seed starts on
    the penalty."""
    grid = world.grid
    res = float(grid.meters_per_pixel)
    route = np.asarray(route, float)
    seg = np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return route.copy()
    step = 0.5 * res if step_m is None else float(step_m)
    q = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / step)) + 1, 2))
    p = np.stack([np.interp(q, s, route[:, d]) for d in range(3)], axis=1)
    c_ends = grid.clearance_at(p[[0, -1], :2])
    target = np.minimum(float(target_m), np.minimum(c_ends[0] + q, c_ends[1] + (q[-1] - q)))
    h = 0.5 * res
    ex, ey = np.array([h, 0.0]), np.array([0.0, h])
    for _ in range(int(n_iter)):
        xy = p[1:-1, :2]
        c = grid.clearance_at(xy)
        need = target[1:-1] - c
        act = need > 1e-6
        if not act.any():
            break
        a = xy[act]
        g = np.stack([grid.clearance_at(a + ex) - grid.clearance_at(a - ex),
                      grid.clearance_at(a + ey) - grid.clearance_at(a - ey)], axis=1)
        gn = np.linalg.norm(g, axis=1)
        ok = gn > 1e-9 * h  # a ridge or flat: nowhere better to go
        move = np.zeros_like(a)
        move[ok] = (g[ok] / gn[ok, None]) * np.minimum(need[act][ok], 0.5 * res)[:, None]
        idx = np.nonzero(act)[0][ok]
        new = a[ok] + move[ok]
        better = grid.clearance_at(new) > c[act][ok]
        xy[idx[better]] = new[better]
        if not better.any():
            break
    return p


def seeded_control_points(world, start, goal, settings, seeds, *,
                          margin_m: float | None = None) -> tuple[int, dict]:
    """The free control points a search from ``seeds`` ((M, 3) arrays) uses, and the
    fitted route seeds ({seed index: (n_free, 3) control points}, every route seed at
    that count).

    Each route seed is first cleared (:func:`clear_route`, to the safety distance +
    ``margin_m`` (default :func:`seed_sampling`'s) + the fit's tolerance); with
    ``settings.auto_control_points`` the count is the most any cleared route needs to be
    followed within :data:`SEED_TOLERANCE` safety distances (:func:`fit_route`), never
    fewer than ``settings.control_points``. A seed of exactly that many points is a
    control-point guess, not a route."""
    n_free = int(settings.control_points)
    d_safe = world.vehicle.safety_distance_m
    tol = SEED_TOLERANCE * d_safe
    if margin_m is None:
        margin_m = seed_sampling(world, start, goal, settings, seeds)[1]
    routes = {k: clear_route(world, s, d_safe + margin_m + tol)
              for k, s in enumerate(seeds) if s.shape[0] != n_free}
    tried = {k: {} for k in routes}  # route -> {count: its fit} (the same fits as made anew)
    if settings.auto_control_points:
        n_lo = n_free
        for k, r in routes.items():  # later routes start from the count found so far
            n, _ = fit_route(r, start, goal, n_lo, tol_m=tol, order=settings.spline_order,
                             fits=tried[k])
            n_lo = max(n_lo, n)
        n_free = n_lo
    out = {}
    for k, r in routes.items():
        free = tried[k].get(n_free)
        out[k] = free if free is not None else fit_free_ctrl(r, start, goal, n_free,
                                                             settings.spline_order)
    return n_free, out


def _seed_shapes(world, start, goal, settings, init) -> list:
    """The seeds to start from, as (M, 3) arrays (routes or control-point guesses); []
    when the search is not seeded."""
    if not settings.seed_from_reference:
        return []
    if init is None:
        from engine.reference import reference_path

        return [reference_path(world, start, goal).xyz]
    seeds = list(init) if isinstance(init, (list, tuple)) else [init]
    out = []
    for s in seeds:
        a = np.asarray(s, dtype=float)
        if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1 or not np.all(np.isfinite(a)):
            raise InputError(f"init must be ({settings.control_points}, 3) control points or "
                             f"an (M, 3) route of finite numbers, got shape {a.shape}")
        out.append(a)
    return out


def _repaired_members(fitness, seeds, fits, start, goal, settings, bounds, d_safe):
    """One genome per seed, (m, D), and their costs after repair, or (None, None)
    without seeds: a route fitted (``fits``: seed index -> its fit, else fitted here), a
    control-point guess taken as is, then each repaired by :func:`repair_seed` (on the
    control points near its violations, :func:`violated_components`)."""
    n_free = int(settings.control_points)
    members, costs = [], []
    for k, s in enumerate(seeds):
        if s.shape[0] == n_free:
            guess = s
        elif k in fits:
            guess = fits[k]
        else:
            guess = fit_free_ctrl(s, start, goal, n_free, settings.spline_order)
        x = guess.reshape(-1)
        active = (None if x.size <= FULL_REPAIR_MAX_DIM else
                  violated_components(fitness, start, goal, x, settings.spline_order))
        # a whole-genome repair starts at 4 safety distances (a few control points far
        # off their route); a local one at one (a close fit grazing its margins)
        step = (4.0 if active is None else 1.0) * max(d_safe, 1.0)
        x, c, _ = repair_seed(fitness, x, bounds, step, active=active)
        members.append(x)
        costs.append(c)
    if not members:
        return None, None
    return np.array(members), np.array(costs)


def violated_components(fitness, start, goal, x, order: int = 4, *, spread: int = 1):
    """The genome components (indices) whose control points shape the samples where
    genome ``x`` breaks a constraint in the fitness' world (the free control points of
    each violated sample's basis band, ``spread`` more either side); None where that
    cannot be told (a fitness without ``world`` and ``S``: repair everything). Judged
    with ``engine.evaluate.evaluate_path`` on the search samples."""
    world = getattr(fitness, "world", None)
    S = getattr(fitness, "S", None)
    if world is None or not S:
        return None
    from engine.bspline import basis_band
    from engine.evaluate import evaluate_path

    n_free = x.size // 3
    ctrl = control_polygon(start, goal, x)
    k = effective_order(n_free + 2, order)
    stride = int(getattr(fitness, "stride", 1))
    u = search_parameters(int(S), stride)
    xyz = spline_at(u, ctrl, k)
    ev = evaluate_path(world, xyz, stride=stride if (S - 1) % stride == 0 else 1)
    bad = np.zeros(int(S), bool)
    for a in ev.excess.values():
        a = np.asarray(a).reshape(-1)
        if a.size and (a > 0).any():
            idx = np.nonzero(a > 0)[0]
            bad[np.minimum(np.round(idx * (S - 1) / max(a.size - 1, 1)).astype(int), S - 1)] = True
    if not bad.any():
        return np.zeros(0, int)
    first, _ = basis_band(u[bad], n_free + 2, k)
    pts = set()
    for f in np.unique(first):
        pts.update(range(f - spread, f + k + spread))
    free = sorted(p - 1 for p in pts if 1 <= p <= n_free)  # polygon index -> free index
    return np.array([3 * j + d for j in free for d in range(3)], int)


UNIFORM_FRACTION = 0.5
"""Of a seeded search's population beyond its seeds, this fraction is drawn uniformly
within the bounds, as the paper draws all of it; the rest is the cloud around the seeds.
The seed routes are horizontal (the reference planner works at the start's depth) and the
cloud stays near them: with a cloud alone the search never found the dive to slack water
below an adverse current (tests/test_ocean_mustshow.py), and with a quarter of the cloud
flown at other depths it dived but ended 10 % slow."""


def seeded_population(members, costs, bounds, population: int, spread_m: float,
                      rng: np.random.Generator) -> np.ndarray:
    """The initial population of a seeded search: the seeds first (in the given order),
    then a cloud around them: member j of the rest is seed ``order[j % m]`` (cheapest
    first) plus N(0, :data:`SEED_CLOUD` x ``spread_m``) in x and y and a fifth of that in
    depth, clipped to ``bounds``.

    The paper fills the rest uniformly over the chart; with dozens of control points a
    uniform member never comes near a seed's cost and its differences (Eq. 7) are
    chart-sized, so DE returned its seed unchanged. Around the seeds, its differences
    are the seeds' own scale and it searches their neighbourhood (and, with several
    seeds, each route's). The last :data:`UNIFORM_FRACTION` of the members after the seeds
    are the paper's, uniform within ``bounds`` (what the seeds' neighbourhood does not
    hold: another depth, another corridor)."""
    members = np.atleast_2d(np.asarray(members, float))
    m, D = members.shape
    P = int(population)
    if m >= P:
        return members[:P]
    order = np.argsort(np.asarray(costs, float), kind="stable")
    sigma = np.where(np.arange(D) % 3 == 2, 0.2, 1.0) * SEED_CLOUD * float(spread_m)
    base = members[order[np.arange(P - m) % m]]
    cloud = base + rng.standard_normal((P - m, D)) * sigma
    k = int(round(UNIFORM_FRACTION * (P - m)))
    if k > 0:
        cloud[P - m - k:] = bounds[:, 0] + rng.uniform(0.0, 1.0, (k, D)) * (
            bounds[:, 1] - bounds[:, 0])
    cloud = np.clip(cloud, bounds[:, 0], bounds[:, 1])
    return np.vstack([members, cloud])


def _search(fitness, bounds, settings, members, callback, tracks) -> DEResult:
    """The paper's DE on ``fitness`` (:func:`engine.de.minimize_de`): a fitness that
    ``takes_bound`` (TaichiFitness) gets the parents' costs as bounds (a trial stops once
    it is sure to lose, Eq. 10 decided exactly); "redraw" mode draws the static radii
    each generation."""
    redraw = (settings.static_radius_mode == "redraw" and tracks.n_obs > 0
              and bool(np.any(tracks.is_static)))
    draw = (lambda rng: {"static_radii": draw_static_radii(tracks, rng)}) if redraw else None
    return minimize_de(fitness, bounds, population=int(settings.population),
                       iterations=int(settings.iterations), F=settings.F, CR=settings.CR,
                       rng=np.random.default_rng(settings.seed), init=members,
                       callback=callback, use_bound=getattr(fitness, "takes_bound", False),
                       draw=draw)
