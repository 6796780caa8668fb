"""The constrained least-squares solvers (control.qp: the reference active-set method and
daqp behind the same interface): the KKT conditions on random problems, against
independent references (every face of tiny problems enumerated; scipy's bounded-variable
least squares), degenerate and infeasible input, the warm start, the iteration limit."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from aamr_pipeline.control.qp import (
    Constraints,
    InfeasibleError,
    SolverError,
    Status,
    lsq_step,
    lsq_step_daqp,
)

EPS = 1e-9  # the solvers' default regularisation, part of the problem they solve
SOLVERS = pytest.mark.parametrize("solve", [lsq_step, lsq_step_daqp], ids=["reference", "daqp"])


def random_problem(rng, n: int, k: int, rows: int | None = None, inf_bounds: bool = True):
    """J (rows, n), r, a start x and constraints feasible at x: about a third of the rows
    and bounds active at x (a degenerate start), some bounds infinite."""
    rows = n + int(rng.integers(0, 2 * n)) if rows is None else rows
    J = rng.normal(size=(rows, n)) * rng.choice([0.1, 1.0, 10.0])
    r = rng.normal(size=rows) * 3.0
    x = rng.uniform(-1.0, 1.0, n)
    G = rng.normal(size=(k, n))
    b = G @ x + rng.exponential(0.5, k) * (rng.random(k) > 0.3)
    lower = x - rng.exponential(0.5, n) * (rng.random(n) > 0.3)
    upper = x + rng.exponential(0.5, n) * (rng.random(n) > 0.3)
    if inf_bounds:
        lower[rng.random(n) < 0.2] = -np.inf
        upper[rng.random(n) < 0.2] = np.inf
    return J, r, x, Constraints(lower, upper, G, b)


def kkt_errors(J, r, x, cons, out):
    """Relative errors of the four KKT conditions of min 1/2 |J s + r|^2 + 1/2 EPS |s|^2
    at the returned step and multipliers: stationarity, primal feasibility, dual
    feasibility (most negative multiplier), complementary slackness."""
    A, bounds, _ = cons.stacked
    s = out.step
    lam = np.zeros(bounds.size)
    lam[list(out.active)] = out.multipliers
    grad = J.T @ (J @ s + r) + EPS * s
    scale = np.linalg.norm(J.T @ r) + np.linalg.norm(J.T @ J) * np.linalg.norm(s) + 1e-300
    stat = np.linalg.norm(grad + A.T @ lam) / scale
    slack = np.where(np.isfinite(bounds), bounds - A @ (x + s), 0.0)
    primal = max(0.0, float(-slack.min(initial=0.0))) / (1.0 + np.abs(x + s).max())
    dual = max(0.0, float(-lam.min(initial=0.0))) / scale
    compl = float(np.abs(lam * slack).max(initial=0.0)) / scale
    return stat, primal, dual, compl


def brute_force(J, r, x, cons):
    """The step by enumeration: the minimiser of the objective on every face (at most n
    finite constraints held as equalities, solved by least squares on the KKT system),
    the least objective among the feasible ones. Independent of lsq_step's method."""
    A, bounds, _ = cons.stacked
    fin = np.flatnonzero(np.isfinite(bounds))
    A, c = A[fin], bounds[fin] - A[fin] @ x
    n = x.size
    H = J.T @ J + EPS * np.eye(n)
    g = J.T @ r
    best, best_f = None, np.inf
    for size in range(n + 1):
        for face in itertools.combinations(range(c.size), size):
            S = list(face)
            K = np.block([[H, A[S].T], [A[S], np.zeros((size, size))]])
            s = np.linalg.lstsq(K, np.concatenate([-g, c[S]]), rcond=None)[0][:n]
            if np.abs(A[S] @ s - c[S]).max(initial=0.0) > 1e-9 or (A @ s > c + 1e-9).any():
                continue
            f = 0.5 * s @ H @ s + g @ s
            if f < best_f:
                best, best_f = s, f
    return best


@SOLVERS
def test_kkt_conditions_on_random_problems(solve):
    """2000 random problems (n 1-10, 0-12 general rows, degenerate starts, infinite
    bounds, J rank-deficient in a fifth of them): optimal, and the four KKT conditions
    hold to 1e-9, relative. Measured worst: reference 1.2e-13 (full-rank J) and 7e-15
    (rank-deficient, the Hessian's condition up to 1e11 through EPS); daqp 3.7e-13 and
    4.5e-10. daqp raises SolverError on some rank-deficient ones (measured 17 of 400) and
    on no other."""
    rng = np.random.default_rng(1)
    worst, failed = np.zeros(4), 0
    for trial in range(2000):
        n, k = int(rng.integers(1, 11)), int(rng.integers(0, 13))
        deficient = trial % 5 == 0 and n > 1
        rows = int(rng.integers(1, n)) if deficient else None
        J, r, x, cons = random_problem(rng, n, k, rows)
        try:
            out = solve(J, r, x, cons)
        except SolverError:
            assert solve is lsq_step_daqp and deficient
            failed += 1
            continue
        assert out.status is Status.OPTIMAL
        worst = np.maximum(worst, kkt_errors(J, r, x, cons, out))
    assert worst.max() <= 1e-9, worst
    assert failed <= 40


