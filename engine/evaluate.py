"""The path evaluator: docs/model.md to the letter. This NumPy code is the specification.

:func:`evaluate_paths` judges a batch of 3-D polylines at once: travel time in the
current (Eq. 11, exact crabbing kinematics), attitude and body velocities of every
segment (Eq. 2-5), the excess over every constraint of :data:`engine.constraints.
CONSTRAINTS` separately, the penalty and the cost (Eq. 12). It is also the NumPy fitness
of the search (``engine.fitness.numpy_population_cost``) and the twin the Taichi kernel
(``engine.kernel``) is tested against. :func:`evaluate_path` is a batch of one, and the
refinement, the final check and the reports use it.

Frame and units: NED metres (x north, y east, z depth down, origin at the chart's SW
corner), seconds, radians, m/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine import constraints as C
from engine.kinematics import body_velocities_cs, ground_speed, track_angles, wrap_angle

CONSTRAINTS = C.NAMES
"""Names of the constraints of Eq. 12 (the table's rows), the keys of ``excess`` and
``max_violation``."""


@dataclass(frozen=True, eq=False)
class _Judged:
    """What the evaluator finds for a path (one, or a batch with a leading axis)."""

    xyz: np.ndarray
    t: np.ndarray
    dt: np.ndarray
    length_m: object
    time_s: object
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
    n_hits: object
    penalty: object
    cost: object


@dataclass(frozen=True, eq=False)
class PathEvaluation(_Judged):
    """A path judged by the world model (docs/model.md). Shapes for N vertices.

    With ``stride`` m > 1 (:func:`evaluate_path`) the segment-wise arrays belong to the
    n = (N - 1) / m + 1 timed vertices (samples 0, m, 2m, ...): read N-1 below as n-1;
    the sample-wise ones (t, depth, land, obstacle) keep N, and the yaw rate keeps N-2
    (it is judged at every sample, on the sample-to-sample headings).

    Attributes:
        xyz: (N, 3) the vertices (NED metres).
        t: (N,) time at each vertex (s), t[0] = 0.
        dt: (N-1,) segment times (s).
        length_m: 3-D length of the timed polyline (m).
        time_s: travel time T = t[-1] (Eq. 11).
        ground_speed_mps: (N-1,) ground speed s along each segment (0.1 V where unflyable).
        psi, theta: (N-1,) heading and pitch of each segment (rad).
        u, v, w: (N-1,) surge, sway, heave (m/s), water-referenced, body frame.
        yaw_rate: (N-2,) heading rate at the interior vertices (rad/s).
        flyable: (N-1,) bool, False where the current cannot be overcome.
        excess: name -> non-negative excess per place the constraint is judged (the
            table's ``where``): depth, land, obstacle (N,) (obstacle: the intrusions into
            every obstacle at that vertex, summed), surge, sway, pitch, current (N-1,),
            yaw_rate (N-2,).
        obstacle_excess: (N, n_obs) intrusion into every obstacle at every vertex (m).
        n_hits: number of vertices with land or obstacle excess > 0.
        penalty: sum_k eps_k sum excess_k + eps_hit n_hits.
        cost: time_s + penalty (Eq. 12).
        max_violation: name -> largest excess (0.0 if none).
        obstacle_max_violation: (n_obs,) largest intrusion per obstacle.
        feasible: no hard constraint is violated (every hard max_violation is 0).
        stride: m, the samples per timed segment (1: every vertex is timed).
    """

    max_violation: dict = None  # type: ignore[assignment]
    obstacle_max_violation: np.ndarray = None  # type: ignore[assignment]
    feasible: bool = False
    stride: int = 1


@dataclass(frozen=True, eq=False)
class PathBatch(_Judged):
    """P paths of N vertices judged at once: :class:`PathEvaluation`'s arrays with a
    leading axis P (``length_m``, ``time_s``, ``n_hits``, ``penalty``, ``cost``: (P,)).
    :meth:`member` gives one path's :class:`PathEvaluation`."""

    stride: int = 1

    def member(self, i: int) -> PathEvaluation:
        """Path ``i`` of the batch as a :class:`PathEvaluation`."""
        excess = {name: a[i] for name, a in self.excess.items()}
        max_violation = {name: float(a.max()) if a.size else 0.0 for name, a in excess.items()}
        obs = self.obstacle_excess[i]
        return PathEvaluation(
            xyz=self.xyz[i], t=self.t[i], dt=self.dt[i], length_m=float(self.length_m[i]),
            time_s=float(self.time_s[i]), ground_speed_mps=self.ground_speed_mps[i],
            psi=self.psi[i], theta=self.theta[i], u=self.u[i], v=self.v[i], w=self.w[i],
            yaw_rate=self.yaw_rate[i], flyable=self.flyable[i], excess=excess,
            obstacle_excess=obs, max_violation=max_violation,
            obstacle_max_violation=obs.max(axis=0) if obs.shape[0] else np.zeros(obs.shape[1]),
            n_hits=int(self.n_hits[i]), penalty=float(self.penalty[i]),
            cost=float(self.cost[i]),
            feasible=all(max_violation[name] == 0.0 for name in C.HARD), stride=self.stride)


def _check_xyz(xyz) -> np.ndarray:
    """(P, N, 3) float array of finite vertices (an (N, 3) path is a batch of one)."""
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim == 2:
        xyz = xyz[None]
    if xyz.ndim != 3 or xyz.shape[2] != 3 or xyz.shape[1] < 2:
        raise ValueError(f"path must be an (N >= 2, 3) array of x, y, z (or a (P, N, 3) "
                         f"batch), got shape {xyz.shape}")
    if not np.isfinite(xyz).all():
        p, k, _ = np.argwhere(~np.isfinite(xyz))[0]
        raise ValueError(f"path vertex {k} is not finite: {xyz[p, k].tolist()}")
    return xyz


def segment_kinematics(xyz, current, V) -> dict:
    """Per-segment kinematics of polylines ``xyz`` (..., n, 3) (docs/model.md, "Path,
    kinematics and time"); segment arrays have shape (..., n - 1).

    Returns a dict with L, e (..., 3), c (..., 2) (current at the midpoints), s, flyable,
    dt, psi, theta, u, v, w. A zero-length segment takes its direction from the kept
    heading (and theta = 0) and has dt = 0. The current is looked up at each segment's
    midpoint (x, y, z) (``CurrentField.sample``), at the time the vehicle enters the
    segment: for a field that varies in time the segments are timed in order along the
    path (t_0 = 0, t_{k+1} = t_k + dt_k; docs/model.md, "Time- and depth-varying
    current"); a steady field needs no time.
    """
    xyz = np.asarray(xyz, dtype=float)
    d = np.diff(xyz, axis=-2)
    L = np.sqrt(np.sum(d * d, axis=-1))
    psi, theta = track_angles(d)
    cp, sp, ct, st = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta)
    pos = (L > 0)[..., None]
    if pos.all():
        e = d / L[..., None]
    else:  # the track frame's axis (kinematics.track_directions)
        e = np.where(pos, d / np.where(pos, L[..., None], 1.0),
                     np.stack([cp * ct, sp * ct, -st], axis=-1))
    mid = 0.5 * (xyz[..., 1:, :] + xyz[..., :-1, :])
    if current is None:
        c = np.zeros(mid.shape[:-1] + (2,))
    elif getattr(current, "steady", True):
        c = current.sample(mid[..., :2], z=mid[..., 2])
    else:  # the time of passage is known only in order along the path
        c = np.empty(mid.shape[:-1] + (2,))
        t = np.zeros(mid.shape[:-2])
        for k in range(mid.shape[-2]):
            c[..., k, :] = current.sample(mid[..., k, :2], z=mid[..., k, 2], t=t)
            s_k, _ = ground_speed(e[..., k, :], c[..., k, :], V)
            t = t + L[..., k] / s_k
    s, flyable = ground_speed(e, c, V)
    dt = L / s
    u, v, w = body_velocities_cs(cp, sp, ct, st, s, e, c)
    # where flyable |(u, v, w)| = V exactly, so u <= V: keep rounding from exceeding it
    u = np.where(flyable, np.minimum(u, V), u)
    return {"L": L, "e": e, "c": c, "s": s, "flyable": flyable, "dt": dt, "psi": psi,
            "theta": theta, "u": u, "v": v, "w": w}


