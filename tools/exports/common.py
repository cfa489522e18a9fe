"""What every export shares: the route, the departure time, lat/lon of the waypoints."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta, timezone

import numpy as np

from maps.errors import InputError


class ExportError(InputError):
    """A route, georeference or departure time an export cannot use (the message says which)."""


@dataclass(frozen=True, eq=False)
class Route:
    """The waypoints of one path, as they are to be flown.

    Attributes:
        xyz: (K, 3) NED metres in the chart frame (x north, y east from the chart's SW
            corner, z depth positive down), K >= 2.
        t: (K,) seconds from departure at each waypoint, non-decreasing, t[0] = 0 usually.
        name: a label ("goal 1").
    """

    xyz: np.ndarray
    t: np.ndarray
    name: str = "path"

    def __post_init__(self):
        xyz = np.array(self.xyz, dtype=float)
        t = np.array(self.t, dtype=float).reshape(-1)
        if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) < 2:
            raise ExportError(f"route {self.name!r}: waypoints must be a (K, 3) array with "
                              f"K >= 2, got shape {xyz.shape}")
        if t.shape != (len(xyz),):
            raise ExportError(f"route {self.name!r}: {len(t)} times for {len(xyz)} waypoints")
        if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(t))):
            raise ExportError(f"route {self.name!r}: waypoints and times must be finite")
        if np.any(np.diff(t) < 0):
            raise ExportError(f"route {self.name!r}: times must not decrease")
        xyz.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "xyz", xyz)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "name", str(self.name))


def as_routes(routes) -> list[Route]:
    """One Route or a sequence of them -> a non-empty list."""
    if isinstance(routes, Route):
        return [routes]
    out = list(routes)
    if not out or not all(isinstance(r, Route) for r in out):
        raise ExportError("expected one Route or a non-empty sequence of Routes")
    return out


def departure_utc(departure) -> datetime | None:
    """None, an aware datetime, or an ISO 8601 string with a zone ("2026-12-16T06:00:00Z")
    -> an aware UTC datetime (or None). A time without a zone is refused: it is ambiguous."""
    if departure is None:
        return None
    if isinstance(departure, str):
        text = departure.strip()
        try:
            departure = datetime.fromisoformat(text[:-1] + "+00:00" if text.endswith(("Z", "z"))
                                               else text)
        except ValueError:
            raise ExportError(f"departure time {text!r} is not ISO 8601 "
                              f"(e.g. 2026-12-16T06:00:00Z)") from None
    if not isinstance(departure, datetime):
        raise ExportError(f"departure time must be a datetime or an ISO 8601 string, got "
                          f"{type(departure).__name__}")
    if departure.tzinfo is None or departure.utcoffset() is None:
        raise ExportError(f"departure time {departure.isoformat()} has no time zone; give it "
                          f"in UTC (e.g. 2026-12-16T06:00:00Z)")
    return departure.astimezone(timezone.utc)


def iso_utc(departure: datetime, t_s: float) -> str:
    """departure + t as ISO 8601 UTC with milliseconds: 2026-12-16T06:01:02.345Z."""
    when = departure + timedelta(seconds=float(t_s))
    return when.strftime("%Y-%m-%dT%H:%M:%S.") + f"{when.microsecond // 1000:03d}Z"


def route_latlon(route: Route, georef) -> np.ndarray:
    """(K, 2) WGS-84 (lat, lon) of the route's waypoints; ExportError without a
    georeference."""
    if georef is None:
        raise ExportError("the chart is not georeferenced (no world file or GeoTIFF tags), "
                          "so the waypoints have no latitude/longitude")
    ll = np.asarray(georef.xy_to_latlon(route.xyz[:, :2]), dtype=float)
    if not np.all(np.isfinite(ll)):
        raise ExportError(f"route {route.name!r}: some waypoints have no latitude/longitude")
    return ll


def latlon_roundtrip(grid_or_georef, decimals: int, depth_decimals: int = 3):
    """``f(xyz (K, 3)) -> (K, 3)``: the NED positions a reader of a file holding WGS-84
    lat/lon at ``decimals`` decimals and depth at ``depth_decimals`` gets back, through the
    chart's georeference (what ``engine.safety.checked_waypoints`` judges for such a file)."""
    georef = georef_of(grid_or_georef)
    if georef is None:
        raise ExportError("the chart is not georeferenced (no world file or GeoTIFF tags), "
                          "so the waypoints have no latitude/longitude")

    def roundtrip(xyz):
        xyz = np.asarray(xyz, dtype=float)
        ll = np.round(np.asarray(georef.xy_to_latlon(xyz[:, :2]), float), decimals)
        return np.column_stack([georef.latlon_to_xy(ll), np.round(xyz[:, 2], depth_decimals)])

    return roundtrip


def georef_of(grid_or_georef):
    """Accept an OccupancyGrid or its georef (anything with xy_to_latlon), or None."""
    return getattr(grid_or_georef, "georef", grid_or_georef)


def fmt(v: float, decimals: int) -> str:
    """A fixed-decimal number with no negative zero."""
    s = f"{float(v):.{decimals}f}"
    return s[1:] if s.startswith("-") and float(s) == 0.0 else s
