"""The paper's Differential Evolution (Section 3), objective kept outside (ask / tell).

One generation:

* mutation (Eq. 7 with Eq. 8's donor): three distinct members r1, r2, r3, all different
  from i, are drawn; the donor is their random convex combination
  ``sum_j (lambda_j / sum lambda) x_rj`` with ``lambda_j ~ U[0, 1]`` (Eq. 8), and the
  mutant is ``donor + F (x_r1 - x_r2)`` (Eq. 7, the donor in place of x_r3). F is drawn
  ``~ U[F_low, F_high]`` afresh for every member in every generation (the paper gives only
  the bounds, 0.2 and 0.8, and calls F random; per member is the "dither" reading).
* binomial crossover (Eq. 9): component j comes from the mutant if ``rand_j <= CR`` or
  ``j == k``; k is one forced index drawn per member (the usual reading of "a random index
  chosen once", which guarantees every trial differs from its parent in one component).
* bounds: a component outside [low, high] is reflected back about the bound it crossed;
  one still outside (a reflection longer than the box) is re-drawn uniformly inside.
* selection (Eq. 10): the trial replaces its parent when ``f(trial) <= f(parent)``
  (greedy, ties go to the trial).

The optimizer never calls the objective: ``ask()`` returns the population to evaluate
(the initial population first, then each generation's trials) and ``tell(cost, penalty)``
takes their costs. :func:`minimize_de` is the loop around it for a batched callable.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from maps.errors import InputError


@dataclass(frozen=True)
class DEParams:
    """Frozen DE parameters (paper Section 4 defaults)."""

    population: int = 100  # nPop, >= 4 (r1, r2, r3, i distinct)
    F_low: float = 0.2  # F ~ U[F_low, F_high], 0 <= F_low <= F_high
    F_high: float = 0.8
    CR: float = 0.2  # crossover rate, [0, 1]

    def __post_init__(self):
        if int(self.population) != self.population or self.population < 4:
            raise InputError(f"DE population must be an integer >= 4, got {self.population}")
        if not (0.0 <= self.F_low <= self.F_high) or not np.isfinite(self.F_high):
            raise InputError(f"DE F range must satisfy 0 <= F_low <= F_high, got "
                             f"({self.F_low}, {self.F_high})")
        if not (0.0 <= self.CR <= 1.0):
            raise InputError(f"DE crossover rate CR must be in [0, 1], got {self.CR}")


@dataclass(frozen=True)
class DEResult:
    """Outcome of a DE run.

    Attributes:
        x: (D,) best member. fun: its cost. penalty: its penalty (0 when none was told).
        nit: generations of selection run. nfev: objective evaluations (members evaluated).
        success: True when the run finished and the best cost is finite.
        message: why it stopped.
        history_best_cost: (nit + 1,) best cost after the initial population and after
            every generation (paper Fig. 5). history_best_penalty: the best member's penalty.
        history_median_cost, history_median_penalty: (nit + 1,) the population's median
            cost and median penalty at the same points (how the whole population converges
            and sheds its violations).
        population: (P, D) final population; population_cost: (P,) its costs.
    """

    x: np.ndarray
    fun: float
    penalty: float
    nit: int
    nfev: int
    success: bool
    message: str
    history_best_cost: np.ndarray
    history_best_penalty: np.ndarray
    population: np.ndarray = field(repr=False)
    population_cost: np.ndarray = field(repr=False)
    history_median_cost: np.ndarray = field(default=None, repr=False)
    history_median_penalty: np.ndarray = field(default=None, repr=False)


def _medians(rows) -> np.ndarray:
    """The median of each (P,) array of ``rows``: (len(rows),)."""
    if not rows:
        return np.zeros(0)
    return np.median(np.stack(rows), axis=1)


def _as_bounds(bounds) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(bounds, dtype=float)
    if b.ndim != 2 or b.shape[1] != 2 or b.shape[0] < 1:
        raise InputError(f"bounds must have shape (D, 2), got {b.shape}")
    if not np.all(np.isfinite(b)) or np.any(b[:, 0] > b[:, 1]):
        bad = int(np.nonzero(~np.isfinite(b).all(1) | (b[:, 0] > b[:, 1]))[0][0])
        raise InputError(f"bounds[{bad}] = {b[bad].tolist()} is not a finite (low <= high) pair")
    return b[:, 0].copy(), b[:, 1].copy()


def donor_vectors(X: np.ndarray, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Eq. 8: donor_i = sum_j (lam_ij / sum_j lam_ij) X[r_ij]; r, lam (P, 3) -> (P, D)."""
    w = lam / lam.sum(axis=1, keepdims=True)  # convex weights, rows sum to 1
    out = w[:, 0, None] * X[r[:, 0]]  # three products, not an einsum (faster at P = 100)
    for j in range(1, r.shape[1]):
        out += w[:, j, None] * X[r[:, j]]
    return out


