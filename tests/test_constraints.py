"""The constraint table (engine.constraints): one row per constraint, iterated by every
backend; the penalty weights generated from it."""

from dataclasses import fields, replace

import numpy as np
import pytest

from engine import constraints as C
from engine.world import PenaltyWeights, Vehicle


def test_weights_are_the_table_rows_plus_hit():
    names = [f.name for f in fields(PenaltyWeights)]
    assert names == list(C.NAMES) + ["hit"]
    w = PenaltyWeights()
    for row in C.CONSTRAINTS:
        assert w.of(row.name) == row.weight
    assert replace(w, sway=3.0).of("sway") == 3.0 and w.hit == C.HIT_WEIGHT


def test_excess_is_the_distance_outside_the_limits():
    veh = Vehicle(depth_min_m=1.0, depth_max_m=100.0, sway_max_mps=1.5, safety_distance_m=10.0)
    depth = C.by_name("depth")
    np.testing.assert_array_equal(depth.excess([0.5, 50.0, 130.0], veh), [0.5, 0.0, 30.0])
    np.testing.assert_array_equal(C.by_name("sway").excess([1.0, 2.0], veh), [0.0, 0.5])
    np.testing.assert_array_equal(C.by_name("land").excess([3.0, 12.0], veh), [7.0, 0.0])
    assert C.by_name("sway").bounds(veh) == (-np.inf, 1.5)
    with pytest.raises(KeyError, match="no constraint"):
        C.by_name("speed")


def test_every_backend_covers_the_table():
    import engine.kernel as K
    import refine.nlp as N

    assert set(K.IMPLEMENTS) == set(C.NAMES) == set(N.ROWS)
    assert set(N.HARD_CONSTRAINTS) == set(C.HARD) <= set(C.NAMES)
    with pytest.raises(RuntimeError, match="missing \\['sway'\\]"):
        C.check_covers("a backend", [n for n in C.NAMES if n != "sway"])


def test_the_evaluator_reports_every_row(taichi_arch):
    from engine.current import CurrentField
    from engine.evaluate import evaluate_path
    from engine.obstacles import ObstacleTracks
    from engine.world import World
    from maps.grid import OccupancyGrid

    grid = OccupancyGrid(np.ones((20, 20), bool), 10.0)
    world = World(grid, CurrentField.zeros(grid), ObstacleTracks.empty())
    ev = evaluate_path(world, np.linspace([20.0, 20.0, 5.0], [150.0, 170.0, 5.0], 30))
    assert set(ev.excess) == set(ev.max_violation) == set(C.NAMES)
