"""The run directory's contract (aamr_pipeline/rundir/): one owner of the paths, edited
or mismatched stage outputs refused by every later stage, `aamr run` redoing exactly
what depends on a change, and the report drawing the poses the simulator computed."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from aamr_pipeline.rundir import MANIFEST_KEYS, ORDER, STAGES, RunDir
from tests.conftest import BUNDLED, ROOT, aamr

STAGE_PATH = re.compile(r"""/\s*["'](ingest|model|simulate|report)["']""")


def test_no_stage_path_is_built_outside_the_run_directory_module():
    """Every `run / "stage"` path of the package and the CLI lives in the rundir package."""
    offenders = []
    for folder in ("aamr_pipeline", "cli", "bench"):
        for f in (ROOT / folder).rglob("*.py"):
            if "rundir" in f.relative_to(ROOT).parts:
                continue
            for i, line in enumerate(f.read_text().splitlines(), 1):
                if STAGE_PATH.search(line):
                    offenders.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


@pytest.fixture(scope="module")
def done_run(small_native, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("contract") / "run"
    aamr("run", str(small_native), "--out", str(run), "--export")
    return run


def _copy(run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(run, out)
    return out


def _edit_parquet(path: Path, column: str) -> None:
    """Change one value of ``column`` (a consistent file that another tool might write)."""
    t = pq.read_table(path).to_pandas()
    t.loc[t.index[len(t) // 2], column] += 0.5
    pq.write_table(pq.read_table(path).from_pandas(t, preserve_index=False), path)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _refused(proc, *fragments: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for f in fragments:
        assert f in lines[0], lines[0]


def test_the_replay_is_a_stage_apart_from_the_run():
    """RUN/replay/ is a stage folder of the contract, made from the dataset alone: no
    stage reads it, `aamr run` neither runs nor checks it."""
    from aamr_pipeline.rundir import PIPELINE, SCHEMAS

    replay = STAGES["replay"]
    assert replay.reads == () and "replay" not in ORDER and "replay" not in PIPELINE
    assert set(replay.optional) == {"recording.rrd"} <= set(replay.outputs)
    assert not any(k.startswith("replay/") for s in STAGES.values() for k in s.reads)
    tables = [n for n in replay.outputs if n.endswith(".parquet")]
    assert all(f"replay/{n}" in SCHEMAS for n in tables) and len(tables) == 3


def test_every_manifest_has_the_one_shape(done_run):
    rd = RunDir(done_run)
    for stage in ORDER:
        man = rd.verified(stage)
        assert set(MANIFEST_KEYS) <= set(man), stage
        assert set(man["outputs"]) == set(STAGES[stage].outputs)
        for key in STAGES[stage].reads:
            assert man["inputs"][key]["sha256"] and man["inputs"][key]["path"].endswith(key)


@pytest.mark.parametrize(
    ("edited", "column", "later"),
    [
        ("ingest/trajectory.parquet", "z", ("model", "simulate", "report")),
        ("ingest/points.parquet", "z", ("model", "report")),
        ("model/planes.parquet", "h", ("simulate", "report")),
        ("simulate/timeseries.parquet", "roll", ("report",)),
    ],
)
def test_an_edited_output_is_refused_by_every_later_stage(
    done_run, tmp_path, edited, column, later
):
    run = _copy(done_run, tmp_path)
    _edit_parquet(run / edited, column)
    before = _snapshot(run)
    for stage in later:
        _refused(aamr(stage, str(run), check=False), edited, "does not match", "rerun `aamr")
    assert _snapshot(run) == before  # nothing written, nothing lost


def test_a_stage_made_from_other_data_is_refused(done_run, small_native, tmp_path):
    """model/ of one ingest beside another ingest: simulate and report refuse the mix."""
    other_ds = tmp_path / "other-ds"
    shutil.copytree(small_native, other_ds)
    toml = other_ds / "dataset.toml"
    toml.write_text(toml.read_text() + "\n# another run\n")
    run = _copy(done_run, tmp_path)
    aamr("ingest", str(other_ds), "--out", str(run))
    for stage in ("simulate", "report"):
        _refused(aamr(stage, str(run), check=False), "model", "made from another", "ingest/")


def _ran(proc) -> dict[str, bool]:
    out = {}
    for line in proc.stderr.splitlines():
        words = line.split()
        if words and words[0] in ORDER and len(words) > 1:
            out[words[0]] = words[1] == "ran"
    return out


def test_run_redoes_exactly_what_depends_on_a_change(done_run, small_native, tmp_path):
    run = _copy(done_run, tmp_path)
    summary = (run / "simulate" / "summary.json").read_bytes()
    # An edited model output: model runs again; what it makes is what it made before,
    # so simulate and report are current again.
    _edit_parquet(run / "model" / "planes.parquet", "h")
    proc = aamr("run", str(small_native), "--out", str(run))
    assert _ran(proc) == {"ingest": False, "model": True, "simulate": False, "report": False}
    assert (run / "simulate" / "summary.json").read_bytes() == summary
    # A changed terrain config: model and everything after it.
    cfg = tmp_path / "aamr.toml"
    text = (ROOT / "configs" / "aamr.toml").read_text()
    assert "plane_step_m = 0.02" in text
    cfg.write_text(text.replace("plane_step_m = 0.02", "plane_step_m = 0.04"))
    proc = aamr("run", str(small_native), "--out", str(run), "--robot-config", str(cfg))
    assert _ran(proc) == {"ingest": False, "model": True, "simulate": True, "report": True}
    # The export (only with --export) was made from the old model: it alone runs again.
    proc = aamr("run", str(small_native), "--out", str(run), "--robot-config", str(cfg), "--export")
    assert _ran(proc) == {s: s == "export" for s in ORDER}
    # A lost report: only the report.
    shutil.rmtree(run / "report")
    proc = aamr("run", str(small_native), "--out", str(run), "--robot-config", str(cfg))
    assert _ran(proc) == {"ingest": False, "model": False, "simulate": False, "report": True}


def _recorded_translations(rrd: Path, entity: str) -> np.ndarray:
    rr = pytest.importorskip("rerun")
    pytest.importorskip("datafusion")
    with rr.server.Server(datasets={"run": [str(rrd)]}) as server:
        ds = server.client().get_dataset("run")
        df = ds.filter_contents([entity]).reader(index="time").to_pandas()
    col = f"{entity}:Transform3D:translation"
    df = df.dropna(subset=[col])
    return np.array([np.asarray(list(v)[0], dtype=float) for v in df[col]])


def test_the_recording_draws_the_poses_simulated_on_the_true_terrain(tmp_path):
    """With the plant on the true planes, the recording's robots are where the simulator
    put them: on the truth, not on the estimate (which sits an INS height error away)."""
    from aamr_pipeline.report.recording import ROBOT_EVERY

    run = tmp_path / "run"
    aamr("ingest", str(BUNDLED), "--out", str(run))
    aamr("model", str(run))
    aamr("simulate", str(run), "--controllers", "std,p-orientation", "--plant", "truth")
    aamr("report", str(run))
    ts = RunDir(run).read_table("simulate/timeseries.parquet")
    truth = pd.read_parquet(BUNDLED / "truth" / "planes.parquet")
    est = RunDir(run).read_table("model/planes.parquet")
    for name in ("std", "p-orientation"):
        got = _recorded_translations(run / "report" / "recording.rrd", f"/world/robot/{name}")
        sim = ts[ts.controller == name].iloc[::ROBOT_EVERY][["x", "y", "z"]].to_numpy()
        assert got.shape == sim.shape
        assert np.abs(got - sim).max() < 1e-5  # float32 in the recording
    # The estimate and the truth differ by more than that: the check can tell them apart.
    gap = np.interp(ts.l, est.l[est.valid], est.h[est.valid]) - np.interp(ts.l, truth.l, truth.h)
    assert np.abs(gap).mean() > 0.01


def test_tables_are_written_and_read_in_their_schema(tmp_path):
    from aamr_pipeline.errors import DataError
    from aamr_pipeline.rundir import CONTACTS, conform, read_table

    df = pd.DataFrame(
        {
            "l": [0.0, 0.0],
            "t": [1.0, 1.0],
            "wheel": [0, 1],
            "x": [0.1, 0.2],
            "y": [0.0, 0.0],
            "z": [0.3, 0.4],
            "valid": [True, False],
            "bridged": [False, False],
        }
    )
    table = conform(df, CONTACTS)
    assert table.schema.equals(CONTACTS)  # int64 wheel cast to int16
    with pytest.raises(ValueError, match="missing \\['valid'\\]"):
        conform(df.drop(columns="valid"), CONTACTS)
    with pytest.raises(ValueError, match="extra \\['w'\\]"):
        conform(df.assign(w=1.0), CONTACTS)
    f = tmp_path / "contacts.parquet"
    pq.write_table(table, f)
    assert read_table(f, CONTACTS).equals(table.to_pandas())
    pq.write_table(table.set_column(5, "z", table["z"].cast("float32")), f)
    with pytest.raises(DataError, match="z \\(float\\)"):
        read_table(f, CONTACTS)
    f.write_bytes(b"PAR1 not parquet")
    with pytest.raises(DataError, match="not a readable Parquet file"):
        read_table(f, CONTACTS)


def test_dem_has_one_schema_for_one_tile_or_many(tmp_path):
    from aamr_pipeline.rundir import DEM_LAYERS, load_dem, save_dem

    rng = np.random.default_rng(1)
    tiles = [
        {
            "heights": rng.normal(size=(3, 4)),
            "counts": rng.integers(0, 9, (3, 4)).astype(np.int32),
            "spread": rng.random((3, 4)).astype(np.float32),
            "valid": rng.random((3, 4)) > 0.5,
            "label": rng.integers(0, 5, (3, 4)).astype(np.uint8),
            "origin": np.array([float(k), 2.0]),
        }
        for k in range(2)
    ]
    for n in (1, 2):
        save_dem(tmp_path / "dem.npz", tiles[:n], 0.05, [(np.nan, np.nan)] * n)
        back = load_dem(tmp_path / "dem.npz")
        assert len(back) == n
        for a, b in zip(tiles[:n], back, strict=True):
            assert b["cell"] == 0.05
            for k in DEM_LAYERS:
                assert np.array_equal(a[k], b[k], equal_nan=True) and a[k].dtype == b[k].dtype


def test_choice_lists_have_one_owner(tmp_path):
    """The CLI's choices and the library's validation come from the registries."""
    from aamr_pipeline import table1 as t1
    from aamr_pipeline.control.registry import CONTROLLERS, REGISTRY, check_names, serving
    from aamr_pipeline.ingest import sources
    from aamr_pipeline.ingest.formats import INS_FORMATS, LASER_FORMATS

    assert set(sources.INS_READERS) == set(INS_FORMATS)
    assert set(sources.SCAN_READERS) == set(LASER_FORMATS)
    assert t1.ORDER == CONTROLLERS and set(t1.CONTROLLER_COLOURS) == set(REGISTRY)
    assert serving("orientation") == ["std", "p-orientation", "pfc-orientation"]
    assert serving("stability") == ["std", "p-stability", "pfc-stability"]
    with pytest.raises(ValueError, match="empty controller name"):
        check_names(["", ""])
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        check_names(["pid"])
    help_text = aamr("simulate", "--help").stdout
    assert all(n in help_text for n in CONTROLLERS)
    proc = aamr("simulate", str(tmp_path), "--controllers", ",", check=False)
    _refused(proc, "empty controller name")
    proc = aamr("simulate", str(tmp_path), "--plant", "model", check=False)
    assert proc.returncode == 2 and "estimate" in proc.stderr and "truth" in proc.stderr


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ('{"stage": "model"', "not valid JSON"),
        ("\udcff", "not valid JSON"),
        ("[1, 2]", "not a model manifest"),
        ('{"stage": "model"}', "lacks fingerprint"),
        ("SHAPE-ingest", "names another stage"),
        ("SHAPE-outputs", "not tables of hashes"),
    ],
)
def test_a_broken_manifest_is_refused_with_its_name(done_run, tmp_path, text, why):
    import json

    from aamr_pipeline.errors import DataError

    run = _copy(done_run, tmp_path)
    f = run / "model" / "manifest.json"
    man = json.loads(f.read_text())
    if text == "SHAPE-ingest":
        text = json.dumps(man | {"stage": "ingest"})
    elif text == "SHAPE-outputs":
        text = json.dumps(man | {"outputs": 5})
    f.write_bytes(text.encode("utf-8", "surrogateescape"))
    with pytest.raises(DataError, match=why) as err:
        RunDir(run).verified("simulate")
    assert str(f) in str(err.value)


def test_a_folder_is_replaced_only_if_it_is_still_replaceable_at_the_swap(tmp_path):
    """atomic_dir's ``replaces`` decides before the work and again at the swap: a file
    put in the folder meanwhile is not deleted, nor is the folder replaced."""
    from aamr_pipeline.errors import DataError
    from aamr_pipeline.io import atomic_dir, foreign_entry

    def replaces(path):
        if (extra := foreign_entry(path, ["a.txt", "sub/b.txt"])) is not None:
            raise DataError(f"{path}: holds {extra}")

    dest = tmp_path / "out"
    (dest / "sub").mkdir(parents=True)
    (dest / "a.txt").write_text("old")
    (dest / "sub" / "b.txt").write_text("old")
    with pytest.raises(DataError, match="holds sub/notes.txt"):
        with atomic_dir(dest, force=True, replaces=replaces) as tmp:
            (tmp / "a.txt").write_text("new")
            (dest / "sub" / "notes.txt").write_text("mine")
    assert (dest / "a.txt").read_text() == "old" and (dest / "sub" / "notes.txt").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
    (dest / "sub" / "notes.txt").unlink()
    (dest / "link").symlink_to(dest / "sub")  # a link is an entry, never followed
    assert foreign_entry(dest, ["a.txt", "sub/b.txt"]) == "link"
    (dest / "link").unlink()
    with atomic_dir(dest, force=True, replaces=replaces) as tmp:
        (tmp / "a.txt").write_text("new")
    assert [p.name for p in dest.iterdir()] == ["a.txt"]
