"""CasADi/Ipopt refinement of DE's best path under hard constraints.

DE's penalties make violations unlikely, not impossible. This module takes DE's control
polygon and solves a nonlinear program over the B-spline control points (more of them than
DE used, refitted by least squares from DE's spline -- exactly, see :func:`default_n_ctrl`;
start and goal fixed):

    minimise    T = sum_i L_i / s_i            (travel time, docs/model.md, Eq. 11)
    subject to  the limits of docs/model.md as hard constraints at the samples,

with the same clamped B-spline as the search (``engine.bspline``), the same kinematics
(s = c.e + sqrt(V^2 - |c x e|^2), the current at the segment midpoint from the engine's
sampled field) and the same chart clearance and obstacle tables as the NumPy evaluator
``engine.evaluate.evaluate_path``, which then judges the result on a sampling
``fine_factor`` (4) times finer than the program's. DE's path is returned instead -- with
``success=False`` and a message saying why -- if Ipopt fails, if the refined path is slower
than DE's (when DE's is feasible), or if it violates any hard constraint by more than
:data:`FEASIBILITY_TOL`. Never silently.

The program (:meth:`Refiner.build`), in sections (the constraint rows come from the hard
rows of the constraint table, ``engine.constraints``, one builder per row in
:data:`ROWS`):

* decision variables: the free control points, and -- lifted -- the samples X_k, their
  times t_k and the current c_k at each segment midpoint, tied to the control points by
  equality rows (X = B ctrl, c_k = current(midpoint), t_{k+1} = t_k + L_k / s_k). Every
  other row then touches one or two samples, so derivatives stay sparse and cheap.
* objective: t_{S-1} (the travel time).
* depth and chart extent: bounds on the control points' z (and x, y). A clamped B-spline
  lies in the convex hull of its control points, so these hold on *every* sampling. The
  same bounds keep each control point within ``trust_m`` of DE's: the refinement smooths
  DE's route, it does not look for another.
* pitch: dz^2 <= tan^2(f theta_max) (dx^2 + dy^2) per segment, divided by L^2.
* yaw rate: -1 <= atan2(a x b, a . b) / (f psi_dot_max tau_k) <= 1 at every interior
  sample, a and b the horizontal parts of the segments before and after, tau_k =
  (dt_a + dt_b)/2: the evaluator's wrap(psi_k - psi_{k-1}) / tau_k.
* sway |v| = |c_n dy - c_e dx| / h: (c_n dy - c_e dx)^2 <= (f v_max)^2 h^2; surge
  u = sqrt(V^2 - |c x e|^2): bounds on V^2 - |c x e|^2, which also keep the current
  flyable; ground speed s >= a floor. Each family is in the program only if the current
  is strong enough for it to bind (e.g. |v| <= |c| <= max current < v_max drops sway).
* land: clearance(X_k) >= d_safe + margin, the clearance table a casadi.interpolant
  (Fortran order, refine/interpolants.py).
* obstacles: |X_k - centre_j(t_k)|^2 >= (R_j(t_k) + margin)^2 at the time of passage
  t_k, centre and radius interpolants in time of the ObstacleTracks tables.

f < 1 (``RefineMargins.limit_fraction``) and the margins absorb what happens between the
program's samples.

Pruning: a land row or an obstacle row of sample k is switched on by a *parameter* only
when it can bind -- the sample comes within ``RefineMargins.select_m`` of land or of the
obstacle on DE's path or a later round's (a sample cannot move further than that inside
the trust region); switched off, the row is the constant 1 >= 0. Which obstacle each row
watches is a parameter too. So the program is built once per :class:`Refiner` and
re-solved for other goals and initial guesses through parameters (start, goal, initial
guess, the samples' spline parameters, limits, margins, rows on).

Samples: the program samples DE's path at equal arc length (parameter-uniform samples
bunch at clamped ends); the fine sampling splits each interval into ``fine_factor``.

Rounds: if the evaluator finds a violation on the fine sampling, the offending limit is
tightened (a smaller fraction of pitch / yaw-rate / sway limits; a larger land or
obstacle margin where the violation lies between samples whose rows were on; rows
switched on where the new path came near) and the program re-solved from the previous
solution, up to ``max_rounds`` times.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import math
import os
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from engine import constraints as C
from engine.bspline import basis_at, clamped_basis, effective_order
from maps.errors import InputError
from refine.interpolants import clearance_function, current_function, obstacle_functions

FEASIBILITY_TOL = 1.0e-6
"""A refined path is accepted only if every ``max_violation`` of the evaluator (m, m/s or
rad, on the fine sampling) is at most this."""

TIME_TOL_REL = 1.0e-9
"""The refined path counts as "no slower" if T_after <= T_before (1 + this)."""

HARD_CONSTRAINTS = C.HARD
"""The constraint table's hard rows (engine.constraints): a refined path must not violate
any of them."""

_IPOPT_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

POLYGON_FRACTION = 0.2
"""A window's control polygon edges keep at least this projection on their initial
direction (in units of the initial edge's length; see Refiner.build)."""

LAND_SLACK_WEIGHT = 10.0
"""A window's objective adds this x sum(slack) (travel time in units of its initial
time, slack in units of scale_m): 1 m of land row left unmet costs 10 % of the window's
time at 10 m cells, far more than any time the window can save."""


@functools.lru_cache(maxsize=1)
def _casadi_openblas():
    """CasADi's own OpenBLAS (the one Ipopt's MUMPS calls; threadpoolctl does not know its
    name), or None where this CasADi has none."""
    path = os.path.join(os.path.dirname(ca.__file__), "libcasadi-tp-openblas.so.0")
    try:
        lib = ctypes.CDLL(path)
        get, put = lib.openblas_get_num_threads, lib.openblas_set_num_threads
    except (OSError, AttributeError):
        return None
    get.restype, put.argtypes = ctypes.c_int, [ctypes.c_int]
    return get, put


@contextlib.contextmanager
def serial_linear_algebra():
    """NumPy's BLAS and CasADi's (Ipopt's MUMPS) on one thread meanwhile, as they were
    after. The refinement's matrices are small (a window's KKT system has ~1700 rows):
    a second BLAS thread only spins (Stockholm's windows, load ~6 on 2 cores: CPU 6.8 s
    -> 4.8 s, wall 12.0 s -> 5.0 s), and its summation order made the refined path
    depend on the machine's core count (T moved by 6e-4 s at 24 km)."""
    from threadpoolctl import threadpool_limits

    lib = _casadi_openblas()
    before = lib[0]() if lib is not None else None
    try:
        if lib is not None:
            lib[1](1)
        with threadpool_limits(1, user_api="blas"):
            yield
    finally:
        if lib is not None:
            lib[1](before)


@dataclass(frozen=True)
class RefineMargins:
    """How much tighter than the vehicle's limits the program is, and where slots go.

    The program enforces its constraints at its own samples; the evaluator checks 4x
    finer. These margins absorb the difference; when they are not enough, a round
    tightens them (see :class:`Refiner`).
    """

    limit_fraction: float = 0.97  # (0, 1]: program uses this x pitch, yaw-rate, sway limits
    land_m: float = 2.0  # >= 0: clearance >= safety distance + this where a land row is on
    obstacle_m: float = 1.5  # >= 0: distance >= R(t) + this where an obstacle row is on
    flyable_fraction: float = 0.05  # (0, 1): surge >= this x V and ground speed >= this x V
    min_spacing_fraction: float = 0.3  # (0, 1): program segments keep this x initial length
    trust_m: float = 40.0  # > 0: each control point stays within this (per axis) of DE's
    select_extra_m: float = 15.0  # >= 0: see :meth:`select_m`
    tighten_fraction: float = 0.02  # a violated limit's fraction drops by >= this per round
    tighten_m: float = 1.0  # land / obstacle margin grows by violation + this per round

    @property
    def select_m(self) -> float:
        """A sample's land (obstacle) row is on if, on DE's path or a later round's, the
        clearance (gap to the obstacle) near it is below the safety distance (radius)
        plus this: 1.5 trust_m + select_extra_m. A sample moves at most sqrt(2) trust_m
        horizontally (the spline is a convex combination of its control points), so a
        row left off cannot bind -- except for moving obstacles when the time of passage
        shifts, which the next round catches."""
        return 1.5 * self.trust_m + self.select_extra_m


@dataclass
class RefineResult:
    """The outcome of one refinement (what the path is, how it was found, how it compares).

    Attributes:
        ctrl: (n, 3) control polygon of the returned path, start and goal included: the
            refined one (n = the program's n_ctrl) if ``success``, else DE's as given.
        xyz: (n_fine, 3) samples of the returned path on the verification sampling.
        success: True if the refined path is returned; False if DE's is kept.
        status: Ipopt's return status of the last solve ("Solve_Succeeded", ...), or
            "not_run".
        iterations: Ipopt iterations, summed over the rounds.
        solve_time_s: wall time inside Ipopt, summed over the rounds (s).
        time_before_s, time_after_s: travel time of DE's path and of the refined candidate
            (the last round's), by the evaluator on the fine sampling (s).
        max_violation_before, max_violation_after: the evaluator's ``max_violation`` dicts
            (name -> largest excess) of DE's path and of the refined candidate.
        message: why DE's path was kept (or "refined" and what improved).
        rounds: how many times the program was solved for this path.
        n_constraints: rows the program has (slots included), per solve.
        n_rows_on: (land, obstacle) rows switched on in the last round.
        rounds_log: one dict per round: Ipopt status, iterations, solve time, the
            program's objective (T / T_guess) and travel time ``program_time_s``, rows
            on, limit fraction and margins used, and the evaluator's time and violations
            of the round's path on the fine sampling.
        u: (n_samples,) spline parameters of the program's samples (equal arc length
            along DE's path); ``xyz`` subdivides them fine_factor times.
        evaluation_before, evaluation_after: the evaluator's PathEvaluation objects.
        processes: how many processes solved the windows (refine.windowed: 2 with a
            forked worker); nothing else in the result depends on it.
    """

    ctrl: np.ndarray
    xyz: np.ndarray
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    time_before_s: float
    time_after_s: float
    max_violation_before: dict
    max_violation_after: dict
    message: str
    rounds: int = 0
    n_constraints: int = 0
    n_rows_on: tuple = (0, 0)
    rounds_log: list = field(default_factory=list)
    u: np.ndarray = None  # type: ignore[assignment]
    evaluation_before: object = None
    evaluation_after: object = None
    processes: int = 1


def default_n_ctrl(n_ctrl_de: int, order: int = 4) -> int:
    """The program's control-point count for a DE polygon of ``n_ctrl_de`` points.

    Twice as many knot spans as DE's spline (uniform clamped knots), so that DE's knots are
    a subset of the new ones and DE's spline is represented exactly (the least-squares
    refit reproduces it to rounding): 7 -> 11 for cubic.
    """
    k = effective_order(n_ctrl_de, order)
    if n_ctrl_de <= k:
        return n_ctrl_de + 2
    return 2 * (n_ctrl_de - k + 1) + k - 1


def program_n_samples(length_m: float, spacing_m: float, *, n_min: int = 24,
                      n_max: int = 160) -> int:
    """The program's samples for a path of ``length_m`` (m): about one per ``spacing_m``
    (m), clipped to [n_min, n_max]."""
    n = int(math.ceil(length_m / max(spacing_m, 1e-6))) + 1
    return int(min(max(n, n_min), n_max))


def refit_ctrl(ctrl, n_ctrl: int, order: int = 4, n_fit: int | None = None) -> np.ndarray:
    """Control polygon of ``n_ctrl`` points whose spline fits that of ``ctrl``.

    Least squares at ``n_fit`` common, parameter-uniform samples with start and goal
    fixed; exact when the knots of ``ctrl``'s spline are a subset of the new ones (see
    :func:`default_n_ctrl`). Returns (n_ctrl, 3).
    """
    ctrl = np.asarray(ctrl, dtype=float)
    if ctrl.shape[0] == n_ctrl:
        return ctrl.copy()
    n_fit = n_fit or max(200, 10 * n_ctrl)
    target = clamped_basis(ctrl.shape[0], n_fit, order) @ ctrl
    B = clamped_basis(n_ctrl, n_fit, order)
    rhs = target - np.outer(B[:, 0], ctrl[0]) - np.outer(B[:, -1], ctrl[-1])
    free, *_ = np.linalg.lstsq(B[:, 1:-1], rhs, rcond=None)
    return np.vstack([ctrl[0], free, ctrl[-1]])


def arc_length_parameters(ctrl, n_samples: int, order: int = 4, n_dense: int = 2000
                          ) -> np.ndarray:
    """Spline parameters u (n_samples,) in [0, 1] at equal arc length along ``ctrl``'s spline.

    Parameter-uniform samples bunch where the control points do (near a clamped end the
    spacing can fall to centimetres while a long first leg gets tens of metres); the
    program samples DE's path at equal arc length instead, and the fine sampling
    subdivides each of these intervals. A path of zero length gets uniform u.
    """
    ctrl = np.asarray(ctrl, dtype=float)
    u_dense = np.linspace(0.0, 1.0, n_dense)
    xyz = basis_at(u_dense, ctrl.shape[0], order) @ ctrl
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    if not s[-1] > 0:
        return np.linspace(0.0, 1.0, n_samples)
    u = np.interp(np.linspace(0.0, s[-1], n_samples), s, u_dense)
    u[0], u[-1] = 0.0, 1.0
    return np.maximum.accumulate(u)


def _check_ctrl(ctrl) -> np.ndarray:
    ctrl = np.asarray(ctrl, dtype=float)
    if ctrl.ndim != 2 or ctrl.shape[1] != 3 or ctrl.shape[0] < 2:
        raise InputError(f"control polygon must have shape (n_ctrl >= 2, 3), got {ctrl.shape}")
    if not np.all(np.isfinite(ctrl)):
        bad = np.argwhere(~np.isfinite(ctrl))[0]
        raise InputError(f"control polygon has a non-finite value at row {bad[0]}: "
                         f"{ctrl[bad[0]].tolist()}")
    return ctrl


def _n_obstacles(tracks) -> int:
    if tracks is None:
        return 0
    center = np.asarray(getattr(tracks, "center", np.zeros((0, 1, 2))))
    return int(center.shape[0]) if center.ndim == 3 else 0


def _evaluate(world, xyz):
    from engine.evaluate import evaluate_path

    return evaluate_path(world, xyz)


def _violations(ev) -> dict:
    return {k: float(v) for k, v in ev.max_violation.items()}


def _worst(viol: dict) -> tuple[str, float]:
    name = max(HARD_CONSTRAINTS, key=lambda k: viol.get(k, 0.0))
    return name, viol.get(name, 0.0)


def _blockwise_hessian(x, p, f, blocks) -> ca.Function:
    """Hessian of the Lagrangian, ``(x, p, lam_f, lam_g) -> triu(H)``, summed block by block.

    Each block of rows touches a few variables, so its Hessian needs few seed directions;
    CasADi's default, one Hessian of the whole Lagrangian, colours the union and evaluates
    every interpolant call once per colour, several times slower.
    """
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", sum(b.shape[0] for b in blocks))
    H = ca.hessian(lam_f * f, x)[0]
    k = 0
    for b in blocks:
        m = b.shape[0]
        H = H + ca.hessian(ca.dot(lam_g[k:k + m], b), x)[0]
        k += m
    return ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [ca.triu(H)],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])


