"""The true world of one trial: the forecast's current and obstacles, perturbed.

The planner knows the *forecast* (the scenario's current and its obstacle model,
docs/model.md); the vehicle flies in the *truth* drawn here from the trial's seed with the
scenario's "uncertainty" section (:class:`sim.config.Uncertainty`, docs/closed_loop.md):

- current: true = forecast x (1 + n) + bias, per component, on the forecast's own nodes
  (so the truth is a ``CurrentField`` like the forecast); n_u, n_v are spatially
  correlated Gaussian fields (:func:`correlated_field`);
- static obstacles: true radius ~ N(R, (scale sigma)^2) (the forecast plans with
  R + k sigma);
- moving obstacles: own velocity, growth and radius perturbed; they drift in the *true*
  current; their motion is integrated by the simulator (``sim.trial``) with the model's
  ODE (Heun) at the simulation step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from engine.current import CurrentField


def correlated_field(rng: np.random.Generator, node_x, node_y, correlation_m: float,
                     n_fields: int = 1) -> np.ndarray:
    """Zero-mean, unit-variance Gaussian fields with correlation exp(-r^2 / (2 l^2)).

    White noise on a lattice of spacing h = l / 4 that covers the nodes with a margin of
    3 l, smoothed by a Gaussian kernel of standard deviation l / sqrt(2) (the convolution
    of two such kernels has variance l^2, hence the correlation above), scaled by the
    kernel's norm to unit variance, then interpolated bilinearly onto the nodes
    ``node_x`` (nx,) x ``node_y`` (ny,) (NED metres, ascending). Returns
    (n_fields, nx, ny). Bilinear interpolation between lattice points lowers the variance
    by at most ~5 % at h = l / 4.
    """
    node_x = np.asarray(node_x, float)
    node_y = np.asarray(node_y, float)
    ell = float(correlation_m)
    h = ell / 4.0
    pad = 3.0 * ell
    x0, y0 = node_x[0] - pad, node_y[0] - pad
    nx = int(np.ceil((node_x[-1] + pad - x0) / h)) + 1
    ny = int(np.ceil((node_y[-1] + pad - y0) / h)) + 1
    s_cells = ell / np.sqrt(2.0) / h
    white = rng.standard_normal((n_fields, nx, ny))
    smooth = ndimage.gaussian_filter(white, sigma=(0.0, s_cells, s_cells), mode="constant",
                                     truncate=4.0)
    smooth /= _kernel_norm(s_cells)
    fi = (node_x - x0) / h
    fj = (node_y - y0) / h
    gi, gj = np.meshgrid(fi, fj, indexing="ij")
    out = np.empty((n_fields, node_x.size, node_y.size))
    for k in range(n_fields):
        out[k] = ndimage.map_coordinates(smooth[k], [gi, gj], order=1, mode="nearest")
    return out


_NORMS: dict = {}


def _kernel_norm(s_cells: float) -> float:
    """sqrt(sum of squared weights) of the 2-D Gaussian filter used above."""
    key = round(float(s_cells), 12)
    if key not in _NORMS:
        n = int(8 * s_cells) + 3
        delta = np.zeros(2 * n + 1)
        delta[n] = 1.0
        k1 = ndimage.gaussian_filter1d(delta, s_cells, mode="constant", truncate=4.0)
        _NORMS[key] = float(np.sum(k1 * k1))  # 2-D: (sum k1^2)^2, square-rooted
    return _NORMS[key]


@dataclass(frozen=True, eq=False)
class TrueWorld:
    """The truth of one trial. Obstacles are in the forecast's table order (static first).

    Attributes:
        current: the true ``CurrentField`` (forecast nodes).
        bias: (2,) the current bias drawn (m/s).
        static_xy: (n_s, 2) true centres; static_radius: (n_s,) true radii (m).
        moving_xy0: (n_m, 2) true centres at t = 0; moving_r0: (n_m,) radii at t = 0.
        moving_vel: (n_m, 2) true own velocities (m/s).
        moving_drifts: (n_m,) bool, drift with the (true) current.
        moving_growth: (n_m,) true fixed growth (m/s), NaN where the growth follows the
            current: then growth = moving_growth_per_current x |true current|.
        moving_growth_per_current: (n_m,) true growth per m/s of current.
    """

    current: CurrentField
    bias: np.ndarray
    static_xy: np.ndarray
    static_radius: np.ndarray
    moving_xy0: np.ndarray
    moving_r0: np.ndarray
    moving_vel: np.ndarray
    moving_drifts: np.ndarray
    moving_growth: np.ndarray
    moving_growth_per_current: np.ndarray

    @property
    def n_static(self) -> int:
        return self.static_xy.shape[0]

    @property
    def n_moving(self) -> int:
        return self.moving_xy0.shape[0]


def true_current(forecast: CurrentField, unc, rng: np.random.Generator) -> tuple:
    """(true CurrentField, bias (2,)): forecast x (1 + n) + bias per component."""
    bias = np.asarray(unc.current_bias_mps, float) + unc.current_bias_sigma_mps * \
        rng.standard_normal(2)
    u, v = forecast.u_north, forecast.v_east
    if unc.current_noise > 0:
        nx, ny = forecast.shape
        xs = forecast.x0 + forecast.dx * np.arange(nx)
        ys = forecast.y0 + forecast.dy * np.arange(ny)
        n = unc.current_noise * correlated_field(rng, xs, ys, unc.current_correlation_m, 2)
        u, v = u * (1.0 + n[0]), v * (1.0 + n[1])
    return (CurrentField(forecast.x0, forecast.y0, forecast.dx, forecast.dy,
                         u + bias[0], v + bias[1]), bias)


def draw_truth(forecast: CurrentField, static, moving, unc, rng: np.random.Generator,
               growth_per_current: float) -> TrueWorld:
    """Draw one trial's truth.

    Args:
        forecast: the forecast ``CurrentField`` the planner uses.
        static, moving: the scenario's resolved ``StaticObstacle`` / ``MovingObstacle``
            lists (the forecast's obstacle model).
        unc: :class:`sim.config.Uncertainty`.
        rng: the trial's truth generator; the current is drawn from its first child,
            the obstacles from its second, so that changing one does not move the other.
        growth_per_current: the scenario's default growth per m/s of current.
    """
    r_cur, r_obs = rng.spawn(2)
    current, bias = true_current(forecast, unc, r_cur)
    n_s, n_m = len(static), len(moving)
    sxy = np.array([[o.x, o.y] for o in static], float).reshape(n_s, 2)
    sr = np.array([o.radius for o in static], float)
    ss = np.array([o.sigma for o in static], float)
    mxy = np.array([[o.x, o.y] for o in moving], float).reshape(n_m, 2)
    mr = np.array([o.radius for o in moving], float)
    mv = np.array([o.velocity for o in moving], float).reshape(n_m, 2)
    # every draw is made whatever the sigmas, so that a zero sigma changes no other draw
    z_sr = r_obs.standard_normal(n_s)
    z_pos = r_obs.standard_normal((n_s + n_m, 2))
    z_vel = r_obs.standard_normal((n_m, 2))
    z_gr = r_obs.standard_normal(n_m)
    z_mr = r_obs.standard_normal(n_m)
    pos = unc.position_sigma_m * z_pos
    grow_fixed = np.array([np.nan if o.growth is None else o.growth for o in moving], float)
    factor = np.maximum(0.0, 1.0 + unc.growth_sigma * z_gr)
    return TrueWorld(
        current=current, bias=bias,
        static_xy=sxy + pos[:n_s],
        static_radius=np.maximum(0.0, sr + unc.radius_sigma_scale * ss * z_sr),
        moving_xy0=mxy + pos[n_s:],
        moving_r0=np.maximum(0.0, mr + unc.moving_radius_sigma_m * z_mr),
        moving_vel=mv + unc.velocity_sigma_mps * z_vel,
        moving_drifts=np.array([o.drifts_with_current for o in moving], bool),
        moving_growth=grow_fixed * factor,
        moving_growth_per_current=np.where(np.isnan(grow_fixed),
                                           growth_per_current * factor, 0.0))
