"""Shared fixtures: small synthetic datasets made once per test session."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BUNDLED = ROOT / "data" / "soergel-sim"


def aamr(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run the CLI as a user would (a subprocess of the installed entry point)."""
    proc = subprocess.run(
        [sys.executable, "-m", "cli", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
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
