"""Scenario files: one planning problem in JSON (or TOML), validated at the boundary.

The format, with every key and default, is documented in docs/scenario.md. Parsing
(:func:`load_scenario`, :func:`parse_scenario`) checks structure, types and ranges;
:func:`build_world` loads the chart, checks the start and goals against it, generates
random vortices and obstacles from their own seeds and builds the
:class:`engine.world.World`. Every error is a :class:`ScenarioError` (an ``InputError``)
whose message names the file, the field and the value, e.g.
``scenario.json: vehicle.speed must be a positive number, got -3``.

Random content is reproducible: :func:`resolve_scenario` returns the vortices and
obstacles actually used, and :meth:`Scenario.resolved` the whole scenario with those
lists written out (for the output file), so a run can be repeated without the generator.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from engine.current import CurrentField, LambVortex
from engine.obstacles import (DEFAULT_DT_S, DEFAULT_GROWTH_PER_CURRENT, DEFAULT_K_SIGMA,
                              MovingObstacle, StaticObstacle, build_tracks)
from engine.safety import check_endpoints
from engine.world import PenaltyWeights, PlannerSettings, Vehicle, World
from maps.errors import InputError


class ScenarioError(InputError):
    """A scenario file or dict that cannot be used; the message names the field."""


# --- defaults -------------------------------------------------------------------------
DEFAULT_METERS_PER_PIXEL = 10.0
RANDOM_CURRENT_DEFAULTS = {"count": 4, "seed": 0, "max_speed": 1.0,
                           "radius_fraction": [0.05, 0.2]}
RANDOM_OBSTACLE_DEFAULTS = {"count": [3, 8], "seed": 0, "moving_fraction": 0.5,
                            "radius": [20.0, 60.0], "sigma": 10.0, "speed": [0.0, 0.5],
                            "growth": None, "drifts_with_current": True,
                            "spread_fraction": 0.15}
VEHICLE_KEYS = {
    # scenario key -> (Vehicle field, factor to library units)
    "speed": ("speed_mps", 1.0),
    "surge_min": ("surge_min_mps", 1.0),
    "surge_max": ("surge_max_mps", 1.0),
    "sway_max": ("sway_max_mps", 1.0),
    "pitch_max_deg": ("pitch_max_rad", math.pi / 180.0),
    "yaw_rate_max_deg_s": ("yaw_rate_max_rad_s", math.pi / 180.0),
    "depth_min": ("depth_min_m", 1.0),
    "depth_max": ("depth_max_m", 1.0),
    "safety_distance": ("safety_distance_m", 1.0),
}
TOP_KEYS = ("chart", "start", "goal", "goals", "vehicle", "current", "obstacles", "planner",
            "weights", "name", "description")

# --- the resource budget and physical bounds (docs/scenario.md, "Limits") -----------------
LIMITS = {
    "chart_cells": 25_000_000,  # pixels of a chart (5000 x 5000)
    "chart_side_m": 500_000.0,  # a chart's side on the ground (m)
    "meters_per_pixel": (0.01, 10_000.0),
    "goals": 100,
    "speed_mps": 50.0,  # vehicle speed and velocity limits, currents, obstacle velocities
    "depth_m": 11_000.0,
    "safety_distance_m": (1.0, 10_000.0),
    "pitch_max_deg": 90.0,
    "yaw_rate_max_deg_s": 360.0,
    "vortices": 1_000,
    "vortex_cells": 2_000_000_000,  # vortices x chart cells (each vortex is summed at every cell)
    "vortex_radius_m": (0.1, 1.0e7),
    "vortex_strength_m2_s": 1.0e9,
    "obstacles": 1_000,
    "obstacle_radius_m": 1.0e6,
    "obstacle_dt_s": (0.01, 3600.0),
    "horizon_s": 1.0e7,
    "obstacle_steps": 500_000,  # rows of the obstacle table (horizon / dt_s)
    "obstacle_entries": 20_000_000,  # obstacles x rows (24 bytes each)
    "k_sigma": 10.0,
    "growth_per_current": 10.0,
    "population": 10_000,
    "iterations": 100_000,
    "control_points": 64,  # the kernel unrolls them: 100 took 505 s to compile, 60 took 53 s
    "search_work": 5.0e9,  # population x (iterations + 1) x samples per path
    "weight": 1.0e6,
    "seed": 2**63 - 1,
}
"""Every size and number a scenario may ask for. Beyond them the run would hang, exhaust
memory or crash a kernel; a value outside is a one-line error naming the limit."""

MAX_SCENARIO_BYTES = 50_000_000
"""A scenario file larger than this is refused before it is read."""


# --- the parsed scenario --------------------------------------------------------------
@dataclass(frozen=True)
class ChartSpec:
    """The scenario's "chart" section (arguments of ``maps.chart.load_grid``)."""

    image: Path
    meters_per_pixel: float | None = None  # None: the georeference's scale, else 10
    n_clusters: int | None = None
    water_color: tuple | None = None
    water_pixel: tuple | None = None
    seed: int = 0


