"""`aamr export`: every exported file read back with its own library (laspy, rasterio,
pyogrio) and checked against the run's files, an independent geodetic conversion and
the bundled sample's truth labels."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pandas as pd
import pytest
from conftest import BUNDLED, ROOT, aamr
from pyproj import CRS, Transformer

from aamr_pipeline.config import load_named
from aamr_pipeline.geodesy import EnuOrigin, projected_crs
from aamr_pipeline.rundir import load_dem

laspy = pytest.importorskip("laspy")
rasterio = pytest.importorskip("rasterio")
pyogrio = pytest.importorskip("pyogrio")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from aamr_pipeline.pipeline import run_pipeline

    run = tmp_path_factory.mktemp("export") / "run"
    run_pipeline(BUNDLED, run, load_named("aamr"), load_named("controllers"), export=True)
    return run


def _origin(run) -> EnuOrigin:
    o = json.loads((run / "ingest" / "manifest.json").read_text())["enu_origin"]
    return EnuOrigin(o["lat_deg"], o["lon_deg"], o["h_m"])


class Independent:
    """ENU <-> projected written out here, not with the code under test: the ENU axes
    at the origin as rows of a rotation in ECEF (by hand), ECEF <-> geodetic and
    geodetic -> UTM with pyproj's EPSG transformations."""

    def __init__(self, origin: EnuOrigin, epsg: int):
        self.to_ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
        self.to_geo = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
        self.to_proj = Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)
        self.x0 = np.array(self.to_ecef.transform(origin.lon_deg, origin.lat_deg, origin.h_m))
        la, lo = np.radians(origin.lat_deg), np.radians(origin.lon_deg)
        self.R = np.array(
            [
                [-np.sin(lo), np.cos(lo), 0.0],
                [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
                [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)],
            ]
        )

    def projected(self, x, y, z):
        ecef = self.x0[:, None] + self.R.T @ np.vstack([x, y, z])
        lon, lat, h = self.to_geo.transform(*ecef)
        e, n = self.to_proj.transform(lon, lat)
        return np.asarray(e), np.asarray(n), np.asarray(h)

    def enu(self, e, n, h):
        lon, lat = self.to_proj.transform(e, n, direction="INVERSE")
        ecef = np.array(self.to_ecef.transform(lon, lat, h))
        return self.R @ (ecef - self.x0[:, None])


def test_auto_is_the_utm_zone_of_the_origin_with_the_grids_exceptions():
    """auto is the UTM zone of the origin, with the Norway (32V) and Svalbard
    exceptions and the southern hemisphere's codes; the zone's own area of use (PROJ's
    database) holds the origin elsewhere; a named CRS must be projected and in metres."""
    from pyproj.aoi import AreaOfInterest
    from pyproj.database import query_utm_crs_info

    assert projected_crs(EnuOrigin(40.6359, -80.0684, 0)).to_epsg() == 32617
    assert projected_crs(EnuOrigin(60.0, 4.0, 0)).to_epsg() == 32632  # 31 by longitude
    assert projected_crs(EnuOrigin(78.0, 10.0, 0)).to_epsg() == 32633  # 32 by longitude
    assert projected_crs(EnuOrigin(-33.9, 18.4, 0)).to_epsg() == 32734
    assert projected_crs(EnuOrigin(10.0, 179.9, 0)).to_epsg() == 32660
    rng = np.random.default_rng(1)
    for lat, lon in zip(rng.uniform(-79, 55, 20), rng.uniform(-180, 180, 20), strict=True):
        aoi = AreaOfInterest(lon, lat, lon, lat)
        codes = {int(z.code) for z in query_utm_crs_info(datum_name="WGS 84", area_of_interest=aoi)}
        assert projected_crs(EnuOrigin(lat, lon, 0)).to_epsg() in codes
    assert projected_crs(EnuOrigin(0, 0, 0), "EPSG:3857").to_epsg() == 3857
    for bad in ("EPSG:4326", "EPSG:2272", "not a crs"):
        with pytest.raises(ValueError):
            projected_crs(EnuOrigin(40, -80, 0), bad)


