"""Render the bundled chart and the test charts from real shorelines (GSHHG).

For every chart: a metric grid of pixel centres in the tangent plane at the chart's SW corner
(the project's frame, ``maps.georef.Georef``), the GSHHG land mask of roaring-landmask at
those points (the truth), then one or two looks drawn from it:

* "chart": a printed nautical chart: buff land, blue water shaded by distance from shore with
  depth contours, grid lines with labels, soundings, a coastline stroke, place names, a
  compass rose, a neat line (PNG, lossless).
* "imagery": textured noisy water and land, soft edges, a sandy rim, heavy JPEG compression.

Every image is written with its world file (pixel-centre lon/lat, least-squares affine) and,
for test charts, the truth mask (PNG, 255 water, 0 land). The truth is the GSHHG raster at
the chart's resolution with features narrower than 3 px merged into their surroundings
(what the issue asks the cleaning to keep: islands and channels 3 px wide or more).

This is the only module that imports roaring_landmask (``pip install roaring-landmask``,
the ``charts`` extra). Usage::

    python tools/render_charts.py                  # everything
    python tools/render_charts.py --only hatteras  # one chart
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from maps.georef import Georef, fit_pixel_affine, format_world_file  # noqa: E402

BUNDLED_DIR = os.path.join(ROOT, "maps", "charts")
TEST_DIR = os.path.join(ROOT, "tests", "data", "charts")


@dataclass(frozen=True)
class ChartSpec:
    """One chart: centre (lat, lon), size in pixels, metres per pixel, looks, labels."""

    name: str
    lat_c_deg: float
    lon_c_deg: float
    height_px: int
    width_px: int
    meters_per_pixel: float
    looks: tuple[str, ...]
    bundled: bool = False
    labels: tuple[str, ...] = field(default=())
    character: str = ""
    out_subdir: str = ""  # folder under the repository root for every file (default: above)


CHARTS = (
    ChartSpec("benoits_cove", 49.0395, -58.127, 250, 250, 10.0, ("chart",), bundled=True,
              labels=("Humber Arm", "BENOIT'S COVE", "Bay of Islands", "Frenchman's Cove"),
              character="the paper's area: Humber Arm off Benoit's Cove, Newfoundland"),
    ChartSpec("naeroyfjord", 60.965, 7.04, 400, 400, 20.0, ("chart", "imagery"),
              labels=("Aurlandsfjorden", "NAEROYFJORDEN", "Sognefjord"),
              character="fjord: junction of two narrow fjord arms, Norway"),
    ChartSpec("stockholm", 59.40, 18.70, 400, 400, 15.0, ("chart", "imagery"),
              labels=("Stockholms skargard", "Ljusterofjarden", "Husaro"),
              character="archipelago: many small islands, Sweden"),
    ChartSpec("hatteras", 35.30, -75.52, 300, 260, 25.0, ("chart", "imagery"),
              labels=("ATLANTIC OCEAN", "Pamlico Sound", "Hatteras Island"),
              character="smooth open coast: a barrier island between ocean and sound, USA"),
    ChartSpec("bedford_basin", 44.705, -63.645, 320, 320, 20.0, ("chart", "imagery"),
              labels=("BEDFORD BASIN", "The Narrows", "Halifax"),
              character="bay: an almost closed basin with a narrow entrance, Canada"),
    ChartSpec("landes", 44.10, -1.30, 200, 300, 30.0, ("chart", "imagery"),
              labels=("Golfe de Gascogne", "Landes"),
              character="straight sandy open coast, France"),
)

# Bench charts of issue 10 (tools/bench_scale.py, tools/lattice_optimum.py): archipelagos at
# 10 m/px, 500 / 1000 / 2000 px, printed-chart look only, written to tests/data/scale/.
SCALE_DIR = os.path.join("tests", "data", "scale")
CHARTS += (
    ChartSpec("portland_500", 43.66, -70.20, 500, 500, 10.0, ("chart",),
              labels=("Casco Bay", "PORTLAND", "House I.", "Cushing I.", "Peaks I."),
              character="archipelago: Portland Harbor islands, Maine, USA",
              out_subdir=SCALE_DIR),
    ChartSpec("casco_1000", 43.73, -70.05, 1000, 1000, 10.0, ("chart",),
              labels=("CASCO BAY", "Long I.", "Chebeague I.", "Cliff I.", "Great Diamond I.",
                      "Hussey Sound", "Luckse Sound"),
              character="archipelago: long parallel islands of Casco Bay, Maine, USA",
              out_subdir=SCALE_DIR),
    ChartSpec("stockholm_2000", 59.45, 18.75, 2000, 2000, 10.0, ("chart",),
              labels=("STOCKHOLMS SKARGARD", "Ljustero", "Varmdo", "Vaxholm", "Resaro",
                      "Husaro", "Kanholmsfjarden", "Tralhavet", "Saxarfjarden", "Ingmarso",
                      "Kalvholmen", "Svartsofjarden"),
              character="archipelago: the inner and middle Stockholm skerries, Sweden",
              out_subdir=SCALE_DIR),
)


# --- geometry ---------------------------------------------------------------------------
def chart_georef(spec: ChartSpec) -> Georef:
    """Tangent plane at the SW corner of a chart centred on (lat_c, lon_c)."""
    centre = Georef(spec.lat_c_deg, spec.lon_c_deg)
    H, W, res = spec.height_px, spec.width_px, spec.meters_per_pixel
    lat0, lon0 = centre.xy_to_latlon(np.array([-0.5 * H * res, -0.5 * W * res]))
    return Georef(float(lat0), float(lon0), source=spec.name)


def pixel_latlon(spec: ChartSpec, georef: Georef) -> np.ndarray:
    """(H, W, 2) lat/lon of the pixel centres, x = (H - r - 0.5) res, y = (c + 0.5) res."""
    H, W, res = spec.height_px, spec.width_px, spec.meters_per_pixel
    r, c = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    xy = np.stack([(H - r - 0.5) * res, (c + 0.5) * res], axis=-1)
    return georef.xy_to_latlon(xy)


_LANDMASK = {}


def gshhg_land(latlon: np.ndarray) -> np.ndarray:
    """GSHHG land (True) at (..., 2) lat/lon points (roaring-landmask)."""
    if "mask" not in _LANDMASK:
        import roaring_landmask

        _LANDMASK["mask"] = roaring_landmask.RoaringLandmask.new()
    lat = np.ascontiguousarray(latlon[..., 0].ravel(), dtype=np.float64)
    lon = np.ascontiguousarray(latlon[..., 1].ravel(), dtype=np.float64)
    return np.asarray(_LANDMASK["mask"].contains_many(lon, lat), dtype=bool).reshape(
        latlon.shape[:-1])


def regularize(water: np.ndarray, min_feature_px: int = 3) -> np.ndarray:
    """Merge land and water features narrower than min_feature_px into their surroundings:
    open the water, then open the land (a square structuring element; outside the chart
    counts as the other kind, so a sliver along the edge goes too), then drop components
    without a full square; repeated until nothing changes."""
    from maps.chart import drop_narrow_components

    k = np.ones((min_feature_px, min_feature_px), np.uint8)
    w = water.astype(np.uint8)

    def opened(m):
        e = cv2.erode(m, k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        return cv2.dilate(e, k, borderType=cv2.BORDER_CONSTANT, borderValue=0)

    for _ in range(5):
        prev = w.copy()
        w = opened(w)
        w = 1 - opened(1 - w)
        land = drop_narrow_components(w == 0, connectivity=8, min_feature_px=min_feature_px)
        w = drop_narrow_components(~land, connectivity=4,
                                   min_feature_px=min_feature_px).astype(np.uint8)
        if np.array_equal(w, prev):
            break
    return w.astype(bool)


# --- drawing helpers --------------------------------------------------------------------
def fbm(shape, rng: np.random.Generator, octaves=(64, 24, 8), weights=(1.0, 0.5, 0.25)):
    """Smooth noise in about [-1, 1]: random grids of several cell sizes, cubic-upsampled."""
    H, W = shape
    out = np.zeros(shape, np.float32)
    for cell, wgt in zip(octaves, weights):
        g = rng.standard_normal((H // cell + 3, W // cell + 3)).astype(np.float32)
        up = cv2.resize(g, ((W // cell + 3) * cell, (H // cell + 3) * cell),
                        interpolation=cv2.INTER_CUBIC)
        out += wgt * up[cell:cell + H, cell:cell + W]
    return out / (np.abs(out).max() + 1e-6)


def _put_text(img, text, org, scale, color, rng, italic=False, font=cv2.FONT_HERSHEY_SIMPLEX):
    f = font | (cv2.FONT_ITALIC if italic else 0)
    cv2.putText(img, text, (int(org[0]), int(org[1])), f, scale, color, 1, cv2.LINE_AA)


def _free_spot(ok: np.ndarray, rng, size=(10, 40), tries=200):
    """A (row, col) top-left where a size=(h, w) box lies inside `ok`, or None."""
    H, W = ok.shape
    h, w = size
    if H <= h + 2 or W <= w + 2:
        return None
    integ = cv2.integral(ok.astype(np.uint8))
    for _ in range(tries):
        r = int(rng.integers(1, H - h - 1))
        c = int(rng.integers(1, W - w - 1))
        s = integ[r + h, c + w] - integ[r, c + w] - integ[r + h, c] + integ[r, c]
        if s == h * w:
            return r, c
    return None


# --- the "chart" look -------------------------------------------------------------------
def draw_chart(water: np.ndarray, rng: np.random.Generator, *, labels=(),
               meters_per_pixel=10.0, grid_every_px=60, n_soundings=None) -> np.ndarray:
    """A printed nautical chart drawn from a water mask: (H, W, 3) uint8 RGB."""
    H, W = water.shape
    d_w = ndimage.distance_transform_edt(water)  # px to land, in water
    d_l = ndimage.distance_transform_edt(~water)
    img = np.zeros((H, W, 3), np.float32)
    # land: buff, a little darker inland (hill shading)
    land_a = np.array([242, 228, 182], np.float32)
    land_b = np.array([228, 208, 158], np.float32)
    inland = np.clip((d_l - 6) / 25, 0, 1)[..., None]
    img[:] = land_a * (1 - inland) + land_b * inland
    # water: depth bands by distance from shore (shallow darker blue, deep pale)
    bands = [(0, 5, (160, 202, 236)), (5, 12, (182, 216, 242)), (12, 25, (204, 228, 248)),
             (25, 1e9, (224, 238, 252))]
    for lo, hi, col in bands:
        sel = water & (d_w > lo) & (d_w <= hi)
        img[sel] = col
    # depth contours (1 px, mid blue) at the band edges
    for edge in (5, 12, 25):
        cont = water & (np.abs(d_w - edge) < 0.5)
        img[cont] = (118, 160, 206)
    img = np.clip(img, 0, 255).astype(np.uint8)
    # grid lines and their labels
    grey = (80, 80, 80)
    for r in range(grid_every_px // 2, H, grid_every_px):
        img[r, :] = grey
        _put_text(img, f"{r:03d}'", (3, r - 3), 0.3, (40, 40, 40), rng)
    for c in range(grid_every_px // 2, W, grid_every_px):
        img[:, c] = grey
        _put_text(img, f"{c:03d}'", (c + 3, 10), 0.3, (40, 40, 40), rng)
    used = np.zeros((H, W), bool)  # boxes already drawn in: text never overlaps

    def take(ok, size, tries):
        spot = _free_spot(ok & ~used, rng, size=size, tries=tries)
        if spot is not None:
            used[spot[0]:spot[0] + size[0], spot[1]:spot[1] + size[1]] = True
        return spot

    # compass rose (thin magenta) where there is room in water
    spot = take(d_w > 4, (56, 56), 200)
    if spot is not None:
        cy, cx = spot[0] + 28, spot[1] + 28
        mag = (170, 50, 150)
        cv2.circle(img, (cx, cy), 24, mag, 1, cv2.LINE_AA)
        cv2.circle(img, (cx, cy), 18, mag, 1, cv2.LINE_AA)
        for k in range(16):
            a = k * np.pi / 8
            r0 = 14 if k % 2 else 4
            cv2.line(img, (int(cx + r0 * np.sin(a)), int(cy - r0 * np.cos(a))),
                     (int(cx + 24 * np.sin(a)), int(cy - 24 * np.cos(a))), mag, 1, cv2.LINE_AA)
        _put_text(img, "N", (cx - 3, cy - 27), 0.3, mag, rng)
    # soundings: depths in metres, in water away from the shore
    n_s = n_soundings if n_soundings is not None else max(6, H * W // 2500)
    for _ in range(n_s):
        spot = take(d_w > 3, (9, 14), 30)
        if spot is None:
            break
        r, c = spot
        depth = int(round(2 + 0.6 * d_w[r + 4, c + 7] * meters_per_pixel ** 0.5
                          + rng.uniform(0, 3)))
        _put_text(img, str(depth), (c, r + 8), 0.3, (35, 35, 60), rng,
                  font=cv2.FONT_HERSHEY_PLAIN if rng.random() < 0.5 else cv2.FONT_HERSHEY_SIMPLEX)
    # place names, on water or land
    for name in labels:
        w_px = int(6.5 * len(name)) + 4
        ok = (d_w > 2) if rng.random() < 0.7 else (d_l > 2)
        spot = take(ok, (12, w_px), 60)
        if spot is None:
            continue
        r, c = spot
        _put_text(img, name, (c + 2, r + 10), 0.35, (30, 30, 30), rng, italic=name != name.upper())
    # coastline stroke: the pixels on both sides of the land/water boundary (2 px, centred)
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    w8 = water.astype(np.uint8)
    near_w = cv2.dilate(w8, cross, borderType=cv2.BORDER_REPLICATE).astype(bool)
    near_l = cv2.dilate(1 - w8, cross, borderType=cv2.BORDER_REPLICATE).astype(bool)
    stroke = (water & near_l) | (~water & near_w)
    img[stroke] = (55, 50, 45)
    # neat line
    img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = (20, 20, 20)
    return img


# --- the "imagery" look -----------------------------------------------------------------
def draw_imagery(water: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Aerial/satellite-like imagery: (H, W, 3) uint8 RGB (before JPEG compression)."""
    H, W = water.shape
    d_w = ndimage.distance_transform_edt(water).astype(np.float32)
    d_l = ndimage.distance_transform_edt(~water).astype(np.float32)
    t1, t2, t3 = fbm((H, W), rng), fbm((H, W), rng, (32, 12, 4)), fbm((H, W), rng, (48, 6, 3))
    # water: deep blue, turquoise in the shallows, wave texture
    deep = np.array([22, 58, 96], np.float32)
    shallow = np.array([58, 128, 146], np.float32)
    s = np.exp(-d_w / 5.0)[..., None]
    wcol = deep * (1 - s) + shallow * s + 14 * t2[..., None] * np.array([0.6, 0.9, 1.0])
    # land: forest, fields, rock
    forest = np.array([52, 80, 44], np.float32)
    field_ = np.array([112, 118, 70], np.float32)
    rock = np.array([128, 116, 96], np.float32)
    m1 = np.clip(0.5 + t1, 0, 1)[..., None]
    m2 = np.clip(t3 * 2 - 0.6, 0, 1)[..., None]
    lcol = forest * (1 - m1) + field_ * m1
    lcol = lcol * (1 - m2) + rock * m2
    sand = np.array([186, 176, 138], np.float32)
    rim = np.clip(1.8 - d_l, 0, 1)[..., None] * (0.6 + 0.4 * np.clip(t2, 0, 1)[..., None])
    lcol = lcol * (1 - rim) + sand * rim
    # soft edges: blend across the shore
    alpha = cv2.GaussianBlur(water.astype(np.float32), (0, 0), 1.0)[..., None]
    img = alpha * wcol + (1 - alpha) * lcol
    img += rng.normal(0.0, 7.0, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def jpeg_roundtrip(rgb: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


# --- output -----------------------------------------------------------------------------
def render(spec: ChartSpec, seed: int, *, quiet=False) -> list[str]:
    """Render one chart's files; returns the paths written."""
    georef = chart_georef(spec)
    ll = pixel_latlon(spec, georef)
    raw_water = ~gshhg_land(ll)
    water = regularize(raw_water)
    affine = fit_pixel_affine(ll)
    out_dir = BUNDLED_DIR if spec.bundled else TEST_DIR
    if spec.out_subdir:
        out_dir = os.path.join(ROOT, spec.out_subdir)
    os.makedirs(out_dir, exist_ok=True)
    written = []
    # one generator per chart, from the seed and the chart's name (stable across runs)
    rng = np.random.default_rng([seed, *spec.name.encode()])
    for look in spec.looks:
        if look == "chart":
            rgb = draw_chart(water, rng, labels=spec.labels,
                             meters_per_pixel=spec.meters_per_pixel)
            base = spec.name if spec.bundled else f"{spec.name}_chart"
            img_path = os.path.join(out_dir, base + ".png")
            cv2.imwrite(img_path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_PNG_COMPRESSION, 9])
            wf = os.path.join(out_dir, base + ".pgw")
        elif look == "imagery":
            rgb = draw_imagery(water, rng)
            base = spec.name if spec.bundled else f"{spec.name}_imagery"
            img_path = os.path.join(out_dir, base + ".jpg")
            with open(img_path, "wb") as fh:
                fh.write(jpeg_roundtrip(rgb, int(rng.integers(15, 26))))
            wf = os.path.join(out_dir, base + ".jgw")
        else:
            raise ValueError(f"unknown look {look!r}")
        with open(wf, "w") as fh:
            fh.write(format_world_file(affine))
        written += [img_path, wf]
    truth_dir = os.path.join(ROOT, spec.out_subdir) if spec.out_subdir else TEST_DIR
    os.makedirs(truth_dir, exist_ok=True)
    truth_path = os.path.join(truth_dir, f"{spec.name}_truth.png")
    cv2.imwrite(truth_path, np.where(water, 255, 0).astype(np.uint8),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])
    written.append(truth_path)
    if not quiet:
        changed = int((water != raw_water).sum())
        print(f"{spec.name}: {spec.height_px}x{spec.width_px} px at {spec.meters_per_pixel:g} "
              f"m/px, water {water.mean():.1%}, SW corner ({georef.lat0_deg:.5f}, "
              f"{georef.lon0_deg:.5f}), {changed} px regularized; {spec.character}")
    return written


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", action="append", metavar="NAME",
                   help=f"render only this chart (repeatable): {', '.join(s.name for s in CHARTS)}")
    p.add_argument("--seed", type=int, default=0, help="drawing seed (default 0)")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    names = {s.name for s in CHARTS}
    for n in args.only or ():
        if n not in names:
            print(f"error: unknown chart {n!r} (choose from {', '.join(sorted(names))})",
                  file=sys.stderr)
            return 2
    for spec in CHARTS:
        if args.only and spec.name not in args.only:
            continue
        render(spec, args.seed, quiet=args.quiet)
    return 0


