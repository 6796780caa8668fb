"""`aamr ingest`: the registration against analytic cases and the generator's truth,
and every kind of bad input."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from aamr_pipeline.config import InsConfig, load_named
from aamr_pipeline.errors import DataError
from aamr_pipeline.frames import euler_to_matrix, matrix_from_quat, quat_from_matrix
from aamr_pipeline.geodesy import EnuOrigin
from aamr_pipeline.ingest.poses import order_records, vehicle_poses
from aamr_pipeline.ingest.register import (
    beam_times,
    interpolate,
    locate,
    sanitise_ranges,
    transform,
)
from aamr_pipeline.ingest.run import IngestOptions, run_ingest
from aamr_pipeline.ingest.types import InsRecords
from tests.conftest import BUNDLED, aamr

CFG = load_named("aamr")


def ingest(ds: Path, run: Path, **kw) -> dict:
    return run_ingest(ds, run, CFG, IngestOptions(**kw))


def registration_error(ds: Path, run: Path, label: str | None = None):
    pts = pd.read_parquet(run / "ingest" / "points.parquet")
    ret = pd.read_parquet(ds / "truth" / "returns.parquet")
    m = pts.merge(ret, on=["scan", "beam"], suffixes=("", "_true"))
    assert len(m) == len(pts)
    if label is not None:
        m = m[m.label == label]
    return np.linalg.norm(
        m[["x", "y", "z"]].to_numpy() - m[["x_true", "y_true", "z_true"]].to_numpy(), axis=1
    )


# ----------------------------------------------------------------------------- units
def test_beam_times_plain_and_interlaced():
    tb = beam_times(np.array([10.0]), np.array([0.001]), 4)
    assert np.allclose(tb, [[10.0, 10.001, 10.002, 10.003]])
    tb = beam_times(np.array([10.0]), np.array([0.001]), 4, interlace=2, mirror_period_s=0.5)
    assert np.allclose(tb, [[10.0, 10.501, 10.002, 10.503]])


def test_sanitise_reasons():
    r = np.array([[np.nan, 0.0, 81.83, 90.0, 0.05, 5.0, np.inf, 80.0]])
    ok, why = sanitise_ranges(r, [0.1], [80.0], 81.83)
    assert ok.tolist() == [[False, False, False, False, False, True, False, True]]
    assert why.tolist() == [[0, 1, 2, 3, 4, -1, 0, -1]]


def test_locate_never_extrapolates_or_bridges_gaps():
    t = np.array([0.0, 0.01, 0.02, 0.5, 0.51])
    idx, frac, why = locate(t, np.array([-0.001, 0.005, 0.02, 0.3, 0.505, 0.52]), 0.05)
    assert why.tolist() == [0, -1, -1, 1, -1, 0]
    assert idx[1] == 0 and np.isclose(frac[1], 0.5)
    assert idx[4] == 3 and np.isclose(frac[4], 0.5)


def test_interpolate_slerp_and_transform_analytic():
    pos = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    q = quat_from_matrix(euler_to_matrix(np.zeros(2), np.zeros(2), np.array([0.0, np.pi / 2])))
    p, qi = interpolate(np.array([0]), np.array([0.5]), pos, q)
    assert np.allclose(p, [[0.5, 0, 0]])
    R = matrix_from_quat(qi)[0]
    assert np.allclose(R, euler_to_matrix(0, 0, np.pi / 4), atol=1e-12)
    # Laser 1 m ahead and 1 m up, pitched 90 deg down: a 2 m range at bearing 0 hits the
    # point 1 m ahead, 1 m below the vehicle, rotated by the vehicle's 45 deg yaw.
    xyz = transform(
        p,
        qi,
        np.array([2.0]),
        np.array([0.0]),
        np.array([1.0, 0, 1.0]),
        euler_to_matrix(0, np.pi / 2, 0),
    )
    c = np.cos(np.pi / 4)
    assert np.allclose(xyz, [[0.5 + c, c, -1.0]], atol=1e-12)


def _records(n=50, seed=0):
    rng = np.random.default_rng(seed)
    t = 100.0 + np.arange(n) * 0.01
    return InsRecords(
        t=t,
        kind="geodetic_ned",
        source="mem",
        lat_deg=40.6 + np.cumsum(rng.normal(0, 1e-7, n)),
        lon_deg=-80.0 + np.cumsum(rng.normal(0, 1e-7, n)),
        h_m=300 + rng.normal(0, 0.01, n),
        roll=rng.normal(0, 0.05, n),
        pitch=rng.normal(0, 0.05, n),
        heading=rng.uniform(0, 6.28, n),
    )


INS = InsConfig(lever_arm_m=[-0.3, 0.0, 1.1])


@given(st.permutations(list(range(50))))
@settings(max_examples=30, deadline=None)
def test_shuffled_ins_gives_the_same_poses(perm):
    ins = _records()
    origin = EnuOrigin(40.6, -80.0, 300.0)
    ref = vehicle_poses(order_records(ins, []), INS, origin)
    idx = np.asarray(perm)
    shuffled = InsRecords(
        t=ins.t[idx],
        kind=ins.kind,
        source="mem",
        lat_deg=ins.lat_deg[idx],
        lon_deg=ins.lon_deg[idx],
        h_m=ins.h_m[idx],
        roll=ins.roll[idx],
        pitch=ins.pitch[idx],
        heading=ins.heading[idx],
    )
    warnings: list[str] = []
    got = vehicle_poses(order_records(shuffled, warnings), INS, origin)
    assert np.array_equal(got.t, ref.t)
    assert np.allclose(got.position, ref.position, atol=1e-12)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", got.quat, ref.quat)), 1.0)
    if not np.array_equal(idx, np.arange(50)):
        assert any("sorted" in w for w in warnings)


def test_repeated_records_dropped_conflicting_ones_refused():
    ins = _records(10)
    idx = np.array([0, 1, 2, 2, 3, 4, 5, 6, 7, 8, 9])
    rep = InsRecords(
        t=ins.t[idx],
        kind=ins.kind,
        source="ins.csv",
        lat_deg=ins.lat_deg[idx],
        lon_deg=ins.lon_deg[idx],
        h_m=ins.h_m[idx],
        roll=ins.roll[idx],
        pitch=ins.pitch[idx],
        heading=ins.heading[idx],
    )
    warnings: list[str] = []
    assert len(order_records(rep, warnings)) == 10 and "repeated" in warnings[0]
    rep.h_m = rep.h_m.copy()
    rep.h_m[3] += 1.0
    with pytest.raises(DataError, match="ins.csv: two different INS records share the time"):
        order_records(rep, [])


# ----------------------------------------------------------------------------- accuracy
def test_exact_data_registers_to_the_truth(soergel_exact, tmp_path):
    m = ingest(soergel_exact, tmp_path / "run")
    err = registration_error(soergel_exact, tmp_path / "run")
    assert np.median(err) <= 1e-3 and np.quantile(err, 0.999) <= 5e-3
    assert m.counts["dropped"]["outside_span"] == 0
    assert m.counts["points"] == len(err)
    out = tmp_path / "run" / "ingest"
    assert sorted(p.name for p in out.iterdir()) == [
        "cloud.ply",
        "manifest.json",
        "points.parquet",
        "trajectory.parquet",
    ]
    pts = pq.read_table(out / "points.parquet")
    assert pts.column_names == ["t", "x", "y", "z", "range", "bearing", "intensity", "scan", "beam"]
    traj = pd.read_parquet(out / "trajectory.parquet")
    truth = pd.read_parquet(soergel_exact / "truth" / "trajectory.parquet")
    assert list(traj.columns) == ["t", "x", "y", "z", "roll", "pitch", "yaw", "l"]
    assert np.abs(traj[["x", "y", "z"]].to_numpy() - truth[["x", "y", "z"]].to_numpy()).max() < 1e-4
    assert np.abs(traj.l - truth.l).max() < 2e-3
    head = (out / "cloud.ply").read_bytes()[:200].decode("ascii", "replace")
    assert f"element vertex {len(err)}" in head and "property double x" in head
    man = json.loads((out / "manifest.json").read_text())
    assert man["inputs"]["dataset/ins"]["sha256"]
    assert man["enu_origin"]["lat_deg"] == pytest.approx(40.6359)


def test_wrong_clock_offset_visibly_worsens_the_cloud(soergel_exact, tmp_path):
    ingest(soergel_exact, tmp_path / "good")
    ingest(soergel_exact, tmp_path / "zero", time_offset_s=0.0)
    ingest(soergel_exact, tmp_path / "flip", time_offset_s=-0.020)
    good = np.median(registration_error(soergel_exact, tmp_path / "good"))
    zero = np.median(registration_error(soergel_exact, tmp_path / "zero"))
    flip = np.median(registration_error(soergel_exact, tmp_path / "flip"))
    # 20 ms at about 1 m/s is about 2 cm along track; the wrong sign doubles it.
    assert zero > 10 * max(good, 1e-4) and 0.01 < zero < 0.04
    assert flip > 1.6 * zero


def test_default_noise_error_is_the_injected_error(tmp_path):
    ingest(BUNDLED, tmp_path / "run")
    err = registration_error(BUNDLED, tmp_path / "run", label="ground")
    info = json.loads((BUNDLED / "truth" / "meta.json").read_text())["summary"]
    pos = info["ins_injected_error"]["position_rms_3d_m"]
    att = np.radians(np.sqrt(np.mean(np.square(info["ins_injected_error"]["attitude_rms_deg"]))))
    expected = np.sqrt(pos**2 + (att * 5.0) ** 2 + info["range_noise_rms_m"] ** 2)
    rms = float(np.sqrt(np.mean(err**2)))
    assert 0.6 * expected < rms < 1.4 * expected, (rms, expected)


# ----------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def small(small_native) -> Path:
    return small_native


def corrupt(small: Path, tmp_path: Path, name: str = "bad") -> Path:
    ds = tmp_path / name
    shutil.copytree(small, ds)
    return ds


def edit_toml(ds: Path, fn) -> None:
    doc = tomllib.loads((ds / "dataset.toml").read_text())
    fn(doc)
    (ds / "dataset.toml").write_text(tomli_w.dumps(doc))


def expect_failure(ds: Path, tmp_path: Path, *fragments: str) -> str:
    run = tmp_path / "run"
    proc = aamr("ingest", str(ds), "--out", str(run), check=False)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    for f in fragments:
        assert f in lines[0], lines[0]
    assert not (run / "ingest").exists()
    assert not any(p.name.startswith(".") for p in run.glob("*")) if run.exists() else True
    return lines[0]


def test_shuffled_ins_file_ingests_with_a_warning(small, tmp_path):
    ds = corrupt(small, tmp_path)
    ins = pd.read_csv(ds / "ins.csv")
    ins.sample(frac=1.0, random_state=1).to_csv(ds / "ins.csv", index=False)
    ingest(small, tmp_path / "a")
    m = ingest(ds, tmp_path / "b")
    assert any("sorted" in w for w in m.warnings)
    a = pd.read_parquet(tmp_path / "a" / "ingest" / "points.parquet")
    b = pd.read_parquet(tmp_path / "b" / "ingest" / "points.parquet")
    assert np.allclose(a[["x", "y", "z"]], b[["x", "y", "z"]], atol=1e-9)


def test_duplicate_conflicting_ins_times_fail(small, tmp_path):
    ds = corrupt(small, tmp_path)
    ins = pd.read_csv(ds / "ins.csv")
    ins.loc[5, "time_sow_s"] = ins.loc[4, "time_sow_s"]
    ins.to_csv(ds / "ins.csv", index=False)
    expect_failure(ds, tmp_path, str(ds / "ins.csv"), "share the time")


def test_ins_gap_inside_the_laser_span_fails(small, tmp_path):
    ds = corrupt(small, tmp_path)
    ins = pd.read_csv(ds / "ins.csv")
    mid = len(ins) // 2
    ins.drop(index=range(mid, mid + 150)).to_csv(ds / "ins.csv", index=False)
    expect_failure(ds, tmp_path, str(ds / "ins.csv"), "INS gaps", "first gap")


def test_laser_outside_the_ins_span_fails(small, tmp_path):
    ds = corrupt(small, tmp_path)
    scans = pq.read_table(ds / "scans.parquet")
    stamp = pa.array(scans.column("stamp").to_numpy() + 3600.0)
    pq.write_table(scans.set_column(0, "stamp", stamp), ds / "scans.parquet")
    expect_failure(ds, tmp_path, str(ds / "scans.parquet"), "no laser beam falls inside")


def test_all_ranges_nan_fails(small, tmp_path):
    ds = corrupt(small, tmp_path)
    scans = pq.read_table(ds / "scans.parquet")
    n = len(scans.column("ranges")[0])
    nan = pa.array([[float("nan")] * n] * scans.num_rows, pa.list_(pa.float32()))
    i = scans.column_names.index("ranges")
    pq.write_table(scans.set_column(i, "ranges", nan), ds / "scans.parquet")
    expect_failure(ds, tmp_path, str(ds / "scans.parquet"), "no valid range", "not_finite")


def test_degrees_in_a_radian_field_are_caught(small, tmp_path):
    ds = corrupt(small, tmp_path)
    ins = pd.read_csv(ds / "ins.csv").rename(columns={"heading_deg": "heading_rad"})
    ins.to_csv(ds / "ins.csv", index=False)
    expect_failure(ds, tmp_path, str(ds / "ins.csv"), "heading", "out of range")


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda d: d.pop("ins"), "ins: Field required"),
        (lambda d: d["laser"].update(interlace="two"), "laser.interlace"),
        (lambda d: d["time"].update(gps_week=-3), "time.gps_week"),
        (lambda d: d["ins"].update(format="xls"), "ins.format"),
    ],
)
def test_bad_dataset_toml_fields(small, tmp_path, edit, fragment):
    ds = corrupt(small, tmp_path)
    edit_toml(ds, edit)
    expect_failure(ds, tmp_path, str(ds / "dataset.toml"), fragment)


def test_source_path_outside_the_dataset_is_refused(small, tmp_path):
    ds = corrupt(small, tmp_path)
    (tmp_path / "elsewhere.csv").write_text((ds / "ins.csv").read_text())
    edit_toml(ds, lambda d: d["ins"].update(path="../elsewhere.csv"))
    expect_failure(ds, tmp_path, "points outside the dataset folder")
    edit_toml(ds, lambda d: d["ins"].update(path=str(tmp_path / "elsewhere.csv")))
    expect_failure(ds, tmp_path, "is absolute")


def test_missing_dataset_and_missing_source(small, tmp_path):
    expect_failure(tmp_path / "nope", tmp_path, str(tmp_path / "nope"), "does not exist")
    ds = corrupt(small, tmp_path)
    (ds / "scans.parquet").unlink()
    expect_failure(ds, tmp_path, "scans.parquet", "does not exist")


def test_a_failed_ingest_keeps_the_previous_output(small, tmp_path):
    run = tmp_path / "run"
    ingest(small, run)
    before = (run / "ingest" / "manifest.json").read_bytes()
    ds = corrupt(small, tmp_path)
    (ds / "ins.csv").write_text("time_sow_s,lat_deg\n1,2\n")
    proc = aamr("ingest", str(ds), "--out", str(run), check=False)
    assert proc.returncode == 2
    assert (run / "ingest" / "manifest.json").read_bytes() == before
    assert [p.name for p in run.iterdir()] == ["ingest"]


def test_interlaced_scans_register_exactly(tmp_path):
    from tests.conftest import synth_lib

    ds = tmp_path / "il"
    synth_lib(ds, scenario="random", seed=5, length_m=1.0, noise=False, resolution_deg=0.5)
    ingest(ds, tmp_path / "run")
    err = registration_error(ds, tmp_path / "run")
    assert np.median(err) <= 1e-3 and np.quantile(err, 0.999) <= 5e-3
    # Ignoring the interlace (every beam in the first sweep) would be visibly wrong: an
    # interlace that the stated resolution does not sweep is refused where it enters.
    from aamr_pipeline.errors import ConfigError
    from aamr_pipeline.ingest.dataset import Dataset

    edit_toml(ds, lambda d: d["laser"].update(interlace=1))
    with pytest.raises(ConfigError, match="interlace 1 does not match"):
        Dataset(ds)


def test_a_run_across_a_gps_week_boundary(small, tmp_path):
    """INS and laser both in GPS seconds of week, the run crossing Sunday 00:00: the
    times after the boundary restart at 0 in both files; the cloud is the same as the
    same run inside one week."""
    week_s = 604800.0
    ds = corrupt(small, tmp_path, "week")
    ins = pd.read_csv(ds / "ins.csv")
    doc = tomllib.loads((ds / "dataset.toml").read_text())
    t0 = ins.time_sow_s.iloc[0]
    span = ins.time_sow_s.iloc[-1] - t0
    shift = week_s - span / 2 - t0  # the boundary falls in the middle of the run
    from aamr_pipeline.timebase import unix_to_gps_sow

    scans = pq.read_table(ds / "scans.parquet")
    stamps = unix_to_gps_sow(
        scans.column("stamp").to_numpy(), doc["time"]["gps_week"], doc["time"]["leap_seconds_s"]
    )
    # The same run shifted into one week (reference) and across the boundary (wrapped).
    ref = corrupt(small, tmp_path, "ref")
    for target, wrap in ((ref, False), (ds, True)):
        ti = ins.time_sow_s + shift - (span if not wrap else 0.0)
        ts = stamps + shift - (span if not wrap else 0.0)
        if wrap:
            ti, ts = np.mod(ti, week_s), np.mod(ts, week_s)
        ins.assign(time_sow_s=ti).to_csv(target / "ins.csv", index=False)
        pq.write_table(
            scans.set_column(scans.schema.get_field_index("stamp"), "stamp", pa.array(ts)),
            target / "scans.parquet",
        )
        l0 = doc["analysis"]["l_origin_time_s"] + shift - (span if not wrap else 0.0)

        def to_sow(d, l0=l0):
            d["laser"]["time_base"] = "gps_sow"
            d["analysis"]["l_origin_time_s"] = l0  # in the unwrapped INS time

        edit_toml(target, to_sow)
    assert (np.diff(np.mod(ins.time_sow_s + shift, week_s)) < 0).any()  # it does wrap
    m = ingest(ds, tmp_path / "a")
    assert any("week boundary" in w for w in m.warnings)
    ingest(ref, tmp_path / "b")
    a = pd.read_parquet(tmp_path / "a" / "ingest" / "points.parquet")
    b = pd.read_parquet(tmp_path / "b" / "ingest" / "points.parquet")
    assert len(a) == len(b) > 0
    assert np.allclose(a[["x", "y", "z"]], b[["x", "y", "z"]], atol=1e-6)
    assert np.allclose(a.t - b.t, span, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(min_value=6, max_value=400),
    half=st.integers(min_value=2, max_value=40),
    order=st.integers(min_value=2, max_value=3),
    deriv=st.integers(min_value=0, max_value=2),
    delta=st.sampled_from([1.0, 0.02, 0.005]),
    seed=st.integers(min_value=0, max_value=2**32 - 1),
)
def test_savitzky_golay_is_scipys(n, half, order, deriv, delta, seed):
    """The Savitzky-Golay filter in NumPy (filters.savgol: ingest's travelled distance,
    a quadratic; the contact model's path derivatives, a cubic's first and second)
    equals scipy.signal.savgol_filter's, edges included, to 1e-9 of the values on a
    random walk, for a series and for columns."""
    from scipy.signal import savgol_filter

    from aamr_pipeline.filters import savgol

    window = min(2 * half + 1, n - 1 - n % 2)  # odd, at least 5, shorter than the data
    v = np.cumsum(np.random.default_rng(seed).standard_normal((n, 2)), axis=0) + [250.0, -80.0]
    for x in (v, v[:, 0]):
        want = savgol_filter(x, window, order, deriv=deriv, delta=delta, axis=0)
        got = savgol(x, window, order, deriv, delta)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * max(1.0, np.abs(want).max()))


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(min_value=0, max_value=300),
    seed=st.integers(min_value=0, max_value=2**32 - 1),
)
def test_the_second_order_recursion_is_scipys_lfilter(n, seed):
    """The contact model's recursion (robot.recursion.second_order, compiled) equals
    scipy.signal.lfilter with the same order-2 filter, to 1e-12 of the values."""
    from scipy.signal import lfilter

    from aamr_pipeline.robot.recursion import second_order

    rng = np.random.default_rng(seed)
    r, th = rng.uniform(0.5, 0.999), rng.uniform(0.01, 3.0)  # stable poles r e^(+-i th)
    a = np.array([1.0, -2 * r * np.cos(th), r * r]) * rng.uniform(0.5, 2.0)
    b = rng.normal(size=3)
    x = rng.normal(size=n)
    want = lfilter(b, a, x)
    np.testing.assert_allclose(
        second_order(b, a, x), want, rtol=0, atol=1e-12 * max(1.0, np.abs(want).max(initial=0))
    )


def _block_with_every_case(rng, n_scans=60, n_beams=91):
    """A block and its registration: poses at 100 Hz with a 0.2 s gap, turning and
    climbing; scans before, over and after the poses; every invalid range; two mirror
    faces; the angles change from scan to scan now and then."""
    from aamr_pipeline.frames import quat_from_matrix
    from aamr_pipeline.ingest.register import LaserClock, Registration
    from aamr_pipeline.ingest.types import ScanBlock

    t = np.arange(0.0, 1.0, 0.01)
    t = np.concatenate([t[t < 0.4], t[t > 0.6]])  # a 0.2 s gap
    t = np.concatenate([t, [t[-1] + 0.01, t[-1] + 0.01 + 1e-12]])  # a tiny interval
    pos = np.column_stack([3e5 + 2.0 * t, 4e6 + 0.5 * t**2, 100.0 + 0.1 * np.sin(5 * t)])
    quat = np.array(
        [quat_from_matrix(euler_to_matrix(0.1 * np.sin(3 * a), 0.05 * a, 1.0 + 2 * a)) for a in t]
    )
    quat[::7] *= -1  # either sign of a quaternion is the same rotation
    clock = LaserClock("unix", "unix", None, 0.0, 0.0, float(t[0]))
    reg = Registration.of(
        t, pos, quat, [0.5, 0.0, 1.2], [0.0, 20.0, 0.0], clock,
        interlace=2, mirror_period_s=1e-3, max_pose_gap_s=0.05, no_return_value_m=8.191,
    )  # fmt: skip
    stamps = np.linspace(-0.05, 1.05, n_scans)
    gap_start = t[np.argmax(np.diff(t) > 0.1)]
    stamps[10] = gap_start  # the first beam exactly on the pose where the gap starts
    ranges = rng.uniform(0.5, 12.0, (n_scans, n_beams))
    for value, share in ((np.nan, 0.02), (np.inf, 0.01), (0.0, 0.02), (-1.0, 0.01), (8.191, 0.03)):
        ranges[rng.random(ranges.shape) < share] = value
    ranges[10, 0] = 5.0  # the beam on the pose is valid
    angle_min = np.where(np.arange(n_scans) % 17 == 3, -1.5, -np.pi / 2)
    block = ScanBlock(
        stamps=stamps,
        ranges=ranges,
        intensities=rng.uniform(0, 200, ranges.shape),
        angle_min=angle_min,
        angle_increment=np.full(n_scans, np.pi / (n_beams - 1)),
        time_increment=np.full(n_scans, 1 / 75 / 360),
        range_min=np.full(n_scans, 0.7),
        range_max=np.full(n_scans, 11.0),
        first_scan=123,
    )
    return block, reg


@pytest.mark.parametrize("seed", [0, 1])
def test_the_compiled_core_equals_the_numpy_core_field_by_field(seed):
    """The compiled registration core (numba) against the NumPy one on a block with
    every case: the same points (times and coordinates to 1e-9, every other field
    exactly), the same drop counts by reason, time span and first pose gap."""
    from aamr_pipeline.ingest.register import register_block

    block, reg = _block_with_every_case(np.random.default_rng(seed))
    ref = register_block(block, reg, compiled=False)
    out = register_block(block, reg, compiled=True)
    assert out.dropped == ref.dropped and out.beams == ref.beams
    assert all(n > 0 for n in ref.dropped.values())
    assert out.t_span == ref.t_span and out.first_gap == ref.first_gap is not None
    assert ref.n_points > 1000 and list(out.points) == list(ref.points)
    for k, v in ref.points.items():
        assert out.points[k].dtype == v.dtype, k
        if k in ("t", "x", "y", "z"):
            np.testing.assert_allclose(out.points[k], v, rtol=0, atol=1e-9)
        else:
            np.testing.assert_array_equal(out.points[k], v)


def test_ingest_with_the_compiled_core_writes_the_same_cloud(tmp_path):
    """`[compute] kernels = "compiled"`: the bundled sample's points.parquet holds the
    same rows as with the NumPy core (`"numpy"`; coordinates and times to 1e-9, the rest
    exactly)."""
    fast = CFG.model_copy(
        update={"compute": CFG.compute.model_copy(update={"kernels": "compiled"})}
    )
    ref = CFG.model_copy(update={"compute": CFG.compute.model_copy(update={"kernels": "numpy"})})
    run_ingest(BUNDLED, tmp_path / "numpy", ref, IngestOptions())
    run_ingest(BUNDLED, tmp_path / "compiled", fast, IngestOptions())
    a = pd.read_parquet(tmp_path / "numpy" / "ingest" / "points.parquet")
    b = pd.read_parquet(tmp_path / "compiled" / "ingest" / "points.parquet")
    assert len(a) > 100_000 and list(a.columns) == list(b.columns)
    for c in a.columns:
        if c in ("t", "x", "y", "z"):
            np.testing.assert_allclose(b[c], a[c], rtol=0, atol=1e-9)
        else:
            np.testing.assert_array_equal(b[c], a[c])


# ----------------------------------------------------------------------------- own rates
def _fix_imu(t_fix, t_imu) -> InsRecords:
    """Fixes of a vehicle driving east at 2 m/s, an IMU yawing at 0.2 rad/s: both
    analytic, each at its own times."""
    from aamr_pipeline.geodesy import LocalENU

    origin = EnuOrigin(40.6, -80.0, 300.0)
    east = 2.0 * t_fix
    lat, lon, h = LocalENU(origin).to_geodetic(east, np.zeros_like(east), np.zeros_like(east))
    yaw = 0.2 * t_imu
    q = np.column_stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)])
    return InsRecords(
        t=t_fix,
        kind="geodetic_enu",
        source="fix",
        lat_deg=lat,
        lon_deg=lon,
        h_m=h,
        att_t=t_imu,
        att_quat_xyzw=q,
        att_source="imu",
    )


def test_fix_and_imu_each_at_their_own_rate():
    """2 Hz fixes and a 50 Hz IMU on one time line: the positions linear between the
    fixes, the attitude slerped between the IMU's own records (exact: the motion is
    linear and the yaw rate constant), the gap limit the smaller of the two."""
    from aamr_pipeline.ingest.poses import GapRule, combine_rates

    t_fix, t_imu = np.arange(0, 10.01, 0.5), np.arange(0.013, 9.9, 0.02)
    ins = _fix_imu(t_fix, t_imu)
    merged, limit, rule = combine_rates(ins, GapRule(5.0))
    assert limit == pytest.approx(5 * 0.02) and "attitude 20.0 ms" in rule
    t = merged.t
    assert set(np.round(t_imu, 9)) <= set(np.round(t, 9))  # every IMU time kept
    assert t[0] >= t_imu[0] and t[-1] <= t_imu[-1]  # within both spans
    q = merged.quat_xyzw
    yaw = 2 * np.arctan2(q[:, 2], q[:, 3])
    np.testing.assert_allclose(yaw, 0.2 * t, atol=1e-9)
    from aamr_pipeline.geodesy import LocalENU

    e, n, _ = LocalENU(EnuOrigin(40.6, -80.0, 300.0)).to_enu(
        merged.lat_deg, merged.lon_deg, merged.h_m
    )
    np.testing.assert_allclose(e, 2.0 * t, atol=1e-6)
    np.testing.assert_allclose(n, 0.0, atol=1e-6)
    assert np.diff(t).max() <= limit  # no gap on the line


def test_a_gap_of_either_source_is_a_gap_of_the_line():
    """A fix missing for 3 s (6 intervals of 0.5 s: more than 5) and an IMU silent for
    0.2 s (10 intervals): each leaves one interval longer than the line's limit."""
    from aamr_pipeline.ingest.poses import GapRule, combine_rates

    t_fix = np.concatenate([np.arange(0, 3.01, 0.5), np.arange(6.0, 10.01, 0.5)])
    t_imu = np.arange(0.013, 9.9, 0.02)
    t_imu = t_imu[(t_imu < 8.0) | (t_imu > 8.2)]
    merged, limit, _ = combine_rates(_fix_imu(t_fix, t_imu), GapRule(5.0))
    long = np.flatnonzero(np.diff(merged.t) > limit)
    spans = [(merged.t[k], merged.t[k + 1]) for k in long]
    assert len(spans) == 2
    assert spans[0][0] == pytest.approx(3.0) and spans[0][1] == pytest.approx(6.0)
    assert spans[1][0] < 8.0 + 1e-9 and spans[1][1] > 8.2 - 1e-9
    # An absolute limit replaces the rule of intervals.
    _, lim_abs, rule = combine_rates(_fix_imu(t_fix, t_imu), GapRule(5.0, 0.3))
    assert lim_abs == 0.3 and "max_pose_gap_s = 0.3" in rule


