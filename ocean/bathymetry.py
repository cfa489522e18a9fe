"""The seafloor: a GEBCO-style NetCDF or a GeoTIFF read onto the chart's cells, and the
deepest depth the vehicle may fly at each cell.

:func:`read_bathymetry` returns a :class:`Bathymetry` whose ``depth_m`` (H, W) is the
seafloor depth in metres, positive down, at each chart cell centre (row 0 the north edge,
like ``grid.free``): bilinear in the file's (lat, lon) at the cell's lat/lon from the
chart's georeference (``grid.xy_to_latlon``; the same horizontal rule and coverage check
as the forecast, :mod:`ocean.regrid`). Land (elevation >= 0) reads as depth 0, and so does
a node with no value (NaN, the fill value, GeoTIFF nodata): unknown seafloor is treated as
dry, the safe error. Nothing NaN comes out.

Which values and which sign:

- NetCDF: the variable given (``variable=``), else the first of ``elevation`` (GEBCO),
  ``z`` (GMT grids), ``depth``, ``bathymetry``, ``Band1`` (GDAL), ``topo``, else the one
  whose standard_name is a seafloor depth or a height. The sign: ``positive=`` if given,
  else the variable's ``positive`` attribute ("up": elevation, negative below sea level;
  "down": depth), else its standard_name (``sea_floor_depth*``, ``depth``: down;
  ``height*``, ``altitude``, ``surface_altitude``: up), else its name (``elevation``,
  ``z``, ``topo``, ``Band1``: up; ``depth``: down); a name that says neither
  (``bathymetry``, ...) is refused: pass ``positive``. Units metres (absent: metres).
- GeoTIFF (read with Pillow, as ``maps.georef`` reads chart GeoTIFFs): a single band in
  lon/lat degrees (ModelPixelScale + ModelTiepoint or ModelTransformation, north-up), its
  nodata from the GDAL_NODATA tag; positive up unless ``positive="down"`` (GEBCO's
  GeoTIFFs are elevations). A projected GeoTIFF is refused (its CRS is not read).

:func:`depth_limits` then gives min(depth_max, seafloor - bottom_clearance) at each cell
and the cells shallower than the clearance, which the grid treats as land.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from maps.errors import InputError
from ocean.regrid import (HorizontalCut, cell_latlon, cut_for_points, fail, find_latlon_dims,
                          open_netcdf)

WHAT = "bathymetry"

DEFAULT_BOTTOM_CLEARANCE_M = 5.0
"""Default clearance above the seafloor (m), ``vehicle.bottom_clearance`` in issue 12."""

NAMES = ("elevation", "z", "depth", "bathymetry", "band1", "topo", "bathy", "deptho")
_UP_NAMES = {"elevation", "z", "topo", "band1"}
_DOWN_NAMES = {"depth", "deptho"}
_DOWN_STD = ("sea_floor_depth", "sea_floor_depth_below_geoid",
             "sea_floor_depth_below_sea_surface", "sea_floor_depth_below_mean_sea_level",
             "sea_floor_depth_below_reference_ellipsoid", "depth")
_UP_STD = ("height", "altitude", "surface_altitude", "height_above_mean_sea_level",
           "height_above_geoid", "height_above_reference_ellipsoid", "bedrock_altitude")
_M_UNITS = {"m", "meter", "meters", "metre", "metres"}


@dataclass(frozen=True, eq=False)
class Bathymetry:
    """Seafloor depth at the chart's cells.

    Attributes:
        source: the file read.
        depth_m: (H, W) float64 seafloor depth (m, positive down, >= 0) at the cell centres,
            row 0 the north edge (the layout of ``grid.free``); 0 on land and where the file
            has no value.
        cell_min_depth_m: (H, W) the shallowest seafloor over each cell: the file's
            bilinear surface at the cell's centre, corners, edge crossings of the file's
            grid lines and the file nodes inside it (``engine.seafloor``); None: not read
            (then :attr:`cell_min_m` is ``depth_m``).
        variable: the variable (NetCDF) or "band 1" (GeoTIFF) read.
        positive: "up" (elevations) or "down" (depths): how the file writes its values.
        n_missing: file nodes without a value used near the chart (read as depth 0).
        layout: what was detected (format, coordinate names, longitude convention, ...).
    """

    source: str
    depth_m: np.ndarray
    variable: str
    positive: str
    n_missing: int = 0
    layout: dict = field(default_factory=dict)
    cell_min_depth_m: np.ndarray | None = None

    def __post_init__(self):
        d = np.ascontiguousarray(np.asarray(self.depth_m, dtype=np.float64))
        if d.ndim != 2 or not np.isfinite(d).all() or (d < 0).any():
            raise ValueError("depth_m must be a finite, non-negative (H, W) array")
        d.setflags(write=False)
        object.__setattr__(self, "depth_m", d)
        if self.cell_min_depth_m is not None:
            c = np.ascontiguousarray(np.asarray(self.cell_min_depth_m, dtype=np.float64))
            if c.shape != d.shape or not np.isfinite(c).all() or (c < 0).any():
                raise ValueError("cell_min_depth_m must be a finite, non-negative (H, W) "
                                 "array")
            c.setflags(write=False)
            object.__setattr__(self, "cell_min_depth_m", c)

    @property
    def cell_min_m(self) -> np.ndarray:
        """(H, W) the shallowest seafloor of each cell (rows north to south):
        :attr:`cell_min_depth_m`, else the centres' :attr:`depth_m`."""
        return self.depth_m if self.cell_min_depth_m is None else self.cell_min_depth_m

    @property
    def depth_north_up(self) -> np.ndarray:
        """:attr:`depth_m` with row i ascending north (node i at x = (i + 0.5) res), the
        layout of ``grid.clearance_north_up``."""
        return self.depth_m[::-1]

    def limits(self, depth_max: float, bottom_clearance: float = DEFAULT_BOTTOM_CLEARANCE_M
               ) -> "DepthLimits":
        """:func:`depth_limits` of this seafloor."""
        return depth_limits(self.depth_m, depth_max, bottom_clearance)


