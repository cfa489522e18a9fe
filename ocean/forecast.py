"""A gridded current forecast (CF NetCDF) read onto the chart: arrays in (time, depth, x, y).

:func:`read_forecast` opens the file with xarray (netCDF4 engine; CF decoding of packed
integers, fill values and times), finds the velocity, regrids it onto a node grid in the
chart's NED frame and returns a :class:`Forecast`. docs/data.md says what is read and what
is filled; docs/model.md ("Time- and depth-varying current") gives the interpolation rule
that the engine mirrors.

What is read:

- velocity: the variables whose CF ``standard_name`` is ``eastward_sea_water_velocity`` /
  ``northward_sea_water_velocity``; else the first pair of the common names ``uo``/``vo``
  (CMEMS), ``water_u``/``water_v`` (HYCOM), ``u``/``v``; or the names given
  (``variables={"east": "uo", "north": "vo"}``). Units m/s in the usual spellings
  (``m s-1``, ``m/s``, ``meter second-1``, ...); cm/s is converted (x 0.01); anything else,
  or no units attribute, is refused.
- axes: latitude/longitude (or lat/lon) 1-D coordinates, longitudes -180..180 or 0..360;
  ``depth`` positive down in metres (absent: one layer; positive up refused); ``time`` in any
  CF units and a real-world (Gregorian) calendar (absent: a steady field). Other dimensions
  of length 1 (an ensemble member, a single level) are dropped.

The node grid covers the whole chart, corners included: nodes x_i = i dx (i = 0..nx-1,
x_{nx-1} = H res, the north edge), y_j = j dy, at the file's own spacing (its median node
spacing near the chart in metres, rounded down so that the nodes end on the chart's
edges), never finer than the chart's pixels; ``spacing_m`` overrides it. Each node's value
is bilinear in the file's (lat, lon) at the node's lat/lon from the chart's georeference
(``grid.xy_to_latlon``); see :mod:`ocean.regrid`.

Land and missing cells (NaN after CF decoding) are filled on the file's own grid before
any interpolation, for each time and depth, from the nearest cell holding both velocity
components (Euclidean distance in metres); a depth layer with no valid cell at all near the
chart (below the seafloor everywhere) takes the filled layer above it, and a top layer with
none the first layer below that has values. So nothing NaN reaches the planner, and near
the shore a water node is never blended with a made-up zero.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from engine.current import CurrentField, axis_weights
from engine.utc import format_utc, parse_utc
from maps.errors import InputError
from ocean.errors import DataFileError
from ocean.regrid import NearestFill, cut_for_points, fail, find_latlon_dims, open_netcdf

WHAT = "forecast"

STANDARD_NAMES = {"east": "eastward_sea_water_velocity",
                  "north": "northward_sea_water_velocity"}
"""CF standard names looked for first."""

COMMON_NAMES = (("uo", "vo"), ("water_u", "water_v"), ("u", "v"))
"""(east, north) variable names looked for when no variable has the standard names
(CMEMS, HYCOM, generic); matched without regard to case."""

DEPTH_NAMES = ("depth", "deptht", "depthu", "depthv", "lev", "level", "z", "zlev")
TIME_NAMES = ("time", "t", "time_counter", "ocean_time", "mt")

MAX_PLAUSIBLE_MPS = 10.0
"""A velocity faster than this (m/s) is not an ocean current: most likely a fill value the
file does not declare (``_FillValue`` / ``missing_value``), or wrong units. Refused."""

MARGINS = (2, 8, 32, 128)
"""File nodes kept around the chart, tried in turn until every time has a water cell to
fill from; after the last, the whole file."""

_REAL_CALENDARS = {"standard", "gregorian", "proleptic_gregorian"}


# --- units, times ----------------------------------------------------------------------
_LENGTH = {"m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
           "cm": 0.01, "centimeter": 0.01, "centimeters": 0.01, "centimetre": 0.01,
           "centimetres": 0.01}
_TIME = {"s", "sec", "secs", "second", "seconds"}


def velocity_factor(units: str):
    """The factor taking values in ``units`` to m/s, or None when the units are not a
    speed in m/s or cm/s. Accepts the usual spellings: ``m s-1``, ``m/s``, ``m.s-1``,
    ``m s^-1``, ``m s**-1``, ``meter second-1``, ``meters per second``, ``cm/s``, ..."""
    u = " ".join(str(units).strip().lower().replace("**", "^").split())
    m = (re.fullmatch(r"([a-z]+) ?(?:/|per) ?([a-z]+)", u)
         or re.fullmatch(r"([a-z]+)(?: |\.|\*| \* )([a-z]+) ?\^?-1", u)
         or re.fullmatch(r"([a-z]+?)(s|sec)\^?-1", u))
    if m is None:
        return None
    length, time = m.group(1), m.group(2)
    if length not in _LENGTH or time not in _TIME:
        return None
    return _LENGTH[length]


def _decode_times(ds, name, path) -> np.ndarray:
    """The time coordinate as datetime64[ns] (UTC), or a DataFileError."""
    coord = ds[name]
    vals = coord.values
    if np.issubdtype(vals.dtype, np.datetime64):
        out = vals.astype("datetime64[ns]")
    elif vals.dtype == object and vals.size and hasattr(vals.flat[0], "calendar"):
        cal = str(vals.flat[0].calendar).lower()
        if cal not in _REAL_CALENDARS:
            raise fail(WHAT, path, f"time {name!r} uses the {cal!r} calendar; a forecast must "
                       "use the real-world (standard / Gregorian) calendar")
        try:
            out = np.array([np.datetime64(v.isoformat(), "ns") for v in vals.ravel()])
        except (ValueError, OverflowError) as exc:
            raise fail(WHAT, path, f"time {name!r} cannot be read as dates ({exc})") from None
    else:
        units = coord.attrs.get("units", coord.encoding.get("units"))
        raise fail(WHAT, path, f"time {name!r} is not in CF time units (units "
                   f"{units!r}; expected e.g. 'hours since 2000-01-01 00:00:00')")
    out = out.ravel()
    if np.isnat(out).any():
        raise fail(WHAT, path, f"time {name!r} holds missing values")
    if out.size > 1 and not np.all(np.diff(out) > np.timedelta64(0, "ns")):
        raise fail(WHAT, path, f"time {name!r} is not strictly increasing")
    return out


# --- finding things in the file ----------------------------------------------------------
def _describe_vars(ds) -> str:
    parts = []
    for name in ds.data_vars:
        std = ds[name].attrs.get("standard_name")
        parts.append(f"{name} ({std})" if std else str(name))
    return ", ".join(parts) if parts else "no data variables"


def find_velocity(ds, path, variables=None) -> tuple[str, str]:
    """(east, north) variable names: given, else by CF standard_name, else common names."""
    if variables is not None:
        if not isinstance(variables, dict) or set(variables) != {"east", "north"}:
            raise InputError(f"variables must be a dict with keys 'east' and 'north', got "
                             f"{variables!r}")
        for key in ("east", "north"):
            if variables[key] not in ds.data_vars:
                raise fail(WHAT, path, f"has no variable {variables[key]!r} (given as "
                           f"{key}); the file has: {_describe_vars(ds)}")
        return str(variables["east"]), str(variables["north"])
    found = {}
    for key, std in STANDARD_NAMES.items():
        hits = [n for n in ds.data_vars if ds[n].attrs.get("standard_name") == std]
        if len(hits) > 1:
            common = {c[0 if key == "east" else 1] for c in COMMON_NAMES}
            named = [n for n in hits if str(n).lower() in common]
            if len(named) != 1:
                raise fail(WHAT, path, f"several variables have standard_name {std}: "
                           f"{', '.join(map(str, hits))}; choose with variables="
                           "{'east': ..., 'north': ...}")
            hits = named
        if hits:
            found[key] = str(hits[0])
    if len(found) == 2:
        return found["east"], found["north"]
    lower = {str(n).lower(): str(n) for n in ds.data_vars}
    for east, north in COMMON_NAMES:
        if east in lower and north in lower:
            return lower[east], lower[north]
    raise fail(WHAT, path, "no velocity variables: looked for standard_name "
               f"{STANDARD_NAMES['east']} / {STANDARD_NAMES['north']} and the names "
               f"{', '.join(e + '/' + n for e, n in COMMON_NAMES)}; the file has: "
               f"{_describe_vars(ds)}; name them with variables={{'east': ..., 'north': ...}}")


def _is_time_dim(ds, dim) -> bool:
    if dim not in ds.variables:
        return dim.lower() in TIME_NAMES
    c = ds[dim]
    return (dim.lower() in TIME_NAMES or np.issubdtype(c.dtype, np.datetime64)
            or (c.dtype == object and c.size > 0 and hasattr(c.values.flat[0], "calendar"))
            or str(c.attrs.get("standard_name", "")).lower() == "time"
            or str(c.attrs.get("axis", "")).upper() == "T")


def _is_depth_dim(ds, dim) -> bool:
    if dim not in ds.variables:
        return dim.lower() in DEPTH_NAMES
    c = ds[dim]
    return (dim.lower() in DEPTH_NAMES or str(c.attrs.get("axis", "")).upper() == "Z"
            or str(c.attrs.get("positive", "")).lower() in ("up", "down")
            or str(c.attrs.get("standard_name", "")).lower() in ("depth", "height",
                                                                 "altitude"))


_M_UNITS = {"m", "meter", "meters", "metre", "metres"}


def _read_depths(ds, name, path) -> np.ndarray:
    if name not in ds.variables:
        raise fail(WHAT, path, f"depth dimension {name!r} has no coordinate values")
    c = ds[name]
    vals = np.asarray(c.values, dtype=float).ravel()
    positive = str(c.attrs.get("positive", "")).strip().lower()
    std = str(c.attrs.get("standard_name", "")).strip().lower()
    units = str(c.attrs.get("units", "m")).strip().lower()
    if positive == "up" or std in ("height", "altitude"):
        said = f"positive='{positive}'" if positive == "up" else f"standard_name '{std}'"
        raise fail(WHAT, path, f"depth axis {name!r} is positive up ({said}); depth must be "
                   "positive down (flip its sign and set positive='down')")
    if units not in _M_UNITS:
        raise fail(WHAT, path, f"depth axis {name!r} has units {units!r}; only depths in "
                   "metres are read (not sigma or model levels)")
    if not np.all(np.isfinite(vals)):
        raise fail(WHAT, path, f"depth axis {name!r} holds non-finite values")
    if positive != "down" and vals.size and vals.max() <= 0.0 and vals.min() < 0.0:
        raise fail(WHAT, path, f"depth axis {name!r} is negative ({vals.min():g}.."
                   f"{vals.max():g} m): positive up; depth must be positive down")
    if vals.size > 1 and not (np.all(np.diff(vals) > 0) or np.all(np.diff(vals) < 0)):
        raise fail(WHAT, path, f"depth axis {name!r} is not strictly monotonic")
    return vals


@dataclass(frozen=True)
class _Layout:
    """Where things are in the file."""

    east: str
    north: str
    lat: str
    lon: str
    time: str | None
    depth: str | None
    dropped: tuple  # dimensions of length 1 dropped


def _layout(ds, east, north, path) -> _Layout:
    ve, vn = ds[east], ds[north]
    if ve.dims != vn.dims or ve.shape != vn.shape:
        raise fail(WHAT, path, f"{east!r} has dimensions {dict(ve.sizes)} but {north!r} has "
                   f"{dict(vn.sizes)}; both components must be on the same grid")
    for dim in ve.dims:
        if dim in ds.variables and dim in ve.coords and dim in vn.coords:
            a, b = ve[dim].values, vn[dim].values
            if a.shape != b.shape or not np.array_equal(a, b):
                raise fail(WHAT, path, f"{east!r} and {north!r} have different {dim!r} "
                           "coordinates; both components must be on the same grid")
    lat, lon = find_latlon_dims(ds, ve, WHAT, path)
    time = depth = None
    dropped = []
    for dim in ve.dims:
        if dim in (lat, lon):
            continue
        if time is None and _is_time_dim(ds, dim):
            time = dim
        elif depth is None and _is_depth_dim(ds, dim):
            depth = dim
        elif ve.sizes[dim] == 1:
            dropped.append(dim)
        else:
            raise fail(WHAT, path, f"{east!r} has a dimension {dim!r} of size "
                       f"{ve.sizes[dim]} that is not time, depth, latitude or longitude")
    if time is not None and time not in ds.variables:
        raise fail(WHAT, path, f"time dimension {time!r} has no coordinate values")
    return _Layout(east, north, lat, lon, time, depth, tuple(dropped))


# --- the result --------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Forecast:
    """A current forecast on a node grid in the chart's NED frame.

    Attributes:
        source: the file read.
        x0, y0, dx, dy: node (i, j) is at x = x0 + i dx (north), y = y0 + j dy (east), in
            metres from the chart's SW corner (x0 = y0 = 0: the nodes cover the chart).
        times_s: (nt,) ascending seconds from the departure; times_s[0] <= 0 (the record at
            or before the departure), then every later record of the file. [0.] when steady.
        depths_m: (nz,) ascending depths (m, positive down); [0.] when the file has none.
        u_north, v_east: (nt, nz, nx, ny) float64 m/s, finite everywhere (land filled).
        depart: departure time, "YYYY-MM-DDTHH:MM:SSZ" (None: a steady file read with no
            departure given).
        file_time_range: (first, last) time in the file (UTC ISO strings; None: steady).
        variables: {"east": name, "north": name} of the variables read.
        standard_names: their CF standard_name attributes ("" where none).
        layout: what was detected (coordinate names, longitude convention, packing, dtype,
            units and factor, time units and calendar, depth direction, cells filled, ...).

    Interpolation (:meth:`sample`) is the rule the engine mirrors (docs/model.md, "Time- and
    depth-varying current"); :meth:`at` freezes one time and depth as a
    ``engine.current.CurrentField``.
    """

    source: str
    x0: float
    y0: float
    dx: float
    dy: float
    times_s: np.ndarray
    depths_m: np.ndarray
    u_north: np.ndarray
    v_east: np.ndarray
    depart: str | None
    file_time_range: tuple | None
    variables: dict
    standard_names: dict
    layout: dict = field(default_factory=dict)

    def __post_init__(self):
        u = np.ascontiguousarray(np.asarray(self.u_north, dtype=np.float64))
        v = np.ascontiguousarray(np.asarray(self.v_east, dtype=np.float64))
        t = np.ascontiguousarray(np.asarray(self.times_s, dtype=np.float64).ravel())
        z = np.ascontiguousarray(np.asarray(self.depths_m, dtype=np.float64).ravel())
        if u.ndim != 4 or v.shape != u.shape or min(u.shape) < 1:
            raise ValueError(f"u_north/v_east must be equal (nt, nz, nx, ny) arrays, got "
                             f"{u.shape} and {v.shape}")
        if u.shape[:2] != (t.size, z.size):
            raise ValueError(f"u_north shape {u.shape} does not match {t.size} times and "
                             f"{z.size} depths")
        if not (np.isfinite(u).all() and np.isfinite(v).all()):
            raise ValueError("forecast holds non-finite velocities")
        for name, a in (("times_s", t), ("depths_m", z)):
            if a.size > 1 and not np.all(np.diff(a) > 0):
                raise ValueError(f"{name} must be strictly ascending")
        for name in ("dx", "dy"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"node spacing {name} must be > 0")
        for a in (u, v, t, z):
            a.setflags(write=False)
        object.__setattr__(self, "u_north", u)
        object.__setattr__(self, "v_east", v)
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "depths_m", z)
        for name in ("x0", "y0", "dx", "dy"):
            object.__setattr__(self, name, float(getattr(self, name)))

    # --- shape ------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(nt, nz, nx, ny)."""
        return self.u_north.shape  # type: ignore[return-value]

    @property
    def steady(self) -> bool:
        """True when the field does not change in time (one time record)."""
        return self.times_s.size == 1

    @property
    def last_time_s(self) -> float:
        """Seconds from departure of the file's last record; later times hold it."""
        return float(self.times_s[-1])

    def outlasts(self, t_s) -> bool:
        """True when a mission running to ``t_s`` seconds goes past the file's last record
        (and so flies the last record's current from then on). Never for a steady field."""
        return (not self.steady) and float(t_s) > self.last_time_s

    @property
    def node_xy(self) -> np.ndarray:
        """(nx, ny, 2) NED positions of the nodes."""
        nx, ny = self.shape[2:]
        xs = self.x0 + self.dx * np.arange(nx)
        ys = self.y0 + self.dy * np.arange(ny)
        return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)

    @property
    def max_speed(self) -> float:
        """Largest current speed at any node, time and depth (m/s); interpolation never
        exceeds it."""
        return float(np.hypot(self.u_north, self.v_east).max())

    # --- interpolation ----------------------------------------------------------------
    def _xy_weights(self, xy):
        nx, ny = self.shape[2:]
        fi = np.clip((xy[..., 0] - self.x0) / self.dx, 0.0, nx - 1.0)
        fj = np.clip((xy[..., 1] - self.y0) / self.dy, 0.0, ny - 1.0)
        i0 = np.minimum(np.floor(fi).astype(np.int64), max(nx - 2, 0))
        j0 = np.minimum(np.floor(fj).astype(np.int64), max(ny - 2, 0))
        i1 = np.minimum(i0 + 1, nx - 1)
        j1 = np.minimum(j0 + 1, ny - 1)
        return i0, i1, fi - i0, j0, j1, fj - j0

    def sample(self, xy, t=None, z=None) -> np.ndarray:
        """Current at points ``xy`` (..., 2), times ``t`` (s from departure; None: 0) and
        depths ``z`` (m; None: the top layer) -> (..., 2) (u_north, v_east) m/s.

        ``t`` and ``z`` are scalars or arrays broadcasting with ``xy.shape[:-1]``. The rule
        (the one the engine mirrors; docs/model.md):

        - x, y (uniform nodes): fi = clip((x - x0)/dx, 0, nx - 1),
          i0 = min(floor(fi), max(nx - 2, 0)), i1 = min(i0 + 1, nx - 1), a = fi - i0; the
          same for y (j0, j1, b) -- exactly ``engine.current.CurrentField.sample``.
        - t on ``times_s`` and z on ``depths_m`` (ascending, maybe uneven), each by
          :func:`axis_weights`: q clamped to the first/last node, k the last node <= q (at
          most n - 2), w = (q - a_k)/(a_{k+1} - a_k); one node: k = 0, w = 0 (k + 1 is
          then k).
        - value = sum over the 16 corners of the products of the weights:
          (1-a | a) x (1-b | b) x (1-wt | wt) x (1-wz | wz), i.e. trilinear in x, y, t and
          linear in depth; outside the nodes the edge value is held in every axis (so a
          mission that outlasts the file flies its last record).
        """
        xy = np.asarray(xy, dtype=float)
        shape = xy.shape[:-1]
        t = np.broadcast_to(np.asarray(0.0 if t is None else t, dtype=float), shape)
        z = np.broadcast_to(np.asarray(self.depths_m[0] if z is None else z, dtype=float),
                            shape)
        i0, i1, a, j0, j1, b = self._xy_weights(xy)
        nt, nz = self.shape[:2]
        kt, wt = axis_weights(self.times_s, t)
        kz, wz = axis_weights(self.depths_m, z)
        kt1 = np.minimum(kt + 1, nt - 1)
        kz1 = np.minimum(kz + 1, nz - 1)
        out = np.zeros(shape + (2,))
        for f_idx, f in enumerate((self.u_north, self.v_east)):
            acc = np.zeros(shape)
            for ti, wti in ((kt, 1 - wt), (kt1, wt)):
                for zi, wzi in ((kz, 1 - wz), (kz1, wz)):
                    w_tz = wti * wzi
                    acc += w_tz * ((1 - a) * (1 - b) * f[ti, zi, i0, j0]
                                   + (1 - a) * b * f[ti, zi, i0, j1]
                                   + a * (1 - b) * f[ti, zi, i1, j0]
                                   + a * b * f[ti, zi, i1, j1])
            out[..., f_idx] = acc
        return out

    def layer(self, t=0.0, z=None) -> tuple[np.ndarray, np.ndarray]:
        """(u_north, v_east), each (nx, ny): the field at time ``t`` (s) and depth ``z`` (m;
        None: the top layer), linear in each between records/layers, clamped."""
        z = self.depths_m[0] if z is None else z
        kt, wt = axis_weights(self.times_s, float(t))
        kz, wz = axis_weights(self.depths_m, float(z))
        kt, wt, kz, wz = int(kt), float(wt), int(kz), float(wz)
        kt1, kz1 = min(kt + 1, self.shape[0] - 1), min(kz + 1, self.shape[1] - 1)
        out = []
        for f in (self.u_north, self.v_east):
            early = f[kt, kz] + wz * (f[kt, kz1] - f[kt, kz])
            late = f[kt1, kz] + wz * (f[kt1, kz1] - f[kt1, kz])
            out.append(early + wt * (late - early))
        return out[0], out[1]

    def at(self, t=0.0, z=None) -> CurrentField:
        """The 2-D field at time ``t`` (s from departure) and depth ``z`` (m; None: the top
        layer) as an ``engine.current.CurrentField`` on the same nodes: the current today's
        engine can fly as a frozen field. ``at(t, z).sample(xy)`` equals
        ``sample(xy, t, z)``."""
        u, v = self.layer(t, z)
        return CurrentField(self.x0, self.y0, self.dx, self.dy, u, v)

    def to_field(self, depth=None) -> CurrentField:
        """The whole forecast as the engine's current: a ``CurrentField`` varying in time
        and depth (``CurrentField.from_table``; the same rule as :meth:`sample`).
        ``depth`` None: every layer (the current at the vehicle's depth along the path);
        a number: that one layer for the whole plan."""
        field = CurrentField.from_table(self.x0, self.y0, self.dx, self.dy, self.u_north,
                                        self.v_east, self.times_s, self.depths_m)
        return field if depth is None else field.at_depth(float(depth))

    def metadata(self) -> dict:
        """What a mission file records about the forecast (no arrays)."""
        return {"file": self.source, "variables": dict(self.variables),
                "standard_names": dict(self.standard_names), "depart": self.depart,
                "file_time_range": (list(self.file_time_range)
                                    if self.file_time_range else None),
                "last_time_s": self.last_time_s, "steady": self.steady,
                "nodes": {"x0": self.x0, "y0": self.y0, "dx": self.dx, "dy": self.dy,
                          "shape": list(self.shape)},
                "depths_m": self.depths_m.tolist(), "layout": dict(self.layout)}


