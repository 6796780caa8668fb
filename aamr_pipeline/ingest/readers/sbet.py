"""Applanix POS LV / POSPac MMS binary trajectory files, the SBET.

SBET (``sbet_*.out``): no header, records of 17 little-endian float64 (136 bytes):

| # | field | unit |
|---|---|---|
| 0 | time | GPS seconds of week |
| 1, 2 | latitude, longitude | rad (WGS84) |
| 3 | altitude | m, ellipsoidal |
| 4-6 | x, y, z velocity | m/s, wander frame (x, y level, z up) |
| 7, 8 | roll, pitch | rad, FRD body against the local level |
| 9 | platform heading | rad, clockwise (seen from above) from the wander frame's x axis |
| 10 | wander angle | rad |
| 11-13 | x, y, z body acceleration | m/s^2, FRD body, gravity excluded |
| 14-16 | x, y, z body angular rate | rad/s, FRD body |

The wander frame is the local-level north, west, up frame turned by the wander angle
alpha about up (counter-clockwise seen from above): its x axis points at azimuth -alpha
(clockwise from true north), its y axis 90 degrees to the left of x, z up. With alpha = 0
the velocities are north, west, up. Hence

    true heading = platform heading - wander angle
    v_north =  v_x cos(alpha) - v_y sin(alpha)
    v_east  = -v_x sin(alpha) - v_y cos(alpha)
    v_down  = -v_z

(:func:`wander_to_ned`, :func:`ned_to_wander`). Sources: the heading relation is the one
NAVO's CHARTS/PFM lidar tools (``FilePOSOutput.h``) state and the "heading = yaw - wander
angle" of wander-azimuth mechanisations; PDAL's readers.sbet only names the fields
(XVelocity..., Azimuth, formerly PlatformHeading, WanderAngle) and passes them through.
The frame of the velocities is what a real POS file shows (PDAL's test file
``test/data/sbet/2-points.sbet``, two records 5 ms apart near Tijuana / San Diego,
wander angle -1.26 deg): its positions,
differenced, give north -2.321, east +0.291, up -0.031 m/s; its stored x, y, z are
-2.334, -0.333, -0.031 m/s, i.e. x north, y west, z up, and the rotation that best maps
one onto the other puts x at azimuth +0.98 deg, next to the +1.26 deg (= -alpha) of the
definition above (+alpha would leave 0.09 m/s unexplained, alpha = 0 0.04 m/s, -alpha
0.02 m/s, the size of that file's along-track mismatch between the two). Its body
accelerations have no gravity in them (z -0.30 and -0.16 m/s^2), its z body rate (0.072
rad/s) is the platform heading's rate: FRD body. Course over ground against heading does
not settle the heading relation there: the vehicle turns at 4.1 deg/s and its velocity is
2.7 deg left of its heading within the wander frame, whatever the wander angle is; the
heading relation rests on the heading and the velocities sharing the wander frame. The
wander angle changed by -1.27e-8 rad between the two records (a wander-azimuth frame's
-dlon sin(lat) is -1.5e-10 rad): it is a variable to be read per record, not a law to
be assumed. The registration uses positions and
attitude only, so :func:`read_sbet` does not return the velocities; :func:`sbet_velocity_ned`
turns a file's records into NED velocities.

:func:`read_sbet` returns InsRecords of kind "geodetic_ned": t in GPS seconds of week,
lat/lon in degrees, h in metres (ellipsoidal), roll/pitch/heading in radians (NED frame,
FRD body, heading clockwise from true north in [0, 2 pi)).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import DataError
from ..types import InsRecords

SBET_FIELDS = (
    "time",
    "latitude",
    "longitude",
    "altitude",
    "x_velocity",
    "y_velocity",
    "z_velocity",
    "roll",
    "pitch",
    "platform_heading",
    "wander_angle",
    "x_body_accel",
    "y_body_accel",
    "z_body_accel",
    "x_body_ang_rate",
    "y_body_ang_rate",
    "z_body_ang_rate",
)
SBET_DTYPE = np.dtype([(name, "<f8") for name in SBET_FIELDS])
SBET_RECORD_BYTES = SBET_DTYPE.itemsize  # 136
SECONDS_PER_WEEK = 604800.0
TWO_PI = 2.0 * np.pi


def _wrap_2pi(a: np.ndarray) -> np.ndarray:
    """Wrap to [0, 2 pi); ``%`` alone returns 2 pi for tiny negative inputs."""
    a = np.mod(a, TWO_PI)
    return np.where(a >= TWO_PI, a - TWO_PI, a)


def wander_to_ned(vx, vy, vz, wander) -> np.ndarray:
    """(N, 3) north, east, down from SBET x, y, z (wander frame, z up) and the wander
    angle alpha (rad): the wander frame's x axis is at azimuth -alpha."""
    c, s = np.cos(wander), np.sin(wander)
    vx, vy, vz = (np.asarray(v, dtype=np.float64) for v in (vx, vy, vz))
    return np.column_stack([vx * c - vy * s, -vx * s - vy * c, -vz])