class DepthLimits(NamedTuple):
    """What the seafloor allows.

    Attributes:
        max_depth_m: (H, W) deepest allowed vehicle depth,
            min(depth_max, seafloor - bottom_clearance) (m; negative where too shallow).
        too_shallow: (H, W) bool, seafloor < bottom_clearance: no depth is allowed there,
            and the grid treats the cell as land.
    """

    max_depth_m: np.ndarray
    too_shallow: np.ndarray


def depth_limits(seafloor_m, depth_max: float,
                 bottom_clearance: float = DEFAULT_BOTTOM_CLEARANCE_M) -> DepthLimits:
    """The deepest allowed depth at each cell, min(depth_max, seafloor - bottom_clearance),
    and the cells where the seafloor is shallower than ``bottom_clearance``."""
    if not (np.isfinite(depth_max) and depth_max > 0):
        raise InputError(f"depth_max must be > 0 m, got {depth_max}")
    if not (np.isfinite(bottom_clearance) and bottom_clearance >= 0):
        raise InputError(f"bottom_clearance must be >= 0 m, got {bottom_clearance}")
    s = np.asarray(seafloor_m, dtype=np.float64)
    return DepthLimits(np.minimum(float(depth_max), s - float(bottom_clearance)),
                       s < float(bottom_clearance))


