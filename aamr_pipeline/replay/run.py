"""`aamr replay`: the robot's loop as the log plays.

The dataset's INS records and laser scans arrive in time order (online.arrivals: a
record at its time, a scan once its last beam is measured). A cycle runs every T
(``[simulation] step_s``, 0.02 s) of log time:

1. registration: each scan whose last beam the INS has reached is registered
   (online.OnlineRegistration, ingest's core) and its returns go to the ground model;
2. ground update (every ``ground_update_s``): the grid rebuilt where new returns fell
   (ground.OnlineGround.update_ground, the model stage's estimator);
3. theta update: the planes over that ground refitted, and the window of planes ahead
   of the robot handed to the controller (enveloped by the tyres, as in simulate);
4. controller step (inside the analysed window): the controller decides on the planes
   known now (control.OnlinePFC and friends), the legs move d(k+1) = d(k) + T u(k).

The plant is the simulate stage's estimate plant: the plane under the robot as the
ground model holds it when the robot is there; Table 1 comes from simulate.evaluate.
``rate``: 1.0 plays in real time (a cycle waits for its instant), None as fast as it
goes (the real-time factor is reported).

Writes RUN/replay/: latency.parquet (one row per cycle: what each step took),
timeseries.parquet (simulate's columns), summary.json (Table 1's row, the latency
summary, the real-time factor, peak memory, the faults counted).
"""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path

import numpy as np
import pandas as pd

from ..config import AamrConfig, ControllersConfig
from ..errors import DataError
from ..io import atomic_dir, write_json, write_parquet
from ..rundir import RunDir
from .control import BodyState, online_context, online_controller
from .ground import OnlineGround
from .online import POSE, OnlineRegistration, scan_rows, scan_span

STEPS = ("registration", "ground", "theta", "controller")


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _arrival_stream(poses_t: np.ndarray, blocks, reg):
    """(kind, time, payload) in arrival order: poses at their times, scans at their last
    beam's time; the laser log is read block by block."""
    i, n = 0, poses_t.size
    for block in blocks:
        first, last = scan_span(block, reg)
        for k, scan in enumerate(scan_rows(block)):
            while i < n and poses_t[i] <= last[k]:
                yield POSE, float(poses_t[i]), i
                i += 1
            yield 1, float(last[k]), (scan, float(first[k]), float(last[k]))
    while i < n:
        yield POSE, float(poses_t[i]), i
        i += 1


