"""The pipeline, chart -> grid -> world -> reference -> DE -> refinement, as one call.

:func:`plan_mission` plans every goal of a scenario and returns a :class:`MissionResult`;
it writes nothing. ``MissionResult.document()`` is path.json's content
(``engine.documents``); ``tools/`` writes it, the other files and the figures.

Stages, each reported to an optional ``progress`` callable as :class:`Progress` events:
"chart" (the chart image to an occupancy grid), "world" (current, obstacle tracks),
"kernel" (Taichi started and the search kernel compiled, or loaded from the offline
cache), "reference" (one graph search for every goal), "de" (per goal, per generation),
"refine" (per goal) and "evaluate".

Independent work overlaps (``workers=2``, the default on a machine with two or more
CPUs): a helper process loads the chart and builds the world while this one starts
Taichi and readies the kernel; with several goals it searches each goal's alternative
routes while this one runs the main search of them all (the same routes as one process
finds); it builds the refinement's program while this one runs DE, and refines each goal
as its DE plan arrives. (Threads would not overlap: Taichi and CasADi hold the
interpreter lock while they compile.) With ``workers=1`` everything runs here, one stage
after the other, with the same results. ``timings_s`` holds each stage's wall-clock
seconds where it ran ("reference": this process's search and its wait for goal 1's
alternatives), so with a helper their sum exceeds the wall time.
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

    def document(self, files=(), **sections) -> dict:
        """path.json's content (``engine.documents.mission_document``; ``sections``: its
        ``checks``, ``exports``, ``manifest``), JSON-ready; ``files``: the names written
        beside it."""
        from engine.documents import mission_document

        return mission_document(self, files, **sections)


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


def default_workers() -> int:
    """2 where the machine has two or more CPUs, else 1 (see the module notes)."""
    import os

    return 2 if (os.cpu_count() or 1) >= 2 else 1


def plan_mission(scenario, *, arch: str = "cpu", refine: bool = True, progress=None,
                 grid=None, workers: int | None = None, while_waiting=None,
                 while_refining=None, on_world=None) -> MissionResult:
    """Plan every goal of a scenario.

    Args:
        scenario: an ``engine.scenario.Scenario`` (already validated).
        arch: Taichi backend ("cpu", "cuda", "vulkan", "auto").
        refine: run the CasADi/Ipopt refinement on DE's best path.
        progress: optional callable receiving :class:`Progress` events.
        grid: an ``OccupancyGrid`` to use instead of loading the scenario's chart.
        workers: 2 to overlap independent stages in a helper process, 1 to run every
            stage here (default :func:`default_workers`); the results are the same.
        while_waiting: optional callable run once while this process would otherwise
            wait for the helper (e.g. importing what the caller needs next).
        while_refining: optional callable run once after the last goal's DE, before the
            refinement's results are waited for (without refinement: before the final
            evaluation), with the mission as DE planned it: a :class:`MissionResult`
            whose goals hold DE's paths (source "de"), before any refinement (e.g. to
            start drawing what the refinement does not change). It must not keep this
            process busy long (start a process); what it returns is ignored.
        on_world: optional callable run once as soon as the world is built, before the
            reference planner, with a :class:`MissionResult` holding the (resolved)
            scenario and the world and no goals (e.g. to start drawing what needs only
            the chart). The same rules as ``while_refining``.

    Returns:
        :class:`MissionResult`; the same scenario (seeds included) gives the same paths.

    Raises:
        maps.errors.InputError (and subclasses) for bad input: unreadable chart, a point on
        land, an unreachable goal, a current too strong to fly.
    """
    from engine.kernel import is_cached

    workers = default_workers() if workers is None else int(workers)
    timings: dict[str, float] = {}
    stages = _Stages(timings, progress)
    helper = None
    if workers >= 2:
        # on a first run the kernel compiles here for seconds: the helper then runs the
        # reference planner too
        helper = _Helper.start(scenario, grid, refine,
                               reference=not is_cached("cpu" if arch == "auto" else arch))
    try:
        return _plan(scenario, arch, refine, grid, stages, helper, while_waiting,
                     while_refining, on_world)
    finally:
        if helper is not None:
            helper.close()


def _plan(scenario, arch, refine, grid, stages, helper, while_waiting,
          while_refining=None, on_world=None) -> MissionResult:
    from engine.kernel import compile_in_background
    from engine.scenario import scenario_grid

    settings = scenario.planner
    if helper is not None:
        # the helper loads the chart and builds the world while Taichi starts here
        backend, how = stages.run("kernel", "kernel", lambda: _kernel_stage(arch, None),
                                  note=lambda r: r[1])
        _import_ahead()
        from engine.planner import prepare_search
        prepare_search(scenario)  # the search's kernel form too, where it will run over threads
        if while_waiting is not None:
            while_waiting()
        grid, resolved, world = helper.world(stages)
    else:
        compiling = compile_in_background(arch if arch != "auto" else "cpu") if arch in (
            "cpu", "auto") else None
        try:
            if grid is None:
                grid = stages.run("chart", "grid", lambda: scenario_grid(scenario),
                                  note=_grid_note)
            resolved, world = stages.run("world", "world", lambda: _world(scenario, grid))
            backend, how = stages.run("kernel", "kernel",
                                      lambda: _kernel_stage(arch, compiling),
                                      note=lambda r: r[1])
        finally:
            if compiling is not None and compiling.poll() is None:
                compiling.kill()
    scenario = resolved.scenario  # positions given as lat/lon, now in NED on the chart
    if on_world is not None:
        on_world(MissionResult(scenario=scenario, world=world, resolved=resolved.to_dict(),
                               timings_s=dict(stages.timings), backend=backend))
    start = np.asarray(scenario.start, float)
    goals = [np.asarray(g, float) for g in scenario.goals]
    # the reference planner: one graph search for every goal (it also proves each goal
    # reachable, or raises UnreachableError naming it, before the search starts)
    if helper is not None and helper.reference:
        (references,) = helper.references(stages)
    elif helper is not None and _speculates(helper.reference, goals):
        # one goal: the helper computes the alternatives' fine routes ahead (from its own
        # coarse searches) while this process searches the main route; this one's
        # selection takes them, or computes what it has not started (the same routes)
        ahead = _HelperAhead(helper, stages)
        try:
            references = stages.run("reference", "reference",
                                    lambda: _references(world, start, goals, ahead=ahead))
        finally:
            ahead.close()
    elif helper is not None and len(goals) > 1:
        # every goal's alternatives are searched in the helper, one goal after the other,
        # from the moment its world is sent (_helper_main), while this process starts
        # Taichi and then runs the main search of them all; goal 1's are waited for here,
        # the others' before their goal's DE
        references = stages.run("reference", "reference",
                                lambda: _references(world, start, goals,
                                                    alternatives=helper.alternatives(stages),
                                                    wanted=1))
    else:
        references = stages.run("reference", "reference",
                                lambda: _references(world, start, goals))
    if refine:
        # the program's size needs the first goal's seeded control points (a spline fit of
        # its reference route: ~1 s at 24 km), so the helper works it out itself
        route, longest = references[0].xyz, max(float(r.length_m) for r in references)
        refiner = (helper.refiner(start, goals[0], route, longest) if helper is not None
                   else _LocalRefiner(world, *_program_size(world, start, goals[0], route,
                                                            longest, settings)))
    plans = []
    for k, (goal, ref) in enumerate(zip(goals, references), start=1):
        if "alternatives" not in ref.stats:  # from the helper (a wait, if any, counted
            t0 = time.perf_counter()         # as the reference planner's)
            _attach_alternatives(ref, next(references.pending))
            stages.timings["reference"] += time.perf_counter() - t0
        plans.append(_plan_goal(stages, world, start, goal, ref, settings, k))
        if refine:
            refiner.submit(k, plans[-1].ctrl)
    result = MissionResult(scenario=scenario, world=world, resolved=resolved.to_dict(),
                           timings_s=stages.timings, backend=backend)
    if while_refining is not None:
        so_far = MissionResult(scenario=scenario, world=world, resolved=result.resolved,
                               timings_s=dict(stages.timings), backend=backend)
        so_far.goals = [_goal_result(world, k, goal, ref, plan, None) for k, (goal, ref, plan)
                        in enumerate(zip(goals, references, plans), start=1)]
        while_refining(so_far)
    refined = refiner.results(stages) if refine else [None] * len(plans)
    result.goals = stages.run("evaluate", "evaluate", lambda: [
        _goal_result(world, k, goal, ref, plan, ref_res)
        for k, (goal, ref, plan, ref_res) in enumerate(zip(goals, references, plans, refined),
                                                      start=1)])
    return result


def _import_ahead() -> None:
    """Import what the reference planner and DE need here (SciPy's graph, image and
    spatial modules among them: ~0.8 s) while the helper still loads the chart, not at
    the start of those stages."""
    import scipy.spatial  # noqa: F401 - the seeds' fit (engine.planner.route_deviation_m)

    import engine.evaluate  # noqa: F401
    import engine.fitness  # noqa: F401
    import engine.planner  # noqa: F401
    import engine.reference  # noqa: F401


def _grid_note(g) -> str:
    return f"{g.shape[0]}x{g.shape[1]} px, {g.meters_per_pixel:g} m/px"


def _world(scenario, grid):
    from engine.scenario import build_world, resolve_scenario

    resolved = resolve_scenario(scenario, grid)
    # positions given as lat/lon are now NED metres on the chart: resolved.scenario
    return resolved, build_world(resolved.scenario, grid, resolved=resolved)


N_ALTERNATIVES = 4
"""Routes per goal the DE is seeded with: the reference route and up to this many minus
one of ``ReferencePlanner.plan_alternatives``' other routes (other sides of islands)."""


