"""ROS 2 ``nav_msgs/msg/Path`` as YAML (``path_ros.yaml``): what ``ros2 topic pub`` takes
and ``ros2 topic echo`` prints, field for field::

    ros2 topic pub --once /planned_path nav_msgs/msg/Path "$(cat path_ros.yaml)"

Frame (REP 103 ENU): x east, y north, z up, in metres, in the local east-north-up tangent
plane of the WGS-84 ellipsoid at the chart's south-west corner (``frame_id`` "map" by
default; the origin's latitude/longitude is in the file's header comment). x, y are the
tangent-plane coordinates of each waypoint's latitude/longitude (exact ENU, no map
projection, so yaw is from true east); z = -depth (the sea surface is z = 0: a level frame,
not lowered by the Earth's curvature). Without a georeference the chart frame itself is
used (x = its east, y = its north, from its SW corner).

Each pose's orientation is the unit quaternion (x, y, z, w) that turns the body's forward
axis onto the direction of the leg leaving that waypoint (the last waypoint keeps the last
leg's): yaw counter-clockwise from east, pitch positive nose down as in REP 103's
forward-left-up body frame (a rising leg has negative pitch), roll 0. Stamps: departure + t
(builtin_interfaces/Time sec, nanosec) when the departure is known, else t from 0.
"""

from __future__ import annotations

import math

import numpy as np

from maps.georef import Georef
from tools.exports.common import Route, departure_utc, fmt, georef_of, route_latlon

POSITION_DECIMALS = 4
"""Decimals of positions (0.1 mm)."""


ORIGIN_DECIMALS = 9
"""Decimals of the origin in the header comment; positions are about the origin as written."""


def _plane(georef) -> Georef:
    return Georef(round(georef.lat0_deg, ORIGIN_DECIMALS), round(georef.lon0_deg, ORIGIN_DECIMALS),
                  source="ENU tangent plane at the SW corner")


def enu_positions(route: Route, grid_or_georef):
    """(K, 3) ENU positions [east, north, up] and the tangent plane used (a Georef at the
    chart's SW corner, or None for an ungeoreferenced chart: the chart frame)."""
    georef = georef_of(grid_or_georef)
    z_up = -route.xyz[:, 2]
    if georef is None:
        return np.stack([route.xyz[:, 1], route.xyz[:, 0], z_up], axis=-1), None
    plane = _plane(georef)
    ne = plane.latlon_to_xy(route_latlon(route, georef))
    return np.stack([ne[:, 1], ne[:, 0], z_up], axis=-1), plane


def ros_roundtrip(grid_or_georef):
    """``f(xyz (K, 3)) -> (K, 3)``: what a reader of path_ros.yaml gets back in the chart
    frame (ENU positions at POSITION_DECIMALS, back through the tangent plane and the
    chart's georeference; the chart frame itself without one), for ``checked_waypoints``."""
    georef = georef_of(grid_or_georef)
    d = POSITION_DECIMALS
    if georef is None:
        return lambda xyz: np.round(np.asarray(xyz, dtype=float), d)
    plane = _plane(georef)

    def roundtrip(xyz):
        xyz = np.asarray(xyz, dtype=float)
        ne = np.round(plane.latlon_to_xy(georef.xy_to_latlon(xyz[:, :2])), d)
        return np.column_stack([georef.latlon_to_xy(plane.xy_to_latlon(ne)),
                                -np.round(-xyz[:, 2], d)])

    return roundtrip


def leg_quaternions(enu: np.ndarray) -> np.ndarray:
    """(K, 4) quaternions (x, y, z, w) turning body x (forward) onto each waypoint's outgoing
    leg (ZYX: yaw about up, then pitch about the body's left axis; roll 0)."""
    d = np.diff(enu, axis=0)
    d = np.vstack([d, d[-1:]])
    yaw = np.arctan2(d[:, 1], d[:, 0])
    pitch = -np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))
    # a zero-length leg keeps the previous orientation
    flat = np.hypot(np.hypot(d[:, 0], d[:, 1]), d[:, 2]) == 0
    for k in np.flatnonzero(flat):
        if k > 0:
            yaw[k], pitch[k] = yaw[k - 1], pitch[k - 1]
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    # q = q_z(yaw) * q_y(pitch)
    return np.stack([-sy * sp, cy * sp, sy * cp, cy * cp], axis=-1)


def _stamp(departure, t_s: float) -> tuple[int, int]:
    base = 0.0 if departure is None else departure.timestamp()
    whole = math.floor(base)
    frac = (base - whole) + float(t_s)
    sec = whole + math.floor(frac)
    nanosec = int(round((frac - math.floor(frac)) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return int(sec), nanosec


def ros_path_yaml(route: Route, grid_or_georef, *, departure=None, frame_id: str = "map") -> str:
    """The route as a ``nav_msgs/msg/Path`` YAML document (see the module docstring)."""
    dep = departure_utc(departure)
    enu, plane = enu_positions(route, grid_or_georef)
    q = leg_quaternions(enu)
    lines = [f"# nav_msgs/msg/Path: {route.name}, {len(enu)} poses, written by auv-de-planner",
             "# frame: ENU (REP 103), x east, y north, z up = -depth (m); yaw counter-clockwise "
             "from east"]
    if plane is not None:
        lines.append(f"# origin: lat={plane.lat0_deg:.{ORIGIN_DECIMALS}f}, "
                     f"lon={plane.lon0_deg:.{ORIGIN_DECIMALS}f}, h=0 (WGS 84), "
                     f"local east-north-up tangent plane at the chart's south-west corner")
    else:
        lines.append("# origin: the chart's south-west corner; the chart has no georeference, "
                     "so x, y are the chart frame's east and north")
    lines.append("# stamps: " + ("departure " + dep.isoformat() + " + t" if dep is not None
                                 else "seconds from departure (no departure time given)"))
    sec, nsec = _stamp(dep, 0.0)
    lines += ["header:", f"  stamp: {{sec: {sec}, nanosec: {nsec}}}", f"  frame_id: {frame_id}",
              "poses:"]
    for (x, y, z), (qx, qy, qz, qw), t in zip(enu, q, route.t):
        sec, nsec = _stamp(dep, t)
        lines += [
            "- header:",
            f"    stamp: {{sec: {sec}, nanosec: {nsec}}}",
            f"    frame_id: {frame_id}",
            "  pose:",
            f"    position: {{x: {fmt(x, POSITION_DECIMALS)}, y: {fmt(y, POSITION_DECIMALS)}, "
            f"z: {fmt(z, POSITION_DECIMALS)}}}",
            f"    orientation: {{x: {fmt(qx, 9)}, y: {fmt(qy, 9)}, z: {fmt(qz, 9)}, "
            f"w: {fmt(qw, 9)}}}",
        ]
    return "\n".join(lines) + "\n"
