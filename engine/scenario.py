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
import logging
import math
import re
from dataclasses import dataclass, field, fields, replace
from functools import partial
from pathlib import Path

import numpy as np

from engine.current import CurrentField, LambVortex
from engine.obstacles import (DEFAULT_DT_S, DEFAULT_GROWTH_PER_CURRENT, DEFAULT_K_SIGMA,
                              MovingObstacle, StaticObstacle, build_tracks)
from engine.safety import check_endpoints
from engine.world import PenaltyWeights, PlannerSettings, Vehicle, World
from maps.errors import InputError

log = logging.getLogger(__name__)


class ScenarioError(InputError):
    """A scenario file or dict that cannot be used; the message names the field."""


# --- defaults -------------------------------------------------------------------------
DEFAULT_METERS_PER_PIXEL = 10.0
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
    "bottom_clearance": ("bottom_clearance_m", 1.0),
}
CLOSED_LOOP_KEYS = ("uncertainty", "sensor", "replan", "simulation")
"""Top-level sections read by the closed-loop tools (sim.config, tools/campaign.py,
docs/closed_loop.md); the planner keeps them as given and otherwise ignores them."""
TOP_KEYS = ("chart", "start", "goal", "goals", "vehicle", "current", "obstacles", "planner",
            "weights", "name", "description", "positions_latlon", "depart", "bathymetry",
            *CLOSED_LOOP_KEYS)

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


# --- what each key may hold: the validator's tables -------------------------------------
@dataclass(frozen=True)
class Spec:
    """How the validator checks one scenario key.

    :func:`parse_scenario` checks every key through these tables, and
    ``tools/scenario_schema.py`` writes the same tables out as docs/scenario.schema.json,
    so the schema and the validator cannot disagree on a key, a type, a range or a default.

    Attributes:
        kind: "number", "integer", "boolean", "string", "choice", "vector" (n numbers),
            "integers" (n integers), "speed" ([north, east] m/s within the speed limit),
            "range" (a number or [min, max]).
        doc: one line for the schema's description.
        default: the value used when the key is absent (None: none, or see ``doc``).
        required: the key must be given.
        lo, hi: bounds (inclusive); positive: > 0; nonneg: >= 0.
        unit: shown in range errors ("m/s").
        n: length of a vector.
        choices: the allowed values of a choice.
        integer: a range of integers.
        nullable: null is accepted (and means the default).
        form: how a list's shape is named in errors ("[row, col]").
    """

    kind: str
    doc: str = ""
    default: object = None
    required: bool = False
    lo: float | None = None
    hi: float | None = None
    positive: bool = False
    nonneg: bool = False
    unit: str = ""
    n: int = 0
    choices: tuple = ()
    integer: bool = False
    nullable: bool = False
    form: str = ""


def _defaults(specs: dict) -> dict:
    return {k: (list(s.default) if isinstance(s.default, tuple) else s.default)
            for k, s in specs.items()}


_V = LIMITS["speed_mps"]
_R_MAX = LIMITS["obstacle_radius_m"]
_VEH = Vehicle()
_PL = PlannerSettings()

CHART_SPEC = {
    "image": Spec("string", "chart image (PNG, JPEG or TIFF), relative to the scenario file",
                  required=True),
    "meters_per_pixel": Spec("number", "scale, m per pixel (null: from the georeference, "
                                       "else 10)", positive=True,
                             lo=LIMITS["meters_per_pixel"][0], hi=LIMITS["meters_per_pixel"][1],
                             unit="m", nullable=True),
    "n_clusters": Spec("integer", "colour clusters of the water/land k-means (null: "
                                  "automatic)", lo=2, hi=32, nullable=True),
    "water_color": Spec("vector", "[r, g, b] of the water (null: automatic)", n=3, lo=0.0,
                        hi=255.0, nullable=True, form="[r, g, b] (0-255)"),
    "water_pixel": Spec("integers", "[row, col] of a pixel known to be water (null: "
                                    "automatic)", n=2, lo=0, nullable=True, form="[row, col]"),
    "seed": Spec("integer", "seed of the k-means pixel sample", default=0, lo=0,
                 hi=LIMITS["seed"]),
}

VEHICLE_SPEC = {
    "speed": Spec("number", "water-referenced speed V, m/s", positive=True, hi=_V, unit="m/s"),
    "surge_min": Spec("number", "lowest surge u, m/s", lo=-_V, hi=_V, unit="m/s"),
    "surge_max": Spec("number", "highest surge u, m/s (default: = speed)", lo=0.0, hi=_V,
                      unit="m/s"),
    "sway_max": Spec("number", "largest abs(sway v), m/s", lo=0.0, hi=_V, unit="m/s"),
    "pitch_max_deg": Spec("number", "largest abs(pitch), deg", lo=0.0,
                          hi=LIMITS["pitch_max_deg"], unit="deg"),
    "yaw_rate_max_deg_s": Spec("number", "largest abs(yaw rate), deg/s", positive=True,
                               hi=LIMITS["yaw_rate_max_deg_s"], unit="deg/s"),
    "depth_min": Spec("number", "shallowest depth, m", lo=0.0, hi=LIMITS["depth_m"], unit="m"),
    "depth_max": Spec("number", "deepest depth, m", lo=0.0, hi=LIMITS["depth_m"], unit="m"),
    "safety_distance": Spec("number", "clearance kept from land, m",
                            lo=LIMITS["safety_distance_m"][0],
                            hi=LIMITS["safety_distance_m"][1], unit="m"),
    "bottom_clearance": Spec("number", "clearance kept above the seafloor where a "
                             "bathymetry file is given, m", lo=0.0, hi=LIMITS["depth_m"],
                             unit="m"),
}
for _k, (_attr, _factor) in VEHICLE_KEYS.items():  # defaults: the library's, in file units
    VEHICLE_SPEC[_k] = replace(VEHICLE_SPEC[_k], default=getattr(_VEH, _attr) / _factor)

