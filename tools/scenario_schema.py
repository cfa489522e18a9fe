"""Write docs/scenario.schema.json: a JSON Schema (draft 2020-12) of scenario files.

It is generated, never edited by hand: every key, type, range and default comes from the
validator's own tables (``engine.scenario``'s ``*_SPEC`` tables and ``LIMITS``, and
``sim.config``'s rules and dataclass defaults for the closed-loop sections), so an editor
or a CI job that checks scenario files with it agrees with ``engine.scenario.parse_scenario``
on everything a schema can say. What it cannot say (cross-field rules such as surge_min <=
surge_max, a current's or an obstacle velocity's magnitude, the chart's size, the search
work, a position on land) is left to the validator, and the schema's description says so.

    python tools/scenario_schema.py           # write docs/scenario.schema.json
    python tools/scenario_schema.py --check   # exit 1 if that file is out of date
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import fields

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from engine import scenario as sc  # noqa: E402

SCHEMA_PATH = os.path.join(ROOT, "docs", "scenario.schema.json")
DRAFT = "https://json-schema.org/draft/2020-12/schema"


def _jsonable(value):
    return list(value) if isinstance(value, tuple) else value


def _number(spec, integer: bool = False) -> dict:
    out: dict = {"type": "integer" if integer else "number"}
    if spec.positive:
        out["exclusiveMinimum"] = 0
    if spec.nonneg:
        out["minimum"] = 0
    if spec.lo is not None:
        out["minimum"] = max(spec.lo, out.get("minimum", spec.lo))
    if spec.hi is not None:
        out["maximum"] = spec.hi
    return out


def _pair(item: dict, n: int) -> dict:
    return {"type": "array", "items": item, "minItems": n, "maxItems": n}


def spec_schema(spec) -> dict:
    """The JSON Schema of one :class:`engine.scenario.Spec`."""
    kind = spec.kind
    if kind == "number":
        out = _number(spec)
    elif kind == "integer":
        out = _number(spec, integer=True)
    elif kind == "boolean":
        out = {"type": "boolean"}
    elif kind == "string":
        out = {"type": "string", "minLength": 1}
    elif kind == "choice":
        out = {"enum": list(spec.choices)}
    elif kind == "vector":
        out = _pair(_number(spec), spec.n)
    elif kind == "integers":
        out = _pair(_number(spec, integer=True), spec.n)
    elif kind == "speed":
        v = sc.LIMITS["speed_mps"]
        out = _pair({"type": "number", "minimum": -v, "maximum": v}, 2)
        out["description"] = f"[north, east] m/s, at most {v:g} m/s in magnitude"
    elif kind == "range":
        one = _number(spec, integer=spec.integer)
        one["minimum"] = max(0, one.get("minimum", 0))  # ranges are never negative
        out = {"oneOf": [one, _pair(one, 2)]}
    elif kind == "any":
        out = {}
    else:  # pragma: no cover - a new kind needs a line here
        raise ValueError(f"no schema for spec kind {kind!r}")
    doc = spec.doc + (f" ({spec.unit})" if spec.unit and spec.unit not in spec.doc else "")
    if doc:
        out["description"] = doc + ("; " + out["description"] if "description" in out else "")
    if spec.nullable:
        out = {"anyOf": [out, {"type": "null"}], "description": out.pop("description", doc)}
    if spec.default is not None:
        out["default"] = _jsonable(spec.default)
    return out


def table_schema(specs: dict, *, extra: dict | None = None, required=None) -> dict:
    """An object with exactly the keys of ``specs`` (and ``extra``: name -> schema)."""
    props = {k: spec_schema(s) for k, s in specs.items()}
    props.update(extra or {})
    req = [k for k, s in specs.items() if s.required] if required is None else list(required)
    out = {"type": "object", "properties": props, "additionalProperties": False}
    if req:
        out["required"] = req
    return out


def placed_schema(specs: dict) -> dict:
    """An obstacle or vortex: its table, centred by x, y or by lat, lon (one of the two)."""
    rest = {k: s for k, s in specs.items() if k not in ("x", "y")}
    out = table_schema({**specs, **sc.LATLON_SPEC},
                       required=[k for k, s in rest.items() if s.required])
    out["oneOf"] = [{"required": ["x", "y"]}, {"required": ["lat", "lon"]}]
    return out


def position_schema(name: str) -> dict:
    return {"description": f"{name}: [x, y, z] NED metres from the chart's SW corner (x north, "
                           f"y east, z depth), or {{lat, lon, depth}} (WGS-84 degrees, m; "
                           f"needs a georeferenced chart)",
            "oneOf": [_pair({"type": "number"}, 3), table_schema(sc.POSITION_SPEC)]}


def closed_loop_schemas() -> dict:
    """The closed-loop sections, from sim.config's rules and its dataclasses' defaults."""
    from sim import config

    out = {}
    for name in config.SECTIONS:
        cls = config._CLASSES[name]
        defaults = {f.name: getattr(cls(), f.name) for f in fields(cls)}
        props = {}
        for key, rule in config._RULES[name].items():
            if rule == config._NONNEG:
                s = {"type": "number", "minimum": 0}
            elif rule == config._POS:
                s = {"type": "number", "exclusiveMinimum": 0}
            elif rule == "bool":
                s = {"type": "boolean"}
            elif rule == "vector2":
                s = _pair({"type": "number"}, 2)
            elif rule[0] == "int":
                s = {"type": "integer", "minimum": rule[1]}
            else:  # ("number", lo)
                s = {"type": "number", "minimum": rule[1]}
            s["default"] = _jsonable(defaults[key])
            props[key] = s
        obj = {"type": "object", "properties": props, "additionalProperties": False,
               "description": f"closed loop: {name} (docs/closed_loop.md; the planning "
                              f"command ignores it)"}
        out[name] = {"anyOf": [obj, {"type": "boolean"}], "description": obj["description"]} \
            if name == "replan" else obj
    return out


def scenario_schema() -> dict:
    """The whole schema (a dict, ready for json.dump)."""
    L = sc.LIMITS
    item = {"oneOf": [placed_schema(sc.STATIC_SPEC), placed_schema(sc.MOVING_SPEC)]}
    items = {"type": "array", "items": item, "maxItems": L["obstacles"]}
    current = {
        "type": "object", "additionalProperties": False,
        "description": "one of vortices, random, uniform or file; absent: still water",
        "properties": {
            "file": {"type": "string", "minLength": 1,
                     "description": "a CF NetCDF current forecast (relative to the scenario "
                                    "file; docs/data.md), flown in time and depth"},
            "variables": {"type": "object", "additionalProperties": False,
                          "required": ["east", "north"],
                          "properties": {"east": {"type": "string", "minLength": 1},
                                         "north": {"type": "string", "minLength": 1}},
                          "description": "the file's eastward and northward velocity "
                                         "(default: found by standard_name or common names)"},
            "depth": {"description": "\"path\" (default): the current at the vehicle's depth; "
                                     "a number: that one layer (m)",
                      "oneOf": [{"const": "path"},
                                {"type": "number", "minimum": 0, "maximum": L["depth_m"]}]},
            "vortices": {"type": "array", "items": placed_schema(sc.VORTEX_SPEC),
                         "maxItems": L["vortices"]},
            "random": table_schema(sc.CURRENT_RANDOM_SPEC),
            "uniform": spec_schema(sc.Spec("speed", "the same current everywhere "
                                                    "[u_north, v_east]")),
            "generated_from": {"type": "object",
                               "description": "written by the planner: what random content "
                                              "was drawn from (ignored when read)"},
        },
        "not": {"anyOf": [{"required": ["vortices", "random"]},
                          {"required": ["vortices", "uniform"]},
                          {"required": ["random", "uniform"]},
                          {"required": ["file", "vortices"]},
                          {"required": ["file", "random"]},
                          {"required": ["file", "uniform"]}]},
        "dependentRequired": {"variables": ["file"], "depth": ["file"]},
    }
    obstacles = {"oneOf": [items, table_schema(sc.OBSTACLES_SPEC, extra={
        "items": items, "random": table_schema(sc.RANDOM_OBSTACLE_SPEC),
        "generated_from": {"type": "object", "description": "written by the planner "
                                                            "(ignored when read)"}})]}
    latlon_given = table_schema({**sc.LATLON_SPEC,
                                 "depth": sc.Spec("number", "depth, m")})
    props = {
        "name": {"type": "string", "description": "free text"},
        "description": {"type": "string", "description": "free text"},
        "chart": table_schema(sc.CHART_SPEC),
        "start": position_schema("the start"),
        "goal": position_schema("the destination"),
        "goals": {"type": "array", "items": position_schema("a destination"), "minItems": 1,
                  "maxItems": L["goals"], "description": "several destinations from one start"},
        "vehicle": table_schema(sc.VEHICLE_SPEC),
        "current": current,
        "obstacles": obstacles,
        "planner": table_schema(sc.planner_spec()),
        "weights": table_schema(sc.WEIGHTS_SPEC),
        "depart": {"type": "string", "minLength": 1,
                   "description": "departure time, ISO 8601 UTC (e.g. 2026-12-16T06:00:00Z; "
                                  "default: the forecast's first time)"},
        "bathymetry": {
            "type": "object", "additionalProperties": False, "required": ["file"],
            "description": "a seafloor (issue 12; docs/data.md): the path keeps "
                           "vehicle.bottom_clearance above it and cells too shallow become "
                           "land",
            "properties": {
                "file": {"type": "string", "minLength": 1,
                         "description": "GEBCO-style NetCDF (elevation in lat/lon) or a "
                                        "lon/lat GeoTIFF, relative to the scenario file"},
                "variable": {"type": "string", "minLength": 1,
                             "description": "the file's variable (default: found by name "
                                            "or standard_name)"},
                "positive": {"enum": ["up", "down"],
                             "description": "'up': elevations (negative below sea level), "
                                            "'down': depths (default: from the file)"}}},
        "positions_latlon": {"type": "object", "additionalProperties": latlon_given,
                             "description": "written by the planner: the lat/lon of positions "
                                            "given that way (informational; the NED values "
                                            "are used)"},
        **closed_loop_schemas(),
    }
    assert set(props) == set(sc.TOP_KEYS), "a top-level key without a schema"
    return {
        "$schema": DRAFT,
        "title": "auv-de-planner scenario",
        "description": (
            "A planning problem for auv-de-planner (docs/scenario.md). Generated by "
            "tools/scenario_schema.py from engine/scenario.py's validator tables: do not edit. "
            "The validator also checks what a schema cannot: surge_min <= surge_max, "
            "depth_min <= depth_max, [min, max] ranges in order, speeds as magnitudes, the "
            "chart's size and extent, the obstacle table and the search work "
            "(docs/scenario.md, Limits), and the start and goals against the chart."),
        "type": "object",
        "properties": props,
        "additionalProperties": False,
        "required": ["start"],
        "oneOf": [{"required": ["goal"]}, {"required": ["goals"]}],
    }


def schema_text() -> str:
    return json.dumps(scenario_schema(), indent=2) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true",
                   help="exit 1 if docs/scenario.schema.json is not what this writes")
    p.add_argument("--out", default=SCHEMA_PATH, help="where to write (default: %(default)s)")
    args = p.parse_args(argv)
    text = schema_text()
    if args.check:
        try:
            with open(args.out, encoding="utf-8") as fh:
                same = fh.read() == text
        except OSError:
            same = False
        if not same:
            print(f"{args.out} is out of date: run python tools/scenario_schema.py",
                  file=sys.stderr)
            return 1
        return 0
    with open(args.out, "w", encoding="utf-8") as fh:
        fh.write(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
