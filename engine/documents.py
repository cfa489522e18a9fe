"""The JSON documents the planner publishes: path.json (a planned mission) and grid.json
(a chart turned into a grid), as plain dicts.

Nothing here writes a file; ``tools/`` writes these dicts where the user asked. Frame and
units are stated in the documents themselves (:data:`FRAME`).
"""

from __future__ import annotations

import importlib.metadata as md
import math
import os
import platform

import numpy as np

SCHEMA_VERSION = 1
"""Version of path.json's layout."""

FRAME = {
    "name": "NED",
    "origin": "chart south-west corner",
    "x": "north, metres",
    "y": "east, metres",
    "z": "depth, metres, positive down",
    "t": "seconds from departure",
    "angles": "degrees (psi: heading of the ground track from north, clockwise; theta: "
              "pitch, positive nose up)",
    "u_v_w": "surge, sway, heave: water-referenced velocity in the track frame, m/s",
}

GRID_FRAME = ("NED metres, origin at the chart's SW corner, x north, y east, z down; "
              "pixel (r, c) centre at x = (H - r - 0.5) res, y = (c + 0.5) res")

PACKAGES = ("numpy", "scipy", "taichi", "casadi", "opencv-python-headless",
            "matplotlib", "auv-de-planner")


def package_versions() -> dict:
    """The versions of Python and of the packages a plan depends on (None: not found)."""
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def frame_crs(georef) -> dict:
    """How a chart's NED frame maps to lat/lon, for path.json's chart section: the
    chart's CRS ({"crs": name, "conversion": one line}); None for a plain tangent plane."""
    crs = getattr(georef, "crs", None)
    return {"crs": None if crs is None else crs.name,
            "conversion": getattr(georef, "description", None)}