PLANNER_SPEC = {
    "population": Spec("integer", "nPop", lo=4, hi=LIMITS["population"]),
    "iterations": Spec("integer", "Iter_max", lo=1, hi=LIMITS["iterations"]),
    "control_points": Spec("integer", "free B-spline control points between start and goal",
                           lo=1, hi=LIMITS["control_points"]),
    "F": Spec("range", "DE scale factor range [min, max] (Eq. 7); a number fixes it",
              lo=0.0, hi=2.0),
    "CR": Spec("number", "crossover rate (Eq. 9)", lo=0.0, hi=1.0),
    "seed": Spec("integer", "the search's seed", lo=0, hi=LIMITS["seed"]),
    "spline_order": Spec("integer", "B-spline order K (4 = cubic)", lo=2, hi=6),
    "static_radius_mode": Spec("choice", "'fixed' (radius + k sigma) or 'redraw' "
                                         "(N(0, sigma) per generation)",
                               choices=("fixed", "redraw")),
    "seed_from_reference": Spec("boolean", "start one DE member from the reference route"),
    "time_stride": Spec("integer", "the search times each path on chords of this many "
                                   "sample steps", lo=1, hi=64),
    "auto_control_points": Spec("boolean", "raise control_points until the spline fits the "
                                           "seed route within the tolerance (never lowers "
                                           "them)"),
}
for _k in list(PLANNER_SPEC):
    PLANNER_SPEC[_k] = replace(PLANNER_SPEC[_k], default=getattr(_PL, _k))

WEIGHTS_SPEC = {f.name: Spec("number", f"penalty weight eps of Eq. 12 for {f.name}",
                             default=f.default, nonneg=True, hi=LIMITS["weight"])
                for f in fields(PenaltyWeights)}

CURRENT_RANDOM_SPEC = {
    "count": Spec("integer", "number of vortices", default=4, lo=0, hi=LIMITS["vortices"]),
    "seed": Spec("integer", "their generator's seed", default=0, lo=0, hi=LIMITS["seed"]),
    "max_speed": Spec("number", "the field's largest speed over the chart, m/s", default=1.0,
                      nonneg=True, hi=_V, unit="m/s"),
    "radius_fraction": Spec("range", "[min, max] core radius as a fraction of the chart's "
                                     "smaller side (> 0)", default=(0.05, 0.2), positive=True,
                            hi=10.0),
}

VORTEX_SPEC = {
    "x": Spec("number", "centre, m north of the chart's SW corner", required=True),
    "y": Spec("number", "centre, m east of the chart's SW corner", required=True),
    "strength": Spec("number", "circulation G, m^2/s (> 0: counter-clockwise)", required=True,
                     lo=-LIMITS["vortex_strength_m2_s"], hi=LIMITS["vortex_strength_m2_s"],
                     unit="m^2/s"),
    "radius": Spec("number", "core radius d, m", required=True, positive=True,
                   lo=LIMITS["vortex_radius_m"][0], hi=LIMITS["vortex_radius_m"][1], unit="m"),
    "velocity": Spec("speed", "drift of the centre [v_north, v_east], m/s: at time t the "
                              "centre is at (x, y) + velocity t", default=(0.0, 0.0)),
}

OBSTACLES_SPEC = {
    "k_sigma": Spec("number", "a static obstacle's collision radius is radius + k_sigma sigma",
                    default=DEFAULT_K_SIGMA, nonneg=True, hi=LIMITS["k_sigma"]),
    "dt_s": Spec("number", "time step of the obstacle table, s", default=DEFAULT_DT_S,
                 positive=True, lo=LIMITS["obstacle_dt_s"][0], hi=LIMITS["obstacle_dt_s"][1],
                 unit="s"),
    "horizon_s": Spec("number", "the table's length, s (null: 4 (x_max + y_max) / V)",
                      positive=True, hi=LIMITS["horizon_s"], unit="s", nullable=True),
    "growth_per_current": Spec("number", "default growth of a moving obstacle's radius per "
                                         "m/s of local current",
                               default=DEFAULT_GROWTH_PER_CURRENT, nonneg=True,
                               hi=LIMITS["growth_per_current"]),
}

STATIC_SPEC = {
    "type": Spec("choice", "a fixed obstacle", default="static", choices=("static",)),
    "x": Spec("number", "centre, m north", required=True),
    "y": Spec("number", "centre, m east", required=True),
    "radius": Spec("number", "nominal radius, m", required=True, nonneg=True, hi=_R_MAX,
                   unit="m"),
    "sigma": Spec("number", "standard deviation of the radius, m", default=0.0, nonneg=True,
                  hi=_R_MAX, unit="m"),
}

MOVING_SPEC = {
    "type": Spec("choice", "an obstacle that moves", required=True, choices=("moving",)),
    "x": Spec("number", "centre at t = 0, m north", required=True),
    "y": Spec("number", "centre at t = 0, m east", required=True),
    "radius": Spec("number", "radius at t = 0, m", required=True, nonneg=True, hi=_R_MAX,
                   unit="m"),
    "velocity": Spec("speed", "own velocity [v_north, v_east], m/s (chart frame)",
                     default=(0.0, 0.0)),
    "growth": Spec("number", "radius growth, m/s (null: growth_per_current x the local "
                             "current)", nonneg=True, hi=_V, unit="m/s", nullable=True),
    "drifts_with_current": Spec("boolean", "the current carries it", default=True),
}

RANDOM_OBSTACLE_SPEC = {
    "count": Spec("range", "n, or [min, max] drawn uniformly", default=(3, 8), integer=True,
                  hi=LIMITS["obstacles"]),
    "seed": Spec("integer", "their generator's seed", default=0, lo=0, hi=LIMITS["seed"]),
    "moving_fraction": Spec("number", "probability that an obstacle moves", default=0.5,
                            lo=0.0, hi=1.0),
    "radius": Spec("range", "radius, m: a number or [min, max]", default=(20.0, 60.0),
                   hi=_R_MAX),
    "sigma": Spec("number", "sigma of static radii, m", default=10.0, nonneg=True, hi=_R_MAX,
                  unit="m"),
    "speed": Spec("range", "own speed of moving ones, m/s: a number or [min, max]",
                  default=(0.0, 0.5), hi=_V),
    "growth": Spec("number", "growth of moving ones, m/s (null: from the current)",
                   nonneg=True, hi=_V, unit="m/s", nullable=True),
    "drifts_with_current": Spec("boolean", "moving ones drift", default=True),
    "spread_fraction": Spec("number", "sideways standard deviation, as a fraction of the "
                                      "start-goal distance", default=0.15, nonneg=True,
                            hi=10.0),
}

LATLON_SPEC = {
    "lat": Spec("number", "WGS-84 latitude, degrees north", required=True, lo=-90.0, hi=90.0,
                unit="deg"),
    "lon": Spec("number", "WGS-84 longitude, degrees east", required=True, lo=-180.0,
                hi=180.0, unit="deg"),
}
"""A position given as latitude/longitude instead of x, y (needs a georeferenced chart)."""

POSITION_SPEC = {**LATLON_SPEC,
                 "depth": Spec("number", "depth, m (positive down)", required=True)}
"""A start or goal given as {"lat", "lon", "depth"} instead of [x, y, z]."""

