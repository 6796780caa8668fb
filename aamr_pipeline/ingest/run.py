"""`aamr ingest`: read a raw dataset, register every laser return with the INS poses,
write RUN/ingest/ (points.parquet, trajectory.parquet, cloud.ply, manifest.json).

The stage reads in named steps — open the sources, read the navigation, register the
scans block by block (ingest.register.register_block), check the outcome, write — and
its folder is built under a temporary name (rundir): a failure leaves any previous
RUN/ingest/ as it was.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from ..config import AamrConfig, IngestConfig, to_plain
from ..errors import DataError
from ..io import ChunkedParquetWriter, PlyPointWriter
from ..results import IngestResult
from ..rundir import POINTS, STAGES, RunDir, StageWriter, stage_config
from .core import (
    IngestOptions,
    Navigation,
    Sources,
    open_sources,
    read_navigation,
    registration,
    trajectory_table,
)
from .register import (
    RANGE_REASONS,
    TIME_REASONS,
    Registration,
    register_block,
)
from .sources import iter_scans, sharing


def ingest_config(cfg: AamrConfig, opts: IngestOptions | None = None) -> dict:
    """What the ingest stage records as its config (and its fingerprint covers)."""
    return stage_config("ingest", to_plain(cfg), **(opts or IngestOptions()).recorded())


@dataclass
class Tally:
    """What the registration of every block added up to."""

    scans: int = 0
    beams: int = 0
    points: int = 0
    dropped: dict[str, int] = field(
        default_factory=lambda: {r: 0 for r in (*RANGE_REASONS, *TIME_REASONS)}
    )
    t_span: list[float] = field(default_factory=lambda: [np.inf, -np.inf])
    first_gap: tuple[float, float] | None = None
    core_s: float = 0.0
    looking_down: int = 0
    on_vehicle: int = 0
    intensity_span: list[float] = field(default_factory=lambda: [np.inf, -np.inf])
    last_stamp: float = -np.inf
    stamps_back: int = 0  # scans stamped before the scan ahead of them in the log
    stamps_repeated: int = 0  # scans stamped as the scan ahead of them
    # Every SAMPLE_SCANS-th scan's returns (x, y, z, t), for the consistency figure.
    sample: list = field(default_factory=list)

    def keep_sample(self, r) -> None:
        p = r.points
        sel = p["scan"] % SAMPLE_SCANS == 0
        self.sample.append(np.column_stack([p["x"][sel], p["y"][sel], p["z"][sel], p["t"][sel]]))

    def order(self, stamps: np.ndarray) -> None:
        """Count the scans out of time order and with a repeated stamp."""
        st = np.concatenate([[self.last_stamp], np.asarray(stamps, dtype=float)])
        d = np.diff(st)
        self.stamps_back += int(np.count_nonzero(d < 0))
        self.stamps_repeated += int(np.count_nonzero(d == 0))
        if st.size > 1:
            self.last_stamp = float(st[-1])

    def look(self, r, reg: Registration, box: np.ndarray | None) -> None:
        """Count the block's returns whose beam descends below the vehicle's horizontal
        (more than 2 deg: it can meet the ground) and those that lie on the vehicle
        itself (inside ``box``, its extent in the vehicle frame, where stated)."""
        b = r.points["bearing"].astype(float)
        if b.size:
            q = r.points["intensity"]
            lo, hi = self.intensity_span
            self.intensity_span = [min(lo, float(q.min())), max(hi, float(q.max()))]
        cb, sb = np.cos(b), np.sin(b)
        dz = cb * reg.R_vl[2, 0] + sb * reg.R_vl[2, 1]
        self.looking_down += int(np.count_nonzero(dz < -np.sin(np.radians(2.0))))
        if box is not None:
            rr = r.points["range"].astype(float)
            pv = reg.t_vl + rr[:, None] * (
                cb[:, None] * reg.R_vl[:, 0] + sb[:, None] * reg.R_vl[:, 1]
            )
            inside = np.all((pv >= box[0]) & (pv <= box[1]), axis=1)
            self.on_vehicle += int(np.count_nonzero(inside))

    def add(self, scans: int, r) -> None:
        self.scans += scans
        self.beams += r.beams
        self.points += r.n_points
        for k, v in r.dropped.items():
            self.dropped[k] += v
        self.t_span = [min(self.t_span[0], r.t_span[0]), max(self.t_span[1], r.t_span[1])]
        self.first_gap = self.first_gap or r.first_gap


def register_scans(
    src: Sources,
    reg: Registration,
    icfg: IngestConfig,
    out: StageWriter,
    progress,
    gap_rule: str = "",
    *,
    compiled: bool,
):
    """Every block of scans registered and written to points.parquet and cloud.ply;
    the outcome checked before the cloud is complete. A block is written on a second
    thread while the next one is read and registered (pyarrow's writer and the file
    writes release the GIL); at most two blocks wait to be written."""
    tally = Tally()
    ply = PlyPointWriter(
        out.path("cloud.ply"), [("x", "f8"), ("y", "f8"), ("z", "f8"), ("intensity", "f4")]
    )

    def write(pw: ChunkedParquetWriter, p: dict) -> None:
        pw.write(pa.table(p, schema=POINTS))
        ply.write(x=p["x"], y=p["y"], z=p["z"], intensity=p["intensity"])

    pending: list = []
    try:
        with (
            ChunkedParquetWriter(out.path("points.parquet"), POINTS) as pw,
            ThreadPoolExecutor(max_workers=1) as writer,
        ):
            # On an error the pool's exit waits for the writes under way, then the
            # Parquet writer removes its temporary file.
            for block in iter_scans(
                src.laser_path, src.spec.laser, src.laser_format, icfg.chunk_scans
            ):
                if tally.scans == 0:
                    check_step(src, block)
                tally.order(block.stamps)
                t0 = time.perf_counter()
                r = register_block(block, reg, compiled=compiled)
                tally.core_s += time.perf_counter() - t0
                tally.add(len(block), r)
                tally.look(r, reg, vehicle_box(src))
                tally.keep_sample(r)
                pending.append(writer.submit(write, pw, r.points))
                while len(pending) > 2:
                    pending.pop(0).result()
                if progress is not None:
                    progress(tally.scans)
            for f in pending:
                f.result()
            check_outcome(src, reg.pose_t, tally, icfg.max_dropped_share, gap_rule)
        ply.close()
    except BaseException:
        ply.abort()
        raise
    return tally


SAMPLE_SCANS = 4  # the consistency figure's subsample: every 4th scan
SAMPLE_MAX = 300_000  # and at most this many of its returns


def consistency(tally: Tally) -> dict:
    """How well overlapping parts of the cloud agree (calibrate.measure.consistency):
    the median point-to-plane distance between returns seen 3 s or more apart, on a
    subsample of the scans; None where the passes do not overlap."""
    from ..calibrate.measure import PairRule
    from ..calibrate.measure import consistency as measure

    t0 = time.perf_counter()
    s = np.concatenate(tally.sample) if tally.sample else np.zeros((0, 4))
    tally.sample = []
    if len(s) > SAMPLE_MAX:
        s = s[np.random.default_rng(0).choice(len(s), SAMPLE_MAX, replace=False)]
    xyz = s[:, :3] - (s[0, :3] if len(s) else 0.0)
    out = measure(xyz, s[:, 3], PairRule(max_queries=5000))
    out["sample_scans"] = SAMPLE_SCANS
    out["time_s"] = time.perf_counter() - t0
    return out


def check_step(src: Sources, block) -> None:
    """Where dataset.toml states the laser's angular resolution, the scans must step by
    it: a resolution (and the interlace that goes with it, the LMS 291's 0.5 deg in two
    sweeps) stated for another mode of the sensor times every beam wrongly."""
    spec = src.spec
    if not spec.stated("laser", "resolution_deg") or len(block) == 0:
        return
    res = abs(spec.sensors.laser.resolution_deg)
    step = abs(float(np.degrees(block.angle_increment[0])))
    if abs(step - res) > 0.01 * res:
        raise DataError(
            f"{src.laser_path}: the scans step {step:.4g} deg, while "
            f"sensors.laser.resolution_deg in {src.ds.toml} says {res:g} (with interlace "
            f"{spec.interlace}): state the resolution the sensor was run at"
        )


def vehicle_box(src: Sources) -> np.ndarray | None:
    """The vehicle's extent in its own frame ([[x, y, z] min, max]) where dataset.toml
    states its size ([sensors.vehicle] wheelbase_m, track_m), else None; from 5 cm
    above the ground, where no return on the ground falls."""
    spec = src.spec
    if not (spec.stated("vehicle", "wheelbase_m") and spec.stated("vehicle", "track_m")):
        return None
    v = spec.sensors.vehicle
    hx = v.wheelbase_m / 2 + v.wheel_radius_m
    hy = v.track_m / 2 + v.wheel_width_m / 2
    return np.array([[-hx, -hy, 0.05], [hx, hy, v.height_m]])


def look_notes(src: Sources, tally: Tally, icfg: IngestConfig) -> list[str]:
    """Warnings on what the laser sees: returns on the vehicle itself, a laser that
    hardly looks down (the model refuses it), a size not stated."""
    notes = []
    n = max(tally.points, 1)
    if tally.stamps_back or tally.stamps_repeated:
        notes.append(
            f"{src.laser_path}: {tally.stamps_back} scans are stamped before the scan ahead "
            f"of them and {tally.stamps_repeated} with its stamp (each beam is registered "
            "at its own time, whatever the order; repeated stamps are two scans at one time)"
        )
    lo, hi = tally.intensity_span
    if tally.points and lo == hi:
        what = "none (0 throughout)" if lo == 0 else f"{lo:g} throughout"
        notes.append(
            f"{src.laser_path}: the returns carry no intensity ({what}): the cloud's and "
            "the exports' intensity says nothing"
        )
    key = f"sensors.laser.mount_rpy_deg in {src.ds.toml}"
    if tally.looking_down < icfg.min_down_share * n:
        notes.append(
            f"{src.laser_path}: {tally.looking_down} of {tally.points} returns "
            f"({tally.looking_down / n:.1%}) come from beams below the vehicle's horizontal: "
            f"the laser does not look down at the ground (check {key}); the model "
            "refuses such a cloud"
        )
    if vehicle_box(src) is None:
        notes.append(
            f"{src.ds.toml}: sensors.vehicle wheelbase_m / track_m not stated: returns "
            "on the vehicle itself are not looked for"
        )
    elif tally.on_vehicle > 0.001 * n:
        notes.append(
            f"{src.laser_path}: {tally.on_vehicle} returns ({tally.on_vehicle / n:.1%}) lie "
            "on the vehicle itself (within its [sensors.vehicle] size): state "
            f"sensors.laser.range_min_m in {src.ds.toml} to drop them"
        )
    return notes


def check_outcome(src: Sources, t_ins, tally: Tally, max_share: float, gap_rule: str = "") -> None:
    """Fail loudly when the data cannot give a trustworthy cloud."""
    laser, ins, counts, n_beams = src.laser_path, src.ins_path, tally.dropped, tally.beams
    t_laser = tally.t_span
    if n_beams == 0:
        raise DataError(f"{laser}: no laser scans")
    n_range = sum(counts[r] for r in RANGE_REASONS)
    if n_range == n_beams:
        raise DataError(
            f"{laser}: no valid range in any scan "
            f"({', '.join(f'{k} {counts[k]}' for k in RANGE_REASONS if counts[k])})"
        )
    if counts["outside_span"] >= n_beams - n_range:
        raise DataError(
            f"{laser}: no laser beam falls inside the INS span of {ins} "
            f"([{t_ins[0]:.3f}, {t_ins[-1]:.3f}] s against laser [{t_laser[0]:.3f}, "
            f"{t_laser[1]:.3f}] s); check the time bases, gps_week and the clock offset"
        )
    # Of the beams with a range to register (no-echo beams need no pose).
    share = (counts["outside_span"] + counts["pose_gap"]) / (n_beams - n_range)
    if share > max_share:
        gap = tally.first_gap
        where = f"; first gap in {ins} between {gap[0]:.3f} and {gap[1]:.3f} s" if gap else ""
        raise DataError(
            f"{ins}: {share:.1%} of the laser returns have no INS pose to interpolate "
            f"(outside the INS span: {counts['outside_span']}, inside INS gaps: "
            f"{counts['pose_gap']}; a gap is longer than {gap_rule or 'the gap limit'}; "
            f"[ingest] max_dropped_share = {max_share:g}){where}"
        )
    if tally.points == 0:
        raise DataError(f"{laser}: no laser return could be registered")


def check_apart(dataset_dir: Path | str, run_dir: Path | str) -> None:
    """The run directory may not be the dataset folder or lie inside it (raw data is
    never written), nor may the dataset lie inside a stage folder of the run directory
    (a stage replaces its folder)."""
    ds, run = Path(dataset_dir).resolve(), Path(run_dir).resolve()
    if run.is_relative_to(ds):
        raise DataError(
            f"{run_dir}: the run directory is inside the dataset folder {dataset_dir}; "
            "raw data is never written, choose --out elsewhere"
        )
    for stage in STAGES:
        if ds.is_relative_to(run / stage):
            raise DataError(
                f"{dataset_dir}: the dataset lies inside {run / stage}, which `aamr {stage}` "
                "replaces; choose --out elsewhere"
            )


def provenance(src: Sources, nav: Navigation, reg: Registration) -> dict:
    """The manifest's account of frames, clocks and mounts."""
    spec, lc, c = src.spec, src.spec.sensors.laser, reg.clock
    return {
        "dataset": src.ds.name,
        "formats": {"ins": src.ins_format, "laser": src.laser_format},
        "dataset_spec": spec.model_dump(mode="json"),
        "enu_origin": nav.origin.as_dict() if nav.origin else None,
        "time_base": {
            "ins": c.ins_base,
            "laser": c.laser_base,
            "gps_week": c.gps_week,
            "leap_seconds_s": c.leap_s,
            "laser_time_offset_s_applied": c.offset_s,
        },
        "extrinsics": {
            "T_vehicle_laser": {"xyz_m": lc.mount_xyz_m, "rpy_deg": lc.mount_rpy_deg},
            "T_vehicle_ins": {
                "xyz_m": spec.sensors.ins.lever_arm_m,
                "rpy_deg": spec.sensors.ins.boresight_rpy_deg,
            },
        },
    }


