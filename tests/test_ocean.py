"""ocean/: current forecasts and bathymetry read from files onto the chart (issue 12).

Every file here is written by the test itself (xarray / Pillow), except the bundled samples
in ocean/data/, which are checked against the script that makes them.
"""

import datetime as dt
import os

import numpy as np
import pytest
import xarray as xr

from engine.current import CurrentField
from maps.errors import InputError
from maps.georef import Georef
from maps.grid import OccupancyGrid
from ocean import (Bathymetry, DataFileError, Forecast, depth_limits, read_bathymetry,
                   read_forecast)
from ocean.forecast import axis_weights, parse_utc, velocity_factor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE_CURRENTS = os.path.join(ROOT, "ocean", "data", "benoits_cove_currents.nc")
SAMPLE_BATHY = os.path.join(ROOT, "ocean", "data", "benoits_cove_bathymetry.nc")

LAT0, LON0 = 49.02826, -58.14409  # the bundled chart's SW corner
FILE_LAT = np.round(np.arange(49.00, 49.0801, 0.01), 6)  # 9 latitudes
FILE_LON = np.round(np.arange(-58.19, -58.0699, 0.015), 6)  # 9 longitudes


def _grid(h=200, w=300, res=10.0, georef=True, free=None):
    free = np.ones((h, w), bool) if free is None else free
    return OccupancyGrid(free, res, Georef(LAT0, LON0) if georef else None)


def write_nc(path, east, north, *, lat=FILE_LAT, lon=FILE_LON, times=None, depth=None,
             names=("uo", "vo"), latlon_names=("latitude", "longitude"), std=True,
             units="m s-1", time_units="hours since 2026-12-16 00:00:00", calendar=None,
             depth_attrs=None, packed=False, dtype=np.float32, extra=None):
    """Write a velocity file: ``east``/``north`` of shape ([nt,] [nz,] nlat, nlon)."""
    dims = (("time",) if times is not None else ()) + (("depth",) if depth is not None
                                                       else ()) + latlon_names
    attrs_e = {"units": units} if units is not None else {}
    attrs_n = dict(attrs_e)
    if std:
        attrs_e["standard_name"] = "eastward_sea_water_velocity"
        attrs_n["standard_name"] = "northward_sea_water_velocity"
    data = {names[0]: (dims, np.asarray(east, dtype), attrs_e),
            names[1]: (dims, np.asarray(north, dtype), attrs_n)}
    if extra:
        data.update(extra)
    coords = {latlon_names[0]: (latlon_names[0], np.asarray(lat, float),
                                {"units": "degrees_north"}),
              latlon_names[1]: (latlon_names[1], np.asarray(lon, float),
                                {"units": "degrees_east"})}
    if times is not None:
        tattrs = {"units": time_units}
        if calendar:
            tattrs["calendar"] = calendar
        coords["time"] = ("time", np.asarray(times, float), tattrs)
    if depth is not None:
        coords["depth"] = ("depth", np.asarray(depth, float),
                           {"units": "m", "positive": "down"} if depth_attrs is None
                           else depth_attrs)
    ds = xr.Dataset(data, coords=coords)
    enc = {}
    for n in names:
        if packed:
            enc[n] = {"dtype": "int16", "scale_factor": 0.001, "add_offset": 0.0,
                      "_FillValue": np.int16(-30000)}
    for c in coords:
        enc[c] = {"_FillValue": None}
    if times is not None:
        enc["time"]["dtype"] = "float64"
    ds.to_netcdf(path, encoding=enc, engine="netcdf4")
    return str(path)


def _uniform(shape, value):
    return np.full(shape, value)


# --- reading exact answers ----------------------------------------------------------------
def test_uniform_steady_current_reads_back_exactly(tmp_path):
    shape = (FILE_LAT.size, FILE_LON.size)
    p = write_nc(tmp_path / "u.nc", _uniform(shape, 0.25), _uniform(shape, -0.5))
    g = _grid()
    f = read_forecast(p, g)
    assert isinstance(f, Forecast) and f.steady and f.depart is None
    assert f.file_time_range is None and f.times_s.tolist() == [0.0]
    assert f.depths_m.tolist() == [0.0] and f.shape[:2] == (1, 1)
    assert f.u_north.dtype == np.float64
    assert np.all(f.u_north == -0.5) and np.all(f.v_east == 0.25)  # bit for bit
    # the nodes cover the chart, edges included
    nx, ny = f.shape[2:]
    assert (f.x0, f.y0) == (0.0, 0.0)
    assert (nx - 1) * f.dx == pytest.approx(g.extent_m[0]) and (ny - 1) * f.dy == \
        pytest.approx(g.extent_m[1])
    rng = np.random.default_rng(1)
    xy = rng.uniform([-100, -100], [2100, 3100], (50, 2))
    assert np.allclose(f.sample(xy, t=rng.uniform(-1e5, 1e5, 50), z=rng.uniform(0, 500, 50)),
                       [-0.5, 0.25], rtol=0, atol=1e-15)
    cf = f.at(1234.0, 17.0)
    assert isinstance(cf, CurrentField)
    assert np.allclose(cf.sample(xy), [-0.5, 0.25], rtol=0, atol=1e-15)


def test_a_file_is_a_frozen_current_for_todays_engine(tmp_path):
    """Forecast.at() plugs into engine.world.World: a straight path in a uniform current
    read from a file takes the Zermelo time L / (c.e + sqrt(V^2 - |c x e|^2))."""
    from engine.evaluate import evaluate_path
    from engine.obstacles import ObstacleTracks
    from engine.world import Vehicle, World

    shape = (FILE_LAT.size, FILE_LON.size)
    c_e, c_n = 0.375, -0.625  # exact in float32
    f = read_forecast(write_nc(tmp_path / "u.nc", _uniform(shape, c_e), _uniform(shape, c_n)),
                      _grid())
    world = World(_grid(), f.at(0.0, 10.0), ObstacleTracks.empty(), Vehicle(speed_mps=2.0))
    a, b = np.array([200.0, 300.0, 10.0]), np.array([1700.0, 2500.0, 10.0])
    path = a + np.linspace(0, 1, 301)[:, None] * (b - a)
    ev = evaluate_path(world, path)
    L = np.linalg.norm(b - a)
    e = (b - a)[:2] / L
    ce = c_n * e[0] + c_e * e[1]
    cross2 = c_n ** 2 + c_e ** 2 - ce ** 2
    assert ev.time_s == pytest.approx(L / (ce + np.sqrt(2.0 ** 2 - cross2)), rel=1e-12)