def test_init_writes_a_native_dataset(small_native, tmp_path):
    """`aamr init` on a folder of native logs: formats, time bases, the GPS week and its
    leap seconds from the scans' UNIX stamps, the origin from the first INS record; the
    rig as given; the dataset then ingests to the same cloud as the original."""
    ds = tmp_path / "own"
    ds.mkdir()
    for name in ("ins.csv", "scans.parquet"):
        shutil.copy(small_native / name, ds / name)
    orig = tomllib.loads((small_native / "dataset.toml").read_text())
    lc, ic = orig["sensors"]["laser"], orig["sensors"]["ins"]
    fmt = lambda v: ",".join(str(x) for x in v)  # noqa: E731
    aamr(
        "init",
        str(ds),
        "--mount-xyz",
        fmt(lc["mount_xyz_m"]),
        "--mount-rpy",
        fmt(lc["mount_rpy_deg"]),
        "--lever-arm",
        fmt(ic["lever_arm_m"]),
    )
    doc = tomllib.loads((ds / "dataset.toml").read_text())
    assert doc["ins"]["format"] == "native" and doc["ins"]["time_base"] == "gps_sow"
    assert doc["laser"]["format"] == "native" and doc["laser"]["time_base"] == "unix"
    assert doc["time"]["gps_week"] == orig["time"]["gps_week"]
    assert doc["time"]["leap_seconds_s"] == orig["time"]["leap_seconds_s"]
    ins = pd.read_csv(ds / "ins.csv")
    assert doc["frame"]["enu_origin"]["lat_deg"] == pytest.approx(ins.lat_deg.iloc[0], abs=1e-12)
    # The synthetic log's clock offset and no-return value, which no log states.
    doc["sensors"]["laser"]["time_offset_s"] = lc["time_offset_s"]
    doc["sensors"]["laser"]["no_return_value_m"] = lc["no_return_value_m"]
    doc["frame"]["enu_origin"] = orig["frame"]["enu_origin"]
    doc["analysis"] = orig["analysis"]
    (ds / "dataset.toml").write_text(tomli_w.dumps(doc))
    a, b = tmp_path / "a", tmp_path / "b"
    aamr("ingest", str(small_native), "--out", str(a))
    aamr("ingest", str(ds), "--out", str(b))
    pa_, pb = (pq.read_table(r / "ingest" / "points.parquet").to_pandas() for r in (a, b))
    assert len(pa_) == len(pb)
    np.testing.assert_array_equal(pa_[["x", "y", "z"]].to_numpy(), pb[["x", "y", "z"]].to_numpy())


