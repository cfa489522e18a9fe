"""What the forecast and bathymetry readers share: opening a NetCDF file, finding its
latitude/longitude axes, checking that it covers the chart, cutting out the part near the
chart, filling land and missing cells, and bilinear interpolation at chart points.

Horizontal rule (both readers): the file's values sit at the nodes of a rectilinear
latitude/longitude grid (1-D coordinate variables, any order, longitudes in -180..180 or
0..360). A chart point's (lat, lon) comes from the chart's georeference
(``grid.xy_to_latlon``); its longitude is taken to the branch nearest the chart's centre,
so 0..360 and -180..180 files (and a chart across the antimeridian) read the same. The
value there is bilinear in (lat, lon) between the four surrounding file nodes. A file
covers the chart when every chart point lies inside the outermost file nodes or at most
half a cell beyond them (the cells those nodes stand for; a subset cut from a product with
the chart's own box ends at the last node inside it); there the edge value is held.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ocean.errors import DataFileError

EARTH_RADIUS_M = 6371008.8
"""Mean Earth radius, used only to turn the file's grid spacing into metres (the node
spacing of the regridded forecast and the isotropy of the nearest-water fill)."""

LAT_NAMES = ("latitude", "lat", "nav_lat", "y_lat")
LON_NAMES = ("longitude", "lon", "nav_lon", "x_lon")
_LAT_UNITS = {"degrees_north", "degree_north", "degree_n", "degrees_n", "degreen", "degreesn"}
_LON_UNITS = {"degrees_east", "degree_east", "degree_e", "degrees_e", "degreee", "degreese"}


def fail(what: str, path, problem: str) -> DataFileError:
    """The error for a bad file: ``<what> <path>: <problem>`` on one line."""
    return DataFileError(f"{what} {path}: {' '.join(str(problem).split())}")


def open_netcdf(path, what: str):
    """Open ``path`` with xarray (CF decoding on: packed integers, fill values, times).

    Raises DataFileError when the file is missing, a folder, or not a NetCDF file any
    installed xarray engine (netCDF4, h5netcdf, scipy) can read.
    """
    import xarray as xr

    path = os.fspath(path)
    if not os.path.exists(path):
        raise fail(what, path, "no such file")
    if os.path.isdir(path):
        raise fail(what, path, "is a folder, not a NetCDF file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # e.g. SerializationWarning on odd attributes
            return xr.open_dataset(path, decode_timedelta=False)
    except Exception as exc:  # noqa: BLE001 - every engine's own failure means "not NetCDF"
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if "did not find a match in any of xarray's currently installed IO backends" in msg:
            msg = "no NetCDF signature"
        raise fail(what, path, f"not a readable NetCDF file ({msg})") from None


def _attr(var, name) -> str:
    return str(var.attrs.get(name, "")).strip().lower()


def is_lat(name: str, coord) -> bool:
    return (name.lower() in LAT_NAMES or _attr(coord, "standard_name") == "latitude"
            or _attr(coord, "units").replace(" ", "") in _LAT_UNITS)


def is_lon(name: str, coord) -> bool:
    return (name.lower() in LON_NAMES or _attr(coord, "standard_name") == "longitude"
            or _attr(coord, "units").replace(" ", "") in _LON_UNITS)


def find_latlon_dims(ds, var, what: str, path) -> tuple[str, str]:
    """The names of ``var``'s latitude and longitude dimensions (1-D coordinates).

    Recognised by name (latitude/lat, longitude/lon), by CF standard_name or by units
    (degrees_north / degrees_east). A curvilinear grid (2-D latitude/longitude) is refused.
    """
    lat = lon = None
    for dim in var.dims:
        coord = ds[dim] if dim in ds.variables else None
        if coord is None:
            continue
        if is_lat(dim, coord):
            lat = dim
        elif is_lon(dim, coord):
            lon = dim
    if lat is None or lon is None:
        two_d = [n for n in ds.variables
                 if (is_lat(n, ds[n]) or is_lon(n, ds[n])) and ds[n].ndim == 2]
        if two_d:
            raise fail(what, path, f"variable {var.name!r} is on a curvilinear grid (2-D "
                       f"{', '.join(sorted(two_d))}); only rectilinear latitude/longitude "
                       "grids are read")
        raise fail(what, path, f"variable {var.name!r} has dimensions {tuple(var.dims)}: no "
                   "latitude and longitude axes (looked for latitude/lat and longitude/lon "
                   "coordinates, or degrees_north/degrees_east units)")
    return lat, lon


def _axis_values(ds, name, what, path) -> np.ndarray:
    vals = np.asarray(ds[name].values, dtype=float)
    if vals.ndim != 1 or vals.size < 2:
        raise fail(what, path, f"coordinate {name!r} needs at least 2 values, has "
                   f"{vals.size}")
    if not np.all(np.isfinite(vals)):
        raise fail(what, path, f"coordinate {name!r} holds non-finite values")
    return vals


@dataclass(frozen=True)
class HorizontalCut:
    """The part of a file's lat/lon grid read for a chart, and where the chart points fall.

    Attributes:
        lat_name, lon_name: the file's dimension names.
        lat_index, lon_index: what to pass to ``isel`` (a slice or sorted integer array).
        lat_order, lon_order: permutation putting the loaded rows/columns in ascending order.
        lat, lon: the cut's node coordinates, ascending (lon on the chart's branch).
        fi, fj: fractional node indices of the chart points along lat and lon (clamped).
        whole: True when the cut is the whole file.
        spacing_m: (north, east) median node spacing of the file near the chart (m).
        lon_convention: "0..360" or "-180..180" (how the file writes longitudes).
    """

    lat_name: str
    lon_name: str
    lat_index: object
    lon_index: object
    lat_order: np.ndarray
    lon_order: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    fi: np.ndarray
    fj: np.ndarray
    whole: bool
    spacing_m: tuple
    lon_convention: str

    def select(self, da):
        """``da`` (lazy) cut to the chart's neighbourhood, loaded, float64, rows/columns in
        ascending lat/lon order (lat, lon the last two axes, in that order)."""
        sub = da.isel({self.lat_name: self.lat_index, self.lon_name: self.lon_index})
        dims = [d for d in sub.dims if d not in (self.lat_name, self.lon_name)]
        sub = sub.transpose(*dims, self.lat_name, self.lon_name)
        arr = np.asarray(sub.values, dtype=np.float64)
        return arr[..., self.lat_order, :][..., self.lon_order]

    def interpolate(self, values) -> np.ndarray:
        """Bilinear in (lat, lon) at the chart points: (..., nlat, nlon) -> (..., n_points)."""
        return node_bilinear(values, self.fi, self.fj)


def node_bilinear(values, fi, fj) -> np.ndarray:
    """Bilinear value of a node table ``values`` (..., n1, n2) at fractional node indices
    (``fi``, ``fj``), clamped to the table: (...,) + fi.shape. Nested lerps a + t (b - a):
    the same bilinear value, and exact where the four nodes are equal (a uniform file reads
    back bit for bit)."""
    v = np.asarray(values, dtype=np.float64)
    n1, n2 = v.shape[-2:]
    fi = np.clip(np.asarray(fi, dtype=float), 0.0, n1 - 1.0)
    fj = np.clip(np.asarray(fj, dtype=float), 0.0, n2 - 1.0)
    i0 = np.minimum(np.floor(fi).astype(np.int64), max(n1 - 2, 0))
    j0 = np.minimum(np.floor(fj).astype(np.int64), max(n2 - 2, 0))
    i1, j1 = np.minimum(i0 + 1, n1 - 1), np.minimum(j0 + 1, n2 - 1)
    ti, tj = fi - i0, fj - j0
    south = v[..., i0, j0] + tj * (v[..., i0, j1] - v[..., i0, j0])
    north = v[..., i1, j0] + tj * (v[..., i1, j1] - v[..., i1, j0])
    return south + ti * (north - south)


def _index_for(orig: np.ndarray):
    """isel index for original indices ``orig`` (any order): a slice when contiguous, and
    the permutation that puts the loaded values back in ``orig``'s order."""
    srt = np.sort(orig)
    order = np.searchsorted(srt, orig)
    if srt[-1] - srt[0] + 1 == srt.size:
        return slice(int(srt[0]), int(srt[-1]) + 1), order
    return srt, order