# --- reading -------------------------------------------------------------------------------
def _is_tiff(path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(4)
    return head in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")


def _sign(name: str, attrs: dict, positive, path) -> str:
    if positive is not None:
        p = str(positive).lower()
        if p not in ("up", "down"):
            raise InputError(f"positive must be 'up' or 'down', got {positive!r}")
        return p
    p = str(attrs.get("positive", "")).strip().lower()
    if p in ("up", "down"):
        return p
    std = str(attrs.get("standard_name", "")).strip().lower()
    if std in _DOWN_STD:
        return "down"
    if std in _UP_STD:
        return "up"
    if name.lower() in _UP_NAMES:
        return "up"
    if name.lower() in _DOWN_NAMES:
        return "down"
    raise fail(WHAT, path, f"variable {name!r} does not say its sign (no positive or "
               "standard_name attribute, and its name is neither elevation nor depth); pass "
               "positive='up' (elevation, negative below sea level) or 'down' (depth)")


def _find_variable(ds, path, variable):
    if variable is not None:
        if variable not in ds.data_vars:
            raise fail(WHAT, path, f"has no variable {variable!r}; the file has: "
                       f"{', '.join(map(str, ds.data_vars)) or 'no data variables'}")
        return str(variable)
    lower = {str(n).lower(): str(n) for n in ds.data_vars}
    for name in NAMES:
        if name in lower and ds[lower[name]].ndim >= 2:
            return lower[name]
    for n in ds.data_vars:
        std = str(ds[n].attrs.get("standard_name", "")).lower()
        if std in _DOWN_STD + _UP_STD and ds[n].ndim >= 2:
            return str(n)
    raise fail(WHAT, path, "no seafloor variable: looked for "
               f"{', '.join(NAMES)} or a sea_floor_depth/height standard_name; the file has: "
               f"{', '.join(map(str, ds.data_vars)) or 'no data variables'}")


def _to_depth(values: np.ndarray, sign: str) -> tuple[np.ndarray, np.ndarray]:
    """File values -> seafloor depth >= 0 (land and missing: 0) and the missing mask."""
    missing = ~np.isfinite(values)
    v = np.where(missing, 0.0, values)
    depth = -v if sign == "up" else v
    return np.maximum(depth, 0.0), missing


def _cell_latlon(grid) -> np.ndarray:
    """(H*W + (H+1)*(W+1), 2) lat/lon of the chart's cell centres, then of its cell
    corners, rows north to south."""
    return np.concatenate([cell_latlon(grid).reshape(-1, 2),
                           cell_latlon(grid, corners=True).reshape(-1, 2)])


def _read_netcdf(path, grid, variable, positive):
    with open_netcdf(path, WHAT) as ds:
        name = _find_variable(ds, path, variable)
        da = ds[name]
        lat, lon = find_latlon_dims(ds, da, WHAT, path)
        extra = [d for d in da.dims if d not in (lat, lon)]
        for d in extra:
            if da.sizes[d] != 1:
                raise fail(WHAT, path, f"variable {name!r} has a dimension {d!r} of size "
                           f"{da.sizes[d]}; a seafloor is 2-D (latitude, longitude)")
        da = da.isel({d: 0 for d in extra}).transpose(lat, lon)
        units = str(da.attrs.get("units", "m")).strip().lower()
        if units not in _M_UNITS:
            raise fail(WHAT, path, f"variable {name!r} has units {units!r}, not metres")
        sign = _sign(name, da.attrs, positive, path)
        cut = cut_for_points(ds, lat, lon, _cell_latlon(grid), WHAT, path, margin=1)
        values = cut.select(da)
        layout = {"format": "netcdf", "lat": lat, "lon": lon,
                  "lon_convention": cut.lon_convention,
                  "dtype": str(da.encoding.get("dtype", da.dtype)), "units": units,
                  "file_spacing_m": [round(cut.spacing_m[0], 3), round(cut.spacing_m[1], 3)]}
        return name, sign, cut, values, layout


class _Coord:
    """A coordinate as :func:`ocean.regrid.cut_for_points` reads it (``.values``)."""

    def __init__(self, values):
        self.values = np.asarray(values)


def _read_geotiff(path, grid, positive):
    """A one-band lon/lat GeoTIFF: only the window around the chart is converted to
    floats (Pillow decodes the image once; a very large tile is refused by Pillow's own
    decompression-bomb limit: cut it first, or use the NetCDF, which is read lazily)."""
    from PIL import Image

    from maps.georef import read_geotiff_affine

    try:
        with Image.open(path) as im:
            if len(im.getbands()) != 1:
                raise fail(WHAT, path, f"GeoTIFF has {len(im.getbands())} bands; a seafloor "
                           "is one band")
            tags = dict(im.tag_v2)
            W, H = im.size
            aff = read_geotiff_affine(path)
            if aff is None:
                raise fail(WHAT, path, "TIFF has no GeoTIFF georeference tags "
                           "(ModelPixelScale + ModelTiepoint or ModelTransformation)")
            if min(H, W) < 2:
                raise fail(WHAT, path, f"GeoTIFF raster of {H} x {W} pixels is not a grid "
                           "of at least 2 x 2")
            if not aff.is_geographic((H, W)):
                raise fail(WHAT, path, "GeoTIFF is in projected coordinates; only lon/lat "
                           "degrees (e.g. EPSG:4326, as GEBCO ships) are read")
            if abs(aff.b) > 1e-12 * abs(aff.a) or abs(aff.d) > 1e-12 * abs(aff.e):
                raise fail(WHAT, path, "GeoTIFF is rotated; only north-up lon/lat rasters "
                           "are read")
            lat = aff.f + aff.e * np.arange(H)  # pixel-centre latitudes, row by row
            lon = aff.c + aff.a * np.arange(W)
            cut = cut_for_points({"lat": _Coord(lat), "lon": _Coord(lon)}, "lat", "lon",
                                 _cell_latlon(grid), WHAT, path, margin=1)
            rows = np.arange(H)[cut.lat_index][cut.lat_order]
            cols = np.arange(W)[cut.lon_index][cut.lon_order]
            r0, c0 = int(rows.min()), int(cols.min())
            window = im.crop((c0, r0, int(cols.max()) + 1, int(rows.max()) + 1))
            arr = np.asarray(window, dtype=np.float64)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - Pillow's own failure: a TIFF it cannot read
        raise fail(WHAT, path, f"cannot read the GeoTIFF ({exc})") from None
    values = arr[np.ix_(rows - r0, cols - c0)]
    nodata = tags.get(42113)
    if nodata is not None:
        try:
            values = np.where(values == float(str(nodata).strip().rstrip("\x00")), np.nan,
                              values)
        except ValueError:
            pass
    sign = _sign("band 1", {}, "up" if positive is None else positive, path)
    layout = {"format": "geotiff", "lon_convention": cut.lon_convention,
              "nodata": None if nodata is None else str(nodata).strip("\x00 "),
              "file_spacing_m": [round(cut.spacing_m[0], 3), round(cut.spacing_m[1], 3)]}
    return "band 1", sign, cut, values, layout


def read_bathymetry(path, grid, variable: str | None = None,
                    positive: str | None = None) -> Bathymetry:
    """Read a GEBCO-style NetCDF or a GeoTIFF seafloor onto the chart ``grid``'s cells.

    Args:
        path: the file (NetCDF, or a TIFF by its signature).
        grid: ``maps.grid.OccupancyGrid`` with a georeference.
        variable: the NetCDF variable (None: found, see the module docstring).
        positive: "up" (values are elevations) or "down" (depths); None: from the file.

    Raises:
        DataFileError: missing or unreadable file, no seafloor variable, a sign it cannot
            tell, units not metres, a file that does not cover the chart, a chart without
            georeference, a projected or rotated GeoTIFF.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise fail(WHAT, path, "no such file")
    if os.path.isdir(path):
        raise fail(WHAT, path, "is a folder, not a bathymetry file")
    if getattr(grid, "georef", None) is None:
        raise fail(WHAT, path, "the chart is not georeferenced (no world file or GeoTIFF "
                   "tags), so a latitude/longitude seafloor cannot be placed on it")
    if _is_tiff(path):
        name, sign, cut, values, layout = _read_geotiff(path, grid, positive)
    else:
        name, sign, cut, values, layout = _read_netcdf(path, grid, variable, positive)
    depth, missing = _to_depth(values, sign)
    if missing.all():
        raise fail(WHAT, path, f"{name!r} has no value near the chart (all missing)")
    # nodes a chart cell draws on (its bilinear stencil) that had no value
    i0 = np.minimum(np.floor(cut.fi).astype(np.int64), cut.lat.size - 2)
    j0 = np.minimum(np.floor(cut.fj).astype(np.int64), cut.lon.size - 2)
    used = np.zeros_like(missing)
    for di in (0, 1):
        for dj in (0, 1):
            used[i0 + di, j0 + dj] = True
    H, W = grid.shape
    points = np.asarray(cut.interpolate(depth))
    cells = np.maximum(points[:H * W].reshape(H, W), 0.0)
    layout["positive"] = sign
    return Bathymetry(source=path, depth_m=cells, variable=name,
                      positive=sign, n_missing=int((missing & used).sum()), layout=layout,
                      cell_min_depth_m=_cell_min(grid, cut, depth, cells,
                                                 points[H * W:].reshape(H + 1, W + 1)))


def _cell_min(grid, cut, depth, cells, corners) -> np.ndarray:
    """(H, W) the shallowest seafloor over each chart cell (``engine.seafloor``): the
    surface at the centre, the corners and the edges' grid-line crossings, and the file
    nodes inside the cell."""
    from engine.seafloor import cell_seafloor, surface_cell_min

    H, W = grid.shape
    fi = np.asarray(cut.fi[H * W:], float).reshape(H + 1, W + 1)
    fj = np.asarray(cut.fj[H * W:], float).reshape(H + 1, W + 1)
    edges = surface_cell_min(depth, fi, fj, corners)
    lat, lon = np.meshgrid(cut.lat, cut.lon, indexing="ij")
    lon = np.where(lon > 180.0, lon - 360.0, lon)
    xy = grid.latlon_to_xy(np.stack([lat.ravel(), lon.ravel()], axis=-1))
    out = cell_seafloor(np.minimum(cells, edges), None, grid.xy_to_rc(xy), depth.ravel())
    return np.maximum(out, 0.0)


__all__ = ["Bathymetry", "DepthLimits", "read_bathymetry", "depth_limits",
           "DEFAULT_BOTTOM_CLEARANCE_M", "HorizontalCut"]
