"""GPX 1.1 (``path.gpx``): per route a ``<rte>`` (the waypoints to steer to, for plotters and
autopilots) and a ``<trk>`` (the planned track), in WGS-84 degrees (9 decimals, 0.1 mm).

``<ele>`` is -depth in metres (GPX elevations are metres above sea level). With a departure
time every route and track point has its planned ``<time>`` (departure + t, UTC); without one
the points carry no time (GPX times are absolute) and t is in each point's ``<cmt>``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

from tools.exports.common import (as_routes, departure_utc, fmt, georef_of, iso_utc,
                                  latlon_roundtrip, route_latlon)

GPX_NS = "http://www.topografix.com/GPX/1/1"
XSI_NS = "http://www.w3.org/2001/XMLSchema-instance"
LATLON_DECIMALS = 9


def gpx_roundtrip(grid_or_georef):
    """``f(xyz (K, 3)) -> (K, 3)``: what a reader of path.gpx gets back in the chart frame
    (lat/lon at 9 decimals, ele = -depth at 3), for ``checked_waypoints``."""
    return latlon_roundtrip(grid_or_georef, LATLON_DECIMALS, 3)


def _sub(parent, tag, text=None, **attrs):
    el = ET.SubElement(parent, tag, attrs)
    if text is not None:
        el.text = text
    return el


def _point(parent, tag, lat, lon, depth, t, dep, name=None):
    p = _sub(parent, tag, lat=fmt(lat, LATLON_DECIMALS), lon=fmt(lon, LATLON_DECIMALS))
    _sub(p, "ele", fmt(-depth, 3))
    if dep is not None:
        _sub(p, "time", iso_utc(dep, t))
    if name is not None:
        _sub(p, "name", name)
    _sub(p, "cmt", f"depth {fmt(depth, 3)} m, t = {fmt(t, 3)} s from departure")
    return p


def gpx_text(routes, grid_or_georef, *, departure=None, name: str = "AUV plan") -> str:
    """A GPX 1.1 document of one route or several (see the module docstring)."""
    routes = as_routes(routes)
    dep = departure_utc(departure)
    georef = georef_of(grid_or_georef)
    gpx = ET.Element("gpx", {"version": "1.1", "creator": "auv-de-planner", "xmlns": GPX_NS,
                             "xmlns:xsi": XSI_NS,
                             "xsi:schemaLocation": f"{GPX_NS} {GPX_NS}/gpx.xsd"})
    meta = _sub(gpx, "metadata")
    _sub(meta, "name", name)
    _sub(meta, "desc", "Planned AUV path(s); ele = -depth (m)"
         + ("" if dep is not None else "; no departure time, so no point times"))
    if dep is not None:
        _sub(meta, "time", iso_utc(dep, 0.0))
    lls = [route_latlon(r, georef) for r in routes]
    for route, ll in zip(routes, lls):
        rte = _sub(gpx, "rte")
        _sub(rte, "name", route.name)
        for k, ((lat, lon), d, t) in enumerate(zip(ll, route.xyz[:, 2], route.t)):
            _point(rte, "rtept", lat, lon, d, t, dep, name=f"WP{k}")
    for route, ll in zip(routes, lls):
        trk = _sub(gpx, "trk")
        _sub(trk, "name", route.name)
        seg = _sub(trk, "trkseg")
        for (lat, lon), d, t in zip(ll, route.xyz[:, 2], route.t):
            _point(seg, "trkpt", lat, lon, d, t, dep)
    ET.indent(gpx, space=" ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(gpx, encoding="unicode") + "\n"
