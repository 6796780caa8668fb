"""Native dataset -> ROS bag (ROS1 ``.bag``, ROS2 sqlite3 or MCAP), as a field robot logs it.

Topics:

- ``/scan`` sensor_msgs/msg/LaserScan, frame "laser", stamped with the scan's first beam
  in the laser clock (UNIX seconds, as in ``scans.parquet``);
- INS, either ``/gps/fix`` sensor_msgs/msg/NavSatFix (WGS84 lat/lon in degrees,
  ellipsoidal height in m) plus ``/imu/data`` sensor_msgs/msg/Imu (FLU body orientation
  in the local ENU frame at the INS position, REP 103/145), or ``/odom``
  nav_msgs/msg/Odometry (INS point and FLU body orientation in the dataset's ENU frame,
  frame "enu"), all stamped in UNIX time (the INS's GPS time converted with the
  dataset's week and leap seconds).

The messages are made in synth.formats.rosbag_messages and written through
synth.formats.bag_writer.
"""

from __future__ import annotations

import heapq
import math
import os
import shutil
import tomllib
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import ConfigError, DataError
from ...geodesy import EnuOrigin
from ...ingest.readers.native import read_native_columns
from ...timebase import gps_sow_to_unix
from .bag_writer import BagWriter
from .rosbag_messages import (
    FIX_TOPIC,
    IMU_TOPIC,
    ODOM_TOPIC,
    SCAN_TOPIC,
    _ins_messages,
    _scan_messages,
    split_stamp,  # noqa: F401  (the stamps' split, part of this module's interface)
)


