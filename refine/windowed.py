"""Refinement at any length: windows along one B-spline (issue 10 item 4).

The whole-path program of :mod:`refine.nlp` has one set of samples for the whole route;
at 3 km its samples are already 20-30 m apart (it caps them at 160), and at 10-25 km it is
either too coarse to keep off land or too large to solve. Here the path is one clamped
B-spline with many control points (DE's spline refitted exactly: its knots nest in the
new ones), refined over windows of ``free`` consecutive control points, ``step`` apart (by
default side by side, no overlap), in red-black order (see the last item):

* A window's program is the :class:`refine.nlp.Refiner` program (the same rows, the same
  kinematics and tables) with ``fixed_ends = K + 1``: the K + 1 control points before and
  after the window are parameters. Its samples run over the support of the free points
  and two samples further on each side, equal in arc length. The spline is one spline, so
  the path stays C^{K-2} (position, tangent and curvature for cubic) at the window's
  joints by construction, and every row whose samples move -- the yaw rate at the two
  samples outside the support included -- is in the program.
* The window minimises its own travel time (the rest of the path is fixed), starting at
  the time the vehicle enters it (``t0``, a parameter: obstacles and a time-varying
  current are looked up at the time of passage).
* A window that cannot gain is not solved: if its path is feasible and the quadratic
  model of its travel time in its free points predicts a gain of at most
  ``skip_gain_rel`` (2e-3) of its time (:meth:`WindowedRefiner.predicted_gain`), it keeps
  its points bit for bit. A window whose samples keep well away from every obstacle's
  track is solved by the same program built without obstacle rows
  (:meth:`WindowedRefiner._program_for`). The programs' basis parameter (samples x
  control points) holds only a band of 7-9 columns of the window's 22 (each sample is on
  K of them: :meth:`WindowedRefiner._basis_band`), so the spline rows' Jacobian and
  Ipopt's KKT system carry no structural zeros of a dense basis (0.84x the CPU at
  Stockholm); a window whose basis leaves the band is solved with a dense one.
* A window's solution replaces its control points only if Ipopt converged and the
  evaluator -- on the window's sampling, 4x finer, and on the whole path's last
  verification samples inside it -- finds it feasible and no slower, or the window's
  old path was infeasible and the new one's excesses are smaller. Else they are kept.
* After a sweep the *whole* path is judged again by the evaluator on a sampling 4x finer
  than the windows' spacing (and at most 2 m apart). If it still violates a hard limit,
  another sweep (at most ``passes`` in all) solves windows centred on the violations,
  with tighter limit fractions.
* The verdict is the whole-path one: the refined path if it is feasible and (when DE's
  is) no slower; else DE's path with the reason.
* **Red-black sweeps.** A window's program touches its free points and K + 1 fixed ones
  on each side, so side-by-side windows i and i + 2 share no control point. A sweep
  solves its windows in *stages* of windows that share none (:func:`_stages`: the
  second, fourth, ..., then the first, third, ...; a window ending at the goal that
  overlaps two gets a third), each from the path and entry times as they were when its
  stage began -- its samples placed (equal in arc length) on that path too, not on the
  sweep's start: the earlier stage's neighbours move the outer spans of its support --
  and merges the results in window order. So the stages' windows can be
  solved by two processes -- this one and one worker forked after the programs are built
  (:class:`_WindowPool`; CasADi's functions cannot be pickled, so fork, not spawn) --
  and the path is the same on one process or two, whichever finishes first: the order
  is red-black on one core too. A path of fewer than :data:`WORKER_MIN_WINDOWS`
  windows is solved here alone (the default run's goals). Entry times: a window's ``t_entry`` is the path's time
  at its start with the savings of the windows merged before its stage, not those of
  its own stage's earlier windows (Stockholm from the fitted route: 1.7 s median, 5.4 s
  at most, against the sequential order's). In a
  static world nothing depends on it; with a time-varying current the window optimises
  against the current a little early or late; where the world has a moving obstacle and
  a window's path comes near one's track, the window keeps the exact sequential order
  (every earlier window merged before it, its later neighbour after it). The whole-path
  judgement after each sweep checks everything in the real world either way.
  ``WindowSettings(red_black=False)``: one window after another (the order before
  the red-black sweeps, each window now sampled on the path as its turn comes).

The work is bounded by counts only -- windows (fixed by the path), rounds per window,
sweeps, Ipopt's ``max_iter`` -- never by CPU or wall time, so the same path gives the
same result on a quiet or a busy machine (NumPy's and Ipopt's BLAS run on one thread
meanwhile, in the worker too, and the stages do not depend on the process count, so not
on how many cores it has either). The window programs are built once per world
(their sizes do not depend on the path; they share the chart's interpolants) and
re-solved through their parameters.

:class:`PathRefiner` is the front: the whole-path program where the path is short enough
for it (at most :data:`WHOLE_MAX_SPACING` safety distances between its samples, and no
more control points than a window has), windows otherwise.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline
from scipy.sparse.linalg import spsolve

from engine.bspline import clamped_knots, effective_order
from refine.nlp import (FEASIBILITY_TOL, HARD_CONSTRAINTS, TIME_TOL_REL, RefineMargins,
                        RefineResult, Refiner, _check_ctrl, _evaluate, _Guess, _IPOPT_SUCCESS,
                        _Rounds, _violations, _worst, default_n_ctrl, program_n_samples,
                        serial_linear_algebra)

WORKER_MIN_WINDOWS = 10
"""A path of fewer windows is refined by this process alone (no worker forked)."""

BAND_MARGIN = 1
"""Columns added on each side of the window basis's band (:meth:`WindowedRefiner.
_basis_band`): where a window's spans differ in arc length, its equal-arc samples fall
up to a span away from a straight path's (the bench charts' windows all fit with 1; the
default run's goal 1, whose DE control points gather where its route winds, has 3 of 8
windows several spans off, all kept unsolved)."""

WHOLE_MAX_SPACING = 2.5
"""The whole-path program is used while its samples (at most 160) are at most this many
safety distances apart; a longer path goes to windows."""

EXPORT_HEADROOM = {"pitch_max_rad": -math.radians(0.1), "yaw_rate_max_rad_s": -1.0e-3,
                   "sway_max_mps": -1.0e-3, "depth_min_m": 0.01, "depth_max_m": -0.01,
                   "safety_distance_m": 0.01}
"""How far inside each hard limit the refinement aims (added to the vehicle's limit; not
the surge limits: the vehicle flies at V = surge_max through the water): its
path is written as waypoints rounded to the millimetre (path.csv) or to 1e-9 degrees,
and on 2 m legs that rounding alone moves a pitch by up to ~0.03 deg; a path refined onto
the limit itself would then fail the export's check (exit 3)."""


def with_headroom(world):
    """``world`` with the vehicle's hard limits moved inside by :data:`EXPORT_HEADROOM`
    (the world the refinement optimises and judges in; the mission judges its result
    again in the true world)."""
    veh = world.vehicle
    changes = {k: getattr(veh, k) + d for k, d in EXPORT_HEADROOM.items()}
    return dataclasses.replace(world, vehicle=dataclasses.replace(veh, **changes))


@dataclass(frozen=True)
class WindowSettings:
    """The windows' sizes and the sweeps' bounds (all counts: no time limit anywhere).

    free: free control points per window.
    step: windows start this many control points apart (overlap = free - step). 12: no
        overlap -- the path is one spline, so it stays C2 at a joint either way, and
        every row whose samples a window moves is in its program; what a window leaves
        near its ends (where its points barely move the path) the next sweep's windows,
        centred there, repair. Half the solves of step 6 on the bench charts for
        T / T_lattice 1.0013 / 1.0013 / 1.0011 against 1.0034 / 1.0008 / 1.0010.
    span_safety: target arc length of a knot span, in safety distances.
    samples: program samples per window (the support and two more on each side).
    max_rounds: solves per window at most (the first plus tightening rounds).
    passes: sweeps at most: the first over every window, later ones over windows
        centred on the violations the whole path's judgement found.
    max_iter: Ipopt iterations per window solve at most (a window that does not converge
        keeps its points).
    min_mobility: a window's land and obstacle rows are on only at samples its free points
        move by at least this fraction of their own move.
    verify_step_m: the whole path is judged, and returned, on samples at most this far
        apart (m; and 4x finer than the windows' samples).
    max_repair_m: a path whose land excess (m into the safety distance) is larger is not
        refined: DE's path is kept at once, with the reason.
    skip_gain_rel: a window whose path is feasible (judged on its fine sampling, in the
        world with EXPORT_HEADROOM) and whose predicted gain
        (:meth:`WindowedRefiner.predicted_gain`, the quadratic model of its travel time
        in its free points) is at most this fraction of its travel time keeps its points
        without a solve. 2e-3: the model is an upper bound (a solve finds 0.6-0.8 of it
        on Stockholm's windows), and a window predicted to gain 0.2 % of its ~150 s
        saves ~0.2 s of mission time for ~10 Ipopt iterations (~60 ms of CPU). A
        quality-for-time trade, measured: against 1e-4 (Ipopt's own
        ``acceptable_obj_change_tol``) 1e-3 cut the front door's iterations 780 -> 651
        (Stockholm), 273 -> 231 (Casco), 147 -> 104 (Portland) for T +0.70 / +0.13 /
        +0.09 s; 2e-3 against 1e-3, from three of Stockholm's DE paths, 522 -> 439, 511
        -> 446, 509 -> 448 for T +2.0-2.2 s of 8573 s (+0.025 %), Casco 223 -> 202 for
        +0.31 s, Portland unchanged (docs/performance.md). 0: every window is solved.
    red_black: a sweep solves its windows in stages of windows that share no control
        point (:func:`_stages`: with side-by-side windows the second, fourth, ...,
        then the first, third, ...), each window from the path as it was when its stage
        began, so that a stage's windows can be solved by two processes at once
        (``WindowedRefiner(processes=...)``) with the same result as by one. False: one
        window after another, each seeing every earlier one's result (the order before
        the red-black sweep).
    """

    free: int = 12
    step: int = 12
    span_safety: float = 4.0
    samples: int = 91
    max_rounds: int = 3
    passes: int = 3
    max_iter: int = 60
    min_mobility: float = 0.5
    verify_step_m: float = 2.0
    max_repair_m: float = 80.0
    skip_gain_rel: float = 2.0e-3
    red_black: bool = True

    def __post_init__(self):
        if self.free < 2 or not 1 <= self.step <= self.free:
            raise ValueError(f"need free >= 2 and 1 <= step <= free, got {self.free}, "
                             f"{self.step}")
        if self.samples < 8 or self.max_rounds < 1 or self.passes < 1:
            raise ValueError("need samples >= 8, max_rounds >= 1, passes >= 1")
        if not self.skip_gain_rel >= 0:
            raise ValueError(f"skip_gain_rel must be >= 0, got {self.skip_gain_rel}")
        if not self.span_safety > 0:
            raise ValueError(f"span_safety must be > 0, got {self.span_safety}")


def _spline(ctrl: np.ndarray, knots: np.ndarray, k: int) -> BSpline:
    return BSpline(knots, ctrl, k - 1, extrapolate=True)


def _basis(u: np.ndarray, knots: np.ndarray, k: int, cols: np.ndarray) -> np.ndarray:
    """Dense basis (len(u), len(cols)) of the global spline at ``u`` for columns ``cols``
    (columns outside [0, n) are zero: padding)."""
    n = knots.size - k
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    D = BSpline.design_matrix(u, knots, k - 1).tocsc()
    out = np.zeros((u.size, cols.size))
    ok = (cols >= 0) & (cols < n)
    out[:, ok] = D[:, cols[ok]].toarray()
    return out


def _arc_table(spl: BSpline, u0: float, u1: float, n: int = 400):
    u = np.linspace(u0, u1, n)
    p = spl(u)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    return u, s


def _equal_arc(spl: BSpline, u0: float, u1: float, m: int, n_dense: int = 400) -> np.ndarray:
    """``m`` parameters in [u0, u1] equally spaced in arc length along ``spl``."""
    u, s = _arc_table(spl, u0, u1, n_dense)
    if not s[-1] > 0:
        return np.linspace(u0, u1, m)
    out = np.interp(np.linspace(0.0, s[-1], m), s, u)
    out[0], out[-1] = u0, u1
    return np.maximum.accumulate(out)


def refit_nested(ctrl: np.ndarray, order: int, n_spans_min: int) -> np.ndarray:
    """DE's control polygon refitted to at least ``n_spans_min`` knot spans.

    When DE's spline has the full order, the new span count is a multiple of DE's, so its
    uniform knots contain DE's and the refit (least squares at many samples, start and goal
    fixed) reproduces DE's spline to rounding. Returns (n_new, 3).
    """
    n_de = ctrl.shape[0]
    k_de = effective_order(n_de, order)
    spans_de = n_de - k_de + 1
    if k_de == order:
        spans = spans_de * max(1, math.ceil(n_spans_min / spans_de))
    else:
        spans = max(n_spans_min, spans_de)
    n_new = spans + order - 1
    if n_new == n_de and k_de == order:
        return ctrl.copy()
    n_fit = max(8 * n_new, 400)
    u = np.linspace(0.0, 1.0, n_fit)
    target = _spline(ctrl, clamped_knots(n_de, order), k_de)(u)
    knots = clamped_knots(n_new, order)
    D = BSpline.design_matrix(u, knots, order - 1).tocsc()
    inner = D[:, 1:-1]
    rhs = target - D[:, [0]].toarray() * ctrl[0] - D[:, [-1]].toarray() * ctrl[-1]
    free = spsolve((inner.T @ inner).tocsc(), inner.T @ rhs)
    return np.vstack([ctrl[0], np.asarray(free).reshape(-1, 3), ctrl[-1]])


def route_ctrl(route, span_m: float, order: int = 4) -> np.ndarray:
    """A control polygon whose clamped B-spline follows the polyline ``route`` (M, 3):
    about one knot span per ``span_m`` (m) of route, least squares at points equally spaced
    in arc length (parameter = arc-length fraction), start and goal fixed. Returns
    (n_ctrl, 3). Used to start the refinement from a route (the reference route or a
    lattice optimum) rather than from DE's spline (tools/bench_refine.py --charts)."""
    route = np.asarray(route, dtype=float)
    seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if not s[-1] > 0:
        raise ValueError("route has zero length")
    n = max(int(math.ceil(s[-1] / span_m)), 1) + order - 1
    m = max(10 * n, 200)
    sm = np.linspace(0.0, s[-1], m)
    pts = np.column_stack([np.interp(sm, s, route[:, i]) for i in range(route.shape[1])])
    D = BSpline.design_matrix(sm / s[-1], clamped_knots(n, order), order - 1).tocsc()
    inner = D[:, 1:-1]
    rhs = pts - D[:, [0]].toarray() * route[0] - D[:, [-1]].toarray() * route[-1]
    free = spsolve((inner.T @ inner).tocsc(), inner.T @ rhs)
    return np.vstack([route[0], np.asarray(free).reshape(-1, 3), route[-1]])


def _shifted_world(world, t0: float):
    """``world`` seen from time ``t0``: its obstacle tracks resampled at t0 + k dt (the
    evaluator's times start at 0 on a window). Exact at the table's times when t0 is a
    multiple of dt; the whole-path judgement uses the real world."""
    tracks = world.obstacles
    if tracks is None or tracks.n_obs == 0 or bool(np.all(tracks.is_static)) or t0 == 0.0:
        return world
    center, radius = tracks.at(t0 + tracks.dt_s * np.arange(tracks.n_t))
    shifted = dataclasses.replace(tracks, center=np.moveaxis(center, 0, 1),
                                  radius=np.moveaxis(radius, 0, 1))
    return dataclasses.replace(world, obstacles=shifted)


@dataclass
class _Window:
    """One window's place on the global spline."""

    first: int  # index of its first free control point
    cols: np.ndarray  # its program's control-point columns (global indices, padded)
    u: np.ndarray  # (S,) its samples' parameters
    u_lo: float
    u_hi: float


class WindowedRefiner:
    """Refine a path of any length over overlapping windows (see the module docstring).

    Args:
        world: engine.world.World.
        order: B-spline order K, as the search's.
        windows: :class:`WindowSettings`.
        margins: :class:`refine.nlp.RefineMargins` (the window program's).
        fine_factor: the windows' and the whole path's verification sampling is this many
            times finer than the program's.
        ipopt_options, obstacle_layers: as :class:`refine.nlp.Refiner`'s.
        processes: how many processes solve a stage's windows (1 or 2; None: 2 where this
            process may fork a worker -- see :func:`worker_processes`). The result does
            not depend on it (the stages do not: :attr:`WindowSettings.red_black`).
    """

    def __init__(self, world, *, order: int = 4, windows: WindowSettings | None = None,
                 margins: RefineMargins | None = None, fine_factor: int = 4,
                 ipopt_options: dict | None = None, obstacle_layers: int | None = None,
                 processes: int | None = None):
        if processes not in (None, 1, 2):
            raise ValueError(f"processes must be 1 or 2, got {processes}")
        self.world = world
        self.processes = processes
        self.last_pool = None  # the last solve's _WindowPool (its workers' ids: tests)
        self.order = int(order)
        self.settings = windows or WindowSettings()
        self.margins = margins or RefineMargins()
        self.fine_factor = int(fine_factor)
        h = self.order + 1
        options = {"max_iter": self.settings.max_iter}
        options.update(ipopt_options or {})
        self._gain_fn = None

        self.basis_band = self._basis_band()

        def program(layers, band):
            return Refiner(world, self.settings.free + 2 * h, self.settings.samples,
                           order=order, obstacle_layers=layers, fine_factor=fine_factor,
                           max_rounds=self.settings.max_rounds, margins=self.margins,
                           ipopt_options=options, fixed_ends=h, basis_band=band)

        self.program = program(obstacle_layers, self.basis_band)
        # the same program without obstacle rows, for windows far from every obstacle's
        # track (obstacle rows are half a window's derivative work: 2 layers x 91
        # samples x 3 interpolants; see _program_for)
        self.program_clear = (program(0, self.basis_band) if self.program.n_layers
                              else self.program)
        # and each with a dense basis, for a window whose basis leaves the band: built
        # when one does (none on the bench charts)
        self._dense = {p.n_layers: program(p.n_layers, None)
                       for p in (self.program, self.program_clear)}
        self._track_bounds = (_track_circles(world.obstacles) if self.program.n_layers
                              else None)

    @property
    def build_time_s(self) -> float:
        clear = self.program_clear
        return self.program.build_time_s + (
            clear.build_time_s if clear is not self.program else 0.0)

    @property
    def n_constraints(self) -> int:
        return self.program.n_constraints

    @property
    def ipopt_options(self) -> dict:
        return self.program.ipopt_options

    def _basis_band(self) -> np.ndarray:
        """(samples, free + 2 (order + 1)) bool: the entries of a window's basis that
        may be nonzero, for the window programs' spline rows (refine.nlp.Refiner's
        ``basis_band``). Each sample is on ``order`` control points, which ones
        depending on where the equal-arc samples fall among the knots: the union of
        every window's on a straight path of equally spaced control points (the first,
        the middle and the last windows: the clamped ends shift the first and last
        windows' samples by up to order - 1 spans), widened by :data:`BAND_MARGIN`
        columns on each side for spans of unequal arc length. A window outside it is
        solved with the dense basis (:meth:`_program_for`)."""
        K, W, h = self.order, self.settings.free, self.order + 1
        n = 3 * self.settings.step + W + 2 * h + 2
        line = np.zeros((n, 3))
        line[:, 1] = np.arange(n, dtype=float)
        knots = clamped_knots(n, K)
        band = np.zeros((self.settings.samples, W + 2 * h), bool)
        for win in self._windows(line):
            band |= _basis(win.u, knots, K, win.cols) != 0.0
        wide = band.copy()
        for shift in range(1, BAND_MARGIN + 1):
            wide[:, shift:] |= band[:, :-shift]
            wide[:, :-shift] |= band[:, shift:]
        return wide

    def build(self) -> None:
        """Build the window program and its gain model (once; their sizes do not depend
        on the path)."""
        self.program.build(self.program.n_ctrl, self.program.n_samples)
        self.program_clear.build(self.program.n_ctrl, self.program.n_samples)
        if self._gain_fn is None:
            self._gain_fn = self._build_gain_model()

    def _build_gain_model(self):
        """``(X_a (3, m), X_b (3, m), t (1, m)) -> (dt, grad (6, m), hess (6, 6 m))``: each
        of m segments' time from X_a to X_b -- the program's kinematics: the current at
        the midpoint at time t (the old path's time of passage), s = c.e + sqrt(V^2 -
        |c x e|^2) -- with its gradient and Hessian in (X_a, X_b), for m = the window's
        S - 1 segments (:meth:`predicted_gain` chains them to the free points)."""
        import casadi as ca

        from refine.interpolants import current_function

        cur = current_function(self.program._current())
        V = float(self.world.vehicle.speed_mps)
        xa, xb, t = ca.SX.sym("xa", 3), ca.SX.sym("xb", 3), ca.SX.sym("t")
        d = xb - xa
        L = ca.sqrt(ca.sumsqr(d) + 1e-12)
        mid = 0.5 * (xa + xb)
        c = cur(mid[:2], mid[2], t)
        ce = (c[0] * d[0] + c[1] * d[1]) / L
        u2 = V * V - (c[0] ** 2 + c[1] ** 2 - ce ** 2)
        dt = L / (ce + ca.sqrt(ca.fmax(u2, 1e-6 * V * V)))
        v = ca.vertcat(xa, xb)
        H, g = ca.hessian(dt, v)
        seg = ca.Function("segment_time", [xa, xb, t], [dt, g, H])
        return seg.map(self.settings.samples - 1)

    def predicted_gain(self, ctrl_w: np.ndarray, B: np.ndarray, t_seg) -> float:
        """The most a window's free points could save (s), by the quadratic model of its
        travel time T (no row: the rows only take gain away) in the eigen-directions of
        its Hessian H: a direction with slope p = |v' grad T| and curvature lam > 0 whose
        Newton step p / lam stays within ``trust_m`` gains p^2 / (2 lam); any other (flat,
        negative curvature, or a step beyond the trust region) the model's decrease at
        the trust radius, p R - lam R^2 / 2. Summed over the directions. Moving control
        points along the path only re-parametrises it (p and lam ~ 0: nothing gained).
        On the bench charts this is within 10 % above what Ipopt found on windows whose
        Newton step is inside the trust region, and above it on the others
        (docs/performance.md). ``ctrl_w`` the window's program control points (fixed
        ends included), ``B`` its basis at the program samples, ``t_seg`` the times its
        S - 1 segments start (s; a time-varying current is looked up then: the model
        leaves out how a step would shift them)."""
        h, W = self.order + 1, self.settings.free
        X = B @ ctrl_w
        m = X.shape[0] - 1
        _, g, H = self._gain_fn(X[:-1].T, X[1:].T, np.asarray(t_seg, dtype=float)[None, :m])
        g = np.asarray(g)  # (6, m): d dt_k / d(X_k, X_k+1)
        H = np.asarray(H).reshape(6, m, 6).transpose(1, 0, 2)  # (m, 6, 6)
        Bf = B[:, h:h + W]  # the samples' basis in the free points
        # J[k]: d(X_k, X_k+1) / d(free points, row-major (W, 3)), (m, 6, 3 W)
        eye = np.eye(3)
        J = np.concatenate([np.einsum("kj,cd->kcjd", Bf[:-1], eye),
                            np.einsum("kj,cd->kcjd", Bf[1:], eye)], axis=1)
        J = J.reshape(m, 6, 3 * W)
        g = np.einsum("pk,kpi->i", g, J)
        H = J.reshape(6 * m, 3 * W).T @ (H @ J).reshape(6 * m, 3 * W)
        lam, vec = np.linalg.eigh(0.5 * (H + H.T))
        p = np.abs(vec.T @ g)
        R = self.margins.trust_m
        # per eigen-direction, the model's largest decrease p a - lam a^2 / 2 on |a| <= R
        inside = (lam > 0) & (p <= lam * R)
        per = np.where(inside, 0.5 * p * p / np.where(inside, lam, 1.0),
                       p * R - 0.5 * lam * R * R)
        return float(per.sum())

    # --- the global spline --------------------------------------------------------------
    def global_ctrl(self, ctrl_de: np.ndarray) -> np.ndarray:
        """DE's polygon on the refinement's knots: spans of about ``span_safety`` safety
        distances, at least enough for one window, nested in DE's (exact refit)."""
        d_safe = max(float(self.world.vehicle.safety_distance_m), 1.0)
        length = _length(ctrl_de, self.order)
        spans = math.ceil(length / (self.settings.span_safety * d_safe))
        spans = max(spans, self.settings.free + 3 - self.order)
        return refit_nested(ctrl_de, self.order, spans)

    def _judge(self, ctrl: np.ndarray):
        """The whole path on its verification sampling, equal in arc length, 4x finer than
        the windows' spacing and at most ``verify_step_m`` apart: (u of the windows'
        spacing, u_fine, xyz, evaluation). The returned path is these samples, so a check
        of it every 2 m (issue 10) judges the same polyline."""
        n = ctrl.shape[0]
        knots = clamped_knots(n, self.order)
        spl = _spline(ctrl, knots, self.order)
        length = _length(ctrl, self.order)
        n_prog = max(int(math.ceil(length / self._spacing())) + 1, 4)
        n_fine = max(self.fine_factor * (n_prog - 1) + 1,
                     # 5 % to spare: no chord a hair over the step (a 2 m check would
                     # split it, and a split chord doubles the polyline's turn rate)
                     int(math.ceil(length / (0.95 * self.settings.verify_step_m))) + 1)
        u_fine = _equal_arc(spl, 0.0, 1.0, n_fine, n_dense=max(4000, 2 * n_fine))
        u = np.interp(np.linspace(0.0, n_fine - 1.0, n_prog), np.arange(n_fine), u_fine)
        xyz = spl(u_fine)
        return u, u_fine, xyz, _evaluate(self.world, xyz)

    def _spacing(self) -> float:
        """The windows' mean sample spacing (m): their support's length over its samples."""
        d_safe = max(float(self.world.vehicle.safety_distance_m), 1.0)
        spans = self.settings.free + self.order - 1
        return spans * self.settings.span_safety * d_safe / (self.settings.samples - 5)

    def _windows(self, ctrl: np.ndarray, firsts=None) -> list[_Window]:
        """The sweep's windows on ``ctrl``'s spline: every ``step`` control points from
        the start, the last one ending at the goal (or those starting at ``firsts``)."""
        n, K, W, h = ctrl.shape[0], self.order, self.settings.free, self.order + 1
        knots = clamped_knots(n, K)
        last = n - 1 - W
        if firsts is None:
            firsts = list(range(1, last, self.settings.step)) + [last]
        spl = _spline(ctrl, knots, K)
        S = self.settings.samples
        out = []
        for a in dict.fromkeys(firsts):
            cols = np.arange(a - h, a + W + h)
            ua, ub = knots[a], knots[a + W - 1 + K]
            # two samples beyond the support on each side, inside the spans whose points
            # are the window's fixed ends
            u_tab, s_tab = _arc_table(spl, knots[max(a - 2, 0)],
                                      knots[min(a + W + K + 1, n + K - 1)], 800)
            s_a, s_b = np.interp([ua, ub], u_tab, s_tab)
            delta = (s_b - s_a) / (S - 5)
            u_lo = float(np.interp(max(s_a - 2 * delta, 0.0), s_tab, u_tab))
            u_hi = float(np.interp(min(s_b + 2 * delta, s_tab[-1]), s_tab, u_tab))
            out.append(_Window(a, cols, _equal_arc(spl, u_lo, u_hi, S), u_lo, u_hi))
        return out

    def _centred_firsts(self, ctrl: np.ndarray, bad_u: np.ndarray) -> list[int]:
        """First control points of windows centred on the violations at parameters
        ``bad_u`` (where the windows move the path most), one per cluster: a violation in
        the middle half of a window already chosen gets no other."""
        n, K, W = ctrl.shape[0], self.order, self.settings.free
        knots = clamped_knots(n, K)
        spans = np.unique(np.clip(np.searchsorted(knots, bad_u, side="right") - 1, K - 1,
                                  n - 1))
        n_support = W + K - 1  # spans of a window's support
        firsts: list[int] = []
        for sp in spans:
            if firsts and sp <= firsts[-1] + (3 * n_support) // 4:
                continue
            firsts.append(int(np.clip(sp - n_support // 2, 1, n - 1 - W)))
        return list(dict.fromkeys(firsts))

    # --- one window -----------------------------------------------------------------------
    def _program_for(self, xyz: np.ndarray, B: np.ndarray) -> Refiner:
        """The program for a window whose path is sampled at ``xyz`` (its fine samples),
        with basis ``B`` at its program samples: the one without obstacle rows if every
        sample is further than ``select_m`` plus the samples' spacing from a circle
        holding each obstacle at every time (:func:`_track_circles`; the obstacle itself
        when static). No round of the full program would switch a row on there, and none
        could bind: a sample moves at most sqrt(2) trust_m < select_m
        (RefineMargins.select_m). The evaluator judges obstacles either way. The banded
        program if ``B`` fits its band (:meth:`_basis_band`), else the same with a dense
        basis (the same rows: only the Jacobian's pattern differs)."""
        prog = self.program
        if self._track_bounds is not None and not self._near_track(xyz):
            prog = self.program_clear
        if not prog.fits_basis(B):
            prog = self._dense[prog.n_layers]
        prog.build(self.program.n_ctrl, self.program.n_samples)
        return prog

    def _checker(self, win: _Window, knots: np.ndarray, u_check, t_check: float):
        """``(window control points, violations on the window's sampling) -> the largest
        excess of those and of the path judged at ``u_check``` (see :meth:`_solve_window`;
        the identity without such parameters)."""
        if u_check is None or np.asarray(u_check).size < 2:
            return lambda ctrl_w, viol: viol
        B = _basis(np.asarray(u_check, dtype=float), knots, self.order, win.cols)
        world_c = _shifted_world(self.world, t_check)

        def check(ctrl_w, viol):
            other = _violations(_evaluate(world_c, B @ ctrl_w))
            return {k: max(viol.get(k, 0.0), other.get(k, 0.0))
                    for k in set(viol) | set(other)}

        return check

    def _solve_window(self, ctrl: np.ndarray, win: _Window, t_entry: float, pass_no: int,
                      log: list, u_check=None, t_check: float = 0.0
                      ) -> tuple[np.ndarray | None, dict]:
        """Solve one window; returns (its new free points or None to keep the old, info).

        ``u_check``: the whole path's verification parameters inside the window (its last
        judgement's), first passed at ``t_check`` (s). The window is judged on them as
        well as on its own fine sampling -- the largest excess of the two, for its
        feasibility, its rounds and whether its points change -- so that a violation the
        whole path's judgement saw between the window's own samples is not a feasible
        window to it (without this a later sweep's window centred on a 2 mm violation
        found itself feasible, and kept it)."""
        prog, K = self.program, self.order
        n = ctrl.shape[0]
        h, W = K + 1, self.settings.free
        knots = clamped_knots(n, K)
        pad = np.clip(win.cols, 0, n - 1)
        ctrl_w = ctrl[pad]
        B = _basis(win.u, knots, K, win.cols)
        u_fine = prog.fine_parameters(win.u)
        B_fine = _basis(u_fine, knots, K, win.cols)
        world_w = _shifted_world(self.world, t_entry)
        Xref = B @ ctrl_w
        if np.linalg.norm(np.diff(Xref, axis=0), axis=1).min() < 1e-6:
            # samples on top of each other (the spline stands still: coincident control
            # points): the rows' times divide by zero; the window keeps its points
            info = {"window": win.first, "pass": pass_no, "t_entry_s": t_entry,
                    "status": "degenerate_window", "iterations": 0, "solve_time_s": 0.0,
                    "rounds": 0, "rows_on": (0, 0), "accepted": False}
            log.append(dict(info))
            return None, info
        xyz_old = B_fine @ ctrl_w
        ev_old = _evaluate(world_w, xyz_old)
        check = self._checker(win, knots, u_check, t_check)
        old_viol = check(ctrl_w, _violations(ev_old))
        old_feasible = _worst(old_viol)[1] <= FEASIBILITY_TOL
        T_old = float(ev_old.time_s)
        t_ref = np.asarray(_evaluate(world_w, Xref).t, dtype=float)
        skip_rel = self.settings.skip_gain_rel
        if old_feasible and skip_rel > 0:
            gain = self.predicted_gain(ctrl_w, B, t_entry + t_ref[:-1])
            if gain <= skip_rel * T_old:
                # feasible, and the model says no step of its points saves more than
                # this: the window keeps its points, bit for bit, without a solve
                info = {"window": win.first, "pass": pass_no, "t_entry_s": t_entry,
                        "status": "skipped_stationary", "iterations": 0,
                        "solve_time_s": 0.0, "rounds": 0, "rows_on": (0, 0),
                        "accepted": False, "time_before_s": T_old,
                        "feasible_before": True, "predicted_gain_s": gain}
                log.append(dict(info))
                return None, info
        # chosen for a solve only: a program not built yet (a dense basis) is built here
        prog = self._program_for(xyz_old, B)
        T0 = max(float(t_ref[-1]), 1e-3)
        ds = max(float(np.linalg.norm(np.diff(Xref, axis=0), axis=1).mean()), 1e-3)
        offset = ctrl_w[h:-h]
        lbx, ubx = prog._bounds(offset)
        mid = 0.5 * (Xref[1:] + Xref[:-1])
        c_ref = prog._current().sample(mid[:, :2], mid[:, 2], t_entry + t_ref[:-1])
        V = float(self.world.vehicle.speed_mps)
        x0 = np.concatenate([np.zeros(offset.size + 3 * prog.n_samples), t_ref / T0,
                             (c_ref / V).ravel(order="F"), np.zeros(prog._n_slack)])
        # the window repairs land and obstacles only where its points can move a sample
        # by at least half their own move (the first and last spans of the support move
        # it by at most 1/6 for cubic: a violation there is the middle of the next
        # window's); elsewhere a sample may get no nearer to land
        mobility = B[:, h:h + W].sum(axis=1)
        guess = _Guess(ctrl_w[:h], ctrl_w[-h:], offset, B, Xref, T0, ds,
                       np.clip(x0, lbx, ubx), lbx, ubx, t0=t_entry,
                       row_mask=(mobility >= self.settings.min_mobility).astype(float),
                       land_cap=self.world.grid.clearance_at(Xref[:, :2]),
                       d0=np.diff(ctrl_w[:, :2], axis=0))
        d_safe = self.world.vehicle.safety_distance_m
        m = self.margins
        # later sweeps start with tighter limit fractions (a window there is centred on
        # what the last sweep left; land margins stay: the channels are narrow)
        tighter = pass_no - 1
        land_min = (d_safe + m.land_m
                    + ds ** 2 / (8.0 * max(d_safe, 1.0)))
        frac = np.full(3, max(m.limit_fraction - tighter * m.tighten_fraction, 0.5))
        state = _Rounds(frac=frac, land_min=land_min,
                        obs_margin=m.obstacle_m + tighter * m.tighten_m,
                        paths=[xyz_old],
                        times=[np.asarray(ev_old.t) + t_entry], x0=guess.x0, t0=t_entry)
        bad, prev_bad = {}, None
        for state.rounds in range(1, self.settings.max_rounds + 1):
            x, p, lon, oon, oj = prog._solve_round(guess, state)
            if not np.all(np.isfinite(x)):
                break
            state.ctrl = np.asarray(prog._program.ctrl_fn(x, p))
            state.xyz = B_fine @ state.ctrl
            state.evaluation = _evaluate(world_w, state.xyz)
            own = _violations(state.evaluation)
            viol = state.viol = check(state.ctrl, own)
            bad = {k: viol.get(k, 0.0) for k in HARD_CONSTRAINTS
                   if viol.get(k, 0.0) > FEASIBILITY_TOL}
            state.log[-1].update(time_s=float(state.evaluation.time_s), violated=dict(bad))
            if not bad or state.status not in _IPOPT_SUCCESS:
                break  # (an unconverged iterate is judged too, but not tightened on)
            if _stalled(bad, prev_bad):
                # the last tightening shrank no violation: the rest lies where this
                # window's points cannot reach it (its edges, where they barely move
                # the path, or beyond); another round would only repeat the solve, and
                # the next sweep's window centred there repairs it
                state.log[-1]["stalled"] = True
                break
            prev_bad = bad
            prog._tighten(bad, lon, oj, oon, state)
            if bad.get("land", 0.0) > max(own.get("land", 0.0), FEASIBILITY_TOL):
                # only the whole path's samples saw it: more margin everywhere
                state.land_min += bad["land"] + self.margins.tighten_m
            state.x0 = x
        info = {"window": win.first, "pass": pass_no, "t_entry_s": t_entry,
                "status": state.status, "iterations": state.iterations,
                "solve_time_s": state.solve_time_s, "rounds": state.rounds,
                "rows_on": state.n_on, "time_before_s": float(ev_old.time_s),
                "feasible_before": old_feasible}
        log.extend(dict(r, window=win.first, **{"pass": pass_no}) for r in state.log)
        ok = state.evaluation is not None
        if ok:
            T_new = float(state.evaluation.time_s)
            ok = _better(state.viol, T_new, old_viol, float(ev_old.time_s))
            info.update(time_after_s=T_new, times=np.asarray(state.evaluation.t) + t_entry,
                        u_fine=u_fine)
        info["accepted"] = bool(ok)
        return (state.ctrl[h:h + W] if ok else None), info

    # --- the sweeps ---------------------------------------------------------------------
    def solve(self, ctrl) -> RefineResult:
        """Refine DE's path given by its control polygon ``ctrl`` (n_de, 3), start and goal
        included. Returns a :class:`refine.nlp.RefineResult` (``ctrl`` on the refinement's
        knots when refined; ``rounds_log`` has one entry per window round, with its window
        and sweep; ``rounds`` counts the window solves)."""
        ctrl_de = _check_ctrl(ctrl)
        self.build()
        # NumPy's and Ipopt's BLAS on one thread: the window's matrices are tiny (91 x
        # 22, a KKT system of ~1700 rows), so a pool only spins (2-core machine: CPU 1.3x
        # the wall time with it, 1.0x without), and its summation order would make the
        # path depend on the machine's core count
        with serial_linear_algebra():
            return self._solve(ctrl_de)

    def _solve(self, ctrl_de: np.ndarray) -> RefineResult:
        g = self.global_ctrl(ctrl_de)
        u_de, u_fine_de, xyz_de, ev_de = self._judge(g)
        viol_de = _violations(ev_de)
        T_de = float(ev_de.time_s)
        windows = self._windows(g)
        deep = float(viol_de.get("land", 0.0))
        if deep > self.settings.max_repair_m:
            # the windows smooth and repair DE's route, they do not look for another:
            # each moves its points at most trust_m, so a path this deep in land cannot
            # come out, and trying costs every window's iterations for nothing
            return RefineResult(
                ctrl=ctrl_de.copy(), xyz=xyz_de, success=False, status="not_run",
                iterations=0, solve_time_s=0.0, time_before_s=T_de, time_after_s=float("nan"),
                max_violation_before=viol_de, max_violation_after={},
                message=(f"DE's path runs {deep:.0f} m into land, more than the windows "
                         f"repair ({self.settings.max_repair_m:.0f} m); DE's path kept"),
                n_constraints=self.n_constraints, evaluation_before=ev_de, u=u_de)
        log: list = []
        tally = {"iterations": 0, "solve_time_s": 0.0, "solves": 0, "failed": [],
                 "skipped": 0, "rows_on": [0, 0]}
        cur, ev, u_gf = g.copy(), ev_de, u_fine_de
        todo = windows
        # a worker only for a path with enough windows to share: forking it costs more
        # than it saves on a few (the default run's 8 and 4 windows, most of them kept
        # unsolved); the result is the same either way
        few = len(windows) < WORKER_MIN_WINDOWS
        self.last_pool = _WindowPool(self, 1 if few else self.processes)
        with self.last_pool as pool:
            for pass_no in range(1, self.settings.passes + 1):
                t_g = np.asarray(ev.t, dtype=float)
                for stage in self._stages(cur, todo):
                    # a stage's windows share no control point: each is solved from the
                    # path and entry times as they were when the stage began, and their
                    # results are merged in window order, whoever solved them
                    # the stage's windows sampled on the path as it is now: an earlier
                    # stage's neighbours moved the outer spans of their supports, and
                    # samples placed at the sweep's start bunched there (Stockholm's
                    # window 169: 1.8 m apart against 6.5 m on average, below its own
                    # spacing rows' floor at the start; 60 iterations, no convergence)
                    tasks = []
                    for win in self._windows(cur, [todo[i].first for i in stage]):
                        inside = (u_gf > win.u_lo) & (u_gf < win.u_hi)
                        tasks.append((win, float(np.interp(win.u[0], u_gf, t_g)), pass_no,
                                      u_gf[inside],
                                      float(t_g[inside][0]) if inside.any() else 0.0))
                    for (win, t_entry, *_), (new, info, wlog) in zip(tasks,
                                                                     pool.solve(cur, tasks)):
                        log.extend(wlog)
                        t_g = self._merge(cur, win, t_entry, new, info, tally, u_gf, t_g)
                u_p, u_gf, xyz, ev = self._judge(cur)
                bad_u = _violating_parameters(ev, u_gf)
                if bad_u.size == 0 or pass_no == self.settings.passes:
                    break
                todo = self._windows(cur, self._centred_firsts(cur, bad_u))
        res = self._verdict(ctrl_de, u_de, xyz_de, ev_de, viol_de, T_de, cur, u_p, xyz, ev,
                            tally, log, len(windows), pass_no)
        res.processes = 1 + len(pool.started)
        return res

    def _merge(self, cur, win: _Window, t_entry: float, new, info: dict, tally: dict,
               u_gf: np.ndarray, t_g: np.ndarray) -> np.ndarray:
        """One window's result into the sweep: the tally, its free points into ``cur``
        (in place) if it was accepted, and the path's times along ``u_gf`` after it
        (returned): the window's new times inside it, later ones shifted by what it
        saved. It was solved from entry time ``t_entry``; the windows merged since (the
        same stage's, before it) may have moved its entry, so its times are shifted by
        that (0 in the sequential order)."""
        tally["iterations"] += info["iterations"]
        tally["solve_time_s"] += info["solve_time_s"]
        tally["solves"] += info["rounds"]
        tally["rows_on"][0] += info["rows_on"][0]
        tally["rows_on"][1] += info["rows_on"][1]
        if info["status"] == "skipped_stationary":
            tally["skipped"] += 1
        elif info["status"] not in _IPOPT_SUCCESS:
            tally["failed"].append((win.first, info["status"]))
        if new is None:
            return t_g
        cur[win.first:win.first + self.settings.free] = new
        shift = float(np.interp(win.u[0], u_gf, t_g)) - t_entry
        t_end_old = float(np.interp(win.u[-1], u_gf, t_g))
        inside = (u_gf >= win.u[0]) & (u_gf <= win.u[-1])
        t_new = t_g.copy()
        t_new[inside] = np.interp(u_gf[inside], info["u_fine"], info["times"]) + shift
        t_new[u_gf > win.u[-1]] += float(info["times"][-1]) + shift - t_end_old
        return t_new

    def _solve_task(self, cur: np.ndarray, task) -> tuple:
        """One window of a stage (:meth:`_solve_window` on ``task`` = (window, entry time,
        sweep, u_check, t_check)): (new free points or None, info, its log entries)."""
        win, t_entry, pass_no, u_check, t_check = task
        wlog: list = []
        new, info = self._solve_window(cur, win, t_entry, pass_no, wlog, u_check=u_check,
                                       t_check=t_check)
        return new, info, wlog

    def _stages(self, cur: np.ndarray, todo: list[_Window]) -> list[list[int]]:
        """The sweep's windows (indices into ``todo``) in stages: see :func:`_stages`.
        A window is solved in the exact sequential order (every earlier window merged
        before it, none of the later ones that share points with it) when the world has a
        moving obstacle and the window's path at the sweep's start comes near one's
        track (as :meth:`_program_for` judges it): there its entry time decides where the
        obstacle is."""
        if not self.settings.red_black:
            return [[i] for i in range(len(todo))]
        tracks = self.world.obstacles
        moving = (self._track_bounds is not None and tracks is not None
                  and not bool(np.all(tracks.is_static)))
        exact = []
        if moving:
            n, K = cur.shape[0], self.order
            knots = clamped_knots(n, K)
            for win in todo:
                xyz = _basis(win.u, knots, K, win.cols) @ cur[np.clip(win.cols, 0, n - 1)]
                exact.append(self._near_track(xyz))
        else:
            exact = [False] * len(todo)
        reach = self.settings.free + self.order + 1
        return _stages([w.first for w in todo], reach, exact)

    def _near_track(self, xyz: np.ndarray) -> bool:
        centre, reach = self._track_bounds
        spacing = float(np.linalg.norm(np.diff(xyz[:, :2], axis=0), axis=1).max(initial=0.0))
        gap = np.hypot(xyz[:, None, 0] - centre[None, :, 0],
                       xyz[:, None, 1] - centre[None, :, 1]) - reach[None, :]
        return not gap.min() > self.margins.select_m + spacing

    def _verdict(self, ctrl_de, u_de, xyz_de, ev_de, viol_de, T_de, ctrl, u, xyz, ev, tally,
                 log, n_windows, passes) -> RefineResult:
        viol = _violations(ev)
        T_new = float(ev.time_s)
        failed = tally["failed"]
        status = "Solve_Succeeded" if not failed else failed[-1][1]
        common = dict(status=status, iterations=tally["iterations"],
                      solve_time_s=tally["solve_time_s"], time_before_s=T_de,
                      max_violation_before=viol_de, rounds=tally["solves"],
                      n_constraints=self.n_constraints, n_rows_on=tuple(tally["rows_on"]),
                      rounds_log=log, evaluation_before=ev_de, time_after_s=T_new,
                      max_violation_after=viol, evaluation_after=ev)
        where = (f"{n_windows} windows, {passes} sweep(s)"
                 + (f", {tally['skipped']} kept unsolved (cannot gain)"
                    if tally["skipped"] else "")
                 + (f", {len(failed)} window solve(s) not converged" if failed else ""))
        de_feasible = _worst(viol_de)[1] <= FEASIBILITY_TOL
        name, worst = _worst(viol)

        def keep_de(why):
            return RefineResult(ctrl=ctrl_de.copy(), xyz=xyz_de, success=False, message=why,
                                u=u_de, **common)

        if worst > FEASIBILITY_TOL:
            return keep_de(f"refined path violates {name} by {worst:.3g} on the fine "
                           f"sampling ({where}); DE's path kept")
        if de_feasible and T_new > T_de * (1.0 + TIME_TOL_REL):
            return keep_de(f"refined path is slower ({T_new:.3f} s > DE's {T_de:.3f} s; "
                           f"{where}); DE's path kept")
        if de_feasible:
            msg = f"refined: travel time {T_de:.3f} s -> {T_new:.3f} s, no violation"
        else:
            dname, dworst = _worst(viol_de)
            msg = (f"refined: repaired DE's path (it violated {dname} by {dworst:.3g}); "
                   f"travel time {T_de:.3f} s -> {T_new:.3f} s")
        return RefineResult(ctrl=ctrl, xyz=xyz, success=True, message=f"{msg} ({where})",
                            u=u, **common)


def _track_circles(tracks, pieces: int = 32):
    """Circles that hold every obstacle at every time: (centres (m, 2), reaches (m,)).

    Each obstacle's track is cut into at most ``pieces`` runs of consecutive table times
    (neighbouring runs share their end time); a run's circle has the run's mean position
    as centre and, as reach, the largest distance from it to a table position of the run
    plus the radius then. Between two table times centre and radius are linear in t, so
    |c(t) - mean| + R(t) is convex there and at most its value at one of the two ends;
    before the first and after the last time they are held. A static obstacle is its own
    circle; a moving one is a chain of circles along its path (time is left out: a
    window near the path at any time counts as near)."""
    center = np.asarray(tracks.center, dtype=float)  # (n_obs, n_t, 2)
    radius = np.asarray(tracks.radius, dtype=float)  # (n_obs, n_t)
    n_t = center.shape[1]
    edges = np.unique(np.linspace(0, n_t - 1, min(pieces, max(n_t - 1, 1)) + 1).astype(int))
    centres, reaches = [], []
    for lo, hi in zip(edges[:-1], edges[1:]) if edges.size > 1 else [(0, 0)]:
        c, r = center[:, lo:hi + 1], radius[:, lo:hi + 1]
        mean = c.mean(axis=1)
        centres.append(mean)
        reaches.append((np.linalg.norm(c - mean[:, None, :], axis=2) + r).max(axis=1))
    return np.concatenate(centres), np.concatenate(reaches)


def _stages(firsts, reach: int, exact=None) -> list[list[int]]:
    """The red-black order of a sweep's windows (first free control points ``firsts``, in
    sweep order): stages of window indices, each in window order, such that no two
    windows of a stage share a control point (windows conflict when their firsts are
    less than ``reach`` = free + K + 1 apart: one's program reads the other's free
    points). Each window goes to the earliest stage with no conflicting window, the
    first window starting at the second stage: with side-by-side windows that is the
    odd indices (the second, fourth, ... window), then the even ones (the last window,
    ending at the goal, may overlap two and get a third stage). Odd first measured
    better than even first on the bench charts (T 1383.954 / 2601.624 / 8567.718 s
    against 1383.973 / 2610.276 / 8567.919 s from the fitted route).

    ``exact[j]``: window j keeps the exact sequential order -- a stage after every
    earlier window's, and each later window that conflicts with it in a stage after
    its. The stages depend only on the windows, never on how many processes solve them."""
    firsts = [int(a) for a in firsts]
    exact = list(exact) if exact is not None else [False] * len(firsts)
    stage: list[int] = []
    for j, a in enumerate(firsts):
        if j == 0:
            lo = 1  # stage 0 for the second window: the odd windows go first
        elif exact[j]:
            lo = max(stage) + 1
        else:
            lo = max((stage[i] + 1 for i in range(j)
                      if exact[i] and abs(firsts[i] - a) < reach), default=0)
        s = lo
        while any(stage[i] == s and abs(firsts[i] - a) < reach for i in range(j)):
            s += 1
        stage.append(s)
    return [[j for j in range(len(firsts)) if stage[j] == s]
            for s in sorted(set(stage))]


def worker_processes() -> int:
    """How many processes solve a stage's windows by default: 2 where this process can
    fork (POSIX), has at least two CPUs to run on and has not started Taichi (its
    threads make a fork unsafe: the planner's helper process, which refines, has
    none); else 1. The result is the same either way."""
    import os
    import sys

    if not hasattr(os, "fork") or "taichi" in sys.modules:
        return 1
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return 2 if cpus >= 2 else 1


class WindowWorkerError(RuntimeError):
    """The refinement's worker process failed or ended unexpectedly."""


