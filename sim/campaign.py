"""Campaigns: many trials as Dask tasks, on a ``distributed.LocalCluster`` or on an
existing scheduler.

Each trial is one task (:func:`trial_task`): it flies the trial's seed closed and/or open
loop and returns plain rows. A worker builds the scenario's :class:`sim.mission.Mission`
once (chart, forecast world, compiled fitness kernel, mission plan) at its first task and
keeps it for the rest (``sim.mission.cached_mission``); :class:`TaichiPlugin` initialises
Taichi once when the worker starts (and the mission cache would do it lazily otherwise).

Trial ``i`` of a campaign with base seed ``s`` has seed ``s + i``; its rows are the same
whatever worker, cluster or order runs it (tests/test_campaign.py).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np

from sim.mission import MissionSpec, cached_mission
from sim.trial import MODES, run_trial

try:  # distributed is a runtime dependency; keep the module importable for docs
    from distributed.diagnostics.plugin import WorkerPlugin
except ImportError:  # pragma: no cover
    WorkerPlugin = object


class TaichiPlugin(WorkerPlugin):
    """Initialise Taichi once in each worker process when it starts (CPU backend, the
    offline cache from ``TI_OFFLINE_CACHE_FILE_PATH`` if set).

    Taichi's LLVM backend must be driven from the thread that initialised it, so the
    initialisation runs on the worker's task thread, not on its event loop: a worker must
    have one thread (``--nthreads 1``; the local cluster's workers do). Without the
    plugin, the first task initialises Taichi (``sim.mission.cached_mission``).
    """

    name = "auv-taichi"

    def __init__(self, arch: str = "cpu"):
        self.arch = arch

    async def setup(self, worker):  # noqa: D401 - the WorkerPlugin hook
        import asyncio

        from engine.backend import init_taichi

        await asyncio.wrap_future(worker.executors["default"].submit(init_taichi, self.arch))


def trial_task(spec: MissionSpec, seed: int, trial: int, modes=MODES) -> dict:
    """One trial on a worker: {"rows": [row per mode], "trajectories": [(n, 4) t, x, y, z
    per mode], "setup_s": the mission's setup time on this worker, "pid": the worker's pid}."""
    mission = cached_mission(spec)
    results = run_trial(mission, seed, trial=trial, modes=modes)
    return {"rows": [r.row() for r in results],
            "trajectories": [r.trajectory[:, :4].astype(np.float32) for r in results],
            "setup_s": float(mission.timings_s["total"]), "pid": os.getpid()}


def mission_info_task(spec: MissionSpec) -> dict:
    """What the report draws, from a worker's mission: the chart's water mask, the
    mission plan, the forecast's obstacles (tables thinned to every 25th row), start and
    goal, the setup times."""
    m = cached_mission(spec)
    tr = m.prior
    return {"free": m.world.grid.free, "meters_per_pixel": m.world.grid.meters_per_pixel,
            "plan_xyz": m.plan.xyz, "plan_time_s": m.plan.time_s,
            "obstacle_center": tr.center[:, ::25], "obstacle_radius0": tr.radius[:, 0],
            "obstacle_static": tr.is_static, "start": m.start, "goal": m.goal,
            "timings_s": dict(m.timings_s), "replan_samples": m.planner.n_samples,
            "replan_control_points": m.planner.n_free, "search_margin_m": m.planner.margin_m,
            "safety_distance_m": m.world.vehicle.safety_distance_m}


@dataclass
class CampaignResult:
    """What a campaign returns (the caller writes the files).

    Attributes:
        rows: one dict per trial and mode (``sim.trial.TrialResult.row``), trial order.
        trajectories: (trial, mode) -> (n, 4) float32 t, x, y, z.
        wall_s: from submitting the first task to the last result (workers' start
            included for a local cluster: see ``cluster_start_s``).
        cluster_start_s: time to start the local cluster (0 for a given scheduler).
        worker_setup_s: pid -> that worker's mission setup time (s).
        n_workers: workers the scheduler had.
        scheduler: the scheduler's address.
        info: :func:`mission_info_task`'s dict (from one worker).
    """

    rows: list = field(default_factory=list)
    trajectories: dict = field(default_factory=dict)
    wall_s: float = 0.0
    cluster_start_s: float = 0.0
    worker_setup_s: dict = field(default_factory=dict)
    n_workers: int = 0
    scheduler: str = ""
    info: dict = field(default_factory=dict)


def local_cluster(n_workers: int = 2):
    """A ``distributed.LocalCluster`` of ``n_workers`` processes, one thread each, no
    dashboard."""
    import logging

    from distributed import LocalCluster

    return LocalCluster(n_workers=int(n_workers), threads_per_worker=1, processes=True,
                        dashboard_address=None, silence_logs=logging.CRITICAL)


def run_campaign(spec: MissionSpec, n_trials: int, *, seed: int = 0, scheduler=None,
                 n_workers: int = 2, modes=MODES, progress=None) -> CampaignResult:
    """Run trials ``0 .. n_trials - 1`` (seeds ``seed + i``) as Dask tasks.

    Args:
        spec: the scenario (:class:`sim.mission.MissionSpec`).
        n_trials: how many trials.
        seed: the base seed.
        scheduler: an existing scheduler's address (``tcp://host:port``); None starts a
            :func:`local_cluster` of ``n_workers`` for the campaign and closes it after.
        modes: which of "closed", "open" each trial flies.
        progress: optional ``progress(done, total)`` called after each result.

    Raises:
        whatever a task raised (e.g. ``ScenarioError`` for a bad scenario): the first
        failure cancels the rest.
    """
    from distributed import Client, as_completed

    t0 = time.perf_counter()
    cluster = None
    if scheduler is None:
        cluster = local_cluster(n_workers)
        client = Client(cluster)
    else:
        client = Client(scheduler, timeout="30s")
    out = CampaignResult(cluster_start_s=time.perf_counter() - t0 if cluster else 0.0,
                         scheduler=str(client.scheduler.address))
    try:
        client.register_plugin(TaichiPlugin())
        out.n_workers = len(client.scheduler_info(n_workers=-1).get("workers", {}))
        t1 = time.perf_counter()
        futures = [client.submit(trial_task, spec, int(seed) + i, i, tuple(modes),
                                 key=f"trial-{spec.key}-{int(seed) + i}-{i}", pure=False)
                   for i in range(int(n_trials))]
        got = {}
        done = 0
        try:
            for fut in as_completed(futures):
                res = fut.result()
                i = res["rows"][0]["trial"]
                got[i] = res
                out.worker_setup_s[res["pid"]] = res["setup_s"]
                done += 1
                if progress is not None:
                    progress(done, int(n_trials))
        except BaseException:
            client.cancel(futures)
            raise
        out.wall_s = time.perf_counter() - t1
        out.info = client.submit(mission_info_task, spec, pure=False).result()
        for i in sorted(got):
            for row, traj in zip(got[i]["rows"], got[i]["trajectories"]):
                out.rows.append(row)
                out.trajectories[(i, row["mode"])] = traj
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return out


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple:
    """Wilson score interval (lo, hi) of a binomial proportion (95 % by default)."""
    if n <= 0:
        return (float("nan"), float("nan"))
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (float(max(0.0, centre - half)), float(min(1.0, centre + half)))


def summarize(rows: list, safety_distance_m: float) -> dict:
    """Per mode: counts, the success rate with its Wilson 95 % interval, clearance, time
    and replanning statistics (JSON-ready; NaN where there is nothing to measure)."""
    def q(a, ps):
        a = np.asarray([v for v in a if np.isfinite(v)], float)
        return {f"p{p:g}": (float(np.percentile(a, p)) if a.size else None) for p in ps}

    out = {}
    for mode in MODES:
        rs = [r for r in rows if r["mode"] == mode]
        if not rs:
            continue
        n = len(rs)
        succ = sum(bool(r["success"]) for r in rs)
        lat = [v for r in rs for v in r["replan_latencies_ms"]]
        lo, hi = wilson_interval(succ, n)
        out[mode] = {
            "trials": n,
            "successes": succ,
            "success_rate": succ / n,
            "success_wilson95": [lo, hi],
            "arrived": sum(bool(r["arrived"]) for r in rs),
            "collisions": sum(bool(r["collided"]) for r in rs),
            "contact_land": sum(r["contact"] == "land" for r in rs),
            "contact_obstacle": sum(r["contact"] == "obstacle" for r in rs),
            "timeouts": sum((not r["arrived"]) and (not r["collided"]) for r in rs),
            "safety_distance_m": safety_distance_m,
            "safety_violations": sum(bool(r["safety_violated"]) for r in rs),
            "min_land_clearance_m": q([r["min_land_clearance_m"] for r in rs],
                                      (0, 1, 5, 50)),
            "min_obstacle_clearance_m": q([r["min_obstacle_clearance_m"] for r in rs],
                                          (0, 1, 5, 50)),
            "travel_time_s": q([r["travel_time_s"] for r in rs], (5, 50, 95, 100)),
            "travel_time_over_plan": q([r["travel_time_s"] / r["planned_time_s"]
                                        for r in rs], (5, 50, 95)),
            "replans_per_trial": float(np.mean([r["replans"] for r in rs])),
            "replan_failures": int(sum(r["replan_failures"] for r in rs)),
            "replans_total": len(lat),
            "replan_latency_ms": q(lat, (50, 95, 99, 100)),
            "triggers": {k[len("trigger_"):]: int(sum(r[k] for r in rs))
                         for k in rs[0] if k.startswith("trigger_")},
            "sim_wall_s_mean": float(np.mean([r["sim_wall_s"] for r in rs])),
            "replan_wall_s_mean": float(np.mean([r["replan_wall_s"] for r in rs])),
        }
    return out
