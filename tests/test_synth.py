"""`aamr synth`: the truth it writes is right, and the raw files agree with it."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from aamr_pipeline.config import VehicleSensorsConfig
from aamr_pipeline.frames import euler_to_matrix, interpolate_poses, ned_frd_to_enu_flu
from aamr_pipeline.geodesy import EnuOrigin, LocalENU, local_level_to_enu
from aamr_pipeline.grid import HeightGrid
from aamr_pipeline.sensors import beam_time_offsets
from aamr_pipeline.timebase import unix_to_gps_sow
from tests.conftest import BUNDLED, synth_lib


def load_dataset(ds: Path):
    meta = tomllib.loads((ds / "dataset.toml").read_text())
    sensors = VehicleSensorsConfig.model_validate(meta["sensors"])
    return meta, sensors


def truth_grid(ds: Path) -> HeightGrid:
    z = np.load(ds / "truth" / "terrain.npz")
    return HeightGrid(
        z["heights"].astype(float),
        float(z["origin"][0]),
        float(z["origin"][1]),
        float(z["cell"]),
        yaw=float(z["yaw"]),
    )


def truth_poses(ds: Path):
    traj = pd.read_parquet(ds / "truth" / "trajectory.parquet")
    R = euler_to_matrix(traj.roll.to_numpy(), traj.pitch.to_numpy(), traj.yaw.to_numpy())
    return traj, traj.t.to_numpy(), traj[["x", "y", "z"]].to_numpy(), R


def register_with_truth(ds: Path, offset_s: float | None = None):
    """Points from the raw scans and the *true* poses (a reference registration):
    returns (measured points, true points, labels) for beams with a return."""
    meta, sensors = load_dataset(ds)
    lc = sensors.laser
    scans = pq.read_table(ds / "scans.parquet").to_pandas()
    ranges = np.stack(scans.ranges.to_numpy()).astype(float)
    n_scan, n_beam = ranges.shape
    week, leap = meta["time"]["gps_week"], meta["time"]["leap_seconds_s"]
    off = lc.time_offset_s if offset_s is None else offset_s
    stamps = unix_to_gps_sow(scans.stamp.to_numpy(), week, leap) + off
    period = 1.0 / lc.mirror_hz
    dt = beam_time_offsets(n_beam, scans.time_increment.iloc[0], lc.interlace, period)
    t = (stamps[:, None] + dt[None, :]).ravel()
    bearing = np.tile(
        scans.angle_min.iloc[0] + np.arange(n_beam) * scans.angle_increment.iloc[0], n_scan
    )
    _, tt, p, R = truth_poses(ds)
    pv, Rv = interpolate_poses(tt, p, R, t)
    R_vl = euler_to_matrix(*np.radians(lc.mount_rpy_deg))
    origin = pv + Rv @ np.asarray(lc.mount_xyz_m)
    d_l = np.column_stack([np.cos(bearing), np.sin(bearing), np.zeros_like(bearing)])
    d = np.einsum("nij,nj->ni", Rv @ R_vl, d_l)
    r = ranges.ravel()
    pts = origin + r[:, None] * d
    ret = pq.read_table(ds / "truth" / "returns.parquet").to_pandas()
    assert (ret.scan.to_numpy() == np.repeat(np.arange(n_scan), n_beam)).all()
    assert (ret.beam.to_numpy() == np.tile(np.arange(n_beam), n_scan)).all()
    hit = (ret.label != "miss").to_numpy()
    assert np.all(r[~hit] == np.float32(lc.no_return_value_m))
    return pts[hit], ret.loc[hit, ["x", "y", "z"]].to_numpy(), ret.label[hit].to_numpy()


# ----------------------------------------------------------------------------- truth
def test_slope_truth_roll_is_the_cross_slope(slope_exact):
    planes = pd.read_parquet(slope_exact / "truth" / "planes.parquet")
    assert planes.valid.all()
    assert np.allclose(planes.roll, np.radians(10.0), atol=1e-9)
    assert np.allclose(planes.pitch, 0.0, atol=1e-9)
    assert list(planes.columns) == [
        "l",
        "t",
        "x",
        "y",
        "yaw",
        "h",
        "roll",
        "pitch",
        "nx",
        "ny",
        "nz",
        "valid",
        "observed_at",
    ]
    assert np.allclose(np.diff(planes.l), 0.02)


def test_negative_cross_slope(tmp_path):
    synth_lib(
        tmp_path / "s", scenario="slope", seed=1, length_m=1.0, noise=False, cross_slope_deg=-5.0
    )
    planes = pd.read_parquet(tmp_path / "s" / "truth" / "planes.parquet")
    assert np.allclose(planes.roll, np.radians(-5.0), atol=1e-9)


def test_bundled_soergel_roll_event():
    planes = pd.read_parquet(BUNDLED / "truth" / "planes.parquet")
    win = planes[(planes.l >= 0) & (planes.l <= 13.4)]
    assert win.valid.all()
    roll = np.degrees(win.roll.to_numpy())
    k = np.argmax(np.abs(roll))
    assert 15.0 <= abs(roll[k]) <= 17.0
    assert 9.5 <= win.l.iloc[k] <= 11.0
    # At about t = 7 s from l = 0, as in the paper's Figs 6 and 8.
    t0 = np.interp(0.0, planes.l, planes.t)
    assert 6.5 <= win.t.iloc[k] - t0 <= 7.5
    # A jump: from under 4 deg to over 14 deg within half a metre (a third of a second).
    l = win.l.to_numpy()
    before = l[(np.abs(roll) < 4.0) & (l < l[k])].max()
    rise = l[(np.abs(roll) > 14.0)].min()
    assert rise - before < 0.5
    # Elsewhere the lane is rough but gentle.
    assert np.abs(roll[l < 8.0]).max() < 4.0


def test_flat_vehicle_is_level_and_laser_meets_the_ground_4m_ahead(flat_exact):
    traj, tt, p, R = truth_poses(flat_exact)
    assert np.allclose(traj.z, 0.0, atol=1e-12)
    assert np.allclose(traj[["roll", "pitch"]], 0.0, atol=1e-12)
    meta, sensors = load_dataset(flat_exact)
    ret = pq.read_table(flat_exact / "truth" / "returns.parquet").to_pandas()
    g = ret[ret.label == "ground"]
    pv, Rv = interpolate_poses(tt, p, R, g.t.to_numpy())
    laser = pv + Rv @ np.asarray(sensors.laser.mount_xyz_m)
    ahead = np.einsum("ni,ni->n", g[["x", "y", "z"]].to_numpy() - laser, Rv[:, :, 0])
    # Every ground hit of a level push-broom lies on one line 1.46 / tan 20 = 4.01 m ahead.
    assert np.allclose(ahead, 1.46 / np.tan(np.radians(20.0)), atol=2e-3)
    info = json.loads((flat_exact / "truth" / "meta.json").read_text())
    assert abs(info["summary"]["ground_ahead_of_laser_m"] - 4.01) < 0.01


def test_ground_returns_lie_on_the_true_terrain(soergel_exact):
    ret = pq.read_table(soergel_exact / "truth" / "returns.parquet").to_pandas()
    grid = truth_grid(soergel_exact)
    g = ret[ret.label == "ground"]
    z, ok = grid.sample(g.x.to_numpy(), g.y.to_numpy())
    assert ok.mean() > 0.999
    err = np.abs(z[ok] - g.z.to_numpy()[ok])
    assert np.median(err) < 2e-4 and np.quantile(err, 0.999) < 2e-3
    # Grass returns stand 0-15 cm above the ground; canopy ones far higher.
    v = ret[ret.label == "vegetation"]
    zv, okv = grid.sample(v.x.to_numpy(), v.y.to_numpy())
    above = v.z.to_numpy()[okv] - zv[okv]
    grass = above[above < 0.5]
    assert grass.size > 1000
    assert grass.min() > -0.005 and grass.max() < 0.155
    assert (above > 1.0).sum() > 100  # canopies
    counts = ret.label.value_counts()
    assert counts["obstacle"] > 100 and counts["miss"] > 0


def test_raw_scans_register_exactly_with_the_true_poses(soergel_exact):
    """With --noise 0 the raw ranges, stamps, clock offset and mount reproduce every
    true hit: the dataset is self-consistent for ingest."""
    meas, true, labels = register_with_truth(soergel_exact)
    err = np.linalg.norm(meas - true, axis=1)
    assert np.median(err) < 1e-3 and np.quantile(err, 0.999) < 5e-3
    # Told 0 ms instead of the data's 20 ms, the cloud is visibly worse.
    meas0, _, _ = register_with_truth(soergel_exact, offset_s=0.0)
    err0 = np.linalg.norm(meas0 - true, axis=1)
    assert np.median(err0) > 10 * max(np.median(err), 1e-4)
    assert np.median(err0) > 5e-3


def test_exact_ins_log_reproduces_the_true_trajectory(soergel_exact):
    meta, sensors = load_dataset(soergel_exact)
    ins = pd.read_csv(soergel_exact / "ins.csv")
    enu = LocalENU(EnuOrigin(**meta["frame"]["enu_origin"]))
    e, n, u = enu.to_enu(ins.lat_deg, ins.lon_deg, ins.alt_m)
    roll, pitch, yaw = ned_frd_to_enu_flu(
        np.radians(ins.roll_deg), np.radians(ins.pitch_deg), np.radians(ins.heading_deg)
    )
    C = local_level_to_enu(ins.lat_deg.to_numpy(), ins.lon_deg.to_numpy(), enu.origin)
    R_ins = C @ euler_to_matrix(roll, pitch, yaw)
    p_vehicle = np.column_stack([e, n, u]) - R_ins @ np.asarray(sensors.ins.lever_arm_m)
    traj, tt, p, R = truth_poses(soergel_exact)
    assert np.allclose(ins.time_sow_s, tt, atol=1e-6)
    assert np.abs(p_vehicle - p).max() < 1e-4
    assert np.abs(R_ins - R).max() < 1e-7


def test_bundled_ins_error_is_pos_lv_like():
    meta, sensors = load_dataset(BUNDLED)
    ins = pd.read_csv(BUNDLED / "ins.csv")
    enu = LocalENU(EnuOrigin(**meta["frame"]["enu_origin"]))
    e, n, u = enu.to_enu(ins.lat_deg, ins.lon_deg, ins.alt_m)
    roll, pitch, yaw = ned_frd_to_enu_flu(
        np.radians(ins.roll_deg), np.radians(ins.pitch_deg), np.radians(ins.heading_deg)
    )
    traj, tt, p, R = truth_poses(BUNDLED)
    p_ins_true = p + R @ np.asarray(sensors.ins.lever_arm_m)
    err = np.column_stack([e, n, u]) - p_ins_true
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(rms > 0.002) and np.all(rms < 0.08)  # cm level
    info = json.loads((BUNDLED / "truth" / "meta.json").read_text())["summary"]
    assert np.allclose(rms, info["ins_injected_error"]["position_rms_m"], rtol=0.02)
    d_roll = np.degrees(roll - traj.roll.to_numpy())
    assert 0.003 < np.sqrt(np.mean(d_roll**2)) < 0.06


def test_bundled_range_noise_and_dropouts():
    info = json.loads((BUNDLED / "truth" / "meta.json").read_text())["summary"]
    # Gaussian 1 cm plus 1 cm quantisation: sqrt(0.01^2 + 0.01^2 / 12) = 1.04 cm.
    assert 0.0095 < info["range_noise_rms_m"] < 0.0115
    hits = info["returns"] - info["labels"]["miss"] + info["dropouts"]
    assert 0.003 < info["dropouts"] / hits < 0.007
    meas, true, labels = register_with_truth(BUNDLED)
    ground = labels == "ground"
    err = np.linalg.norm(meas[ground] - true[ground], axis=1)
    # Range noise only (true poses): RMS about the range noise.
    assert 0.008 < np.sqrt(np.mean(err**2)) < 0.013


def test_observed_at_precedes_the_footprint():
    planes = pd.read_parquet(BUNDLED / "truth" / "planes.parquet")
    win = planes[(planes.l >= 0) & (planes.l <= 13.4)]
    assert win.observed_at.notna().all()
    lead = (win.t - win.observed_at).to_numpy()
    # The laser sees flat ground 1.2 + 4.0 m ahead of the reference point at ~1.5 m/s, the
    # footprint's rear wheels 0.15 m behind it: about 3.5 s of preview; the bank's face,
    # turned towards the laser, is seen from further away.
    assert lead.min() > 3.0 and lead.max() < 6.0


def test_interlaced_half_degree_mode(tmp_path):
    ds = tmp_path / "il"
    synth_lib(ds, scenario="flat", seed=2, length_m=0.5, noise=False, resolution_deg=0.5)
    meta, sensors = load_dataset(ds)
    assert sensors.laser.interlace == 2 and "interlace" not in meta["laser"]
    scans = pq.read_table(ds / "scans.parquet").to_pandas()
    assert len(scans.ranges.iloc[0]) == 361
    assert np.allclose(np.diff(scans.stamp), 2 / 75.0, atol=1e-6)
    ret = pq.read_table(ds / "truth" / "returns.parquet").to_pandas()
    t0 = ret[ret.scan == 0].t.to_numpy()
    ti = scans.time_increment.iloc[0]
    assert np.isclose(t0[1] - t0[0], 1 / 75.0 + ti, atol=1e-9)  # second sweep
    assert np.isclose(t0[2] - t0[0], 2 * ti, atol=1e-9)
    meas, true, _ = register_with_truth(ds)
    assert np.median(np.linalg.norm(meas - true, axis=1)) < 1e-3


# ----------------------------------------------------------------------------- reproducible
def _files(ds: Path) -> dict[str, bytes]:
    return {str(p.relative_to(ds)): p.read_bytes() for p in sorted(ds.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes(tmp_path):
    a, b, c = tmp_path / "a" / "ds", tmp_path / "b" / "ds", tmp_path / "c" / "ds"
    for out, seed in ((a, 11), (b, 11), (c, 12)):
        synth_lib(out, scenario="random", seed=seed, length_m=1.0)
    fa, fb, fc = _files(a), _files(b), _files(c)
    assert fa.keys() == fb.keys()
    assert {
        "dataset.toml",
        "ins.csv",
        "scans.parquet",
        "truth/terrain.npz",
        "truth/trajectory.parquet",
        "truth/planes.parquet",
        "truth/returns.parquet",
        "truth/meta.json",
    } <= set(fa)
    for name in fa:
        assert fa[name] == fb[name], name
    assert fa["scans.parquet"] != fc["scans.parquet"]


@pytest.mark.slow
def test_bundled_sample_is_what_the_generator_makes(tmp_path):
    out = tmp_path / "soergel-sim"
    synth_lib(out, scenario="soergel", seed=7)
    assert (out / "dataset.toml").read_text() == (BUNDLED / "dataset.toml").read_text()
    for name in (
        "truth/planes.parquet",
        "truth/contacts.parquet",
        "truth/trajectory.parquet",
        "truth/returns.parquet",
        "scans.parquet",
    ):
        new = pq.read_table(out / name).to_pandas()
        old = pq.read_table(BUNDLED / name).to_pandas()
        assert list(new.columns) == list(old.columns)
        for col in new.columns:
            a, b = new[col].to_numpy(), old[col].to_numpy()
            if a.dtype == object and isinstance(a[0], np.ndarray):
                a, b = np.stack(a), np.stack(b)
            if np.issubdtype(np.asarray(a).dtype, np.floating):
                # Equal up to the last bits that another CPU's vector maths changes (float32
                # intensities of ~50 differ by an ulp, ray hits by microns), and a ray in
                # 10^4 that grazes an edge may land on the other side of it.
                close = np.isclose(a, b, rtol=1e-6, atol=1e-5, equal_nan=True)
                assert close.mean() > 0.9999, (name, col)
            else:
                assert (np.asarray(a) == np.asarray(b)).mean() > 0.9999, (name, col)


def test_only_the_papers_scenarios_claim_to_reproduce_it(soergel_exact, flat_exact):
    from aamr_pipeline.ingest.dataset import Dataset

    assert Dataset(soergel_exact).spec.analysis.compare_with_paper is True
    assert Dataset(flat_exact).spec.analysis.compare_with_paper is False
    assert "compare_with_paper = false" in (flat_exact / "dataset.toml").read_text()


def test_the_bundled_sample_lists_its_files(tmp_path):
    """truth/meta.json's ``files`` names every file of the bundled sample, so that its
    own command (`aamr synth data/soergel-sim ... --force`) may replace it; the list
    synth writes names every file it made, whatever the format."""
    from aamr_pipeline.synth.generate import MARKER, check_replaceable

    def listed(ds):
        return sorted(p.relative_to(ds).as_posix() for p in ds.rglob("*") if p.is_file())

    assert json.loads((BUNDLED / MARKER).read_text())["files"] == listed(BUNDLED)
    check_replaceable(BUNDLED)
    out = tmp_path / "bag"
    synth_lib(out, scenario="flat", seed=3, length_m=0.5, noise=False, format="rosbag2")
    assert json.loads((out / MARKER).read_text())["files"] == listed(out)
