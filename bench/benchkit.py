"""What the benchmarks share: their command line (``--quick``, ``--work``), the folder
they write in, and the datasets and run directories they start from.

``--quick`` runs a bench's code paths on a small run (a few metres of synthetic lane, or
the bundled sample over a short window, with fewer variants and repeats) in a few
seconds; tests/test_bench.py runs every bench that way. Its figures check that the bench
works, they are not measurements. ``--work DIR`` puts every dataset and run directory a
bench makes under DIR (default: a temporary folder, or runs/bench/ for the benches that
reuse the 1 km dataset).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path

from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.run import run_ingest
from aamr_pipeline.model.run import run_model

ROOT = Path(__file__).resolve().parent.parent
BUNDLED = ROOT / "data" / "soergel-sim"
# The bundled sample's roll event (l = 9.55-11.35 m) with a little lead: the window a
# quick run simulates.
QUICK_WINDOW = (9.0, 11.5)
# A quick synthetic lane: short run-in and run-out around the analysed metres.
QUICK_SYNTH = {"run_in_m": 0.5, "run_out_m": 0.5}


def parser(doc: str | None) -> argparse.ArgumentParser:
    """An argument parser with the options every bench takes."""
    ap = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="the same code paths on a small run, in a few seconds (a check, not a measurement)",
    )
    ap.add_argument(
        "--work",
        type=Path,
        default=None,
        help="folder for the datasets and run directories the bench makes",
    )
    return ap


@contextlib.contextmanager
def work_dir(path: Path | None, default: Path | None = None) -> Iterator[Path]:
    """``path`` (made if missing), else ``default``, else a temporary folder removed
    afterwards."""
    path = path if path is not None else default
    if path is not None:
        path.mkdir(parents=True, exist_ok=True)
        yield path
        return
    with tempfile.TemporaryDirectory() as tmp:
        yield Path(tmp)


def synth(path: Path, quick: bool = False, **opts) -> Path:
    """A synthetic dataset at ``path`` (made once, reused when it is there); ``opts`` are
    SynthOptions fields, with a short run-in and run-out when ``quick``."""
    if not (path / "dataset.toml").is_file():
        from aamr_pipeline.synth.generate import run_synth
        from aamr_pipeline.synth.scenarios import SynthOptions

        opts = (QUICK_SYNTH if quick else {}) | opts
        run_synth(path, SynthOptions(**opts), load_named("laurel"), load_named("aamr"), force=True)
    return path


def prepared(run: Path, cfg, dataset: Path = BUNDLED, **model_kw) -> Path:
    """A run directory with ingest and model done (the bundled sample by default)."""
    run_ingest(dataset, run, cfg)
    run_model(run, cfg, **model_kw)
    return run
