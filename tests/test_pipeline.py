"""`aamr run` and `aamr batch` (Dask): skipping, failures, a real scheduler, resuming."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT, aamr


def stage_finished(run: Path, stage: str) -> int:
    """When the stage's manifest (written last) was written."""
    return (run / stage / "manifest.json").stat().st_mtime_ns


@pytest.fixture(scope="module")
def batch_root(small_native, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("batch")
    for name in ("lane-a", "lane-b", "lane-c"):
        shutil.copytree(small_native, root / name)
    # lane-c is corrupt: its INS log lost every record.
    ins = root / "lane-c" / "ins.csv"
    ins.write_text(ins.read_text().splitlines()[0] + "\n")
    return root


def test_run_twice_skips_every_stage(small_native, tmp_path):
    run = tmp_path / "run"
    first = aamr("run", str(small_native), "--out", str(run))
    assert first.stderr.count("ran in") == 4
    stamps = {s: stage_finished(run, s) for s in ("ingest", "model", "simulate", "report")}
    second = aamr("run", str(small_native), "--out", str(run))
    assert second.stderr.count("skipped (up to date)") == 4
    assert {s: stage_finished(run, s) for s in stamps} == stamps
    assert (run / "report" / "recording.rrd").is_file()
    # A changed config redoes what depends on it, and only that.
    cfg = tmp_path / "controllers.toml"
    cfg.write_text(
        (ROOT / "configs" / "controllers.toml")
        .read_text()
        .replace("kp_1_s = 20.0", "kp_1_s = 10.0")
    )
    third = aamr("run", str(small_native), "--out", str(run), "--controllers-config", str(cfg))
    assert "ingest    skipped" in third.stderr and "model     skipped" in third.stderr
    assert "simulate  ran" in third.stderr and "report    ran" in third.stderr
    forced = aamr("run", str(small_native), "--out", str(run), "--force")
    assert forced.stderr.count("ran in") == 4


@pytest.fixture(scope="module")
def two_lanes(batch_root, tmp_path_factory) -> Path:
    """A good lane and the corrupt one: the batches on a scheduler of their own."""
    root = tmp_path_factory.mktemp("batch2")
    for name in ("lane-a", "lane-c"):
        shutil.copytree(batch_root / name, root / name)
    return root


def check_batch(
    out: Path, proc: subprocess.CompletedProcess, good: tuple[str, ...] = ("lane-a", "lane-b")
) -> None:
    assert proc.returncode == 1, proc.stderr
    n = len(good) + 1
    assert "lane-c" in proc.stderr and f"1 of {n} datasets failed" in proc.stderr
    assert "no INS records" in proc.stderr
    for name in good:
        assert (out / name / "report" / "recording.rrd").is_file()
    assert not (out / "lane-c" / "ingest").exists()
    rows = (out / "batch.csv").read_text().splitlines()
    assert rows[0].startswith("dataset,status,seconds,stages_run,error")
    status = {r.split(",")[0]: r.split(",")[1] for r in rows[1:]}
    assert status == {**dict.fromkeys(good, "ok"), "lane-c": "failed"}


def test_batch_on_a_local_cluster(batch_root, tmp_path):
    """The batch, with each run's export: every run directory holds it, in the CRS asked
    for; a geographic CRS is refused before the cluster starts (exit 2, one line)."""
    out = tmp_path / "runs"
    bad = aamr(
        "batch", str(batch_root), "--out", str(out), "--export", "--crs", "EPSG:4326", check=False
    )
    assert bad.returncode == 2 and "not a projected CRS" in bad.stderr and not out.exists()
    proc = aamr(
        "batch",
        str(batch_root),
        "--out",
        str(out),
        "--workers",
        "2",
        "--export",
        "--crs",
        "EPSG:32617",
        check=False,
    )
    check_batch(out, proc)
    for run in (p for p in out.iterdir() if p.is_dir()):
        man = json.loads((run / "export" / "manifest.json").read_text())
        assert man["crs"]["epsg"] == 32617 and (run / "export" / "cloud.laz").is_file()


def _pki(folder: Path) -> dict[str, Path]:
    """A certificate authority and one certificate it signed for 127.0.0.1 (PEM files),
    as a site's own PKI would issue them to a scheduler, its workers and its clients."""
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)

    def cert(subject, issuer, key, sign_key, ca):
        b = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
            .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer)]))
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
        )
        if not ca:
            b = b.add_extension(
                x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                critical=False,
            )
        return b.sign(sign_key, hashes.SHA256())

    ca_key, key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca = cert("test CA", "test CA", ca_key, ca_key, True)
    leaf = cert("127.0.0.1", "test CA", key, ca_key, False)
    files = {"ca": folder / "ca.pem", "cert": folder / "cert.pem", "key": folder / "key.pem"}
    files["ca"].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    files["cert"].write_bytes(leaf.public_bytes(serialization.Encoding.PEM))
    files["key"].write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return files