def run_replay(
    dataset: Path | str,
    run_dir: Path | str,
    cfg: AamrConfig,
    ccfg: ControllersConfig,
    controller: str = "pfc-stability",
    rate: float | None = None,
    ground_update_s: float = 0.2,
    reach_m: float = 0.5,
    progress=None,
) -> dict:
    from ..ingest.run import (
        IngestOptions,
        open_sources,
        read_navigation,
        registration,
        trajectory_table,
    )
    from ..ingest.sources import iter_scans
    from ..simulate.run import evaluate, series_table, summarise, time_grid

    if rate is not None and not rate > 0:
        raise DataError(f"--rate {rate}: must be positive (or max)")
    dataset, root = Path(dataset), Path(run_dir)
    opts = IngestOptions()
    src = open_sources(dataset, opts)
    nav = read_navigation(src, cfg.ingest)
    reg = registration(src, nav, cfg.ingest, opts)
    plan = trajectory_table(nav, src, cfg.ingest).to_pandas()
    win = tuple(src.spec.analysis.window_l_m or cfg.simulation.window_l_m)
    T = cfg.simulation.step_s
    t_steps = time_grid(plan, win, T)
    K = t_steps.size
    from ..along import pose_at

    path = pose_at(t_steps, plan)
    ctx = online_context(t_steps, path["l"], path["x"], path["y"], path["yaw"], cfg)
    ctrl = online_controller(controller, ccfg)
    robot = cfg.robot
    d = np.empty((K, 2))
    u = np.zeros((K, 2))
    d[0] = np.asarray(robot.d0_m, dtype=float)
    plant = {k: np.full(K, np.nan) for k in ("h", "roll", "pitch")}
    body = BodyState(T, cfg.contact)
    ground = OnlineGround(plan, cfg, reach_m=reach_m)
    online = OnlineRegistration(reg)
    patch = cfg.contact.tyre_patch_m
    horizon = max(ccfg.pfc.horizon_orientation_s, ccfg.pfc.horizon_stability_s)
    N = int(round(horizon / T))

    p = nav.poses
    blocks = iter_scans(src.laser_path, src.spec.laser, src.laser_format, 200)
    stream = _arrival_stream(p.t, blocks, reg)
    waiting: deque = deque()
    rows: list[tuple] = []
    tally = {"scans": 0, "points": 0, "late_poses": 0, "ground_updates": 0}
    t_first = float(min(p.t[0], t_steps[0]))
    j0 = int(np.floor((t_first - t_steps[0]) / T))
    state = {"j": j0, "last_update": -np.inf, "reg_s": 0.0, "scans": 0}
    wall0 = time.perf_counter()

    def cycle(j: int) -> None:
        t_c = t_steps[0] + j * T
        k = j if 0 <= j < K else -1
        c0 = time.perf_counter()
        g_s = th_s = c_s = 0.0
        if ground.pending and t_c - state["last_update"] >= ground_update_s - 1e-9:
            a = time.perf_counter()
            up = ground.update_ground()
            b = time.perf_counter()
            ground.update_planes(up)
            g_s, th_s = b - a, time.perf_counter() - b
            state["last_update"] = t_c
            tally["ground_updates"] += 1
        if k >= 0:
            a = time.perf_counter()
            l_k = ctx.l[k]
            lo = int(np.searchsorted(ground.l, l_k - 1.0))
            hi = int(np.searchsorted(ground.l, ctx.l[min(k + N, K - 1)] + 1.0, side="right"))
            pv = ground.enveloped_at(lo, hi, patch)
            if pv["l"].size == 0:
                raise DataError(
                    f"{src.laser_path}: no ground is known around the robot at l = {l_k:.2f} m "
                    f"(t = {t_c:.2f} s) when the analysed window needs it"
                )
            ctx.set_preview(pv)
            q_k = np.array([np.interp(l_k, pv["l"], pv[c]) for c in ("h", "roll", "pitch")])
            ctx.state_back = body.advance(k, q_k)
            plant["h"][k], plant["roll"][k], plant["pitch"][k] = q_k
            b = time.perf_counter()
            th_s += b - a
            if k == 0:
                ctrl.reset(ctx, d[0])
                if hasattr(ctrl, "start"):
                    ctrl.start(d[0])  # the compiled kernels loaded, not timed
                b = time.perf_counter()
            if k > 0:
                d[k] = d[k - 1] + T * u[k - 1]
            cmd = np.clip(ctrl.step(k, d[k]), -robot.u_max_m_s, robot.u_max_m_s)
            u[k] = (np.clip(d[k] + T * cmd, robot.stroke_min_m, robot.stroke_max_m) - d[k]) / T
            c_s = time.perf_counter() - b
        ground.forget_behind(float(np.interp(t_c, plan.t, plan.l)))
        total = time.perf_counter() - c0 + state["reg_s"]
        rows.append((t_c, k, state["scans"], state["reg_s"], g_s, th_s, c_s, total, ground.held))
        state["reg_s"], state["scans"] = 0.0, 0

    def pace(t: float) -> None:
        if rate is not None:
            wait = wall0 + (t - t_first) / rate - time.perf_counter()
            if wait > 0:
                time.sleep(wait)

    def flush() -> None:
        while waiting and online.ready(waiting[0][2]):
            scan, first, _ = waiting.popleft()
            a = time.perf_counter()
            got = online.register(scan, first)
            ground.receive(got.points)
            state["reg_s"] += time.perf_counter() - a
            state["scans"] += 1
            tally["scans"] += 1
            tally["points"] += int(got.n_points)

    for kind, t, payload in stream:
        while t > t_steps[0] + state["j"] * T:
            pace(t_steps[0] + state["j"] * T)
            cycle(state["j"])
            state["j"] += 1
        if kind == POSE:
            online.receive_pose(float(p.t[payload]), p.position[payload], p.quat[payload])
        else:
            waiting.append(payload)
        flush()
    while state["j"] < K:
        pace(t_steps[0] + state["j"] * T)
        cycle(state["j"])
        state["j"] += 1
    wall = time.perf_counter() - wall0
    tally["late_poses"] = online.late_poses

    plant_terrain = {"x": ctx.x, "y": ctx.y, "yaw": ctx.yaw, **plant}
    series = {}
    for name, dd in ((controller, d), ("std", np.tile(np.asarray(robot.d0_m, float), (K, 1)))):
        ev = evaluate(plant_terrain, dd[:, 0], dd[:, 1], robot, cfg.contact, T, ccfg.pfc.height_scale_m)
        uu = u if name == controller else np.zeros((K, 2))
        series[name] = {
            "d1": dd[:, 0],
            "d2": dd[:, 1],
            "u1": uu[:, 0],
            "u2": uu[:, 1],
            **ev,
            "cost": ev["cost_orientation"] if "orientation" in name else ev["cost_stability"],
            "solve_s": np.zeros(K),
            "coincident": [[] for _ in range(K)],
        }
    lat = pd.DataFrame(
        rows,
        columns=[
            "t",
            "step",
            "scans",
            "registration_s",
            "ground_s",
            "theta_s",
            "controller_s",
            "cycle_s",
            "returns_held",
        ],
    )
    ctl = lat[lat.step >= 0]
    series[controller]["solve_s"] = ctl.controller_s.to_numpy()
    table = summarise(series, robot)
    summary = {
        "dataset": str(dataset),
        "controller": controller,
        "rate": "max" if rate is None else rate,
        "window_l_m": list(win),
        "controllers": table,
        "latency": latency_summary(lat, T),
        "real_time_factor": float((rows[-1][0] - rows[0][0] + T) / wall) if rows else None,
        "wall_s": wall,
        "peak_rss_mb": _peak_rss_mb(),
        "counts": tally | {"cycles": len(rows), "steps": K},
        "ground_update_s": ground_update_s,
    }
    rd = RunDir(root)
    root.mkdir(parents=True, exist_ok=True)
    with rd.lock(), atomic_dir(root / "replay", force=True) as tmp:
        write_parquet(tmp / "latency.parquet", lat)
        ts = pd.concat([series_table(n, ctx, s) for n, s in series.items()], ignore_index=True)
        write_parquet(tmp / "timeseries.parquet", ts)
        write_json(tmp / "summary.json", summary)
        write_parquet(
            tmp / "planes.parquet",
            pd.DataFrame(
                {
                    "l": ground.l,
                    "h": ground.h,
                    "roll": ground.roll,
                    "pitch": ground.pitch,
                    "valid": ground.valid,
                    "observed_at": ground.observed_at,
                }
            ),
        )
    return summary


def latency_summary(lat: pd.DataFrame, T: float) -> dict:
    """Median, p99 and max (ms) of each step over the cycles that ran it, and of the
    controller cycle (theta update + controller step) over the control steps; the
    cycles past their deadline T."""
    out = {}
    for s in STEPS:
        col = lat[f"{s}_s"]
        ran = col[col > 0] if s != "controller" else col[lat.step >= 0]
        out[s] = _stats(ran)
    ctl = lat[lat.step >= 0]
    out["controller_cycle"] = _stats(ctl.theta_s + ctl.controller_s)
    out["cycle"] = _stats(lat.cycle_s)
    out["deadline_ms"] = T * 1e3
    out["cycles_past_deadline"] = int((lat.cycle_s > T).sum())
    out["cycles"] = len(lat)
    return out


def _stats(v: pd.Series) -> dict:
    a = v.to_numpy(float)
    if a.size == 0:
        return {"n": 0, "median_ms": None, "p99_ms": None, "max_ms": None}
    return {
        "n": int(a.size),
        "median_ms": float(np.median(a) * 1e3),
        "p99_ms": float(np.quantile(a, 0.99) * 1e3),
        "max_ms": float(a.max() * 1e3),
    }
