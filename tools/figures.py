"""The paper's figures (Fig. 2-6) from a planned mission, as PNG files.

Plots are drawn north up: the horizontal axis is east (the frame's y), the vertical axis
north (the frame's x), both in metres from the chart's south-west corner.
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

LAND_CMAP = ListedColormap(["#c8b27a", "#ffffff"])  # land buff, water white
PATH_COLOURS = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]


def _land(ax, grid, water_alpha=1.0):
    xm, ym = grid.extent_m
    ax.imshow(grid.free.astype(float), cmap=LAND_CMAP, extent=[0, ym, 0, xm], origin="upper",
              interpolation="nearest", vmin=0, vmax=1, alpha=water_alpha, zorder=0)
    ax.set_xlim(0, ym)
    ax.set_ylim(0, xm)
    ax.set_aspect("equal")
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")


def _paths(ax, mission, with_label=True):
    for k, g in enumerate(mission.goals):
        xyz = g.xyz
        c = PATH_COLOURS[k % len(PATH_COLOURS)]
        ax.plot(xyz[:, 1], xyz[:, 0], "-", color=c, lw=2.0, zorder=5,
                label=f"goal {k + 1}: {g.travel_time_s:.0f} s" if with_label else None)
        if g.reference_xyz is not None:
            ax.plot(g.reference_xyz[:, 1], g.reference_xyz[:, 0], ":", color=c, lw=1.2,
                    zorder=4, label=f"reference {k + 1}: {g.reference_time_s:.0f} s"
                    if with_label else None)
        ax.plot(xyz[-1, 1], xyz[-1, 0], "*", color=c, ms=14, mec="k", zorder=6)
    s = mission.goals[0].xyz[0]
    ax.plot(s[1], s[0], "o", color="#ffdd00", ms=10, mec="k", zorder=6, label="start")


def figure_current(mission, path):
    """Fig. 2: current magnitude (colour) and arrows, with the planned paths."""
    grid, cur = mission.world.grid, mission.world.current
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    xs = cur.x0 + cur.dx * np.arange(cur.u_north.shape[0])
    ys = cur.y0 + cur.dy * np.arange(cur.u_north.shape[1])
    speed = np.hypot(cur.u_north, cur.v_east)
    m = ax.pcolormesh(ys, xs, speed, cmap="jet", shading="auto", zorder=0)
    fig.colorbar(m, ax=ax, label="current speed (m/s)", shrink=0.85)
    step = max(1, int(round(max(speed.shape) / 25)))
    # quiver(X=east, Y=north, U=east component, V=north component), arrays [north, east]
    ax.quiver(ys[::step], xs[::step], cur.v_east[::step, ::step], cur.u_north[::step, ::step],
              color="k", width=0.002, zorder=2)
    land = np.ma.masked_where(grid.free, np.ones(grid.shape))
    xm, ym = grid.extent_m
    ax.imshow(land, cmap=ListedColormap(["#6b5a3a"]), extent=[0, ym, 0, xm], origin="upper",
              interpolation="nearest", zorder=1)
    ax.set_xlim(0, ym)
    ax.set_ylim(0, xm)
    ax.set_aspect("equal")
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")
    _paths(ax, mission)
    ax.legend(loc="best", fontsize=8, framealpha=0.9)
    ax.set_title("Fig. 2 - path in the current (Lamb vortices)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_scenario(mission, path, n_times=4):
    """Fig. 3: land, obstacles (moving ones at several times), every goal's path."""
    grid, obs = mission.world.grid, mission.world.obstacles
    fig, ax = plt.subplots(figsize=(7.5, 7))
    _land(ax, grid)
    t_end = max(g.travel_time_s for g in mission.goals)
    times = np.linspace(0.0, t_end, n_times)
    n_obs = obs.center.shape[0]
    for j in range(n_obs):
        if obs.is_static[j]:
            c, r = obs.at(0.0)
            ax.add_patch(Circle((c[j, 1], c[j, 0]), r[j], fc="#444444", ec="k", alpha=0.6,
                                zorder=3))
            ax.add_patch(Circle((c[j, 1], c[j, 0]), obs.nominal_radius[j], fc="none",
                                ec="k", ls="--", lw=0.8, zorder=3))
        else:
            for a, t in enumerate(times):
                c, r = obs.at(t)
                alpha = 0.15 + 0.55 * a / max(1, n_times - 1)
                ax.add_patch(Circle((c[j, 1], c[j, 0]), r[j], fc="#e377c2", ec="#7f1d5a",
                                    alpha=alpha, zorder=3))
            track = obs.at(np.linspace(0, t_end, 50))[0][:, j]
            ax.plot(track[:, 1], track[:, 0], "-", color="#7f1d5a", lw=0.8, zorder=3)
    # where each vehicle is at those times
    for k, g in enumerate(mission.goals):
        c = PATH_COLOURS[k % len(PATH_COLOURS)]
        for t in times:
            p = np.array([np.interp(t, g.t, g.xyz[:, i]) for i in range(2)])
            ax.plot(p[1], p[0], "o", color=c, ms=4, mec="k", zorder=7)
    _paths(ax, mission)
    ax.plot([], [], "o", color="#444444", alpha=0.6, label="static obstacle (R + k sigma)")
    ax.plot([], [], "o", color="#e377c2", label="moving obstacle at t = "
            + ", ".join(f"{t:.0f}" for t in times) + " s")
    ax.legend(loc="best", fontsize=7, framealpha=0.9)
    ax.set_title("Fig. 3 - one start, every goal, among uncertain obstacles")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_3d(mission, path):
    """Fig. 4: the paths in three dimensions (depth down)."""
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    grid = mission.world.grid
    H, W = grid.shape
    res = grid.meters_per_pixel
    step = max(1, int(round(max(H, W) / 80)))
    land = ~grid.free[::step, ::step]
    rr, cc = np.nonzero(land)
    xy = grid.rc_to_xy(np.stack([rr * step, cc * step], axis=-1))
    ax.scatter(xy[:, 1], xy[:, 0], np.zeros(len(xy)), s=2, c="#8c6d31", alpha=0.4)
    for k, g in enumerate(mission.goals):
        c = PATH_COLOURS[k % len(PATH_COLOURS)]
        ax.plot(g.xyz[:, 1], g.xyz[:, 0], g.xyz[:, 2], color=c, lw=2.2,
                label=f"goal {k + 1}")
        if g.de_xyz is not None:
            ax.plot(g.de_xyz[:, 1], g.de_xyz[:, 0], g.de_xyz[:, 2], color=c, lw=1, ls="--",
                    label=f"goal {k + 1}: DE before refinement")
    zmax = max(float(np.max(g.xyz[:, 2])) for g in mission.goals)
    ax.set_zlim(max(zmax * 1.2, 1.0), 0)
    ax.set_xlim(0, W * res)
    ax.set_ylim(0, H * res)
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")
    ax.set_zlabel("depth z (m)")
    ax.legend(fontsize=8)
    ax.set_title("Fig. 4 - paths in 3-D")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_convergence(mission, path):
    """Fig. 5: cost and violation (penalty) over generations, per goal: the best member
    (solid) and the population's median (dashed)."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for k, g in enumerate(mission.goals):
        c = PATH_COLOURS[k % len(PATH_COLOURS)]
        de = g.de
        cost = np.asarray(de.history_best_cost)
        gen = np.arange(len(cost))
        a1.plot(gen, cost, color=c, label=f"goal {k + 1}: best")
        a2.plot(gen, np.asarray(de.history_best_penalty), color=c, label=f"goal {k + 1}: best")
        a1.plot(gen, np.asarray(de.history_median_cost), color=c, ls="--", lw=1,
                label=f"goal {k + 1}: population median")
        a2.plot(gen, np.asarray(de.history_median_penalty), color=c, ls="--", lw=1,
                label=f"goal {k + 1}: population median")
    a1.set_ylabel("cost C = T + penalty (s)")
    a1.set_yscale("log")
    a2.set_ylabel("violation (penalty, s)")
    a2.set_yscale("symlog", linthresh=1.0)
    a2.set_ylim(bottom=0)
    a2.set_xlabel("generation (0 = initial population)")
    a1.legend(fontsize=7)
    a1.grid(alpha=0.3)
    a2.grid(alpha=0.3)
    a1.set_title("Fig. 5 - DE convergence")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_kinematics(mission, path):
    """Fig. 6: surge, sway, pitch, yaw rate and depth along the path against their limits."""
    veh = mission.world.vehicle
    fig, axes = plt.subplots(5, 1, figsize=(7.5, 10), sharex=False)
    rows = [
        ("surge u (m/s)", "u", 1.0, (veh.surge_min_mps, veh.surge_max_mps)),
        ("sway v (m/s)", "v", 1.0, (-veh.sway_max_mps, veh.sway_max_mps)),
        ("pitch theta (deg)", "theta", 180 / np.pi,
         (-np.degrees(veh.pitch_max_rad), np.degrees(veh.pitch_max_rad))),
        ("yaw rate (deg/s)", "yaw_rate", 180 / np.pi,
         (-np.degrees(veh.yaw_rate_max_rad_s), np.degrees(veh.yaw_rate_max_rad_s))),
        ("depth z (m)", "z", 1.0, (veh.depth_min_m, veh.depth_max_m)),
    ]
    for ax, (label, key, scale, (lo, hi)) in zip(axes, rows):
        for k, g in enumerate(mission.goals):
            ev = g.evaluation
            c = PATH_COLOURS[k % len(PATH_COLOURS)]
            if key == "z":
                ax.plot(ev.t, ev.xyz[:, 2], color=c, label=f"goal {k + 1}")
            elif key == "yaw_rate":
                ax.plot(ev.t[1:-1], np.asarray(ev.yaw_rate) * scale, color=c)
            else:
                tm = 0.5 * (ev.t[1:] + ev.t[:-1])
                ax.plot(tm, np.asarray(getattr(ev, key)) * scale, color=c)
        ax.axhline(lo, color="r", ls="--", lw=1)
        ax.axhline(hi, color="r", ls="--", lw=1)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    axes[-1].legend(fontsize=8)
    if axes[-1].get_ylim()[0] < axes[-1].get_ylim()[1]:
        axes[-1].invert_yaxis()
    axes[0].set_title("Fig. 6 - kinematics along the path, limits dashed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


FIGURES = {
    "fig2_current.png": figure_current,
    "fig3_scenario.png": figure_scenario,
    "fig4_3d.png": figure_3d,
    "fig5_convergence.png": figure_convergence,
    "fig6_kinematics.png": figure_kinematics,
}


def _draw(mission, names, out_dir):
    for name in names:
        FIGURES[name](mission, os.path.join(out_dir, name))


def write_figures(mission, out_dir, *, jobs: int = 2) -> list[str]:
    """Draw every figure into out_dir; returns the file names written.

    With ``jobs`` > 1 on a system with fork, a forked child draws every other figure
    while this process draws the rest (the plotting is single-threaded and CPU-bound).
    """
    names = list(FIGURES)
    if jobs > 1 and hasattr(os, "fork"):
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        child = ctx.Process(target=_draw, args=(mission, names[1::2], out_dir), daemon=True)
        child.start()
        try:
            _draw(mission, names[0::2], out_dir)
        finally:
            child.join()
        if child.exitcode != 0:
            raise RuntimeError(f"drawing figures {names[1::2]} failed (exit {child.exitcode})")
    else:
        _draw(mission, names, out_dir)
    return names
