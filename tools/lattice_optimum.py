"""Exact optimum of a fine lattice, computed once, offline, for the bench charts.

An independent check of the reference planner (engine/reference.py), written to be read
and believed rather than to be fast; it shares no code with the planner beyond the model
itself (the chart's clearance field, the current's interpolation, the exact kinematics
``engine.kinematics.ground_speed`` and the evaluator):

* nodes: every cell centre with clearance >= the safety distance that lies outside every
  static obstacle's collision radius;
* edges: every move (di, dj) with max(|di|, |dj|) <= reach and gcd(|di|, |dj|) = 1 (reach 5:
  80 directions, within 0.49 % of the straight line in still open water, whatever the
  direction), between two nodes, kept when every cut point of its ceil(L / step) equal
  parts has clearance >= the safety distance (all of them checked, no bound used), the
  segment keeps its distance from every static obstacle (exact segment-circle distance)
  and every part is flyable; its time is the sum over the parts of part length / ground
  speed for the current at the part's midpoint (docs/model.md);
* the start and the goal join every node within ``reach`` cells by a straight segment
  checked the same way (clearance >= min(safety distance, the point's own clearance)),
  and the straight start-goal segment is a candidate too;
* Dijkstra (scipy.sparse.csgraph) over the whole chart.

The result is the optimum over every path of the lattice: no corridor, no heuristic.
Moving obstacles are not part of it (no static graph can hold them).

Usage::

    python tools/lattice_optimum.py tests/data/scale/portland_500.json [--reach 5]
        [--out FILE]       # default: beside the scenario, NAME_lattice.json
    python tools/lattice_optimum.py --verify   # open-water check against Zermelo times

The output JSON holds, per goal, the lattice time (sum of edge times), the evaluator's
time of the same route (``evaluate_path`` on the route cut at the sample step, with depth
linear from the start's to the goal's), the route's corners, and the settings and sizes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import resource
import sys
import time

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from engine.evaluate import densify, evaluate_path  # noqa: E402
from engine.kinematics import ground_speed  # noqa: E402

CHUNK = 400_000  # edges per batch (bounds the memory of the sampled points)


def all_moves(reach: int) -> list[tuple[int, int]]:
    """Every move (di, dj) != 0 with max(|di|, |dj|) <= reach and gcd(|di|, |dj|) = 1."""
    return [(di, dj) for di in range(-reach, reach + 1) for dj in range(-reach, reach + 1)
            if (di, dj) != (0, 0) and math.gcd(abs(di), abs(dj)) == 1]


def static_obstacles(world):
    obs = world.obstacles
    if obs is None or not obs.n_obs or not obs.is_static.any():
        return np.zeros((0, 2)), np.zeros(0)
    st = obs.is_static
    return np.asarray(obs.center[st, 0], float), np.asarray(obs.radius[st, 0], float)


def outside_circles(a, b, centers, radii) -> np.ndarray:
    """True where segment a-b (m, 2) keeps distance >= r from every circle (exact)."""
    ok = np.ones(len(a), dtype=bool)
    ab = b - a
    L2 = np.sum(ab * ab, axis=1)
    for c, r in zip(centers, radii):
        f = np.clip(np.sum((c - a) * ab, axis=1) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
        closest = a + f[:, None] * ab
        ok &= np.hypot(closest[:, 0] - c[0], closest[:, 1] - c[1]) >= r
    return ok


def segment_times(world, a, b, step, min_clearance, both=False):
    """Time of every straight segment a -> b (m, 2), and whether it may be flown.

    Cut into n = ceil(L / step) equal parts; valid when every cut point (the n - 1 inner
    ones and both ends) has clearance >= min_clearance, the segment keeps off every static
    obstacle and every part is flyable. Time = sum of part length / ground speed at the
    part's midpoint. With ``both``, also the reverse segment b -> a (the same parts, the
    same cut points, flown the other way): (t_ab, ok_ab, t_ba, ok_ba).
    """
    V = world.vehicle.speed_mps
    grid = world.grid
    d = b - a
    L = np.hypot(d[:, 0], d[:, 1])
    n = np.maximum(1, np.ceil(L / step - 1e-12).astype(np.int64))
    mc = np.broadcast_to(np.asarray(min_clearance, float), L.shape)
    clear = (grid.clearance_at(a) >= mc) & (grid.clearance_at(b) >= mc)
    t_ab, t_ba = np.zeros(len(L)), np.zeros(len(L))
    fly_ab, fly_ba = np.ones(len(L), bool), np.ones(len(L), bool)
    e = np.zeros((len(L), 3))
    e[:, :2] = d / np.where(L > 0, L, 1.0)[:, None]
    for k in range(int(n.max())):
        has = k < n
        if k >= 1:  # inner cut point k (of segments with more than k parts)
            p = a + (k / n)[:, None] * d
            clear &= ~has | (grid.clearance_at(p) >= mc)
        c = world.current.sample(a + ((k + 0.5) / n)[:, None] * d)
        s, fly = ground_speed(e, c, V)
        t_ab += np.where(has, (L / n) / s, 0.0)
        fly_ab &= ~has | fly
        if both:
            s, fly = ground_speed(-e, c, V)
            t_ba += np.where(has, (L / n) / s, 0.0)
            fly_ba &= ~has | fly
    c, r = static_obstacles(world)
    clear &= outside_circles(a, b, c, r)
    if both:
        return t_ab, clear & fly_ab, t_ba, clear & fly_ba
    return t_ab, clear & fly_ab


def node_mask(world) -> np.ndarray:
    """(H, W) north-up (row i at x = (i + 0.5) res): the lattice's nodes."""
    grid = world.grid
    H, W = grid.shape
    res = grid.meters_per_pixel
    mask = grid.free[::-1] & (grid.clearance_north_up >= world.vehicle.safety_distance_m)
    x = (np.arange(H)[:, None] + 0.5) * res
    y = (np.arange(W)[None, :] + 0.5) * res
    for c, r in zip(*static_obstacles(world)):
        mask &= np.hypot(x - c[0], y - c[1]) >= r
    return mask


