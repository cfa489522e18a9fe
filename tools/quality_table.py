"""Quality study of the DE planner on real coastlines: a markdown table.

For every scenario (a real chart, start and goal in its main water body, Lamb vortices,
static obstacles on the reference route and moving obstacles crossing it), five seeds of
the DE plan (paper settings: 100 x 200, 5 free control points) are judged on the best
path sampled every 2 m:

* collision-free: every 2 m sample in a water cell of the land mask and outside every
  obstacle at its true position at the time of passage (the obstacle table; static radii
  radius + k sigma), and
* travel time against ``engine.reference.reference_path`` (graph search in the current;
  it ignores moving obstacles), median over the seeds, within 3 %?

with and without seeding the DE from the reference route. Unseeded runs use the paper's 5
free control points; seeded runs (the recommended path,
``PlannerSettings.seed_from_reference``) are seeded as the front door seeds them: the
reference route and its alternatives (``ReferencePlanner.plan_alternatives``), the
search sized by ``engine.planner.plan_path`` (control points where the routes wind, the
"ctrl" columns; samples along the longest route). Usage::

    python -m tools.quality_table [--seeds 5] [--iterations 200] [--only NAME]
        [--modes de,seeded] [--detour 1.0] [--time-stride 4]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy import ndimage

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Case:
    name: str
    chart: str
    seed: int
    dist_km: tuple = (1.2, 2.6)  # start-goal distance range
    control_points: int = 5


CASES = [
    Case("benoits-a", "maps/charts/benoits_cove.png", 1),
    Case("benoits-b", "maps/charts/benoits_cove.png", 2),
    Case("bedford", "tests/data/charts/bedford_basin_chart.png", 3),
    Case("hatteras", "tests/data/charts/hatteras_chart.png", 4),
    Case("landes", "tests/data/charts/landes_chart.png", 5),
    Case("stockholm", "tests/data/charts/stockholm_chart.png", 6),
    Case("naeroyfjord", "tests/data/charts/naeroyfjord_chart.png", 7),
]


def _pick_endpoints(grid, rng, dist_km, d_safe):
    """Start/goal in the largest water body (clearance >= 3 d_safe), preferring a
    straight line that crosses land; distance in ``dist_km``."""
    clr = grid.clearance_m
    body, n = ndimage.label(clr >= d_safe)
    if n == 0:
        raise RuntimeError("no water with the safety distance")
    sizes = ndimage.sum(np.ones_like(body), body, index=np.arange(1, n + 1))
    main = body == (1 + int(np.argmax(sizes)))
    cand = np.argwhere(main & (clr >= max(3 * d_safe, 1.5 * grid.meters_per_pixel)))
    xy = grid.rc_to_xy(cand)
    best = None
    for _ in range(400):
        a, b = xy[rng.integers(len(xy), size=2)]
        d = np.linalg.norm(b - a) / 1000.0
        if not (dist_km[0] <= d <= dist_km[1]):
            continue
        line = a + np.linspace(0, 1, 400)[:, None] * (b - a)
        crosses = not grid.is_free(line).all()
        if crosses:
            return a, b
        if best is None:
            best = (a, b)
    if best is None:
        raise RuntimeError("no start/goal pair at the requested distance")
    return best


def build_case(case: Case):
    """(world, start, goal, reference result, description) of one scenario."""
    from engine.current import CurrentField, LambVortex
    from engine.obstacles import MovingObstacle, StaticObstacle, build_tracks
    from engine.reference import ReferencePlanner, UnreachableError
    from engine.world import Vehicle, World
    from maps.chart import load_grid

    grid = load_grid(ROOT / case.chart)
    veh = Vehicle()
    rng = np.random.default_rng(case.seed)
    a, b = _pick_endpoints(grid, rng, case.dist_km, veh.safety_distance_m)
    start = np.array([a[0], a[1], 10.0])
    goal = np.array([b[0], b[1], 20.0])
    dist = float(np.linalg.norm(b - a))
    # vortices around the route: core 0.12-0.25 of the distance, peak speed 0.4-0.8 m/s each
    vort = []
    for k in range(3):
        c = a + rng.uniform(0.15, 0.85) * (b - a) + rng.normal(0, 0.2 * dist, 2)
        d = rng.uniform(0.12, 0.25) * dist
        peak = rng.uniform(0.4, 0.8)
        G = peak * 2 * np.pi * 1.12 * d / 0.715 * rng.choice([-1, 1])
        vort.append(LambVortex(c[0], c[1], G, d))
    cur = CurrentField.from_vortices(vort, grid)
    horizon = 4.0 * dist / veh.speed_mps + 600.0
    base = World(grid, cur, build_tracks([], [], cur, horizon), veh)
    ref0 = ReferencePlanner(base).plan(start, goal)
    route, t_route = ref0.xyz, ref0.evaluation.t
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1))])

    def at_fraction(f):
        i = int(np.searchsorted(s, f * s[-1]))
        i = min(i, len(route) - 1)
        return route[i, :2], t_route[i], i

    # static obstacles on the reference route (it must go around them)
    static = []
    for f in (0.3, 0.65):
        p, _, i = at_fraction(f)
        room = float(grid.clearance_at(p))
        r = float(np.clip(0.35 * room, 15.0, 60.0))
        static.append(StaticObstacle(p[0] + rng.normal(0, 5), p[1] + rng.normal(0, 5), r, 4.0))
    # moving obstacles that cross the route 1.5-4 min before or after the vehicle passes
    # there (the reference planner ignores moving obstacles: timed so that its route
    # stays clear and the time comparison is like for like; a DE path that strays from
    # the fast route meets them)
    crossings = []
    for f in (0.45, 0.85):
        p, tp, i = at_fraction(f)
        j = min(i + 1, len(route) - 1)
        tang = route[j, :2] - route[max(i - 1, 0), :2]
        tang /= max(np.linalg.norm(tang), 1e-9)
        normal = np.array([-tang[1], tang[0]]) * rng.choice([-1, 1])
        crossings.append((p, tp, normal, rng.uniform(0.3, 0.6), rng.uniform(90.0, 240.0),
                          rng.choice([-1, 1])))

    def movers(flip):
        out = []
        for (p, tp, normal, speed, gap, sign), fl in zip(crossings, flip):
            lead = max(tp + sign * fl * gap, 0.0)  # when it reaches the route
            p0 = p - normal * speed * lead
            out.append(MovingObstacle(p0[0], p0[1], 20.0, tuple(normal * speed),
                                      drifts_with_current=False))
        return out

    ref = None
    for flip in ((1, 1), (-1, 1), (1, -1), (-1, -1)):
        moving = movers(flip)
        for attempt in range(3):
            tracks = build_tracks(static, moving, cur, horizon)
            world = World(grid, cur, tracks, veh)
            try:
                ref = ReferencePlanner(world).plan(start, goal)
                break
            except UnreachableError:
                static = [replace(o, radius=0.5 * o.radius) for o in static]
        if ref is None:
            raise RuntimeError(f"{case.name}: no reference route around the obstacles")
        if ref.evaluation.max_violation["obstacle"] == 0.0:
            break
    desc = (f"{Path(case.chart).stem} {grid.shape[0]}x{grid.shape[1]} px @ "
            f"{grid.meters_per_pixel:.0f} m, {dist / 1000:.2f} km, "
            f"max current {cur.max_speed:.2f} m/s")
    return world, start, goal, ref, desc


def collision_free(world, dense_xyz) -> bool:
    """Every 2 m sample in water (land mask) and outside every obstacle at its time."""
    from engine.evaluate import evaluate_path

    if not world.grid.is_free(dense_xyz[:, :2]).all():
        return False
    ev = evaluate_path(world, dense_xyz)
    return ev.max_violation["obstacle"] == 0.0


def run_case(case: Case, seeds, iterations, log, *, detour=None, modes=("de", "seeded"),
             time_stride=None):
    from engine.mission import N_ALTERNATIVES
    from engine.planner import make_fitness, plan_path
    from engine.reference import ReferencePlanner
    from engine.world import PlannerSettings

    t0 = time.perf_counter()
    world, start, goal, ref, desc = build_case(case)
    kw = {} if detour is None else {"detour": detour}
    row = {"name": case.name, "desc": desc, "ref_T": ref.time_s,
           "ref_ok": collision_free(world, ref.xyz)}
    for label, seeded in (("de", False), ("seeded", True)):
        if label not in modes:
            row[label] = None
            continue
        n_free = case.control_points
        settings = PlannerSettings(iterations=iterations, control_points=n_free,
                                   seed_from_reference=seeded)
        if time_stride is not None:
            settings = replace(settings, time_stride=int(time_stride))
        if seeded:
            # as the front door seeds it: the reference route and its alternatives, the
            # search sized by plan_path (samples along the longest route, control
            # points where the routes wind, engine.planner.seed_sampling)
            fit = None
            init = [ref.xyz] + [a.xyz for a in ReferencePlanner(world).plan_alternatives(
                start, goal, N_ALTERNATIVES)[1:]]
        else:
            fit = make_fitness(world, start, goal, settings, **kw)
            row["n_samples_" + label] = fit.S
            init = None
        T, ok, feas, secs = [], [], [], []
        for sd in seeds:
            st = replace(settings, seed=sd, seed_from_reference=seeded)
            r = plan_path(world, start, goal, st, fitness=fit, init=init)
            if seeded:
                row["n_samples_" + label], n_free = r.n_samples, r.ctrl.shape[0] - 2
            T.append(r.evaluation.time_s)
            ok.append(collision_free(world, r.dense_xyz))
            feas.append(r.evaluation.feasible)
            secs.append(r.timings_s["search"])
        row[label] = {"T": np.array(T), "ok": np.array(ok), "feas": np.array(feas),
                      "secs": np.median(secs), "n_free": n_free}
    row["wall_s"] = time.perf_counter() - t0
    log(f"{case.name}: {row['wall_s']:.1f} s")
    return row


def markdown(rows, n_seeds) -> str:
    head = ("| scenario | chart, distance, current | samples (DE / seeded) | reference T (s) | "
            "DE ctrl | DE median T (s) | DE / ref | DE collision-free | DE feasible | "
            "seeded ctrl | seeded median T (s) | seeded / ref | seeded collision-free | "
            "seeded feasible | search s (median) |")
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['name']} | {r['error']} |" + " |" * 13)
            continue
        cells = []
        for m in ("de", "seeded"):
            g = r[m]
            if g is None:
                cells.append("- | - | - | - | -")
                continue
            q = np.median(g["T"]) / r["ref_T"]
            cells.append(f"{g['n_free']} | {np.median(g['T']):.1f} | {q:.3f}{' ok' if q <= 1.03 else ' >3%'} | "
                         f"{g['ok'].sum()}/{n_seeds} | {g['feas'].sum()}/{n_seeds}")
        secs = " / ".join("-" if r[m] is None else f"{r[m]['secs']:.2f}" for m in ("de", "seeded"))
        lines.append(
            f"| {r['name']} | {r['desc']} | "
            f"{' / '.join(str(r.get('n_samples_' + m, '-')) for m in ('de', 'seeded'))} | "
            f"{r['ref_T']:.1f}"
            f"{'' if r['ref_ok'] else ' (hits a moving obstacle)'} | "
            f"{cells[0]} | {cells[1]} | {secs} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--only", default=None, help="run only the scenario of this name")
    ap.add_argument("--detour", type=float, default=None,
                    help="sample count: the safety distance apart along a path this many times "
                         "the start-goal distance (default engine.planner.SAMPLE_DETOUR)")
    ap.add_argument("--modes", default="de,seeded", help="comma list of de, seeded")
    ap.add_argument("--time-stride", type=int, default=None,
                    help="samples per timed chord (default PlannerSettings.time_stride)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from engine.backend import init_taichi

    init_taichi("cpu")
    rows = []
    for case in CASES:
        if args.only and case.name != args.only:
            continue
        try:
            rows.append(run_case(case, range(args.seeds), args.iterations,
                                 lambda m: print(m, file=sys.stderr), detour=args.detour,
                                 modes=tuple(args.modes.split(",")),
                                 time_stride=args.time_stride))
        except Exception as exc:  # a chart that does not load is reported, not fatal
            rows.append({"name": case.name, "error": f"{type(exc).__name__}: {exc}"[:160]})
            print(f"{case.name}: {exc}", file=sys.stderr)
    print(markdown(rows, args.seeds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
