"""One trial: the vehicle flies the plan in its true world, senses, tracks and replans.

:func:`run_trial` draws the trial's truth from its seed (``sim.truth``), then flies it
closed loop (replanning) and/or open loop (the mission plan only) with the same truth
and the same sensor noise. The step loop is plain Python on scalars (a few microseconds
a step); see docs/closed_loop.md for the vehicle model, the guidance law, the sensing,
the replanning triggers and the definitions of arrival, contact and clearance.

Reproducibility: the trial's seed (an int) alone fixes everything random in it: it seeds
``numpy.random.SeedSequence(seed)``, whose three children seed the truth, the sensor
noise and the replans' DE seeds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from maps.errors import InputError
from sim.guidance import Guide
from sim.sensor import Tracker
from sim.truth import draw_truth

MODES = ("closed", "open")


@dataclass
class TrialResult:
    """The outcome of one trial in one mode (docs/closed_loop.md, "Outcomes").

    ``success`` = arrived and no contact. Clearances are judged in the true world at every
    simulation step: ``min_land_clearance_m`` is the chart's signed distance to land at
    the vehicle (contact below 0; ``safety_violated`` below the safety distance),
    ``min_obstacle_clearance_m`` the least distance from the vehicle to a true obstacle's
    edge (contact below 0; NaN without obstacles).
    """

    trial: int
    seed: int
    mode: str
    arrived: bool
    collided: bool
    contact: str  # "", "land" or "obstacle"
    contact_obstacle: int  # obstacle index, -1 if none
    contact_time_s: float
    min_land_clearance_m: float
    min_obstacle_clearance_m: float
    safety_violated: bool
    travel_time_s: float  # arrival time, NaN if not arrived
    end_time_s: float
    planned_time_s: float
    replans: int
    replan_failures: int
    replan_latencies_ms: list
    triggers: dict
    max_cross_track_m: float
    distance_m: float
    steps: int
    sim_wall_s: float
    replan_wall_s: float
    trajectory: np.ndarray = field(repr=False)  # (n, 6) t, x, y, z, heading, pitch

    @property
    def success(self) -> bool:
        return self.arrived and not self.collided

    def row(self) -> dict:
        """A flat dict (one row of trials.parquet; the trajectory left out)."""
        lat = self.replan_latencies_ms
        out = {k: getattr(self, k) for k in (
            "trial", "seed", "mode", "arrived", "collided", "contact", "contact_obstacle",
            "contact_time_s", "min_land_clearance_m", "min_obstacle_clearance_m",
            "safety_violated", "travel_time_s", "end_time_s", "planned_time_s", "replans",
            "replan_failures", "max_cross_track_m", "distance_m", "steps", "sim_wall_s",
            "replan_wall_s")}
        out["success"] = self.success
        out["replan_latencies_ms"] = list(lat)
        out["replan_latency_p95_ms"] = float(np.percentile(lat, 95)) if lat else float("nan")
        for k, v in self.triggers.items():
            out[f"trigger_{k}"] = int(v)
        return out


class _Bilinear:
    """Clamped bilinear lookups of node arrays on scalars (the index rules of
    ``CurrentField.sample`` / ``OccupancyGrid.clearance_at``, on Python lists)."""

    def __init__(self, x0, y0, dx, dy, *arrays):
        self.x0, self.y0 = float(x0), float(y0)
        self.ix, self.iy = 1.0 / float(dx), 1.0 / float(dy)
        self.nx, self.ny = arrays[0].shape
        self.f = [np.asarray(a, float).tolist() for a in arrays]

    def idx(self, x, y):
        nx, ny = self.nx, self.ny
        fi = (x - self.x0) * self.ix
        fi = 0.0 if fi < 0.0 else (nx - 1.0 if fi > nx - 1.0 else fi)
        fj = (y - self.y0) * self.iy
        fj = 0.0 if fj < 0.0 else (ny - 1.0 if fj > ny - 1.0 else fj)
        i0 = int(fi)
        if i0 > nx - 2:
            i0 = max(nx - 2, 0)
        j0 = int(fj)
        if j0 > ny - 2:
            j0 = max(ny - 2, 0)
        return i0, min(i0 + 1, nx - 1), fi - i0, j0, min(j0 + 1, ny - 1), fj - j0

    def one(self, x, y):
        i0, i1, a, j0, j1, b = self.idx(x, y)
        f = self.f[0]
        r0, r1 = f[i0], f[i1]
        return (1 - a) * ((1 - b) * r0[j0] + b * r0[j1]) + a * ((1 - b) * r1[j0] + b * r1[j1])

    def two(self, x, y):
        i0, i1, a, j0, j1, b = self.idx(x, y)
        u, v = self.f[0], self.f[1]
        w00, w01, w10, w11 = (1 - a) * (1 - b), (1 - a) * b, a * (1 - b), a * b
        u0, u1, v0, v1 = u[i0], u[i1], v[i0], v[i1]
        return (w00 * u0[j0] + w01 * u0[j1] + w10 * u1[j0] + w11 * u1[j1],
                w00 * v0[j0] + w01 * v0[j1] + w10 * v1[j0] + w11 * v1[j1])


def clearance_lookup(grid) -> _Bilinear:
    """Scalar lookups of the chart's signed clearance (nodes at cell centres)."""
    res = grid.meters_per_pixel
    return _Bilinear(0.5 * res, 0.5 * res, res, res, grid.clearance_north_up)


