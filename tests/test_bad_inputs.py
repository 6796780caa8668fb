"""Bad input, as a careless user gives it: one line naming the file and the problem,
exit 2, no traceback, and the earlier good outputs byte-identical."""

from __future__ import annotations

import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tests.conftest import ROOT, aamr


@pytest.fixture(scope="module")
def good_run(small_native, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("bad-inputs") / "run"
    aamr("run", str(small_native), "--out", str(run))
    return run


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _refused(proc, *fragments: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for f in fragments:
        assert f in lines[0], lines[0]


def _dataset(small_native: Path, tmp_path: Path) -> Path:
    ds = tmp_path / "ds"
    shutil.copytree(small_native, ds)
    return ds


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("mount_xyz_m = [\n    1.2,", "mount_xyz_m = [\n    nan,", "sensors.laser.mount_xyz_m.0"),
        ("mount_rpy_deg = [\n    0.0,", "mount_rpy_deg = [\n    inf,", "mount_rpy_deg.0"),
    ],
)
def test_non_finite_extrinsics_in_dataset_toml(good_run, small_native, tmp_path, old, new, field):
    """A NaN or infinite mount used to register every point at NaN with exit 0, and
    `aamr run` then replaced the good ingest/."""
    ds = _dataset(small_native, tmp_path)
    toml = ds / "dataset.toml"
    text = toml.read_text()
    assert old in text
    toml.write_text(text.replace(old, new))
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    before = _snapshot(run)
    _refused(aamr("run", str(ds), "--out", str(run), check=False), str(toml), field, "finite")
    _refused(aamr("ingest", str(ds), "--out", str(run), check=False), str(toml), field)
    assert _snapshot(run) == before


def test_non_finite_clock_offset(good_run, small_native, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    before = _snapshot(run)
    proc = aamr(
        "ingest", str(small_native), "--out", str(run), "--time-offset-s", "nan", check=False
    )
    _refused(proc, "--time-offset-s", "finite")
    assert _snapshot(run) == before


@pytest.mark.parametrize(
    ("column", "value", "what"),
    [("stamp", float("nan"), "stamp is nan"), ("angle_increment", 0.0, "angle_increment is 0")],
)
def test_bad_scan_fields_in_scans_parquet(good_run, small_native, tmp_path, column, value, what):
    ds = _dataset(small_native, tmp_path)
    scans = next(ds.rglob("scans.parquet"))
    t = pq.read_table(scans).to_pandas()
    t.loc[t.index[3], column] = value
    pq.write_table(pq.read_table(scans).from_pandas(t, preserve_index=False), scans)
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    before = _snapshot(run)
    _refused(aamr("ingest", str(ds), "--out", str(run), check=False), str(scans), "scan 3", what)
    assert _snapshot(run) == before


def test_non_finite_robot_parameter(good_run, tmp_path):
    """`inertia_kg_m2 = [nan, ...]` passed a `<= 0` check and gave a Table 1 of NaN."""
    cfg = tmp_path / "aamr.toml"
    text = (ROOT / "configs" / "aamr.toml").read_text()
    assert "inertia_kg_m2 = [8.42," in text
    cfg.write_text(text.replace("inertia_kg_m2 = [8.42,", "inertia_kg_m2 = [nan,"))
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    before = _snapshot(run)
    proc = aamr("simulate", str(run), "--robot-config", str(cfg), check=False)
    _refused(proc, str(cfg), "robot.inertia_kg_m2.0", "finite")
    assert _snapshot(run) == before
