"""MOOS-IvP mission: ``mission.moos`` (the origin and the helm's configuration) and
``mission.bhv`` (the waypoint behaviour and the depth of each leg).

MOOS local coordinates: x east, y north in metres from (LatOrigin, LongOrigin). MOOS-IvP
builds with ``USE_UTM`` on by default, so its apps (pNodeReporter, uSimMarine, the contact
managers) convert with ``CMOOSGeodesy::LatLong2LocalUTM``: UTM on the WGS-84 ellipsoid, in
the zone of the origin (MOOS's zone rule, with the Norway and Svalbard exceptions), minus the
origin's easting/northing. This module does the same through pyproj (PROJ's ``+proj=utm``,
which MOOS's PROJ build calls too), so the vehicle's NAV_X/NAV_Y and these points agree.
The origin is the chart's south-west corner unless one is given.

The behaviour file holds one ``BHV_Waypoint`` whose ``points`` are the route's waypoints
(start included) in MOOS local coordinates, flown at the planned water speed, and one
``BHV_ConstantDepth`` per waypoint that holds that waypoint's depth while the vehicle heads
for it (``condition = WPT_INDEX == k``; the waypoint behaviour posts WPT_INDEX). Both run
while ``DEPLOY = true``; the waypoint behaviour posts ``MISSION = complete`` at the end.
"""

from __future__ import annotations

import numpy as np

from tools.exports.common import ExportError, Route, fmt, georef_of, route_latlon

POINT_DECIMALS = 4
"""Decimals of the local coordinates (0.1 mm)."""
ORIGIN_DECIMALS = 9
"""Decimals of LatOrigin/LongOrigin. The points are computed about the origin as written,
which is the one the vehicle's MOOS community will read."""


def _written_origin(origin) -> tuple[float, float]:
    return round(float(origin[0]), ORIGIN_DECIMALS), round(float(origin[1]), ORIGIN_DECIMALS)


def moos_utm_zone(lat_deg: float, lon_deg: float) -> int:
    """The UTM zone MOOS's geodesy picks for an origin (``CMOOSGeodesy::LLtoUTM``)."""
    lon = (lon_deg + 180.0) - int((lon_deg + 180.0) / 360.0) * 360.0 - 180.0
    zone = int((lon + 180.0) / 6.0) + 1
    if 56.0 <= lat_deg < 64.0 and 3.0 <= lon < 12.0:
        zone = 32
    if 72.0 <= lat_deg < 84.0:
        if 0.0 <= lon < 9.0:
            zone = 31
        elif 9.0 <= lon < 21.0:
            zone = 33
        elif 21.0 <= lon < 33.0:
            zone = 35
        elif 33.0 <= lon < 42.0:
            zone = 37
    return zone


class MoosLocal:
    """MOOS local coordinates (x east, y north, metres) about (lat0, lon0), as MOOS-IvP's
    ``LatLong2LocalUTM`` / ``UTM2LatLong`` compute them."""

    def __init__(self, lat0_deg: float, lon0_deg: float):
        from pyproj import Transformer

        if not (-80.0 <= lat0_deg <= 84.0 and -180.0 <= lon0_deg <= 180.0):
            raise ExportError(f"MOOS origin ({lat0_deg}, {lon0_deg}) is outside the UTM range "
                              f"MOOS accepts (latitude -80..84)")
        self.lat0_deg, self.lon0_deg = float(lat0_deg), float(lon0_deg)
        self.zone = moos_utm_zone(lat0_deg, lon0_deg)
        self.proj = f"+proj=utm +ellps=WGS84 +zone={self.zone}" + (" +south" if lat0_deg < 0 else "")
        self._t = Transformer.from_pipeline(
            f"+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step {self.proj}")
        self.e0, self.n0 = self._t.transform(self.lon0_deg, self.lat0_deg)

    def from_latlon(self, latlon) -> np.ndarray:
        """(..., 2) (lat, lon) degrees -> (..., 2) MOOS (x east, y north)."""
        ll = np.asarray(latlon, dtype=float)
        e, n = self._t.transform(ll[..., 1], ll[..., 0])
        return np.stack([np.asarray(e) - self.e0, np.asarray(n) - self.n0], axis=-1)

    def to_latlon(self, xy) -> np.ndarray:
        """(..., 2) MOOS (x east, y north) -> (..., 2) (lat, lon) degrees."""
        xy = np.asarray(xy, dtype=float)
        lon, lat = self._t.transform(xy[..., 0] + self.e0, xy[..., 1] + self.n0,
                                     direction="INVERSE")
        return np.stack([np.asarray(lat), np.asarray(lon)], axis=-1)


def moos_points(route: Route, grid_or_georef, origin=None) -> tuple[np.ndarray, MoosLocal]:
    """The route's waypoints in MOOS local coordinates, (K, 2) [x east, y north], and the
    local frame (origin: the chart's SW corner unless given as (lat, lon))."""
    georef = georef_of(grid_or_georef)
    ll = route_latlon(route, georef)
    if origin is None:
        origin = (georef.lat0_deg, georef.lon0_deg)
    local = MoosLocal(*_written_origin(origin))
    return local.from_latlon(ll), local


