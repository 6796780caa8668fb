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
import datetime as dt
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import tomli_w

from ..config import AamrConfig, VehicleSensorsConfig, to_plain, without_none
from ..errors import DataError
from ..frames import euler_to_matrix, interpolate_poses, matrix_to_euler
from ..geodesy import EnuOrigin, LocalENU
from ..io import (
    ChunkedParquetWriter,
    atomic_dir,
    foreign_entry,
    save_npz,
    write_json,
    write_parquet,
)
from ..model.contacts import first_seen_grid, observed_at, uniform_l_grid, wheel_first_seen
from ..results import SynthResult
from ..sensors import beam_bearings, beam_directions, beam_time_offsets, scan_geometry
from ..timebase import gps_sow_to_unix, gps_week_of_unix, unix_to_gps_sow
from .choices import PAPER_SCENARIOS
from .formats.convert import convert_in_place
from .ins import ins_records
from .laser import GROUND, LABELS, MISS, VEGETATION, Scene
from .motion import settle
from .scenarios import SOERGEL_ORIGIN, SynthOptions, World, _rng, build_world
from .scene import tree_meshes
from .terrain import sample_grid
from .truth import true_planes

# 2011-08-24 14:00:00 UTC, the day of the Soergel field run; GPS - UTC was 15 s.
START_UTC = dt.datetime(2011, 8, 24, 14, 0, 0, tzinfo=dt.UTC)
LEAP_S = 15.0
# The dataset's marker: its description, with the list of every file synth wrote.
MARKER = "truth/meta.json"
RAY_REACH_M = 14.0  # half-size of the ray-cast tile around a chunk's laser positions

