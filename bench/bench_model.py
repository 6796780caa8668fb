"""Benchmark of `aamr ingest` + `aamr model` on a 1 km synthetic run: this checkout's code
against a baseline revision's, both measured in this one run on the same dataset.

Each stage runs as the command line runs it (`python -m cli ingest`, then `python -m cli
model`, each a fresh process), so the figures include the interpreter's start, the
imports, and the hashing that checks the inputs. Printed, old beside new:
- the model stage's steps in ms per metre of trajectory (its manifest's
  seconds_per_metre: verify and read, grid, mesh, simplify, contacts and planes,
  observed_at, the tiles' wall time, writing, total), a step summed over the tiles
  (so over both threads where the tiles run two at a time);
- the mesh: triangles, the simplified mesh's vertical RMS and max error;
- ingest, model and their sum, wall and CPU (user + system), and each stage's peak
  memory (RSS), against the targets: ingest + model <= 20 s, peak <= 3 GB, simplify
  <= 5 ms/m.

The baseline is the revision --baseline (default BASELINE, the last commit before the
stage was made fast), taken from this checkout's git history into a temporary folder;
without git history or with --baseline none, the new code runs alone. A machine shared
with other work inflates wall times: the CPU times are the steadier figures.

The 1 km dataset is the one bench/bench_ingest.py makes (runs/bench/random-1000, or
under --work DIR). --quick: the bundled sample cut down to the scans of a 2.5 m window
(benchkit.quick_sample), the new code only unless --baseline is given, in a temporary
folder.
Usage: python bench/bench_model.py [--length 1000] [--baseline REV|none] [--quick] [--work DIR]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from benchkit import ROOT, fig, parser, quick_sample, record, work_dir

from aamr_pipeline.rundir import RunDir

# The last commit before `aamr model` and the run directory's I/O were made fast.
BASELINE = "a435ab5"
TARGETS = {"total_s": 20.0, "peak_mb": 3072.0, "simplify_ms_m": 5.0}
STEPS = (
    "verify_s",
    "read_s",
    "grid_s",
    "mesh_s",
    "simplify_s",
    "contacts_planes_s",
    "observed_s",
    "tiles_s",
    "write_s",
    "total_s",
)


@dataclass
class Stage:
    wall_s: float
    cpu_s: float
    peak_mb: float


@dataclass
class Result:
    name: str
    ingest: Stage
    model: Stage
    manifest: dict

    @property
    def total_s(self) -> float:
        return self.ingest.wall_s + self.model.wall_s

    @property
    def total_cpu_s(self) -> float:
        return self.ingest.cpu_s + self.model.cpu_s

    @property
    def peak_mb(self) -> float:
        return max(self.ingest.peak_mb, self.model.peak_mb)

    def per_metre_ms(self, step: str) -> float | None:
        v = self.manifest["seconds_per_metre"].get(step)
        return None if v is None else v * 1e3


def cli_argv(code: Path) -> list[str]:
    """How the tree at ``code`` starts its command line: ``python -m cli``, or, in the
    revisions that kept the CLI inside the package, its main() from there."""
    if (code / "cli" / "__main__.py").is_file():
        return [sys.executable, "-m", "cli"]
    return [sys.executable, "-c", "from aamr_pipeline.cli.main import main; main()"]


def run_stage(code: Path, args: list[str]) -> Stage:
    """One CLI command in a fresh process with ``code`` first on the path: its wall
    time, CPU time and peak RSS (os.wait4: this child's own usage)."""
    path = [str(code), *os.environ.get("PYTHONPATH", "").split(os.pathsep)]
    env = os.environ | {"PYTHONPATH": os.pathsep.join(p for p in path if p)}
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [*cli_argv(code), *args],
        cwd=code,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        sys.exit(f"{' '.join(args[:1])} ({code}) failed:\n{err.decode(errors='replace')}")
    return Stage(wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0)


def measure(name: str, code: Path, dataset: Path, run: Path) -> Result:
    """``aamr ingest`` then ``aamr model`` of ``dataset`` with the code at ``code`` (and
    its own configs/)."""
    config = ["--robot-config", str(code / "configs" / "aamr.toml")]
    ingest = run_stage(code, ["ingest", str(dataset), "--out", str(run), *config])
    model = run_stage(code, ["model", str(run), *config])
    return Result(name, ingest, model, RunDir(run).manifest("model"))


def baseline_tree(rev: str, into: Path) -> Path | None:
    """The files of revision ``rev`` of this checkout under ``into``; None without git
    history that has it."""
    try:
        blob = subprocess.run(
            ["git", "-C", str(ROOT), "archive", "--format=tar", rev],
            capture_output=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as err:
        print(f"baseline {rev}: not available here ({err}); the new code runs alone")
        return None
    tar = into / "baseline.tar"
    tar.write_bytes(blob)
    with tarfile.open(tar) as tf:
        tf.extractall(into / "baseline", filter="data")
    return into / "baseline"


def fmt(v: float | None, spec: str = "8.2f") -> str:
    return format(v, spec) if v is not None else " " * (int(spec.split(".")[0]) - 1) + "-"


def report(results: list[Result]) -> None:
    new = results[-1]
    old = results[0] if len(results) > 1 else None
    m = new.manifest
    length = m["planes"]["l_range_m"][1] - m["planes"]["l_range_m"][0]
    names = "  ".join(f"{r.name:>8}" for r in results)
    print(f"model of {length:.0f} m of trajectory, {m['dem']['tiles']} tiles; ms per metre:")
    print(f"  {'step':<20} {names}{'   ratio' if old else ''}")
    for step in STEPS:
        vals = [r.per_metre_ms(step) for r in results]
        if all(v is None for v in vals):
            continue
        ratio = ""
        if old and vals[0] and vals[-1]:
            ratio = f"  {vals[0] / vals[-1]:5.1f}x"
        print(f"  {step:<20} {'  '.join(fmt(v) for v in vals)}{ratio}")
    for r in results:
        me = r.manifest["mesh"]
        print(
            f"  mesh ({r.name}, {me['simplifier']}): {me['triangles_full']} -> "
            f"{me['triangles_simplified']} triangles ({me['kept_fraction']:.2%}), vertical RMS "
            f"{me['vertical_rms_m'] * 1e3:.2f} mm, max {me['vertical_max_m'] * 1e2:.1f} cm"
        )
    for r in results:
        print(
            f"{r.name}: ingest {r.ingest.wall_s:.1f} s + model {r.model.wall_s:.1f} s = "
            f"{r.total_s:.1f} s wall ({r.total_s / TARGETS['total_s']:.2f} x the 20 s target); "
            f"CPU {r.ingest.cpu_s:.1f} + {r.model.cpu_s:.1f} = {r.total_cpu_s:.1f} s; peak RSS "
            f"ingest {r.ingest.peak_mb:.0f} MB, model {r.model.peak_mb:.0f} MB "
            f"({r.peak_mb / TARGETS['peak_mb']:.2f} x the 3 GB target)"
        )
    simplify = new.per_metre_ms("simplify_s")
    print(
        f"simplify {simplify:.2f} ms/m ({simplify / TARGETS['simplify_ms_m']:.2f} x the "
        f"5 ms/m target)"
    )
    if old:
        print(
            f"new / old: wall {new.total_s / old.total_s:.2f}, CPU "
            f"{new.total_cpu_s / old.total_cpu_s:.2f}, peak RSS {new.peak_mb / old.peak_mb:.2f}"
        )


def figures(results: list[Result], dataset: str, rev: str) -> list[dict]:
    """The figures record() keeps: each stage's wall, CPU and peak memory beside the
    baseline revision's, the model's grid and simplification per metre, the sum against
    its target."""
    new, old = results[-1], (results[0] if len(results) > 1 else None)
    out = []
    for stage in ("ingest", "model"):
        for key, what, unit, scale in (
            ("wall_s", "wall", "s", 1.0),
            ("cpu_s", "CPU", "s", 1.0),
            ("peak_mb", "peak memory", "GB", 1 / 1024),
        ):
            v = getattr(getattr(new, stage), key) * scale
            base = ratio = None
            if old is not None:
                o = getattr(getattr(old, stage), key) * scale
                base, ratio = f"revision {rev}, {o:.3g} {unit}", o / v
            out.append(fig(f"{dataset}: `aamr {stage}`, {what}", v, unit, base, ratio))
    out.append(fig(f"{dataset}: the model's grid", new.per_metre_ms("grid_s"), "ms/m"))
    simplify = new.per_metre_ms("simplify_s")
    out.append(
        fig(
            f"{dataset}: the model's simplification",
            simplify,
            "ms/m",
            "the 5 ms/m target",
            simplify / TARGETS["simplify_ms_m"],
        )
    )
    out.append(
        fig(
            f"{dataset}: ingest + model, wall",
            new.total_s,
            "s",
            "the 20 s target",
            new.total_s / TARGETS["total_s"],
        )
    )
    return out


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--length", type=float, default=1000.0)
    ap.add_argument(
        "--baseline",
        default=None,
        help=f"git revision to compare with (default {BASELINE}; --quick: none), or 'none'",
    )
    args = ap.parse_args()
    rev = args.baseline or ("none" if args.quick else BASELINE)
    with work_dir(args.work, None if args.quick else ROOT / "runs" / "bench") as work:
        ds = quick_sample(work / "quick-sample") if args.quick else work / f"random-{args.length:g}"
        if not (ds / "dataset.toml").is_file():
            sys.exit(f"{ds}: missing; run bench/bench_ingest.py first (it makes the dataset)")
        with tempfile.TemporaryDirectory(dir=work) as tmp:
            tmp = Path(tmp)
            results = []
            old = baseline_tree(rev, tmp) if rev != "none" else None
            if old is not None:
                results.append(measure("old", old, ds, tmp / "old-run"))
            results.append(measure("new", ROOT, ds, tmp / "new-run"))
    print(f"dataset {ds.name}; baseline {rev}")
    report(results)
    record("bench_model", figures(results, ds.name, rev), quick=args.quick)


if __name__ == "__main__":
    main()
