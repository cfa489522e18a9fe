"""KML 2.2 for Google Earth (``path.kml``): per route a folder with the path as a
LineString and placemarks at its start and goal.

Depth: KML's ``absolute`` altitude mode reads the altitude as metres above sea level, so a
waypoint d m deep is written at altitude -d: Google Earth draws the path under the sea
surface at its planned depth. (KML's ``relativeToGround`` would measure from the sea floor,
``gx:relativeToSeaFloor`` needs the depth of the sea floor; neither is what the plan holds.)
``altitude_mode="clampToGround"`` drops the depth and draws the track on the surface, for a
2-D view. Coordinates are lon,lat,alt in WGS-84 degrees (9 decimals, 0.1 mm). With a
departure time the path carries a TimeSpan and the start/goal placemarks TimeStamps, so
Google Earth's time slider shows them.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

from tools.exports.common import (ExportError, as_routes, departure_utc, fmt, georef_of,
                                  iso_utc, latlon_roundtrip, route_latlon)

KML_NS = "http://www.opengis.net/kml/2.2"
LATLON_DECIMALS = 9
ALTITUDE_MODES = ("absolute", "clampToGround")
LINE_COLOURS = ["ff2827d6", "ffb4771f", "ff2ca02c", "ffbd6794", "ff0e7fff", "ff4b568c"]
"""KML colours (aabbggrr) matching the figures' path colours."""


def kml_roundtrip(grid_or_georef):
    """``f(xyz (K, 3)) -> (K, 3)``: what a reader of path.kml gets back in the chart frame
    (lat/lon at 9 decimals, altitude = -depth at 3), for ``checked_waypoints``."""
    return latlon_roundtrip(grid_or_georef, LATLON_DECIMALS, 3)


def _sub(parent, tag, text=None):
    el = ET.SubElement(parent, tag)
    if text is not None:
        el.text = text
    return el


def _coord(lat, lon, depth, mode):
    alt = fmt(-depth, 3) if mode == "absolute" else "0"
    return f"{fmt(lon, LATLON_DECIMALS)},{fmt(lat, LATLON_DECIMALS)},{alt}"


def kml_text(routes, grid_or_georef, *, departure=None, name: str = "AUV plan",
             altitude_mode: str = "absolute") -> str:
    """A KML document of one route or several (see the module docstring)."""
    if altitude_mode not in ALTITUDE_MODES:
        raise ExportError(f"KML altitude mode must be one of {ALTITUDE_MODES}, got "
                          f"{altitude_mode!r}")
    routes = as_routes(routes)
    dep = departure_utc(departure)
    georef = georef_of(grid_or_georef)
    kml = ET.Element("kml", xmlns=KML_NS)
    doc = _sub(kml, "Document")
    _sub(doc, "name", name)
    _sub(doc, "open", "1")
    _sub(doc, "description",
         "Planned AUV path(s), written by auv-de-planner. Altitude "
         + ("= -depth in metres (absolute: above sea level)." if altitude_mode == "absolute"
            else "dropped (drawn on the surface)."))
    for k in range(len(routes)):
        style = _sub(doc, "Style", None)
        style.set("id", f"path{k + 1}")
        ls = _sub(style, "LineStyle")
        _sub(ls, "color", LINE_COLOURS[k % len(LINE_COLOURS)])
        _sub(ls, "width", "3")
    for k, route in enumerate(routes):
        ll = route_latlon(route, georef)
        z = route.xyz[:, 2]
        folder = _sub(doc, "Folder")
        _sub(folder, "name", route.name)
        pm = _sub(folder, "Placemark")
        _sub(pm, "name", f"{route.name}: path")
        _sub(pm, "description", f"{len(ll)} waypoints, {float(route.t[-1]):.1f} s, depth "
                                f"{float(z.min()):.1f}-{float(z.max()):.1f} m")
        if dep is not None:
            span = _sub(pm, "TimeSpan")
            _sub(span, "begin", iso_utc(dep, route.t[0]))
            _sub(span, "end", iso_utc(dep, route.t[-1]))
        _sub(pm, "styleUrl", f"#path{k + 1}")
        line = _sub(pm, "LineString")
        _sub(line, "altitudeMode", altitude_mode)
        _sub(line, "coordinates", " ".join(_coord(la, lo, d, altitude_mode)
                                           for (la, lo), d in zip(ll, z)))
        for role, i in (("start", 0), ("goal", -1)):
            p = _sub(folder, "Placemark")
            _sub(p, "name", f"{route.name}: {role}")
            _sub(p, "description", f"depth {float(z[i]):.2f} m, t = {float(route.t[i]):.1f} s")
            if dep is not None:
                ts = _sub(p, "TimeStamp")
                _sub(ts, "when", iso_utc(dep, route.t[i]))
            pt = _sub(p, "Point")
            _sub(pt, "altitudeMode", altitude_mode)
            _sub(pt, "coordinates", _coord(ll[i, 0], ll[i, 1], z[i], altitude_mode))
    ET.indent(kml, space=" ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(kml, encoding="unicode") + "\n"