def run_ingest(
    dataset_dir: Path | str,
    run_dir: Path | str,
    cfg: AamrConfig,
    opts: IngestOptions | None = None,
    progress=None,
) -> IngestResult:
    """Ingest ``dataset_dir`` into ``run_dir/ingest``; returns the manifest."""
    opts = opts or IngestOptions()
    check_apart(dataset_dir, run_dir)
    # From the first read of an existing run directory: a second command fails at once.
    with RunDir(run_dir).lock():
        return IngestResult.of(_ingest(dataset_dir, run_dir, cfg, opts, progress))


def _ingest(dataset_dir, run_dir, cfg: AamrConfig, opts: IngestOptions, progress) -> dict:
    t0 = time.perf_counter()
    src = open_sources(dataset_dir, opts)
    with sharing(src.ins_path, src.ins_format, src.laser_path, src.laser_format):
        return _ingest_sources(src, run_dir, cfg, opts, progress, t0)


def _ingest_sources(src: Sources, run_dir, cfg: AamrConfig, opts, progress, t0: float) -> dict:
    # The sources' hashes, on the second core while the first registers the scans.
    hashing = ThreadPoolExecutor(max_workers=1)
    records = hashing.submit(src.records)
    hashing.shutdown(wait=False)
    nav = read_navigation(src, cfg.ingest)
    timings = {"ins_s": time.perf_counter() - t0}
    reg = registration(src, nav, cfg.ingest, opts)
    with RunDir(run_dir).writer("ingest") as out:
        t1 = time.perf_counter()
        compiled = cfg.compute.kernels == "compiled"  # [compute] kernels
        tally = register_scans(src, reg, cfg.ingest, out, progress, nav.gap_rule, compiled=compiled)
        timings |= {"laser_s": time.perf_counter() - t1, "core_s": tally.core_s}
        out.table("trajectory.parquet", trajectory_table(nav, src, cfg.ingest))
        total = time.perf_counter() - t0
        counts = {
            "scans": tally.scans,
            "beams": tally.beams,
            "points": tally.points,
            "ins_records": int(nav.poses.t.size),
            "dropped": tally.dropped,
            "dropped_for_timing_share": (tally.dropped["outside_span"] + tally.dropped["pose_gap"])
            / max(tally.beams, 1),
            "returns_looking_down": tally.looking_down,
            "returns_on_vehicle": tally.on_vehicle,
            "intensity_range": [float(v) for v in tally.intensity_span] if tally.points else None,
        }
        nav.warnings.extend(look_notes(src, tally, cfg.ingest))
        agreement = consistency(tally)
        return out.finish(
            records.result(),
            ingest_config(cfg, opts),
            counts,
            timings,
            nav.warnings,
            **provenance(src, nav, reg),
            ins_span_s=[float(nav.poses.t[0]), float(nav.poses.t[-1])],
            poses={
                "max_gap_s": nav.max_gap_s,
                "gap_rule": nav.gap_rule,
                "heights": nav.heights,
            },
            laser_span_s=tally.t_span,
            consistency=agreement,
            throughput={
                "core_points_per_s": tally.points / tally.core_s if tally.core_s > 0 else None,
                "end_to_end_points_per_s": tally.points / total,
            },
        )