def _references(world, start, goals, n_routes: int = N_ALTERNATIVES, *,
                alternatives=None, wanted: int | None = None, ahead=None):
    """The reference route of every goal (one search), each with its alternatives'
    routes in ``stats["alternatives"]`` ((M, 3) arrays, fastest first; the DE's other
    seeds). With one goal the alternatives' search is the main one too.

    ``alternatives``: an iterator of the goals' alternatives, in goal order, each as
    :func:`_alternatives` gives it, searched elsewhere (the helper process) while this
    process runs the main search; ``wanted``: how many goals' to take from it now (the
    rest wait in the returned list's ``pending``, an iterator, for
    :func:`_attach_alternatives`). ``ahead``: with one goal, the alternatives' fine
    routes computed ahead elsewhere (``ReferencePlanner.plan_alternatives``' argument).
    The routes are the same either way."""
    from engine.reference import ReferencePlanner

    planner = ReferencePlanner(world)
    if alternatives is not None:
        refs = _RouteList(planner.plan_many(start, goals))
        refs.pending = alternatives
        for ref in refs[:len(refs) if wanted is None else wanted]:
            _attach_alternatives(ref, next(alternatives))
        return refs
    if len(goals) == 1 and n_routes > 1:
        main, *alts = planner.plan_alternatives(start, goals[0], n_routes, ahead=ahead)
        refs = [main]
        routes = [_route_arrays(alts)]
    else:
        refs = planner.plan_many(start, goals)
        routes = [_alternatives(planner, start, g, n_routes) for g in goals]
    for ref, alts in zip(refs, routes):
        _attach_alternatives(ref, alts)
    return refs