def test_returns_on_the_vehicle_itself(small_native, tmp_path):
    """Beam 0 (bearing -90 deg, to the right) of every scan cut to 0.3 m: from the laser
    at (1.2, 0, 1.46) m it lands at y = -0.3 m beside the laser, on the vehicle
    ([sensors.vehicle]'s 1.83 x 1.22 m, 1.5 m high): ingest says so naming
    sensors.laser.range_min_m; stated at 0.5 m, those returns are dropped and nothing is
    said."""
    ds = tmp_path / "ds"
    shutil.copytree(small_native, ds)
    t = pq.read_table(ds / "scans.parquet").to_pandas()
    t["ranges"] = [np.r_[0.3, r[1:]] for r in t.ranges]
    pq.write_table(pa.Table.from_pandas(t, preserve_index=False), ds / "scans.parquet")
    m = ingest(ds, tmp_path / "a")
    assert m.counts["returns_on_vehicle"] == len(t)
    said = [w for w in m.warnings if "on the vehicle itself" in w]
    assert len(said) == 1 and "sensors.laser.range_min_m" in said[0]
    doc = tomllib.loads((ds / "dataset.toml").read_text())
    doc["sensors"]["laser"]["range_min_m"] = 0.5
    (ds / "dataset.toml").write_text(tomli_w.dumps(doc))
    m = ingest(ds, tmp_path / "b")
    assert m.counts["returns_on_vehicle"] == 0
    assert m.counts["dropped"]["below_min"] >= len(t)
    assert not [w for w in m.warnings if "on the vehicle itself" in w]