@pytest.mark.parametrize("protocol", ["tcp", "tls"])
def test_batch_on_a_dask_scheduler_with_two_workers(two_lanes, tmp_path, protocol):
    """A scheduler and two workers started with Dask's own commands, plain or TLS (the
    client gives --tls-ca-file/--tls-cert/--tls-key; without them it is refused)."""
    dask = str(Path(sys.executable).parent / "dask")
    sched_file = tmp_path / "scheduler.json"
    tls = []
    if protocol == "tls":
        pki = _pki(tmp_path)
        tls = ["--tls-ca-file", str(pki["ca"]), "--tls-cert", str(pki["cert"])]
        tls += ["--tls-key", str(pki["key"])]
    common = ["--no-dashboard", "--scheduler-file", str(sched_file), *tls]
    procs = [
        subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--protocol", protocol]
            + common,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        for _ in range(200):
            if sched_file.is_file() and sched_file.stat().st_size > 0:
                break
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith(f"{protocol}://127.0.0.1:")
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [dask, "worker", "--nthreads", "1", "--host", "127.0.0.1"] + common,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    cwd=ROOT,
                )
            )
        out = tmp_path / "runs"
        if protocol == "tls":
            plain = aamr(
                "batch", str(two_lanes), "--out", str(out), "--scheduler", address, check=False
            )
            assert plain.returncode == 2 and "give the TLS files" in plain.stderr
            assert not out.exists()
        proc = aamr(
            "batch",
            str(two_lanes),
            "--out",
            str(out),
            "--scheduler",
            address,
            *tls,
            check=False,
        )
        check_batch(out, proc, good=("lane-a",))
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_killed_batch_resumes_without_redoing_finished_work(batch_root, tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    for name in ("lane-a", "lane-b"):
        shutil.copytree(batch_root / name, root / name)
    out = tmp_path / "runs"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cli",
            "batch",
            str(root),
            "--out",
            str(out),
            "--workers",
            "1",
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.time() + 240
        done = None
        while time.time() < deadline and done is None:
            for name in ("lane-a", "lane-b"):
                if (out / name / "report" / "manifest.json").is_file():
                    done = name
            time.sleep(0.2)
        assert done is not None, "no dataset finished"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    first = {s: stage_finished(out / done, s) for s in ("ingest", "model", "simulate", "report")}
    again = aamr("batch", str(root), "--out", str(out), "--workers", "1")
    assert again.returncode == 0
    assert {s: stage_finished(out / done, s) for s in first} == first  # not redone
    other = "lane-b" if done == "lane-a" else "lane-a"
    assert (out / other / "report" / "recording.rrd").is_file()
    assert not list(out.rglob(".*.tmp-*"))  # nothing half-written left behind


def test_a_worker_killed_under_its_dataset_fails_that_dataset_alone(batch_root, tmp_path):
    """The worker process running a dataset is killed (as the kernel's out-of-memory
    killer does), with the scheduler allowed no retry: that dataset is listed as failed
    with the reason, the next runs on the worker its nanny restarts, batch.csv is
    written and the exit status is 1, with no traceback."""
    import psutil

    root = tmp_path / "root"
    root.mkdir()
    for name in ("lane-a", "lane-b"):
        shutil.copytree(batch_root / name, root / name)
    out = tmp_path / "runs"
    env = os.environ | {"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}
    argv = [sys.executable, "-m", "cli", "batch", str(root), "--out", str(out)]
    proc = subprocess.Popen(
        [*argv, "--workers", "1"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    killed = None
    try:
        deadline = time.time() + 120
        while killed is None and time.time() < deadline:
            begun = [p.name for p in out.iterdir() if p.is_dir()] if out.is_dir() else []
            if begun:  # the first dataset's run directory: its task is running
                workers = [
                    c
                    for c in psutil.Process(proc.pid).children(recursive=True)
                    if "resource_tracker" not in " ".join(c.cmdline())
                ]
                assert len(workers) == 1, [c.cmdline() for c in workers]
                workers[0].kill()
                killed = begun[0]
            time.sleep(0.05)
        assert killed is not None, "no dataset started"
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    assert f"{killed}: failed" in stderr and "the worker process running it died" in stderr
    rows = (out / "batch.csv").read_text().splitlines()
    status = {r.split(",")[0]: r.split(",")[1] for r in rows[1:]}
    other = "lane-b" if killed == "lane-a" else "lane-a"
    assert status == {killed: "failed", other: "ok"}, rows
    assert (out / other / "report" / "recording.rrd").is_file()


def test_a_killed_writers_leftovers_are_swept_by_the_next_writer(tmp_path):
    """Temporary outputs name their writer (host, process): the next writer of the same
    output removes those of processes that are gone, and leaves live ones and other
    hosts' alone."""
    from aamr_pipeline import io as aio

    out = tmp_path / "ingest"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".ingest.tmp-{aio._HOST}-{dead.pid}-0000abcd"
    live = tmp_path / f".ingest.tmp-{aio._HOST}-1-0000abcd"  # pid 1 is always running
    other = tmp_path / ".ingest.tmp-otherhost-999999-0000abcd"
    for d in (stale, live, other):
        d.mkdir()
        (d / "points.parquet").write_bytes(b"half")
    stale_file = tmp_path / f".fingerprint.tmp-{aio._HOST}-{dead.pid}-0000abcd.json"
    stale_file.write_text("{")
    with aio.atomic_dir(out) as tmp:
        (tmp / "x").write_text("done")
    with aio.atomic_path(tmp_path / "fingerprint.json") as tmp:
        tmp.write_text("{}")
    assert not stale.exists() and not stale_file.exists()
    assert live.exists() and other.exists()
    assert (out / "x").read_text() == "done"
    assert (tmp_path / "fingerprint.json").read_text() == "{}"


def test_each_local_worker_gets_its_share_of_the_machines_cores(monkeypatch, tmp_path):
    """AAMR_CORES narrows the cores a process's own threads may use (never past its
    affinity); a local batch's task sets its worker's share unless the environment
    already names one."""
    from aamr_pipeline import cores as c
    from aamr_pipeline.batch import _task
    from aamr_pipeline.errors import ConfigError

    monkeypatch.setattr(c.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    monkeypatch.delenv(c.ENV, raising=False)
    assert c.available() == 4 and c.cores() == 4
    assert [c.share(n) for n in (1, 2, 3, 4, 8)] == [4, 2, 1, 1, 1]
    for value, expect in (("1", 1), ("3", 3), ("99", 4), (" 2 ", 2), ("", 4)):
        monkeypatch.setenv(c.ENV, value)
        assert c.cores() == expect, value
    for value in ("0", "-2", "two", "1.5"):
        monkeypatch.setenv(c.ENV, value)
        with pytest.raises(ConfigError, match="AAMR_CORES"):
            c.cores()
    from aamr_pipeline.replay.worker import ground_processes

    monkeypatch.setenv(c.ENV, "1")  # the replay's ground model then runs in one process
    assert ground_processes() == 1 and ground_processes(3) == 3
    monkeypatch.delenv(c.ENV)
    assert ground_processes() == 2
    row = _task(str(tmp_path / "no-dataset"), str(tmp_path / "run"), {}, {}, False, cores=2)
    assert row["status"] == "failed" and c.cores() == 2  # the task ran with its share
    monkeypatch.setenv(c.ENV, "1")  # the user's own setting is kept
    _task(str(tmp_path / "no-dataset"), str(tmp_path / "run"), {}, {}, False, cores=2)
    assert c.cores() == 1


def test_the_batch_starts_no_more_workers_than_datasets(batch_root, tmp_path, monkeypatch):
    """--workers 8 on one dataset starts one worker process; the failing dataset is
    still listed."""
    from aamr_pipeline import batch as pipeline
    from aamr_pipeline.config import load_named

    root = tmp_path / "root"
    shutil.copytree(batch_root / "lane-c", root / "lane-c")  # its INS log is empty
    started = []
    real = pipeline.local_cluster

    def counted(workers, **kw):
        started.append(workers)
        return real(workers, **kw)

    monkeypatch.setattr(pipeline, "local_cluster", counted)
    cfg, ccfg = load_named("aamr"), load_named("controllers")
    rows = pipeline.run_batch(root, tmp_path / "runs", cfg, ccfg, workers=8)
    assert started == [1]
    assert [r["status"] for r in rows] == ["failed"] and "no INS records" in rows[0]["error"]


def test_the_batch_cluster_refuses_a_plain_client_and_serves_no_dashboard():
    """The LocalCluster speaks TLS with credentials of its own: another local process
    without them cannot submit work. Nothing listens on the dashboard's port 8787."""
    import socket

    from dask.distributed import Client

    from aamr_pipeline.pipeline import local_cluster

    cluster, client = local_cluster(1)
    try:
        assert cluster.scheduler_address.startswith("tls://127.0.0.1:")
        assert client.submit(lambda: 41 + 1).result(timeout=30) == 42
        # The workers keep glibc's own trimming (Dask's 64 kB threshold slows a run by 60 %).
        env = client.run(lambda: __import__("os").environ.get("MALLOC_TRIM_THRESHOLD_", "unset"))
        assert set(env.values()) == {"unset"}
        with pytest.raises((TypeError, OSError, TimeoutError)):
            Client(cluster.scheduler_address, timeout="3s")
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", 8787)) != 0
    finally:
        client.close()
        cluster.close()


def test_the_dashboard_is_served_when_asked_for():
    """--dashboard: Dask's dashboard answers HTTP on 127.0.0.1 while the cluster is up."""
    import urllib.request

    from aamr_pipeline.pipeline import local_cluster

    cluster, client = local_cluster(1, dashboard=True)
    try:
        link = cluster.dashboard_link
        assert link.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(link, timeout=20) as resp:
            assert resp.status == 200
            assert b"Dask" in resp.read()
    finally:
        client.close()
        cluster.close()


def test_the_dashboard_of_a_named_scheduler_is_refused(batch_root, tmp_path):
    proc = aamr(
        "batch",
        str(batch_root),
        "--out",
        str(tmp_path / "runs"),
        "--scheduler",
        "tcp://127.0.0.1:9",
        "--dashboard",
        check=False,
    )
    assert proc.returncode == 2 and "--dashboard serves the batch's own cluster" in proc.stderr
    assert not (tmp_path / "runs").exists()
