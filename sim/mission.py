"""One closed-loop mission: the scenario, its forecast world and its mission plan.

A :class:`Mission` is built once per process (per Dask worker) and shared by every trial
it runs: loading the chart, building the forecast world, the reference route, the
compiled fitness kernel and the mission plan are paid once (:func:`cached_mission`).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.scenario import (ScenarioError, build_world, scenario_grid, parse_scenario,
                             read_scenario_file, resolve_scenario)
from sim.config import parse_closed_loop, split_scenario


@dataclass(frozen=True)
class MissionSpec:
    """What a worker needs to build a mission: the raw scenario dict, the folder its
    relative paths are taken from, and a name for error messages. Small and picklable."""

    data: dict
    base_dir: str
    source: str = "<dict>"

    @classmethod
    def from_file(cls, path) -> "MissionSpec":
        data, base = read_scenario_file(path)
        return cls(data, str(base), Path(path).name)

    @property
    def key(self) -> str:
        """A digest of the spec (the per-process cache key)."""
        blob = json.dumps([self.data, self.base_dir, self.source], sort_keys=True,
                          default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


class Mission:
    """A scenario ready to fly: forecast world, closed-loop settings and mission plan.

    Attributes:
        spec: the :class:`MissionSpec` it was built from.
        scenario: the parsed ``engine.scenario.Scenario`` (planning keys).
        config: :class:`sim.config.ClosedLoopConfig`.
        world: the forecast ``World``.
        static, moving: the resolved obstacle lists (the forecast's obstacle model).
        start, goal: (3,) the flown start and goal (``simulation.goal``).
        planner: the :class:`sim.replan.PlannerAdapter`.
        plan: the mission plan (:class:`sim.replan.Plan`).
        speed_cap_mps, growth_cap_mps: the replanner's caps on an obstacle table's
            centre speed and radius growth (the kernel is compiled for their sum).
        prior_velocity_var: the tracker's prior variance of an obstacle's velocity.
        timings_s: setup times.
    """

    def __init__(self, spec: MissionSpec, *, arch: str = "cpu"):
        from engine.backend import init_taichi
        from sim.replan import PlannerAdapter

        t0 = time.perf_counter()
        self.spec = spec
        plan_keys, closed = split_scenario(spec.data)
        self.scenario = parse_scenario(plan_keys, spec.base_dir, source=spec.source)
        self.config = parse_closed_loop(closed, spec.source)
        goal_k = self.config.simulation.goal
        if goal_k > len(self.scenario.goals):
            raise ScenarioError(f"{spec.source}: simulation.goal {goal_k} is not one of the "
                                f"scenario's {len(self.scenario.goals)} goal(s)")
        timings = {}
        grid = scenario_grid(self.scenario)
        timings["chart"] = time.perf_counter() - t0
        resolved = resolve_scenario(self.scenario, grid)
        self.scenario = resolved.scenario  # lat/lon positions placed on the chart (NED)
        self.world = build_world(self.scenario, grid, resolved=resolved)
        self.resolved = resolved
        self.static, self.moving = resolved.static, resolved.moving
        self.start = np.asarray(self.scenario.start, float)
        self.goal = np.asarray(self.scenario.goals[goal_k - 1], float)
        timings["world"] = time.perf_counter() - t0 - timings["chart"]
        t1 = time.perf_counter()
        init_taichi(arch)
        unc = self.config.uncertainty
        c_max = self.world.current.max_speed * (1.0 + 3.0 * unc.current_noise) + \
            float(np.hypot(*unc.current_bias_mps)) + 3.0 * unc.current_bias_sigma_mps
        own = max([float(np.hypot(*o.velocity)) for o in self.moving], default=0.0)
        grow = max([(o.growth if o.growth is not None
                     else self.scenario.growth_per_current * c_max) for o in self.moving],
                   default=0.0)
        self.prior_velocity_var = (unc.velocity_sigma_mps ** 2
                                   + unc.current_bias_sigma_mps ** 2
                                   + (unc.current_noise * self.world.current.max_speed) ** 2)
        # the replanner's tables never move a centre or grow a radius faster than this
        self.speed_cap_mps = own + c_max + 3.0 * unc.velocity_sigma_mps + 0.25
        self.growth_cap_mps = (grow * (1.0 + 3.0 * unc.growth_sigma) + self.scenario.k_sigma
                               * float(np.sqrt(self.prior_velocity_var)) + 0.25)
        self.planner = PlannerAdapter(self.world, self.start, self.goal, self.scenario.planner,
                                      speed_cap_mps=self.speed_cap_mps,
                                      growth_cap_mps=self.growth_cap_mps,
                                      horizon_factor=self.config.simulation.time_limit_factor)
        timings["planner_setup"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        self.plan = self.planner.mission_plan()
        from sim.trial import clearance_lookup

        self.clearance_lookup = clearance_lookup(grid)
        timings["mission_plan"] = time.perf_counter() - t1
        if not self.plan.feasible:
            name, val = self.plan.worst
            raise ScenarioError(f"{spec.source}: the mission plan violates {name} by "
                                f"{val:.3g}; no mission to fly")
        t1 = time.perf_counter()
        self._warm_up()
        timings["warm_up"] = time.perf_counter() - t1
        timings["total"] = time.perf_counter() - t0
        self.timings_s = timings

    def _warm_up(self) -> None:
        """One replan before any trial, so that every replan a trial times is warm
        (the replan's population sizes get their buffers and launch contexts)."""
        rp = self.config.replan
        if not rp.enabled:
            return
        c, r = self.planner.prior_tables(0.0)
        self.planner.replan(self.start, c, r, self.plan.xyz, seed=0,
                            population=rp.population, iterations=rp.iterations,
                            spread_m=rp.spread_m)

    @property
    def prior(self):
        """The forecast's obstacle tracks."""
        return self.world.obstacles

    def prior_velocity(self, j: int, xy) -> tuple:
        """(velocity (2,), growth) of obstacle j as the forecast has it at position xy."""
        n_s = len(self.static)
        if j < n_s:
            return np.zeros(2), 0.0
        ob = self.moving[j - n_s]
        c = self.world.current.sample(np.asarray(xy, float))
        v = np.asarray(ob.velocity, float) + (c if ob.drifts_with_current else 0.0)
        g = ob.growth if ob.growth is not None else \
            self.scenario.growth_per_current * float(np.hypot(*c))
        return v, float(g)


_CACHE: dict = {}


def cached_mission(spec: MissionSpec) -> Mission:
    """The process's :class:`Mission` for ``spec``, built on first use (Taichi is
    initialised then, once per process)."""
    m = _CACHE.get(spec.key)
    if m is None:
        m = _CACHE[spec.key] = Mission(spec)
    return m
