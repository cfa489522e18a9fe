"""Chart image -> occupancy grid (maps/chart.py, maps/georef.py, tools/plan_from_chart.py)."""

from __future__ import annotations

import glob
import json
import os

import cv2
import numpy as np
import pytest
from PIL import Image, TiffImagePlugin
from scipy import ndimage
from scipy.spatial import cKDTree

from maps import chart
from maps.chart import (clean_mask, compare_masks, fill_ink, load_chart, load_grid, read_image,
                        two_level_mask)
from maps.errors import ChartError, InputError
from maps import grid as grid_mod
from maps.georef import (Georef, PixelAffine, format_world_file, read_chart_georeference,
                         read_geotiff_affine)
from tools import plan_from_chart

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHARTS = os.path.join(ROOT, "tests", "data", "charts")
BUNDLED = os.path.join(ROOT, "maps", "charts", "benoits_cove.png")


def _truth(name):
    return cv2.imread(os.path.join(CHARTS, f"{name}_truth.png"), cv2.IMREAD_GRAYSCALE) > 127


def _test_images(look):
    ext = "png" if look == "chart" else "jpg"
    out = sorted(glob.glob(os.path.join(CHARTS, f"*_{look}.{ext}")))
    assert len(out) >= 4, f"expected at least 4 {look} test charts in {CHARTS}"
    return out


def _name(path):
    return os.path.basename(path).rsplit("_", 1)[0]


def _write_rgb(path, rgb):
    assert cv2.imwrite(str(path), cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2BGR))


# --- accuracy on real coasts -------------------------------------------------------------
# Every real-coast chart in every look: the binary truth mask itself (read as a two-level
# image), the printed-chart look (PNG) and the JPEG imagery look. The truths are GSHHG
# rasters (tools/render_charts.py); NAME_islets_* keep every GSHHG land pixel (islets of
# 1-2 px), the others have features narrower than 3 px merged into their surroundings.
def _real_coast_cases():
    cases = []
    for tp in sorted(glob.glob(os.path.join(CHARTS, "*_truth.png"))):
        name = os.path.basename(tp)[: -len("_truth.png")]
        cases.append(("binary", name, tp))
        chart_png = BUNDLED if name == "benoits_cove" else os.path.join(CHARTS, f"{name}_chart.png")
        if os.path.exists(chart_png):
            cases.append(("chart", name, chart_png))
        imagery = os.path.join(CHARTS, f"{name}_imagery.jpg")
        if os.path.exists(imagery):
            cases.append(("imagery", name, imagery))
    assert sum(c[0] == "imagery" for c in cases) >= 10, "expected the imagery test charts"
    return cases


REAL_COASTS = _real_coast_cases()

# Known misses, measured (python tools/bench_grid.py --iou): on the Kvarken skerries at
# 35 m/px (islands of 3-6 px, heavy JPEG) the imagery classifier places the shore up to 3 px
# off, so 6 land px 2 px inland are lost and the water IoU is 0.952; on Casco Bay one
# convex land corner loses its pixel 2 px inland.
KNOWN_MISSES = {
    ("imagery", "kvarken", "iou"): "kvarken imagery: water IoU 0.952 (shore off by up to 3 px)",
    ("imagery", "kvarken", "inland"): "kvarken imagery: 6 land px 2 px inland lost",
    ("imagery", "casco_bay", "inland"): "casco_bay imagery: 1 land px 2 px inland lost",
}


def _cases_for(rule, looks=("binary", "chart", "imagery")):
    out = []
    for look, name, path in REAL_COASTS:
        if look not in looks:
            continue
        marks = ()
        why = KNOWN_MISSES.get((look, name, rule))
        if why:
            marks = pytest.mark.xfail(strict=True, reason=why)
        out.append(pytest.param(look, name, path, marks=marks, id=f"{look}-{name}"))
    return out


_COMPARISONS = {}


def _comparison(name, path):
    key = (name, path)
    if key not in _COMPARISONS:
        _COMPARISONS[key] = compare_masks(_truth(name), load_grid(path).free)
    return _COMPARISONS[key]


@pytest.mark.parametrize("look,name,path", _cases_for("bodies"))
def test_no_land_body_of_the_truth_erased(look, name, path):
    cmp = _comparison(name, path)
    assert cmp.land_bodies_erased == 0, \
        f"{look} {name}: {cmp.land_bodies_erased} of {cmp.n_truth_land_bodies} land bodies erased"


@pytest.mark.parametrize("look,name,path", _cases_for("inland"))
def test_no_land_px_two_or_more_px_from_water_lost(look, name, path):
    cmp = _comparison(name, path)
    assert cmp.inland_px_lost == 0, \
        f"{look} {name}: {cmp.inland_px_lost} land px 2+ px from water read as water"


@pytest.mark.parametrize("look,name,path", _cases_for("all", looks=("binary", "chart")))
def test_binary_and_printed_charts_lose_no_land_px(look, name, path):
    cmp = _comparison(name, path)
    assert cmp.land_px_lost == 0, f"{look} {name}: {cmp.land_px_lost} land px read as water"


@pytest.mark.parametrize("look,name,path", _cases_for("iou"))
def test_water_iou_still_at_least_098(look, name, path):
    cmp = _comparison(name, path)
    assert cmp.iou >= 0.98, f"{look} {name}: water IoU {cmp.iou:.4f} < 0.98"


