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


# --- the waypoints and path.csv, made quicker: the same values and text ----------------------
def _old_waypoints(ev):
    """The waypoints as the contract states them, one vertex at a time (a NumPy scalar per
    value, as the old code made them): segment k's values at vertex k, the last vertex
    repeating the last segment's, zeros for a single vertex; psi in [0, 360) degrees."""
    out = []
    n = len(ev.xyz)
    for k in range(n):
        s = min(k, n - 2)  # the segment that starts at vertex k (the last one repeats)
        if n > 1:
            seg = [ev.psi[s], ev.theta[s], ev.u[s], ev.v[s], ev.w[s]]
        else:
            seg = [0.0] * 5
        psi, theta = (float(np.degrees(np.float64(a))) for a in seg[:2])
        x, y, z = (float(c) for c in np.asarray(ev.xyz)[k])
        out.append({"t": round(float(ev.t[k]), 3), "x": round(x, 3), "y": round(y, 3),
                    "z": round(z, 3), "psi": round(psi % 360.0, 3),
                    "theta": round(theta, 3), "u": round(float(seg[2]), 4),
                    "v": round(float(seg[3]), 4), "w": round(float(seg[4]), 4)})
    return out


def _evaluation(n, seed=0, bad=False):
    from types import SimpleNamespace

    rng = np.random.default_rng(seed)
    seg = lambda s: rng.normal(0, s, max(n - 1, 0))  # noqa: E731
    ev = SimpleNamespace(xyz=rng.normal(0, 5000, (n, 3)), t=np.cumsum(rng.random(n) * 7),
                         psi=seg(3), theta=seg(0.2), u=seg(1), v=seg(0.3), w=seg(0.1))
    if bad and n > 3:
        ev.u[1], ev.xyz[2, 0], ev.t[3] = np.nan, np.inf, -np.inf
    return ev


@pytest.mark.parametrize("n", [1, 2, 3, 500])
def test_waypoints_are_what_they_were(n):
    from engine.documents import waypoints_from_evaluation

    for seed in range(3):
        ev = _evaluation(n, seed)
        new, old = waypoints_from_evaluation(ev), _old_waypoints(ev)
        assert new == old and all(list(a) == list(b) for a, b in zip(new, old))
        assert json.dumps(new) == json.dumps(old)  # bit for bit (== takes 0.0 == -0.0)


def test_goals_skip_jsonable_only_where_it_changes_nothing():
    """path.json's goal entries: the waypoints left as made where they are plain and
    finite, and through jsonable (non-finite values -> null) where they are not."""
    from engine.documents import _jsonable_goal, jsonable, waypoints_from_evaluation

    for bad in (False, True):
        wps = waypoints_from_evaluation(_evaluation(50, 1, bad=bad))
        doc = {"index": 1, "goal": np.arange(3.0), "feasible": np.bool_(True),
               "exports": {"a": np.float64(np.nan)}, "waypoints": wps, "after": (1, 2)}
        got, want = _jsonable_goal(doc), jsonable(doc)
        assert json.dumps(got, indent=1) == json.dumps(want, indent=1)
        assert list(got) == list(want)
        assert ("null" in json.dumps(got["waypoints"])) == bad


def test_path_csv_is_the_dict_writers_text():
    import csv
    import io

    from engine.documents import waypoints_from_evaluation
    from tools.outputs import waypoints_csv

    rows = [{"goal": g, **w} for g in (1, 2) for w in waypoints_from_evaluation(
        _evaluation(40, g, bad=g == 2))]

    def dict_writer(rows):
        buf = io.StringIO()
        wr = csv.DictWriter(buf, fieldnames=["goal", "t", "x", "y", "z", "psi", "theta",
                                             "u", "v", "w"], lineterminator="\n")
        wr.writeheader()
        for r in rows:
            wr.writerow(r)
        return buf.getvalue()

    assert waypoints_csv(rows) == dict_writer(rows)
    odd = rows[:3] + [{"t": 1.0, "goal": 3}]  # another key order, a missing field
    assert waypoints_csv(odd) == dict_writer(odd)
    with pytest.raises(ValueError):
        waypoints_csv(rows + [{**rows[0], "utc": "x"}])
