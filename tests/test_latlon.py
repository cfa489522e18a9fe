"""Positions given as latitude/longitude, through the scenario and the front door, and every
export of the front door read back by its real reader.

Round trips to a millimetre: lat/lon in -> NED (path.json) -> every export -> lat/lon, on
the bundled chart (WGS-84 world file) and on a UTM GeoTIFF made by the test, with
independent oracles: the world file's own affine, pyproj's UTM and topocentric conversions,
and WGS-84 geodesic distances (pyproj.Geod).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gpxpy
import numpy as np
import pytest
import yaml
from lxml import etree
from pyproj import Transformer

from georef_charts import BUNDLED, utm_sw_corner, write_utm_chart
from test_exports import (GEOD, NAV_PATH_LAYOUT, check_layout, kml_lines_and_points,
                          kml_schema, moos_waypoints, parse_moos, ros_origin, topocentric,
                          utm_oracle)
from engine.scenario import (ScenarioError, build_world, parse_scenario, resolve_positions,
                             resolve_scenario)
from maps.chart import load_grid
from maps.grid import OccupancyGrid
from tools import plan_from_chart
from tools.exports.moos import moos_utm_zone

MM = 1e-3
ROOT = Path(__file__).resolve().parent.parent
SMALL = {"population": 16, "iterations": 6, "control_points": 4, "seed": 2}
# NED places on the bundled chart (start, two goals, an obstacle, a vortex), all in water
START_XY, GOAL_XY = (2095.0, 305.0), [(1500.0, 1200.0), (2245.0, 1605.0)]
OBSTACLE_XY, VORTEX_XY = (1800.0, 800.0), (1200.0, 900.0)


# --- independent oracles: lat/lon -> NED without maps.georef -------------------------------
def world_file_oracle(grid, pgw: Path):
    """lat/lon -> NED from the world file's six numbers (pixel centres, lon/lat degrees)."""
    A, D, B, E, C, F = (float(v) for v in pgw.read_text().split())
    M = np.array([[A, B], [D, E]])
    H = grid.shape[0]
    res = grid.meters_per_pixel

    def f(latlon):
        ll = np.atleast_2d(np.asarray(latlon, float))
        col, row = np.linalg.solve(M, np.stack([ll[:, 1] - C, ll[:, 0] - F])).reshape(2, -1)
        return np.stack([(H - row - 0.5) * res, (col + 0.5) * res], -1)

    return f


def utm_oracle_ned(grid, west, north, pixel_m=10.0, epsg=32621):
    """lat/lon -> NED on the UTM GeoTIFF: pyproj to UTM, then the tiepoint and pixel size."""
    t = Transformer.from_crs(4326, epsg, always_xy=True)
    H = grid.shape[0]
    res = grid.meters_per_pixel

    def f(latlon):
        ll = np.atleast_2d(np.asarray(latlon, float))
        e, n = t.transform(ll[:, 1], ll[:, 0])
        col, row = (np.asarray(e) - west) / pixel_m - 0.5, (north - np.asarray(n)) / pixel_m - 0.5
        return np.stack([(H - row - 0.5) * res, (col + 0.5) * res], -1)

    return f


@pytest.fixture(scope="module", params=["wgs84_world_file", "utm_geotiff"])
def chart(request, tmp_path_factory):
    """(image path, grid, oracle lat/lon -> NED, CRS name)."""
    if request.param == "wgs84_world_file":
        grid = load_grid(BUNDLED)
        return BUNDLED, grid, world_file_oracle(grid, Path(BUNDLED).with_suffix(".pgw")), \
            "WGS 84"
    path = write_utm_chart(tmp_path_factory.mktemp("utm"))
    grid = load_grid(path)
    e0, n0 = utm_sw_corner()
    return path, grid, utm_oracle_ned(grid, e0, n0 + grid.shape[0] * 10.0), \
        "WGS 84 / UTM zone 21N"


def _ll(grid, xy):
    return [float(v) for v in grid.xy_to_latlon(np.array(xy, float))]


