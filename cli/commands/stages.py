"""The pipeline's commands: `aamr ingest`, `model`, `simulate`, `report`, `export`,
`view` and `run`."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from aamr_pipeline import interrupts
from aamr_pipeline.control.registry import CONTROLLERS, Plant, Preview, check_names
from aamr_pipeline.errors import AamrError

from ..app import (
    ControllersConfigOpt,
    CrsOpt,
    InsFormat,
    LaserFormat,
    RobotConfigOpt,
    app,
    check_input,
    fail,
    web_viewer_url,
)
from ..render import (
    render_ingest,
    render_model,
    render_table1,
)


@app.command(rich_help_panel="Pipeline")
def ingest(
    dataset: Annotated[Path, typer.Argument(help="Raw dataset folder (with dataset.toml).")],
    out: Annotated[Path, typer.Option(help="Run directory; writes OUT/ingest/.")] = Path(
        "runs/run"
    ),
    ins_format: Annotated[
        InsFormat | None, typer.Option(help="Override the INS format of dataset.toml.")
    ] = None,
    laser_format: Annotated[
        LaserFormat | None, typer.Option(help="Override the laser format of dataset.toml.")
    ] = None,
    time_offset_s: Annotated[
        float | None,
        typer.Option(help="Override the laser->INS clock offset (s): t_ins = t_laser + offset."),
    ] = None,
    robot_config: RobotConfigOpt = None,
) -> None:
    """Register the laser scans with the INS poses into one point cloud."""
    check_input("dataset", dataset)
    from rich.console import Console

    from aamr_pipeline.config import load_named
    from aamr_pipeline.ingest.run import IngestOptions, run_ingest
    from aamr_pipeline.rundir import RunDir

    try:
        opts = IngestOptions(
            None if ins_format is None else str(ins_format),
            None if laser_format is None else str(laser_format),
            time_offset_s,
        )
        cfg = load_named("aamr", robot_config)
        m = run_ingest(dataset, out, cfg, opts)
    except AamrError as err:
        fail(str(err))
    Console(stderr=True).print(render_ingest(f"aamr ingest -> {RunDir(out).folder('ingest')}", m))


@app.command(rich_help_panel="Pipeline")
def model(
    run: Annotated[Path, typer.Argument(help="Run directory (with ingest/); writes RUN/model/.")],
    window: Annotated[
        str | None,
        typer.Option(help="Analysed window 'START,END' in m of l (default: dataset.toml)."),
    ] = None,
    no_reject: Annotated[
        bool, typer.Option("--no-reject", help="Keep grass and trunk returns (comparison).")
    ] = False,
    robot_config: RobotConfigOpt = None,
) -> None:
    """Ground model, simplified mesh, wheel contacts and theta(l)."""
    check_input("run", run)
    from rich.console import Console

    from aamr_pipeline.config import load_named
    from aamr_pipeline.model.run import run_model
    from aamr_pipeline.rundir import RunDir

    win = None
    if window is not None:
        try:
            a, b = (float(v) for v in window.split(","))
        except ValueError:
            fail(f"--window: expected 'START,END' in metres, got {window!r}")
        win = (a, b)
    try:
        cfg = load_named("aamr", robot_config)
        with RunDir(run).lock():  # held from the first read: a second command fails at once
            m = run_model(run, cfg, win, reject=not no_reject)
    except AamrError as err:
        fail(str(err))
    Console(stderr=True).print(render_model(f"aamr model -> {RunDir(run).folder('model')}", m))


ControllersOpt = Annotated[
    str | None,
    typer.Option(help=f"Comma-separated, of: {', '.join(CONTROLLERS)} (default: all)."),
]
PlantOpt = Annotated[
    Plant,
    typer.Option(help="Terrain of the plant: estimate (model/) or truth (synthetic data)."),
]
PreviewOpt = Annotated[
    Preview,
    typer.Option(
        help="PFC preview: oracle (theta(l) known ahead) or sensor (only what the laser had seen)."
    ),
]
CeilingOpt = Annotated[
    float | None,
    typer.Option(
        help="Also compute the stability ceiling: the best beta_min any controller with "
        "these legs could keep with |dh| <= this many cm (summary.json: ceiling)."
    ),
]


def _controller_names(controllers: str | None) -> list[str] | None:
    """--controllers as checked names (None: all)."""
    if controllers is None:
        return None
    try:
        return check_names(controllers.split(","))
    except ValueError as err:
        fail(f"--controllers: {err}")


@app.command(rich_help_panel="Pipeline")
def simulate(
    run: Annotated[Path, typer.Argument(help="Run directory (with ingest/ and model/).")],
    controllers: ControllersOpt = None,
    plant: PlantOpt = Plant.estimate,
    preview: PreviewOpt = Preview.oracle,
    ceiling_cm: CeilingOpt = None,
    robot_config: RobotConfigOpt = None,
    controllers_config: ControllersConfigOpt = None,
) -> None:
    """Robot simulation under std, P and PFC controllers; the paper's Table 1."""
    check_input("run", run)
    from rich.console import Console

    from aamr_pipeline.config import load_named
    from aamr_pipeline.simulate.run import run_simulate

    names = _controller_names(controllers)
    try:
        cfg = load_named("aamr", robot_config)
        ccfg = load_named("controllers", controllers_config)
        out = run_simulate(
            run,
            cfg,
            ccfg,
            names,
            plant,
            preview=preview,
            ceiling_dh_m=None if ceiling_cm is None else ceiling_cm / 100.0,
        )
    except AamrError as err:
        fail(str(err))
    console = Console(stderr=True)
    console.print(
        render_table1(
            console,
            out.controllers,
            f"Table 1 — {run} (plant: {plant}, preview: {preview})",
            out.compare_with_paper is True,
        )
    )
    if out.ceiling is not None:
        c = out.ceiling
        console.print(
            f"stability ceiling (|dh| <= {c.dh_max_m * 100:g} cm): beta min "
            f"{c.beta_min_deg:.2f} deg, bottleneck at l = {c.l_m:.2f} m"
        )


