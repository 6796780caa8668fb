"""What the logs of a dataset folder hold, for `aamr init`.

The logs of a known format in the folder; of a ROS bag, its topics (types, counts, rates,
largest gaps, frame ids), the laser's scan geometry and its no-return encoding, the first
GNSS fix, the IMU's mean acceleration and the transforms of ``/tf_static`` / ``/tf``; of
an INS file or a native scan table, the same described as a topic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import overload

import numpy as np

from ..errors import DataError
from .formats import FORMATS

LASER_SCAN = "sensor_msgs/msg/LaserScan"
NAVSAT_FIX = "sensor_msgs/msg/NavSatFix"
IMU = "sensor_msgs/msg/Imu"
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped")
TF_TYPE = "tf2_msgs/msg/TFMessage"
# Scans whose ranges are looked at for the no-return encoding and the intensities.
SAMPLE_SCANS = 200
# /tf messages read for the laser's mount (its static part is in the first ones).
TF_MESSAGES = 2000


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    count: int
    rate_hz: float | None = None
    largest_gap_s: float | None = None
    frame_id: str | None = None
    child_frame_id: str | None = None
    first_stamp: float | None = None
    last_stamp: float | None = None
    details: dict = field(default_factory=dict)

    def line(self) -> str:
        parts = [f"{self.name} ({self.msgtype}): {self.count} messages"]
        if self.rate_hz:
            parts.append(f"{self.rate_hz:.2f} Hz")
        if self.largest_gap_s is not None:
            parts.append(f"largest gap {self.largest_gap_s * 1e3:.1f} ms")
        if self.first_stamp is not None and self.last_stamp is not None:
            parts.append(f"{self.last_stamp - self.first_stamp:.1f} s")
        if self.frame_id is not None:
            frames = self.frame_id + (f" -> {self.child_frame_id}" if self.child_frame_id else "")
            parts.append(f"frame {frames}")
        parts += [f"{k} {v}" for k, v in self.details.items() if k != "first_fix"]
        return ", ".join(parts)


@dataclass
class Found:
    """What a log holds: its topics, its static transforms and its kind."""

    path: Path
    kind: str  # a format of ingest.formats
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    transforms: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, str]] = field(
        default_factory=dict
    )


@overload
def _frame(name: str) -> str: ...
@overload
def _frame(name: None) -> None: ...
def _frame(name: str | None) -> str | None:
    return None if name is None else name.lstrip("/")


def find_logs(root: Path) -> list[Path]:
    """The logs of a dataset folder: files and ROS 2 bag folders of a known format."""
    logs = []
    for p in sorted(root.iterdir()):
        if p.name.startswith(".") or p.name == "dataset.toml" or p.name == "truth":
            continue
        if p.is_dir():
            if (p / "metadata.yaml").exists():
                logs.append(p)
            continue
        if any(p.suffix.lower() in f.suffixes for f in FORMATS.values()):
            logs.append(p)
    return logs


def inspect_bag(path: Path) -> Found:
    """Topics, counts, rates, gaps, frames and scan geometry of a ROS bag; a message the
    bag cannot give is a DataError naming the topic."""
    from .readers.rosbag_open import _open

    found = Found(path, "rosbag")
    with _open(path) as reader:
        for name, info in sorted(reader.topics.items()):
            try:
                _inspect_topic(reader, path, name, info, found)
            except DataError:
                raise
            except Exception as err:  # noqa: BLE001 - a damaged bag, whatever the library raises
                text = " ".join(str(err).split())
                raise DataError(
                    f"{path}: cannot read topic {name} ({info.msgtype}): "
                    f"{type(err).__name__}{': ' + text if text else ''}"
                ) from err
    return found


def _inspect_topic(reader, path: Path, name: str, info, found: Found) -> None:
    """One topic of an open bag into ``found``."""
    from .readers.rosbag_chunks import _chunks, _raws
    from .readers.rosbag_decode import decode_bulk

    conns = [c for c in reader.connections if c.topic == name]
    t = TopicInfo(name, info.msgtype, sum(c.msgcount for c in conns))
    found.topics[name] = t
    if info.msgtype == TF_TYPE or name in ("/tf", "/tf_static"):
        _transforms(reader, conns, name, found)
        return
    if info.msgtype == LASER_SCAN:
        stamps = []
        for first, raws in _chunks(reader, path, name, 2000):
            cols = decode_bulk(raws, LASER_SCAN, reader.is2)
            if cols is None:
                msgs = [reader.deserialize(r, LASER_SCAN) for r in raws]
                stamps += [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs]
                if first == 0:
                    _scan_geometry(t, msgs)
            else:
                stamps += list(cols["sec"] + cols["nanosec"] * 1e-9)
                if first == 0:
                    _scan_geometry(t, [reader.deserialize(r, LASER_SCAN) for r in raws])
        _timing(t, np.asarray(stamps, dtype=float))
        return
    if info.msgtype in (*POSE_TYPES, NAVSAT_FIX, IMU):
        raws = list(_raws(reader, path, name))
        msgs = [reader.deserialize(raws[0], info.msgtype)] if raws else []
        cols = decode_bulk(raws, info.msgtype, reader.is2)
        if cols is not None:
            st = cols["sec"] + cols["nanosec"] * 1e-9
        else:
            every = [reader.deserialize(r, info.msgtype) for r in raws]
            st = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in every]
        _timing(t, np.asarray(st, dtype=float))
        if msgs:
            t.frame_id = _frame(msgs[0].header.frame_id)
            t.child_frame_id = _frame(getattr(msgs[0], "child_frame_id", None))
        if info.msgtype == NAVSAT_FIX and msgs:
            m = msgs[0]
            t.details["first_fix"] = (m.latitude, m.longitude, m.altitude)
        if info.msgtype == IMU and raws:
            sample = [reader.deserialize(r, IMU) for r in raws[:SAMPLE_SCANS]]
            g = np.mean(
                [
                    (
                        m.linear_acceleration.x,
                        m.linear_acceleration.y,
                        m.linear_acceleration.z,
                    )
                    for m in sample
                ],
                axis=0,
            )
            t.details["mean_acceleration_m_s2"] = [round(float(v), 3) for v in g]
        return
    # Any other topic: its count and rate from the bag's record times.
    ts = [ts for _, ts, _ in reader.messages(connections=conns)]
    _timing(t, np.asarray(ts, dtype=float) * 1e-9)


def _timing(t: TopicInfo, stamps: np.ndarray) -> None:
    if stamps.size == 0:
        return
    s = np.sort(stamps)
    t.first_stamp, t.last_stamp = float(s[0]), float(s[-1])
    if s.size > 1:
        dt = np.diff(s)
        t.largest_gap_s = float(dt.max())
        span = s[-1] - s[0]
        t.rate_hz = (s.size - 1) / span if span > 0 else None


def _scan_geometry(t: TopicInfo, msgs) -> None:
    """A LaserScan topic's geometry from its first message, its no-return encoding and
    its intensities from the first :data:`SAMPLE_SCANS`."""
    m = msgs[0]
    t.frame_id = _frame(m.header.frame_id)
    n = len(m.ranges)
    r = np.asarray([x.ranges for x in msgs[:SAMPLE_SCANS] if len(x.ranges) == n], dtype=float)
    inten = [x.intensities for x in msgs[:SAMPLE_SCANS] if len(x.intensities) == n]
    at_max = np.isclose(r, m.range_max, rtol=0, atol=1e-6)
    t.details.update(
        beams=n,
        angle_min_deg=round(math.degrees(m.angle_min), 5),
        angle_max_deg=round(math.degrees(m.angle_max), 5),
        angle_increment_deg=round(math.degrees(m.angle_increment), 6),
        time_increment_s=float(m.time_increment),
        scan_time_s=float(m.scan_time),
        range_min_m=float(m.range_min),
        range_max_m=float(m.range_max),
        no_return={
            "zero": int(np.count_nonzero(r == 0)),
            "inf": int(np.count_nonzero(np.isinf(r))),
            "nan": int(np.count_nonzero(np.isnan(r))),
            "range_max": int(np.count_nonzero(at_max)),
            "beams": int(r.size),
        },
        intensities=_intensities(inten),
    )


def _intensities(inten) -> str:
    if not inten:
        return "none"
    a = np.asarray(inten, dtype=float)
    if np.all(a == 0):
        return "all zero"
    if np.all(a == a.flat[0]):
        return "constant"
    return "present"


def _transforms(reader, conns, name: str, found: Found) -> None:
    """The transforms of a /tf or /tf_static topic: the first value of each (parent,
    child), a static one before one from /tf."""
    static = name.endswith("tf_static")
    for i, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
        if not static and i >= TF_MESSAGES:
            break
        msg = reader.deserialize(raw, conn.msgtype)
        for tr in msg.transforms:
            key = (_frame(tr.header.frame_id), _frame(tr.child_frame_id))
            if key in found.transforms and (not static or found.transforms[key][2] == name):
                continue
            v, q = tr.transform.translation, tr.transform.rotation
            found.transforms[key] = (
                np.array([v.x, v.y, v.z]),
                np.array([q.x, q.y, q.z, q.w]),
                name,
            )


def chain(found: Found, parent: str, child: str):
    """(translation, quaternion xyzw, topics) of ``child`` in ``parent`` through the
    bag's transforms, or None where they do not connect them."""
    from scipy.spatial.transform import Rotation

    up: dict[str, tuple[str, np.ndarray, np.ndarray, str]] = {}
    for (p, c), (v, q, topic) in found.transforms.items():
        up.setdefault(c, (p, v, q, topic))

    def to_root(frame: str):
        R, t, path, topics, seen = Rotation.identity(), np.zeros(3), [frame], set(), {frame}
        while frame in up:
            p, v, q, topic = up[frame]
            Rq = Rotation.from_quat(q)
            # x_p = Rq x_c + v: compose onto what is known of the frame below.
            t, R = Rq.apply(t) + v, Rq * R
            topics.add(topic)
            frame = p
            if frame in seen:
                break
            seen.add(frame)
            path.append(frame)
        return frame, R, t, topics

    root_c, R_c, t_c, top_c = to_root(child)
    root_p, R_p, t_p, top_p = to_root(parent)
    if root_c != root_p:
        return None
    R = R_p.inv() * R_c
    t = R_p.inv().apply(t_c - t_p)
    return t, R.as_quat(), sorted(top_c | top_p)