def _fmt_box(lat_lo, lat_hi, lon_lo, lon_hi) -> str:
    return f"lat {lat_lo:.4f}..{lat_hi:.4f}, lon {lon_lo:.4f}..{lon_hi:.4f}"


GAP_FACTOR = 2.5
"""Two neighbouring file nodes more than this many median spacings apart have a gap (no
data) between them: a chart point there is not covered."""


def _in_gap(axis_u: np.ndarray, q: np.ndarray) -> bool:
    d = np.diff(axis_u)
    k = np.clip(np.searchsorted(axis_u, q, side="right") - 1, 0, d.size - 1)
    inside = (q > axis_u[0]) & (q < axis_u[-1])
    return bool(np.any(inside & (d[k] > GAP_FACTOR * np.median(d))))


def cut_for_points(ds, lat_name: str, lon_name: str, latlon, what: str, path,
                   margin: int | None) -> HorizontalCut:
    """Check the file covers the chart points ``latlon`` (n, 2) and cut out their part.

    ``margin`` file nodes are kept beyond the points on every side (None: the whole file),
    so that a nearest-water fill has water to draw from. Raises DataFileError when the
    points are not covered (naming the file's and the chart's lat/lon boxes).
    """
    lat_all = _axis_values(ds, lat_name, what, path)
    lon_all = _axis_values(ds, lon_name, what, path)
    latlon = np.asarray(latlon, dtype=float).reshape(-1, 2)
    q_lat = latlon[:, 0]
    # longitudes on the branch centred on the chart: 0..360 and -180..180 read the same
    c = float(np.degrees(np.arctan2(np.sin(np.radians(latlon[:, 1])).mean(),
                                    np.cos(np.radians(latlon[:, 1])).mean())))
    q_lon = (latlon[:, 1] - c + 180.0) % 360.0 - 180.0 + c
    lon_rel = (lon_all - c + 180.0) % 360.0 - 180.0 + c
    lat_u, lat_first = np.unique(lat_all, return_index=True)
    lon_u, lon_first = np.unique(lon_rel, return_index=True)
    if lat_u.size != lat_all.size:
        raise fail(what, path, f"coordinate {lat_name!r} repeats values")
    if lat_u.size < 2 or lon_u.size < 2:
        raise fail(what, path, f"coordinates {lat_name!r}/{lon_name!r} need at least 2 "
                   "distinct values each")
    if np.any(np.abs(lat_u) > 90.0):
        raise fail(what, path, f"latitudes outside -90..90 ({lat_u.min()}..{lat_u.max()})")
    convention = "0..360" if lon_all.max() > 180.0 else "-180..180"
    periodic = lon_u[-1] - lon_u[0] + np.median(np.diff(lon_u)) >= 360.0 - 1e-6
    lat_lo = lat_u[0] - 0.5 * (lat_u[1] - lat_u[0])
    lat_hi = lat_u[-1] + 0.5 * (lat_u[-1] - lat_u[-2])
    lon_lo = lon_u[0] - 0.5 * (lon_u[1] - lon_u[0])
    lon_hi = lon_u[-1] + 0.5 * (lon_u[-1] - lon_u[-2])
    tol = 1e-9
    covered = (q_lat.min() >= lat_lo - tol and q_lat.max() <= lat_hi + tol
               and (periodic or (q_lon.min() >= lon_lo - tol and q_lon.max() <= lon_hi + tol))
               and not _in_gap(lat_u, q_lat) and not _in_gap(lon_u, q_lon))
    if not covered:
        def conv(v):  # a longitude written the file's way
            return v % 360.0 if convention == "0..360" else (v + 180.0) % 360.0 - 180.0

        flo, fhi = (lon_all.min() - 0.5 * np.median(np.diff(lon_u)),
                    lon_all.max() + 0.5 * np.median(np.diff(lon_u)))
        raise fail(what, path, "does not cover the chart: the file spans "
                   f"{_fmt_box(lat_lo, lat_hi, flo, fhi)} (node cells, longitudes "
                   f"{convention}); the chart spans "
                   f"{_fmt_box(q_lat.min(), q_lat.max(), conv(q_lon.min()), conv(q_lon.max()))}")

    def cut(axis_u, q, first, m):
        n = axis_u.size
        lo = int(np.searchsorted(axis_u, q.min(), side="right")) - 1
        hi = int(np.searchsorted(axis_u, q.max(), side="left"))
        if m is None:
            lo, hi = 0, n - 1
        else:
            lo, hi = max(0, lo - m), min(n - 1, hi + m)
        hi = max(hi, min(lo + 1, n - 1))
        lo = min(lo, hi - 1)
        return lo, hi, first[lo:hi + 1]

    ilo, ihi, lat_orig = cut(lat_u, q_lat, lat_first, margin)
    jlo, jhi, lon_orig = cut(lon_u, q_lon, lon_first, margin)
    lat_c, lon_c = lat_u[ilo:ihi + 1], lon_u[jlo:jhi + 1]
    lat_idx, lat_order = _index_for(lat_orig)
    lon_idx, lon_order = _index_for(lon_orig)
    fi = np.interp(q_lat, lat_c, np.arange(lat_c.size, dtype=float))
    fj = np.interp(q_lon, lon_c, np.arange(lon_c.size, dtype=float))
    lat_mid = np.radians(0.5 * (q_lat.min() + q_lat.max()))
    dn = np.radians(np.median(np.diff(lat_c))) * EARTH_RADIUS_M
    de = np.radians(np.median(np.diff(lon_c))) * EARTH_RADIUS_M * np.cos(lat_mid)
    whole = (ilo == 0 and ihi == lat_u.size - 1 and jlo == 0 and jhi == lon_u.size - 1)
    return HorizontalCut(lat_name=lat_name, lon_name=lon_name, lat_index=lat_idx,
                         lon_index=lon_idx, lat_order=lat_order, lon_order=lon_order,
                         lat=lat_c, lon=lon_c, fi=fi, fj=fj, whole=whole,
                         spacing_m=(float(dn), float(de)), lon_convention=convention)