def ned_to_wander(v_ned, wander) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SBET x, y, z velocities (wander frame, z up) from (N, 3) north, east, down and the
    wander angle alpha (rad); the inverse of :func:`wander_to_ned`."""
    v_ned = np.asarray(v_ned, dtype=np.float64)
    c, s = np.cos(wander), np.sin(wander)
    vn, ve, vd = v_ned[:, 0], v_ned[:, 1], v_ned[:, 2]
    return vn * c - ve * s, -vn * s - ve * c, -vd


def sbet_velocity_ned(path: Path) -> np.ndarray:
    """(N, 3) north, east, down velocities (m/s) of an SBET file's records."""
    rec = np.fromfile(Path(path), dtype=SBET_DTYPE)
    return wander_to_ned(
        rec["x_velocity"], rec["y_velocity"], rec["z_velocity"], rec["wander_angle"]
    )


def _check_size(path: Path) -> None:
    """Refuse an SBET file that cannot be read, is empty or is not whole records."""
    try:
        n = path.stat().st_size
    except OSError as err:
        raise DataError(f"{path}: cannot read SBET file: {err.strerror}") from None
    if n == 0:
        raise DataError(f"{path}: SBET file is empty (0 bytes, no records)")
    if n % SBET_RECORD_BYTES:
        raise DataError(
            f"{path}: SBET file is {n} bytes, not a whole number of "
            f"{SBET_RECORD_BYTES}-byte records (truncated last record?)"
        )


def _check_ranges(path: Path, checks) -> None:
    """Refuse the first record with a value outside its field's range: ``checks`` are
    (values, lowest, highest, what) of each field."""
    for values, lo, hi, what in checks:
        bad = ~((values >= lo) & (values <= hi))  # NaN is bad too
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataError(
                f"{path}: record {i} has {what} = {values[i]!r}, outside [{lo:g}, {hi:g}] "
                "(not a little-endian float64 SBET?)"
            )


def read_sbet(path: Path) -> InsRecords:
    """INS records from an Applanix SBET file (layout in the module docstring).

    Returns kind "geodetic_ned": t (GPS s of week), lat_deg/lon_deg (deg), h_m (m,
    ellipsoidal), roll/pitch (rad, NED/FRD), heading = platform heading - wander angle
    (rad, clockwise from true north, [0, 2 pi)).
    """
    path = Path(path)
    _check_size(path)
    rec = np.memmap(path, dtype=SBET_DTYPE, mode="r")
    # Copies: the records outlive the memory map, and native-endian arrays are faster.
    t = np.array(rec["time"], dtype=np.float64)
    lat = np.array(rec["latitude"], dtype=np.float64)
    lon = np.array(rec["longitude"], dtype=np.float64)
    h = np.array(rec["altitude"], dtype=np.float64)
    roll = np.array(rec["roll"], dtype=np.float64)
    pitch = np.array(rec["pitch"], dtype=np.float64)
    heading = _wrap_2pi(
        np.asarray(rec["platform_heading"], dtype=np.float64)
        - np.asarray(rec["wander_angle"], dtype=np.float64)
    )
    del rec
    # A file of another layout (big-endian, float32, another vendor's) usually has the
    # right size by chance only; its "latitudes" and "times" give it away.
    _check_ranges(
        path,
        (
            (t, 0.0, SECONDS_PER_WEEK, "time (GPS s of week)"),
            (lat, -np.pi / 2, np.pi / 2, "latitude (rad)"),
            (lon, -TWO_PI, TWO_PI, "longitude (rad)"),
            (roll, -np.pi, np.pi, "roll (rad)"),
            (pitch, -np.pi / 2, np.pi / 2, "pitch (rad)"),
            (heading, 0.0, TWO_PI, "heading (rad)"),
        ),
    )
    return InsRecords(
        t=t,
        kind="geodetic_ned",
        source=str(path),
        lat_deg=np.degrees(lat),
        lon_deg=np.degrees(lon),
        h_m=h,
        roll=roll,
        pitch=pitch,
        heading=heading,
    )
