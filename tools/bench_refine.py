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
    python -m tools.bench_refine --charts [--only NAME ...] [--span 100] [--processes N]
                                 [--markdown FILE]

``--charts`` is the refinement alone on the bench charts of issue 10 (tests/data/scale:
Portland 500 px, Casco 1000 px, Stockholm 2000 px): each chart in a fresh process loads
its scenario and world, plans the reference route (engine.reference), fits a spline to it
(``refine.windowed.route_ctrl``, one knot span per ``--span`` m: a start that does not
depend on DE), and refines that with ``refine.windowed.PathRefiner`` (the front door's
refinement). It reports the start's T and worst violation, whether the refined path was
used, T after, T against the stored lattice optimum, the windows, sweeps, window solves,
Ipopt iterations, Ipopt time (summed over the windows, in both processes), the refine
call's wall and CPU time (its worker's included), how many processes solved the
windows, and the CPU time with each red-black stage counted on the busier of two
processes (per-window CPU: what the call takes on two free cores, whichever process count
ran; load average beside: timings on a shared machine are context; iterations are not).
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


def _table_head(head: str) -> list[str]:
    return [head, "|" + "---|" * (head.count("|") - 1)]


def _error_row(lines: list[str], r: dict) -> bool:
    """Append a row that failed (its error across the table); True if it did."""
    if "error" not in r:
        return False
    lines.append(f"| {r['name']} | {r['error']} |" + " |" * (lines[0].count("|") - 3))
    return True


def markdown(rows) -> str:
    head = ("| scenario | chart, distance, current | ctrl / samples / rows (on: land, obst.) | "
            "DE T (s) | DE worst violation | refined? | Ipopt status | iter / rounds | "
            "T returned (s) | T / DE | returned: worst violation (4x finer) | "
            "Ipopt s | build s | refine call s | re-solve s | DE search s |")
    lines = _table_head(head)
    for r in rows:
        if _error_row(lines, r):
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


SCALE_CHARTS = ("portland_500", "casco_1000", "stockholm_2000")


def chart_row(name: str, span_m: float, processes: int | None = None) -> dict:
    """One bench chart's refinement (run in its own process by :func:`bench_charts`)."""
    import json
    import os
    import resource

    from engine.evaluate import densify, evaluate_path
    from engine.mission import WAYPOINT_SPACING_M
    from engine.reference import ReferencePlanner
    from engine.scenario import build_world, load_scenario, scenario_grid
    from refine.windowed import PathRefiner, route_ctrl

    base = ROOT / "tests" / "data" / "scale"
    sc = load_scenario(str(base / f"{name}.json"))
    world = build_world(sc, scenario_grid(sc))
    start = np.asarray(sc.start, float)
    goal = np.asarray(sc.goals[0], float)
    ref = ReferencePlanner(world).plan(start, goal)
    ctrl = route_ctrl(ref.xyz, span_m)
    refiner = PathRefiner(world, processes=processes)
    windows = refiner.uses_windows(ctrl)
    load0 = os.getloadavg()[0]
    def cpu():  # this process and its reaped children (the windows' worker)
        return sum(r.ru_utime + r.ru_stime for r in (
            resource.getrusage(resource.RUSAGE_SELF),
            resource.getrusage(resource.RUSAGE_CHILDREN)))

    cpu0 = cpu()
    t0 = time.perf_counter()
    res = refiner.solve(ctrl)
    wall = time.perf_counter() - t0
    cpu1 = cpu()
    pool = getattr(refiner.windowed, "last_pool", None) if windows else None
    ev = evaluate_path(world, densify(res.xyz, WAYPOINT_SPACING_M))
    lattice = json.loads((base / f"{name}_lattice.json").read_text())
    T_lat = float(lattice["goals"][0]["evaluated_time_s"])
    name_v, worst_v = _worst(ev.max_violation)
    de_name, de_worst = _worst(res.max_violation_before)
    log = res.rounds_log
    return {
        "name": name, "length_km": float(ref.length_m) / 1000.0, "n_ctrl_start": len(ctrl),
        "n_ctrl": int(res.ctrl.shape[0]), "windowed": bool(windows),
        "windows": len({e.get("window") for e in log}) if windows else 1,
        "sweeps": max((e.get("pass", 1) for e in log), default=1),
        "solves": res.rounds, "iterations": res.iterations,
        "T_start": res.time_before_s, "start_viol": (de_name, de_worst),
        "success": bool(res.success), "T": float(ev.time_s), "T_lattice": T_lat,
        "viol": (name_v, worst_v), "feasible": worst_v <= 1e-6, "message": res.message,
        "ipopt_s": res.solve_time_s, "wall_s": wall,
        "cpu_s": cpu1 - cpu0, "processes": res.processes,
        # the refine call's CPU with each red-black stage on the busier of two processes
        # (measured per window: what it takes on two free cores, whatever the load)
        "cpu_2core_s": (cpu1 - cpu0) - (pool.cpu_s - pool.cpu_critical_s if pool else 0.0),
        "build_s": refiner.build_time_s, "load": (load0, os.getloadavg()[0]),
    }


