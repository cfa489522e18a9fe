"""Exports (tools/exports/): MOOS-IvP, ROS nav_msgs/Path YAML, KML, GPX.

Each export is read back by a real reader (gpxpy; fastkml and lxml against the KML 2.2
schema that fastkml ships; PyYAML + the nav_msgs/Path field layout; MOOS's file syntax),
and lat/lon goes in -> NED -> every export -> lat/lon to a millimetre, with pyproj as the
oracle, on a WGS-84 world file chart and on a UTM GeoTIFF made by the test.
"""

from __future__ import annotations

import pathlib
import re
from datetime import datetime, timedelta, timezone

import gpxpy
import numpy as np
import pytest
import yaml
from fastkml import kml as fkml
from lxml import etree
from pyproj import Geod, Transformer

from georef_charts import BUNDLED, write_utm_chart
from maps.chart import load_grid
from maps.georef import Georef
from maps.grid import OccupancyGrid
from tools.exports import ExportError, Route
from tools.exports.gpx import gpx_text
from tools.exports.kml import kml_text
from tools.exports.moos import MoosLocal, moos_files, moos_utm_zone
from tools.exports.ros import ros_path_yaml

GEOD = Geod(ellps="WGS84")
MM = 1e-3
DEPART = datetime(2026, 12, 16, 6, 0, 0, tzinfo=timezone.utc)


@pytest.fixture(scope="module", params=["wgs84_world_file", "utm_geotiff"])
def chart(request, tmp_path_factory):
    if request.param == "wgs84_world_file":
        return load_grid(BUNDLED)
    return load_grid(write_utm_chart(tmp_path_factory.mktemp("utm")))


def _latlon_in(grid, n=25, seed=0):
    """Lat/lon waypoints over the chart (what a user would give), and depths."""
    rng = np.random.default_rng(seed)
    xm, ym = grid.extent_m
    xy = np.cumsum(rng.uniform(-1, 1, (n, 2)), axis=0)
    xy = (xy - xy.min(0)) / np.ptp(xy, axis=0) * [0.9 * xm, 0.9 * ym] + [0.05 * xm, 0.05 * ym]
    ll = grid.xy_to_latlon(xy)
    return ll, rng.uniform(1.0, 60.0, n)


def _route_from_latlon(grid, ll, depth, name="goal 1"):
    xy = grid.latlon_to_xy(ll)
    xyz = np.column_stack([xy, depth])
    t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1) / 2.7)])
    return Route(xyz, t, name=name)


def _dist_m(ll_a, ll_b):
    ll_a, ll_b = np.asarray(ll_a, float), np.asarray(ll_b, float)
    return GEOD.inv(ll_a[:, 1], ll_a[:, 0], ll_b[:, 1], ll_b[:, 0])[2]


# --- readers (independent of the writers) --------------------------------------------------
def parse_moos(files: dict[str, str]):
    """LatOrigin/LongOrigin, the pHelmIvP behaviours file and domains from the .moos; the
    behaviours from the .bhv (MOOS syntax: 'Behavior = TYPE { key = value ... }', // comments)."""
    (moos_name, moos), = [(k, v) for k, v in files.items() if k.endswith(".moos")]
    strip = lambda s: re.sub(r"//.*", "", s)  # noqa: E731
    conf = dict(re.findall(r"^\s*(\w+)\s*=\s*(\S+)\s*$", strip(moos), re.M))
    helm = re.search(r"ProcessConfig\s*=\s*pHelmIvP\s*\{(.*?)\}", strip(moos), re.S).group(1)
    helm_kv = re.findall(r"^\s*(\w+)\s*=\s*(.+?)\s*$", helm, re.M)
    bhv_name = dict(helm_kv)["behaviors"]
    bhv = strip(files[bhv_name])
    behaviours = []
    for kind, body in re.findall(r"Behavior\s*=\s*(\w+)\s*\{(.*?)\}", bhv, re.S):
        kv = re.findall(r"^\s*(\w+)\s*=\s*(.+?)\s*$", body, re.M)
        behaviours.append((kind, kv))
    return {"lat0": float(conf["LatOrigin"]), "lon0": float(conf["LongOrigin"]),
            "domains": [v for k, v in helm_kv if k == "domain"], "behaviours": behaviours,
            "initialize": re.findall(r"^\s*initialize\s+(.+?)\s*$", bhv, re.M)}


