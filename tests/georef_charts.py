"""Georeferenced test charts made at test time (shared by test_georef.py and test_exports.py).

* the bundled chart with its WGS-84 world file (``maps/charts/benoits_cove.png`` + ``.pgw``);
* the same pixels as a GeoTIFF in UTM zone 21N (EPSG:32621, ``ProjectedCSTypeGeoKey``),
  10 m pixels, its SW corner at the UTM position of the bundled chart's.
"""

from __future__ import annotations

import os

import numpy as np
from PIL import Image, TiffImagePlugin

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BUNDLED = os.path.join(ROOT, "maps", "charts", "benoits_cove.png")
SW_LATLON = (49.0283, -58.1441)  # near the bundled chart's SW corner (Humber Arm, NL)


def utm_sw_corner(epsg: int = 32621) -> tuple[float, float]:
    """(easting, northing), whole metres, of SW_LATLON in the given UTM CRS."""
    from pyproj import Transformer

    e, n = Transformer.from_crs(4326, epsg, always_xy=True).transform(SW_LATLON[1], SW_LATLON[0])
    return float(round(e)), float(round(n))


def write_geotiff(path, rgb, *, pixel_m: float, west: float, north: float, epsg: int | None,
                  model: int = 1, extra_keys=()) -> str:
    """Write `rgb` as a GeoTIFF: ModelPixelScale + ModelTiepoint (raster (0, 0), the outer
    NW corner, at (west, north)), PixelIsArea, and GeoKeys naming `epsg` (projected when
    model == 1, geographic when 2; no CRS key when epsg is None)."""
    ifd = TiffImagePlugin.ImageFileDirectory_v2()
    ifd[33550] = (float(pixel_m), float(pixel_m), 0.0)
    ifd.tagtype[33550] = 12
    ifd[33922] = (0.0, 0.0, 0.0, float(west), float(north), 0.0)
    ifd.tagtype[33922] = 12
    keys = [(1024, 0, 1, model), (1025, 0, 1, 1)]
    if epsg is not None:
        keys.append((3072 if model == 1 else 2048, 0, 1, int(epsg)))
    keys += list(extra_keys)
    flat = [1, 1, 0, len(keys)] + [v for k in sorted(keys) for v in k]
    ifd[34735] = tuple(flat)
    ifd.tagtype[34735] = 3
    Image.fromarray(np.asarray(rgb, np.uint8)).save(str(path), tiffinfo=ifd)
    return str(path)


def bundled_rgb() -> np.ndarray:
    return np.asarray(Image.open(BUNDLED).convert("RGB"))


def write_utm_chart(folder, name: str = "utm_chart.tif", epsg: int = 32621,
                    pixel_m: float = 10.0) -> str:
    """The bundled chart's pixels as a UTM GeoTIFF in `folder`; returns its path."""
    rgb = bundled_rgb()
    e0, n0 = utm_sw_corner(epsg)
    H = rgb.shape[0]
    return write_geotiff(os.path.join(str(folder), name), rgb, pixel_m=pixel_m, west=e0,
                         north=n0 + H * pixel_m, epsg=epsg)
