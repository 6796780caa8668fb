"""`aamr batch`: every dataset under a root folder a task on Dask distributed (a
LocalCluster of worker processes on 127.0.0.1 by default, or the scheduler at a given
address, cluster). A failing dataset is reported with its error and does not stop the
others; the rows go to batch.csv."""

from __future__ import annotations

import csv
import os
import time
import traceback
from pathlib import Path

from .cluster import TlsFiles, connect, local_cluster
from .config import AamrConfig, ControllersConfig, to_plain
from .control.registry import CONTROLLERS
from .cores import ENV as CORES_ENV
from .cores import share as cores_share
from .errors import AamrError, ConfigError, DataError
from .io import atomic_path


def find_datasets(root: Path) -> list[Path]:
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: not a folder")
    found = sorted(p.parent for p in root.rglob("dataset.toml"))
    if not found:
        raise DataError(f"{root}: no dataset (no folder with a dataset.toml)")
    return found


def _task(
    dataset: str,
    run: str,
    cfg_plain: dict,
    ccfg_plain: dict,
    force: bool,
    export: bool = False,
    crs: str | None = None,
    cores: int | None = None,
) -> dict:
    """One dataset on a worker: never raises, so one failure cannot stop the batch.
    ``cores``: the worker's share of its machine, for the threads of its own work
    (aamr_pipeline.cores), unless the worker's environment names one."""
    from .pipeline import run_pipeline  # here: pipeline imports this module

    t0 = time.perf_counter()
    if cores is not None:
        os.environ.setdefault(CORES_ENV, str(cores))
    try:
        cfg = AamrConfig.model_validate(cfg_plain)
        ccfg = ControllersConfig.model_validate(ccfg_plain)
        out = run_pipeline(dataset, run, cfg, ccfg, force, export=export, crs=crs).to_dict()
        out.update(status="ok", error="", seconds=time.perf_counter() - t0)
        return out
    except AamrError as err:
        return {
            "dataset": dataset,
            "run": run,
            "status": "failed",
            "error": str(err),
            "seconds": time.perf_counter() - t0,
        }
    except Exception as err:  # a bug, not bad input: keep the traceback
        return {
            "dataset": dataset,
            "run": run,
            "status": "failed",
            "error": f"{type(err).__name__}: {err}\n{traceback.format_exc()}",
            "seconds": time.perf_counter() - t0,
        }


def _lost(dataset: Path, run: Path, err: Exception, submitted: float) -> dict:
    """The row of a dataset whose task never returned: its worker process died under
    it (killed, out of memory, crashed) as many times as the scheduler allows
    (``distributed.scheduler.allowed-failures``), or the scheduler lost it."""
    from distributed.scheduler import KilledWorker

    if isinstance(err, KilledWorker):
        why = (
            "the worker process running it died (killed, out of memory or crashed) "
            f"{err.allowed_failures + 1} time(s)"
        )
    else:
        why = f"its task was lost ({type(err).__name__}: {err})"
    return {
        "dataset": str(dataset),
        "run": str(run),
        "status": "failed",
        "error": why,
        "seconds": time.perf_counter() - submitted,
    }


METRICS = ("dh_max_m", "roll_max_deg", "dgamma_max_deg", "beta_min_deg", "stability_increment_pct")


