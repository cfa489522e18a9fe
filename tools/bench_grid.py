"""Benchmark and accuracy table of the chart stage (maps/chart.py).

    python tools/bench_grid.py              # 1000 x 1000 px chart -> grid: wall time
    python tools/bench_grid.py --iou        # IoU / connectivity table, every test chart x look

The benchmark draws 1000 x 1000 px charts (both looks) from a test chart's truth mask scaled
up, writes them to a temporary folder, warms up once (imports, first k-means), then times
``maps.chart.load_grid`` (read, cluster, clean, distance to land) over several runs and
prints the median and the best, with the time of only reading the image as a baseline
measured in the same run.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from maps.chart import compare_masks, load_chart, load_grid, read_image  # noqa: E402

CHARTS = os.path.join(ROOT, "tests", "data", "charts")
BUNDLED = os.path.join(ROOT, "maps", "charts", "benoits_cove.png")


def make_big_charts(folder, size=1000, source="stockholm", seed=0):
    """Write a size x size chart-look PNG and imagery JPEG drawn from a test truth mask."""
    from tools.render_charts import draw_chart, draw_imagery, jpeg_roundtrip

    truth = cv2.imread(os.path.join(CHARTS, f"{source}_truth.png"), cv2.IMREAD_GRAYSCALE) > 127
    big = cv2.resize(truth.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST) > 0
    rng = np.random.default_rng(seed)
    paths = {}
    rgb = draw_chart(big, rng, labels=("Stockholms skargard", "Husaro"))
    paths["chart"] = os.path.join(folder, "big_chart.png")
    cv2.imwrite(paths["chart"], cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    paths["imagery"] = os.path.join(folder, "big_imagery.jpg")
    with open(paths["imagery"], "wb") as fh:
        fh.write(jpeg_roundtrip(draw_imagery(big, rng), 20))
    return paths, big


def bench(n_runs=5, size=1000):
    with tempfile.TemporaryDirectory() as tmp:
        paths, big = make_big_charts(tmp, size)
        print(f"{size} x {size} px charts (drawn from the stockholm truth), {n_runs} runs each, "
              f"after one warm-up; {os.cpu_count()} CPUs")
        for look, path in paths.items():
            load_grid(path)  # warm-up
            t_read, t_grid = [], []
            for _ in range(n_runs):
                t0 = time.perf_counter()
                read_image(path)
                t1 = time.perf_counter()
                grid = load_grid(path)
                t2 = time.perf_counter()
                t_read.append(t1 - t0)
                t_grid.append(t2 - t1)
            iou = compare_masks(big, grid.free).iou
            med = float(np.median(t_grid))
            print(f"  {look:8s} load_grid median {med:.3f} s (best {min(t_grid):.3f} s); "
                  f"read only {np.median(t_read):.3f} s (x{med / np.median(t_read):.1f}); "
                  f"IoU vs upscaled truth {iou:.4f}")


def iou_table():
    rows = []
    for tp in sorted(glob.glob(os.path.join(CHARTS, "*_truth.png"))):
        name = os.path.basename(tp)[: -len("_truth.png")]
        truth = cv2.imread(tp, cv2.IMREAD_GRAYSCALE) > 127
        if name == "benoits_cove":
            images = [("chart (bundled)", BUNDLED)]
        else:
            images = [(look, os.path.join(CHARTS, f"{name}_{look}.{ext}"))
                      for look, ext in (("chart", "png"), ("imagery", "jpg"))]
        for look, path in images:
            if not os.path.exists(path):
                continue
            t0 = time.perf_counter()
            loaded = load_chart(path)
            dt = time.perf_counter() - t0
            c = compare_masks(truth, loaded.grid.free)
            rows.append((name, look, truth.shape, c, dt))
    print(f"{'chart':14s} {'look':16s} {'size':>9s} {'IoU':>7s} {'bodies':>7s} "
          f"{'lost':>4s} {'split':>5s} {'merged':>6s} {'phantom':>7s} {'shift':>5s} conn  time")
    for name, look, shape, c, dt in rows:
        print(f"{name:14s} {look:16s} {shape[0]:4d}x{shape[1]:<4d} {c.iou:7.4f} "
              f"{c.n_truth_bodies:3d}/{c.n_bodies:<3d} {c.lost:4d} {c.split:5d} {c.merged:6d} "
              f"{c.phantom:7d} {c.max_boundary_shift_px:5.1f} "
              f"{'yes' if c.connectivity_preserved else 'NO ':4s} {dt:.2f}s")
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="chart stage: speed benchmark or IoU table")
    p.add_argument("--iou", action="store_true", help="print the IoU table instead")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--size", type=int, default=1000)
    args = p.parse_args(argv)
    if args.iou:
        iou_table()
    else:
        bench(args.runs, args.size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
