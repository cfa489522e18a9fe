"""The path evaluator: docs/model.md to the letter. This NumPy code is the specification.

:func:`evaluate_path` takes any 3-D polyline and returns its travel time in the current
(Eq. 11, exact crabbing kinematics), the attitude and body velocities of every segment
(Eq. 2-5), the excess over every constraint of Eq. 12 separately, and the cost. The
search's Taichi kernel, the refinement's checks and the reports agree with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.kinematics import (body_velocities, ground_speed, track_angles,
                               track_directions, wrap_angle)

CONSTRAINTS = ("depth", "surge", "sway", "pitch", "yaw_rate", "land", "obstacle", "current")
"""Names of the constraints of Eq. 12, the keys of ``excess`` and ``max_violation``."""


@dataclass(frozen=True, eq=False)
class PathEvaluation:
    """A path judged by the world model (docs/model.md). Shapes for N vertices.

    With ``stride`` m > 1 (:func:`evaluate_path`) the segment-wise arrays belong to the
    n = (N - 1) / m + 1 timed vertices (samples 0, m, 2m, ...): read N-1 below as n-1;
    the sample-wise ones (t, depth, land, obstacle) keep N, and the yaw rate keeps N-2
    (it is judged at every sample, on the sample-to-sample headings).

    Attributes:
        xyz: (N, 3) the vertices (NED metres).
        t: (N,) time at each vertex (s), t[0] = 0.
        dt: (N-1,) segment times (s).
        length_m: 3-D length of the polyline.
        time_s: travel time T = t[-1] (Eq. 11).
        ground_speed_mps: (N-1,) ground speed s along each segment (0.1 V where unflyable).
        psi, theta: (N-1,) heading and pitch of each segment (rad).
        u, v, w: (N-1,) surge, sway, heave (m/s), water-referenced, body frame.
        yaw_rate: (N-2,) heading rate at the interior vertices (rad/s).
        flyable: (N-1,) bool, False where the current cannot be overcome.
        excess: name -> per-sample non-negative excess: depth, land, obstacle (N,)
            (obstacle: the largest over all obstacles at that vertex), surge, sway,
            pitch, current (N-1,), yaw_rate (N-2,).
        obstacle_excess: (N, n_obs) excess of every obstacle at every vertex.
        max_violation: name -> largest excess (0.0 if none).
        obstacle_max_violation: (n_obs,) largest excess per obstacle.
        n_hits: number of vertices with land or obstacle excess > 0.
        penalty: sum_k eps_k sum_samples excess_k + eps_hit n_hits (obstacle excesses
            summed over every obstacle).
        cost: time_s + penalty (Eq. 12).
        feasible: every max_violation is 0.
        stride: m, the samples per timed segment (1: every vertex is timed).
    """

    xyz: np.ndarray
    t: np.ndarray
    dt: np.ndarray
    length_m: float
    time_s: float
    ground_speed_mps: np.ndarray
    psi: np.ndarray
    theta: np.ndarray
    u: np.ndarray
    v: np.ndarray
    w: np.ndarray
    yaw_rate: np.ndarray
    flyable: np.ndarray
    excess: dict
    obstacle_excess: np.ndarray
    max_violation: dict
    obstacle_max_violation: np.ndarray
    n_hits: int
    penalty: float
    cost: float
    feasible: bool
    stride: int = 1

    def summary(self) -> dict:
        """Plain numbers for a report (JSON-ready)."""
        return {"time_s": self.time_s, "length_m": self.length_m, "cost": self.cost,
                "penalty": self.penalty, "feasible": self.feasible, "n_hits": self.n_hits,
                "max_violation": dict(self.max_violation)}


def _check_xyz(xyz) -> np.ndarray:
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or xyz.shape[0] < 2:
        raise ValueError(f"path must be an (N >= 2, 3) array of x, y, z, got shape {xyz.shape}")
    if not np.isfinite(xyz).all():
        bad = np.argwhere(~np.isfinite(xyz))[0][0]
        raise ValueError(f"path vertex {bad} is not finite: {xyz[bad].tolist()}")
    return xyz


def segment_kinematics(xyz, current, V):
    """Per-segment kinematics of a polyline (docs/model.md, "Path, kinematics and time").

    Returns a dict with L (N-1,), e (N-1, 3), c (N-1, 2) (current at the midpoints),
    s, flyable, dt, psi, theta, u, v, w. A zero-length segment takes its direction from
    the kept heading (and theta = 0) and has dt = 0.
    """
    xyz = np.asarray(xyz, dtype=float)
    d = np.diff(xyz, axis=0)
    L = np.linalg.norm(d, axis=1)
    psi, theta = track_angles(d)
    pos = L > 0
    e = np.where(pos[:, None], d / np.where(pos, L, 1.0)[:, None],
                 track_directions(psi, theta))
    mid = 0.5 * (xyz[:-1, :2] + xyz[1:, :2])
    c = current.sample(mid) if current is not None else np.zeros_like(mid)
    s, flyable = ground_speed(e, c, V)
    dt = L / s
    u, v, w = body_velocities(psi, theta, s, e, c)
    # where flyable |(u, v, w)| = V exactly, so u <= V: keep rounding from exceeding it
    u = np.where(flyable, np.minimum(u, V), u)
    return {"L": L, "e": e, "c": c, "s": s, "flyable": flyable, "dt": dt, "psi": psi,
            "theta": theta, "u": u, "v": v, "w": w}


def yaw_rates(psi, dt) -> np.ndarray:
    """Yaw rate at interior vertices: wrap(psi_k - psi_{k-1}) / (0.5 (dt_{k-1} + dt_k));
    0 where that denominator is 0 (two zero-length segments)."""
    psi = np.asarray(psi, dtype=float)
    dt = np.asarray(dt, dtype=float)
    if psi.size < 2:
        return np.zeros(0)
    dpsi = wrap_angle(np.diff(psi))
    den = 0.5 * (dt[:-1] + dt[1:])
    return np.divide(dpsi, den, out=np.zeros_like(dpsi), where=den > 0)


def check_stride(n_samples: int, stride) -> int:
    """``stride`` as an int, checked: >= 1 and dividing ``n_samples - 1``."""
    m = int(stride)
    if m != stride or m < 1 or (int(n_samples) - 1) % m:
        raise ValueError(f"stride must be an integer >= 1 dividing the number of segments "
                         f"{int(n_samples) - 1}, got {stride}")
    return m


def sample_times(t_vertices, dt, stride: int) -> np.ndarray:
    """Times of passage of every sample of a path timed on every ``stride``-th sample.

    ``t_vertices`` (..., n) are the times at samples 0, m, 2m, ... (m = ``stride``) and
    ``dt`` (..., n - 1) the segment times; sample ``c m + j`` (0 < j <= m) is passed at
    ``t_vertices[c] + dt[c] * (j / m)``, and exactly at ``t_vertices[c + 1]`` for j = m.
    Returns (..., (n - 1) m + 1); with m = 1, ``t_vertices`` itself.
    """
    t_vertices = np.asarray(t_vertices, dtype=float)
    if stride == 1:
        return t_vertices
    dt = np.asarray(dt, dtype=float)
    frac = np.arange(1, stride + 1) / stride
    inner = t_vertices[..., :-1, None] + dt[..., :, None] * frac
    inner[..., -1] = t_vertices[..., 1:]
    return np.concatenate([t_vertices[..., :1], inner.reshape(*inner.shape[:-2], -1)],
                          axis=-1)


def evaluate_path(world, xyz, *, stride: int = 1) -> PathEvaluation:
    """Judge the polyline ``xyz`` (N, 3) in ``world`` (engine.world.World).

    The polyline is taken as given (vertices are the samples of every vertex-wise
    constraint); sample it densely (see :func:`densify`) with spacing at most the safety
    distance so that land checks at the vertices cannot miss a corner.

    ``stride`` m (default 1; must divide N - 1): time the path on the chords between
    every m-th sample (0, m, 2m, ..., N - 1: the timed vertices) and judge depth, land
    and obstacles at every sample, each passed at the time interpolated along its chord
    (:func:`sample_times`); docs/model.md, "Timed vertices". The search scores paths so
    (``PlannerSettings.time_stride``); the final check uses m = 1.
    """
    xyz = _check_xyz(xyz)
    stride = check_stride(xyz.shape[0], stride)
    veh = world.vehicle
    V = float(veh.speed_mps)
    k = segment_kinematics(xyz[::stride], world.current, V)
    dt = k["dt"]
    t = sample_times(np.concatenate([[0.0], np.cumsum(dt)]), dt, stride)
    # the yaw rate at every sample, on the sample-to-sample headings, each segment taking
    # 1/m of its chord's time: a turn between timed vertices is still seen
    psi_s = k["psi"] if stride == 1 else track_angles(np.diff(xyz, axis=0))[0]
    psi_dot = yaw_rates(psi_s, np.repeat(dt / stride, stride))

    z = xyz[:, 2]
    excess = {
        "depth": np.maximum(0.0, veh.depth_min_m - z) + np.maximum(0.0, z - veh.depth_max_m),
        "surge": np.maximum(0.0, k["u"] - veh.surge_max_mps)
        + np.maximum(0.0, veh.surge_min_mps - k["u"]),
        "sway": np.maximum(0.0, np.abs(k["v"]) - veh.sway_max_mps),
        "pitch": np.maximum(0.0, np.abs(k["theta"]) - veh.pitch_max_rad),
        "yaw_rate": np.maximum(0.0, np.abs(psi_dot) - veh.yaw_rate_max_rad_s),
        "land": np.maximum(0.0, veh.safety_distance_m - world.grid.clearance_at(xyz[:, :2])),
        "current": np.where(k["flyable"], 0.0, k["L"]),
    }
    obs = world.obstacles
    n_obs = 0 if obs is None else obs.n_obs
    if n_obs:
        oc, orad = obs.at(t)  # (N, n_obs, 2), (N, n_obs)
        dist = np.hypot(xyz[:, None, 0] - oc[..., 0], xyz[:, None, 1] - oc[..., 1])
        obstacle_excess = np.maximum(0.0, orad - dist)
    else:
        obstacle_excess = np.zeros((xyz.shape[0], 0))
    excess["obstacle"] = (obstacle_excess.max(axis=1) if n_obs
                          else np.zeros(xyz.shape[0]))
    excess = {name: excess[name] for name in CONSTRAINTS}
    max_violation = {name: float(a.max()) if a.size else 0.0 for name, a in excess.items()}
    obstacle_max = (obstacle_excess.max(axis=0) if obstacle_excess.shape[0]
                    else np.zeros(n_obs))

    wts = world.weights
    hits = (excess["land"] > 0) | (excess["obstacle"] > 0)
    n_hits = int(hits.sum())
    penalty = sum(getattr(wts, name) * float(excess[name].sum())
                  for name in CONSTRAINTS if name != "obstacle")
    penalty += wts.obstacle * float(obstacle_excess.sum()) + wts.hit * n_hits
    time_s = float(t[-1])
    return PathEvaluation(
        xyz=xyz, t=t, dt=dt, length_m=float(k["L"].sum()), time_s=time_s,
        ground_speed_mps=k["s"], psi=k["psi"], theta=k["theta"], u=k["u"], v=k["v"],
        w=k["w"], yaw_rate=psi_dot, flyable=k["flyable"], excess=excess,
        obstacle_excess=obstacle_excess, max_violation=max_violation,
        obstacle_max_violation=obstacle_max, n_hits=n_hits, penalty=float(penalty),
        cost=time_s + float(penalty),
        feasible=all(v == 0.0 for v in max_violation.values()), stride=stride)


def densify(xyz, max_step_m: float) -> np.ndarray:
    """Insert vertices so that no segment is longer than ``max_step_m``.

    Every original vertex is kept; a segment of length L is split into ceil(L / max_step)
    equal parts. Returns an (M, 3) array (M >= N).
    """
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim != 2 or xyz.shape[0] < 1:
        raise ValueError(f"path must be an (N, D) array, got shape {xyz.shape}")
    if not (np.isfinite(max_step_m) and max_step_m > 0):
        raise ValueError(f"max_step_m must be > 0, got {max_step_m}")
    if xyz.shape[0] == 1:
        return xyz.copy()
    L = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    n = np.maximum(1, np.ceil(L / max_step_m - 1e-12).astype(np.int64))
    seg = np.repeat(np.arange(len(L)), n)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    pts = xyz[seg] + frac[:, None] * (xyz[seg + 1] - xyz[seg])
    return np.vstack([pts, xyz[-1:]])
