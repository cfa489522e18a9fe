"""The chart -> grid stage after its speed-up (brief grid25) gives the same grid, bit for bit.

Each function that was rewritten for speed is checked against a verbatim copy of the code it
replaced (main at 7056106, docstrings dropped; the ``old_*`` functions at the end of this
file) on real charts: the 2000 px bench chart, a coast that was never looked at while
tuning (helgeland: printed chart and JPEG imagery, which takes the shore-ridge path), the
bundled default chart, and random masks. The whole grid (free mask and clearance) of the
default chart and of the 500 px bench chart is also held to the hashes recorded on main.
"""

from __future__ import annotations

import hashlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest

from maps import chart, grid
from maps.chart import (_AXES4, _K3, INK_LINE_PX, MIN_FEATURE_PX, POND_MIN_BLUENESS,
                        ColorClusters, _neighbour)
from maps.grid import CONE_APEX_PX, _cone_overshoot_bound, cone_far_px

ROOT = Path(__file__).resolve().parents[1]
CHARTS = {
    "stockholm_2000": ROOT / "tests/data/scale/stockholm_2000_chart.png",
    "helgeland_chart": ROOT / "tests/data/charts/helgeland_chart.png",
    "helgeland_imagery": ROOT / "tests/data/charts/helgeland_imagery.jpg",
    "benoits_cove": ROOT / "maps/charts/benoits_cove.png",
}


@pytest.fixture(scope="module", params=sorted(CHARTS))
def classified(request):
    rgb = chart.read_image(CHARTS[request.param])
    cls = chart.classify_chart(rgb, rng=np.random.default_rng(0))
    return request.param, rgb, cls


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_clearance_nodes_are_the_old_bits(classified):
    name, _, cls = classified
    assert _same(grid.clearance_nodes_px(cls.free), old_clearance_nodes_px(cls.free)), name


def test_clearance_nodes_on_random_masks_are_the_old_bits():
    rng = np.random.default_rng(25)
    for trial in range(12):
        H, W = (int(v) for v in rng.integers(3, 90, 2))
        # blobs of land (smoothed noise) with single-pixel islets and holes
        noise = cv2.GaussianBlur(rng.random((H, W)), (0, 0), float(rng.uniform(0.5, 4)))
        free = noise > np.quantile(noise, rng.uniform(0.2, 0.8))
        free ^= rng.random((H, W)) < 0.02
        if free.all() or not free.any():
            continue
        assert _same(grid.clearance_nodes_px(free), old_clearance_nodes_px(free)), trial


def test_far_distances_take_the_direct_branch():
    # corners farther than 2000 px from the one convex corner, which is their nearest land
    # (no exactly recovered square: the float32 branch of the cone bound)
    free = np.ones((4100, 3), bool)
    free[0, 0] = False
    new = grid.clearance_nodes_px(free)
    assert _same(new, old_clearance_nodes_px(free))
    _, sq = grid._distance_px(np.pad(free, ((0, 1), (0, 1)), constant_values=True), squares=True)
    assert (sq < 0).sum() > 1000


def test_exact_float64_blocks_are_the_old_bits():
    rng = np.random.default_rng(3)
    d = np.sqrt(rng.integers(0, 5_000_000, (301, 517)).astype(np.float32))
    d[::7, ::5] = 2500.0  # beyond 4e6: the float32 branch
    for scale in (1.0, 0.5):
        new, sq = grid._exact_float64(d[1::2, ::3], scale, squares=True)
        assert _same(new, old_exact_float64(d[1::2, ::3], scale))
        r2 = np.rint(d[1::2, ::3].astype(np.float64) ** 2)
        assert np.array_equal(sq, np.where(r2 >= 4e6, -1, r2).astype(np.int32))


def test_l1_envelope_is_the_old_bits():
    rng = np.random.default_rng(5)
    v = rng.normal(0, 3, (57, 83)).cumsum(0)
    assert _same(grid._l1_envelope(v.copy()), old_l1_envelope(v.copy()))


def test_cluster_survival_is_the_old_value(classified):
    name, _, cls = classified
    assert _same(chart.cluster_survival(cls.clusters), old_cluster_survival(cls.clusters)), name


