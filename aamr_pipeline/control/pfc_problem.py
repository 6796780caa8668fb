"""The PFC's problem (paper section 5): what one step optimises, as NumPy code.

- the coincident points (eq 21 on the predicted free response, plus uniformly spaced
  points, capped and spaced), the control segments between them and the map from the
  segment controls to the leg lengths there (eq 18, 24);
- the feasible set (the speed bounds and the leg stroke) and the constrained
  least-squares step on it (control.qp);
- the prediction model (:class:`PfcModel`): the previewed terrain as the body rides it
  (robot.contact, robot.model.terrain_motion), the outputs it gives a configuration
  (h_R, the roll or dgamma, beta), the residuals of the cost (eq 23, 25, 26) and their
  Jacobian, the clearance band's rows and the projection onto the speed bounds and the
  stroke.

control.pfc_numpy solves it in NumPy (the reference), control.pfc_compiled with the
kernels of control.pfc_kernels; control.pfc.PFC chooses between them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..config import PfcConfig
from ..robot.contact import mode_state
from ..robot.model import (
    clearance,
    relative_roll,
    terrain_motion,
    terrain_terms,
    terrain_tipover,
)
from .controllers import Context
from .qp import (
    Constraints,
    SolverError,
    Status,
    lsq_step,
    lsq_step_daqp,
)

STEP_TOL = 1e-6  # m/s: over a 3 s horizon, 3 micrometres of leg travel
COST_RTOL = 1e-3


@functools.lru_cache(maxsize=64)
def _uniform_points(n: int, n_uniform: int) -> tuple[int, ...]:
    return tuple(np.unique(np.linspace(n / n_uniform, n, n_uniform).round()).astype(int).tolist())


def coincident_points(
    free: np.ndarray, policy: str, n_uniform: int, max_points: int, min_spacing: int
) -> np.ndarray:
    """Step offsets n_i in [1, N] of the coincident points (sorted, unique).

    free: (N + 1,) predicted free response y(k + i), i = 0..N. Extrema (eq 21): where
    the increments change sign (a plateau counts once, where it begins). Always includes
    the end of the horizon.
    """
    n = free.size - 1
    pts = []
    if policy in ("extrema", "extrema+uniform"):
        # Where the increments change sign, zero increments (a plateau) skipped: the
        # extremum is where the last run of one sign ends.
        sgn = np.sign(np.diff(free))
        nz = np.flatnonzero(sgn)
        turn = sgn[nz[1:]] != sgn[nz[:-1]]
        ext = nz[:-1][turn] + 1
        # Strongest extrema first, when the cap bites.
        order = np.argsort(-np.abs(free[ext] - free[0]))
        pts.extend(ext[order].tolist())
    if policy in ("uniform", "extrema+uniform") and n_uniform > 0:
        pts.extend(_uniform_points(n, n_uniform))
    chosen: list[int] = [n]  # the end of the horizon always closes the last segment
    taken = np.zeros(n + 1 + min_spacing, dtype=bool)  # within min_spacing of a chosen point
    taken[max(0, n - min_spacing + 1) :] = True
    for p in pts:
        if len(chosen) >= max_points:
            break
        if 1 <= p <= n and not taken[p]:
            chosen.append(p)
            taken[max(0, p - min_spacing + 1) : p + min_spacing] = True
    return np.array(sorted(chosen), dtype=int)


def segment_map(lengths: np.ndarray, T: float) -> np.ndarray:
    """A (m, m) in s: the change of a leg's length at coincident point i (the end of
    segment i) per m/s of its speed on segment j, for segments of ``lengths`` steps of T s
    (eq 18 with the control piecewise constant, eq 24): lower-triangular."""
    return _lower(len(lengths)) * np.asarray(lengths, dtype=float)[None, :] * T


@functools.lru_cache(maxsize=64)
def _lower(m: int) -> np.ndarray:
    """The (m, m) lower-triangular matrix of ones (read-only)."""
    out = np.tril(np.ones((m, m)))
    out.flags.writeable = False
    return out


def leg_constraints(
    A: np.ndarray, d: np.ndarray, u_max_m_s: float, stroke_min_m: float, stroke_max_m: float
) -> Constraints:
    """The feasible set of flat(u) = (leg 1's segment speeds, then leg 2's), m/s:
    |u| <= u_max as bounds, and rows keeping each leg's length d_leg + A u_leg inside the
    stroke at every coincident point (upper ends, then lower ends)."""
    m = A.shape[0]
    stroke = np.zeros((2 * m, 2 * m))
    stroke[:m, :m] = A
    stroke[m:, m:] = A
    ends = np.repeat(np.asarray(d, dtype=float), m)
    return Constraints(
        lower=np.full(2 * m, -u_max_m_s),
        upper=np.full(2 * m, u_max_m_s),
        G=np.vstack([stroke, -stroke]),
        b=np.concatenate([stroke_max_m - ends, ends - stroke_min_m]),
    )


def constrained_step(J: np.ndarray, r: np.ndarray, x: np.ndarray, cons: Constraints) -> np.ndarray:
    """The PFC's constrained least-squares step (control.qp's problem): daqp's
    (bench/bench_qp.py: the same steps in under half the reference's time), the
    reference's where daqp fails or stops short."""
    try:
        out = lsq_step_daqp(J, r, x, cons)
        if out.status is Status.OPTIMAL:
            return out.step
    except SolverError:
        pass
    return lsq_step(J, r, x, cons).step


@dataclass(frozen=True, eq=False)
class StepProblem:
    """The optimisation problem of one PFC step over its m coincident points."""

    d: np.ndarray  # (2,) leg lengths d1, d2 at the step, m
    points: np.ndarray  # (m,) coincident points n_i, steps ahead (int, sorted, last = N)
    starts: np.ndarray  # (m,) first step of each control segment, steps ahead (int)
    lengths: np.ndarray  # (m,) steps in each segment (int)
    A: np.ndarray  # (m, m) s: leg length at the points = d + A u (segment_map)
    # The previewed terrain at the points: "roll" (rad) of the plane the body rides and,
    # for the dynamic stability prediction, the wrench terms of robot.model.terrain_terms.
    terrain: dict[str, np.ndarray]
    w_ref: np.ndarray  # (m,) reference of the controlled output at the points (eq 20), rad
    sqrt_lambda_u: float  # weight of the control residuals sqrt(lambda_u) u (eq 23), s/m


class PfcModel:
    """The PFC's prediction model and cost, shared by its NumPy and compiled solves
    (control.pfc.PFC sets the attributes at construction and reset)."""

    ctx: Context
    cfg: PfcConfig
    objective: str
    preview: str
    N: int  # steps in the horizon
    _mass: float
    _alpha: float  # eq 20's pole per step
    _motion_rows: tuple[tuple[str, ...], np.ndarray] | None

    # ------------------------------------------------------------------ prediction
    @property
    def dynamic(self) -> bool:
        return self.objective == "stability" and self.cfg.stability_prediction == "dynamic"

    def _held_motion(self, k: int, idx: np.ndarray, l: np.ndarray) -> dict:
        """The body's motion over steps ``idx`` (from k) on the terrain previewed at
        ``l`` (a plane held), going on from the effective plane's state at step k."""
        ctx = self.ctx
        allm = ctx.motion
        h, roll, pitch = ctx.terrain_at(l)
        state0 = mode_state(allm["body"]["modes"], ctx.terrain_steps, k, ctx.T)
        x, y = ctx.path_xy()
        return terrain_motion(
            x[idx],
            y[idx],
            ctx.yaw[idx],
            h,
            roll,
            pitch,
            ctx.T,
            ctx.robot.inertia_kg_m2,
            ctx.contact,
            state0,
            tuple(a[idx] for a in allm["body"]["path"]),
        )

    def previewed_l(self, k: int, l: np.ndarray) -> np.ndarray:
        """Travelled distances ``l`` as the preview of step k sees them: unchanged for the
        oracle; for the sensor, only the planes seen by t(k), contiguously ahead of the
        robot; beyond the first unseen one, the last seen plane is held (the plane just
        behind the robot, if none ahead is seen yet)."""
        ctx = self.ctx
        if self.preview != "sensor" or ctx.preview_observed_at is None:
            return l
        start = int(np.searchsorted(ctx.preview_l, ctx.l[k]))
        # Only the planes up to the farthest requested l matter (a long run has many).
        end = min(
            int(np.searchsorted(ctx.preview_l, l.max(), side="right")) + 1, ctx.preview_l.size
        )
        # A plane never seen (observed_at NaN) is unseen.
        unseen = np.flatnonzero(~(ctx.preview_observed_at[start:end] <= ctx.t[k]))
        stop = start + int(unseen[0]) if unseen.size else end
        if stop >= end:
            return l  # everything requested was seen
        # Hold the last seen plane; when the first plane ahead is unseen, the plane just
        # behind the robot (interpolating towards the unseen one would leak it).
        l_seen = ctx.preview_l[max(stop - 1, 0)]
        return np.minimum(l, l_seen)

    def _terrain(self, k: int) -> dict:
        """Previewed terrain at steps k..k+N as the body rides it (the effective plane of
        robot.contact): its roll and, for the dynamic stability prediction, its wrench
        terms (robot.model.terrain_terms); the plant's path is known (l(t) given a
        priori, as the paper assumes)."""
        keys, rows = self.terrain_rows(k)
        return dict(zip(keys, rows, strict=True))

    def terrain_rows(self, k: int) -> tuple[tuple[str, ...], np.ndarray]:
        """:meth:`_terrain` as its keys and one array of rows (keys x N + 1)."""
        ctx = self.ctx
        K = ctx.t.size
        idx = np.minimum(np.arange(k, k + self.N + 1), K - 1)
        if self.preview == "sensor" and ctx.preview_observed_at is not None:
            l = self.previewed_l(k, ctx.l[idx])
            if not np.array_equal(l, ctx.l[idx]):
                # The sensor preview holds a plane: the body's motion on what was seen.
                return self.rows_of(self._held_motion(k, idx, l))
        # Nothing held: the precomputed motion, its rows stacked once per run.
        if self._motion_rows is None:
            self._motion_rows = self.rows_of(ctx.motion)
        keys, rows = self._motion_rows
        return keys, rows[:, idx]

    def rows_of(self, m: dict) -> tuple[tuple[str, ...], np.ndarray]:
        """The body's roll and, for the dynamic prediction, the wrench terms of the
        motion ``m`` (robot.model.terrain_motion) as keys and rows."""
        rows = {"roll": m["body"]["roll"]}
        if self.dynamic:
            rows.update(terrain_terms(m))
        return tuple(rows), np.array(list(rows.values()), dtype=float)

    def _outputs(self, d1, d2, terr: dict):
        """(h_R, controlled output, beta) for configurations and previewed terrain (arrays).

        Orientation: the body roll alpha = phi_t + rho. Stability: gamma_1, gamma_2 of the
        force-angle measure with tip-over axes along x, from the specific force
        g0 - nn h_R and the moment eta_x in the terrain frame, rolled by rho into the body
        (robot.model.terrain_tipover). Static prediction: with R = Ry(theta) Rx(alpha)
        gravity in E^R less its x component points along (0, -sin alpha, -cos alpha)
        whatever the pitch, so gamma1 = atan(L / 2 d1) + alpha, gamma2 = atan(L / 2 d2) - alpha.
        """
        L = self.ctx.robot.width_m
        if "gy" in terr:
            return terrain_tipover(d1, d2, terr, L, self._mass)
        h = clearance(d1, d2, L)
        alpha = terr["roll"] + relative_roll(d1, d2, L)
        if self.objective == "orientation":
            return h, alpha, None
        g1 = np.arctan(0.5 * L / d1) + alpha
        g2 = np.arctan(0.5 * L / d2) - alpha
        return h, g1 - g2, np.minimum(g1, g2)

    def constraints(self, prob: StepProblem) -> Constraints:
        """The speed bounds and the leg stroke of ``prob`` (:func:`leg_constraints`)."""
        r = self.ctx.robot
        return leg_constraints(prob.A, prob.d, r.u_max_m_s, r.stroke_min_m, r.stroke_max_m)

    def cost(self, prob: StepProblem, u: np.ndarray) -> float:
        res, _ = self._residuals(
            u, prob.d, prob.A, prob.terrain, prob.w_ref, prob.sqrt_lambda_u, None
        )
        return float(res @ res)

    def _residuals(self, u, d, A, terr, w_ref, lam, eps, terr3=None):
        """Residuals ((h - h*) / height_scale, y - w [/ beta], lambda u) and, if eps, their
        Jacobian in u (columns: leg 1 segments, then leg 2 segments). The outputs at d,
        d + eps e_1 and d + eps e_2 are evaluated in one vectorised call."""
        r = self.ctx.robot
        m = u.shape[0]
        d1 = d[0] + A @ u[:, 0]
        d2 = d[1] + A @ u[:, 1]
        if eps is not None:
            d1 = np.concatenate([d1, d1 + eps, d1])
            d2 = np.concatenate([d2, d2, d2 + eps])
            terr, w_ref = terr3
        h, y, beta = self._outputs(d1, d2, terr)
        e_y = y - w_ref
        if beta is not None:
            e_y = e_y / np.where(np.abs(beta) > 1e-3, beta, 1e-3)
        hs = self.cfg.height_scale_m
        e_h = (h - r.h_star_m) / hs
        res = np.concatenate([e_h[:m], e_y[:m], lam * u[:, 0], lam * u[:, 1]])
        if eps is None:
            return res, None
        J = np.zeros((4 * m, 2 * m))
        for leg in (0, 1):
            sl = slice((leg + 1) * m, (leg + 2) * m)
            cols = slice(leg * m, (leg + 1) * m)
            # d(output_i)/d(u_j) = d(output_i)/d(d_leg,i) * A[i, j]
            J[:m, cols] = ((e_h[sl] - e_h[:m]) / eps)[:, None] * A
            J[m : 2 * m, cols] = ((e_y[sl] - e_y[:m]) / eps)[:, None] * A
            if lam:
                J[(2 + leg) * m : (3 + leg) * m, cols] = lam * np.eye(m)
        return res, J

    def _band_rows(self, u, d, A, band_only: bool = False):
        """The clearance band |h_R - h*| <= clearance_band_m at every coincident point and
        at the next step (the state the plant reaches under mu(0), so that the applied
        control keeps the band whatever h_R does between coincident points), linearised
        at ``u`` (h_R is nearly linear in d1 + d2): rows and bounds for
        G flat(u + s) <= b. A point already outside the band may not move further out
        (``band_only``: the band itself, for :meth:`_into_band`)."""
        r = self.ctx.robot
        L = r.width_m
        m = A.shape[0]
        first = np.zeros((1, m))
        first[0, 0] = self.ctx.T
        M = np.vstack([A, first])  # leg lengths at the coincident points, then the next step
        d1 = d[0] + M @ u[:, 0]
        d2 = d[1] + M @ u[:, 1]
        dd = d2 - d1
        rr = np.sqrt(dd * dd + L * L)
        h = 0.5 * L * (d1 + d2) / rr
        # dh/dd1 and dh/dd2 (eq 7).
        k = 0.5 * L * (d1 + d2) * dd / rr**3
        Gh = np.hstack([(0.5 * L / rr + k)[:, None] * M, (0.5 * L / rr - k)[:, None] * M])
        x = u.T.ravel()
        off = h - r.h_star_m
        band = self.cfg.clearance_band_m
        assert band is not None  # the callers' condition
        slack = np.full_like(off, band) if band_only else np.maximum(band, np.abs(off))
        Ghx = Gh @ x
        return np.vstack([Gh, -Gh]), np.concatenate([slack - off + Ghx, slack + off - Ghx])

    def _project(self, u, d, lengths):
        """|u| <= u_max and, segment by segment, the leg stroke (a feasible point)."""
        r, T = self.ctx.robot, self.ctx.T
        umax, lo_s, hi_s = r.u_max_m_s, r.stroke_min_m, r.stroke_max_m
        out = np.clip(u, -umax, umax)
        span = T * np.asarray(lengths, dtype=float)
        ends = np.asarray(d, dtype=float)[None, :] + np.cumsum(span[:, None] * out, axis=0)
        if ends.min() >= lo_s and ends.max() <= hi_s:
            return out  # the stroke does not bind: the speed bound is the projection
        for leg in (0, 1):
            pos = float(d[leg])
            for j, sp in enumerate(span):
                v = min(max(float(out[j, leg]), (lo_s - pos) / sp), (hi_s - pos) / sp)
                out[j, leg] = v
                pos += sp * v
        return out

    def _point_policy(self) -> tuple[str, int, int, int]:
        """:func:`coincident_points`' policy, uniform points, cap and spacing (in steps)
        as configs/controllers.toml sets them."""
        c = self.cfg
        spacing = max(1, int(round(c.min_spacing_s / self.ctx.T)))
        return c.coincident_policy, c.uniform_points, c.max_points, spacing
