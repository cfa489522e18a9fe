"""Plan an AUV path on a chart image (command line).

Planning mode (the default)::

    python tools/plan_from_chart.py [IMAGE] [--scenario FILE] [--start x,y,z]
        [--goal x,y,z ...] [--meters-per-pixel M] [--seed N] [--out DIR]
        [--arch auto|cpu|cuda|vulkan] [--no-refine] [--no-figures] [-v|-q]

With no arguments it plans on the bundled Benoit's Cove chart with the bundled default
scenario (tools/default_scenario.json) and writes to ./plan_output. Command-line values
override the scenario file's. It writes DIR/path.json, DIR/path.csv, the figures, and for
a georeferenced chart DIR/path.geojson and DIR/mission.plan (QGroundControl, ArduSub).

Grid-only mode (issue 2)::

    python tools/plan_from_chart.py IMAGE --grid-only --out DIR [--meters-per-pixel M]
        [--seed N] [--n-clusters K] [--water-color '#rrggbb' | --water-pixel ROW,COL] [-q]

writes DIR/occupancy.png (same size as the image: 255 allowed water, 0 forbidden) and
DIR/grid.json (meters_per_pixel, shape, georeference if any, water fraction, seed, ...).
Files are written into a temporary folder beside DIR and moved into place, so nothing is
written when anything fails. Bad input (a missing or broken image, a chart with no water or
no land, a bad scale, ...) prints one line ``error: ...`` to stderr and exits with code 2.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from maps.errors import InputError  # noqa: E402

GRID_FILES = ("occupancy.png", "grid.json")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="plan_from_chart.py",
        description="Plan a safe, fast 3-D AUV path on a chart image, in ocean currents and "
                    "among moving hazards (Differential Evolution + CasADi/Ipopt).")
    p.add_argument("image", nargs="?", default=None,
                   help="chart image (PNG, JPEG or TIFF; a world file beside it or GeoTIFF "
                        "tags give its latitude/longitude). Default: the scenario's chart, "
                        "else the bundled Benoit's Cove chart")
    p.add_argument("--scenario", default=None, metavar="FILE",
                   help="scenario file (JSON or TOML; see README). Default: the bundled "
                        "tools/default_scenario.json")
    p.add_argument("--start", default=None, metavar="x,y,z",
                   help="start, NED metres from the chart's SW corner (x north, y east, z depth)")
    p.add_argument("--goal", action="append", default=None, metavar="x,y,z",
                   help="a destination (repeat for several from the same start)")
    p.add_argument("--grid-only", action="store_true",
                   help="only turn the chart into an occupancy grid (occupancy.png, grid.json)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (planning default: ./plan_output)")
    p.add_argument("--meters-per-pixel", type=float, default=None, metavar="M",
                   help="cell size in metres (default: from the georeference, else 10)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the search (planning; default: the scenario's, 0) or of the "
                        "k-means pixel sample (--grid-only; default 0)")
    p.add_argument("--arch", default="cpu", choices=("auto", "cpu", "cuda", "vulkan"),
                   help="Taichi backend for the fitness kernels (default cpu; auto tries cuda, "
                        "vulkan, then cpu)")
    p.add_argument("--no-refine", action="store_true",
                   help="skip the CasADi/Ipopt refinement; DE's best path is the result")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("-v", "--verbose", action="store_true", help="say more as it goes")
    p.add_argument("--n-clusters", type=int, default=None, metavar="K",
                   help="k-means clusters (default: chosen automatically)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--water-color", default=None, metavar="COLOR",
                   help="colour of the water, '#rrggbb' or 'r,g,b' (default: blue-dominant)")
    g.add_argument("--water-pixel", default=None, metavar="ROW,COL",
                   help="a pixel known to be water (row, col)")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    return p


def _parse_pixel(text):
    if text is None:
        return None
    parts = [s.strip() for s in str(text).split(",")]
    try:
        r, c = (int(s) for s in parts)
    except ValueError:
        raise InputError(f"--water-pixel must be ROW,COL (two integers), got {text!r}") from None
    return r, c


def write_grid_outputs(loaded, out_dir, *, quiet: bool = False) -> list[str]:
    """Write DIR/occupancy.png and DIR/grid.json for a loaded chart, via a temporary folder
    beside DIR moved into place. Returns the paths written."""
    from engine.documents import grid_document
    from tools.plan_cli import publish, staging_dir

    out_dir = os.path.abspath(out_dir)
    tmp = staging_dir(out_dir)
    try:
        occ = np.where(loaded.grid.free, 255, 0).astype(np.uint8)
        if not cv2.imwrite(os.path.join(tmp, "occupancy.png"), occ):
            raise OSError("cannot write occupancy.png")
        with open(os.path.join(tmp, "grid.json"), "w") as fh:
            json.dump(grid_document(loaded), fh, indent=2)
            fh.write("\n")
        publish(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    paths = [os.path.join(out_dir, n) for n in GRID_FILES]
    if not quiet:
        g = loaded.grid
        print(f"{loaded.path}: {g.shape[0]}x{g.shape[1]} px at {g.meters_per_pixel:.3f} m/px, "
              f"water {g.water_fraction:.1%} -> {out_dir}")
    return paths


def run_grid_only(args) -> int:
    from maps.chart import load_chart

    if args.out is None:
        raise InputError("--grid-only needs --out DIR")
    if args.image is None:
        raise InputError("--grid-only needs a chart IMAGE")
    loaded = load_chart(args.image, args.meters_per_pixel, n_clusters=args.n_clusters,
                        water_color=args.water_color,
                        water_pixel=_parse_pixel(args.water_pixel),
                        seed=0 if args.seed is None else args.seed)
    write_grid_outputs(loaded, args.out, quiet=args.quiet)
    return 0


def run_plan(args) -> int:
    """Planning mode: scenario (+ overrides) -> mission files in --out."""
    from engine.scenario import parse_scenario, read_scenario_file
    from tools import plan_cli

    if args.n_clusters is not None or args.water_color or args.water_pixel:
        raise InputError("--n-clusters/--water-color/--water-pixel: set them in the scenario's "
                         "chart section (or use --grid-only)")
    scenario_path = args.scenario or plan_cli.DEFAULT_SCENARIO
    data, base_dir = read_scenario_file(scenario_path)
    if args.scenario is None and args.image is not None and not (args.start and args.goal):
        raise InputError("a chart other than the bundled one needs --start and --goal "
                         "(or a --scenario that gives them)")
    data = plan_cli.apply_overrides(data, args)
    scenario = parse_scenario(data, base_dir, source=os.path.basename(str(scenario_path)))
    out_dir = args.out or plan_cli.DEFAULT_OUT
    plan_cli.check_out_dir(out_dir)  # a bad --out fails now, not after the planning

    from engine.mission import plan_mission

    progress, finish = plan_cli.make_progress(quiet=args.quiet, verbose=args.verbose,
                                              n_goals=len(scenario.goals),
                                              n_generations=scenario.planner.iterations)
    try:
        # the figures' imports (matplotlib) while the planner waits for its helper
        prefetch = None if args.no_figures else (lambda: __import__("tools.figures"))
        mission = plan_mission(scenario, arch=args.arch, refine=not args.no_refine,
                               progress=progress, while_waiting=prefetch)
        files = plan_cli.write_mission(mission, out_dir, figures=not args.no_figures,
                                       progress=progress)
    finally:
        finish()
    if not args.quiet:
        for line in plan_cli.summary_lines(mission):
            print(line)
        print(f"wrote {', '.join(files)} to {os.path.abspath(out_dir)}")
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.grid_only:
            return run_grid_only(args)
        return run_plan(args)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
