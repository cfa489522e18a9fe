"""The front door: tools/plan_from_chart.py in planning mode, its files, its bad-input errors."""

from __future__ import annotations

import json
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
                "fig2_current.png", "fig3_scenario.png", "fig4_3d.png",
                "fig5_convergence.png", "fig6_kinematics.png"}
    assert expected <= names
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
    assert 2 <= len(items) <= 60
    doc = json.loads((planned / "path.json").read_text())
    wps = doc["goals"][0]["waypoints"]
    for n, it in enumerate(items, start=1):
        assert it["type"] == "SimpleItem" and it["command"] == 16 and it["frame"] == 3
        assert it["doJumpId"] == n
        lat, lon, alt = it["params"][4:7]
        assert -90 <= lat <= 90 and -180 <= lon <= 180
        assert alt == it["Altitude"] <= 0  # altitude = -depth
    assert items[0]["Altitude"] == pytest.approx(-wps[0]["z"], abs=1e-3)
    assert items[-1]["Altitude"] == pytest.approx(-wps[-1]["z"], abs=1e-3)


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


BAD = {
    "missing image": (dict(chart={"image": "nope.png"}), "nope.png"),
    "malformed json": ("{not json", "not valid JSON"),
    "wrong type": (dict(vehicle={"speed": "fast"}), "vehicle.speed"),
    "start on land": (dict(start=[1500.0, 2400.0, 10.0]), "start"),
    "goal off chart": (dict(goals=[[1500.0, 9000.0, 10.0]]), "goal"),
    "current too strong": (dict(current={"uniform": [4.0, 0.0]}), "current"),
    "negative radius": (dict(obstacles=[{"type": "static", "x": 1, "y": 1, "radius": -3}]),
                        "radius"),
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
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert needle in lines[0]
    assert "Traceback" not in err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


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


def test_existing_out_dir_keeps_other_files_and_loses_stale_outputs(tmp_path, taichi_arch,
                                                                     capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "mission_goal2.plan").write_text("from an earlier two-goal run")
    scen = write_scenario(tmp_path, goals=[[2245.0, 1605.0, 15.0]])
    code, _, err = run(["--scenario", scen, "--out", out, "--no-figures", "--no-refine", "-q"],
                       capsys)
    assert code == 0, err
    names = {p.name for p in out.iterdir()}
    assert "notes.txt" in names and (out / "notes.txt").read_text() == "mine"
    assert "mission_goal2.plan" not in names  # a goal not planned this time
    assert {"path.json", "path.csv", "mission.plan"} <= names
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.tmp")]


def test_out_that_is_a_file(tmp_path, capsys):
    scen = write_scenario(tmp_path)
    target = tmp_path / "taken"
    target.write_text("x")
    code, _, err = run(["--scenario", scen, "--out", target], capsys)
    assert code == 2 and "not a folder" in err and target.read_text() == "x"
