"""`aamr synth`: make a raw field dataset with its ground truth.

Passes, each bounded in memory for long runs:
1. true vehicle poses on a fine time grid (wheels settled on the terrain, tile by tile);
2. the INS log (POS LV-like, with its errors) at the INS rate;
3. the laser, ray-cast chunk by chunk of scans, written as it goes (scans and truth);
4. the truth: terrain grid, trajectory, theta(l) for the robot footprint (exact
   contacts on the analytic terrain, synth.truth).
The dataset is built under a temporary name and renamed when complete.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import tomli_w

from ..config import AamrConfig, VehicleSensorsConfig, to_plain, without_none
from ..errors import DataError
from ..geodesy import EnuOrigin, LocalENU
from ..io import atomic_dir, foreign_entry, write_json
from ..results import SynthResult
from .choices import PAPER_SCENARIOS
from .formats.convert import convert_in_place
from .ins import ins_records
from .laser import LABELS
from .laser_pass import laser_pass
from .poses import LEAP_S, plane_grid, true_poses
from .scenarios import SOERGEL_ORIGIN, SynthOptions, World, _rng, build_world
from .truth_files import truth_pass

# The dataset's marker: its description, with the list of every file synth wrote.
MARKER = "truth/meta.json"


def run_synth(
    out: Path | str,
    opts: SynthOptions,
    sensors: VehicleSensorsConfig,
    robot: AamrConfig,
    force: bool = False,
    progress=None,
    world_footprint=None,
) -> SynthResult:
    """Write the dataset folder ``out`` and return a summary (counts, timings).
    ``world_footprint``: the footprint the scenario's event is calibrated on (None: the
    robot's); the truth's planes are always the robot's footprint's, so that one world
    can be measured with footprints of several sizes."""
    t_start = time.perf_counter()
    out = Path(out)
    if force and out.is_dir():
        check_replaceable(out)  # before any work
    sensors = _with_resolution(sensors, opts.resolution_deg)
    world = build_world(opts, robot.footprint if world_footprint is None else world_footprint)
    origin = EnuOrigin(*opts.origin) if opts.origin is not None else EnuOrigin(**SOERGEL_ORIGIN)
    timings: dict[str, float] = {"world_s": time.perf_counter() - t_start}

    with atomic_dir(out, force=force, replaces=check_replaceable) as tmp:
        (tmp / "truth").mkdir()
        t0 = time.perf_counter()
        poses = true_poses(world, sensors)
        timings["poses_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        injected = _ins_pass(tmp, opts, poses, sensors, LocalENU(origin))
        timings["ins_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        planes_l = plane_grid(world, poses, robot)
        mounted = _mounted_laser(tmp, sensors, opts)
        laser_summary = laser_pass(tmp, world, poses, mounted, planes_l, robot, progress)
        timings["laser_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        wheel_first = laser_summary.pop("wheel_first")
        planes = truth_pass(tmp, world, poses, robot, planes_l, wheel_first)
        timings["truth_s"] = time.perf_counter() - t0

        summary = _summary(world, poses, planes, injected, laser_summary)
        _write_dataset_toml(tmp / "dataset.toml", out.name, world, sensors, origin, poses)
        t0 = time.perf_counter()
        convert_in_place(tmp, opts.format, opts.ros_ins)
        timings["format_s"] = time.perf_counter() - t0
        _write_marker(tmp, world, summary, sensors)
        summary["format"] = opts.format
    timings["total_s"] = time.perf_counter() - t_start
    summary["timings"] = timings
    return SynthResult.of(summary)


def check_replaceable(out: Path | str) -> None:
    """``--force`` replaces only a dataset that synth wrote: an empty folder, or one
    whose every file is listed in its marker (truth/meta.json ``files``). A DataError
    naming the folder and what it holds otherwise (a run directory, a user's folder, a
    dataset with a file added)."""
    out = Path(out)
    if not out.is_dir() or not any(out.iterdir()):
        return
    meta, files = out / MARKER, None
    if meta.is_file() and not meta.is_symlink():
        try:
            files = json.loads(meta.read_text(encoding="utf-8")).get("files")
        except (OSError, UnicodeDecodeError, ValueError, AttributeError):
            files = None
    if not (isinstance(files, list) and all(isinstance(f, str) for f in files)):
        raise DataError(
            f"{out}: not a dataset that aamr synth wrote (no {MARKER} listing its files), "
            "so --force does not replace it; remove it yourself or choose another folder"
        )
    extra = foreign_entry(out, files)
    if extra is not None:
        raise DataError(
            f"{out}: holds {extra}, which aamr synth did not write, so --force does not "
            "replace it; move that away or choose another folder"
        )


def _mounted_laser(
    tmp: Path, sensors: VehicleSensorsConfig, opts: SynthOptions
) -> VehicleSensorsConfig:
    """The laser as mounted: the declared mount and clock plus any injected error
    (then recorded in truth/calibration.json; without one, dataset.toml is true)."""
    mounted = _with_errors(sensors, opts)
    if opts.injects:
        truth = _calibration_truth(sensors, mounted, opts)
        write_json(tmp / "truth" / "calibration.json", truth)
    return mounted


def _write_marker(tmp: Path, world: World, summary: dict, sensors: VehicleSensorsConfig) -> None:
    """The marker, last: every file of the dataset (itself included)."""
    files = {p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if p.is_file()}
    meta = _meta(world, summary, sensors) | {"files": sorted(files | {MARKER})}
    write_json(tmp / MARKER, meta)


def _with_resolution(
    sensors: VehicleSensorsConfig, resolution_deg: float | None
) -> VehicleSensorsConfig:
    """``sensors`` with the laser's angular resolution replaced (validated), if given,
    and the interlace of the LMS 291's modes at it (0.5 deg: two mirror sweeps)."""
    if resolution_deg is None:
        return sensors
    interlace = max(1, int(round(1.0 / abs(resolution_deg))))
    sensors = sensors.model_copy(
        update={
            "laser": sensors.laser.model_copy(
                update={"resolution_deg": resolution_deg, "interlace": interlace}
            )
        }
    )
    type(sensors.laser).model_validate(sensors.laser.model_dump())
    return sensors


