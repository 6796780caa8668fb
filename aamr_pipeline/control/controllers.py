"""Controllers: state and terrain preview in, leg velocities out.

Every controller sees a :class:`Context` (the plant's step, the terrain it previews as a
function of travelled distance, the robot parameters) and returns u = (u1, u2) in m/s;
the simulator saturates |u| <= u_max and keeps d inside the leg stroke.

- ``std``: the standard configuration, d = d0, u = 0.
- ``p-orientation`` / ``p-stability`` (the "high-gain P" of Freitas et al. 2010): at each
  step find the configuration d* that meets the objective now — h_R = h* with the body
  level (phi_R = 0), or h_R = h* with equal tip-over angles (dgamma = 0) — and command
  u = sat(K_p (d* - d)). "Now" is the body's state as its own sensors measure it: the
  effective plane it rides on (robot.contact) for the roll, and for dgamma (eq 12,
  f_e(d, theta, f_r, eta_r)) the wrench the body feels at this step
  (``[proportional] stability_wrench = "measured"``, what an inertial sensor on the body
  gives), or gravity alone (``"static"``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..along import terrain_at
from ..config import ContactConfig, ControllersConfig, RobotConfig
from ..frames import euler_to_matrix, rot_x
from ..robot.model import (
    configuration_for,
    static_wrench,
    terrain_motion,
    terrain_terms,
    terrain_tipover,
    tipover_angles,
)


@dataclass
class Context:
    """What a controller may use at step k."""

    T: float
    robot: RobotConfig
    t: np.ndarray  # (K,) step times
    l: np.ndarray  # (K,) travelled distance at each step
    yaw: np.ndarray  # (K,) heading
    preview_l: np.ndarray  # l grid of the previewed terrain
    preview_h: np.ndarray
    preview_roll: np.ndarray
    preview_pitch: np.ndarray
    preview_observed_at: np.ndarray | None = None  # time each plane was first seen
    x: np.ndarray | None = None  # (K,) planar path (E^I); integrated from l, yaw if absent
    y: np.ndarray | None = None
    contact: ContactConfig = field(default_factory=ContactConfig)  # the body on its tyres
    # How the PFC solves its steps ([compute] kernels): "compiled" (numba) or "numpy".
    kernels: Literal["compiled", "numpy"] = "compiled"

    def path_xy(self):
        """The planar path at the steps: (x, y) as given, else integrated from l and yaw."""
        if self.x is not None and self.y is not None:
            return np.asarray(self.x, float), np.asarray(self.y, float)
        dl = np.diff(self.l, prepend=self.l[0])
        return np.cumsum(dl * np.cos(self.yaw)), np.cumsum(dl * np.sin(self.yaw))

    def terrain_at(self, l):
        """(h, roll, pitch) of the previewed terrain at travelled distances ``l``."""
        return terrain_at(
            l,
            {
                "l": self.preview_l,
                "h": self.preview_h,
                "roll": self.preview_roll,
                "pitch": self.preview_pitch,
            },
        )

    @functools.cached_property
    def terrain_steps(self) -> dict:
        """The previewed terrain plane at the steps' travelled distances."""
        h, roll, pitch = self.terrain_at(self.l)
        return {"h": h, "roll": roll, "pitch": pitch}

    @functools.cached_property
    def motion(self) -> dict:
        """The previewed terrain's motion of the body along the steps (the controllers'
        model of the plant: robot.model.terrain_motion, the effective plane in
        ``motion["body"]``)."""
        x, y = self.path_xy()
        ts = self.terrain_steps
        return terrain_motion(
            x,
            y,
            self.yaw,
            ts["h"],
            ts["roll"],
            ts["pitch"],
            self.T,
            self.robot.inertia_kg_m2,
            self.contact,
        )