def mutants(X: np.ndarray, r: np.ndarray, lam: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Eq. 7 with Eq. 8's donor: donor + F (X[r1] - X[r2]); F (P,) -> (P, D).

    The same operations as ``donor_vectors(X, r, lam) + F[:, None] * (X[r1] - X[r2])``
    (so the same numbers), with X[r1] and X[r2] gathered once.
    """
    w = lam / lam.sum(axis=1, keepdims=True)
    P, n = r.shape
    g = X.take(r.T.ravel(), axis=0).reshape(n, P, -1)  # g[j] = X[r[:, j]], one gather
    out = w[:, 0, None] * g[0]
    out += w[:, 1, None] * g[1]
    for j in range(2, n):
        out += w[:, j, None] * g[j]
    d = g[0] - g[1]
    d *= F[:, None]
    out += d
    return out


def binomial_crossover(parent: np.ndarray, mutant: np.ndarray, rand: np.ndarray,
                       CR: float, k: np.ndarray) -> np.ndarray:
    """Eq. 9: take the mutant's component where rand <= CR or at the forced index k (P,)."""
    take = rand <= CR
    take[np.arange(parent.shape[0]), k] = True  # j == k: at least one mutant component
    return np.where(take, mutant, parent)


def select(parent: np.ndarray, parent_cost: np.ndarray, trial: np.ndarray,
           trial_cost: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 10: keep the trial where f(trial) <= f(parent). Returns (X, cost, replaced)."""
    better = trial_cost <= parent_cost
    return (np.where(better[:, None], trial, parent),
            np.where(better, trial_cost, parent_cost), better)


def draw_distinct(rng: np.random.Generator, P: int) -> np.ndarray:
    """(P, 3) indices r1, r2, r3, pairwise distinct and different from their row i.

    Uniform over such triples, with no redraws: r_j = (i + a_j) mod P, the offsets a
    distinct in 1..P-1: a_1 uniform in 1..P-1, a_2 in 1..P-2 moved up past a_1, a_3 in
    1..P-3 moved up past the smaller then the larger of the two.
    """
    if P < 4:
        raise InputError(f"DE needs a population of at least 4, got {P}")
    a = rng.integers(1, (P, P - 1, P - 2), (P, 3))
    a1, a2, a3 = a[:, 0], a[:, 1], a[:, 2]  # views: the shifts below edit a
    a2 += a2 >= a1
    a3 += a3 >= np.minimum(a1, a2)
    a3 += a3 >= np.maximum(a1, a2)
    a += np.arange(P)[:, None]
    a %= P
    return a


def reflect_into(x: np.ndarray, low: np.ndarray, high: np.ndarray,
                 rng: np.random.Generator) -> np.ndarray:
    """Reflect components back about the crossed bound; re-draw any still outside."""
    below = x < low
    if below.any():
        x = np.where(below, 2 * low - x, x)
    above = x > high
    if not above.any():
        if not below.any():
            return x  # nothing was outside
    else:
        x = np.where(above, 2 * high - x, x)
    out = (x < low) | (x > high)
    if out.any():
        u = rng.random(x.shape)
        x = np.where(out, low + u * (high - low), x)
    return x


class DifferentialEvolution:
    """Ask/tell DE over a box (the paper's Section 3).

    Args:
        bounds: (D, 2) low/high per component.
        params: :class:`DEParams` (population, F range, CR).
        rng: the search's numpy Generator (every draw comes from it).
        init: optional (m, D) members placed first in the initial population (m <= P),
            clipped to the bounds; the rest are uniform in the box.

    Usage::

        de = DifferentialEvolution(bounds, DEParams(), rng)
        while not de.done(iterations):
            X = de.ask()
            de.tell(*objective(X))
        result = de.result()
    """

    def __init__(self, bounds, params: DEParams = DEParams(), rng: np.random.Generator | None = None,
                 init=None):
        if rng is None or not isinstance(rng, np.random.Generator):
            raise InputError("DifferentialEvolution needs an explicit numpy.random.Generator rng")
        self.params = params
        self.rng = rng
        self.low, self.high = _as_bounds(bounds)
        self.dim = self.low.size
        P = int(params.population)
        X0 = self.low + rng.random((P, self.dim)) * (self.high - self.low)  # uniform (Sec. 3A)
        if init is not None:
            m = np.atleast_2d(np.asarray(init, dtype=float))
            if m.shape[1] != self.dim or m.shape[0] > P:
                raise InputError(f"init must have shape (<= {P}, {self.dim}), got {m.shape}")
            X0[: m.shape[0]] = np.clip(m, self.low, self.high)
        self.X = X0
        self.cost: np.ndarray | None = None
        self.penalty: np.ndarray | None = None
        self.nit = 0
        self.nfev = 0
        self._pending: np.ndarray | None = None
        self._hist_cost: list[float] = []
        self._hist_pen: list[float] = []
        self._hist_costs: list[np.ndarray] = []  # each generation's (P,) costs
        self._hist_pens: list[np.ndarray] = []

    # -- one generation -------------------------------------------------------------------
    def ask(self) -> np.ndarray:
        """The members to evaluate next: (P, D). The initial population, then trials."""
        if self._pending is not None:
            raise RuntimeError("ask() called twice without tell()")
        if self.cost is None:
            self._pending = self.X.copy()
            return self._pending.copy()
        P, D = self.X.shape
        rng = self.rng
        r = draw_distinct(rng, P)  # r1, r2, r3 != i, distinct (Eq. 7)
        u = rng.random((P, 4 + D))  # one draw for lambda, F and the crossover's rand_j
        lam = 1.0 - u[:, :3]  # lambda_j ~ U(0, 1] (Eq. 8; never all zero)
        lo, hi = self.params.F_low, self.params.F_high
        F = lo + (hi - lo) * u[:, 3]  # F ~ U[0.2, 0.8] (Eq. 7)
        V = mutants(self.X, r, lam, F)  # Eq. 7-8
        rand = u[:, 4:]  # rand_j ~ U[0, 1) (Eq. 9)
        k = rng.integers(0, D, P)  # forced index (Eq. 9)
        U = binomial_crossover(self.X, V, rand, self.params.CR, k)  # Eq. 9
        U = reflect_into(U, self.low, self.high, rng)
        self._pending = U
        return U.copy()

    def tell(self, cost, penalty=None, *, parent_cost=None, parent_penalty=None) -> None:
        """Costs (P,) (and penalties, optional) of the members from the last ask().

        ``parent_cost``/``parent_penalty`` re-score the current parents first (for a noisy
        objective, e.g. obstacle radii redrawn each generation, so that parent and trial
        are compared under the same draw).
        """
        if self._pending is None:
            raise RuntimeError("tell() called without ask()")
        cost = np.asarray(cost, dtype=float).reshape(-1)
        P = self.X.shape[0]
        if cost.shape != (P,):
            raise InputError(f"tell() expects {P} costs, got shape {cost.shape}")
        pen = np.zeros(P) if penalty is None else np.array(penalty, float).reshape(P)
        cost = np.where(np.isnan(cost), np.inf, cost)  # a NaN never wins a comparison
        self.nfev += P
        if self.cost is None:
            self.X, self.cost, self.penalty = self._pending, cost, pen
        else:
            if parent_cost is not None:
                self.cost = np.where(np.isnan(parent_cost), np.inf, np.asarray(parent_cost, float))
                if parent_penalty is not None:
                    self.penalty = np.asarray(parent_penalty, float).copy()
            self.X, self.cost, better = select(self.X, self.cost, self._pending, cost)  # Eq. 10
            self.penalty = np.where(better, pen, self.penalty)
            self.nit += 1
        self._pending = None
        b = int(np.argmin(self.cost))
        self._hist_cost.append(float(self.cost[b]))
        self._hist_pen.append(float(self.penalty[b]))
        # the medians are taken in result(), from the populations' costs kept here
        self._hist_costs.append(self.cost)
        self._hist_pens.append(self.penalty)

    # -- state ------------------------------------------------------------------------------
    @property
    def best(self) -> tuple[np.ndarray, float, float]:
        """(x, cost, penalty) of the best member so far."""
        if self.cost is None:
            raise RuntimeError("no member evaluated yet")
        b = int(np.argmin(self.cost))
        return self.X[b].copy(), float(self.cost[b]), float(self.penalty[b])

    def done(self, iterations: int) -> bool:
        return self.cost is not None and self.nit >= iterations

    def result(self, message: str | None = None) -> DEResult:
        x, fun, pen = self.best
        return DEResult(
            x=x, fun=fun, penalty=pen, nit=self.nit, nfev=self.nfev,
            success=bool(np.isfinite(fun)),
            message=message or f"ran {self.nit} generations",
            history_best_cost=np.asarray(self._hist_cost),
            history_best_penalty=np.asarray(self._hist_pen),
            population=self.X.copy(), population_cost=self.cost.copy(),
            history_median_cost=_medians(self._hist_costs),
            history_median_penalty=_medians(self._hist_pens))


def minimize_de(func: Callable, bounds, *, population: int = 100, iterations: int = 200,
                F=(0.2, 0.8), CR: float = 0.2, rng: np.random.Generator | int | None = 0,
                init=None, callback: Callable | None = None, use_bound: bool = False,
                draw: Callable | None = None) -> DEResult:
    """Minimise a batched objective with the paper's DE.

    Args:
        func: ``func(X (P, D), **kw) -> cost (P,)`` or ``(cost (P,), penalty (P,))``.
        bounds: (D, 2). population, iterations, F, CR: the paper's parameters.
        rng: a numpy Generator, or an int seed for one.
        init: optional (m, D) members placed first in the initial population (warm
            starts: seeds, a previous plan's control points).
        callback: ``callback(generation, best_cost, best_penalty)`` after every generation
            (generation 0 is the initial population); returning True stops the run.
        use_bound: call ``func(trials, bound=parent_costs)``: the objective may stop a
            trial once its cost is sure to exceed its parent's and return any cost above
            it (Eq. 10 decides the same; e.g. ``engine.fitness.TaichiFitness``).
        draw: ``draw(rng) -> kw`` for an objective that changes every generation (e.g.
            uncertain radii redrawn): called after each ask; the generation is scored with
            ``func(X, **kw)``, and from the first generation on the parents are re-scored
            under the same ``kw`` in one call with the trials, so that Eq. 10 compares
            like with like.

    Raises:
        InputError: bad bounds, parameters or ``init``.
    """
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    if int(iterations) != iterations or iterations < 0:
        raise InputError(f"iterations must be an integer >= 0, got {iterations}")
    de = DifferentialEvolution(bounds, DEParams(population, float(F[0]), float(F[1]), CR),
                               rng, init=init)

    def _eval(X, **kw):
        out = func(X, **kw)
        if isinstance(out, tuple):
            return out[0], out[1]
        return out, None

    message = None
    while True:
        X = de.ask()
        kw = {} if draw is None else dict(draw(rng))
        if de.cost is None:  # the initial population
            de.tell(*_eval(X, **kw))
        elif draw is not None:  # parents and trials under the same draw, in one call
            P = X.shape[0]
            c, p = _eval(np.vstack([de.X, X]), **kw)
            de.tell(c[P:], None if p is None else p[P:], parent_cost=c[:P],
                    parent_penalty=None if p is None else p[:P])
        elif use_bound:
            de.tell(*_eval(X, bound=de.cost))
        else:
            de.tell(*_eval(X))
        _, c, p = de.best
        if callback is not None and callback(de.nit, c, p):
            message = f"stopped by callback after {de.nit} generations"
            break
        if de.done(iterations):
            break
    return de.result(message)