@pytest.mark.parametrize("look,name,path", _cases_for("bodies"))
def test_no_water_body_merged_or_invented(look, name, path):
    """Merging two water bodies or inventing one means land became water; closing a channel
    (a split) or a pond (lost) is the safe error and allowed."""
    cmp = _comparison(name, path)
    assert cmp.merged == 0 and cmp.phantom == 0, f"{look} {name}: {cmp}"


@pytest.mark.parametrize("look,name,path", _cases_for("shore", looks=("chart",)))
def test_printed_chart_shore_stays_put_and_ink_specks_are_few(look, name, path):
    """Ink kept as land (where an islet could hide) stays a few specks, and the shore itself
    moves by at most 3 px, only into the water."""
    cmp = _comparison(name, path)
    truth = _truth(name)
    assert cmp.max_shore_shift_px <= 3.0, f"{name}: {cmp}"
    assert cmp.land_speck_px <= 0.002 * truth.size, f"{name}: {cmp}"


@pytest.mark.parametrize("path", _test_images("imagery"), ids=os.path.basename)
def test_imagery_shore_is_found_on_the_bright_shore_line(path):
    assert load_chart(path).classification.shore_ridge_luma is not None


def _smeared_shore_image(bright_shore: bool, chroma_sigma_px=2.0):
    """A wavy shore, a lagoon and an island; soft edges, a sand line along the shore (or
    none) and the colour planes blurred as JPEG's 4:2:0 subsampling and quantisation do."""
    r, c = np.mgrid[:64, :64]
    truth = c < 30 + 4 * np.sin(r / 6.0)
    truth[18:24, 42:48] = True
    truth[40:45, 8:13] = False
    land = np.array([80, 95, 55], np.float32)
    water = np.array([30, 100, 140], np.float32)
    sand = np.array([190, 180, 140], np.float32)
    near = cv2.dilate(truth.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    land_col = np.where(near[..., None] & bright_shore, sand, land)
    a = cv2.GaussianBlur(truth.astype(np.float32), (0, 0), 0.8)[..., None]
    img = np.clip(a * water + (1 - a) * land_col, 0, 255).astype(np.uint8)
    ycc = cv2.cvtColor(img, cv2.COLOR_RGB2YCrCb).astype(np.float32)
    for k in (1, 2):
        ycc[..., k] = cv2.GaussianBlur(ycc[..., k], (0, 0), chroma_sigma_px)
    return truth, cv2.cvtColor(np.clip(ycc, 0, 255).astype(np.uint8), cv2.COLOR_YCrCb2RGB)


def test_bright_shore_line_fixes_a_shore_smeared_in_colour(monkeypatch):
    truth, img = _smeared_shore_image(True)
    cls = chart.classify_chart(img, rng=np.random.default_rng(0))
    assert cls.shore_ridge_luma is not None and cls.shore_ridge_luma > 30
    cmp = compare_masks(truth, cls.free)
    assert cmp.connectivity_preserved and cmp.max_boundary_shift_px <= 1.0, cmp
    # from colour alone the lagoon closes and the shore wanders by 2 px
    monkeypatch.setattr(chart, "SHORE_RIDGE_MIN_LUMA", float("inf"))
    alone = compare_masks(truth, chart.classify_chart(img, rng=np.random.default_rng(0)).free)
    assert alone.iou < cmp.iou - 0.01 and not alone.connectivity_preserved, alone


def test_no_shore_line_no_ridge_step():
    _, img = _smeared_shore_image(False)
    assert chart.classify_chart(img, rng=np.random.default_rng(0)).shore_ridge_luma is None
    # printed charts: the coastline stroke is dark, their ink is kept
    loaded = load_chart(BUNDLED)
    assert loaded.classification.shore_ridge_luma is None
    assert loaded.classification.ink_clusters.any()


def test_same_seed_gives_identical_grid():
    path = os.path.join(CHARTS, "stockholm_imagery.jpg")
    a, b = load_grid(path, seed=7), load_grid(path, seed=7)
    assert np.array_equal(a.free, b.free)
    assert np.array_equal(a.clearance_m, b.clearance_m)


def test_bundled_chart_is_the_papers_size_and_mostly_navigable():
    grid = load_grid(BUNDLED)
    assert grid.shape == (250, 250)
    assert grid.meters_per_pixel == pytest.approx(10.0, rel=1e-3)
    assert 0.4 <= grid.water_fraction <= 0.8
    assert grid.georef is not None
    lat, lon = grid.xy_to_latlon(np.array(grid.extent_m) / 2)
    assert abs(lat - 49.03) < 0.05 and abs(lon + 58.1) < 0.06
    # clearance: positive in water, negative on land, in metres
    assert np.all(grid.clearance_m[grid.free] > 0) and np.all(grid.clearance_m[~grid.free] < 0)


# --- the clearance field: a lower bound of the exact distance to the land squares ------
def _exact_distance_to_land(free, res, xy):
    """Exact Euclidean distance from points (x north, y east) to the union of the land
    pixels as closed squares, computed independently of maps.grid: point-to-square distances
    over every land pixel whose centre is within the nearest centre's distance + 0.21 px
    (no other square can be nearer: d(p, S) >= |p - c_S| - res/sqrt 2, and the square of the
    nearest centre c_0 has d <= |p - c_0| - res/2)."""
    H, W = free.shape
    rr, cc = np.nonzero(~free)
    cen = np.stack([(H - rr - 0.5) * res, (cc + 0.5) * res], -1)
    tree = cKDTree(cen)
    k = min(32, len(cen))
    while True:
        dist, idx = tree.query(xy, k=k)
        dist, idx = dist.reshape(len(xy), -1), idx.reshape(len(xy), -1)
        if k == len(cen) or np.all(dist[:, -1] > dist[:, 0] + 0.25 * res):
            break
        k = min(4 * k, len(cen))
    q = cen[idx]
    dx = np.maximum(np.abs(xy[:, None, 0] - q[..., 0]) - 0.5 * res, 0.0)
    dy = np.maximum(np.abs(xy[:, None, 1] - q[..., 1]) - 0.5 * res, 0.0)
    return np.sqrt(dx * dx + dy * dy).min(axis=1)


def _bilinear_nodes(grid, values, xy):
    """Bilinear interpolation of (H, W) node values (row 0 north) with cell centres as nodes,
    the edge value held outside: the same rule as OccupancyGrid.clearance_at, written out."""
    H, W = grid.shape
    res = grid.meters_per_pixel
    fi = np.clip(xy[:, 0] / res - 0.5, 0, H - 1)  # continuous row index counted from south
    fj = np.clip(xy[:, 1] / res - 0.5, 0, W - 1)
    i0 = np.minimum(np.floor(fi).astype(int), max(H - 2, 0))
    j0 = np.minimum(np.floor(fj).astype(int), max(W - 2, 0))
    i1, j1 = np.minimum(i0 + 1, H - 1), np.minimum(j0 + 1, W - 1)
    a, b = fi - i0, fj - j0
    f = np.asarray(values)[::-1]
    return ((1 - a) * (1 - b) * f[i0, j0] + (1 - a) * b * f[i0, j1] + a * (1 - b) * f[i1, j0]
            + a * b * f[i1, j1])


def _points_near_coast(grid, n, rng, band_px=4):
    H, W = grid.shape
    res = grid.meters_per_pixel
    f = grid.free.astype(np.uint8)
    k = np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8)
    near = cv2.dilate(f, k).astype(bool) & cv2.dilate(1 - f, k).astype(bool)
    rr, cc = np.nonzero(near)
    pick = rng.integers(0, len(rr), n)
    near_xy = np.stack([(H - rr[pick] - rng.random(n)) * res, (cc[pick] + rng.random(n)) * res], -1)
    anywhere = np.stack([rng.random(n // 4) * H * res, rng.random(n // 4) * W * res], -1)
    edge = rng.random(n // 8) * 0.5 * res  # the half-pixel band outside the outermost centres
    along = rng.random(n // 8)
    band = np.concatenate([np.stack([edge, along * W * res], -1),
                           np.stack([H * res - edge, along * W * res], -1),
                           np.stack([along * H * res, edge], -1),
                           np.stack([along * H * res, W * res - edge], -1)])
    return np.concatenate([near_xy, anywhere, band])


def _clearance_grids():
    grids = []
    for tp in sorted(glob.glob(os.path.join(CHARTS, "*_truth.png"))):
        name = os.path.basename(tp)[: -len("_truth.png")]
        grids.append(pytest.param(name, tp, id=f"{name}-truth"))
    for path in (BUNDLED, os.path.join(CHARTS, "stockholm_imagery.jpg"),
                 os.path.join(CHARTS, "kvarken_imagery.jpg")):
        grids.append(pytest.param(os.path.basename(path), path, id=os.path.basename(path)))
    return grids


@pytest.mark.parametrize("name,path", _clearance_grids())
def test_clearance_is_a_lower_bound_of_the_exact_distance_near_real_coasts(name, path):
    """Random points near real coasts (and anywhere, and in the edge band): the interpolated
    clearance never exceeds the exact distance to the land squares (so it is <= 0 on land),
    every water node is within half a pixel of its exact distance, and between nodes the
    field loses at most half a pixel beyond what plain bilinear interpolation of the node
    distances itself loses (0.5 px in a channel 2 px wide; no bilinear lower bound does
    better there)."""
    grid = load_grid(path, meters_per_pixel=10.0 if path.endswith("_truth.png") else None)
    res = grid.meters_per_pixel
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    xy = _points_near_coast(grid, 6000, rng)
    exact = _exact_distance_to_land(grid.free, res, xy)
    read = grid.clearance_at(xy)
    assert np.all(read <= exact + 1e-9 * res), \
        f"{name}: over-reads by up to {(read - exact).max() / res:.4f} px"
    H, W = grid.shape
    r, c = np.mgrid[:H, :W]
    nodes_xy = grid.rc_to_xy(np.stack([r.ravel(), c.ravel()], -1))
    exact_nodes = _exact_distance_to_land(grid.free, res, nodes_xy).reshape(H, W)
    water = grid.free
    assert np.all(exact_nodes[water] - grid.clearance_m[water] <= 0.5 * res), name
    assert np.all(grid.clearance_m[water] > 0) and np.all(grid.clearance_m[~water] < 0)
    # the plain interpolation of the signed node distances (exact in water; on land minus
    # the distance to the nearest water centre less half a pixel) already reads low near
    # ridges; the field may lose at most half a pixel more than that
    depth = ndimage.distance_transform_edt(~water) * res - 0.5 * res
    plain = _bilinear_nodes(grid, np.where(water, exact_nodes, -depth), xy)
    inherent = np.maximum(exact - plain, 0.0)
    on_water = grid.is_free(xy)
    assert np.all((exact - read)[on_water] <= 0.5 * res + inherent[on_water] + 1e-9 * res), name


def test_clearance_is_lipschitz_and_exact_beside_a_straight_shore():
    free = np.ones((40, 30), bool)
    free[:, :12] = False  # a straight shore: no convex corner, nothing to correct
    grid = grid_mod.OccupancyGrid(free=free, meters_per_pixel=10.0)
    assert np.array_equal(grid.clearance_m[:, 12:], np.tile((np.arange(18) + 0.5) * 10.0, (40, 1)))
    for f in (free, _truth("kvarken_islets"), _truth("stockholm")):
        g = grid_mod.OccupancyGrid(free=f, meters_per_pixel=7.0)
        for axis in (0, 1):
            assert np.abs(np.diff(g.clearance_m, axis=axis)).max() <= 7.0 * (1 + 1e-12)
    # one convex corner: the interpolant at the corner itself (the exact nodes read 0.30 px
    # there) is brought to <= 0, the nodes beside it lose 0.30 px, no more than needed
    free = np.ones((12, 12), bool)
    free[6:, :6] = False
    g = grid_mod.OccupancyGrid(free=free, meters_per_pixel=1.0)
    corner = np.array([6.0, 6.0])  # x = H - 6 rows, y = 6 cols: the corner of the land
    assert g.clearance_at(corner) <= 0.0
    assert 0.5 - g.clearance_m[5, 5] == pytest.approx(0.302, abs=0.005)  # beside the land
    assert 0.5 - g.clearance_m[6, 6] == pytest.approx(0.302, abs=0.005)


def _cone_overshoot(apex, n=401):
    """Largest over-read of the bilinear interpolation of |p - apex| over the unit square
    (apex in half-pixel units) and, for an apex at the origin, the largest ratio of it to
    1 - w_origin(p); sampled n x n (the tests' margin covers the spacing)."""
    t = np.linspace(0.0, 1.0, n)
    T, S = np.meshgrid(t, t, indexing="ij")
    f = lambda x, y: np.hypot(x - apex[0], y - apex[1])  # noqa: E731
    over = ((1 - T) * (1 - S) * f(0, 0) + T * (1 - S) * f(1, 0) + (1 - T) * S * f(0, 1)
            + T * S * f(1, 1)) - f(T, S)
    w = (1 - T) * (1 - S)
    ratio = np.where(w < 1 - 1e-12, over / np.maximum(1 - w, 1e-12), 0.0)
    return over.max(), ratio.max()


def test_cone_overshoot_constants_bound_the_measured_overshoot():
    """The constants maps.grid builds its bound on: measured here (in pixels, quarter side
    0.5 px) with the sampling margin: the over-read of B - f changes by at most
    (sqrt 2 + 1) per unit, so the max over the square is within (sqrt 2 + 1) * spacing/sqrt 2
    of the sampled one."""
    n = 401
    margin = (np.sqrt(2) + 1) * (1.0 / (n - 1)) / np.sqrt(2)  # half-pixel units
    # apex at the quarter's corner: the ratio to 1 - w is largest at the apex itself, where
    # to first order it is 1 - 1/sqrt 2 (along the diagonal); sampled, it stays below
    _, ratio = _cone_overshoot((0.0, 0.0), n)
    assert ratio <= 1 - 1 / np.sqrt(2)
    assert 0.5 * (1 - 1 / np.sqrt(2)) + 0.001 <= grid_mod.CONE_APEX_PX
    measured = {}
    for a in range(-6, 7):
        for b in range(-6, 7):
            if (a, b) != (0, 0) and a * a + b * b <= 36:
                over, _ = _cone_overshoot((2.0 * a, 2.0 * b), n)
                measured[a * a + b * b] = max(measured.get(a * a + b * b, 0.0), 0.5 * (over + margin))
    for q, v in measured.items():
        assert grid_mod._cone_overshoot_bound(np.array([np.sqrt(q)]))[0] >= v, q
    for r in (6.5, 7.0, 9.0, 15.0):  # the far bound (analytic) against the sampled over-read
        worst = max(0.5 * _cone_overshoot((2.0 * r * np.cos(th), 2.0 * r * np.sin(th)), 401)[0]
                    for th in np.linspace(0, 2 * np.pi, 24, endpoint=False))
        assert grid_mod.cone_far_px(r) >= worst, r


# --- georeference -------------------------------------------------------------------------
def test_world_file_georef_round_trip_and_agrees_with_affine():
    grid = load_grid(BUNDLED)
    H, W = grid.shape
    geo = read_chart_georeference(BUNDLED, (H, W))
    rc = np.stack(np.meshgrid(np.arange(H), np.arange(W), indexing="ij"), -1).reshape(-1, 2)
    xy = grid.rc_to_xy(rc)
    latlon = grid.xy_to_latlon(xy)
    assert np.abs(grid.latlon_to_xy(latlon) - xy).max() < 1e-3  # NED <-> lat/lon round trip
    # the world file's own affine at the pixel centres, in the tangent plane
    lonlat = geo.affine.apply(rc[:, 1], rc[:, 0])
    err = np.hypot(*(grid.latlon_to_xy(lonlat[:, ::-1]) - xy).T)
    assert err.max() < 1.0, f"tangent plane vs world file: {err.max():.3f} m"
    # SW corner: the outer corner of pixel (H-1, 0)
    lon0, lat0 = geo.affine.apply(-0.5, H - 0.5)
    assert (grid.georef.lat0_deg, grid.georef.lon0_deg) == pytest.approx((lat0, lon0), abs=1e-12)


def test_projected_world_file_gives_scale_but_no_latlon(tmp_path):
    img = tmp_path / "proj.png"
    rgb = np.zeros((40, 50, 3), np.uint8)
    rgb[:] = (240, 228, 180)
    rgb[10:30, 5:45] = (150, 200, 240)
    _write_rgb(img, rgb)
    (tmp_path / "proj.pgw").write_text(format_world_file(
        PixelAffine(a=5.0, b=0.0, c=500000.0, d=0.0, e=-5.0, f=5400000.0)))
    loaded = load_chart(img)
    assert loaded.grid.georef is None
    assert loaded.grid.meters_per_pixel == pytest.approx(5.0)
    assert loaded.scale_source == "georeference"
    with pytest.raises(ChartError, match="disagrees"):
        load_grid(img, meters_per_pixel=10.0)


def test_rotated_or_non_square_world_file_is_an_error(tmp_path):
    img = tmp_path / "c.png"
    rgb = np.full((40, 40, 3), (240, 228, 180), np.uint8)
    rgb[:, 20:] = (150, 200, 240)
    _write_rgb(img, rgb)
    wf = tmp_path / "c.pgw"
    wf.write_text(format_world_file(PixelAffine(a=1e-4, b=0.0, c=-58.0, d=0.0, e=-1e-4, f=49.0)))
    with pytest.raises(ChartError, match="square"):  # degrees equal: not square at 49 N
        load_grid(img)
    wf.write_text(format_world_file(PixelAffine(a=5.0, b=1.0, c=0.0, d=1.0, e=-5.0, f=0.0)))
    with pytest.raises(ChartError, match="rotated"):
        load_grid(img)
    wf.write_text("1\n2\nthree\n4\n5\n6\n")
    with pytest.raises(ChartError, match="c.pgw"):
        load_grid(img)


def test_geotiff_tags_match_the_world_file(tmp_path):
    grid = load_grid(BUNDLED)
    H, W = grid.shape
    geo = read_chart_georeference(BUNDLED, (H, W))
    a = geo.affine
    im = Image.fromarray(read_image(BUNDLED))
    ifd = TiffImagePlugin.ImageFileDirectory_v2()
    # ModelPixelScale + ModelTiepoint (PixelIsArea): raster (0, 0) = outer NW corner
    ifd[33550] = (a.a, -a.e, 0.0)
    ifd.tagtype[33550] = 12
    ifd[33922] = (0.0, 0.0, 0.0, a.c - 0.5 * a.a, a.f - 0.5 * a.e, 0.0)
    ifd.tagtype[33922] = 12
    ifd[34735] = (1, 1, 0, 2, 1024, 0, 1, 2, 1025, 0, 1, 1)  # geographic, PixelIsArea
    ifd.tagtype[34735] = 3
    tif = tmp_path / "chart.tif"
    im.save(tif, tiffinfo=ifd)
    aff = read_geotiff_affine(tif)
    # the tags hold no shear terms (the fitted world file's are tiny)
    no_shear = PixelAffine(a=a.a, b=0.0, c=a.c, d=0.0, e=a.e, f=a.f)
    for col, row in [(0, 0), (10, 20), (W - 1, H - 1)]:
        assert aff.apply(col, row) == pytest.approx(no_shear.apply(col, row), abs=1e-10)
    g2 = load_grid(tif)
    assert np.array_equal(g2.free, grid.free)
    lon0, lat0 = no_shear.apply(-0.5, H - 0.5)
    assert (g2.georef.lat0_deg, g2.georef.lon0_deg) == pytest.approx((lat0, lon0), abs=1e-10)


def test_georef_tangent_plane_is_within_a_metre_over_10_km():
    geo = Georef(49.02, -58.08)
    xy = np.array([[10000.0, 0.0], [0.0, 10000.0], [7071.0, 7071.0]])
    ll = geo.xy_to_latlon(xy)
    assert np.abs(geo.latlon_to_xy(ll) - xy).max() < 1e-3
    # 10 km north along the meridian: about 10000 / 111200 degrees
    assert ll[0, 0] - 49.02 == pytest.approx(10000.0 / 111_210.0, rel=2e-3)


# --- steps on hand-made masks -------------------------------------------------------------
def test_cleaning_only_ever_closes_water():
    water = np.ones((60, 60), bool)
    water[5, 5] = False  # an island of one pixel
    water[5, 10:12] = False  # two pixels
    water[20:22, 20:22] = False  # 2 x 2
    water[30, 2:38] = False  # a 1-px breakwater
    water[40:55, 5:20] = False  # a 15 x 15 block ...
    water[39, 19] = False  # ... with a one-pixel bump on its corner
    water[55, 20] = False  # and a pixel touching it only at a corner
    water[:, 45:60] = False  # land mass on the east
    water[12:15, 45:60] = True  # a 3-px channel into it: kept
    water[20:22, 45:60] = True  # a 2-px channel: closed (the safe error)
    water[25:27, 52:54] = True  # a 2 x 2 pond: closed
    out = clean_mask(water)
    assert np.array_equal(out[:, :45], water[:, :45])  # every land pixel kept exactly
    assert out[12:15, 45:60].all()
    assert not out[20:22, 45:60].any() and not out[25:27, 52:54].any()
    assert not (out & ~water).any()
    rng = np.random.default_rng(3)
    for _ in range(20):  # random masks: land only ever grows
        m = cv2.resize((rng.random((12, 12)) < 0.6).astype(np.uint8), (48, 48),
                       interpolation=cv2.INTER_NEAREST).astype(bool)
        m ^= rng.random(m.shape) < 0.03
        assert not (clean_mask(m) & ~m).any()


def test_islets_drawn_on_a_printed_chart_are_kept():
    """Islets of 1-4 px drawn as a printed chart draws them (for the smallest all of it is
    coastline stroke, ink) stay land; text, grid lines and the compass rose become water."""
    from tools.render_charts import draw_chart

    truth = _truth("stockholm").copy()
    d = ndimage.distance_transform_edt(truth)
    rng = np.random.default_rng(1)
    spots = np.argwhere(d > 5)
    spots = spots[rng.choice(len(spots), 60, replace=False)]
    shapes = [[(0, 0)], [(0, 0), (0, 1)], [(0, 0), (1, 0)], [(0, 0), (1, 1)],
              [(0, 0), (0, 1), (1, 0)], [(0, 0), (1, 0), (2, 0)], [(0, 0), (0, 1), (1, 0), (1, 1)]]
    for k, (r, c) in enumerate(spots):
        for dr, dc in shapes[k % len(shapes)]:
            truth[r + dr, c + dc] = False
    rgb = draw_chart(truth, np.random.default_rng(2), labels=("Stockholms skargard", "Husaro"))
    free = chart.classify_chart(rgb, rng=np.random.default_rng(0)).free
    cmp = compare_masks(truth, free)
    assert cmp.land_px_lost == 0, cmp
    assert cmp.iou >= 0.99 and cmp.land_speck_px <= 0.002 * truth.size, cmp


def test_clear_small_pond_is_given_back_after_cleaning():
    raw = np.zeros((30, 30), bool)
    raw[:, 20:] = True  # the sea
    pond = np.zeros_like(raw)
    pond[5:8, 5:8] = True
    pond[8:10, 4:7] = True
    pond[5, 5] = False  # 13 px, no full 3 x 3 block left: cleaning drops it
    raw |= pond
    free = clean_mask(raw)
    assert not free[pond].any()
    beta = np.where(raw, 40.0, -30.0)
    kept = chart.keep_clear_ponds(raw, free, beta, beta_mid=5.0, beta_water=50.0)
    assert np.array_equal(kept, free | pond)
    # not blue enough, or a 2-px-wide smear: stays land
    dull = np.where(pond, 10.0, beta)
    assert np.array_equal(chart.keep_clear_ponds(raw, free, dull, 5.0, 50.0), free)
    streak = raw & ~pond
    streak[15, 2:15] = True
    streak[16, 2:15] = False
    assert np.array_equal(chart.keep_clear_ponds(streak, clean_mask(streak), beta, 5.0, 50.0),
                          clean_mask(streak))


def test_ink_on_the_shore_splits_down_the_middle():
    water = np.zeros((20, 20), bool)
    water[:, 10:] = True
    ink = np.zeros_like(water)
    ink[:, 9:11] = True  # a 2-px coastline stroke centred on the boundary
    ink[5, :] = True  # a grid line across land and water
    colour = np.where(ink, 2, 0)
    colour[5, :] = 1  # the grid line in its own colour
    out = fill_ink(water, ink, colour)
    # the shore stays put; where the stroke and the grid line meet the image's edge the
    # pixel under them cannot be judged (the pixel inside is ink) and stays land
    expected = water.copy()
    expected[[0, -1], 10] = False
    expected[5, -1] = False
    assert np.array_equal(out, expected)
    # one colour for all ink: the crossing pixel is shielded by ink on four sides, but the
    # grid line leaves it into the water and no tip of ink flanks it: not an islet, water
    assert np.array_equal(fill_ink(water, ink), expected)
    # an islet drawn on that grid line (its blob's arms end one pixel out) stays land
    islet = water.copy()
    islet[12, 14] = False
    ink2 = ink.copy()
    ink2[12, :] = True  # a second grid line through the islet, then the islet's blob
    ink2[11:14, 14] = ink2[12, 13:16] = True
    out = fill_ink(islet, ink2)
    assert not out[12, 14]


def test_an_islet_drawn_in_ink_is_land_a_grid_crossing_is_not():
    water = np.ones((30, 30), bool)
    ink = np.zeros_like(water)
    water[8, 8] = False  # a 1-px islet drawn as a plus of coastline stroke
    ink[7:10, 8] = ink[8, 7:10] = True
    ink[20, :] = ink[:, 20] = True  # two grid lines crossing in open water
    out = fill_ink(water, ink, np.where(ink, 1, 0))
    assert not out[8, 8] and out[ink & water].sum() == (ink & water).sum() - 4
    assert out[20, 20] and out[20, 5] and out[5, 20]


def test_compare_masks_counts_split_merged_lost_phantom():
    truth = np.zeros((10, 20), bool)
    truth[1:9, 1:5] = True
    truth[1:9, 8:12] = True
    truth[1:3, 16:19] = True
    free = truth.copy()
    free[4, 1:5] = False  # split the first body
    free[1:3, 5:8] = True  # merge the first and second
    free[1:3, 16:19] = False  # lose the third
    free[7:9, 15:18] = True  # a phantom body on land
    c = compare_masks(truth, free)
    assert (c.split, c.merged, c.lost, c.phantom) == (1, 1, 1, 1)
    assert not c.connectivity_preserved
    same = compare_masks(truth, truth)
    assert same.iou == 1.0 and same.connectivity_preserved and same.max_boundary_shift_px == 0


def test_two_level_image_is_read_directly(tmp_path):
    g = np.zeros((30, 30), np.uint8)
    g[:, 12:] = 255
    assert np.array_equal(two_level_mask(np.repeat(g[..., None], 3, 2)), g == 255)
    p = tmp_path / "bw.png"
    cv2.imwrite(str(p), g)
    grid = load_grid(p)
    assert np.array_equal(grid.free, g == 255)
    assert grid.meters_per_pixel == 10.0  # no georeference: the default


def test_water_pixel_or_colour_overrides_the_blue_rule(tmp_path):
    rgb = np.zeros((60, 60, 3), np.uint8)
    rgb[:] = (70, 120, 50)  # green land
    rgb[:, 25:] = (128, 128, 128)  # grey water: not blue
    rgb[10:16, 40:46] = (70, 120, 50)  # an island
    p = tmp_path / "grey.png"
    _write_rgb(p, rgb)
    truth = ~np.all(rgb == (70, 120, 50), axis=-1)
    with pytest.raises(ChartError, match="no water found"):
        load_grid(p)
    assert np.array_equal(load_grid(p, water_pixel=(30, 50)).free, truth)
    assert np.array_equal(load_grid(p, water_color="#808080").free, truth)
    with pytest.raises(ChartError, match="outside"):
        load_grid(p, water_pixel=(100, 5))
    with pytest.raises(ChartError, match="water_color"):
        load_grid(p, water_color="blue-ish")


def test_n_clusters_is_checked(tmp_path):
    with pytest.raises(ChartError, match="n_clusters"):
        load_grid(BUNDLED, n_clusters=1)
    assert load_grid(BUNDLED, n_clusters=6).free.any()


# --- command line: grid-only mode -------------------------------------------------------------
def test_cli_grid_only_writes_occupancy_and_json(tmp_path):
    out = tmp_path / "out"
    rc = plan_from_chart.main([BUNDLED, "--grid-only", "--out", str(out), "-q", "--seed", "3"])
    assert rc == 0
    occ = cv2.imread(str(out / "occupancy.png"), cv2.IMREAD_UNCHANGED)
    grid = load_grid(BUNDLED, seed=3)
    assert occ.shape == grid.shape and set(np.unique(occ)) <= {0, 255}
    assert np.array_equal(occ == 255, grid.free)
    info = json.loads((out / "grid.json").read_text())
    assert info["shape"] == [250, 250] and info["seed"] == 3
    assert info["meters_per_pixel"] == pytest.approx(grid.meters_per_pixel)
    assert info["water_fraction"] == pytest.approx(grid.water_fraction)
    assert info["georeference"]["lat0_deg"] == pytest.approx(grid.georef.lat0_deg)
    # a second run into the existing folder replaces the files
    assert plan_from_chart.main([BUNDLED, "--grid-only", "--out", str(out), "-q"]) == 0
    assert sorted(os.listdir(out)) == ["grid.json", "occupancy.pgw", "occupancy.png",
                                       "occupancy.prj"]


def _bad_inputs(tmp_path):
    cases = {}
    cases["missing file"] = [str(tmp_path / "nope.png")]
    txt = tmp_path / "text.png"
    txt.write_text("this is not an image\n")
    cases["text file named .png"] = [str(txt)]
    good = cv2.imencode(".png", cv2.imread(BUNDLED))[1].tobytes()
    trunc = tmp_path / "trunc.png"
    trunc.write_bytes(good[: len(good) // 2])
    cases["truncated PNG"] = [str(trunc)]
    jpeg = open(os.path.join(CHARTS, "stockholm_imagery.jpg"), "rb").read()
    half = tmp_path / "half.jpg"  # cut in the middle of the scan, end marker still there
    half.write_bytes(jpeg[: len(jpeg) // 2] + b"\xff\xd9")
    cases["truncated JPEG with its end marker"] = [str(half)]
    damaged = bytearray(jpeg)
    damaged[len(damaged) // 2] ^= 0xFF
    dmg = tmp_path / "damaged.jpg"
    dmg.write_bytes(bytes(damaged))
    cases["damaged JPEG"] = [str(dmg)]
    png_end = tmp_path / "cut.png"  # truncated PNG with an IEND chunk appended
    png_end.write_bytes(good[: len(good) // 2] + good[-12:])
    cases["truncated PNG with IEND"] = [str(png_end)]
    land = tmp_path / "land.png"
    _write_rgb(land, np.full((50, 50, 3), (240, 228, 180), np.uint8))
    cases["all-land image"] = [str(land)]
    water = tmp_path / "water.png"
    _write_rgb(water, np.full((50, 50, 3), (150, 200, 240), np.uint8))
    cases["all-water image"] = [str(water)]
    tiny = tmp_path / "tiny.png"
    _write_rgb(tiny, np.full((1, 1, 3), (150, 200, 240), np.uint8))
    cases["1x1 image"] = [str(tiny)]
    cases["negative scale"] = [BUNDLED, "--meters-per-pixel", "-10"]
    return cases


@pytest.mark.parametrize("case", ["missing file", "text file named .png", "truncated PNG",
                                  "truncated JPEG with its end marker", "damaged JPEG",
                                  "truncated PNG with IEND", "all-land image",
                                  "all-water image", "1x1 image", "negative scale"])
def test_cli_bad_input_is_one_line_exit_2_nothing_written(case, tmp_path, capfd):
    argv = _bad_inputs(tmp_path)[case]
    out = tmp_path / "out"
    before = set(os.listdir(tmp_path))
    rc = plan_from_chart.main(argv + ["--grid-only", "--out", str(out)])
    captured = capfd.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert captured.out == ""
    assert not out.exists() and set(os.listdir(tmp_path)) == before  # nothing written


def test_a_decoder_that_half_succeeds_is_an_error_and_prints_nothing(tmp_path, capfd):
    """libjpeg decodes a scan cut short (or damaged) with only a warning, filling the rest
    with grey that would read as land; that is an error naming the file, and neither libjpeg
    nor libpng prints its own line."""
    jpeg = open(os.path.join(CHARTS, "stockholm_imagery.jpg"), "rb").read()
    p = tmp_path / "half.jpg"
    p.write_bytes(jpeg[: len(jpeg) // 2] + b"\xff\xd9")
    with pytest.raises(ChartError, match=r"half\.jpg.*corrupt or truncated JPEG"):
        read_image(p)
    png = cv2.imencode(".png", cv2.imread(BUNDLED))[1].tobytes()
    bad = bytearray(png)
    bad[len(bad) // 2] ^= 0xFF
    q = tmp_path / "crc.png"
    q.write_bytes(bytes(bad))
    with pytest.raises(ChartError, match="crc.png"):
        read_image(q)
    assert read_image(os.path.join(CHARTS, "stockholm_imagery.jpg")).shape == (400, 400, 3)
    captured = capfd.readouterr()
    assert captured.err == "" and captured.out == ""


def test_errors_are_input_errors_naming_the_file(tmp_path):
    p = tmp_path / "text.png"
    p.write_text("hello")
    with pytest.raises(InputError, match="text.png"):
        read_image(p)
    with pytest.raises(ChartError, match="meters_per_pixel"):
        load_grid(BUNDLED, meters_per_pixel=float("nan"))
    assert issubclass(ChartError, InputError) and chart.MIN_SIDE_PX >= 2


def test_read_image_handles_grey_alpha_and_16_bit(tmp_path):
    rgb = np.zeros((20, 30, 3), np.uint8)
    rgb[:, :15] = (240, 228, 180)
    rgb[:, 15:] = (150, 200, 240)
    bgra = np.dstack([cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), np.full((20, 30), 255, np.uint8)])
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    assert np.array_equal(read_image(tmp_path / "a.png"), rgb)
    cv2.imwrite(str(tmp_path / "g16.png"), (rgb[..., 0].astype(np.uint16) * 257))
    g = read_image(tmp_path / "g16.png")
    assert g.shape == (20, 30, 3) and np.array_equal(g[..., 0], rgb[..., 0])
    assert np.array_equal(load_grid(tmp_path / "a.png").free[:, 16:], np.ones((20, 14), bool))


def test_cli_water_pixel_option(tmp_path, capfd):
    rgb = np.full((40, 40, 3), (70, 120, 50), np.uint8)
    rgb[:, 20:] = (128, 128, 128)
    p = tmp_path / "grey.png"
    _write_rgb(p, rgb)
    out = tmp_path / "o"
    assert plan_from_chart.main([str(p), "--grid-only", "--out", str(out), "-q",
                                 "--water-pixel", "5,30"]) == 0
    occ = cv2.imread(str(out / "occupancy.png"), cv2.IMREAD_UNCHANGED)
    assert np.all(occ[:, 20:] == 255) and np.all(occ[:, :20] == 0)
    assert plan_from_chart.main([str(p), "--grid-only", "--out", str(tmp_path / "o2"),
                                 "--water-pixel", "five"]) == 2
    assert "--water-pixel" in capfd.readouterr().err
    assert not (tmp_path / "o2").exists()
