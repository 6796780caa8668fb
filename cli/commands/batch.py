"""`aamr batch`: every dataset under a folder, on Dask."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from aamr_pipeline.errors import AamrError

from ..app import (
    ControllersConfigOpt,
    CrsOpt,
    RobotConfigOpt,
    app,
    fail,
)
from ..render import (
    render_batch,
)

WorkersOpt = Annotated[int, typer.Option(min=1, max=256, help="LocalCluster worker processes.")]
SchedulerOpt = Annotated[
    str | None,
    typer.Option(help="Address of an existing Dask scheduler (tcp:// or tls://host:port)."),
]
TlsCaOpt = Annotated[Path | None, typer.Option(help="TLS scheduler: the CA certificate (PEM).")]
TlsCertOpt = Annotated[Path | None, typer.Option(help="TLS scheduler: this client's certificate.")]
TlsKeyOpt = Annotated[Path | None, typer.Option(help="TLS scheduler: this client's key.")]
DashboardOpt = Annotated[
    bool,
    typer.Option(help="Serve Dask's dashboard of the LocalCluster on 127.0.0.1:8787."),
]
ExportOpt = Annotated[
    bool, typer.Option(help="Export each run too: LAZ, GeoTIFF, PLY, GeoPackage.")
]


def _tls(ca_file: Path | None, cert: Path | None, key: Path | None):
    """The TLS files of a tls:// scheduler: all three or none."""
    from aamr_pipeline.pipeline import TlsFiles

    files = (ca_file, cert, key)
    if any(files) and not all(files):
        fail("--tls-ca-file, --tls-cert and --tls-key: give all three or none")
    return TlsFiles(ca_file, cert, key) if ca_file and cert and key else None


def _tell_result(r: dict) -> None:
    """One line per dataset as it ends."""
    typer.echo(
        f"{Path(r['dataset']).name}: {r['status']} ({r['seconds']:.1f} s)"
        + (f" — {r['error'].splitlines()[0]}" if r["error"] else ""),
        err=True,
    )


@app.command(rich_help_panel="Pipeline")
def batch(
    root: Annotated[Path, typer.Argument(help="Folder of datasets (folders with dataset.toml).")],
    out: Annotated[Path, typer.Option(help="Folder of run directories.")] = Path("runs"),
    workers: WorkersOpt = 2,
    scheduler: SchedulerOpt = None,
    tls_ca_file: TlsCaOpt = None,
    tls_cert: TlsCertOpt = None,
    tls_key: TlsKeyOpt = None,
    force: Annotated[bool, typer.Option(help="Redo every stage of every dataset.")] = False,
    dashboard: DashboardOpt = False,
    export: ExportOpt = False,
    crs: CrsOpt = None,
    robot_config: RobotConfigOpt = None,
    controllers_config: ControllersConfigOpt = None,
) -> None:
    """Many datasets on Dask distributed; an aggregate table in OUT/batch.csv."""
    from rich.console import Console

    from aamr_pipeline.config import load_named
    from aamr_pipeline.pipeline import run_batch

    tls = _tls(tls_ca_file, tls_cert, tls_key)
    console = Console(stderr=True)
    try:
        cfg = load_named("aamr", robot_config)
        ccfg = load_named("controllers", controllers_config)
        rows = run_batch(
            root,
            out,
            cfg,
            ccfg,
            workers,
            scheduler,
            force,
            on_result=_tell_result,
            tls=tls,
            dashboard=dashboard,
            on_dashboard=lambda link: typer.echo(f"Dask dashboard: {link}", err=True),
            export=export,
            crs=crs,
        )
    except AamrError as err:
        fail(str(err))
    console.print(render_batch(out, rows))
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        typer.secho(
            f"error: {len(failed)} of {len(rows)} datasets failed: "
            + ", ".join(Path(r["dataset"]).name for r in failed),
            err=True,
            fg="red",
        )
        raise typer.Exit(1)