def bench_charts(names, span_m: float, processes: int | None = None) -> list[dict]:
    """Each chart in a fresh process (python -m tools.bench_refine --chart-child)."""
    import json
    import subprocess

    rows = []
    for name in names:
        cmd = [sys.executable, "-m", "tools.bench_refine", "--chart-child", name,
               "--span", str(span_m)] + ([] if processes is None else
                                          ["--processes", str(processes)])
        out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        if out.returncode != 0:
            rows.append({"name": name, "error": out.stderr.strip().splitlines()[-1:]})
        else:
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(f"{name}: " + (str(r.get("error")) if "error" in r else
              f"{r['message']} (wall {r['wall_s']:.1f} s)"), file=sys.stderr)
    return rows


def charts_markdown(rows) -> str:
    head = ("| chart | route | start: ctrl, T (s), worst violation | refined? | T after (s) | "
            "T / T_lattice | returned: worst violation (2 m) | ctrl / windows / sweeps / "
            "solves | Ipopt iterations | Ipopt s | refine wall s | refine CPU s | "
            "processes | CPU s, stages on 2 cores | load avg |")
    lines = _table_head(head)
    for r in rows:
        if _error_row(lines, r):
            continue
        sv = "none" if r["start_viol"][1] <= 1e-6 else \
            f"{r['start_viol'][0]} {r['start_viol'][1]:.3g}"
        rv = "none" if r["feasible"] else f"{r['viol'][0]} {r['viol'][1]:.3g}"
        lines.append(
            f"| {r['name']} | {r['length_km']:.1f} km | {r['n_ctrl_start']}, "
            f"{r['T_start']:.1f}, {sv} | {'yes' if r['success'] else 'no: ' + r['message']} "
            f"| {r['T']:.1f} | {r['T'] / r['T_lattice']:.4f} | {rv} | {r['n_ctrl']} / "
            f"{r['windows']} / {r['sweeps']} / {r['solves']} | {r['iterations']} | "
            f"{r['ipopt_s']:.1f} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
            f"{r.get('processes', 1)} | {r.get('cpu_2core_s', r['cpu_s']):.1f} | "
            f"{r['load'][0]:.1f}-{r['load'][1]:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="*", default=None, help="scenario names to run")
    ap.add_argument("--seeds", type=int, default=1, help="DE seeds per scenario (0..n-1)")
    ap.add_argument("--iterations", type=int, default=200, help="DE generations")
    ap.add_argument("--markdown", type=Path, default=None, help="also write the table here")
    ap.add_argument("--charts", action="store_true",
                    help="the refinement alone on the issue-10 bench charts")
    ap.add_argument("--span", type=float, default=100.0,
                    help="--charts: knot span (m) of the spline fitted to the reference")
    ap.add_argument("--processes", type=int, choices=(1, 2), default=None,
                    help="--charts: processes solving the windows (default: 2 where the "
                         "refinement can fork a worker); the result does not depend on it")
    ap.add_argument("--chart-child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    if args.chart_child:
        import json

        print(json.dumps(chart_row(args.chart_child, args.span, args.processes)))
        return 0
    if args.charts:
        names = [n for n in SCALE_CHARTS if not args.only or n in args.only]
        cmd = "python -m tools.bench_refine " + " ".join(
            argv if argv is not None else sys.argv[1:])
        text = (f"`{cmd.strip()}` on {platform.processor() or platform.machine()}, "
                f"Python {platform.python_version()}\n\n"
                + charts_markdown(bench_charts(names, args.span, args.processes)))
        print(text)
        if args.markdown:
            args.markdown.write_text(text + "\n")
        return 0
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