# --- appended for issue 11 (chart -> grid never gives land to the water) ---------------
# Coasts the chart stage was never tuned on, and an "islets" variant of each that keeps
# every GSHHG land pixel (an island of one pixel is still an island). The block sits after
# the script entry point above, so run it as
#     python -c "from tools.render_charts import main_held_out; main_held_out()"
#     python -c "from tools.render_charts import main_held_out; main_held_out(['--only', 'glenan'])"
# Files, in tests/data/charts/: NAME_truth.png, NAME_chart.png/.pgw, NAME_imagery.jpg/.jgw
# as for the charts above (truth regularised: features narrower than 3 px merged), and
# NAME_islets_truth.png + NAME_islets_chart.png/.pgw: the GSHHG raster with only the water
# regularised (channels and ponds narrower than 3 px closed, the safe direction; every land
# pixel kept, islets of 1-2 px included), as a binary mask and a printed chart.

HELD_OUT_CHARTS = (
    ChartSpec("glenan", 47.715, -3.995, 300, 300, 12.0, ("chart", "imagery"),
              labels=("Archipel des Glenan", "Penfret", "Saint-Nicolas"),
              character="archipelago of low islets and reefs, Brittany, France"),
    ChartSpec("casco_bay", 43.665, -70.17, 320, 320, 20.0, ("chart", "imagery"),
              labels=("CASCO BAY", "Peaks Island", "Portland"),
              character="rocky bay with many islands, Maine, USA"),
    ChartSpec("lofoten_reine", 67.93, 13.08, 320, 320, 20.0, ("chart", "imagery"),
              labels=("Reinefjorden", "Moskenesoya", "Vestfjorden"),
              character="fjord mouth among steep islands, Lofoten, Norway"),
    ChartSpec("sibenik", 43.72, 15.86, 300, 340, 20.0, ("chart", "imagery"),
              labels=("Sibenski kanal", "Zlarin", "Sibenik"),
              character="narrow channel behind a chain of islands, Croatia"),
    ChartSpec("sai_kung", 22.37, 114.33, 300, 300, 15.0, ("chart", "imagery"),
              labels=("Port Shelter", "Sai Kung", "Kau Sai Chau"),
              character="drowned coast: bays, peninsulas and islets, Hong Kong"),
    ChartSpec("chiloe_ancud", -41.86, -73.83, 300, 300, 25.0, ("chart", "imagery"),
              labels=("Golfo de Quetalmahue", "Ancud", "Canal de Chacao"),
              character="gulf with a lagoon mouth, Chiloe, Chile"),
    ChartSpec("kvarken", 63.30, 21.20, 300, 300, 35.0, ("chart", "imagery"),
              labels=("Kvarken", "Replot", "Bjorkon"),
              character="skerries of the Kvarken, islands of 1-2 px at 35 m/px, Finland"),
    # rendered only after the chart stage was frozen, and passed as they came
    ChartSpec("oban_kerrera", 56.40, -5.50, 300, 300, 15.0, ("chart", "imagery"),
              labels=("Sound of Kerrera", "Oban", "Firth of Lorn"),
              character="sound between an island and the mainland, Scotland"),
    ChartSpec("brest_goulet", 48.35, -4.55, 300, 320, 20.0, ("chart", "imagery"),
              labels=("Goulet de Brest", "Rade de Brest", "Camaret"),
              character="narrow strait into a roadstead, Brittany, France"),
    ChartSpec("helgeland", 66.02, 12.45, 300, 300, 30.0, ("chart", "imagery"),
              labels=("Helgeland", "Vega", "Vestfjorden"),
              character="skerry coast at 30 m/px, Norway"),
)