def current_lookup(current) -> _Bilinear:
    """Scalar lookups of a ``CurrentField``: ``.two(x, y) -> (u_north, v_east)``."""
    return _Bilinear(current.x0, current.y0, current.dx, current.dy, current.u_north,
                     current.v_east)


class TrueMovers:
    """The true moving obstacles of a trial, integrated at the simulation step: the
    model's ODE (docs/model.md, "Obstacles") in the true current, with Heun's method:
    d(centre)/dt = own velocity + (current at the centre if drifting), dR/dt = fixed
    growth + growth per current x |current|. ``x``, ``y``, ``r``: lists, updated in place.
    """

    def __init__(self, truth, cur):
        self.cur = cur
        self.n = truth.n_moving
        self.x = truth.moving_xy0[:, 0].tolist()
        self.y = truth.moving_xy0[:, 1].tolist()
        self.r = truth.moving_r0.tolist()
        self.vx = truth.moving_vel[:, 0].tolist()
        self.vy = truth.moving_vel[:, 1].tolist()
        self.drift = [1.0 if d else 0.0 for d in truth.moving_drifts]
        self.g_fixed = [0.0 if math.isnan(g) else g for g in truth.moving_growth]
        self.g_cur = truth.moving_growth_per_current.tolist()

    def step(self, dt: float) -> None:
        two = self.cur.two
        for k in range(self.n):
            d, gc = self.drift[k], self.g_cur[k]
            c1n, c1e = two(self.x[k], self.y[k])
            ax, ay = self.vx[k] + d * c1n, self.vy[k] + d * c1e
            g1 = self.g_fixed[k] + gc * math.hypot(c1n, c1e)
            c2n, c2e = two(self.x[k] + dt * ax, self.y[k] + dt * ay)
            bx, by = self.vx[k] + d * c2n, self.vy[k] + d * c2e
            g2 = self.g_fixed[k] + gc * math.hypot(c2n, c2e)
            self.x[k] += 0.5 * dt * (ax + bx)
            self.y[k] += 0.5 * dt * (ay + by)
            self.r[k] += 0.5 * dt * (g1 + g2)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def run_trial(mission, seed: int, *, trial: int = -1, modes=MODES, truth=None) -> list:
    """Fly one trial (the truth drawn from ``seed``) in each of ``modes`` ("closed":
    replanning, "open": the mission plan only). Returns a :class:`TrialResult` per mode.

    ``truth``: a :class:`sim.truth.TrueWorld` to fly instead of the one ``seed`` draws
    (the sensor noise and the replans' seeds still come from ``seed``)."""
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise ValueError(f"modes must be among {MODES}, got {unknown}")
    ss = np.random.SeedSequence(int(seed))
    s_truth, s_sensor, s_plan = ss.spawn(3)
    if truth is None:
        truth = draw_truth(mission.world.current, mission.static, mission.moving,
                           mission.config.uncertainty, np.random.default_rng(s_truth),
                           mission.scenario.growth_per_current)
    cur = current_lookup(truth.current)
    out = []
    for mode in modes:
        closed = mode == "closed" and mission.config.replan.enabled
        out.append(_fly(mission, truth, cur, np.random.default_rng(s_sensor),
                        np.random.default_rng(s_plan), closed, int(seed), int(trial), mode))
    return out


