"""Predictive Functional Control (paper section 5, Algorithm 1).

At step k, over the horizon t_h (N = t_h / T steps):
- prediction model (eq 18-19): d(k+i) = d(k) + T sum u, the output y = f(d, theta(l(k+i)))
  with theta previewed along the path (oracle, or only what the laser had seen);
- reference (eq 20): w(k+i) = r - alpha^i (r - y(k)), r = 0 for the roll (eq 25) or for
  dgamma (eq 26); the clearance is held at h* directly;
- coincident points: eq 21 on the predicted free response (the output if the legs stop
  now: its extrema over the horizon), plus uniformly spaced points, capped in number and
  spaced at least min_spacing apart (the policy in configs/controllers.toml);
- control piecewise constant between coincident points (eq 24), one value per leg and
  segment, |u| <= u_max, the leg stroke and the clearance band (at the coincident points
  and the next step) as constraints of the optimisation;
- cost eq 25 (height & orientation) or eq 26 (height & stability, divided by beta), plus
  lambda u^2 (eq 23), the clearance error divided by height_scale_m; minimised by
  Gauss-Newton whose every step is the constrained least-squares step (speed bounds,
  stroke and band; control.qp), warm-started with the rest of the previous
  solution; the first segment's value is applied (mu(0)).

The outputs are predicted with the simulator's body model (robot.contact): the previewed
terrain through the tyres gives the effective plane the body rides on, its roll for
eq 25 and, for eq 26 (``stability_prediction = "dynamic"``, the default), the wrench its
motion imposes: the CM rides at h_R on the plane's normal, so a roll onto a bank swings
it sideways at h_R times the roll acceleration (robot.model.terrain_motion). The legs are
quasi-static, as in the simulator. ``"static"`` predicts with gravity alone, the closed
form of the paper's static case.

The problem (prediction model, coincident points, segments, cost and constraints) is
control.pfc_problem's; a step is solved by the compiled kernels of control.pfc_kernels
(control.pfc_compiled, numba) or by the NumPy code (control.pfc_numpy, the reference),
equal to rounding: ``[compute] kernels`` of configs/aamr.toml chooses, handed to the
controller in its Context (``Context.kernels``).
"""

from __future__ import annotations

import numpy as np

from ..config import ControllersConfig
from .controllers import Context, Controller
from .pfc_compiled import CompiledSolve, coincident_points_compiled
from .pfc_numpy import NumpySolve
from .pfc_problem import (
    COST_RTOL,
    STEP_TOL,
    PfcModel,
    StepProblem,
    coincident_points,
    constrained_step,
    leg_constraints,
    segment_map,
)

__all__ = [
    "COST_RTOL",
    "PFC",
    "STEP_TOL",
    "PfcModel",
    "StepProblem",
    "coincident_points",
    "coincident_points_compiled",
    "constrained_step",
    "leg_constraints",
    "segment_map",
]


class PFC(NumpySolve, CompiledSolve, Controller):
    """The PFC: one interface (problem, solve, warm start, step) over the compiled and
    the NumPy solves, chosen by ``kernels`` ("compiled" or "numpy", the Context's)."""

    kernels: str  # the Context's, from reset on

    def __init__(self, objective: str, cfg: ControllersConfig, preview: str = "oracle"):
        self.objective = objective
        self.name = f"pfc-{objective}"
        self.cfg = cfg.pfc
        self.preview = preview
        self.coincident: list[np.ndarray] = []

    def reset(self, ctx: Context, d0: np.ndarray) -> None:
        super().reset(ctx, d0)
        c = self.cfg
        th = c.horizon_orientation_s if self.objective == "orientation" else c.horizon_stability_s
        self.kernels = ctx.kernels
        self.N = max(2, int(round(th / ctx.T)))
        self.prev_u = None  # previous solution as a per-step profile (N, 2)
        self.coincident = []
        self._mass = ctx.robot.mass_kg
        # the terrain rows of ctx.motion (_terrain)
        self._motion_rows = None
        self._arrays = {}  # _solve_compiled's arrays by problem size
        self._alpha = c.alpha_per_step(ctx.T)
        if self.kernels == "compiled":
            self.warm_up(np.asarray(d0, dtype=float))

    def warm_up(self, d0: np.ndarray) -> None:
        """One step's problem, solve and warm start, discarded: the compiled kernels are
        compiled (or loaded from numba's cache) here, not in the first timed steps, and
        the terrain rows of the precomputed motion are stacked."""
        prob = self.problem(0, d0)
        u = self.solve(prob, None)
        self.prev_u = np.repeat(u, prob.lengths, axis=0)
        self.warm_start(prob)
        self.prev_u = None

    def problem(self, k: int, d: np.ndarray) -> StepProblem:
        """The optimisation problem of step k: coincident points, segments, the map from
        segment controls to leg lengths at the points, terrain and reference there."""
        if self.kernels == "numpy":
            return self._problem_numpy(k, d)
        return self._problem_compiled(k, d)

    def solve(self, prob: StepProblem, u0: np.ndarray | None = None) -> np.ndarray:
        """Gauss-Newton from ``u0`` (segments x 2), each step the constrained least-squares
        step of :func:`constrained_step` (speed bounds, stroke, clearance band); returns the
        segment controls. By the compiled kernels (control.pfc_kernels), or with
        ``kernels = "numpy"`` by the NumPy code (:meth:`solve_reference`): the same
        iterations and results, to rounding."""
        if self.kernels == "numpy":
            return self.solve_reference(prob, u0)
        return self._solve_compiled(prob, u0)

    def warm_start(self, prob: StepProblem) -> np.ndarray | None:
        """Algorithm 1's initial guess: the rest of the previous solution, shifted one
        step and averaged over the new segments (None at the first step)."""
        if self.prev_u is None:
            return None
        if self.kernels == "numpy":
            return self._warm_start_numpy(prob)
        return self._warm_start_compiled(prob)

    def step(self, k: int, d: np.ndarray) -> np.ndarray:
        prob = self.problem(k, d)
        self.coincident.append(prob.points)
        u = self.solve(prob, self.warm_start(prob))
        self.prev_u = np.repeat(u, prob.lengths, axis=0)
        return u[0]