def test_spatially_uniform_tide_matches_the_analytic_expression(tmp_path):
    """A tide the same everywhere, records at uneven times (written in minutes since
    23:00), departure between two records at 01:22:12: at each record the analytic value to
    float32 precision, between them its linear interpolation, after the last the last."""
    omega = 2 * np.pi / (12.42 * 3600)

    def tide(s):  # (east, north) at s seconds after 2026-12-15T23:00Z
        return 0.3 + 0.5 * np.cos(omega * s), -0.1 + 0.4 * np.sin(omega * s + 0.7)

    rng = np.random.default_rng(4)
    rec_h = np.sort(np.concatenate([[0.0], rng.uniform(0.1, 40.0, 25)]))  # uneven records
    e, n = tide(rec_h * 3600.0)
    shape = (rec_h.size, FILE_LAT.size, FILE_LON.size)
    p = write_nc(tmp_path / "tide.nc", np.broadcast_to(e[:, None, None], shape),
                 np.broadcast_to(n[:, None, None], shape), times=rec_h * 60.0,
                 time_units="minutes since 2026-12-15 23:00:00")
    f = read_forecast(p, _grid(), depart="2026-12-16T01:22:12Z")
    rec_s = rec_h * 3600.0 - (2 * 3600.0 + 22 * 60 + 12)  # seconds from the departure
    keep = rec_s >= rec_s[rec_s <= 0].max()  # the record at or before, and all after
    assert np.allclose(f.times_s, rec_s[keep], rtol=0, atol=1e-3)
    assert f.times_s[0] <= 0 < f.times_s[1]
    kept_h = rec_h[keep]
    xy = np.array([[1000.0, 1500.0], [10.0, 2990.0], [1999.0, 3.0]])
    for k, tk in enumerate(f.times_s):
        ek, nk = tide(kept_h[k] * 3600.0)
        assert np.allclose(f.sample(xy, t=tk), [nk, ek], rtol=0, atol=1.2e-7)
    for t in rng.uniform(f.times_s[0], f.times_s[-1], 20):
        k = int(np.searchsorted(f.times_s, t, side="right")) - 1
        w = (t - f.times_s[k]) / (f.times_s[k + 1] - f.times_s[k])
        a = np.array(tide(kept_h[k] * 3600.0))
        b = np.array(tide(kept_h[k + 1] * 3600.0))
        ek, nk = a + w * (b - a)
        assert np.allclose(f.sample(xy, t=t), [nk, ek], rtol=0, atol=1.2e-7)
    # after the last record the last one holds; the caller can tell
    assert f.outlasts(f.last_time_s + 1) and not f.outlasts(f.last_time_s)
    e_last, n_last = tide(rec_h[-1] * 3600.0)
    assert np.allclose(f.sample(xy, t=f.last_time_s + 9e5), [n_last, e_last], atol=1.2e-7)


def test_field_linear_in_lat_lon_is_placed_by_the_georeference(tmp_path):
    """u_east = a + b (lat - 49) + c (lon + 58): at any chart point the value is that of the
    point's own lat/lon (grid.xy_to_latlon); the double bilinear step (file -> nodes ->
    point) only adds the curvature of the lat/lon lines across a node cell (< 1e-6 m/s)."""
    lat2, lon2 = np.meshgrid(FILE_LAT, FILE_LON, indexing="ij")
    east = 0.1 + 5.0 * (lat2 - 49.0) + 4.0 * (lon2 + 58.0)
    north = -0.2 - 3.0 * (lat2 - 49.0) + 6.0 * (lon2 + 58.0)
    g = _grid()
    rng = np.random.default_rng(7)
    xy = rng.uniform([0, 0], g.extent_m, (200, 2))
    ll = g.xy_to_latlon(xy)
    want_e = 0.1 + 5.0 * (ll[:, 0] - 49.0) + 4.0 * (ll[:, 1] + 58.0)
    want_n = -0.2 - 3.0 * (ll[:, 0] - 49.0) + 6.0 * (ll[:, 1] + 58.0)
    ref = None
    for k, (lat, lon, e, n) in enumerate([
            (FILE_LAT, FILE_LON, east, north),
            (FILE_LAT[::-1], FILE_LON, east[::-1], north[::-1]),  # latitudes descending
            (FILE_LAT, FILE_LON % 360.0, east, north)]):  # longitudes 0..360
        p = write_nc(tmp_path / f"lin{k}.nc", e, n, lat=lat, lon=lon, dtype=np.float64)
        f = read_forecast(p, g)
        got = f.sample(xy)
        assert np.allclose(got[:, 0], want_n, rtol=0, atol=2e-6)
        assert np.allclose(got[:, 1], want_e, rtol=0, atol=2e-6)
        if ref is None:
            ref = f
        else:  # the same arrays whatever the file's order or longitude convention (to the
            # rounding of 301.81 - 360 against -58.19)
            assert np.allclose(f.u_north, ref.u_north, rtol=0, atol=1e-10)
            assert np.allclose(f.v_east, ref.v_east, rtol=0, atol=1e-10)
    assert f.layout["lon_convention"] == "0..360"


def test_longitudes_0_360_and_minus_180_180_give_the_same_field(tmp_path):
    rng = np.random.default_rng(2)
    shape = (3, 2, FILE_LAT.size, FILE_LON.size)
    e, n = rng.normal(0, 0.3, shape), rng.normal(0, 0.3, shape)
    kw = dict(times=[0, 1, 2], depth=[0.5, 20.0])
    a = read_forecast(write_nc(tmp_path / "a.nc", e, n, **kw), _grid())
    b = read_forecast(write_nc(tmp_path / "b.nc", e, n, lon=FILE_LON + 360.0, **kw), _grid())
    assert a.layout["lon_convention"] == "-180..180" and b.layout["lon_convention"] == "0..360"
    assert np.allclose(a.u_north, b.u_north, rtol=0, atol=1e-10)
    assert np.allclose(a.v_east, b.v_east, rtol=0, atol=1e-10)


def test_packed_int16_reads_as_unpacked_to_packing_precision(tmp_path):
    rng = np.random.default_rng(3)
    shape = (2, 3, FILE_LAT.size, FILE_LON.size)
    e, n = rng.uniform(-1, 1, shape), rng.uniform(-1, 1, shape)
    e[:, :, :2, :3] = np.nan  # land, written as _FillValue
    n[:, :, :2, :3] = np.nan
    kw = dict(times=[0, 6], depth=[0.0, 10.0, 30.0], dtype=np.float64)
    a = read_forecast(write_nc(tmp_path / "a.nc", e, n, **kw), _grid())
    b = read_forecast(write_nc(tmp_path / "b.nc", e, n, packed=True, **kw), _grid())
    assert b.layout["packed"] and b.layout["dtype"] == "int16" and not a.layout["packed"]
    assert np.isfinite(b.u_north).all() and np.isfinite(b.v_east).all()
    # packing rounds to 0.001 m/s: half a step, carried through convex interpolation
    assert np.max(np.abs(a.u_north - b.u_north)) <= 0.0005 + 1e-12
    assert np.max(np.abs(a.v_east - b.v_east)) <= 0.0005 + 1e-12


def test_cm_per_second_is_converted(tmp_path):
    shape = (FILE_LAT.size, FILE_LON.size)
    f = read_forecast(write_nc(tmp_path / "cm.nc", _uniform(shape, 25.0), _uniform(shape, -50.0),
                               units="cm/s"), _grid())
    assert f.layout["to_mps"] == 0.01
    assert np.allclose(f.u_north, -0.5, atol=1e-15) and np.allclose(f.v_east, 0.25, atol=1e-15)


