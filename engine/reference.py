"""A reference planner: time-optimal graph search over the chart's cells in the current.

After Garau et al.'s A* in current fields: the nodes are the centres of the water cells
whose clearance is at least the safety distance and that lie outside every static
obstacle's collision radius; each node links to its neighbours in 16 (or 8, or 32)
directions. An edge's time is integrated in the current with the exact kinematics of
docs/model.md: the edge is cut into ceil(L / step) equal parts (the same parts
:func:`engine.evaluate.densify` makes), each flown at the ground speed for the current at
its midpoint. An edge exists only if every part is flyable, every cut point keeps the
safety distance and the whole segment stays outside every static obstacle (exact
segment-circle distance). Dijkstra (scipy.sparse.csgraph) gives the fastest route; a
line-of-sight pass (dynamic programming over the route's corners) then replaces runs of
edges by straight segments wherever that is still clear and faster, and the straight
start-goal line is taken when it is clear and faster still, so that in still open water
the route is the straight line. Edges near the coast have their cut points checked; one
whose end nodes are both farther than d + L/sqrt(2) from land is clear by the Lipschitz
bound of docs/model.md.

What it does not model: moving obstacles are ignored (a static graph cannot hold them
exactly); they are, like every other constraint, judged in the returned ``evaluation``.
The search is horizontal; depth then varies linearly with horizontal distance from the
start depth to the goal depth. Corners are sharp, so the yaw-rate limit is not respected:
this is an oracle for the travel time, not a flyable plan.

It runs with every plan: the graph is built once per world with vectorised NumPy
(:class:`ReferencePlanner`) and searched once per start (several goals share one search).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from engine.evaluate import PathEvaluation, densify, evaluate_path
from engine.kinematics import ground_speed
from maps.errors import InputError


class UnreachableError(InputError):
    """The goal cannot be reached from the start (another water body, passages narrower
    than twice the safety distance, or a current too strong)."""


_HALF_DIRECTIONS = {
    # one of each opposite pair; the reverse edge shares its sample points
    8: [(1, 0), (0, 1), (1, 1), (1, -1)],
    16: [(1, 0), (0, 1), (1, 1), (1, -1), (2, 1), (1, 2), (2, -1), (1, -2)],
}
_HALF_DIRECTIONS[32] = _HALF_DIRECTIONS[16] + [(3, 1), (1, 3), (3, -1), (1, -3),
                                               (3, 2), (2, 3), (3, -2), (2, -3)]


@dataclass(frozen=True, eq=False)
class ReferenceResult:
    """The reference planner's route.

    Attributes:
        xyz: (N, 3) the route, densified so that no segment exceeds the sample step.
        time_s: travel time of ``xyz`` by the evaluator (s).
        length_m: 3-D length of ``xyz`` (m).
        evaluation: the evaluator's full judgement of ``xyz`` (moving obstacles included).
        waypoints: (K, 3) the route's corners after the line-of-sight pass.
        graph_time_s: the graph's own (horizontal) time of the Dijkstra route, before the
            line-of-sight pass.
        n_nodes, n_edges: size of the graph.
        timings_s: wall-clock seconds of the stages ("graph", "search", "shortcut", ...).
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


def _segment_circle_clear(a, b, centers, radii) -> np.ndarray:
    """True where segment a-b (m, 2) stays at distance >= radius from every circle."""
    if len(radii) == 0:
        return np.ones(a.shape[0], dtype=bool)
    ab = b - a
    L2 = np.sum(ab * ab, axis=-1)
    ok = np.ones(a.shape[0], dtype=bool)
    for cxy, r in zip(centers, radii):
        ap = cxy - a
        f = np.clip(np.divide(np.sum(ap * ab, axis=-1), L2, out=np.zeros_like(L2),
                              where=L2 > 0), 0.0, 1.0)
        closest = a + f[:, None] * ab
        ok &= np.hypot(closest[:, 0] - cxy[0], closest[:, 1] - cxy[1]) >= r
    return ok


