"""What the benchmarks share: their command line (``--quick``, ``--work``), the folder
they write in, and the datasets and run directories they start from.

``--quick`` runs a bench's code paths once on a small run (a few metres of synthetic
lane, or the bundled sample cut down to the scans of a short window: quick_sample): one
repetition, the fewest variants, seeds and grid points, one worker. It takes seconds;
tests/test_bench.py runs every bench that way. Its figures check that the bench works,
they are not measurements. ``--work DIR`` puts every dataset and run directory a
bench makes under DIR (default: a temporary folder, or runs/bench/ for the benches that
reuse the 1 km dataset).
"""

from __future__ import annotations

import argparse
import contextlib
import math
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
# The scans a quick sample keeps: those taken while the robot is within this stretch of
# l (m). The laser looks about 5 m ahead, so they see the ground of QUICK_WINDOW and the
# footprint's reach around it.
QUICK_SCANS_L = (2.5, 9.0)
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


def quick_sample(dest: Path) -> Path:
    """The bundled sample cut down for a quick run at ``dest`` (made once, reused): the
    INS log from its l origin on (l as in the sample), the scans that see the ground of
    QUICK_WINDOW (QUICK_SCANS_L), the truth's returns of those scans, and QUICK_WINDOW
    as the analysed window."""
    if (dest / "dataset.toml").is_file():
        return dest
    import re
    import shutil

    import numpy as np
    import pandas as pd

    part = dest.with_name(dest.name + ".part")  # dest appears whole, or not at all
    shutil.rmtree(part, ignore_errors=True)
    shutil.copytree(BUNDLED, part)
    traj = pd.read_parquet(BUNDLED / "truth" / "trajectory.parquet")
    t0, t1 = np.interp(QUICK_SCANS_L, traj.l, traj.t)  # the truth's clock (the INS's)
    returns = pd.read_parquet(BUNDLED / "truth" / "returns.parquet")
    t_scan = returns.groupby("scan").t.min()
    keep = t_scan.index[(t_scan >= t0) & (t_scan <= t1)]
    first, last = int(keep.min()), int(keep.max())
    origin = re.search(r"l_origin_time_s = ([0-9.eE+-]+)", (BUNDLED / "dataset.toml").read_text())
    ins = pd.read_csv(BUNDLED / "ins.csv", dtype=str)  # the rows as they are written
    ins = ins[ins.time_sow_s.astype(float) >= float(origin.group(1)) - 0.2]
    ins.to_csv(part / "ins.csv", index=False)
    scans = pd.read_parquet(BUNDLED / "scans.parquet")
    scans.iloc[first : last + 1].to_parquet(part / "scans.parquet", index=False)
    returns = returns[(returns.scan >= first) & (returns.scan <= last)]
    returns.assign(scan=returns.scan - first).to_parquet(
        part / "truth" / "returns.parquet", index=False
    )
    toml = part / "dataset.toml"
    win = f"window_l_m = [{QUICK_WINDOW[0]}, {QUICK_WINDOW[1]}]"
    text, n = re.subn(r"window_l_m = \[[^\]]*\]", win, toml.read_text(encoding="utf-8"))
    if n != 1:
        raise RuntimeError(f"{toml}: no analysis window to shorten")
    toml.write_text(text, encoding="utf-8")
    dest.parent.mkdir(parents=True, exist_ok=True)
    part.rename(dest)
    return dest


def synth(path: Path, quick: bool = False, **opts) -> Path:
    """A synthetic dataset at ``path`` (made once, reused when it is there); ``opts`` are
    SynthOptions fields, with a short run-in and run-out when ``quick``."""
    if not (path / "dataset.toml").is_file():
        from aamr_pipeline.synth.generate import run_synth
        from aamr_pipeline.synth.scenarios import SynthOptions

        opts = (QUICK_SYNTH if quick else {}) | opts
        run_synth(path, SynthOptions(**opts), load_named("laurel"), load_named("aamr"), force=True)
    return path


def prepared(run: Path, cfg, dataset: Path | None = None, quick: bool = False, **model_kw) -> Path:
    """A run directory with ingest and model done (by default the bundled sample, cut
    down by quick_sample, beside ``run``, when ``quick``)."""
    if dataset is None:
        dataset = quick_sample(run.parent / "quick-sample") if quick else BUNDLED
    run_ingest(dataset, run, cfg)
    run_model(run, cfg, **model_kw)
    return run


def add_doc_option(ap: argparse.ArgumentParser, default: str) -> None:
    """``--doc PATH``: the Markdown file whose marked block the bench rewrites with its
    table (``default`` names the file the bench's block is in)."""
    ap.add_argument(
        "--doc",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"rewrite the bench's block between its markers in PATH (e.g. {default}); "
        "never under --quick",
    )


