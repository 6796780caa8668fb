"""`aamr report`: the recording read back with Rerun's own reader, figures, report.md."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.run import run_ingest
from aamr_pipeline.model.run import run_model
from aamr_pipeline.report.run import run_report
from aamr_pipeline.simulate.run import run_simulate
from tests.conftest import BUNDLED, aamr

CFG, CCFG = load_named("aamr"), load_named("controllers")


@pytest.fixture(scope="module")
def reported(tmp_path_factory) -> tuple[Path, dict]:
    run = tmp_path_factory.mktemp("report-run")
    run_ingest(BUNDLED, run, CFG)
    run_model(run, CFG)
    run_simulate(run, CFG, CCFG)
    out = run_report(run)
    return run, out


def rerun_exe() -> str:
    return shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")


def test_recording_verifies_and_is_small(reported):
    run, out = reported
    rrd = run / "report" / "recording.rrd"
    proc = subprocess.run([rerun_exe(), "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert rrd.stat().st_size <= 50e6
    # The stage's time is a figure of bench/, not of a test (a loaded machine).
    assert out["timings"]["total_s"] > 0


def test_recording_read_back(reported):
    rr = pytest.importorskip("rerun")
    pytest.importorskip("datafusion")
    run, _ = reported
    ts = pd.read_parquet(run / "simulate" / "timeseries.parquet")
    controllers = list(ts.controller.unique())
    with rr.server.Server(datasets={"run": [str(run / "report" / "recording.rrd")]}) as server:
        ds = server.client().get_dataset("run")
        schema = ds.schema()
        assert {str(c).split("timeline:")[1].rstrip(")") for c in schema.index_columns()} == {
            "time",
            "distance",
        }
        entities = {
            str(c).split("Entity path: ")[1].split("\n")[0] for c in schema.component_columns()
        }
        for e in (
            "/world/cloud",
            "/world/terrain/full",
            "/world/terrain/simplified",
            "/world/trajectory",
            "/world/contacts",
            "/world/terrain/plane",
            "/summary",
            "/plots/roll/terrain",
        ):
            assert e in entities, e
        for c in controllers:
            for e in (
                f"/world/robot/{c}",
                f"/world/robot/{c}/legs",
                f"/plots/roll/{c}",
                f"/plots/beta/{c}",
                f"/plots/dgamma/{c}",
                f"/plots/cost/{c}",
            ):
                assert e in entities, e
        assert "/world/robot/pfc-orientation/coincident" in entities
        name = "pfc-orientation"
        df = ds.filter_contents([f"/plots/roll/{name}"]).reader(index="time").to_pandas()
        col = f"/plots/roll/{name}:Scalars:scalars"
        df = df.dropna(subset=[col])
        sim = ts[ts.controller == name]
        assert len(df) == len(sim)
        got = np.array([v[0] for v in df[col]])
        assert np.allclose(np.sort(got), np.sort(np.degrees(sim.roll.to_numpy())), atol=1e-9)


def test_recording_colours_and_table(reported):
    """Every controller's robot and series carry its one colour (table1.py), its legend
    name, and the Table 1 document is report.md's."""
    rr = pytest.importorskip("rerun")
    pytest.importorskip("datafusion")
    from aamr_pipeline import table1 as t1
    from aamr_pipeline.report.recording import SERIES_PLOTS

    run, _ = reported
    summary = json.loads((run / "simulate" / "summary.json").read_text())
    controllers = summary["controllers"]
    assert set(controllers) == set(t1.ORDER)
    want = {}  # column -> packed RGBA (0xRRGGBBAA), as Rerun stores a colour
    for c in controllers:
        r, g, b = t1.colour(c)
        rgba = (r << 24) | (g << 16) | (b << 8) | 0xFF
        want[f"/world/robot/{c}/body:Boxes3D:colors"] = rgba
        want[f"/world/robot/{c}/legs:LineStrips3D:colors"] = rgba
        want[f"/world/robot/{c}/wheels:Points3D:colors"] = rgba
        for _, path, _, _ in SERIES_PLOTS:
            want[f"/plots/{path}/{c}:SeriesLines:colors"] = rgba
    with rr.server.Server(datasets={"run": [str(run / "report" / "recording.rrd")]}) as server:
        ds = server.client().get_dataset("run")
        entities = sorted({k.split(":")[0] for k in want} | {"/summary"})
        static = ds.filter_contents(entities).reader(index=None).to_pandas().iloc[0]
    for col, rgba in want.items():
        assert list(static[col]) == [rgba], col
    assert list(static["/plots/roll/pfc-orientation:SeriesLines:names"]) == ["PFC h&o"]
    assert list(static["/plots/legs/d2/p-stability:SeriesLines:names"]) == ["P stability d2"]
    doc = str(static["/summary:TextDocument:text"][0])
    md = (run / "report" / "report.md").read_text()
    assert t1.summary_markdown(summary) in doc and t1.summary_markdown(summary) in md


