"""Latitude/longitude of the chart frame, through the chart's own georeference (pyproj).

A chart's georeference is an affine map from pixel centres (col, row) to map coordinates
(X, Y) in the chart's coordinate reference system (CRS), read from a world file (with an
optional ``.prj`` beside it holding the CRS as WKT) or from GeoTIFF tags (the CRS from the
GeoKeys ``ProjectedCSTypeGeoKey`` / ``GeographicTypeGeoKey``). The planner's frame is the
chart's pixel grid (NED metres from the SW corner: pixel (r, c) centre at
x = (H - r - 0.5) res, y = (c + 0.5) res), so NED <-> WGS-84 latitude/longitude goes

    NED (x, y) -> fractional pixel (col, row) -> affine -> (X, Y) in the chart's CRS
               -> pyproj (datum shift included) -> WGS-84 (lat, lon)

and every grid cell lands exactly where the chart puts its pixel, for any CRS: geographic
(lon/lat degrees, any datum), projected (UTM, Web Mercator, national grids, in metres or
feet). :class:`ChartFrame` does this; ``OccupancyGrid.georef`` holds one for a chart read
from a file. ``res`` (metres per pixel of the frame) is the ground size of a pixel at the
chart's centre (a projected chart's metres are not ground metres: UTM's are 0.9996-1.001 of
them, Web Mercator's 1/cos(lat)). The frame's x axis is "up the chart": true north on a
lon/lat chart, grid north on a projected one (``ChartFrame.convergence_deg`` gives the angle).

:class:`Georef` is the exact east-north-up tangent plane at a point (geodetic -> ECEF ->
ENU): the local level frame of the ROS export and of tools/render_charts.py. It was the
chart frame before; docs/model.md ("Frame") gives the difference.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

_A = 6378137.0  # WGS-84 semi-major axis (m)
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


def _geodetic_to_ecef(lat, lon, h=0.0):
    lat, lon = np.radians(lat), np.radians(lon)
    n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    return np.stack([(n + h) * np.cos(lat) * np.cos(lon),
                     (n + h) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - _E2) + h) * np.sin(lat)], axis=-1)


def _ecef_to_geodetic(p, with_height=False):
    """Bowring-free iterative inverse; converges to < 1e-12 rad in a few steps."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    lon = np.arctan2(y, x)
    rho = np.hypot(x, y)
    lat = np.arctan2(z, rho * (1.0 - _E2))
    for _ in range(8):
        n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
        h = rho / np.cos(lat) - n
        lat = np.arctan2(z, rho * (1.0 - _E2 * n / (n + h)))
    if with_height:
        n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
        return np.degrees(lat), np.degrees(lon), rho / np.cos(lat) - n
    return np.degrees(lat), np.degrees(lon)


@dataclass(frozen=True)
class Georef:
    """The exact east-north-up tangent plane of the WGS-84 ellipsoid at a point.

    ``xy_to_latlon`` / ``latlon_to_xy`` map NED-ordered (x north, y east) metres in the plane
    tangent to the ellipsoid at (lat0, lon0) to latitude/longitude (geodetic -> ECEF -> ENU,
    heights dropped: a point of the plane maps to the ellipsoid point straight below or above
    it along the origin's vertical). The round trip is below 1 mm at 10 km.

    Attributes:
        lat0_deg, lon0_deg: WGS-84 latitude and longitude of the plane's origin.
        source: where it came from, for reports.
    """

    lat0_deg: float
    lon0_deg: float
    source: str = ""

    def __post_init__(self):
        if not (-90.0 < self.lat0_deg < 90.0 and -180.0 <= self.lon0_deg <= 180.0):
            raise ValueError(f"origin lat/lon out of range: ({self.lat0_deg}, {self.lon0_deg})")

    def _basis(self):
        lat, lon = np.radians(self.lat0_deg), np.radians(self.lon0_deg)
        east = np.array([-np.sin(lon), np.cos(lon), 0.0])
        north = np.array([-np.sin(lat) * np.cos(lon), -np.sin(lat) * np.sin(lon), np.cos(lat)])
        up = np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])
        return north, east, up

    def xy_to_latlon(self, xy) -> np.ndarray:
        """NED (x, y) metres, shape (..., 2) -> (lat, lon) degrees, shape (..., 2)."""
        xy = np.asarray(xy, dtype=float)
        north, east, up = self._basis()
        o = _geodetic_to_ecef(self.lat0_deg, self.lon0_deg)
        base = o + xy[..., :1] * north + xy[..., 1:2] * east
        # the ellipsoid point whose tangent-plane projection is (x, y): slide along `up`
        # until the height is zero, so that latlon_to_xy inverts this exactly
        u = np.zeros(xy.shape[:-1] + (1,))
        for _ in range(6):
            lat, lon, h = _ecef_to_geodetic(base + u * up, with_height=True)
            u = u - h[..., None]
        return np.stack([lat, lon], axis=-1)

    def latlon_to_xy(self, latlon) -> np.ndarray:
        """(lat, lon) degrees, shape (..., 2) -> NED (x, y) metres, shape (..., 2)."""
        latlon = np.asarray(latlon, dtype=float)
        north, east, _ = self._basis()
        d = _geodetic_to_ecef(latlon[..., 0], latlon[..., 1]) - _geodetic_to_ecef(
            self.lat0_deg, self.lon0_deg)
        return np.stack([d @ north, d @ east], axis=-1)


