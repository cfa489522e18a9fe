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


def write_mission(mission, out_dir, *, figures=True, progress=None) -> list[str]:
    """Write every output into a temporary folder, then move it into out_dir;
    ``progress`` receives the "figures" stage (engine.mission.Progress)."""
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
            from engine.mission import Progress

            if progress is not None:
                progress(Progress("figures"))
            t0 = time.perf_counter()
            from tools.figures import write_figures

            files += write_figures(mission, tmp)
            mission.timings_s["figures"] = time.perf_counter() - t0
            if progress is not None:
                progress(Progress("figures", done=1, note=f"{len(files) - 2} files",
                                  finished=True, seconds=mission.timings_s["figures"]))
        doc = mission.document(files)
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


STAGE_NAMES = {"chart": "chart -> grid", "world": "world", "kernel": "search kernel",
               "reference": "reference planner", "de": "DE", "refine": "refinement",
               "evaluate": "final check", "figures": "figures"}


def _label(ev, n_goals: int) -> str:
    name = STAGE_NAMES.get(ev.stage, ev.stage)
    return f"goal {ev.goal}/{n_goals} {name}" if ev.goal else name


def make_progress(*, quiet: bool, verbose: bool, n_goals: int, n_generations: int):
    """A progress callback for engine.mission.plan_mission (engine.mission.Progress
    events) and a function that closes the display.

    On a terminal: a rich progress line per stage on stderr (a bar of generations for DE).
    Elsewhere: one line per stage on stdout when it ends (and every 50 generations with
    -v), so that stderr holds only an error. Nothing with -q.
    """
    if quiet:
        return None, lambda: None
    if sys.stderr.isatty():
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeElapsedColumn)

        prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                        MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                        TimeElapsedColumn(), console=Console(stderr=True), transient=False)
        prog.start()
        tasks: dict = {}

        def cb(ev):
            key = (ev.stage, ev.goal)
            if key not in tasks:
                total = n_generations if ev.stage == "de" else 1
                tasks[key] = prog.add_task(_label(ev, n_goals), total=total, info="")
            if ev.stage == "de":
                prog.update(tasks[key], completed=ev.done, info=ev.note)
            if ev.finished:
                prog.update(tasks[key], completed=prog.tasks[tasks[key]].total,
                            info=(ev.note or "")[:60])

        return cb, prog.stop

    def cb_plain(ev):
        if ev.finished:
            print(f"{_label(ev, n_goals)}: {ev.seconds:.2f} s" + (f", {ev.note}" if ev.note else ""),
                  flush=True)
        elif verbose and ev.stage == "de" and ev.done % 50 == 0:
            print(f"{_label(ev, n_goals)}: generation {ev.done}/{ev.total}, {ev.note}", flush=True)

    return cb_plain, lambda: None
