"""Safety at the edges: what comes in (start and goals) and what goes out (paths, exports).

A vehicle will fly what this program writes, so nothing leaves it unchecked:

* :func:`check_endpoints` -- the one rule for a start and its goals (the scenario loader
  and :func:`engine.planner.plan_path` both call it): finite, on the chart, in water, at
  least the safety distance from land, within the depth limits, outside every obstacle (the
  start at t = 0, a goal outside every static obstacle, which is there at all times), and no
  goal at the start.
* :func:`judge_route` -- a waypoint sequence judged as the vehicle flies it: straight legs
  between the waypoints, densified (:data:`CHECK_STEP_M`, at most the safety distance) and
  judged by ``engine.evaluate.evaluate_path`` at the times of passage along those legs:
  land, obstacles (at their positions at that time), depth, surge, sway, pitch and
  flyability on every sub-segment; the yaw rate at the waypoints on the legs densified to
  :data:`YAW_STEP_M` (the path's own waypoint spacing, so a planned path is judged exactly
  as the final check of the mission judges it; a sharp corner is then a turn spread over
  half a 10 m step either side of the waypoint).
* :func:`worst_violation` / :func:`violations` -- where a path fails: constraint, place,
  time and amount, from a ``PathEvaluation`` (or a :class:`RouteCheck`).
* :func:`checked_waypoints` -- the thinned waypoints every export (QGroundControl today;
  MOOS, ROS, KML, GPX as they come) must use: Douglas-Peucker thinning whose every
  shortcut is re-judged (:func:`judge_route`, after the export's own coordinate round trip)
  and kept only if it clears land by the safety distance + ``margin_m`` and every obstacle
  by its radius + ``margin_m`` (or, where the plan itself runs closer, by as much as the
  plan does) and breaks no hard limit; legs that fail are split at the planned path's
  vertices until none does. Raises :class:`UnsafeExportError` when no thinning (not even
  the planned path itself) passes.

Errors for the command line: :class:`NoFeasiblePathError` (the final check of a planned
path failed) and :class:`UnsafeExportError` (an export cannot be made safe) are both
:class:`UnsafePathError`, exit status 3 in ``tools/plan_from_chart.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from engine.evaluate import CONSTRAINTS, densify, evaluate_path
from maps.errors import InputError

TOLERANCE = 1.0e-6
"""An excess at or below this (in the constraint's unit: m, m/s, rad, rad/s) is not a
violation: the refinement's own acceptance tolerance (refine.nlp.FEASIBILITY_TOL)."""

CHECK_STEP_M = 2.0
"""Spacing (m) at which :func:`judge_route` judges land and obstacles along the legs (at
most the safety distance: between two samples clearance falls by at most sqrt(2) m per m)."""

YAW_STEP_M = 10.0
"""Step (m) on which the yaw rate of a waypoint sequence is judged: the planned path's
waypoint spacing (engine.mission.WAYPOINT_SPACING_M)."""

EXPORT_MARGIN_M = 1.0
"""A thinned leg (one that replaces planned vertices by a straight line) must clear land by
the safety distance + this, and every obstacle by its radius + this (m)."""

ROUNDTRIP_SLACK_M = 0.01
"""A thinned leg may come this much (m) closer than the gap it must keep, for the export's
coordinate rounding (1e-8 degrees is about 1 mm)."""

START_GOAL_MIN_M = 1.0
"""A goal closer than this (m, 3-D) to the start is refused: there is nothing to plan."""

# the order in which violations are reported: collisions first, then what makes the path
# unflyable, then the kinematic limits
PRIORITY = ("land", "obstacle", "current", "depth", "yaw_rate", "sway", "surge", "pitch")
_UNITS = {"depth": "m", "surge": "m/s", "sway": "m/s", "pitch": "rad", "yaw_rate": "rad/s",
          "land": "m", "obstacle": "m", "current": "m"}
_SEGMENT = ("surge", "sway", "pitch", "current")


class UnsafePathError(Exception):
    """A path that would be written breaks land, an obstacle or a hard limit (exit 3)."""

    def __init__(self, message: str, violation: "Violation | None" = None):
        super().__init__(message)
        self.violation = violation


class NoFeasiblePathError(UnsafePathError):
    """The final check of a planned path failed: ``goal`` (1-based) cannot be handed out."""

    def __init__(self, message: str, violation=None, goal: int | None = None):
        super().__init__(message, violation)
        self.goal = goal


class UnsafeExportError(UnsafePathError):
    """An export's waypoints cannot be made to pass the check."""


# --- where a path fails --------------------------------------------------------------------
@dataclass(frozen=True)
class Violation:
    """The worst excess over one constraint, and where it is.

    Attributes:
        constraint: a name of ``engine.evaluate.CONSTRAINTS``.
        x, y, z: the place (NED metres): the sample, or a segment's midpoint.
        t: time of passage there (s from departure).
        amount: the excess, in ``unit`` (m, m/s, rad or rad/s).
        unit: the unit of ``amount``.
        detail: what it means, in words (values and limits in display units).
        index: the sample (or segment, or interior vertex) index in the judged arrays.
        obstacle: 1-based number of the obstacle hit (the world's table order: static
            ones first), or None.
    """

    constraint: str
    x: float
    y: float
    z: float
    t: float
    amount: float
    unit: str
    detail: str
    index: int
    obstacle: int | None = None

    def describe(self) -> str:
        """``land at x=1234.5, y=678.9 (clearance -55.0 m, ...; t = 312 s)``."""
        return (f"{self.constraint} at x={self.x:.1f}, y={self.y:.1f} "
                f"({self.detail}; t = {self.t:.0f} s)")

    def to_dict(self) -> dict:
        return {"constraint": self.constraint, "x": self.x, "y": self.y, "z": self.z,
                "t": self.t, "amount": self.amount, "unit": self.unit,
                "detail": self.detail, "obstacle": self.obstacle}


def _limits(world):
    return None if world is None else world.vehicle


def _detail(name, amount, value, veh, extra) -> str:
    """Words for one excess. ``value``: the quantity itself (clearance, surge, ...)."""
    if name == "land":
        clr = value
        where = "on land" if clr < 0 else "too close to land"
        lim = "" if veh is None else f" against the {veh.safety_distance_m:g} m safety distance"
        return f"{where}: clearance {clr:.2f} m, {amount:.2f} m short{lim}"
    if name == "obstacle":
        j, kind, radius = extra
        return (f"{amount:.2f} m inside {kind} obstacle {j} (collision radius "
                f"{radius:.1f} m at that time)")
    if name == "depth":
        if extra is not None and veh is not None and value > extra:
            return (f"depth {value:.2f} m below the seafloor's limit {extra:.2f} m there "
                    f"(seafloor - {veh.bottom_clearance_m:g} m bottom clearance)")
        lim = "" if veh is None else f" outside [{veh.depth_min_m:g}, {veh.depth_max_m:g}] m"
        return f"depth {value:.2f} m{lim}"
    if name == "current":
        return f"the current cannot be overcome: {amount:.1f} m of unflyable leg"
    if name == "pitch":
        lim = "" if veh is None else f", limit {math.degrees(veh.pitch_max_rad):.1f} deg"
        return f"pitch {math.degrees(value):.2f} deg{lim}"
    if name == "yaw_rate":
        lim = ("" if veh is None
               else f", limit {math.degrees(veh.yaw_rate_max_rad_s):.2f} deg/s")
        return f"yaw rate {math.degrees(value):.2f} deg/s{lim}"
    if name == "sway":
        lim = "" if veh is None else f", limit {veh.sway_max_mps:g} m/s"
        return f"sway {value:.3f} m/s{lim}"
    if name == "surge":
        lim = ("" if veh is None
               else f", limits [{veh.surge_min_mps:g}, {veh.surge_max_mps:g}] m/s")
        return f"surge {value:.3f} m/s{lim}"
    return f"excess {amount:.3g} {_UNITS.get(name, '')}"


def _rank(v: Violation, veh) -> tuple:
    """Sort key: collisions (metres) before flyability and depth before kinematic limits
    (relative to the limit)."""
    if v.constraint in ("land", "obstacle"):
        return (0, -v.amount)
    if v.constraint in ("current", "depth"):
        return (1, -v.amount)
    lim = None
    if veh is not None:
        lim = {"yaw_rate": veh.yaw_rate_max_rad_s, "sway": veh.sway_max_mps,
               "surge": max(veh.surge_max_mps, 1e-9), "pitch": veh.pitch_max_rad}.get(
            v.constraint)
    return (2, -(v.amount / lim if lim else v.amount))


def _locate(xyz, t, excess: dict, values: dict, seg_ends, yaw_at, world, obstacle_info,
            tol) -> list[Violation]:
    """One Violation per violated constraint (its largest excess), sorted worst first.

    seg_ends: (n_seg, 2) sample indices of each segment's ends; yaw_at: (n_yaw,) sample
    index of each yaw-rate entry; obstacle_info(k) -> (number, kind, radius) at sample k.
    """
    veh = _limits(world)
    out = []
    for name in CONSTRAINTS:
        ex = np.asarray(excess.get(name, ()), float)
        if ex.size == 0 or not ex.max() > tol:
            continue
        i = int(np.argmax(ex))
        amount = float(ex[i])
        extra = None
        if name in _SEGMENT:
            a, b = (int(k) for k in seg_ends[i])
            p = 0.5 * (xyz[a] + xyz[b])
            tt = 0.5 * (t[a] + t[b])
            k = a
        elif name == "yaw_rate":
            k = int(yaw_at[i])
            p, tt = xyz[k], t[k]
        else:
            k = i
            p, tt = xyz[k], t[k]
        if name == "obstacle":
            extra = obstacle_info(k)
        if name == "depth" and getattr(world, "seafloor", None) is not None:
            extra = float(world.seafloor.at(np.asarray(p[:2], float)))  # the seafloor's limit
        value = values.get(name)
        value = float(value[i]) if value is not None else amount
        obst = extra[0] if name == "obstacle" and extra is not None else None
        out.append(Violation(constraint=name, x=float(p[0]), y=float(p[1]), z=float(p[2]),
                             t=float(tt), amount=amount, unit=_UNITS[name],
                             detail=_detail(name, amount, value, veh, extra), index=i,
                             obstacle=obst))
    out.sort(key=lambda v: _rank(v, veh))
    return out


def _kind(world, j) -> str:
    obs = world.obstacles
    return "static" if bool(obs.is_static[j]) else "moving"


def violations(evaluation, world=None, *, tol: float = TOLERANCE) -> list[Violation]:
    """Every violated constraint of a path, one :class:`Violation` each (its worst
    excess), worst first (collisions, then flyability and depth, then kinematic limits
    relative to their limit).

    Args:
        evaluation: an ``engine.evaluate.PathEvaluation`` (any stride) or a
            :class:`RouteCheck`.
        world: the world it was judged in (for the limits and obstacle radii in the
            words); optional.
        tol: excesses at or below this are not violations (:data:`TOLERANCE`).
    """
    if isinstance(evaluation, RouteCheck):
        return list(evaluation.violations) if tol == evaluation.tol else \
            evaluation._find(tol)
    ev = evaluation
    xyz, t = np.asarray(ev.xyz), np.asarray(ev.t)
    m = int(getattr(ev, "stride", 1))
    n_seg = len(ev.dt)
    seg_ends = np.stack([np.arange(n_seg) * m, (np.arange(n_seg) + 1) * m], axis=1)
    yaw_at = np.arange(1, len(ev.yaw_rate) + 1)
    veh = _limits(world)
    values = {"surge": ev.u, "sway": ev.v, "pitch": ev.theta, "yaw_rate": ev.yaw_rate,
              "depth": xyz[:, 2]}
    if veh is not None:
        values["land"] = veh.safety_distance_m - np.asarray(ev.excess["land"])
    oe = np.asarray(ev.obstacle_excess)

    def info(k):
        if oe.ndim != 2 or oe.shape[1] == 0:
            return (None, "an", float("nan"))
        j = int(np.argmax(oe[k]))
        radius = float("nan")
        kind = "an"
        if world is not None and world.obstacles is not None and world.obstacles.n_obs:
            radius = float(world.obstacles.at(t[k])[1][j])
            kind = _kind(world, j)
        return (j + 1, kind, radius)

    return _locate(xyz, t, ev.excess, values, seg_ends, yaw_at, world, info, tol)


def worst_violation(evaluation, world=None, *, tol: float = TOLERANCE) -> Violation | None:
    """The worst violation of a path (:func:`violations`), or None if it has none."""
    found = violations(evaluation, world, tol=tol)
    return found[0] if found else None


# --- judging a waypoint sequence as flown -------------------------------------------------
def check_step_m(world) -> float:
    """The land/obstacle sampling step of :func:`judge_route`: :data:`CHECK_STEP_M`, or
    the safety distance where that is smaller."""
    return float(min(CHECK_STEP_M, max(world.vehicle.safety_distance_m, 0.05)))


def _densify_legs(wp: np.ndarray, step: float):
    """``engine.evaluate.densify(wp, step)`` and, for every dense sample, the leg (index of
    the waypoint that starts it; the last sample belongs to the last leg), and the dense
    index of every waypoint."""
    dense = densify(wp, step)
    L = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    n = np.maximum(1, np.ceil(L / step - 1e-12).astype(np.int64))  # as densify does
    if int(n.sum()) + 1 != len(dense):  # pragma: no cover - densify changed its rule
        raise RuntimeError("engine.evaluate.densify no longer splits legs as expected")
    leg = np.append(np.repeat(np.arange(len(L)), n), len(L) - 1)
    at = np.concatenate([[0], np.cumsum(n)])
    return dense, leg, at


def obstacle_gaps(obstacles, xyz, t, *, chunk_entries: int = 2_000_000):
    """Distance from every sample to the nearest obstacle edge at its time of passage.

    Returns (gap (N,), which (N,)): the smallest ``|p - c_j(t)| - R_j(t)`` over the
    obstacles j (inf, -1 without obstacles) and that obstacle's index. The samples are
    taken in chunks so that memory stays below ``chunk_entries`` sample-obstacle pairs
    (``evaluate_path`` holds them all at once).
    """
    xyz = np.asarray(xyz, float)
    t = np.asarray(t, float)
    n = len(t)
    gap = np.full(n, np.inf)
    which = np.full(n, -1, np.int64)
    if obstacles is None or obstacles.n_obs == 0 or n == 0:
        return gap, which
    step = max(1, int(chunk_entries // max(obstacles.n_obs, 1)))
    for a in range(0, n, step):
        b = min(n, a + step)
        c, r = obstacles.at(t[a:b])
        d = np.hypot(xyz[a:b, None, 0] - c[..., 0], xyz[a:b, None, 1] - c[..., 1]) - r
        j = np.argmin(d, axis=1)
        gap[a:b] = d[np.arange(b - a), j]
        which[a:b] = j
    return gap, which


@dataclass(frozen=True, eq=False)
class RouteCheck:
    """A waypoint sequence judged as flown (:func:`judge_route`). K waypoints, M samples.

    Attributes:
        waypoints: (K, 3) the waypoints judged.
        t_waypoints: (K,) time of passage at each waypoint (s).
        xyz: (M, 3) the legs densified to ``step_m``; t: (M,) times of passage.
        leg: (M,) the leg of each sample (k: from waypoint k to k + 1).
        seg_leg: (M - 1,) the leg of each dense segment.
        land_gap: (M,) clearance - safety distance (m; < 0 is a violation).
        obstacle_gap: (M,) distance to the nearest obstacle edge at that time (m; inf
            without obstacles), obstacle_index: (M,) that obstacle (0-based, -1: none).
        excess: per constraint: depth, land, obstacle (M,); surge, sway, pitch, current
            (M - 1,); yaw_rate (K,) at the waypoints (0 at the ends).
        yaw_rate: (K,) yaw rate at the waypoints (rad/s), judged on legs densified to
            ``yaw_step_m``.
        kinematics: the ``engine.evaluate.PathEvaluation`` of the dense legs (obstacles
            left out there: they are judged here, in chunks).
        time_s, length_m: travel time and 3-D length.
        violations: one :class:`Violation` per violated constraint, worst first.
        step_m, yaw_step_m, tol: how it was judged.
    """

    waypoints: np.ndarray
    t_waypoints: np.ndarray
    xyz: np.ndarray
    t: np.ndarray
    leg: np.ndarray
    seg_leg: np.ndarray
    land_gap: np.ndarray
    obstacle_gap: np.ndarray
    obstacle_index: np.ndarray
    excess: dict
    yaw_rate: np.ndarray
    kinematics: object
    time_s: float
    length_m: float
    step_m: float
    yaw_step_m: float
    tol: float
    world: object = field(repr=False, default=None)
    violations: tuple = ()

    @property
    def feasible(self) -> bool:
        return not self.violations

    @property
    def worst(self) -> Violation | None:
        return self.violations[0] if self.violations else None

    @property
    def min_land_gap_m(self) -> float:
        return float(self.land_gap.min())

    @property
    def min_obstacle_gap_m(self) -> float:
        return float(self.obstacle_gap.min()) if self.obstacle_gap.size else float("inf")

    def _find(self, tol: float) -> list[Violation]:
        ev = self.kinematics
        n_seg = len(self.seg_leg)
        seg_ends = np.stack([np.arange(n_seg), np.arange(n_seg) + 1], axis=1)
        # the yaw rate lives at the waypoints: place it at their dense samples
        at = np.searchsorted(self.leg, np.arange(len(self.waypoints)), side="left")
        at[-1] = len(self.xyz) - 1
        values = {"surge": ev.u, "sway": ev.v, "pitch": ev.theta, "yaw_rate": self.yaw_rate,
                  "depth": self.xyz[:, 2],
                  "land": self.land_gap + self.world.vehicle.safety_distance_m}
        obs = self.world.obstacles

        def info(k):
            j = int(self.obstacle_index[k])
            radius = float(obs.at(self.t[k])[1][j])
            return (j + 1, _kind(self.world, j), radius)

        return _locate(self.xyz, self.t, self.excess, values, seg_ends, at, self.world,
                       info, tol)

    def summary(self) -> dict:
        """Plain numbers for path.json."""
        w = self.worst
        return {"feasible": self.feasible, "step_m": self.step_m,
                "yaw_step_m": self.yaw_step_m, "tolerance": self.tol,
                "min_land_clearance_m": float(self.land_gap.min()
                                              + self.world.vehicle.safety_distance_m),
                "min_obstacle_gap_m": (None if not np.isfinite(self.min_obstacle_gap_m)
                                       else self.min_obstacle_gap_m),
                "violation": None if w is None else w.to_dict(),
                "violations": [v.to_dict() for v in self.violations]}


def _checked_route(wp) -> np.ndarray:
    wp = np.asarray(wp, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 3 or wp.shape[0] < 2:
        raise ValueError(f"waypoints must be a (K >= 2, 3) array, got shape {wp.shape}")
    if not np.isfinite(wp).all():
        raise ValueError("waypoints hold non-finite values")
    return wp


def judge_route(world, waypoints, *, step_m: float | None = None,
                yaw_step_m: float = YAW_STEP_M, tol: float = TOLERANCE) -> RouteCheck:
    """Judge waypoints (K, 3) as the vehicle flies them: straight legs in ``world``.

    Land and depth at every sample of the legs densified to ``step_m`` (default
    :func:`check_step_m`), obstacles there at the times of passage, surge, sway, pitch and
    flyability on every sub-segment (the current at its midpoint), all through
    ``engine.evaluate.evaluate_path``; the yaw rate at the waypoints on the legs densified
    to ``yaw_step_m``. A planned path given at its 10 m waypoints is judged at the same
    yaw step as the mission's final check, and more finely for everything else.
    """
    from engine.obstacles import ObstacleTracks

    wp = _checked_route(waypoints).copy()  # its own: a caller's later edit is not the check's
    step = check_step_m(world) if step_m is None else float(step_m)
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step_m must be > 0, got {step_m}")
    bare = replace(world, obstacles=ObstacleTracks.empty())
    dense, leg, at = _densify_legs(wp, step)
    ev = evaluate_path(bare, dense)
    t = np.asarray(ev.t)
    veh = world.vehicle
    land_gap = world.grid.clearance_at(dense[:, :2]) - veh.safety_distance_m
    gap, which = obstacle_gaps(world.obstacles, dense, t)
    # the yaw rate at the waypoints, on the legs at the waypoint spacing
    ydense, _, yat = _densify_legs(wp, yaw_step_m)
    yaw = np.zeros(len(wp))
    if len(ydense) > 2:
        ev_y = evaluate_path(bare, ydense)
        # yaw_rate[i] belongs to dense vertex i + 1; interior waypoints sit at yat[1:-1]
        yaw[1:-1] = np.asarray(ev_y.yaw_rate)[yat[1:-1] - 1]
    excess = dict(ev.excess)
    excess["land"] = np.maximum(0.0, -land_gap)
    excess["obstacle"] = np.maximum(0.0, -gap) if np.isfinite(gap).any() else np.zeros(len(t))
    excess["yaw_rate"] = np.maximum(0.0, np.abs(yaw) - veh.yaw_rate_max_rad_s)
    excess = {k: excess[k] for k in CONSTRAINTS}
    chk = RouteCheck(
        waypoints=wp, t_waypoints=t[at], xyz=dense, t=t, leg=leg,
        seg_leg=leg[:-1].copy(), land_gap=land_gap, obstacle_gap=gap, obstacle_index=which,
        excess=excess, yaw_rate=yaw, kinematics=ev, time_s=float(t[-1]),
        length_m=float(ev.length_m), step_m=step, yaw_step_m=float(yaw_step_m), tol=tol,
        world=world)
    return replace(chk, violations=tuple(chk._find(tol)))


# --- start and goals ------------------------------------------------------------------------
def _fmt(p) -> str:
    return str([round(float(v), 3) for v in p])  # mm: a position placed from lat/lon is long


def check_endpoints(world, start, goals, *, labels=None, error=InputError):
    """The one rule for a start and its goals; returns (start (3,), [goal (3,), ...]).

    Each point must be three finite numbers, on the chart, in a water cell, at least the
    vehicle's safety distance from land (the chart's clearance field), within the depth
    limits; the start outside every obstacle at t = 0, each goal outside every static
    obstacle (always there; a moving one may leave); no goal within
    :data:`START_GOAL_MIN_M` of the start.

    Args:
        world: anything with ``grid``, ``vehicle`` and ``obstacles`` (an
            ``engine.world.World``; ``obstacles`` may be None: not checked).
        start: (3,) the start; goals: a sequence of (3,) goals.
        labels: (start label, [goal labels]) to name them in messages (default "start",
            and "goal" for one goal, "goal N" for several), e.g.
            ("scenario.json: start", ["scenario.json: goal"]).
        error: the exception class raised (an InputError).
    """
    goals = list(goals)
    if labels is None:
        labels = ("start", ["goal"] if len(goals) == 1
                  else [f"goal {i + 1}" for i in range(len(goals))])
    s_label, g_labels = labels
    s = _endpoint(world, s_label, start, "start", error)
    out = []
    for g, label in zip(goals, g_labels):
        p = _endpoint(world, label, g, "goal", error)
        d = float(np.linalg.norm(p - s))
        if d < START_GOAL_MIN_M:
            raise error(f"{label} {_fmt(p)} is at the start {_fmt(s)} ({d:.2f} m apart): "
                        f"nothing to plan; give a goal at least {START_GOAL_MIN_M:g} m away")
        out.append(p)
    return s, out


def _endpoint(world, label, p, role, error) -> np.ndarray:
    grid, veh = world.grid, world.vehicle
    try:
        p = np.asarray(p, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise error(f"{label} must be three numbers x, y, z, got {p!r}") from None
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise error(f"{label} must be three finite numbers x, y, z, got {p.tolist()}")
    shown = _fmt(p)
    xm, ym = grid.extent_m
    if not (0.0 <= p[0] <= xm and 0.0 <= p[1] <= ym):
        axis, lim = ("x", xm) if not 0.0 <= p[0] <= xm else ("y", ym)
        raise error(f"{label} {shown} is off the chart ({axis} must be in [0, {lim:g}])")
    if not bool(grid.is_free(p[:2])):
        H, W = grid.shape
        r, c = (int(v) for v in grid.xy_to_rc(p[:2]))
        r, c = min(max(r, 0), H - 1), min(max(c, 0), W - 1)
        raise error(f"{label} {shown} is on land (pixel row {r}, col {c})")
    clr = float(grid.clearance_at(p[:2]))
    sd = float(veh.safety_distance_m)
    if clr < sd - TOLERANCE:
        raise error(f"{label} {shown} is {max(clr, 0.0):.1f} m from land, inside the "
                    f"vehicle's {sd:g} m safety distance (vehicle.safety_distance): move it "
                    f"into open water")
    if not veh.depth_min_m <= p[2] <= veh.depth_max_m:
        raise error(f"{label} {shown} has depth z = {p[2]:g}, outside the vehicle's limits "
                    f"[{veh.depth_min_m:g}, {veh.depth_max_m:g}]")
    obs = getattr(world, "obstacles", None)
    if obs is not None and obs.n_obs:
        c, r = obs.at(0.0)
        d = np.hypot(c[:, 0] - p[0], c[:, 1] - p[1])
        inside = d < r
        if role == "goal":
            inside &= np.asarray(obs.is_static, bool)
        if inside.any():
            j = int(np.argmax(np.where(inside, r - d, -np.inf)))
            kind = "static" if obs.is_static[j] else "moving"
            when = "" if obs.is_static[j] else " at t = 0"
            raise error(f"{label} {shown} is inside {kind} obstacle {j + 1}{when} (centre "
                        f"[{c[j, 0]:g}, {c[j, 1]:g}], collision radius {r[j]:.1f} m; the "
                        f"{role} is {d[j]:.1f} m from its centre)")
    return p


# --- thinning that keeps the checks ----------------------------------------------------------
def douglas_peucker(xyz, tolerance_m: float = 3.0, max_points: int | None = 60) -> np.ndarray:
    """Indices of a Douglas-Peucker thinning of a 3-D polyline (ends kept).

    The tolerance doubles until at most ``max_points`` remain (None: no cap).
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
            k, dist = _farthest(xyz, a, b)
            if dist > tol:
                keep[k] = True
                stack += [(a, k), (k, b)]
        idx = np.flatnonzero(keep)
        if max_points is None or len(idx) <= max_points:
            return idx
        tol *= 2.0


def _farthest(xyz, a: int, b: int) -> tuple[int, float]:
    """The vertex strictly between a and b farthest from the chord a-b, and its distance."""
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
    return a + 1 + k, float(dist[k])


@dataclass(frozen=True, eq=False)
class CheckedWaypoints:
    """Thinned waypoints that passed :func:`judge_route` with a margin.

    Attributes:
        xyz: (K, 3) the waypoints as the export writes them (after its round trip).
        t: (K,) time of passage at each, flying the straight legs (s).
        index: (K,) index of each in the dense path given.
        planned_t: (K,) the dense path's own times there (the ``t`` given), or None.
        check: the :class:`RouteCheck` of the legs (true world).
        margin_m: the margin kept by every thinned leg.
        rounds: how many re-judging rounds it took.
        full_path: True when no thinning passed and every planned vertex is kept.
    """

    xyz: np.ndarray
    t: np.ndarray
    index: np.ndarray
    planned_t: np.ndarray | None
    check: RouteCheck
    margin_m: float
    rounds: int
    full_path: bool = False

    def summary(self) -> dict:
        chk = self.check
        shortcut = np.diff(self.index) > 1
        sel = shortcut[chk.leg]
        land = chk.land_gap[sel]
        obs = chk.obstacle_gap[sel]
        return {
            "waypoints": int(len(self.xyz)), "margin_m": self.margin_m,
            "rounds": self.rounds, "full_path": self.full_path,
            "travel_time_s": float(self.t[-1]),
            "min_land_clearance_m": float(chk.land_gap.min()
                                          + chk.world.vehicle.safety_distance_m),
            "min_obstacle_gap_m": (None if not np.isfinite(chk.min_obstacle_gap_m)
                                   else chk.min_obstacle_gap_m),
            "thinned_legs_min_land_gap_m": float(land.min()) if land.size else None,
            "thinned_legs_min_obstacle_gap_m": (float(obs.min()) if obs.size
                                                and np.isfinite(obs).any() else None),
            "max_time_shift_s": (None if self.planned_t is None else
                                 float(np.abs(self.t - self.planned_t).max())),
        }


def checked_waypoints(world, xyz, t=None, *, tolerance_m: float = 3.0,
                      target_points: int | None = 60, margin_m: float = EXPORT_MARGIN_M,
                      roundtrip=None, max_points: int | None = None,
                      planned: RouteCheck | None = None,
                      thinned=None) -> CheckedWaypoints:
    """Thinned waypoints of a dense path that are safe to hand to a vehicle.

    Every export of waypoints goes through this (QGroundControl, and the other formats).

    Args:
        world: the ``engine.world.World`` the path was planned in.
        xyz: (N, 3) the planned path, dense (vertices <= 10 m apart: ``GoalResult.xyz``),
            feasible at :func:`judge_route` (the final check).
        t: (N,) its times of passage (``GoalResult.t``), for ``planned_t``; optional.
        tolerance_m: Douglas-Peucker tolerance to start from (doubled until at most
            ``target_points`` remain; None: no target).
        margin_m: a thinned leg (one that skips planned vertices) must keep the safety
            distance + margin from land and radius + margin from every obstacle at the
            times of passage -- or, where the planned path itself runs closer than that
            over the stretch the leg replaces, no closer than the planned path does there
            (less :data:`ROUNDTRIP_SLACK_M`): thinning never brings the route nearer to a
            hazard than margin or plan. Legs between consecutive planned vertices, and the
            waypoints themselves, need only be feasible (they are the planned path).
        roundtrip: ``f(xyz (K, 3)) -> (K, 3)``: the positions the vehicle will read back
            from the export (e.g. through rounded latitude/longitude); they are what is
            judged and returned. None: exported as they are.
        max_points: refuse (UnsafeExportError) when more than this many waypoints are
            needed; None: no cap.
        planned: the final check of ``xyz`` (``judge_route(world, xyz)``), if already
            made: used instead of judging the planned path again when it is that check
            (:func:`same_route_check`), judged again otherwise.
        thinned: the vertex indices to start from, if already made for this path
            (``douglas_peucker(xyz, tolerance_m, target_points)``: every export of a path
            starts from the same thinning); a start only -- whatever it is, legs are split
            until the route passes, and the two ends are always kept.

    Returns:
        :class:`CheckedWaypoints`: the waypoints with their times of passage on the
        straight legs (moving obstacles are judged at these times, not the planned ones).

    The thinned legs are judged (:func:`judge_route`) as a whole route at the times of
    passage along them; every leg with a violation, a gap below what it must keep, or a
    corner cut
    (``a tan(turn / 4)``, ``a`` half the yaw step) above the margin is split at the planned
    vertex farthest from it, and the route judged again, until none fails. If a leg between
    two consecutive planned vertices fails (time shifted by the shortcuts before it), every
    planned vertex is kept and judged once more; if that fails too the export is refused.

    Raises:
        UnsafeExportError: no thinning, not even the planned path itself, passes.
    """
    xyz = _checked_route(xyz)
    n = len(xyz)
    if t is not None:
        t = np.asarray(t, float).reshape(-1)
        if t.shape != (n,):
            raise ValueError(f"t must have shape ({n},), got {t.shape}")
    if not (np.isfinite(margin_m) and margin_m >= 0):
        raise ValueError(f"margin_m must be >= 0, got {margin_m}")
    if not same_route_check(planned, world, xyz):
        planned = judge_route(world, xyz)
    if not planned.feasible:
        raise UnsafeExportError("the planned path itself fails the check: "
                                + planned.worst.describe(), planned.worst)
    # per planned leg i (vertex i to i + 1): its smallest gap to land and to obstacles
    starts = np.searchsorted(planned.leg, np.arange(n - 1), side="left")
    floor = {"land": np.minimum.reduceat(planned.land_gap, starts),
             "obstacle": np.minimum.reduceat(planned.obstacle_gap, starts)}
    keep = np.zeros(n, bool)
    keep[douglas_peucker(xyz, tolerance_m, target_points) if thinned is None
         else np.asarray(thinned, dtype=int)] = True
    keep[[0, -1]] = True
    full = False
    rounds = 0
    while True:
        rounds += 1
        idx = np.flatnonzero(keep)
        wp = xyz[idx] if roundtrip is None else _checked_route(roundtrip(xyz[idx]))
        chk = judge_route(world, wp)
        split, fatal = _failing_legs(chk, idx, margin_m, floor)
        if not split and not fatal:
            break
        if fatal:
            if full:
                w = chk.worst
                raise UnsafeExportError(
                    "the exported waypoints fail the check even with every planned vertex "
                    "kept: " + (w.describe() if w is not None else "see the report"), w)
            keep[:] = True
            full = True
            continue
        for leg, place in split.items():
            a, b = int(idx[leg]), int(idx[leg + 1])
            k, dist = _farthest(xyz, a, b)
            if place is not None and dist < 0.5 * max(margin_m, 0.1):
                # a (nearly) straight leg: split it next to where it fails
                k = a + 1 + int(np.argmin(np.linalg.norm(xyz[a + 1:b] - place, axis=1)))
            keep[k] = True
    if max_points is not None and len(idx) > max_points:
        raise UnsafeExportError(f"the export needs {len(idx)} waypoints to stay clear "
                                f"(at most {max_points})")
    return CheckedWaypoints(xyz=wp, t=chk.t_waypoints, index=idx,
                            planned_t=None if t is None else t[idx], check=chk,
                            margin_m=float(margin_m), rounds=rounds, full_path=full)


def same_route_check(chk, world, xyz) -> bool:
    """Whether ``chk`` is ``judge_route(world, xyz)`` with its defaults: a
    :class:`RouteCheck` of these very waypoints (bit for bit) in this world, at
    :func:`check_step_m`, :data:`YAW_STEP_M` and :data:`TOLERANCE` (judge_route is
    deterministic, so judging again would give the same check)."""
    return (isinstance(chk, RouteCheck) and chk.world is world
            and chk.step_m == check_step_m(world) and chk.yaw_step_m == float(YAW_STEP_M)
            and chk.tol == TOLERANCE and chk.waypoints.shape == np.shape(xyz)
            and np.array_equal(chk.waypoints, xyz))


def _failing_legs(chk: RouteCheck, idx: np.ndarray, margin: float, floor: dict):
    """Legs to split, each with the place it fails (None: a turn at its ends; split it
    at the planned vertex farthest from it), and whether a leg that cannot be split fails.
    """
    tol = chk.tol
    splittable = np.diff(idx) > 1
    n_legs = len(idx) - 1
    bad = np.zeros(n_legs, bool)
    where: dict = {}
    # sample-wise: land and obstacles, depth. A thinned leg from planned vertex a to b
    # must keep min(margin, the planned path's own smallest gap from a to b) (less
    # ROUNDTRIP_SLACK_M for the export's rounding); the waypoints themselves and legs
    # between consecutive planned vertices must not be violated.
    at = np.searchsorted(chk.leg, np.arange(1, n_legs + 1), side="left")
    on_wp = np.zeros(len(chk.leg), bool)
    on_wp[at[:-1]] = True
    on_wp[[0, -1]] = True
    deficit = np.maximum(-tol - chk.land_gap, -tol - chk.obstacle_gap)
    for name, gap in (("land", chk.land_gap), ("obstacle", chk.obstacle_gap)):
        need = np.array([min(margin, float(floor[name][idx[k]:idx[k + 1]].min()))
                         - ROUNDTRIP_SLACK_M if splittable[k] else -tol
                         for k in range(n_legs)])
        d = np.where(on_wp, -np.inf, need[chk.leg] - gap)
        deficit = np.maximum(deficit, d)
    deficit = np.where(chk.excess["depth"] > tol, np.inf, deficit)  # > 0: fails
    for k in np.flatnonzero(deficit > 0):
        legs = {int(chk.leg[k])}
        if on_wp[k] and 0 < k < len(chk.leg) - 1:
            legs.add(int(chk.leg[k]) - 1)  # a waypoint lies on the legs either side
        for leg in legs:
            bad[leg] = True
            if leg not in where or deficit[k] > where[leg][0]:
                where[leg] = (deficit[k], chk.xyz[k])
    # segment-wise kinematics: at the sub-segment's midpoint
    for name in _SEGMENT:
        for i in np.flatnonzero(chk.excess[name] > tol):
            leg = int(chk.seg_leg[i])
            bad[leg] = True
            where.setdefault(leg, (0.0, 0.5 * (chk.xyz[i] + chk.xyz[i + 1])))
    # the turn at each interior waypoint: yaw rate and corner cut
    wp = chk.waypoints
    turned = set()
    if n_legs >= 2:
        d = np.diff(wp[:, :2], axis=0)
        head = np.arctan2(d[:, 1], d[:, 0])
        turn = np.abs((np.diff(head) + np.pi) % (2 * np.pi) - np.pi)
        L = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        sub = L / np.maximum(1, np.ceil(L / chk.yaw_step_m - 1e-12))
        a = 0.5 * np.maximum(sub[:-1], sub[1:])
        cut = a * np.tan(turn / 4.0)
        corner = (chk.excess["yaw_rate"][1:-1] > tol) | (
            (cut > margin) & (splittable[:-1] | splittable[1:]))
        for j in np.flatnonzero(corner):  # waypoint j + 1 joins legs j and j + 1
            bad[j] = bad[j + 1] = True
            turned |= {int(j), int(j) + 1}
    fatal = bool(np.any(bad & ~splittable))
    # a leg that cannot be split only matters if it is truly violated (not just inside
    # the margin): re-test those against the true limits
    if fatal:
        fatal = _unsplittable_violated(chk, bad & ~splittable)
    split = {int(k): (None if k in turned or k not in where else where[k][1])
             for k in np.flatnonzero(bad & splittable)}
    return split, fatal


def _unsplittable_violated(chk: RouteCheck, legs: np.ndarray) -> bool:
    tol = chk.tol
    for name in ("land", "obstacle", "depth"):
        if np.any(legs[chk.leg] & (chk.excess[name] > tol)):
            return True
    for name in _SEGMENT:
        if np.any(legs[chk.seg_leg] & (chk.excess[name] > tol)):
            return True
    yaw_bad = chk.excess["yaw_rate"][1:-1] > tol
    both = legs[:-1] & legs[1:]
    return bool(np.any(yaw_bad & both))