@pytest.mark.parametrize("units", ["m s-1", "m/s", "meter second-1", "metres second-1",
                                   "m.s-1", "m s^-1", "m s**-1", "ms-1", "meters per second",
                                   "M S-1", " m  s-1 ", "m sec-1"])
def test_usual_spellings_of_metres_per_second(units):
    assert velocity_factor(units) == 1.0


@pytest.mark.parametrize("units", ["knots", "kt", "m", "s", "m s-2", "km/h", "1", "",
                                   "mm/s", "degree"])
def test_other_units_are_not_metres_per_second(units):
    assert velocity_factor(units) is None


# --- the interpolation rule --------------------------------------------------------------
def _hand_forecast():
    """nt = 2, nz = 3, nx = 2, ny = 3, value = 1000 kt + 100 kz + 10 i + j (+ 0.5 for v)."""
    kt, kz, i, j = np.meshgrid(np.arange(2), np.arange(3), np.arange(2), np.arange(3),
                               indexing="ij")
    u = 1000.0 * kt + 100.0 * kz + 10.0 * i + j
    return Forecast(source="hand", x0=100.0, y0=-50.0, dx=20.0, dy=10.0,
                    times_s=np.array([-60.0, 540.0]), depths_m=np.array([0.0, 10.0, 40.0]),
                    u_north=u, v_east=u + 0.5, depart="2026-01-01T00:00:00Z",
                    file_time_range=None, variables={}, standard_names={})


def test_interpolation_matches_hand_computed_values():
    f = _hand_forecast()
    # x = 105 -> fi 0.25; y = -35 -> fj 1.5; t = 240 -> (240 + 60) / 600 = 0.5 into record 0;
    # z = 25 -> layer 1 + (25 - 10) / 30 = 0.5: 1000 * 0.5 + 100 * 1.5 + 10 * 0.25 + 1.5
    assert f.sample([105.0, -35.0], t=240.0, z=25.0) == pytest.approx([654.0, 654.5], abs=1e-9)
    # on a node exactly
    assert f.sample([120.0, -30.0], t=540.0, z=10.0) == pytest.approx([1112.0, 1112.5])
    # z = 4 -> 0.4 into layer 0; t = -60 is record 0: 100 * 0.4 + 10 * 1 + 0
    assert f.sample([120.0, -50.0], t=-60.0, z=4.0) == pytest.approx([50.0, 50.5])
    # outside every axis the edge holds: x, y below, t after the last record, z too deep
    assert f.sample([-1e4, -1e4], t=1e9, z=1e4) == pytest.approx([1200.0, 1200.5])
    assert f.sample([1e4, 1e4], t=-1e9, z=-5.0) == pytest.approx([12.0, 12.5])
    # None: t = 0 (departure) and the top layer: 1000 * 0.1 + 0 + 10 * 0.5 + 2 * 0.5 ...
    assert f.sample([110.0, -45.0]) == pytest.approx([100.0 + 5.0 + 0.5, 106.0], abs=1e-9)


def test_interpolation_is_exact_on_a_multilinear_field_and_agrees_with_at():
    f = _hand_forecast()
    rng = np.random.default_rng(5)
    n = 300
    xy = rng.uniform([100, -50], [120, -30], (n, 2))
    t = rng.uniform(-60, 540, n)
    z = rng.uniform(0, 40, n)
    kz = np.interp(z, f.depths_m, [0, 1, 2])
    want = 1000 * (t + 60) / 600 + 100 * kz + 10 * (xy[:, 0] - 100) / 20 + (xy[:, 1] + 50) / 10
    got = f.sample(xy, t=t, z=z)
    assert np.allclose(got[:, 0], want, rtol=0, atol=1e-9)
    assert np.allclose(got[:, 1], want + 0.5, rtol=0, atol=1e-9)
    for tq, zq in [(0.0, 0.0), (123.0, 7.0), (600.0, 50.0), (-100.0, 33.0)]:
        cf = f.at(tq, zq)
        assert np.allclose(cf.sample(xy), f.sample(xy, t=tq, z=zq), rtol=1e-13, atol=1e-10)


def test_axis_weights_rule():
    nodes = np.array([0.0, 1.0, 3.0, 7.0])
    k, w = axis_weights(nodes, np.array([-1.0, 0.0, 0.5, 1.0, 2.0, 6.0, 7.0, 9.0]))
    assert k.tolist() == [0, 0, 0, 1, 1, 2, 2, 2]
    assert np.allclose(w, [0, 0, 0.5, 0, 0.5, 0.75, 1.0, 1.0])
    k, w = axis_weights(np.array([5.0]), np.array([-3.0, 5.0, 80.0]))
    assert k.tolist() == [0, 0, 0] and w.tolist() == [0, 0, 0]


# --- departure ----------------------------------------------------------------------------
def _hourly(tmp_path, n=7, name="h.nc", **kw):
    e = np.arange(n, dtype=float)[:, None, None] * np.ones((1, FILE_LAT.size, FILE_LON.size))
    return write_nc(tmp_path / name, 0.1 * e, -0.1 * e, times=np.arange(n), **kw)


def test_departure_defaults_to_the_first_time_and_keeps_the_record_before(tmp_path):
    p = _hourly(tmp_path)
    g = _grid()
    f = read_forecast(p, g)
    assert f.depart == "2026-12-16T00:00:00Z"
    assert f.file_time_range == ("2026-12-16T00:00:00Z", "2026-12-16T06:00:00Z")
    assert f.times_s.tolist() == [3600.0 * k for k in range(7)]
    f = read_forecast(p, g, depart="2026-12-16T02:30:00Z")
    assert f.times_s.tolist() == [-1800.0, 1800.0, 5400.0, 9000.0, 12600.0]
    assert f.layout["records_before_departure_dropped"] == 2
    assert f.sample([50.0, 50.0], t=0.0) == pytest.approx([-0.25, 0.25])  # 2.5 h in
    f = read_forecast(p, g, depart="2026-12-16T03:00:00Z")  # on a record
    assert f.times_s[0] == 0.0 and f.last_time_s == 3 * 3600.0
    f = read_forecast(p, g, depart="2026-12-16T06:00:00Z")  # the last record
    assert f.times_s.tolist() == [0.0] and f.steady


def test_departure_in_other_forms_is_the_same_instant(tmp_path):
    p = _hourly(tmp_path)
    g = _grid()
    want = read_forecast(p, g, depart="2026-12-16T02:30:00Z")
    tz = dt.timezone(dt.timedelta(hours=-3, minutes=-30))  # Newfoundland standard time
    for d in ("2026-12-16T02:30:00+00:00", "2026-12-15T23:00:00-03:30",
              "2026-12-16 02:30", dt.datetime(2026, 12, 16, 2, 30),
              dt.datetime(2026, 12, 15, 23, 0, tzinfo=tz),
              np.datetime64("2026-12-16T02:30")):
        f = read_forecast(p, g, depart=d)
        assert f.depart == "2026-12-16T02:30:00Z"
        assert np.array_equal(f.times_s, want.times_s)
    assert str(parse_utc("2026-12-16")) == "2026-12-16T00:00:00.000000000"
    with pytest.raises(InputError, match="depart 'tomorrow' is not an ISO 8601"):
        read_forecast(p, g, depart="tomorrow")


