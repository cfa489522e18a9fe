"""A reference planner: time-optimal graph search over the chart's cells in the current.

After Garau et al.'s A* in current fields, made to scale to 2000 x 2000 px charts and
20-30 km routes by searching coarse to fine:

1. **Fine cells and edges.** The nodes are the centres of the water cells whose clearance
   is at least the safety distance and that lie outside every static obstacle's collision
   radius; a node links to its neighbours by the moves of a lattice (8, 16, 32, 48 or 80
   directions: every move of at most 1-5 cells per axis). An edge's time is integrated in
   the current with the exact kinematics of docs/model.md (``engine.kinematics.
   ground_speed``): the edge is cut into equal parts, each flown at the ground speed for
   the current at its midpoint (parts of at most one cell where the current is slower
   than the vehicle everywhere, else the sample step's parts that
   :func:`engine.evaluate.densify` makes). An edge exists only if every part is flyable,
   every cut point (sample step) keeps the safety distance and the whole segment stays outside every static obstacle (exact
   segment-circle distance). Edges near the coast have their cut points checked; one
   whose end nodes are both farther than d + L/sqrt(2) from land is clear by the
   Lipschitz bound of docs/model.md.
2. **Coarse graph** (``method="multires"``, the default). The chart is cut into blocks of
   ``coarse_cell_px`` x ``coarse_cell_px`` cells; every 8-connected piece of allowed cells
   inside a block is one coarse node, placed at its clearest cell (the one nearest the
   block's centre among those more than a block from land). Two pieces
   are linked when some allowed fine cell of one touches (8-neighbourhood) one of the
   other, so the coarse graph joins what the fine graph joins (it never closes a channel)
   and never joins what the fine graph cannot: a thin island between two pieces keeps them
   apart. Knight-move links join the main pieces of blocks two apart where the straight
   link is clear. Coarse edge times use the same ground speed in the mean of the two
   ends' currents; they only rank corridors, they are never reported.
3. **Corridor.** Dijkstra on the coarse graph from the start and, backwards, from each
   goal. The corridor is the band of ``corridor_m`` metres around each goal's best coarse
   route, and the near-optimal region: every coarse node whose best route through it is
   at most ``corridor_eps`` slower than the best, fastest first, up to
   ``corridor_budget`` times the band's cells (coarse times are rough in narrow water, and
   on the Stockholm chart the fine optimum runs up to 1.7 km from the best coarse route,
   in another channel). The fine graph is built on the allowed cells of the corridor only
   and searched once from the start for every goal. If a goal is not reached inside the
   corridor (the coarse graph is optimistic), the corridor widens, then the whole chart
   is searched: the answer is that of the fine lattice, only cheaper.
4. **Line of sight and polish.** The fine route's runs of edges are replaced by straight
   segments wherever that is still clear and faster (dynamic programming over the
   corners), the result is cut into pieces of at most 50 m, then each corner is moved
   (red-black coordinate descent with shrinking steps, every candidate checked for
   clearance, obstacles and flyability) while that makes the route faster; the straight start-goal line is taken when it is clear and
   faster still, so that in still open water the route is the straight line.

``method="lattice"`` searches the fine lattice on the whole chart (the planner before
issue 10; kept as a baseline and as the fallback above).

**Distinct routes** (:meth:`ReferencePlanner.plan_alternatives`): on the coarse graph, the
route through each node v is the forward tree's route to v and the backward tree's from v
(the "via-node" alternatives of road routing). Each is labelled by its homotopy class:
every island (connected forbidden region, land widened by the safety distance or a static
obstacle, that does not touch the chart's edge and is at least ``island_min_px`` cells)
has a ray to the north edge, and a route's class is the hash of its signed crossings of
all rays (an h-signature; two routes with the same ends are homologous exactly when all
crossing counts agree). The best route of each class is kept when it is not much slower
(``max_stretch``) and shares little with routes already taken (``max_shared``); each is
then searched at fine level in a narrow corridor of its own.

What it does not model: moving obstacles are ignored (a static graph cannot hold them
exactly); they are, like every other constraint, judged in the returned ``evaluation``.
The search is horizontal; depth then varies linearly with horizontal distance from the
start depth to the goal depth. Corners are sharp, so the yaw-rate limit is not respected:
this is an oracle for the travel time, not a flyable plan.

Time-varying currents (issue 12): the fine search is then a time-dependent Dijkstra
(:meth:`ReferencePlanner._td_search`): every edge is timed in the current of each of the
forecast's records from the departure to the horizon (at the start's depth), its time
tau_e(t) is linear in the departure time t between records (held beyond them), and a node
is settled at its earliest arrival a_u, its edges relaxed with a_u + tau_e(a_u). With FIFO
edge times (a later departure never arrives earlier: d tau / dt > -1, true unless the
current changes by more than the vehicle's speed within an edge's time) this label-setting
search is exact for that model. The coarse corridor, the line-of-sight shortcut and the
polish use the current frozen at the departure; the unpolished time-dependent lattice
route is kept as a candidate beside the polished one and the straight line, and the
evaluator (time-aware) picks the fastest, so the polish can only help.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import dijkstra

from engine.evaluate import PathEvaluation, densify, evaluate_path
from engine.kinematics import UNFLYABLE_SPEED_FRACTION
from maps.errors import InputError
from maps.grid import cell_centre_bilinear


class UnreachableError(InputError):
    """The goal cannot be reached from the start (another water body, passages narrower
    than twice the safety distance, or a current too strong)."""


_REACH = {8: 1, 16: 2, 32: 3, 48: 4, 80: 5}


def lattice_moves(n_directions: int) -> list[tuple[int, int]]:
    """One move of each opposite pair of a lattice of ``n_directions`` directions.

    The lattice of reach r holds every move (di, dj) with max(|di|, |dj|) <= r and
    gcd(|di|, |dj|) = 1: 8, 16, 32, 48 and 80 directions for r = 1..5. In still open water
    its worst direction is 1/cos(a/2) - 1 slower than the straight line, a the widest gap
    between two moves: 8.2, 2.6, 1.4, 0.76 and 0.49 %.
    """
    if n_directions not in _REACH:
        raise ValueError(f"n_directions must be one of {sorted(_REACH)}, got {n_directions}")
    r = _REACH[n_directions]
    moves = []
    for di in range(0, r + 1):
        for dj in range(-r, r + 1):
            if math.gcd(di, abs(dj)) != 1 or (di == 0 and dj <= 0):
                continue
            moves.append((di, dj))
    return moves


@dataclass(frozen=True, eq=False)
class ReferenceResult:
    """The reference planner's route.

    Attributes:
        xyz: (N, 3) the route, densified so that no segment exceeds the sample step.
        time_s: travel time of ``xyz`` by the evaluator (s).
        length_m: 3-D length of ``xyz`` (m).
        evaluation: the evaluator's full judgement of ``xyz`` (moving obstacles included).
        waypoints: (K, 3) the route's corners after the line-of-sight pass and polish.
        graph_time_s: the fine graph's own (horizontal) time of the Dijkstra route, before
            the line-of-sight pass.
        n_nodes, n_edges: size of the fine graph searched.
        timings_s: wall-clock seconds of the stages ("coarse", "corridor", "graph",
            "search", "shortcut", "polish", "evaluate").
        stats: sizes and decisions (coarse nodes, corridor cells, fallbacks, class).
    """

    xyz: np.ndarray
    time_s: float
    length_m: float
    evaluation: PathEvaluation
    waypoints: np.ndarray
    graph_time_s: float
    n_nodes: int
    n_edges: int
    timings_s: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


def _speed_terms(e0, e1, cu, cv, V):
    """``ground_speed``'s terms along (e0, e1, 0) in the current (cu, cv): the current's
    component along the way ce, the root, its flyability and the unflyable speed."""
    V = float(V)
    ce = cu * e0 + cv * e1
    disc = V * V - ((cu * cu + cv * cv) - ce * ce)
    root = np.sqrt(np.maximum(disc, 0.0))
    return ce, root, disc >= 0.0, UNFLYABLE_SPEED_FRACTION * V


def _speeds(e0, e1, cu, cv, V):
    """``engine.kinematics.ground_speed`` along (e0, e1, 0) and back along -(e0, e1, 0)
    in the current (cu, cv): (s_fwd, flyable_fwd, s_bwd, flyable_bwd), the same numbers
    (the same operations in the same order, tested), with the root shared by both ways
    and no (m, 3) arrays."""
    ce, root, ok, slow = _speed_terms(e0, e1, cu, cv, V)
    s_f = ce + root
    fly_f = ok & (s_f > 0.0)
    s_b = root - ce
    fly_b = ok & (s_b > 0.0)
    return np.where(fly_f, s_f, slow), fly_f, np.where(fly_b, s_b, slow), fly_b


def _speeds_forward(e0, e1, cu, cv, V):
    """:func:`_speeds`' forward half: (s_fwd, flyable_fwd), the same numbers."""
    ce, root, ok, slow = _speed_terms(e0, e1, cu, cv, V)
    s_f = ce + root
    fly_f = ok & (s_f > 0.0)
    return np.where(fly_f, s_f, slow), fly_f


def _bilinear_rows(table, ny, fi, fj) -> np.ndarray:
    """Bilinear interpolation of ``table`` (nodes in rows of ``ny``, flat: (N,) or (N, c))
    at continuous node indices (fi, fj) (already clipped to the nodes' span, at least two
    rows and columns): w00 g00 + w01 g01 + w10 g10 + w11 g11, left to right, with
    w00 = (1 - ti)(1 - tj), w01 = (1 - ti) tj, w10 = ti (1 - tj), w11 = ti tj, as
    ``maps.grid.cell_centre_bilinear`` and ``CurrentField._bilinear`` compute it (the same
    numbers), on one flat index: i0 <= nx - 2 and j0 <= ny - 2, so the far corners are
    always + 1 and + ny."""
    nx = table.shape[0] // ny
    i0 = np.floor(fi).astype(np.int64)
    np.minimum(i0, nx - 2, out=i0)
    j0 = np.floor(fj).astype(np.int64)
    np.minimum(j0, ny - 2, out=j0)
    ti, tj = fi - i0, fj - j0
    ui, uj = 1 - ti, 1 - tj
    k = i0 * ny
    k += j0
    if table.ndim == 1:
        out = ui * uj * table.take(k)
        out += ui * tj * table.take(k + 1)
        k += ny
        out += ti * uj * table.take(k)
        out += ti * tj * table.take(k + 1)
        return out
    out = (ui * uj)[..., None] * np.take(table, k, axis=0)
    out += (ui * tj)[..., None] * np.take(table, k + 1, axis=0)
    k += ny
    out += (ti * uj)[..., None] * np.take(table, k, axis=0)
    out += (ti * tj)[..., None] * np.take(table, k + 1, axis=0)
    return out