@dataclass(frozen=True, eq=False)
class Scenario:
    """One planning problem, validated (see docs/scenario.md).

    Attributes:
        source: the file name used in error messages ("<dict>" for a parsed dict).
        chart: the chart section, or None (then :func:`build_world` needs a grid).
        start: (x, y, z) NED metres.
        goals: one or more (x, y, z) destinations.
        vehicle, weights, planner: library objects (radians, m/s).
        vortices: explicit Lamb vortices (may be empty).
        current_uniform: (u_north, v_east) m/s of a uniform current, or None.
        current_random: settings of random vortices, or None.
        static, moving: explicit obstacles.
        obstacles_random: settings of random obstacles, or None.
        k_sigma, obstacle_dt_s, horizon_s, growth_per_current: obstacle-table settings
            (horizon_s None: 4 (x_max + y_max) / V).
        name: free text.
        cli: field -> command-line option for the fields the command line set (e.g.
            {"start": "--start"}): error messages name the option, not the file.
    """

    source: str
    chart: ChartSpec | None
    start: tuple
    goals: tuple
    vehicle: Vehicle = field(default_factory=Vehicle)
    weights: PenaltyWeights = field(default_factory=PenaltyWeights)
    planner: PlannerSettings = field(default_factory=PlannerSettings)
    vortices: tuple = ()
    current_uniform: tuple | None = None
    current_random: dict | None = None
    static: tuple = ()
    moving: tuple = ()
    obstacles_random: dict | None = None
    k_sigma: float = DEFAULT_K_SIGMA
    obstacle_dt_s: float = DEFAULT_DT_S
    horizon_s: float | None = None
    growth_per_current: float = DEFAULT_GROWTH_PER_CURRENT
    name: str = ""
    cli: dict = field(default_factory=dict)

    def where(self, name: str) -> str:
        """How messages name a field: its command-line option if the command line set it,
        else "<file>: <field>"."""
        return self.cli.get(name) or f"{self.source}: {name}"

    @property
    def goal(self) -> tuple:
        """The first goal."""
        return self.goals[0]

    def resolved(self, grid) -> dict:
        """The scenario as a dict with every default filled in and random vortices and
        obstacles replaced by the lists actually used (their generator settings kept
        under "generated_from"); parsing it again gives the same world."""
        return resolve_scenario(self, grid).to_dict()


@dataclass(frozen=True, eq=False)
class ResolvedScenario:
    """A scenario with its random content drawn: what the world is built from."""

    scenario: Scenario
    vortices: tuple
    static: tuple
    moving: tuple

    def to_dict(self) -> dict:
        sc = self.scenario
        veh = {key: getattr(sc.vehicle, attr) / factor
               for key, (attr, factor) in VEHICLE_KEYS.items()}
        out: dict = {"name": sc.name} if sc.name else {}
        if sc.chart is not None:
            ch = sc.chart
            out["chart"] = {"image": str(ch.image.resolve()),
                            "meters_per_pixel": ch.meters_per_pixel,
                            "n_clusters": ch.n_clusters, "seed": ch.seed}
            if ch.water_color is not None:
                out["chart"]["water_color"] = list(ch.water_color)
            if ch.water_pixel is not None:
                out["chart"]["water_pixel"] = list(ch.water_pixel)
        out["start"] = list(sc.start)
        out["goals"] = [list(g) for g in sc.goals]
        out["vehicle"] = veh
        if sc.current_uniform is not None:
            out["current"] = {"uniform": list(sc.current_uniform)}
        else:
            out["current"] = {"vortices": [v.to_dict() for v in self.vortices]}
            if sc.current_random is not None:
                out["current"]["generated_from"] = {"random": dict(sc.current_random)}
        obs = {"items": [o.to_dict() for o in (*self.static, *self.moving)],
               "k_sigma": sc.k_sigma, "dt_s": sc.obstacle_dt_s, "horizon_s": sc.horizon_s,
               "growth_per_current": sc.growth_per_current}
        if sc.obstacles_random is not None:
            obs["generated_from"] = {"random": dict(sc.obstacles_random)}
        out["obstacles"] = obs
        pl = {f.name: getattr(sc.planner, f.name) for f in fields(sc.planner)}
        pl["F"] = list(pl["F"])
        out["planner"] = pl
        out["weights"] = {f.name: getattr(sc.weights, f.name) for f in fields(sc.weights)}
        return out


# --- validation helpers ---------------------------------------------------------------
class _Checker:
    """Type/range checks whose errors name the file and the field path (or, for a field the
    command line set, its option: ``labels`` maps field -> option)."""

    def __init__(self, source: str, labels: dict | None = None):
        self.source = source
        self.labels = dict(labels or {})

    def fail(self, msg: str):
        head = msg.split(" ", 1)[0]
        key = re.sub(r"\[\d+\]", "", head)
        if key in self.labels:
            raise ScenarioError(f"{self.labels[key]}{msg[len(head):]}")
        raise ScenarioError(f"{self.source}: {msg}")

    @staticmethod
    def _show(value) -> str:
        return json.dumps(value) if isinstance(value, (str, list, dict, bool)) or value is None \
            else repr(value)

    def number(self, value, name, *, positive=False, nonneg=False, lo=None, hi=None,
               unit: str = "") -> float:
        """A finite number; ``lo``/``hi`` bound it (both: "must be in [lo, hi]")."""
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            self.fail(f"{name} must be a number, got {self._show(value)}")
        value = float(value)
        if positive and not value > 0:
            self.fail(f"{name} must be a positive number, got {value:g}")
        if nonneg and value < 0:
            self.fail(f"{name} must be a non-negative number, got {value:g}")
        if lo is not None and hi is not None and not positive and not nonneg:
            if not lo <= value <= hi:
                self.fail(f"{name} must be in [{lo:g}, {hi:g}]{unit and ' ' + unit}, "
                          f"got {value:g}")
        else:
            if lo is not None and value < lo:
                self.fail(f"{name} must be at least {lo:g}{unit and ' ' + unit}, got {value:g}")
            if hi is not None and value > hi:
                self.fail(f"{name} must be at most {hi:g}{unit and ' ' + unit} (limit), "
                          f"got {value:g}")
        return value

    def integer(self, value, name, *, lo=None, hi=None) -> int:
        if isinstance(value, bool) or not (isinstance(value, int) or (
                isinstance(value, float) and math.isfinite(value) and value.is_integer())):
            self.fail(f"{name} must be an integer, got {self._show(value)}")
        shown = self._show(value)
        value = int(value)
        if lo is not None and value < lo:
            self.fail(f"{name} must be an integer >= {lo}, got {shown}")
        if hi is not None and value > hi:
            self.fail(f"{name} must be an integer <= {hi} (limit), got {shown}")
        return value

    def boolean(self, value, name) -> bool:
        if not isinstance(value, bool):
            self.fail(f"{name} must be true or false, got {self._show(value)}")
        return value

    def table(self, value, name, known) -> dict:
        if not isinstance(value, dict):
            self.fail(f"{name} must be an object {{...}}, got {self._show(value)}")
        unknown = [k for k in value if k not in known]
        if unknown:
            self.fail(f"{name}.{unknown[0]} is not a known key (known: {', '.join(known)})")
        return value

    def vector(self, value, name, n, *, bound: float | None = None) -> tuple:
        """n finite numbers; ``bound``: each at most that in size."""
        if not isinstance(value, (list, tuple)) or len(value) != n:
            self.fail(f"{name} must be a list of {n} numbers, got {self._show(value)}")
        lo = None if bound is None else -bound
        return tuple(self.number(v, f"{name}[{i}]", lo=lo, hi=bound)
                     for i, v in enumerate(value))

    def speed(self, value, name) -> tuple:
        """A velocity [north, east] (m/s) no faster than the speed limit."""
        vel = self.vector(value, name, 2)
        lim = LIMITS["speed_mps"]
        # not math.hypot: it returns nan for 1e308 once Taichi has set the FPU modes
        if max(abs(vel[0]), abs(vel[1])) > lim or vel[0] ** 2 + vel[1] ** 2 > lim ** 2:
            self.fail(f"{name} {list(vel)} is faster than {LIMITS['speed_mps']:g} m/s "
                      f"(limit)")
        return vel

    def range_pair(self, value, name, *, nonneg=True, integer=False, hi=None) -> tuple:
        """A number (fixed) or [lo, hi] with lo <= hi; ``hi``: an upper bound on both."""
        conv = (lambda v, n: self.integer(v, n, lo=0, hi=hi)) if integer else (
            lambda v, n: self.number(v, n, nonneg=nonneg, hi=hi))
        if isinstance(value, (list, tuple)):
            if len(value) != 2:
                self.fail(f"{name} must be a number or [min, max], got {self._show(value)}")
            lo, hi_ = conv(value[0], f"{name}[0]"), conv(value[1], f"{name}[1]")
            if lo > hi_:
                self.fail(f"{name} must have min <= max, got {self._show(list(value))}")
            return (lo, hi_)
        v = conv(value, name)
        return (v, v)


