"""`aamr model`: theta(l) against the generator's truth and analytic planes; the mesh;
the grass/trunk rejection; bad input."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from aamr_pipeline.config import load_named
from aamr_pipeline.errors import DataError
from aamr_pipeline.ingest.run import run_ingest
from aamr_pipeline.io import sha256_file
from aamr_pipeline.model.ground import GroundParams, build_dem
from aamr_pipeline.model.run import run_model
from tests.conftest import BUNDLED, aamr, reseal, synth_lib

CFG = load_named("aamr")
WINDOW = (0.0, 13.4)


def plane_errors(run: Path, ds: Path, window=WINDOW) -> pd.DataFrame:
    est = pd.read_parquet(run / "model" / "planes.parquet")
    truth = pd.read_parquet(ds / "truth" / "planes.parquet")
    m = est.merge(truth, on="l", suffixes=("", "_true"))
    return m[(m.l >= window[0] - 1e-9) & (m.l <= window[1] + 1e-9)]


@pytest.fixture(scope="module")
def soergel_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("soergel-run")
    run_ingest(BUNDLED, run, CFG)
    run_model(run, CFG)
    return run


def test_soergel_planes_match_the_truth(soergel_run):
    m = plane_errors(soergel_run, BUNDLED)
    assert m.valid.all() and len(m) == 671
    d_roll = np.degrees(m.roll - m.roll_true)
    d_pitch = np.degrees(m.pitch - m.pitch_true)
    # Measured: roll RMS 0.115 deg, max 0.59; pitch RMS 0.44, max 1.15 (the INS's
    # position noise moves whole scan lines; docs/conventions.md, ground estimator).
    assert np.sqrt(np.mean(d_roll**2)) <= 0.15
    # Pitch comes from wheels 0.3 m apart (the roll from 1.0 m): the same height errors
    # tilt it about three times as much.
    assert np.sqrt(np.mean(d_pitch**2)) <= 0.5
    assert np.abs(d_roll).max() <= 0.7
    assert abs(np.degrees(m.roll.max()) - np.degrees(m.roll_true.max())) <= 0.5
    # Heights carry the INS's vertical error (a slowly drifting offset of ~3 cm here);
    # with that offset removed the terrain model's own height error is millimetric.
    traj = pd.read_parquet(soergel_run / "ingest" / "trajectory.parquet")
    true_traj = pd.read_parquet(BUNDLED / "truth" / "trajectory.parquet")
    ins_dz = np.interp(m.t, traj.t, traj.z - true_traj.z)
    dh = m.h - m.h_true - ins_dz
    assert np.sqrt(np.mean(dh**2)) <= 0.01
    # The preview an online controller has: the ground was seen seconds ahead.
    assert m.observed_at.notna().all()
    assert np.abs(m.observed_at - m.observed_at_true).max() < 0.5


def test_soergel_mesh_and_outputs(soergel_run):
    out = soergel_run / "model"
    assert {p.name for p in out.iterdir()} == {
        "dem.npz",
        "terrain.ply",
        "terrain_simplified.ply",
        "contacts.parquet",
        "planes.parquet",
        "manifest.json",
    }
    man = json.loads((out / "manifest.json").read_text())
    mesh = man["mesh"]
    assert mesh["triangles_simplified"] <= 0.10 * mesh["triangles_full"]
    assert mesh["vertical_rms_m"] <= 0.01
    head = (out / "terrain_simplified.ply").read_bytes()[:300].decode("ascii", "replace")
    assert f"element face {mesh['triangles_simplified']}" in head
    dem = np.load(out / "dem.npz")
    layers = {"heights", "counts", "spread", "valid", "label", "origin"}
    assert {f"{k}_000" for k in layers} | {"tiles", "cell", "tile_l_range"} == set(dem.files)
    assert int(dem["tiles"]) == 1 and np.isnan(dem["tile_l_range"]).all()
    assert dem["valid_000"].sum() == np.isfinite(dem["heights_000"]).sum()
    contacts = pd.read_parquet(out / "contacts.parquet")
    assert list(contacts.columns) == ["l", "t", "wheel", "x", "y", "z", "valid", "bridged"]
    planes = pd.read_parquet(out / "planes.parquet")
    assert len(contacts) == 4 * len(planes)


def test_without_rejection_the_planes_are_worse(soergel_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(soergel_run / "ingest", run / "ingest")
    m_rej = plane_errors(soergel_run, BUNDLED)
    run_model(run, CFG, reject=False)
    m_raw = plane_errors(run, BUNDLED)
    rms = lambda d: float(np.sqrt(np.mean(np.degrees(d) ** 2)))  # noqa: E731
    # Measured: roll RMS 0.27 -> 0.52 deg, max 0.83 -> 1.78 deg (docs/figures).
    assert rms(m_raw.roll - m_raw.roll_true) > 1.5 * rms(m_rej.roll - m_rej.roll_true)
    assert np.degrees(np.abs(m_raw.roll - m_raw.roll_true)).max() > 1.0


def test_grass_tuft_and_trunk_are_rejected_from_a_plane():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 2, (2, 40000))
    z = 0.1 * x  # a 5.7 deg slope
    tuft = np.hypot(x - 1.0, y - 1.0) < 0.10  # dense grass: no return reaches the ground
    z = np.where(tuft, z + rng.uniform(0.06, 0.15, x.size), z)
    trunk = np.hypot(x - 0.5, y - 1.5) < 0.10
    z = np.where(trunk, z + rng.uniform(0.3, 1.2, x.size), z)
    dem = build_dem(x, y, z, 0.0, 0.0, (41, 41), GroundParams())
    xs = np.arange(41) * 0.05
    expected = 0.1 * xs[None, :].repeat(41, 0)
    ok = dem.valid
    assert ok[5:-5, 5:-5].mean() > 0.95
    assert np.nanmax(np.abs(dem.heights - expected)[ok]) < 0.02
    raw = build_dem(x, y, z, 0.0, 0.0, (41, 41), GroundParams(reject=False))
    assert np.nanmax(np.abs(raw.heights - expected)) > 0.1


@pytest.fixture(scope="module")
def random_exact(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("random-exact") / "random"
    synth_lib(out, scenario="random", seed=7, noise=False)
    return out


@pytest.mark.parametrize("dataset", ["soergel_exact", "random_exact"])
def test_noise_free_planes_to_a_twentieth_of_a_degree(dataset, request, tmp_path):
    """Exact data (--noise 0): grass, trunks, a mound beside the path and hollows; the
    planes against the truth over the window (measured: soergel roll RMS 0.017, max
    0.090, pitch RMS 0.039, max 0.197 deg; random 0.010 / 0.036, 0.037 / 0.119)."""
    ds = request.getfixturevalue(dataset)
    run = tmp_path / "run"
    run_ingest(ds, run, CFG)
    run_model(run, CFG)
    m = plane_errors(run, ds)
    assert m.valid.all() and len(m) == 671
    for col in ("roll", "pitch"):
        d = np.degrees(m[col] - m[f"{col}_true"])
        assert np.sqrt(np.mean(d**2)) <= 0.05, col
        assert np.abs(d).max() <= 0.25, col
    assert np.abs(m.h - m.h_true).max() <= 0.002


def test_the_local_planes_follow_a_curved_surface():
    """A paraboloid mound (curvature 1 /m, 15 cm high and 1.1 m wide): Gaussian
    smoothing of the lowest returns flattens it by millimetres; the local planes with
    the residual pass keep it to a fraction of a millimetre."""
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 2, (2, 60000))
    k = 1.0
    z = 0.15 - 0.5 * k * ((x - 1) ** 2 + (y - 1) ** 2)
    xs = np.arange(41) * 0.05
    expected = 0.15 - 0.5 * k * ((xs[None, :] - 1) ** 2 + (xs[:, None] - 1) ** 2)
    inner = (slice(4, -4), slice(4, -4))
    fit = build_dem(x, y, z, 0.0, 0.0, (41, 41), GroundParams())
    low = build_dem(x, y, z, 0.0, 0.0, (41, 41), GroundParams(estimator="lowest"))
    err_fit = np.abs(fit.heights - expected)[inner]
    err_low = np.abs(low.heights - expected)[inner]
    assert np.nanmax(err_fit) < 5e-4
    assert np.nanmax(err_low) > 1.5e-3


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("packed_width", [1536, 40])
def test_the_local_planes_on_packed_bands_equal_a_least_squares_fit_cell_by_cell(
    monkeypatch, packed_width, compiled
):
    """Gaussian-weighted planes around every cell of a grid whose returns lie on a
    diagonal strip (packed as bands of rows; with a narrow packing, several rows of
    bands): the same as the weighted least-squares plane written out cell by cell, to
    the rounding of the float32 window sums; compiled (numba) and NumPy."""
    from aamr_pipeline.model import ground, ground_grid

    monkeypatch.setattr(ground_grid, "_PACKED_WIDTH", packed_width)
    rng = np.random.default_rng(3)
    p = GroundParams()
    c, (ny, nx) = p.cell_m, (60, 64)
    t, u = rng.uniform(0, 1, 6000), rng.normal(0, 0.08, 6000)
    x, y = 0.3 + 2.6 * t + 0.7 * u, 0.3 + 2.3 * t - 0.7 * u
    ix, iy = np.floor(x / c + 0.5).astype(np.int64), np.floor(y / c + 0.5).astype(np.int64)
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    x, y, ix, iy = x[inside], y[inside], ix[inside], iy[inside]
    z = 0.1 * x - 0.05 * y + 0.02 * np.sin(3 * x) + rng.normal(0, 0.003, x.size)
    w = (rng.random(x.size) > 0.1).astype(float)
    dx, dy, cid = x - ix * c, y - iy * c, iy * nx + ix
    bands = ground._Bands(cid, (ny, nx), ground._half(p.fit_sigma_cells))
    assert bands.band.size > 1
    if packed_width < 100:
        assert len(set(bands.row0.tolist())) > 1
    a, b, c0 = (
        bands.to_grid(v)
        for v in ground._local_planes(bands, bands.of_cells(cid), dx, dy, z, w, p, compiled)
    )
    half = ground._half(p.fit_sigma_cells)
    g = np.exp(-0.5 * (np.arange(-half, half + 1) / p.fit_sigma_cells) ** 2)
    checked, worst = 0, np.zeros(3)
    for j in range(ny):
        for i in range(nx):
            di, dj = ix - i, iy - j
            near = (np.abs(di) <= half) & (np.abs(dj) <= half)
            wk = w[near] * g[di[near] + half] * g[dj[near] + half]
            if wk.sum() < p.fit_min_weight:
                assert np.isnan(c0[j, i])
                continue
            A = np.column_stack([x[near] - i * c, y[near] - j * c, np.ones(wk.size)])
            normal = (A * wk[:, None]).T @ A
            if abs(np.linalg.det(normal)) <= 1e-6 * wk.sum() ** 3 * c**4:
                continue
            want = np.linalg.solve(normal, (A * wk[:, None]).T @ z[near])
            worst = np.maximum(worst, np.abs(np.array([a[j, i], b[j, i], c0[j, i]]) - want))
            checked += 1
    assert checked > 500
    # The window sums are float32 (measured: slopes within 4.1e-6, 2.4e-4 deg, at the
    # strip's edge where few returns reach the window; heights within 0.7 um).
    assert worst[0] <= 1e-5 and worst[1] <= 1e-5 and worst[2] <= 2e-6


def test_the_compiled_estimator_equals_the_numpy_one_to_the_last_bit():
    """The whole estimator (scan lines levelled, bands per line group, grass rejected,
    twicing) with the local planes' moments and solve compiled, and with NumPy's: the
    same heights, bit for bit, on a sloping, wavy ground with lifted lines and grass."""
    from aamr_pipeline.model import ground

    rng = np.random.default_rng(5)
    line = np.repeat(np.arange(300), 150)
    x = line * 0.012 + rng.normal(0, 0.002, line.size)
    y = rng.uniform(0, 3, line.size)
    z = 0.08 * x - 0.03 * y + 0.03 * np.sin(2 * x) + rng.normal(0, 0.003, 300)[line]
    grass = rng.random(x.size) < 0.08
    z[grass] += rng.uniform(0.01, 0.3, grass.sum())
    x0, y0, shape = ground.grid_extent(x, y, 0.05)
    p = GroundParams(fit_band_lines=100)
    out = {}
    for compiled in (True, False):
        kernels = "compiled" if compiled else "numpy"
        out[compiled] = build_dem(x, y, z, x0, y0, shape, replace(p, kernels=kernels), line).heights
    assert np.isfinite(out[True]).mean() > 0.6
    np.testing.assert_array_equal(out[True], out[False])


def test_scan_lines_lifted_by_the_ins_are_levelled():
    """Lines across the path, each moved up or down by its own offset (the INS's
    position noise at the line's time): levelling removes most of it."""
    rng = np.random.default_rng(2)
    n_lines, per_line = 200, 400
    line = np.repeat(np.arange(n_lines), per_line)
    x = line * 0.01 + rng.normal(0, 0.001, line.size)
    y = rng.uniform(0, 2, line.size)
    offset = rng.normal(0, 0.003, n_lines)
    z = 0.05 * x + 0.02 * np.sin(3 * y) + offset[line]
    xs, ys = np.arange(41) * 0.05, np.arange(41) * 0.05
    expected = 0.05 * xs[None, :] + 0.02 * np.sin(3 * ys[:, None])
    inner = (slice(4, -4), slice(4, -4))
    level = build_dem(x, y, z, 0.0, 0.0, (41, 41), GroundParams(), line)
    plain = build_dem(x, y, z, 0.0, 0.0, (41, 41), GroundParams(level_lines=False), line)
    e_level = (level.heights - expected)[inner]
    e_plain = (plain.heights - expected)[inner]
    # The line-to-line part of the error, along the path (measured: halved, 0.72 ->
    # 0.37 mm; the slow part of the offsets is left alone, like the terrain's own).
    rough = lambda e: float(np.nanstd(np.diff(e, axis=1)))  # noqa: E731
    assert rough(e_level) < 0.65 * rough(e_plain)


def test_an_occlusion_shadow_behind_a_bank_is_bridged(tmp_path):
    """The bank-shadow scenario: behind the bank's crest the laser does not see the ground
    under the left wheels for 0.42 m of their track. The planes there are bridged,
    flagged and close to the truth (measured, noise-free: roll error RMS 0.46, max 0.81
    deg; pitch 1.04 / 1.76 deg, over a falling bank); without bridging the run is
    refused over that stretch."""
    ds = tmp_path / "bank-shadow"
    synth_lib(ds, scenario="bank-shadow", seed=7, noise=False, length_m=9.0)
    run = tmp_path / "run"
    run_ingest(ds, run, CFG)
    man = run_model(run, CFG, window=(0.0, 9.0))
    assert man.planes["bridged_gaps"] >= 1
    assert 0.2 <= man.planes["longest_bridged_gap_m"] <= 0.5
    m = plane_errors(run, ds, (0.0, 9.0))
    assert m.valid.all()
    b = m[m.bridged > 0]
    assert len(b) == man.planes["bridged"] > 0
    assert set(np.unique(b.bridged)) <= {1, 4, 5}  # wheels 0 and 2: the left ones
    assert np.degrees(np.abs(b.roll - b.roll_true)).max() <= 1.0
    assert np.degrees(np.abs(b.pitch - b.pitch_true)).max() <= 2.0
    assert np.abs(b.h - b.h_true).max() <= 0.01
    assert b.observed_at.notna().all()
    contacts = pd.read_parquet(run / "model" / "contacts.parquet")
    assert contacts.bridged.sum() == sum(bin(int(k)).count("1") for k in b.bridged)
    strict = CFG.model_copy(
        update={"terrain": CFG.terrain.model_copy(update={"bridge_max_m": 0.0})}
    )
    with pytest.raises(DataError, match="not known over l"):
        run_model(run, strict, window=(0.0, 9.0))


@pytest.mark.parametrize(("scenario", "roll_deg"), [("flat", 0.0), ("slope", 10.0)])
def test_analytic_planes(tmp_path, scenario, roll_deg):
    ds = tmp_path / scenario
    synth_lib(ds, scenario=scenario, seed=2, length_m=3.0, noise=False)
    run = tmp_path / "run"
    run_ingest(ds, run, CFG)
    run_model(run, CFG, window=(0.0, 3.0))
    m = plane_errors(run, ds, (0.0, 3.0))
    assert m.valid.all()
    assert np.abs(np.degrees(m.roll) - roll_deg).max() <= 0.05
    assert np.abs(np.degrees(m.pitch)).max() <= 0.05


# ----------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def small_run(small_native, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("small-run")
    run_ingest(small_native, run, CFG)
    return run


def edited_run(small_run: Path, tmp_path: Path, edit) -> Path:
    """A copy of an ingest whose points were edited and re-hashed (a consistent but bad
    ingest, as another tool might have written)."""
    run = tmp_path / "run"
    shutil.copytree(small_run / "ingest", run / "ingest")
    pts = pq.read_table(run / "ingest" / "points.parquet").to_pandas()
    pq.write_table(
        pa.Table.from_pandas(edit(pts), preserve_index=False), run / "ingest" / "points.parquet"
    )
    man_path = run / "ingest" / "manifest.json"
    man = json.loads(man_path.read_text())
    man["outputs"]["points.parquet"] = sha256_file(run / "ingest" / "points.parquet")
    man_path.write_text(json.dumps(reseal(man)))
    return run


def expect_model_failure(run: Path, *fragments: str, args=()) -> None:
    before = sorted(p.name for p in run.iterdir())
    proc = aamr("model", str(run), *args, check=False)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    for f in fragments:
        assert f in lines[0], lines[0]
    assert sorted(p.name for p in run.iterdir()) == before  # no model/, no temporaries


def test_empty_cloud(small_run, tmp_path):
    run = edited_run(small_run, tmp_path, lambda p: p.iloc[:0])
    expect_model_failure(run, "points.parquet", "empty")


def test_nan_coordinates(small_run, tmp_path):
    def edit(p):
        p.loc[p.index[:5], "z"] = np.nan
        p.loc[p.index[5], "x"] = np.inf
        return p

    run = edited_run(small_run, tmp_path, edit)
    expect_model_failure(
        run, "points.parquet", "is inf in row 5 (a finite value in every row is needed)"
    )


def test_cloud_that_does_not_cover_the_trajectory(small_run, tmp_path):
    traj = pd.read_parquet(small_run / "ingest" / "trajectory.parquet")
    t_mid = float(np.interp(0.25, traj.l, traj.t))
    run = edited_run(small_run, tmp_path, lambda p: p[p.t < t_mid - 5.0])
    expect_model_failure(run, "not known over l =", "analysed window", args=("--window", "0,0.5"))


def test_footprint_with_fewer_than_three_wheels(small_run, tmp_path):
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[footprint]\nwheels_xy_m = [[0.5, 0.5], [0.5, -0.5]]\n")
    expect_model_failure(
        small_run, str(cfg), "footprint.wheels_xy_m", args=("--robot-config", str(cfg))
    )


def test_missing_and_stale_ingest(small_run, tmp_path):
    run = tmp_path / "empty-run"
    run.mkdir()
    expect_model_failure(run, "ingest/manifest.json", "missing")
    stale = tmp_path / "stale"
    shutil.copytree(small_run / "ingest", stale / "ingest")
    pts = pq.read_table(stale / "ingest" / "points.parquet")
    pq.write_table(pts.slice(0, pts.num_rows // 2), stale / "ingest" / "points.parquet")
    expect_model_failure(stale, "points.parquet", "stale")
    shutil.copy(small_run / "ingest" / "points.parquet", stale / "ingest" / "points.parquet")
    (stale / "ingest" / "trajectory.parquet").unlink()
    expect_model_failure(stale, "trajectory.parquet", "missing")


def test_a_run_modelled_in_tiles_matches_one_grid(soergel_run, tmp_path):
    """A long run is modelled in tiles along the path, each from the returns near its
    own stretch and the rest of their line groups: cut into 4 m tiles, the sample's
    planes are those of its one grid (the tiles level their scan lines from their own
    returns, so not to the last digit), and the tiles hold each return about twice."""
    run = tmp_path / "run"
    run.mkdir()
    shutil.copytree(soergel_run / "ingest", run / "ingest")
    terrain = CFG.terrain.model_copy(update={"tile_length_m": 4.0, "max_single_grid_cells": 60_000})
    manifest = run_model(run, CFG.model_copy(update={"terrain": terrain}))
    one = json.loads((soergel_run / "model" / "manifest.json").read_text())
    assert manifest.dem["tiles"] >= 4
    ratio = manifest.dem["returns_used"] / one["dem"]["returns_used"]
    a = pd.read_parquet(soergel_run / "model" / "planes.parquet")
    b = pd.read_parquet(run / "model" / "planes.parquet")
    assert np.array_equal(a.l, b.l) and np.array_equal(a.valid, b.valid)
    d = np.degrees(np.hypot(a.roll - b.roll, a.pitch - b.pitch))[a.valid]
    dh = (a.h - b.h)[a.valid]
    # Measured: 0.005 deg RMS, 0.04 max (one band per grid: 0.029, 0.16), heights within 1 mm.
    assert np.sqrt(np.mean(d**2)) <= 0.05 and d.max() <= 0.25 and np.abs(dh).max() <= 0.002
    m = plane_errors(run, BUNDLED)
    assert np.sqrt(np.mean(np.degrees(m.roll - m.roll_true) ** 2)) <= 0.15
    assert np.sqrt(np.mean(np.degrees(m.pitch - m.pitch_true) ** 2)) <= 0.5
    # Each 4 m tile takes the returns nearest to 6 m of path and the rest of their line
    # groups (2.4 m strips here): 2.81 times the one grid's returns in all (1.87 without
    # the groups); the tiles' bounding boxes held 3.3 times.
    assert ratio <= 3.0


def _truth_nearest(ds: Path, x, y):
    """The true terrain (truth/terrain.npz, lane-aligned) at the node nearest each
    (x, y), NaN beyond the grid."""
    tz = np.load(ds / "truth" / "terrain.npz")
    h, (x0, y0), cell, yaw = tz["heights"], tz["origin"], float(tz["cell"]), float(tz["yaw"])
    dx, dy = x - x0, y - y0
    i = np.rint((np.cos(yaw) * dx + np.sin(yaw) * dy) / cell).astype(np.int64)
    j = np.rint((-np.sin(yaw) * dx + np.cos(yaw) * dy) / cell).astype(np.int64)
    ok = (i >= 0) & (j >= 0) & (i < h.shape[1]) & (j < h.shape[0])
    out = np.full(np.shape(x), np.nan)
    out[ok] = h[j[ok], i[ok]]
    return out


def test_the_ground_over_the_whole_run_stands_on_the_truth(soergel_run):
    """The DEM over the whole run, run-in and run-out included (the export covers it),
    against the sample's true terrain: at most 0.2 % of its cells (0.5 % outside the
    analysed window) stand more than 50 cm above the truth, and the cells with a true
    ground return keep their ground. Measured: 0.004 % (0.009 % outside the window; 1.9 %
    when the canopy beside the run-in, seen only by the first scans, was taken for
    ground), 99.99 % of the cells with ground kept (99.97 % outside the window)."""
    from scipy.spatial import cKDTree

    from aamr_pipeline.model.ground import UNVERIFIED
    from aamr_pipeline.rundir import load_dem

    (t,) = load_dem(soergel_run / "model" / "dem.npz")
    assert not t["valid"][t["label"] == UNVERIFIED].any()
    assert np.isnan(t["heights"][t["label"] == UNVERIFIED]).all()
    traj = pd.read_parquet(soergel_run / "ingest" / "trajectory.parquet")
    tree = cKDTree(traj[["x", "y"]].to_numpy())
    inside = lambda l: (l >= WINDOW[0]) & (l <= WINDOW[1])  # noqa: E731
    ny, nx = t["heights"].shape
    jj, ii = np.nonzero(t["valid"])
    x, y = t["origin"][0] + ii * t["cell"], t["origin"][1] + jj * t["cell"]
    err = t["heights"][jj, ii] - _truth_nearest(BUNDLED, x, y)
    l_cell = traj.l.to_numpy()[tree.query(np.column_stack([x, y]))[1]]
    known = np.isfinite(err)
    assert known.mean() > 0.99 and (~inside(l_cell)).sum() > 10_000
    high = known & (err > 0.5)
    assert high.sum() <= 0.002 * known.sum(), high.mean()
    out = known & ~inside(l_cell)
    assert (high & out).sum() <= 0.005 * out.sum(), (high & out).sum() / out.sum()
    # Every cell holding a true ground return (its true position, truth/returns.parquet)
    # within the corridor keeps its ground.
    ret = pd.read_parquet(BUNDLED / "truth" / "returns.parquet", columns=["label", "x", "y"])
    g = ret[ret.label == "ground"]
    d, _ = tree.query(g[["x", "y"]].to_numpy())
    i = np.rint((g.x.to_numpy() - t["origin"][0]) / t["cell"]).astype(np.int64)
    j = np.rint((g.y.to_numpy() - t["origin"][1]) / t["cell"]).astype(np.int64)
    near = (d < 3.5) & (i >= 0) & (j >= 0) & (i < nx) & (j < ny)
    cells = np.unique(j[near] * nx + i[near])
    kept = t["valid"].ravel()[cells]
    cj, ci = np.divmod(cells, nx)
    xy = np.column_stack([t["origin"][0] + ci * t["cell"], t["origin"][1] + cj * t["cell"]])
    l_g = traj.l.to_numpy()[tree.query(xy)[1]]
    assert kept.mean() >= 0.99 and kept[~inside(l_g)].mean() >= 0.98
