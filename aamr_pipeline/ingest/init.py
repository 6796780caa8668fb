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

import numpy as np

from ..errors import DataError
from ..timebase import GPS_EPOCH_UNIX_S, SECONDS_PER_WEEK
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
# GPS - UTC since 2017-01-01 (the last leap second so far).
LEAP_S = 18.0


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
    """Topics, counts, rates, gaps, frames and scan geometry of a ROS bag."""
    from .readers.rosbag import _chunks, _open, _raws, decode_bulk

    found = Found(path, "rosbag")
    with _open(path) as reader:
        for name, info in sorted(reader.topics.items()):
            conns = [c for c in reader.connections if c.topic == name]
            t = TopicInfo(name, info.msgtype, sum(c.msgcount for c in conns))
            found.topics[name] = t
            if info.msgtype == TF_TYPE or name in ("/tf", "/tf_static"):
                _transforms(reader, conns, name, found)
                continue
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
                continue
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
                continue
            # Any other topic: its count and rate from the bag's record times.
            ts = [ts for _, ts, _ in reader.messages(connections=conns)]
            _timing(t, np.asarray(ts, dtype=float) * 1e-9)
    return found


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
        week = int((t0 - GPS_EPOCH_UNIX_S + LEAP_S) // SECONDS_PER_WEEK)
        c.set("time", "gps_week", week, "of the first scan's stamp (for GPS-time exports)")
        c.set("time", "leap_seconds_s", LEAP_S, "assumption: GPS - UTC since 2017")
    # The laser as its messages describe it.
    if d:
        inc = d["angle_increment_deg"]
        c.set(
            "sensors.laser",
            "resolution_deg",
            inc,
            "read: angle_increment (its sign the scan's direction)",
        )
        fov = abs(d["angle_max_deg"] - d["angle_min_deg"]) + abs(inc)
        c.set("sensors.laser", "fov_deg", round(min(fov, 360.0), 4), "read: angle_min..max")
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
        c.set("sensors.laser", "mount_rpy_deg", [round(float(v), 4) for v in rpy], where)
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
    c.set("ins", "path", rel)
    c.set("laser", "path", rel)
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
    """(dataset.toml's text, what the log holds, what was chosen) for the folder."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: not a folder (a dataset is a folder of logs)")
    logs = find_logs(root)
    bags = [p for p in logs if p.suffix.lower() in FORMATS["rosbag"].suffixes or p.is_dir()]
    if not bags:
        others = ", ".join(p.name for p in logs) or "none"
        raise DataError(
            f"{root}: no ROS bag (.bag, .mcap, a ROS 2 bag folder) found (logs found: "
            f"{others}); `aamr init` reads a bag's topics; write dataset.toml by hand for "
            "other logs (docs/data-formats.md)"
        )
    if len(bags) > 1:
        raise DataError(
            f"{root}: {len(bags)} ROS bags ({', '.join(p.name for p in bags)}); keep one in "
            "the folder"
        )
    found = inspect_bag(bags[0])
    c, laser, pose = choose(found, laser_topic, pose_topic, fix_topic, imu_topic)
    decide(found, c, laser, pose, mount_xyz, mount_rpy, lever_arm)
    return render(c, found, root), found, c