def _with_errors(sensors: VehicleSensorsConfig, opts: SynthOptions) -> VehicleSensorsConfig:
    """``sensors`` with the laser's mount and clock off by the injected errors (what
    the laser is simulated with; the dataset.toml declares ``sensors`` itself)."""
    if not opts.injects:
        return sensors
    lc = sensors.laser
    d_rpy = np.asarray(opts.inject_mount_rpy_deg or (0.0, 0.0, 0.0), dtype=float)
    d_xyz = np.asarray(opts.inject_mount_xyz_m or (0.0, 0.0, 0.0), dtype=float)
    laser = lc.model_copy(
        update={
            "mount_rpy_deg": [float(v) for v in np.asarray(lc.mount_rpy_deg) + d_rpy],
            "mount_xyz_m": [float(v) for v in np.asarray(lc.mount_xyz_m) + d_xyz],
            "time_offset_s": float(lc.time_offset_s + (opts.inject_clock_s or 0.0)),
        }
    )
    from pydantic import ValidationError

    try:
        type(lc).model_validate(laser.model_dump())
    except ValidationError as err:  # one line naming the field
        e = err.errors()[0]
        where = ".".join(str(p) for p in e["loc"])
        raise DataError(
            f"synth: with the injected errors, sensors.laser.{where} is out of range: {e['msg']}"
        ) from None
    return sensors.model_copy(update={"laser": laser})


def _calibration_truth(
    declared: VehicleSensorsConfig, mounted: VehicleSensorsConfig, opts: SynthOptions
) -> dict:
    """truth/calibration.json: the laser's true mount and clock (t_ins = t_laser +
    time_offset_s), what dataset.toml declares, and the injected difference."""

    def of(lc) -> dict:
        return {
            "time_offset_s": float(lc.time_offset_s),
            "mount_rpy_deg": [float(v) for v in lc.mount_rpy_deg],
            "mount_xyz_m": [float(v) for v in lc.mount_xyz_m],
        }

    return {
        "true": of(mounted.laser),
        "declared": of(declared.laser),
        "injected": {
            "time_offset_s": float(opts.inject_clock_s or 0.0),
            "mount_rpy_deg": [float(v) for v in (opts.inject_mount_rpy_deg or (0, 0, 0))],
            "mount_xyz_m": [float(v) for v in (opts.inject_mount_xyz_m or (0, 0, 0))],
        },
        "path": opts.path,
    }