# --- parsing --------------------------------------------------------------------------
def _toml_loads(text: str) -> dict:
    try:
        import tomllib  # Python >= 3.11
    except ModuleNotFoundError:  # pragma: no cover - Python 3.9/3.10
        import tomli as tomllib
    return tomllib.loads(text)


def read_scenario_file(path) -> tuple[dict, Path]:
    """A scenario file's content (.json, or .toml) and the folder its relative paths are
    taken from, unvalidated (callers may override fields before :func:`parse_scenario`).

    Raises:
        ScenarioError: the file is missing, unreadable, or not valid JSON/TOML.
    """
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"{path}: scenario file not found")
    kind = "TOML" if path.suffix.lower() == ".toml" else "JSON"
    size = path.stat().st_size
    if size > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"{path.name}: {size:,} bytes, more than the "
                            f"{MAX_SCENARIO_BYTES:,}-byte limit for a scenario file")
    try:
        text = path.read_text(encoding="utf-8")
        data = _toml_loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read scenario file: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{path.name}: not valid JSON: {exc.msg} (line {exc.lineno}, "
                            f"column {exc.colno})") from None
    except RecursionError:
        raise ScenarioError(f"{path.name}: not valid {kind}: nested too deeply") from None
    except Exception as exc:  # tomllib.TOMLDecodeError; int() of a 4300+ digit number
        raise ScenarioError(f"{path.name}: not valid {kind}: "
                            f"{' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{path.name}: a scenario must be an object at the top level, "
                            f"got {type(data).__name__}")
    return data, path.resolve().parent


def load_scenario(path) -> Scenario:
    """Read and validate a scenario file (.json, or .toml).

    Raises:
        ScenarioError: the file is missing, unreadable, or not a valid scenario.
    """
    data, base_dir = read_scenario_file(path)
    return parse_scenario(data, base_dir, source=Path(path).name)


