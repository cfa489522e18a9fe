"""Benchmarks of the search: the kernel's start, the population fitness, the DE stage.

Every number comes from one run on this machine, with ratios against baselines measured
in the same run; Taichi runs on the CPU backend; timings are taken after a warm-up call,
with ``ti.sync()`` before the clock is read. Sections (markdown tables on stdout):

* kernel start, fresh processes: ``init_taichi`` and the first launch (Python AST
  transform plus compile, or load from the offline cache) with an empty and a filled
  cache;
* population fitness per generation (P = 100) on the populations of a real plan:
  TaichiFitness (default; over the threads; the ordinary kernel call; timed at every
  sample) against the NumPy evaluator on the whole population (``evaluate_paths``) and
  per member (``evaluate_path``), and the DE's own ask/tell;
* the DE stage as the user waits for it (``plan_path``: setup, search, check) on each
  goal of the default scenario, against the same stage with the NumPy evaluator as the
  fitness (``make_fitness(kind="numpy")``: the paper's DE in plain vectorised NumPy,
  driven by the same DE); the paths found are compared.

Variants are timed round-robin (one of each per round) and each ratio is the median of
the per-round ratios; the load average is printed with every section (the machine is
shared: rerun when it is high). Usage::

    python -m tools.bench_kernels [--scenario benoits-a] [--rounds 7] [--plans 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

_PROBE = ("import time; t0 = time.perf_counter(); from engine.backend import init_taichi; "
          "init_taichi('cpu'); t1 = time.perf_counter(); from engine.kernel import warm_up; "
          "w = warm_up(); print(t1 - t0, w)")


def _load() -> str:
    """The 1-minute load average (other work shares the machine)."""
    return f"{os.getloadavg()[0]:.2f}"


def kernel_start(rounds: int = 3) -> list[tuple[float, float, float, float]]:
    """(init, first launch) in a fresh process with an empty cache, then with that cache
    filled, ``rounds`` times: [(init_cold, first_cold, init_warm, first_warm), ...]."""
    out = []
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    for _ in range(rounds):
        with tempfile.TemporaryDirectory() as cache:
            env["TI_OFFLINE_CACHE_FILE_PATH"] = cache
            row = []
            for _ in range(2):
                p = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, env=env,
                                   capture_output=True, text=True, timeout=600)
                row += [float(v) for v in p.stdout.split()[-2:]]
            out.append(tuple(row))
    return out


def _round_robin(variants: dict, rounds: int) -> dict:
    """{name: [seconds per unit, one per round]}: each round times every variant once."""
    import taichi as ti

    out = {k: [] for k in variants}
    for fn, _ in variants.values():  # warm-up
        fn()
    for _ in range(rounds):
        for k, (fn, units) in variants.items():
            ti.sync()
            t0 = time.perf_counter()
            fn()
            ti.sync()
            out[k].append((time.perf_counter() - t0) / units)
    return out


def _summary(per: dict, key: str, ref: str) -> tuple[float, float]:
    """(median time of ``key``, median of its per-round ratios to ``ref``)."""
    return (statistics.median(per[key]),
            statistics.median(a / b for a, b in zip(per[key], per[ref])))


def fitness_section(case_name: str, rounds: int) -> None:
    import taichi as ti  # noqa: F401 - initialised by main

    from engine.de import DEParams, DifferentialEvolution
    from engine.fitness import TaichiFitness, numpy_population_cost
    from engine.planner import make_fitness, plan_path, search_bounds
    from engine.world import PlannerSettings
    from tools.quality_table import CASES, build_case

    case = next(c for c in CASES if c.name == case_name)
    world, start, goal, ref, desc = build_case(case)
    settings = PlannerSettings()
    fit = make_fitness(world, start, goal, settings)
    pops = []

    def recording(X, static_radii=None, bound=None):
        pops.append((np.array(X), None if bound is None else np.array(bound)))
        return fit(X, static_radii, bound=bound)

    recording.world, recording.margin_m, recording.stride, recording.S = (
        fit.world, fit.margin_m, fit.stride, fit.S)
    recording.takes_bound = True
    plan_path(world, start, goal, settings, fitness=recording, init=ref.xyz)
    P = settings.population
    pops = [q for q in pops if q[0].shape[0] == P]
    sworld, basis, m = fit.world, fit.basis, fit.stride
    par = TaichiFitness(sworld, start, goal, basis, stride=m, parallel=True)
    every = TaichiFitness(sworld, start, goal, basis, stride=1)

    def over(f, seq, with_bound=True):
        return lambda: [f(X, bound=b) if with_bound else f(X) for X, b in seq]

    def plain():
        fit.fast_launch = False
        try:
            over(fit, pops)()
        finally:
            fit.fast_launch = True

    some = pops[:: max(1, len(pops) // 10)]
    variants = {
        "ti": (over(fit, pops), len(pops)),
        "threads": (over(par, pops), len(pops)),
        "plain": (plain, len(pops)),
        "stride 1": (over(every, pops), len(pops)),
        "numpy": (lambda: [numpy_population_cost(sworld, start, goal, X, basis, stride=m)
                           for X, _ in some], len(some)),
        "loop": (lambda: numpy_population_cost(sworld, start, goal, pops[-1][0], basis,
                                               per_member=True, stride=m), 1),
    }
    per = _round_robin(variants, rounds)
    bounds = search_bounds(world, fit.K - 2)

    def de_only():
        de = DifferentialEvolution(bounds, DEParams(), np.random.default_rng(0))
        for _ in range(settings.iterations + 1):
            de.tell(de.ask().sum(axis=1))

    t0 = time.perf_counter()
    de_only()
    t_de = (time.perf_counter() - t0) / (settings.iterations + 1)
    print(f"\n## Population fitness per generation ({case.name}: {desc}; P = {P}, "
          f"{fit.S} samples in chords of {m}, {fit.K - 2} free control points; the "
          f"{len(pops)} populations of a plan, the DE's bounds passed; medians of {rounds} "
          f"interleaved rounds; load average {_load()})")
    print("| implementation | ms / generation | vs the default (median of per-round ratios) |")
    print("|---|---|---|")
    rows = (("TaichiFitness, default (one thread at P = 100)", "ti"),
            ("TaichiFitness, parallel=True (every thread)", "threads"),
            ("TaichiFitness, the ordinary kernel call (fast_launch off)", "plain"),
            ("TaichiFitness timed at every sample (stride 1)", "stride 1"),
            ("NumPy evaluate_paths on the population (10 of them, no bound)", "numpy"),
            ("NumPy evaluate_path per member (the last population)", "loop"))
    for name, key in rows:
        t, r = _summary(per, key, "ti")
        print(f"| {name} | {t * 1e3:.3f} | {r:.2f}x |")
    print(f"| DE ask/tell alone (a dummy cost), for scale | {t_de * 1e3:.3f} | "
          f"{t_de / statistics.median(per['ti']):.2f}x |")
    return pops, sworld, basis, m, start, goal


def forecast_section(recorded, rounds: int) -> None:
    """The time- and depth-aware search against the frozen one (issue 12): the same
    populations scored in the bundled forecast (ocean/data/benoits_cove_currents.nc: 49
    hourly records x 7 depths), in that forecast frozen at the departure and top layer,
    and in it with one layer (time only)."""
    from engine.fitness import TaichiFitness
    from ocean import read_forecast

    pops, sworld, basis, m, start, goal = recorded
    fc = read_forecast(ROOT / "ocean" / "data" / "benoits_cove_currents.nc", sworld.grid)
    field = fc.to_field()
    worlds = {"frozen": replace(sworld, current=field.at(0.0)),
              "time": replace(sworld, current=field.at_depth(10.0)),
              "time+depth": replace(sworld, current=field)}
    fits = {k: TaichiFitness(w, start, goal, basis, stride=m) for k, w in worlds.items()}
    variants = {k: ((lambda f=f: [f(X, bound=b) for X, b in pops]), len(pops))
                for k, f in fits.items()}
    per = _round_robin(variants, rounds)
    print(f"\n## The search in a forecast, time- and depth-aware vs frozen (the same "
          f"{len(pops)} populations; {fc.shape[0]} records x {fc.shape[1]} depths on "
          f"{fc.shape[2]} x {fc.shape[3]} nodes; medians of {rounds} interleaved rounds; "
          f"load average {_load()})")
    print("| current | ms / generation | vs frozen (median of per-round ratios) |")
    print("|---|---|---|")
    for name, key in (("frozen at the departure, top layer", "frozen"),
                      ("in time, one layer (depth 10 m)", "time"),
                      ("in time and depth (the vehicle's depth)", "time+depth")):
        t, r = _summary(per, key, "frozen")
        print(f"| {name} | {t * 1e3:.3f} | {r:.2f}x |")


def de_stage_section(plans: int) -> None:
    from engine.kernel import warm_up
    from engine.mission import _references
    from engine.planner import make_fitness, plan_path, seed_sampling, seeded_control_points
    from engine.scenario import build_world, load_scenario, scenario_grid

    warm_up()
    sc = load_scenario(ROOT / "tools" / "default_scenario.json")
    world = build_world(sc, scenario_grid(sc))
    start = np.asarray(sc.start, float)
    refs = _references(world, start, [np.asarray(g, float) for g in sc.goals])
    print(f"\n## The DE stage as the user waits for it: plan_path (setup, search, check) on "
          f"the default scenario's goals, TaichiFitness vs the NumPy evaluator as the "
          f"fitness, the same DE, seeded with the reference route alone and with its "
          f"alternatives too, as the front door does (medians of {plans} interleaved "
          f"rounds; load average {_load()})")
    print("| goal | seeds | samples, free ctrl | Taichi stage s (setup / search / check) | "
          "NumPy stage s (setup / search / check) | stage: NumPy / Taichi | search: NumPy / "
          "Taichi | same path |")
    print("|---|---|---|---|---|---|---|---|")
    for k, (goal, ref) in enumerate(zip(sc.goals, refs), start=1):
        goal = np.asarray(goal, float)
        variants = [("reference", [ref.xyz])]
        if ref.stats.get("alternatives"):
            variants.append((f"reference + {len(ref.stats['alternatives'])} alternatives",
                             [ref.xyz] + list(ref.stats["alternatives"])))
        for label, init in variants:
            ours, base = [], []
            for _ in range(plans):
                ours.append(plan_path(world, start, goal, sc.planner, init=init))
                t0 = time.perf_counter()  # the NumPy stage: the same sizing, its fitness
                n, margin = seed_sampling(world, start, goal, sc.planner, init)
                n_free, _ = seeded_control_points(world, start, goal, sc.planner, init,
                                                  margin_m=margin)
                st = replace(sc.planner, control_points=n_free)
                f_np = make_fitness(world, start, goal, st, n, margin_m=margin, kind="numpy")
                base.append(plan_path(world, start, goal, st, init=init, fitness=f_np))
                base[-1].timings_s["total"] = time.perf_counter() - t0
            ratio = statistics.median(b.timings_s["total"] / a.timings_s["total"]
                                      for a, b in zip(ours, base))
            sratio = statistics.median(b.timings_s["search"] / a.timings_s["search"]
                                       for a, b in zip(ours, base))

            def cell(runs):
                med = {key: statistics.median(r.timings_s[key] for r in runs)
                       for key in ("total", "setup", "search", "check")}
                return (f"{med['total']:.3f} ({med['setup']:.3f} / {med['search']:.3f} / "
                        f"{med['check']:.3f})")

            same = all(np.array_equal(a.ctrl, b.ctrl) for a, b in zip(ours, base))
            print(f"| {k} | {label} | {ours[0].n_samples}, {ours[0].ctrl.shape[0] - 2} | "
                  f"{cell(ours)} | {cell(base)} | {ratio:.1f}x | {sratio:.1f}x | {same} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="benoits-a", help="a tools.quality_table case")
    ap.add_argument("--rounds", type=int, default=7,
                    help="interleaved rounds of the fitness timings (median)")
    ap.add_argument("--plans", type=int, default=3,
                    help="interleaved rounds of the DE-stage timings")
    ap.add_argument("--no-start-probe", action="store_true",
                    help="skip the kernel-start probe (fresh subprocesses)")
    ap.add_argument("--only-forecast", action="store_true",
                    help="only the fitness sections (the forecast one included): no DE stage")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    print(f"# bench_kernels (os.cpu_count {os.cpu_count()}, load average {_load()})")
    if not args.no_start_probe:
        rows = kernel_start()
        med = [statistics.median(r[i] for r in rows) for i in range(4)]
        print(f"\n## Kernel start in a fresh process (medians of {len(rows)}; load average "
              f"{_load()})")
        print("| offline cache | init_taichi s | first launch s (AST transform + compile "
              "or load) |")
        print("|---|---|---|")
        print(f"| empty | {med[0]:.2f} | {med[1]:.2f} |")
        print(f"| filled by the process before | {med[2]:.2f} | {med[3]:.2f} |")
    from engine.backend import init_taichi

    init_taichi("cpu")
    recorded = fitness_section(args.scenario, args.rounds)
    forecast_section(recorded, args.rounds)
    if not args.only_forecast:
        de_stage_section(args.plans)
    print(f"\nload average at the end {_load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
