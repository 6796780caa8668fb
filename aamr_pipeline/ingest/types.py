"""What the readers hand to the registration: INS records and blocks of laser scans,
as read, in the sources' own conventions and time bases (no conversion yet)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

InsKind = Literal["geodetic_ned", "geodetic_enu", "local_enu"]


@dataclass
class InsRecords:
    """INS (or odometry) records.

    t: (N,) seconds in the INS time base.
    kind:
      - "geodetic_ned": lat/lon (deg), h (m, ellipsoidal) and roll/pitch/heading (rad,
        NED frame, FRD body, against the local level) — native CSV, SBET, POSPac;
      - "geodetic_enu": lat/lon/h and quat_xyzw, the body (FLU) orientation in the local
        ENU frame at that position (ROS NavSatFix + Imu, REP 103/145);
      - "local_enu": position_enu (N, 3) in the dataset's ENU frame and quat_xyzw (FLU
        body in that ENU frame) — ROS Odometry / PoseStamped.
    The position is the INS reference point's (the lever arm is applied later).
    att_t, att_quat_xyzw: an attitude source of its own rate beside the positions (a ROS
    Imu beside a NavSatFix), quat_xyzw then None until ingest.poses.combine_rates puts
    both on one time line.
    """

    t: np.ndarray
    kind: InsKind
    source: str
    lat_deg: np.ndarray | None = None
    lon_deg: np.ndarray | None = None
    h_m: np.ndarray | None = None
    roll: np.ndarray | None = None
    pitch: np.ndarray | None = None
    heading: np.ndarray | None = None
    quat_xyzw: np.ndarray | None = None
    position_enu: np.ndarray | None = None
    att_t: np.ndarray | None = None
    att_quat_xyzw: np.ndarray | None = None
    att_source: str | None = None

    def __len__(self) -> int:
        return int(self.t.size)


@dataclass
class ScanBlock:
    """Consecutive laser scans (one row each), as sensor_msgs/LaserScan.

    stamps: (S,) time of each scan's first beam in the laser time base;
    ranges, intensities: (S, B) float64 (intensities 0 where the source has none);
    angle_min, angle_increment, time_increment, range_min, range_max: (S,);
    first_scan: index of the block's first scan in the whole log.
    """

    stamps: np.ndarray
    ranges: np.ndarray
    intensities: np.ndarray
    angle_min: np.ndarray
    angle_increment: np.ndarray
    time_increment: np.ndarray
    range_min: np.ndarray
    range_max: np.ndarray
    first_scan: int

    def __len__(self) -> int:
        return int(self.stamps.size)
