"""Reader dispatch over the format table (ingest.formats): the format from
dataset.toml, guessed from the file when it says "auto", overridable by the caller."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import DataError
from .dataset import InsSource, LaserSource
from .formats import FORMATS, INS_FORMATS, LASER_FORMATS
from .types import InsRecords, ScanBlock


def guess_format(path: Path) -> str:
    """A format name from a file's name or content."""
    if path.is_dir() and (path / "metadata.yaml").exists():
        return "rosbag"
    suffix = path.suffix.lower()
    for f in FORMATS.values():
        if suffix in f.suffixes:
            return f.name
    raise DataError(
        f"{path}: cannot tell the log format from the file name; set format in "
        f"dataset.toml ({', '.join(FORMATS)})"
    )


def _ins_native(path: Path, spec: InsSource) -> InsRecords:
    from .readers.native import read_native_ins

    return read_native_ins(path, spec)


def _ins_sbet(path: Path, spec: InsSource) -> InsRecords:
    from .readers.applanix import read_sbet

    return read_sbet(path)


def _ins_pospac(path: Path, spec: InsSource) -> InsRecords:
    from .readers.applanix import read_pospac

    return read_pospac(path)


def _ins_rosbag(path: Path, spec: InsSource) -> InsRecords:
    from .readers.rosbag import read_ins_rosbag

    return read_ins_rosbag(path, spec)


def _scans_native(path: Path, spec: LaserSource, chunk_scans: int) -> Iterator[ScanBlock]:
    from .readers.native import iter_native_scans

    return iter_native_scans(path, chunk_scans)


def _scans_rosbag(path: Path, spec: LaserSource, chunk_scans: int) -> Iterator[ScanBlock]:
    from .readers.rosbag import iter_scans_rosbag

    return iter_scans_rosbag(path, spec, chunk_scans)


# The readers of each format of the table (tests/test_formats.py: one per format's kind).
INS_READERS = {
    "native": _ins_native,
    "sbet": _ins_sbet,
    "pospac": _ins_pospac,
    "rosbag": _ins_rosbag,
}
SCAN_READERS = {"native": _scans_native, "rosbag": _scans_rosbag}


def sharing(ins_path: Path, ins_fmt: str, laser_path: Path, laser_fmt: str):
    """A context in which the INS and the scans of one ROS bag are read through one open
    reader (readers.rosbag.kept_open); for other formats, nothing."""
    if ins_fmt == laser_fmt == "rosbag" and Path(ins_path).resolve() == Path(laser_path).resolve():
        from .readers.rosbag import kept_open

        return kept_open(ins_path)
    return contextlib.nullcontext()


def read_ins(path: Path, spec: InsSource, fmt: str) -> InsRecords:
    """INS records of ``path`` read as format ``fmt``."""
    if fmt not in INS_FORMATS:
        raise DataError(f"{path}: unknown INS format {fmt!r} ({', '.join(INS_FORMATS)})")
    return INS_READERS[fmt](path, spec)


def iter_scans(path: Path, spec: LaserSource, fmt: str, chunk_scans: int) -> Iterator[ScanBlock]:
    """Blocks of at most ``chunk_scans`` laser scans of ``path`` read as ``fmt``."""
    if fmt not in LASER_FORMATS:
        raise DataError(
            f"{path}: unknown or unsupported laser format {fmt!r} ({', '.join(LASER_FORMATS)})"
        )
    return (check_block(path, b) for b in SCAN_READERS[fmt](path, spec, chunk_scans))


SCAN_FIELDS = ("stamps", "angle_min", "angle_increment", "time_increment", "range_min", "range_max")
OPEN_ENDED = ("range_max",)  # an infinite range_max is a scanner without one
# A scan's beams sweep at most one turn of the mirror and last well under a second: a
# value beyond these is a damaged or misread field, not a scanner.
MAX_SWEEP_RAD = 2.0 * np.pi
MAX_SCAN_S = 1.0


def check_block(path: Path, block: ScanBlock) -> ScanBlock:
    """A block whose scans have beams, whose per-scan fields are finite (range_max may
    be infinite), whose beams have a bearing step and sweep at most a turn
    (:data:`MAX_SWEEP_RAD`) within :data:`MAX_SCAN_S`; the first bad scan is named (a NaN
    stamp or angle would put every return at NaN, an absurd step every return astray)."""
    n_beams = block.ranges.shape[1] if block.ranges.ndim == 2 else 0
    if len(block) and n_beams == 0:
        raise DataError(f"{path}: scan {block.first_scan}: no ranges (a scan needs its beams)")
    for name in SCAN_FIELDS:
        v = np.asarray(getattr(block, name), dtype=float)
        bad = np.isnan(v) | (np.isinf(v) & (name not in OPEN_ENDED))
        if name == "angle_increment":
            bad |= block.angle_increment == 0
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            value = float(v[k])
            what = name.removesuffix("s") if name == "stamps" else name
            raise DataError(
                f"{path}: scan {block.first_scan + k}: {what} is {value!r} "
                "(finite values needed, and a non-zero angle_increment)"
            )
    for name, limit, unit, what in (
        ("angle_increment", MAX_SWEEP_RAD, "rad", "a sweep of more than one turn"),
        ("time_increment", MAX_SCAN_S, "s", "a scan that lasts more than a second"),
    ):
        step = np.asarray(getattr(block, name), dtype=float)
        span = np.abs(step) * (n_beams - 1)
        bad = span > limit * (1.0 + 1e-9)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise DataError(
                f"{path}: scan {block.first_scan + k}: {name} is {float(step[k])!r}, so its "
                f"{n_beams} beams span {float(span[k]):.4g} {unit}: {what} (a damaged or "
                "misread field?)"
            )
    return block
