"""The DE path planner: B-spline genomes, batched fitness, the paper's DE (Section 3).

:func:`plan_path` searches the free control points of a clamped B-spline from ``start`` to
``goal`` with :class:`engine.de.DifferentialEvolution`, scoring every generation in one
call of the population fitness (:class:`engine.fitness.TaichiFitness` unless another is
given), then judges the best path densified to 2 m with ``engine.evaluate``.

Genome and bounds: the free control points flattened ``[x1, y1, z1, ...]``, x in
[0, chart height], y in [0, chart width] (metres), z in [depth_min, depth_max].

Samples: parameter-uniform, ``engine.bspline.n_samples_for`` -- spaced at most the safety
distance for a path up to twice the start-goal distance (docs/model.md: then no gap
between two samples clear of land lets a path cut a corner).

Search margin: the search scores paths in :func:`search_world`, the world with the safety
distance and every obstacle radius grown by half the sample spacing
(:func:`search_margin_m`, about half the safety distance), so that a path clear at its
samples is clear along the whole curve; ``PlanResult.evaluation`` judges the best path in
the true world. (``PlanResult.de`` costs are the search world's.)

Static radius modes (``settings.static_radius_mode``): "fixed" judges static obstacles by
radius + k sigma; "redraw" draws nominal + N(0, sigma) for every static obstacle each
generation from the search's Generator and scores parents and trials together under that
draw (one launch of 2P members), so that the greedy selection compares like with like.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from engine.bspline import (clamped_basis, control_polygon, effective_order, fit_free_ctrl,
                            n_samples_for, spline_samples)
from engine.de import DEParams, DEResult, DifferentialEvolution
from engine.fitness import TaichiFitness, draw_static_radii
from maps.errors import InputError

DENSE_STEP_M = 2.0
"""Spacing of the final check of the best path (m)."""


@dataclass(frozen=True, eq=False)
class PlanResult:
    """A DE plan.

    Attributes:
        ctrl: (n_ctrl, 3) control polygon, start and goal included.
        xyz: (n_samples, 3) the spline samples the search scored.
        dense_xyz: (M, 3) the spline sampled at <= 2 m (what ``evaluation`` judges).
        evaluation: ``engine.evaluate.PathEvaluation`` of ``dense_xyz``.
        de: the search's :class:`engine.de.DEResult` (per-generation history included).
        timings_s: wall-clock seconds: "setup" (basis, fitness build, seeding), "search", "check",
            "total".
        n_samples: samples per path during the search.
        seed: the seed of the search's Generator.
        margin_m: the search margin (m) the fitness used (0 for a plain fitness).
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