def _csr_by_rows(n, offsets, rows, cols, wts) -> sparse.csr_matrix:
    """The (n, n) CSR matrix of the edge lists ``rows[k] -> cols[k]`` (times ``wts[k]``),
    each list one lattice move of cell offset ``offsets[k]`` (a row at most once in a
    list), filled row by row without a sort: the nodes are numbered in the order of their
    cells, so within a row the columns ascend in the order of the moves' offsets. The
    result is scipy's canonical CSR of the same entries (what ``csr_matrix((w, (r, c)))``
    gives: columns ascending within each row), tested."""
    order = np.argsort(np.asarray(offsets), kind="stable")
    counts = np.zeros(n, dtype=np.int64)
    for r in rows:
        counts[r] += 1
    nnz = int(counts.sum())
    itype = np.int32 if max(n, nnz) < np.iinfo(np.int32).max else np.int64
    indptr = np.zeros(n + 1, dtype=itype)
    np.cumsum(counts, out=indptr[1:])
    fill = indptr[:-1].astype(np.int64)
    indices = np.empty(nnz, dtype=itype)
    data = np.empty(nnz)
    for k in order:
        r = rows[k]
        pos = fill[r]
        indices[pos] = cols[k]
        data[pos] = wts[k]
        fill[r] += 1
    return sparse.csr_matrix((data, indices, indptr), shape=(n, n))


def _segment_circle_clear(a, b, centers, radii) -> np.ndarray:
    """True where segment a-b (m, 2) stays at distance >= radius from every circle."""
    ok = np.ones(a.shape[0], dtype=bool)
    if len(radii) == 0 or a.shape[0] == 0:
        return ok
    ab = b - a
    L = np.hypot(ab[:, 0], ab[:, 1])
    for cxy, r in zip(centers, radii):
        # only a segment whose tail is within r + L of the centre can reach the circle
        near = np.flatnonzero(np.hypot(a[:, 0] - cxy[0], a[:, 1] - cxy[1]) < r + L)
        if near.size == 0:
            continue
        an, abn = a[near], ab[near]
        L2 = np.sum(abn * abn, axis=-1)
        f = np.clip(np.divide(np.sum((cxy - an) * abn, axis=-1), L2, out=np.zeros_like(L2),
                              where=L2 > 0), 0.0, 1.0)
        closest = an + f[:, None] * abn
        ok[near] &= np.hypot(closest[:, 0] - cxy[0], closest[:, 1] - cxy[1]) >= r
    return ok


def _unique(keys: np.ndarray) -> np.ndarray:
    """Sorted distinct values (np.unique by sorting: its hash path is slow on int64)."""
    keys = np.sort(keys)
    if keys.size:
        keys = keys[np.concatenate([[True], keys[1:] != keys[:-1]])]
    return keys


def _argmax_by_label(cells, labels, values, n, missing=None) -> np.ndarray:
    """For labels 1..n: the first cell (lowest index) of ``cells`` with the largest value.

    ``labels`` and ``values`` are indexed by cell. A label that owns no cell gets
    ``missing`` (default: the int64 maximum).
    """
    L = labels[cells].astype(np.int64)
    v = values[cells]
    best = np.full(n + 1, -np.inf)
    np.maximum.at(best, L, v)
    top = v == best[L]
    empty = np.iinfo(np.int64).max
    first = np.full(n + 1, empty)
    np.minimum.at(first, L[top], cells[top])
    first = first[1:]
    if missing is not None:
        first[first == empty] = missing
    return first


@dataclass
class _FineGraph:
    """The fine lattice on a set of cells: node k is flat (north-up) cell ``cells[k]``."""

    cells: np.ndarray  # (n,) int64 flat indices i * W + j, i ascending north
    ids: np.ndarray  # (H * W,) int32: node of a cell, -1 if none
    csr: sparse.csr_matrix
    build_s: float
    layer_w: np.ndarray | None = None  # (nnz, n_records): csr's edge times per record

    @property
    def n(self) -> int:
        return int(self.cells.size)