def step_of(world) -> float:
    res = world.grid.meters_per_pixel
    d = world.vehicle.safety_distance_m
    return 0.5 * res if d <= 0 else min(0.5 * res, d)


def lattice_graph(world, reach: int, log=print):
    """The lattice over the whole chart as a CSR matrix (H W + 2 nodes: the last two are
    left for the start and the goal), and the node mask."""
    grid = world.grid
    H, W = grid.shape
    res = grid.meters_per_pixel
    d_safe = world.vehicle.safety_distance_m
    step = step_of(world)
    mask = node_mask(world)
    I, J = np.nonzero(mask)
    rows, cols, data = [], [], []
    t0 = time.time()
    # one move of each opposite pair; its reverse is the same segment flown back
    moves = [(di, dj) for di, dj in all_moves(reach) if (di, dj) > (-di, -dj)]
    for m, (di, dj) in enumerate(moves):
        I2, J2 = I + di, J + dj
        inside = (I2 >= 0) & (I2 < H) & (J2 >= 0) & (J2 < W)
        sel = np.flatnonzero(inside)
        sel = sel[mask[I2[sel], J2[sel]]]
        for lo in range(0, sel.size, CHUNK):
            s = sel[lo:lo + CHUNK]
            a = np.stack([(I[s] + 0.5) * res, (J[s] + 0.5) * res], axis=1)
            b = a + np.array([di * res, dj * res])
            t_ab, ok_ab, t_ba, ok_ba = segment_times(world, a, b, step, d_safe, both=True)
            src = (I[s] * W + J[s]).astype(np.int32)
            dst = (I2[s] * W + J2[s]).astype(np.int32)
            rows += [src[ok_ab], dst[ok_ba]]
            cols += [dst[ok_ab], src[ok_ba]]
            data += [t_ab[ok_ab], t_ba[ok_ba]]
        log(f"  move {m + 1}/{len(moves)} ({di:+d},{dj:+d}): {sum(r.size for r in rows):,} "
            f"edges, {time.time() - t0:.0f} s")
    n = H * W + 2
    rows = np.concatenate(rows)
    cols = np.concatenate(cols)
    data = np.concatenate(data)
    csr = sparse.csr_matrix((data, (rows, cols)), shape=(n, n))
    del rows, cols, data
    return csr, mask