# --- reading a chart's georeference -------------------------------------------------------
# A world file (.pgw, .jgw, .tfw, .wld, ...) or GeoTIFF tags give an affine map from pixel
# centres (col, row) to map coordinates (X, Y) (lon/lat degrees or projected units):
#     X = a * col + b * row + c,      Y = d * col + e * row + f
# (the world file's six lines are a, d, b, e, c, f). The CRS of (X, Y) comes from a .prj
# beside the world file (WKT, as ESRI and GDAL write it), from the GeoKeys of a GeoTIFF, or,
# when neither gives one, from the numbers: degrees (pixels under 1 unit, |X| <= 180,
# |Y| <= 90) are taken as WGS-84 lon/lat; anything else is metres of an unknown CRS, which
# gives the scale but no lat/lon (the CRS is never guessed).

WORLD_FILE_SUFFIXES = {
    ".png": (".pgw", ".pngw"),
    ".jpg": (".jgw", ".jpgw"),
    ".jpeg": (".jgw", ".jpegw", ".jpgw"),
    ".tif": (".tfw", ".tifw"),
    ".tiff": (".tfw", ".tiffw", ".tifw"),
}
"""World-file suffixes looked for beside an image, by the image's suffix (then ``.wld``)."""

SQUARE_TOLERANCE = 0.01
"""Largest relative difference between a pixel's ground width and height (and between a given
meters_per_pixel and the georeference's) accepted as one square metric pixel."""

ROTATION_TOLERANCE_DEG = 0.05
"""Largest rotation of the chart's columns from its CRS's north accepted (north-up charts)."""

WGS84_EPSG = 4326

_GEOKEY_MODEL_TYPE = 1024
_GEOKEY_RASTER_TYPE = 1025
_GEOKEY_GEOGRAPHIC_TYPE = 2048
_GEOKEY_GEODETIC_DATUM = 2050
_GEOKEY_PROJECTED_CS_TYPE = 3072
_GEOKEY_PROJ_LINEAR_UNITS = 3076
_GEOKEY_USER_DEFINED = 32767
_LINEAR_UNITS_M = {9001: 1.0, 9002: 0.3048, 9003: 1200.0 / 3937.0, 9036: 1000.0}
"""EPSG linear units (metre, foot, US survey foot, kilometre) in metres."""


@dataclass(frozen=True)
class PixelAffine:
    """Pixel centre (col, row) -> map (X, Y): X = a col + b row + c, Y = d col + e row + f."""

    a: float
    b: float
    c: float
    d: float
    e: float
    f: float

    def apply(self, col, row) -> np.ndarray:
        col, row = np.asarray(col, dtype=float), np.asarray(row, dtype=float)
        return np.stack([self.a * col + self.b * row + self.c,
                         self.d * col + self.e * row + self.f], axis=-1)

    def invert(self, X, Y) -> np.ndarray:
        """Map (X, Y) -> pixel (col, row), shape (..., 2)."""
        X, Y = np.asarray(X, dtype=float) - self.c, np.asarray(Y, dtype=float) - self.f
        det = self.a * self.e - self.b * self.d
        return np.stack([(self.e * X - self.b * Y) / det,
                         (-self.d * X + self.a * Y) / det], axis=-1)

    def corners(self, shape) -> np.ndarray:
        """(X, Y) of the chart's outer corners NW, NE, SW, SE, shape (4, 2)."""
        H, W = shape
        return self.apply([-0.5, W - 0.5, -0.5, W - 0.5], [-0.5, -0.5, H - 0.5, H - 0.5])

    def looks_like_degrees(self, shape) -> bool:
        """True when the numbers over the chart read as lon/lat degrees (pixels under one
        unit, every |X| <= 180); the latitude range is checked apart, see
        :func:`georeference_from_affine`."""
        small = max(abs(self.a), abs(self.b), abs(self.d), abs(self.e)) < 1.0
        return bool(small and np.all(np.abs(self.corners(shape)[:, 0]) <= 180.0))

    def is_geographic(self, shape) -> bool:
        """True when the map coordinates over the whole chart look like lon/lat degrees."""
        return bool(self.looks_like_degrees(shape)
                    and np.all(np.abs(self.corners(shape)[:, 1]) < 90.0))


