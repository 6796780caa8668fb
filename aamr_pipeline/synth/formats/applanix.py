"""The native INS log rewritten as an Applanix POS LV product: a binary SBET or a POSPac
MMS ASCII export (layouts: :mod:`aamr_pipeline.ingest.readers.applanix`).

SBET (``sbet.out``): 17 little-endian float64 per record, as Applanix defines them (the
reader's docstring has the frames). Angles in radians. The wander angle is that of a
wander-azimuth mechanisation: it starts at ``SYNTH_WANDER_ANGLE0_DEG`` and then follows
d(alpha) = -sin(lat) d(lon), so the wander frame does not turn about the vertical
relative to the Earth (over a few hundred metres it stays within microradians of the
start; a real POS LV's starts wherever its alignment put it, e.g. -1.26 deg in PDAL's
test file). The x, y, z velocities are the native north, east, down ones turned into
that frame (x at azimuth -alpha, y to its left, z up); the platform heading is true
heading + wander angle, in [0, 2 pi). The body accelerations (m/s^2, FRD body) are the
kinematic acceleration without gravity, as the real file's are (its z is -0.30 m/s^2,
not -9.8), and the body angular rates (rad/s, FRD) are finite differences of the logged
velocities and attitudes: plausible, not what an IMU measured (nothing in this pipeline
reads them).

POSPac (``pospac.txt``): title and option lines, one comma-separated header line of
POSPac's column names (``TIME, DISTANCE, EASTING, NORTHING, ELLIPSOID HEIGHT, LATITUDE,
LONGITUDE, ELLIPSOID HEIGHT, ROLL, PITCH, HEADING, EAST VELOCITY, NORTH VELOCITY, UP
VELOCITY, EAST SD, ..., HEADING SD``), a units line in the same layout (``(sec), (m),
(deg), ...``), then whitespace-separated rows. Easting/northing are UTM (WGS84, the zone
of the first record), DISTANCE is the horizontal distance travelled from the first
record, the SD columns are constant nominal POS LV figures. Digits: time 1e-6 s,
lat/lon 1e-12 deg, heights 1e-9 m, attitude 1e-10 deg, so a round trip through the
reader reproduces the native log (which has 6, 12 and 9 decimals).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pyproj import Transformer

from ...errors import ConfigError, DataError
from ...frames import euler_to_matrix
from ...ingest.readers.applanix import SBET_DTYPE, ned_to_wander
from ...ingest.readers.native import read_native_columns
from ...io import atomic_path

SYNTH_WANDER_ANGLE0_DEG = 25.0  # the synthetic SBET's wander angle at its first record
FORMATS = {"sbet": "sbet.out", "pospac": "pospac.txt"}


def _gradient(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    if v.shape[0] < 2:
        return np.zeros_like(v)
    return np.gradient(v, t, axis=0)


def _body_rates(roll, pitch, heading, t):
    """Body angular rates (FRD, rad/s) from Euler-angle rates (ZYX, NED)."""
    droll = _gradient(roll, t)
    dpitch = _gradient(pitch, t)
    dhead = _gradient(np.unwrap(heading), t)
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    p = droll - dhead * sp
    q = dpitch * cr + dhead * sr * cp
    r = -dpitch * sr + dhead * cr * cp
    return p, q, r


def wander_azimuth_angle(lat_deg: np.ndarray, lon_deg: np.ndarray, alpha0: float) -> np.ndarray:
    """Wander angle (rad) along a track: ``alpha0`` at the first point, then
    d(alpha) = -sin(lat) d(lon) (trapezoidal), wrapped to [-pi, pi)."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    if lat.size < 2:
        d = np.zeros_like(lat)
    else:
        step = -0.5 * (np.sin(lat[1:]) + np.sin(lat[:-1])) * np.diff(np.unwrap(lon))
        d = np.concatenate([[0.0], np.cumsum(step)])
    return (alpha0 + d + np.pi) % (2.0 * np.pi) - np.pi


