"""k-means (k-means++ seeding, Lloyd iterations) in NumPy, for the chart's colour clusters.

It follows scikit-learn's ``KMeans(init="k-means++", algorithm="lloyd")`` (1.3-1.9) step for
step, seeded the same way (a ``numpy.random.RandomState`` of the same integer seed), so a
chart's clusters, and so its grid, are the ones scikit-learn's k-means gave (see
tests/test_maps_kmeans.py and docs/performance.md's start-up section): the greedy k-means++
seeding with 2 + ln k candidates per centre, the data centred on its mean, Lloyd
iterations until the labels repeat or the centres move less than ``tol`` times the mean
variance, empty clusters moved to the farthest points, and of ``n_init`` runs the one of
least inertia (a later run only replaces an earlier one that clusters differently).

Importing scikit-learn costs 1.2-1.5 s (``sklearn.cluster`` pulls in scipy.stats and
pandas); this module imports NumPy only, and a 20 000-point, 8-cluster fit takes a few
milliseconds.
"""

from __future__ import annotations

import numpy as np


def _sq_distances_upcast(points: np.ndarray, data64: np.ndarray, data_sq64: np.ndarray
                         ) -> np.ndarray:
    """(m, n) float32 squared distances of ``points`` to the rows of ``data64`` (float64,
    squared norms ``data_sq64``), computed in float64."""
    p = points.astype(np.float64)
    d = -2.0 * (p @ data64.T)
    d += np.einsum("ij,ij->i", p, p)[:, None]
    d += data_sq64[None, :]
    return np.maximum(d.astype(np.float32), np.float32(0))


def kmeans_plusplus(X: np.ndarray, k: int, rs: np.random.RandomState) -> np.ndarray:
    """Greedy k-means++ seeding of ``k`` centres from the rows of ``X`` (float32, (n, d))."""
    n = X.shape[0]
    w = np.ones(n, dtype=X.dtype)
    X64 = X.astype(np.float64)
    x_sq = np.einsum("ij,ij->i", X64, X64)
    n_trials = 2 + int(np.log(k))
    centers = np.empty((k, X.shape[1]), dtype=X.dtype)
    first = rs.choice(n, p=w / w.sum())
    centers[0] = X[first]
    closest = _sq_distances_upcast(centers[0:1], X64, x_sq)[0]
    pot = closest @ w
    for c in range(1, k):
        vals = rs.uniform(size=n_trials) * pot
        cand = np.searchsorted(np.cumsum(w * closest), vals)
        np.clip(cand, None, closest.size - 1, out=cand)
        d = _sq_distances_upcast(X[cand], X64, x_sq)
        np.minimum(closest, d, out=d)
        pots = d @ w.reshape(-1, 1)
        best = int(np.argmin(pots))
        pot = pots[best]
        closest = d[best]
        centers[c] = X[cand[best]]
    return centers


def _assign(X: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Nearest centre of every row (float32 ||c||^2 - 2 x.c, first index on a tie)."""
    c_sq = np.einsum("ij,ij->i", centers, centers)
    d = c_sq[None, :] + np.float32(-2.0) * (X @ centers.T)
    return np.argmin(d, axis=1).astype(np.int32)


def _update(X: np.ndarray, labels: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """The M step: the clusters' means (empty clusters moved to the farthest points)."""
    k, f = centers.shape
    weight = np.bincount(labels, minlength=k).astype(X.dtype)
    sums = np.zeros((k, f), dtype=X.dtype)
    np.add.at(sums, labels, X)  # float32, in sample order (as scikit-learn's one thread)
    empty = np.flatnonzero(weight == 0)
    if len(empty):
        dist = ((X - centers[labels]) ** 2).sum(axis=1)
        if dist.max() > 0:
            far = np.argpartition(dist, -len(empty))[:-len(empty) - 1:-1]
            for new, i in zip(empty, far):
                old = labels[i]
                sums[old] -= X[i]
                sums[new] = X[i]
                weight[new] = 1
                weight[old] -= 1
    out = sums.copy()
    full = weight > 0
    out[full] = sums[full] * (np.float32(1.0) / weight[full])[:, None]
    out[~full] = out[int(np.argmax(weight))]  # still empty: on the biggest cluster's centre
    return out


def _lloyd(X: np.ndarray, centers: np.ndarray, max_iter: int, tol: float
           ) -> tuple[np.ndarray, np.ndarray, float]:
    """One Lloyd run from ``centers``: (labels, centres, inertia)."""
    labels_old = np.full(X.shape[0], -1, dtype=np.int32)
    strict = False
    for _ in range(max_iter):
        labels = _assign(X, centers)
        new = _update(X, labels, centers)
        shift = np.sqrt(((new - centers) ** 2).sum(1, dtype=X.dtype))
        centers = new
        if np.array_equal(labels, labels_old):
            strict = True
            break
        if (shift ** 2).sum() <= tol:
            break
        labels_old = labels
    if not strict:
        labels = _assign(X, centers)
    inertia = float(np.cumsum(((X - centers[labels]) ** 2).sum(1))[-1])  # float32, in order
    return labels, centers, inertia


def _same_clustering(a: np.ndarray, b: np.ndarray, k: int) -> bool:
    """Whether two labellings are one up to a permutation of the labels."""
    mapping = np.full(k, -1, dtype=np.int64)
    first = np.unique(a, return_index=True)
    mapping[first[0]] = b[first[1]]
    return bool(np.array_equal(mapping[a], b))


def kmeans(X, k: int, *, n_init: int = 2, max_iter: int = 100, tol: float = 1e-4,
           seed: int = 0) -> np.ndarray:
    """k-means centres of the rows of ``X``.

    Args:
        X: (n, d) points (computed in float32, as the chart's CIELAB samples are).
        k: number of clusters, 1 <= k <= n.
        n_init: seedings tried; the run of least inertia is kept.
        max_iter: Lloyd iterations per run at most.
        tol: convergence when the centres' squared shift is at most this times the mean
            per-feature variance of ``X``.
        seed: seeds ``numpy.random.RandomState``; same X and seed, same centres.

    Returns:
        (k, d) float32 centres.
    """
    X = np.array(X, dtype=np.float32, order="C", copy=True)
    if X.ndim != 2 or not 1 <= int(k) <= X.shape[0]:
        raise ValueError(f"kmeans: need 1 <= k <= n points, got k={k} for {X.shape}")
    k = int(k)
    tol_abs = float(np.mean(np.var(X, axis=0)) * tol)
    mean = X.mean(axis=0)
    X -= mean
    rs = np.random.RandomState(seed)
    best = None
    for _ in range(max(1, int(n_init))):
        init = kmeans_plusplus(X, k, rs)
        labels, centers, inertia = _lloyd(X, init, int(max_iter), tol_abs)
        if best is None or (inertia < best[2] and not _same_clustering(labels, best[0], k)):
            best = (labels, centers, inertia)
    return best[1] + mean