class ChartFrame:
    """The planner's frame (NED metres on the chart's pixel grid) <-> WGS-84 lat/lon.

    Built by :func:`georeference_from_affine`; an ``OccupancyGrid``'s ``georef``. A point
    (x, y) is the fractional pixel col = y / res - 0.5, row = H - x / res - 0.5, which the
    chart's affine puts at (X, Y) in its CRS and pyproj at WGS-84 (lat, lon). Exact (to
    floating point) for any CRS PROJ knows; the datum shift to WGS-84 is the one chosen for
    the chart's area (``transformation``, ``transformation_accuracy_m``).

    Attributes:
        affine: pixel centres -> (X, Y) in the chart's CRS.
        shape: (H, W) of the chart in pixels.
        meters_per_pixel: the frame's metres per pixel (the grid's cell size).
        crs_wkt: the chart's CRS as WKT2.
        to_wgs84: the PROJ pipeline from (X, Y) to WGS-84 (lon, lat) degrees.
        source: where the georeference came from (a world file's path, "<image> (GeoTIFF
            tags)").
        lat0_deg, lon0_deg: WGS-84 latitude/longitude of the frame origin (the chart's outer
            south-west corner, x = y = 0).
    """

    def __init__(self, affine: PixelAffine, shape, meters_per_pixel: float, crs_wkt: str,
                 to_wgs84: str, source: str = ""):
        self.affine = affine
        self.shape = (int(shape[0]), int(shape[1]))
        self.meters_per_pixel = float(meters_per_pixel)
        if not (np.isfinite(self.meters_per_pixel) and self.meters_per_pixel > 0):
            raise ValueError(f"meters_per_pixel must be > 0, got {meters_per_pixel}")
        self.crs_wkt = str(crs_wkt)
        self.to_wgs84 = str(to_wgs84)
        self.source = str(source)
        lat0, lon0 = self.xy_to_latlon(np.zeros(2))
        if not (np.isfinite(lat0) and np.isfinite(lon0)):
            raise ValueError(f"the chart's SW corner has no WGS-84 position ({self.source})")
        self.lat0_deg, self.lon0_deg = float(lat0), float(lon0)

    # pyproj objects are rebuilt from strings (picklable, and one per process)
    @cached_property
    def _transformer(self):
        from pyproj import Transformer

        return Transformer.from_pipeline(self.to_wgs84)

    @cached_property
    def crs(self):
        """The chart's CRS (a ``pyproj.CRS``)."""
        from pyproj import CRS

        return CRS.from_wkt(self.crs_wkt)

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k not in ("_transformer", "crs")}

    def __setstate__(self, state):
        self.__dict__.update(state)

    def __repr__(self):
        return (f"ChartFrame({self.crs.name!r}, SW corner ({self.lat0_deg:.6f}, "
                f"{self.lon0_deg:.6f}), {self.meters_per_pixel:.4f} m/px, {self.source!r})")

    def with_meters_per_pixel(self, meters_per_pixel: float) -> "ChartFrame":
        """The same chart with frame cells of ``meters_per_pixel`` (the grid's cell size)."""
        return ChartFrame(self.affine, self.shape, meters_per_pixel, self.crs_wkt,
                          self.to_wgs84, self.source)

    # --- conversions --------------------------------------------------------------------
    def xy_to_pixel(self, xy) -> np.ndarray:
        """NED (x, y), shape (..., 2) -> fractional pixel (col, row) (centres at integers)."""
        xy = np.asarray(xy, dtype=float)
        res = self.meters_per_pixel
        return np.stack([xy[..., 1] / res - 0.5, self.shape[0] - xy[..., 0] / res - 0.5],
                        axis=-1)

    def pixel_to_xy(self, colrow) -> np.ndarray:
        """Fractional pixel (col, row), shape (..., 2) -> NED (x, y)."""
        cr = np.asarray(colrow, dtype=float)
        res = self.meters_per_pixel
        return np.stack([(self.shape[0] - cr[..., 1] - 0.5) * res, (cr[..., 0] + 0.5) * res],
                        axis=-1)

    def xy_to_map(self, xy) -> np.ndarray:
        """NED (x, y) -> (X, Y) in the chart's CRS, shape (..., 2)."""
        cr = self.xy_to_pixel(xy)
        return self.affine.apply(cr[..., 0], cr[..., 1])

    def map_to_xy(self, XY) -> np.ndarray:
        """(X, Y) in the chart's CRS, shape (..., 2) -> NED (x, y)."""
        XY = np.asarray(XY, dtype=float)
        return self.pixel_to_xy(self.affine.invert(XY[..., 0], XY[..., 1]))

    def xy_to_latlon(self, xy) -> np.ndarray:
        """NED (x, y) metres, shape (..., 2) -> WGS-84 (lat, lon) degrees, shape (..., 2)."""
        XY = self.xy_to_map(xy)
        lon, lat = self._transformer.transform(XY[..., 0], XY[..., 1])
        return np.stack([np.asarray(lat, float), np.asarray(lon, float)], axis=-1)

    def latlon_to_xy(self, latlon) -> np.ndarray:
        """WGS-84 (lat, lon) degrees, shape (..., 2) -> NED (x, y) metres, shape (..., 2)."""
        latlon = np.asarray(latlon, dtype=float)
        X, Y = self._transformer.transform(latlon[..., 1], latlon[..., 0], direction="INVERSE")
        return self.map_to_xy(np.stack([np.asarray(X, float), np.asarray(Y, float)], axis=-1))

    def convergence_deg(self, xy) -> np.ndarray:
        """Angle (degrees, clockwise) from true north to the frame's +x axis at NED (x, y),
        shape (..., 2) -> (...). 0 on a lon/lat chart; the meridian convergence on a
        projected one. A current given as (north, east) components turns into the frame's
        (x, y) components by rotating it by minus this angle."""
        from pyproj import Geod

        xy = np.asarray(xy, dtype=float)
        step = np.zeros(xy.shape)
        step[..., 0] = 0.5 * self.meters_per_pixel
        a, b = self.xy_to_latlon(xy - step), self.xy_to_latlon(xy + step)
        az, _, _ = Geod(ellps="WGS84").inv(a[..., 1], a[..., 0], b[..., 1], b[..., 0])
        return np.asarray(az, float)

    @property
    def description(self) -> str:
        """One line: how NED maps to lat/lon (for grid.json, path.json and reports)."""
        return (f"NED metres on the chart's pixel grid -> the chart's affine -> (X, Y) in "
                f"{self.crs.name} -> WGS 84 latitude/longitude (pyproj)")