def _native_tables(native_dir: Path) -> tuple[dict, Path, Path]:
    toml = native_dir / "dataset.toml"
    try:
        with toml.open("rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise DataError(f"{toml}: missing (a native dataset folder needs a dataset.toml)") from None
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise DataError(f"{toml}: cannot read: {err}") from None
    ins = doc.get("ins", {})
    laser = doc.get("laser", {})
    for what, table in (("ins", ins), ("laser", laser)):
        if table.get("format") != "native":
            raise DataError(
                f"{toml}: [{what}] format is {table.get('format')!r}; only a native dataset "
                "can be converted to a ROS bag"
            )
    if ins.get("position", "geodetic") != "geodetic" or ins.get("attitude", "ned_frd") != "ned_frd":
        raise DataError(
            f"{toml}: [ins] must be geodetic position with ned_frd attitude to convert to a ROS bag"
        )
    try:
        _ = doc["frame"]["enu_origin"]["lat_deg"], doc["time"]["gps_week"]
    except (KeyError, TypeError):
        raise DataError(
            f"{toml}: needs [frame.enu_origin] and [time] gps_week to convert to a ROS bag"
        ) from None
    return (
        doc,
        native_dir / ins.get("path", "ins.csv"),
        native_dir / laser.get("path", "scans.parquet"),
    )


def _replace(src: Path, dst: Path) -> None:
    """Move the finished bag (file or folder) to ``dst``, replacing an older one."""
    if dst.is_dir() and not dst.is_symlink():
        old = dst.with_name(f".{dst.name}.old-{uuid.uuid4().hex[:8]}")
        os.replace(dst, old)
        os.replace(src, dst)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(src, dst)


def write_rosbag_sources(
    native_dir: Path,
    out_dir: Path,
    version: int = 2,
    storage: str = "sqlite3",
    ins_messages: str = "navsat_imu",
) -> dict:
    """Write the native dataset in ``native_dir`` as a ROS bag in the folder ``out_dir``.

    version 1 writes ``out_dir/run.bag`` (ROS1 Noetic message definitions); version 2
    writes the ROS2 bag folder ``out_dir/run`` (Humble definitions, bag format 9) with
    ``storage`` "sqlite3" or "mcap". ``ins_messages`` is "navsat_imu" (NavSatFix + Imu)
    or "odometry" (Odometry in the dataset's ENU frame). Messages are written in time
    order; the laser keeps its own clock (``[sensors.laser] time_offset_s`` still applies).

    Returns the dataset.toml tables ``ins``, ``laser`` and ``analysis`` that replace the
    native ones (times in UNIX seconds).
    """
    native_dir, out_dir = Path(native_dir), Path(out_dir)
    _check_bag_options(out_dir, version, storage, ins_messages)
    doc, ins_path, scan_path = _native_tables(native_dir)
    week = int(doc["time"]["gps_week"])
    leap = float(doc["time"].get("leap_seconds_s", 18.0))
    o = doc["frame"]["enu_origin"]
    origin = EnuOrigin(float(o["lat_deg"]), float(o["lon_deg"]), float(o["h_m"]))
    ins_to_unix = _to_unix_from(doc["ins"].get("time_base", "gps_sow"), week, leap)
    laser_to_unix = _to_unix_from(doc["laser"].get("time_base", "unix"), week, leap)
    ins = read_native_columns(ins_path)
    t_ins = ins_to_unix(ins["time_sow_s"])

    name = "run.bag" if version == 1 else "run"
    staging = out_dir / f".{name}.tmp-{uuid.uuid4().hex[:8]}"
    staging.mkdir()
    try:
        bag_path = staging / name
        with BagWriter(bag_path, version, storage) as bag:
            _add_topics(bag, ins_messages)
            # A recorder writes messages as they arrive: interleave the streams by time.
            for ns, topic, msg in heapq.merge(
                _ins_messages(bag, ins, t_ins, ins_messages, origin),
                _scan_messages(bag, scan_path, laser_to_unix),
                key=lambda m: m[0],
            ):
                bag.write(topic, ns, msg)
        _replace(bag_path, out_dir / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return {
        "ins": _ins_table(name, ins_messages),
        "laser": _laser_table(name, doc),
        "analysis": _analysis_table(native_dir, doc, ins_to_unix),
    }


def _check_bag_options(out_dir: Path, version: int, storage: str, ins_messages: str) -> None:
    if version not in (1, 2):
        raise ConfigError(f"ROS bag version must be 1 or 2, not {version!r}")
    if version == 2 and storage not in ("sqlite3", "mcap"):
        raise ConfigError(f"ROS2 bag storage must be 'sqlite3' or 'mcap', not {storage!r}")
    if ins_messages not in ("navsat_imu", "odometry"):
        raise ConfigError(f"ins_messages must be 'navsat_imu' or 'odometry', not {ins_messages!r}")
    if not out_dir.is_dir():
        raise DataError(f"{out_dir}: output folder does not exist")


def _to_unix_from(base: str, week: int, leap: float):
    """The function taking a native time column (``base``) to UNIX seconds."""
    if base == "unix":
        return lambda t: np.asarray(t, dtype=np.float64)
    return lambda t: gps_sow_to_unix(t, week, leap)


def _add_topics(bag: BagWriter, ins_messages: str) -> None:
    bag.add(SCAN_TOPIC, "sensor_msgs/msg/LaserScan")
    if ins_messages == "navsat_imu":
        bag.add(FIX_TOPIC, "sensor_msgs/msg/NavSatFix")
        bag.add(IMU_TOPIC, "sensor_msgs/msg/Imu")
    else:
        bag.add(ODOM_TOPIC, "nav_msgs/msg/Odometry")


def _ins_table(name: str, ins_messages: str) -> dict[str, Any]:
    ins_table: dict[str, Any] = {"format": "rosbag", "path": name, "time_base": "unix"}
    if ins_messages == "navsat_imu":
        ins_table |= {
            "position": "geodetic",
            "attitude": "enu_flu",
            "fix_topic": FIX_TOPIC,
            "imu_topic": IMU_TOPIC,
        }
    else:
        ins_table |= {"position": "local_enu", "attitude": "enu_flu", "topic": ODOM_TOPIC}
    return ins_table


def _laser_table(name: str, doc: dict) -> dict[str, Any]:
    return {
        "format": "rosbag",
        "path": name,
        "time_base": "unix",
        "topic": SCAN_TOPIC,
    }


def _analysis_table(native_dir: Path, doc: dict, ins_to_unix) -> dict[str, Any]:
    """The native [analysis] table with its l origin time on the bag's UNIX clock (and
    its claim to reproduce the paper's experiment, unchanged)."""
    analysis: dict[str, Any] = {}
    native_analysis = doc.get("analysis", {})
    if "l_origin_time_s" in native_analysis:
        t0 = float(ins_to_unix(float(native_analysis["l_origin_time_s"])))
        if not math.isfinite(t0):
            raise DataError(
                f"{native_dir / 'dataset.toml'}: [analysis] l_origin_time_s is not finite"
            )
        analysis["l_origin_time_s"] = t0
    if "compare_with_paper" in native_analysis:
        analysis["compare_with_paper"] = bool(native_analysis["compare_with_paper"])
    if "window_l_m" in native_analysis:
        analysis["window_l_m"] = [float(x) for x in native_analysis["window_l_m"]]
    return analysis
