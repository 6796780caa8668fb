"""`aamr synth`, `aamr init`, `aamr preview`, `aamr calibrate`: datasets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from aamr_pipeline.errors import AamrError

from ..app import (
    DrivePath,
    RobotConfigOpt,
    RosIns,
    Scenario,
    SynthFormat,
    app,
    check_input,
    fail,
    parse_origin,
    parse_triple,
)
from ..render import (
    calibration_lines,
    render_calibration,
    render_synth,
)

ScenarioOpt = Annotated[Scenario, typer.Option(help="World to make.")]
SeedOpt = Annotated[int, typer.Option(min=0, help="Random seed (same seed, same files).")]
LengthOpt = Annotated[
    float | None,
    typer.Option(min=0.5, max=100000.0, help="Analysed window length in m (default: 13.4)."),
]
NoiseOpt = Annotated[
    int, typer.Option(min=0, max=1, help="1: realistic sensor errors; 0: exact data.")
]
CrossSlopeOpt = Annotated[
    float, typer.Option(min=-45.0, max=45.0, help="Cross slope of the `slope` scenario.")
]
SpeedOpt = Annotated[float | None, typer.Option(min=0.05, max=10.0, help="Mean speed in m/s.")]
ResolutionOpt = Annotated[
    float | None, typer.Option(help="Laser angular resolution: 1.0 or 0.5 (interlaced).")
]
TerrainCellOpt = Annotated[
    float, typer.Option(min=0.005, max=0.2, help="Cell of the true terrain grid in m.")
]
OriginOpt = Annotated[
    str | None,
    typer.Option(help="ENU origin 'LAT,LON,H' (deg, deg, m) (default: Soergel orchard)."),
]
FormatOpt = Annotated[SynthFormat, typer.Option("--format", help="Raw log format.")]
RosInsOpt = Annotated[RosIns, typer.Option(help="INS messages in ROS bags.")]
ChunkOpt = Annotated[
    float, typer.Option(min=1.0, max=600.0, help="Seconds of scans per processing chunk.")
]
VehicleConfigOpt = Annotated[
    Path | None, typer.Option(help="Vehicle and sensors TOML (default: configs/laurel.toml).")
]
PathOpt = Annotated[
    DrivePath, typer.Option(help="How the lane is driven: once, or out, a U-turn and back.")
]
TurnRadiusOpt = Annotated[
    float, typer.Option(min=0.5, max=5.0, help="out-and-back: the U-turn's radius (m).")
]
ReturnSpeedOpt = Annotated[
    float, typer.Option(min=0.2, max=5.0, help="out-and-back: speed back / speed out.")
]
InjectRpyOpt = Annotated[
    str | None,
    typer.Option(
        help="Simulate the laser's orientation off dataset.toml's by 'R,P,Y' deg "
        "(recorded in truth/calibration.json)."
    ),
]
InjectXyzOpt = Annotated[
    str | None,
    typer.Option(help="Simulate the laser's position off dataset.toml's by 'X,Y,Z' m."),
]
InjectClockOpt = Annotated[
    float | None,
    typer.Option(help="Simulate the laser's clock offset off dataset.toml's by S seconds."),
]


@app.command(rich_help_panel="Data")
def synth(
    out: Annotated[Path, typer.Argument(help="Dataset folder to write.")],
    scenario: ScenarioOpt = Scenario("soergel"),
    seed: SeedOpt = 7,
    length: LengthOpt = None,
    noise: NoiseOpt = 1,
    cross_slope_deg: CrossSlopeOpt = 10.0,
    speed: SpeedOpt = None,
    resolution_deg: ResolutionOpt = None,
    terrain_cell: TerrainCellOpt = 0.02,
    origin: OriginOpt = None,
    format: FormatOpt = SynthFormat("native"),
    ros_ins: RosInsOpt = RosIns("navsat_imu"),
    chunk_s: ChunkOpt = 20.0,
    vehicle_config: VehicleConfigOpt = None,
    path: PathOpt = DrivePath("single"),
    turn_radius: TurnRadiusOpt = 1.0,
    return_speed_ratio: ReturnSpeedOpt = 1.5,
    inject_mount_rpy: InjectRpyOpt = None,
    inject_mount_xyz: InjectXyzOpt = None,
    inject_clock: InjectClockOpt = None,
    robot_config: RobotConfigOpt = None,
    force: Annotated[bool, typer.Option(help="Replace OUT if it exists.")] = False,
) -> None:
    """Make a field-like dataset with ground truth (raw files + truth/)."""
    from rich.console import Console

    from aamr_pipeline.config import load_named
    from aamr_pipeline.synth.generate import run_synth
    from aamr_pipeline.synth.scenarios import SynthOptions

    origin_t = parse_origin(origin)
    d_rpy = parse_triple("--inject-mount-rpy", inject_mount_rpy)
    d_xyz = parse_triple("--inject-mount-xyz", inject_mount_xyz)
    if out.exists() and not force:
        fail(f"{out}: already exists (use --force to replace it)")
    try:
        opts = SynthOptions(
            scenario=str(scenario), seed=seed, length_m=length, noise=bool(noise),
            cross_slope_deg=cross_slope_deg, speed_m_s=speed, terrain_cell_m=terrain_cell,
            chunk_s=chunk_s, resolution_deg=resolution_deg, origin=origin_t,
            format=str(format), ros_ins=str(ros_ins), path=str(path),
            turn_radius_m=turn_radius, return_speed_ratio=return_speed_ratio,
            inject_mount_rpy_deg=d_rpy, inject_mount_xyz_m=d_xyz, inject_clock_s=inject_clock,
        )  # fmt: skip
        sensors = load_named("laurel", vehicle_config)
        robot = load_named("aamr", robot_config)
        summary = run_synth(out, opts, sensors, robot, force=force)
    except AamrError as err:
        fail(str(err))
    Console(stderr=True).print(render_synth(out, summary))


@app.command(rich_help_panel="Data")
def init(
    dataset: Annotated[Path, typer.Argument(help="Folder holding the log (a ROS bag).")],
    laser_topic: Annotated[str | None, typer.Option(help="The LaserScan topic.")] = None,
    pose_topic: Annotated[
        str | None, typer.Option(help="The pose topic (Odometry or PoseStamped).")
    ] = None,
    fix_topic: Annotated[str | None, typer.Option(help="The NavSatFix topic.")] = None,
    imu_topic: Annotated[str | None, typer.Option(help="The Imu topic.")] = None,
    mount_xyz: Annotated[
        str | None,
        typer.Option(
            help="The laser's position on the vehicle 'X,Y,Z' (m; x forward, y left, "
            "z up from the ground)."
        ),
    ] = None,
    mount_rpy: Annotated[
        str | None,
        typer.Option(help="The laser's orientation 'R,P,Y' (deg, ZYX; pitch > 0 looks down)."),
    ] = None,
    lever_arm: Annotated[
        str | None,
        typer.Option(help="Where the pose source reports its position 'X,Y,Z' (m, vehicle frame)."),
    ] = None,
    print_only: Annotated[
        bool, typer.Option("--print", help="Print dataset.toml; write nothing.")
    ] = False,
    force: Annotated[bool, typer.Option(help="Replace an existing dataset.toml.")] = False,
) -> None:
    """Look at a folder's log and write its dataset.toml (what the data states, and what
    it does not marked)."""
    xyz, rpy, lever = (
        parse_triple("--mount-xyz", mount_xyz),
        parse_triple("--mount-rpy", mount_rpy),
        parse_triple("--lever-arm", lever_arm),
    )
    toml = dataset / "dataset.toml"
    if toml.exists() and not (force or print_only):
        fail(f"{toml}: already exists (use --force to replace it, --print to see the new one)")
    from aamr_pipeline.ingest.init import init_dataset

    try:
        text, found, choice = init_dataset(
            dataset, laser_topic, pose_topic, fix_topic, imu_topic, xyz, rpy, lever
        )
    except AamrError as exc:
        fail(str(exc))
    _tell_found(found, choice)
    if print_only:
        typer.echo(text, nl=False)
        return
    _write_dataset_toml(toml, text)
    typer.echo(f"wrote {toml}", err=True)


def _tell_found(found, choice) -> None:
    """What `aamr init` found in the log (its topics), its notes, and what the log does
    not state, on stderr."""
    err = typer.echo
    err(f"{found.path}:", err=True)
    for t in found.topics.values():
        err(f"  {t.line()}", err=True)
    for m in choice.messages:
        err(f"note: {m}", err=True)
    for (section, key), why in choice.missing.items():
        err(f"not stated: {section}.{key}: {why}", err=True)


def _write_dataset_toml(toml: Path, text: str) -> None:
    """``text`` written as ``toml``; the file it replaces stays readable at the end of
    the new one, as comments."""
    from aamr_pipeline.io import write_text

    if toml.is_file():
        old = toml.read_text(encoding="utf-8", errors="replace")
        text += "\n# The dataset.toml this one replaced (aamr init --force):\n" + "".join(
            f"# {line}\n" for line in old.splitlines()
        )
    write_text(toml, text)


@app.command(rich_help_panel="Data")
def preview(
    dataset: Annotated[Path, typer.Argument(help="Synthetic dataset folder (with truth/).")],
    out: Annotated[
        Path | None,
        typer.Option(help="Recording to write (default: runs/<dataset>/dataset-preview.rrd)."),
    ] = None,
) -> None:
    """Write a Rerun recording of a synthetic dataset's truth (terrain, labelled
    returns, trajectory, theta(l)); open it with `rerun FILE`."""
    from aamr_pipeline.synth.preview import write_preview

    if not (dataset / "dataset.toml").is_file():
        fail(f"{dataset}: not a dataset folder (no dataset.toml)")
    target = out if out is not None else Path("runs") / dataset.name / "dataset-preview.rrd"
    if target.is_dir():
        fail(f"--out {target}: a folder; the preview is one file (e.g. {target}/preview.rrd)")
    try:
        write_preview(dataset, target)
    except AamrError as err:
        fail(str(err))
    typer.echo(f"wrote {target} (open with: rerun {target})")


@app.command(rich_help_panel="Data")
def calibrate(
    dataset: Annotated[Path, typer.Argument(help="Raw dataset folder (with dataset.toml).")],
    params: Annotated[
        str,
        typer.Option(help="What to estimate, comma-separated: offset, boresight, lever."),
    ] = "offset,boresight,lever",
    write: Annotated[
        bool,
        typer.Option(
            "--write",
            help="Write the constrained estimates into dataset.toml (its old text kept "
            "as comments).",
        ),
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option(help="Folder for calibration.json and its figures (default: DATASET)."),
    ] = None,
    robot_config: RobotConfigOpt = None,
) -> None:
    """Estimate the laser's clock offset, boresight and lever arm from the log itself
    (the cloud's agreement with itself where it was seen twice)."""
    check_input("dataset", dataset)
    from rich.console import Console

    from aamr_pipeline.calibrate.core import CalibrationOptions
    from aamr_pipeline.calibrate.run import run_calibrate
    from aamr_pipeline.config import load_named

    names = tuple(p.strip() for p in params.split(",") if p.strip())
    try:
        opts = CalibrationOptions(params=names)
        cfg = load_named("aamr", robot_config)
        r = run_calibrate(dataset, cfg, opts, out, write)
    except AamrError as err:
        fail(str(err))
    console = Console(stderr=True)
    console.print(render_calibration(f"aamr calibrate {dataset} ({r.convention})", r))
    for line in calibration_lines(r):
        console.print(line)
    where = out if out is not None else dataset
    console.print(f"wrote {where / 'calibration.json'} and its figures")
    if r.wrote:
        console.print(f"wrote {', '.join(r.wrote)} into {dataset / 'dataset.toml'}")
    console.print(f"time {r.timings['total_s']:.1f} s")