class ReferencePlanner:
    """The reference planner of one world, reusable for many start/goal pairs.

    The fine route is shortened by dynamic programming over its corners (every
    ``RUN_KEEP``-th cell of a straight run kept as a possible corner), cut into pieces of
    at most ``INSERT_M`` metres, and polished (module docstring).

    Args:
        world: engine.world.World.
        n_directions: directions of the fine lattice: 8, 16, 32 (default), 48 or 80.
        sample_step_m: cut edges into parts no longer than this (default
            min(res / 2, safety distance), or res / 2 with no safety distance).
        method: "multires" (default: coarse graph, corridor, fine lattice in the
            corridor) or "lattice" (fine lattice on the whole chart).
        coarse_cell_px: block size of the coarse graph in cells (default 4, more on
            charts of over 4 M cells so that the coarse graph stays <= 250 k blocks).
        corridor_m: half-width of the fine corridor around a coarse route (default
            max(150 m, 3 blocks)).
        corridor_eps: coarse nodes whose best route is at most this much slower than the
            best (fraction) join the corridor (default 0.01), ...
        corridor_budget: ... up to this many times the cells of the band around the best
            coarse route (default 3).
        island_min_px: islands (forbidden regions) smaller than this many cells do not
            tell routes apart (default 4 blocks: 4 coarse_cell_px^2).
    """

    RUN_KEEP = 4
    INSERT_M = 50.0

    def __init__(self, world, *, n_directions: int = 32, sample_step_m: float | None = None,
                 method: str = "multires", coarse_cell_px: int | None = None,
                 corridor_m: float | None = None, corridor_eps: float = 0.01,
                 corridor_budget: float = 2.0, island_min_px: int | None = None):
        self.moves = lattice_moves(n_directions)
        if method not in ("multires", "lattice"):
            raise ValueError(f"method must be 'multires' or 'lattice', got {method!r}")
        t0 = time.perf_counter()
        self.world = world
        self.method = method
        self.n_directions = n_directions
        grid = world.grid
        self.res = res = grid.meters_per_pixel
        self.V = float(world.vehicle.speed_mps)
        self.d_safe = d = float(world.vehicle.safety_distance_m)
        if sample_step_m is None:
            sample_step_m = 0.5 * res if d <= 0 else min(0.5 * res, d)
        if not (np.isfinite(sample_step_m) and sample_step_m > 0):
            raise ValueError(f"sample_step_m must be > 0, got {sample_step_m}")
        self.step = float(sample_step_m)
        # Graph edges are timed on parts of at most one cell when the current is slower
        # than the vehicle everywhere (then every part is flyable, and the midpoint rule
        # on 10 m parts is within ~1e-5 of the 5 m parts in currents that vary over
        # hundreds of metres); otherwise on the sample step, so that flyability is judged
        # part by part as the evaluator does. Returned routes are always timed by the
        # evaluator on the sample step.
        slow = world.current is None or world.current.max_speed < self.V
        self.time_step = max(self.step, res) if slow else self.step
        self.H, self.W = H, W = grid.shape
        self._field = world.current
        self._time_varying = not getattr(world.current, "steady", True)
        self._layers = None  # [(t_k, frozen field)]: the records a time-dependent search uses
        cf = world.current
        if cf is not None and getattr(cf, "varying", False):
            cf = cf.at(0.0, None)  # the corridor, shortcut and polish: frozen at departure
        self._current = cf
        self._still = (cf is None or cf.max_speed == 0.0) and not self._time_varying
        self._current_on_cells = (not self._still and cf.shape == (H, W)
                                  and cf.x0 == 0.5 * res and cf.y0 == 0.5 * res
                                  and cf.dx == res and cf.dy == res)
        self._rows = None  # _current_rows
        obs = world.obstacles
        if obs is not None and obs.n_obs and obs.is_static.any():
            st = obs.is_static
            self._obs_c = np.asarray(obs.center[st, 0], float)
            self._obs_r = np.asarray(obs.radius[st, 0], float)
        else:
            self._obs_c = np.zeros((0, 2))
            self._obs_r = np.zeros(0)

        clr = grid.clearance_north_up  # [i north, j east]
        mask = grid.free[::-1] & (clr >= d)
        xs = (np.arange(H) + 0.5) * res
        ys = (np.arange(W) + 0.5) * res
        for cxy, r in zip(self._obs_c, self._obs_r):
            i0, i1 = max(0, int((cxy[0] - r) / res) - 1), min(H, int((cxy[0] + r) / res) + 2)
            j0, j1 = max(0, int((cxy[1] - r) / res) - 1), min(W, int((cxy[1] + r) / res) + 2)
            if i1 > i0 and j1 > j0:
                mask[i0:i1, j0:j1] &= np.hypot(xs[i0:i1, None] - cxy[0],
                                               ys[None, j0:j1] - cxy[1]) >= r
        self.mask = mask
        self._clr = clr
        self._clr_flat = np.ascontiguousarray(clr).reshape(-1)
        if coarse_cell_px is None:
            coarse_cell_px = max(4, int(math.ceil(math.sqrt(H * W / 250_000))))
        self.coarse_cell_px = int(coarse_cell_px)
        if self.coarse_cell_px < 2:
            raise ValueError(f"coarse_cell_px must be >= 2, got {coarse_cell_px}")
        if corridor_m is None:
            corridor_m = max(150.0, 3 * self.coarse_cell_px * res)
        self.corridor_m = float(corridor_m)
        self.corridor_eps = float(corridor_eps)
        self.corridor_budget = float(corridor_budget)
        if island_min_px is None:
            island_min_px = 4 * self.coarse_cell_px ** 2
        self.island_min_px = int(island_min_px)
        self.n_nodes = int(mask.sum())
        self.n_edges = 0
        self._coarse = None
        self._full = None
        self._islands = None
        self.build_time_s = time.perf_counter() - t0

    # --- edge times -------------------------------------------------------------------
    def _move_times(self, I, J, di, dj, L, n_sub, current=None):
        """Times of the edges from cells (I, J) (north-up indices) by move (di, dj)
        (length L, n_sub parts) and back: (t_fwd, flyable_fwd, t_bwd, flyable_bwd).

        Each part is flown at ``ground_speed`` for the current at its midpoint (in
        ``current``, a steady field: one of a forecast's records; default the planner's).
        """
        if current is not None:
            saved = self._current, self._current_on_cells
            self._current, self._current_on_cells = current, False
            try:
                return self._move_times(I, J, di, dj, L, n_sub)
            finally:
                self._current, self._current_on_cells = saved
        m = I.size
        if self._still:
            t = np.full(m, L / self.V)
            ok = np.ones(m, dtype=bool)
            return t, ok, t, ok
        e0, e1 = di * self.res / L, dj * self.res / L
        t_f, t_b = np.zeros(m), np.zeros(m)
        fly_f, fly_b = np.ones(m, dtype=bool), np.ones(m, dtype=bool)
        part = L / n_sub
        for f in (np.arange(n_sub) + 0.5) / n_sub:
            c = self._current_on_move(I, J, di, dj, f)
            s, ok, s_b, ok_b = _speeds(e0, e1, c[:, 0], c[:, 1], self.V)
            t_f += part / s
            fly_f &= ok
            t_b += part / s_b
            fly_b &= ok_b
        return t_f, fly_f, t_b, fly_b

    def _current_on_move(self, I, J, di, dj, f) -> np.ndarray:
        """Current (m, 2), (u_north, v_east), at cell centres
        (I, J) + f (di, dj) cells.

        ``CurrentField.sample`` at those points; when the field's nodes are the chart's
        cell centres (the default), the bilinear weights are the same for every point and
        the sample is four gathers of (u, v) rows (the same numbers; the point never
        leaves the nodes' span, so a corner of weight 0, left out, is the only one that
        could lie beyond the last row or column).
        """
        cf = self._current
        res = self.res
        if not self._current_on_cells:
            pts = np.stack([(I + 0.5 + f * di) * res, (J + 0.5 + f * dj) * res], axis=-1)
            c = cf.sample(pts)
        else:
            ny = cf.shape[1]
            a, b = f * di, f * dj
            a0, b0 = math.floor(a), math.floor(b)
            ta, tb = a - a0, b - b0
            k00 = (I + a0) * ny + (J + b0)
            w00, w01 = (1 - ta) * (1 - tb), (1 - ta) * tb
            w10, w11 = ta * (1 - tb), ta * tb
            rows = self._current_rows()
            # w00 g00 + w01 g01 + w10 g10 + w11 g11, left to right; a term of weight 0
            # adds (+-)0 and is left out
            c = w00 * np.take(rows, k00, axis=0)
            for w, off in ((w01, 1), (w10, ny), (w11, ny + 1)):
                if w != 0.0:
                    c += w * np.take(rows, k00 + off, axis=0)
        return c

    def _current_rows(self) -> np.ndarray:
        """(H W, 2): (u_north, v_east) of the field's nodes (the chart's cells), one row a
        cell (one gather reads both)."""
        if self._rows is None:
            cf = self._current
            self._rows = np.ascontiguousarray(
                np.stack([cf.u_north.reshape(-1), cf.v_east.reshape(-1)], axis=1))
        return self._rows

    def _clearance_at(self, xy) -> np.ndarray:
        """``world.grid.clearance_at(xy)`` ((m, 2) -> (m,)): ``maps.grid.
        cell_centre_bilinear``'s operations in its order on the planner's C-ordered copy
        of the table, by flat gathers (the same numbers, tested). With at least two rows
        and columns a cell's far corners are always the next row and column (i0 <= H - 2),
        so one flat index serves all four."""
        H, W, res = self.H, self.W, self.res
        if H < 2 or W < 2:
            return cell_centre_bilinear(self._clr_flat.reshape(H, W), res, xy)
        fi = np.clip(xy[..., 0] / res - 0.5, 0.0, H - 1.0)
        fj = np.clip(xy[..., 1] / res - 0.5, 0.0, W - 1.0)
        return _bilinear_rows(self._clr_flat, W, fi, fj)

    def _sample(self, xy) -> np.ndarray:
        """``self._current.sample(xy)`` ((m, 2) -> (m, 2)); for a steady field on the
        chart's cells without drifting vortices, ``CurrentField._bilinear``'s operations
        in its order on gathers of (u, v) rows (the same numbers, tested)."""
        cf = self._current
        if not (self._current_on_cells and getattr(cf, "drifting", None) is None
                and not getattr(cf, "table_varying", True)) or min(cf.shape) < 2:
            return cf.sample(xy)
        nx, ny = cf.shape
        fi = np.clip((xy[..., 0] - cf.x0) / cf.dx, 0.0, nx - 1.0)
        fj = np.clip((xy[..., 1] - cf.y0) / cf.dy, 0.0, ny - 1.0)
        return _bilinear_rows(self._current_rows(), ny, fi, fj)

    def _fine_graph(self, node_mask: np.ndarray, moves=None) -> _FineGraph:
        """The fine lattice on the cells of ``node_mask`` (north-up, within self.mask)."""
        t0 = time.perf_counter()
        moves = self.moves if moves is None else moves
        H, W, res, d = self.H, self.W, self.res, self.d_safe
        cells = np.flatnonzero(node_mask)
        n = cells.size
        ids = np.full(H * W, -1, dtype=np.int32)
        ids[cells] = np.arange(n, dtype=np.int32)
        I, J = cells // W, cells % W
        clr = self._clr_flat
        rows, cols, wts, offs = [], [], [], []
        # nodes within reach of each static obstacle (the longest move), found once
        reach = res * max(math.hypot(di, dj) for di, dj in moves) if moves else 0.0
        obs_near = [np.flatnonzero(np.hypot((I + 0.5) * res - cxy[0], (J + 0.5) * res - cxy[1])
                                   < r + reach) for cxy, r in zip(self._obs_c, self._obs_r)]
        for di, dj in moves:
            L = res * math.hypot(di, dj)
            n_sub = max(1, int(math.ceil(L / self.step - 1e-12)))
            I2, J2 = I + di, J + dj
            a = np.flatnonzero((I2 < H) & (J2 >= 0) & (J2 < W))
            b = ids[I2[a] * W + J2[a]]
            keep = b >= 0
            a, b = a[keep], b[keep].astype(np.int64)
            if a.size == 0:
                continue
            xa = (I[a] + 0.5) * res
            ya = (J[a] + 0.5) * res
            keep = np.ones(a.size, dtype=bool)
            # land: only edges near the coast need their cut points checked
            near = np.flatnonzero(np.minimum(clr[cells[a]], clr[cells[b]]) - L / math.sqrt(2.0)
                                  < d)
            if near.size and n_sub > 1:
                ok = np.ones(near.size, dtype=bool)
                pts = np.empty((near.size, 2))
                for k in range(1, n_sub):
                    f = k / n_sub
                    pts[:, 0] = xa[near] + f * di * res
                    pts[:, 1] = ya[near] + f * dj * res
                    ok &= self._clearance_at(pts) >= d
                keep[near] = ok
            for cxy, r, close in zip(self._obs_c, self._obs_r, obs_near):
                # the edges from nodes within r + L of the obstacle: among its close nodes
                pos = np.searchsorted(a, close)
                hit = pos < a.size
                hit[hit] = a[pos[hit]] == close[hit]
                pos = pos[hit]
                cand = pos[np.hypot(xa[pos] - cxy[0], ya[pos] - cxy[1]) < r + L]
                if cand.size:
                    pa = np.stack([xa[cand], ya[cand]], axis=-1)
                    pb = pa + np.array([di * res, dj * res])
                    keep[cand] &= _segment_circle_clear(pa, pb, cxy[None], np.array([r]))
            a, b = a[keep], b[keep]
            n_time = max(1, int(math.ceil(L / self.time_step - 1e-12)))
            if self._time_varying:  # one time per record; flyable in every record
                per = [self._move_times(I[a], J[a], di, dj, L, n_time, cur)
                       for _, cur in self._layers]
                fly_f = np.logical_and.reduce([q[1] for q in per])
                fly_b = np.logical_and.reduce([q[3] for q in per])
                t_f = np.stack([q[0] for q in per], axis=1)
                t_b = np.stack([q[2] for q in per], axis=1)
            else:
                t_f, fly_f, t_b, fly_b = self._move_times(I[a], J[a], di, dj, L, n_time)
            rows += [a[fly_f], b[fly_b]]
            cols += [b[fly_f], a[fly_b]]
            wts += [t_f[fly_f], t_b[fly_b]]
            offs += [di * W + dj, -(di * W + dj)]
        n_l = len(self._layers) if self._time_varying else 0
        if not n_l:
            csr = _csr_by_rows(n, offs, rows, cols, wts)
            return _FineGraph(cells=cells, ids=ids, csr=csr,
                              build_s=time.perf_counter() - t0)
        rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
        wts = (np.concatenate(wts) if wts else
               np.zeros((0, n_l) if n_l else 0))
        layer_w = None
        if n_l:  # CSR of the first record's times; the others in the same entry order
            order = sparse.csr_matrix((np.arange(1, rows.size + 1, dtype=float),
                                       (rows, cols)), shape=(n, n))
            layer_w = np.ascontiguousarray(wts[order.data.astype(np.int64) - 1])
            csr = sparse.csr_matrix((layer_w[:, 0], order.indices, order.indptr),
                                    shape=(n, n))
        else:
            csr = sparse.csr_matrix((wts, (rows, cols)), shape=(n, n))
        return _FineGraph(cells=cells, ids=ids, csr=csr, build_s=time.perf_counter() - t0,
                          layer_w=layer_w)

    def _segments(self, a, b, min_clearance):
        """Times and clearness of straight segments a -> b (m, 2), cut as densify does.

        Returns (time (m,), clear (m,)): clear means every cut point (the ceil(L / step)
        equal parts' ends, and a) has clearance >= min_clearance (scalar or (m,)), every
        part is flyable and no static obstacle is touched. The time (every part at the
        ground speed for the current at its midpoint) is computed for clear segments only;
        the others get inf. Clearness: :meth:`_clear`, and every part flyable.
        """
        a = np.asarray(a, float).reshape(-1, 2)
        b = np.asarray(b, float).reshape(-1, 2)
        m = a.shape[0]
        t = np.full(m, np.inf)
        if m == 0:
            return t, np.zeros(0, dtype=bool)
        d = b - a
        L = np.hypot(d[:, 0], d[:, 1])
        n_sub = np.maximum(1, np.ceil(L / self.step - 1e-12).astype(np.int64))
        clear = self._clear(a, b, min_clearance, d, L, n_sub)
        idx = np.flatnonzero(clear)
        if idx.size:
            ns = n_sub[idx]
            seg = np.repeat(idx, ns)
            k = np.arange(ns.sum()) - np.repeat(np.cumsum(ns) - ns, ns)
            a_s, d_s = np.take(a, seg, axis=0), np.take(d, seg, axis=0)  # fast row gathers
            mid = a_s + ((k + 0.5) / np.repeat(ns, ns))[:, None] * d_s
            part_L = np.repeat((L / n_sub)[idx], ns)
            if self._still:
                s = np.full(seg.size, self.V)
                fly = np.ones(seg.size, dtype=bool)
            else:
                # the direction per segment, then per part (the same quotients)
                e_seg = np.divide(d[idx], L[idx, None], out=np.zeros((idx.size, 2)),
                                  where=L[idx, None] > 0)
                e = np.take(e_seg, np.repeat(np.arange(idx.size), ns), axis=0)
                c = self._sample(mid)
                s, fly = _speeds_forward(e[:, 0], e[:, 1], c[:, 0], c[:, 1], self.V)
            t[idx] = np.bincount(seg, weights=part_L / s, minlength=m)[idx]
            if not fly.all():
                unfly = np.zeros(m, dtype=bool)
                unfly[seg[~fly]] = True
                clear &= ~unfly
                t[unfly] = np.inf
        return t, clear

    def _clear(self, a, b, min_clearance, d=None, L=None, n_sub=None) -> np.ndarray:
        """True where segment a -> b (m, 2) keeps min_clearance (scalar or (m,)) at every
        cut point of its ceil(L / step) equal parts (a included) and keeps off every
        static obstacle.

        The cut points are checked coarse to fine: every 8th is sampled first; a run of 8
        parts between two samples both at least min_clearance + run / sqrt(2) clear is
        clear at every point by the Lipschitz bound of docs/model.md, the other runs have
        each of their cut points checked. The answer is that of checking them all.
        ``d``, ``L``, ``n_sub``: b - a, its length and parts, where the caller has them.
        """
        m = a.shape[0]
        clr_at = self._clearance_at
        if d is None:
            d = b - a
            L = np.hypot(d[:, 0], d[:, 1])
            n_sub = np.maximum(1, np.ceil(L / self.step - 1e-12).astype(np.int64))
        mc = np.broadcast_to(np.asarray(min_clearance, float), (m,)).copy()
        c_a = clr_at(a)
        clear = c_a >= mc
        clear &= _segment_circle_clear(a, b, self._obs_c, self._obs_r)
        G = 8
        idx = np.flatnonzero(clear)
        if idx.size == 0:
            return clear
        # coarse samples: cut points 0, G, 2G, ..., n (runs of at most G parts)
        n_run = -(-n_sub[idx] // G)
        seg = np.repeat(idx, n_run)
        j = np.arange(n_run.sum()) - np.repeat(np.cumsum(n_run) - n_run, n_run)
        k0 = j * G
        k1 = np.minimum(k0 + G, n_sub[seg])
        c1 = clr_at(np.take(a, seg, axis=0)
                    + (k1 / n_sub[seg])[:, None] * np.take(d, seg, axis=0))
        # the run's start: a for the first run, else the previous run's end
        c0 = np.empty_like(c1)
        c0[1:] = c1[:-1]
        first = j == 0
        c0[first] = c_a[seg[first]]
        bad = np.bincount(seg, weights=c1 < mc[seg], minlength=m) > 0
        run_len = (k1 - k0) * (L / n_sub)[seg]
        proven = np.minimum(c0, c1) >= mc[seg] + run_len / math.sqrt(2.0)
        todo = np.flatnonzero(~proven & (k1 - k0 > 1) & ~bad[seg])
        if todo.size:
            cnt = k1[todo] - k0[todo] - 1
            rs = np.repeat(todo, cnt)
            kk = k0[rs] + 1 + (np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt))
            sg = seg[rs]
            cc = clr_at(np.take(a, sg, axis=0)
                        + (kk / n_sub[sg])[:, None] * np.take(d, sg, axis=0))
            bad |= np.bincount(sg, weights=cc < mc[sg], minlength=m) > 0
        return clear & ~bad

    # --- linking the start and goals --------------------------------------------------
    def _link(self, p, outgoing: bool, node_mask=None):
        """Straight, clear edges between point p (2,) and the allowed cells around it.

        Returns (flat cell indices, times); ``node_mask`` (default: every allowed cell)
        limits the cells.
        """
        res = self.res
        mask = self.mask if node_mask is None else node_mask
        ic = int(np.clip(np.floor(p[0] / res), 0, self.H - 1))
        jc = int(np.clip(np.floor(p[1] / res), 0, self.W - 1))
        r = max(2, int(np.ceil(self.d_safe / res)) + 2)
        ii, jj = np.mgrid[max(0, ic - r):min(self.H, ic + r + 1),
                          max(0, jc - r):min(self.W, jc + r + 1)]
        ii, jj = ii.ravel(), jj.ravel()
        sel = mask[ii, jj]
        ii, jj = ii[sel], jj[sel]
        if ii.size == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        nodes = np.stack([(ii + 0.5) * res, (jj + 0.5) * res], axis=-1)
        pp = np.broadcast_to(p, nodes.shape)
        thr = min(self.d_safe, float(self.world.grid.clearance_at(p)))
        if outgoing:
            t, ok = self._segments(pp, nodes, thr)
        else:
            t, ok = self._segments(nodes, pp, thr)
        return (ii * self.W + jj)[ok], np.maximum(t[ok], 1e-12)

    def _cell_xy(self, cells) -> np.ndarray:
        cells = np.asarray(cells, np.int64)
        return np.stack([(cells // self.W + 0.5) * self.res,
                         (cells % self.W + 0.5) * self.res], axis=-1)

    # --- fine search ------------------------------------------------------------------
    def _fine_search(self, fg: _FineGraph, start):
        """Dijkstra on ``fg`` from ``start`` (2,): (dist, pred) over fg's nodes + start."""
        s_cells, s_t = self._link(start, outgoing=True)
        s_nodes = fg.ids[s_cells]
        ok = s_nodes >= 0
        s_nodes, s_t = s_nodes[ok].astype(np.int64), s_t[ok]
        n = fg.n
        g = fg.csr
        indptr = np.concatenate([g.indptr, [g.indptr[-1] + s_nodes.size]])
        indices = np.concatenate([g.indices, s_nodes])
        data = np.concatenate([g.data, s_t])
        if fg.layer_w is not None:
            return self._td_search(fg, s_nodes, s_t)
        ext = sparse.csr_matrix((data, indices, indptr), shape=(n + 1, n + 1))
        dist, pred = dijkstra(ext, directed=True, indices=n, return_predecessors=True)
        return dist, pred

    def _td_search(self, fg: _FineGraph, s_nodes, s_t):
        """Time-dependent Dijkstra from the start (linked to ``s_nodes`` in ``s_t``):
        (arrival (n + 1,), predecessor (n + 1,), node n the start, -9999 none), as
        scipy's dijkstra returns them. Edge e left at time t takes
        tau_e(t) = linear interpolation of ``fg.layer_w[e]`` over the records' times
        (clamped); exact for FIFO times (module docstring)."""
        n = fg.n
        g = fg.csr
        indptr, indices, W = g.indptr, g.indices, fg.layer_w
        times = np.array([t for t, _ in self._layers])
        n_l = times.size
        dist = np.full(n + 1, np.inf)
        pred = np.full(n + 1, -9999, dtype=np.int64)
        done = np.zeros(n + 1, dtype=bool)
        dist[n] = 0.0
        heap = []
        for v, t in zip(s_nodes.tolist(), s_t.tolist()):
            if t < dist[v]:
                dist[v] = t
                pred[v] = n
                heap.append((t, v))
        heapq.heapify(heap)
        done[n] = True
        while heap:
            a, u = heapq.heappop(heap)
            if done[u]:
                continue
            done[u] = True
            e0, e1 = indptr[u], indptr[u + 1]
            if e0 == e1:
                continue
            if n_l == 1 or a <= times[0]:
                tau = W[e0:e1, 0]
            elif a >= times[-1]:
                tau = W[e0:e1, -1]
            else:
                k = min(int(np.searchsorted(times, a, side="right")) - 1, n_l - 2)
                w = (a - times[k]) / (times[k + 1] - times[k])
                tau = W[e0:e1, k] + w * (W[e0:e1, k + 1] - W[e0:e1, k])
            arr = a + tau
            v = indices[e0:e1]
            better = arr < dist[v]
            if better.any():
                vb, ab = v[better], arr[better]
                dist[vb] = ab
                pred[vb] = u
                for vv, aa in zip(vb.tolist(), ab.tolist()):
                    heapq.heappush(heap, (aa, vv))
        return dist, pred

    def _time_layers(self, z_ref: float) -> list:
        """The forecast's records a time-dependent search uses: [(t_k, the steady field
        at t_k and depth z_ref)] from the record at or before the departure to the first
        one after the horizon (4 (x_max + y_max) / V, the obstacle tables' default)."""
        times = self._field.table[0]
        xm, ym = self.world.grid.extent_m
        horizon = 4.0 * (xm + ym) / self.V
        k0 = max(int(np.searchsorted(times, 0.0, side="right")) - 1, 0)
        k1 = min(int(np.searchsorted(times, horizon, side="left")), times.size - 1)
        return [(float(t), self._field.at(float(t), z_ref)) for t in times[k0:k1 + 1]]

    def _fine_route(self, fg: _FineGraph, dist, pred, goal):
        """Best route in ``fg`` to goal (2,): (cell centres (K, 2), time) or (None, inf)."""
        g_cells, g_t = self._link(goal, outgoing=False)
        g_nodes = fg.ids[g_cells]
        ok = g_nodes >= 0
        if not ok.any():
            return None, np.inf
        g_nodes, g_t = g_nodes[ok], g_t[ok]
        total = dist[g_nodes] + g_t
        k = int(np.argmin(total))
        if not np.isfinite(total[k]):
            return None, np.inf
        node, n = int(g_nodes[k]), fg.n
        ids = []
        while node != n and node >= 0:
            ids.append(node)
            node = int(pred[node])
        ids = np.array(ids[::-1], dtype=np.int64)
        return self._cell_xy(fg.cells[ids]), float(total[k])

    def _full_graph(self) -> _FineGraph:
        if self._full is None:
            self._full = self._fine_graph(self.mask)
        return self._full

    # --- the public searches ----------------------------------------------------------
    def plan(self, start, goal) -> ReferenceResult:
        """Fastest route from ``start`` to ``goal`` ((x, y, z) NED metres)."""
        return self.plan_many(start, [goal])[0]

    def plan_many(self, start, goals) -> list[ReferenceResult]:
        """Fastest routes from one ``start`` to each of ``goals`` (one fine search).

        Raises:
            UnreachableError: a goal (or the start) cannot be linked to the graph, or no
                route joins them.
        """
        start = np.asarray(start, dtype=float).reshape(3)
        goals = [np.asarray(g, dtype=float).reshape(3) for g in goals]
        return self._plan(start, goals)[0]

    def _plan(self, start, goals, keep_coarse=False, on_coarse=None):
        t0 = time.perf_counter()
        timings = {"setup": self.build_time_s}
        stats = {"method": self.method, "n_directions": self.n_directions}
        if self._time_varying:
            if self._layers is None:
                self._layers = self._time_layers(float(start[2]))
            stats["time_dependent"] = {"records": len(self._layers),
                                       "depth_m": float(start[2])}
        s_cells, _ = self._link(start[:2], outgoing=True)
        if s_cells.size == 0:
            raise UnreachableError(
                f"start {start.tolist()} cannot leave its position: no water cell with "
                f"{self.d_safe:g} m clearance is in straight, clear reach")
        labels = ["goal" if len(goals) == 1 else f"goal {k + 1}" for k in range(len(goals))]
        direct = []
        for goal in goals:
            thr = min(self.d_safe, float(self.world.grid.clearance_at(start[:2])),
                      float(self.world.grid.clearance_at(goal[:2])))
            t_d, ok_d = self._segments(start[None, :2], goal[None, :2], thr)
            direct.append((float(t_d[0]), bool(ok_d[0])))

        coarse_info = None
        if self.method == "multires":
            tc = time.perf_counter()
            cg = self._coarse_graph()
            timings["coarse_build"] = cg.build_s
            coarse_info = cg.plan_corridor(start, goals, direct)
            timings["coarse"] = time.perf_counter() - tc
            stats.update(coarse_info["stats"])
            if on_coarse is not None:  # e.g. to another process's alternative search
                on_coarse(cg.portable(coarse_info))
        # the corridor (or, failing that, the chart) on the fine lattice
        moves1 = self.moves
        fallbacks = []
        routes = [None] * len(goals)
        fg = None
        attempt = 0
        while True:
            tg = time.perf_counter()
            if self.method == "lattice":
                fg = self._full_graph()
                region = "chart"
            elif attempt >= 2:
                fg = self._fine_graph(self.mask, moves1)
                region = "chart"
            else:
                widen = (1.0, 4.0)[attempt]
                fg = self._fine_graph(coarse_info["corridor"](widen), moves1)
                region = f"corridor x{widen:g}"
            timings["graph"] = timings.get("graph", 0.0) + (time.perf_counter() - tg)
            ts = time.perf_counter()
            dist, pred = self._fine_search(fg, start[:2])
            timings["search"] = timings.get("search", 0.0) + (time.perf_counter() - ts)
            missing = []
            for k, goal in enumerate(goals):
                if routes[k] is not None:
                    continue
                cells, t_graph = self._fine_route(fg, dist, pred, goal[:2])
                if cells is not None or (region == "chart"):
                    routes[k] = (cells, t_graph)
                elif coarse_info is not None and not coarse_info["reachable"][k]:
                    routes[k] = (None, np.inf)  # the coarse graph proves it unreachable
                else:
                    missing.append(k)
            if not missing:
                break
            fallbacks.append(f"{region}: goals {[k + 1 for k in missing]} not reached")
            attempt += 1
        stats.update({"fine_nodes": fg.n, "fine_edges": int(fg.csr.nnz), "region": region,
                      "fallbacks": fallbacks})
        self.n_edges = int(fg.csr.nnz)
        out = []
        for k, goal in enumerate(goals):
            cells, t_graph = routes[k]
            t_direct, ok_direct = direct[k]
            if cells is None and not ok_direct:
                raise UnreachableError(
                    f"{labels[k]} {goal.tolist()} cannot be reached from start "
                    f"{start.tolist()}: it lies in another water body, behind passages "
                    f"narrower than twice the {self.d_safe:g} m safety distance, or "
                    f"against a current the vehicle cannot overcome")
            res, t_post = self._finish(start, goal, cells, t_graph, direct[k])
            tm = dict(timings)
            tm.update(t_post)
            tm["total"] = time.perf_counter() - t0
            out.append(ReferenceResult(
                xyz=res[0], time_s=res[1].time_s, length_m=res[1].length_m,
                evaluation=res[1], waypoints=res[2], graph_time_s=res[3], n_nodes=fg.n,
                n_edges=int(fg.csr.nnz), timings_s=tm, stats=dict(stats)))
        return out, coarse_info

    def _finish(self, start, goal, cells, t_graph, direct):
        """Shortcut, polish and evaluate one route; compare with the straight line."""
        t_post = {}
        candidates = []  # (corners, graph time)
        if cells is not None and self._time_varying:  # the time-dependent lattice optimum
            candidates.append((np.vstack([start[:2], cells, goal[:2]]), t_graph))
        if cells is not None:
            ts = time.perf_counter()
            corners = self._shortcut(np.vstack([start[:2], cells, goal[:2]]))
            t_post["shortcut"] = time.perf_counter() - ts
            tp = time.perf_counter()
            # corners every INSERT_M metres at most, so the polish can bend the route
            corners = densify(np.column_stack([corners, np.zeros(len(corners))]),
                              self.INSERT_M)[:, :2]
            corners = self._polish(corners)
            t_post["polish"] = time.perf_counter() - tp
            candidates.append((corners, t_graph))
        t_direct, ok_direct = direct
        if ok_direct:
            candidates.append((np.array([start[:2], goal[:2]]), t_direct))
        te = time.perf_counter()
        best = None
        for corners, graph_time in candidates:
            xyz = self._with_depth(corners, start[2], goal[2])
            dense = densify(xyz, self.step)
            ev = evaluate_path(self.world, dense)
            if best is None or ev.time_s < best[1].time_s:
                best = (dense, ev, xyz, graph_time)
        t_post["evaluate"] = time.perf_counter() - te
        return best, t_post

    # --- line of sight and polish -----------------------------------------------------
    def _end_thresholds(self, chain):
        thr_start = min(self.d_safe, float(self.world.grid.clearance_at(chain[0])))
        thr_goal = min(self.d_safe, float(self.world.grid.clearance_at(chain[-1])))
        return thr_start, thr_goal

    def _shortcut(self, chain: np.ndarray, window: int = 24, rounds: int = 4) -> np.ndarray:
        """Line-of-sight pass: the fastest route through a subset of the chain's corners.

        Dynamic programming over the chain (K corners): any straight segment from corner i
        to a later corner j (j - i <= window) that is clear (safety distance, static
        obstacles, flyable) may replace the corners between them; the fastest such route
        is kept, so the time never grows. Repeated on the result (the window then spans
        farther) until nothing changes.
        """
        thr_start, thr_goal = self._end_thresholds(chain)
        chain = self._compress(chain, thr_start, thr_goal)
        for _ in range(rounds):
            K = chain.shape[0]
            if K <= 2:
                break
            I = np.concatenate([np.full(min(window, K - 1 - i), i) for i in range(K - 1)])
            J = I + np.concatenate([np.arange(1, min(window, K - 1 - i) + 1)
                                    for i in range(K - 1)])
            thr = np.full(I.size, self.d_safe)
            thr[I == 0] = min(self.d_safe, thr_start)
            thr[J == K - 1] = np.minimum(thr[J == K - 1], thr_goal)
            t, clear = self._segments(chain[I], chain[J], thr)
            clear |= J == I + 1  # the chain's own segments are part of the route already
            best = np.full(K, np.inf)
            best[0] = 0.0
            prev = np.full(K, -1)
            order = np.argsort(J, kind="stable")
            I, J, t, clear = I[order], J[order], t[order], clear[order]
            bounds = np.searchsorted(J, np.arange(K + 1))
            for j in range(1, K):
                lo, hi = bounds[j], bounds[j + 1]
                ok = clear[lo:hi]
                if not ok.any():
                    continue
                cand = np.where(ok, best[I[lo:hi]] + t[lo:hi], np.inf)
                k = int(np.argmin(cand))
                best[j], prev[j] = cand[k], I[lo + k]
            if not np.isfinite(best[K - 1]):  # a segment of the chain itself is not clear
                break
            keep = [K - 1]
            while keep[-1] != 0:
                keep.append(int(prev[keep[-1]]))
            keep = keep[::-1]
            if len(keep) == K:
                break
            chain = chain[keep]
        return chain

    def _compress(self, chain, thr_start, thr_goal) -> np.ndarray:
        """Drop the corners inside runs of one move (the chain goes straight on there),
        keeping a run whole wherever the straight segment is not clear when checked as
        one (its cut points differ from the edges')."""
        K = chain.shape[0]
        if K <= 2:
            return chain
        d = np.diff(chain, axis=0)
        cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
        dot = np.sum(d[:-1] * d[1:], axis=1)
        keep = np.ones(K, dtype=bool)
        keep[1:-1] = ~((np.abs(cross) <= 1e-9 * np.abs(dot)) & (dot > 0))
        every = self.RUN_KEEP
        if every:  # keep every few cells of a long run as a corner the DP may end at
            run_start = np.maximum.accumulate(np.where(keep, np.arange(K), 0))
            keep |= (np.arange(K) - run_start) % every == 0
        idx = np.flatnonzero(keep)
        if idx.size == K:
            return chain
        thr = np.full(idx.size - 1, self.d_safe)
        thr[0] = min(thr[0], thr_start)
        thr[-1] = min(thr[-1], thr_goal)
        _, clear = self._segments(chain[idx[:-1]], chain[idx[1:]], thr)
        for k in np.flatnonzero(~clear):
            keep[idx[k]:idx[k + 1] + 1] = True
        return chain[keep]

    def _polish(self, corners: np.ndarray, max_sweeps: int = 6) -> np.ndarray:
        """Move the interior corners while that makes the route faster.

        Red-black coordinate descent: every other corner at once (they share no segment)
        tries 8 displacements of h, h = res, res/2, res/4, res/8, and takes the best one
        that keeps both of its segments clear (safety distance at every cut point, static
        obstacles, flyable) and lowers their time. The time never grows.
        """
        P = np.array(corners, dtype=float)
        K = P.shape[0]
        if K <= 2:
            return P
        thr_start, thr_goal = self._end_thresholds(P)
        thr = np.full(K - 1, self.d_safe)
        thr[0] = min(thr[0], thr_start)
        thr[-1] = min(thr[-1], thr_goal)
        t_seg, clear = self._segments(P[:-1], P[1:], thr)
        if not clear.all():  # a corner set this pass cannot keep clear: leave it
            return P
        ang = np.arange(8) * (np.pi / 4)
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        # each corner's 8 candidates' first segments (from the corner before) and second
        # ones (to the corner after), kept with the step and the versions of the two
        # corners they join: a corner tried again because one neighbour moved reuses the
        # segments to the other (the same inputs, so the same numbers)
        ver = np.zeros(K, dtype=np.int64)  # how often each corner has moved
        halves = [(np.full((K, 8), np.inf), np.zeros((K, 8), dtype=bool),
                   np.full((K, 3), -1, dtype=np.int64)) for _ in range(2)]
        for hi, h in enumerate(self.res * np.array([1.0, 0.5, 0.25, 0.125])):
            active = np.ones(K, dtype=bool)
            active[[0, K - 1]] = False
            for _ in range(max_sweeps):
                moved = np.zeros(K, dtype=bool)
                for parity in (1, 2):
                    ks = np.arange(parity, K - 1, 2)
                    ks = ks[active[ks]]
                    if ks.size == 0:
                        continue
                    base = t_seg[ks - 1] + t_seg[ks]
                    m = ks.size
                    Q = P[ks][None, :, :] + h * dirs[:, None, :]  # (8, m, 2)
                    # the segments not kept, in one call: first ones, then second ones
                    ends, need = [], []
                    for side, (_, _, key) in enumerate(halves):
                        want = np.stack([np.full(m, hi), ver[ks - 1 + side], ver[ks + side]],
                                        axis=-1)
                        todo = np.flatnonzero((key[ks] != want).any(axis=1))
                        need.append((todo, want[todo]))
                        q = Q[:, todo].reshape(-1, 2)
                        other = np.tile(P[ks[todo] + (2 * side - 1)], (8, 1))
                        ends.append((other, q) if side == 0 else (q, other))
                        ends[-1] += (np.tile(thr[ks[todo] - 1 + side], 8),)
                    if need[0][0].size or need[1][0].size:
                        t, c = self._segments(np.vstack([e[0] for e in ends]),
                                              np.vstack([e[1] for e in ends]),
                                              np.concatenate([e[2] for e in ends]))
                        n0 = 8 * need[0][0].size
                        for (tt, cc, key), (todo, want), sl in zip(
                                halves, need, (slice(0, n0), slice(n0, None))):
                            tt[ks[todo]] = t[sl].reshape(8, -1).T
                            cc[ks[todo]] = c[sl].reshape(8, -1).T
                            key[ks[todo]] = want
                    t1, t2 = halves[0][0][ks].T, halves[1][0][ks].T
                    ok = halves[0][1][ks].T & halves[1][1][ks].T
                    gain = np.where(ok, base[None, :] - (t1 + t2), -np.inf)
                    kbest = np.argmax(gain, axis=0)
                    cols = np.arange(m)
                    sel = gain[kbest, cols] > 1e-9
                    upd = ks[sel]
                    if upd.size:
                        P[upd] = Q[kbest[sel], cols[sel]]
                        t_seg[upd - 1] = t1[kbest[sel], cols[sel]]
                        t_seg[upd] = t2[kbest[sel], cols[sel]]
                        moved[upd] = True
                        ver[upd] += 1
                if not moved.any():
                    break
                # a corner is worth trying again when it or a neighbour moved
                active = moved.copy()
                active[1:] |= moved[:-1]
                active[:-1] |= moved[1:]
                active[[0, K - 1]] = False
        return P

    @staticmethod
    def _with_depth(corners: np.ndarray, z_start: float, z_goal: float) -> np.ndarray:
        """Corners (K, 2) -> (K, 3) with depth linear in horizontal distance."""
        h = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(corners, axis=0).T))])
        frac = h / h[-1] if h[-1] > 0 else np.linspace(0.0, 1.0, len(h))
        return np.column_stack([corners, z_start + frac * (z_goal - z_start)])

    # --- coarse graph -----------------------------------------------------------------
    def _coarse_graph(self) -> "_CoarseGraph":
        if self._coarse is None:
            self._coarse = _CoarseGraph(self, self.coarse_cell_px)
        return self._coarse

    # --- homotopy classes -------------------------------------------------------------
    def _island_rays(self):
        """The islands that tell routes apart, each with a ray to the north edge.

        An island is a 4-connected forbidden region (not allowed: land within the safety
        distance, or a static obstacle), not touching the chart's edge, of at least
        ``island_min_px`` cells. Its ray starts at its deepest cell (largest d - clearance
        or radius - distance) and runs north (+x). Returns (y, x, weight) sorted by y:
        ray positions and random uint64 weights (fixed seed), or None without islands.
        """
        if self._islands is not None:
            return self._islands if len(self._islands[0]) else None
        H, W, res = self.H, self.W, self.res
        forb = ~self.mask
        lab, n = ndimage.label(forb)  # 4-connected: the dual of the allowed 8-connectivity
        if n == 0:
            self._islands = (np.zeros(0), np.zeros(0), np.zeros(0, np.uint64))
            return None
        size = np.bincount(lab.ravel(), minlength=n + 1)
        edge = _unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
        keep = size >= self.island_min_px
        keep[0] = False
        keep[edge] = False
        depth = self.d_safe - self._clr
        xs = (np.arange(H) + 0.5) * res
        ys = (np.arange(W) + 0.5) * res
        depth = np.array(depth)
        for cxy, r in zip(self._obs_c, self._obs_r):
            i0, i1 = max(0, int((cxy[0] - r) / res) - 1), min(H, int((cxy[0] + r) / res) + 2)
            j0, j1 = max(0, int((cxy[1] - r) / res) - 1), min(W, int((cxy[1] + r) / res) + 2)
            if i1 > i0 and j1 > j0:
                inside = r - np.hypot(xs[i0:i1, None] - cxy[0], ys[None, j0:j1] - cxy[1])
                depth[i0:i1, j0:j1] = np.maximum(depth[i0:i1, j0:j1], inside)
        cells = np.flatnonzero(keep[lab.ravel()])
        if cells.size == 0:
            self._islands = (np.zeros(0), np.zeros(0), np.zeros(0, np.uint64))
            return None
        deep = _argmax_by_label(cells, lab.ravel(), depth.ravel(), n)[keep[1:]]
        xy = self._cell_xy(deep)
        w = np.random.default_rng(20261216).integers(1, 2 ** 63, size=deep.size,
                                                      dtype=np.uint64) * np.uint64(2) + np.uint64(1)
        o = np.argsort(xy[:, 1], kind="stable")
        self._islands = (xy[o, 1], xy[o, 0], w[o])
        return self._islands

    def _crossings(self, P, Q) -> np.ndarray:
        """h-signature hash of segments P -> Q (m, 2): sum of +-weight of every island ray
        crossed (+ eastward), in uint64 arithmetic (m,)."""
        out = np.zeros(P.shape[0], dtype=np.uint64)
        isl = self._island_rays()
        if isl is None or P.shape[0] == 0:
            return out
        yo, xo, w = isl
        ylo = np.minimum(P[:, 1], Q[:, 1])
        yhi = np.maximum(P[:, 1], Q[:, 1])
        lo = np.searchsorted(yo, ylo, side="right")
        hi = np.searchsorted(yo, yhi, side="right")
        cnt = hi - lo
        if cnt.sum() == 0:
            return out
        seg = np.repeat(np.arange(P.shape[0]), cnt)
        o = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt) + lo[seg]
        py, qy = P[seg, 1], Q[seg, 1]
        x = P[seg, 0] + (yo[o] - py) / (qy - py) * (Q[seg, 0] - P[seg, 0])
        hit = x >= xo[o]
        seg, o, east = seg[hit], o[hit], (qy > py)[hit]
        contrib = np.where(east, w[o], np.uint64(0) - w[o])
        np.add.at(out, seg, contrib)
        return out

    def route_key(self, xy) -> int:
        """Homotopy-class hash of a polyline (K, 2) (equal for routes of one class)."""
        xy = np.asarray(xy, float)[:, :2]
        return int(self._crossings(xy[:-1], xy[1:]).sum(dtype=np.uint64))

    @staticmethod
    def _propagate(e, pred, root):
        """Sums of ``e`` (uint64 per node: its tree edge) from the root down to every node
        (pointer jumping)."""
        P = np.where(pred < 0, root, pred).astype(np.int64)
        P[root] = root
        Hs = e.copy()
        Hs[root] = 0
        while True:
            if np.all(P == root):
                return Hs
            Hs = Hs + Hs[P]
            P = P[P]

    def _classes(self, cg, fwd, bwd, start_xy, goal_xy, T):
        """Best via-node route of each homotopy class: [(coarse time, node)], fastest first."""
        n = cg.n
        pos_f = np.vstack([cg.rep_xy, start_xy[None]])
        pos_b = np.vstack([cg.rep_xy, goal_xy[None]])
        pf = np.where(fwd[1] < 0, n, fwd[1])
        pb = np.where(bwd[1] < 0, n, bwd[1])
        ef = self._crossings(pos_f[pf], pos_f)  # edge parent -> node
        eb = self._crossings(pos_b, pos_b[pb])  # edge node -> parent (towards the goal)
        ef[n] = 0
        eb[n] = 0
        key = (self._propagate(ef, pf, n) + self._propagate(eb, pb, n))[:n]
        ok = np.flatnonzero(np.isfinite(T))
        order = ok[np.lexsort((T[ok], key[ok]))]
        ks = key[order]
        first = np.ones(order.size, dtype=bool)
        first[1:] = ks[1:] != ks[:-1]
        best = order[first]
        best = best[np.argsort(T[best], kind="stable")]
        return [(float(T[v]), int(v)) for v in best]

    def plan_alternatives(self, start, goal, k: int = 4, *, max_stretch: float = 1.5,
                          max_shared: float = 0.8, ahead=None) -> list[ReferenceResult]:
        """Up to ``k`` genuinely different routes from ``start`` to ``goal``, fastest first.

        The first is :meth:`plan`'s route. The others are the best coarse routes of other
        homotopy classes (other sides of islands, other channels: see the module
        docstring) that are at most ``max_stretch`` times slower on the coarse graph and
        of which at most ``max_shared`` of the length lies within two blocks of a route
        already taken; each is searched on the fine lattice (16 directions) in a narrow
        corridor of its own, shortened and polished like the main route, and kept if it is
        still of a class of its own. Each result's ``stats["route_key"]`` is its class.

        ``ahead``: optional, the candidates' fine routes computed elsewhere (another
        process running :meth:`AlternativeSearch.speculate`): an object with
        ``main_route(waypoints)``, called once the main route is known, and
        ``fetch(search, i)``, called before candidate ``i``'s fine route is computed here
        (it may hand it over with ``search.provide``), and optionally ``coarse(portable)``,
        called with the coarse graph's searches as soon as they are done (what
        :meth:`alternative_search` takes as ``coarse``), and ``listed()``: the other
        search's (``classes``, its planner's islands) if it has them, else None (then
        they are made here: the same values). The routes are the same with or
        without it: a candidate's fine route depends only on its coarse route.

        Raises:
            UnreachableError: as :meth:`plan`.
        """
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        start = np.asarray(start, dtype=float).reshape(3)
        goal = np.asarray(goal, dtype=float).reshape(3)
        results, info = self._plan(
            start, [goal], on_coarse=None if ahead is None else getattr(ahead, "coarse", None))
        main = results[0]
        if k == 1:
            main.stats["route_key"] = self.route_key(main.waypoints)
            return [main]
        if ahead is not None:
            ahead.main_route(main.waypoints)
        listed = getattr(ahead, "listed", None)
        listed = None if listed is None else listed()
        if listed is not None and self._islands is None:
            self._islands = listed[1]
        search = AlternativeSearch(self, start, goal, k, max_stretch=max_stretch,
                                   max_shared=max_shared, coarse=info,
                                   classes=None if listed is None else listed[0])
        return search.finish(main, fetch=None if ahead is None else ahead.fetch)

    def alternative_search(self, start, goal, k: int = 4, *, max_stretch: float = 1.5,
                           max_shared: float = 0.8, coarse=None) -> "AlternativeSearch":
        """The :class:`AlternativeSearch` :meth:`plan_alternatives` makes (the same
        arguments), built without the main route's search, for
        :meth:`AlternativeSearch.speculate`: on its own coarse graph and searches (the
        same as the main search's), or on ``coarse``, another planner's (of the same
        world), as ``plan_alternatives``' ``ahead.coarse`` receives them. With
        ``coarse`` this planner's coarse graph is then a view of that one's: enough for
        the alternatives, not for :meth:`plan`."""
        if k < 2:
            raise ValueError(f"k must be >= 2, got {k}")
        start = np.asarray(start, dtype=float).reshape(3)
        goal = np.asarray(goal, dtype=float).reshape(3)
        if self._time_varying and self._layers is None:  # as _plan sets them (same start)
            self._layers = self._time_layers(float(start[2]))
        if coarse is not None:
            self._coarse = _CoarseGraph.view(self, coarse)
            coarse = {"fwd": coarse["fwd"], "bwd": coarse["bwd"]}
        return AlternativeSearch(self, start, goal, k, max_stretch=max_stretch,
                                 max_shared=max_shared, coarse=coarse)

    def _alternative_route(self, cg, route, start, goal):
        """The fine route of one coarse via-route (16 directions, in its own narrow
        corridor), shortened and polished: (best as :meth:`_finish` gives it, fine nodes,
        fine edges, timings) or None where the corridor does not join the ends."""
        ta = time.perf_counter()
        near_m = 2 * cg.f * self.res
        node_mask = cg.cells_of_blocks(cg.widen(cg.blocks_of([route]), near_m))
        fg = self._fine_graph(node_mask, lattice_moves(16))
        dist, pred = self._fine_search(fg, start[:2])
        cells, t_graph = self._fine_route(fg, dist, pred, goal[:2])
        if cells is None:
            return None
        best, t_post = self._finish(start, goal, cells, t_graph, (np.inf, False))
        tm = {"alternative": time.perf_counter() - ta}
        tm.update(t_post)
        return best, fg.n, int(fg.csr.nnz), tm

    def _shared(self, cg, xy, blocks) -> float:
        """Fraction of polyline xy (K, 2) that lies in the given (Hb, Wb) blocks."""
        step = 0.5 * cg.f * self.res
        pts = densify(np.column_stack([xy, np.zeros(len(xy))]), step)[:, :2]
        bi = np.clip((pts[:, 0] / self.res).astype(np.int64) // cg.f, 0, cg.Hb - 1)
        bj = np.clip((pts[:, 1] / self.res).astype(np.int64) // cg.f, 0, cg.Wb - 1)
        return float(blocks[bi, bj].mean())


class _Need(Exception):
    """In :meth:`AlternativeSearch.speculate`: the selection needs candidate ``i`` next."""

    def __init__(self, i: int):
        super().__init__(i)
        self.i = i


class AlternativeSearch:
    """:meth:`ReferencePlanner.plan_alternatives` after its main search: built from the
    coarse searches (from the start, and back from the goal), it lists the homotopy
    classes' best via-node routes (the candidates, by index into ``classes``);
    :meth:`finish` then, given the main route, fine-searches the candidates in order and
    keeps those of a class of their own.

    A candidate's fine route (:meth:`fine`) depends only on its coarse route, so it can
    be computed ahead, in another process (:meth:`speculate`, :meth:`portable`), and
    handed to this one (:meth:`provide`): :meth:`finish` gives the same routes whoever
    computed which.
    """

    def __init__(self, rp: ReferencePlanner, start, goal, k: int, *, max_stretch: float,
                 max_shared: float, coarse=None, classes=None):
        self.t0 = time.perf_counter()
        self.rp, self.start, self.goal, self.k = rp, start, goal, int(k)
        self.max_stretch, self.max_shared = float(max_stretch), float(max_shared)
        self.cg = cg = rp._coarse_graph()
        if coarse is None:
            self.fwd = cg.search(start[:2], forward=True)
            self.bwd = cg.search(goal[:2], forward=False)
        else:  # the main search's own (the same searches)
            self.fwd, self.bwd = coarse["fwd"], coarse["bwd"][0]
        self._fine = {}  # candidate -> record (see fine) or None
        if classes is not None:  # another search's, of the same coarse searches
            self.classes = [(float(t), int(v)) for t, v in classes]
            return
        T = self.fwd[0][:cg.n] + self.bwd[0][:cg.n]
        self.classes = []
        if np.isfinite(T).any():
            classes = rp._classes(cg, self.fwd, self.bwd, start[:2], goal[:2], T)
            best_T = classes[0][0]
            self.classes = [c for c in classes if not c[0] > max_stretch * best_T]

    def _route(self, i: int) -> np.ndarray:
        """Candidate i's coarse via-node route (K, 2)."""
        return self.cg.via_route(self.fwd, self.bwd, self.classes[i][1], self.start[:2],
                                 self.goal[:2])

    def fine(self, i: int):
        """Candidate i's fine route (16 directions, its own corridor, shortened and
        polished), computed once: (waypoints (K, 3), graph time, fine nodes, fine edges,
        timings, dense path or None, evaluation or None), or None where its corridor does
        not join the ends."""
        if i not in self._fine:
            got = self.rp._alternative_route(self.cg, self._route(i), self.start, self.goal)
            if got is None:
                self._fine[i] = None
            else:
                (dense, ev, xyz, graph_time), n_nodes, n_edges, tm = got
                self._fine[i] = (xyz, graph_time, n_nodes, n_edges, tm, dense, ev)
        return self._fine[i]

    def portable(self, i: int):
        """:meth:`fine`'s record of candidate i without the dense path and its
        evaluation (re-made from the waypoints where the route is kept: the same
        numbers), small enough to send between processes."""
        rec = self.fine(i)
        return None if rec is None else rec[:5] + (None, None)

    def provide(self, i: int, record) -> None:
        """Candidate i's record (:meth:`portable` or :meth:`fine`, computed elsewhere)."""
        self._fine.setdefault(int(i), record)

    def _select(self, main_xy, slots: int, fine_of):
        """The selection loop: candidates in order, each fine-searched (``fine_of(i)``,
        a record) if its coarse route is of a class not taken yet and shares at most
        ``max_shared`` with the routes taken, kept if its fine route still does; stops
        at ``slots`` kept or 3 k fine searches. ``main_xy``: the main route's waypoints,
        taken first (or None). Returns [(i, route key, record)] of those kept."""
        rp, cg = self.rp, self.cg
        near_m = 2 * cg.f * rp.res
        keys, taken_blocks = set(), []
        if main_xy is not None:
            keys.add(rp.route_key(main_xy))
            taken_blocks.append(cg.widen(cg.blocks_of([main_xy[:, :2]]), near_m))
        kept = []
        tried = 0
        for i in range(len(self.classes)):
            if len(kept) >= slots or tried >= 3 * self.k:
                break
            route = self._route(i)
            if rp.route_key(route) in keys or any(
                    rp._shared(cg, route, tb) > self.max_shared for tb in taken_blocks):
                continue
            tried += 1
            rec = fine_of(i)
            if rec is None:
                continue
            xyz = rec[0]
            key = rp.route_key(xyz)
            if key in keys or any(rp._shared(cg, xyz[:, :2], tb) > self.max_shared
                                  for tb in taken_blocks):
                continue
            keys.add(key)
            taken_blocks.append(cg.widen(cg.blocks_of([xyz[:, :2]]), near_m))
            kept.append((i, key, rec))
        return kept

    def finish(self, main: ReferenceResult, fetch=None) -> list[ReferenceResult]:
        """``main`` (the main route, :meth:`ReferencePlanner.plan`'s) and up to k - 1
        other routes, fastest first, as :meth:`ReferencePlanner.plan_alternatives`.

        ``fetch(search, i)``: optional, called before candidate i's fine route is
        computed here; it may :meth:`provide` it."""
        rp = self.rp
        main.stats["route_key"] = rp.route_key(main.waypoints)

        def fine_of(i):
            if fetch is not None and i not in self._fine:
                fetch(self, i)
            return self.fine(i)

        out = [main]
        for i, key, (xyz, graph_time, n_nodes, n_edges, tm, dense, ev) in self._select(
                main.waypoints, self.k - 1, fine_of):
            if ev is None:  # computed elsewhere: the dense path and its evaluation here
                dense = densify(xyz, rp.step)
                ev = evaluate_path(rp.world, dense)
            out.append(ReferenceResult(
                xyz=dense, time_s=ev.time_s, length_m=ev.length_m, evaluation=ev,
                waypoints=xyz, graph_time_s=graph_time, n_nodes=n_nodes,
                n_edges=n_edges, timings_s=dict(tm),
                stats={"route_key": key, "coarse_time_s": self.classes[i][0],
                       "fine_nodes": n_nodes}))
        out.sort(key=lambda r: r.time_s)
        for r in out:
            r.stats["alternatives_s"] = time.perf_counter() - self.t0
        return out

    def speculate(self, channel) -> None:
        """Compute candidates' fine routes ahead of another process's :meth:`finish`.

        The order is :meth:`finish`'s selection run on what is known here: before the
        main route arrives, with no main route and k routes to keep (on the bench charts
        a superset of what :meth:`finish` needs, plus the main route's own class); once
        it has arrived, with it (exactly what :meth:`finish` will need). Each candidate
        is announced (``channel.started(i)``) before it is computed and sent
        (``channel.done(i, record)``, :meth:`portable`) after; between candidates
        ``channel.update(block)`` reads the other process's news into
        ``channel.main`` (the main route's waypoints, or None), ``channel.taken`` (the
        candidates it computes itself: here each counts as kept, with its coarse route
        standing in for its fine route, so that the guess goes on past it with the
        candidates that are then next) and
        ``channel.stopped``. Ends when stopped, or when the selection with the main route
        needs nothing more. The work is bounded by counts (at most 3 k candidates per
        selection), never by time; what it computes never changes the routes
        :meth:`finish` gives."""
        while True:
            channel.update(block=False)
            if channel.stopped:
                return
            main_xy = channel.main

            def fine_of(i):
                if i in self._fine:
                    return self._fine[i]
                if i in channel.taken:  # not known here: guessed kept, as its coarse route
                    route = self._route(i)
                    return (np.column_stack([route, np.zeros(len(route))]),)
                raise _Need(i)

            try:
                self._select(main_xy, self.k if main_xy is None else self.k - 1, fine_of)
            except _Need as need:
                channel.update(block=False)  # taken meanwhile? (then guessed past)
                if channel.stopped or need.i in channel.taken:
                    continue
                channel.started(need.i)
                self.fine(need.i)
                channel.done(need.i, self.portable(need.i))
                continue
            if main_xy is not None:
                return
            channel.update(block=True)  # all guessed: wait for the main route


class _CoarseGraph:
    """Blocks of f x f cells; each 8-connected piece of allowed cells in a block is a node.

    Node k (label k + 1) sits at its piece's representative cell. Built once per planner;
    see the module docstring.
    """

    def __init__(self, rp: ReferencePlanner, f: int):
        t0 = time.perf_counter()
        self.rp = rp
        self.f = f
        H, W = rp.H, rp.W
        self.Hb, self.Wb = Hb, Wb = -(-H // f), -(-W // f)
        mask = rp.mask
        # label the pieces: a one-cell gap between blocks keeps 8-connectivity inside them
        ri = np.arange(H) + np.arange(H) // f
        ci = np.arange(W) + np.arange(W) // f
        ext = np.zeros((H + Hb - 1, W + Wb - 1), dtype=bool)
        ext[np.ix_(ri, ci)] = mask
        lab_ext, n = ndimage.label(ext, structure=np.ones((3, 3), dtype=bool))
        lab = lab_ext[np.ix_(ri, ci)].astype(np.int32)
        del lab_ext, ext
        self.n = n
        self.lab = lab.reshape(-1)  # flat, 0 = no node
        # representative: the cell of largest clearance of each piece
        # representative: the piece's clearest cell, the one nearest the block's centre
        # among those more than a block clear (a regular lattice in open water)
        cells = np.flatnonzero(mask)
        off = 0.5 * (f - 1)
        # (i % f - off)^2 + (j % f - off)^2 from one row and one column (the same values)
        dist2 = ((np.arange(H) % f - off) ** 2)[:, None] + ((np.arange(W) % f - off) ** 2)
        score = np.where(mask, np.minimum(rp._clr_flat.reshape(H, W), rp.d_safe + f * rp.res)
                         - 1e-3 * rp.res * dist2, -np.inf).reshape(-1)
        self.rep_cell = _argmax_by_label(cells, self.lab, score, n)
        del cells, dist2
        self.rep_xy = rp._cell_xy(self.rep_cell)
        rep_clr = rp._clr_flat[self.rep_cell]
        self.node_block = (self.rep_cell // W // f) * Wb + (self.rep_cell % W) // f
        # links: fine 8-neighbours in different pieces (across a block boundary)
        keys = []
        for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = lab[0:H - di, max(0, -dj):W - max(0, dj)]
            b = lab[di:H, max(0, dj):W - max(0, -dj)]
            if dj == 1 and di == 0:  # walk down the columns: one boundary's pairs in a row
                a, b = a.T, b.T
            sel = (a > 0) & (b > 0) & (a != b)
            u, v = a[sel].astype(np.int64), b[sel].astype(np.int64)
            k = np.minimum(u, v) * (n + 1) + np.maximum(u, v)
            if k.size:  # most repeats are neighbours: drop them before the sort
                k = k[np.concatenate([[True], k[1:] != k[:-1]])]
            keys.append(k)
        keys = _unique(np.concatenate(keys))
        eu, ev = keys // (n + 1) - 1, keys % (n + 1) - 1
        # knight moves between the main pieces (best representative) of blocks, where the
        # straight link is clear (Lipschitz bound, else the cut points are checked)
        rep_score = score[self.rep_cell]
        main = _argmax_by_label(np.arange(n), self.node_block + 1, rep_score, Hb * Wb,
                                missing=-1)
        bi, bj = np.divmod(np.arange(Hb * Wb), Wb)
        ku, kv = [], []
        for di, dj in ((1, 2), (2, 1), (1, -2), (2, -1)):
            ok = (bi + di < Hb) & (bj + dj >= 0) & (bj + dj < Wb)
            src = np.flatnonzero(ok)
            dst = (bi[src] + di) * Wb + bj[src] + dj
            u, v = main[src], main[dst]
            sel = (u >= 0) & (v >= 0)
            u, v = u[sel], v[sel]
            pa, pb = self.rep_xy[u], self.rep_xy[v]
            Lk = np.hypot(*(pa - pb).T)
            easy = np.minimum(rep_clr[u], rep_clr[v]) - Lk / math.sqrt(2.0) >= rp.d_safe
            easy &= _segment_circle_clear(pa, pb, rp._obs_c, rp._obs_r)
            hard = np.flatnonzero(~easy)
            if hard.size:
                easy[hard] = rp._clear(pa[hard], pb[hard], rp.d_safe)
            ku.append(u[easy])
            kv.append(v[easy])
        eu = np.concatenate([eu] + ku)
        ev = np.concatenate([ev] + kv)
        t_f, t_b = self._edge_times(eu, ev)
        self.eu, self.ev = eu, ev
        rows = np.concatenate([eu, ev])
        cols = np.concatenate([ev, eu])
        self.csr = sparse.csr_matrix((np.concatenate([t_f, t_b]), (rows, cols)),
                                     shape=(n, n))
        self.csr_t = self.csr.T.tocsr()
        self.build_s = time.perf_counter() - t0

    def portable(self, coarse_info) -> dict:
        """What :meth:`view` needs (the block layout, the nodes' positions) and
        ``plan_corridor``'s searches (``coarse_info``): to send to another process."""
        return {"f": self.f, "Hb": self.Hb, "Wb": self.Wb, "n": self.n,
                "rep_xy": self.rep_xy, "fwd": coarse_info["fwd"], "bwd": coarse_info["bwd"]}

    @classmethod
    def view(cls, rp: ReferencePlanner, portable: dict) -> "_CoarseGraph":
        """A coarse graph of ``rp`` made from another planner's :meth:`portable` (of the
        same world, so the same graph): its blocks and nodes' positions, enough for
        :class:`AlternativeSearch` (``via_route``, ``blocks_of``, ``widen``,
        ``cells_of_blocks``), no edges to search."""
        cg = cls.__new__(cls)
        cg.rp = rp
        cg.f, cg.Hb, cg.Wb, cg.n = (int(portable[key]) for key in ("f", "Hb", "Wb", "n"))
        cg.rep_xy = portable["rep_xy"]
        cg.build_s = 0.0
        return cg

    def _edge_times(self, u, v):
        """Forward and backward times of the straight links between nodes u and v, in the
        mean of the currents at both ends (a ranking, never reported)."""
        rp = self.rp
        a, b = self.rep_xy[u], self.rep_xy[v]
        d = b - a
        L = np.hypot(d[:, 0], d[:, 1])
        if rp._still:
            t = L / rp.V
            return t, t
        e = np.divide(d, L[:, None], out=np.zeros_like(d), where=L[:, None] > 0)
        c_node = rp._sample(self.rep_xy)
        c = 0.5 * (c_node[u] + c_node[v])
        # unflyable: 0.1 V, a slow but open link
        s_f, _, s_b, _ = _speeds(e[:, 0], e[:, 1], c[:, 0], c[:, 1], rp.V)
        return L / s_f, L / s_b

    # --- searches -----------------------------------------------------------------------
    def _links(self, p, outgoing: bool):
        """Coarse nodes linked to point p: (nodes, times), via the fine links."""
        rp = self.rp
        cells, t = rp._link(p, outgoing=outgoing)
        if cells.size == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        nodes = self.lab[cells].astype(np.int64) - 1
        a = rp._cell_xy(cells)
        b = self.rep_xy[nodes]
        t = t + np.hypot(*(b - a).T) / rp.V
        order = np.lexsort((t, nodes))
        nodes, t = nodes[order], t[order]
        first = np.ones(nodes.size, dtype=bool)
        first[1:] = nodes[1:] != nodes[:-1]
        return nodes[first], t[first]

    def search(self, p, forward: bool):
        """Dijkstra from point p (forward) or to it (backward, on the reversed graph).

        Returns (dist, pred) over the n nodes + the point (index n).
        """
        nodes, t = self._links(p, outgoing=forward)
        g = self.csr if forward else self.csr_t
        n = self.n
        indptr = np.concatenate([g.indptr, [g.indptr[-1] + nodes.size]])
        indices = np.concatenate([g.indices, nodes])
        data = np.concatenate([g.data, t])
        ext = sparse.csr_matrix((data, indices, indptr), shape=(n + 1, n + 1))
        return dijkstra(ext, directed=True, indices=n, return_predecessors=True)

    @staticmethod
    def tree_path(pred, v, root):
        """Nodes from v up the tree to (not including) root."""
        out = []
        while v != root and v >= 0:
            out.append(int(v))
            v = int(pred[v])
        return out

    def via_route(self, fwd, bwd, v, start_xy, goal_xy):
        """The route through node v: forward tree to v, backward tree from v (xy)."""
        n = self.n
        up = self.tree_path(fwd[1], v, n)[::-1]
        down = self.tree_path(bwd[1], v, n)[1:]
        return np.vstack([start_xy[None], self.rep_xy[up + down], goal_xy[None]])

    # --- corridor -----------------------------------------------------------------------
    def blocks_of(self, routes) -> np.ndarray:
        """(Hb, Wb) bool: the blocks the polylines (lists of (K, 2) xy) pass through."""
        step = 0.5 * self.f * self.rp.res
        mark = np.zeros((self.Hb, self.Wb), dtype=bool)
        for xy in routes:
            pts = densify(np.column_stack([xy, np.zeros(len(xy))]), step)[:, :2]
            bi = np.clip((pts[:, 0] / self.rp.res).astype(np.int64) // self.f, 0, self.Hb - 1)
            bj = np.clip((pts[:, 1] / self.rp.res).astype(np.int64) // self.f, 0, self.Wb - 1)
            mark[bi, bj] = True
        return mark

    def widen(self, mark: np.ndarray, width_m: float) -> np.ndarray:
        """Blocks within width_m of a marked block (Euclidean, on the block grid)."""
        wb = width_m / (self.f * self.rp.res)
        if not mark.any():
            return mark
        return ndimage.distance_transform_edt(~mark) <= wb

    def cells_of_blocks(self, blocks: np.ndarray) -> np.ndarray:
        """(H, W) bool: allowed cells inside the given blocks."""
        f, H, W = self.f, self.rp.H, self.rp.W
        full = np.repeat(np.repeat(blocks, f, axis=0), f, axis=1)[:H, :W]
        return full & self.rp.mask

    def plan_corridor(self, start, goals, direct):
        """Coarse searches for every goal and the corridor the fine search will use.

        The corridor is, per goal, the band of ``corridor_m`` around the best coarse route,
        and the near-optimal region: every coarse node whose best route through it is at
        most ``corridor_eps`` slower than the best (widened by one block), taken fastest
        first up to ``corridor_budget`` times the band's cells. (The coarse times are
        rough in narrow water; the region holds the routes that are close to the best at
        the coarse level, the fine search decides among them.)

        Returns a dict: "corridor" (callable widen factor -> (H, W) node mask),
        "reachable" (per goal: the coarse graph joins it), "fwd" and "bwd" (the searches),
        "stats".
        """
        rp = self.rp
        fwd = self.search(start[:2], forward=True)
        piece_cells = np.bincount(self.lab, minlength=self.n + 1)[1:]
        routes, regions, reachable, bwds, region_nodes = [], [], [], [], []
        for k, goal in enumerate(goals):
            bwd = self.search(goal[:2], forward=False)
            bwds.append(bwd)
            T = fwd[0][:self.n] + bwd[0][:self.n]
            ok = np.flatnonzero(np.isfinite(T))
            # a goal right beside the start may be linked by both, without any node
            reachable.append(bool(ok.size) or direct[k][1])
            if not ok.size:
                region_nodes.append(0)
                continue
            order = ok[np.argsort(T[ok], kind="stable")]
            route = self.via_route(fwd, bwd, int(order[0]), start[:2], goal[:2])
            routes.append(route)
            band = self.widen(self.blocks_of([route]), rp.corridor_m)
            budget = rp.corridor_budget * float(self.cells_of_blocks(band).sum())
            within = T[order] <= (1.0 + rp.corridor_eps) * T[order[0]]
            within &= np.cumsum(piece_cells[order]) <= budget
            sel = order[:int(np.argmin(within)) if not within.all() else order.size]
            region = np.zeros(self.Hb * self.Wb, dtype=bool)
            region[self.node_block[sel]] = True
            regions.append(region.reshape(self.Hb, self.Wb))
            region_nodes.append(int(sel.size))
        ends = [np.array([p[:2], p[:2]]) for p in [start] + list(goals)]
        band_mark = self.blocks_of(routes + ends)
        region_mark = np.zeros((self.Hb, self.Wb), dtype=bool)
        for r in regions:
            region_mark |= r
        block_m = self.f * rp.res

        def corridor(widen_factor: float) -> np.ndarray:
            blocks = self.widen(band_mark, rp.corridor_m * widen_factor)
            blocks |= self.widen(region_mark, block_m * widen_factor)
            return self.cells_of_blocks(blocks)

        return {"corridor": corridor, "reachable": reachable, "fwd": fwd, "bwd": bwds,
                "stats": {"coarse_nodes": self.n, "coarse_edges": int(self.csr.nnz),
                          "region_nodes": region_nodes}}


def reference_path(world, start, goal, *, n_directions: int = 32,
                   method: str = "multires") -> ReferenceResult:
    """Fastest route from ``start`` to ``goal`` by graph search in the current.

    Convenience for one pair; build a :class:`ReferencePlanner` once to plan several.

    Raises:
        UnreachableError: the goal cannot be reached (message names the goal).
    """
    return ReferencePlanner(world, n_directions=n_directions, method=method).plan(start, goal)
