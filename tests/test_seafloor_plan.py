"""Issue 12's seafloor, planned through: a synthetic georeferenced chart and a GEBCO-style
file (written here with xarray) whose straight route crosses a shoal. A drying shoal is
land and the plan goes around it (no shorter than the tangent-arc-tangent path around
it); a shoal with 25 m of water makes a 40 m plan rise over it, every sample above the
file's seafloor - clearance (checked with xarray's own interpolation); a plan forced
below the seafloor's limit is refused by the final check."""

from dataclasses import replace

import numpy as np
import pytest
import xarray as xr

from engine.mission import plan_mission
from engine.safety import NoFeasiblePathError, judge_route
from engine.scenario import ScenarioError, parse_scenario
from maps.georef import Georef
from maps.grid import OccupancyGrid

LAT0, LON0 = 49.02826, -58.14409
N, RES = 300, 10.0  # a 3 km chart of open water
CENTRE = np.array([1500.0, 1500.0])
START = [1500.0, 300.0]
GOAL = [1500.0, 2700.0]
V = 2.0
CLEARANCE = 5.0


def _grid():
    return OccupancyGrid(np.ones((N, N), bool), RES, Georef(LAT0, LON0))


def _write(path, grid, crest_m, radius_m, *, deep_m=60.0, rim_m=100.0):
    """A flat-topped round shoal (crest_m deep within radius_m, rising from deep_m over
    rim_m) in a GEBCO-style file (elevation, positive up, lat/lon nodes ~50 m apart
    covering the chart with a margin)."""
    lat = np.arange(LAT0 - 0.003, LAT0 + 0.030, 0.00045)
    lon = np.arange(LON0 - 0.004, LON0 + 0.045, 0.0007)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    xy = grid.latlon_to_xy(np.stack([la, lo], axis=-1))
    r = np.hypot(xy[..., 0] - CENTRE[0], xy[..., 1] - CENTRE[1])
    bump = np.clip((radius_m + rim_m - r) / rim_m, 0.0, 1.0)
    depth = deep_m - (deep_m - crest_m) * bump
    xr.Dataset({"elevation": (("lat", "lon"), -depth,
                              {"units": "m", "positive": "up"})},
               coords={"lat": ("lat", lat, {"units": "degrees_north"}),
                       "lon": ("lon", lon, {"units": "degrees_east"})}
               ).to_netcdf(path, engine="netcdf4")
    return path


def _scenario(tmp_path, z, **extra):
    data = {"start": [*START, z], "goal": [*GOAL, z],
            "vehicle": {"speed": V, "bottom_clearance": CLEARANCE},
            "bathymetry": {"file": "shoal.nc"},
            "planner": {"population": 40, "iterations": 80, "seed": 2}, **extra}
    return parse_scenario(data, tmp_path)


def _file_seafloor(path, grid, xy):
    """The file's seafloor depth at chart points, by xarray's linear interpolation in
    (lat, lon): independent of ocean.read_bathymetry and engine.seafloor."""
    ll = grid.xy_to_latlon(xy)
    with xr.open_dataset(path) as ds:
        e = ds["elevation"].interp(lat=xr.DataArray(ll[:, 0], dims="p"),
                                   lon=xr.DataArray(ll[:, 1], dims="p")).values
    return -e


def _around_disc(d, rho):
    """Shortest length from a point at distance d from a disc's centre of radius rho to
    the diametrically opposite point at distance d: two tangents and an arc."""
    return 2.0 * np.sqrt(d * d - rho * rho) + rho * (np.pi - 2.0 * np.arccos(rho / d))


def _shoal_plan(tmp_path_factory, name, *, crest_m, radius_m, depth_m):
    """(folder, chart grid, mission) of the test route over a shoal of ``crest_m`` depth
    and ``radius_m`` radius, planned at ``depth_m``."""
    tmp = tmp_path_factory.mktemp(name)
    grid = _grid()
    _write(tmp / "shoal.nc", grid, crest_m=crest_m, radius_m=radius_m)
    return tmp, grid, plan_mission(_scenario(tmp, depth_m), grid=grid)


@pytest.fixture(scope="module")
def drying(tmp_path_factory):
    return _shoal_plan(tmp_path_factory, "drying", crest_m=2.0, radius_m=300.0, depth_m=20.0)


