"""`aamr replay`: the robot's loop as the log plays.

The dataset's INS records and laser scans arrive in time order (a record at its time,
a scan once its last beam is measured, online.arrivals' rule). A cycle runs every T
(``[simulation] step_s``, 0.02 s) of log time, after every arrival up to its instant:

1. registration: each scan whose last beam the INS has reached is registered
   (online.OnlineRegistration, ingest's core) and its returns are handed to the ground
   model, which runs in a process of its own (worker.GroundWorker);
2. ground update, there: every ``ground_update_s`` (when returns have arrived) an
   update starts with the returns received before it (ground.OnlineGround: the model
   stage's estimator over the ground the new returns reach, the planes refitted on it);
   its planes are used from the cycle ``ground_latency_s`` after it started, every
   time, whatever the machine's speed (the cycle waits for it if it is late, counted);
3. theta update: the planes published merged into the planes known, and the window of
   planes ahead of the robot handed to the controller (enveloped by the tyres, as in
   simulate);
4. controller step (inside the analysed window): the controller decides on the planes
   known now (control.OnlinePFC and friends), the legs move d(k+1) = d(k) + T u(k).

The plant is the simulate stage's estimate plant: the plane under the robot as the
ground model holds it when the robot is there; Table 1 comes from simulate.evaluate.
``rate``: 1.0 plays in real time (a cycle waits for its instant), None as fast as it
goes (the real-time factor is reported).

Faults, each by a rule (docs/replay.md): an INS record not newer than the last one is
dropped and counted; a scan waits for the INS to reach its last beam, and a scan still
waiting when the INS jumps past a gap loses the beams in the gap (ingest's rule); when
the laser stops, the ground known holds and the controller goes on with the planes
known, the last one held beyond (the sensor preview's rule), and the steps without a
new scan for ``laser_silence_s`` are counted.

Writes RUN/replay/ (under a temporary name, renamed when complete): latency.parquet
(one row per cycle: what each step took, the ground model's on the cycle its update
was used from), timeseries.parquet (simulate's columns, the
controller and std), planes.parquet (theta(l) as known at the end), recording.rrd, and
summary.json (Table 1's rows, the latency summary, the real-time factor, peak memory,
the faults counted).
"""

from __future__ import annotations

import gc
import time
from collections import deque
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ..config import AamrConfig, ControllersConfig
from ..errors import DataError
from ..io import atomic_dir, write_json, write_parquet
from ..memory import peak_rss_mb, rss_mb
from ..results import ReplayResult
from ..rundir import RunDir
from .control import BodyState, online_context, online_controller
from .online import POSE, OnlineRegistration, scan_rows, scan_span
from .worker import GroundWorker, check_ground_processes
from .worker import ground_processes as worker_count

if TYPE_CHECKING:
    from .view import ReplayView

# The steps timed: in the loop (registration, theta, controller) and in the ground
# model's process, per update (ground, refit, update: the whole of it, wait: how long
# the loop waited for it when it was due).
STEPS = ("registration", "ground", "refit", "update", "wait", "theta", "controller")
REPORTED = STEPS + ("controller_cycle", "cycle", "view")  # the console's and the bench's rows
LATENCY_COLUMNS = (
    "t",
    "step",
    "scans",
    "registration_s",
    "ground_s",
    "refit_s",
    "update_s",
    "wait_s",
    "theta_s",
    "controller_s",
    "cycle_s",
    "returns_held",
    "rss_mb",
    "ground_rss_mb",
    "view_s",
)
WAITED_S = 1e-3  # a wait longer than this counts (updates_waited_for)


