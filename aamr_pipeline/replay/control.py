"""The controllers online: each step decides on theta(l) as the ground model knows it
at that instant.

Offline (simulate) a controller's Context holds the previewed planes of the whole run
and the body's motion on them, computed once. Online the planes change as ground
arrives, so :class:`OnlineContext` holds the planes of a window ahead of the robot,
replaced at every step, and :class:`BodyState` carries the body's contact modes
(robot.contact) step by step on the planes it has passed. The motion a controller
predicts from step k is robot.model.terrain_motion from that state over the steps ahead,
on the planes known now: what the simulate stage's ``--preview sensor`` gives when the
planes do not change after they were seen (control.pfc.PFC._held_motion does the same
from the whole run's modes).
"""

from __future__ import annotations

import numpy as np

from ..along import terrain_at
from ..control.controllers import Context, Proportional, Standard
from ..control.pfc import PFC
from ..robot.contact import MODES, effective_plane, path_derivatives
from ..robot.model import terrain_motion, terrain_terms


class BodyState:
    """The contact modes' state (deviation and its rate) at the current step, advanced
    one step at a time on the terrain under the robot."""

    def __init__(self, T: float, contact) -> None:
        self.T, self.contact = T, contact
        self.k = -1
        self.q: np.ndarray | None = None  # the terrain (h, roll, pitch) at the current step
        self.state: dict | None = None  # per mode: (e, e'-) and the terrain's rate before the step

    def advance(self, k: int, q_k: np.ndarray) -> dict | None:
        """Move to step k, the terrain there ``q_k`` (h, roll, pitch); returns the
        state at k - 1 (robot.contact.mode_state's form; None before step 1, the body
        at rest on the terrain at the first step)."""
        if self.k < 0:  # at rest on the terrain, no change of its rate there
            rest = {"state": (0.0, 0.0), "rate_before": None}
            self.k, self.q, self.state = k, np.asarray(q_k, float), dict.fromkeys(MODES, rest)
            return None
        back = self.state
        if k != self.k + 1:
            raise ValueError(f"step {k} after {self.k}: the body's state goes one step at a time")
        q_prev = self.q
        assert q_prev is not None  # set at the first step
        # From the state at k - 1 over [k - 1, k]: the kick at k - 1 is the rate change
        # there, the terrain's rate to k.
        pair = np.vstack([q_prev, q_k])
        modes = effective_plane(
            pair[:, 0], pair[:, 1], pair[:, 2], self.T, self.contact, self.state
        )
        before = (np.asarray(q_k, float) - q_prev) / self.T
        self.state = {
            name: {
                "state": (float(modes[name]["e"][1]), float(modes[name]["ed"][1])),
                "rate_before": float(before[i]),
            }
            for i, name in enumerate(MODES)
        }
        self.k, self.q = k, np.asarray(q_k, float)
        return back


class OnlineContext(Context):
    """A Context whose previewed planes are those known at the current step (a window
    ahead of the robot); ``path_terms``: the planned path's derivatives at every step;
    ``state_back``: the body's contact modes one step before the current one."""

    path_terms: tuple = ()
    state_back: dict | None = None  # the body's modes one step back (BodyState)

    def set_preview(self, planes: dict) -> None:
        self.preview_l = planes["l"]
        self.preview_h = planes["h"]
        self.preview_roll = planes["roll"]
        self.preview_pitch = planes["pitch"]
        self.preview_observed_at = planes["observed_at"]

    def motion_from(self, k: int, idx: np.ndarray, l: np.ndarray) -> dict:
        """The body's motion over steps ``idx`` (from k) on the planes known now at
        travelled distances ``l``: computed from the state one step back, over one
        step before and two after, so that every row's rates and accelerations are the
        central ones the whole run's motion has (simulate's Context.motion)."""
        K = self.t.size
        held = l[-1] < self.l[idx[-1]]
        after = np.minimum(idx[-1] + np.arange(1, 3), K - 1)
        l_after = np.minimum(self.l[after], l[-1]) if held else self.l[after]
        back = k >= 1 and self.state_back is not None
        ext = np.concatenate([[k - 1] if back else [], idx, after]).astype(np.int64)
        l_ext = np.concatenate([[self.l[k - 1]] if back else [], l, l_after])
        h, roll, pitch = terrain_at(
            l_ext,
            {
                "l": self.preview_l,
                "h": self.preview_h,
                "roll": self.preview_roll,
                "pitch": self.preview_pitch,
            },
        )
        x, y = self.path_xy()
        m = terrain_motion(
            x[ext],
            y[ext],
            self.yaw[ext],
            h,
            roll,
            pitch,
            self.T,
            self.robot.inertia_kg_m2,
            self.contact,
            self.state_back if back else None,
            tuple(a[ext] for a in self.path_terms),
        )
        rows = slice(int(back), int(back) + idx.size)
        out = {key: m[key][rows] for key in ("g0", "nn", "eta0", "spin", "spin2")}
        out["body"] = {key: m["body"][key][rows] for key in ("roll", "pitch")}
        return out