def moos_waypoints(parsed) -> np.ndarray:
    (kv,) = [kv for kind, kv in parsed["behaviours"] if kind == "BHV_Waypoint"]
    points = dict(kv)["points"]
    return np.array([[float(v) for v in p.split(",")] for p in points.split(":")])


def utm_oracle(lat0, lon0, zone):
    """MOOS's LatLong2LocalUTM, rebuilt from pyproj's UTM CRS (EPSG 326zz/327zz)."""
    epsg = (32600 if lat0 >= 0 else 32700) + zone
    t = Transformer.from_crs(4326, epsg, always_xy=True)
    e0, n0 = t.transform(lon0, lat0)

    def fwd(ll):
        e, n = t.transform(ll[:, 1], ll[:, 0])
        return np.stack([e - e0, n - n0], -1)

    def inv(xy):
        lon, lat = t.transform(xy[:, 0] + e0, xy[:, 1] + n0, direction="INVERSE")
        return np.stack([lat, lon], -1)

    return fwd, inv


def topocentric(lat0, lon0):
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart "
        f"+ellps=WGS84 +step +proj=topocentric +ellps=WGS84 +lat_0={lat0!r} +lon_0={lon0!r} +h_0=0")


NAV_PATH_LAYOUT = {"header": {"stamp": {"sec": int, "nanosec": int}, "frame_id": str},
                   "poses": [{"header": {"stamp": {"sec": int, "nanosec": int}, "frame_id": str},
                              "pose": {"position": {"x": float, "y": float, "z": float},
                                       "orientation": {"x": float, "y": float, "z": float,
                                                       "w": float}}}]}
"""nav_msgs/msg/Path: std_msgs/Header header (builtin_interfaces/Time stamp {int32 sec,
uint32 nanosec}, string frame_id), geometry_msgs/PoseStamped[] poses (Header header,
geometry_msgs/Pose pose {Point position {float64 x, y, z}, Quaternion orientation
{float64 x, y, z, w}})."""


def check_layout(value, layout, where="msg"):
    """Exactly the message's fields, of its types (what rosidl's set_message_fields needs)."""
    if isinstance(layout, dict):
        assert isinstance(value, dict) and set(value) == set(layout), f"{where}: {value!r}"
        for k in layout:
            check_layout(value[k], layout[k], f"{where}.{k}")
    elif isinstance(layout, list):
        assert isinstance(value, list) and value, f"{where}: not a non-empty list"
        for i, v in enumerate(value):
            check_layout(v, layout[0], f"{where}[{i}]")
    elif layout is float:
        assert isinstance(value, (int, float)) and not isinstance(value, bool), where
    else:
        assert isinstance(value, layout) and not isinstance(value, bool), where


def ros_origin(text):
    m = re.search(r"^# origin: lat=(\S+), lon=(\S+), h=0", text, re.M)
    return float(m.group(1).rstrip(",")), float(m.group(2).rstrip(","))


def kml_schema():
    import fastkml

    return etree.XMLSchema(etree.parse(str(pathlib.Path(fastkml.__file__).parent / "schema"
                                           / "ogckml22.xsd")))


def kml_lines_and_points(text):
    """Via fastkml: [(folder name, LineString coords (K, 3), [Point coords (3,)...])]."""
    doc = fkml.KML.from_string(text.encode())
    (document,) = doc.features
    out = []
    for folder in document.features:
        placemarks = list(folder.features)
        line = np.array(placemarks[0].geometry.coords)
        points = [np.array(p.geometry.coords)[0] for p in placemarks[1:]]
        out.append((folder.name, line, points))
    return out


