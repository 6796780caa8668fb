"""`aamr init`: look at the logs of a dataset folder and write its dataset.toml.

What the logs state is read from them: the topics (types, counts, rates, largest gaps,
frame ids), the laser's scan geometry and its no-return encoding, the time base of the
stamps, the laser's extrinsics from ``/tf_static`` / ``/tf`` where the bag has them, an
ENU origin from the first GNSS fix, the axis an IMU measures gravity on. What no log can
state (the mount with no tf) comes from the command line or stays unwritten, so that
ingest refuses the dataset naming the key. Every value that is not read from the data
is marked as an assumption in a comment.

What the logs hold is read in :mod:`.init_logs`; the choice for a ROS bag that holds
both sources is made in :mod:`.init_bag`; the values and dataset.toml's text are
:mod:`.init_toml`'s. Here: the folder's logs sorted out, and the choice for logs that
are files (an INS file, native scans) beside or instead of a bag.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import DataError
from ..timebase import SECONDS_PER_WEEK
from .init_bag import _one, choose, decide
from .init_logs import (
    LASER_SCAN,
    NAVSAT_FIX,
    POSE_TYPES,
    Found,
    TopicInfo,
    _file_source,
    _kind,
    find_logs,
    inspect_bag,
)
from .init_toml import Choice, _fov, _week, render


def _files_dataset(root: Path, logs: list[Path], found: Found | None, c: Choice | None):
    """The choice for logs that are files (an INS file, native scans) beside or instead
    of a bag: a bag's LaserScan with an SBET / POSPac / native INS, or native files."""
    kinds = {p: _kind(p) for p in logs}
    ins_path, ins_kind = _ins_file(root, kinds)
    ins = _file_source(ins_path, ins_kind)
    if found is None:
        scan_files = [p for p, k in kinds.items() if k == "scans"]
        laser_found, c, laser = _native_laser(root, scan_files)
    else:
        assert c is not None  # a bag's choice comes with what was found in it
        laser_found = found
        laser = found.topics[c.values[("laser", "topic")]]
    laser_found.topics[ins.name] = ins
    spec = ins.details.pop("spec")
    c.set("ins", "format", ins_kind)
    c.set("ins", "path", ins_path.relative_to(root).as_posix())
    if spec.position != "geodetic":
        c.set("ins", "position", spec.position)
        c.set("ins", "attitude", spec.attitude)
    _files_time_bases(c, ins_kind, ins, laser)
    first = ins.details.get("first_fix")
    if first is not None:
        for key, v in zip(("lat_deg", "lon_deg", "h_m"), first, strict=True):
            c.set("frame.enu_origin", key, float(v), f"read: the first record of {ins.name}")
    return laser_found, c, laser, ins


def _ins_file(root: Path, kinds: dict[Path, str | None]) -> tuple[Path, str]:
    """The one pose log of the folder (SBET, POSPac or native INS) and its kind."""
    ins_files = [p for p, k in kinds.items() if k in ("sbet", "pospac", "native")]
    if len(ins_files) != 1:
        listed = ", ".join(p.name for p in ins_files) or "none"
        raise DataError(
            f"{root}: {len(ins_files)} pose logs (SBET, POSPac or native INS: {listed}); "
            "`aamr init` needs one pose source in the folder"
        )
    ins_path = ins_files[0]
    ins_kind = kinds[ins_path]
    assert ins_kind is not None  # sbet, pospac or native
    return ins_path, ins_kind


def _native_laser(root: Path, scan_files: list[Path]) -> tuple[Found, Choice, TopicInfo]:
    """The one native scan table of a folder with no ROS bag: what it holds, and the
    choice that starts with it."""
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
    return laser_found, c, laser


def _files_time_bases(c: Choice, ins_kind: str, ins: TopicInfo, laser: TopicInfo) -> None:
    """The INS file's time base (its format's, or its stamps'), the laser's from its
    stamps, and the GPS week of UNIX laser stamps."""
    sow = ins_kind in ("sbet", "pospac") or (ins.first_stamp or 0) < SECONDS_PER_WEEK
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