def test_a_drying_shoal_is_land_and_the_plan_goes_around_it(drying, taichi_arch):
    tmp, grid, m = drying
    w = m.world
    # the cells over the crest (2 m < depth_min + clearance) are land now
    assert not w.grid.is_free(CENTRE) and grid.is_free(CENTRE)
    closed = grid.free & ~w.grid.free
    rc = np.argwhere(closed)
    r_closed = np.hypot(*(grid.rc_to_xy(rc) - CENTRE).T)
    assert r_closed.max() < 300.0 + 100.0 * (4.0 / 58.0) + 2 * RES  # the crest and a hair
    assert r_closed.min() == pytest.approx(0.0, abs=RES)
    g = m.goals[0]
    assert g.evaluation.feasible and judge_route(w, g.xyz).feasible
    r = np.hypot(*(g.xyz[:, :2] - CENTRE).T)
    assert r.min() >= 300.0 + w.vehicle.safety_distance_m - 1e-6  # never over the crest
    # no shorter than the shortest way around the crest and the safety distance (two
    # tangents and an arc, still water: length / V), and within 1 % of it (the plan rises
    # towards depth_min to hug the rim)
    lower = _around_disc(1200.0, 300.0 + w.vehicle.safety_distance_m) / V
    assert lower <= g.travel_time_s <= 1.01 * lower
    assert g.travel_time_s > 1.03 * 2400.0 / V  # the straight line is not taken


@pytest.fixture(scope="module")
def submerged(tmp_path_factory):
    return _shoal_plan(tmp_path_factory, "submerged", crest_m=25.0, radius_m=500.0,
                       depth_m=40.0)


def test_a_submerged_shoal_makes_the_plan_rise_over_it(submerged, taichi_arch):
    tmp, grid, m = submerged
    w = m.world
    assert (grid.free == w.grid.free).all()  # 25 m of water: nothing becomes land
    g = m.goals[0]
    assert g.evaluation.feasible and judge_route(w, g.xyz).feasible
    xy, z = g.xyz[:, :2], g.xyz[:, 2]
    r = np.hypot(*(xy - CENTRE).T)
    assert r.min() < 100.0  # over the shoal, not around it
    over = r < 450.0
    assert z[over].max() <= 20.0 + 1e-6  # up to crest - clearance there
    assert z[0] == 40.0 and z[-1] == 40.0
    # every sample above the file's seafloor less the clearance, by xarray's reading
    floor = _file_seafloor(tmp / "shoal.nc", grid, xy)
    assert (z <= floor - CLEARANCE + 1e-6).all()
    # and the rise costs little: within 1 % of the straight line's time
    assert 2400.0 / V <= g.travel_time_s <= 1.01 * 2400.0 / V


def test_a_plan_forced_below_the_seafloor_fails_the_final_check(submerged, taichi_arch,
                                                                tmp_path):
    from tools.plan_cli import write_mission

    _, _, m = submerged
    g = m.goals[0]
    deep = g.xyz.copy()
    deep[:, 2] = 40.0  # straight through the shoal's 20 m limit
    chk = judge_route(m.world, deep)
    assert not chk.feasible and chk.worst.constraint == "depth"
    assert "seafloor" in chk.worst.detail and chk.worst.amount > 19.0
    forced = replace(m, goals=[replace(g, xyz=deep)])
    with pytest.raises(NoFeasiblePathError):
        write_mission(forced, tmp_path / "out", figures=False)
    assert not (tmp_path / "out").exists()


def test_a_start_below_the_seafloor_is_bad_input(tmp_path):
    grid = _grid()
    _write(tmp_path / "shoal.nc", grid, crest_m=25.0, radius_m=500.0)
    sc = parse_scenario({"start": [1500.0, 1400.0, 30.0], "goal": [*GOAL, 40.0],
                         "bathymetry": {"file": "shoal.nc"}}, tmp_path)
    from engine.scenario import build_world

    with pytest.raises(ScenarioError, match=r"start .* below the seafloor's limit there, "
                                             r"20\.0 m"):
        build_world(sc, grid)
    _write(tmp_path / "shoal.nc", grid, crest_m=2.0, radius_m=500.0)
    with pytest.raises(ScenarioError, match=r"start .* over a seafloor of 2\.0 m"):
        build_world(sc, grid)


# --- the front door ---------------------------------------------------------------------
ROOT = __import__("pathlib").Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "ocean" / "data" / "benoits_cove_bathymetry.nc"


def _chart_scenario(tmp_path, **over):
    """test_ocean_cli's small scenario on the bundled chart, its goal at 12 m (the sample
    seafloor allows 12.7 m there)."""
    from test_ocean_cli import _scenario

    return _scenario(tmp_path, **{"goals": [[2245.0, 1605.0, 12.0]], **over})