class CycleRows:
    """latency.parquet's rows as the loop writes them, in blocks of float64 (8 bytes a
    figure: the record of a 1 km run is 6 MB, not the 30 MB of a tuple per cycle)."""

    BLOCK = 4096
    INTEGER = ("step", "scans", "returns_held")

    def __init__(self) -> None:
        self._blocks: list[np.ndarray] = []
        self._n = 0  # rows written in the last block

    def append(self, row: tuple) -> None:
        if not self._blocks or self._n == self.BLOCK:
            self._blocks.append(np.empty((self.BLOCK, len(LATENCY_COLUMNS))))
            self._n = 0
        self._blocks[-1][self._n] = row
        self._n += 1

    def __len__(self) -> int:
        return (len(self._blocks) - 1) * self.BLOCK + self._n if self._blocks else 0

    def frame(self) -> pd.DataFrame:
        width = len(LATENCY_COLUMNS)
        a = np.concatenate(self._blocks)[: len(self)] if self._blocks else np.empty((0, width))
        df = pd.DataFrame(a, columns=list(LATENCY_COLUMNS))
        return df.astype({c: np.int64 for c in self.INTEGER})


def arrival_stream(poses_t: np.ndarray, blocks, reg):
    """(kind, time, payload) in arrival order: poses at their times, scans at their last
    beam's time; the laser log is read block by block (memory does not grow with it)."""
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