def test_fill_ink_is_the_old_mask(classified):
    name, _, cls = classified
    ink = cls.ink_clusters[cls.clusters.labels]
    if not ink.any():  # imagery has no ink: give it the thin clusters' pixels as ink
        ink = chart.cluster_survival(cls.clusters)[cls.clusters.labels] < 0.9
    for labels in (cls.clusters.labels, None):
        assert _same(chart.fill_ink(cls.raw_water, ink, labels),
                     old_fill_ink(cls.raw_water, ink, labels)), name


def test_fill_ink_on_random_masks_is_the_old_mask():
    rng = np.random.default_rng(11)
    for trial in range(300):
        H, W = (int(v) for v in rng.integers(1, 30, 2))
        water = rng.random((H, W)) < rng.random()
        ink = rng.random((H, W)) < 0.6 * rng.random()
        labels = rng.integers(0, 3, (H, W)).astype(np.int32)
        for lab in (labels, None):
            assert _same(chart.fill_ink(water, ink, lab), old_fill_ink(water, ink, lab)), trial


def test_shore_profile_and_ponds_are_the_old_ones(classified):
    name, rgb, cls = classified
    Y = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    new, old = chart.shore_luma_profile(Y, cls.raw_water), old_shore_luma_profile(Y, cls.raw_water)
    assert new.keys() == old.keys()
    assert all(np.array_equal(new[k], old[k], equal_nan=True) for k in new), name
    beta = chart.pixel_blueness(rgb)
    for mid, bw in ((5.0, 50.0), (float(np.median(beta)), float(beta.max()))):
        assert _same(chart.keep_clear_ponds(cls.raw_water, cls.free, beta, mid, bw),
                     old_keep_clear_ponds(cls.raw_water, cls.free, beta, mid, bw)), name


def test_classify_pixels_with_the_callers_blueness_is_the_same(classified):
    name, rgb, cls = classified
    if cls.two_level:
        pytest.skip("a two-level image is not clustered")
    args = (rgb, cls.clusters, cls.water_clusters, cls.mixed_clusters, cls.ink_clusters)
    assert _same(chart.classify_pixels(*args),
                 chart.classify_pixels(*args, beta=chart.pixel_blueness(rgb))), name


def test_colour_codes_and_label_counts_are_the_old_ones(classified):
    name, rgb, cls = classified
    rng = np.random.default_rng(7)
    for img in (rgb, rgb[::-1, ::2], rng.integers(0, 256, (37, 23, 3)).astype(np.uint8)):
        flat = np.asarray(img).reshape(-1, 3)
        old = (flat[:, 0].astype(np.int32) << 16) | (flat[:, 1].astype(np.int32) << 8) | flat[:, 2]
        assert _same(chart._color_codes(img), old), name
    if cls.clusters is not None:
        lab = cls.clusters.labels.ravel()
        for n in (1, cls.clusters.n_clusters, 40):
            assert _same(chart._label_counts(lab, n), np.bincount(lab, minlength=n)), name


def _sha(a):
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:24]


RECORDED = {  # main at 7056106: load_grid(chart, 10 m/px), sha256 of free and clearance_m
    "maps/charts/benoits_cove.png": ("2ce2973d9ef9ac8422c8bec9", "a2ec4eba57b6753ce0dfcf10"),
    "tests/data/scale/portland_500_chart.png": ("56ec8fa1b8f3ca915f8769ad",
                                                "05e9c045756587203c00a293"),
}


@pytest.mark.parametrize("path", sorted(RECORDED))
def test_grid_matches_the_hashes_recorded_on_main(path):
    g = chart.load_grid(ROOT / path, 10.0)
    assert (_sha(g.free), _sha(g.clearance_m)) == RECORDED[path]


# --- the replaced code, verbatim (main at 7056106, docstrings dropped) ---------------------

def old_distance_px(mask: np.ndarray) -> np.ndarray:
    d = cv2.distanceTransform(mask.astype(np.uint8, copy=False), cv2.DIST_L2,
                              cv2.DIST_MASK_PRECISE)
    return old_exact_float64(d)


def old_exact_float64(d: np.ndarray, scale: float = 1.0) -> np.ndarray:
    out = d.astype(np.float64)
    np.multiply(out, out, out=out)
    np.rint(out, out=out)
    far = out >= 4.0e6
    np.sqrt(out, out=out)
    if far.any():
        out[far] = d[far] * (1.0 - 4e-7)
    if scale != 1.0:
        out *= scale
    return out


