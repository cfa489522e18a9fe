"""Planning mode of tools/plan_from_chart.py: scenario + overrides -> mission files.

Kept apart from the argument parser so that tests can drive it with a dict.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from maps.errors import InputError
from tools import outputs

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENARIO = ROOT / "tools" / "default_scenario.json"
DEFAULT_OUT = "plan_output"


def parse_point(text: str, what: str) -> list[float]:
    """'x,y,z' -> [x, y, z] (metres, NED), or an InputError naming the option."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{what} must be x,y,z in metres (e.g. 1200,800,20), got {text!r}")
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise InputError(f"{what} must be three finite numbers x,y,z, got {text!r}")
    return vals


def apply_overrides(data: dict, args) -> dict:
    """Command-line values override the scenario file's."""
    data = copy.deepcopy(data)
    if getattr(args, "image", None):
        chart = data.setdefault("chart", {})
        if not isinstance(chart, dict):
            raise InputError("scenario field 'chart' must be an object")
        chart["image"] = str(Path(args.image).resolve())
    if getattr(args, "meters_per_pixel", None) is not None:
        data.setdefault("chart", {})["meters_per_pixel"] = args.meters_per_pixel
    if getattr(args, "start", None):
        data["start"] = parse_point(args.start, "--start")
    if getattr(args, "goal", None):
        goals = [parse_point(g, "--goal") for g in args.goal]
        data.pop("goal", None)
        data["goals"] = goals
    if getattr(args, "seed", None) is not None:
        planner = data.setdefault("planner", {})
        if not isinstance(planner, dict):
            raise InputError("scenario field 'planner' must be an object")
        planner["seed"] = args.seed
    return data


def mission_document(mission, scenario_dict, out_files) -> dict:
    """The content of path.json."""
    world = mission.world
    goals = []
    for g in mission.goals:
        ev = g.evaluation
        de = g.de
        ref = g.reference
        refine = g.refine
        goals.append({
            "index": g.index,
            "goal": g.goal.tolist(),
            "path_source": g.source,
            "travel_time_s": g.travel_time_s,
            "length_m": g.length_m,
            "feasible": bool(ev.feasible),
            "violations": dict(ev.max_violation),
            "reference": None if ref is None else {
                "travel_time_s": float(ref.time_s),
                "length_m": float(ref.length_m),
                "time_ratio": g.travel_time_s / float(ref.time_s),
            },
            "de": {
                "generations": int(de.nit),
                "evaluations": int(de.nfev),
                "best_cost": float(de.fun),
                "best_cost_history": [float(c) for c in de.history_best_cost],
                "best_penalty_history": [float(c) for c in de.history_best_penalty],
                "median_cost_history": [float(c) for c in de.history_median_cost],
                "median_penalty_history": [float(c) for c in de.history_median_penalty],
                "control_points": np.asarray(g.plan.ctrl).tolist(),
                "travel_time_s": float(g.plan.evaluation.time_s),
                "violations": dict(g.plan.evaluation.max_violation),
            },
            "refine": None if refine is None else {
                "used": bool(refine.success),
                "status": refine.status,
                "message": refine.message,
                "iterations": refine.iterations,
                "solve_time_s": refine.solve_time_s,
                "travel_time_before_s": refine.time_before_s,
                "travel_time_after_s": refine.time_after_s,
                "violations_before": refine.max_violation_before,
                "violations_after": refine.max_violation_after,
                "control_points": np.asarray(refine.ctrl).tolist(),
            },
            "waypoints": outputs.waypoints_from_evaluation(ev),
        })
    grid = world.grid
    doc = {
        "schema_version": outputs.SCHEMA_VERSION,
        "frame": outputs.FRAME,
        "units": {"length": "m", "time": "s", "speed": "m/s", "angle": "deg"},
        "chart": {
            "shape": list(grid.shape),
            "meters_per_pixel": grid.meters_per_pixel,
            "georeference": None if grid.georef is None else {
                "lat0_deg": grid.georef.lat0_deg, "lon0_deg": grid.georef.lon0_deg,
                "origin": "chart south-west corner", "source": grid.georef.source},
        },
        "scenario": scenario_dict,
        "backend": mission.backend,
        "goals": goals,
        "timings_s": {k: round(v, 4) for k, v in mission.timings_s.items()},
        "files": out_files,
    }
    from tools.mission import package_versions

    doc["versions"] = package_versions()
    return outputs.jsonable(doc)


OUTPUT_PATTERNS = ("path.*", "mission*.plan", "fig*_*.png", "occupancy.png", "grid.json")