class _RouteList(list):
    """The reference routes, with ``pending``: the alternatives still to come."""

    pending = iter(())


def _speculates(reference: bool, goals) -> bool:
    """Whether the helper computes the alternatives' fine routes ahead
    (:func:`_speculate`, :class:`_HelperAhead`): one goal, and the main process searches
    the references."""
    return not reference and len(goals) == 1 and N_ALTERNATIVES > 1


class _HelperAhead:
    """In the main process: ``plan_alternatives``' ``ahead`` from the helper's
    :func:`_speculate`. A candidate the helper has started is waited for (it always
    finishes and sends it); one it has not is computed here, and the helper told so.
    A helper that has gone is not written to again (this process then computes the
    rest; the helper's error, if it sent one, is raised when it is read)."""

    def __init__(self, helper, stages):
        self.helper, self.stages = helper, stages
        self.started, self.got, self.failed = set(), {}, False
        self._listed = None

    def _send(self, *message) -> None:
        if self.failed:
            return
        try:
            self.helper.conn.send(message)
        except (BrokenPipeError, ConnectionResetError):
            self.failed = True

    def coarse(self, portable) -> None:
        self._send("coarse", portable)

    def main_route(self, waypoints) -> None:
        self._send("main_route", np.asarray(waypoints, float))

    def _read(self, block: bool) -> None:
        conn = self.helper.conn
        while block or conn.poll():
            block = False
            kind, payload = self.helper._next(self.stages)
            if kind == "alt_classes":
                self._listed = tuple(payload)
            elif kind == "alt_start":
                self.started.add(payload[0])
            elif kind == "alt":
                self.got[payload[0]] = payload[1]
            elif kind == "alt_failed":
                self.failed = True

    def listed(self):
        """The candidates the helper listed and its islands (the same as made here), if
        they have come."""
        self._read(block=False)
        return self._listed

    def fetch(self, search, i: int) -> None:
        self._read(block=False)
        while i in self.started and i not in self.got and not self.failed:
            self._read(block=True)
        if i in self.got:
            search.provide(i, self.got.pop(i))
        else:
            self._send("taking", i)

    def close(self) -> None:
        """The selection is done (or failed): the helper stops speculating."""
        try:
            self._read(block=False)  # what has come (the pipe's buffer stays free)
        finally:
            self._send("alternatives_done")