def _ins_pass(
    tmp: Path, opts: SynthOptions, poses: dict, sensors: VehicleSensorsConfig, enu: LocalENU
) -> dict:
    """Write ins.csv (with its errors if ``opts.noise``); return the injected errors."""
    ins_rng = _rng(opts.seed, 10) if opts.noise else None
    cols, injected = ins_records(
        poses["t_ins"], poses["p_ins_grid"], poses["R_ins_grid"], sensors.ins, enu, ins_rng
    )
    _write_ins_csv(tmp / "ins.csv", cols)
    return injected


def _summary(
    world: World, poses: dict, planes: pd.DataFrame, injected: dict, laser_summary: dict
) -> dict:
    """The run's summary: options, the true roll peak in the window, counts."""
    opts = world.opts
    window = [0.0, opts.window_m]
    in_win = (planes["l"] >= window[0]) & (planes["l"] <= window[1])
    k_peak = planes.loc[in_win, "roll"].abs().idxmax()
    return {
        "scenario": opts.scenario,
        "seed": opts.seed,
        "noise": opts.noise,
        "duration_s": float(poses["t_ins"][-1] - poses["t_ins"][0]),
        "path_length_m": float(world.path.length_m),
        "window_l_m": window,
        "roll_peak_deg": float(np.degrees(planes.loc[k_peak, "roll"])),
        "roll_peak_l_m": float(planes.loc[k_peak, "l"]),
        "ins_records": int(len(poses["t_ins"])),
        "ins_injected_error": injected,
        **laser_summary,
        "world": world.notes,
        "trees": len(world.trees),
        "grass_patches": len(world.grass),
    }


def _write_ins_csv(path: Path, cols: dict) -> None:
    from ..io import atomic_path

    df = pd.DataFrame(cols)
    fmt = {c: "%.12f" if c in ("lat_deg", "lon_deg") else "%.9f" for c in df.columns}
    fmt["time_sow_s"] = "%.6f"
    with atomic_path(path) as tmp:
        with tmp.open("w", newline="") as fh:
            fh.write(",".join(df.columns) + "\n")
            np.savetxt(fh, df.to_numpy(), delimiter=",", fmt=[fmt[c] for c in df.columns])


def _meta(world: World, summary: dict, sensors: VehicleSensorsConfig) -> dict:
    t = world.terrain
    return {
        "summary": summary,
        "options": dataclasses.asdict(world.opts),
        "lane": dataclasses.asdict(world.lane),
        "lane_extent_s_m": [world.s_min, world.s_max],
        "half_width_m": t.half_width_m,
        "bank": dataclasses.asdict(t.bank) if t.bank is not None else None,
        "bumps": [dataclasses.asdict(b) for b in t.bumps],
        "cross_slope_rad": t.cross_slope_rad,
        "trees": world.trees.as_records(),
        "labels": {i: name for i, name in enumerate(LABELS)},
        "sensors": to_plain(sensors),
    }


def _write_dataset_toml(
    path: Path,
    name: str,
    world: World,
    sensors: VehicleSensorsConfig,
    origin: EnuOrigin,
    poses: dict,
) -> None:
    from ..io import write_text

    opts = world.opts
    doc = {
        "dataset": {
            "name": name,
            "description": f"Synthetic {opts.scenario} run made by `aamr synth` (seed {opts.seed},"
            f" noise {'on' if opts.noise else 'off'}); ground truth in truth/.",
            "scenario": opts.scenario,
            "seed": opts.seed,
        },
        "frame": {"enu_origin": origin.as_dict()},
        "time": {"gps_week": int(poses["week"]), "leap_seconds_s": LEAP_S},
        "ins": {
            "format": "native",
            "path": "ins.csv",
            "time_base": "gps_sow",
            "position": "geodetic",
            "attitude": "ned_frd",
        },
        "laser": {
            "format": "native",
            "path": "scans.parquet",
            "time_base": "unix",
        },
        "analysis": {
            "l_origin_time_s": poses["l_origin_t"],
            "compare_with_paper": opts.scenario in PAPER_SCENARIOS,
            "window_l_m": [0.0, opts.window_m],
        },
        "sensors": without_none(to_plain(sensors)),
    }
    write_text(path, tomli_w.dumps(doc))
