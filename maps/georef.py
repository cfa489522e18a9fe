"""Latitude/longitude of the chart frame: a local tangent plane at the chart's SW corner.

NED (x north, y east) metres from the origin (the chart's south-west corner) are mapped to
WGS-84 latitude/longitude through the exact east-north-up tangent plane at the origin
(geodetic -> ECEF -> ENU, heights dropped). Horizontal error against the ellipsoid is far
below 1 m over 10 km.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    """Georeference of the chart frame.

    Attributes:
        lat0_deg, lon0_deg: WGS-84 latitude and longitude of the frame origin (the chart's
            south-west corner, x = y = 0).
        source: where it came from (a world file's path, "geotiff", ...), for reports.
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
# centres (col, row) to map coordinates (lon, lat) or projected metres:
#     X = a * col + b * row + c,      Y = d * col + e * row + f
# (the world file's six lines are a, d, b, e, c, f). The chart frame is metric (square pixels
# of `meters_per_pixel`, x north), so a geographic affine is turned into a Georef at the SW
# corner plus the ground size of its pixels; a projected one (metres in an unknown CRS) gives
# the scale only: the chart then has no lat/lon (the CRS is not guessed).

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
"""Largest rotation of the chart's columns from true north accepted (north-up charts only)."""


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

    def is_geographic(self, shape) -> bool:
        """True when the map coordinates over the whole chart look like lon/lat degrees."""
        H, W = shape
        corners = self.apply([-0.5, W - 0.5, -0.5, W - 0.5], [-0.5, -0.5, H - 0.5, H - 0.5])
        small = max(abs(self.a), abs(self.b), abs(self.d), abs(self.e)) < 1.0
        return bool(small and np.all(np.abs(corners[:, 0]) <= 180.0)
                    and np.all(np.abs(corners[:, 1]) < 90.0))


@dataclass(frozen=True)
class ChartGeoreference:
    """What a chart's georeference says about the chart frame.

    Attributes:
        georef: the tangent plane at the SW corner, or None when the affine is not in
            lat/lon degrees (projected metres of an unknown CRS).
        meters_per_pixel: the ground size of a pixel (square within SQUARE_TOLERANCE).
        affine: the affine read from the file, pixel centres -> (lon, lat) or (X, Y) metres.
        source: the world file's path or "<image> (GeoTIFF tags)".
        geographic: whether the affine is in degrees.
    """

    georef: Georef | None
    meters_per_pixel: float
    affine: PixelAffine
    source: str
    geographic: bool


def read_world_file(path) -> PixelAffine:
    """Read the six numbers of a world file (a, d, b, e, c, f, one per line)."""
    from maps.errors import ChartError

    path = str(path)
    try:
        with open(path, encoding="utf-8", errors="strict") as fh:
            lines = [ln.strip() for ln in fh.read().splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise ChartError(f"world file {path}: cannot read it ({exc})") from None
    if len(lines) != 6:
        raise ChartError(f"world file {path}: expected 6 numbers (one per line), "
                         f"got {len(lines)} lines")
    try:
        a, d, b, e, c, f = (float(v) for v in lines)
    except ValueError:
        raise ChartError(f"world file {path}: lines must be numbers, got {lines}") from None
    vals = np.array([a, d, b, e, c, f])
    if not np.all(np.isfinite(vals)) or a * e - b * d == 0.0:
        raise ChartError(f"world file {path}: the affine {vals.tolist()} is not invertible")
    return PixelAffine(a=a, b=b, c=c, d=d, e=e, f=f)


def world_file_for(image_path) -> str | None:
    """The world file beside `image_path` (same stem, matching suffix, any case), or None."""
    import os

    image_path = str(image_path)
    stem, ext = os.path.splitext(image_path)
    wanted = WORLD_FILE_SUFFIXES.get(ext.lower(), ()) + (".wld",)
    folder = os.path.dirname(image_path) or "."
    base = os.path.basename(stem)
    try:
        names = sorted(os.listdir(folder))
    except OSError:
        return None
    for suffix in wanted:
        for name in names:
            s, e = os.path.splitext(name)
            if s == base and e.lower() == suffix:
                return os.path.join(folder, name)
    return None


def read_geotiff_affine(path) -> PixelAffine | None:
    """The pixel-centre affine from GeoTIFF tags (ModelTransformation, or ModelPixelScale +
    ModelTiepoint), read with Pillow; None when the file has no such tags."""
    from PIL import Image

    from maps.errors import ChartError

    try:
        with Image.open(str(path)) as im:
            tags = dict(getattr(im, "tag_v2", {}) or {})
    except Exception:  # noqa: BLE001 - not a TIFF Pillow can parse: no GeoTIFF tags
        return None
    keys = tags.get(34735)
    pixel_is_point = False
    if keys is not None:
        keys = list(keys)
        for i in range(4, len(keys) - 3, 4):
            if keys[i] == 1025 and keys[i + 1] == 0:  # GTRasterTypeGeoKey
                pixel_is_point = keys[i + 3] == 2
    # raster coordinates (i, j): PixelIsArea puts (0, 0) at the outer corner of the first
    # pixel, so the centre of pixel (col, row) is (col + 0.5, row + 0.5)
    off = 0.0 if pixel_is_point else 0.5
    if 34264 in tags:  # ModelTransformationTag, 4x4 row-major
        m = [float(v) for v in tags[34264]]
        if len(m) != 16:
            raise ChartError(f"GeoTIFF {path}: ModelTransformation has {len(m)} values, not 16")
        a, b, c = m[0], m[1], m[3] + off * (m[0] + m[1])
        d, e, f = m[4], m[5], m[7] + off * (m[4] + m[5])
        return PixelAffine(a=a, b=b, c=c, d=d, e=e, f=f)
    if 33550 in tags and 33922 in tags:
        sx, sy = float(tags[33550][0]), float(tags[33550][1])
        tp = [float(v) for v in tags[33922]]
        if len(tp) < 6 or sx <= 0 or sy <= 0:
            raise ChartError(f"GeoTIFF {path}: ModelPixelScale {tuple(tags[33550])} / "
                             f"ModelTiepoint {tuple(tp)} cannot be used")
        i, j, x, y = tp[0], tp[1], tp[3], tp[4]
        return PixelAffine(a=sx, b=0.0, c=x + (off - i) * sx,
                           d=0.0, e=-sy, f=y - (off - j) * sy)
    return None


def georeference_from_affine(affine: PixelAffine, shape, source: str = "") -> ChartGeoreference:
    """Turn a pixel-centre affine into the chart frame's georeference.

    Geographic (degrees): the Georef is the tangent plane at the outer SW corner of the
    chart (pixel (H-1, 0)'s corner), and the ground pixel size is measured in that plane
    along the chart's west and south edges. Raises ChartError when the pixels are not
    square on the ground or the chart is not north-up (the planner's frame needs both).
    Projected (metres): the scale only, no Georef.
    """
    from maps.errors import ChartError

    H, W = shape
    if affine.is_geographic(shape):
        lon0, lat0 = affine.apply(-0.5, H - 0.5)
        geo = Georef(lat0_deg=float(lat0), lon0_deg=float(lon0), source=source)
        # the chart's corners in the tangent plane
        ll = affine.apply([W - 0.5, -0.5], [H - 0.5, -0.5])  # SE, NW corners (lon, lat)
        xy = geo.latlon_to_xy(ll[:, ::-1])
        se, nw = xy[0], xy[1]
        east_m, north_m = np.hypot(*se) / W, np.hypot(*nw) / H
        # rotation of the affine itself, in metres at the chart's centre (a parallel is
        # not straight in the SW tangent plane, so the corners would show a false one)
        lat_c = np.radians(affine.apply((W - 1) / 2, (H - 1) / 2)[1])
        n_rad = _A / np.sqrt(1.0 - _E2 * np.sin(lat_c) ** 2)
        m_rad = n_rad * (1.0 - _E2) / (1.0 - _E2 * np.sin(lat_c) ** 2)
        k_e, k_n = np.radians(1.0) * n_rad * np.cos(lat_c), np.radians(1.0) * m_rad
        rot_deg = max(abs(np.degrees(np.arctan2(affine.d * k_n, affine.a * k_e))),
                      abs(np.degrees(np.arctan2(affine.b * k_e, -affine.e * k_n))))
        # the frame's north is the SW corner's meridian; at the centre the meridians have
        # turned by the convergence (d lon sin lat), which a fitted affine takes in
        lon_c = affine.apply((W - 1) / 2, (H - 1) / 2)[0]
        rot_deg = max(0.0, rot_deg - abs(lon_c - lon0) * abs(np.sin(lat_c)))
    else:
        geo = None
        east_m = float(np.hypot(affine.a, affine.d))
        north_m = float(np.hypot(affine.b, affine.e))
        rot_deg = max(abs(np.degrees(np.arctan2(affine.d, affine.a))),
                      abs(np.degrees(np.arctan2(affine.b, -affine.e))))
    if rot_deg > ROTATION_TOLERANCE_DEG:
        raise ChartError(f"georeference {source}: the chart is rotated {rot_deg:.3f} deg from "
                         f"north-up (at most {ROTATION_TOLERANCE_DEG} deg); resample it north-up")
    if abs(east_m - north_m) > SQUARE_TOLERANCE * max(east_m, north_m):
        raise ChartError(f"georeference {source}: pixels are {east_m:.3f} m wide by "
                         f"{north_m:.3f} m high on the ground; the planner needs square "
                         f"pixels (resample the chart to a metric grid)")
    res = 0.5 * (east_m + north_m)
    return ChartGeoreference(georef=geo, meters_per_pixel=float(res), affine=affine,
                             source=source, geographic=geo is not None)


def read_chart_georeference(image_path, shape) -> ChartGeoreference | None:
    """The georeference of a chart image: its world file, else its GeoTIFF tags, else None."""
    import os

    wf = world_file_for(image_path)
    if wf is not None:
        return georeference_from_affine(read_world_file(wf), shape, source=wf)
    if os.path.splitext(str(image_path))[1].lower() in (".tif", ".tiff"):
        aff = read_geotiff_affine(image_path)
        if aff is not None:
            return georeference_from_affine(aff, shape, source=f"{image_path} (GeoTIFF tags)")
    return None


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