def old_l1_envelope(v: np.ndarray) -> np.ndarray:
    out = v
    for axis in (0, 1):
        n = out.shape[axis]
        idx = np.arange(n, dtype=float).reshape((-1, 1) if axis == 0 else (1, -1))
        fwd = np.minimum.accumulate(out - idx, axis=axis)
        fwd += idx
        rev = np.flip(np.minimum.accumulate(np.flip(out + idx, axis), axis=axis), axis)
        rev -= idx
        out = np.minimum(out, np.minimum(fwd, rev, out=fwd))
    return out


def old_lattice_distances_px(land: np.ndarray) -> tuple:
    H, W = land.shape
    on_land = np.zeros((2 * H + 1, 2 * W + 1), np.uint8)
    on_land[1::2, 1::2] = land
    on_land = cv2.dilate(on_land, np.ones((3, 3), np.uint8))
    np.subtract(1, on_land, out=on_land)
    d2 = cv2.distanceTransform(on_land, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    del on_land
    return tuple(old_exact_float64(d2[a::2, b::2], 0.5)
                 for a, b in ((1, 1), (0, 0), (1, 0), (0, 1)))


def old_clearance_nodes_px(free: np.ndarray) -> np.ndarray:
    free = np.asarray(free, dtype=bool)
    land = ~free
    H, W = free.shape
    s2 = np.sqrt(2.0)
    # the half-pixel lattice's exact distances (the largest transform, 4 H W points) in a
    # thread (OpenCV and NumPy release the GIL) while the convex corners are worked out here
    with ThreadPoolExecutor(1, thread_name_prefix="clearance") as pool:
        lattice = pool.submit(old_lattice_distances_px, land)
        # nodes: the exact distance in water; on land minus the distance to the nearest water
        # centre less half a pixel
        v = 0.5 - old_distance_px(land)
        # convex corners of the land: pixel corners with exactly one land pixel among the four
        # around them; the nearest one other than the corner itself
        lp = np.pad(land, 1)
        wp = np.pad(free, 1)
        n_land = (lp[:-1, :-1].astype(np.int8) + lp[:-1, 1:] + lp[1:, :-1] + lp[1:, 1:])
        n_water = (wp[:-1, :-1].astype(np.int8) + wp[:-1, 1:] + wp[1:, :-1] + wp[1:, 1:])
        convex = (n_land == 1) & (n_water >= 1)
        # a corner on the chart's edge is the nearest land of no point on the chart: the cone
        # region beyond it lies outside
        convex[[0, -1], :] = False
        convex[:, [0, -1]] = False
        any_convex = bool(convex.any())
        if not any_convex:
            s_far = np.zeros((H + 1, W + 1))
        else:
            r_other = old_distance_px(~convex)
            cp = np.pad(convex, 1)
            ring1 = cp[:-2, 1:-1] | cp[2:, 1:-1] | cp[1:-1, :-2] | cp[1:-1, 2:]
            ring2 = cp[:-2, :-2] | cp[:-2, 2:] | cp[2:, :-2] | cp[2:, 2:]
            r_other[convex] = np.where(ring1[convex], 1.0, np.where(ring2[convex], s2, 2.0))
            s_far = cone_far_px(np.maximum(r_other, 6.0))
            near = r_other <= 6.0 + 1e-9
            s_far[near] = _cone_overshoot_bound(r_other[near])
        dn, dc, dv, dh = lattice.result()
    np.copyto(v, dn, where=free)
    if any_convex:
        # a corner farther than d(z0) + sqrt 2 is no point's nearest land in the quarter
        s_far[r_other > dc + s2 + 1e-3] = 0.0
    # slack at every lattice point: the largest over-read bound of the water quarters around
    # it (a quarter of pixel P at its corner z0 has the bound s_far(z0) at its four
    # vertices; where z0 is a convex corner and the land pixel lies across z0 from P, also
    # CONE_APEX_PX at its three other vertices)
    sc = np.where(n_water > 0, s_far, 0.0)
    m = np.maximum(s_far[:-1], s_far[1:])  # (H, W+1): the two ends of a vertical edge
    sn = np.maximum(m[:, :-1], m[:, 1:])
    sn[land] = 0.0
    water_beside = np.zeros((H, W + 1), bool)
    water_beside[:, :-1] |= free
    water_beside[:, 1:] |= free
    m[~water_beside] = 0.0
    sv = m
    m = np.maximum(s_far[:, :-1], s_far[:, 1:])  # (H+1, W): of a horizontal edge
    water_beside = np.zeros((H + 1, W), bool)
    water_beside[:-1] |= free
    water_beside[1:] |= free
    m[~water_beside] = 0.0
    sh = m
    del m, water_beside, s_far
    ci, cj = np.nonzero(convex)
    for dr in (0, 1):
        for dcol in (0, 1):
            r, c = ci - dr, cj - dcol  # pixel (r, c) has the convex corner at (dr, dcol)
            ok = (r >= 0) & (r < H) & (c >= 0) & (c < W)
            r, c = r[ok], c[ok]
            ra, ca = r + 2 * dr - 1, c + 2 * dcol - 1  # the pixel across the corner
            inside = (ra >= 0) & (ra < H) & (ca >= 0) & (ca < W)
            keep = np.zeros(r.shape, bool)
            keep[inside] = land[ra[inside], ca[inside]]
            keep &= free[r, c]
            r, c = r[keep], c[keep]
            if r.size:
                sn[r, c] = np.maximum(sn[r, c], CONE_APEX_PX)
                sv[r, c + dcol] = np.maximum(sv[r, c + dcol], CONE_APEX_PX)
                sh[r + dr, c] = np.maximum(sh[r + dr, c], CONE_APEX_PX)
    dn -= sn  # now the interpolant's ceilings at the lattice points
    dc -= sc
    dv -= sv
    dh -= sh
    tn, tc, tv, th = dn, dc, dv, dh
    del sn, sc, sv, sh
    # the half-pixel band outside the outermost centres holds the edge value: a lattice point
    # on the chart's edge bounds the interpolant at its projection (top/bottom, then sides)
    for i in (0, -1):
        np.minimum(tn[i], th[i], out=tn[i])
        np.minimum(tv[i], tc[i], out=tv[i])
    for j in (0, -1):
        np.minimum(tn[:, j], tv[:, j], out=tn[:, j])
        np.minimum(th[:, j], tc[:, j], out=th[:, j])
    # lower every node by the largest excess of the bounds it takes part in (itself, the
    # edge points and corners between it and its neighbours): each mean then drops by at
    # least its own excess
    drop = np.maximum(v - tn, 0.0)
    x = 0.5 * (v[:, :-1] + v[:, 1:]) - tv[:, 1:W]
    np.maximum(drop[:, :-1], x, out=drop[:, :-1])
    np.maximum(drop[:, 1:], x, out=drop[:, 1:])
    x = 0.5 * (v[:-1] + v[1:]) - th[1:H]
    np.maximum(drop[:-1], x, out=drop[:-1])
    np.maximum(drop[1:], x, out=drop[1:])
    x = 0.25 * (v[:-1, :-1] + v[:-1, 1:] + v[1:, :-1] + v[1:, 1:]) - tc[1:H, 1:W]
    for view in (drop[:-1, :-1], drop[:-1, 1:], drop[1:, :-1], drop[1:, 1:]):
        np.maximum(view, x, out=view)
    v -= drop
    # axis neighbours at most 1 px apart (lowering keeps every bound above)
    return old_l1_envelope(v)


def old_cluster_survival(clusters: ColorClusters) -> np.ndarray:
    k = clusters.n_clusters
    out = np.ones(k)
    for j in range(k):
        m = (clusters.labels == j).astype(np.uint8)
        n = int(m.sum())
        if n:
            out[j] = cv2.morphologyEx(m, cv2.MORPH_OPEN, _K3).sum() / n
    return out


def old_shore_luma_profile(luma: np.ndarray, water: np.ndarray, max_px: int = 3) -> dict:
    w8 = np.asarray(water, dtype=np.uint8)
    dw = np.round(cv2.distanceTransform(w8, cv2.DIST_L2, 3))
    dl = np.round(cv2.distanceTransform(1 - w8, cv2.DIST_L2, 3))
    sd = np.where(w8 > 0, dw, -dl).astype(np.int32)
    out = {}
    for d in [*range(-max_px, 0), *range(1, max_px + 1)]:
        sel = sd == d
        out[d] = float(np.median(luma[sel])) if sel.sum() >= 20 else float("nan")
    return out


def old_fill_ink(water: np.ndarray, ink: np.ndarray, labels: np.ndarray | None = None
             ) -> np.ndarray:
    water = np.asarray(water, dtype=bool)
    ink = np.asarray(ink, dtype=bool)
    if not ink.any() or ink.all():
        return water.copy()
    if labels is None:
        lab = np.where(ink, 0, -1).astype(np.int32)
    else:
        lab = np.where(ink, np.asarray(labels), -1).astype(np.int32)
    water_px = water & ~ink
    land_px = ~water & ~ink
    touch = np.zeros_like(ink)
    for dr, dc in _AXES4:
        touch |= _neighbour(water_px, dr, dc, False)
    facing = ink & touch  # ink on the water's face
    shielded = ink & ~touch
    for dr, dc in _AXES4:
        other = _neighbour(lab, dr, dc, -2) != lab
        shielded &= ~(_neighbour(facing, dr, dc, False) & other)
    # the exception: a one-colour 1-px line leaving the pixel into the water (ink of its
    # colour INK_LINE_PX along one direction with non-ink water beside it all the way), the
    # pixel not flanked by a tip of ink (an islet drawn as a blob of stroke has its arms end
    # one pixel out: such a flank is ink with non-ink water beyond it)
    for dr0, dc0 in _AXES4:
        run = np.ones_like(ink)
        for k in range(1, INK_LINE_PX + 1):
            run &= _neighbour(lab, k * dr0, k * dc0, -2) == lab
            for side in (1, -1):
                run &= _neighbour(water_px, k * dr0 + side * dc0, k * dc0 + side * dr0, False)
        for side in (1, -1):
            ar, ac = side * dc0, side * dr0  # the flank across the line
            flank_ink = _neighbour(ink, ar, ac, False)
            tip = flank_ink & _neighbour(water_px, 2 * ar, 2 * ac, False)
            run &= ~tip
        shielded &= ~run
    far = np.float32(1e9)
    d_water = (cv2.distanceTransform((~water_px).astype(np.uint8), cv2.DIST_L2,
                                     cv2.DIST_MASK_PRECISE) if water_px.any()
               else np.full(water.shape, far, np.float32))
    d_land = (cv2.distanceTransform((~land_px).astype(np.uint8), cv2.DIST_L2,
                                    cv2.DIST_MASK_PRECISE) if land_px.any()
              else np.full(water.shape, far, np.float32))
    decided = ~shielded & (d_water < d_land)
    # the outermost rows and columns (a neat line, a frame) hide what lies under them and
    # have no outer neighbour to judge by: ink there is water only where the pixel just
    # inside it is non-ink water
    H, W = water.shape
    if H > 2 and W > 2:
        inside = np.zeros_like(water)
        inside[1:-1, 1:-1] = water_px[1:-1, 1:-1]
        inside[0, :], inside[-1, :] = inside[1, :], inside[-2, :]
        inside[:, 0], inside[:, -1] = inside[:, 1], inside[:, -2]
        edge = np.zeros_like(water)
        edge[[0, -1], :] = True
        edge[:, [0, -1]] = True
        decided[edge] = inside[edge]
    out = water.copy()
    out[ink] = decided[ink]
    return out


def old_keep_clear_ponds(raw: np.ndarray, free: np.ndarray, beta: np.ndarray, beta_mid: float,
                     beta_water: float, *, min_feature_px: int = MIN_FEATURE_PX) -> np.ndarray:
    raw = np.asarray(raw, dtype=bool)
    free = np.asarray(free, dtype=bool)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(raw.astype(np.uint8), connectivity=4)
    if n <= 1:
        return free
    core = cv2.erode(raw.astype(np.uint8), np.ones((2, 2), np.uint8), anchor=(0, 0),
                     borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    ok = stats[:, cv2.CC_STAT_AREA] >= min_feature_px ** 2
    has_core = np.zeros(n, dtype=bool)
    has_core[lab[core]] = True
    peak = np.full(n, -np.inf)
    np.maximum.at(peak, lab.ravel(), np.asarray(beta, dtype=float).ravel())
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    near_free = cv2.dilate(free.astype(np.uint8), cross).astype(bool)
    touches = np.zeros(n, dtype=bool)
    touches[lab[near_free & raw]] = True
    ok &= has_core & ~touches & (peak >= beta_mid + POND_MIN_BLUENESS * (beta_water - beta_mid))
    ok[0] = False
    return free | ok[lab] if ok.any() else free
