"""The world a path is judged in: chart, current, obstacles, vehicle and penalty weights.

One :class:`World` is shared by the reference planner, the DE fitness, the refinement and
the reports, so that they all judge a path by the same model (see docs/model.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from engine.constraints import PenaltyWeights  # noqa: F401 - re-exported: the weights live with the world
from maps.grid import OccupancyGrid


@dataclass(frozen=True)
class Vehicle:
    """Vehicle speed and limits. Units in the names; angles in radians.

    Defaults: the paper's 3 m/s water-referenced speed; the limits are those of a typical
    survey AUV and are documented in the README's scenario section.
    """

    speed_mps: float = 3.0  # water-referenced speed V, > 0
    surge_min_mps: float = 0.0  # u >= this (no flying backwards through the water)
    surge_max_mps: float = 3.0  # u <= this
    sway_max_mps: float = 1.5  # |v| <= this (how hard the vehicle may crab)
    pitch_max_rad: float = 0.349  # |theta| <= this (20 deg)
    yaw_rate_max_rad_s: float = 0.175  # |psi_dot| <= this (10 deg/s)
    depth_min_m: float = 1.0  # z >= this
    depth_max_m: float = 100.0  # z <= this
    safety_distance_m: float = 10.0  # clearance from land >= this
    bottom_clearance_m: float = 5.0  # z <= seafloor - this, where a bathymetry is given


@dataclass(frozen=True, eq=False)
class World:
    """Everything a path is judged against.

    Attributes:
        grid: the chart's occupancy grid and clearance field.
        current: the sampled current field (engine.current.CurrentField).
        obstacles: obstacle tracks in time (engine.obstacles.ObstacleTracks).
        vehicle: speed and limits.
        weights: penalty weights of the cost.
        forecast: what path.json records about a current read from a forecast file
            (``ocean.Forecast.metadata()`` + the scenario's "depth"), or None.
        depart: the departure time (UTC ISO string), or None when unknown; the current's
            and the obstacles' times are seconds from it.
        seafloor: the deepest allowed depth at every point (``engine.seafloor.
            DepthLimitField``: min(depth_max, seafloor - bottom clearance), conservative)
            from a bathymetry file, or None: then ``vehicle.depth_max_m`` everywhere.
    """

    grid: OccupancyGrid
    current: "object"  # engine.current.CurrentField
    obstacles: "object"  # engine.obstacles.ObstacleTracks
    vehicle: Vehicle = field(default_factory=Vehicle)
    weights: PenaltyWeights = field(default_factory=PenaltyWeights)
    forecast: dict | None = None
    depart: str | None = None
    seafloor: "object" = None  # engine.seafloor.DepthLimitField or None


@dataclass(frozen=True)
class PlannerSettings:
    """The search's settings (the scenario's "planner" section); paper Section 4 defaults."""

    population: int = 100  # nPop, >= 4
    iterations: int = 200  # Iter_max, >= 1
    control_points: int = 5  # free B-spline control points between start and goal, >= 1
    F: tuple = (0.2, 0.8)  # scale factor drawn uniformly in [F[0], F[1]] (Eq. 7)
    CR: float = 0.2  # crossover rate, in [0, 1] (Eq. 9)
    seed: int = 0  # seeds the search's numpy.random.Generator
    spline_order: int = 4  # K: 4 = cubic
    static_radius_mode: str = "fixed"  # "fixed": radius + k sigma; "redraw": N(0, sigma) each generation
    seed_from_reference: bool = True  # start one DE member from the reference planner's path (the paper: False)
    time_stride: int = 4  # the search times each path on chords of this many sample steps (1: every sample)
    auto_control_points: bool = True  # a route seed raises control_points where the route winds