# --- round trips on both charts --------------------------------------------------------------
def test_every_export_round_trips_latlon_to_a_millimetre(chart):
    ll_in, depth = _latlon_in(chart)
    route = _route_from_latlon(chart, ll_in, depth)

    # GPX (gpxpy): route and track points
    g = gpxpy.parse(gpx_text(route, chart, departure=DEPART))
    for pts in (g.routes[0].points, g.tracks[0].segments[0].points):
        ll = np.array([[p.latitude, p.longitude] for p in pts])
        assert _dist_m(ll, ll_in).max() < MM
        assert np.abs(np.array([p.elevation for p in pts]) + depth).max() < MM

    # KML (fastkml)
    (_, line, (start, goal)), = kml_lines_and_points(kml_text(route, chart))
    assert _dist_m(line[:, [1, 0]], ll_in).max() < MM
    assert np.abs(line[:, 2] + depth).max() < MM

    # ROS (PyYAML): ENU of the input lat/lon by PROJ's topocentric conversion
    text = ros_path_yaml(route, chart, departure=DEPART)
    lat0, lon0 = ros_origin(text)
    msg = yaml.safe_load(text)
    pos = np.array([[p["pose"]["position"][k] for k in "xyz"] for p in msg["poses"]])
    e, n, _ = topocentric(lat0, lon0).transform(ll_in[:, 1], ll_in[:, 0], np.zeros(len(ll_in)))
    assert np.abs(pos[:, :2] - np.stack([e, n], -1)).max() < MM
    assert np.abs(pos[:, 2] + depth).max() < MM
    back = Georef(lat0, lon0).xy_to_latlon(pos[:, [1, 0]])
    assert _dist_m(back, ll_in).max() < MM

    # MOOS: points are the input lat/lon in MOOS local UTM about LatOrigin/LongOrigin
    parsed = parse_moos(moos_files(route, chart, speed_mps=2.7))
    pts = moos_waypoints(parsed)
    fwd, inv = utm_oracle(parsed["lat0"], parsed["lon0"], moos_utm_zone(parsed["lat0"],
                                                                        parsed["lon0"]))
    assert np.abs(pts - fwd(ll_in)).max() < MM
    assert _dist_m(inv(pts), ll_in).max() < MM


def test_moos_points_equal_the_path_in_moos_local_coordinates(chart):
    ll_in, depth = _latlon_in(chart, n=12, seed=3)
    route = _route_from_latlon(chart, ll_in, depth, name="goal 2")
    files = moos_files(route, chart, speed_mps=3.0, bhv_name="mission_goal2.bhv")
    assert sorted(files) == ["mission_goal2.bhv", "mission_goal2.moos"]
    parsed = parse_moos(files)
    # the origin is the chart's SW corner
    assert (parsed["lat0"], parsed["lon0"]) == pytest.approx(
        (chart.georef.lat0_deg, chart.georef.lon0_deg), abs=1e-9)
    local = MoosLocal(parsed["lat0"], parsed["lon0"])
    assert np.abs(moos_waypoints(parsed) - local.from_latlon(chart.xy_to_latlon(route.xyz[:, :2]))
                  ).max() < 1e-4
    # one depth behaviour per waypoint, on WPT_INDEX, at that waypoint's depth
    depths = [kv for kind, kv in parsed["behaviours"] if kind == "BHV_ConstantDepth"]
    assert len(depths) == len(route.xyz)
    for k, kv in enumerate(depths):
        conds = [v for key, v in kv if key == "condition"]
        assert f"WPT_INDEX == {k}" in conds and "DEPLOY = true" in conds
        assert float(dict(kv)["depth"]) == pytest.approx(route.xyz[k, 2], abs=1e-3)
    (wp,) = [dict(kv) for kind, kv in parsed["behaviours"] if kind == "BHV_Waypoint"]
    assert float(wp["speed"]) == 3.0 and wp["repeat"] == "0"
    # the helm's domains cover the speed and every depth
    dom = {d.split(":")[0]: [float(v) for v in d.split(":")[1:]] for d in parsed["domains"]}
    assert dom["speed"][1] >= 3.0 and dom["depth"][1] >= route.xyz[:, 2].max()
    assert "DEPLOY = false" in parsed["initialize"]


