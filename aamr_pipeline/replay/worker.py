"""The ground model in a process of its own, off the controller's path.

A robot's mapping runs beside its control loop, not inside it: an update of the ground
grid takes 10-150 ms over the corridor it redoes, longer than a 20 ms cycle. The replay
hands the registered returns to a worker process (:class:`GroundWorker`), which holds
them and runs the updates (replay.ground.OnlineGround: the model stage's estimator and
the planes refitted on its grid); the loop goes on with the planes it knows.

What the controller knows does not depend on the machine's speed (a logical execution
time): an update starts at a cycle with the returns received before it and its planes
are used from the cycle ``delay`` cycles later, every time. If the worker is not done by
then, that cycle waits for it (counted and timed: at ``--rate 1.0`` a missed deadline of
the ground model, at ``--rate max`` the loop outrunning it). So a replay's Table 1 is
the same at any rate and on any machine.

The worker runs at a lower priority (SCHED_IDLE, else ``nice`` +10), so that on one
core the control loop comes first and the ground model takes the time in between;
``AAMR_REPLAY_GROUND_PRIORITY=normal`` keeps it at the normal policy, for a machine whose
other work would starve it (a host kept busy by other jobs).
"""

from __future__ import annotations

import os
import pickle
import queue
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Connection

import numpy as np

from ..config import AamrConfig
from ..errors import AamrError
from ..memory import peak_rss_mb, rss_mb
from ..robot.contact import enveloped

NICE = 10  # the worker's priority below the loop's
# Fault injection: seconds added to every update (a slower machine's ground model), to
# see the loop wait for it (docs/replay.md).
DELAY_ENV = "AAMR_REPLAY_GROUND_DELAY_S"
# "normal": the worker is not lowered below the other tasks (default "idle").
PRIORITY_ENV = "AAMR_REPLAY_GROUND_PRIORITY"

PLANE_COLUMNS = ("h", "roll", "pitch", "valid", "observed_at")


@dataclass
class KnownPlanes:
    """theta(l) as the loop knows it: the planes published by the ground model so far
    (NaN and not valid where no update has reached)."""

    l: np.ndarray
    h: np.ndarray = field(init=False)
    roll: np.ndarray = field(init=False)
    pitch: np.ndarray = field(init=False)
    valid: np.ndarray = field(init=False)
    observed_at: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = self.l.size
        self.h, self.roll, self.pitch = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
        self.valid = np.zeros(n, dtype=bool)
        self.observed_at = np.full(n, np.nan)
        # (lo, patch, valid indices from lo, their envelope): enveloped_at
        self._env: tuple[int, float, np.ndarray, np.ndarray] | None = None

    def apply(self, lo: int, values: dict[str, np.ndarray]) -> None:
        """The planes [lo, lo + len) as an update left them."""
        for name in PLANE_COLUMNS:
            v = values[name]
            getattr(self, name)[lo : lo + v.size] = v
        self._env = None

    def enveloped_at(self, lo: int, hi: int, patch_m: float) -> dict[str, np.ndarray]:
        """The valid planes with index in [lo, hi) as the tyres pass them on
        (along.enveloped_planes on that stretch: l, h, roll, pitch, observed_at).

        The envelope is taken once, from ``lo`` over every valid plane known ahead, and
        reused while no update changes the planes and ``lo`` does not go back (a cycle
        between two updates slices it): a tyre's patch is a few centimetres, so on the
        stretch a caller samples (its window less the patch at either end) the values
        are those of the envelope of [lo, hi) alone, to rounding."""
        env = self._env
        if env is None or env[1] != patch_m or lo < env[0]:
            ok = np.flatnonzero(self.valid[lo:]) + lo
            vals = np.column_stack([self.h[ok], self.roll[ok], self.pitch[ok]])
            env = self._env = (
                lo,
                patch_m,
                ok,
                enveloped(self.l[ok], vals, patch_m) if ok.size else vals,
            )
        ok, values = env[2], env[3]
        a, b = np.searchsorted(ok, lo), np.searchsorted(ok, hi)
        idx = ok[a:b]
        return {
            "l": self.l[idx],
            "h": values[a:b, 0],
            "roll": values[a:b, 1],
            "pitch": values[a:b, 2],
            "observed_at": self.observed_at[idx],
        }


