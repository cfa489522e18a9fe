"""Write the bundled sample ocean data for the bundled chart (maps/charts/benoits_cove.png).

Two small files, read with the chart's georeference from its world file (through
``maps.chart.load_chart``), both SYNTHETIC (a worked example of the formats, not a real
forecast or survey):

- ``ocean/data/benoits_cove_currents.nc``: a current forecast in the CMEMS layout (``uo``,
  ``vo`` float32 with their CF standard names, dimensions (time, depth, latitude,
  longitude), ``time`` in "hours since 1950-01-01", ``depth`` positive down), on a
  0.01 deg x 0.015 deg grid (~1.1 km, like a regional product) over and around the chart,
  48 h hourly from 2026-12-16T00:00:00Z at seven of CMEMS's depth levels. The current is
  a semi-diurnal (M2, 12.42 h) tidal ellipse along the arm plus a weak residual flow,
  strong near the surface and tapering to 10 % between 30 m and 60 m
  (:func:`depth_profile`); NaN over land and below the seafloor, as a real product writes.
- ``ocean/data/benoits_cove_bathymetry.nc``: a GEBCO-style seafloor (``elevation`` int16,
  metres, positive up, negative below sea level, ``lat``/``lon``), at 3 arc-seconds, that
  deepens away from the chart's shore and has a flat-topped shoal (crest 1 m below the
  surface) on the straight line from the default scenario's start to its first goal.

Run ``python tools/make_sample_forecast.py`` to rewrite them (deterministic). The field
functions here are also what the tests use to write the same field in other layouts.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
CHART = os.path.join(ROOT, "maps", "charts", "benoits_cove.png")
OUT_DIR = os.path.join(ROOT, "ocean", "data")
CURRENTS_NAME = "benoits_cove_currents.nc"
BATHYMETRY_NAME = "benoits_cove_bathymetry.nc"

START_UTC = "2026-12-16T00:00:00"
HOURS = 48
M2_PERIOD_S = 12.42 * 3600.0
DEPTHS_M = np.array([0.494, 5.078, 11.405, 21.599, 40.344, 65.807, 109.729])
"""Seven of the CMEMS global model's depth levels (m)."""

FORECAST_LAT = np.round(np.arange(49.010, 49.0701, 0.010), 6)
FORECAST_LON = np.round(np.arange(-58.175, -58.0849, 0.015), 6)
BATHY_STEP_DEG = 1.0 / 1200.0  # 3 arc-seconds
BATHY_LAT = (49.015, 49.065)
BATHY_LON = (-58.165, -58.090)

# the tide: an ellipse along the arm (20 deg east of north), a residual flow, a phase that
# runs west to east
TIDE_AXIS_DEG = 20.0
TIDE_MAJOR_MPS = 0.8
TIDE_MINOR_MPS = 0.1
RESIDUAL_MPS = (0.08, 0.05)  # (north, east)
PHASE_PER_DEG_LON = 2.0 * np.pi * 0.5  # half a cycle per degree of longitude

# the seafloor
DEEP_M = 150.0
SHORE_DEPTH_M = 3.0
SLOPE_SCALE_M = 400.0
SHOAL_XY = (1250.0, 1350.0)  # NED metres on the chart, on the start -> goal 1 line
SHOAL_RADIUS_M = 300.0
SHOAL_CREST_M = 1.0


def depth_profile(z_m) -> np.ndarray:
    """Fraction of the surface current at depth z (m): 1 down to 30 m, a cosine taper to
    0.1 at 60 m, 0.1 below."""
    z = np.asarray(z_m, dtype=float)
    s = np.clip((z - 30.0) / 30.0, 0.0, 1.0)
    return 0.1 + 0.9 * 0.5 * (1.0 + np.cos(np.pi * s))


