"""UTC times of a mission: the departure (ISO 8601) and the absolute time of a waypoint.

Light on purpose (no xarray): the scenario parser validates ``"depart"`` with it before any
forecast is read, and ``ocean.forecast`` uses the same two functions.
"""

from __future__ import annotations

import datetime as _dt
import re

import numpy as np

from maps.errors import InputError


def parse_utc(value) -> np.datetime64:
    """A departure time: an ISO 8601 string ("2026-12-16T06:00:00Z", an offset such as
    "+02:00" is converted to UTC, no offset means UTC), a ``datetime`` (naive: UTC) or a
    ``numpy.datetime64`` (UTC) -> numpy datetime64[ns] in UTC."""
    if isinstance(value, np.datetime64):
        return value.astype("datetime64[ns]")
    if isinstance(value, str):
        text = value.strip()
        try:
            if re.fullmatch(r"\d{4}-\d{2}-\d{2}", text):
                text += "T00:00:00"
            d = _dt.datetime.fromisoformat(text.replace("Z", "+00:00").replace("z", "+00:00"))
        except ValueError:
            raise InputError(f"depart {value!r} is not an ISO 8601 UTC time "
                             "(e.g. 2026-12-16T06:00:00Z)") from None
    elif isinstance(value, _dt.datetime):
        d = value
    else:
        raise InputError(f"depart must be an ISO 8601 string or a datetime, got "
                         f"{type(value).__name__} {value!r}")
    if d.tzinfo is not None:
        d = d.astimezone(_dt.timezone.utc).replace(tzinfo=None)
    return np.datetime64(d, "ns")


def format_utc(t) -> str:
    """numpy datetime64 (UTC) -> "YYYY-MM-DDTHH:MM:SSZ" (milliseconds when not whole)."""
    t = np.datetime64(t, "ns")
    unit = "s" if t == t.astype("datetime64[s]") else "ms"
    return str(np.datetime_as_string(t, unit=unit)) + "Z"


def utc_after(depart: str, seconds) -> list:
    """The UTC ISO strings ``seconds`` (array) after ``depart`` (an ISO string), to the
    millisecond."""
    t0 = parse_utc(depart)
    ms = np.round(np.asarray(seconds, dtype=float) * 1000.0).astype(np.int64)
    return [format_utc(t0 + np.timedelta64(int(v), "ms")) for v in ms.reshape(-1)]