def regularize_water(water: np.ndarray, min_feature_px: int = 3) -> np.ndarray:
    """Close the water features narrower than min_feature_px (open the water with a square,
    outside the chart counting as land, then drop water components without a full square);
    every land pixel stays land."""
    from maps.chart import drop_narrow_components

    k = np.ones((min_feature_px, min_feature_px), np.uint8)
    w = cv2.erode(water.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    w = cv2.dilate(w, k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool) & water
    return drop_narrow_components(w, connectivity=4, min_feature_px=min_feature_px)


def render_islets(spec: ChartSpec, seed: int, *, quiet=False) -> list[str]:
    """The islets variant of a chart: NAME_islets_truth.png and NAME_islets_chart.png."""
    georef = chart_georef(spec)
    ll = pixel_latlon(spec, georef)
    raw_water = ~gshhg_land(ll)
    water = regularize_water(raw_water)
    affine = fit_pixel_affine(ll)
    os.makedirs(TEST_DIR, exist_ok=True)
    base = os.path.join(TEST_DIR, f"{spec.name}_islets")
    rng = np.random.default_rng([seed, *spec.name.encode(), *b"islets"])
    rgb = draw_chart(water, rng, labels=spec.labels, meters_per_pixel=spec.meters_per_pixel)
    cv2.imwrite(base + "_chart.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])
    with open(base + "_chart.pgw", "w") as fh:
        fh.write(format_world_file(affine))
    cv2.imwrite(base + "_truth.png", np.where(water, 255, 0).astype(np.uint8),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not quiet:
        n_land, lab = cv2.connectedComponents((~water).astype(np.uint8), connectivity=8)
        small = int((np.bincount(lab.ravel())[1:] < 9).sum())
        print(f"{spec.name}_islets: {n_land - 1} land bodies ({small} under 9 px), "
              f"{int((water != raw_water).sum())} water px closed")
    return [base + "_chart.png", base + "_chart.pgw", base + "_truth.png"]


def main_held_out(argv=None) -> int:
    """Render HELD_OUT_CHARTS (both looks and the islets variant); --only NAME, --seed."""
    p = argparse.ArgumentParser(description="render the held-out coasts of issue 11")
    p.add_argument("--only", action="append", metavar="NAME")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-q", "--quiet", action="store_true")
    args = p.parse_args(argv)
    names = {s.name for s in HELD_OUT_CHARTS}
    for n in args.only or ():
        if n not in names:
            print(f"error: unknown chart {n!r} (choose from {', '.join(sorted(names))})",
                  file=sys.stderr)
            return 2
    for spec in HELD_OUT_CHARTS:
        if args.only and spec.name not in args.only:
            continue
        render(spec, args.seed, quiet=args.quiet)
        render_islets(spec, args.seed, quiet=args.quiet)
    return 0


if __name__ == "__main__":
    # `--held-out` renders HELD_OUT_CHARTS (main_held_out); otherwise CHARTS
    if "--held-out" in sys.argv[1:]:
        sys.exit(main_held_out([a for a in sys.argv[1:] if a != "--held-out"]))
    sys.exit(main())
