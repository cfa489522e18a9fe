"""docs/scenario.schema.json: generated from the validator's tables, up to date, accepting
every scenario file in the repository and rejecting bad ones as the validator does."""

from __future__ import annotations

import copy
import json
import re
import tomllib
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from engine import scenario as sc
from engine.scenario import ScenarioError, parse_scenario, resolve_scenario
from tools import scenario_schema

ROOT = Path(__file__).resolve().parent.parent
SCHEMA = json.loads((ROOT / "docs" / "scenario.schema.json").read_text())
VALIDATOR = jsonschema.Draft202012Validator(SCHEMA)
BASE = {"start": [2095.0, 305.0, 10.0], "goal": [2245.0, 1605.0, 15.0]}


def _files():
    found = sorted({*ROOT.glob("tools/*.json"), *ROOT.glob("tools/scenarios/*.json"),
                    *ROOT.glob("tests/data/scenarios/*.json"),
                    *ROOT.glob("tests/data/scenarios/*.toml")})
    return [p for p in found if p.name != "scenario.schema.json"]


def _doc_examples():
    """The ```json scenario examples of the README and docs/scenario.md (whole scenarios)."""
    out = []
    for doc in ("README.md", "docs/scenario.md"):
        for block in re.findall(r"```json\n(.*?)```", (ROOT / doc).read_text(), re.S):
            data = json.loads(block) if block.lstrip().startswith("{") else None
            if isinstance(data, dict) and "start" in data:
                out.append((doc, data))
    return out


def test_the_schema_is_a_valid_schema_and_up_to_date():
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    assert scenario_schema.schema_text() == (ROOT / "docs" / "scenario.schema.json").read_text(), \
        "run python tools/scenario_schema.py"
    assert scenario_schema.main(["--check"]) == 0
    assert set(SCHEMA["properties"]) == set(sc.TOP_KEYS)


@pytest.mark.parametrize("path", _files(), ids=lambda p: p.name)
def test_every_scenario_file_in_the_repository_is_valid(path):
    assert path.name in {p.name for p in _files()}
    data = tomllib.loads(path.read_text()) if path.suffix == ".toml" else json.loads(
        path.read_text())
    assert not list(VALIDATOR.iter_errors(data))
    parse_scenario({k: v for k, v in data.items()}, path.parent, source=path.name)


def test_the_documented_examples_and_a_resolved_scenario_are_valid():
    examples = _doc_examples()
    assert {d for d, _ in examples} == {"README.md", "docs/scenario.md"}
    for doc, data in examples:
        assert not list(VALIDATOR.iter_errors(data)), doc
        parse_scenario(data, source=doc)
    # what path.json holds (every default written out, lat/lon kept beside) is valid too
    from maps.chart import load_grid

    grid = load_grid(ROOT / "maps" / "charts" / "benoits_cove.png")
    data = json.loads((ROOT / "tools" / "default_scenario.json").read_text())
    lat, lon = grid.xy_to_latlon(np.array([2095.0, 305.0]))
    data["start"] = {"lat": float(lat), "lon": float(lon), "depth": 10.0}
    resolved = resolve_scenario(parse_scenario(data, ROOT / "tools"), grid).to_dict()
    assert "positions_latlon" in resolved and "generated_from" in resolved["obstacles"]
    assert not list(VALIDATOR.iter_errors(json.loads(json.dumps(resolved))))
    assert not list(VALIDATOR.iter_errors(data))


