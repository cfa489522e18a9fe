"""Clamped B-spline paths from control points (paper Eq. 4-6).

A path is a clamped B-spline of order K (degree K - 1; K = 4 is cubic) over the control
polygon ``start, free_1, ..., free_n, goal``. Start and goal are fixed; the ``n`` free
control points are the search's genome, flattened ``[x1, y1, z1, x2, y2, z2, ...]``.

How the paper's "5 control points" map onto this: the paper sets "the number of control
points for each B-spline path" to 5 and makes the control points the elements of the
solution vector (Eq. 6). Start and goal are not decision variables, so we read the 5 as the
free control points between them (``PlannerSettings.control_points = 5``): the control
polygon has 7 points and the genome 15 numbers. More free points (a winding channel) only
change ``control_points``.

Knots: clamped uniform, ``K`` zeros, ``n_ctrl - K`` uniformly spaced interior knots, ``K``
ones, so the curve starts at the first control point and ends at the last (endpoint
interpolation) and the basis functions sum to one (partition of unity). With fewer control
points than K the order is lowered to ``n_ctrl`` (a Bezier curve of the whole polygon).

Samples are parameter-uniform: ``u_s = s / (n_samples - 1)``; the basis matrix
``B (n_samples, n_ctrl)`` is computed once (Cox-de Boor) and the samples of every member
are ``B @ ctrl``.
"""

from __future__ import annotations

import math

import numpy as np

from maps.errors import InputError


def effective_order(n_ctrl: int, order: int = 4) -> int:
    """The spline order used for ``n_ctrl`` control points: ``min(order, n_ctrl)``."""
    if n_ctrl < 2:
        raise InputError(f"a B-spline needs >= 2 control points, got n_ctrl={n_ctrl}")
    if order < 2:
        raise InputError(f"spline order must be >= 2 (2 = polyline), got order={order}")
    return min(int(order), int(n_ctrl))


def clamped_knots(n_ctrl: int, order: int = 4) -> np.ndarray:
    """Clamped uniform knot vector on [0, 1], length ``n_ctrl + K`` (K the effective order)."""
    k = effective_order(n_ctrl, order)
    n_inner = n_ctrl - k
    inner = np.arange(1, n_inner + 1) / (n_inner + 1)
    return np.concatenate([np.zeros(k), inner, np.ones(k)])


def basis_at(u, n_ctrl: int, order: int = 4) -> np.ndarray:
    """B-spline basis B_{i,K}(u), ``u`` (m,) in [0, 1] -> (m, n_ctrl).

    De Boor's triangle (the Cox-de Boor recursion restricted to the K functions that are
    nonzero on each sample's knot span), vectorised over the samples: O(m K^2) work, so
    long paths with many control points cost no more per sample than short ones. At
    u = 1 the last basis function is 1 (the clamped curve ends on the last point).
    """
    u = np.atleast_1d(np.asarray(u, dtype=float))
    if np.any((u < 0.0) | (u > 1.0)) or not np.all(np.isfinite(u)):
        raise InputError("spline parameter u must lie in [0, 1]")
    first, vals = basis_band(u, n_ctrl, order)
    out = np.zeros((u.size, int(n_ctrl)))
    rows = np.arange(u.size)
    for r in range(vals.shape[1]):
        out[rows, first + r] = vals[:, r]
    return out