def _dist(ll_a, ll_b):
    a, b = np.atleast_2d(ll_a), np.atleast_2d(ll_b)
    return GEOD.inv(a[:, 1], a[:, 0], b[:, 1], b[:, 0])[2]


# --- the scenario -------------------------------------------------------------------------
def test_latlon_positions_are_placed_on_the_chart_to_a_millimetre(chart):
    image, grid, oracle, _ = chart
    start, g1 = _ll(grid, START_XY), _ll(grid, GOAL_XY[0])
    obs, vort = _ll(grid, OBSTACLE_XY), _ll(grid, VORTEX_XY)
    data = {
        "chart": {"image": str(image)},
        "start": {"lat": start[0], "lon": start[1], "depth": 10},
        "goals": [{"lat": g1[0], "lon": g1[1], "depth": 20}, [2245.0, 1605.0, 15.0]],
        "current": {"vortices": [{"lat": vort[0], "lon": vort[1], "strength": 400,
                                  "radius": 150}]},
        "obstacles": [{"type": "moving", "lat": obs[0], "lon": obs[1], "radius": 20,
                       "velocity": [0.1, 0.0]},
                      {"type": "static", "x": 1900.0, "y": 500.0, "radius": 15}],
    }
    sc = parse_scenario(data, source="ll.json")
    assert sc.pending_latlon
    res = resolve_scenario(sc, grid)
    placed = res.scenario
    assert not placed.pending_latlon
    for got, ll in ((placed.start[:2], start), (placed.goals[0][:2], g1),
                    ((res.moving[0].x, res.moving[0].y), obs),
                    ((res.vortices[0].x, res.vortices[0].y), vort)):
        assert np.abs(np.asarray(got) - oracle(ll)[0]).max() < MM
    assert placed.start[2] == 10.0 and placed.goals[1] == (2245.0, 1605.0, 15.0)
    assert res.moving[0].velocity == (0.1, 0.0) and res.static[0].x == 1900.0
    # the resolved dict is NED, with the lat/lon given beside, and parses to the same world
    d = res.to_dict()
    assert d["start"] == list(placed.start)
    assert d["positions_latlon"]["start"] == {"lat": start[0], "lon": start[1], "depth": 10.0}
    assert set(d["positions_latlon"]) == {"start", "goals[0]", "current.vortices[0]",
                                         "obstacles.items[1]"}  # static first, then moving
    assert d["obstacles"]["items"][1]["type"] == "moving"
    w1, w2 = build_world(sc, grid), build_world(parse_scenario(json.loads(json.dumps(d))), grid)
    assert np.array_equal(w1.obstacles.center, w2.obstacles.center)
    assert np.array_equal(w1.current.u_north, w2.current.u_north)
    assert resolve_positions(placed, grid) is placed  # idempotent


def test_latlon_errors_are_one_line_and_say_why(chart):
    image, grid, _, _ = chart
    la0, lo0 = grid.georef.lat0_deg, grid.georef.lon0_deg
    base = {"start": [2095.0, 305.0, 10.0], "goal": [1500.0, 1200.0, 20.0]}
    off = parse_scenario({**base, "goal": {"lat": la0 + 0.2, "lon": lo0, "depth": 5}},
                         source="s.json")
    with pytest.raises(ScenarioError, match=r"^s.json: goal \(lat [\d.]+, lon -[\d.]+\) is off "
                                            r"the chart, which covers lat 49\.0\d+ to 49\.0\d+, "
                                            r"lon -58\.1\d+ to -58\.1\d+$"):
        build_world(off, grid)
    sign = parse_scenario({**base, "obstacles": [{"type": "static", "lat": la0 + 0.01,
                                                  "lon": -lo0, "radius": 5}]}, source="s.json")
    with pytest.raises(ScenarioError, match=r"^s.json: obstacles\[0\] \(lat .*\) is off the chart"):
        resolve_scenario(sign, grid)
    bare = OccupancyGrid(grid.free, grid.meters_per_pixel)
    ll = parse_scenario({**base, "start": {"lat": la0 + 0.01, "lon": lo0 + 0.01, "depth": 5}},
                        source="s.json")
    with pytest.raises(ScenarioError, match=r"^s.json: start is given as latitude/longitude, "
                                            r"but the chart is not georeferenced"):
        build_world(ll, bare)