def tide_velocity(t_s, z_m, lat, lon):
    """(u_north, v_east) m/s of the sample field at time t (s from START_UTC), depth z,
    latitude and longitude (arrays broadcasting together)."""
    t, lat, lon = (np.asarray(a, dtype=float) for a in (t_s, lat, lon))
    omega = 2.0 * np.pi / M2_PERIOD_S
    phase = omega * t - PHASE_PER_DEG_LON * (lon - FORECAST_LON.mean())
    gain = 1.0 + 0.25 * (lat - FORECAST_LAT.mean()) / 0.03
    along = TIDE_MAJOR_MPS * gain * np.cos(phase)
    across = TIDE_MINOR_MPS * gain * np.sin(phase)
    th = np.radians(TIDE_AXIS_DEG)
    prof = depth_profile(z_m)
    u_north = prof * (np.cos(th) * along - np.sin(th) * across + RESIDUAL_MPS[0])
    v_east = prof * (np.sin(th) * along + np.cos(th) * across + RESIDUAL_MPS[1])
    return u_north, v_east


def seafloor_depth(grid, latlon) -> np.ndarray:
    """Seafloor depth (m, positive down; negative: height of land) of the sample at
    (lat, lon) points (..., 2), from the chart's distance to its shore (held beyond the
    chart's edges) and the shoal."""
    latlon = np.asarray(latlon, dtype=float)
    xy = grid.latlon_to_xy(latlon)
    xm, ym = grid.extent_m
    xy_c = np.stack([np.clip(xy[..., 0], 0.0, xm), np.clip(xy[..., 1], 0.0, ym)], axis=-1)
    c = grid.clearance_at(xy_c)  # signed distance to the shore (m), + in water
    water = DEEP_M * (1.0 - np.exp(-np.maximum(c, 0.0) / SLOPE_SCALE_M)) + SHORE_DEPTH_M
    land = -(5.0 + 0.05 * np.abs(c))
    base = np.where(c > 0, water, land)
    r = np.hypot(xy[..., 0] - SHOAL_XY[0], xy[..., 1] - SHOAL_XY[1])
    bump = np.exp(-(r / SHOAL_RADIUS_M) ** 4)
    return np.where(c > 0, base - (base - SHOAL_CREST_M) * bump, base)


def forecast_times_s() -> np.ndarray:
    return np.arange(HOURS + 1) * 3600.0


def forecast_arrays(grid):
    """The sample field on its own grid: (u_north, v_east) float32 of shape
    (nt, nz, nlat, nlon), NaN over land and below the seafloor."""
    lat2, lon2 = np.meshgrid(FORECAST_LAT, FORECAST_LON, indexing="ij")
    floor = seafloor_depth(grid, np.stack([lat2, lon2], axis=-1))
    t = forecast_times_s()[:, None, None, None]
    z = DEPTHS_M[None, :, None, None]
    un, ve = tide_velocity(t, z, lat2[None, None], lon2[None, None])
    wet = (floor[None, None] > 0) & (z <= floor[None, None])
    un = np.where(wet, un, np.nan).astype(np.float32)
    ve = np.where(wet, ve, np.nan).astype(np.float32)
    return un, ve


