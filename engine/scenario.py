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
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from engine.current import CurrentField, LambVortex
from engine.obstacles import (DEFAULT_DT_S, DEFAULT_GROWTH_PER_CURRENT, DEFAULT_K_SIGMA,
                              MovingObstacle, StaticObstacle, build_tracks)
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
    """Type/range checks whose errors name the file and the field path."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, msg: str):
        raise ScenarioError(f"{self.source}: {msg}")

    @staticmethod
    def _show(value) -> str:
        return json.dumps(value) if isinstance(value, (str, list, dict, bool)) or value is None \
            else repr(value)

    def number(self, value, name, *, positive=False, nonneg=False, lo=None, hi=None) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            self.fail(f"{name} must be a number, got {self._show(value)}")
        value = float(value)
        if positive and not value > 0:
            self.fail(f"{name} must be a positive number, got {value:g}")
        if nonneg and value < 0:
            self.fail(f"{name} must be a non-negative number, got {value:g}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            lo_s = "-inf" if lo is None else f"{lo:g}"
            hi_s = "inf" if hi is None else f"{hi:g}"
            self.fail(f"{name} must be in [{lo_s}, {hi_s}], got {value:g}")
        return value

    def integer(self, value, name, *, lo=None, hi=None) -> int:
        if isinstance(value, bool) or not (isinstance(value, int) or (
                isinstance(value, float) and value.is_integer())):
            self.fail(f"{name} must be an integer, got {self._show(value)}")
        value = int(value)
        if lo is not None and value < lo:
            self.fail(f"{name} must be an integer >= {lo}, got {value}")
        if hi is not None and value > hi:
            self.fail(f"{name} must be an integer <= {hi}, got {value}")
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

    def vector(self, value, name, n) -> tuple:
        if not isinstance(value, (list, tuple)) or len(value) != n:
            self.fail(f"{name} must be a list of {n} numbers, got {self._show(value)}")
        return tuple(self.number(v, f"{name}[{i}]") for i, v in enumerate(value))

    def range_pair(self, value, name, *, nonneg=True, integer=False) -> tuple:
        """A number (fixed) or [lo, hi] with lo <= hi."""
        conv = (lambda v, n: self.integer(v, n, lo=0)) if integer else (
            lambda v, n: self.number(v, n, nonneg=nonneg))
        if isinstance(value, (list, tuple)):
            if len(value) != 2:
                self.fail(f"{name} must be a number or [min, max], got {self._show(value)}")
            lo, hi = conv(value[0], f"{name}[0]"), conv(value[1], f"{name}[1]")
            if lo > hi:
                self.fail(f"{name} must have min <= max, got {self._show(list(value))}")
            return (lo, hi)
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
    try:
        text = path.read_text(encoding="utf-8")
        data = _toml_loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read scenario file: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{path.name}: not valid JSON: {exc.msg} (line {exc.lineno}, "
                            f"column {exc.colno})") from None
    except Exception as exc:  # tomllib.TOMLDecodeError
        raise ScenarioError(f"{path.name}: not valid TOML: {exc}") from None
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


def parse_scenario(data: dict, base_dir=".", *, source: str = "<dict>") -> Scenario:
    """Validate a scenario dict; relative paths are taken from ``base_dir``."""
    ck = _Checker(source)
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
        chart = ChartSpec(
            image=image,
            meters_per_pixel=(None if ch.get("meters_per_pixel") is None else ck.number(
                ch["meters_per_pixel"], "chart.meters_per_pixel", positive=True)),
            n_clusters=(None if ch.get("n_clusters") is None
                        else ck.integer(ch["n_clusters"], "chart.n_clusters", lo=2)),
            water_color=(None if ch.get("water_color") is None
                         else ck.vector(ch["water_color"], "chart.water_color", 3)),
            water_pixel=(None if ch.get("water_pixel") is None
                         else tuple(int(v) for v in ck.vector(ch["water_pixel"],
                                                              "chart.water_pixel", 2))),
            seed=ck.integer(ch.get("seed", 0), "chart.seed", lo=0))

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
    return Scenario(source=source, chart=chart, start=start, goals=goals, vehicle=vehicle,
                    weights=weights, planner=planner, vortices=vortices,
                    current_uniform=uniform, current_random=rand_cur, name=name, **obs)


def _parse_vehicle(ck: _Checker, v) -> Vehicle:
    ck.table(v, "vehicle", tuple(VEHICLE_KEYS))
    kw = {}
    for key, (attr, factor) in VEHICLE_KEYS.items():
        if key in v:
            kind = {"speed": "positive", "surge_min": None, "depth_min": None,
                    "depth_max": None}.get(key, "nonneg")
            val = ck.number(v[key], f"vehicle.{key}", positive=kind == "positive",
                            nonneg=kind == "nonneg")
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
    return PenaltyWeights(**{k: ck.number(val, f"weights.{k}", nonneg=True)
                             for k, val in w.items()})


def _parse_planner(ck: _Checker, p) -> PlannerSettings:
    names = tuple(f.name for f in fields(PlannerSettings))
    ck.table(p, "planner", names)
    kw = {}
    for key, val in p.items():
        name = f"planner.{key}"
        if key == "population":
            kw[key] = ck.integer(val, name, lo=4)
        elif key == "iterations":
            kw[key] = ck.integer(val, name, lo=1)
        elif key == "control_points":
            kw[key] = ck.integer(val, name, lo=1)
        elif key == "time_stride":
            kw[key] = ck.integer(val, name, lo=1, hi=64)
        elif key == "spline_order":
            kw[key] = ck.integer(val, name, lo=2, hi=6)
        elif key == "seed":
            kw[key] = ck.integer(val, name, lo=0)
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


def _parse_current(ck: _Checker, c):
    ck.table(c, "current", ("vortices", "random", "uniform", "generated_from"))
    given = [k for k in ("vortices", "random", "uniform") if k in c]
    if len(given) > 1:
        ck.fail(f"current: give one of vortices, random or uniform, not {' and '.join(given)}")
    vortices, uniform, rand = (), None, None
    if "vortices" in c:
        vl = c["vortices"]
        if not isinstance(vl, list):
            ck.fail(f"current.vortices must be a list of {{x, y, strength, radius}}, "
                    f"got {ck._show(vl)}")
        out = []
        for i, v in enumerate(vl):
            nm = f"current.vortices[{i}]"
            ck.table(v, nm, ("x", "y", "strength", "radius"))
            for key in ("x", "y", "strength", "radius"):
                if key not in v:
                    ck.fail(f"{nm}.{key} is missing")
            out.append(LambVortex(ck.number(v["x"], f"{nm}.x"), ck.number(v["y"], f"{nm}.y"),
                                  ck.number(v["strength"], f"{nm}.strength"),
                                  ck.number(v["radius"], f"{nm}.radius", positive=True)))
        vortices = tuple(out)
    elif "uniform" in c:
        uniform = ck.vector(c["uniform"], "current.uniform", 2)
    elif "random" in c:
        r = ck.table(c["random"], "current.random", tuple(RANDOM_CURRENT_DEFAULTS))
        rand = dict(RANDOM_CURRENT_DEFAULTS)
        rand.update(r)
        rand["count"] = ck.integer(rand["count"], "current.random.count", lo=0)
        rand["seed"] = ck.integer(rand["seed"], "current.random.seed", lo=0)
        rand["max_speed"] = ck.number(rand["max_speed"], "current.random.max_speed",
                                      nonneg=True)
        lo, hi = ck.range_pair(rand["radius_fraction"], "current.random.radius_fraction")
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
            settings["k_sigma"] = ck.number(o["k_sigma"], "obstacles.k_sigma", nonneg=True)
        if "dt_s" in o:
            settings["obstacle_dt_s"] = ck.number(o["dt_s"], "obstacles.dt_s", positive=True)
        if o.get("horizon_s") is not None:
            settings["horizon_s"] = ck.number(o["horizon_s"], "obstacles.horizon_s",
                                              positive=True)
        if "growth_per_current" in o:
            settings["growth_per_current"] = ck.number(
                o["growth_per_current"], "obstacles.growth_per_current", nonneg=True)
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
        radius = ck.number(ob["radius"], f"{nm}.radius", nonneg=True)
        if kind == "static":
            static.append(StaticObstacle(x, y, radius, ck.number(ob.get("sigma", 0.0),
                                                                 f"{nm}.sigma", nonneg=True)))
        else:
            growth = ob.get("growth")
            moving.append(MovingObstacle(
                x, y, radius, ck.vector(ob.get("velocity", [0.0, 0.0]), f"{nm}.velocity", 2),
                None if growth is None else ck.number(growth, f"{nm}.growth", nonneg=True),
                ck.boolean(ob.get("drifts_with_current", True),
                           f"{nm}.drifts_with_current")))
    return {"static": tuple(static), "moving": tuple(moving), "obstacles_random": rand,
            **settings}


def _parse_random_obstacles(ck: _Checker, r) -> dict:
    nm = "obstacles.random"
    ck.table(r, nm, tuple(RANDOM_OBSTACLE_DEFAULTS))
    out = dict(RANDOM_OBSTACLE_DEFAULTS)
    out.update(r)
    out["count"] = list(ck.range_pair(out["count"], f"{nm}.count", integer=True))
    out["seed"] = ck.integer(out["seed"], f"{nm}.seed", lo=0)
    out["moving_fraction"] = ck.number(out["moving_fraction"], f"{nm}.moving_fraction",
                                       lo=0.0, hi=1.0)
    out["radius"] = list(ck.range_pair(out["radius"], f"{nm}.radius"))
    out["sigma"] = ck.number(out["sigma"], f"{nm}.sigma", nonneg=True)
    out["speed"] = list(ck.range_pair(out["speed"], f"{nm}.speed"))
    if out["growth"] is not None:
        out["growth"] = ck.number(out["growth"], f"{nm}.growth", nonneg=True)
    out["drifts_with_current"] = ck.boolean(out["drifts_with_current"],
                                            f"{nm}.drifts_with_current")
    out["spread_fraction"] = ck.number(out["spread_fraction"], f"{nm}.spread_fraction",
                                       nonneg=True)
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
    """Draw the scenario's random vortices and obstacles (from their own seeds)."""
    vortices = scenario.vortices
    if scenario.current_random is not None:
        vortices = _random_vortices(scenario.current_random, grid)
    static, moving = scenario.static, scenario.moving
    if scenario.obstacles_random is not None:
        rs, rm = _random_obstacles(scenario.obstacles_random, scenario, grid)
        static, moving = static + rs, moving + rm
    return ResolvedScenario(scenario, tuple(vortices), tuple(static), tuple(moving))


