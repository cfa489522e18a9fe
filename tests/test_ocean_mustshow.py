"""Issue 12's must-show cases with exact answers: currents read from files, planned
through in time (and the same plan from the CMEMS and HYCOM layouts)."""

import os

import numpy as np
import pytest
import xarray as xr
from scipy.optimize import brentq

from engine.obstacles import ObstacleTracks
from engine.planner import plan_path
from engine.constraints import PenaltyWeights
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


# --- a depth-layered flow: adverse above 30 m, none below 60 m --------------------------
ADVERSE_MPS = 1.5
DEPTHS = np.array([0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0, 150.0])


def _adverse(z):
    """Speed (m/s) of the southward (adverse) current at depth z: full to 30 m, linear to
    0 at 60 m, none below (piecewise linear, exact on the file's levels)."""
    return ADVERSE_MPS * np.clip((60.0 - np.asarray(z, float)) / 30.0, 0.0, 1.0)


def vertical_plane_optimum(x_range, z_range, start, goal, V, pitch_max, c_of_z, hx=5.0,
                           hz=1.0, dmax=5, parts=8):
    """The least time from ``start`` to ``goal`` ((x, z)) in the vertical plane of a
    northward route, in a northward current -c(z), with the track's pitch within
    ``pitch_max``: Dijkstra on an (x, z) lattice (steps hx, hz; every move (di, dk) with
    |di| <= dmax, gcd 1, within the pitch limit, backwards included), each move timed
    exactly for its direction with the current at ``parts`` depths along it. Independent
    of the planner (no spline, no evaluator)."""
    import math

    from scipy import sparse
    from scipy.sparse.csgraph import dijkstra

    xs = np.arange(x_range[0], x_range[1] + 1e-9, hx)
    zs = np.arange(z_range[0], z_range[1] + 1e-9, hz)
    nx, nz = xs.size, zs.size
    tanp = math.tan(pitch_max)
    moves = [(di, dk) for di in range(-dmax, dmax + 1) for dk in range(-4 * dmax, 4 * dmax + 1)
             if di != 0 and math.gcd(abs(di), abs(dk)) == 1
             and abs(dk) * hz <= tanp * abs(di) * hx + 1e-12]
    I, K = np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij")
    I, K = I.ravel(), K.ravel()
    rows, cols, w = [], [], []
    f = (np.arange(parts) + 0.5) / parts
    for di, dk in moves:
        a = np.flatnonzero((I + di >= 0) & (I + di < nx) & (K + dk >= 0) & (K + dk < nz))
        dx, dz = di * hx, dk * hz
        L = math.hypot(dx, dz)
        c = -c_of_z(zs[K[a]][:, None] + f[None, :] * dz)  # the current along +x
        ce = c * dx / L
        s = ce + np.sqrt(V * V - (c * c - ce * ce))
        rows.append(a)
        cols.append((I[a] + di) * nz + K[a] + dk)
        w.append((L / parts / s).sum(axis=1))
    g = sparse.csr_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(nx * nz, nx * nz))

    def node(p):
        return int(round((p[0] - xs[0]) / hx)) * nz + int(round((p[1] - zs[0]) / hz))

    return float(dijkstra(g, indices=node(start))[node(goal)])


def test_depth_layered_flow_plan_dives_within_two_percent_of_the_profile_optimum(tmp_path):
    from engine.evaluate import evaluate_path

    shape = (DEPTHS.size, FILE_LAT.size, FILE_LON.size)
    north = np.broadcast_to(-_adverse(DEPTHS)[:, None, None], shape)
    p = _write(tmp_path / "layers.nc", np.zeros(shape), north, depth=DEPTHS)
    fc = read_forecast(p, _grid())
    field = fc.to_field()
    assert field.layered and field.steady
    start, goal = np.array([200.0, 1500.0, 5.0]), np.array([2800.0, 1500.0, 5.0])
    # the search weighs the pitch limit hard (a scenario's weights.pitch): the default
    # weight lets DE trade a few degrees over the limit for time (the refinement's job)
    world = World(_grid(), field, ObstacleTracks.empty(), Vehicle(speed_mps=V),
                  PenaltyWeights(pitch=1e4))
    veh = world.vehicle
    plan = plan_path(world, start, goal, PlannerSettings(population=60, iterations=300,
                                                         control_points=7, seed=2))
    ev = plan.evaluation
    L = float(goal[0] - start[0])
    T_opt = vertical_plane_optimum((0.0, 3000.0), (veh.depth_min_m, veh.depth_max_m),
                                   start[[0, 2]], goal[[0, 2]], V, veh.pitch_max_rad,
                                   _adverse)
    T_flat = L / (V - ADVERSE_MPS)
    # depth limits held; the pitch limit held to within 1 degree (the search's pitch is a
    # penalty, heavily weighted here; DE's path is judged as it is, unrefined)
    assert ev.max_violation["depth"] == 0.0
    assert ev.max_violation["pitch"] <= np.radians(1.0)
    assert ev.xyz[:, 2].max() >= 55.0  # it dives
    # within 2 % either way: the plan may also leave the vertical plane (diving across
    # the current is faster), which the vertical-plane optimum does not model
    assert abs(ev.time_s / T_opt - 1.0) <= 0.02
    assert ev.time_s < 0.5 * T_flat
    # the path at the start depth, timed by the evaluator, is the flat time
    flat = np.stack([np.linspace(start[0], goal[0], 300), np.full(300, 1500.0),
                     np.full(300, 5.0)], axis=1)
    assert evaluate_path(world, flat).time_s == pytest.approx(T_flat, rel=1e-9)
    print(f"\ndepth: optimum {T_opt:.2f} s, plan {ev.time_s:.2f} s "
          f"({100 * (ev.time_s / T_opt - 1):+.3f} %), deepest {ev.xyz[:, 2].max():.1f} m, "
          f"at the start depth {T_flat:.1f} s")


def test_projected_chart_turns_east_north_by_the_meridian_convergence(tmp_path):
    """On a UTM chart x is grid north: a true-north current of 1 m/s reads as
    (cos g, -sin g) in the chart's (x, y), g the convergence at each node (-0.85 deg here)."""
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from georef_charts import write_utm_chart
    from maps.chart import load_grid

    grid = load_grid(write_utm_chart(tmp_path))
    shape = (FILE_LAT.size, FILE_LON.size)
    fc = read_forecast(_write(tmp_path / "n.nc", np.zeros(shape), np.ones(shape)), grid)
    g = np.radians(grid.georef.convergence_deg(fc.node_xy))
    assert -0.9 < np.degrees(g).mean() < -0.8
    np.testing.assert_allclose(fc.u_north[0, 0], np.cos(g), atol=1e-7)
    np.testing.assert_allclose(fc.v_east[0, 0], -np.sin(g), atol=1e-7)
    assert fc.layout["convergence_deg"][0] < -0.8