class Replay:
    """One replay: the sources, the online stages, the controller and what they log."""

    def __init__(
        self,
        dataset: Path,
        cfg: AamrConfig,
        ccfg: ControllersConfig,
        controller: str,
        ground_update_s: float,
        reach_m: float,
        laser_silence_s: float = 1.0,
        with_dem: bool = False,
        ground_latency_s: float | None = None,
        ground_processes: int | None = None,
    ):
        from ..along import pose_at
        from ..ingest.core import (
            IngestOptions,
            open_sources,
            read_navigation,
            registration,
            trajectory_table,
        )
        from ..simulate.core import time_grid

        opts = IngestOptions()
        self.src = src = open_sources(dataset, opts)
        self.nav = read_navigation(src, cfg.ingest)
        self.reg = registration(src, self.nav, cfg.ingest, opts)
        self.plan = trajectory_table(self.nav, src, cfg.ingest).to_pandas()
        self._plan_t = self.plan["t"].to_numpy(float)
        self._plan_l = self.plan["l"].to_numpy(float)
        win = src.spec.analysis.window_l_m or cfg.simulation.window_l_m
        if win is None:
            raise DataError(
                f"{src.ds.toml}: analysis.window_l_m is not set: the replay runs the robot "
                "over a window of l that it cannot know before the log has played (set it "
                "there or as [simulation] window_l_m)"
            )
        self.window = tuple(win)
        self.cfg, self.ccfg, self.name = cfg, ccfg, controller
        self.T = T = cfg.simulation.step_s
        self.t_steps = time_grid(self.plan, self.window, T)
        K = self.K = self.t_steps.size
        path = pose_at(self.t_steps, self.plan)
        self.ctx = online_context(self.t_steps, path["l"], path["x"], path["y"], path["yaw"], cfg)
        self.ctrl = online_controller(controller, ccfg)
        self.d = np.empty((K, 2))
        self.u = np.zeros((K, 2))
        self.d[0] = np.asarray(cfg.robot.d0_m, dtype=float)
        self.plant = {k: np.full(K, np.nan) for k in ("h", "roll", "pitch")}
        # The PFC's coincident points (step offsets) of every step, -1 past the last: a
        # row of int32 a step (68 bytes; a list of ints a step had been 120).
        self.coincident = np.full((K, ccfg.pfc.max_points + 1), -1, dtype=np.int32)
        self.body = BodyState(T, cfg.contact)
        self.online = OnlineRegistration(self.reg, compiled=cfg.compute.kernels == "compiled")
        horizon = max(ccfg.pfc.horizon_orientation_s, ccfg.pfc.horizon_stability_s)
        self.N = int(round(horizon / T))
        latency = ground_update_s if ground_latency_s is None else ground_latency_s
        if not (ground_update_s > 0 and latency >= ground_update_s - 1e-9):
            raise DataError(
                f"ground update every {ground_update_s:g} s, used {latency:g} s after it "
                "starts: the period must be positive and the latency at least the period"
            )
        self.due = ground_update_s - 1e-9
        self.delay = max(1, int(round(latency / T)))  # cycles from an update's start to use
        self.in_flight = max(1, int(np.ceil(latency / ground_update_s - 1e-9)))
        self.silence = laser_silence_s
        self.rows = CycleRows()
        self.tally = {
            "scans": 0,
            "points": 0,
            "late_poses": 0,
            "ground_updates": 0,
            "updates_waited_for": 0,
            "steps_without_laser": 0,
        }
        self.waiting: deque = deque()
        self.jobs: deque = deque()  # (update id, the cycle it is used from), in order
        self.arrived = False  # returns registered since the last update started
        self.last_update = -np.inf
        self.last_scan_t = -np.inf
        self.reg_s, self.scans = 0.0, 0
        self.tail_s = 0.0  # the wait for the last updates after the last cycle
        self.view: ReplayView | None = None
        self.scheduling = "normal"  # the loop's policy while it played (loop_priority)
        self.ground = GroundWorker(
            self.plan, cfg, reach_m, with_dem, worker_count(ground_processes)
        )
        self.planes = self.ground.planes

    def __enter__(self) -> Replay:
        return self

    def __exit__(self, *exc) -> None:
        self.ground.close()

    # ------------------------------------------------------------------ arrivals
    def receive(self, kind: int, payload) -> None:
        if kind == POSE:
            p = self.nav.poses
            self.online.receive_pose(float(p.t[payload]), p.position[payload], p.quat[payload])
        else:
            self.waiting.append(payload)
        self._register_ready()

    def _register_ready(self, final: bool = False) -> None:
        while self.waiting and (final or self.online.ready(self.waiting[0][2])):
            scan, first, last = self.waiting.popleft()
            a = time.perf_counter()
            got = self.online.register(scan, first)
            self.ground.receive(got.points)
            self.reg_s += time.perf_counter() - a
            self.scans += 1
            self.last_scan_t = last
            self.arrived |= got.n_points > 0
            self.tally["scans"] += 1
            self.tally["points"] += int(got.n_points)
            if self.view is not None:
                self.view.scans(last, got.points)

    def l_at(self, t: float) -> float:
        return float(np.interp(t, self._plan_t, self._plan_l))

    # ------------------------------------------------------------------ one cycle
    def cycle(self, j: int) -> None:
        T, K, ctx = self.T, self.K, self.ctx
        t_c = self.t_steps[0] + j * T
        k = j if 0 <= j < K else -1
        c0 = time.perf_counter()
        g_s = r_s = busy = wait = th_s = c_s = 0.0
        grid = shown = None
        if self.jobs and j >= self.jobs[0][1]:  # the update due now, in use
            a = time.perf_counter()
            res, wait = self.ground.result()
            g_s, r_s, busy = res.ground_s, res.refit_s, res.busy_s
            self.tally["updates_waited_for"] += wait > WAITED_S
            self.jobs.popleft()
            th_s += time.perf_counter() - a - wait
            grid = res.dem
        start = None
        free = len(self.jobs) < self.in_flight
        if free and self.arrived and t_c - self.last_update >= self.due:
            self.tally["ground_updates"] += 1
            start = self.tally["ground_updates"]
            self.jobs.append((start, j + self.delay))
            self.last_update, self.arrived = t_c, False
        if k >= 0:
            a = time.perf_counter()
            q_k, pv = self._preview(k, t_c)
            b = time.perf_counter()
            th_s += b - a
            if k == 0:
                self.ctrl.reset(ctx, self.d[0])
                b = time.perf_counter()
            self._control(k)
            c_s = time.perf_counter() - b
            if t_c - self.last_scan_t > self.silence:
                self.tally["steps_without_laser"] += 1
            shown = q_k, pv
        self.ground.send(self.l_at(t_c), start)  # the cycle's returns, and the update
        total = time.perf_counter() - c0 + self.reg_s
        # The view after the cycle's work (as a robot sends its telemetry after its
        # command), timed on its own: the grid and the step drawn took 2-11 ms.
        view_s = 0.0
        if self.view is not None:
            a = time.perf_counter()
            if grid is not None:
                self.view.at(t_c, self.l_at(t_c))
                self.view.ground(grid)
            if shown is not None:
                lat = {"registration": self.reg_s, "theta": th_s, "controller": c_s}
                self._show(k, t_c, *shown, lat | {"ground": g_s + r_s})
            view_s = time.perf_counter() - a
        g = self.ground
        self.rows.append(
            (t_c, k, self.scans, self.reg_s, g_s, r_s, busy, wait, th_s, c_s, total, g.held)
            + (rss_mb(), g.rss_mb, view_s)
        )
        self.reg_s, self.scans = 0.0, 0

    def warm_up(self) -> None:
        """The registration's and the controller's compiled kernels loaded (a beam
        registered, a PFC step on flat ground, their results discarded) before the loop
        starts, as a robot does when it starts."""
        self.online.warm_up()
        if not hasattr(self.ctrl, "start"):
            return
        ctx, d0 = self.ctx, self.d[0]
        far = ctx.l[min(self.N + 2, self.K - 1)] + 1.0
        l = np.linspace(ctx.l[0] - 1.0, far, 64)
        flat = np.zeros_like(l)
        ctx.set_preview(
            {"l": l, "h": flat, "roll": flat, "pitch": flat, "observed_at": flat - np.inf}
        )
        self.ctrl.reset(ctx, d0)
        self.ctrl.start(d0)
        empty = np.zeros(0)
        ctx.set_preview(
            {"l": empty, "h": empty, "roll": empty, "pitch": empty, "observed_at": empty}
        )

    def _preview(self, k: int, t_c: float):
        """The planes known now over the robot's horizon, handed to the controller; the
        plane under the robot (the plant's, and the body's state advanced on it)."""
        ctx, planes = self.ctx, self.planes
        l_k = ctx.l[k]
        lo = int(np.searchsorted(planes.l, l_k - 1.0))
        far = ctx.l[min(k + self.N + 2, self.K - 1)] + 1.0
        hi = int(np.searchsorted(planes.l, far, side="right"))
        pv = planes.enveloped_at(lo, hi, self.cfg.contact.patch_m())
        if pv["l"].size == 0:
            raise DataError(
                f"{self.src.laser_path}: no ground is known around the robot at l = "
                f"{l_k:.2f} m (t = {t_c:.2f} s) when the analysed window needs it"
            )
        ctx.set_preview(pv)
        q_k = np.array([np.interp(l_k, pv["l"], pv[c]) for c in ("h", "roll", "pitch")])
        ctx.state_back = self.body.advance(k, q_k)
        self.plant["h"][k], self.plant["roll"][k], self.plant["pitch"][k] = q_k
        return q_k, pv

    def _control(self, k: int) -> None:
        r, T, d, u = self.cfg.robot, self.T, self.d, self.u
        if k > 0:
            d[k] = d[k - 1] + T * u[k - 1]
        cmd = np.clip(self.ctrl.step(k, d[k]), -r.u_max_m_s, r.u_max_m_s)
        u[k] = (np.clip(d[k] + T * cmd, r.stroke_min_m, r.stroke_max_m) - d[k]) / T
        pts = getattr(self.ctrl, "coincident", None)
        if pts:
            self.coincident[k, : pts[-1].size] = pts[-1]
            pts.clear()  # kept here: the PFC's own list of every step's grew with the run

    def coincident_at(self, k: int) -> np.ndarray:
        """The coincident points (step offsets) of step k (none off the PFC)."""
        row = self.coincident[k]
        return row[row >= 0].astype(np.int64)

    def _show(self, k: int, t_c: float, q_k, pv, latency: dict) -> None:
        from ..robot.model import pose, relative_roll

        ctx, d, L = self.ctx, self.d[k], self.cfg.robot.width_m
        assert self.view is not None  # shown only with a view
        assert ctx.x is not None and ctx.y is not None  # online_context's path
        self.view.at(t_c, float(ctx.l[k]))
        p, R = pose(ctx.x[k], ctx.y[k], ctx.yaw[k], q_k[0], q_k[1], q_k[2], d[0], d[1], L)
        ahead = pv["l"] >= ctx.l[k]
        xy = np.interp(pv["l"][ahead], ctx.l, ctx.x), np.interp(pv["l"][ahead], ctx.l, ctx.y)
        strip = np.column_stack([xy[0], xy[1], pv["h"][ahead]])
        cp = None
        if (n := self.coincident_at(k)).size:
            idx = np.minimum(k + n, self.K - 1)
            hh = np.interp(ctx.l[idx], pv["l"], pv["h"])
            cp = np.column_stack([ctx.x[idx], ctx.y[idx], hh])
        self.view.step(
            k,
            (p, R),
            d,
            strip,
            cp,
            latency,
        )
        self.view.series(float(np.degrees(q_k[1] + relative_roll(d[0], d[1], L))), d)

    # ------------------------------------------------------------------ the whole log
    def play(self, rate: float | None, realtime: bool = True) -> float:
        """Every arrival and cycle of the log; returns the wall time it took (in real
        time at a real-time priority where allowed, unless not ``realtime``)."""
        from ..ingest.sources import iter_scans

        src, T = self.src, self.T
        p = self.nav.poses
        blocks = iter_scans(src.laser_path, src.spec.laser, src.laser_format, 200)
        t0 = self.t_steps[0]
        t_first = float(min(p.t[0], t0))
        j = int(np.floor((t_first - t0) / T))
        self.warm_up()
        with setup_frozen(), loop_priority(realtime and rate is not None) as self.scheduling:
            if self.scheduling == "fifo":
                self.ground.share_fairly()
            return self._play(rate, blocks, t0, t_first, j)

    def _play(self, rate, blocks, t0: float, t_first: float, j: int) -> float:
        T, p = self.T, self.nav.poses
        wall0 = time.perf_counter()

        def run_cycle(j: int) -> None:
            if rate is not None:
                wait = wall0 + (t0 + j * T - t_first) / rate - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            self.cycle(j)

        for kind, t, payload in arrival_stream(p.t, blocks, self.reg):
            while t > t0 + j * T:
                run_cycle(j)
                j += 1
            self.receive(kind, payload)
        self._register_ready(final=True)
        while j < self.K:
            run_cycle(j)
            j += 1
        tail = time.perf_counter()
        for _ in self.jobs:  # the updates in progress, to their end (planes.parquet)
            self.ground.result()
        if self.arrived:  # and the returns after it
            self.ground.send(self.l_at(t0 + j * T), self.tally["ground_updates"] + 1)
            self.ground.result()
        self.tail_s = time.perf_counter() - tail
        self.tally["late_poses"] = self.online.late_poses
        return time.perf_counter() - wall0

    # ------------------------------------------------------------------ results
    def results(self, wall: float, rate, folder: Path) -> tuple[dict, dict[str, pd.DataFrame]]:
        """The summary and the tables of the replay; timeseries.parquet is written into
        ``folder`` a chunk of steps at a time (simulate.evaluate_chunks), so that a long
        run's evaluation does not hold every step's figures at once."""
        from types import SimpleNamespace

        from ..io import ChunkedParquetWriter
        from ..rundir import TIMESERIES, conform
        from ..simulate.core import evaluate_chunks, series_table, summarise

        cfg, ccfg, K, T, ctx = self.cfg, self.ccfg, self.K, self.T, self.ctx
        robot = cfg.robot
        plant = {"x": ctx.x, "y": ctx.y, "yaw": ctx.yaw, **self.plant}
        lat = self.rows.frame()
        steps = lat[lat.step >= 0]
        series = {}  # Table 1's columns of every step (summarise), not the whole table
        d0 = np.tile(np.asarray(robot.d0_m, float), (K, 1))
        with ChunkedParquetWriter(folder / "timeseries.parquet", TIMESERIES) as out:
            for name, dd, uu in ((self.name, self.d, self.u), ("std", d0, np.zeros((K, 2)))):
                objective = (
                    "orientation" if name.endswith("orientation") or name == "std" else "stability"
                )
                solve = steps.controller_s.to_numpy() if name == self.name else np.zeros(K)
                kept: dict[str, list] = {c: [] for c in ("h", "roll", "dgamma", "beta")}
                for a, b, ev in evaluate_chunks(
                    plant,
                    dd[:, 0],
                    dd[:, 1],
                    robot,
                    cfg.contact,
                    T,
                    ccfg.pfc.height_scale_m,
                    ctx.path_terms,
                ):
                    rows = {
                        "d1": dd[a:b, 0],
                        "d2": dd[a:b, 1],
                        "u1": uu[a:b, 0],
                        "u2": uu[a:b, 1],
                        **ev,
                        "cost": ev[f"cost_{objective}"],
                        "solve_s": solve[a:b],
                        "coincident": [
                            self.coincident_at(k).tolist() if name == self.name else []
                            for k in range(a, b)
                        ],
                    }
                    at = SimpleNamespace(t=ctx.t[a:b], l=ctx.l[a:b])
                    out.write(conform(series_table(name, at, rows), TIMESERIES))
                    for c, v in kept.items():
                        v.append(ev[c])
                series[name] = {c: np.concatenate(v) for c, v in kept.items()} | {
                    "u1": uu[:, 0],
                    "u2": uu[:, 1],
                    "solve_s": solve,
                }
        span = (lat.t.iloc[-1] - lat.t.iloc[0] + T) if len(lat) else 0.0
        # The kernel's high-water mark and the resident set sampled each cycle are both
        # read from its per-CPU counters, each within a few dozen pages: the peak is no
        # less than any sample.
        sampled = float(lat.rss_mb.max()) if len(lat) else float("nan")
        loop_peak = max(peak_rss_mb(), sampled) if np.isfinite(sampled) else peak_rss_mb()
        summary = {
            "dataset": str(self.src.ds.toml.parent),
            "controller": self.name,
            "rate": "max" if rate is None else rate,
            "window_l_m": list(self.window),
            "compare_with_paper": self.src.spec.analysis.compare_with_paper,
            "controllers": summarise(series, robot),
            "latency": latency_summary(lat, T),
            "log_s": span,
            "wall_s": wall,
            "real_time_factor": span / wall if wall > 0 else None,
            "loop_real_time_factor": loop_rtf(span, wall, lat, self.tail_s, rate),
            "peak_rss_mb": loop_peak + self.ground.peak_rss_mb,
            "peak_rss_mb_loop": loop_peak,
            "peak_rss_mb_ground": self.ground.peak_rss_mb,
            "ground_start_s": self.ground.start_s,
            "ground_processes": self.ground.processes,
            "ground_update_s": self.due + 1e-9,
            "ground_latency_s": self.delay * T,
            "loop_scheduling": self.scheduling,
            "counts": self.tally | {"cycles": len(self.rows), "steps": K},
        }
        g = self.planes
        tables = {
            "latency.parquet": lat,
            "planes.parquet": pd.DataFrame(
                {
                    "l": g.l,
                    "h": g.h,
                    "roll": g.roll,
                    "pitch": g.pitch,
                    "valid": g.valid,
                    "observed_at": g.observed_at,
                }
            ),
        }
        return summary, tables


