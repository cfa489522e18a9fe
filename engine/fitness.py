"""Population fitness: the cost of docs/model.md for a whole DE generation at once.

A member (genome) is the flat free control points ``[x1, y1, z1, ...]`` (NED metres); its
path is the clamped B-spline sampled at the rows of a basis matrix B (n_samples, n_ctrl)
(engine/bspline.py), timed on chords of ``stride`` samples and checked at every sample
(``engine.evaluate.evaluate_paths``, the specification).

Two implementations of the same numbers:

* :class:`TaichiFitness` -- the population in one launch of the compiled-once kernel of
  ``engine.kernel``;
* :func:`numpy_population_cost` -- the NumPy fitness: ``engine.evaluate.evaluate_paths``
  on the whole population (vectorised), or per member (``per_member=True``, the baseline
  a user would write).

Uncertain static radii (``PlannerSettings.static_radius_mode``): both take ``static_radii``
(n_obs,), a collision radius per obstacle for this call, NaN where the obstacle table
applies (:func:`draw_static_radii` draws them for "redraw" mode).
"""

from __future__ import annotations

import math
import weakref

import numpy as np

from engine import constraints as C
from engine.bspline import control_polygon, spline_samples
from engine.evaluate import check_stride, evaluate_path, evaluate_paths
from engine.kinematics import UNFLYABLE_SPEED_FRACTION

AUTO_PARALLEL_WORK = 160_000
"""Member-samples (P x n_samples) from which a CPU call runs over the threads by default:
below it one thread is faster, because a parallel launch wakes the pool's threads, asleep
again after the DE's own work between generations (docs/performance.md)."""


def path_samples(X, start, goal, basis) -> np.ndarray:
    """Spline samples of flat genomes: X (P, 3 n_free) -> (P, n_samples, 3)."""
    return spline_samples(basis, control_polygon(start, goal, np.atleast_2d(X)))


