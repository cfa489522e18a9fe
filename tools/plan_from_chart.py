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

Files are written into a staging folder and moved into place, so nothing is written when
anything fails (or SIGINT/SIGTERM arrives); only files this run writes are replaced, and a
manifest of them goes into path.json (grid.json). Every error is one line ``error: ...`` on
stderr (library warnings are kept off the terminal; -v shows them), with exit status

    0  success             2  bad input (file, field, option, limit)
    3  no feasible path, or an export that cannot be made safe (nothing written; with
       --allow-infeasible the diagnosis is written, without any mission file)
    1  the outputs could not be written, or an internal error
    130 / 143  interrupted by SIGINT / SIGTERM (nothing left behind)
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import signal
import sys
import tempfile
import traceback
import warnings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from maps.errors import InputError  # noqa: E402

GRID_FILES = ("occupancy.png", "grid.json")

EXIT_OK, EXIT_ERROR, EXIT_INPUT, EXIT_INFEASIBLE = 0, 1, 2, 3


class UsageError(InputError):
    """A command-line usage error (argparse's), reported on one line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse prints usage + error and exits: one line instead
        raise UsageError(f"{message} (see --help)")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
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
    p.add_argument("--arch", default=None, choices=("auto", "cpu", "cuda", "vulkan"),
                   help="Taichi backend for the fitness kernels (default cpu; auto tries cuda, "
                        "vulkan, then cpu)")
    p.add_argument("--no-refine", action="store_true",
                   help="skip the CasADi/Ipopt refinement; DE's best path is the result")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--allow-infeasible", action="store_true",
                   help="when a goal's path fails the final check, still write path.json "
                        "(\"feasible\": false, where it fails) and the figures for diagnosis; "
                        "never a mission file for it (exit status 3 all the same)")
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


def grid_summary(loaded) -> dict:
    """What grid.json holds for a :class:`maps.chart.LoadedChart`."""
    grid = loaded.grid
    H, W = grid.shape
    info = {
        "image": os.path.abspath(loaded.path),
        "shape": [int(H), int(W)],
        "meters_per_pixel": grid.meters_per_pixel,
        "meters_per_pixel_source": loaded.scale_source,
        "extent_m": {"x_north": H * grid.meters_per_pixel, "y_east": W * grid.meters_per_pixel},
        "frame": "NED metres, origin at the chart's SW corner, x north, y east, z down; "
                 "pixel (r, c) centre at x = (H - r - 0.5) res, y = (c + 0.5) res",
        "water_fraction": grid.water_fraction,
        "seed": loaded.seed,
    }
    cls = loaded.classification
    if cls.two_level:
        info["classification"] = {"method": "two-level image (white allowed, black forbidden)"}
    else:
        c = cls.clusters
        info["classification"] = {
            "method": "k-means on CIELAB colours",
            "n_clusters": c.n_clusters,
            "n_fitted": c.n_fitted,
            "clusters": [
                {"rgb": [int(round(v)) for v in c.centers_rgb[j]],
                 "fraction": round(float(c.fraction[j]), 6),
                 "water": bool(cls.water_clusters[j]),
                 "ink": bool(cls.ink_clusters[j]),
                 "mixed": bool(cls.mixed_clusters[j])}
                for j in range(c.n_clusters)],
        }
    geo = loaded.georeference
    if geo is not None and geo.georef is not None:
        corners = {}
        xm, ym = grid.extent_m
        for name, xy in (("sw", (0.0, 0.0)), ("se", (0.0, ym)), ("nw", (xm, 0.0)),
                         ("ne", (xm, ym))):
            lat, lon = grid.xy_to_latlon(np.array(xy))
            corners[name] = {"lat_deg": float(lat), "lon_deg": float(lon)}
        info["georeference"] = {**geo.as_dict(), "corners": corners}
    else:
        info["georeference"] = None
        if geo is not None:
            info["georeference_note"] = (f"{geo.source} is in projected coordinates; its CRS is "
                                         f"not known, so the chart has no lat/lon")
    return info


def write_grid_outputs(loaded, out_dir, *, quiet: bool = False) -> list[str]:
    """Write DIR/occupancy.png and DIR/grid.json for a loaded chart, via a staging folder
    moved into place (grid.json records the manifest). Returns the paths written."""
    from tools.plan_cli import manifest, publish, staged

    out_dir = os.path.abspath(out_dir)
    with staged(out_dir) as tmp:
        occ = np.where(loaded.grid.free, 255, 0).astype(np.uint8)
        if not cv2.imwrite(os.path.join(tmp, "occupancy.png"), occ):
            raise OSError(f"cannot write {os.path.join(out_dir, 'occupancy.png')}")
        from maps.georef import write_world_file  # occupancy.pgw (+ .prj): the chart's CRS

        write_world_file(loaded.georeference, os.path.join(tmp, "occupancy.png"))
        # every file staged so far, then grid.json (which lists them all) last
        names = sorted(os.listdir(tmp)) + ["grid.json"]
        info = grid_summary(loaded)
        info["manifest"] = manifest(tmp, names, "grid.json")
        with open(os.path.join(tmp, "grid.json"), "w") as fh:
            json.dump(info, fh, indent=2)
            fh.write("\n")
        publish(tmp, out_dir, names, "grid.json")
    paths = [os.path.join(out_dir, n) for n in names]
    if not quiet:
        g = loaded.grid
        print(f"{loaded.path}: {g.shape[0]}x{g.shape[1]} px at {g.meters_per_pixel:.3f} m/px, "
              f"water {g.water_fraction:.1%} -> {out_dir}")
    return paths


GRID_OPTIONS = {"chart.meters_per_pixel": "--meters-per-pixel", "chart.n_clusters": "--n-clusters",
                "chart.water_color": "--water-color", "chart.water_pixel": "--water-pixel",
                "chart": "--water-color/--water-pixel"}


def run_grid_only(args) -> int:
    from engine.scenario import LIMITS, chart_option_error, check_chart_size
    from maps.chart import load_chart
    from maps.errors import ChartError
    from tools.plan_cli import check_out_dir

    planning = [opt for opt, given in (
        ("--scenario", args.scenario is not None), ("--start", args.start is not None),
        ("--goal", args.goal is not None), ("--arch", args.arch is not None),
        ("--no-refine", args.no_refine), ("--no-figures", args.no_figures),
        ("--allow-infeasible", args.allow_infeasible)) if given]
    if planning:
        raise InputError(f"--grid-only makes no plan: {', '.join(planning)} "
                         f"{'does' if len(planning) == 1 else 'do'} not apply (drop "
                         f"{'it' if len(planning) == 1 else 'them'}, or drop --grid-only)")
    if args.out is None:
        raise InputError("--grid-only needs --out DIR")
    if args.image is None:
        raise InputError("--grid-only needs a chart IMAGE")
    if not str(args.image).strip():
        raise InputError("IMAGE is empty: give the chart image's path")
    out_dir = check_out_dir(args.out)
    seed = 0 if args.seed is None else args.seed
    if not 0 <= seed <= LIMITS["seed"]:
        raise InputError(f"--seed must be an integer >= 0, got {seed}")
    lo, hi = LIMITS["meters_per_pixel"]
    mpp = args.meters_per_pixel
    if mpp is not None and not (np.isfinite(mpp) and lo <= mpp <= hi):
        raise InputError(f"--meters-per-pixel must be a number in [{lo:g}, {hi:g}], got {mpp:g}")
    if os.path.isfile(args.image):
        check_chart_size(args.image)
    try:
        loaded = load_chart(args.image, mpp, n_clusters=args.n_clusters,
                            water_color=args.water_color,
                            water_pixel=_parse_pixel(args.water_pixel), seed=seed)
    except ChartError as exc:
        msg = chart_option_error(str(exc), GRID_OPTIONS.get)
        if msg == str(exc):
            raise
        raise ChartError(msg) from None
    write_grid_outputs(loaded, out_dir, quiet=args.quiet)
    return EXIT_OK


def run_plan(args) -> int:
    """Planning mode: scenario (+ overrides) -> mission files in --out."""
    from engine.scenario import parse_scenario, read_scenario_file
    from tools import plan_cli

    if args.n_clusters is not None or args.water_color or args.water_pixel:
        raise InputError("--n-clusters/--water-color/--water-pixel: set them in the scenario's "
                         "chart section (or use --grid-only)")
    if args.scenario is not None and not str(args.scenario).strip():
        raise InputError("--scenario is empty: give a scenario file")
    scenario_path = args.scenario if args.scenario is not None else plan_cli.DEFAULT_SCENARIO
    data, base_dir = read_scenario_file(scenario_path)
    data = plan_cli.apply_overrides(data, args)
    if args.scenario is None and args.image is not None and (args.start is None
                                                             or args.goal is None):
        raise InputError("a chart other than the bundled one needs --start and --goal "
                         "(or a --scenario that gives them)")
    scenario = parse_scenario(data, base_dir, source=os.path.basename(str(scenario_path)),
                              cli=plan_cli.data_cli(args))
    # a bad --out fails now, not after the planning
    out_dir = plan_cli.check_out_dir(args.out if args.out is not None else plan_cli.DEFAULT_OUT)

    from tools.mission import plan_mission

    progress, finish = plan_cli.make_progress(quiet=args.quiet, verbose=args.verbose,
                                              n_goals=len(scenario.goals),
                                              n_generations=scenario.planner.iterations)
    try:
        mission = plan_mission(scenario, arch=args.arch or "cpu", refine=not args.no_refine,
                               progress=progress)
    finally:
        finish()
    # the final check: no infeasible path is handed out (issue 10, item 1)
    checks = plan_cli.final_checks(mission)
    infeasible = plan_cli.infeasible_error(mission, checks)
    if infeasible is not None and not args.allow_infeasible:
        raise infeasible
    files = plan_cli.write_mission(mission, mission.resolved, out_dir,
                                   figures=not args.no_figures, checks=checks,
                                   allow_infeasible=args.allow_infeasible)
    if not args.quiet:
        for line in plan_cli.summary_lines(mission):
            print(line)
        print(f"wrote {', '.join(files)} to {out_dir}")
    if infeasible is not None:
        raise type(infeasible)(f"{infeasible} (diagnosis in {out_dir / 'path.json'}; no "
                               f"mission file for it)", infeasible.violation,
                               goal=infeasible.goal)
    return EXIT_OK


# --- one line per error, whatever the libraries print ---------------------------------------
@contextlib.contextmanager
def _captured_fds():
    """C-level writes to file descriptors 1 and 2 (libpng, Taichi's logger, Ipopt) go to
    a temporary file while Python's own sys.stdout/sys.stderr keep writing where they did.
    Yields a dict that holds the captured bytes after the block."""
    saved, files, swaps = {}, {}, {}
    out = {"text": ""}
    for fd, name in ((1, "stdout"), (2, "stderr")):
        stream = getattr(sys, name)
        try:
            stream.flush()
            is_fd = stream.fileno() == fd
        except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
            is_fd = False
        try:
            saved[fd] = os.dup(fd)
        except OSError:
            continue
        f = tempfile.TemporaryFile()
        os.dup2(f.fileno(), fd)
        files[fd] = f
        if is_fd:
            new = open(os.dup(saved[fd]), "w", buffering=1,
                       encoding=getattr(stream, "encoding", None) or "utf-8",
                       errors=getattr(stream, "errors", None) or "backslashreplace")
            swaps[name] = (stream, new)
            setattr(sys, name, new)
    try:
        yield out
    finally:
        for name, (old, new) in swaps.items():
            with contextlib.suppress(Exception):
                new.flush()
            setattr(sys, name, old)
            with contextlib.suppress(Exception):
                new.close()
        for fd, dup in saved.items():
            os.dup2(dup, fd)
            os.close(dup)
        chunks = []
        for f in files.values():
            f.seek(0)
            chunks.append(f.read().decode("utf-8", "replace"))
            f.close()
        out["text"] = "".join(chunks)


@contextlib.contextmanager
def _quiet_libraries():
    """Python warnings (NumPy RuntimeWarnings, Taichi's SyntaxWarnings, ...) recorded, not
    printed; C-level output captured (:func:`_captured_fds`). Yields a dict with
    "warnings" (lines) and "output" (text) filled in after the block."""
    got = {"warnings": [], "output": ""}

    def show(message, category, filename, lineno, file=None, line=None):
        if len(got["warnings"]) < 200:
            first = str(message).strip().splitlines()[0] if str(message).strip() else ""
            got["warnings"].append(f"{category.__name__}: {first} ({filename}:{lineno})")

    with warnings.catch_warnings():
        warnings.simplefilter("default")
        warnings.showwarning = show
        with _captured_fds() as fds:
            yield got
    got["output"] = fds["text"]


def _one_line(text) -> str:
    return " ".join(str(text).split())


def main(argv=None) -> int:
    from engine.safety import UnsafePathError
    from tools.plan_cli import Terminated, signals_handled

    verbose = False
    code, message, trace = EXIT_OK, None, None
    libs = {"warnings": [], "output": ""}
    try:
        with signals_handled(), _quiet_libraries() as libs:
            try:
                args = build_parser().parse_args(argv)
                verbose = args.verbose
                code = run_grid_only(args) if args.grid_only else run_plan(args)
            except InputError as exc:
                code, message = EXIT_INPUT, str(exc)
            except UnsafePathError as exc:
                code, message = EXIT_INFEASIBLE, str(exc)
            except MemoryError:
                code, message = EXIT_ERROR, ("out of memory (the input is within the limits "
                                             "but too large for this machine)")
            except OSError as exc:
                where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
                code, message = EXIT_ERROR, (f"cannot write the outputs{where}: "
                                             f"{exc.strerror or exc}")
                trace = traceback.format_exc()
            except Exception as exc:  # noqa: BLE001 - a bug: one line, the trace with -v
                code = EXIT_ERROR
                message = (f"internal error: {type(exc).__name__}: {exc} (run with -v for "
                           f"the traceback; please report it)")
                trace = traceback.format_exc()
    except (Terminated, KeyboardInterrupt) as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        code = 128 + int(signum)
        message = f"interrupted by {signal.Signals(signum).name}: nothing written"
    except SystemExit as exc:  # --help, --version
        return exc.code if isinstance(exc.code, int) else 0
    if verbose:
        for w in libs.get("warnings", []):
            print(f"warning: {w}", file=sys.stderr)
        if libs.get("output"):
            sys.stderr.write(libs["output"])
        if trace:
            sys.stderr.write(trace)
    if message is not None:
        print(f"error: {_one_line(message)}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
