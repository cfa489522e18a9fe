"""The one adapter between the closed loop and the planner (``engine.planner``).

Every call the simulator makes into the search goes through :class:`PlannerAdapter`:
the mission plan (the offline plan from the forecast, the same for every trial) and each
replan (from the vehicle's state, warm-started from the remaining plan, with the
obstacles as tracked and predicted now). When the planner's API changes (one kernel for
every size, issue 13), only this module changes.

One compiled fitness kernel per process serves the mission plan and every replan: a
``TaichiFitness`` (``engine.planner.make_fitness``) built once for a *template* world with
the scenario's chart, forecast current, vehicle and obstacle count, and obstacle tables
of a fixed shape (n_obs, n_t) whose rows all count as moving. Since issue 13 the kernel's
sizes and its obstacle skip bound (the top rate at which a gap can close) are run-time
data, taken from each table by ``set_obstacles``; the template and the caps
(:meth:`PlannerAdapter.cap`) remain from the compiled kernel and are no longer needed for
correctness, only to keep every replan's tables the mission plan's shape. A replan changes
only run-time data:
the path's end points and the obstacle table, through ``TaichiFitness.set_endpoints``
and ``set_obstacles`` (:meth:`PlannerAdapter._load`).
The sample count S and the control-point count K stay those of the mission plan: the
remaining route only gets shorter, so its samples only get denser.

Replan (:meth:`PlannerAdapter.replan`): the remaining plan (the current guidance path
from the vehicle's projection on, the vehicle's position prepended) is fitted with the
mission plan's free control points; the initial population is that fit and copies
perturbed around it, and the paper's DE (``engine.de``, the planner's early-stop bound)
runs ``replan.population`` x ``replan.iterations`` on the compiled fitness. Replans do not
go through ``plan_path``: its seed repair (a compass search from a 40 m step) was half of
a replan's time and it seeds one member of a uniform population (docs/closed_loop.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from engine.obstacles import ObstacleTracks
from engine.world import World


@dataclass(frozen=True, eq=False)
class Plan:
    """A path for the vehicle to follow.

    Attributes:
        ctrl: (n_ctrl, 3) B-spline control polygon, start and goal included.
        xyz: (M, 3) the path sampled at <= 2 m (what the guidance follows).
        t: (M,) planned time of passage from the plan's start (s), in the believed world.
        time_s: planned travel time (s).
        feasible: the planner's 2 m check found no violation in the believed world.
        worst: (constraint name, excess) of the largest violation, ("", 0) if none.
        latency_s: wall time of the planning call (s).
        ok: False if the planner raised (then ``ctrl``/``xyz`` are the previous plan's).
        message: the planner's error, if any.
    """

    ctrl: np.ndarray
    xyz: np.ndarray
    t: np.ndarray
    time_s: float
    feasible: bool
    worst: tuple
    latency_s: float
    ok: bool = True
    message: str = ""


def _worst(max_violation: dict) -> tuple:
    name, val = max(max_violation.items(), key=lambda kv: kv[1], default=("", 0.0))
    return (name, float(val)) if val > 0 else ("", 0.0)


class PlannerAdapter:
    """Plans for one scenario and goal in one process (built once per worker).

    Args:
        world: the forecast ``World`` (chart, forecast current, the scenario's obstacle
            tables, vehicle, weights): what the mission plan is made in.
        start, goal: (3,) NED metres.
        settings: the scenario's ``PlannerSettings`` (the mission plan's search).
        speed_cap_mps, growth_cap_mps: the largest speed of an obstacle's centre and the
            largest growth rate of its radius in the tables given to :meth:`replan`
            (tables are capped to them, :meth:`cap`); the template world is built for their
            sum.
        horizon_factor: the replans' obstacle tables cover this many times the
            reference route's travel time from the replan on (the trial's time limit).
    """

    def __init__(self, world, start, goal, settings, *, speed_cap_mps: float,
                 growth_cap_mps: float, horizon_factor: float = 3.0):
        from engine.planner import (ROUTE_TOLERANCE, control_points_for_route,
                                    make_fitness)
        from engine.reference import reference_path

        t0 = time.perf_counter()
        self.world = world
        self.start = np.asarray(start, float).reshape(3)
        self.goal = np.asarray(goal, float).reshape(3)
        self.speed_cap = float(speed_cap_mps)
        self.growth_cap = float(growth_cap_mps)
        tracks = world.obstacles
        self.n_obs, self.dt_s = tracks.n_obs, tracks.dt_s
        ref = reference_path(world, self.start, self.goal)
        self.route = ref.xyz
        horizon = horizon_factor * 1.1 * float(ref.time_s) + 60.0
        self.n_t = int(np.ceil(horizon / self.dt_s)) + 1
        self.tau = self.dt_s * np.arange(self.n_t)
        n_free = control_points_for_route(
            self.route, self.start, self.goal, int(settings.control_points),
            order=settings.spline_order,
            tol_m=ROUTE_TOLERANCE * world.vehicle.safety_distance_m)
        self.settings = replace(settings, control_points=n_free,
                                static_radius_mode="fixed")
        self.fitness = make_fitness(self._template(world), self.start, self.goal,
                                    self.settings)
        self.margin_m = float(self.fitness.margin_m)
        self.n_samples = int(self.fitness.S)
        self._fit_cache: dict = {}
        self.setup_s = time.perf_counter() - t0

    @property
    def n_free(self) -> int:
        return int(self.settings.control_points)

    def _template(self, world):
        """The forecast world with obstacle tables of the replans' shape (n_obs, n_t),
        every row non-constant and the top rate the compiled bound (module notes)."""
        tr = world.obstacles
        if not tr.n_obs:
            return world
        ramp = (self.speed_cap + self.growth_cap) * self.tau  # growth at the bound
        center = np.repeat(tr.center[:, :1], self.n_t, axis=1)
        radius = tr.radius[:, :1] + ramp[None, :]
        tpl = ObstacleTracks(tr.dt_s, center, radius, np.zeros(tr.n_obs, bool),
                             tr.nominal_radius, tr.sigma)
        return replace(world, obstacles=tpl)

    def cap(self, center, radius):
        """Tables (n_obs, n_t, 2) and (n_obs, n_t) capped to the compiled rates: each
        step moves a centre by at most speed_cap x dt and grows a radius by at most
        growth_cap x dt (shrinking is free)."""
        dv, dg = self.speed_cap * self.dt_s, self.growth_cap * self.dt_s
        d = np.diff(center, axis=1)
        n = np.sqrt(np.sum(d * d, axis=-1, keepdims=True))
        if (n > dv).any():
            d = np.where(n > dv, d * (dv / np.maximum(n, 1e-300)), d)
            center = np.concatenate([center[:, :1], center[:, :1] + np.cumsum(d, axis=1)],
                                    axis=1)
        dr = np.diff(radius, axis=1)
        if (dr > dg).any():
            dr = np.minimum(dr, dg)
            radius = np.concatenate([radius[:, :1], radius[:, :1] + np.cumsum(dr, axis=1)],
                                    axis=1)
        return center, radius

    def _load(self, start, center=None, radius=None):
        """Point the compiled fitness at a new start and obstacle table (run-time data
        only; no compile): ``TaichiFitness.set_endpoints`` and ``set_obstacles`` (which
        adds the search margin to the radii)."""
        fit = self.fitness
        fit.set_endpoints(start, self.goal)
        if self.n_obs and center is not None:
            tr = self.world.obstacles
            fit.set_obstacles(ObstacleTracks(self.dt_s, np.ascontiguousarray(center, float),
                                             np.ascontiguousarray(radius, float),
                                             np.zeros(self.n_obs, bool), tr.nominal_radius,
                                             tr.sigma))

    def mission_plan(self) -> Plan:
        """The offline plan from the forecast (the scenario's planner settings, seeded
        from the reference route) by ``engine.planner.plan_path``, judged at 2 m in the
        forecast world: what an open-loop vehicle flies."""
        from engine.planner import plan_path

        t0 = time.perf_counter()
        self._load(self.start, *self.prior_tables(0.0))
        res = plan_path(self.world, self.start, self.goal, self.settings, init=self.route,
                        fitness=self.fitness)
        ev = res.evaluation
        return Plan(ctrl=res.ctrl, xyz=res.dense_xyz, t=np.asarray(ev.t), time_s=ev.time_s,
                    feasible=bool(ev.feasible), worst=_worst(ev.max_violation),
                    latency_s=time.perf_counter() - t0)

    def prior_tables(self, t_now: float):
        """The forecast's obstacle tables seen from ``t_now``: (n_obs, n_t, 2) centres and
        (n_obs, n_t) radii, row k at t_now + k dt."""
        tr = self.world.obstacles
        if not tr.n_obs:
            return np.zeros((0, self.n_t, 2)), np.zeros((0, self.n_t))
        c, r = tr.at(t_now + self.tau)  # (n_t, n_obs, 2), (n_t, n_obs)
        return np.ascontiguousarray(np.moveaxis(c, 0, 1)), np.ascontiguousarray(r.T)

    def _fit_basis(self, n_fit: int):
        """(basis at n_fit parameter-uniform points (n_fit, K), its pseudo-inverse on the
        free columns), cached."""
        got = self._fit_cache.get(n_fit)
        if got is None:
            from engine.bspline import clamped_basis

            B = clamped_basis(self.n_free + 2, n_fit, self.settings.spline_order)
            got = self._fit_cache[n_fit] = (B, np.linalg.pinv(B[:, 1:-1]))
        return got

    def warm_start(self, start, remaining, n_fit: int = 64) -> np.ndarray:
        """Free control points (n_free, 3) of a spline from ``start`` to the goal fitted
        to ``start`` + the ``remaining`` (M, 3) path: least squares at ``n_fit`` points
        uniform in arc length matched to uniform spline parameters (the planner's
        ``fit_free_ctrl`` without its re-parameterisation passes)."""
        route = np.vstack([np.asarray(start, float)[None], np.asarray(remaining, float),
                           self.goal[None]])
        seg = np.sqrt(np.sum(np.diff(route, axis=0) ** 2, axis=1))
        s = np.concatenate([[0.0], np.cumsum(seg)])
        q = np.linspace(0.0, s[-1], n_fit)
        target = np.stack([np.interp(q, s, route[:, d]) for d in range(3)], axis=1)
        B, pinv = self._fit_basis(n_fit)
        rhs = target - np.outer(B[:, 0], start) - np.outer(B[:, -1], self.goal)
        return pinv @ rhs

    def replan(self, start, center, radius, remaining, *, seed: int, population: int,
               iterations: int, spread_m: float, refine: bool = False) -> Plan:
        """A short warm-started search from ``start`` (3,) to the goal.

        Args:
            start: the vehicle's position (becomes the path's t = 0).
            center, radius: (n_obs, n_t, 2), (n_obs, n_t): the obstacles as believed,
                row k at k dt from now (capped with :meth:`cap`).
            remaining: (M, 3) the rest of the current path (the warm start).
            seed: the search's seed.
            population, iterations: the DE's size.
            spread_m: the initial population is the warm start's control points and
                ``population - 1`` copies perturbed by N(0, spread_m^2) horizontally
                (N(0, (spread_m / 10)^2) in depth).
            refine: also refine the result with the CasADi program (built per call).

        Returns:
            a :class:`Plan`; ``feasible`` is the search's verdict (no penalty at its
            samples in the search world, margins included), ``t`` is empty.
        """
        from engine.bspline import control_polygon
        from engine.de import DEParams, DifferentialEvolution
        from engine.planner import search_bounds

        t0 = time.perf_counter()
        start = np.asarray(start, float).reshape(3)
        if self.n_obs:
            center, radius = self.cap(np.asarray(center, float), np.asarray(radius, float))
        self._load(start, center, radius)
        rng = np.random.default_rng(seed)
        x0 = self.warm_start(start, remaining).reshape(-1)
        P, D = int(population), x0.size
        scale = np.tile([spread_m, spread_m, 0.1 * spread_m], D // 3)
        members = x0 + rng.standard_normal((P, D)) * scale
        members[0] = x0
        bounds = search_bounds(self.world, self.n_free)
        de = DifferentialEvolution(bounds, DEParams(P, float(self.settings.F[0]),
                                                    float(self.settings.F[1]),
                                                    float(self.settings.CR)),
                                   rng, init=members)
        fit = self.fitness
        while not de.done(int(iterations)):
            X = de.ask()
            # trials stop once sure to lose to their parent (the planner's early stop)
            de.tell(*fit(X, bound=de.cost) if de.cost is not None else fit(X))
        x, cost, penalty = de.best
        ctrl = control_polygon(start, self.goal, x)
        xyz = self.guide_samples(ctrl)
        plan = Plan(ctrl=ctrl, xyz=xyz, t=np.zeros(0), time_s=float(cost - penalty),
                    feasible=bool(penalty <= 0.0),
                    worst=("penalty", float(penalty)) if penalty > 0 else ("", 0.0),
                    latency_s=0.0)
        if refine:
            plan = self._refine(self.believed_world(center, radius), plan)
        return replace(plan, latency_s=time.perf_counter() - t0)

    def guide_samples(self, ctrl) -> np.ndarray:
        """The spline of ``ctrl`` at 4 x the search's samples (parameter-uniform)."""
        n = 4 * (self.n_samples - 1) + 1
        B = self._fit_cache.get(("guide", n))
        if B is None:
            from engine.bspline import clamped_basis

            B = self._fit_cache[("guide", n)] = clamped_basis(
                self.n_free + 2, n, self.settings.spline_order)
        return B @ ctrl

    def believed_world(self, center, radius):
        """The forecast world with the given obstacle tables (row k at k dt)."""
        if not self.n_obs:
            return self.world
        tr = self.world.obstacles
        tracks = ObstacleTracks(self.dt_s, center, radius, tr.is_static, tr.nominal_radius,
                                tr.sigma)
        return World(self.world.grid, self.world.current, tracks, self.world.vehicle,
                     self.world.weights)

    def _refine(self, world, plan: Plan) -> Plan:
        from engine.evaluate import densify, evaluate_path
        from refine.nlp import refine_path

        res = refine_path(world, plan.ctrl, order=self.settings.spline_order)
        if not res.success:
            return plan
        xyz = densify(res.xyz, 2.0)
        ev = evaluate_path(world, xyz)
        return replace(plan, ctrl=res.ctrl, xyz=xyz, t=np.asarray(ev.t), time_s=ev.time_s,
                       feasible=bool(ev.feasible), worst=_worst(ev.max_violation))
