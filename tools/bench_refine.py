"""Benchmark and quality table of the CasADi/Ipopt refinement (issue 5).

For every scenario of the search's quality study (tools/quality_table.py: real charts,
Lamb vortices, static obstacles on the reference route, moving ones crossing it), DE plans
the path (paper settings unless told otherwise) and refine/nlp.py refines it. Each row
says, on the verification sampling (4x finer than the program's), whether the path that
comes back violates any hard constraint and how its travel time compares with DE's, with
Ipopt's status, iterations, rounds and solve time. The solve is then repeated on the
same, already built program (the steady-state cost of one more goal).

Usage::

    python -m tools.bench_refine [--only NAME ...] [--seeds 1] [--iterations 200]
                                 [--markdown FILE]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _worst(viol: dict) -> tuple[str, float]:
    from refine.nlp import HARD_CONSTRAINTS

    name = max(HARD_CONSTRAINTS, key=lambda k: viol.get(k, 0.0))
    return name, float(viol.get(name, 0.0))


def run_case(case, seed: int, iterations: int) -> dict:
    """Plan with DE, refine, judge; returns one table row (plain numbers)."""
    from engine.evaluate import evaluate_path
    from engine.planner import plan_path
    from engine.world import PlannerSettings
    from refine.nlp import FEASIBILITY_TOL, Refiner
    from tools.quality_table import build_case

    world, start, goal, _ref, desc = build_case(case)
    settings = PlannerSettings(iterations=iterations, control_points=case.control_points,
                               seed=seed)
    t0 = time.perf_counter()
    plan = plan_path(world, start, goal, settings)
    t_de = time.perf_counter() - t0

    refiner = Refiner(world, order=settings.spline_order)
    t0 = time.perf_counter()
    res = refiner.solve(plan.ctrl)
    t_first = time.perf_counter() - t0  # build + evaluations + rounds
    t0 = time.perf_counter()
    res2 = refiner.solve(plan.ctrl)  # the same program again: no build
    t_again = time.perf_counter() - t0

    # the returned path, judged again here by the evaluator (not trusting the result)
    ev = evaluate_path(world, res.xyz)
    name, worst = _worst(ev.max_violation)
    de_name, de_worst = _worst(res.max_violation_before)
    return {
        "name": f"{case.name}/s{seed}", "desc": desc, "n_ctrl": refiner.n_ctrl,
        "n_samples": refiner.n_samples, "n_rows": refiner.n_constraints,
        "rows_on": res.n_rows_on, "de_T": res.time_before_s,
        "de_viol": (de_name, de_worst), "success": res.success, "status": res.status,
        "iterations": res.iterations, "rounds": res.rounds, "T": float(ev.time_s),
        "ratio": float(ev.time_s) / res.time_before_s, "viol": (name, worst),
        "feasible": worst <= FEASIBILITY_TOL, "solve_s": res.solve_time_s,
        "build_s": refiner.build_time_s, "first_s": t_first, "again_s": t_again,
        "again_solve_s": res2.solve_time_s, "de_s": t_de, "message": res.message,
    }


def markdown(rows) -> str:
    head = ("| scenario | chart, distance, current | ctrl / samples / rows (on: land, obst.) | "
            "DE T (s) | DE worst violation | refined? | Ipopt status | iter / rounds | "
            "T returned (s) | T / DE | returned: worst violation (4x finer) | "
            "Ipopt s | build s | refine call s | re-solve s | DE search s |")
    lines = [head, "|" + "---|" * 16]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['name']} | {r['error']} |" + " |" * 14)
            continue
        dv = "none" if r["de_viol"][1] <= 1e-6 else f"{r['de_viol'][0]} {r['de_viol'][1]:.3g}"
        rv = "none" if r["feasible"] else f"{r['viol'][0]} {r['viol'][1]:.3g}"
        lines.append(
            f"| {r['name']} | {r['desc']} | {r['n_ctrl']} / {r['n_samples']} / {r['n_rows']} "
            f"({r['rows_on'][0]}, {r['rows_on'][1]}) | {r['de_T']:.1f} | {dv} | "
            f"{'yes' if r['success'] else 'no: ' + r['message']} | {r['status']} | "
            f"{r['iterations']} / {r['rounds']} | {r['T']:.1f} | {r['ratio']:.4f} | {rv} | "
            f"{r['solve_s']:.2f} | {r['build_s']:.2f} | {r['first_s']:.2f} | "
            f"{r['again_s']:.2f} | {r['de_s']:.1f} |")
    ok = [r for r in rows if "error" not in r]
    if ok:
        solve = np.array([r["solve_s"] for r in ok])
        again = np.array([r["again_s"] for r in ok])
        lines.append("")
        lines.append(
            f"{len(ok)} paths: refined {sum(r['success'] for r in ok)}, returned paths "
            f"violating a hard constraint {sum(not r['feasible'] for r in ok)}, slower than "
            f"DE's {sum(r['ratio'] > 1 + 1e-9 for r in ok)}; Ipopt time per path median "
            f"{np.median(solve):.2f} s, max {solve.max():.2f} s; whole refine call on a "
            f"built program median {np.median(again):.2f} s, max {again.max():.2f} s.")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="*", default=None, help="scenario names to run")
    ap.add_argument("--seeds", type=int, default=1, help="DE seeds per scenario (0..n-1)")
    ap.add_argument("--iterations", type=int, default=200, help="DE generations")
    ap.add_argument("--markdown", type=Path, default=None, help="also write the table here")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from engine.backend import init_taichi
    from tools.quality_table import CASES

    init_taichi("cpu")
    rows = []
    for case in CASES:
        if args.only and case.name not in args.only:
            continue
        for seed in range(args.seeds):
            try:
                row = run_case(case, seed, args.iterations)
            except Exception as exc:  # a chart that does not load is reported, not fatal
                row = {"name": f"{case.name}/s{seed}",
                       "error": f"{type(exc).__name__}: {exc}"[:160]}
            rows.append(row)
            print(f"{row['name']}: " + (row.get("error") or
                  f"{row['message']} (Ipopt {row['solve_s']:.2f} s)"), file=sys.stderr)
    cmd = "python -m tools.bench_refine " + " ".join(argv if argv is not None else sys.argv[1:])
    text = (f"`{cmd.strip()}` on {platform.processor() or platform.machine()}, "
            f"Python {platform.python_version()}\n\n" + markdown(rows))
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
