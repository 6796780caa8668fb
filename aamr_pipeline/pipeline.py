"""Whole runs and batches.

`run_pipeline` runs ingest -> model -> simulate -> report on one dataset. A stage whose
folder is complete and unedited and whose fingerprint (its inputs' hashes and resolved
config, rundir) matches what it would record now is skipped; ``force`` redoes every
stage. Every stage writes its folder under a temporary name and renames it when
complete (manifest last), so an interrupted stage simply runs again. A run is all or
nothing (rundir.RunDir.transaction): when a stage fails, the folders the run replaced
are put back.

`run_batch` makes every dataset under a root folder a task on Dask distributed: a
LocalCluster of worker processes on 127.0.0.1 by default, or the scheduler at a given
address. A failing dataset is reported with its error and does not stop the others.
"""

from __future__ import annotations

import csv
import importlib
import importlib.util
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from .config import AamrConfig, ControllersConfig, to_plain
from .control.registry import CONTROLLERS
from .cores import ENV as CORES_ENV
from .cores import share as cores_share
from .errors import AamrError, ConfigError, DataError
from .io import atomic_path, sweep_stale
from .preflight import dataset_folder
from .results import PipelineResult, StageRun
from .rundir import ORDER, RunDir, fingerprint, stage_config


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
    from dask.distributed import as_completed

    root, out = Path(root), Path(out)
    datasets = find_datasets(root)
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
    rows = []
    try:
        cfg_plain, ccfg_plain = to_plain(cfg), to_plain(ccfg)
        of = {}  # task key -> (dataset, when it was submitted)

        def submit(d: Path):
            fut = client.submit(
                _task,
                *(str(d), str(out / d.name), cfg_plain, ccfg_plain, force, export, crs, share),
                key=f"aamr-{d.name}",
                pure=False,
            )
            of[fut.key] = (d, time.perf_counter())
            return fut

        # The batch's own cluster gets a dataset per worker and the next as one ends, so
        # that a worker holds only the dataset it runs: one that dies (out of memory,
        # killed) counts against that dataset alone. A running scheduler gets them all.
        waiting = list(datasets)
        first = len(waiting) if cluster is None else workers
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
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    rows.sort(key=lambda r: r["dataset"])
    write_batch_csv(out / "batch.csv", rows)
    return rows


SCHEDULER_SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")


@dataclass(frozen=True)
class TlsFiles:
    """The client's TLS files for a scheduler that requires them (PEM): the CA that
    signed the scheduler's certificate, and the client's certificate and key."""

    ca_file: Path
    cert: Path
    key: Path

    def security(self):
        import ssl

        from distributed.security import Security

        for f in (self.ca_file, self.cert, self.key):
            if not Path(f).is_file():
                raise DataError(f"{f}: missing (a TLS file for the scheduler)")
        # Read here, so that a file that is no PEM is named (the connection would fail
        # with the scheduler's address and an OpenSSL code).
        try:
            ctx = ssl.create_default_context(cafile=str(self.ca_file))
        except (ssl.SSLError, OSError, ValueError) as err:
            raise DataError(f"{self.ca_file}: not a CA certificate in PEM ({err})") from None
        try:
            ctx.load_cert_chain(str(self.cert), str(self.key), password=lambda: b"")
        except (ssl.SSLError, OSError, ValueError) as err:
            raise DataError(
                f"{self.cert}, {self.key}: not a client certificate and its key in PEM ({err})"
            ) from None
        return Security(
            tls_ca_file=str(self.ca_file),
            tls_client_cert=str(self.cert),
            tls_client_key=str(self.key),
            require_encryption=True,
        )


DASHBOARD_ADDRESS = "127.0.0.1:8787"