@app.command(rich_help_panel="Pipeline")
def report(
    run: Annotated[Path, typer.Argument(help="Run directory (ingest/, model/, simulate/).")],
) -> None:
    """Rerun recording, figures and a written report: RUN/report/."""
    check_input("run", run)
    from aamr_pipeline.report.run import run_report
    from aamr_pipeline.rundir import RunDir

    try:
        out = run_report(run)
    except AamrError as err:
        fail(str(err))
    typer.echo(
        f"wrote {RunDir(run).folder('report')}: recording.rrd "
        f"({out.recording_bytes / 1e6:.1f} MB), "
        f"report.md, figures/ ({len(out.figures)}) in {out.timings['total_s']:.1f} s"
        f"; open with: aamr view {run}"
    )


@app.command(rich_help_panel="Pipeline")
def export(
    run: Annotated[Path, typer.Argument(help="Run directory (ingest/, model/, simulate/).")],
    to: Annotated[
        Path | None, typer.Option(help="Folder of the exported files (default: RUN/export).")
    ] = None,
    crs: CrsOpt = None,
    robot_config: RobotConfigOpt = None,
) -> None:
    """The results for GIS and terrain tools, in a projected CRS: cloud.laz (ASPRS
    classes), dem.tif (Cloud-Optimised GeoTIFF), terrain_simplified.ply and run.gpkg
    (trajectory, planes, Table 1)."""
    check_input("run", run)
    from aamr_pipeline.config import load_named
    from aamr_pipeline.export.run import run_export
    from aamr_pipeline.rundir import RunDir

    try:
        out = run_export(run, load_named("aamr", robot_config), to=to, crs=crs)
    except AamrError as err:
        fail(str(err))
    folder = to if to is not None else RunDir(run).folder("export")
    sizes = ", ".join(f"{n} ({b / 1e6:.1f} MB)" for n, b in out.bytes.items())
    typer.echo(f"wrote {folder} in {out.crs['name']}: {sizes} in {out.timings['export_s']:.1f} s")


@app.command(rich_help_panel="Pipeline")
def view(
    run: Annotated[Path, typer.Argument(help="Run directory with report/recording.rrd.")],
    web: Annotated[
        bool,
        typer.Option(help="Serve the web viewer on 127.0.0.1 instead (prints its URL)."),
    ] = False,
    web_port: Annotated[
        int, typer.Option(help="With --web: the port of the web viewer's page.", min=1, max=65535)
    ] = 9090,
    grpc_port: Annotated[
        int,
        typer.Option(
            help="With --web: the port the recording is served on (gRPC).", min=1, max=65535
        ),
    ] = 9876,
) -> None:
    """Open the run's recording in the Rerun viewer."""
    check_input("run", run)
    import os
    import shutil
    import signal
    import subprocess

    from aamr_pipeline.rundir import RunDir

    try:
        rrd = RunDir(run).file("report/recording.rrd")
    except AamrError as err:
        fail(str(err))
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    cmd = [exe, str(rrd)]
    if web:
        cmd += ["--serve-web", "--bind", "127.0.0.1"]
        cmd += ["--port", str(grpc_port), "--web-viewer-port", str(web_port)]
    # A session of its own: `rerun` is a launcher that runs the viewer as its child, and
    # stopping this command stops the whole group, the viewer and its servers with it.
    proc = subprocess.Popen(cmd, start_new_session=True)
    try:
        if web:
            typer.echo(f"open {web_viewer_url(web_port, grpc_port)} (Ctrl-C to stop)")
        code = proc.wait()
    except (KeyboardInterrupt, interrupts.Terminated):
        interrupts.forget()  # stopping the viewer is how it ends
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait()
        code = 0
    raise typer.Exit(code)


@app.command(rich_help_panel="Pipeline")
def run(
    dataset: Annotated[Path, typer.Argument(help="Raw dataset folder.")],
    out: Annotated[Path, typer.Option(help="Run directory.")] = Path("runs/run"),
    force: Annotated[bool, typer.Option(help="Redo every stage, even up-to-date ones.")] = False,
    robot_config: RobotConfigOpt = None,
    controllers_config: ControllersConfigOpt = None,
    export: Annotated[
        bool, typer.Option(help="Export too: LAZ, GeoTIFF, PLY and GeoPackage in RUN/export/.")
    ] = False,
    crs: CrsOpt = None,
) -> None:
    """All stages: ingest -> model -> simulate -> report (up-to-date stages are skipped);
    with --export, the export too."""
    check_input("dataset", dataset)
    from rich.console import Console

    from aamr_pipeline.config import load_named
    from aamr_pipeline.pipeline import run_pipeline

    console = Console(stderr=True)
    try:
        cfg = load_named("aamr", robot_config)
        ccfg = load_named("controllers", controllers_config)
        with console.status("running") as st:
            res = run_pipeline(
                dataset,
                out,
                cfg,
                ccfg,
                force,
                progress=lambda stage, what: st.update(f"{stage}: {what}"),
                export=export,
                crs=crs,
            )
    except AamrError as err:
        fail(str(err))
    for stage, v in res.stages.items():
        console.print(
            f"{stage:<9} " + (f"ran in {v.seconds:.1f} s" if v.ran else "skipped (up to date)")
        )
    console.print(
        render_table1(console, res.controllers, f"Table 1 — {out}", res.compare_with_paper)
    )
    console.print(f"open with: aamr view {out}")