def test_time_in_hours_since_2000_and_days_since_1950_read_alike(tmp_path):
    g = _grid()
    e = np.ones((3, FILE_LAT.size, FILE_LON.size)) * np.array([0.1, 0.2, 0.3])[:, None, None]
    h0 = (np.datetime64("2026-12-16T00:00") - np.datetime64("2000-01-01T00:00")) / \
        np.timedelta64(1, "h")
    d0 = (np.datetime64("2026-12-16T00:00") - np.datetime64("1950-01-01T00:00")) / \
        np.timedelta64(1, "D")
    a = read_forecast(write_nc(tmp_path / "a.nc", e, e, times=h0 + np.array([0, 3, 6]),
                               time_units="hours since 2000-01-01 00:00:00"), g)
    b = read_forecast(write_nc(tmp_path / "b.nc", e, e, times=d0 + np.array([0, 3, 6]) / 24,
                               time_units="days since 1950-01-01", calendar="gregorian"), g)
    c = read_forecast(write_nc(tmp_path / "c.nc", e, e, times=[0, 10800, 21600],
                               time_units="seconds since 2026-12-16T03:30:00+03:30"), g)
    for f in (a, b, c):
        assert f.depart == "2026-12-16T00:00:00Z"
        assert np.allclose(f.times_s, [0, 10800, 21600], atol=1e-3)
        assert np.array_equal(f.u_north, a.u_north)


# --- land, missing cells, depth ----------------------------------------------------------
def test_land_is_filled_from_the_nearest_water_and_nothing_is_nan(tmp_path):
    """Water in the southern rows only, value = its longitude's linear function; the land
    rows take the nearest water row (the same column), so the field stays linear in lon."""
    lat2, lon2 = np.meshgrid(FILE_LAT, FILE_LON, indexing="ij")
    east = 0.2 + 4.0 * (lon2 + 58.1)
    north = 0.1 - 2.0 * (lon2 + 58.1)
    land = lat2 > 49.025  # everything north of the chart's southern edge is land
    east[land] = np.nan
    north[land] = np.nan
    g = _grid()
    f = read_forecast(write_nc(tmp_path / "land.nc", east, north, dtype=np.float64), g)
    assert np.isfinite(f.u_north).all() and np.isfinite(f.v_east).all()
    assert 0 < f.layout["filled_cells"] <= int(land.sum())  # the land cells near the chart
    xy = np.random.default_rng(0).uniform([0, 0], g.extent_m, (100, 2))
    lon = g.xy_to_latlon(xy)[:, 1]
    got = f.sample(xy)
    assert np.allclose(got[:, 1], 0.2 + 4.0 * (lon + 58.1), atol=2e-6)
    assert np.allclose(got[:, 0], 0.1 - 2.0 * (lon + 58.1), atol=2e-6)


def test_a_cell_missing_one_component_is_missing_for_both(tmp_path):
    shape = (FILE_LAT.size, FILE_LON.size)
    east, north = _uniform(shape, 0.3), _uniform(shape, 0.4)
    east[4, 4] = 5.0
    north[4, 4] = np.nan  # u present, v missing: the cell is land for both
    f = read_forecast(write_nc(tmp_path / "m.nc", east, north), _grid())
    assert np.allclose(f.v_east, 0.3, atol=1e-7) and np.allclose(f.u_north, 0.4, atol=1e-7)


def test_layers_below_the_seafloor_take_the_layer_above(tmp_path):
    shape = (2, 4, FILE_LAT.size, FILE_LON.size)
    e = np.ones(shape) * np.array([0.5, 0.4, 0.3, 0.2])[None, :, None, None]
    n = -e
    e[:, 0] = np.nan  # the top layer missing (e.g. a model with no surface value)
    n[:, 0] = np.nan
    e[:, 3] = np.nan  # the deepest layer below the seafloor everywhere near the chart
    n[:, 3] = np.nan
    e[:, 2, :, :5] = np.nan  # part of a layer missing: nearest in that layer
    n[:, 2, :, :5] = np.nan
    f = read_forecast(write_nc(tmp_path / "z.nc", e, n, times=[0, 1],
                               depth=[1.0, 10.0, 50.0, 200.0], dtype=np.float64), _grid())
    assert np.allclose(f.v_east[:, 0], 0.4) and np.allclose(f.v_east[:, 1], 0.4)
    assert np.allclose(f.v_east[:, 2], 0.3) and np.allclose(f.v_east[:, 3], 0.3)
    assert np.allclose(f.u_north, -f.v_east)


def test_a_chart_far_inside_the_files_land_still_gets_water_values(tmp_path):
    lat = np.round(np.arange(48.8, 49.3001, 0.01), 6)
    lon = np.round(np.arange(-58.6, -57.6001, 0.01), 6)
    e = np.full((lat.size, lon.size), np.nan)
    n = np.full_like(e, np.nan)
    e[:, :3] = 0.7  # water only 30+ cells west of the chart
    n[:, :3] = -0.2
    f = read_forecast(write_nc(tmp_path / "far.nc", e, n, lat=lat, lon=lon), _grid())
    assert np.allclose(f.v_east, 0.7, atol=1e-7) and np.allclose(f.u_north, -0.2, atol=1e-7)


def test_depth_axis_descending_in_the_file_is_sorted(tmp_path):
    shape = (3, FILE_LAT.size, FILE_LON.size)
    e = np.ones(shape) * np.array([0.1, 0.2, 0.3])[:, None, None]
    f = read_forecast(write_nc(tmp_path / "d.nc", e, e, depth=[100.0, 20.0, 0.5]), _grid())
    assert f.depths_m.tolist() == [0.5, 20.0, 100.0]
    assert np.allclose(f.v_east[0, :, 0, 0], [0.3, 0.2, 0.1], atol=1e-7)


def test_variables_found_by_standard_name_common_names_or_given(tmp_path):
    shape = (FILE_LAT.size, FILE_LON.size)
    e, n = _uniform(shape, 0.1), _uniform(shape, 0.2)
    g = _grid()
    f = read_forecast(write_nc(tmp_path / "s.nc", e, n, names=("cur_e", "cur_n")), g)
    assert f.variables == {"east": "cur_e", "north": "cur_n"}
    assert f.standard_names["east"] == "eastward_sea_water_velocity"
    for names in (("water_u", "water_v"), ("u", "v"), ("U", "V"), ("uo", "vo")):
        f = read_forecast(write_nc(tmp_path / f"{names[0]}.nc", e, n, names=names, std=False),
                          g)
        assert f.variables == {"east": names[0], "north": names[1]}
        assert np.allclose(f.v_east, 0.1, atol=1e-7)
    f = read_forecast(write_nc(tmp_path / "x.nc", n, e, names=("a", "b"), std=False), g,
                      variables={"east": "b", "north": "a"})
    assert np.allclose(f.v_east, 0.1, atol=1e-7) and np.allclose(f.u_north, 0.2, atol=1e-7)


