import numpy as np
import pytest

from engine.bspline import (basis_at, clamped_basis, control_polygon, fit_free_ctrl,
                            n_samples_for, spline_samples)
from maps.errors import InputError


@pytest.mark.parametrize("n_ctrl,order", [(7, 4), (7, 3), (10, 4), (3, 4), (2, 4), (5, 2)])
def test_partition_of_unity_and_endpoints(n_ctrl, order):
    B = clamped_basis(n_ctrl, 57, order)
    assert B.shape == (57, n_ctrl)
    np.testing.assert_allclose(B.sum(axis=1), 1.0, atol=1e-13)
    assert np.all(B >= -1e-15)
    np.testing.assert_allclose(B[0], np.eye(n_ctrl)[0], atol=1e-15)
    np.testing.assert_allclose(B[-1], np.eye(n_ctrl)[-1], atol=1e-15)


def test_straight_polygon_gives_straight_path():
    start, goal = np.array([100.0, 200.0, 5.0]), np.array([900.0, 1400.0, 45.0])
    # free points on the segment, unevenly placed: the spline still lies on the line
    s = np.array([0.1, 0.15, 0.5, 0.8, 0.95])
    free = start + s[:, None] * (goal - start)
    ctrl = control_polygon(start, goal, free)
    xyz = spline_samples(clamped_basis(7, 101), ctrl)
    d = goal - start
    rel = xyz - start
    cross = np.cross(rel, d) / np.linalg.norm(d)
    assert np.max(np.abs(cross)) < 1e-9
    np.testing.assert_allclose(xyz[0], start)
    np.testing.assert_allclose(xyz[-1], goal)
    # and monotone along the line
    assert np.all(np.diff(rel @ d) > 0)


def test_cubic_basis_hand_value():
    # 4 control points, order 4: Bernstein polynomials of degree 3
    u = np.array([0.25, 0.5])
    B = basis_at(u, 4, 4)
    ref = np.stack([(1 - u) ** 3, 3 * u * (1 - u) ** 2, 3 * u ** 2 * (1 - u), u ** 3], 1)
    np.testing.assert_allclose(B, ref, atol=1e-14)


def test_control_polygon_batch_and_flat():
    start, goal = np.zeros(3), np.ones(3)
    flat = np.arange(2 * 9, dtype=float).reshape(2, 9)
    c = control_polygon(start, goal, flat)
    assert c.shape == (2, 5, 3)
    np.testing.assert_array_equal(c[1, 1], [9, 10, 11])
    np.testing.assert_array_equal(c[:, 0], 0)
    np.testing.assert_array_equal(c[:, -1], 1)
    with pytest.raises(InputError):
        control_polygon(start, goal, np.zeros(4))


def test_fit_recovers_control_points():
    start, goal = np.array([0.0, 0, 10]), np.array([1000.0, 500, 30])
    free = np.array([[200.0, 300, 12], [400, 100, 20], [600, 600, 25], [800, 200, 28],
                     [900, 450, 30]])
    xyz = spline_samples(clamped_basis(7, 2000), control_polygon(start, goal, free))
    fit = fit_free_ctrl(xyz, start, goal, 5, n_fit=300)
    # arc-length vs parameter mismatch: close (every fitted point near the curve), not exact
    fitted = spline_samples(clamped_basis(7, 2000), control_polygon(start, goal, fit))
    gap = np.sqrt(((fitted[:, None] - xyz[None]) ** 2).sum(-1)).min(axis=1)
    assert gap.max() < 50.0
    # a straight polyline fits exactly onto the line
    line = np.stack([start, goal])
    fit = fit_free_ctrl(line, start, goal, 5)
    rel = fit - start
    d = goal - start
    assert np.max(np.linalg.norm(np.cross(rel, d), axis=1) / np.linalg.norm(d)) < 1e-6


def test_n_samples_spacing():
    n = n_samples_for([0, 0, 0], [3000, 0, 0], 10.0)
    assert 2 * 3000 / (n - 1) <= 10.0
    assert n_samples_for([0, 0, 0], [1, 0, 0], 10.0) == 32
    with pytest.raises(InputError):
        n_samples_for([0, 0, 0], [1, 0, 0], 0.0)


def _cox_de_boor(u, n_ctrl, order):
    """The textbook recursion over every basis function (independent of basis_band)."""
    from engine.bspline import clamped_knots, effective_order

    k = effective_order(n_ctrl, order)
    t = clamped_knots(n_ctrl, order)
    m = t.size - 1
    N = np.zeros((u.size, m))
    for i in range(m):
        if t[i] < t[i + 1]:
            N[:, i] = (u >= t[i]) & (u < t[i + 1])
    last = np.max(np.nonzero(t[:-1] < t[1:])[0])
    N[u >= 1.0, :] = 0.0
    N[u >= 1.0, last] = 1.0
    for q in range(2, k + 1):
        Nq = np.zeros((u.size, m - q + 1))
        for i in range(m - q + 1):
            d1, d2 = t[i + q - 1] - t[i], t[i + q] - t[i + 1]
            a = (u - t[i]) / d1 * N[:, i] if d1 > 0 else 0.0
            b = (t[i + q] - u) / d2 * N[:, i + 1] if d2 > 0 else 0.0
            Nq[:, i] = a + b
        N = Nq
    return N


@pytest.mark.parametrize("n_ctrl,order", [(2, 4), (3, 4), (7, 4), (40, 4), (12, 3), (9, 2)])
def test_banded_basis_matches_cox_de_boor(n_ctrl, order):
    from engine.bspline import basis_at, clamped_knots, spline_at

    rng = np.random.default_rng(3)
    u = np.concatenate([np.linspace(0, 1, 301), rng.random(200), clamped_knots(n_ctrl, order)])
    B = basis_at(u, n_ctrl, order)
    np.testing.assert_allclose(B, _cox_de_boor(u, n_ctrl, order), atol=1e-14)
    ctrl = rng.normal(size=(n_ctrl, 3))
    np.testing.assert_allclose(spline_at(u, ctrl, order), B @ ctrl, atol=1e-12)


def test_fit_free_ctrl_follows_a_long_winding_route():
    """A 20 km zig-zag: the banded fit with many control points stays within metres."""
    from engine.bspline import fit_free_ctrl, spline_at, control_polygon

    s = np.linspace(0.0, 20000.0, 4001)
    route = np.stack([s, 300.0 * np.sin(s / 700.0), np.full_like(s, 10.0)], axis=1)
    free = fit_free_ctrl(route, route[0], route[-1], 120)
    curve = spline_at(np.linspace(0, 1, 20001), control_polygon(route[0], route[-1], free))
    from scipy.spatial import cKDTree

    assert cKDTree(curve).query(route)[0].max() < 2.0


@pytest.mark.parametrize("n_ctrl,order", [(163, 4), (7, 4), (7, 3), (3, 4), (2, 4), (5, 2)])
def test_spline_at_fast_matches_spline_at(n_ctrl, order):
    from engine.bspline import spline_at, spline_at_fast

    rng = np.random.default_rng(n_ctrl + order)
    ctrl = rng.normal(size=(n_ctrl, 3)) * 1000.0
    u = np.concatenate([np.linspace(0.0, 1.0, 2001), rng.uniform(0.0, 1.0, 100)])
    got, want = spline_at_fast(u, ctrl, order), spline_at(u, ctrl, order)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got[[0, 2000]], ctrl[[0, -1]])  # clamped ends, exactly