# --- the reader ----------------------------------------------------------------------------
def convergence_deg(grid, xy) -> np.ndarray:
    """Angle (degrees, clockwise) from true north to the chart's +x axis at the points
    ``xy`` (..., 2): the meridian convergence of a projected chart
    (``maps.georef.ChartFrame.convergence_deg``), 0 on a lon/lat chart or a tangent-plane
    georeference (whose x axis is true north)."""
    conv = getattr(grid.georef, "convergence_deg", None)
    xy = np.asarray(xy, dtype=float)
    if conv is None:
        return np.zeros(xy.shape[:-1])
    return np.asarray(conv(xy), dtype=float)


def _node_axis(extent_m: float, spacing_m: float, res_m: float) -> tuple[int, float]:
    """(n, d): n >= 2 nodes from 0 to extent_m with spacing d <= spacing_m (>= res_m)."""
    spacing = max(float(spacing_m), float(res_m))
    n = max(2, int(math.ceil(extent_m / spacing - 1e-9)) + 1)
    return n, extent_m / (n - 1)


def _chart_lattice(grid, n=9) -> np.ndarray:
    """(n*n, 2) points over the chart, its edges and corners included (for the box)."""
    xm, ym = grid.extent_m
    xs, ys = np.linspace(0, xm, n), np.linspace(0, ym, n)
    return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)


