"""The constraints of Eq. 12: one table that every backend iterates.

A row says what a constraint bounds, where along a path it is judged, which limit of the
scenario bounds it, its default penalty weight and whether it is hard. The evaluator
(``engine.evaluate``, the specification), its batched NumPy form, the Taichi kernel
(``engine.kernel``) and the refinement (``refine.nlp``) each compute one quantity per row
and apply the row's limits; adding a constraint is one row here plus one quantity per
backend (each backend checks at import that it covers the table).

Every constraint is a bound ``lower <= q <= upper`` on a quantity q, and its excess is

    excess = max(0, lower - q) + max(0, q - upper)      (non-negative, 0 when satisfied)

A limit is the name of a :class:`engine.world.Vehicle` attribute, a number, or None (no
bound on that side). Where the quantities live (docs/model.md):

* ``"sample"``: every sample (vertex) of the path, at its time of passage;
* ``"segment"``: every timed segment (a chord of ``stride`` samples in the search);
* ``"turn"``: every interior sample, between the two sample-to-sample segments around it.

:class:`PenaltyWeights` (the weights eps_k of Eq. 12, per unit of excess, plus ``hit``)
is generated from the table, one field per row in table order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, make_dataclass

import numpy as np


@dataclass(frozen=True)
class Constraint:
    """One row of the constraint table.

    Attributes:
        name: the key of ``excess``, ``max_violation`` and :class:`PenaltyWeights`.
        where: "sample", "segment" or "turn" (see the module notes).
        quantity: what is bounded, with its unit (documentation).
        lower, upper: the limits: a ``Vehicle`` attribute name, a number, or None.
        weight: default penalty weight eps_k per unit of excess.
        unit: the unit of the excess.
        hard: the refinement enforces it and a mission must not violate it.
        hit: an excess > 0 at a sample adds ``PenaltyWeights.hit`` once (land, obstacle).
    """

    name: str
    where: str
    quantity: str
    lower: str | float | None
    upper: str | float | None
    weight: float
    unit: str
    hard: bool = True
    hit: bool = False

    def bounds(self, vehicle) -> tuple[float, float]:
        """(lower, upper) as numbers for ``vehicle``; -inf / inf where unbounded."""
        return _limit(self.lower, vehicle, -math.inf), _limit(self.upper, vehicle, math.inf)

    def excess(self, q, vehicle, upper=None) -> np.ndarray:
        """The excess of quantity ``q`` (any shape) under this row's limits: same shape,
        >= 0. ``upper``: an upper bound per element of ``q`` replacing the row's (the
        depth row's seafloor limit, ``engine.seafloor``); None: the row's."""
        q = np.asarray(q, dtype=float)
        out = np.zeros_like(q)
        if self.lower is not None:
            out = np.maximum(0.0, _limit(self.lower, vehicle, 0.0) - q)
        if upper is not None:
            out = out + np.maximum(0.0, q - np.asarray(upper, dtype=float))
        elif self.upper is not None:
            out = out + np.maximum(0.0, q - _limit(self.upper, vehicle, 0.0))
        return out


def _limit(limit, vehicle, default: float) -> float:
    if limit is None:
        return default
    if isinstance(limit, str):
        return float(getattr(vehicle, limit))
    return float(limit)


CONSTRAINTS: tuple[Constraint, ...] = (
    Constraint("depth", "sample", "depth z (m); with a bathymetry the upper limit is the "
               "seafloor's, min(depth_max, seafloor - bottom clearance) (engine.seafloor)",
               "depth_min_m", "depth_max_m", 10.0, "m"),
    Constraint("surge", "segment", "surge u, water-referenced (m/s)", "surge_min_mps",
               "surge_max_mps", 100.0, "m/s"),
    Constraint("sway", "segment", "|sway v|, water-referenced (m/s)", None, "sway_max_mps",
               100.0, "m/s"),
    Constraint("pitch", "segment", "|pitch theta| of the track (rad)", None, "pitch_max_rad",
               100.0, "rad"),
    Constraint("yaw_rate", "turn", "|yaw rate| between sample-to-sample headings (rad/s)",
               None, "yaw_rate_max_rad_s", 100.0, "rad/s"),
    Constraint("land", "sample", "clearance from land (m)", "safety_distance_m", None, 10.0,
               "m", hit=True),
    Constraint("obstacle", "sample", "intrusion R_j(t) - |p - o_j(t)| into each obstacle, "
               "summed over the obstacles (m)", None, 0.0, 10.0, "m", hit=True),
    Constraint("current", "segment", "length of a segment the current makes unflyable (m)",
               None, 0.0, 10.0, "m"),
)
"""The table, in the order of ``excess`` and of :class:`PenaltyWeights`' fields."""

NAMES: tuple[str, ...] = tuple(c.name for c in CONSTRAINTS)
HARD: tuple[str, ...] = tuple(c.name for c in CONSTRAINTS if c.hard)
"""Names a refined path and a written mission must not violate."""

INDEX: dict[str, int] = {name: k for k, name in enumerate(NAMES)}
"""Row index by name (the kernel's parameter layout follows it)."""

HIT_WEIGHT = 10.0
"""Default ``PenaltyWeights.hit``: per sample on land or inside an obstacle."""


def by_name(name: str) -> Constraint:
    """The row called ``name``; KeyError naming the table's rows otherwise."""
    try:
        return CONSTRAINTS[INDEX[name]]
    except KeyError:
        raise KeyError(f"no constraint {name!r}; the table has {', '.join(NAMES)}") from None


def rows(where: str) -> tuple[Constraint, ...]:
    """The rows judged at ``where`` ("sample", "segment" or "turn"), in table order."""
    return tuple(c for c in CONSTRAINTS if c.where == where)


def check_covers(backend: str, names) -> None:
    """Raise if a backend's set of implemented constraints differs from the table's."""
    got, want = set(names), set(NAMES)
    if got != want:
        missing, extra = sorted(want - got), sorted(got - want)
        raise RuntimeError(f"{backend} does not implement the constraint table: missing "
                           f"{missing or 'none'}, unknown {extra or 'none'}")


def _weights_doc() -> str:
    lines = ["Weights eps_k of Eq. 12 per unit of each constraint's excess, and ``hit`` per",
             "sample on land or inside an obstacle (docs/model.md). Generated from",
             "``engine.constraints.CONSTRAINTS``: one field per row, in table order.", "",
             "Fields (default):"]
    lines += [f"    {c.name}: {c.weight:g} per {c.unit}" for c in CONSTRAINTS]
    lines.append(f"    hit: {HIT_WEIGHT:g} per sample on land or in an obstacle")
    return "\n".join(lines)


def _weight_of(self, name: str) -> float:
    """The weight of the constraint (or ``"hit"``) called ``name``."""
    return float(getattr(self, name))


PenaltyWeights = make_dataclass(
    "PenaltyWeights",
    [(c.name, float, field(default=c.weight)) for c in CONSTRAINTS]
    + [("hit", float, field(default=HIT_WEIGHT))],
    frozen=True, namespace={"of": _weight_of})
PenaltyWeights.__doc__ = _weights_doc()
PenaltyWeights.__module__ = __name__