def test_scans_as_they_are_written(small_native, tmp_path):
    """One scan's intensities of the wrong length leave that scan without intensity and
    the others with theirs; two scans swapped and one stamp repeated are said; a
    resolution stated for another mode than the scans' (0.5 deg with interlace 2 on
    1-degree scans) is refused naming the key."""
    ds = tmp_path / "ds"
    shutil.copytree(small_native, ds)
    t = pq.read_table(ds / "scans.parquet").to_pandas()
    keep = [np.asarray(x, dtype=float) for x in t.intensities]
    t["intensities"] = [x[:-1] if k == 3 else x for k, x in enumerate(keep)]
    st = t.stamp.to_numpy().copy()
    st[[5, 6]] = st[[6, 5]]
    st[9] = st[8]
    t["stamp"] = st
    pq.write_table(pa.Table.from_pandas(t, preserve_index=False), ds / "scans.parquet")
    m = ingest(ds, tmp_path / "a")
    p = pq.read_table(tmp_path / "a" / "ingest" / "points.parquet").to_pandas()
    assert (p.intensity[p.scan == 3] == 0).all()
    other = p[p.scan == 4]
    want = keep[4][other.beam.to_numpy()]
    np.testing.assert_allclose(other.intensity.to_numpy(), want.astype(np.float32))
    said = [w for w in m.warnings if "stamped before the scan ahead" in w]
    assert len(said) == 1 and said[0].split(":")[1].strip().startswith("1 scans")
    assert "and 1 with its stamp" in said[0]
    toml = ds / "dataset.toml"
    text = toml.read_text()
    assert "resolution_deg = 1.0" in text and "\ninterlace = 1\n" in text
    toml.write_text(
        text.replace("resolution_deg = 1.0", "resolution_deg = 0.5").replace(
            "\ninterlace = 1\n", "\ninterlace = 2\n"
        )
    )
    proc = aamr("ingest", str(ds), "--out", str(tmp_path / "b"), check=False)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "the scans step 1 deg" in proc.stderr and "sensors.laser.resolution_deg" in proc.stderr
    assert not (tmp_path / "b").exists()
