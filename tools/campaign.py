"""Monte Carlo campaigns of the closed loop: fly N trials of a scenario, report the odds.

    python tools/campaign.py [--scenario F] [--trials N] [--out DIR]
                             [--scheduler tcp://HOST:PORT] [--workers 2] [--seed 0]
                             [--modes closed,open] [-q]

Each trial draws a true world from its seed (seed = --seed + trial index) and flies it
closed loop (replanning) and open loop (the mission plan only), as Dask tasks on a
``distributed.LocalCluster`` of --workers processes (one thread each) or on the
scheduler given. Writes into DIR (staged in a temporary folder, moved into place when
everything is written):

- trials.parquet: one row per trial and mode (trial, seed, mode, arrived, collided,
  contact, min land and obstacle clearance, travel time, replans, replan latencies, ...);
- trajectories.parquet: the flown tracks (trial, mode, t, x, y, z every few seconds);
- summary.json: per mode the success rate with its Wilson 95 % interval, collisions,
  clearance and time quantiles, replan latency quantiles, the campaign's wall time;
- report.html: the same, with the map of every trajectory and the distributions (images
  embedded: one self-contained file).

docs/closed_loop.md describes the model, the outcomes and the scenario keys.
"""

from __future__ import annotations

import argparse
import base64
import html
import io
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

ROOT = str(Path(__file__).resolve().parent.parent)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from maps.errors import InputError  # noqa: E402

DEFAULT_SCENARIO = Path(ROOT) / "tools" / "default_scenario.json"
OUTPUTS = ("trials.parquet", "trajectories.parquet", "summary.json", "report.html")


def parse_args(argv=None):
    p = argparse.ArgumentParser(
        prog="campaign", description="Closed-loop Monte Carlo campaign (Dask).")
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO),
                   help="scenario file (.json/.toml) with optional uncertainty, sensor, "
                        "replan and simulation sections (default: the bundled default)")
    p.add_argument("--trials", type=int, default=100, help="number of trials (default 100)")
    p.add_argument("--out", default="campaign_output", help="output folder")
    p.add_argument("--scheduler", default=None,
                   help="address of a running Dask scheduler (tcp://HOST:PORT); default: "
                        "a LocalCluster for this campaign")
    p.add_argument("--workers", type=int, default=2,
                   help="worker processes of the LocalCluster (default 2)")
    p.add_argument("--seed", type=int, default=0, help="base seed: trial i has seed+i")
    p.add_argument("--modes", default="closed,open",
                   help="comma-separated: closed (replanning), open (mission plan only)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario key (VALUE in JSON), e.g. "
                        "--set replan.population=24; repeatable")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    return p.parse_args(argv)


def check_args(args):
    """(MissionSpec, ClosedLoopConfig, modes, out_dir) or an InputError naming the problem;
    the scenario is validated here (without loading the chart) before any worker starts."""
    from engine.scenario import parse_scenario
    from sim.config import parse_closed_loop, split_scenario
    from sim.mission import MissionSpec
    from sim.trial import MODES
    from tools.plan_cli import check_out_dir

    if args.trials < 1:
        raise InputError(f"--trials must be >= 1, got {args.trials}")
    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
    bad = [m for m in modes if m not in MODES]
    if not modes or bad:
        raise InputError(f"--modes must be a comma-separated subset of {','.join(MODES)}, "
                         f"got {args.modes!r}")
    if args.scheduler is not None and "://" not in args.scheduler:
        raise InputError(f"--scheduler must be an address like tcp://127.0.0.1:8786, "
                         f"got {args.scheduler!r}")
    spec = MissionSpec.from_file(args.scenario)
    if args.set:
        spec = MissionSpec(apply_sets(spec.data, args.set), spec.base_dir, spec.source)
    plan_keys, closed = split_scenario(spec.data)
    sc = parse_scenario(plan_keys, spec.base_dir, source=spec.source)
    cfg = parse_closed_loop(closed, spec.source)
    if sc.chart is None or not sc.chart.image.is_file():
        raise InputError(f"{spec.source}: chart.image "
                         f"{'is missing' if sc.chart is None else repr(str(sc.chart.image)) + ' not found'}")
    if cfg.simulation.goal > len(sc.goals):
        raise InputError(f"{spec.source}: simulation.goal {cfg.simulation.goal} is not one "
                         f"of the scenario's {len(sc.goals)} goal(s)")
    return spec, sc, cfg, modes, check_out_dir(args.out)