def yaw_rates(psi, dt) -> np.ndarray:
    """Yaw rate at interior vertices along the last axis: wrap(psi_k - psi_{k-1}) /
    (0.5 (dt_{k-1} + dt_k)); 0 where that denominator is 0 (two zero-length segments).
    psi, dt: (..., n) -> (..., n - 1)."""
    psi = np.asarray(psi, dtype=float)
    dt = np.asarray(dt, dtype=float)
    if psi.shape[-1] < 2:
        return np.zeros(psi.shape[:-1] + (0,))
    dpsi = wrap_angle(np.diff(psi, axis=-1))
    den = 0.5 * (dt[..., :-1] + dt[..., 1:])
    return np.divide(dpsi, den, out=np.zeros_like(dpsi), where=den > 0)


def check_stride(n_samples: int, stride) -> int:
    """``stride`` as an int, checked: >= 1 and dividing ``n_samples - 1``; ValueError
    otherwise."""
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


def obstacle_intrusions(obstacles, xyz, t, static_radii=None) -> np.ndarray:
    """How deep each vertex lies inside each obstacle at its time of passage:
    max(0, R_j(t) - |p - o_j(t)|), xyz (..., N, 3), t (..., N) -> (..., N, n_obs) (m).

    ``static_radii`` (n_obs,): a collision radius per obstacle replacing the table's for
    the whole horizon (the search's redrawn uncertain radii), NaN where the table applies.
    """
    n_obs = 0 if obstacles is None else obstacles.n_obs
    if not n_obs:
        return np.zeros(np.shape(t) + (0,))
    oc, orad = obstacles.at(t)  # (..., N, n_obs, 2), (..., N, n_obs)
    if static_radii is not None:
        sr = np.asarray(static_radii, dtype=float).reshape(n_obs)
        orad = np.where(np.isfinite(sr), np.maximum(sr, 0.0), orad)
    dist = np.hypot(xyz[..., :, None, 0] - oc[..., 0], xyz[..., :, None, 1] - oc[..., 1])
    return np.maximum(0.0, orad - dist)


