"""Bound- and inequality-constrained linear least squares.

The problem (one Gauss-Newton step of a constrained nonlinear least-squares problem): at
a feasible point x with residuals r and their Jacobian J, the step s that solves

    minimise    1/2 |J s + r|^2 + 1/2 eps |s|^2
    subject to  lower <= x + s <= upper,   G (x + s) <= b

(eps, ``regularisation``, 1e-9 by default, keeps the Hessian H = J'J + eps I positive
definite when J is rank-deficient). Two solvers, one interface and result:

- :func:`lsq_step`, the reference (numpy): the primal active-set method (Nocedal &
  Wright, Algorithm 16.3): solve the problem with the working set's constraints as
  equalities, step to the first constraint that blocks and add it, or drop the one whose
  multiplier is most negative. The bounds held in the working set fix their variables,
  which are eliminated; the general rows in it enter a KKT system, kept linearly
  independent (a row implied by the others, a duplicate or a combination, gets no
  multiplier of its own). Its iterates stay feasible.
- :func:`lsq_step_daqp`, the same problem handed to daqp (a dual active-set method in C),
  which the PFC uses: faster on the PFC's problems at the same accuracy
  (bench/bench_qp.py, docs/decisions/0006-qp-solver.md).

Constraints are numbered in one stacked list: 0..n-1 the upper bounds (x_j + s_j <=
upper_j), n..2n-1 the lower bounds (-(x_j + s_j) <= -lower_j), then the rows of G.
Infinite bounds are allowed (never active). A start that violates the constraints (and
so an empty feasible set, which has no feasible start) raises :class:`InfeasibleError`;
nothing is solved from it.
"""

from __future__ import annotations

import enum
import functools
from collections.abc import Sequence
from dataclasses import dataclass

import daqp
import numpy as np

FEASIBILITY_TOL = 1e-9  # a start may violate a constraint by this much times 1 + |bound|
ACTIVE_TOL = 1e-10  # a constraint within this of its bound at the start is active there
DAQP_PRIMAL_TOL = 1e-10  # daqp's feasibility tolerance (its default, 1e-6, is m/s here)


class InfeasibleError(ValueError):
    """The start violates the constraints, or a lower bound exceeds its upper bound."""


class SolverError(RuntimeError):
    """An external solver failed on a problem (its status or a non-finite result)."""


class Status(enum.StrEnum):
    OPTIMAL = "optimal"  # KKT point: the step is the problem's unique minimiser
    ITERATION_LIMIT = "iteration_limit"  # feasible, not proven optimal


