"""The paper's figures (Fig. 1-6) from a planned mission, as PNG files.

Plots are drawn north up: the horizontal axis is east (the frame's y), the vertical axis
north (the frame's x), both in metres from the chart's south-west corner. On a
georeferenced chart a latitude/longitude graticule is drawn over the chart, labelled in
degrees and minutes on the top and right edges (on a projected chart its lines lean by the
meridian convergence).

Only documented attributes of the mission are read: ``mission.world`` (grid, current,
obstacles, vehicle), ``mission.scenario`` (chart image, planner settings) and per goal
``xyz``, ``t``, ``evaluation``, ``de``, ``de_xyz``, ``reference``, ``travel_time_s``.
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle, Patch, Rectangle  # noqa: E402

LAND_COLOUR = "#c8b27a"
LAND_CMAP = ListedColormap([LAND_COLOUR, "#ffffff"])  # land buff, water white
PATH_COLOURS = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]
LIMIT_STYLE = dict(color="0.25", ls=(0, (5, 3)), lw=1.0)  # neutral: no goal's colour
GRATICULE_STYLE = dict(colors="0.45", linewidths=0.5, linestyles=":")
MOVING_FACE, MOVING_EDGE = "#e377c2", "#7f1d5a"
DPI = 110


def _colour(k):
    return PATH_COLOURS[k % len(PATH_COLOURS)]


# --- graticule -------------------------------------------------------------------------
_STEPS_MIN = (0.25, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600)


def _dm(value_deg: float, pos: str, neg: str, step_min: float) -> str:
    """Degrees-minutes label, e.g. 58°08'W or 49°01.5'N."""
    hemi = pos if value_deg >= 0 else neg
    total = round(abs(value_deg) * 60.0 / min(step_min, 1.0)) * min(step_min, 1.0)
    d, m = divmod(total, 60.0)
    mins = f"{m:04.1f}" if step_min < 1 else f"{int(round(m)):02d}"
    return f"{int(d)}\u00b0{mins}'{hemi}"


def _nice_levels(lo: float, hi: float, want: int = 4):
    """Graticule values (degrees) between lo and hi at a 'nice' step in minutes."""
    span_min = (hi - lo) * 60.0
    step = next((s for s in _STEPS_MIN if span_min / s <= want + 1), _STEPS_MIN[-1])
    start = np.ceil(lo * 60.0 / step) * step
    return np.arange(start, hi * 60.0 + 1e-9, step) / 60.0, step


def draw_graticule(ax, grid, extent=None):
    """Latitude/longitude lines over the chart, labelled in degrees-minutes on the top
    (longitude) and right (latitude) edges. Nothing on an ungeoreferenced chart."""
    if grid.georef is None:
        return
    xm, ym = grid.extent_m if extent is None else extent
    n = 60
    xs, ys = np.linspace(0, xm, n), np.linspace(0, ym, n)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    ll = grid.xy_to_latlon(np.stack([X, Y], -1))
    lat, lon = ll[..., 0], ll[..., 1]
    lon_levels, lon_step = _nice_levels(lon.min(), lon.max())
    lat_levels, lat_step = _nice_levels(lat.min(), lat.max())
    kw = dict(GRATICULE_STYLE, zorder=1.5)
    if len(lon_levels):
        ax.contour(Y, X, lon, levels=lon_levels, **kw)
    if len(lat_levels):
        ax.contour(Y, X, lat, levels=lat_levels, **kw)
    # where the lines meet the top and right edges
    top_lon = lon[-1]  # along y at x = xm
    right_lat = lat[:, -1]  # along x at y = ym
    top = [(np.interp(v, top_lon, ys), v) for v in lon_levels
           if top_lon.min() <= v <= top_lon.max()]
    right = [(np.interp(v, right_lat, xs), v) for v in lat_levels
             if right_lat.min() <= v <= right_lat.max()]
    sec_x = ax.secondary_xaxis("top")
    sec_x.set_label("longitude graticule")
    sec_x.set_xticks([p for p, _ in top], [_dm(v, "E", "W", lon_step) for _, v in top])
    sec_x.tick_params(labelsize=7, colors="0.3")
    sec_y = ax.secondary_yaxis("right")
    sec_y.set_label("latitude graticule")
    sec_y.set_yticks([p for p, _ in right], [_dm(v, "N", "S", lat_step) for _, v in right])
    sec_y.tick_params(labelsize=7, colors="0.3")
    for lab in sec_y.get_yticklabels():
        lab.set_rotation(90)
        lab.set_va("center")


# --- shared pieces ----------------------------------------------------------------------
def _frame_axes(ax, grid, bounds=None):
    """North-up metre axes; bounds (ymin, ymax, xmin, xmax) may exceed the chart, the area
    off the chart then shaded."""
    xm, ym = grid.extent_m
    y0, y1, x0, x1 = (0.0, ym, 0.0, xm) if bounds is None else bounds
    ax.set_xlim(y0, y1)
    ax.set_ylim(x0, x1)
    ax.set_aspect("equal")
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")
    if bounds is not None and (y0 < 0 or x0 < 0 or y1 > ym or x1 > xm):
        ax.set_facecolor("#ececec")
        ax.add_patch(Rectangle((0, 0), ym, xm, fill=False, ec="0.3", lw=0.8, zorder=1.6))
        ax.text(y1, x1, "grey: off the chart ", ha="right", va="top", fontsize=7, color="0.35",
                zorder=8)


def _land(ax, grid):
    xm, ym = grid.extent_m
    ax.imshow(grid.free.astype(float), cmap=LAND_CMAP, extent=[0, ym, 0, xm], origin="upper",
              interpolation="nearest", vmin=0, vmax=1, zorder=0)


def _paths(ax, mission, with_label=True):
    for k, g in enumerate(mission.goals):
        xyz = g.xyz
        c = _colour(k)
        ax.plot(xyz[:, 1], xyz[:, 0], "-", color=c, lw=2.0, zorder=5,
                label=f"goal {k + 1}: {g.travel_time_s:.0f} s" if with_label else None)
        if g.reference_xyz is not None:
            ax.plot(g.reference_xyz[:, 1], g.reference_xyz[:, 0], ":", color=c, lw=1.2,
                    zorder=4, label=f"reference route {k + 1}: {g.reference_time_s:.0f} s"
                    if with_label else None)
        ax.plot(xyz[-1, 1], xyz[-1, 0], "*", color=c, ms=15, mec="k", zorder=6)
    s = mission.goals[0].xyz[0]
    ax.plot(s[1], s[0], "o", color="#ffdd00", ms=10, mec="k", zorder=6,
            label="start" if with_label else None)


def _legend_below(fig, ax, ncol=3, **kw):
    """The legend under the axes: it never covers the chart."""
    handles, labels = ax.get_legend_handles_labels()
    extra_h, extra_l = kw.pop("extra", ([], []))
    ax.legend(handles + list(extra_h), labels + list(extra_l), loc="upper center",
              bbox_to_anchor=(0.5, -0.09), ncol=ncol, fontsize=8, frameon=False)


def _colourbar(fig, ax, mappable, label):
    """A colour bar as tall as the (equal-aspect) map, clear of its right-edge labels."""
    from mpl_toolkits.axes_grid1 import make_axes_locatable

    cax = make_axes_locatable(ax).append_axes("right", size="4%", pad=0.45)
    cb = fig.colorbar(mappable, cax=cax)
    cb.set_label(label)
    cb.ax.tick_params(labelsize=8)
    return cb


PNG_COMPRESS_LEVEL = 1
"""zlib level of the PNG files: level 1 encodes ~2x quicker than PIL's default (6) for
files 5-13 % larger (the default run's figures, docs/performance.md)."""


def _save(fig, path):
    """``fig`` as a PNG at :data:`DPI`, cropped to its tight bounding box (every label
    whole) and closed. The box is computed once, without the dry-run draw that
    ``bbox_inches="tight"`` makes first (the same pixels, one render instead of two)."""
    fig.set_dpi(DPI)
    box = fig.get_tightbbox(fig.canvas.get_renderer())
    fig.savefig(path, dpi=DPI, format="png", bbox_inches=box.padded(
        matplotlib.rcParams["savefig.pad_inches"]),
        pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    plt.close(fig)


# --- Fig. 1: chart | classified grid | distance to land ---------------------------------
def draw_chart(mission):
    """Fig. 1: the chart image, the classified grid (allowed white, forbidden black, as the
    paper's Fig. 1) and the signed distance to land, side by side."""
    grid = mission.world.grid
    xm, ym = grid.extent_m
    ext = [0, ym, 0, xm]
    image = None
    chart = getattr(mission.scenario, "chart", None)
    if chart is not None and getattr(chart, "image", None) is not None:
        try:
            from maps.chart import read_image

            image = read_image(chart.image)
        except Exception:  # noqa: BLE001 - a figure without the picture, not a failed run
            image = None
    panels = (["chart"] if image is not None else []) + ["grid", "clearance"]
    widths = [1.0] * (len(panels) - 1) + [1.17]  # the last panel holds a colour bar
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 5.6),
                             gridspec_kw={"width_ratios": widths})
    axes = np.atleast_1d(axes)
    for ax, what in zip(axes, panels):
        if what == "chart":
            ax.imshow(image, extent=ext, origin="upper", interpolation="nearest")
            ax.set_title(f"chart: {os.path.basename(str(chart.image))}"
                         + ("" if grid.georef is not None else " (no georeference)"),
                         fontsize=10)
        elif what == "grid":
            ax.imshow(grid.free.astype(float), cmap=ListedColormap(["black", "white"]),
                      extent=ext, origin="upper", interpolation="nearest", vmin=0, vmax=1)
            ax.set_title(f"classified grid: {grid.shape[0]} x {grid.shape[1]} cells of "
                         f"{grid.meters_per_pixel:.4g} m\nwhite allowed (water "
                         f"{100 * grid.water_fraction:.0f} %), black forbidden", fontsize=10)
        else:
            d = np.asarray(grid.clearance_m, float)
            vmax = float(np.percentile(d[d > 0], 99)) if np.any(d > 0) else 1.0
            m = ax.imshow(np.ma.masked_where(d <= 0, d), cmap="viridis", extent=ext,
                          origin="upper", interpolation="nearest", vmin=0, vmax=vmax)
            land = np.ma.masked_where(d > 0, np.ones_like(d))
            ax.imshow(land, cmap=ListedColormap([LAND_COLOUR]), extent=ext, origin="upper",
                      interpolation="nearest")
            safety = mission.world.vehicle.safety_distance_m
            xs = (np.arange(grid.shape[0])[::-1] + 0.5) * grid.meters_per_pixel
            ys = (np.arange(grid.shape[1]) + 0.5) * grid.meters_per_pixel
            ax.contour(ys, xs, d, levels=[safety], colors="#ff3030", linewidths=1.2)
            _colourbar(fig, ax, m, "distance to land (m)")
            ax.set_title(f"distance to land (buff: land)\nred line: safety distance "
                         f"{safety:g} m", fontsize=10)
        _frame_axes(ax, grid)
        draw_graticule(ax, grid)
    fig.suptitle("Fig. 1 - the chart, the grid the planner uses, and its clearance",
                 fontsize=12)
    fig.subplots_adjust(left=0.05, right=0.95, bottom=0.1, top=0.82, wspace=0.32)
    return fig


