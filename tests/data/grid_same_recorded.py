"""Writes tests/data/grid_same_recorded.json: digests of what main's (7056106)
``maps.grid.clearance_nodes_px`` and ``_l1_envelope``, ``maps.chart.fill_ink`` and
``keep_clear_ponds`` returned on the inputs of
tests/test_grid_same.py, which holds the faster code to them.

Run it with main's maps on the path, from the repository root::

    git worktree add /tmp/grid_base 7056106
    PYTHONPATH=/tmp/grid_base python tests/data/grid_same_recorded.py
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def main() -> None:
    from maps import chart, grid

    spec = importlib.util.spec_from_file_location("grid_same", HERE.parent / "test_grid_same.py")
    t = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(t)  # the inputs and the digest; maps is main's (PYTHONPATH)
    out = {}
    for name in sorted(t.CHARTS):
        cls = chart.classify_chart(chart.read_image(t.CHARTS[name]), rng=np.random.default_rng(0))
        rgb = chart.read_image(t.CHARTS[name])
        out[f"clearance/{name}"] = t._digest(grid.clearance_nodes_px(cls.free))
        for i, beta, mid, bw in t.pond_cases(rgb):
            out[f"ponds/{name}/{i}"] = t._digest(
                chart.keep_clear_ponds(cls.raw_water, cls.free, beta, mid, bw))
        ink = t.chart_ink(cls)
        for key, labels in (("labels", cls.clusters.labels), ("none", None)):
            out[f"fill_ink/{name}/{key}"] = t._digest(chart.fill_ink(cls.raw_water, ink, labels))
    for trial, free in t.random_free_masks():
        out[f"clearance/random/{trial}"] = t._digest(grid.clearance_nodes_px(free))
    out["l1_envelope"] = t._digest(grid._l1_envelope(t.l1_input()))
    out["clearance/far"] = t._digest(grid.clearance_nodes_px(t.far_free_mask()))
    for trial, water, ink, labels in t.random_ink_cases():
        for key, lab in (("labels", labels), ("none", None)):
            out[f"fill_ink/random/{trial}/{key}"] = t._digest(chart.fill_ink(water, ink, lab))
    (HERE / "grid_same_recorded.json").write_text(json.dumps(out, indent=0, sort_keys=True) + "\n")
    print(f"{len(out)} digests written; maps from {Path(chart.__file__).parent}")


if __name__ == "__main__":
    main()
