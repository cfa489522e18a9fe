"""What a user waits for: the default run in a fresh process, against the import floor.

Each round runs, one after the other in fresh subprocesses:

* the floor: one process that only imports numpy, scipy, scikit-learn, OpenCV,
  matplotlib, Taichi and CasADi as issue 13 defines it (and, printed for reference, the
  bare top-level ``import numpy, scipy, sklearn, cv2, matplotlib, taichi, casadi``).
  The planner itself no longer imports scikit-learn (maps/kmeans.py); the floor keeps it
  as the issue's yardstick, so this benchmark needs the test extra (``pip install
  ".[test]"``), which has it;
* the default run warm: ``python tools/plan_from_chart.py --out TMP -q`` (two goals,
  refinement, figures) with Taichi's offline cache filled by an untimed run first;
* the default run on a first run: the same with ``TI_OFFLINE_CACHE_FILE_PATH`` pointed at
  a new, empty folder;
* with ``--also DIR``: the default run of another checkout (e.g. /work/main), warm, for a
  before/after ratio in the same run.

Ratios are medians of the per-round ratios against the floor of the same round (the
machine is shared; the load average is printed); the medians of the warm runs' stage
times (path.json ``timings_s``) follow the table. Usage::

    python -m tools.bench_startup [--rounds 3] [--also DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

FLOOR_IMPORTS = ("import numpy, scipy.ndimage, scipy.sparse.csgraph, scipy.spatial, "
                 "sklearn.cluster, cv2, matplotlib.pyplot, taichi, casadi")
"""The floor: what the default run imported from the seven packages when issue 13 was
filed (sklearn.cluster included; the run no longer imports it)."""

BARE_IMPORTS = "import numpy, scipy, sklearn, cv2, matplotlib, taichi, casadi"


def _timed(cmd, cwd, env) -> float:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE, text=True, timeout=900)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed ({p.returncode}): {p.stderr[-2000:]}")
    return dt


def _run(checkout: Path, out: Path, cache: Path, stages: list | None = None) -> float:
    """One default run of ``checkout`` into ``out``: its wall time; ``stages``: gets
    the run's path.json ``timings_s`` appended."""
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=str(cache))
    env.pop("PYTHONPATH", None)
    shutil.rmtree(out, ignore_errors=True)
    dt = _timed([sys.executable, "tools/plan_from_chart.py", "--out", str(out), "-q"],
                checkout, env)
    if stages is not None:
        with open(out / "path.json") as fh:
            stages.append(json.load(fh).get("timings_s", {}))
    return dt


def _stage_line(name: str, timings: list) -> str:
    """Median seconds per stage over the runs (path.json timings_s: where each stage ran,
    overlapping stages both counted)."""
    keys = [k for k in timings[0] if all(k in t for t in timings)] if timings else []
    return f"{name}: " + ", ".join(
        f"{k} {statistics.median(t[k] for t in timings):.2f}" for k in keys)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--also", type=Path, default=None,
                    help="another checkout whose default run is timed warm beside ours")
    args = ap.parse_args(argv)
    import importlib.util

    if importlib.util.find_spec("sklearn") is None:
        ap.error("the import floor imports scikit-learn (issue 13's yardstick): "
                 'pip install ".[test]"')
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    with tempfile.TemporaryDirectory(prefix="bench_startup_") as tmp:
        tmp = Path(tmp)
        warm = tmp / "cache_warm"
        other = tmp / "cache_other"
        _run(ROOT, tmp / "out", warm)  # fill the offline caches (untimed)
        if args.also:
            _run(args.also, tmp / "out_other", other)
        rows = {"floor": [], "bare": [], "warm": [], "cold": [], "also": []}
        stages = {"warm": [], "also": []}
        loads = []
        for r in range(args.rounds):
            loads.append(os.getloadavg()[0])
            rows["floor"].append(_timed([sys.executable, "-c", FLOOR_IMPORTS], tmp, env))
            rows["bare"].append(_timed([sys.executable, "-c", BARE_IMPORTS], tmp, env))
            rows["warm"].append(_run(ROOT, tmp / "out", warm, stages["warm"]))
            rows["cold"].append(_run(ROOT, tmp / "out", tmp / f"cache_empty_{r}"))
            if args.also:
                rows["also"].append(_run(args.also, tmp / "out_other", other,
                                         stages["also"]))
            print(f"round {r + 1}: floor {rows['floor'][-1]:.2f} s, warm {rows['warm'][-1]:.2f} s, "
                  f"first run {rows['cold'][-1]:.2f} s"
                  + (f", {args.also} warm {rows['also'][-1]:.2f} s" if args.also else "")
                  + f" (load {loads[-1]:.2f})", file=sys.stderr)

    def ratio(key, base="floor"):
        return statistics.median(a / b for a, b in zip(rows[key], rows[base]))

    print(f"# bench_startup: {args.rounds} rounds, load average {min(loads):.2f}-{max(loads):.2f}")
    print("| what | median s | runs (s) | / floor (median of per-round ratios) |")
    print("|---|---|---|---|")
    table = [("import floor: " + FLOOR_IMPORTS.replace("import ", ""), "floor"),
             ("bare imports: " + BARE_IMPORTS.replace("import ", ""), "bare"),
             ("default run, warm offline cache", "warm"),
             ("default run, first run (empty offline cache)", "cold")]
    if args.also:
        table.append((f"default run of {args.also}, warm", "also"))
    for name, key in table:
        runs = ", ".join(f"{x:.2f}" for x in rows[key])
        print(f"| {name} | {statistics.median(rows[key]):.2f} | {runs} | {ratio(key):.2f}x |")
    print()
    print("Stage times, median s (path.json timings_s of the warm runs; the stages in the "
          "helper process overlap those here):")
    print("- " + _stage_line("this checkout", stages["warm"]))
    if args.also:
        print("- " + _stage_line(str(args.also), stages["also"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
