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
from aamr_pipeline.results import ReportResult
from aamr_pipeline.simulate.run import run_simulate
from tests.conftest import BUNDLED, aamr

CFG, CCFG = load_named("aamr"), load_named("controllers")


@pytest.fixture(scope="module")
def reported(tmp_path_factory) -> tuple[Path, ReportResult]:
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
    assert out.timings["total_s"] > 0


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
            "event",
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
        assert "/world/coincident/pfc-orientation" in entities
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
        for _, path, *_ in SERIES_PLOTS:
            want[f"/plots/{path}/{c}:SeriesLines:colors"] = rgba
    with rr.server.Server(datasets={"run": [str(run / "report" / "recording.rrd")]}) as server:
        ds = server.client().get_dataset("run")
        entities = sorted({k.split(":")[0] for k in want} | {"/summary"})
        static = ds.filter_contents(entities).reader(index=None).to_pandas().iloc[0]
    for col, rgba in want.items():
        assert list(static[col]) == [rgba], col
    assert list(static["/plots/roll/pfc-orientation:SeriesLines:names"]) == ["PFC h&o"]
    assert list(static["/plots/legs/d/d2/p-stability:SeriesLines:names"]) == ["P stability d2"]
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


def _read_entities(
    rrd: Path, entities: list[str], index: str = "time"
) -> tuple[pd.DataFrame, set[tuple[str, str]]]:
    """The rows of ``entities`` on the ``index`` timeline, and every (entity, archetype)
    the recording holds."""
    rr = pytest.importorskip("rerun")
    pytest.importorskip("datafusion")
    with rr.server.Server(datasets={"run": [str(rrd)]}) as server:
        ds = server.client().get_dataset("run")
        held = {(c.entity_path, str(c.archetype)) for c in ds.schema().component_columns()}
        df = ds.filter_contents(entities).reader(index=index).to_pandas()
    return df, held


def _seconds(col: pd.Series) -> np.ndarray:
    return col.to_numpy().astype("timedelta64[ns]").astype(np.int64) / 1e9


def test_coincident_points_and_robots_are_where_they_were_computed(reported):
    """Read back from the .rrd: the PFC's coincident points sit in world coordinates
    (no transform above them) on the trajectory ahead of the robot, at the plane's
    height there, inside the lane; each robot's pose is the simulated one. The expected
    values are computed here from the run's parquet files."""
    from aamr_pipeline.report.recording import ROBOT_EVERY

    run, _ = reported
    ts = pd.read_parquet(run / "simulate" / "timeseries.parquet")
    traj = pd.read_parquet(run / "ingest" / "trajectory.parquet")
    planes = pd.read_parquet(run / "model" / "planes.parquet")
    planes = planes[planes.valid]
    t_ref = float(traj.t.iloc[0])
    pfcs = [n for n in ts.controller.unique() if n.startswith("pfc-")]
    names = list(ts.controller.unique())
    entities = [f"/world/coincident/{n}" for n in pfcs] + [f"/world/robot/{n}" for n in names]
    df, columns = _read_entities(run / "report" / "recording.rrd", entities)
    # Nothing above the coincident points moves them: no transform on their ancestors.
    moved = {e for e, arch in columns if arch.endswith("Transform3D")}
    assert moved == {f"/world/robot/{n}" for n in names}
    assert not moved & {"/", "/world", "/world/coincident"}
    lo = traj[["x", "y"]].min().to_numpy() - 0.05
    hi = traj[["x", "y"]].max().to_numpy() + 0.05
    reach = float(np.max(np.diff(traj.l) / np.diff(traj.t)))  # the top speed, m/s
    for name in pfcs:
        s = ts[ts.controller == name].reset_index(drop=True)
        T = float(np.median(np.diff(s.t)))
        sd = s.iloc[::ROBOT_EVERY]
        col = f"/world/coincident/{name}:Points3D:positions"
        rows = df.dropna(subset=[col])
        got_t = _seconds(rows["time"]) + t_ref
        assert np.allclose(got_t, sd.t.to_numpy(), atol=1e-6)
        n_checked = 0
        for t0, offsets, pts, robot, yaw in zip(
            sd.t, sd.coincident, rows[col], sd[["x", "y"]].to_numpy(), sd.yaw, strict=True
        ):
            pts = np.array([np.asarray(p, float) for p in pts])
            tt = t0 + T * np.asarray(offsets, float)
            want_x = np.interp(tt, traj.t, traj.x)
            want_y = np.interp(tt, traj.t, traj.y)
            want_h = np.interp(np.interp(tt, traj.t, traj.l), planes.l, planes.h)
            assert np.abs(pts - np.column_stack([want_x, want_y, want_h])).max() < 1e-4
            assert (pts[:, :2] >= lo).all() and (pts[:, :2] <= hi).all()  # in the lane
            # Ahead of the robot (along its heading), within the preview's reach.
            rel = pts[:, :2] - robot
            assert (rel @ [np.cos(yaw), np.sin(yaw)] > -0.01).all()
            assert np.hypot(*rel.T).max() <= reach * T * max(offsets) + 0.01
            n_checked += len(pts)
        assert n_checked == sum(len(o) for o in sd.coincident) > 500
    for name in names:
        col = f"/world/robot/{name}:Transform3D:translation"
        rows = df.dropna(subset=[col])
        got = np.array([np.asarray(list(v)[0], float) for v in rows[col]])
        sim = ts[ts.controller == name].iloc[::ROBOT_EVERY][["x", "y", "z"]].to_numpy()
        assert got.shape == sim.shape and np.abs(got - sim).max() < 1e-5