def evaluate_paths(world, xyz, *, stride: int = 1, static_radii=None) -> PathBatch:
    """Judge the polylines ``xyz`` (P, N, 3) (or one (N, 3)) in ``world``
    (engine.world.World): a :class:`PathBatch`.

    The polylines are taken as given (vertices are the samples of every vertex-wise
    constraint); sample them densely (see :func:`densify`) with spacing at most the safety
    distance so that land checks at the vertices cannot miss a corner.

    ``stride`` m (default 1; must divide N - 1): time the paths on the chords between
    every m-th sample (0, m, 2m, ..., N - 1: the timed vertices) and judge depth, land
    and obstacles at every sample, each passed at the time interpolated along its chord
    (:func:`sample_times`), and the yaw rate at every interior sample on the
    sample-to-sample headings, each segment taking 1/m of its chord's time (docs/model.md,
    "Timed chords"). The search scores paths so (``PlannerSettings.time_stride``); the
    final check uses m = 1. ``static_radii``: see :func:`obstacle_intrusions`.

    With a seafloor (``world.seafloor``) the depth row's upper limit at each sample is
    the seafloor's, ``world.seafloor.at(x, y)`` (already <= depth_max; docs/model.md).

    Raises ValueError for a malformed or non-finite path or a stride that does not divide
    N - 1.
    """
    xyz = _check_xyz(xyz)
    stride = check_stride(xyz.shape[1], stride)
    veh, wts = world.vehicle, world.weights
    V = float(veh.speed_mps)
    k = segment_kinematics(xyz[:, ::stride], world.current, V)
    dt = k["dt"]
    t = sample_times(np.concatenate([np.zeros((xyz.shape[0], 1)), np.cumsum(dt, axis=1)],
                                    axis=1), dt, stride)
    # the yaw rate at every sample, on the sample-to-sample headings, each segment taking
    # 1/m of its chord's time: a turn between timed vertices is still seen
    psi_s = k["psi"] if stride == 1 else track_angles(np.diff(xyz, axis=1))[0]
    psi_dot = yaw_rates(psi_s, np.repeat(dt / stride, stride, axis=1))
    intrusion = obstacle_intrusions(world.obstacles, xyz, t, static_radii)

    # the quantity each row of the constraint table bounds, where the row judges it (a
    # row without one here is a KeyError naming it)
    quantity = {
        "depth": xyz[..., 2],
        "surge": k["u"],
        "sway": np.abs(k["v"]),
        "pitch": np.abs(k["theta"]),
        "yaw_rate": np.abs(psi_dot),
        "land": world.grid.clearance_at(xyz[..., :2]),
        "obstacle": intrusion.sum(axis=-1),
        "current": np.where(k["flyable"], 0.0, k["L"]),
    }
    # a per-sample upper bound replacing a row's: the seafloor's depth limit
    floor = getattr(world, "seafloor", None)
    upper = {} if floor is None else {"depth": floor.at(xyz[..., :2])}
    excess = {c.name: c.excess(quantity[c.name], veh, upper.get(c.name))
              for c in C.CONSTRAINTS}
    hits = np.zeros(xyz.shape[:2], dtype=bool)
    for c in C.CONSTRAINTS:
        if c.hit:
            hits |= excess[c.name] > 0
    n_hits = hits.sum(axis=1)
    penalty = sum(wts.of(c.name) * excess[c.name].sum(axis=1) for c in C.CONSTRAINTS)
    penalty = penalty + wts.hit * n_hits
    time_s = t[:, -1]
    return PathBatch(
        xyz=xyz, t=t, dt=dt, length_m=k["L"].sum(axis=1), time_s=time_s,
        ground_speed_mps=k["s"], psi=k["psi"], theta=k["theta"], u=k["u"], v=k["v"],
        w=k["w"], yaw_rate=psi_dot, flyable=k["flyable"], excess=excess,
        obstacle_excess=intrusion, n_hits=n_hits, penalty=penalty, cost=time_s + penalty,
        stride=stride)


def evaluate_path(world, xyz, *, stride: int = 1, static_radii=None) -> PathEvaluation:
    """Judge the polyline ``xyz`` (N, 3) in ``world``: :func:`evaluate_paths` for a batch
    of one, as a :class:`PathEvaluation`."""
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim != 2:
        raise ValueError(f"path must be an (N >= 2, 3) array of x, y, z, got shape {xyz.shape}")
    return evaluate_paths(world, xyz, stride=stride, static_radii=static_radii).member(0)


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