def read_forecast(path, grid, variables=None, depart=None, *,
                  spacing_m: float | None = None) -> Forecast:
    """Read a CF NetCDF current forecast onto the chart ``grid``.

    Args:
        path: the NetCDF file.
        grid: ``maps.grid.OccupancyGrid`` with a georeference (``grid.georef``).
        variables: None (find them) or {"east": name, "north": name}.
        depart: departure time (ISO 8601 UTC string or datetime); None: the file's first
            time. The record at or before it and every later one are kept.
        spacing_m: node spacing in metres (None: the file's own, see the module docstring).

    Raises:
        DataFileError (an ``InputError``): the file is missing or not NetCDF, has no
            velocity, does not cover the chart, has units other than m/s or cm/s, a depth
            axis positive up, only NaN, ..., or the departure is outside its time range;
            and when the chart has no georeference.
    """
    path = os.fspath(path)
    depart64 = None if depart is None else parse_utc(depart)
    if spacing_m is not None and not (np.isfinite(spacing_m) and spacing_m > 0):
        raise InputError(f"spacing_m must be > 0 m, got {spacing_m}")
    with open_netcdf(path, WHAT) as ds:
        if getattr(grid, "georef", None) is None:
            raise fail(WHAT, path, "the chart is not georeferenced (no world file or GeoTIFF "
                       "tags), so a latitude/longitude forecast cannot be placed on it")
        east, north = find_velocity(ds, path, variables)
        lay = _layout(ds, east, north, path)
        ve, vn = ds[east], ds[north]

        # units
        factors = []
        for name in (east, north):
            units = ds[name].attrs.get("units")
            if units is None:
                raise fail(WHAT, path, f"variable {name!r} has no units attribute (expected "
                           "'m s-1')")
            fac = velocity_factor(units)
            if fac is None:
                raise fail(WHAT, path, f"variable {name!r} has units {units!r}, not m/s "
                           "(accepted: m s-1, m/s, meter second-1, ... or cm/s)")
            factors.append(fac)

        # time
        if lay.time is None:
            times = None
            k0 = 0
            file_range = None
            depart_str = None if depart64 is None else format_utc(depart64)
            times_s = np.zeros(1)
        else:
            times = _decode_times(ds, lay.time, path)
            file_range = (format_utc(times[0]), format_utc(times[-1]))
            if depart64 is None:
                depart64 = times[0]
            if depart64 < times[0] or depart64 > times[-1]:
                raise fail(WHAT, path, f"departure {format_utc(depart64)} is outside the "
                           f"file's time range {file_range[0]} .. {file_range[1]}")
            k0 = int(np.searchsorted(times, depart64, side="right")) - 1
            times_s = (times[k0:] - depart64) / np.timedelta64(1, "s")
            depart_str = format_utc(depart64)

        # depth
        if lay.depth is None:
            depths = np.zeros(1)
            z_order = np.arange(1)
        else:
            raw = _read_depths(ds, lay.depth, path)
            z_order = np.argsort(raw)
            depths = raw[z_order]

        # the node grid: the file's spacing near the chart
        probe = cut_for_points(ds, lay.lat, lay.lon, grid.xy_to_latlon(_chart_lattice(grid)),
                               WHAT, path, margin=1)
        xm, ym = grid.extent_m
        res = grid.meters_per_pixel
        sx, sy = (spacing_m, spacing_m) if spacing_m is not None else probe.spacing_m
        nx, dx = _node_axis(xm, sx, res)
        ny, dy = _node_axis(ym, sy, res)
        xs, ys = dx * np.arange(nx), dy * np.arange(ny)
        node_xy = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
        node_latlon = grid.xy_to_latlon(node_xy.reshape(-1, 2))

        def lazy(da):
            if lay.dropped:
                da = da.isel({d: 0 for d in lay.dropped})
            if lay.time is not None:
                da = da.isel({lay.time: slice(k0, None)})
            order = [d for d in (lay.time, lay.depth) if d is not None]
            return da.transpose(*order, lay.lat, lay.lon)

        ue_lazy, vn_lazy = lazy(ve), lazy(vn)
        for margin in MARGINS + (None,):
            cut = cut_for_points(ds, lay.lat, lay.lon, node_latlon, WHAT, path, margin)
            data = []
            for da, fac in ((ue_lazy, factors[0]), (vn_lazy, factors[1])):
                a = cut.select(da) * fac
                if lay.time is None:
                    a = a[None]
                if lay.depth is None:
                    a = a[:, None]
                else:
                    a = a[:, z_order]
                data.append(a)
            ue, vn_ = data
            valid = np.isfinite(ue) & np.isfinite(vn_)
            per_time = valid.reshape(valid.shape[0], -1).any(axis=1)
            if per_time.all() or cut.whole:
                break
        if not valid.any():
            raise fail(WHAT, path, f"velocity ({east}, {north}) is all NaN"
                       + (" from the departure on" if k0 > 0 else ""))
        if not per_time.all():
            bad = int(np.flatnonzero(~per_time)[0])
            when = format_utc(times[k0 + bad]) if times is not None else "the only record"
            raise fail(WHAT, path, f"velocity ({east}, {north}) is all NaN at {when}")
        speed = np.hypot(np.where(valid, ue, 0.0), np.where(valid, vn_, 0.0))
        if speed.max() > MAX_PLAUSIBLE_MPS:
            raise fail(WHAT, path, f"velocity reaches {speed.max():.4g} m/s near the chart: "
                       "not a current (an undeclared fill value? declare _FillValue or "
                       "missing_value; or wrong units)")

        # fill land / missing: nearest valid cell per time and depth, then the layer above
        fill = NearestFill(cut.spacing_m)
        nt, nz = valid.shape[:2]
        n_filled = int((~valid).sum())
        for k in range(nt):
            have = valid[k].reshape(nz, -1).any(axis=1)
            for z in range(nz):
                if have[z]:
                    ue[k, z] = fill(ue[k, z], valid[k, z])
                    vn_[k, z] = fill(vn_[k, z], valid[k, z])
            first = int(np.flatnonzero(have)[0])
            for z in range(nz):
                if not have[z]:
                    src = z - 1 if z > first else first
                    ue[k, z] = ue[k, src]
                    vn_[k, z] = vn_[k, src]

        # onto the nodes
        to_north = cut.interpolate(vn_).reshape(nt, nz, nx, ny)
        to_east = cut.interpolate(ue).reshape(nt, nz, nx, ny)
        # the chart's x axis is grid north on a projected chart: turn (north, east) into
        # the frame's (x, y) by minus the meridian convergence at each node
        gamma = convergence_deg(grid, node_xy)
        if np.any(gamma != 0.0):
            cg, sg = np.cos(np.radians(gamma)), np.sin(np.radians(gamma))
            u_north = to_north * cg + to_east * sg
            v_east = -to_north * sg + to_east * cg
        else:
            u_north, v_east = to_north, to_east

        enc = ve.encoding
        time_units = None if lay.time is None else ds[lay.time].encoding.get(
            "units", ds[lay.time].attrs.get("units"))
        calendar = None if lay.time is None else ds[lay.time].encoding.get(
            "calendar", ds[lay.time].attrs.get("calendar", "standard"))
        layout = {
            "east": east, "north": north, "lat": lay.lat, "lon": lay.lon,
            "time": lay.time, "depth": lay.depth, "dropped_dims": list(lay.dropped),
            "lon_convention": cut.lon_convention,
            "dtype": str(enc.get("dtype", ve.dtype)),
            "packed": bool("scale_factor" in enc or "add_offset" in enc),
            "units": str(ve.attrs.get("units")), "to_mps": factors[0],
            "time_units": time_units, "calendar": calendar,
            "depth_positive": None if lay.depth is None else "down",
            "file_spacing_m": [round(cut.spacing_m[0], 3), round(cut.spacing_m[1], 3)],
            "filled_cells": n_filled,
            "records_before_departure_dropped": k0,
            "convergence_deg": [round(float(gamma.min()), 6), round(float(gamma.max()), 6)],
        }
        return Forecast(
            source=path, x0=0.0, y0=0.0, dx=dx, dy=dy, times_s=times_s, depths_m=depths,
            u_north=u_north, v_east=v_east, depart=depart_str, file_time_range=file_range,
            variables={"east": east, "north": north},
            standard_names={"east": str(ve.attrs.get("standard_name", "")),
                            "north": str(vn.attrs.get("standard_name", ""))},
            layout=layout)


__all__ = ["Forecast", "read_forecast", "axis_weights", "convergence_deg", "velocity_factor", "parse_utc",
           "format_utc", "find_velocity", "DataFileError", "STANDARD_NAMES", "COMMON_NAMES"]
