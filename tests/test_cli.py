"""The front door: tools/plan_from_chart.py in planning mode, its files, its bad-input errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from tools import plan_from_chart

ROOT = Path(__file__).resolve().parent.parent
CHART = ROOT / "maps" / "charts" / "benoits_cove.png"

SMALL_PLANNER = {"population": 20, "iterations": 8, "control_points": 4, "seed": 1}


def write_scenario(tmp_path, **over) -> Path:
    sc = {
        "chart": {"image": str(CHART)},
        "start": [2095.0, 305.0, 10.0],
        "goals": [[1500.0, 1200.0, 20.0], [2245.0, 1605.0, 15.0]],
        "current": {"vortices": [{"x": 1200, "y": 900, "strength": 500, "radius": 200}]},
        "obstacles": [
            {"type": "static", "x": 1800, "y": 800, "radius": 30, "sigma": 5},
            {"type": "moving", "x": 1700, "y": 1100, "radius": 25, "velocity": [0.1, -0.1]},
        ],
        "planner": dict(SMALL_PLANNER),
    }
    sc.update(over)
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps(sc))
    return path


def run(argv, capsys):
    code = plan_from_chart.main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def planned(tmp_path_factory, taichi_arch):
    """One small plan with every output, shared by the file-format tests."""
    tmp = tmp_path_factory.mktemp("plan")
    scen = write_scenario(tmp)
    out = tmp / "out"
    code = plan_from_chart.main(["--scenario", str(scen), "--out", str(out), "-q"])
    assert code == 0
    return out


def test_writes_every_file(planned):
    names = {p.name for p in planned.iterdir()}
    expected = {"path.json", "path.csv", "path.geojson", "mission.plan", "mission_goal2.plan",
                "mission.moos", "mission.bhv", "mission_goal2.moos", "mission_goal2.bhv",
                "path_ros.yaml", "path_ros_goal2.yaml", "path.kml", "path.gpx",
                "fig1_chart.png", "fig2_current.png", "fig3_scenario.png", "fig4_3d.png",
                "fig5_convergence.png", "fig6_kinematics.png"}
    assert names == expected
    for name in names:
        if name.endswith(".png"):
            img = cv2.imread(str(planned / name))
            assert img is not None and img.shape[0] > 100 and img.shape[1] > 100


def test_path_json_content(planned):
    doc = json.loads((planned / "path.json").read_text())
    assert doc["schema_version"] == 1
    assert doc["frame"]["name"] == "NED"
    sc = doc["scenario"]
    # the resolved scenario names every vortex and obstacle used
    assert len(sc["current"]["vortices"]) == 1
    assert len(doc["goals"]) == 2
    for g in doc["goals"]:
        wps = g["waypoints"]
        xyz = np.array([[w["x"], w["y"], w["z"]] for w in wps])
        steps = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
        assert steps.max() <= 10.0 + 1e-6
        t = np.array([w["t"] for w in wps])
        assert np.all(np.diff(t) > 0)
        assert t[-1] == pytest.approx(g["travel_time_s"], rel=1e-3)
        assert np.allclose(xyz[0], [2095.0, 305.0, 10.0], atol=1e-3)
        assert np.allclose(xyz[-1], g["goal"], atol=1e-3)
        assert set(g["violations"]) >= {"depth", "surge", "sway", "pitch", "yaw_rate",
                                        "land", "obstacle", "current"}
        assert g["reference"]["travel_time_s"] > 0
        assert g["de"]["generations"] == SMALL_PLANNER["iterations"]
        assert len(g["de"]["best_cost_history"]) >= SMALL_PLANNER["iterations"]
        assert g["refine"] is not None and "status" in g["refine"]
    assert {"grid", "de", "refine", "reference"} <= set(doc["timings_s"])
    assert doc["versions"]["taichi"]


def test_csv_matches_json(planned):
    lines = (planned / "path.csv").read_text().strip().splitlines()
    assert lines[0] == "goal,t,x,y,z,psi,theta,u,v,w"
    doc = json.loads((planned / "path.json").read_text())
    assert len(lines) - 1 == sum(len(g["waypoints"]) for g in doc["goals"])


def test_geojson_is_rfc7946_and_ends_at_start_and_goal(planned):
    gj = json.loads((planned / "path.geojson").read_text())
    doc = json.loads((planned / "path.json").read_text())
    assert gj["type"] == "FeatureCollection"
    lines = [f for f in gj["features"] if f["geometry"]["type"] == "LineString"]
    assert len(lines) == 2
    geo = doc["chart"]["georeference"]
    for f, g in zip(lines, doc["goals"]):
        coords = np.array(f["geometry"]["coordinates"])
        assert coords.shape[1] == 3
        lon, lat = coords[:, 0], coords[:, 1]
        assert np.all((-180 <= lon) & (lon <= 180)) and np.all((-90 <= lat) & (lat <= 90))
        # near the chart (Bay of Islands, 2.5 km): within 0.05 deg of its SW corner
        assert abs(lat[0] - geo["lat0_deg"]) < 0.05 and abs(lon[0] - geo["lon0_deg"]) < 0.05
        first, last = g["waypoints"][0], g["waypoints"][-1]
        assert coords[0, 2] == pytest.approx(-first["z"], abs=1e-3)
        assert coords[-1, 2] == pytest.approx(-last["z"], abs=1e-3)
        assert f["properties"]["depth_m"][0] == pytest.approx(first["z"], abs=1e-3)
    # start and goal points ride along, and the line ends on them
    pts = [f for f in gj["features"] if f["geometry"]["type"] == "Point"]
    roles = [(p["properties"]["goal"], p["properties"]["role"]) for p in pts]
    assert (1, "start") in roles and (2, "goal") in roles
    for p in pts:
        line = lines[p["properties"]["goal"] - 1]["geometry"]["coordinates"]
        end = line[0] if p["properties"]["role"] == "start" else line[-1]
        assert p["geometry"]["coordinates"] == end


def test_mission_plan_structure(planned):
    plan = json.loads((planned / "mission.plan").read_text())
    assert plan["fileType"] == "Plan" and plan["version"] == 1
    m = plan["mission"]
    assert m["vehicleType"] == 12 and m["firmwareType"] == 3 and m["version"] == 2
    items = m["items"]
    # the speed first (DO_CHANGE_SPEED, MAV_CMD 178: speed type, m/s, throttle unchanged)
    speed = items[0]
    assert speed["command"] == 178 and speed["frame"] == 2 and speed["doJumpId"] == 1
    assert speed["params"][:3] == [0, 3.0, -1] and speed["type"] == "SimpleItem"
    wps = [it for it in items if it["command"] == 16]
    assert len(wps) == len(items) - 1 and len(wps) >= 2
    doc = json.loads((planned / "path.json").read_text())
    waypoints = doc["goals"][0]["waypoints"]
    for n, it in enumerate(items, start=1):
        assert it["type"] == "SimpleItem" and it["doJumpId"] == n
    for it in wps:
        assert it["frame"] == 3
        lat, lon, alt = it["params"][4:7]
        assert -90 <= lat <= 90 and -180 <= lon <= 180
        assert alt == it["Altitude"] <= 0  # altitude = -depth
    assert wps[0]["Altitude"] == pytest.approx(-waypoints[0]["z"], abs=1e-3)
    assert wps[-1]["Altitude"] == pytest.approx(-waypoints[-1]["z"], abs=1e-3)
    # what was exported is recorded with its check
    exp = doc["goals"][0]["exports"]["mission.plan"]
    assert exp["waypoints"] == len(wps) and exp["margin_m"] == 1.0
    assert len(exp["t"]) == len(wps) and exp["t"][0] == 0.0


def test_same_seed_same_path(tmp_path, taichi_arch, capsys):
    scen = write_scenario(tmp_path, goals=[[2245.0, 1605.0, 15.0]])
    docs = []
    for k in range(2):
        out = tmp_path / f"o{k}"
        code, _, err = run(["--scenario", scen, "--out", out, "--no-figures", "--no-refine",
                            "-q"], capsys)
        assert code == 0, err
        docs.append(json.loads((out / "path.json").read_text()))
    assert docs[0]["goals"][0]["waypoints"] == docs[1]["goals"][0]["waypoints"]


def test_command_line_overrides(tmp_path, taichi_arch, capsys):
    scen = write_scenario(tmp_path)
    out = tmp_path / "o"
    code, _, err = run(["--scenario", scen, "--out", out, "--no-figures", "--no-refine", "-q",
                        "--start", "2000,400,5", "--goal", "2200,1500,12", "--seed", "3"],
                       capsys)
    assert code == 0, err
    doc = json.loads((out / "path.json").read_text())
    assert len(doc["goals"]) == 1
    assert doc["goals"][0]["waypoints"][0]["x"] == pytest.approx(2000.0)
    assert doc["goals"][0]["goal"] == [2200.0, 1500.0, 12.0]
    assert doc["scenario"]["planner"]["seed"] == 3


# --- bad input: one line naming the problem, exit 2, nothing written -------------------
def _two_basins(tmp_path) -> Path:
    img = np.full((100, 120), 255, np.uint8)
    img[:, 55:65] = 0  # a wall of land splits the water in two
    path = tmp_path / "two_basins.png"
    cv2.imwrite(str(path), img)
    return path


def _leftovers(root: Path) -> list[Path]:
    """Hidden staging folders or half-copied files anywhere under root."""
    return [p for p in Path(root).rglob(".*") if ".tmp-" in p.name or ".part-" in p.name]


def _on_land_point():
    return [1500.0, 2400.0, 10.0]


def _near_land_point(gap=3.0):
    """A water point of the bundled chart `gap` m from land (inside the 10 m distance)."""
    from maps.chart import load_grid

    g = load_grid(CHART)
    edge = g.free.copy()
    edge[:, 1:] &= ~g.free[:, :-1]  # water cells with land to the west
    xy = g.rc_to_xy(np.argwhere(edge))
    off = np.stack(np.meshgrid(np.linspace(-4.5, 4.5, 10), np.linspace(-4.5, 4.5, 10)),
                   -1).reshape(-1, 2)
    pts = (xy[:, None, :] + off[None]).reshape(-1, 2)
    c = g.clearance_at(pts)
    k = int(np.argmin(np.where(g.is_free(pts), np.abs(c - gap), np.inf)))
    assert abs(c[k] - gap) < 0.2
    return [float(pts[k, 0]), float(pts[k, 1]), 10.0]


# scenario content a hostile but realistic user might write: (overrides, words of the error)
BAD = {
    "missing image": (dict(chart={"image": "nope.png"}), "nope.png"),
    "malformed json": ("{not json", "not valid JSON"),
    "json nested 100000 deep": ('{"start": ' + "[" * 100000 + "]" * 100000 + "}",
                                "scenario.json: not valid JSON: nested too deeply"),
    "a 5000-digit number": ('{"start": [1' + "0" * 5000 + ', 1, 1], "goal": [1, 2, 3]}',
                            "scenario.json: not valid JSON"),
    "json NaN": ('{"start": [NaN, 1, 1], "goal": [1, 2, 3]}', "start[0] must be a number"),
    "wrong type": (dict(vehicle={"speed": "fast"}), "vehicle.speed"),
    "start on land": (dict(start=_on_land_point()), "start"),
    "goal off chart": (dict(goals=[[1500.0, 9000.0, 10.0]]), "goal"),
    "current too strong": (dict(current={"uniform": [4.0, 0.0]}), "current"),
    "negative radius": (dict(obstacles=[{"type": "static", "x": 1, "y": 1, "radius": -3}]),
                        "radius"),
    # physically absurd numbers: errors, not crashes (SIGSEGV in the kernel at 1e308)
    "vehicle speed 1e308": (dict(vehicle={"speed": 1e308}),
                            "vehicle.speed must be at most 50 m/s (limit)"),
    "vehicle speed 51": (dict(vehicle={"speed": 51}), "vehicle.speed must be at most 50"),
    "surge 1e10": (dict(vehicle={"surge_max": 1e10}), "vehicle.surge_max"),
    "negative depth": (dict(vehicle={"depth_min": -5}), "vehicle.depth_min"),
    "zero safety distance": (dict(vehicle={"safety_distance": 0}),
                             "vehicle.safety_distance must be in [1, 10000] m"),
    "zero yaw rate": (dict(vehicle={"yaw_rate_max_deg_s": 0}), "vehicle.yaw_rate_max_deg_s"),
    "pitch 720": (dict(vehicle={"pitch_max_deg": 720}), "vehicle.pitch_max_deg"),
    "population 1e30": (dict(planner={"population": 1e30}),
                        "planner.population must be an integer <= 10000 (limit), got 1e+30"),
    "iterations 1e9": (dict(planner={"iterations": 10 ** 9}), "planner.iterations"),
    "population x iterations": (dict(planner={"population": 10000, "iterations": 100000}),
                                "limit (lower planner.population or planner.iterations)"),
    "control points 1e6": (dict(planner={"control_points": 10 ** 6}),
                           "planner.control_points"),
    "seed -1 in the file": (dict(planner={"seed": -1}), "scenario.json: planner.seed"),
    "vortex radius 1e-300": (dict(current={"vortices": [{"x": 1, "y": 1, "strength": 10,
                                                         "radius": 1e-300}]}),
                             "current.vortices[0].radius must be at least 0.1 m"),
    "vortex count 1e8": (dict(current={"random": {"count": 10 ** 8}}),
                         "current.random.count must be an integer <= 1000 (limit)"),
    "random max_speed 1e308": (dict(current={"random": {"max_speed": 1e308}}),
                               "current.random.max_speed must be at most 50 m/s"),
    "uniform current 1e308": (dict(current={"uniform": [1e308, 0.0]}), "current.uniform"),
    "a vortex too strong": (dict(current={"vortices": [{"x": 1200, "y": 900,
                                                        "strength": 5e8, "radius": 50}]}),
                            "the current reaches"),
    "obstacle count 1e9": (dict(obstacles={"random": {"count": 10 ** 9}}),
                           "obstacles.random.count must be an integer <= 1000 (limit)"),
    "too many obstacle items": (dict(obstacles=[{"type": "static", "x": 1, "y": 1,
                                                 "radius": 1}] * 1001), "(limit)"),
    "dt_s 1e-4": (dict(obstacles={"items": [], "dt_s": 1e-4}),
                  "obstacles.dt_s must be at least 0.01 s"),
    "obstacle table too long": (
        dict(obstacles={"items": [{"type": "moving", "x": 1700, "y": 1100, "radius": 25}],
                        "dt_s": 0.01, "horizon_s": 1e6}),
        "obstacles.dt_s: the obstacle table would have"),
    "obstacle velocity 1e308": (dict(obstacles=[{"type": "moving", "x": 1700, "y": 1100,
                                                 "radius": 25, "velocity": [1e308, 0]}]),
                                "velocity"),
    "weight 1e308": (dict(weights={"land": 1e308}), "weights.land"),
    "meters_per_pixel 1e5": (dict(chart={"image": str(CHART), "meters_per_pixel": 1e5}),
                             "chart.meters_per_pixel must be at most 10000 m"),
    "101 goals": (dict(goals=[[1500.0, 1200.0, 20.0]] * 101), "at most 100 (limit)"),
    # chart options carry the file and field
    "water pixel off the chart": (dict(chart={"image": str(CHART), "water_pixel": [900, 5]}),
                                  "scenario.json: chart.water_pixel (row 900, col 5) is "
                                  "outside the 250x250 chart"),
    "n_clusters 99": (dict(chart={"image": str(CHART), "n_clusters": 99}),
                      "scenario.json: chart.n_clusters must be an integer <= 32"),
    "water colour 300": (dict(chart={"image": str(CHART), "water_color": [300, 0, 0]}),
                         "scenario.json: chart.water_color[0]"),
    # start and goal: the one rule
    "start == goal": (dict(start=[1500.0, 1200.0, 20.0], goals=[[1500.0, 1200.0, 20.0]]),
                      "scenario.json: goal [1500.0, 1200.0, 20.0] is at the start"),
    "start 3 m from land": (dict(start=_near_land_point(3.0)),
                            "m from land, inside the vehicle's 10 m safety distance"),
    "goal in a static obstacle": (
        dict(obstacles=[{"type": "static", "x": 1500, "y": 1210, "radius": 30, "sigma": 5}]),
        "scenario.json: goal 1 [1500.0, 1200.0, 20.0] is inside static obstacle 1"),
    "start in a moving obstacle": (
        dict(obstacles=[{"type": "moving", "x": 2090, "y": 300, "radius": 20}]),
        "scenario.json: start [2095.0, 305.0, 10.0] is inside moving obstacle 1 at t = 0"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenarios(case, tmp_path, capsys):
    over, needle = BAD[case]
    if isinstance(over, str):
        scen = tmp_path / "scenario.json"
        scen.write_text(over)
    else:
        scen = write_scenario(tmp_path, **over)
    out = tmp_path / "out"
    code, stdout, err = run(["--scenario", scen, "--out", out, "--no-figures"], capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert needle in lines[0], lines[0]
    assert "Traceback" not in err
    assert not out.exists()
    assert not _leftovers(tmp_path)


def test_corrupt_image(tmp_path, capsys):
    bad = tmp_path / "chart.png"
    bad.write_bytes(CHART.read_bytes()[:300])  # a truncated PNG
    scen = write_scenario(tmp_path, chart={"image": str(bad)})
    code, _, err = run(["--scenario", scen, "--out", tmp_path / "out"], capsys)
    assert code == 2 and err.startswith("error: ") and "chart.png" in err
    assert not (tmp_path / "out").exists()


def test_goal_in_separate_water_body(tmp_path, taichi_arch, capsys):
    chart = _two_basins(tmp_path)
    scen = write_scenario(tmp_path, chart={"image": str(chart), "meters_per_pixel": 10},
                          start=[500.0, 200.0, 5.0], goals=[[500.0, 1000.0, 5.0]],
                          current={}, obstacles=[])
    out = tmp_path / "out"
    code, _, err = run(["--scenario", scen, "--out", out], capsys)
    assert code == 2, err
    assert err.startswith("error: ") and "goal" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_bad_point_option(tmp_path, capsys):
    scen = write_scenario(tmp_path)
    code, _, err = run(["--scenario", scen, "--out", tmp_path / "o", "--start", "1,2"], capsys)
    assert code == 2 and "--start" in err


def test_other_chart_needs_points(tmp_path, capsys):
    code, _, err = run([CHART, "--out", tmp_path / "o"], capsys)
    assert code == 2 and "--start" in err


def test_out_that_is_a_file(tmp_path, capsys):
    scen = write_scenario(tmp_path)
    target = tmp_path / "taken"
    target.write_text("x")
    code, _, err = run(["--scenario", scen, "--out", target], capsys)
    assert code == 2 and "not a folder" in err and target.read_text() == "x"


# --- bad command lines: exit 2, one line, no output folder, nothing left behind --------------
def _plain_chart(tmp_path, size=(120, 120)) -> Path:
    """A chart with no georeference: land in the west, water in the east."""
    img = np.full(size, 255, np.uint8)
    img[:, : size[1] // 3] = 0
    path = tmp_path / "plain.png"
    cv2.imwrite(str(path), img)
    return path


BAD_ARGS = {
    # name: (argv after the scenario/out, words of the error); {chart}, {plain} are filled in
    "empty --start": (["--start", ""], "--start is empty"),
    "empty --goal": (["--goal", ""], "--goal is empty"),
    "empty --out": (["--out", ""], "--out is empty"),
    "empty --scenario": (["--scenario", ""], "--scenario is empty"),
    "empty image": ([""], "IMAGE is empty"),
    "infinite --start": (["--start", "1e309,1,1"], "--start must be three finite numbers"),
    "--seed -1": (["--seed", "-1"], "--seed must be an integer >= 0, got -1"),
    "--seed x": (["--seed", "x"], "argument --seed: invalid int value"),
    "--meters-per-pixel nan": (["--meters-per-pixel", "nan"], "--meters-per-pixel must be a"),
    "--meters-per-pixel -3": (["--meters-per-pixel", "-3"], "--meters-per-pixel must be a"),
    "unknown option": (["--fast"], "unrecognized arguments: --fast"),
    "bad --arch": (["--arch", "gpu"], "argument --arch: invalid choice"),
    "--start on land": (["--start", "1500,2400,10"],
                        "--start [1500.0, 2400.0, 10.0] is on land"),
    "--goal at the start": (["--goal", "2095,305,10"], "--goal [2095.0, 305.0, 10.0] is at "
                                                        "the start"),
    "missing image on the command line": (["{tmp}/nope.png", "--start", "2095,305,10",
                                           "--goal", "1500,1200,20"],
                                          "chart image {tmp}/nope.png: no such file"),
    "grid-only with planning flags": (["{chart}", "--grid-only", "--start", "1,2,3",
                                       "--no-refine"],
                                      "--grid-only makes no plan: --start, --no-refine do "
                                      "not apply"),
    "grid-only --seed -1": (["{chart}", "--grid-only", "--seed", "-1"],
                            "--seed must be an integer >= 0, got -1"),
    "grid-only bad water pixel": (["{chart}", "--grid-only", "--water-pixel", "999,999"],
                                  "--water-pixel (row 999, col 999) is outside"),
    "grid-only n-clusters 99": (["{chart}", "--grid-only", "--n-clusters", "99"],
                                "--n-clusters must be an integer in 2..32"),
    "grid-only --meters-per-pixel 1e9": (["{chart}", "--grid-only", "--meters-per-pixel",
                                          "1e9"], "--meters-per-pixel must be a number in"),
    "a chart 5000 km wide": (["--scenario", "{plain_scenario}", "--meters-per-pixel", "5000"],
                             "--meters-per-pixel: the chart is 600 km on its long side"),
    "planning flags for the grid": (["--n-clusters", "4"], "set them in the scenario's chart"),
}


@pytest.mark.parametrize("case", sorted(BAD_ARGS))
def test_bad_command_lines(case, tmp_path, capsys):
    extra, needle = BAD_ARGS[case]
    plain = _plain_chart(tmp_path)
    plain_scen = tmp_path / "plain.json"
    plain_scen.write_text(json.dumps({"chart": {"image": str(plain)}, "start": [600.0, 1000.0, 5.0],
                                      "goal": [300.0, 1100.0, 5.0]}))
    fill = {"chart": str(CHART), "tmp": str(tmp_path), "plain_scenario": str(plain_scen)}
    extra = [a.format(**fill) for a in extra]
    needle = needle.format(**fill)
    out = tmp_path / "out"
    argv = list(extra)
    if "--scenario" not in argv and "--grid-only" not in argv:
        argv = ["--scenario", write_scenario(tmp_path)] + argv
    if "--out" not in argv:
        argv += ["--out", out]
    code, stdout, err = run(argv, capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert needle in lines[0], lines[0]
    assert "default_scenario.json" not in lines[0]
    assert not out.exists() and not _leftovers(tmp_path)


def test_a_chart_beyond_the_cell_limit_is_refused_before_decoding(tmp_path, capsys):
    big = tmp_path / "big.png"
    img = np.full((6000, 6000), 255, np.uint8)
    img[:, :100] = 0
    cv2.imwrite(str(big), img)
    for argv in ([big, "--start", "300,3000,5", "--goal", "5000,3000,5"],
                 [big, "--grid-only"]):
        code, _, err = run([*argv, "--out", tmp_path / "out"], capsys)
        assert code == 2, err
        assert err.count("\n") == 1 and "6000 x 6000 = 36,000,000 pixels, more than the " \
                                          "25,000,000-pixel chart limit" in err
        assert not (tmp_path / "out").exists()


def test_an_unwritable_out_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    if os.geteuid() == 0:  # root writes anywhere a mode allows: use a folder nobody can
        target = Path("/proc/auv_plan_out")
    else:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o555)
        target = locked / "out"
    from engine import mission

    def boom(*a, **k):  # pragma: no cover - must not be reached
        raise AssertionError("planned before checking --out")

    monkeypatch.setattr(mission, "plan_mission", boom)
    code, _, err = run(["--scenario", write_scenario(tmp_path), "--out", target], capsys)
    assert code == 2 and err.count("\n") == 1
    assert err.startswith(f"error: --out {target}: cannot write there")


# --- never hand out an infeasible mission (exit 3) --------------------------------------------
def _through_land(monkeypatch):
    """Make the planner's final path for goal 1 cut through an island (the 24 km case:
    DE's and the refinement's best still crossing land)."""
    from engine.evaluate import densify, evaluate_path
    from engine import mission

    real = mission.plan_mission

    def plan(scenario, **kw):
        res = real(scenario, **kw)
        g = res.goals[0]
        bad = densify(np.array([g.xyz[0], _on_land_point(), g.xyz[-1]]), 10.0)
        ev = evaluate_path(res.world, bad)
        res.goals[0] = type(g)(**{**g.__dict__, "xyz": bad, "t": ev.t, "evaluation": ev})
        return res

    monkeypatch.setattr(mission, "plan_mission", plan)


def test_a_final_path_through_land_exits_3_and_writes_nothing(tmp_path, taichi_arch, capsys,
                                                              monkeypatch):
    _through_land(monkeypatch)
    out = tmp_path / "out"
    code, stdout, err = run(["--scenario", write_scenario(tmp_path), "--out", out,
                             "--no-refine", "-q"], capsys)
    assert code == 3, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[-1]
    assert line.startswith("error: no feasible path to goal 1: land at x=")
    # the place is on the island, and the amount is said
    x, y = (float(v.split("=")[1]) for v in line.split(" (")[0].split(": land at ")[1]
            .split(", "))
    assert abs(x - 1500) < 300 and abs(y - 2400) < 300
    assert "on land: clearance -" in line and "safety distance" in line
    assert not out.exists() and not _leftovers(tmp_path)


def test_a_moving_obstacle_growing_as_fast_as_the_vehicle(tmp_path, taichi_arch, capsys):
    """It swallows the goal before the vehicle gets there: no feasible path, exit 3."""
    scen = write_scenario(tmp_path, goals=[[2245.0, 1605.0, 15.0]], obstacles=[
        {"type": "moving", "x": 2150, "y": 700, "radius": 30, "velocity": [0, 0],
         "growth": 3.0, "drifts_with_current": False}])
    out = tmp_path / "out"
    code, _, err = run(["--scenario", scen, "--out", out, "--no-figures", "--no-refine", "-q"],
                       capsys)
    assert code == 3, err
    assert err.count("\n") == 1
    assert err.startswith("error: no feasible path to goal 1: ")
    assert "moving obstacle 1" in err or "land at" in err
    assert not out.exists() and not _leftovers(tmp_path)


def test_allow_infeasible_writes_the_diagnosis_and_no_mission(tmp_path, taichi_arch, capsys,
                                                              monkeypatch):
    _through_land(monkeypatch)
    out = tmp_path / "out"
    code, stdout, err = run(["--scenario", write_scenario(tmp_path), "--out", out,
                             "--no-refine", "--allow-infeasible", "-q"], capsys)
    assert code == 3
    assert err.count("\n") == 1 and "no feasible path to goal 1" in err and "diagnosis" in err
    names = {p.name for p in out.iterdir()}
    assert "mission.plan" not in names  # goal 1: nothing a vehicle could load
    assert "mission_goal2.plan" in names  # goal 2 is feasible
    assert {"fig3_scenario.png", "path.json"} <= names
    doc = json.loads((out / "path.json").read_text())
    assert doc["feasible"] is False
    g1, g2 = doc["goals"]
    assert g1["feasible"] is False and g2["feasible"] is True
    assert g1["final_check"]["violation"]["constraint"] == "land"
    assert g1["exports"] == {} and "mission_goal2.plan" in g2["exports"]
    # the infeasible goal is in no vehicle-loadable file
    csv_goals = {line.split(",")[0] for line in (out / "path.csv").read_text().splitlines()[1:]}
    assert csv_goals == {"2"}
    gj = json.loads((out / "path.geojson").read_text())
    assert {f["properties"]["goal"] for f in gj["features"]} == {2}
    # nor in any other export: goal 2's files only, and goal 2 alone in the KML and GPX
    assert {"mission.moos", "mission.bhv", "path_ros.yaml"}.isdisjoint(names)
    assert {"mission_goal2.moos", "mission_goal2.bhv", "path_ros_goal2.yaml"} <= names
    assert set(g2["exports"]) == {"mission_goal2.plan", "mission_goal2.bhv",
                                  "path_ros_goal2.yaml", "path.kml", "path.gpx"}
    for name in ("path.kml", "path.gpx"):
        text = (out / name).read_text()
        assert "goal 2" in text and "goal 1" not in text


# --- what is exported is checked again (the default run) --------------------------------------
@pytest.fixture(scope="module")
def default_run(tmp_path_factory, taichi_arch):
    out = tmp_path_factory.mktemp("default") / "out"
    assert plan_from_chart.main(["--out", str(out), "--no-figures", "-q"]) == 0
    return out


def test_default_run_every_exported_mission_is_clear(default_run):
    """The QGC missions of the default run, read back from the files and judged here as
    straight legs at their times of passage: clear of land and obstacles, within the hard
    limits, every thinned leg keeping the 1 m margin. (Whether the naive thinning of this
    particular path cuts an obstacle depends on the path; the route that hugs an obstacle
    in tests/test_safety.py is the case where it must.)"""
    from engine import safety
    from engine.scenario import build_world, parse_scenario
    from maps.chart import load_grid
    from tools import outputs

    doc = json.loads((default_run / "path.json").read_text())
    grid = load_grid(CHART)
    world = build_world(parse_scenario(doc["scenario"]), grid)
    for g in doc["goals"]:
        name = "mission.plan" if g["index"] == 1 else f"mission_goal{g['index']}.plan"
        plan = json.loads((default_run / name).read_text())
        wp = outputs.mission_plan_waypoints(plan, grid)
        chk = safety.judge_route(world, wp, step_m=0.5)
        assert chk.feasible, [v.describe() for v in chk.violations]
        planned = np.array([[w["x"], w["y"], w["z"]] for w in g["waypoints"]])
        full = safety.judge_route(world, planned)
        assert full.feasible and g["final_check"]["feasible"]
        # thinned legs keep the margin (or the plan's own gap where it is closer)
        need = min(1.0, full.min_obstacle_gap_m, full.min_land_gap_m) - 0.011
        assert chk.min_obstacle_gap_m >= need and chk.min_land_gap_m >= need
        assert np.isclose(wp[0], planned[0], atol=1e-3).all()
        assert np.isclose(wp[-1], planned[-1], atol=1e-3).all()
        assert plan["mission"]["items"][0]["command"] == 178


def test_default_run_every_export_read_back_is_clear(default_run):
    """Each waypoint export of the default run (MOOS, ROS, KML, GPX), read back by its own
    reader into the chart frame, judged as flown: clear, within the limits, every thinned
    leg keeping the margin, and equal to the checked waypoints path.json records."""
    import gpxpy
    import yaml

    from engine import safety
    from engine.scenario import build_world, parse_scenario
    from maps.chart import load_grid
    from maps.georef import Georef
    from test_exports import kml_lines_and_points, moos_waypoints, parse_moos, ros_origin
    from tools.exports.moos import MoosLocal

    doc = json.loads((default_run / "path.json").read_text())
    grid = load_grid(CHART)
    world = build_world(parse_scenario(doc["scenario"]), grid)
    gpx = gpxpy.parse((default_run / "path.gpx").read_text())
    kml = kml_lines_and_points((default_run / "path.kml").read_text())
    for k, g in enumerate(doc["goals"]):
        sfx = "" if g["index"] == 1 else f"_goal{g['index']}"
        parsed = parse_moos({f"mission{sfx}.moos": (default_run / f"mission{sfx}.moos").read_text(),
                             f"mission{sfx}.bhv": (default_run / f"mission{sfx}.bhv").read_text()})
        depth = [float(dict(kv)["depth"]) for kind, kv in parsed["behaviours"]
                 if kind == "BHV_ConstantDepth"]
        moos_ll = MoosLocal(parsed["lat0"], parsed["lon0"]).to_latlon(moos_waypoints(parsed))
        ros_text = (default_run / f"path_ros{sfx}.yaml").read_text()
        enu = np.array([[p["pose"]["position"][c] for c in "xyz"]
                        for p in yaml.safe_load(ros_text)["poses"]])
        ros_ll = Georef(*ros_origin(ros_text)).xy_to_latlon(enu[:, [1, 0]])
        read = {
            f"mission{sfx}.bhv": (moos_ll, np.array(depth)),
            f"path_ros{sfx}.yaml": (ros_ll, -enu[:, 2]),
            "path.gpx": (np.array([[p.latitude, p.longitude] for p in gpx.routes[k].points]),
                         -np.array([p.elevation for p in gpx.routes[k].points])),
            "path.kml": (kml[k][1][:, [1, 0]], -kml[k][1][:, 2]),
        }
        planned = np.array([[w["x"], w["y"], w["z"]] for w in g["waypoints"]])
        full = safety.judge_route(world, planned)
        need = min(1.0, full.min_obstacle_gap_m, full.min_land_gap_m) - 0.011
        for name, (ll, z) in read.items():
            wp = np.column_stack([grid.latlon_to_xy(ll), z])
            exp = g["exports"][name]
            assert len(wp) == exp["waypoints"] >= 2, name
            assert np.abs(wp - planned[exp["index"]]).max() < 2e-3, name  # the checked ones
            chk = safety.judge_route(world, wp, step_m=0.5)
            assert chk.feasible, (name, [v.describe() for v in chk.violations])
            assert chk.min_obstacle_gap_m >= need and chk.min_land_gap_m >= need, name


def test_default_run_manifest_matches_the_files(default_run):
    import hashlib

    doc = json.loads((default_run / "path.json").read_text())
    entries = doc["manifest"]["files"]
    names = [e["name"] for e in entries]
    assert names[-1] == "path.json" and set(names) == {p.name for p in default_run.iterdir()}
    for e in entries[:-1]:
        data = (default_run / e["name"]).read_bytes()
        assert e["bytes"] == len(data) and e["sha256"] == hashlib.sha256(data).hexdigest()
    assert doc["feasible"] is True


# --- a user's files are never deleted ---------------------------------------------------------
LOOK_ALIKES = ("path.py", "path.json.bak", "path_notes.txt", "mission_backup.plan",
               "mission.plan.orig", "fig1_bay.png", "fig9_mine.png", "grid.json.old",
               "occupancy.png", "grid.json")


def _plant(folder: Path, names=LOOK_ALIKES) -> dict:
    folder.mkdir(exist_ok=True)
    content = {}
    for n in names:
        (folder / n).write_text(f"the user's {n}")
        content[n] = f"the user's {n}"
    return content


def test_only_our_own_files_are_replaced_or_removed(tmp_path, taichi_arch, capsys):
    """Look-alike names the program never wrote are kept through two runs; of the first
    run's outputs the second run replaces its own, removes the stale one it wrote and the
    user left unchanged, and keeps the one the user edited."""
    out = tmp_path / "out"
    mine = _plant(out)
    goals = [[2245.0, 1605.0, 15.0], [1500.0, 1200.0, 20.0], [1800.0, 800.0, 12.0]]
    args = ["--out", out, "--no-figures", "--no-refine", "-q"]
    code, _, err = run(["--scenario", write_scenario(tmp_path, goals=goals, obstacles=[]),
                        *args], capsys)
    assert code == 0, err
    for n, text in mine.items():
        assert (out / n).read_text() == text, n
    assert {"mission_goal2.plan", "mission_goal3.plan"} <= {p.name for p in out.iterdir()}
    (out / "mission_goal3.plan").write_text("edited by hand")
    code, _, err = run(["--scenario", write_scenario(tmp_path, goals=goals[:1]), *args], capsys)
    assert code == 0, err
    names = {p.name for p in out.iterdir()}
    for n, text in mine.items():
        assert (out / n).read_text() == text, n
    assert "mission_goal2.plan" not in names  # ours, from the earlier run, unchanged
    assert (out / "mission_goal3.plan").read_text() == "edited by hand"
    assert {"path.json", "path.csv", "mission.plan"} <= names
    doc = json.loads((out / "path.json").read_text())
    assert len(doc["goals"]) == 1
    assert not _leftovers(tmp_path)


def test_out_dot_keeps_the_working_folder(tmp_path, taichi_arch, capsys, monkeypatch):
    work = tmp_path / "work"
    mine = _plant(work, ("path.py", "notes.md"))
    scen = write_scenario(tmp_path, goals=[[1500.0, 1200.0, 20.0]])
    monkeypatch.chdir(work)
    code, _, err = run(["--scenario", scen, "--out", ".", "--no-figures", "--no-refine", "-q"],
                       capsys)
    assert code == 0, err
    for n, text in mine.items():
        assert (work / n).read_text() == text
    assert (work / "path.json").exists() and not _leftovers(tmp_path)


def test_grid_only_leaves_an_earlier_plan_alone(tmp_path, taichi_arch, capsys):
    out = tmp_path / "out"
    code, _, err = run(["--scenario", write_scenario(tmp_path), "--out", out, "--no-figures",
                        "--no-refine", "-q"], capsys)
    assert code == 0, err
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, _, err = run([CHART, "--grid-only", "--out", out, "-q"], capsys)
    assert code == 0, err
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {k: after[k] for k in before} == before
    assert {"occupancy.png", "grid.json"} <= set(after)
    grid_doc = json.loads((out / "grid.json").read_text())
    # the bundled chart is georeferenced: occupancy.png gets its world file (+ .prj)
    assert [e["name"] for e in grid_doc["manifest"]["files"]] == [
        "occupancy.pgw", "occupancy.png", "occupancy.prj", "grid.json"]


def test_only_unchanged_files_of_the_last_manifest_are_removed(tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run([CHART, "--grid-only", "--out", out, "-q"], capsys)
    assert code == 0, err
    doc = json.loads((out / "grid.json").read_text())
    # a forged manifest: the user's notes (another hash), a path outside, a hidden name
    (out / "notes.txt").write_text("mine")
    (tmp_path / "escape.txt").write_text("outside")
    doc["manifest"]["files"] += [{"name": "notes.txt", "sha256": "0" * 64},
                                 {"name": "../escape.txt", "sha256": "0" * 64},
                                 {"name": ".hidden", "sha256": "0" * 64}]
    (out / "grid.json").write_text(json.dumps(doc))
    code, _, err = run([CHART, "--grid-only", "--out", out, "-q"], capsys)
    assert code == 0, err
    assert (out / "notes.txt").read_text() == "mine"
    assert (tmp_path / "escape.txt").read_text() == "outside"


# --- the output folder: cross-device, permissions, signals -----------------------------------
def _fake_exdev(monkeypatch):
    """os.replace/os.rename out of a staging folder fail as across file systems (EXDEV),
    as they would between a mounted --out and a staging folder on another device."""
    import errno

    real_replace, real_rename = os.replace, os.rename
    calls = []

    def fake(real):
        def f(src, dst, *a, **k):
            if ".tmp-" in str(src):
                calls.append((str(src), str(dst)))
                raise OSError(errno.EXDEV, "Invalid cross-device link", str(src))
            return real(src, dst, *a, **k)
        return f

    monkeypatch.setattr(os, "replace", fake(real_replace))
    monkeypatch.setattr(os, "rename", fake(real_rename))
    return calls


@pytest.mark.parametrize("existing", [False, True])
def test_a_cross_device_out_works(tmp_path, capsys, monkeypatch, existing):
    out = tmp_path / "out"
    if existing:
        _plant(out, ("notes.txt",))
    calls = _fake_exdev(monkeypatch)
    code, _, err = run([CHART, "--grid-only", "--out", out, "-q"], capsys)
    assert code == 0, err
    assert calls  # the moves did meet EXDEV
    doc = json.loads((out / "grid.json").read_text())
    assert doc["shape"] == [250, 250]
    assert cv2.imread(str(out / "occupancy.png")) is not None
    names = {p.name for p in out.iterdir()}
    grid_files = {"occupancy.png", "occupancy.pgw", "occupancy.prj", "grid.json"}
    assert names == grid_files | ({"notes.txt"} if existing else set())
    assert not _leftovers(tmp_path)


@pytest.mark.parametrize("umask, mode", [(0o022, 0o755), (0o027, 0o750)])
def test_output_folders_follow_the_umask(tmp_path, capsys, umask, mode):
    old = os.umask(umask)
    try:
        code, _, err = run([CHART, "--grid-only", "--out", tmp_path / "out", "-q"], capsys)
    finally:
        os.umask(old)
    assert code == 0, err
    assert (tmp_path / "out").stat().st_mode & 0o777 == mode
    assert (tmp_path / "out" / "grid.json").stat().st_mode & 0o777 == 0o666 & ~umask


PLAN = ROOT / "tools" / "plan_from_chart.py"


def _start(args, **kw):
    return subprocess.Popen([sys.executable, str(PLAN), *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


@pytest.mark.parametrize("sig, existing", [(signal.SIGTERM, True), (signal.SIGINT, False)])
def test_a_signal_while_writing_leaves_nothing_behind(tmp_path, sig, existing):
    """The signal arrives while the figures are being drawn into the staging folder."""
    out = tmp_path / "out"
    if existing:
        _plant(out, ("notes.txt",))
    before = sorted(p.name for p in out.iterdir()) if existing else None
    proc = _start(["--scenario", write_scenario(tmp_path), "--out", out, "-q"])
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if [p for p in tmp_path.rglob("*.tmp-*/path.csv")]:
            break
        time.sleep(0.002)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err
    lines = err.decode().strip().splitlines()
    assert lines == [f"error: interrupted by {signal.Signals(sig).name}: nothing written"]
    if existing:
        assert sorted(p.name for p in out.iterdir()) == before
    else:
        assert not out.exists()
    assert not _leftovers(tmp_path)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_while_planning_leaves_nothing_behind(tmp_path, sig):
    """While planning nothing of ours is on disk: SIGTERM ends the process at once (its
    default action, even inside a kernel compile), SIGINT unwinds with one line. The
    search is made as long as the scenario allows (100 000 generations, ~20 s a goal
    here) so the signal at 4 s lands while planning: at 5000 the whole run planned in
    3.8 s once the start-up got quicker, and SIGTERM found it writing (exit 143)."""
    out = tmp_path / "out"
    proc = _start(["--scenario", write_scenario(tmp_path, planner={**SMALL_PLANNER,
                                                                   "iterations": 100_000}),
                   "--out", out, "-q"])
    time.sleep(4.0)
    assert proc.poll() is None
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    if sig == signal.SIGTERM:
        assert proc.returncode == -signal.SIGTERM and err == b""
    else:
        assert proc.returncode == 130
        assert err.decode().strip().splitlines() == [
            "error: interrupted by SIGINT: nothing written"]
    assert not out.exists() and not _leftovers(tmp_path)


# --- messages: one line, -q silent ------------------------------------------------------------
def _bad_icc_png(tmp_path) -> Path:
    """A chart whose colour profile makes libpng print 'libpng warning: iCCP: ...'."""
    import struct
    import zlib

    img = np.full((64, 64), 255, np.uint8)
    img[:, :20] = 0
    data = cv2.imencode(".png", img)[1].tobytes()
    body = b"x\x00\x00" + zlib.compress(b"bogus profile" * 10)
    chunk = (struct.pack(">I", len(body)) + b"iCCP" + body
             + struct.pack(">I", zlib.crc32(b"iCCP" + body) & 0xFFFFFFFF))
    path = tmp_path / "icc.png"
    path.write_bytes(data[:33] + chunk + data[33:])
    return path


def test_library_noise_stays_off_the_terminal(tmp_path):
    png = _bad_icc_png(tmp_path)
    proc = _start([png, "--grid-only", "--out", tmp_path / "q", "-q"])
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and out == b"" and err == b""  # -q: silent
    proc = _start([png, "--grid-only", "--out", tmp_path / "v", "-v"])
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and b"libpng warning" in err  # -v shows it
    assert out.decode().count("\n") == 1


def test_taichi_warnings_do_not_make_an_error_two_lines(tmp_path):
    """--arch cuda on a machine without it: Taichi prints [W] lines; we print one."""
    proc = _start(["--scenario", write_scenario(tmp_path), "--out", tmp_path / "o",
                   "--arch", "cuda", "-q"])
    out, err = proc.communicate(timeout=300)
    if proc.returncode == 0:  # pragma: no cover - a machine with CUDA
        pytest.skip("this machine has CUDA")
    assert proc.returncode == 2 and out == b""
    lines = err.decode().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --arch cuda"), lines


def test_a_small_plan_with_q_prints_nothing(tmp_path):
    proc = _start(["--scenario", write_scenario(tmp_path, goals=[[1500.0, 1200.0, 20.0]]),
                   "--out", tmp_path / "o", "--no-figures", "-q"])
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert out == b"" and err == b""


def test_warnings_and_c_level_output_are_captured(tmp_path, capfd, monkeypatch):
    """Python warnings and writes to file descriptor 2 during a failing run: one line."""
    import warnings

    def noisy(args):
        warnings.warn("overflow encountered in multiply", RuntimeWarning)
        warnings.warn_explicit("You are unrolling more than 32 iterations", SyntaxWarning,
                               "fitness.py", 590)
        os.write(2, b"[W 12/16/26 06:11:11.592 13074] [misc.py] Arch is not supported\n")
        os.write(1, b"[Taichi] version 1.7.4\n")
        raise plan_from_chart.InputError("scenario.json: start is missing")

    monkeypatch.setattr(plan_from_chart, "run_plan", noisy)
    code = plan_from_chart.main(["--out", str(tmp_path / "o")])
    got = capfd.readouterr()
    assert code == 2
    assert got.err.strip().splitlines() == ["error: scenario.json: start is missing"]
    assert got.out == ""


# --- --version, the program's name, logging, the closed-loop sections -------------------------
def test_version_and_the_program_name(capsys, monkeypatch):
    import importlib.metadata as md

    code, out, err = run(["--version"], capsys)
    assert code == 0 and err == ""
    assert out.strip() == f"auv-plan {md.version('auv-de-planner')}"
    for argv0, prog in (("/usr/local/bin/auv-plan", "auv-plan"),
                        ("tools/plan_from_chart.py", "plan_from_chart.py"),
                        ("-c", "auv-plan")):
        monkeypatch.setattr(sys, "argv", [argv0])
        code, out, _ = run(["--help"], capsys)
        assert code == 0 and out.startswith(f"usage: {prog} ")
    # the script itself, in a fresh process
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "plan_from_chart.py"),
                           "--version"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.startswith("plan_from_chart.py 0."), done


def test_logging_debug_with_v_nothing_with_q(tmp_path, taichi_arch, capsys):
    import logging

    scen = write_scenario(tmp_path, goals=[[2245.0, 1605.0, 15.0]])
    code, _, err = run(["--scenario", scen, "--no-figures", "--no-refine", "--export", "qgc",
                        "--out", tmp_path / "v", "-v"], capsys)
    assert code == 0, err
    assert "debug: tools.plan_cli: mission.plan, goal 1: " in err
    assert "info: tools.plan_cli: mission.plan written" in err
    # the same messages, by level, in grid-only runs (no plan needed)
    grid = [CHART, "--grid-only"]
    code, out, err = run([*grid, "--out", tmp_path / "gv", "-v"], capsys)
    assert code == 0 and "info: tools.plan_from_chart: occupancy.png written" in err
    code, out, err = run([*grid, "--out", tmp_path / "gq", "-q"], capsys)
    assert code == 0 and out == "" and err == ""
    code, out, err = run([*grid, "--out", tmp_path / "gd"], capsys)
    assert code == 0 and err == "" and "->" in out
    # the configuration is undone after a run
    assert logging.getLogger("tools").level == logging.NOTSET
    assert not any(type(h).__name__ == "_StderrHandler" for h in logging.getLogger().handlers)
    code, _, err = run([*grid, "--out", tmp_path / "x", "-v", "-q"], capsys)
    assert code == 2 and "give -v or -q, not both" in err


def test_a_closed_loop_scenario_is_accepted_and_keeps_its_sections(tmp_path, capsys):
    """The planning command takes a campaign's scenario: its closed-loop sections checked,
    then carried into the resolved scenario (path.json) unchanged."""
    from engine.scenario import load_scenario, resolve_scenario
    from maps.chart import load_grid

    src = ROOT / "tests" / "data" / "scenarios" / "closed_loop_small.json"
    sc = resolve_scenario(load_scenario(src), load_grid(CHART)).to_dict()
    data = json.loads(src.read_text())
    for key in ("uncertainty", "sensor", "replan"):
        assert sc[key] == data[key]
    # the command line gets past the scenario (to the --out check, before any planning)
    code, _, err = run(["--scenario", src, "--out", tmp_path / "no" / "such"], capsys)
    assert code == 2 and "its parent folder does not exist" in err, err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**data, "chart": {"image": str(CHART)},
                               "sensor": {"range_m": -3}}))
    code, _, err = run(["--scenario", bad, "--out", tmp_path / "o2"], capsys)
    assert code == 2 and err.count("\n") == 1
    assert "error: bad.json: sensor.range_m must be a non-negative number, got -3" in err
    assert not (tmp_path / "o2").exists()


def test_the_script_leaves_with_its_code_and_a_filled_offline_cache(tmp_path):
    """The script ends without the interpreter's teardown (``plan_from_chart.leave``): its
    exit code still comes out, every file is there, and a first run's compiled kernel is
    in the offline cache (the next process loads it instead of compiling)."""
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=str(tmp_path / "cache"))
    scen = write_scenario(tmp_path, goals=[[2245.0, 1605.0, 15.0]])
    lines = []
    for k in (1, 2):
        done = subprocess.run([sys.executable, str(PLAN), "--scenario", scen, "--no-figures",
                               "--no-refine", "--out", tmp_path / f"out{k}"], cwd=ROOT,
                              env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
        assert (tmp_path / f"out{k}" / "path.json").is_file()
        assert done.stdout.rstrip().splitlines()[-1].startswith("wrote path.json")
        lines.append([ln for ln in done.stdout.splitlines() if ln.startswith("search kernel")])
    assert lines[1] and lines[1][0].endswith("loaded from the offline cache"), lines
    bad = subprocess.run([sys.executable, str(PLAN), "--scenario", tmp_path / "none.json",
                          "--out", tmp_path / "bad"], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith("error: "), bad.stderr
    assert not (tmp_path / "bad").exists()