class _WindowPool:
    """Solves a stage's windows in this process and, with ``processes`` = 2, in one
    forked worker (forked on the first stage with two windows, after the window
    programs are built: CasADi's functions cannot be pickled, and the worker's copy of
    them is the parent's). The two processes take the stage's windows one at a time, in
    window order, from a shared counter (this process the first, each the next one
    nobody has taken once it is free), and the results come back in window order: a
    window's solve depends only on the path at the stage's start and its task, so
    neither who solves which window nor who finishes first changes anything. The worker is killed
    and reaped when the pool closes, normally or on an error, and dies with this process
    (Linux: PR_SET_PDEATHSIG) if that is killed first."""

    def __init__(self, refiner: "WindowedRefiner", processes: int | None):
        self.refiner = refiner
        self.processes = worker_processes() if processes is None else int(processes)
        if self.processes not in (1, 2):
            raise ValueError(f"processes must be 1 or 2, got {processes}")
        self.pid = None
        self.conn = None
        self.counter = None  # the next window of the stage nobody has taken (shared)
        self.started: list[int] = []  # the workers' process ids (for tests)
        # CPU seconds of the stages' window solves: in all, and on the busier of the two
        # processes per stage (one process: of the two shares it would have split the
        # stage into), summed -- what the stages take on two free cores (bench_refine)
        self.cpu_s = 0.0
        self.cpu_critical_s = 0.0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def _start(self) -> None:
        import multiprocessing as mp
        import os

        parent = os.getpid()
        here, there = mp.Pipe()
        self.counter = _Counter()  # before the fork: both processes share it
        pid = os.fork()
        if pid == 0:  # the worker: never returns into the caller's code
            code = 1
            try:
                here.close()
                _worker_setup(parent)
                _worker_loop(self.refiner, there, self.counter)
                code = 0
            finally:
                os._exit(code)
        there.close()
        self.pid, self.conn = pid, here
        self.started.append(pid)

    def solve(self, cur: np.ndarray, tasks: list) -> list:
        """``refiner._solve_task(cur, task)`` for every task, in task order."""
        c0 = time.process_time()
        if self.processes == 1 or len(tasks) < 2:
            out, costs = [], []
            for t in tasks:
                out.append(self.refiner._solve_task(cur, t))
                c1 = time.process_time()
                costs.append(c1 - c0)
                c0 = c1
            self.cpu_s += sum(costs)
            self.cpu_critical_s += _two_process_span(costs)
            return out
        if self.pid is None:
            self._start()
        n = len(tasks)
        self.counter.reset(1)  # the first window is this process's (the worker is idle)
        try:
            self.conn.send((cur, tasks))
        except OSError as exc:
            raise WindowWorkerError(f"the refinement's worker process has gone ({exc})"
                                    ) from None
        out = [None] * n
        i = 0
        while i < n:
            out[i] = self.refiner._solve_task(cur, tasks[i])
            i = self.counter.take(n, alive=self._worker_alive)
        c_ours = time.process_time() - c0
        try:
            kind, payload, c_theirs = self.conn.recv()
        except (EOFError, OSError):
            raise WindowWorkerError("the refinement's worker process ended unexpectedly"
                                    ) from None
        if kind != "ok":
            raise WindowWorkerError(f"the refinement's worker process failed: {payload}")
        self.cpu_s += c_ours + c_theirs
        self.cpu_critical_s += max(c_ours, c_theirs)
        for i, result in payload:
            out[i] = result
        return out

    def _worker_alive(self) -> bool:
        import os

        try:
            return os.waitpid(self.pid, os.WNOHANG) == (0, 0)
        except ChildProcessError:
            return False

    def close(self) -> None:
        import os
        import signal

        if self.pid is None:
            return
        pid, self.pid = self.pid, None
        try:
            self.conn.close()
        finally:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:  # reaped already (SIGCHLD ignored): nothing left
                pass