@dataclass
class _Path:
    """A path the program works on: its parameters u along the spline, and on the fine
    sampling its samples and the evaluator's judgement."""

    u: np.ndarray
    u_fine: np.ndarray
    xyz: np.ndarray
    evaluation: object
    violations: dict
    time_s: float

    @property
    def feasible(self) -> bool:
        return _worst(self.violations)[1] <= FEASIBILITY_TOL


@dataclass
class _Guess:
    """The program's starting point for one path: parameters of the initial guess and the
    variables' start and bounds."""

    start: np.ndarray
    goal: np.ndarray
    offset: np.ndarray  # (n_free, 3) the refitted free control points
    B: np.ndarray  # basis at the samples' parameters
    Xref: np.ndarray  # (S, 3) the initial guess's samples
    T0: float  # its travel time (s): the time scale
    ds: float  # its mean sample spacing (m)
    x0: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    t0: float = 0.0  # time at the first sample (s): a window's entry time
    row_mask: np.ndarray | None = None  # (S,) a window's: 1 where its points move a sample
    land_cap: np.ndarray | None = None  # (S,) a window's: its samples' clearance (m)
    d0: np.ndarray | None = None  # (n - 1, 2) a window's: its initial polygon's edges


@dataclass
class _Rounds:
    """What the tightening rounds carry: the limit fractions and margins in force, the
    paths seen so far (for choosing rows), Ipopt's multipliers and the tally."""

    frac: np.ndarray  # fractions of the pitch, yaw-rate and sway limits used
    land_min: float  # clearance required where a land row is on (m)
    obs_margin: float  # extra distance to obstacles where a row is on (m)
    paths: list
    times: list
    x0: np.ndarray
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    iterations: int = 0
    solve_time_s: float = 0.0
    rounds: int = 0
    status: str = "not_run"
    n_on: tuple = (0, 0)
    log: list = field(default_factory=list)
    ctrl: np.ndarray | None = None  # the last round's refined path
    xyz: np.ndarray | None = None
    evaluation: object = None
    t0: float = 0.0  # time at the first sample (s): ``times`` are absolute, evaluations not