def parse_scenario(data: dict, base_dir=".", *, source: str = "<dict>",
                   cli: dict | None = None) -> Scenario:
    """Validate a scenario dict; relative paths are taken from ``base_dir``.

    ``cli``: field -> command-line option for the fields the command line set
    ("chart.image", "chart.meters_per_pixel", "start", "goals", "planner.seed"); their
    errors then name the option instead of the file.
    """
    cli = dict(cli or {})
    ck = _Checker(source, cli)
    ck.table(data, "scenario", TOP_KEYS)
    base_dir = Path(base_dir)

    chart = None
    if "chart" in data:
        ch = ck.table(data["chart"], "chart", ("image", "meters_per_pixel", "n_clusters",
                                               "water_color", "water_pixel", "seed"))
        if "image" not in ch:
            ck.fail("chart.image is missing (path of the chart image, relative to the "
                    "scenario file)")
        if not isinstance(ch["image"], str) or not ch["image"]:
            ck.fail(f"chart.image must be a file path, got {ck._show(ch['image'])}")
        image = Path(ch["image"])
        if not image.is_absolute():
            image = base_dir / image
        lo, hi = LIMITS["meters_per_pixel"]
        water_pixel = None
        if ch.get("water_pixel") is not None:
            wp = ch["water_pixel"]
            if not isinstance(wp, (list, tuple)) or len(wp) != 2:
                ck.fail(f"chart.water_pixel must be [row, col], got {ck._show(wp)}")
            water_pixel = tuple(ck.integer(v, f"chart.water_pixel[{i}]", lo=0)
                                for i, v in enumerate(wp))
        water_color = None
        if ch.get("water_color") is not None:
            wc = ch["water_color"]
            if not isinstance(wc, (list, tuple)) or len(wc) != 3:
                ck.fail(f"chart.water_color must be [r, g, b] (0-255), got {ck._show(wc)}")
            water_color = tuple(ck.number(v, f"chart.water_color[{i}]", lo=0.0, hi=255.0)
                                for i, v in enumerate(wc))
        chart = ChartSpec(
            image=image,
            meters_per_pixel=(None if ch.get("meters_per_pixel") is None else ck.number(
                ch["meters_per_pixel"], "chart.meters_per_pixel", positive=True, lo=lo, hi=hi,
                unit="m")),
            n_clusters=(None if ch.get("n_clusters") is None
                        else ck.integer(ch["n_clusters"], "chart.n_clusters", lo=2, hi=32)),
            water_color=water_color, water_pixel=water_pixel,
            seed=ck.integer(ch.get("seed", 0), "chart.seed", lo=0, hi=LIMITS["seed"]))

    if "start" not in data:
        ck.fail("start is missing (a list [x, y, z] in NED metres)")
    start = ck.vector(data["start"], "start", 3)
    if "goal" in data and "goals" in data:
        ck.fail("give either goal or goals, not both")
    if "goal" in data:
        goals = (ck.vector(data["goal"], "goal", 3),)
    elif "goals" in data:
        gl = data["goals"]
        if not isinstance(gl, list) or not gl:
            ck.fail(f"goals must be a non-empty list of [x, y, z], got {ck._show(gl)}")
        if len(gl) > LIMITS["goals"]:
            ck.fail(f"goals: {len(gl)} goals, at most {LIMITS['goals']} (limit)")
        goals = tuple(ck.vector(g, f"goals[{i}]", 3) for i, g in enumerate(gl))
    else:
        ck.fail("goal is missing (a list [x, y, z] in NED metres, or goals: a list of them)")

    vehicle = _parse_vehicle(ck, data.get("vehicle", {}))
    weights = _parse_weights(ck, data.get("weights", {}))
    planner = _parse_planner(ck, data.get("planner", {}))
    vortices, uniform, rand_cur = _parse_current(ck, data.get("current", {}))
    obs = _parse_obstacles(ck, data.get("obstacles", []))
    name = data.get("name", "")
    if not isinstance(name, str):
        ck.fail(f"name must be a string, got {ck._show(name)}")
    _check_search_work(ck, planner, vehicle, start, goals)
    return Scenario(source=source, chart=chart, start=start, goals=goals, vehicle=vehicle,
                    weights=weights, planner=planner, vortices=vortices,
                    current_uniform=uniform, current_random=rand_cur, name=name, cli=cli,
                    **obs)


# vehicle key -> (lo, hi) in the scenario's units; None: no bound that side
_VEHICLE_BOUNDS = {
    "speed": (None, LIMITS["speed_mps"]),
    "surge_min": (-LIMITS["speed_mps"], LIMITS["speed_mps"]),
    "surge_max": (0.0, LIMITS["speed_mps"]),
    "sway_max": (0.0, LIMITS["speed_mps"]),
    "pitch_max_deg": (0.0, LIMITS["pitch_max_deg"]),
    "yaw_rate_max_deg_s": (None, LIMITS["yaw_rate_max_deg_s"]),
    "depth_min": (0.0, LIMITS["depth_m"]),
    "depth_max": (0.0, LIMITS["depth_m"]),
    "safety_distance": LIMITS["safety_distance_m"],
}
_VEHICLE_UNITS = {"speed": "m/s", "surge_min": "m/s", "surge_max": "m/s", "sway_max": "m/s",
                  "pitch_max_deg": "deg", "yaw_rate_max_deg_s": "deg/s", "depth_min": "m",
                  "depth_max": "m", "safety_distance": "m"}


def _parse_vehicle(ck: _Checker, v) -> Vehicle:
    ck.table(v, "vehicle", tuple(VEHICLE_KEYS))
    kw = {}
    for key, (attr, factor) in VEHICLE_KEYS.items():
        if key in v:
            lo, hi = _VEHICLE_BOUNDS[key]
            positive = key in ("speed", "yaw_rate_max_deg_s")
            val = ck.number(v[key], f"vehicle.{key}", positive=positive, lo=lo, hi=hi,
                            unit=_VEHICLE_UNITS[key])
            kw[attr] = val * factor
    if "surge_max" not in v and "speed" in v:
        kw["surge_max_mps"] = kw["speed_mps"]  # the default limit follows the speed
    veh = Vehicle(**kw)
    if veh.surge_min_mps > veh.surge_max_mps:
        ck.fail(f"vehicle.surge_min ({veh.surge_min_mps:g}) must be <= vehicle.surge_max "
                f"({veh.surge_max_mps:g})")
    if veh.depth_min_m > veh.depth_max_m:
        ck.fail(f"vehicle.depth_min ({veh.depth_min_m:g}) must be <= vehicle.depth_max "
                f"({veh.depth_max_m:g})")
    return veh


def _parse_weights(ck: _Checker, w) -> PenaltyWeights:
    names = tuple(f.name for f in fields(PenaltyWeights))
    ck.table(w, "weights", names)
    return PenaltyWeights(**{k: ck.number(val, f"weights.{k}", nonneg=True,
                                          hi=LIMITS["weight"])
                             for k, val in w.items()})


def _parse_planner(ck: _Checker, p) -> PlannerSettings:
    names = tuple(f.name for f in fields(PlannerSettings))
    ck.table(p, "planner", names)
    kw = {}
    for key, val in p.items():
        name = f"planner.{key}"
        if key == "population":
            kw[key] = ck.integer(val, name, lo=4, hi=LIMITS["population"])
        elif key == "iterations":
            kw[key] = ck.integer(val, name, lo=1, hi=LIMITS["iterations"])
        elif key == "control_points":
            kw[key] = ck.integer(val, name, lo=1, hi=LIMITS["control_points"])
        elif key == "time_stride":
            kw[key] = ck.integer(val, name, lo=1, hi=64)
        elif key == "spline_order":
            kw[key] = ck.integer(val, name, lo=2, hi=6)
        elif key == "seed":
            kw[key] = ck.integer(val, name, lo=0, hi=LIMITS["seed"])
        elif key == "CR":
            kw[key] = ck.number(val, name, lo=0.0, hi=1.0)
        elif key == "F":
            if isinstance(val, (int, float)) and not isinstance(val, bool):
                val = [val, val]
            lo, hi = ck.range_pair(val, name)
            if hi > 2.0:
                ck.fail(f"{name} must lie in [0, 2], got {ck._show(list(val))}")
            kw[key] = (lo, hi)
        elif key == "static_radius_mode":
            if val not in ("fixed", "redraw"):
                ck.fail(f"{name} must be \"fixed\" or \"redraw\", got {ck._show(val)}")
            kw[key] = val
        elif isinstance(getattr(PlannerSettings(), key), bool):
            kw[key] = ck.boolean(val, name)
        else:  # a setting added to PlannerSettings later: keep its type
            default = getattr(PlannerSettings(), key)
            if isinstance(default, (int, float)):
                kw[key] = type(default)(ck.number(val, name))
            else:
                kw[key] = val
    return PlannerSettings(**kw)


