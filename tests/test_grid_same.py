"""The chart -> grid stage after its speed-up (brief grid25) gives the same grid, bit for bit.

Each function that was rewritten for speed is checked against the code it replaced (main at
7056106): the small ones against verbatim copies (the ``old_*`` functions at the end of this
file, docstrings dropped), the clearance field, its L1 envelope, the ink fill and the ponds against digests of what
main's code returned on the same inputs (tests/data/grid_same_recorded.json, written by
tests/data/grid_same_recorded.py from main's code), on real charts: the 2000 px bench chart, a coast that was never looked at while
tuning (helgeland: printed chart and JPEG imagery, which takes the shore-ridge path), the
bundled default chart, and random masks. The whole grid (free mask and clearance) of the
default chart and of the 500 px bench chart is also held to the hashes recorded on main.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from maps import chart, grid
from maps.chart import _K3, ColorClusters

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


def _digest(a) -> str:
    """sha256 of an array's dtype, shape and bytes (24 hex digits)."""
    a = np.ascontiguousarray(a)
    head = f"{a.dtype.str}{a.shape}".encode()
    return hashlib.sha256(head + a.tobytes()).hexdigest()[:24]


def random_free_masks():
    """(trial, free mask): blobs of land (smoothed noise) with single-pixel islets and holes."""
    rng = np.random.default_rng(25)
    for trial in range(12):
        H, W = (int(v) for v in rng.integers(3, 90, 2))
        noise = cv2.GaussianBlur(rng.random((H, W)), (0, 0), float(rng.uniform(0.5, 4)))
        free = noise > np.quantile(noise, rng.uniform(0.2, 0.8))
        free ^= rng.random((H, W)) < 0.02
        if free.all() or not free.any():
            continue
        yield trial, free


def far_free_mask():
    """Corners farther than 2000 px from the one convex corner, which is their nearest land
    (no exactly recovered square: the float32 branch of the cone bound)."""
    free = np.ones((4100, 3), bool)
    free[0, 0] = False
    return free


def chart_ink(cls):
    ink = cls.ink_clusters[cls.clusters.labels]
    if not ink.any():  # imagery has no ink: give it the thin clusters' pixels as ink
        ink = chart.cluster_survival(cls.clusters)[cls.clusters.labels] < 0.9
    return ink


def random_ink_cases():
    """(trial, water, ink, labels) on small random masks."""
    rng = np.random.default_rng(11)
    for trial in range(300):
        H, W = (int(v) for v in rng.integers(1, 30, 2))
        water = rng.random((H, W)) < rng.random()
        ink = rng.random((H, W)) < 0.6 * rng.random()
        labels = rng.integers(0, 3, (H, W)).astype(np.int32)
        yield trial, water, ink, labels


RECORDED_FILE = ROOT / "tests/data/grid_same_recorded.json"


@pytest.fixture(scope="module")
def recorded():
    """Digests of what main's (7056106) clearance_nodes_px, _l1_envelope, fill_ink and
    keep_clear_ponds returned on these
    inputs (tools: tests/data/grid_same_recorded.py wrote them from main's code)."""
    return json.loads(RECORDED_FILE.read_text())


def test_clearance_nodes_are_the_old_bits(classified, recorded):
    name, _, cls = classified
    assert _digest(grid.clearance_nodes_px(cls.free)) == recorded[f"clearance/{name}"], name


def test_clearance_nodes_on_random_masks_are_the_old_bits(recorded):
    for trial, free in random_free_masks():
        assert _digest(grid.clearance_nodes_px(free)) == recorded[f"clearance/random/{trial}"]


def test_far_distances_take_the_direct_branch(recorded):
    free = far_free_mask()
    assert _digest(grid.clearance_nodes_px(free)) == recorded["clearance/far"]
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


def l1_input():
    return np.random.default_rng(5).normal(0, 3, (57, 83)).cumsum(0)


def pond_cases(rgb):
    """(key, beta, beta_mid, beta_water) for keep_clear_ponds on a chart."""
    beta = chart.pixel_blueness(rgb)
    for i, (mid, bw) in enumerate(((5.0, 50.0), (float(np.median(beta)), float(beta.max())))):
        yield i, beta, mid, bw


def test_l1_envelope_is_the_old_bits(recorded):
    assert _digest(grid._l1_envelope(l1_input())) == recorded["l1_envelope"]


def test_cluster_survival_is_the_old_value(classified):
    name, _, cls = classified
    assert _same(chart.cluster_survival(cls.clusters), old_cluster_survival(cls.clusters)), name


def test_fill_ink_is_the_old_mask(classified, recorded):
    name, _, cls = classified
    ink = chart_ink(cls)
    for key, labels in (("labels", cls.clusters.labels), ("none", None)):
        got = _digest(chart.fill_ink(cls.raw_water, ink, labels))
        assert got == recorded[f"fill_ink/{name}/{key}"], name


def test_fill_ink_on_random_masks_is_the_old_mask(recorded):
    for trial, water, ink, labels in random_ink_cases():
        for key, lab in (("labels", labels), ("none", None)):
            got = _digest(chart.fill_ink(water, ink, lab))
            assert got == recorded[f"fill_ink/random/{trial}/{key}"], trial


def test_shore_profile_and_ponds_are_the_old_ones(classified, recorded):
    name, rgb, cls = classified
    Y = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    new, old = chart.shore_luma_profile(Y, cls.raw_water), old_shore_luma_profile(Y, cls.raw_water)
    assert new.keys() == old.keys()
    assert all(np.array_equal(new[k], old[k], equal_nan=True) for k in new), name
    for i, beta, mid, bw in pond_cases(rgb):
        got = _digest(chart.keep_clear_ponds(cls.raw_water, cls.free, beta, mid, bw))
        assert got == recorded[f"ponds/{name}/{i}"], name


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
