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
    (_base(goal="here"), 'goal must be a list of 3 numbers \\[x, y, z\\] or {"lat", "lon", '
                         '"depth"}, got "here"'),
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


# --- bounds, limits and the command line's names ---------------------------------------------
def test_every_limit_is_named_in_its_error(monkeypatch):
    from engine import scenario as scn

    grid = _grid()
    # the obstacle table: horizon / dt_s rows
    sc = parse_scenario(_base(obstacles={"items": [{"type": "moving", "x": 900, "y": 900,
                                                    "radius": 5}],
                                         "dt_s": 0.01, "horizon_s": 1e5}), source="s.json")
    with pytest.raises(ScenarioError, match=r"s.json: obstacles.dt_s: the obstacle table would "
                                            r"have 10,000,001 time steps"):
        build_world(sc, grid)
    # vortices x cells
    monkeypatch.setitem(scn.LIMITS, "vortex_cells", 100_000)
    sc = parse_scenario(_base(current={"random": {"count": 4}}), source="s.json")
    with pytest.raises(ScenarioError, match=r"s.json: current.random.count: 4 vortices x "
                                            r"62,500 chart cells"):
        resolve_scenario(sc, grid)
    # a chart too wide on the ground, and too many cells
    with pytest.raises(ScenarioError, match=r"the chart is 600 km on its long side"):
        build_world(parse_scenario(_base(start=[1e5, 1e5, 10.0], goal=[2e5, 2e5, 10.0])),
                    OccupancyGrid(np.ones((120, 120), bool), 5000.0))
    monkeypatch.setitem(scn.LIMITS, "chart_cells", 1000)
    with pytest.raises(ScenarioError, match=r"62,500 cells, more than the 1,000-cell"):
        build_world(parse_scenario(_base()), grid)


def test_a_current_faster_than_the_limit_is_refused():
    sc = parse_scenario(_base(current={"vortices": [{"x": 1000, "y": 1000,
                                                     "strength": 1e8, "radius": 30}]}),
                        source="s.json")
    with pytest.raises(ScenarioError, match=r"s.json: current: the current reaches .* m/s at "
                                            r"x=.*, faster than the 50 m/s limit"):
        build_world(sc, _grid())


@pytest.mark.parametrize("data, message", [
    (_base(vehicle={"speed": 1e308}), r"vehicle.speed must be at most 50 m/s \(limit\)"),
    (_base(vehicle={"safety_distance": 0.2}), r"vehicle.safety_distance must be in \[1, 10000\]"),
    (_base(vehicle={"depth_max": 20000}), r"vehicle.depth_max must be in \[0, 11000\] m"),
    (_base(current={"uniform": [30.0, 45.0]}), r"current.uniform \[30.0, 45.0\] is faster "
                                                r"than 50 m/s"),
    (_base(current={"vortices": [{"x": 1, "y": 1, "strength": 1, "radius": 1e-300}]}),
     r"current.vortices\[0\].radius must be at least 0.1 m"),
    (_base(obstacles=[{"type": "moving", "x": 1, "y": 2, "radius": 3,
                       "velocity": [1e308, 0]}]), r"obstacles\[0\].velocity .* faster than"),
    (_base(obstacles={"random": {"count": [2, 10 ** 9]}}),
     r"obstacles.random.count\[1\] must be an integer <= 1000 \(limit\)"),
    (_base(planner={"population": 5000, "iterations": 50000}), r"path samples to judge"),
    (_base(planner={"control_points": 100}), r"planner.control_points must be an integer <= 64"),
    (_base(chart={"image": "x.png", "water_pixel": [-1, 3]}), r"chart.water_pixel\[0\]"),
    (_base(chart={"image": "x.png", "meters_per_pixel": 0.001}),
     r"chart.meters_per_pixel must be at least 0.01 m"),
])
def test_bounds(data, message):
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(data, source="scenario.json")


def test_velocity_bound_holds_after_taichi_changed_the_fpu(taichi_arch):
    """math.hypot(1e308, 0) is nan once Taichi is initialised; the bound must not use it."""
    with pytest.raises(ScenarioError, match="faster than 50 m/s"):
        parse_scenario(_base(obstacles=[{"type": "moving", "x": 1, "y": 2, "radius": 3,
                                         "velocity": [1e308, 0.0]}]))