def search_samples_bound(planner, vehicle, start, goal) -> int:
    """An upper bound on the samples per path the search will use for one goal (the
    planner's rule: the safety distance apart along 1.5x the straight distance, at most
    2048, aligned to the time stride)."""
    from engine.bspline import n_samples_for

    n = n_samples_for(start, goal, vehicle.safety_distance_m, detour=1.5)
    m = max(int(planner.time_stride), 1)
    return 1 + m * -(-(max(n, 2) - 1) // m)


def _check_search_work(ck: _Checker, planner, vehicle, start, goals) -> None:
    """population x (iterations + 1) x samples per path within LIMITS["search_work"]."""
    S = max(search_samples_bound(planner, vehicle, start, g) for g in goals)
    work = planner.population * (planner.iterations + 1) * S
    if work > LIMITS["search_work"]:
        ck.fail(f"planner: population {planner.population} x (iterations "
                f"{planner.iterations} + 1) x {S} samples per path = {work:.3g} path "
                f"samples to judge, more than the {LIMITS['search_work']:.3g} limit "
                f"(lower planner.population or planner.iterations)")


def _parse_current(ck: _Checker, c):
    ck.table(c, "current", ("vortices", "random", "uniform", "generated_from"))
    given = [k for k in ("vortices", "random", "uniform") if k in c]
    if len(given) > 1:
        ck.fail(f"current: give one of vortices, random or uniform, not {' and '.join(given)}")
    vortices, uniform, rand = (), None, None
    r_lo, r_hi = LIMITS["vortex_radius_m"]
    g_max = LIMITS["vortex_strength_m2_s"]
    if "vortices" in c:
        vl = c["vortices"]
        if not isinstance(vl, list):
            ck.fail(f"current.vortices must be a list of {{x, y, strength, radius}}, "
                    f"got {ck._show(vl)}")
        if len(vl) > LIMITS["vortices"]:
            ck.fail(f"current.vortices: {len(vl)} vortices, at most {LIMITS['vortices']} "
                    f"(limit)")
        out = []
        for i, v in enumerate(vl):
            nm = f"current.vortices[{i}]"
            ck.table(v, nm, ("x", "y", "strength", "radius"))
            for key in ("x", "y", "strength", "radius"):
                if key not in v:
                    ck.fail(f"{nm}.{key} is missing")
            out.append(LambVortex(ck.number(v["x"], f"{nm}.x"), ck.number(v["y"], f"{nm}.y"),
                                  ck.number(v["strength"], f"{nm}.strength", lo=-g_max,
                                            hi=g_max, unit="m^2/s"),
                                  ck.number(v["radius"], f"{nm}.radius", positive=True,
                                            lo=r_lo, hi=r_hi, unit="m")))
        vortices = tuple(out)
    elif "uniform" in c:
        uniform = ck.speed(c["uniform"], "current.uniform")
    elif "random" in c:
        r = ck.table(c["random"], "current.random", tuple(RANDOM_CURRENT_DEFAULTS))
        rand = dict(RANDOM_CURRENT_DEFAULTS)
        rand.update(r)
        rand["count"] = ck.integer(rand["count"], "current.random.count", lo=0,
                                   hi=LIMITS["vortices"])
        rand["seed"] = ck.integer(rand["seed"], "current.random.seed", lo=0,
                                  hi=LIMITS["seed"])
        rand["max_speed"] = ck.number(rand["max_speed"], "current.random.max_speed",
                                      nonneg=True, hi=LIMITS["speed_mps"], unit="m/s")
        lo, hi = ck.range_pair(rand["radius_fraction"], "current.random.radius_fraction",
                               hi=10.0)
        if lo <= 0:
            ck.fail(f"current.random.radius_fraction must be > 0, got {lo:g}")
        rand["radius_fraction"] = [lo, hi]
    return vortices, uniform, rand


def _parse_obstacles(ck: _Checker, o) -> dict:
    settings = {}
    items = []
    rand = None
    if isinstance(o, dict):
        ck.table(o, "obstacles", ("items", "random", "k_sigma", "dt_s", "horizon_s",
                                  "growth_per_current", "generated_from"))
        items = o.get("items", [])
        if "k_sigma" in o:
            settings["k_sigma"] = ck.number(o["k_sigma"], "obstacles.k_sigma", nonneg=True,
                                            hi=LIMITS["k_sigma"])
        if "dt_s" in o:
            lo, hi = LIMITS["obstacle_dt_s"]
            settings["obstacle_dt_s"] = ck.number(o["dt_s"], "obstacles.dt_s", positive=True,
                                                  lo=lo, hi=hi, unit="s")
        if o.get("horizon_s") is not None:
            settings["horizon_s"] = ck.number(o["horizon_s"], "obstacles.horizon_s",
                                              positive=True, hi=LIMITS["horizon_s"], unit="s")
        if "growth_per_current" in o:
            settings["growth_per_current"] = ck.number(
                o["growth_per_current"], "obstacles.growth_per_current", nonneg=True,
                hi=LIMITS["growth_per_current"])
        if "random" in o:
            rand = _parse_random_obstacles(ck, o["random"])
        prefix = "obstacles.items"
    elif isinstance(o, list):
        items = o
        prefix = "obstacles"
    else:
        ck.fail(f"obstacles must be a list of obstacles or an object "
                f"{{items, random, k_sigma, ...}}, got {ck._show(o)}")
    if not isinstance(items, list):
        ck.fail(f"obstacles.items must be a list, got {ck._show(items)}")
    if len(items) > LIMITS["obstacles"]:
        ck.fail(f"{prefix}: {len(items)} obstacles, at most {LIMITS['obstacles']} (limit)")
    r_max = LIMITS["obstacle_radius_m"]
    v_max = LIMITS["speed_mps"]
    static, moving = [], []
    for i, ob in enumerate(items):
        nm = f"{prefix}[{i}]"
        if not isinstance(ob, dict):
            ck.fail(f"{nm} must be an object {{type, x, y, radius, ...}}, got {ck._show(ob)}")
        kind = ob.get("type", "static")
        if kind == "static":
            ck.table(ob, nm, ("type", "x", "y", "radius", "sigma"))
        elif kind == "moving":
            ck.table(ob, nm, ("type", "x", "y", "radius", "velocity", "growth",
                              "drifts_with_current"))
        else:
            ck.fail(f"{nm}.type must be \"static\" or \"moving\", got {ck._show(kind)}")
        for key in ("x", "y", "radius"):
            if key not in ob:
                ck.fail(f"{nm}.{key} is missing")
        x = ck.number(ob["x"], f"{nm}.x")
        y = ck.number(ob["y"], f"{nm}.y")
        radius = ck.number(ob["radius"], f"{nm}.radius", nonneg=True, hi=r_max, unit="m")
        if kind == "static":
            static.append(StaticObstacle(x, y, radius, ck.number(
                ob.get("sigma", 0.0), f"{nm}.sigma", nonneg=True, hi=r_max, unit="m")))
        else:
            growth = ob.get("growth")
            moving.append(MovingObstacle(
                x, y, radius, ck.speed(ob.get("velocity", [0.0, 0.0]), f"{nm}.velocity"),
                None if growth is None else ck.number(growth, f"{nm}.growth", nonneg=True,
                                                      hi=v_max, unit="m/s"),
                ck.boolean(ob.get("drifts_with_current", True),
                           f"{nm}.drifts_with_current")))
    n_random = 0 if rand is None else rand["count"][1]
    if len(items) + n_random > LIMITS["obstacles"]:
        ck.fail(f"obstacles: {len(items)} items + up to {n_random} random, more than "
                f"{LIMITS['obstacles']} obstacles (limit)")
    return {"static": tuple(static), "moving": tuple(moving), "obstacles_random": rand,
            **settings}


def _parse_random_obstacles(ck: _Checker, r) -> dict:
    nm = "obstacles.random"
    ck.table(r, nm, tuple(RANDOM_OBSTACLE_DEFAULTS))
    out = dict(RANDOM_OBSTACLE_DEFAULTS)
    out.update(r)
    r_max = LIMITS["obstacle_radius_m"]
    v_max = LIMITS["speed_mps"]
    out["count"] = list(ck.range_pair(out["count"], f"{nm}.count", integer=True,
                                      hi=LIMITS["obstacles"]))
    out["seed"] = ck.integer(out["seed"], f"{nm}.seed", lo=0, hi=LIMITS["seed"])
    out["moving_fraction"] = ck.number(out["moving_fraction"], f"{nm}.moving_fraction",
                                       lo=0.0, hi=1.0)
    out["radius"] = list(ck.range_pair(out["radius"], f"{nm}.radius", hi=r_max))
    out["sigma"] = ck.number(out["sigma"], f"{nm}.sigma", nonneg=True, hi=r_max, unit="m")
    out["speed"] = list(ck.range_pair(out["speed"], f"{nm}.speed", hi=v_max))
    if out["growth"] is not None:
        out["growth"] = ck.number(out["growth"], f"{nm}.growth", nonneg=True, hi=v_max,
                                  unit="m/s")
    out["drifts_with_current"] = ck.boolean(out["drifts_with_current"],
                                            f"{nm}.drifts_with_current")
    out["spread_fraction"] = ck.number(out["spread_fraction"], f"{nm}.spread_fraction",
                                       nonneg=True, hi=10.0)
    return out


# --- resolving random content ---------------------------------------------------------
def _random_vortices(spec: dict, grid) -> tuple:
    """Vortices uniform over the chart, radii a fraction of its size, strengths of random
    sign scaled so that the sampled field's largest speed is ``max_speed``."""
    rng = np.random.default_rng(spec["seed"])
    n = spec["count"]
    if n == 0:
        return ()
    xm, ym = grid.extent_m
    lo, hi = spec["radius_fraction"]
    size = min(xm, ym)
    x = rng.uniform(0.0, xm, n)
    y = rng.uniform(0.0, ym, n)
    d = rng.uniform(lo, hi, n) * size
    g = rng.choice([-1.0, 1.0], n) * rng.uniform(0.5, 1.0, n) * 2.0 * np.pi * d
    raw = [LambVortex(*args) for args in zip(x, y, g, d)]
    peak = CurrentField.from_vortices(raw, grid).max_speed
    scale = spec["max_speed"] / peak if peak > 0 else 0.0
    return tuple(LambVortex(v.x, v.y, v.strength * scale, v.radius) for v in raw)


def _random_obstacles(spec: dict, sc: Scenario, grid) -> tuple:
    """The paper's obstacles: a random count, positions Gaussian around the start-goal
    corridor, kept off land and clear of the start and the goals at t = 0."""
    rng = np.random.default_rng(spec["seed"])
    lo, hi = spec["count"]
    n = int(rng.integers(lo, hi + 1))
    start = np.array(sc.start[:2])
    ends = [np.array(g[:2]) for g in sc.goals]
    points = [start, *ends]
    margin = sc.vehicle.safety_distance_m + 2.0 * grid.meters_per_pixel
    static, moving = [], []
    for _ in range(n):
        is_moving = rng.random() < spec["moving_fraction"]
        for _try in range(100):
            goal = ends[int(rng.integers(len(ends)))]
            axis = goal - start
            length = float(np.hypot(*axis))
            along = axis / length if length > 0 else np.array([1.0, 0.0])
            normal = np.array([-along[1], along[0]])
            spread = spec["spread_fraction"] * max(length, grid.meters_per_pixel)
            s = rng.uniform(0.15, 0.85)
            xy = start + s * axis + rng.normal(0.0, spread) * normal \
                + rng.normal(0.0, 0.5 * spread) * along
            radius = float(rng.uniform(*spec["radius"]))
            sigma = 0.0 if is_moving else spec["sigma"]
            reach = radius + sc.k_sigma * sigma + margin
            if not (grid.contains(xy) and grid.is_free(xy)):
                continue
            if min(float(np.hypot(*(xy - p))) for p in points) < reach:
                continue
            break
        else:
            continue  # no place found for this one: leave it out
        if is_moving:
            speed = float(rng.uniform(*spec["speed"]))
            heading = float(rng.uniform(0.0, 2.0 * np.pi))
            moving.append(MovingObstacle(float(xy[0]), float(xy[1]), radius,
                                         (speed * np.cos(heading), speed * np.sin(heading)),
                                         spec["growth"], spec["drifts_with_current"]))
        else:
            static.append(StaticObstacle(float(xy[0]), float(xy[1]), radius, spec["sigma"]))
    return tuple(static), tuple(moving)


def resolve_scenario(scenario: Scenario, grid) -> ResolvedScenario:
    """Draw the scenario's random vortices and obstacles (from their own seeds).

    Raises:
        ScenarioError: the chart or the vortices are beyond :data:`LIMITS`.
    """
    check_grid_budget(scenario, grid)
    vortices = scenario.vortices
    if scenario.current_random is not None:
        vortices = _random_vortices(scenario.current_random, grid)
    static, moving = scenario.static, scenario.moving
    if scenario.obstacles_random is not None:
        rs, rm = _random_obstacles(scenario.obstacles_random, scenario, grid)
        static, moving = static + rs, moving + rm
    return ResolvedScenario(scenario, tuple(vortices), tuple(static), tuple(moving))


# --- the resource budget -----------------------------------------------------------------
def chart_image_size(path) -> tuple[int, int] | None:
    """(height, width) of an image from its header, without decoding it (None if the header
    cannot be read: the chart reader then reports the file)."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow comes with matplotlib
        return None
    old = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None  # the size is what we want to know
    try:
        with Image.open(path) as im:
            w, h = im.size
    except Exception:  # noqa: BLE001 - not an image PIL knows: let the chart reader say
        return None
    finally:
        Image.MAX_IMAGE_PIXELS = old
    return int(h), int(w)


def check_chart_size(path, what: str | None = None) -> None:
    """Refuse a chart image of more than ``LIMITS["chart_cells"]`` pixels before it is
    decoded (``what`` names it in the message; default "chart image <path>")."""
    hw = chart_image_size(path)
    if hw is None:
        return
    h, w = hw
    limit = LIMITS["chart_cells"]
    if h * w > limit:
        raise ScenarioError(f"{what or f'chart image {path}'}: {h} x {w} = {h * w:,} pixels, "
                            f"more than the {limit:,}-pixel chart limit (about "
                            f"{int(limit ** 0.5)} x {int(limit ** 0.5)}); crop or downsample it")


def check_grid_budget(scenario: Scenario, grid) -> None:
    """The chart's size and the current's cost within :data:`LIMITS` (before any work)."""
    H, W = grid.shape
    cells = H * W
    where = (f"chart image {scenario.chart.image}" if scenario.chart is not None
             else scenario.where("chart"))
    if cells > LIMITS["chart_cells"]:
        raise ScenarioError(f"{where}: {H} x {W} = {cells:,} cells, more than the "
                            f"{LIMITS['chart_cells']:,}-cell chart limit")
    side = max(grid.extent_m)
    if side > LIMITS["chart_side_m"]:
        raise ScenarioError(
            f"{scenario.where('chart.meters_per_pixel')}: the chart is {side / 1000:.4g} km "
            f"on its long side ({max(H, W)} px at {grid.meters_per_pixel:g} m/px), more than "
            f"the {LIMITS['chart_side_m'] / 1000:g} km limit")
    n_v = len(scenario.vortices)
    field_name = "current.vortices"
    if scenario.current_random is not None:
        n_v, field_name = scenario.current_random["count"], "current.random.count"
    if n_v * cells > LIMITS["vortex_cells"]:
        raise ScenarioError(
            f"{scenario.where(field_name)}: {n_v} vortices x {cells:,} chart cells = "
            f"{n_v * cells:.3g} evaluations, more than the {LIMITS['vortex_cells']:.3g} limit "
            f"(fewer vortices or a smaller chart)")


def _check_obstacle_budget(scenario: Scenario, n_obs: int, horizon: float) -> None:
    dt = scenario.obstacle_dt_s
    if n_obs == 0:
        return
    steps = int(math.ceil(horizon / dt - 1e-9)) + 1
    if steps > LIMITS["obstacle_steps"]:
        raise ScenarioError(
            f"{scenario.where('obstacles.dt_s')}: the obstacle table would have {steps:,} "
            f"time steps ({horizon:.4g} s at dt_s = {dt:g} s), more than the "
            f"{LIMITS['obstacle_steps']:,} limit (a larger obstacles.dt_s or a shorter "
            f"obstacles.horizon_s)")
    if steps * n_obs > LIMITS["obstacle_entries"]:
        raise ScenarioError(
            f"{scenario.where('obstacles')}: {n_obs} obstacles x {steps:,} time steps = "
            f"{steps * n_obs:.3g} table entries, more than the "
            f"{LIMITS['obstacle_entries']:.3g} limit")


def _check_current_speed(scenario: Scenario, current, grid) -> None:
    speed = np.hypot(current.u_north, current.v_east)
    k = int(np.argmax(speed))
    top = float(speed.flat[k])
    if top > LIMITS["speed_mps"]:
        i, j = np.unravel_index(k, speed.shape)
        x = current.x0 + current.dx * i
        y = current.y0 + current.dy * j
        raise ScenarioError(
            f"{scenario.where('current')}: the current reaches {top:.3g} m/s at x={x:.0f}, "
            f"y={y:.0f}, faster than the {LIMITS['speed_mps']:g} m/s limit (check the "
            f"vortices' strengths and radii)")


# --- the world ------------------------------------------------------------------------
CHART_OPTIONS = ("meters_per_pixel", "n_clusters", "water_color", "water_pixel")
"""Chart options whose errors (from maps.chart) get the scenario's field prefix."""


def chart_option_error(message: str, where) -> str:
    """A ``maps.chart`` option error with its field named: ``where(field)`` gives the
    prefix for "chart.<option>" (e.g. "scenario.json: chart.water_pixel" or
    "--water-pixel"); other messages (about the image itself) are returned unchanged."""
    for opt in CHART_OPTIONS:
        if message.startswith(opt):
            return f"{where('chart.' + opt)}{message[len(opt):]}"
    if message.startswith("give water_color or water_pixel"):
        return f"{where('chart')}: {message}"
    return message


def load_chart(scenario: Scenario):
    """The scenario's chart as an ``OccupancyGrid`` (via ``maps.chart.load_grid``).

    The image is refused before decoding when it is beyond ``LIMITS["chart_cells"]``;
    errors about the chart options name the scenario field (or the command-line option).
    """
    if scenario.chart is None:
        raise ScenarioError(f"{scenario.source}: chart is missing (chart.image: the chart "
                            f"image, relative to the scenario file)")
    from maps.chart import load_grid  # lazy: the chart reader is heavy
    from maps.errors import ChartError

    ch = scenario.chart
    from_cli = "chart.image" in scenario.cli
    if not ch.image.is_file() and not from_cli:
        raise ScenarioError(f"{scenario.source}: chart.image {str(ch.image)!r} not found")
    if ch.image.is_file():
        check_chart_size(ch.image)
    try:
        return load_grid(ch.image, ch.meters_per_pixel, n_clusters=ch.n_clusters,
                         water_color=ch.water_color, water_pixel=ch.water_pixel,
                         seed=ch.seed)
    except ChartError as exc:
        msg = chart_option_error(str(exc), scenario.where)
        if msg == str(exc):
            raise
        raise ChartError(msg) from None


def build_world(scenario: Scenario, grid=None, *, resolved: ResolvedScenario | None = None
                ) -> World:
    """The :class:`World` of a scenario.

    Args:
        scenario: a parsed scenario.
        grid: an ``OccupancyGrid`` to use instead of loading ``scenario.chart``.
        resolved: the scenario's drawn random content (default: drawn here).

    Raises:
        ScenarioError: start or a goal off the chart, on land, inside the safety distance
            or an obstacle, or outside the depth limits (``engine.safety.check_endpoints``);
            a current at least as fast as the vehicle over all the water, or faster than
            the speed limit anywhere; a chart, current or obstacle table beyond
            :data:`LIMITS`.
        maps.errors.ChartError: the chart cannot be read.
    """
    from types import SimpleNamespace

    if grid is None:
        grid = load_chart(scenario)
    check_grid_budget(scenario, grid)
    labels = endpoint_labels(scenario)
    # the chart, land and depth now (cheap); the obstacles once their table exists
    check_endpoints(SimpleNamespace(grid=grid, vehicle=scenario.vehicle, obstacles=None),
                    scenario.start, scenario.goals, labels=labels, error=ScenarioError)
    if resolved is None:
        resolved = resolve_scenario(scenario, grid)
    V = scenario.vehicle.speed_mps
    if scenario.current_uniform is not None:
        current = CurrentField.uniform(*scenario.current_uniform, grid)
    elif resolved.vortices:
        current = CurrentField.from_vortices(resolved.vortices, grid)
    else:
        current = CurrentField.zeros(grid)
    _check_current_speed(scenario, current, grid)
    centres = grid.rc_to_xy(np.argwhere(grid.free))
    water_speed = np.hypot(*current.sample(centres).T)
    if water_speed.size and water_speed.min() >= V:
        raise ScenarioError(
            f"{scenario.source}: the current (at least {water_speed.min():.3g} m/s over all "
            f"the water) is not slower than vehicle.speed {V:g} m/s anywhere: no path can "
            f"be flown")
    xm, ym = grid.extent_m
    horizon = scenario.horizon_s if scenario.horizon_s is not None else 4.0 * (xm + ym) / V
    _check_obstacle_budget(scenario, len(resolved.static) + len(resolved.moving), horizon)
    tracks = build_tracks(resolved.static, resolved.moving, current, horizon,
                          dt_s=scenario.obstacle_dt_s, k_sigma=scenario.k_sigma,
                          growth_per_current=scenario.growth_per_current)
    world = World(grid=grid, current=current, obstacles=tracks, vehicle=scenario.vehicle,
                  weights=scenario.weights)
    check_endpoints(world, scenario.start, scenario.goals, labels=labels, error=ScenarioError)
    return world


def endpoint_labels(scenario: Scenario) -> tuple:
    """How messages name the start and the goals ("<file>: start", "--goal 2", ...)."""
    n = len(scenario.goals)
    start = scenario.where("start")
    goal_field = "goals" if "goals" in scenario.cli else ("goal" if n == 1 else "goals")
    if goal_field in scenario.cli:
        opt = scenario.cli[goal_field]
        goals = [opt if n == 1 else f"{opt} {i + 1}" for i in range(n)]
    else:
        goals = [f"{scenario.source}: " + ("goal" if n == 1 else f"goal {i + 1}")
                 for i in range(n)]
    return start, goals