def write_block(path: Path | None, name: str, body: str, quick: bool = False) -> None:
    """``body`` between the markers ``<!-- NAME: begin -->`` and ``<!-- NAME: end -->`` of
    the Markdown file ``path`` (nothing when ``path`` is None or under ``quick``: a quick
    run's figures are checks, not measurements). A file without both markers is an
    error, left as it was."""
    if path is None:
        return
    if quick:
        print(f"{path}: not written under --quick")
        return
    begin, end = f"<!-- {name}: begin -->", f"<!-- {name}: end -->"
    text = path.read_text(encoding="utf-8")
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise SystemExit(f"{path}: no {begin} ... {end} block to fill")
    out = text[: i + len(begin)] + "\n" + body.strip("\n") + "\n" + text[j:]
    path.write_text(out, encoding="utf-8")
    print(f"{path}: {name} block written")


# ---------------------------------------------------------------------------------------
# The figures a bench records: bench/results/<bench>.json, rendered into
# docs/performance.md by bench/performance.py.

RESULTS = ROOT / "bench" / "results"
# A figure's fields: (type, required, longest text). A cell of the table is a few words.
FIELDS: dict[str, tuple[tuple[type, ...], bool, int]] = {
    "what": ((str,), True, 100),
    "value": ((int, float, str), True, 32),
    "unit": ((str,), True, 16),
    "baseline": ((str,), False, 80),
    "ratio": ((int, float), False, 0),
    "note": ((str,), False, 80),
}


def check_figure(row: object) -> dict:
    """``row`` as a figure (a dict of FIELDS: what, value, unit; baseline, ratio, note
    optional), or ValueError saying what is wrong with it."""
    if not isinstance(row, dict):
        raise ValueError(f"a figure is a dict, not {type(row).__name__}: {row!r}")
    unknown = set(row) - set(FIELDS)
    if unknown:
        raise ValueError(f"figure {row!r}: unknown fields {sorted(unknown)}")
    row = {k: v.item() if hasattr(v, "item") else v for k, v in row.items()}  # NumPy scalars
    for key, (types, required, longest) in FIELDS.items():
        v = row.get(key)
        if v is None:
            if required:
                raise ValueError(f"figure {row!r}: no {key}")
            continue
        if isinstance(v, bool) or not isinstance(v, types):
            raise ValueError(f"figure {row!r}: {key} is a {type(v).__name__}")
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"figure {row!r}: {key} is not finite")
        if isinstance(v, str) and (len(v) > longest or "\n" in v or "|" in v):
            raise ValueError(
                f"figure {row!r}: {key} longer than {longest} characters or not a cell"
            )
    if not row["what"].strip():
        raise ValueError(f"figure {row!r}: empty what")
    return {k: row[k] for k in FIELDS if row.get(k) is not None}


def fig(
    what: str,
    value: float | str,
    unit: str,
    baseline: str | None = None,
    ratio: float | None = None,
    note: str | None = None,
) -> dict:
    """A figure for record() (the optional fields left out when None)."""
    row = {"what": what, "value": value, "unit": unit}
    row |= {"baseline": baseline, "ratio": ratio, "note": note}
    return {k: v for k, v in row.items() if v is not None}


def machine() -> dict:
    """This machine: CPU model, cores, RAM, OS, Python."""
    import os
    import platform

    def first(path: str, key: str) -> str | None:
        try:
            for line in Path(path).read_text().splitlines():
                if line.startswith(key):
                    return line.split(":", 1)[1].strip()
        except OSError:
            pass
        return None

    mem = first("/proc/meminfo", "MemTotal")
    return {
        "cpu": first("/proc/cpuinfo", "model name") or platform.processor() or "unknown",
        "cores": os.cpu_count(),
        "ram_gb": round(int(mem.split()[0]) / 1024**2, 1) if mem else None,
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
    }


def revision() -> str:
    """The checkout's short revision, with "+dirty" when its code has changes (what the
    benches write, bench/results/ and docs/, left out)."""
    import subprocess

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True
        ).stdout.strip()

    try:
        rev = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--", ".", ":(exclude)bench/results", ":(exclude)docs")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + ("+dirty" if dirty else "")


def record(
    bench: str,
    figures: list[dict],
    quick: bool = False,
    command: str | None = None,
    results: Path | None = None,
) -> Path | None:
    """Record a bench's figures: bench/results/<bench>.json (``results``: another folder),
    written whole or not at all, with the machine, the date and the revision. ``command``
    is how the figures are made (default ``bench/<bench>.py``). Under ``quick`` the
    figures are checked and nothing is written (a quick run's figures are checks, not
    measurements); returns the file written, or None."""
    import datetime
    import json
    import os

    rows = [check_figure(f) for f in figures]
    if not rows:
        raise ValueError(f"{bench}: no figures")
    if quick:
        return None
    doc = {
        "bench": bench,
        "command": command or f"bench/{bench}.py",
        "carried": False,
        "machine": machine(),
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"),
        "revision": revision(),
        "figures": rows,
    }
    folder = results or RESULTS
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{bench}.json"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    print(f"figures recorded in {path}")
    return path