@dataclass
class _Program:
    """The built nonlinear program: its solver, row bounds and names, parameter layout."""

    solver: object
    lbg: np.ndarray
    ubg: np.ndarray
    names: tuple
    param_shapes: list
    ctrl_fn: object  # (x, p) -> the control polygon
    n_x: int


class _Sym:
    """The program's symbolic path, shared by the constraint rows (:data:`ROWS`)."""


SEAFLOOR_MARGIN_M = 0.5
"""Depth kept above the seafloor's limit at the program's samples (m): what the path and
the bilinear limit may do between them (the evaluator judges the fine sampling)."""


def _rows_depth(r, sym, add):
    """Depth: bounds on the control points' z (the convex hull keeps every sample in),
    set in :meth:`Refiner._bounds`; with a seafloor (``world.seafloor``, issue 12) also
    z_k <= limit(x_k, y_k) - SEAFLOOR_MARGIN_M at every sample, the limit the evaluator's
    (``DepthLimitField.at``) as a casadi.interpolant of its nodes (Fortran order)."""
    floor = getattr(r.world, "seafloor", None)
    if floor is None:
        return
    from engine.frame import cell_centre_axes
    from refine.interpolants import grid_interpolant

    a = cell_centre_axes(r.world.grid)
    lim = grid_interpolant("seafloor", a.x0, a.dx, a.y0, a.dy,
                           np.asarray(floor.limit_north_up)).map(r.n_samples)
    X = sym.X
    add((lim(X[:, :2].T).T - X[:, 2] - SEAFLOOR_MARGIN_M) / r.scale_m, 0.0, np.inf,
        "seafloor")


def _rows_surge(r, sym, add):
    """Surge u = sqrt(V^2 - |c x e|^2) in [u_min, u_max]; the lower bound also keeps the
    current flyable (u^2 > 0). Each only where the current is strong enough to bind."""
    V, veh, c_max = sym.V, r.world.vehicle, sym.c_max
    u_floor = max(float(veh.surge_min_mps), r.margins.flyable_fraction * V)
    if c_max >= V or math.sqrt(max(V * V - c_max * c_max, 0.0)) <= u_floor:
        add((sym.u2 - u_floor ** 2) / (V * V), 0.0, np.inf, "surge_min")
    if veh.surge_max_mps < V and c_max > 0:
        add((sym.u2 - float(veh.surge_max_mps) ** 2) / (V * V), -np.inf, 0.0, "surge_max")


def _rows_sway(r, sym, add):
    """|v| = |c_n dy - c_e dx| / h <= f v_max; only if |v| <= max |c| can exceed it."""
    veh = r.world.vehicle
    if sym.c_max > r.margins.limit_fraction * veh.sway_max_mps:
        vmax = sym.p_frac[2] * veh.sway_max_mps
        add(((sym.cn * sym.dy - sym.ce * sym.dx) ** 2 - vmax ** 2 * sym.h2)
            / (sym.L2 * sym.V * sym.V), -np.inf, 0.0, "sway")


def _rows_pitch(r, sym, add):
    """|dz| <= tan(f theta_max) h per segment, squared and divided by L^2."""
    tan2 = ca.tan(sym.p_frac[0] * r.world.vehicle.pitch_max_rad) ** 2
    add((sym.dz ** 2 - tan2 * sym.h2) / sym.L2, -np.inf, 0.0, "pitch")


def _rows_yaw_rate(r, sym, add):
    """|wrap(dpsi) / tau_k| <= f psi_dot_max at interior samples, tau_k the mean of the two
    segments' times (the evaluator's yaw rate)."""
    dx, dy, dt = sym.dx, sym.dy, sym.dt
    cross = dx[:-1] * dy[1:] - dy[:-1] * dx[1:]
    dot = dx[:-1] * dx[1:] + dy[:-1] * dy[1:]
    r_max = sym.p_frac[1] * r.world.vehicle.yaw_rate_max_rad_s
    add(ca.atan2(cross, dot) / (r_max * 0.5 * (dt[:-1] + dt[1:])), -1.0, 1.0, "yaw_rate")


def _rows_land(r, sym, add):
    """clearance(X_k) >= d_safe + margin where switched on (off: the constant 1)."""
    clr = clearance_function(r.world.grid).map(r.n_samples)(sym.X[:, :2].T).T
    if sym.slack is not None:  # a window's rows are elastic (see Refiner.build)
        clr = clr + r.scale_m * sym.slack
    add(sym.p_lon * (clr - sym.p_land) / r.scale_m + (1 - sym.p_lon), 0.0, np.inf, "land")


