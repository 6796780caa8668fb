"""The `aamr` application: its typer apps, the options several commands share, the
choices offered, and the helpers that check a command's input and report its errors."""

from __future__ import annotations

import math
import warnings
from enum import StrEnum
from pathlib import Path
from typing import Annotated, NoReturn

import typer

from aamr_pipeline import __version__
from aamr_pipeline.errors import AamrError
from aamr_pipeline.ingest.formats import INS_FORMATS, LASER_FORMATS
from aamr_pipeline.synth.choices import FORMATS as SYNTH_FORMATS
from aamr_pipeline.synth.choices import PATHS, ROS_INS, SCENARIOS

app = typer.Typer(
    name="aamr",
    help="Terrain processing and predictive reconfiguration control of actively "
    "articulated mobile robots, from push-broom laser and INS field logs.",
    no_args_is_help=True,
    rich_markup_mode="rich",
    pretty_exceptions_enable=False,
    add_completion=False,
)


RobotConfigOpt = Annotated[
    Path | None, typer.Option(help="Robot and pipeline TOML (default: configs/aamr.toml).")
]


def _crs_given(value: str | None) -> str | None:
    """--crs as given; an empty one (``--crs=``) is refused, not read as the default."""
    if value is not None and not value.strip():
        fail(
            "--crs: empty; name auto or EPSG:NNNN, or leave --crs out for crs in the "
            "export section of the robot config"
        )
    return value


CrsOpt = Annotated[
    str | None,
    typer.Option(
        help="Projected CRS of the exports: auto (the UTM zone of the ENU origin) or "
        "EPSG:NNNN, heights ellipsoidal; EPSG:NNNN+VVVV, heights transformed into the "
        "vertical datum VVVV (default: crs in the export section of the robot config).",
        callback=_crs_given,
    ),
]


ControllersConfigOpt = Annotated[
    Path | None, typer.Option(help="Controllers TOML (default: configs/controllers.toml).")
]


config_app = typer.Typer(help="Inspect the resolved configuration.", no_args_is_help=True)


app.add_typer(config_app, name="config", rich_help_panel="Utilities")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"aamr-pipeline {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
    debug: Annotated[
        bool, typer.Option("--debug", help="Show the traceback of an unexpected error.")
    ] = False,
) -> None:
    """aamr: ingest -> model -> simulate -> report."""
    STATE["debug"] = debug
    from aamr_pipeline.cores import cores

    try:
        cores()  # AAMR_CORES, refused before any work when it is no number of cores
    except AamrError as err:
        fail(str(err))
    if not debug:
        # Warnings of the libraries (numpy's RuntimeWarnings, above all) are no message
        # to a user: they would add lines beside the one that names a problem. The
        # pipeline's own warnings go to the manifests and the summary tables.
        warnings.simplefilter("ignore")


STATE = {"debug": False}


def describe_error(err: BaseException) -> tuple[str, int]:
    """One line for an error no command turned into a message, and the exit status:
    2 for what bad files, folders or resources cause, 1 for anything else (a defect)."""
    if isinstance(err, UnicodeDecodeError):
        return f"a file is not UTF-8 text ({err.reason} at byte {err.start})", 2
    if isinstance(err, OSError):
        where = err.filename if err.filename is not None else "a file or folder"
        return f"{where}: {err.strerror or err}", 2
    if isinstance(err, MemoryError):
        return "out of memory (the input asks for more than this machine has)", 2
    return (
        f"unexpected {type(err).__name__}: {err} (run with --debug for the traceback)",
        1,
    )


def fail(message: str, code: int = 2) -> NoReturn:
    typer.secho(f"error: {message}", err=True, fg="red")
    raise typer.Exit(code)


# The choices as enums for typer, their members computed from the names (mypy reads the
# members of a functional Enum only from a literal: hence the ignores).
InsFormat = StrEnum("InsFormat", {f: f for f in ("auto", *INS_FORMATS)})  # type: ignore[misc]


LaserFormat = StrEnum("LaserFormat", {f: f for f in ("auto", *LASER_FORMATS)})  # type: ignore[misc]


Scenario = StrEnum("Scenario", {n.replace("-", "_"): n for n in SCENARIOS})  # type: ignore[misc]


SynthFormat = StrEnum("SynthFormat", {n.replace("-", "_"): n for n in SYNTH_FORMATS})  # type: ignore[misc]


RosIns = StrEnum("RosIns", {n: n for n in ROS_INS})  # type: ignore[misc]


DrivePath = StrEnum("DrivePath", {n.replace("-", "_"): n for n in PATHS})  # type: ignore[misc]


def check_input(kind: str, path: Path) -> None:
    """A path's cheap checks (aamr_pipeline.preflight) before a stage's modules load:
    a wrong path fails at once."""
    from aamr_pipeline import preflight

    try:
        (preflight.dataset_folder if kind == "dataset" else preflight.run_directory)(path)
    except AamrError as err:
        fail(str(err))


def parse_origin(origin: str | None) -> tuple[float, float, float] | None:
    """--origin 'LAT,LON,H' (deg, deg, m) parsed (its range is SynthOptions')."""
    if origin is None:
        return None
    try:
        lat, lon, h = (float(v) for v in origin.split(","))
    except ValueError:
        fail(f"--origin: expected 'LAT,LON,H' in degrees and metres, got {origin!r}")
    return lat, lon, h


def parse_triple(option: str, text: str | None) -> tuple[float, float, float] | None:
    """'X,Y,Z' as three finite numbers, or None; a bad one fails naming ``option``."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        fail(f"{option}: expected three numbers 'X,Y,Z', got {text!r}")
    return values  # type: ignore[return-value]


def web_viewer_url(web_port: int, grpc_port: int) -> str:
    """The address a browser opens: the web viewer, told where the recording is served."""
    from urllib.parse import quote

    source = quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
    return f"http://127.0.0.1:{web_port}/?url={source}"