# --- the world ------------------------------------------------------------------------
def _check_point(sc: Scenario, grid, label: str, p):
    xm, ym = grid.extent_m
    shown = [float(v) for v in p]
    if not (0.0 <= p[0] <= xm and 0.0 <= p[1] <= ym):
        axis, lim = ("x", xm) if not 0.0 <= p[0] <= xm else ("y", ym)
        raise ScenarioError(f"{sc.source}: {label} {shown} is off the chart ({axis} must be "
                            f"in [0, {lim:g}])")
    if not bool(grid.is_free(np.array(p[:2]))):
        H, W = grid.shape
        r, c = grid.xy_to_rc(np.array(p[:2]))
        r, c = min(max(int(r), 0), H - 1), min(max(int(c), 0), W - 1)
        raise ScenarioError(f"{sc.source}: {label} {shown} is on land (pixel row {r}, "
                            f"col {c})")
    veh = sc.vehicle
    if not veh.depth_min_m <= p[2] <= veh.depth_max_m:
        raise ScenarioError(f"{sc.source}: {label} {shown} has depth z = {p[2]:g}, outside "
                            f"the vehicle's limits [{veh.depth_min_m:g}, "
                            f"{veh.depth_max_m:g}]")


def scenario_grid(scenario: Scenario):
    """The scenario's chart as an ``OccupancyGrid`` (via ``maps.chart.load_grid``)."""
    if scenario.chart is None:
        raise ScenarioError(f"{scenario.source}: chart is missing (chart.image: the chart "
                            f"image, relative to the scenario file)")
    from maps.chart import load_grid  # lazy: the chart reader is heavy

    ch = scenario.chart
    if not ch.image.is_file():
        raise ScenarioError(f"{scenario.source}: chart.image {str(ch.image)!r} not found")
    return load_grid(ch.image, ch.meters_per_pixel, n_clusters=ch.n_clusters,
                     water_color=ch.water_color, water_pixel=ch.water_pixel, seed=ch.seed)