def _rows_obstacle(r, sym, add):
    """|X_k - centre_j(t_k)| >= R_j(t_k) + margin at the time of passage, j chosen per row
    (the nearest obstacles), each row switched on where it can bind."""
    if not r.n_layers:
        return
    fo = obstacle_functions(r.world.obstacles).map(r.n_samples)
    X = sym.X
    for layer in range(r.n_layers):
        xyr = fo(sym.p_oj[:, layer].T, sym.t.T).T  # (S, 3)
        rr = xyr[:, 2] + sym.p_obs[:, layer]
        dist2 = (X[:, 0] - xyr[:, 0]) ** 2 + (X[:, 1] - xyr[:, 1]) ** 2
        on = sym.p_oon[:, layer]
        add(on * (dist2 / rr ** 2 - 1) + (1 - on), 0.0, np.inf, "obstacle")


def _rows_current(r, sym, add):
    """Flyable: ground speed s >= a floor where the current can reach the vehicle's speed
    (V^2 - |c x e|^2 > 0 is kept by the surge floor)."""
    if sym.c_max >= sym.V:
        add(sym.s / sym.V - r.margins.flyable_fraction, 0.0, np.inf, "ground_speed")


ROWS = {"depth": _rows_depth, "surge": _rows_surge, "sway": _rows_sway,
        "pitch": _rows_pitch, "yaw_rate": _rows_yaw_rate, "land": _rows_land,
        "obstacle": _rows_obstacle, "current": _rows_current}
"""The program's rows for each constraint of the table (engine.constraints), by name."""

C.check_covers("refine.nlp", ROWS)


