"""The simulation's evaluation that the replay shares: a controller's leg motion on the
terrain evaluated into the body's motion, its force-angle stability and Table 1's
figures (whole or in chunks), the time grid, and the time series as a table."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import pandas as pd

from ..frames import matrix_to_euler
from ..robot.model import (
    clearance,
    motion_wrench,
    robot_motion,
    terrain_motion,
    tipover_angles,
)
from ..rundir import TIMESERIES

if TYPE_CHECKING:
    from ..config import ContactConfig, RobotConfig

# The terrain at the steps (along.terrain_along: x, y, yaw, h, roll, pitch, l).
Terrain = Mapping[str, np.ndarray]
Legs = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class Evaluation:
    """A configuration history evaluated on the terrain, a value per step.

    ``series``: the columns of timeseries.parquet it gives (the clearance h, the pose x,
    y, z, roll, pitch, yaw, the legs' ends c1_x ... c2_z, the force angles gamma1,
    gamma2, dgamma, beta and the costs of eq 25 and eq 26: cost_orientation,
    cost_stability). ``R``, ``f_r``, ``eta_r``: the body's rotations and the wrench, for
    the contact events. ``orthonormal_error``: the rotations' largest departure from
    orthonormal. ``ride``: the unilateral plant's state and wheels (robot.unilateral.ride;
    None on the per-mode plant)."""

    series: dict[str, np.ndarray]
    R: np.ndarray
    f_r: np.ndarray
    eta_r: np.ndarray
    orthonormal_error: float
    ride: dict[str, Any] | None = field(default=None)

    def __getitem__(self, name: str) -> np.ndarray:
        """The series ``name``."""
        return self.series[name]

    def steps(self, keep: slice) -> Evaluation:
        """The evaluation of the steps ``keep`` (the ride's state stays whole)."""
        return replace(
            self,
            series={k: v[keep] for k, v in self.series.items()},
            R=self.R[keep],
            f_r=self.f_r[keep],
            eta_r=self.eta_r[keep],
        )

    def ended(self, end: int) -> Evaluation:
        """The evaluation with every series NaN from step ``end`` on (a tip-over)."""
        series = {k: v.astype(float, copy=True) for k, v in self.series.items()}
        for v in series.values():
            v[end:] = np.nan
        return replace(self, series=series)


def evaluate(
    terrain: Terrain,
    d1: np.ndarray,
    d2: np.ndarray,
    robot: RobotConfig,
    contact: ContactConfig,
    dt: float,
    height_scale_m: float = 1.0,
    legs: Legs | None = None,
) -> Evaluation:
    """Pose, contact points, metrics and the wrench-based stability of a configuration
    history on ``terrain`` (along.terrain_along: the path x, y, yaw and the plane h,
    roll, pitch at each step), the body riding its tyres (``contact``); the costs of
    eq 25 and eq 26 per step, the clearance error divided by ``height_scale_m`` as the
    PFC weighs it. The pose is the body's reference point (x, y, z) and its ZYX angles;
    c1, c2 are where the left and right legs end (E^I). ``legs``: the actuators' rates v
    and commands u (K, 2 each; robot.actuator) where the legs accelerate at a limit (their
    rates and accelerations then in the plant's wrench and the force-angle measure's),
    None for the paper's quasi-static legs."""
    return _evaluate(terrain, d1, d2, robot, contact, dt, height_scale_m, legs=legs)[0]


def evaluate_chunks(
    terrain: Terrain,
    d1: np.ndarray,
    d2: np.ndarray,
    robot: RobotConfig,
    contact: ContactConfig,
    dt: float,
    height_scale_m: float = 1.0,
    path: tuple[np.ndarray, ...] | None = None,
    chunk: int = 4096,
) -> Iterator[tuple[int, int, Evaluation]]:
    """:func:`evaluate` ``chunk`` steps at a time, so that its temporaries stay bounded
    on a long run: yields (a, b, the evaluation of steps [a, b)). Each chunk is
    evaluated from the contact modes' state one step before it (robot.contact.
    mode_state of the chunk before) over two steps after it, so that every step has the
    central differences of the whole run's evaluation; ``path``: the path's derivatives
    at every step (robot.contact.path_derivatives of the whole run, which a chunk
    cannot compute at its ends). The values are the whole run's to rounding."""
    from ..robot.contact import mode_state

    K = len(d1)
    bounds = [*range(0, K, max(int(chunk), 1)), K]
    if len(bounds) > 2 and K - bounds[-2] == 1:
        # A last step alone would be two rows with the one before it, where the modes'
        # accelerations are no central differences (robot.contact.follow): it joins
        # the chunk before.
        del bounds[-2]
    state: tuple[np.ndarray, np.ndarray] | dict[str, Any] | None = None  # (q, q'), or modes'
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        lo, hi = max(a - 1, 0), min(b + 2, K)
        rows = slice(lo, hi)
        tr = {k: np.asarray(v)[rows] for k, v in terrain.items()}
        p = None if path is None else tuple(np.asarray(v)[rows] for v in path)
        ev, body = _evaluate(
            tr, d1[rows], d2[rows], robot, contact, dt, height_scale_m, state if a else None, p
        )
        yield a, b, ev.steps(slice(a - lo, b - lo))
        if ev.ride is not None:  # the unilateral plant goes on from (q, q') at b - 1
            q, qd = ev.ride["state"]
            state = (q[b - 1 - lo], qd[b - 1 - lo])
        else:
            state = mode_state(body["modes"], tr, b - 1 - lo, dt)


def _evaluate(
    terrain: Terrain,
    d1: np.ndarray,
    d2: np.ndarray,
    robot: RobotConfig,
    contact: ContactConfig,
    dt: float,
    height_scale_m: float,
    state0: Any = None,
    path: tuple[np.ndarray, ...] | None = None,
    legs: Legs | None = None,
) -> tuple[Evaluation, dict[str, Any]]:
    """:func:`evaluate` from the contact modes' state ``state0`` at the first step (None:
    at rest on the terrain) with the path's derivatives ``path`` (None: of these steps);
    returns it and the body's motion (robot.contact.body_motion)."""
    L = robot.width_m
    tr = terrain
    modes = ride = None
    if contact.model == "tyres":
        ride = _ride(tr, d1, d2, robot, contact, dt, state0, legs)
        modes = {m: ride[m] for m in ("heave", "roll", "pitch")}
    body = terrain_motion(
        tr["x"],
        tr["y"],
        tr["yaw"],
        tr["h"],
        tr["roll"],
        tr["pitch"],
        dt,
        robot.inertia_kg_m2,
        contact,
        None if ride is not None else state0,
        path,
        modes,
    )
    rates = None
    if legs is not None:
        from ..robot.actuator import step_rates

        v, acc = step_rates(legs[0], dt)
        rates = (v[:, 0], v[:, 1], acc[:, 0], acc[:, 1])
    out = _metrics(robot_motion(body["body"], d1, d2, L, rates), d1, d2, robot, height_scale_m)
    # The unilateral plant's wheels (model = "tyres").
    return replace(out, ride=ride) if ride is not None else out, body["body"]


def _ride(
    tr: Terrain,
    d1: np.ndarray,
    d2: np.ndarray,
    robot: RobotConfig,
    contact: ContactConfig,
    dt: float,
    state0: Any,
    legs: Legs | None,
) -> dict[str, Any]:
    """The unilateral plant (robot.unilateral): the body on wheels that can lift, the
    legs moving linearly over a step or, with ``legs``, at their actuators' rates."""
    from ..robot.unilateral import legs_actuated, legs_linear, ride, substeps

    L = robot.width_m
    tm = contact.tyres
    n = substeps(tm, robot.mass_kg, dt)
    if legs is None:
        arr = legs_linear(d1, d2, n, L)
    else:
        if robot.a_max_m_s2 is None:
            raise ValueError("the legs' rates are given without [robot] a_max_m_s2")
        d = np.column_stack([d1, d2])
        arr = legs_actuated(d, legs[0], legs[1], robot.a_max_m_s2, dt, n, L)
    return ride(tr["h"], tr["roll"], tr["pitch"], dt, tm, robot, arr, state0)


def _metrics(
    motion: tuple[np.ndarray, ...],
    d1: np.ndarray,
    d2: np.ndarray,
    robot: RobotConfig,
    height_scale_m: float,
) -> Evaluation:
    """The pose, the legs' ends, the force angles, the costs of eq 25 and eq 26 and the
    wrench from the robot's motion (robot.model.robot_motion: p, R, a, omega, omega')."""
    L = robot.width_m
    p, R, a, omega, omega_dot = motion
    f_r, eta_r = motion_wrench(R, a, omega, omega_dot, robot.mass_kg, robot.inertia_kg_m2)
    with np.errstate(invalid="ignore"):  # NaN where the unilateral plant stopped
        g1, g2, dg, beta = tipover_angles(f_r, eta_r, d1, d2, L)
    roll, pitch, yaw = matrix_to_euler(R)
    h = clearance(d1, d2, L)
    dh = (h - robot.h_star_m) / height_scale_m
    legs = {
        "c1": np.column_stack([np.zeros_like(d1), np.full_like(d1, L / 2), -d1]),
        "c2": np.column_stack([np.zeros_like(d2), np.full_like(d2, -L / 2), -d2]),
    }
    ends = {k: p + np.einsum("nij,nj->ni", R, v) for k, v in legs.items()}
    series = {
        "h": h,
        "x": p[:, 0],
        "y": p[:, 1],
        "z": p[:, 2],
        "roll": roll,
        "pitch": pitch,
        "yaw": yaw,
        **{f"{k}_{ax}": e[:, i] for k, e in ends.items() for i, ax in enumerate("xyz")},
        "gamma1": g1,
        "gamma2": g2,
        "dgamma": dg,
        "beta": beta,
        "cost_orientation": dh**2 + roll**2,
        "cost_stability": dh**2 + (dg / np.where(np.abs(beta) > 1e-6, beta, 1e-6)) ** 2,
    }
    ortho = float(np.nanmax(np.abs(R @ np.transpose(R, (0, 2, 1)) - np.eye(3))))
    return Evaluation(series, R, f_r, eta_r, ortho)


def summarise(
    series: Mapping[str, Mapping[str, Any]], robot: RobotConfig
) -> dict[str, dict[str, Any]]:
    """Table 1's figures of each controller's series (and its contact events)."""
    out: dict[str, dict[str, Any]] = {}
    for name, s in series.items():
        # nanmax / nanmin: a run the body tipped over in ends there (NaN after it).
        out[name] = {
            "dh_max_m": float(np.nanmax(np.abs(s["h"] - robot.h_star_m))),
            "roll_max_deg": float(np.degrees(np.nanmax(np.abs(s["roll"])))),
            "dgamma_max_deg": float(np.degrees(np.nanmax(np.abs(s["dgamma"])))),
            "beta_min_deg": float(np.degrees(np.nanmin(s["beta"]))),
            "u_max_abs_m_s": float(max(np.abs(s["u1"]).max(), np.abs(s["u2"]).max())),
            "solve_s_mean": float(np.mean(s["solve_s"])),
            "solve_s_median": float(np.median(s["solve_s"])),
            "solve_s_p99": float(np.quantile(s["solve_s"], 0.99)),
            "solve_s_max": float(np.max(s["solve_s"])),
        }
        if "events" in s:  # simulate.events: wheels that left the ground, a tip-over
            ev = s["events"]
            out[name].update(
                lift_off=ev["lift_off"],
                lift_off_t_s=ev["lift_off"]["t_s"] if ev["lift_off"] else None,
                lifted_s=ev["lifted_s"],
                tip_over=ev["tip_over"],
                tipped_over=ev["tip_over"] is not None,
            )
            if "episodes" in ev:  # the unilateral plant: each wheel off the ground
                out[name]["lift_episodes"] = ev["episodes"]
    if "std" in out:
        b0 = out["std"]["beta_min_deg"]
        for name in out:
            tipped = out[name].get("tipped_over") or out["std"].get("tipped_over")
            out[name]["stability_increment_pct"] = (
                100.0 * (out[name]["beta_min_deg"] / b0 - 1.0) if b0 > 0 and not tipped else None
            )
    return out


def time_grid(traj: pd.DataFrame, win: Any, T: float) -> np.ndarray:
    """Steps of T seconds from the time the window starts to the time it ends."""
    l_traj = traj.l.to_numpy()
    keep = np.concatenate([[True], np.diff(l_traj) > 1e-9])
    t0, t1 = np.interp(win, l_traj[keep], traj.t.to_numpy()[keep])
    steps: np.ndarray = t0 + np.arange(int(np.floor((t1 - t0) / T)) + 1) * T
    return steps


SERIES_COLUMNS = tuple(f.name for f in TIMESERIES if f.name not in ("controller", "t", "l"))


class Steps(Protocol):
    """The steps a controller's series are at (a Context has them)."""

    t: np.ndarray  # (K,) step times
    l: np.ndarray  # (K,) travelled distance at each step


def series_table(name: str, ctx: Steps, s: Mapping[str, Any]) -> pd.DataFrame:
    """One controller's rows of timeseries.parquet."""
    df = pd.DataFrame(
        {"controller": name, "t": ctx.t, "l": ctx.l}
        | {k: s[k] for k in SERIES_COLUMNS if k != "coincident"}
    )
    df["coincident"] = s["coincident"]
    return df