def link_edges(world, mask, p, reach: int, outgoing: bool):
    """Edges between point p and the nodes within ``reach`` cells: (cells, times)."""
    grid = world.grid
    H, W = grid.shape
    res = grid.meters_per_pixel
    ic, jc = int(min(max(p[0] // res, 0), H - 1)), int(min(max(p[1] // res, 0), W - 1))
    ii, jj = np.mgrid[max(0, ic - reach):min(H, ic + reach + 1),
                      max(0, jc - reach):min(W, jc + reach + 1)]
    ii, jj = ii.ravel(), jj.ravel()
    keep = mask[ii, jj]
    ii, jj = ii[keep], jj[keep]
    nodes = np.stack([(ii + 0.5) * res, (jj + 0.5) * res], axis=1)
    pp = np.broadcast_to(np.asarray(p, float)[:2], nodes.shape)
    thr = min(world.vehicle.safety_distance_m, float(grid.clearance_at(np.asarray(p[:2]))))
    t, ok = segment_times(world, pp, nodes, step_of(world), thr) if outgoing else \
        segment_times(world, nodes, pp, step_of(world), thr)
    return (ii * W + jj)[ok], t[ok]


def compress(xy: np.ndarray) -> np.ndarray:
    """Drop the corners where the route goes straight on (same move before and after)."""
    if len(xy) <= 2:
        return xy
    d = np.diff(xy, axis=0)
    keep = np.ones(len(xy), dtype=bool)
    cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
    dot = np.sum(d[:-1] * d[1:], axis=1)
    keep[1:-1] = ~((np.abs(cross) < 1e-9) & (dot > 0))
    return xy[keep]


def with_depth(xy, z0, z1):
    h = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    frac = h / h[-1] if h[-1] > 0 else np.linspace(0, 1, len(h))
    return np.column_stack([xy, z0 + frac * (z1 - z0)])


def lattice_optimum(world, start, goals, reach: int = 5, log=print) -> list[dict]:
    """The lattice optimum from start to each goal (one Dijkstra)."""
    grid = world.grid
    H, W = grid.shape
    res = grid.meters_per_pixel
    step = step_of(world)
    csr, mask = lattice_graph(world, reach, log=log)
    s_node = H * W
    start = np.asarray(start, float)
    s_cells, s_t = link_edges(world, mask, start[:2], reach, outgoing=True)
    # the start's row: append its links (CSR rows of the last two nodes are empty)
    indptr = csr.indptr.copy()
    indices = np.concatenate([csr.indices, s_cells.astype(csr.indices.dtype)])
    data = np.concatenate([csr.data, s_t])
    indptr[s_node + 1:] += s_cells.size
    csr = sparse.csr_matrix((data, indices, indptr), shape=csr.shape)
    t0 = time.time()
    dist, pred = dijkstra(csr, directed=True, indices=s_node, return_predecessors=True)
    log(f"  dijkstra: {time.time() - t0:.1f} s over {csr.nnz:,} edges")
    out = []
    for goal in goals:
        goal = np.asarray(goal, float)
        g_cells, g_t = link_edges(world, mask, goal[:2], reach, outgoing=False)
        total = dist[g_cells] + g_t
        best = {"lattice_time_s": math.inf}
        if total.size and np.isfinite(total).any():
            k = int(np.argmin(total))
            node = int(g_cells[k])
            cells = []
            while node != s_node:
                cells.append(node)
                node = int(pred[node])
            cells = np.array(cells[::-1])
            xy = np.vstack([start[:2], np.stack([(cells // W + 0.5) * res,
                                                 (cells % W + 0.5) * res], axis=1), goal[:2]])
            best = {"lattice_time_s": float(total[k]), "xy": xy}
        thr = min(world.vehicle.safety_distance_m, float(grid.clearance_at(start[:2])),
                  float(grid.clearance_at(goal[:2])))
        t_d, ok_d = segment_times(world, start[None, :2], goal[None, :2], step, thr)
        if ok_d[0] and t_d[0] < best["lattice_time_s"]:
            best = {"lattice_time_s": float(t_d[0]), "xy": np.array([start[:2], goal[:2]])}
        if "xy" not in best:
            out.append({"goal": goal.tolist(), "reachable": False})
            continue
        xyz = with_depth(best["xy"], start[2], goal[2])
        ev = evaluate_path(world, densify(xyz, step))
        corners = with_depth(compress(best["xy"]), start[2], goal[2])
        out.append({"goal": goal.tolist(), "reachable": True,
                    "lattice_time_s": best["lattice_time_s"],
                    "evaluated_time_s": float(ev.time_s), "length_m": float(ev.length_m),
                    "n_corners": int(len(corners)),
                    "route": [[round(float(v), 3) for v in p] for p in corners]})
    return out


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def run_scenario(path, reach: int, out_path=None) -> dict:
    from engine.scenario import build_world, scenario_grid, load_scenario

    t0 = time.time()
    sc = load_scenario(path)
    grid = scenario_grid(sc)
    world = build_world(sc, grid)
    print(f"{path}: {grid.shape[0]}x{grid.shape[1]} px, reach {reach} "
          f"({len(all_moves(reach))} directions)", flush=True)
    goals = lattice_optimum(world, sc.start, sc.goals, reach,
                            log=lambda m: print(m, flush=True))
    chart = sc.chart.image if hasattr(sc, "chart") else None
    result = {
        "scenario": os.path.basename(path),
        "chart_sha256": file_sha256(chart) if chart and os.path.exists(chart) else None,
        "method": "Dijkstra over the whole chart, every move up to reach cells "
                  "(tools/lattice_optimum.py)",
        "reach": reach, "n_directions": len(all_moves(reach)),
        "sample_step_m": step_of(world),
        "safety_distance_m": world.vehicle.safety_distance_m,
        "grid_shape": list(grid.shape), "n_nodes": int(node_mask(world).sum()),
        "start": list(map(float, sc.start)), "goals": goals,
        "runtime_s": round(time.time() - t0, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
    }
    if out_path is None:
        base = os.path.splitext(path)[0]
        out_path = base + "_lattice.json"
    with open(out_path, "w") as fh:
        json.dump(result, fh, indent=1)
        fh.write("\n")
    for g in goals:
        if g["reachable"]:
            print(f"  goal {g['goal']}: lattice {g['lattice_time_s']:.2f} s, evaluated "
                  f"{g['evaluated_time_s']:.2f} s, {g['n_corners']} corners")
    print(f"wrote {out_path} ({result['runtime_s']} s, {result['peak_rss_mb']} MB)")
    return result


def open_water_check(reach: int = 5, size: int = 120, res: float = 10.0) -> list[dict]:
    """Lattice optimum against the exact time in open water with a uniform current.

    In a uniform current the straight line is the fastest path (Zermelo) and its time is
    L / ground_speed; the lattice can only approximate the direction. Returns per case the
    ratio lattice time / exact time.
    """
    from engine.current import CurrentField
    from engine.obstacles import ObstacleTracks
    from engine.world import Vehicle, World
    from maps.grid import OccupancyGrid

    grid = OccupancyGrid(np.ones((size, size), bool), res)
    out = []
    L = 0.8 * size * res
    for cur in ((0.0, 0.0), (0.9, -0.6)):
        world = World(grid, CurrentField.uniform(*cur, grid), ObstacleTracks.empty(),
                      Vehicle())
        for ang in (0.0, 5.71, 11.3, 20.0, 26.57, 33.0, 45.0, 63.0, 101.0):
            a = np.radians(ang)
            c = np.array([0.5 * size * res] * 2)
            start = c - 0.5 * L * np.array([np.cos(a), np.sin(a)])
            goal = c + 0.5 * L * np.array([np.cos(a), np.sin(a)])
            # move both ends off the straight line's lattice (no shortcut by the direct
            # segment: it is excluded here so that the lattice itself is measured)
            res_ = lattice_optimum_no_direct(world, start, goal, reach)
            e = np.array([np.cos(a), np.sin(a), 0.0])
            s, _ = ground_speed(e, np.array(cur), world.vehicle.speed_mps)
            exact = L / float(s)
            out.append({"current": cur, "angle_deg": ang, "lattice_s": res_,
                        "exact_s": exact, "ratio": res_ / exact})
    return out


def lattice_optimum_no_direct(world, start, goal, reach):
    """Lattice time start -> goal without the direct segment (for open_water_check)."""
    grid = world.grid
    H, W = grid.shape
    csr, mask = lattice_graph(world, reach, log=lambda m: None)
    s_node = H * W
    s_cells, s_t = link_edges(world, mask, start, reach, outgoing=True)
    indptr = csr.indptr.copy()
    indptr[s_node + 1:] += s_cells.size
    csr = sparse.csr_matrix((np.concatenate([csr.data, s_t]),
                             np.concatenate([csr.indices, s_cells.astype(csr.indices.dtype)]),
                             indptr), shape=csr.shape)
    dist = dijkstra(csr, directed=True, indices=s_node)
    g_cells, g_t = link_edges(world, mask, goal, reach, outgoing=False)
    return float(np.min(dist[g_cells] + g_t))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", nargs="*", help="scenario files (JSON or TOML)")
    p.add_argument("--reach", type=int, default=5, help="longest move in cells (default 5)")
    p.add_argument("--out", default=None, help="output JSON (one scenario only)")
    p.add_argument("--verify", action="store_true",
                   help="check the lattice against exact open-water times and exit")
    args = p.parse_args(argv)
    if args.verify:
        rows = open_water_check(args.reach)
        worst = max(r["ratio"] for r in rows)
        for r in rows:
            print(f"current {r['current']}, {r['angle_deg']:6.2f} deg: lattice "
                  f"{r['lattice_s']:.3f} s, exact {r['exact_s']:.3f} s, "
                  f"+{100 * (r['ratio'] - 1):.3f} %")
        print(f"worst: +{100 * (worst - 1):.3f} %")
        return 0 if worst <= 1.005 else 1
    if not args.scenario:
        p.error("give scenario files or --verify")
    if args.out and len(args.scenario) > 1:
        p.error("--out takes one scenario")
    for path in args.scenario:
        run_scenario(path, args.reach, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