def _file_source(path: Path, kind: str) -> TopicInfo:
    """An INS file (SBET, POSPac, native) or a native scan table, described as a topic."""
    if kind == "scans":
        from .readers.native import iter_native_scans

        stamps, first = [], None
        for block in iter_native_scans(path, 2000):
            stamps.append(block.stamps)
            first = first or block
        t = TopicInfo(path.name, "scans (native)", int(sum(s.size for s in stamps)))
        _timing(t, np.concatenate(stamps) if stamps else np.empty(0))
        if first is not None:
            n = first.ranges.shape[1]
            a0, inc = float(first.angle_min[0]), float(first.angle_increment[0])
            r = first.ranges[:SAMPLE_SCANS]
            t.details.update(
                beams=n,
                angle_min_deg=round(math.degrees(a0), 5),
                angle_max_deg=round(math.degrees(a0 + inc * (n - 1)), 5),
                angle_increment_deg=round(math.degrees(inc), 6),
                time_increment_s=float(first.time_increment[0]),
                range_min_m=float(first.range_min[0]),
                range_max_m=float(first.range_max[0]),
                no_return={
                    "zero": int(np.count_nonzero(r == 0)),
                    "inf": int(np.count_nonzero(np.isinf(r))),
                    "nan": int(np.count_nonzero(np.isnan(r))),
                    "range_max": int(np.count_nonzero(r == first.range_max[0])),
                    "beams": int(r.size),
                },
                intensities=_intensities(list(first.intensities[:SAMPLE_SCANS])),
            )
        return t
    from .dataset import InsSource
    from .sources import read_ins

    spec = InsSource(format=kind, path=path.name)
    if kind == "native":
        import pandas as pd

        cols = set(pd.read_csv(path, nrows=1).columns) if path.suffix == ".csv" else set()
        if kind == "native" and "x_m" in cols:
            spec = InsSource(format=kind, path=path.name, position="local_enu", attitude="enu_flu")
    ins = read_ins(path, spec, kind)
    t = TopicInfo(path.name, f"INS ({kind})", len(ins))
    _timing(t, ins.t)
    t.details["spec"] = spec
    if ins.lat_deg is not None:
        assert ins.lon_deg is not None and ins.h_m is not None  # set with lat_deg
        t.details["first_fix"] = (float(ins.lat_deg[0]), float(ins.lon_deg[0]), float(ins.h_m[0]))
    return t


def _kind(path: Path) -> str | None:
    """The kind of a log file: rosbag, sbet, pospac, native INS, native scans."""
    if path.is_dir() or path.suffix.lower() in FORMATS["rosbag"].suffixes:
        return "rosbag"
    suffix = path.suffix.lower()
    for name in ("sbet", "pospac"):
        if suffix in FORMATS[name].suffixes:
            return name
    if suffix in (".parquet", ".pq"):
        import pyarrow.parquet as pq

        try:
            names = pq.ParquetFile(path).schema_arrow.names
        except Exception:  # noqa: BLE001 - not a table: not a log
            return None
        return "scans" if "ranges" in names else "native"
    return "native" if suffix == ".csv" else None