def write_cmems(path, grid) -> None:
    """The sample field in the CMEMS layout (see the module docstring)."""
    import xarray as xr

    un, ve = forecast_arrays(grid)
    hours0 = (np.datetime64(START_UTC) - np.datetime64("1950-01-01T00:00:00")) / np.timedelta64(
        1, "h")
    dims = ("time", "depth", "latitude", "longitude")
    ds = xr.Dataset(
        {"uo": (dims, ve, {"standard_name": "eastward_sea_water_velocity",
                           "long_name": "Eastward velocity", "units": "m s-1"}),
         "vo": (dims, un, {"standard_name": "northward_sea_water_velocity",
                           "long_name": "Northward velocity", "units": "m s-1"})},
        coords={
            "time": ("time", hours0 + forecast_times_s() / 3600.0,
                     {"standard_name": "time", "axis": "T",
                      "units": "hours since 1950-01-01 00:00:00", "calendar": "gregorian"}),
            "depth": ("depth", DEPTHS_M.astype(np.float32),
                      {"standard_name": "depth", "units": "m", "positive": "down",
                       "axis": "Z"}),
            "latitude": ("latitude", FORECAST_LAT.astype(np.float32),
                         {"standard_name": "latitude", "units": "degrees_north", "axis": "Y"}),
            "longitude": ("longitude", FORECAST_LON.astype(np.float32),
                          {"standard_name": "longitude", "units": "degrees_east",
                           "axis": "X"})},
        attrs={"Conventions": "CF-1.8",
               "title": "SYNTHETIC sample current forecast over Benoit's Cove (not a forecast)",
               "source": "tools/make_sample_forecast.py: M2 tidal ellipse x depth profile",
               "history": "written by tools/make_sample_forecast.py"})
    enc = {v: {"zlib": True, "complevel": 9, "shuffle": True, "_FillValue": np.float32(np.nan)}
           for v in ("uo", "vo")}
    enc["time"] = {"dtype": "float64"}
    for c in ("depth", "latitude", "longitude"):
        enc[c] = {"_FillValue": None}
    ds.to_netcdf(path, encoding=enc, format="NETCDF4", engine="netcdf4")


def bathymetry_axes():
    n_lat = int(round((BATHY_LAT[1] - BATHY_LAT[0]) / BATHY_STEP_DEG)) + 1
    n_lon = int(round((BATHY_LON[1] - BATHY_LON[0]) / BATHY_STEP_DEG)) + 1
    return (BATHY_LAT[0] + BATHY_STEP_DEG * np.arange(n_lat),
            BATHY_LON[0] + BATHY_STEP_DEG * np.arange(n_lon))


def write_gebco(path, grid) -> None:
    """The sample seafloor in the GEBCO layout (see the module docstring)."""
    import xarray as xr

    lat, lon = bathymetry_axes()
    lat2, lon2 = np.meshgrid(lat, lon, indexing="ij")
    elev = np.round(-seafloor_depth(grid, np.stack([lat2, lon2], axis=-1))).astype(np.int16)
    ds = xr.Dataset(
        {"elevation": (("lat", "lon"), elev,
                       {"standard_name": "height_above_mean_sea_level",
                        "long_name": "Elevation relative to sea level", "units": "m",
                        "positive": "up"})},
        coords={"lat": ("lat", lat, {"standard_name": "latitude", "units": "degrees_north"}),
                "lon": ("lon", lon, {"standard_name": "longitude", "units": "degrees_east"})},
        attrs={"Conventions": "CF-1.6",
               "title": "SYNTHETIC GEBCO-style seafloor over Benoit's Cove (not a survey)",
               "source": "tools/make_sample_forecast.py: distance to the chart's shore + a "
                         f"shoal at x, y = {SHOAL_XY} m"})
    enc = {"elevation": {"zlib": True, "complevel": 9, "shuffle": True},
           "lat": {"_FillValue": None}, "lon": {"_FillValue": None}}
    ds.to_netcdf(path, encoding=enc, format="NETCDF4", engine="netcdf4")


def load_bundled_chart(chart=CHART):
    from maps.chart import load_chart

    return load_chart(chart).grid


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chart", default=CHART, help="chart image with a world file")
    ap.add_argument("--out-dir", default=OUT_DIR, help="folder for the two .nc files")
    args = ap.parse_args(argv)
    grid = load_bundled_chart(args.chart)
    if grid.georef is None:
        print(f"error: chart {args.chart} has no georeference", file=sys.stderr)
        return 2
    os.makedirs(args.out_dir, exist_ok=True)
    cur = os.path.join(args.out_dir, CURRENTS_NAME)
    bat = os.path.join(args.out_dir, BATHYMETRY_NAME)
    write_cmems(cur, grid)
    write_gebco(bat, grid)
    for p in (cur, bat):
        print(f"wrote {os.path.relpath(p)} ({os.path.getsize(p) / 1024:.1f} KiB)")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    sys.exit(main())
