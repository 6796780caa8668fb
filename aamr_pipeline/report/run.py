"""`aamr report`: RUN/ingest, model, simulate -> RUN/report/ (recording.rrd, report.md,
figures/*.png). The folder is built under a temporary name and renamed when complete."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from .. import table1 as t1
from ..control.registry import serving
from ..errors import DataError
from ..io import write_text
from ..results import ReportResult
from ..rundir import RunDir, read_truth_planes, stage_config
from . import figures
from .recording import ReportData, read_ply_mesh, write_recording


def _ceiling_lines(summary: dict) -> list[str]:
    c = summary.get("ceiling")
    if not c:
        return []
    return [
        f"Stability ceiling (`aamr simulate --ceiling-cm`): no controller with these legs "
        f"(|u| <= u_max, the stroke, from d0) and |dh| <= {c['dh_max_m'] * 100:g} cm can keep "
        f"beta above {c['beta_min_deg']:.1f} deg on this run (under the terrain's wrench; "
        f"the legs' own accelerations, left out, move beta by a few tenths of a degree); "
        f"the bottleneck is at l = {c['l_m']:.2f} m.",
        "",
    ]


def _table1_heading(paper: bool) -> list[str]:
    if paper:
        return [
            "## Table 1, beside the paper's",
            "",
            "The paper's columns; the paper's values come from its field log and robot, "
            "ours from this run. The ratios are the shape of the table that a run should "
            "keep where its absolute values differ.",
            "",
        ]
    return [
        "## Table 1",
        "",
        "The paper's rows and columns, this run's values. The paper's own values are "
        "set beside a run only where its dataset reproduces the paper's experiment "
        "(dataset.toml: `[analysis] compare_with_paper = true`).",
        "",
    ]


@dataclass
class Inputs:
    """The report's inputs, read through the run directory."""

    data: ReportData
    ingest: dict  # the three stages' manifests
    model: dict
    truth: Path | None
    true_planes: pd.DataFrame | None
    dem: list[dict]
    records: dict


def read_labels(path: Path) -> pd.DataFrame:
    """The truth's label per laser return (scan, beam, label); a damaged file is refused
    with its name."""
    import pyarrow as pa

    try:
        return pd.read_parquet(path, columns=["scan", "beam", "label"])
    except (OSError, ValueError, KeyError, pa.ArrowException) as err:
        raise DataError(f"{path}: not a readable table of labels ({err})") from None


def load(run: RunDir) -> Inputs:
    """Every file the report draws, each checked against the manifest that made it."""
    truth = run.truth_dir()
    records = run.input_records("report", run.truth_records())
    labels = true_planes = None
    if truth is not None:
        true_planes = read_truth_planes(truth / "planes.parquet")
        if (truth / "returns.parquet").is_file():
            labels = read_labels(truth / "returns.parquet")
    sim = run.verified("simulate")
    data = ReportData(
        traj=run.read_table("ingest/trajectory.parquet"),
        planes=run.read_table("model/planes.parquet"),
        contacts=run.read_table("model/contacts.parquet"),
        ts=run.read_table("simulate/timeseries.parquet"),
        summary=run.read_json("simulate/summary.json"),
        width_m=float(sim["config"]["sections"]["robot"]["width_m"]),
        points=run.read_table("ingest/points.parquet", columns=["x", "y", "z", "scan", "beam"]),
        meshes={
            "full": read_ply_mesh(run.file("model/terrain.ply")),
            "simplified": read_ply_mesh(run.file("model/terrain_simplified.ply")),
        },
        labels=labels,
    )
    return Inputs(
        data,
        run.verified("ingest"),
        run.verified("model"),
        truth,
        true_planes,
        run.read_dem(),
        records,
    )