BAD = {
    "negative speed": {"vehicle": {"speed": -3}},
    "unknown key": {"vehicle": {"sped": 3}},
    "unknown top-level key": {"goals_": []},
    "population 2": {"planner": {"population": 2}},
    "population 10.5": {"planner": {"population": 10.5}},
    "start of two numbers": {"start": [1, 2]},
    "latitude 95": {"start": {"lat": 95, "lon": 1, "depth": 3}},
    "lat/lon without depth": {"start": {"lat": 45, "lon": 1}},
    "goal and goals": {"goals": [[1, 2, 3]]},
    "no goal": {"goal": None},
    "x and lat": {"obstacles": [{"type": "static", "x": 1, "y": 2, "lat": 45, "lon": 1,
                                 "radius": 2}]},
    "boat": {"obstacles": [{"type": "boat", "x": 1, "y": 2, "radius": 2}]},
    "vortices and random": {"current": {"vortices": [], "random": {}}},
    "radius mode": {"planner": {"static_radius_mode": "sometimes"}},
    "chart without image": {"chart": {"meters_per_pixel": 10}},
    "sensor range -3": {"sensor": {"range_m": -3}},
    "replan as a number": {"replan": 3},
    "CR 1.5": {"planner": {"CR": 1.5}},
    "speed as text": {"vehicle": {"speed": "fast"}},
    "a boolean number": {"weights": {"land": True}},
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenarios_are_rejected_by_both(case):
    data = {**BASE, **BAD[case]}
    data = {k: v for k, v in data.items() if v is not None}
    assert list(VALIDATOR.iter_errors(data)), case
    from sim.config import parse_closed_loop

    def validate():  # what the planning command checks: the scenario, its closed-loop part
        parsed = parse_scenario(data, source="bad.json")
        parse_closed_loop(parsed.closed_loop, "bad.json")

    with pytest.raises(ScenarioError):
        validate()


def _placements():
    """(section name, spec table, build(key, value) -> scenario dict) for every table."""
    return [
        ("vehicle", sc.VEHICLE_SPEC, lambda k, v: {**BASE, "vehicle": {k: v}}),
        ("planner", sc.PLANNER_SPEC, lambda k, v: {**BASE, "planner": {k: v}}),
        ("weights", sc.WEIGHTS_SPEC, lambda k, v: {**BASE, "weights": {k: v}}),
        ("chart", sc.CHART_SPEC, lambda k, v: {**BASE, "chart": {"image": "c.png", k: v}}),
        ("current.random", sc.CURRENT_RANDOM_SPEC,
         lambda k, v: {**BASE, "current": {"random": {k: v}}}),
        ("obstacles", sc.OBSTACLES_SPEC, lambda k, v: {**BASE, "obstacles": {k: v}}),
        ("obstacles.random", sc.RANDOM_OBSTACLE_SPEC,
         lambda k, v: {**BASE, "obstacles": {"random": {k: v}}}),
        ("vortex", sc.VORTEX_SPEC, lambda k, v: {**BASE, "current": {"vortices": [
            {"x": 1.0, "y": 2.0, "strength": 10.0, "radius": 5.0, k: v}]}}),
        ("static", sc.STATIC_SPEC, lambda k, v: {**BASE, "obstacles": [
            {"type": "static", "x": 1.0, "y": 2.0, "radius": 5.0, k: v}]}),
        ("moving", sc.MOVING_SPEC, lambda k, v: {**BASE, "obstacles": [
            {"type": "moving", "x": 1.0, "y": 2.0, "radius": 5.0, k: v}]}),
        ("start", sc.POSITION_SPEC, lambda k, v: {**BASE, "start": {
            **{"lat": 45.0, "lon": 1.0, "depth": 5.0}, k: v}}),
    ]


def _outside(spec):
    """Values just outside a number's or integer's bounds."""
    lo = spec.lo if spec.lo is not None else (0 if spec.positive or spec.nonneg else None)
    out = []
    if lo is not None:
        out.append(lo - (1 if spec.kind == "integer" else 1e-6 * max(1.0, abs(lo))))
    if spec.positive and not (spec.lo or 0) > 0:
        out.append(0)
    if spec.hi is not None:
        out.append(spec.hi + (1 if spec.kind == "integer" else 1e-6 * max(1.0, abs(spec.hi))))
    return out


def test_every_bound_and_default_of_the_tables_is_the_schemas():
    """For each number and integer key of the validator's tables: its default passes both the
    schema and the validator, and values just outside its bounds fail both."""
    checked = 0
    for section, specs, build in _placements():
        for key, spec in specs.items():
            if spec.kind not in ("number", "integer"):
                continue
            if spec.default is not None:
                d = build(key, spec.default)
                assert not list(VALIDATOR.iter_errors(d)), (section, key)
                parse_scenario(d, source="t.json")
            for bad in _outside(spec):
                d = build(key, bad)
                assert list(VALIDATOR.iter_errors(d)), (section, key, bad)
                with pytest.raises(ScenarioError):
                    parse_scenario(d, source="t.json")
                checked += 1
    assert checked > 60