def test_the_laz_holds_every_return_with_its_class_and_projected_position(exported):
    """Point count, order (scan, beam), GPS time, intensity and classes as the run and
    the export's manifest say; a known return's position against pyproj's conversion
    of its geodetic position (an independent ENU -> ECEF) to 1 mm; 0.1 mm scale."""
    pts = pd.read_parquet(exported / "ingest" / "points.parquet")
    man = json.loads((exported / "export" / "manifest.json").read_text())
    las = laspy.read(exported / "export" / "cloud.laz")
    assert las.header.point_count == len(pts)
    assert las.header.version.minor == 4 and las.header.point_format.id == 6
    assert np.allclose(las.header.scales, 1e-4)
    assert np.array_equal(np.asarray(las.scan), pts.scan.to_numpy())
    assert np.array_equal(np.asarray(las.beam), pts.beam.to_numpy())
    codes = np.asarray(las.classification)
    assert {str(k): int(np.count_nonzero(codes == k)) for k in range(1, 8)} == man["counts"][
        "classes"
    ]
    assert set(np.unique(codes)) <= {1, 2, 3, 4, 5, 6, 7}
    # GPS week 1650 (the sample's INS): adjusted standard GPS time.
    assert las.header.global_encoding.gps_time_type == 1
    assert np.allclose(np.asarray(las.gps_time), pts.t + 1650 * 604800 - 1e9, atol=1e-6)
    assert np.array_equal(np.asarray(las.intensity), np.rint(pts.intensity).astype(int))
    ind = Independent(_origin(exported), 32617)
    k = np.array([0, len(pts) // 3, len(pts) - 1])
    e, n, h = ind.projected(*(pts[c].to_numpy()[k] for c in "xyz"))
    got = np.column_stack([np.asarray(las.x)[k], np.asarray(las.y)[k], np.asarray(las.z)[k]])
    assert np.abs(got - np.column_stack([e, n, h])).max() < 1e-3


def test_ground_returns_lie_on_the_models_ground_and_classes_follow_their_heights(exported):
    """Against the model stage's own ground grid (dem.npz, ENU): the returns classed
    ground lie on it (99 % within 1.5 cm where it has ground), vegetation and
    obstacles above it, noise below; the classes' heights follow [export]'s bounds."""
    from aamr_pipeline.grid import HeightGrid

    pts = pd.read_parquet(exported / "ingest" / "points.parquet", columns=["x", "y", "z"])
    las = laspy.read(exported / "export" / "cloud.laz")
    code = np.asarray(las.classification)
    hag = np.asarray(las.height_above_ground, dtype=float)
    (t,) = load_dem(exported / "model" / "dem.npz")
    grid = HeightGrid(np.where(t["valid"], t["heights"], np.nan), *t["origin"], t["cell"])
    zg, ok = grid.sample(pts.x.to_numpy(), pts.y.to_numpy())
    r = pts.z.to_numpy() - zg
    g = ok & (code == 2)
    assert g.sum() > 0.5 * ok.sum()
    assert np.quantile(np.abs(r[g]), 0.99) < 0.015
    veg = ok & np.isin(code, [3, 4, 5, 6])
    assert np.median(r[veg]) > 0.03
    lo, hi = load_named("aamr").export.vegetation_heights_m
    assert (hag[code == 3] < lo).all() and (hag[code == 4] >= lo).all()
    assert (hag[code == 4] < hi).all() and (hag[code == 5] >= hi).all()
    assert np.isnan(hag[code == 1]).all() and np.isfinite(hag[code != 1]).all()


def test_ground_class_recall_and_precision_against_the_truth_labels(exported):
    """The sample's truth labels (its own generator's): ground recall and precision
    >= 0.95 each."""
    pts = pd.read_parquet(exported / "ingest" / "points.parquet", columns=["scan", "beam"])
    truth = pd.read_parquet(
        BUNDLED / "truth" / "returns.parquet", columns=["scan", "beam", "label"]
    )
    las = laspy.read(exported / "export" / "cloud.laz")
    m = pts.assign(code=np.asarray(las.classification)).merge(truth, on=["scan", "beam"])
    assert len(m) == len(pts)
    true, said = (m.label == "ground").to_numpy(), (m.code == 2).to_numpy()
    recall = (true & said).sum() / true.sum()
    precision = (true & said).sum() / said.sum()
    assert recall >= 0.95 and precision >= 0.95, (recall, precision)
    obstacle = (m.label == "obstacle").to_numpy()
    assert (obstacle & (m.code == 6)).sum() > 0.8 * obstacle.sum()


def _bilinear(t, x, y):
    """The grid's bilinear height (written out here): nodes at origin + index * cell."""
    h = np.where(t["valid"], t["heights"], np.nan)
    fx = (x - t["origin"][0]) / t["cell"]
    fy = (y - t["origin"][1]) / t["cell"]
    i, j = int(np.floor(fx)), int(np.floor(fy))
    a, b = fx - i, fy - j
    return (h[j, i] * (1 - a) + h[j, i + 1] * a) * (1 - b) + (
        h[j + 1, i] * (1 - a) + h[j + 1, i + 1] * a
    ) * b


def test_the_dem_geotiff_holds_the_models_ground_at_its_cells(exported):
    """Three cells of dem.npz: the GeoTIFF pixel over each holds the grid's ground at
    the pixel's centre (found here by iterating the independent conversion onto the
    grid's bilinear surface) as an ellipsoidal height, to 0.1 mm; a COG, tiled, with
    overviews and no-data."""
    (t,) = load_dem(exported / "model" / "dem.npz")
    ind = Independent(_origin(exported), 32617)
    from scipy import ndimage

    # Nodes whose 8 neighbours have ground too (the pixel's centre is within a cell).
    inner = ndimage.binary_erosion(t["valid"], np.ones((3, 3), bool))[1:-1, 1:-1]
    rows, cols = np.nonzero(inner)
    pick = np.linspace(0, rows.size - 1, 3).astype(int)
    with rasterio.open(exported / "export" / "dem.tif") as src:
        assert CRS.from_wkt(src.crs.to_wkt()) == CRS.from_epsg(32617).to_3d()
        assert src.nodata == -9999.0
        assert src.count == 2 and src.overviews(1) and src.profile["tiled"]
        assert src.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
        band, counts = src.read(1), src.read(2)
        for k in pick:
            j, i = rows[k] + 1, cols[k] + 1
            x = t["origin"][0] + i * t["cell"]
            y = t["origin"][1] + j * t["cell"]
            e, n, _ = ind.projected([x], [y], [t["heights"][j, i]])
            r, c = src.index(e[0], n[0])
            ec, nc = src.xy(r, c)
            h = float(t["heights"][j, i]) + _origin(exported).h_m
            for _ in range(4):
                xe, ye, ze = ind.enu([ec], [nc], [h])
                h += _bilinear(t, xe[0], ye[0]) - ze[0]
            assert abs(band[r, c] - h) < 1e-4
            assert counts[r, c] >= 0
        assert (band == -9999.0).any() and np.isfinite(band).all()


def test_the_mesh_and_geopackage_overlay_in_the_same_crs(exported):
    """One 3D CRS in every file (LAZ, GeoTIFF, GeoPackage layers, the mesh's sidecar): the
    projected CRS with ellipsoidal heights; the
    mesh's vertices plus its offset are the model's vertices projected (independent
    path, 1 mm); the layers hold the trajectory, the planes and Table 1 as the run's
    files do."""
    from aamr_pipeline.report.recording import read_ply_mesh

    out = exported / "export"
    crs = CRS.from_epsg(32617).to_3d()
    assert laspy.read(out / "cloud.laz").header.parse_crs() == crs
    with rasterio.open(out / "dem.tif") as src:
        assert CRS.from_wkt(src.crs.to_wkt()) == crs
    side = json.loads((out / "terrain_simplified.json").read_text())
    assert CRS.from_wkt(side["crs_wkt"]) == crs
    layers = dict(pyogrio.list_layers(out / "run.gpkg"))
    assert layers == {
        "trajectory": "LineString Z",
        "trajectory_vertices": "Point Z",
        "planes": "Point Z",
        "table1": None,
    }
    for name in ("trajectory", "trajectory_vertices", "planes"):
        assert CRS.from_user_input(pyogrio.read_info(out / "run.gpkg", layer=name)["crs"]) == crs

    ind = Independent(_origin(exported), 32617)
    v0, t0 = read_ply_mesh(exported / "model" / "terrain_simplified.ply")
    v1, t1 = read_ply_mesh(out / "terrain_simplified.ply")
    assert np.array_equal(t0, t1)
    e, n, h = ind.projected(v0[:, 0], v0[:, 1], v0[:, 2])
    assert np.abs(v1 + np.asarray(side["offset"]) - np.column_stack([e, n, h])).max() < 1e-3
    header = (out / "terrain_simplified.ply").read_bytes()[:400].decode("ascii", "replace")
    assert "comment crs EPSG:32617" in header and "comment offset" in header

    traj = pd.read_parquet(exported / "ingest" / "trajectory.parquet")
    planes = pd.read_parquet(exported / "model" / "planes.parquet")
    meta, _, geom, fields = pyogrio.raw.read(out / "run.gpkg", layer="trajectory_vertices")
    assert len(geom) == len(traj) and list(meta["fields"][:2]) == ["gps_time", "l"]
    # GPS week 1650 (the sample's INS): the LAZ's adjusted standard GPS time.
    assert np.allclose(fields[0], traj.t + 1650 * 604800 - 1e9, rtol=0, atol=1e-6)
    assert np.array_equal(fields[1], traj.l)
    _, _, _, tfields = pyogrio.raw.read(out / "run.gpkg", layer="trajectory")
    # The path's length, run-in included (the last l alone left out the run-in).
    assert tfields[0][0] == pytest.approx(float(traj.l.iloc[-1] - traj.l.iloc[0]), abs=1e-9)
    assert traj.l.iloc[0] < 0 and tfields[0][0] > traj.l.iloc[-1]
    meta, _, geom, fields = pyogrio.raw.read(out / "run.gpkg", layer="planes")
    cols = list(meta["fields"])
    assert len(geom) == len(planes)
    # An invalid plane has no point (it was put at the origin's height); a valid one is
    # at its reference position and height, projected independently.
    valid = planes.valid.to_numpy()
    assert (~valid).any() and all(g is None for g in geom[~valid])
    import shapely

    xyz = shapely.get_coordinates(shapely.from_wkb(list(geom[valid])), include_z=True)
    ve, vn, vh = Independent(_origin(exported), 32617).projected(
        planes.x[valid].to_numpy(), planes.y[valid].to_numpy(), planes.h[valid].to_numpy()
    )
    assert np.abs(xyz - np.column_stack([ve, vn, vh])).max() < 1e-3
    shift = {"observed_gps_time": 1650 * 604800 - 1e9}
    for c in ("l", "h", "roll", "pitch", "observed_gps_time"):
        want = planes[c.replace("_gps_time", "_at")].to_numpy(dtype=float) + shift.get(c, 0)
        have = np.asarray(fields[cols.index(c)], dtype=float)
        assert np.array_equal(np.isnan(want), np.isnan(have))
        tol = 1e-6 if c in shift else 1e-12  # a sum of 1e6 s
        assert np.allclose(have[~np.isnan(want)], want[~np.isnan(want)], rtol=0, atol=tol)
    assert np.array_equal(fields[cols.index("valid")].astype(bool), planes.valid.to_numpy())
    meta, _, _, fields = pyogrio.raw.read(out / "run.gpkg", layer="table1", read_geometry=False)
    cols = list(meta["fields"])
    summary = json.loads((exported / "simulate" / "summary.json").read_text())["controllers"]
    assert sorted(fields[0]) == sorted(summary)
    for row, name in enumerate(fields[0]):
        assert fields[cols.index("beta_min_deg")][row] == pytest.approx(
            summary[name]["beta_min_deg"]
        )


def _hashes(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}


def test_export_cli_refuses_bad_input_and_keeps_the_earlier_export(exported, tmp_path):
    """A geographic CRS, a --to folder holding other files, a run without model/: one
    line naming the problem, exit 2, the earlier export byte-identical. Another
    projected CRS goes elsewhere with --to; `aamr run --export` skips a current
    export."""
    before = _hashes(exported / "export")
    p = aamr("export", str(exported), "--crs", "EPSG:4326", check=False)
    assert p.returncode == 2 and "not a projected CRS" in p.stderr
    assert p.stderr.strip().count("\n") == 0 and "Traceback" not in p.stderr
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    p = aamr("export", str(exported), "--to", str(other), check=False)
    assert p.returncode == 2 and "other files" in p.stderr
    assert (other / "notes.txt").read_text() == "keep" and len(list(other.iterdir())) == 1
    bare = tmp_path / "bare"
    bare.mkdir()
    p = aamr("export", str(bare), check=False)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert _hashes(exported / "export") == before

    p = aamr("export", str(exported), "--to", str(tmp_path / "nad83"), "--crs", "EPSG:6346")
    man = json.loads((tmp_path / "nad83" / "manifest.json").read_text())
    assert man["crs"]["epsg"] == 6346
    with rasterio.open(tmp_path / "nad83" / "dem.tif") as src:
        assert CRS.from_wkt(src.crs.to_wkt()) == CRS.from_epsg(6346).to_3d()
    p = aamr("run", str(BUNDLED), "--out", str(exported), "--export")
    assert "export    skipped" in p.stderr
    assert _hashes(exported / "export") == before


def _run_hashes(run):
    return {
        str(p.relative_to(run)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in run.rglob("*")
        if p.is_file()
    }


@pytest.mark.parametrize(
    ("crs", "fragments"),
    [
        # UTM 57S: northings of 23 439 961 m at the site.
        ("EPSG:32757", ("area of use", "lon 156..162", "(40.63590, -80.06840)")),
        # Antarctic polar stereographic: x = -26 392 217 m, a DEM of 1.6 M pixels.
        ("EPSG:3031", ("area of use", "Antarctica")),
        # UTM 1N: scale factor 1.516, grid 100.5 deg from north.
        ("EPSG:32601", ("area of use", "lon -180..-174")),
        # The adjacent zone: 2 deg beyond its edge, 1860 ppm.
        ("EPSG:32618", ("area of use", "lon -78..-72")),
        # Web Mercator: made for the whole world, 32 % off at 40.6 N.
        ("EPSG:3857", ("scale factor", "1.321", "+32.10%", "max_scale_error = 0.0015")),
        # Conus Albers: made for the site's country, 0.86 % off (equal-area, not conformal).
        ("EPSG:5070", ("scale factor", "+8625 ppm")),
    ],
)
def test_a_crs_not_made_for_the_site_is_refused(exported, crs, fragments):
    """Each of these used to export without a word."""
    before = _run_hashes(exported)
    p = aamr("export", str(exported), "--crs", crs, "--to", str(exported / "x"), check=False)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert "--crs / [export] crs" in lines[0] and crs in lines[0]
    for f in fragments:
        assert f in lines[0], lines[0]
    assert _run_hashes(exported) == before


def test_the_scale_bound_is_a_setting(exported, tmp_path):
    """[export] max_scale_error names the bound; raised, Web Mercator's grid is taken;
    [export] crs refuses as --crs does."""
    text = (ROOT / "configs" / "aamr.toml").read_text()
    assert "max_scale_error = 0.0015" in text and 'crs = "auto"' in text
    cfg = tmp_path / "aamr.toml"
    cfg.write_text(text.replace('crs = "auto"', 'crs = "EPSG:32601"'))
    before = _run_hashes(exported)
    p = aamr("export", str(exported), "--robot-config", str(cfg), check=False)
    assert p.returncode == 2 and "'EPSG:32601'" in p.stderr and "area of use" in p.stderr
    assert _run_hashes(exported) == before
    cfg.write_text(text.replace("max_scale_error = 0.0015", "max_scale_error = 0.4"))
    to = tmp_path / "mercator"
    aamr("export", str(exported), "--crs", "EPSG:3857", "--to", str(to), "--robot-config", str(cfg))
    assert json.loads((to / "manifest.json").read_text())["crs"]["epsg"] == 3857


def test_every_utm_zone_passes_the_scale_bound_over_its_own_area():
    """The default bound lets every UTM zone's CRS through wherever EPSG says it is
    used (and auto's zone 32V over south-west Norway); a point just beyond a zone's
    edge at the equator is over it."""
    from aamr_pipeline.config import ExportConfig
    from aamr_pipeline.geodesy import crs_area_problem, scale_error

    bound = ExportConfig().max_scale_error
    worst = 0.0
    for code in (*range(32601, 32661), *range(32701, 32761)):
        crs = CRS.from_epsg(code)
        w, s, e, n = crs.area_of_use.bounds
        for lat in np.linspace(s, n, 9):
            for lon in (w, e):
                assert crs_area_problem(crs, lat, lon) is None
                worst = max(worst, abs(scale_error(crs, lat, lon)))
    assert 0.0009 < worst < bound
    origin = EnuOrigin(56.0, 3.0, 0.0)
    assert abs(scale_error(projected_crs(origin), 56.0, 3.0)) < bound
    assert abs(scale_error(CRS.from_epsg(32631), 0.0, 7.0)) > bound  # 4 deg off its meridian


def test_report_names_files_relative_to_the_run_directory(exported):
    """report.md's dataset, INS, laser and truth paths are relative to the run directory
    and name the files there."""
    text = (exported / "report" / "report.md").read_text()
    lines = [ln for ln in text.splitlines() if ln.startswith(("- dataset:", "- INS:", "- truth:"))]
    names = [part.split("`")[1] for ln in lines for part in ln.split(": ")[1:] if "`" in part]
    assert len(names) == 4
    for name in names:
        assert not name.startswith("/")
        assert (exported / name).exists(), name


def test_an_export_is_byte_reproducible(exported, tmp_path):
    """The same run exported twice gives the same bytes in every file (the GeoPackage's
    dates are the log's start, not the clock's)."""
    from aamr_pipeline.export.run import run_export

    for k in (1, 2):
        run_export(exported, load_named("aamr"), to=tmp_path / f"e{k}")
    one, two = _hashes(tmp_path / "e1"), _hashes(tmp_path / "e2")
    one.pop("manifest.json"), two.pop("manifest.json")  # timings
    assert one == two and len(one) == 5


def _snapshot(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _refused(proc, *fragments):
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for f in fragments:
        assert f in lines[0], lines[0]


def test_export_to_deletes_only_an_earlier_export(exported, tmp_path):
    """`--to` inside a stage folder (a rerun of the stage deletes the export), over the
    run directory, over a folder whose manifest.json says export but holds other files
    too, or over an export with a file added: one line naming the folder, exit 2,
    everything byte-identical. A fresh --to is written; an export there is replaced;
    an empty --crs is refused rather than read as the default."""
    before = _snapshot(exported)
    for to, fragment in (
        (exported / "model" / "sub", "inside the run's model folder"),
        (exported / "export" / "sub", "inside the run's export folder"),
        (exported / "report", "the run's report folder"),
        (exported, "the run directory itself"),
    ):
        _refused(aamr("export", str(exported), "--to", str(to), check=False), str(to), fragment)
    other = tmp_path / "other-run"
    shutil.copytree(exported / "model", other / "model")
    p = aamr("export", str(exported), "--to", str(other / "model" / "gis"), check=False)
    _refused(p, "the model folder of a run directory")
    posed = tmp_path / "posed"  # a folder that only says it is an export
    posed.mkdir()
    (posed / "manifest.json").write_text('{"stage": "export"}')
    (posed / "notes.txt").write_text("mine")
    mine = _snapshot(posed)
    _refused(aamr("export", str(exported), "--to", str(posed), check=False), str(posed))
    assert _snapshot(posed) == mine
    for crs in ("--crs=", "--crs= "):
        _refused(aamr("export", str(exported), crs, check=False), "--crs", "empty")
    p = aamr("run", str(BUNDLED), "--out", str(exported), "--export", "--crs=", check=False)
    _refused(p, "--crs", "empty")
    assert _snapshot(exported) == before and not (other / "model" / "gis").exists()

    fresh = tmp_path / "gis"
    aamr("export", str(exported), "--to", str(fresh))
    names = set(json.loads((fresh / "manifest.json").read_text())["outputs"])
    assert {p.name for p in fresh.iterdir()} == names | {"manifest.json"}
    (fresh / "dem.tif.aux.xml").write_text("<PAMDataset/>")  # what a GIS may add
    ours = _snapshot(fresh)
    _refused(aamr("export", str(exported), "--to", str(fresh), check=False), "dem.tif.aux.xml")
    assert _snapshot(fresh) == ours
    (fresh / "dem.tif.aux.xml").unlink()
    aamr("export", str(exported), "--to", str(fresh))
    assert {p.name for p in fresh.iterdir()} == names | {"manifest.json"}
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    assert _snapshot(exported) == before


def _wkt_record(las) -> str:
    """The string of the LAZ's OGC WKT record (LASF_Projection 2112), the only CRS record."""
    recs = [v for v in las.header.vlrs if v.user_id == "LASF_Projection"]
    assert [v.record_id for v in recs] == [2112], [v.record_id for v in recs]
    return recs[0].string


def test_every_file_declares_ellipsoidal_heights(exported):
    """By default every file's CRS is 3D, the projected CRS with the WGS 84 ellipsoidal
    height as its third axis, as each file's own reader reads it back: the LAZ's OGC WKT
    record in WKT1 (LAS 1.4 R15; the global encoding's WKT bit set), the GeoTIFF's keys
    alone (no .aux.xml), the GeoPackage's gpkg_spatial_ref_sys (WKT1 definition and
    WKT2 definition_12_063) for every layer with geometry."""
    import sqlite3

    out = exported / "export"
    want = CRS.from_epsg(32617).to_3d()
    assert [a.name for a in want.axis_info] == ["Easting", "Northing", "Ellipsoidal height"]
    las = laspy.read(out / "cloud.laz")
    wkt = _wkt_record(las)
    assert wkt.startswith("COMPD_CS[") and 'VERT_DATUM["Ellipsoid",2002]' in wkt
    assert "PROJCRS" not in wkt and "VERTCRS" not in wkt  # WKT1, not WKT2
    assert las.header.global_encoding.wkt
    assert CRS.from_wkt(wkt) == want and las.header.parse_crs() == want

    assert not list(out.glob("*.aux.xml"))
    with rasterio.Env(GDAL_PAM_ENABLED="NO"), rasterio.open(out / "dem.tif") as src:
        crs = CRS.from_wkt(src.crs.to_wkt())
        assert "ellipsoidal" in src.descriptions[0]
    assert crs == want and crs.axis_info[2].direction == "up"

    con = sqlite3.connect(out / "run.gpkg")
    rows = con.execute(
        "SELECT g.table_name, s.definition, s.definition_12_063, c.description "
        "FROM gpkg_geometry_columns g JOIN gpkg_spatial_ref_sys s USING (srs_id) "
        "JOIN gpkg_contents c USING (table_name)"
    ).fetchall()
    con.close()
    assert sorted(r[0] for r in rows) == ["planes", "trajectory", "trajectory_vertices"]
    for _, wkt1, wkt2, description in rows:
        assert wkt1.startswith("COMPD_CS[") and CRS.from_wkt(wkt1) == want
        assert CRS.from_wkt(wkt2) == want
        assert "adjusted standard GPS time" in description
    man = json.loads((out / "manifest.json").read_text())
    assert man["crs"]["vertical"] == "WGS 84 ellipsoidal height (m)"
    assert CRS.from_wkt(man["crs"]["wkt"]) == want and man["crs"]["vertical_epsg"] is None


def test_gps_times_of_known_stamps_by_hand():
    """The LAZ's and run.gpkg's GPS time (one function) against hand conversions: a UNIX
    stamp (2023-11-14 22:13:20 UTC, 18 leap seconds) and a GPS second of week 1650
    (2011-08-21 + 309 600 s), as GPS seconds since 1980-01-06 less 1e9; without a week,
    seconds of the week, under a field name that says so."""
    import datetime as dt

    from aamr_pipeline.export.files import GPS_TIME_FIELDS, las_gps_time

    epoch = dt.datetime(1980, 1, 6, tzinfo=dt.UTC)
    utc = dt.datetime(2023, 11, 14, 22, 13, 20, tzinfo=dt.UTC)
    unix = utc.timestamp()
    assert unix == 1_700_000_000
    gps, kind = las_gps_time(np.array([unix]), {"ins": "unix", "leap_seconds_s": 18.0})
    assert kind == 1 and gps[0] == (utc - epoch).total_seconds() + 18 - 1e9 == 384_035_218
    week_start = epoch + dt.timedelta(weeks=1650)
    assert week_start.date() == dt.date(2011, 8, 21)
    base = {"ins": "gps_sow", "gps_week": 1650, "leap_seconds_s": 15.0}
    gps, kind = las_gps_time(np.array([309_600.0]), base)
    assert kind == 1 and gps[0] == (week_start - epoch).total_seconds() + 309_600 - 1e9
    sow, kind = las_gps_time(np.array([309_600.0]), {"ins": "gps_sow", "gps_week": None})
    assert kind == 0 and sow[0] == 309_600.0
    assert GPS_TIME_FIELDS[0][0] == "gps_sow" and "week unknown" in GPS_TIME_FIELDS[0][1]


def _aamr_env(*args: str, **env: str):
    """The CLI as in conftest.aamr, with environment variables for PROJ."""
    import os
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "cli", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PROJ_NETWORK": "OFF", **env},
    )


NAVD88 = "EPSG:32617+5703"  # WGS 84 / UTM zone 17N + NAVD88 height
GEOID_N = -33.25  # the test grid's geoid undulation (m): NAVD88 height = h - N


def test_a_compound_crs_without_its_grid_is_refused(exported, tmp_path):
    """PROJ's bundled data holds no NAVD88 geoid grid and its network is off: a compound
    --crs is refused in one line naming the option and a missing grid, before any file
    is written (it used to label ellipsoidal heights NAVD88); the run is byte-identical."""
    from pathlib import Path

    import pyproj

    have = pyproj.datadir.get_data_dir().split(":")
    if any(list(Path(d).glob("us_noaa_*.tif")) for d in have):
        pytest.skip("PROJ's data here holds NAVD88 grids")
    before = _run_hashes(exported)
    empty = tmp_path / "xdg"  # PROJ's user data directory, empty
    p = _aamr_env("export", str(exported), "--crs", NAVD88, XDG_DATA_HOME=str(empty))
    _refused(p, "--crs / [export] crs", NAVD88, "NAVD88 height", "grid missing", "us_noaa_")
    p = _aamr_env(
        "export", str(exported), "--crs", NAVD88, "--to", str(tmp_path / "x"),
        XDG_DATA_HOME=str(empty),
    )  # fmt: skip
    _refused(p, "missing from PROJ's data")
    assert _run_hashes(exported) == before and not (tmp_path / "x").exists()


def test_a_compound_crs_with_its_grid_transforms_z(exported, tmp_path):
    """With the grid PROJ's transformation to NAVD88 height uses at the site
    (us_noaa_g2018u0.tif) in PROJ's user data directory, here a constant undulation N,
    z = h - N in every file: a known return's z is its ellipsoidal height (found
    independently) less N, and a direct pyproj transformation of it agrees; the DEM and
    the trajectory are the ellipsoidal ones less N; each file declares the compound CRS."""
    import sqlite3

    import shapely
    from affine import Affine

    grids = tmp_path / "xdg" / "proj"
    grids.mkdir(parents=True)
    with rasterio.open(
        grids / "us_noaa_g2018u0.tif", "w", driver="GTiff", width=13, height=9, count=1,
        dtype="float32", crs="EPSG:6318", transform=Affine(0.5, 0, -83.25, 0, -0.5, 43.25),
    ) as dst:  # fmt: skip
        dst.write(np.full((1, 9, 13), GEOID_N, np.float32))
    to = tmp_path / "navd88"
    p = _aamr_env(
        "export", str(exported), "--crs", NAVD88, "--to", str(to),
        XDG_DATA_HOME=str(tmp_path / "xdg"),
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    want = CRS.from_user_input(NAVD88)
    out = exported / "export"

    pts = pd.read_parquet(exported / "ingest" / "points.parquet", columns=["x", "y", "z"])
    k = np.array([0, len(pts) // 2, len(pts) - 1])
    e, n, h = Independent(_origin(exported), 32617).projected(
        *(pts[c].to_numpy()[k] for c in "xyz")
    )
    las = laspy.read(to / "cloud.laz")
    ell = laspy.read(out / "cloud.laz")
    z = np.asarray(las.z)
    assert np.abs(z[k] - (h - GEOID_N)).max() < 1e-3
    assert np.abs(np.asarray(las.x)[k] - e).max() < 1e-3
    assert np.abs(z - np.asarray(ell.z) + GEOID_N).max() < 2e-4  # two 0.1 mm roundings
    wkt = _wkt_record(las)
    assert wkt.startswith("COMPD_CS[") and 'VERT_CS["NAVD88 height"' in wkt
    assert CRS.from_wkt(wkt) == want

    import os
    import subprocess
    import sys

    direct = subprocess.run(  # a direct transformation of the first return's position
        [sys.executable, "-c", (
            "import sys; from pyproj import Transformer, Proj\n"
            "e, n, h = map(float, sys.argv[1:])\n"
            "lon, lat = Proj('EPSG:32617')(e, n, inverse=True)\n"
            f"t = Transformer.from_crs('EPSG:4979', '{NAVD88}', always_xy=True)\n"
            "print(t.transform(lon, lat, h)[2])"
        ), str(e[0]), str(n[0]), str(h[0])],
        capture_output=True, text=True, check=True,
        env={**os.environ, "PROJ_NETWORK": "OFF", "XDG_DATA_HOME": str(tmp_path / "xdg")},
    )  # fmt: skip
    assert abs(float(direct.stdout) - z[k[0]]) < 1e-3

    with rasterio.open(to / "dem.tif") as navd, rasterio.open(out / "dem.tif") as src:
        assert CRS.from_wkt(navd.crs.to_wkt()) == want and "NAVD88" in navd.descriptions[0]
        a, b = navd.read(1), src.read(1)
    ok = b != -9999.0
    assert ok.sum() > 1000 and np.array_equal(a != -9999.0, ok)
    assert np.abs(a[ok] - b[ok] + GEOID_N).max() < 1e-4

    _, _, geom, _ = pyogrio.raw.read(to / "run.gpkg", layer="trajectory_vertices")
    _, _, geom0, _ = pyogrio.raw.read(out / "run.gpkg", layer="trajectory_vertices")
    zz = shapely.get_coordinates(shapely.from_wkb(geom), include_z=True)[:, 2]
    z0 = shapely.get_coordinates(shapely.from_wkb(geom0), include_z=True)[:, 2]
    assert np.abs(zz - z0 + GEOID_N).max() < 1e-6
    con = sqlite3.connect(to / "run.gpkg")
    (definition,) = con.execute(
        "SELECT definition FROM gpkg_spatial_ref_sys JOIN gpkg_geometry_columns USING "
        "(srs_id) WHERE table_name = 'trajectory'"
    ).fetchone()
    con.close()
    assert CRS.from_wkt(definition) == want
    man = json.loads((to / "manifest.json").read_text())
    assert man["crs"]["vertical_epsg"] == 5703 and "NAVD88 height" in man["crs"]["vertical"]
    side = json.loads((to / "terrain_simplified.json").read_text())
    assert CRS.from_wkt(side["crs_wkt"]) == want and "NAVD88" in side["vertical"]


def test_the_dem_geotiff_over_the_whole_run_stands_on_the_truth(exported):
    """dem.tif covers the whole run, run-in and run-out included: at most 0.2 % of its
    pixels (each converted to ENU by the independent conversion) stand more than 50 cm
    above the sample's true terrain (its nearest node), and the run-in keeps its
    pixels. Measured: 0.008 % (0.13 % of the run-in's; 1.7 % and 21 % when the canopy
    beside the run-in, seen only by the first scans, was taken for ground)."""
    from scipy.spatial import cKDTree

    tz = np.load(BUNDLED / "truth" / "terrain.npz")
    th, (x0, y0), tc, yaw = tz["heights"], tz["origin"], float(tz["cell"]), float(tz["yaw"])
    ind = Independent(_origin(exported), 32617)
    with rasterio.open(exported / "export" / "dem.tif") as src:
        band = src.read(1)
        r, c = np.nonzero(band != src.nodata)
        e, n = src.xy(r, c)
    x, y, z = ind.enu(np.asarray(e), np.asarray(n), band[r, c])
    i = np.rint((np.cos(yaw) * (x - x0) + np.sin(yaw) * (y - y0)) / tc).astype(np.int64)
    j = np.rint((-np.sin(yaw) * (x - x0) + np.cos(yaw) * (y - y0)) / tc).astype(np.int64)
    on = (i >= 0) & (j >= 0) & (i < th.shape[1]) & (j < th.shape[0])
    assert on.mean() > 0.99
    err = z[on] - th[j[on], i[on]]
    traj = pd.read_parquet(exported / "ingest" / "trajectory.parquet")
    _, k = cKDTree(traj[["x", "y"]].to_numpy()).query(np.column_stack([x[on], y[on]]))
    run_in = traj.l.to_numpy()[k] < 0.0
    assert run_in.sum() > 5000
    assert np.mean(err > 0.5) <= 0.002 and np.mean(err[run_in] > 0.5) <= 0.01
