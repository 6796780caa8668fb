"""ROS bags (ROS1 ``.bag``, ROS2 sqlite3 or MCAP folders) through ``rosbags.highlevel``.

INS: nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped (position and FLU body
orientation in the dataset's ENU frame), or sensor_msgs/msg/NavSatFix (WGS84 degrees,
ellipsoidal metres) with sensor_msgs/msg/Imu (FLU body orientation in the local ENU
frame at the fix, REP 103/145). Laser: sensor_msgs/msg/LaserScan. Times are the
messages' header stamps, ``sec + nanosec * 1e-9`` float64 seconds in the bag's clock
(``time_base`` in dataset.toml says which).

rosbags opens the bag and reads its index (:mod:`.rosbag_open`). The messages of a topic
are read a chunk at a time where the bag is laid out as its writers make it
(:mod:`.rosbag_chunks`: a ROS 1 chunk's records at its index's offsets, an MCAP chunk's
through its message index, both gathered with NumPy), else message by message through
rosbags; a ROS 2 sqlite3 bag is always read through rosbags. A topic whose messages
share one layout (nearly always) is decoded in bulk, one column per field
(:func:`decode_bulk`, :mod:`.rosbag_decode`), the rest by rosbags' deserialiser one
message at a time.

Every problem with a bag is a DataError naming the bag and the problem. rosbags reads
ROS 1 bags of format version 2.0 (``#ROSBAG V2.0``) with their index: an older version
(``#ROSRECORD V1.2``, 2010 and before), a bag without its index or with one rosbags cannot
read, and a ``.bag`` file that is no bag are each refused in one line with the fix.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ...errors import DataError
from ..dataset import InsSource, LaserSource
from ..types import InsRecords, ScanBlock
from .rosbag_chunks import _chunks, _raws, _unreadable
from .rosbag_decode import (
    IMU,
    LASER_SCAN,
    NAVSAT_FIX,
    ODOMETRY,
    POSE_STAMPED,
    POSE_TYPES,
    _stamps,
    decode_bulk,
)
from .rosbag_open import (
    _BAG_FAILURES,
    _KEPT,  # noqa: F401 - the bags kept_open holds open
    _open,
    kept_open,
)

__all__ = [
    "IMU",
    "LASER_SCAN",
    "NAVSAT_FIX",
    "ODOMETRY",
    "POSE_STAMPED",
    "POSE_TYPES",
    "decode_bulk",
    "iter_scans_rosbag",
    "kept_open",
    "read_ins_rosbag",
]


def _listing(reader) -> str:
    topics = reader.topics
    if not topics:
        return "the bag has no topics"
    return "topics in the bag: " + ", ".join(
        f"{name} ({info.msgtype})" for name, info in sorted(topics.items())
    )


def _topic(
    reader, path: Path, topic: str | None, types: tuple[str, ...], what: str, key: str
) -> str:
    """The topic to read: ``topic`` checked against ``types``, or the unique one of them.

    ``what`` names the data for the messages, ``key`` the dataset.toml field that names
    the topic.
    """
    topics = reader.topics
    expected = " or ".join(types)
    if topic is not None:
        if topic not in topics:
            raise DataError(f"{path}: no topic {topic} ({what}); {_listing(reader)}")
        have = topics[topic].msgtype
        if have not in types:
            raise DataError(
                f"{path}: topic {topic} has message type {have}, expected {expected} ({what})"
            )
        return topic
    found = sorted(name for name, info in topics.items() if info.msgtype in types)
    if not found:
        raise DataError(f"{path}: no {expected} topic ({what}); {_listing(reader)}")
    if len(found) > 1:
        raise DataError(
            f"{path}: {len(found)} {expected} topics ({', '.join(found)}); name the {what} "
            f"topic with {key} in dataset.toml"
        )
    return found[0]


def _deserialised(reader, path: Path, topic: str, raws: list[bytes], first: int = 0):
    """``raws`` of ``topic`` (message ``first`` on) as message objects."""
    msgtype = reader.topics[topic].msgtype
    for i, raw in enumerate(raws, first):
        try:
            msg = reader.deserialize(raw, msgtype)
        except _BAG_FAILURES as err:
            raise _unreadable(path, topic, i, err) from err
        yield msg


def _stamp(msg) -> float:
    s = msg.header.stamp
    return s.sec + s.nanosec * 1e-9


def _no_messages(path: Path, topic: str) -> DataError:
    return DataError(f"{path}: topic {topic} has no messages")


def _quat(q, xyzw: list[float]) -> None:
    xyzw += (q.x, q.y, q.z, q.w)


def _unit_quats(path: Path, topic: str, flat: list[float] | np.ndarray) -> np.ndarray:
    q = np.asarray(flat, dtype=np.float64).reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1)
    bad = ~(np.abs(norm - 1.0) < 1e-3)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataError(
            f"{path}: topic {topic} message {i} has a non-unit orientation quaternion "
            f"(norm {norm[i]:.6g})"
        )
    return q / norm[:, None]


def read_ins_rosbag(path: Path, spec: InsSource) -> InsRecords:
    """INS records from a ROS bag.

    With ``spec.topic`` (or ``spec.position = "local_enu"`` and no topics named): an
    Odometry/PoseStamped topic -> kind "local_enu", position_enu (N, 3) m in the dataset's
    ENU frame, quat_xyzw (N, 4) the FLU body in that frame. Otherwise NavSatFix
    (``spec.fix_topic``) + Imu (``spec.imu_topic``) -> kind "geodetic_enu": lat_deg,
    lon_deg, h_m at the fix times and the IMU orientation (FLU body in the local ENU
    frame) at its own, each at its own rate (``att_t``, ``att_quat_xyzw``: the
    IMU's; ingest.poses.combine_rates interpolates both). Unnamed topics are the unique
    topic of the needed type. t: header stamps, float64 s.
    """
    path = Path(path)
    with _open(path) as reader:
        if spec.topic is not None or (
            spec.position == "local_enu" and spec.fix_topic is None and spec.imu_topic is None
        ):
            return _read_poses(reader, path, spec.topic)
        return _read_fix_imu(reader, path, spec.fix_topic, spec.imu_topic)


def _read_poses(reader, path: Path, topic: str | None) -> InsRecords:
    topic = _topic(reader, path, topic, POSE_TYPES, "INS pose", "[ins] topic")
    msgtype = reader.topics[topic].msgtype
    raws = list(_raws(reader, path, topic))
    if not raws:
        raise _no_messages(path, topic)
    cols = decode_bulk(raws, msgtype, reader.is2)
    t: list[float] | np.ndarray
    xyz: list[float] | np.ndarray
    xyzw: list[float] | np.ndarray
    if cols is not None:
        t, xyz, xyzw = _stamps(cols), cols["position"], cols["orientation"]
    else:
        is_odom = msgtype == ODOMETRY
        stamps: list[float] = []
        flat_p: list[float] = []
        flat_q: list[float] = []
        for msg in _deserialised(reader, path, topic, raws):
            stamps.append(_stamp(msg))
            pose = msg.pose.pose if is_odom else msg.pose
            p = pose.position
            flat_p += (p.x, p.y, p.z)
            _quat(pose.orientation, flat_q)
        t, xyz, xyzw = stamps, flat_p, flat_q
    return InsRecords(
        t=np.asarray(t, dtype=np.float64),
        kind="local_enu",
        source=f"{path}:{topic}",
        position_enu=np.asarray(xyz, dtype=np.float64).reshape(-1, 3),
        quat_xyzw=_unit_quats(path, topic, xyzw),
    )


def _fixes(reader, path: Path, topic: str):
    """(t, lat, lon, h) of a NavSatFix topic, float64 arrays."""
    raws = list(_raws(reader, path, topic))
    if not raws:
        raise _no_messages(path, topic)
    cols = decode_bulk(raws, NAVSAT_FIX, reader.is2)
    if cols is not None:
        return _stamps(cols), cols["latitude"], cols["longitude"], cols["altitude"]
    rows = [
        (_stamp(m), m.latitude, m.longitude, m.altitude)
        for m in _deserialised(reader, path, topic, raws)
    ]
    return tuple(np.asarray(c, dtype=np.float64) for c in zip(*rows, strict=True))


def _orientations(reader, path: Path, topic: str):
    """(t, quaternions x y z w (N, 4), unit) of an Imu topic."""
    raws = list(_raws(reader, path, topic))
    if not raws:
        raise _no_messages(path, topic)
    cols = decode_bulk(raws, IMU, reader.is2)
    if cols is not None:
        return _stamps(cols), _unit_quats(path, topic, cols["orientation"])
    t: list[float] = []
    xyzw: list[float] = []
    for msg in _deserialised(reader, path, topic, raws):
        t.append(_stamp(msg))
        _quat(msg.orientation, xyzw)
    return np.asarray(t, dtype=np.float64), _unit_quats(path, topic, xyzw)


def _read_fix_imu(reader, path: Path, fix_topic: str | None, imu_topic: str | None):
    fix_topic = _topic(reader, path, fix_topic, (NAVSAT_FIX,), "INS position", "[ins] fix_topic")
    imu_topic = _topic(reader, path, imu_topic, (IMU,), "INS attitude", "[ins] imu_topic")
    t_fix, lat, lon, h = _fixes(reader, path, fix_topic)
    ti, qi = _orientations(reader, path, imu_topic)
    # Slerp needs strictly increasing times; a bag is in receive order, not stamp order.
    order = np.argsort(ti, kind="stable")
    ti, qi = ti[order], qi[order]
    keep_imu = np.concatenate([[True], np.diff(ti) > 0])
    ti, qi = ti[keep_imu], qi[keep_imu]
    inside = (t_fix >= ti[0]) & (t_fix <= ti[-1])
    if not inside.any():
        raise DataError(
            f"{path}: no {fix_topic} fix lies within the {imu_topic} time span "
            f"[{ti[0]:.9f}, {ti[-1]:.9f}] s"
        )
    return InsRecords(
        t=np.asarray(t_fix, dtype=np.float64),
        kind="geodetic_enu",
        source=f"{path}:{fix_topic}",
        lat_deg=np.asarray(lat, dtype=np.float64),
        lon_deg=np.asarray(lon, dtype=np.float64),
        h_m=np.asarray(h, dtype=np.float64),
        att_t=ti,
        att_quat_xyzw=qi,
        att_source=f"{path}:{imu_topic}",
    )


def iter_scans_rosbag(
    path: Path, spec: LaserSource, chunk_scans: int = 2000
) -> Iterator[ScanBlock]:
    """LaserScan messages of ``spec.topic`` (or the unique LaserScan topic), in bag order,
    as blocks of at most ``chunk_scans`` scans (memory bounded by one block).

    stamps: header stamps, float64 s in the laser clock; ranges, intensities: (S, B)
    float64 m and reflectivity (intensities 0 where a message has none); angle fields
    rad, time_increment s, range limits m.
    """
    path = Path(path)
    if chunk_scans < 1:
        raise ValueError("chunk_scans must be at least 1")
    with _open(path) as reader:
        topic = _topic(reader, path, spec.topic, (LASER_SCAN,), "laser", "[laser] topic")
        n_beams: int | None = None
        seen = False
        for first, raws in _chunks(reader, path, topic, chunk_scans):
            seen = True
            cols = decode_bulk(raws, LASER_SCAN, reader.is2)
            if cols is None:
                block, n_beams = _scan_messages(reader, path, topic, raws, first, n_beams)
                yield block
                continue
            n = cols["ranges"].shape[1]
            if n_beams is None:
                n_beams = n
            if n != n_beams:
                raise _beam_count(path, topic, first, n, n_beams)
            inten = cols["intensities"]
            yield ScanBlock(
                stamps=_stamps(cols),
                ranges=cols["ranges"].astype(np.float64),
                intensities=(
                    inten.astype(np.float64)
                    if inten.shape[1] == n
                    else np.zeros((len(raws), n), dtype=np.float64)
                ),
                **{
                    k: cols[k].astype(np.float64)
                    for k in (
                        "angle_min",
                        "angle_increment",
                        "time_increment",
                        "range_min",
                        "range_max",
                    )
                },
                first_scan=first,
            )
        if not seen:
            raise _no_messages(path, topic)


def _beam_count(path: Path, topic: str, scan: int, n: int, n_beams: int) -> DataError:
    return DataError(
        f"{path}: topic {topic} scan {scan} has {n} ranges, the first scan has {n_beams}"
    )


def _scan_messages(reader, path: Path, topic: str, raws, first: int, n_beams: int | None):
    """A block of LaserScan messages deserialised one by one (they do not share one
    layout); returns it and the beam count."""
    rows: dict[str, list] = _empty_rows()
    for i, msg in enumerate(_deserialised(reader, path, topic, raws, first), first):
        n = len(msg.ranges)
        if n_beams is None:
            n_beams = n
        if n != n_beams:
            raise _beam_count(path, topic, i, n, n_beams)
        rows["stamps"].append(_stamp(msg))
        rows["ranges"].append(msg.ranges)
        inten = msg.intensities
        rows["intensities"].append(inten if len(inten) == n else None)
        rows["angle_min"].append(msg.angle_min)
        rows["angle_increment"].append(msg.angle_increment)
        rows["time_increment"].append(msg.time_increment)
        rows["range_min"].append(msg.range_min)
        rows["range_max"].append(msg.range_max)
    return _block(rows, n_beams or 0, first), n_beams


def _empty_rows() -> dict[str, list]:
    return {
        k: []
        for k in (
            "stamps",
            "ranges",
            "intensities",
            "angle_min",
            "angle_increment",
            "time_increment",
            "range_min",
            "range_max",
        )
    }


def _block(rows: dict[str, list], n_beams: int, first: int) -> ScanBlock:
    s = len(rows["stamps"])
    ranges = np.empty((s, n_beams), dtype=np.float64)
    inten = np.zeros((s, n_beams), dtype=np.float64)
    for i, (r, q) in enumerate(zip(rows["ranges"], rows["intensities"], strict=True)):
        ranges[i] = r
        if q is not None:
            inten[i] = q

    def col(name: str) -> np.ndarray:
        return np.asarray(rows[name], dtype=np.float64)

    return ScanBlock(
        stamps=col("stamps"),
        ranges=ranges,
        intensities=inten,
        angle_min=col("angle_min"),
        angle_increment=col("angle_increment"),
        time_increment=col("time_increment"),
        range_min=col("range_min"),
        range_max=col("range_max"),
        first_scan=first,
    )
