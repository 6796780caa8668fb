"""The ingest stage's computation that other commands share (calibrate, replay): a
dataset's sources opened and checked against its rig, the navigation read and checked,
the registration of scans with it, and the trajectory as a table."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from ..config import IngestConfig
from ..errors import DataError
from ..frames import matrix_from_quat
from ..geodesy import EnuOrigin
from ..io import input_record
from ..timebase import SECONDS_PER_WEEK
from .dataset import Dataset, DatasetSpec
from .poses import (
    GapRule,
    PoseTable,
    check_ins,
    combine_rates,
    default_origin,
    order_records,
    travelled_distance,
    vehicle_poses,
)
from .register import (
    LaserClock,
    Registration,
)
from .sources import guess_format, read_ins
from .types import InsRecords


@dataclass
class IngestOptions:
    """Overrides of dataset.toml (formats, the laser's clock offset)."""

    ins_format: str | None = None
    laser_format: str | None = None
    time_offset_s: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.time_offset_s is not None and not math.isfinite(self.time_offset_s):
            raise DataError(
                f"--time-offset-s: the laser's clock offset must be a finite number of "
                f"seconds, got {self.time_offset_s!r}"
            )

    def recorded(self) -> dict[str, Any]:
        return {
            "ins_format": self.ins_format,
            "laser_format": self.laser_format,
            "time_offset_s": self.time_offset_s,
        }


@dataclass(frozen=True)
class Sources:
    """A dataset's INS and laser sources with the formats and time bases they are read
    in, and the defaults taken where dataset.toml says nothing (one line each, for the
    manifest's warnings)."""

    ds: Dataset
    ins_path: Path
    laser_path: Path
    ins_format: str
    laser_format: str
    ins_base: str = "gps_sow"
    laser_base: str = "unix"
    defaults: tuple[str, ...] = ()

    @property
    def spec(self) -> DatasetSpec:
        spec: DatasetSpec = self.ds.spec
        return spec

    def records(self) -> dict[str, dict[str, Any]]:
        """The ingest stage's inputs: absolute path and SHA-256 of each source."""
        return {
            "dataset/dataset.toml": input_record(Path(self.ds.toml).resolve()),
            "dataset/ins": input_record(Path(self.ins_path).resolve()),
            "dataset/laser": input_record(Path(self.laser_path).resolve()),
        }


def open_sources(dataset_dir: Path | str, opts: IngestOptions) -> Sources:
    """The dataset's sources and their formats (dataset.toml, the overrides, or guessed
    from the files when they say "auto")."""
    ds = Dataset(dataset_dir)
    ins_path = ds.source(ds.spec.ins.path, "ins")
    laser_path = ds.source(ds.spec.laser.path, "laser")
    ins_fmt = opts.ins_format or ds.spec.ins.format
    laser_fmt = opts.laser_format or ds.spec.laser.format
    ins_fmt = guess_format(ins_path) if ins_fmt == "auto" else ins_fmt
    laser_fmt = guess_format(laser_path) if laser_fmt == "auto" else laser_fmt
    defaults = []
    bases = {}
    for which, fmt in (("ins", ins_fmt), ("laser", laser_fmt)):
        bases[which], stated = ds.spec.time_base(which, fmt)
        if not stated:
            defaults.append(
                f"{ds.toml}: {which}.time_base not stated: taken as {bases[which]!r} "
                f"(the {fmt} format's own)"
            )
    return Sources(
        ds,
        ins_path,
        laser_path,
        ins_fmt,
        laser_fmt,
        bases["ins"],
        bases["laser"],
        tuple(defaults),
    )


# What a rig must state, as no log says it: the key, what it is, the `aamr init` option.
RIG_KEYS = (
    (
        "laser",
        "mount_xyz_m",
        "the laser's position on the vehicle (m; vehicle frame: x "
        "forward, y left, z up from the ground under the wheels)",
        "--mount-xyz X,Y,Z",
    ),
    (
        "laser",
        "mount_rpy_deg",
        "the laser's orientation on the vehicle (deg, ZYX roll, pitch, yaw; pitch > 0 looks down)",
        "--mount-rpy R,P,Y",
    ),
    (
        "ins",
        "lever_arm_m",
        "where the pose source reports its position, in the vehicle "
        "frame (m; [0, 0, 0] for odometry of the vehicle frame itself)",
        "--lever-arm X,Y,Z",
    ),
)


def check_rig(src: Sources) -> list[str]:
    """Refuse a dataset whose rig is unstated (the mount and the lever arm, which no log
    carries); the defaults it does take, one line each."""
    spec = src.spec
    for sensor, key, what, option in RIG_KEYS:
        if getattr(getattr(spec.sensors, sensor), key) is None:
            raise DataError(
                f"{src.ds.toml}: sensors.{sensor}.{key} is not stated: {what}; no log "
                f"carries it: state it in the file (or `aamr init {option}`)"
            )
    notes = []
    if not spec.stated("laser", "time_offset_s"):
        notes.append(
            f"{src.ds.toml}: sensors.laser.time_offset_s not stated: the laser's clock is "
            "taken as the pose source's (offset 0 s)"
        )
    if not spec.stated("ins", "boresight_rpy_deg"):
        notes.append(
            f"{src.ds.toml}: sensors.ins.boresight_rpy_deg not stated: the pose source's "
            "attitude is taken as the vehicle's (no rotation)"
        )
    if spec.interlace > 1 and not spec.stated("laser", "mirror_hz"):
        raise DataError(
            f"{src.ds.toml}: sensors.laser.mirror_hz is not stated: an interlaced laser "
            f"(interlace {spec.interlace}) times its sweeps by its mirror's rate"
        )
    return notes


@dataclass
class Navigation:
    """The vehicle's poses in the dataset's ENU frame and what reading them noticed."""

    poses: PoseTable
    origin: EnuOrigin | None
    warnings: list[str]
    max_gap_s: float = 0.05  # a longer interval between two poses is a gap
    gap_rule: str = ""  # where that limit comes from, for messages
    heights: str = "ellipsoidal"  # the datum of the positions' heights


def unwrap_week(t: np.ndarray, warnings: list[str], source: str) -> np.ndarray:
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


def check_motion(poses: PoseTable, source: Path, icfg: IngestConfig) -> None:
    """Refuse a position or attitude jump: two records further apart, or turned further
    from each other, than a ground vehicle moves between them (``max_speed_m_s``,
    ``max_rate_deg_s``); the first such record is named."""
    dt = np.diff(poses.t)
    dp = np.linalg.norm(np.diff(poses.position, axis=0), axis=1)
    dot = np.abs(np.einsum("ij,ij->i", poses.quat[:-1], poses.quat[1:]))
    turn = np.degrees(2.0 * np.arccos(np.clip(dot, -1.0, 1.0)))
    for value, limit, unit, what, key in (
        (dp, icfg.max_speed_m_s, "m", "position", "max_speed_m_s"),
        (turn, icfg.max_rate_deg_s, "deg", "attitude", "max_rate_deg_s"),
    ):
        fast = value > limit * dt
        if fast.any():
            k = int(np.flatnonzero(fast)[0])
            raise DataError(
                f"{source}: the {what} jumps {value[k]:.2f} {unit} in {dt[k]:.3f} s after "
                f"t = {poses.t[k]:.3f} s ({value[k] / max(dt[k], 1e-12):.0f} {unit}/s; limit "
                f"[ingest] {key} = {limit:g}): a bad INS record?"
            )


def check_attitude(poses: PoseTable, src: Sources, icfg: IngestConfig) -> None:
    """Refuse a vehicle tilted beyond ``max_tilt_deg`` for most of the run: the pose
    source's attitude is then in another frame than the vehicle's ENU/FLU one."""
    R = matrix_from_quat(poses.quat)
    tilt = np.degrees(np.arccos(np.clip(R[:, 2, 2], -1.0, 1.0)))
    share = float(np.mean(tilt > icfg.max_tilt_deg))
    if share > 0.5:
        roll, pitch, _ = poses.euler()
        raise DataError(
            f"{src.ins_path}: the vehicle is tilted more than {icfg.max_tilt_deg:g} deg "
            f"in {share:.0%} of its poses (median roll {np.degrees(np.median(roll)):.1f}, "
            f"pitch {np.degrees(np.median(pitch)):.1f} deg): the attitude is not in the "
            "vehicle's frame (ENU world, FLU body: REP 103 / REP 145); state the pose "
            f"source's rotation on the vehicle as sensors.ins.boresight_rpy_deg in "
            f"{src.ds.toml} ([ingest] max_tilt_deg)"
        )


def check_origin(
    ins: InsRecords, origin: EnuOrigin | None, src: Sources, icfg: IngestConfig
) -> None:
    """Refuse an ENU origin farther from an INS position than ``max_origin_distance_m``:
    the tangent plane E^I tilts against the site's level by the distance over the Earth's
    radius, and every roll and pitch with it (a flat lane 4500 km away reads 40 deg)."""
    lat, lon = ins.lat_deg, ins.lon_deg
    if origin is None or lat is None or lon is None:
        return
    from ..geodesy import EARTH_RADIUS_M, farthest_from_origin

    tilt, k = farthest_from_origin(origin, ins.lat_deg, ins.lon_deg)
    dist = tilt * EARTH_RADIUS_M
    limit = icfg.max_origin_distance_m
    if not dist <= limit:
        where = (
            f"{src.ds.toml}: frame.enu_origin ({origin.lat_deg:g}, {origin.lon_deg:g})"
            if src.spec.frame.enu_origin
            else f"{src.ins_path}: the first fix, the ENU origin,"
        )
        raise DataError(
            f"{where} is {dist / 1e3:.4g} km from the INS position at t = {ins.t[k]:.3f} s "
            f"({float(lat[k]):.5f}, {float(lon[k]):.5f}; limit [ingest] "
            f"max_origin_distance_m = {limit:g}): its tangent plane tilts "
            f"{math.degrees(tilt):.3g} deg against the site's level; "
            "state an origin at the site"
        )


def check_heights(ins: InsRecords, src: Sources, warnings: list[str]) -> tuple[InsRecords, str]:
    """A GNSS source's heights as WGS 84 ellipsoidal heights: taken so where
    dataset.toml says nothing (a warning), converted from mean sea level with the
    geoid of PROJ's data where it says "msl" (kept, with a warning, where PROJ has none)."""
    if ins.kind != "geodetic_enu":
        return ins, "ellipsoidal"
    datum = src.spec.ins.altitude
    if datum is None:
        warnings.append(
            f"{src.ds.toml}: ins.altitude not stated: the fixes' altitudes are taken as "
            "WGS 84 ellipsoidal heights (as sensor_msgs/NavSatFix defines them); many "
            'receivers write heights above mean sea level: then state altitude = "msl"'
        )
        return ins, "ellipsoidal"
    if datum == "ellipsoidal":
        return ins, "ellipsoidal"
    from ..geodesy import msl_to_ellipsoidal

    h, how = msl_to_ellipsoidal(ins.lat_deg, ins.lon_deg, ins.h_m)
    if h is None:
        warnings.append(
            f'{src.ds.toml}: ins.altitude = "msl": {how}; heights are kept above mean '
            "sea level (the cloud's z and the exports' heights are then not ellipsoidal)"
        )
        return ins, "msl"
    ins.h_m = h
    return ins, f"ellipsoidal (from msl, {how})"


def read_navigation(src: Sources, icfg: IngestConfig | None = None) -> Navigation:
    """INS records -> checked, ordered vehicle poses in ENU (no position jumps, no
    vehicle on its side), each source at its own rate, and its pose gap limit."""
    icfg = icfg or IngestConfig()
    warnings: list[str] = list(src.defaults)
    warnings += check_rig(src)
    ins = read_ins(src.ins_path, src.spec.ins, src.ins_format)
    check_ins(ins)
    if src.ins_base == "gps_sow":
        ins.t = unwrap_week(ins.t, warnings, str(src.ins_path))
    ins = order_records(ins, warnings)
    ins, heights = check_heights(ins, src, warnings)
    rule = GapRule(icfg.max_pose_gap_intervals, icfg.max_pose_gap_s)
    ins, gap_s, gap_rule = combine_rates(ins, rule)
    gap_rule = f"{gap_rule}: {gap_s * 1e3:.1f} ms"
    spec = src.spec
    origin: EnuOrigin | None
    if spec.frame.enu_origin:
        origin = spec.frame.enu_origin.origin()
    else:
        origin = default_origin(ins)
        if origin is not None:
            warnings.append(
                f"{src.ds.toml}: frame.enu_origin not stated: the first fix "
                f"({origin.lat_deg:.7f}, {origin.lon_deg:.7f}, {origin.h_m:.2f} m)"
            )
    check_origin(ins, origin, src, icfg)
    poses = vehicle_poses(ins, spec.sensors.ins, origin)
    check_motion(poses, src.ins_path, icfg)
    check_attitude(poses, src, icfg)
    return Navigation(poses, origin, warnings, gap_s, gap_rule, heights)


def registration(
    src: Sources, nav: Navigation, icfg: IngestConfig, opts: IngestOptions
) -> Registration:
    """The laser's mount, clock and limits, bound to the vehicle's poses."""
    spec, lc = src.spec, src.spec.sensors.laser
    clock = LaserClock(
        laser_base=src.laser_base,
        ins_base=src.ins_base,
        gps_week=spec.time.gps_week,
        leap_s=spec.time.leap_seconds_s,
        offset_s=lc.time_offset_s if opts.time_offset_s is None else opts.time_offset_s,
        ins_t0=float(nav.poses.t[0]),
        source=str(src.ds.toml),
    )
    p = nav.poses
    return Registration.of(
        p.t,
        p.position,
        p.quat,
        lc.mount_xyz_m,
        lc.mount_rpy_deg,
        clock,
        interlace=spec.interlace,
        mirror_period_s=1.0 / lc.mirror_hz,
        max_pose_gap_s=nav.max_gap_s,
        no_return_value_m=lc.no_return_value_m,
        no_return_at_range_max=lc.no_return_at_range_max,
        range_min_m=lc.range_min_m if spec.stated("laser", "range_min_m") else None,
    )


def trajectory_table(nav: Navigation, src: Sources, icfg: IngestConfig) -> pa.Table:
    """The vehicle's poses with ZYX angles and travelled distance l."""
    p = nav.poses
    roll, pitch, yaw = p.euler()
    l = travelled_distance(
        p.t, p.position, src.spec.analysis.l_origin_time_s, icfg.l_smoothing_s, str(src.ds.toml)
    )
    check_window_in(l, src)
    x, y, z = p.position.T
    return pa.table(
        {"t": p.t, "x": x, "y": y, "z": z, "roll": roll, "pitch": pitch, "yaw": yaw, "l": l}
    )


def check_window_in(l: np.ndarray, src: Sources) -> None:
    """The analysed window that dataset.toml sets must lie within the travelled
    distance of the trajectory (the model and the simulation cover only that)."""
    win = src.spec.analysis.window_l_m
    if win is not None and not (l[0] <= win[0] and win[1] <= l[-1]):
        raise DataError(
            f"{src.ds.toml}: analysis.window_l_m [{win[0]:g}, {win[1]:g}] m is not within "
            f"the trajectory's travelled distance l in [{l[0]:.2f}, {l[-1]:.2f}] m"
        )