def moos_roundtrip(grid_or_georef, origin=None):
    """``f(xyz (K, 3)) -> (K, 3)``: what a reader of the .bhv gets back in the chart frame
    (the points in MOOS local coordinates at POINT_DECIMALS, depths at 3 decimals, back
    through MOOS's UTM and the chart's georeference), for ``checked_waypoints``."""
    georef = georef_of(grid_or_georef)
    route_latlon(Route(np.zeros((2, 3)), np.zeros(2)), georef)  # ExportError without one
    if origin is None:
        origin = (georef.lat0_deg, georef.lon0_deg)
    local = MoosLocal(*_written_origin(origin))

    def roundtrip(xyz):
        xyz = np.asarray(xyz, dtype=float)
        pts = np.round(local.from_latlon(georef.xy_to_latlon(xyz[:, :2])), POINT_DECIMALS)
        return np.column_stack([georef.latlon_to_xy(local.to_latlon(pts)),
                                np.round(xyz[:, 2], 3)])

    return roundtrip


def _domain_max(value: float, step: float) -> float:
    return float(step * np.ceil(max(value, step) / step))


def moos_files(route: Route, grid_or_georef, *, speed_mps: float, origin=None,
               bhv_name: str = "mission.bhv", community: str = "auv",
               capture_radius_m: float = 5.0, slip_radius_m: float = 10.0,
               lead_m: float = 8.0, depth_max_m: float | None = None,
               departure=None) -> dict[str, str]:
    """The MOOS-IvP files of one route.

    Args:
        route: the waypoints to fly (NED, metres; depth positive down).
        grid_or_georef: the chart's OccupancyGrid or its georef (lat/lon needed).
        speed_mps: the planned speed through the water (BHV_Waypoint ``speed``).
        origin: (lat, lon) of MOOS's LatOrigin/LongOrigin; default the chart's SW corner.
        bhv_name: the behaviour file's name, as the .moos refers to it.
        community: the MOOS community name.
        capture_radius_m, slip_radius_m, lead_m: BHV_Waypoint settings; keep them under the
            safety distance the path was planned with, so corners are not cut wider.
        depth_max_m: top of the helm's depth domain (default: the deepest waypoint, rounded
            up to 10 m).
        departure: accepted for a uniform signature; MOOS missions are not timed.

    Returns:
        {"mission.moos" (named after bhv_name's stem): text, bhv_name: text}.
    """
    del departure
    if not (np.isfinite(speed_mps) and speed_mps > 0):
        raise ExportError(f"MOOS export: speed must be > 0 m/s, got {speed_mps}")
    pts, local = moos_points(route, grid_or_georef, origin)
    z = route.xyz[:, 2]
    if np.any(z < 0):
        raise ExportError(f"route {route.name!r}: a waypoint is above the surface (depth < 0)")
    dmax = _domain_max(depth_max_m if depth_max_m is not None else float(z.max()), 10.0)
    smax = _domain_max(1.25 * speed_mps, 1.0)
    stem = bhv_name.rsplit(".", 1)[0]
    points = ":".join(f"{fmt(x, POINT_DECIMALS)},{fmt(y, POINT_DECIMALS)}" for x, y in pts)

    bhv = [
        f"//-------- {bhv_name}: {route.name}, written by auv-de-planner --------",
        "// MOOS local coordinates: x east, y north (m) from LatOrigin/LongOrigin in",
        f"// {stem}.moos ({local.lat0_deg:.9f}, {local.lon0_deg:.9f}); UTM zone {local.zone}, "
        "WGS 84",
        "// (MOOSGeodesy LatLong2LocalUTM). The first point is the start.",
        f"// {len(pts)} waypoints, {float(route.t[-1]):.1f} s planned at {speed_mps:g} m/s "
        "through the water.",
        "",
        "initialize DEPLOY = false",
        "initialize MISSION = pending",
        "",
        "Behavior = BHV_Waypoint",
        "{",
        "  name      = planned_path",
        "  pwt       = 100",
        "  condition = DEPLOY = true",
        "  endflag   = MISSION = complete",
        "  endflag   = DEPLOY = false",
        "",
        f"           speed = {speed_mps:g}",
        f"  capture_radius = {capture_radius_m:g}",
        f"     slip_radius = {slip_radius_m:g}",
        f"            lead = {lead_m:g}",
        "   lead_to_start = false",
        "           order = normal",
        "          repeat = 0",
        f"          points = {points}",
        "}",
    ]
    for k, depth in enumerate(z):
        bhv += [
            "",
            "Behavior = BHV_ConstantDepth",
            "{",
            f"  name      = depth_wpt{k}",
            "  pwt       = 100",
            "  condition = DEPLOY = true",
            f"  condition = WPT_INDEX == {k}",
            "  duration  = no-time-limit",
            "",
            f"      depth = {fmt(depth, 3)}",
            "}",
        ]
    moos = [
        f"//-------- {stem}.moos: {route.name}, written by auv-de-planner --------",
        "// The origin the points of " + bhv_name + " assume: every app of the vehicle's",
        "// community must use this LatOrigin/LongOrigin (WGS 84 degrees).",
        "",
        "ServerHost   = localhost",
        "ServerPort   = 9000",
        f"Community    = {community}",
        "MOOSTimeWarp = 1",
        "",
        f"LatOrigin  = {local.lat0_deg:.{ORIGIN_DECIMALS}f}",
        f"LongOrigin = {local.lon0_deg:.{ORIGIN_DECIMALS}f}",
        "",
        "ProcessConfig = pHelmIvP",
        "{",
        "  AppTick    = 4",
        "  CommsTick  = 4",
        "",
        f"  behaviors  = {bhv_name}",
        "  domain     = course:0:359:360",
        f"  domain     = speed:0:{smax:g}:{int(round(smax / 0.1)) + 1}",
        f"  domain     = depth:0:{dmax:g}:{int(round(dmax)) + 1}",
        "}",
    ]
    return {f"{stem}.moos": "\n".join(moos) + "\n", bhv_name: "\n".join(bhv) + "\n"}
