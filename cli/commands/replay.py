"""`aamr replay`: the robot's loop as the log plays."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from aamr_pipeline import interrupts
from aamr_pipeline.control.registry import CONTROLLERS
from aamr_pipeline.errors import AamrError

from ..app import (
    ControllersConfigOpt,
    RobotConfigOpt,
    app,
    check_input,
    fail,
)
from ..render import (
    render_latency,
    render_table1,
    replay_line,
)

if TYPE_CHECKING:
    from aamr_pipeline.results import ReplayResult


def _serve_until_interrupted(console, url: str, out: Path) -> None:
    """Keep the replay's web viewer served until Ctrl-C (its files are written)."""
    import time

    try:  # from before the line that tells the user Ctrl-C stops it
        console.print(
            f"replay written to {out / 'replay'}; the web viewer stays at {url} (Ctrl-C to stop)"
        )
        while True:
            time.sleep(3600)
    except (KeyboardInterrupt, interrupts.Terminated):
        interrupts.forget()  # the outputs are in place: stopping the viewer is the end
        console.print("stopped serving the web viewer")


def _replay_rate(rate: str) -> float | None:
    """--rate: "max" (as fast as it goes) or a factor of real time (its range is
    replay.run.check_request's)."""
    if rate.strip().lower() == "max":
        return None
    try:
        return float(rate)
    except ValueError:
        fail(f"--rate: {rate!r} is not a number or max")


RateOpt = Annotated[
    str, typer.Option(help="Playback speed: 1.0 is real time, max as fast as it goes.")
]
ControllerOpt = Annotated[str, typer.Option(help=f"One of: {', '.join(CONTROLLERS)}.")]
ViewOpt = Annotated[bool, typer.Option(help="Stream the replay live to a Rerun viewer (spawned).")]
WebOpt = Annotated[
    bool, typer.Option(help="Stream it live to the web viewer on 127.0.0.1 instead.")
]
GroundPeriodOpt = Annotated[
    float,
    typer.Option(help="An update of the ground model starts this often (s of log)."),
]
GroundLatencyOpt = Annotated[
    float,
    typer.Option(
        help="Its planes are used this long after it starts (s of log; at least the "
        "period): what the robot's computer is given for one update."
    ),
]
GroundProcessesOpt = Annotated[
    int | None,
    typer.Option(
        help="The ground model's processes, each running every n-th update (default: "
        "2 where it may use two cores or more (AAMR_CORES), else 1); the same planes "
        "with any number."
    ),
]
RealtimeOpt = Annotated[
    bool,
    typer.Option(
        help="In real time, run the loop at a real-time priority (SCHED_FIFO) where "
        "the system allows it."
    ),
]
RecordingOpt = Annotated[
    bool,
    typer.Option(
        help="Write RUN/replay/recording.rrd as it plays (--view and --web always "
        "record); --no-recording leaves the machine to the loop and the ground model."
    ),
]


def _tell_replay(console, s: ReplayResult, dataset: Path, out: Path) -> None:
    """The replay's latencies, its counts and real-time factors, its Table 1."""
    console.print(render_latency(s, f"latency — {out}/replay ({s.controller}, rate {s.rate})"))
    console.print(replay_line(s))
    console.print(
        render_table1(
            console, s.controllers, f"Table 1 — replay of {dataset}", s.compare_with_paper is True
        )
    )


@app.command(rich_help_panel="Pipeline")
def replay(
    dataset: Annotated[Path, typer.Argument(help="Raw dataset folder.")],
    out: Annotated[Path, typer.Option(help="Run directory (writes RUN/replay/).")] = Path(
        "runs/replay"
    ),
    rate: RateOpt = "1.0",
    controller: ControllerOpt = "pfc-stability",
    view: ViewOpt = False,
    web: WebOpt = False,
    ground_period: GroundPeriodOpt = 0.2,
    ground_latency: GroundLatencyOpt = 0.4,
    ground_processes: GroundProcessesOpt = None,
    realtime: RealtimeOpt = True,
    recording: RecordingOpt = True,
    robot_config: RobotConfigOpt = None,
    controllers_config: ControllersConfigOpt = None,
) -> None:
    """The robot's loop as the log plays: registration, ground model, theta(l) and the
    controller online, with each step's latency (RUN/replay/)."""
    check_input("dataset", dataset)
    from rich.console import Console

    from aamr_pipeline.config import load_named
    from aamr_pipeline.replay.run import run_replay

    speed = _replay_rate(rate)
    live = "web" if web else ("view" if view else None)
    console = Console(stderr=True)
    try:
        cfg = load_named("aamr", robot_config)
        ccfg = load_named("controllers", controllers_config)

        # A line, not rich's spinner: the spinner's thread would take the interpreter's
        # lock from the loop a dozen times a second.
        pace = "as fast as it goes" if speed is None else f"at {speed:g}x real time"
        s = run_replay(
            dataset, out, cfg, ccfg, controller, speed,
            ground_update_s=ground_period, ground_latency_s=ground_latency,
            ground_processes=ground_processes, realtime=realtime, live=live,
            record=recording,
            on_live=lambda url: console.print(f"streaming to the web viewer: {url}"),
            serve=lambda url: _serve_until_interrupted(console, url, out),
            on_start=lambda: console.print(f"replaying {dataset} {pace} ..."),
        )  # fmt: skip
    except AamrError as err:
        fail(str(err))
    _tell_replay(console, s, dataset, out)
    if recording or live:
        console.print(f"open with: rerun {out / 'replay' / 'recording.rrd'}")