def online_context(t, l, x, y, yaw, cfg) -> OnlineContext:
    """The Context of the steps t (the plan's l, x, y, yaw there) for online use."""
    empty = np.zeros(0)
    ctx = OnlineContext(
        T=cfg.simulation.step_s,
        robot=cfg.robot,
        t=t,
        l=l,
        yaw=yaw,
        preview_l=empty,
        preview_h=empty,
        preview_roll=empty,
        preview_pitch=empty,
        preview_observed_at=empty,
        x=x,
        y=y,
        contact=cfg.contact,
        kernels=cfg.compute.kernels,
    )
    ctx.path_terms = path_derivatives(x, y, np.unwrap(yaw), ctx.T, cfg.contact.path_window_s)
    return ctx


class OnlinePFC(PFC):
    """The PFC on the planes known at each step (the sensor preview's rule: only the
    planes seen by then, contiguously ahead of the robot, the last one held beyond)."""

    ctx: OnlineContext

    def __init__(self, objective: str, cfg, preview: str = "sensor"):
        super().__init__(objective, cfg, "sensor")

    def warm_up(self, d0: np.ndarray) -> None:  # no planes yet at reset: see start
        pass

    def start(self, d0: np.ndarray) -> None:
        """PFC's warm-up on the first step's planes: the compiled kernels are loaded
        here, before the loop's first timed step (a robot does this when it starts)."""
        PFC.warm_up(self, d0)

    def terrain_rows(self, k: int):
        ctx = self.ctx
        idx = np.minimum(np.arange(k, k + self.N + 1), ctx.t.size - 1)
        l = self.previewed_l(k, ctx.l[idx])
        return self.rows_of(ctx.motion_from(k, idx, l))


class OnlineProportional(Proportional):
    """The P controller on the plane the body rides now (its modes' state at k)."""

    ctx: OnlineContext

    def target(self, k: int) -> np.ndarray:
        ctx = self.ctx
        nxt = min(k + 1, ctx.t.size - 1)
        return self._target_now(ctx.motion_from(k, np.array([k, nxt]), ctx.l[[k, nxt]]))

    def _target_now(self, m: dict) -> np.ndarray:
        from ..control.controllers import (
            balanced_configuration,
            level_configuration,
            stable_configuration,
        )

        r = self.ctx.robot
        roll_t, pitch_t = float(m["body"]["roll"][0]), float(m["body"]["pitch"][0])
        if self.objective == "orientation":
            return level_configuration(r.h_star_m, roll_t, r.width_m)
        if self.wrench == "measured":
            return balanced_configuration(
                r.h_star_m,
                terrain_terms(m, 0),
                r.width_m,
                r.mass_kg,
                r.stroke_min_m,
                r.stroke_max_m,
            )
        return stable_configuration(
            r.h_star_m, roll_t, pitch_t, r.width_m, r.mass_kg, r.stroke_min_m, r.stroke_max_m
        )


def online_controller(name: str, ccfg):
    """The online form of the registry's controller ``name``."""
    if name == "std":
        return Standard("orientation")
    objective = name.split("-", 1)[1]
    if name.startswith("pfc-"):
        return OnlinePFC(objective, ccfg)
    if name.startswith("p-"):
        return OnlineProportional(objective, ccfg)
    raise ValueError(f"unknown controller {name!r}")