def test_figures_and_report_md(reported):
    run, out = reported
    figs = sorted(p.name for p in (run / "report" / "figures").iterdir())
    assert figs == [
        "dem_top.png",
        "fig6_planes.png",
        "fig7_trajectory.png",
        "fig8_roll.png",
        "fig9_dgamma.png",
    ]
    for f in figs:
        assert (run / "report" / "figures" / f).stat().st_size > 10_000
    md = (run / "report" / "report.md").read_text()
    # The bundled sample declares itself the paper's experiment: Table 1 beside the paper's.
    assert "compare_with_paper = true" in (BUNDLED / "dataset.toml").read_text()
    assert "## Table 1, beside the paper's" in md
    summary = json.loads((run / "simulate" / "summary.json").read_text())
    assert summary["compare_with_paper"] is True
    std_roll = summary["controllers"]["std"]["roll_max_deg"]
    assert f"| {std_roll:.1f} (16.0) |" in md  # ours beside the paper's
    assert "| | std | P orientation | PFC h&o | P stability | PFC h&s |" in md
    assert "| shape ratio | ours | paper |" in md and "| 0.68 |" in md
    for f in figs:
        assert f"(figures/{f})" in md


def test_readme_table1_is_what_the_pipeline_makes_on_the_bundled_sample(reported):
    """The README's Table 1 block is the pipeline's on data/soergel-sim today (regenerate
    it with `make readme`, docs/readme_table1.py)."""
    from aamr_pipeline import table1 as t1
    from tests.conftest import ROOT

    run, _ = reported
    summary = json.loads((run / "simulate" / "summary.json").read_text())
    block = t1.readme_block((ROOT / "README.md").read_text())
    assert block is not None, "README.md has no <!-- table1:begin --> ... end block"
    assert block == t1.summary_markdown(summary).strip(), "README's Table 1 is stale: make readme"
    assert block in (run / "report" / "report.md").read_text()


def test_readme_script_writes_the_block(reported, tmp_path):
    from aamr_pipeline import table1 as t1
    from tests.conftest import ROOT

    run, _ = reported
    readme = tmp_path / "README.md"
    readme.write_text(f"# t\n\n{t1.README_BEGIN}\nstale\n{t1.README_END}\ntail\n")
    script = str(ROOT / "docs" / "readme_table1.py")
    proc = subprocess.run(
        [sys.executable, script, str(run), str(readme)], capture_output=True, text=True, cwd=ROOT
    )
    assert proc.returncode == 0, proc.stderr
    text = readme.read_text()
    summary = json.loads((run / "simulate" / "summary.json").read_text())
    assert t1.readme_block(text) == t1.summary_markdown(summary).strip()
    assert text.startswith("# t\n\n") and text.endswith(f"{t1.README_END}\ntail\n")
    readme.write_text("no markers\n")
    proc = subprocess.run(
        [sys.executable, script, str(run), str(readme)], capture_output=True, text=True, cwd=ROOT
    )
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and "table1:begin" in proc.stderr
    assert readme.read_text() == "no markers\n"


def test_missing_stage_is_named(tmp_path):
    run = tmp_path / "run"
    (run / "ingest").mkdir(parents=True)
    proc = aamr("report", str(run), check=False)
    assert proc.returncode == 2
    assert "ingest" in proc.stderr and "missing" in proc.stderr
    assert not (run / "report").exists()
    proc = aamr("view", str(run), check=False)
    assert proc.returncode == 2 and "report/manifest.json: missing" in proc.stderr
