"""maps.kmeans: scikit-learn's k-means in NumPy (the chart's colour clusters)."""

from pathlib import Path

import numpy as np
import pytest

from maps.chart import MAX_CLUSTERS, N_SAMPLE, cluster_colors, read_image, rgb_to_lab
from maps.kmeans import kmeans

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).resolve().parents[1]

# printed charts, JPEG imagery, a binary truth and the bundled chart: the looks the
# pipeline reads (every chart in the repository was compared once: docs/performance.md)
CHARTS = [DATA / "charts" / "sibenik_chart.png", DATA / "charts" / "kvarken_imagery.jpg",
          DATA / "charts" / "chiloe_ancud_islets_chart.png",
          DATA / "charts" / "stockholm_truth.png", ROOT / "maps" / "charts" / "benoits_cove.png"]


def _sample(path, seed):
    """The pixel sample and k-means seed exactly as maps.chart.cluster_colors draws them."""
    rgb = read_image(path)
    flat = rgb.reshape(-1, 3)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(flat), size=min(N_SAMPLE, len(flat)))
    codes = ((flat[idx, 0].astype(np.int32) << 16) | (flat[idx, 1].astype(np.int32) << 8)
             | flat[idx, 2])
    k = max(1, min(MAX_CLUSTERS, len(np.unique(codes))))
    return rgb_to_lab(flat[idx]), k, int(rng.integers(0, 2**31 - 1))


@pytest.mark.parametrize("path", CHARTS, ids=lambda p: p.name)
@pytest.mark.parametrize("seed", [0, 7])
def test_same_centres_as_scikit_learn(path, seed):
    """The centres scikit-learn's KMeans gave (as maps.chart called it, one thread) are
    reproduced to the bit, so every chart keeps its grid."""
    cluster = pytest.importorskip("sklearn.cluster")
    from threadpoolctl import threadpool_limits

    sample, k, km_seed = _sample(path, seed)
    if k == 1:
        pytest.skip("one colour in the sample")
    with threadpool_limits(1):
        want = cluster.KMeans(n_clusters=k, n_init=2, max_iter=100,
                              random_state=km_seed).fit(sample).cluster_centers_
    got = kmeans(sample, k, n_init=2, max_iter=100, seed=km_seed)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_array_equal(got, want)


def test_same_seed_same_centres_and_seed_matters():
    sample, k, _ = _sample(CHARTS[1], 0)
    a = kmeans(sample, k, seed=3)
    np.testing.assert_array_equal(a, kmeans(sample, k, seed=3))
    # the input is not modified (the centring works on a copy)
    np.testing.assert_array_equal(sample, _sample(CHARTS[1], 0)[0])
    assert any(not np.array_equal(a, kmeans(sample, k, seed=s)) for s in range(4, 12))


def test_separated_blobs_give_their_means():
    rng = np.random.default_rng(1)
    means = np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0], [0.0, 60.0, 10.0]])
    pts = np.concatenate([m + rng.normal(0, 1, (300, 3)) for m in means])
    got = kmeans(pts, 3, seed=0)
    order = [int(np.argmin(np.linalg.norm(got - m, axis=1))) for m in means]
    assert sorted(order) == [0, 1, 2]
    for m, j in zip(means, order):
        blob = pts[np.linalg.norm(pts - m, axis=1) < 10]
        np.testing.assert_allclose(got[j], blob.mean(0), atol=1e-3)


def test_as_many_clusters_as_distinct_points():
    """k equal to the number of distinct colours (heavily duplicated): every colour is a
    centre (no cluster left empty or doubled)."""
    colours = np.array([[10.0, 0, 0], [20.0, 5, 5], [90.0, -3, 40], [55.0, 20, -20]])
    pts = np.repeat(colours, [500, 3, 40, 1], axis=0)
    got = kmeans(pts, 4, seed=2)
    np.testing.assert_allclose(np.sort(got, axis=0), np.sort(colours.astype(np.float32),
                                                              axis=0), atol=1e-4)


def test_empty_cluster_moves_to_the_farthest_point():
    """A centre that loses all its points is moved to the point farthest from its centre."""
    from maps.kmeans import _update

    X = np.array([[0, 0, 0], [1, 0, 0], [10, 0, 0]], dtype=np.float32)
    labels = np.array([0, 0, 0], dtype=np.int32)
    centers = np.array([[0, 0, 0], [100, 0, 0]], dtype=np.float32)
    new = _update(X, labels, centers)
    np.testing.assert_allclose(new, [[0.5, 0, 0], [10, 0, 0]])


@pytest.mark.parametrize("k", [0, 5])
def test_bad_k_is_an_error(k):
    with pytest.raises(ValueError, match="1 <= k"):
        kmeans(np.zeros((4, 3)), k)


def test_cluster_colors_imports_no_scikit_learn():
    """The chart stage does not import scikit-learn (1.2-1.5 s of the default run)."""
    import subprocess
    import sys

    code = ("import sys; import numpy as np; from maps.chart import cluster_colors, read_image;"
            f"cluster_colors(read_image({str(CHARTS[-1])!r}), rng=np.random.default_rng(0));"
            "print('sklearn' in sys.modules, 'pandas' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["False", "False"]


def test_cluster_colors_still_clusters_a_chart():
    cl = cluster_colors(read_image(CHARTS[-1]), rng=np.random.default_rng(0))
    assert 2 <= cl.n_clusters <= MAX_CLUSTERS and abs(cl.fraction.sum() - 1) < 1e-9