def jsonable(obj):
    """NumPy scalars/arrays and tuples to plain JSON types; non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "f":
            # tolist gives Python floats; only the non-finite ones need a visit
            finite = np.isfinite(obj)
            if finite.all():
                return obj.tolist()
            out = obj.astype(object)
            out[~finite] = None
            return out.tolist()
        if obj.dtype.kind in "biu":
            return obj.tolist()  # Python bools and ints
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def waypoints_from_evaluation(ev, depart: str | None = None) -> list[dict]:
    """Timed waypoints {t, x, y, z, psi, theta (deg), u, v, w} from a PathEvaluation;
    with a departure time ``depart`` (UTC ISO string) each also has "utc", its absolute
    time (ISO 8601, UTC, to the millisecond) beside ``t``.

    Segment quantities (psi, theta, u, v, w) are given at the vertex that starts the
    segment; the last vertex repeats the last segment's values.
    """
    xyz = np.asarray(ev.xyz)
    n = len(xyz)

    def per_vertex(a):
        a = np.asarray(a, float)
        return np.append(a, a[-1:]) if n > 1 else np.zeros(1)

    psi, theta = np.degrees(per_vertex(ev.psi)), np.degrees(per_vertex(ev.theta))
    u, v, w = per_vertex(ev.u), per_vertex(ev.v), per_vertex(ev.w)
    # Python floats first (tolist: the values float() of each element gives), then
    # Python's round, as before: the same numbers without a NumPy scalar per value
    cols = [np.asarray(a, float)[:n].tolist() for a in
            (ev.t, xyz[:, 0], xyz[:, 1], xyz[:, 2], psi, theta, u, v, w)]
    out = [{"t": round(t, 3), "x": round(x, 3), "y": round(y, 3), "z": round(z, 3),
            "psi": round(p % 360.0, 3), "theta": round(th, 3), "u": round(uu, 4),
            "v": round(vv, 4), "w": round(ww, 4)}
           for t, x, y, z, p, th, uu, vv, ww in zip(*cols)]
    if depart is not None:
        from engine.utc import utc_after

        for wp, utc in zip(out, utc_after(depart, np.asarray(ev.t, float))):
            wp["utc"] = utc
    return out


def current_document(world, goals) -> dict:
    """path.json's "current" section: where the current came from, the departure, and
    for a forecast file: the file, its variables, the depth rule and whether a goal's
    mission outlasts the file (then it flew the file's last record from its end on)."""
    fc = getattr(world, "forecast", None)
    depart = getattr(world, "depart", None)
    cur = world.current
    doc = {"source": "forecast file" if fc is not None else "scenario", "depart": depart,
           "varies_in_time": not getattr(cur, "steady", True),
           "varies_with_depth": bool(getattr(cur, "layered", False))}
    if fc is not None:
        last = float(fc["last_time_s"])
        outlast = [int(g.index) for g in goals
                   if not fc["steady"] and g.travel_time_s > last]
        doc.update({"file": fc["file"], "variables": fc["variables"],
                    "standard_names": fc["standard_names"], "depth": fc["depth"],
                    "file_time_range": fc["file_time_range"], "last_time_s": last,
                    "outlasts_file": outlast,
                    "note": (f"goal(s) {outlast} arrive after the file's last record "
                             f"({fc['file_time_range'][1]}); from then on the last record's "
                             "current is held") if outlast else None,
                    "nodes": fc["nodes"], "depths_m": fc["depths_m"],
                    "layout": fc["layout"]})
    return doc


def bathymetry_document(world, goals) -> dict | None:
    """path.json's "bathymetry" section (issue 12), or None without a seafloor: the file,
    its variable and sign, the bottom clearance, how many water cells it closed, and for
    each goal the least margin between the seafloor's limit and the path's depth (m)."""
    floor = getattr(world, "seafloor", None)
    if floor is None:
        return None
    doc = dict(floor.source)
    doc["rule"] = ("deepest allowed depth = min(depth_max, seafloor - bottom_clearance), "
                   "the seafloor the shallowest over each cell, 3x3 min-filtered, bilinear "
                   "between cell centres")
    doc["min_margin_m"] = {
        str(int(g.index)): float(np.min(floor.at(np.asarray(g.xyz)[:, :2])
                                        - np.asarray(g.xyz)[:, 2])) for g in goals}
    return doc


def de_seed_section(plan) -> dict:
    """The "de" section's search size and seed keys for an ``engine.planner.PlanResult``:
    "n_free_control_points", "n_samples", "margin_m", and (seeded searches) "n_seeds",
    "seed_costs" (each repaired seed's cost, the reference route first, then its
    alternatives), "best_seed", "best_seed_cost", "improvement_s" (best seed's cost minus
    DE's best cost, both in the search world), "improvement_fraction" and "nearest_seed"
    (the seed DE's best is closest to: which route won)."""
    out = {"n_free_control_points": int(np.asarray(plan.ctrl).shape[0]) - 2,
           "n_samples": int(plan.n_samples), "margin_m": float(plan.margin_m)}
    seeds = getattr(plan, "seeds", None)
    if seeds:
        out.update(seeds)
    return out


def goal_document(g, check=None, exports=None, depart=None, waypoints=None) -> dict:
    """path.json's entry for one goal (an ``engine.mission.GoalResult``); ``check``: its
    final check (an object with ``feasible`` and ``summary()``), whose verdict is then the
    goal's "feasible"; ``exports``: {file: summary} of what was exported for it;
    ``waypoints``: ``waypoints_from_evaluation(g.evaluation, depart)`` if already made."""
    ev, de, ref, refine = g.evaluation, g.de, g.reference, g.refine
    return {
        "index": g.index,
        "goal": g.goal.tolist(),
        "path_source": g.source,
        "travel_time_s": g.travel_time_s,
        "length_m": g.length_m,
        "feasible": bool(ev.feasible if check is None else check.feasible),
        "final_check": None if check is None else check.summary(),
        "exports": exports,
        "violations": dict(ev.max_violation),
        "reference": None if ref is None else {
            "travel_time_s": float(ref.time_s),
            "length_m": float(ref.length_m),
            "time_ratio": g.travel_time_s / float(ref.time_s),
        },
        "de": {
            "generations": int(de.nit),
            "evaluations": int(de.nfev),
            "best_cost": float(de.fun),
            "best_cost_history": [float(c) for c in de.history_best_cost],
            "best_penalty_history": [float(c) for c in de.history_best_penalty],
            "median_cost_history": [float(c) for c in de.history_median_cost],
            "median_penalty_history": [float(c) for c in de.history_median_penalty],
            "control_points": np.asarray(g.plan.ctrl).tolist(),
            "travel_time_s": float(g.plan.evaluation.time_s),
            "violations": dict(g.plan.evaluation.max_violation),
            **de_seed_section(g.plan),
        },
        "refine": None if refine is None else {
            "used": bool(refine.success),
            "status": refine.status,
            "message": refine.message,
            "iterations": refine.iterations,
            "solve_time_s": refine.solve_time_s,
            "travel_time_before_s": refine.time_before_s,
            "travel_time_after_s": refine.time_after_s,
            "violations_before": refine.max_violation_before,
            "violations_after": refine.max_violation_after,
            "control_points": np.asarray(refine.ctrl).tolist(),
        },
        "waypoints": (waypoints_from_evaluation(ev, depart) if waypoints is None
                      else waypoints),
    }


def goals_document(mission, checks=None, exports=None, waypoints=None) -> list:
    """path.json's "goals": :func:`goal_document` of every goal of ``mission``, JSON-ready
    (``checks``, ``exports`` as :func:`mission_document`'s). ``waypoints``: {goal index:
    ``waypoints_from_evaluation(g.evaluation)``} already made (path.csv's), used where
    the mission has no departure time (with one, path.json's carry "utc" too)."""
    depart = getattr(mission.world, "depart", None)
    made = {} if waypoints is None or depart is not None else waypoints
    return [_jsonable_goal(goal_document(g, None if checks is None else checks[g.index],
                                         None if exports is None else exports.get(g.index, {}),
                                         depart, made.get(g.index)))
            for g in mission.goals]


def _jsonable_goal(doc: dict) -> dict:
    """``jsonable(doc)`` of a :func:`goal_document`, without visiting each of its
    waypoints' values when they are already JSON-ready (plain floats and str, all finite:
    jsonable would return them as they are)."""
    wps = doc.get("waypoints")
    if not (isinstance(wps, list) and _plain_waypoints(wps)):
        return jsonable(doc)
    out = jsonable({k: (None if k == "waypoints" else v) for k, v in doc.items()})
    out["waypoints"] = wps
    return out


def _plain_waypoints(wps: list) -> bool:
    """Whether every waypoint is a dict of str keys to finite Python floats or str."""
    for wp in wps:
        if type(wp) is not dict:
            return False
        for k, v in wp.items():
            if type(k) is not str or not (type(v) is str or (type(v) is float
                                                            and math.isfinite(v))):
                return False
    return True


def mission_document(mission, files=(), *, checks=None, exports=None, manifest=None,
                     goals=None) -> dict:
    """The content of path.json for an ``engine.mission.MissionResult``: schema version,
    frame and units, chart, the resolved scenario, backend, every goal
    (:func:`goal_document`), stage timings (s), the files written beside it and the
    package versions. JSON-ready (plain types, no NaN).

    ``checks``: goal index -> its final check (see :func:`goal_document`; then the
    document's "feasible" is that all passed); ``exports``: goal index -> {file: summary};
    ``manifest``: what the run wrote, stored as given; ``goals``: the "goals" already made
    by :func:`goals_document` with the same checks and exports (not made again)."""
    grid = mission.world.grid
    doc = {
        "schema_version": SCHEMA_VERSION,
        "frame": FRAME,
        "units": {"length": "m", "time": "s", "speed": "m/s", "angle": "deg"},
        "chart": {
            "shape": list(grid.shape),
            "meters_per_pixel": grid.meters_per_pixel,
            "georeference": None if grid.georef is None else {
                "lat0_deg": grid.georef.lat0_deg, "lon0_deg": grid.georef.lon0_deg,
                "origin": "chart south-west corner", "source": grid.georef.source,
                **frame_crs(grid.georef)},
        },
        "scenario": mission.resolved,
        "backend": mission.backend,
        "current": current_document(mission.world, mission.goals),
        "goals": None,
        "timings_s": {k: round(v, 4) for k, v in mission.timings_s.items()},
        "files": list(files),
    }
    bathy = bathymetry_document(mission.world, mission.goals)
    if bathy is not None:
        doc["bathymetry"] = bathy
    window = getattr(mission, "departure_window", None)  # set by --depart-window
    if window is not None:
        doc["departure_window"] = window
    if checks is not None:
        doc["feasible"] = all(c.feasible for c in checks.values())
    if manifest is not None:
        doc["manifest"] = manifest
    doc["versions"] = package_versions()
    doc = jsonable(doc)
    doc["goals"] = goals_document(mission, checks, exports) if goals is None else goals
    return doc


def grid_document(loaded) -> dict:
    """The content of grid.json for a ``maps.chart.LoadedChart``: image, shape, scale and
    its source, extent, frame, water fraction, seed, how the pixels were classified, and
    the georeference (corners in lat/lon) if any."""
    grid = loaded.grid
    H, W = grid.shape
    info = {
        "image": os.path.abspath(loaded.path),
        "shape": [int(H), int(W)],
        "meters_per_pixel": grid.meters_per_pixel,
        "meters_per_pixel_source": loaded.scale_source,
        "extent_m": {"x_north": H * grid.meters_per_pixel, "y_east": W * grid.meters_per_pixel},
        "frame": GRID_FRAME,
        "water_fraction": grid.water_fraction,
        "seed": loaded.seed,
    }
    cls = loaded.classification
    if cls.two_level:
        info["classification"] = {"method": "two-level image (white allowed, black forbidden)"}
    else:
        c = cls.clusters
        info["classification"] = {
            "method": "k-means on CIELAB colours",
            "n_clusters": c.n_clusters,
            "n_fitted": c.n_fitted,
            "clusters": [
                {"rgb": [int(round(v)) for v in c.centers_rgb[j]],
                 "fraction": round(float(c.fraction[j]), 6),
                 "water": bool(cls.water_clusters[j]),
                 "ink": bool(cls.ink_clusters[j]),
                 "mixed": bool(cls.mixed_clusters[j])}
                for j in range(c.n_clusters)],
        }
    geo = loaded.georeference
    if geo is not None and geo.georef is not None:
        corners = {}
        xm, ym = grid.extent_m
        for name, xy in (("sw", (0.0, 0.0)), ("se", (0.0, ym)), ("nw", (xm, 0.0)),
                         ("ne", (xm, ym))):
            lat, lon = grid.xy_to_latlon(np.array(xy))
            corners[name] = {"lat_deg": float(lat), "lon_deg": float(lon)}
        info["georeference"] = {**geo.as_dict(), "corners": corners}
    else:
        info["georeference"] = None
        if geo is not None:
            info["georeference_note"] = (f"{geo.source} is in projected coordinates; its CRS is "
                                         f"not known, so the chart has no lat/lon")
    return info