def run_batch(
    root: Path | str,
    out: Path | str,
    cfg: AamrConfig,
    ccfg: ControllersConfig,
    workers: int = 2,
    scheduler: str | None = None,
    force: bool = False,
    on_result=None,
    tls: TlsFiles | None = None,
    dashboard: bool = False,
    on_dashboard=None,
    export: bool = False,
    crs: str | None = None,
) -> list[dict]:
    """Every dataset under ``root`` on Dask; writes ``out/batch.csv``; returns the rows.
    ``export``: each run's export too (in ``crs``, checked before the batch starts).

    ``scheduler``: the address of a running scheduler (``tls``: the certificate files to
    reach it); else a LocalCluster of ``workers`` processes (local_cluster), with Dask's
    dashboard when ``dashboard`` (its address goes to ``on_dashboard``)."""
    root, out = Path(root), Path(out)
    datasets = find_datasets(root)
    check_batch(root, out, datasets, cfg, scheduler, dashboard, export, crs)
    if scheduler:
        client = connect(scheduler, tls=tls)
        cluster, share = None, None  # the workers' machines are theirs to share
    else:
        workers = min(workers, len(datasets))  # a worker more would only start and stop
        cluster, client = local_cluster(workers, dashboard=dashboard)
        share = cores_share(workers)  # two workers on two cores: one core each
        if dashboard and on_dashboard:
            on_dashboard(cluster.dashboard_link)
    out.mkdir(parents=True, exist_ok=True)
    try:
        args = (to_plain(cfg), to_plain(ccfg), force, export, crs, share)
        # The batch's own cluster gets a dataset per worker and the next as one ends, so
        # that a worker holds only the dataset it runs: one that dies (out of memory,
        # killed) counts against that dataset alone. A running scheduler gets them all.
        first = len(datasets) if cluster is None else workers
        rows = _gather(client, datasets, out, args, first, on_result)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    rows.sort(key=lambda r: r["dataset"])
    write_batch_csv(out / "batch.csv", rows)
    return rows


def check_batch(
    root: Path,
    out: Path,
    datasets: list[Path],
    cfg: AamrConfig,
    scheduler: str | None,
    dashboard: bool,
    export: bool,
    crs: str | None,
) -> None:
    """The batch refused before it starts: two datasets of one name, an ``out`` that is
    a file, a dashboard asked of a running scheduler, an export's CRS that is none."""
    names = [d.name for d in datasets]
    if len(set(names)) != len(names):
        raise DataError(
            f"{root}: two datasets share a folder name; run directories are named after it"
        )
    if out.exists() and not out.is_dir():
        raise DataError(f"{out}: not a folder (the batch's run directories go in it)")
    if scheduler and dashboard:
        raise DataError(
            f"{scheduler}: --dashboard serves the batch's own cluster; a running "
            "scheduler's dashboard is its own (dask scheduler --dashboard-address)"
        )
    spec = crs or cfg.export.crs
    if export and spec != "auto":
        from .geodesy import EnuOrigin, projected_crs

        try:
            projected_crs(EnuOrigin(0.0, 0.0, 0.0), spec)
        except ValueError as err:
            raise ConfigError(f"--crs / [export] crs: {err}") from None


def _gather(client, datasets: list[Path], out: Path, args: tuple, first: int, on_result):
    """The datasets' tasks, ``first`` of them at once and the next as one ends (``args``:
    _task's after the dataset and its run); their rows as they end (``on_result``)."""
    from dask.distributed import as_completed

    of = {}  # task key -> (dataset, when it was submitted)

    def submit(d: Path):
        fut = client.submit(
            _task, *(str(d), str(out / d.name), *args), key=f"aamr-{d.name}", pure=False
        )
        of[fut.key] = (d, time.perf_counter())
        return fut

    rows = []
    waiting = list(datasets)
    done = as_completed([submit(d) for d in waiting[:first]])
    waiting = waiting[first:]
    for fut in done:
        if waiting:
            done.add(submit(waiting.pop(0)))
        try:
            res = fut.result()
        except Exception as err:  # noqa: BLE001 (the task itself never raises)
            d, submitted = of[fut.key]
            res = _lost(d, out / d.name, err, submitted)
        rows.append(res)
        if on_result:
            on_result(res)
    return rows


def write_batch_csv(path: Path, rows: list[dict]) -> None:
    seen = {c for r in rows for c in r.get("controllers", {})}
    controllers = [c for c in CONTROLLERS if c in seen] + sorted(seen - set(CONTROLLERS))
    header = ["dataset", "status", "seconds", "stages_run", "error"] + [
        f"{c}.{m}" for c in controllers for m in METRICS
    ]
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            ran = ",".join(s for s, v in r.get("stages", {}).items() if v["ran"])
            vals = [
                r.get("controllers", {}).get(c, {}).get(m) for c in controllers for m in METRICS
            ]
            w.writerow(
                [
                    Path(r["dataset"]).name,
                    r["status"],
                    f"{r['seconds']:.1f}",
                    ran,
                    r["error"].splitlines()[0] if r["error"] else "",
                ]
                + ["" if v is None else f"{v:.4g}" for v in vals]
            )
