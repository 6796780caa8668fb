"""Every bench in bench/ runs in quick mode (the same code paths on a small run) and
prints figures: benchmarks that no longer run with the code fail here, not on the day
they are needed. One at a time, each a process of its own (forked from the tests' server,
tests/cli_server.py, its libraries loaded) in its own work folder: a test keeps
to one lane so that it leaves the other cores to the tests beside it. The benches are in
two halves, this file's and test_bench_more.py's (BENCHES_MORE), so that two test workers
run them. Each bench's wall time is printed (`pytest -s`)."""

from __future__ import annotations

import os
import re
import subprocess
import time
from pathlib import Path

import pytest

from tests import cli_server

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "bench"
# Each bench with its arguments: this file's half, and test_bench_more.py's.
BENCHES = [
    ("bench_batch.py",),
    ("bench_synth.py",),
    ("bench_table1.py", "sensitivity"),
    ("bench_stability_ceiling.py",),
    ("bench_ingest.py",),
    ("bench_calibrate.py",),
    ("bench_calibrate_drivers.py",),
    ("bench_pipeline.py",),
]
BENCHES_MORE = [
    ("bench_startup.py",),
    ("bench_replay.py",),
    ("bench_export.py",),
    ("bench_rosbag.py",),
    ("figure_model_rejection.py",),
    ("bench_pfc_policies.py",),
    ("bench_model.py",),
    ("bench_planes.py",),
    ("bench_simulate.py",),
    ("bench_table1.py", "seeds"),
    ("bench_qp.py",),
    ("bench_ground_online.py",),
    ("bench_plane_noise.py",),
    ("bench_cores.py",),
    ("bench_tyre_map.py",),
    ("bench_tyre_map.py", "--rerun", str(ROOT / "docs" / "figures" / "tyre-map.json")),
    ("bench_tyre_numerics.py",),
]
# Needs the `bench` extra (casadi), which `make test` does not install: its own test.
NMPC = ("bench_pfc_nmpc.py",)
# What bench/ holds besides the benches: their shared code, the page of their figures.
NOT_BENCHES = {"benchkit.py", "performance.py"}
# A figure: a number with a decimal point.
FIGURE = re.compile(r"\d\.\d")


def run_bench(args: tuple[str, ...], work: Path) -> tuple[str, subprocess.CompletedProcess, float]:
    path = [str(ROOT), os.environ.get("PYTHONPATH", "")]
    env = os.environ | {"PYTHONPATH": os.pathsep.join(p for p in path if p)}
    work.mkdir(parents=True)
    t0 = time.perf_counter()
    # Forked from the tests' server (tests/cli_server.py), with the libraries loaded.
    proc = cli_server.run_script(
        BENCH / args[0], [*args[1:], "--quick", "--work", str(work)], ROOT, work, env
    )
    return " ".join(args), proc, time.perf_counter() - t0


def snapshot() -> dict[Path, int]:
    """Every file under docs/ (a full bench writes its figures and tables there) and its
    time."""
    return {p: p.stat().st_mtime_ns for p in (ROOT / "docs").rglob("*") if p.is_file()}


def check(results) -> None:
    problems = []
    for name, _, wall in results:
        print(f"{name}: {wall:.1f} s")
    print(f"total: {sum(wall for _, _, wall in results):.1f} s")
    for name, proc, _ in results:
        if proc.returncode != 0:
            problems.append(f"{name} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}")
        elif not FIGURE.search(proc.stdout):
            problems.append(f"{name} printed no figure:\n{proc.stdout}\n{proc.stderr}")
    assert not problems, "\n\n".join(problems)


def test_every_bench_runs_quick(tmp_path):
    listed = {a[0] for a in (*BENCHES, *BENCHES_MORE, NMPC)}
    present = {p.name for p in BENCH.glob("*.py") if p.name not in NOT_BENCHES}
    assert present <= listed, f"benches not run here: {present - listed}"
    before = snapshot()
    results = [run_bench(a, tmp_path / "-".join(a).replace(".py", "")) for a in BENCHES]
    check(results)
    assert snapshot() == before, "a quick bench wrote into docs/"


def test_nmpc_bench_runs_quick(tmp_path):
    pytest.importorskip("casadi", reason="the bench extra (casadi) is not installed")
    check([run_bench(NMPC, tmp_path / "nmpc")])