@dataclass
class UpdateResult:
    """What one update changed and what it took (seconds of the worker's time)."""

    id: int
    lo: int  # the first plane written
    planes: dict[str, np.ndarray]  # PLANE_COLUMNS over [lo, lo + n)
    dem: object | None  # the grid built, for the view (view_grid), when asked for
    ground_s: float  # the grid's steps
    refit_s: float  # the planes refitted on it
    busy_s: float  # the update from its command's arrival to its result
    held: int  # returns held after it
    rss_mb: float  # the worker's resident set after it
    peak_rss_mb: float  # the worker's


class GroundWorkerError(AamrError):
    """The ground model's process failed or was killed (its message is the worker's, or
    how the process ended): a resource the replay lost, reported in one line."""


def _lower_priority() -> None:
    """SCHED_IDLE where the system has it (the worker runs when the loop does not
    want the core), else nice +10; neither with PRIORITY_ENV "normal"."""
    if os.environ.get(PRIORITY_ENV, "idle").strip().lower() == "normal":
        return
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return
    except (AttributeError, OSError):
        pass
    try:
        os.nice(NICE)
    except OSError:
        pass


def serve(fd: int) -> None:
    """The worker's loop on the socket ``fd``: first (plan, cfg, reach_m, with_dem,
    index, count), then ("cycle", points, l_robot, update_id | None) messages in the
    order the loop sent them; a result per update of its own (ids 1, 2, ...: update i is
    process (i - 1) % count's; the others' are skipped, their bookkeeping kept, so that
    every update redoes what it would in one process); ("stop",) ends it."""
    import signal

    # Ctrl-C is the loop's to handle: the worker ends when the loop says so or goes.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _lower_priority()
    conn = Connection(fd)
    try:
        from ..model.ground import load_compiled_kernels
        from .ground import OnlineGround

        plan, cfg, reach_m, with_dem, index, count = conn.recv()
        ground = OnlineGround(plan, cfg, reach_m=reach_m)
        if ground.p.kernels == "compiled":  # loaded before the loop, not in its first update
            load_compiled_kernels()
        extra_s = float(os.environ.get(DELAY_ENV) or 0.0)
        conn.send(("ready", ground.l.size))
        inbox = _drained(conn)
        while True:
            buf = inbox.get()
            if buf is None:  # the loop has gone
                break
            msg = pickle.loads(buf)
            if msg[0] == "stop":
                break
            _, points, l_robot, update = msg
            for p in points:
                ground.receive(p)
            if update is not None and (update - 1) % count == index:
                conn.send(("done", _update(ground, update, with_dem, extra_s)))
            elif update is not None:
                ground.skip_update()
            ground.forget_behind(l_robot)
    except EOFError:  # the loop has gone
        pass
    except Exception as err:  # handed to the loop, which raises it
        import traceback

        conn.send(("error", f"{type(err).__name__}: {err}\n{traceback.format_exc()}"))
    finally:
        conn.close()


def _drained(conn: Connection) -> queue.SimpleQueue:
    """The loop's messages as they come, read on a thread of their own into a queue
    (their bytes; None when the loop has gone). While an update runs the worker does
    not ask for messages; unread, they would fill the socket's buffer (a few hundred
    kB, about twenty cycles of returns) and the loop's next send would wait for the
    update to end."""
    inbox: queue.SimpleQueue = queue.SimpleQueue()

    def read() -> None:
        try:
            while True:
                inbox.put(conn.recv_bytes())
        except (EOFError, OSError):
            inbox.put(None)

    threading.Thread(target=read, name="ground-inbox", daemon=True).start()
    return inbox


