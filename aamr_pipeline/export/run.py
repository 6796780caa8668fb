"""`aamr export`: RUN/ingest, model, simulate -> RUN/export/ (or another folder), the
results in a projected CRS for terrain and GIS tools:

- cloud.laz: every registered return, LAS 1.4 point format 6 (GPS time, intensity,
  scan angle, ASPRS class; extra bytes scan, beam, height_above_ground), the 3D CRS as
  WKT1;
- dem.tif: the ground grid as a Cloud-Optimised GeoTIFF (height, returns per cell);
- terrain_simplified.ply (+ .json): the simplified mesh in the projected frame, less
  an offset written in its header and sidecar;
- run.gpkg: layers trajectory, trajectory_vertices, planes, table1.

Coordinates go ENU -> geodetic (WGS 84) -> projected through pyproj
(geodesy.ProjectedFrame); every file declares a 3D CRS: the projected CRS's 3D form,
heights WGS 84 ellipsoidal heights, or a compound CRS named with --crs, heights
transformed into its vertical datum (refused where PROJ's data lacks the grid). Times
are GPS time as in the LAZ (files.las_gps_time). The folder is built
under a temporary name and renamed when complete, manifest last.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..config import AamrConfig, ExportConfig, to_plain
from ..errors import ConfigError, DataError
from ..geodesy import EnuOrigin, ProjectedFrame, projected_crs
from ..io import foreign_entry
from ..results import ExportResult
from ..rundir import MANIFEST, STAGES, RunDir, load_strict_json, stage_config
from . import files
from .classify import CLASS_NAMES, classify
from .geotiff import write_dem_cog
from .gpkg import write_geopackage
from .laz import write_laz


def export_config(cfg: AamrConfig, crs_spec: str) -> dict:
    """What the export records as its config (and its fingerprint covers)."""
    return stage_config("export", to_plain(cfg), crs=crs_spec)


def export_crs(run: RunDir, spec: str, max_scale_error: float | None = None):
    """The ENU origin of the run and the projected CRS named by ``spec``, made for the
    run's site: a named CRS whose area of use does not contain the ENU origin is
    refused, and so is any CRS whose lengths at the origin are off by more than
    ``max_scale_error`` (the point scale factor less 1; ``[export] max_scale_error``)."""
    from ..geodesy import crs_area_problem, horizontal_crs, scale_error

    if not spec.strip():
        raise ConfigError(
            "--crs / [export] crs: empty; name auto or EPSG:NNNN (or leave --crs out "
            "for the robot config's)"
        )
    o = run.verified("ingest")["enu_origin"]
    origin = EnuOrigin(float(o["lat_deg"]), float(o["lon_deg"]), float(o["h_m"]))
    try:
        crs = projected_crs(origin, spec)
    except ValueError as exc:
        raise ConfigError(f"--crs / [export] crs: {exc}") from None
    name = f"{spec!r} ({crs.name})"
    # "auto" is the UTM grid's own zone, its exceptions (32V, 31X-37X) included, wider
    # than EPSG's area of use of the zone's CRS.
    why = None if spec == "auto" else crs_area_problem(crs, origin.lat_deg, origin.lon_deg)
    if why:
        raise ConfigError(f"--crs / [export] crs: {name}: {why}; name a CRS made for the site")
    limit = ExportConfig().max_scale_error if max_scale_error is None else max_scale_error
    err = scale_error(horizontal_crs(crs), origin.lat_deg, origin.lon_deg)
    if not abs(err) <= limit:
        raise ConfigError(
            f"--crs / [export] crs: {name}: its scale factor at the run's site "
            f"({origin.lat_deg:.5f}, {origin.lon_deg:.5f}) is {1 + err:.6g}: lengths in its "
            f"grid are {err * 1e6:+.0f} ppm ({err:+.2%}) off, beyond [export] "
            f"max_scale_error = {limit:g} ({limit * 1e6:.0f} ppm); name a CRS made for the site"
        )
    return origin, crs


def export_frame(origin: EnuOrigin, crs, spec: str) -> ProjectedFrame:
    """The conversion of the run's ENU coordinates into ``crs`` (z in its vertical
    datum for a compound CRS); a DataError naming --crs and the grid PROJ's data lacks
    where the heights cannot be transformed into that datum here."""
    from pyproj.exceptions import CRSError

    try:
        frame = ProjectedFrame(origin, crs)
    except ValueError as err:
        raise DataError(f"--crs / [export] crs: {spec!r} ({crs.name}): {err}") from None
    try:  # what the LAZ and the GeoTIFF declare, made before any file is written
        frame.wkt1(), frame.geotiff_wkt()
    except CRSError as err:
        raise DataError(
            f"--crs / [export] crs: {spec!r} ({crs.name}): not expressible as WKT1, which "
            f"LAS 1.4 requires ({err})"
        ) from None
    return frame


def _stage_folder(folder: Path) -> str | None:
    """The stage whose folder ``folder`` is, by its manifest.json; None if it is none."""
    man = folder / MANIFEST
    try:
        if not man.is_file():
            return None
        stage = json.loads(man.read_text(encoding="utf-8")).get("stage")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        return None
    return stage if stage in STAGES else None


def _export_files(folder: Path) -> list[str] | None:
    """The files an export folder's manifest lists (its outputs and itself); None when
    ``folder`` holds no export manifest."""
    if _stage_folder(folder) != "export":
        return None
    try:
        outputs = load_strict_json(folder / MANIFEST, "export").get("outputs")
    except DataError:
        return None
    if not isinstance(outputs, dict):
        return None
    return [*(n for n in outputs if n in STAGES["export"].outputs), MANIFEST]


def check_destination(run: RunDir, to: Path) -> None:
    """An export elsewhere goes outside every stage folder (this run's and any other
    run's) and replaces only an empty folder or an earlier export whose manifest lists
    every file in it; a DataError naming ``to`` and the problem otherwise."""
    to = Path(to)
    where = to.resolve()
    if where == run.root.resolve():
        raise DataError(
            f"{to}: the run directory itself, not an export folder; choose another --to "
            "(without one, the export goes to RUN/export)"
        )
    folders = [(s, run.folder(s)) for s in STAGES]  # the replay's among them
    for name, folder in ((n, f.resolve()) for n, f in folders):
        if where == folder and name != "export":
            raise DataError(f"{to}: the run's {name} folder, not an export; choose another --to")
        if folder in where.parents:
            raise DataError(
                f"{to}: inside the run's {name} folder (a rerun replaces it whole); "
                "choose a --to outside the stage folders"
            )
    for parent in where.parents:
        stage = _stage_folder(parent)
        if stage is not None:
            raise DataError(
                f"{to}: inside {parent}, the {stage} folder of a run directory (a rerun "
                "replaces it whole); choose a --to outside the stage folders"
            )
    if to.is_symlink():
        raise DataError(f"{to}: a symbolic link stands where the export folder goes (not replaced)")
    if to.exists() and not to.is_dir():
        raise DataError(f"{to}: a file stands where the export folder goes (not replaced)")
    if not to.is_dir() or not any(to.iterdir()):
        return
    stage = _stage_folder(to)
    if stage is not None and stage != "export":
        raise DataError(
            f"{to}: the {stage} folder of a run directory, not an export; choose another --to"
        )
    files = _export_files(to)
    if files is None:
        raise DataError(
            f"{to}: a folder that holds other files (not an earlier export); "
            "choose an empty or new --to"
        )
    extra = foreign_entry(to, files)
    if extra is not None:
        raise DataError(
            f"{to}: holds {extra}, which aamr export did not write, so it is not replaced; "
            "move that away or choose another --to"
        )


def run_export(
    run_dir: Path | str, cfg: AamrConfig, to: Path | str | None = None, crs: str | None = None
) -> ExportResult:
    """Export the checked results of ``run_dir``; returns the manifest."""
    run = RunDir(run_dir)
    with run.lock():
        spec = cfg.export.crs if crs is None else crs
        return ExportResult.of(_export(run, cfg, None if to is None else Path(to), spec))


def _export(run: RunDir, cfg: AamrConfig, to: Path | None, spec: str) -> dict:
    from ..model.core import read_cloud

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    inputs = run.input_records("export")
    origin, crs = export_crs(run, spec, cfg.export.max_scale_error)
    frame = export_frame(origin, crs, spec)
    if to is not None:
        check_destination(run, to)
    ingest, traj, planes, table1, (verts, tris) = _read_results(run)
    timings["read_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    cloud = read_cloud(run)
    classes = classify(cloud, cfg)
    timings["classify_s"] = time.perf_counter() - t1
    pts = _points(run, cloud)
    del cloud
    time_base = ingest.get("time_base", {})
    replaces = None if to is None else (lambda path: check_destination(run, path))
    with run.writer("export", to=to, replaces=replaces) as out:
        t1 = time.perf_counter()
        laz = write_laz(
            out.path("cloud.laz"),
            frame,
            pts,
            classes.code,
            classes.above_ground_m,
            cfg.export.scale_m,
            time_base,
        )
        timings["laz_s"] = time.perf_counter() - t1
        del pts  # the cloud is written: its memory goes before the grids are read
        dem = _write_grid_and_mesh(out, run, frame, verts, tris, laz["offsets"], timings)
        t1 = time.perf_counter()
        stamp = files.log_start_utc(float(traj.t.iloc[0]), time_base)
        layers = write_geopackage(
            out.path("run.gpkg"), frame, traj, planes, table1, stamp, time_base
        )
        timings["gpkg_s"] = time.perf_counter() - t1
        sizes = {
            n: out.path(n).stat().st_size
            for n in ("cloud.laz", "dem.tif", "terrain_simplified.ply", "run.gpkg")
        }
        timings["export_s"] = time.perf_counter() - t0
        return out.finish(
            inputs,
            export_config(cfg, spec),
            _counts(classes, dem, layers),
            timings,
            crs=_crs_record(crs, frame),
            enu_origin=origin.as_dict(),
            class_names={str(k): v for k, v in CLASS_NAMES.items()},
            laz=laz,
            dem=dem,
            bytes=sizes,
        )


def _points(run: RunDir, cloud) -> dict:
    """The LAZ's arrays of every return: the cloud's t, x, y, z, scan and the ingest's
    intensity, bearing and beam."""
    more = run.read_table("ingest/points.parquet", columns=["intensity", "bearing", "beam"])
    pts = {k: getattr(cloud, k) for k in ("t", "x", "y", "z", "scan")}
    pts |= {k: more[k].to_numpy() for k in more.columns}
    return pts


def _counts(classes, dem: dict, layers: dict) -> dict:
    """The manifest's counts: the returns and their classes, the GeoTIFF's pixels with
    ground and the GeoPackage's rows."""
    code = classes.code
    return {
        "points": int(code.size),
        "classes": {str(k): int(np.count_nonzero(code == k)) for k in CLASS_NAMES},
        "class_grids": classes.grids,
        "dem_valid_pixels": dem["valid_pixels"],
        **layers,
    }


def _read_results(run: RunDir):
    """What the export reads besides the cloud, every input checked before the first
    file is written: the ingest's manifest, the trajectory, the planes, Table 1's rows
    and the simplified mesh (vertices, triangles)."""
    from ..report.recording import read_ply_mesh

    ingest = run.verified("ingest")
    table1 = run.read_json("simulate/summary.json")["controllers"]
    traj = run.read_table("ingest/trajectory.parquet")
    planes = run.read_table("model/planes.parquet")
    run.verified("model")  # every input checked before the first file is written
    mesh = read_ply_mesh(run.file("model/terrain_simplified.ply"))
    return ingest, traj, planes, table1, mesh


def _write_grid_and_mesh(out, run: RunDir, frame, verts, tris, offsets, timings: dict) -> dict:
    """dem.tif (from the model's grids, through a scratch GeoTIFF) and the simplified
    mesh less the LAZ's ``offsets``; returns the GeoTIFF's record."""
    t1 = time.perf_counter()
    dem = write_dem_cog(out.path("dem.tif"), frame, run.read_dem(), out.folder / ".dem-scratch.tif")
    (out.folder / ".dem-scratch.tif").unlink(missing_ok=True)
    timings["dem_s"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    files.write_mesh(
        out.path("terrain_simplified.ply"),
        out.path("terrain_simplified.json"),
        frame,
        verts,
        tris,
        offsets,
    )
    timings["mesh_s"] = time.perf_counter() - t1
    return dem


def _crs_record(crs, frame: ProjectedFrame) -> dict:
    """The manifest's record of the export's CRS."""
    return {
        "name": crs.name,
        "epsg": frame.horizontal.to_epsg(),
        "vertical_epsg": None if frame.ellipsoidal else crs.sub_crs_list[1].to_epsg(),
        "wkt": frame.crs3d.to_wkt(),
        "wkt1": frame.wkt1(),
        "vertical": frame.vertical,
    }