@pytest.mark.parametrize("data, message", [
    ({"start": {"lat": 95, "lon": 1, "depth": 3}, "goal": [1, 2, 3]},
     r"start.lat must be in \[-90, 90\] deg, got 95"),
    ({"start": {"lat": 45, "lon": 1}, "goal": [1, 2, 3]}, r"start.depth is missing"),
    ({"start": {"lat": 45, "lon": 1, "depth": 2, "x": 4}, "goal": [1, 2, 3]},
     r"start.x is not a known key"),
    ({"start": [1, 2, 3], "goal": [1, 2, 5],
      "obstacles": [{"type": "static", "x": 1, "lat": 45, "lon": 3, "radius": 2}]},
     r"obstacles\[0\]: give x, y \(NED metres\) or lat, lon \(degrees\), not both"),
    ({"start": [1, 2, 3], "goal": [1, 2, 5],
      "current": {"vortices": [{"lat": 45, "strength": 1, "radius": 9}]}},
     r"current.vortices\[0\].lon is missing"),
    ({"start": [1, 2, 3], "goal": [1, 2, 5], "sensor": [1]}, r"sensor must be an object"),
])
def test_bad_latlon_fields_are_named(data, message):
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(data, source="scenario.json")


# --- the front door: lat/lon in, every export out and read back ------------------------------
def _front_door(tmp_path, image, grid, extra=()):
    g2 = _ll(grid, GOAL_XY[1])
    scen = tmp_path / "ll.json"
    scen.write_text(json.dumps({
        "chart": {"image": str(image)},
        "start": [0.0, 0.0, 0.0],  # replaced by --start-latlon
        "goals": [{"lat": 0.0, "lon": 0.0, "depth": 1.0}],  # replaced by the command line
        "current": {"vortices": [dict(zip(("lat", "lon"), _ll(grid, VORTEX_XY)),
                                      strength=300, radius=150)]},
        "obstacles": [{"type": "static", **dict(zip(("lat", "lon"), _ll(grid, OBSTACLE_XY))),
                       "radius": 25, "sigma": 3}],
        "planner": SMALL}))
    start, g1 = _ll(grid, START_XY), _ll(grid, GOAL_XY[0])
    out = tmp_path / "out"
    argv = ["--scenario", scen, "--out", out, "--no-refine", "--no-figures", "-q",
            "--start-latlon", f"{start[0]!r},{start[1]!r},10",
            "--goal-latlon", f"{g1[0]!r},{g1[1]!r},20", "--goal", "2245,1605,15",
            *extra]
    # the command as a user runs it, in a fresh process (each plan holds Taichi fields, and a
    # process has room for about 500 field trees: the test session's is kept for the rest)
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "plan_from_chart.py"),
                           *[str(a) for a in argv]], capture_output=True, text=True,
                          timeout=600)
    assert done.stderr == "", done.stderr
    ends = [(start, 10.0), (g1, 20.0), (g2, 15.0)]
    return done.returncode, out, ends


