"""Decoding a topic's serialised ROS messages in bulk, one column per field.

A topic's messages nearly always share one layout (the same frame_id, the same number of
beams), so they are decoded together: their bytes stacked into one (n, length) array and
each field read as a column, instead of one Python object per message. The layout comes
from the first message, walked field by field as the ROS1 or CDR (ROS2) serialisation
lays it out; every message must have its length and the same string lengths and
sequence counts, else the messages are deserialised one by one as before.
"""

from __future__ import annotations

import numpy as np

LASER_SCAN = "sensor_msgs/msg/LaserScan"
NAVSAT_FIX = "sensor_msgs/msg/NavSatFix"
IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_TYPES = (ODOMETRY, POSE_STAMPED)

_SIZE = {"i1": 1, "u1": 1, "u2": 2, "i4": 4, "u4": 4, "f4": 4, "f8": 8}

# The fields read, in serialisation order (a field not needed but before one that is, is
# listed too; fixed-size fields after the last one needed are not). "str": a string;
# "f4[]": a float32 sequence; "f8*4": four float64.
_HEADER = (("sec", "u4|i4"), ("nanosec", "u4"), ("frame_id", "str"))
_HEADER1 = (("seq", "u4"),)
_FIELDS = {
    LASER_SCAN: (
        ("angle_min", "f4"),
        ("angle_max", "f4"),
        ("angle_increment", "f4"),
        ("time_increment", "f4"),
        ("scan_time", "f4"),
        ("range_min", "f4"),
        ("range_max", "f4"),
        ("ranges", "f4[]"),
        ("intensities", "f4[]"),
    ),
    NAVSAT_FIX: (
        ("status", "i1"),
        ("service", "u2"),
        ("latitude", "f8"),
        ("longitude", "f8"),
        ("altitude", "f8"),
    ),
    IMU: (("orientation", "f8*4"),),
    ODOMETRY: (("child_frame_id", "str"), ("position", "f8*3"), ("orientation", "f8*4")),
    POSE_STAMPED: (("position", "f8*3"), ("orientation", "f8*4")),
}


def _layout(raw: bytes, msgtype: str, is2: bool):
    """(fields {name: (offset, dtype, count, is an array)}, offsets of the length words,
    length) of a message laid out as ``raw``; None if it does not hold them."""
    fields = (_HEADER if is2 else _HEADER1 + _HEADER) + _FIELDS[msgtype]
    base = 4 if is2 else 0  # CDR: a 4-byte encapsulation header; alignment after it
    if is2 and raw[1:2] != b"\x01":  # only little-endian CDR is decoded in bulk
        return None
    pos, out, words = base, {}, [0] if is2 else []

    def align(n: int) -> None:
        nonlocal pos
        if is2:
            pos += -(pos - base) % n

    def word() -> int | None:
        nonlocal pos
        align(4)
        if pos + 4 > len(raw):
            return None
        words.append(pos)
        pos += 4
        return int.from_bytes(raw[pos - 4 : pos], "little")

    for name, kind in fields:
        if kind == "str" or kind.endswith("[]"):
            count = word()
            if count is None:
                return None
            if kind == "str":
                pos += count
                continue
            dt = kind[:-2]
        else:
            dt, _, n = kind.partition("*")
            dt = dt.split("|")[1 if is2 else 0] if "|" in dt else dt
            count = int(n or 1)
            align(_SIZE[dt])
        out[name] = (pos, dt, count, kind.endswith("[]") or "*" in kind)
        pos += _SIZE[dt] * count
    return (out, words, len(raw)) if pos <= len(raw) else None


def decode_bulk(raws: list[bytes], msgtype: str, is2: bool) -> dict[str, np.ndarray] | None:
    """The fields of ``raws`` (serialised messages of ``msgtype``, ROS1 or CDR) as arrays
    (n,) or (n, count) in their own types, or None when the messages do not share the
    first one's layout (then deserialise them one by one)."""
    if not raws:
        return None
    lay = _layout(raws[0], msgtype, is2)
    if lay is None:
        return None
    fields, words, length = lay
    if any(len(r) != length for r in raws):
        return None
    buf = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(len(raws), length)
    for w in words:
        col = buf[:, w : w + 4]
        if not (col == col[0]).all():
            return None
    out = {}
    for name, (off, dt, count, array) in fields.items():
        cols = np.ascontiguousarray(buf[:, off : off + _SIZE[dt] * count])
        a = cols.view(np.dtype(dt).newbyteorder("<"))
        out[name] = a if array else a[:, 0]
    return out


def _stamps(cols: dict[str, np.ndarray]) -> np.ndarray:
    """Header stamps as :func:`.rosbag._stamp` computes them, float64 s."""
    return cols["sec"].astype(np.float64) + cols["nanosec"].astype(np.float64) * 1e-9
