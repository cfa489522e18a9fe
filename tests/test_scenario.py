"""Scenario files: parsing, defaults, random content, and errors that name the field."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from engine.scenario import (ScenarioError, build_world, load_scenario, parse_scenario,
                             resolve_scenario)
from engine.world import PlannerSettings, Vehicle
from maps.errors import InputError
from maps.grid import OccupancyGrid

DATA = Path(__file__).parent / "data" / "scenarios"


def _grid(land_box=None, shape=(250, 250)):
    free = np.ones(shape, bool)
    if land_box is not None:
        r0, r1, c0, c1 = land_box
        free[r0:r1, c0:c1] = False
    return OccupancyGrid(free, 10.0)


def _base(**over):
    d = {"start": [300.0, 300.0, 10.0], "goal": [1500.0, 1600.0, 20.0]}
    d.update(over)
    return d


def test_json_fixture_parses_and_builds_a_world():
    sc = load_scenario(DATA / "open_water.json")
    assert sc.source == "open_water.json"
    assert sc.chart.image == DATA / "../../../maps/charts/benoits_cove.png"
    assert sc.vehicle.pitch_max_rad == pytest.approx(math.radians(20))
    assert sc.vehicle.yaw_rate_max_rad_s == pytest.approx(math.radians(10))
    assert sc.planner == PlannerSettings(population=40, iterations=50, control_points=5,
                                         F=(0.2, 0.8), CR=0.2, seed=0)
    w = build_world(sc, _grid())
    assert w.obstacles.n_obs == 2 and list(w.obstacles.is_static) == [True, False]
    assert w.obstacles.radius[0, 0] == pytest.approx(40 + 2 * 5)
    assert w.obstacles.horizon_s >= 4 * 5000 / 3.0 - 2.0
    assert 0 < w.current.max_speed < 3.0


def test_world_from_the_bundled_chart():
    sc = load_scenario(DATA / "open_water.json")
    w = build_world(sc)  # loads the chart named in the file
    assert w.grid.shape == (250, 250) and w.grid.meters_per_pixel == 10.0
    with pytest.raises(ScenarioError, match=r"goal \[2000.0, 2400.0, 20.0\] is on land"):
        build_world(parse_scenario({**json.loads((DATA / "open_water.json").read_text()),
                                    "goal": [2000.0, 2400.0, 20.0]}, DATA), w.grid)
    missing = parse_scenario(_base(chart={"image": "nowhere.png"}), DATA, source="s.json")
    with pytest.raises(ScenarioError, match="s.json: chart.image .*nowhere.png.* not found"):
        build_world(missing)


def test_defaults_are_the_documented_ones():
    sc = parse_scenario(_base())
    assert sc.vehicle == Vehicle() and sc.planner == PlannerSettings()
    assert sc.k_sigma == 2.0 and sc.obstacle_dt_s == 2.0 and sc.goals == (sc.goal,)
    w = build_world(sc, _grid())
    assert w.current.max_speed == 0.0 and w.obstacles.n_obs == 0
    # surge_max follows a given speed unless set
    assert parse_scenario(_base(vehicle={"speed": 2.0})).vehicle.surge_max_mps == 2.0


def test_toml_with_random_content_is_reproducible_and_resolves():
    sc = load_scenario(DATA / "random.toml")
    assert len(sc.goals) == 2 and sc.vehicle.speed_mps == 2.5 and sc.k_sigma == 2.5
    grid = _grid()
    r1, r2 = resolve_scenario(sc, grid), resolve_scenario(sc, grid)
    assert len(r1.vortices) == 3 and r1.vortices == r2.vortices
    assert r1.static == r2.static and r1.moving == r2.moving
    assert 4 <= len(r1.static) + len(r1.moving) <= 6
    w = build_world(sc, grid)
    assert w.current.max_speed == pytest.approx(0.8)
    # obstacles start off land and clear of the start and goals
    c, rad = w.obstacles.at(0.0)
    for p in (sc.start, *sc.goals):
        assert np.all(np.hypot(c[:, 0] - p[0], c[:, 1] - p[1]) > rad)
    # the resolved dict, parsed again, gives the same world
    d = sc.resolved(grid)
    json.dumps(d)  # JSON-ready
    again = parse_scenario(d)
    w2 = build_world(again, grid)
    assert np.allclose(w2.current.u_north, w.current.u_north)
    assert np.allclose(w2.obstacles.center, w.obstacles.center)
    assert np.allclose(w2.obstacles.radius, w.obstacles.radius)
    # another seed, another draw
    other = parse_scenario({**d, "current": {"random": {"count": 3, "seed": 8}}})
    assert resolve_scenario(other, grid).vortices != r1.vortices


@pytest.mark.parametrize("data, message", [
    ({"goal": [1, 2, 3]}, "start is missing"),
    ({"start": [1, 2, 3]}, "goal is missing"),
    (_base(vehicle={"speed": -3}), "vehicle.speed must be a positive number, got -3"),
    (_base(vehicle={"speed": "fast"}), 'vehicle.speed must be a number, got "fast"'),
    (_base(vehicle={"sped": 3}), "vehicle.sped is not a known key"),
    (_base(start=[1, 2]), r"start must be a list of 3 numbers, got \[1, 2\]"),
    (_base(goal="here"), 'goal must be a list of 3 numbers, got "here"'),
    (_base(obstacles=[{"type": "static", "x": 1, "y": 2, "radius": -5}]),
     "obstacles\\[0\\].radius must be a non-negative number, got -5"),
    (_base(obstacles=[{"type": "static", "x": 1, "radius": 5}]), r"obstacles\[0\].y is missing"),
    (_base(obstacles=[{"type": "boat", "x": 1, "y": 1, "radius": 5}]), "obstacles\\[0\\].type"),
    (_base(obstacles={"items": [{"type": "moving", "x": 1, "y": 2, "radius": 3,
                                 "velocity": [1]}]}),
     r"obstacles.items\[0\].velocity must be a list of 2 numbers"),
    (_base(current={"vortices": [{"x": 1, "y": 2, "strength": 3, "radius": -1}]}),
     r"current.vortices\[0\].radius must be a positive number, got -1"),
    (_base(current={"vortices": [], "random": {}}), "give one of"),
    (_base(planner={"population": 2}), "planner.population must be an integer >= 4, got 2"),
    (_base(planner={"CR": 1.5}), r"planner.CR must be in \[0, 1\], got 1.5"),
    (_base(planner={"iterations": 10.5}), "planner.iterations must be an integer, got 10.5"),
    (_base(planner={"F": [0.9, 0.1]}), "planner.F must have min <= max"),
    (_base(chart={"meters_per_pixel": 10}), "chart.image is missing"),
    (_base(vehicle={"depth_min": 50, "depth_max": 10}), "vehicle.depth_min"),
    ({**_base(), "goals": [[1, 2, 3]]}, "either goal or goals"),
])
def test_bad_fields_are_named(data, message):
    with pytest.raises(ScenarioError, match=message) as info:
        parse_scenario(data, source="scenario.json")
    assert str(info.value).startswith("scenario.json: ")
    assert isinstance(info.value, InputError)


def test_start_or_goal_on_land_or_off_the_chart():
    grid = _grid(land_box=(200, 250, 0, 50))  # SW corner is land: x < 500, y < 500
    with pytest.raises(ScenarioError, match=r"start \[120.0, 30.0, 10.0\] is on land "
                                            r"\(pixel row 238, col 3\)"):
        build_world(parse_scenario(_base(start=[120.0, 30.0, 10.0]), source="s.json"), grid)
    with pytest.raises(ScenarioError, match=r"goal \[1500.0, 2600.0, 20.0\] is off the chart "
                                            r"\(y must be in \[0, 2500\]\)"):
        build_world(parse_scenario(_base(start=[900.0, 900.0, 10.0],
                                         goal=[1500.0, 2600.0, 20.0])), grid)
    with pytest.raises(ScenarioError, match=r"goal 2 \[-1.0, 100.0, 5.0\] is off the chart "
                                            r"\(x must be in \[0, 2500\]\)"):
        build_world(parse_scenario({"start": [900.0, 900.0, 10.0],
                                    "goals": [[1000.0, 1000.0, 5.0], [-1.0, 100.0, 5.0]]}),
                    grid)
    with pytest.raises(ScenarioError, match="depth z = 500"):
        build_world(parse_scenario(_base(start=[900.0, 900.0, 10.0],
                                         goal=[1500.0, 1600.0, 500.0])), grid)


def test_current_stronger_than_the_vehicle_everywhere_is_refused():
    sc = parse_scenario(_base(current={"uniform": [0.0, 3.5]}), source="s.json")
    with pytest.raises(ScenarioError, match="not slower than vehicle.speed 3 m/s"):
        build_world(sc, _grid())


def test_bad_files():
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(DATA / "no_such_file.json")


def test_invalid_json_names_the_line(tmp_path):
    p = tmp_path / "broken.json"
    p.write_text('{"start": [1, 2, 3],\n "goal": [1, 2, 3\n}')
    with pytest.raises(ScenarioError, match=r"broken.json: not valid JSON: .*line 3"):
        load_scenario(p)
