"""Issue 12's must-show cases with exact answers: currents read from files, planned
through in time (and the same plan from the CMEMS and HYCOM layouts)."""


import numpy as np
import pytest
import xarray as xr
from scipy.optimize import brentq

from engine.obstacles import ObstacleTracks
from engine.planner import plan_path
from engine.world import PlannerSettings, Vehicle, World
from maps.georef import Georef
from maps.grid import OccupancyGrid
from ocean import read_forecast

LAT0, LON0 = 49.02826, -58.14409
FILE_LAT = np.round(np.arange(49.00, 49.0801, 0.01), 6)
FILE_LON = np.round(np.arange(-58.19, -58.0699, 0.015), 6)
START = np.array([200.0, 300.0, 10.0])
GOAL = np.array([2700.0, 2500.0, 10.0])
V = 2.0
SETTINGS = PlannerSettings(population=40, iterations=80, control_points=5, seed=1)


def _grid():
    return OccupancyGrid(np.ones((300, 300), bool), 10.0, Georef(LAT0, LON0))


def _write(path, east, north, *, times=None, depth=None, layout="cmems",
           t0="2026-12-16T00:00:00"):
    """east/north (nt, nz, nlat, nlon) (or without nt / nz) in the CMEMS layout (uo/vo
    float32, -180..180, hours since the first day) or HYCOM's (water_u/water_v packed
    int16 at 1/1024 m/s, 0..360 longitudes, lat/lon, hours since 2000)."""
    dims = (("time",) if times is not None else ()) + (("depth",) if depth is not None
                                                       else ())
    coords = {}
    if times is not None:
        base = "2026-12-16T00:00:00" if layout == "cmems" else "2000-01-01T00:00:00"
        h = (np.datetime64(t0) - np.datetime64(base)) / np.timedelta64(1, "h")
        coords["time"] = ("time", h + np.asarray(times, float) / 3600.0,
                          {"units": f"hours since {base.replace('T', ' ')}",
                           "calendar": "gregorian"})
    if depth is not None:
        coords["depth"] = ("depth", np.asarray(depth, float), {"units": "m", "positive": "down"})
    if layout == "cmems":
        names, ll = ("uo", "vo"), ("latitude", "longitude")
        lon = FILE_LON
        attrs = [{"units": "m s-1", "standard_name": "eastward_sea_water_velocity"},
                 {"units": "m s-1", "standard_name": "northward_sea_water_velocity"}]
        enc = {n: {"dtype": "float32"} for n in names}
    else:
        names, ll = ("water_u", "water_v"), ("lat", "lon")
        lon = FILE_LON % 360.0
        attrs = [{"units": "m/s"}, {"units": "m/s"}]
        enc = {n: {"dtype": "int16", "scale_factor": 1.0 / 1024, "add_offset": 0.0,
                   "_FillValue": np.int16(-30000)} for n in names}
    dims = dims + ll
    coords[ll[0]] = (ll[0], FILE_LAT, {"units": "degrees_north"})
    coords[ll[1]] = (ll[1], lon, {"units": "degrees_east"})
    ds = xr.Dataset({names[0]: (dims, np.asarray(east, np.float64), attrs[0]),
                     names[1]: (dims, np.asarray(north, np.float64), attrs[1])},
                    coords=coords)
    for c in coords:
        enc[c] = {"_FillValue": None}
    ds.to_netcdf(path, encoding=enc, engine="netcdf4")
    return str(path)


def _world(field):
    return World(_grid(), field, ObstacleTracks.empty(), Vehicle(speed_mps=V))


def test_uniform_steady_current_from_a_file_gives_the_zermelo_time(tmp_path):
    shape = (FILE_LAT.size, FILE_LON.size)
    c_e, c_n = 0.375, -0.625  # exact in float32
    p = _write(tmp_path / "u.nc", np.full(shape, c_e), np.full(shape, c_n))
    world = _world(read_forecast(p, _grid()).to_field())
    plan = plan_path(world, START, GOAL, SETTINGS)
    d = GOAL - START
    L = float(np.linalg.norm(d))
    e = d / L
    c = np.array([c_n, c_e, 0.0])
    ce = float(c @ e)
    T_z = L / (ce + np.sqrt(V * V - (c @ c - ce * ce)))
    assert plan.evaluation.feasible
    assert plan.evaluation.time_s == pytest.approx(T_z, rel=1e-4)


# --- a spatially uniform tide that varies in time ----------------------------------------
PERIOD_S = 3 * 3600.0
REC_S = np.arange(0.0, 6 * 3600.0 + 1, 300.0)