def test_moos_zone_rule_and_origin_checks():
    assert moos_utm_zone(49.03, -58.14) == 21
    assert moos_utm_zone(60.0, 5.0) == 32  # Norway's wide zone 32V
    assert moos_utm_zone(78.0, 15.0) == 33  # Svalbard
    assert moos_utm_zone(-33.9, 18.4) == 34
    south = MoosLocal(-33.9, 18.4)
    assert "+south" in south.proj
    xy = south.from_latlon(np.array([[-33.89, 18.41]]))
    assert xy[0, 0] > 0 and xy[0, 1] > 0  # north-east of the origin
    with pytest.raises(ExportError, match="UTM range"):
        MoosLocal(85.0, 10.0)


# --- ROS -------------------------------------------------------------------------------------
def test_ros_path_has_the_nav_msgs_layout_and_quaternions_along_the_legs(chart):
    ll_in, depth = _latlon_in(chart, n=10, seed=5)
    route = _route_from_latlon(chart, ll_in, depth)
    text = ros_path_yaml(route, chart, departure=DEPART, frame_id="map")
    msg = yaml.safe_load(text)
    check_layout(msg, NAV_PATH_LAYOUT)
    assert msg["header"]["frame_id"] == "map"
    pos = np.array([[p["pose"]["position"][k] for k in "xyz"] for p in msg["poses"]])
    q = np.array([[p["pose"]["orientation"][k] for k in "xyzw"] for p in msg["poses"]])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-8)
    # body forward (1, 0, 0) rotated by q is the unit direction of the leg leaving the pose
    x, y, z, w = q.T
    fwd = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)], -1)
    legs = np.diff(pos, axis=0)
    legs = np.vstack([legs, legs[-1:]])
    assert np.abs(fwd - legs / np.linalg.norm(legs, axis=1, keepdims=True)).max() < 1e-5
    # stamps: departure + t
    for p, t in zip(msg["poses"], route.t):
        s = p["header"]["stamp"]
        assert 0 <= s["nanosec"] < 1_000_000_000
        assert s["sec"] + s["nanosec"] * 1e-9 == pytest.approx(DEPART.timestamp() + t, abs=1e-6)


def test_ros_yaw_is_counter_clockwise_from_east():
    """REP 103: a leg due north has yaw +90 deg, a rising leg negative pitch."""
    grid = OccupancyGrid(np.ones((10, 10), bool), 10.0, georef=Georef(45.0, 10.0))
    north = Route([[10, 50, 5], [90, 50, 5]], [0, 30], name="north")
    q = yaml.safe_load(ros_path_yaml(north, grid))["poses"][0]["pose"]["orientation"]
    assert (q["x"], q["y"], q["z"], q["w"]) == pytest.approx(
        (0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)), abs=1e-5)
    rising = Route([[50, 10, 20], [50, 90, 10]], [0, 30], name="east, rising")
    q = yaml.safe_load(ros_path_yaml(rising, grid))["poses"][0]["pose"]["orientation"]
    pitch = 2 * np.arctan2(q["y"], q["w"])
    assert pitch == pytest.approx(-np.arctan2(10, 80), abs=1e-3)


