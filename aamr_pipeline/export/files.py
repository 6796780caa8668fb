"""The export's files: the GPS times the LAZ and the GeoPackage share, and the
simplified mesh as PLY with its offset. The cloud as LAZ (export.laz), the ground grid as
a Cloud-Optimised GeoTIFF (export.geotiff) and the trajectory, planes and Table 1 as
GeoPackage layers (export.gpkg) are each written with their own library. Every
coordinate goes ENU -> geodetic -> projected (geodesy.ProjectedFrame)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..geodesy import ProjectedFrame
from ..timebase import GPS_EPOCH_UNIX_S, SECONDS_PER_WEEK, gps_sow_to_unix, unix_to_gps_sow


def las_gps_time(t: np.ndarray, time_base: dict) -> tuple[np.ndarray, int]:
    """LAS GPS times of the pipeline's times (in the ingest's INS time base,
    ``time_base``) and the header's GPS time type: adjusted standard GPS time (GPS
    seconds since the GPS epoch - 1e9, type 1) for UNIX times (less the leap seconds)
    and GPS seconds of a known week, else GPS seconds of the week (type 0)."""
    base, week = time_base.get("ins"), time_base.get("gps_week")
    if base == "unix":
        leap = float(time_base.get("leap_seconds_s") or 0.0)
        return unix_to_gps_sow(t, 0, leap) - 1e9, 1
    if week is not None:
        return np.asarray(t, dtype=float) + int(week) * SECONDS_PER_WEEK - 1e9, 1
    return np.asarray(t, dtype=float), 0


# What each LAS GPS time type counts, for the GeoPackage's time fields (same values).
GPS_TIME_FIELDS = {
    1: ("gps_time", "adjusted standard GPS time: s since 1980-01-06 00:00 (GPS) less 1e9"),
    0: ("gps_sow", "GPS seconds of the week (the GPS week unknown: the dataset states none)"),
}


def write_mesh(path: Path, sidecar: Path, frame: ProjectedFrame, verts, tris, offsets) -> None:
    """The simplified mesh in the projected CRS, as vertices less ``offsets`` (double
    precision; viewers in float32 keep 0.1 mm at a few km from the offset), the offset
    and CRS in PLY comments and in a JSON sidecar."""
    from ..io import write_json, write_ply_meshes

    e, n, h = frame.from_enu(verts[:, 0], verts[:, 1], verts[:, 2])
    local = np.column_stack([e, n, h]) - np.asarray(offsets)
    epsg = frame.horizontal.to_epsg()
    comments = [
        f"crs {('EPSG:' + str(epsg)) if epsg else frame.horizontal.name}",
        "offset {:.4f} {:.4f} {:.4f}".format(*offsets),
        f"vertices are projected coordinates less the offset; z is the {frame.vertical}",
    ]
    write_ply_meshes(path, [(local, tris)], comments=comments)
    write_json(
        sidecar,
        {
            "crs_wkt": frame.crs3d.to_wkt(),
            "crs": comments[0][4:],
            "offset": list(map(float, offsets)),
            "vertical": frame.vertical,
            "vertices": int(len(verts)),
            "triangles": int(len(tris)),
        },
    )


def log_start_utc(t0: float, time_base: dict) -> str:
    """The log's first time as an ISO 8601 UTC stamp (GPS seconds of a known week, or
    UNIX time); the GPS epoch where the week is unknown."""
    import datetime as dt

    base, week = time_base.get("ins"), time_base.get("gps_week")
    if base == "unix":
        unix = t0
    elif week is not None:
        leap = float(time_base.get("leap_seconds_s") or 0.0)
        unix = float(gps_sow_to_unix(t0, int(week), leap))
    else:
        unix = GPS_EPOCH_UNIX_S
    when = dt.datetime.fromtimestamp(round(unix, 3), tz=dt.UTC)
    return when.strftime("%Y-%m-%dT%H:%M:%S.") + f"{when.microsecond // 1000:03d}Z"