def _check_point(grid, vehicle, label: str, p) -> np.ndarray:
    p = np.asarray(p, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InputError(f"{label} must be three finite numbers x, y, z, got {p.tolist()}")
    if not grid.contains(p[:2]):
        xm, ym = grid.extent_m
        raise InputError(f"{label} {p.tolist()} is off the chart "
                         f"(x in [0, {xm:g}], y in [0, {ym:g}] m)")
    if not grid.is_free(p[:2]):
        r, c = grid.xy_to_rc(p[:2])
        raise InputError(f"{label} {p.tolist()} is on land (pixel row {r}, col {c})")
    return p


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


def search_margin_m(start, goal, n_samples: int) -> float:
    """Margin added to the safety distance and to every obstacle radius while searching:
    half the sample spacing of a path twice the start-goal distance.

    Clearance and the distance to an obstacle's edge both change by at most 1 m per metre
    along the path, so samples kept ``margin`` beyond a limit keep the whole curve within
    it wherever the spacing is <= 2 margin. Without it the optimum is tangent to land or an
    obstacle at the samples and nibbles a few centimetres between them.
    """
    d = float(np.linalg.norm(np.asarray(goal, float) - np.asarray(start, float)))
    return d / max(int(n_samples) - 1, 1)


def search_world(world, margin_m: float):
    """The world the search scores paths in: safety distance and obstacle radii
    (table and nominal) grown by ``margin_m``. The final check uses the true world."""
    from dataclasses import replace

    from engine.obstacles import ObstacleTracks

    if margin_m <= 0:
        return world
    veh = replace(world.vehicle, safety_distance_m=world.vehicle.safety_distance_m + margin_m)
    obs = world.obstacles
    if obs.n_obs:
        obs = ObstacleTracks(obs.dt_s, obs.center, obs.radius + margin_m, obs.is_static,
                             obs.nominal_radius + margin_m, obs.sigma)
    return replace(world, vehicle=veh, obstacles=obs)


def make_fitness(world, start, goal, settings, n_samples: int | None = None, *,
                 margin_m: float | None = None) -> TaichiFitness:
    """The Taichi fitness :func:`plan_path` would build (reuse it across plans of one
    world/start/goal/settings to pay the compile once).

    It scores paths in :func:`search_world` (margin default :func:`search_margin_m`);
    ``fitness.world`` is that world.
    """
    _ensure_taichi()
    n_ctrl = int(settings.control_points) + 2
    if n_samples is None:
        n_samples = n_samples_for(start, goal, world.vehicle.safety_distance_m)
    if margin_m is None:
        margin_m = search_margin_m(start, goal, n_samples)
    basis = clamped_basis(n_ctrl, n_samples, settings.spline_order)
    fit = TaichiFitness(search_world(world, margin_m), start, goal, basis)
    fit.margin_m = float(margin_m)
    return fit


def dense_samples(ctrl, order: int, step_m: float = DENSE_STEP_M) -> np.ndarray:
    """The spline of ``ctrl`` sampled parameter-uniformly with no gap above ``step_m``."""
    ctrl = np.asarray(ctrl, float)
    poly = np.linalg.norm(np.diff(ctrl, axis=0), axis=1).sum()  # >= the curve's length
    n = max(int(np.ceil(poly / step_m)) + 1, 2)
    for _ in range(6):
        xyz = spline_samples(clamped_basis(ctrl.shape[0], n, order), ctrl)
        gap = np.linalg.norm(np.diff(xyz, axis=0), axis=1).max()
        if gap <= step_m:
            return xyz
        n = int(np.ceil(n * gap / step_m * 1.05)) + 1
    return xyz


def seed_from_reference(world, start, goal, settings) -> np.ndarray:
    """Free control points fitted to the reference planner's route: (n_free, 3)."""
    from engine.reference import reference_path

    ref = reference_path(world, start, goal)
    return fit_free_ctrl(ref.xyz, start, goal, int(settings.control_points),
                         settings.spline_order)


def repair_seed(fitness, x0, bounds, step_m: float, *, min_step_m: float = 0.5,
                max_iter: int = 300):
    """Compass search from genome ``x0``: each round scores x +- h e_j for every
    component j in one fitness call (2 D members), moves to the best if it lowers the
    cost, else halves h; stops below ``min_step_m`` or after ``max_iter`` rounds.

    Used on the least-squares fit of the reference route before it seeds the DE: the fit
    of a few control points grazes land in a winding channel, and a greedy local repair
    keeps it in the fast route's basin. Deterministic (no random draws).
    Returns (x, cost, n_rounds).
    """
    x = np.clip(np.asarray(x0, float).reshape(-1), bounds[:, 0], bounds[:, 1])
    D = x.size
    c0 = fitness(x[None])[0][0]
    h = float(step_m)
    eye = np.eye(D)
    scale = np.where(np.arange(D) % 3 == 2, 0.2, 1.0)  # depth steps smaller
    for it in range(max_iter):
        if h < min_step_m:
            break
        cand = np.vstack([x + h * eye * scale, x - h * eye * scale])
        cand = np.clip(cand, bounds[:, 0], bounds[:, 1])
        c = fitness(cand)[0]
        k = int(np.argmin(c))
        if c[k] < c0:
            x, c0 = cand[k], float(c[k])
        else:
            h *= 0.5
    return x, float(c0), it


def plan_path(world, start, goal, settings, *, init=None, fitness=None,
              callback: Callable | None = None, n_samples: int | None = None) -> PlanResult:
    """Plan a path from ``start`` to ``goal`` (xyz, NED metres) with the paper's DE.

    Args:
        world: engine.world.World.
        start, goal: (3,) points on the chart, in water.
        settings: engine.world.PlannerSettings (population, iterations, control points, F,
            CR, seed, spline order, static radius mode, seeding from the reference).
        init: optional (n_free, 3) guess for the free control points (e.g.
            :func:`engine.bspline.fit_free_ctrl` of the reference route), or any other
            (M, 3) polyline (M != n_free, e.g. ``ReferenceResult.xyz``), which is fitted
            with :func:`engine.bspline.fit_free_ctrl`; used only when
            ``settings.seed_from_reference``: repaired by :func:`repair_seed` (a short
            deterministic compass search on the same fitness), it becomes one member of
            the initial population. With that setting and no ``init`` the reference
            planner is run here.
        fitness: optional population fitness ``f(X (P, D), static_radii=None) ->
            (cost, penalty)``; default a :class:`TaichiFitness` built here (see
            :func:`make_fitness`). A ``TaichiFitness`` given must match ``n_samples``.
        callback: ``callback(generation, best_cost, best_penalty)`` after the initial
            population (generation 0) and every generation; returning True stops.
        n_samples: samples per path during the search (default
            :func:`engine.bspline.n_samples_for` with the safety distance).

    Returns:
        :class:`PlanResult`; the same settings (seed included) give the same path.
    """
    from engine.evaluate import evaluate_path

    t_start = time.perf_counter()
    start = _check_point(world.grid, world.vehicle, "start", start)
    goal = _check_point(world.grid, world.vehicle, "goal", goal)
    mode = settings.static_radius_mode
    if mode not in ("fixed", "redraw"):
        raise InputError(f"planner static_radius_mode must be 'fixed' or 'redraw', got {mode!r}")
    n_free = int(settings.control_points)
    if n_free < 1:
        raise InputError(f"planner control_points must be >= 1, got {settings.control_points}")
    n_ctrl = n_free + 2
    order = effective_order(n_ctrl, settings.spline_order)
    if fitness is None:
        fitness = make_fitness(world, start, goal, settings, n_samples)
    if isinstance(fitness, TaichiFitness):
        if fitness.K != n_ctrl or (n_samples is not None and fitness.S != n_samples):
            raise InputError(f"the given TaichiFitness has {fitness.K} control points and "
                             f"{fitness.S} samples; settings need {n_ctrl}"
                             + (f" and {n_samples}" if n_samples else ""))
        n_samples = fitness.S
    elif n_samples is None:
        n_samples = n_samples_for(start, goal, world.vehicle.safety_distance_m)
    rng = np.random.default_rng(settings.seed)
    members = None
    if settings.seed_from_reference:
        guess = seed_from_reference(world, start, goal, settings) if init is None else init
        guess = np.asarray(guess, dtype=float)
        if guess.ndim != 2 or guess.shape[1] != 3 or not np.all(np.isfinite(guess)):
            raise InputError(f"init must be ({n_free}, 3) control points or an (M, 3) "
                             f"polyline of finite numbers, got shape {guess.shape}")
        if guess.shape[0] != n_free:  # a route (e.g. the reference's): fit the spline to it
            guess = fit_free_ctrl(guess, start, goal, n_free, settings.spline_order)
        bounds = search_bounds(world, n_free)
        x, _, _ = repair_seed(fitness, guess.reshape(-1), bounds,
                              4.0 * max(world.vehicle.safety_distance_m, 1.0))
        members = x.reshape(1, -1)
    de = DifferentialEvolution(
        search_bounds(world, n_free),
        DEParams(int(settings.population), float(settings.F[0]), float(settings.F[1]),
                 float(settings.CR)), rng, init=members)
    # obstacles as the fitness sees them (radius redraws include the search margin)
    tracks = getattr(fitness, "world", world).obstacles
    redraw = mode == "redraw" and tracks.n_obs > 0 and bool(np.any(tracks.is_static))
    t_setup = time.perf_counter()

    stopped = None
    while True:
        X = de.ask()
        if not redraw:
            de.tell(*fitness(X))
        else:
            radii = draw_static_radii(tracks, rng)  # nominal + N(0, sigma), this generation
            if de.cost is None:
                de.tell(*fitness(X, static_radii=radii))
            else:
                P = X.shape[0]
                c, p = fitness(np.vstack([de.X, X]), static_radii=radii)
                de.tell(c[P:], p[P:], parent_cost=c[:P], parent_penalty=p[:P])
        _, best_c, best_p = de.best
        if callback is not None and callback(de.nit, best_c, best_p):
            stopped = f"stopped by callback after {de.nit} generations"
            break
        if de.done(int(settings.iterations)):
            break
    result = de.result(stopped)
    t_search = time.perf_counter()

    ctrl = control_polygon(start, goal, result.x)
    xyz = spline_samples(clamped_basis(n_ctrl, n_samples, order), ctrl)
    dense = dense_samples(ctrl, order)
    evaluation = evaluate_path(world, dense)
    t_end = time.perf_counter()
    return PlanResult(
        ctrl=ctrl, xyz=xyz, dense_xyz=dense, evaluation=evaluation, de=result,
        timings_s={"setup": t_setup - t_start, "search": t_search - t_setup,
                   "check": t_end - t_search, "total": t_end - t_start},
        n_samples=int(n_samples), seed=int(settings.seed),
        margin_m=float(getattr(fitness, "margin_m", 0.0)))
