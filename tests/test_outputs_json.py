"""``tools.plan_cli.dumps_indent1`` writes exactly ``json.dumps(obj, indent=1)``."""

import json
import math
import random

import numpy as np
import pytest

from tools.plan_cli import dumps_indent1

SCALARS = [0, 1, -7, 2**70, 0.0, -0.0, 1.5, 1e-300, 1.2345678901234567e22, math.pi,
           float("nan"), float("inf"), float("-inf"), True, False, None, "", "a,b: c",
           'q"uote\\back\nline\t', "é ∂ 漢字 \U0001F600", "\x00\x1f", np.float64(2.5)]


def _random(rng: random.Random, depth: int):
    r = rng.random()
    if depth <= 0 or r < 0.35:
        return rng.choice(SCALARS)
    if r < 0.55:
        return [_random(rng, depth - 1) for _ in range(rng.randrange(0, 5))]
    if r < 0.65:
        return tuple(_random(rng, depth - 1) for _ in range(rng.randrange(0, 4)))
    if r < 0.8:  # a leaf: only scalars, keys of every kind json takes
        keys = ["k", "x,y", "é", 3, 2.5, True, None, ""]
        return {rng.choice(keys): rng.choice(SCALARS) for _ in range(rng.randrange(0, 5))}
    return {rng.choice(["a", "b", "c,d", "e: f", "ü", ""]) + str(i): _random(rng, depth - 1)
            for i in range(rng.randrange(0, 5))}


@pytest.mark.parametrize("seed", range(300))
def test_random_documents_are_json_dumps_indent1(seed):
    obj = _random(random.Random(seed), 5)
    assert dumps_indent1(obj) == json.dumps(obj, indent=1)


@pytest.mark.parametrize("obj", [*SCALARS, [], {}, [[]], {"a": {}}, [{}], {"a": []},
                                 [[1, 2], [3]], {"a": [1, {"b": [2.5, None]}]},
                                 {1: [1], "b": 2},  # a non-str key above the leaves
                                 {2.5: {"x": 1}, None: [], True: [[]]}])
def test_edge_cases_are_json_dumps_indent1(obj):
    assert dumps_indent1(obj) == json.dumps(obj, indent=1)


def test_what_json_refuses_is_refused():
    for bad in ([np.int64(3)], {"a": [object()]}, {(1, 2): 3}, {"a": {(1, 2): [1]}}):
        with pytest.raises(TypeError):
            json.dumps(bad, indent=1)
        with pytest.raises(TypeError):
            dumps_indent1(bad)