def write_sbet(cols: dict[str, np.ndarray], path: Path) -> int:
    """Write ``cols`` (native INS columns) as an SBET at ``path``; returns the record count."""
    t = cols["time_sow_s"]
    roll = np.radians(cols["roll_deg"])
    pitch = np.radians(cols["pitch_deg"])
    heading = np.radians(cols["heading_deg"])
    v_ned = np.column_stack([cols["vel_north_m_s"], cols["vel_east_m_s"], cols["vel_down_m_s"]])
    wander = wander_azimuth_angle(
        cols["lat_deg"], cols["lon_deg"], np.radians(SYNTH_WANDER_ANGLE0_DEG)
    )
    vx, vy, vz = ned_to_wander(v_ned, wander)
    # Acceleration (gravity excluded) in the FRD body: R_nb^T a.
    R_nb = euler_to_matrix(roll, pitch, heading)  # ZYX: NED <- FRD with yaw = heading
    f_body = np.einsum("nji,nj->ni", R_nb, _gradient(v_ned, t))
    p, q, r = _body_rates(roll, pitch, heading, t)
    rec = np.zeros(t.size, dtype=SBET_DTYPE)
    rec["time"] = t
    rec["latitude"] = np.radians(cols["lat_deg"])
    rec["longitude"] = np.radians(cols["lon_deg"])
    rec["altitude"] = cols["alt_m"]
    rec["x_velocity"] = vx
    rec["y_velocity"] = vy
    rec["z_velocity"] = vz
    rec["roll"] = roll
    rec["pitch"] = pitch
    rec["platform_heading"] = np.mod(heading + wander, 2.0 * np.pi)
    rec["wander_angle"] = wander
    rec["x_body_accel"] = f_body[:, 0]
    rec["y_body_accel"] = f_body[:, 1]
    rec["z_body_accel"] = f_body[:, 2]
    rec["x_body_ang_rate"] = p
    rec["y_body_ang_rate"] = q
    rec["z_body_ang_rate"] = r
    with atomic_path(path) as tmp:
        rec.tofile(tmp)
    return int(t.size)


# (header name, unit, printf format, width) in POSPac's custom-output order.
POSPAC_LAYOUT = (
    ("TIME", "(sec)", "%.6f", 16),
    ("DISTANCE", "(m)", "%.3f", 11),
    ("EASTING", "(m)", "%.3f", 12),
    ("NORTHING", "(m)", "%.3f", 13),
    ("ELLIPSOID HEIGHT", "(m)", "%.9f", 17),
    ("LATITUDE", "(deg)", "%.12f", 18),
    ("LONGITUDE", "(deg)", "%.12f", 18),
    ("ELLIPSOID HEIGHT", "(m)", "%.9f", 17),
    ("ROLL", "(deg)", "%.10f", 15),
    ("PITCH", "(deg)", "%.10f", 15),
    ("HEADING", "(deg)", "%.10f", 16),
    ("EAST VELOCITY", "(m/s)", "%.4f", 14),
    ("NORTH VELOCITY", "(m/s)", "%.4f", 15),
    ("UP VELOCITY", "(m/s)", "%.4f", 12),
    ("EAST SD", "(m)", "%.3f", 8),
    ("NORTH SD", "(m)", "%.3f", 9),
    ("HEIGHT SD", "(m)", "%.3f", 10),
    ("ROLL SD", "(arcmin)", "%.3f", 9),
    ("PITCH SD", "(arcmin)", "%.3f", 9),
    ("HEADING SD", "(arcmin)", "%.3f", 11),
)
# Nominal POS LV 220 post-processed accuracies (m, m, m, arcmin, arcmin, arcmin).
NOMINAL_SD = (0.020, 0.020, 0.050, 0.3, 0.3, 1.2)