class _SpeculationChannel:
    """In the helper: ``AlternativeSearch.speculate``'s channel over the pipe."""

    def __init__(self, conn):
        self.conn = conn
        self.coarse, self.main, self.taken = None, None, set()
        self.stopped = self.quit = False

    def update(self, block: bool) -> None:
        while not self.stopped and (block or self.conn.poll()):
            block = False
            kind, *payload = self.conn.recv()
            if kind == "coarse":
                self.coarse = payload[0]
            elif kind == "main_route":
                self.main = payload[0]
            elif kind == "taking":
                self.taken.add(payload[0])
            elif kind in ("alternatives_done", "done"):
                self.stopped, self.quit = True, kind == "done"

    def started(self, i: int) -> None:
        self.conn.send(("alt_start", i))

    def done(self, i: int, record) -> None:
        self.conn.send(("alt", i, record))


def _speculate(conn, world, scenario, while_idle=None) -> bool:
    """In the helper, with one goal: the alternatives' fine routes computed ahead for the
    main process (``AlternativeSearch.speculate``), until it has them all, on the main
    process's coarse graph and searches (sent as soon as they are done: this process
    does not build them again, it only waits for them; ``while_idle`` is run once if
    they have not come by the time this process is ready for them). A failure here
    only says so (the main process then computes them all, and meets any error of its
    own). True when the main process has closed the helper meanwhile."""
    from engine.reference import ReferencePlanner

    channel = _SpeculationChannel(conn)
    try:
        planner = ReferencePlanner(world)
        planner._island_rays()  # the routes' classes: while the coarse graph is built
        channel.update(block=False)
        if channel.coarse is None and while_idle is not None:
            while_idle()
        while channel.coarse is None and not channel.stopped:
            channel.update(block=True)
        if channel.stopped:
            return channel.quit
        search = planner.alternative_search(
            np.asarray(scenario.start, float), np.asarray(scenario.goals[0], float),
            N_ALTERNATIVES, coarse=channel.coarse)
        conn.send(("alt_classes", search.classes, planner._islands))
        search.speculate(channel)
    except (BrokenPipeError, ConnectionResetError, EOFError):
        raise
    except Exception:  # noqa: BLE001 - the main process computes them itself
        conn.send(("alt_failed",))
    return channel.quit


def _route_arrays(results) -> tuple[list, list]:
    return [r.xyz for r in results], [float(r.time_s) for r in results]


def _alternatives(planner, start, goal, n_routes: int = N_ALTERNATIVES) -> tuple[list, list]:
    """The routes of ``goal`` other than its reference route, as (xyz arrays, travel
    times): ``plan_alternatives`` without its first."""
    if n_routes <= 1:
        return [], []
    return _route_arrays(planner.plan_alternatives(start, goal, n_routes)[1:])