def test_dimension_order_does_not_matter(tmp_path):
    rng = np.random.default_rng(8)
    shape = (2, 3, FILE_LAT.size, FILE_LON.size)
    e, n = rng.normal(0, 0.3, shape), rng.normal(0, 0.3, shape)
    kw = dict(times=[0, 1], depth=[0.5, 5.0, 50.0])
    a = read_forecast(write_nc(tmp_path / "a.nc", e, n, **kw), _grid())
    p = write_nc(tmp_path / "b.nc", e, n, **kw)
    ds = xr.open_dataset(p).load().transpose("longitude", "depth", "latitude", "time")
    p2 = str(tmp_path / "c.nc")
    ds.to_netcdf(p2)
    b = read_forecast(p2, _grid())
    assert np.array_equal(a.u_north, b.u_north) and np.array_equal(a.v_east, b.v_east)


def test_lat_lon_names_and_length_one_dims(tmp_path):
    shape = (1, 1, FILE_LAT.size, FILE_LON.size)  # time, depth of one
    e = _uniform(shape, 0.1)
    f = read_forecast(write_nc(tmp_path / "n.nc", e, e, times=[5.0], depth=[3.0],
                               latlon_names=("lat", "lon")), _grid(),
                      depart="2026-12-16T05:00:00Z")
    assert f.shape[:2] == (1, 1) and f.depths_m.tolist() == [3.0]
    assert f.layout["lat"] == "lat" and f.steady


# --- bad files: one clear line each -------------------------------------------------------
def _err(excinfo, path, *parts):
    msg = str(excinfo.value)
    assert isinstance(excinfo.value, DataFileError) and isinstance(excinfo.value, InputError)
    assert "\n" not in msg, msg
    assert str(path) in msg, msg
    for part in parts:
        assert part in msg, msg
    return msg


def test_missing_file_and_not_netcdf(tmp_path):
    g = _grid()
    with pytest.raises(DataFileError) as e:
        read_forecast(tmp_path / "nope.nc", g)
    _err(e, tmp_path / "nope.nc", "no such file")
    txt = tmp_path / "notes.nc"
    txt.write_text("uo,vo\n1,2\n")
    with pytest.raises(DataFileError) as e:
        read_forecast(txt, g)
    _err(e, txt, "not a readable NetCDF file")
    png = os.path.join(ROOT, "maps", "charts", "benoits_cove.png")
    with pytest.raises(DataFileError) as e:
        read_forecast(png, g)
    _err(e, png, "not a readable NetCDF file")
    with pytest.raises(DataFileError) as e:
        read_forecast(tmp_path, g)
    _err(e, tmp_path, "folder")


def test_no_velocity_variables_lists_what_was_found(tmp_path):
    shape = (FILE_LAT.size, FILE_LON.size)
    p = write_nc(tmp_path / "t.nc", _uniform(shape, 1.0), _uniform(shape, 2.0),
                 names=("thetao", "so"), std=False,
                 extra={"zos": (("latitude", "longitude"), np.zeros(shape),
                                {"standard_name": "sea_surface_height_above_geoid"})})
    with pytest.raises(DataFileError) as e:
        read_forecast(p, _grid())
    _err(e, p, "no velocity variables", "thetao", "so", "zos (sea_surface_height_above_geoid)",
         "uo/vo", "water_u/water_v", "variables=")
    with pytest.raises(DataFileError) as e:
        read_forecast(p, _grid(), variables={"east": "uo", "north": "so"})
    _err(e, p, "has no variable 'uo'")


def test_file_not_covering_the_chart_names_both_boxes(tmp_path):
    shape = (FILE_LAT.size, FILE_LON.size)
    p = write_nc(tmp_path / "far.nc", _uniform(shape, 0.1), _uniform(shape, 0.1),
                 lat=FILE_LAT + 0.05)
    with pytest.raises(DataFileError) as e:
        read_forecast(p, _grid())
    msg = _err(e, p, "does not cover the chart", "the file spans lat 49.0450..49.1350",
               "the chart spans lat 49.0283..49.046")
    assert "lon -58.1441..-58.103" in msg
    # a big chart running off the file's east edge, and 0..360 files say it their way
    p = write_nc(tmp_path / "far360.nc", _uniform(shape, 0.1), _uniform(shape, 0.1),
                 lon=FILE_LON + 360.0)
    with pytest.raises(DataFileError) as e:
        read_forecast(p, _grid(w=1200))
    _err(e, p, "does not cover the chart", "longitudes 0..360", "lon 301.8559..")


def test_half_a_cell_beyond_the_outermost_nodes_is_covered(tmp_path):
    g = _grid()
    ll = g.xy_to_latlon(np.array([[0.0, 0.0], [2000.0, 3000.0]]))
    # two nodes each way, inside the chart's box by 0.004 deg (lat; the cell is 0.0100 deg,
    # so the chart ends 0.004 < 0.005 beyond them) and 0.01 deg (lon; cell 0.021 deg)
    lat = np.array([ll[0, 0] + 0.004, ll[1, 0] - 0.004])
    lon = np.array([ll[0, 1] + 0.01, ll[1, 1] - 0.01])
    shape = (2, 2)
    f = read_forecast(write_nc(tmp_path / "tight.nc", _uniform(shape, 0.1),
                               _uniform(shape, 0.2), lat=lat, lon=lon), g)
    assert np.allclose(f.v_east, 0.1, atol=1e-7)
    # 0.007 deg inside: the cell is 0.004 deg, so the chart runs 0.005 deg past its half
    lat_far = np.array([ll[0, 0] + 0.007, ll[1, 0] - 0.007])
    p = write_nc(tmp_path / "short.nc", _uniform(shape, 0.1), _uniform(shape, 0.2), lat=lat_far,
                 lon=lon)
    with pytest.raises(DataFileError, match="does not cover the chart"):
        read_forecast(p, g)


def test_departure_outside_the_time_range(tmp_path):
    p = _hourly(tmp_path)
    for d in ("2026-12-15T23:59:59Z", "2026-12-16T06:00:01Z", "2027-01-01T00:00:00Z"):
        with pytest.raises(DataFileError) as e:
            read_forecast(p, _grid(), depart=d)
        _err(e, p, "is outside the file's time range 2026-12-16T00:00:00Z .. "
             "2026-12-16T06:00:00Z")


@pytest.mark.parametrize("units,part", [("knots", "has units 'knots', not m/s"),
                                        ("m", "has units 'm', not m/s"),
                                        (None, "has no units attribute")])
def test_units_not_metres_per_second(tmp_path, units, part):
    shape = (FILE_LAT.size, FILE_LON.size)
    p = write_nc(tmp_path / "k.nc", _uniform(shape, 1.0), _uniform(shape, 1.0), units=units)
    with pytest.raises(DataFileError) as e:
        read_forecast(p, _grid())
    _err(e, p, part)


