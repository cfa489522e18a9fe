"""The closed-loop sections of a scenario: "uncertainty", "sensor", "replan", "simulation".

They sit at the top level of a scenario file beside the planning keys (docs/scenario.md)
and are documented with their defaults in docs/closed_loop.md. :func:`split_scenario`
takes them out of the raw dict (so that ``engine.scenario.parse_scenario``, which refuses
unknown top-level keys, sees only its own) and :func:`parse_closed_loop` validates them;
every error is an ``engine.scenario.ScenarioError`` of one line naming the field, e.g.
``crossing.json: sensor.range_m must be a positive number, got -3``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from engine.scenario import ScenarioError, _Checker

SECTIONS = ("uncertainty", "sensor", "replan", "simulation")
"""Top-level scenario keys read here (and stripped before the planning parser)."""


@dataclass(frozen=True)
class Uncertainty:
    """How the true world differs from the forecast (drawn per trial from its seed).

    Current: true = forecast x (1 + n(x, y)) + bias, per component; n_u, n_v are
    independent, zero-mean Gaussian fields of standard deviation ``current_noise`` and
    Gaussian correlation exp(-r^2 / (2 l^2)), l = ``current_correlation_m``; the bias is
    ``current_bias_mps`` + N(0, ``current_bias_sigma_mps``^2) per component.
    Static obstacles: true radius ~ N(R, (``radius_sigma_scale`` sigma)^2), clipped at 0.
    Moving obstacles: true own velocity = velocity + N(0, ``velocity_sigma_mps``^2) per
    component; true growth = nominal growth x max(0, 1 + N(0, ``growth_sigma``^2)); true
    radius at t = 0 ~ N(R, ``moving_radius_sigma_m``^2). Every obstacle's true centre at
    t = 0 ~ N(nominal, ``position_sigma_m``^2) per axis.
    """

    current_noise: float = 0.2
    current_correlation_m: float = 500.0
    current_bias_mps: tuple = (0.0, 0.0)
    current_bias_sigma_mps: float = 0.05
    radius_sigma_scale: float = 1.0
    velocity_sigma_mps: float = 0.1
    growth_sigma: float = 0.5
    moving_radius_sigma_m: float = 0.0
    position_sigma_m: float = 0.0


@dataclass(frozen=True)
class Sensor:
    """Obstacle sensing: every ``period_s`` each obstacle whose true edge is within
    ``range_m`` of the vehicle is observed, centre + N(0, ``position_sigma_m``^2) per axis
    and radius + N(0, ``radius_sigma_m``^2); a constant-velocity Kalman filter per
    obstacle (white acceleration of ``accel_sigma_mps2``) tracks it."""

    range_m: float = 300.0
    period_s: float = 2.0
    position_sigma_m: float = 3.0
    radius_sigma_m: float = 2.0
    accel_sigma_mps2: float = 0.01


@dataclass(frozen=True)
class Replan:
    """When and how the vehicle replans (docs/closed_loop.md, "Replanning").

    Triggers: every ``every_s`` seconds, when the cross-track error exceeds
    ``on_deviation_m``, and (``on_new_obstacle``) when an obstacle is observed for the
    first time; never twice within ``min_interval_s``, nor within ``stop_within_m`` of the
    goal. Search: ``population`` x ``iterations`` DE warm-started from the remaining
    plan's control points: the initial population is them and copies perturbed by
    N(0, ``spread_m``^2) horizontally (a tenth of it in depth); ``refine``: also run the CasADi
    refinement on each replanned path (slow: it rebuilds its program per replan).
    ``enabled`` False: open loop only (fly the mission plan).
    """

    enabled: bool = True
    every_s: float = 60.0
    on_deviation_m: float = 25.0
    on_new_obstacle: bool = True
    min_interval_s: float = 10.0
    stop_within_m: float = 100.0
    population: int = 16
    iterations: int = 30
    spread_m: float = 30.0
    refine: bool = False


@dataclass(frozen=True)
class Simulation:
    """The vehicle in the loop (docs/closed_loop.md, "Vehicle and guidance").

    ``dt_s``: fixed integration step (also the step at which collisions are judged);
    ``lookahead_m``: line-of-sight lookahead distance; ``heading_gain`` (1/s) and
    ``depth_gain`` (1/s): proportional heading and depth loops, saturated at the
    vehicle's yaw-rate and pitch limits; ``pitch_rate_max_deg_s``: pitch slew limit;
    ``arrival_radius_m``: arrival is being within this horizontal distance of the goal;
    ``time_limit_factor``: a trial ends unarrived after this many times the mission
    plan's travel time; ``goal``: which of the scenario's goals (1-based) is flown;
    ``record_every_s``: trajectory sampling kept for the report.
    """

    dt_s: float = 0.5
    lookahead_m: float = 30.0
    heading_gain: float = 1.0
    depth_gain: float = 0.1
    pitch_rate_max_deg_s: float = 5.0
    arrival_radius_m: float = 10.0
    time_limit_factor: float = 3.0
    goal: int = 1
    record_every_s: float = 5.0


@dataclass(frozen=True)
class ClosedLoopConfig:
    """The four closed-loop sections, validated."""

    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    sensor: Sensor = field(default_factory=Sensor)
    replan: Replan = field(default_factory=Replan)
    simulation: Simulation = field(default_factory=Simulation)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["uncertainty"]["current_bias_mps"] = list(self.uncertainty.current_bias_mps)
        return out


def split_scenario(data: dict) -> tuple[dict, dict]:
    """(planning keys, closed-loop sections) of a raw scenario dict; neither is changed."""
    if not isinstance(data, dict):
        raise ScenarioError(f"a scenario must be an object, got {type(data).__name__}")
    plan = {k: v for k, v in data.items() if k not in SECTIONS}
    closed = {k: data[k] for k in SECTIONS if k in data}
    return plan, closed


_NONNEG = "nonneg"
_POS = "positive"
_RULES = {
    "uncertainty": {
        "current_noise": _NONNEG, "current_correlation_m": _POS,
        "current_bias_mps": "vector2", "current_bias_sigma_mps": _NONNEG,
        "radius_sigma_scale": _NONNEG, "velocity_sigma_mps": _NONNEG,
        "growth_sigma": _NONNEG, "moving_radius_sigma_m": _NONNEG,
        "position_sigma_m": _NONNEG,
    },
    "sensor": {
        "range_m": _NONNEG, "period_s": _POS, "position_sigma_m": _NONNEG,
        "radius_sigma_m": _NONNEG, "accel_sigma_mps2": _NONNEG,
    },
    "replan": {
        "enabled": "bool", "every_s": _POS, "on_deviation_m": _POS,
        "on_new_obstacle": "bool", "min_interval_s": _NONNEG, "stop_within_m": _NONNEG,
        "population": ("int", 4), "iterations": ("int", 1), "spread_m": _NONNEG,
        "refine": "bool",
    },
    "simulation": {
        "dt_s": _POS, "lookahead_m": _POS, "heading_gain": _POS, "depth_gain": _POS,
        "pitch_rate_max_deg_s": _POS, "arrival_radius_m": _POS,
        "time_limit_factor": ("number", 1.0), "goal": ("int", 1), "record_every_s": _POS,
    },
}
_CLASSES = {"uncertainty": Uncertainty, "sensor": Sensor, "replan": Replan,
            "simulation": Simulation}


def parse_closed_loop(sections: dict, source: str = "<dict>") -> ClosedLoopConfig:
    """Validate the closed-loop sections (a dict with any of :data:`SECTIONS`; absent
    sections and keys take the defaults of docs/closed_loop.md).

    ``"replan": false`` is short for ``{"enabled": false}`` (open loop).

    Raises:
        ScenarioError: an unknown key, a wrong type or a value out of range, named.
    """
    ck = _Checker(source)
    parts = {}
    for name in SECTIONS:
        raw = sections.get(name, {})
        if name == "replan" and isinstance(raw, bool):
            raw = {"enabled": raw}
        rules = _RULES[name]
        ck.table(raw, name, tuple(rules))
        kw = {}
        for key, val in raw.items():
            path = f"{name}.{key}"
            rule = rules[key]
            if rule == _NONNEG:
                kw[key] = ck.number(val, path, nonneg=True)
            elif rule == _POS:
                kw[key] = ck.number(val, path, positive=True)
            elif rule == "bool":
                kw[key] = ck.boolean(val, path)
            elif rule == "vector2":
                kw[key] = ck.vector(val, path, 2)
            elif rule[0] == "int":
                kw[key] = ck.integer(val, path, lo=rule[1])
            else:  # ("number", lo)
                kw[key] = ck.number(val, path, lo=rule[1])
        parts[name] = _CLASSES[name](**kw)
    return ClosedLoopConfig(**parts)
