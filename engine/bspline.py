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
    """B-spline basis B_{i,K}(u) by Cox-de Boor, ``u`` (m,) in [0, 1] -> (m, n_ctrl).

    At u = 1 the last basis function is 1 (the clamped curve ends on the last point).
    """
    u = np.atleast_1d(np.asarray(u, dtype=float))
    if np.any((u < 0.0) | (u > 1.0)) or not np.all(np.isfinite(u)):
        raise InputError("spline parameter u must lie in [0, 1]")
    k = effective_order(n_ctrl, order)
    t = clamped_knots(n_ctrl, order)
    m = t.size - 1  # number of order-1 intervals
    # order 1: indicator of [t_i, t_{i+1}); u = 1 goes to the last non-empty interval
    N = np.zeros((u.size, m))
    for i in range(m):
        if t[i] < t[i + 1]:
            N[:, i] = (u >= t[i]) & (u < t[i + 1])
    last = np.max(np.nonzero(t[:-1] < t[1:])[0])
    N[u >= 1.0, :] = 0.0
    N[u >= 1.0, last] = 1.0
    for q in range(2, k + 1):  # raise the order: N_{i,q} from N_{i,q-1}, N_{i+1,q-1}
        Nq = np.zeros((u.size, m - q + 1))
        for i in range(m - q + 1):
            d1 = t[i + q - 1] - t[i]
            d2 = t[i + q] - t[i + 1]
            a = (u - t[i]) / d1 * N[:, i] if d1 > 0 else 0.0
            b = (t[i + q] - u) / d2 * N[:, i + 1] if d2 > 0 else 0.0
            Nq[:, i] = a + b
        N = Nq
    return N  # (m - k + 1) = n_ctrl columns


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
                  n_fit: int = 200, n_iter: int = 3) -> np.ndarray:
    """Free control points whose spline best fits a polyline (least squares on the basis).

    The polyline (M >= 2, 3) is resampled at ``n_fit`` points uniform in arc length, matched
    to spline parameters (first by arc-length fraction, then ``n_iter`` times by each
    point's nearest spline sample); start and goal stay fixed. Returns (n_free, 3).
    Useful to seed the search from the reference planner's path and for refinement.
    """
    poly = np.asarray(polyline, dtype=float)
    if poly.ndim != 2 or poly.shape[1] != 3 or poly.shape[0] < 2:
        raise InputError(f"polyline must have shape (M >= 2, 3), got {poly.shape}")
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        raise InputError("polyline has zero length")
    q = np.linspace(0.0, s[-1], n_fit)
    target = np.stack([np.interp(q, s, poly[:, d]) for d in range(3)], axis=1)
    start = np.asarray(start, float).reshape(3)
    goal = np.asarray(goal, float).reshape(3)
    n_ctrl = n_free + 2
    u = q / s[-1]  # first guess: arc length fraction = spline parameter
    dense_u = np.linspace(0.0, 1.0, 8 * n_fit)
    dense_B = basis_at(dense_u, n_ctrl, order)
    for it in range(n_iter + 1):
        B = basis_at(u, n_ctrl, order)
        rhs = target - np.outer(B[:, 0], start) - np.outer(B[:, -1], goal)
        free, *_ = np.linalg.lstsq(B[:, 1:-1], rhs, rcond=None)
        if it == n_iter:
            break
        # re-parameterise: each target point takes the parameter of its nearest spline
        # sample (kept monotone), then fit again
        curve = dense_B @ control_polygon(start, goal, free)
        d2 = sum((target[:, None, d] - curve[None, :, d]) ** 2 for d in range(3))
        u = np.maximum.accumulate(dense_u[np.argmin(d2, axis=1)])
        u[0], u[-1] = 0.0, 1.0
    return free
