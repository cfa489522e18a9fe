"""Obstacle sensing and tracking: what the vehicle believes about the obstacles.

Every ``sensor.period_s`` the vehicle observes each obstacle whose *true* edge lies within
``sensor.range_m`` of it: the true centre + N(0, sigma_p^2) per axis and the true radius +
N(0, sigma_r^2) (:class:`sim.config.Sensor`). :class:`Tracker` keeps one Kalman filter per
obstacle:

- centre: constant velocity, white acceleration of spectral density q = accel_sigma^2,
  the two axes independent with the same covariance (isotropic noise and prior), so one
  2 x 2 covariance [[P_pp, P_pv], [P_pv, P_vv]] serves both; the first observation
  initialises the position and takes the forecast's velocity (own velocity + drift in
  the forecast current) as the prior, with variance ``prior_velocity_var``;
  static obstacles are filtered with a zero velocity and no process noise;
- radius: R grows at the forecast's rate g (fixed growth or growth per current x
  |forecast current|) and wanders with variance ``radius_q`` per second.

:meth:`Tracker.table` predicts a tracked obstacle forward for the replanner: centre
p + v tau, radius R + g tau + k sqrt(P_R + P_pp + 2 tau P_pv + tau^2 P_vv) (k the
scenario's ``k_sigma``): the uncertainty of where it will be grows the radius the planner
keeps clear of, as the paper grows an obstacle's radius with its uncertainty.
"""

from __future__ import annotations

import math

import numpy as np


class Tracker:
    """Kalman filters for n obstacles (index j in the forecast's table order).

    Args:
        n_obs: number of obstacles.
        is_static: (n_obs,) bool.
        prior_velocity_var: variance (m^2/s^2) of the forecast's velocity of a moving
            obstacle, per axis.
        sensor: :class:`sim.config.Sensor`.
        radius_q: radius random-walk variance per second (m^2/s).
    """

    def __init__(self, n_obs: int, is_static, prior_velocity_var: float, sensor,
                 radius_q: float = 1e-4):
        self.n = int(n_obs)
        self.is_static = [bool(s) for s in np.asarray(is_static, bool).reshape(-1)]
        self.pv_var = float(prior_velocity_var)
        self.r_pos = float(sensor.position_sigma_m) ** 2
        self.r_rad = float(sensor.radius_sigma_m) ** 2
        self.q = float(sensor.accel_sigma_mps2) ** 2
        self.q_r = float(radius_q)
        self.seen = [False] * self.n
        self.n_obs_seen = [0] * self.n
        # per obstacle: [t, px, py, vx, vy, Ppp, Ppv, Pvv, R, PR, g]
        self.state = [None] * self.n

    def _predict(self, j: int, t: float) -> list:
        """The filter of obstacle j predicted to time t (a new list)."""
        tk, px, py, vx, vy, ppp, ppv, pvv, r, pr, g = self.state[j]
        d = t - tk
        if d <= 0.0:
            return list(self.state[j])
        q = 0.0 if self.is_static[j] else self.q
        ppp_n = ppp + 2.0 * d * ppv + d * d * pvv + q * d ** 3 / 3.0
        ppv_n = ppv + d * pvv + q * d * d / 2.0
        pvv_n = pvv + q * d
        return [t, px + vx * d, py + vy * d, vx, vy, ppp_n, ppv_n, pvv_n, r + g * d,
                pr + self.q_r * d, g]

    def observe(self, j: int, t: float, zx: float, zy: float, zr: float,
                prior_velocity, growth: float) -> bool:
        """Fuse one observation of obstacle j at time t; True if it is the first.

        ``prior_velocity`` (vx, vy) and ``growth`` (m/s): the forecast's, used to
        initialise the filter (and the growth rate kept for prediction)."""
        first = not self.seen[j]
        self.n_obs_seen[j] += 1
        if first:
            self.seen[j] = True
            vx, vy = (0.0, 0.0) if self.is_static[j] else (float(prior_velocity[0]),
                                                            float(prior_velocity[1]))
            pvv = 0.0 if self.is_static[j] else self.pv_var
            self.state[j] = [t, zx, zy, vx, vy, self.r_pos, 0.0, pvv, zr, self.r_rad,
                             0.0 if self.is_static[j] else float(growth)]
            return True
        tk, px, py, vx, vy, ppp, ppv, pvv, r, pr, g = self._predict(j, t)
        s = ppp + self.r_pos
        kp, kv = ppp / s, ppv / s
        ex, ey = zx - px, zy - py
        px, py = px + kp * ex, py + kp * ey
        vx, vy = vx + kv * ex, vy + kv * ey
        ppp, ppv, pvv = (1.0 - kp) * ppp, (1.0 - kp) * ppv, pvv - kv * ppv
        kr = pr / (pr + self.r_rad)
        r, pr = r + kr * (zr - r), (1.0 - kr) * pr
        self.state[j] = [t, px, py, vx, vy, ppp, ppv, pvv, r, pr, g]
        return False

    def estimate(self, j: int, t: float):
        """(centre (2,), velocity (2,), radius, sigma_pos) of a tracked obstacle at t."""
        s = self._predict(j, t)
        return (np.array(s[1:3]), np.array(s[3:5]), s[8], math.sqrt(max(s[5], 0.0)))

    def table(self, j: int, t_now: float, tau, k_sigma: float):
        """Predicted centre (n_t, 2) and planning radius (n_t,) of tracked obstacle j at
        times t_now + tau (tau (n_t,) >= 0)."""
        tk, px, py, vx, vy, ppp, ppv, pvv, r, pr, g = self._predict(j, t_now)
        tau = np.asarray(tau, float)
        center = np.stack([px + vx * tau, py + vy * tau], axis=-1)
        var = pr + ppp + 2.0 * tau * ppv + tau * tau * pvv
        radius = r + g * tau + k_sigma * np.sqrt(np.maximum(var, 0.0))
        return center, np.maximum(radius, 0.0)
