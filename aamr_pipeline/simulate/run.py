"""`aamr simulate`: run the robot across the modelled terrain under each controller and
compute the paper's Table 1.

Time grid T (0.02 s) over the analysed window; l(t) and the planar pose from
ingest/trajectory.parquet; theta(l) from model/planes.parquet (or, with plant="truth",
the dataset's true planes for the plant while the controllers still preview the
estimate). Plant d(k+1) = d(k) + T u(k), |u| <= u_max, d within the stroke.

The body follows the plant's terrain through its tyres (robot.contact: a second-order
mode per degree of freedom, parameters in configs/aamr.toml ``[contact]``); the wrench of
eq 6 comes from that motion, with the legs quasi-static.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import pandas as pd

from ..along import enveloped_planes, terrain_along, valid_planes
from ..config import AamrConfig, ControllersConfig, to_plain
from ..control.controllers import Context
from ..control.registry import Plant, Preview, check_names, make
from ..errors import DataError
from ..results import Ceiling, SimulateResult
from ..rundir import RunDir, read_truth_planes, stage_config
from ..table1 import dataset_compares_with_paper
from .core import (
    evaluate,
    series_table,
    summarise,
    time_grid,
)


def closed_loop(ctrl, ctx: Context, robot):
    """d(k+1) = d(k) + T u(k) under ``ctrl``: |u| <= u_max, no command that would leave
    the stroke at the next step; with ``robot.a_max_m_s2`` set, the legs' actuators ramp
    their rates to the commands at that acceleration (robot.actuator). Returns d, u
    (K, 2), each step's solve time and the legs' rates v (K, 2; None without the
    acceleration limit: the rates are then u)."""
    d0 = np.asarray(robot.d0_m, dtype=float)
    ctrl.reset(ctx, d0)
    K = ctx.t.size
    d, u, solve = np.empty((K, 2)), np.zeros((K, 2)), np.zeros(K)
    a_max = robot.a_max_m_s2
    v = None if a_max is None else np.zeros((K, 2))
    d[0] = d0
    lo, hi = robot.stroke_min_m, robot.stroke_max_m
    for k in range(K):
        if k > 0:
            if v is None:
                d[k] = d[k - 1] + ctx.T * u[k - 1]
            else:
                from ..robot.actuator import step

                d[k], v[k] = step(d[k - 1], v[k - 1], u[k - 1], a_max, ctx.T)
                stop = (d[k] < lo) | (d[k] > hi)
                d[k] = np.clip(d[k], lo, hi)
                v[k] = np.where(stop, 0.0, v[k])
        t0 = time.perf_counter()
        cmd = np.clip(ctrl.step(k, d[k]), -robot.u_max_m_s, robot.u_max_m_s)
        u[k] = (np.clip(d[k] + ctx.T * cmd, lo, hi) - d[k]) / ctx.T
        solve[k] = time.perf_counter() - t0
    return d, u, solve, v


def simulate_one(
    name: str, ctx: Context, plant: dict, robot, ccfg: ControllersConfig, preview: str = "oracle"
):
    """Closed loop of one controller on the plant's terrain ``plant``
    (along.terrain_along at the steps); returns its time series (dict of arrays)."""
    ctrl = make(name, ccfg, preview)
    d, u, solve, v = closed_loop(ctrl, ctx, robot)
    legs = None if v is None else (v, u)
    ev = evaluate(plant, d[:, 0], d[:, 1], robot, ctx.contact, ctx.T, ccfg.pfc.height_scale_m, legs)
    from .events import contact_events, plant_events

    if ev.ride is not None:
        # The unilateral plant: its own events; a tip-over ends the run (NaN after it).
        events = plant_events(ctx.t, ctx.l, ev.ride, ev.R, d[:, 0], d[:, 1], robot,
                              ev.ride["wheels"])  # fmt: skip
        ev = ev.ended(events.pop("end"))
    else:
        events = contact_events(
            ctx.t, ctx.l, ev.R, ev.f_r, ev.eta_r, ev["gamma1"], ev["gamma2"],
            d[:, 0], d[:, 1], robot,
        )  # fmt: skip
    cost = ev["cost_orientation" if ctrl.objective == "orientation" else "cost_stability"]
    pts = getattr(ctrl, "coincident", None)
    coincident = [list(map(int, p)) for p in pts] if pts else [[] for _ in range(ctx.t.size)]
    return {
        "d1": d[:, 0],
        "d2": d[:, 1],
        "u1": u[:, 0],
        "u2": u[:, 1],
        **ev.series,
        "orthonormal_error": ev.orthonormal_error,
        "cost": cost,
        "solve_s": solve,
        "coincident": coincident,
        "events": events,
    }


@dataclass(frozen=True)
class Options:
    """What to simulate: the controllers (all when None), the plant's terrain, the
    window (the model's when None), the preview, and the stability ceiling's clearance
    bound (m; None: no ceiling)."""

    controllers: tuple[str, ...] | None = None
    plant: Plant = Plant.estimate
    window: tuple[float, float] | None = None
    preview: Preview = Preview.oracle
    ceiling_dh_m: float | None = None

    @classmethod
    def checked(
        cls, controllers=None, plant="estimate", window=None, preview="oracle", ceiling_dh_m=None
    ) -> Options:
        try:
            names = None if controllers is None else tuple(check_names(controllers))
            plant, preview = Plant(plant), Preview(preview)
        except ValueError as err:
            raise DataError(f"simulate: {err}") from None
        if ceiling_dh_m is not None and not 0.0 < ceiling_dh_m < 1.0:
            raise DataError(
                f"--ceiling-cm: the stability ceiling's clearance bound must be between 0 "
                f"and 100 cm, got {100 * ceiling_dh_m:g} cm"
            )
        win = None if window is None else (float(window[0]), float(window[1]))
        return cls(names, plant, win, preview, ceiling_dh_m)

    def recorded(self) -> dict:
        return {
            "controllers": list(self.controllers) if self.controllers else None,
            "plant": str(self.plant),
            "window_l_m": list(self.window) if self.window else None,
            "preview": str(self.preview),
            "ceiling_dh_m": self.ceiling_dh_m,
        }


def simulate_config(cfg: AamrConfig, ccfg: ControllersConfig, opts: Options) -> dict:
    """What the simulate stage records as its config (and its fingerprint covers)."""
    return stage_config("simulate", to_plain(cfg), to_plain(ccfg), **opts.recorded())


@dataclass
class Terrain:
    """The simulation's terrain: the trajectory, theta(l) as the controllers preview it
    and as the plant rides it (both enveloped by the tyres), the window, the inputs."""

    traj: pd.DataFrame
    seen: pd.DataFrame
    plant: pd.DataFrame
    window: tuple[float, float]
    inputs: dict


def load_terrain(run: RunDir, cfg: AamrConfig, opts: Options) -> Terrain:
    """The checked inputs: trajectory, planes (and the truth's for a truth plant), the
    window covered by both."""
    truth_inputs = run.truth_records(("planes.parquet",)) if opts.plant == Plant.truth else {}
    if opts.plant == Plant.truth and not truth_inputs:
        raise DataError(
            f"{run.folder('ingest')}: the dataset it was made from has no truth/planes.parquet"
            " (a truth plant needs a synthetic dataset)"
        )
    inputs = run.input_records("simulate", truth_inputs)
    traj = run.read_table("ingest/trajectory.parquet")
    planes = run.read_table("model/planes.parquet")
    if opts.window:
        win = opts.window
    else:
        modelled = run.verified("model").get("window_l_m") or cfg.simulation.window_l_m
        assert modelled is not None  # the model stage records the window it modelled
        win = cast("tuple[float, float]", tuple(modelled))  # a Vec2: two numbers
    check_coverage(run, traj, planes, win)
    patch = cfg.contact.patch_m()
    seen = enveloped_planes(planes, patch)
    plant = seen
    if truth_inputs:
        path = Path(truth_inputs["truth/planes.parquet"]["path"])
        tp = read_truth_planes(path)
        lv = tp.l.to_numpy()[tp.valid.to_numpy(bool)]
        if not lv.size or lv[0] > win[0] + 1e-9 or lv[-1] < win[1] - 1e-9:
            span = f"[{lv[0]:.2f}, {lv[-1]:.2f}] m" if lv.size else "nothing"
            raise DataError(
                f"{path}: its valid planes span {span}, not the window "
                f"[{win[0]:g}, {win[1]:g}] m the truth plant rides"
            )
        plant = enveloped_planes(tp, patch)
    return Terrain(traj, seen, plant, win, inputs)


def window_source(run: RunDir, win) -> str:
    """Where the analysed window came from, for a message: the dataset.toml that set it,
    else the model's manifest (its --window or the config's)."""
    ing = run.verified("ingest")
    ds_win = ing["dataset_spec"].get("analysis", {}).get("window_l_m")
    if ds_win is not None and [float(v) for v in ds_win] == [float(v) for v in win]:
        return f"{ing['inputs']['dataset/dataset.toml']['path']}: analysis.window_l_m"
    return str(run.path("model/manifest.json"))


def check_coverage(run: RunDir, traj, planes, win) -> None:
    """The window must lie within the trajectory and be covered by valid planes."""
    l_traj = traj.l.to_numpy()
    if l_traj[0] > win[0] or l_traj[-1] < win[1]:
        raise DataError(
            f"{run.path('ingest/trajectory.parquet')}: l spans "
            f"[{l_traj[0]:.2f}, {l_traj[-1]:.2f}] m, not the window [{win[0]:g}, {win[1]:g}] m"
        )
    inside = (planes.l >= win[0] - 1e-9) & (planes.l <= win[1] + 1e-9)
    cols = planes.loc[inside & planes.valid, ["h", "roll", "pitch"]].to_numpy()
    l = np.sort(planes.l.to_numpy())
    step = float(np.max(np.diff(l))) if l.size > 1 else 0.0  # the grid of theta(l)
    covered = inside.any() and l[0] <= win[0] + step and l[-1] >= win[1] - step
    if not covered:
        raise DataError(
            f"{run.path('model/planes.parquet')}: no planes cover the window "
            f"[{win[0]:g}, {win[1]:g}] m; rerun `aamr model`"
        )
    if (inside & ~planes.valid).any() or not np.isfinite(cols).all():
        raise DataError(
            f"{run.path('model/planes.parquet')}: invalid or non-finite planes inside the "
            f"window [{win[0]:g}, {win[1]:g}] m"
        )


def make_context(t_grid, terrain: Terrain, cfg: AamrConfig) -> Context:
    """What the controllers may use: the path at the steps and the previewed planes."""
    seen = terrain_along(t_grid, terrain.traj, terrain.seen)
    pv = valid_planes(terrain.seen)
    return Context(
        T=cfg.simulation.step_s,
        robot=cfg.robot,
        t=t_grid,
        l=seen["l"],
        yaw=seen["yaw"],
        preview_l=pv.l.to_numpy(),
        preview_h=pv.h.to_numpy(),
        preview_roll=pv.roll.to_numpy(),
        preview_pitch=pv.pitch.to_numpy(),
        preview_observed_at=pv.observed_at.to_numpy(),
        x=seen["x"],
        y=seen["y"],
        contact=cfg.contact,
        kernels=cfg.compute.kernels,
    )


def ceiling_summary(plant_terrain: dict, t_grid, cfg: AamrConfig, dh_m: float) -> Ceiling:
    """The stability ceiling (simulate.ceiling) for clearance errors up to ``dh_m``."""
    from .ceiling import stability_ceiling  # scipy.ndimage: only when it is asked for

    c = stability_ceiling(plant_terrain, cfg.simulation.step_s, cfg.robot, cfg.contact, dh_m)
    return Ceiling(
        beta_min_deg=float(np.degrees(c["beta_min_rad"])),
        dh_max_m=dh_m,
        l_m=float(plant_terrain["l"][c["k"]]),
        t_s=float(t_grid[c["k"]]),
        lattice_m=c["grid_m"],
        # What it is a bound on (simulate.ceiling's scope).
        bounds=(
            "leg paths on this lattice, bilateral contact (robot.contact's linear modes), "
            "legs quasi-static"
            + (
                "; not the unilateral plant simulated here (contact model tyres)"
                if cfg.contact.model == "tyres"
                else ""
            )
        ),
    )


def run_simulate(
    run_dir: Path | str,
    cfg: AamrConfig,
    ccfg: ControllersConfig,
    controllers: list[str] | None = None,
    plant: str = "estimate",
    window: tuple[float, float] | None = None,
    preview: str = "oracle",
    ceiling_dh_m: float | None = None,
) -> SimulateResult:
    """Simulate ``controllers`` (default: all) over the window; write RUN/simulate/.

    ``ceiling_dh_m``: also compute the stability ceiling (simulate.ceiling) for clearance
    errors up to that bound, stored in summary.json as ``ceiling``. Returns summary.json
    (SimulateResult.to_dict)."""
    opts = Options.checked(controllers, plant, window, preview, ceiling_dh_m)
    run = RunDir(run_dir)
    with run.lock():  # from the first read: a second command on the run fails at once
        return _simulate(run, cfg, ccfg, opts)


def _simulate(
    run: RunDir, cfg: AamrConfig, ccfg: ControllersConfig, opts: Options
) -> SimulateResult:
    terrain = load_terrain(run, cfg, opts)
    t_grid = time_grid(terrain.traj, terrain.window, cfg.simulation.step_s)
    if t_grid.size < 2:
        w = terrain.window
        raise DataError(
            f"{window_source(run, w)}: the analysed window [{w[0]:g}, {w[1]:g}] m is driven "
            f"in less than two simulation steps of {cfg.simulation.step_s:g} s (a window "
            "this short has no time series)"
        )
    ctx = make_context(t_grid, terrain, cfg)
    plant_terrain = terrain_along(t_grid, terrain.traj, terrain.plant)
    series, timings = {}, {}
    for n in opts.controllers or check_names(None):
        ts = time.perf_counter()
        series[n] = simulate_one(n, ctx, plant_terrain, cfg.robot, ccfg, opts.preview)
        timings[f"{n}_s"] = time.perf_counter() - ts
    ceiling = None
    if opts.ceiling_dh_m is not None:
        ts = time.perf_counter()
        ceiling = ceiling_summary(plant_terrain, t_grid, cfg, opts.ceiling_dh_m)
        timings["ceiling_s"] = time.perf_counter() - ts
    summary = SimulateResult(
        controllers=summarise(series, cfg.robot),
        window_l_m=list(terrain.window),
        plant=str(opts.plant),
        preview=str(opts.preview),
        # Whether Table 1 is shown beside the paper's (the dataset's [analysis] claim).
        compare_with_paper=dataset_compares_with_paper(run.verified("ingest")),
        steps=int(t_grid.size),
        step_s=cfg.simulation.step_s,
        timings=timings,
        ceiling=ceiling,
    )
    with run.writer("simulate") as out:
        out.table(
            "timeseries.parquet",
            pd.concat([series_table(n, ctx, s) for n, s in series.items()], ignore_index=True),
        )
        out.json("summary.json", summary.to_dict())
        out.finish(
            terrain.inputs,
            simulate_config(cfg, ccfg, opts),
            {"steps": int(t_grid.size), "controllers": len(series)},
            timings,
            orthonormal_error_max=max(s["orthonormal_error"] for s in series.values()),
        )
    return summary
