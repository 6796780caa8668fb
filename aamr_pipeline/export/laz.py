"""The export's cloud as LAZ (laspy, lazrs): LAS 1.4 point format 6 in the projected
CRS, its 3D CRS as WKT1."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataError
from ..geodesy import ProjectedFrame
from .files import las_gps_time

CHUNK = 1 << 20  # returns converted and written at a time (bounds memory)


def write_laz(
    path: Path, frame: ProjectedFrame, pts: dict, code, above, scale_m: float, time_base
) -> dict:
    """The returns as LAS 1.4 point format 6, LAZ-compressed: projected coordinates at
    ``scale_m`` (offset at the cloud's first return, on a 1 km lattice), GPS time,
    intensity, scan angle (the beam's bearing), ASPRS class, and extra bytes for the
    pipeline's scan and beam numbers and the height above ground. ``pts``: arrays t, x,
    y, z, intensity, bearing, scan, beam. Returns the header's offsets and the
    coordinate range."""
    import laspy

    e0, n0, h0 = (float(v[0]) for v in frame.from_enu(*(pts[c][:1] for c in "xyz")))
    offsets = np.array([np.floor(e0 / 1e3) * 1e3, np.floor(n0 / 1e3) * 1e3, np.floor(h0)])
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.add_extra_dims(
        [
            laspy.ExtraBytesParams("scan", "int32", "the pipeline's scan number"),
            laspy.ExtraBytesParams("beam", "int16", "the beam's number in its scan"),
            laspy.ExtraBytesParams("height_above_ground", "float32", "m; NaN: no ground"),
        ]
    )
    header.scales = np.full(3, scale_m)
    header.offsets = offsets
    # The 3D CRS as WKT1 in the OGC WKT record (LAS 1.4 R15; laspy's add_crs writes WKT2),
    # the global encoding's WKT bit set (required for point formats 6-10).
    header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(frame.wkt1()))
    header.global_encoding.wkt = True
    _, gps_type = las_gps_time(pts["t"][:1], time_base)
    header.global_encoding.gps_time_type = laspy.header.GpsTimeType(gps_type)
    header.generating_software = "aamr-pipeline"
    reach = (2**31 - 1) * scale_m
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    with laspy.open(path, mode="w", header=header, do_compress=True) as out:
        for a in range(0, len(pts["t"]), CHUNK):
            part = {k: v[a : a + CHUNK] for k, v in pts.items()}
            e, n, h = frame.from_enu(part["x"], part["y"], part["z"])
            xyz = np.column_stack([e, n, h])
            lo, hi = np.minimum(lo, xyz.min(axis=0)), np.maximum(hi, xyz.max(axis=0))
            far = float(np.abs(xyz - offsets).max())
            if far > reach:
                raise DataError(
                    f"{path}: the cloud reaches {far:.0f} m from its offset, beyond the "
                    f"{reach:.4g} m that LAS's 32-bit coordinates hold at [export] scale_m = "
                    f"{scale_m:g} m"
                )
            size = len(part["t"])
            rec = laspy.ScaleAwarePointRecord.zeros(size, header=header)
            rec.x, rec.y, rec.z = e, n, h
            rec.gps_time = las_gps_time(part["t"], time_base)[0]
            rec.intensity = np.clip(np.rint(part["intensity"]), 0, 65535).astype(np.uint16)
            deg = np.degrees(part["bearing"].astype(float))
            rec.scan_angle = np.clip(np.rint(deg / 0.006), -30000, 30000).astype(np.int16)
            rec.classification = code[a : a + CHUNK]
            rec.return_number = np.ones(size, dtype=np.uint8)
            rec.number_of_returns = np.ones(size, dtype=np.uint8)
            rec.scan = part["scan"]
            rec.beam = part["beam"]
            rec.height_above_ground = above[a : a + CHUNK].astype(np.float32)
            out.write_points(rec)
    return {"offsets": offsets.tolist(), "min": lo.tolist(), "max": hi.tolist()}