@SOLVERS
def test_equals_enumeration_of_every_face_on_tiny_problems(solve):
    """400 problems with n <= 3 and up to 4 general rows: the step equals the brute-force
    minimiser to 1e-10 (relative to the size of the unconstrained minimiser). Measured:
    5e-13 (both solvers)."""
    rng = np.random.default_rng(2)
    worst = 0.0
    for _ in range(400):
        n, k = int(rng.integers(1, 4)), int(rng.integers(0, 5))
        J, r, x, cons = random_problem(rng, n, k)
        ref = brute_force(J, r, x, cons)
        s = solve(J, r, x, cons).step
        free = np.linalg.solve(J.T @ J + EPS * np.eye(n), -J.T @ r)
        worst = max(worst, np.abs(s - ref).max() / (1.0 + np.abs(free).max()))
    assert worst <= 1e-10


@SOLVERS
def test_equals_scipy_bounded_least_squares(solve):
    """Bounds only (n up to 30, as the PFC's 2 legs x 16 segments): the point x + s equals
    scipy's bounded-variable least squares (BVLS) on the same objective (J stacked with
    sqrt(EPS) I) to 1e-12. Measured: 2.5e-15, daqp 7.6e-14."""
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(200):
        n = int(rng.integers(1, 31))
        J, r, x, cons = random_problem(rng, n, 0, inf_bounds=False)
        # BVLS needs lower < upper: a bound held at x (a degenerate start) stays active.
        cons = Constraints(cons.lower, np.maximum(cons.upper, cons.lower + 1e-3), cons.G, cons.b)
        z = x + solve(J, r, x, cons).step
        Ja = np.vstack([J, np.sqrt(EPS) * np.eye(n)])
        ra = np.concatenate([J @ x - r, np.sqrt(EPS) * x])
        ref = lsq_linear(Ja, ra, bounds=(cons.lower, cons.upper), method="bvls", tol=1e-14).x
        worst = max(worst, np.abs(z - ref).max() / (1.0 + np.abs(ref).max()))
    assert worst <= 1e-12


@SOLVERS
def test_duplicate_and_dependent_rows_change_nothing(solve):
    """Rows repeated, a row that is the sum of two others, a row equal to a bound, and a
    pair a z <= c, -a z <= -c (an equality): the step is that of the problem without the
    redundant rows to 1e-10, and the KKT conditions hold (the redundant rows get no
    multiplier of their own)."""
    rng = np.random.default_rng(4)
    for _ in range(300):
        n = int(rng.integers(2, 7))
        J, r, x, cons = random_problem(rng, n, 3)
        G, b = cons.G, cons.b
        ref = solve(J, r, x, cons).step
        e0 = np.eye(n)[:1]
        extra_G = np.vstack([G, G, G[:1] + G[1:2], e0])
        extra_b = np.concatenate([b, b, b[:1] + b[1:2], cons.upper[:1]])
        redundant = Constraints(cons.lower, cons.upper, extra_G, extra_b)
        out = solve(J, r, x, redundant)
        assert np.abs(out.step - ref).max() <= 1e-10 * (1.0 + np.abs(ref).max())
        assert max(kkt_errors(J, r, x, redundant, out)) <= 1e-9
        # An equality: the first row held at its value at x, from either side.
        pair = np.vstack([G[:1], -G[:1]])
        eq = Constraints(cons.lower, cons.upper, pair, np.r_[G[0] @ x, -G[0] @ x])
        out = solve(J, r, x, eq)
        assert abs(G[0] @ out.step) <= 1e-12 * (1.0 + np.abs(out.step).max())
        assert max(kkt_errors(J, r, x, eq, out)) <= 1e-9


@SOLVERS
def test_fixed_variables_and_rank_deficient_jacobian(solve):
    """lower == upper holds a variable where it is; under bounds alone, a zero column of J
    leaves its variable to the regularisation (no step along it); a J of one row still
    reaches the brute-force minimum, the objective to 1e-12 (daqp: 1e-9) of its value at
    s = 0 (the step is ill-determined along J's null space, where only EPS and the
    constraints hold it), or, daqp, raises SolverError. Measured: 1.2e-13, daqp 6.4e-11."""
    rng = np.random.default_rng(6)
    worst = 0.0
    for _ in range(100):
        n = 4
        J, r, x, cons = random_problem(rng, n, 2, inf_bounds=False)
        lower, upper = cons.lower.copy(), cons.upper.copy()
        lower[0] = upper[0] = x[0]
        fixed = Constraints(lower, upper, cons.G, cons.b)
        assert abs(solve(J, r, x, fixed).step[0]) <= 1e-12
        J0 = J.copy()
        J0[:, 1] = 0.0
        box = Constraints(cons.lower, cons.upper, np.zeros((0, n)), np.zeros(0))
        assert abs(solve(J0, r, x, box).step[1]) <= 1e-12
        J1, r1 = J[:1], r[:1]
        try:
            s = solve(J1, r1, x, cons).step
        except SolverError:  # documented of daqp on a rank-deficient J
            assert solve is lsq_step_daqp
            continue
        ref = brute_force(J1, r1, x, cons)
        f, f_ref = (0.5 * (J1 @ v + r1) @ (J1 @ v + r1) + 0.5 * EPS * v @ v for v in (s, ref))
        assert (cons.violation(x + s) <= 1e-10).all()  # daqp's feasibility tolerance
        worst = max(worst, abs(f - f_ref) / (r1 @ r1))
    assert worst <= (1e-12 if solve is lsq_step else 1e-9), worst