def local_cluster(workers: int, dashboard: bool = False):
    """A LocalCluster of ``workers`` single-threaded processes on 127.0.0.1 that speaks
    TLS with credentials made for it alone (distributed.Security.temporary): no other
    process can submit work to it. Without ``dashboard`` the scheduler's and the workers'
    HTTP servers (which Dask always starts, on a free port of 127.0.0.1) serve no route,
    so they tell nothing (404); with it, Dask's
    dashboard (which needs Bokeh) is served on 127.0.0.1:8787, or on a free port when that
    one is taken (``cluster.dashboard_link``). Returns (cluster, client)."""
    import dask
    from dask.distributed import Client, LocalCluster
    from distributed.security import Security

    if dashboard:
        try:
            import bokeh  # noqa: F401
        except ImportError:
            raise DataError(
                "--dashboard: Dask's dashboard needs Bokeh (pip install 'aamr-pipeline[dashboard]')"
            ) from None
    address = DASHBOARD_ADDRESS if dashboard else "127.0.0.1:0"
    sec = Security.temporary()
    # Dask's nannies start their workers with MALLOC_TRIM_THRESHOLD_=65536, which makes
    # glibc hand every freed block back to the system at once: a stage's large arrays
    # then fault their pages in again each time (one 300 m `aamr run` 32 s instead of
    # 20 s, system time 19.7 s instead of 3.1 s). The workers keep glibc's own policy.
    settings: dict = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
    if not dashboard:
        # The scheduler and the workers still listen for HTTP (Dask always starts the
        # server), but with no route: no identity, worker list, logs or call stacks to
        # anyone who asks, only 404.
        settings |= {"distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}
    with dask.config.set(settings):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            protocol="tls://",
            security=sec,
            dashboard_address=address if dashboard else None,
            scheduler_kwargs={"dashboard": dashboard, "dashboard_address": address},
        )
    return cluster, Client(cluster, security=sec)


def connect(address: str, timeout_s: float = 5.0, tls: TlsFiles | None = None):
    """A client of the Dask scheduler at ``address`` (scheme://host:port), refused with
    one message when the address is malformed or nothing answers within ``timeout_s``."""
    from dask.distributed import Client

    if not address.isprintable():
        raise DataError(
            f"{address!r}: not a Dask scheduler address (it holds a newline or another "
            "control character)"
        )
    scheme, sep, rest = address.partition("://")
    host, _, port = rest.rpartition(":")
    if (
        not sep
        or scheme not in SCHEDULER_SCHEMES
        or not host
        or not port.isdigit()
        or not 0 < int(port) < 65536
    ):
        raise DataError(
            f"{address}: not a Dask scheduler address (expected scheme://host:port, "
            f"scheme one of {', '.join(SCHEDULER_SCHEMES)})"
        )
    security = tls.security() if tls is not None else None
    if scheme == "tls" and security is None:
        raise DataError(f"{address}: a TLS scheduler; give the TLS files to reach it")
    if scheme == "ucx" and importlib.util.find_spec("ucp") is None:
        raise DataError(
            f"{address}: a UCX scheduler needs ucx-py, which is not installed "
            "(pip install ucx-py; or reach the scheduler over tcp:// or tls://)"
        )
    if scheme in ("tcp", "tls"):
        probe_scheduler(address, security, timeout_s)
    try:
        return Client(address, timeout=f"{timeout_s}s", security=security)
    except ValueError as err:  # a host Dask cannot parse (an unclosed IPv6 bracket)
        raise DataError(f"{address}: not a Dask scheduler address ({err})") from None
    except (OSError, TimeoutError) as err:
        raise DataError(f"{address}: no Dask scheduler answers ({err})") from None


def probe_scheduler(address: str, security, timeout_s: float) -> None:
    """Ask ``address`` who it is, every step within ``timeout_s``: a server that does not
    speak Dask (an HTTP server, one that accepts and stays silent) is refused in seconds,
    where the client itself would wait on it without end."""
    import asyncio

    from distributed.comm import connect as comm_connect

    stage = ["connect"]

    async def ask():
        kw = security.get_connection_args("client") if security is not None else {}
        comm = await asyncio.wait_for(comm_connect(address, timeout=timeout_s, **kw), timeout_s)
        stage[0] = "answer"
        try:
            await asyncio.wait_for(comm.write({"op": "identity", "reply": True}), timeout_s)
            return await asyncio.wait_for(comm.read(), timeout_s)
        finally:
            comm.abort()

    try:
        answer = asyncio.run(ask())
    except TimeoutError:
        raise DataError(
            f"{address}: no Dask scheduler answers within {timeout_s:g} s (nothing there, "
            "or a server that does not speak Dask)"
        ) from None
    except ValueError as err:
        if stage[0] == "connect":
            raise DataError(f"{address}: not a Dask scheduler address ({err})") from None
        raise DataError(f"{address}: the server there does not speak Dask's protocol") from None
    except Exception as err:  # noqa: BLE001 - whatever a stranger's bytes make the comm raise
        if stage[0] == "answer" or isinstance(err, MemoryError):
            raise DataError(
                f"{address}: the server there does not speak Dask's protocol (its answer "
                f"is no Dask message: {type(err).__name__})"
            ) from None
        raise DataError(
            f"{address}: no Dask scheduler answers ({type(err).__name__}: "
            f"{' '.join(str(err).split())[:200]})"
        ) from None
    if not (isinstance(answer, dict) and answer.get("type") == "Scheduler"):
        raise DataError(f"{address}: the server there is not a Dask scheduler")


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