class ReferencePlanner:
    """The graph of one world, reusable for many start/goal pairs.

    Args:
        world: engine.world.World.
        n_directions: 8, 16 (default) or 32 move directions.
        sample_step_m: cut edges into parts no longer than this (default
            min(res / 2, safety distance), or res / 2 with no safety distance).
    """

    def __init__(self, world, *, n_directions: int = 16, sample_step_m: float | None = None):
        if n_directions not in _HALF_DIRECTIONS:
            raise ValueError(f"n_directions must be 8, 16 or 32, got {n_directions}")
        t0 = time.perf_counter()
        self.world = world
        grid = world.grid
        self.res = res = grid.meters_per_pixel
        self.V = float(world.vehicle.speed_mps)
        self.d_safe = d = float(world.vehicle.safety_distance_m)
        if sample_step_m is None:
            sample_step_m = 0.5 * res if d <= 0 else min(0.5 * res, d)
        if not (np.isfinite(sample_step_m) and sample_step_m > 0):
            raise ValueError(f"sample_step_m must be > 0, got {sample_step_m}")
        self.step = float(sample_step_m)
        self.H, self.W = H, W = grid.shape
        self._current = world.current
        self._still = world.current is None or world.current.max_speed == 0.0
        obs = world.obstacles
        if obs is not None and obs.n_obs and obs.is_static.any():
            st = obs.is_static
            self._obs_c = obs.center[st, 0]
            self._obs_r = obs.radius[st, 0]
        else:
            self._obs_c = np.zeros((0, 2))
            self._obs_r = np.zeros(0)

        clr = grid.clearance_north_up  # [i north, j east]
        free = grid.free[::-1]
        mask = free & (clr >= d)
        xs = (np.arange(H) + 0.5) * res
        ys = (np.arange(W) + 0.5) * res
        for cxy, r in zip(self._obs_c, self._obs_r):
            mask &= np.hypot(xs[:, None] - cxy[0], ys[None, :] - cxy[1]) >= r
        self.mask = mask
        self._clr = clr

        rows, cols, wts = [], [], []
        for di, dj in _HALF_DIRECTIONS[n_directions]:
            si0, si1 = max(0, -di), H - max(0, di)
            sj0, sj1 = max(0, -dj), W - max(0, dj)
            if si1 <= si0 or sj1 <= sj0:
                continue
            ok = mask[si0:si1, sj0:sj1] & mask[si0 + di:si1 + di, sj0 + dj:sj1 + dj]
            I, J = np.nonzero(ok)
            if I.size == 0:
                continue
            I = I + si0
            J = J + sj0
            a = np.stack([xs[I], ys[J]], axis=-1)
            b = np.stack([xs[I + di], ys[J + dj]], axis=-1)
            L = res * np.hypot(di, dj)
            n_sub = max(1, int(np.ceil(L / self.step - 1e-12)))
            keep = np.ones(I.size, dtype=bool)
            # land: only edges near the coast need their cut points checked
            near = np.minimum(clr[I, J], clr[I + di, J + dj]) - L / np.sqrt(2.0) < d
            if near.any() and n_sub > 1:
                f = np.arange(1, n_sub) / n_sub
                pts = a[near, None, :] + f[None, :, None] * (b - a)[near, None, :]
                keep[near] = (grid.clearance_at(pts) >= d).all(axis=1)
            keep &= _segment_circle_clear(a, b, self._obs_c, self._obs_r)
            I, J, a, b = I[keep], J[keep], a[keep], b[keep]
            t_fwd, fly_fwd, t_bwd, fly_bwd = self._part_times(
                I - si0, J - sj0, (si0, si1, sj0, sj1), di, dj, n_sub, L)
            src = I * W + J
            dst = (I + di) * W + (J + dj)
            rows += [src[fly_fwd], dst[fly_bwd]]
            cols += [dst[fly_fwd], src[fly_bwd]]
            wts += [t_fwd[fly_fwd], t_bwd[fly_bwd]]
        rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
        wts = np.concatenate(wts) if wts else np.zeros(0)
        n = H * W
        self.graph = sparse.csr_matrix((wts, (rows, cols)), shape=(n, n))
        self.n_nodes = int(mask.sum())
        self.n_edges = int(self.graph.nnz)
        self.build_time_s = time.perf_counter() - t0

    # --- edge times -------------------------------------------------------------------
    def _part_times(self, I, J, box, di, dj, n_sub, L):
        """Times of the edges from cells (si0 + I, sj0 + J) to (.. + di, .. + dj) and back.

        Each edge (length L) is cut into n_sub parts flown at the ground speed of
        docs/model.md for the current at the part's midpoint. The midpoints of one part of
        every edge form a shifted copy of the cell-centre grid, so the whole box is
        sampled at once. Returns (t_fwd, flyable_fwd, t_bwd, flyable_bwd), each (m,).
        """
        if self._still:
            t = np.full(I.size, L / self.V)
            ok = np.ones(I.size, dtype=bool)
            return t, ok, t, ok
        si0, si1, sj0, sj1 = box
        res = self.res
        V2 = self.V * self.V
        en, ee = di * res / L, dj * res / L
        shape = (si1 - si0, sj1 - sj0)
        t_f, t_b = np.zeros(shape), np.zeros(shape)
        fly_f, fly_b = np.ones(shape, dtype=bool), np.ones(shape, dtype=bool)
        for f in (np.arange(n_sub) + 0.5) / n_sub:
            xs = (np.arange(si0, si1) + 0.5 + f * di) * res
            ys = (np.arange(sj0, sj1) + 0.5 + f * dj) * res
            c = self._current.sample_tensor(xs, ys)
            ce = c[..., 0] * en + c[..., 1] * ee
            disc = V2 - (c[..., 0] ** 2 + c[..., 1] ** 2 - ce * ce)
            root = np.sqrt(np.maximum(disc, 0.0))
            for sign, t, fly in ((1.0, t_f, fly_f), (-1.0, t_b, fly_b)):
                s = sign * ce + root  # ground speed along +e or -e
                ok = (disc >= 0.0) & (s > 0.0)
                t += L / n_sub / np.where(ok, s, 1.0)
                fly &= ok
        return t_f[I, J], fly_f[I, J], t_b[I, J], fly_b[I, J]

    def _segments(self, a, b, min_clearance):
        """Times and clearness of straight segments a -> b (m, 2), cut as densify does.

        Returns (time (m,), clear (m,)): clear means every cut point has clearance >=
        min_clearance (scalar or (m,)), every part is flyable and no static obstacle is
        touched.
        """
        a = np.asarray(a, float).reshape(-1, 2)
        b = np.asarray(b, float).reshape(-1, 2)
        m = a.shape[0]
        d = b - a
        L = np.hypot(d[:, 0], d[:, 1])
        n_sub = np.maximum(1, np.ceil(L / self.step - 1e-12).astype(np.int64))
        seg = np.repeat(np.arange(m), n_sub)
        k = np.arange(n_sub.sum()) - np.repeat(np.cumsum(n_sub) - n_sub, n_sub)
        nn = n_sub[seg]
        p0 = a[seg] + (k / nn)[:, None] * d[seg]
        p1 = a[seg] + ((k + 1) / nn)[:, None] * d[seg]
        mc = np.broadcast_to(np.asarray(min_clearance, float), (m,))
        clr_bad = self.world.grid.clearance_at(p1) < mc[seg]
        clear = np.bincount(seg, weights=clr_bad, minlength=m) == 0
        clear &= self.world.grid.clearance_at(a) >= mc
        clear &= _segment_circle_clear(a, b, self._obs_c, self._obs_r)
        part_L = (L / n_sub)[seg]
        e = np.zeros((seg.size, 3))
        e[:, :2] = np.divide(d[seg], L[seg, None], out=np.zeros((seg.size, 2)),
                             where=L[seg, None] > 0)
        if self._still:
            s = np.full(seg.size, self.V)
            fly = np.ones(seg.size, dtype=bool)
        else:
            s, fly = ground_speed(e, self._current.sample(0.5 * (p0 + p1)), self.V)
        t = np.bincount(seg, weights=part_L / s, minlength=m)
        clear &= np.bincount(seg, weights=~fly, minlength=m) == 0
        return t, clear

    # --- search -----------------------------------------------------------------------
    def _link(self, p, outgoing: bool):
        """Edges between point p (2,) and the allowed nodes around it: (node ids, times)."""
        res = self.res
        ic = int(np.clip(np.floor(p[0] / res), 0, self.H - 1))
        jc = int(np.clip(np.floor(p[1] / res), 0, self.W - 1))
        r = max(2, int(np.ceil(self.d_safe / res)) + 2)
        ii, jj = np.mgrid[max(0, ic - r):min(self.H, ic + r + 1),
                          max(0, jc - r):min(self.W, jc + r + 1)]
        ii, jj = ii.ravel(), jj.ravel()
        sel = self.mask[ii, jj]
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

    def plan(self, start, goal) -> ReferenceResult:
        """Fastest route from ``start`` to ``goal`` ((x, y, z) NED metres)."""
        return self.plan_many(start, [goal])[0]

    def plan_many(self, start, goals) -> list[ReferenceResult]:
        """Fastest routes from one ``start`` to each of ``goals`` (one graph search).

        Raises:
            UnreachableError: a goal (or the start) cannot be linked to the graph, or no
                route joins them.
        """
        t0 = time.perf_counter()
        start = np.asarray(start, dtype=float).reshape(3)
        goals = [np.asarray(g, dtype=float).reshape(3) for g in goals]
        n = self.H * self.W
        s_nodes, s_t = self._link(start[:2], outgoing=True)
        if s_nodes.size == 0:
            raise UnreachableError(
                f"start {start.tolist()} cannot leave its position: no water cell with "
                f"{self.d_safe:g} m clearance is in straight, clear reach")
        # the start as an extra node n with edges to its neighbours
        g = self.graph
        indptr = np.concatenate([g.indptr, [g.indptr[-1] + s_nodes.size]])
        indices = np.concatenate([g.indices, s_nodes])
        data = np.concatenate([g.data, s_t])
        ext = sparse.csr_matrix((data, indices, indptr), shape=(n + 1, n + 1))
        t_link = time.perf_counter()
        dist, pred = dijkstra(ext, directed=True, indices=n, return_predecessors=True)
        t_search = time.perf_counter()
        out = []
        for gi, goal in enumerate(goals):
            label = "goal" if len(goals) == 1 else f"goal {gi + 1}"
            g_nodes, g_t = self._link(goal[:2], outgoing=False)
            total = dist[g_nodes] + g_t if g_nodes.size else np.zeros(0)
            # a straight start -> goal segment may need no node at all
            t_direct, ok_direct = self._segments(
                start[None, :2], goal[None, :2],
                min(self.d_safe, float(self.world.grid.clearance_at(start[:2])),
                    float(self.world.grid.clearance_at(goal[:2]))))
            best_graph = float(total.min()) if total.size else np.inf
            if not np.isfinite(best_graph) and not ok_direct[0]:
                raise UnreachableError(
                    f"{label} {goal.tolist()} cannot be reached from start "
                    f"{start.tolist()}: it lies in another water body, behind passages "
                    f"narrower than twice the {self.d_safe:g} m safety distance, or "
                    f"against a current the vehicle cannot overcome")
            t_sc = time.perf_counter()
            candidates = []  # (corners, graph time)
            if np.isfinite(best_graph):
                k = int(np.argmin(total))
                node = int(g_nodes[k])
                ids = []
                while node != n and node >= 0:
                    ids.append(node)
                    node = int(pred[node])
                ids = np.array(ids[::-1])
                cells = np.stack([(ids // self.W + 0.5) * self.res,
                                  (ids % self.W + 0.5) * self.res], axis=-1)
                corners = self._shortcut(np.vstack([start[:2], cells, goal[:2]]))
                candidates.append((corners, best_graph))
            if ok_direct[0]:
                candidates.append((np.array([start[:2], goal[:2]]), float(t_direct[0])))
            t_done_sc = time.perf_counter()
            best = None
            for corners, graph_time in candidates:
                xyz = self._with_depth(corners, start[2], goal[2])
                dense = densify(xyz, self.step)
                ev = evaluate_path(self.world, dense)
                if best is None or ev.time_s < best[0].time_s:
                    best = (ev, xyz, dense, graph_time)
            ev, xyz, dense, graph_time = best
            t_end = time.perf_counter()
            out.append(ReferenceResult(
                xyz=dense, time_s=ev.time_s, length_m=ev.length_m, evaluation=ev,
                waypoints=xyz, graph_time_s=graph_time, n_nodes=self.n_nodes,
                n_edges=self.n_edges,
                timings_s={"graph": self.build_time_s, "link": t_link - t0,
                           "search": t_search - t_link, "shortcut": t_done_sc - t_sc,
                           "evaluate": t_end - t_done_sc}))
        return out

    def _shortcut(self, chain: np.ndarray, window: int = 24, rounds: int = 4) -> np.ndarray:
        """Line-of-sight pass: the fastest route through a subset of the chain's corners.

        Dynamic programming over the chain (K corners): any straight segment from corner i
        to a later corner j (j - i <= window) that is clear (safety distance, static
        obstacles, flyable) may replace the corners between them; the fastest such route
        is kept, so the time never grows. Repeated on the result (the window then spans
        farther) until nothing changes.
        """
        thr_start = min(self.d_safe, float(self.world.grid.clearance_at(chain[0])))
        thr_goal = min(self.d_safe, float(self.world.grid.clearance_at(chain[-1])))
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
            keep = [K - 1]
            while keep[-1] != 0:
                keep.append(int(prev[keep[-1]]))
            keep = keep[::-1]
            if len(keep) == K:
                break
            chain = chain[keep]
        return chain

    @staticmethod
    def _with_depth(corners: np.ndarray, z_start: float, z_goal: float) -> np.ndarray:
        """Corners (K, 2) -> (K, 3) with depth linear in horizontal distance."""
        h = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(corners, axis=0).T))])
        frac = h / h[-1] if h[-1] > 0 else np.linspace(0.0, 1.0, len(h))
        return np.column_stack([corners, z_start + frac * (z_goal - z_start)])


def reference_path(world, start, goal, *, n_directions: int = 16) -> ReferenceResult:
    """Fastest route from ``start`` to ``goal`` by graph search in the current.

    Convenience for one pair; build a :class:`ReferencePlanner` once to plan several.

    Raises:
        UnreachableError: the goal cannot be reached (message names the goal).
    """
    return ReferencePlanner(world, n_directions=n_directions).plan(start, goal)