@SOLVERS
def test_infeasible_input_raises(solve):
    """A start outside the set, an empty set (a z <= 0 and -a z <= -1), crossed bounds and
    a NaN start raise InfeasibleError; a start outside by less than the tolerance does
    not."""
    J, r = np.eye(2), np.ones(2)
    box = Constraints(-np.ones(2), np.ones(2), np.zeros((0, 2)), np.zeros(0))
    with pytest.raises(InfeasibleError):
        solve(J, r, np.array([1.5, 0.0]), box)
    a = np.array([[1.0, 1.0], [-1.0, -1.0]])
    empty = Constraints(-np.ones(2), np.ones(2), a, np.array([0.0, -1.0]))
    for x in (np.zeros(2), np.array([0.5, 0.5]), np.array([-0.5, 0.2])):
        with pytest.raises(InfeasibleError):
            solve(J, r, x, empty)
    crossed = Constraints(np.array([0.0, 1.0]), np.array([1.0, 0.0]), box.G, box.b)
    with pytest.raises(InfeasibleError):
        solve(J, r, np.array([0.5, 0.5]), crossed)
    with pytest.raises(InfeasibleError):
        solve(J, r, np.array([np.nan, 0.0]), box)
    assert solve(J, r, np.array([1.0 + 1e-12, 0.0]), box).status is Status.OPTIMAL


def warm_cases(rng, count: int):
    """Problems solved once (the reference), then the start moved to the solution and the
    residuals perturbed: (J, r at the solution, the perturbed r, the solution, its
    active set, cons)."""
    for _ in range(count):
        n, k = int(rng.integers(2, 11)), int(rng.integers(0, 13))
        J, r, x, cons = random_problem(rng, n, k)
        first = lsq_step(J, r, x, cons)
        x1, r1 = x + first.step, r + J @ first.step
        yield J, r1, r1 + 0.01 * rng.normal(size=r.size), x1, first.active, cons


def test_warm_start_from_the_previous_active_set():
    """The reference, from the solution (as the next Gauss-Newton step starts): the previous
    active set solves the same problem again in one subproblem with a step of at most 1e-6
    of the point (rounding through the conditioning; measured 6e-8), and a perturbed
    problem with the same step as the cold start (to 1e-10), in at most one subproblem
    more and in fewer for about half of them (measured 244 of 500); an arbitrary warm start
    (every constraint) reaches the same step. (daqp is given no warm start: see
    lsq_step_daqp.)"""
    fewer, worst_again = 0, 0.0
    for J, r1, r2, x1, active, cons in warm_cases(np.random.default_rng(7), 500):
        again = lsq_step(J, r1, x1, cons, active=active)
        worst_again = max(worst_again, np.abs(again.step).max() / (1.0 + np.abs(x1).max()))
        assert again.iterations <= 1
        cold, warm = lsq_step(J, r2, x1, cons), lsq_step(J, r2, x1, cons, active=active)
        tol = 1e-10 * (1.0 + np.abs(cold.step).max())
        assert np.abs(warm.step - cold.step).max() <= tol
        assert warm.iterations <= cold.iterations + 1
        fewer += warm.iterations < cold.iterations
        every = lsq_step(J, r2, x1, cons, active=range(2 * x1.size + cons.b.size))
        assert np.abs(every.step - cold.step).max() <= tol
    assert fewer > 0
    assert worst_again <= 1e-6, worst_again


@SOLVERS
def test_iteration_limit_is_reported(solve):
    """A cap of one iteration on a problem that needs more: reported as not proven
    optimal, with multipliers for the working set it stopped at; the reference's step is
    feasible (a primal method; daqp's dual iterate need not be)."""
    rng = np.random.default_rng(8)
    J, r, x, cons = random_problem(rng, 8, 10)
    full = solve(J, r, x, cons)
    assert full.iterations > 1
    out = solve(J, r, x, cons, max_iter=1)
    assert out.status is Status.ITERATION_LIMIT
    assert len(out.multipliers) == len(out.active)
    if solve is lsq_step:
        assert (cons.violation(x + out.step) <= 1e-12).all()