def _worker_setup(parent: int) -> None:
    """In the forked worker: die with the parent, leave Ctrl-C to it (it kills the
    worker on the way out), BLAS on one thread."""
    import ctypes
    import os
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (AttributeError, OSError):
        pass
    if os.getppid() != parent:  # the parent died before the line above
        os._exit(1)


def _worker_loop(refiner: "WindowedRefiner", conn, counter: "_Counter") -> None:
    """The worker: a stage's windows in; it solves each next one nobody has taken and
    sends back (place, result) for those, until the pipe closes."""
    import traceback

    with serial_linear_algebra():
        while True:
            try:
                cur, tasks = conn.recv()
            except (EOFError, OSError):
                return
            c0 = time.process_time()
            out = []
            try:
                i = counter.take(len(tasks))
                while i < len(tasks):
                    out.append((i, refiner._solve_task(cur, tasks[i])))
                    i = counter.take(len(tasks))
                conn.send(("ok", out, time.process_time() - c0))
            except BaseException as exc:  # noqa: BLE001 - every failure goes back
                try:
                    conn.send(("error", f"{type(exc).__name__}: {exc}\n"
                               + "".join(traceback.format_tb(exc.__traceback__)), 0.0))
                except OSError:
                    pass
                return


class _Counter:
    """A counter in memory shared with the processes forked after it is made: which
    window of a stage is the next nobody has taken."""

    def __init__(self):
        import multiprocessing as mp

        self._value = mp.RawValue("i", 0)
        self._lock = mp.Lock()

    def reset(self, value: int) -> None:
        with self._lock:
            self._value.value = value

    def take(self, n: int, alive=None) -> int:
        """The next place (counted as taken), or ``n`` once all are. ``alive``: a check
        that the other process still runs, made while the lock is held by it for over a
        second (one that died holding it would otherwise hold this one forever)."""
        while not self._lock.acquire(timeout=1.0):
            if alive is not None and not alive():
                raise WindowWorkerError("the refinement's worker process ended unexpectedly")
        try:
            i = self._value.value
            if i < n:
                self._value.value = i + 1
            return i
        finally:
            self._lock.release()


