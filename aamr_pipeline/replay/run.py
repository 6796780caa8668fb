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

Writes RUN/replay/, a stage folder of the run directory's contract (rundir: under a
temporary name, renamed when complete): latency.parquet (one row per cycle: what each
step took, the ground model's on the cycle its update was used from),
timeseries.parquet (simulate's columns, the controller and std), planes.parquet
(theta(l) as known at the end), recording.rrd (unless not recorded nor shown),
summary.json (Table 1's rows, the latency summary, the real-time factor, peak memory,
the faults counted) and manifest.json (the dataset's files read, the config, the
outputs' hashes), written last.
"""

from __future__ import annotations

import math
from pathlib import Path

from ..config import AamrConfig, ControllersConfig, to_plain
from ..errors import DataError
from ..results import ReplayResult
from ..rundir import RunDir, StageWriter, stage_config
from .latency import LATENCY_COLUMNS, REPORTED, STEPS, CycleRows, latency_summary
from .loop import Replay, arrival_stream
from .outputs import summary_markdown, write_results
from .scheduling import LOOP_PRIORITY, loop_priority, setup_frozen
from .worker import check_ground_processes

__all__ = [
    "LATENCY_COLUMNS",
    "LOOP_PRIORITY",
    "MAX_RATE",
    "MIN_RATE",
    "REPORTED",
    "STEPS",
    "CycleRows",
    "Replay",
    "arrival_stream",
    "latency_summary",
    "loop_priority",
    "run_replay",
    "setup_frozen",
    "summary_markdown",
]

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
    check_request(controller, rate, live, ground_processes, ground_update_s, ground_latency_s)
    dataset, run = Path(dataset), RunDir(run_dir)
    shown = bool(record or live)
    config = replay_config(
        cfg, ccfg, controller, rate, ground_update_s, ground_latency_s, reach_m, shown
    )
    # The run directory made if need be and locked; one this replay made is removed if
    # it fails (a file in its place refused with one message).
    with run.transaction():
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
        with rp, run.writer("replay") as out:
            summary = play_into(rp, out, rate, realtime, shown, live, on_live, on_start)
            man = finish(out, rp, summary, config)
    if live == "web":
        serve_web(rp, run, man, serve)
    return ReplayResult.of(summary)


def serve_web(rp: Replay, run: RunDir, man: dict, serve) -> None:
    """The web viewer served (``serve(url)``) once the outputs are in place; then
    disconnected, which writes the recording's end: its hash recorded again in the
    manifest ``man``."""
    assert rp.view is not None  # a live replay is shown
    try:
        if serve is not None:
            serve(rp.view.web_url)
    finally:
        rp.view.disconnect()
        run.rehash("replay", "recording.rrd", man)


def replay_config(
    cfg: AamrConfig,
    ccfg: ControllersConfig,
    controller: str,
    rate: float | None,
    ground_update_s: float,
    ground_latency_s: float | None,
    reach_m: float,
    recording: bool,
) -> dict:
    """The config the replay's manifest records: the sections it depends on and the
    options of its request (the ground model's processes, which give the same planes
    in any number, are the summary's)."""
    return stage_config(
        "replay",
        to_plain(cfg),
        to_plain(ccfg),
        controller=controller,
        rate="max" if rate is None else rate,
        ground_update_s=ground_update_s,
        ground_latency_s=ground_latency_s,
        reach_m=reach_m,
        recording=recording,
    )


def finish(out: StageWriter, rp: Replay, summary: dict, config: dict) -> dict:
    """The replay's manifest written last (after the loop: the dataset's files hashed
    then, as ingest records them); returns it."""
    return out.finish(
        rp.src.records(),
        config,
        summary["counts"],
        {"loop_s": summary["wall_s"], "log_s": summary["log_s"]},
        list(rp.nav.warnings),
        dataset=summary["dataset"],
    )


def check_request(
    controller: str,
    rate: float | None,
    live: str | None,
    ground_processes,
    ground_update_s: float = 0.2,
    ground_latency_s: float | None = None,
) -> None:
    """The replay's options refused before anything is read: the viewer's display, the
    rate, the ground model's period, latency and processes, the controller's name."""
    from ..control.registry import check_names
    from .view import check_live

    check_live(live)
    if rate is not None and not MIN_RATE <= rate <= MAX_RATE:
        raise DataError(
            f"--rate {rate:g}: a factor of real time from {MIN_RATE:g} to {MAX_RATE:g} (or max)"
        )
    period = float(ground_update_s)
    if not (math.isfinite(period) and period > 0):
        raise DataError(f"--ground-period {period:g}: must be a positive number of seconds")
    latency = period if ground_latency_s is None else float(ground_latency_s)
    if not (math.isfinite(latency) and latency >= period - 1e-9):
        raise DataError(
            f"--ground-latency {latency:g}: must be at least --ground-period "
            f"({period:g} s): an update's planes cannot be used before it ends"
        )
    check_ground_processes(ground_processes)
    try:
        check_names([controller])
    except ValueError as err:
        raise DataError(f"--controller: {err}") from None


def play_into(
    rp: Replay, out: StageWriter, rate, realtime: bool, shown: bool, live, on_live, on_start
) -> dict:
    """The log played and its outputs written by ``out`` (the recording as it plays
    when ``shown``); returns the summary."""
    from .view import ReplayView

    if shown:
        t0 = float(rp.plan.t.iloc[0])
        rrd = out.path("recording.rrd")
        rp.view = ReplayView(rrd, rp.name, live, rp.cfg.robot.width_m, t0)
        if live == "web" and on_live is not None:
            on_live(rp.view.web_url)
    if on_start is not None:
        on_start()
    wall = rp.play(rate, realtime)
    summary = write_results(rp, wall, rate, out)
    if rp.view is not None:
        rp.view.close(summary_markdown(summary), disconnect=live != "web")
    return summary
