"""Uncertain static and moving obstacles, as tables in time (docs/model.md, "Obstacles").

Every obstacle is a vertical cylinder. :func:`build_tracks` turns the obstacle lists of a
scenario into one :class:`ObstacleTracks` table: centre (n_obs, n_t, 2) and collision
radius (n_obs, n_t) at times t_k = k dt_s. Collisions are then judged at the time the
vehicle is at each point (``ObstacleTracks.at(t)``), never against a frozen snapshot.

- Static: nominal radius with uncertainty N(0, sigma); the collision radius is
  radius + k_sigma sigma (k_sigma from the scenario, default 2). The nominal radius and
  sigma are kept so that a search may redraw uncertain radii instead.
- Moving: d(centre)/dt = velocity + (current at the centre if drifts_with_current; at the
  time of the step for a forecast that varies in time, its top layer),
  integrated with Heun's method (RK2) at dt_s; R(t) = radius + integral of the growth
  rate, which is the given ``growth`` (m/s) or, by default,
  ``growth_per_current`` x |current at the centre| (the paper's uncertainty propagation
  proportional to the current magnitude).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_DT_S = 2.0
"""Default time step of the obstacle table (s)."""

DEFAULT_K_SIGMA = 2.0
"""Default multiple of sigma added to a static obstacle's radius."""

DEFAULT_GROWTH_PER_CURRENT = 0.05
"""Default growth of a moving obstacle's radius per unit of local current speed:
(m/s of radius growth) per (m/s of current), i.e. 5 cm of radius per metre the current
could carry it."""


def _finite(name: str, value) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"obstacle {name} must be finite, got {value}")
    return value


