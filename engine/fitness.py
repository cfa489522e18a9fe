"""Population fitness: the cost of docs/model.md for a whole DE generation at once.

A member (genome) is the flat free control points ``[x1, y1, z1, ...]``; its path is the
clamped B-spline sampled at the rows of a fixed basis matrix B (n_samples, n_ctrl)
(engine/bspline.py), and the samples are the vertices of the polyline judged by the
model: midpoint current per segment, exact ground speed, the unflyable rule, time of
passage by a prefix sum, the excesses of Eq. 12 at vertices/segments, obstacles at the
time each vertex is passed, cost = T + penalty.

Two implementations of the same numbers:

* :class:`TaichiFitness` -- one Taichi kernel launch per call (per generation), one
  parallel loop over the members, each member's samples walked once in order (the time
  of passage is a running sum, so obstacles are judged at it in the same pass).
* :func:`numpy_batch_cost` -- its NumPy twin, vectorised over the population (the
  specification of the kernel; it is itself checked against ``engine.evaluate``).

:func:`numpy_population_cost` is the NumPy fitness: the twin, or with ``per_member=True``
``engine.evaluate.evaluate_path`` called once per member (the baseline a user would
write).

Uncertain static radii (``PlannerSettings.static_radius_mode``): "fixed" judges static
obstacles by the table's radius + k sigma; "redraw" gives every static obstacle the radius
nominal + N(0, sigma) (clipped at 0), drawn afresh each generation from the search's
Generator (the paper's "uncertain radius varied iteratively"). Both implementations take
the drawn radii as ``static_radii`` (n_obs,), NaN where the table applies.
"""



import numpy as np

from engine.bspline import control_polygon, spline_samples
from engine.evaluate import check_stride, sample_times
from engine.kinematics import UNFLYABLE_SPEED_FRACTION


def path_samples(X, start, goal, basis) -> np.ndarray:
    """Spline samples of flat genomes: X (P, 3 n_free) -> (P, n_samples, 3)."""
    return spline_samples(basis, control_polygon(start, goal, np.atleast_2d(X)))


def _bilinear(f, x0, y0, dx, dy, x, y):
    """Clamped bilinear interpolation of node array f (nx, ny) (model.md index rules)."""
    nx, ny = f.shape
    fi = np.clip((x - x0) / dx, 0.0, nx - 1.0)
    fj = np.clip((y - y0) / dy, 0.0, ny - 1.0)
    i0 = np.minimum(np.floor(fi).astype(np.int64), max(nx - 2, 0))
    j0 = np.minimum(np.floor(fj).astype(np.int64), max(ny - 2, 0))
    i1 = np.minimum(i0 + 1, nx - 1)
    j1 = np.minimum(j0 + 1, ny - 1)
    ti, tj = fi - i0, fj - j0
    return ((1 - ti) * (1 - tj) * f[i0, j0] + (1 - ti) * tj * f[i0, j1]
            + ti * (1 - tj) * f[i1, j0] + ti * tj * f[i1, j1])


def _kept_headings(d):
    """Headings atan2(dy, dx) of segments d (P, n, 3); one with no horizontal extent keeps
    the previous segment's (0 for the first)."""
    psi = np.arctan2(d[..., 1], d[..., 0])
    has = np.hypot(d[..., 0], d[..., 1]) > 0.0
    if not has.all():
        idx = np.maximum.accumulate(np.where(has, np.arange(psi.shape[1]), -1), axis=1)
        psi = np.where(idx >= 0, np.take_along_axis(psi, np.maximum(idx, 0), axis=1), 0.0)
    return psi


def _wrap(a):
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def sparse_basis(basis) -> tuple[np.ndarray, np.ndarray]:
    """The banded form of a B-spline basis matrix: (first (S,) int32, weights (S, w)).

    A clamped B-spline sample of order K depends on K consecutive control points only, so
    row s of ``basis`` is zero outside columns ``first[s] .. first[s] + w - 1`` (w = the
    widest band, K for a spline): ``basis[s, first[s] + m] = weights[s, m]``. Exact (the
    entries are copied, not recomputed); a dense matrix with no band gives w = n_ctrl.
    """
    B = np.asarray(basis, dtype=np.float64)
    S, K = B.shape
    nz = B != 0.0
    any_nz = nz.any(axis=1)
    first = np.where(any_nz, np.argmax(nz, axis=1), 0)
    last = np.where(any_nz, K - 1 - np.argmax(nz[:, ::-1], axis=1), 0)
    w = int(max(1, (last - first + 1).max()))
    first = np.minimum(first, K - w).astype(np.int32)
    cols = first[:, None] + np.arange(w)[None, :]
    weights = np.take_along_axis(B, cols, axis=1)
    return first, np.ascontiguousarray(weights)


# Member-samples (P x n_samples) from which the CPU backend's default is to run a call over
# the threads: below it one thread is faster, because a parallel launch wakes the pool's
# threads, asleep again after the DE's own work between generations. Measured here with
# plan_path on benoits-a (229 samples): one thread takes 0.64x the search time at P = 100,
# 0.71x at 200, 0.90x at 400, 1.07x at 800.
AUTO_PARALLEL_WORK = 160_000


def chord_reach_weights(basis, stride: int) -> np.ndarray:
    """How far a chord's samples can lie from its first vertex, per control-polygon leg.

    With sample s = sum_k B[s, k] P_k and rows of B summing to 1,
    p(s') - p(s) = sum_i (T[s', i] - T[s, i]) (P_{i+1} - P_i), T[s, i] = sum_{k > i} B[s, k];
    so for chord c (samples c m .. c m + m, m = ``stride``) every sample lies within
    sum_i W[c, i] |P_{i+1} - P_i| of sample c m in any norm, W[c, i] = max_j
    |T[c m + j, i] - T[c m, i]|. Returns W: (n_chords, n_ctrl - 1).
    """
    B = np.asarray(basis, dtype=np.float64)
    S, K = B.shape
    m = int(stride)
    n_seg = (S - 1) // m
    T = np.cumsum(B[:, ::-1], axis=1)[:, ::-1][:, 1:]  # T[s, i] = sum_{k > i} B[s, k]
    idx = np.arange(n_seg)[:, None] * m + np.arange(m + 1)[None, :]  # (n_seg, m + 1)
    d = np.abs(T[idx] - T[idx[:, :1]])  # (n_seg, m + 1, K - 1)
    return np.ascontiguousarray(d.max(axis=1))


