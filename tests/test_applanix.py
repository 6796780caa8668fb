"""Applanix SBET and POSPac ASCII: writers (synth) against readers (ingest)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from aamr_pipeline.errors import DataError
from aamr_pipeline.frames import wrap_angle
from aamr_pipeline.ingest.readers.applanix import (
    SBET_DTYPE,
    SBET_RECORD_BYTES,
    read_pospac,
    read_sbet,
    sbet_velocity_ned,
)
from aamr_pipeline.synth.formats.applanix import write_applanix_sources


@pytest.fixture(scope="session")
def native(small_native) -> Path:
    return small_native


@pytest.fixture(scope="session")
def crossing_north(native, tmp_path_factory) -> Path:
    """The native log with headings sweeping 359.5 -> 0.5 deg (through north)."""
    out = tmp_path_factory.mktemp("applanix") / "north"
    out.mkdir()
    df = pd.read_csv(native / "ins.csv")
    df["heading_deg"] = np.mod(359.5 + np.linspace(0.0, 1.0, len(df)), 360.0)
    df.to_csv(out / "ins.csv", index=False, float_format="%.12f")
    return out


@pytest.fixture(scope="session")
def pospac_file(native, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("applanix") / "pospac"
    out.mkdir()
    write_applanix_sources(native, out, "pospac")
    return out / "pospac.txt"


@pytest.fixture(scope="session")
def sbet_file(native, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("applanix") / "sbet"
    out.mkdir()
    write_applanix_sources(native, out, "sbet")
    return out / "sbet.out"


def assert_matches_native(rec, native_dir: Path) -> None:
    df = pd.read_csv(native_dir / "ins.csv")
    assert rec.kind == "geodetic_ned"
    assert len(rec) == len(df)
    for a in (rec.t, rec.lat_deg, rec.lon_deg, rec.h_m, rec.roll, rec.pitch, rec.heading):
        assert a.dtype == np.float64
    np.testing.assert_allclose(rec.t, df["time_sow_s"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(rec.lat_deg, df["lat_deg"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.lon_deg, df["lon_deg"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.h_m, df["alt_m"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(rec.roll, np.radians(df["roll_deg"]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.pitch, np.radians(df["pitch_deg"]), rtol=0, atol=1e-9)
    d_heading = wrap_angle(rec.heading - np.radians(df["heading_deg"].to_numpy()))
    np.testing.assert_allclose(d_heading, 0.0, rtol=0, atol=1e-9)
    assert np.all((rec.heading >= 0.0) & (rec.heading < 2 * np.pi))


def _split_pospac(path: Path):
    """(title lines, header names, units, data rows as token lists) of a POSPac export."""
    lines = path.read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line.lstrip().startswith("TIME,"))
    names = [s.strip() for s in lines[i].split(",")]
    units = [s.strip() for s in lines[i + 1].split(",")]
    rows = [line.split() for line in lines[i + 2 :] if line.strip()]
    return lines[:i], names, units, rows


def _join_pospac(path: Path, title, names, units, rows) -> None:
    body = [", ".join(names), ", ".join(units), *("  ".join(r) for r in rows)]
    path.write_text("\n".join([*title, *body]) + "\n")


# ------------------------------------------------------------------------- round trips
def test_write_returns_ins_table(native, tmp_path):
    from aamr_pipeline.ingest.dataset import InsSource

    for fmt, name in (("sbet", "sbet.out"), ("pospac", "pospac.txt")):
        table = write_applanix_sources(native, tmp_path, fmt)
        assert table == {
            "ins": {
                "format": fmt,
                "path": name,
                "time_base": "gps_sow",
                "position": "geodetic",
                "attitude": "ned_frd",
            }
        }
        InsSource(**table["ins"])  # dataset.toml accepts it
        assert (tmp_path / name).is_file()


def test_sbet_layout(sbet_file, native):
    n = len(pd.read_csv(native / "ins.csv"))
    assert SBET_RECORD_BYTES == 136
    assert sbet_file.stat().st_size == n * 136
    rec = np.fromfile(sbet_file, dtype="<f8").reshape(n, 17)
    assert np.all(np.isfinite(rec))
    # A wander-azimuth wander angle: 25 deg at the start, then d(alpha) = -sin(lat) d(lon).
    assert rec[0, 10] == pytest.approx(np.radians(25.0), abs=1e-12)
    d_alpha = -np.sin(rec[0, 1]) * (rec[-1, 2] - rec[0, 2])
    assert d_alpha != 0.0
    assert rec[-1, 10] - rec[0, 10] == pytest.approx(d_alpha, rel=1e-3)
    # Gravity-free body accelerations, as in a real SBET: about 0 at constant speed.
    assert np.allclose(rec[:, 11:14], 0.0, atol=0.05)


def test_sbet_round_trip(sbet_file, native):
    assert_matches_native(read_sbet(sbet_file), native)


def test_pospac_round_trip(pospac_file, native):
    assert_matches_native(read_pospac(pospac_file), native)


@pytest.mark.parametrize("fmt", ["sbet", "pospac"])
def test_heading_through_north(crossing_north, tmp_path, fmt):
    table = write_applanix_sources(crossing_north, tmp_path, fmt)
    reader = read_sbet if fmt == "sbet" else read_pospac
    rec = reader(tmp_path / table["ins"]["path"])
    assert_matches_native(rec, crossing_north)
    assert rec.heading.max() > np.radians(359.0) and rec.heading.min() < np.radians(1.0)


def test_sbet_wander_angle(sbet_file, native, tmp_path):
    rec = np.fromfile(sbet_file, dtype=SBET_DTYPE)
    wander = np.linspace(-0.4, 2.9, rec.size)
    true_heading = rec["platform_heading"] - rec["wander_angle"]
    rec["wander_angle"] = wander
    rec["platform_heading"] = true_heading + wander
    path = tmp_path / "wander.out"
    rec.tofile(path)
    assert_matches_native(read_sbet(path), native)


# --------------------------------------------------------------- wander frame, by hand
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


def _radii(lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Meridian and prime-vertical radii of curvature (m) of WGS84."""
    w = 1.0 - WGS84_E2 * np.sin(lat) ** 2
    return WGS84_A * (1.0 - WGS84_E2) / w**1.5, WGS84_A / np.sqrt(w)