def test_front_door_latlon_in_every_export_out_to_a_millimetre(chart, tmp_path):
    image, grid, oracle, crs = chart
    code, out, ((start, z0), *goals) = _front_door(tmp_path, image, grid,
                                                   ["--export", "all"])
    assert code == 0
    doc = json.loads((out / "path.json").read_text())
    names = {p.name for p in out.iterdir()}
    assert names == {"path.json", "path.csv", "path.geojson", "mission.plan",
                     "mission_goal2.plan", "mission.moos", "mission.bhv", "mission_goal2.moos",
                     "mission_goal2.bhv", "path_ros.yaml", "path_ros_goal2.yaml", "path.kml",
                     "path.gpx"}
    assert {e["name"] for e in doc["manifest"]["files"]} == names
    assert doc["export_formats"]["written"] == ["moos", "ros", "kml", "gpx", "geojson", "qgc"]
    assert doc["chart"]["georeference"]["crs"] == crs
    assert crs in doc["chart"]["georeference"]["conversion"]
    # NED in path.json, from the lat/lon given (oracle), and the lat/lon kept beside
    sc = doc["scenario"]
    assert np.abs(np.array(sc["start"][:2]) - oracle(start)[0]).max() < MM
    assert np.abs(np.array(sc["goals"][0][:2]) - oracle(goals[0][0])[0]).max() < MM
    assert sc["goals"][1] == [2245.0, 1605.0, 15.0]
    assert sc["positions_latlon"]["start"] == {"lat": start[0], "lon": start[1], "depth": 10.0}
    assert set(sc["positions_latlon"]) == {"start", "goals[0]", "obstacles.items[0]",
                                          "current.vortices[0]"}
    v = sc["current"]["vortices"][0]
    assert np.abs(np.array([v["x"], v["y"]]) - oracle(_ll(grid, VORTEX_XY))[0]).max() < MM

    errors = {}  # export -> largest distance of its start/goal from the lat/lon given (m)
    ends = [(start, z0, g) for g in goals]  # per goal: its start and its end

    def record(name, first, last, k):
        (s, zs, (g, zg)) = ends[k]
        d = max(_dist(first, s)[0], _dist(last, g)[0])
        errors[name] = max(errors.get(name, 0.0), d)

    for k, g in enumerate(doc["goals"]):
        dense = np.array([[w["x"], w["y"], w["z"]] for w in g["waypoints"]])
        # QGroundControl
        plan = json.loads((out / ("mission.plan" if k == 0 else "mission_goal2.plan")).read_text())
        wp = [it["params"][4:7] for it in plan["mission"]["items"] if it["command"] == 16]
        record("qgc", wp[0][:2], wp[-1][:2], k)
        assert wp[0][2] == -z0 and wp[-1][2] == -ends[k][2][1]
        assert len(wp) == g["exports"]["mission.plan" if k == 0 else "mission_goal2.plan"][
            "waypoints"]
        # MOOS-IvP: the points are the checked waypoints in MOOS local UTM (pyproj oracle)
        stem = "mission" if k == 0 else "mission_goal2"
        parsed = parse_moos({f"{stem}.moos": (out / f"{stem}.moos").read_text(),
                             f"{stem}.bhv": (out / f"{stem}.bhv").read_text()})
        fwd, inv = utm_oracle(parsed["lat0"], parsed["lon0"],
                              moos_utm_zone(parsed["lat0"], parsed["lon0"]))
        pts = moos_waypoints(parsed)
        record("moos", inv(pts[:1])[0], inv(pts[-1:])[0], k)
        exp = g["exports"][f"{stem}.bhv"]
        checked = dense[exp["index"]]  # the checked waypoints (path.json keeps mm)
        assert len(pts) == exp["waypoints"] == len(checked)
        assert np.abs(pts - fwd(grid.xy_to_latlon(checked[:, :2]))).max() < 1.5 * MM
        depths = [float(dict(kv)["depth"]) for kind, kv in parsed["behaviours"]
                  if kind == "BHV_ConstantDepth"]
        assert np.abs(np.array(depths) - checked[:, 2]).max() < MM
        # ROS 2 nav_msgs/Path: ENU about the SW corner (PROJ topocentric oracle)
        text = (out / ("path_ros.yaml" if k == 0 else "path_ros_goal2.yaml")).read_text()
        msg = yaml.safe_load(text)
        check_layout(msg, NAV_PATH_LAYOUT)
        pos = np.array([[p["pose"]["position"][c] for c in "xyz"] for p in msg["poses"]])
        topo = topocentric(*ros_origin(text))
        for i, (ll, z) in ((0, (start, z0)), (-1, ends[k][2])):
            e, n, _ = topo.transform(ll[1], ll[0], 0.0)
            errors["ros"] = max(errors.get("ros", 0.0), float(np.hypot(pos[i, 0] - e,
                                                                        pos[i, 1] - n)))
            assert abs(pos[i, 2] + z) < MM
    # GPX (gpxpy): a route and a track per goal
    gpx = gpxpy.parse((out / "path.gpx").read_text())
    assert [r.name for r in gpx.routes] == ["goal 1", "goal 2"]
    for k, (rte, trk) in enumerate(zip(gpx.routes, gpx.tracks)):
        for name, pts in (("gpx rte", rte.points), ("gpx trk", trk.segments[0].points)):
            record(name, (pts[0].latitude, pts[0].longitude),
                   (pts[-1].latitude, pts[-1].longitude), k)
            assert pts[0].elevation == -z0
    # KML (fastkml, and lxml against the KML 2.2 schema)
    text = (out / "path.kml").read_text()
    assert kml_schema().validate(etree.fromstring(text.encode()))
    for k, (name, line, (first, last)) in enumerate(kml_lines_and_points(text)):
        assert name == f"goal {k + 1}"
        record("kml", line[0][[1, 0]], line[-1][[1, 0]], k)
        record("kml", first[[1, 0]], last[[1, 0]], k)
    # GeoJSON
    gj = json.loads((out / "path.geojson").read_text())
    lines = [f for f in gj["features"] if f["geometry"]["type"] == "LineString"]
    for k, f in enumerate(lines):
        c = f["geometry"]["coordinates"]
        record("geojson", c[0][1::-1], c[-1][1::-1], k)
    print(f"\n{crs}: largest start/goal distance from the lat/lon given, per export (mm): "
          + ", ".join(f"{k} {1000 * v:.3f}" for k, v in sorted(errors.items())))
    assert set(errors) == {"qgc", "moos", "ros", "gpx rte", "gpx trk", "kml", "geojson"}
    assert max(errors.values()) < MM