@dataclass(frozen=True)
class ChartGeoreference:
    """What a chart's georeference says about the chart frame.

    Attributes:
        georef: the :class:`ChartFrame` (NED <-> WGS-84 lat/lon), or None when the CRS is
            unknown (projected numbers with no .prj / GeoKeys: the scale only).
        meters_per_pixel: the ground size of a pixel at the chart's centre (square within
            SQUARE_TOLERANCE); for an unknown CRS its projected units read as metres.
        affine: the affine read from the file, pixel centres -> (X, Y) in the CRS.
        source: the world file's path or "<image> (GeoTIFF tags)".
        geographic: whether the affine is in degrees (a geographic CRS).
        crs_name: the CRS's name ("WGS 84", "WGS 84 / UTM zone 21N", ...), or None.
        crs_source: where the CRS came from: "<file>.prj", "GeoTIFF ProjectedCSTypeGeoKey
            32621", "assumed WGS 84 (no .prj; the numbers are degrees)", or None.
        datum: the CRS's datum name, or None.
        transformation: the PROJ operation from the CRS to WGS-84 (None when unknown).
        transformation_accuracy_m: its accuracy in metres as PROJ states it (0 for none
            needed, -1 unknown), or None.
        transformation_note: why a better transformation was not used (a missing PROJ grid),
            or "".
        crs_wkt: the CRS as WKT2, or None.
    """

    georef: ChartFrame | None
    meters_per_pixel: float
    affine: PixelAffine
    source: str
    geographic: bool
    crs_name: str | None = None
    crs_source: str | None = None
    datum: str | None = None
    transformation: str | None = None
    transformation_accuracy_m: float | None = None
    transformation_note: str = ""
    crs_wkt: str | None = field(default=None, repr=False)

    def as_dict(self) -> dict:
        """A JSON-ready summary (grid.json, path.json)."""
        out = {"source": self.source, "crs": self.crs_name, "crs_source": self.crs_source,
               "datum": self.datum, "meters_per_pixel": self.meters_per_pixel,
               "to_wgs84": self.transformation,
               "to_wgs84_accuracy_m": self.transformation_accuracy_m}
        if self.transformation_note:
            out["to_wgs84_note"] = self.transformation_note
        if self.georef is not None:
            out.update(lat0_deg=self.georef.lat0_deg, lon0_deg=self.georef.lon0_deg,
                       conversion=self.georef.description)
        return out


def _chart_error(msg):
    from maps.errors import ChartError

    return ChartError(msg)


