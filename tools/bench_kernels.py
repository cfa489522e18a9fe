"""Micro-benchmarks of the search: population fitness, a full DE plan, the scipy baseline.

All numbers come from one run on this machine and are printed with ratios against
baselines measured in the same run. Taichi runs on the CPU backend with its offline cache
on (engine.backend); every timing is taken after a warm-up call, with ``ti.sync()``
before the clock is read.

* compile: the first TaichiFitness call (kernel compilation, or a load from the offline
  cache on a second run),
* population fitness per generation (P = 100), on the 201 populations of a real plan:
  Taichi (the default, one thread at P = 100, and both threads; the ordinary
  ``kernel(...)`` call instead of TaichiFitness's direct launch; one lane; timing every
  sample; and one random population repeated) vs the vectorised NumPy twin vs ``engine.evaluate.evaluate_path``
  per member, and the DE's own ask/tell per generation,
* a full plan (100 x 200, paper DE settings) with ``engine.planner.plan_path``: the
  default (seeded from the reference route, its samples) and unseeded (the paper's
  start, more samples; see engine.planner),
* scipy.optimize.differential_evolution(vectorized=True, the same population and
  iterations, polish off) on the NumPy fitness: the vectorised twin (run in full) and
  evaluate_path per member (run for ``--scipy-loop-iterations`` generations and scaled to
  200, labelled as such).

The machine is shared, so the variants are timed round-robin (one of each per round) and
each ratio is the median of the per-round ratios; the load average is printed with every
section: rerun when high.

Usage: ``python -m tools.bench_kernels [--scenario benoits-a] [--rounds 5] [--plans 3]``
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
    ap.add_argument("--rounds", type=int, default=9,
                    help="interleaved rounds of the fitness timings (median)")
    ap.add_argument("--plans", type=int, default=3,
                    help="interleaved rounds of the full plans and the scipy baseline")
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
    from engine.planner import make_fitness, plan_path, search_bounds
    from engine.world import PlannerSettings
    from tools.quality_table import CASES, build_case

    case = next(c for c in CASES if c.name == args.scenario)
    world, start, goal, _, desc = build_case(case)
    settings = PlannerSettings()
    P, D = settings.population, 3 * settings.control_points
    rng = np.random.default_rng(0)
    bounds = search_bounds(world, settings.control_points)
    X = bounds[:, 0] + rng.random((P, D)) * (bounds[:, 1] - bounds[:, 0])

    # --- compile (first call) -----------------------------------------------------------
    t0 = time.perf_counter()
    fit = make_fitness(world, start, goal, settings)
    fit(X)
    ti.sync()
    t_compile = time.perf_counter() - t0
    if args.only_compile:
        print(f"first call (build + compile or offline-cache load): {t_compile * 1e3:.0f} ms")
        return 0
    print(f"# bench_kernels: {case.name} ({desc})")
    print(f"backend {arch}, cpu threads {ti.lang.impl.current_cfg().cpu_max_num_threads}, "
          f"os.cpu_count {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}; "
          f"P = {P}, D = {D}, samples per path = {fit.S} (chords of {fit.stride}), "
          f"obstacles = {world.obstacles.n_obs}")
    print(f"first call (build + compile or offline-cache load): {t_compile * 1e3:.0f} ms")
    if not args.no_cache_probe:
        print(f"offline cache probe, fresh processes: cold cache {probe[0]:.0f} ms, "
              f"warm cache {probe[1]:.0f} ms (first fitness call)")
    # the default runs P = 100 on the calling thread (TaichiFitness's parallel=None);
    # the same kernel over both threads, for comparison
    fit_par = TaichiFitness(fit.world, start, goal, fit.basis, parallel=True, stride=fit.stride)
    fit_par(X)
    # the same samples timed at every sample (stride 1) and on one lane, for scale
    fit_m1 = TaichiFitness(fit.world, start, goal, fit.basis, stride=1)
    fit_m1(X)
    fit_l1 = TaichiFitness(fit.world, start, goal, fit.basis, stride=fit.stride, lanes=1)
    fit_l1(X)

    # --- population fitness per generation -------------------------------------------
    # timed on the 201 populations of a real plan (a fixed population called again and
    # again flatters the kernel: its branches are learnt by the predictor)
    basis = fit.basis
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

    # the variants are timed round-robin, one pass over the populations each per round, so
    # a burst of load from another tenant hits them alike; each ratio is the median of
    # the per-round ratios against the default kernel timed in the same round
    def plain(q):
        fit.fast_launch = False  # the ordinary Taichi kernel call (Python argument handling)
        try:
            fit(q)
        finally:
            fit.fast_launch = True

    m = fit.stride
    some = pops[:: max(1, len(pops) // 10)]
    variants = {
        "ti": (over(fit, pops), len(pops), ti.sync),
        "plain": (over(plain, pops), len(pops), ti.sync),
        "threads": (over(fit_par, pops), len(pops), ti.sync),
        "one lane": (over(fit_l1, pops), len(pops), ti.sync),
        "stride 1": (over(fit_m1, pops), len(pops), ti.sync),
        "same": (over(fit, [X] * len(pops)), len(pops), ti.sync),
        "numpy": (over(lambda q: numpy_population_cost(sworld, start, goal, q, basis,
                                                       stride=m), some), len(some), _nosync),
        "loop": (lambda: numpy_population_cost(sworld, start, goal, pops[-1], basis,
                                               per_member=True, stride=m), 1, _nosync),
    }
    per_gen = _round_robin(variants, args.rounds)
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
          f"plan; chords of {m} samples, {fit.lanes} lanes; medians of {args.rounds} "
          f"interleaved rounds; load average {load_fit})")
    print("| implementation | ms / generation (median) | vs the default (median of per-round "
          "ratios) |")
    print("|---|---|---|")
    where = "both threads" if fit.runs_parallel(P) else "one thread"
    rows = ((f"Taichi, one launch, default ({where} at P = {P})", "ti"),
            ("Taichi, the ordinary kernel call (fast_launch off)", "plain"),
            ("Taichi, one launch, parallel=True (both threads)", "threads"),
            ("Taichi, one lane (lanes=1)", "one lane"),
            ("Taichi, timed at every sample (stride 1, the same samples)", "stride 1"),
            ("Taichi, one random population again and again", "same"),
            ("NumPy twin, vectorised over the population (10 of them)", "numpy"),
            ("engine.evaluate.evaluate_path per member (the last one)", "loop"))
    for name, key in rows:
        t, ratio = _summary(per_gen, key, "ti")
        print(f"| {name} | {t * 1e3:.3f} | {ratio:.2f}x |")
    t_ti = statistics.median(per_gen["ti"])
    print(f"| DE ask/tell alone (dummy cost), for scale | {t_de * 1e3:.3f} | "
          f"{t_de / t_ti:.2f}x |")

    # --- full plan and the scipy baseline, interleaved -------------------------------------
    from dataclasses import replace

    paper = replace(settings, seed_from_reference=False)
    fit_u = make_fitness(world, start, goal, paper)
    init = bounds[:, 0] + np.random.default_rng(1).random((P, D)) * (bounds[:, 1] - bounds[:, 0])

    def run_scipy(fun, maxiter):
        t0 = time.perf_counter()
        res = differential_evolution(fun, bounds, maxiter=maxiter, init=init, tol=0, atol=0,
                                     mutation=(0.2, 0.8), recombination=0.2, polish=False,
                                     vectorized=True, updating="deferred", seed=0)
        return time.perf_counter() - t0, res

    def twin_fun(xT):
        return numpy_population_cost(sworld, start, goal, xT.T, basis, stride=m)[0]

    def loop_fun(xT):
        return numpy_population_cost(sworld, start, goal, xT.T, basis, per_member=True,
                                     stride=m)[0]

    plan_path(world, start, goal, settings, fitness=fit)  # warm-up
    plan_path(world, start, goal, paper, fitness=fit_u)
    fit_par.margin_m = fit.margin_m
    plan_path(world, start, goal, settings, fitness=fit_par)
    search = {"seeded": [], "unseeded": [], "threads": [], "scipy": []}
    whole = {"seeded": [], "unseeded": [], "threads": []}
    last = {}
    scipy_best = None
    for _ in range(args.plans):  # one of each per round
        for key, st, f in (("seeded", settings, fit), ("unseeded", paper, fit_u),
                           ("threads", settings, fit_par)):
            last[key] = plan_path(world, start, goal, st, fitness=f)
            search[key].append(last[key].timings_s["search"])
            whole[key].append(last[key].timings_s["total"])
        t_sp, res = run_scipy(twin_fun, settings.iterations)
        search["scipy"].append(t_sp)
        scipy_best = res.fun
    n_loop = args.scipy_loop_iterations
    t_sp_loop, _ = run_scipy(loop_fun, n_loop)
    t_sp_loop_full = t_sp_loop / (n_loop + 1) * (settings.iterations + 1)

    print(f"\n## full DE plan, 100 x 200 (medians of {args.plans} interleaved rounds, after "
          f"warm-up; load average {_load()})")
    print("| plan | samples | DE search s (runs) | ms / generation incl. DE | "
          "whole plan_path s (with seeding and the 2 m check) | T (s) | feasible |")
    print("|---|---|---|---|---|---|---|")
    for name, key, f in (("seeded from the reference (default)", "seeded", fit),
                         ("unseeded (the paper's start)", "unseeded", fit_u),
                         ("seeded, the kernel on both threads (parallel=True)", "threads",
                          fit_par)):
        t = statistics.median(search[key])
        ev = last[key].evaluation
        print(f"| {name} | {f.S} | {t:.3f} ({', '.join(f'{x:.3f}' for x in search[key])}) | "
              f"{t / (settings.iterations + 1) * 1e3:.2f} | "
              f"{statistics.median(whole[key]):.3f} | {ev.time_s:.1f} | {ev.feasible} |")

    print("\n## scipy.optimize.differential_evolution(vectorized=True), 100 x 200, polish off, "
          f"on the default plan's samples (load average {_load()})")
    print("| baseline | s | our DE search is faster by (median of per-round ratios) |")
    print("|---|---|---|")
    _, r_s = _summary(search, "scipy", "seeded")
    _, r_u = _summary(search, "scipy", "unseeded")
    t_sp = statistics.median(search["scipy"])
    print(f"| scipy on the vectorised NumPy twin (run in full; best {scipy_best:.1f}) | "
          f"{t_sp:.2f} | {r_s:.1f}x (seeded plan), {r_u:.1f}x (unseeded) |")
    t_plan = statistics.median(search["seeded"])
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


def _nosync():
    pass


def _round_robin(variants, rounds):
    """{name: [seconds per unit, one per round]}: each round times every variant once."""
    out = {k: [] for k in variants}
    for fn, _, sync in variants.values():  # warm-up
        fn()
        sync()
    for _ in range(rounds):
        for k, (fn, units, sync) in variants.items():
            sync()
            t0 = time.perf_counter()
            fn()
            sync()
            out[k].append((time.perf_counter() - t0) / units)
    return out


def _summary(per, key, ref):
    """(median time of ``key``, median of its per-round ratios to ``ref``)."""
    ratios = [a / b for a, b in zip(per[key], per[ref])]
    return statistics.median(per[key]), statistics.median(ratios)


if __name__ == "__main__":
    raise SystemExit(main())