def test_front_door_without_georeference(tmp_path, taichi_arch):
    """An ungeoreferenced chart: ros only (chart frame) by default; lat/lon and the
    lat/lon exports are one-line errors before any work."""
    import cv2

    img = np.full((120, 120), 255, np.uint8)
    img[:, :40] = 0
    plain = tmp_path / "plain.png"
    cv2.imwrite(str(plain), img)
    scen = tmp_path / "plain.json"
    scen.write_text(json.dumps({"chart": {"image": str(plain), "meters_per_pixel": 10},
                                "start": [600.0, 1000.0, 5.0], "goal": [300.0, 1100.0, 5.0],
                                "planner": SMALL}))
    out = tmp_path / "out"
    assert plan_from_chart.main(["--scenario", str(scen), "--out", str(out), "--no-figures",
                                 "--no-refine", "-q"]) == 0
    assert {p.name for p in out.iterdir()} == {"path.json", "path.csv", "path_ros.yaml"}
    doc = json.loads((out / "path.json").read_text())
    assert doc["export_formats"]["written"] == ["ros"]
    assert set(doc["export_formats"]["left_out"]) == {"moos", "kml", "gpx", "geojson", "qgc"}
    text = (out / "path_ros.yaml").read_text()
    assert "no georeference" in text
    msg = yaml.safe_load(text)
    check_layout(msg, NAV_PATH_LAYOUT)
    first = msg["poses"][0]["pose"]["position"]
    assert (first["x"], first["y"], first["z"]) == (1000.0, 600.0, -5.0)  # east, north, up