def read_world_file(path) -> PixelAffine:
    """Read the six numbers of a world file (a, d, b, e, c, f, one per line)."""
    path = str(path)
    try:
        with open(path, encoding="utf-8", errors="strict") as fh:
            lines = [ln.strip() for ln in fh.read().splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise _chart_error(f"world file {path}: cannot read it ({exc})") from None
    if len(lines) != 6:
        raise _chart_error(f"world file {path}: expected 6 numbers (one per line), "
                           f"got {len(lines)} lines")
    try:
        a, d, b, e, c, f = (float(v) for v in lines)
    except ValueError:
        raise _chart_error(f"world file {path}: lines must be numbers, got {lines}") from None
    vals = np.array([a, d, b, e, c, f])
    if not np.all(np.isfinite(vals)) or a * e - b * d == 0.0:
        raise _chart_error(f"world file {path}: the affine {vals.tolist()} is not invertible")
    return PixelAffine(a=a, b=b, c=c, d=d, e=e, f=f)


def _sibling(path, suffixes) -> str | None:
    """The file beside `path` with the same stem and one of `suffixes` (any case)."""
    path = str(path)
    stem, _ = os.path.splitext(path)
    folder = os.path.dirname(path) or "."
    base = os.path.basename(stem)
    try:
        names = sorted(os.listdir(folder))
    except OSError:
        return None
    for suffix in suffixes:
        for name in names:
            s, e = os.path.splitext(name)
            if s == base and e.lower() == suffix:
                return os.path.join(folder, name)
    return None


def world_file_for(image_path) -> str | None:
    """The world file beside `image_path` (same stem, matching suffix, any case), or None."""
    ext = os.path.splitext(str(image_path))[1].lower()
    return _sibling(image_path, WORLD_FILE_SUFFIXES.get(ext, ()) + (".wld",))


def prj_file_for(path) -> str | None:
    """The .prj (CRS as WKT) beside an image or world file (same stem, any case), or None."""
    return _sibling(path, (".prj",))


def read_prj(path):
    """The CRS (``pyproj.CRS``) in a .prj file: WKT1 (ESRI or OGC), WKT2, PROJ or EPSG:n."""
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    path = str(path)
    try:
        with open(path, encoding="utf-8-sig", errors="strict") as fh:
            text = fh.read().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise _chart_error(f"CRS file {path}: cannot read it ({exc})") from None
    if not text:
        raise _chart_error(f"CRS file {path}: it is empty")
    try:
        crs = CRS.from_user_input(text)
    except CRSError as exc:
        first = str(exc).splitlines()[0]
        raise _chart_error(f"CRS file {path}: not a coordinate system PROJ can read "
                           f"({first})") from None
    return crs


def _geotiff_tags(path) -> dict | None:
    from PIL import Image

    try:
        with Image.open(str(path)) as im:
            return dict(getattr(im, "tag_v2", {}) or {})
    except Exception:  # noqa: BLE001 - not a TIFF Pillow can parse: no GeoTIFF tags
        return None


def _geokeys(tags) -> dict:
    """GeoKeyDirectory (34735) -> {key id: value}, values from the inline SHORT, the
    GeoDoubleParams (34736) or the GeoAsciiParams (34737) tag."""
    keys = tags.get(34735)
    if keys is None:
        return {}
    keys = [int(k) for k in keys]
    doubles = list(tags.get(34736, ()) or ())
    ascii_ = tags.get(34737, "") or ""
    if isinstance(ascii_, bytes):
        ascii_ = ascii_.decode("latin-1")
    out = {}
    n = keys[3] if len(keys) >= 4 else 0
    for i in range(4, min(len(keys), 4 + 4 * n) - 3, 4):
        kid, loc, count, val = keys[i:i + 4]
        if loc == 0:
            out[kid] = val
        elif loc == 34736:
            out[kid] = doubles[val:val + count]
        elif loc == 34737:
            out[kid] = ascii_[val:val + count].rstrip("|\0")
    return out


def read_geotiff_affine(path) -> PixelAffine | None:
    """The pixel-centre affine from GeoTIFF tags (ModelTransformation, or ModelPixelScale +
    ModelTiepoint), read with Pillow; None when the file has no such tags."""
    tags = _geotiff_tags(path)
    if not tags:
        return None
    return _affine_from_tags(tags, path)


def _affine_from_tags(tags, path) -> PixelAffine | None:
    keys = _geokeys(tags)
    pixel_is_point = keys.get(_GEOKEY_RASTER_TYPE) == 2
    # raster coordinates (i, j): PixelIsArea puts (0, 0) at the outer corner of the first
    # pixel, so the centre of pixel (col, row) is (col + 0.5, row + 0.5)
    off = 0.0 if pixel_is_point else 0.5
    if 34264 in tags:  # ModelTransformationTag, 4x4 row-major
        m = [float(v) for v in tags[34264]]
        if len(m) != 16:
            raise _chart_error(f"GeoTIFF {path}: ModelTransformation has {len(m)} values, "
                               f"not 16")
        a, b, c = m[0], m[1], m[3] + off * (m[0] + m[1])
        d, e, f = m[4], m[5], m[7] + off * (m[4] + m[5])
        return PixelAffine(a=a, b=b, c=c, d=d, e=e, f=f)
    if 33550 in tags and 33922 in tags:
        sx, sy = float(tags[33550][0]), float(tags[33550][1])
        tp = [float(v) for v in tags[33922]]
        if len(tp) < 6 or sx <= 0 or sy <= 0:
            raise _chart_error(f"GeoTIFF {path}: ModelPixelScale {tuple(tags[33550])} / "
                               f"ModelTiepoint {tuple(tp)} cannot be used")
        i, j, x, y = tp[0], tp[1], tp[3], tp[4]
        return PixelAffine(a=sx, b=0.0, c=x + (off - i) * sx,
                           d=0.0, e=-sy, f=y - (off - j) * sy)
    return None


def read_geotiff_crs(path):
    """(CRS or None, where it came from, linear unit in metres or None) from a GeoTIFF's
    GeoKeys: ProjectedCSTypeGeoKey, else GeographicTypeGeoKey, else a geographic model
    with GeogGeodeticDatumGeoKey. (None, "", unit) when they name no CRS (user-defined or
    absent); ``unit`` is ProjLinearUnitsGeoKey's size, so an unknown projected CRS in feet
    still gets its scale right."""
    tags = _geotiff_tags(path)
    return _crs_from_tags(tags or {}, path)


def _crs_from_tags(tags, path):
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    keys = _geokeys(tags)
    unit = keys.get(_GEOKEY_PROJ_LINEAR_UNITS)
    unit_m = _LINEAR_UNITS_M.get(unit) if isinstance(unit, int) else None
    if isinstance(unit, int) and unit != _GEOKEY_USER_DEFINED and unit_m is None:
        raise _chart_error(f"GeoTIFF {path}: ProjLinearUnitsGeoKey {unit} is not a unit this "
                           f"tool knows (metre 9001, foot 9002, US survey foot 9003)")
    model = keys.get(_GEOKEY_MODEL_TYPE)
    for kid, name in ((_GEOKEY_PROJECTED_CS_TYPE, "ProjectedCSTypeGeoKey"),
                      (_GEOKEY_GEOGRAPHIC_TYPE, "GeographicTypeGeoKey")):
        code = keys.get(kid)
        if kid == _GEOKEY_GEOGRAPHIC_TYPE and model == 1:
            break  # a projected model's geographic key is only its base CRS
        if isinstance(code, int) and 0 < code < _GEOKEY_USER_DEFINED:
            try:
                return CRS.from_epsg(code), f"GeoTIFF {name} {code}", unit_m
            except CRSError:
                raise _chart_error(f"GeoTIFF {path}: {name} {code} is not an EPSG CRS PROJ "
                                   f"knows") from None
    datum = keys.get(_GEOKEY_GEODETIC_DATUM)
    if model == 2 and isinstance(datum, int) and 0 < datum < _GEOKEY_USER_DEFINED:
        from pyproj.crs import Datum, GeographicCRS

        try:
            return (GeographicCRS(datum=Datum.from_epsg(datum)),
                    f"GeoTIFF GeogGeodeticDatumGeoKey {datum}", unit_m)
        except CRSError:
            raise _chart_error(f"GeoTIFF {path}: GeogGeodeticDatumGeoKey {datum} is not an "
                               f"EPSG datum PROJ knows") from None
    return None, "", unit_m


def _to_wgs84(crs, lonlat_bbox):
    """The best available PROJ operation from `crs` (X, Y) to WGS-84 (lon, lat) over the
    chart's area: (pyproj Transformer, note about a better one that is not installed)."""
    from pyproj import CRS
    from pyproj.aoi import AreaOfInterest
    from pyproj.transformer import TransformerGroup

    w, s, e, n = lonlat_bbox
    aoi = AreaOfInterest(max(-180.0, w), max(-90.0, s), min(180.0, e), min(90.0, n))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        group = TransformerGroup(crs, CRS.from_epsg(WGS84_EPSG), always_xy=True,
                                 area_of_interest=aoi)
    note = "; ".join(str(w.message) for w in caught)
    if not group.transformers:
        raise _chart_error(f"no transformation from {crs.name} to WGS 84 is available")
    return group.transformers[0], note


def _ground_pixel_size(lonlat_of, shape):
    """Ground width and height (m) of a pixel at the chart's centre, and the angle (deg)
    between its column and row directions on the ground, from (col, row) -> (lon, lat)."""
    from pyproj import Geod

    H, W = shape
    cc, rc = (W - 1) / 2.0, (H - 1) / 2.0
    pts = lonlat_of(np.array([cc - 0.5, cc + 0.5, cc, cc]), np.array([rc, rc, rc + 0.5, rc - 0.5]))
    g = Geod(ellps="WGS84")
    az_e, _, east = g.inv(pts[0, 0], pts[0, 1], pts[1, 0], pts[1, 1])
    az_n, _, north = g.inv(pts[2, 0], pts[2, 1], pts[3, 0], pts[3, 1])
    skew = abs(((az_e - az_n) % 360.0) - 90.0)
    return float(east), float(north), float(skew)


def _rotation_deg(affine: PixelAffine, geographic: bool, lat_c: float) -> float:
    """Rotation of the chart's columns/rows from its CRS's axes, in degrees (in metres at the
    chart's centre latitude for a geographic CRS)."""
    if geographic:
        lat = np.radians(lat_c)
        n_rad = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
        m_rad = n_rad * (1.0 - _E2) / (1.0 - _E2 * np.sin(lat) ** 2)
        k_e, k_n = n_rad * np.cos(lat), m_rad
    else:
        k_e = k_n = 1.0
    return float(max(abs(np.degrees(np.arctan2(affine.d * k_n, affine.a * k_e))),
                     abs(np.degrees(np.arctan2(affine.b * k_e, -affine.e * k_n)))))


def georeference_from_affine(affine: PixelAffine, shape, source: str = "", crs=None,
                             crs_source: str | None = None,
                             unit_m: float | None = None) -> ChartGeoreference:
    """Turn a pixel-centre affine (and the CRS of its numbers, if known) into the chart
    frame's georeference.

    Args:
        affine: pixel centres -> (X, Y).
        shape: (H, W) of the chart.
        source: for messages and reports.
        crs: the CRS of (X, Y) (anything ``pyproj.CRS.from_user_input`` takes), or None:
            then degrees-looking numbers are taken as WGS-84 lon/lat, anything else as metres
            of an unknown CRS (scale only, no lat/lon).
        crs_source: where the CRS came from, for reports.
        unit_m: the size in metres of an unknown CRS's unit (GeoTIFF ProjLinearUnitsGeoKey).

    Raises ChartError when the latitude is out of range, the pixels are not square on the
    ground, the chart is not north-up (the planner's frame needs both), or the CRS is not a
    geographic or projected one.
    """
    from pyproj import CRS

    H, W = shape
    if crs is None and affine.looks_like_degrees(shape):
        lat = affine.corners(shape)[:, 1]
        if not np.all(np.abs(lat) < 90.0):
            if max(abs(affine.a), abs(affine.b), abs(affine.d), abs(affine.e)) < 0.01:
                raise _chart_error(
                    f"georeference {source}: latitude {lat[np.argmax(np.abs(lat))]:.6g} is out "
                    f"of range (-90, 90); its numbers read as degrees (no .prj beside it). If "
                    f"they are projected metres, put a .prj with the CRS beside it")
        else:
            crs = CRS.from_epsg(WGS84_EPSG)
            crs_source = "assumed WGS 84 (no CRS given; the numbers are degrees)"
    if crs is None:  # metres of an unknown CRS: the scale only
        k = 1.0 if unit_m is None else float(unit_m)
        east_m = float(np.hypot(affine.a, affine.d)) * k
        north_m = float(np.hypot(affine.b, affine.e)) * k
        _check_frame(source, _rotation_deg(affine, False, 0.0), east_m, north_m, 0.0)
        return ChartGeoreference(georef=None, meters_per_pixel=0.5 * (east_m + north_m),
                                 affine=affine, source=source, geographic=False)

    crs = CRS.from_user_input(crs)
    if not (crs.is_geographic or crs.is_projected) or crs.is_geocentric:
        raise _chart_error(f"georeference {source}: CRS {crs.name!r} is neither geographic "
                           f"nor projected; give the chart in lon/lat or a map projection")
    geographic = bool(crs.is_geographic)
    corners = affine.corners(shape)
    if geographic:
        lon, lat = corners[:, 0], corners[:, 1]
        if not np.all(np.abs(lat) < 90.0):
            raise _chart_error(f"georeference {source}: latitude "
                               f"{lat[np.argmax(np.abs(lat))]:.6g} is out of range (-90, 90)")
        if not np.all((lon >= -180.0) & (lon <= 360.0)):
            raise _chart_error(f"georeference {source}: longitude "
                               f"{lon[np.argmax(np.abs(lon))]:.6g} is out of range")
    # the chart's extent in lon/lat (its own datum) chooses the datum shift to WGS 84
    from pyproj import Transformer

    to_geod = Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True)
    cols, rows = np.meshgrid(np.linspace(-0.5, W - 0.5, 5), np.linspace(-0.5, H - 0.5, 5))
    XY = affine.apply(cols.ravel(), rows.ravel())
    glon, glat = to_geod.transform(XY[:, 0], XY[:, 1])
    glon, glat = np.asarray(glon, float), np.asarray(glat, float)
    if not (np.all(np.isfinite(glon)) and np.all(np.isfinite(glat))):
        raise _chart_error(f"georeference {source}: the chart's corners are outside the area "
                           f"where {crs.name} is defined")
    transformer, note = _to_wgs84(crs, (glon.min(), glat.min(), glon.max(), glat.max()))
    description = transformer.description
    if "ballpark" in description.lower():
        raise _chart_error(
            f"georeference {source}: PROJ knows no datum shift from {crs.datum.name} to WGS 84 "
            f"for this chart's area (only a ballpark one, off by up to hundreds of metres); "
            f"reproject the chart to WGS 84 or install the PROJ grids for it")

    def lonlat_of(col, row):
        XY = affine.apply(col, row)
        lo, la = transformer.transform(XY[..., 0], XY[..., 1])
        return np.stack([np.asarray(lo, float), np.asarray(la, float)], axis=-1)

    east_m, north_m, skew = _ground_pixel_size(lonlat_of, shape)
    lat_c = float(lonlat_of((W - 1) / 2.0, (H - 1) / 2.0)[1])
    rot = _rotation_deg(affine, geographic, lat_c)
    if geographic:
        # a world file fitted to a chart drawn on a tangent plane at its SW corner (as
        # tools/render_charts.py draws them) turns with the meridians by the convergence
        # (d lon sin lat) at the centre: accepted, as before
        lon_c = float(lonlat_of((W - 1) / 2.0, (H - 1) / 2.0)[0])
        lon0 = float(lonlat_of(-0.5, H - 0.5)[0])
        rot = max(0.0, rot - abs(lon_c - lon0) * abs(np.sin(np.radians(lat_c))))
    _check_frame(source, max(rot, skew), east_m, north_m, skew)
    res = 0.5 * (east_m + north_m)
    wkt = crs.to_wkt()
    frame = ChartFrame(affine, shape, res, wkt, transformer.definition, source=source)
    return ChartGeoreference(
        georef=frame, meters_per_pixel=float(res), affine=affine, source=source,
        geographic=geographic, crs_name=crs.name, crs_source=crs_source,
        datum=crs.datum.name if crs.datum is not None else None,
        transformation=description, transformation_accuracy_m=float(transformer.accuracy),
        transformation_note=note, crs_wkt=wkt)


