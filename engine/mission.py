"""The pipeline, chart -> grid -> world -> reference -> DE -> refinement, as one call.

:func:`plan_mission` plans every goal of a scenario and returns a :class:`MissionResult`;
it writes nothing. ``MissionResult.document()`` is path.json's content
(``engine.documents``); ``tools/`` writes it, the other files and the figures.

Stages, each reported to an optional ``progress`` callable as :class:`Progress` events:
"chart" (the chart image to an occupancy grid), "world" (current, obstacle tracks),
"kernel" (Taichi started and the search kernel compiled, or loaded from the offline
cache), "reference" (one graph search for every goal), "de" (per goal, per generation),
"refine" (per goal) and "evaluate". Independent work overlaps: on a first run the kernel
compiles in a separate process while the chart loads and the reference planner runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

WAYPOINT_SPACING_M = 10.0
"""The final path's vertices are at most this far apart (m)."""


@dataclass(frozen=True)
class Progress:
    """One progress event.

    Attributes:
        stage: "chart", "world", "kernel", "reference", "de", "refine", "evaluate" (and
            "figures" from the command line).
        goal: 1-based goal index for per-goal stages ("de", "refine"), else 0.
        done, total: units done and in all (generations for "de"; 0 or 1 otherwise).
        note: a short description ("loaded from the offline cache", "cost 1099.3").
        finished: the stage (for this goal) is over.
        seconds: its duration when finished.
    """

    stage: str
    goal: int = 0
    done: int = 0
    total: int = 1
    note: str = ""
    finished: bool = False
    seconds: float = 0.0


@dataclass
class GoalResult:
    """One goal's plan: the path flown, how it was found, and how it compares.

    Attributes:
        index: 1-based, in the scenario's order. goal: (3,) NED metres.
        xyz: (N, 3) the final path, vertices <= :data:`WAYPOINT_SPACING_M` apart.
        t: (N,) time of passage at each vertex (s).
        evaluation: ``engine.evaluate.PathEvaluation`` of ``xyz``.
        de: ``engine.de.DEResult``; plan: ``engine.planner.PlanResult``.
        de_xyz: DE's best path (its search samples) before refinement.
        refine: ``refine.nlp.RefineResult``, or None without refinement.
        reference: ``engine.reference.ReferenceResult``.
        source: "refined" or "de": which path ``xyz`` is.
    """

    index: int
    goal: np.ndarray
    xyz: np.ndarray
    t: np.ndarray
    evaluation: object
    de: object
    plan: object
    de_xyz: np.ndarray | None
    refine: object | None
    reference: object | None
    source: str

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
    """A planned mission.

    Attributes:
        scenario: the ``engine.scenario.Scenario`` planned.
        world: the ``engine.world.World`` the paths were judged in.
        resolved: the scenario with its random content drawn (JSON-ready dict).
        goals: one :class:`GoalResult` per goal, in order.
        timings_s: wall-clock seconds per stage ("grid", "world", "kernel",
            "reference", "de", "refine", "evaluate"; the command line adds "figures").
        backend: the Taichi backend used.
    """

    scenario: object
    world: object
    resolved: dict = field(default_factory=dict)
    goals: list = field(default_factory=list)
    timings_s: dict = field(default_factory=dict)
    backend: str = "cpu"

    def document(self, files=()) -> dict:
        """path.json's content (``engine.documents.mission_document``), JSON-ready;
        ``files``: the names written beside it."""
        from engine.documents import mission_document

        return mission_document(self, files)


class _Stages:
    """Times the stages into ``timings`` and reports them to ``progress``."""

    def __init__(self, timings: dict, progress):
        self.timings = timings
        self.progress = progress

    def report(self, event: Progress) -> None:
        if self.progress is not None:
            self.progress(event)

    def run(self, stage: str, key: str, fn, *, goal: int = 0, note=""):
        """Run ``fn()`` as ``stage`` (its time added to ``timings[key]``); ``note`` is a
        string or a function of the result."""
        self.report(Progress(stage, goal))
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        self.timings[key] = self.timings.get(key, 0.0) + dt
        self.report(Progress(stage, goal, 1, 1, note(out) if callable(note) else note,
                             finished=True, seconds=dt))
        return out


def _kernel_stage(arch: str, compiling) -> tuple[str, str]:
    """Start Taichi and make the search kernel ready: (backend, how)."""
    from engine.backend import init_taichi
    from engine.kernel import is_cached, warm_up

    backend = init_taichi(arch)
    how = "loaded from the offline cache" if is_cached(backend) else "compiled"
    if compiling is not None:
        compiling.wait()  # the background compile fills the cache; then it loads
        how = "compiled (in the background)"
    warm_up()
    return backend, how


