"""The pipeline, chart -> grid -> world -> reference -> DE -> refine, as one call.

`plan_mission` returns a :class:`MissionResult` and writes nothing; the command line
(tools/plan_from_chart.py) turns it into files and figures.
"""

from __future__ import annotations

import importlib.metadata as md
import platform
import time
from dataclasses import dataclass, field

import numpy as np

from engine.evaluate import densify, evaluate_path
from engine.planner import plan_path
from engine.reference import ReferencePlanner
from engine.scenario import build_world, load_chart, resolve_scenario

WAYPOINT_SPACING_M = 10.0


@dataclass
class GoalResult:
    """One goal's plan: the path flown, how it was found, and how it compares."""

    index: int  # 1-based, in the scenario's order
    goal: np.ndarray  # (3,)
    xyz: np.ndarray  # (N, 3) final path, vertices <= 10 m apart
    t: np.ndarray  # (N,) time of passage at each vertex (s)
    evaluation: object  # engine.evaluate.PathEvaluation of xyz
    de: object  # engine.de.DEResult
    plan: object  # engine.planner.PlanResult
    de_xyz: np.ndarray | None  # DE's best path before refinement
    refine: object | None  # refine.nlp.RefineResult, or None with --no-refine
    reference: object | None  # engine.reference.ReferenceResult
    source: str  # "refined" or "de": which path xyz is

    @property
    def travel_time_s(self) -> float:
        return float(self.evaluation.time_s)

    @property
    def length_m(self) -> float:
        return float(self.evaluation.length_m)

    @property
    def reference_xyz(self):
        return None if self.reference is None else self.reference.xyz

    @property
    def reference_time_s(self):
        return None if self.reference is None else float(self.reference.time_s)


@dataclass
class MissionResult:
    scenario: object  # engine.scenario.Scenario
    world: object  # engine.world.World
    resolved: dict = field(default_factory=dict)  # the scenario with random content drawn
    goals: list = field(default_factory=list)
    timings_s: dict = field(default_factory=dict)
    backend: str = "cpu"


def package_versions() -> dict:
    out = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "taichi", "casadi", "scikit-learn",
                 "opencv-python-headless", "matplotlib", "auv-de-planner"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def plan_mission(scenario, *, arch: str = "cpu", refine: bool = True, progress=None,
                 grid=None) -> MissionResult:
    """Plan every goal of a scenario.

    Args:
        scenario: an engine.scenario.Scenario (already validated).
        arch: Taichi backend ("cpu", "cuda", "vulkan", "auto").
        refine: run the CasADi/Ipopt refinement on DE's best path.
        progress: optional callable(stage: str, goal_index: int, generation: int,
            n_generations: int, best_cost: float, best_penalty: float) for progress display.
        grid: an OccupancyGrid to use instead of loading the scenario's chart.

    Raises:
        maps.errors.InputError (and subclasses) for bad input: unreadable chart, a point on
        land, an unreachable goal, a current too strong to fly.
    """
    from engine.backend import init_taichi

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if grid is None:
        grid = load_chart(scenario)
    timings["grid"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    resolved = resolve_scenario(scenario, grid)
    scenario = resolved.scenario  # positions given as lat/lon, now in NED on the chart
    world = build_world(scenario, grid, resolved=resolved)
    timings["world"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    backend = init_taichi(arch)
    timings["taichi_init"] = time.perf_counter() - t0

    start = np.asarray(scenario.start, float)
    settings = scenario.planner
    result = MissionResult(scenario=scenario, world=world, resolved=resolved.to_dict(),
                           timings_s=timings, backend=backend)
    # the reference planner: one graph search for every goal (it also proves each goal
    # reachable, or raises UnreachableError naming it, before the search starts)
    t0 = time.perf_counter()
    references = ReferencePlanner(world).plan_many(start, scenario.goals)
    timings["reference"] = time.perf_counter() - t0
    plans = []
    for k, (goal, ref) in enumerate(zip(scenario.goals, references), start=1):
        goal = np.asarray(goal, float)

        def cb(gen, best_cost, best_penalty, _k=k):
            if progress is not None:
                progress("de", _k, gen, settings.iterations, best_cost, best_penalty)

        t0 = time.perf_counter()
        init = ref.xyz if settings.seed_from_reference else None
        plans.append(plan_path(world, start, goal, settings, init=init, callback=cb))
        timings["de"] = timings.get("de", 0.0) + time.perf_counter() - t0

    refined = [None] * len(plans)
    if refine and plans:
        from refine.nlp import Refiner, default_n_samples

        t0 = time.perf_counter()
        # one program for every goal, sampled for the longest of DE's paths
        longest = max(float(p.evaluation.length_m) for p in plans)
        refiner = Refiner(world, order=settings.spline_order,
                          n_samples=default_n_samples(longest,
                                                      world.vehicle.safety_distance_m))
        for k, plan in enumerate(plans):
            refined[k] = refiner.solve(plan.ctrl)
            if progress is not None:
                progress("refine", k + 1, 0, 0, float("nan"), float("nan"))
        timings["refine"] = time.perf_counter() - t0

    for k, (goal, ref, plan, ref_res) in enumerate(
            zip(scenario.goals, references, plans, refined), start=1):
        if ref_res is not None and ref_res.success:
            xyz_final, source = ref_res.xyz, "refined"
        else:
            xyz_final, source = plan.xyz, "de"
        t0 = time.perf_counter()
        dense = densify(xyz_final, WAYPOINT_SPACING_M)
        ev = evaluate_path(world, dense)
        timings["evaluate"] = timings.get("evaluate", 0.0) + time.perf_counter() - t0
        result.goals.append(GoalResult(
            index=k, goal=np.asarray(goal, float), xyz=dense, t=np.asarray(ev.t),
            evaluation=ev, de=plan.de, plan=plan, de_xyz=plan.xyz, refine=ref_res,
            reference=ref, source=source))
    return result