LOOP_PRIORITY = 10  # SCHED_FIFO priority of the loop in real time (1-99)


@contextmanager
def loop_priority(real_time: bool):
    """The loop's thread at a real-time priority (SCHED_FIFO) while it plays in real
    time, where the system allows it (root or CAP_SYS_NICE; else it keeps its own),
    as a robot's control loop runs. Yields the policy in use ("fifo" or "normal").

    On one core the ground model's process (SCHED_IDLE) still took a whole scheduler
    tick from the loop now and then: in one replay in three, 4 ms were added to a third
    of the controller steps (the step's thread time 1 ms, its wall time 5 ms), while
    an update ran. Under SCHED_FIFO the loop runs whenever it is ready. The kernel
    keeps 5 % of each second for other tasks (sched_rt_runtime_us); processes started
    meanwhile do not inherit the priority (SCHED_RESET_ON_FORK). At --rate max the loop
    keeps its own: there it waits for the ground model, it has no deadline."""
    import os

    before = os.sched_getscheduler(0), os.sched_getparam(0)
    policy = "normal"
    if real_time and hasattr(os, "SCHED_FIFO"):
        try:
            flags = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, flags, os.sched_param(LOOP_PRIORITY))
            policy = "fifo"
        except OSError:
            pass
    try:
        yield policy
    finally:
        if policy == "fifo":
            os.sched_setscheduler(0, before[0], before[1])