# The view draws every VIEW_EVERY-th node of an update's grid along each axis (10 cm): all
# of them (5 cm) made the recording 27 MB for the bundled sample's 16 s (8.8 MB now) and
# cost the loop a drawing of 7-8 ms p99 (3-4 ms now).
VIEW_EVERY = 2


def view_grid(dem):
    """What the view draws of an update's grid: its heights (float32, NaN where not
    valid) on every VIEW_EVERY-th node, a small part of the whole Dem (its counts, lowest
    returns, spreads and labels) to pickle and unpickle. The whole one took 3 ms median,
    12 ms at most, to reach the loop and be unpickled there, inside a cycle."""
    from ..grid import HeightGrid

    g = dem.grid()
    k = VIEW_EVERY
    heights = np.where(g.valid_mask(), g.heights, np.nan)[::k, ::k].astype(np.float32)
    return HeightGrid(heights, g.x0, g.y0, g.cell_m * k)


def _update(ground, update_id: int, with_dem: bool, extra_s: float = 0.0) -> UpdateResult:
    a = time.perf_counter()
    ground.changed = (ground.l.size, -1)
    g_s = r_s = 0.0
    if ground.pending:
        job = ground.start_update()
        while True:
            b = time.perf_counter()
            kind = next(job, None)
            took = time.perf_counter() - b
            if kind is None:
                break
            if kind == "ground":
                g_s += took
            else:
                r_s += took
    if extra_s > 0:
        time.sleep(extra_s)
    lo, hi = ground.changed
    planes = {c: getattr(ground, c)[lo : hi + 1].copy() for c in PLANE_COLUMNS}
    return UpdateResult(
        id=update_id,
        lo=int(min(lo, ground.l.size)),
        planes=planes,
        dem=view_grid(ground.dem) if with_dem and hi >= lo else None,
        ground_s=g_s,
        refit_s=r_s,
        busy_s=time.perf_counter() - a,
        held=ground.held,
        rss_mb=rss_mb(),
        peak_rss_mb=peak_rss_mb(),
    )