def _wander_axes(alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The wander frame's x, y, z unit vectors in NED (N, 3) each: x at azimuth -alpha,
    y at azimuth -alpha - 90 deg (to the left of x), z up."""

    def level(azimuth):
        return np.column_stack([np.cos(azimuth), np.sin(azimuth), np.zeros_like(azimuth)])

    up = np.tile([0.0, 0.0, -1.0], (alpha.size, 1))
    return level(-alpha), level(-alpha - np.pi / 2), up


def test_sbet_wander_frame_by_hand(tmp_path):
    """A vehicle driving north-east at 5 m/s (course 45 deg), crabbed to a heading of
    52 deg, climbing at 0.2 m/s, with a wander angle turning from 40 to 70 deg: records
    built from the motion alone, read back as true heading and NED velocity."""
    n, dt, speed = 200, 0.005, 5.0
    t = 300000.0 + dt * np.arange(n)
    v_ned = np.tile([speed * np.cos(np.pi / 4), speed * np.sin(np.pi / 4), -0.2], (n, 1))
    lat0, lon0, h0 = np.radians(47.5), np.radians(8.25), 420.0
    M, N = _radii(np.array(lat0))
    lat = lat0 + v_ned[:, 0] * (t - t[0]) / (M + h0)
    lon = lon0 + v_ned[:, 1] * (t - t[0]) / ((N + h0) * np.cos(lat0))
    alpha = np.radians(np.linspace(40.0, 70.0, n))
    heading = np.radians(52.0)
    ax, ay, az = _wander_axes(alpha)
    rec = np.zeros(n, dtype=SBET_DTYPE)
    rec["time"], rec["latitude"], rec["longitude"] = t, lat, lon
    rec["altitude"] = h0 + 0.2 * (t - t[0])
    rec["x_velocity"] = np.sum(v_ned * ax, axis=1)  # projections on the wander axes
    rec["y_velocity"] = np.sum(v_ned * ay, axis=1)
    rec["z_velocity"] = np.sum(v_ned * az, axis=1)
    # Heading measured clockwise from the wander x axis, which is at azimuth -alpha.
    rec["platform_heading"] = heading - (-alpha)
    rec["wander_angle"] = alpha
    rec["roll"], rec["pitch"] = np.radians(1.5), np.radians(-2.0)
    path = tmp_path / "ne.out"
    rec.tofile(path)
    out = read_sbet(path)
    np.testing.assert_allclose(wrap_angle(out.heading - heading), 0.0, atol=1e-12)
    np.testing.assert_allclose(out.roll, np.radians(1.5), atol=1e-15)
    np.testing.assert_allclose(sbet_velocity_ned(path), v_ned, atol=1e-12)
    # The x velocity at alpha = 45 deg: 45 deg west of north, square to the track.
    k = np.argmin(np.abs(alpha - np.radians(45.0)))
    assert abs(rec["x_velocity"][k]) < 0.03 * speed
    assert rec["y_velocity"][k] < -0.99 * speed  # the track is 90 deg right of x


def test_synth_sbet_velocities_match_its_positions(sbet_file):
    """The synthetic SBET's x, y, z velocities are its own differenced positions seen
    in the wander frame of its wander angle (x north, y west, z up at alpha = 0), as a
    real SBET's are."""
    rec = np.fromfile(sbet_file, dtype=SBET_DTYPE)
    lat, lon, h, t = rec["latitude"], rec["longitude"], rec["altitude"], rec["time"]
    M, N = _radii(lat)
    k = 10  # differences over 0.2 s, compared at the middle of each
    mid = slice(k, -k)
    d_t = t[2 * k :] - t[: -2 * k]
    v_ned = np.column_stack(
        [
            (M + h)[mid] * (lat[2 * k :] - lat[: -2 * k]) / d_t,
            (N + h)[mid] * np.cos(lat[mid]) * (lon[2 * k :] - lon[: -2 * k]) / d_t,
            -(h[2 * k :] - h[: -2 * k]) / d_t,
        ]
    )
    assert np.hypot(v_ned[:, 0], v_ned[:, 1]).min() > 0.5  # it moves
    alpha = rec["wander_angle"][mid]
    assert np.all(np.abs(alpha) > np.radians(10.0))
    ax, ay, az = _wander_axes(alpha)
    for stored, axis in (("x_velocity", ax), ("y_velocity", ay), ("z_velocity", az)):
        np.testing.assert_allclose(rec[stored][mid], np.sum(v_ned * axis, axis=1), atol=2e-3)
    # and the heading the reader returns is that of the native log (true heading)
    true_heading = np.mod(rec["platform_heading"] - rec["wander_angle"], 2 * np.pi)
    np.testing.assert_allclose(read_sbet(sbet_file).heading, true_heading, atol=1e-12)


def test_pospac_columns_in_another_order(pospac_file, native, tmp_path):
    title, names, units, rows = _split_pospac(pospac_file)
    order = np.random.default_rng(1).permutation(len(names))
    assert not np.array_equal(order, np.arange(len(names)))
    rows = [[r[k] for k in order] for r in rows]
    path = tmp_path / "shuffled.txt"
    _join_pospac(path, title, [names[k] for k in order], [units[k] for k in order], rows)
    assert_matches_native(read_pospac(path), native)


def test_pospac_single_word_names_radians_no_title(pospac_file, native, tmp_path):
    _, names, units, rows = _split_pospac(pospac_file)
    keep = {
        "TIME": "GPS_TIME",
        "LATITUDE": "lat",
        "LONGITUDE": "lon",
        "ROLL": "Roll",
        "PITCH": "pitch",
        "HEADING": "HEADING",
    }
    idx = {n: names.index(n) for n in keep}
    h = names.index("ELLIPSOID HEIGHT")
    header = "  ".join([*keep.values(), "H-ELL"])
    out = [header, "  ".join(["[s]", "[deg]", "[deg]", "[rad]", "[rad]", "[rad]", "[m]"])]
    for r in rows:
        att = [repr(float(np.radians(float(r[idx[k]])))) for k in ("ROLL", "PITCH", "HEADING")]
        out.append(" ".join([r[idx["TIME"]], r[idx["LATITUDE"]], r[idx["LONGITUDE"]], *att, r[h]]))
    path = tmp_path / "plain.txt"
    path.write_text("\n".join(out) + "\n")
    assert_matches_native(read_pospac(path), native)


def _pospac_platform_heading(pospac_file, path, names_for, wander_deg=None):
    """The export with its HEADING turned into a platform heading (true + wander) under
    the name ``names_for[0]``, and a wander angle column named ``names_for[1]`` (none if
    ``wander_deg`` is None)."""
    title, names, units, rows = _split_pospac(pospac_file)
    i = names.index("HEADING")
    names = [*names[:i], names_for[0], *names[i + 1 :]]
    if wander_deg is not None:
        wander = np.linspace(wander_deg[0], wander_deg[1], len(rows))
        rows = [
            [*r[:i], f"{float(r[i]) + w:.10f}", *r[i + 1 :], f"{w:.10f}"]
            for r, w in zip(rows, wander, strict=True)
        ]
        names, units = [*names, names_for[1]], [*units, "(deg)"]
    _join_pospac(path, title, names, units, rows)
    return path


@pytest.mark.parametrize("names", [("PLATFORM HEADING", "WANDER ANGLE"), ("AZIMUTH", "WANDER")])
def test_pospac_platform_heading_and_wander(pospac_file, native, tmp_path, names):
    path = _pospac_platform_heading(pospac_file, tmp_path / "p.txt", names, (-30.0, 250.0))
    assert_matches_native(read_pospac(path), native)


def test_pospac_true_heading_ignores_wander(pospac_file, native, tmp_path):
    title, names, units, rows = _split_pospac(pospac_file)
    rows = [[*r, "17.0"] for r in rows]
    path = tmp_path / "w.txt"
    _join_pospac(path, title, [*names, "WANDER ANGLE"], [*units, "(deg)"], rows)
    assert_matches_native(read_pospac(path), native)


def test_pospac_platform_heading_without_wander_refused(pospac_file, tmp_path):
    path = _pospac_platform_heading(pospac_file, tmp_path / "p.txt", ("PLATFORM HEADING",))
    with pytest.raises(DataError, match="no wander angle"):
        read_pospac(path)


# ------------------------------------------------------------------------------ errors
def test_sbet_truncated(sbet_file, tmp_path):
    path = tmp_path / "truncated.out"
    data = sbet_file.read_bytes()
    path.write_bytes(data[:-10])
    with pytest.raises(DataError) as err:
        read_sbet(path)
    msg = str(err.value)
    assert str(path) in msg and "136-byte" in msg and str(len(data) - 10) in msg
    assert "\n" not in msg


def test_sbet_empty(tmp_path):
    path = tmp_path / "empty.out"
    path.write_bytes(b"")
    with pytest.raises(DataError, match="empty") as err:
        read_sbet(path)
    assert str(path) in str(err.value)


def test_sbet_wrong_endianness(sbet_file, tmp_path):
    path = tmp_path / "big.out"
    np.fromfile(sbet_file, dtype="<f8").astype(">f8").tofile(path)
    with pytest.raises(DataError, match="outside"):
        read_sbet(path)


def test_pospac_missing_latitude(pospac_file, tmp_path):
    title, names, units, rows = _split_pospac(pospac_file)
    k = names.index("LATITUDE")
    path = tmp_path / "nolat.txt"
    drop = [names[:k] + names[k + 1 :], units[:k] + units[k + 1 :]]
    _join_pospac(path, title, *drop, [r[:k] + r[k + 1 :] for r in rows])
    with pytest.raises(DataError) as err:
        read_pospac(path)
    msg = str(err.value)
    assert str(path) in msg and "LATITUDE" in msg and "\n" not in msg


def test_pospac_non_numeric_cell(pospac_file, tmp_path):
    lines = pospac_file.read_text().splitlines()
    first = next(k for k, line in enumerate(lines) if line.strip().startswith("(sec)")) + 1
    bad = first + 7  # 0-based index of the line to spoil
    toks = lines[bad].split()
    toks[5] = "40.63x"
    lines[bad] = "  ".join(toks)
    path = tmp_path / "bad.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError) as err:
        read_pospac(path)
    msg = str(err.value)
    assert str(path) in msg and f"line {bad + 1}" in msg and "40.63x" in msg


def test_pospac_short_row(pospac_file, tmp_path):
    lines = pospac_file.read_text().splitlines()
    lines[-3] = " ".join(lines[-3].split()[:-2])
    path = tmp_path / "short.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=f"line {len(lines) - 2}"):
        read_pospac(path)


def test_pospac_no_header(pospac_file, tmp_path):
    _, _, _, rows = _split_pospac(pospac_file)
    path = tmp_path / "noheader.txt"
    path.write_text("\n".join("  ".join(r) for r in rows[:10]) + "\n")
    with pytest.raises(DataError, match="no header") as err:
        read_pospac(path)
    assert str(path) in str(err.value)


def test_pospac_grid_heading_refused(pospac_file, tmp_path):
    path = tmp_path / "grid.txt"
    text = pospac_file.read_text().replace("Heading:           True", "Heading:           Grid")
    path.write_text(text)
    with pytest.raises(DataError, match="grid heading"):
        read_pospac(path)


def test_native_log_missing(tmp_path):
    (tmp_path / "out").mkdir()
    with pytest.raises(DataError, match="ins.csv"):
        write_applanix_sources(tmp_path, tmp_path / "out", "sbet")
