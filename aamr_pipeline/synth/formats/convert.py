"""Rewrite a freshly generated native dataset's raw sources in another log format.

The truth is untouched; `dataset.toml` gets the new [ins] / [laser] / [analysis] tables
and the native files that the new format replaces are removed, so the dataset looks
like what that vehicle would have logged.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import tomli_w

from ...io import write_text
from ..choices import FORMATS, ROS_INS  # noqa: F401  (the names this module writes)


def convert_in_place(ds: Path, fmt: str, ros_ins: str = "navsat_imu") -> None:
    if fmt == "native":
        return
    ds = Path(ds)
    doc = tomllib.loads((ds / "dataset.toml").read_text())
    native_ins = ds / doc["ins"]["path"]
    native_laser = ds / doc["laser"]["path"]
    if fmt in ("sbet", "pospac"):
        from .applanix import write_applanix_sources

        tables = write_applanix_sources(ds, ds, fmt)
        remove = [native_ins]
    elif fmt.startswith("rosbag"):
        from .rosbag import write_rosbag_sources

        version = 1 if fmt == "rosbag1" else 2
        storage = "mcap" if fmt == "rosbag2-mcap" else "sqlite3"
        tables = write_rosbag_sources(ds, ds, version, storage, ros_ins)
        remove = [native_ins, native_laser]
    else:
        raise ValueError(f"unknown format {fmt!r}")
    for key, table in tables.items():
        doc[key] = {**doc.get(key, {}), **table} if key == "analysis" else table
    # Sections keep the order of a hand-written file: dataset, frame, time, ins, laser, ...
    order = ["dataset", "frame", "time", "ins", "laser", "analysis", "sensors"]
    doc = {k: doc[k] for k in order if k in doc} | {k: v for k, v in doc.items() if k not in order}
    write_text(ds / "dataset.toml", tomli_w.dumps(doc))
    for p in remove:
        p.unlink()