def test_fields_set_on_the_command_line_are_named_by_their_option():
    cli = {"start": "--start", "planner.seed": "--seed", "goals": "--goal"}
    with pytest.raises(ScenarioError, match=r"^--seed must be an integer >= 0, got -1$"):
        parse_scenario({**_base(), "planner": {"seed": -1}}, source="default.json", cli=cli)
    sc = parse_scenario({"start": [120.0, 30.0, 10.0], "goals": [[1500.0, 1600.0, 20.0]]},
                        source="default.json", cli=cli)
    with pytest.raises(ScenarioError, match=r"^--start \[120.0, 30.0, 10.0\] is on land"):
        build_world(sc, _grid(land_box=(200, 250, 0, 50)))
    # a field the file gave is still the file's
    with pytest.raises(ScenarioError, match=r"^default.json: vehicle.speed"):
        parse_scenario({**_base(), "vehicle": {"speed": -1}}, source="default.json", cli=cli)


def test_the_scenario_names_an_obstacle_over_the_start_or_a_goal():
    grid = _grid()
    sc = parse_scenario(_base(obstacles=[{"type": "static", "x": 1500, "y": 1590,
                                          "radius": 20, "sigma": 1}]), source="s.json")
    with pytest.raises(ScenarioError, match=r"^s.json: goal \[1500.0, 1600.0, 20.0\] is inside "
                                            r"static obstacle 1"):
        build_world(sc, grid)
    sc = parse_scenario(_base(obstacles=[{"type": "moving", "x": 310, "y": 300,
                                          "radius": 20}]), source="s.json")
    with pytest.raises(ScenarioError, match=r"^s.json: start .* inside moving obstacle 1 at t = 0"):
        build_world(sc, grid)


@pytest.mark.parametrize("block", [1, 37, 65536])
def test_the_water_current_checks_by_blocks_match_one_pass(block):
    from engine.current import CurrentField, LambVortex
    from engine.scenario import _check_current_speed, _slowest_water_current

    free = np.ones((61, 47), bool)
    free[10:30, 5:40] = False  # land
    free[50:, :] = False
    grid = OccupancyGrid(free, 7.3)  # a pitch whose centres are not exact multiples
    current = CurrentField.from_vortices([LambVortex(150.0, 120.0, 800.0, 35.0),
                                          LambVortex(300.0, 250.0, -500.0, 20.0)], grid)
    centres = grid.rc_to_xy(np.argwhere(grid.free))
    want = np.hypot(*current.sample(centres).T).min()
    got = _slowest_water_current(current, grid, block_cells=block)
    assert isinstance(got, float) and got == want
    assert _slowest_water_current(current, OccupancyGrid(np.zeros((5, 4), bool), 7.3),
                                  block_cells=block) is None
    # the speed limit: the first node reaching the top over every time and depth
    sc = parse_scenario(_base(), source="s.json")
    nt, nz, nx, ny = 3, 2, 9, 8
    u = np.zeros((nt, nz, nx, ny))
    v = np.zeros((nt, nz, nx, ny))
    u[1, 1, 6, 2] = 60.0
    v[2, 0, 6, 2] = -60.0  # the same top at the same node, another time
    u[0, 0, 7, 7] = 55.0
    table = CurrentField.from_table(0.0, 0.0, 10.0, 10.0, u.copy(), v.copy(),
                                    [0.0, 60.0, 120.0], [0.0, 50.0])
    with pytest.raises(ScenarioError, match=r"reaches 60 m/s at x=60, y=20, faster than"):
        _check_current_speed(sc, table, grid, block_cells=block)
    u[1, 1, 6, 2] = v[2, 0, 6, 2] = u[0, 0, 7, 7] = 49.0
    _check_current_speed(sc, CurrentField.from_table(0.0, 0.0, 10.0, 10.0, u, v,
                                                     [0.0, 60.0, 120.0], [0.0, 50.0]),
                         grid, block_cells=block)
