"""Whole runs and batches.

`run_pipeline` runs ingest -> model -> simulate -> report on one dataset. A stage whose
folder is complete and unedited and whose fingerprint (its inputs' hashes and resolved
config, rundir) matches what it would record now is skipped; ``force`` redoes every
stage. Every stage writes its folder under a temporary name and renames it when
complete (manifest last), so an interrupted stage simply runs again. A run is all or
nothing (rundir.RunDir.transaction): when a stage fails, the folders the run replaced
are put back.

`run_batch` (batch) makes every dataset under a root folder a task on Dask distributed:
a LocalCluster of worker processes on 127.0.0.1 by default, or the scheduler at a given
address (cluster). A failing dataset is reported with its error and does not stop the
others.
"""

from __future__ import annotations

import importlib
import time
from pathlib import Path

from .batch import METRICS, find_datasets, run_batch, write_batch_csv
from .cluster import (
    DASHBOARD_ADDRESS,
    SCHEDULER_SCHEMES,
    TlsFiles,
    connect,
    local_cluster,
    probe_scheduler,
)
from .config import AamrConfig, ControllersConfig
from .io import sweep_stale
from .preflight import dataset_folder
from .results import PipelineResult, StageRun
from .rundir import ORDER, RunDir, fingerprint, stage_config

__all__ = [
    "DASHBOARD_ADDRESS",
    "METRICS",
    "SCHEDULER_SCHEMES",
    "TlsFiles",
    "connect",
    "find_datasets",
    "local_cluster",
    "planned",
    "probe_scheduler",
    "run_batch",
    "run_pipeline",
    "write_batch_csv",
]


def planned(
    stage: str,
    dataset: Path,
    run: RunDir,
    cfg: AamrConfig,
    ccfg: ControllersConfig,
    crs: str | None = None,
):
    """The fingerprint ``stage`` would record if it ran now with these configs (its
    inputs' hashes as the earlier stages hold them, its resolved config; ``crs``: the
    export's)."""
    if stage == "ingest":
        from .ingest.run import IngestOptions, ingest_config, open_sources

        return fingerprint(open_sources(dataset, IngestOptions()).records(), ingest_config(cfg))
    if stage == "model":
        from .model.run import model_config

        return fingerprint(run.input_records("model"), model_config(cfg))
    if stage == "simulate":
        from .simulate.run import Options, simulate_config

        return fingerprint(run.input_records("simulate"), simulate_config(cfg, ccfg, Options()))
    if stage == "export":
        from .export.run import export_config

        spec = cfg.export.crs if crs is None else crs
        return fingerprint(run.input_records("export"), export_config(cfg, spec))
    return fingerprint(run.input_records("report", run.truth_records()), stage_config("report", {}))


def run_pipeline(
    dataset: Path | str,
    run: Path | str,
    cfg: AamrConfig,
    ccfg: ControllersConfig,
    force: bool = False,
    progress=None,
    export: bool = False,
    crs: str | None = None,
) -> PipelineResult:
    """All stages on one dataset; returns what ran, what was skipped, timings, Table 1.
    ``export``: the export stage too (RUN/export/, in ``crs`` or ``[export] crs``).

    A stage runs when its folder is missing, incomplete or edited, when an earlier
    stage's outputs changed, or when its config did (its fingerprint, rundir); else it
    is skipped. ``force`` runs every stage."""
    from .ingest.run import check_apart, run_ingest

    dataset, root = Path(dataset), Path(run)
    dataset_folder(dataset)
    check_apart(dataset, root)
    rd = RunDir(root)
    # All or nothing: a stage that fails puts back every stage folder this run replaced.
    # The run directory is held before the later stages' modules load (seconds, each
    # when its stage runs), so a second command on it fails at once.
    with rd.transaction():
        funcs = {
            "ingest": lambda: run_ingest(dataset, root, cfg),
            "model": lambda: _stage("model").run_model(root, cfg),
            "simulate": lambda: _stage("simulate").run_simulate(root, cfg, ccfg),
            "report": lambda: _stage("report").run_report(root),
        }
        if export:
            funcs["export"] = lambda: _stage("export").run_export(root, cfg, crs=crs)
        status = _run_stages(rd, dataset, cfg, ccfg, force, funcs, progress, crs)
        summary = rd.read_json("simulate/summary.json")
    return PipelineResult(
        dataset=str(dataset),
        run=str(root),
        stages={stage: StageRun(**s) for stage, s in status.items()},
        controllers=summary["controllers"],
        compare_with_paper=summary.get("compare_with_paper") is True,
    )


def _stage(name: str):
    """A stage's runner module, loaded when the stage runs (its libraries take seconds
    to load; a run whose stages are current needs none of them)."""
    return importlib.import_module(f"{__package__}.{name}.run")


def _run_stages(
    rd: RunDir, dataset: Path, cfg, ccfg, force: bool, funcs, progress, crs=None
) -> dict:
    """Each stage of ``funcs`` that is not current, in order; what ran and what was
    skipped."""
    status: dict[str, dict] = {}
    for stage in (s for s in ORDER if s in funcs):
        if not force and rd.is_current(stage, planned(stage, dataset, rd, cfg, ccfg, crs)):
            sweep_stale(rd.folder(stage))  # what a killed earlier run left half-written
            status[stage] = {"ran": False, "seconds": 0.0}
            if progress:
                progress(stage, "skipped")
            continue
        if progress:
            progress(stage, "running")
        t0 = time.perf_counter()
        funcs[stage]()
        rd.forget(stage)
        status[stage] = {"ran": True, "seconds": time.perf_counter() - t0}
        if progress:
            progress(stage, f"done in {status[stage]['seconds']:.1f} s")
    return status
