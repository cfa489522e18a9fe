"""The current: Lamb vortex limits, the Taichi twin, and the sampled field."""

import numpy as np
import pytest

from engine.current import CurrentField, LambVortex, lamb_velocity, lamb_velocity_taichi
from maps.grid import OccupancyGrid


def _grid(h=30, w=40, res=10.0):
    return OccupancyGrid(np.ones((h, w), bool), res)


def test_vortex_is_zero_at_the_core_and_finite_near_it():
    v = LambVortex(100.0, 200.0, 500.0, 50.0)
    at = lamb_velocity(np.array([[100.0, 200.0], [100.0 + 1e-7, 200.0]]), [v])
    assert np.all(np.isfinite(at))
    assert np.allclose(at[0], 0.0, atol=0.0)
    assert np.linalg.norm(at[1]) < 1e-6


def test_vortex_far_field_is_point_vortex_speed():
    G, d = 800.0, 30.0
    v = LambVortex(0.0, 0.0, G, d)
    for r in (10 * d, 30 * d):
        for ang in np.linspace(0, 2 * np.pi, 7):
            xy = np.array([r * np.cos(ang), r * np.sin(ang)])
            speed = np.linalg.norm(lamb_velocity(xy, [v]))
            assert speed == pytest.approx(G / (2 * np.pi * r), rel=1e-12)


def test_vortex_speed_matches_closed_form_everywhere():
    G, d = 300.0, 40.0
    v = LambVortex(50.0, -20.0, G, d)
    r = np.linspace(1.0, 200.0, 50)
    xy = np.stack([50.0 + r, -20.0 + 0 * r], axis=-1)
    speed = np.linalg.norm(lamb_velocity(xy, [v]), axis=-1)
    expect = G / (2 * np.pi * r) * (1 - np.exp(-(r / d) ** 2))
    assert np.allclose(speed, expect, rtol=1e-9)
    # the speed peaks near r = 1.12 d
    assert r[np.argmax(speed)] == pytest.approx(1.12 * d, abs=4.0)


def test_vortex_turns_counter_clockwise_for_positive_strength():
    v = LambVortex(0.0, 0.0, 100.0, 10.0)
    # north of the centre the flow goes west, east of it north (north up)
    north = lamb_velocity(np.array([50.0, 0.0]), [v])
    east = lamb_velocity(np.array([0.0, 50.0]), [v])
    assert north[1] < 0 and abs(north[0]) < 1e-15
    assert east[0] > 0 and abs(east[1]) < 1e-15
    # tangential: perpendicular to the radius
    xy = np.array([[30.0, -40.0], [-7.0, 3.0]])
    assert np.allclose(np.sum(lamb_velocity(xy, [v]) * xy, axis=-1), 0.0, atol=1e-14)
    # and a negative strength turns the other way
    assert np.allclose(lamb_velocity(xy, [LambVortex(0, 0, -100, 10)]),
                       -lamb_velocity(xy, [v]))


def test_vortices_superpose():
    a, b = LambVortex(0, 0, 100, 20), LambVortex(50, 80, -70, 35)
    xy = np.random.default_rng(1).uniform(-100, 200, (20, 2))
    assert np.allclose(lamb_velocity(xy, [a, b]), lamb_velocity(xy, [a]) + lamb_velocity(xy, [b]))


def test_bad_vortex_is_rejected():
    with pytest.raises(ValueError, match="radius"):
        LambVortex(0, 0, 1.0, 0.0)
    with pytest.raises(ValueError, match="strength"):
        LambVortex(0, 0, float("nan"), 1.0)


def test_taichi_kernel_matches_numpy_twin(taichi_arch):
    rng = np.random.default_rng(3)
    vort = [LambVortex(*rng.uniform(0, 400, 2), rng.uniform(-900, 900), rng.uniform(10, 80))
            for _ in range(5)]
    xy = rng.uniform(-50, 450, (500, 2))
    xy[0] = (vort[0].x, vort[0].y)  # exactly at a core
    xy[1] = (vort[1].x + 1e-4, vort[1].y)  # inside the series branch
    ref = lamb_velocity(xy, vort)
    got = lamb_velocity_taichi(xy, vort)
    assert got.shape == ref.shape
    assert np.max(np.abs(got - ref)) < 1e-12
    grid = _grid()
    f_np = CurrentField.from_vortices(vort, grid)
    f_ti = CurrentField.from_vortices(vort, grid, method="taichi")
    assert np.max(np.abs(f_np.u_north - f_ti.u_north)) < 1e-12
    assert np.max(np.abs(f_np.v_east - f_ti.v_east)) < 1e-12


def test_field_from_vortices_has_nodes_at_cell_centres():
    grid = _grid(h=12, w=9, res=5.0)
    v = [LambVortex(20, 30, 50, 10)]
    f = CurrentField.from_vortices(v, grid)
    assert f.shape == (12, 9) and (f.x0, f.y0, f.dx, f.dy) == (2.5, 2.5, 5.0, 5.0)
    # at the nodes the sampled field is the vortex itself
    assert np.allclose(f.sample(f.node_xy), lamb_velocity(f.node_xy, v), atol=1e-15)
    assert f.max_speed == pytest.approx(np.hypot(f.u_north, f.v_east).max())