def test_the_viewer_opens_on_the_event_and_one_time_range(reported):
    """The event is std's beta minimum (the bank, ~7 s into the bundled sample's
    simulation); each tab's camera looks at its robot's recorded pose then, from a few
    metres; every plotted series covers the simulated interval and no more."""
    from aamr_pipeline.report.blueprint import EYE_OFFSET, eye_position, find_event, robot_view
    from aamr_pipeline.report.recording import ROBOT_EVERY

    run, _ = reported
    ts = pd.read_parquet(run / "simulate" / "timeseries.parquet")
    traj = pd.read_parquet(run / "ingest" / "trajectory.parquet")
    t_ref = float(traj.t.iloc[0])
    names = list(ts.controller.unique())
    event = find_event(ts, names, t_ref)
    std = ts[ts.controller == "std"]
    assert event.t == pytest.approx(std.t[std.beta.idxmin()] - t_ref)
    assert 6.0 < event.t + t_ref - std.t.min() < 8.0
    series = ["/plots/roll/terrain"] + [f"/plots/roll/{n}" for n in names]
    entities = [f"/world/robot/{n}" for n in names] + series
    df, _ = _read_entities(run / "report" / "recording.rrd", entities)
    for name in names:
        col = f"/world/robot/{name}:Transform3D:translation"
        rows = df.dropna(subset=[col])
        t = _seconds(rows["time"])
        i = int(np.argmin(np.abs(t - event.t)))
        assert abs(t[i] - event.t) <= ROBOT_EVERY * 0.02 / 2 + 1e-6
        robot = np.asarray(list(rows[col].iloc[i])[0], float)
        assert np.abs(event.positions[name] - robot).max() < 0.1  # 0.05 s away at 1.4 m/s
        eye = eye_position(event.positions[name], event.yaws[name])
        assert np.linalg.norm(eye - event.positions[name]) == pytest.approx(
            np.linalg.norm(EYE_OFFSET)
        )
        # the tab's camera is the one the blueprint gives it: on its robot at the event
        controls = robot_view(name, event).properties["EyeControls3D"]
        np.testing.assert_allclose(
            controls.look_target.as_arrow_array().to_pylist(), [robot], atol=0.1
        )
    spans = set()
    for e in series:
        t = _seconds(df.dropna(subset=[f"{e}:Scalars:scalars"])["time"])
        spans.add((round(t.min(), 1), round(t.max(), 1)))
    assert len(spans) == 1, spans
    assert spans == {(round(std.t.min() - t_ref, 1), round(std.t.max() - t_ref, 1))}


def test_the_viewer_opens_on_the_event_timeline_with_the_rows_of_the_event(reported):
    """The timeline the viewer opens on (its first time is where the cursor starts)
    holds the event +- EVENT_WINDOW_S and nothing else: every series and robot there,
    each row the one the ``time`` timeline holds at that time."""
    from aamr_pipeline.report.blueprint import EVENT_TIMELINE, EVENT_WINDOW_S, find_event

    run, _ = reported
    ts = pd.read_parquet(run / "simulate" / "timeseries.parquet")
    t_ref = float(pd.read_parquet(run / "ingest" / "trajectory.parquet").t.iloc[0])
    names = list(ts.controller.unique())
    event = find_event(ts, names, t_ref)
    lo, hi = event.t - EVENT_WINDOW_S, event.t + EVENT_WINDOW_S
    assert ts.t.min() - t_ref < lo and hi < ts.t.max() - t_ref  # within the simulation
    entities = [f"/world/robot/{n}" for n in names] + [f"/plots/beta/{n}" for n in names]
    rrd = run / "report" / "recording.rrd"
    on_event, _ = _read_entities(rrd, entities, EVENT_TIMELINE)
    on_time, _ = _read_entities(rrd, entities)
    for e in entities:
        col = f"{e}:Transform3D:translation" if "robot" in e else f"{e}:Scalars:scalars"
        ev = on_event.dropna(subset=[col])
        t = _seconds(ev[EVENT_TIMELINE])
        step = 0.02 * (5 if "robot" in e else 1)  # the robot's rows are decimated
        assert lo - 1e-6 <= t.min() <= lo + step and hi - step <= t.max() <= hi + 1e-6, e
        full = on_time.dropna(subset=[col])
        at = dict(zip(np.round(_seconds(full["time"]), 6), full[col], strict=True))
        for ti, v in zip(np.round(t, 6), ev[col], strict=True):
            np.testing.assert_allclose(np.asarray(list(v), float), np.asarray(list(at[ti]), float))


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_view_web_prints_the_url_it_serves(reported):
    """`aamr view RUN --web` prints one line, the URL to open; the page is served there
    and the recording on the port the URL names; Ctrl-C or SIGTERM stops both."""
    import signal
    import time
    import urllib.request
    from urllib.parse import parse_qs, urlparse

    from tests.conftest import ROOT

    run, _ = reported
    web, grpc = _free_port(), _free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cli",
            "view",
            str(run),
            "--web",
            "--web-port",
            str(web),
            "--grpc-port",
            str(grpc),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        cwd=ROOT,
    )
    try:
        line = proc.stdout.readline().strip()
        url = line.split()[1]
        assert line == f"open {url} (Ctrl-C to stop)"
        parsed = urlparse(url)
        assert (parsed.hostname, parsed.port) == ("127.0.0.1", web)
        assert parse_qs(parsed.query)["url"] == [f"rerun+http://127.0.0.1:{grpc}/proxy"]
        for _ in range(100):
            try:
                with urllib.request.urlopen(url, timeout=2) as page:
                    body = page.read().decode()
                break
            except OSError:
                time.sleep(0.1)
        assert "<html" in body.lower()
        import socket

        with socket.create_connection(("127.0.0.1", grpc), timeout=2):
            pass  # the recording's server listens
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", web), timeout=1).close()
    finally:
        if proc.poll() is None:
            proc.kill()
