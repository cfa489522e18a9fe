"""The occupancy grid and the project's one frame.

Frame (used everywhere): NED metres, origin at the chart's south-west corner, x north (up
the image), y east (right), z depth positive down. Pixel (row r, col c) has its centre at
x = (H - r - 0.5) * res, y = (c + 0.5) * res, so the chart covers
x in [0, H * res] and y in [0, W * res].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from maps.georef import Georef

FAR_M = 1.0e7
"""Clearance held by a chart with no land at all (metres)."""


def clearance_field(free: np.ndarray, meters_per_pixel: float) -> np.ndarray:
    """Signed distance to the land/water boundary in metres at every cell centre.

    Positive in water, negative on land. A cell's value is its centre's distance to the
    nearest cell centre of the other kind (``scipy.ndimage.distance_transform_edt``) less
    half a pixel, so bilinear interpolation between a water cell (+res/2) and a land cell
    (-res/2) crosses zero on the boundary between them. An all-water chart holds
    :data:`FAR_M` everywhere (an all-land one ``-FAR_M``), finite so that interpolation and
    the kernels never meet inf.
    """
    free = np.asarray(free, dtype=bool)
    res = float(meters_per_pixel)
    if free.all():
        return np.full(free.shape, FAR_M)
    if not free.any():
        return np.full(free.shape, -FAR_M)
    to_land = ndimage.distance_transform_edt(free)  # 0 on land
    to_water = ndimage.distance_transform_edt(~free)  # 0 in water
    return np.where(free, (to_land - 0.5) * res, -(to_water - 0.5) * res)


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """Where the vehicle may go.

    Attributes:
        free: (H, W) bool, True where the vehicle may go (water). Row 0 is the north edge.
        meters_per_pixel: cell size in metres (> 0).
        georef: optional lat/lon georeference of the chart.
        clearance_m: (H, W) signed distance to land in metres (see :func:`clearance_field`).
    """

    free: np.ndarray
    meters_per_pixel: float = 10.0
    georef: Georef | None = None
    clearance_m: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self):
        free = np.ascontiguousarray(np.asarray(self.free, dtype=bool))
        if free.ndim != 2 or min(free.shape) < 1:
            raise ValueError(f"free mask must be a non-empty 2-D array, got shape {free.shape}")
        if not (np.isfinite(self.meters_per_pixel) and self.meters_per_pixel > 0):
            raise ValueError(f"meters_per_pixel must be > 0, got {self.meters_per_pixel}")
        free.setflags(write=False)
        object.__setattr__(self, "free", free)
        object.__setattr__(self, "meters_per_pixel", float(self.meters_per_pixel))
        if self.clearance_m is None:
            clr = clearance_field(free, self.meters_per_pixel)
        else:
            clr = np.asarray(self.clearance_m, dtype=float)
            if clr.shape != free.shape:
                raise ValueError(f"clearance_m shape {clr.shape} != free shape {free.shape}")
        clr = np.ascontiguousarray(clr)
        clr.setflags(write=False)
        object.__setattr__(self, "clearance_m", clr)

    # --- shape and extent -------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape  # type: ignore[return-value]

    @property
    def extent_m(self) -> tuple[float, float]:
        """(x_max, y_max): the chart covers x in [0, x_max] (north), y in [0, y_max] (east)."""
        H, W = self.shape
        return H * self.meters_per_pixel, W * self.meters_per_pixel

    @property
    def water_fraction(self) -> float:
        return float(self.free.mean())

    # --- frame conversions ------------------------------------------------------------
    def rc_to_xy(self, rc) -> np.ndarray:
        """Cell (row, col) indices, shape (..., 2), to the NED (x, y) of their centres."""
        rc = np.asarray(rc, dtype=float)
        H = self.shape[0]
        res = self.meters_per_pixel
        return np.stack([(H - rc[..., 0] - 0.5) * res, (rc[..., 1] + 0.5) * res], axis=-1)

    def xy_to_rc(self, xy) -> np.ndarray:
        """NED (x, y), shape (..., 2), to the integer (row, col) of the cell holding it.

        Points outside the chart give indices outside [0, H) x [0, W); see :meth:`contains`.
        """
        xy = np.asarray(xy, dtype=float)
        H = self.shape[0]
        res = self.meters_per_pixel
        r = np.floor(H - xy[..., 0] / res).astype(np.int64)
        c = np.floor(xy[..., 1] / res).astype(np.int64)
        return np.stack([r, c], axis=-1)

    def contains(self, xy) -> np.ndarray:
        """True where (x, y) lies on the chart (closed extent)."""
        xy = np.asarray(xy, dtype=float)
        xm, ym = self.extent_m
        return (xy[..., 0] >= 0) & (xy[..., 0] <= xm) & (xy[..., 1] >= 0) & (xy[..., 1] <= ym)

    def is_free(self, xy) -> np.ndarray:
        """True where (x, y) is on the chart and in a water cell (nearest-cell lookup)."""
        xy = np.asarray(xy, dtype=float)
        rc = self.xy_to_rc(xy)
        H, W = self.shape
        r = np.clip(rc[..., 0], 0, H - 1)
        c = np.clip(rc[..., 1], 0, W - 1)
        return self.contains(xy) & self.free[r, c]

    def clearance_at(self, xy) -> np.ndarray:
        """Bilinear interpolation of :attr:`clearance_m` at (x, y), shape (..., 2) -> (...).

        Cell centres are the nodes; outside the outermost centres the edge value is held
        (clamped).
        """
        xy = np.asarray(xy, dtype=float)
        H, W = self.shape
        res = self.meters_per_pixel
        # continuous index along x (north, ascending) and y (east)
        fi = np.clip(xy[..., 0] / res - 0.5, 0.0, H - 1.0)
        fj = np.clip(xy[..., 1] / res - 0.5, 0.0, W - 1.0)
        i0 = np.minimum(np.floor(fi).astype(np.int64), max(H - 2, 0))
        j0 = np.minimum(np.floor(fj).astype(np.int64), max(W - 2, 0))
        i1 = np.minimum(i0 + 1, H - 1)
        j1 = np.minimum(j0 + 1, W - 1)
        ti, tj = fi - i0, fj - j0
        f = self.clearance_north_up
        return ((1 - ti) * (1 - tj) * f[i0, j0] + (1 - ti) * tj * f[i0, j1]
                + ti * (1 - tj) * f[i1, j0] + ti * tj * f[i1, j1])

    @property
    def clearance_north_up(self) -> np.ndarray:
        """:attr:`clearance_m` with row index i ascending north: value at x_i = (i + 0.5) res."""
        return self.clearance_m[::-1]

    # --- georeference -----------------------------------------------------------------
    def xy_to_latlon(self, xy) -> np.ndarray:
        """NED (x, y) -> (lat, lon) in degrees. Needs a georeferenced chart."""
        if self.georef is None:
            raise ValueError("chart is not georeferenced (no world file or GeoTIFF tags)")
        return self.georef.xy_to_latlon(xy)

    def latlon_to_xy(self, latlon) -> np.ndarray:
        """(lat, lon) in degrees -> NED (x, y). Needs a georeferenced chart."""
        if self.georef is None:
            raise ValueError("chart is not georeferenced (no world file or GeoTIFF tags)")
        return self.georef.latlon_to_xy(latlon)
