"""The DE path planner: a B-spline from ``start`` to ``goal`` searched with the paper's DE.

:func:`plan_path` runs the search in stages: check the end points and settings; seed the
initial population (routes fitted with :func:`engine.bspline.fit_free_ctrl`, control
points raised where a route winds, each member repaired by :func:`repair_seed`); build
the population fitness (:func:`make_fitness`: the Taichi kernel of ``engine.kernel``, no
compile); run :func:`engine.de.minimize_de`; judge the best path densified to
:data:`DENSE_STEP_M` with ``engine.evaluate.evaluate_path`` in the true world.

Contracts:

* genome: the free control points flattened ``[x1, y1, z1, ...]`` (NED metres), x in
  [0, chart height], y in [0, chart width], z in [depth_min, depth_max]
  (:func:`search_bounds`);
* samples: parameter-uniform, :func:`search_n_samples` -- the safety distance apart along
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

from engine.bspline import (clamped_basis, control_polygon, effective_order, fit_free_ctrl,
                            n_samples_for, spline_at, spline_samples)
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

MAX_FREE_CONTROL_POINTS = 400
"""The most free control points a route seed raises the search to (genome 3x that)."""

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

    gu = np.hypot(axis(current.u_north, current.dx, 0), axis(current.u_north, current.dy, 1))
    gv = np.hypot(axis(current.v_east, current.dx, 0), axis(current.v_east, current.dy, 1))
    return float(np.hypot(gu, gv))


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
    ``stride`` divides the number of steps (:func:`aligned_samples`)."""
    n = n_samples_for(start, goal, world.vehicle.safety_distance_m, detour=detour)
    return aligned_samples(n, stride)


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
        margin_m = search_margin_m(start, goal, n_samples, detour)
    basis = clamped_basis(n_ctrl, n_samples, settings.spline_order)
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


def dense_samples(ctrl, order: int, step_m: float = DENSE_STEP_M) -> np.ndarray:
    """The spline of ``ctrl`` sampled parameter-uniformly with no gap above ``step_m``."""
    ctrl = np.asarray(ctrl, float)
    poly = np.linalg.norm(np.diff(ctrl, axis=0), axis=1).sum()  # >= the curve's length
    n = max(int(np.ceil(poly / step_m)) + 1, 2)
    for _ in range(6):
        xyz = spline_at(np.linspace(0.0, 1.0, n), ctrl, order)
        gap = np.linalg.norm(np.diff(xyz, axis=0), axis=1).max()
        if gap <= step_m:
            return xyz
        n = int(np.ceil(n * gap / step_m * 1.05)) + 1
    return xyz


def route_deviation_m(route, start, goal, n_free: int, order: int = 4,
                      step_m: float = DENSE_STEP_M, free=None) -> float:
    """How far the least-squares spline fit of ``n_free`` free control points strays from
    a route: the horizontal Hausdorff distance (m) between the route and the fitted
    curve, both sampled every ``step_m``. ``free``: the fit, if already made."""
    from scipy.spatial import cKDTree

    route = np.asarray(route, dtype=float)
    if free is None:
        free = fit_free_ctrl(route, start, goal, int(n_free), order)
    curve = dense_samples(control_polygon(start, goal, free), order, step_m)[:, :2]
    seg = np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / step_m)) + 1, 2))
    pts = np.stack([np.interp(q, s, route[:, 0]), np.interp(q, s, route[:, 1])], axis=1)
    return float(max(cKDTree(curve).query(pts)[0].max(), cKDTree(pts).query(curve)[0].max()))