def _attach_alternatives(ref, alternatives) -> None:
    xyz, times = alternatives
    ref.stats["alternatives"] = list(xyz)
    ref.stats["alternative_times_s"] = list(times)


def _program_size(world, start, goal, route, longest, settings
                  ) -> tuple[int, int, int, float]:
    """The refinement for every goal: (control points, samples, spline order) of the
    whole-path program, and the longest reference route (m), which says whether the
    whole-path program or the windows (``refine.windowed.PathRefiner``) are built ahead.
    Control points: twice the knot spans of the first goal's DE spline (the count its
    search will use, ``engine.planner.seeded_control_points`` of its reference ``route``
    (N, 3) from ``start`` to ``goal``); samples: about one per safety distance along the
    ``longest`` reference route (m; known before the search, so the program can be built
    while it runs)."""
    from engine.planner import seeded_control_points
    from refine.nlp import default_n_ctrl, program_n_samples

    n_free = int(settings.control_points)
    if settings.seed_from_reference:
        n_free, _ = seeded_control_points(world, start, goal, settings, [route])
    return (default_n_ctrl(n_free + 2, settings.spline_order),
            program_n_samples(longest, world.vehicle.safety_distance_m),
            int(settings.spline_order), float(longest))


def _plan_goal(stages, world, start, goal, ref, settings, k):
    """DE for goal k, seeded from its reference route and that route's alternatives
    (``_references``); per-generation progress."""
    from engine.planner import plan_path

    n_gen = int(settings.iterations)

    def cb(gen, best_cost, best_penalty):
        stages.report(Progress("de", k, gen, n_gen,
                               f"cost {best_cost:.1f}, penalty {best_penalty:.3g}"))

    def run():
        # the reference route first, then its alternatives (other sides of islands)
        init = ([ref.xyz] + list(ref.stats.get("alternatives", []))
                if settings.seed_from_reference else None)
        return plan_path(world, start, goal, settings, init=init, callback=cb)

    return stages.run("de", "de", run, goal=k,
                      note=lambda p: f"{p.evaluation.time_s:.1f} s, search "
                                     f"{p.timings_s['search']:.2f} s")


def _refine_note(r) -> str:
    return r.message + (f" [windows on {r.processes} processes]" if r.processes > 1 else "")


class _LocalRefiner:
    """The refinement run here: one refiner for every goal (the whole-path program or
    the windows, each built once), each goal solved when asked."""

    def __init__(self, world, n_ctrl, n_samples, order, length_m):
        from refine.windowed import PathRefiner

        self.refiner = PathRefiner(world, n_ctrl, n_samples, order=order)
        self.pending = []

    def submit(self, k, ctrl):
        self.pending.append((k, ctrl))

    def results(self, stages):
        return [stages.run("refine", "refine", lambda c=ctrl: self.refiner.solve(c), goal=k,
                           note=_refine_note) for k, ctrl in self.pending]


def _goal_result(world, k, goal, ref, plan, ref_res) -> GoalResult:
    """The final path of goal k (refined if that succeeded, else DE's), densified to
    :data:`WAYPOINT_SPACING_M` and judged."""
    from engine.evaluate import densify, evaluate_path

    if ref_res is not None and ref_res.success:
        xyz_final, source = ref_res.xyz, "refined"
    else:  # DE's spline at <= 2 m, as its own check judged it (the search samples'
        # polyline would put each bend's turn into a corner)
        xyz_final, source = plan.dense_xyz, "de"
    dense = densify(xyz_final, WAYPOINT_SPACING_M)
    ev = evaluate_path(world, dense)
    return GoalResult(index=k, goal=goal, xyz=dense, t=np.asarray(ev.t), evaluation=ev,
                      de=plan.de, plan=plan, de_xyz=plan.xyz, refine=ref_res, reference=ref,
                      source=source)


# --- the helper process -------------------------------------------------------------------
class HelperError(RuntimeError):
    """The helper process ended without an answer."""


_SHARED_MIN_BYTES = 1 << 20
"""Arrays at least this large travel to the main process in a shared memory file
(:func:`_send_shared`) instead of through the pipe."""