@contextmanager
def setup_frozen():
    """The objects made before the loop (the log's arrays, the configuration, the
    modules) moved out of the garbage collector's generations while it runs: a full
    collection among them took 47-70 ms, two or three deadlines, and one could fall in
    any cycle; after gc.freeze a collection scans only what the loop has made since."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


# --rate: a thousandth of real time (a 15 s log in four hours) to ten thousand times it;
# beyond, the loop's clock arithmetic leaves the platform's time range.
MIN_RATE, MAX_RATE = 1e-3, 1e4


def run_replay(
    dataset: Path | str,
    run_dir: Path | str,
    cfg: AamrConfig,
    ccfg: ControllersConfig,
    controller: str = "pfc-stability",
    rate: float | None = None,
    ground_update_s: float = 0.2,
    ground_latency_s: float | None = 0.4,
    reach_m: float = 1.0,
    realtime: bool = True,
    live: str | None = None,
    record: bool = True,
    on_live=None,
    serve=None,
    ground_processes: int | None = None,
    on_start=None,
) -> ReplayResult:
    """Replay ``dataset`` into ``run_dir``/replay/; returns the summary (summary.json).
    ``live``: None, "view" (a viewer spawned) or "web" (the web viewer served);
    ``ground_update_s``: an update of the ground model starts this often;
    ``ground_latency_s`` (None: the period): its planes are used this long after it
    started, two updates in flight by default (docs/replay.md); ``realtime``: in real
    time the loop runs at SCHED_FIFO where allowed (loop_priority). ``on_live(url)`` is told the web
    viewer's address when it serves; ``serve(url)``, with ``live`` "web", is called once
    the outputs are in place, while the recording is still served (it returns when the
    user is done). ``ground_processes``: the ground model's processes (None: two on two
    processors or more, worker.ground_processes), the same planes with any number.
    ``on_start()`` is called once the inputs are read and checked, as the loop starts."""
    from ..control.registry import check_names
    from .view import ReplayView, check_live

    check_live(live)
    if rate is not None and not MIN_RATE <= rate <= MAX_RATE:
        raise DataError(
            f"--rate {rate:g}: a factor of real time from {MIN_RATE:g} to {MAX_RATE:g} (or max)"
        )
    check_ground_processes(ground_processes)
    try:
        check_names([controller])
    except ValueError as err:
        raise DataError(f"--controller: {err}") from None
    dataset, root = Path(dataset), Path(run_dir)
    shown = bool(record or live)
    # The run directory made if need be and locked; one this replay made is removed if
    # it fails (a file in its place refused with one message).
    with RunDir(root).transaction():
        rp = Replay(
            dataset,
            cfg,
            ccfg,
            controller,
            ground_update_s,
            reach_m,
            with_dem=shown,
            ground_latency_s=ground_latency_s,
            ground_processes=ground_processes,
        )
        with rp, atomic_dir(root / "replay", force=True) as tmp:
            if shown:
                t0 = float(rp.plan.t.iloc[0])
                rp.view = ReplayView(tmp / "recording.rrd", controller, live, cfg.robot.width_m, t0)
                if live == "web" and on_live is not None:
                    on_live(rp.view.web_url)
            if on_start is not None:
                on_start()
            wall = rp.play(rate, realtime)
            summary, tables = rp.results(wall, rate, tmp)
            for name, df in tables.items():
                write_parquet(tmp / name, df)
            write_json(tmp / "summary.json", summary)
            if rp.view is not None:
                rp.view.close(summary_markdown(summary), disconnect=live != "web")
    if live == "web":
        assert rp.view is not None  # a live replay is shown
        try:
            if serve is not None:
                serve(rp.view.web_url)
        finally:
            rp.view.disconnect()
    return ReplayResult.of(summary)


def summary_markdown(s: dict) -> str:
    lat = s["latency"]
    rows = "\n".join(
        f"| {k} | {v['median_ms']:.2f} | {v['p99_ms']:.2f} | {v['max_ms']:.2f} |"
        for k, v in lat.items()
        if isinstance(v, dict) and v.get("n")
    )
    c = s["controllers"][s["controller"]]
    return (
        f"# replay of {s['dataset']} ({s['controller']})\n\n"
        f"dh max {c['dh_max_m'] * 100:.2f} cm, roll max {c['roll_max_deg']:.2f} deg, "
        f"dgamma max {c['dgamma_max_deg']:.2f} deg, beta min {c['beta_min_deg']:.2f} deg\n\n"
        f"| step | median ms | p99 ms | max ms |\n|---|---|---|---|\n{rows}\n\n"
        f"cycles past the {lat['deadline_ms']:.0f} ms deadline: {lat['cycles_past_deadline']} "
        f"of {lat['cycles']}; real-time factor {s['real_time_factor']:.1f}"
        + (
            f" (the loop alone {s['loop_real_time_factor']:.1f})"
            if s.get("loop_real_time_factor")
            else ""
        )
        + "\n"
    )


def loop_rtf(log_s: float, wall_s: float, lat: pd.DataFrame, tail_s: float, rate) -> float | None:
    """At ``--rate max``: the real-time factor of the loop's own work, its waits for
    the ground model taken out (those in the cycles and the last updates' after them):
    how fast the replay would go with a ground model that never kept it waiting. None
    at a finite rate (the loop sleeps between cycles there)."""
    own = wall_s - float(lat["wait_s"].sum()) - tail_s if len(lat) else 0.0
    return log_s / own if rate is None and own > 0 else None


def latency_summary(lat: pd.DataFrame, T: float) -> dict:
    """Median, p99 and max (ms) of each step over the cycles that ran it (the ground
    model's steps over the cycles an update was used from), and of the controller cycle
    (theta update + controller step) over the control steps; the cycles past their
    deadline T (a cycle's time includes its wait for the ground model)."""
    out: dict = {}
    used = lat.update_s > 0
    for s in STEPS:
        col = lat[f"{s}_s"]
        if s == "controller":
            ran = col[lat.step >= 0]
        elif s in ("ground", "refit", "update", "wait"):
            ran = col[used]
        else:
            ran = col[col > 0]
        out[s] = _stats(ran)
    ctl = lat[lat.step >= 0]
    out["controller_cycle"] = _stats(ctl.theta_s + ctl.controller_s)
    out["cycle"] = _stats(lat.cycle_s)
    out["view"] = _stats(lat.view_s[lat.view_s > 0])  # after the cycle (none without one)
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