def draw_static_radii(tracks, rng: np.random.Generator) -> np.ndarray:
    """"redraw" mode: nominal + N(0, sigma) (>= 0) for static obstacles, NaN for moving."""
    r = np.full(tracks.n_obs, np.nan)
    st = np.asarray(tracks.is_static, bool)
    draw = rng.normal(0.0, 1.0, int(st.sum()))
    r[st] = np.maximum(tracks.nominal_radius[st] + tracks.sigma[st] * draw, 0.0)
    return r


def numpy_batch_cost(world, xyz, *, static_radii=None, stride: int = 1) -> dict:
    """The model's cost of a batch of polylines, vectorised: xyz (P, N, 3); ``stride``:
    timed on every stride-th sample (``engine.evaluate.evaluate_path``).

    Returns a dict of (P,) arrays: ``cost``, ``penalty``, ``time_s``, ``n_hits``.
    The NumPy twin of :class:`TaichiFitness` (same formulas, same order of operations).
    """
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim == 2:
        xyz = xyz[None]
    veh, wts, grid, cur, obs = world.vehicle, world.weights, world.grid, world.current, world.obstacles
    V = float(veh.speed_mps)
    res = grid.meters_per_pixel
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    stride = check_stride(xyz.shape[1], stride)
    # samples: depth and land
    depth_ex = np.maximum(0.0, veh.depth_min_m - z) + np.maximum(0.0, z - veh.depth_max_m)
    clr = _bilinear(grid.clearance_north_up, 0.5 * res, 0.5 * res, res, res, x, y)
    land_ex = np.maximum(0.0, veh.safety_distance_m - clr)
    # segments between the timed vertices: length, direction, midpoint current, ground speed
    vert = xyz[:, ::stride]
    d = np.diff(vert, axis=1)
    L = np.sqrt(np.sum(d * d, axis=-1))
    horiz = np.hypot(d[..., 0], d[..., 1])
    psi = _kept_headings(d)
    theta = np.arctan2(-d[..., 2], horiz)
    cp, sp, ct, st = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta)
    # unit direction; a zero-length segment takes the track frame's (the kept heading)
    pos = (L > 0)[..., None]
    e = np.where(pos, d / np.where(pos, L[..., None], 1.0),
                 np.stack([cp * ct, sp * ct, -st], axis=-1))
    mid = 0.5 * (vert[:, 1:] + vert[:, :-1])
    cn = _bilinear(cur.u_north, cur.x0, cur.y0, cur.dx, cur.dy, mid[..., 0], mid[..., 1])
    ce = _bilinear(cur.v_east, cur.x0, cur.y0, cur.dx, cur.dy, mid[..., 0], mid[..., 1])
    cdot = cn * e[..., 0] + ce * e[..., 1]
    disc = V * V - (cn * cn + ce * ce - cdot * cdot)
    s = cdot + np.sqrt(np.maximum(disc, 0.0))
    fly = (disc >= 0.0) & (s > 0.0)
    s = np.where(fly, s, UNFLYABLE_SPEED_FRACTION * V)
    dt = L / s
    t = sample_times(np.concatenate([np.zeros((xyz.shape[0], 1)), np.cumsum(dt, axis=1)],
                                    axis=1), dt, stride)
    # body velocities (u, v, w) = R(psi, theta)^T (s e - c)
    wx, wy, wz = s * e[..., 0] - cn, s * e[..., 1] - ce, s * e[..., 2]
    u = cp * ct * wx + sp * ct * wy - st * wz
    u = np.where(fly, np.minimum(u, V), u)  # |(u, v, w)| = V: no rounding above it
    v = -sp * wx + cp * wy
    surge_ex = np.maximum(0.0, u - veh.surge_max_mps) + np.maximum(0.0, veh.surge_min_mps - u)
    sway_ex = np.maximum(0.0, np.abs(v) - veh.sway_max_mps)
    pitch_ex = np.maximum(0.0, np.abs(theta) - veh.pitch_max_rad)
    cur_ex = np.where(fly, 0.0, L)
    # the yaw rate at every sample: sample-to-sample headings, dt of the chord / m
    psi_y = psi if stride == 1 else _kept_headings(np.diff(xyz, axis=1))
    dt_y = np.repeat(dt / stride, stride, axis=1)
    den = 0.5 * (dt_y[:, :-1] + dt_y[:, 1:])
    dpsi = _wrap(psi_y[:, 1:] - psi_y[:, :-1])
    rate = np.divide(dpsi, den, out=np.zeros_like(dpsi), where=den > 0)
    yaw_ex = np.maximum(0.0, np.abs(rate) - veh.yaw_rate_max_rad_s)
    # obstacles at the time of passage
    if obs.n_obs:
        oc, orad = obs.at(t)  # (P, N, n_obs, 2), (P, N, n_obs)
        if static_radii is not None:
            sr = np.asarray(static_radii, float).reshape(obs.n_obs)
            orad = np.where(np.isfinite(sr), sr, orad)
        dist = np.hypot(x[..., None] - oc[..., 0], y[..., None] - oc[..., 1])
        obs_ex = np.maximum(0.0, orad - dist).sum(axis=-1)
    else:
        obs_ex = np.zeros_like(x)
    hits = ((land_ex > 0) | (obs_ex > 0)).sum(axis=1)
    penalty = (wts.depth * depth_ex.sum(1) + wts.land * land_ex.sum(1)
               + wts.obstacle * obs_ex.sum(1) + wts.surge * surge_ex.sum(1)
               + wts.sway * sway_ex.sum(1) + wts.pitch * pitch_ex.sum(1)
               + wts.current * cur_ex.sum(1) + wts.yaw_rate * yaw_ex.sum(1)
               + wts.hit * hits)
    T = t[:, -1]
    return {"cost": T + penalty, "penalty": penalty, "time_s": T, "n_hits": hits}


