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

import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..along import enveloped_planes, terrain_along
from ..config import AamrConfig, ControllersConfig, to_plain
from ..control.controllers import CONTROLLERS, Context, make_controller
from ..errors import DataError
from ..frames import matrix_to_euler
from ..io import atomic_dir, package_versions, sha256_file, write_json, write_parquet
from ..robot.model import (
    clearance,
    motion_wrench,
    robot_motion,
    terrain_motion,
    tipover_angles,
)
from .ceiling import stability_ceiling


def _load(run_dir: Path, plant: str):
    for stage, names in (
        ("ingest", ("trajectory.parquet", "manifest.json")),
        ("model", ("planes.parquet", "manifest.json")),
    ):
        for n in names:
            f = run_dir / stage / n
            if not f.is_file():
                raise DataError(f"{f}: missing — run `aamr {stage}` first")
    man = json.loads((run_dir / "model" / "manifest.json").read_text())
    for name, rec in man.get("inputs", {}).items():
        f = run_dir / "ingest" / name
        if f.is_file() and sha256_file(f) != rec.get("sha256"):
            raise DataError(
                f"{run_dir / 'model'}: made from another {f} (stale; rerun `aamr model`)"
            )
    traj = pd.read_parquet(run_dir / "ingest" / "trajectory.parquet")
    planes = pd.read_parquet(run_dir / "model" / "planes.parquet")
    truth = None
    if plant == "truth":
        ing = json.loads((run_dir / "ingest" / "manifest.json").read_text())
        ds_toml = Path(ing["inputs"]["dataset_toml"]["path"])
        tp = ds_toml.parent / "truth" / "planes.parquet"
        if not tp.is_file():
            raise DataError(f"{tp}: missing — `--plant truth` needs a synthetic dataset's truth")
        truth = pd.read_parquet(tp)
    return traj, planes, truth, man


def evaluate(
    x, y, yaw, h_t, roll_t, pitch_t, d1, d2, robot, contact, dt: float, height_scale_m=1.0
):
    """Pose, metrics and the wrench-based stability of a configuration history on the
    terrain (h_t, roll_t, pitch_t) along the path (x, y, yaw), the body riding its tyres
    (``contact``); the costs of eq 25 and eq 26 per step, the clearance error divided by
    ``height_scale_m`` as the PFC weighs it."""
    L = robot.width_m
    body = terrain_motion(x, y, yaw, h_t, roll_t, pitch_t, dt, robot.inertia_kg_m2, contact)
    p, R, a, omega, omega_dot = robot_motion(body["body"], d1, d2, L)
    f_r, eta_r = motion_wrench(R, a, omega, omega_dot, robot.mass_kg, robot.inertia_kg_m2)
    g1, g2, dg, beta = tipover_angles(f_r, eta_r, d1, d2, L)
    roll, pitch, _ = matrix_to_euler(R)
    h = clearance(d1, d2, L)
    dh = (h - robot.h_star_m) / height_scale_m
    cost_o = dh**2 + roll**2
    cost_s = dh**2 + (dg / np.where(np.abs(beta) > 1e-6, beta, 1e-6)) ** 2
    return {
        "h": h,
        "roll": roll,
        "pitch": pitch,
        "gamma1": g1,
        "gamma2": g2,
        "dgamma": dg,
        "beta": beta,
        "cost_orientation": cost_o,
        "cost_stability": cost_s,
        "orthonormal_error": float(np.abs(R @ np.transpose(R, (0, 2, 1)) - np.eye(3)).max()),
    }