@pytest.mark.parametrize("attrs,depth,part", [
    ({"units": "m", "positive": "up"}, [0.0, -10.0], "positive up"),
    ({"units": "m"}, [-0.5, -10.0], "is negative"),
    ({"units": "m", "standard_name": "height"}, [0.0, 10.0], "positive up"),
    ({"units": "sigma_level"}, [0.0, 0.5], "only depths in metres"),
])
def test_depth_axis_positive_up_or_not_metres(tmp_path, attrs, depth, part):
    shape = (2, FILE_LAT.size, FILE_LON.size)
    p = write_nc(tmp_path / "up.nc", _uniform(shape, 0.1), _uniform(shape, 0.1), depth=depth,
                 depth_attrs=attrs)
    with pytest.raises(DataFileError) as e:
        read_forecast(p, _grid())
    _err(e, p, part)


def test_all_nan_velocity(tmp_path):
    shape = (2, FILE_LAT.size, FILE_LON.size)
    p = write_nc(tmp_path / "nan.nc", np.full(shape, np.nan), np.full(shape, np.nan),
                 times=[0, 1])
    with pytest.raises(DataFileError) as e:
        read_forecast(p, _grid())
    _err(e, p, "is all NaN")
    e2 = np.ones(shape)
    e2[1] = np.nan  # one record empty
    p = write_nc(tmp_path / "nan1.nc", e2, e2, times=[0, 1])
    with pytest.raises(DataFileError) as e:
        read_forecast(p, _grid())
    _err(e, p, "is all NaN at 2026-12-16T01:00:00Z")


def test_other_bad_files(tmp_path):
    g = _grid()
    shape = (FILE_LAT.size, FILE_LON.size)
    one = _uniform(shape, 0.1)
    # a chart without a georeference
    p = write_nc(tmp_path / "ok.nc", one, one)
    with pytest.raises(DataFileError) as e:
        read_forecast(p, _grid(georef=False))
    _err(e, p, "the chart is not georeferenced")
    # an undeclared fill value (-9999 written as data)
    bad = one.copy()
    bad[4, 4] = -9999.0  # under the chart
    p = write_nc(tmp_path / "fill.nc", bad, one)
    with pytest.raises(DataFileError) as e:
        read_forecast(p, g)
    _err(e, p, "not a current", "_FillValue")
    # a model calendar
    p = write_nc(tmp_path / "cal.nc", one[None], one[None], times=[0.0], calendar="360_day")
    with pytest.raises(DataFileError) as e:
        read_forecast(p, g)
    _err(e, p, "'360_day' calendar")
    # time without CF units
    p = write_nc(tmp_path / "tu.nc", one[None], one[None], times=[0.0], time_units="hours")
    with pytest.raises(DataFileError) as e:
        read_forecast(p, g)
    _err(e, p, "not in CF time units")
    # two variables with the eastward standard name
    p = write_nc(tmp_path / "two.nc", one, one, names=("ue1", "vn1"), extra={
        "ue2": (("latitude", "longitude"), one, {"standard_name": "eastward_sea_water_velocity",
                                                 "units": "m/s"})})
    with pytest.raises(DataFileError) as e:
        read_forecast(p, g)
    _err(e, p, "several variables have standard_name eastward_sea_water_velocity")
    # a curvilinear grid
    ds = xr.Dataset({"uo": (("y", "x"), one, {"units": "m/s"}),
                     "vo": (("y", "x"), one, {"units": "m/s"})},
                    coords={"latitude": (("y", "x"), np.zeros(shape)),
                            "longitude": (("y", "x"), np.zeros(shape))})
    p = str(tmp_path / "curv.nc")
    ds.to_netcdf(p)
    with pytest.raises(DataFileError) as e:
        read_forecast(p, g)
    _err(e, p, "curvilinear")
    # an extra dimension that is not time or depth
    p = write_nc(tmp_path / "ens.nc", np.ones((2, 1) + shape), np.ones((2, 1) + shape),
                 times=[0, 1], depth=[0.0])
    ds = xr.open_dataset(p).load()
    ds = ds.rename({"time": "member"}).drop_vars("member")
    p2 = str(tmp_path / "ens2.nc")
    ds.to_netcdf(p2)
    with pytest.raises(DataFileError) as e:
        read_forecast(p2, g)
    _err(e, p2, "dimension 'member' of size 2")


# --- the bundled samples ------------------------------------------------------------------
@pytest.fixture(scope="module")
def bundled_chart():
    from tools.make_sample_forecast import load_bundled_chart

    return load_bundled_chart()


def test_bundled_samples_are_small_and_made_by_the_script(tmp_path, bundled_chart):
    from tools.make_sample_forecast import main

    assert os.path.getsize(SAMPLE_CURRENTS) < 100 * 1024
    assert os.path.getsize(SAMPLE_BATHY) < 50 * 1024
    assert main(["--out-dir", str(tmp_path)]) == 0
    # the committed files are what the script writes today; values are compared with a
    # tolerance so that a sub-millimetre change of the georeference (which places the
    # field) does not flip an int16 rounding or a wet/dry node and fail the suite
    for name, var, atol in ((SAMPLE_CURRENTS, "uo", 1e-4), (SAMPLE_CURRENTS, "vo", 1e-4),
                            (SAMPLE_BATHY, "elevation", 1.0)):
        a = xr.open_dataset(name)
        b = xr.open_dataset(tmp_path / os.path.basename(name))
        assert a.attrs == b.attrs and list(a.data_vars) == list(b.data_vars)
        for c in a.coords:
            assert np.array_equal(a[c].values, b[c].values)
        va, vb = a[var].values.astype(float), b[var].values.astype(float)
        both = np.isfinite(va) & np.isfinite(vb)
        assert np.mean(np.isfinite(va) == np.isfinite(vb)) > 0.999
        assert np.max(np.abs(va[both] - vb[both])) <= atol


def test_bundled_forecast_reads_on_the_bundled_chart(bundled_chart):
    from tools.make_sample_forecast import DEPTHS_M, depth_profile

    f = read_forecast(SAMPLE_CURRENTS, bundled_chart)
    assert f.variables == {"east": "uo", "north": "vo"}
    assert f.file_time_range == ("2026-12-16T00:00:00Z", "2026-12-18T00:00:00Z")
    assert f.shape[:2] == (49, 7) and np.allclose(f.depths_m, DEPTHS_M, atol=1e-5)
    assert np.isfinite(f.u_north).all() and np.isfinite(f.v_east).all()
    assert f.layout["filled_cells"] > 0  # the file has land and below-seafloor cells
    assert 0.5 < f.max_speed < 1.5
    # the depth profile: below 60 m the current is a tenth of the surface current at the same
    # node wherever both layers come from the same wet file cells (most of the chart)
    s0 = np.hypot(f.u_north[:, 0], f.v_east[:, 0])
    s5 = np.hypot(f.u_north[:, 5], f.v_east[:, 5])
    ratio = np.median(s5 / np.maximum(s0, 1e-9))
    assert ratio == pytest.approx(depth_profile(DEPTHS_M[5]), rel=0.05)
    assert depth_profile([0, 30, 45, 60, 200]) == pytest.approx([1, 1, 0.55, 0.1, 0.1])