def test_front_door_with_a_bathymetry_file(tmp_path, capsys, taichi_arch):
    """A scenario's bathymetry (relative to it) and --bathymetry: exit 0, path.json
    records the file and the margins; the path keeps above the seafloor's limit."""
    import json
    import shutil

    from test_cli import run

    shutil.copy(SAMPLE, tmp_path / "gebco.nc")
    out = tmp_path / "out"
    sc = _chart_scenario(tmp_path, bathymetry={"file": "gebco.nc"},
                         vehicle={"bottom_clearance": 4.0})
    code, _, err = run(["--scenario", sc, "--out", out, "-q", "--no-figures",
                        "--export", "none"], capsys)
    assert code == 0, err
    doc = json.loads((out / "path.json").read_text())
    b = doc["bathymetry"]
    assert b["file"] == str((tmp_path / "gebco.nc").resolve())
    assert b["variable"] == "elevation" and b["positive"] == "up"
    assert b["bottom_clearance_m"] == 4.0 and b["cells_closed"] > 0
    assert b["min_margin_m"]["1"] >= 0.0
    assert doc["scenario"]["bathymetry"]["file"] == b["file"]
    assert doc["scenario"]["vehicle"]["bottom_clearance"] == 4.0
    assert doc["feasible"]
    # the same through --bathymetry (the sample itself)
    out2 = tmp_path / "out2"
    code, _, err = run(["--scenario", _chart_scenario(tmp_path), "--bathymetry", SAMPLE,
                        "--out", out2, "-q", "--no-figures", "--export", "none"], capsys)
    assert code == 0, err
    doc2 = json.loads((out2 / "path.json").read_text())
    assert doc2["bathymetry"]["file"] == str(SAMPLE.resolve())
    assert doc2["bathymetry"]["bottom_clearance_m"] == 5.0


@pytest.mark.parametrize("case,part", [
    ("corrupt", "not a readable NetCDF"),
    ("missing", "no such file"),
    ("no variable", "no seafloor variable"),
    ("goal too deep", "below the seafloor's limit"),
    ("bad key", "bathymetry.positive"),
])
def test_front_door_bad_bathymetry_exits_2_with_one_line(tmp_path, capsys, case, part):
    from test_cli import run

    out = tmp_path / "out"
    over = {"bathymetry": {"file": "gebco.nc"}}
    if case == "corrupt":
        (tmp_path / "gebco.nc").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 64)
    elif case == "no variable":
        xr.Dataset({"u": (("lat", "lon"), np.zeros((3, 3)))},
                   coords={"lat": [49.0, 49.05, 49.1], "lon": [-58.2, -58.1, -58.0]}
                   ).to_netcdf(tmp_path / "gebco.nc")
    elif case == "goal too deep":
        import shutil

        shutil.copy(SAMPLE, tmp_path / "gebco.nc")
        over["goals"] = [[2245.0, 1605.0, 30.0]]
    elif case == "bad key":
        over["bathymetry"] = {"file": "gebco.nc", "positive": "sideways"}
    code, _, err = run(["--scenario", _chart_scenario(tmp_path, **over), "--out", out, "-q",
                        "--no-figures"], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and part in lines[0], err
    assert not out.exists()


def test_a_seafloor_deeper_than_every_limit_changes_nothing(tmp_path, taichi_arch):
    """The default scenario planned without a bathymetry and with a seafloor 1000 m down
    everywhere (so the limit is depth_max at every cell) gives the same goal times: the
    seafloor's lookups change no decision of the search, the refinement or the check."""
    import json

    from engine.scenario import load_scenario

    ds = xr.open_dataset(SAMPLE)
    deep = ds.assign(elevation=ds["elevation"] * 0 - 1000)
    deep["elevation"].attrs = ds["elevation"].attrs
    deep.to_netcdf(tmp_path / "deep.nc")
    ds.close()
    sc = json.loads((ROOT / "tools" / "default_scenario.json").read_text())
    sc["chart"]["image"] = str((ROOT / "tools" / sc["chart"]["image"]).resolve())
    sc["bathymetry"] = {"file": "deep.nc"}
    (tmp_path / "scenario.json").write_text(json.dumps(sc))

    plain = plan_mission(load_scenario(ROOT / "tools" / "default_scenario.json"))
    assert plain.world.seafloor is None
    floored = plan_mission(load_scenario(tmp_path / "scenario.json"))
    assert floored.world.seafloor is not None
    for a, b in zip(plain.goals, floored.goals):
        np.testing.assert_array_equal(a.de_xyz, b.de_xyz)
        assert a.source == b.source == "refined"
        assert b.travel_time_s == pytest.approx(a.travel_time_s, rel=1e-6)