def _check_frame(source, rot_deg, east_m, north_m, skew_deg):
    if not (np.isfinite(east_m) and np.isfinite(north_m) and east_m > 0 and north_m > 0):
        raise _chart_error(f"georeference {source}: pixels are {east_m:.3f} m wide by "
                           f"{north_m:.3f} m high on the ground; the affine cannot be used")
    if rot_deg > ROTATION_TOLERANCE_DEG:
        what = "skewed" if skew_deg >= rot_deg else "rotated"
        raise _chart_error(f"georeference {source}: the chart is {what} {rot_deg:.3f} deg from "
                           f"north-up (at most {ROTATION_TOLERANCE_DEG} deg); resample it "
                           f"north-up")
    if abs(east_m - north_m) > SQUARE_TOLERANCE * max(east_m, north_m):
        raise _chart_error(f"georeference {source}: pixels are {east_m:.3f} m wide by "
                           f"{north_m:.3f} m high on the ground; the planner needs square "
                           f"pixels (resample the chart to a metric grid)")


def read_chart_georeference(image_path, shape) -> ChartGeoreference | None:
    """The georeference of a chart image, or None when it has none.

    The affine: the world file beside the image, else its GeoTIFF tags. The CRS: a .prj
    beside the image (or the world file), else the GeoTIFF's GeoKeys, else from the numbers
    (see :func:`georeference_from_affine`).
    """
    image_path = str(image_path)
    is_tiff = os.path.splitext(image_path)[1].lower() in (".tif", ".tiff")
    tags = _geotiff_tags(image_path) if is_tiff else None
    wf = world_file_for(image_path)
    if wf is not None:
        affine, source = read_world_file(wf), wf
    elif tags:
        affine, source = _affine_from_tags(tags, image_path), f"{image_path} (GeoTIFF tags)"
    else:
        affine = None
    if affine is None:
        return None
    prj = prj_file_for(image_path) or (prj_file_for(wf) if wf is not None else None)
    crs, crs_source, unit_m = None, None, None
    if prj is not None:
        crs, crs_source = read_prj(prj), prj
    elif tags:
        crs, crs_source, unit_m = _crs_from_tags(tags, image_path)
        crs_source = crs_source or None
    return georeference_from_affine(affine, shape, source=source, crs=crs,
                                    crs_source=crs_source, unit_m=unit_m)