# --- Fig. 2: current ----------------------------------------------------------------------
def _current_panel(ax, grid, cur, u, v, vmax):
    """Speed (colour, over water) and arrows of the field (u, v) (nx, ny) on ``cur``'s
    nodes; returns the colour mesh and the quiver."""
    xs = cur.x0 + cur.dx * np.arange(u.shape[0])
    ys = cur.y0 + cur.dy * np.arange(u.shape[1])
    speed = np.hypot(u, v)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    wet = grid.is_free(np.stack([X, Y], -1))
    m = ax.pcolormesh(ys, xs, np.ma.masked_where(~wet, speed), cmap="viridis", shading="auto",
                      vmin=0, vmax=vmax, zorder=0)
    land = np.ma.masked_where(grid.free, np.ones(grid.shape))
    xm, ym = grid.extent_m
    ax.imshow(land, cmap=ListedColormap([LAND_COLOUR]), extent=[0, ym, 0, xm], origin="upper",
              interpolation="nearest", zorder=1)
    step = max(1, int(round(max(speed.shape) / 22)))
    sub = (slice(step // 2, None, step), slice(step // 2, None, step))
    keep = wet[sub]
    ref = speed[wet] if wet.any() else speed.ravel()
    # quiver(X=east, Y=north, U=east component, V=north component), arrays [north, east]
    q = ax.quiver(Y[sub][keep], X[sub][keep], v[sub][keep], u[sub][keep],
                  color="white", edgecolor="k", linewidth=0.4, width=0.0035, headwidth=3.5,
                  scale_units="xy", angles="xy",
                  scale=_arrow_scale([vmax] if vmax else ref, step * cur.dx), zorder=2)
    return m, q, ref


def draw_current(mission):
    """Fig. 2: current speed (colour) and direction (arrows, over water only, with a
    scale key) with the planned paths; the legend sits under the chart. A forecast that
    varies in time is drawn at the departure and at later times along the path (the
    layer at the first goal's depth then), each path marked where it is at that time."""
    grid, cur = mission.world.grid, mission.world.current
    if not getattr(cur, "steady", True):
        return _draw_current_in_time(mission)
    fig, ax = plt.subplots(figsize=(7.6, 8.2))
    speed = np.hypot(cur.u_north, cur.v_east)
    xs = cur.x0 + cur.dx * np.arange(cur.u_north.shape[0])
    ys = cur.y0 + cur.dy * np.arange(cur.u_north.shape[1])
    wet = grid.is_free(np.stack(np.meshgrid(xs, ys, indexing="ij"), -1))
    m, q, ref = _current_panel(ax, grid, cur, cur.u_north, cur.v_east,
                               float(speed[wet].max()) if wet.any() else None)
    _colourbar(fig, ax, m, "current speed (m/s)")
    key = _key_speed(ref)
    ax.quiverkey(q, 1.035, -0.085, key, f"{key:g} m/s", labelpos="S", coordinates="axes",
                 color="k", fontproperties={"size": 8})
    _paths(ax, mission)
    _frame_axes(ax, grid)
    draw_graticule(ax, grid)
    _legend_below(fig, ax, ncol=3)
    ax.set_title("Fig. 2 - path in the current (Lamb vortices)", pad=28)
    return fig


def _draw_current_in_time(mission, n_times=3):
    """Fig. 2 for a forecast: panels at t = 0, ..., the last arrival (one colour scale)."""
    grid, cur = mission.world.grid, mission.world.current
    T = max(float(g.travel_time_s) for g in mission.goals)
    times = np.linspace(0.0, T, n_times)
    g0 = mission.goals[0]
    depths = np.interp(times, np.asarray(g0.t), np.asarray(g0.xyz)[:, 2])
    layers = [cur.layer(t, z) for t, z in zip(times, depths)]
    vmax = max(float(np.hypot(u, v).max()) for u, v in layers) or None
    fig, axes = plt.subplots(1, n_times, figsize=(5.2 * n_times, 6.4), squeeze=False)
    for ax, t, z, (u, v) in zip(axes[0], times, depths, layers):
        m, q, ref = _current_panel(ax, grid, cur, u, v, vmax)
        _paths(ax, mission)
        for k, g in enumerate(mission.goals):
            tt = min(t, float(g.travel_time_s))
            p = [np.interp(tt, np.asarray(g.t), np.asarray(g.xyz)[:, i]) for i in (0, 1)]
            ax.plot(p[1], p[0], "o", color=_colour(k), markeredgecolor="k", zorder=5)
        _frame_axes(ax, grid)
        when = ("departure" if t == 0 else f"departure + {t / 60:.1f} min")
        utc = getattr(mission.world, "depart", None)
        if utc is not None:
            from engine.utc import utc_after

            when += f"\n{utc_after(utc, [t])[0][:19]}Z"
        ax.set_title(f"{when}, layer at {z:.0f} m", fontsize=9)
    _colourbar(fig, axes[0, -1], m, "current speed (m/s)")
    key = _key_speed(ref)
    axes[0, -1].quiverkey(q, 1.035, -0.085, key, f"{key:g} m/s", labelpos="S",
                          coordinates="axes", color="k", fontproperties={"size": 8})
    _legend_below(fig, axes[0, n_times // 2], ncol=3)
    fig.suptitle("Fig. 2 - the paths in the forecast current, at the departure and later")
    return fig


def _arrow_scale(speed, spacing_m):
    """quiver scale (m/s per metre of arrow): the fastest current draws ~0.9 of a spacing."""
    vmax = float(np.max(speed)) if np.size(speed) else 1.0
    return max(vmax, 1e-6) / (0.9 * spacing_m)


def _key_speed(speed):
    vmax = float(np.max(speed)) if np.size(speed) else 1.0
    for v in (2.0, 1.0, 0.5, 0.2, 0.1, 0.05, 0.02, 0.01):
        if v <= 0.8 * vmax:
            return v
    return 0.01


# --- Fig. 3: scenario -----------------------------------------------------------------------
def _snapshot_times(mission, n_times):
    """Per goal, n_times instants from departure to that goal's arrival."""
    return [np.linspace(0.0, float(g.travel_time_s), n_times) for g in mission.goals]


def draw_scenario(mission, n_times=4):
    """Fig. 3: land, obstacles, every goal's path; moving obstacles and each vehicle at the
    same instants, per goal (departure to that goal's arrival), labelled with the time."""
    grid, obs = mission.world.grid, mission.world.obstacles
    fig, ax = plt.subplots(figsize=(7.6, 8.4))
    _land(ax, grid)
    per_goal = _snapshot_times(mission, n_times)
    t_end = max(float(g.travel_time_s) for g in mission.goals)
    discs = []  # (y, x, r) of everything drawn, so the axes can hold them whole
    labelled = []
    for j in range(obs.n_obs):
        if obs.is_static[j]:
            c, r = obs.at(0.0)
            ax.add_patch(Circle((c[j, 1], c[j, 0]), r[j], fc="#444444", ec="k", alpha=0.6,
                                zorder=3))
            ax.add_patch(Circle((c[j, 1], c[j, 0]), obs.nominal_radius[j], fc="none",
                                ec="k", ls="--", lw=0.8, zorder=3))
            discs.append((c[j, 1], c[j, 0], r[j]))
            continue
        track = obs.at(np.linspace(0, t_end, 60))[0][:, j]
        ax.plot(track[:, 1], track[:, 0], "-", color=MOVING_EDGE, lw=0.8, zorder=3)
        for k, times in enumerate(per_goal):
            for a, t in enumerate(times):
                c, r = obs.at(t)
                alpha = 0.12 + 0.4 * a / max(1, n_times - 1)
                ax.add_patch(Circle((c[j, 1], c[j, 0]), r[j], fc=MOVING_FACE, alpha=alpha,
                                    ec="none", zorder=3))
                ax.add_patch(Circle((c[j, 1], c[j, 0]), r[j], fc="none", ec=_colour(k),
                                    lw=1.0, zorder=3.1))
                discs.append((c[j, 1], c[j, 0], r[j]))
                spot = (c[j, 1] + r[j], c[j, 0])
                # label a disc with its time unless another label is within ~1/40 chart
                if a > 0 and all(np.hypot(spot[0] - u, spot[1] - v) > 0.025 * max(grid.extent_m)
                                 for u, v in labelled):
                    labelled.append(spot)
                    ax.annotate(f"{t:.0f} s", spot, xytext=(2, 0), textcoords="offset points",
                                fontsize=6.5, color=_colour(k), va="center", zorder=7)
    # where each vehicle is at its goal's instants
    for k, (g, times) in enumerate(zip(mission.goals, per_goal)):
        c = _colour(k)
        for a, t in enumerate(times):
            p = [np.interp(t, g.t, g.xyz[:, i]) for i in range(2)]
            ax.plot(p[1], p[0], "o", color=c, ms=5, mec="k", zorder=7)
            if 0 < a < len(times) - 1:
                ax.annotate(f"{t:.0f} s", (p[1], p[0]), xytext=(4, -9),
                            textcoords="offset points", fontsize=7, color=c, zorder=7,
                            fontweight="bold")
    _paths(ax, mission)
    xm, ym = grid.extent_m
    if discs:
        d = np.array(discs)
        pad = 0.02 * max(xm, ym)
        bounds = (min(0.0, float((d[:, 0] - d[:, 2]).min()) - pad),
                  max(ym, float((d[:, 0] + d[:, 2]).max()) + pad),
                  min(0.0, float((d[:, 1] - d[:, 2]).min()) - pad),
                  max(xm, float((d[:, 1] + d[:, 2]).max()) + pad))
    else:
        bounds = None
    _frame_axes(ax, grid, bounds)
    draw_graticule(ax, grid)
    extra_h = [Patch(fc="#444444", ec="k", alpha=0.6),
               Patch(fc=MOVING_FACE, ec=MOVING_EDGE, alpha=0.5)]
    times_txt = "; ".join(f"goal {k + 1}: " + ", ".join(f"{t:.0f}" for t in ts) + " s"
                          for k, ts in enumerate(per_goal))
    extra_l = ["static obstacle: R + k sigma (dashed: R)",
               "moving obstacle, edged in the colour of the goal whose instants it shows"]
    _legend_below(fig, ax, ncol=2, extra=(extra_h, extra_l))
    ax.set_title("Fig. 3 - one start, every goal, among uncertain obstacles\n"
                 f"vehicle and moving obstacles at the same instants ({times_txt})",
                 fontsize=10, pad=24)
    return fig


# --- Fig. 4: 3-D -------------------------------------------------------------------------------
def _exaggeration(horizontal_m: float, depth_m: float) -> float:
    """A round vertical exaggeration that makes the depth axis ~0.35 of the horizontal."""
    raw = 0.35 * horizontal_m / max(depth_m, 1e-6)
    if raw <= 1:
        return 1.0
    mag = 10 ** np.floor(np.log10(raw))
    return float(max(v for v in (1, 2, 5, 10) if v * mag <= raw) * mag)


def draw_3d(mission):
    """Fig. 4: the paths in three dimensions (depth down), land as a filled surface at the
    sea surface, start, goals and obstacles; the vertical exaggeration is stated."""
    grid, obs = mission.world.grid, mission.world.obstacles
    fig = plt.figure(figsize=(9, 7.2))
    # painter's order, not mplot3d's per-artist depth sort (which puts the surface-level land
    # sheet over paths and markers in the water beside it): floor, land, obstacles, paths
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    xm, ym = grid.extent_m
    zmax = max(float(np.max(g.xyz[:, 2])) for g in mission.goals)
    zbot = max(zmax * 1.15, 1.0)
    ex = _exaggeration(max(xm, ym), zbot)
    # land: filled contour of the mask on the surface plane, its coast again on the floor
    step = max(1, int(round(max(grid.shape) / 250)))
    H, W = grid.shape
    xs = (H - np.arange(0, H, step) - 0.5) * grid.meters_per_pixel
    ys = (np.arange(0, W, step) + 0.5) * grid.meters_per_pixel
    land = (~grid.free[::step, ::step]).astype(float)
    ax.contour(ys, xs, land, levels=[0.5], zdir="z", offset=zbot, colors=["#8c6d31"],
               linewidths=0.6, zorder=1)
    ax.contourf(ys, xs, land, levels=[0.5, 1.5], zdir="z", offset=0.0, colors=[LAND_COLOUR],
                alpha=0.9, zorder=2)
    # obstacles: static ones as cylinders from the surface to the floor, moving ones as
    # their tracks at the surface with a cylinder where they start
    theta = np.linspace(0, 2 * np.pi, 40)
    zz = np.array([0.0, zbot])
    c0, r0 = obs.at(0.0)
    t_end = max(float(g.travel_time_s) for g in mission.goals)
    for j in range(obs.n_obs):
        cy = c0[j, 1] + r0[j] * np.cos(theta)
        cx = c0[j, 0] + r0[j] * np.sin(theta)
        col = "#555555" if obs.is_static[j] else MOVING_FACE
        ax.plot_surface(np.tile(cy, (2, 1)), np.tile(cx, (2, 1)), np.repeat(zz[:, None], 40, 1),
                        color=col, alpha=0.35, linewidth=0, shade=False, zorder=3)
        if not obs.is_static[j]:
            tr = obs.at(np.linspace(0, t_end, 60))[0][:, j]
            ax.plot(tr[:, 1], tr[:, 0], np.zeros(len(tr)), color=MOVING_EDGE, lw=1, ls="--",
                    zorder=3)
    for k, g in enumerate(mission.goals):
        c = _colour(k)
        ax.plot(g.xyz[:, 1], g.xyz[:, 0], g.xyz[:, 2], color=c, lw=2.2, label=f"goal {k + 1}",
                zorder=5)
        if g.de_xyz is not None:
            ax.plot(g.de_xyz[:, 1], g.de_xyz[:, 0], g.de_xyz[:, 2], color=c, lw=1, ls="--",
                    label=f"goal {k + 1}: DE before refinement", zorder=4)
        e = g.xyz[-1]
        ax.plot([e[1], e[1]], [e[0], e[0]], [0, e[2]], color=c, lw=0.7, ls=":", zorder=4)
        ax.scatter([e[1]], [e[0]], [e[2]], marker="*", s=180, color=c, edgecolor="k",
                   depthshade=False, zorder=6)
    s = mission.goals[0].xyz[0]
    ax.plot([s[1], s[1]], [s[0], s[0]], [0, s[2]], color="k", lw=0.7, ls=":", zorder=4)
    ax.scatter([s[1]], [s[0]], [s[2]], marker="o", s=80, color="#ffdd00", edgecolor="k",
               depthshade=False, label="start", zorder=6)
    ax.set_zlim(zbot, 0)
    ax.set_xlim(0, ym)
    ax.set_ylim(0, xm)
    ax.set_box_aspect((ym, xm, zbot * ex), zoom=1.12)
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")
    ax.set_zlabel("depth z (m)")
    ax.view_init(elev=28, azim=-60)
    handles, labels = ax.get_legend_handles_labels()
    handles += [Patch(fc=LAND_COLOUR), Patch(fc="#555555", alpha=0.5),
                Patch(fc=MOVING_FACE, alpha=0.5)]
    labels += ["land (at the surface)", "static obstacle (R + k sigma)",
               "moving obstacle at t = 0 (dashed: its track)"]
    ax.legend(handles, labels, fontsize=8, loc="upper left", bbox_to_anchor=(0.0, 1.0))
    ax.set_title(f"Fig. 4 - paths in 3-D, vertical exaggeration {ex:g}x "
                 f"(1 m of depth drawn as {ex:g} m)")
    # fixed margins (what tight_layout gives here; its layout pass costs ~0.1 s): the
    # saved PNG is cropped to every artist's box anyway (_save), nothing is cut
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=0.95)
    return fig


# --- Fig. 5: convergence ----------------------------------------------------------------------
def _seeded(mission) -> bool:
    planner = getattr(mission.scenario, "planner", None)
    return bool(getattr(planner, "seed_from_reference", False))


def draw_convergence(mission):
    """Fig. 5: cost and violation (penalty) over generations, per goal: the best member
    (solid) and the population's median (dashed). When a member was seeded from the
    reference route the plot says so: that is why the best curve is flat from generation 0."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.4, 6.6), sharex=True)
    seeded = _seeded(mission)
    notes = []
    for k, g in enumerate(mission.goals):
        c = _colour(k)
        de = g.de
        cost = np.asarray(de.history_best_cost)
        gen = np.arange(len(cost))
        a1.plot(gen, cost, color=c, label=f"goal {k + 1}: best")
        a2.plot(gen, np.asarray(de.history_best_penalty), color=c, label=f"goal {k + 1}: best")
        a1.plot(gen, np.asarray(de.history_median_cost), color=c, ls="--", lw=1,
                label=f"goal {k + 1}: population median")
        a2.plot(gen, np.asarray(de.history_median_penalty), color=c, ls="--", lw=1,
                label=f"goal {k + 1}: population median")
        if seeded and g.reference is not None:
            a1.plot([0], [cost[0]], "o", color=c, mec="k", ms=6, zorder=5)
            notes.append(f"goal {k + 1}: best {cost[0]:.1f} s at generation 0 (reference route "
                         f"{g.reference_time_s:.1f} s), {cost[-1]:.1f} s at {len(cost) - 1}")
    if notes:
        a1.text(0.98, 0.64, "A member of generation 0 was seeded from the reference route\n"
                "(dots), so the best cost is low, and flat, from the start:\n" + "\n".join(notes),
                transform=a1.transAxes, ha="right", va="center", fontsize=7.5,
                bbox=dict(fc="white", ec="0.7", lw=0.5, alpha=0.9), zorder=6)
    a1.set_ylabel("cost C = T + penalty (s)")
    a1.set_yscale("log")
    a2.set_ylabel("violation (penalty, s)")
    a2.set_yscale("symlog", linthresh=1.0)
    a2.set_ylim(bottom=0)
    a2.set_xlabel("generation (0 = initial population)")
    a1.legend(fontsize=7, loc="upper right")
    a1.grid(alpha=0.3)
    a2.grid(alpha=0.3)
    title = "Fig. 5 - DE convergence"
    if notes:
        title += " (seeded from the reference route)"
    a1.set_title(title)
    # fixed margins, not tight_layout (a second layout pass of every tick label, ~0.1-0.2 s):
    # wide enough for the tick and axis labels, and the PNG is cropped to every artist's
    # box (_save), so a longer label widens the picture instead of being cut
    fig.subplots_adjust(left=0.13, right=0.98, bottom=0.09, top=0.945, hspace=0.08)
    return fig


# --- Fig. 6: kinematics -----------------------------------------------------------------------
def _panel_range(data, limits, min_span):
    """y-range showing the data unflattened, and each limit that fits without squeezing the
    data into less than a third of the panel; the others are returned as off-scale."""
    lo, hi = float(np.min(data)), float(np.max(data))
    span = max(hi - lo, min_span)
    mid = 0.5 * (lo + hi)
    lo, hi = mid - 0.5 * span, mid + 0.5 * span
    shown, off = [], []
    for lim in sorted(limits, key=lambda v: min(abs(v - lo), abs(v - hi))):
        new_lo, new_hi = min(lo, lim), max(hi, lim)
        if span / (new_hi - new_lo) >= 1.0 / 3.0:
            lo, hi = new_lo, new_hi
            shown.append(lim)
        else:
            off.append(lim)
    pad = 0.08 * (hi - lo)
    return (lo - pad, hi + pad), shown, off


def draw_kinematics(mission):
    """Fig. 6: surge, sway, pitch, yaw rate and depth along the path against their limits
    (neutral dashed lines); each panel's range fits its data, and a limit too far to show
    without flattening the traces is written in the panel instead."""
    veh = mission.world.vehicle
    fig, axes = plt.subplots(5, 1, figsize=(7.6, 11), sharex=True)
    rows = [
        ("surge u (m/s)", "u", 1.0, (veh.surge_min_mps, veh.surge_max_mps), "m/s", 0.05),
        ("sway v (m/s)", "v", 1.0, (-veh.sway_max_mps, veh.sway_max_mps), "m/s", 0.05),
        ("pitch theta (deg)", "theta", 180 / np.pi,
         (-np.degrees(veh.pitch_max_rad), np.degrees(veh.pitch_max_rad)), "deg", 0.5),
        ("yaw rate (deg/s)", "yaw_rate", 180 / np.pi,
         (-np.degrees(veh.yaw_rate_max_rad_s), np.degrees(veh.yaw_rate_max_rad_s)), "deg/s",
         0.5),
        ("depth z (m)", "z", 1.0, (veh.depth_min_m, veh.depth_max_m), "m", 2.0),
    ]
    for ax, (label, key, scale, limits, unit, min_span) in zip(axes, rows):
        traces = []
        for k, g in enumerate(mission.goals):
            ev = g.evaluation
            c = _colour(k)
            if key == "z":
                t, v = ev.t, ev.xyz[:, 2]
            elif key == "yaw_rate":
                t, v = ev.t[1:-1], np.asarray(ev.yaw_rate) * scale
            else:
                t, v = 0.5 * (ev.t[1:] + ev.t[:-1]), np.asarray(getattr(ev, key)) * scale
            ax.plot(t, v, color=c, lw=1.4, label=f"goal {k + 1}")
            traces.append((np.asarray(t, float), np.asarray(v, float)))
        data = np.concatenate([v for _, v in traces]) if traces else np.zeros(1)
        (lo, hi), shown, off = _panel_range(data, limits, min_span)
        for lim in shown:
            ax.axhline(lim, **LIMIT_STYLE, zorder=1)
        ax.set_ylim(lo, hi)
        if key == "z":
            ax.invert_yaxis()
        if off:
            _note_in_emptiest_corner(ax, traces, f"{_limits_text(off)} {unit}: off scale")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    handles, labels = axes[-1].get_legend_handles_labels()
    handles.append(Line2D([], [], **LIMIT_STYLE))
    labels.append("vehicle limit")
    fig.suptitle("Fig. 6 - kinematics along the path against the vehicle's limits", y=0.995)
    fig.legend(handles, labels, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 0.972),
               ncol=len(labels), frameon=False)
    # fixed margins, not tight_layout (see draw_convergence), under the legend
    fig.subplots_adjust(left=0.11, right=0.98, bottom=0.053, top=0.912, hspace=0.12)
    return fig


def _limits_text(values) -> str:
    values = sorted(values)
    if len(values) == 2 and np.isclose(values[0], -values[1]):
        return f"limits \u00b1{abs(values[1]):g}"
    return ("limit " if len(values) == 1 else "limits ") + " and ".join(f"{v:g}" for v in values)


def _note_in_emptiest_corner(ax, traces, text):
    """Write `text` in the corner of the panel that the traces leave emptiest."""
    pts = np.concatenate([np.column_stack(tv) for tv in traces]) if traces else np.zeros((0, 2))
    frac = ax.transAxes.inverted().transform(ax.transData.transform(pts)) if len(pts) else pts
    best, where = None, None
    for x0, y0, ha, va in ((0.01, 0.04, "left", "bottom"), (0.99, 0.04, "right", "bottom"),
                           (0.01, 0.96, "left", "top"), (0.99, 0.96, "right", "top")):
        xs = (frac[:, 0] < 0.4) if ha == "left" else (frac[:, 0] > 0.6)
        ys = (frac[:, 1] < 0.3) if va == "bottom" else (frac[:, 1] > 0.7)
        n = int(np.count_nonzero(xs & ys)) if len(frac) else 0
        if best is None or n < best:
            best, where = n, (x0, y0, ha, va)
    x0, y0, ha, va = where
    ax.text(x0, y0, text, transform=ax.transAxes, ha=ha, va=va, fontsize=7.5, color="0.25",
            bbox=dict(fc="white", ec="0.7", lw=0.5, alpha=0.85), zorder=6)


FIGURES = {
    "fig1_chart.png": draw_chart,
    "fig2_current.png": draw_current,
    "fig3_scenario.png": draw_scenario,
    "fig4_3d.png": draw_3d,
    "fig5_convergence.png": draw_convergence,
    "fig6_kinematics.png": draw_kinematics,
}
"""File name -> function(mission) returning the matplotlib Figure."""


def draw_departures(mission):
    """The departure window (``--depart-window``): each goal's planned travel time against
    the departure, the best departure marked; hollow markers where DE's path was
    infeasible. None without a window."""
    win = getattr(mission, "departure_window", None)
    if not win:
        return None
    rows = win["departures"]
    t0 = np.datetime64(rows[0]["depart"].rstrip("Z"))
    hours = np.array([(np.datetime64(r["depart"].rstrip("Z")) - t0) / np.timedelta64(1, "s")
                      for r in rows]) / 3600.0
    fig, ax = plt.subplots(figsize=(7.6, 4.4))
    for k in range(len(rows[0]["travel_time_s"])):
        T = np.array([r["travel_time_s"][k] for r in rows]) / 60.0
        ok = np.array([r["feasible"][k] for r in rows])
        ax.plot(hours, T, "-", color=_colour(k), label=f"goal {k + 1}")
        ax.plot(hours[ok], T[ok], "o", color=_colour(k))
        ax.plot(hours[~ok], T[~ok], "o", mfc="none", color=_colour(k))
    best = (np.datetime64(win["best"].rstrip("Z")) - t0) / np.timedelta64(1, "s") / 3600.0
    ax.axvline(best, color="k", ls=":", lw=1, label=f"best: {win['best']}")
    ax.set_xlabel(f"departure, hours after {rows[0]['depart']}")
    ax.set_ylabel("planned travel time (min)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Departure window: travel time by departure (search only; hollow: "
                 "infeasible)", fontsize=10)
    return fig


BEFORE_REFINEMENT = ("fig1_chart.png", "fig5_convergence.png")
"""The figures that the refinement does not change (the chart, its grid and clearance; the
DE's convergence against the reference route): they can be drawn (:class:`PreDrawn`) from
the mission as DE planned it while the refinement runs."""


def _draw(mission, names, out_dir):
    for name in names:
        _save(FIGURES[name](mission), os.path.join(out_dir, name))


def _default_signals() -> None:
    """In a forked child: SIGINT and SIGTERM end it (not the parent's handlers)."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)


def _draw_in_child(mission, names, out_dir, shares=None):
    _default_signals()
    _draw(mission, names, out_dir)
    _draw_shares(mission, shares, out_dir)


def _draw_shares(mission, shares, out_dir) -> None:
    """Draw into out_dir the figures of ``shares`` (:class:`_Shares`) this process takes,
    until none is left."""
    while shares is not None and (name := shares.take()) is not None:
        _draw(mission, (name,), out_dir)


def _png_bytes(mission, name) -> bytes:
    import io

    buf = io.BytesIO()
    _save(FIGURES[name](mission), buf)
    return buf.getvalue()


def _fork_context():
    import multiprocessing as mp

    return mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None


WORLD_ONLY = ("fig1_chart.png",)
"""The figure that needs only the world and the chart (Fig. 1, the costliest to draw):
:class:`IdleDrawn` draws it from ``plan_mission(on_world=...)`` on, in what CPU the
planner leaves idle."""

AFTER_REFINEMENT = ("fig3_scenario.png", "fig2_current.png", "fig6_kinematics.png",
                    "fig4_3d.png")
"""The figures of the refined paths, shared out (:class:`_Shares`) once the final mission
exists: :class:`PreDrawn`'s child (warm by then; with Fig. 1 drawn ahead by
:class:`IdleDrawn` it has only Fig. 5 before them) once it is sent the refined goals
(:meth:`PreDrawn.send`) and :class:`FigureJob`'s child from the start (this process only
without such a child: a figure costs a process that has drawn none 0.1-0.2 s CPU more, and
it writes the other files meanwhile): each takes the next figure nobody has taken, in this
order (Fig. 4, the cheapest, last: 0.23 s CPU against 0.27-0.39 s for each of the others
on the default run, docs/performance.md), so whoever is free draws and none waits on a
fixed split."""

GOAL_FIELDS = ("xyz", "t", "travel_time_s", "reference_xyz", "reference_time_s")
"""What :data:`AFTER_REFINEMENT`'s figures read of a goal (sent to the child); with Fig. 4
also DE's path (``de_xyz``), with Fig. 6 the kinematics of the path's evaluation
(``evaluation``)."""

_KINEMATICS = ("t", "xyz", "u", "v", "theta", "yaw_rate")  # what draw_kinematics reads


def _goals_message(mission, names=()) -> list[dict]:
    import types

    fields = GOAL_FIELDS + (("de_xyz",) if "fig4_3d.png" in names else ())
    goals = [{f: getattr(g, f, None) for f in fields} for g in mission.goals]
    if "fig6_kinematics.png" in names:
        for row, g in zip(goals, mission.goals):
            row["evaluation"] = types.SimpleNamespace(
                **{k: np.asarray(getattr(g.evaluation, k)) for k in _KINEMATICS})
    return goals


class _Refined:
    """The mission as the child draws it after the refinement: its own world and scenario
    (the refinement changes neither) with the refined goals' fields."""

    def __init__(self, before, goals):
        import types

        self.world, self.scenario = before.world, before.scenario
        self.goals = [types.SimpleNamespace(**g) for g in goals]


class _Shares:
    """Figures shared out among this process and those forked after it: :meth:`take`
    gives each caller the next one nobody has taken (None when none is left). A figure is
    a byte in a pipe, read one at a time (atomic: no lock that a process killed meanwhile
    could leave held); the pipe's writing end is closed at once, so an empty pipe reads
    as its end."""

    def __init__(self, names):
        self.names = tuple(names)
        if len(self.names) > 255:  # pragma: no cover - six figures
            raise ValueError("at most 255 figures are shared")
        self.fd, w = os.pipe()
        try:
            os.write(w, bytes(range(len(self.names))))
        finally:
            os.close(w)

    def take(self) -> str | None:
        if self.fd is None:
            return None
        b = os.read(self.fd, 1)
        return self.names[b[0]] if b else None

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def _drawn_into(got, mission, names):
    """``got`` ({name: PNG bytes}) with ``names`` of ``mission`` added, or the error."""
    try:
        for name in names:
            got[name] = _png_bytes(mission, name)
        return got
    except Exception as exc:  # noqa: BLE001 - said in the parent
        return f"{type(exc).__name__}: {exc}"


class PreDrawn:
    """Figures drawn ahead, in a forked child, into memory (no file is written until
    :class:`FigureJob` writes them into the output folder).

    ``mission`` needs only what the figures ``names`` read (for :data:`BEFORE_REFINEMENT`:
    ``world``, ``scenario`` and per goal ``de`` and ``reference``: the mission before its
    refinement will do). ``given``: {name: PNG bytes} drawn elsewhere (:class:`IdleDrawn`),
    given back with the others. ``later``: figures (of :data:`AFTER_REFINEMENT`) of the
    final mission, shared out (:attr:`shares`): once :meth:`send` gives it the final
    mission's goals (:data:`GOAL_FIELDS`) the child takes and draws them one by one, as
    do :class:`FigureJob`'s child and this process, until none is left.
    The child receives in a thread of its own, so this process never waits on one that is
    drawing. Without fork nothing is drawn ahead (the figures are then drawn with the
    others). :meth:`collect` returns {name: PNG bytes} and raises RuntimeError if the
    child failed; :meth:`close` ends a child not collected.
    """

    def __init__(self, mission, names=BEFORE_REFINEMENT, later=(), *, given=None):
        self.given = dict(given or {})
        self.names = tuple(n for n in names if n not in self.given)
        self.later = tuple(n for n in later if n not in self.names and n not in self.given)
        self.process = self.conn = self.shares = None
        self._got = None
        self._sent = False
        ctx = _fork_context()
        if ctx is None or not (self.names or self.later):
            self.names = self.later = ()
            self._got = dict(self.given)
            return
        if self.later:
            self.shares = _Shares(self.later)  # before the fork: the child takes from it
        here, there = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=self._child,
                                   args=(mission, self.names, self.shares, here, there),
                                   daemon=True, name="auv-plan-figures")
        self.process.start()
        there.close()
        self.conn = here

    @property
    def ready(self) -> tuple:
        """The figures drawn without :class:`FigureJob`'s drawing them itself: ``given``,
        ``names``, and ``later`` once sent (those shared with it: :attr:`sent_shares`)."""
        return tuple(self.given) + self.names + (self.later if self._sent else ())

    @property
    def sent_shares(self) -> "_Shares | None":
        """The shares of ``later`` once sent: what the child has not taken is for the
        others to take (None before :meth:`send`, or with nothing later)."""
        return self.shares if self._sent else None

    @staticmethod
    def _child(mission, names, shares, ours, conn):
        import queue
        import threading

        _default_signals()
        ours.close()
        inbox = queue.SimpleQueue()

        def receive():  # messages wait here, not in the parent, while the child draws
            while True:
                try:
                    message = conn.recv()
                except (EOFError, OSError):
                    inbox.put(EOFError)  # the parent has gone on without them
                    return
                inbox.put(message)
                if message is None:
                    return

        threading.Thread(target=receive, daemon=True, name="receive").start()
        try:
            got = _drawn_into({}, mission, names)
            while True:
                message = inbox.get()
                if message is EOFError:
                    return
                if message is None:  # collect(): send what is drawn
                    break
                _, goals = message
                refined = _Refined(mission, goals)
                while isinstance(got, dict) and (name := shares.take()) is not None:
                    got = _drawn_into(got, refined, (name,))
            try:
                conn.send(got)
            except OSError:
                pass  # the parent has gone on without them
        finally:
            conn.close()

    def send(self, mission) -> None:
        """The final mission: the child draws :attr:`later` of it (nothing without them
        or once sent)."""
        if self.process is None or self._got is not None or not self.later or self._sent:
            return
        self._sent = True
        try:
            self.conn.send((self.later, _goals_message(mission, self.later)))
        except OSError:
            pass  # the child has ended: collect() says how

    def collect(self) -> dict:
        if self._got is None:
            try:
                self.conn.send(None)  # nothing more: the child sends what it drew
            except OSError:
                pass
            try:
                got = self.conn.recv()
            except EOFError:
                got = f"the drawing process ended (exit {self.process.exitcode})"
            self._got = {**self.given, **got} if isinstance(got, dict) else {}
            self.close()
            if not isinstance(got, dict):
                raise RuntimeError(f"drawing figures {list(self.ready)} failed: {got}")
        return self._got

    def close(self) -> None:
        """End the child: it is done once collected, else no longer wanted."""
        if self.shares is not None:
            self.shares.close()
        if self.process is not None:
            if self._got is None:
                self.process.kill()
            self.conn.close()
            self.process.join(timeout=5)
            if self.process.is_alive():
                self.process.kill()
                self.process.join()
            self.process = None


def _idle_child(mission, names, parent, ours, conn):
    _default_signals()
    try:  # ended with the parent (a drawing that nobody will collect)
        import ctypes
        import signal

        ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG (Linux)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:
        return
    try:
        os.nice(19)  # only what the planner's processes leave idle
    except OSError:
        pass
    ours.close()
    try:
        conn.send(_drawn_into({}, mission, names))
    except OSError:
        pass  # the parent has gone on without them
    finally:
        conn.close()


_PIPE_BYTES = 1 << 22
"""The pipe of :class:`IdleDrawn` holds this much (where the system allows), so its child
puts a whole figure in and ends without waiting for the parent to read."""


class IdleDrawn:
    """Figures drawn in a forked child at the lowest CPU priority (nice 19), from as early
    as their content exists (:data:`WORLD_ONLY`: from ``plan_mission(on_world=...)``):
    on an idle core they cost nothing; on a busy machine they take (almost) nothing from
    the planner, and are left to :class:`PreDrawn` if not ready in time. :meth:`take`
    never waits: {name: PNG bytes} if the child has drawn them all and ended, else {}
    (and the child is ended); :meth:`close` ends a child not taken from. Without fork:
    nothing is drawn here."""

    def __init__(self, mission, names=WORLD_ONLY):
        self.names = tuple(names)
        self.process = self.conn = None
        ctx = _fork_context()
        if ctx is None or not self.names:
            return
        here, there = ctx.Pipe(duplex=False)
        try:
            import fcntl

            size = _PIPE_BYTES
            try:
                with open("/proc/sys/fs/pipe-max-size") as fh:
                    size = min(size, int(fh.read()))
            except (OSError, ValueError):
                pass
            fcntl.fcntl(here.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), size)
        except (ImportError, OSError):
            pass  # a smaller pipe: a figure that does not fit is not taken (see take)
        self.process = ctx.Process(target=_idle_child,
                                   args=(mission, self.names, os.getpid(), here, there),
                                   daemon=True, name="auv-plan-figures")
        self.process.start()
        there.close()
        self.conn = here

    def take(self) -> dict:
        got = None
        if self.process is not None:
            self.process.join(timeout=0)  # reaped if it has ended
            try:
                # ended: its whole message is in the pipe, read without waiting on it
                if self.process.exitcode == 0 and self.conn.poll():
                    got = self.conn.recv()
            except (EOFError, OSError):
                got = None
            self.close()
        # a failed drawing is drawn again elsewhere, where its error is said
        return got if isinstance(got, dict) and set(got) == set(self.names) else {}

    def close(self) -> None:
        if self.process is not None:
            self.process.kill()  # exits once sent; else no longer wanted
            self.conn.close()
            self.process.join()
            self.process = None


class FigureJob:
    """Every figure into ``out_dir``, started now and finished by :meth:`finish` (which
    returns the file names written): with ``jobs`` > 1 on a system with fork, a forked
    child draws about half of them from the start while this process does other work
    (writing the other files) and then, in :meth:`finish`, draws the rest. ``drawn``: a
    :class:`PreDrawn` whose figures are written as they are instead of drawn again; where
    it shares its ``later`` figures (:attr:`PreDrawn.sent_shares`), this job's child
    takes and draws those drawn's child has not taken (this process does, without fork).
    :meth:`close` ends the child if :meth:`finish` is not reached (an error in between).
    """

    def __init__(self, mission, out_dir, *, jobs: int = 2, drawn: PreDrawn | None = None):
        self.mission, self.out_dir, self.drawn = mission, out_dir, drawn
        if drawn is not None:
            drawn.send(mission)  # its child draws its `later` figures meanwhile
        ready = set(drawn.ready) if drawn is not None else set()
        self.shares = drawn.sent_shares if drawn is not None else None
        todo = [n for n in FIGURES if n not in ready]
        self.names = list(FIGURES)
        ctx = _fork_context() if jobs > 1 else None
        self.child = None
        self.ours, self.theirs = todo, []
        if ctx is not None and self.shares is not None:
            # the figures of the final mission shared out: a child here takes them from
            # the start, drawn's (warm) child once it has drawn its own, while this process
            # writes the other files (docs/performance.md)
            self.theirs = list(self.shares.names)
            self.child = ctx.Process(target=_draw_in_child,
                                     args=(mission, [], out_dir, self.shares),
                                     daemon=True, name="auv-plan-figures")
            self.child.start()
        elif ctx is not None and len(todo) > 1:
            # about half the drawing time each (Fig. 1 the slowest, Fig. 4 the quickest)
            theirs = ([n for i, n in enumerate(todo) if i in (0, 3, 5)] if not ready else
                      [n for n in todo if n in ("fig2_current.png", "fig3_scenario.png",
                                                "fig4_3d.png")] or todo[::2])
            self.ours = [n for n in todo if n not in theirs]
            self.theirs = theirs
            self.child = ctx.Process(target=_draw_in_child, args=(mission, theirs, out_dir),
                                     daemon=True, name="auv-plan-figures")
            self.child.start()

    def finish(self) -> list[str]:
        try:
            _draw(self.mission, self.ours, self.out_dir)  # while the children draw theirs
            if self.child is None:  # without a child of ours: those drawn's has not taken
                _draw_shares(self.mission, self.shares, self.out_dir)
            if self.drawn is not None:
                for name, png in self.drawn.collect().items():
                    with open(os.path.join(self.out_dir, name), "wb") as fh:
                        fh.write(png)
        except BaseException:
            self.close(kill=True)
            raise
        self.close()
        names = list(self.names)
        missing = [n for n in names if not os.path.isfile(os.path.join(self.out_dir, n))]
        if missing:  # pragma: no cover - every figure is drawn by one of them or raises
            raise RuntimeError(f"figures {missing} were not drawn")
        fig = draw_departures(self.mission)  # only with --depart-window
        if fig is not None:
            _save(fig, os.path.join(self.out_dir, "fig7_departures.png"))
            names.append("fig7_departures.png")
        return names

    def close(self, kill: bool = False) -> None:
        """Wait for the child (raising RuntimeError if it failed), or with ``kill`` (this
        process is leaving on an error) end it."""
        child, self.child = self.child, None
        if self.drawn is not None:
            self.drawn.close()
        if child is None:
            return
        if kill:
            child.kill()
            child.join()
            return
        child.join()
        if child.exitcode != 0:
            raise RuntimeError(f"drawing figures ({'those it took of ' if self.shares else ''}"
                               f"{self.theirs}) failed (exit {child.exitcode})")


def write_figures(mission, out_dir, *, jobs: int = 2, drawn: PreDrawn | None = None
                  ) -> list[str]:
    """Draw every figure into out_dir; returns the file names written.

    With ``jobs`` > 1 on a system with fork, a forked child draws about half the figures
    while this process draws the rest (the plotting is single-threaded and CPU-bound);
    ``drawn``: figures already drawn (:class:`PreDrawn`), written as they are.
    """
    return FigureJob(mission, out_dir, jobs=jobs, drawn=drawn).finish()