def test_bundled_forecast_in_hycom_layout_reads_the_same(tmp_path, bundled_chart):
    """The sample field written as HYCOM writes it: water_u/water_v packed int16
    (scale 0.001, _FillValue -30000), lon 0..360, lat/lon names, hours since 2000."""
    from tools.make_sample_forecast import (DEPTHS_M, FORECAST_LAT, FORECAST_LON, START_UTC,
                                            forecast_arrays, forecast_times_s)

    un, ve = forecast_arrays(bundled_chart)
    h0 = (np.datetime64(START_UTC) - np.datetime64("2000-01-01T00:00:00")) / \
        np.timedelta64(1, "h")
    dims = ("time", "depth", "lat", "lon")
    ds = xr.Dataset(
        {"water_u": (dims, ve, {"units": "m/s", "long_name": "Eastward Water Velocity"}),
         "water_v": (dims, un, {"units": "m/s", "long_name": "Northward Water Velocity"})},
        coords={"time": ("time", h0 + forecast_times_s() / 3600.0,
                         {"units": "hours since 2000-01-01 00:00:00", "calendar": "gregorian"}),
                "depth": ("depth", DEPTHS_M, {"units": "m", "positive": "down"}),
                "lat": ("lat", FORECAST_LAT, {"units": "degrees_north"}),
                "lon": ("lon", FORECAST_LON % 360.0, {"units": "degrees_east"})})
    enc = {v: {"dtype": "int16", "scale_factor": 0.001, "add_offset": 0.0,
               "_FillValue": np.int16(-30000), "zlib": True} for v in ("water_u", "water_v")}
    p = str(tmp_path / "hycom.nc")
    ds.to_netcdf(p, encoding=enc)
    h = read_forecast(p, bundled_chart)
    c = read_forecast(SAMPLE_CURRENTS, bundled_chart)
    assert h.variables == {"east": "water_u", "north": "water_v"}
    assert h.layout["lon_convention"] == "0..360" and h.layout["packed"]
    assert c.layout["lon_convention"] == "-180..180" and not c.layout["packed"]
    assert h.depart == c.depart and np.array_equal(h.times_s, c.times_s)
    assert np.allclose(h.depths_m, c.depths_m, atol=1e-5)
    assert (h.dx, h.dy, h.shape) == (c.dx, c.dy, c.shape)
    # int16 at 0.001 m/s: half a step, plus float32 rounding of the CMEMS values
    assert np.max(np.abs(h.u_north - c.u_north)) <= 0.0005 + 1e-6
    assert np.max(np.abs(h.v_east - c.v_east)) <= 0.0005 + 1e-6


# --- bathymetry ---------------------------------------------------------------------------
BLAT = np.round(np.arange(49.02, 49.06, 0.002), 6)
BLON = np.round(np.arange(-58.15, -58.099, 0.003), 6)


def _linear_depth(lat, lon):
    return 40.0 + 2000.0 * (lat - 49.02) - 500.0 * (lon + 58.15)


def _write_bathy(path, values, name="elevation", attrs=None, lat=BLAT, lon=BLON, **enc):
    ds = xr.Dataset({name: (("lat", "lon"), values, {"units": "m"} if attrs is None
                            else attrs)},
                    coords={"lat": ("lat", lat), "lon": ("lon", lon)})
    ds.to_netcdf(path, encoding={name: enc} if enc else None)
    return str(path)


def _cell_depth(g):
    """_linear_depth at the chart's cell centres (rows north to south)."""
    H, W = g.shape
    rc = np.stack(np.meshgrid(np.arange(H), np.arange(W), indexing="ij"), -1)
    ll = g.xy_to_latlon(g.rc_to_xy(rc))
    return _linear_depth(ll[..., 0], ll[..., 1])


def test_gebco_elevation_reads_as_depth_on_the_chart_cells(tmp_path):
    lat2, lon2 = np.meshgrid(BLAT, BLON, indexing="ij")
    depth = _linear_depth(lat2, lon2)
    g = _grid()
    b = read_bathymetry(_write_bathy(tmp_path / "g.nc", -depth), g)
    assert isinstance(b, Bathymetry) and b.variable == "elevation" and b.positive == "up"
    assert b.depth_m.shape == g.shape and np.isfinite(b.depth_m).all()
    # (the cells' lat/lon come from a 16-cell lattice: < 1e-8 deg, 2e-5 m of depth here)
    assert np.allclose(b.depth_m, _cell_depth(g), rtol=0, atol=1e-4)
    assert b.depth_m.min() > 10.0  # the test's seafloor is all water
    assert np.array_equal(b.depth_north_up, b.depth_m[::-1])


@pytest.mark.parametrize("name,attrs,positive,sign", [
    ("depth", {"units": "m"}, None, 1),
    ("z", {}, None, -1),
    ("bathymetry", {"units": "m", "positive": "down"}, None, 1),
    ("bathymetry", {"units": "m", "standard_name": "sea_floor_depth_below_geoid"}, None, 1),
    ("Band1", {"units": "m"}, None, -1),
    ("bathymetry", {"units": "m"}, "up", -1),
    ("elevation", {"units": "m"}, "down", 1),  # the caller overrides the file
])
def test_bathymetry_sign_conventions(tmp_path, name, attrs, positive, sign):
    lat2, lon2 = np.meshgrid(BLAT, BLON, indexing="ij")
    depth = _linear_depth(lat2, lon2)
    b = read_bathymetry(_write_bathy(tmp_path / "s.nc", sign * depth, name=name, attrs=attrs),
                        _grid(), positive=positive)
    assert b.variable == name
    assert np.allclose(b.depth_m, _cell_depth(_grid()), rtol=0, atol=1e-4)


def test_bathymetry_land_and_missing_read_as_dry(tmp_path):
    lat2, lon2 = np.meshgrid(BLAT, BLON, indexing="ij")
    elev = -_linear_depth(lat2, lon2)
    elev[:, -3:] = 25.0  # land on the east
    elev[10, 5] = np.nan  # a hole in the survey
    b = read_bathymetry(_write_bathy(tmp_path / "l.nc", elev.astype(np.float32)), _grid())
    assert np.isfinite(b.depth_m).all() and (b.depth_m >= 0).all()
    assert b.n_missing == 1
    # the cells around the hole are shallower than the survey says: unknown is dry
    g = _grid()
    hole = g.latlon_to_xy(np.array([BLAT[10], BLON[5]]))
    r, c = g.xy_to_rc(hole)
    assert b.depth_m[r, c] < 5.0
    assert (b.depth_m[:, -1] == 0).all()  # the chart's east edge is on land


