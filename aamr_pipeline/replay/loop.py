"""The replay's loop: the log's arrivals in time order and a cycle every T of log time
(registration, the ground model's updates, theta, the controller step), each step
timed into latency.parquet's rows (the module docstring of replay.run tells the cycle
and the faults' rules)."""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..config import AamrConfig, ControllersConfig
from ..errors import DataError
from ..memory import rss_mb
from .control import BodyState, online_context, online_controller
from .latency import WAITED_S, CycleRows
from .online import POSE, OnlineRegistration, scan_rows, scan_span
from .scheduling import loop_priority, setup_frozen
from .worker import GroundWorker
from .worker import ground_processes as worker_count

if TYPE_CHECKING:
    from .view import ReplayView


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
        self._read_log(dataset, cfg)
        self.cfg, self.ccfg, self.name = cfg, ccfg, controller
        self._control_state(cfg, ccfg, controller)
        self.online = OnlineRegistration(self.reg, compiled=cfg.compute.kernels == "compiled")
        horizon = max(ccfg.pfc.horizon_orientation_s, ccfg.pfc.horizon_stability_s)
        self.N = int(round(horizon / self.T))
        self._ground_timing(ground_update_s, ground_latency_s)
        self.silence = laser_silence_s
        self._loop_state()
        self.ground = GroundWorker(
            self.plan, cfg, reach_m, with_dem, worker_count(ground_processes)
        )
        self.planes = self.ground.planes

    def _read_log(self, dataset: Path, cfg: AamrConfig) -> None:
        """The dataset's sources, navigation, registration and planned trajectory, and
        the analysed window of l."""
        from ..ingest.core import (
            IngestOptions,
            open_sources,
            read_navigation,
            registration,
            trajectory_table,
        )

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

    def _control_state(self, cfg: AamrConfig, ccfg: ControllersConfig, controller: str) -> None:
        """The control steps over the window, the controller and its context, and the
        robot's arrays (legs, commands, the plant's plane, the coincident points)."""
        from ..along import pose_at
        from ..simulate.core import time_grid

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

    def _ground_timing(self, ground_update_s: float, ground_latency_s: float | None) -> None:
        """An update due every ``ground_update_s``, its planes used ``ground_latency_s``
        (None: the period) after it starts: the cycles until then, the updates in flight."""
        T = self.T
        latency = ground_update_s if ground_latency_s is None else ground_latency_s
        if not (ground_update_s > 0 and latency >= ground_update_s - 1e-9):
            raise DataError(
                f"ground update every {ground_update_s:g} s, used {latency:g} s after it "
                "starts: the period must be positive and the latency at least the period"
            )
        self.due = ground_update_s - 1e-9
        self.delay = max(1, int(round(latency / T)))  # cycles from an update's start to use
        self.in_flight = max(1, int(np.ceil(latency / ground_update_s - 1e-9)))

    def _loop_state(self) -> None:
        """What the loop counts and holds between cycles."""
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
