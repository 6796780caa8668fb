"""Links in a run directory and a dataset's truth are never followed: refused in one
line naming the link and where it points, earlier outputs as they were."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from aamr_pipeline.errors import DataError
from aamr_pipeline.rundir import RunDir
from tests.conftest import aamr


@pytest.fixture(scope="module")
def made(small_native, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("links") / "run"
    aamr("run", str(small_native), "--out", str(run))
    return run


def _copy(made: Path, tmp_path: Path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(made, run, symlinks=True)
    return run


def _one_line(proc, *fragments):
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for f in fragments:
        assert f in lines[0], lines[0]


def test_a_folder_output_linked_elsewhere_is_not_hashed(made, tmp_path):
    """RUN/report/figures -> a folder outside: the check refuses the link before it
    reads anything behind it (a link to /usr was hashed whole), so `aamr run` takes the
    report for stale and makes it again; the folder linked to is left as it was."""
    run = _copy(made, tmp_path)
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "big.bin").write_bytes(b"x" * 1000)
    shutil.rmtree(run / "report" / "figures")
    (run / "report" / "figures").symlink_to(outside)
    with pytest.raises(DataError, match=r"figures: a link \(to .*outside\)"):
        RunDir(run).verified("report")
    assert sorted(p.name for p in outside.iterdir()) == ["big.bin"]


def test_a_stage_file_linked_outside_is_refused(made, tmp_path):
    run = _copy(made, tmp_path)
    pts = run / "ingest" / "points.parquet"
    elsewhere = tmp_path / "points.parquet"
    shutil.copy(pts, elsewhere)
    pts.unlink()
    pts.symlink_to(elsewhere)
    before = (run / "model" / "manifest.json").read_bytes()
    proc = aamr("model", str(run), check=False)
    _one_line(proc, f"{pts}: a link (to {elsewhere})")
    assert (run / "model" / "manifest.json").read_bytes() == before


def test_a_linked_stage_folder_is_refused_and_leaves_no_hidden_link(made, small_native, tmp_path):
    run = _copy(made, tmp_path)
    moved = tmp_path / "model-elsewhere"
    shutil.move(run / "model", moved)
    (run / "model").symlink_to(moved)
    proc = aamr("run", str(small_native), "--out", str(run), check=False)
    _one_line(proc, f"{run / 'model'}: a link (to {moved})")
    assert not [p for p in run.iterdir() if p.name.startswith(".")]
    assert (run / "model").is_symlink() and (moved / "manifest.json").is_file()


def test_truth_linked_outside_the_dataset_is_refused(made, small_native, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(small_native, ds)
    planes = ds / "truth" / "planes.parquet"
    elsewhere = tmp_path / "planes.parquet"
    shutil.move(planes, elsewhere)
    planes.symlink_to(elsewhere)
    run = tmp_path / "run"
    aamr("ingest", str(ds), "--out", str(run))
    aamr("model", str(run))
    proc = aamr("simulate", str(run), "--plant", "truth", check=False)
    _one_line(proc, f"{planes}: a link to {elsewhere}", "outside the dataset folder")