class GroundWorker:
    """The loop's side of the ground model's processes.

    ``receive`` keeps the returns registered in a cycle; ``send`` hands them over at the
    cycle's end with where the robot is and, if one starts, an update's id; ``result``
    is the next update's result (waiting for it if it is not in yet, and saying how long
    it waited). With ``processes`` > 1 every process holds all the returns and runs every
    ``processes``-th update, so that updates in flight at once run at once; each update
    redoes what it would in one process (the same planes, tested)."""

    def __init__(self, plan, cfg: AamrConfig, reach_m: float, with_dem: bool, processes: int = 1):
        from ..model.contacts import uniform_l_grid

        # Fresh interpreters (the loop may hold threads; the caller's script is not
        # imported again), each talking over a socket pair; started at once.
        a = time.perf_counter()
        self._procs, self._conns = [], []
        for i in range(processes):
            mine, theirs = socket.socketpair()
            fd = theirs.fileno()
            self._procs.append(
                subprocess.Popen(
                    [sys.executable, "-c", f"from {__name__} import serve; serve({fd})"],
                    pass_fds=(fd,),
                    stdin=subprocess.DEVNULL,
                )
            )
            theirs.close()
            self._conns.append(Connection(mine.detach()))
            self._conns[-1].send((plan, cfg, reach_m, with_dem, i, processes))
        pl = plan["l"].to_numpy(float)
        self.planes = KnownPlanes(uniform_l_grid(pl[0], pl[-1], cfg.terrain.plane_step_m))
        for i in range(processes):
            kind, n = self._recv(i)
            if kind != "ready" or n != self.planes.l.size:  # pragma: no cover - a bug
                raise GroundWorkerError(f"the ground model's process started wrongly ({kind}, {n})")
        self.start_s = time.perf_counter() - a
        self.processes = processes
        self._out: list[dict] = []
        self._next = 1  # the id of the next update whose result is asked for
        self.held = 0
        self._rss = [float("nan")] * processes  # each one's, as its last update reported
        self._peak = [0.0] * processes

    @property
    def rss_mb(self) -> float:
        """The processes' resident sets, as their last updates reported them."""
        known = [r for r in self._rss if np.isfinite(r)]
        return float(sum(known)) if known else float("nan")

    @property
    def peak_rss_mb(self) -> float:
        """The sum of the processes' peaks (no less than what they held at once)."""
        return float(sum(self._peak))

    def share_fairly(self) -> bool:
        """The workers' threads from SCHED_IDLE to the normal policy: for a loop that
        runs at a real-time priority, which the workers cannot delay any more, so that
        they share the rest of the machine with the other normal tasks (on one core
        with the recording, three replays each: 6-17 of 76 updates late at SCHED_IDLE,
        6-12 with this, before the view was made cheaper; docs/decisions/0005). False where
        the system does not allow it."""
        try:
            for proc in self._procs:
                for tid in (int(t) for t in os.listdir(f"/proc/{proc.pid}/task")):
                    os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, AttributeError, ValueError):
            return False
        return True

    def receive(self, points: dict) -> None:
        if points["x"].size:
            self._out.append({k: points[k] for k in ("x", "y", "z", "t", "scan")})

    def send(self, l_robot: float, update: int | None = None) -> None:
        buf = pickle.dumps(("cycle", self._out, float(l_robot), update), protocol=5)
        for conn in self._conns:
            conn.send_bytes(buf)
        self._out = []

    def result(self) -> tuple[UpdateResult, float]:
        """The next update's result, applied to the planes known; the seconds waited."""
        i = (self._next - 1) % self.processes
        a = time.perf_counter()
        self._ready(i)
        waited = time.perf_counter() - a  # until the result is there; reading it is not
        kind, res = self._recv(i)
        if kind != "done" or res.id != self._next:  # pragma: no cover - a bug
            raise GroundWorkerError(f"the ground model's process answered {kind!r}")
        self._next += 1
        if res.planes["h"].size:
            self.planes.apply(res.lo, res.planes)
        self.held = res.held
        self._rss[i] = res.rss_mb
        self._peak[i] = max(self._peak[i], res.peak_rss_mb)
        return res, waited

    def _ready(self, i: int) -> None:
        """Wait until process i's next message has begun to arrive (or it has gone)."""
        try:
            self._conns[i].poll(None)
        except (EOFError, OSError):
            pass  # _recv says how the worker went

    def _recv(self, i: int):
        try:
            msg = self._conns[i].recv()
        except (EOFError, ConnectionResetError):
            proc = self._procs[i]
            try:
                code: int | None = proc.wait(timeout=5.0)
            except Exception:  # noqa: BLE001 - still running, or not ours to wait for
                code = proc.poll()
            if code is not None and code < 0:
                import signal

                how = f"was killed by signal {-code} ({signal.Signals(-code).name})"
            else:
                how = f"ended unexpectedly (exit code {code})"
            raise GroundWorkerError(
                f"the ground model's process (pid {proc.pid}) {how}; the replay stopped"
            ) from None
        if msg[0] == "error":
            raise GroundWorkerError(f"the ground model failed: {msg[1]}")
        return msg

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("stop",))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:  # pragma: no cover
                proc.kill()
                proc.wait()
        for conn in self._conns:
            conn.close()


MAX_GROUND_PROCESSES = 8  # each holds every return of its window (about 300 MB)


def check_ground_processes(requested: int | None) -> None:
    """A count of ground processes asked for is 1 to :data:`MAX_GROUND_PROCESSES`."""
    if requested is not None and not 1 <= requested <= MAX_GROUND_PROCESSES:
        from ..errors import DataError

        raise DataError(f"--ground-processes {requested}: must be 1 to {MAX_GROUND_PROCESSES}")


def ground_processes(requested: int | None = None) -> int:
    """How many ground model processes a replay runs: ``requested``, or two where the
    replay may use two processors or more (two updates are in flight by default), one
    on a single processor."""
    if requested is not None:
        return requested
    from ..cores import cores

    return 2 if cores() >= 2 else 1
