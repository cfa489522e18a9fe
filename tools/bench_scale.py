"""The whole front door on the three bench charts of issue 10, each in a fresh process.

For every chart in tests/data/scale/ (Portland Harbor 500 px / 3.9 km, Casco Bay 1000 px /
9.3 km, Stockholm skerries 2000 px / 24 km, all 10 m/px) it runs::

    python tools/plan_from_chart.py --scenario tests/data/scale/NAME.json --no-figures \\
        --out DIR -q

and reports: wall time and peak memory of that process (its own rusage, as
``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`` gives for one child), the stage times of
path.json (``timings_s``), the plan's travel time T against the exact 80-direction
lattice optimum stored beside the chart (NAME_lattice.json, tools/lattice_optimum.py),
feasibility of the written path re-checked here every 2 m (land with the safety distance,
obstacles, kinematic limits: ``engine.evaluate.evaluate_path``), whether the refinement's
path was used, the reference planner's own time, share of the wall time and T against
the lattice optimum, and the DE's size (free control points, samples, seeds) and gain
on its best seed (path.json goal "de"). Infeasible plans are measured too (the front
door runs with ``--allow-infeasible``: exit 3, path.json written). Prints a markdown
table; ``--no-refine`` runs the front door without refinement.

Usage::

    python tools/bench_scale.py [--only NAME ...] [--no-refine] [--json FILE] [--keep DIR]
    python tools/bench_scale.py --reference [--only NAME ...]

``--reference`` times the reference planner alone instead (chart and world loaded first,
then ``ReferencePlanner(world, ...).plan_many``), each variant in a fresh process: the
default (coarse-to-fine, 32 directions) and the whole-chart lattice of 16 and 32
directions (``method="lattice"``, the search of the planner before issue 10, with
today's line-of-sight pass and polish); wall time, peak memory above the loaded world,
and T against the lattice optimum.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

SCALE_DIR = os.path.join(ROOT, "tests", "data", "scale")
CHARTS = ("portland_500", "casco_1000", "stockholm_2000")
STAGES = ("grid", "world", "kernel", "reference", "de", "refine", "evaluate")


def run_front_door(scenario: str, out_dir: str, timeout_s: float, refine: bool = True) -> dict:
    """One front-door run in a fresh process: exit code, wall time, peak RSS, stderr.
    ``--allow-infeasible``, so that an infeasible plan (exit 3) is still measured."""
    cmd = [sys.executable, os.path.join(ROOT, "tools", "plan_from_chart.py"),
           "--scenario", scenario, "--no-figures", "--out", out_dir, "-q",
           "--allow-infeasible"] + ([] if refine else ["--no-refine"])
    env = dict(os.environ)
    env.setdefault("TI_OFFLINE_CACHE_FILE_PATH", os.path.join(ROOT, ".taichi_cache"))
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err,
                                env=env)
        deadline = t0 + timeout_s
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                proc.kill()
                pid, status, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.05)
        wall = time.perf_counter() - t0
        err.seek(0)
        stderr = err.read().decode(errors="replace").strip()
    return {"cmd": " ".join(cmd), "exit": os.waitstatus_to_exitcode(status),
            "wall_s": wall, "peak_mb": usage.ru_maxrss / 1024.0,
            "stderr": stderr.splitlines()[-1] if stderr else ""}


def check_2m(scenario: str, waypoints: list[dict]):
    """Re-judge a written path every 2 m: (feasible, {constraint: largest excess})."""
    from engine.evaluate import densify, evaluate_path
    from engine.scenario import build_world, scenario_grid, load_scenario

    sc = load_scenario(scenario)
    world = build_world(sc, scenario_grid(sc))
    xyz = np.array([[w["x"], w["y"], w["z"]] for w in waypoints], float)
    ev = evaluate_path(world, densify(xyz, 2.0))
    return bool(ev.feasible), {k: float(v) for k, v in ev.max_violation.items() if v > 0}


def bench_one(name: str, timeout_s: float, keep: str | None, refine: bool = True) -> dict:
    scenario = os.path.join(SCALE_DIR, name + ".json")
    with open(os.path.join(SCALE_DIR, name + "_lattice.json")) as fh:
        lattice = json.load(fh)
    with open(scenario) as fh:
        sc = json.load(fh)
    straight_km = float(np.hypot(*np.subtract(sc["goal"][:2], sc["start"][:2]))) / 1000.0
    out_dir = os.path.join(keep, name) if keep else tempfile.mkdtemp(prefix=f"bench_{name}_")
    if keep:
        os.makedirs(keep, exist_ok=True)
    if os.path.exists(out_dir):
        shutil.rmtree(out_dir)
    row = {"chart": name, "straight_km": straight_km}
    row.update(run_front_door(scenario, out_dir, timeout_s, refine))
    path_json = os.path.join(out_dir, "path.json")
    if row["exit"] in (0, 3) and os.path.exists(path_json):
        with open(path_json) as fh:
            doc = json.load(fh)
        g = doc["goals"][0]
        t_lat = float(lattice["goals"][0]["evaluated_time_s"])
        row.update({
            "timings_s": doc["timings_s"],
            "T_s": float(g["travel_time_s"]),
            "T_lattice_s": t_lat,
            "T_ratio": float(g["travel_time_s"]) / t_lat,
            "source": g["path_source"],
            "refined": g["path_source"] == "refined",
            "refine_status": (g.get("refine") or {}).get("status"),
            "feasible_written": bool(g["feasible"]),
            "reference_T_s": g["reference"]["travel_time_s"] if g["reference"] else None,
            "de": {k: g["de"].get(k) for k in (
                "n_free_control_points", "n_samples", "margin_m", "n_seeds", "best_seed",
                "best_seed_cost", "improvement_s", "improvement_fraction", "nearest_seed",
                "travel_time_s")},
        })
        row["reference_ratio"] = (row["reference_T_s"] / t_lat
                                  if row["reference_T_s"] else None)
        row["feasible_2m"], row["violations_2m"] = check_2m(scenario, g["waypoints"])
    if not keep:
        shutil.rmtree(out_dir, ignore_errors=True)
    return row


def _de_size(de: dict) -> str:
    return f"{de.get('n_free_control_points')} / {de.get('n_samples')} / {de.get('n_seeds') or 0}"


def _de_gain(de: dict) -> str:
    if de.get("improvement_s") is None:
        return "-"
    return (f"{de['improvement_s']:.2f} s ({100 * de['improvement_fraction']:.3f} %), "
            f"seed {de['nearest_seed']}")


def markdown(rows: list[dict]) -> str:
    head = ("| chart | straight | wall | peak mem | " + " | ".join(STAGES)
            + " | T (s) | T / T_lat | feasible @ 2 m | refined | reference T / T_lat "
              "| reference share | DE: ctrl / samples / seeds | DE gain on best seed | exit |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        if "T_s" not in r:
            lines.append(f"| {r['chart']} | {r['straight_km']:.1f} km | {r['wall_s']:.1f} s | "
                         f"{r['peak_mb']:.0f} MB | exit {r['exit']}: {r['stderr']} |")
            continue
        t = r["timings_s"]
        stages = " | ".join(f"{t[s]:.2f}" if s in t else "-" for s in STAGES)
        feas = "yes" if r["feasible_2m"] else "NO: " + ", ".join(
            f"{k} {v:.3g}" for k, v in r["violations_2m"].items())
        ref_share = t.get("reference", 0.0) / r["wall_s"]
        lines.append(
            f"| {r['chart']} | {r['straight_km']:.1f} km | {r['wall_s']:.1f} s | "
            f"{r['peak_mb']:.0f} MB | {stages} | {r['T_s']:.1f} | {r['T_ratio']:.4f} | {feas} | "
            f"{'yes' if r['refined'] else 'no (' + str(r['refine_status']) + ')'} | "
            f"{r['reference_ratio']:.4f} | {100 * ref_share:.0f} % | {_de_size(r['de'])} | "
            f"{_de_gain(r['de'])} | {r['exit']} |")
    return "\n".join(lines)


REFERENCE_VARIANTS = (("coarse-to-fine, 32 dir", {}),
                      ("whole chart, 16 dir", {"method": "lattice", "n_directions": 16}),
                      ("whole chart, 32 dir", {"method": "lattice", "n_directions": 32}))


def _reference_child(scenario: str, kw: str) -> None:
    """In a fresh process: load the world, time the reference planner, print JSON."""
    import resource

    from engine.reference import ReferencePlanner
    from engine.scenario import build_world, scenario_grid, load_scenario

    sc = load_scenario(scenario)
    world = build_world(sc, scenario_grid(sc))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    c0 = time.process_time()
    res = ReferencePlanner(world, **json.loads(kw)).plan_many(np.asarray(sc.start, float),
                                                               sc.goals)
    print(json.dumps({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                      "T_s": res[0].time_s, "world_rss_mb": rss0 / 1024.0,
                      "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))


def bench_reference(names) -> str:
    lines = ["| chart | planner | wall | CPU | peak mem (above world) | T (s) | T / T_lat |",
             "|---|---|---|---|---|---|---|"]
    for name in names:
        scenario = os.path.join(SCALE_DIR, name + ".json")
        with open(os.path.join(SCALE_DIR, name + "_lattice.json")) as fh:
            t_lat = float(json.load(fh)["goals"][0]["evaluated_time_s"])
        for label, kw in REFERENCE_VARIANTS:
            print(f"running {name}: {label} ...", file=sys.stderr, flush=True)
            out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child",
                                  scenario, json.dumps(kw)], cwd=ROOT, capture_output=True,
                                 text=True, check=True).stdout
            r = json.loads(out.strip().splitlines()[-1])
            lines.append(f"| {name} | {label} | {r['wall_s']:.2f} s | {r['cpu_s']:.2f} s | "
                         f"{r['rss_mb']:.0f} MB ({r['rss_mb'] - r['world_rss_mb']:.0f}) | "
                         f"{r['T_s']:.2f} | {r['T_s'] / t_lat:.4f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child":
        _reference_child(argv[1], argv[2])
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", action="append", choices=CHARTS, help="one chart (repeatable)")
    p.add_argument("--json", default=None, help="also write the rows to this JSON file")
    p.add_argument("--keep", default=None, metavar="DIR",
                   help="keep each run's output folder under DIR")
    p.add_argument("--timeout", type=float, default=900.0, help="per run, s (default 900)")
    p.add_argument("--no-refine", action="store_true",
                   help="run the front door with --no-refine (the DE's path is the plan)")
    p.add_argument("--reference", action="store_true",
                   help="time the reference planner alone against whole-chart lattices")
    args = p.parse_args(argv)
    if args.reference:
        print(bench_reference(args.only or CHARTS))
        print(f"\nload average {' '.join(open('/proc/loadavg').read().split()[:3])}")
        return 0
    rows = []
    for name in args.only or CHARTS:
        print(f"running {name} ...", file=sys.stderr, flush=True)
        rows.append(bench_one(name, args.timeout, args.keep, refine=not args.no_refine))
    try:
        load = open("/proc/loadavg").read().split()[:3]
    except OSError:
        load = ["?"]
    print(markdown(rows))
    print(f"\nload average {' '.join(load)}; stage times from path.json timings_s (s); "
          f"T_lat: tools/lattice_optimum.py (80 directions, whole chart)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
