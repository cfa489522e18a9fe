"""Benchmark and accuracy table of the chart stage (maps/chart.py).

    python tools/bench_grid.py              # 1000 x 1000 px chart -> grid: wall time
    python tools/bench_grid.py --iou        # accuracy table, every test chart x look

The benchmark draws 1000 x 1000 px charts (both looks) from a test chart's truth mask scaled
up, writes them to a temporary folder, warms up once (imports, first k-means), then times
``maps.chart.load_grid`` (read, cluster, clean, clearance field) over several runs and
prints the median and the best, with the time of only reading the image as a baseline
measured in the same run, and the clearance field alone against the plain distance
transform it replaced (two EDTs of the cell centres, over-reading near corners), timed
round-robin in the same run.

The table covers every truth mask in tests/data/charts in three looks: the mask itself read
as a binary chart, the printed-chart look and the JPEG imagery look. Columns: water IoU;
water bodies (truth/ours) and lost/split/merged/phantom (closing a channel or pond, lost or
split, is the safe error; merged or phantom water means land became water); land bodies of
the truth, erased (no land left), land px lost, of those 2+ px from water ("inland");
specks (our land on truth water, ink kept as land) and the shore shift without them.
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


def _plain_edt_field(free, res):
    """The clearance field before issue 11: centre-to-centre EDT less half a pixel."""
    from scipy import ndimage

    to_land = ndimage.distance_transform_edt(free)
    to_water = ndimage.distance_transform_edt(~free)
    return np.where(free, (to_land - 0.5) * res, -(to_water - 0.5) * res)


def bench(n_runs=5, size=1000):
    from maps.grid import clearance_field

    with tempfile.TemporaryDirectory() as tmp:
        paths, big = make_big_charts(tmp, size)
        print(f"{size} x {size} px charts (drawn from the stockholm truth), {n_runs} runs each, "
              f"after one warm-up; {os.cpu_count()} CPUs, load {_load()}")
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
            c = compare_masks(big, grid.free)
            med = float(np.median(t_grid))
            print(f"  {look:8s} load_grid median {med:.3f} s (best {min(t_grid):.3f} s); "
                  f"read only {np.median(t_read):.3f} s (x{med / np.median(t_read):.1f}); "
                  f"IoU vs upscaled truth {c.iou:.4f}, land px lost {c.land_px_lost}")
        t_new, t_old = [], []
        for _ in range(n_runs):  # round-robin: one of each per round
            t0 = time.perf_counter()
            clearance_field(big, 10.0)
            t1 = time.perf_counter()
            _plain_edt_field(big, 10.0)
            t2 = time.perf_counter()
            t_new.append(t1 - t0)
            t_old.append(t2 - t1)
        ratio = float(np.median(np.array(t_new) / np.array(t_old)))
        print(f"  clearance field alone: {np.median(t_new):.3f} s (lower bound, exact lattice "
              f"EDT) vs {np.median(t_old):.3f} s (the plain EDT field it replaced): "
              f"x{ratio:.2f} (median of per-round ratios); load {_load()}")


def _load() -> str:
    try:
        with open("/proc/loadavg") as fh:
            return fh.read().split()[0]
    except OSError:
        return "?"


def iou_table():
    rows = []
    for tp in sorted(glob.glob(os.path.join(CHARTS, "*_truth.png"))):
        name = os.path.basename(tp)[: -len("_truth.png")]
        truth = cv2.imread(tp, cv2.IMREAD_GRAYSCALE) > 127
        images = [("binary", tp)]
        if name == "benoits_cove":
            images.append(("chart (bundled)", BUNDLED))
        else:
            images += [(look, os.path.join(CHARTS, f"{name}_{look}.{ext}"))
                       for look, ext in (("chart", "png"), ("imagery", "jpg"))]
        for look, path in images:
            if not os.path.exists(path):
                continue
            t0 = time.perf_counter()
            loaded = load_chart(path)
            dt = time.perf_counter() - t0
            c = compare_masks(truth, loaded.grid.free)
            rows.append((name, look, truth.shape, c, dt))
    print(f"{'chart':20s} {'look':15s} {'size':>9s} {'IoU':>7s} {'water':>7s} "
          f"{'lost':>4s} {'split':>5s} {'mrg':>3s} {'phm':>3s} {'land':>4s} {'eras':>4s} "
          f"{'lostpx':>6s} {'inland':>6s} {'specks':>10s} {'shore':>5s}  time")
    for name, look, shape, c, dt in rows:
        print(f"{name:20s} {look:15s} {shape[0]:4d}x{shape[1]:<4d} {c.iou:7.4f} "
              f"{c.n_truth_bodies:3d}/{c.n_bodies:<3d} {c.lost:4d} {c.split:5d} {c.merged:3d} "
              f"{c.phantom:3d} {c.n_truth_land_bodies:4d} {c.land_bodies_erased:4d} "
              f"{c.land_px_lost:6d} {c.inland_px_lost:6d} {c.land_specks:4d}/{c.land_speck_px:<5d} "
              f"{c.max_shore_shift_px:5.1f}  {dt:.2f}s")
    bad = [(n, lk) for n, lk, _, c, _ in rows
           if c.land_bodies_erased or c.inland_px_lost or c.iou < 0.98 or c.merged or c.phantom
           or (lk != "imagery" and c.land_px_lost)]
    print(f"{len(rows)} chart x look rows; rule misses: "
          + (", ".join(f"{n} {lk}" for n, lk in bad) if bad else "none"))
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
