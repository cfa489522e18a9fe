"""engine.documents.jsonable: NumPy values to plain JSON types, non-finite floats to None."""

import json
import math

import numpy as np

from engine.documents import jsonable


def test_arrays_become_plain_lists_with_none_for_non_finite_floats():
    doc = {"xyz": np.array([[1.5, -0.0], [np.nan, np.inf]]), "t": np.array([0.25, 2.0]),
           "k": np.arange(3, dtype=np.int64), "ok": np.array([True, False]),
           "one": np.float32(0.5), "bad": np.array(-np.inf), "fine": np.array(3.0),
           3: (np.int32(7), [np.float64(np.nan), np.bool_(True)]), "s": "x"}
    got = jsonable(doc)
    assert got == {"xyz": [[1.5, -0.0], [None, None]], "t": [0.25, 2.0], "k": [0, 1, 2],
                   "ok": [True, False], "one": 0.5, "bad": None, "fine": 3.0,
                   "3": [7, [None, True]], "s": "x"}
    assert math.copysign(1.0, got["xyz"][0][1]) == -1.0  # -0.0 kept
    # plain Python types all the way down: json writes it without a default hook
    types = set()

    def walk(o):
        types.add(type(o))
        for v in (o.values() if isinstance(o, dict) else o if isinstance(o, list) else ()):
            walk(v)
    walk(got)
    assert types <= {dict, list, float, int, bool, str, type(None)}
    json.dumps(got, allow_nan=False)
