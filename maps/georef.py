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
