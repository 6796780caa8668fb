"""Inputs that were answered with exit 1 ("unexpected ...") or with two lines: each is
now one line naming the option or setting, exit 2, nothing written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import BUNDLED, ROOT, aamr


def _refused(proc, *fragments: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stdout + proc.stderr
    for f in fragments:
        assert f in lines[0], lines[0]


def test_cores_in_other_digits():
    """'²' is a digit to str.isdigit, not a number to int()."""
    env = os.environ | {"AAMR_CORES": "²"}
    proc = subprocess.run(
        [sys.executable, "-m", "cli", "config", "show", "aamr"],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        check=False,
    )
    _refused(proc, "AAMR_CORES", "not a number of cores")


def test_a_laz_scale_no_coordinate_fits(tmp_path):
    cfg = tmp_path / "aamr.toml"
    cfg.write_text(
        (ROOT / "configs" / "aamr.toml").read_text().replace("scale_m = 0.0001", "scale_m = 1e-300")
    )
    assert "scale_m = 1e-300" in cfg.read_text()
    proc = aamr("config", "show", "aamr", "--path", str(cfg), check=False)
    _refused(proc, "export.scale_m", "allowed range [1e-06, 0.01]")


def test_a_replay_rate_beyond_the_clock(tmp_path):
    out = tmp_path / "run"
    proc = aamr(
        "replay",
        str(BUNDLED),
        "--out",
        str(out),
        "--rate",
        "1e-300",
        "--no-recording",
        check=False,
    )
    _refused(proc, "--rate 1e-300", "from 0.001 to 10000")
    assert "replaying" not in proc.stdout + proc.stderr
    assert not out.exists()


def test_schedulers_that_cannot_be(tmp_path):
    proc = aamr(
        "batch",
        str(BUNDLED.parent),
        "--out",
        str(tmp_path / "b"),
        "--scheduler",
        "ucx://127.0.0.1:1",
        check=False,
    )
    _refused(proc, "ucx://127.0.0.1:1", "ucx-py")
    proc = aamr(
        "batch",
        str(BUNDLED.parent),
        "--out",
        str(tmp_path / "c"),
        "--scheduler",
        "tcp://127.0.0.1:1\nx",
        check=False,
    )
    _refused(proc, "not a Dask scheduler address", "newline")
    assert not (tmp_path / "b").exists() and not (tmp_path / "c").exists()


def test_a_preview_onto_a_folder(tmp_path):
    folder = tmp_path / "here"
    folder.mkdir()
    (folder / "keep.txt").write_text("x")
    proc = aamr("preview", str(BUNDLED), "--out", str(folder), check=False)
    _refused(proc, f"--out {folder}", "a folder")
    assert sorted(p.name for p in folder.iterdir()) == ["keep.txt"]
    assert not [p for p in Path(tmp_path).iterdir() if p.name.startswith(".")]


def test_a_replay_whose_ground_process_is_killed(tmp_path):
    """kill -9 of the ground model's process under a replay: one line saying so, exit 2
    (it was 'unexpected GroundWorkerError ... exit code None', exit 1)."""
    import time

    import psutil

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cli",
            "replay",
            str(BUNDLED),
            "--out",
            str(out),
            "--rate",
            "1.0",
            "--no-recording",
            "--ground-processes",
            "1",
            "--no-realtime",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        me, victim, deadline = psutil.Process(proc.pid), None, time.monotonic() + 60
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            for child in me.children(recursive=True):
                if "replay.worker" in " ".join(child.cmdline()):
                    victim = child
            time.sleep(0.2)
        assert victim is not None, "the replay started no ground process"
        time.sleep(1.0)  # the loop is under way
        victim.kill()
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2, stderr
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    assert "killed by signal 9 (SIGKILL)" in lines[0], lines[0]


def test_the_batch_cluster_tells_nothing_over_http():
    """The batch's own cluster: its scheduler's and workers' HTTP servers answer 404 to
    every route that told its identity, workers, logs and call stacks."""
    import urllib.error
    import urllib.request

    from aamr_pipeline.pipeline import local_cluster

    cluster, client = local_cluster(1)
    try:
        ports = [cluster.scheduler.http_server.port]
        info = client.scheduler_info()["workers"]
        ports += [
            w["services"]["dashboard"]
            for w in info.values()
            if "dashboard" in w.get("services", {})
        ]
        assert len(ports) == 2  # the scheduler's and the worker's
        for port in ports:
            for path in ("/json/identity.json", "/info/main/workers.html", "/health", "/metrics"):
                try:
                    urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5)
                except urllib.error.HTTPError as err:
                    assert err.code == 404, (port, path)
                else:
                    raise AssertionError(f"http://127.0.0.1:{port}{path} answered")
    finally:
        client.close()
        cluster.close()


def _server(reply: bytes | None):
    """A TCP server on 127.0.0.1 that accepts and then says ``reply`` (an HTTP server's
    400) or nothing at all; returns (port, stop)."""
    import socket
    import threading

    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(8)
    sock.settimeout(0.2)
    done, held = threading.Event(), []

    def serve():
        while not done.is_set():
            try:
                conn, _ = sock.accept()
            except OSError:
                continue
            held.append(conn)
            if reply is not None:
                conn.settimeout(2)
                try:
                    conn.recv(1024)
                    conn.sendall(reply)
                except OSError:
                    pass

    threading.Thread(target=serve, daemon=True).start()

    def stop():
        done.set()
        for c in held:
            c.close()
        sock.close()

    return sock.getsockname()[1], stop


def test_schedulers_that_do_not_speak_dask(tmp_path):
    """A server that accepts and stays silent waited on without end; one that answers
    as HTTP does ("HTTP/1.1 400") was 'out of memory'. Each is one line in seconds."""
    import time

    for reply, fragment in (
        (None, "no Dask scheduler answers within 5 s"),
        (b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n", "does not speak Dask"),
    ):
        port, stop = _server(reply)
        try:
            t0 = time.monotonic()
            proc = aamr(
                "batch",
                str(BUNDLED.parent),
                "--out",
                str(tmp_path / "b"),
                "--scheduler",
                f"tcp://127.0.0.1:{port}",
                check=False,
            )
            elapsed = time.monotonic() - t0
        finally:
            stop()
        _refused(proc, f"tcp://127.0.0.1:{port}", fragment)
        assert elapsed < 60  # a bound for a hang, not a timing claim
        assert not (tmp_path / "b").exists()
