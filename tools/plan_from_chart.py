"""Plan an AUV path on a chart image (command line; installed as ``auv-plan``).

Planning mode (the default)::

    auv-plan [IMAGE] [--scenario FILE] [--start x,y,z | --start-latlon LAT,LON,DEPTH]
        [--goal x,y,z ...] [--goal-latlon LAT,LON,DEPTH ...] [--meters-per-pixel M]
        [--seed N] [--out DIR] [--export moos,ros,kml,gpx,geojson,qgc|all|none]
        [--arch auto|cpu|cuda|vulkan] [--no-refine] [--no-figures] [-v|-q] [--version]
        [--currents FILE] [--depart ISO] [--bathymetry FILE]

With no arguments it plans on the bundled Benoit's Cove chart with the bundled default
scenario (tools/default_scenario.json) and writes to ./plan_output. Command-line values
override the scenario file's. It writes DIR/path.json, DIR/path.csv, the figures, and the
exports --export names (default: every one the chart allows: on a georeferenced chart
QGroundControl mission.plan, MOOS-IvP mission.moos/.bhv, ROS path_ros.yaml, path.kml,
path.gpx, path.geojson; without a georeference path_ros.yaml only, in the chart frame).

Grid-only mode (issue 2)::

    auv-plan IMAGE --grid-only --out DIR [--meters-per-pixel M]
        [--seed N] [--n-clusters K] [--water-color '#rrggbb' | --water-pixel ROW,COL] [-q]

writes DIR/occupancy.png (same size as the image: 255 allowed water, 0 forbidden), with
its world file (occupancy.pgw, .prj) on a georeferenced chart, and DIR/grid.json
(meters_per_pixel, shape, georeference if any, water fraction, seed, ...).

Files are written into a staging folder and moved into place, so nothing is written when
anything fails (or SIGINT/SIGTERM arrives); only files this run writes are replaced, and a
manifest of them goes into path.json (grid.json). Every error is one line ``error: ...`` on
stderr (library warnings are kept off the terminal; -v shows them, and the library's
``logging`` debug messages), with exit status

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
import logging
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

log = logging.getLogger("tools.plan_from_chart")  # not "__main__" when run as a script

GRID_FILES = ("occupancy.png", "grid.json")

EXIT_OK, EXIT_ERROR, EXIT_INPUT, EXIT_INFEASIBLE = 0, 1, 2, 3


class UsageError(InputError):
    """A command-line usage error (argparse's), reported on one line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse prints usage + error and exits: one line instead
        raise UsageError(f"{message} (see --help)")


class _OrderedGoal(argparse.Action):
    """--goal and --goal-latlon append to their own lists and to one ordered list
    (``goal_order``: [(dest, text)]), so mixed goals keep the order they were given in."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, [*(getattr(namespace, self.dest, None) or []), values])
        namespace.goal_order = [*(getattr(namespace, "goal_order", None) or []),
                                (self.dest, values)]


DIST_NAME = "auv-de-planner"
PROG_NAMES = ("auv-plan", "plan_from_chart.py")


def package_version() -> str:
    """The installed package's version (importlib.metadata), else pyproject.toml's."""
    import importlib.metadata as md

    try:
        return md.version(DIST_NAME)
    except md.PackageNotFoundError:
        pass
    try:
        import tomllib

        with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
            return str(tomllib.load(fh)["project"]["version"]) + " (not installed)"
    except (OSError, KeyError, ValueError):
        return "unknown"


def prog_name(argv0: str | None = None) -> str:
    """The name the program was invoked by: auv-plan (the console script) or
    plan_from_chart.py; anything else (python -c, a test runner) is called auv-plan."""
    name = os.path.basename(sys.argv[0] if argv0 is None else argv0)
    return name if name in PROG_NAMES else PROG_NAMES[0]


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    p = _Parser(
        prog=prog_name() if prog is None else prog,
        description="Plan a safe, fast 3-D AUV path on a chart image, in ocean currents and "
                    "among moving hazards (Differential Evolution + CasADi/Ipopt).")
    p.add_argument("image", nargs="?", default=None,
                   help="chart image (PNG, JPEG or TIFF; a world file beside it or GeoTIFF "
                        "tags give its latitude/longitude). Default: the scenario's chart, "
                        "else the bundled Benoit's Cove chart")
    p.add_argument("--scenario", default=None, metavar="FILE",
                   help="scenario file (JSON or TOML; see README). Default: the bundled "
                        "tools/default_scenario.json")
    p.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    p.add_argument("--start", default=None, metavar="x,y,z",
                   help="start, NED metres from the chart's SW corner (x north, y east, z depth)")
    p.add_argument("--start-latlon", default=None, metavar="LAT,LON,DEPTH",
                   help="start as WGS-84 latitude, longitude (degrees) and depth (m); needs a "
                        "georeferenced chart")
    p.add_argument("--goal", action=_OrderedGoal, default=None, metavar="x,y,z",
                   help="a destination (repeat for several from the same start)")
    p.add_argument("--goal-latlon", action=_OrderedGoal, default=None,
                   metavar="LAT,LON,DEPTH",
                   help="a destination as latitude, longitude, depth (repeatable; mixes with "
                        "--goal in the order given)")
    p.set_defaults(goal_order=None)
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
    p.add_argument("--currents", default=None, metavar="FILE",
                   help="a CF NetCDF current forecast (CMEMS, HYCOM, ...) to plan through, "
                        "in time and depth (overrides the scenario's current; docs/data.md)")
    p.add_argument("--bathymetry", default=None, metavar="FILE",
                   help="a seafloor (GEBCO-style NetCDF elevation, or a GeoTIFF): the path "
                        "keeps vehicle.bottom_clearance above it and shallows become land "
                        "(overrides the scenario's bathymetry; docs/data.md)")
    p.add_argument("--depart", default=None, metavar="ISO",
                   help="departure time, ISO 8601 UTC, e.g. 2026-12-16T06:00:00Z (default: "
                        "the scenario's, else the forecast's first time)")
    p.add_argument("--depart-window", default=None, metavar="START,END[,STEP]",
                   help="plan each departure from START to END every STEP (default 1h; e.g. "
                        "30m) through the forecast, report each one's travel times and plan "
                        "the mission at the best (least summed travel time)")
    p.add_argument("--no-refine", action="store_true",
                   help="skip the CasADi/Ipopt refinement; DE's best path is the result")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--export", default=None, metavar="LIST",
                   help="exports to write, a comma list of moos (mission.moos + .bhv), ros "
                        "(path_ros.yaml), kml, gpx, geojson, qgc (mission.plan); or all, or "
                        "none. Default: all that the chart allows (without a georeference: "
                        "ros only). path.json and path.csv are always written")
    p.add_argument("--allow-infeasible", action="store_true",
                   help="when a goal's path fails the final check, still write path.json "
                        "(\"feasible\": false, where it fails) and the figures for diagnosis; "
                        "never a mission file for it (exit status 3 all the same)")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="say more as it goes (progress, debug log, library warnings)")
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
        from engine.documents import grid_document

        info = grid_document(loaded)
        info["manifest"] = manifest(tmp, names, "grid.json")
        with open(os.path.join(tmp, "grid.json"), "w") as fh:
            json.dump(info, fh, indent=2)
            fh.write("\n")
        publish(tmp, out_dir, names, "grid.json")
    for n in names:
        log.info("%s written", n)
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
        ("--start-latlon", args.start_latlon is not None),
        ("--goal", args.goal is not None), ("--goal-latlon", args.goal_latlon is not None),
        ("--export", args.export is not None), ("--arch", args.arch is not None),
        ("--currents", args.currents is not None), ("--depart", args.depart is not None),
        ("--bathymetry", args.bathymetry is not None),
        ("--depart-window", args.depart_window is not None),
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
    requested = plan_cli.parse_exports(args.export)
    data = plan_cli.apply_overrides(data, args)
    if args.scenario is None and args.image is not None and (
            (args.start is None and args.start_latlon is None)
            or (args.goal is None and args.goal_latlon is None)):
        raise InputError("a chart other than the bundled one needs --start (or "
                         "--start-latlon) and --goal (or --goal-latlon), or a --scenario "
                         "that gives them")
    scenario = parse_scenario(data, base_dir, source=os.path.basename(str(scenario_path)),
                              cli=plan_cli.data_cli(args))
    if scenario.closed_loop:  # the campaign tool's sections: checked here, not used
        from sim.config import parse_closed_loop

        parse_closed_loop(scenario.closed_loop, scenario.source)
    if requested:  # formats named explicitly: can this chart take them? (before any work)
        georeferenced = plan_cli.chart_georeferenced(scenario)
        if georeferenced is False:
            plan_cli.choose_exports(requested, False,
                                    chart=f"the chart {scenario.chart.image.name}")
    # a bad --out fails now, not after the planning
    out_dir = plan_cli.check_out_dir(args.out if args.out is not None else plan_cli.DEFAULT_OUT)
    window = None
    if args.depart_window is not None:
        if args.depart is not None:
            raise InputError("give --depart or --depart-window, not both")
        departures = plan_cli.parse_depart_window(args.depart_window)
        if scenario.current_file is None:
            raise InputError("--depart-window needs a current forecast (--currents FILE or "
                             "the scenario's current.file)")
        from dataclasses import replace

        def said(row):
            if not args.quiet:
                times = ", ".join(f"{t:.1f} s" for t in row["travel_time_s"])
                print(f"departure {row['depart']}: {times}"
                      + ("" if all(row["feasible"]) else " (DE path infeasible)"))

        rows = plan_cli.departure_sweep(scenario, departures, arch=args.arch or "cpu",
                                        progress=said)
        best = plan_cli.best_departure(rows)
        window = {"departures": rows, "best": best["depart"],
                  "criterion": "least summed travel time of the goals, DE only (no "
                               "refinement), among departures whose DE paths are feasible"}
        if not args.quiet:
            print(f"best departure {best['depart']}: planning the mission there")
        scenario = replace(scenario, depart=best["depart"])

    from engine.mission import plan_mission

    progress, finish = plan_cli.make_progress(quiet=args.quiet, verbose=args.verbose,
                                              n_goals=len(scenario.goals),
                                              n_generations=scenario.planner.iterations)
    drawn = []  # the figures the refinement does not change, drawn before it ends
    early = []  # Fig. 1, drawn from the world on where a core is idle

    def world_drawn(world_only):
        from tools.figures import IdleDrawn

        early.append(IdleDrawn(world_only))

    def predraw(so_far):
        from tools.figures import AFTER_REFINEMENT, BEFORE_REFINEMENT, PreDrawn

        # Fig. 1 and 5 during the refinement (Fig. 1 not if drawn ahead by now), and by
        # the same (by then warm) child Fig. 2 and 6 once it is sent the refined paths
        got = early[0].take() if early else {}
        log.debug("figures: %s", "Fig. 1 drawn ahead" if got else
                  "Fig. 1 not drawn ahead in time: drawn during the refinement")
        drawn.append(PreDrawn(so_far, names=BEFORE_REFINEMENT, later=AFTER_REFINEMENT,
                              given=got))

    try:
        # the figures' imports (matplotlib) while the planner waits for its helper
        prefetch = None if args.no_figures else (lambda: __import__("tools.figures"))
        mission = plan_mission(scenario, arch=args.arch or "cpu", refine=not args.no_refine,
                               progress=progress, while_waiting=prefetch,
                               while_refining=None if args.no_figures else predraw,
                               on_world=None if args.no_figures else world_drawn)
        if window is not None:  # path.json's "departure_window" (engine.documents)
            mission.departure_window = window
        # the final check: no infeasible path is handed out (issue 10, item 1)
        checks = plan_cli.final_checks(mission)
        infeasible = plan_cli.infeasible_error(mission, checks)
        if infeasible is not None and not args.allow_infeasible:
            raise infeasible
        files = plan_cli.write_mission(mission, out_dir, figures=not args.no_figures,
                                       checks=checks, allow_infeasible=args.allow_infeasible,
                                       formats=requested, progress=progress,
                                       departure=getattr(mission.world, "depart", None),
                                       drawn=drawn[0] if drawn else None)
    finally:
        for job in early + drawn:
            job.close()
        finish()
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


# --- logging: the library logs through logging.getLogger(__name__); the CLI shows it ------
OUR_PACKAGES = ("maps", "engine", "refine", "ocean", "sim", "tools", "__main__")


class _StderrHandler(logging.Handler):
    """Writes to whatever sys.stderr is when a record arrives (the CLI swaps the stream
    while it runs, see :func:`_captured_fds`)."""

    def emit(self, record):
        try:
            sys.stderr.write(self.format(record) + "\n")
            sys.stderr.flush()
        except Exception:  # noqa: BLE001 - logging's own convention
            self.handleError(record)


class _LineFormatter(logging.Formatter):
    """``warning: message`` (and ``debug: engine.scenario: message`` with -v)."""

    def __init__(self, verbose: bool):
        super().__init__()
        self.verbose = verbose

    def format(self, record):
        text = _one_line(record.getMessage())
        if self.verbose:
            return f"{record.levelname.lower()}: {record.name}: {text}"
        return f"{record.levelname.lower()}: {text}"


@contextlib.contextmanager
def logging_configured(*, verbose: bool, quiet: bool):
    """For one run: our packages' log records on stderr -- WARNING and above by default,
    everything with -v (other libraries' warnings too), nothing with -q. Undone after."""
    root = logging.getLogger()
    ours = [logging.getLogger(n) for n in OUR_PACKAGES]
    saved = [(lg, lg.level) for lg in ours]
    if quiet:
        handler = logging.NullHandler()
    else:
        handler = _StderrHandler(logging.DEBUG if verbose else logging.WARNING)
        handler.setFormatter(_LineFormatter(verbose))
        if not verbose:  # other libraries' records stay off the terminal (as their warnings)
            handler.addFilter(lambda r: r.name.split(".")[0] in OUR_PACKAGES)
    for lg in ours:
        lg.setLevel(logging.DEBUG if verbose else logging.WARNING)
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        for lg, level in saved:
            lg.setLevel(level)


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
                if args.verbose and args.quiet:
                    raise UsageError("give -v or -q, not both")
                with logging_configured(verbose=args.verbose, quiet=args.quiet):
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


def leave(code: int) -> None:
    """End the process with ``code`` once everything is written, without the interpreter's
    teardown of the loaded libraries (0.2-0.25 s of freeing Taichi's, CasADi's and
    matplotlib's objects that nobody waits for). What that teardown would have done for us
    is done first: the exit handlers (multiprocessing's children, logging), Taichi's offline
    cache written (``ti.reset``: a first run's compiled kernels are stored then), the
    standard streams flushed."""
    import atexit

    try:
        if "taichi" in sys.modules:
            try:
                sys.modules["taichi"].reset()
            except Exception:  # noqa: BLE001 - the cache is a speed-up; the exit handlers matter
                pass
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)


def cli() -> None:
    """The ``auv-plan`` command: :func:`main` on ``sys.argv``, then :func:`leave`."""
    leave(main())


if __name__ == "__main__":
    cli()