def sparse_basis(basis) -> tuple[np.ndarray, np.ndarray]:
    """The banded form of a matrix whose rows are zero outside a band: (first (S,) int32,
    weights (S, w)) with ``basis[s, first[s] + m] = weights[s, m]``.

    A clamped B-spline sample of order K depends on K consecutive control points only, so
    w = K for a basis. Exact (the entries are copied, not recomputed).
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
    """"redraw" mode: nominal + N(0, sigma) (>= 0) for static obstacles, NaN for moving:
    (n_obs,)."""
    r = np.full(tracks.n_obs, np.nan)
    st = np.asarray(tracks.is_static, bool)
    draw = rng.normal(0.0, 1.0, int(st.sum()))
    r[st] = np.maximum(tracks.nominal_radius[st] + tracks.sigma[st] * draw, 0.0)
    return r


def numpy_population_cost(world, start, goal, X, basis, *, static_radii=None,
                          per_member: bool = False, stride: int = 1
                          ) -> tuple[np.ndarray, np.ndarray]:
    """NumPy fitness of a population X (P, 3 n_free) -> (cost (P,), penalty (P,)).

    ``per_member=False``: ``engine.evaluate.evaluate_paths`` on the population at once;
    ``per_member=True``: ``engine.evaluate.evaluate_path`` on each member in turn.
    """
    xyz = path_samples(X, start, goal, basis)
    if not per_member:
        out = evaluate_paths(world, xyz, stride=stride, static_radii=static_radii)
        return out.cost, out.penalty
    ev = [evaluate_path(world, p, stride=stride, static_radii=static_radii) for p in xyz]
    return np.array([e.cost for e in ev]), np.array([e.penalty for e in ev])


class NumpyFitness:
    """The NumPy fitness with :class:`TaichiFitness`'s interface: ``engine.evaluate.
    evaluate_paths`` on the whole population per call (the search's baseline and
    specification). ``fitness(X (P, D), static_radii=None) -> (cost (P,), penalty (P,))``;
    attributes ``world``, ``start``, ``goal``, ``basis``, ``S``, ``K``, ``D``, ``stride``."""

    def __init__(self, world, start, goal, basis, *, stride: int = 1):
        self.world = world
        self.start = np.asarray(start, float).reshape(3).copy()
        self.goal = np.asarray(goal, float).reshape(3).copy()
        self.basis = np.asarray(basis, dtype=np.float64)
        self.S, self.K = self.basis.shape
        self.D = 3 * (self.K - 2)
        self.stride = check_stride(self.S, stride)
        self.margin_m = 0.0  # the search margin the world was grown by (make_fitness)

    def __call__(self, X, static_radii=None) -> tuple[np.ndarray, np.ndarray]:
        return numpy_population_cost(self.world, self.start, self.goal, X, self.basis,
                                     static_radii=static_radii, stride=self.stride)


_CLEARANCE = weakref.WeakKeyDictionary()


def _clearance_table(grid) -> tuple[np.ndarray, float, float]:
    """The clearance field north-up as a contiguous float64 array and the Lipschitz
    constants of its bilinear interpolant along x and y (the largest neighbour
    difference per metre; 1 for a distance field), with a hair of slack. Kept per grid:
    a replan on the same chart does not redo them."""
    got = _CLEARANCE.get(grid)
    if got is None:
        res = float(grid.meters_per_pixel)
        clr = np.ascontiguousarray(grid.clearance_north_up, dtype=np.float64)
        clr.setflags(write=False)
        kx = float(np.abs(np.diff(clr, axis=0)).max(initial=0.0) / res) * (1 + 1e-9)
        ky = float(np.abs(np.diff(clr, axis=1)).max(initial=0.0) / res) * (1 + 1e-9)
        got = _CLEARANCE[grid] = (clr, kx, ky)
    return got


def world_parameters(world) -> dict:
    """The world as the kernel reads it (``engine.kernel``): float parameters ``fp``
    (N_FP + nt + nz: the current's time and depth axes last), the clearance (H, W)
    north-up, the current's nodes (nt nz nx, ny, 2) and the
    obstacle tables (n_obs, n_t, 3), static (constant) rows first, as float64 arrays;
    ``order`` (n_obs,): the world's obstacle index of each kernel row; the integer sizes
    (dict). Shapes are padded to one obstacle where there is none."""
    from engine import kernel as K

    from engine.frame import cell_centre_axes

    grid, cur, obs = world.grid, world.current, world.obstacles
    veh, wts = world.vehicle, world.weights
    nodes = cell_centre_axes(grid)
    clr, kx, ky = _clearance_table(grid)
    d_safe = C.by_name("land").bounds(veh)[0]
    pitch_max = C.by_name("pitch").bounds(veh)[1]
    fp = np.zeros(K.N_FP)
    V = float(veh.speed_mps)
    fp[K.FP.V] = V
    fp[K.FP.SLOW_V] = float(UNFLYABLE_SPEED_FRACTION) * V
    fp[K.FP.CLR_X0] = nodes.x0  # = nodes.y0: the cell centres
    fp[K.FP.INV_RES] = 1.0 / nodes.dx  # x * (1/dx) for x / dx: a last-bit difference
    fp[K.FP.KX], fp[K.FP.KY], fp[K.FP.KMAX] = kx, ky, max(kx, ky)
    fp[K.FP.LAND_SKIP] = d_safe + 1e-6 * (1.0 + abs(d_safe))  # a hair above: rounding
    fp[K.FP.CUR_X0], fp[K.FP.CUR_Y0] = float(cur.x0), float(cur.y0)
    fp[K.FP.INV_CDX], fp[K.FP.INV_CDY] = 1.0 / float(cur.dx), 1.0 / float(cur.dy)
    fp[K.FP.INV_ODT] = 1.0 / float(obs.dt_s)
    fp[K.FP.TAN_PITCH] = math.tan(pitch_max) if pitch_max < math.pi / 2 else K.NO_LIMIT
    fp[K.FP.W_HIT] = float(wts.hit)
    # no ground speed exceeds V + the fastest current (bilinear values stay within the
    # nodes'), with a hair of slack
    fp[K.FP.TOP_SPEED] = (V + float(cur.max_speed)) * (1 + 1e-9)
    for k, row in enumerate(C.CONSTRAINTS):
        lo, hi = row.bounds(veh)
        fp[K.FP.LIMITS + 3 * k: K.FP.LIMITS + 3 * k + 3] = (
            max(lo, -K.NO_LIMIT), min(hi, K.NO_LIMIT), wts.of(row.name))
    # the seafloor's depth limit (rows H.. of the clearance table), and the shallowest
    # upper depth limit anywhere (the kernel's convex-hull shortcut)
    floor = getattr(world, "seafloor", None)
    fp[K.FP.Z_SAFE] = fp[K.FP.LIMITS + 3 * C.INDEX["depth"] + 1]
    if floor is not None:
        if floor.shape != grid.shape:
            raise ValueError(f"the seafloor's limit {floor.shape} is not on the chart's "
                             f"cells {grid.shape}")
        fp[K.FP.Z_SAFE] = min(fp[K.FP.Z_SAFE], floor.shallowest_m)
        clr = np.ascontiguousarray(np.concatenate([clr, floor.limit_north_up]),
                                   dtype=np.float64)
    n_obs, n_t = int(obs.n_obs), int(obs.n_t)
    # the kernel's table: static obstacles (constant rows) first, then the moving ones
    const = np.array([bool(np.all(obs.center[j] == obs.center[j, :1])
                           and np.all(obs.radius[j] == obs.radius[j, 0]))
                      for j in range(n_obs)], dtype=bool)
    order = np.concatenate([np.flatnonzero(const), np.flatnonzero(~const)]).astype(np.int64)
    otab = np.zeros((max(n_obs, 1), n_t, 3))
    otab[:n_obs, :, :2] = obs.center[order]
    otab[:n_obs, :, 2] = obs.radius[order]
    # how fast the gap to a moving obstacle's edge can close by its own motion: the
    # largest centre speed plus the largest radius growth over the table (m/s)
    speed = 0.0
    for j in np.flatnonzero(~const):
        c, r = obs.center[j], obs.radius[j]
        v = np.linalg.norm(np.diff(c, axis=0), axis=1).max(initial=0.0) / obs.dt_s
        growth = max(float(np.diff(r).max(initial=0.0)), 0.0) / obs.dt_s
        speed = max(speed, float(v + growth))
    fp[K.FP.OBS_SPEED] = speed * (1 + 1e-9) + 1e-12
    # the current's nodes, time- and depth-major (kernel rows (kt nz + kz) nx + i); its
    # time and depth axes after the N_FP parameters
    times, depths, ut, vt = cur.table if hasattr(cur, "table") else (
        np.zeros(1), np.zeros(1), cur.u_north[None, None], cur.v_east[None, None])
    nt, nz, nx, ny = ut.shape
    current = np.ascontiguousarray(np.stack([ut, vt], axis=-1).reshape(nt * nz * nx, ny, 2),
                                   dtype=np.float64)
    drift = getattr(cur, "drifting", None)
    drift = np.zeros((0, 6)) if drift is None else np.asarray(drift, float)
    fp = np.concatenate([fp, np.asarray(times, float), np.asarray(depths, float),
                         drift.ravel()])
    H, W = grid.shape
    sizes = {"H": H, "W": W, "NX": nx, "NY": ny, "N_OBS": n_obs,
             "N_STATIC": int(const.sum()), "N_T": n_t, "CNT": nt, "CNZ": nz,
             "FLOOR": int(floor is not None), "N_DRIFT": int(drift.shape[0])}
    return {"fp": fp, "clr": clr, "cur": current, "otab": otab, "order": order,
            "sizes": sizes}


def kernel_basis(basis) -> tuple[np.ndarray, np.ndarray, int]:
    """The basis as the kernel reads it: (first (S,) int32, rows (S, BAND_MAX), band).

    ``band`` is the widest run of nonzeros in a row (the spline order, or n_ctrl if
    fewer). Row s holds ``basis[s, first[s] + k]`` in column k, zero-padded: for a band of
    at most 4, first[s] is at most n_ctrl - 4 so that the 4 columns from it stay inside
    the polygon (the kernel's register window); wider bands start at their first nonzero.
    Exact: the entries are copied."""
    from engine.kernel import BAND_MAX

    B = np.asarray(basis, dtype=np.float64)
    S, K = B.shape
    first, weights = sparse_basis(B)
    band = weights.shape[1]
    if band > BAND_MAX:
        raise ValueError(f"the kernel takes B-spline bands up to {BAND_MAX} wide (order "
                         f"<= {BAND_MAX}), got {band}")
    width = 4 if band <= 4 else band
    first = np.minimum(first, max(K - width, 0)).astype(np.int32)
    rows = np.zeros((S, BAND_MAX))
    for k in range(min(width, K)):
        rows[:, k] = B[np.arange(S), first + k]
    return first, rows, band


def path_parameters(basis, stride: int) -> dict:
    """The path layout as the kernel reads it: the basis rows (:func:`kernel_basis`), the
    banded chord-reach weights (n_chords, wr) and their first columns, and the integer
    sizes (dict)."""
    basis = np.asarray(basis, dtype=np.float64)
    S, K = basis.shape
    first, rows, band = kernel_basis(basis)
    rfirst, reach = sparse_basis(chord_reach_weights(basis, stride))
    return {"basis": rows, "first": first, "reach": reach, "rfirst": rfirst,
            "sizes": {"S": S, "K": K, "M": int(stride), "N_CHORDS": (S - 1) // int(stride),
                      "BAND": band}}


class _Rows(np.ndarray):
    """A NumPy array passed to the kernel as an ndarray of vectors (its last axis)."""

    def __new__(cls, a):
        return np.asarray(a).view(cls)


class TaichiFitness:
    """The population cost of the search in one launch of ``engine.kernel``'s kernel.

    Built per (world, start, goal, basis, stride) in NumPy only (no compile: the kernel
    is compiled once per process; a first use in a process loads it from Taichi's
    offline cache or compiles it). Needs Taichi initialised (``engine.backend.
    init_taichi``) with f64 as the default float.

    Args:
        world: engine.world.World the paths are scored in.
        start, goal: (3,) fixed end points (NED metres).
        basis: (n_samples, n_ctrl) B-spline basis (engine.bspline.clamped_basis).
        parallel: run members over the threads (True) or on the calling thread (False);
            None (default): on the CPU backend one thread below ``AUTO_PARALLEL_WORK``
            member-samples (P x n_samples), the threads above it; on a GPU always
            parallel. The numbers are the same either way.
        min_iterations: a parallel call spreads the members over a loop of at least
            this many iterations (Taichi's CPU backend gives each thread >= 512).
        stride: m, samples per timed chord (``engine.evaluate.evaluate_paths``); must
            divide n_samples - 1.
        device_arrays: keep the world's arrays in Taichi ndarrays (device memory) rather
            than NumPy arrays passed by pointer; default: on a GPU only.

    Call: ``fitness(X (P, 3 (n_ctrl - 2)), static_radii=None, bound=None) -> (cost (P,),
    penalty (P,))``; :meth:`evaluate` also returns the travel time, the hit count and
    whether each member ran to the goal. With a ``bound`` (the parents' costs, in DE) a
    member stops once it is sure to exceed it (see :meth:`__call__`).

    Retargeting (for replanning): :meth:`set_endpoints` and :meth:`set_obstacles` change
    the end points or the obstacle tables of a built fitness without a rebuild of the
    rest; a new fitness for another world, basis or stride costs NumPy setup only.

    Launch: after the first call for a population size the compiled kernel is launched
    directly through a launch context bound once to that size's buffers (Taichi 1.7
    internals; any failure falls back to the ordinary call, ``fast_launch = False``
    forces it; the numbers are the same bit for bit). The buffers are shared between
    calls: one instance is not to be called from several threads at once.

    Raises ValueError for a malformed basis, a stride that does not divide
    n_samples - 1, or a population of the wrong width.
    """

    def __init__(self, world, start, goal, basis, *, parallel: bool | None = None,
                 min_iterations: int = 1024, stride: int = 1,
                 device_arrays: bool | None = None):
        from engine.backend import current_arch
        from engine.kernel import population_cost_kernel

        basis = np.ascontiguousarray(np.asarray(basis, dtype=np.float64))
        if basis.ndim != 2 or basis.shape[0] < 2 or basis.shape[1] < 3:
            raise ValueError(f"basis must be (n_samples >= 2, n_ctrl >= 3), got {basis.shape}")
        self.S, self.K = basis.shape
        try:
            self.stride = check_stride(self.S, stride)
        except ValueError:
            raise ValueError(f"stride must be >= 1 and divide n_samples - 1 = {self.S - 1}, "
                             f"got {stride}") from None
        self.D = 3 * (self.K - 2)
        self.parallel = None if parallel is None else bool(parallel)
        self.min_iterations = int(min_iterations)
        self.basis = basis
        self.start = np.asarray(start, float).reshape(3).copy()
        self.goal = np.asarray(goal, float).reshape(3).copy()
        self.arch = current_arch()
        self.device_arrays = (self.arch != "cpu") if device_arrays is None else bool(device_arrays)
        self._path = path_parameters(basis, self.stride)
        self._kernel = population_cost_kernel()
        self.fast_launch = True  # False: always the ordinary Taichi kernel call
        self.margin_m = 0.0  # the search margin the world was grown by (make_fitness)
        self.n_launches = 0
        self._bind(world)

    def _bind(self, world) -> None:
        """Lay ``world`` out for the kernel (arguments 5..13: the world and the path) and
        forget the buffers of the last one."""
        from engine.kernel import IP

        self.world = world
        wp = world_parameters(world)
        pp = self._path
        self.n_obs = wp["sizes"]["N_OBS"]
        ip = np.zeros(IP.size, dtype=np.int32)
        for name, v in {**wp["sizes"], **pp["sizes"]}.items():
            ip[getattr(IP, name)] = v
        dev = self._device
        self._fixed = (dev(wp["fp"]), dev(ip), dev(pp["basis"], rows=True), dev(pp["first"]),
                       dev(pp["reach"]), dev(pp["rfirst"]), dev(wp["clr"]),
                       dev(wp["cur"], rows=True), dev(wp["otab"]))
        self._order = wp["order"]  # kernel obstacle row -> world obstacle
        self._no_override = np.full(max(self.n_obs, 1), -1.0)
        self._slots: dict = {}

    def set_endpoints(self, start, goal) -> None:
        """Score paths from ``start`` to ``goal`` ((3,) NED metres) from now on, in the same
        world with the same basis: cheap (no rebuild, no compile)."""
        self.start = np.asarray(start, float).reshape(3).copy()
        self.goal = np.asarray(goal, float).reshape(3).copy()
        for slot in self._slots.values():
            slot["ctrl"][:, 0] = self.start
            slot["ctrl"][:, -1] = self.goal

    def set_obstacles(self, tracks) -> None:
        """Score paths against ``tracks`` (engine.obstacles.ObstacleTracks: any number of
        obstacles, any table length) from now on, their radii grown by ``margin_m`` as
        the rest of this fitness's world: NumPy only, no compile."""
        from dataclasses import replace

        from engine.obstacles import ObstacleTracks

        if self.margin_m and tracks.n_obs:
            m = self.margin_m
            tracks = ObstacleTracks(tracks.dt_s, tracks.center, tracks.radius + m,
                                    tracks.is_static, tracks.nominal_radius + m, tracks.sigma)
        self._bind(replace(self.world, obstacles=tracks))

    takes_bound = True
    """Called with ``bound=`` it may stop a member early (see :meth:`__call__`)."""

    def _device(self, a: np.ndarray, rows: bool = False):
        """``a`` as the kernel receives it: the NumPy array itself (by pointer), or a
        Taichi ndarray holding a copy (``device_arrays``). ``rows``: the last axis is the
        element (a vector) of an ndarray over the others."""
        a = np.ascontiguousarray(a)
        if not self.device_arrays:
            return _Rows(a) if rows else a
        import taichi as ti

        if rows:
            arr = ti.Vector.ndarray(a.shape[-1], ti.f64, a.shape[:-1])
        else:
            arr = ti.ndarray(ti.i32 if a.dtype == np.int32 else ti.f64, a.shape)
        arr.from_numpy(a)
        return arr

    def runs_parallel(self, P: int) -> bool:
        """Whether a population of P members runs over the threads (see ``parallel``)."""
        if self.parallel is not None:
            return self.parallel
        return self.arch != "cpu" or P * self.S >= AUTO_PARALLEL_WORK

    def _slot(self, P: int) -> dict:
        """Buffers (control polygons, radii, bounds, results, scratch) for populations of
        P members and, once made, their launch context."""
        slot = self._slots.get(P)
        if slot is not None:
            return slot
        ctrl = np.empty((P, self.K, 3))
        ctrl[:, 0], ctrl[:, -1] = self.start, self.goal
        spread = max(1, -(-self.min_iterations // P)) if self.runs_parallel(P) else 1
        slot = {"ctrl": ctrl, "rover": self._no_override.copy(), "bound": np.empty(P),
                "out": np.empty((P, 5)), "spread": int(spread),
                "legs": self._device(np.zeros((P, self.K))), "launch": None}
        slot["args"] = ((slot["ctrl"], slot["rover"], slot["bound"], slot["out"],
                         slot["spread"]) + self._fixed
                        + (slot["legs"], not self.runs_parallel(P)))
        if len(self._slots) < 8:  # P, 2P (redraw), 2D (seed repair), 1: a handful
            self._slots[P] = slot
        return slot

    def _fast_launcher(self, slot):
        """A function launching the compiled kernel on the slot's buffers through a launch
        context bound once, or False where Taichi's internals differ from 1.7's (then
        the ordinary call is used). The ordinary call spends ~0.1 ms a launch in Python
        argument handling."""
        try:
            import taichi as ti
            from taichi.lang import impl

            args = slot["args"]
            prim = self._kernel._primal
            key = prim.ensure_compiled(*args)
            t_kernel = prim.compiled_kernels[key]
            prog = impl.get_runtime().prog
            compiled = prog.compile_kernel(prog.config(), prog.get_device_caps(), t_kernel)
            ctx = t_kernel.make_launch_context()
            for i, a in enumerate(args[:-1]):  # the last, a template, is compiled in
                if isinstance(a, int):
                    ctx.set_arg_int((i,), a)
                elif isinstance(a, ti.Ndarray):
                    ctx.set_arg_ndarray((i,), a.arr)
                elif isinstance(a, _Rows):  # the element axis is not part of the shape
                    ctx.set_arg_external_array_with_shape((i,), int(a.ctypes.data), a.nbytes,
                                                          list(a.shape[:-1]), 0)
                else:
                    ctx.set_arg_external_array_with_shape((i,), int(a.ctypes.data), a.nbytes,
                                                          list(a.shape), 0)
            launch = prog.launch_kernel
            return lambda: launch(compiled, ctx)
        except Exception:  # noqa: BLE001 - another Taichi: fall back to the plain call
            return False

    def _launch(self, X: np.ndarray, rover: np.ndarray, bound) -> np.ndarray:
        """Run the kernel on X (P, D): the (P, 5) results (a fresh array)."""
        P = X.shape[0]
        slot = self._slot(P)
        slot["ctrl"][:, 1:-1] = X.reshape(P, self.K - 2, 3)
        np.copyto(slot["rover"], rover)
        np.copyto(slot["bound"], bound)
        cached = self._slots.get(P) is slot
        if self.fast_launch and cached and slot["launch"] is None:
            slot["launch"] = self._fast_launcher(slot)
        if self.fast_launch and cached and slot["launch"]:
            slot["launch"]()
        else:
            self._kernel(*slot["args"])
        self.n_launches += 1
        return slot["out"].copy()

    def _evaluate(self, X, static_radii, bound) -> np.ndarray:
        from engine.kernel import NO_LIMIT

        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1:
            X = X[None]
        if X.ndim != 2 or X.shape[1] != self.D:
            raise ValueError(f"population must have shape (P, {self.D}), got {X.shape}")
        if static_radii is None or self.n_obs == 0:
            rover = self._no_override
        else:
            sr = np.asarray(static_radii, float).reshape(self.n_obs)[self._order]
            rover = np.where(np.isfinite(sr), np.maximum(sr, 0.0), -1.0)
        if bound is None:
            bound = NO_LIMIT
        else:
            bound = np.asarray(bound, dtype=np.float64)
            if bound.shape not in ((), (X.shape[0],)):
                raise ValueError(f"bound must be a scalar or ({X.shape[0]},), got {bound.shape}")
            bound = np.minimum(np.where(np.isnan(bound), NO_LIMIT, bound), NO_LIMIT)
        return self._launch(X, rover, bound)

    def evaluate(self, X, static_radii=None, bound=None) -> dict:
        """Cost, penalty, travel time (s), hit count and ``complete`` (False where the
        member stopped early above its ``bound``, see :meth:`__call__`): dict of (P,)
        arrays."""
        out = self._evaluate(X, static_radii, bound)
        return {"cost": out[:, 0], "penalty": out[:, 1], "time_s": out[:, 2],
                "n_hits": out[:, 3].astype(np.int64), "complete": out[:, 4] > 0.5}

    def __call__(self, X, static_radii=None, bound=None) -> tuple[np.ndarray, np.ndarray]:
        """(cost, penalty) of every member of X.

        ``bound`` (scalar or (P,), optional; e.g. the parents' costs in DE's greedy
        selection): a member stops as soon as its cost is sure to exceed its bound (every
        term is >= 0 and the rest of the path takes at least its straight distance to
        the goal at V + the fastest current); its returned cost is then that lower bound
        of its cost, still above the bound, so ``cost <= bound`` is decided exactly as
        with the full cost, and its penalty and time are partial. Members at or below
        their bound get their exact numbers.
        """
        out = self._evaluate(X, static_radii, bound)
        return out[:, 0], out[:, 1]