def publish(tmp: Path, out_dir: Path) -> None:
    """Move the finished files of ``tmp`` into ``out_dir`` and remove ``tmp``.

    A missing out_dir becomes tmp by one rename. An existing one keeps everything that
    is not ours; our outputs of an earlier run (OUTPUT_PATTERNS) are replaced, so no
    stale file (say, a goal planned last time but not now) is left beside the new ones.
    """
    tmp, out_dir = Path(tmp), Path(out_dir)
    if not out_dir.exists():
        os.replace(tmp, out_dir)
        return
    for pattern in OUTPUT_PATTERNS:
        for old in out_dir.glob(pattern):
            if old.is_file() and not (tmp / old.name).exists():
                old.unlink()
    for f in tmp.iterdir():
        os.replace(f, out_dir / f.name)
    tmp.rmdir()


def check_out_dir(out_dir) -> Path:
    """out_dir, absolute, if it can receive the outputs; else an InputError."""
    out_dir = Path(out_dir).resolve()
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--out {out_dir}: exists and is not a folder")
    if not out_dir.parent.is_dir():
        raise InputError(f"--out {out_dir}: its parent folder does not exist")
    return out_dir


def staging_dir(out_dir) -> Path:
    """A temporary folder beside out_dir (same file system, so publish() renames)."""
    out_dir = check_out_dir(out_dir)
    return Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))


def write_mission(mission, scenario_dict, out_dir, *, figures=True) -> list[str]:
    """Write every output into a temporary folder, then move it into out_dir."""
    out_dir = Path(out_dir).resolve()
    tmp = staging_dir(out_dir)
    try:
        grid = mission.world.grid
        files = ["path.json", "path.csv"]
        rows = []
        for g in mission.goals:
            for w in outputs.waypoints_from_evaluation(g.evaluation):
                rows.append({"goal": g.index, **w})
        (tmp / "path.csv").write_text(outputs.waypoints_csv(rows))
        if grid.georef is not None:
            gj = outputs.path_geojson(
                [{"index": g.index, "xyz": g.xyz, "travel_time_s": g.travel_time_s,
                  "length_m": g.length_m} for g in mission.goals], grid)
            (tmp / "path.geojson").write_text(json.dumps(gj))
            files.append("path.geojson")
            for g in mission.goals:
                name = "mission.plan" if g.index == 1 else f"mission_goal{g.index}.plan"
                plan = outputs.mission_plan(g.xyz, grid, mission.world.vehicle.speed_mps)
                (tmp / name).write_text(json.dumps(plan, indent=1))
                files.append(name)
        if figures:
            t0 = time.perf_counter()
            from tools.figures import write_figures

            files += write_figures(mission, tmp)
            mission.timings_s["figures"] = time.perf_counter() - t0
        doc = mission_document(mission, scenario_dict, files)
        (tmp / "path.json").write_text(json.dumps(doc, indent=1))
        publish(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return files


def summary_lines(mission) -> list[str]:
    lines = []
    for g in mission.goals:
        ev = g.evaluation
        viol = {k: v for k, v in ev.max_violation.items() if v > 0}
        ref = ""
        if g.reference is not None:
            ref = (f", reference planner {g.reference_time_s:.1f} s "
                   f"({100 * (g.travel_time_s / g.reference_time_s - 1):+.1f} %)")
        lines.append(
            f"goal {g.index} {np.round(g.goal, 1).tolist()}: {g.travel_time_s:.1f} s, "
            f"{g.length_m:.0f} m, path from {g.source}{ref}; violations: "
            + (", ".join(f"{k} {v:.3g}" for k, v in viol.items()) if viol else "none"))
    t = mission.timings_s
    lines.append("timings: " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()))
    return lines


def eprint(*a):
    print(*a, file=sys.stderr)


def make_progress(*, quiet: bool, verbose: bool, n_goals: int, n_generations: int):
    """A progress callback for plan_mission and a function that closes the display.

    On a terminal: a rich progress bar per goal (DE generations, best cost, penalty).
    Elsewhere: one line per goal when its search ends (every 50 generations with -v).
    Nothing with -q.
    """
    if quiet:
        return None, lambda: None
    if sys.stderr.isatty():
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                        MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                        TimeElapsedColumn(), console=Console(stderr=True), transient=False)
        prog.start()
        tasks: dict = {}

        def cb(stage, goal, gen, n_gen, best_cost, best_penalty):
            if stage == "de":
                if goal not in tasks:
                    tasks[goal] = prog.add_task(f"goal {goal}/{n_goals} DE", total=n_gen,
                                                info="")
                prog.update(tasks[goal], completed=gen,
                            info=f"cost {best_cost:9.1f}  penalty {best_penalty:8.3g}")
            elif stage == "refine" and goal in tasks:
                prog.update(tasks[goal], info="refined", completed=n_generations)

        return cb, prog.stop

    def cb_plain(stage, goal, gen, n_gen, best_cost, best_penalty):
        if stage == "de" and (gen == n_gen or (verbose and gen % 50 == 0)):
            eprint(f"goal {goal}/{n_goals}: DE generation {gen}/{n_gen}, best cost "
                   f"{best_cost:.1f}, penalty {best_penalty:.3g}")
        elif stage == "refine" and verbose:
            eprint(f"goal {goal}/{n_goals}: refined")

    return cb_plain, lambda: None