def test_sample_is_bilinear_and_clamped():
    grid = _grid(h=6, w=5, res=10.0)
    xs = 5.0 + 10.0 * np.arange(6)
    ys = 5.0 + 10.0 * np.arange(5)
    u = 0.01 * xs[:, None] + 0.02 * ys[None, :]  # linear: bilinear reproduces it
    v = -0.03 * xs[:, None] * np.ones((1, 5))
    f = CurrentField(5.0, 5.0, 10.0, 10.0, u, v)
    pts = np.array([[12.0, 17.0], [33.3, 41.2], [5.0, 5.0], [55.0, 45.0]])
    got = f.sample(pts)
    assert np.allclose(got[:, 0], 0.01 * pts[:, 0] + 0.02 * pts[:, 1])
    assert np.allclose(got[:, 1], -0.03 * pts[:, 0])
    # outside the nodes the edge value is held
    out = f.sample(np.array([[-100.0, 17.0], [1000.0, -3.0]]))
    assert np.allclose(out[0], f.sample(np.array([5.0, 17.0])))
    assert np.allclose(out[1], f.sample(np.array([55.0, 5.0])))
    # the grid form gives the same numbers
    tx, ty = np.array([-3.0, 12.0, 33.3, 70.0]), np.array([0.0, 17.0, 41.2])
    tens = f.sample_tensor(tx, ty)
    pts2 = np.stack(np.meshgrid(tx, ty, indexing="ij"), axis=-1)
    assert np.array_equal(tens, f.sample(pts2))


def test_uniform_and_zero_fields():
    grid = _grid()
    f = CurrentField.uniform(0.5, -0.25, grid)
    assert np.allclose(f.sample(np.array([[0.0, 0.0], [123.0, 456.0], [1e5, 1e5]])),
                       [0.5, -0.25])
    assert f.max_speed == pytest.approx(np.hypot(0.5, 0.25))
    assert CurrentField.zeros(grid).max_speed == 0.0


def test_bad_field_arrays_are_rejected():
    with pytest.raises(ValueError, match="v_east shape"):
        CurrentField(0, 0, 1, 1, np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="dx"):
        CurrentField(0, 0, 0.0, 1, np.zeros((3, 3)), np.zeros((3, 3)))


def test_importing_current_does_not_initialise_taichi():
    import subprocess
    import sys

    code = ("import sys, engine.current; "
            "print('taichi' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=str(__import__('pathlib').Path(__file__).parents[1]))
    assert out.stdout.strip() == "False", out.stderr


def _one_pass_lamb(xy, vort):
    """The vortex sum as one pass over all the points (the code before the blocks)."""
    flat = np.asarray(xy, float).reshape(-1, 2)
    acc = np.zeros_like(flat)
    for x0, y0, g, d in vort:
        dx = flat[:, 0] - x0
        dy = flat[:, 1] - y0
        q = (dx * dx + dy * dy) / (d * d)
        small = q < 1.0e-8
        qs = np.where(small, 1.0, q)
        factor = np.where(small, 1.0 - 0.5 * q, (1.0 - np.exp(-qs)) / qs)
        k = g / (2.0 * np.pi * d * d) * factor
        acc[:, 0] += k * dy
        acc[:, 1] -= k * dx
    return acc.reshape(np.shape(xy))


@pytest.mark.parametrize("block", [7, 1000, 16384])
def test_the_blocked_vortex_sum_is_the_one_pass_sum_to_the_bit(monkeypatch, block):
    import engine.current as cur

    monkeypatch.setattr(cur, "_LAMB_BLOCK", block)
    vort = np.array([[205.0, 155.0, 900.0, 40.0], [60.0, 330.0, -700.0, 25.0],
                     [15.0, 15.0, 300.0, 60.0]])
    grid = _grid(h=37, w=53, res=10.0)  # node (i, j) at (5 + 10 i, 5 + 10 j): a core on a node
    field = CurrentField.from_vortices(vort, grid)
    xs = 5.0 + 10.0 * np.arange(37)
    ys = 5.0 + 10.0 * np.arange(53)
    nodes = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    want = _one_pass_lamb(nodes, vort)
    assert field.u_north.tobytes() == np.ascontiguousarray(want[..., 0]).tobytes()
    assert field.v_east.tobytes() == np.ascontiguousarray(want[..., 1]).tobytes()
    assert field.u_north.flags.c_contiguous and not field.u_north.flags.writeable
    assert np.isfinite(field.u_north).all() and np.isfinite(field.v_east).all()
    # arbitrary points, a core exactly and a hair off it (the series branch)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-100.0, 600.0, (2 * 1001 + 1, 2))
    pts[0] = vort[0, :2]
    pts[1] = vort[1, :2] + 1e-6
    got = cur.lamb_velocity(pts, vort)
    assert got.tobytes() == _one_pass_lamb(pts, vort).tobytes()
    assert np.all(cur.lamb_velocity(pts[:1], vort[:1]) == 0.0)  # zero at its own core
    many = pts[:2002].reshape(13, 77, 2, 2)[..., 0, :]  # (..., 2) of any leading shape
    assert cur.lamb_velocity(many, vort).tobytes() == _one_pass_lamb(many, vort).tobytes()
    assert cur.lamb_velocity(np.zeros((0, 2)), vort).shape == (0, 2)