def _two_process_span(costs: list) -> float:
    """The time two processes take over tasks of these costs, each taking the next task
    in order once it is free (what :class:`_WindowPool` does with two)."""
    free = [0.0, 0.0]
    for c in costs:
        k = 0 if free[0] <= free[1] else 1
        free[k] += c
    return max(free)


def _stalled(bad: dict, prev_bad: dict | None) -> bool:
    """True if a window's round shrank none of the previous round's violations (name ->
    largest excess) by more than FEASIBILITY_TOL: its tightening did not reach them."""
    if prev_bad is None:
        return False
    return not any(bad.get(k, 0.0) < v - FEASIBILITY_TOL for k, v in prev_bad.items())


def _better(viol_new: dict, T_new: float, viol_old: dict, T_old: float) -> bool:
    """A window's new path replaces its old one if no hard constraint's largest excess
    grows, and either the excesses shrink or the time does not grow. (A window may keep an
    old violation near its edges, where its points barely move the path: the overlapping
    window repairs it.)"""
    tol = FEASIBILITY_TOL
    new = np.array([max(viol_new.get(k, 0.0), 0.0) for k in HARD_CONSTRAINTS])
    old = np.array([max(viol_old.get(k, 0.0), 0.0) for k in HARD_CONSTRAINTS])
    new, old = np.where(new > tol, new, 0.0), np.where(old > tol, old, 0.0)
    if np.any(new > old + tol):
        return False
    return bool(new.sum() < old.sum() - tol or T_new <= T_old * (1.0 + TIME_TOL_REL))


