"""Drifting vortices (issue 12, ``"velocity"`` on a vortex): the centre moves as
centre + velocity t, in the evaluator (CurrentField.sample), the Taichi kernel and the
refinement's current function alike."""

import numpy as np
import pytest

from engine.bspline import clamped_basis
from engine.current import CurrentField, LambVortex, lamb_velocity
from engine.evaluate import evaluate_paths
from engine.fitness import TaichiFitness, path_samples
from engine.obstacles import ObstacleTracks
from engine.world import World
from maps.grid import OccupancyGrid

START = np.array([60.0, 60.0, 5.0])
GOAL = np.array([850.0, 900.0, 25.0])
U = np.array([0.35, -0.2])  # the drift (m/s)


def _grid():
    free = np.ones((80, 100), bool)
    free[30:50, 60:72] = False
    return OccupancyGrid(free, 12.0)


def _fields():
    g = _grid()
    still = LambVortex(500.0, 300.0, 900.0, 150.0)
    moving = LambVortex(500.0, 300.0, 900.0, 150.0, tuple(U))
    other = LambVortex(200.0, 800.0, -700.0, 120.0)  # a still one beside it, gridded
    return g, still, moving, other


def test_a_drifting_vortex_at_x_plus_ut_and_t_is_the_still_one_at_x():
    g, still, moving, other = _fields()
    f = CurrentField.from_vortices([moving], g)
    assert f.drifting is not None and not f.steady
    rng = np.random.default_rng(0)
    xy = rng.uniform([0.0, 0.0], [960.0, 1200.0], (2000, 2))
    exact = lamb_velocity(xy, [still])
    for t in (0.0, 137.5, 900.0):
        np.testing.assert_allclose(f.sample(xy + U * t, t=t), exact, rtol=0, atol=1e-13)
    # per point times too, and the frozen layer at t agrees at the nodes
    t = rng.uniform(0, 2000, xy.shape[0])
    np.testing.assert_allclose(f.sample(xy + U * t[:, None], t=t), exact, atol=1e-13)
    u, v = f.layer(600.0)
    nodes = f.node_xy
    np.testing.assert_allclose(np.stack([u, v], -1), f.sample(nodes, t=600.0), atol=1e-13)
    # with a still vortex beside it the still part stays the gridded one
    both = CurrentField.from_vortices([moving, other], g)
    grid_part = CurrentField.from_vortices([other], g)
    np.testing.assert_allclose(both.sample(xy + U * 400.0, t=400.0),
                               exact + grid_part.sample(xy + U * 400.0), atol=1e-13)
    # a later departure: the centre already moved
    later = f.shifted(250.0)
    np.testing.assert_allclose(later.sample(xy + U * 400.0, t=150.0), exact, atol=1e-13)
    # the speed bound holds
    assert np.hypot(*f.sample(xy, t=0.0).T).max() <= f.max_speed


def _world():
    g, _, moving, other = _fields()
    return World(g, CurrentField.from_vortices([moving, other], g), ObstacleTracks.empty())


def _population(rng, n=50, K=5):
    X = np.concatenate([rng.uniform(0, 960, (n, K, 1)), rng.uniform(0, 1200, (n, K, 1)),
                        rng.uniform(1, 90, (n, K, 1))], axis=2).reshape(n, 3 * K)
    s = np.linspace(0.15, 0.85, K)
    X[:8] = (START + s[:, None] * (GOAL - START)).reshape(-1) + rng.normal(0, 15, (8, 3 * K))
    return X


@pytest.mark.parametrize("n_ctrl,stride", [(7, 1), (7, 4), (12, 3)])
def test_kernel_matches_evaluator_with_a_drifting_vortex(taichi_arch, n_ctrl, stride):
    w = _world()
    X = _population(np.random.default_rng(1), 50, n_ctrl - 2)
    B = clamped_basis(n_ctrl, 181)
    out = TaichiFitness(w, START, GOAL, B, stride=stride).evaluate(X)
    xyz = path_samples(X, START, GOAL, B)
    twin = evaluate_paths(w, xyz, stride=stride)
    np.testing.assert_allclose(out["time_s"], twin.time_s, rtol=1e-12)
    np.testing.assert_allclose(out["cost"], twin.cost, rtol=1e-10)
    np.testing.assert_allclose(out["penalty"], twin.penalty, rtol=1e-9, atol=1e-7)
    # the drift matters: frozen at the departure the times differ
    frozen = World(w.grid, w.current.at(0.0), w.obstacles)
    out0 = TaichiFitness(frozen, START, GOAL, B, stride=stride).evaluate(X)
    assert np.abs(out0["time_s"] - out["time_s"]).max() > 0.1


def test_the_refinement_current_function_is_sample():
    from refine.interpolants import current_function

    w = _world()
    f = current_function(w.current)
    rng = np.random.default_rng(2)
    for _ in range(200):
        xy = rng.uniform([0.0, 0.0], [960.0, 1200.0])
        t = rng.uniform(0.0, 3000.0)
        z = rng.uniform(1.0, 90.0)
        got = np.asarray(f(xy, z, t)).ravel()
        np.testing.assert_allclose(got, w.current.sample(xy, z=z, t=t), atol=1e-12)


def test_a_scenario_vortex_velocity_reaches_the_world_and_round_trips():
    from engine.scenario import build_world, parse_scenario, resolve_scenario

    data = {"start": [60.0, 60.0, 5.0], "goal": [850.0, 900.0, 25.0],
            "current": {"vortices": [{"x": 500, "y": 300, "strength": 900, "radius": 150,
                                      "velocity": list(U)},
                                     {"x": 200, "y": 800, "strength": -700, "radius": 120}]}}
    sc = parse_scenario(data)
    w = build_world(sc, _grid())
    np.testing.assert_array_equal(w.current.drifting,
                                  [[500.0, 300.0, 900.0, 150.0, *U]])
    again = resolve_scenario(sc, _grid()).to_dict()["current"]["vortices"]
    assert again[0]["velocity"] == list(U) and "velocity" not in again[1]
    with pytest.raises(Exception, match="velocity"):
        parse_scenario({**data, "current": {"vortices": [
            {"x": 1, "y": 2, "strength": 3, "radius": 4, "velocity": [1.0]}]}})
