"""Micro-benchmarks of the search: population fitness, a full DE plan, the scipy baseline.

All numbers come from one run on this machine and are printed with ratios against
baselines measured in the same run. Taichi runs on the CPU backend with its offline cache
on (engine.backend); every timing is taken after a warm-up call, with ``ti.sync()``
before the clock is read.

* compile: the first TaichiFitness call (kernel compilation, or a load from the offline
  cache on a second run),
* population fitness per generation (P = 100), on the 201 populations of a real plan:
  Taichi (all threads, and one thread; the ordinary ``kernel(...)`` call instead of
  TaichiFitness's direct launch; and one random population repeated, which
  flatters the kernel) vs the vectorised NumPy twin vs ``engine.evaluate.evaluate_path``
  per member, and the DE's own ask/tell per generation,
* a full plan (100 x 200, paper DE settings) with ``engine.planner.plan_path``: the
  default (seeded from the reference route, its samples) and unseeded (the paper's
  start, more samples; see engine.planner),
* scipy.optimize.differential_evolution(vectorized=True, the same population and
  iterations, polish off) on the NumPy fitness: the vectorised twin (run in full) and
  evaluate_path per member (run for ``--scipy-loop-iterations`` generations and scaled to
  200, labelled as such).

The machine is shared: the load average is printed with every section; rerun when high.

Usage: ``python -m tools.bench_kernels [--scenario benoits-a] [--reps 200] [--plans 3]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _load() -> str:
    """The 1-minute load average (other engineers share the machine)."""
    return f"{os.getloadavg()[0]:.2f}"


def _clock(fn, reps, sync):
    fn()
    sync()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    sync()
    return (time.perf_counter() - t0) / reps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="benoits-a", help="a tools.quality_table case")
    ap.add_argument("--reps", type=int, default=200, help="repetitions per fitness timing")
    ap.add_argument("--plans", type=int, default=3, help="full plans timed (median)")
    ap.add_argument("--scipy-loop-iterations", type=int, default=5)
    ap.add_argument("--only-compile", action="store_true",
                    help="print the first-call time and stop (used by the cache probe)")
    ap.add_argument("--no-cache-probe", action="store_true",
                    help="skip the cold/warm offline-cache probe (two subprocesses)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    if not args.only_compile and not args.no_cache_probe:
        probe = _cache_probe(args.scenario)

    from engine.backend import init_taichi

    arch = init_taichi("cpu")
    import taichi as ti
    from scipy.optimize import differential_evolution

    from engine.fitness import TaichiFitness, numpy_population_cost
    from engine.planner import (default_n_samples, make_fitness, plan_path, sample_detour,
                                search_bounds)
    from engine.world import PlannerSettings
    from tools.quality_table import CASES, build_case

    case = next(c for c in CASES if c.name == args.scenario)
    world, start, goal, _, desc = build_case(case)
    settings = PlannerSettings()
    P, D = settings.population, 3 * settings.control_points
    S = default_n_samples(world, start, goal, sample_detour(settings))
    print(f"# bench_kernels: {case.name} ({desc})")
    print(f"backend {arch}, cpu threads {ti.lang.impl.current_cfg().cpu_max_num_threads}, "
          f"os.cpu_count {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}; "
          f"P = {P}, D = {D}, samples per path = {S}, obstacles = {world.obstacles.n_obs}")

    rng = np.random.default_rng(0)
    bounds = search_bounds(world, settings.control_points)
    X = bounds[:, 0] + rng.random((P, D)) * (bounds[:, 1] - bounds[:, 0])

    # --- compile (first call) -----------------------------------------------------------
    t0 = time.perf_counter()
    fit = make_fitness(world, start, goal, settings)
    fit(X)
    ti.sync()
    t_compile = time.perf_counter() - t0
    fit1 = TaichiFitness(fit.world, start, goal, fit_basis(fit), parallel=False)
    fit1(X)
    print(f"first call (build + compile or offline-cache load): {t_compile * 1e3:.0f} ms")
    if args.only_compile:
        return 0
    if not args.no_cache_probe:
        print(f"offline cache probe, fresh processes: cold cache {probe[0]:.0f} ms, "
              f"warm cache {probe[1]:.0f} ms (first fitness call)")

    # --- population fitness per generation -------------------------------------------
    # timed on the 201 populations of a real plan (a fixed population called again and
    # again flatters the kernel: its branches are learnt by the predictor)
    basis = fit_basis(fit)
    sworld = fit.world  # the search world the planner's fitness scores in
    pops = []

    def recording(Xp, static_radii=None):
        pops.append(np.array(Xp))
        return fit(Xp, static_radii)

    recording.world, recording.margin_m = sworld, fit.margin_m
    plan_path(world, start, goal, settings, fitness=recording)
    pops = [q for q in pops if q.shape[0] == P]

    def over(f, seq):
        def run():
            for q in seq:
                f(q)
        return run

    t_ti = _clock(over(fit, pops), 3, ti.sync) / len(pops)
    fit.fast_launch = False  # the ordinary Taichi kernel call (Python argument handling)
    t_plain = _clock(over(fit, pops), 3, ti.sync) / len(pops)
    fit.fast_launch = True
    t_ti1 = _clock(over(fit1, pops), 3, ti.sync) / len(pops)
    t_same = _clock(lambda: fit(X), args.reps, ti.sync)
    some = pops[:: max(1, len(pops) // 10)]
    t_np = _clock(over(lambda q: numpy_population_cost(sworld, start, goal, q, basis), some),
                  1, lambda: None) / len(some)
    t_loop = _clock(lambda: numpy_population_cost(sworld, start, goal, pops[-1], basis,
                                                  per_member=True), 2, lambda: None)
    load_fit = _load()
    # the DE's own work per generation: ask/tell around a dummy cost
    from engine.de import DEParams, DifferentialEvolution

    def de_only():
        de = DifferentialEvolution(bounds, DEParams(), np.random.default_rng(0))
        for _ in range(settings.iterations + 1):
            Xa = de.ask()
            de.tell(Xa.sum(axis=1))

    t_de = _clock(de_only, 3, lambda: None) / (settings.iterations + 1)
    print(f"\n## population fitness per generation (P = 100; the {len(pops)} populations of a "
          f"plan; load average {load_fit})")
    print("| implementation | ms / generation | vs Taichi |")
    print("|---|---|---|")
    for name, t in (("Taichi, one launch, all threads", t_ti),
                    ("Taichi, all threads, the ordinary kernel call (fast_launch off)", t_plain),
                    ("Taichi, one launch, one thread", t_ti1),
                    ("Taichi, all threads, one random population again and again", t_same),
                    ("NumPy twin, vectorised over the population (10 of them)", t_np),
                    ("engine.evaluate.evaluate_path per member (the last one)", t_loop),
                    ("DE ask/tell alone (dummy cost), for scale", t_de)):
        print(f"| {name} | {t * 1e3:.3f} | {t / t_ti:.2f}x |")

    # --- full plan -------------------------------------------------------------------
    from dataclasses import replace

    def time_plans(st, f):
        plan_path(world, start, goal, st, fitness=f)  # warm-up
        runs, last = [], None
        for _ in range(args.plans):
            last = plan_path(world, start, goal, st, fitness=f)
            runs.append(last.timings_s["search"])
        return statistics.median(runs), runs, last

    t_plan, runs, r = time_plans(settings, fit)
    paper = replace(settings, seed_from_reference=False)
    fit_u = make_fitness(world, start, goal, paper)
    t_plan_u, runs_u, r_u = time_plans(paper, fit_u)
    print(f"\n## full DE plan, 100 x 200 (median of {args.plans}, after warm-up; "
          f"load average {_load()})")
    print("| plan | samples | search s (runs) | ms / generation incl. DE | 2 m check ms | "
          "T (s) | feasible |")
    print("|---|---|---|---|---|---|---|")
    for name, f, t, rs, rr in (("seeded from the reference (default)", fit, t_plan, runs, r),
                               ("unseeded (the paper's start)", fit_u, t_plan_u, runs_u, r_u)):
        print(f"| {name} | {f.S} | {t:.3f} ({', '.join(f'{x:.3f}' for x in rs)}) | "
              f"{t / 201 * 1e3:.2f} | {rr.timings_s['check'] * 1e3:.1f} | "
              f"{rr.evaluation.time_s:.1f} | {rr.evaluation.feasible} |")

    # --- scipy baseline ----------------------------------------------------------------
    init = bounds[:, 0] + np.random.default_rng(1).random((P, D)) * (bounds[:, 1] - bounds[:, 0])

    def run_scipy(fun, maxiter):
        t0 = time.perf_counter()
        res = differential_evolution(fun, bounds, maxiter=maxiter, init=init, tol=0, atol=0,
                                     mutation=(0.2, 0.8), recombination=0.2, polish=False,
                                     vectorized=True, updating="deferred", seed=0)
        return time.perf_counter() - t0, res

    def twin_fun(xT):
        return numpy_population_cost(sworld, start, goal, xT.T, basis)[0]

    def loop_fun(xT):
        return numpy_population_cost(sworld, start, goal, xT.T, basis, per_member=True)[0]

    t_sp, res = run_scipy(twin_fun, settings.iterations)
    n_loop = args.scipy_loop_iterations
    t_sp_loop, _ = run_scipy(loop_fun, n_loop)
    t_sp_loop_full = t_sp_loop / (n_loop + 1) * (settings.iterations + 1)
    print("\n## scipy.optimize.differential_evolution(vectorized=True), 100 x 200, polish off, "
          f"on the default plan's samples (load average {_load()})")
    print("| baseline | s | our plan is faster by |")
    print("|---|---|---|")
    print(f"| scipy on the vectorised NumPy twin (run in full; best {res.fun:.1f}) | "
          f"{t_sp:.2f} | {t_sp / t_plan:.1f}x (seeded plan), {t_sp / t_plan_u:.1f}x (unseeded) |")
    print(f"| scipy on evaluate_path per member ({n_loop} generations measured, scaled to "
          f"{settings.iterations}) | {t_sp_loop_full:.1f} | {t_sp_loop_full / t_plan:.0f}x |")
    print(f"\nload average at the end {os.getloadavg()[0]:.2f} (the machine is shared)")
    return 0


def _cache_probe(scenario):
    """First-call time in two fresh processes sharing a new, empty offline cache."""
    import re
    import subprocess
    import tempfile

    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=cache)
        for _ in range(2):
            p = subprocess.run([sys.executable, "-m", "tools.bench_kernels", "--only-compile",
                                "--scenario", scenario], cwd=ROOT, env=env,
                               capture_output=True, text=True, timeout=600)
            m = re.search(r"first call .*?: (\d+) ms", p.stdout)
            out.append(float(m.group(1)) if m else float("nan"))
    return out


def fit_basis(fit):
    return fit.basis


if __name__ == "__main__":
    raise SystemExit(main())
