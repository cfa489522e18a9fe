"""Mission files: path.json, path.csv, path.geojson and QGroundControl mission.plan.

Everything here turns result objects into plain dicts and text; writing to disk is done by
the caller (tools/plan_from_chart.py), into a temporary folder moved into place.
"""

from __future__ import annotations

import csv
import io

import numpy as np

# path.json's schema, its frame and its waypoints are the library's (engine.documents)
from engine.documents import (FRAME, SCHEMA_VERSION, frame_crs, jsonable,  # noqa: E402,F401
                              waypoints_from_evaluation)


def waypoints_csv(waypoints: list[dict]) -> str:
    """The waypoints of every goal as CSV text (one header, a goal column first)."""
    buf = io.StringIO()
    fields = ["goal", "t", "x", "y", "z", "psi", "theta", "u", "v", "w"]
    if all(list(row) == fields for row in waypoints):  # the usual rows: no dict visits
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(fields)
        writer.writerows([list(row.values()) for row in waypoints])
        return buf.getvalue()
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
        coords = [[round(float(lo), LATLON_DECIMALS), round(float(la), LATLON_DECIMALS),
                   round(-float(z), METRE_DECIMALS)]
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


# --- what a reader of each export gets back (the exports are checked on these) ----------
LATLON_DECIMALS = 8  # 1e-8 deg: about 1 mm
METRE_DECIMALS = 3


def latlon_roundtrip(grid):
    """``f(xyz (K, 3)) -> (K, 3)``: the positions a reader of an export with latitude and
    longitude rounded to :data:`LATLON_DECIMALS` and depth to :data:`METRE_DECIMALS`
    gets back (GeoJSON, QGroundControl). What ``engine.safety`` judges for those exports."""
    def roundtrip(xyz):
        xyz = np.asarray(xyz, float)
        ll = np.round(grid.xy_to_latlon(xyz[:, :2]), LATLON_DECIMALS)
        return np.column_stack([grid.latlon_to_xy(ll), np.round(xyz[:, 2], METRE_DECIMALS)])

    return roundtrip


def metre_roundtrip(xyz):
    """The positions a reader of path.csv / path.json gets back (metres, 3 decimals)."""
    return np.round(np.asarray(xyz, float), METRE_DECIMALS)


# --- QGroundControl plan (ArduSub) ----------------------------------------------------
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_SUBMARINE = 12
SPEED_TYPE_AIRSPEED = 0  # speed through the fluid: the model's water-referenced speed V


def thin_polyline(xyz: np.ndarray, tolerance_m: float = 3.0, max_points: int = 60) -> np.ndarray:
    """Indices of a Douglas-Peucker thinning (``engine.safety.douglas_peucker``), NOT
    checked: exports use ``engine.safety.checked_waypoints``."""
    from engine.safety import douglas_peucker

    return douglas_peucker(xyz, tolerance_m, max_points)


def mission_plan(waypoints: np.ndarray, grid, speed_mps: float) -> dict:
    """A QGroundControl .plan for ArduSub from checked waypoints (K, 3).

    ``waypoints`` must come from ``engine.safety.checked_waypoints`` (with
    ``roundtrip=latlon_roundtrip(grid)``): this writes them, it does not thin or check.
    Items: DO_CHANGE_SPEED (178) to the water-referenced speed V first, then one
    NAV_WAYPOINT (16) per waypoint in frame 3 with altitude = -depth.
    """
    xyz = np.asarray(waypoints, float)
    ll = grid.xy_to_latlon(xyz[:, :2])
    items = [{
        "autoContinue": True,
        "command": MAV_CMD_DO_CHANGE_SPEED,
        "doJumpId": 1,
        "frame": MAV_FRAME_MISSION,
        "params": [SPEED_TYPE_AIRSPEED, float(speed_mps), -1, 0, 0, 0, 0],
        "type": "SimpleItem",
    }]
    for n, ((lat, lon), z) in enumerate(zip(ll, xyz[:, 2]), start=2):
        alt = round(-float(z), METRE_DECIMALS)
        items.append({
            "AMSLAltAboveTerrain": None,
            "Altitude": alt,
            "AltitudeMode": 1,
            "autoContinue": True,
            "command": MAV_CMD_NAV_WAYPOINT,
            "doJumpId": n,
            "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
            "params": [0, 0, 0, None, round(float(lat), LATLON_DECIMALS),
                       round(float(lon), LATLON_DECIMALS), alt],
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
            "plannedHomePosition": [round(float(lat0), LATLON_DECIMALS),
                                    round(float(lon0), LATLON_DECIMALS), 0],
            "vehicleType": MAV_TYPE_SUBMARINE,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def mission_plan_waypoints(plan: dict, grid) -> np.ndarray:
    """The NAV_WAYPOINT positions of a .plan dict, back in the chart frame (K, 3)."""
    pts = [(it["params"][4], it["params"][5], -it["params"][6])
           for it in plan["mission"]["items"] if it["command"] == MAV_CMD_NAV_WAYPOINT]
    a = np.array(pts, float)
    return np.column_stack([grid.latlon_to_xy(a[:, :2]), a[:, 2]])