@dataclass(frozen=True)
class StaticObstacle:
    """A fixed obstacle with an uncertain radius (nominal + N(0, sigma)).

    Attributes:
        x, y: centre in NED metres.
        radius: nominal radius (m, >= 0).
        sigma: standard deviation of the radius (m, >= 0).
    """

    x: float
    y: float
    radius: float
    sigma: float = 0.0

    def __post_init__(self):
        for name in ("x", "y", "radius", "sigma"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        if self.radius < 0:
            raise ValueError(f"obstacle radius must be >= 0 m, got {self.radius}")
        if self.sigma < 0:
            raise ValueError(f"obstacle sigma must be >= 0 m, got {self.sigma}")

    def to_dict(self) -> dict:
        return {"type": "static", "x": self.x, "y": self.y, "radius": self.radius,
                "sigma": self.sigma}


@dataclass(frozen=True)
class MovingObstacle:
    """An obstacle that moves with its own velocity and, if drifting, the current.

    Attributes:
        x, y: centre at t = 0 in NED metres.
        radius: radius at t = 0 (m, >= 0).
        velocity: (v_north, v_east) own velocity in m/s.
        growth: radius growth in m/s (>= 0), or None for
            growth_per_current x |current at the centre|.
        drifts_with_current: add the local current to the velocity.
    """

    x: float
    y: float
    radius: float
    velocity: tuple = (0.0, 0.0)
    growth: float | None = None
    drifts_with_current: bool = True

    def __post_init__(self):
        for name in ("x", "y", "radius"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        if self.radius < 0:
            raise ValueError(f"obstacle radius must be >= 0 m, got {self.radius}")
        vel = tuple(float(v) for v in self.velocity)
        if len(vel) != 2 or not all(np.isfinite(vel)):
            raise ValueError(f"obstacle velocity must be two finite numbers, got {self.velocity}")
        object.__setattr__(self, "velocity", vel)
        if self.growth is not None:
            g = _finite("growth", self.growth)
            if g < 0:
                raise ValueError(f"obstacle growth must be >= 0 m/s, got {g}")
            object.__setattr__(self, "growth", g)
        object.__setattr__(self, "drifts_with_current", bool(self.drifts_with_current))

    def to_dict(self) -> dict:
        return {"type": "moving", "x": self.x, "y": self.y, "radius": self.radius,
                "velocity": list(self.velocity), "growth": self.growth,
                "drifts_with_current": self.drifts_with_current}


@dataclass(frozen=True, eq=False)
class ObstacleTracks:
    """Obstacle centres and collision radii tabulated in time.

    Attributes:
        dt_s: table step (s, > 0); row k holds time t_k = k dt_s (t_0 = 0).
        center: (n_obs, n_t, 2) centre (x, y) in NED metres.
        radius: (n_obs, n_t) collision radius in metres.
        is_static: (n_obs,) bool, True for static obstacles (constant rows).
        nominal_radius: (n_obs,) nominal radius (static) or radius at t = 0 (moving).
        sigma: (n_obs,) radius standard deviation (0 for moving obstacles).

    Between table times the centre and radius are interpolated linearly; after the last
    row they stay at the last row.
    """

    dt_s: float
    center: np.ndarray
    radius: np.ndarray
    is_static: np.ndarray
    nominal_radius: np.ndarray
    sigma: np.ndarray

    def __post_init__(self):
        dt = float(self.dt_s)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"obstacle table dt_s must be > 0, got {self.dt_s}")
        object.__setattr__(self, "dt_s", dt)
        center = np.ascontiguousarray(np.asarray(self.center, dtype=float))
        if center.ndim != 3 or center.shape[-1] != 2 or center.shape[1] < 1:
            raise ValueError(f"center must be (n_obs, n_t >= 1, 2), got shape {center.shape}")
        n_obs, n_t = center.shape[:2]
        radius = np.ascontiguousarray(np.asarray(self.radius, dtype=float))
        if radius.shape != (n_obs, n_t):
            raise ValueError(f"radius shape {radius.shape} != {(n_obs, n_t)}")
        arrays = {"center": center, "radius": radius}
        for name, dtype in (("is_static", bool), ("nominal_radius", float), ("sigma", float)):
            arr = np.ascontiguousarray(np.asarray(getattr(self, name), dtype=dtype).reshape(-1))
            if arr.shape != (n_obs,):
                raise ValueError(f"{name} shape {arr.shape} != ({n_obs},)")
            arrays[name] = arr
        for name, arr in arrays.items():
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def empty(cls, dt_s: float = DEFAULT_DT_S) -> "ObstacleTracks":
        """No obstacles."""
        return cls(dt_s, np.zeros((0, 1, 2)), np.zeros((0, 1)), np.zeros(0, bool),
                   np.zeros(0), np.zeros(0))

    @property
    def n_obs(self) -> int:
        return self.center.shape[0]

    @property
    def n_t(self) -> int:
        return self.center.shape[1]

    @property
    def horizon_s(self) -> float:
        """Time of the last row (s)."""
        return (self.n_t - 1) * self.dt_s

    def at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Centres and radii at times ``t`` (...): ((..., n_obs, 2), (..., n_obs)).

        Index arithmetic (mirrored by the kernels): f = clip(t / dt_s, 0, n_t - 1),
        k0 = min(floor(f), max(n_t - 2, 0)), k1 = min(k0 + 1, n_t - 1), w = f - k0.
        """
        t = np.asarray(t, dtype=float)
        f = np.clip(t / self.dt_s, 0.0, self.n_t - 1.0)
        k0 = np.minimum(np.floor(f).astype(np.int64), max(self.n_t - 2, 0))
        k1 = np.minimum(k0 + 1, self.n_t - 1)
        w = (f - k0)[..., None]
        # center[:, k] has shape (n_obs, ..., 2); move the obstacle axis after t's axes
        c0 = np.moveaxis(self.center[:, k0], 0, -2)
        c1 = np.moveaxis(self.center[:, k1], 0, -2)
        r0 = np.moveaxis(self.radius[:, k0], 0, -1)
        r1 = np.moveaxis(self.radius[:, k1], 0, -1)
        center = (1.0 - w[..., None]) * c0 + w[..., None] * c1
        radius = (1.0 - w) * r0 + w * r1
        return center, radius

    def with_static_radii(self, radii) -> "ObstacleTracks":
        """A copy whose static obstacles have the collision radii ``radii`` (n_static,)
        (e.g. nominal + N(0, sigma) redrawn by the search); moving rows unchanged."""
        radii = np.asarray(radii, dtype=float).reshape(-1)
        idx = np.flatnonzero(self.is_static)
        if radii.shape != idx.shape:
            raise ValueError(f"expected {idx.size} static radii, got {radii.size}")
        radius = self.radius.copy()
        radius[idx] = np.maximum(radii, 0.0)[:, None]
        return ObstacleTracks(self.dt_s, self.center, radius, self.is_static,
                              self.nominal_radius, self.sigma)


def build_tracks(static, moving, current, horizon_s: float, dt_s: float = DEFAULT_DT_S,
                 k_sigma: float = DEFAULT_K_SIGMA,
                 growth_per_current: float = DEFAULT_GROWTH_PER_CURRENT) -> ObstacleTracks:
    """Tabulate static and moving obstacles from t = 0 to at least ``horizon_s``.

    Args:
        static: sequence of :class:`StaticObstacle` (first in the table).
        moving: sequence of :class:`MovingObstacle` (after the static ones).
        current: ``engine.current.CurrentField`` (or None for still water) driving the
            drift and the default growth.
        horizon_s: the table covers [0, horizon_s] (rounded up to a whole step).
        dt_s: table step in seconds.
        k_sigma: static collision radius = radius + k_sigma sigma.
        growth_per_current: default growth rate per m/s of local current.

    Moving centres are integrated with Heun's method; the radius integral uses the same
    two stages: R_{k+1} = R_k + dt/2 (g(c_k) + g(c_pred)).
    """
    static = list(static)
    moving = list(moving)
    dt_s = float(dt_s)
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    if not (np.isfinite(horizon_s) and horizon_s >= 0):
        raise ValueError(f"horizon_s must be >= 0, got {horizon_s}")
    if not (np.isfinite(k_sigma) and k_sigma >= 0):
        raise ValueError(f"k_sigma must be >= 0, got {k_sigma}")
    if not (np.isfinite(growth_per_current) and growth_per_current >= 0):
        raise ValueError(f"growth_per_current must be >= 0, got {growth_per_current}")
    if not static and not moving:
        return ObstacleTracks.empty(dt_s)
    n_t = int(np.ceil(horizon_s / dt_s - 1e-9)) + 1 if horizon_s > 0 else 1
    n_s, n_m = len(static), len(moving)
    center = np.zeros((n_s + n_m, n_t, 2))
    radius = np.zeros((n_s + n_m, n_t))
    for k, ob in enumerate(static):
        center[k] = (ob.x, ob.y)
        radius[k] = ob.radius + k_sigma * ob.sigma
    if n_m:
        def sample(xy, t):
            # at time t (s from departure): a forecast's current changes as they drift
            # (its top layer: obstacles are taken to drift with the surface current)
            return np.zeros_like(xy) if current is None else current.sample(xy, t=t)

        pos = np.array([[ob.x, ob.y] for ob in moving])
        vel = np.array([ob.velocity for ob in moving])
        drift = np.array([ob.drifts_with_current for ob in moving], dtype=float)[:, None]
        fixed = np.array([np.nan if ob.growth is None else ob.growth for ob in moving])
        has_fixed = np.isfinite(fixed)
        fixed = np.where(has_fixed, fixed, 0.0)
        rad = np.array([ob.radius for ob in moving])

        def rates(p, t):
            c = sample(p, t)
            grow = np.where(has_fixed, fixed, growth_per_current * np.hypot(c[:, 0], c[:, 1]))
            return vel + drift * c, grow

        center[n_s:, 0] = pos
        radius[n_s:, 0] = rad
        for k in range(1, n_t):
            k1, g1 = rates(pos, (k - 1) * dt_s)
            pred = pos + dt_s * k1
            k2, g2 = rates(pred, k * dt_s)
            pos = pos + 0.5 * dt_s * (k1 + k2)
            rad = rad + 0.5 * dt_s * (g1 + g2)
            center[n_s:, k] = pos
            radius[n_s:, k] = rad
    is_static = np.array([True] * n_s + [False] * n_m)
    nominal = np.array([ob.radius for ob in static] + [ob.radius for ob in moving])
    sigma = np.array([ob.sigma for ob in static] + [0.0] * n_m)
    return ObstacleTracks(dt_s, center, radius, is_static, nominal, sigma)