def test_ros_without_departure_or_georeference():
    grid = OccupancyGrid(np.ones((10, 10), bool), 10.0)
    route = Route([[10, 20, 5], [30, 60, 7.5]], [0.0, 12.25])
    text = ros_path_yaml(route, grid)
    assert "no georeference" in text and "no departure time" in text
    msg = yaml.safe_load(text)
    check_layout(msg, NAV_PATH_LAYOUT)
    p = msg["poses"][1]
    assert [p["pose"]["position"][k] for k in "xyz"] == [60.0, 30.0, -7.5]  # east, north, up
    assert (p["header"]["stamp"]["sec"], p["header"]["stamp"]["nanosec"]) == (12, 250_000_000)


# --- KML -------------------------------------------------------------------------------------
@pytest.mark.parametrize("departure", [None, DEPART])
@pytest.mark.parametrize("mode", ["absolute", "clampToGround"])
def test_kml_is_valid_kml22_and_reads_back(departure, mode):
    grid = load_grid(BUNDLED)
    routes = [_route_from_latlon(grid, *_latlon_in(grid, n=8, seed=s), name=f"goal {s}")
              for s in (1, 2)]
    text = kml_text(routes, grid, departure=departure, altitude_mode=mode)
    schema = kml_schema()
    doc = etree.fromstring(text.encode())
    assert schema.validate(doc), schema.error_log
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    assert set(doc.xpath("//k:altitudeMode/text()", namespaces=ns)) == {mode}
    assert bool(doc.xpath("//k:TimeSpan", namespaces=ns)) == (departure is not None)
    folders = kml_lines_and_points(text)
    assert [f[0] for f in folders] == ["goal 1", "goal 2"]
    for (_, line, (start, goal)), route in zip(folders, routes):
        assert np.array_equal(start, line[0]) and np.array_equal(goal, line[-1])
        expect = -route.xyz[:, 2] if mode == "absolute" else np.zeros(len(route.xyz))
        assert np.abs(line[:, 2] - expect).max() < MM
    if departure is not None:
        begin = doc.xpath("//k:TimeSpan/k:end/text()", namespaces=ns)[0]
        assert begin == (DEPART + timedelta(seconds=routes[0].t[-1])).strftime(
            "%Y-%m-%dT%H:%M:%S.") + f"{int(round(routes[0].t[-1] % 1 * 1000)) % 1000:03d}Z"


# --- GPX -------------------------------------------------------------------------------------
def test_gpx_route_and_track_with_times_from_departure():
    grid = load_grid(BUNDLED)
    route = _route_from_latlon(grid, *_latlon_in(grid, n=6, seed=7))
    g = gpxpy.parse(gpx_text(route, grid, departure="2026-12-16T06:00:00Z"))
    assert len(g.routes) == 1 and len(g.tracks) == 1 and g.routes[0].name == "goal 1"
    for pts in (g.routes[0].points, g.tracks[0].segments[0].points):
        got = np.array([(p.time - DEPART).total_seconds() for p in pts])
        assert np.abs(got - route.t).max() < 1e-3
    g = gpxpy.parse(gpx_text(route, grid))
    assert all(p.time is None for p in g.tracks[0].segments[0].points)
    assert g.tracks[0].segments[0].points[-1].comment.endswith(f"t = {route.t[-1]:.3f} s from "
                                                                "departure")