def fit_pixel_affine(latlon_centres) -> PixelAffine:
    """Least-squares affine (col, row) -> (lon, lat) through the (H, W, 2) pixel-centre
    lat/lon of a chart (what a world file written for it holds)."""
    ll = np.asarray(latlon_centres, dtype=float)
    H, W = ll.shape[:2]
    rows, cols = np.meshgrid(np.arange(H, dtype=float), np.arange(W, dtype=float), indexing="ij")
    A = np.stack([cols.ravel(), rows.ravel(), np.ones(H * W)], axis=1)
    (a, b, c), *_ = np.linalg.lstsq(A, ll[..., 1].ravel(), rcond=None)
    (d, e, f), *_ = np.linalg.lstsq(A, ll[..., 0].ravel(), rcond=None)
    return PixelAffine(a=float(a), b=float(b), c=float(c), d=float(d), e=float(e), f=float(f))


def format_world_file(affine: PixelAffine) -> str:
    """The six lines of a world file for `affine` (full precision)."""
    return "".join(f"{v!r}\n" for v in (affine.a, affine.d, affine.b, affine.e,
                                         affine.c, affine.f))


# --- writing the georeference of an output raster ------------------------------------------
def world_file_suffix(raster_name: str) -> str:
    """The world-file suffix of a raster: .png -> .pgw, .jpg -> .jgw, .tif -> .tfw
    (first and last letter of the suffix + "w"), else .wld."""
    ext = os.path.splitext(str(raster_name))[1].lower().lstrip(".")
    return f".{ext[0]}{ext[-1]}w" if len(ext) >= 2 else ".wld"


