"""The PFC's step solved by the compiled kernels of control.pfc_kernels (numba):
control.pfc_numpy's problem, Gauss-Newton iterations and warm start step for step, in
arrays reused from step to step, equal to it to rounding. numba is loaded on first use.
"""

from __future__ import annotations

import functools
import math

import daqp
import numpy as np

from .pfc_problem import (
    COST_RTOL,
    STEP_TOL,
    PfcModel,
    StepProblem,
    _uniform_points,
    constrained_step,
)
from .qp import DAQP_PRIMAL_TOL, FEASIBILITY_TOL, Constraints


def coincident_points_compiled(
    free: np.ndarray, policy: str, n_uniform: int, max_points: int, min_spacing: int
) -> np.ndarray:
    """:func:`coincident_points` by control.pfc_kernels (the extrema and the choice; the
    strongest-first order by the same numpy sort)."""
    from . import pfc_kernels as K

    free = np.ascontiguousarray(free, dtype=float)
    n = free.size - 1
    cands = []
    if policy in ("extrema", "extrema+uniform"):
        ext, key = np.empty(max(n, 1), dtype=np.int64), np.empty(max(n, 1))
        count = K.extrema(free, ext, key)
        cands.append(ext[:count][np.argsort(key[:count])])
    if policy in ("uniform", "extrema+uniform") and n_uniform > 0:
        cands.append(_uniform_array(n, n_uniform))
    cand = cands[0] if len(cands) == 1 else np.concatenate(cands) if cands else _NO_POINTS
    out = np.empty(max_points + 1, dtype=np.int64)
    return out[: K.choose_points(n, cand, max_points, min_spacing, out)].copy()


_NO_POINTS = np.zeros(0, dtype=np.int64)


@functools.lru_cache(maxsize=64)
def _uniform_array(n: int, n_uniform: int) -> np.ndarray:
    out = np.array(_uniform_points(n, n_uniform), dtype=np.int64)
    out.flags.writeable = False
    return out


