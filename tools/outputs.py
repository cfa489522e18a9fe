"""Mission files: path.json, path.csv, path.geojson and QGroundControl mission.plan.

Everything here turns result objects into plain dicts and text; writing to disk is done by
the caller (tools/plan_from_chart.py), into a temporary folder moved into place. path.json
itself is built by the library (engine.documents).
"""

from __future__ import annotations

import csv
import io

import numpy as np

# path.json's schema, its frame and its waypoints are the library's (engine.documents)
from engine.documents import FRAME, SCHEMA_VERSION, jsonable, waypoints_from_evaluation  # noqa: E402,F401


def waypoints_csv(waypoints: list[dict]) -> str:
    """The waypoints of every goal as CSV text (one header, a goal column first)."""
    buf = io.StringIO()
    fields = ["goal", "t", "x", "y", "z", "psi", "theta", "u", "v", "w"]
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in waypoints:
        writer.writerow(row)
    return buf.getvalue()


# --- GeoJSON (RFC 7946) ---------------------------------------------------------------
def path_geojson(goals: list[dict], grid) -> dict:
    """A FeatureCollection: per goal a LineString [lon, lat, -depth] plus start/goal points.

    Args:
        goals: per goal {"index", "xyz" (N, 3) array, "travel_time_s", "length_m"}.
        grid: a georeferenced OccupancyGrid.
    """
    features = []
    for g in goals:
        xyz = np.asarray(g["xyz"], float)
        ll = grid.xy_to_latlon(xyz[:, :2])
        coords = [[round(float(lo), 8), round(float(la), 8), round(-float(z), 3)]
                  for (la, lo), z in zip(ll, xyz[:, 2])]
        features.append({
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": coords},
            "properties": {
                "goal": g["index"],
                "travel_time_s": g["travel_time_s"],
                "length_m": g["length_m"],
                "depth_m": [round(float(z), 3) for z in xyz[:, 2]],
                "elevation": "third coordinate is -depth in metres (RFC 7946 altitude)",
            },
        })
        for role, k in (("start", 0), ("goal", -1)):
            features.append({
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": coords[k]},
                "properties": {"goal": g["index"], "role": role,
                               "depth_m": round(float(xyz[k, 2]), 3)},
            })
    return {"type": "FeatureCollection", "features": features}


# --- QGroundControl plan (ArduSub) ----------------------------------------------------
MAV_CMD_NAV_WAYPOINT = 16
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_SUBMARINE = 12


def thin_polyline(xyz: np.ndarray, tolerance_m: float = 3.0, max_points: int = 60) -> np.ndarray:
    """Indices of a Douglas-Peucker thinning of a 3-D polyline (ends kept).

    The tolerance doubles until at most ``max_points`` remain.
    """
    xyz = np.asarray(xyz, float)
    n = len(xyz)
    if n <= 2:
        return np.arange(n)
    tol = float(tolerance_m)
    while True:
        keep = np.zeros(n, bool)
        keep[[0, -1]] = True
        stack = [(0, n - 1)]
        while stack:
            a, b = stack.pop()
            if b - a < 2:
                continue
            p, q = xyz[a], xyz[b]
            d = q - p
            L2 = float(d @ d)
            pts = xyz[a + 1:b]
            if L2 == 0.0:
                dist = np.linalg.norm(pts - p, axis=1)
            else:
                s = np.clip((pts - p) @ d / L2, 0.0, 1.0)
                dist = np.linalg.norm(pts - (p + s[:, None] * d), axis=1)
            k = int(np.argmax(dist))
            if dist[k] > tol:
                m = a + 1 + k
                keep[m] = True
                stack += [(a, m), (m, b)]
        idx = np.flatnonzero(keep)
        if len(idx) <= max_points:
            return idx
        tol *= 2.0


def mission_plan(xyz: np.ndarray, grid, speed_mps: float) -> dict:
    """A QGroundControl .plan for ArduSub: NAV_WAYPOINT items, frame 3, altitude = -depth."""
    xyz = np.asarray(xyz, float)
    idx = thin_polyline(xyz)
    ll = grid.xy_to_latlon(xyz[idx, :2])
    items = []
    for n, (k, (lat, lon)) in enumerate(zip(idx, ll), start=1):
        alt = round(-float(xyz[k, 2]), 3)
        items.append({
            "AMSLAltAboveTerrain": None,
            "Altitude": alt,
            "AltitudeMode": 1,
            "autoContinue": True,
            "command": MAV_CMD_NAV_WAYPOINT,
            "doJumpId": n,
            "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
            "params": [0, 0, 0, None, round(float(lat), 8), round(float(lon), 8), alt],
            "type": "SimpleItem",
        })
    lat0, lon0 = ll[0]
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": float(speed_mps),
            "firmwareType": MAV_AUTOPILOT_ARDUPILOTMEGA,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": float(speed_mps),
            "items": items,
            "plannedHomePosition": [round(float(lat0), 8), round(float(lon0), 8), 0],
            "vehicleType": MAV_TYPE_SUBMARINE,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