LATTICE_STEP = 16
"""Cells between the chart points whose lat/lon :func:`cell_latlon` takes from the
georeference; those between are bilinear in (row, col). The tangent plane's lat/lon are
smooth (their second derivatives are ~tan(lat)/R^2): over 16 cells of 10 m the bilinear
error is 5e-9 deg of latitude (0.6 mm; tested), while the georeference costs ~2.4 us a
point (10 s for a 2000 x 2000 chart)."""


def cell_latlon(grid, step: int = LATTICE_STEP, *, corners: bool = False) -> np.ndarray:
    """(H, W, 2) lat/lon of the chart's cell centres (rows north to south, as
    ``grid.free``): ``grid.xy_to_latlon`` at every ``step``-th row and column (and the
    last), bilinear in (row, col) between. ``corners=True``: the (H + 1, W + 1) cell
    corners instead (corner (r, c) at x = (H - r) res, y = c res)."""
    H, W = grid.shape
    off = 0.0
    if corners:
        H, W, off = H + 1, W + 1, 0.5

    def lattice(n):
        idx = np.unique(np.concatenate([np.arange(0, n, step), [n - 1]]))
        k = np.clip(np.searchsorted(idx, np.arange(n), side="right") - 1, 0,
                    max(idx.size - 2, 0))
        k1 = np.minimum(k + 1, idx.size - 1)
        span = np.where(k1 > k, idx[k1] - idx[k], 1)
        return idx, k, k1, (np.arange(n) - idx[k]) / span

    ri, rk, rk1, rw = lattice(H)
    ci, ck, ck1, cw = lattice(W)
    rc = np.stack(np.meshgrid(ri, ci, indexing="ij"), axis=-1)
    ll = grid.xy_to_latlon(grid.rc_to_xy(rc.reshape(-1, 2) - off)).reshape(ri.size, ci.size, 2)
    a, b = rw[:, None, None], cw[None, :, None]
    top = ll[rk][:, ck] + b * (ll[rk][:, ck1] - ll[rk][:, ck])
    bot = ll[rk1][:, ck] + b * (ll[rk1][:, ck1] - ll[rk1][:, ck])
    return top + a * (bot - top)


class NearestFill:
    """Fill the invalid cells of 2-D layers from the nearest valid cell (Euclidean in metres
    on the file's grid, ``scipy.ndimage.distance_transform_edt``); masks seen before reuse
    their nearest-cell table (a land mask is usually the same at every time)."""

    def __init__(self, spacing_m):
        self.sampling = (float(spacing_m[0]), float(spacing_m[1]))
        self._tables: dict = {}

    def __call__(self, layer: np.ndarray, valid: np.ndarray) -> np.ndarray:
        if valid.all():
            return layer
        key = valid.tobytes()
        idx = self._tables.get(key)
        if idx is None:
            idx = ndimage.distance_transform_edt(~valid, sampling=self.sampling,
                                                 return_distances=False, return_indices=True)
            self._tables[key] = idx
        return layer[idx[0], idx[1]]
