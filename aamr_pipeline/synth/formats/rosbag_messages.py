"""The messages of a ROS bag made from a native dataset, as (bag time ns, topic,
message) streams in time order: the INS (NavSatFix + Imu, or Odometry) and the
LaserScans.

Header stamps are split into whole seconds and nanoseconds without going through an
integer count of nanoseconds in float64 (1.3e18 ns has a 256 ns spacing), so reading
``sec + nanosec * 1e-9`` back gives the original float64 seconds exactly.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from scipy.spatial.transform import Rotation

from ...frames import euler_to_matrix, ned_frd_to_enu_flu
from ...geodesy import EnuOrigin, LocalENU, local_level_to_enu
from ...ingest.readers.native import SCAN_COLUMNS, open_scan_file
from .bag_writer import BagWriter

SCAN_TOPIC = "/scan"
FIX_TOPIC = "/gps/fix"
IMU_TOPIC = "/imu/data"
ODOM_TOPIC = "/odom"
LASER_FRAME = "laser"
INS_FRAME = "ins"
ENU_FRAME = "enu"

SCAN_BATCH = 1000  # scans read from the Parquet file at a time (bounds memory)

# sensor_msgs/Imu: element 0 of a covariance set to -1 means "this field has no data".
_NO_DATA_COV9 = np.array([-1.0] + [0.0] * 8)


def split_stamp(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float64 seconds (N,) -> (sec int64, nanosec int64 in [0, 1e9)), nearest ns."""
    t = np.asarray(t, dtype=np.float64)
    sec = np.floor(t)
    # t - floor(t) is exact in float64 (Sterbenz), so the only rounding is to the ns.
    nsec = np.rint((t - sec) * 1e9).astype(np.int64)
    carry = nsec >= 1_000_000_000
    sec = sec.astype(np.int64) + carry
    nsec = np.where(carry, nsec - 1_000_000_000, nsec)
    return sec, nsec


def _ins_messages(
    bag: BagWriter, ins: dict[str, np.ndarray], t_unix: np.ndarray, kind: str, origin: EnuOrigin
) -> Iterator[tuple[int, str, Any]]:
    """(bag time ns, topic, message) for the INS, in record order."""
    sec, nsec = split_stamp(t_unix)
    stamp_ns = sec * 1_000_000_000 + nsec
    roll, pitch, yaw = ned_frd_to_enu_flu(
        np.radians(ins["roll_deg"]), np.radians(ins["pitch_deg"]), np.radians(ins["heading_deg"])
    )
    R_local = euler_to_matrix(roll, pitch, yaw)  # FLU body in the ENU at the INS position
    if kind == "navsat_imu":
        yield from _navsat_imu_messages(bag, ins, sec, nsec, stamp_ns, R_local)
    else:
        yield from _odometry_messages(bag, ins, sec, nsec, stamp_ns, R_local, origin)


def _navsat_imu_messages(
    bag: BagWriter, ins: dict[str, np.ndarray], sec, nsec, stamp_ns, R_local: np.ndarray
) -> Iterator[tuple[int, str, Any]]:
    """A NavSatFix and an Imu message per INS record (attitude only, no rates)."""
    T = bag.types
    lat, lon, h = ins["lat_deg"], ins["lon_deg"], ins["alt_m"]
    Vec3, Quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    q = Rotation.from_matrix(R_local).as_quat()
    status = T["sensor_msgs/msg/NavSatStatus"](status=0, service=1)  # STATUS_FIX, GPS
    Fix, Imu = T["sensor_msgs/msg/NavSatFix"], T["sensor_msgs/msg/Imu"]
    zero3 = Vec3(x=0.0, y=0.0, z=0.0)
    for i in range(sec.size):
        ns = int(stamp_ns[i])
        yield (
            ns,
            FIX_TOPIC,
            Fix(
                header=bag.header(FIX_TOPIC, sec[i], nsec[i], INS_FRAME),
                status=status,
                latitude=float(lat[i]),
                longitude=float(lon[i]),
                altitude=float(h[i]),
                position_covariance=np.zeros(9),
                position_covariance_type=0,  # COVARIANCE_TYPE_UNKNOWN
            ),
        )
        yield (
            ns,
            IMU_TOPIC,
            Imu(
                header=bag.header(IMU_TOPIC, sec[i], nsec[i], INS_FRAME),
                orientation=Quat(
                    x=float(q[i, 0]), y=float(q[i, 1]), z=float(q[i, 2]), w=float(q[i, 3])
                ),
                orientation_covariance=np.zeros(9),
                # The native log has no rates or accelerations.
                angular_velocity=zero3,
                angular_velocity_covariance=_NO_DATA_COV9,
                linear_acceleration=zero3,
                linear_acceleration_covariance=_NO_DATA_COV9,
            ),
        )


