"""A command's start-up: the wall time from launching `aamr <command>` to the moment its
stage function is called (the arguments parsed, the configuration loaded, the stage's
modules and the libraries they import loaded), beside the interpreter's own start-up
(`python -c pass`) measured in the same run. Also the time to the first error (a missing
dataset or run directory: the command ends with exit 2 before any stage module loads)
and `aamr --version`.

Each command runs in a fresh interpreter. A small launcher stands in for the `aamr`
script: it replaces the stage function (run_ingest, run_model, ...) when its module has
loaded, by one that writes the clock and ends the process, so the stage's work never
starts. Its import hook costs a few microseconds per import statement. The runs of all
rows are interleaved, ``--repeat`` times; the figures are medians (and the range).

--quick: one repeat, without the rows that need a ROS 2 bag or the model's outputs, the
native log the bundled sample cut down to the scans of a 2.5 m window
(benchkit.quick_sample).

Usage: python bench/bench_startup.py [--repeat 10] [--quick] [--work DIR]
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time

from benchkit import BUNDLED, fig, parser, quick_sample, record, synth, work_dir

# Runs in the fresh interpreter: argv = [-c, module, function, clock file, aamr args...].
LAUNCHER = """
import builtins, os, sys, time
module, function, clock = sys.argv[1:4]
del sys.argv[1:4]
sys.argv[0] = "aamr"
_import = builtins.__import__

def _stop(*args, **kwargs):
    with open(clock, "w") as fh:
        fh.write(repr(time.time()))
    os._exit(0)

def _hook(name, globals=None, locals=None, fromlist=(), level=0):
    mod = _import(name, globals, locals, fromlist, level)
    if name == module and fromlist and hasattr(mod, function):
        setattr(mod, function, _stop)
    return mod

builtins.__import__ = _hook
from aamr_pipeline.cli.main import main
main()
"""


def to_stage(args: list[str], module: str, function: str) -> float:
    """Seconds from launching `aamr ARGS` to the call of ``module.function``."""
    with tempfile.NamedTemporaryFile("r", suffix=".clock") as clock:
        t0 = time.time()
        proc = subprocess.run(
            [sys.executable, "-c", LAUNCHER, module, function, clock.name, *args],
            capture_output=True,
            text=True,
        )
        stamp = clock.read()
    if proc.returncode != 0 or not stamp:
        sys.exit(f"aamr {' '.join(args)}: did not reach {function}:\n{proc.stderr[-2000:]}")
    return float(stamp) - t0


def whole(cmd: list[str], code: int = 0) -> float:
    """Seconds a whole command takes; it must end with exit ``code``."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != code:
        sys.exit(
            f"{' '.join(cmd)}: exit {proc.returncode}, expected {code}:\n{proc.stderr[-2000:]}"
        )
    return wall


def aamr(*args: str) -> list[str]:
    return [sys.executable, "-m", "cli", *args]


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--repeat", type=int, default=10)
    args = ap.parse_args()
    repeat = 1 if args.quick else args.repeat
    with work_dir(args.work) as tmp:
        sample = quick_sample(tmp / "quick-sample") if args.quick else BUNDLED
        run = tmp / "run"
        # --quick: the ingest only, and the rows that need no more (`aamr run` skips
        # the stages a reused --work folder has up to date).
        stages = ["ingest" if args.quick else "run", str(sample), "--out"]
        subprocess.run(aamr(*stages, str(run)), check=True, capture_output=True)
        formats = ("rosbag1",) if args.quick else ("rosbag1", "rosbag2-mcap")
        bags = {
            fmt: synth(tmp / fmt, quick=True, format=fmt, scenario="flat", length_m=2.0)
            for fmt in formats
        }
        out = str(tmp / "probe")
        missing = str(tmp / "no-such-dataset")
        rows: dict[str, object] = {
            "interpreter (python -c pass)": lambda: whole([sys.executable, "-c", "pass"]),
            "aamr --version": lambda: whole(aamr("--version")),
            "aamr ingest, to its first error (no dataset)": lambda: whole(
                aamr("ingest", missing, "--out", out), code=2
            ),
            "aamr model, to its first error (no run directory)": lambda: whole(
                aamr("model", missing), code=2
            ),
            "aamr ingest, native log, to run_ingest": lambda: to_stage(
                ["ingest", str(sample), "--out", out], "aamr_pipeline.ingest.run", "run_ingest"
            ),
            "aamr ingest, ROS 1 bag, to run_ingest": lambda: to_stage(
                ["ingest", str(bags["rosbag1"]), "--out", out],
                "aamr_pipeline.ingest.run",
                "run_ingest",
            ),
            "aamr model, to run_model": lambda: to_stage(
                ["model", str(run)], "aamr_pipeline.model.run", "run_model"
            ),
        }
        if not args.quick:
            rows |= {
                "aamr ingest, ROS 2 MCAP bag, to run_ingest": lambda: to_stage(
                    ["ingest", str(bags["rosbag2-mcap"]), "--out", out],
                    "aamr_pipeline.ingest.run",
                    "run_ingest",
                ),
                "aamr simulate, to run_simulate": lambda: to_stage(
                    ["simulate", str(run)], "aamr_pipeline.simulate.run", "run_simulate"
                ),
                "aamr report, to run_report": lambda: to_stage(
                    ["report", str(run)], "aamr_pipeline.report.run", "run_report"
                ),
            }
        times: dict[str, list[float]] = {name: [] for name in rows}
        for _ in range(repeat):
            for name, measure in rows.items():
                times[name].append(measure())
    base = base_s = statistics.median(times["interpreter (python -c pass)"])
    width = max(map(len, times))
    print(f"start-up, median of {repeat} (min-max), and its ratio to the interpreter's:")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"  {name:<{width}}  {med:.3f} s ({min(ts):.3f}-{max(ts):.3f})  {med / base:5.1f}x")
    print(f"cpus: {os.cpu_count()}")
    figures = []
    for name, ts in times.items():
        med = statistics.median(ts)
        base = None if name.startswith("interpreter") else "the interpreter's"
        span = f"median of {repeat} ({min(ts):.3f}–{max(ts):.3f})"
        figures.append(
            fig(f"start-up: {name}", med, "s", base, med / base_s if base else None, span)
        )
    record("bench_startup", figures, quick=args.quick)


if __name__ == "__main__":
    main()
