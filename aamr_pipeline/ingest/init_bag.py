"""`aamr init` for a ROS bag: its laser and pose topics chosen, and the values of
dataset.toml decided from what the bag holds and what the command says."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import DataError
from .init_logs import IMU, LASER_SCAN, NAVSAT_FIX, POSE_TYPES, Found, TopicInfo, chain
from .init_toml import Choice, _fov, _week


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
    c.set("laser", "format", "rosbag")
    c.set("ins", "format", "rosbag")
    _bag_time_base(c, laser)
    # The laser as its messages describe it.
    if laser.details:
        _bag_laser(c, laser.details)
    vehicle = _vehicle_frame(found, pose)
    _bag_mount(c, found, laser, vehicle, mount_xyz, mount_rpy)
    c.set(
        "sensors.laser",
        "time_offset_s",
        0.0,
        "assumption: the laser's stamps are on the pose source's clock",
    )
    _bag_lever_arm(c, found, pose, vehicle, lever_arm)
    c.set(
        "sensors.ins",
        "boresight_rpy_deg",
        [0.0, 0.0, 0.0],
        "assumption: the attitude is the vehicle's (ENU world, FLU body)",
    )
    if pose is None:
        _imu_gravity(c, found.topics[c.values[("ins", "imu_topic")]])
        _fix_origin(c, found.topics[c.values[("ins", "fix_topic")]])
    return c


def _bag_time_base(c: Choice, laser: TopicInfo) -> None:
    """Time base: both sources in one bag share its clock."""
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


def _bag_laser(c: Choice, d: dict) -> None:
    """[sensors.laser]'s scan geometry and no-return encoding from a LaserScan topic's
    details."""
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


def _bag_mount(
    c: Choice, found: Found, laser: TopicInfo, vehicle: str, mount_xyz, mount_rpy
) -> None:
    """The mount: the command's, else the transforms', else unstated."""
    from scipy.spatial.transform import Rotation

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


def _bag_lever_arm(
    c: Choice, found: Found, pose: TopicInfo | None, vehicle: str, lever_arm
) -> None:
    """The pose source's lever arm: the command's, else none for a pose topic, else the
    transforms' to the GNSS antenna, else unstated."""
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


def _imu_gravity(c: Choice, imu: TopicInfo) -> None:
    """An IMU that measures gravity on another axis than z: the boresight left unstated,
    with its roll and pitch from gravity."""
    g = imu.details.get("mean_acceleration_m_s2")
    if g is None:
        return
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


def _fix_origin(c: Choice, fix: TopicInfo) -> None:
    """The ENU origin at the first fix, and the fixes' altitude datum left unstated."""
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
