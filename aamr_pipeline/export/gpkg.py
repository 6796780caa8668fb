"""The export's trajectory, planes and Table 1 as the layers of one GeoPackage
(pyogrio, shapely's WKB), in the frame's 3D CRS."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..geodesy import ProjectedFrame
from .files import GPS_TIME_FIELDS, las_gps_time


def write_geopackage(
    path: Path,
    frame: ProjectedFrame,
    traj: pd.DataFrame,
    planes: pd.DataFrame,
    table1: dict,
    stamp: str,
    time_base: dict,
) -> dict:
    """The trajectory (a 3D line with its length along the path, and its vertices as
    points with their GPS time, l and attitude), the planes ϑ(l) (points at their
    reference positions and heights with l, GPS time, h, roll, pitch, valid, the GPS
    time they were observed at, SI units; an invalid plane has a NULL geometry and NULL
    h) and Table 1 (one row per controller, no geometry) as layers of one GeoPackage,
    in the frame's 3D CRS. Times are the LAZ's GPS times (:func:`las_gps_time`), in the
    fields :data:`GPS_TIME_FIELDS` names, which the layers' descriptions state. Its
    contents' dates are ``stamp`` (the log's start, not the clock's: the same run gives
    the same bytes)."""
    import pyogrio

    before = pyogrio.get_gdal_config_option("OGR_CURRENT_DATE")
    pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": stamp})
    try:
        out = _write_layers(path, frame, traj, planes, table1, time_base)
    finally:
        pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": before})
    _declare_wkt1(path, frame)
    return out


def _declare_wkt1(path: Path, frame: ProjectedFrame) -> None:
    """gpkg_spatial_ref_sys's WKT1 definition of the 3D CRS where GDAL left it
    "undefined" (it writes WKT1 for no 3D CRS, only definition_12_063's WKT2, which
    readers of GeoPackage 1.0/1.1 do not see): the WKT1 of the LAZ (a COMPD_CS with an
    ellipsoidal VERT_CS, OGC 01-009's vertical datum type 2002)."""
    import sqlite3

    con = sqlite3.connect(path)
    try:
        with con:
            con.execute(
                "UPDATE gpkg_spatial_ref_sys SET definition = ? WHERE definition = "
                "'undefined' AND srs_id IN (SELECT srs_id FROM gpkg_geometry_columns)",
                (frame.wkt1(),),
            )
    finally:
        con.close()


def _write_layers(path, frame, traj, planes, table1, time_base) -> dict:
    crs = frame.crs3d.to_wkt()

    def gps(t):
        return las_gps_time(np.asarray(t, dtype=float), time_base)[0]

    tname, tdesc = GPS_TIME_FIELDS[las_gps_time(np.zeros(1), time_base)[1]]
    heights = f"z: {frame.vertical}"
    _write_trajectory(path, frame, traj, crs, gps, f"{tname}: {tdesc}; {heights}", tname)
    _write_planes(path, frame, planes, crs, gps, tname, tdesc, heights)
    names = _write_table1(path, table1)
    return {"trajectory_vertices": len(traj), "planes": len(planes), "controllers": len(names)}


def _write_trajectory(path, frame, traj, crs: str, gps, about: str, tname: str) -> None:
    """The layers trajectory (one 3D line) and trajectory_vertices (its points); their
    times ``tname`` by ``gps``, ``about`` in their descriptions."""
    import pyogrio
    import shapely

    e, n, h = frame.from_enu(*(traj[c].to_numpy() for c in "xyz"))
    line = shapely.to_wkb(shapely.linestrings(np.column_stack([e, n, h])), output_dimension=3)
    pyogrio.raw.write(
        path,
        np.array([line], dtype=object),
        [
            # The path's length: the travelled distance l from its first pose to its last
            # (l is negative in the run-in, so its last value alone is not the length).
            np.array([float(traj.l.iloc[-1] - traj.l.iloc[0])]),
            gps(traj.t.to_numpy()[:1]),
            gps(traj.t.to_numpy()[-1:]),
        ],
        ["length_m", f"{tname}_start", f"{tname}_end"],
        layer="trajectory",
        driver="GPKG",
        geometry_type="LineString Z",
        crs=crs,
        layer_options={"DESCRIPTION": f"the vehicle's path; {about}"},
    )
    pts = shapely.to_wkb(shapely.points(np.column_stack([e, n, h])), output_dimension=3)
    cols = ["l", "roll", "pitch", "yaw"]
    pyogrio.raw.write(
        path,
        pts,
        [gps(traj.t), *(traj[c].to_numpy(dtype=float) for c in cols)],
        [tname, *cols],
        layer="trajectory_vertices",
        driver="GPKG",
        geometry_type="Point Z",
        crs=crs,
        append=True,
        layer_options={"DESCRIPTION": f"the INS's records; {about}"},
    )


def _write_planes(path, frame, planes, crs: str, gps, tname: str, tdesc: str, heights: str):
    """The layer planes: a point per valid plane, its fields and times (``tname``, what
    they count ``tdesc``; ``heights``: what z is)."""
    import pyogrio
    import shapely

    # A plane whose ground is unknown has no point (a NULL geometry, and a NULL h): no
    # height is made up for it.
    ok = planes.valid.to_numpy(dtype=bool) & np.isfinite(planes.h.to_numpy(dtype=float))
    ppts = np.full(len(planes), None, dtype=object)
    if ok.any():
        pe, pn, ph = frame.from_enu(
            planes.x.to_numpy()[ok], planes.y.to_numpy()[ok], planes.h.to_numpy()[ok]
        )
        ppts[ok] = shapely.to_wkb(shapely.points(np.column_stack([pe, pn, ph])), output_dimension=3)
    pcols = ["l", "t", "h", "roll", "pitch", "valid", "observed_at"]
    pdata = [planes[c].to_numpy(dtype=float) for c in pcols]
    pdata[pcols.index("valid")] = planes.valid.to_numpy(dtype=np.int32)
    for c in ("t", "observed_at"):  # NaN stays NaN (NULL), inf (never observed) inf
        pdata[pcols.index(c)] = gps(pdata[pcols.index(c)])
    pnames = [{"t": tname, "observed_at": f"observed_{tname}"}.get(c, c) for c in pcols]
    pyogrio.raw.write(
        path,
        ppts,
        pdata,
        pnames,
        layer="planes",
        driver="GPKG",
        geometry_type="Point Z",
        crs=crs,
        append=True,
        layer_options={
            "DESCRIPTION": f"the contact planes; {tname}, observed_{tname}: {tdesc}; "
            f"h: the ENU height of the reference point; {heights}"
        },
    )


def _write_table1(path, table1: dict) -> list:
    """The layer table1: a row per controller, its numeric metrics; the controllers."""
    import pyogrio

    names = list(table1)
    metrics = sorted({k for v in table1.values() for k, x in v.items() if _number(x)})
    data = [np.array(names, dtype=object)] + [
        np.array([_value(table1[c].get(m)) for c in names], dtype=float) for m in metrics
    ]
    pyogrio.raw.write(
        path,
        None,
        data,
        ["controller", *metrics],
        layer="table1",
        driver="GPKG",
        geometry_type=None,
        append=True,
    )
    return names


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _value(x) -> float:
    return float(x) if _number(x) else np.nan