def _violating_parameters(ev, u_fine: np.ndarray) -> np.ndarray:
    """Spline parameters of the fine samples where a hard constraint is violated."""
    N = u_fine.size
    idx = []
    for name in HARD_CONSTRAINTS:
        a = np.asarray(ev.excess.get(name, np.zeros(0)))
        if a.ndim > 1:
            a = a.max(axis=tuple(range(1, a.ndim)))
        hits = np.nonzero(a > FEASIBILITY_TOL)[0]
        if hits.size:
            m = a.size
            idx.append(np.rint(hits * (N - 1) / max(m - 1, 1)).astype(int))
    if not idx:
        return np.zeros(0)
    return u_fine[np.unique(np.concatenate(idx))]


def _length(ctrl: np.ndarray, order: int, n: int = 2000) -> float:
    ctrl = np.asarray(ctrl, dtype=float)
    k = effective_order(ctrl.shape[0], order)
    xyz = _spline(ctrl, clamped_knots(ctrl.shape[0], order), k)(np.linspace(0, 1, n))
    return float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())


class PathRefiner:
    """The refinement for one world, at any path length: the whole-path program
    (:class:`refine.nlp.Refiner`, as before) where the path is short enough for it, the
    windows (:class:`WindowedRefiner`) otherwise. Both are built at most once.

    Args:
        world: engine.world.World.
        n_ctrl, n_samples: the whole-path program's sizes (None: from the first path it
            refines, as :class:`refine.nlp.Refiner`).
        order: B-spline order.
        windows: :class:`WindowSettings`.
        processes: the windows' processes (:class:`WindowedRefiner`).
        refiner_kwargs: passed to both programs (margins, ipopt_options, ...).
    """

    def __init__(self, world, n_ctrl: int | None = None, n_samples: int | None = None, *,
                 order: int = 4, windows: WindowSettings | None = None,
                 processes: int | None = None, **refiner_kwargs):
        world = with_headroom(world)
        self.world = world
        self.order = int(order)
        self.whole = Refiner(world, n_ctrl, n_samples, order=order, **refiner_kwargs)
        kw = {k: v for k, v in refiner_kwargs.items() if k not in ("max_rounds",)}
        self.windowed = WindowedRefiner(world, order=order, windows=windows,
                                        processes=processes, **kw)

    def uses_windows(self, ctrl) -> bool:
        """True if the path of DE's polygon ``ctrl`` goes to the windows: its whole-path
        program would space its samples more than WHOLE_MAX_SPACING safety distances
        apart, or have more control points than a window."""
        ctrl = _check_ctrl(ctrl)
        return self.uses_windows_for(_length(ctrl, self.order), ctrl.shape[0])

    def uses_windows_for(self, length_m: float, n_ctrl_de: int | None = None) -> bool:
        """:meth:`uses_windows` for a path of ``length_m`` (m) whose DE polygon has
        ``n_ctrl_de`` points (None: the whole-path program's n_ctrl, which must be set)."""
        d_safe = max(float(self.world.vehicle.safety_distance_m), 1.0)
        n_samples = self.whole.n_samples or program_n_samples(length_m, d_safe)
        n_ctrl = self.whole.n_ctrl or default_n_ctrl(int(n_ctrl_de), self.order)
        spacing = length_m / max(n_samples - 1, 1)
        return spacing > WHOLE_MAX_SPACING * d_safe or n_ctrl > self.windowed.program.n_ctrl

    def build_for(self, length_m: float, n_ctrl_de: int | None = None) -> None:
        """Build, ahead of the path, the program a path of this length would use."""
        if self.uses_windows_for(length_m, n_ctrl_de):
            self.windowed.build()
        elif self.whole.n_ctrl is not None and self.whole.n_samples is not None:
            self.whole.build(self.whole.n_ctrl, self.whole.n_samples)

    @property
    def build_time_s(self) -> float:
        return self.whole.build_time_s + self.windowed.build_time_s

    def solve(self, ctrl) -> RefineResult:
        if self.uses_windows(ctrl):
            return self.windowed.solve(ctrl)
        return self.whole.solve(ctrl)
