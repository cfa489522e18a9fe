"""Planning mode of tools/plan_from_chart.py: scenario + overrides -> mission files.

Kept apart from the argument parser so that tests can drive it with a dict.

Files: every output is written into a staging folder (inside --out when it exists, else
beside it) and moved into place at the end (:func:`publish`), with SIGINT/SIGTERM deferred
while the files move. Only files written in this run are replaced; the run's manifest
(names, sizes, SHA-256) goes into path.json (grid.json in --grid-only mode), and a file of
an earlier run is removed only if that run's manifest lists it with the same content.
"""

from __future__ import annotations

import contextlib
import copy
import errno
import hashlib
import json
import logging
import os
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from engine import safety
from maps.errors import InputError
from tools import outputs

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENARIO = ROOT / "tools" / "default_scenario.json"
DEFAULT_OUT = "plan_output"


def parse_point(text: str, what: str) -> list[float]:
    """'x,y,z' -> [x, y, z] (metres, NED), or an InputError naming the option."""
    if not str(text).strip():
        raise InputError(f"{what} is empty: give x,y,z in metres (e.g. 1200,800,20)")
    parts = [p.strip() for p in str(text).split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{what} must be x,y,z in metres (e.g. 1200,800,20), got {text!r}")
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise InputError(f"{what} must be three finite numbers x,y,z, got {text!r}")
    return vals


def parse_latlon_point(text: str, what: str) -> dict:
    """'lat,lon,depth' -> {"lat", "lon", "depth"} (degrees, metres), or an InputError
    naming the option."""
    example = "(e.g. 49.04,-58.13,10)"
    if not str(text).strip():
        raise InputError(f"{what} is empty: give LAT,LON,DEPTH in degrees and metres {example}")
    parts = [p.strip() for p in str(text).split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{what} must be LAT,LON,DEPTH in degrees and metres {example}, "
                         f"got {text!r}") from None
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise InputError(f"{what} must be three finite numbers LAT,LON,DEPTH {example}, "
                         f"got {text!r}")
    lat, lon, depth = vals
    if not -90.0 <= lat <= 90.0:
        raise InputError(f"{what}: latitude {lat:g} is outside [-90, 90] (LAT,LON,DEPTH "
                         f"{example})")
    if not -180.0 <= lon <= 180.0:
        raise InputError(f"{what}: longitude {lon:g} is outside [-180, 180] (LAT,LON,DEPTH "
                         f"{example})")
    return {"lat": lat, "lon": lon, "depth": depth}


CLI_FIELDS = {"chart.image": "IMAGE", "chart.meters_per_pixel": "--meters-per-pixel",
              "start": "--start", "goals": "--goal", "planner.seed": "--seed",
              "current": "--currents", "current.file": "--currents", "depart": "--depart",
              "bathymetry": "--bathymetry"}
"""Scenario fields the command line may set -> the option named in their errors."""


def _goal_options(args) -> list[tuple[str, str]]:
    """The goals given on the command line, in order: [(option, text)]."""
    order = getattr(args, "goal_order", None)
    if order:
        return [("--goal" if dest == "goal" else "--goal-latlon", text) for dest, text in order]
    return ([("--goal", g) for g in (getattr(args, "goal", None) or [])]
            + [("--goal-latlon", g) for g in (getattr(args, "goal_latlon", None) or [])])


def apply_overrides(data: dict, args) -> dict:
    """Command-line values override the scenario file's.

    Returns the new dict; ``data_cli(args)`` says which fields came from the command line
    (pass it to ``parse_scenario(..., cli=...)`` so that their errors name the option).
    """
    data = copy.deepcopy(data)
    image = getattr(args, "image", None)
    if image is not None:
        if not str(image).strip():
            raise InputError("IMAGE is empty: give the chart image's path")
        chart = data.setdefault("chart", {})
        if not isinstance(chart, dict):
            raise InputError("scenario field 'chart' must be an object")
        path = Path(image)
        if not path.exists():
            raise InputError(f"chart image {image}: no such file")
        chart["image"] = str(path.resolve())
    if getattr(args, "meters_per_pixel", None) is not None:
        chart = data.setdefault("chart", {})
        if not isinstance(chart, dict):
            raise InputError("scenario field 'chart' must be an object")
        chart["meters_per_pixel"] = args.meters_per_pixel
    start, start_ll = getattr(args, "start", None), getattr(args, "start_latlon", None)
    if start is not None and start_ll is not None:
        raise InputError("give --start or --start-latlon, not both")
    if start is not None:
        data["start"] = parse_point(start, "--start")
    elif start_ll is not None:
        data["start"] = parse_latlon_point(start_ll, "--start-latlon")
    goals = _goal_options(args)
    if goals:
        data.pop("goal", None)
        data["goals"] = [parse_point(t, opt) if opt == "--goal" else
                         parse_latlon_point(t, opt) for opt, t in goals]
    if getattr(args, "seed", None) is not None:
        planner = data.setdefault("planner", {})
        if not isinstance(planner, dict):
            raise InputError("scenario field 'planner' must be an object")
        planner["seed"] = args.seed
    currents = getattr(args, "currents", None)
    if currents is not None:
        if not str(currents).strip():
            raise InputError("--currents is empty: give a NetCDF current forecast file")
        path = Path(currents)
        if not path.is_file():
            raise InputError(f"--currents {currents}: no such file")
        old = data.get("current")
        depth = old.get("depth") if isinstance(old, dict) and "file" in old else None
        data["current"] = {"file": str(path.resolve())}
        if depth is not None:
            data["current"]["depth"] = depth
    if getattr(args, "depart", None) is not None:
        data["depart"] = args.depart
    bathymetry = getattr(args, "bathymetry", None)
    if bathymetry is not None:
        if not str(bathymetry).strip():
            raise InputError("--bathymetry is empty: give a seafloor file (GEBCO-style "
                             "NetCDF or GeoTIFF)")
        path = Path(bathymetry)
        if not path.is_file():
            raise InputError(f"--bathymetry {bathymetry}: no such file")
        old = data.get("bathymetry")
        keep = {k: old[k] for k in ("variable", "positive")
                if isinstance(old, dict) and k in old}
        data["bathymetry"] = {"file": str(path.resolve()), **keep}
    return data


MAX_DEPARTURES = 49
"""Most departures ``--depart-window`` plans (e.g. two days hourly)."""


def parse_depart_window(text: str, option: str = "--depart-window") -> list[str]:
    """``START,END[,STEP]`` (ISO 8601 UTC times; STEP a duration such as 30m, 1h, 900s or
    a number of minutes, default 1h) -> the departures START, START + STEP, ... <= END as
    "...Z" strings."""
    from engine.utc import format_utc, parse_utc

    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (2, 3) or not all(parts):
        raise InputError(f"{option} must be START,END[,STEP] (ISO 8601 UTC times, STEP e.g. "
                         f"30m or 1h), got {text!r}")
    try:
        t0, t1 = parse_utc(parts[0]), parse_utc(parts[1])
    except InputError as exc:
        raise InputError(f"{option}: {exc}") from None
    step_s = 3600.0
    if len(parts) == 3:
        m = re.fullmatch(r"(\d+(?:\.\d*)?)\s*([smh]?)", parts[2].lower())
        if not m or float(m.group(1)) <= 0:
            raise InputError(f"{option}: STEP must be a positive duration such as 30m, 1h or "
                             f"900s, got {parts[2]!r}")
        step_s = float(m.group(1)) * {"s": 1.0, "m": 60.0, "h": 3600.0, "": 60.0}[m.group(2)]
    if t1 < t0:
        raise InputError(f"{option}: END {format_utc(t1)} is before START {format_utc(t0)}")
    span = (t1 - t0) / np.timedelta64(1, "ms") / 1000.0
    n = int(np.floor(span / step_s + 1e-9)) + 1
    if n > MAX_DEPARTURES:
        raise InputError(f"{option}: {n} departures, at most {MAX_DEPARTURES} (a longer STEP "
                         f"or a shorter window)")
    return [format_utc(t0 + np.timedelta64(int(round(k * step_s * 1000)), "ms"))
            for k in range(n)]


def departure_sweep(scenario, departures, *, arch="cpu", progress=None) -> list[dict]:
    """Plan ``scenario`` (engine.scenario.Scenario with a forecast) at each departure,
    DE only (no refinement), in this process (one kernel, compiled once): [{"depart",
    "travel_time_s" (per goal), "total_s", "feasible" (DE's paths), "arrival_utc"}]."""
    from dataclasses import replace

    from engine.mission import plan_mission
    from engine.scenario import scenario_grid
    from engine.utc import utc_after

    grid = scenario_grid(scenario)
    rows = []
    for d in departures:
        m = plan_mission(replace(scenario, depart=d), arch=arch, refine=False, grid=grid,
                         workers=1)
        times = [float(g.travel_time_s) for g in m.goals]
        rows.append({"depart": d, "travel_time_s": times, "total_s": float(sum(times)),
                     "feasible": [bool(g.evaluation.feasible) for g in m.goals],
                     "arrival_utc": [utc_after(d, [t])[0] for t in times]})
        if progress is not None:
            progress(rows[-1])
    return rows


def best_departure(rows) -> dict:
    """The departure whose goals' summed travel time is least, among those whose DE paths
    are all feasible (else among all)."""
    ok = [r for r in rows if all(r["feasible"])] or rows
    return min(ok, key=lambda r: r["total_s"])


def data_cli(args) -> dict:
    """The scenario fields the command line set -> their option (for error messages)."""
    given = {"chart.image": getattr(args, "image", None),
             "chart.meters_per_pixel": getattr(args, "meters_per_pixel", None),
             "start": getattr(args, "start", None), "goals": getattr(args, "goal", None),
             "planner.seed": getattr(args, "seed", None),
             "current": getattr(args, "currents", None),
             "current.file": getattr(args, "currents", None),
             "depart": getattr(args, "depart", None),
             "bathymetry": getattr(args, "bathymetry", None)}
    out = {k: CLI_FIELDS[k] for k, v in given.items() if v is not None}
    if getattr(args, "start_latlon", None) is not None:
        out["start"] = "--start-latlon"
    goals = _goal_options(args)
    kinds = sorted({opt for opt, _ in goals})
    if len(kinds) == 1:
        out["goals"] = kinds[0]
    elif kinds:  # both: each goal named by its own option
        out["goals"] = "--goal/--goal-latlon"
        out.update({f"goals[{i}]": opt for i, (opt, _) in enumerate(goals)})
    return out


# --- signals: SIGINT and SIGTERM end the run cleanly ---------------------------------------
class Terminated(BaseException):
    """SIGTERM (or SIGINT) arrived: unwind, removing the staging folder, and exit."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


_SIGNALS = {"defer": 0, "pending": None, "active": False, "writing": 0, "term": None}


def _on_signal(signum, frame):  # noqa: ARG001 - the signal module's signature
    if _SIGNALS["defer"]:
        _SIGNALS["pending"] = signum
        return
    raise Terminated(signum)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def signals_handled():
    """For the whole run: SIGINT raises :class:`Terminated` (so every ``finally`` and
    staging clean-up runs). SIGTERM keeps its default action -- the process ends at once,
    even inside a long compile -- except while our files are on disk (:func:`staged`),
    where it raises :class:`Terminated` too. Both wait while :func:`signals_deferred`
    holds them. The previous handlers come back at the end. A no-op outside the main
    thread."""
    if not _main_thread():
        yield
        return
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    _SIGNALS.update(active=True, term=old[signal.SIGTERM])
    signal.signal(signal.SIGINT, _on_signal)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _SIGNALS.update(active=False, pending=None, writing=0, term=None)


@contextlib.contextmanager
def _term_caught():
    """SIGTERM raises Terminated within (only under :func:`signals_handled`, and not when
    the caller's SIGTERM was ignored)."""
    arm = _SIGNALS["active"] and _main_thread() and _SIGNALS["term"] is not signal.SIG_IGN
    if arm:
        if _SIGNALS["writing"] == 0:
            signal.signal(signal.SIGTERM, _on_signal)
        _SIGNALS["writing"] += 1
    try:
        yield
    finally:
        if arm:
            _SIGNALS["writing"] -= 1
            if _SIGNALS["writing"] == 0:
                signal.signal(signal.SIGTERM, _SIGNALS["term"])


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGINT/SIGTERM while the outputs move into place: a signal arriving then is
    acted on (Terminated raised) once every file is in place, never half-way."""
    _SIGNALS["defer"] += 1
    try:
        yield
    finally:
        _SIGNALS["defer"] -= 1
        pending = _SIGNALS["pending"]
        if not _SIGNALS["defer"] and pending is not None:
            _SIGNALS["pending"] = None
            raise Terminated(pending)


# --- the output folder --------------------------------------------------------------------
STAGING_PREFIX = ".plan_from_chart.tmp-"
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,200}$")


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def check_out_dir(out_dir, option: str = "--out") -> Path:
    """out_dir, absolute, if it can receive the outputs; else an InputError (one line).

    Checked before any work: not empty, a folder (or absent with an existing parent), and
    writable -- a staging folder is made and removed where the real one will be.
    """
    if out_dir is None or not str(out_dir).strip():
        raise InputError(f"{option} is empty: give the output folder")
    out_dir = Path(out_dir).resolve()
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{option} {out_dir}: exists and is not a folder")
    if not out_dir.exists() and not out_dir.parent.is_dir():
        raise InputError(f"{option} {out_dir}: its parent folder does not exist")
    where = out_dir if out_dir.is_dir() else out_dir.parent
    try:
        with _term_caught():
            probe = tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=where)
            os.rmdir(probe)
    except OSError as exc:
        raise InputError(f"{option} {out_dir}: cannot write there "
                         f"({exc.strerror or exc})") from None
    return out_dir


def staging_dir(out_dir) -> Path:
    """A new empty folder for the outputs: inside out_dir when it exists (same file
    system, whatever is mounted where), else beside it (it becomes out_dir by a rename).
    Its permissions follow the umask (mkdtemp makes it 0700)."""
    out_dir = check_out_dir(out_dir)
    if out_dir.is_dir():
        tmp = tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out_dir)
    else:
        tmp = tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent)
    os.chmod(tmp, 0o777 & ~_umask())
    return Path(tmp)


@contextlib.contextmanager
def staged(out_dir):
    """A staging folder for out_dir (:func:`staging_dir`), removed if the block fails or
    a signal arrives (SIGTERM included: it is caught while the folder exists). The block
    ends with :func:`publish`."""
    with _term_caught():
        tmp = staging_dir(out_dir)
        try:
            yield tmp
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        finally:
            if tmp.exists() and not any(tmp.iterdir()):  # published: an empty husk
                with contextlib.suppress(OSError):
                    tmp.rmdir()


def file_entry(path: Path) -> dict:
    """{"name", "bytes", "sha256"} of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return {"name": path.name, "bytes": path.stat().st_size, "sha256": h.hexdigest()}


def manifest(tmp: Path, names, doc_name: str) -> dict:
    """What this run writes: every file of ``names`` in ``tmp`` with its size and SHA-256,
    and ``doc_name`` (the document holding the manifest, written last) by name."""
    files = [file_entry(Path(tmp) / n) for n in names if n != doc_name]
    files.append({"name": doc_name})
    return {"written_by": "tools/plan_from_chart.py", "files": files,
            "note": "only files listed here, unchanged, are ever removed by a later run"}


def previous_outputs(out_dir: Path, doc_name: str) -> list[dict]:
    """The manifest entries of the earlier run recorded in out_dir/doc_name (plain names
    with a SHA-256 only); [] when there is none or it cannot be read."""
    try:
        doc = json.loads((Path(out_dir) / doc_name).read_text(encoding="utf-8"))
        files = doc["manifest"]["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    out = []
    for e in files if isinstance(files, list) else []:
        if (isinstance(e, dict) and isinstance(e.get("name"), str)
                and _SAFE_NAME.match(e["name"]) and isinstance(e.get("sha256"), str)):
            out.append(e)
    return out


def stale_outputs(out_dir: Path, previous: list[dict], new_names) -> list[Path]:
    """Files of the earlier run not written now, still exactly as that run wrote them
    (regular files, same SHA-256): the only files a run ever removes."""
    new = set(new_names)
    stale = []
    for e in previous:
        p = Path(out_dir) / e["name"]
        if e["name"] in new or p.is_symlink() or not p.is_file():
            continue
        try:
            if file_entry(p)["sha256"] == e["sha256"]:
                stale.append(p)
        except OSError:
            continue
    return stale


def _move(src: Path, dst: Path) -> None:
    """Move one file, replacing dst; across file systems (EXDEV) by a copy into a hidden
    name beside dst and a rename, so dst is never seen half-written."""
    try:
        os.replace(src, dst)
        return
    except OSError as exc:
        if exc.errno != errno.EXDEV:
            raise
    part = dst.parent / f".{dst.name}.part-{os.getpid()}"
    try:
        shutil.copy2(src, part)
        os.replace(part, dst)
    except BaseException:
        with contextlib.suppress(OSError):
            part.unlink()
        raise
    src.unlink()


def publish(tmp: Path, out_dir: Path, names=None, doc_name: str | None = None) -> None:
    """Move the finished files ``names`` (default: all) of ``tmp`` into ``out_dir`` and
    remove ``tmp``. Signals wait until every file is in place.

    A missing out_dir becomes tmp by one rename (its permissions follow the umask). An
    existing one: each new file replaces the file of that name (``doc_name`` last); of the
    files the earlier run's manifest (in out_dir/doc_name) lists, those not written now
    and unchanged since are removed; nothing else in out_dir is touched.
    """
    tmp, out_dir = Path(tmp), Path(out_dir)
    names = sorted(p.name for p in tmp.iterdir()) if names is None else list(names)
    if doc_name in names:
        names = [n for n in names if n != doc_name] + [doc_name]
    with signals_deferred():
        if not out_dir.exists():
            try:
                os.rename(tmp, out_dir)
                return
            except OSError as exc:
                if exc.errno not in (errno.EXDEV, errno.EEXIST, errno.ENOTEMPTY):
                    raise
                if exc.errno == errno.EXDEV:
                    os.mkdir(out_dir, 0o777)  # the umask applies
        previous = previous_outputs(out_dir, doc_name) if doc_name else []
        for n in names:
            _move(tmp / n, out_dir / n)
        for p in stale_outputs(out_dir, previous, names):
            with contextlib.suppress(OSError):
                p.unlink()
        shutil.rmtree(tmp, ignore_errors=True)


# --- the final check and the exports -----------------------------------------------------
def final_checks(mission) -> dict:
    """goal index -> ``engine.safety.RouteCheck`` of its path as flown (the final check)."""
    return {g.index: safety.judge_route(mission.world, g.xyz) for g in mission.goals}


def infeasible_error(mission, checks) -> safety.NoFeasiblePathError | None:
    """The error for the first goal whose final check failed (None if all passed)."""
    bad = [g.index for g in mission.goals if not checks[g.index].feasible]
    if not bad:
        return None
    k = bad[0]
    w = checks[k].worst
    more = "" if len(bad) == 1 else "; " + ", ".join(f"goal {j}" for j in bad[1:]) + \
        (" is" if len(bad) == 2 else " are") + " infeasible too"
    return safety.NoFeasiblePathError(f"no feasible path to goal {k}: {w.describe()}{more}",
                                      w, goal=k)


def _check_export(world, xyz, what: str, goal: int) -> None:
    """The positions a reader of an export gets back must still pass the final check."""
    chk = safety.judge_route(world, xyz)
    if not chk.feasible:
        raise safety.UnsafeExportError(f"{what} for goal {goal}: the exported positions fail "
                                       f"the check: {chk.worst.describe()}", chk.worst)


# --- which exports --------------------------------------------------------------------------
EXPORT_FORMATS = ("moos", "ros", "kml", "gpx", "geojson", "qgc")
"""The formats --export chooses from (path.json and path.csv are always written)."""
NEEDS_LATLON = frozenset({"moos", "kml", "gpx", "geojson", "qgc"})
"""Formats that need latitude/longitude: only a georeferenced chart allows them."""
EXPORT_FILES = {
    "moos": "mission.moos + mission.bhv (mission_goalN.moos/.bhv)",
    "ros": "path_ros.yaml (path_ros_goalN.yaml)",
    "kml": "path.kml", "gpx": "path.gpx", "geojson": "path.geojson",
    "qgc": "mission.plan (mission_goalN.plan)",
}


def parse_exports(text, option: str = "--export"):
    """The --export value -> the formats asked for (a tuple in :data:`EXPORT_FORMATS`
    order), None for "all" (every format the chart allows), () for "none"."""
    if text is None:
        return None
    names = [t.strip().lower() for t in str(text).split(",") if t.strip()]
    if not names:
        raise InputError(f"{option} is empty: give a comma list of "
                         f"{', '.join(EXPORT_FORMATS)}, or all, or none")
    bad = [n for n in names if n not in (*EXPORT_FORMATS, "all", "none")]
    if bad:
        raise InputError(f"{option}: unknown format {bad[0]!r} (choose from "
                         f"{', '.join(EXPORT_FORMATS)}, all, none)")
    if "all" in names or "none" in names:
        if len(set(names)) > 1:
            raise InputError(f"{option}: {'all' if 'all' in names else 'none'} goes alone, "
                             f"got {text!r}")
        return None if "all" in names else ()
    return tuple(f for f in EXPORT_FORMATS if f in names)


def choose_exports(requested, georeferenced: bool, *, option: str = "--export",
                   chart: str = "the chart") -> tuple[tuple, dict]:
    """(formats to write, {format left out: why}). ``requested`` None: every format the
    chart allows (without a georeference: ros only, in the chart frame). A format named
    explicitly that the chart cannot take is an InputError."""
    if requested is None:
        chosen = tuple(f for f in EXPORT_FORMATS if georeferenced or f not in NEEDS_LATLON)
        skipped = {f: f"{chart} is not georeferenced" for f in EXPORT_FORMATS
                   if f not in chosen}
        return chosen, skipped
    bad = [f for f in requested if f in NEEDS_LATLON and not georeferenced]
    if bad:
        raise InputError(f"{option} {','.join(bad)}: {'these need' if len(bad) > 1 else 'it needs'} "
                         f"latitude/longitude, and {chart} is not georeferenced (no world "
                         f"file, .prj or GeoTIFF tags); ros works without (in the chart frame)")
    return tuple(requested), {f: "not asked for" for f in EXPORT_FORMATS if f not in requested}


def chart_georeferenced(scenario) -> bool | None:
    """Whether the scenario's chart has a georeference, read from its world file or
    GeoTIFF tags without decoding the image (None when that cannot be told yet: the chart
    loader then reports the problem)."""
    from engine.scenario import chart_image_size
    from maps.georef import read_chart_georeference

    if scenario.chart is None or not Path(scenario.chart.image).is_file():
        return None
    hw = chart_image_size(scenario.chart.image)
    if hw is None:
        return None
    try:
        geo = read_chart_georeference(str(scenario.chart.image), hw)
    except Exception:  # noqa: BLE001 - a bad world file: load_chart says what is wrong
        return None
    return geo is not None and geo.georef is not None


def _goal_name(stem: str, index: int, ext: str) -> str:
    return f"{stem}{ext}" if index == 1 else f"{stem}_goal{index}{ext}"


class _Figures:
    """The figures' job (``tools.figures.FigureJob``) in write_mission, timed and
    reported as the "figures" stage."""

    def __init__(self, mission, out_dir, drawn, progress):
        from engine.mission import Progress
        from tools.figures import FigureJob

        self.mission, self.progress, self.Progress = mission, progress, Progress
        if progress is not None:
            progress(Progress("figures"))
        t0 = time.perf_counter()
        self.job = FigureJob(mission, out_dir, drawn=drawn)
        self.seconds = time.perf_counter() - t0

    def finish(self) -> list[str]:
        t0 = time.perf_counter()
        names = self.job.finish()
        self.seconds += time.perf_counter() - t0
        self.mission.timings_s["figures"] = self.seconds
        if self.progress is not None:
            self.progress(self.Progress("figures", done=1, note=f"{len(names)} files",
                                        finished=True, seconds=self.seconds))
        return names


@contextlib.contextmanager
def _figures_started(mission, out_dir, figures: bool, drawn, progress):
    """The figures begun (None without them); their drawing process ended on an error."""
    if not figures:
        if drawn is not None:
            drawn.close()
        yield None
        return
    fig = _Figures(mission, out_dir, drawn, progress)
    try:
        yield fig
    except BaseException:
        fig.job.close(kill=True)
        raise


def write_mission(mission, out_dir, *, figures=True, checks=None,
                  allow_infeasible: bool = False, formats=None, departure=None,
                  progress=None, drawn=None) -> list[str]:
    """Write every output into a staging folder, then move it into out_dir.

    ``checks``: the final checks (default: :func:`final_checks`). A goal that fails its
    final check gets no vehicle-loadable file (no mission*.plan, .moos/.bhv, path_ros*,
    KML/GPX route, nor a place in path.csv or path.geojson); unless ``allow_infeasible``
    no file is written at all and ``engine.safety.NoFeasiblePathError`` is raised.
    ``formats``: the exports to write (names of :data:`EXPORT_FORMATS`; None: every one
    the chart allows); ``departure``: ISO 8601 UTC time of departure for the timed
    exports (GPX, KML, ROS stamps), or None. The path exports (CSV, GeoJSON) are re-checked
    as their readers get them back; every waypoint export (QGC, MOOS, ROS, KML, GPX) comes
    from ``engine.safety.checked_waypoints`` with that export's own round trip. Returns
    the file names written. ``drawn``: figures drawn ahead (``tools.figures.PreDrawn``).

    The figures are started first: a forked child draws about half of them while this
    process writes the other files (``timings_s["figures"]``: the seconds this process
    spent on the figures, not those of the files written meanwhile).
    """
    from tools.exports import Route
    from tools.exports.gpx import gpx_roundtrip, gpx_text
    from tools.exports.kml import kml_roundtrip, kml_text
    from tools.exports.moos import moos_files, moos_roundtrip
    from tools.exports.ros import ros_path_yaml, ros_roundtrip

    if checks is None:
        checks = final_checks(mission)
    err = infeasible_error(mission, checks)
    if err is not None and not allow_infeasible:
        raise err
    world = mission.world
    grid = world.grid
    chart = getattr(getattr(mission.scenario, "chart", None), "image", None)
    formats, skipped = choose_exports(
        None if formats is None else tuple(formats), grid.georef is not None,
        chart="the chart" if chart is None else f"the chart {Path(chart).name}")
    out_dir = Path(out_dir).resolve()
    with staged(out_dir) as tmp, _figures_started(mission, tmp, figures, drawn,
                                                  progress) as job:
        ok = [g for g in mission.goals if checks[g.index].feasible]
        files = ["path.json"]
        exports: dict = {g.index: {} for g in mission.goals}
        checked: dict = {}
        thinned: dict = {}  # goal index -> the thinning every export of it starts from
        made: dict = {}  # goal index -> its waypoints (path.csv's; path.json's too)

        def put(name: str, text: str) -> None:
            (tmp / name).write_text(text, encoding="utf-8")
            files.append(name)
            log.info("%s written", name)

        def waypoints(g, name: str, key: str, roundtrip):
            """The checked waypoints of goal g as the reader of export ``name`` gets them
            (one computation per goal and round trip), recorded in path.json."""
            if (g.index, key) not in checked:
                if g.index not in thinned:
                    thinned[g.index] = safety.douglas_peucker(g.xyz, 3.0, 60)
                try:
                    checked[(g.index, key)] = safety.checked_waypoints(
                        world, g.xyz, g.t, roundtrip=roundtrip, planned=checks[g.index],
                        thinned=thinned[g.index])
                except safety.UnsafeExportError as exc:
                    raise safety.UnsafeExportError(f"{name} for goal {g.index}: {exc}",
                                                   exc.violation) from None
            cw = checked[(g.index, key)]
            exports[g.index][name] = {**cw.summary(), "t": [round(float(v), 3) for v in cw.t],
                                      "index": [int(i) for i in cw.index]}
            log.debug("%s, goal %d: %d checked waypoints (%d rounds)", name, g.index,
                      len(cw.xyz), cw.rounds)
            return cw

        if ok:
            rows = []
            for g in ok:
                _check_export(world, outputs.metre_roundtrip(g.xyz), "path.csv", g.index)
                made[g.index] = outputs.waypoints_from_evaluation(g.evaluation)
                rows += [{"goal": g.index, **w} for w in made[g.index]]
            put("path.csv", outputs.waypoints_csv(rows))
        if ok and "geojson" in formats:
            roundtrip = outputs.latlon_roundtrip(grid)
            for g in ok:
                _check_export(world, roundtrip(g.xyz), "path.geojson", g.index)
            gj = outputs.path_geojson(
                [{"index": g.index, "xyz": g.xyz, "travel_time_s": g.travel_time_s,
                  "length_m": g.length_m} for g in ok], grid)
            put("path.geojson", json.dumps(gj))
        V = world.vehicle.speed_mps
        if "qgc" in formats:
            roundtrip = outputs.latlon_roundtrip(grid)
            for g in ok:
                name = _goal_name("mission", g.index, ".plan")
                cw = waypoints(g, name, "qgc", roundtrip)
                put(name, dumps_indent1(outputs.mission_plan(cw.xyz, grid, V)))
        if "moos" in formats:
            roundtrip = moos_roundtrip(grid)
            sd = world.vehicle.safety_distance_m
            for g in ok:
                bhv = _goal_name("mission", g.index, ".bhv")
                cw = waypoints(g, bhv, "moos", roundtrip)
                texts = moos_files(Route(cw.xyz, cw.t, f"goal {g.index}"), grid, speed_mps=V,
                                   bhv_name=bhv, capture_radius_m=min(5.0, sd),
                                   slip_radius_m=min(10.0, sd), departure=departure)
                for name in sorted(texts, key=lambda n: not n.endswith(".moos")):
                    put(name, texts[name])
        if "ros" in formats:
            roundtrip = ros_roundtrip(grid)
            for g in ok:
                name = _goal_name("path_ros", g.index, ".yaml")
                cw = waypoints(g, name, "ros", roundtrip)
                put(name, ros_path_yaml(Route(cw.xyz, cw.t, f"goal {g.index}"), grid,
                                        departure=departure))
        for fmt, name, trip, write in (("kml", "path.kml", kml_roundtrip, kml_text),
                                       ("gpx", "path.gpx", gpx_roundtrip, gpx_text)):
            if fmt in formats and ok:
                roundtrip = trip(grid)
                routes = [Route(cw.xyz, cw.t, f"goal {g.index}") for g in ok
                          for cw in [waypoints(g, name, "latlon9", roundtrip)]]
                put(name, write(routes, grid, departure=departure))
        # path.json's goals (~70 % of its text) made, and with the figures encoded while
        # they are drawn; the rest once they are done
        goals = _goals_json(mission, checks, exports, made, encode=job is not None)
        if job is not None:
            files += job.finish()
        man = manifest(tmp, files, "path.json")
        doc = mission.document(files, checks=checks, exports=exports, manifest=man,
                               goals=goals[0])
        doc["export_formats"] = {"written": list(formats), "left_out": skipped}
        (tmp / "path.json").write_text(_document_json(doc, goals))
        publish(tmp, out_dir, files, "path.json")
    return files


_GOALS_HERE = "\x00goals\x00"


# --- json.dumps(obj, indent=1), the same text, at the C encoder's speed -------------------
_CONTAINERS = (list, tuple, dict)


class _NotPlain(Exception):
    """A value the fast encoder leaves to json.dumps (a non-str key below the leaves)."""


def _leaf_encoder(level: int, cache={}):  # noqa: B006 - one C encoder per nesting level
    """``f(obj) -> str``: json's C encoder (as ``json.JSONEncoder`` without indent uses it)
    whose item separator is the one ``indent=1`` writes between the items of a container
    at nesting ``level``; made once per level (``JSONEncoder.encode`` makes one a call)."""
    enc = cache.get(level)
    if enc is None:
        sep = ",\n" + " " * (level + 1)
        make = json.encoder.c_make_encoder
        if make is None:  # pragma: no cover - a Python without _json
            enc = json.JSONEncoder(separators=(sep, ": ")).encode
        else:
            # no circular-reference markers: a leaf holds no container to come back to
            c = make(None, json.JSONEncoder().default, json.encoder.encode_basestring_ascii,
                     None, ": ", sep, False, False, True)
            enc = lambda obj: "".join(c(obj, 0))  # noqa: E731
        cache[level] = enc
    return enc


def dumps_indent1(obj) -> str:
    """``json.dumps(obj, indent=1)``, the same text (tested), about 4x quicker.

    ``indent`` makes the standard library take its pure-Python encoder (~1 MB/s: 0.3 s
    for a 25 km mission's path.json). Here every container that holds no container (a
    waypoint's dict, a list of numbers) is written by the C encoder with ``indent=1``'s
    separators for its depth; only the nesting above those is walked in Python. Anything
    the fast walk does not handle exactly as json does (a non-str key above the leaves)
    goes to json.dumps itself."""
    out: list[str] = []
    try:
        _emit(obj, 0, out)
    except _NotPlain:
        return json.dumps(obj, indent=1)
    return "".join(out)


def _emit(o, level: int, out: list) -> None:
    if isinstance(o, dict):
        items = o.items()
        if not o or not any(isinstance(v, _CONTAINERS) for v in o.values()):
            _emit_leaf(o, level, out, "{", "}")
            return
        pad = "\n" + " " * (level + 1)
        out.append("{")
        first = True
        for k, v in items:
            if not isinstance(k, str):
                raise _NotPlain
            out.append(pad if first else "," + pad)
            first = False
            out.append(json.encoder.encode_basestring_ascii(k))
            out.append(": ")
            _emit(v, level + 1, out)
        out.append("\n" + " " * level + "}")
    elif isinstance(o, (list, tuple)):
        if not o or not any(isinstance(v, _CONTAINERS) for v in o):
            _emit_leaf(o, level, out, "[", "]")
            return
        pad = "\n" + " " * (level + 1)
        out.append("[")
        first = True
        for v in o:
            out.append(pad if first else "," + pad)
            first = False
            _emit(v, level + 1, out)
        out.append("\n" + " " * level + "]")
    else:
        out.append(_leaf_encoder(level)(o))


def _emit_leaf(o, level: int, out: list, opening: str, closing: str) -> None:
    """A container of scalars: the C encoder's text, its brackets on lines of their own."""
    if not o:
        out.append(opening + closing)
        return
    text = _leaf_encoder(level)(o)
    out.append(opening + "\n" + " " * (level + 1) + text[1:-1] + "\n" + " " * level
               + closing)


def _goals_json(mission, checks, exports, waypoints=None, *, encode: bool = True):
    """path.json's "goals" ahead (``engine.documents.goals_document``; ``waypoints``: its
    {goal index: waypoints} already made): (the value, its ``json.dumps(indent=1)`` text,
    or None without ``encode``)."""
    from engine.documents import goals_document

    goals = goals_document(mission, checks, exports, waypoints)
    return goals, dumps_indent1(goals) if encode else None


def _document_json(doc: dict, goals=None) -> str:
    """``json.dumps(doc, indent=1)``, the same text; ``goals``: :func:`_goals_json`'s, put
    in (re-indented one level) where they equal the document's."""
    if goals is None or goals[1] is None or doc.get("goals") is not goals[0]:
        return dumps_indent1(doc)
    text = dumps_indent1({**doc, "goals": _GOALS_HERE})
    parts = text.split(json.dumps(_GOALS_HERE))
    if len(parts) != 2:
        return dumps_indent1(doc)
    return parts[0] + goals[1].replace("\n", "\n ") + parts[1]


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