class Refiner:
    """The refinement program for one world, built once, solved for many paths.

    Args:
        world: engine.world.World (chart, current, obstacles, vehicle).
        n_ctrl: control points of the program, start and goal included (None: chosen at
            the first solve by :func:`default_n_ctrl` from DE's polygon).
        n_samples: samples of the program's path (None: chosen at the first solve from
            DE's path length, about one per safety distance, see
            :func:`program_n_samples`). Later paths of other lengths keep it.
        order: B-spline order K (4 = cubic), as the search's.
        obstacle_layers: obstacle rows per sample (None: min(n_obs, 2)); each row watches
            one obstacle, picked per solve (the nearest ones).
        fine_factor: the verification sampling has fine_factor x (n_samples - 1) + 1
            samples.
        max_rounds: solves per path at most (the first plus tightening rounds).
        margins: see :class:`RefineMargins`.
        ipopt_options: extra Ipopt options ("max_iter", "tol", ...), over the defaults
            of :meth:`default_ipopt_options`.
        basis_band: (n_samples, n_ctrl) bool, or None: the entries of the basis
            (samples x control points) that may be nonzero. The program's spline rows
            then hold only those (a window's basis is banded: each sample is on at most
            ``order`` control points; a dense basis parameter puts every free point in
            every spline row of the Jacobian and of Ipopt's KKT system). A basis with a
            nonzero outside the band cannot be solved in it (:meth:`fits_basis`). None:
            every entry.

    The program is built at the first :meth:`solve` (or by :meth:`build`), then re-solved
    through its parameters: start, goal, initial guess, limit fractions, margins and which
    land / obstacle rows are on and which obstacle each watches.

    Raises InputError for counts too small to make a program.
    """

    def __init__(self, world, n_ctrl: int | None = None, n_samples: int | None = None, *,
                 order: int = 4, obstacle_layers: int | None = None, fine_factor: int = 4,
                 max_rounds: int = 3, margins: RefineMargins | None = None,
                 ipopt_options: dict | None = None, fixed_ends: int = 1,
                 basis_band: np.ndarray | None = None):
        self.world = world
        self.basis_band = None if basis_band is None else np.asarray(basis_band, bool)
        if int(fixed_ends) < 1:
            raise InputError(f"fixed_ends must be >= 1, got {fixed_ends}")
        self.n_fixed = int(fixed_ends)
        self.order = int(order)
        self.n_ctrl = None if n_ctrl is None else int(n_ctrl)
        self.n_samples = None if n_samples is None else int(n_samples)
        if self.n_ctrl is not None and self.n_ctrl < 2 * self.n_fixed + 1:
            raise InputError(f"refinement needs n_ctrl >= {2 * self.n_fixed + 1} (one free "
                             f"point), got {n_ctrl}")
        if self.n_samples is not None and self.n_samples < 4:
            raise InputError(f"refinement needs n_samples >= 4, got {n_samples}")
        if int(fine_factor) < 1:
            raise InputError(f"fine_factor must be >= 1, got {fine_factor}")
        if int(max_rounds) < 1:
            raise InputError(f"max_rounds must be >= 1, got {max_rounds}")
        self.fine_factor = int(fine_factor)
        self.max_rounds = int(max_rounds)
        self.margins = margins or RefineMargins()
        self.ipopt_options = dict(self.default_ipopt_options())
        self.ipopt_options.update(ipopt_options or {})
        self.n_obstacles = _n_obstacles(world.obstacles)
        if obstacle_layers is None:
            obstacle_layers = min(self.n_obstacles, 2)
        self.n_layers = min(int(obstacle_layers), self.n_obstacles)
        # the variables' scale (m): control points move by sc z, samples by sc xi
        self.scale_m = max(float(world.grid.meters_per_pixel), 1.0) * 10.0
        self.build_time_s = 0.0
        self._program: _Program | None = None
        self._warm = None  # (x, lam_x, lam_g) of the last solve

    # --- settings ---------------------------------------------------------------------
    @staticmethod
    def default_ipopt_options() -> dict:
        """Quiet, fast Ipopt: no output, bounded iterations (never CPU or wall time:
        the same path gives the same result on a quiet or a busy machine), adaptive mu,
        warm start from the given point and multipliers (tools/bench_refine.py)."""
        return {
            "print_level": 0, "sb": "yes", "max_iter": 200,
            "tol": 1e-6, "mu_strategy": "adaptive", "hessian_approximation": "exact",
            # the adaptive barrier parameter from Mehrotra's probing step (one more
            # back-solve of the iteration's factorisation), not from minimising the
            # quality function (Ipopt's default oracle: a search over mu): fewer
            # iterations on these programs, at the same travel time to 1e-4 (from DE's
            # path: Stockholm 631 -> 522, Casco 239 -> 235, Portland 94 -> 77;
            # docs/performance.md)
            "mu_oracle": "probing",
            # start from the given point (DE's path, or the previous round's solution with
            # its multipliers) instead of Ipopt's own: halves the iterations here
            "warm_start_init_point": "yes",
            # the clearance and current tables are piecewise bilinear: the gradient jumps
            # at cell edges, so near the optimum the iterates hop between cells, the dual
            # infeasibility stalls near 1e-2 and the current rows near 1e-3, long after
            # the path has stopped improving. Stop once the travel time changes by < 1e-4
            # (relative) over 3 iterations with every row within 1e-3 (scaled: 0.1 m of
            # sample position or clearance, 3 mm/s of current); the evaluator then
            # judges the path on the fine sampling, with the margins to spare. (2
            # iterations, not 3, took 10 % fewer iterations from DE's paths, but from
            # Stockholm's fitted route a window then repaired 3.7 m of land with a 0.001
            # rad/s yaw-rate excess, was refused, and DE's path was kept.)
            "acceptable_tol": 1e-2, "acceptable_iter": 3,
            "acceptable_constr_viol_tol": 1e-3, "acceptable_compl_inf_tol": 1e-3,
            "acceptable_obj_change_tol": 1e-4,
        }

    def _current(self):
        """The world's current field (still water where the world has none)."""
        if self.world.current is None:
            from engine.current import CurrentField

            return CurrentField.zeros(self.world.grid)
        return self.world.current

    @property
    def _n_fixed_samples(self) -> int:
        """Samples at each end that no free control point moves: the start and goal of a
        whole path; a window's two samples beyond its free points' support
        (refine.windowed). Their land and obstacle rows stay off: the rest of the path is
        not this program's to repair."""
        return 1 if self.n_fixed == 1 else 2

    @property
    def n_fine(self) -> int:
        return self.fine_factor * (self.n_samples - 1) + 1

    @property
    def n_constraints(self) -> int:
        """Rows of the program (equalities of the lifted samples and times included)."""
        return 0 if self._program is None else int(self._program.lbg.size)

    @property
    def n_variables(self) -> int:
        return 0 if self._program is None else int(self._program.n_x)

    @property
    def constraint_names(self) -> tuple:
        """The name of every row of the program, in order."""
        return () if self._program is None else self._program.names

    # --- the program ------------------------------------------------------------------
    def build(self, n_ctrl: int, n_samples: int) -> None:
        """Build the nonlinear program and its Ipopt solver (once).

        Decision variables: the free control points z and, lifted, the samples X, their
        times t and the current c at the segment midpoints, tied by equality rows
        X = B ctrl, c_k = current(midpoint_k, t_k) and t_{k+1} = t_k + L_k / s_k. Lifting
        keeps every other row local to one or two samples, so derivatives stay sparse and
        cheap (with X, t and c eliminated the Hessian is dense and costs ~10x more). Then
        the rows of every hard constraint of the table (:data:`ROWS`). The Hessian of the
        Lagrangian is assembled block by block (:func:`_blockwise_hessian`).
        """
        if self._program is not None:
            return
        t_build = time.perf_counter()
        self.n_ctrl, self.n_samples = int(n_ctrl), int(n_samples)
        n, S = self.n_ctrl, self.n_samples
        h, nL = self.n_fixed, self.n_layers
        n_free = n - 2 * h
        V = float(self.world.vehicle.speed_mps)
        current = self._current()
        sc = self.scale_m

        # ---- parameters ----
        sym = _Sym()
        p_start = ca.SX.sym("start", h, 3)  # the fixed control points at the start
        p_goal = ca.SX.sym("goal", h, 3)  # and at the goal (h = fixed_ends)
        p_off = ca.SX.sym("offset", n_free, 3)  # initial guess of the free points
        p_Xref = ca.SX.sym("Xref", S, 3)  # initial guess of the samples
        band = self.basis_band
        if band is None:
            p_B = ca.SX.sym("B", S, n)  # basis at the samples' spline parameters
            B_sym = p_B
        else:
            if band.shape != (S, n):
                raise InputError(f"basis_band must be ({S}, {n}), got {band.shape}")
            # only the band's entries: the parameter is their values, column by column
            # (CasADi's order of a sparse matrix's nonzeros)
            rows, cols = np.nonzero(band)
            pattern = ca.Sparsity.triplet(S, n, rows.tolist(), cols.tolist())
            p_B = ca.SX.sym("B", pattern.nnz())
            B_sym = ca.SX(pattern, p_B)
        p_T0 = ca.SX.sym("T0")  # time scale: the initial guess's travel time
        p_ds = ca.SX.sym("ds")  # the initial guess's sample spacing (m)
        sym.p_frac = ca.SX.sym("frac", 3)  # fraction of the pitch, yaw-rate, sway limits
        sym.p_land = ca.SX.sym("land_min", S)  # clearance required where a row is on (m)
        sym.p_lon = ca.SX.sym("land_on", S)  # 1: land row of sample k on, 0: off
        sym.p_obs = ca.SX.sym("obs_margin", S, max(nL, 1))  # extra distance per row (m)
        sym.p_oj = ca.SX.sym("obs_j", S, max(nL, 1))  # obstacle watched by each row
        sym.p_oon = ca.SX.sym("obs_on", S, max(nL, 1))
        p_t0 = ca.SX.sym("t0")  # time at the first sample (s): 0, or a window's entry
        params = [p_start, p_goal, p_off, p_Xref, p_B, p_T0, p_ds, sym.p_frac, sym.p_land,
                  sym.p_lon, sym.p_obs, sym.p_oj, sym.p_oon, p_t0]

        # ---- decision variables: free control points, samples, times (all scaled) ----
        z = ca.SX.sym("z", n_free, 3)  # free = offset + sc z
        xi = ca.SX.sym("xi", S, 3)  # X = Xref + sc xi
        tau = ca.SX.sym("tau", S)  # t = T0 tau
        gam = ca.SX.sym("gamma", S - 1, 2)  # current at the midpoints, c = V gamma
        ctrl = ca.vertcat(p_start, p_off + sc * z, p_goal)  # (n, 3)
        X = p_Xref + sc * xi
        t = p_t0 + p_T0 * tau

        # ---- segments: length, direction, current at the midpoint, ground speed ----
        d = X[1:, :] - X[:-1, :]
        sym.X, sym.t, sym.V, sym.c_max = X, t, V, float(current.max_speed)
        sym.dx, sym.dy, sym.dz = d[:, 0], d[:, 1], d[:, 2]
        sym.h2 = sym.dx ** 2 + sym.dy ** 2
        sym.L2 = sym.h2 + sym.dz ** 2 + 1e-9
        L = ca.sqrt(sym.L2)
        mid = 0.5 * (X[1:, :] + X[:-1, :])  # (S-1, 3)
        sym.cn, sym.ce = V * gam[:, 0], V * gam[:, 1]
        c_dot_e = (sym.cn * sym.dx + sym.ce * sym.dy) / L
        sym.u2 = V * V - (sym.cn ** 2 + sym.ce ** 2 - c_dot_e ** 2)  # surge^2 = V^2 - |c x e|^2
        sym.s = c_dot_e + ca.sqrt(ca.fmax(sym.u2, 1e-6 * V * V))  # ground speed along e
        sym.dt = t[1:] - t[:-1]
        tau_ref = p_T0 / (S - 1)

        # ---- objective: travel time T = t_{S-1} (Eq. 11) ----
        objective = tau[-1]
        # a window (fixed_ends > 1) has elastic land rows: clearance + slack >= required,
        # slack >= 0 costing LAND_SLACK_WEIGHT x T0 per scale_m: a window whose samples
        # cannot all be cleared (its neighbour's part of a repair) still converges, and
        # the evaluator judges what it found
        sym.slack = ca.SX.sym("slack", S) if self.n_fixed > 1 else None
        if sym.slack is not None:
            objective = objective + LAND_SLACK_WEIGHT * ca.sum1(sym.slack)

        g, lbg, ubg, names = [], [], [], []

        def add(expr, lo, hi, name):
            g.append(expr)
            m = expr.shape[0]
            lbg.append(np.full(m, lo))
            ubg.append(np.full(m, hi))
            names.extend([name] * m)

        # ---- dynamics of the lifting: samples on the spline, times from the kinematics ----
        add(ca.vec(X - ca.mtimes(B_sym, ctrl)) / sc, 0.0, 0.0, "spline")
        # the current at each midpoint, at the time its segment starts
        cur = current_function(current).map(S - 1)(mid[:, :2].T, mid[:, 2].T, t[:-1].T).T
        add(ca.vec(V * gam - cur) / V, 0.0, 0.0, "current_at_mid")
        add((sym.dt * sym.s - L) / (V * tau_ref), 0.0, 0.0, "time")  # dt_k = L_k / s_k
        # no cusp: a segment keeps >= min_spacing_fraction of its initial length (the
        # samples start equally spaced; where the spline's speed collapses, it can turn
        # on the spot between two samples, which the yaw rows would not see)
        add(sym.L2 / p_ds ** 2, self.margins.min_spacing_fraction ** 2, np.inf, "spacing")
        if self.n_fixed > 1:
            # a window: no edge of the control polygon turns back against the initial
            # guess's, (P_i+1 - P_i) . d0_i >= POLYGON_FRACTION |d0_i|^2 horizontally. The
            # spline's tangent on a span is a positive combination of K - 1 such edges, so
            # it cannot reverse and loop between two samples (where the yaw rows do not
            # look); with these windows pulling at land through their slack it otherwise
            # does
            p_d0 = ca.SX.sym("d0", n - 1, 2)
            params.append(p_d0)
            edge = ctrl[1:, :2] - ctrl[:-1, :2]
            d0n2 = p_d0[:, 0] ** 2 + p_d0[:, 1] ** 2
            add((edge[:, 0] * p_d0[:, 0] + edge[:, 1] * p_d0[:, 1] - POLYGON_FRACTION * d0n2)
                / (sc * sc), 0.0, np.inf, "polygon")

        # ---- the constraint table's hard rows ----
        for row in C.CONSTRAINTS:
            if row.hard:
                ROWS[row.name](self, sym, add)

        # ---- solver ----
        x = ca.vertcat(ca.vec(z), ca.vec(xi), tau, ca.vec(gam))
        if sym.slack is not None:
            x = ca.vertcat(x, sym.slack)
        pv = ca.vertcat(*[ca.vec(q) for q in params])
        nlp = {"x": x, "p": pv, "f": objective, "g": ca.vertcat(*g)}
        opts = {"ipopt": dict(self.ipopt_options), "print_time": False,
                "error_on_fail": False,
                "hess_lag": _blockwise_hessian(x, pv, objective, g)}
        self._program = _Program(
            solver=ca.nlpsol("refine", "ipopt", nlp, opts), lbg=np.concatenate(lbg),
            ubg=np.concatenate(ubg), names=tuple(names),
            param_shapes=[q.shape for q in params],
            ctrl_fn=ca.Function("ctrl", [x, nlp["p"]], [ctrl]), n_x=int(x.shape[0]))
        self.build_time_s = time.perf_counter() - t_build

    @property
    def _solver(self):
        return None if self._program is None else self._program.solver

    def fits_basis(self, B: np.ndarray) -> bool:
        """Whether basis ``B`` (n_samples, n_ctrl) has no nonzero outside the band."""
        return self.basis_band is None or not np.any(np.asarray(B)[~self.basis_band])

    def _basis_values(self, B: np.ndarray) -> np.ndarray:
        """The basis parameter's values: ``B`` itself, or its band's entries in column
        order. Raises ValueError for a basis outside the band (the caller picks the
        program by :meth:`fits_basis`)."""
        if self.basis_band is None:
            return B
        if not self.fits_basis(B):
            raise ValueError("the basis has nonzeros outside this program's band")
        return np.asarray(B, dtype=float).T[self.basis_band.T]

    def _pack(self, *values) -> np.ndarray:
        out = []
        for v, shape in zip(values, self._program.param_shapes):
            a = np.asarray(v, dtype=float)
            if a.ndim == 1 and shape[1] == 1:
                a = a[:, None]  # a vector parameter is an (m, 1) column
            a = np.broadcast_to(a, shape)
            out.append(np.asarray(a).ravel(order="F"))
        return np.concatenate(out)

    # --- which land / obstacle rows are on ----------------------------------------------
    def _coarse_min(self, per_fine: np.ndarray) -> np.ndarray:
        """Per program sample k, the minimum of a per-fine-sample array over the fine
        samples nearer to k than to any other program sample. (n_fine, ...) -> (S, ...)."""
        f = self.fine_factor
        k_of = np.rint(np.arange(self.n_fine) / f).astype(int)
        out = np.full((self.n_samples,) + per_fine.shape[1:], np.inf)
        np.minimum.at(out, k_of, per_fine)
        return out

    def _land_rows(self, paths: list) -> np.ndarray:
        """(S,) 1.0 where a land row is on: samples near land on any path so far."""
        grid, d_safe = self.world.grid, self.world.vehicle.safety_distance_m
        clr = np.min([grid.clearance_at(p[:, :2]) for p in paths], axis=0)
        on = self._coarse_min(clr) < d_safe + self.margins.select_m
        k = self._n_fixed_samples
        on[:k] = on[-k:] = False  # start and goal (a window's first and last two) are fixed
        return on.astype(float)

    def _obstacle_rows(self, paths: list, times: list):
        """(S, layers) obstacle index and on flag: the nearest obstacles of each sample."""
        S, nL = self.n_samples, max(self.n_layers, 1)
        oj, oon = np.zeros((S, nL)), np.zeros((S, nL))
        if not self.n_layers:
            return oj, oon
        tracks = self.world.obstacles
        gaps = []
        for p, tt in zip(paths, times):
            center, radius = tracks.at(np.asarray(tt))  # (N, n_obs, 2), (N, n_obs)
            gaps.append(np.hypot(p[:, None, 0] - center[..., 0],
                                 p[:, None, 1] - center[..., 1]) - radius)
        gap = self._coarse_min(np.min(gaps, axis=0))  # (S, n_obs)
        nearest = np.argsort(gap, axis=1, kind="stable")[:, :nL]
        near_gap = np.take_along_axis(gap, nearest, axis=1)
        oj[:, : self.n_layers] = nearest[:, : self.n_layers]
        oon[:, : self.n_layers] = near_gap[:, : self.n_layers] < self.margins.select_m
        k = self._n_fixed_samples
        oon[:k] = oon[-k:] = 0.0
        return oj, oon

    # --- solving ----------------------------------------------------------------------
    def _bounds(self, offset: np.ndarray):
        """Variable bounds: control points on the chart, within the depth limits (convex
        hull: then every sample is too) and within trust_m of DE's (the refinement
        smooths DE's route, it does not look for another); samples free; t_0 = 0 and the
        later times free: the time rows (dt_k s_k = L_k, s_k > 0) keep them increasing.
        A lower bound tau_k >= 0 there made the program fail at Ipopt's first iterate
        where a window's first samples are a few metres apart: their tau (0.003-0.01)
        lie inside Ipopt's bound_push (0.01) of the bound, the push made three of them
        equal, and the yaw-rate row divided by a zero time (Invalid_Number_Detected;
        Stockholm's front-door window 169)."""
        veh = self.world.vehicle
        xm, ym = self.world.grid.extent_m
        trust = self.margins.trust_m
        lo = np.maximum(np.array([0.0, 0.0, veh.depth_min_m]), offset - trust)
        hi = np.minimum(np.array([xm, ym, veh.depth_max_m]), offset + trust)
        hi = np.maximum(hi, lo)  # a guess far outside the box: pinned to its edge
        S = self.n_samples
        lbx = np.concatenate([((lo - offset) / self.scale_m).ravel(order="F"),
                              np.full(3 * S, -np.inf), [0.0], np.full(S - 1, -np.inf),
                              np.full(2 * (S - 1), -np.inf), np.zeros(self._n_slack)])
        ubx = np.concatenate([((hi - offset) / self.scale_m).ravel(order="F"),
                              np.full(3 * S, np.inf), [0.0], np.full(S - 1, np.inf),
                              np.full(2 * (S - 1), np.inf), np.full(self._n_slack, np.inf)])
        return lbx, ubx

    @property
    def _n_slack(self) -> int:
        """Slack variables of the elastic land rows: one per sample in a window's
        program, none in the whole-path program."""
        return self.n_samples if self.n_fixed > 1 else 0

    def fine_parameters(self, u: np.ndarray) -> np.ndarray:
        """The verification sampling: each interval of the program's parameters ``u``
        split into fine_factor equal parts, (n_fine,)."""
        return np.interp(np.arange(self.n_fine) / self.fine_factor,
                         np.arange(self.n_samples), u)

    def samples(self, ctrl, u) -> np.ndarray:
        """Points of a control polygon's spline at parameters ``u``: (len(u), 3)."""
        ctrl = np.asarray(ctrl, dtype=float)
        return basis_at(u, ctrl.shape[0], self.order) @ ctrl

    def _setup(self, ctrl_de: np.ndarray) -> None:
        """Build the program for DE's polygon if not built: the control points
        (:func:`default_n_ctrl`) and samples (:func:`program_n_samples` of its length)
        not given at construction are chosen from it."""
        if self._program is not None:
            return
        n_ctrl = self.n_ctrl or default_n_ctrl(ctrl_de.shape[0], self.order)
        n_samples = self.n_samples
        if n_samples is None:
            xyz = clamped_basis(ctrl_de.shape[0], 200, self.order) @ ctrl_de
            length = float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())
            n_samples = program_n_samples(length, self.world.vehicle.safety_distance_m)
        self.build(n_ctrl, n_samples)

    def solve(self, ctrl, *, warm_start: bool = False) -> RefineResult:
        """Refine DE's path given by its control polygon ``ctrl`` (n_de, 3), start and goal
        included (any n_de: it is refitted to the program's n_ctrl).

        ``warm_start`` passes the previous solve's multipliers to the first round (for a
        re-solve of nearly the same path); otherwise the first round starts with zero
        multipliers, and every later round with the previous round's.

        Raises InputError for a malformed polygon; everything else (Ipopt failing, a
        slower or infeasible result) returns DE's path with ``success=False`` and why.
        """
        if self.n_fixed != 1:
            raise InputError("Refiner.solve refines a whole path (fixed_ends=1); a program "
                             "with more fixed ends is a window's (refine.windowed)")
        ctrl_de = _check_ctrl(ctrl)
        self._setup(ctrl_de)
        with serial_linear_algebra():
            return self._solve(ctrl_de, warm_start)

    def _solve(self, ctrl_de: np.ndarray, warm_start: bool) -> RefineResult:
        de = self._judge_de(ctrl_de)
        guess = self._initial_guess(ctrl_de, de.u)
        state = self._first_round_state(guess, de, warm_start)
        for state.rounds in range(1, self.max_rounds + 1):
            x, p, lon, oon, oj = self._solve_round(guess, state)
            if state.status not in _IPOPT_SUCCESS:
                break
            bad = self._judge_round(x, p, de, state)
            if not bad:
                break
            self._tighten(bad, lon, oj, oon, state)
            state.x0 = x
        return self._verdict(ctrl_de, de, state)

    # --- the stages of a solve -------------------------------------------------------
    def _judge_de(self, ctrl_de: np.ndarray) -> _Path:
        """DE's path on the verification sampling: its samples at equal arc length, the
        fine sampling between them, and the evaluator's judgement."""
        u = arc_length_parameters(ctrl_de, self.n_samples, self.order)
        u_fine = self.fine_parameters(u)
        xyz = self.samples(ctrl_de, u_fine)
        ev = _evaluate(self.world, xyz)
        return _Path(u, u_fine, xyz, ev, _violations(ev), float(ev.time_s))

    def _initial_guess(self, ctrl_de: np.ndarray, u: np.ndarray) -> _Guess:
        """DE's spline on the program's control points and samples, and the variables'
        start and bounds."""
        veh = self.world.vehicle
        init = refit_ctrl(ctrl_de, self.n_ctrl, self.order)
        B = basis_at(u, self.n_ctrl, self.order)
        Xref = B @ init
        t_ref = np.asarray(_evaluate(self.world, Xref).t, dtype=float)
        T0 = max(float(t_ref[-1]), 1e-3)
        ds = max(float(np.linalg.norm(np.diff(Xref, axis=0), axis=1).mean()), 1e-3)
        offset = init[1:-1]
        lbx, ubx = self._bounds(offset)
        c_ref = self._current().sample(0.5 * (Xref[1:, :2] + Xref[:-1, :2]))
        x0 = np.concatenate([np.zeros(offset.size + 3 * self.n_samples), t_ref / T0,
                             (c_ref / veh.speed_mps).ravel(order="F")])
        return _Guess(init[0], init[-1], offset, B, Xref, T0, ds, np.clip(x0, lbx, ubx),
                      lbx, ubx)

    def _first_round_state(self, guess: _Guess, de: _Path, warm_start: bool) -> _Rounds:
        """The fractions and margins of the first round. Between two samples a chord of
        length ds bulges up to ds^2 / (8 r) into a circle of radius r it clears at both
        ends: an obstacle (r = its smallest radius), or land round a point (the clearance
        contour d_safe has r = d_safe)."""
        d_safe = self.world.vehicle.safety_distance_m
        land_min = d_safe + self.margins.land_m + guess.ds ** 2 / (8.0 * max(d_safe, 1.0))
        state = _Rounds(frac=np.full(3, self.margins.limit_fraction), land_min=land_min,
                        obs_margin=self.margins.obstacle_m, paths=[de.xyz],
                        times=[de.evaluation.t], x0=guess.x0)
        if warm_start and self._warm is not None:
            state.lam_x, state.lam_g = self._warm[1], self._warm[2]
        return state

    def _solve_round(self, guess: _Guess, state: _Rounds):
        """One Ipopt solve with the rows chosen on the paths so far; updates the state's
        tally and multipliers. Returns (x, p, land rows on, obstacle rows on, watched)."""
        lon = self._land_rows(state.paths)
        oj, oon = self._obstacle_rows(state.paths, state.times)
        land_min = state.land_min
        if guess.row_mask is not None:  # a window: where its points barely move a sample,
            # its land row asks only that the sample gets no nearer to land, and its
            # obstacle rows are off (refine.windowed)
            land_min = np.where(guess.row_mask > 0, land_min,
                                np.minimum(land_min, guess.land_cap))
            oon = oon * guess.row_mask[:, None]
        state.n_on = (int(lon.sum()), int(oon.sum()))
        r_min = (np.maximum(np.asarray(self.world.obstacles.radius).min(axis=1), 1.0)
                 if self.n_layers else np.ones(1))
        row_margin = state.obs_margin + guess.ds ** 2 / (8.0 * r_min[oj.astype(int)])
        p = self._pack(guess.start, guess.goal, guess.offset, guess.Xref,
                       self._basis_values(guess.B), guess.T0,
                       guess.ds, state.frac, land_min, lon, row_margin, oj, oon,
                       guess.t0, *([] if guess.d0 is None else [guess.d0]))
        prog = self._program
        ubx = guess.ubx
        if self._n_slack:
            # a land row that is off is the constant 1 whatever its slack: the slack only
            # costs, so it is 0 at the optimum; fixed there, Ipopt takes it out of the
            # program (fixed_variable_treatment make_parameter)
            ubx = ubx.copy()
            ubx[-self._n_slack:][lon == 0] = 0.0
        args = {"x0": np.minimum(state.x0, ubx), "p": p, "lbx": guess.lbx, "ubx": ubx,
                "lbg": prog.lbg, "ubg": prog.ubg}
        if state.lam_x is not None:
            args["lam_x0"], args["lam_g0"] = state.lam_x, state.lam_g
        t0 = time.perf_counter()
        sol = prog.solver(**args)
        elapsed = time.perf_counter() - t0
        st = prog.solver.stats()
        state.solve_time_s += elapsed
        state.status = str(st.get("return_status", "unknown"))
        state.iterations += int(st.get("iter_count", 0))
        x = np.asarray(sol["x"]).ravel()
        state.lam_x = np.asarray(sol["lam_x"]).ravel()
        state.lam_g = np.asarray(sol["lam_g"]).ravel()
        self._warm = (x, state.lam_x, state.lam_g)
        state.log.append({"round": state.rounds, "status": state.status,
                          "iterations": int(st.get("iter_count", 0)),
                          "solve_time_s": elapsed, "objective": float(sol["f"]),
                          "program_time_s": float(sol["f"]) * guess.T0,
                          "land_rows": state.n_on[0], "obstacle_rows": state.n_on[1],
                          "limit_fraction": state.frac.tolist(),
                          "land_min_m": state.land_min,
                          "obstacle_margin_m": state.obs_margin})
        return x, p, lon, oon, oj

    def _judge_round(self, x, p, de: _Path, state: _Rounds) -> dict:
        """The round's path on the fine sampling, kept in the state: the hard
        constraints it violates (name -> largest excess), {} if none."""
        state.ctrl = np.asarray(self._program.ctrl_fn(x, p))
        state.xyz = self.samples(state.ctrl, de.u_fine)
        state.evaluation = _evaluate(self.world, state.xyz)
        viol = _violations(state.evaluation)
        bad = {k: viol.get(k, 0.0) for k in HARD_CONSTRAINTS
               if viol.get(k, 0.0) > FEASIBILITY_TOL}
        state.log[-1].update(time_s=float(state.evaluation.time_s), violated=dict(bad))
        return bad

    def _tighten(self, bad: dict, lon, oj, oon, state: _Rounds) -> None:
        """Tighten what the fine sampling caught, for the next round: a violated limit's
        fraction, and a land or obstacle margin only for violations between samples
        whose rows were on (elsewhere the next round's rows, chosen on this path too,
        switch on)."""
        veh = self.world.vehicle
        step = self.margins.tighten_fraction
        limits = (veh.pitch_max_rad, veh.yaw_rate_max_rad_s, veh.sway_max_mps)
        for k, name in enumerate(("pitch", "yaw_rate", "sway")):
            if name in bad:  # scale by limit / (what the fine sampling saw), and more
                ratio = limits[k] / (limits[k] + bad[name])
                state.frac[k] = max(min(state.frac[k] * ratio, state.frac[k] - step), 0.5)
        ev = state.evaluation
        k_of = np.rint(np.arange(self.n_fine) / self.fine_factor).astype(int)
        ex = np.asarray(ev.excess["land"]) * (lon[k_of] > 0)
        if ex.max(initial=0.0) > FEASIBILITY_TOL:
            state.land_min += float(ex.max()) + self.margins.tighten_m
        if self.n_layers and "obstacle" in bad:
            oex = np.asarray(ev.obstacle_excess)  # (n_fine, n_obs)
            watched = np.zeros_like(oex, dtype=bool)
            for layer in range(self.n_layers):
                on_k = oon[k_of, layer] > 0
                watched[np.nonzero(on_k)[0], oj[k_of, layer].astype(int)[on_k]] = True
            wex = oex * watched
            if wex.max(initial=0.0) > FEASIBILITY_TOL:
                state.obs_margin += float(wex.max()) + self.margins.tighten_m
        state.paths.append(state.xyz)
        state.times.append(np.asarray(ev.t) + state.t0)

    def _verdict(self, ctrl_de: np.ndarray, de: _Path, state: _Rounds) -> RefineResult:
        """The refined path if Ipopt converged and it is feasible and (when DE's was
        feasible) no slower; else DE's path, with the reason."""
        common = dict(status=state.status, iterations=state.iterations,
                      solve_time_s=state.solve_time_s, time_before_s=de.time_s,
                      max_violation_before=de.violations, rounds=state.rounds,
                      n_constraints=self.n_constraints, n_rows_on=state.n_on,
                      evaluation_before=de.evaluation, rounds_log=state.log, u=de.u)

        def keep_de(why: str, T_after=float("nan"), viol_after=None, ev_after=None):
            return RefineResult(ctrl=ctrl_de.copy(), xyz=de.xyz, success=False,
                                time_after_s=T_after, max_violation_after=viol_after or {},
                                message=why, evaluation_after=ev_after, **common)

        if state.status not in _IPOPT_SUCCESS:
            return keep_de(f"Ipopt did not converge ({state.status}) in round "
                           f"{state.rounds}; DE's path kept")
        ev = state.evaluation
        viol_new = _violations(ev)
        T_new = float(ev.time_s)
        name, worst = _worst(viol_new)
        if worst > FEASIBILITY_TOL:
            return keep_de(f"refined path violates {name} by {worst:.3g} on the fine "
                           f"sampling after {state.rounds} round(s); DE's path kept",
                           T_new, viol_new, ev)
        if de.feasible and T_new > de.time_s * (1.0 + TIME_TOL_REL):
            return keep_de(f"refined path is slower ({T_new:.3f} s > DE's {de.time_s:.3f} "
                           "s); DE's path kept", T_new, viol_new, ev)
        if de.feasible:
            msg = f"refined: travel time {de.time_s:.3f} s -> {T_new:.3f} s, no violation"
        else:
            dname, dworst = _worst(de.violations)
            msg = (f"refined: repaired DE's path (it violated {dname} by {dworst:.3g}); "
                   f"travel time {de.time_s:.3f} s -> {T_new:.3f} s")
        return RefineResult(ctrl=state.ctrl, xyz=state.xyz, success=True, time_after_s=T_new,
                            max_violation_after=viol_new, message=msg,
                            evaluation_after=ev, **common)


def refine_path(world, ctrl, *, n_ctrl: int | None = None, n_samples: int | None = None,
                order: int = 4, ipopt_options: dict | None = None, **refiner_kwargs
                ) -> RefineResult:
    """Refine one path: build a :class:`Refiner` for ``world`` and solve it once.

    Args:
        world: engine.world.World.
        ctrl: DE's control polygon (n_de, 3), start and goal included.
        n_ctrl, n_samples, order, ipopt_options, refiner_kwargs: see :class:`Refiner`.

    For several paths in one world, build one :class:`Refiner` and call ``solve`` on each
    (the program is then built once).
    """
    refiner = Refiner(world, n_ctrl, n_samples, order=order, ipopt_options=ipopt_options,
                      **refiner_kwargs)
    return refiner.solve(ctrl)