def simulate_one(
    name: str, ctx: Context, plant: dict, robot, ccfg: ControllersConfig, preview: str = "oracle"
):
    """Closed loop of one controller; returns its time series (dict of arrays)."""
    ctrl = make_controller(name, ccfg, preview)
    d0 = np.asarray(robot.d0_m, dtype=float)
    ctrl.reset(ctx, d0)
    K = ctx.t.size
    d = np.empty((K, 2))
    u = np.zeros((K, 2))
    solve = np.zeros(K)
    d[0] = d0
    lo, hi = robot.stroke_min_m, robot.stroke_max_m
    for k in range(K):
        if k > 0:
            d[k] = d[k - 1] + ctx.T * u[k - 1]
        if name == "std":
            continue
        t0 = time.perf_counter()
        cmd = np.clip(ctrl.step(k, d[k]), -robot.u_max_m_s, robot.u_max_m_s)
        # Honour the stroke: no command that would leave it at the next step.
        cmd = (np.clip(d[k] + ctx.T * cmd, lo, hi) - d[k]) / ctx.T
        solve[k] = time.perf_counter() - t0
        u[k] = cmd
    ev = evaluate(
        plant["x"],
        plant["y"],
        plant["yaw"],
        plant["h"],
        plant["roll"],
        plant["pitch"],
        d[:, 0],
        d[:, 1],
        robot,
        ctx.contact,
        ctx.T,
        ccfg.pfc.height_scale_m,
    )
    cost = ev["cost_orientation"] if ctrl.objective == "orientation" else ev["cost_stability"]
    pts = getattr(ctrl, "coincident", None)
    coincident = [list(map(int, p)) for p in pts] if pts else [[] for _ in range(K)]
    return {
        "d1": d[:, 0],
        "d2": d[:, 1],
        "u1": u[:, 0],
        "u2": u[:, 1],
        **ev,
        "cost": cost,
        "solve_s": solve,
        "coincident": coincident,
    }


def summarise(series: dict[str, dict], robot) -> dict:
    out = {}
    for name, s in series.items():
        out[name] = {
            "dh_max_m": float(np.max(np.abs(s["h"] - robot.h_star_m))),
            "roll_max_deg": float(np.degrees(np.max(np.abs(s["roll"])))),
            "dgamma_max_deg": float(np.degrees(np.max(np.abs(s["dgamma"])))),
            "beta_min_deg": float(np.degrees(np.min(s["beta"]))),
            "u_max_abs_m_s": float(max(np.abs(s["u1"]).max(), np.abs(s["u2"]).max())),
            "solve_s_mean": float(np.mean(s["solve_s"])),
            "solve_s_median": float(np.median(s["solve_s"])),
            "solve_s_p99": float(np.quantile(s["solve_s"], 0.99)),
            "solve_s_max": float(np.max(s["solve_s"])),
        }
    if "std" in out:
        b0 = out["std"]["beta_min_deg"]
        for name in out:
            out[name]["stability_increment_pct"] = (
                100.0 * (out[name]["beta_min_deg"] / b0 - 1.0) if b0 > 0 else None
            )
    return out