class Controller:
    name = "base"
    objective = "orientation"  # which cost (eq 25 or eq 26) the controller minimises

    def reset(self, ctx: Context, d0: np.ndarray) -> None:
        self.ctx = ctx

    def step(self, k: int, d: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class Standard(Controller):
    """The standard configuration: the legs stay at d0."""

    name = "std"

    def __init__(self, objective: str = "orientation", cfg=None, preview=None):
        self.objective = objective

    def step(self, k: int, d: np.ndarray) -> np.ndarray:
        return np.zeros(2)


def level_configuration(h_star: float, roll_t: float, L: float):
    """d* with h_R = h* and phi_R = 0: rho = -phi_t (R_x(phi_t) R_x(rho) = R_x(0))."""
    return np.array(configuration_for(h_star, -roll_t, L))


def stable_configuration(
    h_star: float, roll_t: float, pitch_t: float, L: float, mass: float, d_min: float, d_max: float
):
    """d* with h_R = h* and dgamma = 0 under gravity alone (clipped to the stroke)."""
    R_t = euler_to_matrix(roll_t, pitch_t, 0.0)

    def dgamma(rho: float) -> float:
        d1, d2 = configuration_for(h_star, rho, L)
        f, eta = static_wrench(R_t @ rot_x(rho), mass)
        return float(tipover_angles(f, eta, d1, d2, L)[2][0])

    # dgamma falls monotonically with rho over a wide bracket around the level pose.
    from scipy.optimize import brentq

    lo, hi = -1.2, 1.2
    try:
        rho = brentq(dgamma, lo, hi, xtol=1e-8)
    except ValueError:
        rho = lo if abs(dgamma(lo)) < abs(dgamma(hi)) else hi
    d = np.array(configuration_for(h_star, rho, L))
    return np.clip(d, d_min, d_max)


def balanced_configuration(h_star: float, terms: dict, L: float, mass: float, d_min, d_max):
    """d* with h_R = h* and dgamma = 0 under the wrench ``terms`` of one step
    (robot.model.terrain_terms at a step: the body's specific force and moment as the
    legs, quasi-static, carry it), clipped to the stroke."""

    def dgamma(rho: float) -> float:
        d1, d2 = configuration_for(h_star, rho, L)
        return float(terrain_tipover(np.float64(d1), np.float64(d2), terms, L, mass)[1])

    from scipy.optimize import brentq

    lo, hi = -1.2, 1.2
    try:
        rho = brentq(dgamma, lo, hi, xtol=1e-8)
    except ValueError:
        rho = lo if abs(dgamma(lo)) < abs(dgamma(hi)) else hi
    return np.clip(np.array(configuration_for(h_star, rho, L)), d_min, d_max)


class Proportional(Controller):
    def __init__(self, objective: str, cfg: ControllersConfig, preview=None):
        self.objective = objective
        self.name = f"p-{objective}"
        self.kp = cfg.proportional.kp_1_s
        self.wrench = cfg.proportional.stability_wrench

    def target(self, k: int) -> np.ndarray:
        ctx = self.ctx
        r = ctx.robot
        body = ctx.motion["body"]  # the plane the body rides on now
        roll_t, pitch_t = body["roll"][k], body["pitch"][k]
        if self.objective == "orientation":
            return level_configuration(r.h_star_m, roll_t, r.width_m)
        if self.wrench == "measured":
            return balanced_configuration(
                r.h_star_m,
                terrain_terms(ctx.motion, k),
                r.width_m,
                r.mass_kg,
                r.stroke_min_m,
                r.stroke_max_m,
            )
        return stable_configuration(
            r.h_star_m, roll_t, pitch_t, r.width_m, r.mass_kg, r.stroke_min_m, r.stroke_max_m
        )

    def step(self, k: int, d: np.ndarray) -> np.ndarray:
        return self.kp * (self.target(k) - d)


def make_controller(name: str, cfg: ControllersConfig, preview: str = "oracle") -> Controller:
    """A new controller of the registry (control.registry)."""
    from .registry import make

    return make(name, cfg, preview)