def build_world(scenario: Scenario, grid=None, *, resolved: ResolvedScenario | None = None
                ) -> World:
    """The :class:`World` of a scenario.

    Args:
        scenario: a parsed scenario.
        grid: an ``OccupancyGrid`` to use instead of loading ``scenario.chart``.
        resolved: the scenario's drawn random content (default: drawn here).

    Raises:
        ScenarioError: start or a goal off the chart, on land or outside the depth
            limits; a current at least as fast as the vehicle over all the water.
        maps.errors.ChartError: the chart cannot be read.
    """
    if grid is None:
        grid = scenario_grid(scenario)
    _check_point(scenario, grid, "start", scenario.start)
    for i, g in enumerate(scenario.goals):
        _check_point(scenario, grid, "goal" if len(scenario.goals) == 1 else f"goal {i + 1}",
                     g)
    if resolved is None:
        resolved = resolve_scenario(scenario, grid)
    V = scenario.vehicle.speed_mps
    if scenario.current_uniform is not None:
        current = CurrentField.uniform(*scenario.current_uniform, grid)
    elif resolved.vortices:
        current = CurrentField.from_vortices(resolved.vortices, grid)
    else:
        current = CurrentField.zeros(grid)
    centres = grid.rc_to_xy(np.argwhere(grid.free))
    water_speed = np.hypot(*current.sample(centres).T)
    if water_speed.size and water_speed.min() >= V:
        raise ScenarioError(
            f"{scenario.source}: the current (at least {water_speed.min():.3g} m/s over all "
            f"the water) is not slower than vehicle.speed {V:g} m/s anywhere: no path can "
            f"be flown")
    xm, ym = grid.extent_m
    horizon = scenario.horizon_s if scenario.horizon_s is not None else 4.0 * (xm + ym) / V
    tracks = build_tracks(resolved.static, resolved.moving, current, horizon,
                          dt_s=scenario.obstacle_dt_s, k_sigma=scenario.k_sigma,
                          growth_per_current=scenario.growth_per_current)
    return World(grid=grid, current=current, obstacles=tracks, vehicle=scenario.vehicle,
                 weights=scenario.weights)
