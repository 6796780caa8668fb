"""The CLI for the tests, without an interpreter's start and imports per command.

A command of `aamr` spends one to three seconds loading its libraries before it does
anything, and the suite runs some hundreds of them. Each pytest worker therefore starts
one server process that loads the pipeline's modules and libraries once; for each
command it forks a process that runs ``python -m cli`` (or a script: the benches,
tests/test_bench.py) from there on (argv, working folder, environment, stdin from
/dev/null, stdout and stderr to files), and reports
how that process ended, as ``subprocess.run`` would (a negative code for a signal).

What a fork shares is only what was imported; nothing of the pipeline has run in the
server. Libraries that start threads of their own on import (rerun's) are left out, so
the fork happens with no thread of the pipeline's running. The start-up itself is
measured by bench/bench_startup.py. ``AAMR_TESTS_EXEC=1`` runs every command as a plain
subprocess instead.
"""

from __future__ import annotations

import atexit
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

# Loaded once by the server: the CLI, every stage and the libraries they take.
PRELOAD = (
    "numpy",
    "pandas",
    "pyarrow.parquet",
    "scipy.ndimage",
    "scipy.optimize",
    "scipy.spatial",
    "numba",
    "matplotlib",
    "trimesh",
    "open3d",
    "aamr_pipeline.cli.main",
    "aamr_pipeline.pipeline",
    "aamr_pipeline.ingest.run",
    "aamr_pipeline.model.run",
    "aamr_pipeline.simulate.run",
    "aamr_pipeline.report.figures",
    "aamr_pipeline.export.run",
    "aamr_pipeline.calibrate.run",
    "aamr_pipeline.synth",
)
# Imports that start threads: a fork copies none of them, so they load in the command.
NOT_PRELOADED = ("rerun",)

SERVER = r"""
import ctypes, importlib, json, os, runpy, signal, socket, sys
ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: ends with the thread that started it
import matplotlib
matplotlib.use("Agg")
from tests.cli_server import PRELOAD, NOT_PRELOADED
for name in PRELOAD:
    importlib.import_module(name)
if any(m in sys.modules for m in NOT_PRELOADED):
    sys.exit("a module that starts threads was loaded")
path = sys.argv[1]
srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
srv.bind(path + ".tmp")
srv.listen(64)
os.rename(path + ".tmp", path)
signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # the runners are reaped by the kernel
while True:
    conn, _ = srv.accept()
    if os.fork():
        conn.close()
        continue
    # The runner: forks the command's process and reports how it ended.
    srv.close()
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    req = json.loads(conn.makefile("rb").readline())
    pid = os.fork()
    if pid == 0:
        conn.close()
        os.chdir(req["cwd"])
        os.environ.clear()
        os.environ.update(req["env"])
        for fd, name, flags in (
            (0, os.devnull, os.O_RDONLY),
            (1, req["stdout"], os.O_WRONLY | os.O_TRUNC),
            (2, req["stderr"], os.O_WRONLY | os.O_TRUNC),
        ):
            f = os.open(name, flags)
            os.dup2(f, fd)
            os.close(f)
        code = 0
        try:
            if req.get("script"):  # python SCRIPT ARGS: its folder first on the path
                sys.argv = [req["script"], *req["args"]]
                sys.path.insert(0, os.path.dirname(req["script"]))
                runpy.run_path(req["script"], run_name="__main__")
            else:
                sys.argv = ["-m", *req["args"]]
                runpy.run_module("cli", run_name="__main__", alter_sys=True)
        except SystemExit as e:
            if e.code is None:
                code = 0
            elif isinstance(e.code, int):
                code = e.code
            else:
                print(e.code, file=sys.stderr)
                code = 1
        except BaseException:
            import traceback
            traceback.print_exc()
            code = 1
        try:
            import atexit
            atexit._run_exitfuncs()
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    conn.sendall(json.dumps({"code": os.waitstatus_to_exitcode(status)}).encode() + b"\n")
    os._exit(0)
"""

_lock = threading.Lock()
_server: dict = {}


def _start(root: Path) -> str | None:
    """The worker's server (started on the first command): its socket, or None where
    it cannot run (then every command is a plain subprocess)."""
    with _lock:
        proc = _server.get("proc")
        if "path" in _server and (proc is None or proc.poll() is None):
            return _server["path"]
        # Not started, or ended: the server dies with the thread that started it
        # (PR_SET_PDEATHSIG), and a command may be the first from a thread of a pool.
        stop()
        registered = _server.get("atexit", False)
        _server.clear()
        _server.update(path=None, atexit=registered)
        if os.environ.get("AAMR_TESTS_EXEC") == "1" or not hasattr(os, "fork"):
            return None
        folder = Path(tempfile.mkdtemp(prefix="aamr-cli-"))
        path = str(folder / "cli.sock")
        log = folder / "server.log"
        with open(log, "wb") as f:
            proc = subprocess.Popen(
                [sys.executable, "-c", SERVER, path],
                cwd=root,
                stdin=subprocess.DEVNULL,
                stdout=f,
                stderr=f,
            )
        if not _server.get("atexit"):
            atexit.register(stop)
        _server.update(proc=proc, folder=folder, atexit=True)

        t_end = time.monotonic() + 120
        while not os.path.exists(path):
            if proc.poll() is not None or time.monotonic() > t_end:
                proc.kill()
                print(f"tests/cli_server.py: no server ({log.read_text()[-300:]})")
                return None
            time.sleep(0.05)
        _server["path"] = path
        return path


def stop() -> None:
    proc = _server.get("proc")
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()
    if _server.get("folder"):
        import shutil

        shutil.rmtree(_server["folder"], ignore_errors=True)


def run(args: list[str], root: Path) -> subprocess.CompletedProcess:
    """``python -m cli ARGS`` in ``root``, as ``subprocess.run(..., capture_output=True,
    text=True)`` gives it."""
    return _run(args, root, root, None, None)


def run_script(
    script: Path, args: list[str], root: Path, cwd: Path, env: dict | None = None
) -> subprocess.CompletedProcess:
    """``python SCRIPT ARGS`` in ``cwd`` (with ``env``, else this process's environment),
    forked from the server of ``root``, as ``subprocess.run`` gives it."""
    return _run(args, root, cwd, str(script), env)


def _run(args, root: Path, cwd: Path, script: str | None, env: dict | None):
    argv = [sys.executable, *([script] if script else ["-m", "cli"]), *args]
    env = dict(os.environ) if env is None else dict(env)
    path = _start(root)
    if path is None:
        return subprocess.run(argv, capture_output=True, text=True, cwd=cwd, env=env)
    with tempfile.TemporaryDirectory(prefix="aamr-cmd-") as tmp:
        out, err = Path(tmp) / "stdout", Path(tmp) / "stderr"
        out.touch()
        err.touch()
        req = {
            "args": list(args),
            "script": script,
            "cwd": str(cwd),
            "env": env,
            "stdout": str(out),
            "stderr": str(err),
        }
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.connect(path)
            s.sendall(json.dumps(req).encode() + b"\n")
            reply = s.makefile("rb").readline()
        if not reply:
            raise RuntimeError(f"tests/cli_server.py: the command's runner ended: {args}")
        code = json.loads(reply)["code"]
        return subprocess.CompletedProcess(
            argv, code, out.read_text(errors="replace"), err.read_text(errors="replace")
        )