def test_bathymetry_bad_files(tmp_path):
    g = _grid()
    lat2, lon2 = np.meshgrid(BLAT, BLON, indexing="ij")
    depth = _linear_depth(lat2, lon2)
    p = _write_bathy(tmp_path / "amb.nc", depth, name="bathymetry")
    with pytest.raises(DataFileError) as e:
        read_bathymetry(p, g)
    _err(e, p, "does not say its sign", "positive='up'")
    p = _write_bathy(tmp_path / "ft.nc", -depth, attrs={"units": "feet"})
    with pytest.raises(DataFileError) as e:
        read_bathymetry(p, g)
    _err(e, p, "units 'feet', not metres")
    p = _write_bathy(tmp_path / "small.nc", -depth, lat=BLAT - 0.5)
    with pytest.raises(DataFileError) as e:
        read_bathymetry(p, g)
    _err(e, p, "does not cover the chart")
    p = _write_bathy(tmp_path / "temp.nc", depth, name="temperature")
    with pytest.raises(DataFileError) as e:
        read_bathymetry(p, g)
    _err(e, p, "no seafloor variable", "temperature")
    with pytest.raises(DataFileError) as e:
        read_bathymetry(tmp_path / "none.nc", g)
    _err(e, tmp_path / "none.nc", "no such file")
    junk = tmp_path / "junk.nc"
    junk.write_bytes(b"\x00\x01not netcdf")
    with pytest.raises(DataFileError) as e:
        read_bathymetry(junk, g)
    _err(e, junk, "not a readable NetCDF file")
    p = _write_bathy(tmp_path / "ok.nc", -depth)
    with pytest.raises(DataFileError) as e:
        read_bathymetry(p, _grid(georef=False))
    _err(e, p, "not georeferenced")


def _write_geotiff(path, arr, lon0, lat0, step_lon, step_lat, nodata=None, tiepoint=True):
    from PIL import Image, TiffImagePlugin

    arr = np.asarray(arr)
    if arr.dtype == np.int16:
        im = Image.frombuffer("I;16", arr.shape[::-1], arr.astype("<i2").view("<u2").tobytes(),
                              "raw", "I;16", 0, 1)
    else:
        im = Image.fromarray(arr.astype(np.float32))
    info = TiffImagePlugin.ImageFileDirectory_v2()
    if arr.dtype == np.int16:
        info[339] = (2,)  # SampleFormat: signed integer
        info.tagtype[339] = 3
    if tiepoint:
        info[33550] = (step_lon, step_lat, 0.0)
        info.tagtype[33550] = 12
        info[33922] = (0.0, 0.0, 0.0, lon0, lat0, 0.0)  # outer NW corner of pixel (0, 0)
        info.tagtype[33922] = 12
    if nodata is not None:
        info[42113] = str(nodata)
    im.save(path, tiffinfo=info)
    return str(path)


@pytest.mark.parametrize("dtype", [np.int16, np.float32])
def test_geotiff_bathymetry(tmp_path, dtype):
    step = 0.002
    lon0, lat0 = -58.16, 49.07  # NW corner
    H, W = 30, 40
    lat_c = lat0 - step * (np.arange(H) + 0.5)
    lon_c = lon0 + step * (np.arange(W) + 0.5)
    lat2, lon2 = np.meshgrid(lat_c, lon_c, indexing="ij")
    elev = np.round(-_linear_depth(lat2, lon2)).astype(dtype)
    p = _write_geotiff(tmp_path / "b.tif", elev, lon0, lat0, step, step)
    g = _grid()
    b = read_bathymetry(p, g)
    assert b.layout["format"] == "geotiff" and b.positive == "up"
    nc = read_bathymetry(_write_bathy(tmp_path / "same.nc", elev.astype(float), lat=lat_c,
                                      lon=lon_c), g)
    assert np.allclose(b.depth_m, nc.depth_m, rtol=0, atol=1e-9)
    # nodata -> missing -> dry
    elev2 = elev.copy()
    elev2[15, 20] = -32768 if dtype == np.int16 else -9999.0
    p = _write_geotiff(tmp_path / "nd.tif", elev2, lon0, lat0, step, step,
                       nodata=-32768 if dtype == np.int16 else -9999)
    b2 = read_bathymetry(p, g)
    assert b2.n_missing == 1 and b2.depth_m.min() < b.depth_m.min()


def test_geotiff_without_tags_or_projected_is_refused(tmp_path):
    g = _grid()
    arr = np.full((10, 10), -50.0, np.float32)
    p = _write_geotiff(tmp_path / "plain.tif", arr, 0, 0, 1, 1, tiepoint=False)
    with pytest.raises(DataFileError) as e:
        read_bathymetry(p, g)
    _err(e, p, "no GeoTIFF georeference")
    p = _write_geotiff(tmp_path / "utm.tif", arr, 420000.0, 5430000.0, 30.0, 30.0)
    with pytest.raises(DataFileError) as e:
        read_bathymetry(p, g)
    _err(e, p, "projected coordinates")


def test_depth_limits_rule():
    seafloor = np.array([[0.0, 3.0, 5.0], [5.5, 50.0, 300.0]])
    lim = depth_limits(seafloor, depth_max=100.0)  # default clearance 5 m
    assert lim.max_depth_m.tolist() == [[-5.0, -2.0, 0.0], [0.5, 45.0, 100.0]]
    assert lim.too_shallow.tolist() == [[True, True, False], [False, False, False]]
    lim = depth_limits(seafloor, depth_max=40.0, bottom_clearance=10.0)
    assert lim.max_depth_m.tolist() == [[-10.0, -7.0, -5.0], [-4.5, 40.0, 40.0]]
    assert lim.too_shallow.tolist() == [[True, True, True], [True, False, False]]
    with pytest.raises(InputError, match="bottom_clearance"):
        depth_limits(seafloor, 100.0, -1.0)


def test_bundled_bathymetry_has_a_shoal_on_the_default_route(bundled_chart):
    from tools.make_sample_forecast import SHOAL_XY

    g = bundled_chart
    b = read_bathymetry(SAMPLE_BATHY, g)
    assert b.depth_m.shape == g.shape and np.isfinite(b.depth_m).all()
    lim = b.limits(depth_max=100.0)
    shoal = tuple(g.xy_to_rc(np.array(SHOAL_XY)))
    assert g.free[shoal] and lim.too_shallow[shoal]  # water on the chart, too shallow to pass
    # the straight line from the default start to its first goal crosses it
    start, goal = np.array([2095.0, 305.0]), np.array([345.0, 2455.0])
    line = start + np.linspace(0, 1, 2001)[:, None] * (goal - start)
    rc = g.xy_to_rc(line)
    assert lim.too_shallow[rc[:, 0], rc[:, 1]][g.free[rc[:, 0], rc[:, 1]]].any()
    # land on the chart is dry in the bathymetry too (the sample is made from the chart)
    assert np.mean(lim.too_shallow[~g.free]) > 0.95  # (the 3" grid blurs the shore)
    assert 100.0 < b.depth_m.max() < 160.0


def test_cell_latlon_lattice_matches_the_georeference():
    from ocean.regrid import cell_latlon

    for h, w, res in ((200, 300, 10.0), (37, 1000, 10.0), (500, 3, 25.0)):
        g = _grid(h, w, res)
        rc = np.stack(np.meshgrid(np.arange(h), np.arange(w), indexing="ij"), -1)
        exact = g.xy_to_latlon(g.rc_to_xy(rc))
        assert np.max(np.abs(cell_latlon(g) - exact)) < 1e-8  # degrees: 1.1 mm