SCAN_SCHEMA = pa.schema(
    [
        ("stamp", pa.float64()),
        ("angle_min", pa.float64()),
        ("angle_increment", pa.float64()),
        ("time_increment", pa.float64()),
        ("range_min", pa.float64()),
        ("range_max", pa.float64()),
        ("ranges", pa.list_(pa.float32())),
        ("intensities", pa.list_(pa.float32())),
    ]
)
RETURNS_SCHEMA = pa.schema(
    [
        ("scan", pa.int32()),
        ("beam", pa.int16()),
        ("t", pa.float64()),
        ("label", pa.dictionary(pa.int8(), pa.string())),
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("z", pa.float64()),
    ]
)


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
        poses = _true_poses(world, sensors)
        timings["poses_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        injected = _ins_pass(tmp, opts, poses, sensors, LocalENU(origin))
        timings["ins_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        planes_l = _plane_grid(world, poses, robot)
        # The laser as mounted: the declared mount and clock plus any injected error
        # (then recorded in truth/calibration.json; without one, dataset.toml is true).
        mounted = _with_errors(sensors, opts)
        if opts.injects:
            truth = _calibration_truth(sensors, mounted, opts)
            write_json(tmp / "truth" / "calibration.json", truth)
        laser_summary = _laser_pass(tmp, world, poses, mounted, planes_l, robot, progress)
        timings["laser_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        wheel_first = laser_summary.pop("wheel_first")
        planes = _truth_pass(tmp, world, poses, robot, planes_l, wheel_first)
        timings["truth_s"] = time.perf_counter() - t0

        summary = _summary(world, poses, planes, injected, laser_summary)
        _write_dataset_toml(tmp / "dataset.toml", out.name, world, sensors, origin, poses)
        t0 = time.perf_counter()
        convert_in_place(tmp, opts.format, opts.ros_ins)
        timings["format_s"] = time.perf_counter() - t0
        # The marker, last: every file of the dataset (itself included).
        files = {p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if p.is_file()}
        meta = _meta(world, summary, sensors) | {"files": sorted(files | {MARKER})}
        write_json(tmp / MARKER, meta)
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


def no_return_range(lc) -> float:
    """What the simulated laser writes for a beam with no echo: its no-return value,
    else range_max where it writes that, else infinity (REP 117)."""
    if lc.no_return_value_m is not None:
        return float(lc.no_return_value_m)
    return float(lc.range_max_m) if lc.no_return_at_range_max else np.inf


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


def _truth_pass(
    tmp: Path,
    world: World,
    poses: dict,
    robot: AamrConfig,
    planes_l: dict,
    wheel_first: np.ndarray,
) -> pd.DataFrame:
    """Write truth/ terrain, trajectory, theta(l) and the wheel contacts; return theta(l)."""
    _write_truth_terrain(tmp / "truth" / "terrain.npz", world)
    traj = _truth_trajectory(poses)
    write_parquet(tmp / "truth" / "trajectory.parquet", traj)
    planes, contacts = _truth_planes(world, traj, robot, planes_l, wheel_first)
    write_parquet(tmp / "truth" / "planes.parquet", planes)
    write_parquet(tmp / "truth" / "contacts.parquet", contacts)
    return planes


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


# --------------------------------------------------------------------------- poses
def _true_poses(world: World, sensors: VehicleSensorsConfig) -> dict:
    """True vehicle poses on a fine grid (2x the INS rate) and at the INS times."""
    opts = world.opts
    veh = sensors.vehicle
    rate = sensors.ins.rate_hz
    dt_fine = 0.5 / rate
    duration = world.speed.duration_for(world.path.length_m)
    n_fine = int(np.floor(duration / dt_fine)) + 1
    unix0 = START_UTC.timestamp()
    week = gps_week_of_unix(unix0, LEAP_S)
    sow0 = float(unix_to_gps_sow(unix0, week, LEAP_S))
    k = np.arange(n_fine)
    t = sow0 + k * dt_fine
    arc = world.speed.distance(k * dt_fine)
    x, y, yaw = world.path.at_arc(arc)
    z = np.empty(n_fine)
    roll = np.empty(n_fine)
    pitch = np.empty(n_fine)
    # Settle in blocks; each block samples only the terrain tile it stands on.
    block = max(1, int(round(opts.chunk_s / dt_fine)))
    pad = 0.5 * np.hypot(veh.wheelbase_m, veh.track_m) + veh.wheel_radius_m + 0.2
    for a in range(0, n_fine, block):
        b = min(n_fine, a + block)
        g = sample_grid(world.terrain, world.grid, world.grid.window(x[a:b], y[a:b], pad))
        zc, r, p, _, valid = settle(
            g, x[a:b], y[a:b], yaw[a:b], veh.wheels_xy_m(), veh.wheel_radius_m, veh.wheel_width_m
        )
        if not valid.all():
            raise RuntimeError("vehicle left the modelled terrain")
        z[a:b], roll[a:b], pitch[a:b] = zc, r, p
    R = euler_to_matrix(roll, pitch, yaw)
    p_v = np.column_stack([x, y, z])
    l = arc - world.arc_l0
    step = 2  # INS samples are every other fine sample
    return {
        "week": week,
        "t_fine": t,
        "p_fine": p_v,
        "R_fine": R,
        "l_fine": l,
        "t_ins": t[::step],
        "p_ins_grid": p_v[::step],
        "R_ins_grid": R[::step],
        "yaw_fine": yaw,
        "l_origin_t": float(np.interp(0.0, l, t)),
    }


def _truth_trajectory(poses: dict) -> pd.DataFrame:
    roll, pitch, yaw = matrix_to_euler(poses["R_ins_grid"])
    p = poses["p_ins_grid"]
    return pd.DataFrame(
        {
            "t": poses["t_ins"],
            "x": p[:, 0],
            "y": p[:, 1],
            "z": p[:, 2],
            "roll": roll,
            "pitch": pitch,
            "yaw": yaw,
            "l": poses["l_fine"][::2],
        }
    )


def _write_ins_csv(path: Path, cols: dict) -> None:
    from ..io import atomic_path

    df = pd.DataFrame(cols)
    fmt = {c: "%.12f" if c in ("lat_deg", "lon_deg") else "%.9f" for c in df.columns}
    fmt["time_sow_s"] = "%.6f"
    with atomic_path(path) as tmp:
        with tmp.open("w", newline="") as fh:
            fh.write(",".join(df.columns) + "\n")
            np.savetxt(fh, df.to_numpy(), delimiter=",", fmt=[fmt[c] for c in df.columns])


# --------------------------------------------------------------------------- laser
def _plane_grid(world: World, poses: dict, robot: AamrConfig) -> dict:
    """The l grid of theta(l) and each l's wheel positions (for observed_at)."""
    fp = robot.footprint
    step = robot.terrain.plane_step_m
    l_all = poses["l_fine"][::2]  # the truth trajectory (INS rate) must span the grid
    l = uniform_l_grid(l_all[0], l_all[-1], step)
    x, y, yaw = world.path.at_arc(l + world.arc_l0)
    w = np.asarray(fp.wheels_xy_m)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    cx = x[:, None] + c * w[:, 0] - s * w[:, 1]
    cy = y[:, None] + s * w[:, 0] + c * w[:, 1]
    return {
        "l": l,
        "x": x,
        "y": y,
        "yaw": yaw,
        "cx": cx,
        "cy": cy,
        "first": np.full(cx.shape, np.inf),
    }


@dataclasses.dataclass
class _LaserTally:
    """Counts over the laser pass, folded in chunk by chunk."""

    counts: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(4, dtype=np.int64))
    n_dropout: int = 0
    noise_sq: float = 0.0
    n_noise: int = 0
    ground_fwd: list = dataclasses.field(default_factory=list)


def _laser_pass(
    tmp: Path,
    world: World,
    poses: dict,
    sensors: VehicleSensorsConfig,
    planes_l: dict,
    robot: AamrConfig,
    progress,
) -> dict:
    """Ray-cast the scans chunk by chunk, writing scans.parquet and truth/returns.parquet."""
    opts = world.opts
    lc = sensors.laser
    beams = _beam_model(lc)
    geo = beams["geo"]
    n_scans, stamps_true, stamps_unix = _scan_stamps(poses, beams, lc)
    scans_per_chunk = max(1, int(round(opts.chunk_s / geo["scan_period_s"])))
    tree_s, _ = world.lane.to_lane(world.trees.x, world.trees.y)
    tally = _LaserTally()
    label_dict = pa.array(LABELS, pa.string())
    with (
        ChunkedParquetWriter(tmp / "scans.parquet", SCAN_SCHEMA) as scans_w,
        ChunkedParquetWriter(tmp / "truth" / "returns.parquet", RETURNS_SCHEMA) as ret_w,
    ):
        for ci, a in enumerate(range(0, n_scans, scans_per_chunk)):
            b = min(n_scans, a + scans_per_chunk)
            tb, origins, dirs, R_v = _chunk_rays(poses, beams, stamps_true[a:b])
            hits = _cast_chunk(world, tree_s, origins, dirs)
            t_hit, kind = _grass_returns(world, hits, origins, dirs, _rng(opts.seed, 1000 + ci))
            rng_noise = _rng(opts.seed, 5000 + ci)
            meas, intensity, true_pts = _measure(
                lc, opts.noise, hits, t_hit, kind, origins, dirs, rng_noise, tally
            )
            tally.counts += np.bincount(kind, minlength=4)
            _note_ground_ahead(tally, beams["bearings"], b - a, kind, R_v, true_pts, origins)
            # Ground first seen, for observed_at of theta(l).
            gmask = kind == GROUND
            _update_first_seen(
                planes_l, true_pts[gmask], tb[gmask], robot.terrain.dem_cell_m, robot.footprint
            )
            scans_w.write(_scan_table(stamps_unix[a:b], geo, lc, meas, intensity))
            ret_w.write(_returns_table(a, b, geo["n_beams"], tb, kind, true_pts, label_dict))
            if progress is not None:
                progress(b, n_scans)
    return _laser_summary(n_scans, geo["n_beams"], tally, planes_l)


def _beam_model(lc) -> dict:
    """The laser's scan geometry, beam bearings, time offsets, directions and mount."""
    geo = scan_geometry(lc)
    n_beams = geo["n_beams"]
    bearings = beam_bearings(n_beams, geo["angle_min"], geo["angle_increment"])
    offsets = beam_time_offsets(
        n_beams, geo["time_increment"], geo["interlace"], geo["mirror_period_s"]
    )
    return {
        "geo": geo,
        "bearings": bearings,
        "offsets": offsets,
        "dirs_laser": beam_directions(bearings),
        "R_vl": euler_to_matrix(*np.radians(lc.mount_rpy_deg)),
        "t_vl": np.asarray(lc.mount_xyz_m),
    }


def _scan_stamps(poses: dict, beams: dict, lc) -> tuple[int, np.ndarray, np.ndarray]:
    """The number of scans, their true start times (GPS SOW) and the laser's own stamps
    (UNIX, with its time offset)."""
    t_fine = poses["t_fine"]
    period = beams["geo"]["scan_period_s"]
    # Scans start after and end before the INS log, as on a real vehicle.
    first = t_fine[0] + 0.5
    last = t_fine[-1] - 0.5 - beams["offsets"][-1]
    n_scans = int(np.floor((last - first) / period)) + 1
    stamps_true = first + np.arange(n_scans) * period
    stamps_unix = gps_sow_to_unix(stamps_true - lc.time_offset_s, poses["week"], LEAP_S)
    return n_scans, stamps_true, stamps_unix


def _chunk_rays(poses: dict, beams: dict, stamps: np.ndarray):
    """Each beam's true time, the laser origin and the ray direction at it, and the
    vehicle attitude, for a chunk of scans."""
    tb = (stamps[:, None] + beams["offsets"][None, :]).ravel()
    p_v, R_v = interpolate_poses(poses["t_fine"], poses["p_fine"], poses["R_fine"], tb)
    origins = p_v + R_v @ beams["t_vl"]
    R_l = R_v @ beams["R_vl"]
    dirs = np.einsum("nij,nj->ni", R_l, np.tile(beams["dirs_laser"], (stamps.size, 1)))
    return tb, origins, dirs, R_v


def _cast_chunk(world: World, tree_s: np.ndarray, origins, dirs):
    """Ray-cast a chunk against the terrain tile and the trees around its laser positions."""
    win = world.grid.window(origins[:, 0], origins[:, 1], RAY_REACH_M)
    tile = sample_grid(world.terrain, world.grid, win)
    s_lo = world.grid.s0 + win[0] * world.grid.cell_m - 2.0
    s_hi = world.grid.s0 + win[1] * world.grid.cell_m + 2.0
    trees = world.trees.select((tree_s > s_lo) & (tree_s < s_hi))
    trunk_all, canopy_all = tree_meshes(trees)
    local0 = np.array([origins[:, 0].mean(), origins[:, 1].mean(), origins[:, 2].mean()])
    scene = Scene(tile, trunk_all, canopy_all, local0)
    return scene.cast(origins, dirs)


def _grass_returns(world: World, hits, origins, dirs, rng):
    """(t_hit, kind) with some ground rays stopped on grass blades 0-15 cm above the ground."""
    t_hit = hits.t_hit.copy()
    kind = hits.kind.copy()
    g = kind == GROUND
    hp = origins[g] + t_hit[g, None] * dirs[g]
    gh, gd = world.grass.at(hp[:, 0], hp[:, 1])
    blade = rng.random(g.sum()) < gd
    if blade.any():
        idx = np.flatnonzero(g)[blade]
        u = gh[blade] * rng.uniform(0.15, 1.0, blade.sum())
        t_blade, ok = _grass_hit(world.terrain, origins[idx], dirs[idx], t_hit[idx], u, gh[blade])
        t_hit[idx[ok]] = t_blade[ok]
        kind[idx[ok]] = VEGETATION
    return t_hit, kind


def _measure(lc, noise, hits, t_hit, kind, origins, dirs, rng_noise, tally: _LaserTally):
    """(measured range, intensity, true point) per beam. Beyond the range limit and
    dropped returns become misses in ``kind`` (changed in place)."""
    too_far = np.isfinite(t_hit) & (t_hit > lc.range_max_m)
    kind[too_far] = MISS
    hit = kind != MISS
    true_pts = origins + np.where(hit, t_hit, np.nan)[:, None] * dirs
    # Measured range: noise and quantisation, dropouts, no-return value.
    meas = t_hit.copy()
    if noise:
        e = rng_noise.standard_normal(meas.shape) * lc.range_noise_sigma_m
        meas = meas + e
        if lc.range_resolution_m > 0:
            meas = np.round(meas / lc.range_resolution_m) * lc.range_resolution_m
        drop = hit & (rng_noise.random(meas.shape) < lc.dropout_probability)
        tally.n_dropout += int(drop.sum())
        kind[drop] = MISS
        hit &= ~drop
        tally.noise_sq += float(np.sum((meas[hit] - t_hit[hit]) ** 2))
        tally.n_noise += int(hit.sum())
        true_pts[drop] = np.nan
    meas = np.where(hit, meas, no_return_range(lc))
    intensity = _intensity(kind, dirs, hits.normal, t_hit, rng_noise if noise else None)
    return meas, intensity, true_pts


def _note_ground_ahead(tally: _LaserTally, bearings, n_scans, kind, R_v, true_pts, origins):
    """How far ahead of the laser the beam plane meets the ground (centre beams)."""
    centre = np.tile(np.abs(bearings) < np.radians(5), n_scans) & (kind == GROUND)
    if centre.any():
        head = R_v[centre][:, :, 0].copy()
        head[:, 2] = 0.0
        head /= np.linalg.norm(head, axis=1, keepdims=True)
        fwd = np.einsum("ij,ij->i", true_pts[centre] - origins[centre], head)
        tally.ground_fwd.append(fwd)


def _scan_table(stamps_unix, geo: dict, lc, meas, intensity) -> pa.Table:
    nb = stamps_unix.size
    n_beams = geo["n_beams"]
    return pa.table(
        {
            "stamp": stamps_unix,
            "angle_min": np.full(nb, geo["angle_min"]),
            "angle_increment": np.full(nb, geo["angle_increment"]),
            "time_increment": np.full(nb, geo["time_increment"]),
            "range_min": np.full(nb, lc.range_min_m),
            "range_max": np.full(nb, lc.range_max_m),
            "ranges": _list_array(meas.astype(np.float32), nb, n_beams),
            "intensities": _list_array(intensity.astype(np.float32), nb, n_beams),
        },
        schema=SCAN_SCHEMA,
    )


def _returns_table(a, b, n_beams, tb, kind, true_pts, label_dict) -> pa.Table:
    return pa.table(
        {
            "scan": np.repeat(np.arange(a, b, dtype=np.int32), n_beams),
            "beam": np.tile(np.arange(n_beams, dtype=np.int16), b - a),
            "t": tb,
            "label": pa.DictionaryArray.from_arrays(pa.array(kind, pa.int8()), label_dict),
            "x": true_pts[:, 0],
            "y": true_pts[:, 1],
            "z": true_pts[:, 2],
        },
        schema=RETURNS_SCHEMA,
    )


def _laser_summary(n_scans: int, n_beams: int, tally: _LaserTally, planes_l: dict) -> dict:
    fwd = np.concatenate(tally.ground_fwd) if tally.ground_fwd else np.zeros(0)
    noise_rms = float(np.sqrt(tally.noise_sq / tally.n_noise)) if tally.n_noise else 0.0
    return {
        "scans": int(n_scans),
        "beams_per_scan": int(n_beams),
        "returns": int(n_scans * n_beams),
        "labels": {name: int(c) for name, c in zip(LABELS, tally.counts, strict=True)},
        "dropouts": int(tally.n_dropout),
        "range_noise_rms_m": noise_rms,
        "ground_ahead_of_laser_m": float(np.median(fwd)) if fwd.size else float("nan"),
        "wheel_first": planes_l["first"],
    }


def _grass_hit(terrain, origins, dirs, t_ground, u, height, iterations: int = 4):
    """Where a ray is ``u`` above the true ground before reaching it (a grass blade).

    Newton steps on h(t) = z_ray(t) - z_ground(x(t), y(t)) - u along the ray, from the
    ground hit. Returns (t, ok); ok False where the ray does not pass through the grass
    layer within 1 m before its ground hit (then the ground return stands).
    """

    def above(t):
        p = origins + t[:, None] * dirs
        return p[:, 2] - terrain.height(p[:, 0], p[:, 1])

    t = t_ground.copy()
    eps = 1e-3
    for _ in range(iterations):
        h = above(t) - u
        dh = (above(t + eps) - u - h) / eps
        dh = np.where(np.abs(dh) < 1e-3, -1e-3, dh)
        t = np.clip(t - h / dh, t_ground - 1.0, t_ground)
    final = above(t)
    ok = (np.abs(final - u) < 2e-3) & (final > 0.0) & (final <= height + 1e-9) & (t > 0)
    return t, ok


def _update_first_seen(planes_l: dict, pts, t, cell: float, fp) -> None:
    """Fold one chunk's ground returns into each l's per-wheel first-seen time."""
    if len(t) == 0:
        return
    x0 = np.floor(pts[:, 0].min() / cell) * cell
    y0 = np.floor(pts[:, 1].min() / cell) * cell
    shape = (int((pts[:, 1].max() - y0) / cell) + 2, int((pts[:, 0].max() - x0) / cell) + 2)
    first = first_seen_grid(pts[:, 0], pts[:, 1], t, x0, y0, cell, shape)
    sel = (planes_l["x"] > x0 - 1) & (planes_l["x"] < x0 + shape[1] * cell + 1)
    sel &= (planes_l["y"] > y0 - 1) & (planes_l["y"] < y0 + shape[0] * cell + 1)
    if not sel.any():
        return
    wf = wheel_first_seen(
        first,
        x0,
        y0,
        cell,
        planes_l["cx"][sel],
        planes_l["cy"][sel],
        planes_l["yaw"][sel],
        fp.wheel_radius_m,
        fp.wheel_width_m,
    )
    planes_l["first"][sel] = np.minimum(planes_l["first"][sel], wf)


def _list_array(values: np.ndarray, n_rows: int, n_per_row: int) -> pa.ListArray:
    offsets = np.arange(0, (n_rows + 1) * n_per_row, n_per_row, dtype=np.int32)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(values))


def _intensity(kind, dirs, normal, t_hit, rng):
    """A simple reflectivity model: material albedo times incidence, 0 for no echo."""
    albedo = np.array([140.0, 90.0, 170.0, 0.0])[kind]
    cos_inc = np.abs(np.einsum("ij,ij->i", dirs, np.nan_to_num(normal)))
    val = albedo * (0.3 + 0.7 * cos_inc)
    if rng is not None:
        val = val + rng.normal(0, 4.0, val.shape)
    return np.clip(np.where(kind == MISS, 0.0, val), 0, 255)


# --------------------------------------------------------------------------- truth
def _write_truth_terrain(path: Path, world: World) -> None:
    """The true height grid (lane-aligned, float32 heights), sampled block by block
    into a memory-mapped array and streamed into the npz: memory stays bounded."""
    spec = world.grid
    scratch = path.with_name(f".{path.stem}.heights.npy")
    heights = np.lib.format.open_memmap(
        scratch, mode="w+", dtype=np.float32, shape=(spec.ny, spec.nx)
    )
    cols = max(1, int(1e6 // spec.ny))
    for i in range(0, spec.nx, cols):
        g = sample_grid(world.terrain, spec, (i, min(spec.nx, i + cols), 0, spec.ny))
        heights[:, i : i + g.shape[1]] = g.heights
    heights.flush()
    del heights
    x0, y0 = spec.origin_xy()
    try:
        save_npz(
            path,
            heights=scratch,
            origin=np.array([x0, y0]),
            cell=np.array(spec.cell_m),
            yaw=np.array(world.lane.azimuth),
            lane_s0_n0=np.array([spec.s0, spec.n0]),
        )
    finally:
        scratch.unlink(missing_ok=True)


def _truth_planes(
    world: World, traj: pd.DataFrame, robot: AamrConfig, planes_l: dict, wheel_first: np.ndarray
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """True theta(l) over the whole trajectory: the footprint at the true pose of each l
    (the path itself), resting on the analytic terrain (synth.truth, which shares no code
    with the model stage), and when the laser had first seen the ground under it; and
    the wheels' contacts, one row per l and wheel (the columns of model/contacts.parquet
    but ``bridged``)."""
    fp = robot.footprint
    l = planes_l["l"]
    t, yaw = _times_and_yaw_at(traj, l, planes_l["yaw"])
    planes, contacts = true_planes(
        world.terrain.height,
        planes_l["x"],
        planes_l["y"],
        yaw,
        fp.wheels_xy_m,
        fp.wheel_radius_m,
        fp.wheel_width_m,
    )
    obs = observed_at(wheel_first)
    n_wheels = contacts.z.shape[1]
    wheels = pd.DataFrame(
        {
            "l": np.repeat(l, n_wheels),
            "t": np.repeat(t, n_wheels),
            "wheel": np.tile(np.arange(n_wheels, dtype=np.int16), len(l)),
            "x": contacts.x.ravel(),
            "y": contacts.y.ravel(),
            "z": np.where(contacts.valid, contacts.z, np.nan).ravel(),
            "valid": contacts.valid.ravel(),
        }
    )
    theta = pd.DataFrame(
        {
            "l": l,
            "t": t,
            "x": planes_l["x"],
            "y": planes_l["y"],
            "yaw": yaw,
            "h": planes.h,
            "roll": planes.roll,
            "pitch": planes.pitch,
            "nx": planes.nx,
            "ny": planes.ny,
            "nz": planes.nz,
            "valid": planes.valid,
            "observed_at": np.where(np.isfinite(obs), obs, np.nan),
        }
    )
    return theta, wheels


def _times_and_yaw_at(traj: pd.DataFrame, l, path_yaw):
    """The truth trajectory's time at each l, and the path's yaw at l on the branch of
    the trajectory's unwrapped yaw (whose first sample is in [-pi, pi])."""
    tl = traj["l"].to_numpy(float)
    keep = np.concatenate([[True], np.diff(tl) > 1e-12])  # a stopped vehicle repeats l
    t = np.interp(l, tl[keep], traj["t"].to_numpy(float)[keep])
    ref = np.interp(l[0], tl[keep], np.unwrap(traj["yaw"].to_numpy(float))[keep])
    turns = np.round((ref - path_yaw[0]) / (2 * np.pi))
    return t, path_yaw + 2 * np.pi * turns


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