def _fly(mission, truth, cur, sensor_rng, plan_rng, closed: bool, seed: int, trial: int,
         mode: str) -> TrialResult:
    t_wall = time.perf_counter()
    cfg = mission.config
    sim, sen, rp = cfg.simulation, cfg.sensor, cfg.replan
    veh = mission.world.vehicle
    clr = mission.clearance_lookup
    dt = sim.dt_s
    V = min(veh.speed_mps, veh.surge_max_mps)
    rmax, thmax = veh.yaw_rate_max_rad_s, veh.pitch_max_rad
    qstep = math.radians(sim.pitch_rate_max_deg_s) * dt
    zmin, zmax = veh.depth_min_m, veh.depth_max_m
    d_safe = veh.safety_distance_m
    k_psi, k_z, delta = sim.heading_gain, sim.depth_gain, sim.lookahead_m
    gx, gy = float(mission.goal[0]), float(mission.goal[1])
    arrive2 = sim.arrival_radius_m ** 2
    plan = mission.plan
    t_limit = sim.time_limit_factor * plan.time_s
    guide = Guide(plan.xyz)

    # true obstacles, in the forecast's table order (static first)
    n_s = truth.n_static
    n_obs = n_s + truth.n_moving
    sx = truth.static_xy[:, 0].tolist()
    sy = truth.static_xy[:, 1].tolist()
    sr = truth.static_radius.tolist()
    movers = TrueMovers(truth, cur)
    mx, my, mr = movers.x, movers.y, movers.r
    n_m = movers.n

    tracker = Tracker(n_obs, mission.prior.is_static, mission.prior_velocity_var, sen)
    sensor_every = max(1, int(round(sen.period_s / dt)))
    record_every = max(1, int(round(sim.record_every_s / dt)))
    rng_range2 = sen.range_m
    k_sigma = mission.scenario.k_sigma

    x, y, z = (float(v) for v in mission.start)
    # start on the plan's course, crabbed for the current there
    chi0 = guide.course(0)
    cn, ce = cur.two(x, y)
    psi = chi0 - math.asin(max(-1.0, min(1.0, (-cn * math.sin(chi0) + ce * math.cos(chi0)) / V)))
    theta = 0.0
    t = 0.0
    step = 0
    min_land = clr.one(x, y)
    min_obs = math.inf
    contact, contact_j, contact_t = "", -1, math.nan
    arrived = False
    max_xt = 0.0
    dist = 0.0
    latencies = []
    failures = 0
    triggers = {"schedule": 0, "deviation": 0, "obstacle": 0}
    last_replan = 0.0
    pending_new = False
    traj = [(0.0, x, y, z, psi, theta)]
    replan_wall = 0.0

    while True:
        # --- collisions in the true world, at this step ---
        c_here = clr.one(x, y)
        if c_here < min_land:
            min_land = c_here
        for j in range(n_s):
            g = math.hypot(x - sx[j], y - sy[j]) - sr[j]
            if g < min_obs:
                min_obs = g
            if g < 0.0 and not contact:
                contact, contact_j, contact_t = "obstacle", j, t
        for j in range(n_m):
            g = math.hypot(x - mx[j], y - my[j]) - mr[j]
            if g < min_obs:
                min_obs = g
            if g < 0.0 and not contact:
                contact, contact_j, contact_t = "obstacle", n_s + j, t
        if c_here < 0.0 and not contact:
            contact, contact_t = "land", t
        if contact:
            break
        if (x - gx) ** 2 + (y - gy) ** 2 <= arrive2:
            arrived = True
            break
        if t >= t_limit:
            break

        # --- sensing ---
        if step % sensor_every == 0 and n_obs:
            noise = sensor_rng.standard_normal((n_obs, 3)).tolist()
            for j in range(n_obs):
                if j < n_s:
                    ox, oy, orad = sx[j], sy[j], sr[j]
                else:
                    k = j - n_s
                    ox, oy, orad = mx[k], my[k], mr[k]
                if math.hypot(x - ox, y - oy) - orad <= rng_range2:
                    nz = noise[j]
                    zx = ox + sen.position_sigma_m * nz[0]
                    zy = oy + sen.position_sigma_m * nz[1]
                    zr = orad + sen.radius_sigma_m * nz[2]
                    v_prior, g_prior = mission.prior_velocity(j, (zx, zy))
                    if tracker.observe(j, t, zx, zy, zr, v_prior, g_prior):
                        pending_new = True

        # --- guidance: where am I on the path ---
        e, chi_p, z_ahead, beyond = guide.project(x, y, delta)
        ae = abs(e)
        if ae > max_xt:
            max_xt = ae

        # --- replanning ---
        if closed and t > 0.0:
            why = None
            since = t - last_replan
            if since >= rp.every_s:
                why = "schedule"
            elif since >= rp.min_interval_s:
                if ae > rp.on_deviation_m:
                    why = "deviation"
                elif pending_new and rp.on_new_obstacle:
                    why = "obstacle"
            if why is not None and (x - gx) ** 2 + (y - gy) ** 2 > rp.stop_within_m ** 2:
                tw = time.perf_counter()
                new = _replan(mission, tracker, t, (x, y, z), guide, k_sigma,
                              int(plan_rng.integers(2 ** 31)), rp)
                replan_wall += time.perf_counter() - tw
                last_replan = t
                pending_new = False
                triggers[why] += 1
                if new is None:
                    failures += 1
                else:
                    latencies.append(1e3 * new.latency_s)
                    guide = Guide(new.xyz)
                    e, chi_p, z_ahead, beyond = guide.project(x, y, delta)

        # --- line-of-sight guidance (course), crab for the measured current ---
        if beyond:
            chi_d = math.atan2(gy - y, gx - x)  # past the path's end: head for the goal
        else:
            chi_d = chi_p - math.atan(e / delta)
        cn, ce = cur.two(x, y)
        vh = V * math.cos(theta)
        sn = (-cn * math.sin(chi_d) + ce * math.cos(chi_d)) / vh
        psi_d = chi_d - math.asin(sn if -1.0 < sn < 1.0 else (1.0 if sn > 0 else -1.0))
        r = k_psi * _wrap(psi_d - psi)
        r = rmax if r > rmax else (-rmax if r < -rmax else r)
        psi = _wrap(psi + r * dt)
        # depth: climb/dive towards the path's depth ahead; pitch saturated and slewed
        s_th = -k_z * (z_ahead - z) / V
        th_d = math.asin(max(-1.0, min(1.0, s_th)))
        th_d = thmax if th_d > thmax else (-thmax if th_d < -thmax else th_d)
        dth = th_d - theta
        theta += qstep if dth > qstep else (-qstep if dth < -qstep else dth)

        # --- integrate the vehicle (Heun) in the true current ---
        vh = V * math.cos(theta)
        wx, wy, wz = vh * math.cos(psi), vh * math.sin(psi), -V * math.sin(theta)
        x1, y1 = x + dt * (wx + cn), y + dt * (wy + ce)
        cn1, ce1 = cur.two(x1, y1)
        nx_, ny_ = x + 0.5 * dt * (2 * wx + cn + cn1), y + 0.5 * dt * (2 * wy + ce + ce1)
        dist += math.hypot(nx_ - x, ny_ - y)
        x, y = nx_, ny_
        z = z + dt * wz
        z = zmin if z < zmin else (zmax if z > zmax else z)
        movers.step(dt)  # the moving obstacles, drifting in the true current
        step += 1
        t = step * dt
        if step % record_every == 0:
            traj.append((t, x, y, z, psi, theta))

    traj.append((t, x, y, z, psi, theta))
    return TrialResult(
        trial=trial, seed=seed, mode=mode, arrived=arrived, collided=bool(contact),
        contact=contact, contact_obstacle=contact_j, contact_time_s=contact_t,
        min_land_clearance_m=float(min_land),
        min_obstacle_clearance_m=float(min_obs) if n_obs else float("nan"),
        safety_violated=bool(min_land < d_safe), travel_time_s=t if arrived else float("nan"),
        end_time_s=t, planned_time_s=float(plan.time_s), replans=len(latencies) + failures,
        replan_failures=failures, replan_latencies_ms=latencies, triggers=triggers,
        max_cross_track_m=float(max_xt), distance_m=float(dist), steps=step,
        sim_wall_s=time.perf_counter() - t_wall - replan_wall, replan_wall_s=replan_wall,
        trajectory=np.asarray(traj, float))


def _replan(mission, tracker, t, xyz, guide, k_sigma, seed, rp):
    """One replan from the vehicle's state: the obstacles as tracked now (the forecast's
    model for those never seen) predicted forward; None if the planner refused."""
    planner = mission.planner
    center, radius = planner.prior_tables(t)
    tau = planner.tau
    for j in range(tracker.n):
        if tracker.seen[j]:
            center[j], radius[j] = tracker.table(j, t, tau, k_sigma)
    try:
        return planner.replan(np.array(xyz), center, radius, guide.remaining(),
                              seed=seed, population=rp.population,
                              iterations=rp.iterations, spread_m=rp.spread_m,
                              refine=rp.refine)
    except InputError:
        return None