def apply_sets(data: dict, sets) -> dict:
    """A copy of the scenario dict with each "a.b.c=JSON" of ``sets`` applied."""
    import copy

    data = copy.deepcopy(data)
    for item in sets:
        key, sep, val = item.partition("=")
        if not sep or not key:
            raise InputError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        try:
            value = json.loads(val)
        except json.JSONDecodeError:
            value = val  # a bare word: a string
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise InputError(f"--set {item!r}: {part} is not a section")
        node[parts[-1]] = value
    return data


def make_progress(quiet: bool, total: int):
    """(callback(done, total), close()): a rich bar on a terminal, a line per 10 % else."""
    if quiet:
        return None, lambda: None
    if sys.stderr.isatty():
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeElapsedColumn, TimeRemainingColumn)

        prog = Progress(TextColumn("[bold]trials"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), TimeRemainingColumn(),
                        console=Console(stderr=True))
        prog.start()
        task = prog.add_task("trials", total=total)
        return (lambda done, n: prog.update(task, completed=done)), prog.stop
    step = max(1, total // 10)

    def plain(done, n):
        if done % step == 0 or done == n:
            print(f"trials {done}/{n}", file=sys.stderr, flush=True)

    return plain, lambda: None


# --- outputs ----------------------------------------------------------------------------
def write_tables(result, tmp: Path) -> None:
    import pandas as pd

    df = pd.DataFrame(result.rows)
    df.to_parquet(tmp / "trials.parquet", index=False)
    parts = []
    for (trial, mode), tr in sorted(result.trajectories.items()):
        parts.append(pd.DataFrame({"trial": np.full(len(tr), trial, np.int32),
                                   "mode": mode, "t": tr[:, 0], "x": tr[:, 1],
                                   "y": tr[:, 2], "z": tr[:, 3]}))
    traj = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(
        columns=["trial", "mode", "t", "x", "y", "z"])
    traj.to_parquet(tmp / "trajectories.parquet", index=False)


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def figures(result, modes) -> dict:
    """Base64 PNGs: the map of every trajectory per mode, and the distributions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.grid import OccupancyGrid
    from tools.figures import _land

    info = result.info
    grid = OccupancyGrid(np.asarray(info["free"], bool), float(info["meters_per_pixel"]))
    plan_xyz, start, goal = info["plan_xyz"], info["start"], info["goal"]

    out = {}
    fig, axes = plt.subplots(1, len(modes), figsize=(6.2 * len(modes), 6.2), squeeze=False)
    for ax, mode in zip(axes[0], modes):
        _land(ax, grid)
        ok = {r["trial"]: r["success"] for r in result.rows if r["mode"] == mode}
        for (trial, m), tr in result.trajectories.items():
            if m == mode and ok.get(trial, False):
                ax.plot(tr[:, 2], tr[:, 1], "-", color="#1f77b4", lw=0.4, alpha=0.25)
        for (trial, m), tr in result.trajectories.items():
            if m == mode and not ok.get(trial, True):
                ax.plot(tr[:, 2], tr[:, 1], "-", color="#d62728", lw=0.8, alpha=0.8)
                ax.plot(tr[-1, 2], tr[-1, 1], "x", color="#d62728", ms=5)
        ax.plot(plan_xyz[:, 1], plan_xyz[:, 0], "k--", lw=1.2, label="mission plan")
        for c, r0, static in zip(info["obstacle_center"], info["obstacle_radius0"],
                                 info["obstacle_static"]):
            ax.add_patch(plt.Circle((c[0, 1], c[0, 0]), r0, fill=False, color="#444444",
                                    lw=1.0))
            if not static:
                ax.plot(c[:, 1], c[:, 0], ".", color="#888888", ms=1.5)
        ax.plot(start[1], start[0], "o", color="#ffdd00", mec="k", ms=9, label="start")
        ax.plot(goal[1], goal[0], "*", color="#2ca02c", mec="k", ms=13, label="goal")
        n_fail = sum(1 for v in ok.values() if not v)
        xm, ym = grid.extent_m  # the chart (an obstacle's track may run far off it)
        ax.set_xlim(0.0, ym)
        ax.set_ylim(0.0, xm)
        ax.set_aspect("equal")
        ax.set_xlabel("east y (m)")
        ax.set_ylabel("north x (m)")
        ax.set_title(f"{mode} loop: {len(ok)} trials, {n_fail} failed (red)")
        ax.legend(loc="lower right", fontsize=8)
    out["map"] = _png(fig)

    colours = {"closed": "#1f77b4", "open": "#ff7f0e"}
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    for key, ax, label in (("min_obstacle_clearance_m", axes[0], "min obstacle clearance (m)"),
                           ("min_land_clearance_m", axes[1], "min land clearance (m)"),
                           ("travel_time_s", axes[2], "travel time, arrived (s)")):
        vals = {}
        for mode in modes:
            v = np.array([r[key] for r in result.rows if r["mode"] == mode], float)
            vals[mode] = v[np.isfinite(v)]
        every = np.concatenate(list(vals.values()))
        lo, hi = (every.min(), every.max()) if every.size else (0.0, 1.0)
        pad = max(0.0, 1.0 - (hi - lo)) / 2  # a visible bin even when all are equal
        edges = np.linspace(lo - pad, hi + pad, 41)
        for mode, v in vals.items():
            if v.size:
                ax.hist(v, bins=edges, alpha=0.55, color=colours[mode], label=mode)
        if key != "travel_time_s":
            ax.axvline(0.0, color="k", lw=1)
        ax.set_xlabel(label)
        ax.set_ylabel("trials")
        ax.legend(fontsize=8)
    out["distributions"] = _png(fig)

    lat = np.array([v for r in result.rows if r["mode"] == "closed"
                    for v in r["replan_latencies_ms"]], float)
    if lat.size:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.hist(lat, bins=60, color="#1f77b4")
        p95 = float(np.percentile(lat, 95))
        ax.axvline(p95, color="k", ls="--", label=f"p95 {p95:.1f} ms")
        ax.axvline(100.0, color="#d62728", ls=":", label="target 100 ms")
        ax.set_xlabel("replan latency (ms, wall, inside the trials)")
        ax.set_ylabel("replans")
        ax.legend(fontsize=8)
        out["latency"] = _png(fig)
    return out


def _fmt(v, nd=3):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return html.escape(str(v))


def report_html(summary: dict, figs: dict) -> str:
    per = summary["modes"]
    modes = list(per)
    rows = [
        ("trials", lambda s: s["trials"]),
        ("arrived without contact (success)", lambda s: f"{s['successes']} "
         f"({100 * s['success_rate']:.1f} %)"),
        ("Wilson 95 % interval", lambda s: f"{100 * s['success_wilson95'][0]:.1f} - "
         f"{100 * s['success_wilson95'][1]:.1f} %"),
        ("contact with an obstacle", lambda s: s["contact_obstacle"]),
        ("contact with land", lambda s: s["contact_land"]),
        ("not arrived in the time limit", lambda s: s["timeouts"]),
        (f"closer to land than the safety distance", lambda s: s["safety_violations"]),
        ("min obstacle clearance p1 / p5 / p50 (m)", lambda s: " / ".join(
            _fmt(s["min_obstacle_clearance_m"][k]) for k in ("p1", "p5", "p50"))),
        ("min land clearance p1 / p50 (m)", lambda s: " / ".join(
            _fmt(s["min_land_clearance_m"][k]) for k in ("p1", "p50"))),
        ("travel time p5 / p50 / p95 (s)", lambda s: " / ".join(
            _fmt(s["travel_time_s"][k]) for k in ("p5", "p50", "p95"))),
        ("travel time / plan p50", lambda s: _fmt(s["travel_time_over_plan"]["p50"])),
        ("replans per trial", lambda s: _fmt(s["replans_per_trial"])),
        ("replan latency p50 / p95 / max (ms)", lambda s: " / ".join(
            _fmt(s["replan_latency_ms"][k]) for k in ("p50", "p95", "p100"))),
    ]
    head = "".join(f"<th>{html.escape(m)} loop</th>" for m in modes)
    body = "".join("<tr><td>" + html.escape(name) + "</td>" + "".join(
        f"<td>{_fmt(fn(per[m]))}</td>" for m in modes) + "</tr>" for name, fn in rows)
    meta = summary["campaign"]
    imgs = "".join(f'<h2>{html.escape(t)}</h2><img src="{figs[k]}" alt="{html.escape(t)}">'
                   for k, t in (("map", "Every trajectory"),
                                ("distributions", "Clearance and time"),
                                ("latency", "Replanning latency")) if k in figs)
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>Campaign: {html.escape(meta['scenario'])}</title>
<style>body{{font-family:sans-serif;max-width:1300px;margin:1em auto;color:#222}}
table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:3px 8px;text-align:left}}
img{{max-width:100%}}code{{background:#f3f3f3}}</style></head><body>
<h1>Closed-loop campaign: {html.escape(meta['scenario_name'] or meta['scenario'])}</h1>
<p>{meta['trials']} trials (seeds {meta['seed']} .. {meta['seed'] + meta['trials'] - 1}),
{meta['n_workers']} Dask workers at <code>{html.escape(meta['scheduler'])}</code>,
{meta['wall_s']:.1f} s of trials ({meta['trials_per_s']:.2f} trials/s, load average
{html.escape(str(meta['loadavg_start']))} at the start). Mission plan
{meta['planned_time_s']:.0f} s. Success is arrival within the arrival radius with no
contact with land or an obstacle in the true world, judged at every
{meta['dt_s']:g} s step (docs/closed_loop.md).</p>
<table><tr><th></th>{head}</tr>{body}</table>
{imgs}
</body></html>
"""


def publish(tmp: Path, out_dir: Path) -> None:
    """Move the finished outputs into out_dir (created if missing; other files kept)."""
    out_dir.mkdir(exist_ok=True)
    for name in OUTPUTS:
        os.replace(tmp / name, out_dir / name)
    shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        spec, sc, cfg, modes, out_dir = check_args(args)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from sim.campaign import run_campaign, summarize
    from tools.plan_cli import staging_dir

    os.environ.setdefault("TI_OFFLINE_CACHE_FILE_PATH", str(Path(ROOT) / ".taichi_cache"))
    pp = os.environ.get("PYTHONPATH", "")
    if ROOT not in pp.split(os.pathsep):  # local workers import this checkout
        os.environ["PYTHONPATH"] = ROOT + (os.pathsep + pp if pp else "")
    load0 = os.getloadavg()
    cb, close = make_progress(args.quiet, args.trials)
    t0 = time.perf_counter()
    try:
        result = run_campaign(spec, args.trials, seed=args.seed, scheduler=args.scheduler,
                              n_workers=args.workers, modes=modes, progress=cb)
    except InputError as exc:
        close()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. no scheduler at the address
        close()
        print(f"error: --scheduler {args.scheduler}: {exc}", file=sys.stderr)
        return 2
    finally:
        close()
    total_s = time.perf_counter() - t0
    info = result.info
    summary = {
        "campaign": {
            "scenario": str(Path(args.scenario).resolve()), "scenario_name": sc.name,
            "trials": args.trials, "seed": args.seed, "modes": list(modes),
            "scheduler": result.scheduler, "n_workers": result.n_workers,
            "wall_s": result.wall_s, "total_s": total_s,
            "cluster_start_s": result.cluster_start_s,
            "trials_per_s": args.trials / result.wall_s if result.wall_s > 0 else None,
            "worker_setup_s": sorted(result.worker_setup_s.values()),
            "loadavg_start": [round(v, 2) for v in load0],
            "loadavg_end": [round(v, 2) for v in os.getloadavg()],
            "planned_time_s": float(info["plan_time_s"]),
            "mission_setup_s": info["timings_s"],
            "replan_samples": info["replan_samples"],
            "replan_control_points": info["replan_control_points"],
            "search_margin_m": info["search_margin_m"],
            "dt_s": cfg.simulation.dt_s, "host": platform.node(),
            "cpu_count": os.cpu_count(),
        },
        "config": cfg.to_dict(),
        "modes": summarize(result.rows, sc.vehicle.safety_distance_m),
    }
    tmp = staging_dir(out_dir)
    try:
        write_tables(result, tmp)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False,
                                                     default=_json_default) + "\n")
        figs = figures(result, modes)
        (tmp / "report.html").write_text(report_html(summary, figs), encoding="utf-8")
        publish(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if not args.quiet:
        for mode, s in summary["modes"].items():
            lo, hi = s["success_wilson95"]
            lat = s["replan_latency_ms"]["p95"]
            print(f"{mode:6s} loop: {s['successes']}/{s['trials']} arrived without contact "
                  f"({100 * s['success_rate']:.1f} %, Wilson 95 % {100 * lo:.1f}-{100 * hi:.1f} %)"
                  + (f", replan p95 {lat:.1f} ms" if lat is not None else ""))
        print(f"{args.trials} trials in {result.wall_s:.1f} s on {result.n_workers} workers; "
              f"wrote {out_dir}")
    return 0


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON: {type(o).__name__}")


if __name__ == "__main__":
    sys.exit(main())