class CompiledSolve(PfcModel):
    """control.pfc.PFC's problem, solve and warm start by control.pfc_kernels."""

    prev_u: np.ndarray | None  # the previous solution as a per-step profile (N, 2)
    _arrays: dict  # _solve_compiled's arrays by problem size

    def _problem_compiled(self, k: int, d: np.ndarray) -> StepProblem:
        """control.pfc.PFC.problem by the kernels."""
        from . import pfc_kernels as K

        ctx, c = self.ctx, self.cfg
        T, N = ctx.T, self.N
        keys, rows = self.terrain_rows(k)
        terr = dict(zip(keys, rows, strict=True))
        # Free response: the legs stop now.
        mode, used = self._kernel_mode(terr)
        y_free = np.empty(N + 1)
        sub = rows[1:] if keys[1:] == used else rows[[keys.index(key) for key in used]]
        L, mass = ctx.robot.width_m, self._mass
        K.free_response(mode, float(d[0]), float(d[1]), sub, L, mass, y_free)
        pts = coincident_points_compiled(y_free, *self._point_policy())
        m = pts.size
        starts, lengths = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
        A, w_ref, at = np.empty((m, m)), np.empty(m), np.empty((len(keys), m))
        K.segments(pts, T, self._alpha, y_free[0], rows, starts, lengths, A, w_ref, at)
        return StepProblem(
            d=np.asarray(d, dtype=float),
            points=pts,
            starts=starts,
            lengths=lengths,
            A=A,
            terrain=dict(zip(keys, at, strict=True)),
            w_ref=w_ref,
            sqrt_lambda_u=math.sqrt(c.lambda_u),
        )

    def _kernel_mode(self, terrain: dict) -> tuple[int, tuple[str, ...]]:
        """control.pfc_kernels' output (the objective and the stability prediction) and
        the terrain rows it reads."""
        from . import pfc_kernels as K

        if self.objective == "orientation":
            return K.ORIENTATION, ("roll",)
        if "gy" in terrain:
            return K.DYNAMIC, K.DYNAMIC_TERMS
        return K.STATIC, ("roll",)

    def _workspace(self, m: int, band: bool) -> tuple[np.ndarray, ...]:
        """The arrays :meth:`_solve_compiled` fills for m coincident points, made once per
        m (and band) and reused: G, b (the stroke's 4m rows, then the band's 2 (m + 1)),
        the QP's upper and lower bounds, residuals twice, J, g, H, x and the band's
        excess."""
        key = (m, band)
        ws = self._arrays.get(key)
        if ws is None:
            n = 2 * m
            k = 4 * m + (2 * (m + 1) if band else 0)
            ws = (
                np.empty((k, n)),
                np.empty(k),
                np.empty(n + k),
                np.empty(n + k),
                np.empty(4 * m),
                np.empty(4 * m),
                np.empty((4 * m, n)),
                np.empty(n),
                np.empty((n, n)),
                np.empty(n),
                np.empty(max(k - 4 * m, 1)),
            )
            self._arrays[key] = ws
        return ws

    def _solve_compiled(self, prob: StepProblem, u0: np.ndarray | None) -> np.ndarray:
        """:meth:`solve_reference` step for step: the linearisation (residuals, Jacobian,
        band rows, the QP's standard form) and the line search by control.pfc_kernels in
        arrays reused from step to step (:meth:`_workspace`), daqp on the QP as
        control.qp.lsq_step_daqp hands it
        over (:func:`constrained_step` itself where daqp returns no optimum or the start
        is not feasible, as it would then)."""
        from . import pfc_kernels as K

        r, T = self.ctx.robot, self.ctx.T
        m = prob.lengths.size
        mode, keys = self._kernel_mode(prob.terrain)
        A = np.ascontiguousarray(prob.A, dtype=float)
        terr = np.array([prob.terrain[key] for key in keys], dtype=float)
        w_ref = np.ascontiguousarray(prob.w_ref, dtype=float)
        model = (mode, r.width_m, self._mass, r.h_star_m, self.cfg.height_scale_m)
        # The residuals' arguments, and the projection's after the leg lengths.
        pred = (prob.d, A, terr, w_ref, prob.sqrt_lambda_u, *model)
        umax = r.u_max_m_s
        box = (T * np.asarray(prob.lengths, dtype=float), umax, r.stroke_min_m, r.stroke_max_m)
        band = self.cfg.clearance_band_m
        G, b, upper, lower, res, res2, J, g, H, x, over = self._workspace(m, band is not None)
        # The stroke's rows (leg_constraints), then the band's.
        K.leg_rows(A, prob.d, r.stroke_min_m, r.stroke_max_m, G, b)
        u = self._start_compiled(prob, u0, A, box, G, b, x, over)
        band_k = 0.0 if band is None else band
        for _ in range(10):
            ok, cost0 = K.linearise(
                u, *pred, 1e-6, T, band_k, umax, FEASIBILITY_TOL, res, J, g, H, 1e-9, x, G, b,
                upper, lower,
            )  # fmt: skip
            step = self._qp_step(ok, J, res, x, G, b, g, H, upper, lower, umax)
            cand = np.empty((m, 2))
            state = K.line_search(
                u, step, J, g, cost0, STEP_TOL, COST_RTOL, *pred, *box, cand, res2
            )
            if state == 0:
                break
            u = cand
            if state == 2:
                break
        return u

    def _start_compiled(
        self,
        prob: StepProblem,
        u0: np.ndarray | None,
        A: np.ndarray,
        box: tuple[np.ndarray, float, float, float],
        G: np.ndarray,
        b: np.ndarray,
        x: np.ndarray,
        over: np.ndarray,
    ) -> np.ndarray:
        """The start of :meth:`_solve_compiled`: ``u0`` (zeros if None) projected onto the
        speed bounds and the stroke (``box``: the segments' spans, u_max and the stroke's
        ends), then moved into the clearance band where it leaves it (the steps of
        _into_band, the band's rows into the rows of ``G``, ``b`` after the stroke's)."""
        from . import pfc_kernels as K

        r, T, band = self.ctx.robot, self.ctx.T, self.cfg.clearance_band_m
        d = prob.d
        m = prob.lengths.size
        n, k0, umax = 2 * m, 4 * m, box[1]
        u = np.empty((m, 2))
        u_in = np.zeros((m, 2)) if u0 is None else np.ascontiguousarray(u0, dtype=float)
        K.project(u_in, d, *box, u)
        if band is None:
            return u
        Gb, bb = G[k0:], b[k0:]
        for _ in range(3):  # _into_band
            if not K.band_violation(u, d, A, T, r.width_m, r.h_star_m, band, Gb, bb, x, over):
                break
            viol = over > 1e-9
            cons0 = Constraints(np.full(n, -umax), np.full(n, umax), G[:k0].copy(), b[:k0].copy())
            step = constrained_step(Gb[viol], over[viol], x.copy(), cons0)
            out = np.empty((m, 2))
            K.project(np.ascontiguousarray(u + step.reshape(2, m).T), d, *box, out)
            u = out
        return u

    @staticmethod
    def _qp_step(ok: bool, J, res, x, G, b, g, H, upper, lower, umax: float) -> np.ndarray:
        """The Gauss-Newton step of a linearisation (``ok``: its start feasible): daqp's
        on the QP as control.qp.lsq_step_daqp hands it over, else what
        :func:`constrained_step` does then (or raises)."""
        if ok:
            s, _, flag, _ = daqp.solve(H, g, G, upper, lower, primal_tol=DAQP_PRIMAL_TOL)
            if flag == 1 and np.isfinite(s).all():
                return s
        n = x.size
        cons = Constraints(np.full(n, -umax), np.full(n, umax), G.copy(), b.copy())
        return constrained_step(J, res, x.copy(), cons)

    def _warm_start_compiled(self, prob: StepProblem) -> np.ndarray:
        """control.pfc.PFC.warm_start by the kernels (a previous solution held)."""
        from . import pfc_kernels as K

        assert self.prev_u is not None  # the caller's condition
        out = np.empty((prob.starts.size, 2))
        K.warm_start(self.prev_u, prob.starts, prob.lengths, out)
        return out
