"""`aamr ingest`: read a raw dataset, register every laser return with the INS poses,
write RUN/ingest/ (points.parquet, trajectory.parquet, cloud.ply, manifest.json).

The stage folder is built under a temporary name and renamed when complete (the
manifest is written last); a failure leaves any previous RUN/ingest/ as it was.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from ..config import AamrConfig, to_plain
from ..errors import DataError
from ..io import (
    ChunkedParquetWriter,
    PlyPointWriter,
    atomic_dir,
    input_record,
    package_versions,
    sha256_file,
    write_json,
    write_parquet,
)
from ..timebase import SECONDS_PER_WEEK, gps_sow_to_unix, unix_to_gps_sow
from .dataset import Dataset
from .poses import check_ins, default_origin, order_records, travelled_distance, vehicle_poses
from .register import (
    RANGE_REASONS,
    TIME_REASONS,
    PoseInterpolator,
    beam_times,
    laser_to_vehicle,
    locate_scans,
    sanitise_ranges,
)
from .sources import guess_format, iter_scans, read_ins

POINTS_SCHEMA = pa.schema(
    [
        ("t", pa.float64()),
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("z", pa.float64()),
        ("range", pa.float32()),
        ("bearing", pa.float32()),
        ("intensity", pa.float32()),
        ("scan", pa.int32()),
        ("beam", pa.int16()),
    ]
)


@dataclass
class IngestOptions:
    """Command-line overrides of dataset.toml."""

    ins_format: str | None = None
    laser_format: str | None = None
    time_offset_s: float | None = None
    extra: dict = field(default_factory=dict)


def _laser_to_ins_time(
    t, laser_base: str, ins_base: str, week: int | None, leap: float, toml: Path, ins_t0: float
):
    """Laser stamps in the INS's time base. Stamps in GPS seconds of week restart at 0
    after a week boundary: those more than half a week before the INS's first record
    belong to the next week (as the INS's own times, unwrapped by _unwrap_week)."""
    t = np.asarray(t, dtype=float)
    if laser_base == "gps_sow":
        ref = ins_t0 if ins_base == "gps_sow" else None
        if ref is None and week is not None:
            ref = float(unix_to_gps_sow(ins_t0, week, leap))
        if ref is not None:
            t = np.where(t < ref - SECONDS_PER_WEEK / 2, t + SECONDS_PER_WEEK, t)
    if laser_base == ins_base:
        return t
    if week is None:
        raise DataError(
            f"{toml}: time.gps_week is needed to relate the laser's {laser_base} "
            f"stamps to the INS's {ins_base} times"
        )
    if laser_base == "unix":
        return unix_to_gps_sow(t, week, leap)
    return gps_sow_to_unix(t, week, leap)


def _unwrap_week(t: np.ndarray, warnings: list[str], source: str) -> np.ndarray:
    """GPS seconds of week restart at 0 each Sunday: keep a run that spans one monotonic."""
    jumps = np.flatnonzero(np.diff(t) < -SECONDS_PER_WEEK / 2)
    if jumps.size:
        t = t.copy()
        for j in jumps:
            t[j + 1 :] += SECONDS_PER_WEEK
        warnings.append(
            f"{source}: the run crosses a GPS week boundary; times after it are "
            "counted in the first week"
        )
    return t


def run_ingest(
    dataset_dir: Path | str,
    run_dir: Path | str,
    cfg: AamrConfig,
    opts: IngestOptions | None = None,
    progress=None,
) -> dict:
    """Ingest ``dataset_dir`` into ``run_dir/ingest``; returns the manifest."""
    t_start = time.perf_counter()
    opts = opts or IngestOptions()
    ds = Dataset(dataset_dir)
    spec = ds.spec
    icfg = cfg.ingest
    warnings: list[str] = []
    timings: dict[str, float] = {}

    ins_path = ds.source(spec.ins.path, "ins")
    laser_path = ds.source(spec.laser.path, "laser")
    ins_fmt = opts.ins_format or spec.ins.format
    laser_fmt = opts.laser_format or spec.laser.format
    ins_fmt = guess_format(ins_path) if ins_fmt == "auto" else ins_fmt
    laser_fmt = guess_format(laser_path) if laser_fmt == "auto" else laser_fmt

    # INS -> vehicle poses.
    t0 = time.perf_counter()
    ins = read_ins(ins_path, spec.ins, ins_fmt)
    check_ins(ins)
    if spec.ins.time_base == "gps_sow":
        ins.t = _unwrap_week(ins.t, warnings, str(ins_path))
    ins = order_records(ins, warnings)
    origin = spec.frame.enu_origin.origin() if spec.frame.enu_origin else default_origin(ins)
    poses = vehicle_poses(ins, spec.sensors.ins, origin)
    timings["ins_s"] = time.perf_counter() - t0

    lc = spec.sensors.laser
    offset = lc.time_offset_s if opts.time_offset_s is None else opts.time_offset_s
    t_vl, R_vl = laser_to_vehicle(lc.mount_xyz_m, lc.mount_rpy_deg)
    interp = PoseInterpolator(poses.position, poses.quat)
    interlace = spec.laser.interlace
    mirror_period = 1.0 / lc.mirror_hz
    week, leap = spec.time.gps_week, spec.time.leap_seconds_s

    counts = {r: 0 for r in (*RANGE_REASONS, *TIME_REASONS)}
    n_beams_total = 0
    n_scans = 0
    n_points = 0
    t_laser = [np.inf, -np.inf]
    first_gap: tuple[float, float] | None = None
    t_core = 0.0
    run_dir = Path(run_dir)
    with atomic_dir(run_dir / "ingest", force=True) as tmp:
        ply = PlyPointWriter(
            tmp / "cloud.ply", [("x", "f8"), ("y", "f8"), ("z", "f8"), ("intensity", "f4")]
        )
        try:
            with ChunkedParquetWriter(tmp / "points.parquet", POINTS_SCHEMA) as pw:
                t1 = time.perf_counter()
                for block in iter_scans(laser_path, spec.laser, laser_fmt, icfg.chunk_scans):
                    s, b = block.ranges.shape
                    n_scans += s
                    n_beams_total += s * b
                    tc = time.perf_counter()
                    stamps = (
                        _laser_to_ins_time(
                            block.stamps,
                            spec.laser.time_base,
                            spec.ins.time_base,
                            week,
                            leap,
                            ds.toml,
                            float(poses.t[0]),
                        )
                        + offset
                    )
                    tb = beam_times(stamps, block.time_increment, b, interlace, mirror_period)
                    t_laser[0] = min(t_laser[0], float(tb.min()))
                    t_laser[1] = max(t_laser[1], float(tb.max()))
                    bearing = block.angle_min[:, None] + block.angle_increment[:, None] * np.arange(
                        b
                    )
                    ok_r, why_r = sanitise_ranges(
                        block.ranges, block.range_min, block.range_max, lc.no_return_value_m
                    )
                    for k, name in enumerate(RANGE_REASONS):
                        counts[name] += int(np.count_nonzero(why_r == k))
                    idx, frac, why_t = locate_scans(poses.t, tb, icfg.max_pose_gap_s)
                    # Range-invalid beams are counted by range reason only.
                    why_t[~ok_r.ravel()] = -2
                    for k, name in enumerate(TIME_REASONS):
                        counts[name] += int(np.count_nonzero(why_t == k))
                    if first_gap is None and np.any(why_t == 1):
                        j = idx[np.flatnonzero(why_t == 1)[0]]
                        first_gap = (float(poses.t[j]), float(poses.t[j + 1]))
                    sel = np.flatnonzero(why_t == -1)
                    r = block.ranges.ravel()[sel]
                    bsel = bearing.ravel()[sel]
                    xyz = interp.transform(
                        idx[sel], frac[sel], r, np.cos(bsel), np.sin(bsel), t_vl, R_vl
                    )
                    t_core += time.perf_counter() - tc
                    scan_idx = (block.first_scan + sel // b).astype(np.int32)
                    inten = block.intensities.ravel()[sel]
                    pw.write(
                        pa.table(
                            {
                                "t": tb.ravel()[sel],
                                "x": xyz[:, 0],
                                "y": xyz[:, 1],
                                "z": xyz[:, 2],
                                "range": r.astype(np.float32),
                                "bearing": bsel.astype(np.float32),
                                "intensity": inten.astype(np.float32),
                                "scan": scan_idx,
                                "beam": (sel % b).astype(np.int16),
                            },
                            schema=POINTS_SCHEMA,
                        )
                    )
                    ply.write(x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], intensity=inten)
                    n_points += sel.size
                    if progress is not None:
                        progress(n_scans)
                timings["laser_s"] = time.perf_counter() - t1
                timings["core_s"] = t_core
                _check_outcome(
                    ds,
                    laser_path,
                    ins_path,
                    poses.t,
                    t_laser,
                    counts,
                    n_beams_total,
                    n_points,
                    icfg.max_dropped_share,
                    first_gap,
                )
            ply.close()
        except BaseException:
            ply.abort()
            raise

        roll, pitch, yaw = poses.euler()
        l = travelled_distance(
            poses.t, poses.position, spec.analysis.l_origin_time_s, icfg.l_smoothing_s
        )
        write_parquet(
            tmp / "trajectory.parquet",
            pd.DataFrame(
                {
                    "t": poses.t,
                    "x": poses.position[:, 0],
                    "y": poses.position[:, 1],
                    "z": poses.position[:, 2],
                    "roll": roll,
                    "pitch": pitch,
                    "yaw": yaw,
                    "l": l,
                }
            ),
        )
        dropped_time = counts["outside_span"] + counts["pose_gap"]
        timings["total_s"] = time.perf_counter() - t_start
        manifest = {
            "stage": "ingest",
            "dataset": ds.name,
            "inputs": {
                "dataset_toml": input_record(ds.toml),
                "ins": {**input_record(ins_path), "format": ins_fmt},
                "laser": {**input_record(laser_path), "format": laser_fmt},
            },
            "config": {
                "dataset": spec.model_dump(mode="json"),
                "aamr": to_plain(cfg),
                "overrides": {
                    "ins_format": opts.ins_format,
                    "laser_format": opts.laser_format,
                    "time_offset_s": opts.time_offset_s,
                },
            },
            "enu_origin": origin.as_dict() if origin else None,
            "time_base": {
                "ins": spec.ins.time_base,
                "laser": spec.laser.time_base,
                "gps_week": week,
                "leap_seconds_s": leap,
                "laser_time_offset_s_applied": offset,
            },
            "extrinsics": {
                "T_vehicle_laser": {"xyz_m": lc.mount_xyz_m, "rpy_deg": lc.mount_rpy_deg},
                "T_vehicle_ins": {
                    "xyz_m": spec.sensors.ins.lever_arm_m,
                    "rpy_deg": spec.sensors.ins.boresight_rpy_deg,
                },
            },
            "ins_span_s": [float(poses.t[0]), float(poses.t[-1])],
            "laser_span_s": t_laser,
            "counts": {
                "scans": n_scans,
                "beams": n_beams_total,
                "points": n_points,
                "ins_records": int(poses.t.size),
                "dropped": counts,
                "dropped_for_timing_share": dropped_time / max(n_beams_total, 1),
            },
            "timings": timings,
            "throughput": {
                "core_points_per_s": n_points / t_core if t_core > 0 else None,
                "end_to_end_points_per_s": n_points / timings["total_s"],
            },
            "warnings": warnings,
            "packages": package_versions(),
        }
        # Output hashes let later stages tell a stale or edited ingest/ from this one.
        manifest["outputs"] = {
            name: sha256_file(tmp / name)
            for name in ("points.parquet", "trajectory.parquet", "cloud.ply")
        }
        write_json(tmp / "manifest.json", manifest)
    return manifest


def _check_outcome(
    ds, laser_path, ins_path, t_ins, t_laser, counts, n_beams, n_points, max_share, first_gap
) -> None:
    """Fail loudly when the data cannot give a trustworthy cloud."""
    if n_beams == 0:
        raise DataError(f"{laser_path}: no laser scans")
    n_range = sum(counts[r] for r in RANGE_REASONS)
    if n_range == n_beams:
        raise DataError(
            f"{laser_path}: no valid range in any scan "
            f"({', '.join(f'{k} {counts[k]}' for k in RANGE_REASONS if counts[k])})"
        )
    if counts["outside_span"] >= n_beams - n_range:
        raise DataError(
            f"{laser_path}: no laser beam falls inside the INS span of {ins_path} "
            f"([{t_ins[0]:.3f}, {t_ins[-1]:.3f}] s against laser [{t_laser[0]:.3f}, "
            f"{t_laser[1]:.3f}] s); check the time bases, gps_week and the clock offset"
        )
    share = (counts["outside_span"] + counts["pose_gap"]) / n_beams
    if share > max_share:
        gap = (
            f"; first gap in {ins_path} between {first_gap[0]:.3f} and {first_gap[1]:.3f} s"
            if first_gap
            else ""
        )
        raise DataError(
            f"{ins_path}: {share:.1%} of the laser beams have no INS pose to interpolate "
            f"(outside the INS span: {counts['outside_span']}, inside INS gaps: "
            f"{counts['pose_gap']}; limit {max_share:.1%}){gap}"
        )
    if n_points == 0:
        raise DataError(f"{laser_path}: no laser return could be registered")