def fit_route(route, start, goal, n_min: int, *, tol_m: float, order: int = 4,
              n_max: int | None = None) -> tuple[int, np.ndarray]:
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
    """
    n_min = max(int(n_min), 1)
    if n_max is None:
        n_max = max_control_points(route, tol_m, n_min)
    n_max = max(int(n_max), n_min)
    tried = {}

    def dev(n):
        if n not in tried:
            free = fit_free_ctrl(route, start, goal, n, order)
            tried[n] = (route_deviation_m(route, start, goal, n, order, free=free), free)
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
    else:
        n = min(tried, key=lambda m: tried[m][0])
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
                max_iter: int = 300):
    """Compass search from genome ``x0``: each round scores x +- h e_j for every
    component j in one fitness call (2 D members), moves to the best if it lowers the
    cost, else halves h; stops below ``min_step_m`` or after ``max_iter`` rounds.

    Used on the least-squares fit of the reference route before it seeds the DE: the fit
    of a few control points grazes land in a winding channel, and a greedy local repair
    keeps it in the fast route's basin. Deterministic (no random draws). A
    fitness that ``takes_bound`` (TaichiFitness) gets the current cost as the
    candidates' bound (one that loses stops early; the moves are the same). Returns (x,
    cost, n_rounds).
    """
    x = np.clip(np.asarray(x0, float).reshape(-1), bounds[:, 0], bounds[:, 1])
    D = x.size
    bounded = getattr(fitness, "takes_bound", False)
    c0 = fitness(x[None])[0][0]
    h = float(step_m)
    eye = np.eye(D)
    scale = np.where(np.arange(D) % 3 == 2, 0.2, 1.0)  # depth steps smaller
    for it in range(max_iter):
        if h < min_step_m:
            break
        cand = np.vstack([x + h * eye * scale, x - h * eye * scale])
        cand = np.clip(cand, bounds[:, 0], bounds[:, 1])
        c = fitness(cand, bound=c0)[0] if bounded else fitness(cand)[0]
        k = int(np.argmin(c))
        if c[k] < c0:
            x, c0 = cand[k], float(c[k])
        else:
            h *= 0.5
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
            one member each). Each is repaired by :func:`repair_seed` and placed first in
            the population. None with that setting: the reference planner's route.
        fitness: a population fitness to reuse (:func:`make_fitness`), ``f(X (P, D),
            static_radii=None) -> (cost, penalty)``; its ``S`` (samples) is used and, when
            present, its ``world``, ``margin_m`` and ``stride``; one with ``takes_bound``
            true is also called with ``bound=`` (see TaichiFitness). Default: built here.
        callback: ``callback(generation, best_cost, best_penalty)`` after the initial
            population (generation 0) and every generation; returning True stops.

    With ``settings.auto_control_points`` and no ``fitness``, a route seed raises the
    control points to :func:`control_points_for_route` (never lowers them).

    Returns:
        :class:`PlanResult`; the same settings (seed included) give the same path.

    Raises:
        InputError: an end point off the chart or on land, a bad setting, a malformed
            seed, or a given fitness whose control points do not match.
    """
    t_start = time.perf_counter()
    start, (goal,) = check_endpoints(world, start, [goal])
    check_settings(settings)
    seeds = _seed_shapes(world, start, goal, settings, init)
    fits = {}  # (seed index, n_free) -> its fitted control points
    if fitness is None:
        n_free, fits = seeded_control_points(world, start, goal, settings, seeds)
        settings = replace(settings, control_points=n_free)
        fitness = make_fitness(world, start, goal, settings)
    n_free = int(settings.control_points)
    if getattr(fitness, "K", n_free + 2) != n_free + 2:
        raise InputError(f"the given fitness has {fitness.K - 2} free control points; "
                         f"settings need {n_free}")
    bounds = search_bounds(world, n_free)
    members = _repaired_members(fitness, seeds, fits, start, goal, settings, bounds,
                                world.vehicle.safety_distance_m)
    t_setup = time.perf_counter()

    result = _search(fitness, bounds, settings, members, callback,
                     getattr(fitness, "world", world).obstacles)
    t_search = time.perf_counter()

    n_ctrl = n_free + 2
    order = effective_order(n_ctrl, settings.spline_order)
    n_samples = int(getattr(fitness, "S", None) or search_n_samples(
        world, start, goal, sample_detour(settings), int(settings.time_stride)))
    ctrl = control_polygon(start, goal, result.x)
    xyz = spline_samples(clamped_basis(n_ctrl, n_samples, order), ctrl)
    dense = dense_samples(ctrl, order)
    from engine.evaluate import evaluate_path

    evaluation = evaluate_path(world, dense)
    t_end = time.perf_counter()
    return PlanResult(
        ctrl=ctrl, xyz=xyz, dense_xyz=dense, evaluation=evaluation, de=result,
        timings_s={"setup": t_setup - t_start, "search": t_search - t_setup,
                   "check": t_end - t_search, "total": t_end - t_start},
        n_samples=n_samples, seed=int(settings.seed),
        margin_m=float(getattr(fitness, "margin_m", 0.0)),
        stride=int(getattr(fitness, "stride", settings.time_stride)))


def seeded_control_points(world, start, goal, settings, seeds) -> tuple[int, dict]:
    """The free control points a search from ``seeds`` ((M, 3) arrays) uses, and the route
    fits made deciding it ({(seed index, n_free): (n_free, 3) fit}): with
    ``settings.auto_control_points`` the most any route seed needs (:func:`fit_route`,
    within :data:`ROUTE_TOLERANCE` safety distances), never fewer than
    ``settings.control_points``; a seed of exactly that many points is a control-point
    guess, not a route."""
    n_free = int(settings.control_points)
    fits = {}
    if not settings.auto_control_points:
        return n_free, fits
    tol = ROUTE_TOLERANCE * world.vehicle.safety_distance_m
    for k, s in enumerate(seeds):
        if s.shape[0] != n_free:
            n, free = fit_route(s, start, goal, n_free, tol_m=tol, order=settings.spline_order)
            fits[k, n] = free
    return max([n for _, n in fits] + [n_free]), fits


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
    """One genome per seed, (m, D), or None without seeds: a route fitted
    (:func:`engine.bspline.fit_free_ctrl`; ``fits`` holds fits already made, by (seed
    index, n_free)), a control-point guess taken as is, then each repaired by
    :func:`repair_seed`."""
    n_free = int(settings.control_points)
    members = []
    for k, s in enumerate(seeds):
        if s.shape[0] == n_free:
            guess = s
        elif (k, n_free) in fits:
            guess = fits[k, n_free]
        else:
            guess = fit_free_ctrl(s, start, goal, n_free, settings.spline_order)
        x, _, _ = repair_seed(fitness, guess.reshape(-1), bounds, 4.0 * max(d_safe, 1.0))
        members.append(x)
    return np.array(members) if members else None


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