def run_simulate(
    run_dir: Path | str,
    cfg: AamrConfig,
    ccfg: ControllersConfig,
    controllers: list[str] | None = None,
    plant: str = "estimate",
    window: tuple[float, float] | None = None,
    preview: str = "oracle",
    ceiling_dh_m: float | None = None,
) -> dict:
    """Simulate ``controllers`` (default: all) over the window; write RUN/simulate/.

    ``ceiling_dh_m``: also compute the stability ceiling (simulate.ceiling) for clearance
    errors up to that bound, stored in summary.json as ``ceiling``."""
    t_start = time.perf_counter()
    run_dir = Path(run_dir)
    names = list(controllers or CONTROLLERS)
    for n in names:
        if n not in CONTROLLERS:
            raise DataError(
                f"--controllers: unknown controller {n!r}; choose from {', '.join(CONTROLLERS)}"
            )
    if ceiling_dh_m is not None and not 0.0 < ceiling_dh_m < 1.0:
        raise DataError(f"--ceiling-cm: must be between 0 and 100 cm, got {ceiling_dh_m * 100:g}")
    traj, planes, truth, model_man = _load(run_dir, plant)
    planes = enveloped_planes(planes, cfg.contact.tyre_patch_m)
    if truth is not None:
        truth = enveloped_planes(truth, cfg.contact.tyre_patch_m)
    win = window or tuple(
        model_man.get("config", {}).get("window_l_m") or cfg.simulation.window_l_m
    )
    l_traj = traj.l.to_numpy()
    if l_traj[0] > win[0] or l_traj[-1] < win[1]:
        raise DataError(
            f"{run_dir / 'ingest' / 'trajectory.parquet'}: l spans "
            f"[{l_traj[0]:.2f}, {l_traj[-1]:.2f}] m, not the window "
            f"[{win[0]:g}, {win[1]:g}] m"
        )
    ok = planes.valid & (planes.l >= win[0] - 1e-9) & (planes.l <= win[1] + 1e-9)
    if ok.sum() < ((planes.l >= win[0] - 1e-9) & (planes.l <= win[1] + 1e-9)).sum():
        raise DataError(
            f"{run_dir / 'model' / 'planes.parquet'}: invalid planes inside the "
            f"window [{win[0]:g}, {win[1]:g}] m"
        )
    T = cfg.simulation.step_s
    keep = np.concatenate([[True], np.diff(l_traj) > 1e-9])
    t0, t1 = np.interp(win, l_traj[keep], traj.t.to_numpy()[keep])
    t_grid = t0 + np.arange(int(np.floor((t1 - t0) / T)) + 1) * T
    seen = terrain_along(t_grid, traj, planes)
    plant_terrain = terrain_along(t_grid, traj, truth) if truth is not None else seen
    ctx = Context(
        T=T,
        robot=cfg.robot,
        t=t_grid,
        l=seen["l"],
        yaw=seen["yaw"],
        preview_l=planes.l[planes.valid].to_numpy(),
        preview_h=planes.h[planes.valid].to_numpy(),
        preview_roll=planes.roll[planes.valid].to_numpy(),
        preview_pitch=planes.pitch[planes.valid].to_numpy(),
        preview_observed_at=planes.observed_at[planes.valid].to_numpy(),
        x=seen["x"],
        y=seen["y"],
        contact=cfg.contact,
    )
    series = {}
    timings = {}
    for n in names:
        ts = time.perf_counter()
        series[n] = simulate_one(n, ctx, plant_terrain, cfg.robot, ccfg, preview)
        timings[f"{n}_s"] = time.perf_counter() - ts
    summary = summarise(series, cfg.robot)
    ceiling = None
    if ceiling_dh_m is not None:
        ts = time.perf_counter()
        c = stability_ceiling(plant_terrain, T, cfg.robot, cfg.contact, ceiling_dh_m)
        timings["ceiling_s"] = time.perf_counter() - ts
        ceiling = {
            "beta_min_deg": float(np.degrees(c["beta_min_rad"])),
            "dh_max_m": ceiling_dh_m,
            "l_m": float(plant_terrain["l"][c["k"]]),
            "t_s": float(t_grid[c["k"]]),
            "lattice_m": c["grid_m"],
        }
    rows = []
    for n, s in series.items():
        df = pd.DataFrame(
            {
                "controller": n,
                "t": t_grid,
                "l": seen["l"],
                **{
                    k: s[k]
                    for k in (
                        "d1",
                        "d2",
                        "u1",
                        "u2",
                        "h",
                        "roll",
                        "pitch",
                        "gamma1",
                        "gamma2",
                        "dgamma",
                        "beta",
                        "cost",
                        "cost_orientation",
                        "cost_stability",
                        "solve_s",
                    )
                },
            }
        )
        df["coincident"] = s["coincident"]
        rows.append(df)
    with atomic_dir(run_dir / "simulate", force=True) as tmp:
        write_parquet(tmp / "timeseries.parquet", pd.concat(rows, ignore_index=True))
        timings["total_s"] = time.perf_counter() - t_start
        out = {
            "stage": "simulate",
            "controllers": summary,
            "window_l_m": list(win),
            "plant": plant,
            "preview": preview,
            "steps": int(t_grid.size),
            "step_s": T,
            "timings": timings,
        }
        if ceiling is not None:
            out["ceiling"] = ceiling
        write_json(tmp / "summary.json", out)
        write_json(
            tmp / "manifest.json",
            {
                "stage": "simulate",
                "inputs": {
                    f"{st}/{n}": sha256_file(run_dir / st / n)
                    for st, n in (("ingest", "trajectory.parquet"), ("model", "planes.parquet"))
                },
                "config": {
                    "aamr": to_plain(cfg),
                    "controllers": to_plain(ccfg),
                    "names": names,
                    "plant": plant,
                },
                "timings": timings,
                "packages": package_versions(),
                "orthonormal_error_max": max(s["orthonormal_error"] for s in series.values()),
            },
        )
    return out
