"""The PFC's step solved in NumPy: the reference of the compiled solve
(control.pfc_compiled), the same iterations and results to rounding.

The step problem (the free response, the coincident points, the segments), Gauss-Newton
from the warm start, each step the constrained least-squares step of
control.pfc_problem.constrained_step (speed bounds, stroke, clearance band) with a
backtracking line search, and the warm start itself (Algorithm 1's initial guess).
"""

from __future__ import annotations

import math

import numpy as np

from .pfc_problem import (
    COST_RTOL,
    STEP_TOL,
    PfcModel,
    StepProblem,
    coincident_points,
    constrained_step,
    segment_map,
)
from .qp import Constraints


class NumpySolve(PfcModel):
    """control.pfc.PFC's problem, solve and warm start in NumPy."""

    prev_u: np.ndarray | None  # the previous solution as a per-step profile (N, 2)

    def _problem_numpy(self, k: int, d: np.ndarray) -> StepProblem:
        """control.pfc.PFC.problem in NumPy."""
        c = self.cfg
        T, N = self.ctx.T, self.N
        keys, rows = self.terrain_rows(k)
        terr = dict(zip(keys, rows, strict=True))
        # Free response: the legs stop now.
        _, y_free, _ = self._outputs(np.full(N + 1, d[0]), np.full(N + 1, d[1]), terr)
        pts = coincident_points(y_free, *self._point_policy())
        starts = np.zeros_like(pts)
        starts[1:] = pts[:-1]
        lengths = pts - starts
        return StepProblem(
            d=np.asarray(d, dtype=float),
            points=pts,
            starts=starts,
            lengths=lengths,
            A=segment_map(lengths, T),
            terrain={key: v[pts] for key, v in terr.items()},
            w_ref=-(self._alpha**pts) * (0.0 - y_free[0]),  # eq 20 with r = 0
            sqrt_lambda_u=math.sqrt(c.lambda_u),
        )

    def solve_reference(self, prob: StepProblem, u0: np.ndarray | None = None) -> np.ndarray:
        """:meth:`solve` in NumPy (the reference of the compiled kernels)."""
        d, A, lengths = prob.d, prob.A, prob.lengths
        args = (d, A, prob.terrain, prob.w_ref, prob.sqrt_lambda_u)
        # The terrain and reference three times over, for the stacked Jacobian evaluation.
        terr3 = (
            {key: np.concatenate([v, v, v]) for key, v in prob.terrain.items()},
            np.tile(prob.w_ref, 3),
        )
        u = self._project(np.zeros((lengths.size, 2)) if u0 is None else u0, d, lengths)
        cons0 = cons = self.constraints(prob)
        if self.cfg.clearance_band_m is not None:
            u = self._into_band(u, d, A, lengths, cons0)
        for _ in range(10):
            res, J = self._residuals(u, *args, 1e-6, terr3)
            g = J.T @ res
            if self.cfg.clearance_band_m is not None:
                cons = cons0.with_rows(*self._band_rows(u, d, A))
            step_flat = constrained_step(J, res, u.T.ravel(), cons)
            step = step_flat.reshape(2, lengths.size).T
            cost0 = float(res @ res)
            # Converged when the Gauss-Newton model promises (almost) nothing more.
            js = J @ step_flat
            predicted = -(2.0 * float(g @ step_flat) + float(js @ js))
            if np.abs(step).max() < STEP_TOL or predicted < COST_RTOL * cost0:
                break
            for scale in (1.0, 0.5, 0.25, 0.1):
                cand = self._project(u + scale * step, d, lengths)
                r2, _ = self._residuals(cand, *args, None)
                cost1 = float(r2 @ r2)
                if cost1 < cost0:
                    break
            else:
                break
            # Converged: the legs' speeds move by less than STEP_TOL, or the cost by less
            # than COST_RTOL of itself.
            done = np.abs(cand - u).max() < STEP_TOL or cost0 - cost1 < COST_RTOL * cost0
            u = cand
            if done:
                break
        return u

    def _into_band(self, u, d, A, lengths, cons0: Constraints):
        """Restore the clearance band where the start ``u`` (the warm start) leaves it:
        least-squares steps on the violations alone, under the speed bounds and the
        stroke (the band rows of the Gauss-Newton steps then keep it)."""
        for _ in range(3):
            Gh, bh = self._band_rows(u, d, A, band_only=True)
            x = u.T.ravel()
            over = Gh @ x - bh
            viol = over > 1e-9
            if not viol.any():
                break
            step = constrained_step(Gh[viol], over[viol], x, cons0)
            u = self._project(u + step.reshape(2, lengths.size).T, d, lengths)
        return u

    def _warm_start_numpy(self, prob: StepProblem) -> np.ndarray:
        """control.pfc.PFC.warm_start in NumPy (a previous solution held)."""
        assert self.prev_u is not None  # the caller's condition
        prof = np.vstack([self.prev_u[1:], self.prev_u[-1:]])
        return np.add.reduceat(prof, prob.starts, axis=0) / prob.lengths[:, None]