def _utm(lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    zone = int(np.floor((lon_deg[0] + 180.0) / 6.0)) % 60 + 1
    north = lat_deg[0] >= 0.0
    epsg = (32600 if north else 32700) + zone
    tr = Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)
    e, n = tr.transform(lon_deg, lat_deg)
    west = -180 + 6 * (zone - 1)

    def lon_txt(x: int) -> str:
        return f"{abs(x)}{'W' if x < 0 else 'E'}"

    name = f"UTM {'North' if north else 'South'} {zone} ({lon_txt(west)} to {lon_txt(west + 6)})"
    return np.asarray(e, dtype=np.float64), np.asarray(n, dtype=np.float64), name


def write_pospac(cols: dict[str, np.ndarray], path: Path, source_name: str = "sbet.out") -> int:
    """Write ``cols`` (native INS columns) as a POSPac ASCII export at ``path``."""
    t = cols["time_sow_s"]
    lat, lon, h = cols["lat_deg"], cols["lon_deg"], cols["alt_m"]
    e, n, grid = _utm(lat, lon)
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(e), np.diff(n)))])
    ones = np.ones_like(t)
    table = np.column_stack(
        [
            t,
            dist,
            e,
            n,
            h,
            lat,
            lon,
            h,
            cols["roll_deg"],
            cols["pitch_deg"],
            np.mod(cols["heading_deg"], 360.0),
            cols["vel_east_m_s"],
            cols["vel_north_m_s"],
            -cols["vel_down_m_s"],
            *(sd * ones for sd in NOMINAL_SD),
        ]
    )
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    title = [
        "Project:     aamr synthetic",
        "Program:     POSPac MMS (aamr synth export)",
        "Profile:     Default",
        f"Source:      Smoothed Best Estimate of Trajectory ({source_name})",
        "",
        "Export Options:",
        "Datum:             WGS84",
        "Ellipsoid:         WGS 84",
        f"Map Projection:    {grid}",
        "Output Time:       GPS Seconds of Week",
        "Heading:           True",
        "Lever Arm Offsets: 0.000 0.000 0.000 (m, IMU reference point)",
        f"Sampling Interval: {dt:.3f} sec",
        "",
    ]
    widths = [w for *_, w in POSPAC_LAYOUT]
    header = ",".join(f"{name:>{w}}" for (name, *_), w in zip(POSPAC_LAYOUT, widths, strict=True))
    units = ",".join(f"{u:>{w}}" for (_, u, *_), w in zip(POSPAC_LAYOUT, widths, strict=True))
    fmt = " ".join(f"%{w}{f[1:]}" for (_, _, f, w) in POSPAC_LAYOUT)
    with atomic_path(path) as tmp:
        with tmp.open("w", newline="\n") as fh:
            fh.write("\n".join(title) + "\n")
            fh.write(header + "\n" + units + "\n")
            np.savetxt(fh, table, fmt=fmt)
    return int(t.size)


def write_applanix_sources(native_dir: Path, out_dir: Path, fmt: str) -> dict:
    """Rewrite ``native_dir/ins.csv`` as ``out_dir/sbet.out`` (fmt "sbet") or
    ``out_dir/pospac.txt`` (fmt "pospac"); ``out_dir`` must exist.

    Returns the dataset.toml table that replaces the native [ins] one, e.g.
    ``{"ins": {"format": "sbet", "path": "sbet.out", "time_base": "gps_sow",
    "position": "geodetic", "attitude": "ned_frd"}}``.
    """
    if fmt not in FORMATS:
        raise ConfigError(f"INS format {fmt!r}: expected one of {', '.join(FORMATS)}")
    native_dir, out_dir = Path(native_dir), Path(out_dir)
    if not out_dir.is_dir():
        raise DataError(f"{out_dir}: output folder does not exist")
    src = native_dir / "ins.csv"
    if not src.is_file():
        raise DataError(f"{src}: native INS log not found")
    cols = read_native_columns(src)
    name = FORMATS[fmt]
    if fmt == "sbet":
        write_sbet(cols, out_dir / name)
    else:
        write_pospac(cols, out_dir / name)
    return {
        "ins": {
            "format": fmt,
            "path": name,
            "time_base": "gps_sow",
            "position": "geodetic",
            "attitude": "ned_frd",
        }
    }