def basis_band(u, n_ctrl: int, order: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The nonzero band of the basis at ``u`` (m,) in [0, 1]: (first (m,) int, values
    (m, K)), ``basis_at(u)[j, first[j] + r] == values[j, r]``."""
    u = np.atleast_1d(np.asarray(u, dtype=float))
    k = effective_order(n_ctrl, order)
    t = clamped_knots(n_ctrl, order)
    n_ctrl = int(n_ctrl)
    # the knot span: t[i] <= u < t[i + 1], i in [k - 1, n_ctrl - 1]; u = 1 -> the last one
    span = np.clip(np.searchsorted(t, u, side="right") - 1, k - 1, n_ctrl - 1)
    N = np.zeros((u.size, k))
    N[:, 0] = 1.0
    left = np.zeros((u.size, k))
    right = np.zeros((u.size, k))
    for j in range(1, k):
        left[:, j] = u - t[span + 1 - j]
        right[:, j] = t[span + j] - u
        saved = np.zeros(u.size)
        for r in range(j):
            den = right[:, r + 1] + left[:, j - r]
            temp = np.divide(N[:, r], den, out=np.zeros(u.size), where=den != 0)
            N[:, r] = saved + right[:, r + 1] * temp
            saved = left[:, j - r] * temp
        N[:, j] = saved
    return span - (k - 1), N


def clamped_basis(n_ctrl: int, n_samples: int, order: int = 4) -> np.ndarray:
    """Basis matrix at ``n_samples`` parameter-uniform samples: (n_samples, n_ctrl).

    Rows sum to 1; row 0 is (1, 0, ..., 0) and the last row (0, ..., 0, 1).
    """
    if n_samples < 2:
        raise InputError(f"n_samples must be >= 2, got {n_samples}")
    return basis_at(np.linspace(0.0, 1.0, int(n_samples)), n_ctrl, order)


def control_polygon(start, goal, free_ctrl) -> np.ndarray:
    """Full control polygon(s) ``start, free..., goal``.

    Args:
        start, goal: (3,) xyz in metres.
        free_ctrl: (n_free, 3), or flat genomes (..., 3 n_free).

    Returns:
        (n_free + 2, 3), or (..., n_free + 2, 3) for a batch of flat genomes.
    """
    start = np.asarray(start, dtype=float).reshape(3)
    goal = np.asarray(goal, dtype=float).reshape(3)
    free = np.asarray(free_ctrl, dtype=float)
    if free.ndim >= 1 and free.shape[-1] != 3:
        if free.shape[-1] % 3:
            raise InputError(f"flat genome length {free.shape[-1]} is not a multiple of 3")
        free = free.reshape(free.shape[:-1] + (free.shape[-1] // 3, 3))
    if free.ndim < 2:
        free = free.reshape(-1, 3)
    batch = free.shape[:-2]
    s = np.broadcast_to(start, batch + (1, 3))
    g = np.broadcast_to(goal, batch + (1, 3))
    return np.concatenate([s, free, g], axis=-2)


def spline_samples(basis: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
    """Samples ``B @ ctrl``: basis (S, n_ctrl), ctrl (..., n_ctrl, 3) -> (..., S, 3)."""
    return np.einsum("sk,...kd->...sd", basis, ctrl)


def n_samples_for(start, goal, spacing_m: float, *, detour: float = 2.0,
                  n_min: int = 32, n_max: int = 2048) -> int:
    """How many parameter-uniform samples a path from start to goal gets.

    The samples are meant to be at most ``spacing_m`` apart (docs/model.md: the safety
    distance, so that no gap between two samples clear of land lets a path cut a corner).
    Paths are assumed up to ``detour`` times the straight start-goal distance (a path
    around a headland is rarely longer); the final check re-evaluates the best path
    densified to 2 m, so a longer path is still judged correctly.
    """
    d = float(np.linalg.norm(np.asarray(goal, float) - np.asarray(start, float)))
    if not spacing_m > 0:
        raise InputError(f"sample spacing must be > 0 m, got {spacing_m}")
    n = int(math.ceil(detour * d / spacing_m)) + 1
    return int(min(max(n, n_min), n_max))


def fit_free_ctrl(polyline, start, goal, n_free: int, order: int = 4,
                  n_fit: int | None = None, n_iter: int = 3) -> np.ndarray:
    """Free control points whose spline best fits a polyline (least squares on the basis).

    The polyline (M >= 2, 3) is resampled at ``n_fit`` points uniform in arc length
    (default: 200, or 8 per control point when that is more), matched to spline
    parameters (first by arc-length fraction, then ``n_iter`` times by each point's
    nearest of 4 ``n_fit`` spline samples, kept monotone); start and goal stay fixed.
    Returns (n_free, 3). Used to seed the search from reference routes and for
    refinement.
    """
    from scipy.spatial import cKDTree

    poly = np.asarray(polyline, dtype=float)
    if poly.ndim != 2 or poly.shape[1] != 3 or poly.shape[0] < 2:
        raise InputError(f"polyline must have shape (M >= 2, 3), got {poly.shape}")
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        raise InputError("polyline has zero length")
    n_ctrl = int(n_free) + 2
    n_fit = max(200, 8 * n_ctrl) if n_fit is None else int(n_fit)
    q = np.linspace(0.0, s[-1], n_fit)
    target = np.stack([np.interp(q, s, poly[:, d]) for d in range(3)], axis=1)
    start = np.asarray(start, float).reshape(3)
    goal = np.asarray(goal, float).reshape(3)
    u = q / s[-1]  # first guess: arc length fraction = spline parameter
    dense_u = np.linspace(0.0, 1.0, 4 * n_fit)
    for it in range(n_iter + 1):
        free = _least_squares_free(u, target, start, goal, n_ctrl, order)
        if it == n_iter:
            break
        # re-parameterise: each target point takes the parameter of its nearest spline
        # sample (kept monotone), then fit again
        curve = spline_at(dense_u, control_polygon(start, goal, free), order)
        u = np.maximum.accumulate(dense_u[cKDTree(curve).query(target)[1]])
        u[0], u[-1] = 0.0, 1.0
    return free


def spline_at(u, ctrl, order: int = 4) -> np.ndarray:
    """Points of the clamped spline of ``ctrl`` (n_ctrl, 3) at parameters ``u`` (m,):
    (m, 3), from the basis band (:func:`basis_band`; O(m K), whatever n_ctrl)."""
    ctrl = np.asarray(ctrl, dtype=float)
    first, vals = basis_band(u, ctrl.shape[0], order)
    out = vals[:, 0, None] * ctrl[first]
    for r in range(1, vals.shape[1]):
        out += vals[:, r, None] * ctrl[first + r]
    return out


def spline_at_fast(u, ctrl, order: int = 4) -> np.ndarray:
    """:func:`spline_at` by SciPy's compiled evaluator (``scipy.interpolate.BSpline`` on
    the same clamped knots): the same points to rounding (~1e-15 relative, not bit for
    bit), several times faster on long curves. For measurements whose value is only
    compared (a fit's deviation from its route), not for the path itself."""
    from scipy.interpolate import BSpline

    ctrl = np.asarray(ctrl, dtype=float)
    u = np.atleast_1d(np.asarray(u, dtype=float))
    k = effective_order(ctrl.shape[0], order)
    return BSpline(clamped_knots(ctrl.shape[0], order), ctrl, k - 1, extrapolate=False)(u)


def _least_squares_free(u, target, start, goal, n_ctrl: int, order: int) -> np.ndarray:
    """The free control points (n_ctrl - 2, 3) minimising sum |B(u) ctrl - target|^2 with
    the end points fixed: the banded normal equations (a ridge of 1e-12 of their scale
    keeps a span with no target point determined)."""
    first, vals = basis_band(u, n_ctrl, order)
    m, k = vals.shape
    n = int(n_ctrl)
    BtB = np.zeros((n, n))
    for a in range(k):
        for b in range(k):
            np.add.at(BtB, (first + a, first + b), vals[:, a] * vals[:, b])
    Bt_t = np.zeros((n, 3))
    for a in range(k):
        np.add.at(Bt_t, first + a, vals[:, a, None] * target)
    inner = slice(1, n - 1)
    rhs = Bt_t[inner] - np.outer(BtB[inner, 0], start) - np.outer(BtB[inner, n - 1], goal)
    A = BtB[inner, inner]
    A[np.diag_indices(n - 2)] += 1e-12 * max(float(np.trace(A)) / max(n - 2, 1), 1e-300)
    # symmetric with k - 1 diagonals either side: the banded Cholesky solve, O(n k^2)
    from scipy.linalg import solveh_banded

    w = k - 1
    ab = np.zeros((w + 1, n - 2))
    for d in range(w + 1):
        ab[w - d, d:] = np.diagonal(A, d)
    try:
        return solveh_banded(ab, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(A, rhs, rcond=None)[0]