@pytest.mark.parametrize("extra, needle", [
    (["--export", "kml,gpx"], "--export kml,gpx: these need latitude/longitude, and the chart "
                              "plain.png is not georeferenced"),
    (["--start-latlon", "49.04,-58.13,10"], "--start-latlon is given as latitude/longitude, "
                                            "but the chart is not georeferenced"),
    (["--goal-latlon", "49.04,-58.13,10"], "--goal-latlon is given as latitude/longitude"),
])
def test_latlon_on_a_plain_chart_is_one_line(tmp_path, capsys, extra, needle):
    import cv2

    img = np.full((120, 120), 255, np.uint8)
    img[:, :40] = 0
    cv2.imwrite(str(tmp_path / "plain.png"), img)
    scen = tmp_path / "plain.json"
    scen.write_text(json.dumps({"chart": {"image": "plain.png"}, "start": [600.0, 1000.0, 5.0],
                                "goal": [300.0, 1100.0, 5.0], "planner": SMALL}))
    code = plan_from_chart.main(["--scenario", str(scen), "--out", str(tmp_path / "out"),
                                 *extra])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("extra, needle", [
    (["--start-latlon", "49.1,-58.13,10"], "--start-latlon (lat 49.100000, lon -58.130000) is "
                                           "off the chart, which covers lat 49.028"),
    (["--goal-latlon", "49.04,58.13,10"], "--goal-latlon (lat 49.040000, lon 58.130000) is off "
                                          "the chart"),
    (["--goal", "2245,1605,15", "--goal-latlon", "49.1,-58.13,10"],
     "--goal-latlon (goal 2) (lat 49.100000, lon -58.130000) is off the chart"),
    (["--start-latlon", "95,-58.13,10"], "--start-latlon: latitude 95 is outside [-90, 90]"),
    (["--start-latlon", "49.04,-58.13"], "--start-latlon must be three finite numbers"),
    (["--start-latlon", "a,b,c"], "--start-latlon must be LAT,LON,DEPTH"),
    (["--start", "2095,305,10", "--start-latlon", "49.04,-58.13,10"],
     "give --start or --start-latlon, not both"),
    (["--export", "kmz"], "--export: unknown format 'kmz' (choose from moos, ros, kml, gpx, "
                          "geojson, qgc, all, none)"),
    (["--export", "all,kml"], "--export: all goes alone"),
    (["--export", ","], "--export is empty"),
    (["--start-latlon", "49.047097,-58.139919,10", "--goal-latlon",
      "49.0471,-58.13992,10"], "is at the start"),
])
def test_bad_latlon_and_export_options(tmp_path, capsys, extra, needle):
    code = plan_from_chart.main(["--out", str(tmp_path / "out"), "--no-figures", *extra])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "out").exists()


def test_export_none_and_a_chosen_few(tmp_path, taichi_arch):
    """One plan, written with --export none, a chosen few, then another few into the same
    folder (one plan for all: every plan in a process holds Taichi fields)."""
    from engine.mission import plan_mission
    from tools.plan_cli import parse_exports, write_mission

    assert parse_exports("GPX, moos") == ("moos", "gpx") and parse_exports("none") == ()
    assert parse_exports("all") is None and parse_exports(None) is None
    sc = parse_scenario({"chart": {"image": str(BUNDLED)}, "start": [2095.0, 305.0, 10.0],
                         "goal": [2245.0, 1605.0, 15.0], "planner": SMALL})
    mission = plan_mission(sc, refine=False)

    def write(folder, formats):
        return write_mission(mission, tmp_path / folder, figures=False,
                             formats=formats)

    assert write("a", ()) == ["path.json", "path.csv"]
    assert {p.name for p in (tmp_path / "a").iterdir()} == {"path.json", "path.csv"}
    write("b", parse_exports("GPX, moos"))
    assert {p.name for p in (tmp_path / "b").iterdir()} == {
        "path.json", "path.csv", "path.gpx", "mission.moos", "mission.bhv"}
    # a later run into the same folder removes the earlier run's exports it does not write
    write("b", ["ros"])
    assert {p.name for p in (tmp_path / "b").iterdir()} == {"path.json", "path.csv",
                                                            "path_ros.yaml"}
