"""Mission exports in the formats AUV teams load, one module each.

Every writer is a pure function: a :class:`Route` (the waypoints to fly: NED xyz (K, 3),
times t (K,) in seconds from departure, a name), the chart's georeference (``grid.georef``)
and an optional departure time (UTC) in, text out; nothing is written to disk here.

- :mod:`tools.exports.moos`: MOOS-IvP ``mission.moos`` (LatOrigin/LongOrigin, pHelmIvP) +
  ``mission.bhv`` (a ``BHV_Waypoint`` with ``points = x,y:x,y:...`` in MOOS local UTM
  coordinates, and the depth of each leg);
- :mod:`tools.exports.ros`: ``path_ros.yaml``, a ROS 2 ``nav_msgs/msg/Path`` message in ENU
  (REP 103) as ``ros2 topic pub`` reads it;
- :mod:`tools.exports.kml`: ``path.kml`` for Google Earth (absolute altitude = -depth);
- :mod:`tools.exports.gpx`: ``path.gpx`` (GPX 1.1 route and track, times from the departure).

The waypoints are taken as given: the caller passes the sequence it has checked against the
world model (the exports do not thin or re-check them). Each module also has a
``*_roundtrip(grid)`` (``moos_roundtrip``, ``ros_roundtrip``, ``kml_roundtrip``,
``gpx_roundtrip``): ``f(xyz (K, 3)) -> (K, 3)``, the chart-frame positions a reader of that
file gets back (its rounding and coordinate conversions), which is what
``engine.safety.checked_waypoints(..., roundtrip=...)`` judges. The front door
(``tools.plan_cli.write_mission``) wires them together.
"""

from tools.exports.common import ExportError, Route

__all__ = ["ExportError", "Route"]