RANDOM_CURRENT_DEFAULTS = _defaults(CURRENT_RANDOM_SPEC)
RANDOM_OBSTACLE_DEFAULTS = _defaults(RANDOM_OBSTACLE_SPEC)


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


@dataclass(frozen=True)
class GeoPoint:
    """A position the scenario gives as WGS-84 latitude/longitude: it is put on the chart
    (NED metres) by :func:`resolve_positions` once the chart is loaded.

    Attributes:
        lat, lon: degrees.
        field: the field it came from ("start", "goals[1]", "obstacles.items[0]",
            "current.vortices[2]"), for messages.
        depth: the depth of a start or goal (m), else None.
        make: for an obstacle or a vortex, ``make(x, y)`` builds it at its NED centre;
            None for a start or goal, which becomes (x, y, depth).
    """

    lat: float
    lon: float
    field: str
    depth: float | None = None
    make: object = None

    def at(self, x: float, y: float):
        return (float(x), float(y), float(self.depth)) if self.make is None \
            else self.make(float(x), float(y))

    def given(self) -> dict:
        """What the scenario said: {"lat", "lon"} (and "depth")."""
        out = {"lat": self.lat, "lon": self.lon}
        if self.depth is not None:
            out["depth"] = self.depth
        return out


@dataclass(frozen=True, eq=False)
class Scenario:
    """One planning problem, validated (see docs/scenario.md).

    Attributes:
        source: the file name used in error messages ("<dict>" for a parsed dict).
        chart: the chart section, or None (then :func:`build_world` needs a grid).
        start: (x, y, z) NED metres, or a :class:`GeoPoint` until
            :func:`resolve_positions` has put it on the chart.
        goals: one or more (x, y, z) destinations (or GeoPoints).
        vehicle, weights, planner: library objects (radians, m/s).
        vortices: explicit Lamb vortices (may be empty).
        current_uniform: (u_north, v_east) m/s of a uniform current, or None.
        current_random: settings of random vortices, or None.
        current_file: a forecast file (issue 12): {"file": Path, "variables": {"east",
            "north"} or None, "depth": "path" (the current at the vehicle's depth along the
            path) or a number (one layer, m)}, or None.
        depart: the departure time, "YYYY-MM-DDTHH:MM:SSZ" (None: the forecast's first
            time, or unknown without a forecast).
        bathymetry: a seafloor file (issue 12): {"file": Path, "variable": NAME or None,
            "positive": "up"/"down" or None}, or None (no seafloor: depth_max holds
            everywhere).
        static, moving: explicit obstacles (or GeoPoints, until resolved).
        obstacles_random: settings of random obstacles, or None.
        k_sigma, obstacle_dt_s, horizon_s, growth_per_current: obstacle-table settings
            (horizon_s None: 4 (x_max + y_max) / V).
        name: free text.
        cli: field -> command-line option for the fields the command line set (e.g.
            {"start": "--start"}): error messages name the option, not the file.
        latlon: the positions given as lat/lon and already put on the chart:
            ("start",), ("goals", i), ("static", k), ("moving", k), ("vortices", k) ->
            {"lat", "lon"[, "depth"]} (written beside the NED values by
            :meth:`ResolvedScenario.to_dict`).
        positions_latlon: the "positions_latlon" section of a scenario written by an
            earlier run (informational: the NED values are what is used).
        closed_loop: the closed-loop sections ("uncertainty", "sensor", "replan",
            "simulation") as given; read by sim.config, ignored by the planner.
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
    current_file: dict | None = None
    depart: str | None = None
    bathymetry: dict | None = None
    static: tuple = ()
    moving: tuple = ()
    obstacles_random: dict | None = None
    k_sigma: float = DEFAULT_K_SIGMA
    obstacle_dt_s: float = DEFAULT_DT_S
    horizon_s: float | None = None
    growth_per_current: float = DEFAULT_GROWTH_PER_CURRENT
    name: str = ""
    cli: dict = field(default_factory=dict)
    latlon: dict = field(default_factory=dict)
    positions_latlon: dict = field(default_factory=dict)
    closed_loop: dict = field(default_factory=dict)

    @property
    def pending_latlon(self) -> bool:
        """Some position is still a lat/lon :class:`GeoPoint` (see :func:`resolve_positions`)."""
        return any(isinstance(p, GeoPoint) for p in (self.start, *self.goals, *self.static,
                                                      *self.moving, *self.vortices))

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
        if sc.pending_latlon:
            raise ValueError("resolve_positions(scenario, grid) first: some positions are "
                             "still latitude/longitude")
        out["start"] = list(sc.start)
        out["goals"] = [list(g) for g in sc.goals]
        out["vehicle"] = veh
        if sc.current_file is not None:
            cf = sc.current_file
            out["current"] = {"file": str(Path(cf["file"]).resolve()), "depth": cf["depth"]}
            if cf["variables"] is not None:
                out["current"]["variables"] = dict(cf["variables"])
        elif sc.current_uniform is not None:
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
        if sc.depart is not None:
            out["depart"] = sc.depart
        if sc.bathymetry is not None:
            out["bathymetry"] = {"file": str(Path(sc.bathymetry["file"]).resolve()),
                                 **{k: sc.bathymetry[k] for k in ("variable", "positive")
                                    if sc.bathymetry[k] is not None}}
        pl = {f.name: getattr(sc.planner, f.name) for f in fields(sc.planner)}
        pl["F"] = list(pl["F"])
        out["planner"] = pl
        out["weights"] = {f.name: getattr(sc.weights, f.name) for f in fields(sc.weights)}
        given = dict(sc.positions_latlon)
        n_static = len(self.static)
        for key, ll in sc.latlon.items():
            name = {"start": "start", "goals": "goals[{}]", "static": "obstacles.items[{}]",
                    "moving": "obstacles.items[{}]", "vortices": "current.vortices[{}]"}[key[0]]
            index = key[1] + (n_static if key[0] == "moving" else 0) if len(key) > 1 else 0
            given[name.format(index)] = dict(ll)
        if given:
            out["positions_latlon"] = given
        out.update({k: v for k, v in sc.closed_loop.items()})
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
        parts = key.split(".")
        for n in range(len(parts), 0, -1):  # "start.lat" is named by the option for "start"
            if ".".join(parts[:n]) in self.labels:
                raise ScenarioError(f"{self.labels['.'.join(parts[:n])]}{msg[len(head):]}")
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

    def vector(self, value, name, n, *, bound: float | None = None, lo=None, hi=None,
               form: str = "") -> tuple:
        """n finite numbers; ``bound``: each at most that in size; ``lo``/``hi``: each in
        that range; ``form``: how the list is named in errors ("[r, g, b]")."""
        if not isinstance(value, (list, tuple)) or len(value) != n:
            self.fail(f"{name} must be {form or f'a list of {n} numbers'}, "
                      f"got {self._show(value)}")
        if bound is not None:
            lo, hi = -bound, bound
        return tuple(self.number(v, f"{name}[{i}]", lo=lo, hi=hi)
                     for i, v in enumerate(value))

    def check(self, spec: "Spec", value, name):
        """``value`` checked as ``spec`` says (one key of the validator's tables)."""
        if value is None and spec.nullable:
            return None
        kind = spec.kind
        if kind == "number":
            return self.number(value, name, positive=spec.positive, nonneg=spec.nonneg,
                               lo=spec.lo, hi=spec.hi, unit=spec.unit)
        if kind == "integer":
            return self.integer(value, name, lo=spec.lo, hi=spec.hi)
        if kind == "boolean":
            return self.boolean(value, name)
        if kind == "string":
            if not isinstance(value, str) or not value:
                self.fail(f"{name} must be a non-empty string, got {self._show(value)}")
            return value
        if kind == "choice":
            if not isinstance(value, str) or value not in spec.choices:
                self.fail(f"{name} must be {' or '.join(json.dumps(c) for c in spec.choices)}"
                          f", got {self._show(value)}")
            return value
        if kind == "vector":
            return self.vector(value, name, spec.n, lo=spec.lo, hi=spec.hi, form=spec.form)
        if kind == "integers":
            if not isinstance(value, (list, tuple)) or len(value) != spec.n:
                self.fail(f"{name} must be {spec.form or f'a list of {spec.n} integers'}, "
                          f"got {self._show(value)}")
            return tuple(self.integer(v, f"{name}[{i}]", lo=spec.lo, hi=spec.hi)
                         for i, v in enumerate(value))
        if kind == "speed":
            return self.speed(value, name)
        if kind == "range":
            lo, hi = self.range_pair(value, name, integer=spec.integer, hi=spec.hi)
            if spec.positive and lo <= 0:
                self.fail(f"{name} must be > 0, got {lo:g}")
            return (lo, hi)
        raise ValueError(f"unknown spec kind {kind!r}")  # pragma: no cover - a table bug

    def section(self, value, name, specs: dict, *, extra=()) -> dict:
        """An object whose keys are ``specs`` (and ``extra``, left to the caller): every
        required key present, every given key checked. Returns {key: checked value} for
        the given keys of ``specs``."""
        self.table(value, name, (*specs, *extra))
        for key, spec in specs.items():
            if spec.required and key not in value:
                self.fail(f"{name}.{key} is missing")
        return {key: self.check(specs[key], v, f"{name}.{key}") for key, v in value.items()
                if key in specs}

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

    Positions given as latitude/longitude (``{"lat", "lon", "depth"}`` for the start and
    goals, ``"lat"``/``"lon"`` instead of ``"x"``/``"y"`` for obstacles and vortices) stay
    :class:`GeoPoint` objects here: the chart is not loaded yet. :func:`resolve_scenario`
    and :func:`build_world` put them on the chart (:func:`resolve_positions`).
    """
    cli = dict(cli or {})
    ck = _Checker(source, cli)
    ck.table(data, "scenario", TOP_KEYS)
    base_dir = Path(base_dir)

    chart = None
    if "chart" in data:
        if isinstance(data["chart"], dict) and "image" not in data["chart"]:
            ck.fail("chart.image is missing (path of the chart image, relative to the "
                    "scenario file)")
        ch = ck.section(data["chart"], "chart", CHART_SPEC)
        image = Path(ch["image"])
        if not image.is_absolute():
            image = base_dir / image
        chart = ChartSpec(image=image, meters_per_pixel=ch.get("meters_per_pixel"),
                          n_clusters=ch.get("n_clusters"), water_color=ch.get("water_color"),
                          water_pixel=ch.get("water_pixel"),
                          seed=ch.get("seed", CHART_SPEC["seed"].default))

    if "start" not in data:
        ck.fail("start is missing (a list [x, y, z] in NED metres, or {\"lat\", \"lon\", "
                "\"depth\"})")
    start = _parse_position(ck, data["start"], "start")
    if "goal" in data and "goals" in data:
        ck.fail("give either goal or goals, not both")
    if "goal" in data:
        goals = (_parse_position(ck, data["goal"], "goal"),)
    elif "goals" in data:
        gl = data["goals"]
        if not isinstance(gl, list) or not gl:
            ck.fail(f"goals must be a non-empty list of [x, y, z], got {ck._show(gl)}")
        if len(gl) > LIMITS["goals"]:
            ck.fail(f"goals: {len(gl)} goals, at most {LIMITS['goals']} (limit)")
        goals = tuple(_parse_position(ck, g, f"goals[{i}]") for i, g in enumerate(gl))
    else:
        ck.fail("goal is missing (a list [x, y, z] in NED metres, or goals: a list of them)")

    vehicle = _parse_vehicle(ck, data.get("vehicle", {}))
    weights = _parse_weights(ck, data.get("weights", {}))
    planner = _parse_planner(ck, data.get("planner", {}))
    vortices, uniform, rand_cur, cur_file = _parse_current(ck, data.get("current", {}),
                                                           base_dir)
    depart = _parse_depart(ck, data["depart"]) if "depart" in data else None
    bathymetry = (_parse_bathymetry(ck, data["bathymetry"], base_dir)
                  if "bathymetry" in data else None)
    obs = _parse_obstacles(ck, data.get("obstacles", []))
    name = data.get("name", "")
    if not isinstance(name, str):
        ck.fail(f"name must be a string, got {ck._show(name)}")
    given = _parse_positions_latlon(ck, data.get("positions_latlon", {}))
    closed = {}
    for key in CLOSED_LOOP_KEYS:
        if key in data:
            value = data[key]
            if not (isinstance(value, dict) or (key == "replan" and isinstance(value, bool))):
                ck.fail(f"{key} must be an object {{...}}"
                        + (" (or true/false)" if key == "replan" else "")
                        + f", got {ck._show(value)} (docs/closed_loop.md)")
            closed[key] = value
    if not any(isinstance(p, GeoPoint) for p in (start, *goals)):
        _check_search_work(ck, planner, vehicle, start, goals)  # else once they are placed
    return Scenario(source=source, chart=chart, start=start, goals=goals, vehicle=vehicle,
                    weights=weights, planner=planner, vortices=vortices,
                    current_uniform=uniform, current_random=rand_cur, current_file=cur_file,
                    depart=depart, bathymetry=bathymetry, name=name, cli=cli,
                    positions_latlon=given, closed_loop=closed, **obs)


def _parse_position(ck: _Checker, value, name):
    """A start or goal: [x, y, z] (NED metres) or {"lat", "lon", "depth"} (a GeoPoint)."""
    if isinstance(value, dict):
        p = ck.section(value, name, POSITION_SPEC)
        return GeoPoint(p["lat"], p["lon"], name, depth=p["depth"])
    if not isinstance(value, (list, tuple)):
        ck.fail(f"{name} must be a list of 3 numbers [x, y, z] or {{\"lat\", \"lon\", "
                f"\"depth\"}}, got {ck._show(value)}")
    return ck.vector(value, name, 3)


def _centre(ck: _Checker, item: dict, name: str):
    """(x, y) of an obstacle or vortex, or (lat, lon) when it is placed by latitude and
    longitude: (values, is_latlon)."""
    latlon = "lat" in item or "lon" in item
    if latlon and ("x" in item or "y" in item):
        ck.fail(f"{name}: give x, y (NED metres) or lat, lon (degrees), not both")
    keys = ("lat", "lon") if latlon else ("x", "y")
    for key in keys:
        if key not in item:
            ck.fail(f"{name}.{key} is missing")
    if latlon:
        return (ck.check(LATLON_SPEC["lat"], item["lat"], f"{name}.lat"),
                ck.check(LATLON_SPEC["lon"], item["lon"], f"{name}.lon")), True
    return (ck.number(item["x"], f"{name}.x"), ck.number(item["y"], f"{name}.y")), False


def _place(ck: _Checker, item: dict, name: str, specs: dict, make):
    """Check an obstacle or vortex against its table (x, y or lat, lon), then build it with
    ``make(x, y, **the other keys)``, or a GeoPoint that builds it once placed."""
    rest = {k: v for k, v in specs.items() if k not in ("x", "y")}
    ck.table(item, name, (*specs, *LATLON_SPEC))
    (a, b), latlon = _centre(ck, item, name)
    kw = ck.section({k: v for k, v in item.items() if k in rest}, name, rest)
    for key, spec in rest.items():
        kw.setdefault(key, spec.default)
    kw.pop("type", None)
    if latlon:
        return GeoPoint(a, b, name, make=partial(make, **kw))
    return make(a, b, **kw)


# vehicle key -> (lo, hi) in the scenario's units (kept for callers; VEHICLE_SPEC rules)
_VEHICLE_BOUNDS = {k: (s.lo, s.hi) for k, s in VEHICLE_SPEC.items()}
_VEHICLE_UNITS = {k: s.unit for k, s in VEHICLE_SPEC.items()}


def _parse_vehicle(ck: _Checker, v) -> Vehicle:
    given = ck.section(v, "vehicle", VEHICLE_SPEC)
    kw = {VEHICLE_KEYS[key][0]: val * VEHICLE_KEYS[key][1] for key, val in given.items()}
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
    return PenaltyWeights(**ck.section(w, "weights", WEIGHTS_SPEC))


def planner_spec() -> dict:
    """PLANNER_SPEC, plus any PlannerSettings field added later (checked by its default's
    type)."""
    specs = dict(PLANNER_SPEC)
    for f in fields(PlannerSettings):
        if f.name not in specs:
            default = getattr(PlannerSettings(), f.name)
            kind = ("boolean" if isinstance(default, bool) else
                    "integer" if isinstance(default, int) else
                    "number" if isinstance(default, float) else None)
            specs[f.name] = Spec(kind or "any", f"planner setting {f.name}", default=default)
    return specs


def _parse_planner(ck: _Checker, p) -> PlannerSettings:
    specs = planner_spec()
    ck.table(p, "planner", tuple(specs))
    kw = {}
    for key, val in p.items():
        name, spec = f"planner.{key}", specs[key]
        if key == "F":
            if isinstance(val, (int, float)) and not isinstance(val, bool):
                val = [val, val]
            lo, hi = ck.range_pair(val, name)
            if hi > spec.hi:
                ck.fail(f"{name} must lie in [{spec.lo:g}, {spec.hi:g}], got "
                        f"{ck._show(list(val))}")
            kw[key] = (lo, hi)
        elif spec.kind == "any":
            kw[key] = val
        else:
            kw[key] = ck.check(spec, val, name)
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


def _parse_depart(ck: _Checker, value) -> str:
    """The departure: an ISO 8601 time (UTC; an offset is converted) -> "...Z"."""
    from engine.utc import format_utc, parse_utc

    if not isinstance(value, str):
        ck.fail(f"depart must be an ISO 8601 UTC time such as \"2026-12-16T06:00:00Z\", got "
                f"{ck._show(value)}")
    try:
        return format_utc(parse_utc(value))
    except InputError:
        ck.fail(f"depart {value!r} is not an ISO 8601 UTC time (e.g. 2026-12-16T06:00:00Z)")


def _file_path(ck: _Checker, value, key: str, what: str, base_dir) -> Path:
    """A data file named in the scenario: a non-empty string, relative to the scenario
    file's folder unless absolute (``ck.fail`` names ``key`` and ``what`` otherwise)."""
    if not isinstance(value, str) or not value.strip():
        ck.fail(f"{key} must be the path of {what}, got {ck._show(value)}")
    path = Path(value)
    return path if path.is_absolute() else Path(base_dir) / path


def _parse_bathymetry(ck: _Checker, b, base_dir) -> dict:
    """The "bathymetry" section (issue 12, docs/scenario.md): {"file": PATH (relative to
    the scenario file), "variable": NAME, "positive": "up" | "down"}."""
    if not isinstance(b, dict):
        ck.fail(f"bathymetry must be an object {{\"file\": PATH}} (a GEBCO-style NetCDF or "
                f"a GeoTIFF seafloor), got {ck._show(b)}")
    ck.table(b, "bathymetry", ("file", "variable", "positive"))
    path = _file_path(ck, b.get("file"), "bathymetry.file", "a seafloor file (GEBCO-style "
                      "NetCDF or GeoTIFF, relative to the scenario file)", base_dir)
    variable = b.get("variable")
    if variable is not None and (not isinstance(variable, str) or not variable):
        ck.fail(f"bathymetry.variable must be the file's variable name, got "
                f"{ck._show(variable)}")
    positive = b.get("positive")
    if positive is not None and positive not in ("up", "down"):
        ck.fail(f"bathymetry.positive must be \"up\" (elevations, negative below sea "
                f"level) or \"down\" (depths), got {ck._show(positive)}")
    return {"file": path, "variable": variable, "positive": positive}


def _parse_current_file(ck: _Checker, c, base_dir) -> dict:
    """The forecast-file form of the current section (issue 12, docs/scenario.md)."""
    path = _file_path(ck, c["file"], "current.file", "a NetCDF forecast (relative to the "
                      "scenario file)", base_dir)
    variables = c.get("variables")
    if variables is not None:
        if (not isinstance(variables, dict) or set(variables) != {"east", "north"}
                or not all(isinstance(v, str) and v for v in variables.values())):
            ck.fail(f"current.variables must be {{\"east\": NAME, \"north\": NAME}} (the "
                    f"file's eastward and northward velocity), got {ck._show(variables)}")
        variables = {"east": variables["east"], "north": variables["north"]}
    depth = c.get("depth", "path")
    if depth != "path":
        if isinstance(depth, bool) or not isinstance(depth, (int, float)):
            ck.fail(f"current.depth must be \"path\" (the vehicle's depth along the path) or "
                    f"a depth in metres, got {ck._show(depth)}")
        depth = ck.number(depth, "current.depth", nonneg=True, hi=LIMITS["depth_m"])
    return {"file": path, "variables": variables, "depth": depth}


def _parse_current(ck: _Checker, c, base_dir="."):
    ck.table(c, "current", ("vortices", "random", "uniform", "generated_from", "file",
                            "variables", "depth"))
    given = [k for k in ("vortices", "random", "uniform", "file") if k in c]
    if len(given) > 1:
        ck.fail(f"current: give one of vortices, random, uniform or file, not "
                f"{' and '.join(given)}")
    for key in ("variables", "depth"):
        if key in c and "file" not in c:
            ck.fail(f"current.{key} belongs with current.file (a forecast file)")
    vortices, uniform, rand, cur_file = (), None, None, None
    if "file" in c:
        cur_file = _parse_current_file(ck, c, base_dir)
    elif "vortices" in c:
        vl = c["vortices"]
        if not isinstance(vl, list):
            ck.fail(f"current.vortices must be a list of {{x, y, strength, radius}}, "
                    f"got {ck._show(vl)}")
        if len(vl) > LIMITS["vortices"]:
            ck.fail(f"current.vortices: {len(vl)} vortices, at most {LIMITS['vortices']} "
                    f"(limit)")
        vortices = tuple(_place(ck, v, f"current.vortices[{i}]", VORTEX_SPEC, LambVortex)
                         for i, v in enumerate(vl))
    elif "uniform" in c:
        uniform = ck.speed(c["uniform"], "current.uniform")
    elif "random" in c:
        rand = RANDOM_CURRENT_DEFAULTS | ck.section(c["random"], "current.random",
                                                    CURRENT_RANDOM_SPEC)
        rand["radius_fraction"] = list(rand["radius_fraction"])
    return vortices, uniform, rand, cur_file


def _parse_obstacles(ck: _Checker, o) -> dict:
    settings = {}
    items = []
    rand = None
    if isinstance(o, dict):
        given = ck.section(o, "obstacles", OBSTACLES_SPEC,
                           extra=("items", "random", "generated_from"))
        items = o.get("items", [])
        for key, attr in (("k_sigma", "k_sigma"), ("dt_s", "obstacle_dt_s"),
                          ("horizon_s", "horizon_s"),
                          ("growth_per_current", "growth_per_current")):
            if given.get(key) is not None:
                settings[attr] = given[key]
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
    static, moving = [], []
    for i, ob in enumerate(items):
        nm = f"{prefix}[{i}]"
        if not isinstance(ob, dict):
            ck.fail(f"{nm} must be an object {{type, x, y, radius, ...}}, got {ck._show(ob)}")
        kind = ob.get("type", "static")
        if kind == "static":
            static.append(_place(ck, ob, nm, STATIC_SPEC, StaticObstacle))
        elif kind == "moving":
            moving.append(_place(ck, ob, nm, MOVING_SPEC, MovingObstacle))
        else:
            ck.fail(f"{nm}.type must be \"static\" or \"moving\", got {ck._show(kind)}")
    n_random = 0 if rand is None else rand["count"][1]
    if len(items) + n_random > LIMITS["obstacles"]:
        ck.fail(f"obstacles: {len(items)} items + up to {n_random} random, more than "
                f"{LIMITS['obstacles']} obstacles (limit)")
    return {"static": tuple(static), "moving": tuple(moving), "obstacles_random": rand,
            **settings}


def _parse_random_obstacles(ck: _Checker, r) -> dict:
    out = RANDOM_OBSTACLE_DEFAULTS | ck.section(r, "obstacles.random", RANDOM_OBSTACLE_SPEC)
    for key in ("count", "radius", "speed"):
        out[key] = list(out[key])
    return out


def _parse_positions_latlon(ck: _Checker, given) -> dict:
    """The informational "positions_latlon" section an earlier run wrote: field ->
    {"lat", "lon"[, "depth"]}."""
    if not isinstance(given, dict):
        ck.fail(f"positions_latlon must be an object {{field: {{lat, lon}}}}, got "
                f"{ck._show(given)}")
    out = {}
    for key, ll in given.items():
        name = f"positions_latlon.{key}"
        specs = {**LATLON_SPEC, "depth": replace(POSITION_SPEC["depth"], required=False)}
        out[str(key)] = ck.section(ll, name, specs)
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


# --- positions given as latitude/longitude ----------------------------------------------
def chart_latlon_box(grid) -> tuple[float, float, float, float]:
    """(lat_min, lat_max, lon_min, lon_max) in degrees of a georeferenced chart's outline
    (its edges sampled, so a projected chart's curved meridians are included)."""
    xm, ym = grid.extent_m
    s = np.linspace(0.0, 1.0, 65)
    zero, one = np.zeros_like(s), np.ones_like(s)
    edge = np.concatenate([np.stack([s * xm, zero], -1), np.stack([s * xm, one * ym], -1),
                           np.stack([zero, s * ym], -1), np.stack([one * xm, s * ym], -1)])
    ll = np.asarray(grid.xy_to_latlon(edge), float)
    return (float(ll[:, 0].min()), float(ll[:, 0].max()), float(ll[:, 1].min()),
            float(ll[:, 1].max()))


def latlon_to_chart(grid, lat: float, lon: float, what: str) -> tuple[float, float]:
    """WGS-84 (lat, lon) -> NED (x, y) on the chart, or a one-line ScenarioError naming
    ``what`` when the chart has no georeference or the position is off the chart (the
    message gives the chart's lat/lon box)."""
    if getattr(grid, "georef", None) is None:
        raise ScenarioError(f"{what} is given as latitude/longitude, but the chart is not "
                            f"georeferenced (no world file, .prj or GeoTIFF tags give its "
                            f"latitude/longitude): give the position in NED metres from "
                            f"the chart's SW corner instead")
    try:
        xy = np.asarray(grid.latlon_to_xy(np.array([lat, lon], float)), float)
    except Exception:  # noqa: BLE001 - pyproj refuses a point far outside its projection
        xy = np.array([np.nan, np.nan])
    if not (np.all(np.isfinite(xy)) and bool(grid.contains(xy))):
        la0, la1, lo0, lo1 = chart_latlon_box(grid)
        raise ScenarioError(f"{what} (lat {lat:.6f}, lon {lon:.6f}) is off the chart, which "
                            f"covers lat {la0:.6f} to {la1:.6f}, lon {lo0:.6f} to {lo1:.6f}")
    return float(xy[0]), float(xy[1])


def resolve_positions(scenario: Scenario, grid) -> Scenario:
    """The scenario with every latitude/longitude position put on the chart: NED metres
    through the chart's own georeference (``grid.latlon_to_xy``: its affine, its CRS,
    pyproj), the lat/lon given kept in ``Scenario.latlon``. The scenario itself when it has
    none. Idempotent.

    Raises:
        ScenarioError: a lat/lon position on a chart without georeference, or off the
            chart (the message names the field, or the option, and the chart's lat/lon
            box); the search work beyond the limit once the goals' distances are known.
    """
    if not scenario.pending_latlon:
        return scenario
    start_label, goal_labels = endpoint_labels(scenario)
    latlon = dict(scenario.latlon)

    def place(p, key, label):
        if not isinstance(p, GeoPoint):
            return p
        x, y = latlon_to_chart(grid, p.lat, p.lon, label)
        latlon[key] = p.given()
        log.debug("%s: lat %.9f, lon %.9f -> x %.3f m, y %.3f m", label, p.lat, p.lon, x, y)
        return p.at(x, y)

    start = place(scenario.start, ("start",), start_label)
    goals = tuple(place(g, ("goals", i), goal_labels[i]) for i, g in enumerate(scenario.goals))
    parts = {}
    for attr in ("static", "moving", "vortices"):
        parts[attr] = tuple(
            place(p, (attr, k), scenario.where(p.field) if isinstance(p, GeoPoint) else "")
            for k, p in enumerate(getattr(scenario, attr)))
    _check_search_work(_Checker(scenario.source, scenario.cli), scenario.planner,
                       scenario.vehicle, start, goals)
    return replace(scenario, start=start, goals=goals, latlon=latlon, **parts)


def resolve_scenario(scenario: Scenario, grid) -> ResolvedScenario:
    """Draw the scenario's random vortices and obstacles (from their own seeds).

    Positions given as latitude/longitude are put on the chart first
    (:func:`resolve_positions`): the result's ``scenario`` is in NED metres throughout.

    Raises:
        ScenarioError: the chart or the vortices are beyond :data:`LIMITS`; a lat/lon
            position off the chart or on a chart without georeference.
    """
    check_grid_budget(scenario, grid)
    scenario = resolve_positions(scenario, grid)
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


def forecast_current(scenario: Scenario, grid) -> tuple:
    """The scenario's forecast file read onto the chart (``ocean.read_forecast``): (the
    ``CurrentField``, varying in time and depth, the forecast's metadata for path.json
    with the scenario's depth choice). Raises ``ocean.DataFileError`` (one line) for a
    file that cannot be used."""
    from ocean.forecast import read_forecast  # lazy: xarray is heavy

    cf = scenario.current_file
    fc = read_forecast(cf["file"], grid, cf["variables"], scenario.depart)
    meta = fc.metadata()
    meta["depth"] = cf["depth"]
    field = fc.to_field(None if cf["depth"] == "path" else cf["depth"])
    return field, meta


def scenario_seafloor(scenario: Scenario, grid) -> tuple:
    """The scenario's bathymetry read onto the chart (``ocean.read_bathymetry``): (the
    ``engine.seafloor.DepthLimitField``, the grid with the cells too shallow for any
    allowed depth made land). Raises ``ocean.DataFileError`` (one line) for a file that
    cannot be used, ScenarioError where the seafloor leaves no water."""
    from engine.seafloor import grid_with_shallows_as_land, seafloor_limits
    from ocean.bathymetry import read_bathymetry  # lazy: xarray is heavy

    b = scenario.bathymetry
    veh = scenario.vehicle
    bathy = read_bathymetry(b["file"], grid, b["variable"], b["positive"])
    source = {"file": str(Path(b["file"]).resolve()), "variable": bathy.variable,
              "positive": bathy.positive, "bottom_clearance_m": veh.bottom_clearance_m,
              "n_missing": bathy.n_missing, "layout": bathy.layout}
    floor, closed = seafloor_limits(bathy.cell_min_m, grid.meters_per_pixel,
                                    veh.depth_min_m, veh.depth_max_m,
                                    veh.bottom_clearance_m, source)
    new = grid_with_shallows_as_land(grid, closed)
    water = bathy.cell_min_m[grid.free]
    floor.source.update({  # what path.json records (engine.documents)
        "cells_closed": int((closed & grid.free).sum()),
        "seafloor_range_m": [round(float(water.min(initial=0.0)), 3),
                             round(float(water.max(initial=0.0)), 3)]})
    if not new.free.any():
        raise ScenarioError(f"{scenario.where('bathymetry')}: the seafloor leaves no water "
                            f"deep enough for vehicle.depth_min {veh.depth_min_m:g} m + "
                            f"vehicle.bottom_clearance {veh.bottom_clearance_m:g} m")
    return floor, new


def check_seafloor_endpoints(floor, start, goals, labels, vehicle) -> None:
    """A start or goal deeper than the seafloor's limit where it lies (the limit every
    backend uses, ``DepthLimitField.at``), or in a cell the seafloor closes, is bad input:
    ScenarioError naming it."""
    s_label, g_labels = labels
    for p, label in ((start, s_label), *zip(goals, g_labels)):
        p = np.asarray(p, dtype=float)
        lim = float(floor.at(p[:2]))
        if p[2] > lim + 1e-9:
            r, c = (int(v) for v in floor.cell_rc(p[:2]))
            sea = float(floor.seafloor_m[r, c])
            shown = "[" + ", ".join(f"{v:g}" for v in p) + "]"
            if sea - floor.bottom_clearance_m < vehicle.depth_min_m:
                raise ScenarioError(
                    f"{label} {shown} is over a seafloor of {sea:.1f} m (pixel row {r}, col "
                    f"{c}), too shallow for vehicle.depth_min {vehicle.depth_min_m:g} m + "
                    f"vehicle.bottom_clearance {floor.bottom_clearance_m:g} m")
            raise ScenarioError(
                f"{label} {shown} has depth z = {p[2]:g}, below the seafloor's limit there, "
                f"{lim:.1f} m (seafloor {sea:.1f} m - vehicle.bottom_clearance "
                f"{floor.bottom_clearance_m:g} m, the shallowest nearby): give a shallower "
                f"depth")


def _check_current_speed(scenario: Scenario, current, grid, block_cells: int = 65536
                         ) -> None:
    _, _, ut, vt = current.table
    # the largest node speed over every time and depth, a block of rows at a time (a
    # maximum is exact whatever the grouping); where it is over the limit the first node
    # that reaches it is found on the whole table, as before
    rows = max(1, block_cells // max(ut.shape[0] * ut.shape[1] * ut.shape[3], 1))
    top = max(float(np.hypot(ut[:, :, s:s + rows], vt[:, :, s:s + rows]).max())
              for s in range(0, ut.shape[2], rows))
    if top > LIMITS["speed_mps"]:
        speed = np.hypot(ut, vt).max(axis=(0, 1))
        k = int(np.argmax(speed))
        top = float(speed.flat[k])
        i, j = np.unravel_index(k, speed.shape)
        x = current.x0 + current.dx * i
        y = current.y0 + current.dy * j
        raise ScenarioError(
            f"{scenario.where('current')}: the current reaches {top:.3g} m/s at x={x:.0f}, "
            f"y={y:.0f}, faster than the {LIMITS['speed_mps']:g} m/s limit (check the "
            f"vortices' strengths and radii)")


def _slowest_water_current(current, grid, block_cells: int = 65536) -> float | None:
    """The least current speed (m/s) sampled at the centres of the chart's water cells
    (``current.sample`` at t = 0, the top layer), or None without water: the rows are
    taken a block at a time (the temporaries stay small), each cell's speed the same
    arithmetic as one pass, and a minimum is exact whatever the grouping."""
    free = grid.free
    rows = max(1, block_cells // max(free.shape[1], 1))
    slowest = None
    for s in range(0, free.shape[0], rows):
        rc = np.argwhere(free[s:s + rows])
        if not rc.size:
            continue
        rc[:, 0] += s
        speed = np.hypot(*current.sample(grid.rc_to_xy(rc)).T)
        low = speed.min()
        slowest = low if slowest is None else min(slowest, low)
    return None if slowest is None else float(slowest)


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


def scenario_grid(scenario: Scenario):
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
        scenario: a parsed scenario (lat/lon positions are put on the chart here).
        grid: an ``OccupancyGrid`` to use instead of loading ``scenario.chart``.
        resolved: the scenario's drawn random content (default: drawn here); its
            ``scenario`` (positions in NED) is the one used.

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
        grid = scenario_grid(scenario)
    check_grid_budget(scenario, grid)
    scenario = resolved.scenario if resolved is not None else resolve_positions(scenario, grid)
    labels = endpoint_labels(scenario)
    # the chart, land and depth now (cheap); the obstacles once their table exists
    check_endpoints(SimpleNamespace(grid=grid, vehicle=scenario.vehicle, obstacles=None),
                    scenario.start, scenario.goals, labels=labels, error=ScenarioError)
    if resolved is None:
        resolved = resolve_scenario(scenario, grid)
    V = scenario.vehicle.speed_mps
    forecast = None
    if scenario.current_file is not None:
        current, forecast = forecast_current(scenario, grid)
    elif scenario.current_uniform is not None:
        current = CurrentField.uniform(*scenario.current_uniform, grid)
    elif resolved.vortices:
        current = CurrentField.from_vortices(resolved.vortices, grid)
    else:
        current = CurrentField.zeros(grid)
    _check_current_speed(scenario, current, grid)
    seafloor = None
    if scenario.bathymetry is not None:
        seafloor, grid = scenario_seafloor(scenario, grid)
        check_seafloor_endpoints(seafloor, scenario.start, scenario.goals, labels,
                                 scenario.vehicle)
    slowest = _slowest_water_current(current, grid)
    if slowest is not None and slowest >= V:
        raise ScenarioError(
            f"{scenario.source}: the current (at least {slowest:.3g} m/s over all "
            f"the water) is not slower than vehicle.speed {V:g} m/s anywhere: no path can "
            f"be flown")
    xm, ym = grid.extent_m
    horizon = scenario.horizon_s if scenario.horizon_s is not None else 4.0 * (xm + ym) / V
    _check_obstacle_budget(scenario, len(resolved.static) + len(resolved.moving), horizon)
    tracks = build_tracks(resolved.static, resolved.moving, current, horizon,
                          dt_s=scenario.obstacle_dt_s, k_sigma=scenario.k_sigma,
                          growth_per_current=scenario.growth_per_current)
    world = World(grid=grid, current=current, obstacles=tracks, vehicle=scenario.vehicle,
                  weights=scenario.weights, forecast=forecast, depart=(
                      forecast["depart"] if forecast is not None else scenario.depart),
                  seafloor=seafloor)
    check_endpoints(world, scenario.start, scenario.goals, labels=labels, error=ScenarioError)
    return world


def endpoint_labels(scenario: Scenario) -> tuple:
    """How messages name the start and the goals ("<file>: start", "--goal 2", ...)."""
    n = len(scenario.goals)
    start = scenario.where("start")
    goal_field = "goals" if "goals" in scenario.cli else ("goal" if n == 1 else "goals")
    if any(f"goals[{i}]" in scenario.cli for i in range(n)):  # --goal and --goal-latlon
        goals = [f"{scenario.cli.get(f'goals[{i}]', scenario.cli.get('goals'))} (goal {i + 1})"
                 for i in range(n)]
    elif goal_field in scenario.cli:
        opt = scenario.cli[goal_field]
        goals = [opt if n == 1 else f"{opt} {i + 1}" for i in range(n)]
    else:
        goals = [f"{scenario.source}: " + ("goal" if n == 1 else f"goal {i + 1}")
                 for i in range(n)]

    def given(label, key):  # a position given as lat/lon is named by it too
        ll = scenario.latlon.get(key)
        return label if ll is None else f"{label} (lat {ll['lat']:.6f}, lon {ll['lon']:.6f})"

    return (given(start, ("start",)),
            [given(g, ("goals", i)) for i, g in enumerate(goals)])