# --- bad input ---------------------------------------------------------------------------------
def test_bad_routes_departures_and_charts_are_clear_errors():
    with pytest.raises(ExportError, match=r"\(K, 3\)"):
        Route([[0, 0]], [0])
    with pytest.raises(ExportError, match="must not decrease"):
        Route([[0, 0, 1], [1, 1, 1]], [5, 1])
    with pytest.raises(ExportError, match="finite"):
        Route([[0, 0, 1], [np.nan, 1, 1]], [0, 1])
    with pytest.raises(ExportError, match="2 times for 3"):
        Route(np.zeros((3, 3)), [0, 1])
    grid = load_grid(BUNDLED)
    route = Route([[100, 100, 5], [200, 300, 5]], [0, 90])
    with pytest.raises(ExportError, match="no time zone"):
        gpx_text(route, grid, departure=datetime(2026, 1, 1, 6, 0))
    with pytest.raises(ExportError, match="not ISO 8601"):
        kml_text(route, grid, departure="tomorrow at six")
    bare = OccupancyGrid(grid.free, grid.meters_per_pixel)
    for write in (lambda: gpx_text(route, bare), lambda: kml_text(route, bare),
                  lambda: moos_files(route, bare, speed_mps=2.0)):
        with pytest.raises(ExportError, match="not georeferenced"):
            write()
    with pytest.raises(ExportError, match="speed"):
        moos_files(route, grid, speed_mps=0.0)
    with pytest.raises(ExportError, match="altitude mode"):
        kml_text(route, grid, altitude_mode="relativeToGround")


# --- the round trips checked_waypoints judges are what the readers get back -------------------
def test_each_exports_roundtrip_is_what_its_reader_gets_back(chart):
    """``*_roundtrip(grid)(xyz)`` (what engine.safety.checked_waypoints judges for a file)
    equals the file read back by its reader and converted to the chart frame."""
    from tools.exports.gpx import gpx_roundtrip
    from tools.exports.kml import kml_roundtrip
    from tools.exports.moos import moos_roundtrip
    from tools.exports.ros import ros_roundtrip

    ll_in, depth = _latlon_in(chart, n=15, seed=11)
    route = _route_from_latlon(chart, ll_in, depth + 0.12345678)
    parsed = parse_moos(moos_files(route, chart, speed_mps=2.0))
    moos_depth = [float(dict(kv)["depth"]) for kind, kv in parsed["behaviours"]
                  if kind == "BHV_ConstantDepth"]
    moos_ll = MoosLocal(parsed["lat0"], parsed["lon0"]).to_latlon(moos_waypoints(parsed))
    text = ros_path_yaml(route, chart)
    enu = np.array([[p["pose"]["position"][k] for k in "xyz"]
                    for p in yaml.safe_load(text)["poses"]])
    ros_ll = Georef(*ros_origin(text)).xy_to_latlon(enu[:, [1, 0]])
    g = gpxpy.parse(gpx_text(route, chart))
    gpx_ll = np.array([[p.latitude, p.longitude] for p in g.routes[0].points])
    gpx_z = -np.array([p.elevation for p in g.routes[0].points])
    (_, line, _), = kml_lines_and_points(kml_text(route, chart))
    read = {"moos": (moos_roundtrip, moos_ll, np.array(moos_depth)),
            "ros": (ros_roundtrip, ros_ll, -enu[:, 2]),
            "gpx": (gpx_roundtrip, gpx_ll, gpx_z),
            "kml": (kml_roundtrip, line[:, [1, 0]], -line[:, 2])}
    for name, (trip, ll, z) in read.items():
        back = np.column_stack([chart.latlon_to_xy(ll), z])
        assert np.abs(trip(chart)(route.xyz) - back).max() < 1e-6, name
        assert np.abs(back - route.xyz).max() < 1e-3, name  # and the rounding is sub-mm
    # no georeference: ROS in the chart frame; the lat/lon formats refuse
    bare = OccupancyGrid(chart.free, chart.meters_per_pixel)
    enu = np.array([[p["pose"]["position"][k] for k in "xyz"]
                    for p in yaml.safe_load(ros_path_yaml(route, bare))["poses"]])
    assert np.abs(ros_roundtrip(bare)(route.xyz) - np.column_stack(
        [enu[:, 1], enu[:, 0], -enu[:, 2]])).max() < 1e-9
    for trip in (moos_roundtrip, kml_roundtrip, gpx_roundtrip):
        with pytest.raises(ExportError, match="not georeferenced"):
            trip(bare)
