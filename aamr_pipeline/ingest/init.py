"""`aamr init`: look at the logs of a dataset folder and write its dataset.toml.

What the logs state is read from them: the topics (types, counts, rates, largest gaps,
frame ids), the laser's scan geometry and its no-return encoding, the time base of the
stamps, the laser's extrinsics from ``/tf_static`` / ``/tf`` where the bag has them, an
ENU origin from the first GNSS fix, the axis an IMU measures gravity on. What no log can
state (the mount with no tf) comes from the command line or stays unwritten, so that
ingest refuses the dataset naming the key. Every value that is not read from the data
is marked as an assumption in a comment.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import overload

import numpy as np

from ..errors import DataError
from ..timebase import GPS_EPOCH_UNIX_S, SECONDS_PER_WEEK, leap_seconds_at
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


def _week(c: Choice, t0: float, what: str) -> None:
    """[time] gps_week and leap_seconds_s at a UNIX stamp."""
    leap = leap_seconds_at(t0)
    week = int((t0 - GPS_EPOCH_UNIX_S + leap) // SECONDS_PER_WEEK)
    c.set("time", "gps_week", week, f"read: the week of {what}")
    c.set("time", "leap_seconds_s", leap, "read: GPS - UTC at that date")


def _fov(d: dict) -> float:
    """The field of view of a scan's beams: (n - 1) steps, or a whole turn when n steps
    make one (a 360 deg scanner's last beam is not its first again)."""
    inc = abs(d["angle_increment_deg"])
    span = (d["beams"] - 1) * inc
    return 360.0 if span + inc >= 360.0 - 1e-3 else round(span, 4)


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


# --------------------------------------------------------------------------- choosing
@dataclass
class Choice:
    """The topics and values chosen for dataset.toml, each with where it came from."""

    values: dict = field(default_factory=dict)  # (section, key) -> value
    notes: dict = field(default_factory=dict)  # (section, key) -> comment
    missing: dict = field(default_factory=dict)  # (section, key) -> why it is needed
    messages: list[str] = field(default_factory=list)

    def set(self, section: str, key: str, value, note: str = "") -> None:
        self.values[(section, key)] = value
        if note:
            self.notes[(section, key)] = note


def _one(names: list[str], what: str, option: str, path: Path) -> str:
    if not names:
        raise DataError(f"{path}: no {what} topic")
    if len(names) > 1:
        raise DataError(
            f"{path}: {len(names)} {what} topics ({', '.join(names)}); choose one with {option}"
        )
    return names[0]


def choose(
    found: Found,
    laser_topic: str | None = None,
    pose_topic: str | None = None,
    fix_topic: str | None = None,
    imu_topic: str | None = None,
) -> tuple[Choice, TopicInfo, TopicInfo | None]:
    """The laser and the pose source of a bag (named, or the unique candidates)."""
    tops = found.topics
    scans = [n for n, t in tops.items() if t.msgtype == LASER_SCAN]
    for name, option, types in (
        (laser_topic, "--laser-topic", (LASER_SCAN,)),
        (pose_topic, "--pose-topic", POSE_TYPES),
        (fix_topic, "--fix-topic", (NAVSAT_FIX,)),
        (imu_topic, "--imu-topic", (IMU,)),
    ):
        if name is not None and (name not in tops or tops[name].msgtype not in types):
            have = f"is a {tops[name].msgtype}" if name in tops else "is not in the bag"
            raise DataError(f"{option} {name}: the topic {have}, expected {' or '.join(types)}")
    laser = tops[laser_topic or _one(scans, "sensor_msgs/LaserScan", "--laser-topic", found.path)]
    poses = [n for n, t in tops.items() if t.msgtype in POSE_TYPES]
    fixes = [n for n, t in tops.items() if t.msgtype == NAVSAT_FIX]
    imus = [n for n, t in tops.items() if t.msgtype == IMU]
    c = Choice()
    c.set("laser", "topic", laser.name)
    if pose_topic is None and fix_topic is None and imu_topic is None:
        candidates = poses + ([f"{a} + {b}" for a in fixes for b in imus])
        if not candidates:
            raise DataError(
                f"{found.path}: no pose source (nav_msgs/Odometry, geometry_msgs/PoseStamped, "
                "or sensor_msgs/NavSatFix with sensor_msgs/Imu)"
            )
        if len(candidates) > 1:
            raise DataError(
                f"{found.path}: {len(candidates)} pose sources ({'; '.join(candidates)}); "
                "choose with --pose-topic T, or --fix-topic T --imu-topic T"
            )
        if poses:
            pose_topic = poses[0]
        else:
            fix_topic, imu_topic = fixes[0], imus[0]
    if pose_topic is not None:
        c.set("ins", "topic", pose_topic)
        c.set("ins", "position", "local_enu")
        return c, laser, tops[pose_topic]
    fix_topic = fix_topic or _one(fixes, "sensor_msgs/NavSatFix", "--fix-topic", found.path)
    imu_topic = imu_topic or _one(imus, "sensor_msgs/Imu", "--imu-topic", found.path)
    c.set("ins", "fix_topic", fix_topic)
    c.set("ins", "imu_topic", imu_topic)
    return c, laser, None


def _vehicle_frame(found: Found, pose: TopicInfo | None) -> str:
    if pose is not None and pose.child_frame_id:
        return pose.child_frame_id
    frames = {f for key in found.transforms for f in key}
    for name in ("base_footprint", "base_link"):
        if name in frames:
            return name
    return "base_link"


def decide(
    found: Found,
    c: Choice,
    laser: TopicInfo,
    pose: TopicInfo | None,
    mount_xyz=None,
    mount_rpy=None,
    lever_arm=None,
) -> Choice:
    """The values of dataset.toml from what the bag holds and what the command says."""
    from scipy.spatial.transform import Rotation

    d = laser.details
    c.set("laser", "format", "rosbag")
    c.set("ins", "format", "rosbag")
    # Time base: both sources in one bag share its clock.
    t0 = laser.first_stamp or 0.0
    epoch = t0 > 1e9
    c.set(
        "laser",
        "time_base",
        "unix",
        "the bag's header stamps"
        + ("" if epoch else " (not UNIX epoch: simulated time, one clock for both)"),
    )
    c.set("ins", "time_base", "unix", "the bag's header stamps")
    if epoch:
        _week(c, t0, "the first scan's stamp (for GPS-time exports)")
    # The laser as its messages describe it.
    if d:
        inc = d["angle_increment_deg"]
        c.set(
            "sensors.laser",
            "resolution_deg",
            inc,
            "read: angle_increment (its sign the scan's direction)",
        )
        c.set("sensors.laser", "fov_deg", _fov(d), "read: the beams' span")
        c.set("sensors.laser", "range_min_m", d["range_min_m"], "read: range_min")
        c.set("sensors.laser", "range_max_m", d["range_max_m"], "read: range_max")
        c.set(
            "sensors.laser",
            "interlace",
            1,
            "assumption: one sweep a scan (the LMS 291's 0.5/0.25 deg modes are 2/4)",
        )
        nr = d["no_return"]
        c.set(
            "sensors.laser",
            "no_return_at_range_max",
            nr["range_max"] > 0.01 * nr["beams"],
            f"read: of {nr['beams']} ranges {nr['zero']} are 0, {nr['inf']} inf, "
            f"{nr['nan']} NaN, {nr['range_max']} range_max (0, inf and NaN are always no echo)",
        )
    # The mount: the command's, else the transforms', else unstated.
    vehicle = _vehicle_frame(found, pose)
    tf = chain(found, vehicle, laser.frame_id) if laser.frame_id else None
    if mount_xyz is not None or mount_rpy is not None:
        if mount_xyz is None or mount_rpy is None:
            raise DataError("--mount-xyz and --mount-rpy: give both (the laser's full mount)")
        c.set("sensors.laser", "mount_xyz_m", list(mount_xyz), "given to aamr init")
        c.set("sensors.laser", "mount_rpy_deg", list(mount_rpy), "given to aamr init")
    elif tf is not None:
        t, q, topics = tf
        rpy = Rotation.from_quat(q).as_euler("ZYX", degrees=True)[::-1]
        where = f"read: {' + '.join(topics)}, {vehicle} -> {laser.frame_id}"
        c.set(
            "sensors.laser",
            "mount_xyz_m",
            [round(float(v), 6) for v in t],
            where + (" (z from that frame's origin: the vehicle frame's is on the ground)"),
        )
        c.set("sensors.laser", "mount_rpy_deg", [round(float(v), 9) for v in rpy], where)
    else:
        why = (
            f"no transform {vehicle} -> {laser.frame_id} in the bag: give --mount-xyz "
            "X,Y,Z --mount-rpy R,P,Y (vehicle frame: x forward, y left, z up from the "
            "ground; ZYX roll, pitch, yaw in deg, pitch > 0 looks down)"
        )
        c.missing[("sensors.laser", "mount_xyz_m")] = why
        c.missing[("sensors.laser", "mount_rpy_deg")] = why
    c.set(
        "sensors.laser",
        "time_offset_s",
        0.0,
        "assumption: the laser's stamps are on the pose source's clock",
    )
    # The pose source's lever arm and boresight.
    if lever_arm is not None:
        c.set("sensors.ins", "lever_arm_m", list(lever_arm), "given to aamr init")
    elif pose is not None:
        c.set(
            "sensors.ins",
            "lever_arm_m",
            [0.0, 0.0, 0.0],
            f"assumption: the pose is of {pose.child_frame_id or 'the vehicle frame'}, "
            "the vehicle's own frame",
        )
    else:
        fix = found.topics[c.values[("ins", "fix_topic")]]
        t = chain(found, vehicle, fix.frame_id) if fix.frame_id else None
        if t is not None:
            c.set(
                "sensors.ins",
                "lever_arm_m",
                [round(float(v), 6) for v in t[0]],
                f"read: {' + '.join(t[2])}, {vehicle} -> {fix.frame_id}",
            )
        else:
            c.missing[("sensors.ins", "lever_arm_m")] = (
                f"no transform {vehicle} -> {fix.frame_id} (the GNSS antenna) in the bag: "
                "give --lever-arm X,Y,Z"
            )
    c.set(
        "sensors.ins",
        "boresight_rpy_deg",
        [0.0, 0.0, 0.0],
        "assumption: the attitude is the vehicle's (ENU world, FLU body)",
    )
    if pose is None:
        imu = found.topics[c.values[("ins", "imu_topic")]]
        g = imu.details.get("mean_acceleration_m_s2")
        if g is not None:
            gv = np.asarray(g, dtype=float)
            if np.linalg.norm(gv) > 0 and gv[2] < 0.9 * np.linalg.norm(gv):
                axis = "xyz"[int(np.argmax(np.abs(gv)))]
                # The rotation that takes the measured specific force (up, at rest) to
                # the vehicle's z: its roll and pitch (the yaw is not in gravity).
                roll = math.degrees(math.atan2(gv[1], gv[2]))
                pitch = math.degrees(math.atan2(-gv[0], math.hypot(gv[1], gv[2])))
                c.messages.append(
                    f"{imu.name}: the IMU measures gravity on its {axis} axis "
                    f"(mean acceleration {g} m/s^2), not on z: its frame ({imu.frame_id}) is "
                    "rotated on the vehicle; state its rotation as sensors.ins."
                    f"boresight_rpy_deg (from gravity: about [{roll:.1f}, {pitch:.1f}, yaw], "
                    "the yaw unknown)"
                )
                c.missing[("sensors.ins", "boresight_rpy_deg")] = (
                    f"the IMU measures gravity on its {axis} axis: from gravity about "
                    f"[{roll:.1f}, {pitch:.1f}, yaw] (yaw unknown); check and state it"
                )
                c.values.pop(("sensors.ins", "boresight_rpy_deg"), None)
        fix = found.topics[c.values[("ins", "fix_topic")]]
        first = fix.details.get("first_fix")
        if first is not None:
            lat, lon, h = first
            c.set("frame.enu_origin", "lat_deg", float(lat), f"read: the first fix of {fix.name}")
            c.set("frame.enu_origin", "lon_deg", float(lon), f"read: the first fix of {fix.name}")
            c.set("frame.enu_origin", "h_m", float(h), f"read: the first fix of {fix.name}")
        c.missing[("ins", "altitude")] = (
            'the datum of the fixes\' altitudes: "ellipsoidal" (as sensor_msgs defines it) '
            'or "msl" (as many receivers write): unstated, ingest takes "ellipsoidal" '
            "and says so"
        )
    return c


# --------------------------------------------------------------------------- writing
SECTIONS = (
    "dataset",
    "frame.enu_origin",
    "time",
    "ins",
    "laser",
    "analysis",
    "sensors.vehicle",
    "sensors.ins",
    "sensors.laser",
)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(v)


def render(c: Choice, found: Found, root: Path) -> str:
    """dataset.toml's text: every value with where it came from, the values no log
    states left commented out with what they are."""
    lines = [
        "# Written by `aamr init` from the logs of this folder. A value marked",
        '# "assumption" was not read from the data: check it. A key left commented out',
        "# is one no log states: ingest refuses the dataset until it is given.",
        "# The topics found:",
    ]
    lines += [f"#   {t.line()}" for t in found.topics.values()]
    rel = found.path.relative_to(root).as_posix()
    c.values.setdefault(("ins", "path"), rel)
    c.values.setdefault(("laser", "path"), rel)
    c.set("dataset", "name", root.resolve().name)
    for section in SECTIONS:
        keys = [k for s, k in c.values if s == section]
        absent = [k for s, k in c.missing if s == section]
        if not keys and not absent:
            continue
        lines += ["", f"[{section}]"]
        for k in keys:
            note = c.notes.get((section, k))
            lines.append(
                f"{k} = {_value(c.values[(section, k)])}" + (f"  # {note}" if note else "")
            )
        for k in absent:
            lines.append(f"# {k} = ...  # not stated: {c.missing[(section, k)]}")
    return "\n".join(lines) + "\n"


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


def _files_dataset(root: Path, logs: list[Path], found: Found | None, c: Choice | None):
    """The choice for logs that are files (an INS file, native scans) beside or instead
    of a bag: a bag's LaserScan with an SBET / POSPac / native INS, or native files."""
    kinds = {p: _kind(p) for p in logs}
    ins_files = [p for p, k in kinds.items() if k in ("sbet", "pospac", "native")]
    scan_files = [p for p, k in kinds.items() if k == "scans"]
    if len(ins_files) != 1:
        listed = ", ".join(p.name for p in ins_files) or "none"
        raise DataError(
            f"{root}: {len(ins_files)} pose logs (SBET, POSPac or native INS: {listed}); "
            "`aamr init` needs one pose source in the folder"
        )
    ins_path = ins_files[0]
    ins_kind = kinds[ins_path]
    assert ins_kind is not None  # sbet, pospac or native
    ins = _file_source(ins_path, ins_kind)
    if found is None:
        if len(scan_files) != 1:
            raise DataError(
                f"{root}: {len(scan_files)} laser scan tables (native scans.parquet) and no "
                "ROS bag: `aamr init` needs one laser log in the folder"
            )
        laser = _file_source(scan_files[0], "scans")
        laser_found = Found(scan_files[0], "native")
        laser_found.topics[laser.name] = laser
        c = Choice()
        c.set("laser", "format", "native")
        c.set("laser", "path", scan_files[0].relative_to(root).as_posix())
    else:
        assert c is not None  # a bag's choice comes with what was found in it
        laser_found = found
        laser = found.topics[c.values[("laser", "topic")]]
    laser_found.topics[ins.name] = ins
    spec = ins.details.pop("spec")
    c.set("ins", "format", kinds[ins_path])
    c.set("ins", "path", ins_path.relative_to(root).as_posix())
    if spec.position != "geodetic":
        c.set("ins", "position", spec.position)
        c.set("ins", "attitude", spec.attitude)
    sow = kinds[ins_path] in ("sbet", "pospac") or (ins.first_stamp or 0) < SECONDS_PER_WEEK
    c.set(
        "ins",
        "time_base",
        "gps_sow" if sow else "unix",
        "GPS seconds of week (the format's own)" if sow else "read: UNIX stamps",
    )
    t0 = laser.first_stamp or 0.0
    c.set(
        "laser",
        "time_base",
        "unix" if t0 > 1e9 else "gps_sow",
        "read: UNIX stamps"
        if t0 > 1e9
        else "assumption: stamps below 1e9 s are GPS seconds of week",
    )
    if t0 > 1e9:
        _week(c, t0, "the first scan's UNIX stamp")
    first = ins.details.get("first_fix")
    if first is not None:
        for key, v in zip(("lat_deg", "lon_deg", "h_m"), first, strict=True):
            c.set("frame.enu_origin", key, float(v), f"read: the first record of {ins.name}")
    return laser_found, c, laser, ins


def init_dataset(
    root: Path | str,
    laser_topic: str | None = None,
    pose_topic: str | None = None,
    fix_topic: str | None = None,
    imu_topic: str | None = None,
    mount_xyz=None,
    mount_rpy=None,
    lever_arm=None,
) -> tuple[str, Found, Choice]:
    """(dataset.toml's text, what the logs hold, what was chosen) for the folder: a ROS
    bag with a LaserScan and a pose source; a bag's LaserScan with an SBET, POSPac or
    native INS log beside it; or native files (ins.csv, scans.parquet)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: not a folder (a dataset is a folder of logs)")
    logs = [p for p in find_logs(root) if _kind(p) is not None]
    bags = [p for p in logs if _kind(p) == "rosbag"]
    if not logs:
        raise DataError(
            f"{root}: no log found (a ROS bag, an SBET or POSPac file, native ins.csv / "
            "scans.parquet)"
        )
    if len(bags) > 1:
        raise DataError(
            f"{root}: {len(bags)} ROS bags ({', '.join(p.name for p in bags)}); keep one in "
            "the folder"
        )
    others = [p for p in logs if p not in bags]
    if bags:
        found = inspect_bag(bags[0])
        has_pose = any(t.msgtype in (*POSE_TYPES, NAVSAT_FIX) for t in found.topics.values())
        if has_pose or not others or pose_topic or fix_topic:
            c, laser, pose = choose(found, laser_topic, pose_topic, fix_topic, imu_topic)
            decide(found, c, laser, pose, mount_xyz, mount_rpy, lever_arm)
            return render(c, found, root), found, c
        scans = [n for n, t in found.topics.items() if t.msgtype == LASER_SCAN]
        c = Choice()
        c.set(
            "laser",
            "topic",
            laser_topic or _one(scans, "sensor_msgs/LaserScan", "--laser-topic", found.path),
        )
        c.set("laser", "format", "rosbag")
        c.set("laser", "path", found.path.relative_to(root).as_posix())
        found, c, laser, ins = _files_dataset(root, others, found, c)
    else:
        found, c, laser, ins = _files_dataset(root, others, None, None)
    _rig(c, found, laser, mount_xyz, mount_rpy, lever_arm, ins)
    return render(c, found, root), found, c


def _rig(c: Choice, found: Found, laser: TopicInfo, mount_xyz, mount_rpy, lever_arm, ins):
    """The laser's geometry and the rig's values for logs with no transforms."""
    d = laser.details
    if d:
        inc = d["angle_increment_deg"]
        c.set("sensors.laser", "resolution_deg", inc, "read: angle_increment")
        c.set("sensors.laser", "fov_deg", _fov(d), "read: the beams' span")
        c.set(
            "sensors.laser",
            "interlace",
            1,
            "assumption: one sweep a scan (the LMS 291's 0.5/0.25 deg modes are 2/4)",
        )
    if mount_xyz is not None and mount_rpy is not None:
        c.set("sensors.laser", "mount_xyz_m", list(mount_xyz), "given to aamr init")
        c.set("sensors.laser", "mount_rpy_deg", list(mount_rpy), "given to aamr init")
    else:
        why = (
            "no log states it: give --mount-xyz X,Y,Z --mount-rpy R,P,Y (vehicle frame: "
            "x forward, y left, z up from the ground; ZYX deg, pitch > 0 looks down)"
        )
        c.missing[("sensors.laser", "mount_xyz_m")] = why
        c.missing[("sensors.laser", "mount_rpy_deg")] = why
    c.set("sensors.laser", "time_offset_s", 0.0, "assumption: the laser's clock is the INS's")
    if lever_arm is not None:
        c.set("sensors.ins", "lever_arm_m", list(lever_arm), "given to aamr init")
    else:
        c.missing[("sensors.ins", "lever_arm_m")] = (
            f"where {ins.name} reports its position in the vehicle frame: give --lever-arm X,Y,Z"
        )
