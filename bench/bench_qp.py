"""The PFC's own QPs against small-QP libraries from PyPI.

Every constrained least-squares step that pfc-orientation and pfc-stability solve in
their closed loops on the bundled sample (the Gauss-Newton steps and the clearance band's
restoring steps) is recorded, then solved again by control.qp.lsq_step (the reference
active-set method), by control.qp.lsq_step_daqp (what the PFC calls: daqp behind the
module's interface, with its checks and result) and by daqp, quadprog and proxsuite
called directly (whichever are installed), each given the same problem in its own
standard form: minimise 1/2 s'Hs + f's with H = J'J + eps I, f = J'r, the bounds and the
rows of G shifted to the step (lower - x <= s <= upper - x, G s <= b - G x). The solvers
take turns on each problem; a call is timed with its conversion to the library's form.
Printed per solver: median and 99th-percentile time per call and their ratio to
lsq_step's (same process, same problems), and against the best feasible solution of each
problem (least objective among the solvers within 1e-9 of the constraints): the largest
deviation of the step (m/s), of the objective (as a fraction of its value at s = 0,
the cost of the iterate), the largest constraint violation, and the failures (no solution, or a
violation over 1e-9).

Usage: python bench/bench_qp.py [--quick]   (--quick: a few hundred problems)
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from unittest import mock

import benchkit
import numpy as np

from aamr_pipeline.config import load_named
from aamr_pipeline.control import pfc_problem
from aamr_pipeline.control.qp import (
    DAQP_PRIMAL_TOL,
    Constraints,
    SolverError,
    lsq_step,
    lsq_step_daqp,
)
from aamr_pipeline.simulate.run import run_simulate

EPS = 1e-9  # lsq_step's regularisation: the same problem for every solver
FEAS_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class Problem:
    J: np.ndarray
    r: np.ndarray
    x: np.ndarray
    cons: Constraints


def collect(quick: bool, work: Path | None = None) -> list[Problem]:
    """The PFCs' QPs over the bundled sample's closed loop (with --quick: every 4th over
    the short window of benchkit.QUICK_WINDOW)."""
    cfg, ccfg = load_named("aamr"), load_named("controllers")
    numpy = cfg.model_copy(update={"compute": cfg.compute.model_copy(update={"kernels": "numpy"})})
    problems: list[Problem] = []

    def record(J, r, x, cons, *args, **kw):
        problems.append(Problem(J.copy(), r.copy(), x.copy(), cons))
        return lsq_step_daqp(J, r, x, cons, *args, **kw)

    with benchkit.work_dir(work) as folder:
        run = benchkit.prepared(folder / "run", cfg, quick=quick)
        window = benchkit.QUICK_WINDOW if quick else None
        # The NumPy reference path (`[compute] kernels = "numpy"`) hands every QP to
        # lsq_step_daqp (the compiled one calls daqp itself, on the same problems).
        with mock.patch.object(pfc_problem, "lsq_step_daqp", record):
            run_simulate(run, numpy, ccfg, ["pfc-orientation", "pfc-stability"], window=window)
    return problems[::4] if quick else problems


def standard_form(p: Problem):
    """H, f, G, the step's bounds and the rows' bounds."""
    n = p.x.size
    H = p.J.T @ p.J
    H.flat[:: n + 1] += EPS
    c = p.cons
    return H, p.J.T @ p.r, c.G, c.lower - p.x, c.upper - p.x, c.b - c.G @ p.x


def solve_ours(p: Problem):
    return lsq_step(p.J, p.r, p.x, p.cons).step


def solve_ours_daqp(p: Problem):
    try:
        return lsq_step_daqp(p.J, p.r, p.x, p.cons).step
    except SolverError:
        return None


def solve_daqp(p: Problem):
    import daqp

    H, f, G, lo, hi, bg = standard_form(p)
    up = np.concatenate([hi, bg])
    low = np.concatenate([lo, np.full(bg.size, -1e30)])
    s, _, flag, _ = daqp.solve(H, f, G, up, low, primal_tol=DAQP_PRIMAL_TOL)
    return np.asarray(s) if flag == 1 else None


def solve_quadprog(p: Problem):
    import quadprog

    H, f, G, lo, hi, bg = standard_form(p)
    n = p.x.size
    C = np.vstack([-np.eye(n), np.eye(n), -G]).T  # C' s >= c
    c = -np.concatenate([hi, -lo, bg])
    try:
        return quadprog.solve_qp(H, -f, C, c)[0]
    except ValueError:  # H not positive definite to quadprog's Cholesky, or infeasible
        return None


def solve_proxsuite(p: Problem):
    import proxsuite

    H, f, G, lo, hi, bg = standard_form(p)
    res = proxsuite.proxqp.dense.solve(
        H,
        f,
        None,
        None,
        G,
        np.full(bg.size, -1e20),
        bg,
        l_box=lo,
        u_box=hi,
        eps_abs=1e-10,
        eps_rel=0.0,
    )
    solved = res.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    return np.array(res.x) if solved else None


SOLVERS = {
    "control.qp.lsq_step": (solve_ours, None),
    "control.qp.lsq_step_daqp": (solve_ours_daqp, None),
    "daqp": (solve_daqp, "daqp"),
    "quadprog": (solve_quadprog, "quadprog"),
    "proxsuite": (solve_proxsuite, "proxsuite"),
}


def available() -> dict:
    import importlib

    out = {}
    for name, (fn, module) in SOLVERS.items():
        try:
            if module:
                importlib.import_module(module)
            out[name] = fn
        except ImportError:
            print(f"{name}: not installed, skipped (pip install {module})")
    return out


def objective(p: Problem, s: np.ndarray) -> float:
    res = p.J @ s + p.r
    return 0.5 * float(res @ res) + 0.5 * EPS * float(s @ s)


def run_all(problems: list[Problem], solvers: dict):
    """Times (problems, solvers) in s; steps, objectives and violations (NaN: failed)."""
    P, S = len(problems), len(solvers)
    times, obj, viol = np.zeros((P, S)), np.full((P, S), np.nan), np.full((P, S), np.nan)
    steps: list[list] = [[None] * S for _ in range(P)]
    for i, p in enumerate(problems):
        for j, fn in enumerate(solvers.values()):
            t0 = time.perf_counter()
            s = fn(p)
            times[i, j] = time.perf_counter() - t0
            if s is not None and np.isfinite(s).all():
                steps[i][j] = s
                obj[i, j] = objective(p, s)
                viol[i, j] = max(0.0, float(p.cons.violation(p.x + s).max()))
    return times, steps, obj, viol


def report(problems, solvers, times, steps, obj, viol) -> list[dict]:
    ok = viol <= FEAS_TOL
    best = np.argmin(np.where(ok, obj, np.inf), axis=1)
    idx = np.arange(len(problems))
    f_best = obj[idx, best]
    f0 = np.array([objective(p, np.zeros(p.x.size)) for p in problems])
    f0 = np.maximum(f0, 1e-300)
    base = np.median(times[:, 0]), np.quantile(times[:, 0], 0.99)
    print(
        "| solver | median [µs] | p99 [µs] | median / lsq_step | p99 / lsq_step | max |Δs| [m/s]"
        " | max objective excess / f(0) | max violation | failures |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    figures = []
    for j, name in enumerate(solvers):
        med, p99 = np.median(times[:, j]), np.quantile(times[:, j], 0.99)
        ds = max(
            (np.abs(steps[i][j] - steps[i][best[i]]).max() for i in idx if ok[i, j]),
            default=np.nan,
        )
        excess = np.nanmax(np.where(ok[:, j], (obj[:, j] - f_best) / f0, np.nan))
        print(
            f"| {name} | {med * 1e6:.1f} | {p99 * 1e6:.1f} | {med / base[0]:.3f} | "
            f"{p99 / base[1]:.3f} | {ds:.1e} | {excess:.1e} | {np.nanmax(viol[:, j]):.1e} | "
            f"{int((~ok[:, j]).sum())} |"
        )
        figures.append(
            benchkit.fig(
                f"QP per call, {name}, median",
                med * 1e6,
                "µs",
                "lsq_step",
                base[0] / med,
                f"p99 {p99 * 1e6:.1f} µs, {int((~ok[:, j]).sum())} failed",
            )
        )
    return figures


def main() -> None:
    args = benchkit.parser(__doc__).parse_args()
    quick = args.quick
    t0 = time.perf_counter()
    problems = collect(quick, args.work)
    solvers = available()
    n = np.array([p.x.size for p in problems])
    gn = sum(p.J.shape[0] == 2 * p.x.size for p in problems)
    print(
        f"{len(problems)} QPs from the PFCs' closed loops ({gn} Gauss-Newton steps, "
        f"{len(problems) - gn} band restores), {n.min()}-{n.max()} variables "
        f"(median {int(np.median(n))}), {min(p.cons.G.shape[0] for p in problems)}-"
        f"{max(p.cons.G.shape[0] for p in problems)} rows besides the bounds"
    )
    figures = report(problems, solvers, *run_all(problems, solvers))
    benchkit.record("bench_qp", figures, quick=quick)
    print(f"({time.perf_counter() - t0:.1f} s in all)")


if __name__ == "__main__":
    main()