def write_figures(inp: Inputs, folder: Path) -> list[Path]:
    """The paper's figures 6-9 and the ground grid's top view."""
    d, win = inp.data, inp.data.summary["window_l_m"]
    names = t1.ordered(d.summary["controllers"])
    orient = [n for n in serving("orientation") if n in names]
    stab = [n for n in serving("stability") if n in names]
    folder.mkdir()
    return [
        figures.fig_planes(d.planes, inp.true_planes, win, folder / "fig6_planes.png"),
        figures.fig_trajectory(d.traj, win, folder / "fig7_trajectory.png"),
        figures.fig_controllers(
            d.ts,
            d.planes,
            "roll",
            "cost_orientation",
            orient,
            "Robot roll and cost J, height & orientation (cf. Fig. 8)",
            folder / "fig8_roll.png",
        ),
        figures.fig_controllers(
            d.ts,
            d.planes,
            "dgamma",
            "cost_stability",
            stab,
            "Tip-over angle difference and cost J, height & stability (cf. Fig. 9)",
            folder / "fig9_dgamma.png",
        ),
        figures.fig_dem(inp.dem, d.traj, d.contacts, win, folder / "dem_top.png"),
    ]


def relative_to_run(path: str | Path, run_root: Path) -> str:
    """``path`` relative to the run directory (with ``..`` where it lies outside), so
    that report.md names every file alike and stays right when both move together."""
    return Path(os.path.relpath(Path(path).resolve(), Path(run_root).resolve())).as_posix()


def report_markdown(inp: Inputs, title: str, table: str, figs: list[Path], run_root: Path) -> str:
    """report.md: provenance (files relative to the run directory), Table 1 (beside the
    paper's where the dataset compares with the paper), the figures."""
    ing, model, summary = inp.ingest, inp.model, inp.data.summary
    src = ing["inputs"]
    rel = lambda p: relative_to_run(p, run_root)  # noqa: E731
    md = [
        f"# Report — {title}",
        "",
        "## Dataset and provenance",
        "",
        "Files are named relative to the run directory (the links, to this file).",
        "",
        f"- dataset: `{rel(src['dataset/dataset.toml']['path'])}`",
        f"- INS: `{rel(src['dataset/ins']['path'])}` ({ing['formats']['ins']}), "
        f"laser: `{rel(src['dataset/laser']['path'])}` ({ing['formats']['laser']})",
        f"- {ing['counts']['scans']} scans, {ing['counts']['points']} registered returns; "
        f"clock offset applied {ing['time_base']['laser_time_offset_s_applied']} s",
        f"- ground grid: {model['dem']['cells']}; mesh {model['mesh']['triangles_full']} -> "
        f"{model['mesh']['triangles_simplified']} triangles (vertical RMS "
        f"{model['mesh']['vertical_rms_m'] * 100:.2f} cm)",
        f"- simulation: window l in {summary['window_l_m']} m, {summary['steps']} steps of "
        f"{summary['step_s'] * 1e3:.0f} ms, plant: {summary['plant']}, preview: "
        f"{summary.get('preview', 'oracle')}",
        f"- truth: {'`' + rel(inp.truth) + '`' if inp.truth else 'none (field data)'}",
        "",
        *_table1_heading(t1.compares_with_paper(summary)),
        table,
        "",
        *_ceiling_lines(summary),
        "## Figures",
        "",
        *[f"![{f.stem}](figures/{f.name})" for f in figs],
        "",
        "## Recording",
        "",
        "`report/recording.rrd`: open with `rerun report/recording.rrd` (or `aamr view RUN`).",
        "",
    ]
    return "\n".join(md) + "\n"


def run_report(run_dir: Path | str) -> ReportResult:
    """RUN/report/ from the checked ingest, model and simulate results; returns the
    manifest."""
    run = RunDir(run_dir)
    with run.lock():  # from the first read: a second command on the run fails at once
        return ReportResult.of(_report(run))


def _report(run: RunDir) -> dict:
    inp = load(run)
    title = inp.ingest.get("dataset", run.root.name)
    table = t1.summary_markdown(inp.data.summary)
    with run.writer("report") as out:
        t0 = time.perf_counter()
        logged = write_recording(
            inp.data,
            out.path("recording.rrd"),
            f"**{title}**\n\n{table}\n",  # the panel is named Table 1: no heading
            run.root.resolve().name,
        )
        timings = {"recording_s": time.perf_counter() - t0}
        figs = write_figures(inp, out.path("figures"))
        write_text(out.path("report.md"), report_markdown(inp, title, table, figs, run.root))
        return out.finish(
            inp.records,
            stage_config("report", {}),
            {"entities": len(logged), "figures": len(figs)},
            timings,
            logged=logged,
            figures=[f.name for f in figs],
            recording_bytes=out.path("recording.rrd").stat().st_size,
        )