def world_file_outputs(georeference: ChartGeoreference | None, raster_name: str,
                       shape=None) -> dict[str, str]:
    """World file (+ .prj) texts for a raster on the chart's own pixel grid.

    Args:
        georeference: the chart's :class:`ChartGeoreference` (None: nothing to write).
        raster_name: the raster's file name ("occupancy.png").
        shape: the raster's (H, W); when given it must match the chart's.

    Returns:
        {file name: text}: "<stem>.<w>" with the chart's affine, and "<stem>.prj" with the
        chart's CRS as ESRI WKT1 (what GIS tools read beside a world file), or no .prj when
        the CRS is unknown. Empty for an ungeoreferenced chart.
    """
    if georeference is None:
        return {}
    frame = georeference.georef
    if shape is not None and frame is not None and tuple(shape) != frame.shape:
        raise ValueError(f"raster shape {tuple(shape)} is not the chart's {frame.shape}")
    stem = os.path.splitext(os.path.basename(str(raster_name)))[0]
    out = {stem + world_file_suffix(raster_name): format_world_file(georeference.affine)}
    if georeference.crs_wkt is not None:
        from pyproj import CRS

        crs = CRS.from_wkt(georeference.crs_wkt)
        try:
            prj = crs.to_wkt("WKT1_ESRI")
        except Exception:  # noqa: BLE001 - a CRS ESRI WKT1 cannot express: the WKT1 GDAL form
            prj = None
        out[stem + ".prj"] = (prj or crs.to_wkt("WKT1_GDAL")) + "\n"
    return out


def write_world_file(georeference: ChartGeoreference | None, raster_path) -> list[str]:
    """Write :func:`world_file_outputs` beside ``raster_path``; returns the paths written."""
    folder = os.path.dirname(os.path.abspath(str(raster_path)))
    paths = []
    for name, text in world_file_outputs(georeference, os.path.basename(str(raster_path))).items():
        p = os.path.join(folder, name)
        with open(p, "w", encoding="utf-8") as fh:
            fh.write(text)
        paths.append(p)
    return paths