@dataclass(frozen=True, eq=False)
class Constraints:
    """The feasible set lower <= z <= upper, G z <= b of the point z = x + s, (n,) each
    bound (±inf: none), G (k, n), b (k,)."""

    lower: np.ndarray
    upper: np.ndarray
    G: np.ndarray
    b: np.ndarray

    def with_rows(self, G: np.ndarray, b: np.ndarray) -> Constraints:
        """The same set with the rows G z <= b appended."""
        return Constraints(
            self.lower, self.upper, np.vstack([self.G, G]), np.concatenate([self.b, b])
        )

    @functools.cached_property
    def stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All constraints as rows of one system (the module's numbering): matrix, bounds,
        row norms."""
        n = self.lower.size
        eye = np.eye(n)
        A = np.vstack([eye, -eye, self.G])
        return A, np.concatenate([self.upper, -self.lower, self.b]), np.linalg.norm(A, axis=1)

    def violation(self, z: np.ndarray) -> np.ndarray:
        """How far z is outside each stacked constraint (<= 0 inside), in its own units."""
        A, bounds, _ = self.stacked
        return A @ z - bounds


@dataclass(frozen=True, eq=False)
class LsqResult:
    """step: s (n,); active: the working set at exit (stacked numbering) and multipliers:
    theirs, for the 1/2-scaled objective, so that H s + J'r + sum_i multipliers_i a_i = 0
    (>= 0 at an optimum; 0 for a row implied by the others); iterations: subproblems
    solved (0 when the unconstrained minimiser is feasible)."""

    step: np.ndarray
    active: tuple[int, ...]
    multipliers: np.ndarray
    iterations: int
    status: Status


def _require_feasible(cons: Constraints, slack: np.ndarray, bounds: np.ndarray) -> None:
    """Raise InfeasibleError unless every stacked constraint's slack (its bound less its
    value at the start) is at least -FEASIBILITY_TOL (1 + |bound|): a NaN start fails."""
    if (cons.lower > cons.upper).any():
        raise InfeasibleError("a lower bound exceeds its upper bound: the feasible set is empty")
    ok = slack >= -FEASIBILITY_TOL * (1.0 + np.abs(bounds))
    if not ok.all():
        i = int(np.argmin(ok))
        raise InfeasibleError(f"the start is not feasible: constraint {i} has slack {slack[i]:.3g}")


def lsq_step(
    J: np.ndarray,
    r: np.ndarray,
    x: np.ndarray,
    cons: Constraints,
    active: Sequence[int] | None = None,
    regularisation: float = 1e-9,
    max_iter: int | None = None,
) -> LsqResult:
    """The step s of the module's problem from the feasible point x (n,), J (m, n), r (m,).

    The first working set is ``active`` (a warm start, e.g. the previous solution's set)
    less the constraints not active at x; by default, the constraints active at x that the
    steepest descent -J'r pushes into. ``max_iter`` (default 4n + 4) caps the subproblems;
    reaching it returns the feasible iterate with Status.ITERATION_LIMIT.
    Raises InfeasibleError if x is not feasible (to FEASIBILITY_TOL)."""
    n = x.size
    G, b, row_norm = cons.stacked
    slack = b - G @ x
    _require_feasible(cons, slack, b)
    H = J.T @ J
    H.flat[:: n + 1] += regularisation
    g = J.T @ r
    at_bound = slack <= ACTIVE_TOL
    if active is None:
        work = [int(i) for i in np.flatnonzero(at_bound & (G @ g < 0))]
    else:
        work = [int(i) for i in dict.fromkeys(active) if at_bound[i]]
    if not work:
        # The unconstrained minimiser, when feasible, is the answer (the problem is convex).
        s = np.linalg.solve(H, -g)
        if (G @ (x + s) <= b + 1e-12).all():
            return LsqResult(s, (), np.zeros(0), 0, Status.OPTIMAL)
    return _active_set(H, g, G, b, row_norm, x, work, 4 * n + 4 if max_iter is None else max_iter)


def lsq_step_daqp(
    J: np.ndarray,
    r: np.ndarray,
    x: np.ndarray,
    cons: Constraints,
    regularisation: float = 1e-9,
    max_iter: int | None = None,
) -> LsqResult:
    """The same step as :func:`lsq_step`, by daqp (a dual active-set method in C,
    Arnström, Bemporad & Axehill 2022) on the standard form: minimise 1/2 s'Hs + f's,
    H = J'J + eps I, f = J'r, lower - x <= s <= upper - x, G s <= b - G x; feasible to
    DAQP_PRIMAL_TOL. ``max_iter`` caps daqp's iterations (default daqp's, 10000); at the
    cap its dual iterate need not be feasible. The same InfeasibleError for an infeasible
    start; SolverError where daqp fails (on ill-conditioned H, from a rank-deficient J, it
    can report a feasible problem infeasible; tests/test_qp.py). No warm start: seeded
    with a previous active set, daqp 0.11 returned NaN steps reported optimal."""
    n = x.size
    rows = cons.b - cons.G @ x
    upper = np.concatenate([cons.upper - x, rows])
    lower = np.concatenate([cons.lower - x, np.full(rows.size, -np.inf)])
    slack = np.concatenate([upper[:n], -lower[:n], rows])
    _require_feasible(cons, slack, np.concatenate([cons.upper, -cons.lower, cons.b]))
    H = J.T @ J
    H.flat[:: n + 1] += regularisation
    kw = {} if max_iter is None else {"iter_limit": max_iter}
    s, _, flag, info = daqp.solve(
        H, J.T @ r, cons.G, upper, lower, primal_tol=DAQP_PRIMAL_TOL, **kw
    )
    if flag not in (1, -4) or not np.isfinite(s).all():  # optimal, iteration limit
        raise SolverError(f"daqp failed (exit flag {flag})")
    lam = info["lam"]
    on = np.flatnonzero(lam)
    lam_on = lam[on]
    # To the stacked numbering: a bound's sign says its side (daqp: + upper, - lower).
    low = (on < n) & (lam_on < 0)
    stacked = on + n * ((on >= n) | low)
    status = Status.OPTIMAL if flag == 1 else Status.ITERATION_LIMIT
    mult = np.where(low, -lam_on, lam_on)
    return LsqResult(s, tuple(stacked.tolist()), mult, int(info["iterations"]), status)


def _active_set(H, g, G, b, row_norm, x, work: list[int], max_iter: int) -> LsqResult:
    """Algorithm 16.3 from s = 0 with the working set ``work`` (active at x)."""
    n = x.size
    s = np.zeros(n)
    for it in range(1, max_iter + 1):
        p, lam = _eqp(H, g + H @ s, G, work, n)
        if np.abs(p).max() >= 1e-13:
            # Rows the step moves towards (relative to the row's and the step's size: a row
            # implied by the working set has G p = 0 up to rounding).
            Gp = G @ p
            cand = Gp > 1e-12 * row_norm * np.abs(p).max()
            cand[work] = False
            alpha, block = 1.0, -1
            if cand.any():
                idx = np.flatnonzero(cand)
                ratios = np.maximum((b - G @ (x + s))[idx], 0.0) / Gp[idx]
                j = int(np.argmin(ratios))
                if ratios[j] < 1.0:
                    alpha, block = float(ratios[j]), int(idx[j])
            s += alpha * p
            if block >= 0:
                work.append(block)
                continue
            # A full step with the working set unchanged: s is that problem's minimiser
            # and lam its multipliers (the next solve would return p = 0 and the same lam).
        if not work or lam.min() >= -1e-12:
            return LsqResult(s, tuple(work), lam, it, Status.OPTIMAL)
        work.pop(int(np.argmin(lam)))
    _, lam = _eqp(H, g + H @ s, G, work, n)
    return LsqResult(s, tuple(work), lam, max_iter, Status.ITERATION_LIMIT)


def _eqp(H, q, G, work: list[int], n: int):
    """min 1/2 p' H p + q' p with the working set's rows of G as equalities (G p = 0 on
    them) and their multipliers. G's first 2n rows are the bounds (+e_j, then -e_j): those
    fix p_j = 0 and are eliminated; the others enter a KKT system."""
    box = [i for i in work if i < 2 * n]
    gen = [i for i in work if i >= 2 * n]
    free = np.ones(n, dtype=bool)
    free[[i % n for i in box]] = False
    p = np.zeros(n)
    Hf = H[free][:, free]
    lam_of = dict.fromkeys(gen, 0.0)
    # Keep the general rows that are independent once the held variables are eliminated
    # (a stroke row over segments whose speeds are all held is implied by those rows);
    # the others get no multiplier of their own.
    gen = _independent(G[gen][:, free], gen)
    if gen:
        C = G[gen][:, free]
        k, nf = len(gen), int(free.sum())
        K = np.zeros((nf + k, nf + k))
        K[:nf, :nf] = Hf
        K[:nf, nf:] = C.T
        K[nf:, :nf] = C
        rhs = np.concatenate([-q[free], np.zeros(k)])
        sol = np.linalg.solve(K, rhs)  # nonsingular: H > 0 on the free variables, C full rank
        # At a vertex (as many independent rows as free variables) C p = 0 leaves p = 0;
        # the solve's rounding would be taken for a step, and cycle.
        p[free], lam_gen = (0.0 if k == nf else sol[:nf]), sol[nf:]
        grad = H @ p + q + G[gen].T @ lam_gen
    else:
        if free.any():
            p[free] = np.linalg.solve(Hf, -q[free])
        lam_gen = np.zeros(0)
        grad = H @ p + q
    # Bound multipliers from stationarity: grad_j + lam_i a_j = 0 with a_j = +1 or -1.
    lam = {i: -grad[i % n] * (1.0 if i < n else -1.0) for i in box}
    lam.update(lam_of)
    lam.update(zip(gen, lam_gen, strict=True))
    return p, np.array([lam[i] for i in work])


def _independent(C, rows: list[int]) -> list[int]:
    """The rows of C (labelled ``rows``) kept in order while each adds rank (relative
    tolerance 1e-9), by Gram-Schmidt."""
    basis: list[np.ndarray] = []
    keep = []
    for row, c in zip(rows, C, strict=True):
        v = c.astype(float).copy()
        scale = np.linalg.norm(v)
        for e in basis:
            v -= (v @ e) * e
        nv = np.linalg.norm(v)
        if scale > 0 and nv > 1e-9 * scale:
            basis.append(v / nv)
            keep.append(row)
    return keep