def _odometry_messages(
    bag: BagWriter,
    ins: dict[str, np.ndarray],
    sec,
    nsec,
    stamp_ns,
    R_local: np.ndarray,
    origin: EnuOrigin,
) -> Iterator[tuple[int, str, Any]]:
    """An Odometry message per INS record, in the dataset's ENU frame."""
    T = bag.types
    lat, lon, h = ins["lat_deg"], ins["lon_deg"], ins["alt_m"]
    v_local = np.column_stack([ins["vel_east_m_s"], ins["vel_north_m_s"], -ins["vel_down_m_s"]])
    Vec3, Quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    # The INS attitude is against its own local level; the odometry frame is the origin's.
    L = local_level_to_enu(lat, lon, origin)
    R = L @ R_local
    q = Rotation.from_matrix(R).as_quat()
    e, n, u = LocalENU(origin).to_enu(lat, lon, h)
    # nav_msgs/Odometry carries the twist in the child (body) frame.
    v_body = np.einsum("nji,nj->ni", R, np.einsum("nij,nj->ni", L, v_local))
    Odom = T["nav_msgs/msg/Odometry"]
    Pose, Point = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"]
    PoseCov, TwistCov = (
        T["geometry_msgs/msg/PoseWithCovariance"],
        T["geometry_msgs/msg/TwistWithCovariance"],
    )
    Twist = T["geometry_msgs/msg/Twist"]
    for i in range(sec.size):
        pose = Pose(
            position=Point(x=float(e[i]), y=float(n[i]), z=float(u[i])),
            orientation=Quat(
                x=float(q[i, 0]), y=float(q[i, 1]), z=float(q[i, 2]), w=float(q[i, 3])
            ),
        )
        twist = Twist(
            linear=Vec3(x=float(v_body[i, 0]), y=float(v_body[i, 1]), z=float(v_body[i, 2])),
            angular=Vec3(x=0.0, y=0.0, z=0.0),
        )
        yield (
            int(stamp_ns[i]),
            ODOM_TOPIC,
            Odom(
                header=bag.header(ODOM_TOPIC, sec[i], nsec[i], ENU_FRAME),
                child_frame_id=INS_FRAME,
                pose=PoseCov(pose=pose, covariance=np.zeros(36)),
                twist=TwistCov(twist=twist, covariance=np.zeros(36)),
            ),
        )


def _list_rows(col: pa.ListArray) -> tuple[np.ndarray, np.ndarray]:
    """Flat float32 values and row offsets of a list<float32> column."""
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    offsets = col.offsets.to_numpy()
    # .values ignores a sliced array's offset; offsets index into it as they are.
    values = col.values.to_numpy(zero_copy_only=False).astype(np.float32, copy=False)
    return values, offsets


def _scan_messages(bag: BagWriter, path: Path, to_unix) -> Iterator[tuple[int, str, Any]]:
    """(bag time ns, topic, LaserScan) in file order, reading SCAN_BATCH scans at a time."""
    f = open_scan_file(path)
    stamps_all = to_unix(
        pq.read_table(path, columns=["stamp"]).column("stamp").to_numpy().astype(np.float64)
    )
    # LaserScan.scan_time is the period between scans; the file gives it only implicitly.
    steps = np.diff(stamps_all)
    scan_time = float(np.median(steps)) if steps.size else 0.0
    Scan = bag.types["sensor_msgs/msg/LaserScan"]
    for batch in f.iter_batches(batch_size=SCAN_BATCH, columns=[*SCAN_COLUMNS, "intensities"]):

        def col(name: str, batch=batch) -> np.ndarray:
            return batch.column(name).to_numpy(zero_copy_only=False).astype(np.float64)

        stamps = to_unix(col("stamp"))
        sec, nsec = split_stamp(stamps)
        a0, da, dt = col("angle_min"), col("angle_increment"), col("time_increment")
        rmin, rmax = col("range_min"), col("range_max")
        rv, ro = _list_rows(batch.column("ranges"))
        iv, io = _list_rows(batch.column("intensities"))
        for i in range(len(batch)):
            ranges = rv[ro[i] : ro[i + 1]]
            n_beams = ranges.size
            yield (
                int(sec[i] * 1_000_000_000 + nsec[i]),
                SCAN_TOPIC,
                Scan(
                    header=bag.header(SCAN_TOPIC, sec[i], nsec[i], LASER_FRAME),
                    angle_min=float(a0[i]),
                    angle_max=float(a0[i] + (n_beams - 1) * da[i]),
                    angle_increment=float(da[i]),
                    time_increment=float(dt[i]),
                    scan_time=scan_time,
                    range_min=float(rmin[i]),
                    range_max=float(rmax[i]),
                    ranges=ranges,
                    intensities=iv[io[i] : io[i + 1]],
                ),
            )