def _send_shared(conn, kind: str, *payload, behind: bool = False):
    """Send ``(kind, *payload)`` over ``conn`` with its large arrays (the 24 km world's
    grid and current: ~100 MB) in an anonymous shared memory file (``os.memfd_create``)
    whose descriptor goes along: the main process maps them instead of reading them
    through the pipe (:func:`_receive_shared`). The same objects, value for value; where
    no memfd or descriptor passing exists, or nothing is large, a plain ``conn.send``.

    ``behind``: everything is pickled (and the shared file written) here, and only the
    pipe's writes, which block until the main process reads (the default world's 2 MB
    are ten times a socket's buffer), go on in a thread: the :class:`_Behind` returned;
    nothing else may be sent before its ``join()``. Otherwise None, once all is sent."""
    import os
    import pickle
    from multiprocessing.reduction import ForkingPickler

    large = []

    def out_of_band(buf):
        if buf.raw().nbytes >= _SHARED_MIN_BYTES:
            large.append(buf)
            return False  # sent out of band
        return True

    fd = None
    if hasattr(os, "memfd_create") and hasattr(conn, "fileno"):
        data = pickle.dumps(payload, protocol=5, buffer_callback=out_of_band)
    if not large:  # what conn.send((kind, *payload)) would write
        message = ForkingPickler.dumps((kind, *payload))
    else:
        sizes, offsets, readonly, total = [], [], [], 0
        for buf in large:
            readonly.append(buf.raw().readonly)
            n = buf.raw().nbytes
            offsets.append(total)
            sizes.append(n)
            total += -(-n // 64) * 64  # each array 64-byte aligned
        fd = os.memfd_create("auv-plan-world", os.MFD_CLOEXEC)
        try:
            os.ftruncate(fd, total)
            with open(fd, "r+b", closefd=False) as f:
                for buf, off in zip(large, offsets):
                    f.seek(off)
                    f.write(buf.raw())
            message = ForkingPickler.dumps(("shared", kind, data, offsets, sizes, readonly,
                                            total))
        except BaseException:
            os.close(fd)
            raise

    def write():
        try:
            conn.send_bytes(message)
            if fd is not None:
                from multiprocessing.reduction import send_handle

                send_handle(conn, fd, os.getppid())
        finally:
            if fd is not None:
                os.close(fd)  # the descriptor in flight is the receiver's own copy

    if not behind:
        write()
        return None
    return _Behind(write)


class _Behind:
    """``write()`` run in a thread; ``join()`` waits for it and raises what it raised."""

    def __init__(self, write):
        import threading

        self.error = None

        def run():
            try:
                write()
            except BaseException as exc:  # noqa: BLE001 - raised again by join()
                self.error = exc

        self.thread = threading.Thread(target=run, name="auv-plan-send", daemon=True)
        self.thread.start()

    def busy(self) -> bool:
        return self.thread.is_alive()

    def join(self) -> None:
        self.thread.join()
        if self.error is not None:
            error, self.error = self.error, None
            raise error


def _receive_shared(conn, kind, data, offsets, sizes, readonly, total) -> tuple:
    """The ``(kind, *payload)`` that :func:`_send_shared` sent: its large arrays map the
    shared file, read-only where the sender's were, mapped private (copy on write): a
    write stays this process's own, and a child forked from it later (the figures'
    drawing children) keeps its own copy-on-write pages as with any other array."""
    import mmap
    import os
    import pickle
    from multiprocessing.reduction import recv_handle

    fd = recv_handle(conn)
    try:
        mem = mmap.mmap(fd, total, access=mmap.ACCESS_COPY)
    finally:
        os.close(fd)
    view = memoryview(mem)
    buffers = [view[off:off + n].toreadonly() if ro else view[off:off + n]
               for off, n, ro in zip(offsets, sizes, readonly)]
    return (kind, *pickle.loads(data, buffers=buffers))


class _Helper:
    """The main process's side of the helper (:func:`_helper_main`): messages over a
    pipe; progress events and timings forwarded as they arrive; an exception raised
    there is raised here."""

    def __init__(self, process, conn, reference: bool):
        self.process, self.conn, self.reference = process, conn, reference

    @classmethod
    def start(cls, scenario, grid, refine: bool, reference: bool) -> "_Helper":
        import multiprocessing as mp
        import sys

        # fork while this process has no Taichi threads (fast: nothing to import again);
        # spawn a fresh interpreter otherwise
        method = ("fork" if "taichi" not in sys.modules and "fork" in mp.get_all_start_methods()
                  else "spawn")
        ctx = mp.get_context(method)
        here, there = ctx.Pipe()
        process = ctx.Process(target=_helper_main,
                              args=(there, scenario, grid, refine, reference, here),
                              daemon=True, name="auv-plan-helper")
        process.start()
        there.close()
        return cls(process, here, reference)

    def _next(self, stages):
        """The next message: (kind, payload list) (progress forwarded, timings added,
        an error raised)."""
        try:
            kind, *payload = self.conn.recv()
            if kind == "shared":
                kind, *payload = _receive_shared(self.conn, *payload)
        except EOFError:
            raise HelperError("the planner's helper process ended unexpectedly "
                              f"(exit code {self.process.exitcode})") from None
        if kind == "progress":
            stages.report(payload[0])
        elif kind == "timing":
            key, seconds = payload
            stages.timings[key] = stages.timings.get(key, 0.0) + seconds
        elif kind == "error":
            raise payload[0]
        return kind, payload

    def _receive(self, stages, want: str):
        """Messages until one of kind ``want``: its payload (see :meth:`_next`)."""
        while True:
            kind, payload = self._next(stages)
            if kind == want:
                return payload

    def world(self, stages):
        return self._receive(stages, "world")

    def references(self, stages):
        return self._receive(stages, "reference")

    def alternatives(self, stages):
        """An iterator of the goals' alternatives, in goal order, each received when
        asked for."""
        k = 0
        while True:
            k += 1
            got, routes = self._receive(stages, "alternatives")
            if got != k:
                raise HelperError(f"the helper sent goal {got}'s alternatives for goal {k}'s")
            yield routes

    def refiner(self, start, goal, route, longest) -> "_Helper":
        """The helper sizes (:func:`_program_size`) and builds the refinement's program."""
        self.conn.send(("refine", np.asarray(start, float), np.asarray(goal, float),
                        np.asarray(route, float), float(longest)))
        self.n_submitted = 0
        return self

    def submit(self, k, ctrl):
        self.conn.send(("solve", k, np.asarray(ctrl)))
        self.n_submitted += 1

    def results(self, stages):
        return [self._receive(stages, "refined")[1] for _ in range(self.n_submitted)]

    def close(self):
        try:
            self.conn.send(("done",))
        except (OSError, ValueError):
            pass
        # nothing more is read here: a helper still writing (the world, unread when this
        # process failed early) gets a broken pipe at once instead of waiting for a reader
        # (children forked since hold copies of this end, so closing it would not do)
        try:
            import os
            import socket

            end = socket.socket(fileno=os.dup(self.conn.fileno()))
            try:
                end.shutdown(socket.SHUT_RD)
            finally:
                end.close()
        except (OSError, ValueError, AttributeError):
            pass
        self.process.join(timeout=5)
        if self.process.is_alive():
            self.process.kill()
        self.conn.close()


def _import_refiner() -> None:
    import refine.windowed  # noqa: F401 - imported while the main process works


def _streams_to_fds() -> None:
    """In the helper: Python-level writes to sys.stdout / sys.stderr go to this process's
    file descriptors 1 and 2. A forked helper inherits the caller's stream objects, which
    the front door points at the terminal while it collects the descriptors' C-level
    output (shown with -v); CasADi writes its warnings through sys.stderr, so without this
    an Ipopt start that fails printed three CasADi lines on a quiet run. Where the
    streams already are those descriptors (a spawned helper) nothing changes."""
    import io
    import os
    import sys

    for fd, name in ((1, "stdout"), (2, "stderr")):
        stream = getattr(sys, name)
        try:
            if stream is not None and stream.fileno() == fd:
                continue
        except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
            pass
        try:
            setattr(sys, name, open(os.dup(fd), "w", buffering=1, encoding="utf-8",
                                    errors="backslashreplace"))
        except OSError:
            pass  # no such descriptor: leave the stream as it is


def _helper_main(conn, scenario, grid, refine: bool, reference: bool, ours=None) -> None:
    """The helper process: the chart and the world, sent back (and the reference routes
    if ``reference``; else, with several goals, every goal's alternatives, unasked, the
    world still being written meanwhile); then, if asked, the refinement program built
    and each goal refined as its DE plan arrives. It ends quietly once the main process has gone.

    ``ours``: the main process's end of the pipe, closed here first (a forked helper
    inherits it; holding it, a send to a main process that has gone would block for ever
    instead of failing)."""
    from engine.scenario import scenario_grid

    if ours is not None:
        ours.close()
    _streams_to_fds()
    timings: dict = {}
    behind = None  # the world, while it is still being written to the pipe
    held = []  # progress and timings sent meanwhile: they follow it

    def flush():
        """The world's writes waited for, then what was held back sent."""
        nonlocal behind
        if behind is not None:
            pending, behind = behind, None
            pending.join()
        for m in held:
            conn.send(m)
        held.clear()

    def send(message, wait: bool = True):
        if not wait and behind is not None and behind.busy():
            held.append(message)
            return
        flush()
        conn.send(message)

    stages = _Stages(timings, lambda ev: send(("progress", ev), wait=False))

    def send_timings():
        for key, seconds in timings.items():
            send(("timing", key, seconds), wait=False)
        timings.clear()

    try:
        if grid is None:
            grid = stages.run("chart", "grid", lambda: scenario_grid(scenario), note=_grid_note)
        resolved, world = stages.run("world", "world", lambda: _world(scenario, grid))
        send_timings()
        # written while the main process, still starting Taichi, has not read it: the
        # reference search (or the alternatives') starts now, not once it has
        behind = _send_shared(conn, "world", grid, resolved, world, behind=True)
        scenario = resolved.scenario  # positions given as lat/lon, now in NED
        start = np.asarray(scenario.start, float)
        goals = [np.asarray(g, float) for g in scenario.goals]
        if reference:
            refs = stages.run("reference", "reference", lambda: _references(world, start, goals))
            send_timings()
            send(("reference", refs))
        elif len(goals) > 1:
            # every goal's alternatives at once, unasked: the main process still starts
            # Taichi and imports when the world is sent, and takes them in goal order
            # while it runs the main search of them all (_plan)
            from engine.reference import ReferencePlanner

            planner = ReferencePlanner(world)
            for k, goal in enumerate(goals, start=1):
                send(("alternatives", k, _alternatives(planner, start, goal)))
        elif _speculates(reference, scenario.goals):
            flush()  # the world written before this channel is used (one writer at a time)
            if _speculate(conn, world, scenario,
                          while_idle=_import_refiner if refine else None):
                return  # closed meanwhile
        if refine:
            _import_refiner()
        refiner = None
        while True:
            kind, *payload = conn.recv()
            if kind == "done":
                return
            flush()  # done by now (the main process asks after reading the world): no
            # thread is left when the refinement's windows fork their workers
            if kind == "refine":
                from refine.windowed import PathRefiner

                t0 = time.perf_counter()
                n_ctrl, n_samples, order, length_m = _program_size(world, *payload,
                                                                   scenario.planner)
                refiner = PathRefiner(world, n_ctrl, n_samples, order=order)
                refiner.build_for(length_m)
                timings["refine"] = time.perf_counter() - t0
            elif kind == "solve":
                k, ctrl = payload
                res = stages.run("refine", "refine", lambda: refiner.solve(ctrl), goal=k,
                                 note=_refine_note)
                send_timings()
                send(("refined", k, res))
    except (BrokenPipeError, ConnectionResetError, EOFError):
        return  # the main process has gone: nobody to tell
    except BaseException as exc:  # noqa: BLE001 - every failure goes back to the caller
        try:
            send(("error", exc))
        except (BrokenPipeError, ConnectionResetError):
            return
        except Exception:  # noqa: BLE001 - unpicklable: say what it was
            try:
                send(("error", HelperError(f"{type(exc).__name__}: {exc}")))
            except OSError:
                return
