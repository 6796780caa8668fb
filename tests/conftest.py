"""Shared fixtures: small synthetic datasets made once per test session."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from tests import cli_server

ROOT = Path(__file__).resolve().parent.parent
BUNDLED = ROOT / "data" / "soergel-sim"
# The replay's ground model at the normal policy: at SCHED_IDLE the other test workers,
# which keep both cores busy, would starve it (aamr_pipeline/replay/worker.py).
os.environ.setdefault("AAMR_REPLAY_GROUND_PRIORITY", "normal")


# The files that take longest, longest first (measured on four workers, the sum of their
# tests' times). With `--dist loadfile` each file goes
# whole to the next free worker in this order (pyproject.toml turns off xdist's own
# order, by number of tests, which left a single test of minutes for the end), so the
# workers end together; the other files follow, the most tests first.
SLOWEST_FIRST = (
    "test_pipeline.py",
    "test_bench.py",
    "test_bench_more.py",
    "test_replay.py",
    "test_crash.py",
    "test_bad_inputs.py",
    "test_replay_cli.py",
    "test_synth.py",
    "test_types.py",
    "test_model.py",
    "test_export.py",
    "test_cli.py",
    "test_pfc.py",
    "test_replay_band.py",
    "test_rundir.py",
    "test_calibrate.py",
    "test_report.py",
    "test_rigs.py",
    "test_ingest.py",
    "test_rosbag.py",
    "test_simulate.py",
    "test_actuator.py",
    "test_tyres.py",
    "test_formats.py",
    "test_qp.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    count: dict[str, int] = {}
    for item in items:
        count[item.path.name] = count.get(item.path.name, 0) + 1
    # A stable sort: within a file the tests keep their order.
    items.sort(key=lambda it: (rank.get(it.path.name, len(rank)), -count[it.path.name]))


@pytest.fixture(scope="session")
def quick_bundled(tmp_path_factory) -> Path:
    """The bundled sample cut down to the scans of a 2.5 m window (bench/benchkit.py's
    quick_sample): for what a whole replay of it would show no better."""
    import sys

    sys.path.insert(0, str(ROOT / "bench"))
    from benchkit import quick_sample

    return quick_sample(tmp_path_factory.mktemp("quick") / "sample")


def aamr(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run the CLI as a user would: a process of its own running ``python -m cli ARGS``
    (forked from a process that has its libraries loaded: tests/cli_server.py)."""
    proc = cli_server.run(list(args), ROOT)
    if check and proc.returncode != 0:
        raise AssertionError(f"aamr {' '.join(args)} failed:\n{proc.stdout}\n{proc.stderr}")
    return proc


def synth_lib(out: Path, **kw):
    from aamr_pipeline.config import load_named
    from aamr_pipeline.synth.generate import run_synth
    from aamr_pipeline.synth.scenarios import SynthOptions

    return run_synth(out, SynthOptions(**kw), load_named("laurel"), load_named("aamr"))


@pytest.fixture(scope="session")
def flat_exact(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "flat"
    synth_lib(out, scenario="flat", seed=3, length_m=2.0, noise=False)
    return out


@pytest.fixture(scope="session")
def slope_exact(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "slope"
    synth_lib(out, scenario="slope", seed=3, length_m=2.0, noise=False, cross_slope_deg=10.0)
    return out


@pytest.fixture(scope="session")
def soergel_exact(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "soergel-exact"
    synth_lib(out, scenario="soergel", seed=7, noise=False)
    return out


@pytest.fixture(scope="session")
def small_native(tmp_path_factory) -> Path:
    """A short exact flat run in native format (shared; tests copy it before editing)."""
    out = tmp_path_factory.mktemp("ds") / "small"
    synth_lib(out, scenario="flat", seed=3, length_m=0.5, noise=False)
    return out


def reseal(manifest: dict) -> dict:
    """A manifest edited as another tool might, with its ``manifest_sha256`` made to
    match again (the documented rule: SHA-256 of ``json.dumps(m, sort_keys=True)`` of
    the manifest without that key)."""
    import hashlib
    import json

    body = {k: v for k, v in manifest.items() if k != "manifest_sha256"}
    sha = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    return {**body, "manifest_sha256": sha}