def plan_mission(scenario, *, arch: str = "cpu", refine: bool = True, progress=None,
                 grid=None) -> MissionResult:
    """Plan every goal of a scenario.

    Args:
        scenario: an ``engine.scenario.Scenario`` (already validated).
        arch: Taichi backend ("cpu", "cuda", "vulkan", "auto").
        refine: run the CasADi/Ipopt refinement on DE's best path.
        progress: optional callable receiving :class:`Progress` events.
        grid: an ``OccupancyGrid`` to use instead of loading the scenario's chart.

    Returns:
        :class:`MissionResult`; the same scenario (seeds included) gives the same paths.

    Raises:
        maps.errors.InputError (and subclasses) for bad input: unreadable chart, a point on
        land, an unreachable goal, a current too strong to fly.
    """
    from engine.kernel import compile_in_background
    from engine.scenario import scenario_grid

    timings: dict[str, float] = {}
    stages = _Stages(timings, progress)
    compiling = compile_in_background(arch if arch != "auto" else "cpu") if arch in (
        "cpu", "auto") else None
    try:
        if grid is None:
            grid = stages.run("chart", "grid", lambda: scenario_grid(scenario),
                              note=lambda g: f"{g.shape[0]}x{g.shape[1]} px, "
                                             f"{g.meters_per_pixel:g} m/px")
        resolved, world = stages.run("world", "world", lambda: _world(scenario, grid))
        backend, how = stages.run("kernel", "kernel", lambda: _kernel_stage(arch, compiling),
                                  note=lambda r: r[1])
    finally:
        if compiling is not None and compiling.poll() is None:
            compiling.kill()
    start = np.asarray(scenario.start, float)
    goals = [np.asarray(g, float) for g in scenario.goals]
    # the reference planner: one graph search for every goal (it also proves each goal
    # reachable, or raises UnreachableError naming it, before the search starts)
    references = stages.run("reference", "reference", lambda: _references(world, start, goals))
    plans = [_plan_goal(stages, world, start, goal, ref, scenario.planner, k)
             for k, (goal, ref) in enumerate(zip(goals, references), start=1)]
    refined = _refine_all(stages, world, plans, scenario.planner) if refine else [None] * len(plans)
    result = MissionResult(scenario=scenario, world=world, resolved=resolved.to_dict(),
                           timings_s=timings, backend=backend)
    result.goals = stages.run("evaluate", "evaluate", lambda: [
        _goal_result(world, k, goal, ref, plan, ref_res)
        for k, (goal, ref, plan, ref_res) in enumerate(zip(goals, references, plans, refined),
                                                      start=1)])
    return result


def _world(scenario, grid):
    from engine.scenario import build_world, resolve_scenario

    resolved = resolve_scenario(scenario, grid)
    return resolved, build_world(scenario, grid, resolved=resolved)


def _references(world, start, goals):
    from engine.reference import ReferencePlanner

    return ReferencePlanner(world).plan_many(start, goals)


def _plan_goal(stages, world, start, goal, ref, settings, k):
    """DE for goal k, seeded from its reference route; per-generation progress."""
    from engine.planner import plan_path

    n_gen = int(settings.iterations)

    def cb(gen, best_cost, best_penalty):
        stages.report(Progress("de", k, gen, n_gen,
                               f"cost {best_cost:.1f}, penalty {best_penalty:.3g}"))

    def run():
        init = ref.xyz if settings.seed_from_reference else None
        return plan_path(world, start, goal, settings, init=init, callback=cb)

    return stages.run("de", "de", run, goal=k,
                      note=lambda p: f"{p.evaluation.time_s:.1f} s, search "
                                     f"{p.timings_s['search']:.2f} s")


def _refine_all(stages, world, plans, settings):
    """One refinement program for every goal, sized for the longest of DE's paths."""
    from refine.nlp import Refiner, program_n_samples

    longest = max(float(p.evaluation.length_m) for p in plans)
    refiner = Refiner(world, order=settings.spline_order,
                      n_samples=program_n_samples(longest, world.vehicle.safety_distance_m))
    return [stages.run("refine", "refine", lambda p=plan: refiner.solve(p.ctrl), goal=k,
                       note=lambda r: r.message)
            for k, plan in enumerate(plans, start=1)]


def _goal_result(world, k, goal, ref, plan, ref_res) -> GoalResult:
    """The final path of goal k (refined if that succeeded, else DE's), densified to
    :data:`WAYPOINT_SPACING_M` and judged."""
    from engine.evaluate import densify, evaluate_path

    if ref_res is not None and ref_res.success:
        xyz_final, source = ref_res.xyz, "refined"
    else:
        xyz_final, source = plan.xyz, "de"
    dense = densify(xyz_final, WAYPOINT_SPACING_M)
    ev = evaluate_path(world, dense)
    return GoalResult(index=k, goal=goal, xyz=dense, t=np.asarray(ev.t), evaluation=ev,
                      de=plan.de, plan=plan, de_xyz=plan.xyz, refine=ref_res, reference=ref,
                      source=source)