def numpy_population_cost(world, start, goal, X, basis, *, static_radii=None,
                          per_member: bool = False, stride: int = 1
                          ) -> tuple[np.ndarray, np.ndarray]:
    """NumPy fitness of a population X (P, 3 n_free) -> (cost (P,), penalty (P,)).

    ``per_member=False``: the vectorised twin :func:`numpy_batch_cost`. ``per_member=True``:
    ``engine.evaluate.evaluate_path`` on each member's samples in turn (static radii
    redrawn through ``ObstacleTracks.with_static_radii``).
    """
    xyz = path_samples(X, start, goal, basis)
    if not per_member:
        out = numpy_batch_cost(world, xyz, static_radii=static_radii, stride=stride)
        return out["cost"], out["penalty"]
    from dataclasses import replace

    from engine.evaluate import evaluate_path

    w = world
    if static_radii is not None and world.obstacles.n_obs:
        sr = np.asarray(static_radii, float)[np.asarray(world.obstacles.is_static, bool)]
        w = replace(world, obstacles=world.obstacles.with_static_radii(sr))
    ev = [evaluate_path(w, p, stride=stride) for p in xyz]
    return np.array([e.cost for e in ev]), np.array([e.penalty for e in ev])


class TaichiFitness:
    """Batched population cost in one Taichi kernel launch (CPU by default).

    Built once per (world, start, goal, basis): the clearance (north-up), the current
    nodes, the basis matrix and the obstacle tables live in Taichi fields; the population
    is copied into a preallocated float64 buffer per population size and the results
    come back in another (returned as a fresh copy). Needs Taichi initialised
    (``engine.backend.init_taichi``) with f64 as the default float.

    Launch: the ordinary Taichi call ``kernel(X, radii, out, spread)`` spends ~80 us a
    launch on this machine in Python argument handling (the kernel proper: ~0.5 ms at
    P = 100, 229 samples in chords of 4), so after the first call for a population size the compiled
    kernel is launched directly with a launch context bound once to that size's buffers
    (Taichi 1.7 internals; any failure to set it up falls back to the ordinary call, and
    ``fast_launch = False`` forces the ordinary call; the numbers are the same bit for
    bit, see tests/test_fitness.py). The buffers are shared between calls: one instance
    is not to be called from several threads at once.

    Args:
        world: engine.world.World.
        start, goal: (3,) fixed end points.
        basis: (n_samples, n_ctrl) B-spline basis (engine.bspline.clamped_basis).
        parallel: run members in parallel over the threads (True) or on the calling
            thread (False); None (default) picks per population size: on the CPU backend
            one thread below ``AUTO_PARALLEL_WORK`` member-samples (P x n_samples), the
            threads above it; on a GPU always parallel. Each choice compiles its kernel
            on first use; the numbers are the same either way.
        min_iterations: the members are spread over a parallel loop of at least this many
            iterations (member p at iteration p x spread), see "Why this shape".
        sparse: use the banded form of the basis (:func:`sparse_basis`: each sample from
            its K = 4 control points, ``first[s] .. first[s] + 3``) instead of the dense
            row; the same numbers (exact zeros dropped from the same sums). Default
            (None): banded from 8 control points on.
        lanes: members walked in step by one loop iteration (a group), their arithmetic
            written as L-wide vectors (see "Layout"); the numbers do not depend on it.
        stride: m, samples per timed chord (``engine.evaluate.evaluate_path``'s
            ``stride``; docs/model.md, "Timed chords"); must divide n_samples - 1.

    Call: ``fitness(X (P, 3 (n_ctrl - 2)), static_radii=None, bound=None) -> (cost (P,),
    penalty (P,))``; :meth:`evaluate` also returns the travel time and hit count. With a
    ``bound`` (the parents' costs, in DE) a member stops once it is sure to exceed it
    (see :meth:`__call__`; the DE's decisions, and so its path, do not change).

    Layout: one kernel, one parallel loop over groups of ``lanes`` members; each group
    walks its chords once, in order, carrying the last vertex, heading, time and lookup
    bounds in registers: at chord c, the vertex sample (c+1) m (B @ ctrl), the chord's
    midpoint current, exact ground speed, the unflyable rule, body velocities and the
    then each of its samples (B @ ctrl) with its yaw rate (on the sample-to-sample
    headings, each segment taking 1/m of the chord's time) and its depth, land and
    obstacle terms at its time of passage (interpolated along the chord). Algebraically
    the same numbers as :func:`numpy_batch_cost`, written without trigonometry: the
    track frame's cos/sin(psi) are the horizontal direction (carried over a vertical
    chord), cos/sin(theta) = horiz/L, -dz/L, and wrap(psi_k - psi_{k-1}) = atan2(cross,
    dot) of consecutive headings; the two atan2 run only where an excess is possible
    (|dz| > tan(theta_max) horiz; cos(dpsi) below a bound of cos(limit x mean dt)), the
    surge is e . w (the track axis is e for every chord), and a static obstacle (a
    constant row of the table) is a baked-in centre and radius. Two lookups are skipped
    where a bound proves there is no excess, so the numbers do not change: the
    clearance is looked up only where the last looked-up value minus kx |dx| + ky |dy|
    since (the bilinear field's Lipschitz constants along x and y, measured from the
    field: 1 for a distance field) is not above the safety distance, and a moving
    obstacle's table only where the gap to its edge at the last lookup, minus the
    distance moved (|dx| + |dy|) and (its top speed + growth) x the time elapsed, is not
    above 0 (in open water most samples need neither).
    Early stop: with a ``bound`` per member (in the planner the parents' costs) a group
    leaves its chord loop once every lane's cost so far is above its bound; every term
    is >= 0, so greedy selection (Eq. 10) decides exactly as with the full cost. Most
    losing trials lose by a little, so they stop late: measured on benoits-a, ~88 % of
    late trials stop, having walked ~86 % of their path; a plan is ~9 % faster.
    Lanes: a member's chain of square roots and divisions is serial; two members side
    by side (``lanes=2``, the default) give the CPU two independent chains and LLVM
    2-wide vector code (measured with tools/bench_kernels: 2 lanes ~20 % less CPU time
    than 1; 4 lanes a little less again but 2-3 x the compile time, so 2).
    Why this shape: on the CPU backend every parallel task of a kernel costs ~0.1 ms of
    thread wake-up here, so one pass beats one loop per stage. Taichi 1.7's CPU range-for
    runs a loop of a few hundred iterations on one thread whatever ``block_dim`` says
    (measured: 100 or 256 iterations of heavy work, block_dim 1 or adaptive: CPU time =
    wall time; 1024 iterations: 1.8-2x) and splits a longer one into contiguous shares,
    so the G = ceil(P / lanes) groups sit at iterations 0, spread, 2 spread, ... of a
    loop of G x spread >= ``min_iterations`` (1024) iterations and both threads get half of them
    (100 members of 3300 square roots each: 3.0 -> 1.65 ms a call). On this kernel the
    two vCPUs of the development machine give 1.3-1.4x at most (P = 800-1600), and
    nothing at P = 100: in a plan, where the DE's NumPy work between launches lets the
    pool's threads fall asleep, waking them costs more than the second thread saves, so
    by default a population that small runs on the calling thread (``parallel``,
    ``AUTO_PARALLEL_WORK``).
    Floats are f64: in f32 a position 10 km from the origin has millimetre resolution,
    so a 5 m segment's length would carry ~1e-4 relative error, above the 1e-5 the
    tests hold the kernel to.
    """

    def __init__(self, world, start, goal, basis, *, parallel: bool | None = None,
                 min_iterations: int = 1024, sparse: bool | None = None, lanes: int = 2,
                 stride: int = 1):
        import taichi as ti

        self._ti = ti
        basis = np.ascontiguousarray(np.asarray(basis, dtype=np.float64))
        if basis.ndim != 2 or basis.shape[0] < 2 or basis.shape[1] < 3:
            raise ValueError(f"basis must be (n_samples >= 2, n_ctrl >= 3), got {basis.shape}")
        self.S, self.K = basis.shape
        if int(stride) < 1 or (self.S - 1) % int(stride):
            raise ValueError(f"stride must be >= 1 and divide n_samples - 1 = {self.S - 1}, "
                             f"got {stride}")
        self.parallel = None if parallel is None else bool(parallel)
        self.min_iterations = int(min_iterations)
        self.lanes = int(lanes)
        self.stride = int(stride)
        if self.lanes < 1:
            raise ValueError(f"lanes must be >= 1, got {lanes}")
        self.D = 3 * (self.K - 2)
        self.world = world
        self.start = np.asarray(start, float).reshape(3)
        self.goal = np.asarray(goal, float).reshape(3)
        f64 = ti.f64
        grid, cur, obs = world.grid, world.current, world.obstacles
        self.basis = basis
        first, weights = sparse_basis(basis)
        # the banded form (4 weights per sample for a cubic) where it saves work: by
        # default from 8 control points on (measured: with 7 the dense row of register
        # values is ~3 % faster than the band's indexed loads)
        if sparse is None:
            sparse = self.K >= 2 * weights.shape[1]
        self.sparse = bool(sparse) and weights.shape[1] < self.K
        self.band = weights.shape[1] if self.sparse else self.K
        self.B = ti.field(f64, shape=(self.S, self.band))
        self.B.from_numpy(weights if self.sparse else basis)
        self.first = ti.field(ti.i32, shape=(self.S,))
        self.first.from_numpy(first if self.sparse else np.zeros(self.S, np.int32))
        # per chord, the weights of each control-polygon leg in the reach of its samples
        rw = chord_reach_weights(basis, self.stride)
        self.reach_w = ti.field(f64, shape=rw.shape)
        self.reach_w.from_numpy(rw)
        self.ends = ti.field(f64, shape=(2, 3))
        self.ends.from_numpy(np.stack([self.start, self.goal]))
        H, W = grid.shape
        self.clr = ti.field(f64, shape=(H, W))
        self.clr.from_numpy(np.ascontiguousarray(grid.clearance_north_up, dtype=np.float64))
        nx, ny = cur.shape
        self.cu = ti.field(f64, shape=(nx, ny))
        self.cu.from_numpy(np.ascontiguousarray(cur.u_north, dtype=np.float64))
        self.cv = ti.field(f64, shape=(nx, ny))
        self.cv.from_numpy(np.ascontiguousarray(cur.v_east, dtype=np.float64))
        self.n_obs = int(obs.n_obs)
        no = max(self.n_obs, 1)
        n_t = int(obs.n_t)
        # moving obstacles' tables, (x, y, R) interleaved; static ones (constant rows) are
        # baked into the kernel as constants
        self.otab = ti.Vector.field(3, f64, shape=(no, n_t))
        if self.n_obs:
            self.otab.from_numpy(np.ascontiguousarray(
                np.concatenate([obs.center, obs.radius[..., None]], axis=-1), dtype=np.float64))
        self._no_override = np.full(no, -1.0)
        self.n_launches = 0
        self._slots: dict = {}
        self.fast_launch = True  # False: always the ordinary Taichi kernel call
        self._dims = (H, W, nx, ny, n_t)
        self._kernels: dict = {}  # parallel (bool) -> kernel, built on first use

    def _build(self, H, W, nx, ny, n_t, parallel):
        ti = self._ti
        S, K, n_obs = self.S, self.K, self.n_obs
        grid, cur, obs = self.world.grid, self.world.current, self.world.obstacles
        veh, wts = self.world.vehicle, self.world.weights
        # constants baked into the kernel
        res = float(grid.meters_per_pixel)
        V = float(veh.speed_mps)
        umin, umax = float(veh.surge_min_mps), float(veh.surge_max_mps)
        vmax, thmax = float(veh.sway_max_mps), float(veh.pitch_max_rad)
        rmax = float(veh.yaw_rate_max_rad_s)
        zmin, zmax = float(veh.depth_min_m), float(veh.depth_max_m)
        dsafe = float(veh.safety_distance_m)
        cx0, cy0, cdx, cdy = float(cur.x0), float(cur.y0), float(cur.dx), float(cur.dy)
        odt = float(obs.dt_s)
        # reciprocals: x * (1/dx) for x / dx (a last-bit difference in the cell weights)
        inv_res, inv_cdx, inv_cdy, inv_odt = 1.0 / res, 1.0 / cdx, 1.0 / cdy, 1.0 / odt
        w_depth, w_surge, w_sway = float(wts.depth), float(wts.surge), float(wts.sway)
        w_pitch, w_yaw, w_land = float(wts.pitch), float(wts.yaw_rate), float(wts.land)
        w_obs, w_cur, w_hit = float(wts.obstacle), float(wts.current), float(wts.hit)
        slow_V = float(UNFLYABLE_SPEED_FRACTION) * V
        B, first, ends, clr, cu, cv = self.B, self.first, self.ends, self.clr, self.cu, self.cv
        sparse, band = self.sparse, self.band
        otab = self.otab
        serial = not parallel
        # per obstacle: constant (static: centre and radius fixed over the table) or moving
        const, fixed = [], []
        for j in range(n_obs):
            c, r = obs.center[j], obs.radius[j]
            is_const = bool(np.all(c == c[:1]) and np.all(r == r[0]))
            const.append(is_const)
            fixed.append([float(c[0, 0]), float(c[0, 1]), float(r[0])])
        # per obstacle, how fast the gap to its edge can close by its own motion: the
        # largest centre speed plus the largest radius growth over the table (m/s)
        ospeed = []
        for j in range(n_obs):
            c, r = obs.center[j], obs.radius[j]
            v = np.linalg.norm(np.diff(c, axis=0), axis=1).max(initial=0.0) / odt
            gr = max(float(np.diff(r).max(initial=0.0)), 0.0) / odt
            ospeed.append(float(v + gr) * (1 + 1e-9) + 1e-12)
        ospeed = ospeed or [0.0]
        no = max(n_obs, 1)
        tan_thmax = float(np.tan(thmax)) if thmax < np.pi / 2 else float("inf")
        # Lipschitz constants of the bilinear clearance along x and y (the largest
        # neighbour difference per metre; 1 for a distance field), with a hair of slack,
        # and the skip threshold a little above the safety distance (rounding)
        cn_up = np.asarray(grid.clearance_north_up, dtype=np.float64)
        kx = float(np.abs(np.diff(cn_up, axis=0)).max(initial=0.0) / res) * (1 + 1e-9)
        ky = float(np.abs(np.diff(cn_up, axis=1)).max(initial=0.0) / res) * (1 + 1e-9)
        dsafe_skip = dsafe + 1e-6 * (1.0 + abs(dsafe))
        kmax = max(kx, ky)
        reach_w = self.reach_w

        @ti.func
        def cell(x, x0, inv_dx, n: ti.template()):
            """Clamped bilinear index along one axis: (i0, i1, weight); f >= 0, so the
            integer cast is the floor."""
            f = ti.min(ti.max((x - x0) * inv_dx, 0.0), n - 1.0)
            i0 = ti.min(ti.cast(f, ti.i32), ti.max(n - 2, 0))
            return i0, ti.min(i0 + 1, n - 1), f - i0

        @ti.func
        def blend(f: ti.template(), i0, i1, a, j0, j1, b):
            return ((1 - a) * (1 - b) * f[i0, j0] + (1 - a) * b * f[i0, j1]
                    + a * (1 - b) * f[i1, j0] + a * b * f[i1, j1])

        L = self.lanes
        m = self.stride
        n_seg = (S - 1) // m
        vec = ti.types.vector(L, ti.f64)
        ivec = ti.types.vector(L, ti.i32)
        omat = ti.types.matrix(no, L, ti.f64)

        @ti.func
        def lookup(f: ti.template(), i0, i1, a, j0, j1, b):
            """Bilinear values of a scalar field at L lanes' cells (the loads are per lane)."""
            r = vec(0.0)
            for l in ti.static(range(L)):
                r[l] = blend(f, i0[l], i1[l], a[l], j0[l], j1[l], b[l])
            return r

        @ti.func
        def spline_at(s, cx: ti.template(), cy: ti.template(), cz: ti.template()):
            """Sample s of the L lanes' splines: sum_k B[s, k] ctrl_k (Eq. 4)."""
            x, y, z = vec(0.0), vec(0.0), vec(0.0)
            if ti.static(sparse):  # the band: B[s, first + m] = weights[s, m]
                j = first[s]
                for mm in ti.static(range(band)):
                    b = B[s, mm]
                    for l in ti.static(range(L)):
                        x[l] += b * cx[j + mm, l]
                        y[l] += b * cy[j + mm, l]
                        z[l] += b * cz[j + mm, l]
            else:
                for k in ti.static(range(K)):
                    b = B[s, k]
                    for l in ti.static(range(L)):
                        x[l] += b * cx[k, l]
                        y[l] += b * cy[k, l]
                        z[l] += b * cz[k, l]
            return x, y, z

        @ti.func
        def moving_gap(j: ti.template(), x, y, ts, rv):
            """Gap |p - o(ts)| - R(ts) of one lane at (x, y) to moving obstacle j."""
            k0, k1, w = cell(ts, 0.0, inv_odt, n_t)
            o = (1.0 - w) * otab[j, k0] + w * otab[j, k1]
            r = o[2]
            if rv[j] >= 0.0:
                r = rv[j]
            return ti.sqrt((x - o[0]) * (x - o[0]) + (y - o[1]) * (y - o[1])) - r

        @ti.func
        def yaw_excess(c0, s0, c1, s1, mdt):
            """Weighted yaw-rate excess between unit headings (c0, s0) and (c1, s1) over
            mean time mdt: wrap(dpsi) / mdt, atan2 skipped where cos(dpsi) = dot >=
            1 - q^2/2 + q^4/24 >= cos(q), q = rate limit x mdt (then |dpsi| <= q)."""
            q2 = (rmax * mdt) * (rmax * mdt)
            dot = c0 * c1 + s0 * s1
            acc = vec(0.0)
            for l in ti.static(range(L)):
                if mdt[l] > 0.0 and dot[l] < 1.0 - 0.5 * q2[l] + q2[l] * q2[l] / 24.0:
                    dpsi = ti.atan2(c0[l] * s1[l] - s0[l] * c1[l], dot[l])
                    acc[l] = w_yaw * ti.max(0.0, ti.abs(dpsi / mdt[l]) - rmax)
            return acc

        @ti.func
        def check(x, y, z, ts, step, dts, clb, olb, rv):
            """The sample-wise terms at one sample (x, y, z) passed at time ts: depth,
            land and obstacles. ``step``, ``dts``: the L1 horizontal distance and the
            time since the previous sample; ``clb``/``olb``: the carried lower bounds on
            the clearance and on the moving obstacles' gaps.
            Returns (weighted excess, hit 0/1, clb, olb)."""
            acc = w_depth * (ti.max(0.0, zmin - z) + ti.max(0.0, z - zmax))
            land_ex = vec(0.0)
            for l in ti.static(range(L)):
                if clb[l] <= dsafe_skip:
                    i0, i1, a = cell(x[l], 0.5 * res, inv_res, H)
                    j0, j1, bb = cell(y[l], 0.5 * res, inv_res, W)
                    c_here = blend(clr, i0, i1, a, j0, j1, bb)
                    clb[l] = c_here
                    land_ex[l] = ti.max(0.0, dsafe - c_here)
            acc += w_land * land_ex
            hit = ti.select(land_ex > 0.0, 1, 0)
            if ti.static(n_obs > 0):
                osum = vec(0.0)
                for j in ti.static(range(n_obs)):
                    if ti.static(const[j]):
                        # a constant row: its centre, and its radius unless redrawn
                        r = fixed[j][2]
                        if rv[j] >= 0.0:
                            r = rv[j]
                        ddx, ddy = x - fixed[j][0], y - fixed[j][1]
                        d2 = ddx * ddx + ddy * ddy
                        for l in ti.static(range(L)):
                            if d2[l] < r * r:
                                osum[l] += r - ti.sqrt(d2[l])
                    else:
                        # moving: the gap to its edge, |p - o(t)| - R(t), falls by <= the
                        # distance moved + (speed + growth) x the time elapsed; looked up
                        # only where that bound from the last lookup reaches 0
                        for l in ti.static(range(L)):
                            olb[j, l] -= step[l] + ospeed[j] * dts[l]
                            if olb[j, l] <= 1e-6:  # the table's cell at ts
                                gap = moving_gap(j, x[l], y[l], ts[l], rv)
                                olb[j, l] = gap
                                if gap < 0.0:
                                    osum[l] -= gap
                acc += w_obs * osum
                hit = ti.max(hit, ti.select(osum > 0.0, 1, 0))
            return acc, hit, clb, olb

        @ti.kernel
        def kernel(X: ti.types.ndarray(dtype=ti.f64, ndim=2),
                   rover: ti.types.ndarray(dtype=ti.f64, ndim=1),
                   bound: ti.types.ndarray(dtype=ti.f64, ndim=1),
                   out: ti.types.ndarray(dtype=ti.f64, ndim=2), spread: ti.i32):
            # L members (lanes) per group, walked in step so that their dependency chains
            # interleave; group g runs at iteration g * spread of a loop of
            # n_groups * spread (see "Why this shape")
            ti.loop_config(serialize=serial)
            P = X.shape[0]
            for q in range(((P + L - 1) // L) * spread):
                if q % spread == 0:
                    g = q // spread
                    rv = ti.Vector.zero(ti.f64, no)  # redrawn radii (< 0: the table's)
                    for j in ti.static(range(n_obs)):
                        rv[j] = rover[j]
                    # the lanes' control polygons, in registers: (control point, lane)
                    cx = ti.Matrix.zero(ti.f64, K, L)
                    cy = ti.Matrix.zero(ti.f64, K, L)
                    cz = ti.Matrix.zero(ti.f64, K, L)
                    thr = vec(0.0)  # stop once the cost so far is above this (inf: never)
                    for l in ti.static(range(L)):
                        p = ti.min(g * L + l, P - 1)  # a short last group repeats a member
                        thr[l] = bound[p] * (1.0 + 1e-9) + 1e-9
                        cx[0, l], cy[0, l], cz[0, l] = ends[0, 0], ends[0, 1], ends[0, 2]
                        cx[K - 1, l], cy[K - 1, l], cz[K - 1, l] = ends[1, 0], ends[1, 1], ends[1, 2]
                        for k in ti.static(range(1, K - 1)):
                            cx[k, l] = X[p, 3 * (k - 1)]
                            cy[k, l] = X[p, 3 * (k - 1) + 1]
                            cz[k, l] = X[p, 3 * (k - 1) + 2]
                    # |dx| + |dy| of each control-polygon leg, and whether every control
                    # point lies in the depth limits (then so does the whole spline)
                    legs = ti.Matrix.zero(ti.f64, K - 1, L)
                    inside = ivec(1)
                    for l in ti.static(range(L)):
                        for k in ti.static(range(K - 1)):
                            legs[k, l] = (ti.abs(cx[k + 1, l] - cx[k, l])
                                          + ti.abs(cy[k + 1, l] - cy[k, l]))
                        for k in ti.static(range(K)):
                            if cz[k, l] < zmin or cz[k, l] > zmax:
                                inside[l] = 0
                    tot = vec(0.0)  # penalty
                    nh = ivec(0)  # samples with land or obstacle excess
                    clb = vec(-1e300)  # lower bound on the clearance here (none yet)
                    olb = omat(-1e300)  # lower bounds on the moving obstacles' gaps
                    t = vec(0.0)  # time of passage of the chord's first vertex
                    xf, yf, tf = vec(0.0), vec(0.0), vec(0.0)  # the last sample, its time
                    ch, sh = vec(1.0), vec(0.0)  # heading of the last chord (psi = 0 first)
                    # the yaw rate is judged at every sample, on the headings of the
                    # sample-to-sample segments: the last sample, its segment's heading
                    # and duration (dt of its chord / m)
                    px, py = vec(0.0), vec(0.0)
                    pch, psh, pdt = vec(1.0), vec(0.0), vec(0.0)
                    have_prev = 0
                    xv, yv, zv = spline_at(0, cx, cy, cz)  # the chord's first vertex
                    complete = 1  # 0: stopped early (the numbers are partial)
                    for c in range(n_seg):
                        # chord c, samples c m .. (c + 1) m: its time and kinematics
                        x, y, z = xv, yv, zv
                        xe, ye, ze = spline_at((c + 1) * m, cx, cy, cz)
                        dx, dy, dz = xe - x, ye - y, ze - z
                        hh = dx * dx + dy * dy
                        horiz = ti.sqrt(hh)
                        Ls = ti.sqrt(hh + dz * dz)  # not from horiz: both roots at once
                        pos = Ls > 0.0  # zero length: the kept heading
                        inv_L = 1.0 / ti.select(pos, Ls, 1.0)
                        ex = ti.select(pos, dx * inv_L, ch)
                        ey = ti.select(pos, dy * inv_L, sh)
                        ez = ti.select(pos, dz * inv_L, 0.0)
                        mi0, mi1, ma = cell(0.5 * (xe + x), cx0, inv_cdx, nx)
                        mj0, mj1, mb = cell(0.5 * (ye + y), cy0, inv_cdy, ny)
                        cn = lookup(cu, mi0, mi1, ma, mj0, mj1, mb)
                        ce = lookup(cv, mi0, mi1, ma, mj0, mj1, mb)
                        cdot = cn * ex + ce * ey
                        disc = V * V - (cn * cn + ce * ce - cdot * cdot)
                        sg = cdot + ti.sqrt(ti.max(disc, 0.0))
                        fly = (disc >= 0.0) & (sg > 0.0)
                        sg = ti.select(fly, sg, slow_V)
                        acc = ti.select(fly, 0.0, w_cur * Ls)
                        dtn = Ls / sg
                        # track frame: heading carried over a chord with no horizontal extent
                        hpos = horiz > 0.0
                        inv_h = 1.0 / ti.select(hpos, horiz, 1.0)
                        chn = ti.select(hpos, dx * inv_h, ch)
                        shn = ti.select(hpos, dy * inv_h, sh)
                        wx, wy, wz = sg * ex - cn, sg * ey - ce, sg * ez
                        # u = R^T w along the track axis (cos psi cos theta, sin psi
                        # cos theta, -sin theta) = e in every case (vertical and
                        # zero-length chords included)
                        u = ex * wx + ey * wy + ez * wz
                        u = ti.select(fly, ti.min(u, V), u)  # |(u, v, w)| = V: no rounding above it
                        v = -shn * wx + chn * wy
                        acc += w_surge * (ti.max(0.0, u - umax) + ti.max(0.0, umin - u))
                        acc += w_sway * ti.max(0.0, ti.abs(v) - vmax)
                        for l in ti.static(range(L)):
                            if ti.abs(dz[l]) > tan_thmax * horiz[l]:  # |theta| > theta_max
                                th = ti.atan2(-dz[l], horiz[l])
                                acc[l] += w_pitch * ti.max(0.0, ti.abs(th) - thmax)
                        tot += acc
                        ch, sh = chn, shn
                        # the chord's samples (sample 0 too, on the first), passed at
                        # t + dtn j / m; the last is the next vertex, at t + dtn. The
                        # inner ones are skipped where a bound proves that none of them
                        # has an excess (so the numbers are the same): each lies within
                        # reach = sum_i reach_w[c, i] legs_i (|dx| + |dy|) of this vertex
                        # (the basis weights' differences; :func:`chord_reach_weights`),
                        # and depth, land and every obstacle clear that with room to spare
                        j0 = 0 if c == 0 else 1
                        if ti.static(m > 1):
                            if c > 0:
                                reach = vec(0.0)
                                for k in ti.static(range(K - 1)):
                                    w = reach_w[c, k]
                                    for l in ti.static(range(L)):
                                        reach[l] += w * legs[k, l]
                                reach = reach * (1.0 + 1e-9) + 1e-9
                                # a carried bound too low to decide is refreshed by a lookup
                                # here (this vertex is the last sample checked)
                                for l in ti.static(range(L)):
                                    if clb[l] - kmax * reach[l] <= dsafe_skip:
                                        i0, i1, a = cell(x[l], 0.5 * res, inv_res, H)
                                        j0_, j1_, bb = cell(y[l], 0.5 * res, inv_res, W)
                                        clb[l] = blend(clr, i0, i1, a, j0_, j1_, bb)
                                clear = inside & ti.select(clb - kmax * reach > dsafe_skip, 1, 0)
                                for jo in ti.static(range(n_obs)):
                                    if ti.static(const[jo]):
                                        r = fixed[jo][2]
                                        if rv[jo] >= 0.0:
                                            r = rv[jo]
                                        ddx, ddy = x - fixed[jo][0], y - fixed[jo][1]
                                        far = ddx * ddx + ddy * ddy > (r + reach) * (r + reach)
                                        clear &= ti.select(far, 1, 0)
                                    else:
                                        for l in ti.static(range(L)):
                                            if olb[jo, l] - reach[l] - ospeed[jo] * dtn[l] <= 1e-6:
                                                olb[jo, l] = moving_gap(jo, x[l], y[l], t[l], rv)
                                                if olb[jo, l] - reach[l] - ospeed[jo] * dtn[l] <= 1e-6:
                                                    clear[l] = 0
                                all_clear = 1
                                for l in ti.static(range(L)):
                                    all_clear &= clear[l]
                                if all_clear:
                                    j0 = m
                        for j in range(0 if c == 0 else 1, m + 1):
                            xs, ys, zs = xe, ye, ze
                            ts = t + dtn
                            if j < m:
                                xs, ys, zs = spline_at(c * m + j, cx, cy, cz)
                                ts = t + dtn * (ti.cast(j, ti.f64) / m)
                            if c > 0 or j > 0:
                                # the yaw rate at the previous sample, between its segment
                                # and this one (mean dt; each segment 1/m of its chord's)
                                sdx, sdy = xs - px, ys - py
                                shh = sdx * sdx + sdy * sdy
                                spos = shh > 0.0  # no horizontal extent: the kept heading
                                inv_s = 1.0 / ti.sqrt(ti.select(spos, shh, 1.0))
                                scn = ti.select(spos, sdx * inv_s, pch)
                                ssn = ti.select(spos, sdy * inv_s, psh)
                                dts = dtn * (1.0 / m)
                                if have_prev:
                                    tot += yaw_excess(pch, psh, scn, ssn, 0.5 * (pdt + dts))
                                pch, psh, pdt = scn, ssn, dts
                                have_prev = 1
                            px, py = xs, ys
                            if j >= j0:
                                # depth, land and obstacles at ts (bounds carried from the
                                # last sample checked: it moved |dx| + |dy|, time ts - tf)
                                stp = ti.abs(xs - xf) + ti.abs(ys - yf)
                                a2, h2, clb, olb = check(
                                    xs, ys, zs, ts, stp, ts - tf,
                                    clb - (kx * ti.abs(xs - xf) + ky * ti.abs(ys - yf)), olb, rv)
                                tot += a2
                                nh += h2
                                xf, yf, tf = xs, ys, ts
                        t += dtn
                        xv, yv, zv = xe, ye, ze
                        # every term is >= 0, so the cost only grows along the path: once
                        # it is above the bound (with room for rounding) in every lane
                        # the members are sure to lose their comparison and stop here
                        over = ti.select(t + (tot + w_hit * nh) > thr, 1, 0)
                        all_over = 1
                        for l in ti.static(range(L)):
                            all_over &= over[l]
                        if all_over and c + 1 < n_seg:
                            complete = 0
                            break
                    tot += w_hit * nh
                    for l in ti.static(range(L)):
                        p = g * L + l
                        if p < P:
                            out[p, 0] = t[l] + tot[l]
                            out[p, 1] = tot[l]
                            out[p, 2] = t[l]
                            out[p, 3] = nh[l]
                            out[p, 4] = complete

        return kernel

    def runs_parallel(self, P: int) -> bool:
        """Whether a population of P members runs over the threads (see ``parallel``)."""
        if self.parallel is not None:
            return self.parallel
        from engine.backend import current_arch

        return current_arch() != "cpu" or P * self.S >= AUTO_PARALLEL_WORK

    def _kernel(self, parallel: bool):
        k = self._kernels.get(parallel)
        if k is None:
            k = self._kernels[parallel] = self._build(*self._dims, parallel)
        return k

    def _slot(self, P: int):
        """Preallocated buffers (population copy, radii, results) and, where this Taichi
        allows it, a ready launch context for populations of P members: each call then
        copies X into the buffer and launches the compiled kernel directly."""
        slot = self._slots.get(P)
        if slot is not None:
            return slot
        Xb = np.empty((P, self.D), dtype=np.float64)
        rb = self._no_override.copy()
        bb = np.empty(P, dtype=np.float64)
        ob = np.empty((P, 5), dtype=np.float64)
        par = self.runs_parallel(P)
        groups = -(-P // self.lanes)
        spread = max(1, -(-self.min_iterations // groups)) if par else 1
        slot = [Xb, rb, bb, ob, spread, None, self._kernel(par)]
        if len(self._slots) < 8:  # P, 2P (redraw), 1 (seed repair), ...: a handful
            self._slots[P] = slot
        return slot

    def _fast_launcher(self, slot):
        """(prog.launch_kernel, compiled kernel, launch context) bound to the slot's
        buffers, or False where Taichi's internals differ from 1.7's (then the ordinary
        call is used). The ordinary ``kernel(...)`` call spends ~80 us a launch in Python
        argument handling here (the launch itself: ~4 us serial, ~40 us parallel)."""
        try:
            from taichi.lang import impl

            Xb, rb, bb, ob, spread, _, kernel = slot
            args = (Xb, rb, bb, ob, spread)
            prim = kernel._primal
            key = prim.ensure_compiled(*args)
            t_kernel = prim.compiled_kernels[key]
            prog = impl.get_runtime().prog
            ckd = prog.compile_kernel(prog.config(), prog.get_device_caps(), t_kernel)
            ctx = t_kernel.make_launch_context()
            for i, a in enumerate(args[:4]):
                ctx.set_arg_external_array_with_shape((i,), int(a.ctypes.data), a.nbytes,
                                                      list(a.shape), 0)
            ctx.set_arg_int((4,), int(spread))
            return prog.launch_kernel, ckd, ctx
        except Exception:  # noqa: BLE001 - another Taichi: fall back to the plain call
            return False

    def _launch(self, X, rover, bound) -> np.ndarray:
        """Run the kernel on X (P, D) float64: the (P, 5) results (a fresh array)."""
        slot = self._slot(X.shape[0])
        Xb, rb, bb, ob, spread, fast, kernel = slot
        np.copyto(Xb, X)
        np.copyto(rb, rover)
        np.copyto(bb, bound)
        if not self.fast_launch or self._slots.get(X.shape[0]) is not slot:
            fast = False
        elif fast is None:
            fast = slot[5] = self._fast_launcher(slot)
        if fast:
            fast[0](fast[1], fast[2])
        else:
            kernel(Xb, rb, bb, ob, spread)
        self.n_launches += 1
        return ob.copy()

    def evaluate(self, X, static_radii=None, bound=None) -> dict:
        """Cost, penalty, travel time, hit count and ``complete`` (False where the member
        stopped early above its ``bound``, see :meth:`__call__`): dict of (P,) arrays."""
        out = self._evaluate(X, static_radii, bound)
        return {"cost": out[:, 0], "penalty": out[:, 1], "time_s": out[:, 2],
                "n_hits": out[:, 3].astype(np.int64), "complete": out[:, 4] > 0.5}

    def _evaluate(self, X, static_radii, bound=None) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1:
            X = X[None]
        if X.ndim != 2 or X.shape[1] != self.D:
            raise ValueError(f"population must have shape (P, {self.D}), got {X.shape}")
        if static_radii is None or self.n_obs == 0:
            rover = self._no_override
        else:
            sr = np.asarray(static_radii, float).reshape(self.n_obs)
            rover = np.where(np.isfinite(sr), np.maximum(sr, 0.0), -1.0)
        if bound is None:
            bound = np.inf
        else:
            bound = np.asarray(bound, dtype=np.float64)
            if bound.shape not in ((), (X.shape[0],)):
                raise ValueError(f"bound must be a scalar or ({X.shape[0]},), got {bound.shape}")
            bound = np.where(np.isnan(bound), np.inf, bound)  # NaN: no bound
        return self._launch(X, rover, bound)

    def __call__(self, X, static_radii=None, bound=None) -> tuple[np.ndarray, np.ndarray]:
        """(cost, penalty) of every member of X.

        ``bound`` (scalar or (P,), optional; e.g. the parents' costs in DE's greedy
        selection): a member stops as soon as its cost so far (every term is >= 0, so
        the cost only grows along the path) is above its bound; its returned cost is
        then a partial sum that is still above the bound, so ``cost <= bound`` is decided
        exactly as with the full cost, and its penalty is partial. Members at or below
        their bound get their exact numbers.
        """
        out = self._evaluate(X, static_radii, bound)
        return out[:, 0], out[:, 1]