def _tide(t):
    w = 2 * np.pi / PERIOD_S
    return 0.1 + 0.9 * np.cos(w * t), 0.7 * np.sin(w * t)  # (north, east) m/s


def _integral(field_t, field_c, T):
    """Exact integral over [0, T] of the piecewise-linear series (field_t, field_c (n, 2))
    as the engine interpolates it (held beyond the ends)."""
    t = np.concatenate([[0.0], field_t[(field_t > 0) & (field_t < T)], [T]])
    c = np.stack([np.interp(t, field_t, field_c[:, k]) for k in range(2)], axis=1)
    return np.sum(0.5 * (c[1:] + c[:-1]) * np.diff(t)[:, None], axis=0)


def test_tidal_current_plan_within_one_percent_of_the_constant_heading_optimum(tmp_path):
    shape = (REC_S.size, FILE_LAT.size, FILE_LON.size)
    n, e = _tide(REC_S)
    p = _write(tmp_path / "tide.nc", np.broadcast_to(e[:, None, None], shape),
               np.broadcast_to(n[:, None, None], shape), times=REC_S)
    fc = read_forecast(p, _grid(), depart="2026-12-16T00:30:00Z")
    field = fc.to_field()
    assert not field.steady and fc.times_s[0] == 0.0 and fc.depart == "2026-12-16T00:30:00Z"
    # T*: |D - int_0^T c dt| = V T (unique: |c| < V), on the series the engine reads
    ts, _, ut, vt = field.table
    series = np.stack([ut[:, 0, 0, 0], vt[:, 0, 0, 0]], axis=1)
    D = (GOAL - START)[:2]
    T_star = brentq(lambda T: np.linalg.norm(D - _integral(ts, series, T)) - V * T,
                    1.0, 1e5, xtol=1e-9)
    world = _world(field)
    plan = plan_path(world, START, GOAL, SETTINGS)
    T = plan.evaluation.time_s
    assert plan.evaluation.feasible
    assert abs(T / T_star - 1.0) < 0.01
    # a planner frozen at the departure's current predicts another time, and flies
    # its path no faster than the optimum
    from engine.evaluate import evaluate_path

    frozen = plan_path(_world(field.at(0.0)), START, GOAL, SETTINGS)
    flown = evaluate_path(world, frozen.dense_xyz).time_s
    assert flown >= T_star * (1 - 1e-3)
    assert abs(frozen.evaluation.time_s / T_star - 1.0) > 0.02
    print(f"\ntide: T* {T_star:.2f} s, plan {T:.2f} s ({100 * (T / T_star - 1):+.3f} %), "
          f"frozen predicts {frozen.evaluation.time_s:.2f} s, flies {flown:.2f} s "
          f"({100 * (flown / T_star - 1):+.3f} %)")


def test_cmems_and_hycom_layouts_give_the_same_plan(tmp_path):
    from tools.make_sample_forecast import tide_velocity

    times = np.arange(7) * 3600.0
    depth = np.array([0.5, 20.0, 50.0])
    lat2, lon2 = np.meshgrid(FILE_LAT, FILE_LON, indexing="ij")
    un, ve = tide_velocity(times[:, None, None, None], depth[None, :, None, None],
                           lat2[None, None], lon2[None, None])
    # values on the int16 packing's 1/1024 m/s steps: both files hold the same numbers
    un, ve = np.round(un * 1024) / 1024, np.round(ve * 1024) / 1024
    a = read_forecast(_write(tmp_path / "c.nc", ve, un, times=times, depth=depth), _grid())
    b = read_forecast(_write(tmp_path / "h.nc", ve, un, times=times, depth=depth,
                             layout="hycom"), _grid())
    assert b.layout["packed"] and b.layout["lon_convention"] == "0..360"
    assert a.depart == b.depart == "2026-12-16T00:00:00Z"
    np.testing.assert_allclose(a.u_north, b.u_north, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.v_east, b.v_east, rtol=0, atol=1e-12)
    goal = np.array([2700.0, 2500.0, 40.0])
    pa = plan_path(_world(a.to_field()), START, goal, SETTINGS)
    pb = plan_path(_world(b.to_field()), START, goal, SETTINGS)
    np.testing.assert_allclose(pa.ctrl, pb.ctrl, rtol=0, atol=1e-6)
    assert pa.evaluation.time_s == pytest.approx(pb.evaluation.time_s, rel=1e-9)
